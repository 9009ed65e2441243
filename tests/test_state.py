"""Snapshot and restore of every component's whole state (components/state.py), fast tier.

The bit-identical claims use exact comparison (``==`` on tuples of floats, and
:func:`components.state.same` for trees, which compares floats bit for bit).
"""

from __future__ import annotations

import math
import random
from types import SimpleNamespace
from typing import Any, Dict, List, Tuple

import pytest

from components import controller as ctrl_mod
from components import pid, plant, sensor, smc, target
from components import state as st

ROBUST_PLANT = {"tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0, "T_act": 0.1,
                "V_c_xi": 0.25, "V_c_eta": 0.1}
ROBUST_CTRL = {"mode": 1, "tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0}
BASELINE_LIMITS = {"tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0}
H = 0.01


def make_loop(controller: Any, plant_params: Dict[str, Any],
              sensor_params: Dict[str, Any]) -> Dict[str, Any]:
    """A closed loop (plant -> target/sensor -> controller) as one object graph."""
    model = plant.PlantModel(plant_params)
    sp = sensor.make_sensor_params(sensor_params)
    loop = {"plant": model, "x": model.initial_state(), "traj": target.Trajectory(sp),
            "sensor": sensor.SensorModel(sp), "ctrl": controller, "k": 0, "tau": (0.0,) * 3}
    return loop


def step_loop(loop: Dict[str, Any], n: int) -> List[Tuple[float, ...]]:
    """``n`` Gauss-Seidel steps of ``loop``; the outputs of every component at every step."""
    rows = []
    for _ in range(n):
        k = loop["k"]
        t = k * H
        model, ctrl = loop["plant"], loop["ctrl"]
        loop["x"] = model.step(t, loop["x"], H, loop["tau"])
        p_out = model.outputs(loop["x"])
        p_d, v_d = loop["traj"]((k + 1) * H)
        true = sensor.measure_true(p_out[0:3], p_out[3], p_out[4], p_d, v_d)
        index = sensor.sample_index(k + 1, (k + 1) * H, 0.0, loop["sensor"].p.T_s)
        meas, _ = loop["sensor"].measure(index, k + 1, true)
        c_in = list(meas) + [p_out[5], p_out[6], p_out[7], p_out[8], p_out[9], p_out[3]]
        c_out = ctrl.evaluate(c_in)
        ctrl.advance(H)
        loop["tau"] = tuple(c_out[0:3])
        loop["k"] = k + 1
        rows.append(tuple(p_out) + tuple(meas) + tuple(c_out))
    return rows


CASES = {
    "antsmc-paper": (lambda: ctrl_mod.AntsmcController(), {}, {}),
    "antsmc-robust": (lambda: ctrl_mod.AntsmcController(ROBUST_CTRL), ROBUST_PLANT,
                      {"sigma_delta": 0.1, "sigma_alpha": 0.01, "p_dropout": 0.1,
                       "T_s": 0.05, "seed": 7}),
    "pid": (lambda: pid.PidController(BASELINE_LIMITS), ROBUST_PLANT, {}),
    "smc": (lambda: smc.SmcController(BASELINE_LIMITS), ROBUST_PLANT, {"trajectory": 2}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_restored_loop_continues_bit_for_bit(case: str) -> None:
    make_ctrl, plant_params, sensor_params = CASES[case]
    loop = make_loop(make_ctrl(), plant_params, sensor_params)
    step_loop(loop, 200)                       # t = 2 s: filters, integrals, gains moving
    tree = st.snapshot(loop)
    blob = st.to_bytes(tree)
    reference = step_loop(loop, 300)
    in_memory = st.restore(tree)
    assert step_loop(in_memory, 300) == reference
    from_json = st.restore(st.from_bytes(blob))
    assert step_loop(from_json, 300) == reference
    # the state object graph is independent of the original
    assert from_json["ctrl"] is not loop["ctrl"]
    assert st.same(st.snapshot(from_json), st.snapshot(loop))


@pytest.mark.parametrize("case", sorted(CASES))
def test_snapshot_misses_nothing(case: str) -> None:
    """Restored, every attribute of every object equals the original's (nothing forgotten)."""
    make_ctrl, plant_params, sensor_params = CASES[case]
    loop = make_loop(make_ctrl(), plant_params, sensor_params)
    step_loop(loop, 50)
    loop["ctrl"].evaluate([4.0, 0.1, -0.1, 0.5, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    copy = st.restore(st.from_bytes(st.to_bytes(st.snapshot(loop))))

    def attrs(obj: Any) -> Dict[str, Any]:
        return dict(st._attributes(obj))

    for name in ("plant", "traj", "sensor", "ctrl"):
        a, b = attrs(loop[name]), attrs(copy[name])
        assert list(a) == list(b), name
        assert st.same(st.snapshot(a), st.snapshot(b)), name
    assert type(copy["ctrl"]) is type(loop["ctrl"])


def test_floats_round_trip_exactly() -> None:
    values = [0.1, -0.0, 0.0, math.inf, -math.inf, math.nan, 5e-324, 1.7976931348623157e308,
              1 / 3, 2.0 ** 60, 123456789.123456789]
    rng = random.Random(11)
    values += [rng.uniform(-1e6, 1e6) for _ in range(1000)]
    back = st.restore(st.from_bytes(st.to_bytes(st.snapshot(values))))
    assert len(back) == len(values)
    for a, b in zip(values, back):
        assert math.copysign(1.0, a) == math.copysign(1.0, b)
        assert a == b or (math.isnan(a) and math.isnan(b))


def test_types_shared_references_and_cycles() -> None:
    shared = [1.0, 2.0]
    ns = SimpleNamespace(a=1, b="x", c=None, d=True)
    value: Dict[Any, Any] = {"a": shared, "b": shared, (1, 2): {3, 4}, 5: frozenset({6}),
                             "t": (shared, 1), "ns": ns, "ns2": ns}
    value["self"] = value
    back = st.restore(st.from_bytes(st.to_bytes(st.snapshot(value))))
    assert back["a"] is back["b"] and back["t"][0] is back["a"]
    assert back["self"] is back
    assert back["ns"] is back["ns2"] and vars(back["ns"]) == vars(ns)
    assert back[(1, 2)] == {3, 4} and back[5] == frozenset({6})
    assert type(back[(1, 2)]) is set and type(back["t"]) is tuple
    assert list(back) == list(value)
    back["a"].append(3.0)
    assert shared == [1.0, 2.0]  # independent of the original


@pytest.mark.parametrize("bad, where", [
    (random.Random(1), "state['rng']"),
    (len, "state['rng']"),
    (lambda: 0, "state['rng']"),
    (bytearray(b"x"), "state['rng']"),
    (Exception("x"), "state['rng']"),
])
def test_values_outside_the_allow_list_are_named(bad: Any, where: str) -> None:
    with pytest.raises(st.StateError, match=r"cannot be saved") as info:
        st.snapshot({"ok": 1.0, "rng": bad})
    assert str(info.value).startswith(where)


def test_nested_path_is_named() -> None:
    ctrl = ctrl_mod.AntsmcController()
    ctrl.channels[1].net.weights = [0.0, random.Random(2)]
    with pytest.raises(st.StateError, match=r"state\.channels\[1\]\.net\.weights\[1\]"):
        st.snapshot(ctrl)


@pytest.mark.parametrize("tree, message", [
    ({"o": "os:system", "a": [], "i": 0}, "not found|not a class"),
    ({"o": "..x:Y", "a": [], "i": 0}, "dotted identifier"),
    ({"o": "controller:AntsmcController.__class__", "a": [], "i": 0}, "qualified identifier"),
    ({"o": "variables:make_params", "a": [], "i": 0}, "not a class"),
    ({"r": 3}, "reference 3 to no earlier node"),
    ({"l": [1], "i": 0, "x": 1}, "unknown node"),
    ({"l": 5, "i": 0}, "must hold a list"),
    ({"l": [], "i": "a"}, "node id"),
    ({"t": [{"l": [], "i": 0}, {"l": [], "i": 0}]}, "repeated node id"),
    ({"d": [[{"l": [], "i": 1}, 2]], "i": 0}, "not hashable"),
    ({"ns": [[1, 2]], "i": 0}, "not a string"),
    ({"o": "rbf:RbfNetwork", "a": [["not an identifier", 1]], "i": 0}, "not an identifier"),
    ([1, 2], "not a node"),
    ({}, "not a node"),
])
def test_malformed_trees_are_refused(tree: Any, message: str) -> None:
    with pytest.raises(st.StateError, match=message):
        st.restore(tree)


def test_deep_nesting_and_bad_json_are_state_errors() -> None:
    tree: Any = 1.0
    for _ in range(st.MAX_DEPTH + 5):
        tree = {"t": [tree]}
    with pytest.raises(st.StateError, match="nested"):
        st.restore(tree)
    for data in (b"", b"\xff\xfe", b"{", b"[" * 100000):
        with pytest.raises(st.StateError, match="not UTF-8 JSON"):
            st.from_bytes(data)


# -- the adapters' side (fmus/slave_base.py), in-process without the FMU's binary ------------
def _adapter(cls_name: str) -> Any:
    from fmus.antsmc_controller import AntsmcController
    from fmus.auv_plant import AuvPlant
    from fmus.target_sensor import TargetSensor

    cls = {"AuvPlant": AuvPlant, "TargetSensor": TargetSensor,
           "AntsmcController": AntsmcController}[cls_name]
    slave = cls(instance_name="s", resources=None)
    slave.setup_experiment(0.0)
    slave.exit_initialization_mode()
    return slave


def _errors(slave: Any) -> List[str]:
    return [m.msg for m in slave.log_queue if int(m.status) >= 3]


@pytest.mark.parametrize("cls_name", ["AuvPlant", "TargetSensor", "AntsmcController"])
def test_adapter_state_round_trip(cls_name: str) -> None:
    a = _adapter(cls_name)
    for k in range(20):
        a.get_real(sorted(a._real_out_index))
        assert a.do_step(k * H, H)
    state = a._get_fmu_state()
    blob = type(a)._fmu_state_to_bytes(state)
    assert isinstance(blob, bytes) and blob
    outs = sorted(a._real_out_index)
    ref = []
    for k in range(20, 40):
        ref.append(tuple(a.get_real(outs)))
        a.do_step(k * H, H)
    b = _adapter(cls_name)
    b._set_fmu_state(type(b)._fmu_state_from_bytes(blob))
    got = []
    for k in range(20, 40):
        got.append(tuple(b.get_real(outs)))
        b.do_step(k * H, H)
    assert got == ref and not _errors(a) and not _errors(b)
    assert (b.time, b.steps) == (a.time, a.steps)


def test_adapter_names_what_cannot_be_saved_and_never_raises() -> None:
    from fmus.slave_base import BadState

    a = _adapter("AntsmcController")
    a.rng = random.Random(1)
    state = a._get_fmu_state()
    assert isinstance(state, BadState)
    assert any("fmi2GetFMUstate failed: state['rng']: a random.Random cannot be saved" in m
               for m in _errors(a))
    assert type(a)._fmu_state_to_bytes(state) == b""
    assert type(a)._fmu_state_to_bytes(object()) == b""
    del a.rng
    good = a._get_fmu_state()
    before = st.snapshot(a._state_attributes())
    a.log_queue.clear()
    for bad, text in ((state, "cannot be saved"), (None, "not an FMU state of this project"),
                      (type(a)._fmu_state_from_bytes(b"\xff"), "cannot be decoded"),
                      (dict(good, fmu="AuvPlant"), "it is a state of 'AuvPlant'"),
                      (dict(good, version=2), "format version 2"),
                      (dict(good, package="antsmc_x.components"), "another build"),
                      (dict(good, attributes={"r": 9}), "reference 9 to no earlier node")):
        a._set_fmu_state(bad)
        assert any(text in m and "the state is unchanged" in m for m in _errors(a)), text
        a.log_queue.clear()
    assert st.same(st.snapshot(a._state_attributes()), before)  # nothing half-restored
    a._set_fmu_state(good)
    assert not _errors(a)


def test_further_packages_only_when_allowed() -> None:
    """The master's observers save orchestrator.auv.kpis objects: allowed only when named."""
    from orchestrator.auv.kpis import TrackingAccumulator

    acc = TrackingAccumulator()
    acc.update(0.0, (0.1, 0.2, 0.3), (1.0, 2.0, 3.0), [], 4.0)
    with pytest.raises(st.StateError, match="cannot be saved"):
        st.snapshot(acc)
    tree = st.snapshot(acc, ("orchestrator.auv.kpis",))
    assert tree["O"] == "orchestrator.auv.kpis:TrackingAccumulator"
    with pytest.raises(st.StateError, match="not in the allowed packages"):
        st.restore(tree)
    back = st.restore(st.from_bytes(st.to_bytes(tree)), ("orchestrator.auv.kpis",))
    assert back.summary() == acc.summary()
    assert st.same(st.snapshot(back, ("orchestrator.auv.kpis",)), tree)


class _Cached:
    """A component with a cache it rebuilds on demand (as the plant's closure of (1)-(2))."""

    STATE_DERIVED = frozenset({"_cache"})

    def __init__(self) -> None:
        self.value = 1.5
        self._cache = (b"key", lambda: None)  # a closure: not plain data


def test_derived_caches_are_saved_as_none() -> None:
    """An attribute named in STATE_DERIVED is saved as None (the rest as always)."""
    obj = _Cached()
    tree = st.snapshot(obj, allowed=(__name__,))
    copy = st.restore(st.from_bytes(st.to_bytes(tree)), allowed=(__name__,))
    assert type(copy) is _Cached and copy.value == 1.5 and copy._cache is None
    assert obj._cache is not None  # the original keeps its cache
    with pytest.raises(st.StateError, match=r"state\['cache'\]: a builtins.function"):
        st.snapshot({"cache": obj._cache[1]}, allowed=(__name__,))  # undeclared: refused


def test_a_state_is_data_never_code() -> None:
    """A payload that adds an attribute (shadowing a method: ``do_step``, or the model's
    ``evaluate``), removes one, or changes a value's kind is refused whole, naming where, and
    the instance steps on unchanged (issue #18, S1/S2: such payloads, with their checksums
    recomputed, were accepted and the next call crashed the host)."""
    a = _adapter("AntsmcController")
    for k in range(5):
        a.get_real(sorted(a._real_out_index))
        assert a.do_step(k * H, H)
    good = a._get_fmu_state()
    before = st.snapshot(a._state_attributes())

    def tampered(change: Any) -> dict:
        attrs = st.restore(good["attributes"])
        change(attrs)
        return dict(good, attributes=st.snapshot(attrs))

    def add_do_step(x: dict) -> None:
        x["do_step"] = 1

    def shadow_evaluate(x: dict) -> None:
        x["_model"].evaluate = 1

    def drop_time(x: dict) -> None:
        del x["time"]

    def text_time(x: dict) -> None:
        x["time"] = "soon"

    def swap_class(x: dict) -> None:
        x["_model"].p = [1.0]

    def nan_count(x: dict) -> None:
        x["steps"] = float("nan")

    def resize(x: dict) -> None:
        x["_inputs"].append(0.0)

    N_IN = len(ctrl_mod.INPUTS)  # noqa: N806 (the controller's inputs)

    def none_time(x: dict) -> None:
        x["time"] = None

    def bool_count(x: dict) -> None:
        x["steps"] = True

    def bad_parameter(x: dict) -> None:
        x["_values"]["mode"] = 7

    def retyped_parameter(x: dict) -> None:
        x["_values"]["k_alpha"] = "fast"

    for change, text in ((add_do_step, "unknown attributes ['do_step']"),
                         (shadow_evaluate, "state['_model'] has unknown attributes ['evaluate']"),
                         (drop_time, "missing attributes ['time']"),
                         (text_time, "state['time'] is a str, where this FMU holds a float"),
                         (swap_class, "state['_model'].p is a list, where this FMU holds a"),
                         (nan_count, "state['steps'] is a float, where this FMU holds an int"),
                         (resize, f"state['_inputs'] has {N_IN + 1} items, where this FMU holds "
                                  f"{N_IN}"),
                         (none_time, "state['time'] is None, where this FMU holds a float"),
                         (bool_count, "state['steps'] is a bool, where this FMU holds an int"),
                         (bad_parameter, "its parameters are refused: "),
                         (retyped_parameter, "state['_values']['k_alpha'] is a str")):
        a.log_queue.clear()
        a._set_fmu_state(tampered(change))
        errors = _errors(a)
        assert any(text in m and "refused" in m and "the state is unchanged" in m
                   for m in errors), (text, errors)
        assert st.same(st.snapshot(a._state_attributes()), before)   # nothing half-applied
    a.log_queue.clear()
    assert a.do_step(5 * H, H) and not _errors(a)                     # and it steps on


def test_a_state_that_has_stepped_holds_its_model_and_a_clock_of_the_run() -> None:
    """Issue #31: a payload (its CRC recomputed) whose ``_model`` is None was accepted, since
    the schema declared the model optional everywhere: the FMU rebuilt it from the parameters
    at the next step, its running state lost (10 of 11 rows of the resumed run differed).
    None is a model only before the first step, with the parameters still to build (or when
    they are refused). The clock: ``steps`` from 0 to 2^53 (2^70 was accepted, and the
    sensor samples by it), times finite, ``time`` not before ``t0``."""
    from fmus.slave_base import MAX_STEPS

    a = _adapter("AntsmcController")
    for k in range(5):
        a.get_real(sorted(a._real_out_index))
        assert a.do_step(k * H, H)
    good = a._get_fmu_state()
    before = st.snapshot(a._state_attributes())

    def tampered(**changes: Any) -> dict:
        attrs = st.restore(good["attributes"])
        attrs.update(changes)
        return dict(good, attributes=st.snapshot(attrs))

    for changes, text in (({"_model": None}, "state['_model'] is None, where this FMU holds "
                                             "an AntsmcController object"),
                          ({"_model": None, "_params_dirty": True},
                           "state['_model'] is None, where this FMU holds"),
                          ({"steps": 2 ** 70}, "state['steps'] = 1180591620717411303424: a "
                                               "step counter is from 0 to 2^53"),
                          ({"steps": MAX_STEPS + 1}, "a step counter is from 0 to 2^53"),
                          ({"steps": -1}, "a step counter is from 0 to 2^53"),
                          ({"time": math.nan}, "a time is finite"),
                          ({"t0": math.inf}, "a time is finite"),
                          ({"time": -1.0}, "not a time of the run"),
                          ({"steps": 0}, "not a time of the run")):
        a.log_queue.clear()
        a._set_fmu_state(tampered(**changes))
        errors = _errors(a)
        assert any(text in m and "refused" in m and "the state is unchanged" in m
                   for m in errors), (changes, text, errors)
        assert st.same(st.snapshot(a._state_attributes()), before)
    a.log_queue.clear()
    a._set_fmu_state(tampered(steps=MAX_STEPS))  # the largest count is a count
    assert not _errors(a)
    a._set_fmu_state(good)
    assert a.do_step(5 * H, H) and not _errors(a)


def test_a_state_before_the_model_is_built_is_accepted() -> None:
    """An instance not yet initialized has no model (None, its parameters to build): its
    state restores, and the instance builds the model at initialization as a new one does."""
    from fmus.antsmc_controller import AntsmcController

    new = AntsmcController(instance_name="s", resources=None)
    new.setup_experiment(0.0)
    state = new._get_fmu_state()
    assert dict(p for p in state["attributes"]["d"])["_model"] is None
    b = _adapter("AntsmcController")
    b._set_fmu_state(state)
    assert not _errors(b) and b._model is None
    b.exit_initialization_mode()
    assert b._model is not None and b.do_step(0.0, H) and not _errors(b)
