"""Issue 7's performance targets, judged from the measurements of benchmarks/scaling.py
(for the default method, the full-space NLP since issue 15, and for the reduced method).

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
    grad100 = _get(n, 100, "gradient") or {}
    # issue 7's targets were set for the default method; since issue 15 that is the full-space NLP
    # (method="auto" on the RPV), and the reduced method is judged beside it
    for method, label in (("nlp", "the NLP, the default"), ("reduced", "the reduced method")):
        r100 = _get(n, 100, method) or {}
        if "total" in r100:
            core = sum(r100.get(k, 0.0) for k in ("build", "start", "solve", "postcheck"))
            add(
                f"N = 100 full state: build + solve + post-check <= 0.1 s ({label})",
                f"{core:.3g} s (build {r100.get('build', 0):.3g} + start {r100.get('start', 0):.3g} + solve "
                f"{r100.get('solve', 0):.3g} + post-check {r100.get('postcheck', 0):.3g}); whole design call with "
                f"envelope cost and verification {r100['total']:.3g} s",
                core <= 0.1,
            )
        if "total" in r100 and "total" in grad100:
            ratio = grad100["total"] / r100["total"]
            target = f"N = 100: at least 5 x faster than the gradient method, same run ({label})"
            add(target, f"{ratio:.3g} x", ratio >= 5)
    builds = {int(k): v.get("nlp", {}).get("build") for k, v in n.items() if "build" in v.get("nlp", {})}
    if builds:
        lo, hi = min(builds), max(builds)
        add(
            "Building costs about the same for N = 4 and N = 10,000 (the NLP, the default)",
            f"{builds[lo]:.3g} s at N = {lo:,}, {builds[hi]:.3g} s at N = {hi:,}: linear in N (the sparsity "
            "patterns and Ipopt's set-up for N per-point blocks; once per process and N, then cached)",
            builds[hi] <= 10 * max(builds[lo], 0.01) and hi >= 10_000,
        )
    reds = {int(k): v.get("reduced", {}).get("build", 0.0) for k, v in n.items() if "total" in v.get("reduced", {})}
    if reds:
        hi = max(reds)
        add(
            "Building costs about the same for N = 4 and N = 10,000 (the reduced method)",
            f"no build step (0 s up to N = {hi:,}: nothing is generated per N)",
            max(reds.values()) == 0.0 and hi >= 10_000,
        )
    for method, label in (("nlp", "the NLP, the default"), ("reduced", "the reduced method")):
        r10k = _get(n, 10_000, method) or {}
        if "total" in r10k:
            add(f"N = 10,000: <= 20 s ({label})", _fmt(r10k["total"]), r10k["total"] <= 20)
            add(f"N = 10,000: <= 2 GiB peak memory ({label})", _fmt(r10k["rss_mb"], "MB"), r10k["rss_mb"] <= 2048)
        elif r10k:
            add(f"N = 10,000 ({label})", r10k.get("stopped", "not measured"), False)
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
