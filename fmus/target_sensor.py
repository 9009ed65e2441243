"""FMU adapter of the target and the range/bearing sensor: ``TargetSensor``.

Thin; the math is in components.target and components.sensor (``SensorModel.sample``, the same
call as the direct loop's). The measured outputs have direct feed-through from the AUV pose
inputs (3)-(4), (7) at the current communication point (with a latency, the sample taken at
this point is shown later, but a re-set of the inputs still replaces it); the noise-free
outputs (``delta_true``, ...) are those of the current point.
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, sensor, target
from fmus.slave_base import ComponentSlave


class TargetSensor(ComponentSlave):
    """Target motion (49) and the range/bearing measurement (3)-(4), (7)."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("Target trajectory (law (49) and others) and the range/bearing sensor "
                   "(3)-(4), (7) of Cao et al. 2020 (IJARS, DOI 10.1177/1729881420919941)")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = sensor.PARAMETERS
    INPUTS = sensor.INPUTS
    OUTPUTS = sensor.OUTPUTS
    COMPONENT = sensor.NAME
    extra_check = staticmethod(target.check_params)
    # state schema: the target's trajectory, None until built
    _STATE_OPTIONAL = ComponentSlave._STATE_OPTIONAL | {"trajectory"}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.trajectory: Any = None  # set by build()

    def build(self, params: Any) -> Any:
        self.trajectory = target.Trajectory(params)
        return sensor.SensorModel(params)

    def _retune(self, name: str, value: Any) -> None:
        """A tunable parameter changed (a scenario event).

        A manoeuvre of the target goes on from where it is
        (:meth:`components.target.Trajectory.continued_from`).
        """
        old = self.trajectory
        super()._retune(name, value)
        if old is not None and self.trajectory is not old:
            self.trajectory.continued_from(old, self.time)

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        xi, eta, zeta, theta, psi = self.inputs() if inputs is None else inputs
        p_d, v_d = self.trajectory(self.time)
        true = sensor.measure_true((xi, eta, zeta), theta, psi, p_d, v_d)
        meas, fresh = self._model.sample(self.steps, self.time, self.t0, true)
        return (*meas, *p_d, *v_d, true[0], true[1], true[2], 1.0 if fresh else 0.0)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        """Nothing to integrate: the target is analytic and the sensor samples on read.

        The sensor's queue of delayed samples moves on at the next point's evaluation.
        """
