"""What range error the estimator leaves with sensor A, with a perfect controller (issue #17).

The acceptance of issue #17 asks for ``tracked`` (the band |delta - delta_0| <= 0.05 m held
after settling, on the true range) with sensor A: range and bearings only, sigma_delta =
0.1 m, sigma_alpha = sigma_beta = 0.01 rad, at 10 Hz. With a controller fed the estimate,
the true range error is at least the estimate's error. This harness measures that error with
no controller at all: the vehicle is placed exactly 4 m behind the paper's target (49), with
its attitude along the target's velocity, and moves with it; the project's TargetEstimator
(components/estimator.py) gets the sensor's samples and the vehicle's own velocities, as in
scenarios/vehicles/. Reported per filter setting: RMS, 95th percentile and maximum of
|delta_est - delta_true| over 60-600 s, the share of that time beyond 0.05 m, and the number
of exits, for three noise seeds.

If the maximum exceeds 0.05 m at every setting, no controller fed this estimator can hold
the band for 600 s: the verdict ``tracked`` is out of reach for reasons of the sensor and
the filter, not the control law.

Run: ``python -m benchmarks.estimator_bound`` (about 4 min; ``--quick``: a 60 s smoke run);
written to benchmarks/results/estimator-bound.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any, Dict, List

from components import estimator as est_mod
from components import sensor as sensor_mod
from components import target as target_mod
from orchestrator.auv.pcrb import pcrb_track

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
DELTA_0 = 4.0   # m, the stand-off
H = 0.01        # s, the communication step of scenarios/vehicles/
BAND = 0.05     # m, the paper's range band
SETTINGS = (    # (label, estimator parameters): the CV and CA models over their noise density
    ("CV, q_a = 1e-4", {"model": 0, "q_a": 1e-4}),
    ("CV, q_a = 1e-3", {"model": 0, "q_a": 1e-3}),
    ("CV, q_a = 1e-2 (default)", {"model": 0, "q_a": 1e-2}),
    ("CA, q_j = 3e-9", {"model": 1, "q_j": 3e-9}),
    ("CA, q_j = 3e-8 (scenarios/vehicles/)", {"model": 1, "q_j": 3e-8}),
    ("CA, q_j = 3e-7", {"model": 1, "q_j": 3e-7}),
)
SEEDS = (1, 2, 3)


def run(settings: Dict[str, Any], seed: int, stop: float, judge_from: float) -> Dict[str, Any]:
    """One open-loop run: the range errors of the estimate after ``judge_from`` [s]."""
    sensor_params = sensor_mod.make_sensor_params({
        "trajectory": 0, "measure_chi": False, "sigma_delta": 0.1, "sigma_alpha": 0.01,
        "sigma_beta": 0.01, "T_s": 0.1, "seed": seed})
    traj = target_mod.Trajectory(sensor_params)
    sensor = sensor_mod.SensorModel(sensor_params)
    est = est_mod.TargetEstimator({"sigma_delta": 0.1, "sigma_alpha": 0.01,
                                   "sigma_beta": 0.01, **settings})
    errors: List[float] = []
    path: Dict[str, List[Any]] = {"t": [], "r": [], "theta": [], "psi": []}  # the samples' truth
    n = int(round(stop / H))
    for k in range(n + 1):
        t = k * H
        p_d, v_d = traj(t)
        speed = math.sqrt(sum(c * c for c in v_d))
        e = [c / speed for c in v_d]                       # along the target's velocity
        p = [a - DELTA_0 * b for a, b in zip(p_d, e)]      # 4 m behind it
        psi = math.atan2(e[1], e[0])
        theta = -math.asin(max(-1.0, min(1.0, e[2])))      # zeta down: climbing is theta > 0
        v_b = est_mod.to_body(theta, psi, *v_d)            # the vehicle moves with the target
        true = sensor_mod.measure_true(p, theta, psi, p_d, v_d)
        meas, fresh = sensor.sample(k, t, 0.0, true)
        if fresh:
            path["t"].append(t)
            path["r"].append([a - b for a, b in zip(p_d, p)])
            path["theta"].append(theta)
            path["psi"].append(psi)
        out = est.evaluate([meas[0], meas[1], meas[2], 1.0 if fresh else 0.0, v_b[0], v_b[1],
                            v_b[2], theta, psi])
        if t >= judge_from:
            errors.append(out[0] - true[0])
        est.advance(H)
    absolute = sorted(abs(x) for x in errors)
    model = int(settings.get("model", 0))
    q = float(settings.get("q_j" if model == 1 else "q_a", 1e-6 if model == 1 else 1e-2))
    bound = pcrb_track(path["t"], path["r"], path["theta"], path["psi"], (0.1, 0.01, 0.01),
                       model=model, q=q).rms_range_bound(after=judge_from)
    rms = math.sqrt(statistics.fmean(x * x for x in errors))
    outside = [abs(x) > BAND for x in errors]
    exits = sum(1 for a, b in zip(outside, outside[1:]) if b and not a)
    return {"rms": rms, "pcrb": bound, "efficiency": rms / bound,
            "mean": statistics.fmean(errors),
            "p95": absolute[int(0.95 * (len(absolute) - 1))], "max": absolute[-1],
            "share_outside": sum(outside) / len(outside), "exits": exits}


def main(argv: Any = None) -> int:
    """Run every setting and seed; write the results files."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.estimator_bound",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="60 s runs (a smoke test)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    stop, judge_from = (60.0, 20.0) if args.quick else (600.0, 60.0)
    rows = []
    t_wall = time.perf_counter()
    for label, settings in SETTINGS:
        for seed in SEEDS:
            rows.append({"setting": label, "seed": seed, **run(settings, seed, stop, judge_from)})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "estimator-bound" + ("-quick" if args.quick else "")
    meta = {"made_by": "python -m benchmarks.estimator_bound" + (" --quick" if args.quick
                                                                 else ""),
            "date": time.strftime("%Y-%m-%d"), "stop_s": stop, "judged_from_s": judge_from,
            "band_m": BAND, "wall_s": round(time.perf_counter() - t_wall, 1)}
    (out / f"{name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    lines = ["# The range error the estimator leaves with sensor A (issue #17)", "",
             f"Made with `{meta['made_by']}` on {meta['date']}. " + __doc__.split("\n\n")[1]
             .replace("\n", " "), "",
             f"Judged from {judge_from:g} s to {stop:g} s; band {BAND} m.", "",
             "The bound: the posterior Cramer-Rao bound (Tichavsky, Muravchik, Nehorai 1998; "
             "orchestrator/auv/pcrb.py) of the range for the filter's own motion model and "
             "noise density along the same path, RMS over the same window; efficiency = RMS "
             "/ bound (1: no unbiased filter of that model does better; above 1: the filter's "
             "lag behind the real target, which the model's class does not contain, or its "
             "linearisation).", "",
             "| filter | seed | RMS [m] | mean [m] | p95 [m] | max [m] | time beyond 0.05 m | "
             "exits | bound [m] | efficiency |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['setting']} | {r['seed']} | {r['rms']:.4f} | {r['mean']:+.4f} | "
                     f"{r['p95']:.4f} | {r['max']:.4f} | {100 * r['share_outside']:.2f} % | "
                     f"{r['exits']} | {r['pcrb']:.4f} | {r['efficiency']:.2f} |")
    best = min(rows, key=lambda r: r["max"])
    lines += ["", f"Smallest maximum: {best['max']:.4f} m ({best['setting']}, seed "
              f"{best['seed']}); every run whose maximum is above {BAND} m leaves the band "
              "with a perfect controller."]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
