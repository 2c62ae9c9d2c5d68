"""The RPV lateral autopilot scenario: parameters, plant, and the nominal LQR of the paper.

Reference values are the paper's (seed paper, "Minimum Expected Cost Control of a
Remotely Piloted Vehicle"): Table 1, last row (the LQR gain) and Table 2, the
linear-quadratic regulator column. The text extraction lost the minus signs; they
are restored as in docs/rpv.md ("Reading the printed tables").
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import linear_sum_assignment

from mecc_nlp.lq.cost import closed_loop_eigenvalues
from mecc_nlp.scenarios import rpv_lateral
from mecc_nlp.studies.baseline import lqr_gain, nominal_lqr

from .helpers import rpv_design, rpv_problem

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

ATMOSPHERES = ("exponential", "isa")

# Table 1, row "LQR": gains on v, p, r, phi, delta_a (signs restored per docs/rpv.md).
PAPER_LQR_GAIN = np.array([-0.0045, -0.0678, 1.333, 0.00952, 0.0638])

# Table 2, "Linear-quadratic regulator" column: closed-loop eigenvalues at the
# nominal point and the four envelope corners, (airspeed kt, altitude ft).
PAPER_TABLE2_LQR = {
    (400.0, 25_000.0): [-20.15, -3.38, -0.523 + 3.74j, -0.523 - 3.74j, -0.517],
    (290.0, 20_000.0): [-20.58, -2.91, -0.313 + 3.22j, -0.313 - 3.22j, -0.435],
    (290.0, 36_000.0): [-20.88, -1.52, 0.012 + 1.86j, 0.012 - 1.86j, -0.781],
    (425.0, 20_000.0): [-19.75, -4.40, -0.75 + 4.77j, -0.75 - 4.77j, -0.429],
    (425.0, 36_000.0): [-20.41, -2.19, -0.29 + 2.65j, -0.29 - 2.65j, -0.850],
}

# Largest distance allowed between a computed eigenvalue and the printed one (each
# of real and imaginary part). Table 2 prints 2-3 significant digits, and the
# printed LQR gain itself differs from ours by up to 1.9% (see below). Measured
# with the exponential atmosphere: the largest deviation is 0.016, on the
# imaginary part of the oscillatory pair at 425 kt / 20,000 ft (4.786 vs 4.77);
# all others are below 0.013. So "agrees to about two digits" means atol 0.02.
TABLE2_ATOL = 0.02


def _lqr_at_conditions(atmosphere="exponential"):
    pts = rpv_lateral.explicit_points(rpv_lateral.FLIGHT_CONDITIONS, atmosphere=atmosphere)
    p = rpv_problem(points=pts, atmosphere=atmosphere)
    return p, nominal_lqr(p)


def _match(computed, printed):
    """Pair each printed eigenvalue with a distinct computed one, closest first."""
    computed, printed = np.asarray(computed), np.asarray(printed)
    cost = np.abs(printed[:, None] - computed[None, :])
    rows, cols = linear_sum_assignment(cost)
    return computed[cols[np.argsort(rows)]]


# ------------------------------------------------------------------ parameters


@pytest.mark.parametrize("atmosphere", ATMOSPHERES)
def test_omega_is_zero_at_the_nominal_point(atmosphere):
    # eqs. (21)-(22): w is the relative change of rho V and rho V^2 from 400 kt, 25,000 ft
    assert_allclose(rpv_lateral.omega(400.0, 25_000.0, atmosphere), [0.0, 0.0], atol=1e-15)
    assert_allclose(rpv_lateral.nominal_w(atmosphere), [0.0, 0.0], atol=1e-15)


def test_omega_in_the_exponential_atmosphere():
    # rho ~ exp(-h / 29,000 ft) (docs/rpv.md, "Atmosphere"), computed here by hand
    V, h = 290.0, 36_000.0
    rho = np.exp(-(h - 25_000.0) / 29_000.0)
    assert_allclose(rpv_lateral.omega(V, h), [rho * V / 400 - 1, rho * V**2 / 400**2 - 1], rtol=1e-14)


def test_isa_is_denser_than_exponential_at_36000_ft():
    # the two atmospheres agree at the nominal altitude and differ at the corners
    wi = rpv_lateral.omega(290.0, 36_000.0, "isa")
    we = rpv_lateral.omega(290.0, 36_000.0, "exponential")
    assert np.all(wi < we)  # less dense in the isothermal layer: smaller rho V
    assert np.all(np.abs(wi - we) < 0.05)


def test_plant_matrices_follow_eqs_17_to_20():
    p = rpv_problem(points=rpv_lateral.explicit_points([[400.0, 25_000.0], [290.0, 36_000.0]]))
    A_nom, A_hi = p.A
    assert_allclose(A_nom, rpv_lateral.A0, atol=1e-14)  # w = 0 at the nominal point
    assert A_nom[0, 2] == pytest.approx(-672.8)  # eq. (17), spot check
    w1, w2 = p.points.w[1]
    # aerodynamic block scales with rho V (eq. 18), aileron effectiveness with rho V^2 (eq. 19)
    assert_allclose(A_hi[:3, :3], (1 + w1) * rpv_lateral.A0[:3, :3], rtol=1e-14)
    assert_allclose(A_hi[1:3, 4], (1 + w2) * rpv_lateral.A0[1:3, 4], rtol=1e-14)
    assert_allclose(A_hi[3:, :], rpv_lateral.A0[3:, :], rtol=0)
    assert_allclose(p.B[1], [[0], [0], [0], [0], [20.0]])
    assert p.state_names == ("v", "p", "r", "phi", "delta_a")


def test_grid_has_corners_and_equal_weights():
    p = rpv_problem(points=25)
    c = p.points.coords
    assert c.shape == (25, 2)
    for corner in [(290, 20_000), (290, 36_000), (425, 20_000), (425, 36_000)]:
        assert np.any(np.all(np.isclose(c, corner), axis=1)), corner
    assert_allclose(p.weights, np.full(25, 1 / 25))
    assert p.points.label(4) == "290 kt, 36,000 ft"


def test_open_loop_is_unstable_somewhere():
    # docs/rpv.md: the largest open-loop real part over the envelope is about +0.09
    p = rpv_problem(points=25)
    assert np.linalg.eigvals(p.A).real.max() == pytest.approx(0.09, abs=0.01)


# ------------------------------------------------------------------ nominal LQR


def test_nominal_lqr_gain_matches_table1():
    # Table 1, row LQR. Measured relative differences: v +0.4%, p +0.4%, r +0.3%,
    # phi -1.9%, delta_a +0.2%; phi is printed to 3 digits (.00952) and is the
    # smallest entry, so the 2% band is tight there but honest.
    p = rpv_problem(points=1)
    res = nominal_lqr(p)
    assert_allclose(res.gain[0], PAPER_LQR_GAIN, rtol=0.02)
    assert res.method == "lqr"
    # it is scipy's Riccati gain at w = 0, computed independently
    A, B, _ = p.plant.at([0.0, 0.0])
    assert_allclose(res.gain, lqr_gain(A, B, p.Q, p.R), rtol=1e-12)


@pytest.mark.parametrize("atmosphere", ATMOSPHERES)
def test_nominal_lqr_stable_at_nominal_unstable_at_low_speed_high_altitude(atmosphere):
    pts = rpv_lateral.explicit_points([[400.0, 25_000.0], [290.0, 36_000.0]], atmosphere=atmosphere)
    p = rpv_problem(points=pts, atmosphere=atmosphere)
    res = nominal_lqr(p)
    absc = res.spectral_abscissa
    assert absc[0] < -0.5  # nominal: -0.517 (Table 2)
    assert absc[1] > 0  # 290 kt, 36,000 ft: the paper's point
    assert not res.success and res.status == "not_stabilizing"
    assert res.fun == np.inf
    assert "290 kt, 36,000 ft" in res.message


def test_unstable_pair_depends_on_the_atmosphere():
    # docs/rpv.md: exponential atmosphere gives real part close to the printed +0.012;
    # the 1976 standard atmosphere moves it to about +0.026.
    absc = {}
    for atm in ATMOSPHERES:
        pts = rpv_lateral.explicit_points([[290.0, 36_000.0]], atmosphere=atm)
        absc[atm] = nominal_lqr(rpv_problem(points=pts, atmosphere=atm)).spectral_abscissa[0]
    assert absc["exponential"] == pytest.approx(0.012, abs=0.002)  # measured +0.0105
    assert absc["isa"] == pytest.approx(0.026, abs=0.002)  # measured +0.0255


def test_nominal_lqr_does_not_stabilize_the_25_point_grid():
    res = nominal_lqr(rpv_problem(points=25))
    assert not res.success
    assert res.status == "not_stabilizing"
    assert not res.checks["stable"]
    assert np.isinf(res.fun)


@pytest.mark.parametrize("condition", list(PAPER_TABLE2_LQR))
def test_lqr_eigenvalues_match_table2(condition):
    p, res = _lqr_at_conditions()
    i = rpv_lateral.FLIGHT_CONDITIONS.index(condition)
    got = _match(res.eigenvalues[i], PAPER_TABLE2_LQR[condition])
    want = np.array(PAPER_TABLE2_LQR[condition])
    assert_allclose(got.real, want.real, rtol=0, atol=TABLE2_ATOL)
    assert_allclose(got.imag, want.imag, rtol=0, atol=TABLE2_ATOL)


def test_lqr_eigenvalues_are_those_of_the_closed_loop():
    p, res = _lqr_at_conditions()
    Acl = p.A - p.B @ res.judged_gain @ p.H
    for i in range(p.n_points):
        ev = np.sort_complex(np.linalg.eigvals(Acl[i]))
        assert_allclose(np.sort_complex(res.eigenvalues[i]), ev, rtol=1e-10)
    assert_allclose(closed_loop_eigenvalues(p, res.judged_gain), res.eigenvalues, rtol=1e-12)


def test_mecc_design_is_stable_with_margin_at_table2_conditions():
    # Table 2, right-hand column: the N = 25 design is "stable by an acceptable margin
    # at all extreme points"; its least damped mode is at 290 kt / 36,000 ft (printed
    # -.139 +- 1.91j; ours -0.133 +- 1.92j).
    res = rpv_design(25)
    p5 = rpv_problem(points=rpv_lateral.explicit_points(rpv_lateral.FLIGHT_CONDITIONS))
    absc = closed_loop_eigenvalues(p5, res.judged_gain).real.max(axis=1)
    assert np.all(absc < -0.1)
    assert int(np.argmax(absc)) == rpv_lateral.FLIGHT_CONDITIONS.index((290.0, 36_000.0))
    assert res.spectral_abscissa.max() < -0.1
