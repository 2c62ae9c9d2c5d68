"""What a design method is: the plug-in interface of the driver, and the registry.

A method is a subclass of :class:`Method`. It receives the problem, a start
gain that stabilizes every design point (:class:`StartPoint`), the
specification and its typed settings, and returns an :class:`Outcome`: the
gain, the solver's own account of how it ended (a status word of
:data:`mecc_nlp.result.STATUSES` and a message), iterations, and, where it has
them, the Lyapunov matrices and multipliers for the verification to check. It
does not verify, post-check or build results: :func:`mecc_nlp.design` does
that, once, for every method.

:func:`register` makes a method available to :func:`mecc_nlp.design` and to
the command line; the built-in methods register themselves in
:mod:`mecc_nlp.methods.nlp.method`, :mod:`mecc_nlp.methods.reduced` and :mod:`mecc_nlp.methods.gradient`.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from mecc_nlp.errors import OptionError
from mecc_nlp.model.problem import Problem
from mecc_nlp.spec import DesignSpec


@dataclass(frozen=True)
class StartPoint:
    """The start a method receives: a gain stabilizing every design point, and how it was found."""

    gain: np.ndarray
    info: dict
    given: bool  # by the user (a method may refine a found start further, e.g. on a subset)


@dataclass(frozen=True)
class Outcome:
    """What a method returns: its answer and its own account of how it ended.

    ``termination`` is one of the project's status words (:data:`mecc_nlp.result.STATUSES`),
    the method's mapping of its solver's own status; ``message`` says it in the
    solver's terms. ``S`` and ``multipliers`` (the Lyapunov matrices of eq. (7)
    and (14), physical units) are given by methods that carry them as variables,
    so that the verification checks them too.
    """

    gain: np.ndarray
    termination: str
    message: str
    nit: int
    S: np.ndarray | None = None
    multipliers: np.ndarray | None = None
    stats: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    #: Additions to the start's record (for example a pre-solve on a subset of the points).
    start_record: dict = field(default_factory=dict)


class Method(ABC):
    """Base class of a design method (a plug-in of :func:`design`).

    Subclasses set the class attributes and implement :meth:`solve`; they may
    refuse a problem up front in :meth:`check` (too large, a feature they lack).
    """

    #: The name users pass as ``method=``.
    name: ClassVar[str] = ""
    #: How messages name it ("the reduced method"), and at length where one is recommended.
    title: ClassVar[str] = ""
    long_title: ClassVar[str] = ""
    #: One line for listings (the command line's help).
    summary: ClassVar[str] = ""
    #: The settings dataclass (frozen, with defaults).
    Settings: ClassVar[type] = type(None)
    #: Objectives it can minimise, and whether it takes decay/damping constraints.
    objectives: ClassVar[frozenset] = frozenset({"mean"})
    constraints: ClassVar[bool] = False

    def check(self, problem: Problem, spec: DesignSpec, settings: Any) -> None:
        """Refuse what this method cannot do for this problem, before any work (default: nothing)."""
        return None

    @abstractmethod
    def solve(self, problem: Problem, start: StartPoint, spec: DesignSpec, settings: Any) -> Outcome:
        """Minimise from ``start.gain`` (stabilizing every design point) and say how it ended."""

    def supports(self, spec: DesignSpec) -> bool:
        """Whether this method can solve ``spec``: its objective, and its constraints if any are set."""
        return spec.objective.kind in self.objectives and (self.constraints or not spec.constraints.any)


#: The registered methods, by name, and the rank of those ``method="auto"`` may run.
REGISTRY: dict[str, Method] = {}
AUTO_RANK: dict[str, float] = {}


def register(method: Method | type, *, auto_rank: float | None = None, replace: bool = False) -> Method:
    """Make a method available to :func:`design` and the command line.

    ``auto_rank``: a candidate of ``method="auto"``, which runs the candidate of
    lowest rank that can treat the specification (the built-in ranks: the
    reduced method 0, the NLP 10). Default: not a candidate.
    """
    cls = method if isinstance(method, type) else type(method)
    name = getattr(cls, "name", None)
    if not issubclass(cls, Method) or not name or not isinstance(name, str):
        raise OptionError("a method must be a mecc_nlp.Method with a non-empty name")
    if name == "auto" or (name in REGISTRY and not replace):
        raise OptionError(f"a method named {name!r} is already registered (pass replace=True to replace it)")
    if not (dataclasses.is_dataclass(cls.Settings) and isinstance(cls.Settings, type)):
        raise OptionError(f"the method {name!r} needs a Settings dataclass (it may have no fields)")
    if cls.__abstractmethods__:
        raise OptionError(f"the method {name!r} does not implement {', '.join(sorted(cls.__abstractmethods__))}")
    m = method() if isinstance(method, type) else method
    REGISTRY[m.name] = m
    AUTO_RANK.pop(m.name, None)
    if auto_rank is not None:
        AUTO_RANK[m.name] = float(auto_rank)
    return m


def unregister(name: str) -> None:
    """Remove a registered method (a test's toy method, for example)."""
    REGISTRY.pop(name, None)
    AUTO_RANK.pop(name, None)
