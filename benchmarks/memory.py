"""The full-space NLP's memory: measured peak against mecc_nlp.methods.limits' estimate, side by side.

    python benchmarks/memory.py [--quick] [--timeout S]

Each row is one fresh process (a warm-up design first, so the imports are in
the baseline): a seeded random family (benchmarks/scaling.py's) with n states,
m inputs, m' outputs (p = m m' free gains) and N design points, designed by the
NLP; the peak resident memory above the baseline is compared with
``limits.nlp_memory_mb`` (which includes the imports, :data:`limits.BASE_MB`).
The estimate of mecc_nlp/methods/limits.py is an upper bound (MUMPS's workspace); 'estimate / measured'
above 1 is the refusal's margin. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: (n, m, m', N)
CASES = [
    (6, 2, 3, 4),
    (6, 2, 3, 36),
    (10, 2, 3, 4),
    (10, 2, 3, 36),
    (14, 2, 3, 16),
    (8, 4, 8, 16),
    (6, 2, 3, 400),
    (6, 2, 3, 2500),
    (10, 2, 3, 400),
    (8, 4, 8, 400),
    (14, 2, 3, 100),
    (20, 2, 3, 25),
    (20, 2, 3, 100),
    (30, 2, 3, 16),
    (40, 2, 3, 4),
]
QUICK = CASES[:4]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(n: int, m: int, mp: int, N: int) -> dict:
    import warnings

    sys.path.insert(0, str(HERE))
    from scaling import random_family

    from mecc_nlp import MeccWarning, design

    warnings.simplefilter("ignore", MeccWarning)
    design(random_family(3, m=m, mp=mp, N=4), method="nlp")  # imports and first calls
    base = _rss_mb()
    t = time.perf_counter()
    res = design(random_family(n, m=m, mp=mp, N=N), method="nlp", options={"max_memory_mb": float("inf")})
    return {"extra_mb": _rss_mb() - base, "base_mb": base, "time": time.perf_counter() - t, "status": res.status}


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--worker":
        print(json.dumps(worker(*json.loads(sys.argv[2]))))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the four smallest cases")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per case before it is stopped")
    args = ap.parse_args()
    from mecc_nlp.methods.limits import BASE_MB, nlp_memory_mb

    print("| n | p | N | measured MB (above imports) | estimate MB (above imports) | estimate / measured | status |")
    print("|---|---|---|---|---|---|---|")
    for n, m, mp, N in QUICK if args.quick else CASES:
        cmd = [sys.executable, __file__, "--worker", json.dumps([n, m, mp, N])]
        est = nlp_memory_mb(n, m * mp, N) - BASE_MB
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout, check=False)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            got, status = row["extra_mb"], row["status"]
            ratio = f"{est / got:.2f}"
        except subprocess.TimeoutExpired:
            got, status, ratio = float("nan"), f"> {args.timeout:.0f} s", ""
        except (json.JSONDecodeError, IndexError):
            got, status, ratio = float("nan"), "error", ""
        print(f"| {n} | {m * mp} | {N} | {got:,.0f} | {est:,.0f} | {ratio} | {status} |", flush=True)


if __name__ == "__main__":
    main()
