"""The co-simulation master: scenario checks, wiring errors, failures, and closed-loop results."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import master_run

from orchestrator.auv.direct import run_direct
from orchestrator.auv.plots import load_results
from orchestrator.core.master import Master, MasterError
from orchestrator.core.observer import Observer
from orchestrator.core.scenario import (
    ScenarioError,
    WiringError,
    load_scenario,
    parse_scenario,
    resolve_scenario_path,
)
from orchestrator.core.system import MissingFmuError, free_system, load_system
from orchestrator.run import run_scenario

PAPER = resolve_scenario_path("paper")
PAPER_TEXT = PAPER.read_text()


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def variant(tmp_path: Path, old: str, new: str) -> Path:
    assert old in PAPER_TEXT, old
    return write(tmp_path, PAPER_TEXT.replace(old, new, 1))


def line_of(path: Path, fragment: str) -> int:
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if fragment in ln)


# -- scenario file errors (no FMU needed) ----------------------------------------------------
@pytest.mark.parametrize("old,new,fragment", [
    ("step = 0.01 ", "step = 0.0 ", "step = 0.0 s must be positive"),
    ("step = 0.01 ", "step = -0.01 ", "step = -0.01 s must be positive"),
    ("stop = 600.0 ", "stop = -5.0 ", "stop = -5.0 s must be after start = 0.0 s"),
    ("scheme = \"gs\"", "scheme = \"euler\"", "scheme = 'euler'; expected one of gs, jacobi"),
    ("start = 0.0 ", "stepp = 0.01 ", "unknown key 'stepp' in [simulation]"),
    ("record_interval = 0.1", "record_interval = 0.015",
     "record_interval = 0.015 s must be a positive whole multiple of step"),
    ("fmu = \"AuvPlant\"", "fmu = \"AuvPlant\"\nrate = 0", "instances.plant.rate = 0 must be"),
    ("fmu = \"AuvPlant\"", "fmu = \"AuvPlant\"\ncolour = 1",
     "unknown key 'colour' in [instances.plant]"),
])
def test_bad_scenario_values_name_file_line_and_key(tmp_path, old, new, fragment):
    path = variant(tmp_path, old, new)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert fragment in msg
    key = new.split("\n")[-1].split("=")[0].strip()
    assert msg.startswith(f"{path}:{line_of(path, key)}:"), msg


def test_bad_override_says_it_came_from_the_command_line():
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper", {"step": -0.5})
    assert "step = -0.5 s must be positive" in str(err.value)
    assert "given on the command line" in str(err.value)


def test_unknown_instance_in_connection(tmp_path):
    path = variant(tmp_path, '"plant.eta -> target.eta"', '"plnt.eta -> target.eta"')
    with pytest.raises(WiringError) as err:
        load_scenario(path)
    assert str(err.value).startswith(f"{path}:{line_of(path, 'plnt.eta')}:")
    assert "unknown instance 'plnt'" in str(err.value)


def test_malformed_connection_and_double_driver(tmp_path):
    path = variant(tmp_path, '"plant.eta -> target.eta"', '"plant.eta => target.eta"')
    with pytest.raises(ScenarioError, match="is not of the form"):
        load_scenario(path)
    path = variant(tmp_path, '"plant.eta -> target.eta"', '"plant.xi -> target.xi"')
    with pytest.raises(WiringError, match="input target.xi is driven twice"):
        load_scenario(path)


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "[simulation\nstop = 1"))
    with pytest.raises(ScenarioError, match="cannot read the scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_not_a_whole_number_of_steps():
    with pytest.raises(ScenarioError, match="not a whole number of steps"):
        parse_scenario({"simulation": {"stop": 1.005, "step": 0.01},
                        "instances": {"a": {"fmu": "AuvPlant"}}})


# -- wiring errors against the FMUs' modelDescriptions ---------------------------------------
@pytest.mark.fmu
@pytest.mark.parametrize("old,new,cls,fragment", [
    ('"plant.eta -> target.eta"', '"plant.etta -> target.eta"', WiringError,
     "instance 'plant' (AuvPlant.fmu) has no variable 'etta' (did you mean 'eta'"),
    ('"plant.eta -> target.eta"', '"controller.delta -> target.eta"', WiringError,
     "the source controller.delta is an input, expected an output"),
    ('"plant.eta -> target.eta"', '"plant.eta -> target.delta"', WiringError,
     "the destination target.delta is an output, expected an input"),
    ('"controller.tau_r -> plant.tau_r"', '"controller.guard -> plant.tau_r"', WiringError,
     "type mismatch, controller.guard is Integer but plant.tau_r is Real"),
    ("V_c_eta = 0.0", "V_c_etaa = 0.0", ScenarioError,
     "parameter instances.plant.parameters.V_c_etaa: instance 'plant' (AuvPlant.fmu) has no "
     "variable 'V_c_etaa'"),
    ("p_u = 9", "p_u = 9.5", ScenarioError,
     "instances.controller.parameters.p_u = 9.5: expected an Integer value"),
    ("V_c_eta = 0.0", "xi = 1.0", ScenarioError, "'xi' is an output, not a parameter"),
])
def test_wiring_errors_are_caught_before_the_run(built_fmus, tmp_path, old, new, cls, fragment):
    path = variant(tmp_path, old, new)
    fmu_dir = built_fmus["AuvPlant"].parent
    with pytest.raises(cls) as err:
        load_system(load_scenario(path), fmu_dir, instantiate=False)
    msg = str(err.value)
    assert fragment in msg, msg
    assert msg.startswith(f"{path}:{line_of(path, new)}:"), msg


@pytest.mark.fmu
def test_missing_fmu_is_named(built_fmus, tmp_path):
    path = variant(tmp_path, 'fmu = "TargetSensor"', 'fmu = "TargetSensr"')
    with pytest.raises(MissingFmuError) as err:
        load_system(load_scenario(path), built_fmus["AuvPlant"].parent, instantiate=False)
    assert "instance 'target': FMU file" in str(err.value)
    assert "TargetSensr.fmu does not exist" in str(err.value)
    assert str(err.value).startswith(f"{path}:{line_of(path, '[instances.target]')}:")


# -- failures during a run --------------------------------------------------------------------
@pytest.mark.fmu
def test_fmu_error_mid_run_leaves_readable_partial_results(built_fmus, tmp_path):
    # an unstable plant (positive linear surge damping) overflows after some steps
    path = variant(tmp_path, "V_c_eta = 0.0", "X_u = 1.0e7")
    sc = load_scenario(path, {"stop": 20.0, "record_interval": 0.01})
    out = tmp_path / "out"
    with pytest.raises(MasterError) as err:
        run_scenario(sc, out, built_fmus["AuvPlant"].parent, progress=False)
    e = err.value
    assert e.instance == "plant" and e.call == "fmi2DoStep" and 0.0 < e.time < 20.0
    assert "non-finite" in e.fmu_message
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert summary["failure"]["instance"] == "plant"
    assert "fmi2DoStep" in summary["error"]
    # docs/verdicts.md: the plant logs a blown-up state with the category logNonFinite (its
    # kind, components.variables.FAILURE_CATEGORIES): "diverged", whatever the text says
    assert e.fmu_category == "logNonFinite" and summary["failure"]["kind"] == "non_finite"
    assert summary["verdict"]["verdict"] == "diverged"
    assert summary["verdict"]["time"] == e.time
    assert not (out / "results.csv").exists() and not (out / "results.csv.part").exists()
    r = load_results(out)  # results.partial.csv
    assert len(r["time"]) >= 2 and np.all(np.diff(r["time"]) > 0)
    assert r["time"][-1] <= e.time + 1e-9
    assert np.all(np.isfinite(r["plant.xi"]))


@pytest.mark.fmu
def test_interrupted_run_keeps_partial_results(built_fmus, tmp_path):
    class Interrupt(Observer):
        def observe(self, k, t, master):
            if k == 150:
                raise KeyboardInterrupt

    sc = load_scenario("paper", {"stop": 5.0})
    system = load_system(sc, built_fmus["AuvPlant"].parent)
    from orchestrator.core.recorder import CsvRecorder
    rec = CsvRecorder(tmp_path, every=1, flush_rows=40)
    with pytest.raises(KeyboardInterrupt):
        Master(system, [rec, Interrupt()]).run()
    free_system(system)
    r = load_results(tmp_path)
    assert (tmp_path / "results.partial.csv").exists()
    assert len(r["time"]) == 151 and abs(r["time"][-1] - 1.5) < 1e-12


@pytest.mark.fmu
def test_parameter_error_stops_the_run_at_initialization(built_fmus, tmp_path, monkeypatch):
    """The master checks the parameter before anything runs (issue #18 S10); an FMU the
    master cannot check (here: its pre-run check switched off) stops at initialization."""
    path = variant(tmp_path, "p_u = 9", "p_u = 8")
    sc = load_scenario(path, {"stop": 1.0})
    with pytest.raises(ScenarioError, match=r"\.toml:\d+: instance 'controller': controller: "
                                            r"parameter p_u = 8 must be a positive odd"):
        run_scenario(sc, tmp_path / "out", built_fmus["AuvPlant"].parent, progress=False)
    assert not (tmp_path / "out").exists()
    import orchestrator.core.system as system_mod

    monkeypatch.setattr(system_mod, "_check_declared", lambda scenario, inst: None)
    monkeypatch.setattr(system_mod, "value_problem", lambda v, value: "")
    with pytest.raises(MasterError) as err:
        run_scenario(sc, tmp_path / "out", built_fmus["AuvPlant"].parent, progress=False)
    assert err.value.instance == "controller"
    assert "p_u = 8 must be a positive odd integer" in err.value.fmu_message
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert summary["verdict"]["verdict"] == "not settled"  # failed, for a reason it names
    assert "p_u = 8" in summary["verdict"]["reason"]


# -- semantics --------------------------------------------------------------------------------
@pytest.mark.fmu
@pytest.mark.parametrize("scheme", ["gs", "jacobi"])
def test_fmu_cosimulation_equals_direct_loop(built_fmus, scheme):
    """Same components, same order, same step: the two routes agree to round-off.

    Measured: max |difference| 4e-11 (relative 5e-12) over 30 s. The only source is that
    the sensor FMU's time is current_time + step_size while the direct loop counts
    t0 + (k+1) h, an ulp apart; the closed loop carries that. Tolerance 1e-9 relative.
    """
    sc = load_scenario("paper", {"stop": 30.0, "scheme": scheme})
    rec = master_run(built_fmus, sc)
    direct = run_direct(sc)
    assert rec.columns == direct.columns
    a = np.array(rec.data).reshape(-1, len(rec.columns))
    b = np.array(direct.data).reshape(-1, len(direct.columns))
    assert a.shape == b.shape == (301, len(rec.columns))
    rel = np.abs(a - b) / np.maximum(1.0, np.abs(b))
    assert rel.max() < 1e-9, rec.columns[int(np.argmax(rel.max(axis=0)))]


VEHICLES = Path(__file__).resolve().parent.parent / "scenarios" / "vehicles"


def _as_arrays(rec, direct):
    """The FMU recording and the direct loop's rows as two arrays of the same columns."""
    assert rec.columns == direct.columns
    a = np.array(rec.data).reshape(-1, len(rec.columns))
    b = np.array(direct.data).reshape(-1, len(direct.columns))
    return a, b


@pytest.mark.fmu
@pytest.mark.parametrize("scheme", ["gs", "jacobi"])
@pytest.mark.parametrize("name", ["sensor-b", "lag-0.3", "helix-fast"])
def test_fmu_cosimulation_with_the_estimator_equals_direct_loop(built_fmus, name, scheme):
    """plant -> target -> estimator -> controller: the FMUs and run_direct agree to round-off.

    sensor-b: latency 0.2 s (the estimator's rollback), 10 % dropouts, 2 Hz, no chi measured;
    lag-0.3: sensor A at 10 Hz, a 0.3 s actuator lag; in both the CA model (E11) and the
    robust controller; helix-fast: the IMM (model 2). In all three the estimator's valid and
    sd_* feed the controller. Every column (plant, sensor, estimator, controller) is compared.
    Measured over 30 s: relative 1.0e-12 (gs) and 1.2e-12 (jacobi) on sensor-b, 4.4e-12 and
    6.8e-12 on lag-0.3. Why a tolerance at all: as for the paper's wiring, the sensor FMU's
    time is current_time + step_size, an ulp away from the direct loop's t0 + (k+1) h; that
    round-off enters the target law and is amplified by the closed loop (controller, plant,
    estimator). Tolerance 1e-9 relative: over two orders of magnitude above round-off.
    """
    sc = load_scenario(VEHICLES / f"{name}.toml", {"stop": 30.0, "scheme": scheme})
    assert "estimator" in sc.instances
    rec = master_run(built_fmus, sc)
    a, b = _as_arrays(rec, run_direct(sc))
    assert a.shape == b.shape and a.shape[0] == 301
    assert {"estimator.delta", "estimator.chi1", "estimator.nis"} <= set(rec.columns)
    rel = np.abs(a - b) / np.maximum(1.0, np.abs(b))
    worst = rec.columns[int(np.argmax(rel.max(axis=0)))]
    assert rel.max() < 1e-9, (worst, rel.max())


@pytest.mark.fmu
def test_raw_estimator_fmu_passes_the_measurements_through(built_fmus):
    """estimator.mode = 1 (E10) in a 2 s FMU run (Gauss-Seidel, every point recorded): its
    delta, alpha, beta are the sensor's, exactly, at every point (held between samples as the
    sensor holds them), chi1..chi3 are 0, no covariance is reported."""
    sc = load_scenario(VEHICLES / "sensor-b.toml", {"stop": 2.0, "record_interval": 0.01})
    sc.instances["estimator"].parameters["mode"] = 1
    rec = master_run(built_fmus, sc)
    assert len(rec.column("time")) == 201
    for name in ("delta", "alpha", "beta"):
        assert rec.column(f"estimator.{name}") == rec.column(f"target.{name}"), name
    for name in ("chi1", "chi2", "chi3"):
        assert set(rec.column(f"estimator.{name}")) == {0.0}, name
    # the sensor measured something: 2 Hz, the first due at 0.2 s (latency), 10 % dropouts
    fresh = rec.column("target.sample_fresh")
    assert 2 <= sum(fresh) <= 4 and len(set(rec.column("target.delta"))) >= 3
    assert set(rec.column("estimator.var_r_xi")) == {0.0}  # no filter: no covariance
    assert rec.column("estimator.valid")[-1] == 1.0


@pytest.mark.fmu
def test_initial_outputs_are_propagated_and_times_are_counted(built_fmus):
    sc = load_scenario("paper", {"stop": 1.0, "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    assert abs(rec.column("target.delta")[0] - math.sqrt(75.0)) < 1e-12
    assert rec.column("controller.tau_u")[0] != 0.0       # computed from the t0 measurements
    assert rec.column("plant.tau_u_act")[1] == rec.column("controller.tau_u")[0]
    times = rec.column("time")
    assert times == [0.0 + k * 0.01 for k in range(101)]  # t = t0 + k h, exactly


@pytest.mark.fmu
def test_rate_multiple_steps_the_controller_every_second_step(built_fmus, tmp_path):
    path = variant(tmp_path, 'fmu = "AntsmcController"', 'fmu = "AntsmcController"\nrate = 2')
    sc = load_scenario(path, {"stop": 1.0, "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    tau = rec.column("controller.tau_u")
    # its output appears at the end of each of its 0.02 s steps (points 2, 4, ...) and is held
    # at the odd points in between
    assert all(tau[2 * i + 1] == tau[2 * i] for i in range(50))
    assert tau[0] != tau[2] != tau[4]


# -- the paper's claims (closed loop) ---------------------------------------------------------
@pytest.mark.fmu
@pytest.mark.closed_loop
def test_paper_case_reproduces_the_claims(built_fmus, tmp_path):
    """auv-cosim run on the paper's case: after 60 s |delta - delta_0| <= 0.05 m and
    |alpha|, |beta| <= 0.01 rad for the rest of the run; thrust large at first and of the order
    of 10 N afterwards; all figures written."""
    sc = load_scenario("paper")
    result = run_scenario(sc, tmp_path, built_fmus["AuvPlant"].parent, progress=False)
    m = result.summary["metrics"]
    after = m["max_after_60s"]
    assert after["delta_minus_delta0"] <= 0.05
    assert after["alpha"] <= 0.01 and after["beta"] <= 0.01
    assert m["settling_time"] is not None and m["settling_time"] <= 60.0
    tau_u = m["controls"]["tau_u"]
    assert tau_u["max_abs"] > 100.0                       # large at first
    assert 1.0 <= tau_u["mean_abs_after_60s"] <= 30.0     # "of the order of 10 N"
    figs = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert figs == sorted(["fig5_trajectories.png", "fig6_velocities.png",
                           "fig7_tracking_errors.png", "fig8_control_efforts.png",
                           "fig9_nn_estimates.png", "fig10_adaptive_gains.png"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["real_time_factor"] > 0
    r = load_results(tmp_path)
    assert len(r["time"]) == 6001 and r["time"][-1] == 600.0


def _direct_metrics(sc):
    from orchestrator.auv.kpis import tracking_metrics

    res = run_direct(sc)
    t = res.column("time")
    d0 = sc.instances["controller"].parameters["delta_0"]
    errors = [[x - d0 for x in res.column("target.delta_true")],
              res.column("target.alpha_true"), res.column("target.beta_true")]
    taus = [res.column(f"controller.tau_{c}") for c in "uqr"]
    return tracking_metrics(t, errors, taus, (0.05, 0.01, 0.01), 60.0)


@pytest.mark.closed_loop
def test_jacobi_also_converges_on_the_paper_case():
    m = _direct_metrics(load_scenario("paper", {"scheme": "jacobi", "record_interval": 0.01}))
    assert m["max_after_60s"]["delta_minus_delta0"] <= 0.05
    assert m["max_after_60s"]["alpha"] <= 0.01 and m["max_after_60s"]["beta"] <= 0.01


@pytest.mark.closed_loop
def test_halving_the_step_changes_the_metrics_little():
    """h = 0.01 s vs 0.005 s (Gauss-Seidel, every point recorded), paper's case, 600 s.

    Measured changes: IAE 0.05 % / 1.2 % / 1.4 % (delta, alpha, beta), control energy
    < 0.5 %, settling time 0.12 s, max |delta - delta_0| after 60 s 0.7 mm, max |alpha|,
    |beta| after 60 s 2.3e-3 / 4.9e-3 rad. The last two are the peaks of the manoeuvre at
    t ~ 314 s (the vehicle turns round when its motion through the water has become
    backwards), which is sensitive to h; see docs/results.md. Tolerances: IAE and energy 5 %,
    settling time 0.5 s, peak range error 0.005 m, peak bearing errors 0.01 rad (the claim's
    band).
    """
    a = _direct_metrics(load_scenario("paper", {"record_interval": 0.01}))
    b = _direct_metrics(load_scenario("paper", {"step": 0.005, "record_interval": 0.01}))
    for key, tol in (("delta_minus_delta0", 0.005), ("alpha", 0.01), ("beta", 0.01)):
        assert abs(a["max_after_60s"][key] - b["max_after_60s"][key]) < tol, key
        assert abs(a["iae"][key] - b["iae"][key]) < 0.05 * abs(b["iae"][key]), key
    assert abs(a["settling_time"] - b["settling_time"]) < 0.5
    for c in ("tau_u", "tau_q", "tau_r"):
        ea, eb = a["controls"][c]["energy"], b["controls"][c]["energy"]
        assert abs(ea - eb) < 0.05 * eb, c


@pytest.mark.fmu
@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parent.parent / "scenarios")
                                        .glob("*.toml")), ids=lambda p: p.name)
def test_bundled_scenarios_load_and_wire(built_fmus, path):
    sc = load_scenario(path)
    system = load_system(sc, built_fmus["AuvPlant"].parent, instantiate=False)
    if path.name.startswith("current-"):  # the current from the OceanCurrent FMU (#19)
        assert system.order == ["plant", "current", "target", "controller"]
        assert len(system.connections) == 26
        return
    assert system.order == ["plant", "target", "controller"]
    assert len(system.connections) == 20


@pytest.mark.fmu
@pytest.mark.parametrize("path", sorted(VEHICLES.glob("*.toml")), ids=lambda p: p.name)
def test_vehicle_scenarios_wire_the_estimator_as_the_direct_loop_does(built_fmus, path):
    from orchestrator.auv.direct import EST_DIAG, estimator_wiring

    sc = load_scenario(path)
    system = load_system(sc, built_fmus["AuvPlant"].parent, instantiate=False)
    assert system.order == ["plant", "target", "estimator", "controller"]
    assert sc.instances["estimator"].fmu == "TargetEstimator"
    diag = {f"estimator.{a} -> controller.{b}" for a, b in EST_DIAG}  # (R10'), (R12)
    assert {str(c) for c in sc.connections} == estimator_wiring("plant", "target", "estimator",
                                                                "controller") | diag


def test_cli_reports_bad_input_with_exit_code_2(tmp_path, capsys):
    from orchestrator.cli import main

    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read the scenario file" in capsys.readouterr().err
    assert main(["plot", str(tmp_path)]) == 2
    assert "no results.csv" in capsys.readouterr().err
    assert main(["validate", str(tmp_path)]) == 1
    assert "no .fmu files" in capsys.readouterr().err


@pytest.mark.fmu
def test_bare_getter_and_setter_are_the_same_c_calls(built_fmus):
    """orchestrator.core.fmi.bare_function calls the FMU's own fmi2GetReal / fmi2SetReal.

    The master's hot path uses it (no ctypes prototype: arguments converted once). A value set
    through the bare setter is read back exactly through fmpy's prototype and through the
    bare getter; a Python float, which only a prototype converts, is refused by ctypes (no
    value reaches the FMU).
    """
    import ctypes

    from orchestrator.core.fmi import bare_function, load_slave

    slave = load_slave(built_fmus["AuvPlant"], "plant")
    try:
        fmu = slave.fmu
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        vr_in, vr_out = slave.vr("tau_u"), slave.vr("tau_u_act")
        comp = ctypes.c_void_p(fmu.component)
        vrs, one = (ctypes.c_uint * 1)(vr_in), ctypes.c_size_t(1)
        setter = bare_function(fmu.dll.fmi2SetReal)
        getter = bare_function(fmu.dll.fmi2GetReal)
        assert setter(comp, vrs, one, (ctypes.c_double * 1)(12.5)) == 0   # fmi2OK
        out = (ctypes.c_double * 1)()
        assert getter(comp, vrs, one, out) == 0 and out[0] == 12.5      # the input, read back
        assert fmu.getReal([vr_in]) == [12.5]
        fmu.exitInitializationMode()
        assert getter(comp, (ctypes.c_uint * 1)(vr_out), one, out) == 0
        assert out[0] == fmu.getReal([vr_out])[0]
        with pytest.raises(ctypes.ArgumentError):
            setter(comp, vrs, one, 3.0)
        assert fmu.getReal([vr_in]) == [12.5]
    finally:
        slave.free()
