"""A problem in the NLP's scaled coordinates, solvable at several shifts and starts.

:class:`Session` holds the scaled plant data and one :class:`~mecc_nlp.methods.nlp.graph.NLPGraph`,
computes exact start points and multipliers (eq. (7) and (14) at the start gain), and
solves from a stabilizing gain by proximal rounds and then the exact problem. Each
solve returns a :class:`Solve` record.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import cholesky, solve_continuous_lyapunov, solve_discrete_lyapunov

from mecc_nlp.lq.cost import evaluate, gradient_factor, solve_L, solve_S, spectral_abscissa
from mecc_nlp.lq.scaling import Scaling
from mecc_nlp.methods.nlp.graph import CERT_TRACE_MAX, NLPGraph
from mecc_nlp.model.problem import Problem, gain_weight, loop_weight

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
    # MUMPS's analysis phase without its permuting and scaling passes, AMF ordering: the same
    # iterates, a faster factorisation of the many small per-point blocks (benchmarks/NLP_OPTIONS.md)
    "mumps_permuting_scaling": 0,
    "mumps_scaling": 0,
    "mumps_pivot_order": 6,
    "warm_start_init_point": "yes",  # use the exact start multipliers (see Session.start_point)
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


@dataclass(frozen=True)
class _Round:
    """One Ipopt call of a session: the gain reached (physical), the scaled Cholesky factors of
    the S_i, Ipopt's solution dict and statistics, and the cost the objective was divided by."""

    gain: np.ndarray
    factors: np.ndarray
    solution: dict
    stats: dict
    J_ref: float

    @property
    def return_status(self) -> str | None:
        return self.stats.get("return_status")


class Session:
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
        self.nlp = NLPGraph(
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
        return _Round(self.sc.gain_from_scaled(Cs), Ls, sol, stats, J_ref)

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
            r = self._round(prox_solver, C, sigma, rho, None)
            C_new = r.gain
            iters += r.stats.get("iter_count", 0)
            ok = r.return_status == "Solve_Succeeded" and (spectral_abscissa(p, C_new).max() < sigma)
            sc_step = np.linalg.norm(self.sc.gain_to_scaled(C_new - C)[p.mask])
            rounds.append(
                {"rho": rho, "status": r.return_status, "iter": r.stats.get("iter_count"), "step": float(sc_step)}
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
        exact = self._round(solver, C, sigma, 0.0, None)
        stats, J_ref = exact.stats, exact.J_ref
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
            return Solve(C, None, None, stats, elapsed, J_ref)
        Ss = exact.factors @ exact.factors.transpose(0, 2, 1)
        S = np.stack([self.sc.S_from_scaled(Si) for Si in Ss])
        C = exact.gain
        Lam = self.nlp.multipliers(exact.solution["lam_g"].full())
        L_mult = np.stack([self.sc.L_from_scaled(Li) for Li in Lam]) * J_ref
        with np.errstate(divide="ignore", invalid="ignore"):
            L_mult = L_mult / p.weights[:, None, None]
        return Solve(C, S, L_mult, stats, elapsed, J_ref)
