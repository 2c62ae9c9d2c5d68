"""Convergence study: design cost and envelope cost against N, per point rule.

The paper's Table 1 extended by the quantity it could not compute: for each rule
(uniform grid, Gauss-Legendre, Sobol) and each N, the design cost (the weighted
sum at the design points that the design minimises) and the envelope cost of the
resulting gain (the expected cost over the continuous envelope under the
scenario's density, :func:`mecc_nlp.analysis.postcheck.envelope_cost`), with the gains and
the time.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from mecc_nlp.driver import design
from mecc_nlp.errors import MeccWarning, ProblemError
from mecc_nlp.model.scenario import build
from mecc_nlp.report.schema import SCHEMA_VERSION
from mecc_nlp.report.text import atomic_write, markdown_table, progress_bar, strict_json, table


def study(
    module: ModuleType,
    rules: Sequence[str],
    Ns: Sequence[int],
    *,
    method: str | None = None,
    progress: bool = False,
    **scenario_options: Any,
) -> list[dict]:
    """Design for every rule and N; one record each (rules whose N does not fit are recorded as skipped)."""
    rows: list[dict] = []
    started, total = time.perf_counter(), len(rules) * len(Ns)
    for rule in rules:
        for N in Ns:
            progress_bar(len(rows), total, started, progress, "convergence ")
            t = time.perf_counter()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", MeccWarning)
                    problem = build(module, points=N, rule=rule, **scenario_options)
            except ProblemError as exc:  # e.g. a tensor rule and an N that is no square
                rows.append({"schema_version": SCHEMA_VERSION, "rule": rule, "N": N, "skipped": str(exc)})
                continue
            res = design(problem, method=method)
            ec = res.envelope_cost
            rows.append(
                {
                    "schema_version": SCHEMA_VERSION,  # mecc_nlp/schemas/convergence.schema.json
                    "rule": rule,
                    "N": N,
                    "status": res.status,
                    "success": bool(res.success),
                    "design_cost": float(res.fun) if np.isfinite(res.fun) else None,
                    "envelope_cost": float(ec.value) if ec is not None and np.isfinite(ec.value) else None,
                    "envelope_cost_error": float(ec.error) if ec is not None and np.isfinite(ec.error) else None,
                    "gain": None if res.gain is None else res.gain.tolist(),
                    "time_s": time.perf_counter() - t,
                }
            )
            if not np.isfinite(res.fun):  # JSON has no inf: null, and why
                rows[-1]["design_cost_note"] = "no finite cost: a design point is not stabilized"
    progress_bar(len(rows), total, started, progress, "convergence ")
    best = [r["envelope_cost"] for r in rows if r.get("envelope_cost") is not None and r["success"]]
    ref = min(best) if best else None
    for r in rows:
        if ref and r.get("envelope_cost") is not None:
            r["vs_best"] = r["envelope_cost"] / ref - 1.0
    return rows


def text_rows(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The table's header and rows (strings) of the study's records."""
    head = ["rule", "N", "status", "design cost", "envelope cost", "+-", "vs best %", "s", "gain"]
    out = []
    for r in rows:
        if "skipped" in r:
            out.append([r["rule"], str(r["N"]), "skipped", "", "", "", "", "", r["skipped"][:60]])
            continue
        env = "inf" if r["envelope_cost"] is None else f"{r['envelope_cost']:,.3f}"
        err = "" if r["envelope_cost_error"] is None else f"{r['envelope_cost_error']:.1g}"
        vs = f"{100 * r['vs_best']:+.4f}" if "vs_best" in r else ""
        gain = "" if r["gain"] is None else ", ".join(f"{g:.4g}" for g in np.ravel(r["gain"]))  # None: no gain found
        design = "inf" if r["design_cost"] is None else f"{r['design_cost']:,.3f}"
        out.append([r["rule"], str(r["N"]), r["status"], design, env, err, vs, f"{r['time_s']:.2f}", gain])
    return head, out


def terminal(rows: list[dict]) -> str:
    """The study's records as a text table for the terminal."""
    return table(*text_rows(rows))


def write(rows: list[dict], out_dir: str | os.PathLike, *, figures: bool = True) -> list[Path]:
    """Write ``convergence.md``, ``.json`` and (``figures``) ``.png`` to ``out_dir``; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    head, body = text_rows(rows)
    paths = [out / "convergence.md", out / "convergence.json"]
    atomic_write(paths[0], "# Convergence study\n\n" + markdown_table(head, body) + "\n")
    atomic_write(paths[1], strict_json(rows, indent=2))
    if figures:
        from mecc_nlp.report.plots import convergence

        paths.append(Path(convergence(rows, out / "convergence.png")))
    return paths
