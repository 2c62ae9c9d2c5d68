"""The example gallery (examples/, docs/examples.md, docs/_ext/mecc_gallery.py): every script runs at its
fast size (``MECC_EXAMPLES_FAST=1``) and prints what its page promises, its figures go to the folder
``MECC_EXAMPLES_OUT`` names (never into the repository), and the gallery's builder runs, caches and fails
as it should, all without Sphinx (``make docs`` builds the pages)."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _load_gallery():
    spec = importlib.util.spec_from_file_location("mecc_gallery", ROOT / "docs" / "_ext" / "mecc_gallery.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


gallery = _load_gallery()
SCRIPTS = gallery.examples()

#: Per example: the figures it writes and patterns its printed output must match (at the fast size).
EXPECTED = {
    "01_rpv_table1": (
        ["table1_cost_vs_n.png"],
        [
            r"N =   4: J =\s+12953\.5 \(paper  12987",
            r"optimal; envelope grid: max Re\(eig\) -0\.18\d+, meets spec True",
            r"N =   9: J =",
        ],
    ),
    "02_rpv_table3": (["table3_costs.png"], [r"full state: J = 11382\.\d", r"p,r: J =\s+13312\.\d \(paper  13320\)"]),
    "03_own_plant": (["own_plant_stability_map.png"], [r"J by the design: ([\d.]+); by scipy: \1", "meets the spec"]),
    "04_python_control": (["python_control_responses.png"], [r"inertia 2\.0: closed-loop poles \[-"]),
    "05_compleib": (["compleib_eigenvalues.png"], [r"COMPleib AC15: 4 states, 2 inputs, 3 outputs", r"mean 159\.0"]),
    "06_compensator": (["compensator_costs.png"], [r"first-order compensator, p, r: J =\s+\d", r"Ac =\n\[\["]),
    "07_sampled_data": (["sampled_cost_vs_dt.png"], [r"dt =  0\.05 s: J =\s+13139\.9 \(optimal\)"]),
    "08_dask_sweep": (["sweep_costs.png"], [r"^p,r\s+optimal", r"written: .*results\.jsonl.*table\.md"]),
    "09_robustness": (
        ["robustness_margin_map.png", "robustness_margin_map_bounded.png"],
        [r"certified stable on the whole envelope", r"peak input sensitivity: 1\.3 at", r"the bound costs [\d.]+ %"],
    ),
}
#: Over about 3 s at the fast size on two shared cores (the Dask example starts a cluster).
SLOW = {"08_dask_sweep", "09_robustness"}


def _param(path: Path):
    marks = [pytest.mark.slow] if path.stem in SLOW else []
    return pytest.param(path, id=path.stem, marks=marks)


def test_the_gallery_has_every_example_of_the_issue():
    assert [p.stem for p in SCRIPTS] == list(EXPECTED), "examples/ and this test's EXPECTED differ"


@pytest.mark.parametrize("script", [_param(p) for p in SCRIPTS])
def test_example_runs_at_its_fast_size(script, tmp_path):
    before = _repo_files()
    result = gallery.run(script, tmp_path, fast=True, timeout=120)
    figures, patterns = EXPECTED[script.stem]
    assert list(result.figures) == sorted(figures), f"{script.name} wrote {result.figures}"
    for fig in figures:
        assert (tmp_path / fig).stat().st_size > 5_000  # a drawn PNG, not an empty file
    for pattern in patterns:
        assert re.search(pattern, result.stdout, flags=re.M), f"{script.name}: no {pattern!r} in:\n{result.stdout}"
    assert _repo_files() == before, "an example wrote into the repository"


def _repo_files() -> set[str]:
    out = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT, capture_output=True, text=True
    )
    return set(out.stdout.splitlines())


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_example_is_a_copyable_script(script):
    """A docstring whose first line is the page's title, the two variables every example reads, no path
    of this repository's layout, and lines short enough to read on the page."""
    title, text, code = gallery.split(script)
    assert title and text
    assert 'os.environ.get("MECC_EXAMPLES_FAST") == "1"' in code
    assert 'Path(os.environ.get("MECC_EXAMPLES_OUT", "."))' in code
    assert "sys.path" not in code and "/work/" not in code
    assert max(len(line) for line in script.read_text().splitlines()) <= 120


def test_every_example_is_on_the_gallery_page_and_the_page_is_in_the_toc():
    page = (ROOT / "docs" / "examples.md").read_text()
    for script in SCRIPTS:
        assert f"<_generated/examples/{script.stem}>`" in page, f"docs/examples.md does not link {script.stem}'s page"
        assert f"(../examples/{script.name})" in page
    assert "_generated/examples/*" in page
    index = (ROOT / "docs" / "index.md").read_text()
    assert "\nexamples\n" in index.split("```{toctree}")[1]


# ------------------------------------------------------------------------------------------ the builder


def _example(folder: Path, name: str, body: str) -> Path:
    folder.mkdir(exist_ok=True)
    path = folder / f"{name}.py"
    path.write_text(body)
    return path


TINY = '''"""A tiny example.

It prints and draws.
"""

import os
from pathlib import Path

import matplotlib.pyplot as plt

OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))
print("fast" if os.environ.get("MECC_EXAMPLES_FAST") == "1" else "full")
fig, ax = plt.subplots()
ax.plot([0, 1], [1, 0])
fig.savefig(OUT / "line.png")
'''


#: Another example without matplotlib (the builder's caching, quickly).
PRINTS = '''"""Prints.

Only that.
"""

import os

print("fast" if os.environ.get("MECC_EXAMPLES_FAST") == "1" else "full")
'''


def test_builder_writes_the_page_with_code_output_and_figures(tmp_path):
    src, out, code = tmp_path / "ex", tmp_path / "out", tmp_path / "code"
    code.mkdir()
    (code / "a.py").write_text("x = 1\n")
    _example(src, "01_tiny", TINY)
    _example(src, "not_an_example", TINY)  # no NN_ prefix: not in the gallery
    assert gallery.build(src, out, sources=(code,)) == ["01_tiny"]
    page = (out / "01_tiny.md").read_text()
    assert page.startswith("# A tiny example\n\nIt prints and draws.\n")
    assert "````python\nimport os\n" in page and '"""' not in page  # the code, without its docstring
    assert "````text\nfull\n````" in page
    assert "![line.png](01_tiny/line.png)" in page and (out / "01_tiny" / "line.png").exists()
    assert sorted(p.name for p in out.glob("*.md")) == ["01_tiny.md"]


def test_builder_reruns_only_what_changed(tmp_path):
    src, out, code = tmp_path / "ex", tmp_path / "out", tmp_path / "code"
    code.mkdir()
    (code / "a.py").write_text("x = 1\n")
    one = _example(src, "01_tiny", PRINTS)
    _example(src, "02_tiny", PRINTS)
    assert gallery.build(src, out, sources=(code,)) == ["01_tiny", "02_tiny"]
    assert gallery.build(src, out, sources=(code,)) == []  # a warm build runs nothing
    one.write_text(PRINTS.replace("Only that.", "Only this."))
    assert gallery.build(src, out, sources=(code,)) == ["01_tiny"]
    (code / "a.py").write_text("x = 2\n")  # the package's code changed: every page is stale
    assert gallery.build(src, out, sources=(code,)) == ["01_tiny", "02_tiny"]
    assert gallery.build(src, out, sources=(code,), fast=True) == ["01_tiny", "02_tiny"]  # another size
    assert "````text\nfast\n````" in (out / "01_tiny.md").read_text()
    one.unlink()  # a removed example's page goes too
    gallery.build(src, out, sources=(code,), fast=True)
    assert not (out / "01_tiny.md").exists() and not (out / "01_tiny").exists()


def test_a_failing_example_fails_the_build_with_its_error(tmp_path):
    src, out = tmp_path / "ex", tmp_path / "out"
    _example(src, "01_broken", '"""Broken.\n\nIt fails.\n"""\n\nraise ValueError("the plant is wrong")\n')
    with pytest.raises(gallery.ExampleError, match=r"01_broken\.py exited 1:[\s\S]*ValueError: the plant is wrong"):
        gallery.build(src, out, sources=())
    assert not (out / "01_broken.md").exists()  # no page of a failed run


def test_an_example_without_a_docstring_is_refused(tmp_path):
    path = _example(tmp_path, "01_bare", "print(1)\n")
    with pytest.raises(gallery.ExampleError, match="starts with a docstring"):
        gallery.split(path)


def test_a_hung_example_times_out(tmp_path):
    path = _example(tmp_path, "01_slow", '"""Slow.\n\nIt sleeps.\n"""\n\nimport time\n\ntime.sleep(30)\n')
    with pytest.raises(gallery.ExampleError, match="did not finish in 1 s"):
        gallery.run(path, tmp_path, timeout=1)


# ------------------------------------------------------------------------------------------ what the examples exposed


def test_map_ticks_and_labels_of_a_small_coordinate_are_not_rounded_to_whole_numbers(tmp_path, monkeypatch):
    """03_own_plant's damping c in [0.05, 0.5] was labelled 0, 0, 0 on the stability map's y axis, and its
    worst point "0 N s/m": the formatter assumed altitudes. Large values keep their thousands separators."""
    pytest.importorskip("matplotlib")
    from mecc_nlp import Envelope, Plant, PointSet, Problem, design
    from mecc_nlp.report import plots

    drawn = []
    save = plots.save_png
    monkeypatch.setattr(plots, "save_png", lambda fig, path: (drawn.append(fig), save(fig, path))[1])
    A0 = np.array([[0.0, 1.0], [-2.5, -0.275]])
    plant = Plant.affine(A0, (np.array([[0.0, 0.0], [-1.0, 0.0]]), np.array([[0.0, 0.0], [0.0, -1.0]])), [[0], [1]])
    env = Envelope(("k", "c"), ("N/m", "N s/m"), ((1.0, 4.0), (0.05, 0.5)), to_w=lambda c: np.asarray(c) - [2.5, 0.275])
    points = PointSet(w=np.zeros((1, 2)), coords=np.array([[2.5, 0.275]]))
    res = design(Problem(plant, np.eye(2), np.eye(1), np.eye(2), points, envelope=env), options={"grid": 11})
    for draw in (plots.stability_maps, plots.margin_maps):
        drawn.clear()
        draw([("c small", res)] if draw is plots.stability_maps else res, tmp_path / "map.png")
        ax = drawn[0].axes[0]
        labels = [t.get_text() for t in ax.get_yticklabels() if 0.05 <= t.get_position()[1] <= 0.5]
        assert len(set(labels)) == len(labels) > 2 and "0.1" in labels, f"{draw.__name__}: y ticks {labels}"
    assert "0.05 N s/m" in plots._worst_text(plots._map_data("c small", res))
    assert plots._tick(36_000.0) == "36,000" and plots._tick(290.0) == "290" and plots._tick(-0.25) == "-0.25"
