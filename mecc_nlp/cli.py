"""The ``mecc-nlp`` command.

    mecc-nlp design SCENARIO [--points N] [--feedback STATES] [--method auto|nlp|reduced|gradient]
                             [--atmosphere exponential|isa] [--q printed|psd] [--json]
                             [--grid K] [--check-decay ALPHA] [--check-damping ZETA] ...
    mecc-nlp check SCENARIO --gain GAIN [scenario and post-check options] [--json]
    mecc-nlp reproduce [--out DIR] [--method auto|nlp|reduced|gradient] [--no-figures] [--grid K]
    mecc-nlp convergence | sweep | response SCENARIO ...
    mecc-nlp scenarios

Every option: ``mecc-nlp COMMAND --help`` and docs/cli.md. Exit codes (:func:`exit_code`,
the README and docs/cli.md):

    0    design: a verified design; check: the gain passes; the studies: every design verified
    1    design: it failed its independent check or the envelope post-check (verification_failed,
         saddle, postcheck_failed); check: the gain fails; the studies: a design not verified
    2    bad input, or an output that cannot be written (``mecc-nlp: error: ...`` on stderr)
    3    design: no stabilizing gain found (not_stabilizing)
    4    design: the solver failed (iteration or time limit, infeasible, inaccurate, ...)
    130  interrupted (Ctrl-C)
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import json
import os
import re
import signal
import sys
import tempfile
import threading
import traceback
import warnings
from pathlib import Path

import numpy as np

from mecc_nlp.analysis.postcheck import Spec
from mecc_nlp.analysis.verify import build_result
from mecc_nlp.driver import available_methods, method_names
from mecc_nlp.driver import design as run_design
from mecc_nlp.errors import MeccError, MeccWarning, OptionError, ProblemError, did_you_mean
from mecc_nlp.model.points import PointSet, normalise_weights
from mecc_nlp.model.scenario import ScenarioImportError, available, build, load
from mecc_nlp.report.text import atomic_write, strict_json, table, text_report
from mecc_nlp.studies.baseline import nominal_lqr

#: Exit codes (README): a verified design; a design (or given gain) that failed its
#: independent check or the envelope post-check; bad input; no stabilizing gain
#: found; the solver failed (iteration or time limit, infeasible, inaccurate, ...).
EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_NOT_STABILIZING, EXIT_SOLVER = 0, 1, 2, 3, 4
EXIT_INTERRUPTED = 130

#: Statuses that mean the solution failed a check after the solver (exit 1): the first-order check,
#: the second-order check (a stationary point with negative curvature) or the envelope post-check.
_CHECK_FAILED = ("verification_failed", "saddle", "postcheck_failed")

EXAMPLES = {
    "design": "mecc-nlp design rpv_lateral --points 25 --feedback v,p,r --json > design.json",
    "check": "mecc-nlp check rpv_lateral --gain lqr --grid 201",
    "reproduce": "mecc-nlp reproduce --out reproduction",
    "convergence": "mecc-nlp convergence rpv_lateral --rules uniform,gauss --points 4,9,16,25 --out conv",
    "sweep": "mecc-nlp sweep rpv_lateral --states v,p,r,phi,delta_a --points 25 --jobs 2 --out sweep",
    "response": "mecc-nlp response rpv_lateral --gain lqr --gain design --at 400,25000 --at 290,36000 "
    "--step phi=0.1 --time 20 --out resp",
    "scenarios": "mecc-nlp scenarios",
}

_QUIET = False

#: The --grid flags' help (the default grid: analysis.postcheck.default_per_axis)
GRID_HELP = "post-check grid points per coordinate (default: 101 in 1-D and 2-D, fewer in 3-D, a Sobol set from 4-D)"

#: The real standard output while a --json command runs: what libraries print meanwhile (Ipopt's log with
#: --ipopt print_level=5, CasADi's notes) goes to standard error, so that stdout holds the one JSON document.
_STDOUT = None


def _out(text: str) -> None:
    """The command's result on standard output (the real one under --json)."""
    print(text, file=_STDOUT if _STDOUT is not None else sys.stdout)


def _note(message: str) -> None:
    """An informative line on standard error (warnings, files written), silenced by --quiet."""
    if not _QUIET:
        print(message, file=sys.stderr)


def _progress(args) -> bool:
    """Progress bars only on a terminal, and not with --json or --quiet."""
    return sys.stderr.isatty() and not getattr(args, "json", False) and not _QUIET


def exit_code(res) -> int:
    """The exit code of one result: 0 verified, 1 failed a check, 3 no stabilizing gain, 4 solver failure."""
    if res.success:
        return EXIT_OK
    if res.status == "not_stabilizing":
        return EXIT_NOT_STABILIZING
    if res.status in _CHECK_FAILED:
        return EXIT_FAILED
    return EXIT_SOLVER


def _parser() -> argparse.ArgumentParser:
    from mecc_nlp import __version__

    ap = argparse.ArgumentParser(
        prog="mecc-nlp",
        description="Minimum expected cost control: one constant gain for a family of plants.",
        epilog="exit codes: 0 verified design, 1 failed its check or the envelope post-check, 2 bad input, "
        "3 no stabilizing gain, 4 solver failure, 130 interrupted. 'mecc-nlp COMMAND --help' for each command.",
    )
    ap.add_argument("--version", action="version", version=f"mecc-nlp {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "-q", "--quiet", action="store_true", help="no warnings, progress bars or 'wrote' lines (errors still print)"
    )
    sub = ap.add_subparsers(dest="command", required=True)

    def add_parser(name: str, help: str) -> argparse.ArgumentParser:
        return sub.add_parser(
            name,
            help=help,
            description=help,
            parents=[common],
            epilog=f"example:\n  {EXAMPLES[name]}",
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    d = add_parser("design", help="design a gain for a scenario and report it")
    d.add_argument("scenario", help="a bundled scenario's short name (e.g. rpv_lateral) or a path to a .py file")
    d.add_argument(
        "--points", type=int, help="number of design points (the scenario's default rule; RPV: a perfect square)"
    )
    d.add_argument("--feedback", help="states fed back, comma separated (e.g. v,p,r); default all")
    _structure_args(d)
    _schedule_args(d)
    d.add_argument(
        "--method",
        choices=method_names(),
        default="auto",
        help="solver: auto (default: the full-space NLP, or reduced-space Newton for the plain problem past the "
        "crossover in plant size or after a direct NLP solve that did not converge; the report says which and why), "
        "or one of the registered methods: "
        + "; ".join(f"{name}: {m.summary}" for name, m in available_methods().items()),
    )
    d.add_argument("--atmosphere", choices=["exponential", "isa"], help="density model (RPV; default exponential)")
    d.add_argument(
        "--q", choices=["printed", "psd"], help="Q as printed or its nearest PSD matrix (RPV; default printed)"
    )
    d.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    _rule_args(d)
    _set_arg(d)
    d.add_argument(
        "--decay", type=float, metavar="ALPHA", help="constrain Re(eig) <= -ALPHA at every design point (NLP)"
    )
    d.add_argument(
        "--min-damping", type=float, metavar="ZETA", help="constrain damping >= ZETA at every design point (NLP)"
    )
    d.add_argument(
        "--max-sensitivity",
        type=float,
        metavar="GAMMA",
        help="constrain the input sensitivity's peak ||(I + L)^-1||_inf <= GAMMA (> 1) at every design point "
        "(NLP, continuous time; GAMMA = 2 guarantees -3.5/+6.0 dB and 29 deg at the plant input)",
    )
    d.add_argument(
        "--refine", action="store_true", help="add the worst envelope points and redesign until the spec holds"
    )
    d.add_argument("--max-rounds", type=int, default=5, help="refinement rounds at most (default 5)")
    d.add_argument(
        "--objective",
        choices=["mean", "max", "blend"],
        default="mean",
        help="the expected (mean) cost, the worst point's cost, or (1 - LAMBDA) mean + LAMBDA max (NLP)",
    )
    d.add_argument("--blend", type=float, metavar="LAMBDA", help="the weight of the worst point in --objective blend")
    d.add_argument("--starts", type=int, default=1, help="solve from K starts (the default one and K-1 perturbed)")
    d.add_argument(
        "--order",
        type=int,
        default=0,
        help="design a dynamic compensator of this order fed by the --feedback outputs (default 0: static gain)",
    )
    d.add_argument(
        "--ipopt",
        action="append",
        metavar="KEY=VALUE",
        help="an Ipopt option for the NLP's Ipopt calls, e.g. max_iter=50 or max_cpu_time=60; repeatable (its "
        "proximal rounds cap max_iter at 50, a constrained continuation sets its own mu_strategy, mu_init and "
        "max_iter; with --method auto it selects the NLP)",
    )
    _postcheck_args(d)

    c = add_parser("check", help="post-check a given gain over a scenario's envelope")
    c.add_argument("scenario", help="a bundled scenario's short name or a path to a .py file")
    c.add_argument(
        "--gain",
        required=True,
        help="'lqr' (the nominal LQR gain), comma-separated values in output order (rows separated by ';'), "
        "or a JSON file written by design --json; write --gain=-0.01,... when the first value is negative",
    )
    c.add_argument("--points", type=int, help="design points at which the cost is evaluated")
    c.add_argument("--feedback", help="the gain structure, states fed back (default all)")
    _schedule_args(c, given=True)
    c.add_argument("--atmosphere", choices=["exponential", "isa"], help="density model (RPV)")
    c.add_argument("--q", choices=["printed", "psd"], help="Q as printed or nearest PSD (RPV)")
    c.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    _set_arg(c)
    _postcheck_args(c)

    r = add_parser("reproduce", help="regenerate the paper's Tables 1-3 (RPV) with figures")
    r.add_argument("--out", default="reproduction", help="output folder (default ./reproduction)")
    r.add_argument("--method", choices=method_names(), default="auto")
    r.add_argument("--atmosphere", choices=["exponential", "isa"], help="density model (default exponential)")
    r.add_argument("--no-figures", action="store_true", help="tables only (no matplotlib needed)")
    r.add_argument("--grid", type=int, help=GRID_HELP)
    v = add_parser("convergence", help="design and envelope cost against N, per point rule")
    v.add_argument("scenario", help="a bundled scenario's short name or a path to a .py file")
    v.add_argument("--rules", default="uniform,gauss,sobol", help="comma-separated rules (default uniform,gauss,sobol)")
    v.add_argument("--points", default="4,9,16,25,36,49,64,81,100", help="comma-separated N (default 4,...,100)")
    v.add_argument("--feedback", help="the states fed back (default all)")
    v.add_argument("--atmosphere", choices=["exponential", "isa"], help="density model (RPV)")
    v.add_argument("--density", help="operating-point density (a scenario's name or module:function)")
    v.add_argument("--method", choices=method_names(), default="auto")
    v.add_argument("--out", help="also write convergence.md, .json and .png to this folder")
    v.add_argument("--no-figures", action="store_true", help="tables only")
    v.add_argument("--json", action="store_true", help="print the records as JSON")
    w = add_parser("sweep", help="design every combination of measured states, in parallel, resumable")
    w.add_argument("scenario", help="a bundled scenario's short name or a path to a .py file")
    w.add_argument("--states", default="", help="states to combine, comma separated (every non-empty subset)")
    w.add_argument("--structures", default="", help="more structures, ';' separated (e.g. 'p,r;v,p,phi')")
    w.add_argument("--points", type=int, help="design points per structure")
    w.add_argument("--rule", choices=["uniform", "gauss", "sobol"], help="point rule (default the scenario's)")
    w.add_argument("--atmosphere", choices=["exponential", "isa"], help="density model (RPV)")
    w.add_argument("--method", choices=method_names(), default="auto")
    w.add_argument("--jobs", type=int, help="worker processes (default: the cores; at most one per structure)")
    w.add_argument("--executor", choices=["process", "dask"], default="process", help="process pool or Dask cluster")
    w.add_argument("--scheduler", help="a Dask scheduler's address (default: a local cluster of --jobs workers)")
    w.add_argument("--out", default="sweep", help="results folder (default ./sweep); rerun to resume")
    w.add_argument("--json", action="store_true", help="print the records as JSON (no progress bar)")
    _set_arg(w)
    t = add_parser("response", help="closed-loop time responses at envelope points, for one or more gains")
    t.add_argument("scenario", help="a bundled scenario's short name or a path to a .py file")
    t.add_argument("--gain", action="append", required=True, help="'lqr', 'design', values or a JSON file; repeatable")
    t.add_argument("--at", action="append", required=True, help="an envelope point, e.g. 290,36000; repeatable")
    t.add_argument("--initial", help="initial state as name=value pairs, e.g. phi=0.1 (others zero)")
    t.add_argument("--step", help="a step command on an output the scenario lets you command, e.g. phi=0.1")
    t.add_argument(
        "--feedforward",
        choices=["none", "trim"],
        default="none",
        help="how --step enters: through the gain only (none, default) or about the plant's trim (trim)",
    )
    t.add_argument("--time", type=float, default=10.0, help="simulated time in s (default 10)")
    t.add_argument("--points", type=int, help="design points (for --gain design and the problem)")
    t.add_argument("--feedback", help="the gain structure (default all)")
    _schedule_args(t, given=True)
    t.add_argument("--atmosphere", choices=["exponential", "isa"], help="density model (RPV)")
    t.add_argument("--out", help="write response.png and response.json to this folder")
    _set_arg(t)
    add_parser("scenarios", help="list the bundled scenarios")
    return ap


def _set_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="a scenario option, e.g. model=WEC for compleib; repeatable",
    )


def _key_values(pairs: list[str] | None, flag: str, example: str, empty_ok: bool) -> dict[str, str]:
    """``["a=1", "b=x"]`` -> ``{"a": "1", "b": "x"}``, or an error naming the flag and an example."""
    out: dict[str, str] = {}
    for pair in pairs or []:
        key, eq, value = (part.strip() for part in pair.partition("="))
        if not eq or not key or not (value or empty_ok):
            raise OptionError(f"{flag} takes KEY=VALUE (e.g. {example}); got {pair!r}")
        if key in out:  # not the last one silently over the first
            raise OptionError(f"{flag} gives {key} twice ({key}={out[key]} and {key}={value}); give it once")
        out[key] = value
    return out


#: Scenario options that a flag of some command also sets: ``--set KEY=VALUE`` is typed and checked
#: like that flag (``--set points=9`` is the number 9, as ``--points 9``).
_MIRRORED = {
    "points": (int, None, "a whole number"),
    "rule": (str, ("uniform", "gauss", "sobol"), None),
    "atmosphere": (str, ("exponential", "isa"), None),
    "q": (str, ("printed", "psd"), None),
}


def _scenario_sets(args) -> dict:
    """``--set model=AC15`` -> ``{"model": "AC15"}``: values stay strings (the scenario parses them) except
    those of options a flag also sets, typed like the flag (:data:`_MIRRORED`)."""
    sets = _key_values(getattr(args, "set", None), "--set", "model=AC15", empty_ok=True)
    out = {}
    for key, value in sets.items():
        key = key.replace("-", "_")
        if key in _MIRRORED:
            kind, choices, words = _MIRRORED[key]
            try:
                value = kind(value)
            except ValueError:
                raise OptionError(
                    f"--set {key}={value}: {key} takes {words} (as --{key.replace('_', '-')} does); got {value!r}"
                ) from None
            if choices and value not in choices:
                raise OptionError(
                    f"--set {key}={value}: {key} must be one of {', '.join(choices)}"
                    f"{did_you_mean([value], choices)} (as --{key} takes)"
                )
        out[key] = value
    return out


def _rule_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rule",
        choices=["uniform", "gauss", "sobol", "file"],
        help="design points: the paper's uniform grid (default), Gauss-Legendre, Sobol, or --points-file",
    )
    p.add_argument(
        "--points-file",
        help="CSV of design points in envelope coordinates, optional last column a relative weight (# comments)",
    )
    p.add_argument("--density", help="operating-point density over the envelope: a scenario's name or module:function")


def _points_from_file(problem, path: str, density_given: bool):
    """The design points of a CSV file: one row a point, one column per envelope coordinate, an optional last
    column its relative weight. Without a weight column the envelope's density (the scenario's, or --density)
    weighs the points, as it weighs the envelope cost; a weight column and --density together are refused."""
    env = problem.envelope
    if env is None:
        raise ProblemError("--points-file needs a scenario with an envelope (its coordinates name the columns)")
    d = len(env.names)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an empty file is an error, not a warning
            data = np.loadtxt(path, delimiter=",", comments="#", dtype=float, ndmin=2, encoding="utf-8-sig")
    except UserWarning:  # numpy: "input contained no data"
        data = np.empty((0, d))
    except (OSError, ValueError) as exc:
        raise ProblemError(
            f"points file {path!r} could not be read as comma-separated numbers: {_csv_fault(exc)}"
        ) from None
    if data.size == 0:
        raise ProblemError(f"points file {path!r} holds no points; give one row per point ({', '.join(env.names)})")
    if data.shape[1] not in (d, d + 1):
        raise ProblemError(
            f"points file {path!r} must have {d} columns ({', '.join(env.names)}) or {d + 1} (with a weight); "
            f"got {data.shape[1]} (in {data.shape[0]} row(s), one row per point)"
        )
    if not np.isfinite(data[:, :d]).all():
        row = int(np.flatnonzero(~np.isfinite(data[:, :d]).all(axis=1))[0])
        raise ProblemError(f"points file {path!r}: design point {row} has a non-finite coordinate")
    coords = data[:, :d]
    if data.shape[1] == d + 1:  # relative weights, normalised to sum to one
        if density_given:
            raise OptionError(
                f"points file {path!r} has a weight column and --density weighs the points too; "
                "drop one (the file's weights, or --density)"
            )
        raw, source = data[:, d], "the file's weight column"
    elif env.density is not None:
        try:
            raw = env.densities(coords)
        except MeccError as exc:
            raise ProblemError(f"points file {path!r}: {exc}") from None
        if raw.shape != (coords.shape[0],):
            raise ProblemError(f"the density gave {raw.size} values for the {coords.shape[0]} points of {path!r}")
        source = "the density"
    else:
        raw, source = np.ones(coords.shape[0]), "equal (uniform density)"
    bad = np.flatnonzero(~np.isfinite(raw) | (raw < 0))
    if bad.size:
        raise ProblemError(
            f"points file {path!r}: the weight of point {bad[0]} is {raw[bad[0]]:g}; weights must be finite and >= 0 "
            f"(weights: {source})"
        )
    if not raw.max(initial=0.0) > 0:
        raise ProblemError(
            f"points file {path!r}: the weights sum to zero; give at least one positive weight (weights: {source})"
        )
    try:
        w = env.parameters(coords)
    except MeccError as exc:
        raise ProblemError(f"points file {path!r}: {exc}") from None
    pts = PointSet(
        w,
        normalise_weights(raw, f"points file {path!r}: the weights"),
        coords,
        env.names,
        env.units,
        rule=f"file {path}",
    )
    return problem._replace(points=pts, info={**problem.info, "rule": "file", "weights": source})


def _csv_fault(exc: Exception) -> str:
    """What is wrong with a points file numpy could not read, in the file's terms (not numpy's advice)."""
    if isinstance(exc, UnicodeDecodeError):
        return "it is not a text file (UTF-8); give one row per point, the columns separated by commas"
    if isinstance(exc, OSError):
        return exc.strerror or str(exc)
    text = str(exc)
    changed = re.search(r"number of columns changed from (\d+) to (\d+) at row (\d+)", text)
    if changed:
        a, b, row = changed.groups()
        return f"data row {row} has {b} column(s) where the rows before it have {a}; give every row the same columns"
    bad = re.search(r"could not convert string '(.*)' to float\d* at row (\d+), column (\d+)", text, re.S)
    if not bad:
        return text
    token, row, col = bad.group(1), int(bad.group(2)) + 1, bad.group(3)
    where = f"'{token}' in data row {row}, column {col}"
    for seps, name in ((("\t", "\\t"), "tabs"), ((";",), "semicolons"), ((" ",), "spaces")):
        if any(sep in token.strip() for sep in seps):
            return f"{where} is not a number: the columns are separated by {name}; separate them by commas"
    if token.strip() == "":
        return f"an empty value in data row {row}, column {col} (a trailing or doubled comma?)"
    return f"{text} (start a header line with #)"


def _check_density(text: str | None) -> None:
    """``--density module:function`` names an importable callable (a name without ':' is the scenario's)."""
    if text is None or ":" not in text:
        return
    mod, _, fn = (part.strip() for part in text.partition(":"))
    if not mod or not fn or not all(x.isidentifier() for x in mod.split(".")) or not fn.isidentifier():
        raise OptionError(
            f"--density {text!r} is neither a density's name nor module:function (e.g. mypackage.flight:density, "
            "a function of the M x d envelope coordinates giving M values)"
        )
    try:
        f = getattr(importlib.import_module(mod), fn)
    except Exception as exc:  # an import failure of any kind is the user's input
        raise OptionError(f"--density {text!r} could not be loaded: {type(exc).__name__}: {exc}") from None
    if not callable(f):
        raise OptionError(f"--density {text!r} is not a function (it is a {type(f).__name__})")


def _check_envelope_density(problem, given: str | None) -> None:
    """The envelope's density, evaluated at the design points, must give one finite value >= 0 per point."""
    env = problem.envelope
    if env is None or env.density is None:
        return
    coords = problem.points.coords
    what = f"the density {given!r}" if given else "the scenario's density"
    try:
        with np.errstate(all="ignore"):
            v = env.densities(coords)
    except MeccError as exc:
        raise ProblemError(f"{what} failed on the envelope's points: {exc}") from None
    if v.shape != (coords.shape[0],) or not np.isfinite(v).all() or (v < 0).any():
        raise ProblemError(
            f"{what} must give one finite value >= 0 per point of the envelope (M x {coords.shape[1]} coordinates "
            f"in, M values out); got {v.size} value(s) for {coords.shape[0]} points"
            + ("" if v.shape != (coords.shape[0],) else f", e.g. {v[~np.isfinite(v) | (v < 0)][:1].tolist()}")
        )


def _postcheck_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grid", type=int, help=GRID_HELP)
    p.add_argument("--check-decay", type=float, metavar="ALPHA", help="post-check: require Re(eig) <= -ALPHA")
    p.add_argument("--check-damping", type=float, metavar="ZETA", help="post-check: require damping >= ZETA")
    p.add_argument(
        "--check-margins",
        metavar="REQS",
        help="post-check: stability margins at the plant input on the grid, comma separated: 6dB (gain margin "
        "+-6 dB), 45deg (phase margin), delay=0.05s, disk=0.5 (balanced disk margin, all inputs at once), "
        "sensitivity=2 (peak input sensitivity); e.g. 6dB,45deg (MIL-F-9490D). Continuous time",
    )
    p.add_argument(
        "--margin-map",
        metavar="PNG",
        help="also draw the margins over a 2-D envelope (lower and upper gain, phase, input sensitivity) to this "
        "PNG file (needs matplotlib)",
    )
    p.add_argument(
        "--certify",
        action="store_true",
        help="also prove the closed loop stable (and the --check-decay/--decay rate) on the whole continuous "
        "envelope, not only the grid (analysis.certificate; continuous time); not certified: exit 1",
    )
    p.add_argument(
        "--certify-budget", type=int, metavar="CELLS", help="--certify: cells examined at most (default 20000)"
    )


def _certify_early(args, problem) -> None:
    """Refuse --certify's bad input before any design: a budget not a positive whole number, the budget
    without --certify, a problem the certificate cannot take (no envelope, discrete time)."""
    from mecc_nlp.analysis.certificate import certifiable

    if args.certify_budget is not None and not args.certify:
        raise OptionError("--certify-budget goes with --certify; add --certify")
    if args.certify:
        if args.certify_budget is not None and args.certify_budget < 1:
            raise OptionError(f"--certify-budget must be a whole number of cells >= 1; got {args.certify_budget}")
        certifiable(problem)


def _certificate(args, res):
    """The envelope certificate of a result's gain (--certify; the gain judged when none stabilizes the
    design points, which the certificate then shows unstable somewhere), or None: without --certify."""
    if not args.certify or res.judged_gain is None:
        return None
    from mecc_nlp.analysis.certificate import DEFAULT_BUDGET, certify

    decay = res.postcheck.spec.min_decay if res.postcheck is not None else None
    budget = DEFAULT_BUDGET if args.certify_budget is None else args.certify_budget
    return certify(res.problem, res.judged_gain, decay=decay, budget=budget)


def _schedule_args(p, given: bool = False) -> None:
    what = "the gain given is scheduled " if given else "schedule the gain "
    p.add_argument(
        "--schedule",
        metavar="VARS",
        help=f"{what}on these variables, comma separated: the envelope's coordinates (RPV: airspeed, altitude) or "
        "the scenario's computed ones (RPV: dynamic_pressure); C(sigma) = sum_j phi_j(sigma) C_j",
    )
    p.add_argument(
        "--degree",
        type=int,
        help="the schedule's polynomial degree (default 1: affine; 0: constant); only with --schedule",
    )


def _schedule(args, problem, module):
    """The --schedule of the command line (None without one); ``module`` the scenario's, for its
    computed scheduling variables."""
    if getattr(args, "schedule", None) is None:
        _no_degree_alone(args)
        return None
    from mecc_nlp.forms.schedule import Schedule

    funcs = getattr(module, "schedule_functions", None)
    functions = funcs(problem.info.get("atmosphere", "exponential")) if callable(funcs) else None
    schedule = Schedule(args.schedule, degree=1 if args.degree is None else args.degree, functions=functions)
    ranges = _recorded_ranges(args, schedule)
    if ranges is not None:  # the gain file's coefficients mean C(sigma) over the ranges of their design
        schedule = Schedule(schedule.variables, schedule.degree, functions, ranges=ranges)
    return schedule


def _recorded_ranges(args, schedule):
    """check and response: the scheduling variables' ranges that the --gain files of this schedule were designed
    with (None without one); files of this schedule with other ranges are refused."""
    from mecc_nlp.forms.schedule import Schedule

    if getattr(args, "command", None) not in ("check", "response"):
        return None
    gains = args.gain if isinstance(args.gain, list) else [args.gain]
    found: dict = {}
    for text in gains:
        if not (isinstance(text, str) and text.endswith(".json") and _is_file(text)):
            continue
        try:
            sch = json.loads(Path(text).read_text(encoding="utf-8-sig")).get("schedule")
        except (ValueError, OSError, UnicodeDecodeError, AttributeError):
            continue  # said when the file is read as a gain
        if not isinstance(sch, dict) or sch.get("schedule") != schedule.describe():
            continue  # another schedule: the file's check says so
        if sch.get("variables") != list(schedule.variables) or "ranges" not in sch:
            continue
        try:
            checked = Schedule(schedule.variables, schedule.degree, ranges=sch["ranges"])
        except MeccError as exc:
            raise ProblemError(f"gain file {text!r}: its schedule's ranges are not valid ({exc})") from None
        found[text] = [list(r) for r in checked.ranges]
    if len({json.dumps(r) for r in found.values()}) > 1:
        raise ProblemError(
            "the scheduled gain files "
            + ", ".join(f"{t!r} (ranges {r})" for t, r in found.items())
            + " scale the scheduling variables over different ranges; give them one at a time"
        )
    return next(iter(found.values()), None)


def _no_scheduled_lqr(args) -> None:
    """--gain lqr is a constant gain: with --schedule it would be read as a schedule's coefficients."""
    if getattr(args, "schedule", None) is not None:
        raise OptionError(
            "--gain lqr is the nominal LQR gain, a constant one, not a schedule's coefficients: give it without "
            "--schedule (or a gain file written by design --schedule)"
        )


def _no_degree_alone(args) -> None:
    """--degree without --schedule would be ignored: refused."""
    if getattr(args, "degree", None) is not None and getattr(args, "schedule", None) is None:
        raise OptionError(
            f"--degree {args.degree} is the degree of a scheduled gain and needs --schedule VARS "
            "(e.g. --schedule airspeed,altitude); without --schedule the gain is constant"
        )


def _structure_args(p) -> None:
    p.add_argument(
        "--tie",
        action="append",
        metavar="A=B",
        help="tie two free gain entries: A=B (equal) or A=R*B (C[A] = R C[B]); an entry is an output name (one "
        "input) or INPUT:OUTPUT; repeatable",
    )
    p.add_argument(
        "--fix",
        action="append",
        metavar="A=VALUE",
        help="fix a free gain entry to a value (A as for --tie); repeatable",
    )


def _entry_arg(text: str, problem, flag: str) -> tuple[str, str]:
    """An ``OUTPUT`` or ``INPUT:OUTPUT`` entry of a --tie or --fix value, as names."""
    text = text.strip()
    if ":" in text:
        a, b = (t.strip() for t in text.split(":", 1))
    elif problem.n_inputs == 1:
        a, b = problem.input_names[0], text
    else:
        raise OptionError(
            f"{flag}: entry {text!r} names an output only, but the plant has {problem.n_inputs} inputs "
            f"({', '.join(problem.input_names)}): write INPUT:OUTPUT"
        )
    for v, names, kind in ((a, problem.input_names, "input"), (b, problem.output_names, "output")):
        if v not in names:
            raise OptionError(f"{flag}: there is no {kind} named {v!r}; the {kind}s are {', '.join(names)}")
    return a, b


def _structure(args, problem):
    """The problem with the --tie and --fix entries of the command line."""
    ties, fixed = [], []
    for text in getattr(args, "tie", None) or []:
        left, sep, right = text.partition("=")
        if not sep or not left.strip() or not right.strip():
            raise OptionError(f"--tie {text!r}: write A=B or A=R*B (e.g. p=r or p=0.5*r)")
        ratio = None
        if "*" not in right and right.strip()[:1] in ("-", "+"):
            raise OptionError(
                f"--tie {text!r}: a signed entry needs its ratio written out: A=-1*B for C[A] = -C[B] (A=R*B)"
            )
        if "*" in right:
            r, _, right = right.partition("*")
            try:
                ratio = float(r)
            except ValueError:
                raise OptionError(f"--tie {text!r}: the ratio {r.strip()!r} is not a number (write A=R*B)") from None
        a, b = _entry_arg(left, problem, "--tie"), _entry_arg(right, problem, "--tie")
        ties.append((a, b) if ratio is None else (a, b, ratio))
    for text in getattr(args, "fix", None) or []:
        left, sep, right = text.partition("=")
        try:
            value = float(right)
        except ValueError:
            raise OptionError(f"--fix {text!r}: write A=VALUE with a number (e.g. phi=0.3)") from None
        if not sep or not left.strip():
            raise OptionError(f"--fix {text!r}: write A=VALUE (e.g. phi=0.3)")
        fixed.append((_entry_arg(left, problem, "--fix"), value))
    if not ties and not fixed:
        return problem
    return problem.derive(ties=ties or None, fixed=fixed or None)


#: --check-margins items: a pattern of one item -> the Spec field it sets.
_MARGIN_ITEMS = (
    (re.compile(r"^([0-9.eE+-]+)\s*db$", re.I), "gain_margin_db"),
    (re.compile(r"^([0-9.eE+-]+)\s*(?:deg|degrees?)$", re.I), "phase_margin_deg"),
    (re.compile(r"^delay\s*=\s*([0-9.eE+-]+)\s*s?$", re.I), "delay_margin"),
    (re.compile(r"^disk\s*=\s*([0-9.eE+-]+)$", re.I), "disk_margin"),
    (re.compile(r"^sensitivity\s*=\s*([0-9.eE+-]+)$", re.I), "max_sensitivity"),
)


def parse_margins(text: str) -> dict:
    """``"6dB,45deg"`` -> ``{"gain_margin_db": 6.0, "phase_margin_deg": 45.0}`` (the Spec fields), or an
    OptionError naming the item that is not understood."""
    out: dict = {}
    items = [t.strip() for t in str(text).split(",")]
    if not any(items):
        raise OptionError("--check-margins names no requirement; give e.g. 6dB,45deg")
    for item in items:
        hits = [(p.match(item), field) for p, field in _MARGIN_ITEMS]
        found = [(h, field) for h, field in hits if h]
        value = None
        if found:
            try:
                value = float(found[0][0].group(1))
            except ValueError:
                pass
        if value is None:
            raise OptionError(
                f"--check-margins item {item!r} is not understood; give items such as 6dB, 45deg, delay=0.05s, "
                "disk=0.5, sensitivity=2 (comma separated)"
            )
        name = found[0][1]
        if name in out:
            raise OptionError(f"--check-margins gives the {name.replace('_', ' ')} twice ({text!r}); give it once")
        out[name] = value
    return out


def _spec(args) -> Spec | None:
    """The post-check's Spec: the --check-* requirements, and what the design imposes at its points
    (--decay, --min-damping, --max-sensitivity), verified on the grid too."""
    margins = {} if getattr(args, "check_margins", None) is None else parse_margins(args.check_margins)
    decay = args.check_decay if args.check_decay is not None else getattr(args, "decay", None)
    damping = args.check_damping if args.check_damping is not None else getattr(args, "min_damping", None)
    sens = getattr(args, "max_sensitivity", None)
    imposed = {}
    if sens is not None and "max_sensitivity" not in margins and np.isfinite(sens) and sens > 1:
        imposed["max_sensitivity"] = float(sens)  # a bad value is refused by the design's constraints
    if decay is None and damping is None and not margins and not imposed:
        return None
    if not margins:
        return Spec(min_decay=decay, min_damping=damping, **imposed)
    try:
        return Spec(min_decay=decay, min_damping=damping, **margins, **imposed)
    except OptionError as exc:
        raise OptionError(f"--check-margins {args.check_margins!r}: {exc}") from None


def _problem(args, module=None):
    _no_degree_alone(args)
    module = load(args.scenario) if module is None else module
    names = ("points", "feedback", "atmosphere", "q", "rule", "density")
    options = {k: getattr(args, k) for k in names if getattr(args, k, None) is not None}
    for key, value in _scenario_sets(args).items():
        if key in options:
            raise OptionError(f"--set {key}=... repeats the option --{key.replace('_', '-')}; give it once")
        options[key] = value
    points_file = getattr(args, "points_file", None)
    if (options.get("rule") == "file") != (points_file is not None):
        raise ProblemError("--rule file and --points-file PATH go together")
    if points_file is not None:
        options.pop("rule")
    _check_density(options.get("density"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeccWarning)
        problem = build(module, **options)
        if points_file is not None:
            problem = _points_from_file(problem, points_file, "density" in options)
        problem = _structure(args, problem)
        if getattr(args, "command", None) in ("check", "response") and getattr(args, "schedule", None) is not None:
            from mecc_nlp.forms.schedule import scheduled_problem  # the given gain is C(sigma)'s coefficients

            schedule = _schedule(args, problem, module)
            args.given_schedule = (problem, schedule)  # for the report of the gain as C(sigma)
            problem = scheduled_problem(problem, schedule)
    _check_envelope_density(problem, options.get("density"))
    return problem, [str(w.message) for w in caught if issubclass(w.category, MeccWarning)]


def _margin_map_path(args) -> Path | None:
    """--margin-map's file, checked before any work: a .png in a folder that can be written, matplotlib there."""
    text = getattr(args, "margin_map", None)
    if text is None:
        return None
    path = Path(text)
    if path.suffix.lower() != ".png" or path.is_dir():
        raise OptionError(f"--margin-map {text!r} must name a .png file (e.g. margins.png)")
    _out_dir(path.parent if str(path.parent) else ".", "--margin-map's folder")
    from mecc_nlp.report.plots import new_figure

    new_figure(1, 1)  # PlotError (exit 2) now, not after the design, when matplotlib is missing
    return path


def _draw_margin_map(res, path: Path | None, notes: list[str]) -> None:
    if path is None:
        return
    if res.postcheck is None or res.judged_gain is None:
        notes.append(f"no margin map written to {str(path)!r}: the result has no gain to map")
        return
    if res.postcheck.unstable_fraction >= 1:
        notes.append(f"no margin map written to {str(path)!r}: the gain is unstable on the whole envelope")
        return
    from mecc_nlp.report.plots import margin_maps

    try:
        margin_maps(res, path)
    except MeccError as exc:  # a discrete plant, an envelope not 2-D: said, and the result still reported
        notes.append(f"no margin map written to {str(path)!r}: {exc}")
        return
    _note(f"margin map written to {path}")


def _emit(res, notes: list[str], as_json: bool, cert=None) -> int:
    comp = res.compensator
    if as_json:
        out = res.to_dict()
        out["warnings"] = notes
        if cert is not None:
            out["certificate"] = cert.to_dict()
        _out(strict_json(out, indent=2))
    else:
        for n in notes:
            _note(f"warning: {n}")
        print(text_report(res))
        if cert is not None:
            print(f"\nEnvelope certificate: {cert.describe()}")
        if comp is not None:
            print(f"\nCompensator of order {comp.order}: xc' = Ac xc + Bc y, u = -(Dc y + Cc xc) "
                  "(the gain above is [[Dc, Cc], [-Bc, -Ac]])")  # fmt: skip
            for k in ("Ac", "Bc", "Cc", "Dc"):
                print(f"  {k} = {np.array2string(getattr(comp, k), precision=6, suppress_small=True)}")
    code = exit_code(res)
    return EXIT_FAILED if code == EXIT_OK and cert is not None and not cert.certified else code


def _out_folder_name(path, flag: str = "--out") -> Path:
    """An output folder's name, refused if it names no folder ('', '-') or an existing file; nothing is made."""
    if str(path).strip() in ("", "-"):
        raise OptionError(
            f"{flag} {str(path)!r} names no folder ({flag} writes files into a folder; standard output is --json's)"
        )
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OptionError(
            f"{flag} {str(path)!r} is a file, not a folder; give a folder to write into (made if missing)"
        )
    return p


def _out_dir(path, flag: str = "--out") -> Path:
    """The folder to write into, made and tried before anything is computed."""
    p = _out_folder_name(path, flag)
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=p, prefix=".mecc-nlp-write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OptionError(
            f"{flag} {str(path)!r} cannot be written to ({exc.strerror or exc}); give a folder you can write to"
        ) from None
    return p


def _design(args) -> int:
    from mecc_nlp.forms.h2 import ForcedGain

    module = load(args.scenario)  # once: a file scenario is executed on every load
    map_path = _margin_map_path(args)
    try:
        problem, notes = _problem(args, module)
    except ForcedGain as exc:  # nothing to design: the one gain of finite norm is the answer (or none is)
        if exc.problem is None:
            raise
        res = build_result(
            exc.problem,
            exc.gain,
            status="optimal" if exc.stable else "not_stabilizing",
            message=str(exc),
            method="forced",
            nit=0,
            check_optimality=False,
            grid=args.grid,
            spec=_spec(args),
        )
        return _emit(res, [], args.json, _certificate(args, res))
    _certify_early(args, problem)
    options = {"grid": args.grid, "spec": _spec(args)}
    if args.starts != 1:
        options["starts"] = args.starts
    if args.ipopt:
        options["ipopt"] = _ipopt_options(args.ipopt)
        if args.method == "auto":  # the flag names its method (documented in --help)
            args.method = "nlp"
    if args.objective != "mean" or args.blend is not None:
        options.update(objective=args.objective, blend=args.blend)
    if args.decay is not None or args.min_damping is not None:
        options.update(decay=args.decay, min_damping=args.min_damping)
        if options["spec"] is None:  # verify on the dense grid what was imposed at the points
            options["spec"] = Spec(min_decay=args.decay, min_damping=args.min_damping)
    if args.max_sensitivity is not None:  # verified at the design points (Result.checks["sensitivity"]) and on
        options["max_sensitivity"] = args.max_sensitivity  # the post-check's grid (the spec, _spec)
    if args.schedule is not None:
        from mecc_nlp.forms.schedule import design_scheduled

        for flag, given in (("--order", args.order), ("--refine", args.refine), ("--starts", args.starts != 1)):
            if given:
                raise OptionError(f"--schedule and {flag} do not go together yet; design the schedule alone")
        res = design_scheduled(problem, _schedule(args, problem, module), method=args.method, options=options)
    elif args.order:
        from mecc_nlp.forms.compensator import design_compensator

        if args.refine:
            raise OptionError("--refine and --order do not go together yet; refine the static design first")
        res = design_compensator(problem, args.order, method=args.method, options=options)
    elif args.refine:
        from mecc_nlp.studies.refine import refine

        res = refine(problem, method=args.method, options=options, max_rounds=args.max_rounds, progress=_progress(args))
    else:
        res = run_design(problem, method=args.method, options=options)
    _draw_margin_map(res, map_path, notes)
    return _emit(res, notes, args.json, _certificate(args, res))


def _ipopt_options(pairs: list[str]) -> dict:
    """``["max_iter=50", "mu_strategy=monotone"]`` -> ``{"max_iter": 50, "mu_strategy": "monotone"}``."""
    out: dict = {}
    for key, text in _key_values(pairs, "--ipopt", "max_iter=50", empty_ok=False).items():
        for kind in (int, float):
            try:
                out[key] = kind(text)
                break
            except ValueError:
                pass
        else:
            out[key] = text
    return out


def _is_dir(text: str) -> bool:
    try:
        return Path(text).is_dir()
    except (OSError, ValueError):
        return False


def _is_file(text: str) -> bool:
    try:
        return Path(text).is_file()
    except (OSError, ValueError):  # a name too long, a NUL byte: not a file name
        return False


def _gain_rows(values, where: str) -> list:
    """A gain's rows as lists of numbers, all of one length (a flat list is one row)."""
    if isinstance(values, (int, float)) and not isinstance(values, bool):
        values = [values]
    if not isinstance(values, list) or not values:
        raise ProblemError(f"{where} is not a matrix of numbers (a list of rows)")
    rows = values if isinstance(values[0], list) else [values]
    lengths = [len(r) if isinstance(r, list) else -1 for r in rows]
    if -1 in lengths or len(set(lengths)) > 1:
        raise ProblemError(
            f"{where} has rows of different lengths ({', '.join(map(str, lengths))}); give the same number "
            "of values in every row"
        )
    bad = [v for r in rows for v in r if isinstance(v, bool) or not isinstance(v, (int, float))]
    if bad:
        raise ProblemError(f"{where} holds {bad[0]!r}, not a number")
    return rows


#: What a gain file records of the problem it was designed for, and the words for a mismatch.
_GAIN_FILE_KEYS = {
    "scenario": "scenario",
    "dt": "sample time dt (None: continuous time)",
    "states": "states",
    "inputs": "inputs",
    "outputs": "outputs",
}


def _gain_file_matches(text: str, data: dict, problem, notes: list[str] | None) -> None:
    """A gain file written by design --json must have been designed for this problem: the same scenario, sample
    time, states, inputs and outputs (an error otherwise); another feedback structure is a stated warning."""
    recorded = data.get("problem")
    if not isinstance(recorded, dict):
        return
    here = problem.describe()
    order = recorded.get("compensator_order")
    for key, words in _GAIN_FILE_KEYS.items():
        if key in recorded and recorded[key] != here.get(key):
            if isinstance(order, int) and order > 0:
                todo = (
                    f"it is a dynamic compensator's gain (order {order}, designed with --order), which check "
                    "and response do not take; check its static design instead"
                )
            elif key == "dt":
                todo = (
                    "give the same sample time ("
                    + (f"--set dt={recorded[key]}" if recorded[key] is not None else "no --set dt: continuous time")
                    + ") or another gain"
                )
            elif key == "scenario":
                todo = f"check it on scenario {recorded[key]!r}, or give another gain"
            elif recorded.get("schedule") != here.get("schedule"):
                todo = (
                    f"it is a scheduled gain ({recorded['schedule']}): give the same --schedule and --degree"
                    if recorded.get("schedule")
                    else "it is a constant gain: check it without --schedule"
                )
            else:
                todo = "give the same scenario options (e.g. --set model=...) or another gain"
            raise ProblemError(
                f"gain file {text!r} was designed for {words} {recorded[key]!r}, but this problem has "
                f"{here.get(key)!r}; {todo}"
            )
    for key in ("name", "model", "atmosphere", "q", "density"):  # another plant or weighting: said
        if key in recorded and key in here and recorded[key] != here[key] and notes is not None:
            notes.append(
                f"gain file {text!r} was designed with {key} {recorded[key]!r}; it is checked here with {here[key]!r}"
            )
    if "mask" in recorded and recorded["mask"] != here["mask"] and notes is not None:
        notes.append(
            f"gain file {text!r} was designed for the feedback {recorded.get('feedback', recorded['mask'])!r}; "
            f"it is checked here on the structure {here.get('feedback', here['mask'])!r}"
        )


def _parse_gain(text: str, problem, notes: list[str] | None = None) -> np.ndarray:
    path = Path(text)
    if text.endswith(".json") or _is_file(text):
        if not _is_file(text):
            is_dir = _is_dir(text)
            raise ProblemError(f"gain file {text!r} " + ("is a folder, not a file" if is_dir else "does not exist"))
        try:
            data = json.loads(path.read_text(encoding="utf-8-sig"))
            values = data["gain"] if isinstance(data, dict) else data
        except (ValueError, KeyError, OSError, UnicodeDecodeError) as exc:
            raise ProblemError(f"gain file {text!r} holds no 'gain' matrix ({exc})") from None
        if values is None:
            why = f" (its design found none: status {data.get('status')!r})" if isinstance(data, dict) else ""
            raise ProblemError(f"gain file {text!r} holds no gain{why}")
        if isinstance(data, dict):
            _gain_file_matches(text, data, problem, notes)
        values = _gain_rows(values, f"the gain in {text!r}")
    else:
        try:
            values = [[float(v) for v in row.split(",")] for row in text.split(";")]
        except ValueError:
            shown = text if len(text) <= 60 else text[:57] + "..."
            raise ProblemError(
                f"--gain {shown!r} is not 'lqr', a file, or numbers separated by ',' (rows by ';')"
            ) from None
        values = _gain_rows(values, "--gain")
    if not np.isfinite(values).all():
        raise ProblemError(
            f"--gain {'file ' + repr(text) + ' ' if _is_file(text) else ''}holds a value that is not a finite number"
        )
    return problem.check_gain(values, "gain")


def _check(args) -> int:
    map_path = _margin_map_path(args)
    problem, notes = _problem(args)
    _certify_early(args, problem)
    post = {"grid": args.grid, "spec": _spec(args)}
    if args.gain.strip().lower() == "lqr":
        _no_scheduled_lqr(args)
        res = nominal_lqr(problem, **post)
    else:
        C = _parse_gain(args.gain, problem, notes)
        res = build_result(
            problem,
            C,
            status="stabilizing",
            message="given gain",
            method="given",
            nit=0,
            check_optimality=False,
            **post,
        )
    given = getattr(args, "given_schedule", None)
    if given is not None and res.gain is not None:  # reported as C(sigma): its table per basis function, ranges
        from mecc_nlp.forms.schedule import scheduled_gain

        res = dataclasses.replace(res, schedule=scheduled_gain(given[0], problem, res.gain, given[1]))
    _draw_margin_map(res, map_path, notes)
    cert = _certificate(args, res)
    _emit(res, notes, args.json, cert)
    passed = res.success and (cert is None or cert.certified)
    return EXIT_OK if passed else EXIT_FAILED  # a given gain passes its check (and --certify's) or fails it


def _convergence(args) -> int:
    from mecc_nlp.studies import convergence

    module = load(args.scenario)
    out_dir = None if args.out is None else _out_dir(args.out)
    _check_density(args.density)
    try:
        Ns = list(dict.fromkeys(int(x) for x in args.points.split(",")))  # a repeat is designed once
    except ValueError:
        raise ProblemError(f"--points must be comma-separated whole numbers; got {args.points!r}") from None
    if min(Ns) < 1:
        raise ProblemError(f"--points must be positive whole numbers; got {min(Ns)} in {args.points!r}")
    rules = list(dict.fromkeys(r.strip() for r in args.rules.split(",") if r.strip()))
    if not rules:
        raise ProblemError(f"--rules names no rule ({args.rules!r}); give some of: uniform, gauss, sobol")
    unknown = [r for r in rules if r not in ("uniform", "gauss", "sobol")]
    if unknown:
        raise ProblemError(
            f"unknown rule(s) {', '.join(unknown)}{did_you_mean(unknown, ['uniform', 'gauss', 'sobol'])}; "
            "choose from: uniform, gauss, sobol"
        )
    scen = {k: getattr(args, k) for k in ("feedback", "atmosphere", "density") if getattr(args, k) is not None}
    with warnings.catch_warnings():  # the options other than the rule and N: a bad one is an error, not a skip
        warnings.simplefilter("ignore", MeccWarning)
        build(module, **scen)
    rows = convergence.study(module, rules, Ns, method=args.method, progress=_progress(args), **scen)
    if rows and all("skipped" in r for r in rows):  # nothing designed: no table of blanks
        raise ProblemError(
            "no rule takes these --points: " + "; ".join(f"{r['rule']} N = {r['N']}: {r['skipped']}" for r in rows)
        )
    _out(strict_json(rows, indent=2) if args.json else convergence.terminal(rows))
    if out_dir is not None:
        figures = not args.no_figures and any(r.get("envelope_cost") is not None for r in rows)
        if not args.no_figures and not figures:  # a verdict on the designs (exit 1), not a fault of the input
            _note("no convergence.png: no design of the study has a finite envelope cost to plot")
        written = convergence.write(rows, out_dir, figures=figures)
        _note("wrote " + ", ".join(str(p) for p in written))
    done = [r for r in rows if "skipped" not in r]
    return EXIT_OK if done and all(r["success"] for r in done) else EXIT_FAILED


def _sweep(args) -> int:
    from mecc_nlp.studies import sweep

    load(args.scenario)  # a bad name or a broken file fails here, once, with its own message
    _out_folder_name(args.out)  # a file or '-': before any design (the sweep makes the folder)
    feedbacks = sweep.structures(args.states.split(","), [x for x in args.structures.split(";") if x.strip()])
    scen = {k: getattr(args, k) for k in ("points", "rule", "atmosphere") if getattr(args, k) is not None}
    for key, value in _scenario_sets(args).items():
        if key in scen:  # as design does: not one silently over the other
            raise OptionError(f"--set {key}=... repeats the option --{key.replace('_', '-')}; give it once")
        scen[key] = value
    records = sweep.sweep(
        args.scenario,
        feedbacks,
        args.out,
        scenario_options=scen,
        design_options={"method": args.method},
        jobs=args.jobs,
        progress=_progress(args),
        executor=args.executor,
        scheduler=args.scheduler,
        note=_note,
    )
    shown = [{k: v for k, v in r.items() if k != "traceback"} for r in records]  # results.jsonl keeps it
    _out(sweep.dumps(shown, indent=2) if args.json else sweep.terminal(records))
    _note(f"wrote {Path(args.out) / 'results.jsonl'}, table.md, table.csv")
    _note(sweep.summary(records))
    return _sweep_exit(records)


def _sweep_exit(records: list[dict]) -> int:
    """A sweep's exit code, its worst row's: 1 if a row failed a check or ended in an error, else 4 if
    a row's solver failed, else 3 if no row found a stabilizing gain, else 0 (a not_stabilizing row
    among verified ones is a verdict on its structure, not a failure)."""
    statuses = [r["status"] for r in records]
    if any(s in _CHECK_FAILED or s == "error" for s in statuses):
        return EXIT_FAILED
    if any(not r.get("success") and r["status"] != "not_stabilizing" for r in records):
        return EXIT_SOLVER
    if records and all(s == "not_stabilizing" for s in statuses):
        return EXIT_NOT_STABILIZING
    return EXIT_OK


def _response(args) -> int:
    from mecc_nlp.analysis.response import command, initial_state, plan_steps, simulate, summary

    module = load(args.scenario)
    out = None if args.out is None else _out_dir(args.out)
    problem, notes = _problem(args, module)
    env = problem.envelope
    if env is None:
        raise ProblemError("response needs a scenario with an envelope (its coordinates locate --at)")
    try:
        at = np.array([[float(v) for v in a.split(",")] for a in args.at])
    except ValueError:
        raise ProblemError(f"--at takes comma-separated coordinates ({', '.join(env.names)}); got {args.at}") from None
    if at.shape[1] != len(env.names):
        raise ProblemError(f"--at needs {len(env.names)} coordinates ({', '.join(env.names)}); got {at.shape[1]}")
    outside = ~env.contains(at)
    if outside.any():
        raise ProblemError(f"--at point {env.label(at[np.argmax(outside)])} lies outside the envelope")
    gains = []
    for g in args.gain:
        if g.strip().lower() == "lqr":
            _no_scheduled_lqr(args)
            gains.append(("LQR", nominal_lqr(problem).judged_gain))
        elif g.strip().lower() == "design":
            res = run_design(problem)
            if not res.success:
                raise ProblemError(f"the design for --gain design is not verified: {res.message}")
            gains.append(("MDEC", res.gain))
        else:
            gains.append((Path(g).stem if g.endswith(".json") else "given", _parse_gain(g, problem, notes)))
    x0 = None if args.initial is None else initial_state(problem, args.initial)
    step = None
    if args.step is not None:
        commands = getattr(module, "COMMANDS", {})
        step = command(problem, args.step)
        bad = [problem.output_names[j] for j in np.flatnonzero(step) if problem.output_names[j] not in commands]
        if bad:
            raise ProblemError(
                f"scenario {problem.name!r} defines no command on {', '.join(bad)}; "
                + (f"it defines: {', '.join(commands)}" if commands else "it defines none (its COMMANDS is empty)")
            )
    if (x0 is None or not x0.any()) and (step is None or not step.any()):
        raise ProblemError(
            "response needs --initial (a nonzero initial state), --step (a nonzero command), or both"
            + ("; the ones given are all zero, so is the response" if x0 is not None or step is not None else "")
        )
    w = env.parameters(at)
    steps = plan_steps(problem, [C for _, C in gains], w, args.time)  # one time grid for every gain
    cases, labels = [], []
    for name, C in gains:
        cases.append(
            simulate(problem, C, w, x0, step=step, feedforward=args.feedforward, t_final=args.time, steps=steps)
        )
        labels += [f"{name} at {env.label(a)}" for a in at]
    for n in notes:
        _note(f"warning: {n}")
    stacked: dict = {k: np.concatenate([c[k] for c in cases]) for k in ("x", "y", "u", "x_steady", "y_steady")}
    stacked |= {"t": cases[0]["t"], "command": step, "output_names": problem.output_names}
    print(table(*summary(problem, stacked, labels)))
    if out is not None:
        from mecc_nlp.report import plots

        groups = [(g, a) for g in range(len(gains)) for a in range(len(at))]
        png = plots.responses(stacked, labels, problem.state_names, problem.state_units, out / "response.png", groups)
        from mecc_nlp.report.schema import SCHEMA_VERSION

        data = {"schema_version": SCHEMA_VERSION, "t": stacked["t"].tolist(), "cases": labels}
        data["states"] = list(problem.state_names)
        data |= {k: stacked[k].tolist() for k in ("x", "y", "u")}
        data["x_steady"] = [[None if np.isnan(v) else v for v in row] for row in stacked["x_steady"].tolist()]
        data["x_steady_note"] = "null: the closed loop is not asymptotically stable at that case (no equilibrium)"
        data["command"] = None if step is None else dict(zip(problem.output_names, step.tolist()))
        data["feedforward"] = args.feedforward
        atomic_write(out / "response.json", strict_json(data))
        _note(f"wrote {png}, {out / 'response.json'}")
    return EXIT_OK


def _reproduce(args) -> int:
    # the paper's reproduction lives beside the RPV scenario (the library itself imports no scenario)
    reproduce = importlib.import_module("mecc_nlp.scenarios.rpv_reproduce")
    out = _out_dir(args.out)  # before minutes of designs
    if not args.no_figures:
        from mecc_nlp.report.plots import new_figure

        new_figure(1, 1)  # matplotlib missing: say so now, not after the designs
    data = reproduce.compute(method=args.method, grid=args.grid, atmosphere=args.atmosphere)
    print(reproduce.terminal(data))
    written = reproduce.write(data, out, figures=not args.no_figures)
    print(f"\nreproduced in {data['elapsed_s']:.1f} s; wrote " + ", ".join(str(p) for p in written))
    ok = all(r["success"] for r in data["table1"] + data["table3"])
    return EXIT_OK if ok else EXIT_FAILED


class _Sink:
    """Standard error under --quiet: what libraries print (CasADi writes through sys.stderr) goes nowhere."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


def _os_error(exc: OSError) -> str:
    what = exc.strerror or str(exc)
    if exc.filename is None:
        return f"could not write the output: {what}"
    return f"could not write {str(exc.filename)!r}: {what}"


def _silence_stdout() -> None:
    """After a failed write to stdout (a full disk, a closed pipe) point it at /dev/null, so that Python's
    own flush at exit does not fail a second time with a traceback."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), (_STDOUT or sys.stdout).fileno())
    except (OSError, ValueError):  # pragma: no cover - stdout is no file
        pass


_TERMINATED: list[int] = []


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (kill, a batch system's time limit) stops a command as Ctrl-C does: exit 130 with a message, a
    sweep's workers stopped, nothing half-written; it is passed on as SIGINT so that an Ipopt solve stops too."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        _TERMINATED.append(signum)
        if callable(signal.getsignal(signal.SIGINT)):
            signal.raise_signal(signal.SIGINT)
        else:  # SIGINT ignored (a background job): stop here
            raise KeyboardInterrupt

    _TERMINATED.clear()
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    global _QUIET, _STDOUT
    if sys.stderr is None:  # started with standard error closed (2>&-): our messages go nowhere
        sys.stderr = _Sink()
    args = _parser().parse_args(argv)
    _QUIET = bool(getattr(args, "quiet", False))
    err = sys.stderr  # our own messages: errors always print, --quiet or not
    if sys.stdout is None:  # started with standard output closed (>&-): nothing could be reported
        print("mecc-nlp: error: standard output is closed; redirect it to a file (> out.txt) or to /dev/null",
              file=err)  # fmt: skip
        return EXIT_INPUT
    real_stdout = sys.stdout
    with warnings.catch_warnings(), _terminate_as_interrupt():
        if _QUIET:  # numpy's, scipy's and CasADi's warnings too
            warnings.simplefilter("ignore")
            sys.stderr = _Sink()
        if getattr(args, "json", False):  # stdout holds the JSON and nothing else
            _STDOUT, sys.stdout = real_stdout, sys.stderr
        try:
            return _main(args, err)
        finally:
            sys.stderr, sys.stdout, _STDOUT = err, real_stdout, None


def _main(args, err) -> int:
    try:
        if args.command == "scenarios":
            for name in available():
                print(name)
            sys.stdout.flush()
            return EXIT_OK
        commands = {
            "design": _design,
            "check": _check,
            "reproduce": _reproduce,
            "convergence": _convergence,
            "sweep": _sweep,
            "response": _response,
        }
        code = commands[args.command](args)
        (_STDOUT or sys.stdout).flush()  # a full disk or a closed pipe shows here, not at exit
        return code
    except ScenarioImportError as exc:
        # the user's file failed: show its own traceback, not ours
        cause = exc.__cause__
        print(f"mecc-nlp: error: {exc}", file=err)
        if cause is not None:
            tb = traceback.extract_tb(cause.__traceback__)
            # only the user's frames (none for a SyntaxError: its file and line are in the exception's own text)
            user = [f for f in tb if "importlib" not in f.filename and "mecc_nlp" not in f.filename]
            print("".join(traceback.format_list(user)), end="", file=err)
            print("".join(traceback.format_exception_only(type(cause), cause)), end="", file=err)
        return EXIT_INPUT
    except MeccError as exc:
        print(f"mecc-nlp: error: {exc}", file=err)
        return EXIT_INPUT
    except KeyboardInterrupt:  # a sweep's finished records are already on disk
        how = "terminated (SIGTERM)" if _TERMINATED else "interrupted"
        again = "; rerun the same command to resume" if args.command == "sweep" else ""
        print(f"mecc-nlp: {how}{again}", file=err)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into head & co, which stopped reading: the output is not all written
        _silence_stdout()
        print("mecc-nlp: error: standard output was closed before the output was written (a broken pipe)", file=err)
        return EXIT_INPUT
    except MemoryError:
        print("mecc-nlp: error: out of memory; ask for less (fewer points, a shorter --time, a smaller grid)", file=err)
        return EXIT_INPUT
    except OSError as exc:  # a file or standard output that cannot be written
        if exc.filename is None:
            _silence_stdout()
        print(f"mecc-nlp: error: {_os_error(exc)}", file=err)
        return EXIT_INPUT
    except Exception as exc:  # a fault of ours on this input: one line naming it, the traceback on request
        if os.environ.get("MECC_NLP_DEBUG"):
            raise
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        where = f"{Path(frame.filename).name}:{frame.lineno}"
        print(
            f"mecc-nlp: error: an internal error stopped the command on this input ({type(exc).__name__}: {exc}, "
            f"at {where}); please report it with the command line (MECC_NLP_DEBUG=1 shows the traceback); "
            "a different input (e.g. a value of a more usual size) may get past it",
            file=err,
        )
        return EXIT_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
