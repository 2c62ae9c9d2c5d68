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

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mecc_nlp.errors import OptionError, ProblemError
from mecc_nlp.model.points import DEFAULT_GRID, format_point

#: A mode counts as oscillatory when |Im(lambda)| exceeds this fraction of |lambda|.
OSCILLATORY_TOL = 1e-9


@dataclass(frozen=True)
class Spec:
    """What the closed loop must satisfy everywhere on the grid.

    ``stable`` everywhere always; optionally every eigenvalue's real part at
    most ``-min_decay`` and every oscillatory mode's damping ratio at least
    ``min_damping``.
    """

    min_decay: float | None = None
    min_damping: float | None = None

    def __post_init__(self) -> None:
        if self.min_decay is not None and not (np.isfinite(self.min_decay) and self.min_decay >= 0):
            raise OptionError(f"min_decay must be a finite rate >= 0 (1/s); got {self.min_decay}")
        if self.min_damping is not None and not (0 <= self.min_damping <= 1):
            raise OptionError(f"min_damping must be a damping ratio in [0, 1]; got {self.min_damping}")

    def describe(self) -> str:
        parts = ["stable everywhere"]
        if self.min_decay:
            parts.append(f"Re(eig) <= -{self.min_decay:g}")
        if self.min_damping:
            parts.append(f"damping >= {self.min_damping:g}")
        return ", ".join(parts)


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

    def verdict(self) -> str:
        """One sentence: what was checked and what came out."""
        if self.meets_spec:
            return (
                f"meets the specification ({self.spec.describe()}) on all {self.n_points:,} {self.where} grid points; "
                f"max Re(eig) {self.max_real_eig:+.4g} at {self.labels['max']}"
            )
        reasons = []
        if self.unstable_fraction > 0:
            reasons.append(
                f"unstable on {100 * self.unstable_fraction:.3g} % of the {self.where} "
                f"(max Re(eig) {self.max_real_eig:+.4g} at {self.labels['max']})"
            )
        if self.spec.min_decay and self.max_real_eig > -self.spec.min_decay:
            reasons.append(f"decay rate {-self.max_real_eig:.4g} < {self.spec.min_decay:g} at {self.labels['max']}")
        if self.spec.min_damping and self.min_damping is not None and self.min_damping < self.spec.min_damping:
            reasons.append(f"damping {self.min_damping:.4g} < {self.spec.min_damping:g} at {self.labels['damp']}")
        return "fails the specification: " + "; ".join(reasons)

    def to_dict(self) -> dict:
        return {
            "max_real_eig": float(self.max_real_eig),
            "max_real_eig_at": self.max_real_eig_at,
            "min_damping": None if self.min_damping is None else float(self.min_damping),
            "min_damping_at": self.min_damping_at,
            "unstable_fraction": float(self.unstable_fraction),
            "grid": list(self.grid),
            "n_points": int(self.n_points),
            "where": self.where,
            "spec": {"min_decay": self.spec.min_decay, "min_damping": self.spec.min_damping},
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


def _stack_cached(problem, w: np.ndarray, key) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``problem.plant.stack(w)``, kept on the problem for a grid it is asked for again."""
    if key is None or w.shape[0] > GRID_CACHE_POINTS:
        return problem.plant.stack(w)
    cache = problem.__dict__.setdefault("_grid_plants", {})
    if key not in cache:
        cache.clear()  # one grid at a time
        cache[key] = problem.plant.stack(w)
    return cache[key]


def _pure_numpy(plant) -> bool:
    """Whether evaluating the plant is numpy only (constant, affine, or batched by numpy like a
    sampled or compensator-augmented plant of those: safe on worker threads)."""
    return plant.thread_safe


def _batched(problem, C: np.ndarray, w: np.ndarray, fn: Callable, cache_key=None) -> list:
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
    cached = cache_key is not None and M <= GRID_CACHE_POINTS and problem.plant.expensive
    full = _stack_cached(problem, w, cache_key) if cached else None

    def closed(lo: int, hi: int) -> np.ndarray:
        if full is not None:
            return full[0][lo:hi] - full[1][lo:hi] @ C @ full[2][lo:hi]
        return problem.plant.closed_loops(w[lo:hi], C)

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
                futures.append(pool.submit(lambda lo=lo, hi=hi: fn(closed(lo, hi))))
            else:
                futures.append(pool.submit(fn, closed(lo, hi)))
            if len(futures) > 2 * workers:  # bound the matrices alive at once
                results.append(futures.pop(0).result())
        results += [f.result() for f in futures]
    return results


def closed_loop_eigenvalues_at(problem, C: np.ndarray, w: np.ndarray, *, cache_key=None) -> np.ndarray:
    """Closed-loop eigenvalues at parameter vectors w (M x k): an M x n array (batched, threaded)."""
    C = np.asarray(C, dtype=float)
    w = np.atleast_2d(np.asarray(w, dtype=float))
    return np.concatenate(_batched(problem, C, w, np.linalg.eigvals, cache_key))


def _abscissa_damping_at(problem, C: np.ndarray, w: np.ndarray, cache_key=None):
    """Per point: spectral abscissa, smallest damping ratio, has an oscillatory mode; and all finite."""
    C = np.asarray(C, dtype=float)

    def fn(Acl):
        ev = problem.loop_eigvals(Acl)  # discrete time: ln(z) / dt
        absc = ev.real.max(axis=1)
        zeta, has = damping_ratios(ev)
        return absc, zeta, has, bool(np.isfinite(absc).all() and np.isfinite(ev.imag).all())

    parts = _batched(problem, C, w, fn, cache_key)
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


def postcheck(problem, C: Any, *, grid: int | Sequence[int] | None = None, spec: Spec | None = None) -> PostCheck:
    """Check the closed loop of gain C over a dense grid of the problem's envelope.

    Parameters
    ----------
    problem : Problem
        Its ``envelope`` gives the region; a problem without one is checked at
        its design points only (and the result says so).
    C : array_like, m x m'
    grid : int or sequence of int, optional
        Points per envelope coordinate (default 101).
    spec : Spec, optional
        Default: stable everywhere.
    """
    spec = Spec() if spec is None else spec
    C = np.asarray(C, dtype=float)
    env = problem.envelope
    if env is None:
        coords = problem.points.coords
        w = problem.points.w
        shape = [coords.shape[0]]
        where = "design points"
        names, units = problem.points.coord_names, problem.points.coord_units
    else:
        per = DEFAULT_GRID if grid is None else grid
        per_list = [int(per)] * len(env.bounds) if np.isscalar(per) else [int(k) for k in per]
        if any(k < 2 for k in per_list):
            raise OptionError(f"the post-check grid needs at least 2 points per coordinate; got {per_list}")
        coords = env.grid(per_list)
        w = np.asarray(env.to_w(coords), dtype=float)
        shape = per_list
        where = "envelope"
        names, units = env.names, env.units
    absc, zeta, has_osc, finite = _abscissa_damping_at(problem, C, w, ("postcheck", tuple(shape), where))
    if not finite:
        raise ProblemError("the closed loop has non-finite eigenvalues on the grid; check the plant and the gain")
    i_max = int(np.argmax(absc))
    at = {n: float(v) for n, v in zip(names, coords[i_max])}

    def label(i):
        return format_point(coords[i], units)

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
    return PostCheck(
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
    )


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
        def num(x):
            return float(x) if np.isfinite(x) else "inf"

        return {"value": num(self.value), "error": num(self.error), "orders": list(self.orders), "note": self.note}


def envelope_cost(problem, C: Any, *, orders: Sequence[int] | None = None, pc: PostCheck | None = None) -> EnvelopeCost:
    """Expected cost of C over the problem's envelope (eq. 9 with its density), with an error estimate.

    Two tensor Gauss-Legendre rules (default 16 and 24 nodes per axis) are
    compared: the higher gives the value, their difference the error. A gain
    that is unstable anywhere on the envelope (at a node, or on the post-check
    grid ``pc`` when given) has an infinite envelope cost.
    """
    from mecc_nlp.lq.cost import lq_costs
    from mecc_nlp.model.points import gauss_legendre

    env = problem.envelope
    if env is None:
        raise ProblemError("the envelope cost needs a problem with an envelope")
    lo_k, hi_k = orders or ENVELOPE_COST_ORDERS
    C = np.asarray(C, dtype=float)
    vals = []
    n_nodes = 0
    for k in (lo_k, hi_k):
        coords, w = gauss_legendre(env.bounds, k)
        if env.density is not None:
            w = w * np.asarray(env.density(coords), dtype=float).reshape(-1)
            w = w / w.sum()
        A, B, H = problem.plant.stack(np.asarray(env.to_w(coords), dtype=float))
        per = lq_costs(A, B, H, C, problem.Q, problem.R, problem.X0, problem.cross, problem.dt)
        n_nodes += coords.shape[0]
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
    return EnvelopeCost(vals[1], abs(vals[1] - vals[0]), (lo_k, hi_k), n_nodes, "Gauss-Legendre, two orders compared")
