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

Measurement noise, D21 != 0, and a direct feedthrough, D11 != 0 (continuous time).
The closed loop's feedthrough is ``D11 - D12 K D21`` and its input matrix
``B1 - B K D21``: a finite H2 norm needs ``D12 K D21 = D11``. With R = D12'D12
positive definite that is ``K D21 = F``, ``F = D12^+ D11`` (and D11 in the range of
D12), a linear constraint on the gain (:func:`feedthrough_constraint`, given to
:class:`Problem` as ``equations``), and on it the input matrix is ``B1 - B F``: the
cost is the paper's with ``X0 = (B1 - B F)(B1 - B F)'``, fixed. Refused with the
reason: D11 outside the range of D12 (no gain makes the norm finite); a constraint
that the structure cannot meet; and, when the constraint leaves no gain parameter,
:class:`ForcedGain` names the gain it forces and, if that loop is stable, its
squared H2 norm (the design there is that gain).

Discrete time: the H2 norm is finite with a feedthrough; with D21 = 0 it is the
constant ``||D11||_F^2`` plus the paper's cost (``Problem.cost_offset``). With D21 != 0
the closed loop's input matrix ``B1 - B K D21`` and feedthrough ``D11 - D12 K D21``
depend on the gain: the problem carries a :class:`~mecc_nlp.model.disturbance.Disturbance`,
``X0_i(K) = (B1 - B_i K D21)(B1 - B_i K D21)'`` and the term ``||D11 - D12 K D21||_F^2``,
which every method differentiates.
"""

from __future__ import annotations

from collections.abc import Sequence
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


def _optional(name: str, M: Any) -> np.ndarray | None:
    """An optional block (D11, D21) as a finite matrix, or None when absent or empty (COMPleib's n x 0)."""
    if M is None:
        return None
    if isinstance(M, (list, tuple)) and len(M) == 0:
        return None
    M = real_array(name, M)
    if M.size == 0:
        return None
    return _mat(name, M)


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


class ForcedGain(ProblemError):
    """The feedthrough constraint ``D12 K D21 = D11`` fixes every gain entry: nothing to design.

    Attributes: ``gain`` (mecc_nlp's C = K of u = -K y), ``stable`` (at every model),
    ``h2`` (the squared H2 norm of that loop, the mean over the models; inf if unstable) and
    ``problem`` (the H2 problem without the constraint, on which the gain is evaluated: the
    command line reports the forced gain as the design on it).
    """

    def __init__(self, message: str, gain: np.ndarray, stable: bool, h2: float, problem: Problem | None = None):
        super().__init__(message)
        self.gain, self.stable, self.h2, self.problem = gain, stable, h2, problem


def feedthrough_constraint(
    D11: Any, D12: Any, D21: Any, mask: np.ndarray, inputs: Sequence[int], outputs: Sequence[int]
) -> tuple[list[tuple[dict[tuple[int, int], float], float]], np.ndarray]:
    """The gains with a finite continuous-time H2 norm: ``D12 K D21 = D11`` as ``K D21 = F``.

    Returns ``(equations, F)``: equations on the free entries of K for :class:`Problem`
    (``[({(i, j): D21[j, b]}, F[i, b])]``), F = D12^+ D11. Needs R = D12'D12 positive
    definite (checked before). Raises :class:`ProblemError` when D11 is not in the range of
    D12, or when an equation involves no free entry and asks for a non-zero value.
    """
    D12 = np.asarray(D12, dtype=float)
    nz, nw = D12.shape[0], np.asarray(D21).shape[1]
    D11 = np.zeros((nz, nw)) if D11 is None or np.asarray(D11).size == 0 else np.asarray(D11, dtype=float)
    D21 = np.asarray(D21, dtype=float)
    F = np.linalg.lstsq(D12, D11, rcond=None)[0]
    scale = max(np.abs(D11).max(initial=0.0), 1e-300)
    off = np.abs(D12 @ F - D11).max(initial=0.0)
    if off > 1e-9 * max(scale, np.abs(D12).max()):
        raise ProblemError(
            f"D11 != 0 (largest |D11| = {scale:.3g}) is not in the range of D12 (residual {off:.3g}): no gain makes "
            "the closed loop's feedthrough D11 - D12 K D21 zero, so its H2 norm is infinite for every gain"
        )
    eqs = []
    m = D12.shape[1]
    for i in range(m):
        for b in range(nw):
            coeffs = {(i, j): float(D21[j, b]) for j in range(D21.shape[0]) if mask[i, j] and D21[j, b] != 0}
            rhs = float(F[i, b])
            if not coeffs:
                if abs(rhs) > 1e-12 * max(1.0, np.abs(F).max()):
                    raise ProblemError(
                        f"a finite H2 norm needs (K D21)[{inputs[i]}, w{b + 1}] = {rhs:.6g}, but no output fed back "
                        f"to input {inputs[i]} carries disturbance w{b + 1}: the structure cannot meet it"
                    )
                continue
            eqs.append((coeffs, rhs))
    return eqs, F


def h2_weights(
    B1: Any, C1: Any, D12: Any, *, D11: Any = None, D21: Any = None, ny: int | None = None, discrete: bool = False
) -> dict:
    """``Q = C1'C1, R = D12'D12, cross = C1'D12, X0 = B1 B1'`` after checking D21 = 0 and, in
    continuous time, D11 = 0; in discrete time a D11 adds ``cost_offset = ||D11||_F^2`` (the
    feedthrough's share of the discrete H2 norm, the same for every gain when D21 = 0)."""
    B1, C1, D12 = _mat("B1", B1), _mat("C1", C1), _mat("D12", D12)
    n, nw = B1.shape
    nz = C1.shape[0]
    if C1.shape[1] != n:
        raise DimensionError(f"C1 must be {nz}x{n} (nz x n, like B1's n = {n} rows); got {C1.shape[0]}x{C1.shape[1]}")
    if D12.shape[0] != nz:
        raise DimensionError(f"D12 must have nz = {nz} rows (like C1); got {D12.shape[0]}x{D12.shape[1]}")
    m = D12.shape[1]
    offset = 0.0
    if discrete and D11 is not None and np.size(D11):
        D11m = _mat("D11", D11)
        if D11m.shape != (nz, nw):
            raise DimensionError(f"D11 must be {nz}x{nw}; got {D11m.shape[0]}x{D11m.shape[1]}")
        offset = float(np.sum(D11m * D11m))
    else:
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
            "matrix B1 - B K D21 depends on the gain and X0 = B1 B1' is not fixed; in discrete time mecc_nlp's "
            "expected cost (the paper's eq. 10) needs D21 = 0 (continuous time: h2_problem imposes D12 K D21 = D11)",
        )
    R = D12.T @ D12
    rank = np.linalg.matrix_rank(R)
    if rank < m:
        raise ProblemError(
            f"R = D12'D12 is singular (rank {rank} of {m} inputs): some input combination is not weighted in z, "
            "so the H2 problem is singular; add a weight on every input to C1/D12"
        )
    return {"Q": C1.T @ C1, "R": R, "cross": C1.T @ D12, "X0": B1 @ B1.T, "cost_offset": offset}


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

    def weights(self, ny: int | None = None, discrete: bool = False) -> dict:
        """Q, R, cross, X0 and the cost offset (:func:`h2_weights`); ``ny`` outputs to check D21 against."""
        return h2_weights(self.B1, self.C1, self.D12, D11=self.D11, D21=self.D21, ny=ny, discrete=discrete)

    def apply(self, problem: Problem) -> Problem:
        if problem.disturbance is not None:
            raise ProblemError(
                "H2Form reweights a problem whose X0 is fixed; this one already carries a disturbance through the "
                "measurement (its own B1, D21, D11, D12): build the H2 problem with h2_problem instead"
            )
        wts = self.weights(problem.n_outputs, problem.discrete)
        return problem.derive(**wts, info={**problem.info, "cost": COST})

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

    def per_model(v: Any) -> bool:  # a sequence of matrices (not one matrix typed as nested lists)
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
        specs: dict[str, Any] = {
            k: by_model([_mat(f"{k} of model {i}", M) for i, M in enumerate(v)], k) if k in counts else _mat(k, v)
            for k, v in parts.items()
        }
        plant = Plant(specs["A"], specs["B"], specs["C"])
        points = PointSet(np.arange(K, dtype=float), weights, coord_names=("model",), rule="models")
    else:
        plant = Plant(parts["A"], parts["B"], parts["C"])
        if points is None:
            points = PointSet(np.zeros((1, 1)), weights, coord_names=("model",), rule="single model")
    A0, B0, C0 = plant.at(points.w[0])
    ny = C0.shape[0]
    info = dict(kwargs.pop("info", {}), cost=COST)
    D11, D21 = _optional("D11", D11), _optional("D21", D21)  # read (and checked) once, before any test on them
    nonzero = [k for k, M in (("D11", D11), ("D21", D21)) if M is not None and np.any(M != 0)]
    disc = kwargs.get("dt") is not None or plant.dt is not None
    if disc and "D21" in nonzero:  # the disturbance through the measurement: X0(K) and the feedthrough term
        from mecc_nlp.model.disturbance import Disturbance

        wts = h2_weights(B1, C1, D12)
        B1m, D12m = _mat("B1", B1), _mat("D12", D12)
        nz, nw = D12m.shape[0], B1m.shape[1]
        D11m: np.ndarray | None = np.zeros((nz, nw)) if D11 is None or np.size(D11) == 0 else _mat("D11", D11)
        dist = Disturbance(B1m, _mat("D21", D21), D11m, D12m)
        info["disturbance"] = "through the measurement (D21 != 0): X0(K) = (B1 - B K D21)(B1 - B K D21)'"
        return Problem(plant, wts["Q"], wts["R"], wts["X0"], points, mask=mask, cross=wts["cross"], name=name,
                       info=info, disturbance=dist, **kwargs)  # fmt: skip
    if not nonzero or disc:  # discrete time: D11 adds a constant
        wts = H2Form(B1, C1, D12, D11=D11, D21=D21).weights(ny, discrete=disc)
        return Problem(plant, wts["Q"], wts["R"], wts["X0"], points, mask=mask, cross=wts["cross"], name=name,
                       info=info, cost_offset=wts["cost_offset"], **kwargs)  # fmt: skip
    # continuous time with measurement noise or a feedthrough: the gains of finite norm, K D21 = F
    from mecc_nlp.forms.compensator import NOISE_CONSTRAINT  # (which refuses such a problem: see there)

    wts = h2_weights(B1, C1, D12)
    B1m = _mat("B1", B1)
    nw = B1m.shape[1]
    D21m = np.zeros((ny, nw)) if D21 is None or np.size(D21) == 0 else _mat("D21", D21)
    if D21m.shape != (ny, nw):
        raise DimensionError(f"D21 must be {ny}x{nw} (ny x nw); got {D21m.shape[0]}x{D21m.shape[1]}")
    D11m = None if D11 is None or np.size(D11) == 0 else _mat("D11", D11)
    nz = _mat("D12", D12).shape[0]
    if D11m is not None and D11m.shape != (nz, nw):
        raise DimensionError(f"D11 must be {nz}x{nw} (nz x nw); got {D11m.shape[0]}x{D11m.shape[1]}")
    m = B0.shape[1]
    full = np.ones((m, ny), dtype=bool)
    if mask is not None:  # read as Problem reads it (which checks its entries when the problem is built)
        raw = real_array("mask", mask, what="an m x m' array of booleans (True = free gain entry)")
        raw = raw.reshape(1, -1) if raw.ndim == 1 and m == 1 else raw
        if raw.shape != (m, ny):
            shape = "x".join(str(k) for k in raw.shape) or "a scalar"
            raise DimensionError(f"mask must be {m}x{ny} (m x m', like C); got {shape}")
        full = raw.astype(bool)
    inputs = kwargs.get("input_names") or [f"u{i + 1}" for i in range(m)]
    outputs = kwargs.get("output_names") or [f"y{j + 1}" for j in range(ny)]
    eqs, F = feedthrough_constraint(D11m, D12, D21m, full, list(inputs), list(outputs))
    if np.any(F != 0):  # the input matrix B1 - B F: one B for every model
        Bs = plant.stack(points.w)[1]
        if not np.allclose(Bs, Bs[0]):
            raise ProblemError(
                "with D11 != 0 the closed loop's input matrix B1 - B F depends on B, which differs between the "
                "models here: X0 would differ per model (not supported)"
            )
    Bc = B1m - B0 @ F
    X0 = Bc @ Bc.T
    info["feedthrough"] = f"{NOISE_CONSTRAINT} ({', '.join(nonzero)} != 0): K D21 = D12^+ D11"
    base = dict(mask=mask, cross=wts["cross"], name=name, info=info, **kwargs)
    try:
        return Problem(plant, wts["Q"], wts["R"], X0, points, equations=eqs or None, **base)
    except ProblemError as exc:
        if "contradicts" in str(exc):  # the equations K D21 = F (ours) cannot hold on the given structure
            why = str(exc).split(": drop one")[0]
            raise ProblemError(
                f"a finite H2 norm needs D12 K D21 = D11 ({', '.join(nonzero)} != 0), imposed as equations "
                "K D21 = D12^+ D11 on the gain, and this gain structure (mask, ties, fixed values) cannot meet them "
                f"({why}): no gain of it has a finite H2 norm"
            ) from None
        if "no gain parameter is left" not in str(exc):
            raise
    # the constraint fixes every entry: the gain it forces, and its loop
    free = np.argwhere(full)
    Mx = np.zeros((len(eqs), len(free)))
    rhs = np.zeros(len(eqs))
    col = {tuple(e): q for q, e in enumerate(free.tolist())}
    for r, (coeffs, b) in enumerate(eqs):
        for e, a in coeffs.items():
            Mx[r, col[e]] = a
        rhs[r] = b
    Kf = np.zeros((m, ny))
    Kf[full] = np.linalg.lstsq(Mx, rhs, rcond=None)[0]
    Kf[np.abs(Kf) <= 1e-14 * max(1.0, np.abs(Kf).max())] = 0.0
    loop = Problem(plant, wts["Q"], wts["R"], X0, points, **base)
    h2 = h2_norm_squared(loop, Kf)
    stable = bool(np.isfinite(h2))
    what = "K = 0" if not Kf.any() else f"K = {np.array2string(Kf, precision=4)}"
    message = (
        f"a finite H2 norm needs D12 K D21 = D11 ({', '.join(nonzero)} != 0), which forces every entry of the gain "
        f"({what}): nothing is left to design; "
        + (
            f"that loop is stable, its squared H2 norm {h2:.8g} is the design"
            if stable
            else ("the open loop" if not Kf.any() else "that loop") + " is unstable, so no gain gives a finite H2 norm"
        )
    )
    raise ForcedGain(message, Kf, stable, h2, loop)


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
    d = problem.disturbance
    out = np.full(problem.n_points, np.inf)
    for i in range(problem.n_points):
        ev = np.linalg.eigvals(Acl[i])
        if (np.abs(ev).max() >= 1) if problem.discrete else (ev.real.max() >= 0):
            continue
        X0 = problem.X0
        extra = problem.cost_offset
        if d is not None:  # the disturbance through the measurement, written out here
            Bw = d.B1 - problem.B[i] @ C @ d.D21
            X0 = Bw @ Bw.T
            if d.D11 is not None:
                extra += float(np.sum((d.D11 - d.D12 @ C @ d.D21) ** 2))
        if problem.discrete:
            P = solve_discrete_lyapunov(Acl[i], X0)
        else:
            P = solve_continuous_lyapunov(Acl[i], -X0)
        out[i] = float(np.sum(M[i] * P)) + extra
    return out


def h2_norm_squared(*args: Any, discrete: bool = False, D11: Any = None, D21: Any = None) -> float:
    """``||T_zw||_2^2`` of the loop closed by ``u = -K y`` (D11 = D21 = 0), by scipy, independently of
    the design code.

    Two forms: ``h2_norm_squared(problem, K)``, the weighted mean over a problem's design points
    (one model: its squared norm) of :func:`h2_norms_squared`; or ``h2_norm_squared(A, B1, B, C1,
    C, D12, K)``, the plant's matrices: the controllability Gramian P of ``(A - B K C, B1 - B K D21)``
    and ``Tr(Cz P Cz')`` with ``Cz = C1 - D12 K C``; inf if the loop is unstable or, in continuous
    time, if its feedthrough ``D11 - D12 K D21`` is not zero (to 1e-12 relative). ``discrete``: the
    Gramian of the sampled loop (``P = Acl P Acl' + Bw Bw'``) plus ``||D11 - D12 K D21||_F^2``; a
    problem knows its own time base. ``D11`` and ``D21`` default to zero.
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
    nw, nz = B1.shape[1], C1.shape[0]
    D21 = np.zeros((p, nw)) if D21 is None else _mat("D21", D21)
    D11 = np.zeros((nz, nw)) if D11 is None else _mat("D11", D11)
    if D21.shape != (p, nw) or D11.shape != (nz, nw):
        raise DimensionError(f"h2_norm_squared: D21 must be {p}x{nw} and D11 {nz}x{nw}")
    Acl = A - B @ K @ C
    Bw = B1 - B @ K @ D21
    Dcl = D11 - D12 @ K @ D21
    ev = np.linalg.eigvals(Acl)
    if (np.abs(ev).max() >= 1) if discrete else (ev.real.max() >= 0):
        return float("inf")
    if not discrete and np.abs(Dcl).max(initial=0.0) > 1e-12 * max(1.0, np.abs(D11).max(initial=0.0)):
        return float("inf")  # white noise straight through to z
    P = solve_discrete_lyapunov(Acl, Bw @ Bw.T) if discrete else solve_continuous_lyapunov(Acl, -Bw @ Bw.T)
    Cz = C1 - D12 @ K @ C
    return float(np.trace(Cz @ P @ Cz.T)) + (float(np.sum(Dcl * Dcl)) if discrete else 0.0)
