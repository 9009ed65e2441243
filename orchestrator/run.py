"""The main job: run a scenario through the FMUs and write results, summary and figures."""

from __future__ import annotations

import logging
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple

from components import __version__
from orchestrator.auv.metrics import MetricsObserver, delta_0_of, extremes, failure_kind_of
from orchestrator.auv.roles import roles_of_system
from orchestrator.core.lock import output_lock
from orchestrator.core.master import Master, MasterError
from orchestrator.core.observer import Observer
from orchestrator.core.output import (
    OutputDirError,
    OutputWriteError,
    check_no_links,
    prepare_output_dir,
    remove_created,
    write_json_atomic,
)
from orchestrator.core.recorder import (
    MAX_OUTPUT_BYTES,
    PARTIAL,
    RESULTS,
    CsvRecorder,
    ProgressObserver,
    output_budget_problem,
)
from orchestrator.core.scenario import Scenario, ScenarioError
from orchestrator.core.signals import deferred_interrupts, reset_pythonfmu_at_exit
from orchestrator.core.state import StateFileError, StateSaver, SystemState, point_index
from orchestrator.core.system import free_system, load_system

log = logging.getLogger("auv_cosim.run")


class OutputBudgetError(ScenarioError):
    """A run's results would exceed its output budget (``--max-output``).

    Refused before it starts: one line naming the estimate and the budget (bad input, exit
    status 2).
    """


@dataclass
class RunOutput:
    """Where a run wrote its files and what it measured."""

    out_dir: Path
    status: str
    summary: Dict[str, Any]
    recorder: CsvRecorder


def versions(fmu_dir: Optional[Path] = None) -> Dict[str, str]:
    """Versions of the tools involved, and the digest the FMUs were built from."""
    out = {"antsmc_auv": __version__, "python": platform.python_version(),
           "platform": platform.platform()}
    for mod in ("fmpy", "pythonfmu", "numpy", "scipy", "matplotlib", "lxml"):
        try:
            out[mod] = getattr(__import__(mod), "__version__", "?")
        except Exception:  # noqa: BLE001 - a missing optional module is just not reported
            out[mod] = "not installed"
    try:
        from fmus.build import source_digest
        out["source_digest"] = source_digest()
    except Exception:  # noqa: BLE001 - reported as absent
        pass
    if fmu_dir is not None:
        from orchestrator.core.reading import json_or_none

        manifest = json_or_none(Path(fmu_dir) / "manifest.json")
        out["fmus_built_from_digest"] = manifest.get("digest", "?") if isinstance(
            manifest, dict) else "unknown (no manifest.json)"
    return out


def state_observers() -> Dict[str, Any]:
    """The observers of :func:`run_scenario` that carry a state, by class name (their classes).

    What a state file for ``auv-cosim run --from-state`` must hold in its ``observers``
    (:func:`orchestrator.core.state.read_state`): the recorder's and the metrics' states,
    checked from the file before any folder is made (the progress bar and the state saver
    carry none).
    """
    return {cls.__name__: cls for cls in (CsvRecorder, MetricsObserver)}


def check_state_capable(system: Any, what: str) -> None:
    """Every FMU of ``system`` declares it can get, set and serialize its state.

    Raises
    ------
    StateFileError
        Naming the first instance whose modelDescription says ``canGetAndSetFMUstate`` or
        ``canSerializeFMUstate`` is false: its resumed run could not be exact (issue #21).
    """
    for name in system.order:
        inst = system.instances[name]
        cs = inst.model_description.coSimulation
        for flag in ("canGetAndSetFMUstate", "canSerializeFMUstate"):
            if not getattr(cs, flag, False):
                raise StateFileError(
                    f"{what}: instance {name!r} ({inst.fmu_path.name}) declares {flag}="
                    "\"false\" in its modelDescription: its state cannot be saved and "
                    "restored, so the run could not go on exactly; run without state files")


def run_scenario(scenario: Scenario, out_dir: Path, fmu_dir: Path, progress: bool = True,
                 figures: bool = True, observers: Sequence[Observer] = (),
                 save_state: Optional[Tuple[float, Path]] = None,
                 resume: Optional[SystemState] = None,
                 max_output: float = MAX_OUTPUT_BYTES) -> RunOutput:
    """Run ``scenario`` with the FMUs of ``fmu_dir``; write results into ``out_dir``.

    Always writes ``summary.json`` (also when the run fails or is interrupted, with the
    reason, and with the run's ``verdict``, see docs/verdicts.md); the results are
    ``results.csv`` when complete, ``results.partial.csv`` otherwise. Wiring and scenario
    errors are raised before anything is written. ``observers`` are extra observers (e.g. a
    benchmark's), called after the recorder and the metrics at every point.

    ``save_state = (T, FILE)`` writes the system's state file at the communication point T and
    goes on; ``resume`` (:func:`orchestrator.core.state.read_state`) starts from a saved point
    instead of the start, so the run goes on exactly as the one that saved it (its results
    start at that point). A bad T or a state file that does not fit the system raises
    :class:`~orchestrator.core.state.StateFileError` before anything is written. A run whose
    ``results.csv`` would exceed ``max_output`` bytes (estimated from its rows and columns)
    raises :class:`OutputBudgetError` before it starts (issue #31 row 5).

    Called from the main thread, SIGINT and SIGTERM are deferred until ``summary.json`` is
    written (:func:`orchestrator.core.signals.deferred_interrupts`): the master stops between two
    steps, the FMUs are freed, the summary says ``interrupted``, and
    :class:`~orchestrator.core.signals.Interrupted` is raised. From another thread nothing changes.

    Raises
    ------
    MasterError
        After the partial results and the summary are on disk.
    OutputWriteError
        The results file could not be written (a full disk): the rows already written are kept
        (``results.partial.csv``) and ``summary.json`` is still attempted, with status
        ``failed`` and the reason (``summary_written`` on the exception says whether it
        could be written). Also raised when only ``summary.json`` could not be written.
    KeyboardInterrupt
        (:class:`~orchestrator.core.signals.Interrupted` for a signal) likewise.
    """
    out_dir = Path(out_dir)
    saver = None
    if save_state is not None:
        t_save, state_path = save_state
        k_save = point_index(scenario, float(t_save), "--save-state")
        if resume is not None and k_save < resume.k:
            raise StateFileError(f"--save-state {t_save!r}: before the time of --from-state "
                                 f"({resume.time!r} s)")
        saver = StateSaver(Path(state_path), k_save, scenario)
    created = prepare_output_dir(out_dir)  # OutputDirError: one line naming the folder
    with output_lock(out_dir, what=f"auv-cosim run {scenario.name}"):  # one writer, #18 S3
        try:  # issue #31 row 3: no name the run writes is a link (refused before it runs)
            check_no_links(out_dir, (RESULTS, PARTIAL, RESULTS + ".part", "summary.json"))
        except OutputDirError:
            remove_created(created)
            raise
        try:
            return _run_locked(scenario, out_dir, fmu_dir, progress, figures, observers,
                               saver, resume, max_output)
        except ScenarioError:  # found while loading (a bad FMU, wiring): nothing was written
            remove_created(created)  # no folder of ours stays (nor its lock file)
            raise


def _run_locked(scenario: Scenario, out_dir: Path, fmu_dir: Path, progress: bool,
                figures: bool, observers: Sequence[Observer], saver: Optional[StateSaver],
                resume: Optional[SystemState], max_output: float) -> RunOutput:
    """:func:`run_scenario` once the output folder's lock is held."""
    reset_pythonfmu_at_exit()  # pythonfmu's at-exit use-after-free (orchestrator/core/signals.py)
    # SIGINT/SIGTERM only set a flag until the summary is written (orchestrator/core/signals.py):
    # a KeyboardInterrupt raised inside an FMU's Python code would crash the process
    with deferred_interrupts() as stop_request:
        system = load_system(scenario, fmu_dir)
        if saver is not None or resume is not None:  # a capability used: declared? (#21)
            try:
                check_state_capable(system, "--save-state" if saver is not None
                                    else "--from-state")
            except StateFileError:
                free_system(system)
                raise
        roles = roles_of_system(system)  # who plays plant, target, controller ([roles])
        recorder = CsvRecorder(out_dir, every=scenario.record_every, extremes=extremes(roles))
        columns = system.columns()
        n_columns = 1 + len(columns) + 2 * sum(1 for c in recorder.extremes_wanted
                                               if c in columns)
        first = resume.k if resume is not None else 0
        problem = output_budget_problem((scenario.n_steps - first) // scenario.record_every
                                        + 1, n_columns, max_output)
        if problem:  # issue #31 row 5: refused before it starts (nothing is written)
            free_system(system)
            raise OutputBudgetError(f"{scenario.where('stop')}: {problem}")
        metrics = MetricsObserver(delta_0=delta_0_of(scenario, system, roles),
                                  criteria=scenario.tables["verdict"], roles=roles)
        observers = [recorder, metrics, *observers]
        if progress:
            observers.append(ProgressObserver(scenario.n_steps, desc=scenario.name))
        if saver is not None:
            observers.append(saver)  # last: it saves the others' states at its point
        master = Master(system, observers, stop_request=stop_request, resume=resume)
        error: Optional[BaseException] = None
        t_wall = time.perf_counter()
        try:
            master.run()
        except (MasterError, KeyboardInterrupt, OutputWriteError) as exc:
            error = exc  # OutputWriteError: the results file could not be written (full disk)
        finally:
            free_system(system)
        wall = time.perf_counter() - t_wall
        summary = _summary(scenario, fmu_dir, master, recorder, metrics, wall, error)
        if resume is not None:
            summary["resumed_from"] = {"file": str(resume.path), "time": resume.time,
                                       "k": resume.k}
        if saver is not None:
            summary["state_saved"] = ({"file": str(saver.path), "time": saver.saved_time}
                                      if saver.saved_time is not None else None)
        written = False
        try:  # also after a full disk: the summary is small and says what happened
            write_json_atomic(out_dir / "summary.json", summary)
            written = True
        except OutputWriteError as exc:
            if error is None:
                raise
            log.error("%s", exc)  # the run's own error is the one raised
        if isinstance(error, OutputWriteError):
            error.summary_written = written
        from orchestrator.auv.plots import plot_results, remove_figures
        drawn = figures and master.info.status == "completed"
        if not drawn:  # an earlier run's figures would show results no longer there
            remove_figures(out_dir)
        if error is not None:
            raise error
    if drawn:
        plot_results(out_dir)
    return RunOutput(out_dir, master.info.status, summary, recorder)


def _summary(scenario: Scenario, fmu_dir: Path, master: Master, recorder: CsvRecorder,
             metrics: MetricsObserver, wall: float,
             error: Optional[BaseException]) -> Dict[str, Any]:
    """The content of ``summary.json`` (see :func:`run_scenario`)."""
    info = master.info
    simulated = info.steps * scenario.step
    summary: Dict[str, Any] = {
        "status": info.status,
        "error": info.error,
        "scenario": scenario.to_dict(),
        "versions": versions(fmu_dir),
        "steps": info.steps,
        "simulated_time": simulated,
        "wall_time": wall,
        "real_time_factor": simulated / wall if wall > 0 else None,
        "results_file": recorder.final_path.name if recorder.final_path else None,
        "stepping_order": master.system.order,
        "roles": metrics.roles.to_dict(),
        "delta_0": metrics.delta_0,
        "metrics": metrics.summary(),
        "verdict": metrics.verdict(),
    }
    if scenario.events:  # issue #19: what was applied, and the recovery after each
        summary["events"] = {"applied": master.applied,
                             "recovery": metrics.recovery_summary()}
    if isinstance(error, MasterError):
        summary["failure"] = {"instance": error.instance, "call": error.call,
                              "time": error.time, "status": error.status,
                              "fmu_message": error.fmu_message,
                              "fmu_category": error.fmu_category,
                              "kind": failure_kind_of(error)}
    elif isinstance(error, OutputWriteError):
        summary["failure"] = {"file": error.path.name, "reason": error.strerror,
                              "time": info.steps * scenario.step + scenario.start,
                              "kept": error.kept}
    return summary
