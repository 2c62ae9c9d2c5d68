"""The reduced-space method: the S_i eliminated, Newton's method on the free gains alone.

The full-space NLP (:mod:`mecc_nlp.methods.nlp`) carries the N symmetric Lyapunov
matrices as variables: N n(n+1)/2 of them, 1,500 at the paper's N = 100, and
Ipopt factors a KKT system of that size at every iteration. Here the Lyapunov
equations are solved instead, for all points at once by one eigendecomposition
per point (:mod:`mecc_nlp.lq.lyapunov`), and the expected cost is minimised over
the p free gain entries only, with its exact gradient (eq. 13) and exact
Hessian. For a direction D (a unit free entry) at each point:

    dA = -B D H,   dM = H^T (D^T R C + C^T R D) H,
    A^T dS + dS A + dA^T S + S dA + dM = 0,    A dL + dL A^T + dA L + L dA^T = 0,
    dG = 2 [ (R D H - B^T dS) L H^T + (R C H - B^T S) dL H^T ],

two more solves per direction and point. The step is Newton's, on the
Hessian with its eigenvalues floored at a small positive fraction of the
largest (a descent direction always), with a backtracking line search that
accepts only gains stabilizing every design point: the cost is finite only
there and grows without bound at the boundary, so the iterates stay inside.
Near the optimum the convergence is quadratic; the stopping test is the
Newton decrement ``g^T H^-1 g`` of the cost normalised by its value at the
start.

Everything runs in the scaled coordinates of :mod:`mecc_nlp.lq.scaling`, like
the other two methods, and the result is verified by the same independent
scipy check. Plain expected-cost problems only (the mean objective, no decay or
damping constraints): those stay with the full-space NLP.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mecc_nlp.errors import OptionError, ProblemError
from mecc_nlp.lq.cost import gradient_factor, spectral_abscissa
from mecc_nlp.lq.lyapunov import EigLyapunov
from mecc_nlp.lq.scaling import Scaling
from mecc_nlp.methods.base import Method, Outcome, StartPoint, register
from mecc_nlp.methods.start import plant_rate
from mecc_nlp.model.points import PointSet
from mecc_nlp.model.problem import Problem, gain_weight, loop_weight
from mecc_nlp.spec import DesignSpec, real_setting, whole_setting

#: Points per batch by default (ReducedSettings.chunk).
DEFAULT_CHUNK = 20_000

#: Under ``hessian="auto"``: exact Newton up to this many free gains p, BFGS above. The
#: exact Hessian costs 2 + 2p Lyapunov solves per point and iteration against BFGS's 2
#: and needs far fewer iterations (8-11 against 16-150). Measured on random families at
#: N = 25: Newton faster for n = 5..40 with p = 6 (0.45 s against 0.66 s at n = 40) and
#: for p = 24 (0.43 against 0.53 s); BFGS faster for p = 60 (0.48 against 0.72 s) and
#: p = 96 (2.1 against 4.2 s).
EXACT_HESSIAN_MAX_FREE = 40
#: Memory one batch of points may take. The exact Hessian holds about
#: HESSIAN_BYTES_PER_POINT * p * n^2 bytes per point (the p sensitivities dA, dS,
#: dL, ... of n x n matrices; 201 MB measured at n = 5, p = 5, N = 10,000 in one
#: batch), so the ``chunk`` option is cut to fit: at n = 40, p = 6 to 349 points.
HESSIAN_BATCH_BYTES = 2**29
HESSIAN_BYTES_PER_POINT = 160
#: BFGS tolerance on the normalised gradient (inf-norm) of the scaled free gains.
BFGS_GTOL = 1e-10

#: Eigenvalues of the Hessian are floored at this fraction of the largest.
HESSIAN_FLOOR = 1e-10
MAX_BACKTRACKS = 50
#: The first step's length at most this fraction of max(1, |x0|) (scaled gains); the
#: radius doubles after each full truncated step and shrinks to the step taken after a backtrack.
TRUST_START = 0.25
#: Problems with at least COARSE_MIN_POINTS points are first solved on an evenly spread
#: subset of COARSE_POINTS of them (:func:`_coarse_start`).
COARSE_MIN_POINTS = 100
COARSE_POINTS = 25
#: Intermediate gains checked for stability along each step.
PATH_CHECKS = 3


class ReducedCost:
    """Expected cost, gradient and Hessian on the free scaled gain entries.

    ``shift`` evaluates the plants ``A_i - shift I`` (the start-up homotopy).
    """

    def __init__(self, problem: Problem, shift: float = 0.0, chunk: int = DEFAULT_CHUNK):
        self.problem, self.shift, self.chunk = problem, float(shift), int(chunk)
        self.sc = Scaling.for_problem(problem)
        self.A, self.B, self.H = self.sc.plants(problem)
        self.Q, self.R, self.X0 = self.sc.weights(problem)
        self.N = self.sc.cross(problem)
        self.w = problem.weights
        d = problem.disturbance  # X0_i(C) = W_i W_i', W_i = B1 - B_i C D21 (scaled)
        self.dist = None if d is None else d.scaled(self.sc.tx, self.sc.tu, self.sc.ty)
        self.map = self.sc.gain_map(problem)  # the parameters: scaled independent entries
        self.free = self.map.independent  # (p, 2): input, output of each parameter's entry
        self.plain = self.map.is_mask  # each parameter one entry: unit directions below
        per_point = HESSIAN_BYTES_PER_POINT * max(self.n_free, 1) * problem.n_states**2
        self.chunk = max(1, min(self.chunk, HESSIAN_BATCH_BYTES // per_point))
        self.nfev = 0
        self._last: dict = {}  # the last point's factorisation, S, J and disturbance input W and X0, per chunk

    @property
    def n_free(self) -> int:
        return int(self.free.shape[0])

    def gain_scaled(self, x: np.ndarray) -> np.ndarray:
        return self.map.gain(x)

    def gain(self, x: np.ndarray) -> np.ndarray:
        """The physical gain of the scaled parameters ``x``."""
        return self.sc.gain_from_scaled(self.gain_scaled(x))

    def direction(self, d: np.ndarray) -> np.ndarray:
        """The physical change of the gain along a change ``d`` of the scaled parameters."""
        return self.sc.gain_from_scaled(self.map.direction(d))

    def x_of(self, C: np.ndarray) -> np.ndarray:
        return self.map.theta(self.sc.gain_to_scaled(C))

    def __call__(self, x: np.ndarray, order: int = 0):
        """``J`` (inf unless every point is stable), and with ``order`` 1 or 2 the gradient and Hessian."""
        self.nfev += 1
        Cs = self.gain_scaled(x)
        p = self.n_free
        J, g, Hm = 0.0, np.zeros(p), np.zeros((p, p))
        for lo in range(0, self.problem.n_points, self.chunk):
            part = self._chunk(slice(lo, lo + self.chunk), Cs, order)
            if part is None:
                return (np.inf, None, None) if order else np.inf
            J += part[0]
            if order >= 1:
                g += part[1]
            if order >= 2:
                Hm += part[2]
        if order == 0:
            return J
        return J, g, (0.5 * (Hm + Hm.T) if order >= 2 else None)

    def _chunk(self, sl: slice, Cs: np.ndarray, order: int):
        A, B, H, w = self.A[sl], self.B[sl], self.H[sl], self.w[sl]
        Ac = self.problem.shift_loop(A - B @ Cs @ H, self.shift)
        disc = self.problem.discrete
        key = (Cs.tobytes(), sl.start)
        dist = self.dist
        if key in self._last:  # the line search's accepted point, now asked for derivatives
            E, RCH, S, J, Wd, X0 = self._last[key]
        else:
            E = EigLyapunov(Ac, discrete=disc)
            if not E.stable():
                return None
            CH = Cs @ H
            RCH = gain_weight(self.R, self.N, CH)  # R C H - N^T, (M, m, n)
            M0 = loop_weight(self.Q, self.R, self.N, CH)  # Q + H^T C^T R C H - N C H - H^T C^T N^T
            S = E.solve_transposed(M0, symmetric=True)
            if dist is None:
                Wd, X0 = None, self.X0
                J = float(w @ np.einsum("ijk,jk->i", S, X0))
            else:  # the covariance of the disturbance through the measurement, and its feedthrough
                Wd = dist.input(B, Cs)  # (M, n, nw)
                X0 = Wd @ np.swapaxes(Wd, 1, 2)
                J = float(w @ np.einsum("ijk,ijk->i", S, X0)) + float(w.sum()) * dist.feedthrough(Cs)
            if sl.start == 0:
                self._last.clear()
            self._last[key] = (E, RCH, S, J, Wd, X0)
        if order == 0:
            return (J,)
        L = E.solve(X0, symmetric=True)
        Err = gradient_factor(RCH, B, S, Ac, self.problem.dt, self.shift)  # R C H - N^T - B^T S (Ac), (M, m, n)
        LHt = L @ np.swapaxes(H, 1, 2)  # (M, n, m')
        G = 2.0 * np.einsum("i,iab->ab", w, Err @ LHt)
        if dist is not None:  # X0_i(C) and the feedthrough: -2 B'S W D21' - 2 D12'(D11 - D12 C D21) D21'
            G = G + dist.gradient(B, S, Cs, w, float(w.sum()), W=Wd)
        a, b = self.free[:, 0], self.free[:, 1]
        g = G[a, b] if self.plain else self.map.pull(G)
        if order == 1:
            return J, g, None
        # (discrete time: dA times the shift's factor f = exp(-shift dt), as Ac = f (A - B C H))
        f = np.exp(-self.shift * self.problem.dt) if self.problem.dt is not None else 1.0  # (disc)
        if self.plain:
            # directions D_k = e_a e_b^T for each free entry k: dA = -B[:, a] H[b, :]
            Bk = np.moveaxis(B[:, :, a], 2, 0)  # (p, M, n)
            Hk = np.moveaxis(H[:, b, :], 1, 0)  # (p, M, n)
            dA = -f * Bk[..., :, None] * Hk[..., None, :]  # (p, M, n, n)
            RCHa = np.moveaxis(RCH[:, a, :], 1, 0)  # (p, M, n): (R C H - N^T)[a, :]
            R_ab = self.R[:, a].T  # (p, m): R[:, a] as rows
            out = Hk[..., :, None] * RCHa[..., None, :]
            # (R D H)_k = R[:, a] H[b, :]: (p, M, m, n)
            RDH = R_ab[:, None, :, None] * Hk[:, :, None, :]
        else:
            # directions D_k = E_k, the parameters' basis: dA = -B E_k H
            DH = np.einsum("kab,ibn->kian", self.map.basis, H)  # (p, M, m, n)
            dA = -f * (B[None] @ DH)
            out = np.swapaxes(DH, -1, -2) @ RCH[None]  # (E_k H)' (R C H - N^T)
            RDH = self.R @ DH
        dM = out + np.swapaxes(out, -1, -2)
        dAt = np.swapaxes(dA, -1, -2)
        Bt = np.swapaxes(B, 1, 2)
        dX0: float | np.ndarray = 0.0
        if dist is not None:  # dW_k = -B E_k D21, dX0_k = dW W' + W dW'
            DD = self.map.basis @ dist.D21  # (p, m, nw)
            dW = -np.einsum("iam,kmw->kiaw", B, DD)  # (p, M, n, nw)
            dX0 = dW @ np.swapaxes(Wd, 1, 2)[None]
            dX0 = dX0 + np.swapaxes(dX0, -1, -2)
        if disc:  # differentiate the Stein equations and Err = E - f B'S Ac
            AcT = np.swapaxes(Ac, -1, -2)
            dS = E.solve_transposed(dAt @ S @ Ac + AcT @ S @ dA + dM, symmetric=True)
            dL = E.solve(dA @ L @ AcT + Ac @ L @ dAt + dX0, symmetric=True)
            dErr = RDH - f * Bt @ (dS @ Ac + S @ dA)
        else:
            dS = E.solve_transposed(dAt @ S + S @ dA + dM, symmetric=True)
            dL = E.solve(dA @ L + L @ dAt + dX0, symmetric=True)
            dErr = RDH - Bt @ dS
        dG = dErr @ LHt + Err @ dL @ np.swapaxes(H, 1, 2)  # (p, M, m, m')
        dG = 2.0 * np.einsum("i,kiab->kab", w, dG)
        if dist is not None:  # d(-2 B'S W D21') = -2 B'(dS W + S dW) D21'; the feedthrough's 2 D12'D12 E_k D21 D21'
            dSW = dS @ Wd[None] + S[None] @ dW
            dG = dG - 2.0 * np.einsum("i,iam,kian,bn->kmb", w, B, dSW, dist.D21)
            if dist.D11 is not None:
                dG = dG + 2.0 * float(w.sum()) * (dist.D12.T @ dist.D12) @ DD @ dist.D21.T
        if self.plain:
            Hm = dG[:, a, b]  # Hm[k, l] = d g_l / d x_k
        else:
            Hm = np.einsum("lab,kab->kl", self.map.basis, dG)
        return J, g, Hm


def _nonfinite_start(cost: ReducedCost) -> str:
    """Why the cost of a stabilizing start is not finite: the words of an extreme problem."""
    note = cost.problem.weight_note()
    return (
        "the expected cost of the start gain is not finite in double precision although the gain stabilizes "
        "every design point" + (f": {note}" if note else "; check the scaling of the plant and the weights")
    )


def newton(cost: ReducedCost, x0: np.ndarray, *, tol: float, max_iter: int) -> dict:
    """Minimise ``cost`` from the stabilizing ``x0``; returns x, status, iterations, history.

    A trust region on the step length keeps the early steps local (from a start
    near the stability boundary a full Newton step can jump across an unstable
    band into another, worse, component of the stabilizing set), and a step is
    taken only if the closed loops stay stable along it, checked at
    ``PATH_CHECKS`` intermediate gains.
    """
    J0 = cost(x0)
    if not np.isfinite(J0):
        raise ProblemError(_nonfinite_start(cost))
    scale = 1.0 / J0
    x = np.array(x0, dtype=float)
    radius = TRUST_START * max(1.0, float(np.linalg.norm(x)))
    J, g, Hm = cost(x, 2)
    status, message = "iteration_limit", f"{max_iter} Newton iterations without convergence"
    it = 0
    for it in range(1, max_iter + 1):
        gs, Hs = g * scale, Hm * scale
        lam, U = np.linalg.eigh(Hs)
        floor = HESSIAN_FLOOR * max(float(np.abs(lam).max()), 1e-300)
        step = -U @ ((U.T @ gs) / np.maximum(np.abs(lam), floor))
        dec = float(-gs @ step)  # Newton decrement^2 of the normalised cost
        if dec <= tol:
            status, message = "optimal", f"Newton decrement {dec:.1e} <= {tol:.0e}"
            it -= 1
            break
        length = float(np.linalg.norm(step))
        truncated = length > radius
        if truncated:
            step *= radius / length
        slope = float(gs @ step)
        alpha, accepted = 1.0, False
        # near convergence the decrease sought is at the cost's rounding level: a few tries only
        for _ in range(MAX_BACKTRACKS if dec > 1e-10 else 3):
            xt = x + alpha * step
            Jt = cost(xt)
            if np.isfinite(Jt) and (Jt - J) * scale <= 1e-4 * alpha * slope and path_stable(cost, x, xt):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            if dec <= 1e3 * tol + 1e-12:  # at the precision limit of the cost
                status, message = "optimal", f"Newton decrement {dec:.1e}: no further decrease at double precision"
            else:
                status, message = "inaccurate", f"line search failed (Newton decrement {dec:.1e})"
            break
        if alpha < 1.0:
            radius = alpha * min(length, radius)
        elif truncated:
            radius *= 2.0
        x = xt
        J, g, Hm = cost(x, 2)
    return {"x": x, "J": J, "status": status, "message": message, "nit": it, "nfev": cost.nfev}


def path_stable(cost: ReducedCost, x: np.ndarray, xt: np.ndarray) -> bool:
    """Every closed loop stable at the intermediate gains of the segment x -> xt.

    Skipped for short steps (below 1e-3 of max(1, |x|)): the eigenvalues move
    continuously and the end points are stable.
    """
    if np.linalg.norm(xt - x) <= 1e-3 * max(1.0, float(np.linalg.norm(x))):
        return True
    ts = np.linspace(0.0, 1.0, PATH_CHECKS + 2)[1:-1]
    Cs = np.stack([cost.gain_scaled(x + t * (xt - x)) for t in ts])  # (T, m, m')
    Ac = cost.A[None] - cost.B[None] @ Cs[:, None] @ cost.H[None]  # (T, N, n, n)
    return bool(cost.problem.loop_eigvals(Ac).real.max() < cost.shift)


def quasi_newton(cost: ReducedCost, x0: np.ndarray, *, gtol: float, max_iter: int) -> dict:
    """BFGS (scipy) on the batched cost and gradient, normalised by the start's cost.

    A gain that destabilizes a point has infinite cost, which the line search
    backs away from (as in the paper's method, :mod:`mecc_nlp.methods.gradient`).
    """
    from scipy.optimize import minimize

    J0 = cost(x0)
    if not np.isfinite(J0):
        raise ProblemError(_nonfinite_start(cost))

    def f(x):
        J, g, _ = cost(x, 1)
        if not np.isfinite(J):
            return np.inf, np.zeros_like(x)
        return J / J0, g / J0

    res = minimize(f, np.asarray(x0, dtype=float), jac=True, method="BFGS", options={"gtol": gtol, "maxiter": max_iter})
    # BFGS often ends with "precision loss" at a converged point: the verification judges the gradient
    status = "iteration_limit" if res.status == 1 else ("optimal" if np.isfinite(res.fun) else "invalid_number")
    return {"x": res.x, "J": res.fun * J0, "status": status, "message": f"BFGS: {res.message}", "nit": res.nit,
            "nfev": cost.nfev}  # fmt: skip


def _hessian_mode(problem: Problem, mode: str) -> str:
    if mode not in ("auto", "exact", "bfgs"):
        raise OptionError(f"options['hessian'] must be 'auto', 'exact' or 'bfgs'; got {mode!r}")
    if mode == "auto":
        return "exact" if problem.n_free <= EXACT_HESSIAN_MAX_FREE else "bfgs"
    return mode


def _minimise(
    problem: Problem, C0: np.ndarray, shift: float, mode: str, loose: bool, opts: dict | None = None, cost=None
):
    """A loose (start-up) or full solve from C0; ``cost`` reuses a ReducedCost of ``problem`` and its cache."""
    if cost is None:
        cost = ReducedCost(problem, shift, chunk=(opts or {}).get("chunk", DEFAULT_CHUNK))
    x0 = cost.x_of(C0)
    opts = {} if opts is None else opts  # (only a loose solve may go without them)
    if mode == "exact":
        tol, it = (1e-8, 30) if loose else (opts["tol"], opts["max_iter"])
        return cost, newton(cost, x0, tol=tol, max_iter=it)
    gtol, it = (1e-4, 200) if loose else (BFGS_GTOL, 10 * opts["max_iter"])
    return cost, quasi_newton(cost, x0, gtol=gtol, max_iter=it)


def _coarse_start(full: ReducedCost, C0: np.ndarray, mode: str) -> tuple[np.ndarray, dict | None]:
    """For many points, first solve on an evenly spread subset of about COARSE_POINTS of them.

    Newton needs its 10-14 iterations mostly to get from the start into the region
    of quadratic convergence; on the subset they cost N / COARSE_POINTS times less,
    and the subset's optimum is close to the full one (the expected cost is a
    smooth average over the points). Kept only if it stabilizes every point and
    lowers the full cost; else the start is used as it was. ``full`` is the cost on
    every point (its cache then serves the full solve's first evaluations).
    """
    problem = full.problem
    N = problem.n_points
    if N < COARSE_MIN_POINTS:
        return C0, None
    idx = np.unique(np.linspace(0, N - 1, COARSE_POINTS).round().astype(int))
    pts = problem.points
    w = pts.weights[idx]
    if not (w.sum() > 0):
        return C0, None
    sub = problem.with_points(
        PointSet(pts.w[idx], w / w.sum(), pts.coords[idx], pts.coord_names, pts.coord_units, rule="subset")
    )
    cost_sub, out = _minimise(sub, C0, 0.0, mode, loose=True)
    C1 = cost_sub.gain(out["x"])
    J0, J1 = full(full.x_of(C0)), full(full.x_of(C1))
    info = {"points": int(idx.size), "iterations": int(out["nit"]), "used": bool(np.isfinite(J1) and J1 < J0)}
    return (C1 if info["used"] else C0), info


def stage(problem: Problem, C: np.ndarray, shift: float) -> np.ndarray:
    """A loose solve of the plants ``A_i - shift I`` from C (which stabilizes them): the start
    search's stage solver (:mod:`mecc_nlp.methods.start`), the same for every method."""
    cost, out = _minimise(problem, C, shift, _hessian_mode(problem, "auto"), loose=True)
    return cost.gain(out["x"])


@dataclass(frozen=True)
class ReducedSettings:
    """Settings of the reduced method.

    ``hessian``: ``"exact"`` (Newton), ``"bfgs"`` (quasi-Newton on the same batched
    gradient) or ``"auto"`` (exact up to :data:`EXACT_HESSIAN_MAX_FREE` free gains);
    ``tol``: on the Newton decrement of the normalised cost (about the cost error
    left); ``max_iter``: Newton iterations (BFGS gets ten times as many);
    ``chunk``: points per batch (bounds the memory of the Hessian's solves).
    """

    hessian: str = "auto"
    tol: float = 1e-16
    max_iter: int = 100
    chunk: int = 20_000

    def __post_init__(self) -> None:
        if self.hessian not in ("auto", "exact", "bfgs"):
            raise OptionError(f"options['hessian'] must be 'auto', 'exact' or 'bfgs'; got {self.hessian!r}")
        object.__setattr__(self, "tol", real_setting("tol", self.tol, strict=False, what="a tolerance"))
        object.__setattr__(self, "max_iter", whole_setting("max_iter", self.max_iter))
        object.__setattr__(self, "chunk", whole_setting("chunk", self.chunk, 1))


class ReducedMethod(Method):
    """Newton's method on the free gains with the S_i eliminated (this module)."""

    name = "reduced"
    title = "the reduced method"
    summary = "reduced-space Newton on the gains (S_i eliminated), exact gradient and Hessian"
    Settings = ReducedSettings

    def solve(self, problem: Problem, start: StartPoint, spec: DesignSpec, settings: ReducedSettings) -> Outcome:
        mode = _hessian_mode(problem, settings.hessian)
        opts = {"tol": settings.tol, "max_iter": settings.max_iter, "chunk": settings.chunk}
        t0 = time.perf_counter()
        cost = ReducedCost(problem, chunk=settings.chunk)
        C0 = start.gain
        stats: dict = {"hessian": mode}
        record = {}
        if not start.given:
            C0, record["coarse"] = _coarse_start(cost, C0, mode)
        cost.nfev = 0  # count the full solve's evaluations only
        t1 = time.perf_counter()
        cost, out = _minimise(problem, C0, 0.0, mode, loose=False, opts=opts, cost=cost)
        message = f"reduced space, {'Newton' if mode == 'exact' else 'quasi-Newton'}: {out['message']}"
        if mode == "bfgs" and out["status"] != "optimal" and settings.hessian == "auto":
            polish = _newton_polish(cost, out, settings)
            if polish is not None:
                out, message = polish, f"{message}; then Newton from its last point: {polish['message']}"
                stats["polish_iterations"] = polish["nit"] - polish["bfgs_nit"]
        t2 = time.perf_counter()
        C = cost.gain(out["x"])
        if out["status"] != "optimal":
            message += boundary_note(problem, C)
        stats["nfev"] = out["nfev"]
        return Outcome(
            gain=C,
            termination=out["status"],
            message=message,
            nit=out["nit"],
            stats=stats,
            timings={"solve": t2 - t1, **({"coarse": t1 - t0} if record.get("coarse") else {})},
            start_record=record,
        )


#: Under ``hessian="auto"``, a BFGS solve that ends unconverged is finished by exact Newton from
#: its last point when there are at most this many free gains (the exact Hessian's 2 + 2p solves
#: per point are then still affordable for the few iterations left near the optimum).
POLISH_MAX_FREE = 120
POLISH_MAX_ITER = 30


def _newton_polish(cost: ReducedCost, out: dict, settings: ReducedSettings) -> dict | None:
    """Newton from an unconverged BFGS point (a compensator's many flat directions slow BFGS down);
    its record with the iterations of both, or None when not applicable or not better."""
    if cost.n_free > POLISH_MAX_FREE or not np.isfinite(cost(out["x"])):
        return None
    more = newton(cost, out["x"], tol=settings.tol, max_iter=POLISH_MAX_ITER)
    if not (more["status"] == "optimal" or more["J"] < out["J"]):
        return None
    return {**more, "nit": out["nit"] + more["nit"], "bfgs_nit": out["nit"]}


def boundary_note(problem: Problem, C: np.ndarray) -> str:
    """``"; the closed loop at design point i ... is on its stability boundary ..."`` or ``""``:
    why an unconverged solve may be unable to converge (the infimum is not attained)."""
    absc = spectral_abscissa(problem, C)
    i = int(np.argmax(absc))
    if absc[i] > -1e-6 * plant_rate(problem):
        return (
            f"; the closed loop at design point {i} ({problem.points.label(i)}) is on its stability boundary "
            f"(max Re {absc[i]:+.2e}, weight {problem.weights[i]:.3g}): the infimum is not attained there"
        )
    return ""


register(ReducedMethod, auto_rank=10)
