"""Property test (hypothesis, derandomized): over 500 random problems across n, m, m', N,
masks, stable and unstable families, continuous, with a cross weight, and discrete-time,

- no result marked success fails the independent check (scipy Lyapunov solves and
  numpy eigenvalues at the design points, recomputed here from the plant data);
- a result that is not a success is never offered as a design (its status says why);
- the full-space NLP, the reduced method and the gradient method, started from the
  same stabilizing gain, reach the same cost whenever all succeed.

Each example is cheap (n <= 4, N <= 4); the three solvers run on every example where a
start exists. ``derandomize=True`` makes the 500 examples the same on every run.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mecc_nlp import Affine, Plant, PointSet, Problem, design

from .test_random import independent_check

EXAMPLES = 500
# random problems with more outputs than states are warned about (the gain is not unique):
# expected here, and tested in test_problem.py
pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")


@st.composite
def problems(draw, kinds=("continuous", "continuous", "cross", "discrete")):
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 2))
    mp = draw(st.integers(1, 3))
    N = draw(st.integers(1, 4))
    abscissa = draw(st.sampled_from([-1.0, -0.2, 0.3]))
    kind = draw(st.sampled_from(list(kinds)))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    mask = rng.random((m, mp)) < 0.7
    if not mask.any():
        mask[rng.integers(m), rng.integers(mp)] = True
    A0 = rng.standard_normal((n, n))
    A0 -= (np.linalg.eigvals(A0).real.max() - abscissa) * np.eye(n)
    A1 = 0.2 * rng.standard_normal((n, n))
    B0 = rng.standard_normal((n, m))
    B1 = 0.1 * rng.standard_normal((n, m))
    H = rng.standard_normal((mp, n))
    G = rng.standard_normal((n, n))
    Q = G @ G.T / n + 0.1 * np.eye(n)
    F = rng.standard_normal((m, m))
    R = F @ F.T + 0.5 * np.eye(m)
    w = rng.uniform(-1.0, 1.0, (N, 1))
    weights = rng.uniform(0.2, 1.0, N)
    weights /= weights.sum()
    cross, dt = None, None
    if kind == "cross":  # a PSD joint weight [[Q, N], [N', R]] = F F' + 0.1 I
        F = rng.standard_normal((n + m, n + m))
        W = F @ F.T / (n + m) + 0.1 * np.eye(n + m)
        Q, cross, R = W[:n, :n], W[:n, n:], W[n:, n:]
    if kind == "discrete":  # spectral radius exp(abscissa * dt) at w = 0, dt = 0.5
        dt = 0.5
        A0 = A0 * np.exp(abscissa * dt) / np.abs(np.linalg.eigvals(A0)).max()
    plant = Plant(Affine(A0, A1), Affine(B0, B1), H)
    return Problem(plant, Q, R, np.eye(n), PointSet(w, weights), mask=mask, cross=cross, dt=dt)


def check(p: Problem, res) -> None:
    """What success means, recomputed from the plant data (test_random's check), and the post-check."""
    independent_check(p, res)
    assert np.all(res.gain[~p.mask] == 0.0)
    assert res.postcheck is not None and res.postcheck.meets_spec


def _settings(examples: int):
    return settings(
        max_examples=examples,
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# EXAMPLES in three tests (continuous, cross-weighted, discrete-time), each well under the 30 s a test
# may take (one test of 500 took about 30 s, two of 250 up to 24 s with the second-order check)
@_settings(EXAMPLES * 2 // 5)
@pytest.mark.slow
@given(problems(kinds=("continuous",)))
def test_no_unverified_success_and_the_methods_agree(p):
    agree(p)


@_settings(EXAMPLES * 3 // 10)
@pytest.mark.slow
@given(problems(kinds=("cross",)))
def test_no_unverified_success_and_the_methods_agree_with_cross_weights(p):
    agree(p)


@_settings(EXAMPLES * 3 // 10)
@pytest.mark.slow
@given(problems(kinds=("discrete",)))
def test_no_unverified_success_and_the_methods_agree_in_discrete_time(p):
    agree(p)


def agree(p: Problem) -> None:
    """Every success passes the independent check; the three methods from one start agree."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ill-conditioned random points may make scipy warn
        first = design(p, method="reduced")
        if first.start.get("how") == "failed":  # no start: the verdict, and no gain offered
            assert first.status == "not_stabilizing" and first.to_dict()["gain"] is None
            return
        C0 = np.asarray(first.start["gain"])
        results = [first] + [design(p, method=m, start=C0) for m in ("nlp", "gradient")]
    for res in results:
        if res.success:
            check(p, res)
        else:  # a failure says so: never the converged status
            assert res.status != "optimal", res.message
    ok = [r for r in results if r.success]
    if len(ok) == 3:
        costs = np.array([r.fun for r in ok])
        assert np.ptp(costs) <= 1e-9 * costs.max(), {r.method: r.fun for r in ok}
