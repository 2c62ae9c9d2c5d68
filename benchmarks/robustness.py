"""Robustness of the RPV designs (issue 18, item 4); writes benchmarks/ROBUSTNESS.md and ROBUSTNESS.json.

    python benchmarks/robustness.py [--points 25] [--structures all|full] [--gammas 2,1.5]

For full state and every structure of the paper's Table 3, the N-point design (``method="auto"``)
and, beside it, the nominal LQR (full state):

- the worst stability margins at the aileron input over the 101 x 101 envelope grid
  (``mecc_nlp.envelope_margins``; lower and upper gain margins, phase and delay margins, disk
  margin, peak input sensitivity) and where;
- the continuous-envelope certificate (``mecc_nlp.certify``): certified or not, cells, time;
- the design with the input-sensitivity bound ``max_sensitivity = gamma`` at its design points
  (the full-space NLP, the only method that takes it) against the unconstrained one: cost, the
  design points' worst peak, the envelope's worst peak and margins.

Timings are of one run on this machine (shared and noisy). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def margins_row(p, C, grid=None):
    """The worst margins of gain C over the post-check grid (over its stable points), as a dict."""
    from mecc_nlp import Spec, postcheck

    t = time.perf_counter()
    pc = postcheck(p, C, grid=grid, spec=Spec(gain_margin_db=6, phase_margin_deg=45))
    em = pc.margins
    out = {"seconds": time.perf_counter() - t, "unstable_fraction": float(pc.unstable_fraction)}
    for kind in ("gain_lower_db", "gain_upper_db", "phase_deg", "delay", "disk_loop", "sensitivity_peak"):
        v = em.worst[kind][0]
        out[kind] = None if v is None else float(v)
        out[kind + "_at"] = em.where(kind) if v is not None and np.isfinite(v) else ""
        out[kind + "_w"] = (em.frequency or {}).get(kind)
    return out


def certificate_row(p, C):
    from mecc_nlp import certify

    cert = certify(p, C)
    return {
        "certified": bool(cert.certified),
        "rigorous": bool(cert.rigorous),
        "cells": int(cert.cells),
        "seconds": float(cert.seconds),
        "text": cert.describe(limit=2),
        "uncertified": len(cert.uncertified_cells),
        "unstable": len(cert.unstable_cells),
        "first_unstable": cert.unstable_cells[0].box(cert.units) if cert.unstable_cells else None,
    }


def fmt(v, unit="", digits=4):
    if v is None:
        return "-"
    if not np.isfinite(v):
        return "none (inf)"
    return f"{v:.{digits}g}{unit}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=25)
    ap.add_argument("--structures", choices=["all", "full"], default="all")
    ap.add_argument("--gammas", default="2,1.5", help="sensitivity bounds to design with, comma separated")
    ap.add_argument("--out", default=str(HERE / "ROBUSTNESS.md"))
    args = ap.parse_args()
    gammas = [float(g) for g in args.gammas.split(",") if g.strip()]

    from mecc_nlp import MeccWarning, design
    from mecc_nlp.analysis.sensitivity import sensitivity_peaks
    from mecc_nlp.scenarios import rpv_lateral
    from mecc_nlp.studies.baseline import nominal_lqr

    warnings.simplefilter("ignore", MeccWarning)
    t_all = time.perf_counter()
    structures = ["v,p,r,phi,delta_a"] + (list(rpv_lateral.PAPER_TABLE3) if args.structures == "all" else [])
    rows, sens_rows = [], []

    p_full = rpv_lateral.problem(points=args.points)
    lqr = nominal_lqr(p_full)
    row = {"design": "nominal LQR (full state)", "cost": None, "status": lqr.status}
    row.update(margins_row(p_full, lqr.judged_gain))
    row["certificate"] = certificate_row(p_full, lqr.judged_gain)
    # the LQR's own point: its classical guarantee (gain margin infinite up, -6 dB down, 60 deg)
    from mecc_nlp.analysis.margins import margins_at

    at = margins_at(p_full, lqr.judged_gain, rpv_lateral.nominal_w()[None, :])
    row["at_nominal"] = {
        "gain_lower_db": float(at.gain_lower_db[0]),
        "gain_upper_db": float(at.gain_upper_db[0]),
        "phase_deg": float(at.phase_deg[0]),
    }
    rows.append(row)
    print(f"LQR: {row['unstable_fraction']:.3%} unstable, PM {row['phase_deg']}", file=sys.stderr)

    for fb in structures:
        p = rpv_lateral.problem(points=args.points, feedback=fb)
        t = time.perf_counter()
        res = design(p)
        seconds = time.perf_counter() - t
        row = {"design": fb, "cost": float(res.fun), "status": res.status, "method": res.method, "design_s": seconds}
        row.update(margins_row(p, res.gain))
        row["certificate"] = certificate_row(p, res.gain)
        rows.append(row)
        peaks, _ = sensitivity_peaks(p, res.gain)
        base = {"design": fb, "gamma": None, "cost": float(res.fun), "status": res.status, "seconds": seconds}
        base["point_peak"] = float(peaks.max())
        base.update({k: row[k] for k in ("sensitivity_peak", "gain_lower_db", "gain_upper_db", "phase_deg")})
        sens_rows.append(base)
        print(f"{fb}: J {res.fun:,.1f} PM {row['phase_deg']:.4g} peak {base['point_peak']:.4g}", file=sys.stderr)
        for g in gammas:
            t = time.perf_counter()
            con = design(p, options={"max_sensitivity": g})
            s = time.perf_counter() - t
            r = {"design": fb, "gamma": g, "cost": float(con.fun), "status": con.status, "seconds": s}
            r["method"] = con.method
            if con.gain is not None and np.isfinite(con.fun):
                pk, _ = sensitivity_peaks(p, con.gain)
                r["point_peak"] = float(pk.max())
                m = margins_row(p, con.gain)
                r.update({k: m[k] for k in ("sensitivity_peak", "gain_lower_db", "gain_upper_db", "phase_deg")})
            sens_rows.append(r)
            print(f"  gamma {g}: J {con.fun:,.1f} {con.status} {s:.1f} s", file=sys.stderr)

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = [
        f"# Robustness of the RPV designs (N = {args.points})",
        "",
        f"Command: `python benchmarks/robustness.py {' '.join(sys.argv[1:])}`; {stamp}; took "
        f"{time.perf_counter() - t_all:.0f} s. Margins at the aileron input over the 101 x 101 envelope grid "
        "(worst point; over the stable points where the loop is unstable somewhere), the continuous-envelope "
        "certificate (rigorous: affine family, monotone envelope map), and designs with the input-sensitivity "
        "bound at the design points (the full-space NLP).",
        "",
        "## Margins and certificate",
        "",
        "| design | J | unstable on grid | lower GM (where) | upper GM | phase margin (where) | delay margin "
        "| disk margin | peak input sensitivity (where) | certificate |",
        "|---|---:|---:|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c = r["certificate"]
        cert = f"{'certified' if c['certified'] else 'NOT certified'}, {c['cells']:,} cells, {c['seconds']:.1f} s"
        if c["unstable"]:
            cert += f": unstable in the cell {c['first_unstable']}"
        elif not c["certified"]:
            cert += f": {c['uncertified']:,} cells left unproved at the budget"
        out.append(
            f"| {r['design']} | {fmt(r['cost'], '', 7)} | {100 * r['unstable_fraction']:.3g} % "
            f"| {fmt(r['gain_lower_db'], ' dB')} ({r['gain_lower_db_at']}) | {fmt(r['gain_upper_db'], ' dB')} "
            f"| {fmt(r['phase_deg'], ' deg')} ({r['phase_deg_at']}) | {fmt(r['delay'], ' s')} "
            f"| {fmt(r['disk_loop'])} | {fmt(r['sensitivity_peak'])} ({r['sensitivity_peak_at']}) | {cert} |"
        )
    lq = rows[0]["at_nominal"]
    out += [
        "",
        "The nominal LQR at its own design point (400 kt, 25,000 ft): lower gain margin "
        f"{fmt(lq['gain_lower_db'], ' dB')}, upper {fmt(lq['gain_upper_db'], ' dB')}, "
        f"phase margin {fmt(lq['phase_deg'], ' deg')} (an LQR's "
        "guarantee there: at least 6 dB down, infinite up, 60 deg).",
        "",
        "## The input-sensitivity bound (max_sensitivity = gamma at the design points)",
        "",
        "| fed back | gamma | status | J | over unconstrained | design points' peak | envelope peak "
        "| lower GM | upper GM | phase margin | s |",
        "|---|---:|---|---:|---:|---:|---:|---|---|---|---:|",
    ]
    free = {r["design"]: r["cost"] for r in sens_rows if r["gamma"] is None}
    for r in sens_rows:
        over = "" if r["gamma"] is None else f"{100 * (r['cost'] / free[r['design']] - 1):+.2f} %"
        out.append(
            f"| {r['design']} | {fmt(r['gamma'])} | {r['status']} | {fmt(r['cost'], '', 7)} | {over} "
            f"| {fmt(r.get('point_peak'))} | {fmt(r.get('sensitivity_peak'))} | {fmt(r.get('gain_lower_db'), ' dB')} "
            f"| {fmt(r.get('gain_upper_db'), ' dB')} | {fmt(r.get('phase_deg'), ' deg')} | {r['seconds']:.2f} |"
        )
    Path(args.out).write_text("\n".join(out) + "\n", encoding="utf-8")
    Path(args.out).with_suffix(".json").write_text(
        json.dumps({"margins": rows, "sensitivity": sens_rows}, indent=1, default=str), encoding="utf-8"
    )
    print("\n".join(out))


if __name__ == "__main__":
    main()
