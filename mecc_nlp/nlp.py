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
from scipy.linalg import cholesky, solve_continuous_lyapunov

from .cost import evaluate
from .errors import OptionError, check_options
from .problem import Problem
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
    "grid": None,  # post-check grid, points per envelope coordinate (default 101)
    "spec": None,  # post-check specification, a mecc_nlp.analysis.Spec (default: stable everywhere)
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


class _NLP:
    """The CasADi NLP for one problem structure (sizes, mask, N)."""

    def __init__(self, n: int, m: int, mp: int, mask: np.ndarray, N: int, ipopt: dict):
        self.n, self.m, self.mp, self.N, self.mask = n, m, mp, N, mask
        nf = int(mask.sum())
        nt = n * (n + 1) // 2
        self.nf, self.nt = nf, nt
        il, jl = np.tril_indices(n)
        iu, ju = np.triu_indices(n)
        self.il, self.jl, self.iu, self.ju = il, jl, iu, ju

        # ---- per-point residual, built once (SX: cheap, sparse derivatives)
        c = ca.SX.sym("c", nf)
        l = ca.SX.sym("l", nt)
        a = ca.SX.sym("a", n * n)
        b = ca.SX.sym("b", n * m)
        h = ca.SX.sym("h", mp * n)
        qrx = ca.SX.sym("qrx", n * n + m * m + n * n)  # Q, R, X0 (scaled), column-major
        sigma = ca.SX.sym("sigma")
        Cm = ca.SX.zeros(m, mp)
        for k, (i, j) in enumerate(np.argwhere(mask)):
            Cm[int(i), int(j)] = c[k]
        Lm = ca.SX.zeros(n, n)
        for k in range(nt):
            Lm[int(il[k]), int(jl[k])] = l[k]
        A = ca.reshape(a, n, n)
        B = ca.reshape(b, n, m)
        H = ca.reshape(h, mp, n)
        Q = ca.reshape(qrx[: n * n], n, n)
        R = ca.reshape(qrx[n * n : n * n + m * m], m, m)
        X0 = ca.reshape(qrx[n * n + m * m :], n, n)
        S = ca.mtimes(Lm, Lm.T)
        Ac = A - ca.mtimes([B, Cm, H]) - sigma * ca.SX.eye(n)
        CH = ca.mtimes(Cm, H)
        Res = ca.mtimes(S, Ac) + ca.mtimes(Ac.T, S) + Q + ca.mtimes([CH.T, R, CH])
        res = ca.vertcat(*[Res[int(i), int(j)] for i, j in zip(iu, ju)])
        tr = ca.sum1(ca.sum2(S * X0))
        point = ca.Function("point", [c, l, a, b, h, qrx, sigma], [res, tr])
        mapped = point.map(N, "serial")

        # ---- the NLP: x = [c; l_1; ...; l_N], parameters = data
        xc = ca.MX.sym("c", nf)
        xl = ca.MX.sym("l", nt, N)
        pa = ca.MX.sym("A", n * n, N)
        pb = ca.MX.sym("B", n * m, N)
        ph = ca.MX.sym("H", mp * n, N)
        pq = ca.MX.sym("QRX", n * n + m * m + n * n)
        pw = ca.MX.sym("w", N)
        ps = ca.MX.sym("sigma")
        pj = ca.MX.sym("J_ref")
        pr = ca.MX.sym("rho")
        pc = ca.MX.sym("c_ref", nf)
        res_all, tr_all = mapped(xc, xl, pa, pb, ph, pq, ps)
        f = ca.mtimes(tr_all, pw) / pj + 0.5 * pr * ca.sumsqr(xc - pc)
        x = ca.vertcat(xc, ca.vec(xl))
        p = ca.vertcat(ca.vec(pa), ca.vec(pb), ca.vec(ph), pq, pw, ps, pj, pr, pc)
        self.expr = {"x": x, "p": p, "f": f, "g": ca.vec(res_all)}
        self._solvers: dict = {}
        self.solver = self.solver_for(ipopt)
        lbx = np.full((nt, N), -np.inf)
        lbx[il == jl, :] = 0.0
        self.lbx = np.concatenate([np.full(nf, -np.inf), lbx.reshape(-1, order="F")])

    def solver_for(self, ipopt: dict):
        """Ipopt on this NLP with the given options (cached: the graph is shared)."""
        key = tuple(sorted((k, repr(v)) for k, v in ipopt.items()))
        if key not in self._solvers:
            self._solvers[key] = ca.nlpsol(
                "mecc", "ipopt", self.expr, {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
            )
        return self._solvers[key]

    def params(self, As, Bs, Hs, Qs, Rs, X0s, w, sigma, J_ref, rho=0.0, c_ref=None) -> np.ndarray:
        def cols(M):  # N x r x c -> (r*c) x N, each column a column-major vec
            return M.transpose(0, 2, 1).reshape(M.shape[0], -1).T

        qrx = np.concatenate([Qs.reshape(-1, order="F"), Rs.reshape(-1, order="F"), X0s.reshape(-1, order="F")])
        return np.concatenate(
            [
                cols(As).reshape(-1, order="F"),
                cols(Bs).reshape(-1, order="F"),
                cols(Hs).reshape(-1, order="F"),
                qrx,
                w,
                [sigma, J_ref, rho],
                np.zeros(self.nf) if c_ref is None else c_ref,
            ]
        )

    def x0(self, cs: np.ndarray, Ls: np.ndarray) -> np.ndarray:
        return np.concatenate([cs, Ls[:, self.il, self.jl].T.reshape(-1, order="F")])

    def unpack(self, x: np.ndarray):
        x = np.asarray(x).reshape(-1)
        cs = x[: self.nf]
        l = x[self.nf :].reshape(self.nt, self.N, order="F")
        Ls = np.zeros((self.N, self.n, self.n))
        Ls[:, self.il, self.jl] = l.T
        return cs, Ls

    def lam_g(self, Lam: np.ndarray) -> np.ndarray:
        """Constraint multipliers (upper triangles, off-diagonals doubled) from symmetric matrices."""
        lam = Lam[:, self.iu, self.ju] * np.where(self.iu == self.ju, 1.0, 2.0)
        return lam.T.reshape(-1, order="F")

    def multipliers(self, lam_g: np.ndarray) -> np.ndarray:
        lam = np.asarray(lam_g).reshape(self.nt, self.N, order="F")
        Lam = np.zeros((self.N, self.n, self.n))
        Lam[:, self.iu, self.ju] = lam.T
        off = self.iu != self.ju
        Lam[:, self.ju[off], self.iu[off]] = lam.T[:, off]
        Lam[:, self.iu[off], self.ju[off]] *= 0.5
        Lam[:, self.ju[off], self.iu[off]] *= 0.5
        return Lam


class _Session:
    """A problem in scaled coordinates with its NLP, solvable at several shifts and starts."""

    def __init__(self, problem: Problem, opts: dict):
        self.problem = problem
        self.sc = Scaling.for_problem(problem)
        self.As, self.Bs, self.Hs = self.sc.plants(problem)
        self.Qs, self.Rs, self.X0s = self.sc.weights(problem)
        ip = dict(IPOPT_DEFAULTS)
        if opts["verbose"]:
            ip.update({"print_level": 5, "sb": "no"})
        ip.update(opts["ipopt"] or {})
        self.ipopt = ip
        t = time.perf_counter()
        self.nlp = _NLP(problem.n_states, problem.n_inputs, problem.n_outputs, problem.mask, problem.n_points, ip)
        self.build_time = time.perf_counter() - t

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
        Ac = self.As - self.Bs @ Cs @ self.Hs - sigma * np.eye(n)
        Ls = np.empty_like(Ac)
        Lam = np.empty_like(Ac)
        for i in range(Ac.shape[0]):
            Lam[i] = solve_continuous_lyapunov(Ac[i], -self.X0s)
            CH = Cs @ self.Hs[i]
            M = self.Qs + CH.T @ self.Rs @ CH
            S = solve_continuous_lyapunov(Ac[i].T, -M)
            S = 0.5 * (S + S.T)
            try:
                Ls[i] = cholesky(S, lower=True)
            except np.linalg.LinAlgError:  # semidefinite S (Q singular): nudge it
                lam = np.linalg.eigvalsh(S)
                Ls[i] = cholesky(S + (1e-8 * max(lam[-1], 1.0) - min(lam[0], 0.0)) * np.eye(n), lower=True)
        return Cs[self.problem.mask], Ls, Lam

    def _round(self, solver, C0: np.ndarray, sigma: float, rho: float, c_ref: np.ndarray | None):
        p = self.problem
        J_ref = evaluate(p, C0, shift=sigma).cost
        cs0, Ls0, Lam0 = self.start_point(C0, sigma)
        lam_g0 = self.nlp.lam_g(Lam0 * (p.weights / J_ref)[:, None, None])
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
        )
        sol = solver(x0=self.nlp.x0(cs0, Ls0), lam_g0=lam_g0, p=params, lbx=self.nlp.lbx, lbg=0.0, ubg=0.0)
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
            ok = st.get("return_status") == "Solve_Succeeded" and (
                np.linalg.eigvals(p.closed_loop(C_new)).real.max() < sigma
            )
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
        Ss = Ls @ Ls.transpose(0, 2, 1)
        S = np.stack([self.sc.S_from_scaled(Si) for Si in Ss])
        if stats.get("return_status") != "Solve_Succeeded":
            # the exact solve failed: report the last gain known to stabilize, labelled as such
            stats["best_point"] = (
                "the last accepted proximal round's (stabilizing, not optimal)"
                if accepted
                else "the start gain (no round improved on it)"
            )
            return C, None, None, stats, elapsed, J_ref
        C = C_exact
        Lam = self.nlp.multipliers(sol["lam_g"].full())
        L_mult = np.stack([self.sc.L_from_scaled(Li) for Li in Lam]) * J_ref
        with np.errstate(divide="ignore", invalid="ignore"):
            L_mult = L_mult / p.weights[:, None, None]
        return C, S, L_mult, stats, elapsed, J_ref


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
    t0 = time.perf_counter()
    session = _Session(problem, opts)
    t_build = time.perf_counter() - t0
    sessions = {problem.mask.tobytes(): session}

    def stage(p: Problem, C: np.ndarray, sigma: float) -> np.ndarray:
        s = sessions.get(p.mask.tobytes())
        if s is None:
            s = sessions[p.mask.tobytes()] = _Session(p, opts)
        return s.solve(C, sigma, ipopt={"tol": opts["stage_tol"], "max_iter": 500}, prox_start=opts["prox"])[0]

    try:
        C0, start_info = obtain_start(problem, start, stage)
    except NoStabilizingStart as err:
        return no_start_result(
            problem,
            err,
            "nlp",
            {"build": t_build, "start": time.perf_counter() - t0 - t_build},
            grid=opts["grid"],
            spec=opts["spec"],
        )
    t1 = time.perf_counter()
    C, S, L_mult, stats, t_solve, J_ref = session.solve(C0, 0.0, prox_start=opts["prox"])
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
            "n_variables": session.nlp.nf + problem.n_points * session.nlp.nt,
            "n_constraints": problem.n_points * session.nlp.nt,
        },
        start=start_info,
        multipliers=L_mult,
        grid=opts["grid"],
        spec=opts["spec"],
    )
    res.timings["verify"] = time.perf_counter() - t2
    return res
