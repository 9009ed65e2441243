"""The estimator's input timing from the master's scheme (components/estimator.py, (T1)).

FMI 2.0 reads the inputs set before ``fmi2DoStep(t, h)`` as the values at t, and so does a
Jacobi master (all inputs from the outputs at t, then every instance steps). This project's
Gauss-Seidel master steps the instances in order, each one's inputs set from the newest
outputs just before its step: the target estimator, stepped after the plant and the sensor,
is handed their values at t + h for its step from t. The estimator's parameter
``input_timing`` says which reading holds (0: t, 1: t + h); this module sets it, for the
instance that plays the ``estimator`` role (orchestrator/auv/roles.py), when the scenario
does not:

* ``scheme = "gs"``, the estimator stepped at every macro step (``rate = 1``) and every
  instance that drives one of its inputs stepped before it (the default order always does:
  the estimator has direct feed-through, so its sources come first): ``input_timing = 1``;
* otherwise nothing is set (the FMU's default 0, FMI's reading: a Jacobi scheme, an explicit
  ``order`` that steps a source after the estimator, or a decimated estimator, whose inputs
  belong to t + h while its step ends at t + rate h; a mixed order is logged).

Only an instance of this project's ``TargetEstimator`` is completed: another FMU in the role
may not have the parameter. The value set is a scenario parameter like any other (in
``summary.json``'s scenario), so a run can be repeated with either reading by ``--set
estimator.input_timing=0``.
"""

from __future__ import annotations

import logging

from orchestrator.auv.roles import KINDS, identifier, resolve_roles
from orchestrator.core.scenario import Scenario

__all__ = ["PARAMETER", "complete_input_timing"]

PARAMETER = "input_timing"
log = logging.getLogger("auv_cosim.auv.timing")


def complete_input_timing(scenario: Scenario) -> None:
    """Set the estimator's ``input_timing`` from the scheme (rules in the module notes).

    Parameters
    ----------
    scenario : Scenario
        A parsed scenario; its estimator instance's parameters may gain ``input_timing``.
    """
    name = resolve_roles(scenario).estimator
    if name is None:
        return
    spec = scenario.instances[name]
    if PARAMETER in spec.parameters or identifier(spec.fmu) not in KINDS["estimator"]:
        return
    if scenario.scheme != "gs" or spec.rate != 1:
        return
    sources = {c.src for c in scenario.connections if c.dst == name and c.src != name}
    if scenario.order is not None:
        at = scenario.order.index(name)
        before = {s for s in sources if scenario.order.index(s) < at}
        if before != sources:
            if before:
                log.warning("%s: the estimator %r is stepped after %s but before %s: its "
                            "inputs belong to different instants; input_timing left at 0",
                            scenario.where("order"), name, ", ".join(sorted(before)),
                            ", ".join(sorted(sources - before)))
            return
    spec.parameters[PARAMETER] = 1
    log.debug("%s: %s.%s = 1 (Gauss-Seidel: its inputs are those of t + h)", scenario.name,
              name, PARAMETER)
