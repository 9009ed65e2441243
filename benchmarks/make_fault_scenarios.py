"""Write the suite's fault scenarios and its wandering current (issue #19).

``scenarios/suite/fault-*.toml`` and ``scenarios/suite/current-gauss-markov.toml``.

Each is a copy of a base scenario of the suite with one fault as scenario events
(docs/events.md) at 300 s of 600 s, and ``recover_within = 60 s`` in its verdict (the time a
recovery may take, counted from the fault's end). Run by hand after changing a base::

    python benchmarks/make_fault_scenarios.py
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Tuple

ROOT = Path(__file__).resolve().parent.parent
SUITE = ROOT / "scenarios" / "suite"

Fault = Tuple[str, str, List[Dict[str, Any]]]  # base scenario, what happens, its events
FAULTS: Dict[str, Fault] = {
    "fault-thruster": (
        "actuator-limits",
        "thruster degradation: the thrust limit falls from 100 N to 30 N at 300 s, for good",
        [dict(time=300.0, variable="plant.tau_u_max", action="override", value=30.0,
              name="thrust limit 30 N")]),
    "fault-fin-stuck": (
        "actuator-limits",
        "an elevator stuck at zero moment for 20 s from 300 s (the input tau_q overridden)",
        [dict(time=300.0, variable="plant.tau_q", action="override", value=0.0,
              duration=20.0, name="elevator stuck")]),
    "fault-sensor-blackout": (
        "actuator-limits",
        "a sensor blackout: every sample lost for 30 s from 300 s (p_dropout = 1, the last "
        "sample held)",
        [dict(time=300.0, variable="target.p_dropout", action="override", value=1.0,
              duration=30.0, name="sensor blackout")]),
    "fault-current-step": (
        "actuator-limits",
        "a current step: 0.3 m/s across the path (eta) added at 300 s",
        [dict(time=300.0, variable="plant.V_c_eta", action="bias", value=0.3,
              name="current step")]),
    "fault-evasive-turn": (
        "line",
        "an evasive target: at 300 s it turns 90 deg to the left in the horizontal plane and "
        "speeds up from 0.45 to 0.6 m/s",
        [dict(time=300.0, variable="target.V_xi", action="override", value=-0.27,
              name="evasive turn: V_xi"),
         dict(time=300.0, variable="target.V_eta", action="override", value=0.54,
              name="evasive turn")]),
}


def scenario_text(name: str, fault: Fault) -> str:
    """The text of the fault scenario ``name``."""
    base, what, events = fault
    lines = (SUITE / f"{base}.toml").read_text().splitlines()
    first = next(j for j, line in enumerate(lines) if line.startswith("name = "))
    body = [f'name = "{name}"'] + lines[first + 1:]
    out = "\n".join([f"# Benchmark suite (docs/studies.md, docs/events.md): {what}.",
                     f"# Otherwise scenarios/suite/{base}.toml; 600 s. Written by "
                     "benchmarks/make_fault_scenarios.py."] + body) + "\n"
    out = out.replace("[verdict]\n", "[verdict]\nrecover_within = 60.0  # s, docs/events.md\n",
                      1)
    for ev in events:
        out += "\n[[events]]\n" + "".join(
            f'{k} = "{v}"\n' if isinstance(v, str) else f"{k} = {v!r}\n" for k, v in ev.items())
    return out


CURRENT = """
[instances.current]
fmu = "OceanCurrent"
[instances.current.parameters]
model = 1           # first-order Gauss-Markov speed and direction (C3)-(C5), docs/current.md
V_c0 = 0.27         # m/s, mean speed: the base's current (0.25, 0.1, 0) m/s ...
psi_c0 = 0.38       # rad, ... and its direction atan2(0.1, 0.25)
T_V = 120.0         # s, time constant of the speed
sigma_V = 0.08      # m/s, stationary standard deviation of the speed
V_min = 0.05        # m/s, bounds of the speed (C5)
V_max = 0.5
T_psi = 300.0       # s
sigma_psi = 0.2     # rad
psi_min = -0.3      # rad
psi_max = 1.1
beta_c0 = 0.0       # rad, horizontal on average
T_beta = 300.0      # s
sigma_beta = 0.02   # rad
beta_min = -0.1
beta_max = 0.1
seed = 1
"""
CURRENT_CONNECTIONS = ('  "plant.xi -> current.xi",', '  "plant.eta -> current.eta",',
                       '  "plant.zeta -> current.zeta",',
                       '  "current.V_c_xi -> plant.V_c_xi_in",',
                       '  "current.V_c_eta -> plant.V_c_eta_in",',
                       '  "current.V_c_zeta -> plant.V_c_zeta_in",')


def current_text() -> str:
    """scenarios/suite/current-gauss-markov.toml: actuator-limits in a wandering current."""
    lines = (SUITE / "actuator-limits.toml").read_text().splitlines()
    first = next(j for j, line in enumerate(lines) if line.startswith("name = "))
    body = ['name = "current-gauss-markov"'] + lines[first + 1:]
    close = body.index("]")  # the end of the connections list
    body[close:close] = list(CURRENT_CONNECTIONS)
    text = "\n".join(
        ["# Benchmark suite (docs/studies.md, docs/current.md): a current that wanders: the "
         "OceanCurrent FMU's",
         "# Gauss-Markov speed and direction about the base's (0.25, 0.1, 0) m/s, into the "
         "plant's current inputs.",
         "# Otherwise scenarios/suite/actuator-limits.toml; 600 s. Written by "
         "benchmarks/make_fault_scenarios.py."] + body) + "\n"
    text = text.replace("[instances.plant.parameters]\n",
                        "[instances.plant.parameters]\ncurrent_source = 1  # V_c from the "
                        "current's outputs (C9)\n", 1)
    return text.replace("\n[instances.target]\n", CURRENT + "\n[instances.target]\n", 1)


def main() -> None:
    """Write every fault scenario and the wandering current."""
    for name, fault in FAULTS.items():
        (SUITE / f"{name}.toml").write_text(scenario_text(name, fault))
        print(f"wrote scenarios/suite/{name}.toml")
    (SUITE / "current-gauss-markov.toml").write_text(current_text())
    print("wrote scenarios/suite/current-gauss-markov.toml")


if __name__ == "__main__":
    main()
