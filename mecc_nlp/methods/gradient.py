"""The paper's gradient method: Lyapunov solves, gradient (13), quasi-Newton.

At each iterate the N Lyapunov equations (7) and (14) are solved by scipy's
Bartels-Stewart solver, the expected cost and its gradient (13) on the free
gain entries follow, and scipy's BFGS updates the free gains. The iteration
runs in the scaled coordinates of :mod:`mecc_nlp.lq.scaling` (the same as the
other methods), with the cost divided by its value at the start, so that all
methods solve the same, equally conditioned problem. A gain that destabilizes a
design point has infinite cost, which the line search backs away from.

This is the reference the other methods are tested against.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from mecc_nlp.lq.cost import evaluate
from mecc_nlp.lq.scaling import Scaling
from mecc_nlp.methods.base import Method, Outcome, StartPoint, register
from mecc_nlp.model.problem import Problem
from mecc_nlp.spec import DesignSpec, real_setting, whole_setting


class _Objective:
    """Scaled, normalised cost and gradient on the gain parameters, with a cache."""

    def __init__(self, problem: Problem, scaling: Scaling, shift: float, J_ref: float):
        self.p, self.sc, self.shift, self.J_ref = problem, scaling, shift, J_ref
        self.map = scaling.gain_map(problem)  # the parameters: scaled independent entries
        self.nfev = 0
        self._key: bytes | None = None

    def gain(self, cs: np.ndarray) -> np.ndarray:
        return self.sc.gain_from_scaled(self.map.gain(cs))

    def __call__(self, cs: np.ndarray):
        key = cs.tobytes()
        if key != self._key:
            self.nfev += 1
            ev = evaluate(self.p, self.gain(cs), gradient=True, shift=self.shift)
            if np.isfinite(ev.cost):
                assert ev.gradient is not None  # (gradient=True: set at a finite cost)
                g = self.map.pull(self.sc.gradient_to_scaled(ev.gradient)) / self.J_ref
                self._val = (ev.cost / self.J_ref, g)
            else:
                self._val = (np.inf, np.zeros_like(cs))
            self._key = key
        return self._val


def _minimize(problem: Problem, C0: np.ndarray, shift: float, gtol: float, max_iter: int):
    sc = Scaling.for_problem(problem)
    J0 = evaluate(problem, C0, shift=shift).cost
    obj = _Objective(problem, sc, shift, J0)
    cs0 = obj.map.theta(sc.gain_to_scaled(C0))
    res = minimize(obj, cs0, jac=True, method="BFGS", options={"gtol": gtol, "maxiter": max_iter})
    return obj.gain(res.x), res, obj.nfev


@dataclass(frozen=True)
class GradientSettings:
    """Settings of the gradient method: ``gtol``, the BFGS tolerance on the scaled,
    normalised gradient (inf-norm); ``max_iter``, BFGS iterations at most."""

    gtol: float = 1e-9
    max_iter: int = 2000

    def __post_init__(self) -> None:
        object.__setattr__(self, "gtol", real_setting("gtol", self.gtol, strict=False, what="a gradient tolerance"))
        object.__setattr__(self, "max_iter", whole_setting("max_iter", self.max_iter))


class GradientMethod(Method):
    """The paper's method: Lyapunov solves, the gradient (13) and BFGS (this module)."""

    name = "gradient"
    title = "the gradient method"
    summary = "the paper's method: Lyapunov solves, gradient (13), BFGS (the reference)"
    Settings = GradientSettings

    def solve(self, problem: Problem, start: StartPoint, spec: DesignSpec, settings: GradientSettings) -> Outcome:
        t1 = time.perf_counter()
        C, res, nfev = _minimize(problem, start.gain, 0.0, settings.gtol, settings.max_iter)
        t2 = time.perf_counter()
        # BFGS often ends with "precision loss" at a converged point: the verification judges the gradient
        if res.status == 1:
            status = "iteration_limit"
        elif not np.isfinite(res.fun):
            status = "invalid_number"
        else:
            status = "optimal"
        return Outcome(
            gain=C,
            termination=status,
            message=f"BFGS: {res.message}",
            nit=res.nit,
            stats={"nfev": nfev, "scipy_status": int(res.status), "scipy_message": str(res.message)},
            timings={"solve": t2 - t1},
        )


register(GradientMethod)
