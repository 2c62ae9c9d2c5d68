"""The H2 form: a plant with disturbance and performance channels as an expected-cost problem.

For the plant (COMPleib's notation)

    x' = A x + B1 w + B u,    z = C1 x + D11 w + D12 u,    y = C x + D21 w,

and the static gain u = -K y, the closed loop from w to z is
``(A - B K C, B1, C1 - D12 K C, D11 - D12 K D21)``. With D11 = 0 and D21 = 0 its
squared H2 norm is ``Tr(S B1 B1')`` with S the observability Gramian of
``(A - B K C, C1 - D12 K C)``, i.e. the LQ cost of the paper with

    Q = C1'C1,   R = D12'D12,   N = C1'D12 (the cross weight),   X0 = B1 B1',

so the expected cost over the design points is the mean squared H2 norm
(:func:`h2_problem`; the transform :class:`H2Form` reweights a problem on the
plant ``(A, B, C)`` so).

A discrete-time plant (``dt=...`` passed on to :class:`Problem`) gets the
discrete H2 norm, ``Tr(S B1 B1')`` with S from the Stein equation.

Not treated, refused with the reason: D11 != 0 (the closed loop has the
feedthrough D11 from w to z, so its H2 norm is infinite for every gain) and
D21 != 0 (the disturbance reaches u through the measurement, the closed loop's
input matrix ``B1 - B K D21`` depends on the gain, and X0 = B1 B1' is no longer
fixed; the paper's cost, eq. 10, has a fixed X0).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import solve_continuous_lyapunov, solve_discrete_lyapunov

from mecc_nlp.errors import DimensionError, ProblemError
from mecc_nlp.forms.transform import Transform
from mecc_nlp.model.plant import Plant, by_model, check_scale, real_array
from mecc_nlp.model.points import PointSet
from mecc_nlp.model.problem import Problem


def _mat(name: str, M: Any) -> np.ndarray:
    M = np.atleast_2d(real_array(name, M))
    if M.ndim != 2:
        raise DimensionError(f"{name} must be a matrix; got an array of shape {M.shape}")
    if not np.isfinite(M).all():
        raise ProblemError(f"{name} has non-finite entries; every entry must be a finite number")
    check_scale(name, M)
    return M


def _zero_or_refuse(name: str, M: Any, rows: int, cols: int, why: str) -> None:
    if M is None:
        return
    M = np.asarray(M, dtype=float)
    if M.size == 0:
        return
    M = np.atleast_2d(M)
    if M.shape != (rows, cols):
        raise DimensionError(f"{name} must be {rows}x{cols}; got {M.shape[0]}x{M.shape[1]}")
    if np.any(M != 0):
        raise ProblemError(f"{name} != 0 (largest |{name}| = {np.abs(M).max():.3g}): {why}")


def h2_weights(B1: Any, C1: Any, D12: Any, *, D11: Any = None, D21: Any = None, ny: int | None = None) -> dict:
    """``Q = C1'C1, R = D12'D12, cross = C1'D12, X0 = B1 B1'`` after checking D11 = D21 = 0."""
    B1, C1, D12 = _mat("B1", B1), _mat("C1", C1), _mat("D12", D12)
    n, nw = B1.shape
    nz = C1.shape[0]
    if C1.shape[1] != n:
        raise DimensionError(f"C1 must be {nz}x{n} (nz x n, like B1's n = {n} rows); got {C1.shape[0]}x{C1.shape[1]}")
    if D12.shape[0] != nz:
        raise DimensionError(f"D12 must have nz = {nz} rows (like C1); got {D12.shape[0]}x{D12.shape[1]}")
    m = D12.shape[1]
    _zero_or_refuse(
        "D11",
        D11,
        nz,
        nw,
        "the closed loop then feeds w straight through to z, so its H2 norm is infinite for "
        "every gain; the H2 design needs D11 = 0",
    )
    if ny is not None:
        _zero_or_refuse(
            "D21",
            D21,
            ny,
            nw,
            "the disturbance then reaches u through the measurement, the closed loop's input "
            "matrix B1 - B K D21 depends on the gain and X0 = B1 B1' is not fixed; mecc_nlp's expected cost "
            "(the paper's eq. 10) needs D21 = 0",
        )
    R = D12.T @ D12
    rank = np.linalg.matrix_rank(R)
    if rank < m:
        raise ProblemError(
            f"R = D12'D12 is singular (rank {rank} of {m} inputs): some input combination is not weighted in z, "
            "so the H2 problem is singular; add a weight on every input to C1/D12"
        )
    return {"Q": C1.T @ C1, "R": R, "cross": C1.T @ D12, "X0": B1 @ B1.T}


class H2Form(Transform):
    """The H2 form of a problem: its weights from the disturbance and performance channels.

    ``apply`` replaces Q, R, the cross weight and X0 of a problem on the plant
    ``(A, B, C)`` by :func:`h2_weights` (after checking D11 = D21 = 0) and
    carries everything else; the expected cost is then the mean squared H2
    norm. The gain is the same matrix (u = -K y; :meth:`gain_back` is the
    identity).

    Parameters
    ----------
    B1, C1, D12 : array_like
        The disturbance input, the performance output and its input feedthrough.
    D11, D21 : array_like, optional
        Must be zero (or absent); see the module's notes.
    """

    def __init__(self, B1: Any, C1: Any, D12: Any, *, D11: Any = None, D21: Any = None):
        self.B1, self.C1, self.D12, self.D11, self.D21 = B1, C1, D12, D11, D21

    def weights(self, ny: int | None = None) -> dict:
        """Q, R, cross and X0 (:func:`h2_weights`); ``ny`` outputs to check D21 against."""
        return h2_weights(self.B1, self.C1, self.D12, D11=self.D11, D21=self.D21, ny=ny)

    def apply(self, problem: Problem) -> Problem:
        return problem.derive(**self.weights(problem.n_outputs), info={**problem.info, "cost": COST})

    def __repr__(self) -> str:
        return "H2Form()"


#: What the expected cost of an H2 problem is (its ``info["cost"]``).
COST = "mean squared H2 norm"


def h2_problem(
    A: Any,
    B1: Any,
    B: Any,
    C1: Any,
    C: Any,
    D12: Any,
    *,
    D11: Any = None,
    D21: Any = None,
    points: PointSet | None = None,
    weights: Any = None,
    mask: Any = None,
    name: str = "h2",
    **kwargs: Any,
) -> Problem:
    """The mean squared H2 norm over design points, as a :class:`Problem`.

    ``A``, ``B`` and ``C`` are each a matrix (the same at every point), a
    sequence of matrices (one per model: a multi-model problem whose points
    are numbered 0..K-1, equal weights unless ``weights`` is given), or,
    with ``points``, anything :class:`Plant` takes (an :class:`Affine`, a
    callable of w). ``B1``, ``C1``, ``D11``, ``D12`` and ``D21`` are constant.
    Other keyword arguments go to :class:`Problem`.
    """
    parts = {"A": A, "B": B, "C": C}

    def per_model(v) -> bool:  # a sequence of matrices (not one matrix typed as nested lists)
        if isinstance(v, np.ndarray):
            return v.ndim == 3
        return isinstance(v, (list, tuple)) and len(v) > 0 and all(np.ndim(M) == 2 for M in v)

    counts = {k: len(v) for k, v in parts.items() if per_model(v)}
    if counts:
        if points is not None:
            raise ProblemError("give either per-model matrices (sequences) or points, not both")
        sizes = set(counts.values())
        if len(sizes) > 1:
            raise DimensionError(f"the per-model sequences must have the same length; got {counts}")
        K = sizes.pop()
        if K == 0:
            raise ProblemError("the per-model sequences are empty: give at least one model")
        specs = {
            k: by_model([_mat(f"{k} of model {i}", M) for i, M in enumerate(v)], k) if k in counts else _mat(k, v)
            for k, v in parts.items()
        }
        plant = Plant(specs["A"], specs["B"], specs["C"])
        points = PointSet(np.arange(K, dtype=float), weights, coord_names=("model",), rule="models")
    else:
        plant = Plant(parts["A"], parts["B"], parts["C"])
        if points is None:
            points = PointSet(np.zeros((1, 1)), weights, coord_names=("model",), rule="single model")
    ny = plant.at(points.w[0])[2].shape[0]
    wts = H2Form(B1, C1, D12, D11=D11, D21=D21).weights(ny)
    info = dict(kwargs.pop("info", {}), cost=COST)
    return Problem(plant, wts["Q"], wts["R"], wts["X0"], points, mask=mask, cross=wts["cross"], name=name,
                   info=info, **kwargs)  # fmt: skip


def h2_norms_squared(problem: Problem, K: Any) -> np.ndarray:
    """``||T_zw||_2^2`` at every design point of a problem (e.g. of :func:`h2_problem`) closed by
    ``u = -K y``, by the controllability Gramians: ``P_i`` of ``Acl_i P + P Acl_i' + X0 = 0``
    (X0 = B1 B1') and ``Tr(M_i P_i)`` with M_i the closed-loop weight (``Cz'Cz``, Q = C1'C1,
    R = D12'D12, N = C1'D12), inf where the loop is unstable; discrete time with the Stein
    equations. Independent of :func:`mecc_nlp.evaluate` (which solves the dual equation for S_i):
    their weighted means agree."""
    if not isinstance(problem, Problem):
        raise ProblemError(f"h2_norms_squared needs a mecc_nlp.Problem; got {type(problem).__name__}")
    C = problem.check_gain(K, "K")
    Acl = problem.closed_loop(C)
    M = problem.closed_loop_weight(C)
    out = np.full(problem.n_points, np.inf)
    for i in range(problem.n_points):
        ev = np.linalg.eigvals(Acl[i])
        if (np.abs(ev).max() >= 1) if problem.discrete else (ev.real.max() >= 0):
            continue
        if problem.discrete:
            P = solve_discrete_lyapunov(Acl[i], problem.X0)
        else:
            P = solve_continuous_lyapunov(Acl[i], -problem.X0)
        out[i] = float(np.sum(M[i] * P))
    return out


def h2_norm_squared(*args, discrete: bool = False) -> float:
    """``||T_zw||_2^2`` of the loop closed by ``u = -K y`` (D11 = D21 = 0), by scipy, independently of
    the design code.

    Two forms: ``h2_norm_squared(problem, K)``, the weighted mean over a problem's design points
    (one model: its squared norm) of :func:`h2_norms_squared`; or ``h2_norm_squared(A, B1, B, C1,
    C, D12, K)``, the plant's matrices: the controllability Gramian P of ``(A - B K C, B1)`` and
    ``Tr(Cz P Cz')`` with ``Cz = C1 - D12 K C``; inf if the loop is unstable. ``discrete``: the
    Gramian of the sampled loop (``P = Acl P Acl' + B1 B1'``; a problem knows its own time base).
    """
    if len(args) == 2 and isinstance(args[0], Problem):
        problem, K = args
        per = h2_norms_squared(problem, K)
        return float(problem.weights @ per) if np.isfinite(per).all() else float("inf")
    if len(args) != 7:
        raise ProblemError(
            "h2_norm_squared takes (problem, K) or the seven matrices (A, B1, B, C1, C, D12, K); "
            f"got {len(args)} argument{'s' if len(args) != 1 else ''}"
        )
    A, B1, B, C1, C, D12, K = (_mat(name, M) for name, M in zip(("A", "B1", "B", "C1", "C", "D12", "K"), args))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    expected = {"A": (n, n), "B1": (n, B1.shape[1]), "B": (n, m), "C1": (C1.shape[0], n), "C": (p, n),
                "D12": (C1.shape[0], m), "K": (m, p)}  # fmt: skip
    for name, M in zip(expected, (A, B1, B, C1, C, D12, K)):
        if M.shape != expected[name]:
            rows, cols = expected[name]
            raise DimensionError(
                f"h2_norm_squared: {name} must be {rows}x{cols} (A {n}x{n}, B {n}x{m}, C {p}x{n}, C1 with "
                f"{n} columns, D12 {C1.shape[0]}x{m}, K {m}x{p}); got {M.shape[0]}x{M.shape[1]}"
            )
    if not isinstance(discrete, (bool, np.bool_)):
        raise ProblemError(f"h2_norm_squared: discrete must be True or False; got {discrete!r}")
    Acl = A - B @ K @ C
    ev = np.linalg.eigvals(Acl)
    if (np.abs(ev).max() >= 1) if discrete else (ev.real.max() >= 0):
        return float("inf")
    P = solve_discrete_lyapunov(Acl, B1 @ B1.T) if discrete else solve_continuous_lyapunov(Acl, -B1 @ B1.T)
    Cz = C1 - D12 @ K @ C
    return float(np.trace(Cz @ P @ Cz.T))
