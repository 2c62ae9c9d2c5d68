"""The one design driver: every method runs through :func:`design`.

    problem + specification -> start -> method -> independent verification
    -> envelope post-check -> envelope cost -> Result

A method is a small plug-in (a subclass of :class:`mecc_nlp.methods.base.Method`,
registered with :func:`mecc_nlp.methods.base.register`): it receives the problem, a stabilizing start and
its typed settings, solves, and returns an :class:`Outcome` (gain, the solver's
Lyapunov matrices and multipliers if it has them, iterations, its own
termination word and message, statistics). Everything else is done here, once,
for every method alike: the specification is validated against what the
method can treat, the start is found by one search (:mod:`mecc_nlp.methods.start`),
several starts are tried when asked, and the answer is judged by the
independent checks of :mod:`mecc_nlp.analysis.verify`.

Adding a method is one module with a :class:`Method` subclass and one
:func:`register` call; the command line's ``--method`` choices come from the
registry.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from mecc_nlp.analysis.curvature import SecondOrder, escape_saddle, second_order
from mecc_nlp.analysis.postcheck import check_grid, check_margin_spec
from mecc_nlp.analysis.verify import GRADIENT_TOL, assess
from mecc_nlp.errors import OptionError, ProblemError, did_you_mean
from mecc_nlp.lq.cost import evaluate, spectral_abscissa
from mecc_nlp.methods import gradient, nlp, reduced  # noqa: F401  (the built-in methods register themselves)
from mecc_nlp.methods.base import AUTO_RANK, REGISTRY, Method, Outcome, StartPoint, register, unregister
from mecc_nlp.methods.start import NoStabilizingStart, obtain_start
from mecc_nlp.model.problem import Problem
from mecc_nlp.result import Result, Termination
from mecc_nlp.spec import DesignSpec, spec_from_options

#: The built-in methods, in the order listings show them (others follow in registration order).
BUILTIN = ("nlp", "reduced", "gradient")


def available_methods() -> dict[str, Method]:
    """The registered methods by name: the built-in ones, then others in registration order."""
    names = [n for n in BUILTIN if n in REGISTRY] + [n for n in REGISTRY if n not in BUILTIN]
    return {n: REGISTRY[n] for n in names}


def method_names() -> list[str]:
    """``"auto"`` and every registered method's name: the valid values of ``method=``."""
    return ["auto", *available_methods()]


def get_method(name: str) -> Method:
    if name not in REGISTRY:
        raise OptionError(f"unknown method {name!r}; choose one of: {', '.join(method_names())}")
    return REGISTRY[name]


#: ``method="auto"`` and the plain problem: the crossover measured by benchmarks/nlp.py
#: (benchmarks/NLP.md, section 3). Per point and iteration the full-space NLP factorises a KKT
#: block of order n(n+1), about n^6 operations, where the reduced method needs about p n^3 for
#: its p free gains; so the NLP runs while n^3 / p <= AUTO_NLP_MAX_RATIO, and always up to
#: AUTO_NLP_ALWAYS_STATES states, where fixed costs dominate (the RPV: n = 5, p = 1 ... 5, NLP /
#: reduced 0.7-1.2; random full-state families n = 8, 10: 1.04, 0.78 with n^3 / p = 32, 50; n = 12:
#: 1.75 at 72; three outputs, n = 10: 2.6 at 167).
AUTO_NLP_ALWAYS_STATES = 5
AUTO_NLP_MAX_RATIO = 60.0


def nlp_within_crossover(n_states: int, n_free: int) -> bool:
    """Whether the full-space NLP is expected within 1.5 x of the fastest method (see above)."""
    return n_states <= AUTO_NLP_ALWAYS_STATES or n_states**3 <= AUTO_NLP_MAX_RATIO * max(n_free, 1)


def auto_choice(spec: DesignSpec | dict | None = None, problem: Problem | None = None) -> tuple[str, str]:
    """What ``method="auto"`` runs for this specification (and problem), and why.

    The first automatic candidate (:func:`~mecc_nlp.methods.base.register`'s ``auto_rank``) that
    can treat the objective and constraints: the full-space NLP, except for the plain problem
    (the mean cost, no constraints) past the measured crossover (:func:`nlp_within_crossover`),
    where the next candidate (the reduced-space method) is faster. Never decided by which
    settings are present.
    """
    if spec is None or isinstance(spec, dict):
        spec = spec_from_options(spec)[0]
    able = [n for n in sorted(AUTO_RANK, key=AUTO_RANK.__getitem__) if REGISTRY[n].supports(spec)]
    if not able:
        raise OptionError("no registered method can treat this specification")
    name = able[0]
    m = REGISTRY[name]
    title = m.long_title or m.title
    if not spec.plain:
        what = spec.constraints.describe() if spec.constraints.any else f"the {spec.objective.kind} objective"
        return name, f"auto: {title}, which takes {what}"
    if problem is None or name != "nlp":
        return name, f"auto: {title}"
    n, p = problem.n_states, problem.n_free
    size = f"{n} states and {p} free gains (n^3 / p = {n**3 / max(p, 1):.3g})"
    if not nlp_within_crossover(n, p) and len(able) > 1:
        other = REGISTRY[able[1]]
        return other.name, (
            f"auto: {other.long_title or other.title}; with {size} the plant is past the measured crossover "
            f"(n^3 / p <= {AUTO_NLP_MAX_RATIO:g}, or n <= {AUTO_NLP_ALWAYS_STATES}) beyond which it is faster "
            "than the full-space NLP"
        )
    if name == "nlp":
        return name, f"auto: {title} ({size}: within the measured crossover)"
    return name, f"auto: {title}"


def choose_method(spec: DesignSpec | dict | None = None, problem: Problem | None = None) -> str:
    """The name of what ``method="auto"`` runs (:func:`auto_choice`)."""
    return auto_choice(spec, problem)[0]


def _refusal(m: Method, spec: DesignSpec) -> str:
    able = [x for x in available_methods().values() if x.supports(spec)]
    use = f"{able[0].long_title or able[0].title} (method='{able[0].name}')" if able else "a method that takes it"
    if spec.constraints.any and not m.constraints:
        return f"{spec.constraints.describe()} need {use}, not {m.title}"
    return f"{m.title} minimises the mean cost only; use method='{able[0].name if able else '?'}' for max or blend"


def _setting_names(m: Method) -> set[str]:
    return {f.name for f in dataclasses.fields(m.Settings) if not f.metadata.get("internal")}


def _valid_option_names(m: Method) -> list[str]:
    names = [*_setting_names(m), "escapes", "grid", "spec", "starts"]
    if m.objectives != {"mean"}:
        names += ["objective", "blend"]
    if m.constraints:
        names += ["decay", "min_damping", "max_sensitivity"]
    return sorted(names)


def _settings(m: Method, chosen_by: str, settings: Any, rest: dict) -> Any:
    if settings is not None:
        if rest:
            raise OptionError("give a method's settings either as settings=... or in options, not both")
        if not isinstance(settings, m.Settings):
            owner = next((x for x in available_methods().values() if isinstance(settings, x.Settings)), None)
            whose = f"settings of {owner.title}" if owner else f"a {type(settings).__name__}"
            raise OptionError(
                f"{whose} given to {m.title}{chosen_by}; pass method='{owner.name if owner else '...'}' "
                f"or {m.Settings.__name__}(...)"
            )
        return settings
    foreign = sorted(set(rest) - _setting_names(m))
    if foreign and chosen_by:  # method="auto": say which method takes them, never switch to it
        for key in foreign:
            owners = [x for x in available_methods().values() if key in _setting_names(x)]
            if owners:
                raise OptionError(
                    f"option {key!r} is a setting of {owners[0].title}, not of {m.title}{chosen_by}; "
                    f"pass method='{owners[0].name}' to use it"
                )
    if foreign:
        valid = _valid_option_names(m)
        raise OptionError(
            f"unknown option{'s' if len(foreign) > 1 else ''} {', '.join(map(repr, foreign))} "
            f"for {m.title}{did_you_mean(foreign, valid)}; valid options are: {', '.join(valid)}"
        )
    return m.Settings(**rest)


def resolve(
    method: str | None = None,
    spec: DesignSpec | None = None,
    settings: Any = None,
    options: dict | None = None,
    problem: Problem | None = None,
) -> tuple[Method, DesignSpec, Any]:
    """The method, specification and settings a design call stands for, all validated
    (``method="auto"`` decides with :func:`auto_choice`, for ``problem`` when given).

    Raises :class:`~mecc_nlp.OptionError` for an unknown method, a specification
    the method cannot treat, or settings it does not take.
    """
    if options is not None and spec is not None:
        raise OptionError("give either spec=DesignSpec(...) or the options dict, not both")
    if spec is None:
        spec, rest = spec_from_options(options)
    elif not isinstance(spec, DesignSpec):
        raise OptionError(f"spec must be a mecc_nlp.DesignSpec; got {type(spec).__name__}")
    else:
        rest = {}
    if spec.settings is not None:
        if settings is not None:
            raise OptionError("give the method's settings once: in spec.settings or as settings=")
        settings = spec.settings
    name = "auto" if method is None else method
    if not isinstance(name, str):
        raise OptionError(f"method must be a name, one of: {', '.join(method_names())}; got {name!r}")
    chosen_by = ""
    if name == "auto":
        name = choose_method(spec, problem)
        what = "the mean objective without constraints" if spec.plain else "this specification"
        chosen_by = f" (which method='auto' chose for {what})"
    m = get_method(name)
    if not m.supports(spec):
        raise OptionError(_refusal(m, spec))
    s = _settings(m, chosen_by, settings, rest)
    spec = dataclasses.replace(spec, settings=s)
    return m, spec, s


def design(
    problem: Problem,
    spec: DesignSpec | None = None,
    *,
    method: str | None = None,
    start: Any = None,
    settings: Any = None,
    options: dict | None = None,
) -> Result:
    """Design a gain for ``problem``.

    Parameters
    ----------
    problem : Problem
    spec : DesignSpec, optional
        Objective, constraints, post-check, number of starts and of saddle
        escapes (default: the paper's problem, the mean cost, post-checked for
        stability on the default grid (101 x 101 in 2-D), 3 escapes).
    method : str, optional
        ``"auto"`` (default: the first registered method that can treat the
        specification, :func:`choose_method`), or a registered method's name:
        ``"reduced"`` (Newton's method on the gains, the S_i eliminated),
        ``"nlp"`` (the full-space CasADi/Ipopt NLP), ``"gradient"`` (the
        paper's method). ``Result.method`` says which ran.
    start : array_like or Result, optional
        A gain stabilizing every design point; default found by the start
        search of :mod:`mecc_nlp.methods.start`, the same for every method.
    settings : dataclass, optional
        The chosen method's settings (``ReducedSettings``, ``NLPSettings``,
        ``GradientSettings``); default its defaults.
    options : dict, optional
        The dictionary form of ``spec`` and ``settings`` together (kept for
        compatibility): ``objective``, ``blend``, ``decay``, ``min_damping``, ``max_sensitivity``,
        ``grid``, ``spec`` (the post-check's :class:`~mecc_nlp.Spec`),
        ``starts``, ``escapes``, and the method's settings by name.

    Returns
    -------
    Result
        Success only when the method converged and the independent checks
        passed: stability at every design point, the solver's Lyapunov
        residuals (when it has S), the envelope post-check, and for the plain
        problem (the mean cost without constraints) the first- and
        second-order conditions too (constrained and max/blend designs skip
        those two; ``res.verdict.checked`` lists what was checked).

    Examples
    --------
    >>> from mecc_nlp import DesignSpec, Constraints, design
    >>> from mecc_nlp.scenarios import rpv_lateral
    >>> res = design(rpv_lateral.problem(points=4))                      # doctest: +SKIP
    >>> res = design(rpv_lateral.problem(points=4),                      # doctest: +SKIP
    ...              DesignSpec(constraints=Constraints(decay=0.1)))
    """
    if not isinstance(problem, Problem):
        raise ProblemError(f"design needs a mecc_nlp.Problem first; got {type(problem).__name__}")
    m, spec, settings = resolve(method, spec, settings, options, problem)
    auto = method in (None, "auto")
    choice = auto_choice(spec, problem)[1] if auto else ""
    handover = auto and m.name == "nlp" and spec.plain and "reduced" in REGISTRY
    if handover and settings == m.Settings():  # the reduced method, not the rounds, after a failed direct solve
        settings = dataclasses.replace(settings, rounds=False, handover=True)
        spec = dataclasses.replace(spec, settings=settings)
    else:
        handover = False
    m.check(problem, spec, settings)
    check_grid(problem, spec.checks.grid)  # a post-check grid too large is refused before the solve
    check_margin_spec(problem, spec.checks.spec)  # margins asked of a problem that has none: before the solve
    t0 = time.perf_counter()
    try:
        with _numerical_breakdown("the start search"):
            C0, info = obtain_start(problem, start, _stage)
    except NoStabilizingStart as err:
        from mecc_nlp.methods.start import no_start_message

        return assess(
            problem,
            err.gain,
            Termination("not_stabilizing", no_start_message(problem, err), 0),
            method=m.name,
            start={"how": "failed", "history": err.history, "tried": err.tried},
            timings={"start": time.perf_counter() - t0},
            spec=spec,
        )
    t_start = time.perf_counter() - t0
    sp = StartPoint(np.asarray(C0, dtype=float), info, given=start is not None)
    out = _solve(m, problem, sp, spec, settings)
    if handover and out.termination != "optimal":
        # method="auto": the NLP's direct solve did not converge from this start; the reduced method
        # continues from the same start (the NLP's own fallbacks, the proximal rounds, are slower)
        first = out
        m = REGISTRY["reduced"]
        settings = m.Settings()
        spec = dataclasses.replace(spec, settings=settings)
        out = _solve(m, problem, sp, spec, settings)
        out = dataclasses.replace(
            out,
            nit=out.nit + first.nit,
            timings={**{f"nlp_{k}": v for k, v in first.timings.items()}, **out.timings},
            stats={
                **out.stats,
                "nlp_first": {
                    "termination": first.termination,
                    "message": first.message,
                    "iterations": first.nit,
                    "rounds": first.stats.get("rounds"),
                },
            },
        )
        choice = (
            f"{choice}; its direct solve ended '{first.termination}' after {first.nit} iterations from the start, "
            f"so {m.long_title or m.title} continued from the same start"
        )
    info = {**info, **out.start_record}
    if spec.starts > 1:
        out, info = _multistart(problem, m, sp, spec, settings, out, info)
    with _numerical_breakdown("the independent check of the solver's answer"):
        res = _assessed(problem, m, out, spec, info, {"start": t_start})
    try:
        res = _escape_saddles(problem, m, res, spec, settings)
    except NUMERICAL_ERRORS:  # an escape is an extra: the assessed answer stands as it is
        pass
    return dataclasses.replace(res, choice=choice) if choice else res


#: What numerical code raises when the arithmetic breaks down (overflow to inf, NaN in a factorisation,
#: a matrix that rounding made singular): a design reports it, never as a traceback.
NUMERICAL_ERRORS = (np.linalg.LinAlgError, FloatingPointError, OverflowError, ZeroDivisionError)

BREAKDOWN_HINT = (
    "this happens when the problem's scales are extreme for double precision (entries near 1e-100 or 1e100, "
    "weights or rates that differ by many orders of magnitude, a decay rate far beyond the plant's): rescale "
    "the states, inputs, time or weights"
)


@contextlib.contextmanager
def _numerical_breakdown(where: str) -> Iterator[None]:
    """Turn a numerical breakdown inside ``where`` into a :class:`ProblemError` saying so."""
    try:
        yield
    except NUMERICAL_ERRORS as exc:
        raise ProblemError(f"{where} broke down numerically ({type(exc).__name__}: {exc}); {BREAKDOWN_HINT}") from exc


def _solve(m: Method, problem: Problem, sp: StartPoint, spec: DesignSpec, settings: Any) -> Outcome:
    """``m.solve``, a numerical breakdown inside it reported as the solver's failure (status
    ``invalid_number``, the start gain kept, judged like any other outcome)."""
    try:
        return m.solve(problem, sp, spec, settings)
    except NUMERICAL_ERRORS as exc:
        return Outcome(
            sp.gain,
            "invalid_number",
            f"{m.long_title or m.title} broke down numerically ({type(exc).__name__}: {exc}); {BREAKDOWN_HINT}",
            0,
        )


def _assessed(problem: Problem, m: Method, out: Outcome, spec: DesignSpec, info: dict, timings: dict) -> Result:
    return assess(
        problem,
        out.gain,
        Termination(out.termination, out.message, out.nit),
        method=m.name,
        S_solver=out.S,
        multipliers=out.multipliers,
        solver_stats=out.stats,
        start=info,
        timings={**timings, **out.timings},
        spec=spec,
    )


def _escape_saddles(problem: Problem, m: Method, res: Result, spec: DesignSpec, settings: Any) -> Result:
    """From a saddle, a step along its most negative curvature and the method again, up to
    ``spec.escapes`` times (:func:`mecc_nlp.analysis.curvature.escape_saddle`).

    A saddle is a verified stationary point with negative curvature, or an unconverged
    solve that stopped at a stationary stabilizing gain with negative curvature (the
    NLP's step computation fails there). The iterations and timings of every solve are
    summed; ``start["escapes"]`` records each escape. A saddle that cannot be left is
    returned as it is (status ``saddle``, never success).
    """
    escapes: list[dict] = []
    for _ in range(spec.escapes if spec.plain else 0):
        sol = _saddle_to_escape(res)
        if sol is None:
            break
        t0 = time.perf_counter()
        C_new = escape_saddle(problem, res.gain, sol)
        t_escape = time.perf_counter() - t0
        if C_new is None:
            escapes.append({"from_cost": float(res.fun), "from_status": res.status, "escaped": False})
            break
        info = {"how": "a step along the negative curvature of a saddle", "stages": 0, "gain": C_new.tolist()}
        out = _solve(m, problem, StartPoint(C_new, info, given=True), spec, settings)
        again = _assessed(problem, m, out, spec, res.start, {"escape": t_escape})
        escapes.append(
            {
                "from_cost": float(res.fun),
                "from_status": res.status,
                "escaped": True,
                "step_cost": float(evaluate(problem, C_new).cost),
                "to_cost": float(again.fun),
                "to_status": again.status,
                "iterations": int(again.nit),
            }
        )
        if not again.fun < res.fun:  # a solver that ended above its start: keep the saddle and say so
            break
        res = again.counting(res)  # the effort of every solve
    if escapes:
        res = dataclasses.replace(res, start={**res.start, "escapes": escapes})
    return res


def _saddle_to_escape(res: Result) -> SecondOrder | None:
    """The second-order check of a result to escape from, or None.

    A ``saddle`` (verified stationary, negative curvature), or a solver that stopped
    without converging at a stationary stabilizing gain (the full-space NLP fails with
    ``solver_error`` at the padded static gain of a compensator problem) where the
    curvature is negative.
    """
    if res.status == "saddle":
        return second_order(res.problem, res.gain)
    if res.success or res.status in ("not_stabilizing", "postcheck_failed", "verification_failed"):
        return None
    if not (res.checks.get("stable") and res.checks.get("gradient_norm", np.inf) <= GRADIENT_TOL):
        return None
    sol = second_order(res.problem, res.gain)
    return None if sol.ok else sol


def _stage(problem: Problem, C: np.ndarray, shift: float) -> np.ndarray:
    """The start search's stage solver, the same for every method: a loose reduced-space solve."""
    return reduced.stage(problem, C, shift)


#: Seed of the multi-start perturbations (results are reproducible), and the relative
#: difference of objective values above which two optima count as distinct.
MULTISTART_SEED = 20261212
MULTISTART_DISTINCT = 1e-6


def _objective_value(problem: Problem, C: np.ndarray, spec: DesignSpec) -> float:
    per = evaluate(problem, C).per_point
    if not np.isfinite(per).all():
        return np.inf
    return spec.objective.value(float(problem.weights @ per), float(per.max()))


def _multistart(
    problem: Problem,
    m: Method,
    first_start: StartPoint,
    spec: DesignSpec,
    settings: Any,
    first: Outcome,
    info: dict,
) -> tuple[Outcome, dict]:
    """Solve from ``spec.starts`` gains: the start and seeded perturbations of it that still stabilize.

    Perturbations are Gaussian in the scaled gains, of half the start's size
    (halved again, up to five times, until every design point is stable).
    Returns the best converged outcome, with a record of the optima found.
    """
    from mecc_nlp.lq.scaling import Scaling

    rng = np.random.default_rng(MULTISTART_SEED)
    sc = Scaling.for_problem(problem)
    gm = sc.gain_map(problem)
    x0 = gm.theta(sc.gain_to_scaled(first_start.gain))
    size = max(np.linalg.norm(x0) / np.sqrt(max(problem.n_free, 1)), 1e-3)
    runs = [first]
    for _ in range(spec.starts - 1):
        delta = 0.5 * size
        for _ in range(6):
            C = sc.gain_from_scaled(gm.gain(x0 + delta * rng.standard_normal(x0.shape)))
            if spectral_abscissa(problem, C).max() < 0:
                info = {"how": "a seeded perturbation of the start", "stages": 0, "gain": C.tolist()}
                runs.append(_solve(m, problem, StartPoint(C, info, given=True), spec, settings))
                break
            delta /= 2
    ok = [r for r in runs if r.termination == "optimal"]
    values = [_objective_value(problem, r.gain, spec) for r in ok]
    distinct: list[float] = []
    for v in sorted(values):
        if not distinct or v > distinct[-1] * (1 + MULTISTART_DISTINCT):
            distinct.append(v)
    best = ok[int(np.argmin(values))] if ok else first
    timings = {k: sum(r.timings.get(k, 0.0) for r in runs) for k in first.timings}
    best = dataclasses.replace(best, nit=sum(r.nit for r in runs), timings=timings)
    info = dict(info)
    info["starts"] = {
        "tried": len(runs),
        "converged": len(ok),
        "distinct_optima": len(distinct),
        "objective_values": distinct,
    }
    return best, info


__all__ = [
    "Method",
    "Outcome",
    "StartPoint",
    "auto_choice",
    "nlp_within_crossover",
    "choose_method",
    "design",
    "get_method",
    "method_names",
    "available_methods",
    "register",
    "resolve",
    "unregister",
]
