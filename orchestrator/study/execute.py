"""Back-ends that run a study's cases in parallel: local processes, or a Dask cluster.

Both take the cases' payloads (plain data, :mod:`orchestrator.study.worker`), call
``on_result`` in the main process with each case's result as it finishes, and poll
``should_stop`` (a Ctrl-C or SIGTERM recorded by the study's main process) between results.

:class:`LocalBackend`
    A :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` context (a fresh
    interpreter per worker: pythonfmu loads interpreter-wide modules, and a forked copy of a
    parent's state is not wanted), ``workers`` processes (default ``os.cpu_count()``), each
    running one case at a time; at most ``workers`` cases are in flight. A worker that dies
    (a segfault, ``os._exit``) breaks the pool (:class:`BrokenProcessPool`) and fails every
    case in flight; those cases are then run again, each in a process of its own, so the
    case that kills its process is a failed row (``the worker process died (...)``) and the
    others get their real results; the study goes on with a fresh pool. A process killed from
    outside (SIGKILL, e.g. the out-of-memory killer) is an infrastructure row instead, run
    again by the next run (issue #18 S5; :func:`~orchestrator.study.worker.died_result`),
    and so is a worker that dies while it starts, before its case runs (issue #32: an
    isolated process says so before it runs the case; a pool broken before any case started
    fails no case either): the environment's fault, never a verdict on the case.
    The workers never run the caller's ``__main__`` module (issue #32): ``spawn`` would
    re-run a plain script that calls :func:`orchestrator.api.study` without an
    ``if __name__ == "__main__":`` guard in every worker (each one running the script's
    study again, and dying on the study folder's lock); :class:`CleanSpawnContext` starts
    them from the ``spawn`` context with the main module's path and name left out of what a
    child is told to prepare.
    Every worker dies with the main process (:func:`~orchestrator.study.worker.die_with_parent`,
    issue #31): killed by SIGKILL, it leaves no worker running, and the multiprocessing
    resource tracker, whose pipe the workers hold too, ends with the last of them.
:class:`DaskBackend`
    ``dask.distributed.Client(address)`` of an existing scheduler. The FMU files are
    scattered once to every worker (``broadcast=True``) as bytes, so workers on other
    machines need no shared file system, only this project installed; each task runs its
    case in a fresh Python process on the worker
    (:func:`~orchestrator.study.worker.run_case_in_subprocess`), which dies with the Dask
    worker process that started it (this project installs no Dask worker plugin; the Dask
    workers themselves are the cluster's, stopped by its nannies). The FMUs are written into
    a private cache on each worker machine and verified on use (issue #31). A task that fails
    (a killed worker, a lost scheduler, a refused FMU cache) is an infrastructure row (issue
    #18 S5).

Connecting to a scheduler is bounded (issue #18 S8): :meth:`DaskBackend.connect` first asks
the address for its identity within ``timeout`` seconds, in a thread of its own
(``distributed.comm.connect`` and one ``identity`` message, each bounded, as the client's own
handshake read is not), so a port that accepts and never answers, or an address that is not a
scheduler, is one :class:`SchedulerError` line after at most ``timeout`` seconds and no
``Client`` is made (none is left to stall the interpreter's exit in ``Client.__del__``). Only
then is the ``Client`` made, itself bounded by ``timeout`` plus :data:`CLOSE_TIMEOUT`, and
closed by :meth:`DaskBackend.close` within :data:`CLOSE_TIMEOUT` seconds.
"""

from __future__ import annotations

import asyncio
import logging
import math
import multiprocessing
import os
import sys
import threading
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from typing import Any, Callable, Deque, Dict, Iterator, List, Optional, Sequence

from orchestrator.core.errors import AuvCosimError
from orchestrator.study.worker import (
    died_result,
    failed_result,
    infrastructure_result,
    init_worker,
    os_error_reason,
    run_case,
    started_result,
)

__all__ = ["Backend", "CleanSpawnContext", "DaskBackend", "LocalBackend", "SchedulerError",
           "CLOSE_TIMEOUT", "CONNECT_TIMEOUT", "STARTED", "main_module_hidden"]

log = logging.getLogger("auv_cosim.study")

OnResult = Callable[[Dict[str, Any]], None]
ShouldStop = Callable[[], bool]
POLL = 0.2            # s between two looks at the stop request
TERMINATE_GRACE = 10.0  # s for the cases in flight to stop between two steps after SIGTERM
CONNECT_TIMEOUT = 10.0  # s to reach a Dask scheduler (auv-cosim study --scheduler-timeout)
CLOSE_TIMEOUT = 2.0     # s to close a Dask client (and the grace after a bounded connect)


class SchedulerError(AuvCosimError, RuntimeError):
    """The Dask scheduler cannot be reached (names the address and the reason)."""


#: What an isolated process sends before it runs its case (then its result).
STARTED = "auv-cosim-worker-started"
_MAIN_LOCK = threading.Lock()


@contextmanager
def main_module_hidden() -> Iterator[None]:
    """Hide the ``__main__`` module's path and name while a process is being spawned.

    ``multiprocessing.spawn.get_preparation_data`` tells a child to run the parent's main
    module again (``init_main_from_path``: a script's ``__file__``; ``init_main_from_name``:
    ``__spec__.name`` of ``python -m pkg.mod``), as ``__mp_main__``; a script without an
    ``if __name__ == "__main__":`` guard then runs its whole body in every worker (issue #32).
    The workers need nothing from it (their functions are importable by name), so both are
    hidden for the moment the preparation data is taken, under a lock, then put back.
    """
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    with _MAIN_LOCK:
        saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if k in main.__dict__}
        main.__dict__.pop("__file__", None)
        main.__spec__ = None
        try:
            yield
        finally:
            main.__dict__.pop("__spec__", None)
            main.__dict__.update(saved)


class _CleanSpawnProcess(multiprocessing.context.SpawnProcess):
    """A ``spawn`` process that does not re-run the parent's main module."""

    @staticmethod
    def _Popen(process_obj: Any) -> Any:  # noqa: N802 - multiprocessing's name
        with main_module_hidden():
            return multiprocessing.context.SpawnProcess._Popen(process_obj)


class CleanSpawnContext(multiprocessing.context.SpawnContext):
    """The ``spawn`` context whose processes never run the caller's ``__main__`` (#32).

    Every function a child runs must then be importable by name from a module other than
    ``__main__`` (the pool's and the study's are).
    """

    Process = _CleanSpawnProcess


class Backend:
    """Runs payloads; see the module notes."""

    def run(self, payloads: List[Dict[str, Any]], on_result: OnResult,
            should_stop: ShouldStop) -> None:
        """Run every payload, calling ``on_result`` per finished case.

        Raises
        ------
        KeyboardInterrupt
            When ``should_stop()`` became true; the cases in flight are stopped.
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release the back-end's resources."""


class LocalBackend(Backend):
    """Local worker processes (see the module notes).

    Parameters
    ----------
    workers : int, optional
        Worker processes (default ``os.cpu_count()``).
    case_function : callable
        What a worker calls with a payload (default :func:`worker.run_case`); it must be
        importable by name in the worker (a module-level function).
    log_file : Path, optional
        Where the workers' log messages go (:func:`worker.init_worker`; ``run_study`` sets
        ``DIR/workers.log``).
    """

    def __init__(self, workers: Optional[int] = None,
                 case_function: Callable[[Dict[str, Any]], Dict[str, Any]] = run_case,
                 log_file: Optional[Path] = None) -> None:
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self.case_function = case_function
        self.log_file = log_file
        # a case function of the caller's own script needs its __main__ in the workers
        self.context = (multiprocessing.get_context("spawn")
                        if getattr(case_function, "__module__", None) == "__main__"
                        else CleanSpawnContext())
        self.pools = 0  # pools started (1 + the number of broken pools)

    def run(self, payloads: List[Dict[str, Any]], on_result: OnResult,
            should_stop: ShouldStop) -> None:
        """Run every payload in the pool (see :meth:`Backend.run` and the module notes)."""
        queue: Deque[Dict[str, Any]] = deque(payloads)
        while queue:
            suspects = self._pool(queue, on_result, should_stop)
            if suspects:
                log.warning("a worker process died; running the %d case(s) it took down, "
                            "each in a process of its own", len(suspects))
                self._isolated(suspects, on_result, should_stop)

    def _log(self) -> Optional[str]:
        return str(self.log_file) if self.log_file else None

    def _pool(self, queue: Deque[Dict[str, Any]], on_result: OnResult,
              should_stop: ShouldStop) -> List[Dict[str, Any]]:
        """Run from ``queue`` in one pool until it is empty or the pool breaks.

        Returns the payloads that were in flight when the pool broke (empty otherwise).
        """
        self.pools += 1
        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=self.context,
                                   initializer=init_worker,
                                   initargs=(self._log(), os.getpid()))
        in_flight: Dict[Any, Dict[str, Any]] = {}
        submitted = 0
        try:
            while queue or in_flight:
                if should_stop():
                    raise KeyboardInterrupt
                while queue and len(in_flight) < self.workers:
                    p = queue.popleft()
                    try:
                        in_flight[pool.submit(self.case_function, p)] = p
                        submitted += 1
                    except BrokenProcessPool:  # broke since the last wait: p never started
                        if not submitted:  # a pool that breaks before any case: no retry
                            # here; its workers could not start: not the case's (#32)
                            on_result(infrastructure_result(
                                p["id"], "the worker pool broke before the case started "
                                         "(a worker process could not start)"))
                            continue
                        queue.appendleft(p)
                        suspects = list(in_flight.values())
                        in_flight.clear()
                        return suspects
                done, _ = wait(list(in_flight), timeout=POLL, return_when=FIRST_COMPLETED)
                if should_stop():
                    raise KeyboardInterrupt
                broken = False
                for fut in done:
                    p = in_flight.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        in_flight[fut] = p  # a suspect, with the others in flight
                        continue
                    except OSError as exc:  # the environment, not the case (#18 S5)
                        result = infrastructure_result(p["id"], os_error_reason(exc))
                    except Exception as exc:  # noqa: BLE001 - e.g. a result that is not picklable
                        result = failed_result(p["id"], f"the case raised {type(exc).__name__}"
                                                        f": {exc}")
                    on_result(result)
                if broken:
                    suspects = list(in_flight.values())
                    in_flight.clear()
                    return suspects
            return []
        except BaseException:
            _terminate(pool, list(in_flight))
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _isolated(self, payloads: List[Dict[str, Any]], on_result: OnResult,
                  should_stop: ShouldStop) -> None:
        """Run each payload in a process of its own (at most ``workers`` at a time).

        The process sends :data:`STARTED` before it runs the case, then the result: one that
        dies before saying it started died while starting (an infrastructure row, run again
        next time: issue #32), one that dies after it is the case's crash
        (:func:`~orchestrator.study.worker.died_result`).
        """
        pending = deque(payloads)
        running: List[List[Any]] = []  # [process, connection, payload, result, started]
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    p = pending.popleft()
                    recv, send = self.context.Pipe(duplex=False)
                    proc = self.context.Process(target=_run_alone,
                                                args=(self.case_function, p, send,
                                                      self._log(), os.getpid()), daemon=True)
                    proc.start()
                    send.close()
                    running.append([proc, recv, p, None, False])
                ready = wait_ready([r[1] for r in running if r[3] is None]
                                   + [r[0].sentinel for r in running], timeout=POLL)
                if should_stop():
                    raise KeyboardInterrupt
                for entry in list(running):
                    proc, recv, p = entry[:3]
                    if entry[3] is None and recv in ready:
                        _receive(entry)
                    if proc.sentinel in ready or not proc.is_alive():
                        proc.join()
                        while entry[3] is None and recv.poll():
                            _receive(entry)
                        recv.close()
                        running.remove(entry)
                        if entry[3]:
                            on_result(entry[3])
                        elif entry[4]:
                            on_result(died_result(p["id"], proc.exitcode))
                        else:
                            on_result(started_result(p["id"], proc.exitcode))
        except BaseException:
            for proc, *_ in running:
                proc.terminate()
            for proc, *_ in running:
                proc.join(5.0)
            raise


def _receive(entry: List[Any]) -> None:
    """Read one message of an isolated process into its entry (:meth:`LocalBackend._isolated`)."""
    try:
        message = entry[1].recv()
    except (EOFError, OSError):
        entry[3] = False  # the process died before sending
        return
    if message == STARTED:
        entry[4] = True
    else:
        entry[3] = message


def _run_alone(case_function: Callable[[Dict[str, Any]], Dict[str, Any]],
               payload: Dict[str, Any], conn: Any, log_file: Optional[str],
               parent: Optional[int] = None) -> None:
    """Body of an isolated process: say it started, run the case, send the result.

    It dies with ``parent`` (:func:`~orchestrator.study.worker.die_with_parent`).
    """
    init_worker(log_file, parent)
    conn.send(STARTED)
    conn.send(case_function(payload))
    conn.close()


def _terminate(pool: ProcessPoolExecutor, in_flight: Sequence[Any] = (),
               grace: float = TERMINATE_GRACE) -> None:
    """Stop the pool's worker processes, so that shutting the pool down cannot hang.

    SIGTERM first: a running case stops between two steps (its run defers the signal) and
    returns; an idle worker dies. Once the futures ``in_flight`` are done (at most ``grace``
    seconds), every worker still alive is killed (SIGKILL): a worker that died inside the
    call queue's ``get`` may hold its lock, and a live worker waiting for that lock would
    never see the pool's shutdown sentinel (``shutdown(wait=True)`` then waits forever).
    """
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for proc in processes:
        try:
            proc.terminate()
        except (OSError, AttributeError):
            pass
    if in_flight:
        wait(in_flight, timeout=grace)
    for proc in processes:
        try:
            if proc.is_alive():
                proc.kill()
            proc.join(timeout=grace)
        except (OSError, AttributeError, ValueError):
            pass


def _identity(address: str, timeout: float) -> Dict[str, Any]:
    """The identity of the server at ``address``, asked within ``timeout`` seconds (#18 S8).

    Runs ``distributed.comm.connect`` and one ``identity`` message in an event loop of a
    daemon thread of its own, the whole bounded by ``timeout``: the client's own handshake has
    no bound on its first read, so a port that accepts and never answers would hang it.

    Raises
    ------
    SchedulerError
        The address is malformed, refuses, does not answer within ``timeout`` seconds, or is
        not a Dask scheduler; one line naming it.
    """
    head = f"cannot reach the Dask scheduler at {address}"
    box: Dict[str, Any] = {}

    async def ask() -> Any:
        from distributed.comm import connect
        from distributed.security import Security

        # the client's own connection arguments (TLS from the Dask configuration, if any)
        comm = await connect(address, timeout=timeout,
                             **Security().get_connection_args("client"))
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    def body() -> None:
        try:
            box["info"] = asyncio.run(asyncio.wait_for(ask(), timeout))
        except BaseException as exc:  # noqa: BLE001 - reported by the caller
            box["error"] = exc

    thread = threading.Thread(target=body, name="auv-cosim-scheduler-probe", daemon=True)
    thread.start()
    thread.join(timeout + CLOSE_TIMEOUT)
    exc = box.get("error")
    if thread.is_alive() or isinstance(exc, (asyncio.TimeoutError, TimeoutError)):
        raise SchedulerError(f"{head}: it did not answer within {timeout:g} s "
                             "(--scheduler-timeout)")
    if exc is not None:
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise SchedulerError(f"{head}: {text}")
    info = box.get("info")
    kind = info.get("type") if isinstance(info, dict) else type(info).__name__
    if not isinstance(info, dict) or kind in ("Worker", "Nanny"):
        raise SchedulerError(f"{head}: it answered, but is not a Dask scheduler ({kind!r})")
    return info


def _task_failed(exc: BaseException) -> str:
    """The reason of a Dask task that raised (a killed worker, a lost scheduler)."""
    text = " ".join(str(exc).split())
    return f"the Dask task failed: {type(exc).__name__}" + (f": {text}" if text else "")


class DaskBackend(Backend):
    """An existing Dask cluster (see the module notes).

    Parameters
    ----------
    address : str
        The scheduler's address, e.g. ``tcp://10.0.0.5:8786``.
    timeout : float, optional
        Seconds to reach the scheduler (default :data:`CONNECT_TIMEOUT`; issue #18 S8).

    Raises
    ------
    SchedulerError
        From :meth:`connect`, when the scheduler cannot be reached in ``timeout`` seconds.
    """

    def __init__(self, address: str, timeout: Optional[float] = None) -> None:
        self.address = address
        self.timeout = float(CONNECT_TIMEOUT if timeout is None else timeout)
        if not (math.isfinite(self.timeout) and self.timeout > 0):
            raise SchedulerError(f"--scheduler-timeout {timeout!r}: must be a positive number "
                                 "of seconds")
        self.client: Any = None

    def connect(self) -> None:
        """Connect to the scheduler within :attr:`timeout` seconds (see the module notes).

        Raises
        ------
        SchedulerError
            dask.distributed is missing, or the scheduler cannot be reached or does not answer
            in time: one line naming the address.
        """
        try:
            from dask.distributed import Client
        except ImportError as exc:
            raise SchedulerError(f"--scheduler {self.address}: dask.distributed is not "
                                 f"installed ({exc}); pip install 'dask[distributed]'"
                                 ) from None
        quiet = logging.getLogger("distributed")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)  # its own connection errors: ours is the one line
        try:
            _identity(self.address, self.timeout)  # bounded: a silent port, not a scheduler
            box: Dict[str, Any] = {}

            def make() -> None:
                try:
                    box["client"] = Client(self.address, timeout=self.timeout,
                                           set_as_default=False)
                except BaseException as exc:  # noqa: BLE001 - reported below
                    box["error"] = exc

            thread = threading.Thread(target=make, name="auv-cosim-dask-client", daemon=True)
            thread.start()
            thread.join(self.timeout + CLOSE_TIMEOUT)
            if thread.is_alive():  # it answered the probe, then fell silent
                raise SchedulerError(f"cannot reach the Dask scheduler at {self.address}: it "
                                     f"did not answer within {self.timeout:g} s "
                                     "(--scheduler-timeout)")
            if "error" in box:
                exc = box["error"]
                text = " ".join(str(exc).split()) or type(exc).__name__
                raise SchedulerError(f"cannot reach the Dask scheduler at {self.address}: "
                                     f"{text}")
            self.client = box["client"]
        finally:
            quiet.setLevel(level)

    def run(self, payloads: List[Dict[str, Any]], on_result: OnResult,
            should_stop: ShouldStop, fmu_files: Optional[Dict[str, Path]] = None) -> None:
        """Run every payload on the cluster (:meth:`Backend.run`); ``fmu_files``: sha -> file.

        A task that raises (a killed worker, a lost scheduler, a full disk on the worker) is
        an infrastructure result (issue #18 S5).
        """
        from orchestrator.study.worker import run_case_in_subprocess

        if self.client is None:
            self.connect()
        client = self.client
        needed = {info["sha"] for p in payloads for info in p["fmus"].values()}
        files = fmu_files or {}
        blobs = {f"auv-cosim-fmu-{sha}": Path(files[sha]).read_bytes() for sha in needed}
        scattered = client.scatter(blobs, broadcast=True) if blobs else {}
        futures: Dict[Any, Dict[str, Any]] = {}
        for p in payloads:
            mine = {info["sha"]: scattered[f"auv-cosim-fmu-{info['sha']}"]
                    for info in p["fmus"].values()}
            fut = client.submit(run_case_in_subprocess, p, mine, pure=False, retries=0,
                                key=f"auv-cosim-case-{p['id']}-{os.getpid()}-{id(p)}")
            futures[fut] = p
        try:
            while futures:
                done = [f for f in futures if f.done()]
                if should_stop():
                    raise KeyboardInterrupt
                if not done:
                    time.sleep(POLL / 2)
                    continue
                for fut in done:
                    p = futures.pop(fut)
                    try:
                        result = fut.result()
                    except (Exception, asyncio.CancelledError) as exc:  # noqa: BLE001
                        # KilledWorker, a lost scheduler (cancelled): not the case's (#18 S5)
                        result = infrastructure_result(p["id"], _task_failed(exc))
                    on_result(result)
        except BaseException:
            self._cancel(list(futures))
            raise
        finally:
            self._cancel(list(scattered.values()) if scattered else [])

    def _cancel(self, futures: List[Any]) -> None:
        """Cancel ``futures`` on the cluster (nothing if the scheduler is gone)."""
        if futures and self.client is not None:
            try:
                self.client.cancel(futures)
            except Exception:  # noqa: BLE001 - a lost scheduler: nothing to cancel there
                log.debug("could not cancel %d Dask futures", len(futures), exc_info=True)

    def close(self) -> None:
        """Close the client within :data:`CLOSE_TIMEOUT` seconds (the cluster stays)."""
        client, self.client = self.client, None
        if client is not None:
            try:
                client.close(timeout=CLOSE_TIMEOUT)
            except Exception:  # noqa: BLE001 - a scheduler gone silent: nothing to wait for
                log.debug("the Dask client did not close cleanly", exc_info=True)
