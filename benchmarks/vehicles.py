"""The controller on the vehicles people have (issue #17): lags, real sensors, fast targets.

``python -m benchmarks.vehicles [--quick] [--only SECTION ...] [--out DIR]`` runs the cases
through the FMUs (the project's master, as ``auv-cosim run`` does) and writes
``DIR/vehicles.json`` and ``DIR/vehicles.md`` (default ``benchmarks/results/``). Verdicts,
settling, band exits, time out of band, worst excursions and recoveries are the run's own
(its streaming metrics, docs/verdicts.md); the 95th percentiles of the true errors are taken
at every communication point by :class:`ErrorSampler`.

Sections:

1. ``lag``: scenarios/robust.toml's vehicle with a fin and thruster lag of 0.2, 0.3 and 0.5 s,
   the ideal sensor, no estimator: the robust mode with the paper's guidance gains (as
   robust.toml gives them) and with the lag declared (T_act, the gains derived by (R10)).
2. ``noise_free``: scenarios/vehicles/lag-0.2 and lag-0.3 with the sensor's noise set to 0:
   range and bearings only at 10 Hz, chi from the estimator; what the lag and the estimator
   leave when the noise is gone.
3. ``matrix``: every scenario of scenarios/vehicles/ (seed 1) with the robust mode, once with
   the estimator (estimator.mode = 0) and once with the raw measurements passed through
   (estimator.mode = 1): the band achieved (95th percentile of each true error after the
   first settling, or after 60 s when the run never settled) and the ratio raw / estimator.
4. ``envelope``: the 2.5 m/s line with the old fixed u_c_max = 2 m/s and with u_c_max
   derived from the thrust and drag (R11).

``--quick`` shortens every run (a smoke test of the harness; its numbers mean nothing).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from benchmarks.harness import ROOT, keep_earlier, prepare, results_parser, run_to_summary
from orchestrator.core.master import Master
from orchestrator.core.observer import Observer
from orchestrator.core.scenario import load_scenario
from orchestrator.core.system import System

SCEN = ROOT / "scenarios"
SECTIONS = ("lag", "noise_free", "matrix", "envelope")
LAGS = (0.2, 0.3, 0.5)
GUIDANCE = ("k_delta", "k_beta", "k_alpha")
ERRORS = ("delta", "alpha", "beta")

log = logging.getLogger("benchmarks.vehicles")


class ErrorSampler(Observer):
    """The three true tracking errors and |theta| at every communication point.

    Parameters
    ----------
    delta_0 : float
        Stand-off range [m].
    """

    SIGNALS = ("target.delta_true", "target.alpha_true", "target.beta_true")

    def __init__(self, delta_0: float = 4.0) -> None:
        self.delta_0 = delta_0
        self.t: List[float] = []
        self.e: List[List[float]] = [[], [], []]
        self.theta_max = 0.0

    def columns_every_step(self) -> Sequence[str]:
        """The signals read at every point."""
        return ("plant.theta",) + self.SIGNALS

    def start(self, system: System, columns: Sequence[str]) -> None:
        """Nothing to prepare."""

    def observe(self, k: int, t: float, master: Master) -> None:
        """Record point k."""
        value = master.value
        self.t.append(t)
        self.e[0].append(abs(value(self.SIGNALS[0]) - self.delta_0))
        self.e[1].append(abs(value(self.SIGNALS[1])))
        self.e[2].append(abs(value(self.SIGNALS[2])))
        self.theta_max = max(self.theta_max, abs(value("plant.theta")))

    def p95(self, after: float) -> Optional[List[float]]:
        """The 95th percentile of each |error| over the points at t > ``after`` [s]."""
        first = next((i for i, t in enumerate(self.t) if t > after), None)
        if first is None:
            return None
        out = []
        for e in self.e:
            tail = sorted(x for x in e[first:] if x == x)
            out.append(tail[int(0.95 * (len(tail) - 1))] if tail else math.nan)
        return out


def run_case(path: Path, fmu_dir: Path, params: Dict[str, Dict[str, Any]],
             drop: Dict[str, Sequence[str]], stop: Optional[float] = None,
             label: str = "") -> Dict[str, Any]:
    """One run: the scenario with ``params`` set and ``drop`` removed; its row.

    Parameters
    ----------
    path : Path
        Scenario file.
    fmu_dir : Path
        Built FMUs.
    params : dict
        Instance -> parameters to set.
    drop : dict
        Instance -> parameters to remove (so that they are not explicit and (R10), (R11)
        derive them).
    stop : float, optional
        Stop time [s] (default: the scenario's).
    label : str
        Name of the row.
    """
    scenario = load_scenario(path, {"stop": stop} if stop else None)
    for inst, names in drop.items():
        for name in names:
            scenario.instances[inst].parameters.pop(name, None)
    for inst, values in params.items():
        scenario.instances[inst].parameters.update(values)
    d0 = scenario.instances["controller"].parameters.get("delta_0", 4.0)
    sampler = ErrorSampler(d0)
    summary, wall = run_to_summary(scenario, fmu_dir, [sampler], label or path.stem, log)
    m = summary.get("metrics") or {}
    first = m.get("first_settling_time")
    after = first if first is not None else 60.0
    row = {"case": label or path.stem, "scenario": str(path.relative_to(ROOT)),
           "params": params, "dropped": {k: list(v) for k, v in drop.items()},
           "stop": scenario.stop, "status": summary["status"],
           "verdict": summary.get("verdict"), "first_settling_time": first,
           "settling_time": m.get("settling_time"), "band_exits": m.get("band_exits"),
           "time_out_of_band": m.get("time_out_of_band"),
           "worst_excursion": m.get("worst_excursion"),
           "longest_recovery": m.get("longest_recovery"),
           "p95_from": after, "p95": sampler.p95(after),
           "max_abs_theta_deg": math.degrees(sampler.theta_max), "wall_time": wall}
    log.info("%s: %s", row["case"], (row["verdict"] or {}).get("reason"))
    return row


def lag(fmu_dir: Path, quick: bool) -> List[Dict[str, Any]]:
    """Section 1: robust.toml's vehicle with longer lags, without and with (R10)."""
    stop = 30.0 if quick else 600.0
    rows = []
    for T in LAGS:
        rows.append(run_case(SCEN / "robust.toml", fmu_dir, {"plant": {"T_act": T}}, {},
                             stop, f"T_act {T} s, gains as robust.toml (4.8 1/s)"))
        rows.append(run_case(SCEN / "robust.toml", fmu_dir,
                             {"plant": {"T_act": T}, "controller": {"T_act": T}},
                             {"controller": GUIDANCE}, stop,
                             f"T_act {T} s declared, gains by (R10)"))
    return rows


def noise_free(fmu_dir: Path, quick: bool) -> List[Dict[str, Any]]:
    """Section 2: lag 0.2 and 0.3 s, the estimator fed noise-free range and bearings at 10 Hz."""
    stop = 30.0 if quick else None
    quiet = {"sigma_delta": 0.0, "sigma_alpha": 0.0, "sigma_beta": 0.0}
    return [run_case(SCEN / "vehicles" / f"{name}.toml", fmu_dir, {"target": quiet}, {}, stop,
                     f"{name}, noise-free range and bearings at 10 Hz, estimator")
            for name in ("lag-0.2", "lag-0.3")]


def matrix(fmu_dir: Path, quick: bool) -> List[Dict[str, Any]]:
    """Section 2: scenarios/vehicles/, robust mode, with the estimator and with raw data."""
    rows = []
    for path in sorted((SCEN / "vehicles").glob("*.toml")):
        stop = 30.0 if quick else None
        for mode, what in ((0, "estimator"), (1, "raw")):
            rows.append(run_case(path, fmu_dir, {"estimator": {"mode": mode}}, {}, stop,
                                 f"{path.stem}, {what}"))
    return rows


def envelope(fmu_dir: Path, quick: bool) -> List[Dict[str, Any]]:
    """Section 3: the 2.5 m/s line with u_c_max = 2 m/s fixed and derived by (R11)."""
    stop = 30.0 if quick else None
    path = SCEN / "vehicles" / "line-fast.toml"
    return [run_case(path, fmu_dir, {"controller": {"u_c_max": 2.0}}, {}, stop,
                     "line-fast, u_c_max = 2 m/s given"),
            run_case(path, fmu_dir, {}, {}, stop, "line-fast, u_c_max by (R11)")]


def _f(x: Any, fmt: str = ".3g") -> str:
    return "" if x is None else format(x, fmt)


def _triple(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return ""
    if isinstance(v, dict):
        v = [v.get("delta_minus_delta0"), v.get("alpha"), v.get("beta")]
    return " / ".join(_f(x, fmt) for x in v)


def _verdict(v: Optional[Dict[str, Any]]) -> str:
    return "" if not v else f"`{v['verdict']}`"


def _table(rows: List[Dict[str, Any]]) -> List[str]:
    out = ["| case | verdict | first settled [s] | exits | out of band [s] | worst excursion "
           "(m / rad / rad) | band achieved: p95 (m / rad / rad) | max abs(theta) [deg] |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['case']} | {_verdict(r['verdict'])} | "
                   f"{_f(r['first_settling_time'], '.4g')} | {_f(r['band_exits'], 'd')} | "
                   f"{_f(r['time_out_of_band'], '.4g')} | {_triple(r['worst_excursion'])} | "
                   f"{_triple(r['p95'])} | {_f(r['max_abs_theta_deg'], '.3g')} |")
    return out


def write_markdown(res: Dict[str, Any], path: Path) -> None:
    """The results file."""
    lines = ["# The controller on the vehicles people have (issue #17)", "",
             f"Made with `{res['command']}` on {res['date']} ({res['host']}), through the FMUs "
             "and the project's master (Gauss-Seidel, h = 0.01 s). Band: the paper's, "
             "abs(delta - delta_0) <= 0.05 m, abs(alpha), abs(beta) <= 0.01 rad, judged on the "
             "true (noise-free) signals; settle within 120 s; `recovered`: left the band after "
             "settling and came back each time within 10 s (docs/verdicts.md). p95: the 95th "
             "percentile of each true error at every step after the first settling (after "
             "60 s for a run that never settled).", ""]
    for e in res.get("earlier", []):
        lines += [f"Sections {', '.join(e['sections'])}: made earlier with `{e['command']}` "
                  f"on {e['date']}.", ""]
    if res.get("quick"):
        lines += ["**--quick: shortened runs, the numbers mean nothing.**", ""]
    if "lag" in res:
        lines += ["## Fin and thruster lag (robust.toml's vehicle, ideal sensor, no estimator)",
                  ""] + _table(res["lag"]) + [""]
    if "noise_free" in res:
        lines += ["## The estimator without noise (range and bearings only, 10 Hz)", ""]
        lines += _table(res["noise_free"]) + [""]
    if "matrix" in res:
        lines += ["## The vehicle matrix (scenarios/vehicles/, seed 1), robust mode", "",
                  "Each scenario with the estimator, then the same wiring with the raw "
                  "measurements passed through (estimator.mode = 1: held samples, chi = 0).",
                  ""] + _table(res["matrix"]) + [""]
        lines += ["Raw against estimator, p95 of the true errors (ratio raw / estimator; "
                  "above 1: the estimator is better):", "",
                  "| scenario | delta | alpha | beta |", "|---|---|---|---|"]
        by = {r["case"]: r for r in res["matrix"]}
        for name in sorted({c.rsplit(", ", 1)[0] for c in by}):
            a, b = by.get(f"{name}, estimator"), by.get(f"{name}, raw")
            if a and b and a["p95"] and b["p95"]:
                ratios = [(y / x if x else math.inf) for x, y in zip(a["p95"], b["p95"])]
                lines.append(f"| {name} | " + " | ".join(_f(q, ".3g") for q in ratios) + " |")
        lines.append("")
    if "envelope" in res:
        lines += ["## The speed envelope (R11): a 2.5 m/s line", ""] + _table(res["envelope"])
        lines.append("")
    lines += ["Verdict reasons:", ""]
    for sec in SECTIONS:
        for r in res.get(sec, []):
            v = r.get("verdict") or {}
            lines.append(f"* {r['case']}: {v.get('verdict')} ({v.get('reason')})")
    path.write_text("\n".join(lines) + "\n")


def study_summary(kpis: Path) -> str:
    """A study's kpis.csv (scenarios/studies/vehicles.toml) by controller and estimator mode.

    Per controller, with the estimator (mode 0) and with the raw measurements (mode 1): the
    number of cases of each verdict, and over the cases that settled at least once the
    medians of the band exits, the time out of band, the integral of abs(delta - delta_0)
    and the worst excursion in range. Every failed or unsettled case is counted.
    """
    import csv
    import statistics

    rows = list(csv.DictReader(kpis.open()))
    mode_col = "instances.estimator.parameters.mode"
    from orchestrator.auv.verdict import VERDICTS

    verdicts = VERDICTS  # every kind, collided and interrupted too
    out = [f"# Study `vehicles`: by controller and estimator ({len(rows)} cases)", "",
           "From `kpis.csv` (written by `auv-cosim study scenarios/studies/vehicles.toml`); "
           "`python -m benchmarks.vehicles --summarize-study DIR` writes this file. Medians over "
           "the cases that entered the band at least once (their number in brackets).", "",
           "| controller | measurements | cases | " + " | ".join(verdicts)
           + " | band exits | time out of band [s] | IAE of delta [m s] | worst range "
           "excursion [m] |", "|---|---|---|" + "---|" * (len(verdicts) + 4)]

    def med(values: List[float]) -> str:
        return f"{statistics.median(values):.3g} ({len(values)})" if values else "-"

    for ctrl in sorted({r["controller"] for r in rows}):
        for mode, what in (("0", "estimator"), ("1", "raw")):
            sel = [r for r in rows if r["controller"] == ctrl and r[mode_col] == mode]
            if not sel:
                continue
            counts = [sum(r["verdict"] == v for r in sel) for v in verdicts]
            settled = [r for r in sel if r["first_settling_time"]]
            cols = [med([float(r[c]) for r in settled if r[c]])
                    for c in ("band_exits", "time_out_of_band", "iae_delta",
                              "worst_excursion_delta")]
            out.append(f"| `{ctrl}` | {what} | {len(sel)} | "
                       + " | ".join(str(c) for c in counts) + " | " + " | ".join(cols) + " |")
    out.append("")
    return "\n".join(out)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns 0."""
    ap = results_parser("python -m benchmarks.vehicles", __doc__, SECTIONS)
    ap.add_argument("--summarize-study", metavar="DIR",
                    help="only write DIR/summary.md from the study's DIR/kpis.csv")
    args = ap.parse_args(argv)
    if args.summarize_study:
        target = Path(args.summarize_study) / "summary.md"
        target.write_text(study_summary(Path(args.summarize_study) / "kpis.csv"))
        print(f"wrote {target}")
        return 0
    fmu_dir, out, res = prepare(args, "python -m benchmarks.vehicles")
    for sec in args.only or SECTIONS:
        res[sec] = {"lag": lag, "noise_free": noise_free, "matrix": matrix,
                    "envelope": envelope}[sec](fmu_dir, args.quick)
    if args.only:  # keep the sections not rerun, with their command
        res = keep_earlier(res, out / "vehicles.json", SECTIONS)
    (out / "vehicles.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    write_markdown(res, out / "vehicles.md")
    print(f"wrote {out / 'vehicles.json'} and {out / 'vehicles.md'}")
    return 0



if __name__ == "__main__":
    raise SystemExit(main())
