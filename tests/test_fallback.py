"""The estimator's diagnostics in the controllers: the fallback (R12), (R13) and (R10').

Unit tests of the pure laws and of the three controllers (AntsmcController in the robust
mode, PidController, SmcController), and one FMU test of the declarations. Exact comparisons
(==) where the code path must not change a single bit (defaults, the hold's independence of
the estimate, frozen states); hand-derived values with a tolerance of 1e-12 relative, the
round-off of a few arithmetic operations.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from components import controller
from components import robust as rb
from components.controller import AntsmcController
from components.fallback import FLAG_HANDBACK, FLAG_HOLD, Fallback, hold_commands
from components.pid import PidController
from components.robust_mode import FLAG_NOISE, guidance_gains
from components.smc import SmcController
from components.variables import ParameterError

SCEN_LAG = Path(__file__).resolve().parent.parent / "scenarios" / "vehicles" / "lag-0.1.toml"
LIMITS = {"tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0}
NAMES = controller.OUTPUT_NAMES


def law_inputs(delta=4.6, alpha=0.03, beta=-0.02, chi=(0.3, 0.05, -0.02), u=0.6, v=0.01,
               w=-0.02, q=0.01, r=-0.02, theta=0.1):
    return [delta, alpha, beta, *chi, u, v, w, q, r, theta]


def make(kind, **params):
    """A controller whose hold begins at once (T_confirm 0) unless told otherwise: the tests of
    the hold's law; the debounce has its own test."""
    params = {"T_confirm": 0.0, **params}
    if kind == "antsmc":
        return AntsmcController({"mode": 1, **LIMITS, **params})
    if kind == "pid":
        return PidController({**LIMITS, **params})
    return SmcController({**LIMITS, **params})


def out(ctrl, y, name):
    names = NAMES if isinstance(ctrl, AntsmcController) else ctrl.OUTPUT_NAMES
    return y[names.index(name)]


def states(ctrl):
    """Every integrator and adaptive state of the inner loops."""
    if isinstance(ctrl, AntsmcController):
        return [(ch.integral, ch.lam, ch.k, list(ch.net.weights)) for ch in ctrl.channels]
    return [ch.integral for ch in ctrl.channels]


KINDS = ("antsmc", "pid", "smc")


# -- declarations ---------------------------------------------------------------------------
def test_inputs_are_declared_once_with_units_and_neutral_defaults():
    decl = {v.name: v for v in controller.INPUTS}
    assert [v.name for v in controller.INPUTS[12:16]] == ["est_valid", "sd_delta", "sd_alpha",
                                                        "sd_beta"]
    assert [(decl[n].unit, decl[n].start) for n in ("est_valid", "sd_delta", "sd_alpha",
                                                    "sd_beta")] == [
        ("1", 1.0), ("m", 0.0), ("rad", 0.0), ("rad", 0.0)]
    from components import pid, smc
    assert pid.INPUTS is controller.INPUTS and smc.INPUTS is controller.INPUTS


@pytest.mark.parametrize("name,value", [("fallback", 2), ("u_safe", -0.1), ("k_hold", 0.0),
                                        ("L_hold", 0.0), ("T_handback", -1.0),
                                        ("noise_rate_bearing", -0.01)])
def test_bad_fallback_parameters_are_refused_by_name(name, value):
    with pytest.raises(ParameterError, match=name):
        controller.make_controller_params({name: value})


# -- bit identity with the default inputs ---------------------------------------------------
@pytest.mark.parametrize("kind", KINDS + ("paper",))
def test_default_inputs_change_nothing(kind):
    """12 inputs, or the 16 with est_valid = 1, sd = 0: the same outputs and states, bit for
    bit, over 200 steps (the paper mode ignores the four inputs whatever their values)."""
    mk = (lambda: AntsmcController({"mode": 0})) if kind == "paper" else (lambda: make(kind))
    a, b = mk(), mk()
    extra = [0.0, 0.3, 0.2, 0.1] if kind == "paper" else [1.0, 0.0, 0.0, 0.0]
    for k in range(200):
        x = law_inputs(delta=4.6 - 0.002 * k, alpha=0.03 * math.cos(0.05 * k))
        ya, yb = a.evaluate(x), b.evaluate(x + extra)
        assert tuple(ya) == tuple(yb)
        a.advance(0.01)
        b.advance(0.01)
    assert states(a) == states(b)


# -- (R12) the hold ---------------------------------------------------------------------------
def test_hold_commands_hand_derived():
    u_c, q_c, r_c = hold_commands(0.5, 0.5, 10.0, 0.2, 1.0, 0.05)
    assert u_c == 0.5
    assert q_c == pytest.approx(0.5 * (math.atan(0.1) - 0.05), rel=1e-12)  # deeper: nose up
    assert r_c == pytest.approx(-0.1, rel=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_in_the_hold_the_commands_do_not_depend_on_the_estimate(kind):
    """est_valid = 0: every output is the same whatever delta, alpha, beta, chi and sd."""
    ys = []
    for delta, alpha, beta, chi, sd in ((4.0, 0.0, 0.0, (0.0, 0.0, 0.0), 0.0),
                                        (86.0, 2.5, -1.0, (1.5, -0.7, 0.4), 0.3),
                                        (0.2, -3.0, 1.4, (-2.0, 2.0, 2.0), 5.0)):
        ctrl = make(kind)
        x = law_inputs(delta=delta, alpha=alpha, beta=beta, chi=chi) + [0.0, sd, sd, sd]
        y = ctrl.evaluate(x)
        ctrl.advance(0.01)
        ys.append(tuple(y) + tuple(ctrl.evaluate(x)))
    assert ys[0] == ys[1] == ys[2]
    ctrl = make(kind)
    y = ctrl.evaluate(law_inputs() + [0.0, 0.0, 0.0, 0.0])
    assert out(ctrl, y, "u_c") == 0.5 and out(ctrl, y, "envelope") & FLAG_HOLD
    assert out(ctrl, y, "r_c") == 0.0          # the heading of this instant is held
    assert out(ctrl, y, "q_c") == pytest.approx(-0.5 * 0.1, rel=1e-12)   # back to level


@pytest.mark.parametrize("kind", KINDS)
def test_integrators_and_adaptation_do_not_move_in_the_hold(kind):
    ctrl = make(kind)
    for _ in range(50):                      # track first, so that the states are not 0
        ctrl.evaluate(law_inputs())
        ctrl.advance(0.01)
    before = states(ctrl)
    assert any(s != 0.0 for s in (before if kind != "antsmc" else [b[0] for b in before]))
    for k in range(300):
        ctrl.evaluate(law_inputs(delta=4.0 + 0.1 * k) + [0.0, 0.0, 0.0, 0.0])
        ctrl.advance(0.01)
    assert states(ctrl) == before


def test_the_hold_keeps_heading_and_depth_of_its_start():
    """The references integrate r / cos(theta) and -u sin(theta) + w cos(theta) (1)."""
    fb = Fallback(controller.make_controller_params({"T_confirm": 0.0}))
    fb.commands(lambda: (1.0, 0.0, 0.0, 0), 0.0, 0.5, 0.1, 0.02, 0.1)
    fb.advance(0.5)
    assert fb.dpsi == pytest.approx(0.5 * 0.02 / math.cos(0.1), rel=1e-12)
    assert fb.dz == pytest.approx(0.5 * (0.1 * math.cos(0.1) - 0.5 * math.sin(0.1)),
                                  rel=1e-12)
    u_c, q_c, r_c, guard, flags, frozen = fb.commands(
        lambda: pytest.fail("the guidance is not evaluated in the hold"), 0.0, 0.5, 0.1,
        0.02, 0.1)
    assert (u_c, flags, frozen, guard) == (0.5, FLAG_HOLD, True, 0)
    assert r_c == pytest.approx(-0.5 * fb.dpsi, rel=1e-12)
    assert q_c == pytest.approx(0.5 * (math.atan(fb.dz / 10.0) - 0.1), rel=1e-12)


def test_fallback_off_follows_the_estimate():
    a, b = make("antsmc", fallback=0), make("antsmc")
    x = law_inputs()
    assert tuple(a.evaluate(x + [0.0, 0.0, 0.0, 0.0])) == tuple(b.evaluate(x))


# -- (R13) the hand-back ----------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_hand_back_is_a_linear_blend_and_continuous(kind):
    """After the hold, b rises by h / T_handback per step: u_c goes from u_safe to the
    guidance's command without a jump; the states stay frozen until b = 1."""
    extra = {"turn_bias": 0.0} if kind == "antsmc" else {}  # (R9) would move alpha_d
    ctrl = make(kind, T_handback=1.0, **extra)
    ref = make(kind, **extra)
    x = law_inputs()
    for _ in range(20):
        ctrl.evaluate(x + [0.0, 0.0, 0.0, 0.0])
        ctrl.advance(0.01)
    frozen = states(ctrl)
    u_cs, flags = [], []
    for k in range(120):
        y = ctrl.evaluate(x)
        u_cs.append(out(ctrl, y, "u_c"))
        flags.append(out(ctrl, y, "envelope"))
        if k < 100:
            assert states(ctrl) == frozen, k
        ctrl.advance(0.01)
    u_guid = out(ref, ref.evaluate(x), "u_c")
    b = ctrl.fallback.blend
    assert b == 1.0
    assert u_cs[0] == 0.5 and flags[0] & FLAG_HANDBACK
    # b after k steps is k h / T_handback (0.01 k), to the round-off of the sum of k terms
    for k in (1, 50, 99):
        assert u_cs[k] == pytest.approx(0.5 + 0.01 * k * (u_guid - 0.5), rel=1e-9, abs=1e-12)
    steps = [abs(b1 - b0) for b0, b1 in zip(u_cs, u_cs[1:])]
    assert max(steps) <= abs(u_guid - 0.5) * 0.01 * (1 + 1e-9)   # no jump larger than a step
    assert u_cs[-1] == u_guid and not flags[-1] & (FLAG_HANDBACK | FLAG_HOLD)
    assert states(ctrl) != frozen           # integrating again after the hand-back


def test_hand_back_at_once_with_T_handback_0():
    fb = Fallback(controller.make_controller_params({"T_handback": 0.0, "T_confirm": 0.0}))
    fb.commands(lambda: (1.0, 0.0, 0.0, 0), 0.0, 0.5, 0.0, 0.0, 0.0)
    fb.advance(0.01)
    assert fb.blend == 0.0
    fb.commands(lambda: (1.0, 0.0, 0.0, 0), 1.0, 0.5, 0.0, 0.0, 0.0)
    fb.advance(0.01)
    assert fb.blend == 1.0


# -- (R10') the noise bound -------------------------------------------------------------------
def test_noise_limited_gain_hand_derived():
    k, sd, c = 4.66, 0.0092, 0.025
    x = k * sd / c
    assert rb.noise_limited_gain(k, sd, c) == pytest.approx(k / math.sqrt(1 + x * x),
                                                            rel=1e-12)
    assert rb.noise_limited_gain(k, 0.0, c) is k      # sd = 0: the gain itself
    assert rb.noise_limited_gain(k, 0.3, 0.0) is k    # rate 0: no bound
    # below both bounds, and at most sqrt(2) below the smaller one
    for sd in (1e-4, 1e-3, 0.0054, 0.01, 0.1, 1.0):
        kn = rb.noise_limited_gain(k, sd, c)
        assert kn <= min(k, c / sd) and kn >= min(k, c / sd) / math.sqrt(2.0) * (1 - 1e-12)
    # monotone in sd
    ks = [rb.noise_limited_gain(k, sd, c) for sd in (0.0, 0.001, 0.002, 0.005, 0.02, 0.1)]
    assert ks == sorted(ks, reverse=True)


def test_guidance_gains_follow_sd_and_keep_explicit_gains():
    p = controller.make_controller_params({"mode": 1, "noise_rate_delta": 0.1})
    ctrl = AntsmcController({"mode": 1, "noise_rate_delta": 0.1})
    gains, lowered = guidance_gains(p, ctrl.noise_rates, 0.2, 0.01, 0.02)
    assert lowered
    assert gains == (rb.noise_limited_gain(1.5, 0.2, 0.1),
                     rb.noise_limited_gain(4.8, 0.02, 0.025),
                     rb.noise_limited_gain(4.8, 0.01, 0.025))
    assert guidance_gains(p, ctrl.noise_rates, 0.0, 0.0, 0.0) == (
        (p.k_delta, p.k_beta, p.k_alpha), False)
    # an explicit gain is kept; the others are bounded
    mine = AntsmcController({"mode": 1, "k_alpha": 3.0, "noise_rate_delta": 0.1})
    assert mine.noise_rates == (0.1, 0.025, 0.0)
    gains, _ = guidance_gains(mine.p, mine.noise_rates, 0.2, 0.01, 0.02)
    assert gains[2] == 3.0 and gains[0] < 1.5 and gains[1] < 4.8
    # the default: no bound on k_delta (measured: lowering it costs range accuracy)
    assert AntsmcController({"mode": 1}).noise_rates == (0.0, 0.025, 0.025)


def test_R10_gains_stay_the_upper_bound():
    """With a declared lag the bound applies to (R10)'s gain, not to the default."""
    ctrl = AntsmcController({"mode": 1, "T_act": 0.3})
    k_lag = rb.lag_limited_gain(0.3, 0.0, math.radians(25.0))
    assert ctrl.p.k_alpha == k_lag
    gains, _ = guidance_gains(ctrl.p, ctrl.noise_rates, 0.0, 0.01, 0.0)
    assert gains[2] == rb.noise_limited_gain(k_lag, 0.01, 0.025) < k_lag
    assert gains[1] == k_lag


@pytest.mark.parametrize("kind", KINDS)
def test_sd_inputs_lower_the_bearing_commands(kind):
    """The commands use the bounded gains: the same as a controller given them explicitly."""
    sd = 0.01
    ctrl = make(kind)
    k_b = rb.noise_limited_gain(4.8, sd, 0.025)
    ref = make(kind, k_alpha=k_b, k_beta=k_b)
    x = law_inputs()
    y = ctrl.evaluate(x + [1.0, 0.05, sd, sd])
    y_ref = ref.evaluate(x)
    for name in ("u_c", "q_c", "r_c", "tau_u", "tau_q", "tau_r"):
        assert out(ctrl, y, name) == out(ref, y_ref, name), name
    assert out(ctrl, y, "envelope") & FLAG_NOISE


# -- the FMUs ---------------------------------------------------------------------------------
def _scalar_variables(path) -> dict:
    from lxml import etree
    with zipfile.ZipFile(path) as zf:
        root = etree.fromstring(zf.read("modelDescription.xml"))
    return {sv.get("name"): sv for sv in root.iter("ScalarVariable")}


@pytest.mark.fmu
@pytest.mark.parametrize("ident", ["AntsmcController", "PidController", "SmcController"])
def test_controller_fmus_validate_and_declare_the_new_inputs(built_fmus, ident):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(built_fmus[ident])) == []
    svs = _scalar_variables(built_fmus[ident])
    for name, unit, start in (("est_valid", "1", 1.0), ("sd_delta", "m", 0.0),
                              ("sd_alpha", "rad", 0.0), ("sd_beta", "rad", 0.0)):
        sv = svs[name]
        assert sv.get("causality") == "input", name
        real = sv.find("Real")
        assert (real.get("unit"), float(real.get("start"))) == (unit, start), name
    for name in ("u_safe", "k_hold", "L_hold", "T_handback", "noise_rate_delta",
                 "noise_rate_bearing"):
        assert svs[name].get("causality") == "parameter", name
    assert svs["fallback"].find("Integer") is not None


@pytest.mark.parametrize("kind", KINDS)
def test_the_hold_begins_once_the_estimate_has_been_invalid_for_T_confirm(kind):
    """(R12) debounce: est_valid < 0.5 for less than T_confirm changes nothing (the commands
    and the integrators are the guidance's, bit for bit, as with est_valid 1); at T_confirm
    the hold begins. h = 0.01 s, T_confirm = 0.05 s: the hold at the sixth invalid instant."""
    h, n = 0.01, 5
    a, b = make(kind, T_confirm=0.05), make(kind, T_confirm=0.05)
    ys = []
    for k in range(n):                       # a short dip: never a hold
        ya = a.evaluate(law_inputs() + [0.0, 0.0, 0.0, 0.0])
        yb = b.evaluate(law_inputs() + [1.0, 0.0, 0.0, 0.0])
        assert list(ya) == list(yb), k
        assert not int(out(a, ya, "envelope")) & FLAG_HOLD
        a.advance(h)
        b.advance(h)
        ys.append(ya)
    assert states(a) == states(b)
    y = a.evaluate(law_inputs() + [0.0, 0.0, 0.0, 0.0])   # invalid for 5 h = T_confirm
    assert int(out(a, y, "envelope")) & FLAG_HOLD
    c = make(kind, T_confirm=0.05)           # a dip that ends before T_confirm resets it
    for valid in (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0):
        y = c.evaluate(law_inputs() + [valid, 0.0, 0.0, 0.0])
        assert not int(out(c, y, "envelope")) & FLAG_HOLD
        c.advance(h)


@pytest.mark.closed_loop
def test_a_sensor_better_than_declared_is_followed_not_held():
    """(M4) in the loop: lag-0.1 with the sensor's noise half the declared (0.05 m, 0.005 rad
    against the estimator's 0.1 m, 0.01 rad), 60 s in the direct loop.

    The window's NIS is then about 3/4 of its dof, below the two-sided region (M2): the filter
    is pessimistic, not wrong. ``valid`` stays 1 (``consistent`` 0) and the vehicle follows the
    estimate: no hold after the start's (the first full window, 2 s at 10 Hz, plus
    T_confirm), the range within 0.2 m of delta_0 = 4 m from 20 s (measured 0.028 m; the
    matched sensor's 0.046 m; 0.2 m leaves room for another seed and fails a vehicle that
    holds). With the two-sided valid of before, the vehicle held from 2 s on and was 34.6 m
    away at 60 s: the test fails there.
    """
    from orchestrator.auv.direct import run_direct
    from orchestrator.core.scenario import load_scenario

    sc = load_scenario(SCEN_LAG, {"stop": 60.0},
                       {"target.sigma_delta": 0.05, "target.sigma_alpha": 0.005,
                        "target.sigma_beta": 0.005})
    res = run_direct(sc)
    a = np.frombuffer(res.data, dtype=float).reshape(-1, len(res.columns))
    c = {n: a[:, i] for i, n in enumerate(res.columns)}
    t = c["time"]
    later = t >= 20.0
    lo = controller_nis_low(c)
    assert lo > 0.9, lo                    # the premise: the window's NIS below its region
    hold = (c["controller.envelope"].astype(int) & FLAG_HOLD) > 0
    assert not hold[t >= 10.0].any()
    assert (c["estimator.valid"][t >= 10.0] == 1.0).all()
    assert (c["estimator.consistent"][later] == 0.0).mean() > 0.9
    assert np.abs(c["target.delta_true"][later] - 4.0).max() < 0.2


def controller_nis_low(c):
    """Share of the instants from 20 s whose windowed NIS is below the region (M2)."""
    from components import consistency as mon

    lo, _ = mon.acceptance_region(20, 0.01)
    t = c["time"]
    return float((c["estimator.nis_avg"][t >= 20.0] < lo).mean())


@pytest.mark.parametrize("kind", KINDS)
def test_a_failed_step_leaves_the_debounce_where_it_was(kind):
    """A step that would overflow a state (h = 1e308 s) is refused and rolls back every state
    it moves, the debounce timer of (R12) included: afterwards the controller gives, bit for
    bit, what a twin that never saw the failed step gives (found by the fuzz tier on
    SmcController: the timer kept the 1e308 s and the hold began at once)."""
    from components.variables import OutputError

    h = 0.01
    a, b = (make(kind, T_confirm=0.05, anti_windup=False) for _ in range(2))
    invalid = law_inputs(u=-5.0, q=3.0, r=3.0) + [0.0, 0.0, 0.0, 0.0]  # errors of >= 2
    for ctrl in (a, b):
        for _ in range(2):
            ctrl.evaluate(invalid)
            ctrl.advance(h)
    a.evaluate(invalid)
    with pytest.raises(OutputError, match="non-finite"):
        a.advance(1e308)
    assert vars(a.fallback) == vars(b.fallback)
    for k in range(2):                       # invalid for 0.02 + 2 h < T_confirm: no hold
        ya, yb = a.evaluate(invalid), b.evaluate(invalid)
        assert list(ya) == list(yb), k
        assert not int(out(a, ya, "envelope")) & FLAG_HOLD
        a.advance(h)
        b.advance(h)
