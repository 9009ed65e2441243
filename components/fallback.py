"""The controllers' loss-of-estimate fallback: (R12) the hold and (R13) the hand-back.

A target estimator (``docs/estimator.md``) keeps predicting when the measurements stop or stop
making sense; its ``valid`` output says so, and the controllers take it as ``est_valid``. A
controller that keeps chasing the prediction chases a ghost (measured: with one sample and
the target moving on, the estimate dead-reckons while the true range grows to 86 m). While
``est_valid < 0.5`` the robust mode of :class:`components.controller.AntsmcController` and the
baselines (:mod:`components.baselines`) do not use delta, alpha, beta, chi at all; they hold:

* (R12) once ``est_valid < 0.5`` has lasted ``T_confirm`` (a debounce: the windowed NIS test
  fails a few instants at a time by chance, and for 2-3 s after a manoeuvre's restart, and
  the vehicle should not stop tracking for that; a lost target stays invalid): u_c = u_safe (a
  declared safe speed, enough for fin authority; 0: no thrust demanded against the surge);
  the heading of the instant the hold began, r_c = -k_hold dpsi; and its depth, by the
  lookahead law of line-of-sight depth guidance, theta_d = atan(dz / L_hold),
  q_c = k_hold (theta_d - theta); dpsi and dz are the heading and depth changes since that
  instant, integrated from the controller's own inputs, dpsi_dot = r / cos(theta) and
  dz_dot = -u sin(theta) + w cos(theta) of (1) (zeta positive down, so a deeper vehicle
  pitches nose up). Heading and depth autopilots and LOS guidance with a lookahead
  distance: Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2nd ed.,
  Wiley 2021 (guidance and motion-control chapters); a "hold / loiter" safe state on loss
  of the tracked object is the usual supervisor's answer on AUVs.
* (R13) when ``est_valid`` returns, the commands go from the hold back to the guidance
  linearly over ``T_handback``: x_c = x_hold + b (x_guidance - x_hold), b_dot = 1 / T_handback
  (bumpless transfer; the rate-limited filters (R2) smooth what is left). While b < 1 (the
  hold and the hand-back) every integrator and adaptive law of the inner loops is frozen: the
  NTSM integral, lambda_hat, k_hat and the network's weights (ANTSMC), the integral of the
  PID and of the SMC surface (no windup: Astrom and Hagglund, *Advanced PID Control*, ISA 2006,
  Sec. 3.5; nothing is learnt from a loop that does not track the target: Farrell and
  Polycarpou, *Adaptive Approximation Based Control*, Wiley 2006, Sec. 7.2); the network's
  estimate keeps entering the law with its frozen weights.

With ``est_valid >= 0.5`` at every instant (its default, 1) nothing here runs: the commands
are the guidance's, bit for bit. Sampled-data semantics as the controllers':
:meth:`Fallback.commands` at an instant does not change the state; :meth:`Fallback.advance`
moves it over the step with the inputs of the last evaluation held (forward Euler).

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Tuple

__all__ = ["FLAG_HANDBACK", "FLAG_HOLD", "Fallback", "hold_commands"]

#: bits of the controllers' ``envelope`` output
FLAG_HOLD = 1024       # (R12): est_valid < 0.5, the hold's commands
FLAG_HANDBACK = 2048   # (R13): the hand-back ramp, 0 < b < 1

Commands = Tuple[float, float, float]


def hold_commands(u_safe: float, k_hold: float, L_hold: float, dpsi: float, dz: float,
                  theta: float) -> Commands:
    """(u_c, q_c, r_c) of the hold (R12), before the envelope (R1).

    Parameters
    ----------
    u_safe : float
        Declared safe surge speed [m/s].
    k_hold : float
        Gain of the heading and pitch holds [1/s].
    L_hold : float
        Lookahead distance of the depth hold [m] (> 0).
    dpsi : float
        Heading change since the hold began [rad].
    dz : float
        Depth change since the hold began [m] (positive: deeper).
    theta : float
        Pitch angle [rad].

    Returns
    -------
    tuple of float
        u_c [m/s], q_c [rad/s], r_c [rad/s].
    """
    theta_d = math.atan(dz / L_hold)                                     # (R12)
    return u_safe, k_hold * (theta_d - theta), -k_hold * dpsi


class Fallback:
    """State of the fallback (R12), (R13) of one controller.

    Parameters
    ----------
    p : namespace
        The controller's validated parameters (``fallback``, ``u_safe``, ``k_hold``,
        ``L_hold``, ``T_confirm``, ``T_handback``).
    """

    def __init__(self, p: Any) -> None:
        self.enabled = int(p.fallback) == 1
        self.u_safe = float(p.u_safe)
        self.k_hold = float(p.k_hold)
        self.L_hold = float(p.L_hold)
        self.T_handback = float(p.T_handback)
        self.T_confirm = float(p.T_confirm)
        self.invalid_for = 0.0  # how long est_valid has been < 0.5 before this instant [s]
        self.blend = 1.0   # b of (R13): 1 the guidance alone, 0 the hold alone
        self.dpsi = 0.0    # heading change since the hold began [rad]
        self.dz = 0.0      # depth change since the hold began [m]
        # what the last evaluation saw: holding, invalid, u, w, r, theta (for advance)
        self._pending: Tuple[bool, bool, float, float, float, float] = (
            False, False, 0.0, 0.0, 0.0, 0.0)

    def commands(self, guidance: Callable[[], Tuple[float, float, float, int]],
                 est_valid: float, u: float, w: float, r: float, theta: float
                 ) -> Tuple[float, float, float, int, int, bool]:
        """The commands at this instant: the guidance's, the hold's, or the blend of both.

        Parameters
        ----------
        guidance : callable
            Returns (u_c, q_c, r_c, guard) of (10)-(14); not called while holding (b = 0),
            so that the commands do not depend on delta, alpha, beta, chi there.
        est_valid : float
            The estimator's validity (< 0.5: hold).
        u, w : float
            Surge and heave velocity over ground [m/s].
        r : float
            Yaw rate [rad/s].
        theta : float
            Pitch angle [rad].

        Returns
        -------
        tuple
            u_c, q_c, r_c (before the envelope), the guard flags of (10)-(14) (0 while
            holding), the envelope flags of (R12), (R13), and whether the inner loops'
            integrators and adaptive laws are frozen over the coming step.
        """
        invalid = self.enabled and est_valid < 0.5
        # (R12): the hold begins once the estimate has been invalid for T_confirm
        holding = invalid and self.invalid_for >= self.T_confirm - 1e-9 * max(1.0,
                                                                              self.T_confirm)
        self._pending = (holding, invalid, u, w, r, theta)
        b = 0.0 if holding else self.blend
        if b >= 1.0:
            u_c, q_c, r_c, guard = guidance()
            return u_c, q_c, r_c, guard, 0, False
        engaged = self.blend < 1.0  # the hold began before this instant: its references
        hold = hold_commands(self.u_safe, self.k_hold, self.L_hold,
                             self.dpsi if engaged else 0.0, self.dz if engaged else 0.0,
                             theta)
        if b <= 0.0:  # holding, or the first instant of the hand-back
            return hold + (0, FLAG_HOLD if holding else FLAG_HANDBACK, True)
        g = guidance()
        u_c, q_c, r_c = (xh + b * (xg - xh) for xh, xg in zip(hold, g[:3]))  # (R13)
        return u_c, q_c, r_c, g[3], FLAG_HANDBACK, True

    def saved(self) -> Tuple[float, float, float, float]:
        """The state :meth:`advance` moves (for a controller's roll-back of a failed step)."""
        return (self.invalid_for, self.blend, self.dpsi, self.dz)

    def restore(self, state: Tuple[float, float, float, float]) -> None:
        """Back to a state of :meth:`saved`."""
        self.invalid_for, self.blend, self.dpsi, self.dz = state

    def advance(self, h: float) -> None:
        """Move the hold's references and the hand-back ramp over ``h`` (R12), (R13)."""
        holding, invalid, u, w, r, theta = self._pending
        self.invalid_for = self.invalid_for + h if invalid else 0.0
        if not holding and self.blend >= 1.0:
            return
        if self.blend >= 1.0:  # the hold begins at this instant: references from here
            self.dpsi = self.dz = 0.0
        self.dpsi += h * r / math.cos(theta)                                 # (1)
        self.dz += h * (w * math.cos(theta) - u * math.sin(theta))           # (1)
        if holding:
            self.blend = 0.0
        elif self.T_handback > 0.0:
            self.blend = min(1.0, self.blend + h / self.T_handback)          # (R13)
        else:
            self.blend = 1.0
