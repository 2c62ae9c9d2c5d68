"""Validation of problems, plants and point sets: every bad input gets a clear error.

Messages are checked with ``pytest.raises(match=...)``: they name the matrix, the
design point and the shapes (the house rule for errors: say what is wrong and what to do).
"""

from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mecc_nlp import (
    Affine,
    DimensionError,
    MeccWarning,
    OptionError,
    Plant,
    PointSet,
    Problem,
    ProblemError,
    design,
    nearest_psd,
)
from mecc_nlp.model.points import grid_side, uniform_grid
from mecc_nlp.model.problem import Q_ROUNDING_TOL
from mecc_nlp.scenarios import rpv_lateral

# A small valid problem: n = 2 states, m = 1 input, full state output, 2 points.
A0 = np.array([[-1.0, 1.0], [0.0, -2.0]])
A1 = np.array([[0.1, 0.0], [0.0, 0.2]])
B0 = np.array([[0.0], [1.0]])
Q = np.eye(2)
R = np.array([[1.0]])
X0 = np.eye(2)
W = np.array([[-1.0], [1.0]])


def make(**kw) -> Problem:
    args = dict(plant=Plant(Affine(A0, A1), B0), Q=Q, R=R, X0=X0, points=PointSet(W))
    args.update(kw)
    return Problem(**args)


def test_valid_problem_is_built_and_read_only():
    p = make()
    assert (p.n_states, p.n_inputs, p.n_outputs, p.n_points) == (2, 1, 2, 2)
    assert_allclose(p.A[0], A0 - A1)
    assert_allclose(p.A[1], A0 + A1)
    assert_allclose(p.H, np.broadcast_to(np.eye(2), (2, 2, 2)))
    assert_allclose(p.weights, [0.5, 0.5])
    assert p.mask.dtype == bool and p.mask.all()
    with pytest.raises(ValueError, match="read-only"):
        p.A[0, 0, 0] = 5.0
    with pytest.raises(ValueError, match="read-only"):
        p.Q[0, 0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.Q = np.eye(2)


def test_errors_are_value_errors():
    # the exception classes derive from built-ins, so ``except ValueError`` keeps working
    with pytest.raises(ValueError):
        make(Q=np.eye(3))
    with pytest.raises(ValueError):
        make(R=-np.eye(1))


# ------------------------------------------------------------------ shapes


def test_A_not_square():
    with pytest.raises(DimensionError, match=re.escape("A at point 0 must be square (n x n); got 2x3")):
        make(plant=Plant(np.zeros((2, 3)), B0))


def test_B_wrong_rows():
    with pytest.raises(DimensionError, match=re.escape("B at point 0 must be 2x1 (n x m); got 3x1")):
        make(plant=Plant(A0, np.zeros((3, 1))))


def test_H_wrong_columns():
    with pytest.raises(DimensionError, match=re.escape("H at point 0 must be 1x2 (m' x n); got 1x3")):
        make(plant=Plant(A0, B0, np.ones((1, 3))))


def test_callable_A_changing_shape_names_the_point():
    def A(w):
        return A0 if w[0] < 0 else np.zeros((3, 3))

    with pytest.raises(DimensionError, match=re.escape("A at point 1 must be 2x2 like at point 0; got 3x3")):
        make(plant=Plant(A, B0))


def test_A_not_a_matrix():
    with pytest.raises(DimensionError, match=r"A must be a 2-D matrix; got an array of shape \(2, 2, 2\)"):
        make(plant=Plant(np.zeros((2, 2, 2)), B0))


def test_affine_sensitivity_wrong_shape():
    with pytest.raises(DimensionError, match="sensitivity M1 must be 2x2 like M0; got 3x3"):
        Affine(A0, np.zeros((3, 3)))


def test_affine_parameter_count_mismatch():
    plant = Plant(Affine(A0, A1, A1), B0)  # two parameters, but the points have one
    with pytest.raises(DimensionError, match=r"A is affine in 2 parameter\(s\) but the design points have 1"):
        make(plant=plant)


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("Q", np.eye(3), "Q must be 2x2 (n x n); got 3x3"),
        ("R", np.eye(2), "R must be 1x1 (m x m); got 2x2"),
        ("X0", np.eye(3), "X0 must be 2x2 (n x n); got 3x3"),
    ],
)
def test_weight_shapes(name, value, message):
    with pytest.raises(DimensionError, match=re.escape(message)):
        make(**{name: value})


# ------------------------------------------------------------ non-finite


def test_nan_in_Q():
    bad = Q.copy()
    bad[0, 1] = np.nan
    with pytest.raises(ProblemError, match=r"Q has a non-finite entry nan at \(0, 1\)"):
        make(Q=bad)


def test_nan_in_constant_A():
    bad = A0.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ProblemError, match=r"A has a non-finite entry nan at \(1, 0\)"):
        make(plant=Plant(bad, B0))


def test_inf_from_callable_B_names_the_point():
    def B(w):
        return np.array([[0.0], [np.inf]]) if w[0] > 0 else B0

    with pytest.raises(ProblemError, match="B at point 1 has a non-finite entry"):
        make(plant=Plant(A0, B))


def test_nan_design_point():
    with pytest.raises(ProblemError, match="design point 1 has a non-finite coordinate"):
        PointSet([[0.0], [np.nan]])


def test_callable_that_raises_names_the_point():
    def A(w):
        if w[0] > 0:
            raise ZeroDivisionError("boom")
        return A0

    with pytest.raises(ProblemError, match=r"A\(w\) raised ZeroDivisionError at point 1 \(w = \[1.0\]\): boom"):
        make(plant=Plant(A, B0))


def test_plant_and_points_types():
    with pytest.raises(ProblemError, match="plant must be a mecc_nlp.Plant; got tuple"):
        make(plant=(A0, B0))
    with pytest.raises(ProblemError, match="points must be a mecc_nlp.PointSet; got ndarray"):
        make(points=W)


# ---------------------------------------------------------- symmetry, definiteness


def test_Q_not_symmetric():
    bad = np.array([[1.0, 0.2], [0.1, 1.0]])
    with pytest.raises(ProblemError, match=r"Q must be symmetric; Q\[0,1\] = 0.2 but Q\[1,0\] = 0.1"):
        make(Q=bad)


def test_tiny_asymmetry_is_accepted_and_removed():
    # below the relative tolerance (1e-9): symmetrised, not rejected
    almost = np.array([[1.0, 0.5 + 1e-12], [0.5, 1.0]])
    p = make(Q=almost)
    assert_allclose(p.Q, p.Q.T, rtol=0, atol=0)


def test_Q_indefinite_beyond_rounding_is_an_error():
    bad = np.diag([1.0, -0.01])  # smallest eigenvalue -1e-2 x largest, threshold 1e-3 x largest
    with pytest.raises(ProblemError, match="Q must be positive semidefinite; its smallest eigenvalue is -0.01"):
        make(Q=bad)


def test_Q_indefinite_by_rounding_warns_and_is_kept():
    slight = np.diag([1.0, -0.5 * Q_ROUNDING_TOL])
    with pytest.warns(MeccWarning, match="Q is indefinite by rounding"):
        p = make(Q=slight)
    assert_allclose(p.Q, slight)  # "keep" (the default) uses Q as given
    assert p.q_repair == "keep"
    assert p.q_min_eig == pytest.approx(-0.5 * Q_ROUNDING_TOL)


def test_Q_indefinite_by_rounding_nearest_repairs_silently():
    slight = np.array([[1.0, 1.0], [1.0, 0.9995]])  # eigenvalues about 2.0 and -2.5e-4
    assert -Q_ROUNDING_TOL * 2 < np.linalg.eigvalsh(slight)[0] < 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the test
        p = make(Q=slight, q_repair="nearest")
    lam = np.linalg.eigvalsh(p.Q)
    assert lam[0] >= -1e-14 * lam[-1]
    assert_allclose(p.Q, nearest_psd(slight), rtol=0, atol=0)
    assert_allclose(p.Q, slight, atol=2e-4)  # the repair is as small as the rounding


def test_rpv_printed_Q_warns_and_psd_is_silent():
    # docs/rpv.md: Q as printed in eq. (23) has smallest eigenvalue about -0.0035
    with pytest.warns(MeccWarning, match="indefinite"):
        p = rpv_lateral.problem(points=4)
    assert p.q_min_eig == pytest.approx(-0.0035, abs=5e-4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        psd = rpv_lateral.problem(points=4, q="psd")
    assert np.linalg.eigvalsh(psd.Q)[0] >= -1e-12 * np.linalg.eigvalsh(psd.Q)[-1]
    assert psd.q_repair == "nearest"


def test_unknown_q_repair():
    with pytest.raises(OptionError, match="q_repair must be one of keep, nearest; got 'clip'"):
        make(q_repair="clip")


def test_R_not_positive_definite():
    with pytest.raises(ProblemError, match="R must be positive definite; its smallest eigenvalue is 0"):
        make(R=np.zeros((1, 1)))


def test_X0_indefinite_is_an_error_and_singular_a_warning():
    msg = "X0 must be positive semidefinite and non-zero; its smallest eigenvalue is -1"
    with pytest.raises(ProblemError, match=msg):
        make(X0=np.diag([1.0, -1.0]))
    with pytest.raises(ProblemError, match="X0 must be positive semidefinite and non-zero"):
        make(X0=np.zeros((2, 2)))
    with pytest.warns(MeccWarning, match=r"X0 is singular \(rank 1 of 2, as X0 = B1 B1' with fewer disturbances"):
        p = make(X0=np.outer([1.0, 0.5], [1.0, 0.5]))
    assert np.linalg.matrix_rank(p.X0) == 1


def test_cross_weight_shape_and_joint_definiteness():
    with pytest.raises(DimensionError, match=re.escape("cross (N) must be 2x1 (n x m); got 1x2")):
        make(cross=np.ones((1, 2)))
    with pytest.raises(ProblemError, match=r"the joint weight \[\[Q, N\], \[N', R\]\] must be positive semidefinite"):
        make(cross=np.array([[2.0], [0.0]]))  # Q - N R^-1 N' = diag(-3, 1)
    assert make(cross=np.zeros((2, 1))).cross is None  # a zero cross weight is none
    p = make(cross=np.array([[0.5], [0.0]]))
    C = np.array([[0.3, -0.2]])
    CH = C @ p.H[0]
    M = p.Q + CH.T @ p.R @ CH - p.cross @ CH - CH.T @ p.cross.T
    assert_allclose(p.closed_loop_weight(C)[0], M)


# ------------------------------------------------------------------ mask


def test_mask_wrong_shape():
    with pytest.raises(DimensionError, match=re.escape("mask must be 1x2 (m x m', like C); got 2x2")):
        make(mask=np.ones((2, 2), dtype=bool))


def test_empty_mask():
    with pytest.raises(ProblemError, match="mask has no free entry"):
        make(mask=[[False, False]])


def test_mask_not_boolean():
    with pytest.raises(ProblemError, match="mask must hold booleans"):
        make(mask=[[0.5, 1.0]])


def test_mask_from_integers_and_1d():
    p = make(mask=[1, 0])  # 1-D and 0/1 are accepted for a single input
    assert p.mask.tolist() == [[True, False]]
    assert p.n_free == 1
    assert_allclose(p.gain_from_free([3.0]), [[3.0, 0.0]])


# ------------------------------------------------------------- point sets


def test_negative_weights():
    with pytest.raises(ProblemError, match="weights must be non-negative; weight 1 is -0.5"):
        PointSet([[0.0], [1.0], [2.0]], weights=[1.0, -0.5, 0.5])


def test_weights_not_summing_to_one():
    with pytest.raises(ProblemError, match=r"weights must sum to one; they sum to 2 \(divide them by their sum\)"):
        PointSet([[0.0], [1.0]], weights=[1.0, 1.0])


def test_weights_wrong_count():
    with pytest.raises(DimensionError, match=r"weights must number 2 \(one per design point\); got 3"):
        PointSet([[0.0], [1.0]], weights=[0.2, 0.3, 0.5])


@pytest.mark.parametrize("w", [[], np.zeros((0, 2))])
def test_empty_point_set(w):
    with pytest.raises(ProblemError, match="the point set is empty"):
        PointSet(w)


def test_repeated_point_set_keeps_weights_normalised():
    pts = PointSet([[0.0], [1.0]], weights=[0.25, 0.75]).repeated(3)
    assert len(pts) == 6
    assert_allclose(pts.weights, [0.25 / 3] * 3 + [0.75 / 3] * 3)
    assert pts.weights.sum() == pytest.approx(1.0, abs=1e-15)


# ------------------------------------------------------------ the RPV scenario


def test_rpv_unknown_feedback_state():
    with pytest.raises(ProblemError, match="unknown state 'q' in feedback; the states are: v, p, r, phi, delta_a"):
        rpv_lateral.problem(points=4, feedback="v,q")


def test_rpv_empty_feedback():
    with pytest.raises(ProblemError, match="feedback names no state"):
        rpv_lateral.problem(points=4, feedback=" , ")


@pytest.mark.parametrize("N, nearest", [(10, "9 and 16"), (26, "25 and 36"), (2, "1 and 4")])
def test_rpv_points_not_a_perfect_square(N, nearest):
    with pytest.raises(ProblemError, match=f"perfect square.*got N = {N}. The nearest are {nearest}"):
        rpv_lateral.problem(points=N)


@pytest.mark.parametrize("N", [0, -4, 2.5, True])
def test_grid_side_needs_a_positive_integer(N):
    with pytest.raises(ProblemError, match="positive whole number"):
        grid_side(N)


def test_rpv_unknown_atmosphere_and_q():
    with pytest.raises(OptionError, match="unknown atmosphere 'mars'; choose one of: exponential, isa"):
        rpv_lateral.problem(points=4, atmosphere="mars")
    with pytest.raises(OptionError, match="q must be one of: printed, psd; got 'round'"):
        rpv_lateral.problem(points=4, q="round")


def test_rpv_explicit_point_outside_envelope():
    with pytest.raises(ProblemError, match=r"point 1 \(500 kt, 25,000 ft\) lies outside the envelope"):
        rpv_lateral.explicit_points([[400, 25_000], [500, 25_000]])


def test_uniform_grid_corners_included():
    g = uniform_grid([(290, 425), (20_000, 36_000)], 3)
    assert g.shape == (9, 2)
    assert_allclose(g[0], [290, 20_000])
    assert_allclose(g[-1], [425, 36_000])
    assert_allclose(g[4], [357.5, 28_000])
    with pytest.raises(ProblemError, match="bound 0 is reversed"):
        uniform_grid([(425, 290)], 3)


# ------------------------------------------------- callable plants, general H


def test_callable_plant_with_general_output_matrix():
    # n = 3 states, m = 1 input, m' = 2 outputs; H(w) genuinely depends on w
    def A(w):
        return np.array([[-1.0 - w[0], 1.0, 0.0], [0.0, -2.0, 1.0], [0.5 * w[0], 0.0, -3.0]])

    def B(w):
        return np.array([[0.0], [0.0], [1.0 + 0.1 * w[0]]])

    def H(w):
        return np.array([[1.0, 0.0, 0.0], [0.0, 1.0 + 0.2 * w[0], 1.0]])

    pts = PointSet([[-0.5], [0.0], [0.5]])
    p = Problem(Plant(A, B, H), np.eye(3), [[2.0]], np.eye(3), pts)
    assert (p.n_states, p.n_inputs, p.n_outputs) == (3, 1, 2)
    assert p.output_names == ("y1", "y2")
    assert p.mask.shape == (1, 2)
    for i, w in enumerate(pts.w):
        assert_allclose(p.A[i], A(w))
        assert_allclose(p.B[i], B(w))
        assert_allclose(p.H[i], H(w))
    C = np.array([[0.3, -0.2]])
    assert_allclose(p.closed_loop(C)[2], A(pts.w[2]) - B(pts.w[2]) @ C @ H(pts.w[2]))

    res = design(p)
    assert res.success and res.status == "optimal"
    assert res.gain.shape == (1, 2)
    ref = design(p, method="gradient")
    assert ref.success
    assert_allclose(res.fun, ref.fun, rtol=1e-6)


def test_check_gain_rejects_nonzero_structural_entry():
    p = make(mask=[[True, False]])
    with pytest.raises(ProblemError, match=r"gain\[0,1\] = 0.5 but that entry is a structural zero"):
        p.check_gain([[1.0, 0.5]])
    with pytest.raises(DimensionError, match=re.escape("gain must be 1x2 (m x m'); got 2x2")):
        p.check_gain(np.zeros((2, 2)))


def test_outputs_that_make_the_gain_non_unique_are_warned_about():
    # one state, two outputs y = [x, 2x]: only c1 + 2 c2 matters
    A, B, H = np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0], [2.0]])
    with pytest.warns(MeccWarning, match="the gain is not unique: the outputs y1, y2 fed back to input u1"):
        p = Problem(Plant(A, B, H), np.eye(1), np.eye(1), np.eye(1), PointSet([[0.0]]))
    res = design(p)  # the reduced method still returns one of the equal optima
    assert res.success
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeccWarning)  # feeding back one of them: no warning
        Problem(Plant(A, B, H), np.eye(1), np.eye(1), np.eye(1), PointSet([[0.0]]), mask=[[True, False]])
