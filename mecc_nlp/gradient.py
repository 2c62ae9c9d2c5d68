"""The paper's gradient method: Lyapunov solves, gradient (13), quasi-Newton.

At each iterate the N Lyapunov equations (7) and (14) are solved by scipy's
Bartels-Stewart solver, the expected cost and its gradient (13) on the free
gain entries follow, and scipy's BFGS updates the free gains. The iteration
runs in the scaled coordinates of :mod:`mecc_nlp.scaling` (the same as the
NLP), with the cost divided by its value at the start, so that both methods
solve the same, equally conditioned problem. A gain that destabilizes a design
point has infinite cost, which the line search backs away from.

This is the reference the NLP is tested against.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from .cost import evaluate
from .errors import plain_options
from .problem import Problem
from .result import Result, build_result
from .scaling import Scaling
from .start import NoStabilizingStart, no_start_result, obtain_start

DEFAULTS = {
    "gtol": 1e-9,  # on the scaled, normalised gradient (inf-norm)
    "max_iter": 2000,
    "grid": None,  # post-check grid, points per envelope coordinate (default 101)
    "spec": None,  # post-check specification, a mecc_nlp.analysis.Spec (default: stable everywhere)
}


class _Objective:
    """Scaled, normalised cost and gradient on the free entries, with a cache."""

    def __init__(self, problem: Problem, scaling: Scaling, shift: float, J_ref: float):
        self.p, self.sc, self.shift, self.J_ref = problem, scaling, shift, J_ref
        self.mask = problem.mask
        self.nfev = 0
        self._key = None

    def gain(self, cs: np.ndarray) -> np.ndarray:
        Cs = np.zeros(self.mask.shape)
        Cs[self.mask] = cs
        return self.sc.gain_from_scaled(Cs)

    def __call__(self, cs: np.ndarray):
        key = cs.tobytes()
        if key != self._key:
            self.nfev += 1
            ev = evaluate(self.p, self.gain(cs), gradient=True, shift=self.shift)
            if np.isfinite(ev.cost):
                g = self.sc.gradient_to_scaled(ev.gradient)[self.mask] / self.J_ref
                self._val = (ev.cost / self.J_ref, g)
            else:
                self._val = (np.inf, np.zeros_like(cs))
            self._key = key
        return self._val


def _minimize(problem: Problem, C0: np.ndarray, shift: float, gtol: float, max_iter: int):
    sc = Scaling.for_problem(problem)
    J0 = evaluate(problem, C0, shift=shift).cost
    obj = _Objective(problem, sc, shift, J0)
    cs0 = sc.gain_to_scaled(C0)[problem.mask]
    res = minimize(obj, cs0, jac=True, method="BFGS", options={"gtol": gtol, "maxiter": max_iter})
    return obj.gain(res.x), res, obj.nfev


def solve_gradient(problem: Problem, *, start=None, options: dict | None = None) -> Result:
    """Minimise the expected cost by the paper's gradient method.

    Parameters
    ----------
    problem : Problem
    start : array_like or Result, optional
        An m x m' gain stabilizing every design point. Default: found
        automatically (see :mod:`mecc_nlp.start`).
    options : dict, optional
        ``gtol`` (BFGS tolerance on the scaled, normalised gradient, default
        1e-9), ``max_iter`` (default 2000), ``grid`` and ``spec`` (the
        envelope post-check's grid and specification).

    Returns
    -------
    Result
        ``method = "gradient"``.
    """
    opts = plain_options(options, DEFAULTS, "the gradient method")
    t0 = time.perf_counter()
    try:
        C0, start_info = obtain_start(problem, start, lambda p, C, s: _minimize(p, C, s, 1e-4, 200)[0])
    except NoStabilizingStart as err:
        return no_start_result(
            problem, err, "gradient", {"start": time.perf_counter() - t0}, grid=opts["grid"], spec=opts["spec"]
        )
    t1 = time.perf_counter()
    C, res, nfev = _minimize(problem, C0, 0.0, opts["gtol"], opts["max_iter"])
    t2 = time.perf_counter()
    # BFGS often ends with "precision loss" at a converged point: judge by the gradient
    if res.status == 1:
        status = "iteration_limit"
    elif not np.isfinite(res.fun):
        status = "invalid_number"
    else:
        status = "optimal"
    return build_result(
        problem,
        C,
        status=status,
        message=f"BFGS: {res.message}",
        method="gradient",
        nit=res.nit,
        timings={"start": t1 - t0, "solve": t2 - t1},
        solver_stats={"nfev": nfev, "scipy_status": int(res.status), "scipy_message": str(res.message)},
        start=start_info,
        grid=opts["grid"],
        spec=opts["spec"],
    )
