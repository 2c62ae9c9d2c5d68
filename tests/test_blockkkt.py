"""The block KKT solver (mecc_nlp/methods/nlp/blockkkt.c) through MA27's calling sequence, as Ipopt calls
it: solutions and inertia against numpy on block-bordered, dense and singular matrices given as
triplets in either triangle with duplicates; the workspace checks; and the NLP's answers with it
against MUMPS's."""

from __future__ import annotations

import ctypes
import shutil
import sysconfig

import numpy as np
import pytest

from mecc_nlp import design
from mecc_nlp.methods.nlp import kkt
from mecc_nlp.scenarios import rpv_lateral

from .helpers import random_plant_problem, rpv_problem

LIB = kkt.library()
needs_lib = pytest.mark.skipif(LIB is None, reason="the block KKT solver is not built (no C compiler at install)")
MUMPS = {"ipopt": {"linear_solver": "mumps"}}


def test_the_block_solver_is_built_where_a_c_compiler_is():
    compiler = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(compiler) is None:
        pytest.skip(f"no C compiler ({compiler}): the NLP uses MUMPS")
    assert LIB is not None, "setup.py's optional extension failed to build: reinstall (pip install -e .), read its log"


class MA27:
    """The four routines as Ipopt calls them (1-based triplets, Ipopt's workspace sizes)."""

    def __init__(self):
        self.lib = ctypes.CDLL(LIB)

    @staticmethod
    def _p(a):
        return a.ctypes.data_as(ctypes.c_void_p)

    def analyse(self, n, irn, icn):
        I, p = ctypes.c_int, self._p
        nz = len(irn)
        self.icntl, self.cntl = np.zeros(30, np.int32), np.zeros(5)
        self.lib.ma27id(p(self.icntl), p(self.cntl))
        liw = 2 * (2 * nz + 3 * n + 1)
        iw, iw1 = np.zeros(liw, np.int32), np.zeros(2 * n, np.int32)
        self.ikeep, self.nsteps, info = np.zeros(3 * n, np.int32), I(0), np.zeros(20, np.int32)
        ops = ctypes.c_double(0.0)
        self.n, self.irn, self.icn = n, irn, icn
        self.lib.ma27ad(ctypes.byref(I(n)), ctypes.byref(I(nz)), p(irn), p(icn), p(iw), ctypes.byref(I(liw)),
                        p(self.ikeep), p(iw1), ctypes.byref(self.nsteps), ctypes.byref(I(0)), p(self.icntl),
                        p(self.cntl), p(info), ctypes.byref(ops))  # fmt: skip
        return info

    def factor(self, vals, la=None, liw=None, info_a=None):
        I, p = ctypes.c_int, self._p
        nz, n = len(vals), self.n
        la = max(nz, int(info_a[4])) if la is None else la
        liw = int(info_a[5]) if liw is None else liw
        self.A = np.zeros(la)
        self.A[:nz] = vals
        self.iw, self.la, self.liw = np.zeros(liw, np.int32), la, liw
        self.maxfrt, info = I(0), np.zeros(20, np.int32)
        self.lib.ma27bd(ctypes.byref(I(n)), ctypes.byref(I(nz)), p(self.irn), p(self.icn), p(self.A),
                        ctypes.byref(I(la)), p(self.iw), ctypes.byref(I(liw)), p(self.ikeep),
                        ctypes.byref(self.nsteps), ctypes.byref(self.maxfrt), p(np.zeros(2 * n, np.int32)),
                        p(self.icntl), p(self.cntl), p(info))  # fmt: skip
        return info

    def solve(self, rhs):
        I, p = ctypes.c_int, self._p
        x = np.array(rhs, dtype=float)
        W, iw1 = np.zeros(max(self.maxfrt.value, 1)), np.zeros(max(self.nsteps.value, 1), np.int32)
        self.lib.ma27cd(ctypes.byref(I(self.n)), p(self.A), ctypes.byref(I(self.la)), p(self.iw),
                        ctypes.byref(I(self.liw)), p(W), ctypes.byref(self.maxfrt), p(x), p(iw1),
                        ctypes.byref(self.nsteps), p(self.icntl), p(self.cntl))  # fmt: skip
        return x


def triplets(K, rng, duplicates=True):
    """The matrix's nonzeros as MA27 takes them: either triangle at random, some split into two entries."""
    i, j = np.nonzero(np.tril(K) != 0)
    v = K[i, j].copy()
    flip = rng.random(len(i)) < 0.5
    irn, icn = np.where(flip, j, i), np.where(flip, i, j)
    if duplicates:
        k = rng.random(len(i)) < 0.2
        part = rng.standard_normal(k.sum())
        v[k] -= part
        irn, icn, v = np.concatenate([irn, icn[k]]), np.concatenate([icn, irn[k]]), np.concatenate([v, part])
    return (irn + 1).astype(np.int32), (icn + 1).astype(np.int32), v


def kkt_like(rng, N, m, s):
    """N KKT blocks [[H, J^T], [J, 0]] (J square, H zero or not) bordered by s shared variables, permuted."""
    q = m // 2
    n = N * m + s
    K = np.zeros((n, n))
    for b in range(N):
        J = rng.standard_normal((q, q))
        H = rng.standard_normal((q, q)) * (rng.random() < 0.5)
        blk = np.block([[H + H.T, J.T], [J, np.zeros((q, q))]])
        K[b * m : (b + 1) * m, b * m : (b + 1) * m] = blk
        E = rng.standard_normal((m, s)) * (rng.random((m, s)) < 0.7)
        K[b * m : (b + 1) * m, N * m :] = E
        K[N * m :, b * m : (b + 1) * m] = E.T
    Z = rng.standard_normal((s, s))
    K[N * m :, N * m :] = Z + Z.T
    perm = rng.permutation(n)
    return K[np.ix_(perm, perm)]


def _check(K, rng, duplicates=True):
    solver = MA27()
    irn, icn, v = triplets(K, rng, duplicates)
    info = solver.analyse(K.shape[0], irn, icn)
    assert info[0] == 0
    info = solver.factor(v, info_a=info)
    assert info[0] == 0
    ev = np.linalg.eigvalsh(K)
    assert info[14] == (ev < 0).sum()  # INFO(15): the negative eigenvalues
    b = rng.standard_normal(K.shape[0])
    x = solver.solve(b)
    scale = np.abs(K).sum(axis=0).max() * np.abs(x).max() + np.abs(b).max()
    assert np.abs(K @ x - b).max() <= 1e-11 * scale
    return solver


@needs_lib
@pytest.mark.parametrize("seed", range(6))
def test_block_bordered_systems_are_solved_with_their_inertia(seed):
    rng = np.random.default_rng(seed)
    for _ in range(15):
        N, m, s = int(rng.integers(1, 40)), 2 * int(rng.integers(1, 16)), int(rng.integers(0, 12))
        _check(kkt_like(rng, N, m, s), rng)


@needs_lib
def test_the_separator_is_the_shared_variables():
    # 40 blocks of 20 coupled through 6 shared variables: those 6 and no block variable are the separator
    rng = np.random.default_rng(7)
    solver = _check(kkt_like(rng, 40, 20, 6), rng)
    assert solver.ikeep[2 * solver.n] == 6
    assert solver.nsteps.value == 40


@needs_lib
def test_dense_and_tiny_systems():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 20, 60):
        K = rng.standard_normal((n, n))
        _check(K + K.T, rng, duplicates=n > 1)
    _check(np.array([[0.0, 1.0], [1.0, 0.0]]), rng, duplicates=False)  # a 2x2 pivot


@needs_lib
def test_a_singular_system_is_reported_with_its_rank():
    rng = np.random.default_rng(4)
    K = kkt_like(rng, 5, 6, 3)
    K[:, 2] = K[2, :] = 0.0
    K[2, 2] = 0.0
    solver = MA27()
    irn, icn, v = triplets(K, rng)
    # the empty row keeps a (zero) diagonal entry in the pattern, as Ipopt's patterns do
    irn, icn, v = np.r_[irn, 3].astype(np.int32), np.r_[icn, 3].astype(np.int32), np.r_[v, 0.0]
    info = solver.factor(v, info_a=solver.analyse(K.shape[0], irn, icn))
    assert info[0] == 3  # IFLAG = 3: singular
    # INFO(2): the rank of the factors, n less the exactly zero pivots (as MA27: a pivot zero only up to
    # rounding is kept, and Ipopt's residual test judges the solve); never above the true rank
    assert K.shape[0] - 2 <= info[1] <= np.linalg.matrix_rank(K) < K.shape[0]


@needs_lib
def test_too_small_workspaces_are_reported_as_ma27_does():
    rng = np.random.default_rng(5)
    K = kkt_like(rng, 4, 6, 2)
    irn, icn, v = triplets(K, rng)
    solver = MA27()
    info_a = solver.analyse(K.shape[0], irn, icn)
    info = solver.factor(v, la=int(info_a[4]) - 1, info_a=info_a)
    assert info[0] == -4 and info[1] == info_a[4]  # IFLAG = -4: LA too small, INFO(2) the size needed
    info = solver.factor(v, liw=int(info_a[5]) - 1, info_a=info_a)
    assert info[0] == -3 and info[1] == info_a[5]  # IFLAG = -3: LIW too small


def test_the_caller_choice_of_linear_solver_is_kept():
    base = {"linear_solver": "mumps", "mumps_scaling": 0, "tol": 1e-8}
    assert kkt.linear_solver_options(dict(base), {"linear_solver": "mumps"}, 30) == base
    assert kkt.linear_solver_options(dict(base), {"hsllib": "libhsl.so"}, 30) == base
    # blocks too large to factor densely: MUMPS, which uses the sparsity inside them
    assert kkt.linear_solver_options(dict(base), {}, kkt.BLOCK_MAX_ORDER + 1) == base
    out = kkt.linear_solver_options(dict(base), {}, 30)
    if LIB is None:
        assert out == base
    else:
        assert out["linear_solver"] == "ma27" and out["hsllib"] == LIB and "mumps_scaling" not in out
        assert kkt.solver_name(out) == "block KKT" and kkt.solver_name(base) == "mumps"


@needs_lib
@pytest.mark.parametrize(
    "kw",
    [
        dict(points=25),
        dict(points=100),
        dict(points=25, feedback="v,p,phi"),
    ],
    ids=["full-25", "full-100", "vpphi-25"],
)
def test_the_nlp_with_the_block_solver_equals_mumps(kw):
    p = rpv_lateral.problem(**kw)
    a, b = design(p, method="nlp"), design(p, method="nlp", options=MUMPS)
    assert a.success and b.success
    assert a.solver_stats["linear_solver"] == "block KKT" and b.solver_stats["linear_solver"] == "mumps"
    assert abs(a.cost - b.cost) <= 1e-12 * b.cost
    assert np.abs(a.gain - b.gain).max() <= 1e-9 * np.abs(b.gain).max()
    assert a.nit == b.nit  # the same iterates: the same iteration count


@needs_lib
def test_the_constrained_and_max_forms_with_the_block_solver_equal_mumps():
    from dataclasses import replace

    from mecc_nlp import Constraints, DesignSpec, Objective
    from mecc_nlp.methods.nlp import NLPSettings

    p = rpv_lateral.problem(points=9)
    for spec in (DesignSpec(constraints=Constraints(min_damping=0.1)), DesignSpec(objective=Objective("max"))):
        a = design(p, spec, method="nlp")
        b = design(p, replace(spec, settings=NLPSettings(ipopt=MUMPS["ipopt"])), method="nlp")
        assert a.success and b.success, (a.message, b.message)
        assert abs(a.cost - b.cost) <= 1e-7 * b.cost


@needs_lib
def test_a_call_the_block_solver_fails_is_made_again_with_mumps(monkeypatch):
    from mecc_nlp.methods.nlp.session import Session

    real = Session._ipopt

    def failing(self, g, opts, it, params, strict):  # the block solver's calls fail as a refused analysis does
        new, stats = real(self, g, opts, it, params, strict)
        if opts.get("hsllib") == LIB:
            stats = dict(stats, return_status="Error_In_Step_Computation")
        return new, stats

    monkeypatch.setattr(Session, "_ipopt", failing)
    p = rpv_lateral.problem(points=25)
    res = design(p, method="nlp")
    ref = design(p, method="nlp", options=MUMPS)
    assert res.success and abs(res.cost - ref.cost) <= 1e-12 * ref.cost
    calls = res.solver_stats["rounds"]
    assert calls and all("MUMPS" in r["fallback"] for r in calls)
    assert f"MUMPS in {len(calls)} of {len(calls)} Ipopt calls" in res.message


@needs_lib
def test_degenerate_sizes_are_refused_as_ma27_refuses_them():
    solver = MA27()
    info = solver.analyse(0, np.zeros(0, np.int32), np.zeros(0, np.int32))
    assert info[0] == -1  # N < 1
    info = solver.analyse(3, np.array([1, 2, 9], np.int32), np.array([1, 2, 3], np.int32))
    assert info[0] == 1  # an index out of range


def test_without_the_library_the_nlp_uses_mumps(monkeypatch):

    monkeypatch.setattr(kkt, "library", lambda: None)
    res = design(rpv_problem(points=4), method="nlp")
    assert res.success and res.solver_stats["linear_solver"] == "mumps"
    assert res.message.endswith("(linear solver: mumps)")


@needs_lib
def test_blocks_too_large_to_factor_densely_are_left_to_mumps():

    small, large = random_plant_problem(5), random_plant_problem(16)  # blocks of order 30 and 272
    assert design(small, method="nlp").solver_stats["linear_solver"] == "block KKT"
    res = design(large, method="nlp")
    assert res.success and res.solver_stats["linear_solver"] == "mumps"
