"""Studies: many cases of the scenarios (controllers x scenarios x grids x Monte Carlo x seeds).

``auv-cosim study STUDY.toml --out DIR`` (docs/studies.md). One role per module:

* :mod:`~orchestrator.study.spec`: the study file and its checks (:func:`load_study`), into
  a :class:`~orchestrator.study.model.Study` (:mod:`~orchestrator.study.model`); lines of
  keys for the messages: :mod:`~orchestrator.study.locate`;
* :mod:`~orchestrator.study.cases`: the cases, counted from the study's axes and refused
  above a limit before any is built (:func:`count_cases`, :data:`MAX_CASES`; issue #18 S7),
  each checked against its scenario and FMUs before anything runs, named by a digest
  (:func:`prepare`);
* :mod:`~orchestrator.study.worker`: one case in a worker process (:func:`run_case`);
* :mod:`~orchestrator.study.execute`: the back-ends, local processes and Dask;
* :mod:`~orchestrator.study.run`: the folder's lock and the check that it holds no other
  study's rows (issue #18 S4), skipping finished cases, kpis.csv, the report
  (:func:`run_study`);
* :mod:`~orchestrator.study.columns`: the columns of kpis.csv;
* :mod:`~orchestrator.study.score`: the declared score of a case (the benchmark's by default);
* :mod:`~orchestrator.study.analysis`: rankings, paired differences, bootstrap intervals, the
  headline;
* :mod:`~orchestrator.study.traces`: the representative case of each scenario x controller
  and its kept trace;
* :mod:`~orchestrator.study.report`: report.md and report.html (:mod:`~orchestrator.study.doc`)
  and the figures (:mod:`~orchestrator.study.figures`);
* :mod:`~orchestrator.study.tune`: ``auv-cosim tune``, a controller's parameters tuned on a
  study's cases (Optuna, resumable).
"""

from orchestrator.study.cases import MAX_CASES, Case, StudySizeError, count_cases, prepare
from orchestrator.study.execute import DaskBackend, LocalBackend, SchedulerError
from orchestrator.study.model import Study
from orchestrator.study.run import StudyFolderError, StudyRun, run_study, study_lock
from orchestrator.study.spec import StudyError, load_study

__all__ = ["MAX_CASES", "Case", "DaskBackend", "LocalBackend", "SchedulerError", "Study",
           "StudyError", "StudyFolderError", "StudyRun", "StudySizeError", "count_cases",
           "load_study", "prepare", "run_study", "study_lock"]
