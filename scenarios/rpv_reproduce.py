"""Tables 1-3 of the paper, regenerated beside the printed numbers.

``mecc-nlp reproduce [--out DIR]`` runs, for the RPV scenario:

- Table 1: full-state designs for N = 4, 9, ..., 100 and the nominal LQR row;
- Table 2: closed-loop eigenvalues at the five flight conditions, LQR and N = 25;
- Table 3: the eight partial-feedback designs at N = 25;

each design post-checked over the dense envelope grid. The tables are printed and
written as Markdown and JSON to DIR, with figures (PNG) when matplotlib is there.
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from mecc_nlp.analysis.postcheck import closed_loop_eigenvalues_at
from mecc_nlp.driver import design
from mecc_nlp.errors import MeccWarning
from mecc_nlp.report.text import atomic_write, markdown_table, strict_json, table
from mecc_nlp.studies.baseline import nominal_lqr

#: A printed cost above our verified optimum by more than this (relative) marks the
#: paper's optimizer as not converged. Model differences (the paper's atmosphere is
#: not stated) put two Table 3 rows 0.04-0.05 % *below* our optima, so differences
#: of that size are not evidence; twice that is.
NOT_CONVERGED_TOL = 1e-3

STATES = ("v", "p", "r", "phi", "delta_a")


def _rel(ours: float, paper: float) -> float:
    return float(ours / paper - 1.0)


def _match(ours, paper) -> tuple[list[complex], float]:
    """Our eigenvalues reordered to pair with the printed ones; the largest distance."""
    ours, paper = np.asarray(ours, dtype=complex), np.asarray(paper, dtype=complex)
    cost = np.abs(ours[:, None] - paper[None, :])
    i, j = linear_sum_assignment(cost)
    order = np.empty(len(paper), dtype=int)
    order[j] = i
    return list(ours[order]), float(cost[i, j].max())


def _eig_text(z: complex) -> str:
    if abs(z.imag) < 1e-9:
        return f"{z.real:.3f}"
    return f"{z.real:.3f}{'+' if z.imag > 0 else '-'}{abs(z.imag):.3f}j"


def _pc(res) -> dict:
    pc = res.postcheck
    return {
        "max_real_eig": pc.max_real_eig,
        "max_real_eig_at": pc.max_real_eig_at,
        "unstable_fraction": pc.unstable_fraction,
        "min_damping": pc.min_damping,
        "meets_spec": pc.meets_spec,
    }


def _design_row(res) -> dict:
    return {
        "success": bool(res.success),
        "status": res.status,
        "gain": None if res.gain is None else [float(g) for g in res.gain[0]],
        "cost": float(res.fun),
        "iterations": int(res.nit),
        "time_s": float(sum(res.timings.values())),
        "postcheck": _pc(res),
    }


def compute(*, method: str = "auto", grid: int | None = None, atmosphere: str | None = None) -> dict:
    """Run every design of Tables 1-3 and return the tables as plain data."""
    from mecc_nlp.scenarios import rpv_lateral as rpv

    opts = {"grid": grid}

    def problem(**kw):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeccWarning)  # Q as printed: said once, in the notes
            return rpv.problem(atmosphere=atmosphere, **kw)

    t0 = time.perf_counter()
    out: dict = {"method": method, "atmosphere": atmosphere or "exponential", "table1": [], "table3": []}
    results = {}
    for N, (gains, cost, norm, cpu) in rpv.PAPER_TABLE1.items():
        res = design(problem(points=N), method=method, options=opts)
        results[N] = res
        row = {"N": N, **_design_row(res), "paper_gain": list(gains), "paper_cost": cost, "paper_cpu_s": cpu}
        row["rel_diff"] = _rel(res.fun, cost)
        row["paper_normalized"] = norm
        row["paper_not_converged"] = row["rel_diff"] < -NOT_CONVERGED_TOL
        out["table1"].append(row)
    J100 = results[100].fun
    for row in out["table1"]:
        row["normalized"] = row["cost"] / J100

    lqr = nominal_lqr(problem(points=25), grid=grid)
    out["lqr"] = {
        "gain": [float(g) for g in lqr.judged_gain[0]],
        "paper_gain": list(rpv.PAPER_LQR_GAIN),
        "gain_rel_diff": [_rel(a, b) for a, b in zip(lqr.judged_gain[0], rpv.PAPER_LQR_GAIN)],
        "cost": float(lqr.fun) if np.isfinite(lqr.fun) else None,
        "status": lqr.status,
        "postcheck": _pc(lqr),
    }

    if not np.isfinite(lqr.fun):  # JSON has no inf: null, and why
        out["lqr"]["cost_note"] = "no finite cost: the nominal LQR gain does not stabilize every design point"

    mdec = results[25]
    paper_gain = np.array([rpv.PAPER_TABLE1[25][0]])
    out["table2"] = []
    for cond, printed in rpv.PAPER_TABLE2.items():
        w = rpv.omega(*cond, out["atmosphere"])[None, :]
        row = {"airspeed_kt": cond[0], "altitude_ft": cond[1]}
        # the paper's own (printed, not converged) N = 25 gain on our model: separates
        # model differences from optimizer differences in the MDEC column
        for key, C, ref in (
            ("lqr", lqr.judged_gain, "lqr"),
            ("mdec", mdec.judged_gain, "mdec"),
            ("paper_gain", paper_gain, "mdec"),
        ):
            ev = closed_loop_eigenvalues_at(mdec.problem, C, w)[0]
            ours, dist = _match(ev, printed[ref])
            row[key] = {
                "ours": [[z.real, z.imag] for z in ours],
                "paper": [[complex(z).real, complex(z).imag] for z in printed[ref]],
                "max_abs_diff": dist,
            }
        out["table2"].append(row)

    best_full = mdec.fun
    for fb, (gains, cost) in rpv.PAPER_TABLE3.items():
        res = design(problem(points=25, feedback=fb), method=method, options=opts)
        row = {"feedback": fb, **_design_row(res), "paper_gain": list(gains), "paper_cost": cost}
        row["rel_diff"] = _rel(res.fun, cost)
        row["paper_not_converged"] = row["rel_diff"] < -NOT_CONVERGED_TOL
        # a sub-structure of full state cannot beat it at true optima
        row["paper_below_its_full_state"] = cost < rpv.PAPER_TABLE1[25][1]
        row["ours_below_full_state"] = res.fun < best_full * (1 - 1e-9)
        out["table3"].append(row)
    out["elapsed_s"] = time.perf_counter() - t0
    out["_results"] = {"lqr": lqr, "mdec25": mdec}
    return out


# ---------------------------------------------------------------- formatting


def _mark(row) -> str:
    return "†" if row.get("paper_not_converged") else ""


def tables_text(data: dict) -> dict[str, tuple[list[str], list[list[str]]]]:
    """Headers and rows of the three tables (strings), shared by the terminal and Markdown."""
    t1_head = (
        ["N"]
        + [f"C_{s}" for s in STATES]
        + ["J ours", "J paper", "diff %", "J/J100", "paper J/J100", "it", "s", "envelope"]
    )
    t1 = []
    for r in data["table1"]:
        env = (
            "stable" if r["postcheck"]["meets_spec"] else f"UNSTABLE {100 * r['postcheck']['unstable_fraction']:.3g} %"
        )
        t1.append(
            [str(r["N"])]
            + [f"{g:.5g}" for g in r["gain"]]
            + [
                f"{r['cost']:,.1f}",
                f"{r['paper_cost']:,}{_mark(r)}",
                f"{100 * r['rel_diff']:+.3f}",
                f"{r['normalized']:.3f}",
                f"{r['paper_normalized']:.3f}",
                str(r["iterations"]),
                f"{r['time_s']:.2f}",
                env,
            ]
        )
    lq = data["lqr"]
    pc = lq["postcheck"]
    t1.append(
        ["LQR"]
        + [f"{g:.5g}" for g in lq["gain"]]
        + [
            "inf",
            "inf",
            "",
            "inf",
            "inf",
            "0",
            "",
            f"UNSTABLE {100 * pc['unstable_fraction']:.3g} %",
        ]
    )
    t1.append(["LQR paper"] + [f"{g:.5g}" for g in lq["paper_gain"]] + [""] * 8)
    t1.append(["LQR diff %"] + [f"{100 * d:+.2f}" for d in lq["gain_rel_diff"]] + [""] * 8)

    t2_head = ["condition", "design", "ours", "paper", "max abs diff"]
    t2 = []
    for r in data["table2"]:
        cond = f"{r['airspeed_kt']:.0f} kt, {r['altitude_ft']:,.0f} ft"
        for key, name in (("lqr", "LQR"), ("mdec", "MDEC N=25"), ("paper_gain", "paper's N=25 gain")):
            ours = [complex(*z) for z in r[key]["ours"]]
            paper = [complex(*z) for z in r[key]["paper"]]
            t2.append(
                [
                    cond,
                    name,
                    ", ".join(_eig_text(z) for z in ours if z.imag >= 0),
                    ", ".join(_eig_text(z) for z in paper if z.imag >= 0),
                    f"{r[key]['max_abs_diff']:.3f}",
                ]
            )

    t3_head = ["fed back"] + [f"C_{s}" for s in STATES] + ["J ours", "J paper", "diff %", "it", "s", "envelope"]
    t3 = []
    for r in data["table3"]:
        env = (
            "stable" if r["postcheck"]["meets_spec"] else f"UNSTABLE {100 * r['postcheck']['unstable_fraction']:.3g} %"
        )
        mark = _mark(r) + ("‡" if r["paper_below_its_full_state"] else "")
        t3.append(
            [r["feedback"]]
            + [f"{g:.5g}" if g != 0 else "0" for g in r["gain"]]
            + [
                f"{r['cost']:,.1f}",
                f"{r['paper_cost']:,}{mark}",
                f"{100 * r['rel_diff']:+.3f}",
                str(r["iterations"]),
                f"{r['time_s']:.2f}",
                env,
            ]
        )
        t3.append([f"  paper {r['feedback']}"] + [f"{g:.5g}" if g != 0 else "0" for g in r["paper_gain"]] + [""] * 6)
    return {"Table 1": (t1_head, t1), "Table 2": (t2_head, t2), "Table 3": (t3_head, t3)}


NOTES = [
    "† the paper's printed cost exceeds our verified optimum by more than 0.1 %: its optimizer had not "
    "converged (docs/rpv.md; differences of up to about 0.05 % either way come from the model, e.g. the atmosphere).",
    "‡ the paper's cost is below its own full-state N = 25 cost (11,411), impossible at true optima since full "
    "state contains this structure.",
    "Gains are in the states' units (v in ft/s, p and r in rad/s, phi and delta_a in rad); u = -C x.",
    "envelope: the post-check over the dense airspeed x altitude grid (closed-loop eigenvalues by numpy).",
    "Table 2: 'paper' as printed with the signs restored; at 425 kt, 20,000 ft its MDEC fast pair is uncertain in "
    "the extraction. Our converged N = 25 design differs from the paper's (its gains on r and delta_a were not "
    "converged; the cost is flat there); the row \"paper's N=25 gain\" puts Table 1's printed N = 25 gain on our "
    "model and recovers the printed MDEC eigenvalues, so the difference is the optimizer's, not the model's. "
    "At 290 kt, 20,000 ft the printed MDEC pair -0.39 +- 3.92j looks misprinted: the printed gain gives "
    "-0.393 +- 3.398j.",
    "Q is used as printed (slightly indefinite, smallest eigenvalue -0.0035), as the paper did.",
]


def markdown(data: dict) -> str:
    lines = [
        "# Tables 1-3 of the paper, reproduced",
        "",
        f"Method: {data['method']}; atmosphere: {data['atmosphere']}; computed in {data['elapsed_s']:.1f} s.",
        "",
    ]
    for title, (head, rows) in tables_text(data).items():
        lines += [f"## {title}", "", markdown_table(head, rows)]
        lines.append("")
    lines += ["## Notes", ""] + [f"- {n}" for n in NOTES] + [""]
    return "\n".join(lines)


def terminal(data: dict) -> str:
    parts = []
    for title, (head, rows) in tables_text(data).items():
        parts += [title, table(head, rows), ""]
    parts += [n for n in NOTES]
    return "\n".join(parts)


def write(data: dict, out_dir: str | os.PathLike, *, figures: bool = True) -> list[Path]:
    """Write tables.md, tables.json and (with matplotlib) the figures to out_dir; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from mecc_nlp.report.schema import SCHEMA_VERSION

    clean = {"schema_version": SCHEMA_VERSION} | {k: v for k, v in data.items() if not k.startswith("_")}
    written = [out / "tables.md", out / "tables.json"]
    atomic_write(written[0], markdown(data))
    atomic_write(written[1], strict_json(clean, indent=2))  # NaN and inf as null
    if figures:
        written += _figures(data, out)
    return written


def _figures(data: dict, out: Path) -> list[Path]:
    from mecc_nlp.report import plots
    from mecc_nlp.scenarios import rpv_figures
    from mecc_nlp.scenarios import rpv_lateral as rpv

    res = data["_results"]
    paths = [
        plots.stability_maps(
            [("LQR (nominal)", res["lqr"]), ("MDEC, N = 25", res["mdec25"])], out / "stability_map.png"
        )
    ]
    paths.append(plots.margin_maps(res["mdec25"], out / "margin_map.png", "MDEC, N = 25: margins at the aileron input"))
    ours = {}
    for r in data["table2"]:
        cond = (r["airspeed_kt"], r["altitude_ft"])
        ours[cond] = {k: [complex(*z) for z in r[k]["ours"]] for k in ("lqr", "mdec")}
    paths.append(
        rpv_figures.table2_eigenvalues(rpv.FLIGHT_CONDITIONS, ours, rpv.PAPER_TABLE2, out / "table2_eigenvalues.png")
    )
    Ns = [r["N"] for r in data["table1"]]
    paths.append(
        rpv_figures.cost_vs_n(
            Ns, [r["cost"] for r in data["table1"]], [r["paper_cost"] for r in data["table1"]], out / "cost_vs_n.png"
        )
    )
    return [Path(p) for p in paths]
