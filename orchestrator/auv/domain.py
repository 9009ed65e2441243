"""The AUV domain declared to the core: its scenario tables and its FMUs.

:func:`register` adds the ``[verdict]`` table (:func:`orchestrator.auv.verdict.parse_verdict`),
the ``[roles]`` table (:func:`orchestrator.auv.roles.parse_roles`), the completion that sets
the estimator's input timing from the scheme (:mod:`orchestrator.auv.timing`) and the
catalog of this project's FMUs (:mod:`orchestrator.auv.catalog`) to the core. It is the entry point
``auv`` of the group ``auv_cosim.domains`` (pyproject.toml), which the core loads the first
time it reads a scenario (:mod:`orchestrator.core.domains`): every front end (CLI, Python
API, study workers, tests) sees the same scenario language, while the core's modules
import nothing of the domain.
"""

from __future__ import annotations

from orchestrator.auv import catalog
from orchestrator.auv.roles import parse_roles
from orchestrator.auv.timing import complete_input_timing
from orchestrator.auv.verdict import VerdictCriteria, parse_verdict
from orchestrator.core.scenario import register_completion, register_table

__all__ = ["register"]


def register() -> None:
    """Declare the domain's tables and FMUs to the core (idempotent)."""
    register_table("verdict", parse_verdict, "thresholds of the verdict (docs/verdicts.md)",
                   VerdictCriteria)
    register_table("roles", parse_roles, "which instance plays plant, target, estimator, "
                   "controller (orchestrator/auv/roles.py)", dict)
    register_completion(complete_input_timing)  # the estimator's (T1) from the scheme
    catalog.register()
