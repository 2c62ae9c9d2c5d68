"""The catalogue of bad inputs and forced solver failures (issue 8).

:data:`CATALOGUE` lists every kind of bad input the tool is tested against and
the tests that check its message with ``pytest.raises(..., match=...)`` (or the
command line's message and exit code 2); ``test_the_catalogue_points_at_real_tests``
keeps the list honest. The cases not tested elsewhere are tested here: the
command line's inputs, misspelt names, solver failures forced through Ipopt
options (each a result with ``success = False``, a status of its own, the best
point labelled and exit code 4), and the memory refusal.
"""

from __future__ import annotations

import importlib
import json
import re

import numpy as np
import pytest

from mecc_nlp import OptionError, ResourceError, ScenarioError, design
from mecc_nlp.cli import EXIT_INPUT, EXIT_SOLVER, main
from mecc_nlp.methods.limits import BASE_MB, GRAPH_MB, check_nlp_memory, nlp_memory_mb
from mecc_nlp.model.scenario import build, load
from mecc_nlp.scenarios import rpv_lateral

from .helpers import cli_json, rpv_design, rpv_problem

#: (what is wrong, the tests that check the message: "module::test" or a parametrized id here)
CATALOGUE = [
    ("A not square", ["test_problem::test_A_not_square"]),
    ("B with the wrong number of rows", ["test_problem::test_B_wrong_rows"]),
    ("H with the wrong number of columns", ["test_problem::test_H_wrong_columns"]),
    (
        "a callable A that changes shape (names the point)",
        ["test_problem::test_callable_A_changing_shape_names_the_point"],
    ),
    ("A not a matrix", ["test_problem::test_A_not_a_matrix"]),
    ("an affine sensitivity of the wrong shape", ["test_problem::test_affine_sensitivity_wrong_shape"]),
    ("affine parameters against design-point coordinates", ["test_problem::test_affine_parameter_count_mismatch"]),
    ("Q, R, X0 of the wrong shape", ["test_problem::test_weight_shapes"]),
    ("NaN in Q", ["test_problem::test_nan_in_Q"]),
    ("NaN in a constant A", ["test_problem::test_nan_in_constant_A"]),
    ("Inf from a callable B (names the point)", ["test_problem::test_inf_from_callable_B_names_the_point"]),
    ("a non-finite design point", ["test_problem::test_nan_design_point", "cli:points file NaN"]),
    ("a plant function that raises", ["test_problem::test_callable_that_raises_names_the_point"]),
    ("plant or points of the wrong type", ["test_problem::test_plant_and_points_types"]),
    ("Q not symmetric", ["test_problem::test_Q_not_symmetric"]),
    ("Q indefinite beyond rounding (error)", ["test_problem::test_Q_indefinite_beyond_rounding_is_an_error"]),
    ("Q indefinite by rounding (warning)", ["test_problem::test_Q_indefinite_by_rounding_warns_and_is_kept"]),
    ("an unknown Q repair", ["test_problem::test_unknown_q_repair"]),
    ("R not positive definite", ["test_problem::test_R_not_positive_definite"]),
    (
        "X0 indefinite (error) or singular (warning)",
        ["test_problem::test_X0_indefinite_is_an_error_and_singular_a_warning"],
    ),  # fmt: skip
    (
        "a cross weight of the wrong shape or joint weight indefinite",
        ["test_problem::test_cross_weight_shape_and_joint_definiteness"],
    ),  # fmt: skip
    ("a gain mask of the wrong shape", ["test_problem::test_mask_wrong_shape"]),
    ("an empty gain mask", ["test_problem::test_empty_mask"]),
    ("a gain mask that is not boolean", ["test_problem::test_mask_not_boolean"]),
    ("a gain with a structural zero set", ["test_problem::test_check_gain_rejects_nonzero_structural_entry"]),
    (
        "outputs that make the gain non-unique (warning)",
        ["test_problem::test_outputs_that_make_the_gain_non_unique_are_warned_about"],
    ),  # fmt: skip
    ("negative weights", ["test_problem::test_negative_weights", "cli:points file negative weight"]),
    ("weights not summing to one", ["test_problem::test_weights_not_summing_to_one"]),
    ("weights of the wrong count", ["test_problem::test_weights_wrong_count"]),
    ("zero weights in a points file", ["cli:points file zero weights"]),
    ("zero design points", ["test_problem::test_empty_point_set", "cli:zero points"]),
    ("an unknown state in --feedback", ["test_problem::test_rpv_unknown_feedback_state", "cli:unknown state"]),
    ("a feedback naming no state", ["test_problem::test_rpv_empty_feedback", "cli:empty feedback"]),
    (
        "a uniform grid whose N is not a perfect square",
        ["test_problem::test_rpv_points_not_a_perfect_square", "cli:not a perfect square"],
    ),  # fmt: skip
    ("a point count that is not a positive whole number", ["test_problem::test_grid_side_needs_a_positive_integer"]),
    ("envelope bounds reversed", ["test_analysis::test_spec_and_envelope_validation"]),
    (
        "a design point outside the envelope",
        ["test_problem::test_rpv_explicit_point_outside_envelope", "cli:points file outside"],
    ),  # fmt: skip
    ("an unknown point density", ["test_points::test_density_weights_the_points"]),
    ("an unknown atmosphere or q", ["test_problem::test_rpv_unknown_atmosphere_and_q"]),
    (
        "a points file with a header, missing, or of the wrong width",
        ["cli:points file header", "cli:points file missing", "cli:points file width", "cli:rule file alone"],
    ),  # fmt: skip
    (
        "an unknown option (lists the valid ones)",
        [
            "test_result::test_unknown_nlp_option_lists_valid_ones",
            "test_result::test_unknown_gradient_options_list_valid_ones",
        ],
    ),  # fmt: skip
    ("a misspelt option or keyword (did you mean ...)", ["test_misspelt_names_are_answered_with_the_valid_ones"]),
    (
        "an unknown method or bad Ipopt options",
        ["test_result::test_unknown_method_and_bad_ipopt_options", "cli:ipopt without value", "cli:ipopt for reduced"],
    ),  # fmt: skip
    (
        "invalid objective, blend, constraint levels",
        [
            "test_robust::test_options_only_the_nlp_has_and_bad_values",
            "cli:blend without objective",
            "cli:objective blend without lambda",
            "cli:negative decay",
            "cli:constraints for gradient",
            "cli:starts zero",
        ],
    ),  # fmt: skip
    (
        "a post-check specification or grid out of range",
        [
            "test_analysis::test_grid_size_is_an_option",
            "test_analysis::test_spec_and_envelope_validation",
            "cli:grid of 1",
            "cli:damping above 1",
        ],
    ),  # fmt: skip
    (
        "an unknown scenario name",
        ["test_cli::test_bad_input_exits_2_with_a_message", "test_misspelt_names_are_answered_with_the_valid_ones"],
    ),  # fmt: skip
    ("a scenario file that does not exist", ["test_cli::test_bad_input_exits_2_with_a_message"]),
    (
        "a scenario file that fails to import (its traceback)",
        ["test_cli::test_scenario_file_that_fails_shows_its_own_traceback"],
    ),  # fmt: skip
    (
        "an option the scenario does not take",
        [
            "test_cli::test_option_the_scenario_does_not_take_is_an_error",
            "cli:set an option the scenario lacks",
            "cli:set repeating an option",
        ],
    ),  # fmt: skip
    (
        "a COMPleib model the method cannot treat (D11, D21, singular R, mixed time bases)",
        [
            "test_h2::test_compleib_models_the_method_cannot_treat_are_refused_with_the_reason",
            "test_h2::test_h2_problem_input_errors",
        ],
    ),  # fmt: skip
    ("a user start that is not stabilizing", ["test_result::test_non_stabilizing_user_start"]),
    ("a user start of the wrong shape or structure", ["test_result::test_user_start_wrong_shape_and_structure"]),
    ("a gain on the command line of the wrong shape", ["test_cli::test_check_a_given_gain_and_a_gain_file"]),
    ("a structure that cannot stabilize (verdict)", ["test_result::test_unstabilizable_structure_is_diagnosed"]),
    ("an uncontrollable plant at a point (PBH)", ["test_robust::test_an_uncontrollable_unstable_mode_is_named"]),
    (
        "a state-space model with feedthrough, discrete, or mis-sized",
        ["test_interop::test_models_that_do_not_fit_are_refused_with_the_reason"],
    ),  # fmt: skip
    ("a step command that cannot enter", ["test_response::test_step_commands_that_cannot_work_are_refused"]),
    (
        "a bad sample time, a second discretization, discrete-only refusals",
        ["test_discrete::test_discrete_input_errors"],
    ),  # fmt: skip
    ("a bad compensator order or mask", ["test_compensator::test_compensator_input_errors"]),
    ("a problem too large for memory (estimate)", ["test_a_problem_too_large_for_memory_is_refused_up_front"]),
]

#: Issue 16's kinds, each module's own list in the same form ("module::test" refers to tests/):
#: sweeps and their records, the command line's inputs and outputs, the Python API and the model;
#: issue 17's gain structures, scheduling and H2 with measurement noise, and their adversarial trials.
FAULT_MODULES = (
    "test_faults_sweep",
    "test_faults_cli",
    "test_faults_api",
    "test_gain_structure",
    "test_faults_structure",
    "test_faults_h2",
    "test_certificate",
    "test_sensitivity_constraint",
    "test_interop",
    "test_schema",
    "test_typing",
)
for _name in FAULT_MODULES:
    CATALOGUE += importlib.import_module(f"tests.{_name}").KINDS


def test_the_catalogue_points_at_real_tests():
    ids = {case[0] for case in CLI_CASES}
    here = globals()
    for what, refs in CATALOGUE:
        for ref in refs:
            if ref.startswith("cli:"):
                assert ref[4:] in ids, f"{what}: no command-line case {ref[4:]!r}"
            elif "::" in ref:
                module, name = ref.split("::")
                assert hasattr(importlib.import_module(f"tests.{module}"), name), f"{what}: no test {ref}"
            else:
                assert ref in here, f"{what}: no test {ref} here"
    assert len(CATALOGUE) >= 30
    whats = [what for what, _ in CATALOGUE]
    assert len(whats) == len(set(whats)), "a kind listed twice"


def kinds() -> list[str]:
    """The catalogue's kinds, one line each (``python -m tests.test_bad_inputs`` prints them)."""
    return [f"{i + 1:3d}. {what}" for i, (what, _) in enumerate(CATALOGUE)]


if __name__ == "__main__":
    print("\n".join(kinds()))
    print(f"{len(CATALOGUE)} kinds of bad input and fault")


# ------------------------------------------------------------- the command line


def _csv(tmp_path, name: str, text: str) -> str:
    f = tmp_path / name
    f.write_text(text)
    return str(f)


#: (id, extra arguments after 'design rpv_lateral --points 4' (a callable of tmp_path), message on stderr)
CLI_CASES = [
    ("unknown state", ["--feedback", "v,x"], "unknown state 'x' in feedback; the states are: v, p, r, phi, delta_a"),
    ("empty feedback", ["--feedback", ""], "feedback names no state; give some of: v, p, r, phi, delta_a"),
    (
        "not a perfect square",
        ["--points", "10"],
        "a uniform grid needs a perfect square number of points (sqrt(N) per axis); got N = 10",
    ),
    ("zero points", ["--points", "0"], "the number of design points must be a positive whole number; got 0"),
    ("grid of 1", ["--grid", "1"], "the post-check grid needs at least 2 points per coordinate; got [1, 1]"),
    ("damping above 1", ["--check-damping", "1.5"], "min_damping must be a damping ratio in [0, 1]; got 1.5"),
    ("negative decay", ["--decay", "-1"], "min_decay must be a finite rate >= 0 (1/s); got -1.0"),
    ("blend without objective", ["--blend", "0.5"], "give objective='blend' with it"),
    ("objective blend without lambda", ["--objective", "blend"], "the blend objective needs blend = lambda in [0, 1]"),
    (
        "constraints for gradient",
        ["--method", "gradient", "--decay", "0.1"],
        "decay and damping constraints need the full-space NLP (method='nlp'), not the gradient method",
    ),
    ("starts zero", ["--starts", "0"], "options['starts'] must be a whole number of starts >= 1; got 0"),
    ("ipopt without value", ["--ipopt", "max_iter"], "--ipopt takes KEY=VALUE (e.g. max_iter=50); got 'max_iter'"),
    (
        "ipopt for reduced",
        ["--method", "reduced", "--ipopt", "max_iter=3"],
        "unknown option 'ipopt' for the reduced method",
    ),
    ("rule file alone", ["--rule", "file"], "--rule file and --points-file PATH go together"),
    ("set an option the scenario lacks", ["--set", "modle=AC15"], "does not take option modle; it takes: points"),
    ("set repeating an option", ["--set", "points=9"], "--set points=... repeats the option --points; give it once"),
    (
        "points file header",
        lambda d: ["--rule", "file", "--points-file", _csv(d, "h.csv", "airspeed,altitude\n300,25000\n")],
        "could not convert string 'airspeed' to float64 at row 0, column 1. (start a header line with #)",
    ),
    (
        "points file missing",
        ["--rule", "file", "--points-file", "no/such/points.csv"],
        "points file 'no/such/points.csv' could not be read as comma-separated numbers",
    ),
    (
        "points file width",
        lambda d: ["--rule", "file", "--points-file", _csv(d, "w.csv", "300,25000,1,2\n")],
        "must have 2 columns (airspeed, altitude) or 3 (with a weight); got 4",
    ),
    (
        "points file negative weight",
        lambda d: ["--rule", "file", "--points-file", _csv(d, "n.csv", "300,25000,0.5\n400,30000,-0.5\n")],
        "the weight of point 1 is -0.5; weights must be finite and >= 0",
    ),
    (
        "points file zero weights",
        lambda d: ["--rule", "file", "--points-file", _csv(d, "z.csv", "300,25000,0\n400,30000,0\n")],
        "the weights sum to zero; give at least one positive weight",
    ),
    (
        "points file outside",
        lambda d: ["--rule", "file", "--points-file", _csv(d, "o.csv", "300,25000\n500,30000\n")],
        "design point 1 (500 kt, 30,000 ft) lies outside the envelope 290-425 kt by 20,000-36,000 ft",
    ),
    (
        "points file NaN",
        lambda d: ["--rule", "file", "--points-file", _csv(d, "x.csv", "300,nan\n400,30000\n")],
        "design point 0 has a non-finite coordinate",
    ),
]


@pytest.mark.parametrize("case", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_bad_command_line_input_exits_2_and_says_what_is_wrong(case, tmp_path, capsys):
    _, extra, message = case
    extra = extra(tmp_path) if callable(extra) else extra
    code = main(["design", "rpv_lateral", "--points", "4", "-q", "--json", *extra])
    out = capsys.readouterr()
    assert code == EXIT_INPUT
    assert out.out == ""  # no result printed
    assert message in out.err
    assert out.err.startswith("mecc-nlp: error: ")


def test_relative_weights_in_a_points_file_are_normalised(tmp_path, capsys):
    f = _csv(tmp_path, "p.csv", "# airspeed, altitude, weight\n300,25000,3\n400,30000,1\n")
    code = main(["design", "rpv_lateral", "--rule", "file", "--points-file", f, "--json", "-q"])
    obj = cli_json(capsys.readouterr().out)
    assert code == 0 and obj["weights"] == [0.75, 0.25]


# ---------------------------------------------------------------- misspelt names


def test_misspelt_names_are_answered_with_the_valid_ones():
    with pytest.raises(OptionError, match=r"does not take option feedbak \(did you mean 'feedback'\?\); it takes: "):
        build(rpv_lateral, feedbak="v")
    with pytest.raises(ScenarioError, match=r"unknown scenario 'rpv_lateal' \(did you mean 'rpv_lateral'\?\)"):
        load("rpv_lateal")
    msg = r"unknown option 'max_iters' for the reduced method \(did you mean 'max_iter'\?\); valid options are: chunk"
    with pytest.raises(OptionError, match=msg):
        design(rpv_problem(points=4), method="reduced", options={"max_iters": 3})
    with pytest.raises(OptionError, match=r"unknown option 'zzz' for the NLP; valid"):  # nothing close: no guess
        design(rpv_problem(points=4), method="nlp", options={"zzz": 3})


# --------------------------------------------------- forced solver failures

#: Ipopt options that make the solve fail in a known way from the N = 9 optimum:
#: an objective scaled by 1e200 overflows the step computation; a wall-time limit of
#: a nanosecond is exceeded at once; one iteration is the iteration limit.
FORCED = {
    "time_limit": ({"max_wall_time": 1e-9}, "Maximum_WallTime_Exceeded"),
    "solver_error": ({"obj_scaling_factor": 1e200}, "Error_In_Step_Computation"),
    "iteration_limit": ({"max_iter": 1}, "Maximum_Iterations_Exceeded"),
}


@pytest.mark.parametrize("status", sorted(FORCED))
def test_a_forced_solver_failure_is_a_labelled_result(status):
    ipopt, ret = FORCED[status]
    res = design(rpv_problem(points=4), method="nlp", start=rpv_design(9).gain, options={"ipopt": ipopt, "prox": 0})
    assert res.success is False
    assert res.status == status
    assert res.message.startswith(f"Ipopt: {ret}; the gain reported is the start gain (no round improved on it)")
    assert np.array_equal(res.gain, rpv_design(9).gain)  # the best point known, as labelled
    assert res.checks["stable"] and np.isfinite(res.fun)
    d = res.to_dict()
    assert d["success"] is False and d["status"] == status
    json.dumps(d, allow_nan=False)


def test_a_forced_solver_failure_exits_4_on_the_command_line(capsys):
    # an objective scaled to 1e200 overflows MUMPS's factorisations in every call (the block KKT solver
    # gets through it: its factored rounds reach the optimum, verified)
    ipopt = ["--ipopt", "obj_scaling_factor=1e200", "--ipopt", "linear_solver=mumps"]
    code = main(["design", "rpv_lateral", "--points", "4", "--json", "-q", *ipopt])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_SOLVER
    assert obj["success"] is False and obj["method"] == "nlp"
    # every Ipopt call fails, the last of the fallbacks (factored rounds) says how
    assert obj["status"] in {"solver_error", "infeasible", "restoration_failed", "iteration_limit"}
    assert "the gain reported is" in obj["message"]


def test_ipopt_options_on_the_command_line_are_typed(capsys):
    code = main(["design", "rpv_lateral", "--points", "4", "--json", "-q", "--ipopt", "max_iter=1"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_SOLVER and obj["status"] == "iteration_limit"  # 1 parsed as an int, not '1'


# ------------------------------------------------------------------- memory


def test_a_problem_too_large_for_memory_is_refused_up_front():
    # n = 40 states at N = 100 points: MUMPS's factors of 100 blocks of order 1,646 (benchmarks/memory.py)
    assert nlp_memory_mb(40, 6, 100) > 10_000
    with pytest.raises(ResourceError, match=re.escape("n = 40 states, 6 free gains and N = 100 design points")) as info:
        check_nlp_memory(40, 6, 100, limit_mb=8 * 1024)
    msg = str(info.value)
    assert re.search(r"would need about \d+\.\d GiB of memory", msg)
    assert "8.0 GiB is the limit given" in msg and "method='reduced'" in msg
    assert isinstance(info.value, MemoryError)
    # through design(): refused before the NLP is built, whatever else the options say
    with pytest.raises(ResourceError, match=r"N = 4 design points would need about \d+ MB of memory"):
        design(rpv_problem(points=4), method="nlp", options={"max_memory_mb": 50})
    assert check_nlp_memory(5, 5, 25) < 1_000  # the RPV fits anywhere


def test_the_estimate_grows_with_states_gains_and_points():
    base = nlp_memory_mb(10, 6, 25)
    assert nlp_memory_mb(20, 6, 25) - BASE_MB - GRAPH_MB > 10 * (base - BASE_MB - GRAPH_MB)  # about n^4
    assert nlp_memory_mb(10, 24, 25) > base
    assert nlp_memory_mb(10, 6, 2500) > 10 * (base - 100)
    assert nlp_memory_mb(10, 6, 25, graphs=2) > base
    assert nlp_memory_mb(10, 6, 25, certificate_unknowns=100) > base
