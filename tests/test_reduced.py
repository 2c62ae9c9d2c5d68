"""The reduced-space method: batched Lyapunov solves, exact derivatives, the Newton iteration,
and when ``method="auto"`` picks it."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_lyapunov

from mecc_nlp import OptionError, choose_method, design
from mecc_nlp.driver import nlp_within_crossover
from mecc_nlp.lq.lyapunov import EigLyapunov
from mecc_nlp.methods.base import REGISTRY, Outcome
from mecc_nlp.methods.reduced import ReducedCost

from .helpers import random_plant_problem, rpv_design, rpv_problem

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")


def stable_stack(seed: int, N: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((N, n, n))
    shift = np.linalg.eigvals(A).real.max(axis=1) + rng.uniform(0.1, 2.0, N)
    return A - shift[:, None, None] * np.eye(n)


@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_batched_lyapunov_solves_match_scipy(n):
    A = stable_stack(n, 40, n)
    rng = np.random.default_rng(n + 100)
    M = rng.standard_normal((3, 40, n, n))
    E = EigLyapunov(A)
    X, Y = E.solve(M), E.solve_transposed(M)
    for k in range(3):
        for i in range(0, 40, 7):
            ref = solve_continuous_lyapunov(A[i], -M[k, i])
            assert_allclose(X[k, i], ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())
            ref = solve_continuous_lyapunov(A[i].T, -M[k, i])
            assert_allclose(Y[k, i], ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())


def test_a_nearly_defective_closed_loop_falls_back_to_scipy():
    A = stable_stack(3, 6, 3)
    A[2] = np.array([[-1.0, 1e4, 0.0], [0.0, -1.0 - 1e-9, 1e4], [0.0, 0.0, -1.0 - 2e-9]])  # a Jordan-like block
    E = EigLyapunov(A)
    assert E.fallback >= 1 and 2 in E.bad
    Q = np.eye(3)
    S = E.solve_transposed(Q, symmetric=True)
    for i in range(6):
        res = A[i].T @ S[i] + S[i] @ A[i] + Q
        assert np.abs(res).max() <= 1e-8 * max(1.0, np.abs(S[i]).max() * np.abs(A[i]).max())


def _sampled(points, feedback):
    import warnings

    from mecc_nlp import MeccWarning
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        return rpv_lateral.problem(points=points, feedback=feedback, dt=0.05)


def _h2_cross():
    from mecc_nlp.forms.h2 import h2_problem

    from .test_h2 import random_h2

    return h2_problem(*random_h2(7, nw=4))


@pytest.mark.parametrize("case", ["continuous", "discrete", "discrete, shifted", "cross weight"])
def test_gradient_and_hessian_are_exact(case):
    if case == "cross weight":
        p = _h2_cross()
        cost = ReducedCost(p)
        x = cost.x_of(design(p, method="gradient").gain) * 1.05
    else:
        p = rpv_problem(9, "v,p,r,phi") if case == "continuous" else _sampled(9, "v,p,r,phi")
        cost = ReducedCost(p, shift=0.05 if case.endswith("shifted") else 0.0)
        x = cost.x_of(design(p, method="reduced").gain) * 1.05  # off the optimum: a nonzero gradient
    J, g, H = cost(x, 2)
    # the sampled loop's eigenvalues lie near 1: its cost is noisier, a longer step does better
    h = (1e-4 if p.discrete else 1e-6) * np.maximum(1.0, np.abs(x))
    g_fd = np.array([(cost(x + h[k] * e) - cost(x - h[k] * e)) / (2 * h[k]) for k, e in enumerate(np.eye(x.size))])
    H_fd = np.array(
        [(cost(x + h[k] * e, 1)[1] - cost(x - h[k] * e, 1)[1]) / (2 * h[k]) for k, e in enumerate(np.eye(x.size))]
    )
    # central differences of a cost near 1e4 with steps near 1e-6: about 1e-7 of the largest entry
    assert_allclose(g, g_fd, rtol=1e-5, atol=1e-6 * np.abs(g).max())
    assert_allclose(H, H_fd, rtol=1e-5, atol=1e-6 * np.abs(H).max())
    assert_allclose(H, H.T, rtol=1e-12, atol=1e-12 * np.abs(H).max())
    if case == "continuous":
        assert np.isinf(cost(x * 0.0 + 50.0))  # a destabilizing gain has infinite cost


def test_chunking_changes_nothing():
    p = rpv_problem(25)
    x = ReducedCost(p).x_of(rpv_design(25).gain)
    whole = ReducedCost(p)(x, 2)
    parts = ReducedCost(p, chunk=7)(x, 2)
    assert_allclose(parts[0], whole[0], rtol=1e-13)
    # at the optimum the gradient is a sum of large terms cancelling to ~1e-6: compare on the cost's scale
    assert_allclose(parts[1], whole[1], rtol=0, atol=1e-12 * whole[0])
    assert_allclose(parts[2], whole[2], rtol=1e-9, atol=1e-12 * np.abs(whole[2]).max())


def test_newton_converges_quadratically_to_the_gradient_methods_optimum():
    res = rpv_design(100, method="reduced")
    assert res.success and res.method == "reduced"
    assert res.checks["gradient_norm"] < 1e-8  # far below the 1e-5 the check requires
    assert_allclose(res.fun, rpv_design(100, method="gradient").fun, rtol=1e-9)


def test_steps_do_not_jump_into_another_component_of_the_stabilizing_set():
    # v,p: the start (from the shift homotopy) sits next to the stability boundary; an
    # unrestricted Newton step lands in a far component with a local minimum of 22,688
    res = rpv_design(25, "v,p", "reduced")
    assert res.success
    assert_allclose(res.fun, 19_353.72, rtol=1e-6)


def test_auto_runs_the_nlp_up_to_the_crossover_in_the_number_of_states():
    assert choose_method(None) == "nlp"
    assert choose_method({"grid": 51, "objective": "mean", "starts": 1, "decay": None}) == "nlp"
    big = random_plant_problem(12)  # full state, 2 inputs: n^3 / p = 1728 / 24 = 72
    assert not nlp_within_crossover(12, 24) and choose_method(None, big) == "reduced"
    assert nlp_within_crossover(10, 20) and choose_method(None, random_plant_problem(10)) == "nlp"
    assert nlp_within_crossover(5, 1) and not nlp_within_crossover(10, 6)
    for opts in ({"decay": 0.1}, {"min_damping": 0.2}, {"objective": "max"}):
        assert choose_method(opts) == choose_method(opts, big) == "nlp", opts
    # decided by the specification and the plant's size, never by which settings are present (issue 14)
    assert choose_method({"starts": 3}) == "nlp"
    res = design(rpv_problem(25))
    assert res.method == "nlp" and res.success
    assert (
        res.choice
        == "auto: the full-space NLP (5 states and 5 free gains (n^3 / p = 25): within the measured crossover)"
    )
    res = design(big)
    assert res.method == "reduced" and res.success and "past the measured crossover" in res.choice
    assert design(rpv_problem(4), options={"decay": 0.05}).method == "nlp"
    assert design(rpv_problem(4), method="nlp").choice == ""  # named, not chosen


def test_auto_hands_a_failed_direct_nlp_solve_to_the_reduced_method(monkeypatch):
    nlp = REGISTRY["nlp"]
    seen = {}

    def failing(problem, start, spec, settings):
        seen["rounds"] = settings.rounds
        return Outcome(start.gain, "iteration_limit", "Ipopt: Maximum_Iterations_Exceeded", 7)

    monkeypatch.setattr(nlp, "solve", failing)
    res = design(rpv_problem(4))
    assert seen["rounds"] is False  # under auto the NLP's own rounds give way to the reduced method
    assert res.method == "reduced" and res.success and res.nit > 7
    assert "its direct solve ended 'iteration_limit' after 7 iterations" in res.choice
    assert res.solver_stats["nlp_first"]["termination"] == "iteration_limit"
    # a method named is never switched
    res = design(rpv_problem(4), method="nlp")
    assert res.method == "nlp" and not res.success and seen["rounds"] is True


def test_the_quasi_newton_variant_reaches_the_same_optimum():
    p = rpv_problem(25, "v,p,r")
    exact = design(p, method="reduced", options={"hessian": "exact"})
    bfgs = design(p, method="reduced", options={"hessian": "bfgs"})
    assert exact.success and bfgs.success
    assert exact.solver_stats["hessian"] == "exact" and bfgs.solver_stats["hessian"] == "bfgs"
    assert_allclose(bfgs.fun, exact.fun, rtol=1e-9)
    assert bfgs.nit > exact.nit  # many more (cheaper) iterations
    with pytest.raises(OptionError, match="options\\['hessian'\\] must be 'auto', 'exact' or 'bfgs'; got 'newton'"):
        design(p, method="reduced", options={"hessian": "newton"})


def test_many_points_start_from_a_subset_optimum():
    res = rpv_design(100, method="reduced")
    coarse = res.start["coarse"]
    assert coarse["points"] == 25 and coarse["used"] is True
    assert res.nit <= 6  # from the subset's optimum Newton is nearly quadratic at once
    assert rpv_design(64, method="reduced").start["coarse"] is None  # below COARSE_MIN_POINTS


def test_batches_are_cut_to_fit_memory_and_do_not_change_the_answer():
    import mecc_nlp.methods.reduced as red

    p = rpv_problem(points=9)
    assert ReducedCost(p).chunk == 20_000  # the RPV: 160 p n^2 bytes a point, the option's 20,000 fit
    big = red.HESSIAN_BATCH_BYTES // (red.HESSIAN_BYTES_PER_POINT * 6 * 40**2)
    assert big == 349  # n = 40, p = 6: what 512 MiB holds
    one = design(p, method="reduced", options={"chunk": 2})
    assert one.success and one.fun == pytest.approx(rpv_design(9, method="reduced").fun, rel=1e-12)
