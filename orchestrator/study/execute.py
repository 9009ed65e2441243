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
    others get their real results; the study goes on with a fresh pool.
:class:`DaskBackend`
    ``dask.distributed.Client(address)`` of an existing scheduler. The FMU files are
    scattered once to every worker (``broadcast=True``) as bytes, so workers on other
    machines need no shared file system, only this project installed; each task runs its
    case in a fresh Python process on the worker
    (:func:`~orchestrator.study.worker.run_case_in_subprocess`).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from typing import Any, Callable, Deque, Dict, List, Optional, Sequence

from orchestrator.study.worker import died, failed_result, init_worker, run_case

__all__ = ["Backend", "DaskBackend", "LocalBackend", "SchedulerError", "CONNECT_TIMEOUT"]

log = logging.getLogger("auv_cosim.study")

OnResult = Callable[[Dict[str, Any]], None]
ShouldStop = Callable[[], bool]
POLL = 0.2            # s between two looks at the stop request
TERMINATE_GRACE = 10.0  # s for the cases in flight to stop between two steps after SIGTERM
CONNECT_TIMEOUT = 10.0  # s to reach a Dask scheduler


class SchedulerError(RuntimeError):
    """The Dask scheduler cannot be reached (names the address and the reason)."""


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
        self.context = multiprocessing.get_context("spawn")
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
                                   initializer=init_worker, initargs=(self._log(),))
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
                            on_result(failed_result(p["id"], "the worker pool broke before "
                                                             "the case started"))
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
        """Run each payload in a process of its own (at most ``workers`` at a time)."""
        pending = deque(payloads)
        running: List[List[Any]] = []  # [process, connection, payload, result]
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    p = pending.popleft()
                    recv, send = self.context.Pipe(duplex=False)
                    proc = self.context.Process(target=_run_alone,
                                                args=(self.case_function, p, send,
                                                      self._log()), daemon=True)
                    proc.start()
                    send.close()
                    running.append([proc, recv, p, None])
                ready = wait_ready([r[1] for r in running if r[3] is None]
                                   + [r[0].sentinel for r in running], timeout=POLL)
                if should_stop():
                    raise KeyboardInterrupt
                for entry in list(running):
                    proc, recv, p, result = entry
                    if result is None and recv in ready:
                        try:
                            entry[3] = recv.recv()
                        except (EOFError, OSError):
                            entry[3] = False  # the process died before sending
                    if proc.sentinel in ready or not proc.is_alive():
                        proc.join()
                        if entry[3] is None and recv.poll():
                            try:
                                entry[3] = recv.recv()
                            except (EOFError, OSError):
                                entry[3] = False
                        recv.close()
                        running.remove(entry)
                        on_result(entry[3] or failed_result(p["id"], died(proc.exitcode)))
        except BaseException:
            for proc, *_ in running:
                proc.terminate()
            for proc, *_ in running:
                proc.join(5.0)
            raise


def _run_alone(case_function: Callable[[Dict[str, Any]], Dict[str, Any]],
               payload: Dict[str, Any], conn: Any, log_file: Optional[str]) -> None:
    """Body of an isolated process: run the case, send the result."""
    init_worker(log_file)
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


class DaskBackend(Backend):
    """An existing Dask cluster (see the module notes).

    Parameters
    ----------
    address : str
        The scheduler's address, e.g. ``tcp://10.0.0.5:8786``.
    timeout : float, optional
        Seconds to reach the scheduler (default :data:`CONNECT_TIMEOUT`).

    Raises
    ------
    SchedulerError
        From :meth:`connect`, when the scheduler cannot be reached.
    """

    def __init__(self, address: str, timeout: Optional[float] = None) -> None:
        self.address = address
        self.timeout = CONNECT_TIMEOUT if timeout is None else timeout
        self.client: Any = None

    def connect(self) -> None:
        """Connect to the scheduler (one line on failure: :class:`SchedulerError`)."""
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
            self.client = Client(self.address, timeout=self.timeout, set_as_default=False)
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError (address)
            text = " ".join(str(exc).split()) or type(exc).__name__
            raise SchedulerError(f"cannot reach the Dask scheduler at {self.address}: "
                                 f"{text}") from None
        finally:
            quiet.setLevel(level)

    def run(self, payloads: List[Dict[str, Any]], on_result: OnResult,
            should_stop: ShouldStop, fmu_files: Optional[Dict[str, Path]] = None) -> None:
        """Run every payload on the cluster (:meth:`Backend.run`); ``fmu_files``: sha -> file."""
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
                    except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost task
                        text = " ".join(str(exc).split())
                        result = failed_result(p["id"], f"the Dask task failed: "
                                                        f"{type(exc).__name__}: {text}")
                    on_result(result)
        except BaseException:
            client.cancel(list(futures))
            raise
        finally:
            client.cancel(list(scattered.values()) if scattered else [])

    def close(self) -> None:
        """Close the client (the cluster stays)."""
        if self.client is not None:
            try:
                self.client.close()
            finally:
                self.client = None
