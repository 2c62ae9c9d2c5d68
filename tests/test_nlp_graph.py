"""The full-space NLP's graph and stages (issue 15): derivatives by formula equal CasADi's automatic
ones, the Hermitian damping certificate is the real 2n x 2n one, and each stage of the session
(coarse to fine, direct, rounds, the divergence stop) does what it says."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_continuous_lyapunov

from mecc_nlp import design
from mecc_nlp.methods.nlp.graph import PointFunctions, Structure
from mecc_nlp.methods.nlp.session import COARSE_POINTS, Session, spread_subset

from .helpers import rpv_problem


def _random_point(pf: PointFunctions, st: Structure, rng):
    n, m = st.n, st.m
    u, z, d, s = (rng.standard_normal(k) for k in (pf.nu, pf.nz, pf.nd, pf.ns))
    for off, k in ((0, n), (n * n, m), (n * n + m * m, n)):  # Q, R, X0 symmetric, as they are
        M = s[off : off + k * k].reshape(k, k)
        s[off : off + k * k] = (M + M.T).reshape(-1)
    k = 2 * n * n + m * m + (n * m if st.cross else 0)
    s[k + 1], s[k + 2], s[k + 3] = 0.3, 0.2, 1.5  # alpha, zeta, J_ref
    s[-1] = 0.25  # 1 / N
    return u, z, d, s


def _dense(pf: PointFunctions, values, patterns, shape):
    out = np.zeros(shape)
    for vals, sp, (r0, c0) in zip(values, patterns, ((0, 0), (0, pf.nz), (pf.nz, pf.nz))):
        r, c = sp.get_triplet()
        out[r0 + np.array(r, dtype=int), c0 + np.array(c, dtype=int)] = np.asarray(vals).ravel()
    return out


@pytest.mark.parametrize(
    "n, m, mp, cross, decay, damping, epigraph",
    [(5, 1, 5, False, False, False, False), (4, 2, 3, True, False, False, False), (3, 2, 3, False, True, True, True)],
)
def test_the_derivatives_by_formula_are_casadis_automatic_ones(n, m, mp, cross, decay, damping, epigraph):
    rng = np.random.default_rng(n + 10 * m)
    mask = rng.random((m, mp)) < 0.7
    mask[0, 0] = True
    st = Structure(n, m, mp, tuple(bool(v) for v in mask.reshape(-1)), None, cross, decay, damping, epigraph)
    pf = PointFunctions(st)
    u, z, d, s = _random_point(pf, st, rng)
    lam, lam_f = rng.standard_normal(pf.ng), 0.7
    U, Z, D, S = (ca.SX.sym(k, len(x)) for k, x in (("u", u), ("z", z), ("d", d), ("s", s)))
    f, g = pf.f(U, Z, D, S), pf.g(U, Z, D, S)
    v = ca.vertcat(Z, U)
    J_ad = ca.Function("j", [U, Z, D, S], [ca.jacobian(g, v)])(u, z, d, s).full()
    H_ad = ca.Function("h", [U, Z, D, S], [ca.triu(ca.hessian(lam_f * f + ca.dot(ca.DM(lam), g), v)[0])])
    H_ad = H_ad(u, z, d, s).full()
    _, jz, ju = pf.jac(u, z, d, s)
    J = np.zeros_like(J_ad)
    for vals, sp, c0 in ((jz, pf.jac_sp[0], 0), (ju, pf.jac_sp[1], pf.nz)):
        r, c = sp.get_triplet()
        J[np.array(r, dtype=int), c0 + np.array(c, dtype=int)] = np.asarray(vals).ravel()
    H = _dense(pf, pf.hess(u, z, d, s, lam_f, lam), pf.hess_sp, H_ad.shape)
    assert_allclose(J, J_ad, atol=1e-12 * max(1.0, np.abs(J_ad).max()))
    assert_allclose(H, H_ad, atol=1e-12 * max(1.0, np.abs(H_ad).max()))


def test_the_hermitian_damping_certificate_is_the_real_one():
    rng = np.random.default_rng(3)
    n, zeta = 4, 0.2
    Ac = rng.standard_normal((n, n)) - 4.0 * np.eye(n)  # every mode well damped
    assert (-np.linalg.eigvals(Ac).real / np.abs(np.linalg.eigvals(Ac))).min() > zeta
    cz, sz = np.sqrt(1 - zeta**2), zeta
    T = (cz - 1j * sz) * Ac
    P = solve_continuous_lyapunov(T.conj().T, -np.eye(n))  # T^H P + P T + I = 0, P Hermitian > 0
    X, Y = P.real, P.imag
    real_form = np.block([[cz * Ac, sz * Ac], [-sz * Ac, cz * Ac]])
    P2 = solve_continuous_lyapunov(real_form.T, -np.eye(2 * n))
    assert_allclose(P2, np.block([[X, -Y], [Y, X]]), atol=1e-12)
    # and the graph's residual vanishes at its complex Cholesky factor
    st = Structure(n, 1, n, (True,) * n, damping=True)
    pf = PointFunctions(st)
    G = np.linalg.cholesky(P)
    il, jl = np.tril_indices(n, -1)
    z = np.concatenate([np.zeros(pf.nt), G[np.arange(n), np.arange(n)].real, G[il, jl].real, G[il, jl].imag])
    B, H, C = np.ones((n, 1)), np.eye(n), np.zeros((1, n))
    A = Ac + B @ C @ H
    d = np.concatenate([A.reshape(-1, order="F"), B.reshape(-1, order="F"), H.reshape(-1, order="F"), [1.0]])
    s = np.concatenate(
        [np.eye(n).reshape(-1), [1.0], np.eye(n).reshape(-1), [0.0, 0.0, zeta, 1.0, 0.0], [0.0] * n, [0, 1]]
    )
    g = np.asarray(pf.g(np.zeros(n), z, d, s)).ravel()
    cert = g[pf.nt : pf.nt + n * n]  # the Lyapunov part is not solved here, only the certificate
    assert np.abs(cert).max() < 1e-10
    assert g[pf.nt + n * n] == pytest.approx(2 * np.trace(X))  # the trace bounded is the real form's


def test_the_coarse_subset_spreads_over_the_points_and_keeps_their_weight():
    rng = np.random.default_rng(0)
    X = rng.random((400, 3))
    w = rng.random(400)
    idx, wk = spread_subset(X, w, 25)
    assert len(set(idx.tolist())) == 25
    assert wk.sum() == pytest.approx(w.sum()) and (wk > 0).all()
    corner = np.argmax(X.sum(axis=1))  # a far corner is close to a chosen point
    assert np.linalg.norm(X[idx] - X[corner], axis=1).min() < 0.25
    # each point's weight went to its nearest chosen point (in the standardised features)
    Z = (X - X.mean(axis=0)) / X.std(axis=0)
    near = np.argmin(((Z[:, None, :] - Z[None, idx, :]) ** 2).sum(axis=2), axis=1)
    assert_allclose(wk, np.bincount(near, weights=w, minlength=25), rtol=1e-12)


def test_from_100_points_the_nlp_solves_a_spread_subset_first():
    res = design(rpv_problem(100), method="nlp")
    stages = [(r["stage"], r["points"]) for r in res.solver_stats["rounds"]]
    assert stages[0] == ("coarse", COARSE_POINTS) and stages[-1] == ("direct", 100)
    assert res.success and res.solver_stats["path"] == "direct"
    ref = design(rpv_problem(100), method="reduced")
    assert res.fun == pytest.approx(ref.fun, rel=1e-9)


def test_a_subset_whose_direct_solve_fails_is_rescued_on_the_subset_not_on_every_point(monkeypatch):
    # a subset solve cut short (as one that wanders from a far start is) gets the proximal rounds
    # on its 25 points, each a fraction of one full-set iteration; the full set is then solved
    # once, from the rounds' gain, and not sent out from the far start
    import mecc_nlp.methods.nlp.session as session

    monkeypatch.setattr(session, "COARSE_MAX_ITER", 2)
    res = design(rpv_problem(100), method="nlp")
    log = [(r["stage"], r["points"], r["status"]) for r in res.solver_stats["rounds"]]
    assert log[0][:2] == ("coarse", COARSE_POINTS) and log[0][2] != "Solve_Succeeded"
    subset = [r for r in log if r[1] == COARSE_POINTS]
    assert {r[0] for r in subset[1:]} == {"coarse rounds"} and subset[-1][2] == "Solve_Succeeded"
    assert [r[:2] for r in log if r[1] == 100] == [("direct", 100)]
    assert res.success and res.solver_stats["path"] == "direct"
    assert res.fun == pytest.approx(design(rpv_problem(100), method="reduced").fun, rel=1e-9)


def test_the_plain_problem_is_solved_to_plain_tol_and_agrees_with_the_reduced_method_as_closely():
    from mecc_nlp.methods.nlp.session import IPOPT_DEFAULTS, PLAIN_TOL

    p = rpv_problem(25)
    opts = {"verbose": False, "ipopt": None}
    assert Session(p, opts).ipopt["tol"] == PLAIN_TOL
    assert Session(p, opts, levels=(None, 0.1)).ipopt["tol"] == IPOPT_DEFAULTS["tol"]  # a barrier
    assert Session(p, opts, blend=1.0).ipopt["tol"] == IPOPT_DEFAULTS["tol"]
    assert Session(p, {"verbose": False, "ipopt": {"tol": 1e-12}}).ipopt["tol"] == 1e-12  # as asked
    res, ref = design(p, method="nlp"), design(p, method="reduced")
    assert res.success and res.fun == pytest.approx(ref.fun, rel=1e-12)
    assert_allclose(res.gain, ref.gain, rtol=0, atol=1e-6 * np.abs(ref.gain).max())


def test_a_direct_solve_that_runs_to_indefinite_s_is_stopped_and_the_rounds_take_over():
    # from the start of the 4-point RPV the direct form runs to indefinite S (the objective goes
    # negative); the divergence check stops it within a few iterations, the rounds then converge
    res = design(rpv_problem(4), method="nlp")
    first = res.solver_stats["rounds"][0]
    assert first["stage"] == "direct" and first["status"] == "Diverging_Iterates" and first["iter"] <= 12
    assert res.success and res.solver_stats["path"] in ("rounds", "factored rounds")
    assert res.fun == pytest.approx(design(rpv_problem(4), method="reduced").fun, rel=1e-9)
    # the exact problem only, as asked: the divergence is the answer's status, labelled
    only = design(rpv_problem(4), method="nlp", options={"prox": 0})
    assert not only.success and only.status == "diverged"


def test_the_strict_divergence_test_reads_the_objective_and_every_point_s_diagonal():
    p = rpv_problem(4)
    s = Session(p, {"verbose": False, "ipopt": None})
    g = s.graph(p.n_points)
    n, nz, N = g.n, g.nz, g.N
    iu, ju = np.triu_indices(n)
    x = np.zeros(g.nx)
    for i in range(N):  # S_i = I + small off-diagonal entries: positive definite
        x[i * nz : i * nz + iu.size] = np.where(iu == ju, 1.0, 0.01)
    fn = g.strict_divergence()

    def stop(x, f=1.0):
        args = {name: np.zeros(fn.size1_in(k)) for k, name in enumerate(fn.name_in())}
        args.update(x=x, f=f)
        return bool(fn(**args)["ret"])

    from mecc_nlp.methods.nlp.graph import INDEFINITE_DIAGONAL

    assert not stop(x)
    assert stop(x, f=-1e-3)  # the objective's test as before
    y = x.copy()
    d2 = 2 * nz + int(np.flatnonzero(iu == ju)[3])  # point 2's fourth diagonal entry
    y[d2] = -0.5 * INDEFINITE_DIAGONAL  # negative, but under the fraction of the point's largest: a dip
    assert not stop(y)
    y[d2] = -1.01  # the point's largest diagonal entry in magnitude, and negative
    assert stop(y)
    assert not g.divergence(x=y, f=1.0, g=0, lam_x=0, lam_g=0, lam_p=0)["ret"]  # the plain test ignores S
    assert s.graph(p.n_points, direct=False).strict_divergence() is s.graph(p.n_points, direct=False).divergence


@pytest.mark.parametrize("feedback", ["v,p", "v,p,phi"])
def test_a_direct_solve_from_the_start_stops_at_the_first_grossly_indefinite_s_where_rounds_follow(feedback):
    # from the start search's gain these RPV rows (N = 25) run to unstable loops: S_i turns indefinite
    # at iteration 9-12, the objective only at 21 or more (the exact problem only, as asked, shows it)
    p = rpv_problem(25, feedback)
    res, ref = design(p, method="nlp"), design(p, method="reduced")
    first = res.solver_stats["rounds"][0]
    assert first["stage"] == "direct" and first["status"] == "Diverging_Iterates" and first["iter"] <= 14
    assert res.success and res.fun == pytest.approx(ref.fun, rel=1e-9)
    only = design(p, method="nlp", options={"prox": 0})  # nothing follows: the objective's test alone
    assert not only.success and only.solver_stats["rounds"][0]["iter"] > first["iter"] + 5


def test_under_auto_the_nlp_hands_over_at_the_first_grossly_indefinite_s():
    p = rpv_problem(25, "v,p")
    res = design(p)  # method="auto": the reduced method continues from the same start
    first = res.solver_stats["nlp_first"]
    assert res.method == "reduced" and first["termination"] == "diverged" and first["iterations"] <= 14
    assert res.success and res.fun == pytest.approx(design(p, method="reduced").fun, rel=1e-12)


def test_a_round_is_solved_as_tightly_as_the_gradient_the_last_round_left_needs():
    from mecc_nlp.methods.nlp.session import PROX_ROUND_TOLS, PROX_STATIONARY, _round_tol

    loose, mid = PROX_ROUND_TOLS
    assert _round_tol(np.inf) == loose  # the first round: nothing known yet
    assert _round_tol(100 * loose) == loose and _round_tol(0.99 * 100 * loose) == mid
    assert _round_tol(100 * mid) == mid and _round_tol(0.99 * 100 * mid) == 0.0  # the full tolerance
    assert _round_tol(10 * PROX_STATIONARY) == 0.0  # near the stop, steps measured to the full tolerance


def test_a_session_solve_returns_the_lyapunov_solutions_and_the_eq14_multipliers():
    p = rpv_problem(25)
    ref = design(p, method="reduced")
    s = Session(p, {"verbose": False, "ipopt": None})
    out = s.solve(ref.gain * 1.01)
    assert out.converged and out.stats["path"] == "direct"
    from mecc_nlp.lq.cost import evaluate

    ev = evaluate(p, out.gain, gradient=True)
    assert_allclose(out.S, ev.S, rtol=1e-7, atol=1e-9 * np.abs(ev.S).max())
    assert_allclose(out.multipliers, ev.L, rtol=1e-6, atol=1e-8 * np.abs(ev.L).max())


def test_points_in_chunks_give_the_same_nlp(monkeypatch):
    import mecc_nlp.methods.nlp.graph as graph

    p = rpv_problem(25)
    whole = Session(p, {"verbose": False, "ipopt": None}).solve(design(p, method="reduced").gain * 1.02)
    monkeypatch.setattr(graph, "MAP_CHUNK", 7)  # 25 points as 7 + 7 + 7 + 4
    monkeypatch.setattr(graph, "_GRAPHS", graph.OrderedDict())
    chunked = Session(p, {"verbose": False, "ipopt": None}).solve(design(p, method="reduced").gain * 1.02)
    assert chunked.converged and whole.converged
    assert chunked.stats["iter_count"] == whole.stats["iter_count"]
    assert_allclose(chunked.gain, whole.gain, rtol=1e-10)
    assert_allclose(chunked.S, whole.S, rtol=1e-9, atol=1e-12 * np.abs(whole.S).max())
