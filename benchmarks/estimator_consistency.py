"""The estimator told the wrong noise or not told a latency, with and without adaptation.

The closed loop with and without the NIS-driven noise adaptation (issue #28,
components/consistency.py (M3)).

scenarios/vehicles/lag-0.1.toml (sensor A: 0.1 m / 0.01 rad at 10 Hz, the CA model, the robust
controller, a 0.1 s actuator lag) in three cases, each with ``estimator.adapt`` = 0 and 1:

* matched: the estimator is told the sensor's noise;
* noise 3x too small: ``estimator.sigma_delta = 0.0333``, ``sigma_alpha = sigma_beta =
  0.00333`` (the sensor's noise is 3 times that);
* latency 0.2 s undeclared: ``target.latency = 0.2``, ``estimator.latency = 0``.

Reported per run: the 95th percentile and the maximum of the true range error
|target.delta_true - delta_0| over the recorded rows from ``--judge-from`` (120 s, the
scenario's settle_within) to the stop, the share of those rows with ``estimator.valid`` = 1,
the mean ``r_scale``, the mean windowed NIS and the restarts. The matched case is also run
with the sensor's noise seeds 2 and 3 (the spread of the p95 from the noise alone).

The runs go through the direct loop (orchestrator/auv/direct.py), the FMU co-simulation's
in-process twin (the same components in the same order; tests/test_master.py holds them
equal to 1e-9), about 15 s per 300 s run instead of a few minutes.

Run: ``python -m benchmarks.estimator_consistency`` (about 3 min; ``--stop 600`` for the full
scenario); written to benchmarks/results/estimator-consistency.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from orchestrator.auv.direct import run_direct
from orchestrator.core.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
SCENARIO = ROOT / "scenarios" / "vehicles" / "lag-0.1.toml"
DELTA_0 = 4.0   # m, the scenario's stand-off
CASES = (
    ("matched", {}),
    ("noise 3x too small", {"estimator.sigma_delta": 0.0333, "estimator.sigma_alpha": 0.00333,
                            "estimator.sigma_beta": 0.00333}),
    ("latency 0.2 s undeclared", {"target.latency": 0.2, "estimator.latency": 0.0}),
)


def run(sets: Dict[str, Any], stop: float, judge_from: float) -> Dict[str, Any]:
    """One closed-loop run: the true range error and the diagnostics after ``judge_from`` [s]."""
    sc = load_scenario(SCENARIO, {"stop": stop}, sets)
    t_wall = time.perf_counter()
    res = run_direct(sc)
    wall = time.perf_counter() - t_wall
    a = np.frombuffer(res.data, dtype=float).reshape(-1, len(res.columns))
    col = {c: a[:, i] for i, c in enumerate(res.columns)}
    judged = col["time"] >= judge_from
    err = np.abs(col["target.delta_true"][judged] - DELTA_0)
    return {"p95_m": float(np.percentile(err, 95)), "max_m": float(err.max()),
            "valid_share": float(col["estimator.valid"][judged].mean()),
            "r_scale_mean": float(col["estimator.r_scale"][judged].mean()),
            "nis_avg_mean": float(col["estimator.nis_avg"][judged].mean()),
            "restarts": int(col["estimator.n_restarts"][-1]),
            "rows": int(judged.sum()), "wall_s": round(wall, 1)}


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    """Run the cases (module notes); write the json and md files; return what was written."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=300.0, help="s of simulated time per run")
    ap.add_argument("--judge-from", type=float, default=120.0, help="s: start of the judged rows")
    args = ap.parse_args(argv)
    rows = []
    for label, sets in CASES:
        for adapt in (0, 1):
            r = run({**sets, "estimator.adapt": adapt}, args.stop, args.judge_from)
            rows.append({"case": label, "adapt": adapt, "seed": 1, **r})
            print(json.dumps(rows[-1]), flush=True)
    for seed in (2, 3):
        for adapt in (0, 1):
            r = run({"target.seed": seed, "estimator.adapt": adapt}, args.stop, args.judge_from)
            rows.append({"case": "matched", "adapt": adapt, "seed": seed, **r})
            print(json.dumps(rows[-1]), flush=True)
    out = {"scenario": "scenarios/vehicles/lag-0.1.toml", "stop_s": args.stop,
           "judge_from_s": args.judge_from, "runs": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    suffix = "" if args.stop == 300.0 else f"-{int(args.stop)}s"
    (RESULTS / f"estimator-consistency{suffix}.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [f"# Estimator noise adaptation, lag-0.1 closed loop ({args.stop:g} s, judged from "
             f"{args.judge_from:g} s)", "",
             "`python -m benchmarks.estimator_consistency"
             + ("" if args.stop == 300.0 else f" --stop {args.stop:g}") + "`; true range "
             "error |delta_true - delta_0| over the recorded rows (every 0.1 s).", "",
             "| case | seed | adapt | p95 [m] | max [m] | valid | r_scale | nis_avg | restarts |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['seed']} | {r['adapt']} | {r['p95_m']:.4f} | "
                     f"{r['max_m']:.4f} | {r['valid_share']:.3f} | {r['r_scale_mean']:.2f} | "
                     f"{r['nis_avg_mean']:.2f} | {r['restarts']} |")
    (RESULTS / f"estimator-consistency{suffix}.md").write_text("\n".join(lines) + "\n")
    return out


if __name__ == "__main__":
    main()
