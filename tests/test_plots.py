"""The figures of mecc_nlp.report.plots: each draws from real results and writes a non-empty PNG.

One N = 4 design (cached, shared with the other modules) and the nominal LQR
exercise every branch: the LQR is unstable on a small corner of the envelope
(the zoomed inset of the map, the right-half-plane zoom of the eigenvalue
figure), the design is stable everywhere.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from mecc_nlp import MeccError
from mecc_nlp.analysis.postcheck import closed_loop_eigenvalues_at
from mecc_nlp.errors import DimensionError, ProblemError
from mecc_nlp.scenarios import rpv_lateral
from mecc_nlp.studies.baseline import nominal_lqr

from .helpers import rpv_design, rpv_problem

pytest.importorskip("matplotlib")

from mecc_nlp.report import plots  # noqa: E402
from mecc_nlp.scenarios import rpv_figures  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NS = (4, 9, 16, 25, 36, 49, 64, 81, 100)
OURS_TABLE1 = (12953.54, 11953.21, 11578.44, 11382.16, 11261.46, 11179.78, 11120.87, 11076.38, 11041.61)


def assert_png(path) -> None:
    with open(path, "rb") as f:
        head = f.read(8)
    assert head == PNG_MAGIC
    assert path.stat().st_size > 10_000


@pytest.fixture(scope="module")
def results():
    lqr = nominal_lqr(rpv_problem(points=4))
    mdec = rpv_design(points=4)
    assert lqr.postcheck.unstable_fraction > 0  # the LQR's unstable corner, drawn as an inset
    assert mdec.postcheck.unstable_fraction == 0
    return lqr, mdec


def test_plot_error_is_both_kinds():
    assert issubclass(plots.PlotError, MeccError)
    assert issubclass(plots.PlotError, ImportError)


def test_stability_maps(results, tmp_path):
    lqr, mdec = results
    path = tmp_path / "maps" / "stability.png"  # a missing folder is created
    out = plots.stability_maps([("LQR", lqr), ("MDEC, N = 4", mdec)], path)
    assert out == path
    assert_png(path)


def test_stability_map_single_stable_panel(results, tmp_path):
    out = plots.stability_maps([("MDEC, N = 4", results[1])], tmp_path / "one.png")
    assert_png(out)


def test_stability_maps_needs_panels_and_a_postcheck(results, tmp_path):
    with pytest.raises(ProblemError, match="at least one"):
        plots.stability_maps([], tmp_path / "none.png")
    lqr = results[0]
    broken = dataclasses.replace(lqr, postcheck=None)
    with pytest.raises(ProblemError, match="no envelope post-check"):
        plots.stability_maps([("broken", broken)], tmp_path / "broken.png")
    assert not (tmp_path / "broken.png").exists()


def test_table2_eigenvalues(results, tmp_path):
    by_key = dict(zip(("lqr", "mdec"), results))
    ours = {
        c: {
            k: closed_loop_eigenvalues_at(r.problem, r.judged_gain, rpv_lateral.omega(*c)[None, :])[0]
            for k, r in by_key.items()
        }
        for c in rpv_lateral.FLIGHT_CONDITIONS
    }
    # the LQR's eigenvalue right of Re = 0 at 290 kt, 36,000 ft (Table 2: +0.012), zoomed in the figure
    assert np.max(ours[(290.0, 36_000.0)]["lqr"].real) == pytest.approx(0.0105, abs=2e-4)
    path = rpv_figures.table2_eigenvalues(
        rpv_lateral.FLIGHT_CONDITIONS, ours, rpv_lateral.PAPER_TABLE2, tmp_path / "table2.png"
    )
    assert_png(path)
    # without the paper's values, and one condition only
    one = rpv_lateral.FLIGHT_CONDITIONS[:1]
    assert_png(rpv_figures.table2_eigenvalues(one, ours, None, tmp_path / "table2_ours.png"))
    with pytest.raises(ProblemError, match="no eigenvalues"):
        rpv_figures.table2_eigenvalues([(300.0, 30_000.0)], ours, None, tmp_path / "missing.png")


def test_cost_vs_n(tmp_path):
    paper = [rpv_lateral.PAPER_TABLE1[n][1] for n in NS]
    assert_png(rpv_figures.cost_vs_n(NS, OURS_TABLE1, paper, tmp_path / "cost.png"))
    # a mapping that misses some N, and no paper values at all
    partial = {n: rpv_lateral.PAPER_TABLE1[n][1] for n in NS[:4]}
    assert_png(rpv_figures.cost_vs_n(NS, OURS_TABLE1, partial, tmp_path / "cost_partial.png"))
    assert_png(rpv_figures.cost_vs_n(NS, OURS_TABLE1, None, tmp_path / "cost_ours.png"))
    with pytest.raises(DimensionError, match="one cost per N"):
        rpv_figures.cost_vs_n(NS, OURS_TABLE1[:-1], None, tmp_path / "bad.png")


def test_missing_matplotlib_is_a_plot_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # import of it fails
    with pytest.raises(plots.PlotError, match=r"pip install 'mecc-nlp\[plots\]'"):
        rpv_figures.cost_vs_n(NS, OURS_TABLE1, None, tmp_path / "cost.png")
