"""The JSON the package writes, as data: its JSON Schemas (draft 2020-12) and their version.

Five kinds, each a file of ``mecc_nlp/schemas/`` (installed with the package):

- ``"result"``: one design or checked gain (``mecc-nlp design --json``, ``check --json``,
  :meth:`mecc_nlp.Result.to_dict`);
- ``"sweep"``: one record of a sweep (a line of ``DIR/results.jsonl``, an element of
  ``mecc-nlp sweep --json``);
- ``"convergence"``: one row of the convergence study (``convergence --json``, ``convergence.json``);
- ``"response"``: the time responses of ``mecc-nlp response --out`` (``response.json``);
- ``"reproduction"``: the paper's tables, ``mecc-nlp reproduce``'s ``tables.json`` (its rows are open:
  the listed keys are typed and required, others may follow).

Every such object carries ``schema_version`` (:data:`SCHEMA_VERSION`; docs/cli.md says when it
changes). :func:`validate` checks an object against its kind's schema (it needs the ``jsonschema``
package: ``pip install jsonschema``) and :func:`schema` returns the schema itself.
"""

from __future__ import annotations

import copy
import functools
import json
from collections.abc import Iterable
from importlib import resources
from typing import Any

from mecc_nlp.errors import MeccError, OptionError, did_you_mean

#: The version of the JSON output's schemas: "MAJOR.MINOR" (docs/cli.md: the rule for bumping it).
SCHEMA_VERSION = "1.0"

#: The kinds of JSON the package writes, and what each is.
KINDS = {
    "result": "one design or checked gain (design --json, check --json, Result.to_dict())",
    "sweep": "one sweep record (a line of results.jsonl; sweep --json prints a list of them)",
    "convergence": "one convergence-study row (convergence --json and convergence.json hold a list of them)",
    "response": "the time responses of mecc-nlp response --out (response.json)",
    "reproduction": "the paper's tables as mecc-nlp reproduce writes them (tables.json)",
}

#: The method names the package itself writes besides its registered methods: the baselines.
BASELINE_METHODS = ("lqr", "given", "forced")


class SchemaError(MeccError, ValueError):
    """A JSON object that does not match its schema; the message names the path of the violation."""


def _kind(kind: str) -> str:
    if kind not in KINDS:
        raise OptionError(
            f"unknown JSON kind {kind!r}{did_you_mean([kind], list(KINDS))}; choose one of: {', '.join(KINDS)}"
        )
    return kind


@functools.cache
def _stored(kind: str) -> dict:
    text = (resources.files("mecc_nlp") / "schemas" / f"{kind}.schema.json").read_text(encoding="utf-8")
    return json.loads(text)


def schema(kind: str = "result") -> dict:
    """The JSON Schema (draft 2020-12) of ``kind`` (one of :data:`KINDS`), as stored
    in the package (a fresh copy: change it freely)."""
    return copy.deepcopy(_stored(_kind(kind)))


@functools.cache
def _validator(kind: str) -> Any:
    try:
        import jsonschema
    except ImportError:
        raise OptionError(
            "validating JSON needs the jsonschema package: pip install jsonschema (or pip install 'mecc-nlp[dev]')"
        ) from None
    cls = jsonschema.Draft202012Validator
    return cls(_stored(kind), format_checker=cls.FORMAT_CHECKER)


def _path(parts: Iterable[str | int], prefix: str = "") -> str:
    """``postcheck.margins.delay`` / ``points[2].airspeed`` (after ``prefix``, e.g. ``[3]``); ``(top level)``
    for the object itself."""
    out = prefix
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _methods() -> set[str]:
    from mecc_nlp.methods.base import REGISTRY

    return set(REGISTRY) | set(BASELINE_METHODS)


def validate(obj: Any, kind: str = "result") -> None:
    """Check ``obj`` (parsed JSON) against the schema of ``kind``; raise :class:`SchemaError` naming
    the path of the first violation (of several, jsonschema's most relevant), e.g. ``at
    postcheck.margins.delay: 'x' is not of type 'number', 'null'``. A list is checked element by
    element (``sweep --json`` and ``convergence --json`` print lists of records; the path then
    starts with the index, ``[3].cost``). For a result, ``method`` must also name a registered
    method or a baseline (lqr, given, forced). Returns None when it matches."""
    _kind(kind)
    if isinstance(obj, list) and kind in ("sweep", "convergence"):
        for i, item in enumerate(obj):
            _check(item, kind, f"[{i}]")
    else:
        _check(obj, kind, "")


def _check(obj: Any, kind: str, prefix: str) -> None:
    validator = _validator(kind)  # first: without jsonschema, its own message
    from jsonschema.exceptions import best_match

    error = best_match(validator.iter_errors(obj))  # of several violations, the most telling
    head = f"{kind} JSON (schema_version {SCHEMA_VERSION}) does not match its schema at"
    if error is not None:
        raise SchemaError(f"{head} {_path(error.absolute_path, prefix)}: {_short(error)}")
    if kind == "result" and obj.get("method") not in _methods():
        raise SchemaError(
            f"{head} {_path(['method'], prefix)}: {obj.get('method')!r} is neither a registered method "
            f"({', '.join(sorted(_methods() - set(BASELINE_METHODS)))}) nor a baseline ({', '.join(BASELINE_METHODS)})"
        )


def _short(error: Any, limit: int = 160) -> str:
    """jsonschema's message with the offending value (a whole gain or result, say) and any schema it
    quotes cut short."""
    message, value = error.message, repr(error.instance)
    if message.startswith(value) and len(value) > limit:
        message = value[: limit - 4] + " ..." + message[len(value) :]
    return message if len(message) <= 2 * limit else message[: 2 * limit - 4] + " ..."


__all__ = ["BASELINE_METHODS", "KINDS", "SCHEMA_VERSION", "SchemaError", "schema", "validate"]
