"""Unit tests of the WL-4 plant (1)-(2)."""

from __future__ import annotations

import math
import re

import pytest

from components import plant
from components.integrators import integrate
from components.plant import PlantDomainError, PlantModel, SingularPitchError
from components.variables import InputError, ParameterError


def random_state(rng, model):
    x = model.initial_state()
    x[plant.XI:plant.ZETA + 1] = [rng.uniform(-50, 50) for _ in range(3)]
    x[plant.THETA] = rng.uniform(-1.0, 1.0)
    x[plant.PSI] = rng.uniform(-3.0, 3.0)
    x[plant.U:plant.R + 1] = [rng.uniform(-1.5, 1.5) for _ in range(3)] + [
        rng.uniform(-0.5, 0.5) for _ in range(2)]
    return x


def damping(p, u, v, w, q, r):
    """The damping d_i of (2) written from the equation, the tests' own (not the model's).

    The model writes it once, inline in its right-hand side (the hot path); this is the
    independent route the energy balance and the by-hand test compare it with.
    """
    c = {n: getattr(p, n) for n in plant.DAMPING_NAMES}
    return (c["X_u"] * u + c["X_uu"] * u * abs(u),
            c["Y_v"] * v + c["Y_vv"] * v * abs(v) + c["Y_uv"] * u * v + c["Y_ur"] * u * r
            + c["Y_rr"] * r * abs(r),
            c["Z_w"] * w + c["Z_ww"] * w * abs(w) + c["Z_uw"] * u * w + c["Z_uq"] * u * q
            + c["Z_qq"] * q * abs(q),
            c["M_q"] * q + c["M_qq"] * q * abs(q) + c["M_uw"] * u * w + c["M_uq"] * u * q
            + c["M_ww"] * w * abs(w),
            c["N_r"] * r + c["N_rr"] * r * abs(r) + c["N_uv"] * u * v + c["N_ur"] * u * r
            + c["N_vv"] * v * abs(v))


def test_rotation_is_orthonormal_and_matches_eq1(rng):
    for _ in range(20):
        th, ps = rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)
        R = plant.rotation(th, ps)
        for i in range(3):
            for j in range(3):
                dot = sum(R[i][k] * R[j][k] for k in range(3))
                assert abs(dot - (1.0 if i == j else 0.0)) < 1e-14
        # first row of (1): xi_dot = u c(psi) c(theta) - v s(psi) + w s(theta) c(psi)
        u, v, w = 0.3, -0.2, 0.1
        cp, sp, ct, st = math.cos(ps), math.sin(ps), math.cos(th), math.sin(th)
        xi_dot = u * cp * ct - v * sp + w * st * cp
        assert abs(sum(R[0][k] * c for k, c in enumerate((u, v, w))) - xi_dot) < 1e-15


def test_kinematics_eq1_without_current(rng):
    model = PlantModel({"V_c_xi": 0.0})
    for _ in range(20):
        x = random_state(rng, model)
        dx = model.derivatives(0.0, x, (0, 0, 0), (0,) * 5)
        R = plant.rotation(x[plant.THETA], x[plant.PSI])
        nu = x[plant.U:plant.W + 1]
        for i in range(3):
            assert abs(dx[i] - sum(R[i][k] * nu[k] for k in range(3))) < 1e-14
        assert dx[plant.THETA] == x[plant.Q]
        assert abs(dx[plant.PSI] - x[plant.R] / math.cos(x[plant.THETA])) < 1e-14


@pytest.mark.parametrize("current_model", [0, 1])
def test_energy_balance_of_eq2(rng, current_model):
    """d/dt (kinetic + restoring energy) = sum(nu_i d_i) + sum(nu_i tau_i): Coriolis does no work.

    A sign slip in any Coriolis or restoring term of (2) breaks this identity.
    """
    model = PlantModel({"V_c_xi": 0.0, "current_model": current_model})
    m = (model.m11, model.m22, model.m33, model.m55, model.m66)
    for _ in range(20):
        x = random_state(rng, model)
        tau = (rng.uniform(-50, 50), rng.uniform(-5, 5), rng.uniform(-5, 5))
        dx = model.derivatives(0.0, x, tau, (0,) * 5)
        nu = x[plant.U:plant.R + 1]
        nu_dot = dx[plant.U:plant.R + 1]
        dE = sum(mi * a * b for mi, a, b in zip(m, nu, nu_dot)) + \
            model.mgh * math.sin(x[plant.THETA]) * x[plant.Q]
        d = damping(model.p, *nu)
        power = sum(a * b for a, b in zip(nu, d)) + nu[0] * tau[0] + nu[3] * tau[1] + nu[4] * tau[2]
        assert abs(dE - power) < 1e-9 * max(1.0, abs(power))


def test_relative_form_drifts_with_the_current():
    # at rest relative to the water (u_0 = V_c along xi at psi = 0) with no thrust: no force,
    # the vehicle drifts at V_c over ground for the whole run
    model = PlantModel({"u_0": 0.5})
    x = model.initial_state()
    assert x[plant.U] == 0.0
    for k in range(100):
        x = model.step(k * 0.05, x, 0.05, (0, 0, 0))
    y = dict(zip(plant.OUTPUT_NAMES, model.outputs(x)))
    # 500 RK4 sub-steps on a value ~100: round-off ~500 * eps(100) ~ 1e-11
    assert abs(y["xi"] - (95.0 + 0.5 * 5.0)) < 1e-10
    assert abs(y["u"] - 0.5) < 1e-15 and abs(y["u_r"]) < 1e-15


def test_additive_form_has_no_drift_but_a_force():
    model = PlantModel({"current_model": 1})
    dx = model.derivatives(0.0, model.initial_state(), (0, 0, 0), (0,) * 5)
    assert dx[plant.XI] == 0.0 and dx[plant.ETA] == 0.0 and dx[plant.ZETA] == 0.0
    # the water flows past at -0.5 m/s relative: drag pushes the vehicle along +xi
    d_u = damping(model.p, -0.5, 0, 0, 0, 0)[0]
    assert d_u > 0.0
    assert abs(dx[plant.U] - d_u / model.m11) < 1e-15


def test_both_current_forms_agree_without_current(rng):
    a = PlantModel({"V_c_xi": 0.0, "current_model": 0})
    b = PlantModel({"V_c_xi": 0.0, "current_model": 1})
    for _ in range(10):
        x = random_state(rng, a)
        assert a.derivatives(0, x, (1, 2, 3), (0,) * 5) == b.derivatives(0, x, (1, 2, 3), (0,) * 5)


def test_restoring_moment():
    model = PlantModel({"theta_0": 0.3, "V_c_xi": 0.0})
    dx = model.derivatives(0.0, model.initial_state(), (0, 0, 0), (0,) * 5)
    expected = -83.7 * 9.81 * 0.0118 * math.sin(0.3) / (22.27 + 27.84)
    assert abs(dx[plant.Q] - expected) < 1e-15


def test_disturbance_enters_with_minus_sign():
    model = PlantModel({"V_c_xi": 0.0})
    x = model.initial_state()
    dx = model.derivatives(0.0, x, (0, 0, 0), (10.0, 0, 0, 0, 0))
    assert abs(dx[plant.U] + 10.0 / model.m11) < 1e-15


@pytest.mark.parametrize("h", [0.01, 0.05])
def test_one_communication_step_is_accurate(h):
    """One FMU step (RK4, default max_substep 0.01 s) against solve_ivp (DOP853, rtol 1e-12).

    Measured: 4e-13 (h = 0.01) and 2e-12 (h = 0.05). Tolerance 1e-10: it fails for a single
    RK4 step over h = 0.05 without sub-steps (1.4e-9) and for an Euler step (4e-5 to 1e-3).
    """
    from scipy.integrate import solve_ivp  # not at collection

    model = PlantModel()
    x0 = model.initial_state()
    x0[plant.U:plant.R + 1] = [0.8, 0.1, -0.2, 0.05, -0.1]
    x0[plant.THETA] = 0.2
    tau = (80.0, 3.0, -2.0)
    x1 = model.step(0.0, x0, h, tau)
    ref = solve_ivp(lambda t, z: model.derivatives(t, z, tau, (0,) * 5), (0, h), x0,
                    method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    err = max(abs(a - b) for a, b in zip(x1[:plant.TU], ref[:plant.TU]))
    assert err < 1e-10, err


@pytest.mark.parametrize("name,value,fragment", [
    ("m", -1.0, "parameter m = -1.0 is outside the allowed range (0, inf)"),
    ("T_act", -0.1, "parameter T_act = -0.1 is outside the allowed range [0, inf)"),
    ("max_substep", 0.0, "parameter max_substep = 0.0 is outside the allowed range (0, inf)"),
    ("current_model", 2, "parameter current_model = 2 is not one of"),
    ("X_udot", 100.0, "m - X_udot (m11) = -16.3"),
    ("theta_0", 2.0, "parameter theta_0 = 2.0 is outside the allowed range (-1.5708, 1.5708)"),
    ("theta_limit", 0.0, "parameter theta_limit = 0.0 is outside the allowed range (0, 1.5708)"),
    ("theta_limit", math.pi / 2,
     "parameter theta_limit = 1.5707963267948966 is outside the allowed range (0, 1.5708)"),
    ("theta_limit", -0.5, "parameter theta_limit = -0.5 is outside the allowed range"),
    ("theta_limit", float("nan"), "parameter theta_limit = nan is not finite"),
    ("theta_0", -1.56, "|theta_0| = 1.56 rad must be below theta_limit = 1.55334 rad (89.00 deg)"),
    ("g", float("nan"), "parameter g = nan is not finite"),
])
def test_bad_parameters_are_named(name, value, fragment):
    with pytest.raises(ParameterError) as err:
        plant.make_plant_params({name: value})
    assert fragment in str(err.value)
    assert str(err.value).startswith("plant: ")


def test_unknown_parameter_is_named():
    with pytest.raises(ParameterError, match="unknown parameter 'mass'"):
        plant.make_plant_params({"mass": 80.0})


def test_singular_pitch_is_reported():
    model = PlantModel()
    x = model.initial_state()
    x[plant.THETA] = math.pi / 2
    with pytest.raises(SingularPitchError) as err:
        model.derivatives(0.0, x, (0, 0, 0), (0,) * 5)
    assert "theta = 1.5707963267948966 rad (90.00 deg) reached +-pi/2" in str(err.value)
    assert isinstance(err.value, PlantDomainError)


# -- the pitch limit theta_limit: the approach to the singularity of (1) at +-pi/2 ---------------

LIMIT = math.radians(89.0)  # the default theta_limit


def linear_pitch_plant(theta_0, q_0, max_substep):
    """No pitch damping, restoring moment or current, at rest: q stays q_0, theta = theta_0 + q t
    exactly (RK4 integrates a linear function exactly), so the crossing time is analytic."""
    return PlantModel({"theta_0": theta_0, "q_0": q_0, "max_substep": max_substep, "V_c_xi": 0.0,
                       "GM_L": 0.0, "M_q": 0.0, "M_qq": 0.0, "Z_qq": 0.0})


def parse(message):
    """(theta [rad], theta [deg], t [s], interpolated crossing [s]) from a limit message."""
    theta, deg = re.search(r"theta = (-?[0-9.]+) rad \((-?[0-9.]+) deg\)", message).groups()
    t = re.search(r"on the way to \+-pi/2 at t = ([0-9.e+-]+) s", message).group(1)
    t_c = re.search(r"crossing at t = ([0-9.e+-]+) s", message).group(1)
    return float(theta), float(deg), float(t), float(t_c)


def run_until_error(model, h, steps):
    x = model.initial_state()
    for k in range(steps):
        before = list(x)
        try:
            x = model.step(k * h, x, h, (0.0, 0.0, 0.0))
        except PlantDomainError as exc:
            assert x == before  # the caller's state is not modified
            return k, str(exc)
    raise AssertionError(f"no PlantDomainError in {steps} steps; theta = {x[plant.THETA]}")


def test_pitch_limit_is_detected_within_one_substep():
    """theta_0 = -1.4 rad, q = -2 rad/s: theta passes -89 deg at t* = (89 deg - 1.4)/2 = 0.0767 s,
    inside the second communication step (h = 0.05 s, five 0.01 s sub-steps).

    Measured: detected at the end of the sub-step 0.07 .. 0.08 s with theta = -1.5600 rad
    (-89.38 deg); the interpolated crossing is t* to round-off (linear motion).
    """
    q, dt = -2.0, 0.01
    model = linear_pitch_plant(-1.4, q, dt)
    k, message = run_until_error(model, 0.05, 10)
    t_star = (LIMIT - 1.4) / abs(q)
    theta, deg, t, t_c = parse(message)
    assert k == 1
    assert 0.0 <= t - t_star <= dt, message
    assert abs(t - 0.08) < 1e-12
    assert LIMIT <= abs(theta) <= LIMIT + abs(q) * dt + 1e-4, message  # 1e-4: 4 decimals printed
    assert abs(deg - math.degrees(theta)) < 0.01
    assert abs(t_c - t_star) < 1e-9, message
    assert "pi/2" in message and "theta_limit = 1.5533 rad (89.00 deg)" in message
    assert message.startswith("plant: pitch angle theta = -1.5600 rad (-89.38 deg) passed")


def test_pitch_limit_is_not_stepped_over_by_a_huge_substep():
    """q = -30 rad/s, one 0.05 s sub-step moves theta by 1.5 rad: the RK4 stages sample
    theta = -1.4, -2.15, -2.15, -2.9 rad, none near -pi/2, so the stage check alone steps over
    the singular point; the sub-step check does not."""
    q, dt = -30.0, 0.05
    model = linear_pitch_plant(-1.4, q, dt)
    x0 = model.initial_state()
    f = lambda s, z: model.derivatives(s, z, (0.0, 0.0, 0.0), (0.0,) * 5)  # noqa: E731
    stepped_over = integrate(f, 0.0, x0, 0.1, 2, "rk4")  # the route without the limit check
    assert stepped_over[plant.THETA] < -math.pi  # no error: passed -pi/2 unnoticed
    k, message = run_until_error(model, 0.1, 1)
    theta, _, t, t_c = parse(message)
    t_star = (LIMIT - 1.4) / abs(q)
    assert k == 0 and t == 0.05 and 0.0 <= t - t_star <= dt, message
    assert LIMIT <= abs(theta) <= LIMIT + abs(q) * dt
    assert abs(t_c - t_star) < 1e-9, message
    assert "theta = -1.4000 rad (-80.21 deg)" in message  # the last accepted sub-step
    assert "pi/2" in message


def test_stage_at_the_singularity_reports_the_last_accepted_substep():
    """A stage sample lands on -pi/2 (|cos| < 1e-6): the message names the last accepted
    sub-step (t = 0, theta = -1.4 rad), not the stage value."""
    dt = 0.05
    q = -(math.pi / 2 - 1.4) / (0.5 * dt)  # the second RK4 stage lands on theta = -pi/2
    model = linear_pitch_plant(-1.4, q, dt)
    with pytest.raises(PlantDomainError) as err:
        model.step(0.0, model.initial_state(), dt, (0.0, 0.0, 0.0))
    message = str(err.value)
    assert isinstance(err.value.__cause__, SingularPitchError)
    assert "in the sub-step after t = 0 s; theta there was -1.4000 rad (-80.21 deg)" in message
    assert "pi/2" in message


def test_a_blow_up_is_not_reported_as_the_pitch_singularity():
    """An unstable plant (X_u > 0) overflows; theta jumps from 8 deg to -1e73 rad in one sub-step.
    That is a divergence (orchestrator verdict "diverged": "non-finite", no "pi/2"), not an
    approach to +-pi/2."""
    model = PlantModel({"X_u": 1e7, "u_0": 1.0, "w_0": 0.1, "q_0": 0.01})
    k, message = run_until_error(model, 0.01, 10)
    assert "the state blew up (overflow towards non-finite values)" in message
    assert "pi/2" not in message and "t = 0.01 s to t = 0.02 s" in message
    # the same for an RK4 stage with a blown-up theta (the "theta = -86.39 rad" report)
    x = model.initial_state()
    message = str(model._stage_error(1.5, x, -86.39))
    assert "pi/2" not in message and "non-finite" in message and "-86.39 rad" in message
    message = str(model._stage_error(1.5, x, -math.pi / 2))
    assert "reached +-pi/2" in message
    assert "after t = 1.5 s; theta there was 0.0000 rad (0.00 deg)" in message


def test_state_beyond_the_limit_at_the_start_of_a_step_is_refused():
    model = PlantModel()
    x = model.initial_state()
    x[plant.THETA] = -1.56
    with pytest.raises(PlantDomainError, match=r"theta = -1.5600 rad \(-89.38 deg\) at the "
                       r"start of the step at t = 2.5 s is beyond theta_limit"):
        model.step(2.5, x, 0.01, (0.0, 0.0, 0.0))


@pytest.mark.parametrize("theta_0,q_0", [(0.2, 0.05), (1.5, 0.04), (-1.5, -0.04)])
def test_pitch_check_leaves_the_trajectory_bit_identical(theta_0, q_0):
    """Below the limit, step() is exactly integrate() (the check adds no floating-point
    operation to the trajectory). theta_0 = +-1.5 rad with q_0 = +-0.04 rad/s rises to
    |theta| = 1.5010 rad (86.0 deg) and turns back (restoring moment and damping)."""
    model = PlantModel({"theta_0": theta_0, "q_0": q_0, "u_0": 0.8, "v_0": 0.1, "r_0": -0.1})
    h = 0.05
    x = y = model.initial_state()
    peak = 0.0
    for k in range(100):
        tau = (80.0, 3.0 * math.sin(0.2 * k), -2.0)
        x = model.step(k * h, x, h, tau)
        f = lambda s, z, tau=tau: model.derivatives(s, z, tau, (0.0,) * 5)  # noqa: E731
        y = integrate(f, k * h, y, h, 5)
        y[plant.TU:] = tau
        assert x == y
        peak = max(peak, abs(x[plant.THETA]))
    assert peak < LIMIT


def test_nan_input_is_named():
    model = PlantModel()
    with pytest.raises(InputError, match="input tau_q = nan is not finite"):
        model.step(0.0, model.initial_state(), 0.01, (0.0, float("nan"), 0.0))


def test_actuator_limit():
    model = PlantModel({"tau_u_max": 5.0, "V_c_xi": 0.0})
    x = model.initial_state()
    dx = model.derivatives(0.0, x, (100.0, 0, 0), (0,) * 5)
    assert abs(dx[plant.U] - 5.0 / model.m11) < 1e-15
    x1 = model.step(0.0, x, 0.01, (-100.0, 0, 0))
    assert dict(zip(plant.OUTPUT_NAMES, model.outputs(x1)))["tau_u_act"] == -5.0


def test_actuator_lag_is_first_order():
    T = 0.5
    model = PlantModel({"T_act": T, "V_c_xi": 0.0})
    x = model.initial_state()
    for k in range(10):
        x = model.step(k * 0.01, x, 0.01, (10.0, 0, 0))
    # RK4 of a linear lag: error per step ~ 10 N * (h/T)^5/120 = 2.7e-10 N, ten steps ~2.7e-9 N;
    # an Euler-like or wrong-rate lag is off by ~1e-2 N
    assert abs(x[plant.TU] - 10.0 * (1.0 - math.exp(-0.1 / T))) < 1e-8


def test_step_does_not_mutate_state():
    model = PlantModel()
    x = model.initial_state()
    copy = list(x)
    model.step(0.0, x, 0.01, (10.0, 1.0, 1.0))
    assert x == copy


def test_damping_terms_by_hand():
    """Each coefficient multiplies its own term in the model's (2) (every term distinct).

    The model's damping is read from its right-hand side: the derivatives of the same state
    with and without the damping coefficients differ by d_i / m_ii (the other terms of (2)
    do not depend on them).
    """
    names = plant.DAMPING_NAMES
    coef = {n: float(i + 1) for i, n in enumerate(names)}
    with_d = PlantModel({**coef, "V_c_xi": 0.0})
    without = PlantModel({**{n: 0.0 for n in names}, "V_c_xi": 0.0})
    x = with_d.initial_state()
    x[plant.U:plant.R + 1] = [2.0, -3.0, 0.5, -0.25, 0.125]
    a = with_d.derivatives(0.0, x, (0, 0, 0), (0,) * 5)
    b = without.derivatives(0.0, x, (0, 0, 0), (0,) * 5)
    m = (with_d.m11, with_d.m22, with_d.m33, with_d.m55, with_d.m66)
    got = [mi * (ai - bi) for mi, ai, bi in zip(m, a[plant.U:plant.R + 1], b[plant.U:plant.R + 1])]
    expected = damping(with_d.p, 2.0, -3.0, 0.5, -0.25, 0.125)
    # the terms are O(10-100) N; the difference of two O(100) derivatives times m_ii loses a
    # few ulps of ~1e2: 1e-9 relative is far below any wrong coefficient (>= 1 in 20)
    assert max(abs(g - e) for g, e in zip(got, expected)) < 1e-9 * max(map(abs, expected))


def test_dynamics_closure_follows_the_disturbances_to_the_bit():
    """The closure of (1)-(2) kept between steps is the one of the current disturbances.

    It is rebuilt whenever tau_e changes in any bit (a -0.0 is another key than 0.0), kept
    while tau_e is the same, and never serves a stale tau_e: stepping with disturbances that
    change from step to step is exactly integrate() on derivatives() with the same tau_e.
    """
    model = PlantModel({"u_0": 0.8, "v_0": 0.1, "r_0": -0.1, "V_c_xi": 0.2})
    zero, neg_zero = (0.0,) * 5, (-0.0,) + (0.0,) * 4
    g = model.dynamics(zero)
    assert model.dynamics((0.0, 0.0, 0.0, 0.0, 0.0)) is g          # same bits: kept
    assert model.dynamics(neg_zero) is not g                       # -0.0: rebuilt
    assert model.dynamics(zero) is not g                           # and again for 0.0
    h = 0.05
    x = y = model.initial_state()
    schedule = [zero, zero, (5.0, 0.0, 0.0, 0.0, 0.0), (5.0, 0.0, 0.0, 0.0, 0.0), neg_zero,
                (0.0, -2.0, 1.0, 0.5, -0.5), zero]
    for k in range(35):
        tau, tau_e = (60.0, 2.0 * math.sin(0.3 * k), -1.0), schedule[k % len(schedule)]
        x = model.step(k * h, x, h, tau, tau_e)
        f = lambda s, z, tau=tau, te=tau_e: model.derivatives(s, z, tau, te)  # noqa: E731
        y = integrate(f, k * h, y, h, 5)
        y[plant.TU:] = tau
        assert x == y, k


def test_a_lowered_limit_bounds_what_the_lagged_actuator_delivers():
    """Issue #30, row 6: the thrust limit lowered to 5 N (a scenario event) while the lagged
    actuator (T_act = 0.1 s) delivers 20 N. Before: the limit clipped only the command, and
    the delivered thrust decayed from 20 N with the lag (18.6 N after 0.01 s, above 5 N for
    0.14 s). Now the limit in force bounds the delivered thrust at once: exactly 5 N after the
    first step (the command 30 N held at the limit), and inside the limit afterwards."""
    model = PlantModel({"V_c_xi": 0.0, "u_0": 0.5, "T_act": 0.1, "tau_u_max": 5.0,
                        "tau_q_max": 50.0, "tau_r_max": 50.0})
    x = list(model.initial_state())
    x[plant.TU], x[plant.TQ], x[plant.TR] = 20.0, 60.0, -1.0   # delivered before the event
    before = list(x)
    t, taus = 0.0, (30.0, 0.0, 0.0)
    for k in range(30):
        x = model.step(t, x, 0.01, taus, (0.0,) * 5)
        t += 0.01
        assert abs(x[plant.TU]) <= 5.0 and abs(x[plant.TQ]) <= 50.0, k
        if k == 0:
            assert x[plant.TU] == 5.0          # at the limit, the command beyond it
    assert before[plant.TU] == 20.0            # the caller's state is not modified
    # inside the limits nothing changes: the same step without the clip's branch
    y = list(model.initial_state())
    y[plant.TU] = 4.0
    a = model.step(0.0, y, 0.01, (3.0, 0.0, 0.0), (0.0,) * 5)
    free = PlantModel({"V_c_xi": 0.0, "u_0": 0.5, "T_act": 0.1})
    assert a == free.step(0.0, y, 0.01, (3.0, 0.0, 0.0), (0.0,) * 5)
