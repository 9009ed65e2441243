"""FMU adapter of the WL-4 plant (1)-(2): ``AuvPlant`` (thin; the math is in components.plant).

Inputs tau_u, tau_q, tau_r (and disturbances tau_e*) are held over each communication step; the
outputs are the state at the current communication point (no direct feed-through).
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, plant
from fmus.slave_base import ComponentSlave


class AuvPlant(ComponentSlave):
    """WL-4 AUV, 5-DOF kinematics (1) and dynamics (2) with a steady ocean current."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("WL-4 AUV 5-DOF model, kinematics (1) and dynamics (2) of Cao et al. 2020 "
                   "(IJARS, DOI 10.1177/1729881420919941), with a steady ocean current")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = plant.PARAMETERS
    INPUTS = plant.INPUTS
    OUTPUTS = plant.OUTPUTS
    COMPONENT = plant.NAME
    extra_check = staticmethod(plant.check_params)
    # state schema: the state vector of (1)-(2), None until built
    _STATE_OPTIONAL = ComponentSlave._STATE_OPTIONAL | {"x"}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.x: Any = None  # set by build()

    def build(self, params: Any) -> Any:
        model = plant.PlantModel(params)
        self.x = model.initial_state()
        return model

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        return self._model.outputs(self.x)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        self.x = self._model.step(t, self.x, h, inputs[0:3], inputs[3:8], check=False)
