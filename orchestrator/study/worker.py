"""One case, run where a worker runs it: a pool process, an isolated process, a Dask task.

:func:`run_case` takes a case's payload (plain data: the case id, the scenario's TOML data with
the study's overrides and absolute FMU paths, the scenario file's path and text, the results
folder or None) and returns a result dict (plain data): ``id``, ``status`` (completed, failed,
interrupted), ``verdict`` (the run's verdict dict or None), ``error``, ``metrics`` (the run's
``summary["metrics"]``, streamed at every step by :mod:`orchestrator.auv.kpis`), ``wall_time``
(the whole case in the worker [s]) and ``run_time`` (the master's loop alone [s]); with
``payload["trace"]`` also ``trace``, the run's thinned columns
(:func:`~orchestrator.study.traces.trace_from_results`, issue #22). A failed,
diverged or singular run is a result like any other; it never raises.

Infrastructure failures (issue #18 S5) are not the controller's: a case whose files could not
be written (an ``OSError`` such as ENOSPC, a results folder that cannot be made), whose worker
process was killed from outside (SIGKILL: the out-of-memory killer, an operator; SIGTERM,
SIGHUP) or whose Dask task was lost has status :data:`~orchestrator.study.columns.INFRASTRUCTURE`,
no verdict and no KPIs, and a reason naming the file (or the signal) and the cause. Such a row
is not a finished case: the next run of the same study runs it again. A process that crashes by
itself (a segfault, a non-zero exit) while running its case stays a ``failed`` case: that is
the case's own doing; one that dies while it starts, before the case runs, is infrastructure
(:func:`started_result`, issue #32).

On Dask, :func:`run_case_in_subprocess` runs the case in a fresh ``python -m
orchestrator.study.worker IN.json OUT.json`` process: Dask's worker processes are daemonic
(they cannot start multiprocessing children) and run tasks in threads, while pythonfmu wants the
FMUs' Python code in a process of its own; a crash of that process is a failed row, the Dask
worker lives on. The FMU files arrive as bytes (scattered once to every worker) and are written
once per worker machine and user into ``$TMPDIR/auv-cosim-study-fmus-<uid>/<sha256>/``, a
private cache verified on use (:func:`_materialize`, issue #31): a file there is loaded only
if its bytes have the SHA-256 the study sent, and a folder that is not this user's with mode
0700 (or is a symbolic link) is refused (:class:`FmuCacheError`, an infrastructure row).

Every worker process, local or the Dask task's, dies with the process that started it
(:func:`die_with_parent`: a parent-death signal and a watchdog; issue #31).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Dict, Optional

from orchestrator.core.errors import AuvCosimError
from orchestrator.core.private import check_base, file_digest, private_folder, uid
from orchestrator.study.columns import INFRASTRUCTURE

__all__ = ["EXIT_ORPHANED", "EXIT_WRITE_FAILED", "FmuCacheError", "KILLED_FROM_OUTSIDE",
           "ORPHAN_GRACE", "PARENT_POLL", "die_with_parent", "died", "died_result",
           "failed_result", "fmu_cache_root", "infrastructure_result", "init_worker",
           "os_error_reason", "run_case", "run_case_in_subprocess", "started_result"]

log = logging.getLogger("auv_cosim.study")

#: Signals that end a worker from outside (not the case's own crash): issue #18 S5.
KILLED_FROM_OUTSIDE = tuple(getattr(signal, n) for n in ("SIGKILL", "SIGTERM", "SIGHUP")
                            if hasattr(signal, n))
#: Exit status of ``python -m orchestrator.study.worker`` that could not write its result.
EXIT_WRITE_FAILED = 75  # EX_TEMPFAIL
#: Exit status of a worker whose parent died (:func:`die_with_parent`).
EXIT_ORPHANED = 70  # EX_SOFTWARE: nobody is left to read it
PARENT_POLL = 0.5   # s between two looks of the watchdog at the worker's parent
ORPHAN_GRACE = 3.0  # s for an orphaned worker's case to stop between two steps, then it exits
PR_SET_PDEATHSIG = 1  # linux/prctl.h
#: Beside RESULT.json of ``python -m orchestrator.study.worker``: the case started (#32).
STARTED_SUFFIX = ".started"


class _QuietFileHandler(logging.FileHandler):
    """A log file that drops a record it cannot write (a full disk): no traceback (#18 S5)."""

    def handleError(self, record: logging.LogRecord) -> None:
        """Drop the record."""


def init_worker(log_file: Optional[str] = None, parent: Optional[int] = None) -> None:
    """Initializer of a worker process: signals, its parent's death, where its log goes.

    The terminal sends SIGINT to every process of the foreground group; a worker ignores it (so
    :func:`orchestrator.core.signals.deferred_interrupts` leaves it alone) and is stopped by the
    main process with SIGTERM, which the run handles between two steps (a second SIGTERM, from
    the pool's teardown, ends the worker at once without the interactive message). A worker
    dies with its parent (:func:`die_with_parent`, issue #31: the main process killed by
    SIGKILL leaves no worker behind). Log messages (warnings and the FMUs' errors, which the
    rows quote too) go to ``log_file`` (appended), not to the terminal under the progress bar;
    without a file they are dropped.

    Parameters
    ----------
    log_file : str, optional
        The workers' log file.
    parent : int, optional
        The process id of the process that started this one (default: ``os.getppid()`` now).
    """
    from orchestrator.core.signals import QUIET_SECOND_SIGNAL

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    QUIET_SECOND_SIGNAL[0] = True  # the pool's teardown may send SIGTERM twice: no message
    die_with_parent(os.getppid() if parent is None else parent)
    root = logging.getLogger()
    handler: logging.Handler = logging.NullHandler()
    if log_file:
        try:  # a log file that cannot be opened (a full disk) costs the messages, not the case
            handler = _QuietFileHandler(log_file, encoding="utf-8")
        except OSError:
            pass
        else:
            handler.setFormatter(logging.Formatter(
                "%(asctime)s pid %(process)d %(levelname)s %(name)s: %(message)s"))
            root.setLevel(logging.WARNING)
    root.addHandler(handler)


def _parent_death_signal(signum: int) -> bool:
    """Ask Linux to send ``signum`` to this process when its parent dies; whether it did."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):  # no prctl in this C library
        return False


def die_with_parent(parent: int) -> None:
    """Make this worker end when the process ``parent`` (the one that started it) dies.

    Issue #31: a study's main process killed by SIGKILL (the out-of-memory killer, an
    operator) left its workers running, and the multiprocessing resource tracker with them
    (it ends when the last of them closes its pipe). Two mechanisms, on the local pool's
    workers, its isolated processes and the Dask task's ``python -m
    orchestrator.study.worker`` process alike:

    * on Linux, ``prctl(PR_SET_PDEATHSIG, SIGTERM)``: the kernel sends SIGTERM when the parent
      dies; an idle worker dies of it, a running case stops between two steps as on any
      SIGTERM (its FMUs freed, its temporary folders removed);
    * a watchdog thread looks at ``os.getppid()`` every :data:`PARENT_POLL` seconds (the
      parent-death signal's only mechanism where there is no ``prctl``); once the parent is
      gone it sends the SIGTERM itself if the kernel could not, and ends the process
      (``os._exit(EXIT_ORPHANED)``) :data:`ORPHAN_GRACE` seconds later: a pool worker whose
      case stopped would otherwise wait for its next task for ever.

    A parent that died before this call (``os.getppid()`` is no longer ``parent``) ends the
    process at once. Linux's "parent" is the thread that started the process: the pool's
    workers are started by the study's main thread, an isolated process by the thread that
    waits for it, the Dask task's process by the task's thread, which waits for it too.

    Parameters
    ----------
    parent : int
        The parent's process id, taken by the parent (or before anything can have died).
    """
    by_kernel = _parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent:  # it died before the request: nobody will send the signal
        os._exit(EXIT_ORPHANED)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        if not by_kernel:
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(ORPHAN_GRACE)
        os._exit(EXIT_ORPHANED)

    threading.Thread(target=watch, name="auv-cosim-parent-watchdog", daemon=True).start()


def failed_result(case_id: str, error: str, wall_time: Optional[float] = None) -> Dict[str, Any]:
    """The result of a case that produced no summary (its worker died, its task failed)."""
    return {"id": case_id, "status": "failed", "verdict": None, "error": error, "metrics": {},
            "wall_time": wall_time, "run_time": None}


def infrastructure_result(case_id: str, reason: str,
                          wall_time: Optional[float] = None) -> Dict[str, Any]:
    """The result of a case that failed for infrastructure reasons (issue #18 S5).

    No verdict and no KPIs (the controller was not at fault); ``reason`` names the file or
    the process and the cause. Not a finished case: the next run of the study runs it again.
    """
    return {"id": case_id, "status": INFRASTRUCTURE, "verdict": None, "error": reason,
            "metrics": {}, "wall_time": wall_time, "run_time": None}


def os_error_reason(exc: BaseException) -> str:
    """One line naming the file and the cause of an ``OSError`` (or an output folder error).

    ``cannot write <file>: No space left on device`` for the recorder's
    :class:`~orchestrator.core.output.OutputWriteError`; ``<file>: <reason>`` when the error
    names a file; the exception's text otherwise.
    """
    from orchestrator.core.output import OutputWriteError

    if isinstance(exc, OutputWriteError):
        return " ".join(str(exc).split())
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.filename}: {exc.strerror or exc}"
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def died(exitcode: Optional[int]) -> str:
    """The reason of a case whose process ended with ``exitcode`` without a result."""
    if exitcode is None:
        how = "no exit status"
    elif exitcode < 0:
        try:
            how = f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"killed by signal {-exitcode}"
    else:
        how = f"exit status {exitcode}"
    return f"the worker process died ({how}) while running the case"


def died_result(case_id: str, exitcode: Optional[int],
                wall_time: Optional[float] = None) -> Dict[str, Any]:
    """The result of a case whose process ended with ``exitcode`` and no result.

    Killed from outside (:data:`KILLED_FROM_OUTSIDE`, e.g. SIGKILL by the out-of-memory
    killer): an infrastructure failure, run again next time (issue #18 S5); a crash of its
    own (a segfault, a non-zero exit status): a failed case.
    """
    if exitcode is not None and exitcode < 0 and -exitcode in KILLED_FROM_OUTSIDE:
        name = signal.Signals(-exitcode).name
        return infrastructure_result(
            case_id, f"the worker process was killed by {name} from outside (e.g. the "
                     "out-of-memory killer, an operator) while running the case", wall_time)
    return failed_result(case_id, died(exitcode), wall_time)


def started_result(case_id: str, exitcode: Optional[int],
                   wall_time: Optional[float] = None) -> Dict[str, Any]:
    """The result of a case whose worker process died while starting, before the case ran.

    An infrastructure failure (issue #32), whatever the exit status: the case never ran, so
    this says nothing about it (an import that fails in a fresh interpreter, the caller's
    script run again by ``spawn``, a missing library); the next run of the study runs it
    again.
    """
    how = died(exitcode).replace("died", "died while starting").replace(
        " while running the case", "")
    return infrastructure_result(
        case_id, f"{how}, before running the case (see workers.log); the next run runs it "
                 "again", wall_time)


def _read_summary(out: Path) -> Optional[Dict[str, Any]]:
    try:
        return json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None


def run_case(payload: Dict[str, Any]) -> Dict[str, Any]:
    """Run one case (see the module notes); results into ``payload["out"]`` or a temp folder.

    A file of the case that cannot be written (``OSError``, e.g. a full disk) or a results
    folder that cannot be made gives an infrastructure result naming the file (issue #18 S5);
    a run that fails in its FMUs is a ``failed`` result with its verdict so far.
    """
    from orchestrator.core.master import MasterError
    from orchestrator.core.output import OutputDirError
    from orchestrator.core.scenario import parse_scenario
    from orchestrator.run import run_scenario

    t0 = time.perf_counter()
    keep = payload.get("out")
    out: Optional[Path] = None
    result: Dict[str, Any] = {"id": payload["id"], "status": "failed", "verdict": None,
                              "error": None, "metrics": {}, "run_time": None}
    try:
        # the process id in the name: swept by the next run if this one is killed (#18 S13)
        out = Path(keep) if keep else Path(tempfile.mkdtemp(
            prefix=f"auv_cosim_case_{os.getpid()}_"))
        scenario = parse_scenario(payload["data"], Path(payload["path"]), payload["text"])
        out.mkdir(parents=True, exist_ok=True)
        try:
            run = run_scenario(scenario, out, Path(payload.get("fmu_dir") or "."),
                               progress=False, figures=False)
            if run.recorder.write_error is not None:  # the last flush of a completed run
                raise run.recorder.write_error
            summary: Optional[Dict[str, Any]] = run.summary
        except (MasterError, KeyboardInterrupt) as exc:
            summary = _read_summary(out) or {
                "status": "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed",
                "error": str(exc) or type(exc).__name__}
        result.update(status=summary.get("status", "failed"), verdict=summary.get("verdict"),
                      error=summary.get("error"), metrics=summary.get("metrics") or {},
                      run_time=summary.get("wall_time"))
        if payload.get("trace"):  # the representative case: its run kept, thinned (#22)
            from orchestrator.study.traces import trace_from_results

            result["trace"] = trace_from_results(out)
    except (OSError, OutputDirError) as exc:  # issue #18 S5: the case's files, not the controller
        result = infrastructure_result(payload["id"], os_error_reason(exc))
    except Exception as exc:  # noqa: BLE001 - a case that cannot run is a row with its reason
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        if out is not None and not keep:
            shutil.rmtree(out, ignore_errors=True)
    result["wall_time"] = time.perf_counter() - t0
    return result


# -- Dask -------------------------------------------------------------------------------------
FMU_CACHE = "auv-cosim-study-fmus"  # <tmp>/auv-cosim-study-fmus-<uid>/<sha256>/<file name>
_SHA256 = frozenset("0123456789abcdef")


class FmuCacheError(AuvCosimError, OSError):
    """A Dask worker's FMU cache cannot be trusted: one line naming the folder and the fault.

    An ``OSError`` (the worker machine's environment, not the case): the task's row is an
    infrastructure failure, run again by the next run of the study (issue #18 S5).
    """


def _refuse(path: Path, fault: str) -> FmuCacheError:
    return FmuCacheError(f"FMU cache {path}: {fault}; refused (remove it, or make it a "
                         "folder of this user's with mode 0700)")


def _private_folder(path: Path) -> Path:
    """``path`` made (mode 0700) if need be, then checked (:mod:`orchestrator.core.private`)."""
    return private_folder(path, _refuse)


def fmu_cache_root(base: Optional[Path] = None) -> Path:
    """The FMU cache of this user on this machine, private (issue #31), made if need be.

    ``<base>/auv-cosim-study-fmus-<uid>`` (``base``: default ``tempfile.gettempdir()``); the
    user id in the name, so that users of one machine never share (nor block) a cache.

    Raises
    ------
    FmuCacheError
        ``base`` is writable by others without the sticky bit (another user could rename the
        cache away and put theirs in its place), or the cache is a symbolic link, not a
        folder, another user's, or of a mode other than 0700: refused, nothing is loaded
        from it. It is not re-created: a folder of another user's cannot be removed, and one
        of this user's with a wider mode was not made by this code; what to do with it is
        the user's decision (the line says what is wrong).
    """
    base = Path(tempfile.gettempdir()) if base is None else Path(base)
    me = uid()

    def unsafe_base(path: Path, fault: str) -> FmuCacheError:
        return FmuCacheError(f"FMU cache: the temporary folder {path} {fault}; refused (set "
                             "TMPDIR to a folder of this user's)")

    check_base(base, unsafe_base)
    return _private_folder(base / (FMU_CACHE if me is None else f"{FMU_CACHE}-{me}"))


def _materialize(fmus: Dict[str, Dict[str, str]], blobs: Dict[str, bytes],
                 base: Optional[Path] = None) -> Dict[str, Path]:
    """Each FMU in this machine's private cache, verified; instance -> local path.

    The cache is content-addressed, ``<root>/<sha256>/<name>`` (:func:`fmu_cache_root`, each
    folder checked private: mode 0700, this user's, no symbolic link). A file found there is
    used only if the SHA-256 of its bytes, read through a descriptor opened without following
    links, is the one the study sent; anything else (other bytes, a symbolic link, a file of
    another user's or not a regular file) is replaced, atomically, by the study's bytes
    (themselves checked against their SHA-256 first), with a warning. Only this user can
    change the folders afterwards, so the FMU loaded by path is the one verified.

    Raises
    ------
    FmuCacheError
        A folder of the cache is refused (:func:`fmu_cache_root`), a name or digest of the
        payload is malformed, the bytes sent do not have their digest, or the cache cannot
        be written: one line naming the file.
    """
    root = fmu_cache_root(base)
    paths: Dict[str, Path] = {}
    for instance, info in fmus.items():
        sha, name = str(info["sha"]), str(info["name"])
        if len(sha) != 64 or not set(sha) <= _SHA256 or name in ("", ".", "..") or \
                Path(name).name != name or "/" in name or os.sep in name:
            raise FmuCacheError(f"FMU cache {root}: instance {instance!r}: the FMU "
                                f"{name!r} or its digest {sha!r} is malformed")
        blob = blobs[sha]
        if hashlib.sha256(blob).hexdigest() != sha:
            raise FmuCacheError(f"FMU cache {root}: the bytes sent for {name} do not have "
                                f"the SHA-256 {sha}; refused")
        path = _private_folder(root / sha) / name
        found = file_digest(path)
        if found != sha:
            if os.path.lexists(path):
                log.warning("FMU cache: %s is not the FMU of SHA-256 %s (%s); replaced", path,
                            sha, "other bytes" if found else "a link, not a regular file "
                                                              "or not this user's")
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.{os.getpid()}.", suffix=".tmp",
                                       dir=path.parent)
            try:
                with os.fdopen(fd, "wb") as fh:
                    fh.write(blob)
                os.replace(tmp, path)
            except OSError as exc:  # a full disk: no partial file stays (issue #18 S5)
                Path(tmp).unlink(missing_ok=True)
                if isinstance(exc, (IsADirectoryError, PermissionError)):
                    raise FmuCacheError(f"FMU cache {path}: cannot be replaced "
                                        f"({exc.strerror or exc}); refused") from None
                raise
        paths[instance] = path
    return paths


def run_case_in_subprocess(payload: Dict[str, Any], blobs: Dict[str, bytes]) -> Dict[str, Any]:
    """A Dask task: the case in a fresh Python process, with the FMUs from ``blobs``."""
    t0 = time.perf_counter()
    payload = dict(payload, data=json.loads(json.dumps(payload["data"])))
    for instance, path in _materialize(payload["fmus"], blobs).items():
        payload["data"]["instances"][instance]["fmu"] = str(path)
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH")
                                                  else []))
    with tempfile.TemporaryDirectory(prefix=f"auv_cosim_task_{os.getpid()}_") as tmp:
        src, dst = Path(tmp) / "case.json", Path(tmp) / "result.json"
        src.write_text(json.dumps(payload))
        proc = subprocess.run([sys.executable, "-m", "orchestrator.study.worker", str(src),
                               str(dst), str(os.getpid())], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
        try:
            result = json.loads(dst.read_text())
        except (OSError, ValueError):
            if proc.returncode == EXIT_WRITE_FAILED:  # its result file: a full disk (#18 S5)
                lines = (proc.stderr or "").strip().splitlines()
                return infrastructure_result(
                    payload["id"], lines[-1] if lines else f"cannot write {dst}",
                    time.perf_counter() - t0)
            if not Path(str(dst) + STARTED_SUFFIX).exists():  # died while starting (#32)
                return started_result(payload["id"], proc.returncode, time.perf_counter() - t0)
            return died_result(payload["id"], proc.returncode, time.perf_counter() - t0)
    result["wall_time"] = time.perf_counter() - t0  # with the process start: the task's cost
    return result


def main(argv: Optional[list] = None) -> int:
    """``python -m orchestrator.study.worker CASE.json RESULT.json [PARENT]``: run one case.

    ``PARENT``: the process id of the process that started this one; the case stops if it dies
    (:func:`die_with_parent`; default: the parent at the start of this function).
    """
    args = sys.argv[1:] if argv is None else argv
    init_worker(parent=int(args[2]) if len(args) > 2 else None)
    payload = json.loads(Path(args[0]).read_text())
    Path(args[1] + STARTED_SUFFIX).touch()  # the case runs: a crash from here is the case's
    result = run_case(payload)
    tmp = Path(args[1] + ".tmp")
    try:
        tmp.write_text(json.dumps(result))
        os.replace(tmp, args[1])
    except OSError as exc:  # a full disk: one line for the task, no .tmp left (#18 S5)
        tmp.unlink(missing_ok=True)
        sys.stderr.write(f"cannot write {tmp}: {exc.strerror or exc}\n")
        return EXIT_WRITE_FAILED
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
