"""Study runner speed (issue #10): cases per minute with 1 and 2 workers, and per-case overhead.

``python -m benchmarks.study_speed [--fmu-dir DIR] [--reps N] [--no-dask] [--out FILE]``
writes ``benchmarks/results/study-speed.md`` (default) and prints it.

Studies: scenarios/studies/smoke.toml (8 cases of 40 s) and a bigger variant of it with six
seeds and 120 s (2 + 2 + 2 x 6 = 16 cases), so that the fixed costs (the pool's start, the last
case running alone) weigh less. Each
configuration runs ``--reps`` times into a fresh folder (the best is reported: the machine is
shared, its load is printed). What is timed: :func:`orchestrator.study.run_study` without the
report (the pool's start, every case, kpis.csv), the way ``auv-cosim study`` runs it.

Per case (from the workers' results, median over the cases of one run): ``wall_time`` is the
case in its worker; ``run_time`` the master's loop alone (run_scenario's timer: from after
loading to after freeing the FMUs); the difference is the per-case overhead: parsing the
scenario, checking and extracting the three FMUs, instantiating them (pythonfmu starts each
slave's Python code) and writing summary.json. The worker's start (a spawned interpreter
importing the orchestrator) is measured apart, once per pool.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "studies" / "smoke.toml"
RESULT = ROOT / "benchmarks" / "results" / "study-speed.md"
TARGET_SPEEDUP = 1.8
NOTES = """## Reading

The speed-up of a study approaches the number of workers when its cases are long against the
fixed costs: the pools' start (a spawned interpreter per worker, started together), the
study's own start (kpis.csv, study.json with the tool versions) and the last case running
alone. With 8 cases of about half a second (`smoke`) these weigh about a second of three; with
16 cases of about 1.5 s (`smoke16`) the speed-up is close to the CPU / wall ratio. A case of
the benchmark study (600 s simulated) takes about 7 s in its worker, a per-case overhead of
0.05 s (loading, checking and instantiating the three FMUs) is below 1 % of it.

The machine is shared with other sessions, and Linux's autogroup scheduling gives each session
one fair share of the CPUs: while other sessions are busy, the processes of one session (here
the study's workers) share that one slice, so a second worker adds nothing. Runs of this
benchmark at a load average of about 5 gave CPU / wall of about 1.0 for 1 and for 2 workers
alike (speed-up about 1.0); the table above is from a quieter period (load average 1 to 2.4).
Dask: each case starts a fresh Python process on its worker (about 0.5 s here, more under
load) and the cluster schedules each task through its scheduler; the gain is workers on
other machines, not speed on one.
"""


def _bigger(folder: Path) -> Path:
    """The smoke study with six seeds and 120 s (16 cases), with absolute scenario paths."""
    text = SMOKE.read_text().replace('name = "smoke"', 'name = "smoke16"')
    text = text.replace("values = [1, 2]", "values = [1, 2, 3, 4, 5, 6]")
    text = text.replace('"simulation.stop" = 40.0', '"simulation.stop" = 120.0')
    text = text.replace('"verdict.settle_within" = 20.0', '"verdict.settle_within" = 60.0')
    assert "120.0" in text and "60.0" in text, "smoke.toml changed: update _bigger"
    text = text.replace('"../suite/', f'"{ROOT / "scenarios" / "suite"}/')
    path = folder / "smoke16.toml"
    path.write_text(text)
    return path


def _load() -> str:
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def _worker_start() -> float:
    """Seconds from submitting to a fresh spawned worker to its first result (imports)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from orchestrator.study.worker import init_worker

    t0 = time.perf_counter()
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                             initializer=init_worker) as pool:
        pool.submit(_import_orchestrator).result()
    return time.perf_counter() - t0


def _import_orchestrator() -> bool:
    import orchestrator.run  # noqa: F401 - what a worker imports before its first case

    return True


def _run(study: Any, cases: List[Any], fmu_dir: Path, backend: Any) -> Dict[str, Any]:
    from orchestrator.study import run_study

    out = Path(tempfile.mkdtemp(prefix="study_speed_"))
    try:
        load = _load()
        c0 = os.times()
        t0 = time.perf_counter()
        run = run_study(study, cases, out, fmu_dir, backend, progress=False, report=False)
        wall = time.perf_counter() - t0
        c1 = os.times()  # the pool's workers are joined: their CPU time is in children_*
    finally:
        shutil.rmtree(out, ignore_errors=True)
    assert run.ran == len(cases) and not run.interrupted, run
    walls = [r["wall_time"] for r in run.results]
    runs = [r["run_time"] for r in run.results if r.get("run_time") is not None]
    over = [r["wall_time"] - r["run_time"] for r in run.results if r.get("run_time") is not None]
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    return {"wall": wall, "cases": len(cases), "per_minute": 60.0 * len(cases) / wall,
            "workers_cpu": cpu, "parallelism": cpu / wall,
            "case_wall": statistics.median(walls), "case_run": statistics.median(runs),
            "case_overhead": statistics.median(over), "sum_case_wall": sum(walls),
            "load": load}


def measure(fmu_dir: Path, reps: int, dask: bool) -> Dict[str, Any]:
    """Every configuration, ``reps`` times each (interleaved); the best run of each."""
    from orchestrator.study import LocalBackend, load_study, prepare

    tmp = Path(tempfile.mkdtemp(prefix="study_speed_files_"))
    studies = []
    for path in (SMOKE, _bigger(tmp)):
        study = load_study(path)
        studies.append((study, prepare(study, fmu_dir)))
    configs = [(s, c, "local", w) for s, c in studies for w in (1, 2)]
    if dask:
        configs += [(s, c, "dask", 2) for s, c in studies[1:]]
    best: Dict[Any, Dict[str, Any]] = {}
    for _ in range(reps):
        for study, cases, kind, workers in configs:
            if kind == "local":
                res = _run(study, cases, fmu_dir, LocalBackend(workers))
            else:
                res = _run_dask(study, cases, fmu_dir, workers)
            key = (study.name, kind, workers)
            if key not in best or res["wall"] < best[key]["wall"]:
                best[key] = res
            print(f"{study.name:8s} {kind:5s} {workers} workers: {res['wall']:6.1f} s, "
                  f"{res['per_minute']:5.1f} cases/min (load {res['load']})", flush=True)
    shutil.rmtree(tmp, ignore_errors=True)
    starts = [_worker_start() for _ in range(3)]
    return {"best": best, "worker_start": statistics.median(starts), "reps": reps}


def _run_dask(study: Any, cases: List[Any], fmu_dir: Path, workers: int) -> Dict[str, Any]:
    from dask.distributed import LocalCluster

    from orchestrator.study import DaskBackend

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        backend = DaskBackend(cluster.scheduler_address)
        try:
            return _run(study, cases, fmu_dir, backend)
        finally:
            backend.close()


def markdown(res: Dict[str, Any]) -> str:
    """The results file."""
    best = res["best"]
    lines = ["# Study runner speed (`python -m benchmarks.study_speed`)", "",
             f"Measured {_dt.date.today().isoformat()} on {platform.node()} "
             f"({os.cpu_count()} CPUs, Python {platform.python_version()}); best of "
             f"{res['reps']} runs per configuration, interleaved. The machine is shared: the "
             "load average (1, 5, 15 min) at the start of each reported run is given. Timed: "
             "`run_study` without the report (pool start, every case, kpis.csv), as "
             "`auv-cosim study` runs it. Studies: `smoke` (scenarios/studies/smoke.toml, 8 "
             "cases of 40 s) and `smoke16` (the same with six seeds and 120 s: 16 cases).", "",
             "| study | back-end | workers | cases | wall [s] | cases / min | speed-up | "
             "workers' CPU [s] | CPU / wall | load average |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (name, kind, workers), r in sorted(best.items(), key=lambda kv: (kv[0][0] != "smoke",
                                                                          kv[0][1], kv[0][2])):
        base = best.get((name, "local", 1))
        speed = base["wall"] / r["wall"] if base else float("nan")
        cpu = (f"{r['workers_cpu']:.1f} | {r['parallelism']:.2f}" if kind == "local"
               else "- | -")
        lines.append(f"| {name} | {kind} | {workers} | {r['cases']} | {r['wall']:.1f} | "
                     f"{r['per_minute']:.1f} | {speed:.2f} | {cpu} | {r['load']} |")
    lines += ["", f"Target: speed-up >= {TARGET_SPEEDUP} with 2 local workers on this 2-core "
              "machine. CPU / wall: the CPU time of the worker processes over the wall time, "
              "the parallelism the workers actually got (2 at most with 2 workers on 2 cores; "
              "lower when other processes share the machine). Dask: the workers are not this "
              "process's children, their CPU time is not counted.", "",
              "## Per case (median over the cases of the run)", "",
              "| study | back-end | workers | case in its worker [s] | master loop [s] | "
              "overhead: load, check, extract, instantiate, summary [s] | overhead share |",
              "|---|---|---|---|---|---|---|"]
    for (name, kind, workers), r in sorted(best.items()):
        lines.append(f"| {name} | {kind} | {workers} | {r['case_wall']:.2f} | "
                     f"{r['case_run']:.2f} | {r['case_overhead']:.2f} | "
                     f"{r['case_overhead'] / r['case_wall']:.0%} |")
    lines += ["", f"Worker start (a spawned interpreter importing the orchestrator, once per "
              f"pool): {res['worker_start']:.2f} s (median of 3). On Dask every case runs in a "
              "fresh `python -m orchestrator.study.worker` process (docs/studies.md), so its "
              "case time includes that start.", "", NOTES]
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns 0."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.study_speed", description=__doc__)
    ap.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus"))
    ap.add_argument("--no-build", action="store_true", help="use --fmu-dir as it is")
    ap.add_argument("--reps", type=int, default=3, help="runs per configuration")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster runs")
    ap.add_argument("--out", default=str(RESULT), help="the results file")
    args = ap.parse_args(argv)
    fmu_dir = Path(args.fmu_dir)
    if not args.no_build:
        from fmus.build import build_all, is_stale

        if is_stale(fmu_dir):
            build_all(fmu_dir)
    res = measure(fmu_dir, args.reps, dask=not args.no_dask)
    text = markdown(res)
    Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
