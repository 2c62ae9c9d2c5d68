"""Stabilization by minimising the worst spectral abscissa over the design points.

The start search (:mod:`mecc_nlp.methods.start`) needs a gain that stabilizes every
design point. When neither a candidate gain nor the shift homotopy gives one,
this module minimises

    f(C) = max_i max_k Re lambda_k(A_i - B_i C H_i)

over the free entries of C (in discrete time the real part of the continuous
equivalent ``ln(z) / dt``). f is nonsmooth (a max over points and eigenvalues,
and eigenvalues are not Lipschitz where they coalesce) but differentiable almost
everywhere: a simple eigenvalue lambda with right eigenvector v and left
eigenvector u (``u^H A = lambda u^H``) has

    d lambda / dC = -(B^T conj(u)) (H v)^T / (u^H v),

and f's gradient is the real part of the active eigenvalue's (in discrete time
of ``(d z / dC) / (z dt)``). Following Lewis and Overton ("Nonsmooth optimization
via quasi-Newton methods", Math. Program. 141, 2013) and the fixed-order tool
HIFOO (Burke, Henrion, Lewis and Overton, 2006), BFGS with a weak Wolfe line
search is run on f from several starts: it copes with the kinks of a max in
practice, and the starts guard against its local minima. The gains are the
scaled ones of :mod:`mecc_nlp.lq.scaling` (the eigenvalues do not change; the
BFGS metric does). The search stops as soon as f is below a small negative
target: a start only needs to be strictly stabilizing, and the expected-cost
solvers take it from there.

Everything is deterministic: the random starts come from a fixed seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mecc_nlp.lq.scaling import Scaling
from mecc_nlp.model.problem import Problem

#: Seed of the random starts (fixed: the same problem gets the same start).
SEED = 0
#: Starts: at most MAX_GIVEN of the given gains, the best BEST_PROBES probes (single entries of
#: sizes PROBE_SIZES times the natural gain scale, both signs), RANDOM_STARTS random gains.
MAX_GIVEN = 3
PROBE_SIZES = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
BEST_PROBES = 3
RANDOM_STARTS = 6
RANDOM_DECADES = (-1.0, 2.0)
#: BFGS iterations per start, weak Wolfe constants, and most trial steps per line search.
MAX_ITER = 100
WOLFE_C1, WOLFE_C2 = 1e-4, 0.5
MAX_LINE_STEPS = 30
#: A run stops when f fell by less than STALL_TOL * rate over the last STALL_ITERS iterations.
STALL_ITERS, STALL_TOL = 10, 1e-5
#: No new start once the evaluations of f spent exceed EVALUATION_WORK / (N n^3) (each costs N
#: eigendecompositions of n x n matrices), kept between MIN_EVALUATIONS and MAX_EVALUATIONS:
#: bounds a failed search (MAX_EVALUATIONS at the RPV's N = 25, n = 5 and anything smaller).
MAX_EVALUATIONS = 5000
EVALUATION_WORK = MAX_EVALUATIONS * 25 * 5**3
MIN_EVALUATIONS = 500


@dataclass
class AbscissaSearch:
    """The outcome of :func:`minimise_abscissa`."""

    gain: np.ndarray  # the best gain reached (full m x m', structural zeros exact)
    abscissa: np.ndarray  # (N,) its spectral abscissa at every design point
    starts: int  # starts run (the search stops at the first that reaches the target)
    iterations: int  # BFGS iterations over all runs
    evaluations: int  # evaluations of f
    from_start: str  # the name of the start the best gain was reached from
    runs: list = field(default_factory=list)  # per run: name, start and end value of f, iterations


class _Abscissa:
    """The worst spectral abscissa as a function of the scaled free gains, with its gradient."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.scaling = Scaling.for_problem(problem)
        self.map = self.scaling.gain_map(problem)  # the parameters: scaled independent entries
        self.nfev = 0

    def gain(self, x: np.ndarray) -> np.ndarray:
        return self.scaling.gain_from_scaled(self.map.gain(x))

    def x_of(self, C: np.ndarray) -> np.ndarray:
        return self.map.theta(self.scaling.gain_to_scaled(C))

    def per_point(self, C: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            Acl = self.problem.closed_loop(C)
            if not np.isfinite(Acl).all():
                return np.full(self.problem.n_points, np.inf)
            try:
                return self.problem.loop_eigvals(Acl).real.max(axis=1)
            except np.linalg.LinAlgError:  # no convergence (a huge trial gain): no descent there
                return np.full(self.problem.n_points, np.inf)

    def __call__(self, x: np.ndarray, with_gradient: bool = True):
        """``(f, g)``: f the worst abscissa, g its gradient in x (None if not asked or f is not finite)."""
        self.nfev += 1
        p = self.problem
        C = self.gain(x)
        absc = self.per_point(C)
        i = int(np.argmax(absc))
        f = float(absc[i])
        if not with_gradient or not np.isfinite(f):
            return f, None
        Acl = p.A[i] - p.B[i] @ C @ p.H[i]
        try:
            lam, V = np.linalg.eig(Acl)
            s = p.s_plane(lam)
            k = int(np.argmax(np.where(np.isfinite(s.real), s.real, -np.inf)))
            v = V[:, k]
            # w' = the k-th row of V^-1: the left eigenvector u^H, normalised so that u^H v = 1
            w = np.linalg.solve(V.T, np.eye(V.shape[0])[k])
        except np.linalg.LinAlgError:  # a defective eigenvalue (V singular): no derivative
            return f, None
        if not np.isfinite(w).all():
            return f, None
        G = -np.outer(p.B[i].T @ w, p.H[i] @ v)  # d lambda / dC = -(B' conj(u)) (H v)' / (u^H v)
        if p.discrete:  # d Re ln(z) / dt
            G = G / (lam[k] * p.dt)
        G = self.scaling.gradient_to_scaled(G.real)
        return f, self.map.pull(G)


def _line_search(fun, x, f, g, d):
    """Weak Wolfe line search (Lewis and Overton, 2013): bisection and doubling.

    Returns ``(t, x_new, f_new, g_new, ok)``; ``ok`` False when no weak Wolfe point was found
    (typically at a kink where BFGS can go no further), with the best point tried.
    """
    gd = float(g @ d)
    lo, hi, t = 0.0, np.inf, 1.0
    best = (0.0, x, f, g)
    for _ in range(MAX_LINE_STEPS):
        xt = x + t * d
        ft, gt = fun(xt)
        if np.isfinite(ft) and ft < best[2]:
            best = (t, xt, ft, gt)
        if not (ft <= f + WOLFE_C1 * t * gd) or gt is None:  # not enough decrease (or not finite)
            hi = t
        elif float(gt @ d) < WOLFE_C2 * gd:  # the slope is still steep: go further
            lo = t
        else:
            return t, xt, ft, gt, True
        t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
    return (*best, False)


def _bfgs(fun, x0, target, step0, rate, max_iter):
    """BFGS on f from x0 until f < target, the line search fails, the run stalls or ``max_iter``.

    ``step0`` is the length of the first step (the initial inverse Hessian ``step0 / |g0| I``).
    Returns ``(x, f, iterations)``.
    """
    f, g = fun(x0)
    x = x0
    if not np.isfinite(f) or g is None:
        return x, f, 0
    n = x.size
    gn = float(np.linalg.norm(g))
    if gn == 0:
        return x, f, 0
    Hinv = (step0 / gn) * np.eye(n)
    hist = [f]
    steps = 0
    while steps < max_iter and f >= target:
        d = -Hinv @ g
        if not float(g @ d) < 0:  # lost descent (rounding in H): restart from a scaled identity
            Hinv = (step0 / max(float(np.linalg.norm(g)), 1e-300)) * np.eye(n)
            d = -Hinv @ g
        _, x_new, f_new, g_new, ok = _line_search(fun, x, f, g, d)
        if g_new is None or not f_new < f:
            break
        s, y = x_new - x, g_new - g
        sy = float(s @ y)
        if sy > 0:  # else keep H: a kink can give non-positive curvature along the step
            rho = 1.0 / sy
            V = np.eye(n) - rho * np.outer(s, y)
            Hinv = V @ Hinv @ V.T + rho * np.outer(s, s)
        x, f, g = x_new, f_new, g_new
        steps += 1
        hist.append(f)
        if not ok:  # no weak Wolfe point: BFGS can go no further from here
            break
        if len(hist) > STALL_ITERS and hist[-STALL_ITERS - 1] - f < STALL_TOL * rate:
            break
    return x, f, steps


def _probes(fun, x0: np.ndarray, f0: float, gscale: float) -> list[tuple[float, str, np.ndarray]]:
    """``(f, name, x)`` of single-entry changes of x0 that lie in another basin than x0.

    Along each free entry and each sign, f is sampled at the sizes :data:`PROBE_SIZES` times
    the natural gain scale; a sample is kept if it is a local minimum of that profile with a
    higher sample between it and x0 (a ridge: descent from x0 would not get there). The
    stabilizing gains can lie far out along one loop, beyond a ridge of higher abscissa, where
    neither the candidates nor descent from them lead: the RPV with the roll angle fed back
    alone is such a case.
    """
    out = []
    for j in range(x0.size):
        for sign in (1.0, -1.0):
            xs, fs = [x0], [f0]
            for size in PROBE_SIZES:
                x = x0.copy()
                x[j] += sign * size * gscale
                xs.append(x)
                fs.append(fun(x, with_gradient=False)[0])
            fa = np.where(np.isfinite(fs), fs, np.inf)
            for k in range(2, len(fa)):
                ridge = fa[:k].max() > fa[k]
                if ridge and (k == len(fa) - 1 or fa[k] <= fa[k + 1]):
                    out.append((float(fa[k]), f"probe {sign * PROBE_SIZES[k - 1]:+g} of gain entry {j + 1}", xs[k]))
    return sorted(out, key=lambda t: t[0])


def minimise_abscissa(
    problem: Problem, starts: list[tuple[str, np.ndarray]], target: float, rate: float
) -> AbscissaSearch:
    """Minimise the worst spectral abscissa over the design points from several starts.

    The starts, in order, each run until the target is met: the given gains (up to
    :data:`MAX_GIVEN`, lowest abscissa first), the best :data:`BEST_PROBES` single-entry
    probes from the first of them (:func:`_probes`), and :data:`RANDOM_STARTS` seeded
    random gains (each entry of log-uniform size over :data:`RANDOM_DECADES` of the natural
    gain scale, random sign).

    Parameters
    ----------
    problem : Problem
    starts : list of (name, gain)
        Start gains (full m x m', structural zeros exact).
    target : float
        Stop as soon as the worst abscissa is below this (negative) value.
    rate : float
        The plant's rate (:func:`mecc_nlp.methods.start.plant_rate`), the scale of abscissa changes.

    Returns
    -------
    AbscissaSearch
        The best gain reached.
    """
    fun = _Abscissa(problem)
    _, Bs, Hs = fun.scaling.plants(problem)
    # the scaled gain that moves eigenvalues by about the plant's rate: the length of first steps
    # and the unit of probes and random starts
    gscale = rate / max(float(np.linalg.norm(Bs[0], 2) * np.linalg.norm(Hs[0], 2)), 1e-300)
    given: list[Any] = []
    for f0, name, x0 in sorted(((fun(fun.x_of(C), with_gradient=False)[0], name, fun.x_of(C)) for name, C in starts),
                               key=lambda t: t[0]):  # fmt: skip
        # one start per value of f: gains of equal abscissa (the zero gain and a tiny collocated
        # gain, where the same barely moved mode is the worst) tend to lead to the same basin
        if len(given) < MAX_GIVEN and not any(abs(f0 - g[0]) <= 1e-9 * rate for g in given):
            given.append((f0, name, x0))

    def queue():
        yield from given
        x0 = given[0][2] if given else np.zeros(problem.n_free)
        f0 = given[0][0] if given else fun(x0, with_gradient=False)[0]
        yield from _probes(fun, x0, f0, gscale)[:BEST_PROBES]
        rng = np.random.default_rng(SEED)
        lo, hi = RANDOM_DECADES
        for r in range(RANDOM_STARTS):
            size = 10.0 ** rng.uniform(lo, hi, problem.n_free)
            sign = rng.choice([-1.0, 1.0], problem.n_free)
            x = sign * size * gscale
            yield fun(x, with_gradient=False)[0], f"random start {r + 1} (seed {SEED})", x

    budget = min(MAX_EVALUATIONS, max(MIN_EVALUATIONS, EVALUATION_WORK // (problem.n_points * problem.n_states**3)))
    best = None
    runs, iterations = [], 0
    for f0, name, x0 in queue():
        x, f, it = _bfgs(fun, x0, target, gscale, rate, MAX_ITER)
        iterations += it
        runs.append({"from": name, "start": float(f0), "end": float(f), "iterations": it})
        if best is None or f < best[1]:
            best = (x, f, name)
        if best[1] < target or fun.nfev > budget:
            break
    assert best is not None  # the queue yields at least the given starts
    C = fun.gain(best[0])
    return AbscissaSearch(C, fun.per_point(C), len(runs), iterations, fun.nfev, best[2], runs)
