"""An adversarial trial of issue 17's gain structures and gain schedules: the faults found, each
with its test (badly scaled ties, a --degree without --schedule, a schedule's gain asked for at
malformed coordinates, a user basis of no functions).

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py``.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import scipy.linalg as sl

from mecc_nlp import MeccWarning, OptionError, ProblemError, design, evaluate
from mecc_nlp.cli import EXIT_INPUT, main
from mecc_nlp.forms.schedule import Schedule, design_scheduled, scheduled_problem
from mecc_nlp.scenarios import rpv_lateral

from .helpers import cli_json, random_plant_problem, rpv_problem

METHODS = ("nlp", "reduced", "gradient")

KINDS: list[tuple[str, list[str]]] = [
    (
        "--degree without --schedule (silently a constant gain)",
        ["test_faults_structure::test_degree_without_schedule_is_refused_naming_schedule"],
    ),
    (
        "ScheduledGain.at at coordinates of the wrong size, non-finite or not numbers",
        ["test_faults_structure::test_a_scheduled_gain_at_bad_coordinates_is_refused_naming_them"],
    ),
    (
        "a user schedule basis of no functions",
        ["test_faults_structure::test_a_user_basis_of_no_functions_is_refused_as_such"],
    ),
    (
        "a schedule's gain file checked on other points (a computed variable rescaled: another C(sigma))",
        [
            "test_faults_structure::test_a_schedule_file_is_checked_on_other_points_as_the_gain_it_was_designed_as",
            "test_faults_structure::test_gain_files_of_one_schedule_over_other_ranges_are_refused_together",
        ],
    ),
    (
        "bad schedule ranges (not one finite lo < hi per variable)",
        [
            "test_faults_structure::test_bad_schedule_ranges_are_refused_naming_what_they_must_be",
            "test_faults_structure::test_a_schedule_file_with_bad_ranges_is_refused_naming_the_file",
        ],
    ),
    (
        "a gain equation nearly implied by the others (a huge, silent gain map)",
        ["test_faults_structure::test_a_nearly_implied_equation_is_warned_naming_it_and_the_coefficients_it_makes"],
    ),
    (
        "Problem.gains.project or residual of a gain of the wrong shape",
        ["test_faults_structure::test_a_gain_map_given_a_gain_of_the_wrong_shape_names_the_shape_it_takes"],
    ),
    (
        "--gain lqr with --schedule (a constant gain read as a schedule's)",
        ["test_faults_structure::test_the_lqr_gain_with_schedule_is_refused_as_a_constant_gain"],
    ),
    (
        "a --tie A=-B (a signed entry without its ratio)",
        ["test_faults_structure::test_a_signed_tie_without_a_ratio_says_to_write_the_ratio"],
    ),
]


def _scipy_cost(p, C) -> float:
    """sum_i p_i Tr(S_i X0), S_i from scipy's Lyapunov solver (continuous time, no cross weight)."""
    total = 0.0
    for i in range(p.n_points):
        A, B, H = p.A[i], p.B[i], p.H[i]
        K = C @ H
        Acl = A - B @ K
        assert np.linalg.eigvals(Acl).real.max() < 0
        S = sl.solve_continuous_lyapunov(Acl.T, -(p.Q + K.T @ p.R @ K))
        total += p.weights[i] * np.trace(S @ p.X0)
    return float(total)


@pytest.mark.parametrize("ratio", [1e-9, -1e-7, 1e9])
def test_a_tie_of_a_tiny_or_huge_ratio_is_designed_by_every_method_to_one_verified_optimum(ratio):
    # C[a] = ratio C[b] with |ratio| << 1 made b = C[a] / ratio depend on a: a parameter scaled by 1e9,
    # on which the reduced method hit its iteration limit and the gradient method failed verification
    p = random_plant_problem(4, m=2, points=4).derive(ties=[((0, 0), (0, 1), ratio)])
    assert np.abs(p.gains.basis).max() <= 1.0 + 1e-12  # the dependent entries' coefficients stay small
    costs = []
    for m in METHODS:
        res = design(p, method=m)
        assert res.success, (m, res.status, res.message)
        assert np.abs(p.gains.residual(res.gain)).max() <= 1e-12 * max(1.0, np.abs(res.gain).max())
        assert res.gain[0, 0] == pytest.approx(ratio * res.gain[0, 1], rel=1e-9, abs=1e-300)
        assert res.fun == pytest.approx(evaluate(p, res.gain).cost, rel=1e-12)
        assert res.fun == pytest.approx(_scipy_cost(p, res.gain), rel=1e-9)
        costs.append(res.fun)
    assert max(costs) == pytest.approx(min(costs), rel=1e-7)


@pytest.mark.parametrize(
    "argv",
    [
        ["design", "rpv_lateral", "--points", "4", "--degree", "2"],
        ["check", "rpv_lateral", "--points", "4", "--gain", "lqr", "--degree", "0"],
        ["response", "rpv_lateral", "--gain", "lqr", "--at", "300,30000", "--degree", "1"],
    ],
)
def test_degree_without_schedule_is_refused_naming_schedule(capsys, argv):
    # the --degree was dropped and a constant gain designed or checked, as if it had been asked for
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "--degree" in err and "needs --schedule" in err and "Traceback" not in err


@pytest.fixture(scope="module")
def scheduled_gain():
    return design_scheduled(rpv_problem(4), Schedule(["airspeed", "altitude"]), method="reduced").schedule


@pytest.mark.parametrize(
    "coords, words",
    [
        ([300.0], "shape (1,)"),  # an IndexError
        ([300.0, 30_000.0, 1.0], "shape (3,)"),  # silently the first two
        (np.ones((4, 3)), "shape (4, 3)"),
        (np.ones((2, 2, 2)), "shape (2, 2, 2)"),
        ([], "shape (0,)"),
        ([np.nan, 30_000.0], "finite"),  # a NaN gain
        ([300.0, np.inf], "finite"),
        (["a", "b"], "of numbers"),  # a ValueError
    ],
)
def test_a_scheduled_gain_at_bad_coordinates_is_refused_naming_them(scheduled_gain, coords, words):
    with pytest.raises(ProblemError, match="ScheduledGain.at takes") as exc:
        scheduled_gain.at(coords)
    assert words in str(exc.value) and "airspeed, altitude" in str(exc.value)


def test_a_scheduled_gain_at_good_coordinates_is_the_schedule():
    p = rpv_problem(4)
    res = design_scheduled(p, Schedule(["airspeed", "altitude"]), method="reduced")
    sg = res.schedule
    one = sg.at([300.0, 30_000.0])
    many = sg.at(np.array([[300.0, 30_000.0], [400.0, 22_000.0]]))
    assert one.shape == (p.n_inputs, p.n_outputs) and many.shape == (2, p.n_inputs, p.n_outputs)
    np.testing.assert_allclose(many[0], one, rtol=1e-15)
    # the scheduled problem's cost is the pointwise cost of C(sigma_i) on the constant problem
    sp = scheduled_problem(p, Schedule(["airspeed", "altitude"]))
    C = sg.at(p.points.coords)
    pointwise = sum(p.weights[i] * evaluate(_one_point(p, i), C[i]).cost for i in range(p.n_points))
    assert res.fun == pytest.approx(evaluate(sp, res.gain).cost, rel=1e-12)
    assert res.fun == pytest.approx(pointwise, rel=1e-9)


def _one_point(p, i):
    pts = p.points
    one = type(pts)(pts.w[i : i + 1], np.ones(1), pts.coords[i : i + 1], pts.coord_names, pts.coord_units, pts.rule)
    return p.derive(points=one)


@pytest.mark.parametrize("basis", [lambda s: np.zeros((len(s), 0)), lambda s: np.zeros((0, 2))])
def test_a_user_basis_of_no_functions_is_refused_as_such(basis):
    # an empty basis was reported as "mask has no free entry"
    with pytest.raises(ProblemError, match=r"J >= 1 functions.*M = 4 points; got shape"):
        scheduled_problem(rpv_problem(4), Schedule(["airspeed"], basis=basis))


def _schedule_file(tmp_path, capsys):
    """A dynamic-pressure schedule designed on four points (a narrow range of q) by the command line (it fails
    the envelope post-check, exit 1, but its file holds the gain)."""
    pts = tmp_path / "pts.csv"
    pts.write_text("300,25000\n350,30000\n400,35000\n290,21000\n")
    assert main(["design", "rpv_lateral", "--rule", "file", "--points-file", str(pts), "--schedule",
                 "dynamic_pressure", "--method", "reduced", "--json", "-q"]) in (0, 1)  # fmt: skip
    path = tmp_path / "q.json"
    path.write_text(capsys.readouterr().out)
    return path


def test_a_schedule_file_is_checked_on_other_points_as_the_gain_it_was_designed_as(tmp_path, capsys):
    # the check rescaled a computed variable over ITS points' range, so the coefficients meant another
    # C(sigma): a designed schedule unstable at 425 kt, 20,000 ft was checked 'stabilizing' at J = 13,428
    path = _schedule_file(tmp_path, capsys)
    sch = cli_json(path.read_text())["schedule"]
    (lo, hi), coef = sch["ranges"][0], np.array(sch["coefficients"])
    main(["check", "rpv_lateral", "--points", "16", "--gain", str(path), "--schedule", "dynamic_pressure", "--json",
          "-q"])  # fmt: skip
    out = cli_json(capsys.readouterr().out)
    # by hand: C(q) = C_0 + x C_1, x = q scaled to [-1, 1] over the design's range, at each of the 16 points
    p = rpv_problem(16)
    q = rpv_lateral.schedule_functions("exponential")["dynamic_pressure"](p.points.coords)
    x = 2 * (q - lo) / (hi - lo) - 1
    want = []
    for i in range(p.n_points):
        C = coef[0] + x[i] * coef[1]
        Acl = p.A[i] - p.B[i] @ C @ p.H[i]
        want.append(np.inf if np.linalg.eigvals(Acl).real.max() >= 0 else evaluate(_one_point(p, i), C).cost)
    got = [np.inf if v is None else v for v in out["per_point_cost"]]
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert np.isinf(want).any() and out["status"] == "not_stabilizing"  # this one is unstable somewhere


def test_gain_files_of_one_schedule_over_other_ranges_are_refused_together(tmp_path, capsys):
    path = _schedule_file(tmp_path, capsys)
    data = cli_json(path.read_text())
    data["schedule"]["ranges"] = [[0.3, 1.4]]
    other = tmp_path / "other.json"
    other.write_text(json.dumps(data))
    code = main(["response", "rpv_lateral", "--gain", str(path), "--gain", str(other), "--schedule",
                 "dynamic_pressure", "--at", "300,30000", "--initial", "phi=0.1", "-q"])  # fmt: skip
    assert code == EXIT_INPUT
    err = capsys.readouterr().err
    assert "different ranges" in err and "one at a time" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "ranges",
    [[(1.0, 0.0)], [(0.0, 1.0), (0.0, 2.0)], [(0.0, np.nan)], [(0.0,)], "wide", [(0.0, 1.0, 2.0)], [(2.0, 2.0)]],
)
def test_bad_schedule_ranges_are_refused_naming_what_they_must_be(ranges):
    with pytest.raises(OptionError, match=r"ranges must be one \(lo, hi\) per scheduling variable \(airspeed\)"):
        Schedule(["airspeed"], ranges=ranges)


def test_given_schedule_ranges_are_the_scaling_of_the_basis():
    p = rpv_problem(4)
    sp = scheduled_problem(p, Schedule(["airspeed"], ranges=[(290.0, 425.0)]))
    free = scheduled_problem(p, Schedule(["airspeed"]))  # the envelope's bounds: the same
    np.testing.assert_allclose(sp.H, free.H, rtol=1e-15)
    half = scheduled_problem(p, Schedule(["airspeed"], ranges=[(290.0, 560.0)]))
    x = 2 * (p.points.coords[:, 0] - 290.0) / 270.0 - 1  # the basis 1, x over the given range
    np.testing.assert_allclose(half.H[:, p.n_outputs :], x[:, None, None] * p.H, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("eps", [1e-9, 1e-7, -3e-8])
def test_a_nearly_implied_equation_is_warned_naming_it_and_the_coefficients_it_makes(eps):
    # two equations equal but for a 1e-9 coefficient made offsets of 1e6 in the gain map without a word
    p = random_plant_problem(4, m=2, points=4)
    eqs = [({(0, 0): 1.0, (0, 1): 1.0}, 0.2), ({(0, 0): 1.0, (0, 1): 1.0 + eps}, 0.2 + 1e-3)]
    with pytest.warns(MeccWarning, match=r"equations\[1\] .* nearly implied by .* coefficients of order \de\+0[6-9]"):
        q = p.derive(equations=eqs)
    assert np.abs(q.gains.offset).max() > 1e3  # what it warned of: the structure is that ill-conditioned


@pytest.mark.parametrize(
    "structure",
    [
        {"ties": [((0, 0), (0, 1), 1e-9)]},
        {"ties": [((0, 0), (0, 1)), ((0, 1), (0, 2)), ((0, 0), (0, 2))]},  # implied exactly
        {"equations": [({(0, 0): 1.0, (0, 1): 1.0}, 0.2), ({(0, 0): 2.0, (0, 1): 2.0}, 0.4)]},
        {"ties": [((0, 0), (1, 0), -2.0)], "fixed": [((1, 1), 0.2)]},
    ],
)
def test_a_well_posed_structure_is_not_warned_of(structure):
    p = random_plant_problem(4, m=2, points=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeccWarning)
        p.derive(**structure)


@pytest.mark.parametrize("C, words", [(np.ones((3, 3)), "shape (3, 3)"), (np.ones(8), "shape (8,)"), ("C", "numbers")])
@pytest.mark.parametrize("method", ["project", "residual"])
def test_a_gain_map_given_a_gain_of_the_wrong_shape_names_the_shape_it_takes(C, words, method):
    # Problem.gains.project(C), which the refusal of a gain off the structure points to, raised numpy's
    # "operands could not be broadcast together"
    p = random_plant_problem(4, m=2, points=4).derive(ties=[((0, 0), (1, 0))])
    with pytest.raises(ProblemError, match=rf"GainMap.{method} takes an m x m' = 2 x 4 matrix") as exc:
        getattr(p.gains, method)(C)
    assert words in str(exc.value)
    np.testing.assert_allclose(p.gains.project(np.ones((2, 4))), np.ones((2, 4)))


def test_no_stabilizing_gain_within_a_structure_says_the_search_was_within_it():
    # the verdict said "no gain with feedback on x1, x2, x3, x4 was found", as if the feedback were the cause,
    # when seven fixed values left one parameter to search
    p = random_plant_problem(4, m=2, points=4)
    fixed = [((i, j), 0.1) for i in range(2) for j in range(4) if (i, j) != (1, 3)]
    res = design(p.derive(fixed=fixed), method="reduced")
    assert res.status == "not_stabilizing" and res.gain is None
    assert "within the gain structure (fixed[0] ((u1, x1) = 0.1);" in res.message
    assert "and 4 more; 1 parameter(s) left)" in res.message


def test_a_checked_schedule_is_reported_as_the_schedule(tmp_path, capsys):
    # check printed the coefficients as one flat row of 'v*airspeed'... outputs and its JSON had no schedule
    assert main(["design", "rpv_lateral", "--points", "4", "--schedule", "airspeed", "--method", "reduced",
                 "--json", "-q"]) in (0, 1)  # fmt: skip
    path = tmp_path / "s.json"
    path.write_text(capsys.readouterr().out)
    designed = cli_json(path.read_text())["schedule"]
    argv = ["check", "rpv_lateral", "--points", "9", "--gain", str(path), "--schedule", "airspeed", "-q"]
    assert main([*argv, "--json"]) == 0
    got = cli_json(capsys.readouterr().out)["schedule"]
    assert got["ranges"] == designed["ranges"] and got["basis"] == ["1", "airspeed"]
    np.testing.assert_allclose(got["coefficients"], designed["coefficients"], rtol=1e-15)
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "C(sigma) = sum_j phi_j(sigma) C_j" in out and "scaled to [-1, 1] over airspeed 290..425" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["check", "rpv_lateral", "--points", "4", "--gain", "lqr", "--schedule", "airspeed"],
        ["response", "rpv_lateral", "--points", "4", "--gain", "lqr", "--schedule", "airspeed", "--at", "300,30000"],
    ],
)
def test_the_lqr_gain_with_schedule_is_refused_as_a_constant_gain(capsys, argv):
    # it said "the LQR baseline needs the full state as output (H = I at every point)", of the scheduled outputs
    assert main(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "--gain lqr is the nominal LQR gain, a constant one" in err and "without --schedule" in err


@pytest.mark.parametrize("ranges", [[[0.7, 0.5]], [[0.5]], "wide", [[0.5, None]]])
def test_a_schedule_file_with_bad_ranges_is_refused_naming_the_file(tmp_path, capsys, ranges):
    path = _schedule_file(tmp_path, capsys)
    data = cli_json(path.read_text())
    data["schedule"]["ranges"] = ranges
    path.write_text(json.dumps(data))
    code = main(["check", "rpv_lateral", "--points", "4", "--gain", str(path), "--schedule", "dynamic_pressure", "-q"])
    assert code == EXIT_INPUT
    err = capsys.readouterr().err
    assert f"gain file {str(path)!r}: its schedule's ranges are not valid" in err and "Traceback" not in err


@pytest.mark.parametrize("tie", ["p=-r", "p= -r", "p=+r"])
def test_a_signed_tie_without_a_ratio_says_to_write_the_ratio(capsys, tie):
    # it said "there is no output named '-r'"
    assert main(["design", "rpv_lateral", "--points", "4", "--tie", tie, "-q"]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "A=-1*B for C[A] = -C[B]" in err and "Traceback" not in err


def test_a_tie_of_ratio_minus_one_written_out_is_designed_as_such(capsys):
    assert main(["design", "rpv_lateral", "--points", "4", "--tie", "p=-1*r", "--json", "-q"]) == 0
    g = cli_json(capsys.readouterr().out)["gain"][0]
    assert g[1] == pytest.approx(-g[2], rel=1e-12) and g[1] != 0
