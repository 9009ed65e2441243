"""Run the paper's case from Python and look at the result (docs/api.md).

    python examples/run_paper.py [STOP]

Prints the verdict, the settling time and the final range, and draws the paper's figures
into ``figures_paper/``.
"""

import sys

from orchestrator.api import run

stop = float(sys.argv[1]) if len(sys.argv) > 1 else 120.0
r = run("paper", stop=stop)
range_m = r["target.delta_true"]
print(f"status {r.status}, verdict {r.verdict}")
print(f"settling time {r.summary['metrics']['settling_time']} s, final range {range_m[-1]:.3f} m")
print(f"{len(r.time)} rows of {len(r.columns)} columns")
print("figures:", ", ".join(p.name for p in r.plot("figures_paper")))
