"""Discrete time: a continuous-time problem sampled with a zero-order hold.

``discretize(problem, dt)`` returns the problem of the sampled plant

    x[k+1] = Ad(w) x[k] + Bd(w) u[k],    y[k] = H(w) x[k],
    [Ad, Bd; 0, I] = expm([A, B; 0, 0] dt)     (zero-order hold),

with the per-sample weights ``Q dt``, ``R dt`` (and ``N dt``): the sum
``sum_k x'Q x dt + u'R u dt`` is the rectangle rule of the continuous cost,
so for a sample time short against the closed loop's time constants the
discrete design approaches the continuous one (the tests check it). X0 is
kept. Stability is then ``|z| < 1`` for every closed-loop eigenvalue; the
post-check and the reports read margins and damping from the equivalent
continuous eigenvalues ``ln(z) / dt`` (:meth:`mecc_nlp.Problem.s_plane`).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from mecc_nlp.errors import ProblemError
from mecc_nlp.model.problem import Plant, Problem, _Part


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero-order-hold sampling ``(Ad, Bd)`` of ``(A, B)`` with sample time ``dt``; A and B may
    be stacks (..., n, n) and (..., n, m): scipy's expm takes stacks."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, m = B.shape[-2:]
    M = np.zeros(B.shape[:-2] + (n + m, n + m))
    M[..., :n, :n], M[..., :n, n:] = A, B
    E = expm(M * dt)
    return E[..., :n, :n], E[..., :n, n:]


class _Sampled:
    """The zero-order-hold sampling of a plant family, one batched matrix exponential per stack
    (the joint behind three :class:`_Part` matrices, like :meth:`Plant.from_function`'s)."""

    def __init__(self, plant: Plant, dt: float):
        self.plant, self.dt = plant, dt

    def stack(self, W: np.ndarray) -> list[np.ndarray]:
        A, B, H = self.plant.stack(W)
        Ad, Bd = zoh(A, B, self.dt)
        return [Ad, Bd, H]


def discretize(problem: Problem, dt: float) -> Problem:
    """The discrete-time problem of ``problem`` sampled every ``dt`` seconds (zero-order hold)."""
    if problem.discrete:
        raise ProblemError(f"the problem is already discrete-time (dt = {problem.dt:g} s)")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.number)) or not np.isfinite(dt) or dt <= 0:
        raise ProblemError(f"dt must be a sample time > 0 in seconds; got {dt!r}")
    dt = float(dt)
    joint = _Sampled(problem.plant, dt)
    return Problem(
        Plant(_Part(joint, 0), _Part(joint, 1), _Part(joint, 2)),
        problem.Q * dt,
        problem.R * dt,
        problem.X0,
        problem.points,
        mask=problem.mask,
        state_names=problem.state_names,
        input_names=problem.input_names,
        output_names=problem.output_names,
        state_units=problem.state_units,
        input_units=problem.input_units,
        output_units=problem.output_units,
        q_repair="keep",
        name=f"{problem.name}, sampled at {dt:g} s",
        info={**problem.info, "dt": dt, "hold": "zero-order"},
        envelope=problem.envelope,
        cross=None if problem.cross is None else problem.cross * dt,
        unweighted_inputs=problem.unweighted_inputs,
        dt=dt,
    )
