"""Tables 1 and 3 of the paper by the three methods, side by side in one run.

    python benchmarks/paper_tables.py [--repeat K]

Prints, per row: the cost (reduced method), the paper's printed cost and the
relative difference, the largest relative difference between the three methods'
costs, iterations and wall times of the reduced method, the full-space NLP and the
gradient method (median of K runs of the whole design call: start, solve,
post-check, envelope cost, verification), their ratios, and the gain. Not a test.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

from mecc_nlp import MeccWarning, design
from mecc_nlp.scenarios import rpv_lateral as rpv

# The paper's printed costs: Table 1 (full state, by N) and Table 3 (N = 25, by structure).
TABLE1 = {4: 12987, 9: 11970, 16: 11592, 25: 11411, 36: 11298, 49: 11223, 64: 11165, 81: 11122, 100: 11089}
TABLE3 = {
    "p": 20576,
    "p,r": 13320,
    "p,phi": 14618,
    "v,p": 19344,
    "v,p,r": 11401,
    "v,p,phi": 12832,
    "p,r,phi": 13319,
    "v,p,r,phi": 11400,
}


def run(N, feedback, method, repeat):
    times, res = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        res = design(rpv.problem(points=N, feedback=feedback), method=method)
        times.append(time.perf_counter() - t)
    return res, statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    warnings.simplefilter("ignore", MeccWarning)
    design(rpv.problem(points=4), method="nlp")  # warm: imports and first calls
    rows = [(f"T1 N={N}", N, None, TABLE1[N]) for N in TABLE1] + [(f"T3 {fb}", 25, fb, TABLE3[fb]) for fb in TABLE3]
    head = (
        f"{'row':14s} {'cost':>10s} {'paper':>7s} {'diff %':>7s} {'max rel':>8s} "
        f"{'red it':>6s} {'red s':>6s} {'NLP it':>6s} {'NLP s':>6s} {'grad it':>7s} {'grad s':>6s} "
        f"{'grad/red':>8s} {'grad/NLP':>8s}  gain (v, p, r, phi, delta_a)"
    )
    print(head)
    print("-" * len(head))
    for label, N, fb, paper in rows:
        r_r, t_r = run(N, fb, "reduced", args.repeat)
        r_n, t_n = run(N, fb, "nlp", args.repeat)
        r_g, t_g = run(N, fb, "gradient", args.repeat)
        ok = "" if (r_r.success and r_n.success and r_g.success) else f"  [{r_r.status}/{r_n.status}/{r_g.status}]"
        spread = max(abs(r.fun / r_g.fun - 1) for r in (r_r, r_n))
        gain = ", ".join(f"{g:+.5g}" for g in r_r.gain[0])
        print(
            f"{label:14s} {r_r.fun:10.2f} {paper:7d} {100 * (r_r.fun / paper - 1):+7.3f} {spread:8.1e} "
            f"{r_r.nit:6d} {t_r:6.3f} {r_n.nit:6d} {t_n:6.2f} {r_g.nit:7d} {t_g:6.2f} "
            f"{t_g / t_r:8.2f} {t_g / t_n:8.2f}  {gain}{ok}"
        )


if __name__ == "__main__":
    main()
