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
from numpy.typing import ArrayLike

from mecc_nlp.analysis.postcheck import EnvelopeCost, PostCheck
from mecc_nlp.model.problem import Problem
from mecc_nlp.report.schema import SCHEMA_VERSION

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
        """The status, the message and the iteration count as a dict."""
        return {"status": self.status, "message": self.message, "iterations": int(self.nit)}


@dataclass(frozen=True)
class Verdict:
    """What the independent checks said of the gain (scipy and numpy only, no solver).

    ``word``: ``"passed"``; ``"unstable"`` (a design point is not stable);
    ``"first_order"`` (a Lyapunov residual or the gradient (13) too large);
    ``"saddle"`` (the reduced Hessian has negative curvature); ``"constraint"`` (a design point
    exceeds a constraint the independent check recomputes: the sensitivity bound);
    ``"postcheck_failed"`` (the dense envelope grid fails the specification).
    ``problems`` says each failure in words; ``checked`` lists what was checked.
    """

    word: str
    problems: tuple[str, ...] = ()
    checked: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        """Whether the checks passed."""
        return self.word == "passed"

    def to_dict(self) -> dict:
        """The verdict word, its problems and what was checked, as a dict."""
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
    if verdict.word in ("unstable", "first_order", "constraint"):
        return False, "verification_failed"
    return False, verdict.word


def strict_json(v: Any, path: str = "", non_finite: dict | None = None) -> Any:
    """``v`` with numpy values made plain and every NaN or infinity replaced by None (strict JSON),
    each recorded as ``non_finite[path] = "inf" | "-inf" | "nan"``; objects JSON cannot hold
    (a callable in a problem's info, say) become their ``str``."""
    if isinstance(v, dict):
        return {str(k): strict_json(x, f"{path}.{k}" if path else str(k), non_finite) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [strict_json(x, f"{path}[{i}]", non_finite) for i, x in enumerate(v)]
    if isinstance(v, np.ndarray):
        return strict_json(v.tolist(), path, non_finite)
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if np.isfinite(x):
            return x
        if non_finite is not None:
            non_finite[path] = "nan" if np.isnan(x) else ("inf" if x > 0 else "-inf")
        return None
    if v is None or isinstance(v, str):
        return v
    if hasattr(v, "to_dict"):
        return strict_json(v.to_dict(), path, non_finite)
    return str(v)


def _readonly(a: Any) -> np.ndarray | None:
    if a is None:
        return None
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Result:
    """A design (or baseline) gain with its costs, checks and solver record.

    One vocabulary in Python and in JSON (:meth:`to_dict`): ``cost`` (the
    expected cost J) and ``iterations`` are the names; ``fun`` and ``nit``
    are the same values under scipy's ``OptimizeResult`` names (aliases, kept
    for scipy familiarity: ``success``, ``status``, ``message``, ``fun``,
    ``nit``). The gain is in the problem's physical units, rows the inputs
    and columns the outputs, with structural zeros exactly 0. Frozen, arrays
    read-only: a study that changes a result builds a new one
    (``dataclasses.replace``).

    ``gain`` is None when the status is ``not_stabilizing`` (no gain on the
    structure stabilizes every design point, or a given gain does not):
    ``best_gain`` then holds the gain judged (the best the start search
    reached, or the gain given), never offered as a design; it is None
    otherwise. ``cost`` is then infinite (null in JSON, with ``cost_note``).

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
    #: The scheduled gain C(sigma) of a scheduled problem (:mod:`mecc_nlp.forms.schedule`), else None.
    schedule: Any = field(default=None, repr=False)
    #: The constant-gain design a scheduled one started from (its Result), else None.
    constant: Any = field(default=None, repr=False)
    #: Why ``method`` ran, when ``method="auto"`` chose it (:func:`mecc_nlp.driver.auto_choice`); "" when named.
    choice: str = ""
    #: The gain judged when it does not stabilize every design point (status ``not_stabilizing``;
    #: ``gain`` is then None); None otherwise.
    best_gain: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.status == "not_stabilizing" and self.gain is not None:  # never offered as a design
            if self.best_gain is None:
                object.__setattr__(self, "best_gain", self.gain)
            object.__setattr__(self, "gain", None)
        for name in ("gain", "best_gain", "per_point_cost", "S", "eigenvalues", "multipliers"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    @property
    def cost(self) -> float:
        """The expected cost J = sum_i p_i Tr(S_i X0) of the gain (inf when it does not stabilize);
        ``fun`` is its scipy name."""
        return self.fun

    @property
    def schema_version(self) -> str:
        """The version of the JSON schema :meth:`to_dict` follows (:data:`mecc_nlp.report.schema.SCHEMA_VERSION`;
        the schema: :func:`mecc_nlp.report.schema.schema`)."""
        return SCHEMA_VERSION

    @property
    def iterations(self) -> int:
        """The method's iterations (every solve's, summed); ``nit`` is its scipy name."""
        return self.nit

    @property
    def gain_rows(self) -> list[str]:
        """The gain's rows: the problem's input names (the JSON's ``gain_rows``)."""
        return list(self.problem.input_names)

    @property
    def gain_columns(self) -> list[str]:
        """The gain's columns: the problem's output names (the JSON's ``gain_columns``)."""
        return list(self.problem.output_names)

    @property
    def points(self) -> list[dict]:
        """The design points in their coordinates, one dict each (the JSON's ``points``)."""
        pts = self.problem.points
        return [{name: float(v) for name, v in zip(pts.coord_names, pts.coords[i])} for i in range(len(pts))]

    @property
    def weights(self) -> np.ndarray:
        """The design points' weights (the JSON's ``weights``)."""
        return self.problem.weights

    @property
    def envelope_cost_error(self) -> float | None:
        """The envelope cost's error estimate (the JSON's ``envelope_cost_error``), None without one."""
        return None if self.envelope_cost is None else self.envelope_cost.error

    @property
    def judged_gain(self) -> np.ndarray:
        """The gain the checks judged: ``gain``, or ``best_gain`` when none stabilizes."""
        return self.gain if self.gain is not None else self.best_gain

    @property
    def spectral_abscissa(self) -> np.ndarray:
        """Largest real part of the closed-loop eigenvalues at each design point (discrete time:
        of their continuous equivalents ln(z) / dt)."""
        return self.problem.s_plane(self.eigenvalues).real.max(axis=1)

    def __repr__(self) -> str:
        return (
            f"Result(success={self.success}, cost={self.fun:.6g}, status={self.status!r}, "
            f"message={self.message!r}, method={self.method!r}, iterations={self.nit})"
        )

    def closed_loops(self, *, w: ArrayLike | None = None, at: Any = None) -> list:
        """This gain's closed loops as ``control.StateSpace`` (python-control extra).

        At parameter vectors ``w``, envelope points ``at`` (physical
        coordinates), or by default the design points; see
        :func:`mecc_nlp.forms.interop.closed_loops`.
        """
        from mecc_nlp.forms.interop import closed_loops

        return closed_loops(self.problem, self.judged_gain, w=w, at=at)

    def gain_table(self) -> dict:
        """The gain as ``{input: {output: value}}`` (``best_gain`` when none stabilizes)."""
        p = self.problem
        C = self.judged_gain
        return {u: {y: float(C[i, j]) for j, y in enumerate(p.output_names)} for i, u in enumerate(p.input_names)}

    def to_dict(self) -> dict:
        """A strict-JSON dictionary (``json.dumps(..., allow_nan=False)`` accepts it); timings are
        kept in their own field.

        It follows the JSON Schema of :func:`mecc_nlp.report.schema.schema` (``"result"``), whose version
        is its ``schema_version``. The keys are the attributes' names (``cost``, ``iterations``, ``gain``,
        ``best_gain``, ...).
        No value is NaN or infinite: an infinite cost is ``null`` with ``cost_note`` saying why, an
        infinite per-point cost ``null`` (the closed loop is unstable there, ``per_point_cost_note``),
        and any other non-finite number deeper down is ``null`` with its path and value listed in
        ``non_finite`` (e.g. ``{"checks.gradient_norm": "inf"}``).
        """
        p = self.problem
        gain = None if self.gain is None else [[float(v) for v in row] for row in self.gain]
        best = None if self.best_gain is None else [[float(v) for v in row] for row in self.best_gain]
        cost = float(self.fun)
        per = [float(v) for v in self.per_point_cost]
        out: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,  # mecc_nlp/schemas/result.schema.json
            "success": bool(self.success),
            "status": self.status,
            "message": self.message,
            "method": self.method,
            "choice": self.choice,
            "termination": self.termination.to_dict(),
            "verdict": self.verdict.to_dict(),
            "cost": cost if np.isfinite(cost) else None,
            # no gain is offered as a design when none stabilizes the points
            "gain": gain,
            "best_gain": best,
            "gain_rows": self.gain_rows,
            "gain_columns": self.gain_columns,
            "per_point_cost": [v if np.isfinite(v) else None for v in per],
            "points": self.points,
            "weights": [float(v) for v in self.weights],
            "eigenvalues": [[[float(z.real), float(z.imag)] for z in row] for row in self.eigenvalues],
            "iterations": int(self.nit),
            "checks": self.checks,
            "start": self.start,
            "postcheck": None if self.postcheck is None else self.postcheck.to_dict(),
            "envelope_cost": None if self.envelope_cost is None else self.envelope_cost.value,
            "envelope_cost_error": self.envelope_cost_error,
            "refinement": self.refinement,
            "objective": self.objective,
            "problem": p.describe(),
            "timings": {k: float(v) for k, v in self.timings.items()},
        }
        if not np.isfinite(cost):
            out["cost_note"] = (
                "no stabilizing gain: the cost is infinite"
                if self.status == "not_stabilizing"
                else "the gain does not stabilize every design point: the cost is infinite"
            )
        if not all(np.isfinite(per)):
            out["per_point_cost_note"] = "null where the closed loop is unstable (an infinite cost)"
        if self.envelope_cost is not None and not np.isfinite(self.envelope_cost.value):
            out["envelope_cost_note"] = self.envelope_cost.note
        if self.compensator is not None:
            out["compensator"] = self.compensator.to_dict()
        if self.schedule is not None:
            out["schedule"] = self.schedule.to_dict()
            if self.constant is not None:
                out["schedule"]["constant_design"] = {
                    "cost": self.constant.fun,
                    "envelope_cost": None if self.constant.envelope_cost is None else self.constant.envelope_cost.value,
                    "gain": None if self.constant.gain is None else np.asarray(self.constant.gain).tolist(),
                }
        non_finite: dict = {}
        out = strict_json(out, "", non_finite)
        if non_finite:
            out["non_finite"] = non_finite
        return out

    def to_json(self, **kw: Any) -> str:
        """The result as a JSON string (:meth:`to_dict`; keyword arguments go to ``json.dumps``)."""
        return json.dumps(self.to_dict(), **kw)

    def counting(self, earlier: Result) -> Result:
        """This result with the iterations and timings of an ``earlier`` solve added: a study that
        solves again (a restart, an escape from a saddle) reports the effort of every solve."""
        timings = dict(self.timings)
        for k, v in earlier.timings.items():
            timings[k] = timings.get(k, 0.0) + v
        return dataclasses.replace(self, nit=self.nit + earlier.nit, timings=timings)
