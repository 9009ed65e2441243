"""Helpers shared by the test modules (imported as ``helpers``; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import signal
from pathlib import Path

from orchestrator.master import Master
from orchestrator.recorder import MemoryRecorder
from orchestrator.system import free_system, load_system


def fmu_dir(built_fmus: dict) -> Path:
    """Folder of the session's built FMUs."""
    return built_fmus["AuvPlant"].parent


def master_run(built_fmus: dict, scenario) -> MemoryRecorder:
    """Run ``scenario`` through the FMUs with an in-memory recorder; return it."""
    system = load_system(scenario, fmu_dir(built_fmus))
    rec = MemoryRecorder(every=scenario.record_every)
    try:
        Master(system, [rec]).run()
    finally:
        free_system(system)
    return rec


def signal_text(rc: int) -> str:
    """How a child process ended, from its return code ("died with signal SIGSEGV", ...)."""
    if rc < 0:
        try:
            return f"died with signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"died with signal {-rc}"
    return f"exited with code {rc}"
