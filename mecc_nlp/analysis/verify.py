"""Independent verification of a gain (scipy and numpy only), and the Result it leads to.

A result is marked ``success`` only when the method reported convergence *and*
these checks confirm it: the gain stabilizes every design point, the solver's
Lyapunov matrices (if it has them) satisfy eq. (7) to a small relative
residual, the gradient (13) vanishes on the free gain entries to a small
relative size and, for the plain problem, the reduced Hessian has no negative
curvature there (a saddle is never an optimum). Then the gain is post-checked
over the envelope and its envelope cost computed.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from mecc_nlp.analysis.curvature import second_order
from mecc_nlp.analysis.postcheck import Spec, envelope_cost, postcheck
from mecc_nlp.lq.cost import closed_loop_eigenvalues, evaluate, lyapunov_residuals
from mecc_nlp.lq.scaling import Scaling
from mecc_nlp.model.problem import Problem
from mecc_nlp.result import Result, Termination, Verdict, derive_status

if TYPE_CHECKING:
    from mecc_nlp.spec import DesignSpec

#: Verification thresholds (see :func:`verify`).
RESIDUAL_TOL = 1e-6
GRADIENT_TOL = 1e-5


def verify(problem: Problem, C: np.ndarray, S_solver: np.ndarray | None = None) -> dict:
    """Independent checks of a gain (scipy and numpy only).

    Returns a dict with the cost evaluation and

    - ``max_real_eig``: the largest closed-loop real part over the design points;
    - ``max_lyapunov_residual``: the largest relative residual of eq. (7) for
      the solver's S_i (when given), see :func:`mecc_nlp.lq.cost.lyapunov_residuals`;
    - ``gradient_norm``: ``||dJ/dtheta||_2 / J`` on the gain parameters (the free entries), in the scaled
      gain coordinates of :mod:`mecc_nlp.lq.scaling` (scale-free: a relative
      change of the cost per unit scaled gain).
    """
    ev = evaluate(problem, C, gradient=True, batched=True)
    out: dict[str, Any] = {"evaluation": ev}
    out["max_real_eig"] = float(ev.abscissa.max())
    out["stable"] = bool(ev.stable.all())
    if S_solver is not None:
        out["max_lyapunov_residual"] = float(lyapunov_residuals(problem, C, S_solver).max())
    if ev.gradient is not None:
        sc = Scaling.for_problem(problem)
        gs = sc.gain_map(problem).pull(sc.gradient_to_scaled(ev.gradient))
        out["gradient_norm"] = float(np.linalg.norm(gs) / abs(ev.cost))
    else:
        out["gradient_norm"] = float("inf")
    return out


#: A design point's input-sensitivity peak may exceed max_sensitivity by this (relative) and pass: the
#: accuracy of :func:`mecc_nlp.analysis.sensitivity.sensitivity_peaks`, twice.
SENSITIVITY_TOL = 2e-6


def sensitivity_record(problem: Problem, C: np.ndarray, gamma: float) -> dict:
    """What a sensitivity bound ``gamma`` certified at the design points (``Result.checks["sensitivity"]``):
    the peaks computed independently (:func:`mecc_nlp.analysis.sensitivity.sensitivity_peaks`), the worst
    and where, whether every one is within gamma (to :data:`SENSITIVITY_TOL`), and the disk margins that
    gamma and the worst peak guarantee at the plant input."""
    from mecc_nlp.analysis.sensitivity import guaranteed_margins, sensitivity_peaks

    peaks, freqs = sensitivity_peaks(problem, C)
    i = int(np.argmax(peaks))
    worst = float(peaks[i])
    return {
        "gamma": gamma,
        "met": bool(worst <= gamma * (1 + SENSITIVITY_TOL)),
        "tolerance": SENSITIVITY_TOL,
        "worst_peak": worst,
        "worst_point": i,
        "worst_label": problem.points.label(i),
        "worst_frequency": float(freqs[i]),
        "peaks": [float(v) for v in peaks],
        "frequencies": [float(v) for v in freqs],
        "guaranteed_margins": guaranteed_margins(gamma),
        "achieved_margins": guaranteed_margins(worst) if worst > 1 else None,
    }


def assess(
    problem: Problem,
    C: np.ndarray,
    termination: Termination,
    *,
    method: str,
    spec: DesignSpec | None = None,
    S_solver: np.ndarray | None = None,
    multipliers: np.ndarray | None = None,
    solver_stats: dict | None = None,
    start: dict | None = None,
    timings: dict | None = None,
    check_optimality: bool | None = None,
    grid: int | Sequence[int] | None = None,
    post_spec: Spec | None = None,
) -> Result:
    """Judge a gain independently and wrap it, with the method's termination, in a :class:`Result`.

    The checks (scipy and numpy, :func:`verify`): every design point stable;
    the solver's Lyapunov matrices, if given, satisfy eq. (7) to a relative
    residual of :data:`RESIDUAL_TOL`; for the plain problem (``check_optimality``,
    default: the specification is the mean cost without constraints) the
    gradient (13) vanishes to :data:`GRADIENT_TOL` and the reduced Hessian has no
    negative curvature beyond :data:`mecc_nlp.analysis.curvature.CURVATURE_TOL`
    (:func:`~mecc_nlp.analysis.curvature.second_order`); with a sensitivity bound
    (``max_sensitivity``) every design point's peak within it (:func:`sensitivity_record`,
    recorded in ``checks["sensitivity"]``). Then
    the envelope post-check on the grid against the specification, and the
    envelope cost. ``spec`` (a :class:`~mecc_nlp.spec.DesignSpec`) supplies the
    post-check grid and specification and the objective; ``grid`` and
    ``post_spec`` stand for them when there is no spec.
    """
    if spec is not None:
        grid, post_spec = spec.checks.grid, spec.postcheck_spec
        if check_optimality is None:
            check_optimality = spec.plain
    check_optimality = True if check_optimality is None else check_optimality
    C = np.asarray(C, dtype=float).copy()
    C[~problem.mask] = 0.0
    if problem.structured:  # exactly on the structure (the methods' gains are, to rounding)
        C = problem.gains.project(C)
    t_verify = time.perf_counter()
    chk = verify(problem, C, S_solver)
    t_verify = time.perf_counter() - t_verify
    ev = chk.pop("evaluation")
    problems = []
    word = "passed"
    checked = ["stability"]
    if not chk["stable"]:
        i = int(np.argmax(ev.abscissa))
        problems.append(
            f"unstable at design point {i} ({problem.points.label(i)}): "
            + (
                f"closed-loop eigenvalue with |z| = {np.exp(ev.abscissa[i] * problem.dt):.6g} >= 1"
                if problem.discrete
                else f"closed-loop eigenvalue with real part {ev.abscissa[i]:+.4g}"
            )
        )
        word = "unstable"
    if S_solver is not None:
        checked.append("lyapunov_residual")
        if not chk["max_lyapunov_residual"] <= RESIDUAL_TOL:
            problems.append(f"Lyapunov residual {chk['max_lyapunov_residual']:.2e} exceeds {RESIDUAL_TOL:.0e}")
            word = "first_order" if word == "passed" else word
    if check_optimality and chk["stable"]:
        checked.append("gradient")
        if not chk["gradient_norm"] <= GRADIENT_TOL:
            problems.append(f"relative gradient norm {chk['gradient_norm']:.2e} exceeds {GRADIENT_TOL:.0e}")
            word = "first_order" if word == "passed" else word
    status = termination.status
    message = termination.message
    t = time.perf_counter()
    if check_optimality and word == "passed" and status == "optimal":
        checked.append("second_order")
        try:
            so = second_order(problem, C)
        except ValueError:  # scipy's check found the loops stable, the batched solver not: a rounding tie
            problems.append("a closed loop is on its stability boundary (the reduced cost is infinite there)")
            word = "first_order"
        else:
            chk["second_order"] = so.to_dict()
            if so.skipped:  # not formed (too many free gains): the verdict does not claim it
                checked.remove("second_order")
            if not so.ok:
                word = "saddle"
                problems.append(f"a saddle, not a minimum: {so.describe()}")
    t_second = time.perf_counter() - t if "second_order" in checked else None
    gamma = None if spec is None else spec.constraints.max_sensitivity
    if gamma is not None and chk["stable"] and not problem.discrete:
        checked.append("sensitivity")
        chk["sensitivity"] = sensitivity_record(problem, C, float(gamma))
        if not chk["sensitivity"]["met"]:
            s = chk["sensitivity"]
            problems.append(
                f"the input sensitivity peaks at {s['worst_peak']:.6g} > {gamma:g} (max_sensitivity) at design point "
                f"{s['worst_point']} ({s['worst_label']}), {s['worst_frequency']:.4g} rad/s"
            )
            word = "constraint" if word == "passed" else word
    success, status = derive_status(termination, Verdict(word, tuple(problems)))
    if status in ("verification_failed", "saddle"):
        message = f"{message}; independent check failed: " + "; ".join(problems)
    elif problems and termination.status != "not_stabilizing":
        message = f"{message} ({'; '.join(problems)})"
    t = time.perf_counter()
    pc = postcheck(problem, C, grid=grid, spec=post_spec) if np.isfinite(C).all() else None
    if pc is not None:
        checked.append("postcheck")
    if pc is not None and success and not pc.meets_spec:
        where = "design point" if problem.n_points == 1 else f"{problem.n_points} design points"
        message = f"{message}; {'optimal' if status == 'optimal' else 'stabilizing'} at the {where}, but {pc.verdict()}"
        word = "postcheck_failed"
        problems.append(pc.verdict())
    verdict = Verdict(word, tuple(problems), tuple(checked))
    success, status = derive_status(termination, verdict)
    if not success:
        note = problem.weight_note()  # extreme weights explain a failure better than any structure
        if note and note not in message:
            message = f"{message}; note: {note}"
    timings = dict(timings or {})
    timings["verify"] = timings.get("verify", 0.0) + t_verify
    timings["postcheck"] = time.perf_counter() - t
    if t_second is not None:
        timings["second_order"] = t_second
    ec = None
    if problem.envelope is not None and pc is not None and chk["stable"]:
        t = time.perf_counter()
        ec = envelope_cost(problem, C, pc=pc)
        timings["envelope_cost"] = time.perf_counter() - t
    objective: dict[str, Any] = {"kind": "mean"}
    if spec is not None and not spec.plain:
        per = ev.per_point
        worst = float(per.max()) if per.size else float("nan")
        objective = {
            "kind": spec.objective.kind,
            "blend": spec.objective.weight_of_max,
            "value": spec.objective.value(float(ev.cost), worst),
            "max_point_cost": worst,
        }
    return Result(
        success=success,
        status=status,
        message=message,
        method=method,
        fun=ev.cost,
        gain=C,
        per_point_cost=ev.per_point,
        S=ev.S,
        eigenvalues=closed_loop_eigenvalues(problem, C),
        nit=int(termination.nit),
        problem=problem,
        termination=termination,
        verdict=verdict,
        timings=timings,
        solver_stats=dict(solver_stats or {}),
        checks=chk,
        start=dict(start or {}),
        multipliers=multipliers,
        postcheck=pc,
        envelope_cost=ec,
        objective=objective,
    )


def build_result(
    problem: Problem,
    C: np.ndarray,
    *,
    status: str,
    message: str,
    method: str,
    nit: int,
    S_solver: np.ndarray | None = None,
    timings: dict | None = None,
    solver_stats: dict | None = None,
    start: dict | None = None,
    multipliers: np.ndarray | None = None,
    check_optimality: bool = True,
    grid: int | Sequence[int] | None = None,
    spec: Spec | None = None,
) -> Result:
    """:func:`assess` with the termination given as ``status`` and ``message`` (a gain from
    elsewhere: a baseline, a user's gain, a solver run by hand); ``spec`` is the post-check's."""
    return assess(
        problem,
        C,
        Termination(status, message, nit),
        method=method,
        S_solver=S_solver,
        multipliers=multipliers,
        solver_stats=solver_stats,
        start=start,
        timings=timings,
        check_optimality=check_optimality,
        grid=grid,
        post_spec=spec,
    )
