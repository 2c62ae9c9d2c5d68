"""Exception and warning classes of mecc_nlp.

Every class derives from a built-in as well, so that ``except ValueError`` in
user code keeps working.
"""

from __future__ import annotations


class MeccError(Exception):
    """Base class of every error raised by mecc_nlp."""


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


class MeccWarning(UserWarning):
    """Warnings about inputs that are accepted but questionable."""


def check_options(given: dict, valid, where: str) -> None:
    """Raise :class:`OptionError` if ``given`` holds a name not in ``valid``."""
    unknown = sorted(set(given) - set(valid))
    if unknown:
        raise OptionError(
            f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
            f"for {where}; valid options are: {', '.join(sorted(valid))}"
        )
