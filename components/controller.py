"""Adaptive nonsingular terminal sliding-mode controller with RBF network (ANTSMC).

Cao et al. (2020), "Dynamic controller design", as corrected in ``docs/equations.md``:

* virtual laws (10), (12), (14): :func:`components.guidance.virtual_laws`;
* dynamic-surface command filters (18)-(20), kappa x_cf_dot + x_cf = x_c, x_cf(t0) = x_c(t0),
  integrated exactly over a sample period with x_c held:
  x_cf += (1 - exp(-h / kappa)) (x_c - x_cf);
* velocity errors (21) e_i = i - i_cf and NTSM surfaces (24)
  S_i = int(e_i) + (1/mu_i) |e_i|^(p_i/q_i) sign(e_i);
* control law (41) with sign(e_i) restored:
  tau_i = -mu_i (q_i/p_i) M_i |e_i|^(2 - p_i/q_i) sign(e_i) - lambda_i tanh(gamma_i S_i)
  - k_i S_i + W_i . sigma(x_i), M_u = m11, M_q = m55, M_r = m66;
* adaptive laws (36) and NN weight law (47) with the corrected sign, rho_i =
  (1/mu_i) (p_i/q_i) |e_i|^(p_i/q_i - 1):
  lambda_i_dot = gamma_lambda_i rho_i tanh(gamma_i S_i) S_i, k_i_dot = gamma_k_i rho_i S_i^2,
  W_i_dot = -gamma_W_i rho_i S_i sigma(x_i);
  (the exact derivation puts 1/m_ii inside rho_i; as in the paper it is absorbed into gamma);
* RBF inputs (47): x_u = [u, v, w, q, r, u_cf_dot], x_q = [u, w, q, theta, q_cf_dot],
  x_r = [u, v, r, r_cf_dot].

Discrete-time realisation: the controller is sampled at the communication step h with its
output held (zero-order hold). :meth:`AntsmcController.evaluate` computes the outputs at the
current instant from the inputs and the state; :meth:`AntsmcController.advance` moves the state
to the next instant: the filters exactly, the integral of e_i and the adaptive laws by forward
Euler over h.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from collections import namedtuple
from types import SimpleNamespace
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Tuple

from . import robust as rb
from . import robust_mode
from .antsmc_law import Channel, channel_law, nn_input_sums
from .fallback import Fallback
from .guidance import virtual_laws
from .variables import (
    InputError,
    OutputError,
    ParameterError,
    Variable,
    boolean,
    check_finite,
    integer,
    make_params,
    real,
)

NAME = "controller"
CHANNELS = ("u", "q", "r")
_UNIT_VEL = {"u": "m/s", "q": "rad/s", "r": "rad/s"}
_UNIT_ACC = {"u": "m/s2", "q": "rad/s2", "r": "rad/s2"}
_UNIT_TAU = {"u": "N", "q": "N.m", "r": "N.m"}
_NN_INPUTS = {"u": 6, "q": 5, "r": 4}
_INERTIA = {"u": ("M_u", 83.7 + 6.76, "kg", "m11 = m - X_udot"),
            "q": ("M_q", 22.27 + 27.84, "kg.m2", "m55 = I_y - M_qdot"),
            "r": ("M_r", 22.16 + 27.04, "kg.m2", "m66 = I_z - N_rdot")}
_MU = {"u": 2.0, "q": 0.4, "r": 0.4}
# Defaults of the robust mode's per-channel parameters (chosen; docs/robust-mode.md)
_ROBUST_DEFAULTS = {
    "u": {"rate": 1.0, "rho_min": 0.1, "S_dead": 0.002, "lambda_min": 2.0, "lambda_max": 50.0,
          "k_min": 100.0, "k_max": 400.0, "W_max": 50.0},
    "q": {"rate": 1.0, "rho_min": 0.1, "S_dead": 0.002, "lambda_min": 1.0, "lambda_max": 20.0,
          "k_min": 50.0, "k_max": 200.0, "W_max": 20.0},
    "r": {"rate": 1.0, "rho_min": 0.1, "S_dead": 0.002, "lambda_min": 1.0, "lambda_max": 20.0,
          "k_min": 50.0, "k_max": 200.0, "W_max": 20.0},
}
MODES = {0: "paper", 1: "robust"}

_P = "parameter"


def _channel_parameters(i: str) -> Tuple[Variable, ...]:
    name, value, unit, text = _INERTIA[i]
    pos = {"low": 0.0, "low_open": True}
    return (
        real(f"kappa_{i}", _P, 0.01, "s", f"DSC filter time constant for {i}_c", "(18)-(20)",
             **pos),
        real(f"mu_{i}", _P, _MU[i], "1", f"NTSM surface gain mu_{i}", "(24)", **pos),
        integer(f"p_{i}", 9, f"NTSM exponent numerator p_{i} (odd, 1 < p/q < 2)", "(24)", low=1),
        integer(f"q_{i}", 7, f"NTSM exponent denominator q_{i} (odd)", "(24)", low=1),
        real(f"gamma_{i}", _P, 10.0, "1", f"slope gamma_{i} of tanh(gamma S) in the reaching "
             "law", "(26), (41)", **pos),
        real(f"gamma_lambda_{i}", _P, 0.2, "1", f"adaptation rate of lambda_hat_{i}", "(36)",
             low=0.0),
        real(f"gamma_k_{i}", _P, 0.2, "1", f"adaptation rate of k_hat_{i}", "(36)", low=0.0),
        real(f"gamma_W_{i}", _P, 10.0, "1", f"adaptation rate of the {i}-network weights",
             "(47)", low=0.0),
        real(f"lambda_0_{i}", _P, 0.0, _UNIT_TAU[i], f"initial lambda_hat_{i} (not in the "
             "paper)", "(36), chosen", low=0.0),
        real(f"k_0_{i}", _P, 0.0, _UNIT_TAU[i], f"initial k_hat_{i} (not in the paper; unit "
             "of tau per unit of S)", "(36), chosen", low=0.0),
        real(name, _P, value, unit, f"known inertia {text}", "(41), Table 1", **pos),
        integer(f"nn_nodes_{i}", 7, f"hidden nodes of the {i}-network", "(38), chosen",
                low=1, high=200),
        real(f"nn_c_min_{i}", _P, -2.0, "1", f"lowest centre of the {i}-network", "(39), chosen"),
        real(f"nn_c_max_{i}", _P, 2.0, "1", f"highest centre of the {i}-network",
             "(39), chosen"),
        real(f"nn_width_{i}", _P, 2.0, "1", f"Gaussian width b of the {i}-network (above about "
             "1e-154, so that 1/b^2 is finite)", "(39), chosen", **pos),
        real(f"nn_W0_{i}", _P, 0.0, _UNIT_TAU[i], f"initial weights of the {i}-network",
             "(47), chosen"),
    )


def _robust_channel_parameters(i: str) -> Tuple[Variable, ...]:
    d = _ROBUST_DEFAULTS[i]
    tau, vel = _UNIT_TAU[i], _UNIT_VEL[i]
    return (
        real(f"tau_{i}_max", _P, 0.0, tau, f"actuator limit |tau_{i}| known to the controller "
             "(robust mode; 0: none)", "(R3)", low=0.0),
        real(f"{i}_cf_rate_max", _P, d["rate"], _UNIT_ACC[i], f"rate limit of the {i} command "
             "filter (robust mode; 0: none)", "(R2)", low=0.0),
        real(f"rho_min_{i}", _P, d["rho_min"], "1", f"floor of rho_{i} in the adaptive laws "
             "(robust mode; unit of |e|^(p/q-1)/mu)", "(R5)", low=0.0),
        real(f"S_dead_{i}", _P, d["S_dead"], vel, f"dead zone of the {i} adaptation: no "
             "learning while |S| <= S_dead (robust mode)", "(R8)", low=0.0),
        real(f"lambda_min_{i}", _P, d["lambda_min"], tau, f"lower projection bound of "
             f"lambda_hat_{i}, the guaranteed reaching gain (robust mode; lambda_hat starts at "
             "max(lambda_0, lambda_min))", "(R7)", low=0.0),
        real(f"lambda_max_{i}", _P, d["lambda_max"], tau, f"projection bound of lambda_hat_{i} "
             "(robust mode; 0: none)", "(R7)", low=0.0),
        real(f"k_min_{i}", _P, d["k_min"], tau, f"lower projection bound of k_hat_{i}, the "
             "guaranteed linear gain (robust mode; k_hat starts at max(k_0, k_min))", "(R7)",
             low=0.0),
        real(f"k_max_{i}", _P, d["k_max"], tau, f"projection bound of k_hat_{i} "
             "(robust mode; 0: none)", "(R7)", low=0.0),
        real(f"W_max_{i}", _P, d["W_max"], tau, f"projection bound of each {i}-network weight "
             "(robust mode; 0: none)", "(R7)", low=0.0),
    )


PARAMETERS = (
    real("delta_0", _P, 4.0, "m", "stand-off range delta_0", "(10), Simulation section",
         low=0.0, low_open=True),
    real("k_delta", _P, 1.5, "1/s", "range gain k_delta", "(10)", low=0.0, low_open=True),
    real("k_beta", _P, 4.8, "1/s", "vertical bearing gain k_beta", "(12)", low=0.0,
         low_open=True),
    real("k_alpha", _P, 4.8, "1/s", "horizontal bearing gain k_alpha", "(14)", low=0.0,
         low_open=True),
) + sum((_channel_parameters(i) for i in CHANNELS), ()) + (
    boolean("nn_enabled", True, "use the RBF estimate W_hat . sigma in (41)"),
    boolean("adaptation_enabled", True, "integrate the adaptive laws (36) and (47) (off: the "
            "gains and weights stay at their initial values)"),
    real("d_min", _P, 0.05, "1", "floor of the trigonometric denominators of (10), (12), (14)",
         "guard", low=0.0, high=1.0, low_open=True, high_open=True),
    real("delta_min", _P, 0.1, "m", "floor of the range in the denominators of (12), (14)",
         "guard", low=0.0, low_open=True),
    # Robust mode (docs/equations.md, R1-R9); ignored in the paper mode
    integer("mode", 0, "control law: 0 the paper's (10)-(47) as published (corrected); "
            "1 the robust mode (R1)-(R11)", "(41), (R1)-(R11)", choices=MODES),
    boolean("anti_windup", True, "robust mode: conditional integration of the NTSM integral "
            "and of the adaptive laws while a command saturates (R4)"),
    real("sigma_leak", _P, 0.05, "1/s", "robust mode: leakage rate of lambda_hat and k_hat "
         "towards their initial values (sigma-modification)", "(R6)", low=0.0),
    real("sigma_leak_W", _P, 0.005, "1/s", "robust mode: leakage rate of the network weights "
         "towards nn_W0 (sigma-modification)", "(R6)", low=0.0),
    real("u_c_min", _P, -1.0, "m/s", "robust mode: lowest surge command (negative: backing "
         "through the water is allowed)", "(R1)"),
    real("u_c_max", _P, 2.0, "m/s", "robust mode: highest surge command", "(R1)"),
    real("q_c_max", _P, 0.5, "rad/s", "robust mode: largest |q_c| (0: none)", "(R1)", low=0.0),
    real("r_c_max", _P, 0.5, "rad/s", "robust mode: largest |r_c| (0: none)", "(R1)", low=0.0),
    real("theta_max", _P, math.radians(60.0), "rad", "robust mode: pitch envelope "
         "|theta| <= theta_max", "(R1)", low=0.0, high=math.pi / 2, low_open=True,
         high_open=True),
    real("theta_margin", _P, math.radians(5.0), "rad", "robust mode: the pitch barrier steers "
         "to theta_max - theta_margin, leaving theta_margin for the inner loop's overshoot",
         "(R1)", low=0.0),
    real("k_theta", _P, 1.0, "1/s", "robust mode: gain of the pitch-envelope barrier on q_c",
         "(R1)", low=0.0, low_open=True),
    real("turn_bias", _P, 0.002, "rad", "robust mode: horizontal bearing set-point alpha_d while "
         "backing through the water; seeds the turn round in yaw (its sign: which way round; "
         "0: off)", "(R9)", low=-0.1, high=0.1),
    real("backing_tau", _P, 1.0, "N", "robust mode: backing through the water is detected when "
         "the low-passed thrust is below -backing_tau", "(R9)", low=0.0, low_open=True),
    real("backing_T", _P, 5.0, "s", "robust mode: time constant of the thrust low-pass of the "
         "backing detector", "(R9)", low=0.0, low_open=True),
) + sum((_robust_channel_parameters(i) for i in CHANNELS), ())

#: What the user declares of the vehicle and its sensors, from which the robust mode derives
#: the guidance gains (R10), the inner loops' gain floors (R10'') and the speed envelope (R11)
#: (docs/robust-mode.md, "A robust mode that knows its vehicle"); every fact defaults to "not
#: declared", which derives nothing.
VEHICLE_PARAMETERS = (
    real("T_act", _P, 0.0, "s", "robust mode: the vehicle's first-order actuator lag, declared "
         "(0: not declared); with T_meas and T_delay it caps k_delta, k_beta, k_alpha (R10); "
         "alone it raises k_min_u, k_min_q, k_min_r to M tan(phi_lag) / T_act (R10'')",
         "(R10), (R10'')", low=0.0, high=10.0),
    real("T_meas", _P, 0.0, "s", "robust mode: the period at which delta, alpha, beta are "
         "refreshed (a sensor's T_s fed directly; 0: at every step, e.g. behind the "
         "estimator); counted as a delay of T_meas / 2 in (R10)", "(R10)", low=0.0, high=10.0),
    real("T_delay", _P, 0.0, "s", "robust mode: the uncompensated delay of delta, alpha, beta "
         "(a sensor's latency fed directly; 0 behind the estimator, which compensates it)",
         "(R10)", low=0.0, high=10.0),
    real("phi_lag", _P, math.radians(25.0), "rad", "robust mode: phase budget of the lags at "
         "the guidance loop's crossover (R10), and at the inner loops' (R10'')",
         "(R10), (R10'')", low=0.0, high=math.pi / 2, low_open=True, high_open=True),
    real("X_u", _P, 0.0, "kg/s", "robust mode: the vehicle's linear surge damping, declared "
         "(<= 0; X_u = X_uu = 0: not declared); with tau_u_max it sets u_c_max", "(R11), (2)",
         high=0.0),
    real("X_uu", _P, 0.0, "kg/m", "robust mode: the vehicle's quadratic surge drag, declared "
         "(<= 0; X_u = X_uu = 0: not declared)", "(R11), (2)", high=0.0),
    integer("delivered_feedback", 0, "robust mode: what the inputs tau_u_del, tau_q_del, "
            "tau_r_del report, for the anti-windup (R4''): 0 nothing (ignored), 1 the forces "
            "the actuators deliver after their declared lag T_act (the plant's tau_*_act), 2 "
            "the steady-state forces the commands achieve (an allocation's tau_*_ach)",
            "(R4'')", low=0, high=2),
    real("delivered_tol", _P, 0.02, "1", "robust mode: a channel is not "
         "delivering when its reported force differs from the expected one by more than "
         "delivered_tol max(1, tau_i_max)", "(R4'')", low=0.0, low_open=True),
    boolean("derive", True, "robust mode: derive from the declared facts each of k_delta, "
            "k_beta, k_alpha, u_c_max, k_min_*, k_max_* left at its start value (R10), (R10''), "
            "(R11), and bound k_delta, k_beta, k_alpha by the estimate's noise (R10'); a value "
            "other than its start is kept, whether or not a host set it; false: every value as "
            "given, no derivation", "(R10), (R10'), (R10''), (R11)"),
)
#: What the robust mode (and the baselines) do with the estimator's diagnostics, the inputs
#: est_valid and sd_delta, sd_alpha, sd_beta: the fallback (R12), (R13) and the noise bound
#: (R10') (docs/robust-mode.md, "When the estimate is poor or lost"); with est_valid = 1 and
#: sd = 0 (the inputs' defaults) none of them changes anything.
ESTIMATE_PARAMETERS = (
    integer("fallback", 1, "robust mode: what the controller does while est_valid < 0.5: "
            "0 nothing (it follows the estimate), 1 hold: heading, depth and u_safe, the "
            "integrators and adaptive laws frozen, then a hand-back over T_handback",
            "(R12), (R13)", low=0, high=1),
    real("u_safe", _P, 0.5, "m/s", "robust mode: surge command of the hold (a speed with fin "
         "authority; 0: none demanded)", "(R12)", low=0.0),
    real("k_hold", _P, 0.5, "1/s", "robust mode: gain of the hold's heading and pitch loops",
         "(R12)", low=0.0, low_open=True),
    real("L_hold", _P, 10.0, "m", "robust mode: lookahead distance of the hold's depth law "
         "theta_d = atan(dz / L_hold)", "(R12)", low=0.0, low_open=True),
    real("T_confirm", _P, 3.0, "s", "robust mode: how long est_valid must stay below 0.5 "
         "before the hold begins (the windowed NIS test fails a few instants at a time by "
         "chance, and for 2-3 s after a restart at a manoeuvre; 0: at once)", "(R12)",
         low=0.0, high=600.0),
    real("T_handback", _P, 2.0, "s", "robust mode: duration of the linear hand-back from the "
         "hold to the guidance when est_valid returns (0: at once)", "(R13)", low=0.0,
         high=600.0),
    real("noise_rate_delta", _P, 0.0, "m/s", "robust mode: rms drift rate of the range error "
         "that (R10') weighs against sd_delta: k_delta <- k_delta / sqrt(1 + (k_delta "
         "sd_delta / noise_rate_delta)^2) (default 0: no noise bound on k_delta; measured, "
         "docs/robust-mode.md)", "(R10')", low=0.0),
    real("noise_rate_bearing", _P, 0.025, "rad/s", "robust mode: rms drift rate of the bearing "
         "errors that (R10') weighs against sd_alpha, sd_beta (0: no noise bound)", "(R10')",
         low=0.0),
)
PARAMETERS = PARAMETERS + VEHICLE_PARAMETERS + ESTIMATE_PARAMETERS
#: each parameter's declared start value (what "left at its start" of ``derive`` compares with)
START_VALUES = {v.name: v.start for v in PARAMETERS}


def used_variables(names: Sequence[str], parameters: Sequence[Variable]) -> Tuple[Variable, ...]:
    """Calculated parameters ``<name>_used``: the value of each parameter the FMU uses.

    What (R10), (R10''), (R11) derived, or the value given (issue #30: what the FMU uses is
    readable through fmi2GetReal, not only in its log).
    """
    decl = {v.name: v for v in parameters}
    return tuple(real(f"{n}_used", "calculatedParameter", decl[n].start, decl[n].unit,
                      f"the {n} in use after initialization: derived from the declared "
                      f"vehicle (R10), (R10''), (R11) when left at its start, else as given",
                      decl[n].equation) for n in names)

#: The parameters (R10), (R10''), (R11) derive from the declared facts unless given explicitly
DERIVED_PARAMETERS = ("k_delta", "k_beta", "k_alpha", "u_c_max", "k_min_u", "k_max_u", "k_min_q",
                      "k_max_q", "k_min_r", "k_max_r")

#: the values the FMU uses of the derivable parameters (calculated parameters)
USED = used_variables(DERIVED_PARAMETERS, PARAMETERS)

_I = "input"
INPUTS = (
    real("delta", _I, 0.0, "m", "range to the target", "(4)"),
    real("alpha", _I, 0.0, "rad", "horizontal bearing", "(4)"),
    real("beta", _I, 0.0, "rad", "vertical bearing", "(4)"),
    real("chi1", _I, 0.0, "m/s", "target velocity in {B}, x_B", "(7)"),
    real("chi2", _I, 0.0, "m/s", "target velocity in {B}, y_B", "(7)"),
    real("chi3", _I, 0.0, "m/s", "target velocity in {B}, z_B", "(7)"),
    real("u", _I, 0.0, "m/s", "surge velocity over ground", "(9)"),
    real("v", _I, 0.0, "m/s", "sway velocity over ground", "(9)"),
    real("w", _I, 0.0, "m/s", "heave velocity over ground", "(9)"),
    real("q", _I, 0.0, "rad/s", "pitch rate", "(11)"),
    real("r", _I, 0.0, "rad/s", "yaw rate", "(13)"),
    real("theta", _I, 0.0, "rad", "pitch angle", "(11), (47)"),
    # the estimator's diagnostics (docs/estimator.md); the paper mode ignores them
    real("est_valid", _I, 1.0, "1", "the estimate is valid (>= 0.5; default 1: the "
         "measurements are trusted); below 0.5 the robust mode holds (R12)", "(R12), (R13)"),
    real("sd_delta", _I, 0.0, "m", "std of the estimated range (default 0: exact); bounds "
         "k_delta in the robust mode", "(R10')"),
    real("sd_alpha", _I, 0.0, "rad", "std of the estimated horizontal bearing (default 0); "
         "bounds k_alpha", "(R10')"),
    real("sd_beta", _I, 0.0, "rad", "std of the estimated vertical bearing (default 0); "
         "bounds k_beta", "(R10')"),
    # what the actuators deliver (issue #30), for the anti-windup (R4''); with
    # delivered_feedback = 0 (the default) they are ignored
    real("tau_u_del", _I, 0.0, "N", "the thrust the actuator reports delivering (the plant's "
         "tau_u_act, or an allocation's tau_u_ach)", "(R4'')"),
    real("tau_q_del", _I, 0.0, "N.m", "the pitch moment reported delivered", "(R4'')"),
    real("tau_r_del", _I, 0.0, "N.m", "the yaw moment reported delivered", "(R4'')"),
)
#: the number of inputs the laws (10)-(47) read (the rest are the estimator's diagnostics)
N_LAW_INPUTS = 12
#: est_valid, sd_delta, sd_alpha, sd_beta when a caller gives only the first 12 inputs
DEFAULT_ESTIMATE_INPUTS = (1.0, 0.0, 0.0, 0.0)

_O = "output"


def _channel_outputs(i: str) -> Tuple[Variable, ...]:
    return (
        real(f"{i}_c", _O, 0.0, _UNIT_VEL[i], f"virtual command {i}_c", "(10)-(14)"),
        real(f"{i}_cf", _O, 0.0, _UNIT_VEL[i], f"filtered command {i}_cf", "(18)-(20)"),
        real(f"{i}_cf_dot", _O, 0.0, _UNIT_ACC[i], f"derivative of {i}_cf", "(18)-(20)"),
        real(f"{i}_e", _O, 0.0, _UNIT_VEL[i], f"velocity error {i} - {i}_cf", "(21)"),
        real(f"S_{i}", _O, 0.0, _UNIT_VEL[i], f"sliding surface S_{i}", "(24)"),
        real(f"lambda_hat_{i}", _O, 0.0, _UNIT_TAU[i], f"adaptive gain lambda_hat_{i}", "(36)"),
        real(f"k_hat_{i}", _O, 0.0, _UNIT_TAU[i], f"adaptive gain k_hat_{i}", "(36)"),
        real(f"f_hat_{i}", _O, 0.0, _UNIT_TAU[i], f"network estimate W_hat_{i} . sigma of f_{i}",
             "(40)"),
    )


OUTPUTS = (
    real("tau_u", _O, 0.0, "N", "thrust command (robust mode: saturated at tau_u_max)",
         "(41), (R3)"),
    real("tau_q", _O, 0.0, "N.m", "pitch moment command (robust mode: saturated at tau_q_max)",
         "(41), (R3)"),
    real("tau_r", _O, 0.0, "N.m", "yaw moment command (robust mode: saturated at tau_r_max)",
         "(41), (R3)"),
) + sum((_channel_outputs(i) for i in CHANNELS), ()) + (
    real("tau_u_demand", _O, 0.0, "N", "unsaturated thrust demand of (41)", "(41), (R3)"),
    real("tau_q_demand", _O, 0.0, "N.m", "unsaturated pitch moment demand of (41)",
         "(41), (R3)"),
    real("tau_r_demand", _O, 0.0, "N.m", "unsaturated yaw moment demand of (41)",
         "(41), (R3)"),
    real("W_norm_u", _O, 0.0, "N", "Euclidean norm of the u-network weights", "(47)"),
    real("W_norm_q", _O, 0.0, "N.m", "Euclidean norm of the q-network weights", "(47)"),
    real("W_norm_r", _O, 0.0, "N.m", "Euclidean norm of the r-network weights", "(47)"),
    # Integer outputs last (hosts and recorders list them after the Reals)
    Variable("guard", "output", 0, "1", "bit flags of the denominators floored at this instant: "
             "1 cb ca (10), 2 ca (12), 4 delta, 8 cb (14), 16 tan(theta)tan(beta)ca - 1 (14)",
             "guard", "Integer"),
    Variable("envelope", "output", 0, "1", "bit flags of the robust-mode limits active at this "
             "instant: 1/2/4 tau_u/tau_q/tau_r saturated (R3), 8/16/32 u_c/q_c/r_c clipped "
             "(R1), 64 pitch envelope (R1), 128 a filter at its rate limit (R2), 256 backing: turn "
             "bias on (R9), 1024 fallback hold (R12), 2048 hand-back (R13), 4096 a guidance "
             "gain lowered by the estimate's noise (R10')", "(R1)-(R3), (R9), (R10'), (R12), "
             "(R13)", "Integer"),
)

INPUT_NAMES = tuple(v.name for v in INPUTS)
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)
#: the outputs of :meth:`AntsmcController.evaluate` by name (``y.tau_u``, ``y.S_q``), in the
#: order of :data:`OUTPUTS` (a tuple: the FMU adapter copies it as it is)
ControllerOutputs = namedtuple("ControllerOutputs", OUTPUT_NAMES)


def check_params(p: Any) -> None:
    """Cross-parameter checks: exponents (24), centres (39), robust-mode bounds (R1), (R7).

    p_i, q_i odd with 1 < p_i/q_i < 2; nn_c_min_i <= nn_c_max_i; u_c_min < u_c_max;
    lambda_min_i <= lambda_max_i and k_min_i <= k_max_i where the upper bound is set;
    nn_width_i not so small that 1 / nn_width_i^2 of (39) is not finite (below ~1e-154).
    """
    if not p.theta_margin < p.theta_max:
        raise ParameterError(f"{NAME}: parameter theta_margin = {p.theta_margin!r} must be below "
                             f"theta_max = {p.theta_max!r} (R1)")
    if not p.u_c_min < p.u_c_max:
        raise ParameterError(f"{NAME}: parameter u_c_min = {p.u_c_min!r} must be below u_c_max "
                             f"= {p.u_c_max!r} (R1)")
    for i in CHANNELS:
        pi, qi = int(getattr(p, f"p_{i}")), int(getattr(p, f"q_{i}"))
        for label, value in ((f"p_{i}", pi), (f"q_{i}", qi)):
            if value % 2 == 0:
                raise ParameterError(
                    f"{NAME}: parameter {label} = {value} must be a positive odd integer (24)")
        if not 1.0 < pi / qi < 2.0:
            raise ParameterError(
                f"{NAME}: parameters p_{i}/q_{i} = {pi}/{qi} = {pi / qi:.4g} must lie in the "
                "open interval (1, 2) (24)")
        for lo, hi in ((f"lambda_min_{i}", f"lambda_max_{i}"), (f"k_min_{i}", f"k_max_{i}")):
            if 0.0 < getattr(p, hi) < getattr(p, lo):
                raise ParameterError(
                    f"{NAME}: parameter {hi} = {getattr(p, hi)!r} is below {lo} = "
                    f"{getattr(p, lo)!r} (R7)")
        width = getattr(p, f"nn_width_{i}")
        if not (width * width > 0.0 and math.isfinite(1.0 / (width * width))):
            raise ParameterError(
                f"{NAME}: parameter nn_width_{i} = {width!r} is too small: 1 / nn_width_{i}^2 "
                "of (39) is not finite (the Gaussian width must be above about 1e-154)")
        if getattr(p, f"nn_c_max_{i}") < getattr(p, f"nn_c_min_{i}"):
            raise ParameterError(
                f"{NAME}: parameter nn_c_max_{i} = {getattr(p, f'nn_c_max_{i}')!r} is below "
                f"nn_c_min_{i} = {getattr(p, f'nn_c_min_{i}')!r}")


def make_controller_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated controller parameters (defaults: the paper's gains); see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


class AntsmcController:
    """The ANTSMC target-tracking controller as a sampled-data system (pure, no FMI).

    Parameters
    ----------
    params : mapping or namespace, optional
        Overrides of :data:`PARAMETERS` or a validated namespace.
    explicit : iterable of str, optional
        The parameters the user set, which keep their values against (R10), (R11)
        (default: the keys of a mapping ``params``; none for a namespace).

    Notes
    -----
    Use: ``y = ctrl.evaluate(inputs)`` at each sample instant (any number of times; the state
    does not change), then ``ctrl.advance(h)`` to move to the next instant. Until the first
    :meth:`advance`, every evaluation re-initialises the filters, x_cf(t0) = x_c(t0) (18)-(20).
    """

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters)
    STATE_FIXED = frozenset({
        "derived", "use_nn", "robust", "noise_rates"})
    outputs_type = ControllerOutputs  # what evaluate returns (the robust mode builds it too)

    def __init__(self, params: Any = None, explicit: Optional[Iterable[str]] = None) -> None:
        if params is None or isinstance(params, Mapping):
            if explicit is None:
                explicit = tuple(params or ())
            params = make_controller_params(params)
        #: values derived from the declared vehicle (R10), (R10''), (R11), robust mode only
        self.derived: Dict[str, float] = {}
        # explicit: a value other than its start (never whether a host called set: issue #30)
        explicit = robust_mode.explicit_values(params, explicit or (), START_VALUES)
        if int(params.mode) == 1:
            params, self.derived = robust_mode.with_vehicle_facts(params, explicit,
                                                                   check_params)
        self.p = params
        #: (R10'): the drift rates of k_delta, k_beta, k_alpha (0 for an explicit gain)
        self.noise_rates = robust_mode.noise_rates(params, explicit)
        self.fallback = Fallback(params)   # (R12), (R13), robust mode only
        #: (R4''): the actuators as the controller expects them (robust mode only)
        self.delivery = rb.DeliveryModel.of(params)
        self._frozen = False  # the inner loops' integrators frozen over the coming step (R13)
        self.channels = [Channel(params, i, _NN_INPUTS[i]) for i in CHANNELS]
        self.use_nn = bool(params.nn_enabled)
        self.robust = int(params.mode) == 1
        self.tau_u_lp = 0.0  # low-passed thrust of the backing detector (R9) [N]
        self.started = False
        self._last: Optional[Tuple[Any, ...]] = None  # cached pieces of the last evaluation
        self._laws_key: Optional[Tuple[float, ...]] = None  # inputs of the cached virtual laws
        self._laws: Tuple[float, float, float, int] = (0.0, 0.0, 0.0, 0)
        self._laws_alpha_d = 0.0  # the bearing set-point the cached laws were computed for
        self._laws_gains = (params.k_delta, params.k_beta, params.k_alpha)  # ... and gains
        self._sums_in = (0.0,) * 6  # _nn_input_sums of the cached inputs (47)

    def _virtual_laws(self, key: Tuple[float, ...], alpha_d: float,
                      gains: Optional[Tuple[float, float, float]] = None
                      ) -> Tuple[float, float, float, int]:
        """(10), (12), (14) for the inputs ``key`` and the bearing set-point ``alpha_d`` (R9).

        ``gains``: (k_delta, k_beta, k_alpha) in use (R10'); default the parameters'.

        Cached: they depend on the inputs only, and the master reads the outputs more than
        once per point (and the controller evaluates twice per step). The sums of the network
        inputs (47) that depend on the inputs only
        (:func:`components.antsmc_law.nn_input_sums`) are cached with them, in ``_sums_in``.
        """
        p = self.p
        if gains is None:
            gains = (p.k_delta, p.k_beta, p.k_alpha)
        if key != self._laws_key or alpha_d != self._laws_alpha_d or gains != self._laws_gains:
            delta, alpha, beta, chi1, chi2, chi3, u, v, w, q, r, theta = key
            self._laws = virtual_laws(
                delta, alpha - alpha_d, beta, theta, u, v, w, q, r, chi1, chi2, chi3,
                p.delta_0, gains[0], gains[1], gains[2], p.d_min, p.delta_min)
            self._laws_key, self._laws_alpha_d, self._laws_gains = key, alpha_d, gains
            self._sums_in = nn_input_sums(u, v, w, q, r, theta)
        return self._laws

    def evaluate(self, inputs: Sequence[float], check: bool = True) -> Sequence[Any]:
        """Controller outputs at the current instant.

        Parameters
        ----------
        inputs : sequence of float
            Values in the order of :data:`INPUTS`: delta [m], alpha, beta [rad], chi1..3 [m/s],
            u, v, w [m/s], q, r [rad/s], theta [rad], then est_valid [1], sd_delta [m],
            sd_alpha, sd_beta [rad] (these four may be left out: their defaults; the paper
            mode ignores them).
        check : bool
            Check that every input is finite (False: the caller has checked them, as the FMU
            adapter does).

        Returns
        -------
        ControllerOutputs
            The outputs by name, in the order of :data:`OUTPUTS` (a named tuple).

        Raises
        ------
        InputError
            If an input is NaN or infinite (the message names it).
        """
        if check:
            check_finite(INPUT_NAMES, inputs, NAME)
        if self.robust:
            return robust_mode.evaluate_robust(self, inputs)
        key = tuple(inputs[:N_LAW_INPUTS])
        delta, alpha, beta, chi1, chi2, chi3, u, v, w, q, r, theta = key
        u_c, q_c, r_c, guard = self._virtual_laws(key, 0.0)
        cu, cq, cr = self.channels
        if not self.started:
            cu.x_cf, cq.x_cf, cr.x_cf = u_c, q_c, r_c
        # (18)-(20): the filter derivatives
        du = (u_c - cu.x_cf) / cu.kappa
        dq = (q_c - cq.x_cf) / cq.kappa
        dr = (r_c - cr.x_cf) / cr.kappa
        use_nn = self.use_nn
        # (47): the sums of the network inputs, the filter derivatives added last (nn_sums)
        s1u, s2u, s1q, s2q, s1r, s2r = self._sums_in
        # (21)-(41) per channel
        e_u, S_u, th_u, rho_u, sig_u, f_u, tau_u = channel_law(cu, u, s1u + du, s2u + du * du,
                                                                use_nn)
        e_q, S_q, th_q, rho_q, sig_q, f_q, tau_q = channel_law(cq, q, s1q + dq, s2q + dq * dq,
                                                                use_nn)
        e_r, S_r, th_r, rho_r, sig_r, f_r, tau_r = channel_law(cr, r, s1r + dr, s2r + dr * dr,
                                                                use_nn)
        self._last = ((u_c, e_u, S_u, th_u, rho_u, sig_u), (q_c, e_q, S_q, th_q, rho_q, sig_q),
                      (r_c, e_r, S_r, th_r, rho_r, sig_r))
        # tuple.__new__, as the named tuple's own __new__ makes it (one C call where compiled)
        return tuple.__new__(ControllerOutputs, (
            tau_u, tau_q, tau_r,
            u_c, cu.x_cf, du, e_u, S_u, cu.lam, cu.k, f_u,
            q_c, cq.x_cf, dq, e_q, S_q, cq.lam, cq.k, f_q,
            r_c, cr.x_cf, dr, e_r, S_r, cr.lam, cr.k, f_r,
            tau_u, tau_q, tau_r, cu.W_norm, cq.W_norm, cr.W_norm, guard, 0))

    def advance(self, h: float) -> None:
        """Move the state from the current instant to the next one, ``h`` later.

        Uses the pieces of the last :meth:`evaluate` (the inputs held over the step).

        Raises
        ------
        InputError
            If ``h`` is not positive or :meth:`evaluate` was not called.
        OutputError
            If the step would make a state non-finite (it overflowed; every state is an
            output or part of one: x_cf, lambda_hat, k_hat, W_norm, the integral in S). The
            message names that output; the state stays at the last good instant.
        """
        chans = self.channels
        cu, cq, cr = chans
        saved = ((cu.x_cf, cu.integral, cu.lam, cu.k, cu.W_norm, cu.net.weights),
                 (cq.x_cf, cq.integral, cq.lam, cq.k, cq.W_norm, cq.net.weights),
                 (cr.x_cf, cr.integral, cr.lam, cr.k, cr.W_norm, cr.net.weights))
        last, started, lp = self._last, self.started, self.tau_u_lp
        robust = self.robust  # the fallback and the delivery model move in the robust mode only
        fb = self.fallback
        held = fb.saved() if robust else None
        delivered_prev = self.delivery.saved() if robust else None
        self._advance(h)
        # one sum: a NaN or an infinity in any state makes it non-finite
        if not math.isfinite(cu.x_cf + cu.integral + cu.lam + cu.k + cu.W_norm
                             + cq.x_cf + cq.integral + cq.lam + cq.k + cq.W_norm
                             + cr.x_cf + cr.integral + cr.lam + cr.k + cr.W_norm):
            bad = self._non_finite_state()  # "" if only the sum overflowed
            if bad:
                for ch, old in zip(chans, saved):  # back to the last good instant
                    ch.x_cf, ch.integral, ch.lam, ch.k, ch.W_norm, ch.net.weights = old
                self._last, self.started, self.tau_u_lp = last, started, lp
                if robust:
                    fb.restore(held)
                    self.delivery.restore(delivered_prev)
                raise OutputError(f"{NAME}: the step of h = {h!r} s would make {bad} "
                                  "non-finite (overflow); the state stays at the last good "
                                  "instant")

    def _non_finite_state(self) -> str:
        """The first non-finite state, named as the output that shows it."""
        for i, ch in zip(CHANNELS, self.channels):
            for name, value in ((f"{i}_cf", ch.x_cf), (f"S_{i}", ch.integral),
                                (f"lambda_hat_{i}", ch.lam), (f"k_hat_{i}", ch.k),
                                (f"W_norm_{i}", ch.W_norm)):
                if not math.isfinite(value):
                    return f"output {name} ({value!r})"
        return ""

    def _advance(self, h: float) -> None:
        """:meth:`advance` without the finiteness check of the new state."""
        if not h > 0.0:
            raise InputError(f"{NAME}: step size h = {h!r} s must be positive")
        if self._last is None:
            raise InputError(f"{NAME}: advance() called before evaluate()")
        if self.robust:
            robust_mode.advance_robust(self, h)
            return
        adapt = bool(self.p.adaptation_enabled)
        use_nn = self.use_nn
        for ch, (xc, e, S, th, rho, sigma) in zip(self.channels, self._last):
            h_gain, kappa, gain = ch.cf_gain
            if h != h_gain or kappa != ch.kappa:  # 1 - exp(-h / kappa), once per step size
                gain = 1.0 - math.exp(-h / ch.kappa)
                ch.cf_gain = (h, ch.kappa, gain)
            ch.x_cf += gain * (xc - ch.x_cf)                                # (18)-(20), exact
            ch.integral += e * h                                            # (24)
            if adapt:
                ch.lam += h * ch.g_lambda * rho * th * S                    # (36)
                ch.k += h * ch.g_k * rho * S * S                            # (36)
                if use_nn:
                    ch.W_norm = ch.net.update(sigma, -ch.g_W * rho * S, h)  # (47), corrected
        self.started = True
        self._last = None
