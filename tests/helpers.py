"""Helpers shared by the test modules (imported as ``helpers``; pytest puts tests/ on sys.path)."""

from __future__ import annotations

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
