"""Optimality and invariants of the designs, checked independently with scipy.

- the gradient (13) vanishes on the free gain entries at the NLP's answer;
- the NLP's multipliers are the L_i of eq. (14);
- N = 1 with full state is the LQR of scipy.linalg.solve_continuous_are;
- N identical points give the single-point answer;
- masked gain entries are exactly zero;
- scaling Q and R together scales the cost and leaves the gain alone.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov

from mecc_nlp import MeccWarning, Problem, design
from mecc_nlp.lq.cost import evaluate, lyapunov_residuals
from mecc_nlp.scenarios import rpv_lateral

from .helpers import rpv_design, rpv_problem

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

CASES = [(4, None), (25, None), (25, "v,p,r"), (25, "v,p"), (25, "p,phi")]


def _id(case):
    N, fb = case
    return f"N{N}-{fb or 'full'}"


def _lyap_S(p, C):
    """S_i of eq. (7) by scipy, at every design point."""
    Acl = p.A - p.B @ C @ p.H
    return np.stack(
        [solve_continuous_lyapunov(Acl[i].T, -(p.Q + p.H[i].T @ C.T @ p.R @ C @ p.H[i])) for i in range(p.n_points)]
    )


def _lyap_L(p, C):
    """L_i of eq. (14) by scipy, at every design point."""
    Acl = p.A - p.B @ C @ p.H
    return np.stack([solve_continuous_lyapunov(Acl[i], -p.X0) for i in range(p.n_points)])


def _relative_sensitivity(p, C):
    """|C_ij dJ/dC_ij| / J on the free entries: d ln J / d ln C_ij, dimensionless.

    The gain entries of the RPV differ by four orders of magnitude in size (and
    their units), so the raw gradient is not comparable across entries; the
    logarithmic sensitivity is: a value s means a 1 % change of C_ij changes J by
    s %.
    """
    ev = evaluate(p, C, gradient=True)
    return np.abs(C * ev.gradient)[p.mask] / ev.cost


def _keep(p, **changes):
    """The problem ``p`` with some of Q, R, X0 replaced (Q printed, so its warning is silenced)."""
    args = dict(Q=p.Q, R=p.R, X0=p.X0)
    args.update(changes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        return Problem(p.plant, args["Q"], args["R"], args["X0"], p.points, mask=p.mask)


# ------------------------------------------------------------- stationarity


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_gradient_13_vanishes_at_the_nlp_answer(case):
    res = rpv_design(*case)
    assert res.success
    p = res.problem
    # measured: at most 6e-10; a 1e-3 relative perturbation of one gain gives > 1e-5
    assert _relative_sensitivity(p, res.gain).max() < 1e-7
    assert res.checks["gradient_norm"] < 1e-8


def test_gradient_check_has_teeth():
    res = rpv_design(25)
    p = res.problem
    C = res.gain.copy()
    C[0, 0] *= 1.001
    assert _relative_sensitivity(p, C).max() > 1e-5


def test_gradient_on_structural_zeros_is_not_zero():
    # with feedback on v, p only, the optimum is constrained: the cost would still
    # fall by feeding back r, which is why v, p costs 19,354 and v, p, r 11,387
    res = rpv_design(25, "v,p")
    p = res.problem
    G = evaluate(p, res.gain, gradient=True).gradient
    assert np.abs(G[~p.mask]).max() > 1.0


def test_gradient_13_matches_finite_differences():
    # at a stabilizing gain away from the optimum, eq. (13) against central differences
    p = rpv_problem(points=9)
    C = rpv_design(25).gain * np.array([[1.05, 0.9, 1.02, 1.1, 0.95]])
    G = evaluate(p, C, gradient=True).gradient
    fd = np.zeros_like(C)
    for j in range(C.shape[1]):
        # 3e-4 relative: truncation error (h^2) and rounding in the Lyapunov solves
        # (1/h) balance there; measured agreement 2e-6
        h = 3e-4 * abs(C[0, j])
        Cp, Cm = C.copy(), C.copy()
        Cp[0, j] += h
        Cm[0, j] -= h
        fd[0, j] = (evaluate(p, Cp).cost - evaluate(p, Cm).cost) / (2 * h)
    assert_allclose(G, fd, rtol=2e-5)


# -------------------------------------------------------------- multipliers


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_nlp_multipliers_are_the_L_of_eq_14(case):
    # nlp.py's docstring: Ipopt's multipliers Lam_i of the (upper-triangle) Lyapunov
    # constraints in scaled coordinates satisfy Ac Lam_i + Lam_i Ac^T + p_i X0 / J_ref = 0
    # (off-diagonal multipliers halved, as each pair is imposed once). Unscaled,
    # J_ref Tx Lam_i Tx = p_i L_i, and Result.multipliers holds J_ref Tx Lam_i Tx / p_i,
    # so it must equal L_i of eq. (14) at the returned gain.
    res = rpv_design(*case)
    p = res.problem
    L = _lyap_L(p, res.gain)
    M = res.multipliers
    assert M.shape == (p.n_points, p.n_states, p.n_states)
    for i in range(p.n_points):  # measured: relative error at most 1e-9
        assert_allclose(M[i], L[i], rtol=1e-5, atol=1e-5 * np.abs(L[i]).max())


def test_gradient_method_has_no_multipliers():
    assert rpv_design(4, method="gradient").multipliers is None


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_S_cost_and_lyapunov_residual(case):
    res = rpv_design(*case)
    p = res.problem
    C = res.gain
    S = _lyap_S(p, C)
    scale = np.abs(S).max(axis=(1, 2))[:, None, None]
    assert_allclose(res.S, S, rtol=1e-8, atol=1e-10 * scale.max())
    Acl = p.A - p.B @ C @ p.H
    for i in range(p.n_points):
        M = p.Q + p.H[i].T @ C.T @ p.R @ C @ p.H[i]
        resid = res.S[i] @ Acl[i] + Acl[i].T @ res.S[i] + M
        assert np.linalg.norm(resid) <= 1e-9 * (
            2 * np.linalg.norm(res.S[i]) * np.linalg.norm(Acl[i]) + np.linalg.norm(M)
        )
    per = np.einsum("nij,ij->n", S, p.X0)
    assert_allclose(res.per_point_cost, per, rtol=1e-9)
    assert_allclose(res.fun, p.weights @ per, rtol=1e-9)
    assert res.checks["max_lyapunov_residual"] < 1e-9


# ------------------------------------------------------------- N = 1 is LQR


@pytest.mark.parametrize(
    "where",
    [
        "grid",  # the 1-point grid: the envelope's midpoint, 357.5 kt / 28,000 ft
        (290.0, 36_000.0),  # open-loop unstable; the nominal LQR does not stabilize it
    ],
)
@pytest.mark.parametrize("method", ["nlp", "reduced", "gradient"])
def test_single_point_full_state_is_lqr(where, method):
    pts = 1 if where == "grid" else rpv_lateral.explicit_points([where])
    p = rpv_problem(points=pts)
    P = solve_continuous_are(p.A[0], p.B[0], p.Q, p.R)
    K = np.linalg.solve(p.R, p.B[0].T @ P)
    res = design(p, method=method)
    assert res.success and res.status == "optimal", res.message
    # measured: gain within 1e-14 (NLP) and 1e-7 (gradient) of K, relative to max |K|
    assert_allclose(res.gain, K, rtol=1e-5, atol=1e-5 * np.abs(K).max())
    assert_allclose(res.fun, np.trace(P @ p.X0), rtol=1e-9)


# ------------------------------------------------------- repeated points


@pytest.mark.parametrize("method", ["nlp", "reduced", "gradient"])
def test_identical_points_give_the_single_point_answer(method):
    pts = rpv_lateral.explicit_points([[350.0, 30_000.0]])
    one = design(rpv_problem(points=pts), method=method)
    three = design(rpv_problem(points=pts.repeated(3)), method=method)
    assert one.success and three.success
    assert_allclose(three.fun, one.fun, rtol=1e-9)
    assert_allclose(three.per_point_cost, np.full(3, one.fun), rtol=1e-9)
    assert_allclose(three.gain, one.gain, rtol=1e-5, atol=1e-5 * np.abs(one.gain).max())


def test_repeating_every_grid_point_changes_nothing():
    base = rpv_design(4)
    twice = design(rpv_problem(points=rpv_lateral.grid_points(4).repeated(2)))
    assert twice.success
    assert twice.problem.n_points == 8
    assert_allclose(twice.fun, base.fun, rtol=1e-9)
    assert_allclose(twice.gain, base.gain, rtol=1e-5, atol=1e-5 * np.abs(base.gain).max())


# ------------------------------------------------------- structural zeros


@pytest.mark.parametrize("feedback", ["p", "p,r", "v,p", "v,p,phi", "v,p,r,phi"])
@pytest.mark.parametrize("method", ["nlp", "reduced", "gradient"])
def test_masked_entries_are_exactly_zero(feedback, method):
    res = rpv_design(25, feedback, method)
    mask = res.problem.mask
    assert np.all(res.gain[~mask] == 0.0)
    assert np.all(res.gain[mask] != 0.0)
    assert res.to_dict()["gain"][0][4] == 0.0  # delta_a is never fed back in Table 3


# ------------------------------------------------------- weight scaling


@pytest.mark.parametrize("factor", [7.5, 1e3, 1e-3])
@pytest.mark.parametrize("method", ["nlp", "reduced", "gradient"])
def test_scaling_Q_and_R_scales_the_cost_only(factor, method):
    base = rpv_design(4, method=method)
    p = base.problem
    res = design(_keep(p, Q=factor * p.Q, R=factor * p.R), method=method)
    assert res.success, res.message
    assert_allclose(res.fun, factor * base.fun, rtol=1e-8)
    assert_allclose(res.gain, base.gain, rtol=1e-5, atol=1e-5 * np.abs(base.gain).max())


@pytest.mark.parametrize("factor", [4.0, 1e-2])
def test_scaling_X0_scales_the_cost_only(factor):
    # J = sum p_i Tr(S_i X0) with S_i independent of X0
    base = rpv_design(4)
    p = base.problem
    res = design(_keep(p, X0=factor * p.X0))
    assert res.success, res.message
    assert_allclose(res.fun, factor * base.fun, rtol=1e-8)
    assert_allclose(res.gain, base.gain, rtol=1e-5, atol=1e-5 * np.abs(base.gain).max())


@pytest.mark.parametrize("dt", [None, 0.05], ids=["continuous", "discrete"])
def test_lyapunov_residuals_match_the_point_by_point_formula(dt):
    """The batched relative residual of eq. (7) (or its Stein form) equals the per-point formula,
    for S_i that do not solve it (perturbed) and at a zero S_i."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = rpv_lateral.problem(points=9, dt=dt)
    C = design(p, method="reduced").gain
    rng = np.random.default_rng(3)
    S = evaluate(p, C).S + 1e-3 * rng.standard_normal((p.n_points, p.n_states, p.n_states))
    S[4] = 0.0
    Ac, M = p.closed_loop(C), p.closed_loop_weight(C)
    want = []
    for i in range(p.n_points):
        if dt is None:
            r = S[i] @ Ac[i] + Ac[i].T @ S[i] + M[i]
            den = 2 * np.linalg.norm(S[i]) * np.linalg.norm(Ac[i]) + np.linalg.norm(M[i])
        else:
            r = Ac[i].T @ S[i] @ Ac[i] - S[i] + M[i]
            den = np.linalg.norm(S[i]) * (np.linalg.norm(Ac[i]) ** 2 + 1) + np.linalg.norm(M[i])
        want.append(np.linalg.norm(r) / den)
    got = lyapunov_residuals(p, C, S)
    assert_allclose(got, want, rtol=1e-12)
    assert got[4] == pytest.approx(1.0)  # S = 0 leaves M: the residual's whole size
