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

Nothing is installed when the caller is not the main thread (Python allows handlers only
there; a run in a worker thread keeps Python's behaviour, and a ``KeyboardInterrupt`` is never
raised in a worker thread anyway), nor for a signal whose current handler is ignored
(``SIG_IGN``, e.g. a background job) or was not installed from Python.

Exit (:func:`reset_pythonfmu_at_exit`). pythonfmu 0.7's binary holds a C++ global
``std::shared_ptr<PyState> pyState`` and an ELF destructor (``onLibraryUnload``) that assigns
``pyState = nullptr``. At process exit the C++ static destructors run first (exit's
``__cxa_atexit`` handlers) and free the shared pointer's control block; ``_dl_fini`` then runs
the ELF destructor, which releases the dangling pointer again: a read and a decrement in freed
heap memory (valgrind: "Invalid read of size 4 in finalizePythonInterpreter ... inside a block
of size 128 free'd ... by __run_exit_handlers"). Usually harmless; depending on where malloc
put the freed chunk, glibc aborts ("corrupted double-linked list", status -6). Every
process that ever loaded a pythonfmu FMU is exposed, even after freeing every instance: the
first copy of the library loaded stays mapped (it defines STB_GNU_UNIQUE symbols, so
``dlclose`` cannot unload it). The fix: before the interpreter finalizes, call the library's
exported ``finalizePythonInterpreter`` (the function the destructor calls) in every loaded copy,
so ``pyState`` is empty and both destructors find nothing to free. Safe in a Python host
(pythonfmu did not initialize the interpreter there: its PyState thread has already ended).
"""

from __future__ import annotations

import atexit
import ctypes
import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Any, Dict, Iterator, List, Optional, Sequence

__all__ = ["Interrupted", "StopRequest", "deferred_interrupts", "NEVER",
           "reset_pythonfmu_at_exit", "reset_pythonfmu_state"]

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


def _handler(stop: StopRequest):
    def handle(signum: int, frame: Any) -> None:
        if stop.signum:  # second signal: the run did not stop (or the user insists)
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
        Set by the handlers; pass it to :class:`orchestrator.master.Master`. When the caller
        is not the main thread nothing is installed and the request is never set.
    """
    stop = StopRequest()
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
class _DlPhdrInfo(ctypes.Structure):  # the leading fields of struct dl_phdr_info
    _fields_ = [("dlpi_addr", ctypes.c_void_p), ("dlpi_name", ctypes.c_char_p)]


class _DlInfo(ctypes.Structure):  # Dl_info of dladdr
    _fields_ = [("dli_fname", ctypes.c_char_p), ("dli_fbase", ctypes.c_void_p),
                ("dli_sname", ctypes.c_char_p), ("dli_saddr", ctypes.c_void_p)]


_PHDR_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(_DlPhdrInfo), ctypes.c_size_t,
                                  ctypes.c_void_p)


def _loaded_objects() -> List[bytes]:
    """Names of the shared objects loaded in this process, as the loader knows them."""
    libc = ctypes.CDLL(None)
    names: List[bytes] = []

    def collect(info: Any, size: int, data: Any) -> int:
        name = info.contents.dlpi_name
        if name:
            names.append(name)
        return 0

    libc.dl_iterate_phdr(_PHDR_CALLBACK(collect), None)
    return names


def reset_pythonfmu_state() -> int:
    """Empty pythonfmu's ``pyState`` in every loaded copy of its binary (see the module notes).

    Calls ``finalizePythonInterpreter`` of each loaded shared object that defines it (checked
    with ``dladdr``: the symbol must belong to that very object). Linux only; never raises.

    Returns
    -------
    int
        How many copies were reset.
    """
    if not sys.platform.startswith("linux"):
        return 0
    count = 0
    try:
        libc = ctypes.CDLL(None)
        libc.dladdr.argtypes = [ctypes.c_void_p, ctypes.POINTER(_DlInfo)]
        for name in _loaded_objects():
            if not name.endswith(b".so"):  # pythonfmu's binary, whatever the FMU named it
                continue
            try:
                lib = ctypes.CDLL(name.decode(errors="surrogateescape"),
                                  mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
                func = lib.finalizePythonInterpreter
            except (OSError, AttributeError):
                continue
            info = _DlInfo()
            addr = ctypes.cast(func, ctypes.c_void_p).value
            if libc.dladdr(addr, ctypes.byref(info)) and info.dli_fname == name:
                func.restype = None
                func()
                count += 1
    except Exception:  # noqa: BLE001 - at exit: never fail, the reset is a precaution
        pass
    return count


_REGISTERED = []


def reset_pythonfmu_at_exit() -> None:
    """Register :func:`reset_pythonfmu_state` to run when the interpreter exits (once).

    Call it in any process that loads pythonfmu FMUs (it is cheap and idempotent).
    """
    if not _REGISTERED:
        atexit.register(reset_pythonfmu_state)
        _REGISTERED.append(True)
