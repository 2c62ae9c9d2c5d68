"""Affine gain structures (issue 17, item 1): ties, ratios, fixed values and linear equations.

Each structure is checked against the same problem reparametrised by hand (tied outputs merged
into one output, a fixed gain moved into the plant and the weights), by all three methods, and
against a minimisation over the parameters written out here with scipy."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import minimize

from mecc_nlp import Plant, PointSet, Problem, ProblemError, design, evaluate
from mecc_nlp.model.gains import GainMap

from .helpers import cli_json, rpv_problem

METHODS = ("nlp", "reduced", "gradient")

#: The bad gain structures (tests/test_bad_inputs.py's catalogue).
KINDS: list[tuple[str, list[str]]] = [
    (
        "a bad tie, fixed value or equation (self tie, unknown name or index, zero or non-finite ratio, malformed "
        "item, only zero coefficients, contradicting or fixing everything)",
        ["test_gain_structure::test_a_bad_gain_structure_is_refused_with_the_entry_or_constraint_named"],
    ),
    (
        "a tie on a structural zero",
        ["test_gain_structure::test_a_tie_to_a_structural_zero_names_the_entry_and_what_to_do"],
    ),
    (
        "a gain off the structure's ties",
        ["test_gain_structure::test_a_gain_off_the_structure_is_refused_by_evaluate_with_the_entry_named"],
    ),
    (
        "a malformed --tie or --fix",
        ["test_gain_structure::test_a_bad_tie_or_fix_on_the_command_line_exits_2_naming_it"],
    ),
]


def _hand(p, H, Q=None, cross=None, A=None, mask=None):
    """The same design points with other matrices (a plant of point-indexed matrices)."""
    A = p.A if A is None else A
    idx = np.arange(p.n_points)
    plant = Plant.from_function(lambda w: (A[int(w[0])], p.B[int(w[0])], H[int(w[0])]))
    pts = PointSet(idx[:, None].astype(float), p.weights)
    return Problem(plant, p.Q if Q is None else Q, p.R, p.X0, pts, mask=mask, cross=cross)


@pytest.mark.parametrize("ratio", [1.0, -0.4])
def test_a_tie_equals_the_problem_with_the_tied_outputs_merged_by_hand(ratio):
    # C[p] = ratio C[r]: u = -(... + c_r (ratio p + r) ...), one output ratio p + r in their place
    p = rpv_problem(9)
    tied = p.derive(ties=[((0, "p"), (0, "r"), ratio)] if ratio != 1 else [((0, "p"), (0, "r"))])
    assert tied.n_free == 4 and tied.structured
    T = np.array([[1, 0, 0, 0, 0], [0, ratio, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]], dtype=float)
    hand = _hand(p, T @ p.H)
    ref = design(hand, method="reduced")
    assert ref.success
    for m in METHODS:
        res = design(tied, method=m)
        assert res.success, (m, res.message)
        assert res.fun == pytest.approx(ref.fun, rel=1e-9), m
        C = res.gain
        assert C[0, 1] == pytest.approx(ratio * C[0, 2], rel=1e-12)  # the tie holds exactly
        assert_allclose(C @ np.linalg.pinv(T), ref.gain, rtol=1e-5, atol=1e-8 * np.abs(ref.gain).max())
    free = design(p, method="reduced")
    assert ref.fun >= free.fun * (1 - 1e-12)  # a tie can only cost


def test_a_fixed_gain_equals_the_problem_with_it_moved_into_the_plant_by_hand():
    # u = -(C_f + F) x with F fixed: A - B F H, Q + H'F'R F H and the cross weight -H'F'R
    p = rpv_problem(9)
    free = design(p, method="reduced")
    value = 0.8 * float(free.gain[0, 3])  # near the optimum's bank-angle gain: the loop stays stable
    fixed = p.derive(fixed={(0, "phi"): value})
    assert fixed.n_free == 4
    F = np.zeros((1, 5))
    F[0, 3] = value
    A = p.A - p.B @ F @ p.H
    FH = F @ p.H[0]
    mask = np.array([[True, True, True, False, True]])
    hand = _hand(p, p.H, Q=p.Q + FH.T @ p.R @ FH, cross=-FH.T @ p.R, A=A, mask=mask)
    ref = design(hand, method="reduced")
    assert ref.success
    for m in METHODS:
        res = design(fixed, method=m)
        assert res.success, (m, res.message)
        assert res.gain[0, 3] == value
        assert res.fun == pytest.approx(ref.fun, rel=1e-9), m
        assert_allclose(res.gain - F, ref.gain, rtol=1e-5, atol=1e-8)


def test_a_linear_equation_agrees_with_a_minimisation_over_its_parameters_written_out_here():
    # 2 C[v] + C[p] - C[r] = 0.1 and C[phi] = C[delta_a]: three parameters left
    p = rpv_problem(4)
    eq = p.derive(
        equations=[({(0, "v"): 2.0, (0, "p"): 1.0, (0, "r"): -1.0}, 0.1)], ties=[((0, "phi"), (0, "delta_a"))]
    )
    assert eq.n_free == 3

    def gain(t):  # t = (C[v], C[p], C[phi]) by hand
        return np.array([[t[0], t[1], 2 * t[0] + t[1] - 0.1, t[2], t[2]]])

    def f(t):
        ev = evaluate(eq, gain(t), gradient=True)
        if ev.gradient is None:  # a trial step past the stability boundary: the cost is infinite
            return np.inf, np.zeros(3)
        G = ev.gradient[0]
        return ev.cost, np.array([G[0] + 2 * G[2], G[1] + G[2], G[3] + G[4]])

    res = {m: design(eq, method=m) for m in METHODS}
    for m, r in res.items():
        assert r.success, (m, r.message)
        C = r.gain[0]
        assert 2 * C[0] + C[1] - C[2] == pytest.approx(0.1, abs=1e-12) and C[3] == C[4]
    t0 = res["reduced"].gain[0, [0, 1, 3]] * 1.02  # near by, stabilizing
    ind = minimize(f, t0, jac=True, method="BFGS", options={"gtol": 1e-10 * res["reduced"].fun, "maxiter": 500})
    for m, r in res.items():
        assert r.fun == pytest.approx(ind.fun, rel=1e-9), m


def test_the_gain_map_of_a_structure_reads_and_writes_its_parameters():
    mask = np.array([[True, True, False], [True, True, True]])
    rows_problem = rpv_problem(1)  # only for names below; the map itself is generic
    from mecc_nlp.model.gains import constraint_rows, gain_map

    names_in, names_out = ["a", "b"], ["x", "y", "z"]
    rows = constraint_rows(mask, names_in, names_out, ties=[(("a", "y"), ("b", "z"), 2.0)], fixed={("b", "x"): 3.0})
    gm = gain_map(mask, rows)
    assert gm.n == 3 and not gm.is_mask
    C = gm.gain([1.0, 2.0, 5.0])
    assert C[1, 0] == 3.0 and C[0, 1] == 2 * C[1, 2] and C[0, 2] == 0.0
    assert_allclose(gm.gain(gm.theta(C)), C)
    assert_allclose(gm.project(C + 0.0), C)
    G = np.arange(6.0).reshape(2, 3)
    assert_allclose(gm.pull(G), [np.sum(E * G) for E in gm.basis])
    plain = GainMap.from_mask(mask)
    assert plain.is_mask and plain.n == 5
    assert rows_problem.gains.is_mask and not rows_problem.structured


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"ties": [((0, "p"), (0, "p"))]}, "ties[0] ties entry (delta_a_c, p) to itself"),
        ({"ties": [((0, "p"), (0, "q"))]}, "no output named 'q'"),
        ({"ties": [((0, "p"), (1, "r"))]}, "input index 1 is outside 0..0"),
        ({"ties": [((0, "p"), (0, "r"), 0.0)]}, "a ratio of 0"),
        ({"ties": [((0, "p"), (0, "r"), float("nan"))]}, "ratio must be a finite number"),
        ({"ties": [((0, "p"),)]}, "a tie is (entry, entry)"),
        ({"fixed": {(0, "v"): 1.0, (0, "p"): 2.0}, "ties": [((0, "v"), (0, "p"))]}, "contradicts"),
        ({"fixed": {(0, k): 0.1 for k in ("v", "p", "r", "phi", "delta_a")}}, "no gain parameter is left"),
        ({"equations": [({(0, "v"): 0.0}, 1.0)]}, "only zero coefficients"),
        ({"equations": [({(0, "v"): 1.0}, 1.0), ({(0, "v"): 2.0}, 3.0)]}, "equations[1]"),
        ({"fixed": [((0, "v"),)]}, "a fixed value is (entry, value)"),
        ({"ties": "p=r"}, "ties must be a list"),
    ],
)
def test_a_bad_gain_structure_is_refused_with_the_entry_or_constraint_named(kw, words):
    with pytest.raises(ProblemError) as e:
        rpv_problem(1).derive(**kw)
    assert words in str(e.value)


def test_a_tie_to_a_structural_zero_names_the_entry_and_what_to_do():
    p = rpv_problem(1, feedback="p,r,phi")
    with pytest.raises(ProblemError, match=r"entry \(delta_a_c, v\) is a structural zero \(mask False\); free it"):
        p.derive(ties=[((0, "v"), (0, "p"))])


def test_a_gain_off_the_structure_is_refused_by_evaluate_with_the_entry_named():
    p = rpv_problem(4).derive(ties=[((0, "p"), (0, "r"))])
    with pytest.raises(ProblemError, match=r"does not satisfy the gain structure.*\(delta_a_c, (p|r)\)"):
        evaluate(p, np.array([[0.1, 0.2, 0.3, 0.4, 0.5]]))
    C = p.gains.project(np.array([[0.1, 0.2, 0.3, 0.4, 0.5]]))
    assert C[0, 1] == pytest.approx(C[0, 2]) and C[0, 1] == pytest.approx(0.25)
    p.check_gain(C)


def test_the_command_line_ties_and_fixes_entries_and_reports_the_structure(capsys):
    from mecc_nlp.cli import EXIT_OK, main

    code = main(["design", "rpv_lateral", "--points", "4", "--tie", "p=0.5*r", "--fix", "phi=0.3", "--json", "-q"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_OK and obj["success"]
    row = obj["gain"][0]
    assert row[1] == pytest.approx(0.5 * row[2], rel=1e-12) and row[3] == 0.3
    assert obj["problem"]["gain_structure"]["parameters"] == 3
    by_api = design(rpv_problem(4).derive(ties=[((0, "p"), (0, "r"), 0.5)], fixed={(0, "phi"): 0.3}))
    assert obj["cost"] == pytest.approx(by_api.fun, rel=1e-9)
    assert main(["design", "rpv_lateral", "--points", "4", "--tie", "p=0.5*r", "-q"]) == EXIT_OK
    assert "gain structure: 4 parameter(s); ties[0] ((delta_a_c, p) = 0.5 (delta_a_c, r))" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--tie", "p"], "--tie 'p': write A=B or A=R*B"),
        (["--tie", "p=x*r"], "the ratio 'x' is not a number"),
        (["--tie", "p=q"], "--tie: there is no output named 'q'; the outputs are v, p, r, phi, delta_a"),
        (["--tie", "rudder:p=r"], "--tie: there is no input named 'rudder'"),
        (["--fix", "phi=big"], "--fix 'phi=big': write A=VALUE with a number"),
        (["--feedback", "p,r", "--tie", "v=p"], "entry (delta_a_c, v) is a structural zero"),
        (["--fix", "p=1", "--fix", "p=2"], "contradicts"),
    ],
)
def test_a_bad_tie_or_fix_on_the_command_line_exits_2_naming_it(capsys, argv, words):
    from mecc_nlp.cli import EXIT_INPUT, main

    assert main(["design", "rpv_lateral", "--points", "4", "-q", *argv]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


def test_the_pointwise_lqr_bound_is_below_every_design_and_exact_for_a_family_that_does_not_vary():
    from mecc_nlp import Envelope
    from mecc_nlp.analysis.postcheck import envelope_cost, pointwise_lqr_bound
    from mecc_nlp.lq.cost import lqr_gain

    p = rpv_problem(9)
    bound = pointwise_lqr_bound(p)
    mecc = design(p, method="reduced")
    assert np.isfinite(bound.value) and bound.error < 1e-6 * bound.value
    assert bound.value < mecc.envelope_cost.value  # a constant gain cannot reach the pointwise optimum
    # a plant that does not depend on the envelope's coordinates: the one LQR gain attains the bound
    rng = np.random.default_rng(3)
    A = rng.standard_normal((3, 3)) - 2 * np.eye(3)
    B = rng.standard_normal((3, 2))
    env = Envelope(("s",), ("",), ((0.0, 1.0),), lambda c: np.asarray(c, dtype=float)[:, :1] * 0.0)
    flat = Problem(Plant(A, B), np.eye(3), np.eye(2), np.eye(3), PointSet(np.zeros((1, 1))), envelope=env)
    K = lqr_gain(A, B, np.eye(3), np.eye(2))
    assert pointwise_lqr_bound(flat).value == pytest.approx(envelope_cost(flat, K).value, rel=1e-10)
