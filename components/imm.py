"""Interacting multiple model (IMM) filter of the target estimator (``model = 2``).

Two modes of the target's motion, each an extended Kalman filter of the relative state of
components/estimator.py (r = p_d - p, the target's position relative to the vehicle, and
v_d, the target's velocity, in {I}; the vehicle's own displacement subtracted as in (E1),
(E12)):

* mode 0, CV: the nearly-constant-velocity (CWNA) model (E1)-(E2), density ``q_a`` per axis,
  6 states;
* mode 1, CT: the nearly-coordinated turn in the horizontal plane with the turn rate omega
  as a state (Bar-Shalom, Li, Kirubarajan 2001 (BLK), Sec. 11.7.1-11.7.2), the vertical
  channel CV, 7 states (r, v_d, omega).

References: BLK Sec. 11.6 (the IMM: mixing, mode-matched filtering, mode probability update,
combination); H. A. P. Blom, Y. Bar-Shalom, "The interacting multiple model algorithm for
systems with Markovian switching coefficients", IEEE TAC 33(8), 1988; K. Granstrom,
P. Willett, Y. Bar-Shalom, "Systematic approach to IMM mixing for unequal dimension states",
IEEE TAES 51(4), 2015 (the augmentation of the smaller mode).

* (E13) mode switching: a continuous-time Markov chain with mean sojourn times tau_cv,
  tau_ct [s] (rates a = 1 / tau_cv of CV -> CT, b = 1 / tau_ct of CT -> CV). Over a step h the
  transition probabilities are exact, exp(Lambda h): p_cv,ct = a / (a + b) (1 - e),
  p_ct,cv = b / (a + b) (1 - e), e = exp(-(a + b) h), so the chain does not depend on the
  step (two steps of h are one of 2 h);
* (E14) mixing (BLK 11.6.6): c_j = sum_i p_ij mu_i, mu_i|j = p_ij mu_i / c_j;
  x0_j = sum_i mu_i|j x_i^(j), P0_j = sum_i mu_i|j (P_i^(j) + (x_i^(j) - x0_j)(...)^T), where
  x_i^(j) is mode i's estimate in mode j's state: the CT estimate without omega for the CV
  mode; the CV estimate augmented with omega = 0, variance sigma_omega0^2, uncorrelated, for
  the CT mode (the "prior" augmentation: what the CV mode says of the turn rate is that it
  has none, with the CT mode's prior uncertainty about it; Granstrom et al. 2015). The
  predicted mode probabilities are c_j. Mixing is done at every prediction step, so
  prediction-only steps (between the samples, during a dropout) mix too;
* (E15) CT prediction (BLK 11.7.1-4, exact for a constant omega over h), with
  A = sin(omega h) / omega, B = (1 - cos(omega h)) / omega:
  r_xi+ = r_xi + A vd_xi - B vd_eta - h v_I,xi, r_eta+ = r_eta + B vd_xi + A vd_eta - h v_I,eta,
  (vd_xi, vd_eta)+ = rotation by omega h of (vd_xi, vd_eta), r_zeta and vd_zeta as (E2),
  omega+ = omega; covariance F P F^T + Q with F the Jacobian (BLK 11.7.2; A, B and their
  omega derivatives by their series for |omega h| < 0.1, where the closed forms cancel) and
  Q = CWNA of density q_ct on each horizontal axis, q_ct_z on the vertical one, q_omega h on
  omega (omega a Wiener process of density q_omega);
* (E16) mode-matched update: each mode's EKF update (E3)-(E5) with the measurement; the
  likelihood Lambda_j = N(nu_j; 0, S_j) and mu_j = Lambda_j c_j / sum_i Lambda_i c_i
  (BLK 11.6.6-15);
* (E17) combination (BLK 11.6.6-17): x = sum_j mu_j x_j, P = sum_j mu_j (P_j + (x_j - x)(...)^T)
  in the CT state (the CV mode augmented as in (E14)); the combined innovation of a
  measurement is the moment-matched predictive density: nu = sum_j c_j nu_j,
  S = sum_j c_j (S_j + (nu_j - nu)(nu_j - nu)^T), NIS = nu^T S^-1 nu (the gate (E6) and the
  ``nis`` output use it).

The IMM state ("bank") is plain data: the list ``[mu_ct, x_cv, P_cv, x_ct, P_ct]`` (mu_ct the
CT mode probability, mu_cv = 1 - mu_ct), never changed in place once made.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from typing import Any, List, Sequence, Tuple

from . import ekf
from .variables import OutputError

Matrix = List[List[float]]
Bank = List[Any]
_SERIES = 0.1  # |omega h| below which A, B and their derivatives are evaluated by series (E15)
_LOG_2PI3 = 3.0 * math.log(2.0 * math.pi)


def transition_probabilities(tau_cv: float, tau_ct: float, h: float) -> Tuple[float, float]:
    """(E13): (p_cv,ct, p_ct,cv), the probabilities of a switch within ``h`` [s].

    Parameters
    ----------
    tau_cv, tau_ct : float
        Mean sojourn times [s] in the CV and CT modes.
    h : float
        Step [s].
    """
    a, b = 1.0 / tau_cv, 1.0 / tau_ct
    s = a + b
    one_minus_e = -math.expm1(-s * h)
    return a / s * one_minus_e, b / s * one_minus_e


def turn_coefficients(omega: float, h: float) -> Tuple[float, float, float, float, float, float]:
    """(E15): sin, cos of omega h, A = sin / omega, B = (1 - cos) / omega, dA/domega, dB/domega.

    Units: A [s], B [s], the derivatives [s2]. For |omega h| < 0.1 by their Taylor series
    (terms to (omega h)^8 and (omega h)^9: relative truncation below 1e-17), else closed.
    """
    u = omega * h
    s, c = math.sin(u), math.cos(u)
    if abs(u) < _SERIES:
        u2 = u * u
        a = h * (1.0 - u2 / 6.0 * (1.0 - u2 / 20.0 * (1.0 - u2 / 42.0 * (1.0 - u2 / 72.0))))
        b = h * u * (0.5 - u2 / 24.0 * (1.0 - u2 / 30.0 * (1.0 - u2 / 56.0 * (1.0 - u2 / 90.0))))
        h2 = h * h
        da = h2 * u * (-1.0 / 3.0 + u2 * (1.0 / 30.0 + u2 * (-1.0 / 840.0 + u2 * (
            1.0 / 45360.0 - u2 / 3991680.0))))
        db = h2 * (0.5 + u2 * (-1.0 / 8.0 + u2 * (1.0 / 144.0 + u2 * (
            -1.0 / 5760.0 + u2 / 403200.0))))
        return s, c, a, b, da, db
    a, b = s / omega, (1.0 - c) / omega
    return s, c, a, b, (h * c - a) / omega, (h * s - b) / omega


def predict_ct(x: Sequence[float], P: Matrix, v_I: Sequence[float], h: float, q_ct: float,
               q_ct_z: float, q_omega: float) -> Tuple[List[float], Matrix]:
    """(E15): the CT mode's mean and covariance ``h`` later (EKF prediction).

    Parameters
    ----------
    x : sequence of float
        (r [m], v_d [m/s], omega [rad/s]), 7 states, in {I}.
    P : list of list of float
        Its covariance.
    v_I : sequence of float
        The vehicle's velocity over the step [m/s] in {I}.
    h : float
        Step [s].
    q_ct, q_ct_z : float
        Acceleration densities [m2/s3], horizontal (per axis) and vertical.
    q_omega : float
        Turn-rate density [rad2/s3].

    Returns
    -------
    tuple
        New mean and covariance (exactly symmetric); the arguments are not changed.
    """
    vx, vy = x[3], x[4]
    s, c, a, b, da, db = turn_coefficients(x[6], h)
    vxn, vyn = c * vx - s * vy, s * vx + c * vy
    xn = [x[0] + a * vx - b * vy - h * v_I[0], x[1] + b * vx + a * vy - h * v_I[1],
          x[2] + h * (x[5] - v_I[2]), vxn, vyn, x[5], x[6]]
    # F by rows, sparse: (column, coefficient)
    f = (((0, 1.0), (3, a), (4, -b), (6, da * vx - db * vy)),
         ((1, 1.0), (3, b), (4, a), (6, db * vx + da * vy)),
         ((2, 1.0), (5, h)),
         ((3, c), (4, -s), (6, -h * vyn)),
         ((4, c), (3, s), (6, h * vxn)),
         ((5, 1.0),),
         ((6, 1.0),))
    m = [[sum(coef * P[k][j] for k, coef in row) for j in range(7)] for row in f]   # F P
    q3, q2, q1 = h * h * h / 3.0, h * h / 2.0, h
    pn = [[0.0] * 7 for _ in range(7)]
    for i in range(7):
        mi = m[i]
        for j in range(i, 7):
            pn[i][j] = sum(coef * mi[k] for k, coef in f[j])                   # (F P F^T)_ij
    for i, q in ((0, q_ct), (1, q_ct), (2, q_ct_z)):
        pn[i][i] += q * q3
        pn[i][i + 3] += q * q2
        pn[i + 3][i + 3] += q * q1
    pn[6][6] += q_omega * h
    for i in range(7):
        for j in range(i + 1, 7):
            pn[j][i] = pn[i][j]
    return xn, pn


def _merge(w0: float, x0: Sequence[float], P0: Matrix, x1: Sequence[float], P1: Matrix
           ) -> Tuple[List[float], Matrix]:
    """The moments of the mixture w0 N(x0, P0) + (1 - w0) N(x1, P1) (E14), (E17).

    x = w0 x0 + w1 x1, P = w0 P0 + w1 P1 + w0 w1 d d^T with d = x0 - x1 (the spread terms
    sum_i w_i (x_i - x)(x_i - x)^T of two components), exactly symmetric.
    """
    w1 = 1.0 - w0
    n = len(x0)
    x = [w0 * a + w1 * b for a, b in zip(x0, x1)]
    d = [a - b for a, b in zip(x0, x1)]
    ww = w0 * w1
    P = [[0.0] * n for _ in range(n)]
    for i in range(n):
        p0, p1, wd, row = P0[i], P1[i], ww * d[i], P[i]
        for j in range(i, n):
            row[j] = P[j][i] = w0 * p0[j] + w1 * p1[j] + wd * d[j]
    return x, P


def _det3(a: Matrix) -> float:
    """Determinant of a 3x3 matrix."""
    return (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))


class ImmModel:
    """The IMM's constants (made from the parameters) and its steps on a bank (plain data).

    Parameters
    ----------
    q_a : float
        CV mode's acceleration density per axis [m2/s3] (E1).
    q_ct, q_ct_z, q_omega : float
        CT mode's densities (E15): horizontal, vertical [m2/s3], turn rate [rad2/s3].
    sigma_omega0 : float
        Std of omega at initialisation, after a restart and in the augmentation (E14) [rad/s].
    tau_cv, tau_ct : float
        Mean sojourn times [s] (E13).
    mu_ct0 : float
        CT mode probability at initialisation and after a restart [1].
    omega_mix : int
        The CV mode's omega in the augmentation (E14): 0 zero with variance
        sigma_omega0^2; 1 the CT mode's own mean and variance.
    """

    def __init__(self, q_a: float, q_ct: float, q_ct_z: float, q_omega: float,
                 sigma_omega0: float, tau_cv: float, tau_ct: float, mu_ct0: float,
                 omega_mix: int = 1) -> None:
        self.q_a, self.q_ct, self.q_ct_z, self.q_omega = q_a, q_ct, q_ct_z, q_omega
        self.var_omega0 = sigma_omega0 * sigma_omega0
        self.tau_cv, self.tau_ct, self.mu_ct0 = tau_cv, tau_ct, mu_ct0
        self.own_omega = int(omega_mix) == 1

    # -- pieces ---------------------------------------------------------------------------
    def augment(self, x_cv: Sequence[float], P_cv: Matrix, x_ct: Sequence[float],
                P_ct: Matrix) -> Tuple[List[float], Matrix]:
        """(E14): the CV estimate in the CT state, omega uncorrelated with the rest.

        ``omega_mix`` 0: omega = 0 with variance sigma_omega0^2 (the prior augmentation);
        1: the CT mode's own omega mean and variance (the unbiased augmentation).
        """
        if self.own_omega:
            omega, var = x_ct[6], P_ct[6][6]
        else:
            omega, var = 0.0, self.var_omega0
        return list(x_cv) + [omega], [row + [0.0] for row in P_cv] + [[0.0] * 6 + [var]]

    def combine(self, bank: Bank) -> Tuple[List[float], Matrix]:
        """(E17): the combined mean (r, v_d, omega) and covariance (7x7) of a bank."""
        mu_ct, x_cv, P_cv, x_ct, P_ct = bank
        xa, Pa = self.augment(x_cv, P_cv, x_ct, P_ct)
        return _merge(1.0 - mu_ct, xa, Pa, x_ct, P_ct)

    # -- the cycle --------------------------------------------------------------------------
    def initial(self, z: Sequence[float], theta: float, psi: float, r_diag: Sequence[float],
                v_d: Sequence[float], sigma_v0: float, omega: float = 0.0,
                mu_ct: float = -1.0) -> Bank:
        """(E7) in both modes: r from ``z``, v_d mean ``v_d`` (sigma_v0), omega (sigma_omega0)."""
        x, P = ekf.initial_estimate(z, theta, psi, r_diag, v_d, sigma_v0)
        x_ct = list(x) + [omega]
        P_ct = [row + [0.0] for row in P] + [[0.0] * 6 + [self.var_omega0]]
        return [self.mu_ct0 if mu_ct < 0.0 else mu_ct, x, P, x_ct, P_ct]

    def restart(self, bank: Bank, z: Sequence[float], theta: float, psi: float,
                r_diag: Sequence[float], sigma_v0: float) -> Bank:
        """(E6): both modes restart from ``z``, the combined velocity mean kept; omega 0, mu_ct0."""
        x, _ = self.combine(bank)
        return self.initial(z, theta, psi, r_diag, x[3:6], sigma_v0)

    def predict(self, bank: Bank, v_I: Sequence[float], h: float) -> Bank:
        """(E13)-(E15): mixing with the step's transition probabilities, then each mode ``h`` on.

        Raises
        ------
        OutputError
            If the prediction is not finite (the message names the mode).
        """
        mu_ct, x_cv, P_cv, x_ct, P_ct = bank
        mu_cv = 1.0 - mu_ct
        p_cv_ct, p_ct_cv = transition_probabilities(self.tau_cv, self.tau_ct, h)
        c_cv = (1.0 - p_cv_ct) * mu_cv + p_ct_cv * mu_ct                        # (E14)
        c_ct = p_cv_ct * mu_cv + (1.0 - p_ct_cv) * mu_ct
        w_ct_cv = p_ct_cv * mu_ct / c_cv          # mu_ct|cv: weight of CT in CV's mixture
        w_cv_ct = p_cv_ct * mu_cv / c_ct          # mu_cv|ct
        x0_cv, P0_cv = _merge(1.0 - w_ct_cv, x_cv, P_cv, x_ct[:6], P_ct)
        xa, Pa = self.augment(x_cv, P_cv, x_ct, P_ct)
        x0_ct, P0_ct = _merge(w_cv_ct, xa, Pa, x_ct, P_ct)
        try:
            xn_cv, Pn_cv = ekf.predict(x0_cv, P0_cv, v_I, h, self.q_a)           # (E2)
            xn_ct, Pn_ct = predict_ct(x0_ct, P0_ct, v_I, h, self.q_ct, self.q_ct_z,
                                      self.q_omega)                             # (E15)
            finite = math.isfinite(sum(xn_cv) + sum(map(sum, Pn_cv)) + sum(xn_ct)
                                   + sum(map(sum, Pn_ct)))
        except OverflowError:  # h ** 3 of Q beyond the float range
            finite = False
        if not finite:
            raise OutputError(f"{ekf.NAME}: the step of h = {h!r} s would make the IMM's "
                              "estimate non-finite (E14), (E15); the state stays at the "
                              "current instant")
        return [c_ct, xn_cv, Pn_cv, xn_ct, Pn_ct]

    def innovation(self, bank: Bank, z: Sequence[float], theta: float, psi: float,
                   r_diag: Sequence[float]) -> Tuple[Tuple[float, float, float], float, Matrix,
                                                     Any, Matrix]:
        """(E16)-(E17): the combined innovation and NIS, and each mode's update pieces.

        Returns
        -------
        tuple
            (nu, nis, H_r, modes, S_inv) as :func:`components.estimator.innovation`, nu, NIS,
            S^-1 of the combined predictive density (E17), H_r at the combined position, and
            in place of P H^T the modes' (nu_j, H_r_j, P_j H_j^T, S_j^-1, log Lambda_j).
        """
        mu_ct, x_cv, P_cv, x_ct, P_ct = bank
        modes = []
        for x, P in ((x_cv, P_cv), (x_ct, P_ct)):
            nu_j, nis_j, h_r, pht, s_inv = ekf.innovation(x, P, z, theta, psi, r_diag)
            log_lik = -0.5 * (nis_j + _LOG_2PI3 - math.log(_det3(s_inv)))    # (E16)
            modes.append((nu_j, h_r, pht, s_inv, log_lik))
        weights = (1.0 - mu_ct, mu_ct)
        nu = tuple(sum(w * m[0][k] for w, m in zip(weights, modes)) for k in range(3))
        s = [[0.0] * 3 for _ in range(3)]
        for w, (nu_j, _, _, s_inv, _) in zip(weights, modes):
            s_j = ekf._inv3(s_inv)
            d = [nu_j[k] - nu[k] for k in range(3)]
            for k in range(3):
                for m in range(3):
                    s[k][m] += w * (s_j[k][m] + d[k] * d[m])
        s_inv = ekf._inv3(ekf._symmetric(s))
        nis = sum(nu[k] * s_inv[k][m] * nu[m] for k in range(3) for m in range(3))
        x_c = [(1.0 - mu_ct) * a + mu_ct * b for a, b in zip(x_cv[:3], x_ct[:3])]
        _, h_r = ekf.measurement_jacobian(x_c, theta, psi)
        return nu, nis, h_r, modes, s_inv

    def correct(self, bank: Bank, modes: Sequence[Any], r_diag: Sequence[float]) -> Bank:
        """(E16): each mode's update (E5) and the mode probabilities from the likelihoods."""
        mu_ct, x_cv, P_cv, x_ct, P_ct = bank
        (nu0, h0, pht0, si0, l0), (nu1, h1, pht1, si1, l1) = modes
        x_cv, P_cv = ekf.correct(x_cv, P_cv, nu0, h0, pht0, si0, r_diag)
        x_ct, P_ct = ekf.correct(x_ct, P_ct, nu1, h1, pht1, si1, r_diag)
        top = max(l0, l1)
        w0, w1 = (1.0 - mu_ct) * math.exp(l0 - top), mu_ct * math.exp(l1 - top)
        return [w1 / (w0 + w1), x_cv, P_cv, x_ct, P_ct]
