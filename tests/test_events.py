"""Scenario events (issue #19): timed overrides, biases and resets of parameters and inputs.

* the scenario's ``[[events]]``: each bad entry is one line at file:line before anything runs
  (unknown key or instance, not a communication point, outside the run, a value missing or
  superfluous, a bad duration); an entry's duration becomes its own reset;
* the schedule (what is active at each point) and the recovery after each event, against
  hand-derived values;
* through the FMUs: a tunable parameter changes mid-run (the FMU keeps its state), a fixed one
  is refused before the run; an input override replaces its connection's value, a bias adds
  to it, an unconnected input is set; the rows before the event are bit-identical to the run
  without it; a run saved inside an override window and resumed goes on bit for bit; events
  appear in summary.json with their recovery.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import fmu_dir, master_run

from components import state as st
from orchestrator.auv.kpis import EventRecovery
from orchestrator.cli import main
from orchestrator.core.events import EventSchedule, Modification, parse_events
from orchestrator.core.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios" / "paper.toml").read_text()


def _events(text: str, stop: float = 30.0, step: float = 0.01):
    import tomllib

    data = tomllib.loads(text)
    return parse_events(data.get("events", []), file="s.toml", text=text, start=0.0, stop=stop,
                        step=step, instances=["plant", "target", "controller"],
                        error=ScenarioError)


# -- parsing ------------------------------------------------------------------------------
def test_a_duration_becomes_its_own_reset_in_time_order():
    evs = _events('''
[[events]]
time = 10.0
variable = "plant.tau_q"
action = "override"
value = 0.0
duration = 2.0
name = "elevator stuck"

[[events]]
time = 5.0
variable = "plant.tau_u_max"
action = "override"
value = 40.0
''')
    assert [(e.time, e.action, e.name, e.automatic) for e in evs] == [
        (5.0, "override", "override plant.tau_u_max (line 10)", False),
        (10.0, "override", "elevator stuck", False),
        (12.0, "reset", "end of elevator stuck", True)]
    assert [e.k for e in evs] == [500, 1000, 1200] and (evs[1].line, evs[0].line) == (2, 10)


def test_a_duration_past_the_stop_has_no_reset():
    evs = _events('[[events]]\ntime = 20.0\nvariable = "plant.tau_q"\naction = "bias"\n'
                  'value = 1.0\nduration = 50.0\n')
    assert [e.action for e in evs] == ["bias"]


@pytest.mark.parametrize("body, line, text", [
    ('time = 10.0\nvariable = "plant.tau_q"\naction = "set"\nvalue = 0.0', 4,
     "action = 'set'; expected one of override, bias, hold, reset"),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "hold"\nvalue = 1.0', 5,
     "a hold takes no value (it keeps the value the variable has at its time)"),
    ('time = 10.005\nvariable = "plant.tau_q"\naction = "override"\nvalue = 0.0', 2,
     "time = 10.005 s is not a communication point"),
    ('time = 30.0\nvariable = "plant.tau_q"\naction = "override"\nvalue = 0.0', 2,
     "must be after the start (0.0 s) and before the stop (30.0 s)"),
    ('time = 0.0\nvariable = "plant.tau_q"\naction = "override"\nvalue = 0.0', 2,
     "must be after the start"),
    ('time = 1.0\nvariable = "ship.tau_q"\naction = "override"\nvalue = 0.0', 3,
     "unknown instance 'ship'"),
    ('time = 1.0\nvariable = "tau_q"\naction = "override"\nvalue = 0.0', 3,
     "must be \"instance.variable\""),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "override"', 1, "an override needs a value"),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "reset"\nvalue = 1.0', 5,
     "a reset takes no value"),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "override"\nvalue = nan', 5,
     "must be a finite number"),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "bias"\nvalue = true', 5,
     "a bias of a Boolean is not defined"),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "override"\nvalue = 0.0\nduration = -2',
     6, "duration = -2 s must be a positive number"),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "override"\nvalue = 0.0\n'
     'duration = 0.005', 6, "its end (time + duration = 1.005 s)"),
    ('time = 1.0\nvariable = "plant.tau_q"\naction = "override"\nvalue = 0.0\nwhen = 2', 6,
     "unknown key 'when'"),
])
def test_a_bad_event_is_one_line_at_its_line(body, line, text):
    src = "[[events]]\n" + body + "\n"
    with pytest.raises(ScenarioError) as exc:
        _events(src)
    assert str(exc.value).startswith(f"s.toml:{line}: event 1") and text in str(exc.value), \
        str(exc.value)


def test_the_schedule_says_what_is_active_at_each_point():
    evs = _events('''
[[events]]
time = 1.0
variable = "plant.tau_q"
action = "override"
value = 0.0
duration = 1.0
[[events]]
time = 1.5
variable = "plant.tau_eu"
action = "bias"
value = 20.0
[[events]]
time = 3.0
variable = "plant.tau_eu"
action = "override"
value = 5.0
''')
    sch = EventSchedule(evs)
    assert sch.points == [100, 150, 200, 300]
    assert sch.active_before(100) == {}
    assert sch.active_before(151) == {"plant.tau_q": Modification("override", 0.0),
                                      "plant.tau_eu": Modification("bias", 20.0)}
    assert sch.active_before(250)["plant.tau_q"] == Modification(None)
    assert sch.values("plant.tau_eu", 1.0) == [(150, 21.0), (300, 5.0)]
    assert sch.next_point(101) == 150 and sch.next_point(301) is None


def _override(time, value, duration=None, name=None, variable="plant.tau_q"):
    text = (f'[[events]]\ntime = {time}\nvariable = "{variable}"\naction = "override"\n'
            f"value = {value}\n")
    text += f"duration = {duration}\n" if duration is not None else ""
    return text + (f'name = "{name}"\n' if name is not None else "")


def test_overlapping_windows_stack_the_later_holds_to_its_own_end():
    """Issue #30, row 1: tau_q = 0 from 5 s for 5 s, then 3 from 7 s for 5 s. The second holds
    to 12 s: the first one's end at 10 s changes nothing (it ended the second before); both get
    their own default names (their lines)."""
    evs = _events(_override(5.0, 0.0, 5.0) + _override(7.0, 3.0, 5.0))
    sch = EventSchedule(evs)
    assert sch.values("plant.tau_q", 9.9) == [(500, 0.0), (700, 3.0), (1000, 3.0), (1200, 9.9)]
    assert [e.name for e in evs] == ["override plant.tau_q (line 1)",
                                     "override plant.tau_q (line 7)",
                                     "end of override plant.tau_q (line 1)",
                                     "end of override plant.tau_q (line 7)"]
    assert sch.active_before(1100) == {"plant.tau_q": Modification("override", 3.0)}
    # every window ends while a fault is on, but the one after the last end
    assert sch.judged() == [False, False, False, True]


def test_a_window_inside_another_gives_the_outer_value_back_at_its_end():
    """0 from 5 s for 10 s, 3 from 7 s for 3 s: 3 to 10 s, then 0 again to 15 s."""
    evs = _events(_override(5.0, 0.0, 10.0) + _override(7.0, 3.0, 3.0))
    sch = EventSchedule(evs)
    assert sch.values("plant.tau_q", 9.9) == [(500, 0.0), (700, 3.0), (1000, 0.0), (1500, 9.9)]
    assert sch.active_before(1200) == {"plant.tau_q": Modification("override", 0.0)}


def test_a_written_reset_ends_every_window_and_back_to_back_windows_hand_over():
    text = (_override(5.0, 0.0, 5.0) + _override(6.0, 3.0, 5.0)
            + '[[events]]\ntime = 7.0\nvariable = "plant.tau_q"\naction = "reset"\n'
            + _override(20.0, 1.0, 5.0) + _override(25.0, 2.0, 2.0))
    sch = EventSchedule(_events(text))
    assert sch.values("plant.tau_q", 9.9) == [
        (500, 0.0), (600, 3.0), (700, 9.9), (1000, 9.9), (1100, 9.9),
        (2000, 1.0), (2500, 2.0), (2500, 2.0), (2700, 9.9)]


def _hold(time, duration=None, name=None, variable="plant.tau_q"):
    text = f'[[events]]\ntime = {time}\nvariable = "{variable}"\naction = "hold"\n'
    text += f"duration = {duration}\n" if duration is not None else ""
    return text + (f'name = "{name}"\n' if name is not None else "")


def test_a_hold_keeps_the_value_in_force_at_its_time_and_stacks():
    """Issue #30, row 4: a hold of a parameter (or an unconnected input) keeps the value in
    force before it, known from the events: tau_q_max (9.9) overridden to 3 at 5 s, held at
    6 s for 4 s, overridden to 7 at 7 s for 1 s. By hand: 3 at 5 s, 3 (held) at 6 s, 7 at
    7 s, back to the held 3 at 8 s (the inner window's end), and 3 at 10 s (the hold's end
    leaves the override of 5 s, which has no end)."""
    evs = _events(_override(5.0, 3.0, variable="plant.tau_q_max")
                  + _hold(6.0, 4.0, variable="plant.tau_q_max")
                  + _override(7.0, 7.0, 1.0, variable="plant.tau_q_max"))
    sch = EventSchedule(evs)
    assert sch.values("plant.tau_q_max", 9.9) == [(500, 3.0), (600, 3.0), (700, 7.0),
                                                  (800, 3.0), (1000, 3.0)]
    # the hold's value is the run's to read: the schedule leaves it unresolved
    assert sch.modification(1) == Modification("hold", None, 1)
    assert sch.modification(1).held({1: 3.0}) == Modification("override", 3.0)
    with pytest.raises(ValueError, match="the hold of event 2 has no value"):
        sch.modification(1).apply(9.9)
    # a hold after a bias keeps the biased value
    sch = EventSchedule(_events('[[events]]\ntime = 2.0\nvariable = "plant.tau_q_max"\n'
                                'action = "bias"\nvalue = 0.5\n'
                                + _hold(3.0, variable="plant.tau_q_max")))
    assert sch.values("plant.tau_q_max", 2.0) == [(200, 2.5), (300, 2.5)]


def test_two_written_events_on_one_variable_at_one_instant_are_refused():
    with pytest.raises(ScenarioError) as exc:
        _events(_override(5.0, 0.0) + _override(5.0, 3.0))
    assert str(exc.value) == (
        "s.toml:6: event 2: plant.tau_q has another event at t = 5 s (event 1, s.toml:1); one "
        "variable takes one written event per instant")
    _events(_override(5.0, 0.0) + _override(5.0, 3.0, variable="plant.tau_r"))  # two variables


def test_two_events_of_one_name_are_refused():
    with pytest.raises(ScenarioError, match=r"s.toml:7: event 2: name 'stuck' is also event "
                                            r"1's \(s.toml:1\)"):
        _events(_override(5.0, 0.0, name="stuck") + _override(9.0, 3.0, name="stuck"))


def test_recovery_after_each_event_from_hand_made_errors():
    """Band (0.05, 0.01, 0.01); events at 1 s and 3 s; samples every 0.5 s.

    Window 1 [1, 3): inside at 1.0, out at 1.5 and 2.0 (peak beta 0.5), back at 2.5: the
    excursion's recovery is 2.5 - 1.5 = 1.0 s, charged to window 1 (its exit's). Window 2
    [3, end]: out at 3.0, never back: not recovered. Before 1 s nothing is counted.
    """
    rec = EventRecovery((0.05, 0.01, 0.01), [(1.0, "a"), (3.0, "b")])
    samples = [(0.0, (9.0, 0, 0)), (0.5, (0, 0, 0)), (1.0, (0.01, 0, 0)),
               (1.5, (0, 0, 0.5)), (2.0, (0.2, 0, 0.02)), (2.5, (0, 0, 0)),
               (3.0, (0, 0.3, 0)), (3.5, (0, math.nan, 0))]
    for t, e in samples:
        rec.update(t, e)
    a, b = rec.summary()
    assert a["recovered"] and a["left_band"] and a["recovery_time"] == pytest.approx(1.0)
    assert a["back_in_band"]
    assert a["peak"] == {"delta_minus_delta0": 0.2, "alpha": 0.0, "beta": 0.5}
    assert a["window_end"] == 2.5
    assert b["recovered"] is False and b["recovery_time"] is None and not b["back_in_band"]
    assert math.isnan(b["peak"]["alpha"])  # a NaN sticks


def test_a_window_that_ends_with_its_faults_end_is_reported_not_judged():
    """A fault from 1 s to 2 s: out from 1.0 to 2.0, back at 2.5. The excursion's clock starts
    at the fault's end: 0.5 s, charged to the window after it (issue #30)."""
    rec = EventRecovery((1.0, 1.0, 1.0), [(1.0, "stuck", False), (2.0, "end of stuck")],
                        faults=[(1.0, 2.0)], recover_within=0.6)
    for t, e in ((1.0, 5.0), (1.5, 5.0), (2.0, 5.0), (2.5, 0.0)):
        rec.update(t, (e, 0.0, 0.0))
    during, after = rec.summary()
    assert (during["judged"], during["back_in_band"], during["recovery_time"]) == (
        False, False, 0.0)
    assert (after["judged"], after["recovered"], after["recovery_time"]) == (True, True, 0.5)


def test_a_fault_longer_than_recover_within_can_be_recovered_from():
    """Issue #30, row 3: a 40 s fault with recover_within = 10 s; out from 300.5 s to 345 s:
    45 s out of the band, 5 s of it after the fault: the excursion's recovery is 5 s, in the
    verdict's accumulator and in the event's window alike; 11 s after the fault is too long
    for both."""
    from orchestrator.auv.kpis import ErrorStats

    for back, ok in ((345.0, True), (351.0, False)):
        stats = ErrorStats((1.0, 1.0, 1.0), faults=[(300.0, 340.0)])
        rec = EventRecovery((1.0, 1.0, 1.0), [(300.0, "stuck", False), (340.0, "end")],
                            faults=[(300.0, 340.0)], recover_within=10.0)
        for k in range(4000):
            t = 0.1 * k
            e = 5.0 if 300.5 <= t < back else 0.0
            stats.update(t, e, 0.0, 0.0)
            rec.update(t, (e, 0.0, 0.0))
        assert stats.longest_recovery == pytest.approx(back - 340.0)
        assert stats.time_out_closed == pytest.approx(back - 300.5)
        _, after = rec.summary()
        assert after["recovery_time"] == pytest.approx(back - 340.0)
        assert after["recovered"] is ok


@pytest.mark.parametrize("seed", range(40))
def test_the_events_and_the_verdicts_recovery_agree(seed):
    """Random in/out sequences, events at random points, some with a duration (faults),
    recover_within 3 s: the verdict's rule (every excursion after the first settling back
    within recover_within, by ErrorStats.longest_recovery, and none open at the end) fails
    exactly when a judged event window is not recovered, for runs whose excursions all begin
    after the first event (issue #30: "the verdict and events_not_recovered agree")."""
    import random

    from orchestrator.auv.kpis import ErrorStats
    from orchestrator.core.events import EventSchedule

    rnd = random.Random(seed)
    step, n = 0.1, 400
    text = ""
    used = set()
    for j in range(rnd.randint(1, 4)):
        k = rnd.randint(50, 350)
        if k in used:
            continue
        used.add(k)
        text += f'[[events]]\ntime = {k * step:.1f}\nvariable = "plant.v{j}"\naction = "bias"\n'
        text += "value = 1.0\n" + (f"duration = {rnd.randint(1, 80) * step:.1f}\n"
                                   if rnd.random() < 0.6 else "")
    import tomllib

    evs = parse_events(tomllib.loads(text)["events"], file="s.toml", text=text, start=0.0,
                       stop=n * step, step=step, instances=["plant"], error=ScenarioError)
    sch = EventSchedule(evs)
    faults = sch.fault_windows()
    stats = ErrorStats((1.0, 1.0, 1.0), faults=faults)
    rec = EventRecovery((1.0, 1.0, 1.0), [(e.time, e.name, j) for e, j in
                                          zip(evs, sch.judged())], faults, 3.0)
    first = evs[0].time
    out = False
    for k in range(n):
        t = k * step
        if t > first + 1e-9 and rnd.random() < 0.08:
            out = not out
        e = 5.0 if out else 0.0
        stats.update(t, e, 0.0, 0.0)
        rec.update(t, (e, 0.0, 0.0))
    verdict_fails = (stats.open_excursion_duration() is not None
                     or (stats.longest_recovery or 0.0) > 3.0)
    events_fail = any(w["judged"] and w["recovered"] is False for w in rec.summary())
    assert verdict_fails == events_fail, (text, rec.summary(), stats.longest_recovery)


def test_recovery_of_a_window_that_never_left_the_band_is_zero():
    rec = EventRecovery((1.0, 1.0, 1.0), [(0.0, "calm")])
    for t in (0.0, 0.1, 0.2):
        rec.update(t, (0.1, 0.1, 0.1))
    (r,) = rec.summary()
    assert r["recovered"] and not r["left_band"] and r["recovery_time"] == 0.0


# -- carrying the state over a changed parameter -------------------------------------------
class _Model:
    STATE_FIXED = frozenset({"gain"})
    STATE_DERIVED = frozenset({"_cache"})

    def __init__(self, gain: float) -> None:
        self.p = SimpleNamespace(gain=gain)
        self.gain = 2.0 * gain
        self.x = [0.0, 0.0]
        self.count = 0
        self._cache = None


def test_carry_takes_what_is_made_of_the_parameters_from_the_new_and_the_state_from_the_old():
    old = _Model(1.0)
    old.x, old.count, old._cache = [3.0, 4.0], 7, ("stale",)
    new = st.carry(old, _Model(5.0))
    assert (new.p.gain, new.gain, new._cache) == (5.0, 10.0, None)
    assert (new.x, new.count) == ([3.0, 4.0], 7)


def test_a_retuned_plant_keeps_its_state_and_refuses_a_bad_value():
    from fmus.auv_plant import AuvPlant

    a = AuvPlant(instance_name="p", resources=None)
    a.setup_experiment(0.0)
    a.exit_initialization_mode()
    a._inputs[0:3] = [80.0, 5.0, 3.0]
    a._dirty = True
    for k in range(100):
        assert a.do_step(k * 0.01, 0.01)
    x = list(a.x)
    a._set("tau_u_max", 50.0)
    assert list(a.x) == x and a._model.limits[0] == 50.0 and a._model.limited
    a._set("tau_u_max", -1.0)
    assert a._values["tau_u_max"] == 50.0
    assert "tau_u_max = -1.0 at t = 1.0 s is refused" in a.log_queue[-1].msg
    a._set("T_act", 0.3)  # fixed
    assert "is fixed after initialization" in a.log_queue[-1].msg
    assert not a._conformity_problem(st.restore(st.snapshot(a._state_attributes())))


# -- through the FMUs ---------------------------------------------------------------------
EVENTS = '''
[[events]]
time = 10.0
variable = "plant.tau_q"
action = "override"
value = 0.0
duration = 2.0
name = "elevator stuck"

[[events]]
time = 14.0
variable = "plant.tau_eu"
action = "bias"
value = 30.0
duration = 1.0
name = "a push"

[[events]]
time = 16.0
variable = "plant.V_c_eta"
action = "override"
value = 0.2
name = "current step"
'''


def _scenario(tmp_path: Path, extra: str, name: str = "ev.toml"):
    path = tmp_path / name
    path.write_text(PAPER + extra)
    return load_scenario(path, {"stop": 20.0})


@pytest.mark.fmu
@pytest.mark.parametrize("scheme", ["gs", "jacobi"])
def test_events_change_the_run_from_their_time_on(built_fmus, tmp_path, scheme):
    base = master_run(built_fmus, load_scenario("paper", {"stop": 20.0, "scheme": scheme}))
    sc = _scenario(tmp_path, EVENTS)
    sc.scheme = scheme
    ev = master_run(built_fmus, sc)
    a = np.array(base.data).reshape(-1, len(base.columns))
    b = np.array(ev.data).reshape(-1, len(ev.columns))
    t = a[:, 0]
    q = base.columns.index("plant.q")
    before = t <= 10.0 + 1e-9  # the event acts on the step from 10 s: the row at 10 s is old
    assert np.array_equal(a[before], b[before])
    assert np.abs(a[~before] - b[~before]).max() > 1e-3
    # during the override the plant has no pitch moment: q follows the unforced dynamics, so
    # it differs from the controlled run at once
    window = (t > 10.0 + 1e-9) & (t < 12.0)
    assert np.abs(a[window, q] - b[window, q]).max() > 1e-4


@pytest.mark.fmu
def test_overlapping_windows_reach_the_plant_as_stacked(built_fmus, tmp_path):
    """Issue #30's row through the FMUs: the plant's applied pitch moment (no lag, no limit in
    the paper's case: tau_q_act is the input) is 0 in [5, 6), 0.01 in [6, 8) (not the
    source's at 7 s, the first window's end), then the controller's again; exactly. (Short
    windows: the paper's law without limits winds up its other channels while the pitch is
    held, and the WL-4 overflows after about 6 s.)"""
    sc = _scenario(tmp_path, "\n" + _override(5.0, 0.0, 2.0) + _override(6.0, 0.01, 2.0))
    sc.stop = 9.0
    rec = master_run(built_fmus, sc)
    rows = np.array(rec.data).reshape(-1, len(rec.columns))
    t, act = rows[:, 0], rows[:, rec.columns.index("plant.tau_q_act")]
    # the row at t_k holds the outputs before the step from t_k: the override of the step
    # from t_k shows at t_(k+1)
    assert np.all(act[(t > 5.0 + 1e-9) & (t <= 6.0 + 1e-9)] == 0.0)
    assert np.all(act[(t > 6.0 + 1e-9) & (t <= 8.0 + 1e-9)] == 0.01)
    late = t > 8.0 + 1e-9
    assert not np.any(act[late] == 0.01) and np.ptp(act[late]) > 1.0  # the controller's


@pytest.mark.fmu
def test_a_run_resumed_inside_an_override_goes_on_bit_for_bit(built_fmus, tmp_path, capsys):
    path = tmp_path / "ev.toml"
    path.write_text(PAPER + EVENTS)
    fmu_dir = str(built_fmus["AuvPlant"].parent)
    common = ["--stop", "20", "--fmu-dir", fmu_dir, "--no-build", "-q", "--no-figures"]
    assert main(["run", str(path), *common, "--out", str(tmp_path / "a"),
                 "--save-state", "11", str(tmp_path / "s.json")]) in (0, 3)
    assert main(["run", str(path), *common, "--out", str(tmp_path / "b"),
                 "--from-state", str(tmp_path / "s.json")]) in (0, 3)
    capsys.readouterr()
    from orchestrator.auv.plots import load_results

    a, b = load_results(tmp_path / "a"), load_results(tmp_path / "b")
    n = len(b["time"])
    for col in ("plant.xi", "plant.q", "controller.tau_q", "target.beta_true"):
        assert np.array_equal(a[col][-n:], b[col]), col
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    applied = [(e["name"], e["time"]) for e in summary["events"]["applied"]]
    assert applied == [("elevator stuck", 10.0), ("end of elevator stuck", 12.0),
                       ("a push", 14.0), ("end of a push", 15.0), ("current step", 16.0)]


@pytest.mark.fmu
def test_events_are_in_the_summary_with_their_recovery(built_fmus, tmp_path, capsys):
    path = tmp_path / "ev.toml"
    path.write_text(PAPER + EVENTS)
    rc = main(["run", str(path), "--stop", "20", "--fmu-dir", str(built_fmus["AuvPlant"].parent),
               "--no-build", "-q", "--no-figures", "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert rc in (0, 3)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    rec = summary["events"]["recovery"]
    assert [r["name"] for r in rec] == ["elevator stuck", "end of elevator stuck", "a push",
                                        "end of a push", "current step"]
    assert all(set(r["peak"]) == {"delta_minus_delta0", "alpha", "beta"} for r in rec)
    assert summary["scenario"]["events"][0]["variable"] == "plant.tau_q"
    assert "elevator stuck" in out and "back in band" in out


@pytest.mark.fmu
@pytest.mark.parametrize("event, text", [
    ('variable = "plant.T_act"\naction = "override"\nvalue = 0.3',
     "plant.T_act is a fixed parameter; only a tunable one may change during a run"),
    ('variable = "plant.xi"\naction = "override"\nvalue = 1.0',
     "plant.xi is an output; an event changes a parameter or an input"),
    ('variable = "plant.nothing"\naction = "override"\nvalue = 1.0',
     "instance 'plant' (AuvPlant.fmu) has no variable 'nothing'"),
    ('variable = "target.p_dropout"\naction = "override"\nvalue = 1.5',
     "target.p_dropout would be 1.5 at t = 5 s: outside the range the FMU declares"),
    ('variable = "plant.tau_u_max"\naction = "bias"\nvalue = -10.0',
     "plant.tau_u_max would be -10.0 at t = 5 s"),
    ('variable = "plant.tau_q"\naction = "override"\nvalue = true',
     "value = True for plant.tau_q, a Real"),
])
def test_an_event_the_fmus_cannot_take_is_refused_before_the_run(built_fmus, tmp_path,
                                                                 capsys, event, text):
    path = tmp_path / "bad.toml"
    path.write_text(PAPER + f"\n[[events]]\ntime = 5.0\n{event}\n")
    out = tmp_path / "out"
    rc = main(["run", str(path), "--stop", "20", "--fmu-dir",
               str(built_fmus["AuvPlant"].parent), "--no-build", "-q", "--out", str(out)])
    err = capsys.readouterr().err
    line = PAPER.count("\n") + 2
    assert rc == 2 and err.count("\n") == 1, err
    assert f"bad.toml:{line}: event 1" in err and text in err, err
    assert not out.exists()


@pytest.mark.fmu
def test_tunable_parameters_are_declared_in_the_model_description(built_fmus):
    from fmpy import read_model_description

    md = read_model_description(str(built_fmus["AuvPlant"]))
    var = {v.name: v.variability for v in md.modelVariables}
    assert var["tau_u_max"] == var["V_c_xi"] == "tunable"
    assert var["T_act"] == var["m"] == "fixed"
    md = read_model_description(str(built_fmus["TargetSensor"]))
    assert {v.name: v.variability for v in md.modelVariables}["p_dropout"] == "tunable"


# -- fault campaigns: events as study factors ----------------------------------------------
def test_events_are_study_factors(tmp_path):
    from orchestrator.study.cases import expand
    from orchestrator.study.spec import StudyError, load_study

    fault = ROOT / "scenarios" / "suite" / "fault-fin-stuck.toml"
    study = tmp_path / "campaign.toml"
    study.write_text(f'name = "campaign"\nscenarios = ["{fault}"]\n[grid]\n'
                     '"events.1.time" = [100.0, 200.0]\n"events.1.duration" = [5.0, 10.0]\n')
    cases = expand(load_study(study))
    got = sorted((c.scenario.events[0].time, c.scenario.events[1].time) for c in cases)
    assert got == [(100.0, 105.0), (100.0, 110.0), (200.0, 205.0), (200.0, 210.0)]
    study.write_text(f'name = "campaign"\nscenarios = ["{fault}"]\n[grid]\n'
                     '"events.3.time" = [100.0]\n')
    with pytest.raises(StudyError, match=r"has 1 \[\[events\]\] entry, no event 3"):
        expand(load_study(study))
    study.write_text(f'name = "campaign"\nscenarios = ["{fault}"]\n[grid]\n'
                     '"events.1.when" = [100.0]\n')
    with pytest.raises(StudyError, match=r"expected events.<n>.<key>"):
        load_study(study)
    study.write_text(f'name = "campaign"\nscenarios = ["{fault}"]\n[grid]\n'
                     '"events.1.time" = [100.005]\n')
    with pytest.raises((StudyError, ScenarioError), match="not a communication point"):
        expand(load_study(study))


@pytest.mark.fmu
@pytest.mark.closed_loop
def test_an_elevator_stuck_longer_than_recover_within_is_recovered_and_counted_alike(
        built_fmus, tmp_path, capsys):
    """Issue #30, row 3: fault-fin-stuck with the elevator stuck for 40 s (recover_within =
    60 s). Before: `not settled` with events_not_recovered = 0 (the fault's 40 s counted in
    its 66 s excursion). Now the recovery counts from the release: `recovered`, and the event
    window after the release agrees (recovered, the same longest recovery)."""
    text = (ROOT / "scenarios" / "suite" / "fault-fin-stuck.toml").read_text()
    assert "duration = 20.0" in text
    path = tmp_path / "fin40.toml"
    path.write_text(text.replace("duration = 20.0", "duration = 40.0"))
    rc = main(["run", str(path), "--fmu-dir", str(built_fmus["AuvPlant"].parent), "--no-build",
               "-q", "--no-figures", "--out", str(tmp_path / "out")])
    capsys.readouterr()
    assert rc == 3   # completed, not `tracked` (EXIT_NOT_TRACKED)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    m, v = summary["metrics"], summary["verdict"]
    during, after = summary["events"]["recovery"]
    assert v["verdict"] == "recovered" and m["events"]["not_recovered"] == 0
    assert (during["judged"], after["judged"], after["recovered"]) == (False, True, True)
    assert m["longest_recovery"] == after["recovery_time"] < 60.0
    assert m["time_out_of_band"] > 60.0   # the fault's 40 s still count as time out of band


@pytest.mark.fmu
def test_a_lowered_thrust_limit_bounds_the_delivered_thrust_at_once(built_fmus, tmp_path):
    """Issue #30, row 6, through the FMUs: robust.toml (100 N, T_act = 0.1 s), the thrust limit
    lowered to 5 N at 2 s. From the first row after the event on, |plant.tau_u_act| <= 5 N
    exactly (before: up to 9.13 N above it for a few tenths of a second, the lag decaying from
    the old value); the rows before the event are those of the run without it."""
    text = (ROOT / "scenarios" / "robust.toml").read_text() + "\n" + _override(
        2.0, 5.0, variable="plant.tau_u_max", name="thrust limit 5 N")
    path = tmp_path / "thrust.toml"
    path.write_text(text)
    rec = master_run(built_fmus, load_scenario(path, {"stop": 4.0, "record_interval": 0.01}))
    rows = np.array(rec.data).reshape(-1, len(rec.columns))
    t, act = rows[:, 0], rows[:, rec.columns.index("plant.tau_u_act")]
    assert np.abs(act[t < 2.0 - 1e-9]).max() > 20.0   # the thrust before: far above 5 N
    assert np.abs(act[t > 2.0 + 1e-9]).max() <= 5.0


def test_binding_tests_hand_made():
    """A limit binds while |command| > the limit in force (0: no limit); an input's override
    while it differs from the source's value, a bias while it is not zero, a hold once the
    source has left the value it keeps."""
    from orchestrator.auv.metrics import _input_test, _limit_test

    vals = {"c.tau_u": 12.0}
    value, held = vals.__getitem__, {3: 12.0}
    assert _limit_test("c.tau_u", 11.8)(value, held)
    assert not _limit_test("c.tau_u", 12.0)(value, held)
    assert not _limit_test("c.tau_u", 0.0)(value, held)
    assert _input_test("c.tau_u", Modification("override", 0.0))(value, held)
    assert not _input_test("c.tau_u", Modification("override", 12.0))(value, held)
    assert not _input_test("c.tau_u", Modification("bias", 0.0))(value, held)
    assert not _input_test("c.tau_u", Modification("hold", None, 3))(value, held)
    vals["c.tau_u"] = 12.5
    assert _input_test("c.tau_u", Modification("hold", None, 3))(value, held)
    rec = EventRecovery((1.0, 1.0, 1.0), [(1.0, "a"), (2.0, "b")])
    for t, b in ((0.5, True), (1.0, True), (1.5, False), (2.0, None), (2.5, None)):
        rec.update(t, (0.0, 0.0, 0.0))
        rec.note_binding(b)
    a, w = rec.summary()
    assert (a["bound_share"], w["bound_share"]) == (0.5, None)


@pytest.mark.fmu
def test_a_fault_that_never_binds_says_so(built_fmus, tmp_path, capsys):
    """Issue #30, row 5: robust.toml with the thrust limit lowered to 5 N at 2 s (the demand
    is far above it: it binds) and the rudder's limit set to 60 N m at 3 s (the controller
    holds its yaw moment within its own 50 N m: it never binds). The summary gives each
    window's bound share, counts the one that never bound, and the verdict's reason names
    it; before, nothing said so."""
    text = (ROOT / "scenarios" / "robust.toml").read_text() + "\n" + _override(
        2.0, 5.0, variable="plant.tau_u_max", name="thrust 5 N") + _override(
        3.0, 60.0, variable="plant.tau_r_max", name="rudder 60 N m")
    path = tmp_path / "limits.toml"
    path.write_text(text)
    main(["run", str(path), "--stop", "4", "--fmu-dir", str(built_fmus["AuvPlant"].parent),
          "--no-build", "-q", "--no-figures", "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    rec = {r["name"]: r for r in summary["events"]["recovery"]}
    assert rec["thrust 5 N"]["bound_share"] > 0.9
    assert rec["rudder 60 N m"]["bound_share"] == 0.0
    assert summary["metrics"]["events"]["never_bound"] == 1
    assert summary["verdict"]["events_never_bound"] == ["rudder 60 N m"]
    assert "event 'rudder 60 N m' at 3 s never bound" in summary["verdict"]["reason"]
    assert "0.0%" in out


@pytest.mark.fmu
def test_a_stuck_rudder_holds_what_it_delivers_whatever_the_command(built_fmus, tmp_path):
    """Issue #30, row 4: "rudder stuck for 2 s at its position" in one run: the plant's
    stuck_r set true at 2 s for 2 s (robust.toml: T_act = 0.1 s, the lag's state is what the
    rudder delivers). plant.tau_r_act keeps its value at 2 s exactly while the command moves
    on, then follows the command again; the window's bound share says the fault bound."""
    text = (ROOT / "scenarios" / "robust.toml").read_text() + "\n" + (
        '[[events]]\ntime = 2.0\nvariable = "plant.stuck_r"\naction = "override"\n'
        'value = true\nduration = 2.0\nname = "rudder stuck"\n')
    path = tmp_path / "stuck.toml"
    path.write_text(text)
    sc = load_scenario(path, {"stop": 5.0, "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    rows = np.array(rec.data).reshape(-1, len(rec.columns))
    t = rows[:, 0]
    act = rows[:, rec.columns.index("plant.tau_r_act")]
    cmd = rows[:, rec.columns.index("controller.tau_r")]
    at2 = act[np.argmin(np.abs(t - 2.0))]
    held = (t > 2.0 + 1e-9) & (t <= 4.0 + 1e-9)
    assert np.all(act[held] == at2)
    assert np.ptp(cmd[held]) > 0.1                 # the command moved; the rudder did not
    assert np.ptp(act[t > 4.1]) > 0.0              # released: it lags the command again
    from orchestrator.auv.metrics import MetricsObserver
    from orchestrator.auv.roles import roles_of_system
    from orchestrator.core.master import Master
    from orchestrator.core.system import free_system, load_system

    system = load_system(sc, fmu_dir(built_fmus))
    try:
        obs = MetricsObserver(roles=roles_of_system(system))
        Master(system, [obs]).run()
    finally:
        free_system(system)
    share = obs.recovery_summary()[0]["bound_share"]
    assert share is not None and share > 0.9


HOLD = ('[[events]]\ntime = 2.0\nvariable = "plant.tau_r"\naction = "hold"\nduration = 2.0\n'
        'name = "rudder held"\n')


def _robust(tmp_path: Path, extra: str, name: str):
    path = tmp_path / name
    path.write_text((ROOT / "scenarios" / "robust.toml").read_text() + "\n" + extra)
    return path


@pytest.mark.fmu
@pytest.mark.parametrize("scheme", ["gs", "jacobi"])
def test_a_hold_is_the_override_of_the_value_at_its_time_in_one_run(built_fmus, tmp_path,
                                                                     scheme):
    """Issue #30, row 4: "hold the rudder's moment for 2 s at its value" took two runs (read
    the value, then override). A hold of plant.tau_r (connected to controller.tau_r) at 2 s
    for 2 s gives, bit for bit in every column, the run with an override of the controller's
    tau_r at 2 s (its source's output at t_k, read from the plain run's row at 2 s) in both
    schemes; the input is constant in the window while the command moves; the window's
    bound share says it bound."""
    over = {"stop": 5.0, "record_interval": 0.01, "scheme": scheme}
    plain = master_run(built_fmus, load_scenario(_robust(tmp_path, "", "plain.toml"), over))
    rows = np.array(plain.data).reshape(-1, len(plain.columns))
    cmd = float(rows[np.argmin(np.abs(rows[:, 0] - 2.0)), plain.columns.index("controller.tau_r")])
    held = master_run(built_fmus, load_scenario(_robust(tmp_path, HOLD, "hold.toml"), over))
    # repr: the exact double in TOML
    override = HOLD.replace('action = "hold"', f'action = "override"\nvalue = {cmd!r}')
    twice = master_run(built_fmus, load_scenario(_robust(tmp_path, override, "two.toml"),
                                                 over))
    a = np.array(held.data).reshape(-1, len(held.columns))
    b = np.array(twice.data).reshape(-1, len(twice.columns))
    assert a.shape == b.shape and np.array_equal(a, b)
    t = a[:, 0]
    window = (t > 2.0 + 1e-9) & (t <= 4.0 + 1e-9)
    assert np.ptp(a[window, held.columns.index("controller.tau_r")]) > 0.1
    assert not np.array_equal(a, rows)  # the hold changed the run
    from orchestrator.auv.metrics import MetricsObserver
    from orchestrator.auv.roles import roles_of_system
    from orchestrator.core.master import Master
    from orchestrator.core.system import free_system, load_system

    system = load_system(load_scenario(tmp_path / "hold.toml", over), fmu_dir(built_fmus))
    try:
        obs = MetricsObserver(roles=roles_of_system(system))
        master = Master(system, [obs])
        master.run()
    finally:
        free_system(system)
    assert master.held == {0: cmd}
    share = obs.recovery_summary()[0]["bound_share"]
    assert share is not None and share > 0.9


@pytest.mark.fmu
def test_a_run_resumed_inside_a_hold_holds_the_same_value(built_fmus, tmp_path, capsys):
    """The value a hold read is in the state file: a run saved at 3 s (inside the hold of
    2-4 s) and resumed goes on bit for bit; a state file whose held values were taken out or
    are not numbers is refused by name, before anything runs."""
    path = _robust(tmp_path, HOLD, "hold.toml")
    common = ["--stop", "5", "--fmu-dir", str(fmu_dir(built_fmus)), "--no-build", "-q",
              "--no-figures"]
    assert main(["run", str(path), *common, "--out", str(tmp_path / "a"),
                 "--save-state", "3", str(tmp_path / "s.json")]) in (0, 3)
    assert main(["run", str(path), *common, "--out", str(tmp_path / "b"),
                 "--from-state", str(tmp_path / "s.json")]) in (0, 3)
    from orchestrator.auv.plots import load_results

    a, b = load_results(tmp_path / "a"), load_results(tmp_path / "b")
    n = len(b["time"])
    for col in ("plant.tau_r_act", "plant.psi", "controller.tau_r", "target.beta_true"):
        assert np.array_equal(a[col][-n:], b[col]), col
    data = json.loads((tmp_path / "s.json").read_text())
    assert list(data["held"]) == ["0"]
    from orchestrator.core.state import write_state

    for i, (held, text) in enumerate((
            (None, "its held values (entries none)"),
                       ({}, "its held values (entries [])"),
                       ({"0": "x"}, "the value held by event 1 ('rudder held', plant.tau_r) "
                                    "is 'x', not a finite number"))):
        bad = {k: v for k, v in data.items() if k not in ("sha256", "format", "version")}
        if held is None:
            del bad["held"]
        else:
            bad["held"] = held
        write_state(tmp_path / "bad.json", bad)
        capsys.readouterr()
        assert main(["run", str(path), *common, "--out", str(tmp_path / f"c{i}"),
                     "--from-state", str(tmp_path / "bad.json")]) == 2
        assert text in capsys.readouterr().err


@pytest.mark.fmu
def test_the_export_refuses_a_hold_of_a_connected_input_before_writing(built_fmus, tmp_path):
    """libcosim has no hold, and a connected input's held value is known only during the run:
    the export says so at the event's line and writes nothing."""
    from orchestrator.interop.export import ExportError, export

    path = tmp_path / "hold.toml"
    path.write_text(PAPER + "\n" + HOLD)
    sc = load_scenario(path, {"scheme": "jacobi"})
    line = PAPER.count("\n") + 2  # the [[events]] header after the blank line
    with pytest.raises(ExportError, match=rf"hold.toml:{line}: event 1 \(rudder held\): "
                       "libcosim's scenario files have no hold"):
        export(sc, "ssp", tmp_path / "out" / "x.ssp", fmu_dir(built_fmus))
    assert not (tmp_path / "out").exists()
