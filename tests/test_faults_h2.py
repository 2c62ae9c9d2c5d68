"""Adversarial trial of the H2 support with measurement noise and a feedthrough (issue 17, item 4).

Every cost here is checked against the closed loop's squared H2 norm computed independently
(scipy's Lyapunov/Stein solvers on the loop written out by hand)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.linalg import solve_discrete_lyapunov

from mecc_nlp import MeccWarning, Problem, ProblemError, design
from mecc_nlp.errors import DimensionError
from mecc_nlp.forms.compensator import compensator_problem, design_compensator
from mecc_nlp.forms.h2 import H2Form, h2_norm_squared, h2_problem
from mecc_nlp.forms.schedule import Schedule, scheduled_problem
from mecc_nlp.model.disturbance import Disturbance
from mecc_nlp.model.plant import Affine, Plant
from mecc_nlp.model.points import Envelope, PointSet
from mecc_nlp.report.text import text_report

from .helpers import METHODS

KINDS: list[tuple[str, list[str]]] = [
    (
        "H2 blocks D11/D21 that numpy cannot read as a matrix (ragged rows, strings): ValueError traceback; in "
        "continuous time with D21 a D11 of the wrong shape (LinAlgError) or a mask of the wrong size (ValueError); "
        "a Disturbance entry beyond 1e100 (a numerical breakdown of the method)",
        ["test_faults_h2::test_unreadable_or_misshapen_h2_blocks_are_refused_by_name"],
    ),
    (
        "a finite-norm constraint K D21 = D12^+ D11 that the noise's own structure contradicts: an error about "
        "'equations[1]' the user never wrote",
        ["test_faults_h2::test_a_finite_norm_constraint_nothing_can_meet_is_named_as_such"],
    ),
    (
        "a transform of a problem with a disturbance through the measurement (compensator: DimensionError about "
        "the disturbance's B1; schedule: about its D21; H2Form: the old disturbance carried silently)",
        [
            "test_faults_h2::test_a_compensator_for_a_disturbance_problem_has_the_closed_loop_h2_norm",
            "test_faults_h2::test_transforms_that_cannot_carry_a_disturbance_refuse_it",
        ],
    ),
    (
        "a compensator for a continuous-time H2 problem with measurement noise (D21 != 0): a wrong 'mean squared "
        "H2 norm' (the noise into the compensator's state left out)",
        ["test_faults_h2::test_a_continuous_time_compensator_with_measurement_noise_is_refused"],
    ),
]


def noisy_plant(seed: int, *, ny: int = 3, nw: int = 3, discrete: bool = True):
    """A random plant with a cross weight (C1'D12 != 0), D21 and D11."""
    rng = np.random.default_rng(seed)
    n, m = 4, 2
    A = rng.standard_normal((n, n))
    A = 0.6 * A / np.abs(np.linalg.eigvals(A)).max() if discrete else A - 3 * np.eye(n)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((ny, n))
    B1 = rng.standard_normal((n, nw))
    C1 = np.vstack([rng.standard_normal((n, n)), np.zeros((m, n))])
    D12 = np.vstack([0.5 * rng.standard_normal((n, m)), np.eye(m)])
    D21, D11 = rng.standard_normal((ny, nw)), rng.standard_normal((n + m, nw))
    return A, B1, B, C1, C, D12, D21, D11


def compensator_h2(A, B1, B, C1, C, D12, D11, D21, comp) -> float:
    """The discrete H2 norm squared of the plant closed by the compensator, written out by hand."""
    Dc, Cc, Bc, Ac = comp.Dc, comp.Cc, comp.Bc, comp.Ac
    Acl = np.block([[A - B @ Dc @ C, -B @ Cc], [Bc @ C, Ac]])
    Bw = np.vstack([B1 - B @ Dc @ D21, Bc @ D21])
    Cz = np.hstack([C1 - D12 @ Dc @ C, -D12 @ Cc])
    Dz = D11 - D12 @ Dc @ D21
    assert np.abs(np.linalg.eigvals(Acl)).max() < 1
    P = solve_discrete_lyapunov(Acl, Bw @ Bw.T)
    return float(np.trace(Cz @ P @ Cz.T) + np.sum(Dz * Dz))


@pytest.mark.parametrize("order", [1, 2])
def test_a_compensator_for_a_disturbance_problem_has_the_closed_loop_h2_norm(order):
    # it was refused with "the disturbance's B1 must be n x nw with n = 5": the disturbance was carried
    # unaugmented. The compensator sees the noise of y (D21) but not of its own state, and its state
    # derivatives do not reach z: [B1; 0], [D21; 0], [D12, 0]
    A, B1, B, C1, C, D12, D21, D11 = noisy_plant(0, ny=2)
    As, Bs = [A, 0.9 * A], [B, 1.1 * B]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(As, B1, Bs, C1, C, D12, D11=D11, D21=D21, dt=0.1)
        static = design(p, method="reduced")
        funs = []
        for method in METHODS:
            res = design_compensator(p, order, method=method)
            assert res.success, res.message
            ref = np.mean([compensator_h2(a, B1, b, C1, C, D12, D11, D21, res.compensator) for a, b in zip(As, Bs)])
            assert res.fun == pytest.approx(ref, rel=1e-9)
            funs.append(res.fun)
    assert max(funs) == pytest.approx(min(funs), rel=1e-7)
    assert min(funs) < static.fun  # the compensator does better than the static gain here
    with pytest.raises(ProblemError, match="X0c must be zero"):
        compensator_problem(p, 1, X0c=np.eye(1))


def test_transforms_that_cannot_carry_a_disturbance_refuse_it():
    A, B1, B, C1, C, D12, D21, D11 = noisy_plant(1)
    env = Envelope(["s"], [""], [(-1.0, 1.0)], lambda c: np.asarray(c)[:, :1])
    g = np.linspace(-1.0, 1.0, 3)[:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(Affine(A, 0.1 * A), B1, B, C1, C, D12, D11=D11, D21=D21, dt=0.1,
                       points=PointSet(g, None, coords=g, coord_names=("s",)), envelope=env)  # fmt: skip
    with pytest.raises(ProblemError, match="scheduled gain is not supported with a disturbance"):
        scheduled_problem(p, Schedule(["s"], degree=1))
    with pytest.raises(ProblemError, match="already carries a disturbance"):
        H2Form(B1, C1, D12).apply(p)


@pytest.mark.parametrize(
    "kw, err, match",
    [
        ({"D21": [[1.0, 2.0, 0.0], [3.0], [0.0, 0.0, 0.0]]}, ProblemError, "D21 must be a real matrix.*unequal"),
        ({"D11": "zero"}, ProblemError, "D11 must be a real matrix"),
        ({"D21": "noise", "dt": 0.1}, ProblemError, "D21 must be a real matrix"),
        ({"D11": np.ones((7, 3)), "D21": "unit"}, DimensionError, r"D11 must be 6x3"),  # D21 set below
        ({"D21": "unit", "mask": np.ones(5)}, DimensionError, r"mask must be 2x3 \(m x m', like C\); got 5"),
        ({"D21": "unit", "mask": [[True, False, True]]}, DimensionError, r"mask must be 2x3.*got 1x3"),
    ],
)
def test_unreadable_or_misshapen_h2_blocks_are_refused_by_name(kw, err, match):
    A, B1, B, C1, C, D12, D21, D11 = noisy_plant(2, discrete="dt" in kw)
    if kw.get("D21") == "unit":  # continuous time, a constraint that leaves gains: w1 through y1 only
        kw = {**kw, "D21": np.eye(3)[:, :1] @ np.eye(3)[:1]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        with pytest.raises(err, match=match):
            h2_problem(A, B1, B, C1, C, D12, **kw)
        for bad, why in (("abc", "must be a real matrix"), (1e200 * np.ones((3, 3)), "has an entry 1e\\+200")):
            # the huge entry ended as 'the reduced method broke down numerically'
            with pytest.raises(ProblemError, match="the disturbance's D21 " + why):
                Problem(Plant(A, B, C), C1.T @ C1, D12.T @ D12, B1 @ B1.T, dt=0.1, disturbance=Disturbance(B1, bad))


def test_a_finite_norm_constraint_nothing_can_meet_is_named_as_such():
    # y1 carries w1 and w2 alike, but D11 asks u1 to cancel them with different weights: K D21 = F
    # has no solution. It was reported as a contradiction of the user's "equations[1]"
    A, B1, B, C1, C, D12, _, _ = noisy_plant(3, discrete=False)
    D21 = np.zeros((3, 3))
    D21[0, :2] = 1.0
    D11 = D12 @ np.array([[0.3, 0.5, 0.0], [0.0, 0.0, 0.0]])
    with warnings.catch_warnings(), pytest.raises(ProblemError, match=r"needs D12 K D21 = D11.*cannot meet them"):
        warnings.simplefilter("ignore", MeccWarning)
        h2_problem(A, B1, B, C1, C, D12, D11=D11, D21=D21)


def test_the_report_shows_small_per_point_costs():
    # the design-point table printed costs to one decimal: an H2 norm of 0.0746 read "0.1"
    A, B1, B, C1, C, D12, D21, D11 = noisy_plant(4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(A, B1, 1e-3 * B, 1e-3 * C1, C, 1e-3 * D12, D21=D21, dt=0.1)
        res = design(p, method="reduced")
    assert res.success and res.fun < 0.1
    ref = h2_norm_squared(A, B1, 1e-3 * B, 1e-3 * C1, C, 1e-3 * D12, res.gain, D21=D21, discrete=True)
    assert res.fun == pytest.approx(ref, rel=1e-10)
    text = text_report(res)
    assert f"{res.per_point_cost[0]:,.6g}" in text.split("Design points:")[1]
    assert "X0(K)" in text  # it says that the covariance depends on the gain


def test_the_start_ranking_counts_the_feedthrough_term():
    # the candidates were ranked by Tr(S X0(C)) alone: ||D11 - D12 C D21||^2 depends on C too. Here
    # the gain that cancels the feedthrough is by far the cheaper start, and the zero gain looked cheaper
    from mecc_nlp.lq.cost import evaluate
    from mecc_nlp.methods.start import _cheapest_stabilizing

    A, B1, B, C1, C, D12, _, _ = noisy_plant(5)
    A, B, C = 0.2 * A, -0.05 * B, 0.01 * C  # u reaches z directly far more than through the states
    D21 = np.eye(3)
    Cf = np.array([[1.0, -1.0, 0.5], [0.5, 1.0, -1.0]])
    D11 = D12 @ Cf @ D21  # cancelled by the gain Cf: J(0) = 82.97 (76.60 without the term), J(Cf) = 79.03
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(A, B1, B, C1, C, D12, D11=D11, D21=D21, dt=0.1)
    cands = [("zero", np.zeros((2, 3))), ("cancelling", Cf)]
    name, gain, cost = _cheapest_stabilizing(p, cands)
    assert name == "cancelling"
    assert cost == pytest.approx(evaluate(p, gain).cost, rel=1e-10)
    assert cost == pytest.approx(h2_norm_squared(A, B1, B, C1, C, D12, gain, D11=D11, D21=D21, discrete=True))


def test_a_problem_built_with_a_disturbance_says_that_x0_depends_on_the_gain():
    # only h2_problem's info said so: Problem(..., disturbance=...) reported a fixed-looking X0
    A, B1, B, C1, C, D12, D21, D11 = noisy_plant(6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = Problem(Plant(A, B, C), C1.T @ C1, D12.T @ D12, B1 @ B1.T, dt=0.1, cross=C1.T @ D12,
                    disturbance=Disturbance(B1, D21, D11, D12))  # fmt: skip
        res = design(p, method="reduced")
    assert res.success
    ref = h2_norm_squared(A, B1, B, C1, C, D12, res.gain, D11=D11, D21=D21, discrete=True)
    assert res.fun == pytest.approx(ref, rel=1e-10)
    assert "depends on the gain plus ||D11 - D12 C D21||^2" in text_report(res)
    assert "X0 depends on the gain" in p.describe()["disturbance"]


def test_a_continuous_time_compensator_with_measurement_noise_is_refused():
    # the augmented problem kept X0 = blockdiag((B1 - B F)(B1 - B F)', 0): the noise Bc D21 w that drives
    # the compensator's state was left out, and the "mean squared H2 norm" reported was 5.9 for a loop
    # whose norm is 1e4. Refused, also after sampling (the sampled problem has the same fixed X0)
    from mecc_nlp.forms.discrete import discretize

    A, B1, B, C1, C, D12, _, _ = noisy_plant(0, discrete=False)
    D21 = np.zeros((3, 3))
    D21[0, 0], D21[1, 1] = 1.0, 0.5
    D11 = D12 @ np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0]]) @ D21
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = h2_problem(A, B1, B, C1, C, D12, D11=D11, D21=D21)
        for q in (p, discretize(p, 0.01)):
            with pytest.raises(ProblemError, match="compensator for a continuous-time H2 problem with measurement"):
                design_compensator(q, 1)
        assert compensator_problem(p, 0).n_free == p.n_free  # order 0: the static problem, allowed
