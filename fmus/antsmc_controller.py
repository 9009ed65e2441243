"""FMU adapter of the ANTSMC controller: ``AntsmcController``.

Thin; the math is in components.controller. A sampled-data controller: the outputs at a
communication point are computed from the inputs set at that point (direct feed-through), and
``doStep`` moves the filters, integrals and adaptive states to the next point with the inputs
held.
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, controller
from fmus.slave_base import ComponentSlave


class AntsmcController(ComponentSlave):
    """Adaptive nonsingular terminal sliding-mode controller with RBF network (10)-(47)."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("Target-tracking ANTSMC controller of Cao et al. 2020 (IJARS, DOI "
                   "10.1177/1729881420919941): LOS virtual laws (10), (12), (14), DSC filters "
                   "(18)-(20), NTSM surfaces (24), control law (41), adaptive laws (36), RBF "
                   "network (38)-(40), (47); equations as corrected in docs/equations.md")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = controller.PARAMETERS
    INPUTS = controller.INPUTS
    OUTPUTS = controller.OUTPUTS
    CALCULATED = controller.USED  # what it uses of the derivable parameters (issue #30)
    COMPONENT = controller.NAME
    extra_check = staticmethod(controller.check_params)

    def build(self, params: Any) -> Any:
        # the parameters the host set keep their values against (R10), (R11)
        model = controller.AntsmcController(params, explicit=self._explicit)
        if model.derived:
            self.log(f"{self.COMPONENT} (instance {self.instance_name}): from the declared "
                     "vehicle (R10), (R11): " + ", ".join(
                         f"{k} = {v:.6g}" for k, v in model.derived.items()))
        return model

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        # the inputs are checked by inputs() (do_step passes inputs() too)
        return self._model.evaluate(self.inputs() if inputs is None else inputs, check=False)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        self._outputs(inputs)  # the evaluation at the current inputs drives the update
        self._model.advance(h)
