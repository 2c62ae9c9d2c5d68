"""An adversarial trial of issue 17's gain structures and gain schedules: the faults found, each
with its test.

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sl

from mecc_nlp import design, evaluate

from .helpers import random_plant_problem

METHODS = ("nlp", "reduced", "gradient")

KINDS: list[tuple[str, list[str]]] = []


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
