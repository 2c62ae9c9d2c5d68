"""The one result type every method's design returns, its status vocabulary, and how its
``success`` and ``status`` follow from the method's termination and the checks' verdict.

A result is marked ``success`` only when the method reported convergence *and*
the independent checks with scipy and numpy (no CasADi) confirm it: the gain
stabilizes every design point, the solver's Lyapunov matrices satisfy eq. (7)
to a small relative residual, the gradient (13) vanishes on the free gain
entries to a small relative size, the reduced Hessian has no negative
curvature, and the envelope post-check passes. The checks themselves are in
:mod:`mecc_nlp.analysis.verify` (:func:`derive_status` here combines them).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mecc_nlp.analysis.postcheck import EnvelopeCost, PostCheck
from mecc_nlp.model.problem import Problem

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
    "minimum (the driver first tries to step along it, mecc_nlp.analysis.curvature.escape_saddle)",
    "postcheck_failed": "optimal and verified at the design points, but the closed loop fails the "
    "specification somewhere on the dense envelope grid",
    "stabilizing": "a baseline gain that stabilizes every design point (not an optimization result)",
    "not_stabilizing": "the gain does not stabilize every design point",
}


@dataclass(frozen=True)
class Termination:
    """What the method said: its status (a word of :data:`STATUSES`, the method's own mapping of its
    solver's status), its message in the solver's terms, and its iterations."""

    status: str
    message: str
    nit: int = 0

    def to_dict(self) -> dict:
        return {"status": self.status, "message": self.message, "iterations": int(self.nit)}


@dataclass(frozen=True)
class Verdict:
    """What the independent checks said of the gain (scipy and numpy only, no solver).

    ``word``: ``"passed"``; ``"unstable"`` (a design point is not stable);
    ``"first_order"`` (a Lyapunov residual or the gradient (13) too large);
    ``"saddle"`` (the reduced Hessian has negative curvature);
    ``"postcheck_failed"`` (the dense envelope grid fails the specification).
    ``problems`` says each failure in words; ``checked`` lists what was checked.
    """

    word: str
    problems: tuple[str, ...] = ()
    checked: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return self.word == "passed"

    def to_dict(self) -> dict:
        return {"word": self.word, "problems": list(self.problems), "checked": list(self.checked)}


def derive_status(termination: Termination, verdict: Verdict) -> tuple[bool, str]:
    """``(success, status)`` from the method's termination and the checks' verdict.

    Success needs both: a method that converged (``optimal``) or a baseline gain
    (``stabilizing``), and checks that passed. A converged answer the checks
    reject becomes ``verification_failed`` (unstable, residual or gradient),
    ``saddle`` or ``postcheck_failed``; a baseline gain that does not stabilize
    becomes ``not_stabilizing``. Any other termination is kept as it is.
    """
    t = termination.status
    if t not in ("optimal", "stabilizing"):
        return False, t
    if verdict.passed:
        return True, t
    if verdict.word == "unstable" and t == "stabilizing":
        return False, "not_stabilizing"
    if verdict.word in ("unstable", "first_order"):
        return False, "verification_failed"
    return False, verdict.word


def _readonly(a):
    if a is None:
        return None
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Result:
    """A design (or baseline) gain with its costs, checks and solver record.

    Shaped like scipy's ``OptimizeResult`` (``success``, ``status``,
    ``message``, ``fun``, ``nit``) plus the domain fields. The gain is in the
    problem's physical units, rows the inputs and columns the outputs, with
    structural zeros exactly 0. Frozen, arrays read-only: a study that changes
    a result builds a new one (``dataclasses.replace``).

    ``termination`` (what the method said) and ``verdict`` (what the
    independent checks said) are kept apart; ``success`` and ``status`` are
    derived from both (:func:`derive_status`).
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
    termination: Termination = field(repr=False)
    verdict: Verdict = field(repr=False)
    timings: dict = field(default_factory=dict)
    solver_stats: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)
    start: dict = field(default_factory=dict)
    multipliers: np.ndarray | None = field(default=None, repr=False)
    postcheck: PostCheck | None = field(default=None, repr=False)
    refinement: list | None = field(default=None, repr=False)
    objective: dict = field(default_factory=lambda: {"kind": "mean"}, repr=False)
    envelope_cost: EnvelopeCost | None = field(default=None, repr=False)
    #: The dynamic compensator of an augmented problem (:mod:`mecc_nlp.forms.compensator`), else None.
    compensator: Any = field(default=None, repr=False)
    #: Why ``method`` ran, when ``method="auto"`` chose it (:func:`mecc_nlp.driver.auto_choice`); "" when named.
    choice: str = ""

    def __post_init__(self) -> None:
        for name in ("gain", "per_point_cost", "S", "eigenvalues", "multipliers"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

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
        :func:`mecc_nlp.forms.interop.closed_loops`.
        """
        from mecc_nlp.forms.interop import closed_loops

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

        def plain(v):
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [plain(x) for x in v]
            if isinstance(v, (float, np.floating)):
                return num(v)
            if isinstance(v, np.integer):
                return int(v)
            if isinstance(v, np.bool_):
                return bool(v)
            return v

        gain = [[float(v) for v in row] for row in self.gain]
        out = {
            "success": bool(self.success),
            "status": self.status,
            "message": self.message,
            "method": self.method,
            "choice": self.choice,
            "termination": self.termination.to_dict(),
            "verdict": self.verdict.to_dict(),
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
            "checks": plain(self.checks),
            "start": plain(self.start),
            "postcheck": None if self.postcheck is None else self.postcheck.to_dict(),
            "envelope_cost": None if self.envelope_cost is None else num(self.envelope_cost.value),
            "envelope_cost_error": None if self.envelope_cost is None else num(self.envelope_cost.error),
            "refinement": self.refinement,
            "objective": plain(self.objective),
            "problem": p.describe(),
            "timings": {k: float(v) for k, v in self.timings.items()},
        }
        if self.compensator is not None:
            out["compensator"] = self.compensator.to_dict()
        return out

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)

    def counting(self, earlier: Result) -> Result:
        """This result with the iterations and timings of an ``earlier`` solve added: a study that
        solves again (a restart, an escape from a saddle) reports the effort of every solve."""
        timings = dict(self.timings)
        for k, v in earlier.timings.items():
            timings[k] = timings.get(k, 0.0) + v
        return dataclasses.replace(self, nit=self.nit + earlier.nit, timings=timings)
