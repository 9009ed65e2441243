"""FMU adapter of the PID baseline: ``PidController``.

Thin; the math is in components.pid (and components.baselines, components.guidance,
components.robust). The interface of ``AntsmcController``: the same inputs and the same
tau_u, tau_q, tau_r outputs, so a scenario swaps the two by the ``fmu`` key (and the
controller's parameter table). Sampled-data semantics as there: the outputs at a communication
point come from the inputs set at that point (direct feed-through), and ``doStep`` moves the
filters and integrals to the next point with the inputs held.
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, pid
from components import baselines as bl
from fmus.slave_base import ComponentSlave


class PidController(ComponentSlave):
    """Baseline: LOS virtual laws (10)-(14) with the robust envelope and PID velocity loops."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("Baseline for the ANTSMC controller of Cao et al. 2020 (IJARS, DOI "
                   "10.1177/1729881420919941): LOS virtual laws (10), (12), (14), command "
                   "envelope and rate-limited filters (R1), (R2), PID velocity loops (B1), (B2) "
                   "with actuator limits (R3) and anti-windup (B3); docs/baselines.md")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = pid.PARAMETERS
    INPUTS = pid.INPUTS
    OUTPUTS = pid.OUTPUTS
    CALCULATED = bl.USED  # what it uses of the derivable parameters (issue #30)
    COMPONENT = pid.NAME
    extra_check = staticmethod(pid.check_params)

    def build(self, params: Any) -> Any:
        return pid.PidController(params, explicit=self._explicit)  # explicit: kept (R10), (R11)

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        return self._model.evaluate(self.inputs() if inputs is None else inputs)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        self._outputs(inputs)  # the evaluation at the current inputs drives the update
        self._model.advance(h)
