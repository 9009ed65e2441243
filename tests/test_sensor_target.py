"""Tracking variables (3)-(5), (7), the sensor model and the target trajectories."""

from __future__ import annotations

import math
import random
import statistics
from typing import Any, List, Optional, Sequence, Tuple

import pytest

from components import sensor, target
from components import state as st
from components.sensor import (
    SensorModel,
    body_error,
    error_from_tracking,
    make_sensor_params,
    measure_true,
    sample_index,
    target_velocity_body,
    tracking_variables,
)
from components.variables import ParameterError


def test_round_trip_3_to_5(rng):
    for _ in range(100):
        e = [rng.uniform(-10, 10) for _ in range(3)]
        back = error_from_tracking(*tracking_variables(*e))
        assert max(abs(a - b) for a, b in zip(back, e)) < 1e-12


def test_atan2_quadrants():
    # target behind and to the left: atan of the ratio would give -pi/4, atan2 gives 3pi/4
    delta, alpha, beta = tracking_variables(-1.0, 1.0, 0.0)
    assert abs(alpha - 3 * math.pi / 4) < 1e-15
    # target below (zeta down positive): beta = -atan2(z_e, .) < 0
    _, _, beta = tracking_variables(1.0, 0.0, 1.0)
    assert abs(beta + math.pi / 4) < 1e-15
    assert tracking_variables(0.0, 0.0, 0.0) == (0.0, 0.0, -0.0)


def test_body_frame_conversions():
    assert body_error((1, 2, 3), 0.0, 0.0, (4, 6, 8)) == (3, 4, 5)
    chi = target_velocity_body(0.0, math.pi / 2, (1.0, 0.0, 0.0))
    assert max(abs(a - b) for a, b in zip(chi, (0.0, -1.0, 0.0))) < 1e-15
    chi = target_velocity_body(math.pi / 6, 0.0, (0.0, 0.0, 1.0))  # pitched nose up 30 deg
    assert max(abs(a - b) for a, b in zip(chi, (-0.5, 0.0, math.cos(math.pi / 6)))) < 1e-15


TRUE = (5.0, 0.1, -0.2, 0.5, 0.1, 0.0)


def test_noise_free_by_default():
    s = SensorModel(make_sensor_params())
    values, fresh = s.measure(0, 0, TRUE)
    assert values == TRUE and fresh


def test_noise_is_seeded_and_has_the_requested_spread():
    params = make_sensor_params({"sigma_delta": 0.1, "seed": 7})
    a, b = SensorModel(params), SensorModel(params)
    other = SensorModel(make_sensor_params({"sigma_delta": 0.1, "seed": 8}))
    xs = [a.measure(k, k, TRUE)[0][0] for k in range(2000)]
    assert xs == [b.measure(k, k, TRUE)[0][0] for k in range(2000)]
    assert xs != [other.measure(k, k, TRUE)[0][0] for k in range(2000)]
    # std of the sample std ~ sigma/sqrt(2n) = 1.6e-3; 0.01 is ~6 of those
    assert abs(statistics.pstdev(xs) - 0.1) < 0.01
    assert abs(statistics.fmean(xs) - 5.0) < 0.01  # std of the mean 2.2e-3


def test_noise_does_not_depend_on_evaluation_pattern():
    params = make_sensor_params({"sigma_alpha": 0.01})
    every, sparse = SensorModel(params), SensorModel(params)
    dense = [every.measure(k, k, TRUE)[0][1] for k in range(10)]
    assert sparse.measure(6, 6, TRUE)[0][1] == dense[6]


def test_bias_and_same_instant_reevaluation():
    s = SensorModel(make_sensor_params({"bias_delta": 0.5, "sigma_beta": 0.01}))
    v1, _ = s.measure(3, 3, TRUE)
    moved = (6.0,) + TRUE[1:]
    v2, fresh = s.measure(3, 3, moved)  # host re-set the inputs at the same instant
    assert v2[0] == 6.5 and fresh
    assert v1[2] == v2[2]  # same noise draw


def test_sample_period_holds_between_samples():
    params = make_sensor_params({"T_s": 0.1})
    s = SensorModel(params)
    out = []
    for k in range(25):
        t = k * 0.01
        true = (5.0 + t,) + TRUE[1:]
        out.append(s.measure(sample_index(k, t, 0.0, 0.1), k, true))
    assert [f for _, f in out].count(True) == 3  # k = 0, 10, 20
    assert all(v[0] == 5.0 for v, _ in out[:10])
    assert abs(out[10][0][0] - 5.1) < 1e-12 and out[15][0][0] == out[10][0][0]


def test_dropout_holds_the_last_sample():
    s = SensorModel(make_sensor_params({"p_dropout": 0.5}))
    fresh_count, last = 0, None
    for k in range(2000):
        true = (float(k),) + TRUE[1:]
        values, fresh = s.measure(k, k, true)
        if fresh:
            fresh_count += 1
            assert values[0] == float(k)
        else:
            assert values == last
        last = values
    # binomial: std 11 of 1000; 60 is more than 5 std
    assert abs(fresh_count - 1000) < 60


@pytest.mark.parametrize("name,value,fragment", [
    ("p_dropout", 1.5, "p_dropout = 1.5 is outside the allowed range [0, 1]"),
    ("sigma_delta", -0.1, "sigma_delta = -0.1 is outside the allowed range [0, inf)"),
    ("T_s", -1.0, "T_s = -1.0 is outside"),
])
def test_bad_sensor_parameters(name, value, fragment):
    with pytest.raises(ParameterError, match=fragment.replace("[", r"\[").replace("(", r"\(")
                       .replace(")", r"\)")):
        make_sensor_params({name: value})


# -- measure_chi and latency ------------------------------------------------------------------
class LegacySensor:
    """SensorModel.measure as it was before measure_chi and latency (commit 459e6c2), verbatim
    but for the docstrings: the reference the defaults must reproduce bit for bit."""

    def __init__(self, params: Any) -> None:
        self.p = params
        self.noise_free = (params.sigma_delta == params.sigma_alpha == params.sigma_beta
                           == params.sigma_chi == params.p_dropout == 0.0)
        self.exact = self.noise_free and (params.bias_delta == params.bias_alpha
                                          == params.bias_beta == 0.0)
        self._index: Optional[int] = None
        self._point: Optional[int] = None
        self._noise = (0.0,) * 6
        self._dropped = False
        self._held: Optional[Tuple[float, ...]] = None
        self._held_prev: Optional[Tuple[float, ...]] = None

    def draws(self, index: int) -> Tuple[Tuple[float, ...], float]:
        rng = random.Random(f"antsmc-sensor:{int(self.p.seed)}:{index}")
        g = rng.gauss
        return (g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0),
                g(0.0, 1.0)), rng.random()

    def measure(self, index: int, point: int, true: Sequence[float]) -> Tuple[Any, bool]:
        p = self.p
        if index != self._index:
            self._index = index
            self._point = point
            self._noise, uniform = ((0.0,) * 6, 1.0) if self.noise_free else self.draws(index)
            self._dropped = uniform < p.p_dropout and self._held is not None
            self._held_prev = self._held
        elif point != self._point:
            return self._held, False
        if self._dropped:
            return self._held_prev, False
        if self.exact:
            delta, alpha, beta, chi1, chi2, chi3 = true
            values = (max(0.0, delta + 0.0), alpha + 0.0, beta + 0.0, chi1 + 0.0, chi2 + 0.0,
                      chi3 + 0.0)
            self._held = values
            return values, True
        n = self._noise
        delta = true[0] + p.bias_delta + p.sigma_delta * n[0]
        alpha = true[1] + p.bias_alpha + p.sigma_alpha * n[1]
        beta = true[2] + p.bias_beta + p.sigma_beta * n[2]
        values = (max(0.0, delta), alpha, beta, true[3] + p.sigma_chi * n[3],
                  true[4] + p.sigma_chi * n[4], true[5] + p.sigma_chi * n[5])
        self._held = values
        return values, True


def bits(values: Sequence[float]) -> Tuple[str, ...]:
    """Floats by their hex: equal means equal bit for bit (-0.0 differs from 0.0)."""
    return tuple(float(v).hex() for v in values)


def pose_true(t: float) -> Tuple[float, ...]:
    """Noise-free values of a moving AUV against the paper's target at time ``t``."""
    p_d, v_d = target.Trajectory()(t)
    pose = (95.0 + 0.7 * t, 95.0 + 0.3 * math.sin(t), 95.0 - 0.2 * t, 0.1 * math.cos(3 * t),
            0.5 * t)
    return measure_true(pose[0:3], pose[3], pose[4], p_d, v_d)


H_TEST = 0.01


def run(s: SensorModel, n: int, t0: float = 0.0, h: float = H_TEST) -> List[Tuple[Any, bool]]:
    return [s.sample(k, t0 + k * h, t0, pose_true(t0 + k * h)) for k in range(n)]


DEFAULT_CASES = [
    {},
    {"T_s": 0.1},
    {"T_s": 0.033},
    {"T_s": 0.004},  # shorter than the step: samples are skipped
    {"bias_delta": 0.5, "bias_alpha": -0.01, "bias_beta": 0.02},
    {"sigma_delta": 0.1, "sigma_alpha": 0.01, "sigma_beta": 0.01, "sigma_chi": 0.05, "seed": 3},
    {"sigma_chi": 0.05, "T_s": 0.05},
    {"p_dropout": 0.3},
    {"p_dropout": 0.2, "T_s": 0.05, "sigma_delta": 0.02, "sigma_alpha": 0.002,
     "sigma_beta": 0.002, "seed": 11},
    {"p_dropout": 0.6, "bias_delta": -6.0, "sigma_delta": 1.0},  # delta clipped at 0
]


@pytest.mark.parametrize("overrides", DEFAULT_CASES)
def test_defaults_are_bit_identical_to_the_former_sensor(overrides):
    """latency = 0 and measure_chi = True: every value and flag as before, re-evaluations
    (with re-set inputs) at some points included."""
    params = make_sensor_params(overrides)
    assert params.latency == 0.0 and params.measure_chi is True
    new, old = SensorModel(params), LegacySensor(params)
    t0 = 2.0
    for k in range(400):
        t = t0 + k * H_TEST
        index = sample_index(k, t, t0, params.T_s)
        tries = [pose_true(t)]
        if k % 7 == 3:  # the host re-set the inputs at the same instant
            tries = [pose_true(t + 0.5), pose_true(t - 0.3), pose_true(t)]
        for true in tries:
            got, fresh = new.sample(k, t, t0, true)
            want, want_fresh = old.measure(index, k, true)
            assert bits(got) == bits(want) and fresh is want_fresh, (k, got, want)
            assert new.measure(index, k, true, t) == (got, fresh)  # measure: the same call


def test_zero_chi_without_velocity_measurement():
    noisy = {"sigma_delta": 0.1, "sigma_alpha": 0.01, "sigma_beta": 0.01, "sigma_chi": 0.05,
             "p_dropout": 0.2, "bias_delta": 0.3, "T_s": 0.05, "seed": 5}
    for overrides in ({}, noisy):
        with_chi = SensorModel(make_sensor_params(overrides))
        no_chi = SensorModel(make_sensor_params(dict(overrides, measure_chi=False)))
        for (a, fa), (b, fb) in zip(run(with_chi, 200), run(no_chi, 200)):
            assert bits(b[0:3]) == bits(a[0:3]) and fb is fa  # same draws, same dropouts
            assert bits(b[3:6]) == bits((0.0, 0.0, 0.0))
        assert any(v[3] != 0.0 for v, _ in run(SensorModel(make_sensor_params(overrides)), 5))
    # sigma_chi alone is ignored without chi: the sensor is noise-free
    assert SensorModel(make_sensor_params({"sigma_chi": 0.1, "measure_chi": False})).exact


@pytest.mark.parametrize("T_s,latency", [(0.1, 0.25), (0.1, 0.05), (0.1, 0.1), (0.0, 0.05),
                                         (0.0, 0.013)])
def test_latency_shows_the_sample_taken_latency_ago(T_s, latency):
    """Noise-free: the output at t is the true value at the last sample instant t_j with
    t_j + latency <= t; fresh exactly at t_j + latency (the first point at or after it)."""
    s = SensorModel(make_sensor_params({"T_s": T_s, "latency": latency}))
    out = run(s, 120)
    step = T_s or H_TEST
    instants = [j * step for j in range(200)]
    for k, (values, fresh) in enumerate(out):
        t = k * H_TEST
        shown = [tj for tj in instants if tj + latency <= t + 1e-9]
        if not shown:  # none due yet: the placeholder taken at t0
            assert values == pose_true(0.0) and not fresh
            continue
        # the sample instants are communication points here (T_s a multiple of h)
        t_j = round(shown[-1] / H_TEST) * H_TEST
        assert values == pose_true(t_j), (k, t_j)
        first_point = math.ceil((shown[-1] + latency) / H_TEST - 1e-6)
        assert fresh is (k == first_point), k
    fresh_points = [k for k, (_, f) in enumerate(out) if f]
    assert fresh_points[0] == math.ceil(latency / H_TEST - 1e-6)
    if T_s == 0.1 and latency == 0.25:
        assert fresh_points[:3] == [25, 35, 45]
        assert out[34][0] == pose_true(0.0) and out[35][0] == pose_true(0.1)
    assert len(s._pending) <= latency / step + 2  # trimmed as the samples are shown


@pytest.mark.parametrize("overrides", [
    {"p_dropout": 0.4, "seed": 2},
    {"p_dropout": 0.3, "sigma_delta": 0.1, "sigma_alpha": 0.01, "sigma_chi": 0.02,
     "bias_beta": 0.01, "seed": 9},
])
def test_latency_delays_the_sequence_dropouts_included(overrides):
    """T_s = 0: with a latency of d steps the output at point k + d is the undelayed output at
    point k, values and freshness (same draws, the same samples lost, the last one held)."""
    d = 7
    undelayed = run(SensorModel(make_sensor_params(overrides)), 300)
    delayed = run(SensorModel(make_sensor_params(dict(overrides, latency=d * H_TEST))), 300)
    for k in range(d):  # the placeholder: the sample of t0, not fresh
        assert bits(delayed[k][0]) == bits(undelayed[0][0]) and delayed[k][1] is False
    for k in range(300 - d):
        assert bits(delayed[k + d][0]) == bits(undelayed[k][0])
        assert delayed[k + d][1] is undelayed[k][1]
    lost = [k for k, (_, f) in enumerate(undelayed) if not f]
    assert 50 < len(lost) < 200  # the dropouts happen


def test_latency_with_a_sample_period_and_dropouts():
    """T_s = 0.05, latency 0.12: a lost sample is never shown (the previous one is held, not
    fresh); the others are shown at the first point >= t_j + latency."""
    params = make_sensor_params({"T_s": 0.05, "latency": 0.12, "p_dropout": 0.4, "seed": 4})
    undelayed = run(SensorModel(dict_params(params, latency=0.0)), 400)
    delayed = run(SensorModel(params), 400)
    taken = list(range(0, 400, 5))  # the sample points
    kept = [k for k in taken if undelayed[k][1]]
    assert 0 < len(taken) - len(kept) < len(taken) / 2 + 10
    for k, (values, fresh) in enumerate(delayed):
        due = [j for j in kept if j + 12 <= k]
        if not due:
            assert values == undelayed[0][0] and not fresh
            continue
        assert values == undelayed[due[-1]][0]
        assert fresh is (k == due[-1] + 12)


def dict_params(params: Any, **changes: Any) -> Any:
    return make_sensor_params(dict(vars(params), **changes))


@pytest.mark.parametrize("latency", [0.0, 0.03])
def test_placeholder_and_reevaluation_at_the_same_point(latency):
    """Re-set inputs at a point replace the sample taken there (never queued twice); before
    the first sample is due the outputs show the sample of t0, not fresh."""
    t0 = 5.0
    params = make_sensor_params({"latency": latency, "T_s": 0.02, "sigma_delta": 0.1})
    once, again = SensorModel(params), SensorModel(params)
    for k in range(40):
        t = t0 + k * H_TEST
        wrong = tuple(x + 1.0 for x in pose_true(t))
        for _ in range(3 if k % 2 == 0 else 1):
            again.sample(k, t, t0, wrong)
        a = once.sample(k, t, t0, pose_true(t))
        b = again.sample(k, t, t0, pose_true(t))
        assert bits(a[0]) == bits(b[0]) and a[1] is b[1], k
        assert st.same(st.snapshot(once), st.snapshot(again)), k
        if latency and t < t0 + latency - 1e-9:
            placeholder = once.sample(0, t0, t0, pose_true(t0)) if k == 0 else a
            assert a[0] == placeholder[0] and not a[1]
    assert len(once._pending) <= 2


def test_placeholder_follows_reset_inputs_at_t0():
    s = SensorModel(make_sensor_params({"latency": 0.1}))
    first = (7.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    s.sample(0, 0.0, 0.0, TRUE)
    assert s.sample(0, 0.0, 0.0, first) == (first, False)  # re-set at t0: the new values
    for k in range(1, 10):
        assert s.sample(k, k * 0.01, 0.0, TRUE) == (first, False)
    assert s.sample(10, 0.1, 0.0, TRUE) == (first, True)  # due at t0 + latency
    assert s.sample(11, 0.11, 0.0, TRUE) == (TRUE, True)


def test_true_outputs_are_not_delayed():
    """The adapter (in process, no build): delta_true, ... are of the current point; the
    measurement is the direct loop's call (SensorModel.sample)."""
    from fmus.target_sensor import TargetSensor

    slave = TargetSensor(instance_name="s")
    refs = {v.name: vr for vr, v in slave.vars.items()}
    slave.set_real([refs["latency"], refs["T_s"], refs["sigma_delta"]], [0.05, 0.02, 0.1])
    slave.set_boolean([refs["measure_chi"]], [False])
    slave.setup_experiment(0.0)
    names = sensor.OUTPUT_NAMES
    out_refs = [refs[n] for n in names]
    model = SensorModel(make_sensor_params({"latency": 0.05, "T_s": 0.02, "sigma_delta": 0.1,
                                            "measure_chi": False}))
    traj = target.Trajectory()
    in_refs = [refs[n] for n in sensor.INPUT_NAMES]
    for k in range(30):
        t = k * H_TEST
        pose = [95.0 + t, 95.0, 95.0 - t, 0.05, 0.3 * t]
        slave.set_real(in_refs, [p + 1.0 for p in pose])  # re-set at the same point below
        if k == 0:
            slave.exit_initialization_mode()
        slave.get_real(out_refs)
        slave.set_real(in_refs, pose)
        got = dict(zip(names, slave.get_real(out_refs)))
        p_d, v_d = traj(t)
        true = measure_true(pose[0:3], pose[3], pose[4], p_d, v_d)
        meas, fresh = model.sample(k, t, 0.0, true)
        assert [got[n] for n in sensor.OUTPUT_NAMES[0:6]] == list(meas)
        assert got["chi1"] == got["chi2"] == got["chi3"] == 0.0
        assert (got["delta_true"], got["alpha_true"], got["beta_true"]) == true[0:3]
        assert got["sample_fresh"] == (1.0 if fresh else 0.0)
        assert slave.do_step(t, H_TEST)
    assert slave._failure == ""


@pytest.mark.parametrize("value,fragment", [
    (-1.0, "latency = -1.0 is outside the allowed range [0, 60]"),
    (math.nan, "latency = nan is not finite"),
    (math.inf, "latency = inf is not finite"),
    (61.0, "latency = 61.0 is outside the allowed range [0, 60]"),
])
def test_bad_latency(value, fragment):
    with pytest.raises(ParameterError, match="latency") as err:
        make_sensor_params({"latency": value})
    assert fragment in str(err.value)


def test_state_round_trip_with_pending_samples():
    """Snapshot/restore (through bytes) with delayed samples waiting: both continue alike."""
    params = make_sensor_params({"latency": 0.2, "T_s": 0.03, "sigma_delta": 0.1,
                                 "sigma_chi": 0.01, "p_dropout": 0.3, "measure_chi": True})
    s = SensorModel(params)
    run(s, 47)
    assert len(s._pending) >= 5
    copy = st.restore(st.from_bytes(st.to_bytes(st.snapshot(s))))
    assert isinstance(copy, SensorModel) and copy._pending == s._pending
    for k in range(47, 200):
        t = k * H_TEST
        true = pose_true(t)
        a, b = s.sample(k, t, 0.0, true), copy.sample(k, t, 0.0, true)
        assert bits(a[0]) == bits(b[0]) and a[1] is b[1]
    # mid-point: restored after an evaluation, a re-evaluation at the same point agrees
    tree = st.snapshot(s)
    moved = tuple(x + 0.5 for x in pose_true(200 * H_TEST))
    b = st.restore(tree).sample(200, 2.0, 0.0, moved)
    assert s.sample(200, 2.0, 0.0, moved) == b


# -- target ----------------------------------------------------------------------------------
def test_paper_law_49():
    traj = target.Trajectory()
    pos, vel = traj(100.0)
    assert pos == (150.0, 100.0 + 50.0 * math.sin(1.0), 100.0 + 50.0 * math.sin(1.0))
    assert vel == (0.5, 0.5 * math.cos(1.0), 0.5 * math.cos(1.0))
    assert traj(0.0)[0] == (100.0, 100.0, 100.0)


@pytest.mark.parametrize("kind", [0, 1, 2, 3])
def test_velocity_is_derivative_of_position(kind):
    traj = target.Trajectory({"trajectory": kind, "w_c": 0.1, "V_eta": 0.2})
    for t in (3.3, 17.0, 41.7):
        (p1, _), (p0, _) = traj(t + 1e-6), traj(t - 1e-6)
        _, v = traj(t)
        fd = [(a - b) / 2e-6 for a, b in zip(p1, p0)]
        # central difference of smooth (or piecewise linear) motion: error << 1e-6
        assert max(abs(a - b) for a, b in zip(fd, v)) < 1e-6


def test_waypoints_end_and_loop():
    params = {"trajectory": 3, "waypoints": "0,0,0; 10,0,0; 10,10,0", "U_wp": 1.0}
    traj = target.Trajectory(params)
    assert traj(5.0)[0] == (5.0, 0.0, 0.0)
    assert traj(15.0)[0] == (10.0, 5.0, 0.0)
    assert traj(100.0) == ((10.0, 10.0, 0.0), (0.0, 0.0, 0.0))
    looped = target.Trajectory(dict(params, wp_loop=True))
    # closed path: 10 + 10 + 10*sqrt(2); after one lap it is back at the start
    lap = 20.0 + 10.0 * math.sqrt(2.0)
    assert max(abs(a) for a in looped(lap + 1e-9)[0]) < 1e-6


@pytest.mark.parametrize("text,fragment", [
    ("1,2,3", "must hold at least two points"),
    ("1,2,3; 4,x,6", "entry 2 '4,x,6' is not 'xi,eta,zeta'"),
    ("1,2,3; 1,2,3", "zero length"),
])
def test_bad_waypoints(text, fragment):
    with pytest.raises(ParameterError, match="waypoints") as err:
        sensor.make_sensor_params({"trajectory": 3, "waypoints": text})
    assert fragment in str(err.value)
