"""Closed-loop analysis over the whole envelope, independent of the solvers.

The post-check evaluates a gain on a dense grid of the scenario's envelope in its
physical coordinates (airspeed and altitude for the RPV): the plant at every grid
point, the closed-loop matrices ``A - B C H`` and their eigenvalues, by numpy,
vectorised over the grid. Nothing here uses CasADi, so it checks every method's
answers alike, and any user gain.

Reported: the largest real part of any closed-loop eigenvalue and where it
occurs, the smallest damping ratio ``zeta = -Re(lambda) / |lambda|`` of the
oscillatory modes (``|Im(lambda)| > 0``) and where, the fraction of the grid
points that are unstable, and a verdict against a :class:`Spec`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from mecc_nlp.analysis.margins import (
    MARGIN_KINDS,
    MARGIN_REQUIREMENTS,
    EnvelopeMargins,
    margins_at,
    meets,
    plant_inputs,
    requirements,
    summarize,
)
from mecc_nlp.errors import DimensionError, MeccError, OptionError, ProblemError, ResourceError, compact, shown
from mecc_nlp.model.plant import relocate
from mecc_nlp.model.points import DEFAULT_GRID, format_point, normalise_weights

if TYPE_CHECKING:
    from mecc_nlp.model.problem import Problem

#: A mode counts as oscillatory when ``|Im(lambda)|`` exceeds this fraction of ``|lambda|``.
OSCILLATORY_TOL = 1e-9


@dataclass(frozen=True)
class Spec:
    """What the closed loop must satisfy everywhere on the grid.

    ``stable`` everywhere always; optionally every eigenvalue's real part at
    most ``-min_decay`` and every oscillatory mode's damping ratio at least
    ``min_damping``; and stability margins at the plant input
    (:mod:`mecc_nlp.analysis.margins`, continuous time): ``gain_margin_db``
    (the loop tolerates gain changes by that many dB up *and* down, e.g. 6 for
    the classical +-6 dB), ``phase_margin_deg``, ``delay_margin`` (s),
    ``disk_margin`` (the balanced disk margin alpha, all inputs at once) and
    ``max_sensitivity`` (the peak of the input sensitivity). With several
    inputs the classical margins are loop at a time.
    """

    min_decay: float | None = None
    min_damping: float | None = None
    gain_margin_db: float | None = None
    phase_margin_deg: float | None = None
    delay_margin: float | None = None
    disk_margin: float | None = None
    max_sensitivity: float | None = None

    def __post_init__(self) -> None:
        def real(x: object) -> bool:
            return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)

        if self.min_decay is not None and not (
            real(self.min_decay) and np.isfinite(self.min_decay) and self.min_decay >= 0
        ):
            raise OptionError(f"min_decay must be a finite rate >= 0 (1/s); got {self.min_decay!r}")
        if self.min_damping is not None and not (real(self.min_damping) and 0 <= self.min_damping <= 1):
            raise OptionError(f"min_damping must be a damping ratio in [0, 1]; got {self.min_damping!r}")
        limits = {
            "gain_margin_db": (0.0, None, "a gain margin in dB, > 0"),
            "phase_margin_deg": (0.0, 180.0, "a phase margin in degrees, in (0, 180]"),
            "delay_margin": (0.0, None, "a delay margin in seconds, > 0"),
            "disk_margin": (0.0, 2.0, "a disk margin alpha in (0, 2] (2: gain margin infinite, phase 90 deg)"),
            "max_sensitivity": (1.0, None, "a peak input sensitivity > 1 (it is 1 at infinite frequency)"),
        }
        for name, (lo, hi, what) in limits.items():
            v = getattr(self, name)
            if v is None:
                continue
            if not (real(v) and np.isfinite(v) and v > lo and (hi is None or v <= hi)):
                raise OptionError(f"{name} must be {what}; got {shown(v)}")
            object.__setattr__(self, name, float(v))

    @property
    def margins(self) -> bool:
        """Whether stability margins are asked for."""
        return any(getattr(self, k) is not None for k in MARGIN_REQUIREMENTS)

    def margin_failures(self, em: EnvelopeMargins) -> list[str]:
        """What of the margin requirements the envelope's margins (an EnvelopeMargins) miss, and where."""
        out = []
        for kind, (need, unit, larger) in requirements(self).items():
            v = em.worst[kind][0]
            if v is not None and not meets(v, need, larger):
                word = MARGIN_KINDS[kind][0]
                out.append(f"{word} {v:.4g}{unit} {'<' if larger else '>'} {need:g}{unit} at {em.where(kind)}")
        return out

    def describe(self) -> str:
        """The specification in words, e.g. ``stable everywhere, damping >= 0.1``."""
        parts = ["stable everywhere"]
        if self.min_decay:
            parts.append(f"Re(eig) <= -{self.min_decay:g}")
        if self.min_damping:
            parts.append(f"damping >= {self.min_damping:g}")
        if self.gain_margin_db is not None:
            parts.append(f"gain margin >= +-{self.gain_margin_db:g} dB")
        if self.phase_margin_deg is not None:
            parts.append(f"phase margin >= {self.phase_margin_deg:g} deg")
        if self.delay_margin is not None:
            parts.append(f"delay margin >= {self.delay_margin:g} s")
        if self.disk_margin is not None:
            parts.append(f"disk margin >= {self.disk_margin:g}")
        if self.max_sensitivity is not None:
            parts.append(f"input sensitivity <= {self.max_sensitivity:g}")
        return ", ".join(parts)

    def to_dict(self) -> dict:
        """The specification's fields as a dict."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class PostCheck:
    """The closed loop of one gain over a grid of the envelope."""

    max_real_eig: float
    max_real_eig_at: dict
    min_damping: float | None
    min_damping_at: dict | None
    unstable_fraction: float
    grid: list
    n_points: int
    meets_spec: bool
    spec: Spec
    where: str  # "envelope" or "design points" (a problem without an envelope)
    coords: np.ndarray = field(repr=False)
    abscissa: np.ndarray = field(repr=False)  # per grid point
    damping: np.ndarray = field(repr=False)  # per grid point (1 where no oscillatory mode)
    labels: dict = field(default_factory=dict, repr=False)
    #: "tensor" (a grid of ``grid`` points per coordinate) or "sobol" (the default beyond
    #: SOBOL_FROM_DIMENSION coordinates: a scrambled Sobol set and the box's corners; ``grid`` = [points])
    rule: str = "tensor"
    #: The stability margins on the grid (:class:`mecc_nlp.analysis.margins.EnvelopeMargins`) when the
    #: spec asks for margins, computed at the stable points.
    margins: Any = field(default=None, repr=False)

    def describe_grid(self) -> str:
        """``101x101 grid``, ``32,768-point Sobol set and 16 corners`` or ``4 design points``."""
        if self.where != "envelope":
            return _count(self.n_points, "design point")
        if self.rule == "sobol":
            corners = self.n_points - int(self.grid[0])
            return f"{int(self.grid[0]):,}-point Sobol set and {_count(corners, 'corner')}"
        return f"{'x'.join(map(str, self.grid))} grid"

    def _where_points(self) -> str:
        if self.where != "envelope":
            return "at the design point" if self.n_points == 1 else f"at all {self.n_points:,} design points"
        return f"on all {self.n_points:,} envelope {'grid ' if self.rule == 'tensor' else ''}points"

    def verdict(self) -> str:
        """One sentence: what was checked and what came out."""
        if self.meets_spec:
            return (
                f"meets the specification ({self.spec.describe()}) {self._where_points()}; "
                f"max Re(eig) {_re(self.max_real_eig)} at {self.labels['max']}"
            )
        reasons = []
        if self.unstable_fraction > 0:
            reasons.append(
                f"unstable on {100 * self.unstable_fraction:.3g} % of the {self.where} "
                f"(max Re(eig) {_re(self.max_real_eig)} at {self.labels['max']})"
            )
        if self.spec.min_decay and self.max_real_eig > -self.spec.min_decay:
            reasons.append(f"decay rate {-self.max_real_eig:.4g} < {self.spec.min_decay:g} at {self.labels['max']}")
        if self.spec.min_damping and self.min_damping is not None and self.min_damping < self.spec.min_damping:
            reasons.append(f"damping {self.min_damping:.4g} < {self.spec.min_damping:g} at {self.labels['damp']}")
        if self.margins is not None:
            reasons += self.spec.margin_failures(self.margins)
        return "fails the specification: " + "; ".join(reasons)

    def to_dict(self) -> dict:
        """A strict-JSON dictionary: ``max_real_eig`` is null when every closed-loop eigenvalue is
        at z = 0 (a deadbeat loop of a discrete plant: infinitely fast), said in ``max_real_eig_note``."""
        finite = bool(np.isfinite(self.max_real_eig))
        return {
            "max_real_eig": float(self.max_real_eig) if finite else None,
            **({} if finite else {"max_real_eig_note": DEADBEAT_NOTE}),
            "rule": self.rule,
            "max_real_eig_at": self.max_real_eig_at,
            "min_damping": None if self.min_damping is None else float(self.min_damping),
            "min_damping_at": self.min_damping_at,
            "unstable_fraction": float(self.unstable_fraction),
            "grid": list(self.grid),
            "n_points": int(self.n_points),
            "where": self.where,
            "spec": self.spec.to_dict(),
            "margins": None if self.margins is None else self.margins.to_dict(),
            "meets_spec": bool(self.meets_spec),
            "verdict": self.verdict(),
        }


#: Points per batch of the dense-grid eigenvalue computation, and the largest grid
#: whose plant matrices are kept for the next post-check of the same problem.
EIG_CHUNK = 100_000  # measured on 2 cores, 10^6 points: 2.4 s at 100,000, 3.4 s at 25,000
#: Fewer points than this are computed in the calling thread (the pool costs more than it saves).
THREAD_MIN_POINTS = 6_000
GRID_CACHE_POINTS = 50_000
#: Memory of one batch: closed loops and eigenvalue workspace take about
#: EIG_BYTES_PER_ENTRY bytes per matrix entry, so large plants get smaller batches
#: (n = 5: 100,000 points; n = 40: 5,242).
EIG_BATCH_BYTES = 2**28
EIG_BYTES_PER_ENTRY = 32


DEADBEAT_NOTE = "every closed-loop eigenvalue is at z = 0 (deadbeat): infinitely fast, Re(eig) = -inf"


def _count(k: int, noun: str) -> str:
    return f"{k:,} {noun}{'' if k == 1 else 's'}"


def _re(x: float) -> str:
    return f"{x:+.4g}" if np.isfinite(x) else "-inf (deadbeat: every eigenvalue at z = 0)"


#: The default post-check grid: DEFAULT_GRID (101) points per coordinate while the tensor grid
#: holds at most DEFAULT_GRID_POINTS points (101 x 101 in 2-D), fewer per axis beyond (32^3 in 3-D);
#: from SOBOL_FROM_DIMENSION coordinates on, a scrambled Sobol set of DEFAULT_GRID_POINTS points
#: (seeded) and the 2^d corners of the box (where the extremes of an affine family often lie).
DEFAULT_GRID_POINTS = 2**15
SOBOL_FROM_DIMENSION = 4
#: Corners are added to the Sobol set up to this dimension (2^12 corners).
MAX_CORNER_DIMENSION = 12
#: An explicit post-check grid of more points than this is refused up front (ResourceError): five
#: times the million points of EIG_CHUNK's measurement (2.4 s for 5 states on 2 cores), so about 12 s
#: for a 5-state plant, more for larger ones; give fewer points per coordinate.
MAX_GRID_POINTS = 5_000_000
SOBOL_SEED = 20261216


def default_per_axis(d: int) -> int:
    """Points per coordinate of the default tensor grid in d coordinates (d < SOBOL_FROM_DIMENSION)."""
    k = DEFAULT_GRID
    while k > 2 and k**d > DEFAULT_GRID_POINTS:
        k -= 1
    return k


def _sobol_and_corners(bounds: Sequence[tuple[float, float]]) -> tuple[np.ndarray, int]:
    """The default post-check set of an envelope of many coordinates: its corners, then a seeded
    scrambled Sobol set of DEFAULT_GRID_POINTS points; returns the points and the Sobol count."""
    from mecc_nlp.model.points import sobol

    d = len(bounds)
    pts = sobol(bounds, DEFAULT_GRID_POINTS, seed=SOBOL_SEED)
    if d > MAX_CORNER_DIMENSION:
        return pts, DEFAULT_GRID_POINTS
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1
    corners = np.where(bits[:, ::-1] == 1, hi, lo)
    return np.vstack([corners, pts]), DEFAULT_GRID_POINTS


def _stack_cached(
    problem: Problem, w: np.ndarray, key: Any, locate: Callable[[int], str] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``problem.plant.stack(w)``, kept on the problem for a grid it is asked for again."""

    def stack() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            return problem.plant.stack(w)
        except MeccError as err:
            if locate is None:
                raise
            raise relocate(err, 0, locate) from None

    if key is None or w.shape[0] > GRID_CACHE_POINTS:
        return stack()
    cache = problem.__dict__.setdefault("_grid_plants", {})
    if key not in cache:
        cache.clear()  # one grid at a time
        cache[key] = stack()
    return cache[key]


def _kept_stacks(
    problem: Problem, w: np.ndarray, key: Any, locate: Callable[[int], str] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """An expensive plant's stacks on a grid of at most GRID_CACHE_POINTS points, computed once and kept
    (:func:`_stack_cached`); None where the plant is evaluated batch by batch instead."""
    if key is None or w.shape[0] > GRID_CACHE_POINTS or not problem.plant.expensive:
        return None
    return _stack_cached(problem, w, key, locate)


def _pure_numpy(plant: Any) -> bool:
    """Whether evaluating the plant is numpy only (constant, affine, or batched by numpy like a
    sampled or compensator-augmented plant of those: safe on worker threads)."""
    return plant.thread_safe


def _batched(
    problem: Problem,
    C: np.ndarray,
    w: np.ndarray,
    fn: Callable,
    cache_key: Any = None,
    locate: Callable[[int], str] | None = None,
) -> list:
    """``fn(A_cl)`` over batches of the points ``w``, a thread per core, results in order.

    ``A_cl`` are the closed loops of the gain C (:meth:`Plant.closed_loops`).
    LAPACK and numpy's array operations release the GIL, so the batches run in
    parallel. A plant given by Python callables is evaluated in the calling
    thread (a user's function need not be thread-safe). The stacks of an
    expensive plant (callables, a matrix exponential) on a grid of at most
    GRID_CACHE_POINTS points are computed once, as one batch, and kept.
    """
    import os
    from concurrent.futures import ThreadPoolExecutor

    M = w.shape[0]
    workers = max(1, min(os.cpu_count() or 1, 8))
    full = _kept_stacks(problem, w, cache_key, locate)

    def closed(lo: int, hi: int) -> np.ndarray:
        try:
            if full is not None:
                Acl = full[0][lo:hi] - full[1][lo:hi] @ C @ full[2][lo:hi]
            else:
                Acl = problem.plant.closed_loops(w[lo:hi], C)
        except MeccError as err:  # "A at point i" of this batch: say which point of the grid
            if locate is None:
                raise
            raise relocate(err, lo, locate) from None
        bad = ~np.isfinite(Acl).reshape(Acl.shape[0], -1).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            where = locate(lo + i) if locate is not None else f"at point {lo + i}"
            raise ProblemError(
                f"the plant is not finite {where} (A, B or H has a NaN or Inf entry there, w = "
                f"{np.round(w[lo + i], 12).tolist()}); check the plant's model over the whole envelope"
            )
        return Acl

    n = problem.n_states
    chunk = max(1, min(EIG_CHUNK, EIG_BATCH_BYTES // (EIG_BYTES_PER_ENTRY * n * n)))
    if (M < THREAD_MIN_POINTS or workers == 1) and M <= chunk:
        return [fn(closed(0, M))]
    n_chunks = max(workers, -(-M // chunk))
    bounds = np.linspace(0, M, n_chunks + 1).astype(int)
    in_worker = full is not None or _pure_numpy(problem.plant)
    results = []
    with ThreadPoolExecutor(workers) as pool:
        futures = []
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            if in_worker:
                futures.append(pool.submit(lambda lo, hi: fn(closed(lo, hi)), lo, hi))
            else:
                futures.append(pool.submit(fn, closed(lo, hi)))
            if len(futures) > 2 * workers:  # bound the matrices alive at once
                results.append(futures.pop(0).result())
        results += [f.result() for f in futures]
    return results


def closed_loop_eigenvalues_at(problem: Problem, C: np.ndarray, w: np.ndarray, *, cache_key: Any = None) -> np.ndarray:
    """Closed-loop eigenvalues at parameter vectors w (M x k): an M x n array (batched, threaded)."""
    C = np.asarray(C, dtype=float)
    w = np.atleast_2d(np.asarray(w, dtype=float))
    return np.concatenate(_batched(problem, C, w, np.linalg.eigvals, cache_key))


def _abscissa_damping_at(
    problem: Problem,
    C: np.ndarray,
    w: np.ndarray,
    cache_key: Any = None,
    locate: Callable[[int], str] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Per point: spectral abscissa, smallest damping ratio, has an oscillatory mode; and all finite
    (an eigenvalue z = 0 of a discrete loop, Re = -inf in the s-plane, counts as finite: deadbeat)."""
    C = np.asarray(C, dtype=float)

    def fn(Acl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        ev = problem.loop_eigvals(Acl)  # discrete time: ln(z) / dt
        absc = ev.real.max(axis=1)
        zeta, has = damping_ratios(ev)
        ok = (np.isfinite(ev.real) | (ev.real == -np.inf)).all() and np.isfinite(ev.imag).all()
        return absc, zeta, has, bool(ok)

    parts = _batched(problem, C, w, fn, cache_key, locate)
    return (
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        np.concatenate([p[2] for p in parts]),
        all(p[3] for p in parts),
    )


def damping_ratios(ev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest damping ratio of the oscillatory modes at each point (1 where none), and
    whether the point has an oscillatory mode; ``ev`` is M x n."""
    re, im = ev.real, ev.imag
    mag2 = re * re + im * im
    osc = im * im > OSCILLATORY_TOL**2 * np.maximum(mag2, 1.0)  # |Im| > tol max(|lambda|, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(osc, -re / np.sqrt(mag2), np.inf).min(axis=1)
    has = np.isfinite(z)
    return np.where(has, z, 1.0), has


def postcheck(
    problem: Problem, C: Any, *, grid: int | Sequence[int] | None = None, spec: Spec | None = None
) -> PostCheck:
    """Check the closed loop of gain C over a dense grid of the problem's envelope.

    Parameters
    ----------
    problem : Problem
        Its ``envelope`` gives the region; a problem without one is checked at
        its design points only (and the result says so).
    C : array_like, m x m'
    grid : int or sequence of int, optional
        Points per envelope coordinate. Default: chosen from a point budget and the
        dimension (:data:`DEFAULT_GRID_POINTS`): 101 per coordinate in 1-D and 2-D,
        32 in 3-D, and from 4 coordinates on a seeded scrambled Sobol set of
        32,768 points with the box's corners. A grid of more than
        :data:`MAX_GRID_POINTS` points is refused (:class:`~mecc_nlp.ResourceError`).
    spec : Spec, optional
        Default: stable everywhere.
    """
    from mecc_nlp.model.problem import Problem

    if not isinstance(problem, Problem):
        raise ProblemError(f"postcheck needs a mecc_nlp.Problem first; got {type(problem).__name__}")
    if spec is not None and not isinstance(spec, Spec):
        raise OptionError(f"the post-check spec must be a mecc_nlp.Spec; got {type(spec).__name__}")
    spec = Spec() if spec is None else spec
    check_margin_spec(problem, spec)
    if hasattr(C, "judged_gain"):  # a Result stands for its gain
        C = C.judged_gain
        if C is None:
            raise ProblemError("postcheck was given a Result without a gain")
    C = problem.gain_matrix(C)
    env = problem.envelope
    rule = "tensor"
    if env is None:
        coords = problem.points.coords
        w = problem.points.w
        shape = [coords.shape[0]]
        where = "design points"
        names, units = problem.points.coord_names, problem.points.coord_units
    else:
        d = len(env.bounds)
        if grid is None and d >= SOBOL_FROM_DIMENSION:
            coords, n_sobol = _sobol_and_corners(env.bounds)
            shape, rule = [n_sobol], "sobol"
        else:
            per_list = _grid_counts(grid, d)
            coords = env.grid(per_list)
            shape = per_list
        w = env.parameters(coords)
        where = "envelope"
        names, units = env.names, env.units
    M = coords.shape[0]

    def locate(i: int) -> str:
        kind = "design point" if where != "envelope" else "post-check grid point"
        at = format_point(coords[i], units) or "the one model"
        return f"at the {kind} {at} ({i + 1:,} of {M:,})"

    key = ("postcheck", tuple(shape), where, rule)
    absc, zeta, has_osc, finite = _abscissa_damping_at(problem, C, w, key, locate)
    if not finite:
        raise ProblemError("the closed loop has non-finite eigenvalues on the grid; check the plant and the gain")
    i_max = int(np.argmax(absc))
    at = {n: float(v) for n, v in zip(names, coords[i_max])}

    def label(i: int) -> str:
        return format_point(coords[i], units) or "the one model"

    labels = {"max": label(i_max)}
    if has_osc.any():
        zz = np.where(has_osc, zeta, np.inf)
        i_d = int(np.argmin(zz))
        min_damping, damp_at = float(zeta[i_d]), {n: float(v) for n, v in zip(names, coords[i_d])}
        labels["damp"] = label(i_d)
    else:
        min_damping, damp_at = None, None
    unstable = float(np.mean(absc >= 0))
    meets = unstable == 0.0 and absc.max() < 0
    if spec.min_decay:
        meets &= bool(absc.max() <= -spec.min_decay)
    if spec.min_damping and min_damping is not None:
        meets &= bool(min_damping >= spec.min_damping)
    em = None
    if spec.margins:

        def point(i: int) -> str:
            if where == "envelope":
                return label(i)
            return "the design point" if M == 1 else f"design point {i} ({problem.points.label(i)})"

        # an expensive plant's stacks on this grid are kept by the eigenvalue pass above: not evaluated again
        kept = _kept_stacks(problem, w, key, locate)
        em = summarize(margins_at(problem, C, w, kept), coords, names, units, len(plant_inputs(problem)), point)
        meets &= not spec.margin_failures(em)
    pc = PostCheck(
        max_real_eig=float(absc[i_max]),
        max_real_eig_at=at,
        min_damping=min_damping,
        min_damping_at=damp_at,
        unstable_fraction=unstable,
        grid=shape,
        n_points=int(coords.shape[0]),
        meets_spec=bool(meets),
        spec=spec,
        where=where,
        coords=coords,
        abscissa=absc,
        damping=zeta,
        labels=labels,
        rule=rule,
        margins=em,
    )
    return pc


def check_margin_spec(problem: Problem, spec: Spec | None) -> None:
    """Refuse, before any work, stability margins asked of a problem they are not computed for."""
    if spec is None or not spec.margins:
        return
    if problem.discrete:
        raise OptionError(
            "stability margins are computed in continuous time here (the unit circle is not implemented yet); "
            "drop the margin requirements, or check the margins of a continuous-time design"
        )


def check_grid(problem: Problem, grid: Any) -> None:  # (Any: the user's grid, checked here)
    """Validate a post-check grid for ``problem`` before any work (:func:`_grid_counts`): a grid
    too large is refused up front (:class:`~mecc_nlp.ResourceError`), not after a solve."""
    if grid is not None:  # without an envelope (no post-check) the counts are still checked
        d = len(problem.envelope.bounds) if problem.envelope is not None else 1 if np.isscalar(grid) else len(grid)
        _grid_counts(grid, d)


def _grid_counts(grid: Any, d: int) -> list[int]:  # (Any: the user's grid, checked here)
    """Points per coordinate of a post-check grid: the default (:func:`default_per_axis`) or the
    one given, checked (whole numbers >= 2, one per coordinate, at most MAX_GRID_POINTS in all)."""
    if grid is None:
        return [default_per_axis(d)] * d
    given: list[Any] = [grid] * d if np.isscalar(grid) else list(grid)
    if len(given) != d:
        raise DimensionError(f"the post-check grid needs one count per envelope coordinate ({d}); got {len(given)}")
    for k in given:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise OptionError(f"the post-check grid takes whole numbers of points per coordinate; got {shown(k)}")
    per = [int(k) for k in given]
    if any(k < 2 for k in per):
        raise OptionError(f"the post-check grid needs at least 2 points per coordinate; got {per}")
    total = math.prod(per)
    if total > MAX_GRID_POINTS:
        raise ResourceError(
            f"the post-check grid {'x'.join(compact(k, separators=False) for k in per)} has {compact(total)} points, "
            "more than the limit of "
            f"{MAX_GRID_POINTS:,} (mecc_nlp.analysis.postcheck.MAX_GRID_POINTS, about 12 s for 5 states on 2 "
            f"cores by the million-point timing); give fewer points per coordinate (at most "
            f"{math.floor(MAX_GRID_POINTS ** (1 / d)):,} in {d} coordinate{'s' if d != 1 else ''})"
        )
    return per


#: Gauss-Legendre nodes per axis of the two rules the envelope cost compares.
ENVELOPE_COST_ORDERS = (16, 24)


@dataclass
class EnvelopeCost:
    """The expected cost of a gain over the continuous envelope under its density."""

    value: float  # by the higher-order rule; inf if the gain is unstable somewhere
    error: float  # |high - low|: the estimate of the quadrature error
    orders: tuple
    n_nodes: int
    note: str

    def to_dict(self) -> dict:
        """The envelope cost, its error estimate, the orders and the note as plain JSON types (infinite as None)."""

        def num(x: float) -> float | None:  # strict JSON: an infinite cost is null, the note says why
            return float(x) if np.isfinite(x) else None

        return {"value": num(self.value), "error": num(self.error), "orders": list(self.orders), "note": self.note}


#: The most quadrature nodes of the envelope cost's higher rule: the default orders (16, 24) while
#: 24^d fits (up to 3 coordinates), fewer nodes per axis beyond (13 and 9 in 4-D, 8 and 5 in 5-D), and
#: two scrambled Sobol sets (2^14 and 2^15 points) once fewer than 3 nodes per axis would fit.
ENVELOPE_COST_NODES = 2**15


def _cost_rules(d: int, orders: Sequence[int] | None) -> tuple[str, tuple[int, int]]:
    """``("gauss", (low, high))`` nodes per axis or ``("sobol", (n_low, n_high))`` points."""
    if orders is not None:
        return "gauss", (int(orders[0]), int(orders[1]))
    lo, hi = ENVELOPE_COST_ORDERS
    if hi**d <= ENVELOPE_COST_NODES:
        return "gauss", (lo, hi)
    hi = int(math.floor(ENVELOPE_COST_NODES ** (1.0 / d) + 1e-9))
    if hi >= 3:
        return "gauss", (max(2, round(hi * lo / ENVELOPE_COST_ORDERS[1])), hi)
    return "sobol", (ENVELOPE_COST_NODES // 2, ENVELOPE_COST_NODES)


def _cost_nodes(
    problem: Problem, orders: Sequence[int] | None
) -> tuple[str, tuple[int, int], list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """The envelope cost's two quadrature rules: ``(rule, orders, [(weights, A, B, H) per rule])``."""
    from mecc_nlp.model.points import gauss_legendre, sobol

    env = problem.envelope
    if env is None:
        raise ProblemError("the envelope cost needs a problem with an envelope")
    rule, (lo_k, hi_k) = _cost_rules(len(env.bounds), orders)
    out = []
    for k in (lo_k, hi_k):
        if rule == "gauss":
            coords, w = gauss_legendre(env.bounds, k)
        else:
            coords = sobol(env.bounds, k, seed=SOBOL_SEED + k)
            w = np.full(k, 1.0 / k)
        if env.density is not None:
            dens = env.densities(coords)
            w = normalise_weights(w * (dens / max(dens.max(initial=0.0), np.finfo(float).tiny)), "density weights")
        W = env.parameters(coords)
        try:
            A, B, H = problem.plant.stack(W)
        except MeccError as err:  # "A at point i": a quadrature node, named by its coordinates

            def node(i: int, xs: np.ndarray = coords) -> str:
                return f"at the envelope-cost quadrature node {format_point(xs[i], env.units)}"

            raise relocate(err, 0, node) from None
        bad = ~(np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2)) & np.isfinite(H).all(axis=(1, 2)))
        if bad.any():
            i = int(np.argmax(bad))
            raise ProblemError(
                f"the plant is not finite at the envelope-cost quadrature node {format_point(coords[i], env.units)} "
                "(A, B or H has a NaN or Inf entry there); check the plant's model over the whole envelope"
            )
        out.append((w, A, B, H))
    return rule, (lo_k, hi_k), out


def _rule_note(rule: str, lo_k: int, hi_k: int) -> str:
    if rule == "gauss":
        return "Gauss-Legendre, two orders compared"
    return f"quasi-Monte Carlo: two scrambled Sobol sets ({lo_k:,} and {hi_k:,} points) compared"


def envelope_cost(
    problem: Problem, C: Any, *, orders: Sequence[int] | None = None, pc: PostCheck | None = None
) -> EnvelopeCost:
    """Expected cost of C over the problem's envelope (eq. 9 with its density), with an error estimate.

    Two tensor Gauss-Legendre rules (default 16 and 24 nodes per axis; fewer per axis when 24^d
    nodes exceed :data:`ENVELOPE_COST_NODES`, and two scrambled Sobol sets beyond) are
    compared: the higher gives the value, their difference the error. A gain
    that is unstable anywhere on the envelope (at a node, or on the post-check
    grid ``pc`` when given) has an infinite envelope cost.
    """
    from mecc_nlp.lq.cost import lq_costs

    rule, (lo_k, hi_k), nodes = _cost_nodes(problem, orders)
    C = np.asarray(C, dtype=float)
    vals = []
    n_nodes = 0
    for w, A, B, H in nodes:
        X0 = problem.X0 if problem.disturbance is None else problem.covariances(C, B)
        per = lq_costs(A, B, H, C, problem.Q, problem.R, X0, problem.cross, problem.dt) + problem.feedthrough_cost(C)
        n_nodes += w.shape[0]
        vals.append(float(w @ per) if np.isfinite(per[w > 0]).all() else np.inf)
    if pc is not None and pc.unstable_fraction > 0:
        return EnvelopeCost(
            np.inf,
            np.inf,
            (lo_k, hi_k),
            n_nodes,
            f"infinite: unstable on {100 * pc.unstable_fraction:.3g} % of the envelope",
        )
    if not np.isfinite(vals[1]) or not np.isfinite(vals[0]):
        return EnvelopeCost(np.inf, np.inf, (lo_k, hi_k), n_nodes, "infinite: unstable at a quadrature node")
    return EnvelopeCost(vals[1], abs(vals[1] - vals[0]), (lo_k, hi_k), n_nodes, _rule_note(rule, lo_k, hi_k))


def pointwise_lqr_bound(problem: Problem, *, orders: Sequence[int] | None = None) -> EnvelopeCost:
    """The envelope cost of the LQR designed at every point: a lower bound on any gain's.

    At each node of :func:`envelope_cost`'s rules the full-state LQR of that plant (the
    problem's Q, R, cross weight and sample time) has the cost ``Tr(P X0)``, P the Riccati
    solution: no gain, constant or scheduled, static output feedback or full state, costs
    less at that point. Their weighted mean over the envelope bounds every design's envelope
    cost from below (to the quadrature error, estimated as :func:`envelope_cost`'s).
    Infinite where some node's plant is not stabilizable.
    """
    from scipy.linalg import solve_continuous_are, solve_discrete_are

    if problem.unweighted_inputs:
        raise ProblemError(
            "the pointwise-LQR bound needs R positive definite; this problem has unweighted inputs "
            f"{list(problem.unweighted_inputs)} (a compensator's augmented problem): bound the plant's own problem"
        )
    if problem.disturbance is not None:
        raise ProblemError(
            "the pointwise-LQR bound assumes a noise-free state; with a disturbance through the measurement "
            "(D21) it is not computed"
        )
    rule, (lo_k, hi_k), nodes = _cost_nodes(problem, orders)
    vals, n_nodes = [], 0
    for w, A, B, _ in nodes:
        per = np.empty(w.shape[0])
        for i in range(w.shape[0]):
            try:
                with np.errstate(all="ignore"):
                    if problem.discrete:
                        P = solve_discrete_are(A[i], B[i], problem.Q, problem.R, s=problem.cross)
                    else:
                        P = solve_continuous_are(A[i], B[i], problem.Q, problem.R, s=problem.cross)
                per[i] = float(np.sum(P * problem.X0)) + problem.cost_offset
            except (np.linalg.LinAlgError, ValueError):  # not stabilizable there: no finite cost
                per[i] = np.inf
        n_nodes += w.shape[0]
        vals.append(float(w @ per) if np.isfinite(per[w > 0]).all() else np.inf)
    if not np.isfinite(vals).all():
        return EnvelopeCost(np.inf, np.inf, (lo_k, hi_k), n_nodes, "infinite: a node's plant is not stabilizable")
    note = "pointwise LQR, " + _rule_note(rule, lo_k, hi_k)
    return EnvelopeCost(vals[1], abs(vals[1] - vals[0]), (lo_k, hi_k), n_nodes, note)


def envelope_margins(problem: Problem, C: Any, *, grid: int | Sequence[int] | None = None) -> EnvelopeMargins:
    """The margins at every point of the post-check's grid of the envelope (``grid`` as
    :func:`mecc_nlp.analysis.postcheck.postcheck`'s), and the worst of each. The gain must stabilize
    every grid point (the margins of an unstable loop are not defined)."""
    if problem.envelope is None:
        raise ProblemError("envelope margins need a problem with an envelope")
    pc = postcheck(problem, C, grid=grid)
    if pc.unstable_fraction > 0:
        raise ProblemError(
            f"the gain is unstable on {100 * pc.unstable_fraction:.3g} % of the envelope grid: its margins are not "
            "defined there"
        )
    env = problem.envelope
    field = margins_at(problem, C, env.parameters(pc.coords))
    return summarize(field, pc.coords, env.names, env.units, len(plant_inputs(problem)))
