"""Initial gains: check a user's start, or find one that stabilizes every design point.

The paper's method needs a start C0 that stabilizes all N design points (its
step 3). When the user gives none, candidates are tried first: the zero gain,
the nominal LQR gain restricted to the structure, the LQR gain of the design
point where the nominal one is least stable and, for a partial structure,
a (loose) design with every gain entry free, restricted to the structure. The
stabilizing candidate of lowest cost is the start. The last candidate matters:
on the RPV with feedback on v, p, phi the first two lead to a poor local
minimum (cost 14,718) and the restricted full design to the paper's (12,827).

If no candidate stabilizes every point, and no open-loop mode is proven out of
reach (:func:`blocking_modes`: then no gain can stabilize, and the search stops
there), a shift homotopy is run from the candidate closest to stability: for
``sigma > 0`` large enough, the candidate stabilizes the shifted plants
``A_i - sigma I``; the expected-cost problem of the shifted plants is solved
from it, which moves the closed-loop eigenvalues left of ``sigma``; sigma is then
lowered to just above the new spectral abscissa and the step repeated until the
unshifted plants are stable at every point.

If the homotopy stalls, the worst spectral abscissa over the design points is
minimised directly (:mod:`mecc_nlp.methods.stabilize`: nonsmooth BFGS from the
candidates, the homotopy's best gain, single-entry probes and seeded random
gains) until it is below ``-START_MARGIN * plant_rate``; if even that fails but
gets clearly closer to stability than the homotopy did, the homotopy is run once
more from its gain. Only then is the verdict "no stabilizing gain was found".
The homotopy comes first because its start follows the expected cost and leads
to better local minima than a barely stable gain does.

Each stage is solved by the stage solver the driver passes, loosely (only
stability matters for a start): a reduced-space solve
(:func:`mecc_nlp.methods.reduced.stage`), the same for every method.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mecc_nlp.errors import StartError
from mecc_nlp.lq.cost import lq_costs, lqr_gain, spectral_abscissa
from mecc_nlp.model.points import PointSet
from mecc_nlp.model.problem import Problem

#: ``stage(problem, C0, shift) -> C``: loosely minimise the expected cost of the
#: plants ``A_i - shift I`` from the gain C0, which stabilizes them.
StageSolver = Callable[[Problem, np.ndarray, float], np.ndarray]

#: Most homotopy stages before giving up, and most stages in a row without progress.
MAX_STAGES = 25
MAX_FAILED_STAGES = 2


class NoStabilizingStart(Exception):
    """The start search ended without a gain stabilizing every design point.

    Attributes
    ----------
    gain : ndarray
        The gain of lowest worst-case spectral abscissa seen.
    abscissa : ndarray, (N,)
        Its spectral abscissa at every design point.
    history : list of dict
        The homotopy's stages (shift and abscissa reached).
    tried : dict
        What the search tried (:func:`no_start_message` names it): ``candidates``
        (names), ``abscissa_starts`` and ``abscissa_iterations`` (the direct
        minimisation; 0 if it did not run), ``stages`` (homotopy stages).
    blocked : tuple or None
        ``(i, reasons)`` when :func:`blocking_modes` proves design point i cannot
        be stabilized on this structure.
    """

    def __init__(self, gain: np.ndarray, abscissa: np.ndarray, history: list, tried: dict | None = None, blocked=None):
        self.gain, self.abscissa, self.history = gain, abscissa, history
        self.tried = dict(tried or {})
        self.blocked = blocked
        super().__init__("no stabilizing start")


def check_user_start(problem: Problem, start) -> np.ndarray:
    """Validate a user's start gain: shape, structure, stability at every design point."""
    if hasattr(start, "gain"):
        if start.gain is None:
            raise StartError(
                f"the result given as the start has no gain (status {getattr(start, 'status', '?')!r}: none "
                "stabilizes every design point); give a stabilizing gain, or omit the start to let mecc_nlp search"
            )
        start = start.gain
    C0 = problem.check_gain(start, "start gain")
    absc = spectral_abscissa(problem, C0)
    if (absc >= 0).any():
        i = int(np.argmax(absc))
        raise StartError(
            f"the start gain does not stabilize design point {i} ({problem.points.label(i)}): "
            f"closed-loop eigenvalue with real part {absc[i]:+.4g}; every design point must be stable at the start "
            f"(omit the start to let mecc_nlp find one)"
        )
    return C0


#: Gains k of the collocated candidates, relative to 1 / (|B| |H^+|) at the first design point.
COLLOCATED_LEVELS = (0.01, 0.1, 1.0)


def _cheapest_stabilizing(problem: Problem, cands: list[tuple[str, np.ndarray]]):
    """``(name, C, cost)`` of the candidate of lowest expected cost among those stabilizing every
    design point, or None. Batched solves: only the ranking of the candidates matters here."""
    best = None
    p = problem
    for name, C in cands:
        if spectral_abscissa(p, C).max() < 0:
            per = lq_costs(p.A, p.B, p.H, C, p.Q, p.R, p.covariances(C), p.cross, p.dt) + p.feedthrough_cost(C)
            cost = float(p.weights @ per)
            if best is None or cost < best[2]:
                best = (name, C, cost)
    return best


def _collocated(problem: Problem) -> list[tuple[str, np.ndarray]]:
    B, H = problem.B[0], problem.H[0]
    D = B.T @ np.linalg.pinv(H)
    D[~problem.mask] = 0.0
    size = float(np.linalg.norm(D, 2))
    if not size > 0:  # nothing collocated on this structure: the zero gain is already a candidate
        return []
    scale = plant_rate(problem) / size**2  # k |B'H^+| |H B| ~ the plant's rate
    return [
        (f"collocated gain k = {k * scale:.3g} (u = -k B' H^+ y)", problem.gains.project(k * scale * D))
        for k in COLLOCATED_LEVELS
    ]


def plant_rate(problem: Problem) -> float:
    """The open-loop plants' fastest rate (largest |eigenvalue|, s-plane equivalents in discrete time)."""
    ev = np.abs(problem.s_plane(np.linalg.eigvals(problem.A)))
    ev = ev[np.isfinite(ev)]
    return float(ev.max()) if ev.size and ev.max() > 0 else 1.0


def candidates(problem: Problem, stage: StageSolver | None = None) -> list[tuple[str, np.ndarray]]:
    """Start candidates: the zero gain, the nominal LQR gain on the structure and,
    given a stage solver and a partial structure, the restricted full design."""
    # the zero gain, or with fixed values the structure's gain nearest to it
    zero = np.zeros(problem.mask.shape)
    out = [
        ("zero gain" if not problem.structured else "the structure's gain nearest to zero", problem.gains.project(zero))
    ]
    k = problem.points.w.shape[1]

    def lqr_at(A, B, H):
        K = lqr_gain(A, B, problem.Q, problem.R, problem.cross, problem.discrete)
        C = K @ np.linalg.pinv(H)
        C[~problem.mask] = 0.0
        return problem.gains.project(C) if problem.structured else C

    try:
        C = lqr_at(*problem.plant.at(np.zeros(k)))
        out.append(("nominal LQR gain restricted to the structure", C))
        # the LQR gain of the design point where the nominal one is least stable: often
        # stabilizes the whole set at once (the RPV's 290 kt / 36,000 ft corner)
        i = int(np.argmax(spectral_abscissa(problem, C)))
        out.append(
            (
                f"LQR gain at design point {i} restricted to the structure",
                lqr_at(problem.A[i], problem.B[i], problem.H[i]),
            )
        )
    except Exception:  # an LQR that cannot be formed is simply no candidate
        pass
    if stage is not None and (not problem.mask.all() or problem.structured):
        full = problem._replace(mask=np.ones_like(problem.mask), ties=None, fixed=None, equations=None)
        try:
            C_full = stage(full, find_start(full, stage)[0], 0.0)
        except NoStabilizingStart:
            C_full = None
        if C_full is not None:
            C_full = problem.gains.project(np.where(problem.mask, C_full, 0.0))
            out.append(("full-structure design restricted to the structure", C_full))
    return out


#: The direct minimisation of the worst spectral abscissa stops below ``-START_MARGIN * plant_rate``:
#: strictly stable by far more than eigenvalue rounding (about 1e-8 of the rate at a defective
#: eigenvalue, such as a rigid-body mode's), and the homotopy's stages use the same scale. A run
#: that stalls above that target still gives the start if it is below ``-ACCEPT_MARGIN * plant_rate``.
START_MARGIN = 1e-3
ACCEPT_MARGIN = 1e-6


def _distinct(cands: list[tuple[str, np.ndarray]]) -> list[tuple[str, np.ndarray]]:
    """The candidates without repeats (at a single design point the two LQR candidates coincide)."""
    out: list[tuple[str, np.ndarray]] = []
    for name, C in cands:
        if not any(np.array_equal(C, D) for _, D in out):
            out.append((name, C))
    return out


def find_start(problem: Problem, stage: StageSolver) -> tuple[np.ndarray, dict]:
    """A gain that stabilizes every design point, and a record of how it was found.

    Parameters
    ----------
    problem : Problem
    stage : StageSolver
        ``stage(problem, C0, shift) -> C``: a loose solve of the shifted plants, for the homotopy
        (and the full-structure candidate).

    Returns
    -------
    C0 : ndarray
        The start gain.
    info : dict
        ``how`` it was found, homotopy ``stages`` and, when it ran, the direct minimisation's
        record ``abscissa_search``.

    Raises
    ------
    NoStabilizingStart
        When a mode is proven out of reach, or the minimisation and the homotopy both end with
        some design point still unstable.
    """
    if not np.allclose(problem.weights, problem.weights[0]):
        # only stability matters for a start: weigh every point alike, so that a point
        # of small or zero weight is pushed to stability like the others
        pts = problem.points
        problem = problem.with_points(
            PointSet(pts.w, None, pts.coords, pts.coord_names, pts.coord_units, rule=pts.rule)
        )
    cands = candidates(problem, stage)
    best = _cheapest_stabilizing(problem, cands)
    if best is None:
        # collocated-like output feedback u = -k B' H^+ y: damps lightly damped modes of
        # plants whose outputs see what the inputs drive (COMPleib's NN16: every eigenvalue
        # on the imaginary axis, and the homotopy from the zero gain stalls at abscissa 0)
        colloc = _collocated(problem)
        best = _cheapest_stabilizing(problem, colloc)
        cands = cands + colloc
    if best is not None:
        return best[1], {"how": best[0], "stages": 0}

    cands = _distinct(cands)
    scored = sorted(((float(spectral_abscissa(problem, C).max()), name, C) for name, C in cands), key=lambda t: t[0])
    tried: dict = {"candidates": [n for _, n, _ in scored], "stages": 0, "abscissa_starts": 0, "abscissa_iterations": 0}
    blocked = _blocked_point(problem)
    if blocked is not None:  # proven: no gain on this structure can move that mode
        C = scored[0][2]
        raise NoStabilizingStart(C, spectral_abscissa(problem, C), [], tried, blocked)
    scale = plant_rate(problem)

    # 1. the homotopy from the candidate closest to stability: it follows the expected cost of
    # the shifted plants, so its start leads to a better local minimum than a barely stable gain
    # of the abscissa minimiser can (it does on the RPV's v,p and v,p,delta_a), hence first
    alpha_C, name, C = scored[0]
    found, best, history = _homotopy(problem, stage, C, alpha_C, scale)
    tried["stages"] = len(history)
    if found is not None:
        return found, {"how": f"shift homotopy from the {name}", "stages": len(history), "history": history}

    # 2. the worst spectral abscissa minimised directly, from the candidates and the homotopy's best
    from mecc_nlp.methods.stabilize import minimise_abscissa  # local: needed only when the homotopy fails

    starts = [(n, G) for _, n, G in scored]
    if best[0] < alpha_C:
        starts.append(("homotopy's best gain", best[1]))
    search = minimise_abscissa(problem, starts, -START_MARGIN * scale, scale)
    alpha_m = float(search.abscissa.max())
    record = {
        "starts": search.starts,
        "iterations": search.iterations,
        "evaluations": search.evaluations,
        "from": search.from_start,
        "best": alpha_m,
    }
    tried.update(abscissa_starts=search.starts, abscissa_iterations=search.iterations)
    info = {"stages": len(history), "history": history, "abscissa_search": record}
    if alpha_m < -ACCEPT_MARGIN * scale:
        return search.gain, {"how": f"worst spectral abscissa minimised from the {search.from_start}", **info}
    homotopy_best = best[0]
    if alpha_m < best[0]:
        best = (alpha_m, search.gain, search.abscissa)

    # 3. the homotopy again, from the minimiser's gain, if that is clearly closer to stability than
    # the first homotopy got (else it would stall where the first one did)
    if alpha_m < homotopy_best - 1e-4 * scale:
        found, best2, history2 = _homotopy(problem, stage, search.gain, alpha_m, scale)
        tried["stages"] += len(history2)
        history = history + history2
        if found is not None:
            how = "shift homotopy from the worst spectral abscissa's minimiser"
            return found, {**info, "how": how, "stages": len(history), "history": history}
        if best2[0] < best[0]:
            best = best2
    raise NoStabilizingStart(best[1], best[2], history, tried)


def _homotopy(problem: Problem, stage: StageSolver, C: np.ndarray, alpha_C: float, scale: float):
    """The shift homotopy from C (worst abscissa alpha_C): ``(C_found or None, best, history)``,
    ``best = (worst abscissa, gain, abscissa per point)`` the lowest seen (C's own included)."""
    # Invariant: C stabilizes the plants shifted by sigma (abscissa(C) < sigma); each stage lowers sigma.
    best = (alpha_C, C, spectral_abscissa(problem, C))
    history = []
    sigma = alpha_C + max(0.1 * abs(alpha_C), 1e-3 * scale)
    failures = 0
    for _ in range(MAX_STAGES):
        C_new = stage(problem, C, sigma)
        absc = spectral_abscissa(problem, C_new)
        alpha = float(absc.max())
        history.append({"shift": float(sigma), "max_real_eig": alpha})
        if alpha < best[0]:
            best = (alpha, C_new, absc)
        if alpha < 0:
            return C_new, best, history
        if alpha >= sigma:  # the stage failed to keep the shifted plants stable: widen the margin
            failures += 1
            if failures > MAX_FAILED_STAGES:
                break
            sigma = alpha_C + 4.0 * (sigma - alpha_C)
            continue
        new_sigma = alpha + max(0.1 * abs(alpha), 1e-4 * scale)
        if new_sigma > sigma - 1e-6 * scale:  # no progress: the structure cannot do better
            break
        C, alpha_C, sigma, failures = C_new, alpha, new_sigma, 0
    return None, best, history


def obtain_start(problem: Problem, start, stage: StageSolver) -> tuple[np.ndarray, dict]:
    """The user's start, checked, or one found by :func:`find_start`; with a record of how.

    Raises :class:`NoStabilizingStart` when the search fails.
    """
    if start is not None:
        C0, info = check_user_start(problem, start), {"how": "given by the user", "stages": 0}
    else:
        C0, info = find_start(problem, stage)
    info["gain"] = np.asarray(C0).tolist()
    return C0, info


def _blocking(problem: Problem, i: int) -> list[tuple[float, str]]:
    """``(Re, reason)`` of every open-loop mode with Re >= 0 at design point i that no gain on the
    structure can move (s-plane real part in discrete time); see :func:`blocking_modes`."""
    A, B, H = problem.A[i], problem.B[i], problem.H[i]
    n = A.shape[0]
    gm = problem.gains
    # every loop of the structure is A0 - B (sum_k theta_k E_k) H, A0 = A - B C0 H: a mode of A0 that
    # no B E_k reaches (left eigenvector) or that no E_k H sees (right eigenvector) stays where it is;
    # for a plain mask the E_k H are the fed outputs' rows of H and the B E_k the fed inputs' columns
    A0 = A - B @ gm.offset @ H
    reach = np.hstack([B @ E for E in gm.basis])
    see = np.vstack([E @ H for E in gm.basis])
    where = "the outputs fed back" if not problem.structured else "the outputs the gain structure lets the gain use"
    out = []
    for lam in np.linalg.eigvals(A0):
        re = float(problem.s_plane(lam).real)
        if re < 0 or (lam.imag < 0):
            continue
        M = A0 - lam * np.eye(n)
        tol = 1e-9 * max(1.0, float(np.abs(A0).max()))
        if np.linalg.matrix_rank(np.hstack([M, B]), tol=tol) < n:
            out.append((re, f"the mode {lam:.4g} is uncontrollable from the inputs"))
        elif np.linalg.matrix_rank(np.hstack([M, reach]), tol=tol) < n:
            out.append((re, f"the mode {lam:.4g} is uncontrollable from the inputs the gain structure uses"))
        elif np.linalg.matrix_rank(np.vstack([M, see]), tol=tol) < n:
            out.append((re, f"the mode {lam:.4g} is not seen by {where}"))
    return out


def blocking_modes(problem: Problem, i: int) -> list[str]:
    """Open-loop modes with Re >= 0 at design point i that no gain on the structure can move.

    PBH tests: a mode lambda is uncontrollable if rank [A - lambda I, B] < n, and
    invisible to the outputs fed back if rank [A - lambda I; H_fed] < n (a static
    gain on those outputs then leaves it where it is). Either is a proof that no
    gain on the structure stabilizes point i. With ties, fixed values or equations
    (C = C0 + sum theta_k E_k) the tests are on A0 = A - B C0 H with the directions
    the structure allows: rank [A0 - lambda I, B E_1, ..., B E_p] < n (no allowed gain
    reaches the mode) or rank [A0 - lambda I; E_1 H; ...; E_p H] < n (none sees it).
    """
    return [reason for _, reason in _blocking(problem, i)]


def _blocked_point(problem: Problem) -> tuple[int, list[str]] | None:
    """``(i, reasons)`` for the design point whose immovable mode (:func:`blocking_modes`) is the
    least stable, or None if every mode with Re >= 0 at every point can be moved."""
    worst = None
    for i in range(problem.n_points):
        found = _blocking(problem, i)
        if found and (worst is None or max(found)[0] > worst[0]):
            worst = (max(found)[0], i, [reason for _, reason in found])
    return None if worst is None else (worst[1], worst[2])


def _tried(err: NoStabilizingStart) -> str:
    """What the failed search tried, in words."""
    t = err.tried
    names = t.get("candidates", [])
    parts = [f"{len(names)} candidate gain{'s' if len(names) != 1 else ''} ({'; '.join(names)})"] if names else []
    if t.get("stages"):
        parts.append(f"a shift homotopy of {t['stages']} stage{'s' if t['stages'] != 1 else ''}")
    if t.get("abscissa_starts"):
        parts.append(
            f"minimising the worst spectral abscissa from {t['abscissa_starts']} starts "
            f"({t['abscissa_iterations']} BFGS iterations)"
        )
    return ", ".join(parts)


#: An open-loop mode growing by more than this factor per sample marks a sample time too long.
LONG_SAMPLE_GROWTH = np.e


def _sample_time_note(problem: Problem) -> str:
    """``""``, or why a discrete problem's sample time is too long against its plant's time
    constants: an open-loop mode grows by more than :data:`LONG_SAMPLE_GROWTH` per sample."""
    if not problem.discrete:
        return ""
    z = np.abs(np.linalg.eigvals(problem.A)).max()
    if not z > LONG_SAMPLE_GROWTH:
        return ""
    rate = np.log(z) / problem.dt
    return (
        f"the sample time dt = {problem.dt:g} s is too long against the plant's time constants: an open-loop mode "
        f"grows by a factor of {z:.3g} per sample (rate {rate:.4g} /s, time constant {1 / rate:.4g} s) between two "
        f"updates of the gain; sample faster (dt well below {1 / rate:.3g} s)"
    )


def _structural_advice(reasons: list[str]) -> str:
    """What can help against the blocking modes: an input that reaches an uncontrollable one, a
    measured output that sees an unseen one (feeding back more outputs cannot reach the first)."""
    steps = []
    if any("uncontrollable from the inputs" in r for r in reasons):
        steps.append("add or change inputs so that they reach it")
    if any("not seen by the outputs" in r for r in reasons):
        steps.append("feed back (or measure) outputs that see it")
    return ", ".join(steps) + ", or leave that point out of the envelope"


def no_start_message(problem: Problem, err: NoStabilizingStart) -> str:
    """The verdict of a failed start search: the best abscissa reached and where, and what was tried.

    Structural advice only when it is proven (a PBH-uncontrollable or unseen mode with
    Re >= 0, :func:`blocking_modes`); otherwise the message says only that no gain was found.
    """
    fed = ", ".join(f"{problem.output_names[j]}" for j in range(problem.n_outputs) if problem.mask[:, j].any())
    if problem.structured:  # the search was within the ties, fixed values and equations: say so
        cons = list(problem.gains.constraints)
        shown = "; ".join(cons[:3]) + (f"; and {len(cons) - 3} more" if len(cons) > 3 else "")
        fed += f" within the gain structure ({shown}; {problem.n_free} parameter(s) left)"
    note = _sample_time_note(problem)
    if note:  # the structural verdicts below are unreliable then: say the cause instead
        i = int(np.argmax(err.abscissa))
        return (
            f"no gain with feedback on {fed} was found that stabilizes the {problem.n_points} design points "
            f"(best spectral abscissa {err.abscissa[i]:+.4g} at design point {i}, {problem.points.label(i)}): {note}"
        )
    blocked = err.blocked if err.blocked is not None else _blocked_point(problem)
    if blocked:
        i, reasons = blocked
        reasons = list(dict.fromkeys(reasons))  # a repeated eigenvalue is said once
        return (
            f"no gain with feedback on {fed} can stabilize design point {i} ({problem.points.label(i)}): "
            f"{'; '.join(reasons)} ({'|z| >= 1' if problem.discrete else 'real part >= 0'}; "
            f"best spectral abscissa {err.abscissa[i]:+.4g}); {_structural_advice(reasons)}"
        )
    i = int(np.argmax(err.abscissa))
    tried = _tried(err)
    return (
        f"no gain with feedback on {fed} was found that stabilizes the {problem.n_points} design points "
        f"(best spectral abscissa {err.abscissa[i]:+.4g} at design point {i}, {problem.points.label(i)})"
        f"{'; tried: ' + tried if tried else ''}"
    )


__all__ = [
    "NoStabilizingStart",
    "StartError",
    "check_user_start",
    "find_start",
    "no_start_message",
    "obtain_start",
]
