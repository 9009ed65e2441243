"""What if the current were stronger? The same scenario with one parameter changed.

    python examples/what_if.py [STOP]

Runs the robust scenario with the current at 0.25 (its own) and 0.4 m/s and prints the
verdict and the largest range error after the first minute of each.
"""

import sys

import numpy as np

from orchestrator.api import run

stop = float(sys.argv[1]) if len(sys.argv) > 1 else 120.0
for current in (0.25, 0.4):
    r = run("robust", stop=stop, set={"plant.V_c_xi": current})
    late = r.time >= 60.0
    err = np.abs(r["target.delta_true"][late] - 4.0).max() if late.any() else float("nan")
    print(f"V_c_xi = {current} m/s: verdict {r.verdict}, max |delta - 4 m| after 60 s {err:.3g} m")
