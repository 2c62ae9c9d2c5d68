"""Fixed-order dynamic compensators on the augmented plant (issue 9, item 3)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_lyapunov

from mecc_nlp import DimensionError, ProblemError, design
from mecc_nlp.forms.compensator import (
    Compensator,
    augmented_gain,
    compensator_of,
    compensator_problem,
    design_compensator,
    static_start,
)

from .helpers import METHODS, cli_json, rpv_design, rpv_problem

# The static optimum on p, r at N = 25 (Table 3's row, converged): tests/test_cli.py's P_R_COST.
P_R_STATIC = 13312.25


@pytest.mark.parametrize("method", METHODS)
def test_a_compensator_of_order_zero_is_the_static_design(method):
    static = rpv_design(9, "p,r", method=method)
    res = design_compensator(rpv_problem(9, "p,r"), 0, method=method)
    assert res.success and res.problem.n_states == 5
    assert res.fun == pytest.approx(static.fun, rel=1e-9)
    assert_allclose(res.gain, static.gain, rtol=1e-6, atol=1e-9)
    assert compensator_of(res.problem, res.gain).order == 0


def _loop(A, B, H, comp: Compensator) -> np.ndarray:
    """Plant and compensator closed by hand: x' = A x - B (Dc H x + Cc xc), xc' = Ac xc + Bc H x."""
    return np.block([[A - B @ comp.Dc @ H, -B @ comp.Cc], [comp.Bc @ H, comp.Ac]])


def test_a_first_order_compensator_on_p_and_r_beats_every_static_design_of_table_3():
    p = rpv_problem(25, "p,r")
    res = design_compensator(p, 1, method="reduced")
    ref = design_compensator(p, 1, method="gradient")
    assert res.success and ref.success
    assert res.fun == pytest.approx(ref.fun, rel=1e-7)
    # measured: 11,303.18 against 13,312.25 static on p, r and 11,382.2 static on all five states
    assert res.fun < P_R_STATIC - 2000
    assert res.fun < rpv_design(25).fun
    comp = compensator_of(res.problem, res.gain)
    assert comp.order == 1 and comp.Dc[0, 0] == 0 and comp.Bc[0, 0] == 0  # fed by p and r only
    # independent check at every design point: the loop closed by hand, its cost by scipy
    J = 0.0
    for i in range(p.n_points):
        A, B, H = p.A[i], p.B[i], p.H[i]
        Acl = _loop(A, B, H, comp)
        assert np.linalg.eigvals(Acl).real.max() < 0
        K = np.hstack([comp.Dc @ H, comp.Cc])  # u = -K [x; xc]
        M = np.zeros((6, 6))
        M[:5, :5] = p.Q
        M += K.T @ p.R @ K
        S = solve_continuous_lyapunov(Acl.T, -M)
        J += p.weights[i] * np.trace(S[:5, :5] @ p.X0)  # the compensator starts at rest
    assert J == pytest.approx(res.fun, rel=1e-9)


def test_the_cost_does_not_depend_on_the_compensators_realisation():
    p = rpv_problem(4, "p,r")
    aug = compensator_problem(p, 1)
    res = design_compensator(p, 1, method="reduced")
    comp = compensator_of(aug, res.gain)
    T = 3.7  # x_c -> T x_c
    other = Compensator(comp.Ac, T * comp.Bc, comp.Cc / T, comp.Dc)
    from mecc_nlp.lq.cost import evaluate

    assert evaluate(aug, augmented_gain(other)).cost == pytest.approx(res.fun, rel=1e-10)


@pytest.mark.slow
def test_the_nlp_designs_a_compensator_too():
    p = rpv_problem(9, "p")
    res = design_compensator(p, 1, method="nlp")
    ref = design_compensator(p, 1, method="reduced")
    assert res.success and ref.success
    assert res.fun == pytest.approx(ref.fun, rel=1e-7)
    assert res.fun < rpv_design(9, "p").fun


def test_the_static_gain_is_a_saddle_that_the_start_leaves():
    p = rpv_problem(4, "p,r")
    aug = compensator_problem(p, 1)
    static = rpv_design(4, "p,r")
    exact = static_start(aug, static.gain, coupling=0.0)
    res = design(aug, method="reduced", start=exact, options={"escapes": 0})  # as it is, no escape
    assert res.nit == 0 and res.fun == pytest.approx(static.fun, rel=1e-12)  # stuck: zero gradient
    assert res.status == "saddle" and not res.success  # and no longer reported optimal (issue 14)
    res = design(aug, method="reduced", start=static_start(aug, static.gain))
    assert res.success and res.fun < static.fun


def test_compensator_input_errors():
    p = rpv_problem(4, "p,r")
    with pytest.raises(ProblemError, match="the compensator order must be a whole number >= 0; got -1"):
        compensator_problem(p, -1)
    with pytest.raises(DimensionError, match="Bc_mask must be 2x5; got 1x5"):
        compensator_problem(p, 2, Bc_mask=np.ones((1, 5), dtype=bool))
    with pytest.raises(ProblemError, match="pole must be negative"):
        static_start(compensator_problem(p, 1), np.zeros((1, 5)), pole=0.5)
    with pytest.raises(ProblemError, match="unweighted inputs"):
        from mecc_nlp import Plant, PointSet, Problem

        Problem(Plant(-np.eye(2), np.eye(2)), np.eye(2), np.eye(2), np.eye(2), PointSet([[0.0]]), unweighted_inputs=[1])


def test_a_compensator_from_the_command_line(capsys):
    from mecc_nlp.cli import main

    assert main(["design", "rpv_lateral", "--points", "4", "--feedback", "p,r", "--order", "1", "--json", "-q"]) == 0
    obj = cli_json(capsys.readouterr().out)
    assert set(obj["compensator"]) == {"Ac", "Bc", "Cc", "Dc"}
    assert obj["problem"]["compensator_order"] == 1 and obj["cost"] < rpv_design(4, "p,r").fun
    assert obj["start"]["how"].startswith("the static design on the same structure")


@pytest.mark.slow
def test_a_digital_compensator():
    import warnings

    from mecc_nlp import MeccWarning
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = rpv_lateral.problem(points=4, feedback="p,r", dt=0.05)
    static = design(p, method="gradient")
    zero = design_compensator(p, 0, method="gradient")
    one = design_compensator(p, 1, method="reduced")
    ref = design_compensator(p, 1, method="gradient")
    assert zero.problem.dt == 0.05 and one.problem.dt == 0.05
    assert zero.fun == pytest.approx(static.fun, rel=1e-9)
    assert one.success and ref.success and one.fun == pytest.approx(ref.fun, rel=1e-7)
    assert one.fun < static.fun


def test_a_balanced_realisation_is_the_same_compensator():
    from mecc_nlp.forms.compensator import balanced
    from mecc_nlp.lq.cost import evaluate

    p = rpv_problem(4, "p,r")
    aug = compensator_problem(p, 1)
    comp = Compensator(np.array([[-2.0]]), np.array([[0.0, 300.0, -50.0, 0.0, 0.0]]), np.array([[0.001]]),
                       rpv_design(4, "p,r").gain)  # fmt: skip
    bal = balanced(comp)
    assert np.linalg.norm(bal.Bc) == pytest.approx(np.linalg.norm(bal.Cc))
    assert_allclose(bal.Ac, comp.Ac) and assert_allclose(bal.Dc, comp.Dc)
    J = evaluate(aug, augmented_gain(comp)).cost
    assert evaluate(aug, augmented_gain(bal)).cost == pytest.approx(J, rel=1e-12)


def test_the_full_state_compensator_converges_after_a_balanced_restart():
    # the first Newton solve drifts along the realisation's flat direction (Bc ~ 450, Cc ~ 0.009)
    # and stops at its iteration limit; restarted balanced it converges in a few steps
    res = design_compensator(rpv_problem(25), 1, method="reduced")
    ref = design_compensator(rpv_problem(25), 1, method="gradient")
    assert res.success and ref.success
    assert res.start["how"].startswith("a balanced restart")
    assert res.fun == pytest.approx(ref.fun, rel=1e-9)  # measured 11,137.368
    assert res.nit > 100  # the iterations of both solves are counted
