"""FMU adapter of the target estimator: ``TargetEstimator``.

Thin; the math is in components.estimator (an extended Kalman filter of the target's relative
position and velocity from range and bearings and the vehicle's own motion). Placed between
the sensor and any controller: its first six outputs are the controller's measurement inputs
(delta, alpha, beta, chi1..chi3, the same names and units). Direct feed-through: the outputs
at a communication point use the measurement and the pose set at that point; ``doStep``
predicts the filter to the next point with the vehicle's own motion (E12). The parameter
``input_timing`` (T1) says to which instant the inputs set before ``doStep(t, h)`` belong: 0
(FMI's reading, a Jacobi master) to t, so the step evaluates them at t, then predicts; 1 (a
Gauss-Seidel master that has stepped the sensor and the plant already) to t + h, so the step
commits the evaluation read at t, predicts it to t + h with the trapezoid of both instants'
velocities, and their measurement is applied at t + h, where the master reads the outputs.
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, estimator
from fmus.slave_base import ComponentSlave


class TargetEstimator(ComponentSlave):
    """EKF of the target's relative position and velocity from range and bearings."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("Target estimator for the ANTSMC controller of Cao et al. 2020 (IJARS, DOI "
                   "10.1177/1729881420919941): an extended Kalman filter on a nearly-constant-"
                   "velocity target model (Bar-Shalom, Li, Kirubarajan 2001) from range and "
                   "bearings, with latency compensation and gating; outputs the controller's "
                   "inputs (3)-(4), (7); docs/estimator.md")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = estimator.PARAMETERS
    INPUTS = estimator.INPUTS
    OUTPUTS = estimator.OUTPUTS
    COMPONENT = estimator.NAME
    extra_check = staticmethod(estimator.check_params)

    def build(self, params: Any) -> Any:
        return estimator.TargetEstimator(params)

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        # the inputs are checked by inputs() (do_step passes inputs() too)
        return self._model.evaluate(self.inputs() if inputs is None else inputs, check=False)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        if self._model.timing_next:  # (T1): the inputs are those of t + h
            self._model.advance(h, inputs, check=False)
            return
        self._outputs(inputs)  # the evaluation at the current inputs is what is predicted
        self._model.advance(h)
