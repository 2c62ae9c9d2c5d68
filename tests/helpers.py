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


def random_plant_problem(n: int, m: int = 2, points: int = 4, seed: int = 0):
    """A seeded random full-state family of n states (stable at w = 0), on a square grid of points."""
    import numpy as np

    from mecc_nlp import Affine, Plant, PointSet, Problem, uniform_grid

    rng = np.random.default_rng(seed + 1000 * n)
    A0 = rng.standard_normal((n, n)) / np.sqrt(n)
    A0 -= (np.linalg.eigvals(A0).real.max() + 0.3) * np.eye(n)
    A1 = 0.3 * rng.standard_normal((n, n)) / np.sqrt(n)
    side = int(round(points**0.5))
    pts = PointSet(uniform_grid([(-1.0, 1.0), (-1.0, 1.0)], [side, side]))
    return Problem(Plant(Affine(A0, A1, 0 * A1), rng.standard_normal((n, m))), np.eye(n), np.eye(m), np.eye(n), pts)


def rpv_design(points: int = 25, feedback: str | None = None, method: str = "nlp"):
    """A default design of the RPV on the paper's N-point grid (cached)."""
    return _cached_design(int(points), feedback, method)  # one cache key however it is called


@functools.cache
def _cached_design(points: int, feedback: str | None, method: str):
    return design(rpv_problem(points, feedback), method=method)


def strict_json_loads(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity (which strict JSON parsers reject)."""
    import json

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)
