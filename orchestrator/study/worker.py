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
itself (a segfault, a non-zero exit) stays a ``failed`` case: that is the case's own doing.

On Dask, :func:`run_case_in_subprocess` runs the case in a fresh ``python -m
orchestrator.study.worker IN.json OUT.json`` process: Dask's worker processes are daemonic
(they cannot start multiprocessing children) and run tasks in threads, while pythonfmu wants the
FMUs' Python code in a process of its own; a crash of that process is a failed row, the Dask
worker lives on. The FMU files arrive as bytes (scattered once to every worker) and are written
once per worker machine into ``$TMPDIR/auv_cosim_study_fmus/<sha256>/``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, Optional

from orchestrator.study.columns import INFRASTRUCTURE

__all__ = ["EXIT_WRITE_FAILED", "KILLED_FROM_OUTSIDE", "died", "died_result", "failed_result",
           "infrastructure_result", "init_worker", "os_error_reason", "run_case",
           "run_case_in_subprocess"]

#: Signals that end a worker from outside (not the case's own crash): issue #18 S5.
KILLED_FROM_OUTSIDE = tuple(getattr(signal, n) for n in ("SIGKILL", "SIGTERM", "SIGHUP")
                            if hasattr(signal, n))
#: Exit status of ``python -m orchestrator.study.worker`` that could not write its result.
EXIT_WRITE_FAILED = 75  # EX_TEMPFAIL


class _QuietFileHandler(logging.FileHandler):
    """A log file that drops a record it cannot write (a full disk): no traceback (#18 S5)."""

    def handleError(self, record: logging.LogRecord) -> None:
        """Drop the record."""


def init_worker(log_file: Optional[str] = None) -> None:
    """Initializer of a worker process: signals and where its log messages go.

    The terminal sends SIGINT to every process of the foreground group; a worker ignores it (so
    :func:`orchestrator.core.signals.deferred_interrupts` leaves it alone) and is stopped by the
    main process with SIGTERM, which the run handles between two steps (a second SIGTERM, from
    the pool's teardown, ends the worker at once without the interactive message). Log messages
    (warnings and the FMUs' errors, which the rows quote too) go to ``log_file`` (appended),
    not to the terminal under the progress bar; without a file they are dropped.
    """
    from orchestrator.core.signals import QUIET_SECOND_SIGNAL

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    QUIET_SECOND_SIGNAL[0] = True  # the pool's teardown may send SIGTERM twice: no message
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
FMU_CACHE = "auv_cosim_study_fmus"


def _materialize(fmus: Dict[str, Dict[str, str]], blobs: Dict[str, bytes]) -> Dict[str, Path]:
    """Write each FMU once into this machine's cache; instance -> local path."""
    root = Path(tempfile.gettempdir()) / FMU_CACHE
    paths: Dict[str, Path] = {}
    for instance, info in fmus.items():
        path = root / info["sha"] / info["name"]
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            try:
                tmp.write_bytes(blobs[info["sha"]])
                os.replace(tmp, path)
            except OSError:  # a full disk: no partial file stays (issue #18 S5)
                tmp.unlink(missing_ok=True)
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
                               str(dst)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
        try:
            result = json.loads(dst.read_text())
        except (OSError, ValueError):
            if proc.returncode == EXIT_WRITE_FAILED:  # its result file: a full disk (#18 S5)
                lines = (proc.stderr or "").strip().splitlines()
                return infrastructure_result(
                    payload["id"], lines[-1] if lines else f"cannot write {dst}",
                    time.perf_counter() - t0)
            return died_result(payload["id"], proc.returncode, time.perf_counter() - t0)
    result["wall_time"] = time.perf_counter() - t0  # with the process start: the task's cost
    return result


def main(argv: Optional[list] = None) -> int:
    """``python -m orchestrator.study.worker CASE.json RESULT.json``: run one case."""
    args = sys.argv[1:] if argv is None else argv
    init_worker()
    payload = json.loads(Path(args[0]).read_text())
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
