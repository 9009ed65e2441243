"""Interrupts (issue #9): Ctrl-C and SIGTERM stop a run cleanly; Ctrl-C in a foreign host.

* ``auv-cosim run`` in child processes, sent SIGINT or SIGTERM at varied times once stepping
  has started: every trial exits with 130, ``summary.json`` says ``interrupted`` (status and
  verdict) and ``results.partial.csv`` is readable (orchestrator/core/signals.py).
* The deferral itself: handlers restored (also on errors), skipped from a worker thread or for
  an ignored signal, a late signal re-delivered, a second signal exits at once.
* The FMU callbacks (fmus/slave_base.py): a ``KeyboardInterrupt`` inside an adapter fails the
  call and is raised again in the calling (host) frame after the call; and plain
  ``fmpy.simulate_fmu`` interrupted with SIGINT does not crash.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.auv.plots import load_results
from orchestrator.core.signals import (
    Interrupted,
    StopRequest,
    deferred_interrupts,
    note_early_signal,
    reset_pythonfmu_state,
    take_early_signal,
)

ROOT = Path(__file__).resolve().parent.parent
CRASH = (-signal.SIGSEGV, -signal.SIGABRT, -signal.SIGBUS, -signal.SIGILL, -signal.SIGFPE)
# a child started from a background job inherits SIGINT ignored (and would ignore our signal):
# give it Python's own handler first, as in an interactive shell
UNIGNORE = "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "


# -- auv-cosim run, interrupted ------------------------------------------------------------
def interrupt_run(fmu_dir: Path, out: Path, signum: int, delay: float) -> dict:
    """Start ``auv-cosim run`` (600 s), wait until it steps, wait ``delay``, send ``signum``."""
    cmd = [sys.executable, "-c", UNIGNORE + "from orchestrator.cli import main; "
           "sys.exit(main(sys.argv[1:]))", "run", "--stop", "600", "--fmu-dir", str(fmu_dir),
           "--no-build", "--no-figures", "-q", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    part = out / "results.csv.part"
    deadline = time.monotonic() + 60
    while not part.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(delay)
    sent = proc.poll() is None
    if sent:
        proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    return {"rc": proc.returncode, "stdout": stdout, "stderr": stderr, "sent": sent,
            "delay": delay, "out": out}


def check_interrupted(trial: dict, signum: int) -> None:
    what = f"delay {trial['delay']} s, stderr: {trial['stderr'][-800:]}"
    assert trial["sent"], f"the run ended before the signal ({what})"
    assert trial["rc"] == 130, what
    out = trial["out"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted", what
    assert summary["verdict"]["verdict"] == "interrupted", what
    assert signal.Signals(signum).name in summary["error"], summary["error"]
    assert summary["results_file"] == "results.partial.csv"
    assert not (out / "results.csv").exists() and not (out / "results.csv.part").exists()
    r = load_results(out)
    t = r["time"]
    assert len(t) >= 2 and np.all(np.diff(t) > 0), what
    assert t[-1] <= summary["simulated_time"] + 1e-9
    assert np.all(np.isfinite(r["plant.xi"]))
    assert "verdict: interrupted" in trial["stdout"]
    assert "Fatal" not in trial["stderr"] and "Traceback" not in trial["stderr"], what


@pytest.mark.fmu
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_auv_cosim_run_interrupted_cleanly(built_fmus, tmp_path, signum):
    """10 trials, the signal 0.3 ... 2.5 s after stepping started, two trials at a time."""
    fmu_dir = built_fmus["AuvPlant"].parent
    delays = [0.3, 2.5, 0.6, 2.0, 0.9, 1.6, 1.2, 0.45, 1.9, 0.75]
    with cf.ThreadPoolExecutor(2) as pool:
        trials = list(pool.map(lambda i: interrupt_run(fmu_dir, tmp_path / f"run{i}", signum,
                                                       delays[i]), range(len(delays))))
    for trial in trials:
        check_interrupted(trial, signum)


# -- the deferral ----------------------------------------------------------------------------
def test_deferred_interrupts_record_and_restore():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with deferred_interrupts() as stop:
        assert signal.getsignal(signal.SIGINT) is not before[signal.SIGINT]
        signal.raise_signal(signal.SIGTERM)  # recorded, no exception, the process lives
        assert stop.signum == signal.SIGTERM
        exc = stop.interrupt(1.5)
        assert isinstance(exc, Interrupted) and isinstance(exc, KeyboardInterrupt)
        assert str(exc) == "interrupted by SIGTERM at t = 1.5 s" and exc.signum == signal.SIGTERM
    assert {s: signal.getsignal(s) for s in before} == before  # acted on: not re-delivered


def test_an_early_signal_python_swallowed_stops_the_run_before_its_first_step(built_fmus,
                                                                              tmp_path):
    """A signal recorded before the deferral (its KeyboardInterrupt swallowed in a callback,
    "Exception ignored in ...") is taken over: the run stops at t0 as if it had come then."""
    from orchestrator.core.scenario import load_scenario
    from orchestrator.run import run_scenario

    take_early_signal()
    note_early_signal(signal.SIGINT)
    with pytest.raises(Interrupted):
        run_scenario(load_scenario("paper", {"stop": 1.0}), tmp_path,
                     built_fmus["AuvPlant"].parent, progress=False, figures=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["steps"] == 0
    assert take_early_signal() == 0  # taken over by the run: nothing left for the front end


def test_the_command_exits_130_after_a_swallowed_early_signal(monkeypatch, capsys):
    """A command that finished although a signal came (swallowed) still says interrupted."""
    from orchestrator import cli

    monkeypatch.setattr(cli, "_main", lambda argv: note_early_signal(signal.SIGTERM) or 0)
    assert cli.main(["list"]) == cli.EXIT_INTERRUPTED
    assert "interrupted" in capsys.readouterr().err
    assert take_early_signal() == 0


def test_handlers_restored_on_error_and_late_signal_redelivered():
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(ZeroDivisionError):
        with deferred_interrupts():
            signal.raise_signal(signal.SIGINT)
            raise ZeroDivisionError  # in flight: the pending signal is not re-delivered on top
    assert signal.getsignal(signal.SIGINT) is before
    with pytest.raises(KeyboardInterrupt):  # recorded, not acted on: passed on at the end
        with deferred_interrupts():
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


def test_nothing_installed_from_a_worker_thread_or_for_an_ignored_signal():
    seen = {}

    def worker():
        with deferred_interrupts():
            seen["handler"] = signal.getsignal(signal.SIGINT)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen["handler"] is signal.getsignal(signal.SIGINT)
    old = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        with deferred_interrupts():
            assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGTERM, old)


def test_second_signal_exits_at_once():
    code = textwrap.dedent("""
        import os, signal, time
        from orchestrator.core.signals import deferred_interrupts
        with deferred_interrupts() as stop:
            os.kill(os.getpid(), signal.SIGTERM)
            assert stop.signum == signal.SIGTERM
            print("recorded", flush=True)
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        print("not reached")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=30, cwd=ROOT)
    assert proc.returncode == 128 + signal.SIGTERM
    assert proc.stdout.strip() == "recorded"
    assert "second SIGTERM: exiting at once" in proc.stderr
    # in a study's worker (init_worker) the same exit, without the message meant for a user
    quiet = code.replace("with deferred_interrupts()",
                         "from orchestrator.study.worker import init_worker\n"
                         "init_worker()\nwith deferred_interrupts()")
    proc = subprocess.run([sys.executable, "-c", quiet], capture_output=True, text=True,
                          timeout=30, cwd=ROOT)
    assert proc.returncode == 128 + signal.SIGTERM and proc.stdout.strip() == "recorded"
    assert "second SIGTERM" not in proc.stderr, proc.stderr


@pytest.mark.fmu
def test_master_stops_between_steps_on_a_stop_request(built_fmus, tmp_path):
    from orchestrator.core.master import Master
    from orchestrator.core.observer import Observer
    from orchestrator.core.recorder import CsvRecorder
    from orchestrator.core.scenario import load_scenario
    from orchestrator.core.system import free_system, load_system

    stop = StopRequest()

    class Signal(Observer):  # what a handler does: set the field, nothing else
        def observe(self, k, t, master):
            if k == 120:
                stop.signum = signal.SIGINT

    sc = load_scenario("paper", {"stop": 5.0})
    system = load_system(sc, built_fmus["AuvPlant"].parent)
    master = Master(system, [CsvRecorder(tmp_path, every=1), Signal()], stop_request=stop)
    try:
        with pytest.raises(Interrupted) as err:
            master.run()
    finally:
        free_system(system)
    assert err.value.time == pytest.approx(1.2) and stop.acted
    assert master.info.status == "interrupted" and master.info.steps == 120
    assert len(load_results(tmp_path)["time"]) == 121


def test_reset_pythonfmu_state_is_harmless_without_pythonfmu():
    assert reset_pythonfmu_state() >= 0  # never raises; 0 when no pythonfmu binary is loaded


# -- Ctrl-C inside an FMU callback -----------------------------------------------------------
def _plant():
    from fmus.auv_plant import AuvPlant

    slave = AuvPlant(instance_name="plant")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    return slave


def _messages(slave):
    return [m.msg for m in slave.log_queue]


@pytest.mark.skipif(sys.getprofile() is not None, reason="a profiler is active")
def test_keyboard_interrupt_in_do_step_fails_the_step_and_reaches_the_caller():
    slave = _plant()

    def interrupted(*args):
        raise KeyboardInterrupt

    slave.advance = interrupted
    after = []

    def host():
        ok = slave.do_step(0.0, 0.01)
        after.append(ok)  # the interrupt is raised at this call, in the host's frame

    with pytest.raises(KeyboardInterrupt):
        host()
    assert after == [] and sys.getprofile() is None
    assert slave.steps == 0
    assert any("doStep at t = 0.0 s interrupted by KeyboardInterrupt; the call fails; the "
               "interrupt is raised again in the host's code" in m for m in _messages(slave))


@pytest.mark.skipif(sys.getprofile() is not None, reason="a profiler is active")
def test_keyboard_interrupt_in_a_getter_returns_the_last_outputs():
    slave = _plant()
    vrs = [vr for vr, d in slave._decl.items() if d.causality == "output" and d.type == "Real"]
    good = slave.get_real(vrs)
    slave._dirty = True

    def interrupted(*args):
        raise KeyboardInterrupt

    slave.evaluate = interrupted
    got = []

    def host():
        got.append(slave.get_real(vrs))  # get_real returned; append is the next host event

    with pytest.raises(KeyboardInterrupt):
        host()
    assert got == [] and sys.getprofile() is None
    assert any("fmi2GetReal interrupted by KeyboardInterrupt" in m for m in _messages(slave))
    del slave.evaluate
    assert slave.get_real(vrs) == good


def test_with_a_profiler_active_the_interrupt_only_fails_the_call():
    slave = _plant()

    def interrupted(*args):
        raise KeyboardInterrupt

    slave.advance = interrupted
    previous = sys.getprofile()
    sys.setprofile(lambda frame, event, arg: None)
    try:
        assert slave.do_step(0.0, 0.01) is False  # no exception: the profiler is not replaced
    finally:
        sys.setprofile(previous)
    msgs = _messages(slave)
    assert any("interrupted by KeyboardInterrupt; the call fails" in m for m in msgs)
    assert not any("raised again" in m for m in msgs)


FMPY_HOST = UNIGNORE + """
from fmpy import simulate_fmu

said = []


def step_finished(time, recorder):  # say once that stepping has started
    if not said and time > 0.5:
        said.append(print("stepping", flush=True))
    return True

simulate_fmu(sys.argv[1], stop_time=1e5, step_size=0.01, output_interval=0.01,
             step_finished=step_finished)
"""


PLAIN_FMPY_DELAYS = (0.0, 0.003, 0.01, 0.03, 0.07, 0.15, 0.3, 0.6, 0.9, 1.2)  # [s]


@pytest.mark.fmu
@pytest.mark.parametrize("model", ["AuvPlant", "AntsmcController"])
def test_plain_fmpy_interrupted_does_not_crash(built_fmus, model):
    """``fmpy.simulate_fmu`` (no deferral in the host), SIGINT 0 ... 1.2 s into stepping, ten
    trials: every one ends as Python ends on Ctrl-C (killed by SIGINT: status -2, 130 in a
    shell) with the KeyboardInterrupt raised in fmpy's code, never pythonfmu's fmi2Fatal.

    The FMU replaced Python's default SIGINT handler when its code was imported by one that
    never raises inside FMU code (fmus/python_host.py): an interrupt that lands in a callback
    is raised in fmpy's frame once the call has returned. Before that handler, about one trial
    in ten hit the first instruction of a callback and ended in fmi2Fatal (status 1).
    """
    outcomes = []
    for delay in PLAIN_FMPY_DELAYS:
        proc = subprocess.Popen([sys.executable, "-c", FMPY_HOST, str(built_fmus[model])],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert proc.stdout.readline().strip() == "stepping"
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        try:
            output, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            output, _ = proc.communicate()
            pytest.fail(f"the interrupt was lost: still running 30 s later\n{output[-2000:]}")
        assert proc.returncode == -signal.SIGINT, (delay, output[-2000:])
        assert "KeyboardInterrupt" in output and "Fatal" not in output, output[-2000:]
        assert "interrupted by KeyboardInterrupt" not in output, output[-2000:]  # not in a call
        outcomes.append(proc.returncode)
    print(f"{model}: exit statuses {outcomes}")
