"""The paper's figures for the RPV: Table 2's closed-loop eigenvalues at the flight conditions,
and Table 1's expected cost against N, ours beside the paper's.

Drawn with the shared figure helpers of :mod:`mecc_nlp.report.plots` (matplotlib
imported only when a figure is drawn).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mecc_nlp.errors import DimensionError, ProblemError
from mecc_nlp.report.plots import CONDITION_COLOURS, PathLike, new_figure, save_png

__all__ = ["cost_vs_n", "table2_eigenvalues"]

#: The two designs of Table 2: key in ``ours``/``paper`` -> panel title.
TABLE2_DESIGNS = (("lqr", "LQR (nominal point)"), ("mdec", "MDEC, N = 25"))
#: The slow-mode zoom of Table 2's figure: real parts in this range [1/s].
SLOW_MODES = (-1.0, 0.1)


def _condition_label(condition: Sequence[float]) -> str:
    """``400 kt, 25,000 ft``."""
    v, h = condition
    return f"{v:g} kt, {h:,.0f} ft"


# ----------------------------------------------------------------------------- Table 2


def _eigs(values: Any) -> np.ndarray:
    return np.asarray(list(values), dtype=complex).reshape(-1)


def _right_half_plane_zoom(
    ax: Any, e: complex, e_paper: complex | None, condition: tuple, colour: str, draw: Any, key: str
) -> None:
    """An inset (in the empty middle of the all-modes panel) around an eigenvalue just right of Re = 0."""
    from matplotlib.ticker import MaxNLocator

    ref = e.real if e_paper is None else max(e.real, e_paper.real)
    hw = max(2.2 * ref, 0.01)
    dy = max(0.06 * max(abs(e.imag), 1.0), 2 * hw)
    ins = ax.inset_axes([0.17, 0.57, 0.44, 0.30], zorder=10)
    draw(ins, key, 1.3)
    ins.axvspan(0.0, hw, color="#d62728", alpha=0.10, lw=0, zorder=0)
    ins.text(0.5 * hw, e.imag - 0.8 * dy, "unstable", ha="center", va="center", fontsize=7.5, color="#a01010")
    ins.text(-0.5 * hw, e.imag - 0.8 * dy, "stable", ha="center", va="center", fontsize=7.5, color="0.3")
    ins.set_xlim(-hw, hw)
    ins.set_ylim(e.imag - dy, e.imag + dy)
    ins.xaxis.set_major_locator(MaxNLocator(5, steps=[1, 2, 5, 10], symmetric=True))
    ins.yaxis.set_major_locator(MaxNLocator(3))
    ins.xaxis.set_major_formatter(lambda x, _: "0" if x == 0 else f"{x:+.2g}")
    ins.tick_params(labelsize=7, length=2, pad=1)
    ins.set_xlabel("Re(λ) [1/s]", fontsize=7.5, labelpad=1)
    ins.set_ylabel("Im(λ) [rad/s]", fontsize=7.5, labelpad=1)
    ins.set_facecolor("white")
    values = f"Re(λ) = {e.real:+.4f} (ours)"
    if e_paper is not None:
        values += f", {e_paper.real:+.3g} (paper)"
    ins.set_title(f"zoom on Re(λ) = 0 at {_condition_label(condition)}:\n{values} 1/s", fontsize=8, color=colour, pad=3)
    for side in ins.spines.values():
        side.set_edgecolor(colour)
        side.set_linewidth(1.4)


def table2_eigenvalues(
    conditions: Sequence[tuple[float, float]],
    ours: Mapping[tuple[float, float], Mapping[str, Sequence[complex]]],
    paper: Mapping[tuple[float, float], Mapping[str, Sequence[complex]]] | None,
    path: PathLike,
    *,
    designs: Sequence[tuple[str, str]] = TABLE2_DESIGNS,
) -> PathLike:
    """Closed-loop eigenvalues at Table 2's flight conditions in the complex plane.

    A grid of panels: one column per design (default: the nominal LQR and the
    N = 25 design); the top row the whole spectrum, the bottom row a zoom on
    the slow modes (real parts between -1 and +0.1 1/s), where the stability
    boundary Re = 0 is a dashed line and the unstable half-plane is shaded, so
    that an eigenvalue with a small positive real part (the LQR's +0.0105 at
    290 kt / 36,000 ft) is seen on its right and annotated with its value.
    Our eigenvalues are filled dots, the paper's printed ones hollow rings,
    one colour per flight condition.

    Parameters
    ----------
    conditions : sequence of (float, float)
        Flight conditions (airspeed kt, altitude ft), e.g.
        ``rpv_lateral.FLIGHT_CONDITIONS``.
    ours, paper : mapping
        Condition -> ``{"lqr": eigenvalues, "mdec": eigenvalues}`` (sequences
        of complex). ``paper`` (e.g. ``rpv_lateral.PAPER_TABLE2``) may be None
        or miss conditions or designs.
    path : str or os.PathLike
        Where to write the PNG.
    designs : sequence of (str, str), optional
        The keys to draw and their column titles.

    Returns
    -------
    str or os.PathLike
        ``path``.
    """
    if not conditions:
        raise ProblemError("table2_eigenvalues needs at least one flight condition")
    paper = {} if paper is None else paper
    conditions = [tuple(float(v) for v in c) for c in conditions]

    def lookup(table: Mapping, cond: tuple, key: str) -> np.ndarray | None:
        for c, entry in table.items():
            if np.allclose(tuple(float(v) for v in c), cond) and key in entry:
                return _eigs(entry[key])
        return None

    for cond in conditions:
        for key, _ in designs:
            if lookup(ours, cond, key) is None:
                raise ProblemError(f"no eigenvalues for {key!r} at {_condition_label(cond)} in `ours`")

    fig = new_figure(5.4 * len(designs) + 0.6, 8.4)
    from matplotlib.lines import Line2D

    axes = fig.subplots(2, len(designs), squeeze=False)
    every = [
        z
        for table in (ours, paper)
        for cond in conditions
        for key, _ in designs
        if (z := lookup(table, cond, key)) is not None
    ]
    allz = np.concatenate(every)
    re_lo = float(allz.real.min())
    im_hi = float(np.abs(allz.imag).max())
    slow = allz[(allz.real >= SLOW_MODES[0]) & (allz.real <= SLOW_MODES[1])]
    im_slow = float(np.abs(slow.imag).max()) if slow.size else 1.0
    colours = [CONDITION_COLOURS[i % len(CONDITION_COLOURS)] for i in range(len(conditions))]
    for col, (key, title) in enumerate(designs):
        top, bottom = axes[0, col], axes[1, col]

        def draw(ax: Any, key: str = key, scale: float = 1.0) -> None:
            ax.axvline(0.0, color="black", ls="--", lw=1.0, zorder=1)
            ax.axhline(0.0, color="0.6", lw=0.6, zorder=1)
            ax.grid(True, color="0.9", lw=0.6, zorder=0)
            for i, cond in enumerate(conditions):
                z = lookup(ours, cond, key)
                ax.plot(z.real, z.imag, ls="none", marker="o", ms=5.5 * scale, color=colours[i], mec="none", zorder=4)
                zp = lookup(paper, cond, key)
                if zp is not None:
                    ax.plot(
                        zp.real,
                        zp.imag,
                        ls="none",
                        marker="o",
                        ms=11 * scale,
                        mfc="none",
                        mec=colours[i],
                        mew=1.4,
                        zorder=3,
                    )

        draw(top)
        draw(bottom)
        top.set_xlim(1.05 * min(re_lo, -1.0), 0.05 * max(-re_lo, 1.0))
        top.set_ylim(-1.12 * im_hi - 0.1, 1.12 * im_hi + 0.1)
        top.axvspan(*SLOW_MODES, color="0.5", alpha=0.12, lw=0, zorder=0)
        top.annotate(
            "slow modes:\nzoom below",
            xy=(SLOW_MODES[0], 1.05 * im_hi),
            xytext=(-12, 0),
            textcoords="offset points",
            ha="right",
            va="top",
            fontsize=8,
            color="0.3",
        )
        top.set_title(f"{title}: all modes", fontsize=10.5)
        bottom.set_xlim(*SLOW_MODES)
        bottom.set_ylim(-1.12 * im_slow - 0.1, 1.12 * im_slow + 0.1)
        bottom.axvspan(0.0, SLOW_MODES[1], color="#d62728", alpha=0.10, lw=0, zorder=0)
        bottom.text(
            0.5 * SLOW_MODES[1], 0.0, "unstable", rotation=90, ha="center", va="center", fontsize=8, color="#a01010"
        )
        bottom.set_title(f"{title}: slow modes (Re(λ) from {SLOW_MODES[0]:g} to {SLOW_MODES[1]:+g})", fontsize=10.5)
        # the most unstable eigenvalue of ours (upper half-plane) gets a zoom of its own, where its
        # distance from Re = 0 is seen at a glance, and its value
        z_all = np.concatenate([lookup(ours, c, key) for c in conditions])
        i_all = np.concatenate([[i] * lookup(ours, c, key).size for i, c in enumerate(conditions)])
        right = (z_all.real >= 0) & (z_all.imag >= 0)
        if right.any():
            j = int(np.flatnonzero(right)[np.argmax(z_all.real[right])])
            cond = conditions[i_all[j]]
            zp = lookup(paper, cond, key)
            ep = None if zp is None else complex(zp[np.argmin(np.abs(zp - z_all[j]))])
            _right_half_plane_zoom(top, complex(z_all[j]), ep, cond, colours[i_all[j]], draw, key)
        for ax in (top, bottom):
            ax.set_xlabel("Re(λ) [1/s]")
            ax.set_ylabel("Im(λ) [rad/s]")
    handles = [Line2D([], [], ls="none", marker="s", ms=8, color=c) for c in colours]
    labels = [_condition_label(c) for c in conditions]
    handles += [
        Line2D([], [], ls="none", marker="o", ms=5.5, color="0.2", mec="none"),
        Line2D([], [], ls="none", marker="o", ms=11, mfc="none", mec="0.2", mew=1.4),
    ]
    labels += ["ours (computed)", "paper (Table 2, printed)"]
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 4), fontsize=9, frameon=False)
    return save_png(fig, path)


# ----------------------------------------------------------------------------- Table 1


def _costs(Ns: Sequence[int], values: Sequence[float] | Mapping[int, float] | None) -> np.ndarray | None:
    if values is None:
        return None
    if isinstance(values, Mapping):
        return np.array([float(values[n]) if n in values else np.nan for n in Ns])
    out = np.asarray(list(values), dtype=float).reshape(-1)
    if out.size != len(Ns):
        raise DimensionError(f"give one cost per N: {len(Ns)} values of N but {out.size} costs")
    return out


def cost_vs_n(
    Ns: Sequence[int],
    ours: Sequence[float] | Mapping[int, float],
    paper: Sequence[float] | Mapping[int, float] | None,
    path: PathLike,
) -> PathLike:
    """Expected cost J against the number of design points N (Table 1).

    Top: our converged costs (filled dots) and the paper's printed ones
    (hollow squares), lines and markers. Bottom: the relative difference
    ``(ours - paper) / paper`` in per cent, each bar labelled.

    Parameters
    ----------
    Ns : sequence of int
        The numbers of design points, e.g. ``(4, 9, 16, ..., 100)``.
    ours, paper : sequence of float or mapping N -> float
        The costs, one per N (a mapping may miss some N). ``paper`` may be
        None (then only our costs are drawn, in one panel).
    path : str or os.PathLike
        Where to write the PNG.

    Returns
    -------
    str or os.PathLike
        ``path``.
    """
    Ns = [int(n) for n in Ns]
    if not Ns:
        raise ProblemError("cost_vs_n needs at least one N")
    J = _costs(Ns, ours)
    P = _costs(Ns, paper)
    two = P is not None and np.isfinite(P).any()
    fig = new_figure(6.4, 6.0 if two else 4.2)
    if two:
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[2.2, 1.0])
    else:
        top, bottom = fig.subplots(1, 1), None
    N = np.asarray(Ns, dtype=float)
    top.plot(N, J, "-o", color="#1f77b4", ms=6, lw=1.6, label="ours (converged)", zorder=3)
    if P is not None:
        top.plot(N, P, "--s", color="#d62728", ms=9, mfc="none", mew=1.4, lw=1.2, label="paper (Table 1)", zorder=2)
    top.set_ylabel("expected cost J")
    top.yaxis.set_major_formatter("{x:,.0f}")
    top.grid(True, color="0.9", lw=0.6)
    top.legend(loc="upper right", fontsize=9)
    top.set_title("Expected cost of the MDEC design against the number of design points", fontsize=10.5)
    last = bottom if two else top
    if two:
        rel = 100.0 * (J - P) / P
        ok = np.isfinite(rel)
        width = 0.6 * np.min(np.diff(N)) if N.size > 1 else 1.0
        bottom.bar(N[ok], rel[ok], width=width, color="#7f7f7f", zorder=3)
        bottom.axhline(0.0, color="black", lw=0.8)
        for n, r in zip(N[ok], rel[ok]):
            bottom.annotate(
                f"{r:+.2f}",
                xy=(n, r),
                xytext=(0, -3 if r < 0 else 3),
                textcoords="offset points",
                ha="center",
                va="top" if r < 0 else "bottom",
                fontsize=7.5,
            )
        lo, hi = float(min(rel[ok].min(), 0.0)), float(max(rel[ok].max(), 0.0))
        pad = 0.3 * max(hi - lo, 1e-3)
        bottom.set_ylim(lo - pad, hi + pad)
        bottom.set_ylabel("(ours − paper) / paper [%]", fontsize=9)
        bottom.grid(True, axis="y", color="0.9", lw=0.6)
    last.set_xlabel("number of design points N")
    last.set_xticks(N)
    last.set_xticklabels([str(n) for n in Ns])
    return save_png(fig, path)
