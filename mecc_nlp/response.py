"""Closed-loop time responses from an initial condition at chosen envelope points.

For a gain C at a point w: ``x' = (A - B C H) x``, ``u = -C H x``, from ``x(0)``,
computed exactly on a uniform time grid by the transition matrix
``expm((A - B C H) dt)`` (scipy), so stiff modes (the RPV's aileron at -20/s) need
no special care.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import expm

from .errors import DimensionError, ProblemError
from .problem import Problem


def initial_state(problem: Problem, spec: str | Sequence[float] | dict) -> np.ndarray:
    """x(0) from ``"phi=0.1,v=5"`` (state names; others zero), a dict, or a full vector."""
    n = problem.n_states
    if isinstance(spec, str):
        items = {}
        for part in spec.split(","):
            if not part.strip():
                continue
            name, eq, value = part.partition("=")
            if not eq:
                raise ProblemError(f"--initial takes name=value pairs (e.g. phi=0.1); got {part!r}")
            try:
                items[name.strip()] = float(value)
            except ValueError:
                raise ProblemError(f"--initial value for {name.strip()!r} is not a number: {value!r}") from None
        spec = items
    if isinstance(spec, dict):
        x0 = np.zeros(n)
        for name, value in spec.items():
            if name not in problem.state_names:
                raise ProblemError(f"unknown state {name!r} in the initial condition; the states are: "
                                   f"{', '.join(problem.state_names)}")  # fmt: skip
            x0[problem.state_names.index(name)] = float(value)
        return x0
    x0 = np.asarray(spec, dtype=float).reshape(-1)
    if x0.size != n:
        raise DimensionError(f"the initial state must have {n} entries (one per state); got {x0.size}")
    return x0


def simulate(problem: Problem, C, w, x0, *, t_final: float = 10.0, steps: int = 1000) -> dict:
    """States and inputs over time at parameter vectors ``w`` (M x k).

    Returns
    -------
    dict
        ``t`` (steps + 1,), ``x`` (M, steps + 1, n), ``u`` (M, steps + 1, m).
    """
    if not (t_final > 0 and steps >= 1):
        raise ProblemError(f"the simulation needs t_final > 0 and at least one step; got {t_final}, {steps}")
    C = np.asarray(C, dtype=float)
    A, B, H = problem.plant.stack(np.atleast_2d(np.asarray(w, dtype=float)))
    Acl = A - B @ C @ H
    dt = t_final / steps
    t = np.linspace(0.0, t_final, steps + 1)
    x = np.empty((A.shape[0], steps + 1, problem.n_states))
    for i in range(A.shape[0]):
        Phi = expm(Acl[i] * dt)
        x[i, 0] = x0
        for k in range(steps):
            x[i, k + 1] = Phi @ x[i, k]
    u = -np.einsum("mo,ion,itn->itm", C, H, x)
    return {"t": t, "x": x, "u": u}


def summary(problem: Problem, sim: dict, labels: Sequence[str]) -> tuple[list[str], list[list[str]]]:
    """Peak |state| and |input|, and the time after which every state stays within 2 % of its peak."""
    head = ["case"] + [f"peak |{s}|" for s in problem.state_names] + [f"peak |{u}|" for u in problem.input_names]
    head.append("2 % settling s")
    rows = []
    for i, label in enumerate(labels):
        x, u = sim["x"][i], sim["u"][i]
        peaks = np.abs(x).max(axis=0)
        outside = np.abs(x) > 0.02 * np.where(peaks > 0, peaks, 1.0)
        last = np.flatnonzero(outside.any(axis=1))
        settle = sim["t"][last[-1]] if last.size else 0.0
        settled = last.size == 0 or last[-1] < len(sim["t"]) - 1
        rows.append(
            [label]
            + [f"{v:.4g}" for v in peaks]
            + [f"{v:.4g}" for v in np.abs(u).max(axis=0)]
            + [f"{settle:.2f}" if settled else f"> {sim['t'][-1]:g}"]
        )
    return head, rows
