"""What an FMU of this project does to a Python host process: Ctrl-C and exit.

pythonfmu runs the FMUs' Python code in the host's own interpreter when the host is Python
(fmpy, libcosimpy's Python, a notebook), on the host's thread. Two of that process's behaviours
break FMUs, and a host cannot be expected to know; this module (bundled into every FMU,
standard library only) handles both when the first FMU's code is imported. Nothing here runs in
an interpreter that pythonfmu started itself (a C host): see :func:`started_by_a_python_host`.

Ctrl-C (:func:`guard_interrupts`). Python's default SIGINT handler raises
``KeyboardInterrupt`` wherever the main thread is, usually inside an FMU callback; an exception
escaping a callback is pythonfmu's fmi2Fatal (the instance is dead; freeing it later crashes
the host), and the adapters' own ``try`` cannot cover the first instruction of a callback. So,
if the process's SIGINT handler is Python's default (``signal.default_int_handler``) and this
is the main thread, the FMU replaces it by a handler that looks at the interrupted stack:

* no FMU frame on it (the main thread is in the host's code): the default handler's
  behaviour, ``KeyboardInterrupt`` raised there;
* an FMU frame on it (code under a registered FMU resources folder: the adapters, the bundled
  components, the FMU's copy of pythonfmu; also while the first ``fmi2Instantiate`` imports
  them): nothing is raised inside the FMU; the ``KeyboardInterrupt`` is raised in the host's
  frame that made the FMI call (the first frame below the FMU's that is not the import
  machinery's), once the call has returned there (a one-shot ``sys.setprofile`` hook,
  :func:`raise_in_host`), and the call itself completes normally. With a profiler installed (the
  hook cannot be placed), it is raised at once as before: the adapters' ``try`` turns it into a
  failed call.

A host that installs its own SIGINT handler (before or after) keeps it: only Python's default
is replaced, and a handler installed later replaces this one. Every FMU of the process shares
the one handler (each registers its resources folder with it).

Exit (:func:`guard_exit`). pythonfmu 0.7's binary holds a C++ global
``std::shared_ptr<PyState> pyState`` and an ELF destructor that assigns ``pyState = nullptr``.
At process exit the C++ static destructors run first and free the shared pointer's control
block; ``_dl_fini`` then runs the ELF destructor, which releases the dangling pointer again: a
read and a decrement in freed memory (valgrind: "Invalid read of size 4 in
finalizePythonInterpreter"). Usually harmless; depending on where malloc put the freed chunk,
glibc aborts ("corrupted double-linked list", status -6). Every process that ever loaded a
pythonfmu FMU is exposed, even after freeing every instance (the library stays mapped: its
STB_GNU_UNIQUE symbols make it unloadable). The cure: before the interpreter finalizes, call
the library's exported ``finalizePythonInterpreter`` (the function the destructor calls) in
every loaded copy, so ``pyState`` is empty and both destructors find nothing to free
(:func:`reset_pythonfmu_state`, registered with ``atexit``). Safe in a Python host: pythonfmu
did not initialize that interpreter, so its PyState holds no thread and no interpreter.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import signal
import sys
import threading
from typing import Any, List

__all__ = ["GUARDED", "started_by_a_python_host", "guard_interrupts", "guard_exit", "raise_in_host",
           "reset_pythonfmu_state"]


GUARDED = True  # imported first by each FMU script, so that its bundle's __init__ runs first


def started_by_a_python_host() -> bool:
    """True when this interpreter was started as a program (``python ...``), not embedded.

    pythonfmu starts the interpreter of a native host with ``Py_Initialize()`` and no
    arguments, which leaves ``sys.orig_argv`` empty; a ``python`` process has at least the
    program name there. Only in the first case does pythonfmu own the interpreter (and finalize
    it from its own thread), and only there would the guards of this module be wrong.
    """
    return bool(getattr(sys, "orig_argv", None))


# -- Ctrl-C ------------------------------------------------------------------------------------
def raise_in_host(host: Any) -> bool:
    """Raise ``KeyboardInterrupt`` in frame ``host`` once the current FMI call returns there.

    A profile function (``sys.setprofile``, this thread only) waits for the next event of
    ``host`` itself, which comes after the FMI call: its next call of a builtin or its return
    (events of FMU frames and of the host's logger callbacks are other frames), removes itself
    and raises there. False (nothing done) for ``host`` None or with a profiler installed (it
    is not replaced).
    """
    if host is None or sys.getprofile() is not None:
        return False

    def hook(frame: Any, event: str, arg: Any) -> None:
        if frame is host:
            sys.setprofile(None)
            raise KeyboardInterrupt

    sys.setprofile(hook)
    return True


def _fmu_aware_sigint(signum: int, frame: Any) -> None:
    """SIGINT handler: ``KeyboardInterrupt`` in the host's code, never inside an FMU."""
    roots = _fmu_aware_sigint.roots  # type: ignore[attr-defined]
    outermost = None
    f = frame
    while f is not None:
        if f.f_code.co_filename.startswith(roots):
            outermost = f
        f = f.f_back
    if outermost is not None:
        host = outermost.f_back
        # the first fmi2Instantiate imports the FMU's script: skip the import machinery's
        # frames between it and the host (raised there, the interrupt would fail the import)
        while host is not None and host.f_code.co_filename.startswith("<frozen importlib"):
            host = host.f_back
        if raise_in_host(host):
            return  # raised when the FMI call has returned to the host
    raise KeyboardInterrupt


_fmu_aware_sigint.roots = ()  # type: ignore[attr-defined]


def guard_interrupts(root: str) -> bool:
    """Install the FMU-aware SIGINT handler (see the module notes) and register ``root``.

    Parameters
    ----------
    root : str
        Folder holding this FMU's Python code (its resources folder); frames of files under
        it count as FMU frames.

    Returns
    -------
    bool
        True when the handler in place is the FMU-aware one (installed now or by another FMU of
        the process); False when the process keeps its own handler (not Python's default, not
        the main thread, or an interpreter pythonfmu started).
    """
    if not started_by_a_python_host():
        return False
    root = os.path.join(os.path.abspath(root), "")
    try:
        current = signal.getsignal(signal.SIGINT)
        handler = current if getattr(current, "_antsmc_fmu_guard", False) else None
        if handler is None:
            if current is not signal.default_int_handler:
                return False
            if threading.current_thread() is not threading.main_thread():
                return False
            handler = _fmu_aware_sigint
            handler._antsmc_fmu_guard = True  # type: ignore[attr-defined]
            signal.signal(signal.SIGINT, handler)
        if root not in handler.roots:
            handler.roots = handler.roots + (root,)
        return True
    except (ValueError, OSError, AttributeError):  # not the main interpreter, no signals
        return False


# -- exit --------------------------------------------------------------------------------------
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


def guard_exit() -> bool:
    """Register :func:`reset_pythonfmu_state` with ``atexit``, once per process.

    Call it in any Python process that loads pythonfmu FMUs (cheap, idempotent); every FMU of
    this project calls it when its code is imported. Nothing is registered in an interpreter
    that pythonfmu started (a native host): there pythonfmu finalizes the interpreter from its
    own thread while it resets ``pyState``, and the hook would run inside that reset.

    Returns
    -------
    bool
        True when the hook is registered (now or before).
    """
    if not started_by_a_python_host():
        return False
    flag = "_antsmc_pythonfmu_exit_guard"
    if not getattr(atexit, flag, False):  # shared by every bundled copy of this module
        atexit.register(reset_pythonfmu_state)
        setattr(atexit, flag, True)
    return True
