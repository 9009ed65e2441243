"""The same scenario events and the same seeded current in another master (issue #19): libcosim.

``auv-cosim export`` writes a scenario's events as a libcosim scenario file beside the system
(``<name>_scenario.json``, orchestrator/interop/export.py); libcosim (through libcosimpy, its
scenario manager) runs the exported SSP with them. Against our Jacobi master over 20 s with
an input override, an input bias, a tunable parameter of the plant (the current) and one of
the target (its speed, a manoeuvre): relative 1.5e-11 over every Real output, the same
residual as without events (libcosim's integer-nanosecond time, an ulp from ours, in the
target law (49); test_thirdparty.py). Tolerance 1e-9 relative: a one-step shift of any event
gives ~1e-2, and libcosim without the scenario file differs by 13 (relative).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import fmu_dir, master_run, max_rel_diff

from components import controller
from orchestrator.core.scenario import load_scenario
from orchestrator.interop.export import export, scenario_path

pytestmark = pytest.mark.fmu
pytest.importorskip("libcosimpy.CosimExecution",
                    reason="libcosimpy has wheels for Linux x86_64, Python >= 3.10")

ROOT = Path(__file__).resolve().parent.parent
EVENTS = '''
[[events]]
time = 5.0
variable = "plant.tau_q"
action = "override"
value = 0.0
duration = 2.0
[[events]]
time = 8.0
variable = "plant.tau_eu"
action = "bias"
value = 30.0
duration = 1.0
[[events]]
time = 10.0
variable = "plant.V_c_eta"
action = "override"
value = 0.2
duration = 3.0
[[events]]
time = 14.0
variable = "target.U_d"
action = "bias"
value = 0.3
'''


def _exported(built_fmus, tmp_path, events_text: str, stop: float):
    """The paper's case with ``events_text``: our Jacobi master's run, its SSP export, the
    exported libcosim scenario file's content and the Real outputs to compare."""
    path = tmp_path / "ev.toml"
    path.write_text((ROOT / "scenarios" / "paper.toml").read_text() + events_text)
    sc = load_scenario(path, {"stop": stop, "scheme": "jacobi", "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    system = export(sc, "ssp", tmp_path / "ev.ssp", fmu_dir(built_fmus))
    events = json.loads(scenario_path(system).read_text())
    integers = {f"controller.{v.name}" for v in controller.OUTPUTS if v.type != "Real"}
    cols = [c for c in rec.columns if c != "time" and c not in integers]
    return rec, system, events, cols


def test_libcosim_runs_the_exported_events_as_our_master(built_fmus, tmp_path):
    from orchestrator.interop.libcosim_run import run_libcosim

    rec, system, events, cols = _exported(built_fmus, tmp_path, EVENTS, 20.0)
    # a parameter's reset and bias are written as the values our master sets
    assert [(e["variable"], e["action"], e.get("value")) for e in events["events"]] == [
        ("tau_q", "override", 0.0), ("tau_q", "reset", None), ("tau_eu", "bias", 30.0),
        ("tau_eu", "reset", None), ("V_c_eta", "override", 0.2), ("V_c_eta", "override", 0.0),
        ("U_d", "override", 0.8)]
    res = run_libcosim(system, 20.0, 0.01, cols, scenario=scenario_path(system))
    assert res.steps >= 2000
    assert max_rel_diff(rec, res.times, res.columns, cols) < 1e-9
    without = run_libcosim(system, 20.0, 0.01, cols)
    assert max_rel_diff(rec, without.times, without.columns, cols) > 1e-2  # it can fail


STACKED = '''
[[events]]
time = 5.0
variable = "plant.tau_q"
action = "override"
value = 0.0
duration = 3.0
[[events]]
time = 6.0
variable = "plant.tau_q"
action = "override"
value = 0.01
duration = 1.0
[[events]]
time = 9.0
variable = "plant.tau_eu"
action = "bias"
value = 30.0
duration = 2.0
[[events]]
time = 9.5
variable = "plant.tau_eu"
action = "bias"
value = -10.0
duration = 2.0
'''


def test_libcosim_runs_stacked_windows_as_our_master(built_fmus, tmp_path):
    """Issue #30: a window inside another on an input (its end gives the outer override back,
    written as that override) and two overlapping biases (the first one's end keeps the
    second): libcosim with the exported file agrees with our Jacobi master as above (1e-9)."""
    from orchestrator.interop.libcosim_run import run_libcosim

    rec, system, events, cols = _exported(built_fmus, tmp_path, STACKED, 14.0)
    assert [(e["time"], e["variable"], e["action"], e.get("value"))
            for e in events["events"]] == [
        (5.0, "tau_q", "override", 0.0), (6.0, "tau_q", "override", 0.01),
        (7.0, "tau_q", "override", 0.0), (8.0, "tau_q", "reset", None),
        (9.0, "tau_eu", "bias", 30.0), (9.5, "tau_eu", "bias", -10.0),
        (11.0, "tau_eu", "bias", -10.0), (11.5, "tau_eu", "reset", None)]
    res = run_libcosim(system, 14.0, 0.01, cols, scenario=scenario_path(system))
    assert max_rel_diff(rec, res.times, res.columns, cols) < 1e-9


HELD = '''
[[events]]
time = 5.0
variable = "target.U_d"
action = "bias"
value = 0.3
[[events]]
time = 7.0
variable = "target.U_d"
action = "hold"
duration = 4.0
[[events]]
time = 8.0
variable = "target.U_d"
action = "override"
value = 0.2
duration = 1.0
[[events]]
time = 9.5
variable = "target.U_d"
action = "reset"
'''


def test_libcosim_runs_a_held_parameter_as_our_master(built_fmus, tmp_path):
    """Issue #30: libcosim has no hold; a hold of a parameter keeps the value in force before
    it (the target's speed 0.5 + 0.3), known from the events, and is written as its
    override; the end of the inner override gives the held 0.8 back, the reset the scenario's
    0.5, the hold's end (after the reset) nothing new. libcosim with the file agrees with our
    Jacobi master as above (1e-9)."""
    from orchestrator.interop.libcosim_run import run_libcosim

    rec, system, events, cols = _exported(built_fmus, tmp_path, HELD, 14.0)
    assert [(e["time"], e["action"], e.get("value")) for e in events["events"]] == [
        (5.0, "override", 0.8), (7.0, "override", 0.8), (8.0, "override", 0.2),
        (9.0, "override", 0.8), (9.5, "override", 0.5), (11.0, "override", 0.5)]
    res = run_libcosim(system, 14.0, 0.01, cols, scenario=scenario_path(system))
    assert max_rel_diff(rec, res.times, res.columns, cols) < 1e-9


def test_libcosim_draws_the_same_gauss_markov_current(built_fmus, tmp_path):
    """The Gauss-Markov current (scenarios/current-gauss-markov.toml) in libcosim and in our
    Jacobi master: the same seeded draws, so the same current and the same run, to the same
    round-off as the paper's case (measured 8.2e-12 relative over 30 s; here 20 s); another
    seed gives another current (the comparison can fail)."""
    from orchestrator.interop.libcosim_run import run_libcosim

    sc = load_scenario("current-gauss-markov", {"stop": 20.0, "scheme": "jacobi",
                                                "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    system = export(sc, "ssp", tmp_path / "gm.ssp", fmu_dir(built_fmus))
    integers = {f"controller.{v.name}" for v in controller.OUTPUTS if v.type != "Real"}
    cols = [c for c in rec.columns if c != "time" and c not in integers]
    assert "current.V_c_xi" in cols
    res = run_libcosim(system, 20.0, 0.01, cols)
    assert max_rel_diff(rec, res.times, res.columns, cols) < 1e-9
    other = load_scenario("current-gauss-markov", {"stop": 20.0, "scheme": "jacobi",
                                                   "record_interval": 0.01},
                          {"current.seed": 2})
    rec2 = master_run(built_fmus, other)
    assert max_rel_diff(rec2, res.times, res.columns, ["current.V_c_xi"]) > 1e-6
