"""The vectorised Lyapunov solver (lq.lyapunov.KronLyapunov) and the batched cost evaluation that the
verification of every result uses (lq.cost.evaluate(batched=True)): equal to scipy's Bartels-Stewart
solver point by point, continuous and discrete, with a cross weight, a disturbance, a partly unstable
stack and beyond KRON_MAX_STATES (where it falls back to scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_lyapunov, solve_discrete_lyapunov

import mecc_nlp.lq.lyapunov as lyap
from mecc_nlp.lq.cost import evaluate
from mecc_nlp.lq.lyapunov import KRON_MAX_STATES, KronLyapunov

from .helpers import random_plant_problem, rpv_design, rpv_problem
from .test_reduced import _h2_cross, _sampled, stable_stack

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")


def _symmetric(seed: int, N: int, n: int) -> np.ndarray:
    M = np.random.default_rng(seed).standard_normal((N, n, n))
    return M + np.swapaxes(M, 1, 2)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
def test_continuous_solves_match_scipy(n):
    A = stable_stack(n, 30, n)
    M = _symmetric(n + 7, 30, n)
    K = KronLyapunov(A)
    X, Y = K.solve_transposed(M), K.solve(M)
    for i in range(30):
        ref = solve_continuous_lyapunov(A[i].T, -M[i])
        assert_allclose(X[i], ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())
        ref = solve_continuous_lyapunov(A[i], -M[i])
        assert_allclose(Y[i], ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())
    assert_allclose(X, np.swapaxes(X, 1, 2), rtol=0, atol=0)  # symmetric by construction


@pytest.mark.parametrize("n", [1, 2, 4, 7])
def test_discrete_solves_match_scipy(n):
    A = stable_stack(n, 30, n)
    A = A / (1.1 * np.abs(np.linalg.eigvals(A)).max(axis=1))[:, None, None]  # inside the unit circle
    M = _symmetric(n + 11, 30, n)
    K = KronLyapunov(A, discrete=True)
    X, Y = K.solve_transposed(M), K.solve(M)
    for i in range(30):
        ref = solve_discrete_lyapunov(A[i].T, M[i])
        assert_allclose(X[i], ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())
        ref = solve_discrete_lyapunov(A[i], M[i])
        assert_allclose(Y[i], ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())


def test_one_right_hand_side_for_every_point_and_batches(monkeypatch):
    A = stable_stack(3, 50, 4)
    Q = np.diag([1.0, 2.0, 3.0, 4.0])
    whole = KronLyapunov(A).solve_transposed(Q)
    monkeypatch.setattr(lyap, "KRON_CHUNK_ENTRIES", 7 * 100)  # batches of 7 points
    assert_allclose(KronLyapunov(A).solve_transposed(np.broadcast_to(Q, (50, 4, 4))), whole, rtol=1e-13)


def test_a_singular_operator_gives_a_non_finite_answer_not_an_error():
    A = stable_stack(5, 4, 3)
    A[1] = np.diag([1.0, -1.0, -2.0])  # eigenvalues 1 and -1: the operator is singular there
    X = KronLyapunov(A).solve_transposed(np.eye(3))
    assert not np.isfinite(X[1]).all()
    for i in (0, 2, 3):
        assert_allclose(X[i], solve_continuous_lyapunov(A[i].T, -np.eye(3)), rtol=1e-9)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="stack of square matrices"):
        KronLyapunov(np.zeros((3, 2, 4)))


def _agree(problem, C):
    """At the optimum C (where the gradient is rounding) and a little off it (where it is not)."""
    _agree_at(problem, C)
    _agree_at(problem, 0.97 * C)


def _agree_at(problem, C):
    ref = evaluate(problem, C, gradient=True)
    assert ref.stable.all()
    new = evaluate(problem, C, gradient=True, batched=True)
    assert_allclose(new.cost, ref.cost, rtol=1e-11)
    assert_allclose(new.per_point, ref.per_point, rtol=1e-10)
    assert_allclose(new.S, ref.S, rtol=1e-8, atol=1e-10 * np.nanmax(np.abs(ref.S)))
    if ref.gradient is not None:
        scale = np.abs(evaluate(problem, 0.97 * C, gradient=True).gradient).max()
        assert_allclose(new.gradient, ref.gradient, rtol=1e-8, atol=1e-9 * scale)
    assert_allclose(new.stable, ref.stable)


def test_the_batched_evaluation_equals_scipy_point_by_point_on_the_rpv():
    r = rpv_design(25)
    _agree(rpv_problem(100), r.gain)


def test_the_batched_evaluation_in_discrete_time_with_a_cross_weight_and_a_disturbance():
    from mecc_nlp import design

    p = _sampled(9, "p,r")

    r = design(p)
    _agree(p, r.gain)
    h = _h2_cross()
    _agree(h, design(h).gain)


def test_an_unstable_point_is_inf_in_both_and_the_rest_agree():
    p = rpv_problem(25)
    C = rpv_design(25).gain * 0.05  # too little feedback for the unstable corner
    ref = evaluate(p, C, batched=False)
    assert not ref.stable.all()
    new = evaluate(p, C, batched=True)
    assert np.array_equal(np.isinf(new.per_point), np.isinf(ref.per_point)) and new.cost == np.inf
    ok = ref.stable
    assert_allclose(new.per_point[ok], ref.per_point[ok], rtol=1e-10)


def test_beyond_the_size_limit_scipy_solves(monkeypatch):
    p = random_plant_problem(KRON_MAX_STATES + 1, points=3, seed=2)
    C = np.zeros((p.n_inputs, p.n_outputs))
    called = []
    monkeypatch.setattr(KronLyapunov, "__init__", lambda self, *a, **k: called.append(1))
    ev = evaluate(p, C, batched=True)
    ref = evaluate(p, C)
    assert not called and ev.stable.any()
    assert_allclose(ev.per_point[ev.stable], ref.per_point[ref.stable], rtol=1e-12)


def _lq_costs_of(p, C):
    from mecc_nlp.lq.cost import lq_costs

    return lq_costs(p.A, p.B, p.H, C, p.Q, p.R, p.covariances(C), p.cross, p.dt) + p.feedthrough_cost(C)


@pytest.mark.parametrize("case", ["rpv", "rpv partly unstable", "sampled", "cross and disturbance", "large"])
def test_the_batched_point_costs_equal_scipy_point_by_point(case, monkeypatch):
    from mecc_nlp import design
    from mecc_nlp.lq import cost

    if case.startswith("rpv"):
        p = rpv_problem(100)
        C = rpv_design(25).gain * (0.05 if case.endswith("unstable") else 1.0)
    elif case == "sampled":
        p = _sampled(9, "p,r")
        C = design(p).gain
    elif case == "cross and disturbance":
        p = _h2_cross()
        C = design(p).gain
    else:  # beyond LQ_COSTS_KRON_STATES: the eigendecomposition
        p = random_plant_problem(cost.LQ_COSTS_KRON_STATES + 2, points=6, seed=3)
        C = design(p, method="reduced").gain
        called = []
        original = KronLyapunov.__init__
        monkeypatch.setattr(KronLyapunov, "__init__", lambda self, *a, **k: called.append(1) or original(self, *a, **k))
    ref = evaluate(p, C).per_point
    got = _lq_costs_of(p, C)
    assert np.array_equal(np.isinf(got), np.isinf(ref)) and np.isinf(ref).any() == case.endswith("unstable")
    ok = np.isfinite(ref)
    assert_allclose(got[ok], ref[ok], rtol=1e-10)
    if case == "large":
        assert not called
