"""How a process with FMUs stops: deferred interrupts during a run, and a safe exit.

Interrupts. During a run, SIGINT and SIGTERM stop the master between two steps.

pythonfmu runs the FMUs' Python code in this interpreter, on the thread that calls them. With
Python's default handler a Ctrl-C raises ``KeyboardInterrupt`` wherever the main thread
happens to be, usually inside an FMU callback; pythonfmu turns that into fmi2Fatal and the
process crashes later, when the instance is freed (docs/fmu-status.md). So, during a run:

* :func:`deferred_interrupts` installs handlers for SIGINT and SIGTERM that only record the
  signal in a :class:`StopRequest` (no exception is raised, wherever the handler runs);
* the master reads ``StopRequest.signum`` once per macro step, outside every FMU call, and
  raises :class:`Interrupted` (a ``KeyboardInterrupt``) there; the run then ends through the
  normal path: observers finished (``results.partial.csv``), FMUs freed, ``summary.json``
  written with status and verdict ``interrupted``; ``auv-cosim run`` exits with 130;
* a second signal while the first is pending or being handled exits at once with
  128 + the signal number (130 for SIGINT, 143 for SIGTERM), without a summary: the way out
  of a run that does not stop;
* on leaving, the previous handlers are restored (also on errors). A signal that was recorded
  but not acted on (it came after the last step) is then re-delivered to the previous handler
  (a ``KeyboardInterrupt`` for Ctrl-C), unless an exception is already propagating.

Early signals. Before a run's deferral (while modules load, the scenario is read), a front
end raises ``KeyboardInterrupt`` from its handler; Python may swallow that exception when the
signal lands in a callback (a weakref callback of the import machinery prints "Exception
ignored in ..." and goes on), and the command would run to its end. So the front end's handler
first records the signal (:func:`note_early_signal`); :func:`deferred_interrupts` takes a
recorded one over as if it had come during the run (the master stops before its first step),
and :func:`take_early_signal` tells a front end that one came and was not acted on.

Nothing is installed when the caller is not the main thread (Python allows handlers only
there; a run in a worker thread keeps Python's behaviour, and a ``KeyboardInterrupt`` is never
raised in a worker thread anyway), nor for a signal whose current handler is ignored
(``SIG_IGN``, e.g. a background job) or was not installed from Python.

Exit (:func:`reset_pythonfmu_at_exit`): pythonfmu 0.7's at-exit use-after-free, and its cure,
are described in ``fmus/python_host.py`` (every FMU of this project applies the cure itself in
a Python host; the orchestrator registers it too, before any FMU is loaded).
"""

from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager
from typing import Any, Dict, Iterator, List, Optional, Sequence

__all__ = ["Interrupted", "StopRequest", "deferred_interrupts", "NEVER", "note_early_signal",
           "reset_pythonfmu_at_exit", "reset_pythonfmu_state", "take_early_signal"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The run was stopped between two steps by a signal (SIGINT or SIGTERM).

    Attributes
    ----------
    signum : int
        The signal.
    time : float or None
        Communication point reached [s].
    """

    def __init__(self, signum: int, time: Optional[float] = None) -> None:
        self.signum, self.time = signum, time
        text = f"interrupted by {signal.Signals(signum).name}"
        if time is not None:
            text += f" at t = {time:.6g} s"
        super().__init__(text)


class StopRequest:
    """The signal received during a run (``signum``, 0: none); read by the master per step."""

    __slots__ = ("signum", "acted")

    def __init__(self) -> None:
        self.signum = 0
        self.acted = False

    def interrupt(self, time: Optional[float] = None) -> Interrupted:
        """The exception to raise for the recorded signal (marks the request as acted on)."""
        self.acted = True
        return Interrupted(self.signum, time)


#: A request that is never set (the master's default: one attribute read per step).
NEVER = StopRequest()

_EARLY: List[int] = []  # signals a front end's handler recorded outside a run's deferral


def note_early_signal(signum: int) -> None:
    """Record a signal that arrived outside a run's deferral (call it from the handler)."""
    _EARLY.append(signum)


def take_early_signal() -> int:
    """The first recorded early signal (0: none), forgetting them all."""
    first = _EARLY[0] if _EARLY else 0
    del _EARLY[:]
    return first


#: Whether a second signal exits without its message on stderr: set in a study's worker
#: processes (orchestrator/study/worker.py), whose signals come from the study's main
#: process tearing its pool down, not from a user who insists.
QUIET_SECOND_SIGNAL = [False]


def _handler(stop: StopRequest):
    def handle(signum: int, frame: Any) -> None:
        if stop.signum:  # second signal: the run did not stop (or the user insists)
            if not QUIET_SECOND_SIGNAL[0]:
                os.write(2, f"\nsecond {signal.Signals(signum).name}: exiting at once, "
                            "summary.json is not written\n".encode())
            os._exit(128 + signum)
        stop.signum = signum

    return handle


@contextmanager
def deferred_interrupts(signals: Sequence[int] = SIGNALS) -> Iterator[StopRequest]:
    """Record ``signals`` in a :class:`StopRequest` instead of raising (see the module notes).

    Yields
    ------
    StopRequest
        Set by the handlers; pass it to :class:`orchestrator.core.master.Master`. When the caller
        is not the main thread nothing is installed and the request is never set.
    """
    stop = StopRequest()
    stop.signum = take_early_signal()  # one that came before and may have been swallowed
    previous: Dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        handle = _handler(stop)
        for signum in signals:
            old = signal.getsignal(signum)
            if old is None or old == signal.SIG_IGN:
                continue
            try:
                signal.signal(signum, handle)
            except ValueError:  # not the main interpreter
                break
            previous[signum] = old
    ok = False
    try:
        yield stop
        ok = True
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)
        if ok and stop.signum in previous and not stop.acted:  # after the last step
            signal.raise_signal(stop.signum)


# -- exit ---------------------------------------------------------------------------------------
def reset_pythonfmu_state() -> int:
    """:func:`fmus.python_host.reset_pythonfmu_state` (imported when called, see above)."""
    from fmus.python_host import reset_pythonfmu_state as reset

    return reset()


def reset_pythonfmu_at_exit() -> None:
    """Register :func:`reset_pythonfmu_state` to run when the interpreter exits (once).

    Call it in any process that loads pythonfmu FMUs (it is cheap and idempotent; the FMUs of
    this project call it too, :func:`fmus.python_host.guard_exit`).
    """
    from fmus.python_host import guard_exit  # not at import: a front end imports this early

    guard_exit()
