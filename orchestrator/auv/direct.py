"""The direct loop: the same components stepped in-process by plain Python, no FMI in between.

It mirrors, call for call, what the FMU adapters (``fmus/``) and the master
(:mod:`orchestrator.core.master`) do for the paper's wiring (plant -> target -> controller ->
plant), and for the same wiring with the target estimator between the sensor and the
controller (plant -> target -> estimator -> controller -> plant, scenarios/vehicles/), so the
two routes must agree to round-off. It serves as the cross-check of the FMU co-simulation and
as the speed floor of this design (benchmarks).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional

from components import controller as ctrl_mod
from components import estimator as est_mod
from components import plant as plant_mod
from components import sensor as sensor_mod
from components import target as target_mod
from orchestrator.core.scenario import Scenario, ScenarioError

POSE = ("xi", "eta", "zeta", "theta", "psi")
MEAS = ("delta", "alpha", "beta", "chi1", "chi2", "chi3")
VEL = ("u", "v", "w", "q", "r", "theta")
TAU = ("tau_u", "tau_q", "tau_r")
EST_MEAS = (("delta", "delta_meas"), ("alpha", "alpha_meas"), ("beta", "beta_meas"),
            ("sample_fresh", "sample_fresh"))   # sensor output -> estimator input
EST_OWN = ("u", "v", "w", "theta", "psi")      # plant output -> estimator input
#: estimator output -> controller input, each optional: what the estimator knows of its
#: estimate, (R10'), (R12), (R13) (docs/robust-mode.md); an input left unwired keeps its default
EST_DIAG = (("valid", "est_valid"), ("sd_delta", "sd_delta"), ("sd_alpha", "sd_alpha"),
            ("sd_beta", "sd_beta"))


def paper_wiring(plant: str, target: str, controller: str) -> set:
    """The connections the direct loop implements, as ``"a.x -> b.y"`` strings."""
    wires = {f"{plant}.{n} -> {target}.{n}" for n in POSE}
    wires |= {f"{target}.{n} -> {controller}.{n}" for n in MEAS}
    wires |= {f"{plant}.{n} -> {controller}.{n}" for n in VEL}
    wires |= {f"{controller}.{n} -> {plant}.{n}" for n in TAU}
    return wires


def estimator_wiring(plant: str, target: str, estimator: str, controller: str) -> set:
    """The paper's wiring with the estimator between the sensor and the controller."""
    wires = {f"{plant}.{n} -> {target}.{n}" for n in POSE}
    wires |= {f"{target}.{a} -> {estimator}.{b}" for a, b in EST_MEAS}
    wires |= {f"{plant}.{n} -> {estimator}.{n}" for n in EST_OWN}
    wires |= {f"{estimator}.{n} -> {controller}.{n}" for n in MEAS}
    wires |= {f"{plant}.{n} -> {controller}.{n}" for n in VEL}
    wires |= {f"{controller}.{n} -> {plant}.{n}" for n in TAU}
    return wires


@dataclass
class DirectResult:
    """Recorded rows (``time`` first, then the same columns as the FMU run)."""

    columns: List[str]
    data: Any = field(default_factory=lambda: array("d"))

    @property
    def n_rows(self) -> int:
        """Number of rows."""
        return len(self.data) // len(self.columns)

    def column(self, name: str) -> List[float]:
        """One column as a list."""
        i, n = self.columns.index(name), len(self.columns)
        return list(self.data[i::n])


def _roles(scenario: Scenario) -> Dict[str, str]:
    roles = {}
    for name, spec in scenario.instances.items():
        ident = spec.fmu.rsplit("/", 1)[-1].removesuffix(".fmu")
        roles[ident] = name
        if spec.rate != 1:
            raise ScenarioError(f"{scenario.where('rate')}: the direct loop supports rate = 1 "
                                f"only (instance {name!r} has rate {spec.rate})")
    if set(roles) - {"TargetEstimator"} != {"AuvPlant", "TargetSensor", "AntsmcController"} \
            or len(roles) != len(scenario.instances):
        raise ScenarioError(f"{scenario.path}: the direct loop needs one AuvPlant, one "
                            "TargetSensor, one AntsmcController and at most one "
                            "TargetEstimator instance")
    return roles


class _Parts:
    """The components of a direct run and the calls both wirings share."""

    def __init__(self, scenario: Scenario, pn: str, tn: str, cn: str) -> None:
        self.plant = plant_mod.PlantModel(dict(scenario.instances[pn].parameters))
        sparams = sensor_mod.make_sensor_params(dict(scenario.instances[tn].parameters))
        self.traj = target_mod.Trajectory(sparams)
        self.sensor = sensor_mod.SensorModel(sparams)
        self.ctrl = ctrl_mod.AntsmcController(dict(scenario.instances[cn].parameters))
        self.t0 = scenario.start

    def sense(self, k: int, t: float, pose: Any) -> tuple:
        """The TargetSensor adapter's outputs at point k (time t) for the AUV ``pose``."""
        p_d, v_d = self.traj(t)
        true = sensor_mod.measure_true(pose[0:3], pose[3], pose[4], p_d, v_d)
        meas, fresh = self.sensor.sample(k, t, self.t0, true)  # the FMU adapter's call
        return (*meas, *p_d, *v_d, true[0], true[1], true[2], 1.0 if fresh else 0.0)


def ctrl_inputs(meas: tuple, p_out: tuple) -> List[float]:
    """The controller's inputs from ``meas`` (sensor or estimator) and the plant's outputs.

    MEAS are the first six outputs of ``meas``; u, v, w, q, r are plant outputs 5..9, theta 3.
    """
    return list(meas[0:6]) + [p_out[5], p_out[6], p_out[7], p_out[8], p_out[9], p_out[3]]


#: ``probe(k, t, estimator, plant_outputs, sensor_outputs, estimator_outputs)``: called at
#: every communication point k >= 1 after the estimator's evaluation there (its
#: :meth:`posterior` is that instant's)
Probe = Callable[[int, float, Any, tuple, tuple, tuple], None]


def run_direct(scenario: Scenario, probe: Optional[Probe] = None) -> DirectResult:
    """Run the paper's system in-process with the scenario's parameters, step and scheme.

    ``probe`` (with an estimator only) sees the estimator and the true signals at every
    point, for the consistency tests of a closed loop (benchmarks/consistency.py).

    Raises
    ------
    ScenarioError
        If the scenario is not the paper's topology (three instances, the standard wiring,
        rate 1).
    """
    roles = _roles(scenario)
    pn, tn, cn = roles["AuvPlant"], roles["TargetSensor"], roles["AntsmcController"]
    en = roles.get("TargetEstimator")
    got = {str(c) for c in scenario.connections}
    want = paper_wiring(pn, tn, cn) if en is None else estimator_wiring(pn, tn, en, cn)
    diag = {} if en is None else {f"{en}.{a} -> {cn}.{b}": a for a, b in EST_DIAG}
    if not want <= got or not got - want <= set(diag):
        raise ScenarioError(f"{scenario.path}: the direct loop implements the paper's wiring "
                            "(with or without the estimator, whose diagnostics may feed the "
                            "controller) only; differences: "
                            f"{sorted((got ^ want) - set(diag))[:4]}")
    parts = _Parts(scenario, pn, tn, cn)
    if en is not None:
        wired = frozenset(diag[c] for c in got - want)
        return _run_with_estimator(scenario, parts, pn, tn, en, cn, probe, wired)
    if probe is not None:
        raise ScenarioError(f"{scenario.path}: a probe needs the estimator's wiring")
    plant, ctrl, sense = parts.plant, parts.ctrl, parts.sense
    t0, h, n_steps, jacobi = scenario.start, scenario.step, scenario.n_steps, \
        scenario.scheme == "jacobi"
    columns = (["time"] + [f"{pn}.{n}" for n in plant_mod.OUTPUT_NAMES]
               + [f"{tn}.{n}" for n in sensor_mod.OUTPUT_NAMES]
               + [f"{cn}.{n}" for n in ctrl_mod.OUTPUT_NAMES])
    result = DirectResult(columns)
    data = result.data
    every = scenario.record_every

    x = plant.initial_state()
    p_out = plant.outputs(x)
    s_in = p_out[0:5]
    s_out = sense(0, t0, s_in)
    c_in = ctrl_inputs(s_out, p_out)
    c_out = ctrl.evaluate(c_in)
    data.append(t0)
    data.extend(p_out + s_out + c_out)
    for k in range(n_steps):
        t = t0 + k * h
        t1 = t0 + (k + 1) * h
        if jacobi:
            tau = c_out[0:3]
            s_in = p_out[0:5]
            c_in = ctrl_inputs(s_out, p_out)
            x = plant.step(t, x, h, tau)
            ctrl.evaluate(c_in)
            ctrl.advance(h)
            p_out = plant.outputs(x)
            s_out = sense(k + 1, t1, s_in)
            c_out = ctrl.evaluate(c_in)
        else:
            x = plant.step(t, x, h, c_out[0:3])
            p_out = plant.outputs(x)
            s_out = sense(k + 1, t1, p_out[0:5])
            c_in = ctrl_inputs(s_out, p_out)
            ctrl.evaluate(c_in)
            ctrl.advance(h)
            c_out = ctrl.evaluate(c_in)
        if (k + 1) % every == 0:
            data.append(t1)
            data.extend(p_out + s_out + c_out)
    return result


def _run_with_estimator(scenario: Scenario, parts: _Parts, pn: str, tn: str, en: str,
                        cn: str, probe: Optional[Probe] = None,
                        wired: frozenset = frozenset()) -> DirectResult:
    """:func:`run_direct` for plant -> target -> estimator -> controller -> plant.

    The estimator is stepped as the FMU adapter steps it (input_timing 0: ``evaluate`` at the
    inputs of its step, ``advance``; 1: ``advance`` with them; then read again), between the
    sensor and the controller. ``wired``: the estimator outputs of :data:`EST_DIAG` connected
    to the controller (the others leave its inputs at their defaults).
    """
    plant, ctrl, sense = parts.plant, parts.ctrl, parts.sense
    est = est_mod.TargetEstimator(dict(scenario.instances[en].parameters))
    t0, h, n_steps, jacobi = scenario.start, scenario.step, scenario.n_steps, \
        scenario.scheme == "jacobi"
    columns = (["time"] + [f"{pn}.{n}" for n in plant_mod.OUTPUT_NAMES]
               + [f"{tn}.{n}" for n in sensor_mod.OUTPUT_NAMES]
               + [f"{en}.{n}" for n in est_mod.OUTPUT_NAMES]
               + [f"{cn}.{n}" for n in ctrl_mod.OUTPUT_NAMES])
    result = DirectResult(columns)
    data = result.data
    every = scenario.record_every
    fresh_at = sensor_mod.OUTPUT_NAMES.index("sample_fresh")
    # the controller's diagnostic inputs: (estimator output index or None, default value)
    c_defaults = {v.name: v.start for v in ctrl_mod.INPUTS}
    diag = [(est_mod.OUTPUT_NAMES.index(a) if a in wired else None, float(c_defaults[b]))
            for a, b in EST_DIAG] if wired else []

    def c_inputs(e_out: tuple, p_out: tuple) -> List[float]:
        row = ctrl_inputs(e_out, p_out)
        return row + [d if i is None else e_out[i] for i, d in diag] if diag else row

    def est_inputs(s_out: tuple, p_out: tuple) -> List[float]:
        # delta, alpha, beta, sample_fresh of the sensor; u, v, w (5..7), theta, psi (3, 4)
        return [s_out[0], s_out[1], s_out[2], s_out[fresh_at], p_out[5], p_out[6], p_out[7],
                p_out[3], p_out[4]]

    def step_estimator(e_in: List[float]) -> None:
        # the FMU adapter's doStep (fmus/target_estimator.py), by input_timing (T1)
        if est.timing_next:
            est.advance(h, e_in)
        else:
            est.evaluate(e_in)
            est.advance(h)

    x = plant.initial_state()
    p_out = plant.outputs(x)
    s_in = p_out[0:5]
    s_out = sense(0, t0, s_in)
    e_in = est_inputs(s_out, p_out)
    e_out = est.evaluate(e_in)
    c_in = c_inputs(e_out, p_out)
    c_out = ctrl.evaluate(c_in)
    data.append(t0)
    data.extend(p_out + s_out + e_out + c_out)
    for k in range(n_steps):
        t = t0 + k * h
        t1 = t0 + (k + 1) * h
        if jacobi:
            tau = c_out[0:3]
            s_in = p_out[0:5]
            e_in = est_inputs(s_out, p_out)
            c_in = c_inputs(e_out, p_out)
            x = plant.step(t, x, h, tau)
            step_estimator(e_in)
            ctrl.evaluate(c_in)
            ctrl.advance(h)
            p_out = plant.outputs(x)
            s_out = sense(k + 1, t1, s_in)
            e_out = est.evaluate(e_in)
            c_out = ctrl.evaluate(c_in)
        else:
            x = plant.step(t, x, h, c_out[0:3])
            p_out = plant.outputs(x)
            s_out = sense(k + 1, t1, p_out[0:5])
            e_in = est_inputs(s_out, p_out)
            step_estimator(e_in)
            e_out = est.evaluate(e_in)
            c_in = c_inputs(e_out, p_out)
            ctrl.evaluate(c_in)
            ctrl.advance(h)
            c_out = ctrl.evaluate(c_in)
        if probe is not None:
            probe(k + 1, t1, est, p_out, s_out, e_out)
        if (k + 1) % every == 0:
            data.append(t1)
            data.extend(p_out + s_out + e_out + c_out)
    return result
