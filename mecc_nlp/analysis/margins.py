"""Classical loop margins at the plant input, defined so that they hold for unstable open loops too.

The loop is broken at the plant input u of ``x' = A x + B u, y = H x, u = -C y``: its return
ratio is ``L(s) = C H (sI - A)^{-1} B`` (one input; issue 18, item 1). For a stabilizing gain:

- **gain margins**: the real factors k nearest to 1 above (``upper``) and below (``lower``)
  for which the loop closed with ``k C`` has a pole on the imaginary axis. They are the real
  generalized eigenvalues of the pencil ``(A (+) A, b c (+) b c)`` (``(+)`` the Kronecker sum:
  ``A - k b c`` has eigenvalues ``lambda, -lambda`` exactly when ``(A - k b c) (+) (A - k b c)``
  is singular, and that matrix is affine in k), kept where ``A - k b c`` really has an
  eigenvalue on the axis. None above means no finite upper margin (the loop stays stable for
  every larger gain); a lower factor at or below 0 means the gain can be cut to zero and past.
- **phase margin**: the smallest phase rotation ``|phi|`` for which the loop closed with
  ``exp(-j phi) C`` has a pole on the axis, taken over the gain crossovers ``|L(j w)| = 1``,
  found as the imaginary eigenvalues of the Hamiltonian ``[[A, b b'], [-c' c, -A']]``.
- **delay margin**: the smallest ``phi_k / w_k`` over those crossovers (a pure delay tau
  rotates the loop by ``w tau`` at w).

Open-loop stability is not assumed anywhere: the margins are the distances, in gain and in
phase, to the first closed-loop pole on the imaginary axis. In discrete time the same holds
with the unit circle (not implemented yet: refused).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from mecc_nlp.analysis.sensitivity import Resolvent, golden_max, hinf_peaks
from mecc_nlp.errors import ProblemError

if TYPE_CHECKING:
    from mecc_nlp.model.problem import Problem

#: An eigenvalue counts as on the imaginary axis within this (relative to the plant's scale).
AXIS_TOL = 1e-7
#: Gain factors beyond this (120 dB) are no margin: there the closed-loop poles sit at the loop's
#: zeros and a zero on the axis would read as a crossing in rounding.
MAX_FACTOR = 1e6
#: A factor is a crossing when the loop is stable on its side of it and unstable on the other,
#: this far (relative) away.
CROSS_STEP = 1e-6


@dataclass(frozen=True)
class Margins:
    """One loop's margins (see the module): factors, radians, seconds, rad/s; None where there is none."""

    gain_upper: float | None  # the smallest factor k > 1 with a pole on the axis
    gain_lower: float | None  # the largest factor k < 1 with a pole on the axis (<= 0: none above zero)
    w_gain_upper: float | None
    w_gain_lower: float | None
    phase: float | None  # radians
    w_phase: float | None
    delay: float | None  # seconds

    @staticmethod
    def db(k: float | None) -> float | None:
        """A gain factor in dB (None for none, -inf for a factor at or below 0)."""
        if k is None:
            return None
        return float(20 * np.log10(k)) if k > 0 else float("-inf")


def _axis_frequency(M: np.ndarray, scale: float) -> float | None:
    """|Im| of the eigenvalue of M nearest the imaginary axis if it lies on it, else None."""
    ev = np.linalg.eigvals(M)
    i = int(np.argmin(np.abs(ev.real)))
    return float(abs(ev[i].imag)) if abs(ev[i].real) <= AXIS_TOL * scale else None


def siso_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> Margins:
    """The margins of the loop ``x' = A x + b u, u = -c x`` broken at u (b: n, c: n).

    ``A - b c`` must be stable (the nominal closed loop); the open loop A need not be.
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float).reshape(1, -1)
    c = np.asarray(c, dtype=float).reshape(1, -1)
    out = siso_margins_batch(A[None], b, c)
    vals = []
    for name in Margins.__dataclass_fields__:
        v = float(out[name][0])
        vals.append(None if np.isnan(v) else v)
    return Margins(*vals)


def _gather_min(
    index: np.ndarray, values: np.ndarray, extra: np.ndarray, M: int, largest: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Per point (0..M-1): the smallest (largest) of ``values`` with that ``index``, and its ``extra``
    (NaN where the point has none)."""
    best = np.full(M, np.nan)
    other = np.full(M, np.nan)
    if index.size:
        order = np.lexsort((-values if largest else values, index))
        first = np.ones(order.size, dtype=bool)
        first[1:] = index[order][1:] != index[order][:-1]
        sel = order[first]
        best[index[sel]] = values[sel]
        other[index[sel]] = extra[sel]
    return best, other


def _antisymmetric_basis(n: int) -> np.ndarray:
    """An orthonormal basis of the antisymmetric n x n matrices, as columns of vec (row-major)."""
    cols = []
    for i in range(n):
        for j in range(i + 1, n):
            V = np.zeros((n, n))
            V[i, j], V[j, i] = 1 / np.sqrt(2), -1 / np.sqrt(2)
            cols.append(V.ravel())
    return np.array(cols).T if cols else np.zeros((n * n, 0))


def siso_margins_batch(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> dict:
    """:func:`siso_margins` of M loops at once (A: M x n x n, b and c: M x n), as arrays of M (NaN:
    none), keyed by the fields of :class:`Margins`.

    The gain factors: with ``A - k b c = Acl - (k - 1) b c`` (``Acl = A - b c`` stable), a pole
    reaches the axis at 0 when ``det(Acl - d b c) = det(Acl) (1 - d c Acl^{-1} b) = 0``, so at
    ``d = 1 / (c Acl^{-1} b)``, and a pair reaches it at +-j w when two eigenvalues sum to zero:
    when the Kronecker sum ``X (+) X`` restricted to antisymmetric matrices (``V -> X V + V X'``,
    eigenvalues ``lambda_i + lambda_j``, i < j; size n(n-1)/2) is singular. That restriction is
    affine in d and invertible at d = 0, so ``1 / d`` are the eigenvalues of ``T(Acl)^{-1} T(b c)``:
    one batched standard eigenproblem for all points.
    """
    A = np.asarray(A, dtype=float)
    M, n, _ = A.shape
    bc = b[:, :, None] * c[:, None, :]
    Acl = A - bc
    if M and np.linalg.eigvals(Acl).real.max() >= 0:
        raise ProblemError("margins need a stable nominal closed loop (A - B C H)")
    scale = np.maximum(1.0, np.maximum(np.abs(A).max(axis=(1, 2)), np.abs(bc).max(axis=(1, 2))))
    E = _antisymmetric_basis(n)  # n^2 x n(n-1)/2, orthonormal

    def restricted(X: np.ndarray) -> np.ndarray:  # V -> X V + V X' on the antisymmetric V, in the basis E
        XV = np.einsum("mij,jkq->mikq", X, E.reshape(n, n, -1))  # X V for every basis V
        LV = XV - np.transpose(XV, (0, 2, 1, 3))  # V X' = -(X V)' for an antisymmetric V
        return np.einsum("ikp,mikq->mpq", E.reshape(n, n, -1), LV)

    zero = np.einsum("mi,mi->m", c, np.linalg.solve(Acl, b[:, :, None])[:, :, 0]) if M else np.zeros(0)
    mus = [zero[:, None]]
    if n > 1 and M:
        mus.append(np.linalg.eigvals(np.linalg.solve(restricted(Acl), restricted(bc))))
    mu = np.concatenate(mus, axis=1) if M else np.zeros((0, 1))
    real = (np.abs(mu.imag) <= 1e-8 * np.maximum(np.abs(mu), 1e-300)) & (mu.real != 0)
    with np.errstate(divide="ignore"):
        k_all = 1.0 + 1.0 / np.where(real, mu.real, np.inf)
    keep = real & (np.abs(k_all) <= MAX_FACTOR) & (k_all != 1)
    pt, col = np.nonzero(keep)
    ks = k_all[pt, col]
    # a candidate counts where A - k b c really has an eigenvalue on the axis, and the loop crosses there
    ev = np.linalg.eigvals(A[pt] - ks[:, None, None] * bc[pt]) if ks.size else np.zeros((0, n))
    j = np.argmin(np.abs(ev.real), axis=1) if ks.size else np.zeros(0, dtype=int)
    near = ev[np.arange(ks.size), j]
    on_axis = np.abs(near.real) <= AXIS_TOL * scale[pt] * np.maximum(1.0, np.abs(ks))
    d = CROSS_STEP * np.maximum(1.0, np.abs(ks))

    def absc(kk: np.ndarray) -> np.ndarray:
        if not kk.size:
            return np.zeros(0)
        return np.linalg.eigvals(A[pt] - kk[:, None, None] * bc[pt]).real.max(axis=1)

    below, above = absc(ks - d), absc(ks + d)
    w_axis = np.abs(near.imag)
    is_up = on_axis & (ks > 1) & (below < 0) & (above > 0)
    is_lo = on_axis & (ks < 1) & (above < 0) & (below > 0)
    up, w_up = _gather_min(pt[is_up], ks[is_up], w_axis[is_up], M)
    lo, w_lo = _gather_min(pt[is_lo], ks[is_lo], w_axis[is_lo], M, largest=True)
    # phase: gain crossovers |L(jw)| = 1, imaginary eigenvalues of the Hamiltonian
    Ham = np.zeros((M, 2 * n, 2 * n))
    Ham[:, :n, :n] = A
    Ham[:, :n, n:] = b[:, :, None] * b[:, None, :]
    Ham[:, n:, :n] = -c[:, :, None] * c[:, None, :]
    Ham[:, n:, n:] = -np.transpose(A, (0, 2, 1))
    hv = np.linalg.eigvals(Ham) if M else np.zeros((0, 2 * n))
    hp, hc = np.nonzero(np.abs(hv.real) <= AXIS_TOL * scale[:, None])
    ws = np.abs(hv[hp, hc].imag)
    if ws.size:
        Z = 1j * ws[:, None, None] * np.eye(n) - A[hp]
        L = np.einsum("mi,mi->m", c[hp], np.linalg.solve(Z, b[hp][:, :, None].astype(complex))[:, :, 0])
    else:
        L = np.zeros(0, dtype=complex)
    good = np.isfinite(L) & (np.abs(np.abs(L) - 1) <= 1e-6)
    phi = np.angle(-L)  # the rotation exp(-j phi) L = -1
    pm, wpm = _gather_min(hp[good], np.abs(phi[good]), ws[good], M)
    pos = good & (ws > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(phi >= 0, phi, phi + 2 * np.pi) / ws  # a delay tau rotates L by exp(-j w tau)
    delay, _ = _gather_min(hp[pos], tau[pos], ws[pos], M)
    return {
        "gain_upper": up,
        "gain_lower": lo,
        "w_gain_upper": w_up,
        "w_gain_lower": w_lo,
        "phase": pm,
        "w_phase": wpm,
        "delay": delay,
    }


def plant_inputs(problem: Problem) -> list[int]:
    """The inputs at which the loop is broken: every input, or a compensator design's plant inputs
    (its extra inputs, the compensator's state derivatives, are internal to the controller)."""
    extra = int(getattr(problem.plant.model, "internal_inputs", 0) or 0)  # a compensator's (Augmented)
    return list(range(problem.n_inputs - extra))


def _check_kind(problem: Problem) -> None:
    if problem.discrete:
        raise ProblemError(
            "loop margins are computed in continuous time here (the unit circle is not implemented yet); "
            "check a discrete design's margins on its continuous plant"
        )


def _channel_margins(A: np.ndarray, B: np.ndarray, CH: np.ndarray, k: int) -> dict:
    """:func:`siso_margins_batch` of the loop broken at input k with the other inputs' loops closed
    (``A - B_rest (C H)_rest``): loop at a time."""
    rest = [j for j in range(B.shape[2]) if j != k]
    Ak = A - B[:, :, rest] @ CH[:, rest, :] if rest else A
    return siso_margins_batch(Ak, B[:, :, k], CH[:, k, :])


def loop_margins(problem: Problem, C: Any, W: np.ndarray | None = None, *, channel: int = 0) -> list[Margins]:
    """:func:`siso_margins` of the loop broken at plant input ``channel`` (the other inputs' loops
    closed: loop at a time) at every row of W (default: the design points) for the gain C."""
    _check_kind(problem)
    chans = plant_inputs(problem)
    if channel not in chans:
        raise ProblemError(f"channel {channel!r} is not a plant input of this problem (give one of {chans})")
    C = problem.gain_matrix(C)
    A, B, H = problem.plant.stack(problem.points.w if W is None else np.atleast_2d(W))
    CH = C @ H  # N x m x n
    out = _channel_margins(A, B, CH, channel)
    names = list(Margins.__dataclass_fields__)
    return [Margins(*(None if np.isnan(out[k][i]) else float(out[k][i]) for k in names)) for i in range(A.shape[0])]


# ---------------------------------------------------------------------------------------------
# Disk margins and the input sensitivity, from batched frequency responses
# ---------------------------------------------------------------------------------------------

#: Log-spaced frequencies per point, from FREQ_DECADES decades below the slowest closed-loop pole to
#: FREQ_DECADES above the fastest; every pole's ``|Im|`` and modulus are added (a resonant peak sits
#: near a lightly damped pole's frequency).
FREQ_POINTS = 160
FREQ_DECADES = 2.0
#: Golden-section steps refining each peak between its grid neighbours: the bracket shrinks by
#: 0.618^REFINE_STEPS (about 4e-9 of a grid step); the peak value, where the function is smooth,
#: is then exact to rounding.
REFINE_STEPS = 40


def _frequencies(lam: np.ndarray) -> np.ndarray:
    """Per point (M x n eigenvalues): the sorted frequencies of its grid (M x F), log-spaced around
    its closed-loop poles plus their |Im| and moduli."""
    mag = np.abs(lam)
    pos = np.where(mag > 0, mag, np.nan)
    lo = np.nanmin(pos, axis=1, initial=np.inf)
    hi = np.nanmax(pos, axis=1, initial=0.0)
    lo = np.where(np.isfinite(lo), lo, 1.0)
    hi = np.where(hi > 0, hi, 1.0)
    t = np.linspace(0.0, 1.0, FREQ_POINTS)
    a, b = np.log10(lo) - FREQ_DECADES, np.log10(hi) + FREQ_DECADES
    grid = 10.0 ** (a[:, None] + (b - a)[:, None] * t[None, :])
    extra = np.concatenate([np.abs(lam.imag), mag], axis=1)
    extra = np.where(extra > 0, extra, grid[:, :1])
    return np.sort(np.concatenate([np.zeros((lam.shape[0], 1)), grid, extra], axis=1), axis=1)


def _osborne(M: np.ndarray, sweeps: int = 8) -> np.ndarray:
    """The largest singular value of ``D M D^{-1}`` for Osborne's balancing diagonal D (batched over
    the leading axes of the m x m matrices M): an upper bound of the structured singular value of M
    for independent complex scalar perturbations of each loop (any positive diagonal D gives one)."""
    m = M.shape[-1]
    if m == 1:
        return np.abs(M[..., 0, 0])
    A = np.abs(M)
    d = np.ones(M.shape[:-1])
    off = 1.0 - np.eye(m)
    for _ in range(sweeps):
        for k in range(m):
            row = (A[..., k, :] * off[k] * d / d[..., k : k + 1]).sum(-1)  # |M_kj| d_j / d_k, j != k
            col = (A[..., :, k] * off[:, k] * d[..., k : k + 1] / d).sum(-1)  # |M_jk| d_k / d_j
            with np.errstate(all="ignore"):
                f = np.sqrt(np.where((row > 0) & (col > 0), row / col, 1.0))
            d[..., k] = d[..., k] * np.where(np.isfinite(f) & (f > 0), f, 1.0)
    scaled = M * (d[..., None, :] / d[..., :, None])  # D^{-1} M D, D = diag(d): entries M_ij d_j / d_i
    return np.linalg.norm(scaled, ord=2, axis=(-2, -1))


@dataclass(frozen=True)
class DiskField:
    """Per point (arrays of M): the input sensitivity's peak and the disk margins (balanced disk,
    sigma = 0) of the loop broken at the plant inputs, with the frequencies of the peaks.

    ``disk_loop``: loop at a time (each input perturbed alone, the others' loops closed), the smallest
    over the inputs; ``disk_multi`` and ``disk_multi_upper``: all inputs perturbed at once and
    independently, a guaranteed value (from an upper bound of the structured singular value by
    diagonal scaling) and an upper limit (from its spectral-radius lower bound on the frequency
    grid): the true multiloop disk margin lies between them. One input: all three are equal.
    """

    sensitivity_peak: np.ndarray
    w_sensitivity: np.ndarray
    disk_loop: np.ndarray
    w_disk_loop: np.ndarray
    disk_multi: np.ndarray
    w_disk_multi: np.ndarray
    disk_multi_upper: np.ndarray


def _peaks(
    fun: Callable[[np.ndarray], np.ndarray], resolvent: Resolvent, freqs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The peak over frequency of ``fun(G(j w))`` (per point, M x F -> values) on each point's
    grid, refined by golden section between the grid neighbours of the largest grid value."""
    vals = fun(resolvent(1j * freqs))
    M, F = freqs.shape
    k = np.argmax(vals, axis=1)
    rows = np.arange(M)
    wk = freqs[rows, k]
    # the bracket: the nearest grid frequencies strictly below and above (the grid repeats some)
    a = np.where(freqs < wk[:, None], freqs, -np.inf).max(axis=1)
    b = np.where(freqs > wk[:, None], freqs, np.inf).min(axis=1)
    a, b = np.where(np.isfinite(a), a, wk), np.where(np.isfinite(b), b, wk)
    best_v, best_w = vals[rows, k], wk

    def at(x: np.ndarray) -> np.ndarray:
        return fun(resolvent(1j * x[:, None]))[:, 0]

    v, x = golden_max(at, a, b, REFINE_STEPS)
    better = v > best_v
    best_v, best_w = np.where(better, v, best_v), np.where(better, x, best_w)
    # the supremum may be the limit at infinite frequency (G strictly proper: G(j inf) = 0)
    p, q = resolvent.P.shape[1], resolvent.Q.shape[2]
    at_inf = fun(np.zeros((M, 1, p, q), dtype=complex))[:, 0]
    better = at_inf > best_v
    return np.where(better, at_inf, best_v), np.where(better, np.inf, best_w)


def disk_field(Acl: np.ndarray, B: np.ndarray, CH: np.ndarray, channels: list[int] | None = None) -> DiskField:
    """:class:`DiskField` of stable closed loops ``Acl = A - B C H`` (M x n x n; B: M x n x m; CH = C H:
    M x m x n), the loop broken at the inputs ``channels`` (default all).

    The input sensitivity ``S(s) = I - C H (s I - Acl)^{-1} B`` maps a disturbance at the inputs to
    the inputs; with ``Mx = S - I / 2`` the balanced disk margin is ``1 / peak mu(Mx)``: every
    simultaneous gain and phase change ``f`` of the loops in the disk ``|(f - 1) / (f + 1)| < alpha / 2``
    leaves the loop stable. The disk margins' peaks are found on each point's frequency grid
    (:func:`_frequencies`) and refined by golden section (:data:`REFINE_STEPS`): a peak narrower than
    the grid's spacing away from every closed-loop pole frequency could be missed. The sensitivity's
    peak is :func:`mecc_nlp.analysis.sensitivity.hinf_peaks`'s, certified by the bounded-real
    Hamiltonian to a relative 1e-6.
    """
    chans = list(range(B.shape[2])) if channels is None else list(channels)
    Bk, Ck = B[:, :, chans], CH[:, chans, :]
    res = Resolvent(Acl, Ck, Bk)
    freqs = _frequencies(res.lam)
    eye = np.eye(len(chans))

    def loop(G: np.ndarray) -> np.ndarray:
        d = np.diagonal(G, axis1=-2, axis2=-1)
        return np.abs(0.5 - d).max(axis=-1)  # |S_kk - 1/2|, S_kk = 1 - G_kk

    def multi(G: np.ndarray) -> np.ndarray:
        return _osborne(0.5 * eye - G)

    s_pk, s_w = hinf_peaks(Acl, Bk, -Ck)  # certified by the bounded-real Hamiltonian (relative 1e-6)
    l_pk, l_w = _peaks(loop, res, freqs)
    if len(chans) == 1:
        m_pk, m_w, lower = l_pk, l_w, l_pk
    else:
        m_pk, m_w = _peaks(multi, res, freqs)
        Mx = 0.5 * eye - res(1j * freqs)
        lower = np.abs(np.linalg.eigvals(Mx)).max(axis=-1).max(axis=1)  # rho <= mu at every frequency

    def alpha(peak: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.where(peak > 0, 1.0 / peak, np.inf)

    return DiskField(s_pk, s_w, alpha(l_pk), l_w, alpha(m_pk), m_w, alpha(np.maximum(lower, 1e-300)))


def disk_gains(alpha: float) -> tuple[float, float, float]:
    """The gain factors (lower, upper) and the phase (radians) a balanced disk margin alpha
    guarantees: ``(1 -+ alpha/2) / (1 +- alpha/2)`` and ``2 atan(alpha / 2)`` (upper inf from alpha >= 2)."""
    a = float(alpha) / 2.0
    upper = (1 + a) / (1 - a) if a < 1 else float("inf")
    return (1 - a) / (1 + a) if a < 1 else 0.0, upper, 2.0 * float(np.arctan(a))


# ---------------------------------------------------------------------------------------------
# All margins at many points, and the worst over the envelope
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MarginField:
    """Per point (arrays of M, NaN where the closed loop is unstable): the classical margins, the
    worst over the plant inputs loop at a time, in dB and degrees (inf: none, the loop never
    crosses), the delay margin (s), and the disk margins and sensitivity peak (:class:`DiskField`)."""

    gain_upper_db: np.ndarray  # 20 log10 of the smallest destabilising factor above 1
    gain_lower_db: np.ndarray  # -20 log10 of the largest destabilising factor below 1 (inf: none above 0)
    phase_deg: np.ndarray
    delay: np.ndarray
    disk: DiskField
    stable: np.ndarray  # bool
    #: The frequencies (rad/s) of the crossings: the closed-loop pole on the axis at the gain margins,
    #: the gain crossover of the phase margin (NaN where there is none).
    w_gain_upper: np.ndarray | None = None
    w_gain_lower: np.ndarray | None = None
    w_phase: np.ndarray | None = None

    def values(self, kind: str) -> np.ndarray:
        """The per-point values of a margin of :data:`MARGIN_KINDS`."""
        return getattr(self.disk, kind) if hasattr(self.disk, kind) else getattr(self, kind)

    def frequency(self, kind: str) -> np.ndarray | None:
        """The per-point frequency of a margin of :data:`MARGIN_KINDS` (None for the delay margin)."""
        return {
            "gain_upper_db": self.w_gain_upper,
            "gain_lower_db": self.w_gain_lower,
            "phase_deg": self.w_phase,
            "disk_loop": self.disk.w_disk_loop,
            "disk_multi": self.disk.w_disk_multi,
            "sensitivity_peak": self.disk.w_sensitivity,
        }.get(kind)


#: Points per batch of :func:`margins_at` at n = 5, scaled by 25 / n^2 for larger plants (a point
#: takes about 16 (FREQ_POINTS + 2n + 1) m^2 bytes of frequency responses and 16 n^4 of Kronecker
#: sums: about 20 MB per batch at n = 5, 100 MB at n = 15).
MARGIN_CHUNK = 2_048


def margins_at(problem: Problem, C: Any, W: np.ndarray, stacks: Sequence[np.ndarray] | None = None) -> MarginField:
    """:class:`MarginField` of the gain C at the rows of W (plant parameters), in batches of
    :data:`MARGIN_CHUNK` points, a thread per core (numpy's LAPACK calls release the GIL).
    ``stacks``: the plant's (A, B, H) at those rows when the caller has them already (the
    post-check keeps an expensive plant's), so that the plant is not evaluated again."""
    _check_kind(problem)
    C = problem.gain_matrix(C)
    W = np.atleast_2d(np.asarray(W, dtype=float))
    chans = plant_inputs(problem)
    M = W.shape[0]

    def at(lo: int, hi: int) -> Sequence[np.ndarray]:
        return problem.plant.stack(W[lo:hi]) if stacks is None else [S[lo:hi] for S in stacks]

    chunk = max(64, MARGIN_CHUNK * 25 // max(25, problem.n_states**2))
    if M <= chunk:
        return _margins_batch(at(0, M), C, chans)
    import os
    from concurrent.futures import ThreadPoolExecutor

    bounds = list(range(0, M, chunk)) + [M]
    safe = stacks is not None or problem.plant.thread_safe  # a user's Python plant is evaluated in this thread

    def one(lo: int, hi: int, given: Any = None) -> MarginField:
        return _margins_batch(given if given is not None else at(lo, hi), C, chans)

    workers = max(1, min(os.cpu_count() or 1, 8))
    with ThreadPoolExecutor(workers) as pool:
        futures = [
            pool.submit(one, lo, hi) if safe else pool.submit(one, lo, hi, at(lo, hi))
            for lo, hi in zip(bounds[:-1], bounds[1:])
        ]
        parts = [f.result() for f in futures]
    cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in MarginField.__dataclass_fields__ if k != "disk"}
    disk = DiskField(**{k: np.concatenate([getattr(p.disk, k) for p in parts]) for k in DiskField.__dataclass_fields__})
    return MarginField(disk=disk, **cat)


def _margins_batch(stacks: Sequence[np.ndarray], C: np.ndarray, chans: list[int]) -> MarginField:
    A, B, H = stacks
    CH = C @ H
    Acl = A - B @ CH
    M = A.shape[0]
    stable = np.linalg.eigvals(Acl).real.max(axis=1) < 0
    up = np.full(M, np.inf)
    lo, ph, de = up.copy(), up.copy(), up.copy()
    wu, wl, wp = (np.full(M, np.nan) for _ in range(3))
    idx = np.flatnonzero(stable)
    for k in chans:  # loop at a time: input k's loop broken, the other inputs' loops closed
        m = _channel_margins(A[idx], B[idx], CH[idx], k)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(np.isnan(m["gain_upper"]), np.inf, 20 * np.log10(m["gain_upper"]))
            lw = np.where(np.isnan(m["gain_lower"]) | (m["gain_lower"] <= 0), np.inf, -20 * np.log10(m["gain_lower"]))
        p = np.where(np.isnan(m["phase"]), np.inf, np.rad2deg(m["phase"]))
        d = np.where(np.isnan(m["delay"]), np.inf, m["delay"])
        for arr, warr, new, wnew in (
            (up, wu, u, m["w_gain_upper"]),
            (lo, wl, lw, m["w_gain_lower"]),
            (ph, wp, p, m["w_phase"]),
        ):
            better = new < arr[idx]
            arr[idx[better]] = new[better]
            warr[idx[better]] = wnew[better]
        de[idx] = np.minimum(de[idx], d)
    for arr in (up, lo, ph, de):
        arr[~stable] = np.nan
    nan = np.full(M, np.nan)
    if idx.size:
        part = disk_field(Acl[idx], B[idx], CH[idx], chans)
        fields = {}
        for name in DiskField.__dataclass_fields__:
            full = nan.copy()
            full[idx] = getattr(part, name)
            fields[name] = full
        disk = DiskField(**fields)
    else:
        disk = DiskField(*(nan.copy() for _ in DiskField.__dataclass_fields__))
    return MarginField(up, lo, ph, de, disk, stable, wu, wl, wp)


#: A margin requirement counts as met within this relative amount: the sensitivity bound of the
#: NLP is verified at its design points to 2e-6 (mecc_nlp.analysis.verify), the peaks are accurate
#: to 1e-6, and a design point on the post-check grid must not fail by rounding.
MARGIN_RTOL = 2e-6

#: Spec field -> (the margins of MARGIN_KINDS it bounds, unit, larger is better).
MARGIN_REQUIREMENTS = {
    "gain_margin_db": (("gain_upper_db", "gain_lower_db"), " dB", True),
    "phase_margin_deg": (("phase_deg",), " deg", True),
    "delay_margin": (("delay",), " s", True),
    "disk_margin": (("disk_multi",), "", True),
    "max_sensitivity": (("sensitivity_peak",), "", False),
}


def requirements(spec: Any) -> dict[str, tuple[float, str, bool]]:
    """The margin requirements a spec (a :class:`mecc_nlp.Spec`) sets: margin kind of
    :data:`MARGIN_KINDS` -> (the value required, its unit, whether larger is better)."""
    out: dict[str, tuple[float, str, bool]] = {}
    if spec is None:
        return out
    for name, (kinds, unit, larger) in MARGIN_REQUIREMENTS.items():
        need = getattr(spec, name)
        if need is not None:
            out.update({kind: (float(need), unit, larger) for kind in kinds})
    return out


def meets(value: float, need: float, larger: bool) -> bool:
    """Whether a margin meets its requirement, within :data:`MARGIN_RTOL`."""
    return value >= need * (1 - MARGIN_RTOL) if larger else value <= need * (1 + MARGIN_RTOL)


#: What each margin is called in reports and JSON, and its unit.
MARGIN_KINDS = {
    "gain_upper_db": ("upper gain margin", "dB"),
    "gain_lower_db": ("lower gain margin", "dB"),
    "phase_deg": ("phase margin", "deg"),
    "delay": ("delay margin", "s"),
    "disk_loop": ("disk margin, loop at a time", ""),
    "disk_multi": ("disk margin, all loops at once (guaranteed)", ""),
    "sensitivity_peak": ("peak input sensitivity", ""),
}


@dataclass(frozen=True)
class EnvelopeMargins:
    """The margins of a gain over a grid of the envelope: the worst of each and where (coordinates),
    and the per-point field (:class:`MarginField`) for maps and refinement.

    ``worst[kind] = (value, coords)``, kinds of :data:`MARGIN_KINDS`; the value is the smallest
    margin (the largest sensitivity peak) over the stable grid points, inf where no point has one
    (the loop never crosses), None where no point is stable."""

    n_points: int
    coords: np.ndarray
    field: MarginField
    worst: dict
    names: tuple = ()
    units: tuple = ()
    inputs: int = 1
    #: kind -> the frequency (rad/s) of the worst point's margin (None: none, or the delay margin)
    frequency: dict | None = None
    #: kind -> how the report names the worst point (default: its coordinates with their units)
    labels: dict | None = None

    # the classical margins as gain factors (the form of siso_margins), for callers that want them
    @property
    def gain_upper(self) -> float | None:
        """The smallest upward gain margin on the grid as a factor (above 1), or None."""
        v = self.worst["gain_upper_db"][0]
        return None if v is None or not np.isfinite(v) else float(10 ** (v / 20))

    @property
    def gain_upper_at(self) -> tuple[float, ...] | None:
        """Where the smallest upward gain margin is (envelope coordinates), or None."""
        return self.worst["gain_upper_db"][1] if self.gain_upper is not None else None

    @property
    def gain_lower(self) -> float | None:
        """The smallest downward gain margin on the grid as a factor (below 1), or None."""
        v = self.worst["gain_lower_db"][0]
        return None if v is None or not np.isfinite(v) else float(10 ** (-v / 20))

    @property
    def gain_lower_at(self) -> tuple[float, ...] | None:
        """Where the smallest downward gain margin is (envelope coordinates), or None."""
        return self.worst["gain_lower_db"][1] if self.gain_lower is not None else None

    @property
    def phase(self) -> float | None:
        """The smallest phase margin on the grid in radians, or None."""
        v = self.worst["phase_deg"][0]
        return None if v is None or not np.isfinite(v) else float(np.deg2rad(v))

    @property
    def phase_at(self) -> tuple[float, ...] | None:
        """Where the smallest phase margin is (envelope coordinates), or None."""
        return self.worst["phase_deg"][1] if self.phase is not None else None

    @property
    def delay(self) -> float | None:
        """The smallest delay margin on the grid in seconds, or None (no crossing anywhere)."""
        v = self.worst["delay"][0]
        return None if v is None or not np.isfinite(v) else float(v)

    @property
    def delay_at(self) -> tuple[float, ...] | None:
        """Where the smallest delay margin is (envelope coordinates), or None."""
        return self.worst["delay"][1] if self.delay is not None else None

    def where(self, kind: str) -> str:
        """The worst point of a margin as ``290 kt, 36,000 ft`` ('' if none)."""
        from mecc_nlp.model.points import format_point

        if self.labels and kind in self.labels:
            return self.labels[kind]
        at = self.worst[kind][1]
        return "" if at is None else format_point(at, self.units)

    def to_dict(self) -> dict:
        """The worst margins, where and at what frequency, as JSON types (infinite: None, with a note)."""
        out: dict[str, Any] = {"n_points": int(self.n_points), "inputs": int(self.inputs)}
        for kind in MARGIN_KINDS:
            v, at = self.worst[kind]
            finite = v is not None and np.isfinite(v)
            out[kind] = float(v) if finite else None
            if v is not None and not finite:
                out[kind + "_note"] = "no crossing anywhere on the grid (infinite margin)"
            out[kind + "_at"] = None if at is None else {n: float(x) for n, x in zip(self.names, at)}
            if kind != "delay":
                out[kind + "_frequency"] = (self.frequency or {}).get(kind)
        return out

    def report_lines(self, spec: Any = None) -> list[str]:
        """The worst of each margin, where and at what frequency, and whether a requirement is met."""
        needs = requirements(spec)
        lines = []
        for kind, (label, unit) in MARGIN_KINDS.items():
            v, at = self.worst[kind]
            if v is None or (self.inputs == 1 and kind == "disk_multi" and kind not in needs):
                continue  # one input: the multiloop disk margin is the loop's
            if self.inputs == 1 and kind.startswith("disk"):
                label = "disk margin"
            if not np.isfinite(v):
                text = "none anywhere (the loop never crosses: no finite margin)"
            else:
                text = f"{v:.4g}{' ' + unit if unit else ''}"
                if kind == "gain_upper_db":
                    text += f" (factor {10 ** (v / 20):.4g})"
                if kind == "gain_lower_db":
                    text += f" (factor {10 ** (-v / 20):.4g})"
                if kind.startswith("disk"):
                    lo, hi, ph = disk_gains(v)
                    text += f" (gains {lo:.3g} to {hi:.3g}, phase +-{np.rad2deg(ph):.3g} deg)"
                text += f" at {self.where(kind)}"
                w = (self.frequency or {}).get(kind)
                if w is not None:
                    text += f", {w:.4g} rad/s"
            if kind in needs:
                need, u, larger = needs[kind]
                met = meets(v, need, larger)
                text += f"; required {'>=' if larger else '<='} {need:g}{u}: {'met' if met else 'NOT MET'}"
            lines.append(f"{label}: {text}")
        return lines


def summarize(
    field: MarginField,
    coords: np.ndarray,
    names: Sequence[str] = (),
    units: Sequence[str] = (),
    inputs: int = 1,
    label: Callable[[int], str] | None = None,
) -> EnvelopeMargins:
    """The worst of each margin of a :class:`MarginField` over its points (coordinates ``coords``;
    ``label(i)`` names point i in the report, default its coordinates with their units)."""
    worst: dict[str, Any] = {}
    freq: dict[str, Any] = {}
    labels: dict[str, Any] = {}
    for kind in MARGIN_KINDS:
        vals = field.values(kind)
        ok = field.stable & ~np.isnan(vals)
        if not ok.any():
            worst[kind], freq[kind] = (None, None), None
            continue
        v = np.where(ok, vals, -np.inf if kind == "sensitivity_peak" else np.inf)
        i = int(np.argmax(v) if kind == "sensitivity_peak" else np.argmin(v))
        worst[kind] = (float(v[i]), None if not np.isfinite(v[i]) else tuple(float(x) for x in coords[i]))
        w = field.frequency(kind)
        freq[kind] = None if w is None or not np.isfinite(v[i]) or np.isnan(w[i]) else float(w[i])
        if label is not None and np.isfinite(v[i]):
            labels[kind] = label(i)
    return EnvelopeMargins(int(len(coords)), coords, field, worst, tuple(names), tuple(units), inputs, freq, labels)
