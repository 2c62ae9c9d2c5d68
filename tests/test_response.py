"""Closed-loop time responses: exact against the matrix exponential, the command, errors."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from mecc_nlp import ProblemError
from mecc_nlp.analysis.response import command, initial_state, simulate, summary, trim
from mecc_nlp.cli import EXIT_INPUT, EXIT_OK, main
from mecc_nlp.scenarios import rpv_lateral

from .helpers import rpv_design, strict_json_loads

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")


def test_simulation_is_the_matrix_exponential():
    res = rpv_design(4)
    p, C = res.problem, res.gain
    x0 = initial_state(p, "phi=0.1,v=2")
    w = rpv_lateral.omega(290.0, 36_000.0)[None, :]
    sim = simulate(p, C, w, x0, t_final=5.0, steps=50)
    A, B, H = p.plant.at(w[0])
    assert_allclose(sim["x"][0, -1], expm((A - B @ C @ H) * 5.0) @ x0, rtol=1e-9, atol=1e-12)
    assert_allclose(sim["u"][0], -(C @ H @ sim["x"][0].T).T, rtol=1e-12)
    with pytest.raises(ProblemError, match="unknown state 'theta' in the initial condition; the states are: v, p"):
        initial_state(p, "theta=1")


def test_response_command_shows_the_lqr_instability(tmp_path, capsys):
    argv = ["response", "rpv_lateral", "--gain", "lqr", "--gain=-0.01163,0.09010,1.4628,0.03126,0.1081"]
    argv += ["--at", "290,36000", "--initial", "phi=0.1", "--time", "30", "--out", str(tmp_path)]
    assert main(argv) == EXIT_OK
    out = capsys.readouterr().out
    assert "LQR at 290 kt, 36,000 ft" in out and "given at 290 kt, 36,000 ft" in out
    data = strict_json_loads((tmp_path / "response.json").read_text(), "response")
    x = np.array(data["x"])
    # the LQR's oscillation grows at the unstable corner; the paper's N = 25 gain (Table 1) decays
    assert np.abs(x[0, -200:, 3]).max() > np.abs(x[0, 200:400, 3]).max()
    assert np.abs(x[1, -200:, 3]).max() < 0.01 * 0.1
    pytest.importorskip("matplotlib")
    assert (tmp_path / "response.png").stat().st_size > 10_000
    assert main(["response", "rpv_lateral", "--gain", "lqr", "--at", "500,36000", "--initial", "phi=0.1"]) == EXIT_INPUT
    assert "lies outside the envelope" in capsys.readouterr().err


def test_a_trimmed_roll_step_settles_on_the_command_at_the_plants_equilibrium():
    res = rpv_design(25)
    p, C = res.problem, res.gain
    w = np.asarray(p.envelope.to_w(np.array(rpv_lateral.FLIGHT_CONDITIONS)))
    r = command(p, "phi=0.1")
    xs, us = trim(p, w, r)
    A, B, _ = p.plant.stack(w)
    assert_allclose(np.einsum("inm,im->in", A, xs) + np.einsum("inm,im->in", B, us), 0.0, atol=1e-12)
    assert_allclose(xs[:, 3], 0.1)
    sim = simulate(p, C, w, step=r, feedforward="trim", t_final=120.0, steps=1200)
    assert_allclose(sim["x_steady"], xs, rtol=1e-9, atol=1e-12)  # the loop's equilibrium is the trim
    assert_allclose(sim["x"][:, -1], xs, atol=1e-5)  # and it gets there (slowest Re about -0.14)
    assert_allclose(sim["u"][:, -1], us, atol=1e-6)


def test_a_roll_step_through_the_gain_alone_settles_short_of_the_command():
    res = rpv_design(25)
    p, C = res.problem, res.gain
    w = rpv_lateral.omega(400.0, 25_000.0)[None, :]
    sim = simulate(p, C, w, step="phi=0.1", t_final=60.0, steps=600)
    A, B, H = p.plant.at(w[0])
    yc = np.array([0, 0, 0, 0.1, 0])
    expected = np.linalg.solve(A - B @ C @ H, -B @ C @ yc)
    assert_allclose(sim["x_steady"][0], expected, rtol=1e-10)
    ratio = sim["y_steady"][0, 3] / 0.1
    assert 0.1 < ratio < 0.5  # the yaw-rate and sideslip feedback fight the steady turn
    _, rows = summary(p, sim, ["MDEC"])
    assert rows[0][-3] == f"{ratio:.4g}"


def test_step_commands_that_cannot_work_are_refused():
    p = rpv_design(25, "v,p,r").problem
    C = rpv_design(25, "v,p,r").gain
    w = rpv_lateral.omega(400.0, 25_000.0)[None, :]
    with pytest.raises(ProblemError, match="does not feed back phi, so a command on it cannot enter"):
        simulate(p, C, w, step="phi=0.1")
    assert np.isfinite(simulate(p, C, w, step="phi=0.1", feedforward="trim")["x_steady"]).all()
    with pytest.raises(ProblemError, match=r"as many commanded outputs as inputs \(1\); got 2 \(p, phi\)"):
        simulate(p, C, w, step="phi=0.1,p=0.1", feedforward="trim")
    with pytest.raises(ProblemError, match="unknown output 'theta' in the step command"):
        command(p, "theta=1")
    with pytest.raises(ProblemError, match="feedforward must be one of none, trim"):
        simulate(p, C, w, step="phi=0.1", feedforward="exact")


def test_response_command_steps_the_roll_angle(tmp_path, capsys):
    argv = ["response", "rpv_lateral", "--gain=-0.01163,0.09010,1.4628,0.03126,0.1081", "--at", "400,25000"]
    argv += ["--step", "phi=0.1", "--feedforward", "trim", "--time", "40", "--out", str(tmp_path), "--quiet"]
    assert main(argv) == EXIT_OK
    captured = capsys.readouterr()
    assert "steady phi/cmd" in captured.out and captured.err == ""  # --quiet: no 'wrote' line
    data = strict_json_loads((tmp_path / "response.json").read_text(), "response")
    assert data["command"]["phi"] == 0.1 and data["feedforward"] == "trim"
    assert abs(data["x_steady"][0][3] - 0.1) < 1e-12
    bad = ["response", "rpv_lateral", "--gain", "lqr", "--at", "400,25000"]
    assert main(bad + ["--step", "v=1"]) == EXIT_INPUT
    assert "defines no command on v; it defines: phi" in capsys.readouterr().err
    assert main(bad) == EXIT_INPUT
    assert "needs --initial" in capsys.readouterr().err


def test_simulate_refuses_bad_steps_and_times():
    from mecc_nlp.analysis.response import MAX_STEPS, plan_steps, simulate
    from mecc_nlp.studies.baseline import nominal_lqr

    from .helpers import rpv_problem

    p = rpv_problem(points=4)
    C = nominal_lqr(p).judged_gain
    w = p.points.w[:1]
    for t in (float("inf"), float("nan"), 0.0, -1.0, "abc"):
        with pytest.raises(ProblemError, match="simulated time"):
            simulate(p, C, w, "phi=0.1", t_final=t)
    for steps in (0, -3, 2.5, True, MAX_STEPS + 1):
        with pytest.raises(ProblemError, match="steps"):
            simulate(p, C, w, "phi=0.1", steps=steps)
    with pytest.raises(ProblemError, match="budget"):
        plan_steps(p, [C], w, 1e7)
    for x0 in ([np.nan, 0, 0, 0, 0], {"phi": np.inf}, [1e200, 0, 0, 0, 0]):
        with pytest.raises(ProblemError, match="finite value"):
            simulate(p, C, w, x0)
    sim = simulate(p, C, w, "phi=0.1", t_final=1.0, steps=10)  # an explicit grid is kept
    assert len(sim["t"]) == 11
