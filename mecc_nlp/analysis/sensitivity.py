"""The input sensitivity of the loop broken at the plant input, its peak, and what a peak bound guarantees.

For ``x' = A x + B u, y = H x, u = -C y`` the loop broken at u has the return ratio
``L(s) = C H (sI - A)^{-1} B`` and the input sensitivity ``S_u(s) = (I + L(s))^{-1}``; with
``Acl = A - B C H`` it is realised by ``(Acl, B, -C H, I)``:

    S_u(s) = I - C H (sI - Acl)^{-1} B.

Its peak ``||S_u||_inf = sup_w sigma_max(S_u(jw))`` is at least 1 (``S_u(inf) = I``). A peak
``gamma`` guarantees disk margins at the input: every input channel, and all of them at once,
tolerates a gain factor in ``[gamma / (gamma + 1), gamma / (gamma - 1)]`` or a phase rotation of
up to ``2 arcsin(1 / (2 gamma))`` (:func:`guaranteed_margins`; gamma = 2: +6.0 dB, -3.5 dB, 29.0
degrees).

:func:`sensitivity_peaks` computes the peak at many plants at once (batched):

1. one eigendecomposition of Acl per point (``Acl = V diag(lambda) V^{-1}``), so the frequency
   response at any w costs O(n m^2): ``S_u(jw) = I + (Cc V) diag(1 / (jw - lambda)) (V^{-1} B)``
   (a point whose V is ill-conditioned is evaluated by direct solves instead);
2. a log-spaced grid of :data:`GRID` frequencies spanning the poles (1e-3 x the slowest to
   1e3 x the fastest), with w = 0 and the poles' own frequencies ``|Im lambda|`` and
   ``|lambda|`` added;
3. a golden-section search in log w around the best grid frequency;
4. a certificate of the value found: the Hamiltonian of the bounded-real lemma at the level
   ``g = peak (1 + RTOL)`` has no eigenvalue on the imaginary axis exactly when
   ``||S_u||_inf < g`` (Boyd-Balakrishnan); where it has some, the peak lies between them, and
   the frequencies they give and their midpoints are evaluated (Bruinsma-Steinbuch) until the
   level test passes.

So every peak returned is a value of ``sigma_max(S_u(jw))`` at the frequency returned (a lower
bound, to rounding) and the Hamiltonian test certifies that the true peak is below
``peak (1 + RTOL)``: relative accuracy :data:`RTOL` (1e-6), up to the rounding of the
Hamiltonian's eigenvalues near the axis (a crossing pair closer together than about 1e-7 of
its frequency can pass unseen: then the error is still below about 1e-5 relative).

The same machinery serves the NLP's certificate (:mod:`mecc_nlp.methods.nlp.graph`): there
the strict bounded-real lemma with a margin ``eps I`` is exactly the bound of the augmented
system ``[S_u; sqrt(eps) (sI - Acl)^{-1} B]`` (:func:`hinf_peaks` with ``eps``), and
:func:`brl_certificate` is its stabilizing Riccati solution.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_continuous_are

from mecc_nlp.errors import ProblemError, shown

if TYPE_CHECKING:
    from mecc_nlp.model.problem import Problem

#: Relative accuracy of the peaks (see the module's docstring).
RTOL = 1e-6
#: Log-spaced frequencies per point before the refinement.
GRID = 60
#: Golden-section steps (the bracket shrinks by 0.618 per step: 1e-8 of a grid step after 40).
GOLDEN_STEPS = 40
#: A Hamiltonian eigenvalue is on the imaginary axis within this, relative to the Hamiltonian's size.
AXIS_TOL = 1e-9
#: Bruinsma-Steinbuch rounds at most, per point.
MAX_ROUNDS = 30
#: An eigenvector matrix this ill-conditioned is not used: the point's response is solved directly.
MAX_EIGVEC_COND = 1e8


def loop_matrices(
    problem: Problem, C: ArrayLike, W: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Acl = A - B C H``, ``B`` and ``Cc = -C H`` at every row of W (default: the design points)."""
    if problem.discrete:
        raise ProblemError(
            "the input sensitivity is computed in continuous time only for now (the discrete-time peak over the unit "
            "circle is not implemented)"
        )
    C = problem.gain_matrix(C)
    if not np.isfinite(C).all():
        raise ProblemError("the gain has non-finite entries: its sensitivity is not defined")
    if W is None:
        W = problem.points.w
    k = problem.points.w.shape[1]
    try:
        W = np.asarray(W, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError(
            f"W must be plant parameters, a table of numbers with {k} column(s); got {shown(W)}"
        ) from None
    W = W.reshape(0, k) if W.size == 0 else np.atleast_2d(W)
    if W.ndim != 2 or W.shape[1] != k or not np.isfinite(W).all():
        raise ProblemError(
            f"W must be plant parameters, one row per plant with {k} finite column(s) (as the design points' "
            f"Problem.points.w); got "
            f"{'non-finite values' if W.ndim == 2 and W.shape[1] == k else 'shape ' + 'x'.join(map(str, W.shape))}"
        )
    A, B, H = problem.plant.stack(W)
    CH = C[None] @ H
    return A - B @ CH, B, -CH


def sensitivity_peaks(problem: Problem, C: ArrayLike, W: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The peak of the input sensitivity ``||S_u||_inf`` and its frequency at every row of W.

    Parameters
    ----------
    problem : Problem
        Continuous time (a discrete-time problem is refused).
    C : array_like
        The gain (``u = -C y``), m x m'.
    W : array_like, optional
        Plant parameters, one row per plant (default: the design points).

    Returns
    -------
    peaks, frequencies : ndarray (M,)
        ``sup_w sigma_max(S_u(jw))`` (at least 1) and the frequency (rad/s) where it is reached
        (``inf`` where the supremum is the value 1 at infinite frequency). Relative accuracy
        :data:`RTOL` (see the module's docstring): each peak is a value of the response, and the
        bounded-real Hamiltonian certifies that none exceeds it by more than RTOL.

    Raises
    ------
    ProblemError
        If the loop is unstable at some row (its sensitivity has no finite peak there), or
        for a discrete-time problem.
    """
    Acl, B, Cc = loop_matrices(problem, C, W)
    return hinf_peaks(Acl, B, Cc, labels=problem.points.label if W is None else None)


def hinf_peaks(
    A: ArrayLike, B: ArrayLike, Cc: ArrayLike, eps: float = 0.0, labels: Callable[[int], str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The H-infinity norms and peak frequencies of ``G_i = [I + Cc_i (sI - A_i)^{-1} B_i;
    sqrt(eps) (sI - A_i)^{-1} B_i]`` (``eps = 0``: the sensitivity ``(A, B, Cc, I)`` alone), batched.

    A: M x n x n (stable), B: M x n x m, Cc: M x m x n.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Cc = np.asarray(Cc, dtype=float)
    M, n, _ = A.shape
    if M == 0:
        return np.zeros(0), np.zeros(0)
    lam, V = np.linalg.eig(A)
    if not np.isfinite(lam).all() or lam.real.max() >= 0:
        i = int(np.argmax(np.where(np.isfinite(lam.real), lam.real, np.inf).max(axis=1)))
        where = f"design point {i} ({labels(i)})" if labels is not None else f"row {i} of W"
        raise ProblemError(
            f"the closed loop is unstable at {where} (largest real part {lam[i].real.max():+.4g}): the input "
            "sensitivity has no finite peak there"
        )
    resp = _Response(A, B, Cc, eps, lam, V)
    mag = np.abs(lam)
    lo = np.maximum(mag.min(axis=1), 1e-300) * 1e-3
    hi = mag.max(axis=1) * 1e3
    t = np.linspace(0.0, 1.0, GRID)
    grid = np.exp(np.log(lo)[:, None] + t[None, :] * (np.log(hi) - np.log(lo))[:, None])
    w = np.sort(np.concatenate([np.zeros((M, 1)), grid, np.abs(lam.imag), mag], axis=1), axis=1)
    vals = resp.sigma(np.arange(M), w)
    k = np.argmax(vals, axis=1)
    rows = np.arange(M)
    peak, freq = vals[rows, k], w[rows, k]
    # golden section in log w between the grid neighbours of the best grid frequency
    inner = (k > 0) & (freq > 0)
    if inner.any():
        idx = rows[inner]
        kk = k[inner]
        a = np.log(np.maximum(w[idx, kk - 1], lo[idx] * 1e-3))
        b = np.log(w[idx, np.minimum(kk + 1, w.shape[1] - 1)] * (1 + (kk == w.shape[1] - 1) * 9.0))
        p, f = _golden(resp, idx, a, b)
        better = p > peak[idx]
        peak[idx[better]], freq[idx[better]] = p[better], f[better]
    at_inf = peak <= 1.0  # S(inf) = I: the supremum 1, reached at infinite frequency
    peak[at_inf], freq[at_inf] = 1.0, np.inf
    _certify(resp, peak, freq)
    return peak, freq


class Resolvent:
    """``G(s) = P (sI - A)^{-1} Q`` for stacks of A (M x n x n), P (M x p x n) and Q (M x n x q) at
    complex frequencies s (k x F, for the points ``idx``, default all): k x F x p x q. Diagonalised
    once (``A = V diag(lambda) V^{-1}``: O(n p q) per frequency) where the eigenvectors are better
    conditioned than :data:`MAX_EIGVEC_COND`, by linear solves elsewhere."""

    def __init__(
        self, A: np.ndarray, P: np.ndarray, Q: np.ndarray, lam: np.ndarray | None = None, V: np.ndarray | None = None
    ) -> None:
        self.A, self.P, self.Q = A, P, Q
        if lam is None or V is None:
            lam, V = np.linalg.eig(A)
        self.lam = lam
        with np.errstate(all="ignore"):
            cond = np.linalg.cond(V)
        self.direct = ~(np.isfinite(cond) & (cond < MAX_EIGVEC_COND))
        good = ~self.direct
        self.PV = np.zeros(P.shape[:2] + (A.shape[1],), dtype=complex)
        self.VQ = np.zeros(V.shape[:2] + (Q.shape[2],), dtype=complex)
        if good.any():
            self.PV[good] = P[good] @ V[good]
            self.VQ[good] = np.linalg.solve(V[good], Q[good].astype(complex))

    def __call__(self, s: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        idx = np.arange(self.A.shape[0]) if idx is None else idx
        out = np.empty(s.shape + (self.P.shape[1], self.Q.shape[2]), dtype=complex)
        direct = self.direct[idx]
        for sel, by_eig in ((~direct, True), (direct, False)):
            if not sel.any():
                continue
            ii = idx[sel]
            if by_eig:
                D = 1.0 / (s[sel][:, :, None] - self.lam[ii][:, None, :])  # k x F x n
                out[sel] = np.einsum("kpn,kfn,knq->kfpq", self.PV[ii], D, self.VQ[ii])
            else:
                n = self.A.shape[1]
                Ms = s[sel][:, :, None, None] * np.eye(n) - self.A[ii][:, None]
                X = np.linalg.solve(Ms, np.broadcast_to(self.Q[ii][:, None], Ms.shape[:2] + self.Q.shape[1:]))
                out[sel] = self.P[ii][:, None] @ X
        return out


def golden_max(
    f: Callable[[np.ndarray], np.ndarray], a: np.ndarray, b: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Maximise ``f`` (arrays of x -> values, elementwise) over ``[a, b]`` by golden section, every
    element in lockstep: the bracket shrinks by 0.618 per step. Returns the best value and its x."""
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    x1 = b - phi * (b - a)
    x2 = a + phi * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(steps):
        left = f1 > f2  # the maximum is in [a, x2]
        a = np.where(left, a, x1)
        b = np.where(left, x2, b)
        nx1 = np.where(left, b - phi * (b - a), x2)
        nx2 = np.where(left, x1, a + phi * (b - a))
        fn = f(np.where(left, nx1, nx2))
        f1, f2 = np.where(left, fn, f2), np.where(left, f1, fn)
        x1, x2 = nx1, nx2
    take1 = f1 >= f2
    return np.where(take1, f1, f2), np.where(take1, x1, x2)


class _Response:
    """sigma_max of the (augmented) sensitivity at frequencies, for chosen points."""

    def __init__(
        self, A: np.ndarray, B: np.ndarray, Cc: np.ndarray, eps: float, lam: np.ndarray, V: np.ndarray
    ) -> None:
        self.A, self.B, self.Cc, self.eps = A, B, Cc, float(eps)
        M, n, m = B.shape
        # G = [Cc; I] (sI - A)^{-1} B: Cc X and, for the margin eps, X = (sI - A)^{-1} B itself
        P = np.concatenate([Cc, np.broadcast_to(np.eye(n), (M, n, n))], axis=1) if self.eps else Cc
        self.resolvent = Resolvent(A, P, B, lam, V)

    def sigma(self, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
        """sigma_max at the points idx (k,) and frequencies w (k x K)."""
        m = self.B.shape[2]
        G = self.resolvent(1j * np.asarray(w, dtype=float), idx)
        S = G[..., :m, :] + np.eye(m)
        X = G[..., m:, :] if self.eps else None
        if m == 1:
            g = np.abs(S[..., 0, 0]) ** 2
            if X is not None:
                g = g + self.eps * (np.abs(X[..., 0]) ** 2).sum(axis=-1)
        else:
            Gs = np.swapaxes(S.conj(), -1, -2) @ S
            if X is not None:
                Gs = Gs + self.eps * (np.swapaxes(X.conj(), -1, -2) @ X)
            g = np.linalg.eigvalsh(Gs)[..., -1]
        return np.sqrt(np.maximum(g, 0.0))

    def hamiltonian_axis(self, idx: np.ndarray, level: np.ndarray) -> list[np.ndarray]:
        """The frequencies where ``sigma_max = level`` (imaginary eigenvalues of the bounded-real
        Hamiltonian at that level), per point of idx."""
        A, B, Cc = self.A[idx], self.B[idx], self.Cc[idx]
        n = A.shape[1]
        r = (level**2 - 1.0)[:, None, None]
        F = A + B @ Cc / r
        G = B @ np.swapaxes(B, 1, 2) / r
        Qt = np.swapaxes(Cc, 1, 2) @ Cc * (1.0 + 1.0 / r) + self.eps * np.eye(n)
        Ham = np.block([[F, G], [-Qt, -np.swapaxes(F, 1, 2)]])
        ev = np.linalg.eigvals(Ham)
        size = np.abs(Ham).sum(axis=(1, 2)) / (2 * n) + 1.0
        out = []
        for q in range(len(idx)):
            e = ev[q]
            on = np.abs(e.real) <= AXIS_TOL * (size[q] + np.abs(e))
            out.append(np.unique(np.abs(e[on].imag)))
        return out


def _golden(resp: _Response, idx: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Maximise sigma over log w in [a, b] per point (golden section); returns (value, frequency)."""
    value, x = golden_max(lambda x: resp.sigma(idx, np.exp(x)[:, None])[:, 0], a, b, GOLDEN_STEPS)
    return value, np.exp(x)


def _certify(resp: _Response, peak: np.ndarray, freq: np.ndarray) -> None:
    """Raise each peak until the bounded-real Hamiltonian at ``peak (1 + RTOL)`` has no imaginary
    eigenvalue (Bruinsma-Steinbuch: the frequencies where the response crosses the level, and the
    midpoints between them, are evaluated); in place."""
    todo = np.arange(peak.size)
    for _ in range(MAX_ROUNDS):
        if todo.size == 0:
            return
        crossings = resp.hamiltonian_axis(todo, peak[todo] * (1 + RTOL))
        nxt = []
        for q, i in enumerate(todo):
            ws = crossings[q]
            if ws.size == 0:
                continue
            cand = np.concatenate([ws, 0.5 * (ws[1:] + ws[:-1])]) if ws.size > 1 else ws
            v = resp.sigma(np.array([i]), cand[None, :])[0]
            j = int(np.argmax(v))
            if v[j] > peak[i] * (1 + RTOL):
                peak[i], freq[i] = v[j], cand[j]
                nxt.append(i)
            # else: eigenvalues on the axis in rounding only (the response does not exceed the level)
        todo = np.array(nxt, dtype=int)


def brl_certificate(A: np.ndarray, B: np.ndarray, Cc: np.ndarray, gamma: float, eps: float) -> np.ndarray | None:
    """The stabilizing solution P of the strict bounded-real Riccati equation of ``(A, B, Cc, I)``,

        A' P + P A + Cc' Cc + eps I + (P B + Cc')(B' P + Cc) / (gamma^2 - 1) = 0,

    or None when there is none (when ``||[S; sqrt(eps) (sI - A)^{-1} B]||_inf >= gamma``). One plant."""
    n, m = B.shape
    r = gamma**2 - 1.0
    try:  # scipy's solver takes the indefinite weight -r I: its stable invariant subspace is the same
        P = solve_continuous_are(A, B, Cc.T @ Cc + eps * np.eye(n), -r * np.eye(m), s=Cc.T)
    except (np.linalg.LinAlgError, ValueError):
        return None
    P = 0.5 * (P + P.T)
    if not np.isfinite(P).all():
        return None
    # with Hamiltonian eigenvalues on the axis (gamma at or below the peak) the solver may still return a
    # matrix: neither stabilizing nor a solution; refused by its residual and its closed loop
    PBC = P @ B + Cc.T
    terms = (A.T @ P, Cc.T @ Cc + eps * np.eye(n), PBC @ PBC.T / r)
    res = terms[0] + terms[0].T + terms[1] + terms[2]
    size = sum(np.abs(t).max() for t in terms)
    loop = np.linalg.eigvals(A + B @ PBC.T / r)
    if np.abs(res).max() > 1e-8 * size or loop.real.max() >= -1e-9 * (1 + np.abs(loop).max()):
        return None
    return P


def guaranteed_margins(gamma: float) -> dict:
    """What ``||S_u||_inf <= gamma`` guarantees at the plant input (disk margins, every channel at once):
    a gain factor in ``[gamma / (gamma + 1), gamma / (gamma - 1)]`` and a phase of
    ``2 arcsin(1 / (2 gamma))``."""
    g = float(gamma)
    if not g > 1:
        raise ProblemError(f"a sensitivity peak is at least 1; got {g!r}")
    lower, upper = g / (g + 1), g / (g - 1)
    return {
        "gain_lower": lower,
        "gain_upper": upper,
        "gain_lower_db": float(20 * np.log10(lower)),
        "gain_upper_db": float(20 * np.log10(upper)),
        "phase_deg": float(np.degrees(2 * np.arcsin(min(1.0, 1 / (2 * g))))),
    }


def describe_record(record: dict) -> list[str]:
    """The text report's lines for ``Result.checks["sensitivity"]``
    (:func:`mecc_nlp.analysis.verify.sensitivity_record`)."""
    g, worst = record["gamma"], record["worst_peak"]
    verdict = "met" if record["met"] else "NOT met"
    f = record["worst_frequency"]
    at = "infinite frequency" if not np.isfinite(f) else f"{f:.4g} rad/s"
    lines = [
        f"  input sensitivity ||(I + L)^-1||_inf <= {g:g} (max_sensitivity): {verdict}; worst design-point peak "
        f"{worst:.7g} at point {record['worst_point']} ({record['worst_label']}), {at}"
    ]
    for what, key, level in (("gamma", "guaranteed_margins", g), ("the worst peak", "achieved_margins", worst)):
        m = record.get(key)
        if m and (key == "guaranteed_margins" or worst < (1 - 1e-3) * g):  # the worst peak's when it differs
            lines.append(
                f"  margins guaranteed at the plant input by {what} = {level:.4g} (disk, every input at once): gain "
                f"x{m['gain_lower']:.3g} to x{m['gain_upper']:.3g} ({m['gain_lower_db']:+.1f} dB, "
                f"{m['gain_upper_db']:+.1f} dB), phase +-{m['phase_deg']:.1f} deg"
            )
    return lines
