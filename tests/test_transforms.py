"""Plant transforms as composable, batched reductions with a gain inverse (issue 14, item 6)."""

from __future__ import annotations

import dataclasses
import warnings
from unittest import mock

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.linalg import block_diag, expm

from mecc_nlp import DimensionError, MeccWarning, Plant, PointSet, Problem
from mecc_nlp.analysis import postcheck as analysis
from mecc_nlp.analysis.postcheck import postcheck
from mecc_nlp.forms import discrete
from mecc_nlp.forms.compensator import (
    Compensator,
    CompensatorForm,
    augmented_gain,
    compensator_of,
    compensator_problem,
    static_start,
)
from mecc_nlp.forms.discrete import Sampling, batched_expm, discretize
from mecc_nlp.forms.h2 import H2Form, h2_norm_squared, h2_problem
from mecc_nlp.forms.transform import Chain
from mecc_nlp.lq.cost import evaluate
from mecc_nlp.model.plant import PLANT_LABELS, Stacked, by_model

from .helpers import rpv_design, rpv_problem

DT = 0.05


def grid_w(problem, per_axis=7):
    env = problem.envelope
    return np.asarray(env.to_w(env.grid(per_axis)), dtype=float)


def init_fields(problem):
    return {f.name: getattr(problem, f.name) for f in dataclasses.fields(Problem) if f.init and f.name != "plant"}


def same(a, b) -> bool:
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, PointSet) and isinstance(b, PointSet):
        return np.array_equal(a.w, b.w) and np.array_equal(a.weights, b.weights)
    return a == b


def assert_same_problem(a, b, *, but=("name",)):
    """Every constructor field (bar ``but``) and the stacks agree; the plants agree on a grid."""
    fa, fb = init_fields(a), init_fields(b)
    for k in fa:
        if k in but:
            continue
        va, vb = fa[k], fb[k]
        assert same(va, vb), k
    for M in ("A", "B", "H"):
        assert_array_equal(getattr(a, M), getattr(b, M), err_msg=M)
    if a.envelope is not None:
        W = grid_w(a)
        for Ma, Mb in zip(a.plant.stack(W), b.plant.stack(W)):
            assert_array_equal(Ma, Mb)


def test_sampling_and_the_compensator_form_commute():
    p = rpv_problem(4, "p,r")
    first_sampled = Sampling(DT).then(CompensatorForm(1)).apply(p)
    first_augmented = CompensatorForm(1).then(Sampling(DT)).apply(p)
    assert_same_problem(first_sampled, first_augmented)
    assert first_sampled.dt == DT and first_sampled.n_states == 6
    # the wrappers and the scenario's own digital plant make the same problem
    assert_same_problem(compensator_problem(discretize(p, DT), 1), first_augmented)
    scenario = compensator_problem(rpv_problem(4, "p,r", dt=DT), 1)
    assert_same_problem(scenario, first_sampled, but=("name", "envelope"))  # another instance of the envelope
    # and the same digital compensator: xc[k+1] = v[k], the plant's input held
    assert first_sampled.A[0, 5, 5] == 0 and first_sampled.B[0, 5, 1] == 1
    assert_array_equal(first_sampled.A[:, :5, :5], discretize(p, DT).A)


def test_every_field_a_transform_does_not_change_is_carried():
    p = rpv_problem(4, "p,r")._replace(info={"marker": 1})
    changed = {
        Sampling(DT): {"Q", "R", "cross", "name", "info", "dt"},
        CompensatorForm(1): {"Q", "R", "X0", "cross", "mask", "unweighted_inputs", "name", "info"} | set(PLANT_LABELS),
    }
    for form, fields in changed.items():
        q = form.apply(p)
        for k, v in init_fields(p).items():
            if k not in fields:
                assert same(v, getattr(q, k)), (form, k)
        assert q.info["marker"] == 1


def test_batched_stacks_equal_per_point_evaluation():
    p = rpv_problem(4, "p,r")
    aug = compensator_problem(discretize(p, DT), 2)
    W = grid_w(p)
    A, B, H = aug.plant.stack(W)
    A0, B0, H0 = p.plant.stack(W)
    for i in range(W.shape[0]):
        # scipy's exponential of the hold's block matrix at one point, padded by hand
        M = np.zeros((6, 6))
        M[:5, :5], M[:5, 5:] = A0[i], B0[i]
        E = expm(M * DT)
        assert_allclose(A[i], block_diag(E[:5, :5], np.zeros((2, 2))), rtol=1e-12, atol=1e-14)
        assert_allclose(B[i], block_diag(E[:5, 5:], np.eye(2)), rtol=1e-12, atol=1e-14)
        assert_array_equal(H[i], block_diag(H0[i], np.eye(2)))
        Ai, Bi, _ = aug.plant.at(W[i])  # one point is a stack of one
        assert_allclose(Ai, A[i], rtol=1e-14, atol=1e-15)
        assert_allclose(Bi, B[i], rtol=1e-14, atol=1e-15)
    C = static_start(aug, rpv_design(4, "p,r").gain)
    assert_allclose(aug.plant.closed_loops(W, C), A - B @ C @ H, rtol=1e-12, atol=1e-12)
    # the continuous compensator's closed loops border the affine plant's (B, H constant: not stacked)
    caug = compensator_problem(p, 2)
    Ac, Bc, Hc = caug.plant.stack(W)
    assert_allclose(caug.plant.closed_loops(W, C), Ac - Bc @ C @ Hc, rtol=1e-12, atol=1e-12)


def test_the_batched_exponential_is_scipys():
    rng = np.random.default_rng(5)
    for scale in (0.0, 1e-3, 0.5, 5.0, 60.0):
        M = scale * rng.standard_normal((16, 5, 5))
        E = batched_expm(M)
        for i in range(M.shape[0]):
            ref = expm(M[i])  # normwise: at scale 60 the exponential is ~1e49 and both err by ~1e-11 of it
            assert np.linalg.norm(E[i] - ref) <= 1e-10 * np.linalg.norm(ref)
    M[3, 1, 1] = np.inf
    E = batched_expm(M.reshape(4, 4, 5, 5))  # any leading shape
    assert E.shape == (4, 4, 5, 5) and np.isnan(E[0, 3]).all() and np.isfinite(E[0, 2]).all()


@pytest.mark.parametrize("order", [0, 1])
def test_a_compensator_of_a_sampled_plant_is_post_checked_by_one_batched_exponential(order, monkeypatch):
    static = discretize(rpv_problem(4, "p,r"), DT)
    aug = compensator_problem(static, order)
    C = static_start(aug, rpv_design(4, "p,r").gain) if order else rpv_design(4, "p,r").gain
    with mock.patch.object(discrete, "batched_expm", wraps=discrete.batched_expm) as spy:
        pc = postcheck(aug, C, grid=101)
    assert spy.call_count == 1  # the whole grid at once, not 10,201 per-point calls
    assert spy.call_args.args[0].shape == (101 * 101, 6, 6)
    assert pc.max_real_eig == pytest.approx(postcheck(aug, C, grid=101).max_real_eig, abs=0)  # cached
    # a grid too large to keep: one exponential per batch of the grid, on worker threads
    monkeypatch.setattr(analysis, "GRID_CACHE_POINTS", 1000)
    monkeypatch.setattr(analysis, "EIG_CHUNK", 4000)
    with mock.patch.object(discrete, "batched_expm", wraps=discrete.batched_expm) as spy:
        big = postcheck(aug, C, grid=101)
    assert 3 <= spy.call_count <= 8 and sum(c.args[0].shape[0] for c in spy.call_args_list) == 101 * 101
    assert big.max_real_eig == pytest.approx(pc.max_real_eig, rel=1e-12)
    if order == 0:  # order 0 is the static problem itself
        assert postcheck(static, C, grid=101).max_real_eig == pytest.approx(pc.max_real_eig, rel=1e-12)


def test_the_gain_inverse_round_trips():
    rng = np.random.default_rng(2)
    form = CompensatorForm(2)
    comp = Compensator(rng.standard_normal((2, 2)), rng.standard_normal((2, 5)), rng.standard_normal((1, 2)),
                       rng.standard_normal((1, 5)))  # fmt: skip
    Ca = form.gain_forward(comp)
    assert_array_equal(Ca, augmented_gain(comp))
    back = form.gain_back(Ca)
    for k in ("Ac", "Bc", "Cc", "Dc"):
        assert_array_equal(getattr(back, k), getattr(comp, k))
    assert_array_equal(form.gain_forward(back), Ca)
    # through a chain: sampling's inverse is the identity, the compensator's comes out whichever goes first
    p = rpv_problem(4, "p,r")
    for chain in (Chain(Sampling(DT), form), form.then(Sampling(DT))):
        aug = chain.apply(p)
        assert aug.check_gain(np.where(aug.mask, Ca, 0.0)) is not None
        got = chain.gain_back(Ca)
        assert isinstance(got, Compensator) and same_compensator(got, compensator_of(aug, Ca))
        assert_array_equal(chain.gain_forward(comp), Ca)
    K = rng.standard_normal((1, 5))
    assert Sampling(DT).gain_back(K) is K and H2Form(np.eye(2), np.eye(2), np.eye(2)).gain_back(K) is K


def same_compensator(a, b):
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("Ac", "Bc", "Cc", "Dc"))


def test_the_plant_carries_names_units_and_dt():
    A, B = -np.eye(2), np.array([[0.0], [1.0]])
    plant = Plant(A, B, state_names=["pos", "vel"], state_units=["m", "m/s"], input_names=["force"], dt=0.1)
    p = Problem(plant, np.eye(2), np.eye(1), np.eye(2), PointSet([[0.0]]))
    assert p.state_names == ("pos", "vel") and p.output_names == ("pos", "vel") and p.output_units == ("m", "m/s")
    assert p.input_names == ("force",) and p.dt == 0.1
    # the problem's own arguments override the plant's
    q = Problem(plant, np.eye(2), np.eye(1), np.eye(2), PointSet([[0.0]]), state_names=["a", "b"], dt=0.2)
    assert q.state_names == ("a", "b") and q.dt == 0.2 and q.state_units == ("m", "m/s")
    # transforms transform them on the plant: the compensator adds its states, sampling sets dt
    c = Problem(plant.relabel(dt=None), np.eye(2), np.eye(1), np.eye(2), PointSet([[0.0]]))
    s = CompensatorForm(1).then(Sampling(0.5)).apply(c)
    assert s.state_names == ("pos", "vel", "xc1") and s.input_names == ("force", "xc1'")
    assert s.state_units == ("m", "m/s", "") and s.plant.dt == 0.5 and s.dt == 0.5
    assert s.plant.state_names == s.state_names  # the transformed plant is a plant model of its own
    with pytest.raises(DimensionError, match="state names must number 2; got 1"):
        Problem(Plant(A, B, state_names=["x"]), np.eye(2), np.eye(1), np.eye(2), PointSet([[0.0]]))


def test_the_h2_form_reweights_a_problem_like_h2_problem():
    rng = np.random.default_rng(4)
    n, m, ny = 3, 1, 2
    A = rng.standard_normal((n, n)) - 3 * np.eye(n)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((ny, n))
    B1, C1 = np.eye(n), np.vstack([np.eye(n), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((n, m)), np.eye(m)])
    base = Problem(Plant(A, B, C), np.eye(n), np.eye(m), np.eye(n), PointSet([[0.0]]), name="plant")
    form = H2Form(B1, C1, D12)
    p = form.apply(base)
    ref = h2_problem(A, B1, B, C1, C, D12)
    for k in ("Q", "R", "X0"):
        assert_array_equal(getattr(p, k), getattr(ref, k))
    assert p.cross is None and ref.cross is None and p.info["cost"] == ref.info["cost"] and p.name == "plant"
    K = np.array([[0.1, -0.2]])
    assert evaluate(p, K).cost == pytest.approx(h2_norm_squared(A, B1, B, C1, C, D12, K), rel=1e-10)


def test_per_model_matrices_are_stacked_by_index():
    mats = [np.array([[-1.0 - i]]) for i in range(4)]
    spec = by_model(mats, "A")
    W = np.array([[3.0], [0.0], [2.0], [2.0]])
    assert_array_equal(spec.stack(W)[:, 0, 0], [-4.0, -1.0, -3.0, -3.0])
    assert_array_equal(spec(np.array([1.0])), mats[1])
    assert spec.thread_safe and not spec.expensive


class Counted(Stacked):
    """A user's batched spec, counting its evaluations."""

    thread_safe = True

    def __init__(self):
        self.calls = 0

    def stack(self, W):
        self.calls += 1
        return -1.0 - W[:, :1, None] * np.ones((1, 1, 1))


def test_a_users_stacked_spec_is_evaluated_once_per_stack():
    spec = Counted()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = Problem(Plant(spec, np.eye(1)), np.eye(1), np.eye(1), np.eye(1), PointSet(np.linspace(0, 1, 50)[:, None]))
    assert spec.calls == 1
    assert_allclose(p.A[:, 0, 0], -1.0 - np.linspace(0, 1, 50))
    flat = type("Flat", (Stacked,), {"stack": lambda self, W: np.zeros((2, 2))})()
    with pytest.raises(DimensionError, match=r"A.stack\(W\) must return an array of shape \(3, rows, cols\); got"):
        Plant(flat, np.eye(1)).stack(np.zeros((3, 1)))
