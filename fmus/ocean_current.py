"""FMU adapter of the ocean current: ``OceanCurrent`` (thin; the math is in components.current).

Input: the vehicle's position in {I}; outputs: the current velocity in {I} at that position
(C1)-(C8), with the speed and the two angles for plotting. Direct feed-through from the
position (the depth profile; declared for every output). ``doStep`` moves the Gauss-Markov
process (C4)-(C5) to the next communication point with the noise of the point it leaves, so
the sequence depends on the seed and the point's index only (docs/current.md).
"""

from __future__ import annotations

# first: in the FMU this imports the bundle's package, whose guards (Ctrl-C, exit) must be in
# place before anything else runs (fmus/python_host.py)
from fmus.python_host import GUARDED  # noqa: F401  # isort: skip

from typing import Any, Optional, Sequence, Tuple

from pythonfmu.default_experiment import DefaultExperiment

from components import __version__, current
from fmus.slave_base import ComponentSlave


class OceanCurrent(ComponentSlave):
    """Ocean current at the vehicle's position: constant, Gauss-Markov, tidal, depth profile."""

    author = "ANTSMC-AUV reference implementation"
    version = __version__
    license = "MIT"
    description = ("Ocean current in {I} at the vehicle's position for the WL-4 plant of Cao et "
                   "al. 2020 (IJARS, DOI 10.1177/1729881420919941): constant, first-order "
                   "Gauss-Markov speed and direction (Fossen 2021, Sec. 10.3), tidal or a "
                   "depth profile; docs/current.md")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)
    PARAMETERS = current.PARAMETERS
    INPUTS = current.INPUTS
    OUTPUTS = current.OUTPUTS
    COMPONENT = current.NAME
    extra_check = staticmethod(current.check_params)

    def build(self, params: Any) -> Any:
        return current.OceanCurrent(params)

    def evaluate(self, inputs: Optional[Sequence[float]] = None) -> Tuple[Any, ...]:
        # the position is checked by inputs() (do_step passes inputs() too)
        position = self.inputs() if inputs is None else inputs
        return self._model.evaluate(self.time, position, check=False)

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        self._model.advance(h)
