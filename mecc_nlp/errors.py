"""Exception and warning classes of mecc_nlp.

Every class derives from a built-in as well, so that ``except ValueError`` in
user code keeps working.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any


class MeccError(Exception):
    """Base class of every error raised by mecc_nlp."""

    #: the row of W at which evaluating a plant raised it (set by mecc_nlp.model.plant), else None
    point: int | None = None


class DimensionError(MeccError, ValueError):
    """A matrix or array has the wrong shape."""


class ProblemError(MeccError, ValueError):
    """A problem description is invalid (values, not shapes)."""


class OptionError(MeccError, TypeError):
    """An unknown or invalid option was given."""


class StartError(MeccError, ValueError):
    """A user-supplied start gain is unusable (for example, not stabilizing)."""


class ScenarioError(MeccError, LookupError):
    """A scenario could not be found or loaded."""


class ResourceError(MeccError, MemoryError):
    """A problem too large for this machine, refused before any work (with an estimate)."""


class MeccWarning(UserWarning):
    """Warnings about inputs that are accepted but questionable."""


def compact(k: int, separators: bool = True) -> str:
    """A whole number for a message: as it is (with thousands separators), or past 15 digits in
    the form 1.0e+400 (Python's float cannot hold it: ``10**400``)."""
    if abs(k) < 10**15:
        return f"{k:,}" if separators else str(k)
    digits = str(abs(k))
    return f"{'-' if k < 0 else ''}{digits[0]}.{digits[1]}e+{len(digits) - 1}"


def shown(value: object, limit: int = 60) -> str:
    """A value as a message echoes it: its repr, a whole number of more than 15 digits as its
    size (``10**400`` is "a 401-digit number (about 1.0e+400)"), anything longer than ``limit``
    characters cut short."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**15:
        return f"a {len(str(abs(value)))}-digit number (about {compact(value)})"
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def did_you_mean(names: Iterable[Any], valid: Iterable[Any]) -> str:
    """`` (did you mean 'feedback'?)`` for a misspelt name, or ``""``."""
    import difflib

    valid = [str(v) for v in valid]
    folded = {v.lower(): v for v in valid}
    close = []
    for name in names:  # a name right but for its case first ('ac15' for AC15), then a misspelling
        same = folded.get(str(name).lower())
        close += [same] if same is not None else difflib.get_close_matches(str(name), valid, n=1)
    return f" (did you mean {', '.join(map(repr, close))}?)" if close else ""


def check_options(given: Mapping[str, Any], valid: Iterable[str], where: str) -> None:
    """Raise :class:`OptionError` if ``given`` holds a name not in ``valid``."""
    unknown = sorted(set(given) - set(valid))
    if unknown:
        raise OptionError(
            f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
            f"for {where}{did_you_mean(unknown, valid)}; valid options are: {', '.join(sorted(valid))}"
        )


def plain_options(options: dict | None, defaults: dict, where: str) -> dict:
    """The defaults updated by the options of a method that minimises the plain mean cost.

    Decay or damping constraints and the max/blend objectives are refused with the
    method to use instead; their neutral values (None, "mean") are dropped, so that
    the same options dict can be handed to any method; other unknown names are
    refused by :func:`check_options`.
    """
    options = dict(options or {})
    if any(options.get(k) is not None for k in ("decay", "min_damping")):
        raise OptionError(f"decay and damping constraints need the full-space NLP (method='nlp'), not {where}")
    if options.get("objective") not in (None, "mean") or options.get("blend") is not None:
        raise OptionError(f"{where} minimises the mean cost only; use method='nlp' for max or blend")
    neutral = {"objective": (None, "mean"), "decay": (None,), "min_damping": (None,), "blend": (None,)}
    options = {k: v for k, v in options.items() if not (k in neutral and v in neutral[k])}
    check_options(options, defaults, where)
    return {**defaults, **options}
