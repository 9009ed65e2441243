"""PID velocity loops behind the LOS guidance: the ``PidController`` baseline.

What a practitioner tries first: the outer loop of the ANTSMC controller (virtual laws (10),
(12), (14), command envelope (R1), rate-limited command filters (R2); shared code in
:mod:`.baselines`) and, in each of the u, q, r channels, a PID controller on the velocity error
e_i = i - i_cf (21), in the standard (ISA) form with the nominal inertia as the scale
(``docs/baselines.md``):

* (B1) tau_i_demand = -M_i Kp_i (e_i + (1/Ti_i) int(e_i) + Td_i d_i)   (Ti_i = 0: no integral);
  Kp_i is the bandwidth of the loop M_i i_dot = tau_i (1/s), Ti_i the integral time, Td_i the
  derivative time (Astrom and Hagglund, *Advanced PID Control*, ISA 2006, Sec. 3.2); no model
  term, no feedforward;
* (B2) d_i = (e_i - e_f,i) / T_f,i, the derivative of the error through a first-order filter
  T_f,i e_f,i_dot + e_f,i = e_i, T_f,i = Td_i / N_d, e_f(t0) = e(t0) (no kick at the start),
  integrated exactly for a held e_i (Astrom and Hagglund, Sec. 3.3). On the error, not the
  measurement: the set-point i_cf is already filtered and rate-limited by (R2), so there is no
  set-point kick to avoid;
* (R3) tau_i = sat(tau_i_demand, tau_i_max);
* (B3) anti-windup by conditional integration: int(e_i) is held while tau_i saturates and e_i
  would push the demand further out (the rule (R4) of the robust mode).

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Mapping, Optional, Sequence, Tuple

from . import baselines as bl
from .variables import Variable, make_params, real

NAME = "pid"
_P = "parameter"
# Defaults: the result of benchmarks/tune_baselines.py (benchmarks/results/baselines-tuning.md)
_DEFAULTS = {"u": (5.0, 0.5, 0.2), "q": (5.0, 0.5, 0.1), "r": (5.0, 0.5, 0.1)}  # Kp, Ti, Td


def _channel_parameters(i: str) -> Tuple[Variable, ...]:
    kp, ti, td = _DEFAULTS[i]
    return (
        real(f"Kp_{i}", _P, kp, "1/s", f"proportional gain of the {i} loop, per unit of M_{i} "
             "(its bandwidth)", "(B1), tuned", low=0.0),
        real(f"Ti_{i}", _P, ti, "s", f"integral time of the {i} loop (0: no integral action)",
             "(B1), tuned", low=0.0),
        real(f"Td_{i}", _P, td, "s", f"derivative time of the {i} loop (0: no derivative "
             "action)", "(B1), tuned", low=0.0),
    )


PARAMETERS = bl.PARAMETERS + sum((_channel_parameters(i) for i in bl.CHANNELS), ()) + (
    real("N_d", _P, 10.0, "1", "derivative filter ratio: T_f = Td / N_d", "(B2)", low=0.0,
         low_open=True),
)
INPUTS = bl.INPUTS

_O = "output"


def _channel_outputs(i: str) -> Tuple[Variable, ...]:
    return bl.channel_outputs(i) + (
        real(f"{i}_e_dot", _O, 0.0, bl.UNIT_ACC[i], f"filtered derivative of {i}_e", "(B2)"),
    )


OUTPUTS = (bl.tau_outputs("PID law", "(B1)") + sum((_channel_outputs(i) for i in bl.CHANNELS),
                                                   ()) + bl.demand_outputs("(B1)")
           + bl.FLAG_OUTPUTS)
INPUT_NAMES = bl.INPUT_NAMES
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)


def check_params(p: Any) -> None:
    """Cross-parameter checks (those of the shared outer loop)."""
    bl.check_params(p, NAME)


def make_pid_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated PID parameters (defaults: the tuned gains); see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


def pid_demand(e: float, integral: float, e_dot: float, M: float, Kp: float, Ti: float,
               Td: float) -> float:
    """tau_demand of (B1).

    Parameters
    ----------
    e : float
        Velocity error e_i = i - i_cf (21).
    integral : float
        int(e_i) [m or rad].
    e_dot : float
        Filtered derivative d_i of the error (B2).
    M : float
        Nominal inertia M_i.
    Kp, Ti, Td : float
        Gain [1/s], integral time [s] (0: none), derivative time [s].
    """
    i_term = integral / Ti if Ti > 0.0 else 0.0
    return -M * Kp * (e + i_term + Td * e_dot)                     # (B1)


def derivative(e: float, e_f: float, Td: float, N_d: float) -> float:
    """Filtered derivative d = (e - e_f) / T_f, T_f = Td / N_d (B2); 0 without Td."""
    if Td <= 0.0:
        return 0.0
    return (e - e_f) * N_d / Td


def derivative_filter_step(e_f: float, e: float, h: float, Td: float, N_d: float) -> float:
    """e_f after h with e held, exact: e_f + (1 - exp(-h/T_f)) (e - e_f) (B2)."""
    if Td <= 0.0:
        return e
    return e_f + (1.0 - math.exp(-h * N_d / Td)) * (e - e_f)


class PidController(bl.Baseline):
    """The PID baseline as a sampled-data system (pure, no FMI).

    Parameters
    ----------
    params : mapping or namespace, optional
        Overrides of :data:`PARAMETERS` or a validated namespace.
    explicit : sequence of str, optional
        The parameters the user set, kept against (R10), (R11) (default: the keys of a
        mapping ``params``).

    Notes
    -----
    Use as :class:`components.controller.AntsmcController`: ``evaluate(inputs)`` at each
    sample instant (the state does not change), then ``advance(h)``.
    """

    NAME = NAME
    OUTPUT_NAMES = OUTPUT_NAMES
    EXTRA_STATES = ("{i}_e_dot",)

    def __init__(self, params: Any = None, explicit: Optional[Sequence[str]] = None) -> None:
        if params is None or isinstance(params, Mapping):
            if explicit is None:
                explicit = tuple(params or ())
            params = make_pid_params(params)
        self.N_d = params.N_d
        super().__init__(params, explicit or ())

    def gains(self, p: Any, i: str) -> Tuple[float, ...]:
        """(Kp_i, Ti_i, Td_i)."""
        return getattr(p, f"Kp_{i}"), getattr(p, f"Ti_{i}"), getattr(p, f"Td_{i}")

    def law(self, ch: bl.Channel, e: float, cf_dot: float) -> Tuple[float, Tuple[float, ...]]:
        """(B1) with the derivative of (B2); extra output: the derivative."""
        kp, ti, td = ch.gains
        e_dot = derivative(e, ch.e_f, td, self.N_d)                          # (B2)
        demand = pid_demand(e, ch.integral, e_dot, ch.M, kp, ti, td)         # (B1)
        return demand, (e_dot,)

    def start_law(self, ch: bl.Channel, e: float) -> None:
        """e_f(t0) = e(t0): no derivative kick at the start."""
        ch.e_f = e                                                           # (B2), e_f(t0)

    def advance_law(self, ch: bl.Channel, e: float, h: float) -> None:
        """The derivative filter of (B2) over h, exact for a held e."""
        ch.e_f = derivative_filter_step(ch.e_f, e, h, ch.gains[2], self.N_d)  # (B2), exact
