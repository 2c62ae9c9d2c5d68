"""The continuous-envelope certificate (issue 18 item 3): mecc_nlp.analysis.certificate."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import mecc_nlp
from mecc_nlp import Envelope, Plant, PointSet, Problem
from mecc_nlp.analysis.certificate import (
    AffineFamily,
    _affine_terms,
    affine_delta,
    balancing,
    certify,
    lyapunov_bound,
    lyapunov_solve,
    radius_exceeds,
    stability_radius,
)
from mecc_nlp.analysis.postcheck import postcheck
from mecc_nlp.errors import DimensionError, OptionError, ProblemError
from mecc_nlp.model.scenario import load

from .helpers import cli_json

ROOT = Path(__file__).resolve().parents[1]

#: Kinds of bad input this module covers (tests/test_bad_inputs.py's catalogue).
KINDS: list[tuple[str, list[str]]] = [
    (
        "a certificate asked of a problem it cannot take (no envelope, discrete time) or with a bad option "
        "(budget, decay, initial grid, time limit, Lipschitz bound)",
        [
            "test_certificate::test_certify_refuses_bad_input_with_what_to_do",
            "test_certificate::test_certify_refuses_a_discrete_time_problem",
        ],
    ),
    (
        "an envelope declared monotone (or given w_bounds) whose map is not",
        ["test_certificate::test_a_wrong_monotone_declaration_is_refused"],
    ),
    (
        "--certify-budget bad or without --certify",
        ["test_certificate::test_the_command_line_certificate_flags"],
    ),
]

BETWEEN = '''"""A one-parameter family unstable only strictly between two post-check grid nodes."""

import numpy as np

from mecc_nlp import Envelope, Plant, PointSet, Problem

X_STAR, HALF = 0.505, 0.002  # unstable for |x - X_STAR| < HALF: between the 101-grid nodes 0.50 and 0.51


def to_w(coords):
    return np.atleast_2d(coords)[:, :1]


def problem():
    # with the gain C = 1: A_cl(w) = HALF^2 - (w - X_STAR)^2 (A constant, B = H = w - X_STAR)
    plant = Plant.affine([[HALF**2]], (), [[-X_STAR]], [[[1.0]]], [[-X_STAR]], [[[1.0]]])
    xs = np.array([[0.0, 0.0], [0.25, 0.5], [0.75, 0.5], [1.0, 1.0]])
    pts = PointSet(xs[:, :1], None, xs, ("x", "y"), ("", ""))
    env = Envelope(("x", "y"), ("", ""), ((0.0, 1.0), (0.0, 1.0)), to_w, monotone=True)
    return Problem(plant, [[1.0]], [[1.0]], [[1.0]], pts, envelope=env, name="between")
'''


@pytest.fixture(scope="module")
def between(tmp_path_factory):
    path = tmp_path_factory.mktemp("between") / "between.py"
    path.write_text(BETWEEN)
    return path


@pytest.fixture(scope="module")
def rpv25():
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = rpv_lateral.problem(points=25)
    res = mecc_nlp.design(problem)
    assert res.success
    return problem, res


def _cli(*args):
    env = {"PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    return subprocess.run(
        [sys.executable, "-m", "mecc_nlp.cli", *args], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120
    )


# ------------------------------------------------------------------ the RPV design
@pytest.mark.slow
def test_the_rpv_n25_design_is_certified_on_the_whole_envelope(rpv25):
    problem, res = rpv25
    cert = certify(res)
    assert cert.certified and cert.rigorous
    assert cert.basis == "affine family, monotone envelope map"
    assert "certified stable on the whole envelope (rigorous: affine family, monotone envelope map;" in cert.describe()
    assert not cert.uncertified_cells and not cert.unstable_cells
    assert cert.cells >= len(cert.certified_cells) > 4
    assert cert.worst_ratio is None or 0 < cert.worst_ratio < 1  # None: the vertex test proved every cell
    assert cert.n_lyapunov > 0 and -1 < cert.worst_lyapunov.lyapunov < 0
    # the certified cells cover the box, without overlap (their areas sum to the box's)
    env = problem.envelope
    area = math.prod(hi - lo for lo, hi in env.bounds)
    cells = sum(math.prod(h - lo for lo, h in zip(c.lo, c.hi)) for c in cert.certified_cells)
    assert cells == pytest.approx(area, rel=1e-12)
    # every cell the radius test proved has delta/r below 1, every other one a Lyapunov bound below 0;
    # and at random points of the envelope the closed loop is stable
    assert all(c.ratio < 1 for c in cert.certified_cells if c.test == "radius")
    assert all(c.lyapunov < 0 for c in cert.certified_cells if c.test == "lyapunov")
    assert {c.test for c in cert.certified_cells} <= {"radius", "lyapunov"}
    assert cert.n_radius + cert.n_lyapunov == len(cert.certified_cells)
    rng = np.random.default_rng(3)
    lo, hi = np.array(env.bounds).T
    X = lo + rng.random((2000, 2)) * (hi - lo)
    ev = np.linalg.eigvals(problem.plant.closed_loops(env.parameters(X), res.gain))
    assert ev.real.max() < 0
    json.dumps(cert.to_dict(), allow_nan=False)
    print(f"RPV N=25: {cert.describe()}")


@pytest.mark.slow
def test_the_rpv_design_is_certified_at_a_decay_rate_and_refused_beyond_its_own(rpv25):
    problem, res = rpv25
    cert = certify(res, decay=0.05)
    assert cert.certified and cert.rigorous
    assert "decays at rate >= 0.05 1/s" in cert.describe()
    print(f"RPV N=25, decay 0.05: {cert.describe()}")
    slowest = -res.postcheck.max_real_eig  # 0.133 at 290 kt, 36,000 ft
    cert = certify(res, decay=slowest + 0.01)
    assert not cert.certified and cert.unstable_cells
    c = cert.unstable_cells[0]
    assert c.abscissa >= 0  # of A_cl + decay I: a centre that decays slower than asked
    x = np.array([c.centre])
    ev = np.linalg.eigvals(problem.plant.closed_loops(problem.envelope.parameters(x), res.gain))
    assert ev.real.max() > -(slowest + 0.01)
    assert cert.describe().startswith(f"not certified: decay rate below {slowest + 0.01:g} 1/s at ")


def test_an_unstable_gain_is_reported_unstable_at_the_envelope_centre():
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = rpv_lateral.problem(points=4)
    C = -np.array([rpv_lateral.PAPER_TABLE1[25][0]])  # the sign flipped: unstable everywhere
    cert = certify(problem, C, initial=1)
    assert not cert.certified and cert.cells == 1
    (c,) = cert.unstable_cells
    assert c.centre == pytest.approx((357.5, 28_000.0))
    assert c.abscissa > 0
    assert cert.describe().startswith("not certified: unstable at 358 kt, 28,000 ft (max Re(eig) +")


# ------------------------------------------------------------------ between the grid's nodes
def test_a_gain_unstable_only_between_grid_nodes_passes_the_postcheck_but_not_the_certificate(between):
    mod = load(str(between))
    problem = mod.problem()
    pc = postcheck(problem, [[1.0]])
    assert pc.grid == [101, 101] and pc.meets_spec  # stable at every node: the grid cannot see it
    cert = certify(problem, [[1.0]])
    assert not cert.certified and cert.rigorous
    assert all(abs(u.centre[0] - mod.X_STAR) < mod.HALF for u in cert.unstable_cells)  # in the unstable interval
    c = cert.unstable_cells[0]
    assert c.contains((c.centre[0], c.centre[1])) and c.lo[0] >= 0.50 - 1e-12 and c.hi[0] <= 0.51 + 1e-12
    w = problem.envelope.parameters(np.array([c.centre]))
    assert problem.plant.closed_loops(w, [[1.0]])[0, 0, 0] > 0  # the point named really is unstable
    assert cert.describe().startswith(f"not certified: unstable at {c.centre[0]:.4g}, ")
    assert not certify(problem, [[1.0]], budget=50).certified  # a small budget: not certified either


# ------------------------------------------------------------------ the bound and the test
def _random_family(rng, k, n=3, m=2, mp=2):
    def mats(r, c):
        return rng.standard_normal((r, c)), rng.standard_normal((k, r, c)) * rng.random((k, 1, 1))

    (A0, Ak), (B0, Bk), (H0, Hk) = mats(n, n), mats(n, m), mats(mp, n)
    return AffineFamily(A0, Ak, B0, Bk, H0, Hk)


@pytest.mark.parametrize("k", [1, 2, 3, 11])  # 11: beyond the vertex enumeration (the triangle inequality)
def test_the_perturbation_bound_is_an_upper_bound(k):
    rng = np.random.default_rng(k)
    worst = 0.0
    for trial in range(30):
        fam = _random_family(rng, k)
        C = rng.standard_normal((2, 2))
        M = 8
        Wc = rng.standard_normal((M, k))
        dlo, dhi = -rng.random((M, k)) * 0.5, rng.random((M, k)) * 0.5
        scale = np.exp2(rng.integers(-3, 4, (M, 3))).astype(float) if trial % 2 else None
        delta = affine_delta(fam, C, Wc, dlo, dhi, scale)
        s = np.ones((M, 3)) if scale is None else scale
        Ac = fam.closed_loops(Wc, C)
        for _ in range(40):
            t = rng.random((M, k))
            t[:, : k // 2] = np.round(t[:, : k // 2])  # vertices and edges too
            W = Wc + dlo + t * (dhi - dlo)
            E = (fam.closed_loops(W, C) - Ac) * (s[:, None, :] / s[:, :, None])
            dev = np.linalg.norm(E, 2, axis=(1, 2))
            assert (dev <= delta).all()
            worst = max(worst, float((dev / delta).max()))
    assert worst > 0.3  # the bound is not vacuous: the deviations come near it


@pytest.mark.parametrize("schedule", [None, ("altitude", 1), ("airspeed,altitude", 2)])
def test_the_bound_over_envelope_cells_holds_at_their_points(schedule):
    """Through the envelope's nonlinear map (the RPV's atmosphere), and for a scheduled gain through its
    monomials' interval ranges: the deviation of the real plant's closed loop (evaluated by the plant
    itself, not the certificate's family) at random points of random cells is within delta."""
    from mecc_nlp.analysis.certificate import _Bounder
    from mecc_nlp.forms.schedule import Schedule, scheduled_problem
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = rpv_lateral.problem(points=9)
        if schedule is not None:
            problem = scheduled_problem(problem, Schedule(schedule[0], degree=schedule[1]))
    rng = np.random.default_rng(5)
    C = rng.standard_normal(problem.mask.shape) * 0.01
    C[:, :5] += rpv_lateral.PAPER_TABLE1[25][0]  # near the paper's gain (the schedule's constant term): stable
    bounder = _Bounder(problem, C, None)
    assert bounder.rigorous and bounder.family is not None
    env = problem.envelope
    blo, bhi = np.array(env.bounds).T
    M = 40
    a, b = rng.random((M, 2)), rng.random((M, 2)) * 0.5
    lo = blo + a * (1 - b) * (bhi - blo)
    hi = lo + b * (bhi - blo)
    Xc = 0.5 * (lo + hi)
    Wc = bounder.parameters(Xc)
    Ac = bounder.closed(Wc)
    assert np.allclose(Ac, problem.plant.closed_loops(env.parameters(Xc), C), rtol=1e-12, atol=1e-12)
    scale = balancing(Ac)
    delta, terms = bounder.bounds(lo, hi, Xc, Wc, Ac, 0, scale)
    Ash = Ac * (scale[:, None, :] / scale[:, :, None])
    P = lyapunov_solve(Ash)
    lb = lyapunov_bound(Ash, terms, P)  # the vertex test's bound on lambda_max(A' P + P A) over each cell
    worst = 0.0
    for _ in range(30):
        t = rng.random((M, 2))
        t[:, 0] = np.round(t[:, 0]) if _ % 2 else t[:, 0]  # edges too
        X = lo + t * (hi - lo)
        Acl = problem.plant.closed_loops(env.parameters(X), C) * (scale[:, None, :] / scale[:, :, None])
        dev = np.linalg.norm(Acl - Ash, 2, axis=(1, 2))
        assert (dev <= delta).all()
        worst = max(worst, float((dev / delta).max()))
        G = P @ Acl
        top = np.linalg.eigvalsh(G + np.swapaxes(G, 1, 2))[:, -1]
        assert (top[np.isfinite(lb)] <= lb[np.isfinite(lb)]).all()
    assert worst > 0.2
    assert np.isfinite(lb).all() and (lb < 0).any()


def test_balancing_is_a_power_of_two_similarity():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((4, 5, 5)) * np.exp2(rng.integers(-8, 8, (1, 5, 5)))
    s = balancing(A)
    assert (np.log2(s) == np.round(np.log2(s))).all()
    B = A * (s[:, None, :] / s[:, :, None])
    assert np.allclose(np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(np.linalg.eigvals(B)))
    assert np.all(np.linalg.norm(B, axis=(1, 2)) <= np.linalg.norm(A, axis=(1, 2)) * (1 + 1e-12))


def _sweep(A):
    """min over omega of sigma_min(A - j omega I): a dense sweep refined by a bounded 1-D search."""
    n = A.shape[0]
    lam = np.linalg.eigvals(A)
    top = 3 * (np.abs(lam).max() + np.linalg.norm(A, 2))
    omega = np.concatenate([np.linspace(-top, top, 4_001), lam.imag])

    def f(w):
        return np.linalg.svd(A - 1j * w * np.eye(n), compute_uv=False)[-1]

    vals = np.array([f(w) for w in omega])
    i = int(np.argmin(vals))
    step = 2 * top / 4_000
    best = minimize_scalar(f, bounds=(omega[i] - step, omega[i] + step), method="bounded", options={"xatol": 1e-12})
    return min(vals[i], best.fun)


def test_the_radius_matches_a_frequency_sweep_on_random_stable_matrices():
    rng = np.random.default_rng(7)
    for trial in range(12):
        n = 2 + trial % 5
        A = rng.standard_normal((n, n)) * (1 + 5 * (trial % 3 == 0))
        A -= (np.linalg.eigvals(A).real.max() + 0.05 + rng.random()) * np.eye(n)  # Hurwitz
        r = stability_radius(A)
        swept = _sweep(A)
        assert r <= swept * (1 + 1e-9)  # the sweep's minimum is an upper bound of the true radius
        assert r >= swept * (1 - 2e-4)
        assert radius_exceeds(A, 0.99 * r) and not radius_exceeds(A, 1.01 * swept)
    # a normal matrix: the radius is the distance of the spectrum to the axis
    assert stability_radius(np.diag([-0.3, -2.0])) == pytest.approx(0.3, rel=2e-4)
    assert stability_radius(np.array([[0.1, 0.0], [0.0, -1.0]])) == 0.0  # not Hurwitz
    assert not radius_exceeds(np.array([[0.1]]), 0.0)
    # a decay rate shifts the axis: A + alpha I
    assert stability_radius(np.diag([-0.3, -2.0]), decay=0.1) == pytest.approx(0.2, rel=2e-4)


# ------------------------------------------------------------------ the structured (Lyapunov) test
def _rotation_problem(half=5.0):
    """A(w) = [[-1, w], [-w, -1]], w in [-half, half]: eigenvalues -1 +- j w, radius 1 everywhere, while
    ||A(w) - A(w_c)|| = |w - w_c|; but A' + A = -2 I for every w (P = I / 2 is common to all)."""
    plant = Plant.affine([[-1.0, 0.0], [0.0, -1.0]], [[[0.0, 1.0], [-1.0, 0.0]]], [[0.0], [1.0]])
    env = Envelope(("x",), ("",), ((-half, half),), lambda c: np.atleast_2d(c)[:, :1], monotone=True)
    pts = PointSet([[-half], [0.0], [half]], None, [[-half], [0.0], [half]], ("x",), ("",))
    return Problem(plant, np.eye(2), [[1.0]], np.eye(2), pts, envelope=env)


def test_the_vertex_test_proves_cells_the_radius_test_cannot(monkeypatch):
    import mecc_nlp.analysis.certificate as cm

    fam = AffineFamily(
        -np.eye(2), np.array([[[0.0, 1.0], [-1.0, 0.0]]]), np.zeros((2, 1)), np.zeros((1, 2, 1)), np.eye(2),
        np.zeros((1, 2, 2)),
    )  # fmt: skip
    C = np.zeros((1, 2))
    Wc, dlo, dhi = np.array([[0.0]]), np.array([[-2.5]]), np.array([[2.5]])
    Ac = fam.closed_loops(Wc, C)
    delta = affine_delta(fam, C, Wc, dlo, dhi)
    assert delta[0] > 2.5 * stability_radius(Ac[0])  # ||dA|| = 2.5 > r = 1: the radius test cannot
    assert not radius_exceeds(Ac[0], delta[0])
    P = lyapunov_solve(Ac)
    assert np.allclose(P[0], 0.5 * np.eye(2))
    lb = lyapunov_bound(Ac, _affine_terms(fam, C, Wc, dlo, dhi, None), P)
    assert lb[0] == pytest.approx(-1.0, abs=1e-6)  # A(w)' P + P A(w) = -I on the whole cell
    problem = _rotation_problem()
    cert = certify(problem, C)
    assert cert.certified and cert.rigorous and cert.cells == 2 and cert.n_lyapunov == 2 and cert.n_radius == 0
    for c in cert.certified_cells:  # delta/r well above 1: only the vertex test proves them
        assert c.test == "lyapunov" and c.radius is None and c.ratio is None and -1.01 < c.lyapunov < -0.99
        w = np.array([[c.lo[0]], [c.hi[0]]])
        Ac = problem.plant.closed_loops(np.array([c.centre]), C)[0]
        assert np.linalg.norm(problem.plant.closed_loops(w, C) - Ac, 2, axis=(1, 2)).max() > 2 * stability_radius(Ac)
    text = cert.describe()
    assert "0 cells proved by the stability radius, 2 by a common Lyapunov function" in text
    assert "least Lyapunov room -1 on" in text and "worst delta/r" not in text
    assert "common quadratic Lyapunov function" in cert.assumption
    d = cert.to_dict()
    assert d["n_lyapunov"] == 2 and d["worst_ratio"] is None and d["worst_lyapunov_cell"]["test"] == "lyapunov"
    json.dumps(d, allow_nan=False)
    # the radius test alone needs cells of half-width below 1: many more
    monkeypatch.setattr(cm, "LYAP_SCALES", ())
    alone = certify(problem, C)
    assert alone.certified and alone.n_lyapunov == 0 and alone.cells > 10
    assert all(c.test == "radius" and c.ratio < 1 for c in alone.certified_cells)
    # a decay rate: -1 + alpha still Hurwitz up to alpha = 1, and not beyond
    assert certify(problem, C, decay=0.9).certified
    assert not certify(problem, C, decay=1.1).certified


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_vertex_test_bounds_the_lyapunov_matrix_and_never_proves_an_unstable_cell(seed):
    """Random affine families (B and H depend on w: a product term) and random cells near the edge of
    stability: at dense samples of each cell's parameter box lambda_max(A(w)' P + P A(w)) is below the
    bound (for every cell), so a cell proved (bound < 0) has every sample Hurwitz; some cells are proved
    and some hold unstable loops (the test is not vacuous)."""
    rng = np.random.default_rng(seed)
    proved = holds_unstable = beyond = 0
    tight = 0.0
    for trial in range(40):
        k = (1, 2, 3, 11)[trial % 4]  # 11: beyond the vertex enumeration
        fam = _random_family(rng, k)
        C = rng.standard_normal((2, 2)) * 0.5
        M = 6
        Wc = rng.standard_normal((M, k)) * 0.3
        Ac = fam.closed_loops(Wc, C)
        alpha = 0.2 * rng.random() if trial % 4 == 3 else 0.0  # the decay option: A + alpha I
        shift = np.linalg.eigvals(Ac).real.max(axis=1) + alpha + 0.05 + 0.5 * rng.random(M)
        fam = AffineFamily(fam.A0, fam.Ak, fam.B0, fam.Bk, fam.H0, fam.Hk)
        half = rng.random((M, k)) * 0.3 * rng.random()
        dlo, dhi = -half * rng.random((M, k)), half * rng.random((M, k))
        for i in range(M):  # each cell its own shift of A0: its centre Hurwitz with a random margin
            A0 = fam.A0 - shift[i] * np.eye(3)
            f = AffineFamily(A0, fam.Ak, fam.B0, fam.Bk, fam.H0, fam.Hk)
            As = f.closed_loops(Wc[i : i + 1], C) + alpha * np.eye(3)
            scale = balancing(As)
            Ash = As * (scale[:, None, :] / scale[:, :, None])
            terms = _affine_terms(f, C, Wc[i : i + 1], dlo[i : i + 1], dhi[i : i + 1], scale)
            P = lyapunov_solve(Ash)
            lb = float(lyapunov_bound(Ash, terms, P)[0])
            t = rng.random((300, k))
            t[:40] = np.round(t[:40])  # the vertices too
            W = Wc[i] + dlo[i] + t * (dhi[i] - dlo[i])
            A = (f.closed_loops(W, C) + alpha * np.eye(3)) * (scale[0][None, None, :] / scale[0][None, :, None])
            G = P[0] @ A
            top = np.linalg.eigvalsh(G + np.swapaxes(G, 1, 2))[:, -1].max()
            assert top <= lb
            unstable = np.linalg.eigvals(A).real.max() >= 0
            holds_unstable += bool(unstable)
            if lb < 0:
                proved += 1
                assert not unstable
                tight = max(tight, lb / top)  # both < 0: lb / top near 1 is tight
                beyond += not radius_exceeds(
                    Ash[0], affine_delta(f, C, Wc[i : i + 1], dlo[i : i + 1], dhi[i : i + 1], scale)[0]
                )
    assert proved > 20 and holds_unstable > 5 and beyond > 5  # beyond: cells the radius test could not prove
    assert tight > 0.5


def test_lyapunov_solve_matches_scipy_and_refuses_an_indefinite_p():
    from scipy.linalg import solve_continuous_lyapunov

    rng = np.random.default_rng(4)
    for n in (2, 5, 11):  # 11: beyond the batched Kronecker solve
        A = rng.standard_normal((3, n, n))
        A -= (np.linalg.eigvals(A).real.max(axis=1) + 0.3)[:, None, None] * np.eye(n)
        P = lyapunov_solve(A)
        for a, p in zip(A, P):
            assert np.allclose(p, solve_continuous_lyapunov(a.T, -np.eye(n)), rtol=1e-8, atol=1e-10)
            assert (p == p.T).all()
    # an unstable centre: P is not positive definite, the bound is +inf (never a proof)
    fam = AffineFamily(np.diag([0.5, -1.0]), np.zeros((1, 2, 2)), np.zeros((2, 1)), np.zeros((1, 2, 1)),
                       np.eye(2), np.zeros((1, 2, 2)))  # fmt: skip
    C, Wc = np.zeros((1, 2)), np.zeros((1, 1))
    Ac = fam.closed_loops(Wc, C)
    assert lyapunov_bound(Ac, _affine_terms(fam, C, Wc, -np.ones((1, 1)), np.ones((1, 1)), None))[0] == np.inf


def test_the_rpv_partial_feedback_design_p_r_is_certified_within_the_default_budget():
    """Table 3's p,r design: the radius test alone needed 53,468 cells; with the vertex test it takes
    a few dozen (a common Lyapunov function over cells of 30 kt by 4,000 ft)."""
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = rpv_lateral.problem(points=25, feedback="p,r")
    res = mecc_nlp.design(problem)
    assert res.success
    cert = certify(res)
    assert cert.certified and cert.rigorous and cert.n_lyapunov > 0
    assert cert.cells < 1_000
    env = problem.envelope
    area = math.prod(hi - lo for lo, hi in env.bounds)
    assert sum(math.prod(h - lo for lo, h in zip(c.lo, c.hi)) for c in cert.certified_cells) == pytest.approx(
        area, rel=1e-12
    )
    rng = np.random.default_rng(8)
    lo, hi = np.array(env.bounds).T
    X = lo + rng.random((2000, 2)) * (hi - lo)
    assert np.linalg.eigvals(problem.plant.closed_loops(env.parameters(X), res.gain)).real.max() < 0
    print(f"RPV N=25 p,r: {cert.describe()}")


# ------------------------------------------------------------------ other families
def _lipschitz_problem(model_attr=None):
    """A from_function family A(w) = [[-1 + 0.3 sin(3 w), 1], [0, -2]]: ||dA/dw|| <= 0.9."""

    def f(w):
        return np.array([[-1 + 0.3 * np.sin(3 * w[0]), 1.0], [0.0, -2.0]]), np.array([[0.0], [1.0]])

    plant = Plant.from_function(f)
    if model_attr is not None:
        plant.model.lipschitz = model_attr
    env = Envelope(("x",), ("",), ((0.0, 2.0),), lambda c: np.atleast_2d(c)[:, :1], monotone=True)
    pts = PointSet([[0.0], [1.0], [2.0]], None, [[0.0], [1.0], [2.0]], ("x",), ("",))
    return Problem(plant, np.eye(2), [[1.0]], np.eye(2), pts, envelope=env)


def test_a_callable_family_is_an_estimate_unless_a_lipschitz_bound_is_given():
    problem = _lipschitz_problem()
    C = [[0.0, 1.0]]
    est = certify(problem, C)
    assert est.certified and not est.rigorous
    assert "an estimate, not a proof: non-affine family, delta sampled" in est.describe()
    assert est.assumption.startswith("An estimate, not a proof")
    proof = certify(problem, C, lipschitz={"A": 0.9})
    assert proof.certified and proof.rigorous and "Lipschitz bound (L_A = 0.9" in proof.basis
    per = certify(problem, C, lipschitz={"A": [0.9]})
    assert per.certified and per.rigorous
    closed = certify(problem, C, lipschitz=0.9)  # B and H constant: the closed loop's constant is A's
    assert closed.certified and closed.rigorous
    declared = certify(_lipschitz_problem({"A": 0.9}), C)  # a plant model may declare it
    assert declared.rigorous and declared.certified
    with pytest.raises(DimensionError, match="needs 1 numbers"):
        certify(problem, C, lipschitz={"A": [0.9, 0.1]})


@pytest.mark.slow
def test_a_scheduled_gain_is_certified_rigorously_when_scheduled_on_coordinates():
    from mecc_nlp.forms.schedule import Schedule, design_scheduled
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = rpv_lateral.problem(points=9)
        res = design_scheduled(problem, Schedule("airspeed,altitude", degree=1))
    cert = certify(res)
    assert cert.certified and cert.rigorous
    assert cert.basis == "scheduled gain, affine family, monotone envelope map"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        computed = design_scheduled(
            problem, Schedule("q", functions={"q": rpv_lateral.dynamic_pressure}, degree=1)
        )  # a computed variable: its range over a cell is not known
    est = certify(computed, budget=30)
    assert not est.rigorous and "an estimate, not a proof" in est.describe()


@pytest.mark.slow
def test_a_compensator_problem_is_certified_as_an_affine_family():
    from mecc_nlp.forms.compensator import Compensator, augmented_gain, compensator_problem
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = rpv_lateral.problem(points=4)
        aug = compensator_problem(base, 1)
    D = np.array([rpv_lateral.PAPER_TABLE1[25][0]])
    Ca = augmented_gain(Compensator(Ac=np.array([[-1.0]]), Bc=np.zeros((1, 5)), Cc=np.zeros((1, 1)), Dc=D))
    cert = certify(aug, Ca)
    assert cert.rigorous and cert.basis.startswith("affine family")
    static = certify(base, D)
    assert cert.certified and static.certified  # a decoupled compensator pole at -1: the plant's verdict
    coupled = augmented_gain(Compensator(Ac=np.array([[-1.0]]), Bc=0.01 * np.ones((1, 5)), Cc=np.array([[0.01]]), Dc=D))
    cert = certify(aug, coupled)
    assert cert.certified and cert.rigorous
    assert postcheck(aug, coupled).meets_spec
    # unstable compensator dynamics (Ac = +0.5, decoupled): unstable everywhere, said at the centre
    cert = certify(
        aug,
        augmented_gain(Compensator(Ac=np.array([[0.5]]), Bc=np.zeros((1, 5)), Cc=np.zeros((1, 1)), Dc=D)),
        initial=1,
    )
    assert not cert.certified and cert.unstable_cells[0].abscissa == pytest.approx(0.5)


def test_an_h2_problem_over_an_envelope_is_certified_as_an_affine_family():
    from mecc_nlp.forms.h2 import h2_problem
    from mecc_nlp.model.plant import Affine

    env = Envelope(("w",), ("",), ((0.0, 0.5),), lambda c: np.atleast_2d(c)[:, :1], monotone=True)
    pts = PointSet([[0.0], [0.25], [0.5]], None, [[0.0], [0.25], [0.5]], ("w",), ("",))
    A = Affine([[-1.0, 1.0], [0.0, -2.0]], [[1.0, 0.0], [0.0, 0.0]])  # -1 + w: stable up to w = 1 (K below)
    C1, D12 = np.vstack([np.eye(2), np.zeros((1, 2))]), np.array([[0.0], [0.0], [1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = h2_problem(A, np.eye(2), [[0.0], [1.0]], C1, np.eye(2), D12, points=pts, envelope=env)
    cert = certify(problem, [[0.0, 1.0]])
    assert cert.certified and cert.rigorous and cert.basis == "affine family, monotone envelope map"
    assert not certify(problem, [[0.0, -3.0]]).certified  # the second mode at +1


def test_a_result_that_stabilizes_nothing_is_certified_by_the_gain_it_judged():
    from mecc_nlp.analysis.verify import build_result
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = rpv_lateral.problem(points=4)
        res = build_result(problem, -np.array([rpv_lateral.PAPER_TABLE1[25][0]]), status="stabilizing",
                           message="given", method="given", nit=0, check_optimality=False)  # fmt: skip
    assert res.gain is None and res.best_gain is not None
    cert = certify(res, initial=1)
    assert not cert.certified and cert.unstable_cells


def test_a_certificate_is_rigorous_only_with_a_declared_range():
    base = _lipschitz_problem().envelope
    plant = Plant.affine([[-1.0]], [[[0.4]]], [[1.0]])  # A(w) = -1 + 0.4 w, w in [0, 2]: stable
    pts = PointSet([[0.0]], None, [[0.0]], ("x",), ("",))
    for env, rigorous in (
        (base, True),  # monotone
        (Envelope(("x",), ("",), ((0.0, 2.0),), base.to_w), False),  # not declared: sampled
        (Envelope(("x",), ("",), ((0.0, 2.0),), base.to_w, w_bounds=lambda lo, hi: (lo, hi)), True),
    ):
        cert = certify(Problem(plant, [[1.0]], [[1.0]], [[1.0]], pts, envelope=env), [[0.0]])
        assert cert.certified and cert.rigorous is rigorous
        assert ("envelope map's range sampled" in cert.basis) is not rigorous
    # marginal at the end of the box (A(2) = 0): never certified, the boundary point named
    plant = Plant.affine([[-1.0]], [[[0.5]]], [[1.0]])
    cert = certify(Problem(plant, [[1.0]], [[1.0]], [[1.0]], pts, envelope=base), [[0.0]], budget=200)
    assert not cert.certified and all(c.hi[0] > 1.9 for c in cert.unstable_cells + cert.uncertified_cells)


# ------------------------------------------------------------------ bad input
def test_certify_refuses_bad_input_with_what_to_do(rpv25):
    problem, res = rpv25
    C = res.gain
    no_env = Problem(Plant([[-1.0]], [[1.0]]), [[1.0]], [[1.0]], [[1.0]])
    with pytest.raises(ProblemError, match="needs a problem with an envelope"):
        certify(no_env, [[1.0]])
    with pytest.raises(ProblemError, match="needs a mecc_nlp.Problem"):
        certify("rpv_lateral", C)
    for budget in (0, -3, 2.5, True, "100", None):
        with pytest.raises(OptionError, match="budget .* whole number >= 1"):
            certify(problem, C, budget=budget)
    for decay in (-0.1, float("nan"), float("inf"), "0.1", True):
        with pytest.raises(OptionError, match="rate >= 0"):
            certify(problem, C, decay=decay)
    for initial in (0, 1.5, [2, 0]):
        with pytest.raises(OptionError, match="initial"):
            certify(problem, C, initial=initial)
    with pytest.raises(DimensionError, match="one count of cells per envelope coordinate"):
        certify(problem, C, initial=[2, 2, 2])
    with pytest.raises(OptionError, match="more than the budget"):
        certify(problem, C, initial=10, budget=50)
    for t in (0, -1.0, float("nan"), "1"):
        with pytest.raises(OptionError, match="time_limit"):
            certify(problem, C, time_limit=t)
    for L in (-1.0, float("inf"), "1", {"Q": 1.0}, {"A": [-1.0]}, []):
        with pytest.raises(OptionError, match="Lipschitz"):
            certify(problem, C, lipschitz=L)
    with pytest.raises(DimensionError, match="must be 1x5"):
        certify(problem, [[1.0, 2.0]])
    # a time limit that runs out: not certified, the cells left named as not examined
    cert = certify(problem, C, time_limit=1e-9)
    assert not cert.certified and cert.stopped == "time"
    assert all(c.status == "unexamined" for c in cert.uncertified_cells)


def test_certify_refuses_a_discrete_time_problem():
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = rpv_lateral.problem(points=4, dt=0.05)
    with pytest.raises(ProblemError, match="continuous time only for now"):
        certify(problem, np.zeros((1, 5)))


def test_a_wrong_monotone_declaration_is_refused():
    plant = Plant.affine([[-1.0]], [[[0.5]]], [[1.0]])
    pts = PointSet([[0.0]], None, [[0.0]], ("x",), ("",))

    def bowl(c):
        return (np.atleast_2d(c)[:, :1] - 0.5) ** 2

    env = Envelope(("x",), ("",), ((0.0, 1.0),), bowl, monotone=True)  # not monotone: w is 0 at the centre
    with pytest.raises(ProblemError, match="declaration is wrong"):
        certify(Problem(plant, [[1.0]], [[1.0]], [[1.0]], pts, envelope=env), [[0.0]], initial=1)
    env = Envelope(("x",), ("",), ((0.0, 1.0),), bowl, w_bounds=lambda lo, hi: (lo + 1, hi + 1))
    with pytest.raises(ProblemError, match="declaration is wrong"):
        certify(Problem(plant, [[1.0]], [[1.0]], [[1.0]], pts, envelope=env), [[0.0]], initial=1)
    with pytest.raises(ProblemError, match="monotone is a declaration"):
        Envelope(("x",), ("",), ((0.0, 1.0),), bowl, monotone="yes")
    with pytest.raises(ProblemError, match="w_bounds must be a callable"):
        Envelope(("x",), ("",), ((0.0, 1.0),), bowl, w_bounds=3)


# ------------------------------------------------------------------ the command line
@pytest.mark.slow
def test_the_command_line_certificate(between):
    out = _cli("design", "rpv_lateral", "--certify", "--json")
    assert out.returncode == 0, out.stderr
    data = cli_json(out.stdout)
    assert data["certificate"]["certified"] and data["certificate"]["rigorous"]
    assert data["certificate"]["n_certified"] > 4 and data["certificate"]["n_lyapunov"] > 0
    assert data["certificate"]["worst_lyapunov_cell"]["lyapunov"] < 0
    out = _cli("check", str(between), "--gain", "1")
    assert out.returncode == 0, out.stderr  # the post-check's grid passes it
    out = _cli("check", str(between), "--gain", "1", "--certify")
    assert out.returncode == 1, out.stderr
    assert "Envelope certificate: not certified: unstable at 0.50" in out.stdout
    out = _cli("check", str(between), "--gain", "1", "--certify", "--certify-budget", "20", "--json")
    assert out.returncode == 1
    cert = cli_json(out.stdout)["certificate"]
    assert not cert["certified"] and cert["cells"] <= 20


@pytest.mark.slow
def test_the_command_line_certificate_flags():
    for args, message in (
        (("--certify-budget", "5"), "--certify-budget goes with --certify"),
        (("--certify", "--certify-budget", "0"), "--certify-budget must be a whole number of cells >= 1"),
        (("--certify", "--set", "dt=0.05"), "the envelope certificate is for continuous time only for now"),
    ):
        out = _cli("check", "rpv_lateral", "--gain", "lqr", *args)
        assert out.returncode == 2 and f"mecc-nlp: error: {message}" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr
