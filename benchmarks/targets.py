"""Issue 7's performance targets, judged from the measurements of benchmarks/scaling.py.

    python benchmarks/targets.py [benchmarks/RESULTS.json]

Prints a Markdown table (target, measured, met or not) and returns it to
``scaling.py``, which appends it to RESULTS.md. Reads only the JSON the
measurements wrote: nothing is re-measured or hard-coded here.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(str(k), d.get(k) if not isinstance(k, str) else None)
    return d


def _fmt(v, unit="s"):
    return "not measured" if v is None else f"{v:.3g} {unit}"


def table(data: dict) -> str:
    rows = []

    def add(target, measured, met):
        if target.startswith("("):  # for comparison only, not a target
            verdict = "(comparison)"
        else:
            verdict = "not measured" if met is None else ("met" if met else "**not met**")
        rows.append(f"| {target} | {measured} | {verdict} |")

    n = data.get("n", {})
    red100, grad100, nlp100 = (_get(n, 100, m) or {} for m in ("reduced", "gradient", "nlp"))
    if "total" in red100:
        core = sum(red100.get(k, 0.0) for k in ("build", "start", "solve", "postcheck"))
        add(
            "N = 100 full state: build + solve + post-check <= 0.1 s (default method)",
            f"{core:.3g} s (start {red100.get('start', 0):.3g} + solve {red100.get('solve', 0):.3g} + post-check "
            f"{red100.get('postcheck', 0):.3g}); whole design call with envelope cost and verification "
            f"{red100['total']:.3g} s",
            core <= 0.1,
        )
    if "total" in red100 and "total" in grad100:
        ratio = grad100["total"] / red100["total"]
        add("N = 100: at least 5 x faster than the gradient method (same run)", f"{ratio:.3g} x", ratio >= 5)
    if "total" in nlp100 and "total" in grad100:
        ratio = grad100["total"] / nlp100["total"]
        add("(the full-space NLP alone, for comparison)", f"{ratio:.3g} x", ratio >= 5)
    builds = {int(k): v.get("nlp", {}).get("build") for k, v in n.items() if "build" in v.get("nlp", {})}
    reds = {int(k): v.get("reduced", {}).get("build", 0.0) for k, v in n.items() if "total" in v.get("reduced", {})}
    if reds:
        hi = max(reds)
        add(
            "Building costs about the same for N = 4 and N = 10,000 (default method)",
            f"the reduced method has no build step (0 s up to N = {hi:,}: nothing is generated per N)",
            max(reds.values()) == 0.0 and hi >= 10_000,
        )
    if builds:
        lo, hi = min(builds), max(builds)
        add(
            f"(the full-space NLP's build, largest N measured {hi:,})",
            f"{builds[lo]:.3g} s at N = {lo:,}, {builds[hi]:.3g} s at N = {hi:,}: linear in N (CasADi's "
            "derivative and sparsity generation for N (p + n(n+1)/2) variables; the Python graph is mapped)",
            None,
        )
    red10k = _get(n, 10_000, "reduced") or {}
    if "total" in red10k:
        add("N = 10,000: <= 20 s", _fmt(red10k["total"]), red10k["total"] <= 20)
        add("N = 10,000: <= 2 GiB peak memory", _fmt(red10k["rss_mb"], "MB"), red10k["rss_mb"] <= 2048)
    nlp10k = _get(n, 10_000, "nlp") or {}
    if nlp10k:
        add("(the full-space NLP at N = 10,000)", nlp10k.get("stopped") or _fmt(nlp10k.get("total")), None)
    pc = data.get("postcheck", {})
    t6 = pc.get("1000000", pc.get(1_000_000))
    add("post-check of 10^6 points <= 3 s", _fmt(t6), None if t6 is None else t6 <= 3)
    rep = _get(data, "end", "reproduce")
    add("reproduce <= 5 s after imports", _fmt(rep), None if rep is None else rep <= 5)
    return "| target | measured | verdict |\n|---|---|---|\n" + "\n".join(rows)


def main() -> None:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).with_name("RESULTS.json"))
    print(table(json.loads(path.read_text())))


if __name__ == "__main__":
    main()
