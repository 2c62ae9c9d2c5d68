"""COMPleib's models designed by the three methods, side by side; writes benchmarks/COMPLEIB.md.

    python benchmarks/compleib.py [--out benchmarks/COMPLEIB.md] [--models AC15,WEC]

Every bundled model (and the WEC1-3 multi-model set) is designed for its H2
norm (mecc_nlp.forms.h2) by the reduced-space method, the full-space NLP and the
paper's gradient method, each from its own default start, in one process
after a warm-up; the time is the whole ``design`` call (start search, solve,
verification). Models the method cannot treat are listed with the reason.
'agree' is the largest relative difference of the three costs among the
methods that succeeded. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
METHODS = ("reduced", "nlp", "gradient")


def run(models: list[str]) -> list[dict]:
    from mecc_nlp import MeccWarning, design
    from mecc_nlp.scenarios import compleib

    warnings.simplefilter("ignore", MeccWarning)
    for m in METHODS:  # warm-up: imports and first calls
        design(compleib.problem(model="NN2"), method=m)
    rows = []
    for name in models:
        reason = compleib.status(name)
        if reason != "ok":
            rows.append({"model": name, "skipped": reason})
            print(f"{name}: skipped ({reason[:80]})", file=sys.stderr, flush=True)
            continue
        p = compleib.problem(model=name)
        row = {"model": name, "n": p.n_states, "m": p.n_inputs, "p": p.n_outputs, "N": p.n_points}
        row["cross"] = p.cross is not None
        for m in METHODS:
            t = time.perf_counter()
            res = design(p, method=m)
            row[m] = {
                "status": res.status,
                "success": bool(res.success),
                "cost": float(res.fun),
                "time": time.perf_counter() - t,
                "iterations": int(res.nit),
                "message": res.message,
            }
        ok = [row[m]["cost"] for m in METHODS if row[m]["success"]]
        row["agree"] = (max(ok) - min(ok)) / min(ok) if len(ok) > 1 else None
        rows.append(row)
        print(f"{name}: " + ", ".join(f"{m} {row[m]['status']} {row[m]['cost']:.6g}" for m in METHODS), file=sys.stderr)
    return rows


def markdown(rows: list[dict], took: float) -> str:
    import mecc_nlp

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = [
        "# COMPleib by the three methods",
        "",
        f"Command: `python benchmarks/compleib.py {' '.join(sys.argv[1:])}`; {stamp}; mecc_nlp "
        f"{mecc_nlp.__version__}, Python {platform.python_version()}, {platform.machine()}; took {took:.0f} s.",
        "Cost: the squared H2 norm (the mean over the models for a set); time: the whole `design` call in "
        "seconds; it: iterations; a status other than optimal is shown instead of the cost's tick.",
        "",
        "| model | n | m | p | N | cross | reduced cost | s | it | NLP cost | s | it | gradient cost | s | it "
        "| agree |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(r):
        mark = "" if r["status"] == "optimal" else f" ({r['status']})"
        cost = "inf" if r["cost"] == float("inf") else f"{r['cost']:.8g}"
        return f"{cost}{mark} | {r['time']:.3g} | {r['iterations']}"

    solved = [r for r in rows if "skipped" not in r]
    for r in solved:
        agree = "" if r["agree"] is None else f"{r['agree']:.1e}"
        out.append(
            f"| {r['model']} | {r['n']} | {r['m']} | {r['p']} | {r['N']} | {'yes' if r['cross'] else ''} | "
            + " | ".join(cell(r[m]) for m in METHODS)
            + f" | {agree} |"
        )
    all_ok = [r for r in solved if all(r[m]["success"] for m in METHODS)]
    out += [
        "",
        f"{len(solved)} designed, {len(all_ok)} verified optimal by all three methods; "
        f"largest disagreement among those: {max((r['agree'] for r in all_ok), default=0):.1e}.",
        "",
        "## Designed but not verified optimal (the reduced method's message)",
        "",
        "| model | why |",
        "|---|---|",
    ]
    out += [f"| {r['model']} | {r['reduced']['message']} |" for r in solved if r not in all_ok]
    out += [
        "",
        "## Not treated",
        "",
        "| model | why |",
        "|---|---|",
    ]
    out += [f"| {r['model']} | {r['skipped']} |" for r in rows if "skipped" in r]
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE / "COMPLEIB.md"))
    ap.add_argument("--models", help="comma-separated (default: every bundled model and the WEC set)")
    args = ap.parse_args()
    from mecc_nlp.scenarios import compleib

    models = args.models.split(",") if args.models else compleib.names() + ["WEC"]
    t = time.perf_counter()
    rows = run(models)
    text = markdown(rows, time.perf_counter() - t)
    Path(args.out).write_text(text)
    Path(args.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print(text)


if __name__ == "__main__":
    main()
