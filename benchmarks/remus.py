"""The REMUS 100 scenarios (issue #29, part 4, and a first look at part 5), row by row.

Every row is a closed-loop run through the FMUs with the project's master (what ``auv-cosim
run`` does) of a scenario of scenarios/remus/ (``benchmarks/make_remus_scenarios.py``): the
``Remus100Plant`` behind the ``ControlAllocation``, the controller told the REMUS's facts
(``components/remus_facts.py``), 600 s. Sections:

* **robust**: the ANTSMC robust mode, as the files have it, on all eight scenarios;
* **baselines**: PID and SMC through the same allocation, the study's way
  (scenarios/studies/vehicles.toml): their FMUs' tuned inner loops and what they are told of
  the vehicle (``CARRY``: the facts the files declare, the inertias M_u, M_q, M_r included);
* **diagnostics**: the robust mode on variants that test an explanation of a row that is not
  met (not a configuration: docs/remus-scenarios.md): the inner loops' gain floors set to
  (R10'')'s M tan(phi_lag) / T_act (k_max scaled alike) on the sensor A rows whose share is
  above 1.3, and on the waypoints no backing (u_c_min = the allocation's u_min, 0.3 m/s).

Per row: verdict and reason, the true p95 after settling, ``control_share`` (sensor A rows),
the min range, the max |phi| (roll) and |theta| over the recorded rows (results.csv every
0.1 s: summary.json has no roll KPI), and the share of the time the allocation flags a limit
(``allocation.saturated`` != 0) after 120 s. The acceptance of issue #29 (checks per row):

* robust, ideal sensor: ``tracked`` on ``line`` and ``paper``; ``recovered`` or better on
  ``helix`` and ``waypoints``;
* robust, sensor A + estimator: ``control_share`` <= 1.3 per channel where the ideal-sensor
  run of the same target is ``tracked``;
* every row: not ``singular``, not ``diverged``.

Run: ``python -m benchmarks.remus [--quick] [--only SECTION ...] [--workers 2]`` (about 10 min
with 2 workers; ``--report`` rewrites remus.md from remus.json; ``--quick`` 30 s runs, a
smoke test whose numbers mean nothing); written to benchmarks/results/remus.{json,md}.
``--summarize-study DIR`` writes DIR/summary.md from the REMUS study's kpis.csv
(``auv-cosim study scenarios/studies/remus.toml --out DIR``; committed in
benchmarks/results/remus-study/).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import tomllib

from benchmarks.harness import (
    ROOT,
    keep_earlier,
    prepare,
    results_parser,
    run_in_folder,
    with_changes,
)

LOG = logging.getLogger("benchmarks.remus")
SCEN = ROOT / "scenarios" / "remus"
SECTIONS = ("robust", "baselines", "diagnostics")
TARGETS = ("paper", "line", "helix", "waypoints")
MUST_TRACK = ("paper", "line")         # ideal sensor: "tracked"
MAY_RECOVER = ("helix", "waypoints")   # ideal sensor: "recovered" or better
SHARE_A = 1.3                          # sensor A: control_share limit
FAILED = ("singular", "diverged")
JUDGE_FROM = 120.0                     # s: the scenarios' settle_within
CHANNELS = ("delta", "alpha", "beta")
ERRORS = ("delta_minus_delta0", "alpha", "beta")
#: what a baseline is told of the vehicle: scenarios/studies/vehicles.toml's carry and the
#: inertias its loops are scaled by
CARRY = ("delta_0", "kappa_u", "kappa_q", "kappa_r", "tau_u_max", "tau_q_max", "tau_r_max",
         "T_act", "T_meas", "T_delay", "X_u", "X_uu", "M_u", "M_q", "M_r")
#: m/s: the speeds of the turn at full rudder (``steady_turn``)
TURN_SPEEDS = (1.0, 1.5)
BASELINES = {"PID": "PidController", "SMC": "SmcController"}


def scenario_names() -> List[str]:
    """The scenarios of scenarios/remus/ (ideal, then sensor A, target by target)."""
    return [n + s for n in TARGETS for s in ("", "-sensor-a")]


def cases(sections: List[str]) -> List[Dict[str, Any]]:
    """The rows of the chosen sections."""
    out: List[Dict[str, Any]] = []
    for name in scenario_names():
        if "robust" in sections:
            out.append({"label": f"{name}, robust", "scenario": name, "section": "robust",
                        "controller": None})
        if "baselines" in sections:
            for label, fmu in BASELINES.items():
                out.append({"label": f"{name}, {label}", "scenario": name,
                            "section": "baselines", "controller": fmu})
    if "diagnostics" in sections:
        from components.controller import make_controller_params
        from components.remus_facts import derived
        d = derived()
        default = make_controller_params()
        floors: Dict[str, float] = {}
        for i in ("u", "q", "r"):   # k_max scaled as (R10'') scales it: the default ratio
            k = d[f"floor_k_min_{i}"]
            ratio = getattr(default, f"k_max_{i}") / getattr(default, f"k_min_{i}")
            floors[f"controller.k_min_{i}"] = k
            floors[f"controller.k_max_{i}"] = k * ratio
        for name in ("paper-sensor-a", "helix-sensor-a"):
            out.append({"label": f"{name}, robust, k_min at (R10'')", "scenario": name,
                        "section": "diagnostics", "controller": None, "change": floors})
        out.append({"label": "waypoints, robust, u_c_min = 0.3 m/s", "scenario": "waypoints",
                    "section": "diagnostics", "controller": None,
                    "change": {"controller.u_c_min": 0.3}})
    return out


def scenario_data(c: Dict[str, Any], quick: bool) -> Tuple[Dict[str, Any], Path, str]:
    """The parsed TOML of row ``c``'s scenario, with its controller swapped if it says so."""
    path = SCEN / f"{c['scenario']}.toml"
    text = path.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    with_changes(data, c.get("change") or {}, c["controller"], CARRY)
    if quick:
        data.setdefault("simulation", {})["stop"] = 30.0
    return data, path, text


def _max_abs(cols: Dict[str, Any], name: str) -> Optional[float]:
    """The largest |column| over the recorded rows (None: not recorded or not finite)."""
    if name not in cols:
        return None
    a = np.abs(np.asarray(cols[name], dtype=float))
    return float(np.max(a)) if a.size and np.all(np.isfinite(a)) else None


def run_case(c: Dict[str, Any], fmu_dir: str, quick: bool, judge_from: float
             ) -> Dict[str, Any]:
    """Run row ``c`` through the FMUs; what its acceptance and the report need (JSON-ready)."""
    from orchestrator.auv.plots import load_results
    from orchestrator.core.scenario import parse_scenario

    data, path, text = scenario_data(c, quick)
    sc = parse_scenario(data, path, text)
    with run_in_folder(sc, Path(fmu_dir), (), c["label"], LOG) as (summary, wall, tmp):
        try:
            cols = load_results(tmp)
        except (OSError, ValueError):
            cols = {}
    sat_share: Optional[float] = None
    if "allocation.saturated" in cols and "time" in cols:
        t = np.asarray(cols["time"])
        after = t >= judge_from - 1e-9
        flags = np.asarray(cols["allocation.saturated"])[after]
        sat_share = float(np.mean(flags != 0)) if flags.size else None
    metrics = summary.get("metrics") or {}
    verdict = summary.get("verdict") or {}
    return {**c, "wall": wall, "status": summary.get("status"),
            "verdict": verdict.get("verdict"), "reason": verdict.get("reason"),
            "settling_time": metrics.get("settling_time"),
            "p95_after_settling": metrics.get("tracking_p95_after_settling"),
            "control_share": metrics.get("control_share"),
            "min_range": metrics.get("min_range"),
            "max_abs_phi": _max_abs(cols, "plant.phi"),
            "max_abs_theta": _max_abs(cols, "plant.theta"),
            "saturated_share": sat_share}


def steady_turn(U: float, T: float = 120.0, h: float = 0.02) -> Dict[str, float]:
    """The REMUS's turn at full rudder from straight cruise at ``U`` [m/s], the pure model.

    The plant (:class:`components.remus100.Remus100Model`, defaults, no current) starts
    straight at u = U with the propeller at the speed the allocation gives for the straight
    drag at U ((V6) fading and (V7) at alpha = 0); the rudder is commanded to +delta_r_max
    at t = 0 (its servo lags 1 s), the rpm held, RK4 at ``h`` for ``T`` s. Returns the rpm,
    the steady yaw rate r and speed over the last 20 s, the radius U / r and the time until
    the heading has turned 90 deg: what a corner of the waypoints asks of the vehicle.
    """
    from components import allocation, remus100

    p = remus100.make_remus_params({"u_0": U})
    model = remus100.Remus100Model(p)
    drag = (0.5 * p.rho * model.S * model.CD_0 * U * U
            + model.d_lin[0] * math.exp(-p.damping_fade * U) * U)
    n = allocation.ControlAllocation().evaluate([drag, 0.0, 0.0, U, 0.0, 0.0, U])[2]
    p = remus100.make_remus_params({"u_0": U, "n_0": n})
    model = remus100.Remus100Model(p)
    x = model.initial_state()
    t, t90, tail = 0.0, None, []
    for k in range(int(round(T / h))):
        x = model.step(t, x, h, (p.delta_r_max, 0.0, n))
        t = (k + 1) * h
        if t90 is None and x[remus100.PSI] >= math.pi / 2:
            t90 = t
        if t > T - 20.0:
            tail.append((x[remus100.R], math.sqrt(x[remus100.U] ** 2 + x[remus100.V] ** 2
                                                   + x[remus100.W] ** 2)))
    r = sum(v[0] for v in tail) / len(tail)
    speed = sum(v[1] for v in tail) / len(tail)
    return {"U": U, "rpm": n, "r": r, "speed": speed, "radius": speed / r, "t_90": t90}


def judge(rows: List[Dict[str, Any]]) -> None:
    """Add ``checks`` (name -> bool) and ``ok`` to every row, in place."""
    ideal = {r["scenario"]: r for r in rows if r["section"] == "robust"
             and not r["scenario"].endswith("-sensor-a")}
    for r in rows:
        checks: Dict[str, bool] = {"not singular or diverged": r["verdict"] not in FAILED
                                   and r["verdict"] is not None}
        name = r["scenario"]
        if r["section"] == "robust":
            if name in MUST_TRACK:
                checks["tracked"] = r["verdict"] == "tracked"
            elif name in MAY_RECOVER:
                checks["recovered or better"] = r["verdict"] in ("tracked", "recovered")
            elif name.endswith("-sensor-a"):
                ref = ideal.get(name[: -len("-sensor-a")])
                if ref is not None and ref["verdict"] == "tracked":
                    share = r.get("control_share") or {}
                    checks[f"share <= {SHARE_A}"] = all(
                        share.get(ch) is not None and share[ch] <= SHARE_A for ch in CHANNELS)
        r["checks"] = checks
        r["ok"] = all(checks.values())


def _f(x: Any, fmt: str = ".3g") -> str:
    return "" if x is None else format(x, fmt)


def _triple(d: Optional[Dict[str, Any]], keys: Tuple[str, ...]) -> str:
    d = d or {}
    return " / ".join(_f(d.get(k)) for k in keys)


def markdown(res: Dict[str, Any]) -> str:
    """The results as a Markdown table per section."""
    lines = ["# The REMUS 100 scenarios (issue #29): ANTSMC robust, PID and SMC through the "
             "allocation", "",
             f"Made with `{res['command']}` on {res['date']} ({res['host']}), through the FMUs "
             "and the project's master, scenarios/remus/ (600 s each). p95: "
             "summary.json's tracking_p95_after_settling (true errors; empty: never settled); "
             "share: control_share per channel (sensor A rows only); max |phi|, |theta|: over "
             "results.csv's rows (0.1 s; summary.json has no roll KPI); sat.: share of the "
             f"time after {res['judge_from']:g} s with an allocation flag (A9) set. Each check "
             "is issue #29's acceptance row.", ""]
    for e in res.get("earlier") or []:
        lines += [f"Sections {', '.join(e.get('sections') or [])}: made with "
                  f"`{e.get('command')}` on {e.get('date')}.", ""]
    if res.get("quick"):
        lines += ["**Quick run (30 s): a smoke test of the harness; the numbers mean nothing.**",
                  ""]
    head = ("| case | verdict | in band for good from [s] | p95 after settling (m / rad / rad) "
            "| share (delta / alpha / beta) | min range [m] | max \\|phi\\| [deg] "
            "| max \\|theta\\| [deg] | sat. | checks |")
    for sec in SECTIONS:
        rows = res.get(sec) or []
        if not rows:
            continue
        lines += [f"## {sec}", "", head, "|" + "---|" * 10]
        for r in rows:
            checks = "; ".join(f"{k}: {'yes' if v else '**no**'}"
                               for k, v in r["checks"].items()) or "-"
            phi = None if r["max_abs_phi"] is None else np.degrees(r["max_abs_phi"])
            theta = None if r["max_abs_theta"] is None else np.degrees(r["max_abs_theta"])
            lines.append(
                f"| {r['label']} | `{r['verdict']}` | {_f(r['settling_time'], '.1f')} "
                f"| {_triple(r['p95_after_settling'], ERRORS)} "
                f"| {_triple(r['control_share'], CHANNELS)} | {_f(r['min_range'])} "
                f"| {_f(phi)} | {_f(theta)} | {_f(r['saturated_share'], '.2f')} | {checks} |")
        lines.append("")
        reasons = [r for r in rows if r["verdict"] != "tracked" and r.get("reason")]
        if reasons:
            lines += ["Reasons (not `tracked`):", ""]
            lines += [f"- {r['label']}: {r['reason']}" for r in reasons]
            lines.append("")
    turns = res.get("turn") or []
    if turns:
        lines += ["## The turn at full rudder (the pure model, `steady_turn`)", "",
                  "| U [m/s] | rpm | steady r [deg/s] | speed in the turn [m/s] | radius [m] "
                  "| 90 deg after [s] |", "|---|---|---|---|---|---|"]
        lines += [f"| {d['U']:g} | {d['rpm']:.0f} | {math.degrees(d['r']):.2f} "
                  f"| {d['speed']:.3f} | {d['radius']:.1f} | {_f(d['t_90'], '.1f')} |"
                  for d in turns]
        lines.append("")
    every = [r for sec in SECTIONS for r in res.get(sec) or []]
    met = sum(1 for r in every if r["ok"])
    lines += [f"Rows meeting every check: {met} of {len(every)}.", ""]
    return "\n".join(lines)


def study_summary(kpis: Path) -> str:
    """summary.md of the REMUS study (scenarios/studies/remus.toml) from its kpis.csv.

    Per controller and scenario: the verdicts over the seeds, the largest control_share per
    channel (sensor A), the largest |phi|; then issue #29's acceptance rows for the robust
    mode, each checked over every seed.
    """
    import csv

    rows = list(csv.DictReader(kpis.open(newline="")))
    out = ["# The REMUS study: what the acceptance of issue #29 asks, case by case", "",
           f"From `{kpis.name}` of `auv-cosim study scenarios/studies/remus.toml` "
           f"({len(rows)} cases); `python -m benchmarks.remus --summarize-study DIR` writes "
           "this file. Shares: the largest over the seeds, per channel (delta / alpha / "
           "beta); |phi|: the largest over the seeds [deg].", "",
           r"| controller | scenario | cases | verdicts | share (max over seeds) | max \|phi\| "
           "[deg] |", "|---|---|---|---|---|---|"]

    def share(sel: List[Dict[str, str]]) -> List[Optional[float]]:
        return [max((float(r[f"control_share_{c}"]) for r in sel if r[f"control_share_{c}"]),
                    default=None) for c in CHANNELS]

    groups: Dict[Tuple[str, str], List[Dict[str, str]]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["scenario"]), []).append(r)
    for (ctrl, scen), sel in sorted(groups.items()):
        counts: Dict[str, int] = {}
        for r in sel:
            counts[r["verdict"] or r["status"]] = counts.get(r["verdict"] or r["status"], 0) + 1
        sh = share(sel)
        phi = max((float(r["max_abs_phi"]) for r in sel if r["max_abs_phi"]), default=None)
        out.append(f"| `{ctrl}` | {scen} | {len(sel)} | "
                   + ", ".join(f"{v} {n}" for v, n in sorted(counts.items())) + " | "
                   + " / ".join("-" if x is None else f"{x:.3g}" for x in sh) + " | "
                   + ("-" if phi is None else f"{math.degrees(phi):.2f}") + " |")
    robust = {scen: sel for (ctrl, scen), sel in groups.items() if ctrl == "antsmc-robust"}
    out += ["", "Issue #29's acceptance for `antsmc-robust` (every seed):", ""]

    def verdicts(name: str) -> List[str]:
        return [r["verdict"] for r in robust.get(f"remus-{name}", [])]

    for name in MUST_TRACK:
        v = verdicts(name)
        out.append(f"- ideal sensor, {name}: `tracked` required; got {', '.join(v)}: "
                   + ("**met**" if v and all(x == "tracked" for x in v) else "**not met**"))
    for name in MAY_RECOVER:
        v = verdicts(name)
        out.append(f"- ideal sensor, {name}: `recovered` or better required; got "
                   f"{', '.join(v)}: " + ("**met**" if v and all(
                       x in ("tracked", "recovered") for x in v) else "**not met**"))
    for name in TARGETS:
        if not all(x == "tracked" for x in verdicts(name)):
            continue
        sh = share(robust.get(f"remus-{name}-sensor-a", []))
        ok = all(x is not None and x <= SHARE_A for x in sh)
        out.append(f"- sensor A, {name}: control_share <= {SHARE_A} per channel required "
                   "(its ideal-sensor run is `tracked`); largest "
                   + " / ".join("-" if x is None else f"{x:.3g}" for x in sh) + ": "
                   + ("**met**" if ok else "**not met**"))
    bad = [r for r in rows if r["verdict"] in FAILED]
    phis = [float(r["max_abs_phi"]) for r in rows if r["max_abs_phi"]]
    out.append(f"- no case `singular` or `diverged`: {len(bad)} such cases: "
               + ("**met**" if not bad else "**not met**"))
    out.append(rf"- max \|phi\| reported for every case: {len(phis)} of {len(rows)}, at most "
               f"{math.degrees(max(phis)):.2f} deg: "
               + ("**met**" if len(phis) == len(rows) else "**not met**"))
    return "\n".join(out) + "\n"


def main(argv: Optional[List[str]] = None) -> int:
    """Run the chosen sections and write the results files."""
    ap: argparse.ArgumentParser = results_parser("python -m benchmarks.remus",
                                                 __doc__.split("\n")[0], SECTIONS)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--report", action="store_true",
                    help="only rewrite remus.md from the results folder's remus.json")
    ap.add_argument("--summarize-study", metavar="DIR",
                    help="only write DIR/summary.md from the REMUS study's DIR/kpis.csv")
    args = ap.parse_args(argv)
    if args.summarize_study:
        target = Path(args.summarize_study) / "summary.md"
        target.write_text(study_summary(Path(args.summarize_study) / "kpis.csv"))
        print(f"wrote {target}")
        return 0
    if args.report:
        res = json.loads((Path(args.out) / "remus.json").read_text())
        (Path(args.out) / "remus.md").write_text(markdown(res))
        return 0
    fmu_dir, out, res = prepare(args, "python -m benchmarks.remus")
    sections = list(args.only or SECTIONS)
    todo = cases(sections)
    res["judge_from"] = JUDGE_FROM
    res["turn"] = [steady_turn(U) for U in TURN_SPEEDS]
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        futures = [pool.submit(run_case, c, str(fmu_dir), args.quick, JUDGE_FROM)
                   for c in todo]
        rows = []
        for c, f in zip(todo, futures):
            rows.append(f.result())
            LOG.info("%s: %s (%.0f s)", c["label"], rows[-1]["verdict"], rows[-1]["wall"])
    judge(rows)
    for sec in sections:
        res[sec] = [r for r in rows if r["section"] == sec]
    old = out / "remus.json"
    res = keep_earlier(res, old, SECTIONS)
    if "robust" not in sections and res.get("robust"):
        judge(res["robust"])
    old.write_text(json.dumps(res, indent=1) + "\n")
    (out / "remus.md").write_text(markdown(res))
    LOG.info("written to %s", out / "remus.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
