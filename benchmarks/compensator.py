"""First-order compensators against the static gains of the paper's Table 3; writes benchmarks/COMPENSATOR.md.

    python benchmarks/compensator.py [--order 1] [--points 25]

For every measured-state structure of Table 3 (and full state), the static
optimum and the optimum of a compensator of the given order fed by the same
states (``mecc_nlp.forms.compensator.design_compensator``), each by the reduced
method and checked against the gradient method, at the paper's N = 25 grid;
the post-check runs on the 101 x 101 envelope grid. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--order", type=int, default=1)
    ap.add_argument("--points", type=int, default=25)
    ap.add_argument("--out", default=str(HERE / "COMPENSATOR.md"))
    args = ap.parse_args()
    import numpy as np

    from mecc_nlp import MeccWarning, design
    from mecc_nlp.forms.compensator import compensator_of, design_compensator
    from mecc_nlp.scenarios import rpv_lateral

    warnings.simplefilter("ignore", MeccWarning)
    structures = list(rpv_lateral.PAPER_TABLE3) + ["v,p,r,phi,delta_a"]
    rows = []
    t_all = time.perf_counter()
    for fb in structures:
        p = rpv_lateral.problem(points=args.points, feedback=fb)
        t = time.perf_counter()
        static = design(p, method="reduced")
        t_static = time.perf_counter() - t
        t = time.perf_counter()
        comp = design_compensator(p, args.order, method="reduced")
        t_comp = time.perf_counter() - t
        ref = design_compensator(p, args.order, method="gradient")
        row = {
            "feedback": fb,
            "static": float(static.fun),
            "static_status": static.status,
            "static_time": t_static,
            "compensator": float(comp.fun),
            "compensator_status": comp.status,
            "compensator_time": t_comp,
            "iterations": int(comp.nit),
            "gradient_method": float(ref.fun),
            "gradient_status": ref.status,
            "poles": None,
        }
        if comp.success:
            c = compensator_of(comp.problem, comp.gain)
            row["poles"] = [complex(z).real for z in np.linalg.eigvals(c.Ac)]
            row["envelope"] = comp.postcheck.verdict() if comp.postcheck is not None else ""
        rows.append(row)
        print(f"{fb}: static {static.fun:.6g} ({static.status}), compensator {comp.fun:.6g} ({comp.status}), "
              f"gradient method {ref.fun:.6g} ({ref.status})", file=sys.stderr)  # fmt: skip
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = [
        f"# Order-{args.order} compensators against the static gains of Table 3 (RPV, N = {args.points})",
        "",
        f"Command: `python benchmarks/compensator.py {' '.join(sys.argv[1:])}`; {stamp}; took "
        f"{time.perf_counter() - t_all:.0f} s. Costs are the expected cost J over the design points (the "
        "compensator starts at rest, so they compare directly); times the whole `design` call (s), reduced "
        "method; 'gradient method' is the compensator's cost by the paper's method from its own start.",
        "",
        "| fed back | static J | compensator J | change | iterations | s (static / compensator) "
        "| gradient method J | compensator poles | envelope post-check |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        fin = np.isfinite(r["static"]) and np.isfinite(r["compensator"])
        change = f"{100 * (r['compensator'] / r['static'] - 1):+.1f} %" if fin else ""
        poles = ", ".join(f"{z:+.3g}" for z in r["poles"]) if r["poles"] else ""
        out.append(
            f"| {r['feedback']} | {r['static']:,.1f} ({r['static_status']}) | {r['compensator']:,.1f} "
            f"({r['compensator_status']}) | {change} | {r['iterations']} | {r['static_time']:.2f} / "
            f"{r['compensator_time']:.2f} | {r['gradient_method']:,.1f} ({r['gradient_status']}) | {poles} | "
            f"{r.get('envelope', '')} |"
        )
    text = "\n".join(out) + "\n"
    Path(args.out).write_text(text)
    Path(args.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print(text)


if __name__ == "__main__":
    main()
