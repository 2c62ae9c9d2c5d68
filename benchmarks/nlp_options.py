"""The full-space NLP with and without MUMPS's analysis-phase options, side by side in one run.

    python benchmarks/nlp_options.py [--points 100,400,1600] [--repeat 2] [--out benchmarks/NLP_OPTIONS.md]

Ipopt factors the KKT matrix with MUMPS at every iteration; MUMPS's analysis phase
(the permutation and scaling it computes for the matrix's structure) dominates the
factorisation on this problem's many small per-point blocks. The options
``mumps_permuting_scaling=0``, ``mumps_scaling=0`` and ``mumps_pivot_order=6``
(the AMF ordering) skip the scaling passes. This script designs the RPV (full state)
by the NLP with Ipopt's former MUMPS settings and with the package's defaults,
interleaved in rotated order, and reports the times, the iterations and the costs
(which must agree: the options change the factorisation's speed, not its iterates).
Not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: Ipopt's own MUMPS defaults, which the package used before.
FORMER = {"mumps_permuting_scaling": 7, "mumps_scaling": 77, "mumps_pivot_order": 7}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="100,400,1600")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=str(HERE / "NLP_OPTIONS.md"))
    args = ap.parse_args()

    from mecc_nlp import MeccWarning, design
    from mecc_nlp.methods.nlp import IPOPT_DEFAULTS, NLPSettings
    from mecc_nlp.scenarios import rpv_lateral

    warnings.simplefilter("ignore", MeccWarning)
    now = {k: IPOPT_DEFAULTS.get(k) for k in FORMER}
    rows = []
    design(rpv_lateral.problem(points=4), method="nlp")  # warm-up: imports, first calls
    for N in (int(x) for x in args.points.split(",")):
        p = rpv_lateral.problem(points=N)
        times: dict[str, list[float]] = {"former": [], "defaults": []}
        last = {}
        for k in range(args.repeat):
            order = ["former", "defaults"] if k % 2 == 0 else ["defaults", "former"]
            for name in order:
                ipopt = FORMER if name == "former" else None
                t = time.perf_counter()
                res = design(p, method="nlp", settings=NLPSettings(ipopt=ipopt))
                times[name].append(time.perf_counter() - t)
                last[name] = res
                print(f"N = {N}, {name}: {times[name][-1]:.2f} s, {res.status}, {res.nit} it", file=sys.stderr)
        a, b = min(times["former"]), min(times["defaults"])
        rows.append(
            f"| {N:,} | {a:.2f} | {b:.2f} | {b / a:.2f} | {last['former'].nit} / {last['defaults'].nit} | "
            f"{last['former'].fun:,.6f} | {abs(last['former'].fun - last['defaults'].fun) / last['former'].fun:.1e} "
            f"| {last['former'].status} / {last['defaults'].status} |"
        )
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    text = "\n".join(
        [
            "# The full-space NLP: MUMPS's analysis options",
            "",
            f"Command: `python benchmarks/nlp_options.py {' '.join(sys.argv[1:])}`; {stamp}; Python "
            f"{platform.python_version()}, {os.cpu_count()} cores, load average {load:.1f} at the end. RPV, full "
            f"state, `design(..., method='nlp')` (start search, build, solve, checks); best of {args.repeat}, "
            "interleaved. Former: Ipopt's MUMPS defaults " + ", ".join(f"{k}={v}" for k, v in FORMER.items()) + "; "
            "now: " + ", ".join(f"{k}={v}" for k, v in now.items()) + ".",
            "",
            "| N | former s | now s | now / former | iterations (former / now) | cost | relative difference | status |",
            "|---:|---:|---:|---:|---|---:|---:|---|",
            *rows,
            "",
        ]
    )
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
