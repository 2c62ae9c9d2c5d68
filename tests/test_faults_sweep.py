"""Sweeps and their records under faults (issue 16): torn and malformed records, killed workers
and main processes, a full disk, concurrent sweeps, resume keys, retries and the sweep's own inputs.

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py`` (same form: what is wrong, and the
tests that check it, as "module::test").
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import mecc_nlp
from mecc_nlp import design
from mecc_nlp.cli import EXIT_FAILED, EXIT_INPUT, EXIT_NOT_STABILIZING, EXIT_OK, EXIT_SOLVER, _sweep_exit, main
from mecc_nlp.model.scenario import build, load
from mecc_nlp.studies import sweep as sw

from .helpers import strict_json_loads
from .test_sweep import SMALL

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

KINDS: list[tuple[str, list[str]]] = [
    (
        "a torn last line in a sweep's results.jsonl (the next record was appended onto it)",
        ["test_faults_sweep::test_a_torn_last_line_is_repaired_before_appending"],
    ),
    (
        "a full disk while a sweep writes a record (a traceback)",
        [
            "test_faults_sweep::test_a_full_disk_is_a_clean_error_and_the_records_before_it_survive",
            "test_faults_sweep::test_a_full_disk_while_repairing_or_writing_the_tables_is_a_clean_error",
        ],
    ),
    (
        "two sweeps into one folder at once (both designed everything)",
        [
            "test_faults_sweep::test_a_second_sweep_into_a_held_folder_is_refused",
            "test_faults_sweep::test_two_sweeps_started_together_write_each_record_once",
        ],
    ),
    (
        "a sweep worker killed with SIGKILL (BrokenProcessPool ended the sweep)",
        [
            "test_faults_sweep::test_a_killed_worker_is_an_error_row_and_the_rest_go_on",
            "test_faults_sweep::test_a_worker_killed_from_outside_is_its_row_s_error",
        ],
    ),
    (
        "a sweep's main process killed with SIGKILL (its workers ran on)",
        ["test_faults_sweep::test_killing_the_main_process_leaves_no_worker_and_a_rerun_completes"],
    ),
    (
        "SIGTERM to a command or a sweep's main process (it died by the signal without a word, exit -15)",
        [
            "test_faults_sweep::test_sigterm_to_the_main_process_stops_the_sweep_as_ctrl_c_does",
            "test_faults_sweep::test_a_worker_killed_from_outside_is_its_row_s_error",
            "test_faults_cli::test_sigterm_stops_a_command_as_ctrl_c_does",
        ],
    ),
    (
        "a sweep's error rows (never retried on resume)",
        ["test_faults_sweep::test_a_killed_worker_is_an_error_row_and_the_rest_go_on"],
    ),
    (
        "malformed lines in results.jsonl: garbage, a JSON list, missing fields (KeyError on resume)",
        ["test_faults_sweep::test_malformed_records_are_skipped_with_their_line_numbers"],
    ),
    (
        "a sweep resumed after its scenario file or options changed (old costs reused)",
        [
            "test_faults_sweep::test_resume_keys_cover_the_scenario_content",
            "test_faults_sweep::test_resume_keys_cover_the_package_and_the_options",
        ],
    ),
    (
        "--jobs far above the structures to design (forked them all)",
        ["test_faults_sweep::test_jobs_are_capped_at_the_tasks"],
    ),
    (
        "unknown states in a sweep's --states or --structures (found per row)",
        ["test_faults_sweep::test_unknown_states_are_refused_up_front"],
    ),
    (
        "one structure given twice in another order (designed twice)",
        ["test_faults_sweep::test_a_structure_is_a_set_of_states"],
    ),
    (
        "a sweep row that failed its checks (ranked among verified rows, exit 0)",
        [
            "test_faults_sweep::test_failed_rows_rank_after_verified_ones_and_set_the_exit_code",
            "test_faults_sweep::test_the_sweep_exit_code_is_its_worst_row",
        ],
    ),
    (
        "an unreachable Dask scheduler, or no dask (a traceback)",
        [
            "test_faults_sweep::test_an_unreachable_dask_scheduler_is_a_clean_error",
            "test_faults_sweep::test_a_real_unreachable_scheduler_is_a_clean_error",
        ],
    ),
    (
        "bad sweep inputs of every kind, a scenario raising for one structure (a traceback)",
        [
            "test_faults_sweep::test_no_sweep_input_prints_a_traceback",
            "test_faults_sweep::test_a_scenario_that_raises_or_exits_for_a_structure_is_that_row_s_error",
        ],
    ),
    (
        "non-finite numbers in a sweep's JSON (not strict JSON)",
        ["test_faults_sweep::test_every_json_the_sweep_writes_is_strict"],
    ),
]


def _lines(out: Path) -> list[dict]:
    """Every line of results.jsonl, parsed strictly (a bad line fails the test)."""
    return [strict_json_loads(x, "sweep") for x in (out / "results.jsonl").read_text().splitlines()]


def _one_each(out: Path, n: int) -> list[dict]:
    lines = _lines(out)
    assert len(lines) == n and len({r["key"] for r in lines}) == n
    assert len({frozenset(r["structure"].split(",")) for r in lines}) == n
    assert all(sw._invalid(r) is None and r["status"] != "error" for r in lines)
    return lines


@pytest.fixture
def small(tmp_path):
    f = tmp_path / "small.py"
    f.write_text(SMALL)
    return str(f)


def _argv(small, out, states="x1,x2,x3", *more):
    return ["sweep", small, "--states", states, "--jobs", "1", "--out", str(out), *more]


def _env(**extra):
    root = str(Path(__file__).resolve().parents[1])
    path = os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])
    return dict(os.environ, PYTHONPATH=path, PYTHONWARNINGS="ignore", OPENBLAS_NUM_THREADS="1", **extra)


def _cli(small, out, *more):
    return [sys.executable, "-m", "mecc_nlp.cli", "sweep", small, "--states", "x1,x2,x3", "--out", str(out), *more]


# ------------------------------------------------------------------ the records file


def test_a_torn_last_line_is_repaired_before_appending(small, tmp_path, capsys):
    out = tmp_path / "torn"
    assert main(_argv(small, out, "x1,x2")) == EXIT_OK
    log = out / "results.jsonl"
    fragment = b'{"key": "0123", "structure": "x1,x2", "stat'
    with open(log, "ab") as f:
        f.write(fragment)  # a crash mid-write
    capsys.readouterr()
    assert main(_argv(small, out)) == EXIT_OK
    err = capsys.readouterr().err
    assert "ends in an incomplete line" in err and "removed before appending" in err
    _one_each(out, 7)
    assert fragment in (out / sw.REJECTED_NAME).read_bytes()  # nothing is lost
    # a whole record that lost only its newline is kept, not redesigned
    log.write_bytes(log.read_bytes().rstrip(b"\n"))
    before = {r["key"]: r["time_s"] for r in _lines(out)}
    assert main(_argv(small, out)) == EXIT_OK
    assert "incomplete" not in capsys.readouterr().err
    assert {r["key"]: r["time_s"] for r in _one_each(out, 7)} == before


def test_a_full_disk_is_a_clean_error_and_the_records_before_it_survive(small, tmp_path, capsys, monkeypatch):
    out = tmp_path / "full"
    calls = []

    def full(fd, data):
        calls.append(len(data))
        if len(calls) == 3:
            os.write(fd, bytes(data[:20]))  # part of the line reaches the disk, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return os.write(fd, data)

    monkeypatch.setattr(sw, "_write", full)
    assert main(_argv(small, out)) == EXIT_INPUT
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err and cap.out == ""
    assert "mecc-nlp: error: cannot write to" in cap.err and "No space left on device" in cap.err
    assert "the 2 records before it are intact" in cap.err and "rerun the same command" in cap.err
    assert "free some space" in cap.err
    assert len(_lines(out)) == 2  # the two before it, and no torn line
    monkeypatch.undo()
    assert main(_argv(small, out)) == EXIT_OK
    _one_each(out, 7)


def test_a_full_disk_while_repairing_or_writing_the_tables_is_a_clean_error(small, tmp_path, capsys, monkeypatch):
    out = tmp_path / "full2"
    assert main(_argv(small, out, "x1,x2")) == EXIT_OK
    log = out / "results.jsonl"
    torn = log.read_bytes() + b'{"key": "12'
    log.write_bytes(torn)
    capsys.readouterr()

    def full(*args, **kw):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(sw, "atomic_write", full)
    assert main(_argv(small, out, "x1,x2")) == EXIT_INPUT  # the repair cannot be written
    cap = capsys.readouterr()
    assert "cannot repair" in cap.err and "free some space" in cap.err and "Traceback" not in cap.err
    assert log.read_bytes() == torn  # left as it was
    monkeypatch.undo()
    assert main(_argv(small, out, "x1,x2")) == EXIT_OK
    monkeypatch.setattr(sw, "atomic_write", full)
    capsys.readouterr()
    assert main(_argv(small, out, "x1,x2")) == EXIT_INPUT  # the tables cannot be written
    cap = capsys.readouterr()
    assert "cannot write the tables" in cap.err and "results.jsonl is complete" in cap.err and cap.out == ""
    _one_each(out, 3)


def test_a_second_sweep_into_a_held_folder_is_refused(small, tmp_path, capsys):
    fcntl = pytest.importorskip("fcntl")
    out = tmp_path / "held"
    out.mkdir()
    fd = os.open(out / sw.LOCK_NAME, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running sweep holds it
        assert main(_argv(small, out)) == EXIT_INPUT
        cap = capsys.readouterr()
        assert f"another sweep is writing to {out}" in cap.err and "another --out" in cap.err
        assert cap.out == "" and not (out / "results.jsonl").exists()
    finally:
        os.close(fd)
    assert main(_argv(small, out)) == EXIT_OK  # released: the folder is free again
    _one_each(out, 7)


@pytest.mark.slow
def test_two_sweeps_started_together_write_each_record_once(small, tmp_path):
    out = tmp_path / "both"
    env = _env(MECC_TEST_SLOW="0.3")
    procs = [
        subprocess.Popen(_cli(small, out, "--jobs", "1"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
        for _ in range(2)
    ]
    results = [(p.wait(timeout=120), p.stderr.read().decode()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [EXIT_OK, EXIT_INPUT], results
    refused = next(err for code, err in results if code == EXIT_INPUT)
    assert "another sweep is writing to" in refused and "Traceback" not in refused
    _one_each(out, 7)


# ------------------------------------------------------------------ killed processes


def test_a_killed_worker_is_an_error_row_and_the_rest_go_on(small, tmp_path, capsys, monkeypatch):
    out = tmp_path / "oom"
    monkeypatch.setenv(sw.KILL_HOOK, "x2")  # the worker that takes x2 dies as the OOM killer does it
    assert main(_argv(small, out, "x1,x2,x3", "--jobs", "2")) == EXIT_FAILED
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err and "1 error" in cap.err and "retry" in cap.err
    rows = {r["structure"]: r for r in _lines(out)}
    assert len(rows) == 7
    assert rows["x2"]["status"] == "error" and rows["x2"]["message"].startswith("worker killed by SIGKILL")
    assert all(r["status"] != "error" for s, r in rows.items() if s != "x2")
    monkeypatch.delenv(sw.KILL_HOOK)
    assert main(_argv(small, out, "x1,x2,x3", "--jobs", "2")) == EXIT_OK  # the error row is retried
    assert "retrying 1 structure that ended in an error last time: x2" in capsys.readouterr().err
    assert {r["structure"]: r["status"] for r in _one_each(out, 7)}["x2"] == "not_stabilizing"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads worker pids from /proc (Linux)")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_worker_killed_from_outside_is_its_row_s_error(sig, small, tmp_path, capsys):
    out = tmp_path / "outside"
    env = _env(MECC_TEST_SLOW="1")
    proc = subprocess.Popen(_cli(small, out, "--jobs", "2"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    deadline = time.time() + 60
    while time.time() < deadline and len(_children(proc.pid)) < 2:
        time.sleep(0.05)
    time.sleep(0.5)  # inside its first design
    os.kill(_children(proc.pid)[0], sig)  # as the OOM killer does (SIGKILL), or a kill PID (SIGTERM)
    code = proc.wait(timeout=120)
    err = proc.stderr.read().decode()
    assert "Traceback" not in err
    rows = _lines(out)
    errors = [r for r in rows if r["status"] == "error"]
    assert len(rows) == 7 and len(errors) == 1 and code == EXIT_FAILED
    assert errors[0]["message"].startswith(f"worker killed by {sig.name}")  # not the CLI's SIGTERM handler
    assert main(_argv(small, out)) == EXIT_OK  # retried
    capsys.readouterr()
    _one_each(out, 7)


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie has exited


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads worker pids from /proc (Linux)")
def _started_sweep(small, out, stream):
    """A two-worker sweep in its own process, once its first record is on disk: (process, log, worker pids)."""
    env = _env(MECC_TEST_SLOW="0.5")
    proc = subprocess.Popen(_cli(small, out, "--jobs", "2"), stdout=stream, stderr=stream, env=env, text=True)
    log = out / "results.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and not (log.exists() and log.read_text().count("\n") >= 1):
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert workers and proc.poll() is None
    return proc, log, workers


def test_killing_the_main_process_leaves_no_worker_and_a_rerun_completes(small, tmp_path, capsys):
    out = tmp_path / "main"
    proc, log, workers = _started_sweep(small, out, subprocess.DEVNULL)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "a worker outlived the sweep's main process"
    assert 1 <= len(sw.read_records(log)) < 7
    assert main(_argv(small, out)) == EXIT_OK
    capsys.readouterr()
    _one_each(out, 7)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads worker pids from /proc (Linux)")
def test_sigterm_to_the_main_process_stops_the_sweep_as_ctrl_c_does(small, tmp_path, capsys):
    """kill PID (a batch system's time limit): exit 130 with a message (it died by the signal, wordless),
    no worker left, the records intact and a rerun completes."""
    out = tmp_path / "term"
    proc, log, workers = _started_sweep(small, out, subprocess.PIPE)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "terminated (SIGTERM); rerun the same command to resume" in err
    assert "Traceback" not in err
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "a worker outlived the terminated sweep"
    assert 1 <= len(_lines(out)) < 7  # every line a whole record
    assert main(_argv(small, out)) == EXIT_OK
    capsys.readouterr()
    _one_each(out, 7)


# ------------------------------------------------------------------ resuming


def test_malformed_records_are_skipped_with_their_line_numbers(small, tmp_path, capsys):
    out = tmp_path / "bad"
    assert main(_argv(small, out, "x1")) == EXIT_OK
    log = out / "results.jsonl"
    good = log.read_text().strip()
    rec = strict_json_loads(good, "sweep")
    nan = json.dumps({**rec, "structure": "x2", "key": "nan-record", "max_real_eig": float("nan")})  # an old file's
    lines = [
        "garbage here",
        "[1, 2, 3]",
        '{"key": "abc"}',
        good,
        json.dumps({**rec, "key": "typed", "cost": "high"}),
        nan,
        '"a string"',
        json.dumps({**rec, "key": "liar", "status": "error", "success": True}),
        json.dumps({**rec, "status": "error", "success": False, "message": "an older run's error"}),
    ]
    log.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    assert main(_argv(small, out, "x1,x2")) == EXIT_OK
    err = capsys.readouterr().err
    assert "Traceback" not in err
    whys = ["not JSON", "a JSON list", "a record without structure", None, "a record whose cost has the wrong type"]
    for n, why in [*enumerate(whys, 1), (7, "a JSON str"), (8, "a record claiming success with status 'error'")]:
        if why is None:
            continue
        assert f"line {n}: {why}" in err
    assert "line 4" not in err and "line 6" not in err and "line 9" not in err and "retrying" not in err
    kept = {r["key"]: r for r in _lines(out)}  # strict JSON again: the NaN became null
    assert kept[rec["key"]] == rec  # the design, not the error after it, reused and not redesigned
    assert kept["nan-record"]["max_real_eig"] is None
    assert len((out / sw.REJECTED_NAME).read_text().splitlines()) == 6
    assert len(_lines(out)) == 4  # one line per key: x1, x2, x1,x2 and the NaN record


def test_resume_keys_cover_the_scenario_content(small, tmp_path, capsys):
    out = tmp_path / "edit"
    assert main(_argv(small, out, "x1,x2", "--json")) == EXIT_OK
    old = {r["structure"]: r for r in strict_json_loads(capsys.readouterr().out, "sweep")}
    Path(small).write_text(SMALL.replace("np.eye(3), np.eye(1), np.eye(3)", "np.eye(3), 4 * np.eye(1), np.eye(3)"))
    assert main(_argv(small, out, "x1,x2", "--json")) == EXIT_OK
    new = {r["structure"]: r for r in strict_json_loads(capsys.readouterr().out, "sweep")}
    for fb in ("x1", "x1,x2"):
        ref = design(build(load(small), feedback=fb))
        assert new[fb]["cost"] == pytest.approx(ref.fun, rel=1e-10)
        assert new[fb]["cost"] != pytest.approx(old[fb]["cost"], rel=1e-3)


def test_resume_keys_cover_the_package_and_the_options(small, monkeypatch):
    bundled = sw.scenario_identity("rpv_lateral")
    source = Path(load("rpv_lateral").__file__).read_bytes()
    import hashlib

    assert hashlib.sha256(source).hexdigest() in bundled and bundled[-1].startswith(mecc_nlp.__version__ + " ")
    a = sw._key(bundled, "v,p", {"points": 4}, {"method": "auto"})
    assert a == sw._key(bundled, "p,v", {"points": 4}, {"method": "auto"})  # a set of states
    assert a != sw._key(bundled, "v,p", {"points": 9}, {"method": "auto"})
    assert a != sw._key(bundled, "v,p", {"points": 4}, {"method": "reduced"})
    assert a != sw._key(bundled, "v,p", {"points": 4, "atmosphere": "isa"}, {"method": "auto"})
    monkeypatch.setattr(mecc_nlp, "__version__", "99.0")
    assert sw._key(sw.scenario_identity("rpv_lateral"), "v,p", {"points": 4}, {"method": "auto"}) != a
    assert sw.scenario_identity(small)[1] == hashlib.sha256(Path(small).read_bytes()).hexdigest()


# ------------------------------------------------------------------ the sweep's own inputs


def test_jobs_are_capped_at_the_tasks(small, tmp_path, capsys, monkeypatch):
    assert sw.workers(1000, 3) == 3 and sw.workers(2, 3) == 2
    assert sw.workers(1000, 1000) == max(8, 4 * (os.cpu_count() or 1))
    seen = []
    pool = sw._pool
    monkeypatch.setattr(sw, "_pool", lambda tasks, jobs, fd: (seen.append(jobs), pool(tasks, jobs, fd))[1])
    assert main(["sweep", small, "--structures", "x1;x2;x1,x2", "--jobs", "1000", "--out", str(tmp_path / "j")]) == 0
    capsys.readouterr()
    assert seen == [3]
    _one_each(tmp_path / "j", 3)


def test_unknown_states_are_refused_up_front(small, tmp_path, capsys):
    for more in (["--states", "x1,zz"], ["--states", "x1", "--structures", "x2;x3,q"]):
        out = tmp_path / "u"
        assert main(["sweep", small, *more, "--out", str(out)]) == EXIT_INPUT
        cap = capsys.readouterr()
        assert cap.out == "" and "Traceback" not in cap.err
        assert "unknown state" in cap.err and "has: x1, x2, x3" in cap.err
        assert ("'zz'" if "zz" in more[1] else "'q'") in cap.err
        assert not out.exists()  # refused before any design
    # a scenario whose structures name outputs, not states (COMPleib's AC15: x1..x4 measured as y1..y3)
    assert main(["sweep", "compleib", "--states", "y1,x1", "--out", str(tmp_path / "c")]) == EXIT_INPUT
    cap = capsys.readouterr()
    assert "structure 'x1'" in cap.err and "y1, y2, y3" in cap.err and "Traceback" not in cap.err
    assert not (tmp_path / "c").exists()


def test_a_structure_is_a_set_of_states(small, tmp_path, capsys):
    assert sw.structures(["p", "r"], ["r,p", "p, p", "r ,p,"]) == ["p", "r", "p,r"]
    assert sw.structures([], ["r,p", "p,r"]) == ["r,p"]
    out = tmp_path / "set"
    assert main(_argv(small, out, "x1,x2", "--structures", "x2,x1;x1,x1")) == EXIT_OK
    _one_each(out, 3)
    before = {r["key"]: r["time_s"] for r in _lines(out)}
    capsys.readouterr()
    assert main(["sweep", small, "--structures", "x2,x1", "--jobs", "1", "--out", str(out), "--json"]) == EXIT_OK
    assert strict_json_loads(capsys.readouterr().out, "sweep")[0]["structure"] == "x1,x2"  # the record of the same set
    assert {r["key"]: r["time_s"] for r in _one_each(out, 3)} == before


def test_failed_rows_rank_after_verified_ones_and_set_the_exit_code(small, tmp_path, capsys, monkeypatch):
    real = sw.run_one

    def failing(scenario, feedback, *rest):
        rec = real(scenario, feedback, *rest)
        if feedback == "x1,x2,x3":  # the cheapest design fails the envelope post-check
            rec.update(status="postcheck_failed", success=False, message="unstable at an envelope point")
        return rec

    monkeypatch.setattr(sw, "run_one", failing)
    out = tmp_path / "pc"
    assert main(_argv(small, out)) == EXIT_FAILED
    assert "1 failed a check" in capsys.readouterr().err
    rows = [line.split("|")[1].strip() for line in (out / "table.md").read_text().splitlines()[2:]]
    assert rows.index("x1,x2,x3") > max(rows.index(s) for s in ("x1", "x1,x2", "x1,x3"))  # after the verified
    assert rows.index("x1,x2,x3") < min(rows.index(s) for s in ("x2", "x3", "x2,x3"))  # before the verdicts
    csv_rows = [r["structure"] for r in csv.DictReader(io.StringIO((out / "table.csv").read_text()))]
    assert csv_rows.index("x1,x2,x3") > csv_rows.index("x1")


def test_the_sweep_exit_code_is_its_worst_row():
    ok = {"status": "optimal", "success": True}
    verdict = {"status": "not_stabilizing", "success": False}
    solver = {"status": "max_iter", "success": False}
    for status in ("postcheck_failed", "verification_failed", "saddle", "error"):
        assert _sweep_exit([ok, verdict, solver, {"status": status, "success": False}]) == EXIT_FAILED
    assert _sweep_exit([ok, verdict, solver]) == EXIT_SOLVER
    assert _sweep_exit([verdict, verdict]) == EXIT_NOT_STABILIZING
    assert _sweep_exit([ok, verdict]) == EXIT_OK


def test_an_unreachable_dask_scheduler_is_a_clean_error(small, tmp_path, capsys, monkeypatch):
    argv = _argv(small, tmp_path / "d", "x1") + ["--executor", "dask", "--scheduler", "tcp://127.0.0.1:1"]
    try:
        import distributed
    except ImportError:
        distributed = None
    if distributed is not None:
        for exc in (OSError("Timed out trying to connect to tcp://127.0.0.1:1 after 30 s"), TimeoutError("slow")):

            def refuse(*a, exc=exc, **k):
                raise exc

            monkeypatch.setattr(distributed, "Client", refuse)
            assert main(argv) == EXIT_INPUT
            cap = capsys.readouterr()
            assert "cannot reach the Dask scheduler at 'tcp://127.0.0.1:1'" in cap.err and "Traceback" not in cap.err
            assert cap.out == ""
    monkeypatch.setitem(sys.modules, "distributed", None)  # dask not installed
    assert main(argv) == EXIT_INPUT
    cap = capsys.readouterr()
    assert "pip install 'mecc-nlp[dask]'" in cap.err and "Traceback" not in cap.err and cap.out == ""


@pytest.mark.slow
def test_a_real_unreachable_scheduler_is_a_clean_error(small, tmp_path):
    pytest.importorskip("distributed", reason="the dask extra is not installed")
    cmd = _cli(small, tmp_path / "d", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:1")
    env = _env(DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="2s")
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == EXIT_INPUT and done.stdout == ""
    assert "cannot reach the Dask scheduler" in done.stderr and "Traceback" not in done.stderr


BAD = {
    "jobs zero": ["--jobs", "0"],
    "jobs negative": ["--jobs", "-3"],
    "jobs not a number": ["--jobs", "many"],
    "no states": ["--states", ""],
    "a state twice": ["--states", "x1,x1"],
    "only separators": ["--states", ",", "--structures", ";;"],
    "scheduler without dask": ["--scheduler", "tcp://127.0.0.1:1"],
    "unknown executor": ["--executor", "spark"],
    "zero points": ["--points", "0"],
    "unknown scenario option": ["--set", "bogus=1"],
    "out is a file": ["--out", "FILE"],
    "unknown method": ["--method", "magic"],
    "too many states": ["--states", ",".join(f"s{i}" for i in range(17))],
    "points given twice": ["--points", "4", "--set", "points=9"],
    "out is '-'": ["--out", "-"],
    "out is ''": ["--out", ""],
    "results.jsonl is a folder": ["--out", "JSONL_DIR"],
}


@pytest.mark.parametrize("case", list(BAD))
def test_no_sweep_input_prints_a_traceback(case, small, tmp_path, capsys):
    argv = ["sweep", small, "--states", "x1,x2", "--out", str(tmp_path / "o"), "--jobs", "1"]
    more = [str(tmp_path / "a_file") if a == "FILE" else a for a in BAD[case]]
    (tmp_path / "a_file").write_text("")
    (tmp_path / "jd" / "results.jsonl").mkdir(parents=True)
    more = [str(tmp_path / "jd") if a == "JSONL_DIR" else a for a in more]
    argv += more
    if "--states" in more:  # replace the default
        i = argv.index("--states")
        del argv[i : i + 2]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusal (usage and a message, exit 2)
        code = exc.code
    cap = capsys.readouterr()
    assert code == EXIT_INPUT and cap.out == "" and "Traceback" not in cap.err
    assert "error:" in cap.err
    for missing in ("missing.py", "rpv_latteral"):
        assert main(["sweep", missing, "--states", "v"]) == EXIT_INPUT
        assert "Traceback" not in capsys.readouterr().err


def test_a_scenario_that_raises_or_exits_for_a_structure_is_that_row_s_error(tmp_path, capsys):
    f = tmp_path / "raising.py"
    hook = "    if feedback == 'x3':\n        raise RuntimeError('no x3 here')\n"
    hook += "    if feedback == 'x2':\n        raise SystemExit(5)\n"
    f.write_text(SMALL.replace("    time.sleep(", hook + "    time.sleep(", 1))
    for jobs in ("1", "2"):
        out = tmp_path / f"r{jobs}"
        argv = ["sweep", str(f), "--states", "x1,x2,x3", "--jobs", jobs, "--out", str(out), "--json"]
        assert main(argv) == EXIT_FAILED
        cap = capsys.readouterr()
        assert "Traceback" not in cap.out + cap.err
        rows = {r["structure"]: r for r in strict_json_loads(cap.out, "sweep")}
        assert rows["x3"]["status"] == "error"
        assert rows["x3"]["message"].startswith("scenario 'raising.py' failed to build its problem")
        assert rows["x3"]["message"].endswith("RuntimeError: no x3 here")
        assert rows["x2"]["status"] == "error" and "called sys.exit(5)" in rows["x2"]["message"]
        assert sum(r["status"] == "error" for r in rows.values()) == 2
        logged = {r["structure"]: r for r in _lines(out)}
        assert "RuntimeError: no x3 here" in logged["x3"]["traceback"]  # the file keeps where it failed


def test_every_json_the_sweep_writes_is_strict(small, tmp_path, capsys, monkeypatch):
    real = sw.run_one

    def non_finite(*args):
        rec = real(*args)
        rec.update(min_damping=float("nan"), envelope_cost=float("inf"))  # as a post-check may report
        return rec

    monkeypatch.setattr(sw, "run_one", non_finite)
    out = tmp_path / "strict"
    assert main(_argv(small, out, "x1,x2", "--json")) == EXIT_OK
    printed = strict_json_loads(capsys.readouterr().out, "sweep")
    assert len(printed) == 3 and all(r["min_damping"] is None and r["envelope_cost"] is None for r in printed)
    assert all(r["min_damping"] is None for r in _one_each(out, 3))
    rows = list(csv.DictReader(io.StringIO((out / "table.csv").read_text())))
    assert len(rows) == 3 and all(isinstance(strict_json_loads(r["gain"]), (list, type(None))) for r in rows)
