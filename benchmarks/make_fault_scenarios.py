"""Write the suite's fault scenarios, ``scenarios/suite/fault-*.toml`` (issue #19).

Each is a copy of a base scenario of the suite with one fault as scenario events
(docs/events.md) at 300 s of 600 s, and ``recover_within = 60 s`` in its verdict (the time a
recovery may take, the fault's own duration included). Run by hand after changing a base::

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


def main() -> None:
    """Write every fault scenario."""
    for name, fault in FAULTS.items():
        (SUITE / f"{name}.toml").write_text(scenario_text(name, fault))
        print(f"wrote scenarios/suite/{name}.toml")


if __name__ == "__main__":
    main()
