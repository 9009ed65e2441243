"""Is the target estimator consistent in the closed loop? A Monte Carlo over sensor seeds.

The unit tests check the filter's consistency on its own model; this harness checks it where
it matters: the vehicle scenarios (scenarios/vehicles/), closed loop, the controller fed the
estimate, the real target laws. For each scenario and each of N sensor-noise seeds
(``target.seed``) the system runs in-process (the direct loop, orchestrator/auv/direct.py,
which agrees with the FMU route to round-off) and at every measurement instant after the
transient records:

* the NEES of the full relative state, (r, v_d) in {I} (6 dof): r = p_d - p, v_d the target's
  velocity, against the filter's mean and covariance (BLK Sec. 5.4);
* the NIS of the processed measurement (3 dof);
* the range estimate's error, estimate minus the noise-free range.

Per instant the NEES and NIS are averaged over the seeds and compared with the two-sided 95 %
chi-square bounds of N dof degrees of freedom divided by N (BLK 5.4.2); reported: the share
of instants inside, the overall means, and the range error's mean (bias) against its RMS.
About 5 % of the instants fall outside by chance.

Run: ``python -m benchmarks.consistency [--seeds 50] [--stop 600] [--set estimator.model=2]
[--workers 2]``; written to benchmarks/results/consistency.{json,md} (``--tag`` names a
variant's files).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np
from scipy.stats import chi2

from components import estimator as est_mod
from components import sensor as sensor_mod
from orchestrator.auv.direct import run_direct
from orchestrator.core.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
SCENARIOS = ("vehicles/lag-0.1", "vehicles/helix-fast")
_S = {n: i for i, n in enumerate(sensor_mod.OUTPUT_NAMES)}
_E = {n: i for i, n in enumerate(est_mod.OUTPUT_NAMES)}


def one_run(name: str, seed: int, stop: float, after: float, sets: Dict[str, Any]
            ) -> Dict[str, Any]:
    """One closed-loop run: NEES, NIS and range error at each measurement instant >= after."""
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml", {"stop": stop},
                       {"target.seed": seed, **sets})
    out: Dict[str, List[float]] = {"k": [], "nees": [], "nis": [], "err": []}

    def probe(k: int, t: float, est: Any, p_out: tuple, s_out: tuple, e_out: tuple) -> None:
        if t < after or s_out[_S["sample_fresh"]] < 0.5 or e_out[_E["rejected"]] > 0.5:
            return
        x, P = est.posterior()
        if x is None:
            return
        truth = [s_out[_S["xi_d"]] - p_out[0], s_out[_S["eta_d"]] - p_out[1],
                 s_out[_S["zeta_d"]] - p_out[2], s_out[_S["xi_d_dot"]],
                 s_out[_S["eta_d_dot"]], s_out[_S["zeta_d_dot"]]]
        e = np.asarray(x[:6]) - np.asarray(truth)
        out["k"].append(k)
        out["nees"].append(float(e @ np.linalg.solve(np.asarray(P)[:6, :6], e)))
        out["nis"].append(e_out[_E["nis"]])
        out["err"].append(e_out[_E["delta"]] - s_out[_S["delta_true"]])

    run_direct(sc, probe)
    return out


def summarize(runs: Sequence[Dict[str, List[float]]]) -> Dict[str, Any]:
    """Per-instant Monte Carlo averages against the chi-square bounds; the range error."""
    by_k: Dict[int, List[Any]] = {}
    for r in runs:
        for k, a, b in zip(r["k"], r["nees"], r["nis"]):
            by_k.setdefault(k, []).append((a, b))
    n = len(runs)
    full = {k: v for k, v in by_k.items() if len(v) == n}   # instants every seed processed
    nees = np.array([np.mean([a for a, _ in v]) for v in full.values()])
    nis = np.array([np.mean([b for _, b in v]) for v in full.values()])
    lo6, hi6 = chi2.ppf([0.025, 0.975], n * 6) / n
    lo3, hi3 = chi2.ppf([0.025, 0.975], n * 3) / n
    err = np.concatenate([np.asarray(r["err"]) for r in runs])
    rms = float(np.sqrt(np.mean(err ** 2)))
    return {"seeds": n, "instants": len(full),
            "nees_bounds": [float(lo6), float(hi6)], "nis_bounds": [float(lo3), float(hi3)],
            "nees_inside": float(np.mean((nees >= lo6) & (nees <= hi6))),
            "nees_below": float(np.mean(nees < lo6)), "nees_above": float(np.mean(nees > hi6)),
            "nis_inside": float(np.mean((nis >= lo3) & (nis <= hi3))),
            "nees_mean": float(np.mean(nees)), "nis_mean": float(np.mean(nis)),
            "range_bias": float(np.mean(err)), "range_rms": rms,
            "bias_over_rms": float(abs(np.mean(err)) / rms) if rms > 0 else math.nan}


def _parse_sets(items: Sequence[str]) -> Dict[str, Any]:
    sets: Dict[str, Any] = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            sets[key] = int(value)
        except ValueError:
            sets[key] = float(value)
    return sets


def main(argv: Any = None) -> int:
    """Run the Monte Carlo of each scenario; write the results files."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.consistency",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--stop", type=float, default=600.0)
    ap.add_argument("--after", type=float, default=60.0, help="judged from this time [s]")
    ap.add_argument("--set", action="append", default=[], metavar="INST.PAR=VALUE")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tag", default="", help="suffix of the results files")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    sets = _parse_sets(args.set)
    t_wall = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for name in args.scenarios:
            futures = [pool.submit(one_run, name, seed, args.stop, args.after, sets)
                       for seed in range(1, args.seeds + 1)]
            rows.append({"scenario": name, **summarize([f.result() for f in futures])})
    made_by = "python -m benchmarks.consistency " + " ".join(argv if argv is not None else [])
    meta = {"made_by": made_by.strip(), "date": time.strftime("%Y-%m-%d"), "stop_s": args.stop,
            "judged_from_s": args.after, "set": sets,
            "wall_s": round(time.perf_counter() - t_wall, 1)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "consistency" + (f"-{args.tag}" if args.tag else "")
    (out / f"{name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    lines = [f"# Closed-loop consistency of the target estimator ({args.seeds} seeds)", "",
             f"Made with `{meta['made_by']}` on {meta['date']}: {args.stop:g} s runs, judged "
             f"from {args.after:g} s at every measurement instant; parameters set: "
             f"{sets or 'none'}. " + __doc__.split("\n\n")[1].replace("\n", " "), "",
             "| scenario | instants | NEES inside 95 % | below / above | mean NEES (6) | "
             "NIS inside 95 % | mean NIS (3) | range bias [m] | range RMS [m] | "
             "bias / RMS |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['instants']} | {100 * r['nees_inside']:.1f} % | "
            f"{100 * r['nees_below']:.1f} / {100 * r['nees_above']:.1f} % | "
            f"{r['nees_mean']:.2f} | {100 * r['nis_inside']:.1f} % | {r['nis_mean']:.2f} | "
            f"{r['range_bias']:+.4f} | {r['range_rms']:.4f} | {r['bias_over_rms']:.2f} |")
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
