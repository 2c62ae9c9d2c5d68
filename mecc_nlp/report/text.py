"""Plain-text reports of results (tables for the terminal)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from mecc_nlp.result import Result
from mecc_nlp.result import strict_json as plain_json  # the cleaner behind every JSON written


def _eig_list(row: np.ndarray) -> str:
    """Eigenvalues with conjugate pairs shown once as a +/- b j."""
    out, skip = [], set()
    for k, z in enumerate(row):
        if k in skip:
            continue
        if abs(z.imag) > 1e-9:
            for k2 in range(k + 1, len(row)):
                if k2 not in skip and abs(row[k2] - np.conj(z)) < 1e-8 * max(1.0, abs(z)):
                    skip.add(k2)
                    break
            out.append(f"{z.real:.4g} ± {abs(z.imag):.4g}j")
        else:
            out.append(f"{z.real:.4g}")
    return ", ".join(out)


def progress_bar(done: int, total: int, started: float, enabled: bool, label: str = "") -> None:
    """A one-line progress bar on standard error (sweeps, studies, refinement rounds)."""
    if not enabled:
        return
    import sys
    import time

    width = 30
    filled = int(width * done / max(total, 1))
    elapsed = time.perf_counter() - started
    sys.stderr.write(f"\r{label}[{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {elapsed:6.1f} s")
    sys.stderr.flush()
    if done == total:
        sys.stderr.write("\n")


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    """A Markdown table; pipes inside cells become slashes so they cannot break it."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in rows]
    return "\n".join(lines)


def atomic_write(path: str | os.PathLike, text: str) -> None:
    """Write a text file so that readers see the old file or the whole new one, never a part."""
    import os
    import tempfile
    from pathlib import Path

    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def strict_json(obj: Any, **kw: Any) -> str:
    """JSON that any strict parser reads: a non-finite float (NaN, inf) becomes null (the files that can
    hold one say why in a field of their own, e.g. ``cost_note``); see :func:`mecc_nlp.result.strict_json`."""
    import json

    return json.dumps(plain_json(obj), allow_nan=False, **kw)


def table(headers: list[str], rows: list[list[str]]) -> str:
    """A left/right aligned text table (numbers right-aligned)."""
    widths = [max(len(h), *(len(r[j]) for r in rows)) if rows else len(h) for j, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        parts = []
        for j, c in enumerate(cells):
            numeric = c[:1].isdigit() or c[:1] in "+-." and c[1:2].isdigit()
            parts.append(c.rjust(widths[j]) if numeric else c.ljust(widths[j]))
        return "  ".join(parts).rstrip()

    sep = "  ".join("-" * w for w in widths)
    return "\n".join([line(headers), sep] + [line(r) for r in rows])


def text_report(res: Result) -> str:
    """A readable account of a result: verdict, gain, costs and eigenvalues per design point."""
    p = res.problem
    lines = []
    verdict = "SUCCESS" if res.success else "NOT A VERIFIED DESIGN"
    lines.append(f"{p.name}: {verdict} [{res.status}] by {res.method}")
    lines.append(f"  {res.message}")
    if res.choice:
        lines.append(f"  method: {res.choice}")
    info = ", ".join(f"{k}={v}" for k, v in p.info.items() if k != "scenario")
    lines.append(
        f"  {p.n_states} states, {p.n_inputs} input(s), {p.n_outputs} output(s), "
        f"{p.n_points} design point{'' if p.n_points == 1 else 's'} ({p.points.rule}){'; ' + info if info else ''}"
    )
    if p.structured:
        lines.append(f"  gain structure: {p.n_free} parameter(s); " + "; ".join(p.gains.constraints))
    if res.schedule is not None:
        b = res.schedule.bound
        ranges = ", ".join(f"{v} {lo:,.6g}..{hi:,.6g}" for v, lo, hi in zip(b.schedule.variables, b.lo, b.hi))
        lines.append(
            f"  scheduled gain: {b.schedule.describe()}, C = sum_j phi_j C_j over "
            f"{', '.join(b.labels(res.schedule.coefficients.shape[0]))} (variables scaled to [-1, 1] over {ranges})"
        )
        if res.constant is not None and res.constant.envelope_cost is not None:
            lines.append(f"  the constant gain's envelope cost: {res.constant.envelope_cost.value:,.6g}")
    if res.start:
        how = res.start.get("how", "")
        stages = res.start.get("stages")
        lines.append(f"  start: {how}" + (f" ({stages} homotopy stage(s))" if stages else ""))
    cost = f"{res.fun:,.6g}" if np.isfinite(res.fun) else "inf (unstable at a design point)"
    lines.append(f"  expected cost J = {cost}; iterations {res.nit}")
    if p.cost_offset:
        lines.append(f"  (J includes the constant {p.cost_offset:,.6g} of every point: Problem.cost_offset)")
    if p.disturbance is not None and "disturbance" not in p.info:  # h2_problem's info says it already
        feed = "" if p.disturbance.D11 is None else " plus ||D11 - D12 C D21||^2"
        lines.append(
            f"  (a disturbance through the measurement: X0_i(C) = (B1 - B_i C D21)(...)' depends on the gain{feed})"
        )
    if res.timings:
        lines.append("  time: " + ", ".join(f"{k} {v:.3f} s" for k, v in res.timings.items()))
    chk = res.checks
    if chk:
        re_max = chk.get("max_real_eig", float("nan"))
        if res.problem.discrete:  # the s-plane equivalent and the z-plane radius
            parts = [f"max Re ln(z)/dt {re_max:+.4g} (max |z| {np.exp(re_max * res.problem.dt):.6g})"]
        else:
            parts = [f"max Re(eig) {re_max:+.4g}"]
        if "max_lyapunov_residual" in chk:
            parts.append(f"Lyapunov residual {chk['max_lyapunov_residual']:.1e}")
        if "gradient_norm" in chk and res.method in ("nlp", "reduced", "gradient"):
            parts.append(f"relative gradient {chk['gradient_norm']:.1e}")
        so = chk.get("second_order")
        if so and so.get("ratio") is not None:  # the Hessian's smallest over its largest eigenvalue
            parts.append(f"Hessian min/max eigenvalue {so['ratio']:+.1e}")
        lines.append("  independent check: " + ", ".join(parts))
    if res.envelope_cost is not None:
        ec = res.envelope_cost
        if np.isfinite(ec.value):
            lines.append(f"  envelope cost (expected cost over the whole envelope) {ec.value:,.6g} +- {ec.error:.2g}")
        else:
            lines.append(f"  envelope cost {ec.note}")
    if res.postcheck is not None:
        lines.append(
            f"  {'envelope ' if res.postcheck.where == 'envelope' else ''}post-check "
            f"({res.postcheck.describe_grid()}): {res.postcheck.verdict()}"
        )
        if res.postcheck.min_damping is not None:
            lines.append(f"  smallest damping ratio {res.postcheck.min_damping:.3g} at {res.postcheck.labels['damp']}")
        em = res.postcheck.margins
        if em is not None:
            inputs = "the plant input" if em.inputs == 1 else f"the {em.inputs} plant inputs (loop at a time)"
            lines.append(f"  stability margins at {inputs}, worst over the {res.postcheck.describe_grid()}:")
            lines += [f"    {line}" for line in em.report_lines(res.postcheck.spec)]
    if chk.get("sensitivity"):  # a sensitivity bound was asked for: what it certified
        from mecc_nlp.analysis.sensitivity import describe_record

        lines += describe_record(chk["sensitivity"])
    lines.append("")
    C = res.judged_gain
    if res.success:
        lines.append("Gain C (u = -C y):")
    elif res.gain is None:
        judged = "Best gain reached" if res.method not in ("given", "lqr") else "The gain checked"
        lines.append(f"{judged} (u = -C y; best_gain) -- it does NOT stabilize every design point, not a design:")
    else:
        lines.append("Last gain reached (u = -C y) -- NOT a verified design, do not use it as one:")
    if res.schedule is not None and C is not None:  # C(sigma) = sum_j phi_j C_j: a row per input and basis function
        sg = res.schedule
        J = sg.coefficients.shape[0]
        mp = p.n_outputs // J
        names = [f"{y} [{u}]" if u else y for y, u in zip(p.output_names[:mp], p.output_units[:mp])]
        if J > 1 and sg.bound.schedule.basis is not None:
            names = [n.split("*")[0] for n in names]
        lines[-1] = lines[-1].replace("(u = -C y", "(u = -C(sigma) y, C(sigma) = sum_j phi_j(sigma) C_j")
        rows = []
        for i, u in enumerate(p.input_names):
            for j, lab in enumerate(sg.bound.labels(J)):
                Cj = C[:, j * mp : (j + 1) * mp]
                rows.append([u, lab] + [("0" if not p.mask[i, j * mp + k] else f"{Cj[i, k]:.5g}") for k in range(mp)])
        lines.append(table(["input", "phi_j"] + names, rows))
    else:
        headers = ["input"] + [f"{y} [{u}]" if u else y for y, u in zip(p.output_names, p.output_units)]
        rows = []
        for i, u in enumerate(p.input_names):
            rows.append([u] + [("0" if not p.mask[i, j] else f"{C[i, j]:.5g}") for j in range(p.n_outputs)])
        lines.append(table(headers, rows))
    lines.append("")
    lines.append("Design points:")
    coord_heads = [f"{n} [{u}]" if u else n for n, u in zip(p.points.coord_names, p.points.coord_units)]
    rows = []
    for i in range(p.n_points):
        coords = [f"{v:,.6g}" for v in p.points.coords[i]]
        c = res.per_point_cost[i]
        rows.append(
            [str(i)]
            + coords
            + [f"{p.weights[i]:.4g}", f"{c:,.6g}" if np.isfinite(c) else "inf", _eig_list(res.eigenvalues[i])]
        )
    lines.append(table(["#"] + coord_heads + ["weight", "cost", "closed-loop eigenvalues"], rows))
    return "\n".join(lines)
