"""The cross weight, the H2 form, and COMPleib's plants (issue 9, items 1 and 2)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_are

from mecc_nlp import MeccWarning, ProblemError, ScenarioError, design
from mecc_nlp.forms.h2 import h2_norm_squared, h2_problem
from mecc_nlp.lq.cost import evaluate
from mecc_nlp.scenarios import compleib

from .helpers import METHODS, cli_json


def cl_problem(model, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)  # singular X0 = B1 B1' is expected here
        return compleib.problem(model=model, **kw)


def random_h2(seed: int, n=4, m=2, ny=3, nw=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) - 2.5 * np.eye(n)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((ny, n))
    B1 = rng.standard_normal((n, nw))
    C1 = np.vstack([rng.standard_normal((n, n)), np.zeros((m, n))])
    D12 = np.vstack([0.5 * rng.standard_normal((n, m)), np.eye(m)])  # C1'D12 != 0: a cross weight
    return A, B1, B, C1, C, D12


@pytest.mark.parametrize("seed", range(5))
def test_the_h2_form_is_the_closed_loop_h2_norm(seed):
    A, B1, B, C1, C, D12 = random_h2(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)  # nw = 2 < n: X0 singular
        p = h2_problem(A, B1, B, C1, C, D12)
    assert p.cross is not None and np.linalg.matrix_rank(p.X0) == 2
    rng = np.random.default_rng(100 + seed)
    for _ in range(5):
        K = 0.2 * rng.standard_normal((2, 3))
        assert evaluate(p, K).cost == pytest.approx(h2_norm_squared(A, B1, B, C1, C, D12, K), rel=1e-10)


def test_the_three_methods_agree_with_a_cross_weight():
    A, B1, B, C1, C, D12 = random_h2(7, nw=4)
    p = h2_problem(A, B1, B, C1, C, D12)
    res = {m: design(p, method=m) for m in METHODS}
    assert all(r.success for r in res.values()), {m: r.message for m, r in res.items()}
    ref = res["gradient"]
    for m in ("reduced", "nlp"):
        assert res[m].fun == pytest.approx(ref.fun, rel=1e-8)
        assert_allclose(res[m].gain, ref.gain, rtol=1e-4, atol=1e-6)
    assert ref.fun == pytest.approx(h2_norm_squared(A, B1, B, C1, C, D12, ref.gain), rel=1e-10)


@pytest.mark.parametrize("model", ["AC16", "DIS4"])
@pytest.mark.parametrize("method", METHODS)
def test_full_state_compleib_designs_are_the_riccati_optimum(model, method):
    # C = I in these two: static output feedback is state feedback, and the optimum is
    # the LQR gain of (A, B, Q, R, N), K = R^-1 (B'P + N'), with cost Tr(P X0)
    p = cl_problem(model)
    assert np.array_equal(p.H[0], np.eye(p.n_states))
    assert (p.cross is not None) == (model == "DIS4")  # DIS4's default weights have a cross term
    A, B = p.A[0], p.B[0]
    N = np.zeros((p.n_states, p.n_inputs)) if p.cross is None else p.cross
    P = solve_continuous_are(A, B, p.Q, p.R, s=N)
    K = np.linalg.solve(p.R, B.T @ P + N.T)
    res = design(p, method=method)
    assert res.success
    assert res.fun == pytest.approx(np.trace(P @ p.X0), rel=1e-9)
    assert_allclose(res.gain, K, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("method", METHODS)
def test_levine_athans_example_has_its_analytic_optimum(method):
    # NN2 (Levine and Athans, IEEE TAC 15(1), 1970, 44-48): x1' = x2, x2' = -x1 + u, y = x2,
    # z = (x1, u), X0 = I. With u = -k y the closed loop is [[0, 1], [-1, -k]] (stable for
    # k > 0) and eq. (7) with M = diag(1, k^2) gives S = [[a, 1/2], [1/2, c]],
    # c = (1 + k^2) / (2k), a = c + k/2, so J(k) = Tr S = 1/k + 3k/2: minimal at
    # k = sqrt(2/3), J = 2 sqrt(3/2) = sqrt(6). COMPleib's K = -k.
    p = cl_problem("NN2")
    res = design(p, method=method)
    assert res.success
    assert res.fun == pytest.approx(np.sqrt(6.0), rel=1e-10)
    assert res.gain[0, 0] == pytest.approx(np.sqrt(2.0 / 3.0), rel=1e-7)
    assert compleib.compleib_gain(res.gain)[0, 0] == pytest.approx(-np.sqrt(2.0 / 3.0), rel=1e-7)


AGREE = ["AC15", "AC17", "HE1", "NN8", "REA2", "DIS2", "NN4"]


@pytest.mark.parametrize("model", AGREE)
def test_nlp_and_gradient_agree_on_compleib(model):
    p = cl_problem(model)
    g = design(p, method="gradient")
    n = design(p, method="nlp", start=np.array(g.start["gain"]))  # from the same start
    assert g.success and n.success, (g.message, n.message)
    assert n.fun == pytest.approx(g.fun, rel=1e-7)


@pytest.mark.slow
def test_the_wec_multi_model_set_is_one_gain_for_three_operating_points():
    p = cl_problem("WEC")
    assert p.n_points == 3 and p.name == "COMPleib WEC1,WEC2,WEC3"
    res = {m: design(p, method=m) for m in METHODS}
    assert all(r.success for r in res.values())
    J = res["gradient"].fun
    for m in ("reduced", "nlp"):
        assert res[m].fun == pytest.approx(J, rel=1e-8)
    # the mean squared H2 norm of the three loops, each checked independently
    per = [h2_norm_squared(A, compleib.model("WEC1")["B1"], p.B[0], compleib.model("WEC1")["C1"], p.H[0],
                           compleib.model("WEC1")["D12"], res["reduced"].gain) for A in p.A]  # fmt: skip
    assert np.mean(per) == pytest.approx(J, rel=1e-9)
    # one gain for three plants costs more than each plant's own optimum
    own = [design(cl_problem(w), method="reduced").fun for w in ("WEC1", "WEC2", "WEC3")]
    assert J > np.mean(own)
    assert all(pc < jc for pc, jc in zip(own, res["reduced"].per_point_cost))


def test_compleib_models_the_method_cannot_treat_are_refused_with_the_reason():
    with pytest.raises(ProblemError, match=r"COMPleib model AC4: D11 != 0 \(largest \|D11\| = 0.25\)"):
        compleib.problem(model="AC4")
    with pytest.raises(ProblemError, match=r"COMPleib model AC4: D11 != 0 .* is not in the range of D12"):
        compleib.problem(model="AC4")
    with pytest.raises(ProblemError, match=r"COMPleib model AC12: R = D12'D12 is singular"):
        compleib.problem(model="AC12")
    with pytest.raises(ProblemError, match="the set AC5,AC15 mixes continuous- and discrete-time models"):
        compleib.problem(model="AC5,AC15")
    with pytest.raises(ProblemError, match=r"AC1: R = D12'D12 is singular \(rank 2 of 3 inputs\)"):
        compleib.problem(model="AC1")
    with pytest.raises(ProblemError, match="COMPleib models WEC1 and AC15 differ in B1"):
        compleib.problem(model="WEC1,AC15")
    with pytest.raises(ScenarioError, match=r"unknown COMPleib model 'AC151' \(did you mean 'AC15'"):
        compleib.problem(model="AC151")
    with pytest.raises(ProblemError, match="unknown output 'y9' in feedback; the outputs are: y1, y2, y3"):
        compleib.problem(model="AC15", feedback="y1,y9")
    assert compleib.status("AC4").startswith("COMPleib model AC4: D11 != 0")
    assert compleib.status("AC15") == "ok"


def test_h2_problem_input_errors():
    A, B1, B, C1, C, D12 = random_h2(0)
    with pytest.raises(ProblemError, match="is not in the range of D12"):
        h2_problem(A, B1, B, C1, C, D12, D11=np.ones((C1.shape[0], B1.shape[1])))
    with warnings.catch_warnings():  # in discrete time a feedthrough is a constant share of the norm
        warnings.simplefilter("ignore", MeccWarning)
        assert h2_problem(A, B1, B, C1, C, D12, D11=np.ones((C1.shape[0], B1.shape[1])), dt=0.1).cost_offset == 12
    with pytest.raises(ProblemError, match="supported in discrete time; in continuous time"):
        from mecc_nlp import Plant, Problem
        from mecc_nlp.model.disturbance import Disturbance

        Problem(Plant(A, B, C), C1.T @ C1, D12.T @ D12, B1 @ B1.T, disturbance=Disturbance(B1, np.ones((3, 2))))
    with pytest.raises(ProblemError, match="give either per-model matrices"):
        h2_problem([A, A], B1, B, C1, C, D12, points=object())
    with pytest.raises(ProblemError, match="R = D12'D12 is singular"):
        h2_problem(A, B1, B, C1, C, np.zeros_like(D12))


def test_compleib_data_keeps_its_source_note():
    meta = compleib.meta()
    assert meta["compleib_version"].startswith("1.1")
    assert meta["source_commit"] and meta["sha256_of_source_file"]
    assert "u = +K y" in meta["sign_convention"]
    assert len(compleib.names()) == 60


def test_partial_output_feedback_on_a_compleib_model():
    p = cl_problem("AC15", feedback="y1,y3")
    assert p.mask.tolist() == [[True, False, True], [True, False, True]]
    res = design(p)
    assert res.success and np.all(res.gain[:, 1] == 0)
    assert res.fun > design(cl_problem("AC15")).fun


def test_compleib_from_the_command_line(capsys):
    from mecc_nlp.cli import EXIT_INPUT, main

    assert main(["design", "compleib", "--set", "model=NN2", "--json", "-q"]) == 0
    obj = cli_json(capsys.readouterr().out)
    assert obj["cost"] == pytest.approx(np.sqrt(6.0), rel=1e-10) and obj["problem"]["model"] == "NN2"
    assert main(["design", "compleib", "--set", "model=AC4", "-q"]) == EXIT_INPUT
    assert "COMPleib model AC4: D11 != 0" in capsys.readouterr().err
    assert main(["design", "compleib", "--set", "model"]) == EXIT_INPUT
    assert "--set takes KEY=VALUE (e.g. model=AC15); got 'model'" in capsys.readouterr().err


def test_one_model_typed_as_nested_lists_is_one_model():
    p = h2_problem([[0.0, 1.0], [-1.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]], [[0.0], [1.0]], [[1.0, 0.0], [0.0, 0.0]],
                   [[0.0, 1.0]], [[0.0], [1.0]])  # fmt: skip
    assert p.n_points == 1 and p.n_states == 2  # NN2, typed in
    assert design(p).fun == pytest.approx(np.sqrt(6.0), rel=1e-10)


def _noisy_h2(seed: int):
    """A random H2 plant with measurement noise on two of its three outputs (D21 != 0) and a
    feedthrough D11 = D12 F in the range of D12 (a finite norm is reachable)."""
    A, B1, B, C1, C, D12 = random_h2(seed, nw=3)
    rng = np.random.default_rng(100 + seed)
    D21 = np.zeros((3, 3))
    D21[1, 2] = 0.7  # noise w3 on y2 and y3
    D21[2, 2] = -0.4
    F = np.zeros((2, 3))
    F[:, 2] = rng.standard_normal(2) * 0.3  # K D21 = F: a feedthrough K can cancel
    return A, B1, B, C1, C, D12, D12 @ F, D21


@pytest.mark.parametrize("seed", range(3))
def test_with_measurement_noise_the_cost_is_the_closed_loop_h2_norm_for_gains_of_finite_norm(seed):
    A, B1, B, C1, C, D12, D11, D21 = _noisy_h2(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(A, B1, B, C1, C, D12, D11=D11, D21=D21)
    assert p.structured and p.n_free == 4  # K D21 = F: two equations on the six entries
    ref = design(p, method="reduced")
    assert ref.success
    K = ref.gain
    assert_allclose(D11 - D12 @ K @ D21, 0, atol=1e-12)  # the design's loop has no feedthrough
    rng = np.random.default_rng(seed)
    x0 = p.gains.theta(K)
    for _ in range(4):  # random gains in the constraint's set near the optimum
        Kr = p.gains.gain(x0 + 0.05 * rng.standard_normal(x0.shape) * np.abs(x0).max())
        J = evaluate(p, Kr).cost
        if np.isfinite(J):
            assert J == pytest.approx(h2_norm_squared(A, B1, B, C1, C, D12, Kr, D11=D11, D21=D21), rel=1e-9)
    off = K + 1e-3  # off the set: white noise reaches z, the norm is infinite
    assert h2_norm_squared(A, B1, B, C1, C, D12, off, D11=D11, D21=D21) == np.inf
    for m in ("nlp", "gradient"):
        other = design(p, method=m)
        assert other.success and other.fun == pytest.approx(ref.fun, rel=1e-7), m


def test_compleib_models_with_measurement_noise_are_designed_or_refused_with_the_forced_gain():
    from mecc_nlp.forms.h2 import ForcedGain

    p = compleib.problem(model="AC7")  # K D21 = 0 leaves one gain entry
    res = {m: design(p, method=m) for m in METHODS}
    assert all(r.success for r in res.values())
    costs = [r.fun for r in res.values()]
    assert max(costs) - min(costs) <= 1e-9 * min(costs)
    M = compleib.model("AC7")
    K = res["reduced"].gain
    assert h2_norm_squared(M["A"], M["B1"], M["B"], M["C1"], M["C"], M["D12"], K, D11=M["D11"], D21=M["D21"]) == (
        pytest.approx(res["reduced"].fun, rel=1e-9)
    )
    with pytest.raises(ForcedGain, match=r"EB1: .*forces every entry of the gain \(K = 0\).*stable, its squared H2"):
        compleib.problem(model="EB1")
    try:
        compleib.problem(model="EB1")
    except ForcedGain as exc:  # the open loop's norm, independently
        E = compleib.model("EB1")
        ol = h2_norm_squared(E["A"], E["B1"], E["B"], E["C1"], E["C"], E["D12"], np.zeros((1, 1)), D21=E["D21"])
        assert exc.stable and not exc.gain.any() and exc.h2 == pytest.approx(ol, rel=1e-12)
    with pytest.raises(ForcedGain, match=r"AC8: .*\(K = 0\).*the open loop is unstable"):
        compleib.problem(model="AC8")


def test_in_discrete_time_a_feedthrough_adds_its_constant_to_the_norm_and_changes_no_design():
    from scipy.signal import cont2discrete

    A, B1, B, C1, C, D12 = random_h2(3)
    dt = 0.1
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(4), np.zeros((4, 2))), dt)
    B1d = cont2discrete((A, B1, np.eye(4), np.zeros((4, 2))), dt)[1]
    D11 = np.random.default_rng(0).standard_normal((C1.shape[0], B1.shape[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(Ad, B1d, Bd, C1, C, D12, D11=D11, dt=dt)
        p0 = h2_problem(Ad, B1d, Bd, C1, C, D12, dt=dt)
    assert p.cost_offset == pytest.approx(np.sum(D11**2))
    res = {m: design(p, method=m) for m in METHODS}
    ref = design(p0, method="reduced")
    for m, r in res.items():
        assert r.success, (m, r.message)
        assert r.fun == pytest.approx(ref.fun + np.sum(D11**2), rel=1e-9)
        assert_allclose(r.gain, ref.gain, rtol=1e-5, atol=1e-8)
    K = res["reduced"].gain
    assert res["reduced"].fun == pytest.approx(
        h2_norm_squared(Ad, B1d, Bd, C1, C, D12, K, D11=D11, discrete=True), rel=1e-9
    )


def _noisy_discrete(seed: int = 0):
    """Three sampled models (A and B differ) with measurement noise and a feedthrough."""
    from scipy.signal import cont2discrete

    A, B1, B, C1, C, D12 = random_h2(seed, nw=3)
    rng = np.random.default_rng(seed)
    dt = 0.2
    As, Bs = [], []
    for k in range(3):
        Ak = A + 0.3 * k * rng.standard_normal(A.shape)
        Bk = B * (1 + 0.2 * k)
        Ad, Bd, *_ = cont2discrete((Ak, Bk, np.eye(4), np.zeros((4, 2))), dt)
        As.append(Ad)
        Bs.append(Bd)
    D21 = 0.3 * rng.standard_normal((3, 3))
    D11 = 0.2 * rng.standard_normal((C1.shape[0], 3))
    return As, 0.5 * B1, Bs, C1, C, D12, D11, D21, dt


def test_a_disturbance_through_the_measurement_in_discrete_time_is_the_closed_loop_h2_norm_by_every_method():
    from mecc_nlp.methods.reduced import ReducedCost

    As, B1, Bs, C1, C, D12, D11, D21, dt = _noisy_discrete()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(As, B1, Bs, C1, C, D12, D11=D11, D21=D21, dt=dt)
    assert p.disturbance is not None
    res = {m: design(p, method=m) for m in METHODS}
    for m, r in res.items():
        assert r.success, (m, r.message)
    K = res["reduced"].gain
    ind = np.mean([h2_norm_squared(A, B1, B, C1, C, D12, K, D11=D11, D21=D21, discrete=True) for A, B in zip(As, Bs)])
    for m, r in res.items():
        assert r.fun == pytest.approx(ind, rel=1e-9), m
    # the gradient and the reduced method's exact Hessian against central differences
    cost = ReducedCost(p)
    x = cost.x_of(K * 0.9)
    J, g, Hm = cost(x, 2)
    h = 1e-6
    fd_g = np.array([(cost(x + h * e) - cost(x - h * e)) / (2 * h) for e in np.eye(x.size)])
    assert_allclose(g, fd_g, rtol=1e-5, atol=1e-7 * np.abs(g).max())
    fd_H = np.array([(cost(x + h * e, 1)[1] - cost(x - h * e, 1)[1]) / (2 * h) for e in np.eye(x.size)])
    assert_allclose(Hm, fd_H, rtol=1e-4, atol=1e-6 * np.abs(Hm).max())
    ev = evaluate(p, K * 0.9, gradient=True)  # the unscaled gradient too
    fd = np.zeros_like(K)
    for i in range(K.shape[0]):
        for j in range(K.shape[1]):
            E = np.zeros_like(K)
            E[i, j] = 1e-6
            fd[i, j] = (evaluate(p, K * 0.9 + E).cost - evaluate(p, K * 0.9 - E).cost) / 2e-6
    assert_allclose(ev.gradient, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())


def test_the_compleib_models_with_discrete_measurement_noise_are_designed():
    for name in ("REA4", "DIS5"):
        p = compleib.problem(model=name)
        M = compleib.model(name)
        res = {m: design(p, method=m) for m in METHODS}
        assert all(r.success for r in res.values()), name
        K = res["reduced"].gain
        ind = h2_norm_squared(
            M["A"], M["B1"], M["B"], M["C1"], M["C"], M["D12"], K, D11=M["D11"], D21=M["D21"], discrete=True
        )
        for r in res.values():
            assert r.fun == pytest.approx(ind, rel=1e-9)


def test_the_command_line_reports_a_forced_gain_as_the_design_or_as_no_stabilizing_gain(capsys):
    from mecc_nlp.cli import EXIT_NOT_STABILIZING, EXIT_OK, main

    assert main(["design", "compleib", "--set", "model=EB1", "--json", "-q"]) == EXIT_OK
    obj = cli_json(capsys.readouterr().out)
    E = compleib.model("EB1")
    ol = h2_norm_squared(E["A"], E["B1"], E["B"], E["C1"], E["C"], E["D12"], np.zeros((1, 1)), D21=E["D21"])
    assert obj["success"] and obj["method"] == "forced" and obj["gain"] == [[0.0]]
    assert obj["cost"] == pytest.approx(ol, rel=1e-12)
    assert main(["design", "compleib", "--set", "model=AC8", "-q"]) == EXIT_NOT_STABILIZING
    assert "the open loop is unstable, so no gain gives a finite H2 norm" in capsys.readouterr().out


def test_a_mode_the_finite_norm_constraint_hides_is_named_as_the_reason_no_gain_stabilizes():
    # TF2: the integrators at 0 are seen only through y1, whose measurement is noisy; K D21 = 0 takes
    # y1 out of the feedback, so no gain of finite norm moves them (a proof, not a failed search)
    res = design(compleib.problem(model="TF2"), method="reduced")
    assert res.status == "not_stabilizing"
    assert "can stabilize design point 0" in res.message
    assert "the mode 0 is not seen by the outputs the gain structure lets the gain use" in res.message
