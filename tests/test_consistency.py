"""The estimator's consistency monitor (components/consistency.py, (M1)-(M5)) and input timing (T1).

Unit tests on the pure classes: the chi-square quantiles against scipy, the windowed NIS test
and the noise adaptation on a filter that is consistent, told a noise 3 times too small, hit
by outliers, a jump (restart) and a blackout; the std outputs against numpy; the Gauss-Seidel
input timing against the aligned (Jacobi) feeding. An FMU test runs one open-loop scenario
under both schemes: the estimate and ``rejected`` where the master reads them.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import master_run
from test_estimator import EVERY, OUT, H, inputs, measure, simulate_truth, vehicle

from components import consistency as mon
from components import estimator as es
from components.estimator import TargetEstimator
from orchestrator.core.scenario import load_scenario

SIGMAS = (0.1, 0.01, 0.01)   # the estimator's default declared noise (delta, alpha, beta)


def _noisy(gen, r, body, sigmas):
    z = measure(r, body[3], body[4])
    return tuple(z[i] + sigmas[i] * gen.standard_normal() for i in range(3))


def _run(est, seconds, seed=1, true_sigmas=SIGMAS, q_a=0.01, r0=(20.0, 5.0, 3.0),
         vd=(0.3, -0.1, 0.05), fresh=None):
    """Drive ``est`` with noisy measurements of a CWNA target (the filter's own model).

    Returns the outputs at every instant (an array, columns of OUTPUTS) and the times.
    """
    gen = np.random.default_rng(seed)
    n = int(round(seconds / H))
    rs, _, bodies = simulate_truth(gen, n, r0, vd, q_a)
    out = []
    for k in range(n):
        is_fresh = (k % EVERY == 0) if fresh is None else fresh(k)
        z = _noisy(gen, rs[k], bodies[k], true_sigmas) if is_fresh else (0.0, 0.0, 0.0)
        out.append(est.evaluate(inputs(z, is_fresh, bodies[k])))
        est.advance(H)
    return np.array(out), np.arange(n) * H


# -- the chi-square distribution and the pieces -------------------------------------------------
@pytest.mark.parametrize("dof", [3, 60, 300, 3000])
def test_chi_square_quantiles_against_scipy(dof):
    """chi2_cdf and chi2_ppf against scipy.stats.chi2; tolerance 1e-9 relative: the series and
    continued fraction converge to ~1e-15 and the bisection stops at 1e-13 relative."""
    from scipy.stats import chi2  # not at collection

    for p in (0.0005, 0.005, 0.025, 0.5, 0.975, 0.995, 0.9995):
        x = mon.chi2_ppf(p, dof)
        assert x == pytest.approx(chi2.ppf(p, dof), rel=1e-9), (p, dof)
        assert mon.chi2_cdf(x, dof) == pytest.approx(p, rel=1e-9)
    for x in (0.1, 0.5 * dof, dof, 2.0 * dof):
        assert mon.chi2_cdf(x, dof) == pytest.approx(chi2.cdf(x, dof), rel=1e-9, abs=1e-300)
    with pytest.raises(ValueError):
        mon.chi2_ppf(1.0, dof)


def test_acceptance_region_is_the_two_sided_region_of_the_mean():
    """(M2): [chi2inv(a/2, 3N), chi2inv(1 - a/2, 3N)] / N (BLK 5.4.2); the defaults N = 20,
    a = 0.01 give [1.78, 4.60]."""
    from scipy.stats import chi2  # not at collection

    lo, hi = mon.acceptance_region(20, 0.01)
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.005, 0.995], 60) / 20), rel=1e-9)
    assert (round(lo, 2), round(hi, 2)) == (1.78, 4.60)
    assert TargetEstimator().nis_bounds == (lo, hi)


def test_window_and_adaptation_laws():
    """(M1) keeps the last N; (M3) starts when the window fails high, then multiplies s by
    lambda + (1 - lambda) eps / 3, in [1, s_max], and stops back at 1."""
    w = ()
    for v in range(25):
        w = mon.push(w, float(v), 20)
    assert w == tuple(float(v) for v in range(5, 25)) and mon.window_mean(w) == 14.5
    assert mon.window_mean(()) == 0.0
    hi, n = 4.6, 20
    calm, loud = (3.0,) * n, (9.0,) * n
    assert mon.adapt_scale(1.0, 16.0, 0.95, 100.0, calm, n, hi) == 1.0   # at 1: only the test
    assert mon.adapt_scale(1.0, 9.0, 0.95, 100.0, loud[:-1], n, hi) == 1.0  # starts it,
    assert mon.adapt_scale(1.0, 9.0, 0.95, 100.0, loud, n, hi) == 3.0    # at eps_bar / 3
    assert mon.adapt_scale(2.0, 3.0, 0.95, 100.0, calm, n, hi) == 2.0    # at its dof: kept
    assert mon.adapt_scale(2.0, 9.0, 0.95, 100.0, calm, n, hi) == pytest.approx(
        2.0 * (0.95 + 0.05 * 3))
    assert mon.adapt_scale(2.0, 0.0, 0.95, 100.0, calm, n, hi) == pytest.approx(1.9)  # relaxes
    assert mon.adapt_scale(1.02, 0.0, 0.95, 100.0, calm, n, hi) == 1.0  # never below 1
    assert mon.adapt_scale(99.0, 16.27, 0.95, 100.0, calm, n, hi) == 100.0  # nor above s_max


# -- a consistent filter, a wrong noise, outliers, restarts, blackouts -----------------------------
@pytest.mark.parametrize("adapt", [0, 1])
def test_a_consistent_filter_is_valid_and_keeps_its_noise(adapt):
    """On its own model with the declared noise (60 s, 600 measurements): valid after the
    settle time and a full window, the failing windows about as rare as the significance says.

    Two-sided 1 % per window, the windows overlapping (one failure lasts for several
    instants): measured 99.1 % (adapt 0) and 99.3 % (adapt 1) of the instants after 3 s
    valid; asserted >= 95 %. With the adaptation r_scale stays at 1 but for the windows that
    fail high by chance (measured mean 1.011; asserted < 1.05: the law running at s = 1, as
    it did before it was started by the test, measured 1.11 here) and no restart happens.
    """
    est = TargetEstimator({"adapt": adapt})
    y, t = _run(est, 60.0)
    after = t >= 3.0
    assert np.all(y[t < 2.0, OUT["valid"]] == 0.0)                       # settling (M4)
    share = y[after, OUT["valid"]].mean()
    print(f"adapt {adapt}: valid {share:.4f}, r_scale mean {y[after, OUT['r_scale']].mean():.3f}")
    assert share >= 0.95
    assert y[-1, OUT["n_restarts"]] == 0.0
    scale = y[after, OUT["r_scale"]]
    assert np.all(scale >= 1.0) and (scale.mean() < 1.05 if adapt else np.all(scale == 1.0))


def test_a_noise_three_times_the_declared_one_is_seen_and_adapted_to():
    """The sensor's noise is 3 times the declared one (the NIS about 9 times its dof).

    Without adaptation the gate rejects most samples and the filter restarts again and
    again, and valid says so: 0 at every instant after 3 s (measured: none valid, the
    windowed NIS 13.5 in the median, above the region's 4.60; 23 restarts in 60 s). With it
    r_scale finds the factor 9 on R_z (measured 9.4 over the last 30 s; asserted within
    6-13: the estimate of a variance from about 1 / (1 - lambda) = 20 NIS each of relative
    spread 0.8), the restarts stop, and the filter is consistent again (valid >= 90 % of the
    last 30 s; measured 100 %).
    """
    true = tuple(3.0 * s for s in SIGMAS)
    est = TargetEstimator({"adapt": 0})
    y, t = _run(est, 60.0, true_sigmas=true)
    assert np.all(y[t >= 3.0, OUT["valid"]] == 0.0)
    assert np.median(y[t >= 3.0, OUT["nis_avg"]]) > est.nis_bounds[1]
    assert y[-1, OUT["n_restarts"]] >= 10
    est = TargetEstimator({"adapt": 1})
    y, t = _run(est, 60.0, true_sigmas=true)
    late = t >= 30.0
    print(f"r_scale {y[late, OUT['r_scale']].mean():.2f}, valid {y[late, OUT['valid']].mean():.3f}")
    assert 6.0 < y[late, OUT["r_scale"]].mean() < 13.0
    assert y[late, OUT["n_restarts"]].min() == y[-1, OUT["n_restarts"]]   # no more restarts
    assert y[late, OUT["valid"]].mean() >= 0.90


def test_one_gated_outlier_does_not_fail_the_window_a_run_of_them_does():
    """(M1): each NIS enters capped at the gate (16.27): one outlier adds at most
    (16.27 - 3) / 20 = 0.66 to the mean of a consistent window (about 3), which stays inside
    [1.78, 4.60]; three in a row add about 2 and fail it (then the window forgets them)."""
    est = TargetEstimator({"adapt": 0})
    _run(est, 10.0, seed=4)
    base = est.evaluate(inputs((0.0, 0.0, 0.0), False, vehicle(10.0)))
    assert base[OUT["valid"]] == 1.0

    def outlier(e):
        body = vehicle(e.t)
        e.evaluate(inputs((0.0, 0.0, 0.0), False, body))
        x, _ = e.posterior()
        z = list(measure(x[:3], body[3], body[4]))
        z[0] += 5.0                                        # 50 sigma
        y = e.evaluate(inputs(z, True, body))
        e.advance(H)
        return y

    one = copy.deepcopy(est)
    y = outlier(one)
    assert y[OUT["rejected"]] == 1.0 and y[OUT["nis"]] > 1000.0
    assert y[OUT["nis_avg"]] <= base[OUT["nis_avg"]] + (16.27 - 0.0) / 20 + 1e-12
    assert y[OUT["valid"]] == 1.0
    for _ in range(2):
        y = outlier(est)
    y = outlier(est)
    assert y[OUT["rejected"]] == 1.0 and y[OUT["valid"]] == 0.0
    assert y[OUT["nis_avg"]] > est.nis_bounds[1]


def test_a_restart_is_never_valid_and_settles():
    """A 5 m jump: max_rejects rejections, then the restart (E6), counted in n_restarts; valid
    is 0 from the fourth rejection at the latest (each adds about (16.27 - 3) / 20 = 0.66 to
    the windowed NIS: three or four of them take it above 4.60) through the restart, and for
    at least settle = 2 s after it; it is back within 6 s (measured 2.7 s: the rejected NIS
    leave the window and the inflated r_scale relaxes)."""
    est = TargetEstimator()
    gen = np.random.default_rng(5)
    rs, _, bodies = simulate_truth(gen, 3000, (20.0, 5.0, 3.0), (0.3, -0.1, 0.05), 0.01)
    ys = []
    for k in range(3000):
        fresh = k % EVERY == 0
        z = _noisy(gen, rs[k], bodies[k], SIGMAS) if fresh else (0.0, 0.0, 0.0)
        if fresh and k >= 1000:
            z = (z[0] + 5.0, z[1], z[2])                   # the target is 5 m further away
        ys.append(est.evaluate(inputs(z, fresh, bodies[k])))
        est.advance(H)
    y = np.array(ys)
    t = np.arange(3000) * H
    assert y[999, OUT["valid"]] == 1.0 and y[999, OUT["n_restarts"]] == 0.0
    k_restart = 1000 + EVERY * int(est.p.max_rejects)
    assert y[k_restart, OUT["n_restarts"]] == 1.0 and y[k_restart - 1, OUT["n_restarts"]] == 0.0
    assert np.all(y[1030:k_restart + int(est.p.settle / H), OUT["valid"]] == 0.0)
    back = np.flatnonzero((y[:, OUT["valid"]] == 1.0) & (t > t[k_restart]))
    print(f"valid again {t[back[0]] - t[k_restart]:.2f} s after the restart")
    assert back.size and t[back[0]] - t[k_restart] < 6.0
    assert y[-1, OUT["n_restarts"]] == 1.0


def test_a_single_sample_then_nothing_is_never_valid():
    """p_dropout = 1 (one sample arrives, then none): the estimate dead-reckons, and nothing
    claims validity: within settle of the initialisation first, then past the timeout, and
    the window never holds a single NIS."""
    est = TargetEstimator()
    y, _ = _run(est, 10.0, fresh=lambda k: k == 0)
    assert np.all(y[:, OUT["valid"]] == 0.0)
    assert np.all(y[:, OUT["nis_avg"]] == 0.0) and y[-1, OUT["var_r_xi"]] > y[0, OUT["var_r_xi"]]


def test_a_blackout_invalidates_at_the_timeout_and_the_window_starts_again():
    """Measurements for 10 s, none for 5 s, then again: valid until the timeout (2 s after the
    last accepted measurement, to the step), 0 through the blackout, and after it 0 until the
    window holds nis_window = 20 new NIS (2 s at 10 Hz): the NIS from before the gap say
    nothing of the estimate after it (M4)."""
    est = TargetEstimator()
    y, t = _run(est, 20.0, fresh=lambda k: k % EVERY == 0 and not 1000 < k < 1500, seed=3)
    last = 1000                                            # the last sample before the gap
    timeout = int(round(est.p.timeout / H))
    # (the instant exactly timeout later is left out: t is a sum of steps, +- an ulp)
    assert np.all(y[last:last + timeout, OUT["valid"]] == 1.0)
    assert np.all(y[last + timeout + 1:1500 + 19 * EVERY, OUT["valid"]] == 0.0)
    assert y[1500, OUT["nis_avg"]] == y[1500, OUT["nis"]]  # the window starts again
    assert y[1500 + 20 * EVERY:, OUT["valid"]].mean() > 0.9


# -- the scaled noise and the std outputs ---------------------------------------------------------
def test_the_gate_and_the_update_use_the_scaled_noise():
    """(M3): with r_scale = s the NIS, the gate and the update use s R_z: the same numbers,
    to the bit, as a filter declared with sigmas sqrt(s) times larger and no adaptation."""
    est = TargetEstimator({"adapt": 0})
    _run(est, 5.0)
    est.r_scale = 4.0
    twin = copy.deepcopy(est)
    twin.r_diag = tuple(4.0 * r for r in est.r_diag)
    twin.r_scale = 1.0
    body = vehicle(est.t)
    x0, P0 = est.x, est.P                                 # the prior at this instant
    z = list(measure(x0[:3], body[3], body[4]))
    z[0] += 0.3
    ya = est.evaluate(inputs(z, True, body))
    yb = twin.evaluate(inputs(z, True, body))
    assert ya[OUT["nis"]] == yb[OUT["nis"]] and est.posterior() == twin.posterior()
    assert ya[OUT["rejected"]] == 0.0 and ya[OUT["r_scale"]] == 4.0
    _, h_r = es.measurement_jacobian(x0, body[3], body[4])
    hm = np.hstack([np.array(h_r), np.zeros((3, len(x0) - 3))])
    S = hm @ np.array(P0) @ hm.T + np.diag(4.0 * np.array(est.r_diag))
    nu = np.array([ya[OUT["nu_delta"]], ya[OUT["nu_alpha"]], ya[OUT["nu_beta"]]])
    # tolerance 1e-9 relative: a 3x3 inverse of a well-conditioned S in another order
    assert ya[OUT["nis"]] == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-9)


def test_std_outputs_are_the_root_diagonal_of_h_p_ht():
    """(M5): sd = sqrt(diag(H P H^T)) with the current theta, psi; 0 before initialisation;
    in raw mode the measurement's declared std. Tolerance 1e-12 relative: the same products."""
    est = TargetEstimator()
    y0 = est.evaluate(inputs((10.0, 0.1, 0.2), False, vehicle(0.0)))
    assert [y0[OUT[n]] for n in ("sd_delta", "sd_alpha", "sd_beta")] == [0.0, 0.0, 0.0]
    est.advance(H)
    _run(est, 3.0)
    body = (0.4, 0.1, -0.05, 0.3, -2.0)
    y = est.evaluate(inputs((0.0, 0.0, 0.0), False, body))
    x, P = est.posterior()
    _, h_r = es.measurement_jacobian(x, body[3], body[4])
    hm = np.hstack([np.array(h_r), np.zeros((3, len(x) - 3))])
    want = np.sqrt(np.diag(hm @ np.array(P) @ hm.T))
    got = [y[OUT[n]] for n in ("sd_delta", "sd_alpha", "sd_beta")]
    assert got == pytest.approx(list(want), rel=1e-12)
    assert 0.0 < got[0] < 0.1 and 0.0 < got[1] < 0.01      # less than one measurement's std
    raw = TargetEstimator({"mode": 1, "sigma_delta": 0.2})
    assert raw.evaluate(inputs((5.0, 0.0, 0.0), False, body))[OUT["sd_delta"]] == 0.0
    raw.advance(H)
    yr = raw.evaluate(inputs((5.0, 0.0, 0.0), True, body))
    assert [yr[OUT[n]] for n in ("sd_delta", "sd_alpha", "sd_beta")] == [0.2, 0.01, 0.01]
    assert yr[OUT["r_scale"]] == 1.0 and len(yr) == len(es.OUTPUTS)


# -- input timing (T1) ----------------------------------------------------------------------------
def _series(n, outlier_at=None, seed=9):
    """Inputs u_k at each instant (noisy 10 Hz measurements of a CWNA target, a turning
    vehicle); one 50-sigma range outlier at ``outlier_at``."""
    gen = np.random.default_rng(seed)
    rs, _, bodies = simulate_truth(gen, n, (15.0, 4.0, 2.0), (0.3, -0.1, 0.05), 0.01)
    us = []
    for k in range(n):
        fresh = k % EVERY == 0
        z = _noisy(gen, rs[k], bodies[k], SIGMAS) if fresh else (0.0, 0.0, 0.0)
        if k == outlier_at:
            z = (z[0] + 5.0, z[1], z[2])
        us.append(inputs(z, fresh, bodies[k]))
    return us


def test_gauss_seidel_inputs_with_timing_1_equal_the_aligned_feeding():
    """A Gauss-Seidel master sets the inputs of t_k+1 before the step from t_k and reads the
    outputs at t_k+1. With input_timing 1 (and the velocity held, own_motion 0, so that both
    propagate alike) the outputs read at each instant are, to the bit, those of a filter fed
    each instant's inputs at that instant (FMI's reading, input_timing 0): each measurement
    applied at its own instant, and the gated outlier's rejected = 1 read where it belongs.
    The old reading (input_timing 0 under Gauss-Seidel) applied each measurement one step
    early: its outputs differ from the first measurement after t0 on."""
    n, k_out = 600, 300
    us = _series(n, outlier_at=k_out)
    aligned = TargetEstimator({"own_motion": 0})
    gs = TargetEstimator({"own_motion": 0, "input_timing": 1})
    old = TargetEstimator({"own_motion": 0})
    ya, yg, yo = [aligned.evaluate(us[0])], [gs.evaluate(us[0])], [old.evaluate(us[0])]
    for k in range(n - 1):
        aligned.advance(H)
        ya.append(aligned.evaluate(us[k + 1]))
        gs.advance(H, us[k + 1])            # the inputs of t_k+1 with the step from t_k
        yg.append(gs.evaluate(us[k + 1]))   # read at t_k+1
        old.evaluate(us[k + 1])             # the old adapter: evaluated at t_k, committed
        old.advance(H)
        yo.append(old.evaluate(us[k + 1]))
    assert yg == ya
    assert ya[k_out][OUT["rejected"]] == 1.0
    assert [k for k, y in enumerate(yg) if y[OUT["rejected"]]] == [k_out]
    assert yo[EVERY] != ya[EVERY]


def test_gauss_seidel_own_motion_is_the_trapezoid_of_the_two_instants():
    """(T1), (E12): a vehicle whose velocity grows linearly (1 m/s2 along x, no rotation),
    a fixed target, one measurement at t0 then dead reckoning for 2 s. The trapezoid of
    v(t_k) and v(t_k+1) integrates a linear velocity exactly: the GS-fed filter with timing 1
    ends on the truth to round-off (asserted 1e-12 m). The aligned filter (timing 0) holds
    v over its first step (the extrapolation needs two instants): h^2 a / 2 = 5e-5 m. The old
    reading under Gauss-Seidel extrapolated to t + 1.5 h: h a per second of dead reckoning,
    0.02 m after 2 s."""
    a, n = 1.0, 200

    def u(k, fresh=False):
        return [10.0, 0.0, 0.0, 1.0 if fresh else 0.0, a * k * H, 0.0, 0.0, 0.0, 0.0]

    gs = TargetEstimator({"input_timing": 1})
    aligned, old = TargetEstimator(), TargetEstimator()
    for e in (gs, aligned, old):
        e.evaluate(u(0, True))
    for k in range(n):
        gs.advance(H, u(k + 1))
        aligned.advance(H)
        aligned.evaluate(u(k + 1))
        old.evaluate(u(k + 1, fresh=k == 0))  # (the old reading lost the sample of t0:
        old.advance(H)                       # the inputs of t1 replaced it at t0)
        old.evaluate(u(k + 1))
    gs.evaluate(u(n))
    travel = 0.5 * a * (n * H) ** 2                         # exact: a T^2 / 2
    err = {name: e.posterior()[0][0] - (10.0 - travel)
           for name, e in (("gs", gs), ("aligned", aligned), ("old", old))}
    assert abs(err["gs"]) < 1e-12
    assert err["aligned"] == pytest.approx(0.5 * H * H * a, rel=1e-6)
    assert err["old"] == pytest.approx(-a * H * n * H, rel=0.01)


def test_advance_with_the_next_inputs_evaluates_a_missed_instant():
    """(T1): with nothing evaluated at an instant, advance() evaluates the inputs it was
    handed for it at the previous step (those of this instant); at the first instant the
    given ones stand in. Without next inputs advance() still refuses to run blind."""
    us = _series(40)
    read, unread = (TargetEstimator({"input_timing": 1}) for _ in range(2))
    read.evaluate(us[1])                                   # what the unread one does at t0
    read.advance(H, us[1])
    unread.advance(H, us[1])                               # t0 never read: us[1] stands in
    for k in range(1, 39):
        read.evaluate(us[k])                               # read at every instant
        read.advance(H, us[k + 1])
        unread.advance(H, us[k + 1])                       # never read
    y = read.evaluate(us[39])
    assert unread.evaluate(us[39]) == y and y[OUT["var_r_xi"]] > 0.0   # initialised at 0.1 s
    with pytest.raises(es.InputError, match="before evaluate"):
        TargetEstimator().advance(H)


# -- the schemes, through the FMUs ---------------------------------------------------------------
SCENARIO = """
name = "estimator-timing"
connections = [
  "plant.xi -> target.xi", "plant.eta -> target.eta", "plant.zeta -> target.zeta",
  "plant.theta -> target.theta", "plant.psi -> target.psi",
  "target.delta -> estimator.delta_meas", "target.alpha -> estimator.alpha_meas",
  "target.beta -> estimator.beta_meas", "target.sample_fresh -> estimator.sample_fresh",
  "plant.u -> estimator.u", "plant.v -> estimator.v", "plant.w -> estimator.w",
  "plant.theta -> estimator.theta", "plant.psi -> estimator.psi",
]
[simulation]
stop = 25.0
step = 0.01
scheme = "gs"
[instances.plant]
fmu = "AuvPlant"
[instances.plant.parameters]
V_c_xi = 0.0
V_c_eta = 0.0
V_c_zeta = 0.0
[instances.target]
fmu = "TargetSensor"
[instances.target.parameters]
trajectory = 0
measure_chi = false
sigma_delta = 0.0
sigma_alpha = 0.0
sigma_beta = 0.0
T_s = 0.1
[instances.estimator]
fmu = "TargetEstimator"
[instances.estimator.parameters]
model = 0
q_a = 0.01
[[events]]
time = 0.01
variable = "plant.tau_u"
action = "override"
value = 40.0
[[events]]
time = 0.01
variable = "plant.tau_r"
action = "override"
value = 3.0
[[events]]
time = 20.05
variable = "estimator.delta_meas"
action = "bias"
value = 5.0
duration = 0.1
"""


@pytest.mark.fmu
@pytest.mark.closed_loop
def test_both_schemes_give_the_same_estimate_and_show_the_rejection(built_fmus, tmp_path):
    """One scenario under scheme = "gs" and "jacobi": an open-loop vehicle (40 N of thrust, a
    rudder moment: it speeds up to 1.5 m/s and circles), the paper's target (49) measured
    noise-free at 10 Hz, the estimator (CV, q_a = 0.01) between; at 20.1 s one sample is
    biased by 5 m (an event on estimator.delta_meas from 20.05 s to 20.15 s).

    The vehicle moves alike under both schemes (no input of the plant is connected). What
    the scheme changes: under Jacobi every connection is one step late, so the sensor
    measures the target at t_k+1 from the vehicle's pose at t_k (the range off by up to h |v|,
    1.5 cm here), and the estimator's outputs at t_k+1 come from the inputs of t_k. The
    estimate of the range, compared with the range from the recorded positions of the
    vehicle and the target at the same instant: within 2 mm under Gauss-Seidel (measured
    0.5 mm after 5 s: the CV filter's lag behind the target's acceleration), within
    h max|v| + 2 mm under Jacobi (measured 8.3 mm); the two estimates differ by at most
    h max|v| + 4 mm. With the old reading under Gauss-Seidel (input_timing 0: each
    measurement applied one step early) the error is about h |d delta / dt|, measured 1.7 cm:
    the tolerance fails it.

    ``rejected`` reads 1 in the recorded rows (every point recorded) at 20.1 s under
    Gauss-Seidel (the posterior at 20.1 s) and at 20.11 s under Jacobi (the outputs at 20.11
    s, the first point the master reads after the step that processed it), and nowhere else.
    """
    path = tmp_path / "timing.toml"
    path.write_text(SCENARIO)
    runs = {}
    for label, scheme, extra in (("gs", "gs", {}), ("jacobi", "jacobi", {}),
                                 ("old", "gs", {"estimator.input_timing": 0})):
        sc = load_scenario(path, {"scheme": scheme}, extra)
        assert sc.instances["estimator"].parameters.get("input_timing") == (
            1 if label == "gs" else (0 if label == "old" else None))
        rec = master_run(built_fmus, sc)
        a = np.array(rec.data).reshape(-1, len(rec.columns))
        runs[label] = {c: a[:, i] for i, c in enumerate(rec.columns)}
    t = runs["gs"]["time"]
    after = t >= 5.0
    for c in ("plant.xi", "plant.eta", "plant.zeta"):
        assert np.array_equal(runs["gs"][c], runs["jacobi"][c])      # the same vehicle path

    def error(r):
        true = np.sqrt((r["target.xi_d"] - r["plant.xi"]) ** 2
                       + (r["target.eta_d"] - r["plant.eta"]) ** 2
                       + (r["target.zeta_d"] - r["plant.zeta"]) ** 2)
        return np.abs(r["estimator.delta"] - true)[after]

    speed = np.sqrt(runs["gs"]["plant.u"] ** 2 + runs["gs"]["plant.v"] ** 2
                    + runs["gs"]["plant.w"] ** 2)
    shift = H * speed.max()
    worst = {k: error(r).max() for k, r in runs.items()}
    print({k: f"{v:.2e}" for k, v in worst.items()}, f"h max|v| {shift:.2e}")
    assert worst["gs"] < 2e-3
    assert worst["jacobi"] < shift + 2e-3
    assert worst["old"] > 2e-3 + 5e-3
    gap = np.abs(runs["gs"]["estimator.delta"] - runs["jacobi"]["estimator.delta"])[after]
    assert gap.max() < shift + 4e-3
    for label, when in (("gs", 20.1), ("jacobi", 20.11)):
        rejected = t[runs[label]["estimator.rejected"] == 1.0]
        assert rejected.tolist() == pytest.approx([when], abs=1e-9), (label, rejected)
    assert math.isclose(runs["gs"]["estimator.n_rejected"][t.searchsorted(20.1 - 1e-9)], 1.0)


# -- the orchestrator sets input_timing from the scheme (orchestrator/auv/timing.py) ---------------
LAG = Path(__file__).resolve().parent.parent / "scenarios" / "vehicles" / "lag-0.1.toml"


def _timing(tmp_path, text, overrides=None, sets=None, name="estimator"):
    path = tmp_path / "s.toml"
    path.write_text(text)
    sc = load_scenario(path, overrides, sets)
    return sc.instances[name].parameters.get("input_timing")


def test_the_scheme_sets_the_estimators_input_timing_unless_the_scenario_does(tmp_path):
    """Gauss-Seidel with the default order (the estimator's sources first): 1; Jacobi: not
    set (the FMU's 0); a value the scenario or --set gives is kept; an explicit order that
    steps the estimator before its sources, or a decimated estimator: not set. The estimator
    is found by role: a renamed instance gets it too."""
    text = LAG.read_text()
    assert _timing(tmp_path, text) == 1
    assert _timing(tmp_path, text, {"scheme": "jacobi"}) is None
    assert _timing(tmp_path, text, None, {"estimator.input_timing": 0}) == 0
    assert _timing(tmp_path, text, {"scheme": "jacobi"}, {"estimator.input_timing": 1}) == 1
    first = text.replace('scheme = "gs"',
                         'scheme = "gs"\norder = ["estimator", "plant", "target", "controller"]')
    assert _timing(tmp_path, first) is None
    decimated = text.replace('fmu = "TargetEstimator"', 'fmu = "TargetEstimator"\nrate = 2')
    assert _timing(tmp_path, decimated) is None
    renamed = re.sub(r"(?<![\w.])estimator(?=[.\]])", "ekf", text).replace(
        "instances.estimator", "instances.ekf")
    assert _timing(tmp_path, renamed, name="ekf") == 1
