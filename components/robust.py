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
* (R8) a dead zone |S| <= S_dead in which nothing is learnt (noise);
* (R10) guidance gains from the loop's lags: the largest outer-loop gain k whose crossover
  (at about k rad/s) keeps the actuator's and the measurement's phase lag within a budget,
  atan(k T_act) + k (T_meas / 2 + T_delay) <= phi_lag (a first-order lag T gives atan(w T),
  a delay D gives w D and a sample-and-hold of period T_s acts as a delay of T_s / 2;
  Astrom and Murray, *Feedback Systems*, 2nd ed., 2021, Sec. 10.3 and 11.4 on phase margin
  and time delay; Franklin, Powell and Workman, *Digital Control of Dynamic Systems*, 3rd ed.,
  1998, Sec. 4.5 on the hold);
* (R10') the guidance gains from the estimate's noise: k <- k / sqrt(1 + (k sd / c)^2),
  sd the run-time std of the estimated range or bearing, c a declared drift rate: a first-order
  loop x_dot = -k (x + n) + d that follows a random-walk drift d (density q) through a noise n
  (density R = sd^2 T_n) has the mean-square error q / (2 k) + k R / 2, smallest at
  k* = sqrt(q / R) = c / sd, c = sqrt(q / T_n) (the scalar steady-state Kalman gain; Anderson
  and Moore, *Optimal Filtering*, Prentice Hall 1979; the noise part sd sqrt(k T_n / 2) is the
  noise bandwidth k / 2 of the loop); the 2-norm of the two bounds keeps the gain below both;
* (R11) the speed envelope from the thrust: u_c_max = U_max, the steady surge speed at which
  the thrust limit equals the declared drag, -X_u U - X_uu U |U| = tau_u_max.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from typing import Any, List, Optional, Sequence, Tuple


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


#: (R4''): steps in a row an actuator must be found off before it counts as not delivering
#: (a Gauss-Seidel master's second evaluation can mislead the rule for a step; a stuck
#: actuator stays stuck)
CONFIRM_STEPS = 3


class DeliveryModel:
    """(R4''): whether each actuator delivers what its commands ask of it.

    The controller's own model of its actuators, with no state of its own to drift: at each
    comparison the force an actuator reports (``tau_*_del``) is checked against the motion
    the commands call for since the last step, from the force it reported then, d_prev:

    * ``mode`` 1 (the plant's delivered ``tau_*_act``, after the declared lag ``T_act``): a
      healthy actuator moves by g (c - d_prev) over a step, g = 1 - exp(-h / T_act), towards
      the saturated command c; it falls short when it moved by at most a tenth of that while
      every recent command (the last step's and this one's) is farther than tol from it: a
      stuck actuator does not move at all, a lowered limit holds it at the limit;
    * ``mode`` 2 (the steady-state forces an allocation expects, its ``tau_*_ach``; also mode
      1 with T_act = 0): the reported force should be the command; it falls short when it is
      farther than tol + 0.2 |c| from every recent command.

    A channel counts as not delivering once the rule has found it off :data:`CONFIRM_STEPS`
    steps in a row. The judgement is made once per step (:meth:`judge`), on the reports of the
    evaluation of that step and of the step before: one step apart whether the master is Jacobi
    (the plant's outputs of this instant) or Gauss-Seidel (those of the end of the coming step,
    the plant stepped first). The rules compare with every recent command, never with one
    remembered value: a Gauss-Seidel master evaluates the controller a second time in its step,
    with the inputs one step later, and the command it sent can differ from the one the
    controller remembers by several per cent (measured: 4 N of 73 N while backing). tol is
    ``tol`` times max(1, tau_i_max). A channel that falls short (a stuck fin, a lost thruster,
    fins without flow) has its integral held while integrating would push the demand further
    from what is delivered, and its adaptation stopped (:func:`delivery_hold`), as (R4) does at
    a limit. ``mode`` 0: off.
    """

    def __init__(self, mode: int, T_act: float, tol: float, limits: Sequence[float]) -> None:
        self.mode = int(mode)
        self.T_act = float(T_act)
        self.tols = tuple(float(tol) * max(1.0, float(lim)) for lim in limits)
        self.short = [False, False, False]  # at the last judgement: not delivering
        self.count = [0, 0, 0]              # steps in a row the rule found it off
        self.delivered = [0.0, 0.0, 0.0]  # what they reported at the last comparison
        self.prev: Optional[Tuple[float, Tuple[float, ...], Tuple[float, ...]]] = None
        # (h, d_prev, c_prev) of the last step: the reports and the commands then

    @classmethod
    def of(cls, p: Any) -> DeliveryModel:
        """The model a controller's validated parameters ``p`` declare.

        From delivered_feedback, T_act, delivered_tol, tau_u_max, tau_q_max, tau_r_max.
        """
        return cls(p.delivered_feedback, p.T_act, p.delivered_tol,
                   (p.tau_u_max, p.tau_q_max, p.tau_r_max))

    def saved(self) -> Any:
        """What :meth:`judge` and :meth:`advance` move (for a roll-back of a failed step)."""
        return (self.prev, list(self.short), list(self.count))

    def restore(self, state: Any) -> None:
        """Back to a state of :meth:`saved`."""
        self.prev, self.short, self.count = state

    def compare(self, delivered: Sequence[float]) -> bool:
        """Record the reported forces of this evaluation.

        Returns whether a channel fell short at the last step (the judgement is made once
        per step, in :meth:`judge`).
        """
        self.delivered = [float(d) for d in delivered]
        return any(self.short)

    def judge(self, taus: Sequence[float]) -> None:
        """At a step: which channels fall short.

        From the reports of this step's evaluation and of the last step's (one step apart in
        either master scheme).
        """
        prev = self.prev
        if prev is None:
            return
        h, d_prev, c_prev = prev
        lag = self.mode == 1 and self.T_act > 0.0
        g = 1.0 - math.exp(-h / self.T_act) if lag else 1.0
        for i in range(3):
            d, tol = self.delivered[i], self.tols[i]
            asked = (c_prev[i], float(taus[i]))   # the commands of the last step and of now
            if lag:   # it barely moved although every recent command is far from it
                moved = abs(d - d_prev[i])
                off = all(abs(c - d_prev[i]) > tol and moved <= 0.1 * g * abs(c - d_prev[i])
                          for c in asked)
            else:     # it is far from every recent command
                off = all(abs(d - c) > tol + 0.2 * abs(c) for c in asked)
            self.count[i] = self.count[i] + 1 if off else 0
            self.short[i] = self.count[i] >= CONFIRM_STEPS

    def advance(self, taus: Sequence[float], h: float) -> None:
        """Remember this step's reports and the saturated commands held over ``h``."""
        self.prev = (float(h), tuple(self.delivered), tuple(float(t) for t in taus))


def delivery_hold(model: Optional[DeliveryModel], i: int, e: float, demand: float) -> bool:
    """(R4''): whether to hold channel i's integral over the coming step.

    Its actuator is not delivering, and integrating ``e`` would push the demand further from
    what it delivers (e (demand - delivered) < 0, the sign rule of (R4) with the limit
    replaced by the delivered force).
    """
    if model is None or not model.mode or not model.short[i]:
        return False
    return e * (demand - model.delivered[i]) < 0.0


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


def lag_limited_gain(T_act: float, delay: float, phi_lag: float) -> float:
    """The largest outer-loop gain k [1/s] the loop's lags allow (R10).

    Solves ``atan(k T_act) + k delay = phi_lag`` for k (the left side grows with k): at the
    outer loop's crossover, about k rad/s for the first-order error dynamics
    x_dot = -k x of (10)-(14), the actuator's first-order lag and the measurement's delay
    together take at most ``phi_lag`` of the phase margin.

    Parameters
    ----------
    T_act : float
        First-order actuator lag [s] (0: none).
    delay : float
        Delay of the measurements in the loop [s]: T_meas / 2 for a sample-and-hold of period
        T_meas, plus an uncompensated latency.
    phi_lag : float
        Phase budget [rad], in (0, pi/2).

    Returns
    -------
    float
        k [1/s]; ``inf`` if there is neither lag nor delay.
    """
    if T_act <= 0.0 and delay <= 0.0:
        return math.inf
    if delay <= 0.0:
        return math.tan(phi_lag) / T_act
    if T_act <= 0.0:
        return phi_lag / delay
    lo, hi = 0.0, phi_lag / delay  # the phase at hi is at least phi_lag
    for _ in range(200):  # bisection to round-off (the function is monotone)
        mid = 0.5 * (lo + hi)
        if math.atan(mid * T_act) + mid * delay > phi_lag:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-15 * hi:
            break
    return lo


def noise_limited_gain(k: float, sd: float, rate: float) -> float:
    """The guidance gain k [1/s] with the estimate's noise counted (R10').

    ``k / sqrt(1 + (k sd / rate)^2)``: 1/k'^2 = 1/k^2 + 1/k_noise^2, k_noise = rate / sd, the
    Wiener-optimal first-order gain for an error that drifts at ``rate`` seen through an
    estimate of std ``sd``; smooth in sd, below both k and k_noise, and k itself (the same
    float) when sd = 0 or rate = 0.

    Parameters
    ----------
    k : float
        The gain without the noise [1/s] (the default, or (R10)'s).
    sd : float
        Std of the estimated range [m] or bearing [rad] at this instant (its sign is
        ignored).
    rate : float
        The declared drift rate of that error [m/s or rad/s]; 0: no bound.

    Returns
    -------
    float
        The gain in use [1/s].
    """
    if sd == 0.0 or rate <= 0.0:
        return k
    x = k * sd / rate
    return k / math.sqrt(1.0 + x * x)


def inner_gain_floor(M: float, T_act: float, phi_lag: float) -> float:
    """The inner loop's linear gain the actuator's lag allows (R10'') [tau per unit of S].

    ``M tan(phi_lag) / T_act``: the inner velocity loop i_dot = -(k / M) e behind a
    first-order actuator lag T_act has its crossover at about k / M rad/s, where the lag takes
    atan(k T_act / M) of the phase; that equals ``phi_lag``, the budget (R10) gives the outer
    loop, at k = M tan(phi_lag) / T_act. The rates the inner loops use (u, q, r) are measured
    directly, so the measurement's period and latency do not enter. Without a declared lag
    (T_act = 0) there is no floor from it: 0.

    Parameters
    ----------
    M : float
        Nominal inertia of the channel [kg or kg.m2].
    T_act : float
        First-order actuator lag [s] (0: not declared).
    phi_lag : float
        Phase budget [rad], in (0, pi/2).

    Returns
    -------
    float
        k [N/(m/s) or N.m/(rad/s)]; 0 without a declared lag.
    """
    if T_act <= 0.0:
        return 0.0
    return M * math.tan(phi_lag) / T_act


def top_speed(tau_max: float, X_u: float, X_uu: float) -> float:
    """The steady surge speed [m/s] at which the thrust limit equals the drag (R11).

    Solves ``-X_u U - X_uu U^2 = tau_max`` for U > 0 (the surge drag d_u = X_u u + X_uu u|u|
    of (2), with X_u, X_uu <= 0).

    Parameters
    ----------
    tau_max : float
        Thrust limit [N] (> 0).
    X_u : float
        Linear surge damping [kg/s] (<= 0).
    X_uu : float
        Quadratic surge drag [kg/m] (<= 0).

    Returns
    -------
    float
        U_max [m/s]; ``inf`` when there is no limit or no declared drag.
    """
    a, b = -X_uu, -X_u
    if tau_max <= 0.0 or (a <= 0.0 and b <= 0.0):
        return math.inf
    if a <= 0.0:
        return tau_max / b
    return 2.0 * tau_max / (b + math.sqrt(b * b + 4.0 * a * tau_max))  # no cancellation
