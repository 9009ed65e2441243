"""Pure vs compiled components, side by side in one command (issue #33, item 4).

``python -m benchmarks.compiled [--reps N] [--stop T] [--out DIR]`` compiles the components
(:mod:`fmus.compiled`, into a private temporary cache; the compile time is reported), then
times the direct loop of the paper's case (``orchestrator.auv.direct.run_direct``, ``--stop``
s of simulated time, h = 0.01 s) and each component's share, the two routes alternating in
ABBA order, one child process per run (the route is chosen once per process). Every figure
is the median over the repetitions of the child's CPU time (``time.process_time``: less
exposed than wall time to the other core's load) per macro step. The routes' recorded doubles
are compared too (a digest of the rows; they must be equal). Writes ``compiled.json`` and
``compiled.md`` into ``--out`` (default ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

ROOT = Path(__file__).resolve().parent.parent

# one run of the direct loop in a child: CPU time per step, and per component (a profile of
# the calls into each module would change the timings, so the components are timed by
# wrapping the few entry points the loop calls, in a second run)
_CHILD = r"""
import hashlib, json, sys, time
sys.path.insert(0, sys.argv[1])
from orchestrator.core.scenario import load_scenario
from orchestrator.auv.direct import run_direct
from components import native
run_direct(load_scenario("paper", {"stop": 1.0}))  # warm: what a first run loads
sc = load_scenario("paper", {"stop": float(sys.argv[2])})
t0 = time.process_time()
res = run_direct(sc)
cpu = time.process_time() - t0
# the components' shares: the same run with the entry points timed
import components.controller as C, components.plant as P
spent = {"controller": 0.0, "plant": 0.0}
def timed(cls, names, key):
    # a subclass whose entry points are timed, put where the direct loop looks the class up
    # (the compiled classes are extension types, whose methods cannot be patched in place)
    def wrap(name):
        f = getattr(cls, name)
        def g(self, *a, **k):
            t = time.process_time()
            try:
                return f(self, *a, **k)
            finally:
                spent[key] += time.process_time() - t
        return g
    return type(cls.__name__, (cls,), {n: wrap(n) for n in names})
C.AntsmcController = timed(C.AntsmcController, ("evaluate", "advance"), "controller")
P.PlantModel = timed(P.PlantModel, ("step",), "plant")
run_direct(sc)
n = sc.n_steps
print(json.dumps({"us_per_step": cpu / n * 1e6,
                  "parts_us": {**{k: v / n * 1e6 for k, v in spent.items()}},
                  "digest": hashlib.sha256(res.data.tobytes()).hexdigest(),
                  "route": native.route()}))
"""


# one run of the master (auv-cosim run's, through the FMUs of ``fmu_dir``) in a child
_MASTER_CHILD = r"""
import hashlib, json, sys, time
sys.path.insert(0, sys.argv[1])
from orchestrator.api import run
# the steady per-step cost: after a first run (the imports), a run of STOP s less a run of 1 s
# (FMU loading and set-up cancel out)
run("paper", stop=1.0, fmu_dir=sys.argv[3], build=False)  # warm: the imports of a first run
cpu = []
for stop in (1.0, float(sys.argv[2])):
    t0 = time.process_time()
    r = run("paper", stop=stop, fmu_dir=sys.argv[3], build=False)
    cpu.append(time.process_time() - t0)
n = round((float(sys.argv[2]) - 1.0) / 0.01)
print(json.dumps({"us_per_step": (cpu[1] - cpu[0]) / n * 1e6, "status": r.status,
                  "digest": hashlib.sha256((r.out / "results.csv").read_bytes()).hexdigest()}))
"""


def _master(cache: Path, pure: bool, stop: float, fmu_dir: Path) -> Dict[str, Any]:
    env = dict(os.environ, AUV_COSIM_PURE="1" if pure else "0", AUV_COSIM_CACHE=str(cache))
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", _MASTER_CHILD, str(ROOT), str(stop),
                           str(fmu_dir)], env=env, capture_output=True, text=True,
                          timeout=1800, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"the {'pure' if pure else 'compiled'} master child failed:\n"
                           + proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _run(cache: Path, pure: bool, stop: float) -> Dict[str, Any]:
    env = dict(os.environ, AUV_COSIM_PURE="1" if pure else "0", AUV_COSIM_CACHE=str(cache))
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(ROOT), str(stop)], env=env,
                          capture_output=True, text=True, timeout=1800, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"the {'pure' if pure else 'compiled'} child failed:\n"
                           + proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure(reps: int, stop: float, instructions: bool = False) -> Dict[str, Any]:
    """Compile, then time both routes ``reps`` times each (ABBA); see the module notes.

    ``instructions``: also count each route's instructions per macro step with callgrind
    (:func:`benchmarks.instructions.count_instructions`: the master and the in-process loop).
    """
    from components import native
    from fmus.build import build_all
    from fmus.compiled import compile_into

    with tempfile.TemporaryDirectory(prefix="auv-bench-cc-") as tmp:
        cache = Path(tmp)
        os.chmod(cache, 0o700)
        t0 = time.perf_counter()
        files = compile_into(cache / "compiled")
        compile_s = time.perf_counter() - t0
        sizes = {m: p.stat().st_size for m, p in files.items()}
        os.environ["AUV_COSIM_CACHE"] = str(cache)  # the FMU build reuses the compile
        fmu_dirs, build_s, fmu_bytes = {}, {}, {}
        for route in ("pure", "compiled"):
            fmu_dirs[route] = cache / f"fmus-{route}"
            t0 = time.perf_counter()
            paths = build_all(fmu_dirs[route], pure=route == "pure")
            build_s[route] = time.perf_counter() - t0
            fmu_bytes[route] = {p.stem: p.stat().st_size for p in paths}
        runs: Dict[str, List[Dict[str, Any]]] = {"pure": [], "compiled": []}
        master: Dict[str, List[Dict[str, Any]]] = {"pure": [], "compiled": []}
        for k in range(reps):
            order = ("pure", "compiled") if k % 2 == 0 else ("compiled", "pure")
            for route in order:
                runs[route].append(_run(cache, route == "pure", stop))
            for route in reversed(order):
                master[route].append(_master(cache, route == "pure", stop, fmu_dirs[route]))
        counted = None
        if instructions:  # callgrind: figures the machine's load cannot move
            from benchmarks.instructions import count_instructions

            counted = count_instructions(
                {"pure": ROOT, "compiled": ROOT}, fmu_dirs, [], None,
                whats=("master_gs", "components"),
                envs={route: {"AUV_COSIM_PURE": "1" if route == "pure" else "0",
                              "AUV_COSIM_CACHE": str(cache)} for route in fmu_dirs})
    med = {route: statistics.median(r["us_per_step"] for r in rs) for route, rs in runs.items()}
    parts = {route: {k: statistics.median(r["parts_us"][k] for r in rs)
                     for k in rs[0]["parts_us"]} for route, rs in runs.items()}
    digests = {route: sorted({r["digest"] for r in rs}) for route, rs in runs.items()}
    m_med = {route: statistics.median(r["us_per_step"] for r in rs)
             for route, rs in master.items()}
    m_digests = {route: sorted({r["digest"] for r in rs}) for route, rs in master.items()}
    return {
        "when": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.machine(),
        "python": platform.python_version(), "cpus": os.cpu_count(), "reps": reps,
        "stop_s": stop, "modules": list(native.COMPILED), "compile_s": compile_s,
        "sizes_bytes": sizes, "us_per_step": med, "parts_us": parts,
        "speedup": med["pure"] / med["compiled"],
        "identical": digests["pure"] == digests["compiled"] and len(digests["pure"]) == 1,
        "route_compiled": runs["compiled"][0]["route"],
        "master_us_per_step": m_med, "master_speedup": m_med["pure"] / m_med["compiled"],
        "master_identical": m_digests["pure"] == m_digests["compiled"]
        and len(m_digests["pure"]) == 1,
        "fmu_build_s": build_s, "fmu_bytes": fmu_bytes, "instructions": counted,
    }


def markdown(r: Dict[str, Any]) -> str:
    """The results as a Markdown page."""
    lines = [
        "# Pure vs compiled components (issue #33)", "",
        f"`python -m benchmarks.compiled --reps {r['reps']} --stop {r['stop_s']:g}`, "
        f"{r['when']}, {r['machine']}, Python {r['python']}, {r['cpus']} CPUs. Direct loop of "
        f"the paper's case, {r['stop_s']:g} s at h = 0.01 s; medians of {r['reps']} child "
        "processes per route (ABBA order), CPU time per macro step (each child times a run "
        "after a first one of 1 s).", "",
        f"Compiled modules: {', '.join(r['modules'])}; compiled in {r['compile_s']:.0f} s "
        f"({sum(r['sizes_bytes'].values()) / 1e6:.1f} MB in all).", "",
        "| | pure [us/step] | compiled [us/step] | ratio |", "|---|---|---|---|",
        f"| whole step | {r['us_per_step']['pure']:.1f} | {r['us_per_step']['compiled']:.1f} "
        f"| {r['speedup']:.2f} |"]
    for k in r["parts_us"]["pure"]:
        p, c = r["parts_us"]["pure"][k], r["parts_us"]["compiled"][k]
        lines.append(f"| {k} | {p:.1f} | {c:.1f} | {p / c:.2f} |")
    mp, mc = r["master_us_per_step"]["pure"], r["master_us_per_step"]["compiled"]
    lines.append(f"| master step (FMUs, Gauss-Seidel, recorder) | {mp:.1f} | {mc:.1f} "
                 f"| {r['master_speedup']:.2f} |")
    lines += ["", f"Recorded doubles identical between the routes: direct loop "
              f"**{r['identical']}**, results.csv of the master **{r['master_identical']}**.",
              "", "| FMUs | build [s] | total size [MB] |", "|---|---|---|"]
    for route in ("pure", "compiled"):
        lines.append(f"| {route} | {r['fmu_build_s'][route]:.0f} "
                     f"| {sum(r['fmu_bytes'][route].values()) / 1e6:.1f} |")
    lines += ["", "The compiled FMUs' build time includes no compile (the modules compiled "
              "above are reused); the master figure is the CPU time per step of `auv-cosim run`'s "
              "master (the API's run: FMUs, recorder, observers): in one child, after a first "
              "run, a run of STOP s less one of 1 s (FMU loading and set-up cancel out).", "",
              "The component shares are timed in a second run of each child with the entry "
              "points wrapped (controller: evaluate and advance; plant: step; the wrappers' own "
              "cost is inside them)."]
    ins = r.get("instructions")
    if ins:
        lines += ["", f"## Instructions per macro step (callgrind, steps {ins['k_on']} to "
                  f"{ins['k_off']})", "", "Counted by `benchmarks/instructions.py` (the "
                  "machine's load cannot move them; instructions are not time). Thousands of "
                  "instructions per step.", "", "| | pure | compiled | ratio |",
                  "|---|---|---|---|"]
        for name, key in (("components in-process (Gauss-Seidel order)", "components"),
                          ("master through the FMUs (Gauss-Seidel, recorder)", "master_gs")):
            p, c = ins["pure"][key], ins["compiled"][key]
            lines.append(f"| {name} | {p / 1e3:.1f} | {c / 1e3:.1f} | {p / c:.2f} |")
        p = ins["pure"]["master_gs"] - ins["pure"]["components"]
        c = ins["compiled"]["master_gs"] - ins["compiled"]["components"]
        lines.append(f"| the FMI route above the components (master - components) | "
                     f"{p / 1e3:.1f} | {c / 1e3:.1f} | {p / c:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the benchmark and write its results."""
    from benchmarks.instructions import available

    ap = argparse.ArgumentParser(prog="python -m benchmarks.compiled",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--stop", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--instructions", action=argparse.BooleanOptionalAction,
                    default=available() is None, help="also count instructions with callgrind "
                    "(default: where valgrind is found)")
    args = ap.parse_args(argv)
    r = measure(args.reps, args.stop, args.instructions)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "compiled.json").write_text(json.dumps(r, indent=2) + "\n")
    (args.out / "compiled.md").write_text(markdown(r))
    print(markdown(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
