"""Second-order verification: a saddle is never a verified optimum (issue 14, item 3)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mecc_nlp import MeccWarning, Plant, PointSet, Problem, design
from mecc_nlp.analysis.curvature import CURVATURE_TOL, escape_saddle, second_order
from mecc_nlp.forms.compensator import (
    Compensator,
    augmented_gain,
    compensator_of,
    compensator_problem,
    design_compensator,
    static_start,
)
from mecc_nlp.lq.cost import evaluate, spectral_abscissa
from mecc_nlp.methods.reduced import ReducedCost
from mecc_nlp.result import STATUSES

from .helpers import METHODS, cli_json, rpv_design, rpv_problem, valid

# Order-1 compensator optima on p, r (reduced and gradient methods agree to 1e-9): N = 4 and 25.
ORDER1_P_R = {4: 12802.7249, 25: 11303.1776}
# The order-4 optimum on p, r at N = 25 (the 11,191).
ORDER4_P_R_25 = 11191.047


def padded(problem: Problem, order: int, static_gain: np.ndarray) -> np.ndarray:
    """The static gain as a compensator with Bc = Cc = 0 (Ac = -I): a saddle of the compensator problem."""
    aug = compensator_problem(problem, order)
    m, mp = problem.mask.shape
    comp = Compensator(-np.eye(order), np.zeros((order, mp)), np.zeros((m, order)), static_gain)
    return np.where(aug.mask, augmented_gain(comp), 0.0)


def identical_states(problem: Problem, order: int, static_gain: np.ndarray) -> np.ndarray:
    """The start before issue 14: one pole and one coupling for every compensator state."""
    aug = compensator_problem(problem, order)
    m, mp = problem.mask.shape
    scale = max(float(np.abs(static_gain).max()), 1.0)
    comp = Compensator(-np.eye(order), np.full((order, mp), 0.01), np.full((m, order), 0.01 * scale), static_gain)
    return np.where(aug.mask, augmented_gain(comp), 0.0)


def two_state_plant() -> Problem:
    """x1' = x2, x2' = -x1 - 0.2 x2 + u, fed back by x1 alone; Q, R, X0 identities, one point."""
    A = np.array([[0.0, 1.0], [-1.0, -0.2]])
    return Problem(Plant(A, np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])), np.eye(2), np.eye(1), np.eye(2),
                   PointSet([[0.0]]))  # fmt: skip


# ----------------------------------------------------- (a) a known saddle start


@pytest.mark.parametrize("method", METHODS)
def test_the_padded_static_optimum_is_never_reported_optimal(method):
    p = rpv_problem(4, "p,r")
    aug = compensator_problem(p, 1)
    static = rpv_design(4, "p,r", method="reduced")
    # escapes=0: the design from the saddle as it is, without the driver's step along its curvature
    res = design(aug, method=method, start=padded(p, 1, static.gain), options={"escapes": 0})
    assert res.status != "optimal" and not res.success
    assert res.fun == pytest.approx(static.fun, rel=1e-9)  # stuck at the static cost
    if method != "nlp":  # the NLP stops with Error_In_Step_Computation (solver_error) at the same point
        assert res.status == "saddle"
        so = res.checks["second_order"]
        assert not so["ok"] and so["n_negative"] == 1 and so["min_eig"] < -1e-3
        assert "a saddle, not a minimum: the reduced Hessian has 1 negative eigenvalue" in res.message


@pytest.mark.parametrize("method", ["reduced", "gradient"])
def test_escaping_the_padded_saddle_reaches_the_order_1_optimum(method):
    p = rpv_problem(4, "p,r")
    aug = compensator_problem(p, 1)
    static = rpv_design(4, "p,r", method="reduced")
    res = design(aug, method=method, start=padded(p, 1, static.gain))
    assert res.success and res.status == "optimal"
    assert res.fun == pytest.approx(ORDER1_P_R[4], rel=1e-7)
    (esc,) = res.start["escapes"]
    assert esc["escaped"] and esc["from_status"] == "saddle" and esc["to_status"] == "optimal"
    assert esc["from_cost"] == pytest.approx(static.fun, rel=1e-9)
    assert res.fun < esc["step_cost"] < esc["from_cost"]  # the step itself already lowers the cost
    assert res.nit == esc["iterations"]  # the stuck solve took 0 iterations
    assert res.checks["second_order"]["ok"]


def test_escaping_the_padded_saddle_at_25_points():
    p = rpv_problem(25, "p,r")
    aug = compensator_problem(p, 1)
    static = rpv_design(25, "p,r", method="reduced")
    res = design(aug, method="reduced", start=padded(p, 1, static.gain))
    assert res.success and res.fun == pytest.approx(ORDER1_P_R[25], rel=1e-7)  # measured from 13,312.2 in 0.7 s
    assert res.start["escapes"][0]["from_cost"] == pytest.approx(13312.25, rel=1e-6)


def test_identical_compensator_states_are_a_saddle_that_is_escaped():
    # the start before issue 14 at order 4 on p (N = 4): 16,770.985, the order-1 optimum, was 'optimal'
    p = rpv_problem(4, "p")
    aug = compensator_problem(p, 4)
    static = rpv_design(4, "p", method="reduced")
    start = identical_states(p, 4, static.gain)
    res = design(aug, method="reduced", start=start, options={"escapes": 0})
    assert res.status == "saddle" and not res.success
    assert res.checks["second_order"]["n_negative"] == 3  # n_c - 1: the states' differences
    comp = compensator_of(aug, res.gain)
    assert np.ptp(np.diag(comp.Ac)) < 1e-4 * np.abs(comp.Ac).max()  # still identical (measured 2.6e-6)
    out = design(aug, method="reduced", start=start)  # the driver steps off the saddle by itself
    # measured: 16,770.985 -> 16,207.077 (the order-2 optimum, a saddle again) -> 15,868.810, optimal
    assert out.success and out.fun < res.fun - 500
    assert [e["to_status"] for e in out.start["escapes"]] == ["saddle", "optimal"]
    assert out.nit == res.nit + sum(e["iterations"] for e in out.start["escapes"])


# --------------------------------------------- (b) verified optima pass the test


@pytest.mark.parametrize("feedback", [None, "p", "p,r", "p,phi", "v,p", "v,p,r", "v,p,phi", "p,r,phi", "v,p,r,phi"])
def test_table_3_optima_are_positive_definite(feedback):
    res = rpv_design(25, feedback, method="reduced")
    so = res.checks["second_order"]
    assert res.success and so["ok"] and so["tol"] == CURVATURE_TOL
    assert so["ratio"] > 1e-4  # measured 8.3e-4 (full state) to 1.0 (p): far from the tolerance
    assert second_order(res.problem, res.gain).direction is None


@pytest.mark.parametrize("method", METHODS)
def test_a_sampled_and_a_cross_weighted_optimum_pass(method):
    from mecc_nlp.forms.h2 import h2_problem

    from .test_h2 import random_h2

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        sampled = rpv_problem(4, "p,r", dt=0.05)
    for p in (sampled, h2_problem(*random_h2(7, nw=4))):
        res = design(p, method=method, options={"grid": 11})  # a coarse post-check: the sampled one is slow
        assert res.success, res.message
        assert res.checks["second_order"]["ok"] and res.checks["second_order"]["min_eig"] > 0


def test_a_compensator_optimum_is_semidefinite_with_n_c_squared_zero_eigenvalues():
    res = design_compensator(rpv_problem(4, "p,r"), 2, method="reduced")
    so = second_order(res.problem, res.gain)
    assert res.success and so.ok and abs(so.ratio) < 1e-10  # the realisation's flat directions
    cost = ReducedCost(res.problem)
    J, _, H = cost(cost.x_of(res.gain), 2)
    lam = np.linalg.eigvalsh(H / J)
    assert np.sum(np.abs(lam) < 1e-10 * lam.max()) == 4  # xc -> T xc, T 2 x 2
    assert valid(res)["checks"]["second_order"]["ok"] is True


# ------------------------------------------- (c) the order-5 and order-6 cases


@pytest.mark.slow
def test_the_order_5_compensator_on_p_and_r_is_not_the_order_1_saddle():
    # before: SUCCESS [optimal], J = 11,303.2, all five states identical (19 negative eigenvalues)
    res = design_compensator(rpv_problem(25, "p,r"), 5, options={"grid": 11})
    assert not (res.status == "optimal" and res.fun == pytest.approx(ORDER1_P_R[25], rel=1e-6))
    # measured: optimal at 11,188.082 (BFGS on the 42 free gains, finished by Newton), below order 4's
    # optimum, and verified to second order (the realisation's n_c^2 zero eigenvalues only)
    assert res.fun <= ORDER4_P_R_25 + 1.0
    assert res.success and res.status == "optimal", res.message
    assert res.checks["second_order"]["ok"]
    comp = compensator_of(res.problem, res.gain)
    assert np.ptp(np.linalg.eigvals(comp.Ac).real) > 0.1  # the states are told apart


def test_the_order_6_compensator_from_the_command_line_goes_below_order_1(capsys):
    from mecc_nlp.cli import main

    # before: exit 0, SUCCESS [optimal] at 12,802.7, the order-1 optimum at N = 4
    code = main(["design", "rpv_lateral", "--points", "4", "--feedback", "p,r", "--order", "6", "--grid", "11",
                 "--json", "-q"])  # fmt: skip
    obj = cli_json(capsys.readouterr().out)
    assert obj["cost"] < ORDER1_P_R[4] - 200  # measured 12,516.4 (iteration_limit, exit 4)
    assert code == (0 if obj["success"] else (1 if obj["status"] == "saddle" else 4))


def test_static_start_gives_each_compensator_state_its_own_pole_and_sign():
    p = rpv_problem(4, "p,r")
    static = rpv_design(4, "p,r", method="reduced")
    for dt in (None, 0.05):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeccWarning)
            base = p if dt is None else rpv_problem(4, "p,r", dt=dt)
        aug = compensator_problem(base, 3)
        comp = compensator_of(aug, static_start(aug, static.gain))
        poles = -1.0 * np.array([1.0, 2.0, 3.0])
        assert np.allclose(comp.Ac, np.diag(poles if dt is None else np.exp(poles * dt)))
        assert np.array_equal(np.sign(comp.Cc[0]), [1.0, -1.0, 1.0])
        assert np.array_equal(comp.Dc, static.gain)
        assert spectral_abscissa(aug, augmented_gain(comp)).max() < 0


# --------------------------------------------- (d) escape_saddle, analytically


def test_escape_saddle_on_the_padded_gain_of_a_two_state_plant():
    # At Bc = Cc = 0 the cost does not change with Bc (the compensator is not seen) nor with Cc
    # (it is not excited), nor with Ac: the Hessian is blkdiag(H_static, [[0, m], [m, 0]], 0) on
    # (Dc, Cc, -Bc, -Ac), with eigenvalues those of H_static, +-m and 0: a saddle, whose descent
    # direction couples Cc and Bc alone.
    p = two_state_plant()
    static = design(p, method="reduced")
    aug = compensator_problem(p, 1)
    C0 = padded(p, 1, static.gain)
    cost = ReducedCost(aug)
    J0, g, H = cost(cost.x_of(C0), 2)
    H = H / J0  # free entries in order: Dc, Cc, -Bc, -Ac
    assert np.abs(g).max() / J0 < 1e-7
    m = H[1, 2]
    assert abs(m) > 1.0  # measured -2.2657
    assert np.allclose(H[[1, 2], [1, 2]], 0.0, atol=1e-12) and np.allclose(H[3], 0.0, atol=1e-12)
    assert np.allclose(H[0, 1:], 0.0, atol=1e-12) and H[0, 0] > 0
    sol = second_order(aug, C0)
    assert not sol.ok and sol.n_negative == 1
    assert sol.min_eig == pytest.approx(-abs(m), rel=1e-10) and sol.max_eig == pytest.approx(abs(m), rel=1e-10)
    d = sol.direction  # [[Dc, Cc], [-Bc, -Ac]]: Cc and -Bc alone, of equal size (the sign of m decides)
    assert d[0, 0] == 0 and d[1, 1] == 0 and abs(d[0, 1]) == pytest.approx(abs(d[1, 0]), rel=1e-6)
    assert np.sign(d[0, 1] * d[1, 0]) == -np.sign(m)
    # the cost along it by scipy's solver, independently of the reduced Hessian: d^2 J / dt^2 = min_eig
    x0, u = cost.x_of(C0), cost.x_of(d)
    t = 1e-4
    curv = (evaluate(aug, cost.gain(x0 + t * u)).cost - 2 * J0 + evaluate(aug, cost.gain(x0 - t * u)).cost) / t**2
    assert curv / J0 == pytest.approx(sol.min_eig, rel=1e-4)

    C1 = escape_saddle(aug, C0, sol)
    assert C1 is not None and np.all(C1[~aug.mask] == 0)
    assert spectral_abscissa(aug, C1).max() < 0
    J1 = evaluate(aug, C1).cost
    assert J1 < J0 * (1 - 1e-3)  # measured 10.100 -> 9.435
    out = design(aug, method="reduced", start=C1)
    assert out.success and out.fun < 0.5 * J0  # measured 4.0163 against the static 10.0997


def test_escape_saddle_has_nothing_to_do_at_a_minimum():
    p = two_state_plant()
    static = design(p, method="reduced")
    sol = second_order(p, static.gain)
    assert sol.ok and sol.n_negative == 0 and sol.direction is None
    assert escape_saddle(p, static.gain, sol) is None


def test_second_order_refuses_a_destabilizing_gain():
    p = two_state_plant()
    with pytest.raises(ValueError, match="does not stabilize every design point"):
        second_order(p, np.array([[-5.0]]))


# ----------------------------------------------------------- vocabulary, exit code


def test_saddle_is_a_status_that_fails_a_check():
    from types import SimpleNamespace as R

    from mecc_nlp.cli import EXIT_FAILED, exit_code

    assert "saddle" in STATUSES and "negative curvature" in STATUSES["saddle"]
    assert exit_code(R(success=False, status="saddle")) == EXIT_FAILED
