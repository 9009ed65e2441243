"""Unit tests of the robust mode's laws (R1)-(R8) and of the robust mode of the controller.

Hand-derived values: each law is a few arithmetic operations, so the expected numbers are
written out and compared with a tolerance of a few ulps (1e-12 relative), the round-off of
those operations.
"""

from __future__ import annotations

import math
import random

import pytest

from components import controller
from components import robust as rb
from components.controller import AntsmcController
from components.variables import ParameterError

OUT = {name: i for i, name in enumerate(controller.OUTPUT_NAMES)}
LIMITS = {"tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0}


def inputs(delta=10.0, alpha=0.0, beta=0.0, chi=(0.0, 0.0, 0.0), u=0.0, v=0.0, w=0.0, q=0.0,
           r=0.0, theta=0.0):
    return [delta, alpha, beta, *chi, u, v, w, q, r, theta]


# -- the laws -------------------------------------------------------------------------------
def test_saturation_R3():
    assert rb.sat(150.0, 100.0) == 100.0
    assert rb.sat(-150.0, 100.0) == -100.0
    assert rb.sat(42.0, 100.0) == 42.0
    assert rb.sat(1e13, 0.0) == 1e13          # 0: no limit


def test_pitch_envelope_R1():
    """q_c in [-k (theta_max + theta), k (theta_max - theta)]."""
    th_max, k = math.radians(55.0), 1.0
    q, active = rb.pitch_envelope(0.3, math.radians(50.0), th_max, k)
    assert active and q == pytest.approx(k * math.radians(5.0), rel=1e-12)
    q, active = rb.pitch_envelope(-0.3, math.radians(-54.0), th_max, k)
    assert active and q == pytest.approx(-k * math.radians(1.0), rel=1e-12)
    q, active = rb.pitch_envelope(0.05, 0.0, th_max, k)
    assert not active and q == 0.05
    # beyond the envelope the barrier commands the way back
    q, active = rb.pitch_envelope(0.0, math.radians(58.0), th_max, k)
    assert active and q == pytest.approx(-k * math.radians(3.0), rel=1e-12)


def test_rate_limited_filter_R2():
    """Exact first-order step, then the increment limited to rate_max h."""
    h, kappa = 0.01, 0.1
    free = rb.filter_step(0.0, 0.5, h, kappa, 0.0)
    assert free == pytest.approx(0.5 * (1.0 - math.exp(-0.1)), rel=1e-12)   # 0.04758
    limited = rb.filter_step(0.0, 0.5, h, kappa, 1.0)
    assert limited == pytest.approx(0.01, rel=1e-12)                      # 1 rad/s2 * 0.01 s
    assert rb.filter_rate(0.0, 0.5, kappa, 1.0) == 1.0
    assert rb.filter_rate(0.0, 0.05, kappa, 1.0) == pytest.approx(0.5, rel=1e-12)


def test_conditional_integration_R4():
    """Held only while saturated and only when e would push the demand further out."""
    # demand above +limit, e < 0 would raise the demand (tau ~ -k S): held
    assert rb.integral_step(0.2, -0.1, 0.01, 150.0, 100.0, True) == (0.2, True)
    # e > 0 brings the demand back: integrates
    i, held = rb.integral_step(0.2, 0.1, 0.01, 150.0, 100.0, True)
    assert not held and i == pytest.approx(0.201, rel=1e-12)
    # not saturated, or anti-windup off, or no limit: plain Euler
    assert rb.integral_step(0.2, -0.1, 0.01, 50.0, 100.0, True)[0] == pytest.approx(0.199)
    assert rb.integral_step(0.2, -0.1, 0.01, 150.0, 100.0, False)[0] == pytest.approx(0.199)
    assert rb.integral_step(0.2, -0.1, 0.01, 150.0, 0.0, True)[0] == pytest.approx(0.199)


def test_adaptive_gain_leakage_and_projection_R6_R7():
    # value + h (rate drive - leak (value - initial)) = 3 + 0.01 (0.2 * 5 - 0.05 * 2) = 3.009
    assert rb.adapt_gain(3.0, 0.2, 5.0, 0.01, 0.05, 1.0, 0.0, 0.0) == pytest.approx(3.009,
                                                                                     rel=1e-12)
    assert rb.adapt_gain(3.0, 0.2, 5e6, 0.01, 0.05, 1.0, 0.0, 20.0) == 20.0    # upper bound
    assert rb.adapt_gain(1.0, 0.2, 0.0, 0.01, 50.0, 0.0, 0.5, 20.0) == 0.5     # lower bound
    # with no drive, leakage alone decays towards the initial value: (1 - h sigma)^n
    v = 3.0
    for _ in range(100):
        v = rb.adapt_gain(v, 0.2, 0.0, 0.01, 0.05, 1.0, 0.0, 0.0)
    assert v - 1.0 == pytest.approx(2.0 * (1.0 - 0.0005) ** 100, rel=1e-12)


def test_adaptive_weights_R6_R7():
    w = rb.adapt_weights([1.0, -2.0], [0.5, 0.25], gain=4.0, h=0.01, leak=0.1, initial=0.0,
                         bound=0.0)
    # W_j + h gain sigma_j - h leak W_j
    assert w == pytest.approx([1.0 + 0.02 - 0.001, -2.0 + 0.01 + 0.002], rel=1e-12)
    w = rb.adapt_weights([1.0, -2.0], [0.5, 0.25], gain=1e6, h=0.01, leak=0.0, initial=0.0,
                         bound=3.0)
    assert w == [3.0, 3.0]


def test_rho_floor_R5():
    assert rb.rho_adapt(0.0, 0.1) == 0.1
    assert rb.rho_adapt(0.3, 0.1) == 0.3


# -- the robust mode of the controller --------------------------------------------------------
def test_paper_mode_is_the_default_and_ignores_robust_parameters():
    """mode = 0 gives the same outputs whatever the robust parameters (limits ignored)."""
    a = AntsmcController()
    b = AntsmcController(dict(LIMITS, theta_max=0.3, u_c_max=0.5))
    for _ in range(5):
        ya, yb = a.evaluate(inputs(delta=30.0)), b.evaluate(inputs(delta=30.0))
        assert ya == yb
        a.advance(0.01)
        b.advance(0.01)
    assert abs(ya[OUT["tau_u"]]) > 100.0      # the paper's law does not saturate


def test_robust_mode_outputs_saturated_commands_and_the_demand():
    ctrl = AntsmcController(dict(LIMITS, mode=1, u_c_max=10.0))
    y = ctrl.evaluate(inputs(delta=30.0))
    ctrl.advance(0.01)
    y = ctrl.evaluate(inputs(delta=30.0))
    assert abs(y[OUT["tau_u_demand"]]) > 100.0
    assert y[OUT["tau_u"]] == math.copysign(100.0, y[OUT["tau_u_demand"]])
    assert y[OUT["envelope"]] & 1                    # tau_u saturated flag


def test_robust_mode_commands_stay_in_their_envelope():
    """u_c, q_c, r_c clipped (R1); far from the target, nose up at 57 deg: q_c <= barrier."""
    p = dict(mode=1, u_c_max=2.0, q_c_max=0.5, r_c_max=0.5)
    ctrl = AntsmcController(p)
    y = ctrl.evaluate(inputs(delta=100.0, alpha=1.0, beta=-1.0, theta=math.radians(57.0)))
    pp = ctrl.p
    assert y[OUT["u_c"]] == 2.0
    assert abs(y[OUT["r_c"]]) <= 0.5
    barrier = pp.k_theta * (pp.theta_max - pp.theta_margin - math.radians(57.0))
    assert y[OUT["q_c"]] <= barrier + 1e-15
    assert y[OUT["envelope"]] & 64


def test_anti_windup_freezes_adaptation_while_saturated():
    """A constant error that saturates tau_u: the gains and weights do not move (R4), the
    integral does not wind up; with anti_windup off they do."""
    def run(aw):
        ctrl = AntsmcController(dict(LIMITS, mode=1, anti_windup=aw, sigma_leak=0.0,
                                     sigma_leak_W=0.0, u_c_max=10.0))
        for _ in range(200):
            y = ctrl.evaluate(inputs(delta=30.0))    # u = 0, u_c = 10 m/s: e_u = -10
            ctrl.advance(0.01)
        return ctrl, y
    held, y_held = run(True)
    free, y_free = run(False)
    ch_h, ch_f = held.channels[0], free.channels[0]
    assert ch_h.integral == 0.0 and ch_h.lam == held.p.lambda_min_u
    assert ch_h.k == held.p.k_min_u and ch_h.net.weights == [0.0] * 7
    assert ch_f.integral == pytest.approx(-20.0, rel=1e-9)   # 200 steps of -10 * 0.01
    assert ch_f.lam > ch_h.lam and ch_f.k > ch_h.k
    assert y_held[OUT["tau_u"]] == y_free[OUT["tau_u"]] == 100.0


def test_projection_bounds_the_gains_under_noise():
    """Random errors for 100 s: lambda_hat, k_hat and every weight reach their bounds and never
    pass them (R7); in the paper mode the same inputs drive lambda_hat and the weights past
    those bounds (the monotone laws (36), (47) have no bound)."""
    rng = random.Random(3)
    robust = AntsmcController(dict(mode=1, lambda_max_u=3.0, k_max_u=101.0, W_max_u=2.0))
    paper = AntsmcController()
    peak = [0.0, 0.0, 0.0]
    for _ in range(10000):
        x = inputs(delta=4.0 + rng.gauss(0.0, 0.5), alpha=rng.gauss(0.0, 0.1),
                   beta=rng.gauss(0.0, 0.1), u=rng.gauss(0.0, 0.5))
        for c in (robust, paper):
            c.evaluate(x)
            c.advance(0.01)
        ch = robust.channels[0]
        peak = [max(peak[0], ch.lam), max(peak[1], ch.k),
                max(peak[2], max(abs(w) for w in ch.net.weights))]
        assert ch.lam >= robust.p.lambda_min_u and ch.k >= robust.p.k_min_u
    assert peak == [3.0, 101.0, 2.0]          # the bounds were reached, never passed
    assert paper.channels[0].lam > 3.0
    assert max(abs(w) for w in paper.channels[0].net.weights) > 2.0


def test_rho_floor_cures_the_adaptation_stall():
    """e = 0 with S != 0 (the integral part): the paper's laws stop (rho = 0), the robust
    mode keeps adapting (rho_a = rho_min) in the direction that reduces S (W_dot ~ -S)."""
    for mode, moves in ((0, False), (1, True)):
        ctrl = AntsmcController(dict(mode=mode, sigma_leak_W=0.0, u_c_min=-10.0))
        y = ctrl.evaluate(inputs(delta=4.0))          # u_c = 0 = u: e_u = 0
        ctrl.channels[0].integral = 0.5               # S_u = 0.5
        y = ctrl.evaluate(inputs(delta=4.0))
        assert y[OUT["u_e"]] == 0.0 and y[OUT["S_u"]] == 0.5
        w0 = list(ctrl.channels[0].net.weights)
        ctrl.advance(0.01)
        dw = [a - b for a, b in zip(ctrl.channels[0].net.weights, w0)]
        if moves:
            assert all(d < 0.0 for d in dw)           # -gamma_W rho_min S sigma < 0
            assert dw[3] == pytest.approx(-10.0 * 0.1 * 0.5 * 0.01 * ctrl.channels[0].net
                                          .activations((0, 0, 0, 0, 0, 0))[3], rel=1e-12)
        else:
            assert dw == [0.0] * 7


@pytest.mark.parametrize("override,fragment", [
    ({"tau_u_max": -1.0}, "tau_u_max = -1.0 is outside the allowed range [0, inf)"),
    ({"theta_max": math.radians(90.0)}, "theta_max = 1.5707963267948966 is outside"),
    ({"theta_max": 0.5, "theta_margin": 0.6}, "theta_margin = 0.6 must be below theta_max"),
    ({"u_c_min": 1.0, "u_c_max": 0.5}, "u_c_min = 1.0 must be below u_c_max"),
    ({"k_min_q": 80.0, "k_max_q": 60.0}, "k_max_q = 60.0 is below k_min_q = 80.0"),
    ({"mode": 3}, "mode = 3 is not one of {0: paper, 1: robust}"),
    ({"sigma_leak": -0.1}, "sigma_leak = -0.1 is outside the allowed range [0, inf)"),
])
def test_bad_robust_parameters_are_named(override, fragment):
    with pytest.raises(ParameterError, match=".*" + fragment.replace("(", r"\(").replace(
            ")", r"\)").replace("[", r"\[").replace("{", r"\{").replace("}", r"\}")
            .replace("+", r"\+")):
        AntsmcController(override)


def test_backing_detector_and_turn_bias_R9():
    """The thrust low-pass follows tau_lp = tau (1 - exp(-t/T)) for a held thrust; below
    -backing_tau the laws (10)-(14) see alpha - turn_bias (the vehicle aims off by turn_bias)."""
    from components.guidance import virtual_laws

    p = dict(mode=1, backing_T=5.0, backing_tau=1.0, turn_bias=0.002, u_c_min=-10.0)
    ctrl = AntsmcController(p)
    # u = 1 m/s over ground with u_c = 0 (delta = delta_0): the demand is negative thrust
    x = inputs(delta=4.0, u=1.0)
    for _ in range(300):
        y = ctrl.evaluate(x)
        tau = y[OUT["tau_u"]]
        lp0 = ctrl.tau_u_lp
        ctrl.advance(0.01)
        assert ctrl.tau_u_lp == pytest.approx(lp0 + (1 - math.exp(-0.002)) * (tau - lp0),
                                              rel=1e-12)
    assert ctrl.tau_u_lp < -1.0
    x = inputs(delta=4.0, alpha=0.001, u=1.0)
    y = ctrl.evaluate(x)
    assert y[OUT["envelope"]] & 256
    pp = ctrl.p
    expected = virtual_laws(4.0, 0.001 - 0.002, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                            0.0, pp.delta_0, pp.k_delta, pp.k_beta, pp.k_alpha, pp.d_min,
                            pp.delta_min)
    assert y[OUT["r_c"]] == pytest.approx(expected[2], rel=1e-12)
    # not backing: no bias
    fresh = AntsmcController(p)
    assert not fresh.evaluate(x)[OUT["envelope"]] & 256


# -- (R10), (R11): what the controller derives from the declared vehicle -----------------------
def test_lag_limited_gain_R10_solves_the_phase_budget():
    """k with atan(k T_act) + k delay = phi_lag; the closed forms without one of the lags.

    Tolerance 1e-12 on the phase: the bisection runs to a relative 1e-15 in k.
    """
    phi = math.radians(25.0)
    for T, d in ((0.1, 0.0), (0.3, 0.0), (0.0, 0.25), (0.1, 0.45), (0.5, 0.05)):
        k = rb.lag_limited_gain(T, d, phi)
        assert abs(math.atan(k * T) + k * d - phi) < 1e-12, (T, d, k)
    assert rb.lag_limited_gain(0.3, 0.0, phi) == pytest.approx(math.tan(phi) / 0.3, rel=1e-15)
    assert rb.lag_limited_gain(0.0, 0.25, phi) == pytest.approx(phi / 0.25, rel=1e-15)
    assert rb.lag_limited_gain(0.0, 0.0, phi) == math.inf
    ks = [rb.lag_limited_gain(T, 0.0, phi) for T in (0.1, 0.2, 0.3, 0.5)]
    assert ks == sorted(ks, reverse=True)              # a longer lag, a lower gain


def test_top_speed_R11_balances_thrust_and_drag():
    """-X_u U - X_uu U^2 = tau_max (the WL-4's drag: 2.705 m/s at 100 N); no drag: none."""
    U = rb.top_speed(100.0, -4.5, -12.0)
    assert 4.5 * U + 12.0 * U * U == pytest.approx(100.0, rel=1e-14)
    assert U == pytest.approx(2.7053, abs=1e-4)
    assert rb.top_speed(100.0, -5.0, 0.0) == pytest.approx(20.0, rel=1e-15)   # linear only
    assert rb.top_speed(100.0, 0.0, 0.0) == math.inf
    assert rb.top_speed(0.0, -4.5, -12.0) == math.inf                          # no limit


def test_vehicle_facts_derive_gains_and_speed_unless_explicit():
    """(R10), (R11) in the robust mode: derived values replace the defaults, never explicit
    values, never in the paper mode, and nothing changes when no fact is declared."""
    facts = {"mode": 1, "T_act": 0.3, "tau_u_max": 100.0, "X_u": -4.5, "X_uu": -12.0}
    c = AntsmcController(facts)
    k = rb.lag_limited_gain(0.3, 0.0, math.radians(25.0))
    # k_delta's default 1.5 is below the cap 1.554: kept (a derived gain never raises one)
    outer = {n: v for n, v in c.derived.items() if not n.startswith(("k_min", "k_max"))}
    assert outer == {"k_beta": k, "k_alpha": k, "u_c_max": rb.top_speed(100.0, -4.5, -12.0)}
    assert c.p.k_alpha == k and c.p.k_delta == 1.5
    assert AntsmcController({**facts, "T_act": 0.5}).p.k_delta == pytest.approx(0.9326, abs=1e-4)
    c = AntsmcController({**facts, "k_alpha": 4.7, "u_c_max": 1.9})     # explicit: kept
    assert {n for n in c.derived if not n.startswith(("k_min", "k_max"))} == {"k_beta"}
    assert c.p.k_alpha == 4.7
    assert c.p.u_c_max == 1.9
    # issue #30: a value equal to its start is what a host that sets every start value
    # (GUI tools, exporters) sends: the same controller as a host that sets none
    same = AntsmcController({**facts, "k_alpha": 4.8, "u_c_max": 2.0})
    assert same.derived == AntsmcController(facts).derived and same.p == AntsmcController(facts).p
    # derive = false: every value as given, nothing derived, no noise bound (R10')
    off = AntsmcController({**facts, "derive": False})
    assert off.derived == {} and off.p.u_c_max == 2.0 and off.noise_rates == (0.0, 0.0, 0.0)
    assert AntsmcController({**facts, "mode": 0}).derived == {}          # the paper's law
    robust_toml = {"mode": 1, "tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0}
    assert AntsmcController(robust_toml).derived == {}                   # no fact declared
    # a derived gain is never above the value it replaces (T_act = 0.05: cap 9.3 > 4.8)
    assert "k_alpha" not in AntsmcController({"mode": 1, "T_act": 0.05}).derived
    # the sensor's period and latency count as delay (T_meas / 2 + T_delay)
    c = AntsmcController({"mode": 1, "T_act": 0.1, "T_meas": 0.5, "T_delay": 0.2})
    assert c.p.k_beta == pytest.approx(rb.lag_limited_gain(0.1, 0.45, math.radians(25.0)))


def test_inner_gain_floors_follow_the_declared_lag_unless_explicit():
    """(R10''): k_min_i <- max(k_min_i, M_i tan(phi_lag) / T_act), k_max_i scaled alike.

    Hand-derived for T_act = 0.1 s and the default phi_lag = 25 deg: tan(25 deg) / 0.1 =
    4.6631 rad/s, so k_min_q = 50.11 * 4.6631 = 233.67 N.m/(rad/s) (default 50), k_max_q =
    200 * 233.67 / 50 = 934.7; k_min_u = 90.46 * 4.6631 = 421.8 (default 100). With T_act =
    0.5 s every floor is below its default (u 90.46 * 0.9326 = 84.4 < 100, q 46.7 < 50): kept.
    Tolerance 1e-12 relative: a tangent, a product and a quotient.
    """
    w = math.tan(math.radians(25.0)) / 0.1
    assert rb.inner_gain_floor(50.11, 0.1, math.radians(25.0)) == pytest.approx(50.11 * w,
                                                                                 rel=1e-12)
    assert rb.inner_gain_floor(50.11, 0.0, math.radians(25.0)) == 0.0       # no lag declared
    c = AntsmcController({"mode": 1, "T_act": 0.1})
    assert c.p.k_min_q == pytest.approx(50.11 * w, rel=1e-12)
    assert c.p.k_max_q == pytest.approx(200.0 * 50.11 * w / 50.0, rel=1e-12)
    assert c.p.k_min_r == pytest.approx(49.2 * w, rel=1e-12)
    assert c.p.k_min_u == pytest.approx(90.46 * w, rel=1e-12)
    assert c.p.k_max_u == pytest.approx(400.0 * 90.46 * w / 100.0, rel=1e-12)
    assert 233.6 < c.p.k_min_q < 233.7
    slow = AntsmcController({"mode": 1, "T_act": 0.5})
    assert slow.p.k_min_q == 50.0 and slow.p.k_max_q == 200.0                # never lowered
    assert not {"k_min_u", "k_min_q", "k_min_r"} & set(slow.derived)   # 84.4, 46.7, 45.9
    own = AntsmcController({"mode": 1, "T_act": 0.1, "k_min_r": 60.0, "k_max_q": 300.0})
    assert own.p.k_min_r == 60.0 and own.p.k_max_r == 200.0                  # explicit: kept
    assert own.p.k_min_q == pytest.approx(50.11 * w) and own.p.k_max_q == 300.0
    assert AntsmcController({"mode": 0, "T_act": 0.1}).p.k_min_q == 50.0     # the paper's law
    assert AntsmcController({"mode": 1}).p.k_min_q == 50.0                  # nothing declared
    with pytest.raises(ParameterError, match="k_m"):       # a derived floor above an explicit
        AntsmcController({"mode": 1, "T_act": 0.1, "k_max_q": 100.0})      # bound is named


def test_a_derived_speed_below_u_c_min_is_named():
    with pytest.raises(ParameterError, match=r"u_c_min .* derived from the declared vehicle"):
        AntsmcController({"mode": 1, "tau_u_max": 0.001, "X_uu": -12.0, "u_c_min": 0.5})


def test_baselines_derive_the_same_outer_loop():
    """PID and SMC are told the same facts and derive the same gains and envelope."""
    from components.pid import PidController
    from components.smc import SmcController

    facts = {"T_act": 0.3, "tau_u_max": 100.0, "X_u": -4.5, "X_uu": -12.0}
    ref = {n: v for n, v in AntsmcController({**facts, "mode": 1}).derived.items()
           if not n.startswith(("k_min", "k_max"))}          # (R10''): the ANTSMC's own loops
    assert PidController(facts).derived == ref
    assert SmcController({**facts, "k_beta": 2.0}).derived == {
        k: v for k, v in ref.items() if k != "k_beta"}


@pytest.mark.fmu
@pytest.mark.parametrize("ident", ["AntsmcController", "PidController", "SmcController"])
def test_a_host_that_sets_every_start_value_gets_the_same_controller(built_fmus, ident):
    """Issue #30, row 8: a host that sets every parameter to its start value (as GUI tools and
    exporters do), then the vehicle's facts, runs exactly the controller of a host that sets
    only the facts: every Real output equal, bit for bit, over 300 steps of varying inputs,
    and the same derived values logged (u_c_max 2.705, k_beta 1.554, not the start values 2.0
    and 4.8 that were set). A value other than its start is kept (k_alpha 4.7), and
    derive = false keeps every value as given."""
    from orchestrator.core.fmi import load_slave

    facts = {"T_act": 0.3, "tau_u_max": 100.0, "X_u": -4.5, "X_uu": -12.0}
    setters = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean",
               "String": "setString"}
    cast = {"Real": float, "Integer": int, "Boolean": lambda x: x in (True, "true", "1", 1),
            "String": lambda x: (x or "").encode()}

    def run(name, every_start=False, extra=None):
        s = load_slave(built_fmus[ident], name)
        try:
            md_vars = list(s.variables.values())
            s.fmu.setupExperiment(startTime=0.0)
            s.fmu.enterInitializationMode()
            if every_start:   # every parameter, each to its own start value, by type
                for v in md_vars:
                    if v.causality == "parameter":
                        getattr(s.fmu, setters[v.type])([v.valueReference],
                                                        [cast[v.type](v.start)])
            if ident == "AntsmcController":
                s.fmu.setInteger([s.vr("mode")], [1])
            for k, x in {**facts, **(extra or {})}.items():
                if isinstance(x, bool):
                    s.fmu.setBoolean([s.vr(k)], [x])
                else:
                    s.fmu.setReal([s.vr(k)], [x])
            s.fmu.exitInitializationMode()
            ins = [s.vr(n) for n in ("delta", "alpha", "beta", "u", "q", "r", "theta")]
            outs = [v.valueReference for v in md_vars
                    if v.causality == "output" and v.type == "Real"]
            rows = []
            for k in range(300):
                t = 0.01 * k
                s.fmu.setReal(ins, [6.0 + math.sin(t), 0.2 * math.cos(t), 0.1 * math.sin(2 * t),
                                    0.6, 0.01, -0.02, 0.05])
                rows.append(s.fmu.getReal(outs))
                s.fmu.doStep(t, 0.01)
            return rows, " ".join(m.message for m in s.messages)
        finally:
            s.free()

    plain, log_plain = run("plain")
    full, log_full = run("full", every_start=True)
    assert full == plain
    assert log_full == log_plain.replace("plain", "full")
    if ident == "AntsmcController":
        assert "u_c_max = 2.70533" in log_plain and "k_beta = 1.55436" in log_plain, log_plain
        kept, log_kept = run("kept", extra={"k_alpha": 4.7})
        assert "k_alpha" not in log_kept and "k_beta = 1.55436" in log_kept
        off, log_off = run("off", extra={"derive": False})
        assert off != plain and "u_c_max" not in log_off


@pytest.mark.fmu
@pytest.mark.parametrize("ident", ["AntsmcController", "PidController", "SmcController"])
def test_what_the_fmu_uses_is_readable(built_fmus, ident):
    """Issue #30: the values in use of the derivable parameters are calculated parameters
    (<name>_used): after initialization fmi2GetReal(u_c_max_used) gives the derived 2.705 m/s
    while u_c_max reads its start value 2.0, and what was set explicitly reads back as used;
    a calculated parameter cannot be set (refused, named)."""
    from fmpy.fmi1 import FMICallException

    from orchestrator.core.fmi import load_slave

    s = load_slave(built_fmus[ident], "used")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        if ident == "AntsmcController":
            s.fmu.setInteger([s.vr("mode")], [1])
        facts = {"T_act": 0.3, "tau_u_max": 100.0, "X_u": -4.5, "X_uu": -12.0, "k_delta": 1.2}
        for k, x in facts.items():
            s.fmu.setReal([s.vr(k)], [x])
        s.fmu.exitInitializationMode()
        used = dict(zip(("u_c_max", "k_beta", "k_delta"), s.fmu.getReal(
            [s.vr("u_c_max_used"), s.vr("k_beta_used"), s.vr("k_delta_used")])))
        assert used["u_c_max"] == pytest.approx(rb.top_speed(100.0, -4.5, -12.0), rel=1e-15)
        assert used["k_beta"] == pytest.approx(rb.lag_limited_gain(0.3, 0.0, math.radians(25)))
        assert used["k_delta"] == 1.2
        assert s.fmu.getReal([s.vr("u_c_max")]) == [2.0]
        with pytest.raises(FMICallException):
            s.fmu.setReal([s.vr("u_c_max_used")], [3.0])
        assert "is a calculatedParameter and cannot be set" in s.last_error()
    finally:
        s.free()
