"""The envelope post-check: independent eigenvalues over a dense grid, verdicts, statuses."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mecc_nlp import Envelope, ProblemError, Spec, design, postcheck
from mecc_nlp.errors import OptionError
from mecc_nlp.scenarios import rpv_lateral
from mecc_nlp.studies.baseline import nominal_lqr

from .helpers import rpv_design, rpv_problem

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")


def test_postcheck_agrees_with_direct_eigenvalues_at_sample_points():
    res = rpv_design(25)
    pc = res.postcheck
    assert pc.grid == [101, 101] and pc.n_points == 101 * 101 and pc.where == "envelope"
    rng = np.random.default_rng(3)
    for k in rng.choice(pc.n_points, size=12, replace=False):
        V, h = pc.coords[k]
        A, B, H = res.problem.plant.at(rpv_lateral.omega(V, h))
        ev = np.linalg.eigvals(A - B @ res.gain @ H)
        assert_allclose(pc.abscissa[k], ev.real.max(), rtol=1e-10, atol=1e-12)
        osc = np.abs(ev.imag) > 1e-9
        zeta = (-ev.real[osc] / np.abs(ev[osc])).min() if osc.any() else 1.0
        assert_allclose(pc.damping[k], zeta, rtol=1e-10)
    # the grid includes the corners and is uniform in airspeed and altitude
    assert {tuple(c) for c in pc.coords[[0, 100, -101, -1]]} == {
        (290.0, 20_000.0), (290.0, 36_000.0), (425.0, 20_000.0), (425.0, 36_000.0)
    }  # fmt: skip


def test_lqr_is_unstable_on_a_small_part_of_the_envelope():
    lqr = nominal_lqr(rpv_problem(25))
    pc = lqr.postcheck
    assert not pc.meets_spec
    assert pc.max_real_eig_at == {"airspeed": 290.0, "altitude": 36_000.0}  # the paper's point
    assert pc.max_real_eig == pytest.approx(0.0105, abs=5e-4)  # Table 2 prints +0.012
    assert 0 < pc.unstable_fraction < 0.01  # measured 0.098 %: the low-speed, high-altitude corner
    assert pc.min_damping < 0


@pytest.mark.parametrize("N", [4, 25, 100])
def test_mdec_designs_are_stable_over_the_whole_grid(N):
    pc = rpv_design(N).postcheck
    assert pc.meets_spec and pc.unstable_fraction == 0.0 and pc.max_real_eig < -0.1


def test_an_optimum_that_fails_the_postcheck_has_its_own_status():
    # designed at the nominal point only (N = 1 full state is the nominal LQR):
    # optimal there, unstable at 290 kt / 36,000 ft
    p = rpv_problem(rpv_lateral.explicit_points([[400.0, 25_000.0]]))
    res = design(p)
    assert res.status == "postcheck_failed" and res.success is False
    assert res.checks["stable"] and res.checks["gradient_norm"] < 1e-5  # it is optimal at its point
    assert "optimal at the design point, but fails the specification: unstable on" in res.message
    d = res.to_dict()["postcheck"]
    for key in ("max_real_eig", "max_real_eig_at", "min_damping", "min_damping_at", "unstable_fraction", "grid"):
        assert key in d
    assert d["meets_spec"] is False


def test_specification_on_decay_and_damping():
    res = rpv_design(25)
    C, p = res.gain, res.problem
    assert postcheck(p, C, grid=21, spec=Spec(min_decay=0.1)).meets_spec  # max Re = -0.133
    tight = postcheck(p, C, grid=21, spec=Spec(min_decay=0.2))
    assert not tight.meets_spec and "decay rate 0.1329 < 0.2" in tight.verdict()
    assert postcheck(p, C, grid=21, spec=Spec(min_damping=0.05)).meets_spec  # min damping 0.069
    low = postcheck(p, C, grid=21, spec=Spec(min_damping=0.1))
    assert not low.meets_spec and "damping 0.06903 < 0.1 at 290 kt, 36,000 ft" in low.verdict()


def test_grid_size_is_an_option():
    res = rpv_design(4)
    pc = postcheck(res.problem, res.gain, grid=(11, 7))
    assert pc.grid == [11, 7] and pc.n_points == 77
    with pytest.raises(OptionError, match="at least 2 points per coordinate"):
        postcheck(res.problem, res.gain, grid=1)


def test_spec_and_envelope_validation():
    with pytest.raises(OptionError, match="min_damping must be a damping ratio in"):
        Spec(min_damping=1.5)
    with pytest.raises(OptionError, match="min_decay must be a finite rate"):
        Spec(min_decay=-1.0)
    with pytest.raises(ProblemError, match="envelope bound altitude is reversed: 36000 > 20000"):
        Envelope(("airspeed", "altitude"), ("kt", "ft"), ((290, 425), (36_000, 20_000)), lambda c: c)
    with pytest.raises(ProblemError, match=r"point 0 \(500 kt, 25,000 ft\) lies outside the envelope"):
        rpv_lateral.explicit_points([[500.0, 25_000.0]])


def test_problem_without_envelope_is_checked_at_its_points():
    from mecc_nlp import Plant, PointSet, Problem

    p = Problem(Plant(np.array([[0.0, 1.0], [-1.0, -0.5]]), np.array([[0.0], [1.0]])),
                np.eye(2), np.eye(1), np.eye(2), PointSet(np.zeros((1, 1))))  # fmt: skip
    res = design(p)
    assert res.success and res.postcheck.where == "design points" and res.postcheck.n_points == 1


def test_postcheck_batches_shrink_for_large_plants_without_changing_the_answer(monkeypatch):
    import mecc_nlp.analysis.postcheck as an

    res = rpv_design(4)
    whole = postcheck(res.problem, res.gain, grid=81)  # 6,561 points: threaded batches
    monkeypatch.setattr(an, "EIG_BATCH_BYTES", 32 * 25 * 500)  # as if the plant were large: 500 points a batch
    monkeypatch.setattr(an, "GRID_CACHE_POINTS", 0)
    cut = postcheck(res.problem, res.gain, grid=81)
    assert cut.max_real_eig == whole.max_real_eig and cut.max_real_eig_at == whole.max_real_eig_at
