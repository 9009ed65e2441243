"""Control allocation of the REMUS 100: force and moment demands to fin angles and propeller speed.

The inverse of the plant's actuator models (:mod:`components.remus100`, (V10) fins and (V11)
propeller), declared from the same facts: every coefficient is one of the plant's own
declarations (:data:`SHARED`, the same :class:`~components.variables.Variable` objects), and
the forward models are the plant's own functions (:func:`components.remus100.fin_gains`,
:func:`~components.remus100.fin_forces`, :func:`~components.remus100.propeller`). The labels
(A1)-(A9) are the equations of docs/allocation.md.

From a controller's demands tau_u [N] (surge force), tau_q [N.m] (pitch moment), tau_r [N.m]
(yaw moment) and the vehicle's velocity through the water (u_r, v_r, w_r) and speed over
ground U to the commands delta_r_c, delta_s_c [rad] and n_c [rpm]:

* (A1) the flow speeds over the fins, U_h^2 = u_r^2 + v_r^2 (rudder) and U_v^2 = u_r^2 + w_r^2
  (stern planes), and the floor of the inversion U_inv^2 = max(U^2, u_min^2);
* (A2)-(A3) the fin angles from the fins' moments x_r Y_r and -x_s Z_s of (V10) at the floored
  speed, held within +-delta_r_max, +-delta_s_max;
* (A4) the moments the plant's (V10) gives at the actual speed with those angles;
* (A5) the thrust the propeller must give, the fins' drag X_r + X_s made up and the thrust
  deduction undone;
* (A6) the propeller speed from the plant's linear K_T(J) fit (V11), in closed form (a
  quadratic in n: no iteration), forward for a thrust >= 0, the reversing (bollard) branch
  for a negative thrust; (A7) held within +-n_max;
* (A8) the surge force the plant's (V11) then gives (with the fins' drag); (A9) the flags.

**Low speed.** A fin's force grows with the square of the flow speed: at rest the fins have
no authority at all. Below ``u_min`` the angles are those that would give the demand at
``u_min`` (never a division by ~0, angles bounded by the demand, continuous in the speed),
but the achieved moments ``tau_q_ach``, ``tau_r_ach`` are what the plant's fins give at the
actual speed, U^2 / u_min^2 of the demand (zero at rest), and the flags 8 / 16 say so: a
controller's anti-windup sees the moment it really gets.

**Negative thrust.** The plant's propeller model (V11) has K_T(J) only for n > 0; for n <= 0
it reverses with the bollard coefficient K_T(0), whatever the speed. A negative thrust is
therefore allocated to the reversing branch, n = -sqrt(-T / (rho D^4 K_T(0))). A thrust >= 0
takes the forward root, n >= n_0 = V_a / (D J_0), the speed at which the fit's K_T is zero
(J_0 = K_T(0) J_max / (K_T(0) - K_T(J_max))): a slowly turning propeller at speed drags
(K_T < 0), and the allocation never commands that range. At T = 0 and V_a > 0 the command
jumps between n_0 (T = +0) and 0 (T < 0); both give zero thrust, and the propeller's 1 s lag
(T_n) smooths the jump in the plant.

Not allocated (underactuated): the fins' sway and heave forces Y_r, Z_s (outputs ``Y_fin``,
``Z_fin``, which the plant also gets) and the propeller's roll torque K_prop (V11).

Standard library only: this module is to be bundled into an FMU.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Mapping, Optional, Sequence, Tuple

from . import remus100
from .remus100 import fin_forces, fin_gains, propeller
from .variables import InputError, ParameterError, Variable, check_finite, make_params, real

NAME = "allocation"

#: the plant's declarations the allocation inverts (the same objects: one declaration each)
SHARED = ("rho", "A_r", "A_s", "CL_delta_r", "CL_delta_s", "x_r", "x_s", "delta_r_max",
          "delta_s_max", "n_max", "D_prop", "t_prop", "w_prop", "Ja_max", "KT_0", "KQ_0",
          "KT_max", "KQ_max", "advance_speed")
_PLANT = {v.name: v for v in remus100.PARAMETERS}

_P = "parameter"
PARAMETERS: Tuple[Variable, ...] = tuple(_PLANT[name] for name in SHARED) + (
    real("u_min", _P, 0.3, "m/s", "speed floor of the fin inversion: below it the fin angles "
         "are those that give the demand at u_min (the achieved moments fall as U^2/u_min^2)",
         "(A1)", low=0.0, low_open=True),
)

_I = "input"
INPUTS = (
    real("tau_u", _I, 0.0, "N", "demanded surge force of the actuators (propeller thrust "
         "after the thrust deduction, with the fins' drag)", "(A5)"),
    real("tau_q", _I, 0.0, "N.m", "demanded pitch moment (stern planes)", "(A3)"),
    real("tau_r", _I, 0.0, "N.m", "demanded yaw moment (rudder)", "(A2)"),
    real("u_r", _I, 0.0, "m/s", "surge velocity relative to the water (the plant's u_r)",
         "(A1)"),
    real("v_r", _I, 0.0, "m/s", "sway velocity relative to the water (the plant's v_r)",
         "(A1)"),
    real("w_r", _I, 0.0, "m/s", "heave velocity relative to the water (the plant's w_r)",
         "(A1)"),
    real("U", _I, 0.0, "m/s", "speed over ground |(u, v, w)| (the plant's U), for the "
         "advance speed with advance_speed = 0; must be >= 0", "(A6)"),
)

_O = "output"
OUTPUTS = (
    real("delta_r_c", _O, 0.0, "rad", "rudder angle command, within +-delta_r_max", "(A2)"),
    real("delta_s_c", _O, 0.0, "rad", "stern-plane angle command, within +-delta_s_max",
         "(A3)"),
    real("n_c", _O, 0.0, "rpm", "propeller speed command, within +-n_max", "(A6), (A7)"),
    real("tau_u_ach", _O, 0.0, "N", "surge force the commands give at steady state "
         "(actuators at their commands): (1 - t_prop) X_prop + X_r + X_s", "(A8)"),
    real("tau_q_ach", _O, 0.0, "N.m", "pitch moment the commands give at steady state, at "
         "the actual speed: -x_s Z_s", "(A4)"),
    real("tau_r_ach", _O, 0.0, "N.m", "yaw moment the commands give at steady state, at the "
         "actual speed: x_r Y_r", "(A4)"),
    real("X_prop_c", _O, 0.0, "N", "propeller thrust the command n_c gives (before the thrust "
         "deduction)", "(A6), (A8)"),
    real("Y_fin", _O, 0.0, "N", "sway force of the rudder with delta_r_c (not demanded: the "
         "vehicle is underactuated)", "(A4)"),
    real("Z_fin", _O, 0.0, "N", "heave force of the stern planes with delta_s_c (not "
         "demanded)", "(A4)"),
    # Integer outputs last (hosts and recorders list them after the Reals)
    Variable("saturated", "output", 0, "1", "bit flags of the demands not achieved at this "
             "instant: 1 tau_u (n_c at +-n_max), 2 tau_q (delta_s_c at +-delta_s_max), 4 tau_r "
             "(delta_r_c at +-delta_r_max), 8 tau_q below the speed floor (U_v < u_min), 16 "
             "tau_r below the speed floor (U_h < u_min)", "(A9)", "Integer"),
)

INPUT_NAMES = tuple(v.name for v in INPUTS)
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)

#: bits of ``saturated`` (A9)
SAT_U, SAT_Q, SAT_R, LOW_Q, LOW_R = 1, 2, 4, 8, 16


def check_params(p: Any) -> None:
    """Cross-parameter checks: every demand can be inverted (names the parameters)."""
    if not p.t_prop < 1.0:
        raise ParameterError(
            f"{NAME}: t_prop = {p.t_prop!r} must be below 1: with the thrust deduction 1 the "
            "propeller gives no surge force and tau_u cannot be allocated (A5)")
    if not p.KT_0 > 0.0:
        raise ParameterError(
            f"{NAME}: KT_0 = {p.KT_0!r} must be positive: the thrust rho D^4 K_T(0) n|n| "
            "cannot be inverted for n (A6)")
    for gain, area, cl, pos, surface in (("rudder", "A_r", "CL_delta_r", "x_r", "(A2)"),
                                         ("stern planes", "A_s", "CL_delta_s", "x_s", "(A3)")):
        product = getattr(p, area) * getattr(p, cl)
        if not product > 0.0:
            raise ParameterError(
                f"{NAME}: {area} * {cl} = {getattr(p, area)!r} * {getattr(p, cl)!r} must be "
                f"positive: the {gain} must make a force to be allocated {surface}")
        if not getattr(p, pos) < 0.0:
            raise ParameterError(
                f"{NAME}: {pos} = {getattr(p, pos)!r} m must be negative (the {gain} at the "
                "tail, as the plant has it)")


    try:  # values each inside its range can still overflow the inversion's coefficients
        alloc = ControlAllocation(p)
        finite = all(math.isfinite(x) and x != 0.0 for x in (alloc.k_r, alloc.k_s, alloc.a))
    except ArithmeticError as exc:
        finite, why = False, f" ({type(exc).__name__}: {exc})"
    else:
        why = ""
    if not finite:
        raise ParameterError(
            f"{NAME}: rho, D_prop, KT_0, A_r, A_s, CL_delta_r, CL_delta_s, x_r, x_s give no "
            f"finite, nonzero inversion coefficients{why}: a value far outside any vehicle "
            "(rho D_prop^4 KT_0 (A6), 1/2 rho A CL_delta x (A2), (A3))")


def make_allocation_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated allocation parameters (defaults: the plant's); see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


def _clip(value: float, limit: float) -> Tuple[float, bool]:
    """``value`` held within +-``limit``, and whether it was held."""
    if value > limit:
        return limit, True
    if value < -limit:
        return -limit, True
    return value, False


class ControlAllocation:
    """The inverse of the REMUS 100's fin and propeller models (pure, no FMI, no state).

    Parameters
    ----------
    params : mapping or namespace, optional
        Overrides of :data:`PARAMETERS` (a mapping) or an already validated namespace. They
        must be the plant's values for an exact allocation (the defaults are).
    """

    def __init__(self, params: Any = None) -> None:
        if params is None or isinstance(params, Mapping):
            params = make_allocation_params(params)
        p = self.p = params
        self.fin_r, self.fin_s = fin_gains(p)                    # (V10) 1/2 rho A CL_delta
        self.k_r = -p.x_r * self.fin_r                            # (A2) N per U^2 delta_r
        self.k_s = p.x_s * self.fin_s                             # (A3) M per U^2 delta_s
        self.a = p.rho * p.D_prop ** 4 * p.KT_0                   # (A6) [N s2]
        # (A6) b = b_va V_a [N s]: the slope of the fit, rho D^3 (KT_max - KT_0) / Ja_max
        self.b_va = p.rho * p.D_prop ** 3 * (p.KT_max - p.KT_0) / p.Ja_max
        self.u_min2 = p.u_min * p.u_min

    def thrust_speed(self, thrust: float, Va: float) -> float:
        """The propeller speed [rev/s] at which the plant's (V11) gives ``thrust`` [N] (A6).

        ``Va`` [m/s] is the advance speed (1 - w_prop) U. Closed form, deterministic; not
        limited (see :meth:`evaluate` for n_max).
        """
        a = self.a
        if thrust < 0.0:  # the reversing branch of (V11): T = a n|n|
            return -math.sqrt(-thrust / a)
        b = self.b_va * Va
        disc = math.sqrt(b * b + 4.0 * a * thrust)
        # the larger root of a n^2 + b n - T = 0, in the form without cancellation
        return (-b + disc) / (2.0 * a) if b <= 0.0 else 2.0 * thrust / (b + disc)

    def evaluate(self, inputs: Sequence[float], check: bool = True) -> Tuple[Any, ...]:
        """Commands and achieved forces for ``inputs`` (the order of :data:`INPUTS`).

        Parameters
        ----------
        inputs : sequence of float
            (tau_u [N], tau_q [N.m], tau_r [N.m], u_r, v_r, w_r [m/s], U [m/s]).
        check : bool
            Check that the inputs are finite and U >= 0.

        Returns
        -------
        tuple
            The outputs in the order of :data:`OUTPUTS`.

        Raises
        ------
        InputError
            If an input is not finite (:class:`~components.variables.NonFiniteInputError`)
            or U < 0.
        """
        if check:
            check_finite(INPUT_NAMES, inputs, NAME)
        tau_u, tau_q, tau_r, ur, vr, wr, U = (float(v) for v in inputs)
        if not U >= 0.0:
            raise InputError(f"{NAME}: input U = {U!r} m/s is a speed and must be >= 0")
        p = self.p
        flags = 0
        U_h2 = ur * ur + vr * vr                                  # (A1)
        U_v2 = ur * ur + wr * wr
        # (A2) rudder: tau_r = x_r Y_r = k_r U_h^2 delta_r at the floored speed
        dr, held = _clip(tau_r / (self.k_r * max(U_h2, self.u_min2)), p.delta_r_max)
        flags |= SAT_R if held else 0
        flags |= LOW_R if (U_h2 < self.u_min2 and tau_r != 0.0) else 0
        # (A3) stern planes: tau_q = -x_s Z_s = k_s U_v^2 delta_s
        ds, held = _clip(tau_q / (self.k_s * max(U_v2, self.u_min2)), p.delta_s_max)
        flags |= SAT_Q if held else 0
        flags |= LOW_Q if (U_v2 < self.u_min2 and tau_q != 0.0) else 0
        # (A4) what the plant's fins (V10) give with these angles at the actual speeds
        X_r, X_s, Y_r, Z_s = fin_forces(self.fin_r, self.fin_s, dr, ds, U_h2, U_v2)
        tau_r_ach = p.x_r * Y_r
        tau_q_ach = -p.x_s * Z_s
        # (A5) the thrust the propeller must give: the fins' drag made up, t_prop undone
        one_t = 1.0 - p.t_prop
        thrust = (tau_u - (X_r + X_s)) / one_t
        # (A6) the propeller speed of the plant's (V11) for that thrust, at the advance speed
        speed = U if int(p.advance_speed) == 0 else math.sqrt(ur * ur + vr * vr + wr * wr)
        Va = (1.0 - p.w_prop) * speed
        n_c, held = _clip(60.0 * self.thrust_speed(thrust, Va), p.n_max)   # (A7) [rpm]
        flags |= SAT_U if held else 0
        # (A8) the surge force the plant's propeller and fins then give
        X_prop = propeller(p, n_c, speed)[0]
        tau_u_ach = one_t * X_prop + X_r + X_s
        return (dr, ds, n_c, tau_u_ach, tau_q_ach, tau_r_ach, X_prop, Y_r, Z_s, flags)  # (A9)
