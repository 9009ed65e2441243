"""The posterior Cramer-Rao bound of the target estimate for a range-and-bearings sensor.

The bound of P. Tichavsky, C. H. Muravchik and A. Nehorai, "Posterior Cramer-Rao bounds for
discrete-time nonlinear filtering", IEEE Trans. Signal Processing 46(5), 1998 (TMN below):
for x_{k+1} = F x_k + u_k + w_k, w_k ~ N(0, Q) (linear, Gaussian) and z_k = g(x_k) + v_k,
v_k ~ N(0, R_z), the Fisher information J_k of the state obeys (TMN eq. 21 with
D11 = F^T Q^-1 F, D12 = -F^T Q^-1, D22 = Q^-1 + E[H^T R_z^-1 H])

    (B1)  J_{k+1} = (F J_k^-1 F^T + Q)^-1 + E[H_{k+1}^T R_z^-1 H_{k+1}],   J_0 = P_0^-1,

and every unbiased estimator's error covariance is at least J_k^-1. The known input u_k (the
vehicle's own displacement) carries no information and drops out. Between two samples (no
measurement) only the first term acts; over n steps of h it composes to the prediction over
n h, since F and Q of (E2), (E11) are the exact discretisation of a continuous-time model.

The expectation over the state is taken, as usual when the target's path is given (BLK
Sec. 3.7; Tichavsky et al. Sec. IV), at the true relative position: H of (E3) at the true r
and the vehicle's attitude at that instant. The models, F, Q and H are those of the
estimator (:mod:`components.estimator`: CV (E2) or CA (E11)), so the bound is for the
target class the filter declares: for the paper's deterministic target it says what any
filter that assumes that class can reach, and the filter's lag behind the real target's
jerk is what the efficiency (RMS / bound) shows above 1.

(B2) The bound of a function of the state: the range delta = |r| has
var(delta_hat) >= grad^T J^-1_rr grad, grad = r / |r|; the bearings likewise with the rows
of H_r.

Uses numpy: analysis code, not bundled into an FMU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from components import estimator as est_mod

__all__ = ["BoundTrack", "pcrb_track"]


@dataclass(frozen=True)
class BoundTrack:
    """The bound along one path, at the sample instants.

    Attributes
    ----------
    times : numpy.ndarray
        Sample instants [s].
    covariance : numpy.ndarray
        J_k^-1 after each sample, shape (n, dim, dim) (m, m/s, m/s2 blocks).
    range_sd : numpy.ndarray
        Bound on the std of the range estimate [m] (B2).
    bearing_sd : numpy.ndarray
        Bound on the std of alpha and beta [rad], shape (n, 2) (B2).
    """

    times: np.ndarray
    covariance: np.ndarray
    range_sd: np.ndarray
    bearing_sd: np.ndarray

    def rms_range_bound(self, after: float = 0.0) -> float:
        """The RMS range bound over the samples at t >= ``after`` [m] (root mean variance)."""
        sel = self.times >= after
        return float(np.sqrt(np.mean(self.range_sd[sel] ** 2)))


def pcrb_track(times: Sequence[float], r: Sequence[Sequence[float]], theta: Sequence[float],
               psi: Sequence[float], sigma: Sequence[float], model: int = 1,
               q: float = 3e-8, sigma_v0: float = 1.0, sigma_a0: float = 0.1,
               P0: Optional[np.ndarray] = None) -> BoundTrack:
    """(B1), (B2) along a path sampled at the sensor's instants.

    Parameters
    ----------
    times : sequence of float
        Sample instants [s], increasing; the first is the initialisation's.
    r : sequence of three floats
        True relative position p_d - p in {I} at each instant [m].
    theta, psi : sequence of float
        The vehicle's pitch and yaw at each instant [rad].
    sigma : three floats
        The sensor's noise std (sigma_delta [m], sigma_alpha, sigma_beta [rad]).
    model : int
        0: nearly constant velocity (E2), density ``q`` = q_a [m2/s3]; 1: nearly constant
        acceleration (E11), ``q`` = q_j [m2/s5].
    q : float
        The process noise density of the model.
    sigma_v0, sigma_a0 : float
        Prior std of the target's velocity [m/s] and acceleration [m/s2] (E7).
    P0 : numpy.ndarray, optional
        The prior covariance at the first instant before its measurement; default: the
        filter's own (E7) with the measurement's information removed, i.e. the velocity and
        acceleration priors and an uninformative position (1e6 m2).

    Returns
    -------
    BoundTrack
        The bound after each sample's measurement.
    """
    order = 2 if model == 0 else 3
    dim = 3 * order
    t = np.asarray(times, dtype=float)
    rr = np.asarray(r, dtype=float)
    if P0 is None:
        P0 = np.zeros((dim, dim))
        P0[0:3, 0:3] = 1e6 * np.eye(3)
        P0[3:6, 3:6] = sigma_v0 ** 2 * np.eye(3)
        if order == 3:
            P0[6:9, 6:9] = sigma_a0 ** 2 * np.eye(3)
    r_inv = np.diag([1.0 / (s * s) for s in sigma])
    n = len(t)
    cov = np.empty((n, dim, dim))
    range_sd = np.empty(n)
    bearing_sd = np.empty((n, 2))
    P = np.asarray(P0, dtype=float)
    for k in range(n):
        if k:
            h = float(t[k] - t[k - 1])
            F = np.asarray(est_mod.transition(h, order))
            Q = np.asarray(est_mod.process_noise(q, h, order))
            P = F @ P @ F.T + Q
        _, h_r = est_mod.measurement_jacobian(rr[k], float(theta[k]), float(psi[k]))  # (E3)
        H = np.zeros((3, dim))
        H[:, 0:3] = np.asarray(h_r)
        J = np.linalg.inv(P) + H.T @ r_inv @ H                                     # (B1)
        P = np.linalg.inv(J)
        P = 0.5 * (P + P.T)
        cov[k] = P
        grad = rr[k] / np.linalg.norm(rr[k])                                       # (B2)
        prr = P[0:3, 0:3]
        range_sd[k] = np.sqrt(grad @ prr @ grad)
        hb = H[1:3, 0:3]
        bearing_sd[k] = np.sqrt(np.diag(hb @ prr @ hb.T))
    return BoundTrack(t, cov, range_sd, bearing_sd)
