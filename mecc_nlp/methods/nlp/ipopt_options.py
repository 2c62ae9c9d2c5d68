"""Ipopt options checked before a solve: names against Ipopt's own option list, types, ranges.

Ipopt prints its option documentation on request (``print_options_documentation``); it is read
once per process from a one-variable problem, and every user option is checked against it: an
unknown name, a value of the wrong type or one Ipopt rejects (a range, a setting) is an
:class:`~mecc_nlp.errors.OptionError` naming the option, never CasADi's RuntimeError at the solve.
"""

from __future__ import annotations

import contextlib
import functools
import io
import math
import re
import sys

from mecc_nlp.errors import OptionError, did_you_mean


@contextlib.contextmanager
def _captured_stdout():
    """CasADi writes Ipopt's text through Python's sys.stdout: keep it off the user's output."""
    buf, old = io.StringIO(), sys.stdout
    sys.stdout = buf
    try:
        yield buf
    finally:
        sys.stdout = old


def _tiny(ipopt: dict):
    import casadi as ca

    x = ca.MX.sym("x")
    return ca.nlpsol("mecc_option_check", "ipopt", {"x": x, "f": (x - 1) ** 2},
                     {"ipopt": ipopt, "print_time": False, "error_on_fail": False})  # fmt: skip


@functools.lru_cache(maxsize=1)
def option_table() -> dict[str, tuple[str, str]]:
    """Ipopt's options: name -> (type: "real", "integer" or "string", the range or settings in words).

    Empty when the documentation cannot be read (the options are then checked by Ipopt alone).
    """
    try:
        with _captured_stdout() as buf:
            s = _tiny({"print_options_documentation": "yes", "print_options_mode": "doxygen",
                       "print_advanced_options": "yes", "print_level": 5, "sb": "yes", "max_iter": 0})  # fmt: skip
            s(x0=0)
    except Exception:  # pragma: no cover - an Ipopt without the doxygen mode
        return {}
    table: dict[str, tuple[str, str]] = {}
    for block in buf.getvalue().split("\\anchor OPT_")[1:]:
        name = block.split(None, 1)[0]
        kind = re.search(r"this (real|integer|string) option", block)
        rng = re.search(r"The valid range for this \w+ option is (.*?) and its default", block, re.S)
        text = rng.group(1) if rng else ""
        text = text.replace("&le;", "<=").replace("&ge;", ">=").replace("&lt;", "<").replace("&gt;", ">")
        table[name] = (kind.group(1) if kind else "string", re.sub(r"\s+", " ", text).strip())
    return table


def check_ipopt_options(options: dict) -> dict:
    """The options with whole-number floats of integer options made ints; an OptionError for any other fault."""
    table = option_table()
    out = {}
    for key, value in options.items():
        if not isinstance(key, str) or not key:
            raise OptionError(f"Ipopt option names are strings; got {key!r}")
        if table and key not in table and "No such IPOPT option" in _accepted(((key, 0),)):  # (sb is undocumented)
            raise OptionError(
                f"unknown Ipopt option {key!r}{did_you_mean([key], list(table))}; "
                "Ipopt's options are listed in its documentation (the 'Ipopt options' page)"
            )
        kind, rng = table.get(key, ("", ""))
        where = f"Ipopt option {key}={value!r}"
        if kind == "integer":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise OptionError(f"{where}: {key} takes a whole number{f' ({rng})' if rng else ''}")
            if isinstance(value, float):
                if not (math.isfinite(value) and value.is_integer()):
                    raise OptionError(f"{where}: {key} takes a whole number{f' ({rng})' if rng else ''}")
                value = int(value)
            if not -(2**31) <= value < 2**31:  # Ipopt's integers are 32-bit: a larger one wraps around silently
                raise OptionError(f"{where}: {key} is beyond Ipopt's whole numbers (|value| < 2**31)")
        elif kind == "real":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
                raise OptionError(f"{where}: {key} takes a number{f' ({rng})' if rng else ''}")
            if not math.isfinite(value):  # (1e400 reads as inf)
                raise OptionError(f"{where}: {key} takes a finite number{f' ({rng})' if rng else ''}")
            value = float(value)
        elif kind == "string" and not isinstance(value, str):
            raise OptionError(f"{where}: {key} takes a word (a string){f': {rng}' if rng else ''}")
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise OptionError(f"{where}: an Ipopt option's value is a number or a word; got {type(value).__name__}")
        out[key] = value
    if out:
        _check_with_ipopt(out, table)
    return out


@functools.lru_cache(maxsize=256)
def _accepted(items: tuple) -> str:
    """'' if Ipopt accepts these options, else its complaint."""
    try:
        with _captured_stdout() as buf:
            _tiny({"print_level": 0, "sb": "yes", **dict(items)})
    except RuntimeError as exc:
        said = buf.getvalue().strip()
        return said or str(exc).strip()
    return ""


#: Options naming a linear solver or its library: Ipopt loads it only at the solve, where one it lacks stops the
#: solve with Invalid_Option and a broken one can crash the process (a segmentation fault).
_LOADED = ("linear_solver", "hsllib", "pardisolib", "limited_memory_aug_solver")

_PROBE = """
import sys, ast, casadi as ca
x = ca.MX.sym("x")
opts = {"print_level": 0, "sb": "yes", **dict(ast.literal_eval(sys.argv[1]))}
s = ca.nlpsol("probe", "ipopt", {"x": x, "f": (x - 1) ** 2}, {"ipopt": opts, "print_time": False,
              "error_on_fail": False})
s(x0=0)
print(s.stats()["return_status"])
"""


@functools.lru_cache(maxsize=32)
def _solver_usable(items: tuple) -> str:
    """'' if a one-variable problem solves with these options in a child process, else what went wrong."""
    import subprocess

    try:
        done = subprocess.run([sys.executable, "-c", _PROBE, repr(items)], capture_output=True, text=True,
                              timeout=120)  # fmt: skip
    except (OSError, subprocess.SubprocessError):  # pragma: no cover - no child process: leave it to the solve
        return ""
    if done.returncode < 0:
        return f"Ipopt crashed trying it (signal {-done.returncode})"
    status = done.stdout.strip().splitlines()[-1:] if done.returncode == 0 else []
    if status and status[0] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
        return ""
    return f"the solve stopped with {status[0]}" if status else ""


def _check_with_ipopt(options: dict, table: dict) -> None:
    """Ipopt's own check of the values (ranges, settings), one option at a time to name the culprit."""
    for key, value in options.items():
        said = _accepted(((key, value),))
        if not said and key in _LOADED:  # a library loaded at the solve: try it, in a process of its own
            libs = tuple(sorted((k, v) for k, v in options.items() if k in _LOADED))
            said = _solver_usable(libs)
            if said:
                raise OptionError(
                    f"Ipopt option {key}={value!r} passes Ipopt's option check but this Ipopt cannot solve with it "
                    f"({said}); an HSL or Pardiso solver needs its library (hsllib=..., pardisolib=...), or leave "
                    "linear_solver at its default (mumps)"
                )
            continue
        if said:
            lines = [line.strip() for line in said.splitlines() if line.strip()]
            first = next((line for line in lines if line.startswith("Setting:")), lines[-1])
            kind, rng = table.get(key, ("", ""))
            settings = re.findall(r"^\t(\S+) \(", said, re.M)
            hint = f"valid settings: {', '.join(settings)}" if settings else (f"valid range: {rng}" if rng else "")
            raise OptionError(f"Ipopt option {key}={value!r} is not valid; " + (hint or f"Ipopt says: {first}"))
