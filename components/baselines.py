"""What the two baseline controllers share: the outer loop, the envelope and the skeleton.

The baselines (:mod:`.pid`, :mod:`.smc`, documented in ``docs/baselines.md``) replace only the
inner velocity loops of the ANTSMC controller. Everything in front of them is the robust mode's
(``docs/equations.md``), called here, not copied:

* virtual laws (10), (12), (14): :func:`components.guidance.virtual_laws`;
* command envelope (R1): :func:`components.robust.pitch_envelope`, ``clip``, ``sat``;
* rate-limited command filters (R2), x_cf(t0) = x_c(t0), exact for a held command:
  :func:`components.robust.filter_step`, :func:`components.robust.filter_rate`;
* actuator awareness (R3) tau_i = sat(tau_i_demand, tau_i_max);
* conditional integration (R4) of the inner loop's integral, the same rule for both baselines
  (:func:`components.robust.integral_step`), labelled (B3) in ``docs/baselines.md``;
* the estimator's diagnostics as the robust mode uses them: the gains bounded by the
  estimate's noise (R10') (:func:`components.robust_mode.guidance_gains`) and the fallback
  while the estimate is not valid, (R12) the hold and (R13) the hand-back, the integral of the
  inner loop frozen meanwhile (:class:`components.fallback.Fallback`).

The backing detector and turn bias (R9) are not part of the baselines (they serve the reversal
case; robust.toml has no reversal).

Parameters that mean the same as the ANTSMC controller's (gains of (10)-(14), guards, filter
time constants, envelope, limits, inertias) are the ANTSMC's declarations
(``components.controller.PARAMETERS``), taken by name: one declaration each, with the same unit,
default and range, and the "robust mode" qualifier dropped from the text (in the baselines the
envelope is always on). The inputs are ``components.controller.INPUTS`` themselves.

Sampled-data semantics as in :class:`components.controller.AntsmcController`: ``evaluate``
gives the outputs at the current instant from the inputs (direct feed-through) and the state;
``advance(h)`` moves the state to the next instant with the inputs held: the filters exactly,
the integrals by forward Euler over h.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, List, Optional, Sequence, Tuple

from . import controller as _antsmc
from . import robust as rb
from . import robust_mode
from .fallback import Fallback
from .guidance import virtual_laws
from .variables import (
    InputError,
    OutputError,
    ParameterError,
    Variable,
    boolean,
    check_finite,
    real,
)

CHANNELS = ("u", "q", "r")
UNIT_VEL = {"u": "m/s", "q": "rad/s", "r": "rad/s"}
UNIT_ACC = {"u": "m/s2", "q": "rad/s2", "r": "rad/s2"}
UNIT_POS = {"u": "m", "q": "rad", "r": "rad"}
UNIT_TAU = {"u": "N", "q": "N.m", "r": "N.m"}
INERTIA = {"u": "M_u", "q": "M_q", "r": "M_r"}

INPUTS = _antsmc.INPUTS
INPUT_NAMES = _antsmc.INPUT_NAMES

_ANTSMC_PARAMETERS = {v.name: v for v in _antsmc.PARAMETERS}


def shared(name: str) -> Variable:
    """The ANTSMC controller's declaration of parameter ``name``, without "robust mode"."""
    v = _ANTSMC_PARAMETERS[name]
    text = v.description.replace("robust mode: ", "").replace("robust mode; ", "")
    text = text.replace(" (robust mode)", "")
    return replace(v, description=text)


def _channel_parameters(i: str) -> Tuple[Variable, ...]:
    return tuple(shared(n) for n in (f"kappa_{i}", f"{i}_cf_rate_max", f"tau_{i}_max",
                                     INERTIA[i]))


#: Outer loop (10)-(14), envelope (R1), filters (R2), limits (R3), inertias: the ANTSMC's
SHARED_PARAMETERS = tuple(shared(n) for n in (
    "delta_0", "k_delta", "k_beta", "k_alpha", "d_min", "delta_min", "u_c_min", "u_c_max",
    "q_c_max", "r_c_max", "theta_max", "theta_margin", "k_theta")) + sum(
    (_channel_parameters(i) for i in CHANNELS), ()) + tuple(
    shared(v.name) for v in _antsmc.VEHICLE_PARAMETERS  # the declared vehicle (R10), (R11)
) + tuple(shared(v.name) for v in _antsmc.ESTIMATE_PARAMETERS)  # (R10'), (R12), (R13)
#: the values a baseline uses of the derivable parameters (calculated parameters, issue #30)
USED = _antsmc.used_variables(("k_delta", "k_beta", "k_alpha", "u_c_max"), SHARED_PARAMETERS)
#: ... and the anti-windup switch of (B3)
PARAMETERS = SHARED_PARAMETERS + (
    boolean("anti_windup", True, "conditional integration: the integral of e_i is held while "
            "tau_i saturates and integrating would push the demand further out", "(B3), (R4)"),
)

_O = "output"


def tau_outputs(law: str, equation: str) -> Tuple[Variable, ...]:
    """tau_u, tau_q, tau_r: the names, types, causality and units of AntsmcController's."""
    return tuple(real(f"tau_{i}", _O, 0.0, UNIT_TAU[i], f"{what} command of the {law} "
                      f"(saturated at tau_{i}_max)", f"{equation}, (R3)")
                 for i, what in zip(CHANNELS, ("thrust", "pitch moment", "yaw moment")))


def channel_outputs(i: str) -> Tuple[Variable, ...]:
    """Outer-loop outputs of channel ``i``: command, filtered command, its rate, the error."""
    return (
        real(f"{i}_c", _O, 0.0, UNIT_VEL[i], f"virtual command {i}_c inside the envelope",
             "(10)-(14), (R1)"),
        real(f"{i}_cf", _O, 0.0, UNIT_VEL[i], f"filtered command {i}_cf", "(18)-(20), (R2)"),
        real(f"{i}_cf_dot", _O, 0.0, UNIT_ACC[i], f"derivative of {i}_cf", "(18)-(20), (R2)"),
        real(f"{i}_e", _O, 0.0, UNIT_VEL[i], f"velocity error {i} - {i}_cf", "(21)"),
        real(f"int_e_{i}", _O, 0.0, UNIT_POS[i], f"integral of {i}_e (held by the "
             "anti-windup)", "(B3)"),
    )


def demand_outputs(equation: str) -> Tuple[Variable, ...]:
    """tau_*_demand: the unsaturated law (read by the metrics and the verdict)."""
    return tuple(real(f"tau_{i}_demand", _O, 0.0, UNIT_TAU[i], f"unsaturated demand of "
                      f"{equation} for tau_{i}", f"{equation}, (R3)") for i in CHANNELS)


FLAG_OUTPUTS = (
    Variable("guard", "output", 0, "1", "bit flags of the denominators floored at this instant: "
             "1 cb ca (10), 2 ca (12), 4 delta, 8 cb (14), 16 tan(theta)tan(beta)ca - 1 (14)",
             "guard", "Integer"),
    Variable("envelope", "output", 0, "1", "bit flags of the limits active at this instant: "
             "1/2/4 tau_u/tau_q/tau_r saturated (R3), 8/16/32 u_c/q_c/r_c clipped (R1), 64 pitch "
             "envelope (R1), 128 a filter at its rate limit (R2), 512 an integral held by the "
             "anti-windup over the coming step (B3), 1024 fallback hold (R12), 2048 hand-back "
             "(R13), 4096 a guidance gain lowered by the estimate's noise (R10')",
             "(R1)-(R3), (B3), (R10'), (R12), (R13)", "Integer"),
)

FLAG_SATURATED = (1, 2, 4)
FLAG_HELD = 512


def check_params(p: Any, name: str) -> None:
    """Cross-parameter checks of the shared part: theta_margin < theta_max, u_c_min < u_c_max."""
    if not p.theta_margin < p.theta_max:
        raise ParameterError(f"{name}: parameter theta_margin = {p.theta_margin!r} must be "
                             f"below theta_max = {p.theta_max!r} (R1)")
    if not p.u_c_min < p.u_c_max:
        raise ParameterError(f"{name}: parameter u_c_min = {p.u_c_min!r} must be below "
                             f"u_c_max = {p.u_c_max!r} (R1)")


class Channel:
    """State and constants of one of the u, q, r loops (the law adds its own gains)."""

    __slots__ = ("name", "kappa", "rate_max", "tau_max", "M", "x_cf", "integral", "gains",
                 "e_f")

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters)
    STATE_FIXED = frozenset({
        "name", "kappa", "rate_max", "tau_max", "M", "gains"})

    def __init__(self, p: Any, i: str) -> None:
        self.name = i
        self.kappa = getattr(p, f"kappa_{i}")
        self.rate_max = getattr(p, f"{i}_cf_rate_max")
        self.tau_max = getattr(p, f"tau_{i}_max")
        self.M = getattr(p, INERTIA[i])
        self.x_cf = 0.0
        self.integral = 0.0
        self.gains: Tuple[float, ...] = ()
        self.e_f = 0.0  # state of a law's error filter (the PID's derivative), if any


class Baseline:
    """Skeleton of a baseline: (10)-(14), (R1), (R2), (R3), (B3) around an inner law.

    A law subclass sets ``NAME`` and ``OUTPUT_NAMES`` and implements :meth:`gains` (the
    channel's gains from the parameters), :meth:`law` (demand and extra outputs at the
    current instant) and, if it has more state than the integral, :meth:`start_law` and
    :meth:`advance_law`.
    """

    NAME = "baseline"
    OUTPUT_NAMES: Tuple[str, ...] = ()
    EXTRA_STATES: Tuple[str, ...] = ()  # output names of further states, per channel ("{i}")

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters)
    STATE_FIXED = frozenset({
        "derived", "anti_windup", "noise_rates"})

    def __init__(self, params: Any, explicit: Sequence[str] = ()) -> None:
        # the outer loop knows the declared vehicle as the ANTSMC robust mode does (R10), (R11);
        # explicit: a value other than its start (never whether a host called set: issue #30)
        explicit = robust_mode.explicit_values(params, explicit, _antsmc.START_VALUES)
        params, self.derived = robust_mode.with_vehicle_facts(
            params, explicit, check=lambda q: check_params(q, self.NAME))
        self.p = params
        self.noise_rates = robust_mode.noise_rates(params, explicit)   # (R10')
        self.fallback = Fallback(params)                                # (R12), (R13)
        #: (R4''): the actuators as the controller expects them
        self.delivery = rb.DeliveryModel.of(params)
        self._frozen = False  # the integrals frozen over the coming step (R13)
        self.channels = [Channel(params, i) for i in CHANNELS]
        for ch in self.channels:
            ch.gains = self.gains(params, ch.name)
        self.anti_windup = bool(params.anti_windup)
        self.started = False
        self._last: Optional[List[Tuple[float, ...]]] = None
        self._laws_key: Optional[Tuple[float, ...]] = None
        self._laws: Tuple[float, float, float, int] = (0.0, 0.0, 0.0, 0)
        self._laws_gains = (params.k_delta, params.k_beta, params.k_alpha)

    # -- the law's hooks -------------------------------------------------------------------
    def gains(self, p: Any, i: str) -> Tuple[float, ...]:
        """The law's gains of channel ``i``."""
        raise NotImplementedError

    def law(self, ch: Channel, e: float, cf_dot: float) -> Tuple[float, Tuple[float, ...]]:
        """(tau_demand, extra per-channel outputs) of channel ``ch`` at this instant."""
        raise NotImplementedError

    def start_law(self, ch: Channel, e: float) -> None:
        """Initialise the law's own state at t0 (before the first :meth:`advance`)."""

    def advance_law(self, ch: Channel, e: float, h: float) -> None:
        """Move the law's own state over ``h`` with ``e`` held."""

    # -- outer loop ------------------------------------------------------------------------
    def commands(self, inputs: Sequence[float]) -> Tuple[Tuple[float, float, float], int, int]:
        """(u_c, q_c, r_c) inside the envelope, guard flags, envelope flags.

        (10)-(14) with the gains of (R10'), or the fallback's commands (R12), (R13), then the
        envelope (R1).
        """
        p = self.p
        key = tuple(inputs[:12])
        delta, alpha, beta, chi1, chi2, chi3, u, v, w, q, r, theta = key
        est_valid, sd_delta, sd_alpha, sd_beta = (inputs[12:16] if len(inputs) > 12
                                                  else (1.0, 0.0, 0.0, 0.0))
        lowered = False

        def guidance() -> Tuple[float, float, float, int]:
            nonlocal lowered
            gains, lowered = robust_mode.guidance_gains(p, self.noise_rates, sd_delta,
                                                        sd_alpha, sd_beta)     # (R10')
            if key != self._laws_key or gains != self._laws_gains:
                self._laws = virtual_laws(
                    delta, alpha, beta, theta, u, v, w, q, r, chi1, chi2, chi3,
                    p.delta_0, gains[0], gains[1], gains[2], p.d_min,
                    p.delta_min)                                               # (10)-(14)
                self._laws_key, self._laws_gains = key, gains
            return self._laws

        u_c0, q_c0, r_c0, guard, flags, self._frozen = self.fallback.commands(
            guidance, est_valid, u, w, r, theta)                               # (R12), (R13)
        if lowered:
            flags |= robust_mode.FLAG_NOISE
        q_c, active = rb.pitch_envelope(q_c0, theta, p.theta_max - p.theta_margin,
                                        p.k_theta)                              # (R1)
        if active:
            flags |= 64
        u_c = rb.clip(u_c0, p.u_c_min, p.u_c_max)                               # (R1)
        q_c = rb.sat(q_c, p.q_c_max)
        r_c = rb.sat(r_c0, p.r_c_max)
        for bit, a, b in ((8, u_c, u_c0), (16, q_c, q_c0), (32, r_c, r_c0)):
            if a != b and not (bit == 16 and active):
                flags |= bit
        return (u_c, q_c, r_c), guard, flags

    # -- sampled-data interface ------------------------------------------------------------
    def evaluate(self, inputs: Sequence[float]) -> Tuple[Any, ...]:
        """Outputs at the current instant, in the order of ``OUTPUT_NAMES``.

        Parameters
        ----------
        inputs : sequence of float
            Values in the order of :data:`INPUTS`.

        Raises
        ------
        InputError
            If an input is NaN or infinite (the message names it).
        """
        check_finite(INPUT_NAMES, inputs, self.NAME)
        commands, guard, flags = self.commands(inputs)
        measured = (inputs[6], inputs[9], inputs[10])  # u, q, r
        if not self.started:  # x_cf(t0) = x_c(t0) (18)-(20)
            for ch, xc, xm in zip(self.channels, commands, measured):
                ch.x_cf = xc
                self.start_law(ch, xm - xc)
        taus: List[float] = []
        demands: List[float] = []
        per_channel: List[float] = []
        pieces = []
        for j, (ch, xc, xm) in enumerate(zip(self.channels, commands, measured)):
            cf_dot = rb.filter_rate(ch.x_cf, xc, ch.kappa, ch.rate_max)         # (R2)
            if ch.rate_max > 0.0 and abs(cf_dot) >= ch.rate_max:
                flags |= 128
            e = xm - ch.x_cf                                                    # (21)
            demand, extra = self.law(ch, e, cf_dot)
            tau = rb.sat(demand, ch.tau_max)                                    # (R3)
            if tau != demand:
                flags |= FLAG_SATURATED[j]
                if self.anti_windup and e * demand < 0.0:                       # (B3)
                    flags |= FLAG_HELD
            taus.append(tau)
            demands.append(demand)
            per_channel += (xc, ch.x_cf, cf_dot, e, ch.integral) + extra
            pieces.append((xc, e, demand))
        if self.delivery.mode and len(inputs) > 16 and self.delivery.compare(inputs[16:19]):
            flags |= robust_mode.FLAG_SHORT                                     # (R4'')
        self._last = pieces
        return tuple(taus) + tuple(per_channel) + tuple(demands) + (guard, flags)

    def advance(self, h: float) -> None:
        """Move the state to the next instant, ``h`` later (inputs of the last evaluation held).

        Raises
        ------
        InputError
            If ``h`` is not positive or :meth:`evaluate` was not called.
        OutputError
            If the step would make a state non-finite (named as the output that shows it);
            the state then stays at the last good instant.
        """
        if not h > 0.0:
            raise InputError(f"{self.NAME}: step size h = {h!r} s must be positive")
        if self._last is None:
            raise InputError(f"{self.NAME}: advance() called before evaluate()")
        saved = [(ch.x_cf, ch.integral, ch.e_f) for ch in self.channels]
        fb = self.fallback
        held = fb.saved()
        delivered_prev = self.delivery.saved()
        fb.advance(h)                                                            # (R12), (R13)
        dm = self.delivery if self.delivery.mode else None
        if dm is not None:  # the saturated commands held over the step (R3), (R4'')
            sent = [rb.sat(d, ch.tau_max) for (_, _, d), ch in zip(self._last, self.channels)]
            dm.judge(sent)
        for i, (ch, (xc, e, demand)) in enumerate(zip(self.channels, self._last)):
            ch.x_cf = rb.filter_step(ch.x_cf, xc, h, ch.kappa, ch.rate_max)       # (R2)
            if not self._frozen and not (self.anti_windup and
                                         rb.delivery_hold(dm, i, e, demand)):   # (R4'')
                # (R13): the integral frozen in the hold and the hand-back
                ch.integral = rb.integral_step(ch.integral, e, h, demand, ch.tau_max,
                                               self.anti_windup)[0]             # (B3), (R4)
            self.advance_law(ch, e, h)
        if dm is not None:
            dm.advance(sent, h)
        if not math.isfinite(sum([ch.x_cf + ch.integral + ch.e_f for ch in self.channels])):
            bad = self._non_finite_state()
            if bad:
                for ch, old in zip(self.channels, saved):
                    ch.x_cf, ch.integral, ch.e_f = old
                fb.restore(held)
                self.delivery.restore(delivered_prev)
                raise OutputError(f"{self.NAME}: the step of h = {h!r} s would make {bad} "
                                  "non-finite (overflow); the state stays at the last good "
                                  "instant")
        self.started = True
        self._last = None

    def _non_finite_state(self) -> str:
        for ch in self.channels:
            i = ch.name
            for name, value in ((f"{i}_cf", ch.x_cf), (f"int_e_{i}", ch.integral),
                                *((n.format(i=i), ch.e_f) for n in self.EXTRA_STATES)):
                if not math.isfinite(value):
                    return f"output {name} ({value!r})"
        return ""
