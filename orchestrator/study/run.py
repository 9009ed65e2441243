"""Running a study: skip the finished cases, run the others, write kpis.csv and the report.

``DIR`` (the ``--out`` folder) receives

* ``kpis.csv``: one row per case (:mod:`orchestrator.study.columns`), each appended and
  flushed as its case finishes, rewritten sorted by case id at the end;
* ``study.json``: the study file, its cases (id and factor values), the FMUs and their
  digests, the tool versions;
* ``controllers.json``: each controller's definition (the study's table) and the parameter
  table it runs with in each scenario (issue #22);
* ``traces/<case>.csv``: the thinned run of the representative case of each scenario x
  controller (:mod:`orchestrator.study.traces`; a finished case without its trace runs again);
* ``report.md``, ``report.html`` and ``figures/`` (:mod:`orchestrator.study.report`);
* ``workers.log``: the log messages of the local worker processes (the FMUs' errors);
* ``cases/<id>/`` with each case's ``results.csv`` and ``summary.json`` with
  ``--keep-results`` (otherwise a case's results folder is deleted once its row is taken).

Resuming: rerunning the same study into the same ``DIR`` skips every case whose id already
has a finished row (status ``completed`` or ``failed``); interrupted cases run again. The cases
to run are started longest first (by their number of steps; expansion order among equals), so
that a long case does not run alone at the end.

Interrupts: in the main thread, SIGINT and SIGTERM are recorded
(:func:`orchestrator.core.signals.deferred_interrupts`) and acted on between two results: the
cases in flight are stopped, the finished rows stay in kpis.csv (sorted), the report covers
them, and :attr:`StudyRun.interrupted` is set. A second signal exits at once
(kpis.csv holds every finished row even then).

One study per folder (issue #18 S4): :func:`run_study` holds the folder's exclusive lock
(:func:`study_lock`, :mod:`orchestrator.core.lock`) for its whole run, so a second study or a run
into the same folder is refused at once (:class:`~orchestrator.core.lock.OutputLockedError`, naming
the holder). The lock is taken once per process and folder: ``auv-cosim study`` takes it before
it builds the FMUs into the folder and :func:`run_study` then goes on under it. A folder whose
kpis.csv holds rows of another study (``study.json`` names it) is refused
(:func:`check_study_folder`, :class:`StudyFolderError`) instead of losing those rows; the same
study (the same ``name``) resumes.

Infrastructure failures (issue #18 S5): a case whose files could not be written, whose worker
was killed from outside or whose Dask task was lost has a row of status ``infrastructure``
(:mod:`orchestrator.study.worker`), which is not a result: it is counted in
:attr:`StudyRun.infrastructure`, left out of the report's statistics, and run again by the next
run. A write of the study's own files that fails (kpis.csv, study.json, the report) stops the
study with :class:`~orchestrator.core.output.OutputWriteError` naming the file; the rows written
before stay in kpis.csv and no temporary file stays.
"""

from __future__ import annotations

import copy
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional

from orchestrator.core.lock import output_lock
from orchestrator.core.output import OutputDirError, OutputWriteError
from orchestrator.core.reading import json_or_none
from orchestrator.study.analysis import annotate
from orchestrator.study.cases import Case
from orchestrator.study.columns import (
    INFRASTRUCTURE,
    KpiFile,
    case_columns,
    columns,
    read_rows,
    result_row,
)
from orchestrator.study.execute import Backend, DaskBackend, LocalBackend
from orchestrator.study.model import Study
from orchestrator.study.score import case_score

__all__ = ["StudyFolderError", "StudyRun", "check_study_folder", "payload", "run_study",
           "study_lock"]


class StudyFolderError(OutputDirError):
    """The output folder holds another study's rows (names it; issue #18 S4)."""


# folder (resolved) -> the thread of this process that holds its lock through study_lock
_HELD: Dict[str, int] = {}
_HELD_GUARD = threading.Lock()


@contextmanager
def study_lock(out: Path, name: str) -> Iterator[None]:
    """Hold the exclusive lock of the study folder ``out`` (issue #18 S4).

    Taken once per process: inside a ``study_lock`` of the same folder in the same thread
    (``auv-cosim study`` around :func:`run_study`) it does nothing more, since a second
    ``flock`` of the same process on another descriptor would conflict with the first.

    Parameters
    ----------
    out : Path
        The study's folder (must exist).
    name : str
        The study's name, recorded as the holder (``auv-cosim study <name>``).

    Raises
    ------
    OutputLockedError
        Another process (or another thread of this one) writes into ``out``: one line naming
        the folder and the holder.
    """
    key = str(Path(out).resolve())
    me = threading.get_ident()
    with _HELD_GUARD:
        mine = _HELD.get(key) == me
    if mine:
        yield
        return
    with output_lock(Path(out), what=f"auv-cosim study {name}"):
        with _HELD_GUARD:
            _HELD[key] = me
        try:
            yield
        finally:
            with _HELD_GUARD:
                _HELD.pop(key, None)


def check_study_folder(out: Path, study: Study) -> None:
    """Refuse a folder whose kpis.csv holds rows of another study (issue #18 S4).

    A study is the same when its ``name`` is (``study.json``): then it resumes (its finished
    rows are kept, as documented). A folder without rows, or without kpis.csv, is free.

    Raises
    ------
    StudyFolderError
        One line naming the folder, the other study (and its file) and what to do.
    """
    out = Path(out)
    run = [n for n in ("results.csv", "results.partial.csv", "summary.json")
           if (out / n).exists() or (out / n).is_symlink()]
    if run:  # issue #31 row 12: one folder holds one kind of output (figures/ is shared)
        raise StudyFolderError(
            f"{out}: holds a run's results ({', '.join(run)}); a study and a run never share "
            "a folder: choose another --out for the study (or move that folder away)")
    rows = read_rows(out / "kpis.csv")
    if not rows:
        return
    other = json_or_none(out / "study.json")
    name = other.get("name") if isinstance(other, dict) else None
    if name == study.name:
        return
    what = (f"of the study {name!r}" + (f" ({other['file']})" if other.get("file") else "")
            if isinstance(name, str) else "of an unknown study (no readable study.json)")
    raise StudyFolderError(
        f"{out}: holds {len(rows)} row(s) in kpis.csv {what}; the study {study.name!r} would "
        "replace them: choose another --out for it (or move that folder away)")


@dataclass
class StudyRun:
    """What a study run did."""

    out: Path
    total: int
    skipped: int
    ran: int = 0
    interrupted: bool = False
    counts: Dict[str, int] = field(default_factory=dict)   # verdict (or status) -> cases
    results: List[Dict[str, Any]] = field(default_factory=list)  # the worker results
    report: List[Path] = field(default_factory=list)
    #: the results of the cases that failed for infrastructure reasons (issue #18 S5): not
    #: results of the study; their rows run again next time
    infrastructure: List[Dict[str, Any]] = field(default_factory=list)


def payload(case: Case, out: Path, fmu_dir: Path, keep: bool,
            trace: bool = False) -> Dict[str, Any]:
    """The plain data a worker needs to run ``case`` (:func:`worker.run_case`).

    ``trace``: return the run's thinned columns with the result (the representative case).
    """
    data = copy.deepcopy(case.data)
    for name, path in case.fmus.items():
        data["instances"][name]["fmu"] = str(Path(path).resolve())
    return {"id": case.id, "label": case.label, "path": str(case.scenario.path),
            "text": case.scenario.text, "data": data, "fmu_dir": str(fmu_dir),
            "out": str((out / "cases" / case.id).resolve()) if keep else None,
            "trace": trace,
            "fmus": {n: {"name": Path(p).name, "sha": case.fmu_digests[n]}
                     for n, p in case.fmus.items()}}


def _write_study_json(study: Study, cases: List[Case], out: Path, fmu_dir: Path,
                      reps: Dict[Any, str]) -> None:
    from orchestrator.core.output import write_json_atomic
    from orchestrator.core.scenario import description
    from orchestrator.run import versions

    fmus: Dict[str, str] = {}
    scenarios: Dict[str, Dict[str, Any]] = {}
    for c in cases:
        for name, path in c.fmus.items():
            fmus[str(path)] = c.fmu_digests[name]
        sc = c.scenario
        info = scenarios.setdefault(str(c.factors["scenario"]), {
            "file": str(sc.path), "description": description(sc.path) if sc.path else "",
            "start": sc.start, "stop": sc.stop, "step": sc.step,
            "band": list(sc.tables["verdict"].band), "cases": 0})
        info["cases"] += 1
    write_json_atomic(out / "study.json", {
        "name": study.name, "file": str(study.path) if study.path else None,
        "description": study.description, "text": study.text,
        "factor_columns": study.factor_columns(),
        "reference": study.reference,
        "scenarios": scenarios,
        "representatives": [{"scenario": s, "controller": k, "case": i}
                            for (s, k), i in reps.items()],
        "cases": [{"case": c.id, "factors": c.factors, "scenario_file": str(c.scenario.path)}
                  for c in sorted(cases, key=lambda c: c.id)],
        "fmus": fmus, "versions": versions(fmu_dir)})
    _write_controllers_json(study, cases, out)


def _write_controllers_json(study: Study, cases: List[Case], out: Path) -> None:
    """``controllers.json``: each controller's definition and its parameters per scenario.

    The definition is the study's ``[controllers.<label>]`` table (or, without one, the
    scenario's own controller); ``by_scenario`` holds the parameter table the controller
    instance runs with in each scenario (after ``inherit``/``carry``; the first case of the
    scenario, before any grid or Monte Carlo value of a controller parameter), so a reader
    sees what was compared without opening the scenario files (issue #22).
    """
    from orchestrator.core.output import write_json_atomic
    from orchestrator.study.model import CONTROLLER

    table: Dict[str, Dict[str, Any]] = {}
    for c in cases:
        label = str(c.factors["controller"])
        spec = study.controllers.get(label)
        entry = table.setdefault(label, {
            "fmu": spec.fmu if spec else c.scenario.instances[CONTROLLER].fmu,
            "inherit": spec.inherit if spec else None,
            "carry": list(spec.carry) if spec else [],
            "parameters": dict(spec.parameters) if spec else {},
            "fmu_file": Path(c.fmus[CONTROLLER]).name if CONTROLLER in c.fmus else None,
            "fmu_sha256": c.fmu_digests.get(CONTROLLER),
            "by_scenario": {}})
        inst = c.scenario.instances.get(CONTROLLER)
        entry["by_scenario"].setdefault(str(c.factors["scenario"]),
                                        dict(inst.parameters) if inst else {})
    write_json_atomic(out / "controllers.json", {"study": study.name, "controllers": table})


def _remove_temporaries(folder: Path) -> None:
    """Remove the temporary files (``*.part``, ``*.tmp``) a case left in its folder (#18 S5)."""
    try:
        files = [f for f in folder.iterdir() if f.name.endswith((".part", ".tmp"))]
    except OSError:  # no such folder here (a Dask worker's machine)
        return
    for f in files:
        try:
            f.unlink()
        except OSError:
            pass


def _verdict_key(result: Dict[str, Any]) -> str:
    v = (result.get("verdict") or {}).get("verdict")
    return v or result.get("status") or "failed"


def run_study(study: Study, cases: List[Case], out: Path, fmu_dir: Path,
              backend: Optional[Backend] = None, keep_results: bool = False,
              progress: bool = True, report: bool = True,
              on_row: Optional[Callable[[Dict[str, Any]], None]] = None,
              traces: bool = True) -> StudyRun:
    """Run the checked ``cases`` of ``study`` into ``out`` (see the module notes).

    Parameters
    ----------
    study, cases
        From :func:`~orchestrator.study.spec.load_study` and
        :func:`~orchestrator.study.cases.prepare`.
    out : Path
        The study's folder (created).
    fmu_dir : Path
        Folder of the built FMUs.
    backend : Backend, optional
        Default: :class:`LocalBackend` with ``os.cpu_count()`` workers.
    keep_results : bool
        Keep each case's results folder in ``out/cases/<id>/``.
    progress : bool
        A progress bar over the cases (tqdm on a terminal, else a line per 10 %).
    report : bool
        Write report.md, report.html and the figures at the end.
    on_row : callable, optional
        Called with each new kpis.csv row.
    traces : bool
        Keep the trace of each representative case in ``out/traces/``
        (:mod:`orchestrator.study.traces`); a finished case without its trace runs again.

    Returns
    -------
    StudyRun
        What ran; :attr:`StudyRun.infrastructure` lists the cases that failed for
        infrastructure reasons (not results; the next run runs them again).

    Raises
    ------
    OutputLockedError
        Another writer holds ``out`` (issue #18 S4); nothing was written.
    StudyFolderError
        ``out`` holds another study's rows (issue #18 S4); nothing was written.
    OutputWriteError
        kpis.csv, study.json or the report could not be written (a full disk; issue #18 S5):
        names the file; the rows written before stay in kpis.csv.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with study_lock(out, study.name):
        check_study_folder(out, study)
        return _run_locked(study, cases, out, fmu_dir, backend, keep_results, progress, report,
                           on_row, traces)


def _run_locked(study: Study, cases: List[Case], out: Path, fmu_dir: Path,
                backend: Optional[Backend], keep_results: bool, progress: bool, report: bool,
                on_row: Optional[Callable[[Dict[str, Any]], None]],
                traces: bool = True) -> StudyRun:
    """:func:`run_study` once the folder's lock is held and the folder checked."""
    from orchestrator.core.signals import deferred_interrupts

    backend = backend or LocalBackend()
    if isinstance(backend, LocalBackend) and backend.log_file is None:
        backend.log_file = out / "workers.log"
    from orchestrator.study.traces import TRACES, missing_traces, representatives, write_trace

    by_id = {c.id: c for c in cases}
    kpis = KpiFile(out / "kpis.csv", columns(study.factor_columns()))
    kept = kpis.earlier({c.id: {**c.factors, **case_columns(c.scenario)} for c in cases})
    reps = representatives(cases) if traces else {}
    traced = set(reps.values())
    # a finished representative case without its trace runs again (its row is the same)
    retrace = missing_traces(out, traced & set(kept))
    # longest first (simulated steps): a long case started last would run alone at the end
    todo = sorted((c for c in cases if c.id not in kept or c.id in retrace),
                  key=lambda c: -c.scenario.n_steps)
    for cid in retrace:
        kept.pop(cid)
    run = StudyRun(out, len(cases), len(kept))
    for row in kept.values():
        key = row.get("verdict") or row.get("status") or "failed"
        run.counts[key] = run.counts.get(key, 0) + 1
    _write_study_json(study, cases, out, fmu_dir, reps)
    kpis.start(kept)
    bar = None
    if progress:  # a bar on a terminal, a line per 10 % in a log (issue #32)
        from orchestrator.core.recorder import progress_bar

        bar = progress_bar(len(cases), study.name, "case", initial=len(kept),
                           dynamic_ncols=True)

    def on_result(result: Dict[str, Any]) -> None:
        if result.get("status") == "interrupted":  # stopped by us: it runs again next time
            return
        case = by_id[result["id"]]
        trace = result.pop("trace", None)
        if trace:  # the representative case's run (issue #22), beside the rows
            write_trace(out / TRACES / f"{case.id}.csv", trace)
        row = result_row(case.id, {**case.factors, **case_columns(case.scenario)}, result)
        row["score"] = case_score(row)  # the rank: when the file is finished (all rows)
        kpis.add(row)  # OutputWriteError (a full disk): the study stops (#18 S5)
        run.ran += 1
        run.results.append(result)
        if result.get("status") == INFRASTRUCTURE:  # not a result: rerun next time (#18 S5)
            run.infrastructure.append(result)
            if keep_results:  # a killed worker's .part: the rerun writes the case anew
                _remove_temporaries(out / "cases" / case.id)
        key = _verdict_key(result)
        run.counts[key] = run.counts.get(key, 0) + 1
        if on_row is not None:
            on_row(row)
        if bar is not None:  # the counts first: a progress line shows them at the update
            bar.set_postfix_str(", ".join(f"{k} {n}" for k, n in sorted(run.counts.items())),
                                refresh=False)
            bar.update(1)

    payloads = [payload(c, out, fmu_dir, keep_results, trace=c.id in traced) for c in todo]
    write_error: Optional[OutputWriteError] = None
    try:
        with deferred_interrupts() as stop:
            def should_stop() -> bool:
                return bool(stop.signum)

            if payloads:
                if isinstance(backend, DaskBackend):
                    files = {c.fmu_digests[n]: p for c in todo for n, p in c.fmus.items()}
                    backend.run(payloads, on_result, should_stop, fmu_files=files)
                else:
                    backend.run(payloads, on_result, should_stop)
            if stop.signum:
                raise stop.interrupt()
    except KeyboardInterrupt:
        run.interrupted = True
    except OutputWriteError as exc:  # kpis.csv took no more rows: the cases in flight stopped
        write_error = exc
    finally:
        try:
            kpis.finish(derive=annotate)
        except OutputWriteError as exc:
            write_error = write_error or exc
        if bar is not None:
            bar.close()
    if write_error is not None:
        raise write_error
    if report:
        from orchestrator.study.report import write_report

        order = ([c.factors["controller"] for c in cases], [c.factors["scenario"] for c in cases])
        try:
            run.report = write_report(study, out, total=len(cases),
                                      order=tuple(list(dict.fromkeys(o)) for o in order))
        except OutputWriteError as exc:
            exc.kept = (f"every finished row is in {out / 'kpis.csv'}; rerun the same command "
                        "to write the report")
            raise
    return run
