"""Seeded random plant families: the NLP and the gradient method agree, and every
successful result passes an independent scipy/numpy check.

Each case is an affine family in two parameters, A(w) = A0 + w1 A1 + w2 A2 (and
likewise B), with a general random output matrix H (m' outputs, not the state),
at N = 3 random points in [-1, 1]^2. Two kinds of family:

- "hurwitz": A0's eigenvalues shifted to real part <= -1 and small sensitivities,
  so that the zero gain stabilizes every point and a start always exists;
- "unstable": A0's spectral abscissa set to +0.3, so the start search has to work
  (for some seeds through the shift homotopy of mecc_nlp.methods.start).
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_lyapunov, solve_discrete_lyapunov

from mecc_nlp import Affine, Plant, PointSet, Problem, design

DIMS = [(2, 1, 1), (3, 1, 2), (4, 2, 2), (5, 2, 3)]  # (n, m, m')
SEEDS = [0, 1, 2]


def random_problem(seed: int, n: int, m: int, mp: int, *, abscissa: float = -1.0, N: int = 3) -> Problem:
    """A random affine plant family whose A0 has spectral abscissa ``abscissa``."""
    rng = np.random.default_rng(seed)
    A0 = rng.standard_normal((n, n))
    A0 -= (np.linalg.eigvals(A0).real.max() - abscissa) * np.eye(n)
    A1, A2 = 0.2 * rng.standard_normal((2, n, n))
    B0 = rng.standard_normal((n, m))
    B1, B2 = 0.1 * rng.standard_normal((2, n, m))
    H = rng.standard_normal((mp, n))
    G = rng.standard_normal((n, n))
    Q = G @ G.T / n + 0.1 * np.eye(n)
    F = rng.standard_normal((m, m))
    R = F @ F.T + 0.5 * np.eye(m)
    w = rng.uniform(-1.0, 1.0, (N, 2))
    return Problem(Plant(Affine(A0, A1, A2), Affine(B0, B1, B2), H), Q, R, np.eye(n), PointSet(w))


def hurwitz_problem(seed: int, n: int, m: int, mp: int) -> Problem:
    """A "hurwitz" family; if a seed's sensitivities were to push a point unstable,
    the next seed (deterministically) is used, so the zero gain is always a start."""
    for k in range(100):
        p = random_problem(1000 * seed + k, n, m, mp)
        if np.linalg.eigvals(p.A).real.max() < 0:
            return p
    raise AssertionError("no Hurwitz family found")  # pragma: no cover


def independent_check(p: Problem, res) -> None:
    """What success must mean, recomputed from the plant data with scipy and numpy."""
    C = res.gain
    assert C.shape == (p.n_inputs, p.n_outputs)
    costs = []
    for i in range(p.n_points):
        A, B, H = p.A[i], p.B[i], p.H[i]
        Acl = A - B @ C @ H
        K = C @ H  # u = -K x: the weight x'Q x + 2 x'N u + u'R u along the loop
        M = p.Q + K.T @ p.R @ K
        if p.cross is not None:
            M = M - p.cross @ K - K.T @ p.cross.T
        if p.dt is None:
            assert np.linalg.eigvals(Acl).real.max() < 0, f"unstable at point {i}"
            S = solve_continuous_lyapunov(Acl.T, -M)
            resid = res.S[i] @ Acl + Acl.T @ res.S[i] + M  # the result's S_i solves eq. (7) ...
            scale = 2 * np.linalg.norm(res.S[i]) * np.linalg.norm(Acl) + np.linalg.norm(M)
        else:  # ... or its Stein form
            assert np.abs(np.linalg.eigvals(Acl)).max() < 1, f"outside the unit circle at point {i}"
            S = solve_discrete_lyapunov(Acl.T, M)
            resid = Acl.T @ res.S[i] @ Acl - res.S[i] + M
            scale = np.linalg.norm(res.S[i]) * (np.linalg.norm(Acl) ** 2 + 1) + np.linalg.norm(M)
        assert np.linalg.norm(resid) <= 1e-9 * scale
        assert_allclose(res.S[i], S, rtol=1e-7, atol=1e-9 * np.abs(S).max())
        # and S is positive definite
        assert np.linalg.eigvalsh(0.5 * (S + S.T))[0] > 0
        costs.append(np.trace(S @ p.X0))
    assert_allclose(res.per_point_cost, costs, rtol=1e-9)
    assert_allclose(res.fun, p.weights @ np.array(costs), rtol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("dims", DIMS, ids=lambda d: "n{}m{}mp{}".format(*d))
def test_random_hurwitz_families(seed, dims):
    p = hurwitz_problem(seed, *dims)
    assert np.linalg.eigvals(p.A).real.max() < 0  # the zero gain is a start
    nlp = design(p, method="nlp")
    red = design(p, method="reduced")
    grad = design(p, method="gradient")
    for res in (nlp, red, grad):
        assert res.success, res.message
        assert res.status == "optimal"
        independent_check(p, res)
    # gains: measured agreement 2e-7 relative to the largest entry
    scale = np.abs(nlp.gain).max()
    for other in (red, grad):
        assert_allclose(nlp.fun, other.fun, rtol=1e-6)
        assert_allclose(nlp.gain, other.gain, rtol=1e-4, atol=1e-4 * scale)
    # a design never costs more than its start
    start = np.asarray(nlp.start["gain"])
    assert nlp.fun <= _cost(p, start) * (1 + 1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("dims", [(2, 1, 2), (3, 2, 2), (4, 2, 3)], ids=lambda d: "n{}m{}mp{}".format(*d))
def test_random_unstable_families(seed, dims):
    p = random_problem(seed + 3, *dims, abscissa=0.3)
    assert np.linalg.eigvals(p.A).real.max() > 0  # the zero gain is no start
    nlp = design(p, method="nlp")
    red = design(p, method="reduced")
    grad = design(p, method="gradient")
    for res in (nlp, red, grad):
        assert res.success, res.message
        independent_check(p, res)
    assert_allclose(nlp.fun, grad.fun, rtol=1e-6)
    assert_allclose(red.fun, grad.fun, rtol=1e-6)


def test_unstable_family_needs_the_homotopy():
    # seed 3, (n, m, m') = (3, 2, 2): neither the zero gain nor the nominal LQR
    # gain (mapped through pinv(H)) stabilizes the three points
    p = random_problem(3, 3, 2, 2, abscissa=0.3)
    nlp = design(p, method="nlp")
    red = design(p, method="reduced")
    grad = design(p, method="gradient")
    for res in (nlp, red, grad):
        assert res.success, res.message
        assert res.start["how"].startswith("shift homotopy"), res.start
        assert res.start["stages"] >= 1
        independent_check(p, res)
    assert_allclose(nlp.fun, grad.fun, rtol=1e-6)
    assert_allclose(red.fun, grad.fun, rtol=1e-6)


def test_masked_random_family():
    # two inputs, three outputs, and a structure with zeros in both rows
    p0 = hurwitz_problem(7, 4, 2, 3)
    mask = np.array([[True, False, True], [False, True, True]])
    p = p0.with_mask(mask)
    nlp = design(p, method="nlp")
    red = design(p, method="reduced")
    grad = design(p, method="gradient")
    for res in (nlp, red, grad):
        assert res.success, res.message
        assert np.all(res.gain[~mask] == 0.0)
        independent_check(p, res)
    assert_allclose(nlp.fun, grad.fun, rtol=1e-6)
    assert_allclose(red.fun, grad.fun, rtol=1e-6)
    assert nlp.fun >= design(p0).fun * (1 - 1e-9)  # fewer free entries cannot cost less


def _cost(p, C):
    Acl = p.A - p.B @ C @ p.H
    total = 0.0
    for i in range(p.n_points):
        M = p.Q + p.H[i].T @ C.T @ p.R @ C @ p.H[i]
        total += p.weights[i] * np.trace(solve_continuous_lyapunov(Acl[i].T, -M) @ p.X0)
    return total
