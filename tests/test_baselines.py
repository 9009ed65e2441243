"""Baseline controllers (issue #10): PidController and SmcController, docs/baselines.md.

Unit tier: each law against values derived by hand, one step of the sampled-data component by
hand, the anti-windup (B3), parameter errors that name the parameter, the shared declarations.
FMU tier: fmpy validation, the interface of AntsmcController, the FMUs against the in-process
loop of benchmarks/tune_baselines.py. Closed-loop tier: robust-pid.toml and robust-smc.toml.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import fmu_dir, master_run

from components import baselines as bl
from components import controller, pid, smc
from components.variables import InputError, ParameterError

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "scenarios"
M_U = 83.7 + 6.76            # kg: m11 of Table 1, the default M_u
# inputs with alpha = beta = theta = 0, chi = 0, v = w = q = r = 0: (10) gives
# u_c = k_delta (delta - delta_0), (12) and (14) give q_c = r_c = 0
K_DELTA = 1.5


def inputs(delta: float, u: float) -> list:
    return [delta, 0.0, 0.0, 0.0, 0.0, 0.0, u, 0.0, 0.0, 0.0, 0.0, 0.0]


def out(ctrl, values, name: str) -> float:
    return values[ctrl.OUTPUT_NAMES.index(name)]


# -- the laws by hand -------------------------------------------------------------------------
def test_pid_law_by_hand():
    # (B1): -M Kp (e + I/Ti + Td d) = -90 * 2 * (0.2 + 0.5/5 - 0.1 * 0.1) = -52.2
    assert pid.pid_demand(0.2, 0.5, -0.1, 90.0, 2.0, 5.0, 0.1) == pytest.approx(-52.2, rel=1e-14)
    # Ti = 0: no integral action; Td = 0: no derivative
    assert pid.pid_demand(0.2, 0.5, -0.1, 90.0, 2.0, 0.0, 0.0) == pytest.approx(-36.0)
    # (B2): T_f = Td / N = 0.02 s; d = (e - e_f) / T_f; exact filter step over h with e held
    assert pid.derivative(0.3, 0.1, 0.2, 10.0) == pytest.approx(10.0)
    assert pid.derivative(0.3, 0.1, 0.0, 10.0) == 0.0
    assert pid.derivative_filter_step(0.1, 0.3, 0.01, 0.2, 10.0) == pytest.approx(
        0.1 + (1.0 - math.exp(-0.5)) * 0.2, rel=1e-14)


def test_smc_law_by_hand():
    # (B4) S = e + c I = 0.2 + 0.5 * 0.5 = 0.45; (B5) M (cf_dot - c e) - K sat(S / phi)
    # = 90 (0.3 - 0.1) - 50 * 0.9 = -27
    S, demand = smc.smc_demand(0.2, 0.5, 0.3, 90.0, 0.5, 50.0, 0.5)
    assert S == pytest.approx(0.45) and demand == pytest.approx(-27.0, rel=1e-14)
    # outside the boundary layer the switching term is the full -K sign(S)
    S, demand = smc.smc_demand(2.0, 0.0, 0.0, 90.0, 0.0, 50.0, 0.5)
    assert S == 2.0 and demand == pytest.approx(-50.0)
    S, demand = smc.smc_demand(-2.0, 0.0, 0.0, 90.0, 0.0, 50.0, 0.5)
    assert demand == pytest.approx(50.0)


def test_pid_one_step_by_hand():
    """Two instants of the sampled-data PID, h = 0.1 s, every number derived by hand."""
    c = pid.PidController({"Kp_u": 2.0, "Ti_u": 5.0, "Td_u": 0.2, "N_d": 10.0})
    y = c.evaluate(inputs(4.4, 0.5))
    # t0: u_c = 1.5 * 0.4 = 0.6 = u_cf (x_cf(t0) = x_c(t0)), e = -0.1, int = 0, e_f = e: d = 0
    assert out(c, y, "u_c") == pytest.approx(0.6) and out(c, y, "u_cf") == pytest.approx(0.6)
    assert out(c, y, "u_cf_dot") == 0.0 and out(c, y, "u_e_dot") == 0.0
    assert out(c, y, "tau_u") == pytest.approx(-M_U * 2.0 * -0.1, rel=1e-12)
    assert out(c, y, "tau_q") == 0.0 and out(c, y, "tau_r") == 0.0
    c.advance(0.1)
    # the state moved with the inputs held: int = -0.1 * 0.1, u_cf and e_f unchanged
    y = c.evaluate(inputs(4.4, 0.55))
    # e = 0.55 - 0.6 = -0.05, d = (e - e_f) / (Td / N) = 0.05 / 0.02 = 2.5
    assert out(c, y, "int_e_u") == pytest.approx(-0.01)
    assert out(c, y, "u_e_dot") == pytest.approx(2.5)
    expected = -M_U * 2.0 * (-0.05 + -0.01 / 5.0 + 0.2 * 2.5)
    assert out(c, y, "tau_u") == pytest.approx(expected, rel=1e-12)
    assert out(c, y, "tau_u_demand") == out(c, y, "tau_u")  # no limit by default
    # evaluate() does not move the state
    assert c.evaluate(inputs(4.4, 0.55)) == y


def test_smc_one_step_by_hand():
    """Two instants of the sampled-data SMC, h = 0.1 s, with the rate-limited filter (R2)."""
    c = smc.SmcController({"c_u": 0.5, "K_u": 50.0, "phi_u": 0.5})
    y = c.evaluate(inputs(4.4, 0.5))
    # t0: u_cf = u_c = 0.6, e = -0.1, S = -0.1: M (0 + 0.05) - 50 (-0.2)
    assert out(c, y, "S_u") == pytest.approx(-0.1)
    assert out(c, y, "tau_u") == pytest.approx(M_U * 0.05 + 10.0, rel=1e-12)
    c.advance(0.1)
    y = c.evaluate(inputs(4.6, 0.5))
    # u_c = 0.9, u_cf = 0.6: u_cf_dot = sat(0.3 / 0.01, 1 m/s2) = 1; int = -0.01,
    # S = -0.1 + 0.5 (-0.01) = -0.105: M (1 + 0.05) - 50 (-0.21)
    assert out(c, y, "u_c") == pytest.approx(0.9) and out(c, y, "u_cf_dot") == 1.0
    assert out(c, y, "S_u") == pytest.approx(-0.105)
    assert out(c, y, "tau_u") == pytest.approx(M_U * 1.05 + 10.5, rel=1e-12)
    assert out(c, y, "envelope") & 128  # the filter is at its rate limit
    c.advance(0.1)
    y = c.evaluate(inputs(4.6, 0.5))
    # the filter moved by at most rate * h = 0.1 (R2)
    assert out(c, y, "u_cf") == pytest.approx(0.7, rel=1e-12)


def test_outer_loop_is_the_robust_modes():
    """(10)-(14) and (R1) as AntsmcController's robust mode computes them."""
    x = [9.0, 0.4, -0.3, 0.2, 0.1, -0.1, 0.3, 0.05, -0.02, 0.01, 0.03, 0.2]
    ref = controller.AntsmcController({"mode": 1, "turn_bias": 0.0})
    y_ref = ref.evaluate(x)
    for cls in (pid.PidController, smc.SmcController):
        c = cls()
        y = c.evaluate(x)
        for name in ("u_c", "q_c", "r_c", "u_cf", "q_cf_dot", "r_e", "guard"):
            assert out(c, y, name) == y_ref[controller.OUTPUT_NAMES.index(name)], name


# -- anti-windup (B3) ---------------------------------------------------------------------------
def _saturated_run(cls, params, n=200, h=0.01):
    c = cls({"tau_u_max": 10.0, **params})
    for _ in range(n):  # u = 0 against u_c = 0.6: e = -0.6, the demand far above 10 N
        y = c.evaluate(inputs(4.4, 0.0))
        c.advance(h)
    return c, y


@pytest.mark.parametrize("cls,params", [
    (pid.PidController, {"Kp_u": 2.0, "Ti_u": 5.0, "Td_u": 0.0}),
    (smc.SmcController, {"c_u": 0.5, "K_u": 50.0, "phi_u": 0.5}),
])
def test_anti_windup_holds_the_integral_while_saturated(cls, params):
    held, y = _saturated_run(cls, params)
    assert out(held, y, "tau_u") == 10.0 and out(held, y, "tau_u_demand") > 10.0
    assert out(held, y, "envelope") & (1 | 512)  # saturated, integral held
    assert held.channels[0].integral == 0.0
    wound, _ = _saturated_run(cls, {**params, "anti_windup": False})
    assert wound.channels[0].integral == pytest.approx(-0.6 * 200 * 0.01)
    # the error reverses (u overshoots to 0.7): the held loop pulls back at once, the wound-up
    # one still pushes forward at the limit
    y_held = held.evaluate(inputs(4.4, 0.7))
    y_wound = wound.evaluate(inputs(4.4, 0.7))
    assert out(held, y_held, "tau_u") < 0.0
    assert out(wound, y_wound, "tau_u") == 10.0


def test_anti_windup_lets_the_integral_unwind():
    """While saturated, integration that reduces the demand goes on (only e tau_d < 0 holds)."""
    c = pid.PidController({"tau_u_max": 10.0, "Kp_u": 2.0, "Ti_u": 0.01, "Td_u": 0.0})
    c.channels[0].integral = 1.0  # a large integral: the demand is far below -10 N
    y = c.evaluate(inputs(4.4, 0.5))  # e = -0.1: integrating drives the demand back up
    assert out(c, y, "tau_u") == -10.0 and not out(c, y, "envelope") & 512
    c.advance(0.1)
    assert c.channels[0].integral == pytest.approx(0.99)


# -- parameters and inputs ---------------------------------------------------------------------
@pytest.mark.parametrize("cls,name,value", [
    (pid.PidController, "Kp_u", -1.0), (pid.PidController, "Ti_q", -0.5),
    (pid.PidController, "N_d", 0.0), (pid.PidController, "tau_r_max", -5.0),
    (smc.SmcController, "phi_q", 0.0), (smc.SmcController, "K_r", -1.0),
    (smc.SmcController, "c_u", math.nan), (smc.SmcController, "kappa_u", 0.0),
])
def test_bad_parameter_is_named(cls, name, value):
    with pytest.raises(ParameterError, match=rf"parameter {name} = "):
        cls({name: value})


@pytest.mark.parametrize("cls", [pid.PidController, smc.SmcController])
def test_unknown_and_inconsistent_parameters(cls):
    with pytest.raises(ParameterError, match="unknown parameter 'mu_u'"):
        cls({"mu_u": 2.0})  # an ANTSMC parameter: a baseline's table must not carry it
    with pytest.raises(ParameterError, match="theta_margin"):
        cls({"theta_margin": 1.2, "theta_max": 1.0})
    with pytest.raises(ParameterError, match="u_c_min"):
        cls({"u_c_min": 2.0, "u_c_max": 1.0})


@pytest.mark.parametrize("cls", [pid.PidController, smc.SmcController])
def test_non_finite_input_and_misuse(cls):
    c = cls()
    x = inputs(4.4, 0.5)
    x[9] = math.nan
    with pytest.raises(InputError, match="input q = nan"):
        c.evaluate(x)
    with pytest.raises(InputError, match="before evaluate"):
        c.advance(0.01)
    c.evaluate(inputs(4.4, 0.5))
    with pytest.raises(InputError, match="must be positive"):
        c.advance(0.0)


def test_overflowing_state_is_refused_and_named():
    c = pid.PidController({"Ti_u": 1.0})
    c.evaluate(inputs(4.4, 1e308))
    with pytest.raises(Exception, match="int_e_u") as err:
        c.advance(1e10)
    assert type(err.value).__name__ == "OutputError"
    assert c.channels[0].integral == 0.0  # the state stays at the last good instant


def test_declarations_are_shared_not_copied():
    """Inputs: AntsmcController's tuple; shared parameters: its declarations (text aside);
    tau outputs: the same names, units, types and causality; every name unique."""
    antsmc_params = {v.name: v for v in controller.PARAMETERS}
    antsmc_out = {v.name: v for v in controller.OUTPUTS}
    for mod in (pid, smc):
        assert mod.INPUTS is controller.INPUTS
        assert set(bl.SHARED_PARAMETERS) <= set(mod.PARAMETERS)
        for v in bl.SHARED_PARAMETERS:
            ref = antsmc_params[v.name]
            assert (v.unit, v.start, v.low, v.high, v.type, v.equation) == (
                ref.unit, ref.start, ref.low, ref.high, ref.type, ref.equation), v.name
            assert "robust mode" not in v.description, v.name
        for v in mod.OUTPUTS[:3]:
            ref = antsmc_out[v.name]
            assert (v.name, v.unit, v.type, v.causality) == (ref.name, ref.unit, ref.type,
                                                              ref.causality)
        names = [v.name for v in mod.PARAMETERS + mod.INPUTS + mod.OUTPUTS]
        assert len(names) == len(set(names))
        assert all(v.description and v.unit for v in mod.PARAMETERS + mod.OUTPUTS)


def test_scenarios_differ_from_robust_toml_only_in_the_controller():
    text = (SCEN / "robust.toml").read_text()
    ref = text[text.index("connections = ["):text.index("[instances.controller]")]
    for kind, ident in (("pid", "PidController"), ("smc", "SmcController")):
        mine = (SCEN / f"robust-{kind}.toml").read_text()
        assert mine[mine.index("connections = ["):mine.index("[instances.controller]")] == ref
        assert f'fmu = "{ident}"' in mine
        assert mine[mine.index("[verdict]"):] == text[text.index("[verdict]"):]


def test_defaults_are_the_tuning_result():
    """components/pid.py and smc.py default to benchmarks/results/baselines-tuning.json."""
    res = json.loads((ROOT / "benchmarks" / "results" / "baselines-tuning.json").read_text())
    for kind, mod in (("pid", pid), ("smc", smc)):
        defaults = {v.name: v.start for v in mod.PARAMETERS}
        for name, value in res[kind]["parameters"].items():
            assert defaults[name] == pytest.approx(value, rel=1e-12), (kind, name)



def test_tuning_harness_runs(tmp_path):
    """benchmarks/tune_baselines.py end to end on a 2 s case, one round (its numbers mean
    nothing): the report and the JSON with the parameters of both baselines."""
    from benchmarks.tune_baselines import main

    assert main(["--stop", "2", "--rounds", "1", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "baselines-tuning.json").read_text())
    assert set(res["pid"]["parameters"]) == {f"{g}_{i}" for g in ("Kp", "Ti", "Td")
                                             for i in "uqr"}
    assert set(res["smc"]["parameters"]) == {f"{g}_{i}" for g in ("c", "K", "phi")
                                             for i in "uqr"}
    text = (tmp_path / "baselines-tuning.md").read_text()
    assert "## PID" in text and "## SMC" in text and "every run" in text

# -- FMU tier ------------------------------------------------------------------------------------
BASELINES = ("PidController", "SmcController")


@pytest.mark.fmu
@pytest.mark.parametrize("ident", BASELINES)
def test_baseline_fmu_validates(built_fmus, ident):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(built_fmus[ident])) == []


@pytest.mark.fmu
@pytest.mark.parametrize("ident", BASELINES)
def test_baseline_fmu_has_the_controller_interface(built_fmus, ident):
    """Inputs and tau outputs: the same names, types, causality, variability and units as
    AntsmcController's, in the modelDescription; units are declared for every Real."""
    from fmpy import read_model_description

    def interface(path):
        md = read_model_description(str(path))
        units = {u.name for u in md.unitDefinitions}
        assert all(v.unit in units for v in md.modelVariables if v.type == "Real")
        return {v.name: (v.type, v.causality, v.variability, v.unit)
                for v in md.modelVariables}

    ref = interface(built_fmus["AntsmcController"])
    mine = interface(built_fmus[ident])
    inputs_ = {n: a for n, a in ref.items() if a[1] == "input"}
    assert {n: a for n, a in mine.items() if a[1] == "input"} == inputs_
    for name in ("tau_u", "tau_q", "tau_r", "tau_u_demand", "tau_q_demand", "tau_r_demand",
                 "guard", "envelope"):
        assert mine[name] == ref[name], name


@pytest.mark.fmu
@pytest.mark.parametrize("kind", ["pid", "smc"])
def test_fmus_agree_with_the_in_process_loop(built_fmus, kind):
    """robust-<kind>.toml for 20 s through the FMUs and the master against the tuning loop of
    benchmarks/tune_baselines.py (the same components, in-process): they agree to round-off,
    so the tuning is representative of the FMU runs."""
    from benchmarks.tune_baselines import base_parameters, closed_loop
    from orchestrator.core.scenario import load_scenario

    sc = load_scenario(SCEN / f"robust-{kind}.toml", {"stop": 20.0, "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    a = np.array(rec.data).reshape(-1, len(rec.columns))
    col = {c: i for i, c in enumerate(rec.columns)}
    module = pid if kind == "pid" else smc
    rows = []
    for t, p_out, meas, y in closed_loop(kind, {}, 20.0, base_parameters(SCEN / "robust.toml")):
        rows.append((t, p_out[0], p_out[3], meas[0], meas[1]) + tuple(y[:3]) + (y[-1],))
    b = np.array(rows)
    names = ("time", "plant.xi", "plant.theta", "target.delta_true", "target.alpha_true",
             "controller.tau_u", "controller.tau_q", "controller.tau_r", "controller.envelope")
    assert a.shape[0] == b.shape[0] == 2001
    got = a[:, [col[n] for n in names]]
    rel = np.abs(got - b) / np.maximum(1.0, np.abs(b))
    assert rel.max() < 1e-9, names[int(np.argmax(rel.max(axis=0)))]
    assert module.OUTPUT_NAMES == tuple(c.split(".", 1)[1] for c in rec.columns
                                        if c.startswith("controller."))



@pytest.mark.fmu
@pytest.mark.parametrize("kind", ["pid", "smc"])
def test_scenario_parameters_are_checked_against_the_baseline(built_fmus, tmp_path, kind,
                                                               monkeypatch):
    """An ANTSMC parameter in a baseline's table is a scenario error naming it; a bad value
    is refused before the run (issue #18 S10), and an FMU the master cannot check (its
    pre-run check off) stops at initialization with the FMU's message naming it."""
    from orchestrator.core.master import MasterError
    from orchestrator.core.scenario import ScenarioError, load_scenario
    from orchestrator.core.system import load_system
    from orchestrator.run import run_scenario

    text = (SCEN / f"robust-{kind}.toml").read_text()
    bad = tmp_path / "unknown.toml"
    bad.write_text(text.replace("k_alpha = 4.8\n", "k_alpha = 4.8\nmu_u = 2.0\n"))
    with pytest.raises(ScenarioError, match="mu_u"):
        load_system(load_scenario(bad), fmu_dir(built_fmus), instantiate=False)
    name = "Kp_u" if kind == "pid" else "phi_u"
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("k_alpha = 4.8\n", f"k_alpha = 4.8\n{name} = -1.0\n"))
    # the declared min (Kp_u >= 0) or the component's open bound (phi_u > 0), before the run
    with pytest.raises(ScenarioError, match=rf"bad.toml:\d+: .*{name} = -1.0.* outside"):
        load_system(load_scenario(bad), fmu_dir(built_fmus), instantiate=False)
    import orchestrator.core.system as system_mod

    monkeypatch.setattr(system_mod, "_check_declared", lambda scenario, inst: None)
    monkeypatch.setattr(system_mod, "value_problem", lambda v, value: "")
    with pytest.raises(MasterError) as err:
        run_scenario(load_scenario(bad, {"stop": 1.0}), tmp_path / "out", fmu_dir(built_fmus),
                     progress=False, figures=False)
    assert err.value.instance == "controller"
    assert f"parameter {name} = -1.0 is outside the allowed range" in err.value.fmu_message

# -- closed loop ---------------------------------------------------------------------------------
@pytest.mark.fmu
@pytest.mark.closed_loop
@pytest.mark.parametrize("kind", ["pid", "smc"])
def test_baseline_scenarios_run_through_the_fmus(built_fmus, tmp_path, kind):
    """robust-<kind>.toml, 100 s through the FMUs (as auv-cosim run does): a finite run within
    the actuator limits and the pitch envelope, and the verdict it really earns."""
    from benchmarks.robust import Peaks
    from orchestrator.core.scenario import load_scenario
    from orchestrator.run import run_scenario

    sc = load_scenario(SCEN / f"robust-{kind}.toml", {"stop": 100.0})
    peaks = Peaks()
    res = run_scenario(sc, tmp_path, fmu_dir(built_fmus), progress=False, figures=False,
                       observers=[peaks])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert res.status == summary["status"] == "completed"
    verdict = summary["verdict"]
    print(f"robust-{kind}.toml, 100 s: {verdict}")
    assert verdict["verdict"] not in ("diverged", "lost", "singular"), verdict
    assert all(m <= lim for m, lim in zip(peaks.tau_max, (100.0, 50.0, 50.0))), peaks.tau_max
    assert peaks.theta_max <= math.radians(60.0)
    assert verdict["verdict"] == "tracked", verdict
    assert summary["metrics"]["settling_time"] <= 60.0

