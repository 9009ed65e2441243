"""A controller of one's own: a proportional law on the line-of-sight errors (pythonfmu).

The smallest controller that plays the ``controller`` role of this project's scenarios
(docs/byo-controller.md, the contract): it has the twelve inputs a scenario connects
(``delta``, ``alpha``, ``beta``, ``chi1``..``chi3``, ``u``, ``v``, ``w``, ``q``, ``r``,
``theta``), the three outputs the plant takes (``tau_u``, ``tau_q``, ``tau_r``) and the
stand-off range ``delta_0`` as a parameter. Standard library only: nothing of this project
is inside the FMU.

The law, with e_delta = delta - delta_0::

    u_c = chi1 + k_delta e_delta          surge speed: the target's, plus the range error
    q_c = k_beta beta                     pitch rate: towards the target's elevation
    r_c = k_alpha alpha                   yaw rate: towards the target's bearing
    tau_u = k_u (u_c - u),  tau_q = k_q (q_c - q),  tau_r = k_r (r_c - r)

each command clipped to +-tau_*_max when that limit is > 0. The outputs are computed from the
inputs when they are read (direct feed-through, like this project's controllers); the law
has no state, so ``do_step`` has nothing to integrate.

Build it with ``python examples/my_controller/build.py`` (which also declares the units:
pythonfmu has no unit argument).
"""

from __future__ import annotations

import math
from typing import Tuple

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment

INPUTS = ("delta", "alpha", "beta", "chi1", "chi2", "chi3", "u", "v", "w", "q", "r", "theta")
PARAMETERS = {  # name: (default, description)
    "delta_0": (4.0, "stand-off range to hold [m]"),
    "k_delta": (0.5, "range gain of the surge command [1/s]"),
    "k_alpha": (1.0, "bearing gain of the yaw-rate command [1/s]"),
    "k_beta": (1.0, "elevation gain of the pitch-rate command [1/s]"),
    "k_u": (200.0, "surge gain [N s/m]"),
    "k_q": (100.0, "pitch gain [N m s/rad]"),
    "k_r": (100.0, "yaw gain [N m s/rad]"),
    "tau_u_max": (0.0, "thrust limit [N] (0: none)"),
    "tau_q_max": (0.0, "pitch moment limit [N m] (0: none)"),
    "tau_r_max": (0.0, "yaw moment limit [N m] (0: none)"),
}
OUTPUTS = ("tau_u", "tau_q", "tau_r")


def _clip(x: float, limit: float) -> float:
    """``x`` clipped to +-``limit``; a limit <= 0 is no limit."""
    return max(-limit, min(limit, x)) if limit > 0.0 else x


class MyController(Fmi2Slave):
    """Proportional line-of-sight controller (the module notes give the law)."""

    author = "a user of the AUV co-simulation toolkit"
    description = "Proportional LOS controller: an example of bringing a controller of one's own"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name, (default, text) in PARAMETERS.items():
            setattr(self, name, default)
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable, description=text))
        for i, name in enumerate(OUTPUTS):
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=lambda i=i: self.law()[i]))

    def law(self) -> Tuple[float, float, float]:
        """``(tau_u, tau_q, tau_r)`` from the inputs and parameters set now."""
        u_c = self.chi1 + self.k_delta * (self.delta - self.delta_0)
        q_c = self.k_beta * self.beta
        r_c = self.k_alpha * self.alpha
        out = (_clip(self.k_u * (u_c - self.u), self.tau_u_max),
               _clip(self.k_q * (q_c - self.q), self.tau_q_max),
               _clip(self.k_r * (r_c - self.r), self.tau_r_max))
        if not all(math.isfinite(x) for x in out):
            raise ValueError(f"MyController: non-finite command {out}")
        return out

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Move from ``current_time`` by ``step_size``: nothing to integrate."""
        return True  # no state: the outputs follow the inputs
