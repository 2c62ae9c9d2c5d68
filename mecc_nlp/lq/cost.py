"""The expected cost of a gain, its gradient, and independent checks, by scipy.

For a gain C, at design point i with closed loop ``Ac_i = A_i - B_i C H_i``:

    S_i Ac_i + Ac_i^T S_i + M_i(C) = 0                        (eq. 7)
    L_i Ac_i^T + Ac_i L_i + X0 = 0                            (eq. 14)
    J(C) = sum_i p_i Tr(S_i X0)                               (eq. 10, discrete)
    dJ/dC = 2 sum_i p_i (E_i L_i H_i^T - B_i^T S_i L_i H_i^T)       (eq. 13)

with the closed-loop weight ``M_i = Q + H_i^T C^T R C H_i - N C H_i - H_i^T C^T N^T``
and ``E_i = R C H_i - N^T`` (the paper has no cross weight, N = 0: ``E_i = R C H_i``).

For a discrete-time problem (``problem.dt``), with ``Ac_i`` the one-step map,
eq. (7) is the Stein equation ``Ac_i^T S_i Ac_i - S_i + M_i = 0``, eq. (14)
``Ac_i L_i Ac_i^T - L_i + X0 = 0``, and the gradient's ``B_i^T S_i`` becomes
``B_i^T S_i Ac_i``.

The Lyapunov equations are solved by scipy's Bartels-Stewart solver point by
point (the gradient method, the paper's algorithm) or, with ``batched=True`` and
up to :data:`~mecc_nlp.lq.lyapunov.KRON_MAX_STATES` states, all points at once in
the vectorised form (:class:`~mecc_nlp.lq.lyapunov.KronLyapunov`; the
verification and ``mecc_nlp.evaluate``). Neither uses the eigendecomposition of
the reduced method and the NLP's start, and nothing here uses CasADi: these
functions are the gradient method's engine and the independent verification of
every method's result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov, solve_discrete_are, solve_discrete_lyapunov

from mecc_nlp.errors import ProblemError
from mecc_nlp.lq.lyapunov import KRON_MAX_STATES, EigLyapunov, KronLyapunov
from mecc_nlp.model.problem import Problem, gain_weight, loop_weight


def closed_loop_eigenvalues(problem: Problem, C: np.ndarray) -> np.ndarray:
    """Closed-loop eigenvalues at every design point, N x n, each row sorted by real part
    (discrete time: the z-plane eigenvalues, sorted by the real part of ln(z) / dt)."""
    ev = np.linalg.eigvals(problem.closed_loop(C))
    order = np.argsort(problem.s_plane(ev).real, axis=1, kind="stable")
    return np.take_along_axis(ev, order, axis=1)


def spectral_abscissa(problem: Problem, C: np.ndarray) -> np.ndarray:
    """Largest real part of the closed-loop eigenvalues at every design point (N,); in discrete
    time of their continuous equivalents ln(z) / dt (negative: inside the unit circle)."""
    return problem.loop_eigvals(problem.closed_loop(C)).real.max(axis=1)


def gradient_factor(
    E: np.ndarray, B: np.ndarray, S: np.ndarray, Ac: np.ndarray, dt: float | None = None, shift: float = 0.0
) -> np.ndarray:
    """Eq. (13)'s left factor, ``dJ/dC = 2 sum_i p_i F_i L_i H_i^T``: ``F = E - B^T S`` in continuous
    time, ``F = E - exp(-shift dt) B^T S Ac`` in discrete time (``Ac`` the shifted one-step map,
    ``d Ac / dC = -exp(-shift dt) B (.) H``). Stacked or single, like its arguments."""
    BtS = np.swapaxes(B, -1, -2) @ S
    if dt is None:
        return E - BtS
    return E - np.exp(-shift * dt) * BtS @ Ac


def solve_S(Ac: np.ndarray, M: np.ndarray, discrete: bool) -> np.ndarray:
    """S of eq. (7) for one closed loop: ``Ac' S + S Ac + M = 0`` or ``Ac' S Ac - S + M = 0``."""
    S = solve_discrete_lyapunov(Ac.T, M) if discrete else solve_continuous_lyapunov(Ac.T, -M)
    return 0.5 * (S + S.T)


def solve_L(Ac: np.ndarray, X0: np.ndarray, discrete: bool) -> np.ndarray:
    """L of eq. (14) for one closed loop: ``Ac L + L Ac' + X0 = 0`` or ``Ac L Ac' - L + X0 = 0``."""
    L = solve_discrete_lyapunov(Ac, X0) if discrete else solve_continuous_lyapunov(Ac, -X0)
    return 0.5 * (L + L.T)


@dataclass
class CostEvaluation:
    """The cost of a gain at the design points (what :func:`mecc_nlp.evaluate` returns).

    Attributes
    ----------
    cost : float
        The expected cost ``J = sum_i p_i Tr(S_i X0)`` (eq. 10); inf unless every design point
        is stable (a zero-weight point too).
    per_point : ndarray (N,)
        ``Tr(S_i X0)`` at each design point, inf where the closed loop is unstable.
    stable : ndarray (N,) of bool
        Whether the closed loop is stable at each point (discrete time: every ``|z| < 1``).
    abscissa : ndarray (N,)
        The largest real part of the closed-loop eigenvalues at each point (discrete time: of
        their continuous equivalents ln(z) / dt; -inf for a deadbeat loop, every z = 0).
    S : ndarray (N, n, n)
        The solutions of eq. (7) (the cost-to-go matrices), NaN where unstable.
    L : ndarray (N, n, n) or None
        The solutions of eq. (14) (the state covariances), with ``gradient=True``.
    gradient : ndarray (m, m') or None
        dJ/dC by eq. (13), the full matrix (structural zeros' entries included), with
        ``gradient=True`` and every point stable.
    """

    cost: float
    per_point: np.ndarray  # (N,), inf where unstable
    stable: np.ndarray  # (N,) bool
    abscissa: np.ndarray  # (N,)
    S: np.ndarray | None  # (N, n, n), NaN where unstable
    L: np.ndarray | None
    gradient: np.ndarray | None  # (m, m'), full matrix (free and fixed entries)


#: Largest state dimension for which :func:`lq_costs` (one right-hand side per point) solves in the
#: vectorised form: per 832 points (the envelope cost's nodes) 2.4 ms against the eigendecomposition's
#: 7.3 at n = 5, 0.6 against 4.2 at n = 3, but 21 against 16 at n = 8.
LQ_COSTS_KRON_STATES = 6


def lq_costs(
    A: np.ndarray,
    B: np.ndarray,
    H: np.ndarray,
    C: ArrayLike,
    Q: np.ndarray,
    R: np.ndarray,
    X0: ArrayLike,
    N: np.ndarray | None = None,
    dt: float | None = None,
) -> np.ndarray:
    """Tr(S_i X0) at stacked plants (M x n x n, ...), inf where the closed loop is unstable; X0
    one n x n matrix or one per plant (M x n x n).

    Batched: for the thousands of quadrature nodes of the envelope cost and the
    start search's candidates at every design point. Up to :data:`LQ_COSTS_KRON_STATES`
    states in the vectorised form (:class:`~mecc_nlp.lq.lyapunov.KronLyapunov`), beyond
    by one eigendecomposition per point (:class:`~mecc_nlp.lq.lyapunov.EigLyapunov`,
    which hands ill-conditioned points to scipy).
    """
    C = np.asarray(C, dtype=float)
    Ac = A - B @ C @ H
    ev = np.linalg.eigvals(Ac)
    stable = np.abs(ev).max(axis=1) < 1 if dt is not None else ev.real.max(axis=1) < 0
    out = np.full(A.shape[0], np.inf)
    idx = np.flatnonzero(stable)
    if idx.size:
        M = loop_weight(Q, R, N, C @ H[idx])
        if Ac.shape[1] <= LQ_COSTS_KRON_STATES:
            S = KronLyapunov(Ac[idx], discrete=dt is not None).solve_transposed(M)
        else:
            S = EigLyapunov(Ac[idx], discrete=dt is not None).solve_transposed(M, symmetric=True)
        X0 = np.asarray(X0, dtype=float)
        out[idx] = np.einsum("ijk,jk->i", S, X0) if X0.ndim == 2 else np.einsum("ijk,ijk->i", S, X0[idx])
    return out


def evaluate(
    problem: Problem, C: np.ndarray, *, gradient: bool = False, shift: float = 0.0, batched: bool = False
) -> CostEvaluation:
    """Expected cost (and optionally the gradient, eq. 13) of the gain C.

    Parameters
    ----------
    problem : Problem
    C : ndarray, m x m'
        The full gain (structural zeros included).
    gradient : bool
        Also solve eq. (14) and return dJ/dC.
    shift : float
        Evaluate the shifted plants ``A_i - shift * I`` instead (used by the
        start-up homotopy); 0 is the problem as stated.
    batched : bool
        Solve the equations of all points at once in the vectorised form
        (:class:`~mecc_nlp.lq.lyapunov.KronLyapunov`, LU of the operator on symmetric
        matrices) when there are at most :data:`~mecc_nlp.lq.lyapunov.KRON_MAX_STATES`
        states: 2-9 times faster than scipy point by point, and like it independent of the
        eigendecomposition the reduced method and the NLP's start use. False (the gradient
        method, the paper's algorithm): scipy's Bartels-Stewart solver point by point.
    """
    C = np.asarray(C, dtype=float)
    N, n = problem.n_points, problem.n_states
    Ac = problem.shift_loop(problem.closed_loop(C), shift)
    absc = problem.loop_eigvals(Ac).real.max(axis=1)
    disc = problem.discrete
    stable = absc < 0
    per = np.full(N, np.inf)
    S = np.full((N, n, n), np.nan)
    L = np.full((N, n, n), np.nan) if gradient else None
    Mw = problem.closed_loop_weight(C)
    X0 = problem.covariances(C)  # X0, or X0_i(C) with a disturbance through the measurement
    const = problem.feedthrough_cost(C)
    idx = np.flatnonzero(stable)
    if batched and n <= KRON_MAX_STATES and idx.size:
        kron = KronLyapunov(Ac[idx], discrete=disc)
        S[idx] = kron.solve_transposed(Mw[idx])
        per[idx] = np.einsum("ijk,ijk->i", S[idx], X0[idx]) + const
        if L is not None:  # (gradient)
            L[idx] = kron.solve(X0[idx])
    else:
        for i in idx:
            S[i] = solve_S(Ac[i], Mw[i], disc)
            per[i] = float(np.sum(S[i] * X0[i])) + const
            if L is not None:  # (gradient)
                L[i] = solve_L(Ac[i], X0[i], disc)
    w = problem.weights
    if stable.all():
        cost = float(w @ per)
    else:
        # a zero-weight point that is unstable still makes the design unusable
        cost = np.inf
    G = None
    if L is not None and stable.all():  # (gradient)
        G = np.zeros_like(C)
        F = gradient_factor(gain_weight(problem.R, problem.cross, C @ problem.H), problem.B, S, Ac, problem.dt, shift)
        for j in range(N):
            G += w[j] * (F[j] @ L[j] @ problem.H[j].T)
        G *= 2.0
        if problem.disturbance is not None:  # X0_i(C) and the feedthrough depend on the gain
            G += problem.disturbance.gradient(problem.B, S, C, w)
    return CostEvaluation(cost, per, stable, absc, S, L, G)


def evaluate_gain(problem: Problem, gain: ArrayLike, *, gradient: bool = False) -> CostEvaluation:
    """The expected cost of a given gain on a problem: ``mecc_nlp.evaluate(problem, gain)``.

    Parameters
    ----------
    problem : Problem
    gain : array_like, m x m'
        The gain of ``u = -C y`` (a single input's gain may be given flat); its structural zeros
        (``problem.mask`` False) must be 0. A :class:`~mecc_nlp.Result` stands for its gain.
    gradient : bool
        Also the gradient dJ/dC (eq. 13) and the covariances L_i (eq. 14).

    Returns
    -------
    CostEvaluation
        ``cost`` (the expected cost, inf unless every point is stable), ``per_point``,
        ``stable``, ``abscissa``, ``S``, and with ``gradient`` ``L`` and ``gradient``.
        By scipy's Lyapunov solvers, independently of every design method.

    Examples
    --------
    >>> import mecc_nlp                                           # doctest: +SKIP
    >>> ev = mecc_nlp.evaluate(problem, [[0.1, -0.5, 0.2, 1.0, 0.0]])   # doctest: +SKIP
    >>> ev.cost, ev.stable.all()                                  # doctest: +SKIP
    """
    if not isinstance(problem, Problem):
        raise ProblemError(f"evaluate needs a mecc_nlp.Problem first; got {type(problem).__name__}")
    if hasattr(gain, "judged_gain"):  # a Result
        gain = gain.judged_gain
    return evaluate(problem, problem.check_gain(gain, "gain"), gradient=bool(gradient), batched=True)


def lyapunov_residuals(problem: Problem, C: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Relative residual of eq. (7) for given S_i, per point.

    ``|| S Ac + Ac^T S + M ||_F / (2 ||S||_F ||Ac||_F + ||M||_F)`` (M the closed-loop weight),
    a backward-error measure that is small (near machine precision) for a
    backward-stable solve whatever the scaling of the problem.
    """
    C = np.asarray(C, dtype=float)
    S = np.asarray(S, dtype=float)
    Ac = problem.closed_loop(C)
    M = problem.closed_loop_weight(C)
    AcT = np.swapaxes(Ac, -1, -2)
    nS, nA, nM = _frobenius(S), _frobenius(Ac), _frobenius(M)
    if problem.discrete:  # Stein: Ac' S Ac - S + M
        res = AcT @ S @ Ac - S + M
        den = nS * (nA**2 + 1) + nM
    else:
        res = S @ Ac + AcT @ S + M
        den = 2 * nS * nA + nM
    r = _frobenius(res)
    return np.where(den > 0, r / np.where(den > 0, den, 1.0), r)


def _frobenius(X: np.ndarray) -> np.ndarray:
    """The Frobenius norm of every matrix of a stack (N,)."""
    return np.sqrt(np.einsum("ijk,ijk->i", X, X))


def lqr_gain(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike | None = None, discrete: bool = False
) -> np.ndarray:
    """The LQR gain (u = -K x) by scipy's Riccati solvers (N: cross weight):
    ``K = R^-1 (B^T P + N^T)``, or in discrete time ``K = (R + B^T P B)^-1 (B^T P A + N^T)``."""
    A, B, Q, R = (np.asarray(M, dtype=float) for M in (A, B, Q, R))
    try:
        P = solve_discrete_are(A, B, Q, R, s=N) if discrete else solve_continuous_are(A, B, Q, R, s=N)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ProblemError(
            f"the Riccati equation has no stabilizing solution ({exc}); "
            f"check that (A, B) is stabilizable and (A, Q^1/2) detectable at this point"
        ) from None
    Nt = 0.0 if N is None else np.asarray(N, dtype=float).T
    if discrete:
        return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + Nt)
    return np.linalg.solve(R, B.T @ P + Nt)
