"""The full-space NLP as a design method: its settings, Ipopt's statuses in the project's words,
and the plug-in the driver runs (:mod:`mecc_nlp.driver`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from mecc_nlp.errors import OptionError
from mecc_nlp.methods.base import Method, Outcome, StartPoint, register
from mecc_nlp.methods.limits import check_nlp_memory
from mecc_nlp.methods.nlp.continuation import constrained_solve
from mecc_nlp.methods.nlp.graph import SENSITIVITY_EPS
from mecc_nlp.methods.nlp.ipopt_options import check_ipopt_options
from mecc_nlp.methods.nlp.session import Session
from mecc_nlp.model.problem import Problem
from mecc_nlp.spec import DesignSpec, flag_setting, real_setting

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


def ipopt_status(return_status: str) -> str:
    return IPOPT_STATUS.get(return_status, "solver_error")


@dataclass(frozen=True)
class NLPSettings:
    """Settings of the full-space NLP.

    ``ipopt``: Ipopt options laid over :data:`mecc_nlp.methods.nlp.session.IPOPT_DEFAULTS`;
    ``verbose``: print Ipopt's log; ``prox``: the first proximal weight (0: solve the exact
    problem directly from the start, see :data:`mecc_nlp.methods.nlp.session.PROX_MAX_ROUNDS`);
    ``max_memory_mb``: refuse up front above this estimate (default: the memory available,
    :mod:`mecc_nlp.methods.limits`); ``rounds``: when the direct solve fails, the proximal and
    factored rounds take over (``method="auto"`` turns them off and hands over to the reduced
    method instead, :func:`mecc_nlp.driver.design`); ``handover``: a failed direct solve is
    followed by another method (set by ``method="auto"``), so that, as before the rounds, it may
    stop at the first grossly indefinite S_i (:meth:`~mecc_nlp.methods.nlp.graph.NLPGraph.strict_divergence`).
    """

    ipopt: dict | None = None
    verbose: bool = False
    prox: float = 1.0
    max_memory_mb: float | None = None
    rounds: bool = True
    handover: bool = field(default=False, metadata={"internal": True})  # not an option: set by method="auto"

    def __post_init__(self) -> None:
        if self.ipopt is not None and not isinstance(self.ipopt, dict):
            raise OptionError(f"options['ipopt'] must be a dict of Ipopt options; got {type(self.ipopt).__name__}")
        if self.ipopt:  # names, types and values checked against Ipopt's own list before any solve
            object.__setattr__(self, "ipopt", check_ipopt_options(self.ipopt))
        object.__setattr__(self, "verbose", flag_setting("verbose", self.verbose))
        object.__setattr__(self, "rounds", flag_setting("rounds", self.rounds))
        object.__setattr__(self, "handover", flag_setting("handover", self.handover))
        object.__setattr__(self, "prox", real_setting("prox", self.prox, strict=False, what="a proximal weight"))
        if self.max_memory_mb is not None:
            mb = real_setting("max_memory_mb", self.max_memory_mb, what="a memory limit in MB")
            object.__setattr__(self, "max_memory_mb", mb)


class NLPMethod(Method):
    """The full-space NLP: gains and Lyapunov matrices together, solved by Ipopt (this module)."""

    name = "nlp"
    title = "the NLP"
    long_title = "the full-space NLP"
    summary = "the full-space CasADi/Ipopt NLP (gains and S_i as variables); constraints, max and blend"
    Settings = NLPSettings
    objectives = frozenset({"mean", "max", "blend"})
    constraints = True

    def check(self, problem: Problem, spec: DesignSpec, settings: NLPSettings) -> None:
        if problem.discrete and spec.constraints.max_sensitivity is not None:
            raise OptionError(
                "the sensitivity constraint (max_sensitivity) is continuous-time only for now (the discrete-time "
                "bounded-real lemma is not implemented); design without it and check the loop's sensitivity on the "
                "unit circle yourself, or constrain the decay rate (options['decay'])"
            )
        if problem.discrete and spec.constraints.min_damping is not None:
            raise OptionError(
                "damping constraints are continuous-time only for now (the damping sector is not a circle in the "
                "z-plane); for a discrete-time problem check damping after the design (the post-check's spec reads "
                "ln(z) / dt), or constrain the decay rate (options['decay'])"
            )
        # a second graph for the unconstrained solve that precedes a constrained one (the start search
        # needs no NLP graph: its stages are reduced-space solves)
        graphs = 2 if spec.constraints.any else 1
        n = problem.n_states
        alpha, zeta, gamma = spec.constraints.levels
        cert = (n * (n + 1) // 2 if alpha is not None else 0) + (n * n if zeta is not None else 0)
        cert += n * (n + 1) // 2 if gamma is not None else 0
        check_nlp_memory(n, problem.n_free, problem.n_points, settings.max_memory_mb, graphs, cert, plain=spec.plain)

    def solve(self, problem: Problem, start: StartPoint, spec: DesignSpec, settings: NLPSettings) -> Outcome:
        opts = {
            "ipopt": settings.ipopt,
            "verbose": settings.verbose,
            "prox": settings.prox,
            "rounds": settings.rounds,
            "handover": settings.handover,
        }
        levels = spec.constraints.levels
        blend = spec.objective.weight_of_max
        session = Session(problem, opts, levels, blend)
        if all(v is None for v in levels):
            out = session.solve(start.gain, 0.0, prox_start=settings.prox)
        else:
            out = constrained_solve(problem, session, start.gain, opts, levels)
        stats = out.stats
        graph = session.graph(problem.n_points, True, session.region)
        ret = stats.get("return_status", "unknown")
        linear = session.linear_solver(graph)
        log = stats.get("rounds") or []
        fell = sum(1 for r in log if r.get("fallback"))
        if fell:
            linear += f"; MUMPS in {fell} of {len(log)} Ipopt calls, where the block solver failed"
        message = f"Ipopt: {ret}"
        if "best_point" in stats:
            message += f"; the gain reported is {stats['best_point']}"
        message += f" (linear solver: {linear})"
        return Outcome(
            gain=out.gain,
            termination=ipopt_status(ret),
            message=message,
            nit=stats.get("iter_count", 0),
            S=out.S,
            multipliers=out.multipliers,
            stats={
                "return_status": ret,
                "iter_count": stats.get("iter_count"),
                "J_ref": out.J_ref,
                "rounds": stats.get("rounds"),
                "continuation": stats.get("continuation"),
                "unconstrained_cost": stats.get("unconstrained_cost"),
                "unconstrained_levels": stats.get("unconstrained_levels"),
                "path": stats.get("path"),
                **({"sensitivity_eps": SENSITIVITY_EPS} if levels[2] is not None else {}),
                "linear_solver": linear,
                "n_variables": graph.nx,
                "n_constraints": graph.ng,
            },
            timings={"build": session.t_build, "solve": out.elapsed - session.t_build},
        )


register(NLPMethod, auto_rank=0)
