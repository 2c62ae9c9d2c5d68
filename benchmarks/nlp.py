"""The full-space NLP against the reduced-space and gradient methods, side by side in one run
(issue 15); writes benchmarks/NLP.md and NLP.json.

    python benchmarks/nlp.py [--quick] [--timeout S]

Every measurement runs in a fresh process (the worker of ``benchmarks/scaling.py``: a warm-up
design at N = 4 of the same structure, then repeated designs, medians; "first" is the first
design's time in that process, which includes building the NLP's graph for that N).

1. RPV full state, N = 25, 100, 400, 2,500, 10,000: the three methods, the design call's total
   time (the NLP and the reduced method in alternating processes, eleven rounds up to N = 400 and
   five above, the median round reported, every round's total in the JSON), the ratios NLP / reduced
   (of the median rounds; the range of the ratios of the rounds, each NLP process against the
   reduced one run just after it; of the medians of the first designs of the processes, which
   include the NLP's graph building; of the methods' own parts, the NLP's build and solve
   against the reduced method's coarse and full solves, where the rest of the call, start search,
   verification, post-check and envelope cost, is the same code for both) and
   gradient / NLP; the NLP with Ipopt's MUMPS in place of the block KKT solver (a third process in each
   round; its own part against the block solver's, and its time per iteration), and for the NLP its last
   Ipopt call on the
   full point set: iterations and time per iteration, beside the floor of one iteration: a
   batched dense factorisation of the N per-point KKT blocks (order 2 n(n+1)/2, with the border
   of the free gains as right-hand sides), timed here with numpy.
2. Damping: ``min_damping`` 0.1, 0.15, 0.2 at N = 25 and 0.1 at N = 100 (the NLP; post-check on
   the 101 x 101 grid against the same specification).
3. The crossover in the number of states: random full-state families (``scaling.random_family``
   with H = I), n = 3 ... 12, N = 25, and the output-feedback family at n = 5, 10, 20: NLP and
   reduced side by side, and what ``method="auto"`` runs.
4. Issue 15's targets, judged from these measurements only.

Not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from scaling import measure  # noqa: E402  (the worker, one process per measurement)

N_VALUES = (25, 100, 400, 2_500, 10_000)
ROUNDS = 5
#: rounds up to N = 400, where one design takes 0.1-0.2 s and the shared machine's drift between processes
#: is of the size of the difference measured (the rounds of a run spread by +-15 %)
ROUNDS_SMALL = 11
DAMPING = ((25, 0.1), (25, 0.15), (25, 0.2), (100, 0.1))
FULL_SIZES = (3, 4, 5, 6, 8, 10, 12)
OUTPUT_SIZES = (5, 10, 20)


def _fmt(v, digits=3):
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    if abs(v) >= 100:
        return f"{v:,.0f}"
    return f"{v:.{digits}g}"


def _table(head, rows) -> str:
    from mecc_nlp.report.text import markdown_table

    return markdown_table(head, rows)


def kkt_floor(n: int, n_free: int, N: int, repeat: int = 5) -> float:
    """Seconds for one batched dense LU solve of N KKT blocks (order 2 nt) with n_free + 1 right-hand
    sides: what one interior-point iteration must at least do (the shared block is negligible)."""
    import numpy as np

    k = n * (n + 1)
    rng = np.random.default_rng(0)
    K = rng.standard_normal((N, k, k)) + k * np.eye(k)
    B = rng.standard_normal((N, k, n_free + 1))
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        np.linalg.solve(K, B)
        best = min(best, time.perf_counter() - t)
    return best


def _own(result, *parts):
    """A method's own part of a measured design call (the sum of those timings), None if it did not run."""
    return sum(result.get(k, 0.0) for k in parts) if "total" in result else None


def _last_full(rounds, N):
    full = [r for r in rounds or [] if r.get("points") == N and r.get("iter")]
    return full[-1] if full else None


def section_n(args):
    Ns = [N for N in N_VALUES if not args.quick or N <= 400]
    results, rows = {}, []
    for N in Ns:
        results[N] = {}
        # the NLP, the reduced method and the NLP with MUMPS in alternation, a process each per round: a
        # shared machine's load drifts between processes, and the ratio is taken of the medians over the rounds
        rounds = 1 if args.quick else (ROUNDS_SMALL if N <= 400 else ROUNDS)
        repeat = 1 if args.quick or N >= 2_500 else 5
        for method in ("nlp", "reduced", "gradient"):
            results[N][method] = None
        runs: dict = {"nlp": [], "reduced": [], "nlp_mumps": []}
        for k in range(rounds):
            for method in ("nlp", "reduced", "nlp_mumps"):
                print(f"  RPV N = {N}, {method} (round {k + 1} of {rounds}) ...", file=sys.stderr, flush=True)
                spec = {"kind": "rpv", "N": N, "method": method, "repeat": repeat}
                if method == "nlp_mumps":  # the NLP with Ipopt's MUMPS in place of the block KKT solver
                    spec.update(method="nlp", options={"ipopt": {"linear_solver": "mumps"}})
                runs[method].append(measure(spec, args.timeout))
        for method, rs in runs.items():
            ok = [r for r in rs if "total" in r]
            if not ok:
                results[N][method] = rs[-1]
                continue
            best = sorted(ok, key=lambda r: r["total"])[len(ok) // 2]  # the median round
            firsts = sorted(r["first"] for r in ok)
            results[N][method] = dict(
                best, round_totals=[r["total"] for r in ok], round_firsts=[r["first"] for r in ok],
                median_first=firsts[len(firsts) // 2],
            )  # fmt: skip
        pairs = [a["total"] / b["total"] for a, b in zip(runs["nlp"], runs["reduced"]) if "total" in a and "total" in b]
        results[N]["round_ratios"] = pairs
        if N > 2_500:
            results[N]["gradient"] = {"stopped": "not run (over a minute)"}
        else:
            print(f"  RPV N = {N}, gradient ...", file=sys.stderr, flush=True)
            spec = {"kind": "rpv", "N": N, "method": "gradient", "repeat": repeat}
            results[N]["gradient"] = measure(spec, args.timeout)
        nlp, red, grad = (results[N].get(m, {}) for m in ("nlp", "reduced", "gradient"))
        mumps = results[N].get("nlp_mumps") or {}
        last = _last_full(nlp.get("rounds"), N)
        last_m = _last_full(mumps.get("rounds"), N)
        own_mumps = _own(mumps, "build", "solve")
        floor = kkt_floor(5, 5, N)
        per_it = last["seconds"] / last["iter"] if last else None
        results[N]["floor"] = floor
        own_nlp = _own(nlp, "build", "solve")
        own_red = _own(red, "coarse", "solve")
        first = (nlp.get("median_first"), red.get("median_first"))
        rows.append(
            [
                str(N),
                _fmt(nlp.get("total")),
                _fmt(nlp.get("first")),
                _fmt(red.get("total")),
                _fmt(grad.get("total")) if "total" in grad else grad.get("stopped", ""),
                _fmt(nlp["total"] / red["total"]) if "total" in nlp and "total" in red else "",
                (f"{min(pairs):.2f}-{max(pairs):.2f}" if (pairs := results[N]["round_ratios"]) else ""),
                _fmt(first[0] / first[1]) if all(first) else "",
                _fmt(own_nlp / own_red) if own_nlp and own_red else "",
                _fmt(mumps.get("total")),
                _fmt(own_nlp / own_mumps) if own_nlp and own_mumps else "",
                _fmt(1e3 * last_m["seconds"] / last_m["iter"]) if last_m else "",
                _fmt(grad["total"] / nlp["total"]) if "total" in nlp and "total" in grad else "",
                f"{nlp.get('nit', '')} / {red.get('nit', '')}",
                f"{last['iter']}" if last else "",
                _fmt(1e3 * per_it) if per_it else "",
                _fmt(1e3 * floor),
                _fmt(per_it / floor) if per_it else "",
                f"{nlp.get('cost', float('nan')):,.9g}",
                f"{abs(nlp.get('cost', 0) - red.get('cost', 0)) / red.get('cost', 1):.1e}" if "cost" in red else "",
                f"{nlp.get('status', nlp.get('stopped', ''))} / {red.get('status', red.get('stopped', ''))}",
            ]
        )
    head = ["N", "NLP s", "NLP first s", "reduced s", "gradient s", "NLP / reduced", "per round", "first design",
            "own part", "NLP with MUMPS s", "own part, block KKT / MUMPS", "MUMPS ms / it", "gradient / NLP",
            "iterations NLP / reduced", "NLP its on all N", "NLP ms / it", "floor ms / it", "NLP it / floor",
            "NLP cost", "|NLP - reduced| / cost", "status NLP / reduced"]  # fmt: skip
    return _table(head, rows), results


def section_damping(args):
    results, rows = {}, []
    for N, zeta in DAMPING if not args.quick else DAMPING[:2]:
        print(f"  RPV N = {N}, min damping {zeta} ...", file=sys.stderr, flush=True)
        options = {"min_damping": zeta, "grid": 101, "spec_min_damping": zeta}
        r = measure({"kind": "rpv", "N": N, "method": "nlp", "repeat": 1, "options": options}, args.timeout)
        results[f"{N}/{zeta}"] = r
        rows.append(
            [
                str(N),
                str(zeta),
                _fmt(r.get("total")),
                _fmt(r.get("solve")),
                str(r.get("nit", "")),
                f"{r['cost']:,.9g}" if "cost" in r else "",
                r.get("status", r.get("stopped", "")),
                f"{r.get('meets_spec')} ({r.get('postcheck_points', 0):,} points)" if "meets_spec" in r else "",
            ]
        )
    head = ["N", "min damping", "total s", "solve s", "iterations", "cost", "status", "meets the spec on the grid"]
    return _table(head, rows), results


def section_crossover(args):
    results, rows = {}, []
    cases = [("full", n) for n in FULL_SIZES] + [("random", n) for n in OUTPUT_SIZES]
    if args.quick:
        cases = [("full", 4), ("full", 8), ("random", 5)]
    for kind, n in cases:
        key = f"{kind} {n}"
        results[key] = {}
        for method in ("nlp", "reduced", "auto"):
            print(f"  {kind} n = {n}, {method} ...", file=sys.stderr, flush=True)
            spec = {"kind": kind, "n": n, "N": 25, "method": method, "repeat": 1 if n >= 20 else 3}
            results[key][method] = measure(spec, args.timeout)
        nlp, red, auto = (results[key][m] for m in ("nlp", "reduced", "auto"))
        rows.append(
            [
                "full state" if kind == "full" else "output feedback (3 outputs)",
                str(n),
                _fmt(nlp.get("total")),
                _fmt(red.get("total")),
                _fmt(nlp["total"] / red["total"]) if "total" in nlp and "total" in red else "",
                f"{nlp.get('nit', '')} / {red.get('nit', '')}",
                f"{abs(nlp.get('cost', 0) - red.get('cost', 0)) / red.get('cost', 1):.1e}" if "cost" in red else "",
                f"{auto.get('method_ran', '')} ({_fmt(auto.get('total'))} s)",
                auto.get("choice", "")[:90],
            ]
        )
    head = ["family", "n", "NLP s", "reduced s", "NLP / reduced", "iterations NLP / reduced", "cost difference",
            "auto ran", "why"]  # fmt: skip
    return _table(head, rows), results


def targets(data) -> str:
    rows = []

    def add(target, measured, met):
        rows.append(
            f"| {target} | {measured} | {'not measured' if met is None else ('met' if met else '**not met**')} |"
        )

    n = data.get("n", {})

    def tot(N, m):
        return (n.get(N, {}).get(m) or {}).get("total")

    r = (tot(25, "nlp"), tot(25, "reduced"))
    add(
        "N = 25: NLP within 1.5 x of the reduced method",
        f"{r[0] / r[1]:.3g} x" if all(r) else "",
        r[0] / r[1] <= 1.5 if all(r) else None,
    )
    big = [N for N in n if N >= 100 and tot(N, "nlp") and tot(N, "reduced")]
    worst = max((tot(N, "nlp") / tot(N, "reduced"), N) for N in big) if big else None
    add(
        "N >= 100: NLP no slower than the reduced method",
        f"worst {worst[0]:.3g} x at N = {worst[1]:,}" if worst else "",
        worst[0] <= 1.0 if worst else None,
    )
    g = (tot(100, "gradient"), tot(100, "nlp"))
    add(
        "N = 100: NLP at least 5 x faster than the gradient method",
        f"{g[0] / g[1]:.3g} x" if all(g) else "",
        g[0] / g[1] >= 5 if all(g) else None,
    )
    t = tot(10_000, "nlp")
    add("N = 10,000 by the NLP in under 15 s", f"{t:.3g} s" if t else "", t < 15 if t else None)
    d = data.get("damping", {})
    z = d.get("25/0.1", {})
    add(
        "min damping 0.1 at N = 25 in under 1 s",
        f"{z['total']:.3g} s" if "total" in z else "",
        z.get("total", 99) < 1 if z else None,
    )
    for key in ("25/0.15", "25/0.2"):
        z = d.get(key, {})
        ok = z.get("status") == "optimal" and z.get("meets_spec")
        add(
            f"min damping {key.split('/')[1]} at N = 25 succeeds and meets the spec on 101 x 101",
            f"{z.get('status')}, meets spec {z.get('meets_spec')}, {_fmt(z.get('total'))} s" if z else "",
            ok if z else None,
        )
    z = d.get("100/0.1", {})
    add(
        "min damping 0.1 at N = 100 in under 5 s",
        f"{z['total']:.3g} s" if "total" in z else "",
        z.get("total", 99) < 5 if z else None,
    )
    c = data.get("crossover", {}).get("random 20", {}).get("nlp", {})
    add(
        "random n = 20, N = 25 by the NLP in under 3 s",
        f"{c['total']:.3g} s" if "total" in c else "",
        c.get("total", 99) < 3 if c else None,
    )
    return "| target | measured | verdict |\n|---|---|---|\n" + "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--out", default=str(HERE / "NLP.md"))
    args = ap.parse_args()
    import mecc_nlp

    stamp = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    parts, data = [], {}
    for title, fn, key in (
        ("1. RPV full state: N scaling", section_n, "n"),
        ("2. Damping-constrained designs (the NLP)", section_damping, "damping"),
        ("3. The crossover in the number of states (N = 25)", section_crossover, "crossover"),
    ):
        print(title, file=sys.stderr, flush=True)
        text, data[key] = fn(args)
        parts.append(f"## {title}\n\n{text}\n")
    parts.append("## 4. Issue 15's targets (from the tables above)\n\n" + targets(data) + "\n")
    head = (
        "# The full-space NLP against the other methods\n\n"
        f"{stamp}; mecc_nlp {mecc_nlp.__version__}, Python {platform.python_version()}, {platform.machine()}; "
        "`python benchmarks/nlp.py" + (" --quick" if args.quick else "") + "`. Each figure from a fresh process; "
        "times in seconds of the whole design call (start search, solve, checks, post-check, envelope cost).\n"
    )
    Path(args.out).write_text(head + "\n" + "\n".join(parts))
    Path(args.out).with_suffix(".json").write_text(json.dumps(data, indent=1, default=str))
    print(Path(args.out).read_text())


if __name__ == "__main__":
    main()
