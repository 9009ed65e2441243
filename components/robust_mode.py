"""The robust mode of the ANTSMC controller, composed: (R1)-(R11) of ``docs/equations.md``.

The paper's law (the pieces of :mod:`components.antsmc_law`) with the robust mode's laws of
:mod:`components.robust` around it: the command envelope (R1), the rate-limited filters
(R2), saturation awareness (R3), anti-windup and the adaptive-law safeguards (R4)-(R8), the
backing detector and its turn bias (R9) (:func:`evaluate_robust`, :func:`advance_robust`),
and what the controller derives from the vehicle it is told of: guidance gains from the
loop's lags (R10) and the speed envelope from thrust and drag (R11)
(:func:`derive_from_vehicle`, :func:`with_vehicle_facts`, also used by the PID and SMC
baselines); at run time, from the estimator's diagnostics: the gains bounded by the estimate's
noise (R10') (:func:`noise_rates`, :func:`guidance_gains`) and the fallback while the estimate
is not valid, (R12) the hold and (R13) the hand-back (:mod:`components.fallback`).
:class:`components.controller.AntsmcController` calls these in mode 1.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Dict, Iterable, List, Sequence, Tuple

from . import robust as rb
from .antsmc_law import channel_law, nn_sums
from .fallback import FLAG_HOLD
from .variables import ParameterError

__all__ = ["advance_robust", "derive_from_vehicle", "evaluate_robust", "explicit_values",
           "guidance_gains", "noise_rates", "with_vehicle_facts"]


def explicit_values(p: Any, names: Iterable[str], starts: Dict[str, Any]) -> Tuple[str, ...]:
    """The parameters of ``names`` whose value in ``p`` is not their declared start value.

    What the derivations keep (issue #30): a host that sets every parameter to its start
    value (as GUI tools and exporters do) gets the controller a host that sets none gets, and
    the result depends on the values only. With ``p.derive`` false, every name counts as
    explicit (nothing is derived: every value as given).

    Parameters
    ----------
    p : namespace
        Validated parameters.
    names : iterable of str
        The parameters a host or a scenario set.
    starts : dict
        Name -> the declared start value.
    """
    if not getattr(p, "derive", True):
        return tuple(starts)
    return tuple(n for n in names if n in starts and getattr(p, n) != starts[n])

#: envelope bit: a guidance gain lowered by the estimate's noise at this instant (R10')
FLAG_NOISE = 4096
#: envelope bit: an actuator does not deliver what the controller expects of it (R4'')
FLAG_SHORT = 8192


def noise_rates(p: Any, explicit: Iterable[str] = ()) -> Tuple[float, float, float]:
    """The drift rates (R10') weighs against sd_delta, sd_beta, sd_alpha.

    Parameters
    ----------
    p : namespace
        Validated parameters (``noise_rate_delta`` [m/s], ``noise_rate_bearing`` [rad/s]).
    explicit : iterable of str
        Names the user set: an explicit k_delta, k_beta or k_alpha is kept as it is (its rate
        is 0, no bound).

    Returns
    -------
    tuple of float
        Rates for (k_delta, k_beta, k_alpha), in the order of (10), (12), (14).
    """
    given = set(explicit)
    rates = (p.noise_rate_delta, p.noise_rate_bearing, p.noise_rate_bearing)
    return tuple(0.0 if name in given else float(c)
                 for name, c in zip(("k_delta", "k_beta", "k_alpha"), rates))  # type: ignore


def guidance_gains(p: Any, rates: Sequence[float], sd_delta: float, sd_alpha: float,
                   sd_beta: float) -> Tuple[Tuple[float, float, float], bool]:
    """(k_delta, k_beta, k_alpha) in use at this instant (R10'), and whether one was lowered.

    Each is :func:`components.robust.noise_limited_gain` of the parameter's value (the
    default, or (R10)'s, the upper bound) with the std of its estimate; with sd = 0 the
    parameters' values themselves.
    """
    k = (p.k_delta, p.k_beta, p.k_alpha)
    if sd_delta == 0.0 and sd_alpha == 0.0 and sd_beta == 0.0:
        return k, False
    out = (rb.noise_limited_gain(k[0], sd_delta, rates[0]),                 # (R10')
           rb.noise_limited_gain(k[1], sd_beta, rates[1]),
           rb.noise_limited_gain(k[2], sd_alpha, rates[2]))
    return out, out != k


def derive_from_vehicle(p: Any, explicit: Iterable[str] = ()) -> Dict[str, float]:
    """The values (R10), (R10''), (R11) give the :data:`DERIVED_PARAMETERS` not set explicitly.

    (R10): with a declared lag (``T_act``, ``T_meas``, ``T_delay``), each of k_delta, k_beta,
    k_alpha becomes min(its value, k_lag), k_lag from
    :func:`components.robust.lag_limited_gain` (never above the value it replaces).
    (R11): with a declared drag (``X_u``, ``X_uu``) and thrust limit ``tau_u_max``,
    u_c_max becomes U_max of :func:`components.robust.top_speed`.
    (R10''): with a declared actuator lag ``T_act``, the ANTSMC's linear-gain floor k_min_i of
    each inner loop (u, q, r) becomes max(its value, M_i tan(phi_lag) / T_act)
    (:func:`components.robust.inner_gain_floor`: the inner loop as fast as the lag allows
    with the outer loop's phase budget, never slower than the value it replaces), and its
    bound k_max_i is scaled by the same factor (the adaptation keeps its range). A k_min_i or
    k_max_i set explicitly is kept. The PID and SMC baselines have no k_min_i: their inner
    loops are their own tuning.

    Parameters
    ----------
    p : namespace
        Validated parameters (:func:`components.controller.make_controller_params`).
    explicit : iterable of str
        Names the user set; they keep their values (an explicit parameter overrides).

    Returns
    -------
    dict
        Name -> derived value, only for the parameters that change (empty if no fact is
        declared).
    """
    given = set(explicit)
    out: Dict[str, float] = {}
    k_lag = rb.lag_limited_gain(p.T_act, 0.5 * p.T_meas + p.T_delay, p.phi_lag)
    for name in ("k_delta", "k_beta", "k_alpha"):
        if name not in given and k_lag < getattr(p, name):
            out[name] = k_lag
    u_max = rb.top_speed(p.tau_u_max, p.X_u, p.X_uu)
    if "u_c_max" not in given and math.isfinite(u_max):
        out["u_c_max"] = u_max
    if hasattr(p, "k_min_u"):                                # the ANTSMC's inner loops
        for i in ("u", "q", "r"):
            k_min, k_max = getattr(p, f"k_min_{i}"), getattr(p, f"k_max_{i}")
            k = rb.inner_gain_floor(getattr(p, f"M_{i}"), p.T_act, p.phi_lag)     # (R10'')
            if f"k_min_{i}" in given or k <= k_min:
                continue
            out[f"k_min_{i}"] = k
            if f"k_max_{i}" not in given and k_max > 0.0:
                out[f"k_max_{i}"] = k_max * k / k_min if k_min > 0.0 else max(k_max, k)
    return out


def with_vehicle_facts(p: Any, explicit: Iterable[str], check: Any
                       ) -> Tuple[Any, Dict[str, float]]:
    """``p`` with :func:`derive_from_vehicle` applied (a new namespace; ``p`` is unchanged).

    Parameters
    ----------
    p : namespace
        Validated parameters.
    explicit : iterable of str
        Names the user set (kept).
    check : callable
        Cross-parameter check run again on the result (the controller's ``check_params``),
        so that a derived u_c_max below u_c_min is a :class:`ParameterError` naming both.

    Returns
    -------
    (namespace, dict)
        The parameters in use and the derived values.
    """
    derived = derive_from_vehicle(p, explicit)
    if not derived:
        return p, derived
    out = SimpleNamespace(**vars(p))
    for name, value in derived.items():
        setattr(out, name, value)
    try:
        check(out)
    except ParameterError as exc:
        raise ParameterError(f"{exc}, with the values derived from the declared vehicle "
                             f"(R10), (R11): {derived}") from None
    return out, derived


def evaluate_robust(ctrl: Any, inputs: Sequence[float]) -> Tuple[Any, ...]:
    """``ctrl.evaluate`` in the robust mode: (10)-(41) with (R1)-(R3) and (R9).

    ``ctrl`` is the :class:`components.controller.AntsmcController` whose state is used (its
    channels, filters and caches); the outputs in the order of its ``OUTPUTS``.
    """
    p = ctrl.p
    key = tuple(inputs[:12])
    delta, alpha, beta, chi1, chi2, chi3, u, v, w, q, r, theta = key
    est_valid, sd_delta, sd_alpha, sd_beta = (inputs[12:16] if len(inputs) > 12
                                              else (1.0, 0.0, 0.0, 0.0))
    backing = ctrl.tau_u_lp < -p.backing_tau                   # (R9)
    alpha_d = p.turn_bias if backing else 0.0
    lowered = False

    def guidance() -> Tuple[float, float, float, int]:
        nonlocal lowered
        gains, lowered = guidance_gains(p, ctrl.noise_rates, sd_delta, sd_alpha,
                                        sd_beta)                     # (R10')
        return ctrl._virtual_laws(key, alpha_d, gains)               # (10)-(14)

    u_c0, q_c0, r_c0, guard, flags, ctrl._frozen = ctrl.fallback.commands(
        guidance, est_valid, u, w, r, theta)                          # (R12), (R13)
    if alpha_d and flags != FLAG_HOLD:
        flags |= 256
    if lowered:
        flags |= FLAG_NOISE
    # (R1) command envelope, pitch envelope first
    q_c, active = rb.pitch_envelope(q_c0, theta, p.theta_max - p.theta_margin, p.k_theta)
    if active:
        flags |= 64
    u_c = rb.clip(u_c0, p.u_c_min, p.u_c_max)
    q_c = rb.sat(q_c, p.q_c_max)
    r_c = rb.sat(r_c0, p.r_c_max)
    for bit, a, b in ((8, u_c, u_c0), (16, q_c, q_c0), (32, r_c, r_c0)):
        if a != b and not (bit == 16 and active):
            flags |= bit
    commands = (u_c, q_c, r_c)
    measured = (u, q, r)
    if not ctrl.started:
        for ch, xc in zip(ctrl.channels, commands):
            ch.x_cf = xc
    cf_dot = []
    for ch, xc in zip(ctrl.channels, commands):
        rate = rb.filter_rate(ch.x_cf, xc, ch.kappa, ch.rate_max)   # (R2)
        if ch.rate_max > 0.0 and abs(rate) >= ch.rate_max:
            flags |= 128
        cf_dot.append(rate)
    sums = nn_sums(ctrl._sums_in, cf_dot[0], cf_dot[1], cf_dot[2])  # (47)
    nn_inputs = ((sums[0], sums[1]), (sums[2], sums[3]), (sums[4], sums[5]))
    use_nn = ctrl.use_nn
    taus: List[float] = []
    demands: List[float] = []
    per_channel: List[Any] = []
    pieces = []
    for j, (ch, xc, xm, xdot, xin) in enumerate(
            zip(ctrl.channels, commands, measured, cf_dot, nn_inputs)):
        e, S, th, rho, sigma, f_hat, demand = channel_law(ch, xm, xin[0], xin[1],
                                                           use_nn)  # (21)-(41)
        tau = rb.sat(demand, ch.tau_max)                        # (R3)
        if tau != demand:
            flags |= 1 << j
        taus.append(tau)
        demands.append(demand)
        per_channel += (xc, ch.x_cf, xdot, e, S, ch.lam, ch.k, f_hat)
        pieces.append((xc, e, S, th, rho, sigma, demand))
    if ctrl.delivery.mode and len(inputs) > 16 and ctrl.delivery.compare(inputs[16:19]):
        flags |= FLAG_SHORT                                         # (R4'')
    ctrl._last = pieces
    extras = tuple(demands) + tuple(ch.W_norm for ch in ctrl.channels)
    taus += per_channel
    return ctrl.outputs_type._make(tuple(taus) + extras + (guard, flags))

def advance_robust(ctrl: Any, h: float) -> None:
    """``ctrl.advance`` in the robust mode: (18)-(20), (24), (36), (47) with (R2), (R4)-(R9)."""
    p = ctrl.p
    adapt = bool(p.adaptation_enabled)
    use_nn = ctrl.use_nn
    aw = bool(p.anti_windup)
    leak = p.sigma_leak
    tau_u = rb.sat(ctrl._last[0][6], ctrl.channels[0].tau_max)   # thrust held over h
    ctrl.tau_u_lp += (1.0 - math.exp(-h / p.backing_T)) * (tau_u - ctrl.tau_u_lp)  # (R9)
    frozen = ctrl._frozen
    ctrl.fallback.advance(h)                                                   # (R12), (R13)
    dm = ctrl.delivery if ctrl.delivery.mode else None
    if dm is not None:  # the saturated commands held over the step (R3)
        sent = [rb.sat(piece[6], ch.tau_max) for piece, ch in zip(ctrl._last, ctrl.channels)]
        dm.judge(sent)                                                         # (R4'')
    for i, (ch, (xc, e, S, th, rho, sigma, demand)) in enumerate(zip(ctrl.channels,
                                                                      ctrl._last)):
        ch.x_cf = rb.filter_step(ch.x_cf, xc, h, ch.kappa, ch.rate_max)        # (R2)
        if frozen:  # (R13): no integration, no learning in the hold and the hand-back
            continue
        if not (aw and rb.delivery_hold(dm, i, e, demand)):                    # (R4'')
            ch.integral = rb.integral_step(ch.integral, e, h, demand, ch.tau_max,
                                           aw)[0]                              # (24), (R4)
        if not adapt:
            continue
        saturated = 0.0 < ch.tau_max < abs(demand) or (dm is not None and dm.short[i])
        learn = not (aw and saturated) and abs(S) > ch.S_dead                  # (R4), (R8)
        rho_a = rb.rho_adapt(rho, ch.rho_min) if learn else 0.0               # (R5)
        # (36) with (R6), (R7)
        ch.lam = rb.adapt_gain(ch.lam, ch.g_lambda, rho_a * th * S, h, leak, ch.lam0,
                               ch.lam_min, ch.lam_max)
        ch.k = rb.adapt_gain(ch.k, ch.g_k, rho_a * S * S, h, leak, ch.k0, ch.k_min,
                             ch.k_max)
        if use_nn:  # (47) with (R6), (R7)
            ch.net.weights = rb.adapt_weights(ch.net.weights, sigma, -ch.g_W * rho_a * S,
                                              h, p.sigma_leak_W, ch.W0, ch.W_max)
            ch.W_norm = ch.net.weight_norm()
    if dm is not None:
        dm.advance(sent, h)
    ctrl.started = True
    ctrl._last = None
