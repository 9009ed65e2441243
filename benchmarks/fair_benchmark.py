"""The fair benchmark (issue #22): every controller tuned the same way, then judged on the suite.

``python -m benchmarks.fair_benchmark [--out DIR] [--trials N] [--workers N] [--only LABEL ...]
[--no-eval]`` (default ``benchmarks/results/fair/``; run it with ``nice -n 19`` on a shared
machine). End to end, resumable (every step is a tune or a study: rerun the same command to
go on after a Ctrl-C):

1. **Tuning.** Each of the four controllers of ``benchmarks/fair/train.toml`` (the ANTSMC
   robust mode with and without its network, the PID and the SMC baselines) is tuned by
   ``auv-cosim tune`` with its tune file ``benchmarks/fair/<label>.toml``: the same training
   split (5 deterministic suite scenarios at their full 600 s), the same objective (the
   benchmark's score, :data:`orchestrator.study.score.BENCHMARK`), the same number of searched
   parameters (6: surge, and pitch and yaw tied), the same sampler (TPE), seed (2026) and trial
   budget (``--trials``, default the files' 12; trial 0 is the controller's own values where
   they are one). Into ``DIR/tune/<label>/``.
2. **Evaluation.** One study, ``DIR/eval.toml`` (written here), runs the four untuned and the
   four tuned controllers (their ``best.toml`` tables, as they are) on the whole suite
   (``scenarios/suite/``, 21 scenarios, 10 noise seeds where noise enters, as
   ``scenarios/studies/benchmark.toml``), reference ``antsmc-robust-tuned``. Into
   ``DIR/eval/`` (kpis.csv, report.md, report.html, figures/, traces/).
3. **Summary.** ``DIR/summary.md``: the budget, splits and seeds; per controller the mean
   score and the cases tracked or recovered on the training split, the held-out split and the
   full suite, untuned and tuned; the paired difference tuned - untuned on the held-out cases
   with its bootstrap interval; the best parameters; the wall time of each step.

What it costs (2 cores, 2 workers, unloaded): a 600 s case takes about 7 s in its worker, a
trial (5 cases) about 20 s, so a controller's tuning about (trials + 1) x 20 s (the untuned
controller is evaluated once as the reference) and the four about 18 min for 12 trials; the
evaluation, 8 controllers x 39 cases (two of 3000 s), about 20 min.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

ROOT = Path(__file__).resolve().parent.parent
FILES = ROOT / "benchmarks" / "fair"
SUITE = ROOT / "scenarios" / "suite"
RESULTS = ROOT / "benchmarks" / "results" / "fair"
LABELS = ("antsmc-robust", "antsmc-robust-nonet", "pid", "smc")
REFERENCE = "antsmc-robust-tuned"
NOISE_GATE = ["instances.target.parameters.sigma_delta", "instances.target.parameters.sigma_alpha",
              "instances.target.parameters.sigma_beta", "instances.target.parameters.sigma_chi",
              "instances.target.parameters.p_dropout"]

log = logging.getLogger("auv_cosim.fair")


def tune_all(out: Path, fmu_dir: Path, workers: int, trials: Optional[int],
             only: Sequence[str]) -> Dict[str, Any]:
    """Step 1: the four tunings (each resumes what its folder holds)."""
    from orchestrator.study.execute import LocalBackend
    from orchestrator.study.tune import load_tune, run_tune

    done: Dict[str, Any] = {}
    for label in LABELS:
        if only and label not in only:
            continue
        spec = load_tune(FILES / f"{label}.toml")
        if trials is not None:
            spec.trials = trials
        t0 = time.monotonic()
        backend = LocalBackend(workers)
        try:
            result = run_tune(spec, out / "tune" / label, fmu_dir, backend,
                              on_trial=lambda t, la=label: log.info(
                                  "%s: trial %d: %s", la, t["number"], t["value"]))
        finally:
            backend.close()
        if result.interrupted:
            raise KeyboardInterrupt
        done[label] = {"spec": spec, "result": result, "seconds": time.monotonic() - t0}
        log.info("%s: best %s (untuned %s) in %.0f s", label,
                 result.best and result.best["value"], result.defaults,
                 done[label]["seconds"])
    return done


def eval_study_text(out: Path) -> str:
    """The evaluation study: the untuned controllers of train.toml and the tuned ones."""
    train = (FILES / "train.toml").read_text(encoding="utf-8")
    tables = train[train.index("[controllers."):]
    tuned = []
    for label in LABELS:
        best = out / "tune" / label / "best.toml"
        if best.exists():
            tuned.append(best.read_text(encoding="utf-8"))
    reference = (f"reference = \"{REFERENCE}\"\n" if (out / "tune" / "antsmc-robust" /
                                                       "best.toml").exists() else "")
    gate = ",\n  ".join(json.dumps(k) for k in NOISE_GATE)
    return (f"# Written by benchmarks/fair_benchmark.py: the untuned controllers of\n"
            f"# benchmarks/fair/train.toml and the tuned ones (DIR/tune/<label>/best.toml, as\n"
            f"# they are) on the whole suite, 10 noise seeds where noise enters.\n"
            f"name = \"fair\"\n"
            f"description = \"The fair benchmark: ANTSMC robust (with and without the network), "
            f"PID and SMC, untuned and tuned with the same budget, on the suite.\"\n"
            f"scenarios = [{json.dumps(str(SUITE / '*.toml'))}]\n"
            f"{reference}\n"
            f"[seeds]\nkey = \"instances.target.parameters.seed\"\ncount = 10\n"
            f"if_nonzero = [\n  {gate},\n]\n\n" + tables.rstrip() + "\n\n"
            + "\n".join(tuned))


def evaluate(out: Path, fmu_dir: Path, workers: int) -> Path:
    """Step 2: the evaluation study (resumes)."""
    from orchestrator.study.cases import prepare
    from orchestrator.study.execute import LocalBackend
    from orchestrator.study.run import run_study
    from orchestrator.study.spec import load_study

    path = out / "eval.toml"
    tmp = path.with_name(".eval.toml.tmp")
    tmp.write_text(eval_study_text(out), encoding="utf-8")
    os.replace(tmp, path)
    study = load_study(path)
    cases = prepare(study, fmu_dir)
    log.info("evaluation: %d cases", len(cases))
    backend = LocalBackend(workers)
    try:
        run = run_study(study, cases, out / "eval", fmu_dir, backend, progress=False)
    finally:
        backend.close()
    if run.interrupted:
        raise KeyboardInterrupt
    return out / "eval"


def _split_rows(rows: List[Dict[str, str]], scenarios: Sequence[str]) -> List[Dict[str, str]]:
    return [r for r in rows if r.get("scenario") in scenarios]


def summary(out: Path, timings: Dict[str, float], trials: Optional[int]) -> Path:
    """Step 3: summary.md from the tunings and the evaluation's kpis.csv."""
    from orchestrator.study.analysis import bootstrap_ci
    from orchestrator.study.columns import read_rows
    from orchestrator.study.score import BENCHMARK, case_score
    from orchestrator.study.spec import load_study

    train = load_study(FILES / "train.toml")
    train_names = [p.stem for p in train.scenarios]
    rows = [r for r in read_rows(out / "eval" / "kpis.csv") if r.get("status") != "infrastructure"]
    every = sorted(p.stem for p in SUITE.glob("*.toml"))
    held = [s for s in every if s not in train_names]
    lines = ["# The fair benchmark (issue #22)", "",
             "Written by `python -m benchmarks.fair_benchmark` (docs/studies.md, 'The fair "
             "benchmark'). Every controller is tuned by `auv-cosim tune` with the same budget "
             "on the same training split; the evaluation then runs the untuned and the tuned "
             "controllers on the whole suite. With the same seed and the same number of "
             "parameters, the random start-up trials of two controllers are the same points "
             "of their (scaled) spaces.", ""]
    tunes = {}
    for label in LABELS:
        try:
            tunes[label] = json.loads((out / "tune" / label / "tune.json").read_text())
        except (OSError, ValueError):
            continue
    budget = sorted({t.get("finished") or 0 for t in tunes.values()})
    lines += ["## Budget, splits, seeds", "",
              f"- **Budget**: {', '.join(str(b) for b in budget)} trials per controller (TPE, "
              f"seed {next(iter(tunes.values()))['seed'] if tunes else '-'}; trial 0: the "
              "controller's own values where they are one), 6 searched parameters each (surge; "
              "pitch and yaw tied), objective: the benchmark's score "
              f"({BENCHMARK.text()}; the mean over the training cases).",
              f"- **Training split** ({len(train_names)} scenarios, deterministic, 600 s): "
              + ", ".join(train_names) + ".",
              f"- **Held-out split** ({len(held)} scenarios): " + ", ".join(held)
              + "; 10 noise seeds (1-10) where noise enters (sensor-noise, sensor-dropout).",
              "- **Full suite**: both, 39 cases per controller.",
              "- Wall times of this run (2 workers, shared machine, nice 19; a resumed run "
              "counts only its own part): " + (", ".join(f"{k} {v / 60:.1f} min"
                                                   for k, v in timings.items()) or "-") + ".",
              ""]
    lines += ["## Tuning (on the training split)", "",
              "| controller | untuned | tuned | best trial | best parameters |",
              "|---|---|---|---|---|"]
    for label, t in tunes.items():
        best = t.get("best") or {}
        params = ", ".join(f"{k} = {v:.4g}" for k, v in (best.get("params") or {}).items())
        d = t.get("defaults")
        lines.append(f"| `{label}` | {d:.4g} | {best.get('value', float('nan')):.4g} | "
                     f"{best.get('number', '-')} | {params} |" if d is not None and best else
                     f"| `{label}` | - | - | - | - |")
    lines += ["", "Convergence: `tune/<controller>/convergence.png`; every trial: "
              "`tune/<controller>/trials.csv`.", ""]
    if not rows:
        lines += ["## On the suite", "", "**Not evaluated yet**: the evaluation study "
                  "(`eval/`) has no row; run `python -m benchmarks.fair_benchmark` without "
                  "`--no-eval` (about 20 min with 2 free cores; see the script's notes).", ""]
        path = out / "summary.md"
        path.write_text("\n".join(lines), encoding="utf-8")
        return path
    ok = BENCHMARK.ok
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    lines += ["## On the suite (the evaluation study)", "",
              "Mean score (lower is better; a case neither tracked nor recovered costs 100) and "
              "the cases tracked or recovered, per split. The full report: "
              "[eval/report.md](eval/report.md) (and `eval/report.html`).", "",
              "| controller | training: score | training: ok | held-out: score | held-out: ok "
              "| full: score | full: ok |", "|---|---|---|---|---|---|---|"]
    table_rows = []
    for c in controllers:
        cells = [f"`{c}`"]
        for names in (train_names, held, every):
            mine = [r for r in _split_rows(rows, names) if r["controller"] == c]
            scores = [s for s in (case_score(r) for r in mine) if s is not None]
            k = sum(1 for r in mine if r.get("verdict") in ok)
            cells += [f"{sum(scores) / len(scores):.4g}" if scores else "-", f"{k} of {len(mine)}"]
        table_rows.append(cells)
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Tuned against untuned, on the held-out split (paired)", "",
              "Each held-out case of the tuned controller paired with the same case (scenario, "
              "seed) of the untuned one: the mean score difference tuned - untuned and its 95 % "
              "bootstrap interval over the pairs (2000 resamples, seeded); negative: tuning "
              "helped where it was not tuned.", "",
              "| controller | pairs | mean difference | 95 % interval |", "|---|---|---|---|"]
    for label in LABELS:
        tuned = {(r["scenario"], r.get("seed", "")): r for r in _split_rows(rows, held)
                 if r["controller"] == f"{label}-tuned"}
        base = {(r["scenario"], r.get("seed", "")): r for r in _split_rows(rows, held)
                if r["controller"] == label}
        diffs = []
        for k in sorted(set(tuned) & set(base)):
            a, b = case_score(tuned[k]), case_score(base[k])
            if a is not None and b is not None:
                diffs.append(a - b)
        if not diffs:
            continue
        ci = bootstrap_ci(diffs, ("fair", label))
        lines.append(f"| `{label}` | {len(diffs)} | {sum(diffs) / len(diffs):+.4g} | "
                     + (f"[{ci[0]:+.4g}, {ci[1]:+.4g}]" if ci else "-") + " |")
    lines.append("")
    path = out / "summary.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the fair benchmark end to end (module notes); 130 when interrupted."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(RESULTS), help="results folder")
    parser.add_argument("--trials", type=int, help="trial budget per controller (default: "
                                                   "the tune files' 12)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus"))
    parser.add_argument("--only", nargs="*", default=[], choices=LABELS,
                        help="tune only these controllers")
    parser.add_argument("--no-eval", action="store_true", help="tune only")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(message)s")
    log.setLevel(logging.INFO)
    from orchestrator.api import ensure_fmus

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fmu_dir = Path(args.fmu_dir)
    ensure_fmus(fmu_dir)
    timings: Dict[str, float] = {}
    try:
        t0 = time.monotonic()
        tune_all(out, fmu_dir, args.workers, args.trials, args.only)
        timings["tuning"] = time.monotonic() - t0
        if not args.no_eval:
            t0 = time.monotonic()
            evaluate(out, fmu_dir, args.workers)
            timings["evaluation"] = time.monotonic() - t0
        path = summary(out, timings, args.trials)
        log.info("wrote %s", path)
    except KeyboardInterrupt:
        log.warning("interrupted: rerun the same command to go on")
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
