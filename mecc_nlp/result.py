"""The one result type both solvers return, its status vocabulary, and its verification.

A result is marked ``success`` only when the solver reported convergence *and*
an independent check with scipy and numpy (no CasADi) confirms it: the gain
stabilizes every design point, the solver's Lyapunov matrices satisfy eq. (7)
to a small relative residual, the gradient (13) vanishes on the free gain
entries to a small relative size, and the exact reduced Hessian there is
positive semidefinite to a small relative tolerance (:mod:`mecc_nlp.curvature`;
a stationary point with negative curvature is a ``saddle``, not an optimum).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .analysis import EnvelopeCost, PostCheck, Spec, envelope_cost, postcheck
from .cost import closed_loop_eigenvalues, evaluate, lyapunov_residuals
from .problem import Problem
from .scaling import Scaling

#: The project's status words and what each means.
STATUSES = {
    "optimal": "converged and verified independently",
    "inaccurate": "the solver stopped at a point that meets only relaxed tolerances",
    "iteration_limit": "the solver hit its iteration limit",
    "time_limit": "the solver hit its time limit",
    "infeasible": "the solver found the constraints locally infeasible",
    "restoration_failed": "Ipopt's feasibility restoration failed",
    "diverged": "the iterates diverged",
    "invalid_number": "a function evaluation gave NaN or Inf",
    "solver_error": "the solver failed internally or was misconfigured",
    "verification_failed": "the solver reported success but the independent check disagrees",
    "saddle": "stationary (the gradient vanishes) but the reduced Hessian has negative curvature: not a "
    "minimum; mecc_nlp.curvature.escape_saddle steps along it",
    "postcheck_failed": "optimal and verified at the design points, but the closed loop fails the "
    "specification somewhere on the dense envelope grid",
    "stabilizing": "a baseline gain that stabilizes every design point (not an optimization result)",
    "not_stabilizing": "the gain does not stabilize every design point",
}

#: Ipopt's return strings (casadi ``stats()['return_status']``) to status words.
IPOPT_STATUS = {
    "Solve_Succeeded": "optimal",
    "Solved_To_Acceptable_Level": "inaccurate",
    "Search_Direction_Becomes_Too_Small": "inaccurate",
    "Feasible_Point_Found": "inaccurate",
    "Maximum_Iterations_Exceeded": "iteration_limit",
    "Maximum_CpuTime_Exceeded": "time_limit",
    "Maximum_WallTime_Exceeded": "time_limit",
    "Infeasible_Problem_Detected": "infeasible",
    "Restoration_Failed": "restoration_failed",
    "Diverging_Iterates": "diverged",
    "Invalid_Number_Detected": "invalid_number",
    "Error_In_Step_Computation": "solver_error",
    "Not_Enough_Degrees_Of_Freedom": "solver_error",
    "Invalid_Problem_Definition": "solver_error",
    "Invalid_Option": "solver_error",
    "Internal_Error": "solver_error",
    "Insufficient_Memory": "solver_error",
    "User_Requested_Stop": "solver_error",
    "Unrecoverable_Exception": "solver_error",
    "NonIpopt_Exception_Thrown": "solver_error",
}

#: Verification thresholds (see :func:`verify`).
RESIDUAL_TOL = 1e-6
GRADIENT_TOL = 1e-5


def ipopt_status(return_status: str) -> str:
    return IPOPT_STATUS.get(return_status, "solver_error")


@dataclass
class Result:
    """A design (or baseline) gain with its costs, checks and solver record.

    Shaped like scipy's ``OptimizeResult`` (``success``, ``status``,
    ``message``, ``fun``, ``nit``) plus the domain fields. The gain is in the
    problem's physical units, rows the inputs and columns the outputs, with
    structural zeros exactly 0.
    """

    success: bool
    status: str
    message: str
    method: str
    fun: float
    gain: np.ndarray
    per_point_cost: np.ndarray
    S: np.ndarray
    eigenvalues: np.ndarray
    nit: int
    problem: Problem = field(repr=False)
    timings: dict = field(default_factory=dict)
    solver_stats: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)
    start: dict = field(default_factory=dict)
    multipliers: np.ndarray | None = field(default=None, repr=False)
    postcheck: PostCheck | None = field(default=None, repr=False)
    refinement: list | None = field(default=None, repr=False)
    objective: dict = field(default_factory=lambda: {"kind": "mean"}, repr=False)
    envelope_cost: EnvelopeCost | None = field(default=None, repr=False)

    @property
    def cost(self) -> float:
        return self.fun

    @property
    def spectral_abscissa(self) -> np.ndarray:
        """Largest real part of the closed-loop eigenvalues at each design point (discrete time:
        of their continuous equivalents ln(z) / dt)."""
        return self.problem.s_plane(self.eigenvalues).real.max(axis=1)

    def __repr__(self) -> str:
        return (
            f"Result(success={self.success}, cost={self.fun:.6g}, status={self.status!r}, "
            f"message={self.message!r}, method={self.method!r}, nit={self.nit})"
        )

    def closed_loops(self, *, w=None, at=None) -> list:
        """This gain's closed loops as ``control.StateSpace`` (python-control extra).

        At parameter vectors ``w``, envelope points ``at`` (physical
        coordinates), or by default the design points; see
        :func:`mecc_nlp.interop.closed_loops`.
        """
        from .interop import closed_loops

        return closed_loops(self.problem, self.gain, w=w, at=at)

    def gain_table(self) -> dict:
        """The gain as ``{input: {output: value}}``."""
        p = self.problem
        return {
            u: {y: float(self.gain[i, j]) for j, y in enumerate(p.output_names)} for i, u in enumerate(p.input_names)
        }

    def to_dict(self) -> dict:
        """A JSON-ready dictionary; timings are kept in their own field."""
        p = self.problem

        def num(x):
            x = float(x)
            return x if np.isfinite(x) else (None if np.isnan(x) else ("inf" if x > 0 else "-inf"))

        gain = [[float(v) for v in row] for row in self.gain]
        return {
            "success": bool(self.success),
            "status": self.status,
            "message": self.message,
            "method": self.method,
            "cost": num(self.fun),
            # no gain is offered as a design when none stabilizes the points
            "gain": None if self.status == "not_stabilizing" else gain,
            "best_gain_reached": gain if self.status == "not_stabilizing" else None,
            "gain_rows": list(p.input_names),
            "gain_columns": list(p.output_names),
            "per_point_cost": [num(v) for v in self.per_point_cost],
            "points": [
                {name: float(v) for name, v in zip(p.points.coord_names, p.points.coords[i])} for i in range(p.n_points)
            ],
            "weights": [float(v) for v in p.weights],
            "eigenvalues": [[[float(z.real), float(z.imag)] for z in row] for row in self.eigenvalues],
            "iterations": int(self.nit),
            "checks": {k: (num(v) if isinstance(v, (float, np.floating)) else v) for k, v in self.checks.items()},
            "start": self.start,
            "postcheck": None if self.postcheck is None else self.postcheck.to_dict(),
            "envelope_cost": None if self.envelope_cost is None else num(self.envelope_cost.value),
            "envelope_cost_error": None if self.envelope_cost is None else num(self.envelope_cost.error),
            "refinement": self.refinement,
            "objective": self.objective,
            "problem": p.describe(),
            "timings": {k: float(v) for k, v in self.timings.items()},
        }

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)


def verify(problem: Problem, C: np.ndarray, S_solver: np.ndarray | None = None) -> dict:
    """Independent checks of a gain (scipy and numpy only).

    Returns a dict with the cost evaluation and

    - ``max_real_eig``: the largest closed-loop real part over the design points;
    - ``max_lyapunov_residual``: the largest relative residual of eq. (7) for
      the solver's S_i (when given), see :func:`mecc_nlp.cost.lyapunov_residuals`;
    - ``gradient_norm``: ``||dJ/dCs||_F / J`` on the free entries, in the scaled
      gain coordinates of :mod:`mecc_nlp.scaling` (scale-free: a relative
      change of the cost per unit scaled gain).
    """
    ev = evaluate(problem, C, gradient=True)
    out: dict[str, Any] = {"evaluation": ev}
    out["max_real_eig"] = float(ev.abscissa.max())
    out["stable"] = bool(ev.stable.all())
    if S_solver is not None:
        out["max_lyapunov_residual"] = float(lyapunov_residuals(problem, C, S_solver).max())
    if ev.gradient is not None:
        Gs = Scaling.for_problem(problem).gradient_to_scaled(ev.gradient)
        out["gradient_norm"] = float(np.linalg.norm(Gs[problem.mask]) / abs(ev.cost))
    else:
        out["gradient_norm"] = float("inf")
    return out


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
    grid=None,
    spec: Spec | None = None,
) -> Result:
    """Verify a solver's answer and wrap it in a :class:`Result`.

    A converged status becomes success only if the independent checks pass;
    otherwise the status becomes ``verification_failed`` and the message says
    which check failed. With ``check_optimality``, a converged answer that
    passes them is checked to second order (:func:`mecc_nlp.curvature.second_order`,
    stored in ``checks["second_order"]``): with negative curvature its status
    becomes ``saddle`` (not success). Then the gain is post-checked over the envelope
    (:func:`mecc_nlp.analysis.postcheck`, on ``grid`` against ``spec``); a
    verified optimum that fails it gets the status ``postcheck_failed``.
    """
    C = np.asarray(C, dtype=float).copy()
    C[~problem.mask] = 0.0
    chk = verify(problem, C, S_solver)
    ev = chk.pop("evaluation")
    problems = []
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
    if S_solver is not None and not chk["max_lyapunov_residual"] <= RESIDUAL_TOL:
        problems.append(f"Lyapunov residual {chk['max_lyapunov_residual']:.2e} exceeds {RESIDUAL_TOL:.0e}")
    if check_optimality and chk["stable"] and not chk["gradient_norm"] <= GRADIENT_TOL:
        problems.append(f"relative gradient norm {chk['gradient_norm']:.2e} exceeds {GRADIENT_TOL:.0e}")
    t = time.perf_counter()
    t_second = None
    if check_optimality and status == "optimal" and not problems:
        from .curvature import second_order

        try:
            sol = second_order(problem, C)
        except ValueError:  # scipy's check found the loops stable, the batched solver not: a rounding tie
            problems.append("a closed loop is on its stability boundary (the reduced cost is infinite there)")
        else:
            chk["second_order"] = sol.to_dict()
            if not sol.ok:
                status = "saddle"
                message = f"{message}; a saddle, not a minimum: {sol.describe()}"
        t_second = time.perf_counter() - t
    success = status in ("optimal", "stabilizing") and not problems
    if status == "optimal" and problems:
        status = "verification_failed"
        message = f"{message}; independent check failed: " + "; ".join(problems)
    elif problems and status != "not_stabilizing":
        message = f"{message} ({'; '.join(problems)})"
    t = time.perf_counter()
    pc = postcheck(problem, C, grid=grid, spec=spec) if np.isfinite(C).all() else None
    if pc is not None and success and not pc.meets_spec:
        success = False
        where = f"{problem.n_points} design points"
        message = f"{message}; {'optimal' if status == 'optimal' else 'stabilizing'} at the {where}, but {pc.verdict()}"
        status = "postcheck_failed"
    timings = dict(timings or {})
    timings["postcheck"] = time.perf_counter() - t
    if t_second is not None:
        timings["second_order"] = t_second
    ec = None
    if problem.envelope is not None and pc is not None and chk["stable"]:
        t = time.perf_counter()
        ec = envelope_cost(problem, C, pc=pc)
        timings["envelope_cost"] = time.perf_counter() - t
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
        nit=int(nit),
        problem=problem,
        timings=timings,
        solver_stats=dict(solver_stats or {}),
        checks=chk,
        start=dict(start or {}),
        multipliers=multipliers,
        postcheck=pc,
        envelope_cost=ec,
    )
