"""FMU adapter of the REMUS 100 control allocation: ``ControlAllocation`` (thin).

The math is in components.allocation.

Inputs: the controller's demands tau_u, tau_q, tau_r and the vehicle's u_r, v_r, w_r, U (the
Remus100Plant's outputs of those names); outputs: the commands delta_r_c, delta_s_c, n_c (the
plant's inputs of those names), the forces and moments they give at steady state (for a
controller's anti-windup) and the saturation flags, (A1)-(A9) of docs/allocation.md. No
state: every output depends directly on every input (declared feed-through); ``doStep``
checks the inputs it holds and moves the time.
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, allocation
from fmus.slave_base import ComponentSlave


class ControlAllocation(ComponentSlave):
    """REMUS 100 control allocation: the inverse of its fin (V10) and propeller (V11) models."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("Control allocation of the REMUS 100 AUV: surge force, pitch and yaw "
                   "moment demands to propeller speed and fin angles, the inverse of the "
                   "plant's fin and propeller models with their limits, and the forces it "
                   "expects to achieve; docs/allocation.md")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = allocation.PARAMETERS
    INPUTS = allocation.INPUTS
    OUTPUTS = allocation.OUTPUTS
    COMPONENT = allocation.NAME
    extra_check = staticmethod(allocation.check_params)

    def build(self, params: Any) -> Any:
        return allocation.ControlAllocation(params)

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        # the inputs are checked by inputs() (do_step passes inputs() too)
        return self._model.evaluate(self.inputs() if inputs is None else inputs, check=False)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        """No state: nothing moves but the time (the base class's).

        The inputs held over the step are checked as the outputs check them (finite, U >= 0),
        so that a step with an input out of its domain fails as it does in the other FMUs.
        """
        self._model.evaluate(inputs, check=False)
