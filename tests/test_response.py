"""Closed-loop time responses: exact against the matrix exponential, the command, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from mecc_nlp import ProblemError
from mecc_nlp.cli import EXIT_INPUT, EXIT_OK, main
from mecc_nlp.response import initial_state, simulate
from mecc_nlp.scenarios import rpv_lateral

from .helpers import rpv_design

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
    data = json.loads((tmp_path / "response.json").read_text())
    x = np.array(data["x"])
    # the LQR's oscillation grows at the unstable corner; the paper's N = 25 gain (Table 1) decays
    assert np.abs(x[0, -200:, 3]).max() > np.abs(x[0, 200:400, 3]).max()
    assert np.abs(x[1, -200:, 3]).max() < 0.01 * 0.1
    pytest.importorskip("matplotlib")
    assert (tmp_path / "response.png").stat().st_size > 10_000
    assert main(["response", "rpv_lateral", "--gain", "lqr", "--at", "500,36000", "--initial", "phi=0.1"]) == EXIT_INPUT
    assert "lies outside the envelope" in capsys.readouterr().err
