"""Robust-mode results (issue #8): acceptance runs, the reversal case, variants, ablation.

``python -m benchmarks.robust [--quick] [--only SECTION ...] [--out DIR]`` runs the cases
through the FMUs (the project's master, as ``auv-cosim run`` does) and writes
``DIR/robust.json`` and ``DIR/robust.md`` (default ``benchmarks/results/``) plus figures in
``DIR/figures/``. Every figure in the tables is measured at every communication point (the
run's streaming metrics and :class:`Peaks` below), not from the recorded rows.

Sections:

1. ``acceptance``: scenarios/robust.toml (3000 s) at h = 0.001 ... 0.05 s: verdict, settling
   time, max error after settling, max |theta|, max |tau| against the limits, and the change
   of every adaptive gain (lambda_hat, k_hat) and of each network's weight norm over the last
   1000 s.
2. ``reversal``: scenarios/robust-reversal.toml (3000 s): the band actually held in each
   half-period between reversals of the target's motion through the water, and a figure.
3. ``variants``: the other robust-*.toml scenarios (600 s, settle within 120 s).
5. ``paper_variants``: the paper mode on the variants of scenarios/paper.toml that fail on a
   vehicle (issue #8): actuator limits, lag, a long run, small steps; their verdicts.
6. ``network``: f_hat against the true f of (22) (direct loop), with a figure.
4. ``ablation``: the paper's case (scenarios/paper.toml, 600 s, no limits) with the paper mode
   and the robust mode, network on/off, adaptation on/off: settling time, IAE, control
   energy, max error after settling.

``--quick`` shortens every run (for a smoke test of the harness; its numbers mean nothing).
"""

from __future__ import annotations

import json
import logging
import math
import tempfile
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from benchmarks.harness import ROOT, keep_earlier, prepare, results_parser, run_to_summary
from orchestrator.core.master import Master
from orchestrator.core.observer import Observer
from orchestrator.core.scenario import load_scenario
from orchestrator.core.system import System
from orchestrator.run import run_scenario

SCEN = ROOT / "scenarios"
STEPS = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.05)
GAINS = tuple(f"controller.{g}_{i}" for g in ("lambda_hat", "k_hat", "W_norm")
              for i in ("u", "q", "r"))
REVERSAL_PERIOD = math.pi / 0.01          # s: cos(0.01 t) changes sign every pi/0.01 s
FIRST_REVERSAL = 0.5 * REVERSAL_PERIOD    # s: the first sign change, t = 157.08 s
SECTIONS = ("acceptance", "reversal", "variants", "ablation", "ablation_vehicle", "network",
            "paper_variants")
M_II = {"u": 83.7 + 6.76, "q": 22.27 + 27.84, "r": 22.16 + 27.04}  # m11, m55, m66 of Table 1

log = logging.getLogger("benchmarks.robust")


class Peaks(Observer):
    """Every-step extremes for the robust-mode criteria.

    Tracks max |plant.theta|, max |controller.tau_*| and, per time window, the max of each
    |tracking error| and the fraction of points inside the band; and samples the adaptive gains
    at given times.

    Parameters
    ----------
    windows : sequence of (t_start, t_end)
        Windows [s] of the per-window statistics.
    gain_times : sequence of float
        Times [s] at which the adaptive gains are sampled (nearest point at or after).
    delta_0 : float
        Stand-off range [m].
    band : three floats
        |delta - delta_0| [m], |alpha|, |beta| [rad].
    """

    SIGNALS = ("target.delta_true", "target.alpha_true", "target.beta_true")
    TAUS = ("controller.tau_u", "controller.tau_q", "controller.tau_r")

    def __init__(self, windows: Sequence[Tuple[float, float]] = (),
                 gain_times: Sequence[float] = (), delta_0: float = 4.0,
                 band: Sequence[float] = (0.05, 0.01, 0.01)) -> None:
        self.windows = list(windows)
        self.win = [{"max": [0.0, 0.0, 0.0], "inside": 0, "n": 0, "theta": 0.0}
                    for _ in self.windows]
        self.gain_times = sorted(gain_times)
        self.gains: Dict[float, Dict[str, float]] = {}
        self.delta_0, self.band = delta_0, tuple(band)
        self.theta_max = 0.0
        self.theta_max_time = 0.0
        self.tau_max = [0.0, 0.0, 0.0]
        self.gain_cols: List[str] = []

    def columns_every_step(self) -> Sequence[str]:
        """The signals read at every point."""
        return ("plant.theta",) + self.SIGNALS + self.TAUS + tuple(self.gain_cols)

    def start(self, system: System, columns: Sequence[str]) -> None:
        """Find which adaptive gains the controller outputs."""
        self.gain_cols = [c for c in GAINS if c in columns]

    def observe(self, k: int, t: float, master: Master) -> None:
        """Update the extremes with point k."""
        value = master.value
        th = abs(value("plant.theta"))
        if th > self.theta_max:
            self.theta_max, self.theta_max_time = th, t
        for j, c in enumerate(self.TAUS):
            self.tau_max[j] = max(self.tau_max[j], abs(value(c)))
        if self.windows:
            e = (abs(value(self.SIGNALS[0]) - self.delta_0), abs(value(self.SIGNALS[1])),
                 abs(value(self.SIGNALS[2])))
            inside = all(x <= b for x, b in zip(e, self.band))
            for (a, b), w in zip(self.windows, self.win):
                if a <= t < b:
                    w["max"] = [max(m, x) for m, x in zip(w["max"], e)]
                    w["inside"] += inside
                    w["n"] += 1
                    w["theta"] = max(w["theta"], th)
        while self.gain_times and t >= self.gain_times[0] - 1e-9:
            self.gains[self.gain_times.pop(0)] = {c: value(c) for c in self.gain_cols}

    def window_table(self) -> List[Dict[str, Any]]:
        """Per window: its times, the max of each |error|, the fraction inside the band."""
        out = []
        for (a, b), w in zip(self.windows, self.win):
            if w["n"]:
                out.append({"from": a, "to": b, "max_abs_delta_err": w["max"][0],
                            "max_abs_alpha": w["max"][1], "max_abs_beta": w["max"][2],
                            "fraction_in_band": w["inside"] / w["n"],
                            "max_abs_theta_deg": math.degrees(w["theta"])})
        return out


def _run(path: Path, fmu_dir: Path, overrides: Dict[str, Any], params: Dict[str, Dict[str, Any]],
         peaks: Peaks, verdict: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    scenario = load_scenario(path, overrides)
    for inst, values in params.items():
        scenario.instances[inst].parameters.update(values)
    if verdict:
        from dataclasses import replace
        scenario.tables["verdict"] = replace(scenario.tables["verdict"], **verdict)
    summary, wall = run_to_summary(scenario, fmu_dir, [peaks], path.name, log)
    m = summary.get("metrics") or {}
    row = {"scenario": path.stem, "step": scenario.step, "stop": scenario.stop,
           "status": summary["status"], "verdict": summary.get("verdict"),
           "settling_time": m.get("settling_time"),
           "max_after_settling": m.get("max_after_settling"), "iae": m.get("iae"),
           "energy": {k: v.get("energy") for k, v in (m.get("controls") or {}).items()},
           "max_abs_theta_deg": math.degrees(peaks.theta_max),
           "max_abs_theta_time": peaks.theta_max_time,
           "max_abs_tau": dict(zip(("tau_u", "tau_q", "tau_r"), peaks.tau_max)),
           "wall_time": wall}
    return row


def _gain_change(peaks: Peaks, t_a: float, t_b: float) -> Dict[str, Dict[str, float]]:
    a, b = peaks.gains.get(t_a), peaks.gains.get(t_b)
    if not a or not b:
        return {}
    return {c.split(".", 1)[1]: {"at_start": a[c], "at_end": b[c],
                                 "relative_change": abs(b[c] - a[c]) / max(abs(b[c]), 1e-300)}
            for c in a}


def acceptance(fmu_dir: Path, quick: bool) -> List[Dict[str, Any]]:
    """scenarios/robust.toml at every step of :data:`STEPS`."""
    rows = []
    stop = 200.0 if quick else 3000.0
    for h in ((0.01, 0.05) if quick else STEPS):
        t_a, t_b = stop - (100.0 if quick else 1000.0), stop
        peaks = Peaks(gain_times=(t_a, t_b))
        row = _run(SCEN / "robust.toml", fmu_dir, {"step": h, "stop": stop}, {}, peaks)
        row["gain_change_last_1000s"] = _gain_change(peaks, t_a, t_b)
        rows.append(row)
        log.info("acceptance h=%g: %s", h, row["verdict"])
    return rows


def reversal(fmu_dir: Path, quick: bool, fig_dir: Path) -> Dict[str, Any]:
    """scenarios/robust-reversal.toml: the band held between reversals, with a figure."""
    stop = 400.0 if quick else 3000.0
    edges = [0.0] + [FIRST_REVERSAL + k * REVERSAL_PERIOD
                     for k in range(int(stop / REVERSAL_PERIOD) + 2)
                     if FIRST_REVERSAL + k * REVERSAL_PERIOD < stop] + [stop + 1e-9]
    windows = list(zip(edges[:-1], edges[1:]))
    peaks = Peaks(windows=windows, gain_times=(stop - min(1000.0, stop / 2), stop))
    path = SCEN / "robust-reversal.toml"
    scenario = load_scenario(path, {"stop": stop})
    with tempfile.TemporaryDirectory() as tmp:
        out = run_scenario(scenario, Path(tmp), fmu_dir, progress=False, figures=False,
                           observers=[peaks])
        _reversal_figure(Path(tmp), fig_dir / "robust_reversal.png", edges[1:-1])
    m = out.summary["metrics"]
    return {"scenario": path.stem, "stop": stop, "status": out.summary["status"],
            "verdict": out.summary["verdict"], "reversal_times": edges[1:-1],
            "windows": peaks.window_table(),
            "max_abs_theta_deg": math.degrees(peaks.theta_max),
            "max_abs_tau": dict(zip(("tau_u", "tau_q", "tau_r"), peaks.tau_max)),
            "min_range": m.get("min_range"),
            "gain_change_last_1000s": _gain_change(peaks, *sorted(peaks.gains))
            if len(peaks.gains) == 2 else {}}


def _reversal_figure(out_dir: Path, png: Path, reversals: Sequence[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.auv.plots import load_results

    d = load_results(out_dir)
    t = d["time"]
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    series = [("target.delta_true", 4.0, 0.05, "|delta - delta_0| [m]"),
              ("target.alpha_true", 0.0, 0.01, "|alpha| [rad]"),
              ("target.beta_true", 0.0, 0.01, "|beta| [rad]")]
    for ax, (col, ref, band, label) in zip(axes, series):
        ax.semilogy(t, abs(d[col] - ref) + 1e-12, lw=0.7)
        ax.axhline(band, color="r", ls="--", lw=0.8, label="paper's band")
        ax.set_ylabel(label)
        ax.set_ylim(1e-7, 10.0)
    axes[3].plot(t, [math.degrees(x) for x in d["plant.theta"]], lw=0.8, label="theta")
    axes[3].plot(t, d["plant.u_r"] * 50.0, lw=0.8, label="u_r x 50 [m/s]")
    axes[3].axhline(60.0, color="r", ls="--", lw=0.8)
    axes[3].axhline(-60.0, color="r", ls="--", lw=0.8)
    axes[3].set_ylabel("theta [deg]")
    axes[3].legend(loc="upper right", fontsize=8)
    for ax in axes:
        for tr in reversals:
            ax.axvline(tr, color="k", lw=0.5, alpha=0.5)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("robust-reversal.toml: errors (log scale), pitch and surge through the "
                      "water; vertical lines: reversals of the target's motion through the water",
                      fontsize=9)
    axes[3].set_xlabel("t [s]")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def variants(fmu_dir: Path, quick: bool) -> List[Dict[str, Any]]:
    """The other robust-*.toml scenarios, judged with settle_within = 120 s."""
    rows = []
    for path in sorted(SCEN.glob("robust-*.toml")):
        if path.stem == "robust-reversal":
            continue
        if load_scenario(path).instances["controller"].fmu != "AntsmcController":
            continue  # the baselines' own scenarios (docs/baselines.md)
        peaks = Peaks()
        row = _run(path, fmu_dir, {"stop": 150.0} if quick else {}, {}, peaks,
                   verdict={"settle_within": 120.0})
        rows.append(row)
        log.info("variant %s: %s", path.stem, row["verdict"])
    return rows


ABLATION = (
    ("paper", {"mode": 0}),
    ("paper, no network", {"mode": 0, "nn_enabled": False}),
    ("paper, no adaptation", {"mode": 0, "adaptation_enabled": False}),
    ("paper, neither", {"mode": 0, "nn_enabled": False, "adaptation_enabled": False}),
    ("robust", {"mode": 1}),
    ("robust, no network", {"mode": 1, "nn_enabled": False}),
    ("robust, no adaptation", {"mode": 1, "adaptation_enabled": False}),
    ("robust, neither", {"mode": 1, "nn_enabled": False, "adaptation_enabled": False}),
)


def ablation(fmu_dir: Path, quick: bool, path: Path = SCEN / "paper.toml",
             configurations: Sequence[Tuple[str, Dict[str, Any]]] = ABLATION,
             stop: Optional[float] = None) -> List[Dict[str, Any]]:
    """A scenario (default the paper's case) with each controller configuration."""
    rows = []
    for label, params in configurations:
        peaks = Peaks()
        ov = {"stop": 100.0} if quick else ({"stop": stop} if stop else {})
        row = _run(path, fmu_dir, ov, {"controller": params}, peaks)
        row["configuration"] = label
        rows.append(row)
        log.info("ablation %s: %s", label, row["verdict"])
    return rows


def direct_columns(path: Path, stop: float, controller: Optional[Dict[str, Any]] = None
                   ) -> Dict[str, Any]:
    """Every-step columns of the direct in-process loop (numpy arrays) for a scenario."""
    import numpy as np

    from orchestrator.auv.direct import run_direct

    sc = load_scenario(path, {"stop": stop})
    sc.record_every = 1
    sc.instances["controller"].parameters.update(controller or {})
    res = run_direct(sc)
    d = np.frombuffer(res.data, dtype=float).reshape(-1, len(res.columns))
    return {c: d[:, i] for i, c in enumerate(res.columns)}


def true_f(d: Dict[str, Any], channel: str) -> Any:
    """The true f_i of (22)-(23) that f_hat_i estimates, from every-step columns.

    From the channel's equation m_ii i_dot = tau_i,applied - f_i + m_ii i_cf_dot (the form
    (22) takes with the control law (41)): f_i = tau_i,applied - m_ii (i_dot - i_cf_dot), with
    i the over-ground velocity the controller sees and i_dot by central differences (error
    O(h^2): below 1e-3 N at h = 0.01 s for these smooth signals). Uses the *plant's* inertia
    m_ii (Table 1), which is what the controller assumes as M_i.
    """
    import numpy as np

    x = d[f"plant.{channel}"]
    xd = np.gradient(x, d["time"])
    return d[f"plant.tau_{channel}_act"] - M_II[channel] * (xd - d[f"controller.{channel}_cf_dot"])


def network(quick: bool, fig_dir: Path) -> Dict[str, Any]:
    """f_hat against the true f (robust.toml, robust mode; paper.toml, both modes), a figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    stop = 100.0 if quick else 300.0
    cases = (("robust.toml, robust mode", SCEN / "robust.toml", {}),
             ("paper.toml, paper mode", SCEN / "paper.toml", {}),
             ("paper.toml, robust mode", SCEN / "paper.toml", {"mode": 1}))
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    out = []
    for row, (label, path, ctrl) in zip(axes, cases):
        d = direct_columns(path, stop, ctrl)
        t = d["time"]
        m = t >= stop / 3
        rec = {"case": label, "from": float(t[m][0])}
        for ax, ch in zip(row, ("u", "q")):
            f, fh = true_f(d, ch), d[f"controller.f_hat_{ch}"]
            rec[ch] = {"rms_f": float(np.sqrt(np.mean(f[m] ** 2))),
                       "rms_f_minus_f_hat": float(np.sqrt(np.mean((f[m] - fh[m]) ** 2)))}
            ax.plot(t, f, lw=0.8, label=f"true f_{ch}")
            ax.plot(t, fh, lw=0.8, label=f"f_hat_{ch}")
            ax.set_title(f"{label}: channel {ch}", fontsize=9)
            ax.set_ylim(-40, 40)
            ax.legend(fontsize=8, loc="upper right")
        out.append(rec)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    fig_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(fig_dir / "robust_fhat.png", dpi=110)
    plt.close(fig)
    return {"stop": stop, "cases": out}


PAPER_VARIANTS = (
    ("limits 100 N / 50 N m", {}, {"tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0}),
    ("limits and T_act = 0.2 s", {}, {"tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0,
                                      "T_act": 0.2}),
    ("T_act = 0.2 s", {}, {"T_act": 0.2}),
    ("stop = 3000 s", {"stop": 3000.0}, {}),
    ("step = 0.0025 s", {"step": 0.0025}, {}),
)


def paper_variants(fmu_dir: Path, quick: bool) -> List[Dict[str, Any]]:
    """scenarios/paper.toml (paper mode) with the changes of :data:`PAPER_VARIANTS`."""
    rows = []
    for label, overrides, plant in PAPER_VARIANTS:
        peaks = Peaks()
        ov = dict(overrides)
        if quick:
            ov["stop"] = 50.0
        row = _run(SCEN / "paper.toml", fmu_dir, ov, {"plant": plant}, peaks)
        row["configuration"] = label
        rows.append(row)
        log.info("paper variant %s: %s", label, row["verdict"])
    return rows


def _f(x: Any, fmt: str = ".3g") -> str:
    return "-" if x is None else format(x, fmt)


def _verdict(v: Optional[Dict[str, Any]]) -> str:
    return "-" if not v else v["verdict"]


def write_markdown(res: Dict[str, Any], path: Path) -> None:
    """The tables of ``res`` as Markdown."""
    lines = [f"# Robust-mode results ({res['date']}, {res['host']})", "",
             f"Command: `{res['command']}`. Every figure is measured at every communication "
             "point. Band: |delta - delta_0| <= 0.05 m, |alpha|, |beta| <= 0.01 rad.", ""]
    for e in res.get("earlier", []):
        if e.get("sections"):
            lines += [f"Sections {', '.join(e['sections'])}: from `{e['command']}` "
                      f"({e['date']}).", ""]
    if "acceptance" in res:
        lines += ["## scenarios/robust.toml (3000 s) at each step", "",
                  "| h [s] | verdict | settled [s] | max after settling: delta-delta_0 [m], "
                  "alpha, beta [rad] | max abs(theta) [deg] | max abs(tau_u, tau_q, tau_r) | "
                  "largest relative change of lambda_hat, k_hat over the last 1000 s | "
                  "wall [s] |", "|---|---|---|---|---|---|---|---|"]
        for r in res["acceptance"]:
            ms = r["max_after_settling"] or {}
            gc = r.get("gain_change_last_1000s") or {}
            gains = [v["relative_change"] for k, v in gc.items() if not k.startswith("W_norm")]
            lines.append(
                f"| {r['step']:g} | {_verdict(r['verdict'])} | {_f(r['settling_time'], '.2f')} "
                f"| {_f(ms.get('delta_minus_delta0'))}, {_f(ms.get('alpha'))}, "
                f"{_f(ms.get('beta'))} | {r['max_abs_theta_deg']:.1f} | "
                + ", ".join(f"{v:.4g}" for v in r["max_abs_tau"].values())
                + f" | {_f(max(gains) if gains else None, '.2%')} | {r['wall_time']:.0f} |")
        lines += ["", "Adaptive gains and network weight norms at t = 2000 s and 3000 s "
                  "(h = 0.01 s):"]
        for r in res["acceptance"]:
            if abs(r["step"] - 0.01) < 1e-12:
                for k, v in (r.get("gain_change_last_1000s") or {}).items():
                    lines.append(f"- {k}: {v['at_start']:.4g} -> {v['at_end']:.4g}")
        lines.append("")
    if "reversal" in res:
        r = res["reversal"]
        lines += ["## scenarios/robust-reversal.toml (3000 s): band held between reversals", "",
                  f"Verdict: {_verdict(r['verdict'])} ({(r['verdict'] or {}).get('reason')}); "
                  f"max abs(theta) {r['max_abs_theta_deg']:.1f} deg; max abs(tau) "
                  + ", ".join(f"{v:.4g}" for v in r["max_abs_tau"].values())
                  + f"; min range {_f(r['min_range'])} m.", "",
                  "| from [s] | to [s] | max abs(delta-delta_0) [m] | max abs(alpha) [rad] | "
                  "max abs(beta) [rad] | time in band | max abs(theta) [deg] |",
                  "|---|---|---|---|---|---|---|"]
        for w in r["windows"]:
            lines.append(f"| {w['from']:.1f} | {w['to']:.1f} | {w['max_abs_delta_err']:.3g} | "
                         f"{w['max_abs_alpha']:.3g} | {w['max_abs_beta']:.3g} | "
                         f"{w['fraction_in_band']:.1%} | {w['max_abs_theta_deg']:.1f} |")
        lines += ["", "![reversal](figures/robust_reversal.png)", ""]
    if "variants" in res:
        lines += ["## Variants (600 s, settle within 120 s)", "",
                  "| scenario | verdict | settled [s] | max after settling: delta-delta_0 [m], "
                  "alpha, beta [rad] | max abs(theta) [deg] | max abs(tau_u, tau_q, tau_r) |",
                  "|---|---|---|---|---|---|"]
        for r in res["variants"]:
            ms = r["max_after_settling"] or {}
            lines.append(
                f"| {r['scenario']} | {_verdict(r['verdict'])} | "
                f"{_f(r['settling_time'], '.2f')} | {_f(ms.get('delta_minus_delta0'))}, "
                f"{_f(ms.get('alpha'))}, {_f(ms.get('beta'))} | {r['max_abs_theta_deg']:.1f} | "
                + ", ".join(f"{v:.4g}" for v in r["max_abs_tau"].values()) + " |")
        lines.append("")
    for key, title in (("ablation", "## Ablation on the paper's case (scenarios/paper.toml, "
                        "600 s, no limits)"),
                       ("ablation_vehicle", "## Ablation of the robust mode on the vehicle "
                        "(scenarios/robust.toml, 600 s)")):
        if key not in res:
            continue
        lines += [title, "",
                  "| configuration | verdict | settled [s] | IAE delta, alpha, beta | energy "
                  "tau_u [N2 s] | max after settling: delta-delta_0 [m], alpha, beta [rad] | "
                  "max abs(theta) [deg] |", "|---|---|---|---|---|---|---|"]
        for r in res[key]:
            ms, iae = r["max_after_settling"] or {}, r["iae"] or {}
            lines.append(
                f"| {r['configuration']} | {_verdict(r['verdict'])} | "
                f"{_f(r['settling_time'], '.2f')} | {_f(iae.get('delta_minus_delta0'))}, "
                f"{_f(iae.get('alpha'))}, {_f(iae.get('beta'))} | "
                f"{_f(r['energy'].get('tau_u'))} | {_f(ms.get('delta_minus_delta0'))}, "
                f"{_f(ms.get('alpha'))}, {_f(ms.get('beta'))} | {r['max_abs_theta_deg']:.1f} |")
        lines.append("")
    if "paper_variants" in res:
        lines += ["## The paper mode on a vehicle (scenarios/paper.toml with one change)", "",
                  "| change | status | verdict | reason | max abs(theta) [deg] | max abs(tau_u, "
                  "tau_q, tau_r) commanded |", "|---|---|---|---|---|---|"]
        for r in res["paper_variants"]:
            v = r["verdict"] or {}
            reason = str(v.get("reason", "-")).replace("|", "/")
            if len(reason) > 160:
                reason = reason[:157] + "..."
            lines.append(f"| {r['configuration']} | {r['status']} | {_verdict(v)} | {reason} | "
                         f"{r['max_abs_theta_deg']:.1f} | "
                         + ", ".join(f"{x:.3g}" for x in r["max_abs_tau"].values()) + " |")
        lines.append("")
    if "network" in res:
        lines += ["## What the network estimates (direct loop, every step)", "",
                  "RMS of the true f_i of (22) and of f_i - f_hat_i after the first third of "
                  f"{res['network']['stop']:g} s (benchmarks.robust.true_f).", "",
                  "| case | f_u: rms f, rms (f - f_hat) [N] | f_q: rms f, rms (f - f_hat) [N m] |",
                  "|---|---|---|"]
        for c in res["network"]["cases"]:
            lines.append(f"| {c['case']} | {c['u']['rms_f']:.3g}, "
                         f"{c['u']['rms_f_minus_f_hat']:.3g} | {c['q']['rms_f']:.3g}, "
                         f"{c['q']['rms_f_minus_f_hat']:.3g} |")
        lines += ["", "![f_hat against f](figures/robust_fhat.png)", ""]
    path.write_text("\n".join(lines) + "\n")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns 0."""
    args = results_parser("python -m benchmarks.robust", __doc__, SECTIONS).parse_args(argv)
    fmu_dir, out, res = prepare(args, "python -m benchmarks.robust")
    todo = args.only or SECTIONS
    if "acceptance" in todo:
        res["acceptance"] = acceptance(fmu_dir, args.quick)
    if "reversal" in todo:
        res["reversal"] = reversal(fmu_dir, args.quick, out / "figures")
    if "variants" in todo:
        res["variants"] = variants(fmu_dir, args.quick)
    if "ablation" in todo:
        res["ablation"] = ablation(fmu_dir, args.quick)
    if "ablation_vehicle" in todo:
        res["ablation_vehicle"] = ablation(fmu_dir, args.quick, SCEN / "robust.toml",
                                           ABLATION[4:], stop=600.0)
    if "network" in todo:
        res["network"] = network(args.quick, out / "figures")
    if "paper_variants" in todo:
        res["paper_variants"] = paper_variants(fmu_dir, args.quick)
    if args.only:  # keep the sections not rerun
        res = keep_earlier(res, out / "robust.json", SECTIONS)
    (out / "robust.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    write_markdown(res, out / "robust.md")
    print(f"wrote {out / 'robust.json'} and {out / 'robust.md'}")
    return 0



if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
