"""Tracking variables (3)-(5), (7), the sensor model and the target trajectories."""

from __future__ import annotations

import math
import statistics

import pytest

from components import sensor, target
from components.sensor import (
    SensorModel,
    body_error,
    error_from_tracking,
    make_sensor_params,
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
    ("p_dropout", 1.0, "p_dropout = 1.0 is outside the allowed range [0, 1)"),
    ("sigma_delta", -0.1, "sigma_delta = -0.1 is outside the allowed range [0, inf)"),
    ("T_s", -1.0, "T_s = -1.0 is outside"),
])
def test_bad_sensor_parameters(name, value, fragment):
    with pytest.raises(ParameterError, match=fragment.replace("[", r"\[").replace("(", r"\(")
                       .replace(")", r"\)")):
        make_sensor_params({name: value})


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
