"""Studies: many cases of the scenarios (controllers x scenarios x grids x Monte Carlo x seeds).

``auv-cosim study STUDY.toml --out DIR`` (docs/studies.md). One role per module:

* :mod:`~orchestrator.study.spec`: the study file and its checks (:func:`load_study`), into
  a :class:`~orchestrator.study.model.Study` (:mod:`~orchestrator.study.model`); lines of
  keys for the messages: :mod:`~orchestrator.study.locate`;
* :mod:`~orchestrator.study.cases`: the cases, each checked against its scenario and FMUs
  before anything runs, named by a digest (:func:`prepare`);
* :mod:`~orchestrator.study.worker`: one case in a worker process (:func:`run_case`);
* :mod:`~orchestrator.study.execute`: the back-ends, local processes and Dask;
* :mod:`~orchestrator.study.run`: skipping finished cases, kpis.csv, the report
  (:func:`run_study`);
* :mod:`~orchestrator.study.columns`: the columns of kpis.csv;
* :mod:`~orchestrator.study.report`: report.md and the figures.
"""

from orchestrator.study.cases import Case, prepare
from orchestrator.study.execute import DaskBackend, LocalBackend, SchedulerError
from orchestrator.study.model import Study
from orchestrator.study.run import StudyRun, run_study
from orchestrator.study.spec import StudyError, load_study

__all__ = ["Case", "DaskBackend", "LocalBackend", "SchedulerError", "Study", "StudyError",
           "StudyRun", "load_study", "prepare", "run_study"]
