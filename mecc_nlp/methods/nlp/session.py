"""A problem in the NLP's scaled coordinates, solved from a stabilizing gain.

:class:`Session` holds the scaled plant data and the NLP graphs it needs (one per point set
and form, :class:`~mecc_nlp.methods.nlp.graph.NLPGraph`), computes exact start points and
multipliers (eq. (7) and (14) at the start gain, batched), and solves:

1. **Coarse to fine** (``N >= COARSE_MIN_POINTS``): the exact problem on an evenly spread
   subset of :data:`COARSE_POINTS` points first, its gain the start of the full problem
   (when it stabilizes every point). A subset solve that does not converge within
   :data:`COARSE_MAX_ITER` gets the proximal rounds (3.) on the subset: a round there costs a
   fraction of one full-set iteration, where the full set from the far start would wander.
2. **Direct**: the exact problem, S_i as variables, from the start, with an iteration cap
   (:data:`DIRECT_MAX_ITER`). Accepted when Ipopt converges and every loop is stable.
3. **Proximal rounds** if it did not: ``rho/2 ||c - c_ref||^2`` added, rho cut by 10 after
   each accepted round, raised by 10 after a failed one, each round warm-started from the
   previous one's primal and dual point and solved to :data:`PROX_ROUND_TOLS` only, then the
   exact problem to the full tolerance (see :data:`PROX_MAX_ROUNDS`).
4. **Factored rounds** as the last resort: the same rounds with ``S_i = F_i F_i^T``, which
   keeps every iterate's loops stable.

Each Ipopt call is recorded in ``stats["rounds"]`` with its stage; ``stats["path"]`` names the
stage whose answer is reported.
"""

from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import solve_continuous_lyapunov, solve_discrete_lyapunov

from mecc_nlp.lq.cost import LQ_COSTS_KRON_STATES
from mecc_nlp.lq.lyapunov import EigLyapunov, KronLyapunov
from mecc_nlp.lq.scaling import Scaling
from mecc_nlp.methods.nlp.graph import CERT_TRACE_MAX, SENSITIVITY_EPS, NLPGraph, Structure, graph_for
from mecc_nlp.methods.nlp.kkt import linear_solver_options, solver_name
from mecc_nlp.model.problem import Problem, loop_weight

#: Ipopt options used unless the user overrides them (``options={"ipopt": {...}}``). MUMPS is the linear
#: solver named here; where the block KKT solver is built, it takes MUMPS's place unless the caller names a
#: linear solver (:func:`mecc_nlp.methods.nlp.kkt.linear_solver_options`).
IPOPT_DEFAULTS: dict[str, Any] = {
    "tol": 1e-10,
    "acceptable_tol": 1e-8,
    "acceptable_iter": 1000,  # effectively off: "acceptable" would be reported as inaccurate
    "max_iter": 3000,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
    "linear_solver": "mumps",
    # MUMPS's analysis phase without its permuting and scaling passes, AMF ordering: the same
    # iterates, a faster factorisation of the many small per-point blocks (benchmarks/NLP_OPTIONS.md)
    "mumps_permuting_scaling": 0,
    "mumps_scaling": 0,
    "mumps_pivot_order": 6,
    # no iterative refinement unless the solve's residual asks for it (residual_ratio_max): about
    # 10 % of a large problem's time, the same iterates
    "min_refinement_steps": 0,
    "warm_start_init_point": "yes",  # use the exact start multipliers (see Session.start)
}

#: Ipopt's tol for the plain mean problem (equality constraints only; no barrier, so the
#: tolerance bounds the KKT residual alone), unless the caller sets tol. At an overall error of
#: 1e-8 the gain is within about 1e-8 (scaled) of the optimum and its cost within about 1e-16
#: relative: the accuracy of the reduced method's stopping rule (Newton decrement 1e-16, a gain
#: error of about its square root). The other problems keep IPOPT_DEFAULTS' 1e-10: with
#: inequalities the barrier parameter follows tol, and the cost's error with it.
PLAIN_TOL = 1e-8

#: The direct solve's iteration cap: from a good start it takes 4-15 iterations; one that runs
#: longer is wandering among unstable gains, and the rounds take over (a cap of 20 against 100
#: took 1.4 s against 1.8 s over eight such problems, benchmarks/NLP.md). The coarse subset's solve
#: starts from the start search's gain, farther away: on the RPV it takes 8-14 iterations; one
#: that reaches COARSE_MAX_ITER is wandering too, and the subset's rounds take over (one that
#: ran to a cap of 40 and then sent the full set out from the start took 0.96 s at N = 400; the
#: rounds on the subset, 0.2 s).
DIRECT_MAX_ITER = 25
COARSE_MAX_ITER = 25
COARSE_TOL = 1e-6
#: Coarse to fine: at this many points or more, first solve on a subset of COARSE_POINTS.
COARSE_MIN_POINTS = 100
COARSE_POINTS = 25

#: Proximal rounds. The expected cost is very flat along some gain directions
#: (on the RPV the normalised reduced Hessian has eigenvalues from 2e-4 to 0.3),
#: so a Newton step of the exact problem from a start far from the optimum
#: is long, leaves the region where the bilinear constraints are well
#: linearised and Ipopt may wander among infeasible, destabilizing gains. Each
#: round therefore adds ``rho/2 ||c - c_ref||^2`` (scaled gains, c_ref the
#: round's start) and solves that well-conditioned problem; a round that
#: succeeds and stabilizes is accepted and rho divided by 10, one that fails is
#: retried from the same point with rho times 10 (a Levenberg-Marquardt-like
#: control of the step). Since ``grad J = -rho (c - c_ref)`` at a round's
#: solution, the rounds stop once ``rho ||c - c_ref||`` is small, and the
#: exact problem is solved from there in a few Newton steps.
PROX_MAX_ROUNDS = 30
PROX_ROUND_MAX_ITER = 50
#: A round's own tolerance (inexact proximal point): a round's answer is only the next round's
#: centre, and the exact problem after the rounds is solved to the full tolerance. A round is solved
#: to 1e-4 while the gradient the last round left (``rho ||c - c_ref||``) is at least 1e-2, to 1e-6
#: while it is at least 1e-4, else to the full tolerance (:func:`_round_tol`): solving every round to
#: 1e-8 cost its last Newton iterations for nothing, and 1e-4 throughout left steps of that size
#: between rounds, which the stationarity test (:data:`PROX_STATIONARY`) then took more rounds to see.
PROX_ROUND_TOLS = (1e-4, 1e-6)
PROX_MAX = 1e4
PROX_STATIONARY = 1e-6


#: Ipopt's statuses for a failure in (or of) the linear solver: under the block KKT solver the call is
#: made again with MUMPS (Session._call). A block solver's analysis refuses a block larger than it can
#: factor densely; nothing else of it is expected to fail, but a user's answer never hangs on it.
LINEAR_SOLVER_FAILURES = ("Error_In_Step_Computation", "Unrecoverable_Exception", "Internal_Error",
                          "Insufficient_Memory", "Invalid_Option")  # fmt: skip

#: The stages whose answer is a converged solve of the problem asked.
CONVERGED_PATHS = ("direct", "rounds", "factored rounds", "continuation")


@dataclass(frozen=True)
class Solve:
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


@dataclass
class Points:
    """The scaled data of a set of points (all of the problem's, or a subset with merged weights)."""

    A: np.ndarray
    B: np.ndarray
    H: np.ndarray
    w: np.ndarray

    @property
    def N(self) -> int:
        return self.A.shape[0]


@dataclass
class Iterate:
    """Ipopt's point: primal, constraint and bound multipliers, with the gain it holds (scaled)."""

    x: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray | None
    Cs: np.ndarray


def spread_subset(features: np.ndarray, weights: np.ndarray, k: int):
    """k points spread over the set (farthest-point sampling in standardised features, from the
    point nearest the weighted mean) and their weights (each point's weight goes to its nearest
    chosen point). Returns (indices, weights)."""
    X = np.asarray(features, dtype=float)
    sd = X.std(axis=0)
    keep = sd > 1e-12 * (1.0 + np.abs(X).max(axis=0))
    X = (X[:, keep] - X[:, keep].mean(axis=0)) / sd[keep] if keep.any() else np.zeros((X.shape[0], 1))
    centre = weights @ X / weights.sum()
    chosen = [int(np.argmin(((X - centre) ** 2).sum(axis=1)))]
    dist = ((X - X[chosen[0]]) ** 2).sum(axis=1)
    near = np.zeros(X.shape[0], dtype=int)  # each point's nearest chosen point so far (the first on a tie)
    while len(chosen) < k:
        j = int(np.argmax(dist))
        chosen.append(j)
        d = ((X - X[j]) ** 2).sum(axis=1)
        closer = d < dist
        near[closer] = len(chosen) - 1
        dist = np.where(closer, d, dist)
    idx = np.array(chosen)
    w = np.bincount(near, weights=weights, minlength=k)
    return idx, w


@contextmanager
def _interruptible():
    """Ctrl-C during an Ipopt call stops the run: CasADi catches the KeyboardInterrupt inside Ipopt and
    returns (status NonIpopt_Exception_Thrown) as if the solve had ended; the signal is noted here and
    raised again once the call returns."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if not callable(previous):  # SIGINT ignored or default: leave it so
        yield
        return
    fired = []

    def handler(signum, frame):
        fired.append(signum)
        previous(signum, frame)  # the usual KeyboardInterrupt, which stops Ipopt's iterations

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if fired:
        raise KeyboardInterrupt


class Session:
    """A problem in scaled coordinates with its NLP graphs, solvable from several starts."""

    def __init__(self, problem: Problem, opts: dict, levels=(None, None), blend: float | None = None):
        self.problem = problem
        # (decay rate alpha, damping ratio zeta, sensitivity peak gamma); None: not constrained
        self.levels = tuple(levels) + (None,) * (3 - len(levels))
        self.blend = blend  # weight of the worst point cost (epigraph); None: the plain mean
        self.sc = Scaling.for_problem(problem)
        self.map = self.sc.gain_map(problem)  # the parameters: scaled independent entries
        d = problem.disturbance
        self.dist = None if d is None else d.scaled(self.sc.tx, self.sc.tu, self.sc.ty)
        As, Bs, Hs = self.sc.plants(problem)
        self.all = Points(As, Bs, Hs, np.asarray(problem.weights, dtype=float))
        self.Qs, self.Rs, self.X0s = self.sc.weights(problem)
        self.Ns = self.sc.cross(problem)
        # the sensitivity certificate's inputs: the physical ones over a common factor (graph.py)
        self.input_ratio = self.sc.tu / np.exp(np.mean(np.log(self.sc.tu)))
        ip = dict(IPOPT_DEFAULTS)
        if opts["verbose"]:
            ip.update({"print_level": 5, "sb": "no"})
        if all(v is None for v in self.levels) and blend is None:
            ip["tol"] = PLAIN_TOL
        ip.update(opts["ipopt"] or {})
        self.ipopt = ip
        self.user_ipopt = dict(opts["ipopt"] or {})
        self.rounds = bool(opts.get("rounds", True))  # the fallbacks after a failed direct solve
        self.handover = bool(opts.get("handover", False))  # another method follows a failed direct solve
        self._graphs: dict = {}
        self.t_build = 0.0

    # ------------------------------------------------------------------ graphs and data
    def graph(self, N: int, direct: bool = True, region: tuple = (False, False, False)) -> NLPGraph:
        region = tuple(region) + (False,) * (3 - len(region))
        key = (N, direct, region)
        if key not in self._graphs:
            t = time.perf_counter()
            p = self.problem
            st = Structure(
                p.n_states,
                p.n_inputs,
                p.n_outputs,
                tuple(bool(v) for v in p.mask.reshape(-1)),
                p.dt,
                self.Ns is not None,
                region[0],
                region[1],
                self.blend is not None,
                direct,
                () if not p.structured else (tuple(self.map.offset.reshape(-1)) + tuple(self.map.basis.reshape(-1))),
                self._noise(),
                sensitivity=region[2],
            )
            self._graphs[key] = graph_for(st, N)
            self.t_build += time.perf_counter() - t
        return self._graphs[key]

    @property
    def region(self) -> tuple[bool, bool, bool]:
        decay, damping, sensitivity = (v is not None for v in self.levels)
        return decay, damping, sensitivity

    def subset(self) -> Points:
        P = self.all
        feats = np.concatenate([P.A.reshape(P.N, -1), P.B.reshape(P.N, -1), P.H.reshape(P.N, -1)], axis=1)
        idx, w = spread_subset(feats, P.w, COARSE_POINTS)
        return Points(P.A[idx], P.B[idx], P.H[idx], w)

    def loop(self, Cs: np.ndarray, pts: Points, sigma: float) -> np.ndarray:
        return self.problem.shift_loop(pts.A - pts.B @ Cs @ pts.H, sigma)

    def stable(self, Cs: np.ndarray, pts: Points, sigma: float = 0.0) -> bool:
        ev = np.linalg.eigvals(self.loop(Cs, pts, sigma))
        if self.problem.discrete:
            return bool(np.isfinite(ev).all() and np.abs(ev).max() < 1.0)
        return bool(np.isfinite(ev).all() and ev.real.max() < 0.0)

    def _noise(self) -> tuple:
        """The graph's disturbance through the measurement, scaled (``Structure.noise``)."""
        d = self.dist
        if d is None:
            return ()
        nz = 0 if d.D11 is None else d.D11.shape[0]
        vals = [d.B1, d.D21] + ([d.D11, d.D12] if nz else [])
        return (d.B1.shape[1], nz) + tuple(float(v) for M in vals for v in M.reshape(-1))

    def costs(self, Cs: np.ndarray, pts: Points, sigma: float):
        """Per-point Tr(S_i X0_i) (with a disturbance's feedthrough), S_i and L_i at the scaled gain
        (batched Lyapunov solves)."""
        Ac = self.loop(Cs, pts, sigma)
        discrete = self.problem.discrete
        # the vectorised form where it is the faster (n <= 6: about half the eigendecomposition's time at
        # n = 5, N = 100-400); else one eigendecomposition per point, scipy for ill-conditioned ones
        M = loop_weight(self.Qs, self.Rs, self.Ns, Cs @ pts.H)
        X0 = self.X0s if self.dist is None else self.dist.covariance(pts.B, Cs)
        if Ac.shape[1] <= LQ_COSTS_KRON_STATES:
            kron = KronLyapunov(Ac, discrete=discrete)
            S, L = kron.solve_transposed(M), kron.solve(X0)
        else:
            eig = EigLyapunov(Ac, discrete=discrete)
            S, L = eig.solve_transposed(M, symmetric=True), eig.solve(X0, symmetric=True)
        if self.dist is None:
            return np.einsum("ijk,jk->i", S, self.X0s), S, L
        return np.einsum("ijk,ijk->i", S, X0) + self.dist.feedthrough(Cs), S, L

    def params(self, g: NLPGraph, pts: Points, sigma, J_ref, rho=0.0, c_ref=None, levels=None):
        lev = self.levels if levels is None else levels
        return g.params(
            pts.A,
            pts.B,
            pts.H,
            pts.w,
            self.Qs,
            self.Rs,
            self.X0s,
            self.Ns,
            sigma=sigma,
            J_ref=J_ref,
            rho=rho,
            c_ref=c_ref,
            levels=tuple(0.0 if v is None else float(v) for v in lev),
            blend=0.0 if self.blend is None else self.blend,
            input_ratio=self.input_ratio,
        )

    def start(self, g: NLPGraph, Cs: np.ndarray, pts: Points, sigma: float, levels=None):
        """The exact start at the scaled gain Cs: variables, multipliers and J_ref.

        The multipliers are exact at a feasible start: ``Lam_i = p_i Ls_i / J_ref`` with Ls_i the
        scaled solution of eq. (14) (see :mod:`mecc_nlp.methods.nlp.graph`). Starting Ipopt from
        them, rather than from its least-squares estimate, makes the first Newton steps those of
        the reduced problem in C.
        """
        per, S, L = self.costs(Cs, pts, sigma)
        J_ref = float(pts.w @ per)
        if not np.isfinite(J_ref) or J_ref <= 0:
            J_ref = float(max(np.abs(per).max(), 1.0))
        if not g.st.direct:
            S = _factor(S)
        certified = g.st.decay or g.st.damping or g.st.sensitivity
        certs = self.certificate_start(Cs, pts, sigma, levels) if certified else []
        t0 = 1.01 * float(per.max()) / J_ref
        x0 = g.pack(self.map.theta(Cs), S, certs, t0)
        Lam = L * (pts.w / J_ref)[:, None, None]
        return Iterate(x0, g.lam_g(Lam), None, Cs), J_ref

    def certificate_start(self, Cs: np.ndarray, pts: Points, sigma: float, levels=None) -> list[np.ndarray]:
        """Factors of the decay/damping/sensitivity certificates at the gain (N x n x n each; complex
        for damping).

        Where the gain violates a constraint at a point, the certificate of the nearest Hurwitz
        matrix (T shifted left just past its abscissa) is used, and for the sensitivity the
        stabilizing Riccati solution at a level just above the point's certified peak: Ipopt then
        starts infeasible there and restores feasibility itself.
        """
        lev = tuple(self.levels if levels is None else levels)
        alpha, zeta, gamma = lev + (None,) * (3 - len(lev))
        n = self.problem.n_states
        dt = self.problem.dt  # None: continuous time
        Ac = self.loop(Cs, pts, sigma)
        out = []
        if alpha is not None:
            F = np.empty_like(Ac)
            for i in range(Ac.shape[0]):
                if dt is not None:  # the Stein certificate; a T outside the circle is pulled just inside
                    T = Ac[i] * np.exp(alpha * dt)
                    r = np.abs(np.linalg.eigvals(T)).max()
                    T = T * (np.exp(-0.01 * dt) / r) if r >= 1 else T
                    P = solve_discrete_lyapunov(T.T, np.eye(n))
                else:
                    P = _hurwitz_certificate(Ac[i] + alpha * np.eye(n))
                F[i] = _cap_factor(P, CERT_TRACE_MAX)
            out.append(F)
        if zeta is not None:
            rot = np.sqrt(1 - zeta**2) - 1j * zeta
            F = np.empty(Ac.shape, dtype=complex)
            for i in range(Ac.shape[0]):
                F[i] = _cap_factor(_hurwitz_certificate(rot * Ac[i]), CERT_TRACE_MAX / 2)
            out.append(F)
        if gamma is not None:
            out.append(self._sensitivity_start(Cs, pts, sigma, gamma))
        return out

    def sensitivity_matrices(
        self, Cs: np.ndarray, pts: Points, sigma: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sensitivity certificate's realisation ``(Ac, Bc, Cc)`` of S_u at the scaled gain (graph.py)."""
        Ac = self.loop(Cs, pts, sigma)
        r = self.input_ratio
        return Ac, pts.B / r[None, None, :], -(r[:, None] * Cs)[None] @ pts.H

    def sensitivity_level(self, Cs: np.ndarray, pts: Points, sigma: float = 0.0) -> np.ndarray:
        """Per point, the peak the certificate bounds: ``||[S_u; sqrt(eps) (sI - Ac)^-1 Bc]||_inf``."""
        from mecc_nlp.analysis.sensitivity import hinf_peaks

        return hinf_peaks(*self.sensitivity_matrices(Cs, pts, sigma), SENSITIVITY_EPS)[0]

    def _sensitivity_start(self, Cs: np.ndarray, pts: Points, sigma: float, gamma: float) -> np.ndarray:
        from mecc_nlp.analysis.sensitivity import brl_certificate

        Ac, Bc, Cc = self.sensitivity_matrices(Cs, pts, sigma)
        n = Ac.shape[1]
        F = np.empty_like(Ac)
        level = None
        for i in range(Ac.shape[0]):
            P = brl_certificate(Ac[i], Bc[i], Cc[i], gamma, SENSITIVITY_EPS) if _hurwitz(Ac[i]) else None
            if P is None:  # the bound fails here: the certificate of a level just above what the point has
                if level is None:
                    level = self._start_levels(Ac, Bc, Cc)
                P = brl_certificate(Ac[i], Bc[i], Cc[i], max(level[i], gamma), SENSITIVITY_EPS)
            if P is None:  # (an unstable loop): the certificate of the nearest Hurwitz matrix
                P = _hurwitz_certificate(Ac[i])
            F[i] = _cap_factor(P + 1e-12 * np.trace(P) * np.eye(n), CERT_TRACE_MAX)
        return F

    @staticmethod
    def _start_levels(Ac, Bc, Cc) -> np.ndarray:
        """Per point a level whose bounded-real Riccati equation has a stabilizing solution (the point's
        certified peak plus 1 %; 1e6 where the loop is unstable)."""
        from mecc_nlp.analysis.sensitivity import hinf_peaks

        out = np.full(Ac.shape[0], 1e6)
        ok = np.array([_hurwitz(a) for a in Ac])
        if ok.any():
            out[ok] = 1.01 * hinf_peaks(Ac[ok], Bc[ok], Cc[ok], SENSITIVITY_EPS)[0]
        return out

    # ------------------------------------------------------------------ Ipopt calls
    def ipopt_for(self, g: NLPGraph, opts: dict) -> dict:
        """The options of an Ipopt call on the graph: the block KKT solver in MUMPS's place where it is
        built, the caller named no linear solver and the graph's per-point blocks are small enough
        (:func:`mecc_nlp.methods.nlp.kkt.linear_solver_options`)."""
        return linear_solver_options(opts, self.user_ipopt, g.block_order)

    def linear_solver(self, g: NLPGraph) -> str:
        """The linear solver Ipopt uses on the graph, as a report names it."""
        return solver_name(self.ipopt_for(g, self.ipopt))

    def _call(self, g: NLPGraph, opts: dict, it: Iterate, params: np.ndarray, strict: bool = False):
        """One Ipopt call. Should the linear solver itself fail under the block KKT solver (a status of
        :data:`LINEAR_SOLVER_FAILURES`), the call is made again with MUMPS, and the stats say so."""
        ip = self.ipopt_for(g, opts)
        new, stats = self._ipopt(g, ip, it, params, strict)
        if ip is not opts and stats.get("return_status") in LINEAR_SOLVER_FAILURES:
            first = stats
            new, stats = self._ipopt(g, opts, it, params, strict)
            stats["seconds"] += first["seconds"]
            stats["linear_solver_fallback"] = f"the block KKT solver's call ended {first.get('return_status')}: MUMPS"
        return new, stats

    def _ipopt(self, g: NLPGraph, opts: dict, it: Iterate, params: np.ndarray, strict: bool):
        solver = g.solver_for(opts, strict)
        kw = {"x0": it.x, "lam_g0": it.lam_g, "p": params, "lbx": g.lbx, "lbg": g.lbg, "ubg": g.ubg}
        if it.lam_x is not None:
            kw["lam_x0"] = it.lam_x
        t = time.perf_counter()
        with _interruptible():
            sol = solver(**kw)
        stats = dict(solver.stats())
        stats["seconds"] = time.perf_counter() - t
        if stats.get("return_status") == "User_Requested_Stop":
            stats["return_status"] = "Diverging_Iterates"  # the divergence test fired: indefinite S_i
        x = sol["x"].full().reshape(-1)
        Cs = self.map.gain(g.free_gains(x))
        return Iterate(x, sol["lam_g"].full().reshape(-1), sol["lam_x"].full().reshape(-1), Cs), stats

    @staticmethod
    def record(stage: str, stats: dict, rho: float = 0.0, **extra) -> dict:
        """The log entry of one Ipopt call (``stats["rounds"]``)."""
        return {
            "stage": stage,
            "rho": rho,
            "status": stats.get("return_status"),
            "iter": stats.get("iter_count"),
            **extra,
            **({"fallback": stats["linear_solver_fallback"]} if "linear_solver_fallback" in stats else {}),
            "seconds": stats["seconds"],
        }

    def _ok(self, stats: dict, it: Iterate, pts: Points, sigma: float) -> bool:
        return stats.get("return_status") == "Solve_Succeeded" and self.stable(it.Cs, pts, sigma)

    def _rounds(self, g, pts, it, J_ref, sigma, opts, rho, log, stage):
        """Proximal rounds from the iterate, then the exact problem. Returns (iterate, stats, accepted)."""
        base = dict(opts, max_iter=min(int(opts["max_iter"]), PROX_ROUND_MAX_ITER))
        accepted = 0
        n_rounds = 0
        gradient = np.inf  # rho ||c - c_ref|| of the last accepted round: the gradient of J there
        while rho and n_rounds < PROX_MAX_ROUNDS:
            n_rounds += 1
            c_ref = self.map.theta(it.Cs)
            prox_opts = dict(base, tol=max(float(opts["tol"]), _round_tol(gradient)))
            new, stats = self._call(g, prox_opts, it, self.params(g, pts, sigma, J_ref, rho, c_ref))
            ok = self._ok(stats, new, pts, sigma)
            step = float(np.linalg.norm(self.map.theta(new.Cs) - c_ref))
            log.append(self.record(stage, stats, rho, step=step, points=pts.N))
            if not ok:
                rho *= 10.0  # too long a step: shorten it and retry from the same point
                if rho > PROX_MAX:
                    break
                continue
            it = new
            accepted += 1
            gradient = rho * step
            if gradient < PROX_STATIONARY:  # grad J = -rho (c - c_ref): near-stationary
                break
            rho /= 10.0
        new, stats = self._call(g, opts, it, self.params(g, pts, sigma, J_ref))
        log.append(self.record(stage, stats, points=pts.N))
        return (new if self._ok(stats, new, pts, sigma) else it), stats, accepted

    def solve_points(
        self,
        pts: Points,
        Cs0: np.ndarray,
        sigma: float,
        opts: dict,
        prox: float,
        log: list,
        coarse: bool = False,
        far: bool = True,
    ):
        """Direct, then rounds, then factored rounds, on one point set. Returns (iterate, stats, path,
        J_ref, graph); the stats' return status is that of the answer's solve. ``far``: Cs0 is the start
        search's gain, not a converged subset's, and the direct solve stops at the first grossly
        indefinite S_i (``NLPGraph.strict_divergence``) when the rounds or another method follow it."""
        g = self.graph(pts.N, True)
        it0, J_ref = self.start(g, Cs0, pts, sigma)
        # capped when something follows (the rounds, or the reduced method under method="auto");
        # with prox = 0 (the exact problem only, as asked) Ipopt's own limit
        capped = prox or coarse
        cap = COARSE_MAX_ITER if coarse else DIRECT_MAX_ITER
        direct_opts = dict(opts, max_iter=min(int(opts["max_iter"]), cap)) if capped else opts
        if coarse:  # only a start for the full set, whose own solve is to the full tolerance
            direct_opts = dict(direct_opts, tol=max(float(opts["tol"]), COARSE_TOL))
        # a false stop costs the time of what follows (the rounds, or the method handed over to), never the answer
        strict = far and ((bool(prox) and self.rounds) or self.handover)
        it, stats = self._call(g, direct_opts, it0, self.params(g, pts, sigma, J_ref), strict)
        log.append(self.record("coarse" if coarse else "direct", stats, points=pts.N))
        if self._ok(stats, it, pts, sigma):
            return it, stats, "coarse" if coarse else "direct", J_ref, g
        best = (it0, stats, "start", J_ref, g)
        if not prox or not self.rounds:  # the exact problem from the start only, as asked
            return (None, stats, None, J_ref, g) if coarse else best
        # the rounds; on the subset (coarse) the S_i-as-variables rounds only: they cost a
        # fraction of one full-set iteration each, and their gain is only a start
        forms = ((True, "rounds"),) if coarse else ((True, "rounds"), (False, "factored rounds"))
        for direct, stage in forms:
            stage = f"coarse {stage}" if coarse else stage
            g = self.graph(pts.N, direct)
            it0, J_ref = self.start(g, Cs0, pts, sigma)
            round_opts = dict(opts, tol=max(float(opts["tol"]), COARSE_TOL)) if coarse else opts
            it, stats, accepted = self._rounds(g, pts, it0, J_ref, sigma, round_opts, prox, log, stage)
            if coarse:
                return (
                    (it, stats, stage, J_ref, g) if self._ok(stats, it, pts, sigma) else (None, stats, None, J_ref, g)
                )
            if self._ok(stats, it, pts, sigma):
                return it, stats, stage, J_ref, g
            if accepted and best[2] == "start":
                best = (it, stats, f"{stage} (last accepted round)", J_ref, g)
        return best[0], stats, best[2], best[3], best[4]

    def solve(self, C0: np.ndarray, sigma: float = 0.0, ipopt: dict | None = None, prox_start: float = 1.0) -> Solve:
        """The unconstrained problem (mean, max or blend) from the stabilizing gain C0."""
        t = time.perf_counter()
        opts = dict(self.ipopt)
        opts.update(ipopt or {})
        log: list = []
        Cs0 = self.sc.gain_to_scaled(C0)
        start = Cs0
        if self.all.N >= COARSE_MIN_POINTS:
            sub = self.subset()
            it, _, _, _, _ = self.solve_points(sub, Cs0, sigma, opts, prox_start, log, coarse=True)
            if it is not None and self.stable(it.Cs, self.all, sigma):
                start = it.Cs
        it, stats, path, J_ref, g = self.solve_points(self.all, start, sigma, opts, prox_start, log, far=start is Cs0)
        if start is not Cs0 and path not in CONVERGED_PATHS:  # from the subset's gain it failed: the start
            alt = self.solve_points(self.all, Cs0, sigma, opts, prox_start, log)
            if alt[2] in CONVERGED_PATHS:
                it, stats, path, J_ref, g = alt
        return self._finish(it, stats, path, J_ref, g, log, t)

    def _finish(self, it, stats, path, J_ref, g, log, t, extra=None) -> Solve:
        """The session's answer: the iterate's gain, S_i and multipliers when ``path`` names a
        converged solve; otherwise the gain only, described in ``stats["best_point"]``."""
        p = self.problem
        stats = dict(stats)
        stats["iter_count"] = int(sum(r.get("iter") or 0 for r in log))
        stats["rounds"] = log
        stats["path"] = path
        stats.update(extra or {})
        elapsed = time.perf_counter() - t
        C = self.sc.gain_from_scaled(it.Cs)
        if path not in CONVERGED_PATHS:
            if stats.get("return_status") == "Solve_Succeeded":  # converged, but not to a stable loop
                stats["return_status"] = "Maximum_Iterations_Exceeded"
            if path in (None, "start"):
                stats["best_point"] = "the start gain (no round improved on it)"
            elif path.endswith("(last accepted round)"):
                stats["best_point"] = (
                    f"the last accepted proximal round's of the {path.split(' (')[0]} (stabilizing, not optimal)"
                )
            else:
                stats["best_point"] = f"the {path}"
            return Solve(C, None, None, stats, elapsed, J_ref)
        _, S = g.unpack(it.x)
        S = self.sc.S_from_scaled(S)  # diagonal scalings: they broadcast over the points
        Lam = g.multipliers(it.lam_g)
        L_mult = self.sc.L_from_scaled(Lam) * J_ref
        with np.errstate(divide="ignore", invalid="ignore"):
            L_mult = L_mult / p.weights[:, None, None]
        return Solve(C, S, L_mult, stats, elapsed, J_ref)


def _round_tol(gradient: float) -> float:
    """A proximal round's tolerance from the gradient the last accepted round left (``rho ||c - c_ref||``):
    loose while it is large, as tight as the stationarity test needs once it is small; three levels, so
    that a problem's rounds use at most three Ipopt solvers."""
    for level in PROX_ROUND_TOLS:
        if gradient >= 100.0 * level:
            return level
    return 0.0


def _factor(S: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of a stack of symmetric matrices, a semidefinite one nudged."""
    out = np.empty_like(S)
    n = S.shape[1]
    for i in range(S.shape[0]):
        try:
            out[i] = np.linalg.cholesky(S[i])
        except np.linalg.LinAlgError:  # semidefinite S (Q singular): nudge it
            lam = np.linalg.eigvalsh(S[i])
            out[i] = np.linalg.cholesky(S[i] + (1e-8 * max(lam[-1], 1.0) - min(lam[0], 0.0)) * np.eye(n))
    return out


def _hurwitz(T: np.ndarray) -> bool:
    ev = np.linalg.eigvals(T)
    return bool(np.isfinite(ev).all() and ev.real.max() < 0)


def _hurwitz_certificate(T: np.ndarray) -> np.ndarray:
    """P with T^H P + P T + I = 0 for T shifted left just past its abscissa if it is not Hurwitz."""
    k = T.shape[0]
    a = np.linalg.eigvals(T).real.max()
    if a >= 0:
        T = T - (a + 0.01) * np.eye(k)
    P = solve_continuous_lyapunov(T.conj().T, -np.eye(k))
    return 0.5 * (P + P.conj().T)


def _cap_factor(P: np.ndarray, trace_max: float) -> np.ndarray:
    """The Cholesky factor of P, scaled so that its trace is at most half of ``trace_max``."""
    tr = float(np.trace(P).real)
    if tr > 0.5 * trace_max:
        P = P * (0.5 * trace_max / tr)
    return np.linalg.cholesky(P)
