"""FMU tier: build into a temporary folder, validate, instantiate, simulate, reject bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from lxml import etree

from components import allocation, controller, current, estimator, plant, remus100, sensor
from orchestrator.core.fmi import load_slave

pytestmark = pytest.mark.fmu

IDS = ("AuvPlant", "TargetSensor", "TargetEstimator", "AntsmcController", "OceanCurrent",
       "Remus100Plant", "ControlAllocation")


def has_shim(path) -> bool:
    """True if the FMU carries the status shim in front of pythonfmu's Linux binary."""
    with zipfile.ZipFile(path) as zf:
        return "binaries/linux64/pythonfmu-export.so" in zf.namelist()


def test_linux_fmus_carry_the_status_shim(built_fmus):
    # the build machines of this project have a C compiler: a missing shim is a build fault
    assert all(has_shim(built_fmus[i]) for i in IDS)


@pytest.mark.parametrize("ident", IDS)
def test_validates_with_no_problems(built_fmus, ident):
    assert validate_fmu(str(built_fmus[ident])) == []


@pytest.mark.parametrize("ident", IDS)
def test_model_description_has_units_metadata_and_docs(built_fmus, ident):
    path = built_fmus[ident]
    with zipfile.ZipFile(path) as zf:
        root = etree.fromstring(zf.read("modelDescription.xml"))
        names = zf.namelist()
    defined = {u.get("name") for u in root.iter("Unit")}
    for u in root.iter("Unit"):  # a BaseUnit never empty: DNV's ospx 0.3.5 reads its factor
        assert u.find("BaseUnit").attrib, u.get("name")   # (issue #30; "1": factor="1")
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        if real is not None:
            assert real.get("unit") in defined, sv.get("name")
    for attr in ("author", "version", "description", "license"):
        assert root.get(attr)
    de = root.find("DefaultExperiment")
    assert de.get("stopTime") == "600.0" and de.get("stepSize") == "0.01"
    assert "documentation/index.html" in names and "documentation/equations.md" in names
    # the bundle is imported under its versioned name only
    scripts = [n for n in names if n.startswith("resources/") and n.endswith(".py")
               and not n.startswith("resources/pythonfmu/")]
    assert len(scripts) > 5
    for name in scripts:
        with zipfile.ZipFile(path) as zf:
            text = zf.read(name).decode()
        assert "from components" not in text and "from fmus" not in text, name


def test_units_of_named_variables(built_fmus):
    md = read_model_description(str(built_fmus["AntsmcController"]))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["tau_u"] == "N" and units["tau_q"] == "N.m" and units["theta"] == "rad"
    assert units["delta_0"] == "m" and units["kappa_u"] == "s"
    md = read_model_description(str(built_fmus["AuvPlant"]))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["X_uu"] == "kg/m" and units["I_y"] == "kg.m2" and units["q"] == "rad/s"
    md = read_model_description(str(built_fmus["TargetEstimator"]))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["delta_meas"] == "m" and units["alpha_meas"] == "rad" and units["u"] == "m/s"
    assert units["q_a"] == "m2/s3" and units["q_j"] == "m2/s5" and units["sigma_a0"] == "m/s2"
    assert units["latency"] == "s" and units["history"] == "s" and units["gate"] == "1"
    assert units["chi1"] == "m/s" and units["var_r_xi"] == "m2" and units["var_vd_xi"] == "m2/s2"
    assert units["nis"] == "1" and units["sample_fresh"] == "1"
    md = read_model_description(str(built_fmus["TargetSensor"]))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["latency"] == "s" and units["sample_fresh"] == "1"


def _scalar_variables(path) -> dict:
    with zipfile.ZipFile(path) as zf:
        root = etree.fromstring(zf.read("modelDescription.xml"))
    return {sv.get("name"): sv for sv in root.iter("ScalarVariable")}


@pytest.mark.parametrize("ident,module", [("TargetEstimator", estimator),
                                          ("TargetSensor", sensor),
                                          ("OceanCurrent", current),
                                          ("Remus100Plant", remus100),
                                          ("ControlAllocation", allocation)])
def test_declared_bounds_and_types_reach_the_model_description(built_fmus, ident, module):
    """Every declaration of the estimator, the sensor, the ocean current, the REMUS 100 and its
    allocation appears with its
    type, start, unit and bounds: a closed bound of a Real is min/max, an open one
    (sigma_delta > 0) none."""
    svs = _scalar_variables(built_fmus[ident])
    for v in module.PARAMETERS + module.INPUTS + module.OUTPUTS:
        sv = svs[v.name]
        assert sv.get("causality") == v.causality, v.name
        elem = sv.find(v.type)
        assert elem is not None, (v.name, v.type)
        if v.causality != "output":
            start = elem.get("start")
            if v.type == "Boolean":
                assert start == str(v.start).lower(), v.name
            elif v.type == "String":
                assert (start or "") == v.start, v.name
            else:
                assert float(start) == float(v.start), v.name
        if v.type != "Real":
            continue
        assert elem.get("unit") == v.unit, v.name
        low = None if v.low is None or v.low_open else float(v.low)
        high = None if v.high is None or v.high_open else float(v.high)
        assert (None if elem.get("min") is None else float(elem.get("min"))) == low, v.name
        assert (None if elem.get("max") is None else float(elem.get("max"))) == high, v.name


def test_the_new_variables_declare_what_the_docs_say(built_fmus):
    est = _scalar_variables(built_fmus["TargetEstimator"])
    assert est["latency"].find("Real").get("min") == "0.0"
    assert est["latency"].find("Real").get("max") is None   # bounded by history (E9) instead
    assert est["history"].find("Real").get("min") == "0.0"
    assert est["sigma_delta"].find("Real").get("min") is None   # open bound: > 0
    for name in ("model", "mode", "own_motion", "max_rejects"):
        assert est[name].find("Integer") is not None, name
    inputs = [n for n, sv in est.items() if sv.get("causality") == "input"]
    assert inputs == ["delta_meas", "alpha_meas", "beta_meas", "sample_fresh", "u", "v", "w",
                      "theta", "psi"]
    outputs = [n for n, sv in est.items() if sv.get("causality") == "output"]
    assert outputs[:6] == ["delta", "alpha", "beta", "chi1", "chi2", "chi3"]
    sen = _scalar_variables(built_fmus["TargetSensor"])
    assert sen["measure_chi"].find("Boolean").get("start") == "true"
    latency = sen["latency"].find("Real")
    assert (latency.get("min"), latency.get("max"), latency.get("start")) == ("0.0", "60.0", "0")


def test_feedthrough_declared_in_model_structure(built_fmus):
    md = read_model_description(str(built_fmus["AuvPlant"]))
    assert all(u.dependencies == [] for u in md.outputs)
    md = read_model_description(str(built_fmus["AntsmcController"]))
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    tau_u = next(u for u in md.outputs if u.variable.name == "tau_u")
    # all but what the actuators report (read at a step by (R4''), never in the outputs of
    # the instant: an allocation feeding back its achieved forces makes no algebraic loop)
    delivered = {"tau_u_del", "tau_q_del", "tau_r_del"}
    assert delivered <= inputs
    assert {v.name for v in tau_u.dependencies} == inputs - delivered
    md = read_model_description(str(built_fmus["TargetEstimator"]))  # direct feed-through
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    assert all({v.name for v in u.dependencies} == inputs for u in md.outputs)


def run_plant_in_process(tau_u, steps, h):
    model = plant.PlantModel()
    x = model.initial_state()
    out = [model.outputs(x)]
    for k in range(steps):
        x = model.step(k * h, x, h, (tau_u, 0.0, 0.0))
        out.append(model.outputs(x))
    return np.array(out)


def test_plant_simulates_standalone_with_input_signal(built_fmus):
    h, steps = 0.05, 40
    signal = np.array([(0.0, 50.0), (10.0, 50.0)], dtype=[("time", float), ("tau_u", float)])
    res = simulate_fmu(str(built_fmus["AuvPlant"]), stop_time=steps * h, step_size=h,
                       output_interval=h, input=signal, output=["u", "xi", "theta"])
    ref = run_plant_in_process(50.0, steps, h)
    # same code, same order of operations: identical to round-off
    assert len(res) == steps + 1
    assert np.max(np.abs(res["u"] - ref[:, plant.OUTPUT_NAMES.index("u")])) < 1e-12
    assert np.max(np.abs(res["xi"] - ref[:, plant.OUTPUT_NAMES.index("xi")])) < 1e-12
    assert res["u"][-1] > 0.5  # 50 N of thrust against a 0.5 m/s current for 2 s


def test_controller_simulates_standalone_from_recorded_inputs(built_fmus, tmp_path):
    h, n = 0.01, 50
    t = np.arange(n + 1) * h
    cols = {name: np.zeros(n + 1) for name in controller.INPUT_NAMES}
    cols["delta"] = 8.0 - 0.02 * t
    cols["alpha"] = 0.3 + 0 * t
    cols["beta"] = -0.2 + 0 * t
    cols["chi1"] = 0.5 + 0 * t
    cols["u"] = 0.1 * t
    data = np.zeros(n + 1, dtype=[("time", float)] + [(c, float) for c in cols])
    data["time"] = t
    for c, v in cols.items():
        data[c] = v
    res = simulate_fmu(str(built_fmus["AntsmcController"]), stop_time=n * h, step_size=h,
                       output_interval=h, input=data, output=["tau_u", "u_c", "S_u"])
    assert np.all(np.isfinite(res["tau_u"]))
    # u_c of (10) at t = 0 from the first input row
    from components.guidance import virtual_laws
    u_c0 = virtual_laws(8.0, 0.3, -0.2, 0.0, 0.0, 0, 0, 0, 0, 0.5, 0, 0, 4.0, 1.5, 4.8, 4.8,
                        0.05, 0.1)[0]
    assert abs(res["u_c"][0] - u_c0) < 1e-12


def test_two_instances_in_one_process_are_independent(built_fmus):
    path = built_fmus["AntsmcController"]
    a = load_slave(path, "ctrl_a")
    b = load_slave(path, "ctrl_b")
    try:
        for s in (a, b):
            s.fmu.setupExperiment(startTime=0.0)
            s.fmu.enterInitializationMode()
        b.fmu.setReal([b.vr("k_delta")], [3.0])
        for s in (a, b):
            s.fmu.exitInitializationMode()
            s.fmu.setReal([s.vr("delta")], [6.0])
        ua, ub = (s.fmu.getReal([s.vr("u_c")])[0] for s in (a, b))
        assert abs(ua - 1.5 * 2.0) < 1e-12 and abs(ub - 3.0 * 2.0) < 1e-12
        for k in range(10):
            a.fmu.doStep(k * 0.01, 0.01)
        a_S = a.fmu.getReal([a.vr("S_u")])[0]
        b_S = b.fmu.getReal([b.vr("S_u")])[0]
        assert a_S != b_S  # a integrated its surface, b did not move
    finally:
        for s in (a, b):
            s.fmu.terminate()
            s.free()


@pytest.mark.parametrize("ident,name,setter,value,fragment", [
    ("AntsmcController", "p_u", "setInteger", 8, "p_u = 8 must be a positive odd integer"),
    ("AntsmcController", "delta_0", "setReal", -1.0,
     "delta_0 = -1.0 is outside the allowed range (0, inf)"),
    ("AntsmcController", "nn_width_r", "setReal", 0.0,
     "nn_width_r = 0.0 is outside the allowed range (0, inf)"),
    ("AuvPlant", "m", "setReal", -5.0, "parameter m = -5.0 is outside the allowed range (0, inf)"),
    ("AuvPlant", "T_act", "setReal", -0.2, "T_act = -0.2 is outside the allowed range [0, inf)"),
    ("TargetSensor", "p_dropout", "setReal", 1.5, "p_dropout = 1.5 is outside"),
    ("AntsmcController", "tau_q_max", "setReal", -50.0,
     "tau_q_max = -50.0 is outside the allowed range [0, inf)"),
    ("AntsmcController", "theta_max", "setReal", math.pi / 2,
     "theta_max = 1.5707963267948966 is outside the allowed range (0, 1.5708)"),
    ("AntsmcController", "mode", "setInteger", 2, "mode = 2 is not one of {0: paper, 1: robust}"),
    ("TargetEstimator", "sigma_delta", "setReal", 0.0,
     "estimator: parameter sigma_delta = 0.0 is outside the allowed range (0, inf)"),
    ("TargetEstimator", "latency", "setReal", 2.0,  # the cross-check: history 1 s by default
     "estimator: parameter history = 1.0 s must be at least latency = 2.0 s (E9)"),
    ("TargetEstimator", "model", "setInteger", 3, "model = 3 is not one of {0: cv, 1: ca, 2: imm}"),
    ("TargetEstimator", "mode", "setInteger", 2, "mode = 2 is not one of {0: ekf, 1: raw}"),
    ("TargetEstimator", "max_rejects", "setInteger", -1,
     "max_rejects = -1 is outside the allowed range [0, inf)"),
    ("TargetSensor", "latency", "setReal", 61.0,
     "target: parameter latency = 61.0 is outside the allowed range [0, 60]"),
    # issue #28's parameters: the consistency monitor (M1)-(M3), the IMM, the fallback (R12)
    ("TargetEstimator", "nis_window", "setInteger", 0,
     "nis_window = 0 is outside the allowed range [1, 10000]"),
    ("TargetEstimator", "r_scale_max", "setReal", 0.5,
     "r_scale_max = 0.5 is outside the allowed range [1, inf)"),
    ("TargetEstimator", "q_ct", "setReal", -1.0, "q_ct = -1.0 is outside the allowed range"),
    ("AntsmcController", "T_confirm", "setReal", -1.0,
     "controller: parameter T_confirm = -1.0 is outside the allowed range [0, 600]"),
    ("PidController", "u_safe", "setReal", -1.0, "u_safe = -1.0 is outside the allowed range"),
])
def test_bad_parameter_rejected_at_initialization(built_fmus, ident, name, setter, value,
                                                  fragment):
    """A bad parameter: fmi2ExitInitializationMode returns fmi2Error (through the status shim)
    and the log names the parameter, value and range; every doStep is then refused.

    (Without the shim, i.e. pythonfmu's binary alone, the call returns fmi2OK with the same
    logged error and the first doStep returns fmi2Discard; see docs/fmu-status.md.)
    """
    s = load_slave(built_fmus[ident], "bad")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        getattr(s.fmu, setter)([s.vr(name)], [value])
        with pytest.raises(FMICallException) as err:
            s.fmu.exitInitializationMode()
        assert err.value.status == 3  # fmi2Error
        errors = [m for m in s.messages if m.status == "ERROR"]
        assert len(errors) == 1 and fragment in errors[0].message, [m.message for m in s.messages]
        with pytest.raises(FMICallException) as err:
            s.fmu.doStep(0.0, 0.01)
        assert err.value.status == 3
        assert fragment in s.last_error() and "refused" in s.last_error()
    finally:
        s.free()


def test_host_survives_many_failing_instances(built_fmus):
    """Instantiate, fail (bad parameter, NaN input) and free repeatedly, then collect garbage:
    pythonfmu crashes the process here if an exception ever escapes a callback."""
    import gc

    for k in range(4):
        s = load_slave(built_fmus["AntsmcController"], f"loop{k}")
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.fmu.setInteger([s.vr("q_u")], [4 + k % 2 * 5])  # 4 (even) or 9 (ratio 1)
        with pytest.raises(FMICallException):
            s.fmu.exitInitializationMode()
        with pytest.raises(FMICallException):
            s.fmu.doStep(0.0, 0.01)
        with pytest.raises(FMICallException):  # state error: no setter (FMI 2.0, 4.2.4)
            s.fmu.setReal([s.vr("u")], [float("inf")])
        assert "fmi2SetReal: not allowed in state error" in s.last_error()
        with pytest.raises(FMICallException):  # fmi2Error (the shim), the reason logged
            s.fmu.getReal([s.vr("tau_u")])
        with pytest.raises(FMICallException):  # unknown value reference: fmi2Error, logged
            s.fmu.getReal([10_000])
        s.free()
        gc.collect()
    assert True  # reaching this line is the assertion: the process is alive


@pytest.mark.parametrize("ident,name", [("AntsmcController", "delta"), ("AuvPlant", "tau_u"),
                                        ("TargetSensor", "psi"),
                                        ("TargetEstimator", "delta_meas"),
                                        ("TargetEstimator", "psi"),
                                        ("Remus100Plant", "n_c"),
                                        ("ControlAllocation", "tau_q")])
def test_nan_input_fails_the_step_with_a_named_message(built_fmus, ident, name):
    s = load_slave(built_fmus[ident], "nan")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        s.fmu.doStep(0.0, 0.01)
        s.fmu.setReal([s.vr(name)], [float("nan")])
        with pytest.raises(FMICallException) as err:
            s.fmu.doStep(0.01, 0.01)
        assert err.value.status == 3  # fmi2Error (the shim; pythonfmu alone: fmi2Discard)
        assert f"input {name} = nan is not finite" in s.last_error()
        assert "t = 0.01 s" in s.last_error()
        s.fmu.terminate()
    finally:
        s.free()


def test_fixed_parameter_change_after_init_is_refused_with_error(built_fmus):
    s = load_slave(built_fmus["AntsmcController"], "fixed")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        with pytest.raises(FMICallException) as err:
            s.fmu.setReal([s.vr("k_delta")], [9.0])
        assert err.value.status == 3  # fmi2Error (the shim; pythonfmu alone: fmi2OK)
        assert s.fmu.getReal([s.vr("k_delta")]) == [1.5]
        assert "k_delta is fixed after initialization" in s.last_error()
    finally:
        s.free()


OTHER_FMU = '''
from pythonfmu.fmi2slave import Fmi2Slave, Fmi2Causality, Real
from components.thing import VALUE


class OtherSlave(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = VALUE
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        return True
'''

SUBPROCESS = '''
import json, sys
{block}
import numpy as np
from fmpy import simulate_fmu
out = {{}}
for path in sys.argv[1:]:
    res = simulate_fmu(path, stop_time=0.05, step_size=0.01)
    out[path] = {{n: float(res[n][-1]) for n in res.dtype.names}}
print(json.dumps(out))
'''


def _run(paths, block, cwd):
    code = SUBPROCESS.format(block=block)
    proc = subprocess.run([sys.executable, "-c", code, *map(str, paths)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_fmus_work_without_the_project_importable(built_fmus, tmp_path):
    """Imports of the project's packages are blocked: the FMUs must use their bundled copy."""
    block = "sys.modules['components'] = None; sys.modules['fmus'] = None"
    out = _run([built_fmus[i] for i in IDS], block, tmp_path)
    plant_out = out[str(built_fmus["AuvPlant"])]
    ref = run_plant_in_process(0.0, 5, 0.01)[-1]
    for name in ("xi", "u", "u_r"):
        assert abs(plant_out[name] - ref[plant.OUTPUT_NAMES.index(name)]) < 1e-12, name
    sensor_out = out[str(built_fmus["TargetSensor"])]
    assert abs(sensor_out["xi_d"] - (100.0 + 0.5 * 0.05)) < 1e-12
    est_out = out[str(built_fmus["TargetEstimator"])]  # no fresh sample: not initialised
    assert est_out["valid"] == 0.0 and est_out["delta"] == 0.0 and est_out["var_r_xi"] == 0.0


def test_coexists_with_an_unrelated_pythonfmu_fmu_with_a_components_package(built_fmus,
                                                                            tmp_path):
    src = tmp_path / "other"
    (src / "components").mkdir(parents=True)
    (src / "components" / "__init__.py").write_text("")
    (src / "components" / "thing.py").write_text("VALUE = 42.0\n")
    script = src / "other_slave.py"
    script.write_text(textwrap.dedent(OTHER_FMU))
    # built in a fresh interpreter: this one already has the project's `components` loaded
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d",
                    str(tmp_path), str(src / "components")], check=True, cwd=src,
                   capture_output=True, timeout=300)
    other = tmp_path / "OtherSlave.fmu"
    # unrelated FMU first, then ours, then the other order
    out = _run([other, built_fmus["AntsmcController"], built_fmus["AuvPlant"]], "", tmp_path)
    assert out[str(other)]["y"] == 42.0
    assert np.isfinite(out[str(built_fmus["AntsmcController"])]["tau_u"])
    out = _run([built_fmus["AntsmcController"], other], "", tmp_path)
    assert out[str(other)]["y"] == 42.0


def test_plant_pitch_limit_fails_the_step_with_a_named_message(built_fmus):
    """theta_0 = -1.4 rad, q = -2 rad/s with no pitch damping or restoring (theta linear in t):
    the second 0.05 s doStep passes theta_limit = 89 deg at t = 0.0767 s. The doStep returns
    fmi2Error with the plant's message (angle, limit, "pi/2", sub-step time) and the outputs
    stay at the last communication point."""
    s = load_slave(built_fmus["AuvPlant"], "pitch")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        for name, value in (("theta_0", -1.4), ("q_0", -2.0), ("V_c_xi", 0.0), ("GM_L", 0.0),
                            ("M_q", 0.0), ("M_qq", 0.0), ("Z_qq", 0.0)):
            s.fmu.setReal([s.vr(name)], [value])
        s.fmu.exitInitializationMode()
        s.fmu.doStep(0.0, 0.05)
        with pytest.raises(FMICallException) as err:
            s.fmu.doStep(0.05, 0.05)
        assert err.value.status == 3  # fmi2Error (the shim; pythonfmu alone: fmi2Discard)
        message = s.last_error()
        assert "doStep at t = 0.05 s failed" in message
        assert "theta = -1.5600 rad (-89.38 deg) passed the limit theta_limit" in message
        assert "pi/2 at t = 0.08 s" in message
        assert abs(s.fmu.getReal([s.vr("theta")])[0] + 1.5) < 1e-12
        s.fmu.terminate()
    finally:
        s.free()


def test_a_reused_reference_list_is_read_afresh():
    """The adapters try the last call's plan first; a caller that changes its list in place
    between two calls still gets the values of the references it passes now."""
    from fmus.auv_plant import AuvPlant

    slave = AuvPlant(instance_name="p")
    slave.setup_experiment(0.0)
    slave.exit_initialization_mode()
    index = slave._real_out_index
    value = dict(zip(index, (slave._outputs()[i] for i in index.values())))
    first_of = {}  # one reference per distinct value
    for vr in sorted(value):
        first_of.setdefault(value[vr], vr)
    a, b, c = list(first_of.values())[:3]
    vrs = [a, b]
    assert slave.get_real(vrs) == [value[a], value[b]]
    vrs[0] = c                            # the same list object, other references
    assert slave.get_real(vrs) == [value[c], value[b]]
    ins = sorted(slave._real_in_pos)
    refs = [ins[0]]
    slave.set_real(refs, [1.5])
    refs[0] = ins[1]
    slave.set_real(refs, [2.5])
    assert slave._inputs[slave._real_in_pos[ins[0]]] == 1.5
    assert slave._inputs[slave._real_in_pos[ins[1]]] == 2.5
