"""The command line under bad input and faulty output (issue 16): points files and densities,
gain files, responses, output locations, Ipopt options, scenarios that misbehave, strict JSON,
quiet runs, interrupts.

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py`` (same form: what is wrong, and the
tests that check it, "module::test" or a test of this module by name).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mecc_nlp import OptionError, cli, design
from mecc_nlp.cli import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, main

from .helpers import cli_json, rpv_problem, strict_json_loads

REPO = Path(__file__).resolve().parents[1]

KINDS: list[tuple[str, list[str]]] = [
    (
        "--density ignored with --rule file (equal weights, the JSON saying the density)",
        [
            "test_faults_cli::test_density_weighs_a_points_file_without_weights",
            "test_faults_cli::test_weight_column_and_density_are_refused_together",
        ],
    ),
    (
        "a points file of one column read as one point (or a three-row one as point + weight)",
        ["test_faults_cli::test_points_file_is_read_two_dimensional"],
    ),
    ("a UTF-8 BOM in a points file taken for a header", ["test_faults_cli::test_points_file_with_a_bom_is_read"]),
    (
        "a response sampled at a fixed number of steps (peaks missed at long horizons, NaN tables, MemoryError)",
        [
            "test_faults_cli::test_response_grid_follows_the_fastest_mode",
            "test_faults_cli::test_response_refuses_times_and_values_it_cannot_simulate",
            "test_faults_cli::test_response_names_given_twice_or_all_zero_are_refused",
            "test_response::test_simulate_refuses_bad_steps_and_times",
        ],
    ),
    (
        "a gain file designed for another problem (dt, states, structure) checked silently",
        [
            "test_faults_cli::test_gain_file_for_another_problem_is_refused_or_warned",
            "test_faults_cli::test_gain_files_of_other_kinds_are_refused_with_their_reason",
        ],
    ),
    (
        "--out naming a file or an unwritable folder, or a full standard output (traceback, or after the compute)",
        [
            "test_faults_cli::test_out_that_is_a_file_or_unwritable_is_refused_before_computing",
            "test_faults_cli::test_full_standard_output_is_one_line_exit_2",
            "test_faults_cli::test_out_that_names_no_folder_is_refused",
        ],
    ),
    (
        "an Ipopt option unknown, of the wrong type or out of range (CasADi RuntimeError)",
        [
            "test_faults_cli::test_bad_ipopt_options_are_refused_before_the_solve",
            "test_faults_cli::test_ipopt_values_this_ipopt_cannot_use_are_refused",
        ],
    ),
    (
        "a scenario whose problem() raises, returns a non-Problem or no states, or whose to_w raises or gives NaN",
        [
            "test_faults_cli::test_misbehaving_scenarios_are_named_with_their_file",
            "test_faults_cli::test_scenario_files_that_exit_or_do_not_parse",
        ],
    ),
    (
        "a scenario given as a directory, a wrong-case name (file scenarios named by a hash)",
        ["test_faults_cli::test_scenario_names_directories_and_case_hints"],
    ),
    (
        "--gain over 255 characters (OSError) or with ragged rows",
        ["test_faults_cli::test_gain_text_too_long_or_ragged_is_an_input_error"],
    ),
    (
        "--density module:function that is malformed or not a density (traceback)",
        ["test_faults_cli::test_density_that_is_not_a_density_is_refused"],
    ),
    (
        "a density name wrong in its case or spelling (no hint); the direct RPV's JSON saying density null",
        ["test_faults_cli::test_density_names_get_a_hint_and_every_rpv_scenario_records_its_density"],
    ),
    ("--set values left as strings ('got '9'')", ["test_faults_cli::test_set_values_are_typed_like_their_flag"]),
    (
        "-q letting library warnings through; figures written mode 0600",
        [
            "test_faults_cli::test_quiet_silences_library_warnings",
            "test_faults_cli::test_written_files_have_a_normal_mode",
        ],
    ),
    (
        "Ctrl-C during an Ipopt solve swallowed (the run finished with exit 0)",
        [
            "test_faults_cli::test_interrupt_inside_ipopt_is_raised_again",
            "test_faults_cli::test_ctrl_c_during_a_design_exits_130",
        ],
    ),
    (
        "JSON with NaN or Infinity (refinement, response.json, convergence)",
        [
            "test_faults_cli::test_every_json_the_cli_writes_is_strict",
            "test_faults_cli::test_strict_json_nulls_non_finite",
        ],
    ),
    ("the CLI docstring's exit codes out of date", ["test_faults_cli::test_docstring_lists_the_exit_codes"]),
    (
        "library output (Ipopt's log with --ipopt print_level=5) mixed into --json's standard output",
        ["test_faults_cli::test_json_output_holds_only_the_json_while_ipopt_prints"],
    ),
    (
        "a closed standard output (>&-: AttributeError traceback) or a broken pipe (exit 1, 'failed its check')",
        ["test_faults_cli::test_closed_stdout_or_a_broken_pipe_is_a_message_and_exit_2"],
    ),
    (
        "the LQR baseline designed at w = 0 of a family in physical coordinates (airspeed 0 kt: Riccati error)",
        ["test_faults_cli::test_lqr_baseline_of_a_family_in_physical_coordinates"],
    ),
    (
        "convergence taking a bad option or N for a skipped row (exit 1), a repeated N or rule designed twice",
        ["test_faults_cli::test_convergence_options_are_checked_not_skipped"],
    ),
    (
        "a convergence study whose designs find no gain (TypeError on the null gain; exit 2 for the figure)",
        ["test_faults_cli::test_convergence_of_a_structure_no_gain_stabilizes"],
    ),
    (
        "a points file separated by tabs, semicolons or spaces, a ragged row, binary content (numpy's words)",
        ["test_faults_cli::test_points_file_of_another_format_says_what_is_wrong"],
    ),
    (
        "a key given twice in --ipopt or --set, or by --set and its flag in a sweep (one taken silently)",
        ["test_faults_cli::test_a_key_given_twice_is_refused"],
    ),
    (
        "--refine --max-rounds 0 answered about 'add', an option the command line lacks",
        ["test_faults_cli::test_refine_rounds_are_named_by_their_flag"],
    ),
    (
        "an unexpected exception deep in the library on an extreme input (--set dt=1e-300: a traceback)",
        ["test_faults_cli::test_an_internal_error_is_one_line_not_a_traceback"],
    ),
]


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def _from_file(path) -> list[str]:
    """``design rpv_lateral`` on the points of a file."""
    return ["design", "rpv_lateral", "--rule", "file", "--points-file", str(path)]


def refused(capsys, *argv, message: str | None = None) -> str:
    code, out, err = run(capsys, *argv)
    assert code == EXIT_INPUT, err
    assert out == "", "nothing on stdout on an error"
    assert err.startswith("mecc-nlp: error: ") and "Traceback" not in err, err
    if message is not None:
        assert message in err, err
    return err


def _problem_of(*argv):
    args = cli._parser().parse_args(list(argv))
    return cli._problem(args)[0]


# ----------------------------------------------------------------------------- points files and densities


def test_density_weighs_a_points_file_without_weights(tmp_path):
    f = tmp_path / "two.csv"
    f.write_text("300,25000\n400,30000\n")
    p = _problem_of("design", "rpv_lateral", "--rule", "file", "--points-file", str(f), "--density", "cruise")
    from mecc_nlp.scenarios.rpv_lateral import cruise_density

    dens = cruise_density(np.array([[300.0, 25000.0], [400.0, 30000.0]]))
    assert np.allclose(p.weights, dens / dens.sum())  # not [0.5, 0.5]
    assert p.info["density"] == "cruise" and p.info["weights"] == "the density"
    p = _problem_of("design", "rpv_lateral", "--rule", "file", "--points-file", str(f))
    assert np.allclose(p.weights, [0.5, 0.5]) and "equal" in p.info["weights"]


def test_weight_column_and_density_are_refused_together(tmp_path, capsys):
    f = tmp_path / "w.csv"
    f.write_text("300,25000,1\n400,30000,3\n")
    refused(
        capsys,
        *_from_file(f),
        "--density",
        "cruise",
        message="has a weight column and --density weighs the points too",
    )
    p = _problem_of("design", "rpv_lateral", "--rule", "file", "--points-file", str(f))
    assert np.allclose(p.weights, [0.25, 0.75]) and p.info["weights"] == "the file's weight column"


def test_points_file_is_read_two_dimensional(tmp_path, capsys):
    one_col = tmp_path / "col.csv"
    one_col.write_text("300\n25000\n")
    refused(
        capsys,
        *_from_file(one_col),
        message="must have 2 columns (airspeed, altitude) or 3 (with a weight); got 1 (in 2 row(s)",
    )
    three = tmp_path / "three.csv"
    three.write_text("300\n25000\n1\n")
    refused(capsys, "design", "rpv_lateral", "--rule", "file", "--points-file", str(three), message="got 1 (in 3 row")
    row = tmp_path / "row.csv"
    row.write_text("300,25000\n")  # one row: one point
    p = _problem_of("design", "rpv_lateral", "--rule", "file", "--points-file", str(row))
    assert p.n_points == 1 and p.points.coords.tolist() == [[300.0, 25000.0]]
    row.write_text("300,25000,2\n")  # one row with its weight
    p = _problem_of("design", "rpv_lateral", "--rule", "file", "--points-file", str(row))
    assert p.n_points == 1 and p.weights.tolist() == [1.0]
    empty = tmp_path / "empty.csv"
    empty.write_text("# airspeed, altitude\n")
    refused(capsys, "design", "rpv_lateral", "--rule", "file", "--points-file", str(empty), message="holds no points")


def test_points_file_with_a_bom_is_read(tmp_path):
    f = tmp_path / "bom.csv"
    f.write_bytes(b"\xef\xbb\xbf300,25000\n400,30000\n")
    p = _problem_of("design", "rpv_lateral", "--rule", "file", "--points-file", str(f))
    assert p.points.coords.tolist() == [[300.0, 25000.0], [400.0, 30000.0]]
    f.write_bytes(b"\xef\xbb\xbf# airspeed,altitude\n300,25000\n")  # a BOM before a comment line too
    assert _problem_of("design", "rpv_lateral", "--rule", "file", "--points-file", str(f)).n_points == 1


def test_density_that_is_not_a_density_is_refused(tmp_path, capsys):
    refused(capsys, "design", "rpv_lateral", "--density", ":", message="neither a density's name nor module:function")
    refused(capsys, "design", "rpv_lateral", "--density", "os:", message="neither a density's name")
    refused(capsys, "design", "rpv_lateral", "--density", "no_such_module_xyz:f", message="could not be loaded")
    refused(capsys, "design", "rpv_lateral", "--density", "os:sep", message="is not a function")
    # importable and callable, but not a function of the coordinates
    err = refused(capsys, "design", "rpv_lateral", "--density", "os:getcwd")
    assert "rpv_lateral" in err and "getcwd" in err
    refused(capsys, "design", "rpv_lateral", "--rule", "sobol", "--density", "os:getcwd")
    f = tmp_path / "two.csv"
    f.write_text("300,25000\n400,30000\n")
    refused(
        capsys,
        *_from_file(f),
        "--density",
        "os:getcwd",
        message="density",
    )
    refused(capsys, "convergence", "rpv_lateral", "--density", ":", message="neither a density's name")


@pytest.mark.parametrize("scenario", ["rpv_lateral", "rpv_lateral_direct"])
def test_density_names_get_a_hint_and_every_rpv_scenario_records_its_density(scenario, capsys):
    for wrong in ("Cruise", "cruse"):
        refused(capsys, "design", scenario, "--points", "4", "--density", wrong, message="(did you mean 'cruise'?)")
    code, out, _ = run(capsys, "design", scenario, "--points", "4", "--density", "cruise", "--json", "-q")
    assert cli_json(out)["problem"]["density"] == "cruise"  # as the weights are: not null


def test_set_values_are_typed_like_their_flag(capsys):
    p = _problem_of("check", "rpv_lateral", "--gain", "lqr", "--set", "points=9")
    assert p.n_points == 9
    code, out, err = run(capsys, "check", "rpv_lateral", "--gain", "lqr", "--set", "points=9", "--json", "-q")
    assert cli_json(out)["problem"]["n_points"] == 9 and "got '9'" not in err
    refused(
        capsys,
        "design",
        "rpv_lateral",
        "--set",
        "points=abc",
        message="--set points=abc: points takes a whole number (as --points does)",
    )
    refused(capsys, "design", "rpv_lateral", "--set", "rule=gaus", message="did you mean 'gauss'?")
    refused(capsys, "design", "rpv_lateral", "--set", "atmosphere=ISA", message="did you mean 'isa'?")


# ----------------------------------------------------------------------------- responses


def test_response_grid_follows_the_fastest_mode():
    from mecc_nlp.analysis.response import plan_steps, simulate, summary
    from mecc_nlp.studies.baseline import nominal_lqr

    p = rpv_problem(points=4)
    C = nominal_lqr(p).judged_gain
    w = p.points.w[:1]
    short = simulate(p, C, w, "phi=0.1", t_final=10.0)
    long = simulate(p, C, w, "phi=0.1", t_final=2000.0)
    fastest = np.abs(np.linalg.eigvals(p.plant.stack(w)[0][0] - p.plant.stack(w)[1][0] @ C @ p.plant.stack(w)[2][0]))
    assert long["t"][1] <= 0.2 / fastest.max() * (1 + 1e-9)  # the step resolves the fastest mode
    assert plan_steps(p, [C], w, 10.0) >= 1000
    peaks = [np.abs(s["x"][0]).max(axis=0) for s in (short, long)]
    assert np.allclose(peaks[0], peaks[1], rtol=1e-3)  # the same peaks, not 1e-13 at a coarse grid
    head, rows = summary(p, long, ["lqr"])
    settle = float(rows[0][-1])
    assert 0 < settle < 20  # settles within seconds, not "100 s" (one coarse step)


def test_response_refuses_times_and_values_it_cannot_simulate(capsys, tmp_path):
    base = ["response", "rpv_lateral", "--gain", "lqr", "--at", "400,25000", "--points", "4"]
    refused(capsys, *base, "--initial", "phi=0.1", "--time", "100000", message="the budget is 1,000,000 steps")
    refused(capsys, *base, "--initial", "phi=0.1", "--time", "inf", message="finite and > 0")
    refused(capsys, *base, "--initial", "phi=0.1", "--time", "nan", message="finite and > 0")
    refused(capsys, *base, "--initial", "phi=0.1", "--time", "-1", message="finite and > 0")
    refused(capsys, *base, "--initial", "phi=nan", message="'phi' is nan: give a finite value")
    refused(capsys, *base, "--initial", "phi=1e308", message="magnitude at most 1e+100")
    refused(capsys, *base, "--step", "phi=inf", message="'phi' is inf")
    err = refused(capsys, *base, "--initial", "phi=0.1", "--set", "dt=0.05", "--time", "1e9", message="dt = 0.05 s")
    assert "budget" in err and "MemoryError" not in err
    # the refusal comes before anything is written
    refused(capsys, *base, "--initial", "phi=0.1", "--time", "inf", "--out", str(tmp_path / "r"))
    assert not list((tmp_path / "r").iterdir())


# ----------------------------------------------------------------------------- gains


def _gain_file(tmp_path, problem, C, **changes) -> Path:
    d = {"status": "optimal", "gain": np.asarray(C).tolist(), "problem": {**problem.describe(), **changes}}
    f = tmp_path / "design.json"
    f.write_text(json.dumps(d))
    return f


def test_gain_file_for_another_problem_is_refused_or_warned(tmp_path, capsys):
    from mecc_nlp.studies.baseline import nominal_lqr

    p = rpv_problem(points=4)
    C = nominal_lqr(p).judged_gain
    f = _gain_file(tmp_path, p, C, dt=0.05)  # designed sampled, checked on the continuous plant
    refused(
        capsys,
        "check",
        "rpv_lateral",
        "--points",
        "4",
        "--gain",
        str(f),
        message="was designed for sample time dt (None: continuous time) 0.05, but this problem has None",
    )
    sampled = _problem_of("check", "rpv_lateral", "--gain", "lqr", "--set", "dt=0.05", "--points", "4")
    f = _gain_file(tmp_path, sampled, C)
    refused(capsys, "check", "rpv_lateral", "--points", "4", "--gain", str(f), message="dt")
    code, out, err = run(
        capsys, "check", "rpv_lateral", "--points", "4", "--set", "dt=0.05", "--gain", str(f), "--json"
    )
    assert code in (0, 1) and cli_json(out)["problem"]["dt"] == 0.05
    f = _gain_file(tmp_path, p, C, scenario="compleib")
    refused(
        capsys, "check", "rpv_lateral", "--points", "4", "--gain", str(f), message="designed for scenario 'compleib'"
    )
    f = _gain_file(tmp_path, p, C, states=["a", "b", "c", "d", "e"])
    refused(capsys, "check", "rpv_lateral", "--points", "4", "--gain", str(f), message="designed for states")
    # another structure: a stated warning (the gain is checked as it is)
    f = _gain_file(tmp_path, p, C, mask=[[1, 1, 1, 0, 0]], feedback="v,p,r")
    code, out, err = run(capsys, "check", "rpv_lateral", "--points", "4", "--gain", str(f), "--json")
    assert code in (0, 1)
    assert any("designed for the feedback 'v,p,r'" in w for w in cli_json(out)["warnings"])


def test_gain_text_too_long_or_ragged_is_an_input_error(tmp_path, capsys):
    long = ",".join(["0.1"] * 120)  # 479 characters: too long for a file name
    refused(capsys, "check", "rpv_lateral", "--gain", long, message="gain must be 1x5")
    refused(capsys, "check", "rpv_lateral", "--gain", "x" * 300, message="is not 'lqr', a file, or numbers")
    refused(capsys, "check", "rpv_lateral", "--gain", "1,2,3;4,5", message="rows of different lengths (3, 2)")
    refused(capsys, "check", "rpv_lateral", "--gain", "1,2,nan,4,5", message="not a finite number")
    f = tmp_path / "ragged.json"
    f.write_text(json.dumps({"gain": [[1, 2, 3], [4, 5]]}))
    refused(capsys, "check", "rpv_lateral", "--gain", str(f), message="rows of different lengths")
    f.write_text(json.dumps({"gain": [["a", 2, 3, 4, 5]]}))
    refused(capsys, "check", "rpv_lateral", "--gain", str(f), message="holds 'a', not a number")
    f.write_text('{"gain": [[NaN, 0, 0, 0, 0]]}')
    refused(capsys, "check", "rpv_lateral", "--gain", str(f), message="holds a value that is not a finite number")
    f.write_text(json.dumps({"gain": None, "status": "not_stabilizing"}))
    refused(capsys, "check", "rpv_lateral", "--gain", str(f), message="holds no gain")


# ----------------------------------------------------------------------------- output


def test_out_that_is_a_file_or_unwritable_is_refused_before_computing(tmp_path, capsys, monkeypatch):
    import importlib

    a_file = tmp_path / "taken"
    a_file.write_text("x")
    reproduce = importlib.import_module("mecc_nlp.scenarios.rpv_reproduce")

    def never(**kw):
        raise AssertionError("computed before checking the output folder")

    monkeypatch.setattr(reproduce, "compute", never)
    refused(capsys, "reproduce", "--out", str(a_file), message="is a file, not a folder")
    refused(capsys, "reproduce", "--out", str(a_file / "sub"), message="cannot be written to")
    refused(capsys, "reproduce", "--out", "/proc/mecc-nlp-no-such-dir", message="cannot be written to")
    refused(capsys, "convergence", "rpv_lateral", "--points", "4", "--out", str(a_file), message="is a file")
    base = ["response", "rpv_lateral", "--gain", "lqr", "--at", "400,25000", "--initial", "phi=0.1", "--points", "4"]
    refused(capsys, *base, "--out", str(a_file), message="is a file, not a folder")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        refused(capsys, "reproduce", "--out", str(ro), message="cannot be written to")


def test_full_standard_output_is_one_line_exit_2():
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for argv in (["scenarios"], ["check", "rpv_lateral", "--gain", "lqr", "--points", "4", "--json", "-q"]):
        with open("/dev/full", "w") as full:
            r = subprocess.run(
                [sys.executable, "-m", "mecc_nlp.cli", *argv],
                stdout=full,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
                timeout=120,
            )
        assert r.returncode == EXIT_INPUT, r.stderr
        assert r.stderr.strip().splitlines() == ["mecc-nlp: error: could not write the output: No space left on device"]


# ----------------------------------------------------------------------------- Ipopt options


def test_bad_ipopt_options_are_refused_before_the_solve(capsys):
    base = ["design", "rpv_lateral", "--points", "4"]
    refused(capsys, *base, "--ipopt", "nosuchoption=1", message="unknown Ipopt option 'nosuchoption'")
    refused(capsys, *base, "--ipopt", "maxiter=5", message="did you mean 'max_iter'?")
    refused(capsys, *base, "--ipopt", "max_iter=-5", message="Ipopt option max_iter=-5 is not valid; valid range: 0 <=")
    refused(capsys, *base, "--ipopt", "max_iter=abc", message="max_iter takes a whole number")
    refused(capsys, *base, "--ipopt", "max_iter=2.5", message="max_iter takes a whole number")
    refused(capsys, *base, "--ipopt", "tol=abc", message="tol takes a number")
    refused(capsys, *base, "--ipopt", "mu_strategy=bogus", message="valid settings: monotone, adaptive")
    refused(capsys, *base, "--ipopt", "print_level=99", message="print_level")
    p = rpv_problem(points=4)
    for bad, words in (
        ({"nosuchoption": 1}, "unknown Ipopt option"),
        ({"max_iter": -5}, "max_iter=-5"),
        ({"max_iter": "abc"}, "whole number"),
        ({"tol": float("nan")}, "tol takes a number"),
        ({"tol": [1e-8]}, "tol takes a number"),
        ({"sb": True}, "a word"),
    ):
        with pytest.raises(OptionError, match=words):
            design(p, method="nlp", options={"ipopt": bad})
        with pytest.raises(OptionError, match=words):
            design(p, options={"ipopt": bad})
    res = design(p, method="nlp", options={"ipopt": {"max_iter": 200.0, "tol": 1e-9, "mu_strategy": "adaptive"}})
    assert design(p, method="nlp", options={"ipopt": {"sb": "yes"}}).success  # an undocumented option Ipopt has
    assert res.success  # valid options (a whole float for an integer option) still solve


# ----------------------------------------------------------------------------- scenarios


def _scenario(tmp_path, name: str, body: str) -> str:
    f = tmp_path / name
    f.write_text(textwrap.dedent(body))
    return str(f)


RPV_WITH_ENVELOPE = textwrap.dedent("""
    import dataclasses
    import numpy as np
    from mecc_nlp.scenarios import rpv_lateral as rpv

    def problem(**kw):
        p = rpv.problem(points=4)
        return p._replace(envelope=dataclasses.replace(p.envelope, to_w=to_w))
""")


def test_misbehaving_scenarios_are_named_with_their_file(tmp_path, capsys):
    cases = [
        ("returns_int.py", "def problem():\n    return 42\n", "returned int, not a mecc_nlp.Problem"),
        ("returns_none.py", "def problem():\n    pass\n", "returned NoneType, not a mecc_nlp.Problem"),
        (
            "raises.py",
            "def problem():\n    raise RuntimeError('boom')\n",
            "failed to build its problem: RuntimeError: boom",
        ),
        (
            "to_w_raises.py",
            RPV_WITH_ENVELOPE + "\ndef to_w(c):\n    raise ValueError('no w')\n",
            "its envelope's to_w failed on the envelope's points (airspeed, altitude): ValueError: no w",
        ),
        (
            "to_w_nan.py",
            RPV_WITH_ENVELOPE + "\ndef to_w(c):\n    return np.full((len(c), 2), np.nan)\n",
            "its envelope's to_w gave a non-finite parameter vector",
        ),
        (
            "to_w_shape.py",
            RPV_WITH_ENVELOPE + "\ndef to_w(c):\n    return np.zeros((1, 7))\n",
            "its envelope's to_w gave shape (1, 7) for 9 points",
        ),
        (
            "no_states.py",
            """
            import numpy as np
            from mecc_nlp import Plant, PointSet, Problem
            def problem():
                z = np.zeros((0, 0))
                return Problem(Plant(z, np.zeros((0, 1)), None), z, np.eye(1), z, PointSet(np.zeros((1, 1)), None))
            """,
            "the plant has 0 state(s) and 1 input(s); a design needs at least one of each",
        ),
    ]
    for name, body, words in cases:
        path = _scenario(tmp_path, name, body)
        for argv in (["design", path], ["check", path, "--gain", "lqr"]):
            code, out, err = run(capsys, *argv)
            assert code == EXIT_INPUT and out == "", (name, err)
            first = err.splitlines()[0]
            assert first.startswith(f"mecc-nlp: error: scenario '{name}'"), first
            assert words in first and "mecc_nlp_user_scenario" not in err
    # a file scenario's own input error is said with its name too
    path = _scenario(
        tmp_path,
        "bad_feedback.py",
        """
        from mecc_nlp.scenarios import rpv_lateral as rpv
        def problem(feedback=None):
            return rpv.problem(points=4, feedback="q,w")
        """,
    )
    refused(capsys, "design", path, message="scenario 'bad_feedback.py': unknown states")


def test_scenario_names_directories_and_case_hints(tmp_path, capsys):
    refused(capsys, "design", str(tmp_path), message="is a directory; give a scenario's .py file")
    refused(capsys, "design", str(tmp_path) + "/", message="is a directory")
    refused(capsys, "design", "rpv_lateral", "--feedback", "V,P", message="(did you mean 'v,p'?")
    refused(capsys, "design", "rpv_lateral", "--feedback", "v,P,r", message="(did you mean 'v,p,r'?")
    refused(capsys, "design", "compleib", "--set", "model=ac15", message="(did you mean 'AC15'?)")
    refused(capsys, "design", "RPV_lateral", message="(did you mean 'rpv_lateral'?)")
    path = _scenario(
        tmp_path,
        "opt.py",
        "from mecc_nlp.scenarios.rpv_lateral import problem as _p\n"
        "def problem(points=4):\n    return _p(points=points)\n",
    )
    refused(capsys, "design", path, "--set", "feedback=v", message="scenario 'opt.py' does not take option feedback")


# ----------------------------------------------------------------------------- quiet, modes, interrupts


def test_quiet_silences_library_warnings(tmp_path, capsys):
    path = _scenario(
        tmp_path,
        "noisy.py",
        """
        import sys
        import warnings
        import numpy as np
        from mecc_nlp.scenarios.rpv_lateral import problem as _p

        def problem(points=4):
            warnings.warn("a library's warning", UserWarning)
            warnings.warn("a deprecation", DeprecationWarning)
            np.log(np.zeros(1))  # numpy: divide by zero
            sys.stderr.write("CasADi - WARNING(a print of a library)\\n")
            return _p(points=points)
        """,
    )
    code, out, err = run(capsys, "check", path, "--gain", "lqr", "-q")
    assert code in (0, 1) and out and err == ""
    code, out, err = run(capsys, "check", path, "--gain", "lqr")
    assert err != ""  # not quiet: they show (or, under the test suite's warning filters, fail the run)
    # errors still print under -q
    refused(capsys, "check", path, "--gain", "1,2", "-q", message="gain must be 1x5")


def test_written_files_have_a_normal_mode(tmp_path):
    pytest.importorskip("matplotlib")
    from mecc_nlp.report.plots import new_figure, save_png
    from mecc_nlp.report.text import atomic_write

    old = os.umask(0o022)
    try:
        fig = new_figure(1, 1)
        save_png(fig, tmp_path / "f.png")
        atomic_write(tmp_path / "t.json", "{}")
    finally:
        os.umask(old)
    for name in ("f.png", "t.json"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name


def test_interrupt_inside_ipopt_is_raised_again():
    """CasADi catches a KeyboardInterrupt inside Ipopt and returns; the session raises it again."""
    import casadi as ca

    from mecc_nlp.methods.nlp.session import _interruptible

    class Interrupt(ca.Callback):  # Ctrl-C at Ipopt's first iteration
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("interrupt", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            n = ca.nlpsol_out(i)
            return ca.Sparsity.dense(2 if n in ("x", "lam_x") else (1 if n == "f" else 0), 1)

        def eval(self, arg):
            os.kill(os.getpid(), signal.SIGINT)
            return [0]

    cb = Interrupt()
    x = ca.MX.sym("x", 2)
    f = (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
    opts = {
        "ipopt": {"print_level": 0, "sb": "yes"},
        "print_time": False,
        "error_on_fail": False,
        "iteration_callback": cb,
    }
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": f}, opts)
    with pytest.raises(KeyboardInterrupt):
        with _interruptible():
            solver(x0=[-1.2, 1.0])
    assert solver.stats()["return_status"] != "Solve_Succeeded"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler or callable(signal.getsignal(signal.SIGINT))
    plain = ca.nlpsol("s", "ipopt", {"x": x, "f": f}, {k: v for k, v in opts.items() if k != "iteration_callback"})
    with _interruptible():  # no Ctrl-C: nothing raised
        plain(x0=[-1.2, 1.0])
    assert plain.stats()["return_status"] == "Solve_Succeeded"


@pytest.mark.slow
def test_ctrl_c_during_a_design_exits_130(tmp_path):
    """A design of about a minute, Ctrl-C after 4 s (inside Ipopt): exit 130, the interrupted message."""
    import time

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    argv = [
        "design",
        "rpv_lateral",
        "--points",
        "400",
        "--method",
        "nlp",
        "--ipopt",
        "tol=1e-14",
        "--ipopt",
        "max_iter=100000",
        "-q",
    ]
    p = subprocess.Popen(
        [sys.executable, "-m", "mecc_nlp.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    time.sleep(4.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == EXIT_INTERRUPTED, err
    assert "interrupted" in err and out == ""


# ----------------------------------------------------------------------------- strict JSON


def test_strict_json_nulls_non_finite():
    from mecc_nlp.report.text import strict_json

    text = strict_json({"a": float("inf"), "b": [np.nan, 1.0, np.float64(-np.inf)], "c": np.array([1.0, np.nan])})
    assert strict_json_loads(text) == {"a": None, "b": [None, 1.0, None], "c": [1.0, None]}
    with pytest.raises(ValueError):
        strict_json_loads('{"cost": Infinity}')


def test_every_json_the_cli_writes_is_strict(tmp_path, capsys):
    # design --json and check --json (a gain that does not stabilize: infinite costs)
    code, out, _ = run(capsys, "design", "rpv_lateral", "--points", "4", "--json", "-q")
    cli_json(out)
    code, out, _ = run(capsys, "check", "rpv_lateral", "--gain", "lqr", "--json", "-q", "--points", "4")
    cli_json(out)
    code, out, _ = run(capsys, "check", "rpv_lateral", "--gain", "0,0,0,0,0.0001", "--json", "-q", "--points", "4")
    cli_json(out)
    # response files, an unstable loop among them (no equilibrium: null, said why)
    r = tmp_path / "resp"
    code, out, err = run(
        capsys,
        "response",
        "rpv_lateral",
        "--gain",
        "lqr",
        "--gain",
        "0,0,0,0,0.0001",
        "--at",
        "290,36000",
        "--initial",
        "phi=0.1",
        "--time",
        "5",
        "--points",
        "4",
        "--out",
        str(r),
    )
    assert code == EXIT_OK, err
    data = strict_json_loads((r / "response.json").read_text(), "response")
    assert data["x_steady"][1] == [None] * 5 and "not asymptotically stable" in data["x_steady_note"]
    # convergence: the records printed and written
    c = tmp_path / "conv"
    code, out, _ = run(
        capsys,
        "convergence",
        "rpv_lateral",
        "--rules",
        "uniform",
        "--points",
        "4",
        "--json",
        "--out",
        str(c),
        "--no-figures",
        "-q",
    )
    strict_json_loads(out, "convergence")
    strict_json_loads((c / "convergence.json").read_text(), "convergence")
    # refinement: a record of a design with no finite cost is null with its note
    from mecc_nlp.studies import refine as refine_module

    res = design(rpv_problem(points=4), method="reduced")
    inf_res = dataclasses.replace(res, fun=float("inf"), status="not_stabilizing", success=False)
    original = refine_module.design
    try:
        refine_module.design = lambda *a, **k: inf_res
        out = refine_module.refine(rpv_problem(points=4))
    finally:
        refine_module.design = original
    rec = out.refinement[0]
    assert rec["cost"] is None and "not stabilized" in rec["cost_note"]
    strict_json_loads(cli.strict_json(out.refinement))
    code, out, _ = run(
        capsys,
        "design",
        "rpv_lateral",
        "--points",
        "4",
        "--refine",
        "--check-decay",
        "0.05",
        "--json",
        "-q",
        "--max-rounds",
        "2",
    )
    cli_json(out)


def test_docstring_lists_the_exit_codes():
    doc = cli.__doc__
    for code, words in (
        (0, "a verified design"),
        (1, "failed its independent check"),
        (2, "bad input"),
        (3, "no stabilizing gain"),
        (4, "the solver failed"),
        (130, "interrupted"),
    ):
        assert any(line.strip().startswith(f"{code} ") and words in line for line in doc.splitlines()), code
    md = (REPO / "docs" / "cli.md").read_text()
    for code in (0, 1, 2, 3, 4, 130):
        assert f"| {code} |" in md
    assert cli.EXIT_INPUT == 2 and cli.EXIT_INTERRUPTED == 130


# ----------------------------------------------------------------------------- round two (other inputs, same kinds)


def test_gain_files_of_other_kinds_are_refused_with_their_reason(tmp_path, capsys):
    f = tmp_path / "null.json"
    f.write_text("null")  # valid JSON, no gain (it tracebacked: None.get)
    refused(capsys, "check", "rpv_lateral", "--gain", str(f), message="holds no gain")
    (tmp_path / "folder.json").mkdir()
    refused(capsys, "check", "rpv_lateral", "--gain", str(tmp_path / "folder.json"), message="is a folder, not a file")
    p = rpv_problem(points=4)
    f = _gain_file(tmp_path, p, np.zeros((1, 6)), states=[*p.state_names, "xc1"], compensator_order=1)
    refused(capsys, "check", "rpv_lateral", "--gain", str(f), message="dynamic compensator's gain (order 1")
    f = _gain_file(tmp_path, p, np.zeros((1, 5)), dt=0.05)
    refused(capsys, "check", "rpv_lateral", "--gain", str(f), message="give the same sample time (--set dt=0.05)")
    # designed under another atmosphere and Q: checked as asked, and said
    from mecc_nlp.studies.baseline import nominal_lqr

    f = _gain_file(tmp_path, p, nominal_lqr(p).judged_gain, atmosphere="isa", q="psd")
    code, out, err = run(capsys, "check", "rpv_lateral", "--points", "4", "--gain", str(f), "--json")
    said = cli_json(out)["warnings"]
    assert code in (0, 1) and any("designed with atmosphere 'isa'; it is checked here with 'exponential'" in w
                                  for w in said) and any("designed with q 'psd'" in w for w in said)  # fmt: skip


def test_ipopt_values_this_ipopt_cannot_use_are_refused(capsys):
    from mecc_nlp.methods.nlp import ipopt_options

    base = ["design", "rpv_lateral", "--points", "4"]
    refused(capsys, *base, "--ipopt", "max_iter=99999999999999999999", message="beyond Ipopt's whole numbers")
    refused(capsys, *base, "--ipopt", "tol=inf", message="tol takes a finite number")
    refused(capsys, *base, "--ipopt", "mu_init=1e400", message="mu_init takes a finite number")
    if ipopt_options._solver_usable((("linear_solver", "ma27"),)) == "":
        pytest.skip("this Ipopt has HSL's ma27")
    # Ipopt's option check takes ma27; its solve stops with Invalid_Option (exit 4 before), or crashes
    refused(capsys, *base, "--ipopt", "linear_solver=ma27", message="this Ipopt cannot solve with it")
    code, out, err = run(capsys, *base, "--ipopt", "linear_solver=mumps", "--json", "-q")
    assert code == EXIT_OK and cli_json(out)["success"]


def test_json_output_holds_only_the_json_while_ipopt_prints(capsys):
    code, out, err = run(capsys, "design", "rpv_lateral", "--points", "4", "--grid", "5", "--ipopt", "print_level=5",
                         "--json")  # fmt: skip
    assert code == EXIT_OK
    assert cli_json(out)["success"]  # not Ipopt's log before the JSON
    assert "Ipopt" in err  # the log the user asked for, on standard error


def _cli(argv, **kw):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "mecc_nlp.cli", *argv], env=env, text=True, timeout=120, **kw)


def test_closed_stdout_or_a_broken_pipe_is_a_message_and_exit_2():
    # standard output closed (>&-): a message, not AttributeError's traceback
    r = _cli(["scenarios"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=lambda: os.close(1))
    assert r.returncode == EXIT_INPUT and r.stderr.strip() == (
        "mecc-nlp: error: standard output is closed; redirect it to a file (> out.txt) or to /dev/null"
    )
    # a reader that stopped reading (| head): exit 2 ("an output that cannot be written"), not 1 ("failed its check")
    p = subprocess.Popen(
        [sys.executable, "-m", "mecc_nlp.cli", "scenarios"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == EXIT_INPUT and "Traceback" not in err
    assert "broken pipe" in err


def test_sigterm_stops_a_command_as_ctrl_c_does(capsys, monkeypatch):
    import time

    def killed(args):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(10)  # the handler stops the sleep
        raise AssertionError("SIGTERM did not stop the command")

    monkeypatch.setattr(cli, "_check", killed)
    before = signal.getsignal(signal.SIGTERM)
    code, out, err = run(capsys, "check", "rpv_lateral", "--gain", "lqr")
    assert code == EXIT_INTERRUPTED and out == "" and err.strip() == "mecc-nlp: terminated (SIGTERM)"
    assert signal.getsignal(signal.SIGTERM) is before  # restored for the caller


def test_scenario_files_that_exit_or_do_not_parse(tmp_path, capsys):
    path = _scenario(tmp_path, "exits.py", "import sys\nsys.exit(3)\n")
    refused(capsys, "design", path, message="called sys.exit(3) while importing")  # not exit 3 (no stabilizing gain)
    path = _scenario(tmp_path, "exits_later.py", "def problem():\n    raise SystemExit(0)\n")
    refused(capsys, "design", path, message="problem() called sys.exit(0)")  # not exit 0 (a verified design)
    path = _scenario(tmp_path, "syntax.py", "def problem(:\n")
    err = refused(capsys, "design", path, message="failed to import: SyntaxError")
    assert "mecc_nlp" not in err.replace("mecc-nlp: error", "") and "importlib" not in err  # the user's line only
    assert "def problem(:" in err
    _scenario(tmp_path, "mine.py", "def problem():\n    pass\n")
    refused(capsys, "design", str(tmp_path / "mine"), message=f"(did you mean '{tmp_path / 'mine.py'}'?)")
    path = _scenario(tmp_path, "not_a_function.py", "problem = 3\n")
    refused(capsys, "design", path, message="(its problem is a int)")


def test_lqr_baseline_of_a_family_in_physical_coordinates(capsys):
    """w = (airspeed, altitude): w = 0 is no flight condition (the Riccati equation failed there)."""
    code, out, err = run(capsys, "check", "rpv_lateral_direct", "--gain", "lqr", "--points", "4", "--json", "-q")
    res = cli_json(out)
    assert code in (0, 1) and "envelope's centre" in res["message"] and res["gain"] is not None
    code, out, err = run(capsys, "check", "rpv_lateral", "--gain", "lqr", "--points", "4", "--json", "-q")
    assert cli_json(out)["message"].startswith("LQR gain designed at w = [0.0, 0.0]")  # the paper's nominal


def test_response_names_given_twice_or_all_zero_are_refused(capsys):
    base = ["response", "rpv_lateral", "--gain", "lqr", "--at", "400,25000", "--points", "4"]
    refused(capsys, *base, "--initial", "phi=0.1,phi=0.2", message="names 'phi' twice")
    refused(capsys, *base, "--initial", "phi=0", message="all zero")
    refused(capsys, *base, "--step", "phi=0", message="all zero")


def test_convergence_options_are_checked_not_skipped(capsys):
    base = ["convergence", "rpv_lateral", "--rules", "gauss", "--points", "4"]
    refused(capsys, *base, "--density", "foo", message="unknown density 'foo'")  # not a row "skipped", exit 1
    refused(capsys, *base, "--feedback", "x", message="unknown state 'x'")
    refused(capsys, "convergence", "rpv_lateral", "--points", "4,-4", message="positive whole numbers")
    refused(capsys, "convergence", "rpv_lateral", "--rules", ",", message="--rules names no rule")
    refused(capsys, "convergence", "rpv_lateral", "--rules", "uniform", "--points", "5", message="no rule takes")
    code, out, err = run(capsys, "convergence", "rpv_lateral", "--rules", "gauss,gauss", "--points", "4,4", "--json")
    assert code == EXIT_OK and len(strict_json_loads(out, "convergence")) == 1  # a repeat designed once


def test_out_that_names_no_folder_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("-", ""):
        refused(capsys, "convergence", "rpv_lateral", "--points", "4", "--out", name, message="names no folder")
        refused(capsys, "sweep", "rpv_lateral", "--states", "p", "--out", name, message="names no folder")
    assert list(tmp_path.iterdir()) == []  # no folder called '-', nothing in the working folder


def test_an_internal_error_is_one_line_not_a_traceback(capsys, monkeypatch):
    def broken(args):
        return 1 / 0

    monkeypatch.setattr(cli, "_design", broken)
    err = refused(capsys, "design", "rpv_lateral", message="an internal error stopped the command on this input")
    assert "ZeroDivisionError" in err and "please report it" in err and len(err.strip().splitlines()) == 1
    monkeypatch.setenv("MECC_NLP_DEBUG", "1")
    with pytest.raises(ZeroDivisionError):
        main(["design", "rpv_lateral"])


@pytest.mark.parametrize(
    "text, words",
    [
        ("300\t25000\n400\t30000\n", "the columns are separated by tabs; separate them by commas"),
        ("300;25000\n400;30000\n", "the columns are separated by semicolons"),
        ("300 25000\n", "the columns are separated by spaces"),
        ("300,25000\n400\n", "data row 2 has 1 column(s) where the rows before it have 2"),
        ("300,25000,\n", "an empty value in data row 1, column 3"),
        (b"\x89PNG\r\n\x1a\n\x00\xff", "it is not a text file (UTF-8)"),
    ],
)
def test_points_file_of_another_format_says_what_is_wrong(text, words, tmp_path, capsys):
    f = tmp_path / "points.csv"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    err = refused(capsys, "design", "rpv_lateral", "--rule", "file", "--points-file", str(f), message=words)
    assert "usecols" not in err and "header" not in err  # not numpy's advice, nor the header hint


def test_refine_rounds_are_named_by_their_flag(capsys):
    err = refused(capsys, "design", "rpv_lateral", "--points", "4", "--refine", "--max-rounds", "0",
                  message="max_rounds (--max-rounds) must be at least 1")  # fmt: skip
    assert "add" not in err  # an option the command line does not have


@pytest.mark.parametrize(
    "argv",
    [
        ["design", "rpv_lateral", "--points", "4", "--ipopt", "max_iter=50", "--ipopt", "max_iter=60"],
        ["design", "rpv_lateral", "--points", "4", "--set", "dt=0.05", "--set", "dt=0.1"],
        ["sweep", "rpv_lateral", "--states", "p", "--set", "dt=0.05", "--set", "dt=0.1", "--out", "never"],
        ["sweep", "rpv_lateral", "--states", "p", "--points", "4", "--set", "points=9", "--out", "never"],
    ],
)
def test_a_key_given_twice_is_refused(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = refused(capsys, *argv)
    assert "twice" in err or "repeats the option" in err
    assert not (tmp_path / "never").exists()


def test_convergence_of_a_structure_no_gain_stabilizes(tmp_path, capsys):
    """No gain found (gain null) and no finite envelope cost: the table, the files and exit 1; it was a
    TypeError formatting the gain, then a refusal to plot (exit 2) after the files were written."""
    out = tmp_path / "conv"
    argv = ["convergence", "rpv_lateral", "--rules", "gauss", "--points", "4", "--feedback", "delta_a"]
    code, text, err = run(capsys, *argv, "--out", str(out))
    assert code == 1 and "not_stabilizing" in text and "internal error" not in err and "Traceback" not in err
    assert "no convergence.png" in err and sorted(p.name for p in out.iterdir()) == [
        "convergence.json",
        "convergence.md",
    ]
    rows = strict_json_loads((out / "convergence.json").read_text(), "convergence")
    assert rows[0]["gain"] is None and rows[0]["status"] == "not_stabilizing"
