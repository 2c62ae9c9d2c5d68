"""Point rules as quadrature, densities, the envelope cost, the convergence study,
and a plant given directly in physical coordinates."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mecc_nlp import ProblemError, design
from mecc_nlp.analysis.postcheck import envelope_cost
from mecc_nlp.cli import EXIT_OK, main
from mecc_nlp.model.points import box_rule, gauss_legendre
from mecc_nlp.scenarios import rpv_lateral, rpv_lateral_direct

from .helpers import cli_json, rpv_design, rpv_problem, strict_json_loads

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

BOX = [(290.0, 425.0), (20_000.0, 36_000.0)]


@pytest.mark.parametrize("k", [1, 2, 4, 6])
def test_gauss_legendre_is_exact_to_degree_2k_minus_1(k):
    coords, w = gauss_legendre(BOX, k)
    assert coords.shape == (k * k, 2) and w.sum() == pytest.approx(1.0)
    x = (coords[:, 0] - 290.0) / 135.0  # on [0, 1]
    y = (coords[:, 1] - 20_000.0) / 16_000.0
    for p in range(2 * k):
        for q in range(2 * k - p):
            # the mean of x^p y^q over the unit square is 1 / ((p + 1)(q + 1))
            assert w @ (x**p * y**q) == pytest.approx(1.0 / ((p + 1) * (q + 1)), rel=1e-12)
    # degree 2k is not integrated exactly
    assert abs(w @ x ** (2 * k) - 1.0 / (2 * k + 1)) > 1e-10


def test_sobol_converges_on_a_smooth_integrand():
    exact = (np.exp(1) - 1) ** 2  # the mean of exp(x + y) over the unit square
    errs = []
    for N in (16, 256, 4096):
        coords, w = box_rule([(0, 1), (0, 1)], N, "sobol")
        assert_allclose(w, 1.0 / N)
        errs.append(abs(w @ np.exp(coords.sum(axis=1)) - exact))
    assert errs[2] < errs[1] < errs[0] and errs[2] < 1e-4


def test_uniform_rule_is_the_papers_grid_with_equal_weights():
    p = rpv_problem(25)  # the default: Tables 1 and 3 are reproduced on it (test_agreement.py)
    q = rpv_problem(25, rule="uniform")
    assert_allclose(p.points.coords, q.points.coords)
    assert_allclose(p.weights, 1 / 25)


def test_density_weights_the_points():
    p = rpv_problem(16, rule="gauss", density="cruise")
    coords, w = gauss_legendre(BOX, 4)
    expected = w * rpv_lateral.cruise_density(coords)
    assert_allclose(p.weights, expected / expected.sum(), rtol=1e-12)
    assert_allclose(p.points.coords, coords)
    with pytest.raises(ProblemError, match="unknown density 'busy'; choose one of: uniform, cruise"):
        rpv_problem(16, rule="gauss", density="busy")
    with pytest.raises(ProblemError, match="the gauss rule is a tensor grid: N must be a perfect square"):
        rpv_problem(10, rule="gauss")


def test_envelope_cost_agrees_between_two_rules_to_its_error():
    res = rpv_design(25)
    a = res.envelope_cost
    b = envelope_cost(res.problem, res.gain, orders=(20, 32))
    assert np.isfinite(a.value) and a.error < 1e-6 * a.value
    assert abs(a.value - b.value) <= max(10 * (a.error + b.error), 1e-9 * a.value)
    d = res.to_dict()
    assert d["envelope_cost"] == pytest.approx(a.value) and d["envelope_cost_error"] == pytest.approx(a.error)


def test_unstable_somewhere_means_infinite_envelope_cost():
    from mecc_nlp.studies.baseline import nominal_lqr

    lqr = nominal_lqr(rpv_problem(rpv_lateral.explicit_points([[400.0, 25_000.0]])))
    assert lqr.status == "postcheck_failed"
    assert lqr.envelope_cost.value == np.inf and "unstable on 0.098 % of the envelope" in lqr.envelope_cost.note


def test_gauss_design_converges_and_beats_the_uniform_grid():
    # issue 5: the 4 x 4 Gauss-Legendre design's envelope cost is within 0.01 % of that of
    # a fine Gauss-Legendre design (8 x 8 here to keep the suite fast; 24 x 24 in the note)
    g4 = design(rpv_problem(16, rule="gauss"))
    g8 = design(rpv_problem(64, rule="gauss"))
    u100 = rpv_design(100)
    e4, e8, eu = g4.envelope_cost.value, g8.envelope_cost.value, u100.envelope_cost.value
    assert abs(e4 / e8 - 1) < 1e-4
    assert eu / e8 - 1 > 1e-3  # the paper's N = 100 grid: +0.15 %


def test_plant_given_directly_in_airspeed_and_altitude_matches_the_affine_one():
    direct = design(rpv_lateral_direct.problem(points=9))
    affine = rpv_design(9)
    assert direct.success
    assert_allclose(direct.fun, affine.fun, rtol=1e-8)
    assert_allclose(direct.gain, affine.gain, rtol=1e-5, atol=1e-8)
    assert direct.postcheck.meets_spec


def test_convergence_command(tmp_path, capsys):
    code = main(["convergence", "rpv_lateral", "--rules", "uniform,gauss", "--points", "4,10", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == EXIT_OK and "envelope cost" in out
    rows = strict_json_loads((tmp_path / "convergence.json").read_text(), "convergence")
    assert {(r["rule"], r["N"]) for r in rows} == {("uniform", 4), ("uniform", 10), ("gauss", 4), ("gauss", 10)}
    assert all("skipped" in r for r in rows if r["N"] == 10)  # not a square: recorded, not a crash
    done = [r for r in rows if "skipped" not in r]
    assert all(r["success"] and r["envelope_cost"] > 0 for r in done)
    pytest.importorskip("matplotlib")
    assert (tmp_path / "convergence.png").stat().st_size > 10_000


def test_design_with_rule_density_and_points_file(tmp_path, capsys):
    code = main(["design", "rpv_lateral", "--rule", "gauss", "--points", "9", "--density", "cruise", "--json"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_OK and obj["problem"]["rule"] == "gauss" and obj["problem"]["density"] == "cruise"
    f = tmp_path / "points.csv"
    f.write_text("# airspeed, altitude, weight\n290,36000,1\n425,20000,3\n400,25000,6\n")
    code = main(["design", "rpv_lateral", "--rule", "file", "--points-file", str(f), "--json"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_OK and obj["weights"] == [0.1, 0.3, 0.6]
    assert obj["points"][0] == {"airspeed": 290.0, "altitude": 36000.0}
