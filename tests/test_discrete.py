"""Discrete-time plants: the Stein equation, the unit circle, the sampled RPV (issue 9, item 4)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from mecc_nlp import MeccWarning, OptionError, Plant, PointSet, Problem, ProblemError, design
from mecc_nlp.analysis.verify import build_result
from mecc_nlp.forms.discrete import discretize, zoh
from mecc_nlp.lq.cost import evaluate, spectral_abscissa
from mecc_nlp.lq.lyapunov import EigLyapunov
from mecc_nlp.scenarios import compleib, rpv_lateral

from .helpers import METHODS, cli_json, rpv_design, rpv_problem


def sampled_rpv(points=9, feedback=None, dt=0.05):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        return rpv_lateral.problem(points=points, feedback=feedback, dt=dt)


@pytest.mark.parametrize("method", METHODS)
def test_full_state_at_one_point_is_the_discrete_riccati_optimum(method):
    p = sampled_rpv(points=1)
    A, B = p.A[0], p.B[0]
    P = solve_discrete_are(A, B, p.Q, p.R)
    K = np.linalg.solve(p.R + B.T @ P @ B, B.T @ P @ A)
    res = design(p, method=method)
    assert res.success
    assert res.fun == pytest.approx(np.trace(P @ p.X0), rel=1e-9)
    assert_allclose(res.gain, K, rtol=1e-6, atol=1e-9)


def test_newton_and_bfgs_agree_in_discrete_time():
    p = sampled_rpv(9, "p,r")
    exact = design(p, method="reduced", options={"hessian": "exact"})
    bfgs = design(p, method="reduced", options={"hessian": "bfgs"})
    assert exact.solver_stats["hessian"] == "exact" and design(p).solver_stats["hessian"] == "exact"  # auto
    assert exact.success and bfgs.success and exact.fun == pytest.approx(bfgs.fun, rel=1e-9)
    assert exact.nit < bfgs.nit


def test_nlp_and_gradient_agree_on_the_sampled_rpv_from_the_same_start():
    p = sampled_rpv(9, "p,r")
    g = design(p, method="gradient")
    n = design(p, method="nlp", start=np.array(g.start["gain"]))
    r = design(p, method="reduced")
    assert g.success and n.success and r.success
    assert n.fun == pytest.approx(g.fun, rel=1e-8) and r.fun == pytest.approx(g.fun, rel=1e-8)
    assert_allclose(n.gain, g.gain, rtol=1e-5)
    assert n.fun == pytest.approx(14535.245, rel=1e-6)  # measured at dt = 0.05 s


def test_the_sampled_design_approaches_the_continuous_one_as_dt_shrinks():
    Jc = rpv_design(9).fun
    J = [design(sampled_rpv(9, dt=dt), method="gradient").fun for dt in (0.2, 0.05, 0.01)]
    assert J[0] > J[1] > J[2] > Jc  # the rectangle rule's error, O(dt)
    assert J[2] == pytest.approx(Jc, rel=0.005)
    assert (J[1] - Jc) / (J[2] - Jc) == pytest.approx(5.0, rel=0.1)  # dt / 5 -> error / 5


def test_the_stein_cost_is_the_sum_of_the_sampled_costs():
    # independent of any Lyapunov solver: sum_k Tr(Ac'^k M Ac^k X0), by repeated products
    p = sampled_rpv(4, "p,r")
    C = design(p, method="reduced").gain
    Ac, M = p.closed_loop(C), p.closed_loop_weight(C)
    total = 0.0
    for i in range(p.n_points):
        P, Ji = np.eye(5), 0.0
        for _ in range(20_000):
            Ji += np.trace(P.T @ M[i] @ P @ p.X0)
            P = Ac[i] @ P
        total += p.weights[i] * Ji
    assert evaluate(p, C).cost == pytest.approx(total, rel=1e-9)


def test_batched_stein_solves_match_scipy():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 4, 4))
    A *= 0.9 / np.abs(np.linalg.eigvals(A)).max(axis=1)[:, None, None]  # spectral radius 0.9
    E = EigLyapunov(A, discrete=True)
    assert E.stable()
    M = rng.standard_normal((4, 4))
    M = M @ M.T
    X = E.solve(M)
    Y = E.solve_transposed(M)
    for i in range(6):
        assert_allclose(X[i], solve_discrete_lyapunov(A[i], M), rtol=1e-10, atol=1e-12)
        assert_allclose(Y[i], solve_discrete_lyapunov(A[i].T, M), rtol=1e-10, atol=1e-12)


def scalar(a, dt=0.1):
    # x[k+1] = a x[k] + u[k], y = x, two design points a and a + 0.1
    return Problem(Plant(lambda w: np.array([[w[0]]]), np.eye(1)), np.eye(1), np.eye(1), np.eye(1),
                   PointSet([[a], [a + 0.1]]), dt=dt)  # fmt: skip


def test_stability_is_the_unit_circle():
    p = scalar(1.2)
    # closed loop a - k: stable iff |a - k| < 1 at both points (1.2 and 1.3)
    assert (spectral_abscissa(p, np.array([[0.5]])) < 0).all()  # 0.7, 0.8
    assert spectral_abscissa(p, np.array([[2.25]]))[0] > 0  # -1.05 at 1.2: outside the circle
    res = build_result(p, np.array([[2.25]]), status="optimal", message="x", method="nlp", nit=0)
    assert not res.success and "|z| = 1.05 >= 1" in res.message
    assert spectral_abscissa(p, np.array([[0.5]]))[0] == pytest.approx(np.log(0.7) / 0.1)
    res = design(p)
    assert res.success and np.all(np.abs(np.linalg.eigvals(p.closed_loop(res.gain))) < 1)


def test_a_discrete_compleib_model_gets_the_discrete_h2_norm():
    from mecc_nlp.forms.h2 import h2_norm_squared

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = compleib.problem(model="AC5")
    assert p.discrete and p.dt == 1.0
    res = {m: design(p, method=m) for m in METHODS}
    assert all(r.success for r in res.values())
    J = res["gradient"].fun
    assert res["reduced"].fun == pytest.approx(J, rel=1e-8) and res["nlp"].fun == pytest.approx(J, rel=1e-8)
    M = compleib.model("AC5")
    assert J == pytest.approx(
        h2_norm_squared(M["A"], M["B1"], M["B"], M["C1"], M["C"], M["D12"], res["reduced"].gain, discrete=True),
        rel=1e-9,
    )


def test_zero_order_hold_of_an_integrator():
    Ad, Bd = zoh(np.zeros((1, 1)), np.ones((1, 1)), 0.5)
    assert Ad[0, 0] == pytest.approx(1.0) and Bd[0, 0] == pytest.approx(0.5)


def test_discrete_input_errors():
    with pytest.raises(ProblemError, match=r"dt must be a sample time > 0 in seconds \(None: continuous time\)"):
        scalar(0.5, dt=0.0)
    with pytest.raises(ProblemError, match="already discrete-time"):
        discretize(scalar(0.5), 0.1)
    with pytest.raises(ProblemError, match="dt must be a sample time in seconds; got 'fast'"):
        sampled_rpv(4, dt="fast")
    with pytest.raises(OptionError, match="damping constraints are continuous-time only for now"):
        design(scalar(0.5), method="nlp", options={"min_damping": 0.1})


def test_a_digital_autopilot_from_the_command_line(capsys):
    from mecc_nlp.cli import main

    assert main(["design", "rpv_lateral", "--points", "9", "--set", "dt=0.05", "--json", "-q"]) == 0
    obj = cli_json(capsys.readouterr().out)
    assert obj["problem"]["dt"] == 0.05 and obj["cost"] == pytest.approx(12128.205, rel=1e-6)
    assert obj["postcheck"]["ok"] if "ok" in obj["postcheck"] else obj["success"]
    assert rpv_problem(4).dt is None


def test_time_responses_of_a_sampled_loop_step_at_the_sample_rate():
    from mecc_nlp.analysis.response import simulate

    p = sampled_rpv(9)
    res = design(p, method="reduced")
    w = rpv_lateral.omega(400.0, 25_000.0)[None, :]
    sim = simulate(p, res.gain, w, step="phi=0.1", feedforward="trim", t_final=60.0)
    assert np.allclose(np.diff(sim["t"]), 0.05)  # one row per sample
    x = sim["x"][0]
    Ad = p.plant.at(w[0])[0] - p.plant.at(w[0])[1] @ res.gain @ p.plant.at(w[0])[2]
    assert_allclose(x[1] - Ad @ x[0], x[2] - Ad @ x[1])  # x[k+1] = Acl x[k] + f, f constant
    assert sim["y_steady"][0, 3] == pytest.approx(0.1, rel=1e-9)  # trimmed: phi settles on the command
    assert x[-1, 3] == pytest.approx(0.1, rel=1e-3)


def test_a_decay_constraint_on_the_sampled_rpv():
    # unconstrained at dt = 0.05, N = 9: max Re ln(z)/dt = -0.1549; the Stein certificate of
    # exp(alpha dt) Ac imposes |z| <= exp(-alpha dt) at every design point
    p = sampled_rpv(9)
    free = design(p, method="reduced")
    res = design(p, method="nlp", options={"decay": 0.2})
    assert res.success and res.status == "optimal"
    assert res.spectral_abscissa.max() <= -0.2
    assert np.abs(res.eigenvalues).max() <= np.exp(-0.2 * 0.05)
    assert res.postcheck.meets_spec and res.postcheck.spec.min_decay == 0.2  # verified on the 101 x 101 grid
    assert free.fun < res.fun < 1.02 * free.fun  # measured 12,272.8 against 12,128.2
