"""Helpers shared by the test modules: the RPV problem without its expected warning,
and a memoised design, so each RPV optimum is computed once per test session.

A design of the RPV at N = 25 takes about a second; several modules look at the
same optima (Tables 1 and 3 of the paper). The cached results are shared
objects: tests read them and never modify them.
"""

from __future__ import annotations

import functools
import warnings

from mecc_nlp import MeccWarning, available_methods, design
from mecc_nlp.scenarios import rpv_lateral

#: Every registered method, from the registry (tests that run "every method" take this list).
METHODS = tuple(available_methods())


def rpv_problem(points=25, feedback=None, **kw):
    """The RPV problem with Q as printed, without the (expected) indefinite-Q warning.

    The warning itself is tested once, in test_problem.py.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        return rpv_lateral.problem(points=points, feedback=feedback, **kw)


def rpv_design(points: int = 25, feedback: str | None = None, method: str = "nlp"):
    """A default design of the RPV on the paper's N-point grid (cached)."""
    return _cached_design(int(points), feedback, method)  # one cache key however it is called


@functools.cache
def _cached_design(points: int, feedback: str | None, method: str):
    return design(rpv_problem(points, feedback), method=method)
