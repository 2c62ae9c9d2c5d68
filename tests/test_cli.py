"""The mecc-nlp command: JSON output, exit codes, scenario loading, input errors."""

from __future__ import annotations

import json
import textwrap

import pytest

from mecc_nlp.cli import EXAMPLES, EXIT_FAILED, EXIT_INPUT, EXIT_NOT_STABILIZING, EXIT_OK, EXIT_SOLVER, exit_code, main

from .helpers import METHODS, cli_json, strict_json_loads

# Table 3 of the paper, row "p, r": printed cost 13,320; our converged optimum 13,312.25
# (both methods agree; tests/test_agreement.py).
P_R_COST = 13312.25


def run_json(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, cli_json(out.out), out.err


def test_design_json_has_the_documented_fields(capsys):
    code, obj, err = run_json(capsys, "design", "rpv_lateral", "--feedback", "p,r", "--json")
    assert code == EXIT_OK
    for key in ("success", "status", "message", "method", "cost", "gain", "per_point_cost", "iterations"):
        assert key in obj
    assert (
        obj["success"] is True and obj["status"] == "optimal" and obj["method"] == "nlp"
    )  # auto: the full-space NLP for the RPV (5 states)
    assert obj["choice"].startswith("auto: the full-space NLP (5 states and 2 free gains")
    assert obj["cost"] == pytest.approx(P_R_COST, rel=1e-6)
    assert obj["gain_columns"] == ["v", "p", "r", "phi", "delta_a"]
    row = obj["gain"][0]
    assert row[0] == 0.0 and row[3] == 0.0 and row[4] == 0.0  # not fed back: exactly zero
    assert len(obj["per_point_cost"]) == 25
    assert any("indefinite by rounding" in w for w in obj["warnings"])


def test_design_gradient_method_and_text_report(capsys):
    code = main(["design", "rpv_lateral", "--points", "4", "--method", "gradient"])
    out = capsys.readouterr().out
    assert code == EXIT_OK
    assert "SUCCESS [optimal] by gradient" in out
    assert "closed-loop eigenvalues" in out
    assert "290" in out and "36,000" in out  # the design points are listed in physical units


def test_isa_atmosphere_is_named_in_the_result(capsys):
    code, obj, _ = run_json(capsys, "design", "rpv_lateral", "--points", "4", "--atmosphere", "isa", "--json")
    assert code == EXIT_OK
    assert obj["problem"]["atmosphere"] == "isa"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["design", "rpv_lateral", "--feedback", "v,x"], "unknown state 'x' in feedback; the states are: v, p, r"),
        (["design", "rpv_lateral", "--points", "10"], "perfect square"),
        (["design", "no_such_scenario"], "unknown scenario 'no_such_scenario'; available: compleib, rpv_lateral"),
        (["design", "missing_file.py"], "does not exist"),
    ],
)
def test_bad_input_exits_2_with_a_message(capsys, argv, message):
    assert main(argv) == EXIT_INPUT
    assert message in capsys.readouterr().err


USER_SCENARIO = """
import numpy as np
from mecc_nlp import Plant, PointSet, Problem

def problem(*, points=None):
    # a double integrator whose damping varies: x'' = -w x' + u, full state measured
    w = np.linspace(0.5, 1.5, 3 if points is None else points)
    A = lambda wi: np.array([[0.0, 1.0], [0.0, -wi[0]]])
    return Problem(Plant(A, np.array([[0.0], [1.0]])), np.eye(2), np.eye(1), np.eye(2), PointSet(w[:, None]))
"""


def test_scenario_from_a_file_path(tmp_path, capsys):
    f = tmp_path / "my_plant.py"
    f.write_text(USER_SCENARIO)
    code, obj, _ = run_json(capsys, "design", str(f), "--points", "4", "--json")
    assert code == EXIT_OK and obj["success"] is True
    assert len(obj["per_point_cost"]) == 4


def test_option_the_scenario_does_not_take_is_an_error(tmp_path, capsys):
    f = tmp_path / "my_plant.py"
    f.write_text(USER_SCENARIO)
    assert main(["design", str(f), "--atmosphere", "isa"]) == EXIT_INPUT
    assert "does not take option atmosphere; it takes: points" in capsys.readouterr().err


def test_scenario_file_that_fails_shows_its_own_traceback(tmp_path, capsys):
    f = tmp_path / "broken.py"
    f.write_text(
        textwrap.dedent("""
        import numpy as np

        def helper():
            raise RuntimeError("typo in my matrices")

        helper()
    """)
    )
    assert main(["design", str(f)]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "failed to import: RuntimeError: typo in my matrices" in err
    assert "broken.py" in err and "in helper" in err  # the user's frames, not ours


def test_no_stabilizing_gain_exits_3(capsys):
    # feedback on r alone cannot stabilize the 25 design points (docs/rpv.md: best abscissa about +0.08)
    code = main(["design", "rpv_lateral", "--feedback", "r", "--json"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_NOT_STABILIZING
    assert obj["success"] is False and obj["status"] == "not_stabilizing"
    assert "was found that stabilizes the 25 design points" in obj["message"]


def test_design_json_carries_the_postcheck(capsys):
    code, obj, _ = run_json(capsys, "design", "rpv_lateral", "--points", "4", "--grid", "21", "--json")
    assert code == EXIT_OK
    pc = obj["postcheck"]
    assert pc["meets_spec"] is True and pc["grid"] == [21, 21] and pc["unstable_fraction"] == 0.0
    assert set(pc["max_real_eig_at"]) == {"airspeed", "altitude"}


def test_design_that_fails_the_postcheck_spec_exits_1(capsys):
    code, obj, _ = run_json(capsys, "design", "rpv_lateral", "--points", "4", "--check-damping", "0.2", "--json")
    assert code == EXIT_FAILED
    assert obj["status"] == "postcheck_failed" and obj["postcheck"]["meets_spec"] is False


def test_check_lqr_reports_the_unstable_corner(capsys):
    code, obj, _ = run_json(capsys, "check", "rpv_lateral", "--gain", "lqr", "--json")
    assert code == EXIT_FAILED
    assert obj["postcheck"]["max_real_eig_at"] == {"airspeed": 290.0, "altitude": 36000.0}
    assert 0 < obj["postcheck"]["unstable_fraction"] < 0.01


def test_check_a_given_gain_and_a_gain_file(tmp_path, capsys):
    # Table 1 of the paper, row N = 25 (signs restored): stable over the envelope
    code, obj, _ = run_json(capsys, "check", "rpv_lateral", "--gain=-0.01163,0.09010,1.4628,0.03126,0.1081", "--json")
    assert code == EXIT_OK and obj["postcheck"]["meets_spec"] is True
    assert obj["cost"] == pytest.approx(11_411, rel=0.01)  # the paper's J for that gain, on our model
    f = tmp_path / "design.json"
    code, obj, _ = run_json(capsys, "design", "rpv_lateral", "--feedback", "p,r", "--json")
    f.write_text(json.dumps(obj))
    code, obj2, _ = run_json(capsys, "check", "rpv_lateral", "--feedback", "p,r", "--gain", str(f), "--json")
    assert code == EXIT_OK and obj2["cost"] == pytest.approx(obj["cost"], rel=1e-12)
    assert main(["check", "rpv_lateral", "--gain", "1,2"]) == EXIT_INPUT
    assert "gain must be 1x5 (m x m'); got 1x2" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_end_to_end(tmp_path, capsys):
    out = tmp_path / "repro"
    code = main(["reproduce", "--out", str(out), "--grid", "41"])
    text = capsys.readouterr().out
    assert code == EXIT_OK
    assert "Table 1" in text and "Table 2" in text and "Table 3" in text
    data = strict_json_loads((out / "tables.json").read_text(), "reproduction")
    assert [r["N"] for r in data["table1"]] == [4, 9, 16, 25, 36, 49, 64, 81, 100]
    assert all(r["success"] and r["postcheck"]["meets_spec"] for r in data["table1"] + data["table3"])
    table3 = ["p", "p,r", "p,phi", "v,p", "v,p,r", "v,p,phi", "p,r,phi", "v,p,r,phi"]
    assert [r["feedback"] for r in data["table3"]] == table3
    assert len(data["table2"]) == 5
    assert data["lqr"]["postcheck"]["meets_spec"] is False and data["lqr"]["cost"] is None
    assert "does not stabilize" in data["lqr"]["cost_note"]
    # Table 2 LQR eigenvalues agree with the printed ones to about two significant digits
    for row in data["table2"]:
        assert row["lqr"]["max_abs_diff"] < 0.02
    md = (out / "tables.md").read_text()
    assert md.count("|") > 100 and "## Table 3" in md
    pytest.importorskip("matplotlib")
    for name in ("stability_map.png", "margin_map.png", "table2_eigenvalues.png", "cost_vs_n.png"):
        assert (out / name).stat().st_size > 10_000


def test_every_subcommand_has_help_with_an_example_and_the_common_options(capsys):
    for name, example in EXAMPLES.items():
        with pytest.raises(SystemExit) as stop:
            main([name, "--help"])
        assert stop.value.code == 0
        out = capsys.readouterr().out
        assert "example:" in out and example.split(" --")[0] in out and "--quiet" in out
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.startswith("mecc-nlp 0.")


def test_exit_codes_follow_the_status():
    from types import SimpleNamespace as R

    assert exit_code(R(success=True, status="optimal")) == EXIT_OK
    assert exit_code(R(success=False, status="postcheck_failed")) == EXIT_FAILED
    assert exit_code(R(success=False, status="verification_failed")) == EXIT_FAILED
    assert exit_code(R(success=False, status="not_stabilizing")) == EXIT_NOT_STABILIZING
    for status in ("iteration_limit", "time_limit", "infeasible", "inaccurate", "solver_error"):
        assert exit_code(R(success=False, status=status)) == EXIT_SOLVER


@pytest.mark.parametrize("method", METHODS)
def test_design_json_is_byte_identical_across_runs_but_for_timings(method, capsys):
    outs = []
    for _ in range(2):
        code, obj, _ = run_json(capsys, "design", "rpv_lateral", "--points", "4", "--method", method, "--json")
        assert code == EXIT_OK and set(obj["timings"]) >= {"start", "solve", "postcheck"}
        obj.pop("timings")  # wall times live there and only there
        outs.append(json.dumps(obj, sort_keys=True))
    assert outs[0] == outs[1]
