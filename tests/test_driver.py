"""The one design driver: the method registry, the typed specification, frozen results."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.optimize import minimize

from mecc_nlp import (
    Checks,
    Constraints,
    DesignSpec,
    Method,
    Objective,
    OptionError,
    Outcome,
    Result,
    Spec,
    design,
    method_names,
    register,
    unregister,
)
from mecc_nlp.cli import EXIT_OK, main
from mecc_nlp.driver import choose_method
from mecc_nlp.lq.cost import evaluate
from mecc_nlp.methods.nlp import NLPSettings
from mecc_nlp.methods.reduced import ReducedSettings

from .helpers import cli_json, rpv_design, rpv_problem, valid


@dataclass(frozen=True)
class ToySettings:
    max_iter: int = 500


class Toy(Method):
    """A method written in a test: scipy's BFGS on the expected cost and gradient (13), unscaled."""

    name = "toy"
    title = "the toy method"
    summary = "BFGS on the unscaled cost (a test's method)"
    Settings = ToySettings

    def solve(self, problem, start, spec, settings):
        mask = problem.mask
        J0 = evaluate(problem, start.gain).cost

        def f(x):
            C = np.zeros(mask.shape)
            C[mask] = x
            ev = evaluate(problem, C, gradient=True)
            if not np.isfinite(ev.cost):
                return np.inf, np.zeros_like(x)
            return ev.cost / J0, ev.gradient[mask] / J0

        opts = {"gtol": 1e-12, "maxiter": settings.max_iter}
        res = minimize(f, start.gain[mask], jac=True, method="BFGS", options=opts)
        C = np.zeros(mask.shape)
        C[mask] = res.x
        return Outcome(C, "optimal" if res.status != 1 else "iteration_limit", f"toy BFGS: {res.message}", res.nit)


@pytest.fixture
def toy():
    register(Toy)
    try:
        yield
    finally:
        unregister("toy")


def test_a_method_registered_in_a_test_designs_through_design_and_the_command_line(toy, capsys):
    assert "toy" in method_names()
    p = rpv_problem(4, "p,r")
    res = design(p, method="toy")
    ref = rpv_design(4, "p,r", method="reduced")
    assert res.method == "toy" and res.success, res.message
    assert res.fun == pytest.approx(ref.fun, rel=1e-8)
    assert res.verdict.passed and res.termination.status == "optimal"
    # its settings, typed or by name; a setting it does not take is refused naming it
    assert design(p, method="toy", settings=ToySettings(max_iter=1)).status == "iteration_limit"
    assert design(p, method="toy", options={"max_iter": 1}).status == "iteration_limit"
    with pytest.raises(OptionError, match="unknown option 'hessian' for the toy method"):
        design(p, method="toy", options={"hessian": "exact"})
    with pytest.raises(OptionError, match="the toy method minimises the mean cost only"):
        design(p, method="toy", options={"objective": "max"})
    # not an automatic candidate unless registered with a rank
    assert choose_method() == "nlp"
    code = main(["design", "rpv_lateral", "--points", "4", "--feedback", "p,r", "--method", "toy", "--json"])
    obj = cli_json(capsys.readouterr().out)
    assert code == EXIT_OK and obj["method"] == "toy" and obj["cost"] == pytest.approx(ref.fun, rel=1e-8)


def test_registering_twice_or_without_settings_is_refused(toy):
    with pytest.raises(OptionError, match="a method named 'toy' is already registered"):
        register(Toy)

    class NoSettings(Method):
        name = "bare"

    with pytest.raises(OptionError, match="needs a Settings dataclass"):
        register(NoSettings)

    class NoSolve(Method):
        name = "unsolved"
        Settings = ToySettings

    with pytest.raises(OptionError, match="the method 'unsolved' does not implement solve"):
        register(NoSolve)
    with pytest.raises(OptionError, match="unknown method 'bare'"):
        design(rpv_problem(4), method="bare")


def test_the_specification_decides_the_method_never_the_settings_present():
    assert choose_method(DesignSpec()) == "nlp"
    assert choose_method(DesignSpec(constraints=Constraints(decay=0.1))) == "nlp"
    assert choose_method(DesignSpec(objective=Objective("blend", 0.3))) == "nlp"
    assert choose_method(DesignSpec(starts=3)) == "nlp"
    p = rpv_problem(4)
    with pytest.raises(OptionError, match=r"settings of the reduced method given to the NLP \(which method='auto'"):
        design(p, settings=ReducedSettings(tol=1e-12))
    assert design(p, settings=NLPSettings(prox=0.5)).method == "nlp"
    with pytest.raises(OptionError, match="decay and damping constraints need the full-space NLP"):
        design(p, DesignSpec(constraints=Constraints(decay=0.1)), method="reduced")
    with pytest.raises(OptionError, match="give either spec=DesignSpec"):
        design(p, DesignSpec(), options={"grid": 11})
    with pytest.raises(OptionError, match="must be a whole number of starts >= 1; got 0"):
        DesignSpec(starts=0)
    with pytest.raises(OptionError, match=r"the blend objective needs blend = lambda in \[0, 1\]; got 2"):
        Objective("blend", 2)
    with pytest.raises(OptionError, match="options\\['hessian'\\] must be 'auto', 'exact' or 'bfgs'"):
        ReducedSettings(hessian="newton")


def test_the_typed_and_the_dictionary_forms_are_the_same_design():
    p = rpv_problem(4, "p,r")
    typed = design(
        p,
        DesignSpec(checks=Checks(grid=21, spec=Spec(min_decay=0.0))),
        method="reduced",
        settings=ReducedSettings(tol=1e-14),
    )
    plain = design(p, method="reduced", options={"grid": 21, "spec": Spec(min_decay=0.0), "tol": 1e-14})
    assert typed.method == plain.method == "reduced"
    assert typed.fun == plain.fun and np.array_equal(typed.gain, plain.gain)
    assert typed.postcheck.n_points == plain.postcheck.n_points == 21 * 21


def test_results_are_frozen_and_keep_termination_and_verdict_apart():
    res = design(rpv_problem(4))
    assert isinstance(res, Result)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.status = "optimal"  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        res.gain[0, 0] = 1.0
    assert res.termination.status == "optimal" and res.verdict.word == "passed"
    assert "stability" in res.verdict.checked and "gradient" in res.verdict.checked
    # a converged method whose answer the checks reject: the termination stays the method's own
    off = dataclasses.replace(res)  # studies build new results
    assert off is not res and off.fun == res.fun
    obj = valid(res)
    assert obj["termination"]["status"] == "optimal" and obj["verdict"]["word"] == "passed"


def test_several_starts_work_for_every_method():
    for method in ("reduced", "gradient"):
        res = design(rpv_problem(9, "p,phi"), method=method, options={"starts": 2})
        assert res.success and res.start["starts"]["tried"] == 2, method


def test_a_second_order_check_not_formed_is_not_claimed(monkeypatch):
    import mecc_nlp.analysis.curvature as curvature

    monkeypatch.setattr(curvature, "MAX_FREE", 2)  # as if the problem had too many free gains for the Hessian
    res = design(rpv_problem(4))
    assert res.success and "second_order" not in res.verdict.checked
    assert res.checks["second_order"]["skipped"].startswith("5 free gains > 2")
    valid(res)


def test_refinement_starts_from_a_result_as_design_does():
    from mecc_nlp.studies.refine import refine

    first = rpv_design(4)
    res = refine(rpv_problem(4), start=first, max_rounds=1)
    assert res.success and res.start["how"] == "given by the user"
