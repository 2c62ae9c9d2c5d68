"""Design point sets: the points w_i in parameter space and their weights.

A :class:`PointSet` holds the parameter vectors w_i (N x k) the plant family is
evaluated at, the weights p_i (non-negative, summing to one: the discrete
probability mass of eq. (9) of the paper), and optionally the same points in
the scenario's physical coordinates (airspeed and altitude for the RPV), which
reports show instead of w.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mecc_nlp.errors import DimensionError, MeccError, ProblemError, ResourceError, compact, shown
from mecc_nlp.model.plant import real_array

#: Tolerance on ``sum(weights) == 1``.
WEIGHT_SUM_TOL = 1e-9


def _labels(what: str, given: Any, d: int, default: Sequence[str]) -> tuple[str, ...]:
    """Names or units of the coordinates: a string each, in order (a single string: one coordinate)."""
    if given is None:
        return tuple(default)
    if isinstance(given, str):
        given = (given,)
    if isinstance(given, (set, frozenset, dict)) or not np.iterable(given):
        raise ProblemError(f"{what} must be a list of {d} strings, in order; got a {type(given).__name__} {given!r}")
    given = tuple(given)
    if not all(isinstance(x, str) for x in given):
        raise ProblemError(f"{what} must be strings; got {list(given)!r}")
    return given


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PointSet:
    """Design points and weights.

    Parameters
    ----------
    w : array_like, N x k
        Parameter vectors (one row a point). A 1-D array is one parameter.
    weights : array_like, N, optional
        Non-negative weights summing to one; default equal weights.
    coords : array_like, N x d, optional
        The same points in physical coordinates; default ``w``.
    coord_names, coord_units : sequence of str, optional
        Names and units of the physical coordinates.
    rule : str, optional
        How the points were chosen (for reports).
    """

    w: Any
    weights: Any = None
    coords: Any = None
    # typed without None: __post_init__ always fills them in (the constructor takes None for them)
    coord_names: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    coord_units: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    rule: str = "explicit"

    def __post_init__(self) -> None:
        w = real_array("design points w", self.w, what="an N x k array of numbers (one row a point)")
        if w.ndim == 1:
            w = w.reshape(-1, 1)
        if w.ndim != 2:
            raise DimensionError(f"design points w must be N x k (one row a point); got shape {w.shape}")
        N = w.shape[0]
        if N == 0:
            raise ProblemError("the point set is empty: give at least one design point")
        if not np.isfinite(w).all():
            raise ProblemError(f"design point {int(np.argwhere(~np.isfinite(w))[0, 0])} has a non-finite coordinate")
        if self.weights is None:
            p = np.full(N, 1.0 / N)
        else:
            p = real_array("weights", self.weights, what="N numbers (one per design point)").reshape(-1)
            if p.size != N:
                raise DimensionError(f"weights must number {N} (one per design point); got {p.size}")
            if not np.isfinite(p).all():
                raise ProblemError("weights must be finite numbers")
            if (p < 0).any():
                i = int(np.argmax(p < 0))
                raise ProblemError(f"weights must be non-negative; weight {i} is {p[i]:.6g}")
            with np.errstate(over="ignore"):
                total = p.sum()
            if not np.isfinite(total):
                raise ProblemError(
                    f"weights must sum to one; their sum overflows double precision (largest weight {p.max():.6g}); "
                    "give relative weights normalised by mecc_nlp.model.points.normalise_weights(w), which "
                    "divides by the largest first"
                )
            if abs(total - 1.0) > WEIGHT_SUM_TOL:
                raise ProblemError(f"weights must sum to one; they sum to {total:.12g} (divide them by their sum)")
        coords = w if self.coords is None else real_array("coords", self.coords, what="an N x d array of numbers")
        if coords.ndim == 1:
            coords = coords.reshape(-1, 1)
        if coords.shape[0] != N:
            raise DimensionError(f"coords must have one row per design point ({N}); got shape {coords.shape}")
        d = coords.shape[1]
        names = _labels("coord_names", self.coord_names, d, [f"w{j + 1}" for j in range(d)])
        units = _labels("coord_units", self.coord_units, d, [""] * d)
        if len(names) != d or len(units) != d:
            raise DimensionError(f"coord_names and coord_units must number {d}; got {len(names)} and {len(units)}")
        object.__setattr__(self, "w", _ro(w))
        object.__setattr__(self, "weights", _ro(p))
        object.__setattr__(self, "coords", _ro(coords))
        object.__setattr__(self, "coord_names", names)
        object.__setattr__(self, "coord_units", units)

    def __len__(self) -> int:
        return self.w.shape[0]

    def label(self, i: int) -> str:
        """A readable name of point i in physical coordinates, e.g. ``290 kt, 36,000 ft``
        (``the one model`` for a point set without coordinates)."""
        if self.coords.shape[1] == 0:
            return "the one model"
        return format_point(self.coords[i], self.coord_units)

    def repeated(self, times: int) -> PointSet:
        """Every point ``times`` times over, weights divided accordingly."""
        if isinstance(times, bool) or not isinstance(times, (int, np.integer)) or times < 1:
            raise ProblemError(f"repeated takes a whole number of times >= 1; got {shown(times)}")
        return PointSet(
            np.repeat(self.w, times, axis=0),
            np.repeat(self.weights, times) / times,
            np.repeat(self.coords, times, axis=0),
            self.coord_names,
            self.coord_units,
            rule=f"{self.rule} x{times}",
        )


def normalise_weights(raw: Any, what: str = "weights") -> np.ndarray:
    """Relative weights (finite, non-negative, not all zero) divided by their sum, without overflow:
    divided by the largest first, so that weights near the largest double (1e308) normalise too."""
    p = real_array(what, raw, what="numbers").reshape(-1)
    bad = np.flatnonzero(~np.isfinite(p) | (p < 0))
    if bad.size:
        raise ProblemError(f"{what}: weight {bad[0]} is {p[bad[0]]:g}; weights must be finite and >= 0")
    top = p.max(initial=0.0)
    if not top > 0:
        raise ProblemError(f"{what} are all zero; give at least one positive weight")
    with np.errstate(over="ignore"):
        total = p.sum()
    if not np.isfinite(total):  # the sum overflows: divide by the largest first
        p = p / top
        total = p.sum()
    return p / total


#: Bytes per design point and matrix entry that building a problem holds at once: the stacked
#: plant (A, B, H), its read-only copies, and the closed loops and Lyapunov matrices of a solve.
PROBLEM_BYTES_PER_ENTRY = 8 * 6
#: Bytes per point and coordinate of building a point set (the grid, its mesh, w, coords, copies).
POINT_BYTES_PER_COORD = 8 * 8


def _fmt_bytes(b: float) -> str:
    return f"{b / 2**30:.1f} GiB" if b >= 2**30 else f"{b / 2**20:.0f} MB"


def _available_bytes() -> float:
    from mecc_nlp.methods.limits import available_mb

    return available_mb() * 2**20


def check_points_memory(N: int, d: int, what: str = "the point set") -> None:
    """Refuse (:class:`ResourceError`) a point set of N points in d coordinates whose arrays would
    not fit in the memory available, before any is allocated."""
    need = float(min(N, 10**300)) * max(d, 1) * POINT_BYTES_PER_COORD
    avail = _available_bytes()
    if need > avail:
        raise ResourceError(
            f"{what} of N = {compact(N)} points in {d} coordinate{'s' if d != 1 else ''} would need about "
            f"{_fmt_bytes(need)} of memory; {_fmt_bytes(avail)} is available. Give fewer design points"
        )


def check_problem_memory(plant: Any, points: Any) -> None:
    """Refuse (:class:`ResourceError`) a problem whose stacked plant at the design points would not
    fit in the memory available, before stacking it: the plant is evaluated at the first point for
    its sizes, and ``N (n^2 + n m + m' n)`` entries are needed several times over."""
    N = len(points)
    if N < 10_000:
        return
    A, B, H = plant.stack(points.w[:1])
    check_problem_size(N, A.shape[1], B.shape[2], H.shape[1])


def check_problem_size(N: int, n: int, m: int, mp: int) -> None:
    """Refuse (:class:`ResourceError`) N design points of a plant of n states, m inputs and m'
    outputs when its stacked matrices would not fit in the memory available (a scenario calls it
    before building its points)."""
    need = float(min(N, 10**300)) * (n * n + n * m + mp * n) * PROBLEM_BYTES_PER_ENTRY  # (an int beyond floats)
    avail = _available_bytes()
    if need > avail:
        raise ResourceError(
            f"the problem at N = {compact(N)} design points ({n} states, {m} input{'s' if m != 1 else ''}, {mp} "
            f"output{'s' if mp != 1 else ''}) would need about {_fmt_bytes(need)} of memory for its plant "
            f"matrices alone; {_fmt_bytes(avail)} is available. Give fewer design points (the expected cost "
            "converges with a few dozen to a few hundred: mecc-nlp convergence)"
        )


def format_point(values: Sequence[float], units: Sequence[str]) -> str:
    """``290 kt, 36,000 ft``: large values with thousands separators, small ones to 4 digits."""
    parts = []
    for value, unit in zip(values, units):
        text = f"{value:,.0f}" if abs(value) >= 100 else f"{value:.4g}"
        parts.append(f"{text} {unit}".strip())
    return ", ".join(parts)


def grid_side(N: int) -> int:
    """The side of a square grid of N points; a clear error when N is no perfect square."""
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise ProblemError(f"the number of design points must be a positive whole number; got {shown(N)}")
    side = math.isqrt(int(N))
    if side * side != N:
        lo, hi = side * side, (side + 1) ** 2
        raise ProblemError(
            f"a uniform grid needs a perfect square number of points (sqrt(N) per axis); "
            f"got N = {N}. The nearest are {lo if lo else 1} and {hi}"
        )
    return side


def uniform_grid(bounds: Sequence[tuple[float, float]], per_axis: int | Sequence[int]) -> np.ndarray:
    """A tensor grid, corners included, equally spaced in each coordinate.

    Parameters
    ----------
    bounds : sequence of (low, high)
        One pair per coordinate, ``low <= high``.
    per_axis : int or sequence of int
        Points per coordinate (1 gives the midpoint).

    Returns
    -------
    ndarray, (prod(per_axis), d)
        The points, the first coordinate varying slowest.
    """
    raw = real_array("bounds", bounds, what="(low, high) pairs of real numbers, one per coordinate")
    if raw.ndim != 2 or raw.shape[1] != 2:
        raise DimensionError(f"bounds must be (low, high) pairs, one per coordinate; got shape {raw.shape}")
    bounds = [(float(lo), float(hi)) for lo, hi in raw]
    for j, (lo, hi) in enumerate(bounds):
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise ProblemError(f"bound {j} must be finite; got ({lo}, {hi})")
        if lo > hi:
            raise ProblemError(f"bound {j} is reversed: low {lo:g} > high {hi:g}; give (low, high)")
    if np.isscalar(per_axis):
        per_axis = [per_axis] * len(bounds)  # type: ignore[list-item]  # any scalar: checked below
    if not isinstance(per_axis, (list, tuple, np.ndarray)):
        raise ProblemError(f"per_axis must be a whole number of points or a list of them; got {shown(per_axis)}")
    if len(per_axis) != len(bounds):
        raise DimensionError(f"per_axis must have {len(bounds)} entries (one per coordinate); got {len(per_axis)}")
    for k in per_axis:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ProblemError(f"each axis needs at least one point (a whole number); got {shown(k)}")
    check_points_memory(math.prod(int(k) for k in per_axis), len(bounds), "a tensor grid")
    axes = []
    for (lo, hi), k in zip(bounds, per_axis):
        axes.append(np.array([(lo + hi) / 2]) if k == 1 else np.linspace(lo, hi, k))
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.column_stack([g.reshape(-1) for g in mesh])


# ------------------------------------------------------------------ rules over a box
RULES = ("uniform", "gauss", "sobol")


def per_axis_count(N: int, d: int, rule: str) -> int:
    """Points per axis of a tensor rule with N points in d dimensions (N must be a d-th power)."""
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise ProblemError(f"the number of design points must be a positive whole number; got {shown(N)}")
    k = int(round(N ** (1.0 / d)))
    for cand in (k - 1, k, k + 1):
        if cand >= 1 and cand**d == N:
            return cand
    lo = max(int(np.floor(N ** (1.0 / d))), 1)
    raise ProblemError(
        f"the {rule} rule is a tensor grid: N must be a perfect {'square' if d == 2 else f'power {d}'} "
        f"(points per axis ** {d}); got N = {N}. The nearest are {lo**d} and {(lo + 1) ** d}"
    )


def gauss_legendre(
    bounds: Sequence[tuple[float, float]], per_axis: int | Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss-Legendre nodes over a box and their weights (summing to one).

    With k nodes per axis the rule integrates every polynomial of degree up to
    2k - 1 in each coordinate exactly (the mean over the box, for a uniform density).
    """
    box = [tuple(map(float, b)) for b in bounds]
    if isinstance(per_axis, (int, np.integer)):
        per_axis = [int(per_axis)] * len(box)
    check_points_memory(math.prod(int(k) for k in per_axis), len(box), "a Gauss-Legendre rule")
    nodes, weights = [], []
    for (lo, hi), k in zip(box, per_axis):
        if k < 1:
            raise ProblemError(f"each axis needs at least one Gauss-Legendre node; got {k}")
        if lo > hi:
            raise ProblemError(f"bound is reversed: low {lo:g} > high {hi:g}; give (low, high)")
        x, wt = np.polynomial.legendre.leggauss(k)
        nodes.append(lo + (x + 1.0) * (hi - lo) / 2.0)
        weights.append(wt / 2.0)
    grids = np.meshgrid(*nodes, indexing="ij")
    wgrid = np.meshgrid(*weights, indexing="ij")
    coords = np.column_stack([g.reshape(-1) for g in grids])
    w = np.prod(np.column_stack([g.reshape(-1) for g in wgrid]), axis=1)
    return coords, w / w.sum()


def sobol(bounds: Sequence[tuple[float, float]], N: int, seed: int = 0) -> np.ndarray:
    """N scrambled Sobol points over a box (scipy.stats.qmc), seeded for reproducibility."""
    import warnings

    from scipy.stats import qmc

    lo = np.array([b[0] for b in bounds], dtype=float)
    hi = np.array([b[1] for b in bounds], dtype=float)
    if (lo > hi).any():
        raise ProblemError("a bound is reversed: give (low, high) for every coordinate")
    check_points_memory(int(N), len(bounds), "a Sobol set")
    engine = qmc.Sobol(d=len(bounds), scramble=True, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # balance properties need N = 2^k; any N is allowed
        u = engine.random(N)
    return qmc.scale(u, lo, hi) if (hi > lo).all() else lo + u * (hi - lo)


def box_rule(
    bounds: Sequence[tuple[float, float]],
    N: int,
    rule: str = "uniform",
    density: Callable[[np.ndarray], np.ndarray] | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Points and weights of a rule over a box, optionally weighted by a density.

    Parameters
    ----------
    bounds : sequence of (low, high)
    N : int
        Number of points (a d-th power for the tensor rules).
    rule : {"uniform", "gauss", "sobol"}
        The paper's uniform grid (corners included, equal weights), tensor
        Gauss-Legendre, or scaled Sobol points with equal weights.
    density : callable, optional
        ``density(coords) -> (M,)`` non-negative values of a probability density
        over the box (up to a constant); the weights become rule weight x density,
        normalised. Default uniform.

    Returns
    -------
    coords : ndarray (N, d)
    weights : ndarray (N,), summing to one
    """
    d = len(bounds)
    if rule == "uniform":
        coords = uniform_grid(bounds, per_axis_count(N, d, rule))
        w = np.full(coords.shape[0], 1.0 / coords.shape[0])
    elif rule == "gauss":
        coords, w = gauss_legendre(bounds, per_axis_count(N, d, rule))
    elif rule == "sobol":
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
            raise ProblemError(f"the number of design points must be a positive whole number; got {shown(N)}")
        coords = sobol(bounds, int(N), seed)
        w = np.full(int(N), 1.0 / N)
    else:
        raise ProblemError(f"unknown point rule {rule!r}; choose one of: {', '.join(RULES)} (or give points)")
    if density is not None:
        # (an error of the density itself propagates: a scenario's caller names the scenario with it)
        dens = real_array("the density", density(coords), what="one real number per point").reshape(-1)
        if dens.shape[0] != coords.shape[0] or not np.isfinite(dens).all() or (dens < 0).any():
            raise ProblemError("the density must give one finite, non-negative value per point")
        if dens.sum() <= 0:
            raise ProblemError("the density is zero at every point of the rule; check it covers the envelope")
        w = normalise_weights(w * (dens / dens.max()), "the density's weights")
    return coords, w


#: Post-check grid points per envelope coordinate unless told otherwise.
DEFAULT_GRID = 101


@dataclass(frozen=True)
class Envelope:
    """The region a design must work over, in physical coordinates.

    Parameters
    ----------
    names, units : sequence of str
        One per coordinate (e.g. ``("airspeed", "altitude")``, ``("kt", "ft")``).
    bounds : sequence of (low, high)
        A box, one pair per coordinate.
    to_w : callable
        Maps an M x d array of physical points to the M x k parameter vectors w
        of the plant family.
    density : callable, optional
        ``density(coords) -> (M,)``: the probability density of the operating
        point over the box, up to a constant (default uniform). It weighs the
        design points of the quadrature rules and the envelope cost.
    monotone : bool, optional
        A declaration for the continuous-envelope certificate
        (:mod:`mecc_nlp.analysis.certificate`): every component of ``to_w`` is
        monotone in each coordinate over the box (either direction), so the range
        of w over any sub-box is spanned by its corners. Default False (the range
        is then sampled, and the certificate labelled an estimate).
    w_bounds : callable, optional
        ``w_bounds(lo, hi) -> (w_lo, w_hi)``: for M sub-boxes (``lo``, ``hi``: M x d
        corners) M x k arrays enclosing ``to_w`` over each, a rigorous range the
        certificate takes instead of the corners or samples.
    """

    names: Sequence[str]
    units: Sequence[str]
    bounds: Sequence[tuple[float, float]]
    to_w: Callable[[np.ndarray], np.ndarray]
    density: Callable[[np.ndarray], np.ndarray] | None = None
    monotone: bool = False
    w_bounds: Callable[[np.ndarray, np.ndarray], tuple] | None = None

    def __post_init__(self) -> None:
        raw = real_array("envelope bounds", self.bounds, what="(low, high) pairs of real numbers, one per coordinate")
        if raw.ndim != 2 or raw.shape[1] != 2:
            raise DimensionError(
                f"envelope bounds must be (low, high) pairs, one per coordinate; got shape {raw.shape}"
            )
        b = tuple((float(lo), float(hi)) for lo, hi in raw)
        if not np.isfinite(raw).all():
            raise ProblemError(f"envelope bounds must be finite numbers (a box); got {[list(x) for x in b]}")
        names = _labels("envelope names", self.names, len(b), [])
        units = _labels("envelope units", self.units, len(b), [])
        if not callable(self.to_w):
            raise ProblemError(
                f"the envelope's to_w must be a callable (M x d coordinates -> M x k parameters); got "
                f"{type(self.to_w).__name__}"
            )
        if self.density is not None and not callable(self.density):
            raise ProblemError(
                f"the envelope's density must be a callable (M x d coordinates -> M values) or None; got "
                f"{type(self.density).__name__}"
            )
        if not isinstance(self.monotone, (bool, np.bool_)):
            raise ProblemError(f"the envelope's monotone is a declaration, True or False; got {shown(self.monotone)}")
        if self.w_bounds is not None and not callable(self.w_bounds):
            raise ProblemError(
                f"the envelope's w_bounds must be a callable (lo, hi) -> (w_lo, w_hi) or None; got "
                f"{type(self.w_bounds).__name__}"
            )
        if not (len(names) == len(units) == len(b)):
            raise DimensionError(
                f"an envelope needs as many names, units and bounds; got {len(self.names)}, "
                f"{len(self.units)} and {len(b)}"
            )
        for j, (lo, hi) in enumerate(b):
            if not lo <= hi:
                raise ProblemError(f"envelope bound {self.names[j]} is reversed: {lo:g} > {hi:g}; give (low, high)")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "units", units)
        object.__setattr__(self, "bounds", b)

    def parameters(self, coords: np.ndarray) -> np.ndarray:
        """``to_w(coords)`` checked: an M x k array of real numbers, one row per point (an error of the
        user's function is a :class:`ProblemError` naming it)."""
        try:
            value = self.to_w(coords)
        except MeccError:
            raise
        except Exception as exc:  # the user's function failed: say which
            raise ProblemError(
                f"the envelope's to_w raised {type(exc).__name__} on {coords.shape[0]:,} points of the box: {exc}"
            ) from exc
        w = real_array("the envelope's to_w(coords)", value, what="an M x k array of numbers")
        if w.ndim == 1:
            w = w.reshape(-1, 1)
        if w.ndim != 2 or w.shape[0] != coords.shape[0]:
            raise DimensionError(
                f"the envelope's to_w must map the {coords.shape[0]:,} x {coords.shape[1]} points to one parameter "
                f"vector per point; got shape {w.shape}"
            )
        return w

    def densities(self, coords: np.ndarray) -> np.ndarray:
        """``density(coords)`` checked: M real numbers (an error of the user's function is named)."""
        if self.density is None:
            raise ProblemError("the envelope has no density to evaluate")
        try:
            value = self.density(coords)
        except MeccError:
            raise
        except Exception as exc:
            raise ProblemError(f"the envelope's density raised {type(exc).__name__}: {exc}") from exc
        return real_array("the envelope's density", value, what="numbers").reshape(-1)

    def grid(self, per_axis: int | Sequence[int] = DEFAULT_GRID) -> np.ndarray:
        """A tensor grid over the box, corners included (first coordinate slowest)."""
        return uniform_grid(self.bounds, per_axis)

    def contains(self, coords: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
        """Whether each row of ``coords`` lies in the box (to ``rtol`` of the bounds' size): a boolean array."""
        coords = np.atleast_2d(coords)
        ok = np.ones(coords.shape[0], dtype=bool)
        for j, (lo, hi) in enumerate(self.bounds):
            tol = rtol * max(abs(lo), abs(hi), 1.0)
            ok &= (coords[:, j] >= lo - tol) & (coords[:, j] <= hi + tol)
        return ok

    def label(self, point: Sequence[float]) -> str:
        """One envelope point as text with its units (e.g. ``290 kt, 36,000 ft``)."""
        return format_point(point, self.units)

    def as_dict(self, point: Sequence[float]) -> dict:
        """``{coordinate name: value}`` of one envelope point."""
        return {n: float(v) for n, v in zip(self.names, point)}
