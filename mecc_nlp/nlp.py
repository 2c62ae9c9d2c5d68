"""The full-space NLP: gains and Lyapunov matrices together, solved by Ipopt.

In the scaled coordinates of :mod:`mecc_nlp.scaling`, with ``Ac_i = A_i -
B_i C H_i - sigma I`` (``sigma = 0`` except in the start-up homotopy of
:mod:`mecc_nlp.start`), the problem is

    minimise    (1 / J_ref) sum_i p_i Tr(S_i X0)
    over        c (the free entries of C) and L_1 ... L_N (lower triangular)
    subject to  upper triangle of [S_i Ac_i + Ac_i^T S_i + Q + H_i^T C^T R C H_i] = 0,
                S_i = L_i L_i^T,   diag(L_i) >= 0,          i = 1 ... N.

Why this form:

- C is built from its free entries only, so structural zeros are exactly zero.
- ``S_i = L_i L_i^T`` with a non-negative diagonal keeps every S_i positive
  semidefinite, and Ipopt's interior-point iterates keep the diagonal strictly
  positive, so S_i is positive definite. A positive definite solution of the
  Lyapunov equation with ``Q + H^T C^T R C H >= 0`` (and (A, Q^1/2)
  detectable) certifies that ``Ac_i`` is stable, so the optimum is a
  stabilizing gain. Without it Ipopt runs to indefinite S_i of unstable loops
  and the cost to minus infinity.
- The Lyapunov residual is symmetric, so only its upper triangle is imposed:
  n(n+1)/2 equations for the n(n+1)/2 entries of L_i.
- One per-point residual function is built once and mapped over the points;
  the plant data enter as NLP parameters, so the graph, and the time to build
  it, do not grow with N, and the same solver is reused across homotopy stages.
- ``J_ref`` is the cost at the start, so the objective is about 1.
- Ipopt starts from the exact multipliers of the start (eq. 14), and the exact
  problem is preceded by proximal rounds that add ``rho/2 ||c - c_ref||^2``
  (see :data:`PROX_MAX_ROUNDS`); the last solve has ``rho = 0``.

Multipliers. CasADi's Lagrangian is ``f + lam_g^T g``. Stationarity in S_i
gives ``Ac_i Lam_i + Lam_i Ac_i^T + p_i X0 = 0`` for the symmetric matrix
``Lam_i`` with diagonal ``lam_jj`` and off-diagonal ``lam_jk / 2`` (the upper
triangle counts each off-diagonal pair once). So, unscaled,
``J_ref Tx Lam_i Tx = p_i L_i`` with L_i of eq. (14): :attr:`Result.multipliers`
holds ``J_ref Tx Lam_i Tx / p_i``, which should equal L_i.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import cholesky, solve_continuous_lyapunov, solve_discrete_lyapunov

from .analysis import Spec, damping_ratios
from .cost import evaluate, gradient_factor, solve_L, solve_S, spectral_abscissa
from .errors import OptionError, check_options
from .limits import check_nlp_memory
from .problem import Problem, gain_weight, loop_weight
from .result import Result, build_result, ipopt_status
from .scaling import Scaling
from .start import NoStabilizingStart, no_start_result, obtain_start

#: Ipopt options used unless the user overrides them (``options={"ipopt": {...}}``).
IPOPT_DEFAULTS: dict[str, Any] = {
    "tol": 1e-10,
    "acceptable_tol": 1e-8,
    "acceptable_iter": 1000,  # effectively off: "acceptable" would be reported as inaccurate
    "max_iter": 3000,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
    "linear_solver": "mumps",
    "warm_start_init_point": "yes",  # use the exact start multipliers (see _Session.start_point)
}

#: Options of :func:`solve_nlp`.
DEFAULTS: dict[str, Any] = {
    "ipopt": None,  # dict laid over IPOPT_DEFAULTS
    "verbose": False,  # print Ipopt's iteration log
    "stage_tol": 1e-5,  # Ipopt tol in the start-up homotopy stages
    "prox": 1.0,  # first proximal weight (0: solve the exact problem directly)
    "starts": 1,  # solves from the start and from starts - 1 seeded perturbations of it; the best is kept
    "objective": None,  # "mean" (default, the expected cost), "max" (worst point cost), "blend"
    "blend": None,  # lambda of the blend: (1 - lambda) mean + lambda max
    "decay": None,  # constraint: every closed-loop eigenvalue at every design point has Re <= -decay
    "min_damping": None,  # constraint: every oscillatory mode at every design point has damping >= this
    "grid": None,  # post-check grid, points per envelope coordinate (default 101)
    "spec": None,  # post-check specification, a mecc_nlp.analysis.Spec (default: stable everywhere)
    "max_memory_mb": None,  # refuse up front above this estimate (default: the memory available)
}

#: Proximal rounds. The expected cost is very flat along some gain directions
#: (on the RPV the normalised reduced Hessian has eigenvalues from 2e-4 to 0.3),
#: so a Newton step of the exact problem from a start far from the optimum
#: is long, leaves the region where the bilinear constraints are well
#: linearised and Ipopt wanders among infeasible, destabilizing gains. Each
#: round therefore adds ``rho/2 ||c - c_ref||^2`` (scaled gains, c_ref the
#: round's start) and solves that well-conditioned problem; a round that
#: succeeds and stabilizes is accepted and rho divided by 10, one that fails is
#: retried from the same gain with rho times 10 (a Levenberg-Marquardt-like
#: control of the step). Since ``grad J = -rho (c - c_ref)`` at a round's
#: solution, the rounds stop once ``rho ||c - c_ref||`` is small, and the
#: exact problem is solved from there in a few Newton steps.
PROX_MAX_ROUNDS = 30
PROX_ROUND_MAX_ITER = 50
PROX_MAX = 1e4
PROX_STATIONARY = 1e-6

#: Decay and damping constraints are certified at every design point by a second
#: Lyapunov matrix P_i = M_i M_i^T (diag(M_i) >= 0) with T_i^T P_i + P_i T_i + I = 0,
#: T_i = Ac_i + alpha I (decay) or the real form of e^{-j phi} Ac_i with sin(phi) =
#: zeta (damping: the eigenvalues in the sector of damping >= zeta). Such a P_i
#: exists exactly when T_i is Hurwitz, and grows like 1/(2 distance) as an
#: eigenvalue nears the region's boundary; bounding Tr(P_i) keeps the certificate
#: finite at an optimum on the boundary, at the price of a margin of about
#: 1 / (2 CERT_TRACE_MAX) (scaled units) inside it.
CERT_TRACE_MAX = 1e4


def _lower_product(l, k: int):
    """L L^T for the lower-triangular k x k matrix L with entries l (row-major lower triangle)."""
    L = ca.SX.zeros(k, k)
    for q, (i, j) in enumerate(zip(*np.tril_indices(k))):
        L[int(i), int(j)] = l[q]
    return ca.mtimes(L, L.T)


def _upper(M):
    return ca.vertcat(*[M[int(i), int(j)] for i, j in zip(*np.triu_indices(M.shape[0]))])


class _NLP:
    """The CasADi NLP for one problem structure (sizes, mask, N, region constraints)."""

    def __init__(
        self,
        n: int,
        m: int,
        mp: int,
        mask: np.ndarray,
        N: int,
        ipopt: dict,
        region=(False, False),
        epigraph=False,
        cross=False,
        dt=None,
    ):
        self.n, self.m, self.mp, self.N, self.mask = n, m, mp, N, mask
        self.dt = dt  # discrete time: the Stein equation, the shift a factor exp(-sigma dt)
        self.cross = bool(cross)  # a state-input cross weight (its n x m entries follow X0 in qrx)
        self.decay, self.damping = bool(region[0]), bool(region[1])
        self.epigraph = bool(epigraph)
        nf = int(mask.sum())
        nt = n * (n + 1) // 2
        self.nf, self.nt = nf, nt
        il, jl = np.tril_indices(n)
        iu, ju = np.triu_indices(n)
        self.il, self.jl, self.iu, self.ju = il, jl, iu, ju
        # certificate blocks: (size of the Lyapunov matrix) for decay (n) and damping (2n)
        self.certs = ([n] if self.decay else []) + ([2 * n] if self.damping else [])
        self.block = nt + sum(k * (k + 1) // 2 for k in self.certs)  # variables per point

        # ---- per-point residual, built once (SX: cheap, sparse derivatives)
        c = ca.SX.sym("c", nf)
        l = ca.SX.sym("l", self.block)
        a = ca.SX.sym("a", n * n)
        b = ca.SX.sym("b", n * m)
        h = ca.SX.sym("h", mp * n)
        nq = n * n + m * m + n * n + (n * m if self.cross else 0)
        qrx = ca.SX.sym("qrx", nq)  # Q, R, X0 (and N), scaled, column-major
        sigma = ca.SX.sym("sigma")
        lev = ca.SX.sym("levels", 2)  # decay rate alpha, damping ratio zeta
        Cm = ca.SX.zeros(m, mp)
        for k, (i, j) in enumerate(np.argwhere(mask)):
            Cm[int(i), int(j)] = c[k]
        A = ca.reshape(a, n, n)
        B = ca.reshape(b, n, m)
        H = ca.reshape(h, mp, n)
        Q = ca.reshape(qrx[: n * n], n, n)
        R = ca.reshape(qrx[n * n : n * n + m * m], m, m)
        X0 = ca.reshape(qrx[n * n + m * m : 2 * n * n + m * m], n, n)
        S = _lower_product(l[:nt], n)
        CH = ca.mtimes(Cm, H)
        if dt is None:
            Ac = A - ca.mtimes([B, Cm, H]) - sigma * ca.SX.eye(n)
            Res = ca.mtimes(S, Ac) + ca.mtimes(Ac.T, S) + Q + ca.mtimes([CH.T, R, CH])
        else:  # Stein: Ac' S Ac - S + M, Ac the shifted one-step map
            Ac = (A - ca.mtimes([B, Cm, H])) * ca.exp(-sigma * dt)
            Res = ca.mtimes([Ac.T, S, Ac]) - S + Q + ca.mtimes([CH.T, R, CH])
        if self.cross:  # - N C H - H^T C^T N^T
            NCH = ca.mtimes(ca.reshape(qrx[2 * n * n + m * m :], n, m), CH)
            Res = Res - NCH - NCH.T
        res = [_upper(Res)]
        traces = []
        k0 = nt
        for size in self.certs:
            kt = size * (size + 1) // 2
            P = _lower_product(l[k0 : k0 + kt], size)
            k0 += kt
            if size == n and dt is not None:  # decay, discrete: exp(alpha dt) Ac inside the unit circle
                T = Ac * ca.exp(lev[0] * dt)
                res.append(_upper(ca.mtimes([T.T, P, T]) - P + ca.SX.eye(size)))
                traces.append(ca.trace(P))
                continue
            if size == n:  # decay: every eigenvalue of Ac + alpha I in the open left half-plane
                T = Ac + lev[0] * ca.SX.eye(n)
            else:  # damping: e^{-j phi} Ac Hurwitz, sin(phi) = zeta (real 2n x 2n form)
                cz, sz = ca.sqrt(1 - lev[1] ** 2), lev[1]
                T = ca.vertcat(ca.horzcat(cz * Ac, sz * Ac), ca.horzcat(-sz * Ac, cz * Ac))
            res.append(_upper(ca.mtimes(T.T, P) + ca.mtimes(P, T) + ca.SX.eye(size)))
            traces.append(ca.trace(P))
        tr = ca.sum1(ca.sum2(S * X0))
        point = ca.Function("point", [c, l, a, b, h, qrx, sigma, lev], [ca.vertcat(*res, *traces), tr])
        mapped = point.map(N, "serial")
        self.ng_point = nt + sum(k * (k + 1) // 2 for k in self.certs) + len(self.certs)

        # ---- the NLP: x = [c; (c_1, block_1); ...; (c_N, block_N)], parameters = data.
        # Each point has its own copy c_i of the free gains, tied to c by the linear
        # constraints c_i - c = 0. The problem is the same, but the Hessian of the
        # Lagrangian is block diagonal (no dense rows and columns for c), and CasADi
        # builds it in time linear in N: 0.68 s instead of 10.4 s at N = 1,000.
        xc = ca.MX.sym("c", nf)
        xb = ca.MX.sym("b", nf + self.block, N)
        xci, xl = xb[:nf, :], xb[nf:, :]
        pa = ca.MX.sym("A", n * n, N)
        pb = ca.MX.sym("B", n * m, N)
        ph = ca.MX.sym("H", mp * n, N)
        pq = ca.MX.sym("QRX", nq)
        pw = ca.MX.sym("w", N)
        ps = ca.MX.sym("sigma")
        pj = ca.MX.sym("J_ref")
        pr = ca.MX.sym("rho")
        pc = ca.MX.sym("c_ref", nf)
        pl = ca.MX.sym("levels", 2)
        g_all, tr_all = mapped(xci, xl, pa, pb, ph, pq, ps, pl)
        pe = ca.MX.sym("blend")
        mean = ca.mtimes(tr_all, pw) / pj
        x = ca.vertcat(xc, ca.vec(xb))
        g = ca.vertcat(ca.vec(g_all), ca.vec(xci - ca.repmat(xc, 1, N)))
        if self.epigraph:  # (1 - lambda) mean + lambda t, with every point cost / J_ref <= t
            xt = ca.MX.sym("t")
            x = ca.vertcat(x, xt)
            g = ca.vertcat(g, tr_all.T / pj - xt)
            mean = (1 - pe) * mean + pe * xt
        f = mean + 0.5 * pr * ca.sumsqr(xc - pc)
        p = ca.vertcat(ca.vec(pa), ca.vec(pb), ca.vec(ph), pq, pw, ps, pj, pr, pc, pl, pe)
        self.expr = {"x": x, "p": p, "f": f, "g": g}
        self._solvers: dict = {}
        self.solver = self.solver_for(ipopt)
        lbx = np.full((nf + self.block, N), -np.inf)
        k0 = nf
        for size in [n] + self.certs:  # diagonals of every Cholesky factor >= 0
            li, lj = np.tril_indices(size)
            lbx[k0 + np.flatnonzero(li == lj), :] = 0.0
            k0 += size * (size + 1) // 2
        self.lbx = np.concatenate(
            [np.full(nf, -np.inf), lbx.reshape(-1, order="F")] + ([[-np.inf]] if epigraph else [])
        )
        ubg = np.zeros((self.ng_point, N))
        ubg[self.ng_point - len(self.certs) :, :] = CERT_TRACE_MAX
        lbg = np.zeros((self.ng_point, N))
        lbg[self.ng_point - len(self.certs) :, :] = -np.inf
        self.lbg = np.concatenate([lbg.reshape(-1, order="F"), np.zeros(nf * N)])
        self.ubg = np.concatenate([ubg.reshape(-1, order="F"), np.zeros(nf * N)])
        if epigraph:
            self.lbg = np.concatenate([self.lbg, np.full(N, -np.inf)])
            self.ubg = np.concatenate([self.ubg, np.zeros(N)])

    def solver_for(self, ipopt: dict):
        """Ipopt on this NLP with the given options (cached: the graph is shared)."""
        key = tuple(sorted((k, repr(v)) for k, v in ipopt.items()))
        if key not in self._solvers:
            self._solvers[key] = ca.nlpsol(
                "mecc", "ipopt", self.expr, {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
            )
        return self._solvers[key]

    def params(
        self, As, Bs, Hs, Qs, Rs, X0s, w, sigma, J_ref, rho=0.0, c_ref=None, levels=(0.0, 0.0), blend=0.0, Ns=None
    ) -> np.ndarray:
        def cols(M):  # N x r x c -> (r*c) x N, each column a column-major vec
            return M.transpose(0, 2, 1).reshape(M.shape[0], -1).T

        qrx = np.concatenate([Qs.reshape(-1, order="F"), Rs.reshape(-1, order="F"), X0s.reshape(-1, order="F")])
        if self.cross:
            qrx = np.concatenate([qrx, Ns.reshape(-1, order="F")])
        return np.concatenate(
            [
                cols(As).reshape(-1, order="F"),
                cols(Bs).reshape(-1, order="F"),
                cols(Hs).reshape(-1, order="F"),
                qrx,
                w,
                [sigma, J_ref, rho],
                np.zeros(self.nf) if c_ref is None else c_ref,
                [levels[0], levels[1]],
                [blend],
            ]
        )

    def x0(self, cs: np.ndarray, Ls: np.ndarray, certs: list[np.ndarray] = (), t0: float = 1.0) -> np.ndarray:
        """The start vector from gains and Cholesky factors (the S_i's, then each certificate's)."""
        blocks = [np.broadcast_to(cs, (self.N, self.nf)), Ls[:, self.il, self.jl]]
        for M in certs:
            li, lj = np.tril_indices(M.shape[1])
            blocks.append(M[:, li, lj])
        x = [cs, np.concatenate(blocks, axis=1).T.reshape(-1, order="F")]
        return np.concatenate(x + ([[t0]] if self.epigraph else []))

    def unpack(self, x: np.ndarray):
        x = np.asarray(x).reshape(-1)
        cs = x[: self.nf]
        b = x[self.nf : self.nf + (self.nf + self.block) * self.N].reshape(self.nf + self.block, self.N, order="F")
        l = b[self.nf : self.nf + self.nt]
        Ls = np.zeros((self.N, self.n, self.n))
        Ls[:, self.il, self.jl] = l.T
        return cs, Ls

    def lam_g(self, Lam: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """Constraint multipliers: of eq. (7) from symmetric matrices (upper triangles, off-diagonals
        doubled), zero for the certificates, and ``mu`` (N x nf) for the copies ``c_i - c = 0``."""
        lam = np.zeros((self.N, self.ng_point))
        lam[:, : self.nt] = Lam[:, self.iu, self.ju] * np.where(self.iu == self.ju, 1.0, 2.0)
        out = np.concatenate([lam.T.reshape(-1, order="F"), np.asarray(mu).T.reshape(-1, order="F")])
        return np.concatenate([out, np.zeros(self.N)]) if self.epigraph else out

    def multipliers(self, lam_g: np.ndarray) -> np.ndarray:
        lam = np.asarray(lam_g).reshape(-1)[: self.ng_point * self.N]
        lam = lam.reshape(self.ng_point, self.N, order="F")[: self.nt]
        Lam = np.zeros((self.N, self.n, self.n))
        Lam[:, self.iu, self.ju] = lam.T
        off = self.iu != self.ju
        Lam[:, self.ju[off], self.iu[off]] = lam.T[:, off]
        Lam[:, self.iu[off], self.ju[off]] *= 0.5
        Lam[:, self.ju[off], self.iu[off]] *= 0.5
        return Lam


class _Session:
    """A problem in scaled coordinates with its NLP, solvable at several shifts and starts."""

    def __init__(self, problem: Problem, opts: dict, levels=(None, None), blend: float | None = None):
        self.problem = problem
        self.levels = levels  # (decay rate alpha, damping ratio zeta); None: not constrained
        self.blend = blend  # weight of the worst point cost (epigraph); None: the plain mean
        self.sc = Scaling.for_problem(problem)
        self.As, self.Bs, self.Hs = self.sc.plants(problem)
        self.Qs, self.Rs, self.X0s = self.sc.weights(problem)
        self.Ns = self.sc.cross(problem)
        ip = dict(IPOPT_DEFAULTS)
        if opts["verbose"]:
            ip.update({"print_level": 5, "sb": "no"})
        ip.update(opts["ipopt"] or {})
        self.ipopt = ip
        self.nlp = _NLP(
            problem.n_states,
            problem.n_inputs,
            problem.n_outputs,
            problem.mask,
            problem.n_points,
            ip,
            region=(levels[0] is not None, levels[1] is not None),
            epigraph=blend is not None,
            cross=self.Ns is not None,
            dt=problem.dt,
        )

    def start_point(self, C0: np.ndarray, sigma: float):
        """Scaled free gains, Cholesky factors of the S_i and the multipliers at the gain C0.

        The multipliers are exact at a feasible start: ``Lam_i = p_i Ls_i / J_ref``
        with Ls_i the scaled solution of eq. (14) (see the module docstring).
        Starting Ipopt from them, rather than from its least-squares estimate,
        makes the first Newton steps those of the reduced problem in C; from
        poor multipliers the Hessian is badly indefinite and Ipopt wanders far
        into infeasible gains (seen on the RPV at N = 100).
        """
        Cs = self.sc.gain_to_scaled(C0)
        n = self.problem.n_states
        disc = self.problem.discrete
        Ac = self.problem.shift_loop(self.As - self.Bs @ Cs @ self.Hs, sigma)
        Ls = np.empty_like(Ac)
        Lam = np.empty_like(Ac)
        for i in range(Ac.shape[0]):
            Lam[i] = solve_L(Ac[i], self.X0s, disc)
            M = loop_weight(self.Qs, self.Rs, self.Ns, Cs @ self.Hs[i])
            S = solve_S(Ac[i], M, disc)
            try:
                Ls[i] = cholesky(S, lower=True)
            except np.linalg.LinAlgError:  # semidefinite S (Q singular): nudge it
                lam = np.linalg.eigvalsh(S)
                Ls[i] = cholesky(S + (1e-8 * max(lam[-1], 1.0) - min(lam[0], 0.0)) * np.eye(n), lower=True)
        return Cs[self.problem.mask], Ls, Lam

    def certificate_start(self, C0: np.ndarray, sigma: float) -> list[np.ndarray]:
        """Cholesky factors of the decay/damping certificates at C0 (N x k x k each).

        Where C0 violates a constraint at a point, the certificate of the nearest
        Hurwitz matrix (T shifted left just past its abscissa) is used: Ipopt then
        starts infeasible there and restores feasibility itself.
        """
        alpha, zeta = self.levels
        Cs = self.sc.gain_to_scaled(C0)
        n = self.problem.n_states
        disc = self.problem.discrete
        Ac = self.problem.shift_loop(self.As - self.Bs @ Cs @ self.Hs, sigma)
        out = []
        for kind in ("decay", "damping"):
            if kind == "decay" and alpha is None or kind == "damping" and zeta is None:
                continue
            if kind == "decay" and disc:
                T = Ac * np.exp(alpha * self.problem.dt)
            elif kind == "decay":
                T = Ac + alpha * np.eye(n)
            else:
                cz, sz = np.sqrt(1 - zeta**2), zeta
                T = np.block([[cz * Ac, sz * Ac], [-sz * Ac, cz * Ac]])
            k = T.shape[1]
            M = np.empty_like(T)
            for i in range(T.shape[0]):
                if disc:  # the Stein certificate; a T outside the circle is pulled just inside
                    r = np.abs(np.linalg.eigvals(T[i])).max()  # (by exp(-0.01 dt), the continuous margin)
                    Ti = T[i] * (np.exp(-0.01 * self.problem.dt) / r) if r >= 1 else T[i]
                    P = solve_discrete_lyapunov(Ti.T, np.eye(k))
                else:
                    a = np.linalg.eigvals(T[i]).real.max()
                    Ti = T[i] - (max(a, 0.0) + (0.01 if a >= 0 else 0.0)) * np.eye(k)
                    P = solve_continuous_lyapunov(Ti.T, -np.eye(k))
                P = 0.5 * (P + P.T)
                if np.trace(P) > 0.5 * CERT_TRACE_MAX:
                    P *= 0.5 * CERT_TRACE_MAX / np.trace(P)
                M[i] = cholesky(P, lower=True)
            out.append(M)
        return out

    def _round(self, solver, C0: np.ndarray, sigma: float, rho: float, c_ref: np.ndarray | None):
        p = self.problem
        at_start = evaluate(p, C0, shift=sigma)
        J_ref = at_start.cost
        cs0, Ls0, Lam0 = self.start_point(C0, sigma)
        Lam = Lam0 * (p.weights / J_ref)[:, None, None]
        # the copies' multipliers make the Lagrangian stationary in each c_i: minus the
        # gradient of Tr(Lam_i Res_i) in C, eq. (13)'s form with Lam_i for L_i
        Cs = self.sc.gain_to_scaled(C0)
        Ac = p.shift_loop(self.As - self.Bs @ Cs @ self.Hs, sigma)
        E = gain_weight(self.Rs, self.Ns, Cs @ self.Hs)
        F = gradient_factor(E, self.Bs, Ls0 @ np.swapaxes(Ls0, 1, 2), Ac, p.dt, sigma)
        G = 2.0 * F @ Lam @ np.swapaxes(self.Hs, 1, 2)
        lam_g0 = self.nlp.lam_g(Lam, -G[:, p.mask])
        params = self.nlp.params(
            self.As,
            self.Bs,
            self.Hs,
            self.Qs,
            self.Rs,
            self.X0s,
            p.weights,
            sigma,
            J_ref,
            rho,
            cs0 if c_ref is None else c_ref,
            tuple(0.0 if v is None else float(v) for v in self.levels),
            0.0 if self.blend is None else self.blend,
            self.Ns,
        )
        t0 = 1.01 * at_start.per_point.max() / J_ref
        x0 = self.nlp.x0(cs0, Ls0, self.certificate_start(C0, sigma), t0)
        nlp = self.nlp
        sol = solver(x0=x0, lam_g0=lam_g0, p=params, lbx=nlp.lbx, lbg=nlp.lbg, ubg=nlp.ubg)
        stats = solver.stats()
        cs, Ls = self.nlp.unpack(sol["x"].full())
        Cs = np.zeros(p.mask.shape)
        Cs[p.mask] = cs
        return self.sc.gain_from_scaled(Cs), Ls, sol, stats, J_ref

    def solve(self, C0: np.ndarray, sigma: float = 0.0, ipopt: dict | None = None, prox_start: float = 1.0):
        """Solve from the stabilizing gain C0.

        Proximal rounds come first (see :data:`PROX_MAX_ROUNDS`), then the exact problem
        from the last accepted gain.
        """
        p = self.problem
        opts = dict(self.ipopt)
        opts.update(ipopt or {})
        solver = self.nlp.solver_for(opts)  # the same graph, maybe other options
        # a round that needs many iterations is taking too long a step: cut it short
        prox_solver = self.nlp.solver_for(dict(opts, max_iter=min(int(opts["max_iter"]), PROX_ROUND_MAX_ITER)))
        t = time.perf_counter()
        C = C0
        iters = 0
        rounds = []
        accepted = 0
        rho = prox_start
        while rho and len(rounds) < PROX_MAX_ROUNDS:
            C_new, _, _, st, _ = self._round(prox_solver, C, sigma, rho, None)
            iters += st.get("iter_count", 0)
            ok = st.get("return_status") == "Solve_Succeeded" and (spectral_abscissa(p, C_new).max() < sigma)
            sc_step = np.linalg.norm(self.sc.gain_to_scaled(C_new - C)[p.mask])
            rounds.append(
                {"rho": rho, "status": st.get("return_status"), "iter": st.get("iter_count"), "step": float(sc_step)}
            )
            if not ok:
                rho *= 10.0  # too long a step: shorten it and retry from the same gain
                if rho > PROX_MAX:
                    break
                continue
            C = C_new
            accepted += 1
            if rho * sc_step < PROX_STATIONARY:  # grad J = -rho (c - c_ref): near-stationary
                break
            rho /= 10.0
        C_exact, Ls, sol, stats, J_ref = self._round(solver, C, sigma, 0.0, None)
        iters += stats.get("iter_count", 0)
        rounds.append({"rho": 0.0, "status": stats.get("return_status"), "iter": stats.get("iter_count")})
        stats = dict(stats)
        stats["iter_count"] = iters
        stats["rounds"] = rounds
        elapsed = time.perf_counter() - t
        if stats.get("return_status") != "Solve_Succeeded":
            # the exact solve failed: report the last gain known to stabilize, labelled as such
            stats["best_point"] = (
                "the last accepted proximal round's (stabilizing, not optimal)"
                if accepted
                else "the start gain (no round improved on it)"
            )
            return C, None, None, stats, elapsed, J_ref
        Ss = Ls @ Ls.transpose(0, 2, 1)
        S = np.stack([self.sc.S_from_scaled(Si) for Si in Ss])
        C = C_exact
        Lam = self.nlp.multipliers(sol["lam_g"].full())
        L_mult = np.stack([self.sc.L_from_scaled(Li) for Li in Lam]) * J_ref
        with np.errstate(divide="ignore", invalid="ignore"):
            L_mult = L_mult / p.weights[:, None, None]
        return C, S, L_mult, stats, elapsed, J_ref


def achieved_levels(problem: Problem, C: np.ndarray) -> tuple[float, float]:
    """Decay rate (-max Re) and smallest damping ratio over the design points."""
    ev = problem.loop_eigvals(problem.closed_loop(C))
    zeta, has = damping_ratios(ev)
    return float(-ev.real.max()), float(zeta[has].min()) if has.any() else 1.0


def _constrained(problem: Problem, session: _Session, C0: np.ndarray, opts: dict, levels):
    """Decay/damping-constrained solve: the unconstrained optimum, then a continuation of the
    levels from what that optimum achieves at the design points to the targets.

    Ipopt restores feasibility from a slightly infeasible start but not from a far one
    (damping 0.069 -> 0.1 on the RPV at N = 25 fails in one step, 0.069 -> 0.07 takes
    20 iterations), so the step in the levels is halved after a failure and grown by
    half after a success. Constrained solves use Ipopt's monotone barrier from mu = 1e-6:
    the adaptive rule raises mu at the certificates' trace bounds and throws the
    feasible start away.
    """
    t = time.perf_counter()
    free = _Session(problem, opts, (None, None))
    C_free = free.solve(C0, 0.0, prox_start=opts["prox"])[0]
    J_free = evaluate(problem, C_free).cost
    a0, z0 = achieved_levels(problem, C_free)
    target = np.array([np.nan if v is None else v for v in levels])
    start = np.array([a0, z0])
    tune = {"mu_strategy": "monotone", "mu_init": 1e-6, "max_iter": CONTINUATION_MAX_ITER}
    history, frac, step, C = [], 0.0, CONTINUATION_FIRST_STEP, C_free
    iters = 0
    last = None
    while frac < 1.0 and step >= CONTINUATION_MIN_STEP:
        trial = min(1.0, frac + step)
        lev = np.where(start >= target, target, start + trial * (target - start))
        session.levels = tuple(None if np.isnan(v) else float(v) for v in lev)
        out = session.solve(C, 0.0, ipopt=tune, prox_start=0.0)
        iters += out[3].get("iter_count", 0)
        ok = out[3].get("return_status") == "Solve_Succeeded"
        history.append(
            {"levels": [None if np.isnan(v) else float(v) for v in lev], "status": out[3].get("return_status")}
        )
        if ok:
            C, frac, last = out[0], trial, out
            step *= 1.5
        else:
            step /= 2.0
    session.levels = levels
    if frac >= 1.0:
        out, stats = last, dict(last[3])
    else:  # the continuation stalled: report the last gain that met the levels reached, as such
        reached = np.where(start >= target, target, start + frac * (target - start))
        stats = {
            "return_status": "Maximum_Iterations_Exceeded",
            "best_point": "the continuation's last feasible gain (levels "
            f"{[None if np.isnan(v) else round(float(v), 4) for v in reached]} of the targets {list(levels)})"
            if last is not None
            else "the unconstrained optimum (no step of the continuation converged)",
        }
        out = (C, None, None, stats, 0.0, evaluate(problem, C).cost)
    stats["iter_count"] = iters
    stats["continuation"] = history
    stats["unconstrained_cost"] = J_free
    stats["unconstrained_levels"] = [a0, z0]
    return out[0], out[1], out[2], stats, time.perf_counter() - t, out[5]


CONTINUATION_FIRST_STEP = 0.25
CONTINUATION_MIN_STEP = 1 / 64
CONTINUATION_MAX_ITER = 40


def _objective_value(problem: Problem, C: np.ndarray, blend: float | None) -> float:
    per = evaluate(problem, C).per_point
    mean = float(problem.weights @ per) if np.isfinite(per).all() else np.inf
    return mean if blend is None else (1 - blend) * mean + blend * float(per.max())


def _multistart(problem, session, C0, starts: int, solve_from, first, blend):
    """Solve from ``starts`` gains: C0 and seeded perturbations of it that still stabilize.

    Perturbations are Gaussian in the scaled gains, of half the start's size
    (halved again, up to five times, until every design point is stable).
    Returns the best converged solve, with a record of the optima found.
    """
    rng = np.random.default_rng(MULTISTART_SEED)
    sc = session.sc
    cs0 = sc.gain_to_scaled(C0)
    size = max(np.linalg.norm(cs0[problem.mask]) / np.sqrt(problem.n_free), 1e-3)
    runs = [first]
    for _ in range(starts - 1):
        delta = 0.5 * size
        for _ in range(6):
            cs = cs0 + delta * rng.standard_normal(cs0.shape) * problem.mask
            C = sc.gain_from_scaled(cs)
            if spectral_abscissa(problem, C).max() < 0:
                runs.append(solve_from(C))
                break
            delta /= 2
    ok = [r for r in runs if r[3].get("return_status") == "Solve_Succeeded"]
    values = [_objective_value(problem, r[0], blend) for r in ok]
    distinct: list[float] = []
    for v in sorted(values):
        if not distinct or v > distinct[-1] * (1 + MULTISTART_DISTINCT):
            distinct.append(v)
    best = ok[int(np.argmin(values))] if ok else first
    stats = dict(best[3])
    stats["iter_count"] = sum(r[3].get("iter_count", 0) for r in runs)
    stats["starts"] = {
        "tried": len(runs),
        "converged": len(ok),
        "distinct_optima": len(distinct),
        "objective_values": distinct,
    }
    return best[0], best[1], best[2], stats, sum(r[4] for r in runs), best[5]


#: Seed of the multi-start perturbations (results are reproducible), and the relative
#: difference of objective values above which two optima count as distinct.
MULTISTART_SEED = 20261212
MULTISTART_DISTINCT = 1e-6


def _objective(opts: dict) -> tuple[str, float | None]:
    kind = opts["objective"] or "mean"
    lam = opts["blend"]
    if kind == "mean":
        if lam is not None:
            raise OptionError("blend is the weight of the 'blend' objective; give objective='blend' with it")
        return kind, None
    if kind == "max":
        return kind, 1.0
    if kind == "blend":
        if lam is None or not 0 <= lam <= 1:
            raise OptionError(f"the blend objective needs blend = lambda in [0, 1]; got {lam}")
        return kind, float(lam)
    raise OptionError(f"unknown objective {kind!r}; choose one of: mean, max, blend")


def _levels(opts: dict) -> tuple[float | None, float | None]:
    alpha, zeta = opts["decay"], opts["min_damping"]
    if alpha is not None and not (np.isfinite(alpha) and alpha > 0):
        raise OptionError(f"decay must be a positive rate (1/s); got {alpha}")
    if zeta is not None and not (0 < zeta < 1):
        raise OptionError(f"min_damping must be a damping ratio strictly between 0 and 1; got {zeta}")
    return (None if alpha is None else float(alpha), None if zeta is None else float(zeta))


def solve_nlp(problem: Problem, *, start=None, options: dict | None = None) -> Result:
    """Minimise the expected cost by the full-space NLP (CasADi + Ipopt).

    Parameters
    ----------
    problem : Problem
    start : array_like or Result, optional
        An m x m' gain stabilizing every design point. Default: found
        automatically (:mod:`mecc_nlp.start`, with NLP stages).
    options : dict, optional
        ``ipopt``: Ipopt options laid over :data:`IPOPT_DEFAULTS`;
        ``verbose``: print Ipopt's log; ``stage_tol``: Ipopt's tol in the
        start-up stages; ``prox``: the first proximal weight (default 1; 0
        solves the exact problem directly from the start); ``grid`` and
        ``spec``: the envelope post-check's grid and specification.

    Returns
    -------
    Result
        ``method = "nlp"``; ``multipliers`` holds the Lyapunov constraints'
        multipliers mapped to eq. (14)'s L_i (see the module docstring).
    """
    opts = dict(DEFAULTS)
    if options:
        check_options(options, DEFAULTS, "the NLP")
        opts.update(options)
    if opts["ipopt"] is not None and not isinstance(opts["ipopt"], dict):
        raise OptionError(f"options['ipopt'] must be a dict of Ipopt options; got {type(opts['ipopt']).__name__}")
    starts = opts["starts"]
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
        raise OptionError(f"options['starts'] must be a whole number of starts >= 1; got {starts!r}")
    levels = _levels(opts)
    if problem.discrete and levels[1] is not None:
        raise OptionError(
            "damping constraints are continuous-time only for now (the damping sector is not a circle in the "
            "z-plane); for a discrete-time problem check damping after the design (the post-check's spec reads "
            "ln(z) / dt), or constrain the decay rate (options['decay'])"
        )
    kind, blend = _objective(opts)
    # a second graph for the unconstrained start search when constraints or another objective are set
    graphs = 1 if levels == (None, None) and blend is None else 2
    check_nlp_memory(problem.n_states, problem.n_free, problem.n_points, opts["max_memory_mb"], graphs=graphs)
    spec = opts["spec"]
    if spec is None and levels != (None, None):  # verify what was imposed
        spec = Spec(min_decay=levels[0], min_damping=levels[1])
    t0 = time.perf_counter()
    session = _Session(problem, opts, levels, blend)
    t_build = time.perf_counter() - t0
    # the start search works on the unconstrained problem (shifted plants)
    # (keyed by the problem object: the search may weigh points differently or free every gain)
    sessions = {} if levels != (None, None) or blend is not None else {id(problem): (problem, session)}

    spent = {"iterations": 0}

    def stage(p: Problem, C: np.ndarray, sigma: float) -> np.ndarray:
        if id(p) not in sessions:
            sessions[id(p)] = (p, _Session(p, opts))
        s = sessions[id(p)][1]
        out = s.solve(C, sigma, ipopt={"tol": opts["stage_tol"], "max_iter": 500}, prox_start=opts["prox"])
        spent["iterations"] += out[3].get("iter_count", 0)
        return out[0]

    try:
        C0, start_info = obtain_start(problem, start, stage)
        start_info["ipopt_iterations"] = spent["iterations"]
    except NoStabilizingStart as err:
        return no_start_result(
            problem,
            err,
            "nlp",
            {"build": t_build, "start": time.perf_counter() - t0 - t_build},
            grid=opts["grid"],
            spec=spec,
        )
    t1 = time.perf_counter()

    def solve_from(C_start):
        if levels == (None, None):
            return session.solve(C_start, 0.0, prox_start=opts["prox"])
        return _constrained(problem, session, C_start, opts, levels)

    C, S, L_mult, stats, t_solve, J_ref = solve_from(C0)
    if opts["starts"] > 1:
        C, S, L_mult, stats, t_solve, J_ref = _multistart(
            problem, session, C0, opts["starts"], solve_from, (C, S, L_mult, stats, t_solve, J_ref), blend
        )
        start_info["starts"] = stats["starts"]
    ret = stats.get("return_status", "unknown")
    status = ipopt_status(ret)
    message = f"Ipopt: {ret}"
    if "best_point" in stats:
        message += f"; the gain reported is {stats['best_point']}"
    t2 = time.perf_counter()
    res = build_result(
        problem,
        C,
        status=status,
        message=message,
        method="nlp",
        nit=stats.get("iter_count", 0),
        S_solver=S,
        timings={"build": t_build, "start": t1 - t0 - t_build, "solve": t_solve},
        solver_stats={
            "return_status": ret,
            "iter_count": stats.get("iter_count"),
            "J_ref": J_ref,
            "rounds": stats.get("rounds"),
            "continuation": stats.get("continuation"),
            "unconstrained_cost": stats.get("unconstrained_cost"),
            "unconstrained_levels": stats.get("unconstrained_levels"),
            "n_variables": session.nlp.nf + problem.n_points * (session.nlp.nf + session.nlp.nt),
            "n_constraints": problem.n_points * session.nlp.nt,
        },
        start=start_info,
        multipliers=L_mult,
        grid=opts["grid"],
        spec=spec,
        # at a constrained optimum the gradient (13) need not vanish; Ipopt's KKT
        # test stands for optimality and the post-check verifies the constraints
        check_optimality=levels == (None, None) and blend is None,
    )
    res.objective = {
        "kind": kind,
        "blend": blend,
        "value": float(res.fun if blend is None else (1 - blend) * res.fun + blend * res.per_point_cost.max()),
        "max_point_cost": float(res.per_point_cost.max()),
    }
    res.timings["verify"] = time.perf_counter() - t2
    return res
