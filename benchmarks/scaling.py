"""Performance of the three methods, side by side in one run; writes benchmarks/RESULTS.md.

    python benchmarks/scaling.py [--quick] [--timeout S] [--out benchmarks/RESULTS.md]

Sections (issue 7):

1. N scaling on the RPV, full state: N = 4, 25, 100, 400, 2,500, 10,000, the
   reduced-space method, the full-space NLP and the gradient method, each in a
   fresh process after a warm-up design (imports, first calls), medians of
   repeated runs: build, start search, solve, post-check (101 x 101 grid),
   envelope cost and verification, iterations, peak memory (the process's
   maximum resident set), cost, and the ratio of the gradient method's total
   time to each method's.
2. Plant size: seeded random families with n = 5, 10, 20, 40 states, 2
   inputs, 3 outputs, N = 25, the same figures.
3. Post-check throughput: closed-loop eigenvalues over 10^6 envelope points.
4. End to end: ``reproduce`` (Tables 1-3 with figures) and the 31-structure
   sweep with 1 and 2 jobs.
5. The floor: the linear algebra one design needs at the reduced method's
   iteration count on the full point set (one batched eigendecomposition and
   the 2 + 2p batched Lyapunov solves per Newton iteration), timed alone; the
   iterations of its first solve on a 25-point subset (N >= 100) are not
   counted. For the gradient method: its evaluations times 2N scipy Lyapunov
   solves.

A measurement that exceeds ``--timeout`` seconds is stopped and reported as
such. ``--quick`` runs a subset (N up to 400, n up to 20, one repeat) for a
smoke test. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

N_VALUES = (4, 25, 100, 400, 2_500, 10_000)
SIZES = (5, 10, 20, 40)
METHODS = ("reduced", "nlp", "gradient")
MEMORY_LIMIT_GB = 12.0


# ------------------------------------------------------------------ the worker (one process per measurement)


def _rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def random_family(n: int, m: int = 2, mp: int = 3, N: int = 25, seed: int = 0, full_state: bool = False):
    """A seeded random plant family, stable at w = 0, with two parameters over a 5 x 5 grid
    (``full_state``: H = I instead of a random mp x n output matrix, the same A and B)."""
    import numpy as np

    from mecc_nlp import Affine, Plant, PointSet, Problem, uniform_grid

    rng = np.random.default_rng(seed + 1000 * n)
    A0 = rng.standard_normal((n, n)) / np.sqrt(n)
    A0 -= (np.linalg.eigvals(A0).real.max() + 0.3) * np.eye(n)
    A1, A2 = (0.3 * rng.standard_normal((n, n)) / np.sqrt(n) for _ in range(2))
    B = rng.standard_normal((n, m))
    H = rng.standard_normal((mp, n))
    if full_state:
        H = np.eye(n)
    side = int(round(N**0.5))
    grid = uniform_grid([(-1.0, 1.0), (-1.0, 1.0)], [side, side])
    pts = PointSet(grid)
    name = f"random {'full-state ' if full_state else ''}n={n}"
    return Problem(Plant(Affine(A0, A1, A2), B, H), np.eye(n), np.eye(m), np.eye(n), pts, name=name)


def full_state_family(n: int, m: int = 2, N: int = 25, seed: int = 0):
    """The random family of :func:`random_family` with every state fed back (H = I)."""
    return random_family(n, m, 3, N, seed, full_state=True)


def _problem(spec: dict):
    import warnings

    from mecc_nlp import MeccWarning
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        if spec["kind"] == "rpv":
            return rpv_lateral.problem(points=spec["N"])
        if spec["kind"] == "full":
            return full_state_family(spec["n"], N=spec["N"])
        return random_family(spec["n"], N=spec["N"])


def worker(spec: dict) -> dict:
    """One method on one problem: warm up, then ``repeat`` timed designs."""
    import resource

    import numpy as np

    # a measurement that would need more than MEMORY_LIMIT_GB fails (reported) instead of
    # pushing the shared machine into swap
    limit = int(MEMORY_LIMIT_GB * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    from mecc_nlp import design

    warm = _problem(dict(spec, N=4))
    options = dict(spec.get("options") or {}) or None
    if options and "spec_min_damping" in options:  # the post-check's specification (not JSON-able as an object)
        from mecc_nlp import Spec

        options["spec"] = Spec(min_damping=options.pop("spec_min_damping"))
    design(warm, method=spec["method"], options=options)
    base_rss = _rss_mb()
    problem = _problem(spec)
    runs = []
    for _ in range(spec["repeat"]):
        t = time.perf_counter()
        res = design(problem, method=spec["method"], options=options)
        total = time.perf_counter() - t
        runs.append({"total": total, **res.timings, "nit": res.nit, "status": res.status, "cost": res.fun})
    keys = [k for k in runs[0] if k not in ("status", "cost", "nit")]
    out = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in keys}
    out.update(first=runs[0]["total"], nit=runs[-1]["nit"], status=runs[-1]["status"], cost=float(runs[-1]["cost"]))
    out.update(method_ran=res.method, choice=res.choice)
    if res.postcheck is not None:
        out["meets_spec"] = bool(res.postcheck.meets_spec)
        out["postcheck_points"] = int(res.postcheck.n_points)
    if res.method == "nlp":
        out["rounds"] = [
            {k: r.get(k) for k in ("stage", "status", "iter", "points", "seconds")}
            for r in res.solver_stats.get("rounds", [])
        ]
    out.update(rss_mb=_rss_mb(), base_rss_mb=base_rss, repeat=spec["repeat"])
    if spec["method"] == "reduced" and spec.get("floor"):
        out["floor"] = _floor_reduced(problem, res)
    if spec["method"] == "gradient" and spec.get("floor"):
        out["floor"] = _floor_gradient(problem, res)
    out["n_free"] = int(np.asarray(problem.mask).sum())
    return out


def _floor_reduced(problem, res) -> float:
    """Newton iterations x (one batched factorisation + the 2 + 2p solves of an iteration), timed alone."""
    import numpy as np

    from mecc_nlp.lq.lyapunov import EigLyapunov

    Ac = problem.closed_loop(res.gain)
    p = int(np.asarray(problem.mask).sum())
    n = problem.n_states
    M = np.broadcast_to(np.eye(n), (p,) + Ac.shape).copy()
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        E = EigLyapunov(Ac)
        E.solve_transposed(np.eye(n))
        E.solve(np.eye(n))
        E.solve_transposed(M)
        E.solve(M)
        best = min(best, time.perf_counter() - t)
    return max(res.nit, 1) * best


def _floor_gradient(problem, res) -> float:
    """BFGS evaluations x 2N scipy Lyapunov solves (what eq. 13 needs), timed alone."""
    from scipy.linalg import solve_continuous_lyapunov

    Ac = problem.closed_loop(res.gain)
    k = min(Ac.shape[0], 200)
    t = time.perf_counter()
    for i in range(k):
        solve_continuous_lyapunov(Ac[i].T, -problem.Q)
        solve_continuous_lyapunov(Ac[i], -problem.X0)
    per_point = (time.perf_counter() - t) / k
    return res.solver_stats.get("nfev", res.nit) * per_point * Ac.shape[0]


def measure(spec: dict, timeout: float) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)]
    t = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"stopped": f"> {timeout:.0f} s"}
    if out.returncode != 0:
        tail = (out.stderr.strip().splitlines() or ["?"])[-1]
        return {"stopped": f"error: {tail[:80]}"}
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["wall"] = time.perf_counter() - t
    return res


# ------------------------------------------------------------------ tables


def _fmt(v, digits=3):
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    if v >= 100:
        return f"{v:,.0f}"
    return f"{v:.{digits}g}"


def _method_rows(results: dict, key_label: str) -> list[list[str]]:
    rows = []
    for key, by_method in results.items():
        grad = by_method.get("gradient", {})
        for method in METHODS:
            r = by_method.get(method)
            if r is None:
                continue
            if "stopped" in r:
                rows.append([str(key), method] + [""] * 9 + [r["stopped"]])
                continue
            post = sum(r.get(k, 0.0) for k in ("postcheck", "envelope_cost", "verify", "second_order"))
            ratio = grad["total"] / r["total"] if "total" in grad else None
            rows.append(
                [
                    str(key),
                    method,
                    _fmt(r.get("build", 0.0)),
                    _fmt(r.get("start", 0.0)),
                    _fmt(r.get("solve", 0.0)),
                    _fmt(post),
                    _fmt(r["total"]),
                    str(r["nit"]),
                    _fmt(r["rss_mb"]),
                    f"{r['cost']:,.6g}",
                    _fmt(ratio) if ratio else "",
                    r["status"] + (f" (median of {r['repeat']})" if r["repeat"] > 1 else ""),
                ]
            )
    return rows


HEAD = [
    "{key}",
    "method",
    "build s",
    "start s",
    "solve s",
    "checks s",
    "total s",
    "iterations",
    "peak MB",
    "cost",
    "gradient / this",
    "status",
]


def markdown(head, rows) -> str:
    from mecc_nlp.report.text import markdown_table

    return markdown_table(head, rows)


# ------------------------------------------------------------------ sections


def section_n(args) -> tuple[str, dict]:
    Ns = [N for N in N_VALUES if not args.quick or N <= 400]
    results: dict = {}
    for N in Ns:
        results[N] = {}
        for method in METHODS:
            repeat = 1 if args.quick else (5 if N <= 100 else 3 if N <= 400 else 1)
            spec = {"kind": "rpv", "N": N, "method": method, "repeat": repeat, "floor": True}
            print(f"  N = {N}, {method} ...", file=sys.stderr, flush=True)
            results[N][method] = measure(spec, args.timeout)
    rows = _method_rows(results, "N")
    text = markdown([h.format(key="N") for h in HEAD], rows)
    floor_rows = []
    for N, by in results.items():
        red, grad = by.get("reduced", {}), by.get("gradient", {})
        if "floor" in red:
            floor_rows.append(
                [
                    str(N),
                    _fmt(red["floor"]),
                    _fmt(red["solve"] / red["floor"]),
                    _fmt(red["total"] / red["floor"]),
                    _fmt(grad.get("floor")) if "floor" in grad else "",
                    _fmt(grad["solve"] / grad["floor"]) if "floor" in grad else "",
                ]
            )
    floor = markdown(
        ["N", "floor s (reduced)", "reduced solve / floor", "reduced total / floor", "floor s (gradient)",
         "gradient solve / floor"],
        floor_rows,
    )  # fmt: skip
    return text + "\n\nThe floor (section 5):\n\n" + floor, results


def section_size(args) -> tuple[str, dict]:
    sizes = [n for n in SIZES if not args.quick or n <= 20]
    results: dict = {}
    for n in sizes:
        results[n] = {}
        for method in METHODS:
            spec = {"kind": "random", "n": n, "N": 25, "method": method, "repeat": 1 if args.quick or n >= 20 else 3}
            print(f"  n = {n}, {method} ...", file=sys.stderr, flush=True)
            results[n][method] = measure(spec, args.timeout)
    return markdown([h.format(key="n") for h in HEAD], _method_rows(results, "n")), results


def section_postcheck(args) -> tuple[str, dict]:
    import warnings

    import numpy as np

    from mecc_nlp import MeccWarning, postcheck
    from mecc_nlp.scenarios import rpv_lateral

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)
        p = rpv_lateral.problem(points=25)
    C = np.array([rpv_lateral.PAPER_TABLE1[25][0]])
    postcheck(p, C, grid=101)  # warm
    rows, out = [], {}
    for side in (101, 1000) if not args.quick else (101, 500):
        times = []
        for _ in range(3):
            t = time.perf_counter()
            pc = postcheck(p, C, grid=side)
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        out[side * side] = med
        label = f"{side} x {side} = {side * side:,}"
        rows.append([label, _fmt(med), f"{side * side / med:,.0f}", f"{pc.max_real_eig:+.5f}"])
    return markdown(["grid", "time s (median of 3)", "points / s", "max Re(eig)"], rows), out


def section_end_to_end(args) -> tuple[str, dict]:
    import shutil
    import tempfile

    rows, out = [], {}
    tmp = Path(tempfile.mkdtemp(prefix="mecc_bench_"))
    code = (
        "import time, warnings; warnings.simplefilter('ignore');"
        "from mecc_nlp.scenarios import rpv_reproduce as reproduce; import matplotlib; matplotlib.use('Agg');"
        "import matplotlib.pyplot;"
        "t = time.perf_counter(); d = reproduce.compute(); reproduce.write(d, {out!r}, figures=True);"
        "print(time.perf_counter() - t)"
    )
    r = subprocess.run([sys.executable, "-c", code.format(out=str(tmp / "repro"))], capture_output=True, text=True)
    t_rep = float(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else float("nan")
    rows.append(["reproduce (Tables 1-3, figures), after imports", _fmt(t_rep)])
    out["reproduce"] = t_rep
    if not args.quick:
        for jobs in (1, 2):
            t = time.perf_counter()
            cmd = [sys.executable, "-m", "mecc_nlp.cli", "sweep", "rpv_lateral", "--states", "v,p,r,phi,delta_a"]
            cmd += ["--points", "25", "--jobs", str(jobs), "--out", str(tmp / f"sweep{jobs}"), "--quiet"]
            subprocess.run(cmd, capture_output=True, text=True)
            out[f"sweep_jobs{jobs}"] = time.perf_counter() - t
            rows.append([f"sweep of the 31 structures, --jobs {jobs} (whole command)", _fmt(out[f"sweep_jobs{jobs}"])])
    shutil.rmtree(tmp, ignore_errors=True)
    return markdown(["run", "wall time s"], rows), out


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--worker":
        print(json.dumps(worker(json.loads(sys.argv[2]))))
        return
    if len(sys.argv) > 1 and sys.argv[1] == "--targets-only":  # re-judge an existing RESULTS.md
        append_targets(Path(sys.argv[2]) if len(sys.argv) > 2 else HERE / "RESULTS.md")
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a subset, one repeat (smoke test)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per measurement before it is stopped")
    ap.add_argument("--out", default=str(HERE / "RESULTS.md"), help="the Markdown file to write")
    ap.add_argument("--sections", default="n,size,postcheck,end", help="comma-separated: n, size, postcheck, end")
    args = ap.parse_args()
    started = time.perf_counter()
    sections = {
        "n": ("1. N scaling on the RPV, full state feedback", section_n),
        "size": ("2. Plant size: random families, 2 inputs, 3 outputs, N = 25", section_size),
        "postcheck": ("3. Post-check throughput (RPV, closed-loop eigenvalues on a grid)", section_postcheck),
        "end": ("4. End to end", section_end_to_end),
    }
    parts, data = [], {}
    for key in args.sections.split(","):
        title, fn = sections[key]
        print(f"{title} ...", file=sys.stderr, flush=True)
        text, data[key] = fn(args)
        parts.append(f"## {title}\n\n{text}\n")
        print(f"\n## {title}\n\n{text}\n", flush=True)
    import mecc_nlp

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    header = (
        f"# Benchmark results\n\nCommand: `python benchmarks/scaling.py {' '.join(sys.argv[1:])}`; "
        f"{stamp}; mecc_nlp {mecc_nlp.__version__}, Python {platform.python_version()}, "
        f"{platform.machine()}, {__import__('os').cpu_count()} cores; took {time.perf_counter() - started:.0f} s.\n"
        "Times in seconds, medians where the status says so; 'checks' = post-check + envelope cost + "
        "verification (first and second order); 'peak MB' = the measuring process's maximum resident set "
        "(imports included).\n"
    )
    Path(args.out).write_text(header + "\n" + "\n".join(parts))
    (Path(args.out).with_suffix(".json")).write_text(json.dumps(data, indent=1, default=str))
    append_targets(Path(args.out))
    print(f"wrote {args.out}", file=sys.stderr)


def append_targets(md: Path) -> None:
    """Judge issue 7's targets from the JSON beside ``md`` and (re)write its Targets section."""
    sys.path.insert(0, str(HERE))
    import targets

    data = json.loads(md.with_suffix(".json").read_text())
    text = md.read_text().split("\n## Targets\n")[0].rstrip() + "\n"
    section = "\n## Targets\n\n" + targets.table(data) + "\n"
    md.write_text(text + section)
    print(section)


if __name__ == "__main__":
    main()
