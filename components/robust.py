"""Laws of the robust mode of the ANTSMC controller: (R1)-(R8) of ``docs/equations.md``.

The paper's law (Cao et al. 2020, (10)-(47)) assumes ideal actuators, exact measurements and a
perfectly sampled loop. The robust mode keeps its structure (the same virtual laws, filters,
surfaces and control law) and adds what a vehicle needs; each piece is a small pure function
here, composed by :class:`components.controller.AntsmcController`:

* (R1) command envelope: the virtual commands clipped to declared bounds, and the pitch
  envelope q_c in [-k_theta (theta_max + theta), k_theta (theta_max - theta)], a rate barrier
  that makes |theta| <= theta_max invariant for a loop that tracks q_c;
* (R2) magnitude- and rate-limited command filter, the first-order form of the constrained
  filter of command-filtered backstepping (Farrell, Polycarpou, Sharma, Dong, "Command filtered
  backstepping", IEEE TAC 54(6), 2009): the inner loop tracks the achievable command x_cf, so
  the constraint never enters the inner errors;
* (R3) actuator awareness: tau = sat(tau_demand), both output;
* (R4) anti-windup by conditional integration (clamping): while a command saturates, the NTSM
  integral stops where it would drive the demand deeper into saturation, and the adaptive laws
  stop (Farrell and Polycarpou, *Adaptive Approximation Based Control*, Wiley 2006, Sec. 7.2:
  do not adapt on the part of the error that the saturation causes);
* (R5) the rho-stall cure: rho_a = max(rho, rho_min) in the adaptive laws;
* (R6) sigma-modification (leakage) towards the initial values (Ioannou and Sun, *Robust
  Adaptive Control*, 1996, Sec. 8.4.1);
* (R7) projection onto declared bounds (Ioannou and Sun, Sec. 8.4.3; discrete form: clip
  after the update);
* (R8) a dead zone |S| <= S_dead in which nothing is learnt (noise).

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from typing import List, Sequence, Tuple


def clip(x: float, lo: float, hi: float) -> float:
    """``x`` limited to ``[lo, hi]`` (``lo <= hi``)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


def sat(x: float, limit: float) -> float:
    """Symmetric saturation to ``[-limit, limit]``; ``limit = 0`` means none (R3)."""
    if limit <= 0.0:
        return x
    return clip(x, -limit, limit)


def pitch_envelope(q_c: float, theta: float, theta_max: float, k_theta: float
                   ) -> Tuple[float, bool]:
    """Pitch-rate command inside the pitch envelope (R1).

    Parameters
    ----------
    q_c : float
        Pitch-rate command of (12) [rad/s].
    theta : float
        Pitch angle [rad].
    theta_max : float
        Envelope |theta| <= theta_max [rad], in (0, pi/2).
    k_theta : float
        Barrier gain [1/s]: at most k_theta times the remaining margin is commanded.

    Returns
    -------
    q_c : float
        ``clip(q_c, -k_theta (theta_max + theta), k_theta (theta_max - theta))`` [rad/s].
    active : bool
        Whether the envelope changed the command.
    """
    hi = k_theta * (theta_max - theta)
    lo = -k_theta * (theta_max + theta)
    out = clip(q_c, lo, hi)
    return out, out != q_c


def filter_step(x_cf: float, x_c: float, h: float, kappa: float, rate_max: float) -> float:
    """One sample period of the rate-limited first-order command filter (R2).

    Exact for kappa x_cf_dot + x_cf = x_c with x_c held (18)-(20); the increment is then
    limited to ``rate_max * h`` (``rate_max = 0``: no limit).

    Parameters
    ----------
    x_cf : float
        Filter state at the start of the period.
    x_c : float
        Command (already inside its magnitude bounds), held over the period.
    h : float
        Sample period [s].
    kappa : float
        Time constant [s].
    rate_max : float
        Largest |x_cf_dot| [unit of x per s]; 0 for none.

    Returns
    -------
    float
        x_cf at the end of the period.
    """
    dx = (1.0 - math.exp(-h / kappa)) * (x_c - x_cf)
    if rate_max > 0.0:
        dx = sat(dx, rate_max * h)
    return x_cf + dx


def filter_rate(x_cf: float, x_c: float, kappa: float, rate_max: float) -> float:
    """x_cf_dot of the rate-limited filter (R2): sat((x_c - x_cf) / kappa, rate_max)."""
    return sat((x_c - x_cf) / kappa, rate_max)


def integral_step(integral: float, e: float, h: float, tau_demand: float, limit: float,
                  anti_windup: bool) -> Tuple[float, bool]:
    """Forward-Euler step of int(e) of (24) with conditional integration (R4).

    The control law (41) contains -k S - lambda tanh(gamma S), so the demand grows with -S,
    and S grows with the integral. While ``|tau_demand| > limit`` the integral is held if the
    step would push the demand further out, i.e. if ``e * tau_demand < 0``.

    Returns
    -------
    integral : float
        The new value.
    held : bool
        Whether the integration was held.
    """
    if anti_windup and 0.0 < limit < abs(tau_demand) and e * tau_demand < 0.0:
        return integral, True
    return integral + e * h, False


def adapt_gain(value: float, rate: float, drive: float, h: float, leak: float, initial: float,
               low: float, high: float) -> float:
    """One step of an adaptive gain with leakage (R6) and projection (R7).

    value += h (rate * drive - leak (value - initial)), then clipped to ``[low, high]``
    (``high = 0``: no upper bound).

    Parameters
    ----------
    value : float
        Current estimate (lambda_hat or k_hat of (36)).
    rate : float
        Adaptation rate (gamma_lambda or gamma_k).
    drive : float
        The driving term of (36): rho_a tanh(gamma S) S or rho_a S^2.
    h : float
        Sample period [s].
    leak : float
        sigma of the sigma-modification [1/s].
    initial : float
        Value the leakage pulls towards.
    low, high : float
        Projection bounds.
    """
    value += h * (rate * drive - leak * (value - initial))
    if value < low:
        value = low
    if high > 0.0 and value > high:
        value = high
    return value


def adapt_weights(weights: Sequence[float], sigma: Sequence[float], gain: float, h: float,
                  leak: float, initial: float, bound: float) -> List[float]:
    """One step of the weight law (47) with leakage (R6) and projection (R7).

    W_j += h (gain sigma_j - leak (W_j - W_0)), then |W_j| <= bound (``bound = 0``: none);
    ``gain = -gamma_W rho_a S`` for (47) corrected.
    """
    hg, hl = h * gain, h * leak
    out = [w + hg * s - hl * (w - initial) for w, s in zip(weights, sigma)]
    if bound > 0.0:
        out = [clip(w, -bound, bound) for w in out]
    return out


def rho_adapt(rho: float, rho_min: float) -> float:
    """rho_a = max(rho, rho_min), the factor of the adaptive laws in the robust mode (R5)."""
    return rho if rho >= rho_min else rho_min
