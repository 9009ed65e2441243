"""The target estimator (components/estimator.py): EKF (E1)-(E9) of the relative target state.

Reference checks: the analytic Jacobian against finite differences, the filter against
filterpy's ExtendedKalmanFilter, Monte Carlo consistency (NEES / NIS within the chi-square
bounds, Bar-Shalom, Li, Kirubarajan 2001, Sec. 5.4), gating, dropouts, latency rollback,
idempotence, snapshots and a noise-free convergence check.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from components import estimator as es
from components import state as st
from components.estimator import TargetEstimator
from components.sensor import to_body, tracking_variables
from components.variables import InputError, OutputError, ParameterError

OUT = {name: i for i, name in enumerate(es.OUTPUT_NAMES)}
H = 0.01            # communication step [s]
EVERY = 10          # a fresh measurement every 10th step: 10 Hz


def vehicle(t):
    """A moving, turning, pitching vehicle: (u, v, w) [m/s] over ground in {B}, theta, psi."""
    return (0.5 + 0.1 * math.sin(0.2 * t), 0.05 * math.cos(0.3 * t), 0.02 * math.sin(0.5 * t),
            0.1 * math.sin(0.25 * t), 0.3 + 0.05 * t)


def measure(r, theta, psi):
    """Noise-free (delta, alpha, beta) of (3)-(4) for the relative position r in {I}."""
    return tracking_variables(*to_body(theta, psi, r[0], r[1], r[2]))


def inputs(z, fresh, body):
    u, v, w, theta, psi = body
    return [z[0], z[1], z[2], 1.0 if fresh else 0.0, u, v, w, theta, psi]


def simulate_truth(rng, n_steps, r0, vd0, q_a):
    """Exact CWNA truth (E1)-(E2): relative position r_k, target velocity vd_k, vehicle inputs.

    The target's (position, velocity) per axis is driven by the exact discrete noise of the
    continuous white acceleration, N(0, q_a [[h^3/3, h^2/2], [h^2/2, h]]); the vehicle's own
    motion enters r as -h v_I with v_I held over the step, as the filter assumes.
    """
    q = q_a * np.array([[H ** 3 / 3, H ** 2 / 2], [H ** 2 / 2, H]])
    chol = np.linalg.cholesky(q) if q_a > 0 else np.zeros((2, 2))
    r, vd = np.array(r0, float), np.array(vd0, float)
    rs, vds, bodies = [], [], []
    for k in range(n_steps):
        body = vehicle(k * H)
        rs.append(r.copy())
        vds.append(vd.copy())
        bodies.append(body)
        v_I = np.array(es.to_inertial(body[3], body[4], *body[:3]))
        noise = chol @ rng.standard_normal((2, 3))          # rows: position, velocity noise
        r = r + H * (vd - v_I) + noise[0]
        vd = vd + noise[1]
    return np.array(rs), np.array(vds), bodies


def noisy(rng, r, body, p):
    z = measure(r, body[3], body[4])
    return (z[0] + p.sigma_delta * rng.standard_normal(),
            z[1] + p.sigma_alpha * rng.standard_normal(),
            z[2] + p.sigma_beta * rng.standard_normal())


# -- helpers, frames, discretisation ------------------------------------------------------------
def test_to_inertial_is_the_inverse_of_to_body(rng):
    # tolerance 1e-12: two rotations of a vector of norm <= 17 m, a few ulps each
    for _ in range(100):
        theta, psi = rng.uniform(-1.4, 1.4), rng.uniform(-4, 4)
        a = [rng.uniform(-10, 10) for _ in range(3)]
        back = es.to_inertial(theta, psi, *to_body(theta, psi, *a))
        again = to_body(theta, psi, *es.to_inertial(theta, psi, *a))
        assert max(abs(x - y) for x, y in zip(back, a)) < 1e-12
        assert max(abs(x - y) for x, y in zip(again, a)) < 1e-12


def test_matrix_helpers_against_numpy():
    gen = np.random.default_rng(3)
    a, b = gen.normal(size=(6, 6)), gen.normal(size=(6, 6))
    al, bl = a.tolist(), b.tolist()
    # tolerance 1e-12: sums of 6 products of O(1) numbers, round-off ~1e-15
    assert np.allclose(es._matmul(al, bl), a @ b, rtol=0, atol=1e-12)
    sym = np.array(es._symmetric(al))
    assert np.array_equal(sym, sym.T) and np.allclose(sym, (a + a.T) / 2, rtol=0, atol=1e-15)
    s = gen.normal(size=(3, 3)) + 3 * np.eye(3)
    # tolerance 1e-12 relative: cofactor inverse of a well-conditioned 3x3 (cond ~ 10)
    assert np.allclose(es._inv3(s.tolist()), np.linalg.inv(s), rtol=1e-12, atol=1e-12)
    with pytest.raises(ZeroDivisionError):
        es._inv3([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]])


def test_wrap_angle():
    assert es.wrap_angle(math.pi) == math.pi
    assert es.wrap_angle(-math.pi) == pytest.approx(math.pi, abs=1e-15)
    assert es.wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2, abs=1e-15)
    assert es.wrap_angle(-7.0) == pytest.approx(-7.0 + 2 * math.pi, abs=1e-15)
    assert es.wrap_angle(0.3) == 0.3


def test_prediction_is_the_exact_cwna_discretisation():
    """predict() is F P F^T + Q, F x - (h v_I, 0) (E2), exactly symmetric; F and Q compose.

    Tolerance 1e-14 relative: the same products summed in another order (a few ulps).
    """
    gen = np.random.default_rng(5)
    a = gen.normal(size=(6, 6))
    P = a @ a.T + np.eye(6)
    x, v_I, q_a, h = gen.normal(size=6), gen.normal(size=3), 0.37, 0.05
    xn, Pn = es.predict(x.tolist(), P.tolist(), v_I.tolist(), h, q_a)
    F, Q = np.array(es.transition(h)), np.array(es.process_noise(q_a, h))
    assert np.allclose(Pn, F @ P @ F.T + Q, rtol=1e-14, atol=1e-14)
    assert np.array_equal(np.array(Pn), np.array(Pn).T)
    assert np.allclose(xn, F @ x - np.r_[h * v_I, 0, 0, 0], rtol=1e-14, atol=1e-14)
    # the continuous model's discretisation composes: two steps of h = one step of 2h
    assert np.allclose(F @ F, es.transition(2 * h), rtol=0, atol=1e-15)
    assert np.allclose(F @ Q @ F.T + Q, es.process_noise(q_a, 2 * h), rtol=1e-14, atol=1e-17)


def test_update_is_the_joseph_form():
    """correct() against (I - K H) P (I - K H)^T + K R K^T in numpy, K = P H^T S^-1 (E5).

    Tolerance 1e-12 relative: the same products in another order; P exactly symmetric.
    """
    gen = np.random.default_rng(8)
    a = gen.normal(size=(6, 6))
    P = a @ a.T / 6 + 0.1 * np.eye(6)
    x = np.r_[8.0, -3.0, 2.0, gen.normal(size=3)]
    r_diag = (0.1 ** 2, 0.02 ** 2, 0.03 ** 2)
    z = (9.0, -0.3, -0.2)
    nu, nis, h_r, pht, s_inv = es.innovation(x.tolist(), P.tolist(), z, 0.2, 0.1, r_diag)
    xn, Pn = es.correct(x.tolist(), P.tolist(), nu, h_r, pht, s_inv, r_diag)
    Hm = np.hstack([np.array(h_r), np.zeros((3, 3))])
    R = np.diag(r_diag)
    S = Hm @ P @ Hm.T + R
    K = P @ Hm.T @ np.linalg.inv(S)
    A = np.eye(6) - K @ Hm
    assert np.allclose(Pn, A @ P @ A.T + K @ R @ K.T, rtol=1e-12, atol=1e-15)
    assert np.array_equal(np.array(Pn), np.array(Pn).T)
    assert np.allclose(xn, x + K @ np.array(nu), rtol=1e-12, atol=1e-15)
    assert nis == pytest.approx(np.array(nu) @ np.linalg.solve(S, np.array(nu)), rel=1e-12)


# -- 1. Jacobian ------------------------------------------------------------------------------
def test_jacobian_against_central_differences(rng):
    """H_r of (E3) against central differences of g(R^T r) with a 1e-5 m step.

    Tolerance 1e-7 (entries are O(1/delta) ~ 0.1-1): truncation ~ step^2 |g'''| ~ 1e-10 / m^2,
    round-off ~ eps |g| / step ~ 1e-16 * 20 / 1e-5 = 2e-10; a wrong term would be >= 1e-2.
    """
    step = 1e-5
    for _ in range(200):
        r = [rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(-8, 8)]
        if math.hypot(r[0], r[1]) < 1.0:
            continue
        theta, psi = rng.uniform(-1.0, 1.0), rng.uniform(-3.1, 3.1)
        z, h_r = es.measurement_jacobian(r, theta, psi)
        assert z == pytest.approx(measure(r, theta, psi), abs=1e-14)
        for j in range(3):
            rp, rm = list(r), list(r)
            rp[j] += step
            rm[j] -= step
            zp, zm = measure(rp, theta, psi), measure(rm, theta, psi)
            for i in range(3):
                diff = zp[i] - zm[i]
                if i == 1:
                    diff = es.wrap_angle(diff)  # alpha across its branch cut at +-pi
                assert abs(diff / (2 * step) - h_r[i][j]) < 1e-7, (i, j, r, theta, psi)


def test_single_point_initialisation_maps_the_measurement_covariance():
    """(E7): r = R e_B(z) reproduces z, and H_r P_rr H_r^T = R_z (J is H_r's inverse).

    Tolerance 1e-12 relative: products of two 3x3 rotations and scalings (a few ulps).
    """
    theta, psi, z = 0.2, -2.5, (12.0, 2.9, -0.4)
    r_diag = (0.1 ** 2, 0.01 ** 2, 0.02 ** 2)
    x, P = es.initial_estimate(z, theta, psi, r_diag, (0.1, 0.2, 0.3), 0.7)
    assert measure(x[:3], theta, psi) == pytest.approx(z, rel=1e-12)
    assert x[3:] == [0.1, 0.2, 0.3]
    _, h_r = es.measurement_jacobian(x[:3], theta, psi)
    hr, prr = np.array(h_r), np.array(P)[:3, :3]
    assert np.allclose(hr @ prr @ hr.T, np.diag(r_diag), rtol=1e-12, atol=1e-16)
    assert np.array_equal(np.array(P)[3:, 3:], 0.7 * 0.7 * np.eye(3))
    assert not np.any(np.array(P)[:3, 3:])


# -- 2. filterpy ------------------------------------------------------------------------------
def test_agrees_with_filterpy_extended_kalman_filter():
    """Same F, Q, R, x0, P0 and inputs: filterpy's EKF gives the same means and covariances.

    filterpy 1.4.5 / 2.0's ExtendedKalmanFilter.update uses the Joseph form
    (I - KH) P (I - KH)^T + K R K^T, as (E5) does, so the covariances are compared directly;
    the vehicle's velocity enters as the control input B u with B = [[-h I], [0]]. The
    estimator symmetrises P and sums in another order: tolerance 1e-9 relative to the largest
    entry (the differences are round-off, ~1e-14 relative, growing slowly over 800 steps).
    """
    from filterpy.kalman import ExtendedKalmanFilter  # not at collection

    p = es.make_estimator_params({"gate": 0.0, "q_a": 0.05, "own_motion": 0,  # v_I held
                                  "adapt": 0})                    # R_z as declared (M3)
    est = TargetEstimator(p)
    gen = np.random.default_rng(11)
    n = 800
    rs, _, bodies = simulate_truth(gen, n, (12.0, -4.0, 3.0), (0.3, 0.1, -0.05), p.q_a)
    ekf = ExtendedKalmanFilter(dim_x=6, dim_z=3, dim_u=3)
    ekf.F = np.array(es.transition(H))
    ekf.Q = np.array(es.process_noise(p.q_a, H))
    ekf.R = np.diag([p.sigma_delta ** 2, p.sigma_alpha ** 2, p.sigma_beta ** 2])
    ekf.B = np.vstack([-H * np.eye(3), np.zeros((3, 3))])

    def hjac(x, theta, psi):
        return np.hstack([np.array(es.measurement_jacobian(x[:3, 0], theta, psi)[1]),
                          np.zeros((3, 3))])

    def hx(x, theta, psi):
        return np.array(measure(x[:3, 0], theta, psi)).reshape(3, 1)

    def residual(a, b):
        y = a - b
        y[1, 0] = es.wrap_angle(y[1, 0])
        return y

    worst_x = worst_P = 0.0
    v_prev = None
    for k in range(n):
        body = bodies[k]
        fresh = k % EVERY == 0
        z = noisy(gen, rs[k], body, p)
        est.evaluate(inputs(z, fresh, body))
        x, P = est.posterior()
        if k == 0:
            ekf.x, ekf.P = np.array(x).reshape(6, 1), np.array(P)  # the same x0, P0 (E7)
        else:
            ekf.predict(u=v_prev)
            if fresh:
                ekf.update(np.array(z).reshape(3, 1), hjac, hx, args=(body[3], body[4]),
                           hx_args=(body[3], body[4]), residual=residual)
            worst_x = max(worst_x, np.max(np.abs(np.array(x) - ekf.x[:, 0]))
                          / np.max(np.abs(ekf.x)))
            worst_P = max(worst_P, np.max(np.abs(np.array(P) - ekf.P)) / np.max(np.abs(ekf.P)))
        v_prev = np.array(es.to_inertial(body[3], body[4], *body[:3])).reshape(3, 1)
        est.advance(H)
    assert worst_x < 1e-9 and worst_P < 1e-9, (worst_x, worst_P)


# -- 3. consistency ---------------------------------------------------------------------------
N_RUNS = 50
SKIP = 5            # initialisation transient: the first 5 updates are not counted


def test_monte_carlo_consistency_nees_and_nis():
    """Average NEES (6 dof) and NIS (3 dof) over 50 runs inside the 95 % chi-square bounds.

    Truth: the filter's own model (E1)-(E2) with its q_a, a moving vehicle, the initial target
    velocity drawn from N(0, sigma_v0^2 I) as the filter's prior says, measurements with the
    filter's own sigmas at 10 Hz for 15 s. At each update instant (after the first SKIP, the
    single-point initialisation's linearisation transient), N times the average NEES of the
    posterior is chi-square with 6 N dof if the filter is consistent (BLK Sec. 5.4.2), the
    average NIS with 3 N dof (the NIS of a gated-out measurement counted too; the default
    gate rejects ~0.1 % of them). The bounds are two-sided 95 % per instant, so about 5 % of the
    instants fall outside by chance (more or fewer: the instants of one run are correlated);
    asserted: at least 90 % inside for each, and the time-averaged NEES and NIS within 6 % of
    their dof (a biased filter fails both). Measured with this seed: NEES 95.9 % inside (mean
    6.18), NIS 92.4 % (mean 3.10); over 8 seeds 89-96 % and 92-99 %, means within 3.5 %.
    """
    from scipy.stats import chi2  # not at collection

    p = es.make_estimator_params({"sigma_v0": 0.3, "q_a": 0.01, "own_motion": 0,  # as truth
                                  "adapt": 0})  # the EKF itself; (M3): test_consistency.py
    gen = np.random.default_rng(2020)
    n_steps = 1500
    updates = list(range(0, n_steps, EVERY))
    nees = np.zeros((N_RUNS, len(updates)))
    nis = np.zeros((N_RUNS, len(updates)))
    min_range, rejected = np.inf, 0
    for run in range(N_RUNS):
        vd0 = p.sigma_v0 * gen.standard_normal(3)
        rs, vds, bodies = simulate_truth(gen, n_steps, (30.0, 10.0, 5.0), vd0, p.q_a)
        min_range = min(min_range, np.min(np.linalg.norm(rs, axis=1)))
        est = TargetEstimator(p)
        m = 0
        for k in range(n_steps):
            body = bodies[k]
            fresh = k % EVERY == 0
            z = noisy(gen, rs[k], body, p) if fresh else (0.0, 0.0, 0.0)
            y = est.evaluate(inputs(z, fresh, body))
            if fresh:
                rejected += y[OUT["rejected"]]
                x, P = est.posterior()
                e = np.r_[rs[k], vds[k]] - np.array(x)
                nees[run, m] = e @ np.linalg.solve(np.array(P), e)
                nis[run, m] = y[OUT["nis"]]
                m += 1
            est.advance(H)
    assert min_range > 3.0  # the geometry stays far from the range singularity
    # the default gate (chi-square 3 dof, 99.9 %) rejects ~0.1 % of consistent measurements
    assert rejected <= 0.005 * nis.size
    nees_avg, nis_avg = nees[:, SKIP:].mean(axis=0), nis[:, SKIP:].mean(axis=0)
    lo6, hi6 = chi2.ppf([0.025, 0.975], N_RUNS * 6) / N_RUNS
    lo3, hi3 = chi2.ppf([0.025, 0.975], N_RUNS * 3) / N_RUNS
    in_nees = np.mean((nees_avg >= lo6) & (nees_avg <= hi6))
    in_nis = np.mean((nis_avg >= lo3) & (nis_avg <= hi3))
    print(f"NEES inside [{lo6:.3f}, {hi6:.3f}]: {in_nees:.3f}, mean {nees_avg.mean():.3f}; "
          f"NIS inside [{lo3:.3f}, {hi3:.3f}]: {in_nis:.3f}, mean {nis_avg.mean():.3f}")
    assert in_nees >= 0.90 and in_nis >= 0.90, (in_nees, in_nis)
    assert abs(nees_avg.mean() / 6 - 1) < 0.06 and abs(nis_avg.mean() / 3 - 1) < 0.06


# -- shared scenario for the deterministic tests -----------------------------------------------
def run_exact(est, n_steps, vd=(0.3, -0.2, 0.05), r0=(10.0, 3.0, 2.0), start=0, fresh=None,
              outputs=None):
    """Drive ``est`` with exact measurements of a constant-velocity target; return the truth."""
    rs, vds, bodies = simulate_truth(np.random.default_rng(0), start + n_steps, r0, vd, 0.0)
    for k in range(start, start + n_steps):
        is_fresh = (k % EVERY == 0) if fresh is None else fresh(k)
        y = est.evaluate(inputs(measure(rs[k], bodies[k][3], bodies[k][4]), is_fresh,
                                bodies[k]))
        if outputs is not None:
            outputs.append(y)
        est.advance(H)
    return rs, vds, bodies


# -- 4. gating ----------------------------------------------------------------------------------
def test_a_single_outlier_is_rejected_and_leaves_the_state_alone():
    est = TargetEstimator()
    rs, _, bodies = run_exact(est, 300)
    k = 300
    rs, _, bodies = simulate_truth(np.random.default_rng(0), 400, (10.0, 3.0, 2.0),
                                   (0.3, -0.2, 0.05), 0.0)
    twin = copy.deepcopy(est)
    z = list(measure(rs[k], bodies[k][3], bodies[k][4]))
    z[0] += 50 * est.p.sigma_delta                                  # a 50-sigma range outlier
    y = est.evaluate(inputs(z, True, bodies[k]))
    y_twin = twin.evaluate(inputs(z, False, bodies[k]))             # no measurement at all
    assert y[OUT["rejected"]] == 1.0 and y[OUT["n_rejected"]] == 1.0
    assert y[OUT["nis"]] > 1000.0
    assert y[OUT["nu_delta"]] == pytest.approx(5.0, abs=0.01)
    assert est.posterior() == twin.posterior()                      # unchanged by the outlier
    assert y[OUT["delta"]] == y_twin[OUT["delta"]]
    # (M1): the rejection is processed: its NIS, capped at the gate, enters the window
    assert y[OUT["nis_avg"]] > y_twin[OUT["nis_avg"]]
    est.advance(H)
    twin.advance(H)
    assert est.x == twin.x and est.P == twin.P
    # the next good measurement is accepted and the count restarts
    out = []
    run_exact(est, 20, start=301, outputs=out)
    assert out[-1][OUT["n_rejected"]] == 0.0 and not any(y[OUT["rejected"]] for y in out)


def test_a_persistent_jump_is_accepted_after_max_rejects():
    est = TargetEstimator()
    run_exact(est, 300)
    rs, _, bodies = simulate_truth(np.random.default_rng(0), 500, (10.0, 3.0, 2.0),
                                   (0.3, -0.2, 0.05), 0.0)
    n_max = int(est.p.max_rejects)
    seen = []
    for k in range(300, 300 + EVERY * (n_max + 3)):
        z = list(measure(rs[k], bodies[k][3], bodies[k][4]))
        z[0] += 5.0                                                 # the target jumped 5 m away
        y = est.evaluate(inputs(z, k % EVERY == 0, bodies[k]))
        if k % EVERY == 0:
            seen.append((y[OUT["rejected"]], y[OUT["n_rejected"]], y[OUT["delta"]], z[0]))
        est.advance(H)
    # max_rejects rejections, counted, then the next is accepted: the restart (E6)
    assert [s[0] for s in seen[:n_max]] == [1.0] * n_max
    assert [s[1] for s in seen[:n_max]] == [float(i + 1) for i in range(n_max)]
    assert seen[n_max][:2] == (0.0, 0.0)
    # tolerance 1e-9 m: the restart puts r exactly on the measurement (rotation round-off)
    assert seen[n_max][2] == pytest.approx(seen[n_max][3], abs=1e-9)
    assert all(s[0] == 0.0 for s in seen[n_max:])                   # and it is followed


# -- 5. dropouts --------------------------------------------------------------------------------
def test_dropout_predicts_with_the_cv_model_and_valid_drops_after_timeout():
    est = TargetEstimator({"timeout": 1.0, "own_motion": 0})   # the closed form holds v_I
    run_exact(est, 301)                                             # last measurement at k = 300
    body = (0.4, 0.05, -0.02, 0.1, 0.7)                             # held vehicle inputs
    y0 = est.evaluate(inputs((0.0, 0.0, 0.0), False, body))
    x0, P0 = est.posterior()
    # exact measurements: the NIS are far below 3, below the windowed test's region (M2): a
    # filter told more noise than it gets is not consistent, but its estimate is valid
    # (pessimistic, M4) until the timeout
    assert y0[OUT["nis_avg"]] < est.nis_bounds[0]
    assert y0[OUT["valid"]] == 1.0 and y0[OUT["consistent"]] == 0.0
    v_I = np.array(es.to_inertial(body[3], body[4], *body[:3]))
    var_prev = [y0[OUT[n]] for n in es.OUTPUT_NAMES if n.startswith("var_")]
    n = 200
    for k in range(n):
        est.advance(H)
        y = est.evaluate(inputs((0.0, 0.0, 0.0), False, body))
        var = [y[OUT[m]] for m in es.OUTPUT_NAMES if m.startswith("var_")]
        assert all(b > a for a, b in zip(var_prev, var))            # the covariance grows
        var_prev = var
        # the last measurement was accepted at the instant of y0: valid for timeout = 1 s
        # after it (to the step: 100 of H), then 0; never consistent without new innovations
        assert y[OUT["valid"]] == (1.0 if k < 99 else 0.0), k
        assert y[OUT["consistent"]] == 0.0
    T = n * H
    F, Q = np.array(es.transition(T)), np.array(es.process_noise(est.p.q_a, T))
    x, P = est.posterior()
    # closed form of (E1) over T with v_I held; tolerance 1e-9 relative: 200 steps of
    # round-off (~1e-14 each) against one step of 2 s
    assert np.allclose(x, F @ np.array(x0) - np.r_[T * v_I, 0, 0, 0], rtol=1e-9, atol=1e-12)
    assert np.allclose(P, F @ np.array(P0) @ F.T + Q, rtol=1e-9, atol=1e-15)
    r = F @ np.array(x0) - np.r_[T * v_I, 0, 0, 0]
    assert y[OUT["delta"]] == pytest.approx(np.linalg.norm(r[:3]), rel=1e-9)
    # a new measurement is accepted; after the gap (> timeout) the window starts again (M4)
    y = est.evaluate(inputs(measure(r[:3], body[3], body[4]), True, body))
    assert y[OUT["rejected"]] == 0.0 and y[OUT["valid"]] == 0.0
    assert y[OUT["nis_avg"]] == y[OUT["nis"]]                       # a window of one


def test_before_the_first_measurement_the_inputs_pass_through():
    est = TargetEstimator()
    y = est.evaluate([7.0, 0.2, -0.1, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    assert y[:6] == (7.0, 0.2, -0.1, 0.0, 0.0, 0.0) and y[OUT["valid"]] == 0.0
    assert est.posterior() == (None, None)
    est.advance(H)
    y = est.evaluate([7.0, 0.2, -0.1, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0])  # first measurement
    assert y[:3] == pytest.approx((7.0, 0.2, -0.1), abs=1e-12)
    assert y[OUT["valid"]] == 0.0                                    # settling (M4)
    assert y[3:6] == (0.0, 0.0, 0.0)                                 # v_d(0) = 0 (E7)


def test_a_measurement_older_than_the_history_uses_the_oldest_instant():
    """(E9): at t = 0 with latency 0.05 s nothing is stored yet: the current instant is used."""
    est = TargetEstimator({"latency": 0.05})
    y = est.evaluate([7.0, 0.2, -0.1, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    assert y[:3] == pytest.approx((7.0, 0.2, -0.1), abs=1e-12)
    est.advance(H)
    assert len(est.history) == 1 and est.history[0][2] is not None


# -- 6. latency ---------------------------------------------------------------------------------
def _delayed_run(latency_steps, n_steps, params):
    """A zero-latency filter fed z_k at k, and a latency filter fed z_(k-L) at k.

    Returns both filters' posteriors at each instant and the zero-latency filter's inputs.
    """
    p0 = es.make_estimator_params({**params, "latency": 0.0})
    pl = es.make_estimator_params({**params, "latency": latency_steps * H})
    a, b = TargetEstimator(p0), TargetEstimator(pl)
    gen = np.random.default_rng(7)
    rs, _, bodies = simulate_truth(gen, n_steps, (10.0, 3.0, 2.0), (0.3, -0.2, 0.05), p0.q_a)
    zs = [noisy(gen, rs[k], bodies[k], p0) for k in range(n_steps)]
    post_a, post_b, v_I = [], [], []
    for k in range(n_steps):
        a.evaluate(inputs(zs[k], k % EVERY == 0, bodies[k]))
        j = k - latency_steps
        z_late = zs[j] if j >= 0 else (0.0, 0.0, 0.0)
        b.evaluate(inputs(z_late, j >= 0 and j % EVERY == 0, bodies[k]))
        post_a.append(a.posterior())
        post_b.append(b.posterior())
        v_I.append(es.to_inertial(bodies[k][3], bodies[k][4], *bodies[k][:3]))
        a.advance(H)
        b.advance(H)
    return post_a, post_b, v_I, p0


def _close(pa, pb):
    xa, Pa = np.array(pa[0]), np.array(pa[1])
    xb, Pb = np.array(pb[0]), np.array(pb[1])
    return max(np.max(np.abs(xa - xb)) / np.max(np.abs(xa)),
               np.max(np.abs(Pa - Pb)) / np.max(np.abs(Pa)))


def test_latency_rollback_equals_the_undelayed_filter():
    """Latency 5 steps (0.05 s), samples every 10: at the instants where both filters have
    processed the same measurements (5-9 steps after each sample), the same estimate.

    Tolerance 1e-12 relative: the rollback applies the same update to the same stored prior
    and the same predictions with the same held inputs, so the numbers agree to round-off (in
    fact bit for bit here: the operations are the same, in the same order).
    """
    post_a, post_b, _, _ = _delayed_run(5, 600, {})
    worst = 0.0
    for k in range(5, 600):
        if k % EVERY >= 5:
            worst = max(worst, _close(post_a[k], post_b[k]))
    assert worst < 1e-12, worst


def test_latency_longer_than_the_sample_period():
    """Latency 25 steps (2.5 sample periods, three measurements in flight): at each instant
    the delayed filter's estimate is the zero-latency filter's posterior of 25 steps earlier,
    predicted through the stored inputs (every measurement taken up to then, none after).

    Tolerance 1e-12 relative, as above.
    """
    L = 25
    post_a, post_b, v_I, p = _delayed_run(L, 500, {"history": 0.3, "own_motion": 0})
    worst = 0.0
    for k in range(L, 500):
        x, P = post_a[k - L]
        for j in range(k - L, k):
            x, P = es.predict(x, P, v_I[j], H, p.q_a)
        worst = max(worst, _close((x, P), post_b[k]))
    assert worst < 1e-12, worst


def test_history_is_bounded_and_plain():
    est = TargetEstimator({"latency": 0.05, "history": 0.2})
    run_exact(est, 300, fresh=lambda k: k % EVERY == 5)
    # entries from t - history to t - h: 20 instants (plus one within half a step)
    assert 20 <= len(est.history) <= 21
    assert est.history[0][0] >= est.t - 0.2 - 0.5 * H
    assert type(est.history) is list
    zero = TargetEstimator()
    run_exact(zero, 50)
    assert zero.history == []                # latency 0: nothing is stored


# -- 7. idempotence, errors ---------------------------------------------------------------------
def _committed(est):
    return st.snapshot({k: v for k, v in vars(est).items() if not k.startswith("_")})


def test_evaluate_is_idempotent_and_takes_the_last_inputs():
    est = TargetEstimator({"latency": 0.03})
    rs, _, bodies = run_exact(est, 207, fresh=lambda k: k % EVERY == 3)
    k = 207
    rs, _, bodies = simulate_truth(np.random.default_rng(0), 300, (10.0, 3.0, 2.0),
                                   (0.3, -0.2, 0.05), 0.0)
    twin = copy.deepcopy(est)
    before = _committed(est)
    good = inputs(measure(rs[k - 3], bodies[k - 3][3], bodies[k - 3][4]), True, bodies[k])
    other = list(good)
    other[0] += 0.3
    other[8] += 0.01
    y1 = est.evaluate(other)
    y2 = est.evaluate(good)                 # re-set inputs at the same instant
    y3 = est.evaluate(good)
    assert st.same(_committed(est), before)  # evaluate never changes the committed state
    assert y2 == y3 == twin.evaluate(good) and y1 != y2
    est.advance(H)
    twin.advance(H)
    assert st.same(_committed(est), _committed(twin))


def test_errors_name_the_culprit():
    est = TargetEstimator()
    with pytest.raises(InputError, match="before evaluate"):
        est.advance(H)
    for name in es.INPUT_NAMES:
        bad = [10.0, 0.1, 0.1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        bad[es.INPUT_NAMES.index(name)] = math.nan
        with pytest.raises(InputError, match=f"input {name} "):
            est.evaluate(bad)
    est.evaluate([10.0, 0.1, 0.1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for h in (0.0, -0.01, math.nan):
        with pytest.raises(InputError, match="step size"):
            est.advance(h)
    est.advance(H)
    with pytest.raises(InputError, match="before evaluate"):
        est.advance(H)                       # the evaluation was used by the last advance
    est.evaluate([10.0, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    before = _committed(est)
    with pytest.raises(OutputError, match="non-finite"):
        est.advance(1e120)                   # h^3 overflows in Q
    assert st.same(_committed(est), before)
    est.advance(H)                           # the evaluation is still there
    for overrides, name in (({"sigma_delta": 0.0}, "sigma_delta"), ({"q_a": -1.0}, "q_a"),
                            ({"latency": 2.0}, "history"), ({"sigma_alpha": -1.0}, "sigma_alpha"),
                            ({"max_rejects": -1}, "max_rejects"), ({"timeout": 0.0}, "timeout"),
                            ({"gain": 1.0}, "gain")):
        with pytest.raises(ParameterError, match=name):
            TargetEstimator(overrides)


def test_declarations():
    assert es.NAME == "estimator"
    assert es.INPUT_NAMES == ("delta_meas", "alpha_meas", "beta_meas", "sample_fresh", "u", "v",
                              "w", "theta", "psi")
    from components import controller
    assert es.OUTPUT_NAMES[:6] == controller.INPUT_NAMES[:6]
    units = {v.name: v.unit for v in controller.INPUTS}
    assert all(v.unit == units[v.name] for v in es.OUTPUTS[:6])
    assert len(set(v.name for v in es.PARAMETERS)) == len(es.PARAMETERS)
    assert all(v.type == "Real" for v in es.INPUTS + es.OUTPUTS)
    y = TargetEstimator().evaluate([5.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert len(y) == len(es.OUTPUTS)


# -- 8. snapshots -------------------------------------------------------------------------------
def test_a_restored_estimator_continues_bit_for_bit():
    gen = np.random.default_rng(4)
    est = TargetEstimator({"latency": 0.04, "q_a": 0.02})
    p = est.p
    rs, _, bodies = simulate_truth(gen, 400, (10.0, 3.0, 2.0), (0.3, -0.2, 0.05), p.q_a)
    zs = [noisy(gen, rs[k], bodies[k], p) for k in range(400)]

    def step(e, k, advance=True):
        y = e.evaluate(inputs(zs[k - 4] if k >= 4 else zs[0], k % EVERY == 4, bodies[k]))
        if advance:
            e.advance(H)
        return y

    for k in range(204):
        step(est, k)
    step(est, 204, advance=False)            # mid-instant: the pending evaluation is saved too
    copy_ = st.restore(st.from_bytes(st.to_bytes(st.snapshot(est))))
    assert st.same(st.snapshot(copy_), st.snapshot(est))
    est.advance(H)
    copy_.advance(H)
    for k in range(205, 400):
        assert step(est, k) == step(copy_, k)
    assert st.same(st.snapshot(copy_), st.snapshot(est))


# -- 9. noise-free convergence ------------------------------------------------------------------
def test_exact_measurements_converge_to_the_truth():
    """Constant-velocity target, exact measurements: after 10 s the estimate is the truth.

    The truth is a fixed point of the EKF (zero innovations, exact predictions); the initial
    velocity error (v_d(0) = 0 against 0.37 m/s) decays as the information accumulates.
    Tolerances: 1e-3 m, 1e-4 rad, 1e-3 m/s (the brief's), measured ~1e-5 of each.
    """
    est = TargetEstimator()
    out = []
    rs, vds, bodies = run_exact(est, 1001, outputs=out)
    y = out[-1]
    body = bodies[-1]
    delta, alpha, beta = measure(rs[-1], body[3], body[4])
    chi = to_body(body[3], body[4], *vds[-1])
    assert abs(y[OUT["delta"]] - delta) < 1e-3
    assert abs(y[OUT["alpha"]] - alpha) < 1e-4 and abs(y[OUT["beta"]] - beta) < 1e-4
    assert max(abs(y[OUT[f"chi{i + 1}"]] - chi[i]) for i in range(3)) < 1e-3
    # exact measurements against the declared 0.1 m, 0.01 rad: NIS near 0, far below the
    # windowed test's region (M2), so the (pessimistic) filter is not called consistent; its
    # estimate is valid (M4): it is no worse than it claims
    assert y[OUT["nis_avg"]] < est.nis_bounds[0]
    assert y[OUT["valid"]] == 1.0 and y[OUT["consistent"]] == 0.0


def test_a_measurement_seen_at_two_instants_is_used_once():
    """(E9): the Gauss-Seidel master's view: the same fresh sample at t_k and t_k+1.

    A filter that sees each sample fresh at two consecutive instants (the second time with
    the same values) ends exactly where a filter that sees it once does: the repeat is
    skipped, so the two states agree to the bit (the same operations in the same order).
    """
    rs, _, bodies = simulate_truth(np.random.default_rng(7), 400, (6.0, 2.0, 1.0),
                                   (0.3, 0.1, 0.0), 0.01)
    once, twice = es.TargetEstimator(), es.TargetEstimator()
    z = measure(rs[0], bodies[0][3], bodies[0][4])
    for k in range(400):
        if k % EVERY == 0:
            z = measure(rs[k], bodies[k][3], bodies[k][4])
        y1 = once.evaluate(inputs(z, k % EVERY == 0, bodies[k]))
        y2 = twice.evaluate(inputs(z, k % EVERY in (0, 1), bodies[k]))
        assert y1 == y2
        once.advance(H)
        twice.advance(H)


def test_raw_mode_passes_the_measurement_through():
    """(E10): mode = 1 outputs the measured delta, alpha, beta, chi = 0, and no filter state."""
    est = es.TargetEstimator({"mode": 1, "timeout": 0.5})
    body = vehicle(0.0)
    y = est.evaluate(inputs((5.0, 0.2, -0.1), True, body))
    assert y[:6] == (5.0, 0.2, -0.1, 0.0, 0.0, 0.0) and y[OUT["valid"]] == 1.0
    for _ in range(60):                                  # 0.6 s without a fresh sample
        est.advance(H)
        y = est.evaluate(inputs((5.0, 0.2, -0.1), False, body))
    assert y[OUT["valid"]] == 0.0 and est.x is None
    with pytest.raises(es.ParameterError, match="mode"):
        es.TargetEstimator({"mode": 2})


def test_extrapolated_dead_reckoning_removes_the_turning_vehicles_bias():
    """(E12): a vehicle on a circle (R = 5 m, 0.2 rad/s: own acceleration 0.2 m/s2) and a
    target at rest, exact measurements at 10 Hz, CA model with a small q_j (long averaging).

    Holding v_I over a step misses (h^2/2) a_v of the displacement per step, which the filter
    reads as target motion; the mid-step velocity extrapolated from two instants misses
    O(h^3). Asserted: after 60 s the held form's range error exceeds 1 mm while the
    extrapolated form's stays below a tenth of it.
    """
    R, om = 5.0, 0.2
    p_d = np.array([3.0, 8.0, 1.0])
    errors = {}
    for own in (0, 1):
        est = TargetEstimator({"model": 1, "q_j": 1e-8, "own_motion": own})
        for k in range(6001):
            t = k * H
            p = np.array([R * math.sin(om * t), R * (1.0 - math.cos(om * t)), 0.0])
            body = (R * om, 0.0, 0.0, 0.0, om * t)            # surge only, yaw = om t
            z = measure(p_d - p, 0.0, om * t)
            y = est.evaluate(inputs(z, k % EVERY == 0, body))
            est.advance(H)
        errors[own] = abs(y[OUT["delta"]] - z[0])
    assert errors[0] > 1e-3 and errors[1] < 0.1 * errors[0], errors


def test_extreme_noise_and_steps_are_named():
    """A noise std whose square overflows or underflows is refused naming it; a step so long
    that the prediction overflows fails as an OutputError, the state unchanged (fuzz tier)."""
    for name, value in (("sigma_delta", 1e200), ("sigma_beta", 1e-200)):
        with pytest.raises(es.ParameterError, match=f"parameter {name} = "):
            TargetEstimator({name: value})
    est = TargetEstimator({"model": 1})
    est.evaluate([5.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    x_before = list(est.posterior()[0])
    with pytest.raises(es.OutputError, match="h = 1e[+]?70 s overflows the prediction"):
        est.advance(1e70)
    assert est.posterior()[0] == x_before and est.t == 0.0
