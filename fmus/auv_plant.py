"""FMU adapter of the WL-4 plant (1)-(2): ``AuvPlant`` (thin; the math is in components.plant).

Inputs tau_u, tau_q, tau_r (and disturbances tau_e*) are held over each communication step; the
outputs are the state at the current communication point (no direct feed-through).

With ``current_source = 1`` the current V_c_xi_in, V_c_eta_in, V_c_zeta_in is held over each
step as well (C9). The outputs at a point after the first step are made with the current of
the step that led there (the adapter keeps it: still no direct feed-through). At t0, before
the first step, the initial state follows the current inputs of that instant: the initial
velocities u_0, v_0, w_0 are over ground with the current the first step holds, nu_r(t0) =
nu_0 - R^T V_c(t0); only u_r, v_r, w_r then depend on the inputs (docs/current.md).
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, plant
from components.variables import check_finite
from fmus.slave_base import ComponentSlave

CURRENT_INPUTS = ("V_c_xi_in", "V_c_eta_in", "V_c_zeta_in")  # inputs[8:11] (C9)


class AuvPlant(ComponentSlave):
    """WL-4 AUV, 5-DOF kinematics (1) and dynamics (2) with an ocean current (C9)."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("WL-4 AUV 5-DOF model, kinematics (1) and dynamics (2) of Cao et al. 2020 "
                   "(IJARS, DOI 10.1177/1729881420919941), with a steady ocean current or one "
                   "from inputs (an OceanCurrent FMU)")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = plant.PARAMETERS
    INPUTS = plant.INPUTS
    OUTPUTS = plant.OUTPUTS
    COMPONENT = plant.NAME
    extra_check = staticmethod(plant.check_params)
    # state schema: the state vector of (1)-(2) and the current held over the last step, None
    # until built
    _STATE_OPTIONAL = ComponentSlave._STATE_OPTIONAL | {"x", "current"}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.x: Any = None  # set by build()
        self.current: Any = None  # V_c held over the last step (current_source = 1)

    def build(self, params: Any) -> Any:
        model = plant.PlantModel(params)
        self.x = model.initial_state()
        self.current = (float(params.V_c_xi), float(params.V_c_eta), float(params.V_c_zeta))
        return model

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        model = self._model
        if not model.current_inputs:
            return model.outputs(self.x)
        if self.steps:  # with the current held over the last step: no direct feed-through
            return model.outputs(self.x, self.current)
        # t0: the initial state with the current of the inputs, which the first step holds
        current = tuple(self._inputs[8:11] if inputs is None else inputs[8:11])
        check_finite(CURRENT_INPUTS, current, f"{self.COMPONENT} (instance {self.instance_name})")
        return model.outputs(model.initial_state(current), current)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        model = self._model
        if not model.current_inputs:
            self.x = model.step(t, self.x, h, inputs[0:3], inputs[3:8], check=False)
            return
        current = (float(inputs[8]), float(inputs[9]), float(inputs[10]))  # held (C9)
        x = self.x if self.steps else model.initial_state(current)
        self.x = model.step(t, x, h, inputs[0:3], inputs[3:8], check=False, current=current)
        self.current = current
