"""Closed-loop time responses: from an initial condition, or to a step command.

For a gain C at a point w the control law is

    u = u_ff - C (H x - y_c),

with ``y_c`` a constant reference in output space and ``u_ff`` a constant
feedforward (both zero for a pure initial-condition response), so that
``x' = (A - B C H) x + B (C y_c + u_ff)``. Two ways of commanding an output
(``feedforward``):

``"none"``
    The reference enters through the feedback gain only: ``y_c`` is the
    command on the commanded outputs and zero elsewhere, ``u_ff = 0``. This is
    what the constant-gain autopilot itself does; the steady state generally
    differs from the command (the other fed-back outputs are regulated to zero
    while a steady bank, for example, needs a yaw rate), and the summary
    reports the ratio.
``"trim"``
    The reference is the equilibrium ``(x_s, u_s)`` of the plant at that point
    with the commanded outputs at their commands (``A x_s + B u_s = 0``),
    ``y_c = H x_s``, ``u_ff = u_s``: exact tracking, with a feedforward that
    is scheduled on w (not a constant gain). It needs as many commanded
    outputs as inputs.

Histories are computed exactly on a uniform time grid by the transition
matrix of the augmented system (scipy's ``expm``), so stiff modes (the RPV's
aileron at -20/s) need no special care. The grid is fitted to the horizon and
to the fastest closed-loop mode (:func:`plan_steps`: at least
:data:`MIN_STEPS` steps, and a step of at most :data:`STEP_PER_MODE` over the
largest eigenvalue magnitude), within a budget of :data:`MAX_STEPS` steps and
:data:`MAX_MEMORY_MB` of histories; a horizon that needs more is refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import expm

from mecc_nlp.errors import DimensionError, ProblemError
from mecc_nlp.model.problem import Problem

FEEDFORWARDS = ("none", "trim")

#: The time grid: at least this many steps over the horizon ...
MIN_STEPS = 1000
#: ... and a step of at most this over the largest closed-loop eigenvalue magnitude (about 30
#: samples per period of the fastest oscillation, 5 per time constant of the fastest decay).
STEP_PER_MODE = 0.2
#: The budget: steps per history, and the memory of every history together.
MAX_STEPS = 1_000_000
MAX_MEMORY_MB = 512.0
#: Initial states and commands larger than this in magnitude are refused (the response is linear:
#: scale a unit response instead); beyond it the products overflow.
MAX_MAGNITUDE = 1e100


def _pairs(spec: str, what: str) -> dict[str, float]:
    items = {}
    for part in spec.split(","):
        if not part.strip():
            continue
        name, eq, value = part.partition("=")
        if not eq:
            raise ProblemError(f"{what} takes name=value pairs (e.g. phi=0.1); got {part!r}")
        if name.strip() in items:
            raise ProblemError(f"{what} names {name.strip()!r} twice ({spec!r}); give each name once")
        try:
            items[name.strip()] = float(value)
        except ValueError:
            raise ProblemError(f"{what} value for {name.strip()!r} is not a number: {value!r}") from None
    return items


def _finite_sized(v: np.ndarray, names: Sequence[str], what: str) -> np.ndarray:
    bad = np.flatnonzero(~np.isfinite(v) | (np.abs(v) > MAX_MAGNITUDE))
    if bad.size:
        j = int(bad[0])
        raise ProblemError(
            f"the {what} of {names[j]!r} is {float(v[j]):g}: give a finite value of magnitude at most "
            f"{MAX_MAGNITUDE:g} (the response is linear: a unit response scales)"
        )
    return v


def _named_vector(spec: Any, names: Sequence[str], what: str, kind: str) -> np.ndarray:
    if isinstance(spec, str):
        spec = _pairs(spec, what)
    if isinstance(spec, dict):
        v = np.zeros(len(names))
        for name, value in spec.items():
            if name not in names:
                raise ProblemError(f"unknown {kind} {name!r} in the {what}; the {kind}s are: {', '.join(names)}")
            v[list(names).index(name)] = float(value)
        return _finite_sized(v, names, what)
    v = np.asarray(spec, dtype=float).reshape(-1)
    if v.size != len(names):
        raise DimensionError(f"the {what} must have {len(names)} entries (one per {kind}); got {v.size}")
    return _finite_sized(v, names, what)


def initial_state(problem: Problem, spec: str | Sequence[float] | dict) -> np.ndarray:
    """x(0) from ``"phi=0.1,v=5"`` (state names; others zero), a dict, or a full vector."""
    return _named_vector(spec, problem.state_names, "initial condition", "state")


def command(problem: Problem, spec: str | Sequence[float] | dict) -> np.ndarray:
    """A step command in output space from ``"phi=0.1"`` (output names; others not commanded)."""
    return _named_vector(spec, problem.output_names, "step command", "output")


def trim(problem: Problem, w: ArrayLike, commanded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plant's equilibria with the commanded outputs at their values, at each row of ``w``.

    Solves ``A x + B u = 0`` (discrete time: ``A x + B u = x``), ``(H x)_j = r_j``
    for the outputs ``j`` with a nonzero command. Returns ``x_s`` (M x n) and
    ``u_s`` (M x m).
    """
    r = np.asarray(commanded, dtype=float)
    sel = np.flatnonzero(r)
    n, m = problem.n_states, problem.n_inputs
    if sel.size != m:
        raise ProblemError(
            f"a trimmed step needs as many commanded outputs as inputs ({m}); got {sel.size} "
            f"({', '.join(problem.output_names[int(j)] for j in sel) or 'none'}); use feedforward 'none' otherwise"
        )
    A, B, H = problem.plant.stack(np.atleast_2d(np.asarray(w, dtype=float)))
    xs, us = np.empty((A.shape[0], n)), np.empty((A.shape[0], m))
    rhs = np.concatenate([np.zeros(n), r[sel]])
    for i in range(A.shape[0]):
        Ai = A[i] - np.eye(n) if problem.discrete else A[i]
        K = np.block([[Ai, B[i]], [H[i][sel], np.zeros((m, m))]])
        if np.linalg.cond(K) > 1e12:
            raise ProblemError(
                f"the plant has no unique equilibrium with {', '.join(problem.output_names[int(j)] for j in sel)} "
                f"commanded at point {i} (w = {np.atleast_2d(w)[i].tolist()}): the trim matrix is singular; "
                f"use feedforward 'none'"
            )
        z = np.linalg.solve(K, rhs)
        xs[i], us[i] = z[:n], z[n:]
    return xs, us


def _horizon(t_final: Any) -> float:
    try:
        t = float(t_final)
    except (TypeError, ValueError):
        raise ProblemError(f"the simulated time must be a number of seconds; got {t_final!r}") from None
    if not (np.isfinite(t) and t > 0):
        raise ProblemError(f"the simulated time must be finite and > 0 s; got {t_final!r}")
    return t


def plan_steps(problem: Problem, gains: Sequence[np.ndarray], w: ArrayLike, t_final: float) -> int:
    """The number of steps that resolves both the horizon and the fastest closed-loop mode of every gain at
    every point (the samples themselves in discrete time); a ProblemError above the budget."""
    t_final = _horizon(t_final)
    W = np.atleast_2d(np.asarray(w, dtype=float))
    A, B, H = problem.plant.stack(W)
    M = A.shape[0] * max(1, len(gains))
    if problem.dt is not None:  # (discrete)
        steps = np.ceil(t_final / problem.dt - 1e-9)
        why = f"the samples of dt = {problem.dt:g} s over {t_final:g} s"
    else:
        fastest = 0.0
        for C in gains:
            Acl = A - B @ problem.gain_matrix(C) @ H
            fastest = max(fastest, float(np.abs(np.linalg.eigvals(Acl)).max()))
        steps = max(MIN_STEPS, np.ceil(t_final * fastest / STEP_PER_MODE))
        why = f"{t_final:g} s at a step of {STEP_PER_MODE:g} / {fastest:.3g} (the fastest closed-loop mode, 1/s)"
    n = problem.n_states + problem.n_outputs + problem.n_inputs
    mb = M * (float(steps) + 1) * n * 8 / 1e6
    if steps > MAX_STEPS or mb > MAX_MEMORY_MB:
        raise ProblemError(
            f"the response would take {float(steps):,.0f} steps ({why}) and about {mb:,.0f} MB of histories for "
            f"{M} case(s); the budget is {MAX_STEPS:,} steps and {MAX_MEMORY_MB:g} MB: give a shorter time "
            "(or fewer points and gains)"
        )
    return max(1, int(steps))


def simulate(
    problem: Problem,
    C: ArrayLike,
    w: ArrayLike,
    x0: Any = None,
    *,
    step: Any = None,
    feedforward: str = "none",
    t_final: float = 10.0,
    steps: int | None = None,
) -> dict:
    """States and inputs over time at parameter vectors ``w`` (M x k).

    Parameters
    ----------
    x0 : array_like, optional
        Initial state (default zero).
    step : array_like, optional
        A step command in output space applied at t = 0 (see :func:`command`);
        zero entries are not commanded.
    feedforward : {"none", "trim"}
        How the command enters (module docstring).
    t_final : float
        The horizon in seconds (finite, > 0).
    steps : int, optional
        Steps of the time grid (default :func:`plan_steps`: fitted to the horizon and the
        fastest closed-loop mode, within the budget); in discrete time the samples.

    Returns
    -------
    dict
        ``t`` (steps + 1,), ``x`` (M, steps + 1, n), ``y`` (M, steps + 1, m'),
        ``u`` (M, steps + 1, m), ``x_steady`` (M, n) and ``y_steady`` (M, m'):
        the closed loop's equilibrium (NaN where the loop is not asymptotically
        stable), ``command`` (m',) or None.
    """
    t_final = _horizon(t_final)
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1):
        raise ProblemError(f"steps must be a whole number >= 1 (None: fitted to the horizon); got {steps!r}")
    if steps is not None and steps > MAX_STEPS:
        raise ProblemError(
            f"steps = {steps:,} is above the budget of {MAX_STEPS:,}; give a shorter time or fewer steps"
        )
    if feedforward not in FEEDFORWARDS:
        raise ProblemError(f"feedforward must be one of {', '.join(FEEDFORWARDS)}; got {feedforward!r}")
    n = problem.n_states
    C = problem.gain_matrix(C)  # any gain: the structure does not restrict what may be simulated
    W = np.atleast_2d(np.asarray(w, dtype=float))
    if steps is None or problem.discrete:
        steps = plan_steps(problem, [C], W, t_final)
    A, B, H = problem.plant.stack(W)
    M = A.shape[0]
    x0 = np.zeros(n) if x0 is None else initial_state(problem, x0)
    r = None if step is None else command(problem, step)
    yc = np.zeros((M, problem.n_outputs))
    uff = np.zeros((M, problem.n_inputs))
    if r is not None and r.any():
        if feedforward == "trim":
            xs, uff = trim(problem, W, r)
            yc = np.einsum("ion,in->io", H, xs)
        else:
            dead = [problem.output_names[int(j)] for j in np.flatnonzero(r) if not C[:, j].any()]
            if dead:
                raise ProblemError(
                    f"the gain does not feed back {', '.join(dead)}, so a command on it cannot enter the loop "
                    f"through the gain; feed it back, or use feedforward 'trim'"
                )
            yc = np.broadcast_to(r, yc.shape).copy()
    Acl = A - B @ C @ H
    f = np.einsum("inm,im->in", B, np.einsum("mo,io->im", C, yc) + uff)
    if problem.dt is not None:  # (discrete) the samples themselves: x[k+1] = Acl x[k] + f
        t_final = steps * problem.dt
    dt = t_final / steps
    t = np.linspace(0.0, t_final, steps + 1)
    x = np.empty((M, steps + 1, n))
    x_steady = np.full((M, n), np.nan)
    for i in range(M):
        if problem.discrete:
            T, g = Acl[i], f[i]
        else:
            aug = np.zeros((n + 1, n + 1))
            aug[:n, :n], aug[:n, n] = Acl[i], f[i]
            Phi = expm(aug * dt)
            T, g = Phi[:n, :n], Phi[:n, n]
        x[i, 0] = x0
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(steps):
                x[i, k + 1] = T @ x[i, k] + g
        if problem.loop_eigvals(Acl[i]).real.max() < 0:  # the steady state: x = T x + g
            x_steady[i] = np.linalg.solve(np.eye(n) - T, g) if problem.discrete else np.linalg.solve(Acl[i], -f[i])
    if not np.isfinite(x).all():  # an unstable loop over a long horizon
        i = int(np.flatnonzero(~np.isfinite(x).all(axis=(1, 2)))[0])
        k = int(np.flatnonzero(~np.isfinite(x[i]).all(axis=1))[0])
        raise ProblemError(
            f"the response at point {i} grows beyond floating point by t = {t[k]:.4g} s (the closed loop is "
            f"unstable there: max Re(eig) {problem.loop_eigvals(Acl[i]).real.max():+.4g}); "
            "give a shorter time"
        )
    y = np.einsum("ion,itn->ito", H, x)
    u = uff[:, None, :] - np.einsum("mo,ito->itm", C, y - yc[:, None, :])
    y_steady = np.einsum("ion,in->io", H, x_steady)
    return {"t": t, "x": x, "y": y, "u": u, "x_steady": x_steady, "y_steady": y_steady, "command": r}


def summary(problem: Problem, sim: dict, labels: Sequence[str]) -> tuple[list[str], list[list[str]]]:
    """Peaks, the 2 % settling time and, for a step, each commanded output's steady state and overshoot.

    Settling is measured about the closed loop's equilibrium: the time after
    which every state stays within 2 % of its largest excursion from it.
    """
    head = ["case"] + [f"peak |{s}|" for s in problem.state_names] + [f"peak |{u}|" for u in problem.input_names]
    r: Any = sim.get("command")
    commanded = [] if r is None else [int(j) for j in np.flatnonzero(r)]
    for j in commanded:
        name = problem.output_names[j]
        head += [f"steady {name}/cmd", f"{name} overshoot %"]
    head.append("2 % settling s")
    rows = []
    for i, label in enumerate(labels):
        x, u = sim["x"][i], sim["u"][i]
        xs = sim["x_steady"][i]
        stable = bool(np.isfinite(xs).all())
        dev = x - (xs if stable else 0.0)
        spread = np.abs(dev).max(axis=0)
        outside = np.abs(dev) > 0.02 * np.where(spread > 0, spread, 1.0)
        last = np.flatnonzero(outside.any(axis=1))
        settle = sim["t"][last[-1]] if last.size else 0.0
        settled = stable and (last.size == 0 or last[-1] < len(sim["t"]) - 1)
        row = [label] + [f"{v:.4g}" for v in np.abs(x).max(axis=0)] + [f"{v:.4g}" for v in np.abs(u).max(axis=0)]
        for j in commanded:
            y, ys = sim["y"][i, :, j], sim["y_steady"][i, j]
            if not stable:
                row += ["unstable", "-"]
                continue
            over = max(0.0, float((np.sign(ys) * (y - ys)).max())) / abs(ys) if ys else 0.0
            row += [f"{ys / r[j]:.4g}", f"{100.0 * over:.3g}"]
        row.append(f"{settle:.2f}" if settled else f"> {sim['t'][-1]:g}")
        rows.append(row)
    return head, rows
