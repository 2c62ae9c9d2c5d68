"""The ``mecc-nlp`` command.

    mecc-nlp design SCENARIO [--points N] [--feedback STATES] [--method nlp|gradient]
                             [--atmosphere exponential|isa] [--q printed|psd] [--json]
    mecc-nlp scenarios

Exit codes: 0 a verified design; 1 no verified design (the solver failed, the
check disagreed, or no stabilizing gain was found); 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
import warnings

from . import design as run_design
from .errors import MeccError, MeccWarning
from .report import text_report
from .scenario import ScenarioImportError, available, build, load

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="mecc-nlp",
        description="Minimum expected cost control: one constant gain for a family of plants.",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    d = sub.add_parser("design", help="design a gain for a scenario and report it")
    d.add_argument("scenario", help="a bundled scenario's short name (e.g. rpv_lateral) or a path to a .py file")
    d.add_argument(
        "--points", type=int, help="number of design points (the scenario's default rule; RPV: a perfect square)"
    )
    d.add_argument("--feedback", help="states fed back, comma separated (e.g. v,p,r); default all")
    d.add_argument("--method", choices=["nlp", "gradient"], default="nlp", help="solver (default nlp)")
    d.add_argument("--atmosphere", choices=["exponential", "isa"], help="density model (RPV; default exponential)")
    d.add_argument(
        "--q", choices=["printed", "psd"], help="Q as printed or its nearest PSD matrix (RPV; default printed)"
    )
    d.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    sub.add_parser("scenarios", help="list the bundled scenarios")
    return ap


def _design(args) -> int:
    module = load(args.scenario)
    options = {k: getattr(args, k) for k in ("points", "feedback", "atmosphere", "q") if getattr(args, k) is not None}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeccWarning)
        problem = build(module, **options)
    notes = [str(w.message) for w in caught if issubclass(w.category, MeccWarning)]
    res = run_design(problem, method=args.method)
    if args.json:
        out = res.to_dict()
        out["warnings"] = notes
        print(json.dumps(out, indent=2))
    else:
        for n in notes:
            print(f"warning: {n}", file=sys.stderr)
        print(text_report(res))
    return EXIT_OK if res.success else EXIT_FAILED


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "scenarios":
            for name in available():
                print(name)
            return EXIT_OK
        return _design(args)
    except ScenarioImportError as exc:
        # the user's file failed: show its own traceback, not ours
        cause = exc.__cause__
        print(f"mecc-nlp: error: {exc}", file=sys.stderr)
        if cause is not None:
            tb = traceback.extract_tb(cause.__traceback__)
            user = [f for f in tb if "importlib" not in f.filename and "mecc_nlp" not in f.filename]
            print("".join(traceback.format_list(user or tb)), end="", file=sys.stderr)
            print("".join(traceback.format_exception_only(type(cause), cause)), end="", file=sys.stderr)
        return EXIT_INPUT
    except MeccError as exc:
        print(f"mecc-nlp: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # output piped into head & co: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
