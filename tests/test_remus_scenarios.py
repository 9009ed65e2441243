"""The REMUS 100 scenarios (issue #29, part 4): their declared facts, and one closed loop.

The controller is told the REMUS's facts by ``components/remus_facts.py`` (docs/remus-
scenarios.md); the scenarios of scenarios/remus/ are written by
``benchmarks/make_remus_scenarios.py``. The first tests check that the facts are what the
plant's declarations and the allocation's model give, and that the committed files are what
the generator writes (a fact changed in one place only fails here). The closed-loop test runs
``line.toml`` (the ideal sensor) for 60 s through the FMUs with the project's master; the full
600 s runs of every scenario are in benchmarks/results/remus.md (``python -m benchmarks.remus``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tomllib
from helpers import fmu_dir

from benchmarks import make_remus_scenarios as make
from components import allocation, remus100
from components.remus_facts import FACT_NAMES, U_CRUISE, controller_facts

SCEN = Path(__file__).resolve().parent.parent / "scenarios" / "remus"
EPS = 2.220446049250313e-16


def test_the_facts_are_the_plants_declarations():
    """M_* are diag(M_RB + M_A) of the plant; the limits the fin and propeller models at U.

    Each is computed here a second way (the plant's own M, the fin lift of (V10) at 30 deg,
    the thrust of (V11) at n_max); tolerance 8 eps relative (a few roundings apart).
    """
    f = controller_facts()
    p = remus100.make_remus_params()
    model = remus100.Remus100Model(p)
    g_r, g_s = remus100.fin_gains(p)
    U2 = U_CRUISE ** 2
    expect = {"M_u": model.M[0][0], "M_q": model.M[4][4], "M_r": model.M[5][5],
              "T_act": 1.0,
              "tau_u_max": (1.0 - p.t_prop) * remus100.propeller(p, p.n_max, U_CRUISE)[0],
              "tau_q_max": -p.x_s * g_s * U2 * p.delta_s_max,
              "tau_r_max": -p.x_r * g_r * U2 * p.delta_r_max,
              "X_u": -model.M[0][0] / p.T_surge,
              "X_uu": -0.5 * p.rho * model.S * model.CD_0}
    assert set(f) == set(FACT_NAMES)
    for name, value in expect.items():
        assert f[name] == pytest.approx(value, rel=8 * EPS, abs=0.0), name
    # the inertias are the REMUS's, far from the WL-4 defaults (90.5, 50.1, 49.2)
    assert 30.0 < f["M_u"] < 33.0 and 7.0 < f["M_q"] < 8.0 and 7.0 < f["M_r"] < 8.0


def test_a_changed_plant_parameter_changes_the_facts():
    """Doubling the fins' area doubles tau_q_max and tau_r_max (to round-off); the lag of the
    slower actuator is taken."""
    f0 = controller_facts()
    f1 = controller_facts({"A_r": 2 * 0.0133, "A_s": 2 * 0.0133, "T_n": 1.5})
    assert f1["tau_q_max"] == pytest.approx(2 * f0["tau_q_max"], rel=8 * EPS)
    assert f1["tau_r_max"] == pytest.approx(2 * f0["tau_r_max"], rel=8 * EPS)
    assert f1["T_act"] == 1.5


@pytest.mark.parametrize("path", sorted(SCEN.glob("*.toml")), ids=lambda p: p.stem)
def test_scenarios_are_the_generators_and_declare_the_facts(path):
    """The committed file is what benchmarks/make_remus_scenarios.py writes, byte for byte,
    and its controller's facts are controller_facts() exactly (repr round-trips)."""
    name = path.stem
    base, sensor_a = (name[: -len("-sensor-a")], True) if name.endswith("-sensor-a") \
        else (name, False)
    assert path.read_text(encoding="utf-8") == make.scenario(base, sensor_a)
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    ctrl = data["instances"]["controller"]["parameters"]
    for key, value in controller_facts().items():
        assert ctrl[key] == value, key
    assert data["instances"]["plant"]["fmu"] == "Remus100Plant"
    assert data["instances"]["allocation"]["fmu"] == "ControlAllocation"
    assert ("estimator" in data["instances"]) == sensor_a


def test_all_eight_scenarios_are_there():
    """Four targets, each ideal and with sensor A."""
    assert sorted(p.stem for p in SCEN.glob("*.toml")) == sorted(
        n + s for n in make.TARGETS for s in ("", "-sensor-a"))


@pytest.mark.fmu
@pytest.mark.closed_loop
def test_remus_line_closed_loop(built_fmus, tmp_path):
    """line.toml for 60 s: tracked, finite, roll bounded, the allocation's flags consistent.

    What must hold, and the tolerances:

    * the verdict is ``tracked`` (settled within the horizon, band held to the end; measured:
      settled at 14.9 s of 60 s) and the range error over the last 10 s is within the band
      (0.05 m; measured 1.1e-3 m): the vehicle has caught the target and holds the stand-off;
    * every recorded state of the plant is finite;
    * max |phi| <= 2 phi_ss (the recorded rows and summary.json's ``max_abs_phi``),
      phi_ss = K_prop_scale K_prop(n_max, 0) / (W (z_g - z_b)) (2.35 deg: the steady roll of
      the propeller's bollard torque against the restoring moment (V9), (V11)): a step into
      the lightly damped roll mode (zeta_roll = 0.3, overshoot 37 %) stays below twice its
      steady value; measured 3.02 deg against 4.70 deg;
    * the allocation's flags (A9) are bits 1-16 only; with none set, the achieved forces equal
      the controller's (relative 1e-12; measured 1.3e-15); with bit 1 / 2 / 4 set, n_c /
      delta_s_c / delta_r_c is at its limit exactly; after 30 s (settled) no flag is set
      (measured: none; before, 21 % of the time: the start from rest).
    """
    from orchestrator.auv.plots import load_results
    from orchestrator.core.scenario import load_scenario
    from orchestrator.run import run_scenario

    sc = load_scenario(SCEN / "line.toml", {"stop": 60.0})
    out = run_scenario(sc, tmp_path, fmu_dir(built_fmus), progress=False, figures=False)
    summary = out.summary
    assert summary["status"] == "completed", summary.get("error")
    assert summary["verdict"]["verdict"] == "tracked", summary["verdict"]
    cols = {k: np.asarray(v) for k, v in load_results(tmp_path).items()}
    t = cols["time"]
    for s in remus100.STATE_NAMES:
        assert np.all(np.isfinite(cols[f"plant.{s}"])), s
    delta_0 = sc.instances["controller"].parameters["delta_0"]
    last = t >= 50.0 - 1e-9
    assert np.max(np.abs(cols["target.delta_true"][last] - delta_0)) <= 0.05
    p = remus100.make_remus_params()
    W = remus100.Remus100Model(p).W
    phi_ss = p.K_prop_scale * remus100.propeller(p, p.n_max, 0.0)[1] / (W * (p.z_g - p.z_b))
    assert np.max(np.abs(cols["plant.phi"])) <= 2.0 * phi_ss
    # summary.json's roll KPI is the largest |phi| of every point (the recorded rows are every
    # 10th of them: at least as large as their maximum, and bounded the same way)
    max_phi = summary["metrics"]["max_abs_phi"]
    assert np.max(np.abs(cols["plant.phi"])) <= max_phi <= 2.0 * phi_ss
    flags = cols["allocation.saturated"].astype(int)
    assert np.all((flags >= 0) & (flags < 32))
    free = flags == 0
    for ch in "uqr":
        ach, dem = cols[f"allocation.tau_{ch}_ach"], cols[f"controller.tau_{ch}"]
        assert np.all(np.abs(ach - dem)[free] <= 1e-12 * (1.0 + np.abs(dem[free]))), ch
    ap = allocation.make_allocation_params()
    for bit, name, limit in ((1, "n_c", ap.n_max), (2, "delta_s_c", ap.delta_s_max),
                             (4, "delta_r_c", ap.delta_r_max)):
        held = (flags & bit) != 0
        assert np.all(np.abs(cols[f"allocation.{name}"][held]) == limit), name
    assert not np.any(flags[t > 30.0])
    assert math.isfinite(summary["metrics"]["min_range"])


@pytest.mark.fmu
def test_the_allocations_achieved_forces_feed_back_without_an_algebraic_loop(built_fmus,
                                                                            tmp_path):
    """Issue #29/#30: the allocation's tau_*_ach wired to the controller's tau_*_del (the
    anti-windup (R4''), delivered_feedback = 2). The controller's outputs do not depend on
    those inputs at the same instant (the modelStructure), so the master finds no algebraic
    loop through controller and allocation (before: refused), orders the controller before
    the allocation, and the run goes on; the feedback's effect on the REMUS is in
    docs/remus-scenarios.md (the waypoints' corners: 61.4 s against 62.3 s)."""
    from orchestrator.core.scenario import load_scenario
    from orchestrator.core.system import free_system, load_system

    base = (Path(__file__).resolve().parent.parent / "scenarios" / "remus" / "line.toml"
            ).read_text().split("\n")
    end = base.index("]")
    wires = [f'  "allocation.tau_{x}_ach -> controller.tau_{x}_del",' for x in "uqr"]
    text = "\n".join(base[:end] + wires + base[end:]).replace(
        "[instances.controller.parameters]\n",
        "[instances.controller.parameters]\ndelivered_feedback = 2\n", 1)
    path = tmp_path / "fed.toml"
    path.write_text(text)
    system = load_system(load_scenario(path, {"stop": 2.0}), fmu_dir(built_fmus))
    try:
        order = list(system.order)
    finally:
        free_system(system)
    assert order.index("controller") < order.index("allocation")
    from helpers import master_run

    rec = master_run(built_fmus, load_scenario(path, {"stop": 2.0}))
    assert rec.n_rows > 10


def test_a_stuck_fin_holds_its_angle_whatever_the_command():
    """Issue #30: the REMUS declares its actuator faults as the WL-4 does: stuck_delta_r
    (stuck_delta_s, stuck_n) holds the rudder's state whatever the command; the others move."""
    from components.variables import make_params

    def run(stuck):
        p = make_params(remus100.PARAMETERS, {"stuck_delta_r": stuck, "u_0": 1.5})
        m = remus100.Remus100Model(p)
        x = m.initial_state()
        for k in range(50):
            x = m.step(0.02 * k, x, 0.02, (0.3, -0.2, 1200.0))
        return dict(zip(remus100.STATE_NAMES, x))

    free, stuck = run(False), run(True)
    assert stuck["delta_r"] == 0.0 and free["delta_r"] > 0.15     # 1 s of a 1 s servo lag
    assert stuck["delta_s"] == free["delta_s"] and stuck["n"] == free["n"]


@pytest.mark.fmu
def test_a_stuck_rudder_event_on_the_remus_binds(built_fmus, tmp_path):
    """plant.stuck_delta_r = true from 10 s for 5 s on remus/line.toml: plant.delta_r keeps its
    angle at 10 s in the window, and the window's bound share (command delta_r_c against the
    rudder's delta_r) says the fault bound."""
    from orchestrator.auv.metrics import MetricsObserver
    from orchestrator.auv.roles import roles_of_system
    from orchestrator.core.master import Master
    from orchestrator.core.recorder import MemoryRecorder
    from orchestrator.core.scenario import load_scenario
    from orchestrator.core.system import free_system, load_system

    text = (Path(__file__).resolve().parent.parent / "scenarios" / "remus" / "line.toml"
            ).read_text() + ('\n[[events]]\ntime = 10.0\nvariable = "plant.stuck_delta_r"\n'
                             'action = "override"\nvalue = true\nduration = 5.0\n'
                             'name = "rudder stuck"\n')
    path = tmp_path / "stuck.toml"
    path.write_text(text)
    system = load_system(load_scenario(path, {"stop": 20.0, "record_interval": 0.01}),
                         fmu_dir(built_fmus))
    try:
        obs, rec = MetricsObserver(roles=roles_of_system(system)), MemoryRecorder()
        Master(system, [obs, rec]).run()
    finally:
        free_system(system)
    rows = np.array(rec.data).reshape(-1, len(rec.columns))
    t, dr = rows[:, 0], rows[:, rec.columns.index("plant.delta_r")]
    at10 = dr[np.argmin(np.abs(t - 10.0))]
    held = (t > 10.0 + 1e-9) & (t <= 15.0 + 1e-9)
    assert np.all(dr[held] == at10) and np.ptp(dr[t > 15.5]) > 0.0
    assert obs.recovery_summary()[0]["bound_share"] > 0.5
