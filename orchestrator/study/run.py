"""Running a study: skip the finished cases, run the others, write kpis.csv and the report.

``DIR`` (the ``--out`` folder) receives

* ``kpis.csv``: one row per case (:mod:`orchestrator.study.columns`), each appended and
  flushed as its case finishes, rewritten sorted by case id at the end;
* ``study.json``: the study file, its cases (id and factor values), the FMUs and their
  digests, the tool versions;
* ``report.md`` and ``figures/`` (:mod:`orchestrator.study.report`);
* ``workers.log``: the log messages of the local worker processes (the FMUs' errors);
* ``cases/<id>/`` with each case's ``results.csv`` and ``summary.json`` with
  ``--keep-results`` (otherwise a case's results folder is deleted once its row is taken).

Resuming: rerunning the same study into the same ``DIR`` skips every case whose id already
has a finished row (status ``completed`` or ``failed``); interrupted cases run again. The cases
to run are started longest first (by their number of steps; expansion order among equals), so
that a long case does not run alone at the end.

Interrupts: in the main thread, SIGINT and SIGTERM are recorded
(:func:`orchestrator.signals.deferred_interrupts`) and acted on between two results: the
cases in flight are stopped, the finished rows stay in kpis.csv (sorted), the report covers
them, and :attr:`StudyRun.interrupted` is set. A second signal exits at once
(kpis.csv holds every finished row even then).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

from orchestrator.study.cases import Case
from orchestrator.study.columns import KpiFile, columns, result_row
from orchestrator.study.execute import Backend, DaskBackend, LocalBackend
from orchestrator.study.model import Study

__all__ = ["StudyRun", "payload", "run_study"]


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


def payload(case: Case, out: Path, fmu_dir: Path, keep: bool) -> Dict[str, Any]:
    """The plain data a worker needs to run ``case`` (:func:`worker.run_case`)."""
    data = copy.deepcopy(case.data)
    for name, path in case.fmus.items():
        data["instances"][name]["fmu"] = str(Path(path).resolve())
    return {"id": case.id, "label": case.label, "path": str(case.scenario.path),
            "text": case.scenario.text, "data": data, "fmu_dir": str(fmu_dir),
            "out": str((out / "cases" / case.id).resolve()) if keep else None,
            "fmus": {n: {"name": Path(p).name, "sha": case.fmu_digests[n]}
                     for n, p in case.fmus.items()}}


def _write_study_json(study: Study, cases: List[Case], out: Path, fmu_dir: Path) -> None:
    from orchestrator.recorder import write_json_atomic
    from orchestrator.run import versions

    fmus: Dict[str, str] = {}
    for c in cases:
        for name, path in c.fmus.items():
            fmus[str(path)] = c.fmu_digests[name]
    write_json_atomic(out / "study.json", {
        "name": study.name, "file": str(study.path) if study.path else None,
        "description": study.description, "text": study.text,
        "factor_columns": study.factor_columns(),
        "cases": [{"case": c.id, "factors": c.factors, "scenario_file": str(c.scenario.path)}
                  for c in sorted(cases, key=lambda c: c.id)],
        "fmus": fmus, "versions": versions(fmu_dir)})


def _verdict_key(result: Dict[str, Any]) -> str:
    v = (result.get("verdict") or {}).get("verdict")
    return v or result.get("status") or "failed"


def run_study(study: Study, cases: List[Case], out: Path, fmu_dir: Path,
              backend: Optional[Backend] = None, keep_results: bool = False,
              progress: bool = True, report: bool = True,
              on_row: Optional[Callable[[Dict[str, Any]], None]] = None) -> StudyRun:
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
        A progress bar over the cases (tqdm).
    report : bool
        Write report.md and the figures at the end.
    on_row : callable, optional
        Called with each new kpis.csv row.
    """
    from orchestrator.signals import deferred_interrupts

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    backend = backend or LocalBackend()
    if isinstance(backend, LocalBackend) and backend.log_file is None:
        backend.log_file = out / "workers.log"
    by_id = {c.id: c for c in cases}
    kpis = KpiFile(out / "kpis.csv", columns(study.factor_columns()))
    kept = kpis.earlier({c.id: c.factors for c in cases})
    # longest first (simulated steps): a long case started last would run alone at the end
    todo = sorted((c for c in cases if c.id not in kept), key=lambda c: -c.scenario.n_steps)
    run = StudyRun(out, len(cases), len(kept))
    for row in kept.values():
        key = row.get("verdict") or row.get("status") or "failed"
        run.counts[key] = run.counts.get(key, 0) + 1
    _write_study_json(study, cases, out, fmu_dir)
    kpis.start(kept)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cases), initial=len(kept), desc=study.name, unit="case",
                   dynamic_ncols=True)

    def on_result(result: Dict[str, Any]) -> None:
        if result.get("status") == "interrupted":  # stopped by us: it runs again next time
            return
        case = by_id[result["id"]]
        row = result_row(case.id, case.factors, result)
        kpis.add(row)
        run.ran += 1
        run.results.append(result)
        key = _verdict_key(result)
        run.counts[key] = run.counts.get(key, 0) + 1
        if on_row is not None:
            on_row(row)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(", ".join(f"{k} {n}" for k, n in sorted(run.counts.items())),
                                refresh=False)

    payloads = [payload(c, out, fmu_dir, keep_results) for c in todo]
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
    finally:
        kpis.finish()
        if bar is not None:
            bar.close()
    if report:
        from orchestrator.study.report import write_report

        order = ([c.factors["controller"] for c in cases], [c.factors["scenario"] for c in cases])
        run.report = write_report(study, out, total=len(cases),
                                  order=tuple(list(dict.fromkeys(o)) for o in order))
    return run
