"""The full-space NLP's graph: gains and Lyapunov matrices together, one CasADi problem.

In the scaled coordinates of :mod:`mecc_nlp.lq.scaling`, with ``Ac_i = A_i -
B_i C H_i - sigma I`` (``sigma`` a shift of the plants, 0 in every solve of the
design method), the problem is

    minimise    (1 / J_ref) sum_i p_i Tr(S_i X0)   (+ rho/2 ||c - c_ref||^2 in a proximal round)
    over        c (the free entries of C) and the symmetric S_i (their upper triangles)
    subject to  upper triangle of [S_i Ac_i + Ac_i^T S_i + M_i(C)] = 0,   i = 1 ... N,

with ``M_i = Q + H_i^T C^T R C H_i - N C H_i - H_i^T C^T N^T`` (N the cross
weight, if any). In discrete time the residual is the Stein equation's,
``Ac_i^T S_i Ac_i - S_i + M_i``.

Why this form:

- C is built from its free entries only, so structural zeros are exactly zero.
- The S_i are variables themselves (``direct``): n(n+1)/2 unknowns for n(n+1)/2
  equations per point and one shared gain. At any KKT point whose loops are
  stable the S_i are the Lyapunov solutions and positive semidefinite; nothing
  in this form keeps an iterate stable, so every answer is checked for stability
  and the session falls back (:mod:`mecc_nlp.methods.nlp.session`). The
  fallback form (``direct=False``) writes ``S_i = F_i F_i^T`` with F_i lower
  triangular and a non-negative diagonal: a positive definite S_i with
  ``M_i >= 0`` certifies a stable loop, so Ipopt cannot cross into unstable
  gains, at the price of more iterations.
- Nothing of size N is differentiated symbolically. One point's constraints and
  objective share are written in SX (``PointFunctions``, cached by structure),
  their Jacobian, gradient and Lagrangian Hessian are formed once per point and
  mapped over the points, and their nonzeros are gathered into the NLP's
  sparsity patterns by index arrays built once with numpy. Ipopt gets these as
  ``nlpsol``'s ``jac_g``, ``grad_f`` and ``hess_lag`` functions. The gain's
  Hessian block is the sum of the points' blocks.
- The proximal term and the epigraph variable's share of the objective are
  split evenly over the points, so the objective too is a plain sum of point
  terms.
- ``J_ref`` is the cost at the start, so the objective is about 1.

Multipliers. CasADi's Lagrangian is ``f + lam_g^T g``. Stationarity in S_i
gives ``Ac_i Lam_i + Lam_i Ac_i^T + p_i X0 / J_ref = 0`` for the symmetric
matrix ``Lam_i`` with diagonal ``lam_jj`` and off-diagonal ``lam_jk / 2`` (the
upper triangle counts each off-diagonal pair once). So, unscaled,
``J_ref Tx Lam_i Tx = p_i L_i`` with L_i of eq. (14): :attr:`mecc_nlp.Result.multipliers`
holds ``J_ref Tx Lam_i Tx / p_i``, which should equal L_i.

Decay and damping constraints add per point a certificate P_i: ``T_i^T P_i +
P_i T_i + I = 0`` with ``T_i = Ac_i + alpha I`` (decay; discrete time the
Stein form of ``exp(alpha dt) Ac_i``), ``P_i = G_i G_i^T``, G_i real lower
triangular with a non-negative diagonal; or (damping ratio zeta, ``sin phi =
zeta``) ``T_i = e^{-j phi} Ac_i`` and the Hermitian ``P_i = G_i G_i^H``, G_i
complex lower triangular with a real non-negative diagonal: n^2 real unknowns
and n^2 real equations (the real part of the residual symmetric, its imaginary
part antisymmetric). Such a P_i exists exactly when T_i is Hurwitz, that is
when every eigenvalue of Ac_i has damping ratio zeta or more. It is the same set
as the real 2n x 2n form [[X, -Y], [Y, X]] of ``X + jY``, with a quarter of its
unknowns.

An input-sensitivity bound ``||S_u||_inf <= gamma`` (``S_u = (I + L)^{-1}``, the loop broken at
the plant input) adds per point the strict bounded-real lemma in Riccati form for the
realisation ``(Ac_i, Bc_i, Cc_i, I)`` of S_u:

    Ac' P + P Ac + Cc' Cc + eps I + (P Bc + Cc')(Bc' P + Cc) / (gamma^2 - 1) = 0,   P = G G',

G lower triangular with a non-negative diagonal, ``trace P <= CERT_TRACE_MAX``. Any P >= 0
solving it certifies Ac Hurwitz (``Ac' P + P Ac < 0``) and ``||S_u||_inf < gamma``; such a P
exists when ``||[S_u; sqrt(eps) (sI - Ac)^{-1} Bc]||_inf < gamma`` (the stabilizing solution of
the bounded-real Riccati equation of that augmented system) and only if it is <= gamma (at an
active bound the solution is at the fold where the stabilizing one ceases to exist), so
:data:`SENSITIVITY_EPS` and the trace bound are the certificate's only conservatism. The states
are the scaled ones; the inputs are the physical ones times one common factor kappa (the
geometric mean of the input scalings: a common factor leaves S_u unchanged, a per-input one
would not), ``Bc = Bs diag(tu / kappa)^{-1}``, ``Cc = -diag(tu / kappa) Cs Hs``, so that the
certified S_u is the unscaled one.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

#: Decay and damping certificates grow like 1/(2 distance) as an eigenvalue nears the region's
#: boundary; bounding their trace (of the real form: twice the Hermitian one's) keeps them finite
#: at an optimum on the boundary, at the price of a margin of about 1 / (2 CERT_TRACE_MAX)
#: (scaled units) inside it.
CERT_TRACE_MAX = 1e4
#: The margin eps of the sensitivity certificate (scaled states, inputs in units of kappa: see the
#: module). It certifies ``||[S_u; sqrt(eps) Tx^-1 (sI - Acl)^-1 B kappa]||_inf <= gamma``, where
#: ``Tx^-1 = diag(Q)^1/2`` weighs the states as the cost does: the input sensitivity alone is
#: then below ``sqrt(gamma^2 - eps |Tx^-1 (jw I - Acl)^-1 B kappa|^2)`` at each frequency. On the RPV
#: the margin moves the certified peak by 1e-6 (full state) to 4e-5 (output feedback) relative.
SENSITIVITY_EPS = 1e-4


def _lower(v, k: int):
    """The k x k lower-triangular SX matrix with entries v (row-major lower triangle)."""
    L = ca.SX.zeros(k, k)
    for q, (i, j) in enumerate(zip(*np.tril_indices(k))):
        L[int(i), int(j)] = v[q]
    return L


def _symmetric(v, k: int):
    """The symmetric k x k SX matrix with upper triangle v (row-major, numpy's triu order)."""
    S = ca.SX.zeros(k, k)
    for q, (i, j) in enumerate(zip(*np.triu_indices(k))):
        S[int(i), int(j)] = v[q]
        S[int(j), int(i)] = v[q]
    return S


def _upper(M, strict: bool = False):
    k = 1 if strict else 0
    return ca.vertcat(*[M[int(i), int(j)] for i, j in zip(*np.triu_indices(M.shape[0], k))])


@dataclass(frozen=True)
class Structure:
    """What a per-point graph depends on (not N, not the data)."""

    n: int
    m: int
    mp: int
    mask: tuple  # the free entries, row-major flattened booleans
    dt: float | None = None
    cross: bool = False
    decay: bool = False
    damping: bool = False
    epigraph: bool = False
    direct: bool = True
    #: an affine gain structure in scaled coordinates, ``offset (m m') + basis (k m m')`` flattened;
    #: empty for a plain mask (each free entry a parameter)
    gains: tuple = ()
    #: a disturbance through the measurement in scaled coordinates (mecc_nlp.model.disturbance):
    #: ``(nw, nz, B1 (n nw), D21 (m' nw), D11 (nz nw), D12 (nz m))`` flattened, nz = 0 without a
    #: feedthrough; empty without one
    noise: tuple = ()
    #: the input-sensitivity certificate (a bound on ||S_u||_inf, continuous time)
    sensitivity: bool = False

    def disturbance(self):
        """``(B1, D21, D11, D12)`` as numpy arrays (D11, D12 None without a feedthrough), or None."""
        if not self.noise:
            return None
        v = np.asarray(self.noise[2:], dtype=float)
        nw, nz = int(self.noise[0]), int(self.noise[1])
        n, m, mp = self.n, self.m, self.mp
        sizes = [n * nw, mp * nw, nz * nw, nz * m]
        parts, k = [], 0
        for size in sizes:
            parts.append(v[k : k + size])
            k += size
        B1, D21 = parts[0].reshape(n, nw), parts[1].reshape(mp, nw)
        if nz == 0:
            return B1, D21, None, None
        return B1, D21, parts[2].reshape(nz, nw), parts[3].reshape(nz, m)

    @property
    def free(self) -> np.ndarray:
        return np.array(self.mask, dtype=bool).reshape(self.m, self.mp)

    @property
    def n_params(self) -> int:
        if not self.gains:
            return int(self.free.sum())
        return len(self.gains) // (self.m * self.mp) - 1

    def gain_of(self, c):
        """The SX gain of the parameters c."""
        m, mp = self.m, self.mp
        Cm = ca.SX.zeros(m, mp)
        if not self.gains:
            for q, (i, j) in enumerate(np.argwhere(self.free)):
                Cm[int(i), int(j)] = c[q]
            return Cm
        v = np.asarray(self.gains, dtype=float)
        C0, E = v[: m * mp].reshape(m, mp), v[m * mp :].reshape(-1, m, mp)
        for i, j in np.argwhere(self.free):
            terms = [float(E[q, i, j]) * c[q] for q in range(E.shape[0]) if E[q, i, j] != 0]
            Cm[int(i), int(j)] = float(C0[i, j]) + (sum(terms[1:], terms[0]) if terms else 0)
        return Cm


class PointFunctions:
    """One point's share of the NLP and its derivatives, in SX, for one :class:`Structure`.

    Arguments of every function: ``u`` the shared variables (free gains, then the
    epigraph variable t), ``z`` the point's variables (S_i, then its certificates),
    ``d`` the point's data ``[vec A; vec B; vec H; p_i]`` and ``s`` the shared data
    ``[vec Q; vec R; vec X0; (vec N); sigma; alpha; zeta; J_ref; rho; c_ref; blend; 1/N]``, and with
    the sensitivity certificate ``[gamma; tu / kappa]`` after them.
    """

    def __init__(self, st: Structure):
        self.st = st
        n, m, mp = st.n, st.m, st.mp
        mask = st.free
        nf = st.n_params
        nt = n * (n + 1) // 2
        self.nf, self.nt = nf, nt
        self.nu = nf + (1 if st.epigraph else 0)
        sizes = [nt]  # the blocks of z: S (or its factor), decay certificate, damping certificate
        if st.decay:
            sizes.append(nt)
        if st.damping:
            sizes.append(n * n)
        if st.sensitivity:
            sizes.append(nt)
        self.nz = int(sum(sizes))
        nq = 2 * n * n + m * m + (n * m if st.cross else 0)
        self.nd = n * n + n * m + mp * n + 1
        self.ns = nq + 5 + nf + 2 + (1 + m if st.sensitivity else 0)

        u = ca.SX.sym("u", self.nu)
        z = ca.SX.sym("z", self.nz)
        d = ca.SX.sym("d", self.nd)
        s = ca.SX.sym("s", self.ns)
        c = u[:nf]
        A = ca.reshape(d[: n * n], n, n)
        B = ca.reshape(d[n * n : n * n + n * m], n, m)
        H = ca.reshape(d[n * n + n * m : n * n + n * m + mp * n], mp, n)
        w = d[self.nd - 1]
        Q = ca.reshape(s[: n * n], n, n)
        R = ca.reshape(s[n * n : n * n + m * m], m, m)
        X0 = ca.reshape(s[n * n + m * m : 2 * n * n + m * m], n, n)
        k = 2 * n * n + m * m
        Ncross = None
        if st.cross:
            Ncross = ca.reshape(s[k : k + n * m], n, m)
            k += n * m
        sigma, alpha, zeta, J_ref, rho = (s[k + q] for q in range(5))
        c_ref = s[k + 5 : k + 5 + nf]
        blend, inv_n = s[k + 5 + nf], s[k + 6 + nf]

        Cm = st.gain_of(c)
        S = _symmetric(z[:nt], n) if st.direct else ca.mtimes(_lower(z[:nt], n), _lower(z[:nt], n).T)
        CH = ca.mtimes(Cm, H)
        I = ca.SX.eye(n)
        if st.dt is None:
            Ac = A - ca.mtimes([B, Cm, H]) - sigma * I
            SA = ca.mtimes(S, Ac)  # Ac' S = (S Ac)' for the symmetric S: one product
            Res = SA + SA.T
        else:  # Stein: Ac' S Ac - S + M, Ac the shifted one-step map
            Ac = (A - ca.mtimes([B, Cm, H])) * ca.exp(-sigma * st.dt)
            Res = ca.mtimes([Ac.T, S, Ac]) - S
        Res = Res + Q + ca.mtimes([CH.T, R, CH])
        if Ncross is not None:  # - N C H - H^T C^T N^T
            NCH = ca.mtimes(Ncross, CH)
            Res = Res - NCH - NCH.T
        g: Any = [_upper(Res)]  # (the constraints: a list, then their casadi column)
        traces = []
        k0 = nt
        if st.decay:
            G = _lower(z[k0 : k0 + nt], n)
            k0 += nt
            P = ca.mtimes(G, G.T)
            if st.dt is not None:  # exp(alpha dt) Ac inside the unit circle
                T = Ac * ca.exp(alpha * st.dt)
                g.append(_upper(ca.mtimes([T.T, P, T]) - P + I))
            else:  # every eigenvalue of Ac + alpha I in the open left half-plane
                T = Ac + alpha * I
                g.append(_upper(ca.mtimes(T.T, P) + ca.mtimes(P, T) + I))
            traces.append(ca.trace(P))
        if st.damping:  # (cz - j sz) Ac Hurwitz, with P = X + jY = G G^H, G = Gr + j Gi
            nsl = n * (n - 1) // 2
            diag = z[k0 : k0 + n]
            re = z[k0 + n : k0 + n + nsl]
            im = z[k0 + n + nsl : k0 + n + 2 * nsl]
            k0 += n * n
            Gr = ca.SX.zeros(n, n)
            Gi = ca.SX.zeros(n, n)
            for q in range(n):
                Gr[q, q] = diag[q]
            for q, (i, j) in enumerate(zip(*np.tril_indices(n, -1))):
                Gr[int(i), int(j)] = re[q]
                Gi[int(i), int(j)] = im[q]
            X = ca.mtimes(Gr, Gr.T) + ca.mtimes(Gi, Gi.T)
            Y = ca.mtimes(Gi, Gr.T) - ca.mtimes(Gr, Gi.T)
            cz, sz = ca.sqrt(1 - zeta**2), zeta
            AtX = ca.mtimes(Ac.T, X)
            AtY = ca.mtimes(Ac.T, Y)
            real = cz * (AtX + AtX.T) + sz * (-AtY - AtY.T) + I  # Y Ac - Ac^T Y = -(Ac^T Y) - (Ac^T Y)^T
            imag = cz * (AtY - AtY.T) + sz * (AtX - AtX.T)  # Y Ac = -(Ac^T Y)^T; X Ac = (Ac^T X)^T
            g += [_upper(real), _upper(imag, strict=True)]
            traces.append(2 * ca.trace(X))
        if st.sensitivity:  # the strict bounded-real lemma of S_u = (Ac, Bc, Cc, I), Riccati form
            if st.dt is not None:
                raise ValueError("the sensitivity certificate is continuous-time only")
            G = _lower(z[k0 : k0 + nt], n)
            k0 += nt
            P = ca.mtimes(G, G.T)
            gamma = s[k + 7 + nf]
            ratio = s[k + 8 + nf : k + 8 + nf + m]
            Bc = ca.mtimes(B, ca.diag(1 / ratio))
            Cc = -ca.mtimes(ca.diag(ratio), CH)
            PA = ca.mtimes(P, Ac)
            PBC = ca.mtimes(P, Bc) + Cc.T
            Ric = PA + PA.T + ca.mtimes(Cc.T, Cc) + SENSITIVITY_EPS * I + ca.mtimes(PBC, PBC.T) / (gamma**2 - 1)
            g.append(_upper(Ric))
            traces.append(ca.trace(P))
        noise = st.disturbance()
        if noise is None:
            tr = ca.sum1(ca.sum2(S * X0))
        else:  # X0(C) = W W', W = B1 - B C D21; the feedthrough ||D11 - D12 C D21||^2 in every point's cost
            B1n, D21n, D11n, D12n = noise
            Wn = ca.DM(B1n) - ca.mtimes([B, Cm, ca.DM(D21n)])
            tr = ca.sum1(ca.sum2(S * ca.mtimes(Wn, Wn.T)))
            if D11n is not None:
                En = ca.DM(D11n) - ca.mtimes([ca.DM(D12n), Cm, ca.DM(D21n)])
                tr = tr + ca.sumsqr(En)
        g += traces
        if st.epigraph:
            g.append(tr / J_ref - u[nf])
        g = ca.vertcat(*g)
        self.ng = int(g.shape[0])
        self.n_traces = len(traces)
        f = (1 - blend) * w * tr / J_ref + inv_n * 0.5 * rho * ca.sumsqr(c - c_ref)
        if st.epigraph:
            f = f + inv_n * blend * u[nf]

        v = ca.vertcat(z, u)  # the point's own variables first: see NLPGraph for the order
        args = [u, z, d, s]
        # f and g apart: Ipopt asks for them separately, and f is cheap (linear in S)
        self.f = ca.Function("point_f", args, [f])
        self.g = ca.Function("point_g", args, [g])
        gf = ca.gradient(f, v)
        self.grad = ca.Function("point_grad", args, [f, gf[: self.nz], gf[self.nz :]])
        lam_f = ca.SX.sym("lam_f")
        lam = ca.SX.sym("lam", self.ng)
        # the Lyapunov residual's derivatives by formula where they are known (continuous time, S as
        # variables): about a third of the operations of their automatic derivatives; the rest by AD
        explicit = st.direct and st.dt is None and not st.gains
        if explicit:
            W = ca.mtimes(R, CH) - ca.mtimes(B.T, S) - (Ncross.T if Ncross is not None else 0)
            J_res, H_res = _residual_derivatives(Ac, W, B, H, R, lam[:nt], mask, self.nz, self.nu)
            rest = g[nt:]
            J = ca.vertcat(J_res, ca.jacobian(rest, v)) if rest.shape[0] else J_res
            Hl = ca.triu(H_res + ca.hessian(lam_f * f + ca.dot(lam[nt:], rest), v)[0])
        else:
            J = ca.jacobian(g, v)
            Hl = ca.triu(ca.hessian(lam_f * f + ca.dot(lam, g), v)[0])
        Jz, Ju = J[:, : self.nz], J[:, self.nz :]
        self.jac_sp = (Jz.sparsity(), Ju.sparsity())
        self.jac = ca.Function("point_jac", args, [g, _nonzeros(Jz), _nonzeros(Ju)])
        parts = (Hl[: self.nz, : self.nz], Hl[: self.nz, self.nz :], Hl[self.nz :, self.nz :])
        self.hess_sp = tuple(h.sparsity() for h in parts)
        self.hess = ca.Function("point_hess", args + [lam_f, lam], [_nonzeros(h) for h in parts])

        # bounds of one point's variables and constraints
        lbz = np.full(self.nz, -np.inf)
        il, jl = np.tril_indices(n)
        if not st.direct:
            lbz[np.flatnonzero(il == jl)] = 0.0  # the factor's diagonal
        k0 = nt
        if st.decay:
            lbz[k0 + np.flatnonzero(il == jl)] = 0.0
            k0 += nt
        if st.damping:
            lbz[k0 : k0 + n] = 0.0
            k0 += n * n
        if st.sensitivity:
            lbz[k0 + np.flatnonzero(il == jl)] = 0.0
        self.lbz = lbz
        ubg = np.zeros(self.ng)
        lbg = np.zeros(self.ng)
        n_eq = self.ng - self.n_traces - (1 if st.epigraph else 0)
        ubg[n_eq : n_eq + self.n_traces] = CERT_TRACE_MAX
        lbg[n_eq:] = -np.inf
        self.lbg, self.ubg = lbg, ubg


def _residual_derivatives(Ac, W, B, H, R, lam, mask, nz: int, nu: int):
    """Jacobian (nt x (nz + nu)) and Lagrangian Hessian ((nz + nu) square, both triangles) of the
    upper triangle of ``Res = S Ac + Ac' S + M(C)`` in the variables ``v = [s; (rest of z); c; (t)]``.

    With ``s_q = S_ab = S_ba`` (a <= b) and ``c_q = C_ab``, and vec column-major:

    - ``d vec(S Ac + Ac' S) / d vec(S) = kron(Ac', I) + kron(I, Ac')``, taken on the upper
      triangle of the residual (``Up``) and the symmetric S (``Sym``);
    - ``d Res / d C_ab = h_b' w_a + w_a' h_b``, h_b the row b of H, w_a the row a of
      ``W = R C H - B' S - N'``;
    - ``lam' Res = tr(Lam Res)`` (Lam symmetric, off-diagonal lam / 2) is linear in S, so its
      Hessian has the S-C block ``-2 [(H Lam)_da B_bc + [a!=b] (H Lam)_db B_ac]`` (for s_(a,b) and
      C_cd) and the C-C block ``2 R_ac (H Lam H')_bd`` (for C_ab, C_cd); nothing in S-S.

    Built from matrix operations with constant selection matrices, so that a new structure
    costs a few dozen CasADi calls rather than one per entry.
    """
    n = Ac.shape[0]
    m = B.shape[1]
    iu, ju = np.triu_indices(n)
    nt = iu.size
    free = [(int(a), int(b)) for a, b in np.argwhere(mask)]
    nf = len(free)
    up, sym = _selections(n)
    eye = ca.DM.eye(n)
    K = ca.kron(Ac.T, eye) + ca.kron(eye, Ac.T)
    J_S = ca.mtimes([up, K, sym.T])
    cols = []
    for a, b in free:
        M = ca.mtimes(H[b, :].T, W[a, :])
        cols.append(ca.vec(M + M.T))
    J = ca.SX(nt, nz + nu)
    J[:, :nt] = J_S
    if nf:
        J[:, nz : nz + nf] = ca.mtimes(up, ca.horzcat(*cols))
    Lam = ca.mtimes([sym.T, ca.diag(ca.DM(np.where(iu == ju, 1.0, 0.5))), lam])
    Lam = ca.reshape(Lam, n, n)
    HL = ca.mtimes(H, Lam)
    G = ca.mtimes(HL, H.T)
    Hs = ca.SX(nz + nu, nz + nu)
    if nf:
        ks = [ca.vec(ca.mtimes(HL[d, :].T, B[:, c].T)) for c, d in free]
        H_SC = -2 * ca.mtimes(sym, ca.horzcat(*ks))
        Hs[:nt, nz : nz + nf] = H_SC
        Hs[nz : nz + nf, :nt] = H_SC.T
        idx = [a + b * m for a, b in free]
        H_CC = 2 * ca.kron(G, R)[idx, idx]
        Hs[nz : nz + nf, nz : nz + nf] = H_CC
    return J, Hs


@functools.cache
def _selections(n: int):
    """Constant selection matrices for n x n matrices (vec column-major): ``up`` (nt x n^2) picks
    the upper triangle in numpy's triu order; ``sym`` (nt x n^2) has for (a, b) ones at (a, b)
    and (b, a), so that ``sym' s = vec(S)`` for the symmetric S with upper triangle s."""
    iu, ju = np.triu_indices(n)
    nt = iu.size
    rows = list(range(nt))
    up = ca.DM(ca.Sparsity.triplet(nt, n * n, rows, [int(j + k * n) for j, k in zip(iu, ju)]), 1.0)
    r, c = [], []
    for q, (a, b) in enumerate(zip(iu.tolist(), ju.tolist())):
        r.append(q)
        c.append(a + b * n)
        if a != b:
            r.append(q)
            c.append(b + a * n)
    sym = ca.DM(ca.Sparsity.triplet(nt, n * n, r, c), 1.0)
    return up, sym


@functools.lru_cache(maxsize=64)
def point_functions(st: Structure) -> PointFunctions:
    """The per-point functions of a structure, built once per process."""
    return PointFunctions(st)


#: Graphs kept per process, by structure and number of points (the least recently used goes first),
#: while their variables total at most GRAPH_CACHE_VARIABLES: a repeated design (multi-start,
#: saddle escapes, sweeps, the coarse subset of every large problem) builds nothing again.
GRAPH_CACHE_SIZE = 8
GRAPH_CACHE_VARIABLES = 2_000_000
_GRAPHS: OrderedDict = OrderedDict()


def graph_for(st: Structure, N: int) -> NLPGraph:
    """The NLP graph of a structure at N points, from the process's cache or built."""
    key = (st, N)
    g = _GRAPHS.pop(key, None)
    if g is None:
        g = NLPGraph(st, N)
    _GRAPHS[key] = g
    while len(_GRAPHS) > GRAPH_CACHE_SIZE or (
        len(_GRAPHS) > 1 and sum(x.nx for x in _GRAPHS.values()) > GRAPH_CACHE_VARIABLES
    ):
        _GRAPHS.popitem(last=False)
    return g


#: Points per mapped call: CasADi's set-up of one map, and of the matrices of its outputs, grows
#: faster than its size (0.02 s at 2,500 points, 0.2-0.3 s at 10,000), so larger point sets call
#: a map of this size in turn and gather its outputs chunk by chunk.
MAP_CHUNK = 1000


def _nonzeros(M):
    nz = M.nonzeros()
    return ca.vertcat(*nz) if nz else ca.SX(0, 1)


def _slices(M, sp) -> list:
    """The rows of the mapped nonzeros M (one column per point) that hold each column of sp."""
    colind = sp.colind()
    return [M[colind[k] : colind[k + 1], :] for k in range(sp.size2())]


#: The stronger divergence test (``strict``) stops when some point's S_i has a diagonal entry below
#: minus this fraction of its largest diagonal entry in magnitude: far from positive semidefinite, not
#: a rounding of a nearly feasible iterate (healthy solves dip to about -0.04 on their first step).
INDEFINITE_DIAGONAL = 0.9


def _divergence(nx: int, ng: int, np_: int, diagonal: list[int] | None = None, n: int = 0) -> ca.Function:
    """Ipopt's iteration callback: stop once the objective is negative, and with ``diagonal`` (the
    positions in x of every point's S_i diagonal, point by point) also once some S_i is grossly
    indefinite (:data:`INDEFINITE_DIAGONAL`).

    Every point cost ``Tr(S_i X0)`` is non-negative when S_i is positive semidefinite, and so is
    the objective (the proximal term too); a negative objective means the iterate has run to
    indefinite S_i of unstable loops, from where the direct form goes on to minus infinity.
    Stopping there ("User_Requested_Stop", which nothing else asks for) hands over to the
    fallbacks at once instead of after the iteration cap. An S_i of an unstable loop turns
    indefinite long before the objective does: from the start search's gain, on the random
    families and RPV rows where the direct solve fails, the diagonal test fires at iteration 2-9
    where the objective's fires at 21-24. Since the weights may be indefinite (the RPV's Q as
    printed is), a stable optimum's S_i need not be positive semidefinite: the diagonal test is
    only used where a stop costs time, not the answer (solves from the start gain, which the
    rounds follow), never on the exact problem after the rounds.

    A CasADi function, not a Python callback: it is evaluated inside CasADi at every iteration
    at no measurable cost, where a Python callback copied Ipopt's whole iterate, multipliers
    and parameters into Python objects (at N = 10,000 about 0.15 s a call, a fifth of the full
    set's Ipopt time, which is why it used to run only every third iteration).
    """
    sizes = {"x": nx, "f": 1, "g": ng, "lam_x": nx, "lam_g": ng, "lam_p": np_}
    args = {name: ca.MX.sym(name, sizes[name]) for name in ca.nlpsol_out()}
    stop = args["f"] < 0
    if diagonal:
        D = ca.reshape(args["x"][diagonal], n, len(diagonal) // n)  # column i: S_i's diagonal
        low, big = D[0, :], ca.fabs(D[0, :])
        for a in range(1, n):
            low, big = ca.fmin(low, D[a, :]), ca.fmax(big, ca.fabs(D[a, :]))
        stop = ca.logic_or(stop, ca.mmin(low + INDEFINITE_DIAGONAL * big) < 0)
    return ca.Function("divergence", list(args.values()), [stop], list(args), ["ret"])


class NLPGraph:
    """The NLP for one structure and N points: its oracle, derivative functions and Ipopt solvers.

    Variables ``x = [z_1; ...; z_N; u]`` (z_i the point's S_i and certificates, u the free gains
    and then t for the max/blend objective), parameters ``[vec(D); s]`` with D the N columns of
    point data (:class:`PointFunctions`). With the shared variables last, every column of the
    constraint Jacobian and of the Hessian's upper triangle that belongs to a point holds that
    point's nonzeros only, in the order the mapped per-point functions return them; a shared
    column holds every point's nonzeros of that column in turn (and, in the Hessian, the sum
    of the points' shared block). So the derivatives are gathered by contiguous slices, with no
    permutation of size N.
    """

    def __init__(self, st: Structure, N: int):
        pf = point_functions(st)
        self.st, self.pf, self.N = st, pf, N
        self.n, self.nf, self.nt, self.nu, self.nz = st.n, pf.nf, pf.nt, pf.nu, pf.nz
        nu, nz, ng, nd = pf.nu, pf.nz, pf.ng, pf.nd
        self.nx = N * nz + nu
        self.ng = N * ng
        #: the order of one point's block of Ipopt's KKT matrix: its variables, its constraints and a
        #: slack for each inequality (what the block KKT solver factors densely, kkt.py)
        self.block_order = nz + ng + int(np.sum(np.asarray(pf.lbg) != np.asarray(pf.ubg)))
        x = ca.MX.sym("x", self.nx)
        self.n_params = nd * N + pf.ns
        p = ca.MX.sym("p", self.n_params)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.ng)
        u = x[N * nz :]
        s = p[nd * N :]
        # the points in chunks of at most MAP_CHUNK, each chunk's arguments sliced from x, p and
        # lam_g directly; every output is gathered chunk by chunk, so no matrix of size N is formed
        bounds = [(a, min(N, a + MAP_CHUNK)) for a in range(0, N, MAP_CHUNK)]
        maps: dict = {}

        def mapped(fn, *extra):
            out = []
            for a, b in bounds:
                key = (fn.name(), b - a)
                if key not in maps:
                    maps[key] = fn.map(b - a, "serial")
                Z = ca.reshape(x[a * nz : b * nz], nz, b - a)
                D = ca.reshape(p[a * nd : b * nd], nd, b - a)
                lam = [ca.reshape(lam_g[a * ng : b * ng], ng, b - a)] if extra else []
                res = maps[key](u, Z, D, s, *extra, *lam)
                out.append(res if isinstance(res, (list, tuple)) else [res])
            return out

        def summed(parts):
            return parts[0] if len(parts) == 1 else sum(parts[1:], parts[0])

        F = mapped(pf.f)
        G = mapped(pf.g)
        self.oracle = {
            "x": x,
            "p": p,
            "f": summed([ca.sum2(c[0]) for c in F]),
            "g": ca.vertcat(*[ca.vec(c[0]) for c in G]),
        }

        # gradient: the points' parts in order, the shared part summed
        gc = mapped(pf.grad)
        grad = ca.vertcat(*[ca.vec(c[1]) for c in gc], summed([ca.sum2(c[2]) for c in gc]))
        grad_f = ca.Function("grad_f", [x, p], [summed([ca.sum2(c[0]) for c in gc]), grad])

        # Jacobian: every row belongs to one point; each shared column holds every point's rows in turn
        spz, spu = pf.jac_sp
        jc = mapped(pf.jac)
        jac_sp = self._pattern(spz, spu)
        parts = [ca.vec(c[1]) for c in jc]
        blocks = [_slices(c[2], spu) for c in jc]
        for k in range(nu):
            parts += [ca.vec(bl[k]) for bl in blocks]
        jac = ca.MX(jac_sp, ca.vertcat(*parts)) if jac_sp.nnz() else ca.MX(self.ng, self.nx)
        jac_g = ca.Function("jac_g", [x, p], [ca.vertcat(*[ca.vec(c[0]) for c in jc]), jac])

        # Hessian of the Lagrangian (upper triangle): the shared block summed over the points
        hc = mapped(pf.hess, lam_f)
        spzz, spzu, spuu = pf.hess_sp
        hess_sp = self._pattern(spzz, spzu, spuu)
        parts = [ca.vec(c[0]) for c in hc]
        zu = [_slices(c[1], spzu) for c in hc]
        uu = [_slices(c[2], spuu) for c in hc]
        for k in range(nu):
            parts += [ca.vec(bl[k]) for bl in zu]
            parts.append(summed([ca.sum2(bl[k]) for bl in uu]))
        hess = ca.MX(hess_sp, ca.vertcat(*parts)) if hess_sp.nnz() else ca.MX(self.nx, self.nx)
        hess_lag = ca.Function("hess_lag", [x, p, lam_f, lam_g], [hess])
        self.derivatives = {"grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag}
        self.divergence = _divergence(self.nx, self.ng, self.n_params)
        self._strict: ca.Function | None = None  # the divergence test with the S_i diagonal (strict_divergence)

        self.lbx = np.concatenate([np.tile(pf.lbz, N), np.full(nu, -np.inf)])
        self.lbg = np.tile(pf.lbg, N)
        self.ubg = np.tile(pf.ubg, N)
        self._solvers: dict = {}

    def _pattern(self, own, shared, shared_block=None):
        """The global sparsity from the local patterns: the points' own columns (``own``, block
        diagonal), then the shared columns: every point's rows of ``shared`` in turn (stacked),
        then, in the Hessian, the rows of the summed shared block ``shared_block``. CCS order is
        the order of the gathered nonzeros (see the class docstring)."""
        N = self.N
        diag = ca.kron(ca.Sparsity.diag(N), own)
        stack = ca.kron(ca.Sparsity.dense(N, 1), shared)
        if shared_block is None:
            return ca.horzcat(diag, stack)
        return ca.horzcat(ca.vertcat(diag, ca.Sparsity(self.nu, diag.size2())), ca.vertcat(stack, shared_block))

    def strict_divergence(self) -> ca.Function:
        """The divergence test with the S_i diagonal (:func:`_divergence`); the objective's alone when the
        S_i are not variables (factored form: F_i F_i^T is positive semidefinite by construction)."""
        if not self.st.direct:
            return self.divergence
        if self._strict is None:
            n, nz = self.n, self.nz
            iu, ju = np.triu_indices(n)
            own = np.flatnonzero(iu == ju)  # the diagonal's places in z_i (upper triangle, numpy's order)
            idx = (np.arange(self.N)[:, None] * nz + own[None, :]).reshape(-1)
            self._strict = _divergence(self.nx, self.ng, self.n_params, idx.tolist(), n)
        return self._strict

    def solver_for(self, ipopt: dict, strict: bool = False):
        """Ipopt on this NLP with the given options (cached: the graph is shared); ``strict``: with the
        stronger divergence test (:meth:`strict_divergence`), for solves whose stop costs time only."""
        key = (strict,) + tuple(sorted((k, repr(v)) for k, v in ipopt.items()))
        if key not in self._solvers:
            opts: dict[str, Any] = {
                "ipopt": ipopt,
                "print_time": False,
                "error_on_fail": False,
                "calc_lam_p": False,
                "iteration_callback": self.strict_divergence() if strict else self.divergence,
                **self.derivatives,
            }
            self._solvers[key] = ca.nlpsol("mecc", "ipopt", self.oracle, opts)
        return self._solvers[key]

    # ------------------------------------------------------------------ data in and out
    def params(
        self,
        As,
        Bs,
        Hs,
        w,
        Qs,
        Rs,
        X0s,
        Ns=None,
        *,
        sigma=0.0,
        J_ref=1.0,
        rho=0.0,
        c_ref=None,
        levels=(0.0, 0.0),
        blend=0.0,
        input_ratio=None,
    ) -> np.ndarray:
        N = As.shape[0]

        def cols(M):  # N x r x c -> N x (r*c), each row a column-major vec
            return M.transpose(0, 2, 1).reshape(N, -1)

        D = np.concatenate([cols(As), cols(Bs), cols(Hs), np.asarray(w, dtype=float)[:, None]], axis=1)
        s = [Qs.reshape(-1, order="F"), Rs.reshape(-1, order="F"), X0s.reshape(-1, order="F")]
        if self.st.cross:
            s.append(Ns.reshape(-1, order="F"))
        s.append([sigma, levels[0], levels[1], J_ref, rho])
        s.append(np.zeros(self.nf) if c_ref is None else c_ref)
        s.append([blend, 1.0 / N])
        if self.st.sensitivity:  # gamma, and the inputs' scalings over their common factor
            s.append([levels[2] if len(levels) > 2 else 0.0])
            s.append(np.ones(self.st.m) if input_ratio is None else input_ratio)
        return np.concatenate([D.reshape(-1)] + [np.asarray(a, dtype=float).reshape(-1) for a in s])

    def pack(self, c: np.ndarray, S: np.ndarray, certs=(), t: float = 1.0) -> np.ndarray:
        """The variable vector from scaled free gains, the S_i (or their factors when not direct:
        lower-triangular F_i) and the certificates' factors (real lower triangular for decay,
        complex lower triangular for damping)."""
        n = self.n
        if self.st.direct:
            blocks = [S[:, np.triu_indices(n)[0], np.triu_indices(n)[1]]]
        else:
            blocks = [S[:, np.tril_indices(n)[0], np.tril_indices(n)[1]]]
        for G in certs:
            if np.iscomplexobj(G):
                il, jl = np.tril_indices(n, -1)
                d = np.arange(n)
                blocks += [G[:, d, d].real, G[:, il, jl].real, G[:, il, jl].imag]
            else:
                il, jl = np.tril_indices(n)
                blocks.append(G[:, il, jl])
        Z = np.concatenate(blocks, axis=1)
        u = np.concatenate([c, [t]]) if self.st.epigraph else np.asarray(c, dtype=float)
        return np.concatenate([Z.reshape(-1), u])

    def free_gains(self, x: np.ndarray) -> np.ndarray:
        """The scaled free gains of a variable vector."""
        k = self.N * self.nz
        return np.asarray(x, dtype=float).reshape(-1)[k : k + self.nf]

    def unpack(self, x: np.ndarray):
        """Scaled free gains and the S_i (symmetric, from the variables or their factors)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        n, N = self.n, self.N
        Z = x[: N * self.nz].reshape(N, self.nz)
        S = np.zeros((N, n, n))
        if self.st.direct:
            iu, ju = np.triu_indices(n)
            S[:, iu, ju] = Z[:, : self.nt]
            S[:, ju, iu] = Z[:, : self.nt]
        else:
            il, jl = np.tril_indices(n)
            F = np.zeros((N, n, n))
            F[:, il, jl] = Z[:, : self.nt]
            S = F @ np.swapaxes(F, 1, 2)
        return self.free_gains(x), S

    def lam_g(self, Lam: np.ndarray) -> np.ndarray:
        """Constraint multipliers from symmetric matrices (eq. (7)'s, upper triangles with the
        off-diagonals doubled), zero for the certificates and the epigraph."""
        n = self.n
        iu, ju = np.triu_indices(n)
        lam = np.zeros((self.N, self.pf.ng))
        lam[:, : self.nt] = Lam[:, iu, ju] * np.where(iu == ju, 1.0, 2.0)
        return lam.reshape(-1)

    def multipliers(self, lam_g: np.ndarray) -> np.ndarray:
        """The symmetric Lam_i of eq. (7)'s constraints from Ipopt's multipliers."""
        n = self.n
        iu, ju = np.triu_indices(n)
        lam = np.asarray(lam_g, dtype=float).reshape(self.N, self.pf.ng)[:, : self.nt]
        scale = np.where(iu == ju, 1.0, 0.5)
        Lam = np.zeros((self.N, n, n))
        Lam[:, iu, ju] = lam * scale
        Lam[:, ju, iu] = lam * scale
        return Lam
