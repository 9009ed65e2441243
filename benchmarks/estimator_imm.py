"""The IMM estimator (model 2, docs/estimator.md): per-step cost and closed-loop range error.

``python -m benchmarks.estimator_imm cost``: 3000 steps of evaluate + advance at h = 0.01 s
for models 0, 1, 2, without and with a fresh measurement (microseconds per step).
``python -m benchmarks.estimator_imm error RUN_DIR ...``: the range estimate error
estimator.delta - target.delta_true of a run's results.csv for t >= 60 s (mean and RMS), and
the mean mu_ct and omega_est of model 2.
"""

from __future__ import annotations

import argparse
import csv
import time

import numpy as np

from components.estimator import TargetEstimator


def cost(n: int = 3000) -> None:
    """Print the per-step cost of each model [us]."""
    for model in (0, 1, 2):
        est = TargetEstimator({"model": model})
        est.evaluate([5.0, 0.1, 0.05, 1.0, 0.5, 0.0, 0.0, 0.0, 0.1])
        est.advance(0.01)
        t = time.perf_counter()
        for _ in range(n):
            est.evaluate([5.0, 0.1, 0.05, 0.0, 0.5, 0.0, 0.0, 0.0, 0.1])
            est.advance(0.01)
        tp = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for k in range(n):
            est.evaluate([5.0 + 1e-4 * (k % 7), 0.1, 0.05, 1.0, 0.5, 0.0, 0.0, 0.0, 0.1])
            est.advance(0.01)
        tu = (time.perf_counter() - t) / n
        print(f"model {model}: step without measurement {tp * 1e6:.0f} us, "
              f"with measurement {tu * 1e6:.0f} us")


def error(run_dir: str, t0: float = 60.0) -> None:
    """Print the range estimate error of a run after ``t0`` [s]."""
    with open(f"{run_dir}/results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["time"]) for r in rows])
    e = np.array([float(r["estimator.delta"]) - float(r["target.delta_true"]) for r in rows])
    m = t >= t0
    line = (f"{run_dir}: {m.sum()} rows, range error mean {1e3 * e[m].mean():+.2f} mm, "
            f"RMS {1e3 * np.sqrt(np.mean(e[m] ** 2)):.2f} mm")
    if "estimator.mu_ct" in rows[0]:
        mu = np.array([float(r["estimator.mu_ct"]) for r in rows])[m]
        om = np.array([float(r["estimator.omega_est"]) for r in rows])[m]
        line += f", mu_ct mean {mu.mean():.3f}, omega_est mean {om.mean():.4f} rad/s"
    print(line)


def main() -> None:
    """Command line: ``cost`` or ``error RUN_DIR ...``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("cost", "error"))
    parser.add_argument("runs", nargs="*")
    args = parser.parse_args()
    if args.what == "cost":
        cost()
    for run in args.runs:
        error(run)


if __name__ == "__main__":
    main()
