"""What another master's run gives back: sampled outputs, and the one-line report of the CLIs.

Shared by :mod:`.libcosim_run` and :mod:`.fmpy_ssp_run`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List

#: The outputs the command-line runners report at the stop.
REPORT_COLUMNS = ["target.delta_true", "target.alpha_true", "target.beta_true",
                  "controller.tau_u"]


@dataclass
class SampledRun:
    """Outputs by ``instance.variable``, with the sample times [s] of each column.

    ``steps``: what the master says it did (libcosim: the most samples of a column, a simulator
    with a step multiple being sampled at its own steps only; fmpy: the steps it took);
    ``wall_time``: the run's wall time [s].
    """

    columns: Dict[str, List[float]] = field(default_factory=dict)
    times: Dict[str, List[float]] = field(default_factory=dict)
    steps: int = 0
    wall_time: float = 0.0


def report_line(master: str, system: Path, stop: float, res: SampledRun, counted: str) -> str:
    """``<master> ran <system> to <stop> s in ...; at t = ...: <column> = <value>, ...``."""
    last = {c: res.columns[c][-1] for c in REPORT_COLUMNS}
    return (f"{master} ran {system} to {stop} s in {res.wall_time:.2f} s ({res.steps} "
            f"{counted}); at t = {res.times[REPORT_COLUMNS[0]][-1]:.2f} s: "
            + ", ".join(f"{c} = {v:.6g}" for c, v in last.items()))
