"""Finding and loading scenario modules.

A scenario is a Python module with a function ``problem(**options) ->
Problem``. It is named either by its short name, a module of
``mecc_nlp.scenarios`` (the repository's ``scenarios/`` folder, installed
under that name), or by the path of a Python file.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import pkgutil
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from mecc_nlp.errors import MeccError, OptionError, ProblemError, ScenarioError, did_you_mean

if TYPE_CHECKING:
    from mecc_nlp.model.problem import Problem


class ScenarioImportError(ScenarioError):
    """A scenario file was found but raised while importing (or its ``problem()`` raised); carries its
    traceback."""


def label(module: ModuleType) -> str:
    """A scenario's name in messages: its NAME, else its file's name (a file scenario) or short name."""
    name = getattr(module, "NAME", None)
    if isinstance(name, str) and name:
        return name
    file = getattr(module, "__file__", None)
    if module.__name__.startswith("mecc_nlp_user_scenario_") and file:
        return Path(file).name
    return module.__name__.rpartition(".")[2]


def available() -> list[str]:
    """Short names of the bundled scenarios."""
    import mecc_nlp.scenarios as scenarios  # (mypy resolves it in a checkout, where scenarios/ is not under mecc_nlp/)

    return sorted(
        m.name
        for m in pkgutil.iter_modules(scenarios.__path__)
        if not m.name.startswith("_") and _defines_problem(Path(scenarios.__path__[0]) / f"{m.name}.py")
    )


def _defines_problem(path: Path) -> bool:
    """A scenario module defines ``problem``; helpers beside them (the RPV's atmosphere, the
    paper's reproduction) do not. Read from the source: listing imports nothing."""
    import ast

    try:
        tree = ast.parse(path.read_text())
    except (OSError, SyntaxError):
        return False
    return any(isinstance(n, ast.FunctionDef) and n.name == "problem" for n in tree.body)


def load(name: str) -> ModuleType:
    """The scenario module for a short name or a path to a ``.py`` file."""
    looks_like_path = name.endswith(".py") or "/" in name or "\\" in name
    if looks_like_path:
        path = Path(name)
        if path.is_dir():
            raise ScenarioError(
                f"scenario {name!r} is a directory; give a scenario's .py file (a module with a function "
                "problem(**options) returning a mecc_nlp.Problem) or a bundled scenario's short name"
            )
        if not path.is_file():
            with_py = path.with_name(path.name + ".py")
            hint = f" (did you mean {str(with_py)!r}?)" if not name.endswith(".py") and with_py.is_file() else ""
            raise ScenarioError(f"scenario file {name!r} does not exist{hint}")
        mod_name = f"mecc_nlp_user_scenario_{abs(hash(str(path.resolve())))}"
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:  # a file Python cannot import (not .py): not a scenario
            raise ScenarioError(
                f"scenario file {name!r} is not a Python module; give a scenario's .py file (a module with a "
                "function problem(**options) returning a mecc_nlp.Problem)"
            )
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        try:
            spec.loader.exec_module(module)
        except SystemExit as exc:  # sys.exit() in the file: not our exit code to pass on
            del sys.modules[mod_name]
            raise ScenarioError(
                f"scenario file {name!r} called sys.exit({exc.code!r}) while importing; a scenario file defines "
                "problem(**options) and exits nothing"
            ) from None
        except Exception as exc:
            del sys.modules[mod_name]
            raise ScenarioImportError(f"scenario file {name!r} failed to import: {type(exc).__name__}: {exc}") from exc
    else:
        if name not in available():
            hint = (
                f" (did you mean the file {name + '.py'!r}?)"
                if Path(name + ".py").is_file()
                else did_you_mean([name], available())
            )
            raise ScenarioError(
                f"unknown scenario {name!r}{hint}; available: {', '.join(available())} (or give a path to a .py file)"
            )
        try:
            module = importlib.import_module(f"mecc_nlp.scenarios.{name}")
        except Exception as exc:
            raise ScenarioImportError(f"scenario {name!r} failed to import: {type(exc).__name__}: {exc}") from exc
    if not callable(getattr(module, "problem", None)):
        what = "" if not hasattr(module, "problem") else f" (its problem is a {type(module.problem).__name__})"
        raise ScenarioError(f"scenario {name!r} has no function problem(**options) returning a mecc_nlp.Problem{what}")
    return module


def _is_file_scenario(module: ModuleType) -> bool:
    return module.__name__.startswith("mecc_nlp_user_scenario_")


def build(module: ModuleType, **options: Any) -> Problem:
    """Call the scenario's ``problem`` with the options it accepts; unknown ones are an error."""
    sig = inspect.signature(module.problem)
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
    valid = [n for n, p in sig.parameters.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]
    unknown = [k for k in options if k not in valid]
    name = label(module)
    if unknown and not takes_any:
        raise OptionError(
            f"scenario {name!r} does not take option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(unknown)}{did_you_mean(unknown, valid)}; it takes: {', '.join(valid) or 'none'}"
        )
    try:
        problem = module.problem(**options)
    except MeccError as exc:
        if _is_file_scenario(module) and name not in str(exc):  # say whose input it was
            try:
                raise type(exc)(f"scenario {name!r}: {exc}") from None
            except TypeError:  # an error class with another signature: as it is
                pass
        raise
    except SystemExit as exc:  # sys.exit() in problem(): not our exit code to pass on
        raise ScenarioError(f"scenario {name!r}: problem() called sys.exit({exc.code!r}); it must return a "
                            "mecc_nlp.Problem or raise an error")  from None  # fmt: skip
    except Exception as exc:  # the scenario's own fault (or an option it cannot take): say whose
        given = ", ".join(f"{k}={v!r}" for k, v in options.items())
        text = f"scenario {name!r} failed to build its problem{f' ({given})' if given else ''}: "
        text += f"{type(exc).__name__}: {exc}"
        if _is_file_scenario(module):
            raise ScenarioImportError(text) from exc
        raise ScenarioError(text) from None
    return check_built(problem, name)


def check_built(problem: Any, name: str) -> Problem:
    """What a scenario's ``problem()`` returned must be a usable Problem: its states, and an envelope whose
    ``to_w`` gives finite parameter vectors of the plant's size (tried on a 3-per-axis grid)."""
    from mecc_nlp.model.problem import Problem

    if not isinstance(problem, Problem):
        raise ScenarioError(f"scenario {name!r}: problem() returned {type(problem).__name__}, not a mecc_nlp.Problem")
    if problem.n_states < 1:
        raise ScenarioError(f"scenario {name!r}: its problem has no states (n = 0); a plant needs at least one")
    env = problem.envelope
    if env is not None:
        coords = env.grid(3)
        try:
            with np.errstate(all="ignore"):
                w = np.asarray(env.to_w(coords), dtype=float)
        except Exception as exc:
            raise ScenarioError(
                f"scenario {name!r}: its envelope's to_w failed on the envelope's points "
                f"({', '.join(env.names)}): {type(exc).__name__}: {exc}"
            ) from None
        k = problem.points.w.shape[1]
        if w.shape != (coords.shape[0], k):
            raise ScenarioError(
                f"scenario {name!r}: its envelope's to_w gave shape {w.shape} for {coords.shape[0]} points; "
                f"it must give {coords.shape[0]} x {k} (one parameter vector per point, as the design points have)"
            )
        bad = ~np.isfinite(w).all(axis=1)
        if bad.any():
            raise ScenarioError(
                f"scenario {name!r}: its envelope's to_w gave a non-finite parameter vector "
                f"{w[bad][0].tolist()} at {env.label(coords[bad][0])}; it must be finite over the whole envelope"
            )
    return problem


def feedback_mask(feedback: Any, names: Sequence[str], n_inputs: int, kind: str = "state") -> np.ndarray:
    """The n_inputs x len(names) gain mask of the signals named in ``feedback`` ("v,p,r" or a
    sequence); None: every one. Unknown or no names are errors that list the valid ones."""
    if feedback is None:
        return np.ones((n_inputs, len(names)), dtype=bool)
    if isinstance(feedback, str):
        chosen = [s.strip() for s in feedback.split(",")]
    elif isinstance(feedback, (list, tuple, set, frozenset)) and all(isinstance(s, str) for s in feedback):
        chosen = [s.strip() for s in feedback]
    else:
        raise ProblemError(
            f"feedback must name the {kind}s to feed back, as 'a,b' or a list of names (of: {', '.join(names)}); "
            f"got {feedback!r}"
        )
    chosen = [s for s in chosen if s]
    if not chosen:
        raise ProblemError(f"feedback names no {kind}; give some of: {', '.join(names)}")
    unknown = [s for s in chosen if s not in names]
    if unknown:
        folded = {str(n).lower(): str(n) for n in names}
        if all(s.lower() in folded for s in unknown):  # only the case is wrong
            hint = f" (did you mean {','.join(folded.get(s.lower(), s) for s in chosen)!r}? names are case-sensitive)"
        else:
            hint = did_you_mean(unknown, names)
        raise ProblemError(
            f"unknown {kind}{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} in feedback"
            f"{hint}; the {kind}s are: {', '.join(names)}"
        )
    return np.repeat(np.array([[s in chosen for s in names]]), n_inputs, axis=0)
