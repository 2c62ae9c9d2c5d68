"""Designing without a start, verdicts when no gain exists, decay and damping
constraints, refinement, worst-case and blended objectives, several starts."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mecc_nlp import Affine, OptionError, Plant, PointSet, Problem, design
from mecc_nlp.cli import EXIT_NOT_STABILIZING, EXIT_OK, main
from mecc_nlp.scenarios import rpv_lateral
from mecc_nlp.studies.refine import refine

from .helpers import METHODS, cli_json, rpv_design, rpv_problem

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")


def test_v_p_is_designed_from_the_automatic_start():
    # Table 3, row v,p: the optimum sits near the stability boundary (docs/rpv.md)
    res = rpv_design(25, "v,p")
    assert res.success and res.start["how"].startswith("shift homotopy")
    # (the start search is one for every method, issue 14: its stages are reduced-space solves, no Ipopt)
    assert res.start["stages"] >= 1 and res.timings["start"] > 0 and res.method == "nlp"
    assert res.fun == pytest.approx(19353.72, rel=1e-6)  # paper: 19,344


@pytest.mark.parametrize("state", ["r", "delta_a"])  # phi alone stabilizes (tests/test_start.py)
def test_single_state_structures_get_the_no_stabilizing_gain_verdict(state, capsys):
    code = main(["design", "rpv_lateral", "--feedback", state, "--grid", "21", "--json"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_NOT_STABILIZING
    assert obj["status"] == "not_stabilizing" and obj["success"] is False
    assert obj["gain"] is None  # no gain is offered as a design
    best = max(max(z[0] for z in row) for row in obj["eigenvalues"])
    assert np.isfinite(best) and 0 < best < 0.2  # docs/rpv.md: about +0.08
    assert "best spectral abscissa +0.0" in obj["message"]
    if state == "delta_a":  # the aileron state sees nothing of the airframe: named as such
        assert "the mode 0.08898+2.001j is not seen by the outputs fed back" in obj["message"]
    else:
        assert f"no gain with feedback on {state} was found that stabilizes the 25 design points" in obj["message"]
        assert "add measured states" not in obj["message"]  # no advice without a proof


@pytest.mark.slow
def test_damping_constraint_with_refinement(capsys):
    # N = 9, full state (N = 25 took 40 s, over the 30 s a test may take): the unconstrained
    # design's smallest damping over the envelope is 0.081 (N = 25: 0.069, at 290 kt, 36,000 ft)
    free = rpv_design(9)
    assert free.postcheck.min_damping < 0.09
    code = main(["design", "rpv_lateral", "--points", "9", "--min-damping", "0.1", "--refine", "--json"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_OK and obj["success"] is True
    pc = obj["postcheck"]
    assert pc["meets_spec"] and pc["min_damping"] >= 0.1 and pc["spec"]["min_damping"] == 0.1
    assert pc["grid"] == [101, 101]
    assert obj["cost"] > free.fun  # the constraint costs something (measured +0.7 % at N = 9, +1.6 % at N = 25)
    rounds = obj["refinement"]
    assert len(rounds) >= 1 and rounds[-1]["meets_spec"] is True
    assert all({"round", "n_points", "cost", "max_real_eig", "min_damping", "added"} <= set(r) for r in rounds)


@pytest.mark.slow
def test_refinement_adds_the_worst_points_until_the_spec_holds():
    # designed at two interior points only: the low-speed, high-altitude corner is poorly damped
    p = rpv_problem(rpv_lateral.explicit_points([[400.0, 25_000.0], [350.0, 30_000.0]]))
    res = refine(p, options={"min_damping": 0.1, "grid": 41})
    h = res.refinement
    assert res.success and len(h) >= 2
    assert h[0]["meets_spec"] is False and h[0]["added"]
    assert {"airspeed": 290.0, "altitude": 36_000.0} in h[0]["added"]  # the worst point first
    assert h[-1]["meets_spec"] is True and h[-1]["n_points"] == 2 + sum(len(r["added"]) for r in h[:-1])


@pytest.mark.slow
def test_decay_constraint_holds_over_the_envelope():
    res = design(rpv_problem(25), options={"decay": 0.14})
    assert res.success
    assert res.postcheck.max_real_eig <= -0.14  # unconstrained: -0.133
    assert res.fun > rpv_design(25).fun


@pytest.mark.slow
def test_worst_case_objective_lowers_the_worst_point_cost():
    mean = rpv_design(25)
    worst = design(rpv_problem(25), options={"objective": "max"})
    assert worst.success and worst.objective["kind"] == "max"
    assert worst.per_point_cost.max() <= mean.per_point_cost.max()  # measured 23,231 vs 27,049
    assert worst.fun >= mean.fun  # ... at a higher mean cost
    blend = design(rpv_problem(25), options={"objective": "blend", "blend": 0.5})
    assert blend.success
    assert worst.per_point_cost.max() <= blend.per_point_cost.max() <= mean.per_point_cost.max()
    assert mean.fun <= blend.fun <= worst.fun


@pytest.mark.slow
def test_several_starts_report_the_optima_found():
    res = design(rpv_problem(25, "p,phi"), options={"starts": 3})
    assert res.success
    st = res.start["starts"]
    assert st["tried"] == 3 and st["converged"] >= 1 and st["distinct_optima"] >= 1
    assert res.fun == pytest.approx(14624.32, rel=1e-6)


def test_options_only_the_nlp_has_and_bad_values():
    p = rpv_problem(4)
    for method in ("gradient", "reduced"):
        msg = f"decay and damping constraints need the full-space NLP \\(method='nlp'\\), not the {method} method"
        with pytest.raises(OptionError, match=msg):
            design(p, method=method, options={"min_damping": 0.1})
        with pytest.raises(OptionError, match=f"the {method} method minimises the mean cost only"):
            design(p, method=method, options={"objective": "max"})
    # neutral values of the NLP's options are accepted by every method
    assert design(p, method="gradient", options={"objective": "mean", "decay": None}).success
    with pytest.raises(OptionError, match=r"the blend objective needs blend = lambda in \[0, 1\]; got 2"):
        design(p, options={"objective": "blend", "blend": 2})
    with pytest.raises(OptionError, match="unknown objective 'worst'; choose one of: mean, max, blend"):
        design(p, options={"objective": "worst"})
    with pytest.raises(OptionError, match="min_damping must be a damping ratio strictly between 0 and 1; got 1.5"):
        design(p, options={"min_damping": 1.5})


@pytest.mark.slow
def test_start_search_stabilizes_points_of_small_or_zero_weight():
    # the start only needs stability: the search weighs every point alike
    pts = rpv_lateral.explicit_points([[400.0, 25_000.0], [290.0, 36_000.0]], weights=[0.9, 0.1])
    res = design(rpv_problem(pts))
    assert res.success and res.postcheck.meets_spec
    zero = rpv_lateral.explicit_points([[400.0, 25_000.0], [290.0, 36_000.0]], weights=[1.0, 0.0])
    for method, options in (("nlp", {"ipopt": {"max_iter": 200}}), ("reduced", {})):
        res0 = design(rpv_problem(zero), method=method, options=options)
        assert res0.start["how"] != "failed" and res0.start["stages"] >= 0  # a start was found ...
        assert res0.checks["stable"]  # ... and the gain reported stabilizes both points
        # the infimum lies on the zero-weight point's stability boundary: not attained, never a success
        assert not res0.success, method


@pytest.mark.slow
def test_a_constraint_the_continuation_cannot_reach_is_no_success():
    res = design(rpv_problem(4), options={"min_damping": 0.7})
    assert not res.success and res.status == "iteration_limit"
    reached = re.search(
        r"the continuation's last feasible gain \(levels \[None, ([0-9.]+)\] of the targets \[None, 0.7\]\)",
        res.message,
    )
    assert reached and 0.069 < float(reached.group(1)) < 0.7  # beyond the unconstrained optimum's 0.069
    assert res.checks["stable"] and res.postcheck.meets_spec is False


@pytest.mark.parametrize("method", METHODS)
def test_an_uncontrollable_unstable_mode_is_named(method):
    # two states; the second is unstable (+0.5) at point 1 and the input cannot reach it
    A0 = np.array([[-1.0, 0.0], [0.0, -0.5]])
    A1 = np.array([[0.0, 0.0], [0.0, 1.0]])  # w = 1: the second mode at +0.5
    B = np.array([[1.0], [0.0]])
    p = Problem(Plant(Affine(A0, A1), B), np.eye(2), np.eye(1), np.eye(2), PointSet([[0.0], [1.0]]))
    res = design(p, method=method)
    assert res.status == "not_stabilizing" and not res.success
    assert "can stabilize design point 1" in res.message
    assert "the mode 0.5 is uncontrollable from the inputs" in res.message


def test_a_mode_the_fed_back_outputs_do_not_see_is_named():
    A = np.array([[0.2, 0.0], [0.0, -1.0]])  # unstable first state
    B = np.array([[1.0], [1.0]])
    p = Problem(Plant(A, B, np.eye(2)), np.eye(2), np.eye(1), np.eye(2), PointSet([[0.0]]), mask=[[False, True]])
    res = design(p)
    assert res.status == "not_stabilizing"
    assert "the mode 0.2 is not seen by the outputs fed back" in res.message
    assert "feed back (or measure) outputs that see it, or leave that point out" in res.message
    assert "inputs so that they reach it" not in res.message  # the input reaches it already
