"""Post-check cost of transformed plants: the digital compensator against the static sampled problem.

    python benchmarks/transforms.py [--dt 0.05] [--grid 101] [--repeat 5] [--out benchmarks/TRANSFORMS.md]

The RPV fed back on p, r, sampled every ``dt`` seconds (zero-order hold): the
dense-grid post-check (``mecc_nlp.analysis.postcheck``, ``grid`` x ``grid``
envelope points) of the static sampled problem, of its order-0 compensator
problem (the same problem through the compensator augmentation) and of its
order-1 compensator problem, each from cold (no stacks kept from an earlier
check), timed ``repeat`` times interleaved (in rotated order); the best time of each and its ratio
to the static problem's are printed as a Markdown table (and written to
``--out`` if given). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
import warnings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, default=0.05)
    ap.add_argument("--grid", type=int, default=101)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=None, help="also write the table to this Markdown file")
    args = ap.parse_args()
    import numpy as np

    from mecc_nlp import MeccWarning, design
    from mecc_nlp.analysis.postcheck import postcheck
    from mecc_nlp.forms.compensator import compensator_problem, static_start
    from mecc_nlp.scenarios import rpv_lateral

    warnings.simplefilter("ignore", MeccWarning)
    static = rpv_lateral.problem(points=4, feedback="p,r", dt=args.dt)
    gain = design(static, method="reduced").gain
    one = compensator_problem(static, 1)
    cases = {
        "static, sampled": (static, gain),
        "order-0 compensator of the sampled plant": (compensator_problem(static, 0), gain),
        "order-1 compensator of the sampled plant": (one, static_start(one, gain)),
    }
    load = os.getloadavg()[0]  # the machine may be shared: the ratio, timed interleaved, is the robust figure
    times: dict[str, list[float]] = {k: [] for k in cases}
    checks = {}
    labels = list(cases)
    for r in range(args.repeat):
        for label in labels[r % len(labels) :] + labels[: r % len(labels)]:  # rotated: no case always first
            prob, C = cases[label]
            prob.__dict__.pop("_grid_plants", None)  # from cold: no stacks kept from the last repetition
            t = time.perf_counter()
            checks[label] = postcheck(prob, C, grid=args.grid)
            times[label].append(time.perf_counter() - t)
    base = min(times["static, sampled"])
    n_points = checks["static, sampled"].n_points
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Post-check of transformed plants: the digital compensator against the static sampled problem",
        "",
        f"Command: `python benchmarks/transforms.py {' '.join(sys.argv[1:])}`; {stamp}. The sampled RPV (p, r; "
        f"dt = {args.dt:g} s) on the {args.grid} x {args.grid} envelope grid ({n_points:,} points); best of "
        f"{args.repeat} cold runs, interleaved in rotated order; load average {load:.1f} on {os.cpu_count()} "
        f"cores at the start; Python {platform.python_version()}, numpy {np.__version__}.",
        "",
        "| problem | states | post-check (s) | ratio to static | max Re ln(z)/dt |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, (prob, _) in cases.items():
        best = min(times[label])
        lines.append(
            f"| {label} | {prob.n_states} | {best:.3f} | {best / base:.2f} | {checks[label].max_real_eig:+.5f} |"
        )
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
