"""python-control in and out: plants given as control.StateSpace design the same gains,
closed loops handed back agree with our own eigenvalues and simulations."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mecc_nlp import Checks, DesignSpec, DimensionError, Plant, PointSet, Problem, ProblemError, design
from mecc_nlp.analysis.response import simulate
from mecc_nlp.forms.interop import closed_loops, plant_from_statespace, problem_from_statespace
from mecc_nlp.model.plant import by_model
from mecc_nlp.report.text import text_report
from mecc_nlp.scenarios import rpv_lateral
from mecc_nlp.studies.baseline import nominal_lqr

from .helpers import rpv_design, rpv_problem

#: Kinds of bad input this module tests (joined to the catalogue of tests/test_bad_inputs.py).
KINDS: list[tuple[str, list[str]]] = [
    (
        "a python-control model that does not fit Problem.from_control (a transfer function, a non-zero D, an "
        "unspecified sample time, no Q or R, dt= beside the models, a family without design points)",
        ["test_interop::test_from_control_refuses_models_that_do_not_fit_with_the_reason"],
    ),
    (
        "python-control models that disagree (mixed dimensions, mixed sample times, other signal labels), the "
        "model named by its index",
        ["test_interop::test_from_control_names_the_model_that_differs_from_the_others"],
    ),
    (
        "a model family w -> StateSpace returning a non-StateSpace, a feedthrough, another size or time base at "
        "some point (a design point or an envelope grid point), the point named",
        ["test_interop::test_a_family_that_goes_wrong_at_some_point_names_the_point"],
    ),
]

try:  # (not pytest.importorskip at import: tests/test_bad_inputs.py reads KINDS with or without the extra)
    import control
except ImportError:  # pragma: no cover - the dev extra installs it
    control = None
pytestmark = [
    pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning"),
    pytest.mark.skipif(control is None, reason="python-control is the optional 'control' extra (CI installs it)"),
]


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


# ---------------------------------------------------------------- Problem.from_control (issue 19)

STATES = rpv_lateral.STATES
INPUTS = ("delta_a_c",)


def named_model(w, dt=0.0, D=0.0):
    A = rpv_lateral.A0 + w[0] * rpv_lateral.A1 + w[1] * rpv_lateral.A2
    return control.ss(A, rpv_lateral.B, np.eye(5), D, states=STATES, inputs=INPUTS, outputs=STATES, dt=dt)


def test_from_control_one_model_designs_the_gain_of_the_same_matrices_given_by_hand():
    ref = rpv_problem(4)
    sys = named_model([0.0, 0.0])
    p = Problem.from_control(sys, ref.Q, ref.R, q_repair="keep")
    assert p.n_points == 1 and p.dt is None and np.array_equal(p.X0, np.eye(5))  # X0: the identity
    assert p.state_names == STATES and p.input_names == INPUTS and p.output_names == STATES
    by_hand = Problem(Plant(rpv_lateral.A0, rpv_lateral.B), ref.Q, ref.R, np.eye(5), q_repair="keep")
    res, hand = design(p), design(by_hand)
    assert res.success and hand.success
    assert_allclose(res.gain, hand.gain, rtol=1e-10, atol=1e-12)
    assert res.fun == pytest.approx(hand.fun, rel=1e-10)
    table = text_report(res).split("Gain C")[1]
    assert "delta_a_c" in table and all(name in table for name in STATES)


def test_from_control_a_list_of_models_is_one_design_point_each():
    ref = rpv_problem(4)
    systems = [named_model(w) for w in ref.points.w]
    p = Problem.from_control(systems, ref.Q, ref.R, weights=[0.1, 0.2, 0.3, 0.4], q_repair="keep")
    assert p.n_points == 4 and p.state_names == STATES and p.input_names == INPUTS
    assert_allclose(p.weights, [0.1, 0.2, 0.3, 0.4])
    mats = [(s.A, s.B, s.C) for s in systems]
    plant = Plant(*(by_model([M[k] for M in mats]) for k in range(3)))
    points = PointSet(np.arange(4.0), [0.1, 0.2, 0.3, 0.4])
    hand = design(Problem(plant, ref.Q, ref.R, np.eye(5), points, q_repair="keep"))
    res = design(p)
    assert res.success and res.postcheck.where == "design points"
    assert_allclose(res.gain, hand.gain, rtol=1e-10, atol=1e-12)
    assert res.fun == pytest.approx(hand.fun, rel=1e-10)
    assert "delta_a_c" in text_report(res) and "phi" in text_report(res).split("Gain C")[1]
    # the old helper is the same problem
    assert_allclose(
        design(problem_from_statespace(systems, ref.Q, ref.R, weights=p.weights, q_repair="keep")).gain, res.gain
    )


def test_from_control_a_family_over_an_envelope_is_evaluated_at_the_points_and_on_the_grid():
    ref = rpv_problem(4)
    calls = []

    def family(w):
        calls.append(tuple(w))
        return named_model(w)

    p = Problem.from_control(family, ref.Q, ref.R, points=ref.points, envelope=ref.envelope, q_repair="keep")
    assert p.state_names == STATES and p.envelope is ref.envelope
    assert len(calls) == 5  # the first design point (names, dt, sizes), then one call per design point
    spec = DesignSpec(checks=Checks(grid=7))
    res, expected = design(p, spec), design(ref, spec)
    assert res.success and res.postcheck.where != "design points"
    assert len(calls) >= 5 + 49  # the post-check evaluated the family on the 7 x 7 envelope grid
    assert_allclose(res.gain, expected.gain, rtol=1e-8, atol=1e-10)  # the affine family, summed otherwise
    assert res.postcheck.n_points == 49 and res.postcheck.where == "envelope"
    assert res.postcheck.max_real_eig == pytest.approx(expected.postcheck.max_real_eig, rel=1e-8)
    assert "delta_a_c" in text_report(res).split("Gain C")[1]
    # the same matrices given by hand, through Plant.from_function
    by_hand = Plant.from_function(lambda w: (named_model(w).A, rpv_lateral.B, np.eye(5)))
    hand = design(Problem(by_hand, ref.Q, ref.R, np.eye(5), ref.points, envelope=ref.envelope, q_repair="keep"), spec)
    assert_allclose(res.gain, hand.gain, rtol=1e-10, atol=1e-12)
    assert res.fun == pytest.approx(hand.fun, rel=1e-10)


def test_from_control_carries_a_discrete_models_sample_time():
    ref = rpv_problem(4)
    one = control.c2d(named_model([0.0, 0.0]), 0.05)
    p = Problem.from_control(one, ref.Q * 0.05, ref.R * 0.05)
    assert p.dt == 0.05 and p.state_names == STATES
    assert design(p, method="gradient").success
    listed = Problem.from_control([control.c2d(named_model(w), 0.05) for w in ref.points.w], ref.Q, ref.R)
    assert listed.dt == 0.05 and listed.n_points == 4
    fam = Problem.from_control(
        lambda w: control.c2d(named_model(w), 0.05), ref.Q * 0.05, ref.R * 0.05, points=ref.points
    )
    assert fam.dt == 0.05 and fam.plant.dt == 0.05
    res = design(fam, method="gradient")
    ours = design(rpv_problem(4, dt=0.05), method="gradient")
    assert res.success and res.fun == pytest.approx(ours.fun, rel=1e-9)
    assert all(L.dt == 0.05 for L in res.closed_loops())


def test_from_control_refuses_models_that_do_not_fit_with_the_reason():
    ref = rpv_problem(4)
    Q, R = ref.Q, ref.R
    with pytest.raises(ProblemError, match=r"got a control\.TransferFunction; .*control\.ss\(G\)"):
        Problem.from_control(control.tf([1.0], [1.0, 1.0]), np.eye(1), np.eye(1))
    with pytest.raises(ProblemError, match=r"model 1: got a control\.TransferFunction"):
        Problem.from_control([named_model([0, 0]), control.tf([1.0], [1.0, 1.0])], Q, R)
    with pytest.raises(ProblemError, match=r"^the model has a direct feedthrough \(D != 0.*mecc_nlp\.forms\.h2"):
        Problem.from_control(named_model([0, 0], D=np.ones((5, 1))), Q, R)
    with pytest.raises(ProblemError, match=r"unspecified sample time \(dt = True\)"):
        Problem.from_control(named_model([0, 0], dt=True), Q, R)
    with pytest.raises(ProblemError, match=r"^Q and R are needed: the LQ weights are the design's choice"):
        Problem.from_control(named_model([0, 0]))
    with pytest.raises(ProblemError, match=r"^R is needed: .* R m x m = 1 x 1"):
        Problem.from_control(named_model([0, 0]), Q)
    with pytest.raises(ProblemError, match=r"needs its design points, points=PointSet"):
        Problem.from_control(named_model, Q, R)
    with pytest.raises(ProblemError, match=r"points and envelope belong to a family"):
        Problem.from_control(named_model([0, 0]), Q, R, points=ref.points)
    with pytest.raises(ProblemError, match=r"takes a control\.StateSpace or a list of them .* or a callable"):
        Problem.from_control(3.0, Q, R)
    nonlinear = control.nlsys(lambda t, x, u, params: -x + u, None, states=1, inputs=1, outputs=1)
    with pytest.raises(ProblemError, match=r"^the model: got a NonlinearIOSystem, .*control\.linearize"):
        Problem.from_control(nonlinear, np.eye(1), np.eye(1))
    with pytest.raises(ProblemError, match=r"takes no argument 'maks' \(the plant is the model's\)"):
        Problem.from_control(named_model([0, 0]), Q, R, maks=[[1, 0, 0, 0, 0]])
    with pytest.raises(ProblemError, match=r"takes the sample time from the models .* control\.c2d\(sys, 0\.05\)"):
        Problem.from_control(named_model([0, 0]), Q, R, dt=0.05)  # would read continuous matrices as sampled
    with pytest.raises(ProblemError, match=r"one model is one design point of weight 1"):
        Problem.from_control(named_model([0, 0]), Q, R, weights=[1.0])
    with pytest.raises(ProblemError, match=r"the family's weights are its PointSet's"):
        Problem.from_control(named_model, Q, R, points=ref.points, weights=ref.weights)
    with pytest.raises(ProblemError, match=r"needs at least one model"):
        Problem.from_control([], Q, R)


def test_from_control_names_the_model_that_differs_from_the_others():
    ref = rpv_problem(4)
    Q, R = ref.Q, ref.R
    small = control.ss(-np.eye(2), np.ones((2, 1)), np.eye(2), 0)
    with pytest.raises(DimensionError, match=r"^model 2 has 2 states, 1 inputs, 2 outputs; model 0 has 5 states"):
        Problem.from_control([named_model([0, 0]), named_model([0.1, 0]), small], Q, R)
    sampled = control.c2d(named_model([0, 0]), 0.05)
    with pytest.raises(ProblemError, match=r"^model 1 has dt = 0\.05 but model 0 has continuous"):
        Problem.from_control([named_model([0, 0]), sampled], Q, R)
    other = control.c2d(named_model([0, 0]), 0.1)
    with pytest.raises(ProblemError, match=r"^model 1 has dt = 0\.1 but model 0 has dt = 0\.05"):
        Problem.from_control([sampled, other], Q, R)
    renamed = control.ss(rpv_lateral.A0, rpv_lateral.B, np.eye(5), 0, inputs=["aileron"], outputs=STATES)
    with pytest.raises(ProblemError, match=r"^model 1's input labels \['aileron'\] differ from model 0's"):
        Problem.from_control([named_model([0, 0]), renamed], Q, R, state_names=STATES)
    # names given override the models' own
    p = Problem.from_control([named_model([0, 0]), renamed], Q, R, input_names=["u"], state_names=STATES)
    assert p.input_names == ("u",)


def test_a_family_that_goes_wrong_at_some_point_names_the_point():
    ref = rpv_problem(4)
    Q, R = ref.Q, ref.R
    bad_w = tuple(ref.points.w[2])

    def returning(value):
        return lambda w: value if tuple(w) == bad_w else named_model(w)

    cases = [
        (np.eye(5), ProblemError, r": expected a control\.StateSpace; got ndarray"),
        (control.tf([1.0], [1.0, 1.0]), ProblemError, r": got a control\.TransferFunction"),
        (named_model([0, 0], D=np.ones((5, 1))), ProblemError, r" has a direct feedthrough"),
        (
            control.c2d(named_model([0, 0]), 0.05),
            ProblemError,
            r": the model.s sample time is dt = 0\.05 but the family.s is continuous",
        ),
        (control.ss(-np.eye(2), np.ones((2, 1)), np.eye(2), 0), DimensionError, r": the model has 2 states"),
    ]
    for value, kind, message in cases:
        with pytest.raises(kind, match=rf"^the model at point 2 \(w = \[[^\]]+\]\){message}"):
            Problem.from_control(returning(value), Q, R, points=ref.points)

    def raising(w):
        raise RuntimeError("no data")

    with pytest.raises(ProblemError, match=r"^the model at point 0 .*: the model function raised RuntimeError: no"):
        Problem.from_control(raising, Q, R, points=ref.points)
    # on the post-check's envelope grid: the point is named by its coordinates
    middle = ref.envelope.to_w(np.array([[357.5, 28_000.0]]))[0]  # a grid point, not a design point

    def off_the_points(w):
        return np.eye(5) if np.allclose(w, middle) else named_model(w)

    p = Problem.from_control(off_the_points, Q, R, points=ref.points, envelope=ref.envelope, q_repair="keep")
    with pytest.raises(
        ProblemError,
        match=r"post-check grid point 358 kt, 28,000 ft \(5 of 9\): the model: expected a control\.StateSpace",
    ):
        design(p, DesignSpec(checks=Checks(grid=3)))
