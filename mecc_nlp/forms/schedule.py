"""Gain scheduling: ``C(sigma) = sum_j phi_j(sigma) C_j`` over the envelope, as a constant-gain problem.

The scheduling variables sigma are functions of a design point's coordinates (the
RPV: airspeed and altitude, or the dynamic pressure computed from them), the
basis functions phi_j polynomials in them of a given total degree (the constant
first) or a user's function. At design point i the closed loop is

    A_i - B_i C(sigma_i) H_i = A_i - B_i [C_1 ... C_J] (phi(sigma_i) (x) H_i),

so the scheduled problem is the paper's constant-gain problem on the plant whose
outputs are the fed-back outputs times each basis function: ``H~ = phi (x) H``
(J m' outputs), the gain ``C~ = [C_1 ... C_J]`` (m x J m'). Every method, the
verification, the post-check on the envelope grid, the envelope cost and the
responses work on it unchanged, and evaluate C(sigma) wherever they look. The
plant's parameters are extended by the point's coordinates (``w~ = [w, coords]``,
the envelope's map likewise), so the basis is evaluated wherever the plant is.

The structure (mask and ties) applies to each coefficient matrix C_j; fixed
values and equations with a non-zero right-hand side would fix every
coefficient, and are refused.

Polynomials are in the variables scaled to [-1, 1] over their range (the
envelope's bounds for a coordinate, the design points' range for a computed
variable): the same space of schedules, better conditioned coefficients.
"""

from __future__ import annotations

import functools
import itertools
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from mecc_nlp.errors import MeccWarning, OptionError, ProblemError
from mecc_nlp.model.plant import Plant, PlantTransform
from mecc_nlp.model.points import Envelope, PointSet
from mecc_nlp.model.problem import Problem

if TYPE_CHECKING:
    from mecc_nlp.result import Result

#: The most basis functions (each multiplies the free gains).
MAX_BASIS = 64


@dataclass(frozen=True)
class Schedule:
    """What a scheduled gain depends on, and how.

    Parameters
    ----------
    variables : sequence of str
        The scheduling variables: coordinate names of the problem's points
        (``"airspeed"``, ``"altitude"``; ``w1, ...`` when the points have no
        coordinates of their own) or names of ``functions``.
    degree : int
        Total degree of the polynomial basis (1: affine, 2: quadratic); ignored
        with ``basis``.
    functions : dict, optional
        Computed variables, name -> ``f(coords) -> (M,)`` of the point
        coordinates (M x d), e.g. the dynamic pressure from airspeed and altitude.
    basis : callable, optional
        ``basis(sigma) -> (M, J)``: the user's basis functions of the scheduling
        variables (M x s, unscaled); it should contain the constant for the
        constant design to be a schedule.
    ranges : sequence of (lo, hi), optional
        Each variable's range, over which the polynomial basis scales it to [-1, 1]
        (default: the envelope's bounds for a coordinate, the design points' range for a
        computed variable). A schedule's coefficients mean the gains they were designed as
        only with the ranges of their design: give these (a gain file's ``schedule`` ->
        ``ranges``) to evaluate them on other points.
    """

    variables: Sequence[str]
    degree: int = 1
    functions: dict | None = None
    basis: Callable[[np.ndarray], Any] | None = None
    ranges: Sequence | None = None

    def __post_init__(self) -> None:
        v = self.variables
        if isinstance(v, str):
            v = [s.strip() for s in v.split(",") if s.strip()]
        if not isinstance(v, (list, tuple)) or not v or not all(isinstance(s, str) and s for s in v):
            raise OptionError(
                f"the schedule's variables must be names (e.g. 'airspeed,altitude'); got {self.variables!r}"
            )
        if len(set(v)) != len(v):
            raise OptionError(f"the schedule names a variable twice: {', '.join(v)}")
        object.__setattr__(self, "variables", tuple(v))
        if self.basis is None:
            if isinstance(self.degree, bool) or not isinstance(self.degree, (int, np.integer)) or self.degree < 0:
                raise OptionError(f"the schedule's degree must be a whole number >= 0; got {self.degree!r}")
            n = len(monomials(len(v), int(self.degree)))
            if n > MAX_BASIS:
                raise OptionError(
                    f"degree {self.degree} in {len(v)} variables makes {n} basis functions (at most {MAX_BASIS}); "
                    "lower the degree"
                )
        elif not callable(self.basis):
            raise OptionError(
                f"the schedule's basis must be a callable sigma -> (M, J); got {type(self.basis).__name__}"
            )
        if self.functions is not None and not isinstance(self.functions, dict):
            raise OptionError("the schedule's functions must be a dict name -> f(coords)")
        if self.ranges is not None:
            object.__setattr__(self, "ranges", _ranges(self.ranges, v))

    def describe(self) -> str:
        """The schedule in words, e.g. ``affine in airspeed, altitude``."""
        if self.basis is not None:
            return f"{getattr(self.basis, '__name__', 'a user basis')} of {', '.join(self.variables)}"
        kind = {0: "constant", 1: "affine", 2: "quadratic", 3: "cubic"}.get(int(self.degree), f"degree {self.degree}")
        return f"{kind} in {', '.join(self.variables)}"


def _ranges(ranges: Any, variables: Sequence[str]) -> tuple:
    """The schedule's ranges checked: one finite (lo, hi) with lo < hi per variable."""
    want = f"one (lo, hi) per scheduling variable ({', '.join(variables)}), finite numbers with lo < hi"
    try:
        r = np.asarray(ranges, dtype=float)
    except (TypeError, ValueError):
        raise OptionError(f"the schedule's ranges must be {want}; got {ranges!r}") from None
    if r.shape != (len(variables), 2) or not np.isfinite(r).all() or not (r[:, 0] < r[:, 1]).all():
        raise OptionError(f"the schedule's ranges must be {want}; got {ranges!r}")
    return tuple((float(a), float(b)) for a, b in r)


def monomials(s: int, degree: int) -> list[tuple[int, ...]]:
    """Exponent tuples of the monomials of total degree <= degree in s variables, constant first."""
    out = [e for d in range(degree + 1) for e in itertools.product(range(d + 1), repeat=s) if sum(e) == d]
    return sorted(set(out), key=lambda e: (sum(e), [-x for x in e]))


@dataclass(frozen=True)
class BoundSchedule:
    """A schedule bound to a point set's coordinates: the variables' columns, ranges and labels."""

    schedule: Schedule
    coord_names: tuple
    columns: tuple  # per variable: a coordinate index, or None for a function
    lo: np.ndarray
    hi: np.ndarray

    def sigma(self, coords: np.ndarray) -> np.ndarray:
        """The scheduling variables at M x d coordinates: M x s."""
        c = np.atleast_2d(np.asarray(coords, dtype=float))
        cols = []
        for name, j in zip(self.schedule.variables, self.columns):
            if j is not None:
                cols.append(c[:, j])
                continue
            try:
                v = np.asarray((self.schedule.functions or {})[name](c), dtype=float).reshape(-1)
            except Exception as exc:  # the user's function: say which
                raise ProblemError(f"the scheduling variable {name!r} raised {type(exc).__name__}: {exc}") from exc
            if v.shape[0] != c.shape[0] or not np.isfinite(v).all():
                raise ProblemError(f"the scheduling variable {name!r} must return one finite number per point")
            cols.append(v)
        return np.stack(cols, axis=1)

    def phi(self, coords: np.ndarray) -> np.ndarray:
        """The basis functions at M x d coordinates: M x J."""
        s = self.sigma(coords)
        sch = self.schedule
        if sch.basis is not None:
            try:
                P = np.asarray(sch.basis(s), dtype=float)
            except Exception as exc:
                raise ProblemError(f"the schedule's basis raised {type(exc).__name__}: {exc}") from exc
            if P.ndim == 1:
                P = P[:, None]
            if P.ndim != 2 or P.shape[0] != s.shape[0] or P.shape[1] == 0 or not np.isfinite(P).all():
                raise ProblemError(
                    f"the schedule's basis must return an M x J array (J >= 1 functions) of finite numbers at the "
                    f"M = {s.shape[0]} points; got "
                    + (f"shape {P.shape}" if np.isfinite(P).all() else f"non-finite values (shape {P.shape})")
                )
            return P
        x = 2.0 * (s - self.lo) / (self.hi - self.lo) - 1.0
        return np.stack([np.prod(x ** np.array(e), axis=1) for e in monomials(s.shape[1], int(sch.degree))], axis=1)

    def labels(self, J: int | None = None) -> list[str]:
        """Each basis function in words (monomials of the scaled variables; ``phi1, ...`` for a user
        basis of J functions)."""
        sch = self.schedule
        if sch.basis is not None:
            return [f"phi{j + 1}" for j in range(int(J or 0))]
        out = []
        for e in monomials(len(sch.variables), int(sch.degree)):
            terms = [f"{v}^{k}" if k > 1 else v for v, k in zip(sch.variables, e) if k]
            out.append("*".join(terms) if terms else "1")
        return out


def bind(schedule: Schedule, problem: Problem) -> BoundSchedule:
    """The schedule on the problem's coordinates, its variables' ranges from the envelope (a coordinate)
    or from the design points (a computed variable)."""
    pts = problem.points
    names = tuple(pts.coord_names)
    funcs = schedule.functions or {}
    cols: list[int | None] = []
    for v in schedule.variables:
        if v in funcs:
            if not callable(funcs[v]):
                raise OptionError(f"the scheduling variable {v!r} must be a function of the coordinates")
            cols.append(None)
        elif v in names:
            cols.append(names.index(v))
        else:
            known = list(names) + list(funcs)
            raise OptionError(
                f"unknown scheduling variable {v!r}; the coordinates and functions are {', '.join(known)}"
            )
    env = problem.envelope
    tmp = BoundSchedule(schedule, names, tuple(cols), np.zeros(len(cols)), np.ones(len(cols)))
    s = tmp.sigma(pts.coords)
    if schedule.ranges is not None:  # the ranges of the coefficients' design
        r = np.array(schedule.ranges, dtype=float)
        return BoundSchedule(schedule, names, tuple(cols), r[:, 0].copy(), r[:, 1].copy())
    lo, hi = s.min(axis=0), s.max(axis=0)
    flat = hi - lo <= 1e-12 * np.maximum(1.0, np.abs(hi))
    if flat.any() and schedule.basis is None and schedule.degree > 0:
        v = schedule.variables[int(np.argmax(flat))]
        raise ProblemError(
            f"the scheduling variable {v!r} takes one value over the design points: the schedule's slope in it is "
            "not determined by the design (spread the points, or schedule on other variables)"
        )
    if env is not None and tuple(env.names) == names:
        for q, j in enumerate(cols):
            if j is not None:
                lo[q], hi[q] = env.bounds[j]
    return BoundSchedule(schedule, names, tuple(cols), lo, hi)


class Scheduled(PlantTransform):
    """The plant with outputs ``phi(sigma) (x) H`` at parameters ``[w, coords]`` (see the module)."""

    def __init__(self, plant: Plant, bound: BoundSchedule, k: int):
        self.plant, self.bound, self.k = plant, bound, int(k)

    def stack(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        W = np.atleast_2d(W)
        A, B, H = self.plant.stack(W[:, : self.k])
        if H is None:
            H = np.broadcast_to(np.eye(A.shape[1]), (A.shape[0],) + A.shape[1:])
        P = self.bound.phi(W[:, self.k :])  # (M, J)
        Ht = (P[:, :, None, None] * H[:, None]).reshape(A.shape[0], -1, A.shape[2])
        return A, B, Ht


def _extended_w(coords: ArrayLike, to_w: Callable[[np.ndarray], ArrayLike]) -> np.ndarray:
    """``[to_w(coords), coords]``: the scheduled plant's parameters (a module function, so it pickles)."""
    c = np.atleast_2d(np.asarray(coords, dtype=float))
    return np.concatenate([np.atleast_2d(to_w(c)), c], axis=1)


@dataclass(frozen=True)
class ScheduledGain:
    """``C(sigma) = sum_j phi_j(sigma) C_j``: the coefficients and the bound schedule."""

    coefficients: np.ndarray  # J x m x m'
    bound: BoundSchedule

    def at(self, coords: Any) -> np.ndarray:
        """The gain at M x d coordinates (M x m x m'); one point gives m x m'."""
        names = self.bound.coord_names
        d = len(names)
        want = f"{d} coordinate(s) ({', '.join(names)}) per point: a vector of {d} or an M x {d} array"
        try:
            c = np.asarray(coords, dtype=float)
        except (TypeError, ValueError):
            raise ProblemError(f"ScheduledGain.at takes {want} of numbers; got {coords!r}") from None
        one = c.ndim == 1
        if c.ndim not in (1, 2) or c.shape[-1] != d or c.size == 0:
            raise ProblemError(f"ScheduledGain.at takes {want}; got an array of shape {c.shape}")
        if not np.isfinite(c).all():
            raise ProblemError(f"ScheduledGain.at takes finite coordinates ({', '.join(names)}); got {coords!r}")
        c2 = np.atleast_2d(c)
        sig = self.bound.sigma(c2)
        lo, hi = self.bound.lo, self.bound.hi
        slack = 1e-9 * np.maximum(hi - lo, np.abs(hi))
        out = (sig < lo - slack) | (sig > hi + slack)
        if out.any():  # the polynomial beyond its range: a gain no design or check has seen
            q = int(np.argmax(out.any(axis=0)))
            v = self.bound.schedule.variables[q]
            warnings.warn(
                f"the schedule is evaluated outside the range it was designed over: {v} = "
                f"{sig[:, q][out[:, q]][0]:,.6g} (range {lo[q]:,.6g}..{hi[q]:,.6g}); the gain there is an "
                "extrapolation, checked by nothing",
                MeccWarning,
                stacklevel=2,
            )
        P = self.bound.phi(c2)
        G = np.einsum("ij,jab->iab", P, self.coefficients)
        return G[0] if one else G

    def to_dict(self) -> dict:
        """The schedule, its variables, ranges, basis and coefficients as plain JSON types."""
        return {
            "schedule": self.bound.schedule.describe(),
            "variables": list(self.bound.schedule.variables),
            "ranges": [[float(a), float(b)] for a, b in zip(self.bound.lo, self.bound.hi)],
            "basis": self.bound.labels(self.coefficients.shape[0]),
            "coefficients": self.coefficients.tolist(),
        }


def scheduled_problem(problem: Problem, schedule: Schedule) -> Problem:
    """The constant-gain problem of a scheduled gain (see the module docstring)."""
    return _scheduled(problem, schedule)[0]


def _scheduled(problem: Problem, schedule: Schedule) -> tuple[Problem, BoundSchedule]:
    """:func:`scheduled_problem` and the schedule bound to the problem's points."""
    if not isinstance(schedule, Schedule):
        raise OptionError(f"schedule must be a mecc_nlp.forms.schedule.Schedule; got {type(schedule).__name__}")
    if problem.disturbance is not None:
        raise ProblemError(
            "a scheduled gain is not supported with a disturbance through the measurement (D21 != 0): the noise "
            "would reach u through C(sigma) D21, different at every point, and the disturbance's X0(K) holds one "
            "constant D21; design a constant gain (mecc_nlp.design) or a compensator instead"
        )
    if np.any(problem.gains.offset != 0):
        raise ProblemError(
            "a scheduled gain takes a mask and ties, not fixed values or equations with a non-zero right-hand side "
            "(they would fix every coefficient of the schedule)"
        )
    bound = bind(schedule, problem)
    pts = problem.points
    P = bound.phi(pts.coords)
    J = P.shape[1]
    if J > MAX_BASIS:
        raise OptionError(f"the schedule's basis has {J} functions (at most {MAX_BASIS})")
    labels = bound.labels(J)
    k = pts.w.shape[1]
    outs = [o if lab == "1" else f"{o}*{lab}" for lab in labels for o in problem.output_names]
    units = [u for _ in labels for u in problem.output_units]
    plant = Plant.from_model(
        Scheduled(problem.labelled_plant(), bound, k),
        state_names=problem.state_names,
        input_names=problem.input_names,
        output_names=outs,
        state_units=problem.state_units,
        input_units=problem.input_units,
        output_units=units,
        dt=problem.dt,
    )
    W = np.concatenate([pts.w, pts.coords], axis=1)
    new_pts = PointSet(W, pts.weights, pts.coords, pts.coord_names, pts.coord_units, pts.rule)
    env = problem.envelope
    new_env = None
    if env is not None:
        new_env = Envelope(  # [to_w(c), c] is monotone where to_w is (the certificate's declaration carried)
            env.names, env.units, env.bounds, functools.partial(_extended_w, to_w=env.to_w), env.density,
            monotone=env.monotone,
        )  # fmt: skip
    mp = problem.n_outputs
    mask = np.tile(problem.mask, (1, J))
    ties = None
    if problem.ties:  # each coefficient's entries tied as the constant gain's
        ties = []
        for j in range(J):
            for t in problem.ties:
                a, b = t[0], t[1]
                ja = (a[0], _shift(problem, a[1], j * mp))
                jb = (b[0], _shift(problem, b[1], j * mp))
                ties.append((ja, jb, *t[2:]))
    fixed = None
    if problem.fixed:  # fixed at 0 (checked above): per coefficient
        items = problem.fixed.items() if isinstance(problem.fixed, dict) else problem.fixed
        fixed = [((e[0], _shift(problem, e[1], j * mp)), 0.0) for j in range(J) for e, _ in items]
    eqs = None
    if problem.equations:  # homogeneous ones only (checked above): per coefficient
        eqs = [({(e[0], _shift(problem, e[1], j * mp)): a for e, a in eq[0].items()}, 0.0)
               for j in range(J) for eq in problem.equations]  # fmt: skip
    sp = problem.derive(
        plant,
        points=new_pts,
        envelope=new_env,
        mask=mask,
        ties=ties,
        fixed=fixed,
        equations=eqs,
        name=f"{problem.name}, scheduled ({schedule.describe()})",
        info={**problem.info, "schedule": schedule.describe()},
    )
    return sp, bound


def _shift(problem: Problem, out: Any, offset: int) -> int:
    """An output (index or name) of the constant gain as a column of coefficient block ``offset / m'``."""
    j = problem.output_names.index(out) if isinstance(out, str) else int(out)
    return j + offset


def scheduled_gain(
    problem: Problem, scheduled: Problem, C: np.ndarray, schedule: Schedule, bound: BoundSchedule | None = None
) -> ScheduledGain:
    """The schedule of a gain of the scheduled problem (``bound``: the schedule already bound to the
    problem's points, :func:`bind`)."""
    bound = bind(schedule, problem) if bound is None else bound
    mp = problem.n_outputs
    J = scheduled.n_outputs // mp
    C = np.asarray(C, dtype=float)
    return ScheduledGain(np.stack([C[:, j * mp : (j + 1) * mp] for j in range(J)]), bound)


def design_scheduled(
    problem: Problem,
    schedule: Schedule,
    *,
    method: str | None = None,
    options: dict | None = None,
    start: Any = None,
) -> Result:
    """Design a scheduled gain: the constant design first (its gain the start, the constant
    coefficient), then the scheduled problem. Returns the scheduled problem's
    :class:`~mecc_nlp.Result` with ``schedule`` set (:class:`ScheduledGain`)."""
    import dataclasses

    from mecc_nlp.driver import design

    sp, bound = _scheduled(problem, schedule)
    P = bound.phi(problem.points.coords)
    first = design(problem, method=method, options=options, start=start)
    C0 = None
    if first.gain is not None and first.status != "not_stabilizing":
        # the constant gain as a schedule: coefficients c_j with sum_j phi_j(sigma_i) c_j = 1 at every point
        c, *_ = np.linalg.lstsq(P, np.ones(P.shape[0]), rcond=None)
        if np.allclose(P @ c, 1.0, atol=1e-9):
            C0 = np.concatenate([cj * first.gain for cj in c], axis=1)
            C0 = np.where(sp.mask, C0, 0.0)
    res = design(sp, method=method, options=options, start=C0)
    sg = None if res.gain is None else scheduled_gain(problem, sp, res.gain, schedule, bound)
    start_info = res.start
    if C0 is not None and isinstance(res.start, dict):
        start_info = {**res.start, "how": "the constant design as the schedule's constant part"}
    return dataclasses.replace(res, schedule=sg, constant=first, start=start_info)
