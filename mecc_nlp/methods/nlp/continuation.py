"""Decay-, damping- and sensitivity-constrained solves: a continuation of the levels from the
unconstrained optimum.

The unconstrained optimum is solved first (same objective). Its worst decay rate and damping
ratio over the design points, and its largest certified sensitivity peak (1 % above, so that
the first steps start from a feasible certificate: the stabilizing Riccati solution), are
where the continuation starts; each step asks for a little more, up to the targets, and is
solved from the previous step's primal and dual point:

- the primal start is a secant prediction through the last two accepted steps;
- the constraint and bound multipliers are the previous step's, and Ipopt starts from them
  with its monotone barrier at a small ``mu`` (:data:`STEP_IPOPT`), so a step that is
  short stays near the path and takes a few Newton iterations;
- the step (a fraction of the way from the start levels to the targets) starts at
  :data:`FIRST_STEP`, grows by :data:`GROW` after a step that converges within
  :data:`STEP_MAX_ITER` iterations and is halved after one that does not, which is then
  retried from the same accepted point. Below :data:`MIN_STEP` the continuation stops
  and reports the last gain that met the levels it reached, as such.
"""

from __future__ import annotations

import time

import numpy as np

from mecc_nlp.analysis.postcheck import damping_ratios
from mecc_nlp.methods.nlp.session import Iterate, Session, Solve
from mecc_nlp.model.problem import Problem

FIRST_STEP = 1e-2
GROW = 2.0
MIN_STEP = 1e-6
STEP_MAX_ITER = 12
#: The first step starts from a cold certificate (the one of the unconstrained optimum, pulled
#: inside the region where it is violated) and is allowed more iterations.
FIRST_STEP_MAX_ITER = 60
MAX_STEPS = 400
STEP_IPOPT = {
    "mu_strategy": "monotone",
    "mu_init": 1e-8,
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}
FIRST_IPOPT = {"mu_strategy": "monotone", "mu_init": 1e-6}
#: The sensitivity level starts this far (relative) above the unconstrained optimum's certified peak.
SENSITIVITY_START_MARGIN = 1e-2
#: With a sensitivity bound, a step may take at most this many times the median time of the accepted
#: steps (rounded up to a power of two seconds, at least STEP_TIME_MIN): where more design points
#: are on the bound than there are free gains the constraints are degenerate, and an Ipopt call that
#: fails there can take 20-50 times a normal step (repeated factorisations); it is cut and the step halved.
STEP_TIME_FACTOR = 8.0
STEP_TIME_MIN = 0.25
#: Levels that are met at or above the target (decay, damping), or at or below it (the sensitivity peak).
MET_ABOVE = np.array([True, True, False])


def achieved_levels(problem: Problem, C: np.ndarray) -> tuple[float, float]:
    """Decay rate (-max Re) and smallest damping ratio over the design points."""
    ev = problem.loop_eigvals(problem.closed_loop(C))
    zeta, has = damping_ratios(ev)
    return float(-ev.real.max()), float(zeta[has].min()) if has.any() else 1.0


def constrained_solve(problem: Problem, session: Session, C0: np.ndarray, opts: dict, levels) -> Solve:
    """Constrained solve: the unconstrained optimum, then the continuation of the levels
    (decay, damping, sensitivity) from what that optimum achieves at the design points to the targets."""
    t = time.perf_counter()
    levels = tuple(levels) + (None,) * (3 - len(levels))
    session.levels = (None, None, None)
    free = session.solve(C0, 0.0, prox_start=opts["prox"])
    session.levels = levels
    log = list(free.stats.get("rounds", []))
    C_free = free.gain
    J_free = float(problem.weights @ _costs(session, C_free))
    a0, z0 = achieved_levels(problem, C_free)
    pts = session.all
    Cs = session.sc.gain_to_scaled(C_free)
    g0 = np.nan
    if levels[2] is not None:  # the certified peak (the certificate's margin included)
        g0 = float(session.sensitivity_level(Cs, pts).max())
    target = np.array([np.nan if v is None else v for v in levels], dtype=float)
    origin = np.array([a0, z0, g0 * (1 + SENSITIVITY_START_MARGIN)])
    met = np.where(MET_ABOVE, origin >= target, origin <= target)

    def at(frac: float):
        lev = np.where(met, target, origin + frac * (target - origin))
        return tuple(None if np.isnan(v) else float(v) for v in lev)

    g = session.graph(pts.N, True, session.region)
    base = dict(session.ipopt)
    history: list = []
    accepted: list[tuple[float, Iterate]] = []
    frac, step = 0.0, FIRST_STEP
    if np.all(met | np.isnan(target)):
        step = 1.0  # the unconstrained optimum meets the targets: one solve at them
    J_ref = None
    stats: dict = {}
    times: list[float] = []  # of the accepted steps after the first
    while frac < 1.0 and step >= MIN_STEP and len(history) < MAX_STEPS:
        trial = min(1.0, frac + step)
        lev = at(trial)
        if not accepted:
            it, J_ref = session.start(g, Cs, pts, 0.0, levels=lev)
            ip = dict(base, **FIRST_IPOPT, max_iter=FIRST_STEP_MAX_ITER)
        else:
            f1, it1 = accepted[-1]
            it = it1
            if len(accepted) > 1:  # secant predictor through the last two accepted steps
                f0, it0 = accepted[-2]
                r = (trial - f1) / (f1 - f0)
                it = Iterate(it1.x + r * (it1.x - it0.x), it1.lam_g, it1.lam_x, it1.Cs)
            ip = dict(base, **STEP_IPOPT, max_iter=STEP_MAX_ITER)
            if levels[2] is not None and len(times) >= 2:
                cap = max(STEP_TIME_MIN, STEP_TIME_FACTOR * float(np.median(times)))
                cap = float(2.0 ** np.ceil(np.log2(cap)))  # a few distinct solvers at most
                ip["max_wall_time"] = min(cap, float(base.get("max_wall_time", np.inf)))  # a user's limit stands
        new, stats = session._call(g, ip, it, session.params(g, pts, 0.0, J_ref, levels=lev))
        ok = session._ok(stats, new, pts, 0.0)
        history.append({"levels": _shown(lev), "status": stats.get("return_status"), "iter": stats.get("iter_count")})
        log.append(session.record("continuation", stats, levels=_shown(lev)))
        if ok:
            if accepted:
                times.append(stats["seconds"])
            accepted.append((trial, new))
            frac = trial
            step *= GROW
        else:
            step /= 2.0
    extra = {
        "continuation": history,
        "unconstrained_cost": J_free,
        "unconstrained_levels": [a0, z0] + ([g0] if levels[2] is not None else []),
        "unconstrained_path": free.stats.get("path"),
    }
    if frac >= 1.0:
        stats = dict(stats, return_status="Solve_Succeeded")
        return session._finish(accepted[-1][1], stats, "continuation", J_ref, g, log, t, extra)
    reached = at(frac)
    if accepted:
        shown = [None if v is None else round(v, 4) for v in _shown(reached)]
        path = f"continuation's last feasible gain (levels {shown} of the targets {_shown(levels)})"
        it = accepted[-1][1]
    else:
        path = "unconstrained optimum (no step of the continuation converged)"
        it = Iterate(np.zeros(0), np.zeros(0), None, Cs)
        J_ref = free.J_ref
    stats = {"return_status": "Maximum_Iterations_Exceeded"}
    return session._finish(it, stats, path, J_ref, g, log, t, extra)


def _shown(levels) -> list:
    """The levels as reported: (decay, damping), and the sensitivity peak when it is constrained."""
    return list(levels) if levels[2] is not None else list(levels[:2])


def _costs(session: Session, C: np.ndarray) -> np.ndarray:
    per, _, _ = session.costs(session.sc.gain_to_scaled(C), session.all, 0.0)
    return per
