"""Conventional sliding-mode velocity loops behind the LOS guidance: the ``SmcController``.

The textbook comparison in this literature: the outer loop of the ANTSMC controller (virtual
laws (10), (12), (14), command envelope (R1), rate-limited command filters (R2); shared code
in :mod:`.baselines`) and, in each of the u, q, r channels, the sliding-mode controller of
Slotine and Li (*Applied Nonlinear Control*, Prentice Hall 1991, Sec. 7.1-7.2) for the
first-order system M_i i_dot = tau_i - f_i with the nominal inertia M_i known and f_i unknown
(as for the ANTSMC: ``docs/equations.md``, (41)); see ``docs/baselines.md``:

* (B4) S_i = e_i + c_i int(e_i), e_i = i - i_cf (21): the linear surface with integral action
  (Slotine and Li, Sec. 7.1.1, s = (d/dt + lambda)^n int(e) with n = 1); c_i = 0 gives S_i = e_i;
* (B5) tau_i_demand = M_i (i_cf_dot - c_i e_i) - K_i sat(S_i / phi_i): the equivalent control
  of the nominal model (f_hat_i = 0) and a switching term whose sign is replaced by its
  boundary-layer approximation sat(S / phi) (Slotine and Li, Sec. 7.2). Outside the layer
  S_i S_i_dot <= -(K_i - |f_i|) |S_i| / M_i: the layer |S_i| <= phi_i is reached if K_i > |f_i|;
* (R3) tau_i = sat(tau_i_demand, tau_i_max);
* (B3) anti-windup by conditional integration of int(e_i) (the rule (R4) of the robust mode).

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, Mapping, Optional, Sequence, Tuple

from . import baselines as bl
from .robust import clip
from .variables import Variable, make_params, real

NAME = "smc"
_P = "parameter"
# Defaults: the result of benchmarks/tune_baselines.py (benchmarks/results/baselines-tuning.md)
# (c, K, phi); K = a M phi with a = 3 1/s, the gain per unit of inertia inside the layer
_DEFAULTS = {"u": (0.5, 67.845, 0.25), "q": (2.0, 37.5825, 0.25), "r": (2.0, 36.9, 0.25)}


def _channel_parameters(i: str) -> Tuple[Variable, ...]:
    c, k, phi = _DEFAULTS[i]
    return (
        real(f"c_{i}", _P, c, "1/s", f"weight of int(e_{i}) in the surface S_{i} (0: S = e)",
             "(B4), tuned", low=0.0),
        real(f"K_{i}", _P, k, bl.UNIT_TAU[i], f"switching gain of the {i} loop (must exceed "
             f"the unknown |f_{i}| for the layer to be reached)", "(B5), tuned", low=0.0),
        real(f"phi_{i}", _P, phi, bl.UNIT_VEL[i], f"boundary-layer width of the {i} loop: "
             f"sat(S_{i} / phi_{i}) replaces sign(S_{i})", "(B5), tuned", low=0.0,
             low_open=True),
    )


PARAMETERS = bl.PARAMETERS + sum((_channel_parameters(i) for i in bl.CHANNELS), ())
INPUTS = bl.INPUTS

_O = "output"


def _channel_outputs(i: str) -> Tuple[Variable, ...]:
    return bl.channel_outputs(i) + (
        real(f"S_{i}", _O, 0.0, bl.UNIT_VEL[i], f"sliding surface S_{i}", "(B4)"),
    )


OUTPUTS = (bl.tau_outputs("sliding-mode law", "(B5)")
           + sum((_channel_outputs(i) for i in bl.CHANNELS), ()) + bl.demand_outputs("(B5)")
           + bl.FLAG_OUTPUTS)
INPUT_NAMES = bl.INPUT_NAMES
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)


def check_params(p: Any) -> None:
    """Cross-parameter checks (those of the shared outer loop)."""
    bl.check_params(p, NAME)


def make_smc_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated SMC parameters (defaults: the tuned gains); see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


def smc_demand(e: float, integral: float, cf_dot: float, M: float, c: float, K: float,
               phi: float) -> Tuple[float, float]:
    """(S, tau_demand) of (B4), (B5).

    Parameters
    ----------
    e : float
        Velocity error e_i = i - i_cf (21).
    integral : float
        int(e_i) [m or rad].
    cf_dot : float
        Derivative of the filtered command i_cf_dot (R2).
    M : float
        Nominal inertia M_i.
    c, K, phi : float
        Surface weight [1/s], switching gain [N or N m], boundary-layer width [m/s or rad/s].
    """
    S = e + c * integral                                             # (B4)
    return S, M * (cf_dot - c * e) - K * clip(S / phi, -1.0, 1.0)    # (B5)


class SmcController(bl.Baseline):
    """The sliding-mode baseline as a sampled-data system (pure, no FMI).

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

    def __init__(self, params: Any = None, explicit: Optional[Sequence[str]] = None) -> None:
        if params is None or isinstance(params, Mapping):
            if explicit is None:
                explicit = tuple(params or ())
            params = make_smc_params(params)
        super().__init__(params, explicit or ())

    def gains(self, p: Any, i: str) -> Tuple[float, ...]:
        """(c_i, K_i, phi_i)."""
        return getattr(p, f"c_{i}"), getattr(p, f"K_{i}"), getattr(p, f"phi_{i}")

    def law(self, ch: bl.Channel, e: float, cf_dot: float) -> Tuple[float, Tuple[float, ...]]:
        """(B4), (B5); extra output: the surface S."""
        c, k, phi = ch.gains
        S, demand = smc_demand(e, ch.integral, cf_dot, ch.M, c, k, phi)   # (B4), (B5)
        return demand, (S,)
