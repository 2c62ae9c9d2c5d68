"""Sweeps: every combination of measured states, designed in parallel, resumable.

``mecc-nlp sweep SCENARIO --states v,p,r,phi,delta_a`` designs every non-empty
subset of the states (31 for five; the paper's Table 3 generalised) plus any
structures given explicitly (a structure is a set of states: ``p,r`` and ``r,p``
are one), on a pool of worker processes. Each finished design is appended to
``DIR/results.jsonl`` as one line, flushed to disk at once, so an interrupted
sweep loses nothing that finished; running the same command again with the same
DIR skips what is done and retries the structures that ended in an error. The
final table (verified rows first, by cost) is written atomically as
``DIR/table.md`` and ``DIR/table.csv``. A structure that cannot stabilize is a
row with its verdict; a design that raises, or whose worker is killed, is a row
with its error; neither stops the others.

Records are keyed by everything that decides the design: the scenario's content
(a file's bytes; a bundled scenario's source and the package version), the
structure, and the scenario and design options. One sweep at a time writes to a
DIR (a lock on ``DIR/.sweep.lock``); a torn last line (a crash or a full disk
mid-write) and malformed lines are repaired before anything is appended, the
rejected text kept in ``DIR/results.rejected.txt``.

For tests only: the environment variable ``MECC_NLP_TEST_KILL_STRUCTURE``, set to
a structure, makes the worker process that picks it up kill itself with SIGKILL
(as the out-of-memory killer would); it has no effect on designs run in the main
process (``jobs=1``).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import itertools
import json
import os
import signal
import sys
import threading
import time
import traceback
import warnings
from collections import deque
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from mecc_nlp.errors import MeccError, MeccWarning, OptionError, ProblemError
from mecc_nlp.report.schema import SCHEMA_VERSION
from mecc_nlp.report.text import atomic_write, markdown_table, progress_bar, table
from mecc_nlp.result import strict_json

if TYPE_CHECKING:
    from mecc_nlp.model.problem import Problem

LOCK_NAME = ".sweep.lock"
REJECTED_NAME = "results.rejected.txt"
MAX_STATES = 16  # --states: at most 65,535 structures
KILL_HOOK = "MECC_NLP_TEST_KILL_STRUCTURE"  # tests only: see the module's docstring

#: The fields every record has, and their types (a line without them is skipped on resume).
_REQUIRED = {"key": str, "structure": str, "status": str, "success": bool, "message": str}
#: Fields that, when present, are a number or null.
_NUMBERS = ("cost", "envelope_cost", "max_real_eig", "min_damping", "time_s", "iterations")
#: Statuses after which the design failed a check (the command line's exit 1).
_CHECK_FAILED = ("verification_failed", "saddle", "postcheck_failed")


class SweepError(MeccError, OSError):
    """A sweep cannot go on: its folder is locked by another sweep, a write failed, a cluster is unreachable."""


def _names(structure: str) -> list[str]:
    """The states of a structure, stripped, each once, in the given order."""
    return list(dict.fromkeys(x.strip() for x in structure.split(",") if x.strip()))


def structures(states: Sequence[str], explicit: Sequence[str] = ()) -> list[str]:
    """Every non-empty subset of ``states`` (by size, then in the given order), then ``explicit``.

    A structure is a set of states: one given twice, in any order, is designed once.
    """
    states = [s.strip() for s in states if s.strip()]
    if not states and not any(_names(s) for s in explicit):
        raise ProblemError("a sweep needs states to combine (--states) or structures (--structures)")
    if len(set(states)) != len(states):
        raise ProblemError(f"--states names a state twice: {states}")
    if len(states) > MAX_STATES:
        raise ProblemError(
            f"--states names {len(states)} states, {2 ** len(states) - 1:,} structures; a sweep combines at most "
            f"{MAX_STATES} ({2**MAX_STATES - 1:,} structures): give fewer states, or list --structures"
        )
    out = [",".join(c) for k in range(1, len(states) + 1) for c in itertools.combinations(states, k)]
    seen = {frozenset(s.split(",")) for s in out}
    for s in explicit:
        names = _names(s)
        if names and frozenset(names) not in seen:
            seen.add(frozenset(names))
            out.append(",".join(names))
    return out


def check_states(scenario: str, feedbacks: Sequence[str], scenario_options: dict) -> None:
    """Refuse, before any design, structures that name signals the scenario does not have.

    The scenario is built once without a structure: its output names are the names a
    structure may use; a name that is neither an output nor a state is refused (a scenario
    that ignored it would design another structure under its name), and a structure naming
    a state that is not an output is built on its own, refused if the scenario refuses it.
    A bad scenario option is refused here too; a scenario that fails to build for another
    reason is left to the rows (each records its error).
    """
    from mecc_nlp.model.scenario import build, load

    module = load(scenario)

    def probe(**feedback: Any) -> Problem:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeccWarning)
            return build(module, **feedback, **scenario_options)

    try:
        problem = probe()
    except MeccError:
        raise
    except Exception:  # noqa: BLE001 - the rows will record it, one by one
        return
    valid = list(problem.output_names)
    for fb in feedbacks:
        unknown = [n for n in _names(fb) if n not in valid and n not in problem.state_names]
        if unknown:
            from mecc_nlp.errors import did_you_mean

            raise ProblemError(
                f"unknown state{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} in the sweep's "
                f"structure {fb!r}{did_you_mean(unknown, valid)}; scenario {scenario!r} has: {', '.join(valid)}"
            )
        if any(n not in valid for n in _names(fb)):  # a state that is not an output: the scenario decides
            try:
                probe(feedback=fb)
            except MeccError as exc:
                raise ProblemError(f"structure {fb!r}: {exc}") from None
            except Exception:  # noqa: BLE001 - as above
                continue


def scenario_identity(scenario: str) -> list:
    """What the records' keys know of the scenario: a file's content, or a bundled scenario's
    name, source and the package version (a changed file or a new version is designed anew)."""
    import casadi

    import mecc_nlp

    # the solver too, and the records' schema: a record of another schema version is designed anew
    casadi_version = casadi.__version__  # type: ignore[attr-defined]  # (casadi's stubs do not declare it)
    versions = f"{mecc_nlp.__version__} casadi {casadi_version} schema {SCHEMA_VERSION}"
    if scenario.endswith(".py") or "/" in scenario or "\\" in scenario:
        return ["file", hashlib.sha256(Path(scenario).read_bytes()).hexdigest(), versions]
    import importlib

    module = importlib.import_module(f"mecc_nlp.scenarios.{scenario}")
    file = getattr(module, "__file__", None)
    source = Path(file).read_bytes() if file else b""
    return ["bundled", scenario, hashlib.sha256(source).hexdigest(), versions]


def _key(identity: list, feedback: str, scenario_options: dict, design_options: dict) -> str:
    structure = sorted(_names(feedback))
    blob = json.dumps([identity, structure, scenario_options, design_options], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def dumps(obj: Any, **kw: Any) -> str:
    """JSON that a strict parser reads (no NaN or Infinity)."""
    return json.dumps(strict_json(obj), allow_nan=False, **kw)


def run_one(scenario: str, feedback: str, scenario_options: dict, design_options: dict, key: str) -> dict:
    """Design one structure and return its record (never raises: errors are recorded)."""
    from mecc_nlp.driver import design
    from mecc_nlp.model.scenario import build, load

    t = time.perf_counter()
    rec: dict[str, Any] = {"schema_version": SCHEMA_VERSION, "key": key, "structure": feedback}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeccWarning)
            problem = build(load(scenario), feedback=feedback, **scenario_options)
        res = design(problem, **design_options)
        pc = res.postcheck
        ec = res.envelope_cost
        rec.update(
            status=res.status,
            success=bool(res.success),
            message=str(res.message),
            cost=float(res.fun) if np.isfinite(res.fun) else None,
            envelope_cost=float(ec.value) if ec is not None and np.isfinite(ec.value) else None,
            gain=None if res.status == "not_stabilizing" else res.gain.tolist(),
            gain_columns=list(problem.output_names),
            max_real_eig=None if pc is None else pc.max_real_eig,
            min_damping=None if pc is None else pc.min_damping,
            meets_spec=None if pc is None else pc.meets_spec,
            iterations=int(res.nit),
        )
    except (Exception, SystemExit) as exc:  # one failing combination never stops the others
        rec.update(
            status="error",
            success=False,
            # our own errors say what is wrong in their text; anything else is named by its class
            message=str(exc) if isinstance(exc, MeccError) else f"{type(exc).__name__}: {exc}",
            traceback=traceback.format_exc(limit=5),
        )
    rec["time_s"] = time.perf_counter() - t
    return strict_json(rec)


def _error_record(key: str, feedback: str, message: str, seconds: float = 0.0) -> dict:
    rec = {"schema_version": SCHEMA_VERSION, "key": key, "structure": feedback, "status": "error", "success": False}
    rec["message"] = message
    return {**rec, "time_s": seconds}


# ------------------------------------------------------------------ the records file


def _invalid(rec: Any) -> str | None:
    """Why a parsed line is not a record, or None."""
    if not isinstance(rec, dict):
        return f"a JSON {type(rec).__name__}, not a record"
    missing = [k for k in _REQUIRED if k not in rec]
    if missing:
        return f"a record without {', '.join(missing)}"
    wrong = [k for k, t in _REQUIRED.items() if not isinstance(rec[k], t)]
    wrong += [k for k in _NUMBERS if rec.get(k) is not None and not isinstance(rec[k], (int, float))]
    wrong += [k for k in ("gain",) if rec.get(k) is not None and not isinstance(rec[k], list)]
    if wrong or isinstance(rec.get("cost"), bool):
        return f"a record whose {', '.join(wrong) or 'cost'} has the wrong type"
    if rec["success"] and rec["status"] in ("error", "not_stabilizing", *_CHECK_FAILED):
        return f"a record claiming success with status {rec['status']!r}"
    return None


def _no_constants(name: str) -> NoReturn:
    raise ValueError(f"{name} is not JSON")


def _parse(raw: bytes) -> tuple[dict | None, str | None, bool]:
    """(record or None, why not, strict): a line read strictly if it can be, else leniently."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        return None, "not UTF-8 text", False
    try:
        rec, strict = json.loads(text, parse_constant=_no_constants), True
    except ValueError:
        try:
            rec, strict = json.loads(text), False  # NaN or Infinity from an older version: read, rewritten
        except ValueError:
            return None, "not JSON", False
    why = _invalid(rec)
    return (None, why, False) if why else (strict_json(rec), None, strict)


def scan(path: Path, note: Callable[[str], None] | None = None) -> tuple[dict[str, dict], bool, list[bytes]]:
    """The valid records of ``path`` by key (the last of a key wins), whether the file needs a
    rewrite (a torn tail, malformed or repeated lines), and the rejected lines."""
    note = note or (lambda _msg: None)
    done: dict[str, dict] = {}
    data = path.read_bytes() if path.exists() else b""
    lines = data.split(b"\n")
    tail = lines.pop()  # what follows the last newline: nothing unless a write was torn
    dirty, rejected = False, []
    for i, raw in enumerate(lines, 1):
        if not raw.strip():
            dirty = True
            continue
        rec, why, strict = _parse(raw)
        if rec is None:
            note(f"mecc-nlp: warning: {path}, line {i}: {why}; skipped (kept in {REJECTED_NAME})")
            rejected.append(raw)
            dirty = True
            continue
        old = done.get(rec["key"])
        dirty |= not strict or old is not None
        if old is None or old["status"] == "error" or rec["status"] != "error":  # a design beats an error
            done[rec["key"]] = rec
    if tail.strip():
        dirty = True
        rec, _why, _strict = _parse(tail)
        if rec is not None:  # a whole record whose newline was lost
            done[rec["key"]] = rec
        else:
            note(
                f"mecc-nlp: warning: {path} ends in an incomplete line ({len(tail)} bytes, an interrupted "
                f"write); removed before appending (kept in {REJECTED_NAME})"
            )
            rejected.append(tail)
    elif tail:
        dirty = True
    return done, dirty, rejected


def read_records(path: Path, note: Callable[[str], None] | None = None) -> dict[str, dict]:
    """Completed records by key; a torn last line and malformed lines are skipped."""
    return scan(Path(path), note)[0]


def _write(fd: int, data: bytes | memoryview) -> int:
    return os.write(fd, data)


def _append(path: Path, rec: dict) -> None:
    """Append one record as one line, synced; on failure the file is cut back to what it was."""
    data = (dumps(rec, sort_keys=True) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        start = os.fstat(fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[_write(fd, view) :]
            os.fsync(fd)
        except OSError:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, start)  # no torn line left behind
            raise
    finally:
        os.close(fd)


def _why(exc: OSError) -> str:
    """The reason of a failed write, and what to do about it."""
    import errno

    what = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        return f"{what} (free some space)"
    return what


def _rewrite(log: Path, records: list[dict], rejected: list[bytes]) -> None:
    if rejected:
        with open(log.parent / REJECTED_NAME, "ab") as f:
            f.write(b"".join(r + b"\n" for r in rejected))
    atomic_write(log, "".join(dumps(r, sort_keys=True) + "\n" for r in records))


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[int | None]:
    """Hold ``out/.sweep.lock`` for this sweep; refuse if another sweep holds it."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield None
        return
    path = out / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise SweepError(f"cannot write in the sweep's folder {out}: {_why(exc)}; give another --out") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise SweepError(
            f"another sweep is writing to {out} (it holds {path}); wait for it to finish, "
            "or give this sweep another --out"
        ) from None
    except OSError:  # a file system without locks (ENOLCK): go on unlocked
        pass
    try:
        with contextlib.suppress(OSError):  # who holds it, for people (a full disk does not matter here)
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        yield fd
    finally:
        os.close(fd)


# ------------------------------------------------------------------ the workers


def _die_with_parent(parent: int) -> None:
    """End this worker when the sweep's main process ends, even if it was killed with SIGKILL."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:  # the portable fallback: a parent that is gone changes our parent pid
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _worker(conn: Any, parent: int, lock_fd: int | None) -> None:
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the main process, which stops us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the command line's handler (forked with us): SIGTERM kills
    if lock_fd is not None:
        with contextlib.suppress(OSError):
            os.close(lock_fd)  # the sweep's lock belongs to the main process alone
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        if os.environ.get(KILL_HOOK) and sorted(_names(os.environ[KILL_HOOK])) == sorted(_names(task[1])):
            os.kill(os.getpid(), signal.SIGKILL)  # tests only: as the out-of-memory killer does
        rec = run_one(*task)
        try:
            conn.send(rec)
        except (OSError, ValueError):
            return


def _killed_message(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            how = f"by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"by signal {-exitcode}"
        return (
            f"worker killed {how} while designing this structure (out of memory? the kernel's OOM killer "
            "sends SIGKILL); rerun the same command to retry it"
        )
    return f"worker exited (exit code {exitcode}) while designing this structure; rerun the same command to retry it"


def _pool(tasks: list[tuple], jobs: int, lock_fd: int | None) -> Generator[dict, None, None]:
    """Run ``tasks`` (run_one's arguments) on ``jobs`` worker processes; yield each record.

    A worker that dies yields an error record for its structure and is replaced.
    """
    import multiprocessing as mp
    from multiprocessing.connection import wait as mp_wait

    ctx = mp.get_context()
    queue = deque(tasks)
    workers: list = []

    def spawn() -> tuple[Any, Any]:
        here, there = ctx.Pipe()
        inherited = lock_fd if ctx.get_start_method() == "fork" else None  # only a forked worker has the fd
        proc = ctx.Process(target=_worker, args=(there, os.getpid(), inherited), daemon=True)
        proc.start()
        there.close()
        workers.append(proc)
        return proc, here

    idle = [spawn() for _ in range(min(jobs, len(queue)))]
    busy: dict = {}  # connection -> (process, task, started)
    try:
        while queue or busy:
            while queue and idle:
                proc, conn = idle.pop()
                task = queue.popleft()
                try:
                    conn.send(task)
                except OSError:  # died while idle: a fresh one takes the task
                    queue.appendleft(task)
                    idle.append(spawn())
                    continue
                busy[conn] = (proc, task, time.perf_counter())
            ready = set(mp_wait(list(busy) + [p.sentinel for p, _, _ in busy.values()]))
            for conn, (proc, task, t0) in list(busy.items()):
                if conn not in ready and proc.sentinel not in ready:
                    continue
                try:
                    rec = conn.recv() if conn.poll() else None
                except Exception:  # noqa: BLE001 - EOF, or a message cut short by the worker's death
                    rec = None
                if rec is None and proc.is_alive() and proc.sentinel not in ready:
                    continue
                del busy[conn]
                if rec is not None:
                    idle.append((proc, conn))
                    yield rec
                    continue
                proc.join(5)
                conn.close()
                yield _error_record(task[4], task[1], _killed_message(proc.exitcode), time.perf_counter() - t0)
                if queue:
                    idle.append(spawn())
        for _, conn in idle:
            with contextlib.suppress(OSError):
                conn.send(None)
    finally:  # normal end, an error or Ctrl-C: no worker outlives the sweep
        deadline = time.monotonic() + 2
        for proc in workers:
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(2)


def workers(jobs: int, tasks: int) -> int:
    """The worker processes for ``tasks`` designs: ``jobs``, at most the tasks and 4 per core (min 8)."""
    return max(1, min(jobs, tasks, max(8, 4 * (os.cpu_count() or 1))))


# ------------------------------------------------------------------ the sweep


def sweep(
    scenario: str,
    feedbacks: Sequence[str],
    out_dir: str | os.PathLike,
    *,
    scenario_options: dict | None = None,
    design_options: dict | None = None,
    jobs: int | None = None,
    progress: bool | None = None,
    executor: str | None = None,
    scheduler: str | None = None,
    note: Callable[[str], None] | None = None,
) -> list[dict]:
    """Design every structure in ``feedbacks`` (resuming from ``out_dir``); return all records.

    Parameters
    ----------
    scenario : str
        A scenario's short name or file path (loaded in every worker).
    feedbacks : sequence of str
        The structures, e.g. from :func:`structures` (a structure is a set of states;
        repeats are designed once).
    out_dir : path
        Where ``results.jsonl``, ``table.md`` and ``table.csv`` go. Records already
        there for the same scenario content, structure and options are reused; error
        records are retried.
    scenario_options, design_options : dict, optional
        Passed to the scenario's ``problem`` and to :func:`mecc_nlp.design`.
    jobs : int, optional
        Worker processes (default: the number of cores; never more than the
        structures left to design, nor 4 per core); 1 runs in this process.
    progress : bool, optional
        A progress bar on standard error (default: when it is a terminal).
    executor : {"process", "dask"}, optional
        A local process pool (default) or a Dask distributed cluster: the one at
        ``scheduler`` (its workers need mecc_nlp installed, and the scenario file
        at the same path when a path is given), or, without an address, a local
        cluster of ``jobs`` single-threaded worker processes started for the sweep.
    note : callable, optional
        Where warnings about the records file go (repairs, skipped lines, retries);
        default: standard error.

    Raises
    ------
    SweepError
        Another sweep holds ``out_dir``, a record cannot be written (a full disk:
        the records before it are intact), or the Dask cluster cannot be reached.
    """
    note = note or (lambda msg: print(msg, file=sys.stderr))
    jobs = (os.cpu_count() or 1) if jobs is None else int(jobs)
    if jobs < 1:
        raise OptionError(f"--jobs must be at least 1; got {jobs}")
    executor = "process" if executor is None else executor
    if executor not in ("process", "dask"):
        raise OptionError(f"unknown executor {executor!r}; choose one of: process, dask")
    if scheduler is not None and executor != "dask":
        raise OptionError("--scheduler goes with --executor dask")
    scenario_options = dict(scenario_options or {})
    design_options = dict(design_options or {})
    feedbacks = structures([], list(feedbacks)) if feedbacks else []
    if not feedbacks:
        raise ProblemError("a sweep needs at least one structure")
    check_states(scenario, feedbacks, scenario_options)
    identity = scenario_identity(scenario)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"cannot make the sweep's folder {out}: {_why(exc)}; give another --out") from None
    with _locked(out) as lock_fd:
        return _run(
            scenario,
            feedbacks,
            out,
            identity,
            scenario_options,
            design_options,
            jobs,
            progress,
            executor,
            scheduler,
            note,
            lock_fd,
        )


def _run(
    scenario: str,
    feedbacks: Sequence[str],
    out: Path,
    identity: list,
    scenario_options: dict,
    design_options: dict,
    jobs: int,
    progress: bool | None,
    executor: str,
    scheduler: str | None,
    note: Callable[[str], None],
    lock_fd: int | None,
) -> list[dict]:
    log = out / "results.jsonl"
    try:
        done, dirty, rejected = scan(log, note)
    except OSError as exc:
        raise SweepError(f"cannot read {log}: {_why(exc)}") from None
    wanted = {_key(identity, fb, scenario_options, design_options): fb for fb in feedbacks}
    retry = [k for k in wanted if k in done and done[k]["status"] == "error"]
    if retry:
        note(
            f"mecc-nlp: retrying {len(retry)} structure{'s' if len(retry) > 1 else ''} that ended in an error "
            f"last time: {'; '.join(wanted[k] for k in retry)}"
        )
        for k in retry:
            del done[k]
        dirty = True
    if dirty:  # repair before appending: one valid record per line, one line per key
        try:
            _rewrite(log, list(done.values()), rejected)
        except OSError as exc:
            raise SweepError(f"cannot repair {log}: {_why(exc)}; it is unchanged; rerun") from None
    todo = [(scenario, fb, scenario_options, design_options, k) for k, fb in wanted.items() if k not in done]
    show = sys.stderr.isatty() if progress is None else progress
    started = time.perf_counter()
    total, finished = len(wanted), len(wanted) - len(todo)
    progress_bar(finished, total, started, show)

    def record(rec: dict) -> None:
        nonlocal finished
        try:
            _append(log, rec)
        except OSError as exc:
            raise SweepError(
                f"cannot write to {log}: {_why(exc)}; the {len(done)} records before it are intact; "
                "rerun the same command to resume"
            ) from None
        done[rec["key"]] = rec
        finished += 1
        progress_bar(finished, total, started, show)

    if todo and jobs == 1 and executor == "process":
        for task in todo:
            record(run_one(*task))
    elif todo and executor == "process":
        results = _pool(todo, workers(jobs, len(todo)), lock_fd)
        try:
            for rec in results:
                record(rec)
        finally:
            results.close()
    elif todo:
        _run_dask(todo, workers(jobs, len(todo)), scheduler, record)
    records = [done[k] for k in wanted]
    try:
        write_table(records, out)
    except OSError as exc:
        why = _why(exc)
        raise SweepError(f"cannot write the tables in {out}: {why} (results.jsonl is complete); rerun") from None
    return records


def _run_dask(todo: list[tuple], jobs: int, scheduler: str | None, record: Callable[[dict], None]) -> None:
    pool, closers = _dask_executor(jobs, scheduler)
    pending: dict = {}
    try:
        pending = {pool.submit(run_one, *task): task for task in todo}
        while pending:
            complete, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in complete:
                task = pending.pop(fut)
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker lost (KilledWorker, ...) is this row's error
                    rec = _error_record(task[4], task[1], f"the Dask worker failed: {type(exc).__name__}: {exc}")
                record(rec)
    finally:  # on Ctrl-C: drop what has not started; what finished is on disk
        for fut in pending:
            fut.cancel()
        with contextlib.suppress(Exception):
            pool.shutdown(wait=False)
        for close in closers:
            with contextlib.suppress(Exception):
                close()


def _dask_executor(jobs: int, scheduler: str | None) -> tuple[Any, list[Callable[[], Any]]]:
    """A concurrent.futures executor on a Dask cluster and what to close after it."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise OptionError("the dask executor needs the extra: pip install 'mecc-nlp[dask]'") from None
    if scheduler:
        try:
            client = Client(scheduler)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise SweepError(
                f"cannot reach the Dask scheduler at {scheduler!r}: {type(exc).__name__}: {exc}; check the "
                "address (tcp://HOST:PORT) and that the scheduler runs, or drop --scheduler for a local cluster"
            ) from None
        return client.get_executor(), [client.close]
    try:
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    except Exception as exc:  # noqa: BLE001
        raise SweepError(f"cannot start a local Dask cluster: {type(exc).__name__}: {exc}") from None
    return client.get_executor(), [client.close, cluster.close]


# ------------------------------------------------------------------ the tables


def _rank(rec: dict) -> int:
    """Verified rows first, then designs that failed a check or the solver, then verdicts, then errors."""
    if rec.get("success"):
        return 0
    if rec["status"] == "error":
        return 3
    return 2 if rec["status"] == "not_stabilizing" else 1


def _order(rec: dict) -> tuple[int, bool, float, str]:
    cost = rec.get("cost")
    return (_rank(rec), cost is None, cost if cost is not None else 0.0, rec["structure"])


def table_rows(records: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The table's header and rows (strings) of the sweep's records, in structure order."""
    head = ["structure", "status", "cost", "envelope cost", "max Re(eig)", "gain", "s"]
    rows = []
    for r in sorted(records, key=_order):
        gain = "" if not r.get("gain") else ", ".join(f"{g:.4g}" for g in np.ravel(r["gain"]))
        verdict = r["status"] if r.get("success") else f"{r['status']}: {r['message'][:70]}"
        rows.append(
            [
                r["structure"],
                verdict,
                "" if r.get("cost") is None else f"{r['cost']:,.2f}",
                "" if r.get("envelope_cost") is None else f"{r['envelope_cost']:,.2f}",
                "" if r.get("max_real_eig") is None else f"{r['max_real_eig']:+.4g}",
                gain,
                f"{r.get('time_s') or 0:.2f}",
            ]
        )
    return head, rows


def write_table(records: list[dict], out: Path) -> None:
    """Write the sweep's records to ``table.md`` and ``table.csv`` in the folder ``out``."""
    head, rows = table_rows(records)
    atomic_write(out / "table.md", markdown_table(head, rows) + "\n")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["structure", "status", "success", "cost", "envelope_cost", "max_real_eig", "gain", "time_s", "message"])
    for r in sorted(records, key=_order):
        w.writerow(
            [
                r["structure"],
                r["status"],
                r.get("success"),
                r.get("cost"),
                r.get("envelope_cost"),
                r.get("max_real_eig"),
                dumps(r.get("gain")),
                f"{r.get('time_s') or 0:.3f}",
                r.get("message", ""),
            ]
        )
    atomic_write(out / "table.csv", buf.getvalue())


def terminal(records: list[dict]) -> str:
    """The sweep's records as a text table for the terminal."""
    return table(*table_rows(records))


def summary(records: list[dict]) -> str:
    """One line: how many rows of each kind, and that error rows are retried on a rerun."""
    kinds = {
        "verified": sum(bool(r.get("success")) for r in records),
        "failed a check": sum(r["status"] in _CHECK_FAILED for r in records),
        "solver failure": sum(_rank(r) == 1 and r["status"] not in _CHECK_FAILED for r in records),
        "not stabilizing": sum(r["status"] == "not_stabilizing" for r in records),
        "error": sum(r["status"] == "error" for r in records),
    }
    plural = {"solver failure": "solver failures", "error": "errors"}
    parts = ", ".join(f"{n} {plural.get(what, what) if n > 1 else what}" for what, n in kinds.items() if n)
    line = f"sweep: {len(records)} structures: {parts}"
    if kinds["error"]:
        line += " (rerun the same command to retry the error rows)"
    return line
