"""Adaptive refinement: the paper's step 5, automated.

"Check the closed-loop system behavior over Omega using the feedback gains
determined in step 4. If the results are satisfactory, stop. Otherwise, increase N
and return to step 2." Here: design, post-check the dense envelope grid against
the specification, add the worst grid points to the design points, redesign;
until the specification holds on the dense grid or the round limit is hit.

Added points are weighted like the others (equal weights over all points), so the
objective stays a plain mean over the design set. Each round starts from the
previous gain when it stabilizes the new points.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mecc_nlp.analysis.postcheck import PostCheck, Spec
from mecc_nlp.driver import design
from mecc_nlp.errors import OptionError, ProblemError
from mecc_nlp.lq.cost import spectral_abscissa
from mecc_nlp.model.points import PointSet
from mecc_nlp.model.problem import Problem
from mecc_nlp.report.text import progress_bar
from mecc_nlp.result import Result

#: Grid points closer than this (fraction of each envelope side) to an already
#: chosen point are not added in the same round: spread the new points out.
MIN_SEPARATION = 0.1


def _violation(pc: PostCheck, spec: Spec) -> np.ndarray:
    """How far each grid point is from meeting the spec (positive: violated): the decay and damping
    shortfalls, and each margin requirement's relative shortfall (``1 - margin / required``)."""
    v = pc.abscissa + (spec.min_decay or 0.0)
    if spec.min_damping:
        v = np.maximum(v, spec.min_damping - pc.damping)
    em = pc.margins
    if em is not None:
        from mecc_nlp.analysis.margins import requirements

        for kind, (need, _, larger) in requirements(spec).items():
            field = em.field.values(kind)
            with np.errstate(invalid="ignore"):
                short = 1.0 - field / need if larger else field / need - 1.0
            v = np.maximum(v, np.nan_to_num(short, nan=-np.inf, neginf=-np.inf))  # unstable: counted above
    return v


def _worst_points(pc: PostCheck, spec: Spec, bounds: Sequence[tuple[float, float]], count: int) -> np.ndarray:
    v = _violation(pc, spec)
    span = np.array([hi - lo if hi > lo else 1.0 for lo, hi in bounds])
    chosen: list[int] = []
    for i in np.argsort(-v):
        if v[i] <= 0 or len(chosen) == count:
            break
        if all(np.max(np.abs(pc.coords[i] - pc.coords[j]) / span) >= MIN_SEPARATION for j in chosen):
            chosen.append(int(i))
    return pc.coords[chosen]


def refine(
    problem: Problem,
    *,
    method: str | None = None,
    options: dict | None = None,
    start: Any = None,
    max_rounds: int | None = None,
    add: int | None = None,
    progress: bool = False,
) -> Result:
    """Design, post-check, add the worst envelope points, redesign, until the spec holds.

    Parameters
    ----------
    problem : Problem
        Must have an envelope (the post-check's region).
    method, options, start :
        As for :func:`mecc_nlp.design`; ``options["spec"]`` (or the decay and
        damping constraints) sets the specification, ``options["grid"]`` the
        post-check grid.
    max_rounds : int, optional
        Designs at most (default 5).
    add : int, optional
        Grid points added per round at most (default 4).
    progress : bool
        A progress bar of the rounds on standard error.

    Returns
    -------
    Result
        The last round's result, with ``refinement`` holding one record per
        round: N, cost, worst spectral abscissa, worst damping, the points added.
    """
    if problem.envelope is None:
        raise ProblemError("refinement needs a problem with an envelope to post-check and take points from")
    max_rounds = 5 if max_rounds is None else int(max_rounds)
    add = 4 if add is None else int(add)
    if max_rounds < 1:
        raise OptionError(f"max_rounds (--max-rounds) must be at least 1 round of refinement; got {max_rounds}")
    if add < 1:
        raise OptionError(f"add, the points added per round, must be at least 1; got {add}")
    env = problem.envelope
    history: list[dict] = []
    p = problem
    C_prev = getattr(start, "gain", start)  # a gain, or a Result as design() takes
    res = None
    started = time.perf_counter()
    for k in range(max_rounds):
        progress_bar(k, max_rounds, started, progress, "refinement rounds ")
        use_start = C_prev
        if use_start is not None and spectral_abscissa(p, np.asarray(use_start)).max() >= 0:
            use_start = None  # the new points are not stabilized by the last gain: search again
        res = design(p, method=method, start=use_start, options=options)
        pc = res.postcheck
        assert pc is not None  # the problem has an envelope: design post-checks on it
        record = {
            "round": k + 1,
            "n_points": p.n_points,
            "status": res.status,
            "cost": float(res.fun) if np.isfinite(res.fun) else None,
            "max_real_eig": pc.max_real_eig,
            "min_damping": pc.min_damping,
            **({} if pc.margins is None else {"margins": pc.margins.to_dict()}),
            "meets_spec": pc.meets_spec,
            "added": [],
        }
        if not np.isfinite(res.fun):  # JSON has no inf: null, and why
            record["cost_note"] = "no finite cost: a design point is not stabilized"
        history.append(record)
        if res.success or res.status != "postcheck_failed":
            break  # met, or a failure that more points will not mend
        new = _worst_points(pc, pc.spec, env.bounds, add)
        if len(new) == 0 or k == max_rounds - 1:
            break
        record["added"] = [env.as_dict(c) for c in new]
        coords = np.vstack([p.points.coords, new])
        w = np.vstack([p.points.w, np.asarray(env.to_w(new), dtype=float)])
        pts = PointSet(w, None, coords, p.points.coord_names, p.points.coord_units, rule=f"{p.points.rule} + refined")
        p = p.with_points(pts)
        C_prev = res.gain
    if progress:
        progress_bar(max_rounds, max_rounds, started, True, "refinement rounds ")
    assert res is not None  # max_rounds >= 1: one design at least
    message = res.message
    if not res.success and res.status == "postcheck_failed":
        message += f"; refinement stopped after {len(history)} round(s) without meeting the specification"
    return dataclasses.replace(res, refinement=history, message=message)
