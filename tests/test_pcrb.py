"""The posterior Cramer-Rao bound (orchestrator/auv/pcrb.py, (B1), (B2)).

Two routes that must agree: the bound's information-form recursion (numpy) against the
estimator's own Joseph-form prediction and update (components/estimator.py, standard library)
linearised at the truth; and the bound against a Monte Carlo of the estimator on targets drawn
from the bound's own model, where an efficient filter's mean square error meets it.
"""

from __future__ import annotations

import math
import random

import numpy as np

from components import estimator as est_mod
from orchestrator.auv.pcrb import pcrb_track

SIGMA = (0.1, 0.01, 0.01)  # sensor A: m, rad, rad
R_DIAG = tuple(s * s for s in SIGMA)


def _circle_path(n: int, h: float):
    """A vehicle turning at 0.05 rad/s, pitching slightly; the target 4 m ahead, drifting."""
    times, r, theta, psi = [], [], [], []
    for k in range(n):
        t = k * h
        ps = 0.05 * t
        th = 0.05 * math.sin(0.1 * t)
        times.append(t)
        r.append(est_mod.to_inertial(th, ps, 4.0 + 0.01 * t, 0.3 * math.sin(0.2 * t), 0.2))
        theta.append(th)
        psi.append(ps)
    return times, r, theta, psi


def test_bound_equals_the_joseph_form_riccati_at_the_truth():
    # the estimator's predict + correct with the state held at the truth gives the Riccati
    # recursion of an EKF linearised at the truth, which is (B1) for a linear-Gaussian
    # process (TMN Sec. III-B); information form (numpy inverses) against Joseph form
    # (cofactor inverse): agreement to rounding, asserted 1e-8 relative (the covariances span
    # 1e-5..1 m2 and 100 updates each lose a few ulp of a condition number about 1e4)
    h, n, q = 0.1, 100, 1e-4
    times, r, theta, psi = _circle_path(n, h)
    bound = pcrb_track(times, r, theta, psi, SIGMA, model=0, q=q, sigma_v0=1.0)
    P = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        P[i][i] = 1e6
        P[i + 3][i + 3] = 1.0
    for k in range(n):
        x = list(r[k]) + [0.0, 0.0, 0.0]
        if k:
            _, P = est_mod.predict(x, P, (0.0, 0.0, 0.0), h, q)
        nu, _, h_r, pht, s_inv = est_mod.innovation(x, P, est_mod.measurement_jacobian(
            x, theta[k], psi[k])[0], theta[k], psi[k], R_DIAG)
        _, P = est_mod.correct(x, P, nu, h_r, pht, s_inv, R_DIAG)
        got = np.asarray(P)
        want = bound.covariance[k]
        assert np.max(np.abs(got - want)) <= 1e-8 * np.max(np.abs(want)), k


def test_an_efficient_filter_meets_the_bound_in_monte_carlo():
    # targets drawn from the bound's own CV model (velocity from the prior, acceleration white
    # with density q), the vehicle still at the origin; the project's EKF on 200 seeds.
    # Per seed the bound is evaluated at that seed's truth and the range variance bounds are
    # averaged over the seeds (the expectation of (B1)). The EKF linearises at its estimate,
    # not at the truth, and the SNR is high (range 4-6 m against 0.1 m, 0.01 rad), so it
    # should be close to efficient: the ratio MSE / bound, averaged over samples 20-100, lies
    # in [0.85, 1.30]. Why this width: the Monte Carlo mean square of 200 runs has a relative
    # std of sqrt(2/200) = 10 % per instant, about 4 % averaged over 80 correlated instants,
    # so 0.85 is more than 3 sigma below an efficient filter's 1.0; above, 1.30 allows the
    # linearisation loss and the position's non-Gaussian single-point start, and still
    # fails a filter that ignores its measurements (MSE / bound in the hundreds).
    h, n, q, seeds = 0.1, 100, 1e-3, 200
    rng = random.Random(28)
    mse = np.zeros(n)
    bound_var = np.zeros(n)
    est_params = {"sigma_delta": SIGMA[0], "sigma_alpha": SIGMA[1], "sigma_beta": SIGMA[2],
                  "q_a": q, "sigma_v0": 0.2, "gate": 0.0, "own_motion": 0}
    for _ in range(seeds):
        p = [4.0, 0.5, 0.3]
        v = [rng.gauss(0.0, 0.2) for _ in range(3)]
        truth = []
        for _k in range(n):
            truth.append(list(p))
            # exact sampling of the CWNA model over h (BLK 6.2.2): the joint (dp, dv)
            for i in range(3):
                a = rng.gauss(0.0, 1.0)
                b = rng.gauss(0.0, 1.0)
                dv = math.sqrt(q * h) * a
                dp = math.sqrt(q * h ** 3 / 3.0) * (math.sqrt(3.0) / 2.0 * a + 0.5 * b)
                p[i] += h * v[i] + dp
                v[i] += dv
        est = est_mod.TargetEstimator(est_params)
        for k in range(n):
            z = est_mod.measurement_jacobian(truth[k], 0.0, 0.0)[0]
            z = (z[0] + rng.gauss(0.0, SIGMA[0]), z[1] + rng.gauss(0.0, SIGMA[1]),
                 z[2] + rng.gauss(0.0, SIGMA[2]))
            out = est.evaluate([z[0], z[1], z[2], 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            mse[k] += (out[0] - math.hypot(*truth[k])) ** 2 / seeds
            est.advance(h)
        b = pcrb_track([k * h for k in range(n)], truth, [0.0] * n, [0.0] * n, SIGMA,
                       model=0, q=q, sigma_v0=0.2)
        bound_var += b.range_sd ** 2 / seeds
    ratio = float(np.mean(mse[20:] / bound_var[20:]))
    assert 0.85 <= ratio <= 1.30, ratio
