"""Write the REMUS 100 scenarios, ``scenarios/remus/*.toml`` (issue #29, part 4).

Four targets, each with the ideal sensor (``NAME.toml``) and with sensor A + the target
estimator (``NAME-sensor-a.toml``), the ANTSMC robust mode, the ``Remus100Plant`` behind the
``ControlAllocation``, a 0.3 m/s current, 600 s:

* ``paper``: the paper's law (49) with every length and speed times s = sqrt(3), so that the
  target's top speed 0.5 sqrt(3) m/s of (49) becomes 1.5 m/s (the time scale, omega_d, kept);
* ``line``: a straight horizontal line at 1.5 m/s;
* ``helix``: radius 25 m at 0.056 rad/s, climbing 0.05 m/s (1.40 m/s);
* ``waypoints``: the vehicles' square of waypoints with its legs doubled (100 m), at 1.5 m/s,
  looped (corners of 90 deg and a climbing leg).

The stand-off delta_0 is the WL-4 cases' 4 m times the same s (the same time headway,
4 m / 0.866 m/s, at the REMUS's 1.5 m/s). The current flows south, (-0.3, 0, 0) m/s, against
the paper's and the line's motion (a following current would leave the vehicle at 0.57 m/s
through the water on (49), where the fins have a seventh of their authority at cruise).

Every fact the controller is told of the vehicle comes from
:func:`components.remus_facts.controller_facts` (the plant's declarations and the allocation's
model, docs/remus-scenarios.md); ``tests/test_remus_scenarios.py`` checks the files against
it. The sensor and the estimator are scenarios/vehicles/lag-0.1.toml's sensor A. Run by hand
after changing a fact or a target::

    python -m benchmarks.make_remus_scenarios
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Tuple

from components.remus_facts import FACT_NAMES, U_CRUISE, controller_facts

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "scenarios" / "remus"
#: the speed scale of the paper's law (49): its top speed 0.5 sqrt(3) m/s -> U_CRUISE
SCALE = U_CRUISE / (0.5 * math.sqrt(3.0))
DELTA_0 = 4.0 * SCALE          # m, the WL-4 cases' stand-off at the same time headway
CURRENT = (-0.3, 0.0, 0.0)     # m/s, NED
#: the targets: (comment, TargetSensor parameters as TOML lines, the estimator's model lines)
TARGETS: Dict[str, Tuple[str, List[str], List[str]]] = {
    "paper": (
        f"the paper's law (49), lengths and speeds times sqrt(3) = {SCALE:.4f}: top speed "
        "1.5 m/s",
        ["trajectory = 0      # law (49)",
         "xi_d0 = 100.0       # m",
         "eta_d0 = 100.0",
         "zeta_d0 = 100.0",
         f"U_d = {0.5 * SCALE!r}  # m/s, 0.5 sqrt(3)",
         f"A_eta = {50.0 * SCALE!r}  # m, 50 sqrt(3)",
         f"A_zeta = {50.0 * SCALE!r}",
         "omega_d = 0.01      # rad/s, the paper's"],
        ["model = 1           # nearly constant acceleration (E11)",
         f"q_j = {3e-08 * SCALE ** 2!r}  # m2/s5, lag-0.1's 3e-8 times sqrt(3)^2: the "
         "target's jerk times sqrt(3)"]),
    "line": (
        "a straight horizontal line at 1.5 m/s",
        ["trajectory = 1      # straight line",
         "V_xi = 1.2          # m/s, 1.5 m/s in all",
         "V_eta = 0.9",
         "V_zeta = 0.0"],
        ["model = 1           # nearly constant acceleration (E11)",
         "q_j = 1e-08         # m2/s5, line-fast's: a straight line: no jerk"]),
    "helix": (
        "a helix of radius 25 m at 0.056 rad/s climbing 0.05 m/s: 1.40 m/s",
        ["trajectory = 2      # circle/helix",
         "c_xi = 100.0        # m, centre",
         "c_eta = 100.0",
         "c_zeta = 100.0",
         "R_c = 25.0          # m, radius",
         "omega_c = 0.056     # rad/s (3.2 deg/s)",
         "w_c = 0.05          # m/s, zeta rate",
         "phase_c = 0.0       # rad"],
        ["model = 2           # IMM: nearly constant velocity + coordinated turn (E13)-(E17)"]),
    "waypoints": (
        "the vehicles' waypoint square with 100 m legs at 1.5 m/s, looped",
        ["trajectory = 3      # waypoints",
         'waypoints = "100,100,100; 200,100,100; 200,200,120; 100,200,120"  # m',
         "U_wp = 1.5          # m/s along the path",
         "wp_loop = true      # and again"],
        ["model = 1           # nearly constant acceleration (E11)",
         "q_j = 1e-05         # m2/s5, waypoints.toml's: corners (restarts by the gate, E6)"]),
}

_POSE = ["  # AUV pose -> sensor (3)-(4)",
         '  "plant.xi -> target.xi",',
         '  "plant.eta -> target.eta",',
         '  "plant.zeta -> target.zeta",',
         '  "plant.theta -> target.theta",',
         '  "plant.psi -> target.psi",']
_IDEAL = ["  # measurements -> controller",
          '  "target.delta -> controller.delta",',
          '  "target.alpha -> controller.alpha",',
          '  "target.beta -> controller.beta",',
          '  "target.chi1 -> controller.chi1",',
          '  "target.chi2 -> controller.chi2",',
          '  "target.chi3 -> controller.chi3",']
_ESTIMATED = [
    "  # range and bearings -> estimator (docs/estimator.md), with the vehicle's own motion",
    '  "target.delta -> estimator.delta_meas",',
    '  "target.alpha -> estimator.alpha_meas",',
    '  "target.beta -> estimator.beta_meas",',
    '  "target.sample_fresh -> estimator.sample_fresh",',
    '  "plant.u -> estimator.u",',
    '  "plant.v -> estimator.v",',
    '  "plant.w -> estimator.w",',
    '  "plant.theta -> estimator.theta",',
    '  "plant.psi -> estimator.psi",',
    "  # estimates -> controller (the controller's measurement inputs)",
    '  "estimator.delta -> controller.delta",',
    '  "estimator.alpha -> controller.alpha",',
    '  "estimator.beta -> controller.beta",',
    '  "estimator.chi1 -> controller.chi1",',
    '  "estimator.chi2 -> controller.chi2",',
    '  "estimator.chi3 -> controller.chi3",',
    "  # what the estimator knows of its estimate -> controller: the fallback hold while it is",
    "  # not valid (R12), (R13), the guidance gains bounded by its noise (R10')",
    '  "estimator.valid -> controller.est_valid",',
    '  "estimator.sd_delta -> controller.sd_delta",',
    '  "estimator.sd_alpha -> controller.sd_alpha",',
    '  "estimator.sd_beta -> controller.sd_beta",']
_REST = ["  # over-ground body velocities and pitch (DVL, AHRS) -> controller",
         '  "plant.u -> controller.u",',
         '  "plant.v -> controller.v",',
         '  "plant.w -> controller.w",',
         '  "plant.q -> controller.q",',
         '  "plant.r -> controller.r",',
         '  "plant.theta -> controller.theta",',
         "  # forces and moments -> allocation (A1)-(A9), with the speed through the water and",
         "  # over ground (docs/allocation.md)",
         '  "controller.tau_u -> allocation.tau_u",',
         '  "controller.tau_q -> allocation.tau_q",',
         '  "controller.tau_r -> allocation.tau_r",',
         '  "plant.u_r -> allocation.u_r",',
         '  "plant.v_r -> allocation.v_r",',
         '  "plant.w_r -> allocation.w_r",',
         '  "plant.U -> allocation.U",',
         "  # fin angles and propeller speed -> plant (V12)",
         '  "allocation.delta_r_c -> plant.delta_r_c",',
         '  "allocation.delta_s_c -> plant.delta_s_c",',
         '  "allocation.n_c -> plant.n_c",']
_SENSOR_A = ["measure_chi = false # range and bearings only: no velocity measurement",
             "sigma_delta = 0.1   # m",
             "sigma_alpha = 0.01  # rad",
             "sigma_beta = 0.01   # rad",
             "T_s = 0.1           # s, sample period",
             "latency = 0.0       # s, a sample is shown latency after it was taken",
             "p_dropout = 0.0     # share of samples lost",
             "seed = 1"]
_FACT_NOTES = {
    "M_u": "kg, m + A11: M = M_RB + M_A (V2)-(V4), entry (1,1)",
    "M_q": "kg m2, I_y + m z_g^2 + A55, entry (5,5)",
    "M_r": "kg m2, I_z + A66, entry (6,6)",
    "T_act": "s, the fin servos' and the propeller's time constant (V12)",
    "tau_u_max": f"N, (A8): n_max at {U_CRUISE} m/s, fins neutral",
    "tau_q_max": f"N m, (A4): stern planes at 30 deg at {U_CRUISE} m/s",
    "tau_r_max": f"N m, (A4): rudder at 30 deg at {U_CRUISE} m/s",
    "X_u": "kg/s, -M11 / T_surge (V6), the linear surge damping at rest",
    "X_uu": "kg/m, -rho S CD_0 / 2 (V7), the hull's drag straight ahead",
}


def scenario(name: str, sensor_a: bool) -> str:
    """The TOML text of target ``name`` with the ideal sensor or sensor A + estimator."""
    what, target, model = TARGETS[name]
    facts = controller_facts()
    full = f"{name}-sensor-a" if sensor_a else name
    sensing = ("sensor A (range and bearings, 0.1 m / 0.01 rad at 10 Hz, lag-0.1.toml's) and "
               "the target estimator" if sensor_a else "the ideal sensor (exact range, "
               "bearings and target velocity, robust.toml's wiring)")
    lines = [f"# REMUS 100 (docs/remus-scenarios.md): {what}; {sensing};",
             "# Remus100Plant behind the ControlAllocation, a 0.3 m/s current against the "
             "motion, 600 s;",
             "# the ANTSMC robust mode told the REMUS's facts (components/remus_facts.py).",
             "# Written by `python -m benchmarks.make_remus_scenarios`: edit that, not this.",
             f'name = "remus-{full}"', "", "connections = ["]
    lines += _POSE + (_ESTIMATED if sensor_a else _IDEAL) + _REST + ["]", ""]
    order = "plant -> target -> estimator -> controller -> allocation" if sensor_a else \
        "plant -> target -> controller -> allocation"
    lines += ["[simulation]", "start = 0.0      # s", "stop = 600.0     # s",
              "step = 0.01      # s, communication step",
              f'scheme = "gs"    # Gauss-Seidel: {order}',
              "record_interval = 0.1  # s between rows of results.csv (metrics use every step)",
              "", "[instances.plant]", 'fmu = "Remus100Plant"', "[instances.plant.parameters]",
              "current_source = 1  # the NED vector V_c_xi, V_c_eta, V_c_zeta (V13)",
              "current_rotation = 1  # into {b} by the whole rotation (exact in 3-D)",
              f"V_c_xi = {CURRENT[0]!r}       # m/s, current: 0.3 m/s to the south",
              f"V_c_eta = {CURRENT[1]!r}", f"V_c_zeta = {CURRENT[2]!r}",
              "x_0 = 95.0          # m, initial position (95, 95, 95), at rest",
              "y_0 = 95.0", "z_0 = 95.0", "",
              "[instances.target]", 'fmu = "TargetSensor"', "[instances.target.parameters]"]
    lines += target + (_SENSOR_A if sensor_a else []) + [""]
    if sensor_a:
        lines += ["[instances.estimator]", 'fmu = "TargetEstimator"',
                  "[instances.estimator.parameters]",
                  "sigma_delta = 0.1   # m, the sensor's noise, declared",
                  "sigma_alpha = 0.01  # rad", "sigma_beta = 0.01   # rad",
                  "latency = 0.0       # s, the sensor's latency, compensated"] + model + [""]
    lines += ["[instances.controller]", 'fmu = "AntsmcController"',
              "[instances.controller.parameters]",
              "mode = 1            # the robust mode (R1)-(R13), docs/robust-mode.md",
              f"delta_0 = {DELTA_0!r}  # m, 4 m times sqrt(3): the WL-4 cases' time headway",
              "kappa_u = 0.01      # s", "kappa_q = 0.01", "kappa_r = 0.01",
              "# what the controller is told of the REMUS (components/remus_facts.py): (41),",
              "# (R3), (R10), (R10''), (R11) derive the rest"]
    lines += [f"{n} = {facts[n]!r}  # {_FACT_NOTES[n]}" for n in FACT_NAMES]
    lines += ["", "[instances.allocation]", 'fmu = "ControlAllocation"',
              "# the plant's defaults (docs/allocation.md); u_min = 0.3 m/s", "",
              "[verdict]", "settle_within = 120.0   # s: settled within 120 s ...",
              "recover_within = 10.0   # s: ... and back in the band within 10 s after any "
              'exit ("recovered")', ""]
    return "\n".join(lines)


def main() -> None:
    """Write every scenario of :data:`TARGETS`, ideal and sensor A."""
    OUT.mkdir(parents=True, exist_ok=True)
    for name in TARGETS:
        for sensor_a in (False, True):
            path = OUT / (f"{name}-sensor-a.toml" if sensor_a else f"{name}.toml")
            path.write_text(scenario(name, sensor_a), encoding="utf-8")
            print(path.relative_to(ROOT))


if __name__ == "__main__":
    main()
