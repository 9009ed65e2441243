"""Unit tests of the WL-4 plant (1)-(2)."""

from __future__ import annotations

import math

import pytest
from scipy.integrate import solve_ivp

from components import plant
from components.plant import PlantDomainError, PlantModel
from components.variables import InputError, ParameterError


def random_state(rng, model):
    x = model.initial_state()
    x[plant.XI:plant.ZETA + 1] = [rng.uniform(-50, 50) for _ in range(3)]
    x[plant.THETA] = rng.uniform(-1.0, 1.0)
    x[plant.PSI] = rng.uniform(-3.0, 3.0)
    x[plant.U:plant.R + 1] = [rng.uniform(-1.5, 1.5) for _ in range(3)] + [
        rng.uniform(-0.5, 0.5) for _ in range(2)]
    return x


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
        d = plant.damping(model.p, *nu)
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
    d_u = plant.damping(model.p, -0.5, 0, 0, 0, 0)[0]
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
    with pytest.raises(PlantDomainError, match="theta = 1.5707963267948966 rad reached"):
        model.derivatives(0.0, x, (0, 0, 0), (0,) * 5)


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
    """Each coefficient multiplies its own term (values chosen so every term is distinct)."""
    names = plant.DAMPING_NAMES
    coef = {n: float(i + 1) for i, n in enumerate(names)}
    p = plant.make_plant_params(coef)
    u, v, w, q, r = 2.0, -3.0, 0.5, -0.25, 0.125
    d = plant.damping(p, u, v, w, q, r)
    c = coef
    expected = (
        c["X_u"] * u + c["X_uu"] * u * abs(u),
        c["Y_v"] * v + c["Y_vv"] * v * abs(v) + c["Y_uv"] * u * v + c["Y_ur"] * u * r
        + c["Y_rr"] * r * abs(r),
        c["Z_w"] * w + c["Z_ww"] * w * abs(w) + c["Z_uw"] * u * w + c["Z_uq"] * u * q
        + c["Z_qq"] * q * abs(q),
        c["M_q"] * q + c["M_qq"] * q * abs(q) + c["M_uw"] * u * w + c["M_uq"] * u * q
        + c["M_ww"] * w * abs(w),
        c["N_r"] * r + c["N_rr"] * r * abs(r) + c["N_uv"] * u * v + c["N_ur"] * u * r
        + c["N_vv"] * v * abs(v),
    )
    assert max(abs(a - b) for a, b in zip(d, expected)) < 1e-12
