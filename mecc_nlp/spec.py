"""What a design is asked for: objective, constraints, checks and method settings.

A design is described by a :class:`DesignSpec` (small frozen dataclasses, each
validated when built) and carried out by :func:`mecc_nlp.driver.design`. Which
method runs follows from the specification (``method="auto"``: the fastest
registered method that can treat its objective and constraints), never from
which settings are present; settings of one method given to another are an
error naming both.

The dictionary form ``design(problem, options={...})`` of earlier versions is
kept as a thin compatibility path: :func:`spec_from_options` sorts its keys
into the same objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mecc_nlp.analysis.postcheck import Spec
from mecc_nlp.errors import OptionError, shown
from mecc_nlp.model.plant import MAX_ENTRY

OBJECTIVES = ("mean", "max", "blend")

#: The most starts (``options['starts']``) and saddle escapes a design takes: each is a full solve.
MAX_STARTS = 10_000


def whole_setting(name: str, value: Any, low: int = 0, high: int | None = None) -> int:
    """``options[name]`` as a whole number in ``low..high``, or an :class:`OptionError` naming it."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not ok or value < low or (high is not None and value > high):
        limits = f">= {low}" if high is None else f"in {low}..{high:,}"
        raise OptionError(f"options[{name!r}] must be a whole number {limits}; got {shown(value)}")
    return int(value)


def real_setting(name: str, value: Any, low: float = 0.0, *, strict: bool = True, what: str = "a number") -> float:
    """``options[name]`` as a finite real number above ``low`` (at least, if not ``strict``)."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    try:
        x = float(value) if ok else float("nan")
    except OverflowError:
        x = float("nan")
    if not (np.isfinite(x) and (x > low if strict else x >= low)):
        raise OptionError(
            f"options[{name!r}] must be {what}, finite and {'>' if strict else '>='} {low:g}; got {shown(value)}"
        )
    return x


def flag_setting(name: str, value: Any) -> bool:
    """``options[name]`` as True or False (numpy's booleans too), or an :class:`OptionError`."""
    if not isinstance(value, (bool, np.bool_)):
        raise OptionError(f"options[{name!r}] must be True or False; got {shown(value)}")
    return bool(value)


@dataclass(frozen=True)
class Objective:
    """What is minimised over the design points.

    ``"mean"``: the expected cost sum_i p_i J_i (the paper's); ``"max"``: the
    worst point's cost; ``"blend"``: ``(1 - blend) mean + blend max``.
    """

    kind: str = "mean"
    blend: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in OBJECTIVES:
            raise OptionError(f"unknown objective {self.kind!r}; choose one of: {', '.join(OBJECTIVES)}")
        if self.kind == "mean" and self.blend is not None:
            raise OptionError("blend is the weight of the 'blend' objective; give objective='blend' with it")
        if self.kind == "blend":
            lam = self.blend
            if lam is None or isinstance(lam, bool) or not (isinstance(lam, (int, float)) and 0 <= lam <= 1):
                raise OptionError(f"the blend objective needs blend = lambda in [0, 1]; got {lam}")
        if self.kind == "max":
            object.__setattr__(self, "blend", None)

    @property
    def weight_of_max(self) -> float | None:
        """lambda of ``(1 - lambda) mean + lambda max``: None for the mean, 1 for the max."""
        return {"mean": None, "max": 1.0}.get(self.kind, self.blend)

    def value(self, mean: float, worst: float) -> float:
        """The objective from the mean and the worst point's cost: the mean, or ``(1 - lambda) mean + lambda worst``."""
        lam = self.weight_of_max
        return float(mean if lam is None else (1 - lam) * mean + lam * worst)


@dataclass(frozen=True)
class Constraints:
    """Constraints on the closed loop at every design point.

    ``decay``: every eigenvalue has Re <= -decay (1/s); ``min_damping``:
    every oscillatory mode has damping ratio >= min_damping; ``max_sensitivity``:
    the input sensitivity's peak ``||(I + L)^{-1}||_inf <= max_sensitivity`` (the loop
    broken at the plant input, :mod:`mecc_nlp.analysis.sensitivity`; continuous time, more
    than 1 since ``S_u(inf) = I``).
    """

    decay: float | None = None
    min_damping: float | None = None
    max_sensitivity: float | None = None

    def __post_init__(self) -> None:
        a, z = self.decay, self.min_damping
        if a is not None and not (_real(a) and np.isfinite(a) and a > 0):
            raise OptionError(f"decay must be a positive rate (1/s); got {a!r}")
        if a is not None and a > MAX_ENTRY:
            raise OptionError(
                f"decay {a:.3g} (1/s) is beyond what double precision carries through the constraint's products "
                f"(at most {MAX_ENTRY:.0e}); rescale time (a decay rate far beyond the plant's own rates is "
                "rarely meant)"
            )
        if z is not None and not (_real(z) and 0 < z < 1):
            raise OptionError(f"min_damping must be a damping ratio strictly between 0 and 1; got {z!r}")
        g = self.max_sensitivity
        if g is not None and not (_real(g) and np.isfinite(g) and 1 < g <= MAX_ENTRY):
            why = (
                "; the input sensitivity (I + L)^-1 tends to I at high frequency, so its peak is at least 1 and a "
                "bound gamma <= 1 cannot be met (gamma = 2 guarantees gain margins -3.5/+6.0 dB and 29 degrees)"
                if _real(g) and g <= 1
                else ""
            )
            raise OptionError(
                f"max_sensitivity must be a finite number greater than 1 (at most {MAX_ENTRY:.0e}); got {shown(g)}{why}"
            )

    @property
    def any(self) -> bool:
        """Whether any constraint is set (decay, damping or the sensitivity bound)."""
        return self.decay is not None or self.min_damping is not None or self.max_sensitivity is not None

    @property
    def levels(self) -> tuple[float | None, float | None, float | None]:
        """(decay, min_damping, max_sensitivity), None where not constrained."""
        return (
            None if self.decay is None else float(self.decay),
            None if self.min_damping is None else float(self.min_damping),
            None if self.max_sensitivity is None else float(self.max_sensitivity),
        )

    def describe(self) -> str:
        """The constraints given, in words: "decay and damping constraints" (either or both),
        "sensitivity constraints", or "decay, damping and sensitivity constraints"."""
        if self.max_sensitivity is None:
            return "decay and damping constraints"
        if self.decay is None and self.min_damping is None:
            return "sensitivity constraints (max_sensitivity)"
        return "decay, damping and sensitivity constraints"


@dataclass(frozen=True)
class Checks:
    """The envelope post-check: grid points per envelope coordinate (default from a point budget:
    101 x 101 in 2-D, a Sobol set from 4 coordinates, :func:`mecc_nlp.analysis.postcheck.postcheck`) and the
    specification the closed loop must meet on it (default: stable everywhere; with
    constraints, what they impose)."""

    grid: int | tuple[int, ...] | None = None
    spec: Spec | None = None

    def __post_init__(self) -> None:
        g = self.grid
        if g is not None:  # the counts against the envelope's coordinates are checked with the problem
            counts = [g] if np.isscalar(g) else list(g) if isinstance(g, (list, tuple, np.ndarray)) else None
            whole = counts and all(isinstance(k, (int, np.integer)) and not isinstance(k, bool) for k in counts)
            if not whole:  # (at least 2 each: checked with the problem, which knows the coordinates)
                raise OptionError(
                    "the post-check grid takes a whole number of points per envelope coordinate (at least 2), or a "
                    f"list of them (one per coordinate); got {shown(g)}"
                )
        if self.spec is not None and not isinstance(self.spec, Spec):
            raise OptionError(f"the post-check spec must be a mecc_nlp.Spec; got {type(self.spec).__name__}")


@dataclass(frozen=True)
class DesignSpec:
    """Everything a design asks for besides the problem and the start.

    Parameters
    ----------
    objective : Objective
    constraints : Constraints
    checks : Checks
    starts : int
        Solve from the start and from ``starts - 1`` seeded perturbations of it
        (each still stabilizing every design point); the best is kept, and the
        result records how many distinct optima were found. Any method.
    escapes : int
        From a saddle (a stationary point with negative curvature), step along
        the negative curvature and solve again, at most this many times
        (default 3; 0 reports the saddle as it is). The plain problem only.
    settings : dataclass, optional
        The settings of one method (e.g. :class:`mecc_nlp.methods.nlp.NLPSettings`);
        default that method's defaults.
    """

    objective: Objective = field(default_factory=Objective)
    constraints: Constraints = field(default_factory=Constraints)
    checks: Checks = field(default_factory=Checks)
    starts: int = 1
    escapes: int = 3
    settings: Any = None

    def __post_init__(self) -> None:
        s = self.starts
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 1 <= s <= MAX_STARTS:
            raise OptionError(
                f"options['starts'] must be a whole number of starts >= 1; got {shown(s)} "
                f"(at most {MAX_STARTS:,}, each a full solve)"
            )
        e = self.escapes
        if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or not 0 <= e <= MAX_STARTS:
            raise OptionError(
                f"options['escapes'] must be a whole number of saddle escapes >= 0; got {shown(e)} "
                f"(at most {MAX_STARTS:,})"
            )
        object.__setattr__(self, "starts", int(s))
        object.__setattr__(self, "escapes", int(e))
        for name, kind in (("objective", Objective), ("constraints", Constraints), ("checks", Checks)):
            if not isinstance(getattr(self, name), kind):
                raise OptionError(f"DesignSpec.{name} must be a {kind.__name__}; got {type(getattr(self, name))}")

    @property
    def plain(self) -> bool:
        """The paper's problem: the mean objective with no constraints."""
        return self.objective.kind == "mean" and not self.constraints.any

    @property
    def postcheck_spec(self) -> Spec | None:
        """The post-check's specification: the one given, else what the constraints impose."""
        if self.checks.spec is None and self.constraints.any:
            c = self.constraints
            return Spec(min_decay=c.decay, min_damping=c.min_damping, max_sensitivity=c.max_sensitivity)
        return self.checks.spec


def _real(x: object) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def spec_from_options(options: dict | None) -> tuple[DesignSpec, dict]:
    """The dictionary form, sorted: the specification and the remaining (method) settings.

    ``None`` values count as not given, as the command line passes them.
    """
    if options is not None and not isinstance(options, dict):
        raise OptionError(f"options must be a dict; got {type(options).__name__}")
    opts = dict(options or {})
    kind = opts.pop("objective", None) or "mean"
    blend = opts.pop("blend", None)
    constraints = Constraints(opts.pop("decay", None), opts.pop("min_damping", None), opts.pop("max_sensitivity", None))
    checks = Checks(opts.pop("grid", None), opts.pop("spec", None))
    starts = opts.pop("starts", None)
    escapes = opts.pop("escapes", None)
    spec = DesignSpec(
        objective=Objective(kind, blend),
        constraints=constraints,
        checks=checks,
        starts=1 if starts is None else starts,
        escapes=3 if escapes is None else escapes,
    )
    return spec, {k: v for k, v in opts.items() if v is not None}
