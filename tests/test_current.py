"""The ocean current (components/current.py, the OceanCurrent FMU) and the plant's current inputs.

Unit tier: each model against hand-derived values; the Gauss-Markov process (C3)-(C5) over a
long run against its stationary statistics within stated confidence bounds, its determinism
per seed, its bounds; the plant's relative-velocity form under a current that changes every
step. FMU tier (``fmu``): the built FMU validates, names bad parameters, simulates as the
component does; the plant's current inputs; ``scenarios/current-constant.toml`` through the
master equals ``scenarios/paper.toml`` bit for bit.
"""

from __future__ import annotations

import math
import random
from statistics import NormalDist

import numpy as np
import pytest

from components import current as cur
from components import plant
from components.variables import InputError, ParameterError

ROW = ("V_c_xi", "V_c_eta", "V_c_zeta", "V_c", "psi_c", "beta_c")


def same_bits(a, b) -> bool:
    """Equal to the bit, -0.0 differs from 0.0."""
    return all(x == y and math.copysign(1.0, x) == math.copysign(1.0, y) for x, y in zip(a, b))


# -- constant (C1)-(C2) -------------------------------------------------------------------------
def test_the_default_is_the_papers_current_exactly():
    """(0.5, 0, 0) m/s, every zero a +0.0 (the plant then computes what it computes with its
    parameters, bit for bit)."""
    out = cur.OceanCurrent().evaluate(0.0, (95.0, 95.0, 95.0))
    assert same_bits(out, (0.5, 0.0, 0.0, 0.5, 0.0, 0.0))


def test_constant_direction_by_hand():
    """(C1): V_c Rz(psi_c) Ry(beta_c) e_1; beta_c > 0 flows up (V_c_zeta < 0, zeta down)."""
    V, psi, beta = 0.8, 2.0, 0.3
    out = cur.OceanCurrent({"V_c0": V, "psi_c0": psi, "beta_c0": beta}).evaluate(
        5.0, (0.0, 0.0, 0.0))
    expected = (V * math.cos(beta) * math.cos(psi), V * math.cos(beta) * math.sin(psi),
                -V * math.sin(beta), V, psi, beta)
    assert np.allclose(out, expected, rtol=0, atol=1e-15)
    assert out[2] < 0.0  # upwards
    # the same rotation as the vehicle's (1): R(theta = beta, psi) e_1
    R = plant.rotation(beta, psi)
    assert np.allclose(out[:3], [V * R[i][0] for i in range(3)], rtol=0, atol=1e-15)


# -- tidal (C6) -----------------------------------------------------------------------------------
@pytest.mark.parametrize("t, phi, speed", [
    (0.0, 0.0, 0.2), (25.0, 0.0, 0.7), (50.0, 0.0, 0.2), (75.0, 0.0, -0.3), (100.0, 0.0, 0.2),
    (0.0, math.pi / 2, 0.7), (125.0, 0.0, 0.7), (44712.0 * 3 + 75.0, 0.0, None)])
def test_tidal_speed_at_known_instants(t, phi, speed):
    """V_c0 + A sin(2 pi t / T + phi) with V_c0 = 0.2, A = 0.5, T = 100 s: a quarter period
    is the crest, three quarters the trough (the flow reverses: V_c_xi < 0)."""
    params = {"model": cur.TIDAL, "V_c0": 0.2, "A_tide": 0.5, "T_tide": 100.0, "phi_tide": phi}
    if speed is None:  # the default period (M2), three periods and 75 s later
        params.pop("T_tide")
        speed = 0.2 + 0.5 * math.sin(2 * math.pi * 75.0 / 44712.0)
    out = cur.OceanCurrent(params).evaluate(t, (0.0, 0.0, 0.0))
    assert abs(out[3] - speed) < 1e-12 and abs(out[0] - speed) < 1e-12
    assert out[1] == 0.0 and out[2] == 0.0


# -- depth profile (C7)-(C8) ----------------------------------------------------------------------
@pytest.mark.parametrize("zeta, speed", [(50.0, 0.4), (80.0, 0.1), (0.0, 0.9), (130.0, -0.4)])
def test_linear_depth_profile(zeta, speed):
    """V_c0 + dV_dzeta (zeta - zeta_ref), direction fixed (a negative speed flows back)."""
    model = cur.OceanCurrent({"model": cur.PROFILE, "V_c0": 0.4, "dV_dzeta": -0.01,
                              "zeta_ref": 50.0, "psi_c0": 1.0})
    out = model.evaluate(0.0, (10.0, -3.0, zeta))
    assert abs(out[3] - speed) < 1e-12
    assert abs(out[0] - speed * math.cos(1.0)) < 1e-12
    assert abs(out[1] - speed * math.sin(1.0)) < 1e-12


@pytest.mark.parametrize("zeta, speed", [(-5.0, 0.1), (0.0, 0.1), (5.0, 0.3), (10.0, 0.5),
                                         (12.5, 0.45), (20.0, 0.3), (1e6, 0.3)])
def test_table_depth_profile_interpolates_and_clamps(zeta, speed):
    model = cur.OceanCurrent({"model": cur.PROFILE, "profile": "0:0.1; 10:0.5;\n20 : 0.3"})
    assert abs(model.evaluate(0.0, (0.0, 0.0, zeta))[3] - speed) < 1e-15


@pytest.mark.parametrize("text, fragment", [
    ("5:0.1", "must hold at least two entries"),
    ("0:0.1; x:0.2", "entry 2 'x:0.2' is not 'zeta:V'"),
    ("0:0.1:3; 1:0.2", "entry 1 '0:0.1:3' is not 'zeta:V'"),
    ("0:0.1; 0:0.2", "does not follow 0.0 m"),
    ("0:0.1; 1:nan", "entry 2 '1:nan' is not 'zeta:V' with two finite numbers"),
    ("0:0.1; 1:150", "beyond +-100 m/s"),
    ("-1e308:0; 1e308:0", "by a finite step"),
])
def test_bad_profiles_are_named(text, fragment):
    with pytest.raises(ParameterError) as err:
        cur.make_current_params({"model": cur.PROFILE, "profile": text})
    assert "current: parameter profile" in str(err.value) and fragment in str(err.value)
    cur.make_current_params({"model": cur.CONSTANT, "profile": text})  # other models: unused


def test_only_the_depth_profile_reads_the_position():
    for params in ({}, {"model": cur.TIDAL, "A_tide": 0.3}, {"model": cur.GAUSS_MARKOV}):
        model = cur.OceanCurrent(params)
        assert model.evaluate(7.0, (0.0, 0.0, 0.0)) == model.evaluate(7.0, (1e5, -3.0, 400.0))
    with pytest.raises(InputError, match="current: input zeta = nan is not finite"):
        cur.OceanCurrent().evaluate(0.0, (0.0, 0.0, math.nan))
    with pytest.raises(InputError, match="step size"):
        cur.OceanCurrent().advance(0.0)


# -- Gauss-Markov (C3)-(C5) -----------------------------------------------------------------------
H, T, SIGMA, N = 0.5, 5.0, 0.1, 100_000  # h/T = 0.1: N h = 10^4 T
GM = {"model": cur.GAUSS_MARKOV, "V_c0": 0.5, "T_V": T, "sigma_V": SIGMA, "V_min": -100.0,
      "V_max": 100.0, "psi_c0": 0.3, "T_psi": 2 * T, "sigma_psi": 0.2, "psi_min": -2 * math.pi,
      "psi_max": 2 * math.pi, "T_beta": T, "sigma_beta": 0.05, "seed": 7}


def run(params, n, h=H, reads=1):
    """The outputs at points 0 .. n-1 (``reads`` evaluations at each point) as an array."""
    model = cur.OceanCurrent(params)
    rows = []
    for k in range(n):
        for _ in range(reads):
            y = model.evaluate(k * h, (0.0, 0.0, 95.0), check=False)
        rows.append(y)
        model.advance(h)
    return np.array(rows)


@pytest.fixture(scope="module")
def long_run():
    return run(GM, N)


def test_the_first_steps_by_hand():
    """(C4) from the state: x_0 = the mean, x_{k+1} = x_0 + e^{-h/T} (x_k - x_0)
    + sigma sqrt(1 - e^{-2h/T}) n_k with n_k the k-th draws of Random("antsmc-current:7:k")."""
    model = cur.OceanCurrent(GM)
    V, psi = 0.5, 0.3
    for k in range(3):
        out = model.evaluate(k * H, (0.0, 0.0, 0.0))
        assert abs(out[3] - V) < 1e-15 and abs(out[4] - psi) < 1e-15
        rng = random.Random(f"antsmc-current:7:{k}")
        n_v, n_psi = rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0)
        V = 0.5 + math.exp(-H / T) * (V - 0.5) + SIGMA * math.sqrt(1 - math.exp(-2 * H / T)) * n_v
        psi = 0.3 + math.exp(-H / (2 * T)) * (psi - 0.3) + 0.2 * math.sqrt(
            1 - math.exp(-2 * H / (2 * T))) * n_psi
        model.advance(H)


def _ar1_bounds(rho, sigma, n):
    """Standard errors of the sample mean, variance and lag-1 autocorrelation of n samples of
    a stationary Gaussian AR(1) process x_{k+1} = rho x_k + e_k of variance sigma^2 (Bartlett's
    formulas for large n): the mean's variance sigma^2 (1 + rho) / ((1 - rho) n), the sample
    variance's 2 sigma^4 (1 + rho^2) / ((1 - rho^2) n), the lag-1 coefficient's
    (1 - rho^2) / n."""
    return (sigma * math.sqrt((1 + rho) / ((1 - rho) * n)),
            sigma ** 2 * math.sqrt(2 * (1 + rho ** 2) / ((1 - rho ** 2) * n)),
            math.sqrt((1 - rho ** 2) / n))


@pytest.mark.parametrize("column, mean, sigma, tau", [
    (3, 0.5, SIGMA, T), (4, 0.3, 0.2, 2 * T), (5, 0.0, 0.05, T)])
def test_gauss_markov_statistics_over_a_long_run(long_run, column, mean, sigma, tau):
    """Over 10^5 steps (h/T = 0.1 and 0.05, about 10^4 and 5000 time constants) the sample mean,
    variance and lag-1 autocorrelation lie within 4 standard errors of the stationary values
    m, sigma^2 and e^{-h/T} (C3)-(C4), the standard errors those of an AR(1) sequence, which
    the sampled process is exactly (:func:`_ar1_bounds`): a correct implementation fails with
    a probability of about 6e-5 per check, a wrong time constant or noise scaling by 10 %
    fails surely (the bounds are 3 % of sigma^2 and 0.5 % of rho). The bounds are far from
    these bounds (+-100 m/s, +-2 pi rad): no saturation. The correlation time from the lag-1
    coefficient, T = -h / ln(r_1), is within the bound that follows from r_1's."""
    x = long_run[:, column]
    rho = math.exp(-H / tau)
    se_mean, se_var, se_r1 = _ar1_bounds(rho, sigma, N)
    d = x - x.mean()
    r1 = float(np.dot(d[:-1], d[1:]) / np.dot(d, d))
    assert abs(x.mean() - mean) < 4 * se_mean
    assert abs(x.var() - sigma ** 2) < 4 * se_var
    assert abs(r1 - rho) < 4 * se_r1
    t_hat = -H / math.log(r1)
    assert abs(t_hat - tau) < 4 * se_r1 / (rho * abs(math.log(rho))) * tau


def test_the_three_processes_are_independent(long_run):
    """The sample correlation of two independent AR(1) sequences with coefficients a, b has
    the standard error sqrt((1 + a b) / ((1 - a b) n)); within 4 of it."""
    for i, j, (ta, tb) in ((3, 4, (T, 2 * T)), (3, 5, (T, T)), (4, 5, (2 * T, T))):
        ab = math.exp(-H / ta) * math.exp(-H / tb)
        corr = np.corrcoef(long_run[:, i], long_run[:, j])[0, 1]
        assert abs(corr) < 4 * math.sqrt((1 + ab) / ((1 - ab) * N)), (i, j, corr)


def test_the_components_follow_speed_and_direction(long_run):
    V, psi, beta = long_run[:, 3], long_run[:, 4], long_run[:, 5]
    assert np.allclose(long_run[:, 0], V * np.cos(beta) * np.cos(psi), rtol=0, atol=1e-15)
    assert np.allclose(long_run[:, 1], V * np.cos(beta) * np.sin(psi), rtol=0, atol=1e-15)
    assert np.allclose(long_run[:, 2], -V * np.sin(beta), rtol=0, atol=1e-15)


def test_deterministic_per_seed_and_independent_of_reads():
    a = run(GM, 300)
    assert np.array_equal(a, run(GM, 300, reads=4))  # reading outputs draws nothing
    assert np.array_equal(a, run(GM, 300))
    b = run(dict(GM, seed=8), 300)
    assert not np.any(a[1:, 3] == b[1:, 3])  # another seed: another sequence
    assert np.array_equal(a[0], b[0])  # both start at the means
    # sigma_psi = 0 leaves the speed's sequence as it is (one generator per point, fixed order)
    c = run(dict(GM, sigma_psi=0.0), 300)
    assert np.array_equal(a[:, 3], c[:, 3]) and np.all(c[:, 4] == 0.3)


def test_zero_noise_stays_at_the_mean_and_equals_the_constant_model():
    quiet = run(dict(GM, sigma_V=0.0, sigma_psi=0.0, sigma_beta=0.0), 50)
    constant = run({"V_c0": 0.5, "psi_c0": 0.3}, 50)
    assert np.array_equal(quiet, constant)


@pytest.mark.parametrize("c", [1.0, 2.0])
def test_bounds_hold_and_saturation_lowers_the_variance_as_derived(c):
    """Bounds at the mean +- c sigma: every value within them (C5); the stationary variance of
    the saturated process lies between the truncated normal's (h/T -> 0, where saturation acts
    as a reflecting barrier) and the clamped normal's (h/T -> infinity: independent samples
    clamped), derived for N(0, sigma^2): 1 - 2 c phi(c) / (2 Phi(c) - 1) and
    2 Phi(c) - 1 - 2 c phi(c) + 2 c^2 (1 - Phi(c)), times sigma^2 (c = 1: 0.291 and 0.516;
    c = 2: 0.774 and 0.921). The mean stays (symmetric bounds)."""
    nd = NormalDist()
    params = dict(GM, V_min=0.5 - c * SIGMA, V_max=0.5 + c * SIGMA, seed=11)
    x = run(params, 20_000)[:, 3]
    assert x.min() >= 0.5 - c * SIGMA and x.max() <= 0.5 + c * SIGMA
    assert np.mean((x == 0.5 - c * SIGMA) | (x == 0.5 + c * SIGMA)) > 0.0  # it does saturate
    truncated = 1 - 2 * c * nd.pdf(c) / (2 * nd.cdf(c) - 1)
    clamped = 2 * nd.cdf(c) - 1 - 2 * c * nd.pdf(c) + 2 * c * c * (1 - nd.cdf(c))
    assert truncated * SIGMA ** 2 < x.var() < clamped * SIGMA ** 2
    se_mean = _ar1_bounds(math.exp(-H / T), SIGMA, 20_000)[0]
    assert abs(x.mean() - 0.5) < 4 * se_mean


def test_gauss_markov_bounds_are_checked_around_the_means():
    with pytest.raises(ParameterError, match="parameter V_c0 = 3.5 m/s must lie within "
                                             "V_min = 0.0 and V_max = 3.0 m/s"):
        cur.make_current_params({"model": cur.GAUSS_MARKOV, "V_c0": 3.5})
    with pytest.raises(ParameterError, match="parameter psi_c0 = 1.0 rad must lie within"):
        cur.make_current_params({"model": cur.GAUSS_MARKOV, "psi_max": 0.5, "psi_c0": 1.0})
    cur.make_current_params({"model": cur.CONSTANT, "V_c0": 3.5})  # the bounds are the GM's


# -- the plant: the current from inputs, time-varying -----------------------------------------
def test_the_plant_with_the_current_given_equals_the_parameters_bit_for_bit():
    by_params = plant.PlantModel()
    by_inputs = plant.PlantModel({"current_source": 1, "V_c_xi": 0.0})  # parameters unused
    assert by_inputs.current_inputs and not by_params.current_inputs
    current = (0.5, 0.0, 0.0)
    x_p, x_i = by_params.initial_state(), by_inputs.initial_state(current)
    assert x_p == x_i
    for k in range(50):
        tau = (20.0 * math.sin(0.1 * k), 3.0, -2.0)
        x_p = by_params.step(0.01 * k, x_p, 0.01, tau)
        x_i = by_inputs.step(0.01 * k, x_i, 0.01, tau, current=current)
        assert x_p == x_i
        assert by_params.outputs(x_p) == by_inputs.outputs(x_i, current)
    with pytest.raises(InputError, match="input V_c_eta_in = inf is not finite"):
        by_inputs.step(0.0, x_i, 0.01, tau, current=(0.0, math.inf, 0.0))


def test_a_vehicle_at_rest_in_the_water_drifts_with_a_changing_current():
    """docs/plant.md: for a uniform current V_c(t) (held over each step, (C9)) the relative
    velocity obeys (2) unchanged, so a vehicle at rest in the water (nu_r = 0, no thrust, level)
    stays at rest in the water through every change of the current, and its position is the
    integral of the current: p_k = p_0 + h sum V_c,j. Each step's RK4 of a constant velocity is
    exact to round-off."""
    model = plant.PlantModel({"current_source": 1, "u_0": 0.4, "v_0": 0.1})
    gm = cur.OceanCurrent(dict(GM, sigma_V=0.2, T_V=2.0, sigma_psi=0.5, T_psi=3.0,
                               sigma_beta=0.1, T_beta=2.0, beta_c0=0.05))
    h = 0.05
    first = gm.evaluate(0.0, (95.0, 95.0, 95.0))[:3]
    x = model.initial_state(first)
    assert np.allclose(x[5:8], [0.4 - first[0], 0.1 - first[1], -first[2]], atol=1e-15)
    # start at rest in the water instead: over ground = the current at t0
    model = plant.PlantModel({"current_source": 1, "u_0": first[0], "v_0": first[1],
                              "w_0": first[2]})
    x = model.initial_state(first)
    assert x[5:10] == [0.0, 0.0, 0.0, 0.0, 0.0]
    p = np.array(x[0:3])
    for k in range(400):
        v_c = gm.evaluate(k * h, tuple(x[0:3]))[:3]
        x = model.step(k * h, x, h, (0.0, 0.0, 0.0), current=v_c)
        p += h * np.array(v_c)
        gm.advance(h)
        out = model.outputs(x, v_c)
        assert out[10:13] == (0.0, 0.0, 0.0) and x[8:10] == [0.0, 0.0]  # nu_r, q, r stay 0
        assert np.allclose(out[5:8], v_c, rtol=0, atol=1e-15)  # over ground: the current
    assert np.allclose(x[0:3], p, rtol=0, atol=1e-11)
    assert np.ptp(np.array(x[0:3]) - np.array([95.0, 95.0, 95.0])) > 1.0  # it moved


# -- FMU tier -----------------------------------------------------------------------------------
@pytest.mark.fmu
def test_the_fmu_validates_and_declares_its_interface(built_fmus):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    path = built_fmus["OceanCurrent"]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["V_c_xi"] == "m/s" and units["T_V"] == "s" and units["sigma_psi"] == "rad"
    assert units["dV_dzeta"] == "1/s" and units["zeta"] == "m"
    inputs = {"xi", "eta", "zeta"}
    assert all({v.name for v in u.dependencies} == inputs for u in md.outputs)
    assert [u.variable.name for u in md.outputs] == list(ROW)
    plant_md = read_model_description(str(built_fmus["AuvPlant"]))
    names = {v.name: v for v in plant_md.modelVariables}
    assert all(names[n].causality == "input" for n in ("V_c_xi_in", "V_c_eta_in", "V_c_zeta_in"))
    assert names["current_source"].causality == "parameter"
    assert all(u.dependencies == [] for u in plant_md.outputs)  # still no direct feed-through


@pytest.mark.fmu
@pytest.mark.parametrize("name, setter, value, fragment", [
    ("model", "setInteger", 4, "model = 4 is not one of {0: constant, 1: Gauss-Markov, "
                               "2: tidal, 3: depth profile}"),
    ("sigma_V", "setReal", -0.1, "parameter sigma_V = -0.1 is outside the allowed range [0, inf)"),
    ("T_psi", "setReal", 0.0, "parameter T_psi = 0.0 is outside the allowed range (0, inf)"),
    ("V_c0", "setReal", 150.0, "parameter V_c0 = 150.0 is outside the allowed range [-100, 100]"),
    ("beta_c0", "setReal", 2.0, "parameter beta_c0 = 2.0 is outside the allowed range"),
])
def test_bad_parameters_are_named(built_fmus, name, setter, value, fragment):
    from fmpy.fmi1 import FMICallException

    from orchestrator.core.fmi import load_slave

    s = load_slave(built_fmus["OceanCurrent"], "current")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        getattr(s.fmu, setter)([s.vr(name)], [value])
        with pytest.raises(FMICallException) as err:
            s.fmu.exitInitializationMode()
        assert err.value.status == 3
        assert fragment in s.last_error(), s.last_error()
    finally:
        s.free()


@pytest.mark.fmu
@pytest.mark.parametrize("params, fragment", [
    ({"model": 1, "V_c0": 3.5}, "parameter V_c0 = 3.5 m/s must lie within V_min = 0.0"),
    ({"model": 3, "profile": "0:0.1; 0:0.2"}, "parameter profile: entry 2: the depth 0.0 m"),
])
def test_bad_parameter_combinations_are_named(built_fmus, params, fragment):
    from fmpy.fmi1 import FMICallException

    from orchestrator.core.fmi import load_slave

    s = load_slave(built_fmus["OceanCurrent"], "current")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        for name, value in params.items():
            if isinstance(value, str):
                s.fmu.setString([s.vr(name)], [value])
            elif isinstance(value, int):
                s.fmu.setInteger([s.vr(name)], [value])
            else:
                s.fmu.setReal([s.vr(name)], [value])
        with pytest.raises(FMICallException):
            s.fmu.exitInitializationMode()
        assert fragment in s.last_error(), s.last_error()
    finally:
        s.free()


@pytest.mark.fmu
def test_the_fmu_simulates_the_component_bit_for_bit(built_fmus):
    """fmpy's simulate_fmu, Gauss-Markov and the depth profile: the outputs are the pure
    component's, point by point (same code, same draws: no tolerance)."""
    from fmpy import simulate_fmu

    h, n = 0.5, 200
    gm = {k: v for k, v in GM.items()}
    res = simulate_fmu(str(built_fmus["OceanCurrent"]), stop_time=n * h, step_size=h,
                       output_interval=h, start_values=gm, output=list(ROW))
    ref = run(GM, n + 1)
    assert len(res) == n + 1
    for j, name in enumerate(ROW):
        assert np.array_equal(res[name], ref[:, j]), name
    res = simulate_fmu(str(built_fmus["OceanCurrent"]), stop_time=10 * h, step_size=h,
                       output_interval=h, output=["V_c", "V_c_eta"],
                       start_values={"model": 3, "profile": "90:0.2; 100:0.6; 110:0.4",
                                     "zeta": 97.5, "psi_c0": math.pi / 2})
    assert np.all(np.abs(res["V_c"] - 0.5) < 1e-15)  # 0.2 + 0.75 (0.6 - 0.2)
    assert np.all(np.abs(res["V_c_eta"] - 0.5) < 1e-15)


@pytest.mark.fmu
def test_the_plant_holds_the_input_current_over_a_step(built_fmus):
    """current_source = 1: at t0 the initial state follows the current inputs (u = u_0 over
    ground, u_r = u_0 - the current); after a step the outputs are made with the current of
    that step, whatever the inputs say now (no direct feed-through)."""
    from orchestrator.core.fmi import load_slave

    s = load_slave(built_fmus["AuvPlant"], "plant")
    vr = {n: s.vr(n) for n in ("V_c_xi_in", "V_c_eta_in", "V_c_zeta_in", "u", "v", "w", "u_r",
                               "v_r", "w_r", "xi", "eta", "zeta")}
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.fmu.setInteger([s.vr("current_source")], [1])
        s.fmu.setReal([s.vr("u_0"), s.vr("v_0")], [0.3, -0.2])  # over ground
        s.fmu.exitInitializationMode()
        inputs = [vr["V_c_xi_in"], vr["V_c_eta_in"], vr["V_c_zeta_in"]]
        outs = [vr[n] for n in ("u", "v", "w", "u_r", "v_r", "w_r", "xi", "eta", "zeta")]
        s.fmu.setReal(inputs, [0.1, 0.0, 0.0])
        assert np.allclose(s.fmu.getReal(outs)[:6], [0.3, -0.2, 0.0, 0.2, -0.2, 0.0],
                           rtol=0, atol=1e-15)  # t0: u_r follows the inputs
        s.fmu.setReal(inputs, [0.3, -0.2, 0.0])  # the current of the first step: at rest in
        assert s.fmu.getReal(outs)[:6] == [0.3, -0.2, 0.0, 0.0, 0.0, 0.0]  # the water
        s.fmu.doStep(0.0, 0.1)
        first = s.fmu.getReal(outs)
        assert first[:6] == [0.3, -0.2, 0.0, 0.0, 0.0, 0.0]  # carried by the water: (2) at rest
        assert abs(first[6] - 95.03) < 1e-12 and abs(first[7] - 94.98) < 1e-12
        s.fmu.setReal(inputs, [-1.0, 1.0, 0.5])
        assert s.fmu.getReal(outs) == first  # held: the step's current, no feed-through
        s.fmu.doStep(0.1, 0.1)
        second = s.fmu.getReal(outs)
        assert second[:6] == [-1.0, 1.0, 0.5, 0.0, 0.0, 0.0]  # nu_r continuous at the change
        assert abs(second[6] - 94.93) < 1e-12 and abs(second[8] - 95.05) < 1e-12
    finally:
        s.free()


def _common(built_fmus, a, b):
    """The recordings of two scenarios through the master and their common columns."""
    from helpers import master_run

    ra, rb = master_run(built_fmus, a), master_run(built_fmus, b)
    cols = [c for c in ra.columns if c in rb.columns]
    return ra, rb, cols


@pytest.mark.fmu
@pytest.mark.parametrize("scheme", ["gs", "jacobi"])
def test_current_constant_equals_the_paper_bit_for_bit(built_fmus, scheme):
    """scenarios/current-constant.toml (the OceanCurrent FMU, constant model, wired into the
    plant's current inputs) gives the numbers of scenarios/paper.toml (the current from the
    plant's parameters) to the bit, in every common column at every point: the FMU outputs
    exactly (0.5, 0.0, 0.0) and the plant computes with it what it computes with its
    parameters, in the same order (measured: max difference 0 over 600 s, both schemes)."""
    from orchestrator.core.scenario import load_scenario

    overrides = {"stop": 20.0, "record_interval": 0.01, "scheme": scheme}
    paper = load_scenario("paper", overrides)
    const = load_scenario("current-constant", overrides)
    ra, rb, cols = _common(built_fmus, paper, const)
    assert len(cols) == len(ra.columns) and "plant.xi" in cols
    a = np.array([ra.column(c) for c in cols])
    b = np.array([rb.column(c) for c in cols])
    assert a.shape == b.shape == (len(cols), 2001)
    assert np.array_equal(a, b)
    assert np.all(np.array(rb.column("current.V_c_xi")) == 0.5)


@pytest.mark.fmu
def test_the_gauss_markov_scenario_is_deterministic_and_holds_the_current(built_fmus):
    """Two runs of scenarios/current-gauss-markov.toml are identical; the plant's over-ground
    velocity at t_{k+1} is u_r + R^T V_c(t_k): the current the step held (the current FMU's
    output at t_k, Gauss-Seidel, plant first)."""
    from helpers import fmu_dir

    from orchestrator.core.scenario import load_scenario
    from orchestrator.core.system import load_system

    sc = load_scenario("current-gauss-markov", {"stop": 10.0, "record_interval": 0.01})
    order = load_system(sc, fmu_dir(built_fmus), instantiate=False).order
    assert order == ["plant", "current", "target", "controller"]
    ra, rb, cols = _common(built_fmus, sc, sc)
    a = np.array([ra.column(c) for c in cols])
    assert np.array_equal(a, np.array([rb.column(c) for c in cols]))
    col = {c: np.array(ra.column(c)) for c in cols}
    vc = np.array([col["current.V_c_xi"], col["current.V_c_eta"], col["current.V_c_zeta"]])
    assert np.ptp(col["current.V_c"]) > 0.0 and np.ptp(col["current.psi_c"]) > 0.0
    theta, psi = col["plant.theta"][1:], col["plant.psi"][1:]
    a_, b_, c_ = vc[:, :-1]  # the current at t_k, held over [t_k, t_k+1]
    cu = np.cos(theta) * np.cos(psi) * a_ + np.cos(theta) * np.sin(psi) * b_ - np.sin(theta) * c_
    cv = -np.sin(psi) * a_ + np.cos(psi) * b_
    assert np.allclose(col["plant.u"][1:] - col["plant.u_r"][1:], cu, rtol=0, atol=1e-12)
    assert np.allclose(col["plant.v"][1:] - col["plant.v_r"][1:], cv, rtol=0, atol=1e-12)
    # the rows of t0: over ground at rest (u_0 = 0), relative to the water against the current
    assert col["plant.u"][0] == 0.0 and abs(col["plant.u_r"][0] + 0.5) < 1e-15


def test_the_direct_loop_does_not_cover_the_current_fmu():
    """orchestrator/auv/direct.py implements the paper's wiring (and the estimator's) only: a
    scenario with an OceanCurrent instance is refused, naming what it needs (docs/current.md)."""
    from orchestrator.auv.direct import run_direct
    from orchestrator.core.scenario import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match="the direct loop needs one AuvPlant"):
        run_direct(load_scenario("current-constant", {"stop": 0.1}))
