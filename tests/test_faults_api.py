"""The Python API and the model under bad input (issue 16): complex, ragged and generator inputs,
extreme scalings and their diagnoses, memory-sized grids and point sets, pickling, one model
without a point set, the Result's vocabulary.

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py`` (same form: what is wrong, and the
tests that check it, "module::test" or a test of this module by name).
"""

from __future__ import annotations

import json
import pickle
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import mecc_nlp
from mecc_nlp import (
    Affine,
    Constraints,
    DesignSpec,
    DimensionError,
    Envelope,
    MeccError,
    MeccWarning,
    OptionError,
    Plant,
    PointSet,
    Problem,
    ProblemError,
    ResourceError,
    Spec,
    StartError,
    design,
    postcheck,
)
from mecc_nlp.analysis.postcheck import DEFAULT_GRID_POINTS, ENVELOPE_COST_NODES, MAX_GRID_POINTS, _cost_rules
from mecc_nlp.analysis.verify import build_result
from mecc_nlp.cli import EXIT_FAILED, EXIT_INPUT, EXIT_NOT_STABILIZING, EXIT_OK, EXIT_SOLVER, exit_code, main
from mecc_nlp.forms.discrete import discretize
from mecc_nlp.forms.h2 import h2_norm_squared, h2_norms_squared
from mecc_nlp.methods.limits import check_nlp_memory
from mecc_nlp.model.plant import ByModel, Stacked
from mecc_nlp.model.points import normalise_weights
from mecc_nlp.scenarios import compleib, rpv_lateral, rpv_lateral_direct
from mecc_nlp.studies.baseline import nominal_lqr

from .helpers import cli_json, rpv_problem, valid

ROOT = Path(__file__).resolve().parents[1]

KINDS: list[tuple[str, list[str]]] = [
    (
        "a Python int beyond double precision (10**400) in a matrix, weights, points, a gain, dt or a point count "
        "(OverflowError traceback)",
        ["test_faults_api::test_numbers_beyond_double_precision_are_refused_by_name"],
    ),
    (
        "names, units, info or input indices of the wrong type (an int: TypeError; a set: silently unordered; "
        "0.5: truncated to 0; the index 0: read as none)",
        ["test_faults_api::test_labels_info_and_indices_of_the_wrong_type_are_refused"],
    ),
    (
        "a method setting or design option of the wrong type or range (max_iter 2.5, tol -1, max_memory_mb 'big' "
        "or nan, grid -1 or 'dense', starts 10**400 without end, decay 1e300, Spec(min_decay=1j))",
        [
            "test_faults_api::test_settings_of_the_wrong_type_or_range_are_refused_before_any_solve",
            "test_faults_api::test_a_post_check_spec_of_the_wrong_type_is_an_option_error",
        ],
    ),
    (
        "h2_norm_squared of seven matrices whose shapes do not match or that hold NaN (scipy ValueError)",
        ["test_faults_api::test_h2_norm_of_mismatched_or_non_finite_matrices_is_refused_by_name"],
    ),
    (
        "python-control interop given one StateSpace (OSError) or points as a string (ValueError)",
        ["test_faults_api::test_python_control_interop_takes_one_model_and_refuses_bad_points"],
    ),
    (
        "a compensator order beyond the plant's states (runs without end), complex or non-boolean compensator "
        "masks (cast), an unknown keyword (TypeError)",
        ["test_faults_api::test_compensator_order_masks_and_arguments_are_checked"],
    ),
    (
        "an Envelope built in Python whose to_w or density raises (traceback from the post-check), with infinite "
        "bounds, a to_w that is not callable, names given as a set",
        ["test_faults_api::test_an_envelope_of_the_api_is_checked_and_its_functions_errors_named"],
    ),
    (
        "mecc_nlp.postcheck and uniform_grid given a non-Problem, a gain of the wrong shape or complex, a spec "
        "dict, a Result, complex or ragged bounds, a fractional count (AttributeError, ValueError, TypeError)",
        ["test_faults_api::test_postcheck_and_uniform_grid_check_their_arguments"],
    ),
    (
        "a plant no input reaches (B = 0): ZeroDivisionError from the weight note; a repeated mode named twice",
        ["test_faults_api::test_no_input_authority_is_said_without_a_traceback"],
    ),
    (
        "a per-model matrix (by_model) at a point that is no model's number (0.4 read as model 0, -1 as the last: "
        "silently), an empty model list; PointSet.repeated(2.5), gain_from_free of complex values",
        ["test_faults_api::test_a_per_model_matrix_at_no_model_s_number_is_refused"],
    ),
    (
        "Problem(..., dt=...) given a continuous plant: its A and B silently taken as the sampled plant's",
        ["test_faults_api::test_a_continuous_plant_given_a_sample_time_is_warned_about"],
    ),
    (
        "a diagonal weight tiny against the others (Q = diag(1, 1e-14)): the scaling blew up ('inaccurate' at a "
        "cost 1e9 too high, or 'saddle')",
        ["test_faults_api::test_a_tiny_weight_does_not_wreck_the_scaling"],
    ),
    (
        "a sample time far too short (1e-12 s) misdiagnosed as extreme weights ('R outweighs Q by 2e24')",
        ["test_faults_api::test_a_sample_time_far_too_short_is_said_so_not_called_extreme_weights"],
    ),
    (
        "a refused whole number of hundreds of digits echoed in full (starts = 10**400: a 400-digit message)",
        ["test_faults_api::test_huge_whole_numbers_are_echoed_by_their_size"],
    ),
    (
        "a mode no input reaches advised to 'add measured states that see it' (more feedback cannot reach it)",
        [
            "test_start::test_a_proven_obstruction_gets_the_advice_and_skips_the_search",
            "test_robust::test_a_mode_the_fed_back_outputs_do_not_see_is_named",
        ],
    ),
    (
        "a sample time so short the sampled plant is the identity (dt = 1e-300: a 'design' of gains 1e-288 "
        "that fails the post-check at |z| = 1)",
        ["test_faults_api::test_a_sample_time_below_double_precision_is_refused"],
    ),
    (
        "a bundled scenario's model or feedback argument not a string or a list of names (TypeError)",
        ["test_faults_api::test_scenario_arguments_of_the_wrong_type_are_refused"],
    ),
    (
        "a complex numpy array or list in any matrix input (was cast to real with a ComplexWarning)",
        ["test_faults_api::test_complex_values_are_refused_on_every_input_path"],
    ),
    (
        "a ragged mask or start, weights or points as a generator, options not a dict, a spec not a DesignSpec",
        [
            "test_faults_api::test_ragged_and_generator_inputs_are_refused_by_name",
            "test_faults_api::test_options_and_spec_of_the_wrong_type",
            "test_faults_api::test_none_sets_and_dicts_where_numbers_belong_are_named",
        ],
    ),
    (
        "an entry beyond double precision (Q = 1e300, A x 1e200, R = 1e300) or extreme weights (traceback, "
        "'uncontrollable', 'add measured states')",
        [
            "test_faults_api::test_extreme_scales_are_refused_with_the_reason",
            "test_faults_api::test_a_numerical_breakdown_is_a_solver_failure_not_a_traceback",
        ],
    ),
    (
        "weights that overflow when summed (1e308: 'they sum to 0')",
        ["test_faults_api::test_weights_that_overflow_are_said_so_and_normalise_safely"],
    ),
    (
        "a post-check grid or a point count too large for memory (allocated before any refusal)",
        [
            "test_faults_api::test_a_huge_post_check_grid_is_refused_before_the_design",
            "test_faults_api::test_a_point_count_that_cannot_fit_is_refused_before_allocating",
        ],
    ),
    (
        "the default post-check grid and envelope cost of a 4- or 5-parameter envelope (101^d points, 24^d "
        "nodes: minutes, gigabytes)",
        ["test_faults_api::test_the_default_post_check_grid_follows_a_point_budget"],
    ),
    (
        "the NLP's memory refusal advising method='reduced' for a constrained design",
        ["test_faults_api::test_the_memory_refusal_advises_what_works_for_the_specification"],
    ),
    (
        "a discrete deadbeat optimum (z = 0) refused as 'non-finite eigenvalues'",
        ["test_faults_api::test_a_deadbeat_discrete_loop_is_stable_not_non_finite"],
    ),
    (
        "a sample time far too long named as uncontrollable modes",
        ["test_faults_api::test_a_sample_time_too_long_is_named_as_such"],
    ),
    (
        "a post-check grid point named as a design point ('A at point 81')",
        ["test_faults_api::test_a_plant_failing_on_the_grid_is_located_by_its_coordinates"],
    ),
    (
        "bundled problems and results that cannot be pickled (a process pool fails)",
        [
            "test_faults_api::test_bundled_problems_and_results_pickle_and_design_alike",
            "test_faults_api::test_a_process_pool_designs_a_bundled_problem",
        ],
    ),
    (
        "a single model needing a dummy PointSet",
        ["test_faults_api::test_one_model_needs_no_points"],
    ),
    (
        "Result attributes and JSON keys that differ (fun/nit against cost/iterations, gain against null)",
        [
            "test_faults_api::test_result_and_json_share_one_vocabulary",
            "test_faults_api::test_not_stabilizing_has_no_gain_in_python_or_json",
            "test_faults_api::test_every_json_key_of_every_status_is_an_attribute_with_the_same_value",
        ],
    ),
    (
        "non-strict JSON from to_dict ('inf' strings, NaN)",
        ["test_faults_api::test_every_to_dict_is_strict_json"],
    ),
    (
        "no public evaluation of a given gain; the H2 norm only from seven matrices",
        ["test_faults_api::test_evaluate_and_the_h2_norm_take_a_problem"],
    ),
    (
        "wording: '1 design points grid points', the README's exit codes and what success requires",
        [
            "test_faults_api::test_counts_are_worded_in_the_singular_and_once",
            "test_faults_api::test_the_readme_states_exit_codes_and_success_as_the_code_does",
        ],
    ),
]


def _small():
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    return A, B


def _problem(**kw):
    A, B = _small()
    args = {"plant": Plant(A, B), "Q": np.eye(2), "R": np.eye(1), "X0": np.eye(2)}
    args.update(kw)
    return Problem(**args)


# ------------------------------------------------------------------ complex values


def _complex_cases():
    A, B = _small()
    Ac = A.astype(complex)
    pts = PointSet([0.0, 1.0])

    class ComplexStack(Stacked):
        def stack(self, W):
            return np.broadcast_to(Ac, (W.shape[0], 2, 2)).copy()

    return {
        "A": lambda: _problem(plant=Plant(Ac, B)),
        "B": lambda: _problem(plant=Plant(A, B + 0j)),
        "H": lambda: _problem(plant=Plant(A, B, np.eye(2) * (1 + 0j))),
        "Q": lambda: _problem(Q=np.eye(2) + 0j),
        "R": lambda: _problem(R=np.array([[1 + 1j]])),
        "X0": lambda: _problem(X0=np.eye(2) + 0j),
        "cross": lambda: _problem(cross=np.zeros((2, 1)) + 0.1j),
        "M1": lambda: _problem(plant=Plant(Affine(A, A * 1j), B), points=pts),
        "A (callable)": lambda: _problem(plant=Plant(lambda w: Ac, B), points=pts),
        "A.stack(W)": lambda: _problem(plant=Plant(ComplexStack(), B), points=pts),
        "A (by model)": lambda: _problem(plant=Plant(ByModel([Ac, Ac], "A"), B), points=pts),
        "A (function)": lambda: _problem(plant=Plant.from_function(lambda w: (Ac, B)), points=pts),
        "A as a list": lambda: _problem(plant=Plant([[0, 1j], [-2, -0.5]], B)),
        "weights": lambda: PointSet([0.0, 1.0], np.array([0.5, 0.5], dtype=complex)),
        "design points w": lambda: PointSet(np.array([0.0, 1.0j])),
        "coords": lambda: PointSet([0.0, 1.0], None, np.array([0.0, 1.0]) + 0j),
        "start gain": lambda: design(_problem(), start=np.zeros((1, 2)) + 0j),
        "gain": lambda: mecc_nlp.evaluate(_problem(), np.array([[1.0, 1.0j]])),
        "K": lambda: h2_norms_squared(_problem(), np.zeros((1, 2), dtype=complex)),
        "envelope bounds": lambda: Envelope(["c"], [""], [(0.0, 1.0 + 0j)], np.asarray),
        "the density": lambda: mecc_nlp.model.points.box_rule([(0.0, 1.0)], 4, "sobol", lambda c: c[:, 0] + 0j),
        "B1": lambda: h2_norm_squared(A, np.eye(2) + 0j, B, np.eye(2), np.eye(2), np.zeros((2, 1)), np.zeros((1, 2))),
    }


@pytest.mark.parametrize("name", list(_complex_cases()))
def test_complex_values_are_refused_on_every_input_path(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning (a silent cast) would fail here
        with pytest.raises(MeccError) as info:
            _complex_cases()[name]()
    msg = str(info.value)
    assert msg.startswith(name.split(" (")[0].replace(" as a list", "")), msg  # names the input
    assert "complex" in msg and "not cast to its real part" in msg


# ------------------------------------------------------------------ ragged and generators


def test_ragged_and_generator_inputs_are_refused_by_name():
    p = rpv_problem(points=4)
    with pytest.raises(ProblemError, match=r"^mask .*rows have unequal lengths"):
        _problem(mask=[[1], [1, 0]])
    with pytest.raises(ProblemError, match=r"^start gain .*rows have unequal lengths"):
        design(p, start=[[1, 2], [3]])
    with pytest.raises(ProblemError, match=r"^weights .*generator.*list\("):
        PointSet([0.0, 1.0], (x for x in [0.5, 0.5]))
    with pytest.raises(ProblemError, match=r"^design points w .*generator"):
        PointSet(x for x in [0.0, 1.0])
    with pytest.raises(ProblemError, match=r"^A .*rows have unequal lengths"):
        _problem(plant=Plant([[0.0, 1.0], [-2.0]], _small()[1]))
    with pytest.raises(ProblemError, match=r"^gain .*string"):
        mecc_nlp.evaluate(_problem(), "1, 2")
    not_stab = design(rpv_problem(points=4, feedback="r"))
    with pytest.raises(StartError, match="has no gain"):
        design(p, start=not_stab)


def test_options_and_spec_of_the_wrong_type():
    p = rpv_problem(points=4)
    with pytest.raises(ProblemError, match="design needs a mecc_nlp.Problem first; got str"):
        design("rpv_lateral")
    with pytest.raises(OptionError, match="options must be a dict; got list"):
        design(p, options=[("grid", 11)])
    with pytest.raises(OptionError, match="spec must be a mecc_nlp.DesignSpec; got Spec"):
        design(p, Spec(min_decay=0.1))
    with pytest.raises(OptionError, match="the post-check spec must be a mecc_nlp.Spec; got str"):
        design(p, options={"spec": "stable"})


# ------------------------------------------------------------------ extreme scales


@pytest.mark.filterwarnings("ignore::RuntimeWarning:scipy.*")  # scipy's own casts of extreme numbers
def test_extreme_scales_are_refused_with_the_reason():
    p = rpv_problem(points=4)
    with pytest.raises(ProblemError, match=r"^Q has an entry .*beyond what double precision carries"):
        design(p._replace(Q=p.Q * 1e300), method="reduced")
    with pytest.raises(ProblemError, match=r"^R has an entry .*double precision") as info:
        p._replace(R=p.R * 1e300)
    assert "add measured states" not in str(info.value)
    with pytest.raises(ProblemError, match=r"^A has an entry .*double precision") as info:
        Problem(Plant(rpv_lateral.A0 * 1e200, rpv_lateral.B), rpv_lateral.Q_PRINTED, rpv_lateral.R, rpv_lateral.X0)
    assert "uncontrollable" not in str(info.value)
    with pytest.raises(ProblemError, match=r"^A at point 1 has an entry"):  # a plant that blows up at one point
        _problem(plant=Plant(lambda w: _small()[0] * 10.0 ** (200 * w[0]), _small()[1]), points=PointSet([0.0, 1.0]))
    # weights in range each but extreme against each other: said so, not a ValueError traceback
    with pytest.raises(ProblemError, match="the weights are extreme: Q outweighs R by a factor of about 1.8e"):
        design(p._replace(Q=p.Q * 1e30))
    assert p.weight_note() == "" and 1e-3 < p.weight_ratio() < 1e3
    # in range, solved, and failed: the failure says the weights are extreme
    res = design(p._replace(Q=p.Q * 1e95), method="reduced")
    assert not res.success and "note: the weights are extreme: Q outweighs R" in res.message
    res = design(p._replace(R=p.R * 1e-95), method="gradient")
    assert not res.success and "the weights are extreme" in res.message


def test_weights_that_overflow_are_said_so_and_normalise_safely(tmp_path, capsys):
    with pytest.raises(ProblemError, match="their sum overflows double precision") as info:
        PointSet([0.0, 1.0], [1e308, 1e308])
    assert "sum to 0" not in str(info.value)
    assert normalise_weights([1e308, 1e308]).tolist() == [0.5, 0.5]
    assert normalise_weights([1.0, 3.0, 6.0]).tolist() == [0.1, 0.3, 0.6]
    with pytest.raises(ProblemError, match="all zero"):
        normalise_weights([0.0, 0.0])
    f = tmp_path / "points.csv"
    f.write_text("290,36000,1e308\n425,20000,1e308\n")
    code = main(["design", "rpv_lateral", "--rule", "file", "--points-file", str(f), "--json", "-q"])
    out = cli_json(capsys.readouterr().out)
    assert code == EXIT_OK and out["weights"] == [0.5, 0.5]


# ------------------------------------------------------------------ memory


def test_a_huge_post_check_grid_is_refused_before_the_design(monkeypatch, capsys):
    import mecc_nlp.driver as driver

    def no_solve(*a, **k):
        raise AssertionError("the design started before the grid was checked")

    monkeypatch.setattr(driver, "obtain_start", no_solve)
    p = rpv_problem(points=4)
    with pytest.raises(
        ResourceError, match=r"100000x100000 has 10,000,000,000 points, more than the limit of 5,000,000"
    ):
        design(p, options={"grid": 100_000})
    with pytest.raises(ResourceError, match="more than the limit"):
        postcheck(p, np.zeros((1, 5)), grid=[3000, 3000])
    assert main(["design", "rpv_lateral", "--points", "4", "--grid", "100000"]) == EXIT_INPUT
    captured = capsys.readouterr()
    assert captured.out == "" and "mecc-nlp: error: the post-check grid 100000x100000" in captured.err
    assert isinstance(ResourceError("x"), MemoryError)


def test_a_point_count_that_cannot_fit_is_refused_before_allocating(monkeypatch, capsys):
    import mecc_nlp.model.points as points

    assert main(["design", "rpv_lateral", "--points", "100000000"]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert re.search(r"the problem at N = 100,000,000 design points \(5 states.*would need about [\d.]+ GiB", err)
    with pytest.raises(ResourceError, match="would need about"):
        rpv_lateral_direct.problem(points=100_000_000)
    # a problem given its points: refused from the plant's sizes at one point, before stacking it
    monkeypatch.setattr(points, "_available_bytes", lambda: 2.0**20)
    with pytest.raises(ResourceError, match=r"N = 20,000 design points \(2 states, 1 input, 2 outputs\)"):
        _problem(plant=Plant(Affine(_small()[0], np.eye(2)), _small()[1]), points=PointSet(np.linspace(0, 1, 20_000)))
    with pytest.raises(ResourceError, match="a tensor grid of N = 1,000,000 points"):
        points.uniform_grid([(0, 1), (0, 1)], 1000)
    with pytest.raises(ResourceError, match="a Sobol set"):
        points.sobol([(0, 1)], 100_000)


def _envelope_problem(d: int):
    """A plant affine in d parameters over a d-dimensional envelope (stable for |w| <= 1)."""
    A, B = _small()  # eigenvalues -0.25 +- 1.39j: stable for shifts below 0.25
    Mk = [0.2 / d * np.eye(2)] * d
    env = Envelope([f"c{j}" for j in range(d)], [""] * d, [(-1.0, 1.0)] * d, np.asarray)
    pts = PointSet(np.zeros((1, d)), coords=np.zeros((1, d)), coord_names=[f"c{j}" for j in range(d)])
    return Problem(Plant(Affine(A, *Mk), B), np.eye(2), np.eye(1), np.eye(2), pts, envelope=env)


@pytest.mark.parametrize("d, rule, points", [(2, "tensor", 101**2), (3, "tensor", 32**3), (5, "sobol", None)])
def test_the_default_post_check_grid_follows_a_point_budget(d, rule, points):
    p = _envelope_problem(d)
    pc = postcheck(p, np.zeros((1, 2)))
    assert pc.rule == rule and pc.meets_spec
    if rule == "tensor":
        assert pc.n_points == points and pc.grid == [round(points ** (1 / d))] * d
    else:  # the Sobol set and the 2^d corners
        assert pc.grid == [DEFAULT_GRID_POINTS] and pc.n_points == DEFAULT_GRID_POINTS + 2**d
        assert "32,768-point Sobol set and 32 corners" in pc.describe_grid()
        assert {tuple(c) for c in pc.coords[: 2**d]} == {
            tuple(c) for c in np.array(np.meshgrid(*[[-1, 1]] * d)).reshape(d, -1).T
        }
    assert pc.n_points <= DEFAULT_GRID_POINTS + 2**d
    res = design(p)  # the post-check and the envelope cost within their budgets
    assert res.success and res.postcheck.n_points == pc.n_points
    assert res.envelope_cost.n_nodes <= 1.5 * ENVELOPE_COST_NODES and np.isfinite(res.envelope_cost.value)
    assert _cost_rules(12, None) == ("sobol", (ENVELOPE_COST_NODES // 2, ENVELOPE_COST_NODES))
    with pytest.raises(ResourceError, match=f"more than the limit of {MAX_GRID_POINTS:,}"):
        postcheck(p, np.zeros((1, 2)), grid=101 if d == 5 else 3000)


def test_the_memory_refusal_advises_what_works_for_the_specification():
    p = rpv_problem(points=25)
    with pytest.raises(ResourceError) as info:  # the estimate: 168 MB with the decay certificates
        design(p, method="nlp", options={"max_memory_mb": 160, "decay": 0.5})
    msg = str(info.value)
    assert "Give fewer design points (at most" in msg and "design points fit" in msg
    assert "Use method='reduced'" not in msg and "take only the plain problem" in msg
    assert "From Python, options={'max_memory_mb': ...}" in msg and "--max-memory" not in msg
    with pytest.raises(ResourceError, match=r"Use method='reduced' .*or fewer design points"):
        design(p, method="nlp", options={"max_memory_mb": 151})
    with pytest.raises(ResourceError, match="take only the plain problem"):
        check_nlp_memory(40, 6, 100, limit_mb=1024, plain=False)


# ------------------------------------------------------------------ discrete time


def test_a_deadbeat_discrete_loop_is_stable_not_non_finite():
    # x[k+1] = u[k]: the optimum C = 0 puts every closed-loop eigenvalue at z = 0
    p = Problem(Plant(np.zeros((2, 2)), np.eye(2), dt=0.1), np.eye(2), np.eye(2), np.eye(2))
    res = design(p)
    assert res.success and res.status == "optimal" and np.allclose(res.gain, 0.0)
    assert res.postcheck.meets_spec and res.postcheck.max_real_eig == -np.inf
    d = valid(res)
    assert d["postcheck"]["max_real_eig"] is None and "deadbeat" in d["postcheck"]["max_real_eig_note"]
    assert "deadbeat" in res.postcheck.verdict()
    # a given deadbeat gain of a double integrator: stable, checked
    A, B = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.5], [1.0]])
    q = Problem(Plant(A, B, dt=1.0), np.eye(2), np.eye(1), np.eye(2))
    K = np.array([[1.0, 1.5]])  # A - B K is nilpotent
    assert np.allclose(np.linalg.matrix_power(A - B @ K, 2), 0.0, atol=1e-12)
    chk = build_result(q, K, status="stabilizing", message="given", method="given", nit=0, check_optimality=False)
    assert chk.success and chk.postcheck.meets_spec


@pytest.mark.filterwarnings("ignore::scipy.linalg.LinAlgWarning")  # the sampled plant at 100 s is ill-conditioned
def test_a_sample_time_too_long_is_named_as_such():
    p = rpv_problem(points=4)
    with pytest.raises(
        ProblemError, match=r"sample time dt = 1000 s is too long against the plant's time constants"
    ) as info:
        discretize(p, 1000.0)
    assert "uncontrollable" not in str(info.value) and "garbage" not in str(info.value)
    assert main(["design", "rpv_lateral", "--set", "dt=1000", "-q"]) == EXIT_INPUT
    res = design(discretize(rpv_problem(points=4, feedback="p,r"), 100.0))
    assert res.status == "not_stabilizing"
    assert "the sample time dt = 100 s is too long against the plant's time constants" in res.message
    assert "uncontrollable" not in res.message


@pytest.mark.parametrize("dt", [1e-300, 1e-20, 4e-14])
def test_a_sample_time_below_double_precision_is_refused(dt, capsys):
    # the RPV's fastest mode is about 20 /s: |lambda| dt below 1e-12 leaves the Stein equations no digits
    with pytest.raises(ProblemError, match=rf"the sample time dt = {dt:g} s is too short .* Sample slower: dt >= "):
        discretize(rpv_problem(points=4), dt)
    assert main(["design", "rpv_lateral", "--points", "4", "--set", f"dt={dt!r}", "-q"]) == EXIT_INPUT
    assert "is too short against the plant's fastest mode" in capsys.readouterr().err


# ------------------------------------------------------------------ the post-check grid


def test_a_plant_failing_on_the_grid_is_located_by_its_coordinates():
    A, B = _small()

    def A_of(w):  # fine at the design points (w < 0.9), not finite near the envelope's top edge
        return A if w[0] < 0.9 else np.full((2, 2), np.nan)

    env = Envelope(["speed"], ["kt"], [(0.0, 1.0)], np.asarray)
    pts = PointSet([0.0, 0.5], coords=[0.0, 0.5], coord_names=["speed"], coord_units=["kt"])
    p = Problem(Plant(A_of, B), np.eye(2), np.eye(1), np.eye(2), pts, envelope=env)
    with pytest.raises(ProblemError) as info:
        postcheck(p, np.zeros((1, 2)), grid=11)
    msg = str(info.value)
    assert msg.startswith("at the post-check grid point 0.9 kt (10 of 11): A has a non-finite entry"), msg
    assert "at point" not in msg

    class NaNStack(Stacked):  # a batched spec that is not finite on part of the grid
        thread_safe = True

        def stack(self, W):
            out = np.broadcast_to(A, (W.shape[0], 2, 2)).copy()
            out[W[:, 0] > 0.9] = np.nan
            return out

    with pytest.raises(ProblemError, match=r"^at the envelope-cost quadrature node 0\.9\d* kt: A has a non-finite"):
        mecc_nlp.analysis.postcheck.envelope_cost(p, np.zeros((1, 2)))
    q = Problem(Plant(NaNStack(), B), np.eye(2), np.eye(1), np.eye(2), pts, envelope=env)
    with pytest.raises(ProblemError, match=r"the plant is not finite at the post-check grid point 1 kt \(11 of 11\)"):
        postcheck(q, np.zeros((1, 2)), grid=11)
    with pytest.raises(ProblemError, match=r"the plant is not finite at the envelope-cost quadrature node 0\.9"):
        mecc_nlp.analysis.postcheck.envelope_cost(q, np.zeros((1, 2)))


# ------------------------------------------------------------------ pickling


@pytest.mark.parametrize(
    "build",
    [
        lambda: rpv_lateral.problem(points=4),
        lambda: rpv_lateral.problem(points=4, dt=0.05),
        lambda: rpv_lateral.problem(points=4, rule="gauss", density="cruise"),
        lambda: rpv_lateral_direct.problem(points=4),
        lambda: compleib.problem(model="WEC"),
    ],
    ids=["rpv", "rpv sampled", "rpv cruise density", "rpv direct", "compleib WEC"],
)
def test_bundled_problems_and_results_pickle_and_design_alike(build):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mecc_nlp.MeccWarning)
        p = build()
    q = pickle.loads(pickle.dumps(p))
    res, again = design(p), design(q)
    assert res.success and again.success and again.cost == pytest.approx(res.cost, rel=1e-10)
    back = pickle.loads(pickle.dumps(res))
    assert back.cost == res.cost and np.array_equal(back.gain, res.gain)
    assert "_grid_plants" not in pickle.loads(pickle.dumps(res.problem)).__dict__  # the grid cache stays behind


def test_a_process_pool_designs_a_bundled_problem():
    from concurrent.futures import ProcessPoolExecutor

    p = rpv_problem(points=4)
    with ProcessPoolExecutor(1) as pool:
        res = pool.submit(design, p).result(timeout=120)
    assert res.success and res.cost == pytest.approx(design(p).cost, rel=1e-10)


# ------------------------------------------------------------------ one model


def test_one_model_needs_no_points():
    p = _problem()
    assert p.n_points == 1 and p.weights.tolist() == [1.0] and p.points.w.shape == (1, 0)
    res = design(p)
    assert res.success and res.problem.points.label(0) == "the one model"
    assert "at the design point" in res.postcheck.verdict()
    assert mecc_nlp.evaluate(p, res.gain).cost == pytest.approx(res.cost)
    assert json.dumps(res.to_dict(), allow_nan=False)
    A, B = _small()
    for plant in (Plant(Affine(A, np.eye(2)), B), Plant(lambda w: A, B), Plant.from_function(lambda w: (A, B))):
        with pytest.raises(ProblemError, match="points is needed: the plant depends on parameters"):
            Problem(plant, np.eye(2), np.eye(1), np.eye(2))


# ------------------------------------------------------------------ the Result


def test_result_and_json_share_one_vocabulary():
    res = design(rpv_problem(points=4))
    d = res.to_dict()
    assert res.cost == res.fun == d["cost"] and res.iterations == res.nit == d["iterations"] > 0
    for key in ("success", "status", "message", "method", "choice", "gain", "best_gain", "per_point_cost"):
        value = getattr(res, key)
        assert d[key] == (value.tolist() if isinstance(value, np.ndarray) else value), key
    assert "iterations=" in repr(res) and "cost=" in repr(res)


#: JSON keys whose attribute is the object the JSON summarises (its to_dict, describe or value).
_SUMMARISED = {"termination", "verdict", "postcheck", "envelope_cost", "problem", "eigenvalues", "compensator"}


def _every_status():
    A, B = _small()
    env = Envelope(["c0"], [""], [(0.0, 10.0)], np.asarray)  # unstable beyond c0 of about 2: post-check fails
    pts = PointSet([0.0], coords=[0.0], coord_names=["c0"])
    wide = Problem(Plant(Affine(A, np.diag([1.0, 0.0])), B), np.eye(2), np.eye(1), np.eye(2), pts, envelope=env)
    return {
        "optimal": lambda: design(_problem()),
        "iteration_limit": lambda: design(_problem(), method="reduced", options={"max_iter": 0}),
        "not_stabilizing": lambda: design(_problem(plant=Plant(np.eye(2), B))),
        "postcheck_failed": lambda: design(wide),
        "invalid_number": lambda: design(_problem(plant=Plant(A * 1e-300, B))),
    }


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("status", list(_every_status()))
def test_every_json_key_of_every_status_is_an_attribute_with_the_same_value(status):
    res = _every_status()[status]()
    assert res.status == status
    d = valid(res)
    pickle.loads(pickle.dumps(res))
    for key, value in d.items():
        if key.endswith("_note") or key in ("non_finite", "timings"):
            continue
        assert hasattr(res, key), f"{status}: the JSON's {key!r} is no attribute of Result"
        if key in _SUMMARISED:
            continue
        attr = mecc_nlp.result.strict_json(getattr(res, key))
        assert attr == value, f"{status}: {key}"


def test_not_stabilizing_has_no_gain_in_python_or_json():
    res = design(rpv_problem(points=4, feedback="r"))
    d = valid(res)
    assert res.status == "not_stabilizing" and exit_code(res) == EXIT_NOT_STABILIZING
    assert res.gain is None and d["gain"] is None
    assert res.best_gain is not None and d["best_gain"] == res.best_gain.tolist()
    assert np.all(res.best_gain[~res.problem.mask] == 0.0)
    assert d["cost"] is None and d["cost_note"] == "no stabilizing gain: the cost is infinite"
    assert res.judged_gain is res.best_gain and res.gain_table()["delta_a_c"]["r"] == res.best_gain[0, 2]
    ok = design(rpv_problem(points=4))
    assert ok.best_gain is None and ok.to_dict()["best_gain"] is None and ok.judged_gain is ok.gain


def test_every_to_dict_is_strict_json():
    p = rpv_problem(points=4)
    unstable_somewhere = design(rpv_problem(rpv_lateral.explicit_points([[400.0, 25_000.0]])))
    results = [
        design(p),
        design(rpv_problem(points=4, feedback="r")),  # not stabilizing
        nominal_lqr(p),  # a baseline unstable at a point
        unstable_somewhere,  # postcheck_failed: an infinite envelope cost
        design(p, DesignSpec(constraints=Constraints(decay=0.5))),
    ]
    for res in results:
        d = res.to_dict()
        json.dumps(d, allow_nan=False)  # no NaN or Infinity token
        listed = d.pop("non_finite", {})  # the paths of the nulls that stand for non-finite numbers
        assert set(listed.values()) <= {"inf", "-inf", "nan"}
        text = json.dumps(d, allow_nan=False)
        assert '"inf"' not in text and '"-inf"' not in text  # never a number as a string
        for key in ("cost", "envelope_cost"):
            if d[key] is None and getattr(res, "fun" if key == "cost" else key) is not None:
                assert d.get(f"{key}_note"), key
    assert unstable_somewhere.status == "postcheck_failed" and unstable_somewhere.to_dict()["envelope_cost"] is None
    assert "unstable" in unstable_somewhere.to_dict()["envelope_cost_note"]
    lqr = nominal_lqr(p).to_dict()
    assert lqr["per_point_cost"].count(None) >= 1 and "unstable" in lqr["per_point_cost_note"]
    assert lqr["non_finite"]["checks.gradient_norm"] == "inf"


def test_evaluate_and_the_h2_norm_take_a_problem():
    p = rpv_problem(points=4)
    res = design(p)
    ev = mecc_nlp.evaluate(p, res.gain)
    assert isinstance(ev, mecc_nlp.CostEvaluation) and ev.cost == pytest.approx(res.cost, rel=1e-12)
    assert ev.stable.all() and ev.per_point.shape == (4,) and ev.gradient is None
    assert np.abs(mecc_nlp.evaluate(p, res, gradient=True).gradient).max() < 1e-3 * res.cost
    with pytest.raises(DimensionError, match="gain must be 1x5"):
        mecc_nlp.evaluate(p, np.zeros((2, 5)))
    fb = rpv_problem(points=4, feedback="p,r")
    with pytest.raises(ProblemError, match="structural zero"):
        mecc_nlp.evaluate(fb, np.ones((1, 5)))
    with pytest.raises(ProblemError, match="needs a mecc_nlp.Problem"):
        mecc_nlp.evaluate(res.gain, p)
    q = compleib.problem(model="AC15")
    r = design(q)
    assert h2_norm_squared(q, r.gain) == pytest.approx(r.cost, rel=1e-9)  # the dual Gramians agree
    assert h2_norms_squared(q, r.gain) == pytest.approx(mecc_nlp.evaluate(q, r.gain).per_point, rel=1e-9)
    with pytest.raises(ProblemError, match=r"takes \(problem, K\) or the seven matrices"):
        h2_norm_squared(q)


# ------------------------------------------------------------------ wording


def test_counts_are_worded_in_the_singular_and_once():
    from mecc_nlp.report.text import text_report

    one = design(_problem())
    assert "1 design points" not in one.postcheck.verdict() and "grid points" not in one.postcheck.verdict()
    assert "1 design point (one model)" in text_report(one) and "post-check (1 design point)" in text_report(one)
    four = design(Problem(_problem().plant, np.eye(2), np.eye(1), np.eye(2), PointSet(np.zeros((4, 0)))))
    assert "at all 4 design points" in four.postcheck.verdict()
    env = design(rpv_problem(points=4))
    assert "on all 10,201 envelope grid points" in env.postcheck.verdict()
    late = design(rpv_problem(rpv_lateral.explicit_points([[400.0, 25_000.0]])))
    assert "optimal at the design point, but" in late.message


def test_the_readme_states_exit_codes_and_success_as_the_code_does():
    text = (ROOT / "README.md").read_text()
    sentence = re.search(r"Exit codes: (.*?)\. Every command", text, re.S).group(1)
    said = {int(k): what for k, what in re.findall(r"(\d+) ([^,]+)", sentence)}
    assert said[EXIT_OK].startswith("a verified design") and "failed a check" in said[EXIT_FAILED]
    assert "bad input" in said[EXIT_INPUT] and "no stabilizing" in said[EXIT_NOT_STABILIZING]
    assert "solver failure" in said[EXIT_SOLVER]
    success = text[text.index("## What success means") :]
    for needed in ("relative gradient", "second-order", "constrained design", "max and blend", "post-check"):
        assert needed in success


# ------------------------------------------------------------------ round two: other inputs of the same kinds


def _beyond_double_cases():
    A, B = _small()
    big = 10**400  # a Python int: numpy cannot make it a float (OverflowError before)
    return {
        "Q": lambda: _problem(Q=[[big, 0], [0, 1]]),
        "A": lambda: _problem(plant=Plant([[0, big], [-2, -0.5]], B)),
        "weights": lambda: PointSet([0.0, 1.0], [big, 1]),
        "design points w": lambda: PointSet([0.0, big]),
        "start gain": lambda: design(_problem(), start=[[big, 0]]),
        "gain": lambda: mecc_nlp.evaluate(_problem(), [[big, 1]]),
        "K": lambda: h2_norm_squared(_problem(), [[big, 0]]),
        "dt": lambda: _problem(dt=big),
        "the number of design points": lambda: rpv_lateral.problem(points=big),
        "rpv dt": lambda: rpv_lateral.problem(points=4, dt=big),
    }


@pytest.mark.parametrize("name", list(_beyond_double_cases()))
def test_numbers_beyond_double_precision_are_refused_by_name(name):
    with pytest.raises(MeccError) as info:
        _beyond_double_cases()[name]()
    msg = str(info.value)
    assert not isinstance(info.value, OverflowError)
    if name in ("Q", "A", "weights", "design points w", "start gain", "gain", "K"):
        assert msg.startswith(name) and "too large for double precision" in msg, msg
    else:
        assert "dt" in msg or "points" in msg or "memory" in msg, msg


def test_none_sets_and_dicts_where_numbers_belong_are_named():
    A, B = _small()
    pts = PointSet([0.0, 1.0])
    with pytest.raises(ProblemError, match=r"^X0 must be a real matrix; got None"):
        _problem(X0=None)
    with pytest.raises(ProblemError, match=r"^A at point 0 must be a real matrix; got None"):
        _problem(plant=Plant(lambda w: None, B), points=pts)
    with pytest.raises(ProblemError, match=r"^Q must be a real matrix; it holds None"):
        _problem(Q=[[1.0, None], [0.0, 1.0]])
    with pytest.raises(ProblemError, match=r"^weights must be .*got a set, which has no order"):
        PointSet([0.0, 1.0], {0.25, 0.75})
    with pytest.raises(ProblemError, match=r"^start gain must be .*got a dict"):
        design(_problem(), start={"k": 1.0})
    with pytest.raises(ProblemError, match=r"^Q must be a real matrix; got a masked array with masked entries"):
        _problem(Q=np.ma.masked_array(np.eye(2), mask=[[0, 1], [0, 0]]))  # (its mask was dropped)
    # a plant function returning H = None means the identity, as Plant(A, B) does
    p = _problem(plant=Plant.from_function(lambda w: (A, B, None)), points=pts)
    assert np.array_equal(p.H[0], np.eye(2))


def test_labels_info_and_indices_of_the_wrong_type_are_refused():
    with pytest.raises(ProblemError, match=r"^state names must be a list of 2 strings, in order; got a int"):
        _problem(state_names=5)
    with pytest.raises(ProblemError, match=r"^state names must be a list .*got a set"):  # no order: refused
        _problem(state_names={"a", "b"})
    with pytest.raises(ProblemError, match=r"^coord_names must be a list of 1 strings, in order; got a int"):
        PointSet([0.0, 1.0], coord_names=5)
    with pytest.raises(ProblemError, match=r"^coord_units must be strings"):
        PointSet([0.0, 1.0], coord_units=[None])
    with pytest.raises(ProblemError, match=r"^info must be a dict"):
        _problem(info=None)
    with pytest.raises(DimensionError, match=r"^unweighted_inputs must be input indices, .* got 0.5"):
        _problem(unweighted_inputs=[0.5])  # was truncated to input 0
    # one index is one index (0 was read as "none", being falsy)
    with pytest.raises(ProblemError, match=r"R must be zero in the rows and columns of the unweighted inputs \[0\]"):
        _problem(unweighted_inputs=0)
    with pytest.raises(ProblemError, match=r"dt must be a sample time > 0 .*got np.complex128"):
        _problem(dt=np.complex128(0.1))  # was cast to real with a ComplexWarning


@pytest.mark.parametrize(
    "how, match",
    [
        ({"method": "reduced", "options": {"max_iter": 2.5}}, r"options\['max_iter'\] must be a whole number >= 0"),
        ({"method": "reduced", "options": {"tol": -1}}, r"options\['tol'\] must be a tolerance, finite and >= 0"),
        ({"method": "reduced", "options": {"chunk": 0}}, r"options\['chunk'\] must be a whole number >= 1"),
        ({"method": "gradient", "options": {"max_iter": "x"}}, r"options\['max_iter'\] must be a whole number"),
        ({"method": "gradient", "options": {"gtol": float("nan")}}, r"options\['gtol'\] must be a gradient tol"),
        ({"method": "nlp", "options": {"max_memory_mb": "big"}}, r"options\['max_memory_mb'\] must be a memory"),
        ({"method": "nlp", "options": {"max_memory_mb": float("nan")}}, r"options\['max_memory_mb'\] must be"),
        ({"method": "nlp", "options": {"max_memory_mb": -1}}, r"options\['max_memory_mb'\] must be .*> 0"),
        ({"method": "nlp", "options": {"verbose": "yes"}}, r"options\['verbose'\] must be True or False"),
        ({"method": "nlp", "options": {"prox": -1.0}}, r"options\['prox'\] must be a proximal weight"),
        (
            {"options": {"starts": 10**400}},
            r"options\['starts'\] must be a whole number of starts >= 1; got a 401-digit number \(about 1.0e\+400\)",
        ),
        ({"options": {"escapes": 10**6}}, r"options\['escapes'\] must be a whole number of saddle escapes"),
        ({"options": {"grid": "dense"}}, r"the post-check grid takes a whole number of points"),
        ({"options": {"grid": 2.5}}, r"the post-check grid takes a whole number of points"),
        ({"options": {"grid": -1}}, r"the post-check grid needs at least 2 points per coordinate; got \[-1\]"),
        ({"options": {"decay": 1e300}}, r"decay 1e\+300 \(1/s\) is beyond what double precision carries"),
        ({"options": {"decay": "0.1"}}, r"decay must be a positive rate \(1/s\); got '0.1'"),
    ],
)
def test_settings_of_the_wrong_type_or_range_are_refused_before_any_solve(how, match):
    with pytest.raises(OptionError, match=match):
        design(_problem(), **how)  # (starts = 10**400 ran without end before)


def test_a_post_check_spec_of_the_wrong_type_is_an_option_error():
    with pytest.raises(OptionError, match=r"min_decay must be a finite rate >= 0 \(1/s\); got 1j"):
        Spec(min_decay=1j)
    with pytest.raises(OptionError, match=r"min_damping must be a damping ratio in \[0, 1\]; got '0.5'"):
        Spec(min_damping="0.5")


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy's and scipy's own overflow warnings on the way
@pytest.mark.parametrize("scale", [1e-300, 1e-150, "Q"])
def test_a_numerical_breakdown_is_a_solver_failure_not_a_traceback(scale):
    A, B = _small()
    if scale == "Q":  # a weight near the smallest doubles (LinAlgError from the saddle check before)
        res = design(_problem(Q=np.eye(2) * 1e-320))
        scale = 1.0
    else:
        res = design(_problem(plant=Plant(A * scale, B)))  # finite, in range, but no rate double precision carries
    assert not res.success and res.status in ("invalid_number", "not_stabilizing")
    assert "rescale" in res.message
    assert exit_code(res) in (EXIT_SOLVER, EXIT_NOT_STABILIZING)
    json.dumps(res.to_dict(), allow_nan=False)
    assert np.isfinite(_problem(plant=Plant(A * scale, B)).weight_ratio()) is not None  # no ZeroDivisionError


def test_h2_norm_of_mismatched_or_non_finite_matrices_is_refused_by_name():
    A, B = _small()
    args = [A, np.eye(2), B, np.eye(2), np.eye(2), np.zeros((2, 1)), np.zeros((1, 2))]
    assert np.isfinite(h2_norm_squared(*args))
    bad = list(args)
    bad[1] = np.eye(3)  # B1 with 3 rows for 2 states (scipy's ValueError before)
    with pytest.raises(DimensionError, match=r"^h2_norm_squared: B1 must be 2x3"):
        h2_norm_squared(*bad)
    bad = list(args)
    bad[6] = np.zeros((1, 3))
    with pytest.raises(DimensionError, match=r"^h2_norm_squared: K must be 1x2"):
        h2_norm_squared(*bad)
    bad = list(args)
    bad[0] = np.array([[np.nan, 1.0], [0.0, -1.0]])
    with pytest.raises(ProblemError, match=r"^A has non-finite entries"):
        h2_norm_squared(*bad)
    with pytest.raises(ProblemError, match=r"discrete must be True or False"):
        h2_norm_squared(*args, discrete="yes")


def test_python_control_interop_takes_one_model_and_refuses_bad_points():
    control = pytest.importorskip("control")
    from mecc_nlp.forms.interop import problem_from_statespace

    A, B = _small()
    sys1 = control.ss(A, B, np.eye(2), np.zeros((2, 1)))
    p = problem_from_statespace(sys1, Q=np.eye(2), R=np.eye(1))  # one model, not a list (OSError before)
    assert p.n_points == 1 and p.n_states == 2
    with pytest.raises(ProblemError, match="takes a control.StateSpace or a list of them"):
        problem_from_statespace({sys1}, Q=np.eye(2), R=np.eye(1))
    res = design(p)
    with pytest.raises(ProblemError, match=r"^w must be parameter vectors, one row a point; got a string"):
        res.closed_loops(w="x")


def test_compensator_order_masks_and_arguments_are_checked():
    from mecc_nlp.forms.compensator import compensator_problem, design_compensator

    p = _problem()
    with pytest.raises(ProblemError, match=r"the compensator order 1,000 is beyond 2 x the plant's 2 states"):
        compensator_problem(p, 1000)  # (built a 1002-state problem and ran without end before)
    with pytest.raises(ProblemError, match=r"the compensator order .* is beyond"):
        compensator_problem(p, 10**400)  # (numpy's "maximum allowed dimension" before)
    with pytest.raises(ProblemError, match=r"^Dc_mask must be .*complex"):
        compensator_problem(p, 1, Dc_mask=[[1 + 0j, 1]])  # (cast to a boolean before)
    with pytest.raises(ProblemError, match=r"^Cc_mask must hold booleans"):
        compensator_problem(p, 1, Cc_mask=[[2.5]])
    with pytest.raises(ProblemError, match=r"^X0c must be a real matrix; got a string"):
        compensator_problem(p, 1, X0c="0")
    with pytest.raises(OptionError, match=r"design_compensator: unknown argument foo"):
        design_compensator(p, 1, foo=1)


def test_scenario_arguments_of_the_wrong_type_are_refused():
    from mecc_nlp.errors import ScenarioError

    with pytest.raises(ScenarioError, match="model must be a COMPleib model name"):
        compleib.problem(model=5)
    with pytest.raises(ScenarioError, match="model must be a COMPleib model name"):
        compleib.problem(model=None)
    with pytest.raises(ScenarioError, match="a COMPleib model is named by a string"):
        compleib.model(["AC15"])
    assert "model must be a COMPleib model name" in compleib.status(5)
    with pytest.raises(ProblemError, match="feedback must name outputs"):
        compleib.problem(model="AC15", feedback=3)
    with pytest.raises(ProblemError, match=r"^C must be a real matrix; got a string"):
        compleib.compleib_gain("x")
    for module in (rpv_lateral, rpv_lateral_direct):
        with pytest.raises(ProblemError, match="feedback must name states"):
            module.problem(points=4, feedback=3)
    # the shared mask builder every scenario (and a user's) calls: names as text, a list or a set
    from mecc_nlp.model.scenario import feedback_mask

    for bad in (3, ["v", 2], None.__class__):
        with pytest.raises(ProblemError, match=r"feedback must name the states to feed back.*\(of: v, p, r\)"):
            feedback_mask(bad, ["v", "p", "r"], 1)
    for good in ("v,r", ["v", "r"], {"r", "v"}):
        assert feedback_mask(good, ["v", "p", "r"], 1).tolist() == [[True, False, True]]


def _api_envelope_problem(**env):
    A, B = _small()
    args = {"names": ["c0"], "units": [""], "bounds": [(0.0, 1.0)], "to_w": np.asarray, **env}
    envelope = Envelope(**args)
    pts = PointSet([0.5], coords=[0.5], coord_names=["c0"])
    return Problem(Plant(Affine(A, np.diag([0.1, 0.0])), B), np.eye(2), np.eye(1), np.eye(2), pts, envelope=envelope)


def _raises(coords):
    raise ZeroDivisionError("division by zero")


def test_an_envelope_of_the_api_is_checked_and_its_functions_errors_named():
    with pytest.raises(ProblemError, match=r"^the envelope's to_w raised ZeroDivisionError on 101 points"):
        design(_api_envelope_problem(to_w=_raises))  # (a ZeroDivisionError traceback from the post-check before)
    with pytest.raises(ProblemError, match=r"^the envelope's density raised ZeroDivisionError"):
        design(_api_envelope_problem(density=_raises))
    with pytest.raises(ProblemError, match=r"^envelope bounds must be finite numbers"):
        _api_envelope_problem(bounds=[(0.0, np.inf)])
    with pytest.raises(ProblemError, match=r"^the envelope's to_w must be a callable"):
        _api_envelope_problem(to_w=5)
    with pytest.raises(ProblemError, match=r"^envelope names must be a list of 2 strings, in order; got a set"):
        Envelope({"a", "b"}, ["", ""], [(0.0, 1.0), (0.0, 1.0)], np.asarray)


def test_a_continuous_plant_given_a_sample_time_is_warned_about():
    A, B = _small()  # stable in continuous time, |z| > 1 as a discrete matrix
    with pytest.warns(MeccWarning, match=r"dt = 0.1 s makes A and B the matrices of a sampled plant.*discretize"):
        _problem(dt=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeccWarning)
        discretize(_problem(), 0.1)  # sampled: no warning
        Problem(Plant(np.array([[1.0, 0.1], [0.0, 0.9]]), np.array([[0.005], [0.1]])), np.eye(2), 1, np.eye(2), dt=0.1)


@pytest.mark.parametrize("tiny", [1e-300, 1e-30, 1e-14])
def test_a_tiny_weight_does_not_wreck_the_scaling(tiny):
    ref = design(_problem(Q=np.diag([1.0, 0.0])))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # scipy's near-singular Lyapunov notes
        res = design(_problem(Q=np.diag([1.0, tiny])))  # ('inaccurate' at 5e9, or 'saddle', before)
    assert res.success and res.cost == pytest.approx(ref.cost, rel=1e-9)


def test_a_sample_time_far_too_short_is_said_so_not_called_extreme_weights():
    with pytest.warns(MeccWarning, match=r"dt = 1e-12 s is very short against the plant's fastest mode"):
        p = discretize(_problem(), 1e-12)
    assert p.weight_note() == ""  # (was "R outweighs Q by a factor of about 2.0e+24")
    assert discretize(_problem(), 0.01).weight_ratio() == pytest.approx(_problem().weight_ratio(), rel=0.05)


def test_postcheck_and_uniform_grid_check_their_arguments():
    p = rpv_problem(points=4)
    with pytest.raises(ProblemError, match="postcheck needs a mecc_nlp.Problem first; got str"):
        postcheck("rpv_lateral", np.zeros((1, 5)))  # (AttributeError before)
    with pytest.raises(DimensionError, match=r"^gain must be 1x5 \(m x m'\); got 2x2"):
        postcheck(p, np.zeros((2, 2)))  # (numpy's matmul ValueError before)
    with pytest.raises(ProblemError, match=r"^gain must be .*complex"):
        postcheck(p, np.zeros((1, 5)) + 0j)  # (cast to real with a ComplexWarning before)
    with pytest.raises(OptionError, match="the post-check spec must be a mecc_nlp.Spec; got dict"):
        postcheck(p, np.zeros((1, 5)), spec={"min_decay": 1.0})
    res = design(p, options={"grid": 5})
    assert postcheck(p, res, grid=5).meets_spec  # a Result stands for its gain
    with pytest.raises(ProblemError, match=r"^each axis needs at least one point \(a whole number\); got 2.5"):
        mecc_nlp.uniform_grid([(0.0, 1.0)], 2.5)
    with pytest.raises(ProblemError, match=r"^bounds must be .*complex"):
        mecc_nlp.uniform_grid([(0.0, 1j)], 3)
    with pytest.raises(DimensionError, match=r"^bounds must be \(low, high\) pairs"):
        mecc_nlp.uniform_grid([(0.0, 1.0, 2.0)], 3)


def test_no_input_authority_is_said_without_a_traceback():
    res = design(_problem(plant=Plant(np.eye(2), np.zeros((2, 1)))))  # B = 0 (ZeroDivisionError before)
    assert res.status == "not_stabilizing" and "uncontrollable from the inputs" in res.message
    assert res.message.count("the mode 1 is uncontrollable") == 1  # a repeated eigenvalue said once
    assert _problem(plant=Plant(_small()[0], np.zeros((2, 1)))).weight_note() == ""


def test_a_per_model_matrix_at_no_model_s_number_is_refused():
    A, B = _small()
    per_model = Plant(ByModel([A, 2 * A], "A"), B)
    for w in (0.4, -1.0, 5.0):  # (0.4 read as model 0 and -1 as the last model before: silently)
        with pytest.raises(ProblemError, match=rf"^A is given per model \(models 0..1.*has w = {w:g}"):
            _problem(plant=per_model, points=PointSet([0.0, w]))
    assert _problem(plant=per_model, points=PointSet([0.0, 1.0])).n_points == 2
    with pytest.raises(ProblemError, match="by_model needs at least one matrix"):
        ByModel([], "A")
    with pytest.raises(ProblemError, match=r"^repeated takes a whole number of times >= 1; got 2.5"):
        PointSet([0.0, 1.0]).repeated(2.5)
    with pytest.raises(ProblemError, match=r"^the free gain values must be .*complex"):
        _problem().gain_from_free([1j, 2.0])


def test_huge_whole_numbers_are_echoed_by_their_size():
    from mecc_nlp.errors import compact, shown
    from mecc_nlp.forms.compensator import compensator_problem

    assert (
        shown(10**400) == "a 401-digit number (about 1.0e+400)"
        and shown(-(10**20)) == "a 21-digit number (about -1.0e+20)"
    )
    assert shown(12) == "12" and shown("x" * 100).endswith("...") and len(shown("x" * 100)) == 60
    assert compact(10**400) == "1.0e+400" and compact(123456) == "123,456" and compact(7, separators=False) == "7"
    p = rpv_problem(points=4)
    for call in (
        lambda: design(p, options={"starts": 10**400}),
        lambda: design(p, options={"escapes": -(10**50)}),
        lambda: design(p, options={"grid": 10**400}),
        lambda: compensator_problem(p, 10**400),
        lambda: rpv_problem(points=10**400),
    ):
        with pytest.raises(MeccError) as info:
            call()
        assert len(str(info.value)) < 600 and "0" * 30 not in str(info.value), str(info.value)[:200]
