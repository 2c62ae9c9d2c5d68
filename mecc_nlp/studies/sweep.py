"""Sweeps: every combination of measured states, designed in parallel, resumable.

``mecc-nlp sweep SCENARIO --states v,p,r,phi,delta_a`` designs every non-empty
subset of the states (31 for five; the paper's Table 3 generalised) plus any
structures given explicitly, on a process pool. Each finished design is appended
to ``DIR/results.jsonl`` as one line, flushed to disk at once, so an interrupted
sweep loses nothing that finished; running the same command again with the same
DIR skips what is done. The final table, sorted by cost, is written atomically
as ``DIR/table.md`` and ``DIR/table.csv``. A structure that cannot stabilize is
a row with its verdict; a design that raises is a row with its error; neither
stops the others.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import os
import sys
import time
import traceback
import warnings
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

from mecc_nlp.errors import MeccWarning, OptionError, ProblemError
from mecc_nlp.report.text import atomic_write, markdown_table, progress_bar, table


def structures(states: Sequence[str], explicit: Sequence[str] = ()) -> list[str]:
    """Every non-empty subset of ``states`` (by size, then in the given order), then ``explicit``."""
    states = [s.strip() for s in states if s.strip()]
    if not states and not explicit:
        raise ProblemError("a sweep needs states to combine (--states) or structures (--structures)")
    if len(set(states)) != len(states):
        raise ProblemError(f"--states names a state twice: {states}")
    out = [",".join(c) for k in range(1, len(states) + 1) for c in itertools.combinations(states, k)]
    for s in explicit:
        s = ",".join(x.strip() for x in s.split(",") if x.strip())
        if s and s not in out:
            out.append(s)
    return out


def _key(scenario: str, feedback: str, scenario_options: dict, design_options: dict) -> str:
    blob = json.dumps([scenario, feedback, scenario_options, design_options], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def run_one(scenario: str, feedback: str, scenario_options: dict, design_options: dict) -> dict:
    """Design one structure and return its record (never raises: errors are recorded)."""
    from mecc_nlp.driver import design
    from mecc_nlp.model.scenario import build, load

    t = time.perf_counter()
    rec = {"key": _key(scenario, feedback, scenario_options, design_options), "structure": feedback}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeccWarning)
            problem = build(load(scenario), feedback=feedback, **scenario_options)
        res = design(problem, **design_options)
        pc = res.postcheck
        ec = res.envelope_cost
        rec.update(
            status=res.status,
            success=bool(res.success),
            message=res.message,
            cost=float(res.fun) if np.isfinite(res.fun) else None,
            envelope_cost=float(ec.value) if ec is not None and np.isfinite(ec.value) else None,
            gain=None if res.status == "not_stabilizing" else res.gain.tolist(),
            gain_columns=list(problem.output_names),
            max_real_eig=None if pc is None else pc.max_real_eig,
            min_damping=None if pc is None else pc.min_damping,
            meets_spec=None if pc is None else pc.meets_spec,
            iterations=int(res.nit),
        )
    except Exception as exc:  # one failing combination never stops the others
        rec.update(
            status="error",
            success=False,
            message=f"{type(exc).__name__}: {exc}",
            traceback=traceback.format_exc(limit=5),
        )
    rec["time_s"] = time.perf_counter() - t
    return rec


def read_records(path: Path) -> dict[str, dict]:
    """Completed records by key; a torn last line (an interrupted write) is ignored."""
    done: dict[str, dict] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if isinstance(rec, dict) and "key" in rec:
                done[rec["key"]] = rec
    return done


def _append(path: Path, rec: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(rec, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _order(rec: dict):
    cost = rec.get("cost")
    return (cost is None, cost if cost is not None else 0.0, rec["structure"])


def table_rows(records: list[dict]) -> tuple[list[str], list[list[str]]]:
    head = ["structure", "status", "cost", "envelope cost", "max Re(eig)", "gain", "s"]
    rows = []
    for r in sorted(records, key=_order):
        gain = "" if not r.get("gain") else ", ".join(f"{g:.4g}" for g in np.ravel(r["gain"]))
        verdict = r["status"] if r.get("success") or r["status"] == "error" else f"{r['status']}: {r['message'][:70]}"
        rows.append(
            [
                r["structure"],
                verdict if r["status"] != "error" else f"error: {r['message'][:70]}",
                "" if r.get("cost") is None else f"{r['cost']:,.2f}",
                "" if r.get("envelope_cost") is None else f"{r['envelope_cost']:,.2f}",
                "" if r.get("max_real_eig") is None else f"{r['max_real_eig']:+.4g}",
                gain,
                f"{r.get('time_s', 0):.2f}",
            ]
        )
    return head, rows


def sweep(
    scenario: str,
    feedbacks: Sequence[str],
    out_dir: str | os.PathLike,
    *,
    scenario_options: dict | None = None,
    design_options: dict | None = None,
    jobs: int | None = None,
    progress: bool | None = None,
    executor: str | None = None,
    scheduler: str | None = None,
) -> list[dict]:
    """Design every structure in ``feedbacks`` (resuming from ``out_dir``); return all records.

    Parameters
    ----------
    scenario : str
        A scenario's short name or file path (loaded in every worker).
    feedbacks : sequence of str
        The structures, e.g. from :func:`structures`.
    out_dir : path
        Where ``results.jsonl``, ``table.md`` and ``table.csv`` go.
    scenario_options, design_options : dict, optional
        Passed to the scenario's ``problem`` and to :func:`mecc_nlp.design`.
    jobs : int, optional
        Worker processes (default: the number of cores); 1 runs in this process.
    progress : bool, optional
        A progress bar on standard error (default: when it is a terminal).
    executor : {"process", "dask"}, optional
        A local process pool (default) or a Dask distributed cluster: the one at
        ``scheduler`` (its workers need mecc_nlp installed, and the scenario file
        at the same path when a path is given), or, without an address, a local
        cluster of ``jobs`` single-threaded worker processes started for the sweep.
    """
    jobs = (os.cpu_count() or 1) if jobs is None else int(jobs)
    if jobs < 1:
        raise OptionError(f"--jobs must be at least 1; got {jobs}")
    executor = "process" if executor is None else executor
    if executor not in ("process", "dask"):
        raise OptionError(f"unknown executor {executor!r}; choose one of: process, dask")
    if scheduler is not None and executor != "dask":
        raise OptionError("--scheduler goes with --executor dask")
    scenario_options = dict(scenario_options or {})
    design_options = dict(design_options or {})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "results.jsonl"
    done = read_records(log)
    wanted = {_key(scenario, fb, scenario_options, design_options): fb for fb in feedbacks}
    todo = [(k, fb) for k, fb in wanted.items() if k not in done]
    show = sys.stderr.isatty() if progress is None else progress
    started = time.perf_counter()
    total, finished = len(wanted), len(wanted) - len(todo)
    progress_bar(finished, total, started, show)
    if jobs == 1 and executor == "process":
        for _, fb in todo:
            rec = run_one(scenario, fb, scenario_options, design_options)
            _append(log, rec)
            done[rec["key"]] = rec
            finished += 1
            progress_bar(finished, total, started, show)
    elif todo:
        pool, closers = _executor(executor, jobs, scheduler)
        pending: set = set()
        try:
            pending = {pool.submit(run_one, scenario, fb, scenario_options, design_options) for _, fb in todo}
            while pending:
                complete, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in complete:
                    rec = fut.result()
                    _append(log, rec)
                    done[rec["key"]] = rec
                    finished += 1
                    progress_bar(finished, total, started, show)
        finally:  # on Ctrl-C: drop what has not started; what finished is on disk
            for fut in pending:
                fut.cancel()
            pool.shutdown(wait=False)
            for close in closers:
                close()
    records = [done[k] for k in wanted]
    write_table(records, out)
    return records


def _executor(kind: str, jobs: int, scheduler: str | None):
    """A concurrent.futures executor and what to close after it."""
    if kind == "process":
        return ProcessPoolExecutor(max_workers=jobs), []
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise OptionError("the dask executor needs the extra: pip install 'mecc-nlp[dask]'") from None
    if scheduler:
        client = Client(scheduler)
        return client.get_executor(), [client.close]
    cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    return client.get_executor(), [client.close, cluster.close]


def write_table(records: list[dict], out: Path) -> None:
    head, rows = table_rows(records)
    atomic_write(out / "table.md", markdown_table(head, rows) + "\n")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["structure", "status", "success", "cost", "envelope_cost", "max_real_eig", "gain", "time_s", "message"])
    for r in sorted(records, key=_order):
        w.writerow(
            [
                r["structure"],
                r["status"],
                r.get("success"),
                r.get("cost"),
                r.get("envelope_cost"),
                r.get("max_real_eig"),
                json.dumps(r.get("gain")),
                f"{r.get('time_s', 0):.3f}",
                r.get("message", ""),
            ]
        )
    atomic_write(out / "table.csv", buf.getvalue())


def terminal(records: list[dict]) -> str:
    return table(*table_rows(records))
