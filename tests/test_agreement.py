"""The NLP and the paper's gradient method agree, and both reproduce Tables 1 and 3.

Two kinds of reference:

- the paper's printed costs (Table 1, column J(C); Table 3, column J(C)). The
  paper's optimizer was not converged tightly (docs/rpv.md, "Where the
  paper's numbers are not converged"), so converged costs sit up to about 0.4 % below Table 1
  and within about 0.1 % of Table 3: the bands are 0.6 % and 0.3 %.
- converged optima measured with this package (NLP and gradient method agree on
  them to about 1e-9 relative), used as regression values to 1e-6.

Gains are compared relative to the largest gain entry: the RPV's gains span four
orders of magnitude (v in 1/(ft/s) about 0.01, r about 1.5), and the cost is flat
along a ridge in r and delta_a (docs/rpv.md), so an entry-wise relative test would
judge the small entries by a stricter standard than the optimization can meet.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from .helpers import rpv_design

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

# Table 1 (full state feedback), column J(C), by N.
PAPER_TABLE1 = {
    4: 12_987,
    9: 11_970,
    16: 11_592,
    25: 11_411,
    36: 11_298,
    49: 11_223,
    64: 11_165,
    81: 11_122,
    100: 11_089,
}
# Converged optima of Table 1's problems (mecc_nlp NLP; the gradient method agrees to ~1e-9).
MEASURED_TABLE1 = {
    4: 12953.54, 9: 11953.21, 16: 11578.44, 25: 11382.16, 36: 11261.46,
    49: 11179.78, 64: 11120.87, 81: 11076.38, 100: 11041.61,
}  # fmt: skip

# Table 3 (partial state feedback, N = 25), column J(C), by the states fed back.
PAPER_TABLE3 = {
    "p": 20_576, "p,r": 13_320, "p,phi": 14_618, "v,p": 19_344,
    "v,p,r": 11_401, "v,p,phi": 12_832, "p,r,phi": 13_319, "v,p,r,phi": 11_400,
}  # fmt: skip
# Converged optima of Table 3's problems (mecc_nlp NLP and gradient method agree to ~1e-9).
MEASURED_TABLE3 = {
    "p": 20568.97, "p,r": 13312.25, "p,phi": 14624.32, "v,p": 19353.72,
    "v,p,r": 11387.00, "v,p,phi": 12827.00, "p,r,phi": 13310.76, "v,p,r,phi": 11385.75,
}  # fmt: skip

TABLE1_RTOL = 0.006
TABLE3_RTOL = 0.003
# the measured values above are rounded to 0.01: 1e-6 relative is ~0.01 on 11,000
MEASURED_RTOL = 1e-6

COST_RTOL = 1e-9  # NLP vs gradient, reduced vs gradient (issue 15: equal to 1e-9)
GAIN_RTOL = 1e-4  # NLP vs gradient, relative to the largest gain entry

STATES = ("v", "p", "r", "phi", "delta_a")


def _slow_if_large(N):
    return pytest.param(N, marks=pytest.mark.slow) if N >= 64 else N


def _assert_optimal(res):
    assert res.success, res.message
    assert res.status == "optimal", res.message
    assert res.checks["stable"]


def _assert_same_design(a, b):
    assert_allclose(a.fun, b.fun, rtol=COST_RTOL)
    scale = np.abs(a.gain).max()
    assert_allclose(a.gain, b.gain, rtol=GAIN_RTOL, atol=GAIN_RTOL * scale)
    assert_allclose(a.per_point_cost, b.per_point_cost, rtol=1e-5)


# ------------------------------------------------------------ NLP vs gradient


@pytest.mark.parametrize("N", [4, 25])
def test_nlp_and_gradient_agree_full_state(N):
    nlp, grad = rpv_design(N), rpv_design(N, method="gradient")
    _assert_optimal(nlp)
    _assert_optimal(grad)
    assert (nlp.method, grad.method) == ("nlp", "gradient")
    _assert_same_design(nlp, grad)


@pytest.mark.slow
@pytest.mark.parametrize("feedback", list(PAPER_TABLE3))
def test_nlp_and_gradient_agree_table3(feedback):
    nlp, grad = rpv_design(25, feedback), rpv_design(25, feedback, "gradient")
    _assert_optimal(nlp)
    _assert_optimal(grad)
    _assert_same_design(nlp, grad)


@pytest.mark.parametrize("N", [4, 25, 100])
def test_reduced_and_gradient_agree_full_state(N):
    red, grad = rpv_design(N, method="reduced"), rpv_design(N, method="gradient")
    _assert_optimal(red)
    assert red.method == "reduced"
    _assert_same_design(red, grad)
    assert_allclose(red.fun, MEASURED_TABLE1[N], rtol=MEASURED_RTOL)


@pytest.mark.parametrize("feedback", list(PAPER_TABLE3))
def test_reduced_and_gradient_agree_table3(feedback):
    red, grad = rpv_design(25, feedback, "reduced"), rpv_design(25, feedback, "gradient")
    _assert_optimal(red)
    _assert_same_design(red, grad)
    assert_allclose(red.fun, MEASURED_TABLE3[feedback], rtol=MEASURED_RTOL)


# ------------------------------------------------------------ Table 1


@pytest.mark.parametrize("N", [_slow_if_large(N) for N in PAPER_TABLE1])
def test_table1_cost(N):
    res = rpv_design(N)
    _assert_optimal(res)
    assert_allclose(res.fun, PAPER_TABLE1[N], rtol=TABLE1_RTOL)  # Table 1, row N
    assert res.fun <= PAPER_TABLE1[N]  # converged at or below the paper's (docs/rpv.md)
    assert_allclose(res.fun, MEASURED_TABLE1[N], rtol=MEASURED_RTOL)
    # Table 1: every gain on v is negative (the sign lost in extraction, docs/rpv.md)
    assert res.gain[0, 0] < 0
    assert res.problem.n_points == N


@pytest.mark.slow
def test_table1_cost_decreases_with_N():
    # Table 1 discussion: "the cost function decreases monotonically as N increases"
    costs = [rpv_design(N).fun for N in PAPER_TABLE1]
    assert np.all(np.diff(costs) < 0)
    # "only 5% larger [at N = 16] than ... using 100 points" (paper: 11,592 / 11,089 = 1.045)
    assert rpv_design(16).fun / rpv_design(100).fun == pytest.approx(1.045, abs=0.01)


# ------------------------------------------------------------ Table 3


@pytest.mark.parametrize("feedback", list(PAPER_TABLE3))
def test_table3_cost(feedback):
    res = rpv_design(25, feedback)
    _assert_optimal(res)
    assert_allclose(res.fun, PAPER_TABLE3[feedback], rtol=TABLE3_RTOL)  # Table 3, row `feedback`
    assert_allclose(res.fun, MEASURED_TABLE3[feedback], rtol=MEASURED_RTOL)
    fed = set(feedback.split(","))
    for j, s in enumerate(STATES):
        if s not in fed:
            assert res.gain[0, j] == 0.0  # structural zero, exactly
        else:
            assert res.gain[0, j] != 0.0


def test_more_feedback_never_costs_more():
    # At true optima a structure that contains another costs at most as much. The
    # paper's own Table 3 breaks this (v,p,r,phi 11,400 < full-state 11,411), the
    # converged values must not (docs/rpv.md).
    cost = {fb: rpv_design(25, fb).fun for fb in PAPER_TABLE3}
    cost["v,p,r,phi,delta_a"] = rpv_design(25).fun
    for small, big in [
        ("p", "p,r"), ("p", "p,phi"), ("p", "v,p"), ("p,r", "v,p,r"), ("p,r", "p,r,phi"),
        ("p,phi", "v,p,phi"), ("p,phi", "p,r,phi"), ("v,p", "v,p,r"), ("v,p", "v,p,phi"),
        ("v,p,r", "v,p,r,phi"), ("v,p,phi", "v,p,r,phi"), ("p,r,phi", "v,p,r,phi"),
        ("v,p,r,phi", "v,p,r,phi,delta_a"),
    ]:  # fmt: skip
        assert cost[big] <= cost[small] * (1 + 1e-9), (small, big)
    # the paper's conclusion: v, p, r is "virtually indistinguishable" from full state
    assert cost["v,p,r"] / cost["v,p,r,phi,delta_a"] - 1 < 0.001


def test_v_p_design_sits_close_to_the_stability_boundary():
    # docs/rpv.md: the v, p design has spectral abscissa about -0.002 over its 25 points
    res = rpv_design(25, "v,p")
    assert res.spectral_abscissa.max() == pytest.approx(-0.002, abs=0.001)
