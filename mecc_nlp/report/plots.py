"""Figures: stability maps over the envelope, convergence studies, time responses.

The paper's own figures (its Tables 1 and 2 for the RPV) are drawn beside the RPV
scenario, in ``mecc_nlp.scenarios.rpv_figures``, from the helpers here.

Each function draws one figure with matplotlib, saves it as a PNG and returns
the path. matplotlib is optional (``pip install 'mecc-nlp[plots]'``) and is
imported only when a figure is drawn; the figures are built on
:class:`matplotlib.figure.Figure` directly (no pyplot, no GUI backend, no global
state), so they can be drawn from scripts, tests and threads alike.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from mecc_nlp.errors import DimensionError, MeccError, ProblemError
from mecc_nlp.model.points import format_point

if TYPE_CHECKING:  # pragma: no cover
    from mecc_nlp.result import Result

__all__ = ["PlotError", "convergence", "margin_maps", "responses", "stability_maps"]

#: Resolution of the saved PNGs.
DPI = 150
#: Colours of the flight conditions (matplotlib's tab10, colour-blind friendlier than the default cycle).
CONDITION_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")

PathLike = str | os.PathLike


class PlotError(MeccError, ImportError):
    """matplotlib, needed for the figures, is not installed."""


def new_figure(width: float, height: float) -> Any:
    """A new matplotlib Figure (Agg canvas), or :class:`PlotError` if matplotlib is missing."""
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise PlotError("figures need matplotlib: pip install 'mecc-nlp[plots]'") from exc
    return Figure(figsize=(width, height), layout="constrained")


def save_png(fig: Any, path: PathLike) -> PathLike:
    """Write the PNG atomically: readers see the old file or the whole new one, never a part."""
    import tempfile

    directory = os.path.dirname(os.fspath(path)) or "."
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".png", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            fig.savefig(fh, dpi=DPI, format="png")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path


# ----------------------------------------------------------------------------- stability maps


def _map_data(label: str, result: Result) -> dict:
    """The post-check of one result as arrays on its 2-D grid."""
    pc = result.postcheck
    if pc is None:
        raise ProblemError(f"{label}: the result has no envelope post-check (its gain is not finite)")
    env = result.problem.envelope
    if env is None or len(pc.grid) != 2:
        raise DimensionError(
            f"{label}: a stability map needs a post-check over a two-dimensional envelope; got a grid of {pc.grid}"
        )
    n1, n2 = (int(k) for k in pc.grid)
    coords = np.asarray(pc.coords, dtype=float)
    x = coords[:, 0].reshape(n1, n2)[:, 0]
    y = coords[:, 1].reshape(n1, n2)[0, :]
    z = np.asarray(pc.abscissa, dtype=float).reshape(n1, n2).T  # rows: second coordinate (y)
    names, units = env.names, env.units
    worst = np.array([pc.max_real_eig_at[names[0]], pc.max_real_eig_at[names[1]]], dtype=float)
    return {
        "x": x,
        "y": y,
        "z": z,
        "names": names,
        "units": units,
        "worst": worst,
        "worst_value": float(pc.max_real_eig),
        "unstable": float(pc.unstable_fraction),
        "points": np.asarray(result.problem.points.coords, dtype=float),
        "method": result.method,
        "bounds": env.bounds,
    }


def _tick(value: float, pos: Any = None) -> str:
    """An axis tick as :func:`~mecc_nlp.model.points.format_point` writes a coordinate: ``36,000`` for large
    values, ``0.15`` for small ones (a whole-number format would label a small range 0, 0, 0)."""
    return f"{value:,.0f}" if abs(value) >= 100 else f"{value:.4g}"


def _worst_text(d: dict) -> str:
    wx, wy = d["worst"]
    return f"max Re(λ) = {d['worst_value']:+.3g} 1/s at {format_point((wx, wy), d['units'])}"


def _mark_worst(ax: Any, d: dict, size: float) -> None:
    ax.plot(*d["worst"], marker="*", ms=size, mfc="yellow", mec="black", mew=0.9, ls="none", zorder=6, clip_on=False)


def _annotate_worst(ax: Any, d: dict) -> None:
    """Mark the largest real part with a star and its value, the text placed towards the middle."""
    (x0, x1), (y0, y1) = d["bounds"]
    wx, wy = d["worst"]
    right = wx < 0.5 * (x0 + x1)
    up = wy < 0.5 * (y0 + y1)
    _mark_worst(ax, d, 14)
    ax.annotate(
        _worst_text(d).replace(" at ", "\nat "),
        xy=(wx, wy),
        xytext=(0.32 if right else 0.68, 0.22 if up else 0.78),
        textcoords="axes fraction",
        ha="center",
        va="center",
        fontsize=8.5,
        bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.3", "alpha": 0.92},
        arrowprops={"arrowstyle": "->", "color": "black", "lw": 1.0, "shrinkB": 8},
        zorder=7,
    )


def _unstable_inset(ax: Any, d: dict, norm: Any, cmap: Any) -> None:
    """A zoom on a small unstable region (a corner of a few grid cells), titled with the worst value."""
    z, x, y = d["z"], d["x"], d["y"]
    bad = z >= 0
    iy, ix = np.nonzero(bad)
    # the unstable cells' bounding box, padded by as much again (at least 4 cells)
    pad_x = max(4, ix.max() - ix.min() + 1)
    pad_y = max(4, iy.max() - iy.min() + 1)
    jx = slice(max(ix.min() - pad_x, 0), min(ix.max() + pad_x, x.size - 1) + 1)
    jy = slice(max(iy.min() - pad_y, 0), min(iy.max() + pad_y, y.size - 1) + 1)
    wx, wy = d["worst"]
    (x0, x1), (y0, y1) = d["bounds"]
    # the inset on the side away from the unstable region
    on_left = wx < 0.5 * (x0 + x1)
    left = 0.44 if on_left else 0.13
    bottom = 0.14 if wy > 0.5 * (y0 + y1) else 0.42
    ins = ax.inset_axes([left, bottom, 0.43, 0.40], zorder=10)
    from matplotlib.patches import Rectangle

    # a white card under the inset and its tick labels, so that they read on the dark map
    ax.add_patch(
        Rectangle(
            (left - (0.015 if on_left else 0.1), bottom - 0.065),
            0.43 + 0.115,
            0.40 + 0.08,
            transform=ax.transAxes,
            fc="white",
            ec="0.4",
            lw=0.6,
            alpha=0.92,
            zorder=9,
        )
    )
    ins.pcolormesh(x[jx], y[jy], z[jy, jx], norm=norm, cmap=cmap, shading="nearest")
    if z[jy, jx].min() < 0 < z[jy, jx].max():
        ins.contour(x[jx], y[jy], z[jy, jx], levels=[0.0], colors="black", linewidths=1.6)
    _mark_worst(ins, d, 12)
    ins.tick_params(labelsize=7, length=2, pad=1)
    if on_left:  # the tick labels on the inset's outer side, clear of the map's markers
        ins.yaxis.tick_right()
    from matplotlib.ticker import MaxNLocator

    ins.set_xlim(max(x[jx][0], x0), min(x[jx][-1], x1))
    ins.set_ylim(max(y[jy][0], y0), min(y[jy][-1], y1))
    ins.xaxis.set_major_locator(MaxNLocator(4, steps=[1, 2, 5, 10]))
    ins.yaxis.set_major_locator(MaxNLocator(4, steps=[1, 2, 5, 10]))
    ins.xaxis.set_major_formatter("{x:g}")
    ins.yaxis.set_major_formatter(_tick)
    ins.set_title(
        f"zoom: unstable on {bad.sum()} of {bad.size:,} grid points\n{_worst_text(d)}",
        fontsize=7.5,
        pad=9,
        bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.3", "alpha": 0.95},
    )
    for side in ins.spines.values():
        side.set_linewidth(1.2)
    ax.indicate_inset_zoom(ins, edgecolor="black", alpha=0.8, lw=0.9)


def stability_maps(panels: Sequence[tuple[str, Result]], path: PathLike) -> PathLike:
    """The spectral abscissa over the envelope, one panel per result, side by side.

    Each panel shows the largest real part of the closed-loop eigenvalues on
    the result's post-check grid (``Result.postcheck``) over the first
    envelope coordinate (x; airspeed for the RPV) and the second (y;
    altitude), on a diverging colour scale centred at zero and shared by the
    panels (blue stable, red unstable), the stability boundary Re = 0 as a
    black contour where it crosses the envelope, the result's points as
    markers and the worst point as a star with its value. A small unstable
    region (under 5 % of the grid) gets a zoomed inset.

    Parameters
    ----------
    panels : sequence of (str, Result)
        A title and a result with a post-check over a two-dimensional
        envelope, e.g. ``[("LQR", nominal_lqr(p)), ("MDEC, N = 25", design(p))]``.
    path : str or os.PathLike
        Where to write the PNG (parent folders are created).

    Returns
    -------
    str or os.PathLike
        ``path``.

    Raises
    ------
    PlotError
        If matplotlib is not installed.
    ProblemError, DimensionError
        If a result has no post-check or its envelope is not two-dimensional.
    """
    if not panels:
        raise ProblemError("stability_maps needs at least one (title, result) panel")
    data = [(title, _map_data(title, res)) for title, res in panels]
    fig = new_figure(4.9 * len(data) + 1.0, 4.6)
    from matplotlib import colormaps
    from matplotlib.colors import TwoSlopeNorm

    lo = min(float(d["z"].min()) for _, d in data)
    hi = max(float(d["z"].max()) for _, d in data)
    span = max(hi - lo, abs(lo), abs(hi), 1e-12)
    lo = min(lo, -0.02 * span)  # the scale always straddles zero
    hi = max(hi, 0.02 * span)
    norm = TwoSlopeNorm(vcenter=0.0, vmin=lo, vmax=hi)
    cmap = colormaps["RdBu_r"]
    axes = fig.subplots(1, len(data), sharey=True, squeeze=False)[0]
    mesh = None
    for k, (ax, (title, d)) in enumerate(zip(axes, data)):
        mesh = ax.pcolormesh(d["x"], d["y"], d["z"], norm=norm, cmap=cmap, shading="nearest", rasterized=True)
        if d["z"].min() < 0 < d["z"].max():
            ax.contour(d["x"], d["y"], d["z"], levels=[0.0], colors="black", linewidths=1.8)
        n = d["points"].shape[0]
        what = "evaluation points" if d["method"] == "lqr" else "design points"
        ax.plot(
            d["points"][:, 0],
            d["points"][:, 1],
            ls="none",
            marker="o",
            ms=4.5,
            mfc="white",
            mec="black",
            mew=0.8,
            label=f"{what} (N = {n})",
            clip_on=False,
            zorder=5,
        )
        if 0 < d["unstable"] < 0.05:
            _mark_worst(ax, d, 11)
            _unstable_inset(ax, d, norm, cmap)
        else:
            _annotate_worst(ax, d)
        if d["unstable"] > 0:
            state = f"unstable on {100 * d['unstable']:.2g} % of the envelope"
        else:
            state = "stable on the whole envelope"
        ax.set_title(f"{title}: {state}", fontsize=10.5)
        ax.set_xlabel(f"{d['names'][0]} [{d['units'][0]}]")
        if k == 0:
            ax.set_ylabel(f"{d['names'][1]} [{d['units'][1]}]")
        (x0, x1), (y0, y1) = d["bounds"]
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.yaxis.set_major_formatter(_tick)
        ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
    cbar = fig.colorbar(mesh, ax=list(axes), shrink=0.95, pad=0.02)
    cbar.set_label("max Re(λ) [1/s]")
    cbar.ax.axhline(0.0, color="black", lw=1.5)
    from matplotlib.ticker import MaxNLocator

    ticks = [t for t in MaxNLocator(6).tick_values(lo, 0.0) if lo <= t < 0]
    ticks += [t for t in MaxNLocator(3).tick_values(0.0, hi) if 0 <= t <= hi]
    cbar.set_ticks(ticks)
    cbar.ax.yaxis.set_major_formatter("{x:+.3g}")
    return save_png(fig, path)


#: The panels of a margin map: (margin kind, colour bar label, larger is better, colour map).
MARGIN_PANELS = (
    ("gain_lower_db", "lower gain margin [dB]", True),
    ("gain_upper_db", "upper gain margin [dB]", True),
    ("phase_deg", "phase margin [deg]", True),
    ("sensitivity_peak", "peak input sensitivity", False),
)


def margin_maps(result: Result, path: PathLike, title: str | None = None) -> PathLike:
    """The stability margins at the plant input over a two-dimensional envelope, one panel each:
    lower and upper gain margins (dB), phase margin (deg) and the peak input sensitivity.

    The margins are the post-check's (``PostCheck.margins``, from a spec with margin
    requirements) or, if it has none, computed on the post-check's grid
    (:func:`mecc_nlp.envelope_margins`). Grey: no crossing there (an infinite
    margin); hatched white: the loop is unstable there (no margin). A requirement of the spec is
    drawn as a black contour at its level; the worst point of each panel is a star.
    """
    from mecc_nlp.analysis.margins import margins_at, summarize

    pc = result.postcheck
    if pc is None:
        raise ProblemError("margin_maps: the result has no envelope post-check (its gain is not finite)")
    env = result.problem.envelope
    if env is None or len(pc.grid) != 2:
        raise DimensionError(
            f"a margin map needs a post-check over a two-dimensional envelope; got a grid of {pc.grid}"
        )
    em = pc.margins
    if em is None:
        em = summarize(margins_at(result.problem, result.judged_gain, env.parameters(pc.coords)), pc.coords,
                       env.names, env.units)  # fmt: skip
    from mecc_nlp.analysis.margins import requirements

    needs = {kind: need for kind, (need, _, _) in requirements(pc.spec).items()}
    n1, n2 = (int(k) for k in pc.grid)
    coords = np.asarray(pc.coords, dtype=float)
    x = coords[:, 0].reshape(n1, n2)[:, 0]
    y = coords[:, 1].reshape(n1, n2)[0, :]
    fig = new_figure(4.4 * len(MARGIN_PANELS), 4.3)
    axes = fig.subplots(1, len(MARGIN_PANELS), sharey=True, squeeze=False)[0]
    from matplotlib import colormaps

    for k, (ax, (kind, label, larger)) in enumerate(zip(axes, MARGIN_PANELS)):
        z = np.asarray(em.field.values(kind), dtype=float).reshape(n1, n2).T
        unstable = np.isnan(z)
        none = np.isinf(z)
        ax.set_facecolor("0.82")  # masked cells show the face: grey where there is no crossing
        cmap = colormaps["viridis" if larger else "viridis_r"].copy()
        shown = np.ma.masked_where(unstable | none, z)
        if shown.count():
            norm = None
            if kind == "sensitivity_peak" and shown.max() > 10 * shown.min():
                from matplotlib.colors import LogNorm

                norm = LogNorm(vmin=float(shown.min()), vmax=float(shown.max()))
            mesh = ax.pcolormesh(x, y, shown, cmap=cmap, norm=norm, shading="nearest", rasterized=True)
            cbar = fig.colorbar(mesh, ax=ax, orientation="horizontal", pad=0.02, shrink=0.9)
            cbar.set_label(label)
            need = needs.get(kind)
            if need is not None and np.nanmin(shown) < need < np.nanmax(shown):
                ax.contour(x, y, shown.filled(np.nan), levels=[need], colors="black", linewidths=1.6)
        else:
            ax.text(0.5, 0.5, "no crossing anywhere:\nno finite margin", ha="center", va="center",
                    transform=ax.transAxes, fontsize=10)  # fmt: skip
        if unstable.any():
            ax.contourf(x, y, unstable.astype(float), levels=[0.5, 1.5], colors="white", hatches=["xx"], alpha=0.9)
        v, at = em.worst[kind]
        if at is not None:
            ax.plot(*at, marker="*", ms=13, mfc="yellow", mec="black", mew=0.9, ls="none", zorder=6, clip_on=False)
        unit = {"gain_lower_db": " dB", "gain_upper_db": " dB", "phase_deg": " deg"}.get(kind, "")
        worst = "none" if v is None else ("inf" if not np.isfinite(v) else f"{v:.3g}{unit}")
        required = f" (required {needs[kind]:g})" if kind in needs else ""
        ax.set_title(f"{label.split(' [')[0]}: {'max' if not larger else 'min'} {worst}{required}", fontsize=10)
        ax.set_xlabel(f"{env.names[0]} [{env.units[0]}]")
        if k == 0:
            ax.set_ylabel(f"{env.names[1]} [{env.units[1]}]")
        (x0, x1), (y0, y1) = env.bounds
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.yaxis.set_major_formatter(_tick)
    fig.suptitle(
        (title or f"Stability margins at the plant input ({pc.describe_grid()}, {result.method})")
        + "; grey: no crossing (infinite margin), hatched: unstable (no margin), star: worst point",
        fontsize=11,
    )
    return save_png(fig, path)


def convergence(rows: Sequence[Mapping[str, Any]], path: PathLike) -> PathLike:
    """Design cost and envelope cost against N, one colour per point rule.

    Top: both costs; bottom: the envelope cost's excess over the best one found
    (percent, log scale), which shows how fast each rule converges.

    Parameters
    ----------
    rows : sequence of mapping
        Records of :func:`mecc_nlp.studies.convergence.study` (keys rule, N,
        design_cost, envelope_cost; skipped or unstable ones are left out).
    path : path-like
        The PNG to write.
    """
    fig = new_figure(8.0, 7.0)
    top = fig.add_subplot(2, 1, 1)
    bottom = fig.add_subplot(2, 1, 2, sharex=top)
    good = [r for r in rows if r.get("envelope_cost") is not None]
    if not good:
        raise ProblemError("no design of the study has a finite envelope cost to plot")
    best = min(r["envelope_cost"] for r in good)
    Ns = sorted({r["N"] for r in good})
    for k, rule in enumerate(dict.fromkeys(r["rule"] for r in good)):
        rs = [r for r in good if r["rule"] == rule]
        N = [r["N"] for r in rs]
        colour = f"C{k}"
        top.plot(N, [r["envelope_cost"] for r in rs], "o-", color=colour, label=f"{rule}: envelope cost")
        design_costs = [np.nan if r["design_cost"] is None else r["design_cost"] for r in rs]
        top.plot(N, design_costs, "s:", color=colour, mfc="none", alpha=0.7, label=f"{rule}: design cost")
        excess = [max(100 * (r["envelope_cost"] / best - 1), 1e-7) for r in rs]
        bottom.plot(N, excess, "o-", color=colour, label=rule)
    top.set_xscale("log")
    top.set_ylabel("expected cost J")
    top.set_title("Design cost and envelope cost against the number of design points")
    top.grid(True, which="both", alpha=0.3)
    top.legend(fontsize=8, ncol=2)
    bottom.set_yscale("log")
    bottom.set_xlabel("number of design points N")
    bottom.set_ylabel("envelope cost above the best [%]\n(1e-7: the best)")
    bottom.set_xticks(Ns)
    bottom.set_xticklabels([str(n) for n in Ns])
    bottom.grid(True, which="both", alpha=0.3)
    bottom.legend(fontsize=8)
    return save_png(fig, path)


def responses(
    sim: Mapping[str, Any],
    labels: Sequence[str],
    names: Sequence[str],
    units: Sequence[str],
    path: PathLike,
    groups: Sequence[tuple[int, int]] | None = None,
) -> PathLike:
    """Closed-loop state histories, one panel per state, one line per (gain, flight condition).

    Parameters
    ----------
    sim : mapping
        :func:`mecc_nlp.analysis.response.simulate` output stacked over the cases (``t``, ``x``).
    labels : sequence of str
        One per case.
    names, units : sequence of str
        The states' names and units.
    path : path-like
        The PNG to write.
    groups : sequence of (int, int), optional
        Per case, the gain's and the flight condition's index: a line style per
        gain, a colour per condition.
    """
    t, x = np.asarray(sim["t"]), np.asarray(sim["x"])
    n = x.shape[2]
    step = sim.get("command")
    step = {} if step is None else {k: v for k, v in zip(sim.get("output_names", names), step) if v}
    fig = new_figure(8.0, 1.9 * n + 0.8)
    axes = [fig.add_subplot(n, 1, j + 1) for j in range(n)]
    styles = ["-", "--", ":", "-."]
    for i, label in enumerate(labels):
        gain, cond = groups[i] if groups is not None else (i // 10, i % 10)
        for j, ax in enumerate(axes):
            ax.plot(t, x[i, :, j], styles[gain % 4], color=f"C{cond % 10}", lw=1.2, label=label if j == 0 else None)
    for j, ax in enumerate(axes):
        if names[j] in step:
            ax.axhline(step[names[j]], color="k", lw=0.8, ls="--", label="command")
            ax.legend(handles=[ax.lines[-1]], fontsize=7, loc="lower right")
        ax.set_ylabel(f"{names[j]} [{units[j]}]" if units[j] else names[j])
        ax.grid(True, alpha=0.3)
        if j < n - 1:
            ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"Closed-loop response {'to the step command' if step else 'from the initial condition'}")
    axes[0].legend(fontsize=7, ncol=2, loc="upper right")
    return save_png(fig, path)
