"""The full-space NLP: gains and Lyapunov matrices together, solved by Ipopt.

In the scaled coordinates of :mod:`mecc_nlp.lq.scaling`, with ``Ac_i = A_i -
B_i C H_i - sigma I`` (``sigma = 0`` except in the start-up homotopy of
:mod:`mecc_nlp.methods.start`), the problem is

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

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import cholesky, solve_continuous_lyapunov, solve_discrete_lyapunov

from mecc_nlp.analysis.postcheck import damping_ratios
from mecc_nlp.errors import OptionError
from mecc_nlp.lq.cost import evaluate, gradient_factor, solve_L, solve_S, spectral_abscissa
from mecc_nlp.lq.scaling import Scaling
from mecc_nlp.methods.base import Method, Outcome, StartPoint, register
from mecc_nlp.methods.limits import check_nlp_memory
from mecc_nlp.model.problem import Problem, gain_weight, loop_weight
from mecc_nlp.result import ipopt_status
from mecc_nlp.spec import DesignSpec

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


@dataclass(frozen=True)
class _Solve:
    """One solve of a session: the gain reached, the solver's S_i and eq. (14) multipliers
    (physical units; None unless the exact solve succeeded), Ipopt's statistics, the time
    taken and the reference cost the objective was divided by."""

    gain: np.ndarray
    S: np.ndarray | None
    multipliers: np.ndarray | None
    stats: dict
    elapsed: float
    J_ref: float

    @property
    def converged(self) -> bool:
        return self.stats.get("return_status") == "Solve_Succeeded"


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
            return _Solve(C, None, None, stats, elapsed, J_ref)
        Ss = Ls @ Ls.transpose(0, 2, 1)
        S = np.stack([self.sc.S_from_scaled(Si) for Si in Ss])
        C = C_exact
        Lam = self.nlp.multipliers(sol["lam_g"].full())
        L_mult = np.stack([self.sc.L_from_scaled(Li) for Li in Lam]) * J_ref
        with np.errstate(divide="ignore", invalid="ignore"):
            L_mult = L_mult / p.weights[:, None, None]
        return _Solve(C, S, L_mult, stats, elapsed, J_ref)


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
    C_free = free.solve(C0, 0.0, prox_start=opts["prox"]).gain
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
        iters += out.stats.get("iter_count", 0)
        history.append(
            {"levels": [None if np.isnan(v) else float(v) for v in lev], "status": out.stats.get("return_status")}
        )
        if out.converged:
            C, frac, last = out.gain, trial, out
            step *= 1.5
        else:
            step /= 2.0
    session.levels = levels
    if frac >= 1.0:
        out, stats = last, dict(last.stats)
    else:  # the continuation stalled: report the last gain that met the levels reached, as such
        reached = np.where(start >= target, target, start + frac * (target - start))
        stats = {
            "return_status": "Maximum_Iterations_Exceeded",
            "best_point": "the continuation's last feasible gain (levels "
            f"{[None if np.isnan(v) else round(float(v), 4) for v in reached]} of the targets {list(levels)})"
            if last is not None
            else "the unconstrained optimum (no step of the continuation converged)",
        }
        out = _Solve(C, None, None, stats, 0.0, evaluate(problem, C).cost)
    stats["iter_count"] = iters
    stats["continuation"] = history
    stats["unconstrained_cost"] = J_free
    stats["unconstrained_levels"] = [a0, z0]
    return dataclasses.replace(out, stats=stats, elapsed=time.perf_counter() - t)


CONTINUATION_FIRST_STEP = 0.25
CONTINUATION_MIN_STEP = 1 / 64
CONTINUATION_MAX_ITER = 40


@dataclass(frozen=True)
class NLPSettings:
    """Settings of the full-space NLP.

    ``ipopt``: Ipopt options laid over :data:`IPOPT_DEFAULTS`; ``verbose``: print
    Ipopt's log; ``prox``: the first proximal weight (0: solve the exact problem
    directly from the start, see :data:`PROX_MAX_ROUNDS`); ``max_memory_mb``:
    refuse up front above this estimate (default: the memory available,
    :mod:`mecc_nlp.methods.limits`).
    """

    ipopt: dict | None = None
    verbose: bool = False
    prox: float = 1.0
    max_memory_mb: float | None = None

    def __post_init__(self) -> None:
        if self.ipopt is not None and not isinstance(self.ipopt, dict):
            raise OptionError(f"options['ipopt'] must be a dict of Ipopt options; got {type(self.ipopt).__name__}")


class NLPMethod(Method):
    """The full-space NLP: gains and Lyapunov matrices together, solved by Ipopt (this module)."""

    name = "nlp"
    title = "the NLP"
    long_title = "the full-space NLP"
    summary = "the full-space CasADi/Ipopt NLP (gains and S_i as variables); constraints, max and blend"
    Settings = NLPSettings
    objectives = frozenset({"mean", "max", "blend"})
    constraints = True

    def check(self, problem: Problem, spec: DesignSpec, settings: NLPSettings) -> None:
        if problem.discrete and spec.constraints.min_damping is not None:
            raise OptionError(
                "damping constraints are continuous-time only for now (the damping sector is not a circle in the "
                "z-plane); for a discrete-time problem check damping after the design (the post-check's spec reads "
                "ln(z) / dt), or constrain the decay rate (options['decay'])"
            )
        # a second graph for the unconstrained solve that precedes a constrained or other-objective one
        graphs = 1 if spec.plain else 2
        check_nlp_memory(problem.n_states, problem.n_free, problem.n_points, settings.max_memory_mb, graphs=graphs)

    def solve(self, problem: Problem, start: StartPoint, spec: DesignSpec, settings: NLPSettings) -> Outcome:
        opts = {"ipopt": settings.ipopt, "verbose": settings.verbose, "prox": settings.prox}
        levels = spec.constraints.levels
        blend = spec.objective.weight_of_max
        t0 = time.perf_counter()
        session = _Session(problem, opts, levels, blend)
        t_build = time.perf_counter() - t0
        if levels == (None, None):
            out = session.solve(start.gain, 0.0, prox_start=settings.prox)
        else:
            out = _constrained(problem, session, start.gain, opts, levels)
        stats = out.stats
        ret = stats.get("return_status", "unknown")
        message = f"Ipopt: {ret}"
        if "best_point" in stats:
            message += f"; the gain reported is {stats['best_point']}"
        return Outcome(
            gain=out.gain,
            termination=ipopt_status(ret),
            message=message,
            nit=stats.get("iter_count", 0),
            S=out.S,
            multipliers=out.multipliers,
            stats={
                "return_status": ret,
                "iter_count": stats.get("iter_count"),
                "J_ref": out.J_ref,
                "rounds": stats.get("rounds"),
                "continuation": stats.get("continuation"),
                "unconstrained_cost": stats.get("unconstrained_cost"),
                "unconstrained_levels": stats.get("unconstrained_levels"),
                "n_variables": session.nlp.nf + problem.n_points * (session.nlp.nf + session.nlp.nt),
                "n_constraints": problem.n_points * session.nlp.nt,
            },
            timings={"build": t_build, "solve": out.elapsed},
        )


register(NLPMethod, auto_rank=10)
