"""The result type, its serialisation, options, starts, and the status vocabulary.

An inaccurate or failed solve is never reported as success (the project's rule): every
non-optimal path below is checked for ``success is False``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mecc_nlp import DimensionError, OptionError, ProblemError, Result, StartError, design
from mecc_nlp.analysis.verify import build_result
from mecc_nlp.lq.cost import spectral_abscissa
from mecc_nlp.methods.nlp import IPOPT_STATUS, ipopt_status
from mecc_nlp.methods.start import MAX_FAILED_STAGES, NoStabilizingStart, candidates, find_start
from mecc_nlp.result import STATUSES
from mecc_nlp.studies.baseline import nominal_lqr

from .helpers import random_plant_problem, rpv_design, rpv_problem, valid

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

REQUIRED_KEYS = {"success", "status", "message", "method", "cost", "gain", "per_point_cost", "iterations"}
METHODS = ["nlp", "gradient"]


def _json_roundtrip(res: Result) -> dict:
    d = res.to_dict()
    text = json.dumps(d, allow_nan=False)  # strict JSON: no NaN or Infinity tokens
    assert json.loads(res.to_json()) == json.loads(text)
    return valid(json.loads(text))


# ------------------------------------------------------------ to_dict / JSON


@pytest.mark.parametrize("method", METHODS)
def test_to_dict_of_an_optimal_design(method):
    res = rpv_design(4, method=method)
    d = _json_roundtrip(res)
    assert REQUIRED_KEYS <= set(d)
    assert d["success"] is True
    assert d["status"] == "optimal"
    assert d["method"] == method
    assert d["message"] == res.message
    assert d["cost"] == pytest.approx(res.fun, rel=1e-15)
    assert_allclose(d["gain"], res.gain, rtol=0, atol=0)
    assert_allclose(d["per_point_cost"], res.per_point_cost, rtol=1e-15)
    assert d["iterations"] == res.nit > 0
    assert d["gain_rows"] == ["delta_a_c"]
    assert d["gain_columns"] == ["v", "p", "r", "phi", "delta_a"]
    assert len(d["points"]) == 4 and set(d["points"][0]) == {"airspeed", "altitude"}
    assert d["problem"]["atmosphere"] == "exponential"  # the choice is named in every result
    assert d["checks"]["stable"] is True


def test_to_dict_of_failed_results_is_strict_json():
    # infinite costs must not become the non-JSON token Infinity
    for res in (nominal_lqr(rpv_problem(points=4)), design(rpv_problem(points=4, feedback="r"))):
        d = _json_roundtrip(res)
        assert d["success"] is False
        assert d["status"] == "not_stabilizing"
        assert d["cost"] is None and "infinite" in d["cost_note"]  # strict JSON: null, and why
        assert d["gain"] is None and res.gain is None and d["best_gain"] == res.best_gain.tolist()


def test_repr_leads_with_success_cost_and_message():
    text = repr(rpv_design(4))
    lead = "Result(success=True, cost=12953.5, status='optimal', message='Ipopt: Solve_Succeeded (linear solver: "
    assert text.startswith(lead)


def test_result_fields():
    res = rpv_design(25)
    p = res.problem
    assert res.cost == res.fun
    assert res.gain.shape == (1, 5)
    assert res.per_point_cost.shape == (25,)
    assert res.S.shape == (25, 5, 5)
    assert res.eigenvalues.shape == (25, 5)
    assert_allclose(res.spectral_abscissa, spectral_abscissa(p, res.gain), rtol=1e-12)
    assert set(res.checks) >= {"max_real_eig", "stable", "max_lyapunov_residual", "gradient_norm"}
    assert res.gain_table()["delta_a_c"]["r"] == res.gain[0, 2]
    assert res.solver_stats["return_status"] == "Solve_Succeeded"
    assert res.timings["solve"] > 0


# ------------------------------------------------------------------ starts


@pytest.mark.parametrize("method", METHODS)
def test_non_stabilizing_user_start(method):
    p = rpv_problem(points=4)
    # the zero gain: the open loop is unstable at 290 kt / 36,000 ft (real part +0.089)
    with pytest.raises(StartError, match=r"does not stabilize design point 1 \(290 kt, 36,000 ft\).*\+0\.08898"):
        design(p, method=method, start=np.zeros((1, 5)))


def test_user_start_wrong_shape_and_structure():
    p = rpv_problem(points=4, feedback="v,p,r")
    with pytest.raises(DimensionError, match=r"start gain must be 1x5 \(m x m'\); got 2x2"):
        design(p, start=np.zeros((2, 2)))
    with pytest.raises(ProblemError, match=r"start gain\[0,3\] = 0.1 but that entry is a structural zero"):
        design(p, start=[[-0.01, 0.1, 1.5, 0.1, 0.0]])


@pytest.mark.parametrize("method", METHODS)
def test_user_start_from_a_result(method):
    # a Result is a valid start (its gain); the answer is the same optimum
    res = design(rpv_problem(points=4), method=method, start=rpv_design(9))
    assert res.success
    assert res.start["how"] == "given by the user"
    assert_allclose(res.start["gain"], rpv_design(9).gain)
    assert_allclose(res.fun, rpv_design(4).fun, rtol=1e-8)


# ------------------------------------------------------------------ options


def test_unknown_nlp_option_lists_valid_ones():
    # the start search is one for every method (issue 14): the NLP's own stage tolerance is gone
    valid = (
        "blend, decay, escapes, grid, ipopt, max_memory_mb, max_sensitivity, min_damping, objective, prox, rounds, "
        "spec, starts, verbose"
    )
    with pytest.raises(OptionError, match=f"unknown option 'tol' for the NLP; valid options are: {valid}"):
        design(rpv_problem(points=4), method="nlp", options={"tol": 1e-6})
    valid = "chunk, escapes, grid, hessian, max_iter, spec, starts, tol"  # several starts: any method (issue 14)
    with pytest.raises(
        OptionError,
        match=f"unknown option 'gtol' for the reduced method \\(did you mean 'tol'\\?\\); valid options are: {valid}",
    ):
        design(rpv_problem(points=4), method="reduced", options={"gtol": 1e-6})


def test_unknown_gradient_options_list_valid_ones():
    valid = "escapes, grid, gtol, max_iter, spec, starts"
    msg = f"unknown options 'a', 'b' for the gradient method; valid options are: {valid}"
    with pytest.raises(OptionError, match=msg):
        design(rpv_problem(points=4), method="gradient", options={"b": 1, "a": 2})


def test_unknown_method_and_bad_ipopt_options():
    p = rpv_problem(points=4)
    with pytest.raises(OptionError, match="unknown method 'newton'; choose one of: auto, nlp, reduced, gradient"):
        design(p, method="newton")
    with pytest.raises(OptionError, match=r"options\['ipopt'\] must be a dict of Ipopt options; got list"):
        design(p, method="nlp", options={"ipopt": ["max_iter", 2]})
    # settings never choose the method (issue 14): under "auto" a setting of another method is refused
    with pytest.raises(OptionError, match=r"option 'hessian' is a setting of the reduced method, not of the NLP "
                       r"\(which method='auto' chose for the mean objective without constraints\); "
                       r"pass method='reduced' to use it"):  # fmt: skip
        design(p, options={"hessian": "bfgs"})
    with pytest.raises(OptionError, match=r"option 'gtol' is a setting of the gradient method, not of the NLP"):
        design(p, options={"gtol": 1e-6})
    # past the crossover in the number of states auto runs the reduced method, and says so
    big = random_plant_problem(12)
    with pytest.raises(OptionError, match=r"option 'verbose' is a setting of the NLP, not of the reduced method"):
        design(big, options={"verbose": False})
    assert issubclass(OptionError, TypeError)


# ---------------------------------------------------------- iteration limits


def test_ipopt_iteration_limit_from_a_user_start():
    # a stabilizing start (the N = 9 optimum), no proximal rounds, two Ipopt iterations
    p = rpv_problem(points=4)
    res = design(p, start=rpv_design(9).gain, method="nlp", options={"ipopt": {"max_iter": 2}, "prox": 0})
    assert res.success is False
    assert res.status == "iteration_limit"
    assert res.message.startswith("Ipopt: Maximum_Iterations_Exceeded")
    assert res.nit == 2
    assert res.fun > rpv_design(4).fun  # not converged: above the optimum
    _json_roundtrip(res)


@pytest.mark.slow
def test_ipopt_iteration_limit_with_the_default_start():
    # the user's max_iter governs the final solve; the start-up stages run with their
    # own limit (500), so at N = 25 a start is found and the final solve is cut short
    res = design(rpv_problem(points=25, feedback="v,p"), method="nlp", options={"ipopt": {"max_iter": 2}})
    assert res.success is False
    assert res.status == "iteration_limit"
    assert res.start["how"].startswith("shift homotopy")


def test_ipopt_iteration_limit_with_proximal_rounds():
    # every proximal round hits the limit too, so none is accepted: still no success
    res = design(rpv_problem(points=4), start=rpv_design(9).gain, method="nlp", options={"ipopt": {"max_iter": 2}})
    assert res.success is False
    assert res.status == "iteration_limit"


def test_gradient_iteration_limit():
    res = design(rpv_problem(points=4), method="gradient", start=rpv_design(9).gain, options={"max_iter": 2})
    assert res.success is False
    assert res.status == "iteration_limit"
    assert res.nit == 2
    assert "relative gradient norm" in res.message


# ------------------------------------------------------- status vocabulary


def test_ipopt_statuses_map_into_the_vocabulary():
    assert set(IPOPT_STATUS.values()) <= set(STATUSES)
    assert ipopt_status("Solve_Succeeded") == "optimal"
    assert ipopt_status("Solved_To_Acceptable_Level") == "inaccurate"
    assert ipopt_status("Maximum_Iterations_Exceeded") == "iteration_limit"
    assert ipopt_status("Something_New") == "solver_error"


@pytest.mark.parametrize("status", ["inaccurate", "iteration_limit", "infeasible", "solver_error"])
def test_non_optimal_status_is_never_success(status):
    # even at the true optimum, a solver that did not report convergence is not trusted
    best = rpv_design(4)
    res = build_result(best.problem, best.gain, status=status, message="x", method="nlp", nit=1)
    assert res.success is False
    assert res.status == status


def test_optimal_claim_that_fails_verification():
    best = rpv_design(4)
    C = best.gain * 1.01
    res = build_result(best.problem, C, status="optimal", message="Ipopt: Solve_Succeeded", method="nlp", nit=1)
    assert res.success is False
    assert res.status == "verification_failed"
    assert "independent check failed: relative gradient norm" in res.message


# ------------------------------------------------------- no stabilizing gain


@pytest.mark.parametrize("method", METHODS)
def test_unstabilizable_structure_is_diagnosed(method):
    # docs/rpv.md: feedback on r alone cannot stabilize the envelope (best abscissa about +0.08)
    res = design(rpv_problem(points=4, feedback="r"), method=method)
    assert res.success is False
    assert res.status == "not_stabilizing"
    assert np.isinf(res.fun)
    assert "no gain with feedback on r was found that stabilizes the 4 design points" in res.message
    assert "290 kt, 36,000 ft" in res.message
    assert "tried: " in res.message and "minimising the worst spectral abscissa from" in res.message
    assert "add measured states" not in res.message  # r is seen and controllable: no proven advice
    assert res.spectral_abscissa.max() == pytest.approx(0.076, abs=0.01)
    assert np.all(res.best_gain[~res.problem.mask] == 0.0)


def test_failed_start_search_reports_the_best_gain_seen():
    # A stage solver that always makes things worse: the homotopy must give up, and the search
    # carry the best gain it saw (the abscissa minimiser's, better than every candidate), not the last one.
    p = rpv_problem(points=4, feedback="r")  # no gain on r alone stabilizes the 4 points
    best_candidate = min(spectral_abscissa(p, C).max() for _, C in candidates(p))
    assert best_candidate > 0
    worse = np.array([[0.0, 0.0, -5.0, 0.0, 0.0]])  # destabilizing yaw-rate feedback
    assert spectral_abscissa(p, worse).max() > best_candidate
    with pytest.raises(NoStabilizingStart) as info:
        find_start(p, lambda prob, C, sigma: worse)
    err = info.value
    assert err.abscissa.max() < best_candidate
    assert_allclose(spectral_abscissa(p, err.gain), err.abscissa, rtol=1e-12)
    assert len(err.history) == 1 + MAX_FAILED_STAGES  # retried with wider margins, then stopped
    assert err.tried["stages"] == 1 + MAX_FAILED_STAGES and err.tried["abscissa_starts"] > 1


def test_ipopt_time_limit_is_a_result_with_its_own_status():
    res = design(rpv_problem(points=4), method="nlp", start=rpv_design(9).gain,
                 options={"ipopt": {"max_cpu_time": 1e-6}, "prox": 0})  # fmt: skip
    assert res.success is False and res.status == "time_limit"
    assert "the gain reported is the start gain (no round improved on it)" in res.message
    assert res.checks["stable"]  # the best point known, labelled as such, still stabilizes
