"""python-control in and out: plants given as control.StateSpace design the same gains,
closed loops handed back agree with our own eigenvalues and simulations."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mecc_nlp import DimensionError, Problem, ProblemError, design
from mecc_nlp.analysis.response import simulate
from mecc_nlp.forms.interop import closed_loops, plant_from_statespace, problem_from_statespace
from mecc_nlp.scenarios import rpv_lateral
from mecc_nlp.studies.baseline import nominal_lqr

from .helpers import rpv_design, rpv_problem

control = pytest.importorskip("control", reason="python-control is the optional 'control' extra (CI installs it)")
pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")


def rpv_model(w):
    A = rpv_lateral.A0 + w[0] * rpv_lateral.A1 + w[1] * rpv_lateral.A2
    return control.ss(A, rpv_lateral.B, np.eye(5), np.zeros((5, 1)))


def test_a_plant_given_as_a_statespace_callable_designs_the_same_gain():
    ref = rpv_problem(4)
    calls = []

    def model(w):
        calls.append(tuple(w))
        return rpv_model(w)

    p = Problem(plant_from_statespace(model), ref.Q, ref.R, ref.X0, ref.points, q_repair="keep")
    assert len(calls) == 4  # one call per design point gives A, B and H
    res, expected = design(p), rpv_design(4)
    assert res.success
    assert_allclose(res.fun, expected.fun, rtol=1e-8)
    assert_allclose(res.gain, expected.gain, rtol=1e-6, atol=1e-9)


def test_a_problem_from_one_model_per_design_point():
    ref = rpv_problem(4)
    systems = [rpv_model(w) for w in ref.points.w]
    p = problem_from_statespace(systems, ref.Q, ref.R, q_repair="keep")
    assert p.n_points == 4 and p.state_names == ("x[0]", "x[1]", "x[2]", "x[3]", "x[4]")
    res = design(p)
    assert res.success and res.postcheck.where == "design points"
    assert_allclose(res.fun, rpv_design(4).fun, rtol=1e-8)
    named = problem_from_statespace(systems, ref.Q, ref.R, q_repair="keep", state_names=rpv_lateral.STATES)
    assert named.state_names == rpv_lateral.STATES


def test_closed_loops_match_our_eigenvalues_and_show_the_lqr_instability():
    res = rpv_design(25)
    p = res.problem
    lqr = nominal_lqr(p)
    [cl_lqr] = closed_loops(p, lqr.judged_gain, at=[(290.0, 36_000.0)])
    assert max(control.poles(cl_lqr).real) == pytest.approx(0.0105, abs=5e-4)  # the unstable corner
    loops = res.closed_loops(at=rpv_lateral.FLIGHT_CONDITIONS)
    assert len(loops) == 5 and "290 kt, 36,000 ft" in loops[2].name
    W = np.asarray(p.envelope.to_w(np.array(rpv_lateral.FLIGHT_CONDITIONS)))
    A, B, H = p.plant.stack(W)
    for i, sys in enumerate(loops):
        assert sys.input_labels == ["delta_a_c_ext"]
        assert sys.output_labels == ["v", "p", "r", "phi", "delta_a", "delta_a_c"]
        assert_allclose(sys.A, A[i] - B[i] @ res.gain @ H[i], rtol=1e-12)
        assert max(control.poles(sys).real) < 0
    assert len(res.closed_loops()) == p.n_points  # default: the design points


def test_closed_loop_responses_agree_with_our_simulation():
    res = rpv_design(25)
    p, C = res.problem, res.gain
    w = rpv_lateral.omega(290.0, 36_000.0)[None, :]
    [sys] = closed_loops(p, C, w=w)
    T = np.linspace(0.0, 10.0, 1001)
    x0 = np.array([0.0, 0.0, 0.0, 0.1, 0.0])
    ours = simulate(p, C, w, x0, t_final=10.0, steps=1000)
    theirs = control.initial_response(sys, T, x0)
    assert_allclose(theirs.states.T, ours["x"][0], atol=1e-7)
    assert_allclose(theirs.outputs[5], ours["u"][0][:, 0], atol=1e-9)
    # a step command through the gain is the closed loop driven by v = C y_c
    step = simulate(p, C, w, step="phi=0.1", t_final=10.0, steps=1000)
    v = float(C[0, 3] * 0.1)
    forced = control.forced_response(sys, T, np.full(T.size, v))
    assert_allclose(forced.states.T, step["x"][0], atol=1e-7)


def test_models_that_do_not_fit_are_refused_with_the_reason():
    A, B = rpv_lateral.A0, rpv_lateral.B
    with pytest.raises(ProblemError, match="direct feedthrough"):
        plant_from_statespace(control.ss(A, B, np.eye(5), np.ones((5, 1))))
    with pytest.raises(ProblemError, match="discrete-time"):
        plant_from_statespace(control.ss(np.eye(2) * 0.5, np.ones((2, 1)), np.eye(2), 0, dt=0.1))
    with pytest.raises(ProblemError, match="expected a control.StateSpace; got ndarray"):
        problem_from_statespace([A], np.eye(5), np.eye(1))
    small = control.ss(-np.eye(2), np.ones((2, 1)), np.eye(2), 0)
    with pytest.raises(DimensionError, match="model 1 has 2 states"):
        problem_from_statespace([rpv_model([0, 0]), small], np.eye(5), np.eye(1))
    with pytest.raises(ProblemError, match="outside the envelope"):
        closed_loops(rpv_problem(4), np.zeros(5), at=[(500.0, 30_000.0)])
    with pytest.raises(DimensionError, match="must be 1x5"):
        closed_loops(rpv_problem(4), np.zeros(4))
    constant = plant_from_statespace(control.ss(A, B, np.eye(5), 0))
    assert constant.H is None and np.array_equal(constant.A, A)


def test_discrete_models_make_a_discrete_problem_and_loops():
    from mecc_nlp import design

    p = rpv_problem(4)
    models = [control.ss(p.A[i], p.B[i], np.eye(5), 0) for i in range(4)]
    sampled = [control.c2d(s, 0.05) for s in models]
    dp = problem_from_statespace(sampled, p.Q * 0.05, p.R * 0.05)
    assert dp.dt == 0.05
    res = design(dp, method="gradient")
    assert res.success
    # python-control's zero-order hold and mecc_nlp's agree: the same sampled design
    ours = design(rpv_problem(4, dt=0.05), method="gradient")
    assert res.fun == pytest.approx(ours.fun, rel=1e-9)
    loops = closed_loops(dp, res.gain)
    assert all(control.isdtime(L, strict=True) and L.dt == 0.05 for L in loops)
    assert np.abs(loops[0].poles()).max() < 1
    with pytest.raises(ProblemError, match="the models must share one time base"):
        problem_from_statespace([models[0], sampled[1]], p.Q, p.R)
