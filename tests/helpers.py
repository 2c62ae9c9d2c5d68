"""Helpers shared by the test modules: the RPV problem without its expected warning,
and a memoised design, so each RPV optimum is computed once per test session.

A design of the RPV at N = 25 takes about a second; several modules look at the
same optima (Tables 1 and 3 of the paper). The cached results are shared
objects: tests read them and never modify them.
"""

from __future__ import annotations

import collections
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


#: How many JSON objects the tests checked against the package's JSON Schemas, by kind (the
#: session's summary reports it: tests/conftest.py).
SCHEMA_CHECKED: collections.Counter = collections.Counter()


def strict_json_loads(text: str, kind: str | None = None):
    """json.loads that refuses NaN, Infinity and -Infinity (which strict JSON parsers reject); with
    ``kind`` ("result", "sweep", "convergence") the object is also checked against its JSON Schema."""
    import json

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    obj = json.loads(text, parse_constant=refuse)
    return obj if kind is None else valid(obj, kind)


def valid(obj, kind: str = "result"):
    """``obj`` (parsed JSON, or a Result: its to_dict() through strict JSON), checked against the package's
    JSON Schema of ``kind`` (:func:`mecc_nlp.report.schema.validate`; a list element by element) and counted."""
    import json

    from mecc_nlp.report.schema import validate

    if hasattr(obj, "to_dict"):
        obj = strict_json_loads(json.dumps(obj.to_dict(), allow_nan=False))
    validate(obj, kind)
    SCHEMA_CHECKED[kind] += len(obj) if isinstance(obj, list) else 1
    return obj


def cli_json(text: str, kind: str = "result"):
    """What a command printed with --json: strict JSON, checked against its schema (a design or check: "result")."""
    return strict_json_loads(text, kind)
