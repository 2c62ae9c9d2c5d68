"""Gain scheduling over the envelope (issue 17, item 2): C(sigma) = sum_j phi_j(sigma) C_j."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mecc_nlp import OptionError, Plant, PointSet, Problem, ProblemError, design
from mecc_nlp.analysis.postcheck import pointwise_lqr_bound
from mecc_nlp.forms.schedule import Schedule, design_scheduled, scheduled_problem
from mecc_nlp.lq.cost import lqr_gain
from mecc_nlp.scenarios import rpv_lateral

from .helpers import cli_json, rpv_problem

METHODS = ("nlp", "reduced", "gradient")


def test_a_constant_basis_is_the_constant_design():
    p = rpv_problem(9)
    const = design(p, method="reduced")
    for m in METHODS:
        res = design_scheduled(p, Schedule(["airspeed", "altitude"], degree=0), method=m)
        assert res.success, (m, res.message)
        assert res.fun == pytest.approx(const.fun, rel=1e-9)
        assert_allclose(res.schedule.at([300.0, 25_000.0]), const.gain, rtol=1e-5, atol=1e-9)


def _affine_optimum_family():
    # H(w) = I / (1 + w/2): the pointwise optimal output gain is K_LQR (1 + w/2), affine in w
    rng = np.random.default_rng(7)
    A = rng.standard_normal((3, 3)) - 1.5 * np.eye(3)
    B = rng.standard_normal((3, 2))
    plant = Plant(A, B, H=lambda w: np.eye(3) / (1.0 + 0.5 * w[0]))
    pts = PointSet(np.linspace(-1, 1, 5)[:, None])
    return Problem(plant, np.eye(3), np.eye(2), np.eye(3), pts), lqr_gain(A, B, np.eye(3), np.eye(2)), A, B


def test_a_family_whose_pointwise_optimum_is_affine_is_recovered_exactly_by_an_affine_schedule():
    from scipy.linalg import solve_continuous_are

    p, K, A, B = _affine_optimum_family()
    lqr_cost = float(np.trace(solve_continuous_are(A, B, np.eye(3), np.eye(2))))
    const = design(p, method="reduced")
    assert const.fun > lqr_cost * (1 + 1e-3)  # a constant gain cannot follow 1 + w/2
    for m in METHODS:
        res = design_scheduled(p, Schedule(["w1"], degree=1), method=m)
        assert res.success, (m, res.message)
        assert res.fun == pytest.approx(lqr_cost, rel=1e-9), m
        for w in (-1.0, 0.3, 1.0):
            assert_allclose(res.schedule.at([w]), K * (1 + 0.5 * w), rtol=1e-5, atol=1e-8)


def test_the_scheduled_rpv_design_is_stable_on_the_grid_between_the_lqr_bound_and_the_constant_gain():
    p = rpv_problem(9)
    bound = pointwise_lqr_bound(p).value
    res = design_scheduled(p, Schedule(["airspeed", "altitude"], degree=1))
    assert res.success and res.postcheck.meets_spec and res.postcheck.n_points == 101 * 101
    const = res.constant.envelope_cost.value
    assert bound < res.envelope_cost.value < const
    dq = design_scheduled(
        p, Schedule(["dynamic_pressure"], degree=1, functions=rpv_lateral.schedule_functions()), method="reduced"
    )
    assert dq.success and bound < dq.envelope_cost.value < const
    d = res.to_dict()["schedule"]
    assert d["basis"] == ["1", "airspeed", "altitude"] and len(d["coefficients"]) == 3


def test_the_structure_applies_to_every_coefficient():
    p = rpv_problem(4, feedback="p,r,phi").derive(ties=[((0, "p"), (0, "r"), 0.5)])
    res = design_scheduled(p, Schedule(["airspeed"], degree=1), method="reduced")
    assert res.success
    for Cj in res.schedule.coefficients:
        assert Cj[0, 0] == 0.0 and Cj[0, 4] == 0.0  # v and delta_a not fed back, in every coefficient
        assert Cj[0, 1] == pytest.approx(0.5 * Cj[0, 2], rel=1e-12)


@pytest.mark.parametrize(
    "kw, error, words",
    [
        ({"variables": ["speed"]}, OptionError, "unknown scheduling variable 'speed'"),
        ({"variables": ["airspeed"], "degree": -1}, OptionError, "degree must be a whole number >= 0"),
        ({"variables": ["airspeed"], "degree": 1.5}, OptionError, "degree must be a whole number"),
        ({"variables": ["airspeed", "airspeed"]}, OptionError, "names a variable twice"),
        ({"variables": ["airspeed", "altitude"], "degree": 12}, OptionError, "basis functions (at most 64)"),
        ({"variables": []}, OptionError, "must be names"),
        ({"variables": ["airspeed"], "basis": 3}, OptionError, "basis must be a callable"),
    ],
)
def test_a_bad_schedule_is_refused_with_a_message(kw, error, words):
    with pytest.raises(error) as e:
        scheduled_problem(rpv_problem(4), Schedule(**kw))
    assert words in str(e.value)


def test_a_schedule_on_a_variable_that_does_not_vary_or_with_fixed_values_is_refused():
    p = rpv_problem(4)
    flat = p.with_points(PointSet(p.points.w[:1].repeat(2, axis=0), None, p.points.coords[:1].repeat(2, axis=0),
                                  p.points.coord_names, p.points.coord_units))  # fmt: skip
    with pytest.raises(ProblemError, match="takes one value over the design points"):
        scheduled_problem(flat, Schedule(["airspeed"]))
    with pytest.raises(ProblemError, match="not fixed values or equations with a non-zero"):
        scheduled_problem(p.derive(fixed={(0, "phi"): 0.3}), Schedule(["airspeed"]))


def test_the_command_line_designs_a_schedule_and_reports_its_coefficients(capsys):
    from mecc_nlp.cli import EXIT_INPUT, EXIT_OK, main

    code = main(["design", "rpv_lateral", "--points", "9", "--schedule", "airspeed,altitude", "--json", "-q"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_OK and obj["success"]
    sch = obj["schedule"]
    assert sch["basis"] == ["1", "airspeed", "altitude"] and sch["ranges"] == [[290.0, 425.0], [20000.0, 36000.0]]
    assert obj["envelope_cost"] < sch["constant_design"]["envelope_cost"]
    assert main(["design", "rpv_lateral", "--points", "9", "--schedule", "dynamic_pressure", "-q"]) == EXIT_OK
    out = capsys.readouterr().out
    assert "scheduled gain: affine in dynamic_pressure" in out and "phi_j" in out
    assert main(["design", "rpv_lateral", "--points", "9", "--schedule", "speed", "-q"]) == EXIT_INPUT
    assert "unknown scheduling variable 'speed'" in capsys.readouterr().err
    assert (
        main(["design", "rpv_lateral", "--points", "9", "--schedule", "airspeed", "--order", "1", "-q"]) == EXIT_INPUT
    )
    assert "--schedule and --order do not go together" in capsys.readouterr().err


def test_check_and_response_take_a_scheduled_gain_file(tmp_path, capsys):
    import json

    from mecc_nlp.cli import EXIT_INPUT, EXIT_OK, main

    path = tmp_path / "sch.json"
    assert main(["design", "rpv_lateral", "--points", "9", "--schedule", "airspeed", "--json", "-q"]) == EXIT_OK
    designed = cli_json(capsys.readouterr().out)
    path.write_text(json.dumps(designed))
    assert main(["check", "rpv_lateral", "--points", "9", "--gain", str(path), "--schedule", "airspeed", "--json"]) == 0
    checked = cli_json(capsys.readouterr().out)
    assert checked["cost"] == pytest.approx(designed["cost"], rel=1e-12)
    assert checked["envelope_cost"] == pytest.approx(designed["envelope_cost"], rel=1e-12)
    argv = ["response", "rpv_lateral", "--gain", str(path), "--schedule", "airspeed", "--at", "300,25000"]
    assert main([*argv, "--initial", "p=0.1", "-q"]) == EXIT_OK
    assert "peak |p|" in capsys.readouterr().out
    assert main(["check", "rpv_lateral", "--gain", str(path), "-q"]) == EXIT_INPUT
    assert "it is a scheduled gain (affine in airspeed): give the same --schedule" in capsys.readouterr().err


def test_the_python_control_export_of_a_schedule_closes_the_loop_with_the_gain_there():
    pytest.importorskip("control")
    from mecc_nlp.forms.interop import closed_loops

    p = rpv_problem(9)
    res = design_scheduled(p, Schedule(["airspeed", "altitude"], degree=1), method="reduced")
    at = np.array([[310.0, 22_000.0]])
    sys = closed_loops(res.problem, res.gain, at=at)[0]
    A, B, H = p.plant.stack(p.envelope.parameters(at))
    assert_allclose(sys.A, A[0] - B[0] @ res.schedule.at(at[0]) @ H[0], rtol=1e-12, atol=1e-12)


def test_a_schedule_evaluated_outside_its_range_is_warned_of():
    import warnings

    from mecc_nlp import MeccWarning

    p = rpv_problem(9)
    res = design_scheduled(p, Schedule(["airspeed"], degree=1), method="reduced")
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeccWarning)
        res.schedule.at([425.0, 20_000.0])  # on the edge: no warning
    with pytest.warns(MeccWarning, match=r"outside the range it was designed over: airspeed = 500 \(range 290..425\)"):
        res.schedule.at([500.0, 20_000.0])
