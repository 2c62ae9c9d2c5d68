"""Decay- and damping-constrained solves: a continuation of the levels from the unconstrained optimum."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from mecc_nlp.analysis.postcheck import damping_ratios
from mecc_nlp.lq.cost import evaluate
from mecc_nlp.methods.nlp.session import Session, Solve
from mecc_nlp.model.problem import Problem


def achieved_levels(problem: Problem, C: np.ndarray) -> tuple[float, float]:
    """Decay rate (-max Re) and smallest damping ratio over the design points."""
    ev = problem.loop_eigvals(problem.closed_loop(C))
    zeta, has = damping_ratios(ev)
    return float(-ev.real.max()), float(zeta[has].min()) if has.any() else 1.0


def constrained_solve(problem: Problem, session: Session, C0: np.ndarray, opts: dict, levels):
    """Decay/damping-constrained solve: the unconstrained optimum, then a continuation of the
    levels from what that optimum achieves at the design points to the targets.

    Ipopt restores feasibility from a slightly infeasible start but not from a far one
    (damping 0.069 -> 0.1 on the RPV at N = 25 fails in one step, 0.069 -> 0.07 takes
    20 iterations), so the step in the levels is halved after a failure and grown by
    half after a success. Constrained solves use Ipopt's monotone barrier from mu = 1e-6:
    the adaptive rule raises mu at the certificates' trace bounds and throws the
    feasible start away.
    """
    t = time.perf_counter()
    free = Session(problem, opts, (None, None))
    C_free = free.solve(C0, 0.0, prox_start=opts["prox"]).gain
    J_free = evaluate(problem, C_free).cost
    a0, z0 = achieved_levels(problem, C_free)
    target = np.array([np.nan if v is None else v for v in levels])
    start = np.array([a0, z0])
    tune = {"mu_strategy": "monotone", "mu_init": 1e-6, "max_iter": CONTINUATION_MAX_ITER}
    history, frac, step, C = [], 0.0, CONTINUATION_FIRST_STEP, C_free
    iters = 0
    last = None
    while frac < 1.0 and step >= CONTINUATION_MIN_STEP:
        trial = min(1.0, frac + step)
        lev = np.where(start >= target, target, start + trial * (target - start))
        session.levels = tuple(None if np.isnan(v) else float(v) for v in lev)
        out = session.solve(C, 0.0, ipopt=tune, prox_start=0.0)
        iters += out.stats.get("iter_count", 0)
        history.append(
            {"levels": [None if np.isnan(v) else float(v) for v in lev], "status": out.stats.get("return_status")}
        )
        if out.converged:
            C, frac, last = out.gain, trial, out
            step *= 1.5
        else:
            step /= 2.0
    session.levels = levels
    if frac >= 1.0:
        out, stats = last, dict(last.stats)
    else:  # the continuation stalled: report the last gain that met the levels reached, as such
        reached = np.where(start >= target, target, start + frac * (target - start))
        stats = {
            "return_status": "Maximum_Iterations_Exceeded",
            "best_point": "the continuation's last feasible gain (levels "
            f"{[None if np.isnan(v) else round(float(v), 4) for v in reached]} of the targets {list(levels)})"
            if last is not None
            else "the unconstrained optimum (no step of the continuation converged)",
        }
        out = Solve(C, None, None, stats, 0.0, evaluate(problem, C).cost)
    stats["iter_count"] = iters
    stats["continuation"] = history
    stats["unconstrained_cost"] = J_free
    stats["unconstrained_levels"] = [a0, z0]
    return dataclasses.replace(out, stats=stats, elapsed=time.perf_counter() - t)


CONTINUATION_FIRST_STEP = 0.25
CONTINUATION_MIN_STEP = 1 / 64
CONTINUATION_MAX_ITER = 40
