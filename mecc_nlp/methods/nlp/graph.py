"""The full-space NLP's graph: gains and Lyapunov matrices together, one CasADi problem.

In the scaled coordinates of :mod:`mecc_nlp.lq.scaling`, with ``Ac_i = A_i -
B_i C_i H_i - sigma I`` (``sigma`` a shift of the plants, 0 in every solve of the
design method; the start search's homotopy stages are reduced-space solves,
:mod:`mecc_nlp.methods.start`), the problem is

    minimise    (1 / J_ref) sum_i p_i Tr(S_i X0)
    over        c (the free entries of C), and per point L_i (lower triangular) and c_i
    subject to  upper triangle of [S_i Ac_i + Ac_i^T S_i + M_i(c_i)] = 0,
                S_i = L_i L_i^T,   diag(L_i) >= 0,   c_i = c,   i = 1 ... N,

with ``M_i = Q + H_i^T C_i^T R C_i H_i - N C_i H_i - H_i^T C_i^T N^T`` (N the
cross weight, if any; C_i built from c_i). In discrete time the residual is the
Stein equation's, ``Ac_i^T S_i Ac_i - S_i + M_i``.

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
  the plant data enter as NLP parameters, so the per-point graph does not grow
  with N, and the same graph serves every solve of a session (proximal rounds,
  the exact problem, continuation steps).
- A copy c_i of the free gains per point, tied to c by the linear constraints
  ``c_i - c = 0``, makes the Hessian of the Lagrangian block diagonal, so that
  CasADi builds it in time linear in N.
- ``J_ref`` is the cost at the start, so the objective is about 1.
- Ipopt starts from the exact multipliers of the start (eq. 14), and the exact
  problem is preceded by proximal rounds that add ``rho/2 ||c - c_ref||^2``
  (see :data:`mecc_nlp.methods.nlp.session.PROX_MAX_ROUNDS`); the last solve has ``rho = 0``.

Multipliers. CasADi's Lagrangian is ``f + lam_g^T g``. Stationarity in S_i
gives ``Ac_i Lam_i + Lam_i Ac_i^T + p_i X0 = 0`` for the symmetric matrix
``Lam_i`` with diagonal ``lam_jj`` and off-diagonal ``lam_jk / 2`` (the upper
triangle counts each off-diagonal pair once). So, unscaled,
``J_ref Tx Lam_i Tx = p_i L_i`` with L_i of eq. (14): :attr:`mecc_nlp.Result.multipliers`
holds ``J_ref Tx Lam_i Tx / p_i``, which should equal L_i.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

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


class NLPGraph:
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
