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
    from mecc_nlp import ProblemError
    from mecc_nlp.forms.h2 import ForcedGain

    rows = []
    for name in models:
        try:
            p = compleib.problem(model=name)
        except ForcedGain as exc:  # the finite-norm constraint fixes the gain: its loop is the answer
            rows.append({"model": name, "forced": str(exc), "stable": exc.stable, "h2": exc.h2})
            print(f"{name}: forced gain ({'stable' if exc.stable else 'unstable'})", file=sys.stderr, flush=True)
            continue
        except ProblemError as exc:
            rows.append({"model": name, "skipped": str(exc)})
            print(f"{name}: skipped ({str(exc)[:80]})", file=sys.stderr, flush=True)
            continue
        row = {"model": name, "n": p.n_states, "m": p.n_inputs, "p": p.n_outputs, "N": p.n_points}
        row["cross"] = p.cross is not None
        row["noise"] = "feedthrough" in p.info  # D21 or D11 != 0: designed on D12 K D21 = D11
        row["parameters"] = p.n_free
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


def _section(title: str, head: list[str], rows: list[list[str]]) -> list[str]:
    """A titled Markdown table's lines."""
    lines = ["", f"## {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def _h2(r: dict) -> str:
    return f"{r['h2']:.8g}" if r["stable"] else "inf"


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
        "Models marked D21 have measurement noise (or a feedthrough): designed on the gains of finite norm, "
        "D12 K D21 = D11 (`mecc_nlp.forms.h2`), with the number of gain parameters left.",
        "",
        "| model | n | m | p | N | cross | D21 | reduced cost | s | it | NLP cost | s | it | gradient cost | s | it "
        "| agree |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(r):
        mark = "" if r["status"] == "optimal" else f" ({r['status']})"
        cost = "inf" if r["cost"] == float("inf") else f"{r['cost']:.8g}"
        return f"{cost}{mark} | {r['time']:.3g} | {r['iterations']}"

    solved = [r for r in rows if "skipped" not in r and "forced" not in r]
    for r in solved:
        agree = "" if r["agree"] is None else f"{r['agree']:.1e}"
        noise = f"yes ({r['parameters']} left)" if r.get("noise") else ""
        out.append(
            f"| {r['model']} | {r['n']} | {r['m']} | {r['p']} | {r['N']} | {'yes' if r['cross'] else ''} | {noise} | "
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
    forced = [r for r in rows if "forced" in r]
    out += _section(
        "The finite-norm constraint fixes the gain (measurement noise: D12 K D21 = D11 leaves no parameter)",
        ["model", "forced gain's loop", "squared H2 norm (the design where stable)", "why"],
        [[r["model"], "stable" if r["stable"] else "unstable", _h2(r), r["forced"]] for r in forced],
    )
    skipped = [r for r in rows if "skipped" in r]
    out += _section("Not treated", ["model", "why"], [[r["model"], r["skipped"]] for r in skipped])
    out += [
        "",
        f"All {len(rows)} rows: {len(solved)} designed ({len(all_ok)} verified optimal by all three methods), "
        f"{len(forced)} with the gain fixed by the finite-norm constraint "
        f"({sum(1 for r in forced if r['stable'])} of them stable, their norm the design), {len(skipped)} refused.",
    ]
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
