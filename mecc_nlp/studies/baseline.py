"""Nominal LQR baseline: the full-state Riccati gain at one parameter value.

The conventional design the paper compares against (Table 1, last row): the
gain that is optimal at the nominal point only, ``K = R^-1 B^T P`` with P the
stabilizing solution of ``A^T P + P A - P B R^-1 B^T P + Q = 0``, by scipy.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from mecc_nlp.analysis.postcheck import Spec
from mecc_nlp.analysis.verify import build_result
from mecc_nlp.errors import ProblemError
from mecc_nlp.lq.cost import lqr_gain  # noqa: F401  (re-exported: the LQR gain lives with the LQ costs)
from mecc_nlp.model.problem import Problem
from mecc_nlp.result import Result


def nominal_lqr(
    problem: Problem, at: ArrayLike | None = None, *, grid: int | Sequence[int] | None = None, spec: Spec | None = None
) -> Result:
    """The LQR gain designed at one parameter value, evaluated at the design points.

    Parameters
    ----------
    problem : Problem
        Must measure the full state (H = I); the gain structure is ignored,
        as LQR is full-state feedback.
    at : array_like, optional
        The parameter vector w to design at; default ``w = 0``, the nominal
        point of a family written about its nominal values (as in the paper),
        or the envelope's centre when w = 0 lies outside the envelope's
        parameters (a family in physical coordinates); the message says which.
    grid, spec : optional
        The envelope post-check's grid and specification.

    Returns
    -------
    Result
        ``method = "lqr"``; status ``"stabilizing"`` (success) if the gain
        stabilizes every design point and passes the envelope post-check,
        ``"postcheck_failed"`` if it fails only the post-check, else
        ``"not_stabilizing"`` with an infinite expected cost.
    """
    n = problem.n_states
    if problem.n_outputs != n or not np.allclose(problem.H, np.eye(n)[None]):
        raise ProblemError("the LQR baseline needs the full state as output (H = I at every point)")
    w, where = _default_at(problem) if at is None else (np.asarray(at, dtype=float).reshape(-1), None)
    t0 = time.perf_counter()
    A, B, _ = problem.plant.at(w)
    K = lqr_gain(A, B, problem.Q, problem.R, problem.cross, problem.discrete)
    t1 = time.perf_counter()
    full = problem.with_mask(np.ones_like(problem.mask))
    res = build_result(
        full,
        K,
        status="stabilizing",
        message=f"LQR gain designed at w = {np.round(w, 6).tolist()}" + (f" ({where})" if where else ""),
        method="lqr",
        nit=0,
        timings={"solve": t1 - t0},
        check_optimality=False,
        grid=grid,
        spec=spec,
    )
    return res


def _default_at(problem: Problem) -> tuple[np.ndarray, str | None]:
    """w = 0, the nominal point of a family written about its nominal values; but when w = 0 lies outside the
    range of the envelope's parameters (a family in physical coordinates, w = (airspeed, altitude)), the
    envelope's centre. Returns ``(w, words)``, the words saying why when it is not w = 0 (else None)."""
    k = problem.points.w.shape[1]
    env = problem.envelope
    if env is None:
        return np.zeros(k), None
    with np.errstate(all="ignore"):
        W = np.asarray(env.to_w(env.grid(5)), dtype=float)
        if W.ndim != 2 or W.shape[1] != k or ((W.min(axis=0) <= 0) & (W.max(axis=0) >= 0)).all():
            return np.zeros(k), None
        centre = np.array([[(lo + hi) / 2 for lo, hi in env.bounds]])
        w = np.asarray(env.to_w(centre), dtype=float).reshape(-1)
    return w, f"the envelope's centre {env.label(centre[0])}: w = 0 lies outside the envelope's parameters"
