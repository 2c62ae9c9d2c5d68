"""The start search's direct minimisation of the worst spectral abscissa (issue 14, item 2)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from mecc_nlp import Affine, MeccWarning, Plant, PointSet, Problem, design
from mecc_nlp.forms.discrete import discretize
from mecc_nlp.lq.cost import spectral_abscissa
from mecc_nlp.methods.reduced import _hessian_mode, _minimise
from mecc_nlp.methods.stabilize import BEST_PROBES, MAX_GIVEN, RANDOM_STARTS, _Abscissa, minimise_abscissa
from mecc_nlp.methods.start import START_MARGIN, NoStabilizingStart, find_start, plant_rate
from mecc_nlp.scenarios import compleib

from .helpers import rpv_problem

METHODS = ("reduced", "gradient", "nlp")


def reduced_stage(p, C, shift):
    """The reduced method's loose stage: the one every method's start search will use."""
    cost, out = _minimise(p, C, shift, _hessian_mode(p, "auto"), loose=True)
    return cost.gain(out["x"])


def idle_stage(p, C, shift):
    """A stage that never moves: the homotopy stalls at once, and only the direct minimisation is left."""
    return C


def nn7():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)  # singular X0 = B1 B1' is expected here
        return compleib.problem(model="NN7")


def two_masses(N=5, k_range=(0.01, 1.0), outputs=(0, 1, 2), dt=None):
    """Two unit masses joined by a spring of uncertain stiffness k, the force on the first.

    States x1, x2, v1, v2: a rigid-body mode (a double integrator) and an undamped oscillation
    at sqrt(2 k); outputs x1, x2, v1 by default. Open loop, every eigenvalue is on the imaginary axis.
    """
    A0 = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0.0]])
    A1 = np.array([[0, 0, 0, 0], [0, 0, 0, 0], [-1, 1, 0, 0], [1, -1, 0, 0.0]])  # per unit of k
    B = np.array([[0.0], [0.0], [1.0], [0.0]])
    H = np.eye(4)[list(outputs)]
    p = Problem(Plant(Affine(A0, A1), B, H), np.eye(4), np.eye(1), np.eye(4), PointSet(np.linspace(*k_range, N)))
    return p if dt is None else discretize(p, dt)


# ------------------------------------------------------------------ the gradient


@pytest.mark.parametrize("dt", [None, 0.1])
def test_the_abscissa_gradient_matches_finite_differences(dt):
    rng = np.random.default_rng(3)
    n, m, k = 5, 2, 3
    A = rng.standard_normal((n, n)) - 0.5 * np.eye(n)
    A_w = 0.3 * rng.standard_normal((n, n))
    B, H = rng.standard_normal((n, m)), rng.standard_normal((k, n))
    mask = np.array([[True, False, True], [True, True, True]])
    p = Problem(Plant(Affine(A, A_w), B, H), np.eye(n), np.eye(m), np.eye(n), PointSet([[0.0], [1.0], [-1.0]]),
                mask=mask)  # fmt: skip
    if dt is not None:
        p = discretize(p, dt)
    fun = _Abscissa(p)
    for _ in range(3):
        x = 0.3 * rng.standard_normal(p.n_free)
        f, g = fun(x)
        h = 1e-6 * max(1.0, float(np.abs(x).max()))
        fd = np.array([(fun(x + h * e, False)[0] - fun(x - h * e, False)[0]) / (2 * h) for e in np.eye(x.size)])
        assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
        assert f == pytest.approx(spectral_abscissa(p, fun.gain(x)).max(), abs=1e-12)


# ------------------------------------------------------------------ COMPleib NN7


def test_nn7_gets_a_stabilizing_start_from_the_abscissa_minimiser():
    p = nn7()
    assert spectral_abscissa(p, np.zeros(p.mask.shape)).max() > 2.7  # the open loop's +2.73
    C0, info = find_start(p, reduced_stage)
    assert info["how"].startswith("worst spectral abscissa minimised")
    assert spectral_abscissa(p, C0).max() < -START_MARGIN * plant_rate(p)
    assert_array_equal(find_start(p, reduced_stage)[0], C0)  # seeded: the same start every time


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_nn7_is_designed_and_verified_by_every_method(method):
    res = design(nn7(), method=method)
    assert res.success and res.status == "optimal", res.message
    assert res.fun == pytest.approx(17753.483, rel=1e-7)
    assert res.spectral_abscissa.max() < 0


# ------------------------------------------------------------------ a marginally stable family

MARGINAL_SETS = [(N, (0.01, 1.0)) for N in (2, 3, 5, 8)] + [(8, (0.5, 2.0))]


@pytest.mark.slow
@pytest.mark.parametrize("N, k_range", MARGINAL_SETS)
def test_a_marginally_stable_family_is_designed_by_every_method(N, k_range):
    p = two_masses(N, k_range)
    assert np.abs(spectral_abscissa(p, np.zeros(p.mask.shape))).max() < 1e-12  # on the axis at every point
    res = {m: design(p, method=m) for m in METHODS}
    assert all(r.success for r in res.values()), {m: r.message for m, r in res.items()}
    ref = res["reduced"].fun
    for m in ("gradient", "nlp"):
        assert res[m].fun == pytest.approx(ref, rel=1e-7)


def test_the_minimiser_alone_stabilizes_the_marginal_family():
    # with a stage that never moves the homotopy stalls at once: the direct minimisation finds the start
    p = two_masses(8, (0.01, 1.0))
    C0, info = find_start(p, idle_stage)
    assert info["how"].startswith("worst spectral abscissa minimised")
    assert spectral_abscissa(p, C0).max() < 0
    assert np.all(C0[~p.mask] == 0.0)


@pytest.mark.parametrize("dt", [None, 0.1])
def test_the_minimiser_stops_at_the_target(dt):
    # from the zero gain, where the rigid-body mode is a Jordan block (no derivative): the probes go on
    p = two_masses(5, dt=dt)
    rate = plant_rate(p)
    out = minimise_abscissa(p, [("zero gain", np.zeros(p.mask.shape))], -START_MARGIN * rate, rate)
    assert -0.5 * rate < out.abscissa.max() < -START_MARGIN * rate  # stopped soon after the target
    assert_allclose(out.abscissa, spectral_abscissa(p, out.gain), rtol=1e-12)
    assert out.runs[-1]["end"] == out.abscissa.max() and out.starts == len(out.runs)


# ------------------------------------------------------------------ the RPV's single loops


@pytest.mark.parametrize("feedback", ["phi", "r,phi", "phi,delta_a"])
def test_rpv_structures_the_old_search_gave_up_on_are_designed(feedback):
    # the candidates and the homotopy stall at abscissa +0.07 to +0.09; stabilizing gains exist
    # (for phi alone a band of roll-angle gains, beyond a ridge), and the probes reach them
    p = rpv_problem(25, feedback)
    C0, info = find_start(p, reduced_stage)
    assert info["how"].startswith("worst spectral abscissa minimised")
    res = design(p, method="reduced")
    assert res.success, res.message
    assert res.checks["stable"] and res.postcheck.unstable_fraction == 0.0  # the whole envelope grid


# ------------------------------------------------------------------ verdicts


def test_the_verdict_names_what_was_tried_and_gives_no_unproven_advice():
    res = design(rpv_problem(25, "r"), method="reduced")  # a 1-D scan finds no stabilizing gain on r
    assert res.status == "not_stabilizing"
    msg = res.message
    assert msg.startswith("no gain with feedback on r was found that stabilizes the 25 design points")
    assert "best spectral abscissa +0.076" in msg and "290 kt, 36,000 ft" in msg
    assert "tried: 4 candidate gains (" in msg and "a shift homotopy of" in msg
    assert "minimising the worst spectral abscissa from" in msg
    assert "add measured states" not in msg and "shrink the envelope" not in msg
    tried = res.start["tried"]
    assert 1 < tried["abscissa_starts"] <= MAX_GIVEN + BEST_PROBES + RANDOM_STARTS


def test_a_proven_obstruction_gets_the_advice_and_skips_the_search():
    # the second state is unstable (+0.5) at point 1 and the input cannot reach it
    A0 = np.array([[-1.0, 0.0], [0.0, -0.5]])
    A1 = np.array([[0.0, 0.0], [0.0, 1.0]])
    B = np.array([[1.0], [0.0]])
    p = Problem(Plant(Affine(A0, A1), B), np.eye(2), np.eye(1), np.eye(2), PointSet([[0.0], [1.0]]))
    with pytest.raises(NoStabilizingStart) as info:
        find_start(p, reduced_stage)
    err = info.value
    assert err.blocked is not None and err.blocked[0] == 1
    assert err.tried["abscissa_starts"] == 0 and err.tried["stages"] == 0  # proven: nothing more to try
    res = design(p, method="reduced")
    assert "can stabilize design point 1" in res.message
    assert "the mode 0.5 is uncontrollable from the inputs" in res.message
    assert "add or change inputs so that they reach it, or leave that point out of the envelope" in res.message
    assert "outputs that see it" not in res.message  # more feedback cannot reach an uncontrollable mode


@pytest.mark.filterwarnings('ignore:Input "a" has an eigenvalue pair:RuntimeWarning')  # marginal stages
def test_a_structure_that_cannot_stabilize_without_a_pbh_proof_gets_the_neutral_verdict():
    # outputs x1, x2, v2: the closed loop's trace stays 0 whatever the gain (no v1 feedback), so
    # no gain stabilizes, yet every mode is controllable and seen: no PBH proof, no advice
    p = two_masses(4, outputs=(0, 1, 3))
    with pytest.raises(NoStabilizingStart) as info:
        find_start(p, reduced_stage)
    assert info.value.blocked is None and info.value.abscissa.max() >= -1e-9
    res = design(p, method="reduced")
    assert res.status == "not_stabilizing"
    assert "was found that stabilizes the 4 design points" in res.message and "add measured" not in res.message
