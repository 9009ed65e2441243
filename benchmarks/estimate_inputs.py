"""The controller fed the estimator's diagnostics (issue #28): (R10'), (R12), (R13).

``python -m benchmarks.estimate_inputs [--quick] [--only SECTION ...] [--out DIR]`` runs
scenarios/vehicles/sensor-b.toml and sensor-b-lag-0.3.toml (robust mode) through the FMUs
with the project's master, 300 s each, and writes ``DIR/estimate-inputs.json`` and
``DIR/estimate-inputs.md`` (default ``benchmarks/results/``). The scenarios are run with
only some of the connections that feed the estimator's diagnostics to the controller
(:data:`VALID`, :data:`SD`; the bundled files have them all), to see what each
does. Errors are taken on
the true signals from results.csv (record_interval 0.1 s) from 60 s on: the 95th percentile
of |delta_true - delta_0|, |alpha_true|, |beta_true|.

Sections:

1. ``gains``: sensor-b.toml with the guidance gains set explicitly (no new input): what
   slower guidance loops do to the true errors behind the estimator.
2. ``noise``: both scenarios without and with ``estimator.sd_* -> controller.sd_*`` (the
   noise bound (R10') with its defaults, and with ``noise_rate_delta = 0.1``). Needs the
   estimator's ``sd_delta``, ``sd_alpha``, ``sd_beta`` outputs; skipped (and said so in the
   results) when the estimator has none.
3. ``fallback``: sensor-b.toml with ``target.p_dropout = 1`` (one sample arrives) and
   ``estimator.valid -> controller.est_valid``, with the fallback (R12), (R13) and without
   (``fallback = 0``); and sensor-b.toml itself with that connection.

``--quick`` shortens every run to 20 s (a smoke test of the harness; its numbers mean
nothing).
"""

from __future__ import annotations

import json
import logging
import tempfile
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from benchmarks.harness import ROOT, keep_earlier, prepare, results_parser

SCEN = ROOT / "scenarios" / "vehicles"
SECTIONS = ("gains", "noise", "fallback")
STOP = 300.0       # s per run
JUDGED_FROM = 60.0  # s: the p95s are taken from here on
ANCHOR = '  "plant.theta -> controller.theta",\n'
VALID = ('  "estimator.valid -> controller.est_valid",\n',)
SD = ('  "estimator.sd_delta -> controller.sd_delta",\n',
      '  "estimator.sd_alpha -> controller.sd_alpha",\n',
      '  "estimator.sd_beta -> controller.sd_beta",\n')
#: explicit (k_delta, k_alpha = k_beta) of the ``gains`` section; None: (R10)'s
GAINS = (None, (1.5, 2.33), (1.5, 1.17), (0.75, 2.33), (0.375, 1.17))

log = logging.getLogger("benchmarks.estimate_inputs")


def judged_from(stop: float) -> float:
    """When the p95s start [s]: :data:`JUDGED_FROM`, or half a shorter run."""
    return min(JUDGED_FROM, 0.5 * stop)


def wired(name: str, lines: Sequence[str], folder: Path) -> Path:
    """scenarios/vehicles/NAME.toml with only the diagnostic connections ``lines``.

    The bundled files connect all of :data:`VALID` and :data:`SD` (issue #28); they are taken
    out, then ``lines`` added after :data:`ANCHOR`; written to ``folder`` under a name of its
    own per set of lines.
    """
    text = (SCEN / f"{name}.toml").read_text()
    if ANCHOR not in text:
        raise ValueError(f"{name}.toml: no {ANCHOR.strip()} connection to add the lines after")
    for line in VALID + SD:
        text = text.replace(line, "")
    tag = "-".join(line.split(".")[-1].strip().strip('",') for line in lines) or "none"
    path = folder / f"{name}-{tag}.toml"
    path.write_text(text.replace(ANCHOR, ANCHOR + "".join(lines)))
    return path


def measure(path: Path, overrides: Dict[str, Any], stop: float, fmu_dir: Path
            ) -> Dict[str, Any]:
    """One run; the p95s of the true errors, the verdict, and what the fallback did."""
    import numpy as np

    from orchestrator import api

    res = api.run(path, set=overrides, stop=stop, fmu_dir=fmu_dir, build=False)
    c = res.columns
    t = c["time"]
    m = t >= judged_from(stop)
    env = c["controller.envelope"].astype(int)
    hold = (env & 1024) > 0
    out: Dict[str, Any] = {
        "verdict": res.verdict,
        "p95_delta": float(np.percentile(np.abs(c["target.delta_true"][m] - 4.0), 95)),
        "p95_alpha": float(np.percentile(np.abs(c["target.alpha_true"][m]), 95)),
        "p95_beta": float(np.percentile(np.abs(c["target.beta_true"][m]), 95)),
        "hold_share": float(hold.mean()),
        "hold_share_judged": float(hold[m].mean()),
        "noise_share": float(((env & 4096) > 0)[m].mean()),
        "true_range_end": float(c["target.delta_true"][-1]),
        "true_range_max": float(c["target.delta_true"].max()),
        "estimated_range_end": float(c["estimator.delta"][-1]),
        "u_end": float(c["plant.u"][-1]),
        "depth_spread": float(c["plant.zeta"].max() - c["plant.zeta"].min()),
    }
    for name in ("sd_delta", "sd_alpha", "sd_beta"):
        col = c.get(f"estimator.{name}")
        if col is not None:
            out[f"mean_{name}"] = float(col[m].mean())
    return out


def run_gains(stop: float, fmu_dir: Path, folder: Path) -> List[Dict[str, Any]]:
    """Section ``gains``: sensor-b.toml (no diagnostic connection) with each of :data:`GAINS`."""
    plain = wired("sensor-b", (), folder)
    rows = []
    for gains in GAINS:
        over: Dict[str, Any] = {}
        if gains is not None:
            over = {"controller.k_delta": gains[0], "controller.k_alpha": gains[1],
                    "controller.k_beta": gains[1]}
        log.info("gains %s", gains)
        rows.append({"gains": gains, **measure(plain, over, stop, fmu_dir)})
    return rows


def run_noise(stop: float, fmu_dir: Path, folder: Path) -> Optional[List[Dict[str, Any]]]:
    """Section ``noise``: without and with the sd connections (None: no sd outputs)."""
    from components import estimator

    if "sd_delta" not in estimator.OUTPUT_NAMES:
        log.info("noise: the estimator has no sd_delta, sd_alpha, sd_beta outputs; skipped")
        return None
    rows: List[Dict[str, Any]] = [{"estimator_sd_delta": next(
        v.description for v in estimator.OUTPUTS if v.name == "sd_delta")}]
    for name in ("sensor-b", "sensor-b-lag-0.3"):
        path = wired(name, SD, folder)
        for label, scen, over in (("sd not connected", wired(name, (), folder), {}),
                                  ("sd connected (defaults)", path, {}),
                                  ("sd connected, noise_rate_delta = 0.1", path,
                                   {"controller.noise_rate_delta": 0.1})):
            log.info("noise %s: %s", name, label)
            rows.append({"scenario": name, "case": label,
                         **measure(scen, over, stop, fmu_dir)})
    return rows


def run_fallback(stop: float, fmu_dir: Path, folder: Path) -> List[Dict[str, Any]]:
    """Section ``fallback``: est_valid connected, one sample only, fallback on and off."""
    path = wired("sensor-b", VALID, folder)
    rows = []
    for label, over in (("p_dropout = 1, fallback on", {"target.p_dropout": 1.0}),
                        ("p_dropout = 1, fallback = 0", {"target.p_dropout": 1.0,
                                                         "controller.fallback": 0}),
                        ("sensor-b as it is, valid connected", {})):
        log.info("fallback: %s", label)
        rows.append({"case": label, **measure(path, over, stop, fmu_dir)})
    return rows


def markdown(res: Dict[str, Any]) -> str:
    """The results as a Markdown report."""
    lines = ["# The controller fed the estimator's diagnostics (issue #28)", "",
             f"Made with `{res['command']}` on {res['date']}; {res['stop']:g} s per run, robust "
             f"mode, p95 of the true errors from {judged_from(res['stop']):g} s on "
             "(record_interval 0.1 s). "
             "Laws and reasoning: docs/robust-mode.md, \"When the estimate is poor or lost\".",
             ""]
    if res.get("quick"):
        lines += ["**--quick: shortened runs, the numbers mean nothing.**", ""]
    if "gains" in res:
        lines += ["## Slower guidance behind the estimator (sensor-b.toml, gains set explicitly)",
                  "", "| k_delta, k_alpha = k_beta [1/s] | true range p95 [m] | alpha p95 [rad] | "
                  "beta p95 [rad] |", "|---|---|---|---|"]
        for r in res["gains"]:
            g = ("(R10): 1.5, 4.66" if r["gains"] is None
                 else f"{r['gains'][0]:g}, {r['gains'][1]:g}")
            lines.append(f"| {g} | {r['p95_delta']:.4f} | {r['p95_alpha']:.4f} | "
                         f"{r['p95_beta']:.4f} |")
        lines.append("")
    if "noise" in res:
        lines += ["## (R10'): the sd inputs connected", ""]
        if res["noise"] is None:
            lines += ["Skipped: the estimator has no sd_delta, sd_alpha, sd_beta outputs.", ""]
        else:
            lines += ["| scenario | case | true range p95 [m] | alpha p95 [rad] | beta p95 [rad] "
                      "| mean sd_delta [m] | mean sd_alpha [rad] | gain lowered |",
                      "|---|---|---|---|---|---|---|---|"]
            made_by = res["noise"][0]["estimator_sd_delta"]
            lines[-2:-2] = [f"The estimator's sd_delta output: \"{made_by}\".", ""]
            for r in res["noise"][1:]:
                lines.append(f"| {r['scenario']} | {r['case']} | {r['p95_delta']:.4f} | "
                             f"{r['p95_alpha']:.4f} | {r['p95_beta']:.4f} | "
                             f"{r.get('mean_sd_delta', float('nan')):.4f} | "
                             f"{r.get('mean_sd_alpha', float('nan')):.4f} | "
                             f"{100 * r['noise_share']:.0f} % |")
            lines.append("")
    if "fallback" in res:
        lines += ["## (R12), (R13): est_valid connected (sensor-b.toml)", "",
                  "| case | verdict | time in the hold | true range end / max [m] | estimated "
                  "range end [m] | u end [m/s] | depth spread [m] | true range p95 [m] |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in res["fallback"]:
            lines.append(f"| {r['case']} | `{r['verdict']}` | {100 * r['hold_share']:.1f} % | "
                         f"{r['true_range_end']:.1f} / {r['true_range_max']:.1f} | "
                         f"{r['estimated_range_end']:.2f} | {r['u_end']:.3f} | "
                         f"{r['depth_spread']:.2f} | {r['p95_delta']:.4f} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the sections asked for; write estimate-inputs.json and .md."""
    ap = results_parser("python -m benchmarks.estimate_inputs", __doc__.split("\n")[0],
                        SECTIONS)
    args = ap.parse_args(argv)
    fmu_dir, out, res = prepare(args, "python -m benchmarks.estimate_inputs")
    stop = 20.0 if args.quick else STOP
    res["stop"] = stop
    only = args.only or SECTIONS
    with tempfile.TemporaryDirectory(prefix="estimate_inputs_") as tmp:
        folder = Path(tmp)
        if "gains" in only:
            res["gains"] = run_gains(stop, fmu_dir, folder)
        if "noise" in only:
            res["noise"] = run_noise(stop, fmu_dir, folder)
        if "fallback" in only:
            res["fallback"] = run_fallback(stop, fmu_dir, folder)
    res = keep_earlier(res, out / "estimate-inputs.json", SECTIONS)
    (out / "estimate-inputs.json").write_text(json.dumps(res, indent=1) + "\n")
    (out / "estimate-inputs.md").write_text(markdown(res) + "\n")
    log.info("wrote %s", out / "estimate-inputs.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
