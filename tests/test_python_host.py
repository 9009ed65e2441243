"""fmus/python_host.py: the FMUs' guards in a Python host (Ctrl-C never inside FMU code, exit).

Fast tier, in-process: "FMU code" is code compiled with a file name under a registered root, so
the handler's decision is exercised without pythonfmu. The closed loop (an FMU in a plain fmpy
host, interrupted; valgrind at exit) is in tests/test_interrupts.py and tests/test_fuzz.py.
"""

from __future__ import annotations

import atexit
import importlib
import signal
import sys
import threading
from pathlib import Path

import pytest

from fmus import python_host

FAKE_FMU = """
def fmu_call(log):
    import signal
    signal.raise_signal(signal.SIGINT)  # Python runs the handler at the next instruction
    log.append("fmu call finished")
    return "outputs"
"""


@pytest.fixture
def restore_sigint():
    """Python's default handler during the test (an FMU loaded by an earlier test of the
    session has installed its own copy of the guard), the previous one after."""
    previous = signal.getsignal(signal.SIGINT)
    roots = python_host._fmu_aware_sigint.roots
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)
    python_host._fmu_aware_sigint.roots = roots


def _fake_fmu(root: Path):
    namespace: dict = {}
    exec(compile(FAKE_FMU, str(root / "pkg" / "fake_fmu.py"), "exec"), namespace)
    return namespace["fmu_call"]


@pytest.mark.skipif(sys.getprofile() is not None, reason="a profiler is active")
def test_interrupt_inside_fmu_code_is_raised_in_the_host_after_the_call(tmp_path,
                                                                        restore_sigint):
    assert python_host.guard_interrupts(str(tmp_path)) is True
    assert signal.getsignal(signal.SIGINT) is python_host._fmu_aware_sigint
    fmu_call, log, got = _fake_fmu(tmp_path), [], []
    with pytest.raises(KeyboardInterrupt):
        got.append(fmu_call(log))  # raised at the host's next call (append), after the return
    assert log == ["fmu call finished"]  # the FMU's code ran to its end, nothing raised there
    assert got == [] and sys.getprofile() is None  # the one-shot hook removed itself


def test_interrupt_in_host_code_is_raised_at_once(tmp_path, restore_sigint):
    python_host.guard_interrupts(str(tmp_path))
    reached = []
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
        reached.append(True)
    assert reached == []


def test_with_a_profiler_the_interrupt_is_raised_inside_the_fmu_code(tmp_path, restore_sigint):
    """No hook can be placed: raised at once, where the adapters' ``try`` turns it into a
    failed call (tests/test_interrupts.py)."""
    python_host.guard_interrupts(str(tmp_path))
    fmu_call, log = _fake_fmu(tmp_path), []
    previous = sys.getprofile()
    sys.setprofile(lambda *args: None)
    try:
        with pytest.raises(KeyboardInterrupt):
            fmu_call(log)
    finally:
        sys.setprofile(previous)
    assert log == []


def test_every_fmu_registers_its_root_with_the_one_handler(tmp_path, restore_sigint):
    a, b = tmp_path / "a", tmp_path / "b"
    assert python_host.guard_interrupts(str(a)) and python_host.guard_interrupts(str(b))
    assert python_host.guard_interrupts(str(a))  # registered once
    handler = signal.getsignal(signal.SIGINT)
    assert handler is python_host._fmu_aware_sigint
    assert [r for r in handler.roots if r.startswith(str(tmp_path))] == [f"{a}/", f"{b}/"]


def test_a_host_handler_is_left_alone(tmp_path, restore_sigint):
    def mine(signum, frame):
        pass

    signal.signal(signal.SIGINT, mine)
    assert python_host.guard_interrupts(str(tmp_path)) is False
    assert signal.getsignal(signal.SIGINT) is mine


def test_nothing_installed_from_a_worker_thread(tmp_path, restore_sigint):
    result = []
    worker = threading.Thread(target=lambda: result.append(
        python_host.guard_interrupts(str(tmp_path))))
    worker.start()
    worker.join()
    assert result == [False] and signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_this_interpreter_is_a_python_host_and_the_exit_guard_is_registered_once():
    assert python_host.started_by_a_python_host()  # pytest runs as a program: orig_argv set
    assert python_host.guard_exit() and python_host.guard_exit()
    assert getattr(atexit, "_antsmc_pythonfmu_exit_guard", False)


def test_guards_do_nothing_in_an_interpreter_pythonfmu_started(tmp_path, monkeypatch,
                                                               restore_sigint):
    """pythonfmu's Py_Initialize leaves ``sys.orig_argv`` empty (checked by hand with an
    embedding C program): there the guards must not act (pythonfmu finalizes that
    interpreter from its own thread)."""
    monkeypatch.setattr(sys, "orig_argv", [])
    assert not python_host.started_by_a_python_host()
    assert python_host.guard_exit() is False
    before = signal.getsignal(signal.SIGINT)
    assert python_host.guard_interrupts(str(tmp_path)) is False
    assert signal.getsignal(signal.SIGINT) is before


def test_reset_pythonfmu_state_never_raises():
    assert python_host.reset_pythonfmu_state() >= 0


def test_interrupt_while_fmu_code_is_imported_is_raised_after_the_import(tmp_path,
                                                                         restore_sigint,
                                                                         monkeypatch):
    """The first fmi2Instantiate imports the FMU's script: the import machinery's frames lie
    between it and the host; raised there the interrupt would fail the import (pythonfmu's
    fmi2Fatal). It is raised in the importing frame, after the import completed."""
    name = "fake_fmu_script_sigint"
    (tmp_path / f"{name}.py").write_text(
        "import signal\nsignal.raise_signal(signal.SIGINT)\nDONE = True\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    python_host.guard_interrupts(str(tmp_path))
    got = []
    with pytest.raises(KeyboardInterrupt):
        got.append(importlib.import_module(name))
    assert got == [] and sys.modules[name].DONE is True
    sys.modules.pop(name)
