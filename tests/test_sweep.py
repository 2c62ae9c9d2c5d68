"""Sweeps: every combination of states, in parallel, resumable after an interruption."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from mecc_nlp import Envelope, design
from mecc_nlp.cli import EXIT_OK, main
from mecc_nlp.model.scenario import build, load
from mecc_nlp.studies.sweep import read_records, structures

from .helpers import strict_json_loads

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

SMALL = """
import numpy as np
from mecc_nlp import Plant, PointSet, Problem

NAMES = ("x1", "x2", "x3")

def problem(*, points=None, feedback=None):
    import os, time

    time.sleep(float(os.environ.get("MECC_TEST_SLOW", "0")))  # lets a test interrupt a sweep midway
    # three states, one input; an unstable mode that x1 alone cannot fix for every point
    w = np.linspace(-0.5, 0.5, 3 if points is None else points)[:, None]
    A = lambda wi: np.array([[0.1 + wi[0], 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, -2.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    mask = np.ones((1, 3), bool) if feedback is None else np.array([[n in feedback.split(",") for n in NAMES]])
    return Problem(Plant(A, B), np.eye(3), np.eye(1), np.eye(3), PointSet(w), mask=mask, state_names=NAMES)
"""


@pytest.fixture
def small(tmp_path):
    f = tmp_path / "small.py"
    f.write_text(SMALL)
    return str(f)


def test_structures_are_every_non_empty_subset():
    s = structures("v,p,r,phi,delta_a".split(","), ["p,r", "v, phi"])  # both already subsets
    assert len(s) == 31 and s[:5] == ["v", "p", "r", "phi", "delta_a"] and s[-1] == "v,p,r,phi,delta_a"
    assert structures(["v", "p"], ["r, phi"]) == ["v", "p", "v,p", "r,phi"]


@pytest.mark.slow
def test_sweep_equals_single_designs_and_jobs_do_not_change_it(small, tmp_path, capsys):
    codes = []
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}"
        codes.append(main(["sweep", small, "--states", "x1,x2,x3", "--jobs", jobs, "--out", str(out), "--json"]))
    capsys.readouterr()
    assert codes == [EXIT_OK, EXIT_OK]
    one = sorted(read_records(tmp_path / "j1" / "results.jsonl").values(), key=lambda r: r["structure"])
    two = sorted(read_records(tmp_path / "j2" / "results.jsonl").values(), key=lambda r: r["structure"])
    assert len(one) == len(two) == 7
    strip = lambda r: {k: v for k, v in r.items() if k not in ("time_s",)}  # noqa: E731
    assert [strip(r) for r in one] == [strip(r) for r in two]
    for r in one:
        ref = design(build(load(small), feedback=r["structure"]))
        assert r["status"] == ref.status
        if ref.success:
            assert r["cost"] == pytest.approx(ref.fun, rel=1e-12)
    assert (tmp_path / "j1" / "table.md").read_text().count("\n") == 2 + 7
    assert (tmp_path / "j1" / "table.csv").read_text().splitlines()[0].startswith("structure,status")


@pytest.mark.slow
def test_rpv_table3_structures_match_single_designs(tmp_path, capsys):
    out = tmp_path / "rpv"
    table3 = "p;p,r;p,phi;v,p;v,p,r;v,p,phi;p,r,phi;v,p,r,phi;r"
    assert main(["sweep", "rpv_lateral", "--structures", table3, "--jobs", "2", "--out", str(out), "--json"]) == EXIT_OK
    records = {r["structure"]: r for r in strict_json_loads(capsys.readouterr().out, "sweep")}
    from .test_agreement import MEASURED_TABLE3, PAPER_TABLE3

    for fb, cost in MEASURED_TABLE3.items():
        assert records[fb]["success"] and records[fb]["cost"] == pytest.approx(cost, rel=1e-6)
        assert records[fb]["cost"] == pytest.approx(PAPER_TABLE3[fb], rel=0.003)
    assert records["r"]["status"] == "not_stabilizing" and records["r"]["gain"] is None


@pytest.mark.slow
def test_interrupted_sweep_resumes_complete_and_without_duplicates(small, tmp_path):
    out = tmp_path / "int"
    cmd = [
        sys.executable,
        "-m",
        "mecc_nlp.cli",
        "sweep",
        small,
        "--states",
        "x1,x2,x3",
        "--jobs",
        "1",
        "--out",
        str(out),
    ]
    env = dict(os.environ, PYTHONWARNINGS="ignore", MECC_TEST_SLOW="0.4")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    log = out / "results.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and log.read_text().count("\n") >= 2):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) in (0, 130)
    partial = read_records(log)
    assert 2 <= len(partial) < 7  # what finished before the signal is intact and readable
    assert main(["sweep", small, "--states", "x1,x2,x3", "--jobs", "1", "--out", str(out), "--json"]) == EXIT_OK
    lines = [strict_json_loads(x, "sweep") for x in log.read_text().splitlines()]
    keys = [r["key"] for r in lines]
    assert len(keys) == len(set(keys)) == 7  # complete, no structure designed twice


@pytest.mark.slow
def test_dask_executor_on_a_local_cluster(small, tmp_path, capsys):
    pytest.importorskip("distributed", reason="the dask extra is not installed (pip install 'mecc-nlp[dask]')")
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / "dask"
        argv = ["sweep", small, "--states", "x1,x2,x3", "--executor", "dask", "--scheduler", cluster.scheduler_address]
        assert main(argv + ["--out", str(out), "--json"]) == EXIT_OK
    dask_records = sorted(read_records(out / "results.jsonl").values(), key=lambda r: r["structure"])
    assert main(["sweep", small, "--states", "x1,x2,x3", "--jobs", "1", "--out", str(tmp_path / "one"), "--json"]) == 0
    capsys.readouterr()
    one = sorted(read_records(tmp_path / "one" / "results.jsonl").values(), key=lambda r: r["structure"])
    strip = lambda r: {k: v for k, v in r.items() if k != "time_s"}  # noqa: E731
    assert [strip(r) for r in dask_records] == [strip(r) for r in one]


def test_progress_bars_show_only_when_asked(small, tmp_path, capsys):
    from mecc_nlp.studies.refine import refine
    from mecc_nlp.studies.sweep import sweep

    sweep(small, ["x1,x2,x3", "x3"], tmp_path / "p", jobs=1, progress=True)
    assert "2/2" in capsys.readouterr().err
    sweep(small, ["x2,x3"], tmp_path / "q", jobs=1, progress=False)
    assert capsys.readouterr().err == ""
    p = build(load(small))
    p = p._replace(envelope=Envelope(("w1",), ("",), ((-0.5, 0.5),), lambda c: c))
    refine(p, progress=True)
    assert "refinement rounds [" in capsys.readouterr().err
