"""Plant transforms: reductions of one design problem to another, each with an inverse for the gain.

A transform maps a :class:`~mecc_nlp.Problem` to the problem whose static
gain solves the original one, and maps that gain back to the user's object:

===================================================  ===============================  =================
transform                                            the problem it makes             ``gain_back``
===================================================  ===============================  =================
:class:`mecc_nlp.forms.discrete.Sampling`            the zero-order-hold sampling     the gain itself
:class:`mecc_nlp.forms.compensator.CompensatorForm`  the compensator-augmented plant  a ``Compensator``
:class:`mecc_nlp.forms.h2.H2Form`                    the H2 norm as the LQ cost       the gain itself
===================================================  ===============================  =================

Transforms compose (``Sampling(0.05).then(CompensatorForm(1))``, or
``Chain(...)``); sampling and the compensator form commute. A transform
changes only what it transforms: the new problem is
:meth:`Problem.derive <mecc_nlp.Problem.derive>` of the old one, so a field
added to :class:`~mecc_nlp.Problem` is carried through. The plants they make
are batched (:class:`~mecc_nlp.model.plant.PlantModel`): the stacks at a dense
grid cost one evaluation of the underlying plant, never a Python call per
point. (python-control models come in batched too, as per-model stacks:
:func:`mecc_nlp.forms.interop.problem_from_statespace`; their gain needs no inverse.)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

__all__ = ["Chain", "Transform"]  # and, loaded on first use, CompensatorForm, H2Form, Sampling


class Transform(ABC):
    """A problem reduction with an inverse for the gain.

    Subclasses implement :meth:`apply`; :meth:`gain_back` and
    :meth:`gain_forward` default to the identity.
    """

    @abstractmethod
    def apply(self, problem: Any) -> Any:
        """The transformed problem."""

    def __call__(self, problem: Any) -> Any:
        return self.apply(problem)

    def gain_back(self, gain: Any) -> Any:
        """The user's object (a gain, a compensator) from a gain of the transformed problem."""
        return gain

    def gain_forward(self, obj: Any) -> Any:
        """The gain of the transformed problem from the user's object (a start, a given design):
        the inverse of :meth:`gain_back`."""
        return obj

    def then(self, *others: Transform) -> Chain:
        """This transform followed by ``others``."""
        return Chain(self, *others)


class Chain(Transform):
    """Transforms applied in order; the gain is mapped back through them in reverse.

    Parameters
    ----------
    *steps : Transform
    """

    def __init__(self, *steps: Transform):
        flat: list[Transform] = []
        for t in steps:
            if not isinstance(t, Transform):
                raise TypeError(f"a Chain takes Transform objects; got {type(t).__name__}")
            flat.extend(t.steps if isinstance(t, Chain) else (t,))
        self.steps: tuple[Transform, ...] = tuple(flat)

    def apply(self, problem: Any) -> Any:
        for t in self.steps:
            problem = t.apply(problem)
        return problem

    def gain_back(self, gain: Any) -> Any:
        for t in reversed(self.steps):
            gain = t.gain_back(gain)
        return gain

    def gain_forward(self, obj: Any) -> Any:
        for t in self.steps:
            obj = t.gain_forward(obj)
        return obj

    def __repr__(self) -> str:
        return " -> ".join(map(repr, self.steps)) or "Chain()"


def __getattr__(name: str) -> Any:
    # the transforms live next to what they transform (and import this module): loaded on first use
    homes = {"Sampling": "discrete", "CompensatorForm": "compensator", "H2Form": "h2"}
    if name in homes:
        import importlib

        return getattr(importlib.import_module(f".{homes[name]}", __name__.rpartition(".")[0]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
