"""Before/after speed of the FMU route (issue #12): per FMI call, the three targets, identity.

Used by ``python -m benchmarks.run --only speed_ab --baseline DIR`` (DIR: the code before, e.g.
``git archive cb6bd84 | tar -x -C DIR``); writes ``speed.json`` and ``speed.md`` in the
results folder. Every figure is measured in child processes, the baseline tree and this tree
alternating (ABBA order over the repetitions), so a slow phase of a shared machine hits both;
the tables give medians. Both trees are timed by this tree's harness (``benchmarks/run.py``,
run from its path on the other tree's packages), so they are measured alike. Per repetition
and tree, one child runs:

* the per-call timing of :func:`benchmarks.run.bench_calls` (no profiler), Gauss-Seidel and
  Jacobi: each FMI call of each instance per macro step, and the same component work
  in-process, the two in lock-step chunks of 100 steps;
* the FMI floor of :func:`benchmarks.run.bench_fmi_floor` (one call into a do-nothing
  pythonfmu FMU per call type, and the bridge at 1 to 16 values);

and then four children time one whole run each over the paper's case (600 s): the master
(Gauss-Seidel, Jacobi) and the direct loop (both schemes), in an order that alternates with
the repetition: one run per process, as ``auv-cosim run`` does, so that no run inherits the
heap, the loaded modules or the extracted FMUs of the timings before it, and neither scheme
is always timed first. (Checked on this machine: the Jacobi master timed after a
Gauss-Seidel run in the same process and alone in its process gave the same real-time factor
within the noise, medians 168 and 164 of 6.)

Targets (benchmark figures, not tests), paper's case, h = 0.01 s, one process:

1. FMI overhead per macro step <= 2 x the floor of the 9 calls of a step, measured as the
   harness has always measured it: the per-call sum through the master minus the same
   component work in-process, for each scheme. For comparison (not the target), the same
   difference over a whole run: master wall time per step (with its recorder, the full reads
   every 10th step and the step loop) minus the in-process component work per step.
2. The components' own cost per step in-process <= 40 us (each scheme).
3. Real-time factor of the master >= 150, both schemes.

Identity: the direct loop and the master, both schemes, 600 s recorded at every step, this
tree against the baseline: the number of values that differ and the largest relative
difference (the changes keep every floating-point operation, so both are expected to be 0).
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from array import array
from pathlib import Path
from typing import Any, Dict, List, Optional

ROOT = Path(__file__).resolve().parent.parent

TARGETS = {"overhead_over_floor_max": 2.0, "components_us_max": 40.0, "rtf_min": 150.0}

# what one repetition measures in one tree: the harness of this tree (benchmarks/run.py, run
# from its path) on the tree's components, adapters, master and FMUs (first on sys.path)
_TIMING_CHILD = """
import json, runpy, tempfile
from pathlib import Path
from fmus.build import build_all, is_stale
fmu_dir = Path({tree!r}) / "build" / "fmus"
if is_stale(fmu_dir):
    build_all(fmu_dir)
h = runpy.run_path({harness!r})
stop, calls_stop, floor_calls = {stop!r}, {calls_stop!r}, {floor_calls!r}
out = {{"calls": h["bench_calls"](fmu_dir, calls_stop),
        "calls_jacobi": h["bench_calls"](fmu_dir, calls_stop, scheme="jacobi")}}
gs = h["_scenario"]({{"stop": stop}})
jac = h["_scenario"]({{"stop": stop, "scheme": "jacobi"}})
out["steps"] = gs.n_steps
with tempfile.TemporaryDirectory() as work:
    out["floor"] = h["bench_fmi_floor"](Path(work), floor_calls)
print("RESULT " + json.dumps(out))
"""

# one whole run in a process of its own (as ``auv-cosim run``): its run phase [s]
_RUN_CHILD = """
import json, runpy
from pathlib import Path
fmu_dir = Path({tree!r}) / "build" / "fmus"
h = runpy.run_path({harness!r})
kind, scheme = {kind!r}.split("_")
sc = h["_scenario"]({{"stop": {stop!r}, "scheme": scheme}})
seconds = (h["time_master"](sc, fmu_dir)[1] if kind == "master" else h["time_direct"](sc))
print("RESULT " + json.dumps(seconds))
"""
RUNS = ("master_gs", "master_jacobi", "direct_gs", "direct_jacobi")

# the recorded runs of the identity check, written as raw doubles into a folder
_IDENTITY_CHILD = """
import sys
from pathlib import Path
from fmus.build import build_all, is_stale
from orchestrator.auv.direct import run_direct
from orchestrator.core.scenario import load_scenario
from orchestrator.core.master import Master
from orchestrator.core.recorder import MemoryRecorder
from orchestrator.core.signals import reset_pythonfmu_at_exit
from orchestrator.core.system import free_system, load_system
stop, out = {stop!r}, Path({out!r})
fmu_dir = Path({tree!r}) / "build" / "fmus"
if is_stale(fmu_dir):
    build_all(fmu_dir)
reset_pythonfmu_at_exit()
for scheme in ("gs", "jacobi"):
    sc = load_scenario("paper", {{"stop": stop, "scheme": scheme, "record_interval": 0.01}})
    with open(out / f"direct_{{scheme}}.bin", "wb") as fh:
        run_direct(sc).data.tofile(fh)
    system = load_system(sc, fmu_dir)
    rec = MemoryRecorder(every=1)
    try:
        Master(system, [rec]).run()
    finally:
        free_system(system)
    with open(out / f"master_{{scheme}}.bin", "wb") as fh:
        rec.data.tofile(fh)
print("RESULT done")
"""


def _child(tree: Path, code: str, timeout: float = 1800.0) -> str:
    """Run ``code`` with ``tree`` first on the path and as the working folder; its RESULT."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    proc = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True,
                          text=True, timeout=timeout)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"benchmark child in {tree} failed ({proc.returncode}): "
                           f"{proc.stderr.strip()[-2000:]}")
    return lines[-1][len("RESULT "):]


def _median(xs: List[float]) -> float:
    return statistics.median(xs)


def _calls_summary(runs: List[Dict[str, Any]], key: str) -> Dict[str, Any]:
    """Medians of one per-call timing (``key``: calls, calls_jacobi) over the repetitions."""
    first = runs[0][key]
    return {
        "fmu_us_per_step": {k: _median([r[key]["fmu_us_per_step"][k] for r in runs])
                            for k in first["fmu_us_per_step"]},
        "in_process_us_per_step": {
            k: _median([r[key]["in_process_us_per_step"][k] for r in runs])
            for k in first["in_process_us_per_step"]},
        # medians of the per-repetition totals (not sums of medians)
        "fmu_total_us": _median([r[key]["fmu_total_us"] for r in runs]),
        "in_process_total_us": _median([r[key]["in_process_total_us"] for r in runs]),
        "overhead_us": _median([r[key]["overhead_us"] for r in runs]),
        # the least loaded repetition's figures (noise only adds time): for reading the medians
        "best_overhead_us": min(r[key]["overhead_us"] for r in runs),
        "best_in_process_total_us": min(r[key]["in_process_total_us"] for r in runs),
    }


def _summary(runs: List[Dict[str, Any]], stop: float) -> Dict[str, Any]:
    """Medians over the repetitions of one tree."""
    steps = runs[0]["steps"]
    floor = {k: _median([r["floor"]["us_per_call"][k] for r in runs])
             for k in runs[0]["floor"]["us_per_call"]}
    out: Dict[str, Any] = {
        **_calls_summary(runs, "calls"),   # Gauss-Seidel at the top level
        "jacobi": _calls_summary(runs, "calls_jacobi"),
        "floor_us_per_call": floor,
        "floor_9_calls_us": _median([r["floor"]["us_per_macro_step_9_calls"] for r in runs]),
        "values_per_call": runs[0]["calls"]["values_per_call"],
        "timing_us_per_call": _median([r["calls"]["timing_us_per_call"] for r in runs]),
        "bridge_us_per_call": {k: _median([r["floor"]["bridge_us_per_call"][k] for r in runs])
                               for k in runs[0]["floor"]["bridge_us_per_call"]},
        "runs_s": {}, "reps": len(runs), "simulated_s": stop,
    }
    for key in ("master_gs", "master_jacobi", "direct_gs", "direct_jacobi"):
        xs = [r[f"{key}_s"] for r in runs]
        med = _median(xs)
        out["runs_s"][key] = {"median": med, "min": min(xs), "max": max(xs),
                              "real_time_factor": stop / med, "us_per_step": 1e6 * med / steps}
    for scheme, key in (("gs", "calls"), ("jacobi", "calls_jacobi")):
        # whole run: master time per step minus the in-process component work per step
        per_rep = [1e6 * r[f"master_{scheme}_s"] / steps - r[key]["in_process_total_us"]
                   for r in runs]
        out[f"overhead_run_{scheme}_us"] = _median(per_rep)
    from benchmarks.run import bridge_floor

    out["bridge_floor_us"] = bridge_floor({"bridge_us_per_call": out["bridge_us_per_call"]},
                                          out["values_per_call"])
    out["bridge_floor_9_calls_us"] = sum(out["bridge_floor_us"].values())
    return out


def _targets(after: Dict[str, Any]) -> List[Dict[str, Any]]:
    """The three targets with their measured values (medians) and pass/fail.

    ``best`` is the same figure from the least loaded repetition (lowest value; for the
    real-time factor, the fastest run), for reading the medians of a shared machine.
    """
    floor = after["floor_9_calls_us"]
    limit = TARGETS["overhead_over_floor_max"] * floor
    rows = []
    for calls, label in ((after, "Gauss-Seidel"), (after["jacobi"], "Jacobi")):
        v = calls["overhead_us"]
        rows.append({"target": f"FMI overhead per step, per-call sum ({label})", "value_us": v,
                     "best": calls["best_overhead_us"],
                     "limit": f"<= {TARGETS['overhead_over_floor_max']:g} x floor = "
                              f"{limit:.1f} us", "ratio_to_floor": v / floor,
                     "pass": v <= limit})
    for calls, label in ((after, "Gauss-Seidel"), (after["jacobi"], "Jacobi")):
        comp = calls["in_process_total_us"]
        rows.append({"target": f"components' own cost per step, in-process ({label})",
                     "value_us": comp, "best": calls["best_in_process_total_us"],
                     "limit": f"<= {TARGETS['components_us_max']:g} us",
                     "pass": comp <= TARGETS["components_us_max"]})
    for scheme, label in (("gs", "Gauss-Seidel"), ("jacobi", "Jacobi")):
        rtf = after["runs_s"][f"master_{scheme}"]["real_time_factor"]
        best = after["simulated_s"] / after["runs_s"][f"master_{scheme}"]["min"]
        rows.append({"target": f"real-time factor, master {label}", "value": rtf, "best": best,
                     "limit": f">= {TARGETS['rtf_min']:g}", "pass": rtf >= TARGETS["rtf_min"]})
    for scheme, label in (("gs", "Gauss-Seidel"), ("jacobi", "Jacobi")):
        v = after[f"overhead_run_{scheme}_us"]
        rows.append({"target": f"(for comparison) FMI overhead per step, whole run ({label}): "
                               "master us/step - components", "value_us": v,
                     "limit": f"<= {limit:.1f} us", "ratio_to_floor": v / floor,
                     "pass": v <= limit})
    return rows


def _compare(a: Path, b: Path) -> Dict[str, Any]:
    """Values of two raw double files: how many differ, and the largest relative difference."""
    x, y = array("d"), array("d")
    x.frombytes(a.read_bytes())
    y.frombytes(b.read_bytes())
    if len(x) != len(y):
        return {"values": [len(x), len(y)], "same_length": False}
    differ, worst = 0, 0.0
    for u, v in zip(x, y):
        if u == v or (math.isnan(u) and math.isnan(v)):
            continue
        differ += 1
        worst = max(worst, abs(u - v) / max(abs(u), abs(v)))
    return {"values": len(x), "same_length": True, "differ": differ,
            "max_relative_difference": worst}


def identity(baseline: Path, stop: float) -> Dict[str, Any]:
    """Direct loop and master, both schemes, recorded at every step: this tree vs baseline."""
    with tempfile.TemporaryDirectory() as work:
        dirs = {}
        for label, tree in (("before", baseline), ("after", ROOT)):
            d = Path(work) / label
            d.mkdir()
            _child(tree, _IDENTITY_CHILD.format(stop=stop, out=str(d), tree=str(tree)))
            dirs[label] = d
        return {"simulated_s": stop, "recorded": "every step (h = 0.01 s)",
                **{name: _compare(dirs["before"] / f"{name}.bin", dirs["after"] / f"{name}.bin")
                   for name in ("direct_gs", "direct_jacobi", "master_gs", "master_jacobi")}}


def _instructions(trees: Dict[str, Path], values: Dict[str, int]) -> Dict[str, Any]:
    """Section "instructions" (:mod:`benchmarks.instructions`), or why it could not run."""
    from benchmarks import instructions
    from benchmarks.run import _BRIDGE_SLAVE, _build_bench_fmu

    why = instructions.available()
    if why:
        return {"skipped": why}
    names = list(dict.fromkeys(key.rsplit(" ", 1)[0] for key in values))
    counts = [[values[f"{n} set"], values[f"{n} get"]] for n in names]
    try:
        with tempfile.TemporaryDirectory() as work:
            bridge = _build_bench_fmu(Path(work) / "bridge", "bench_bridge_slave.py",
                                      _BRIDGE_SLAVE)
            return instructions.count_instructions(
                trees, {k: t / "build" / "fmus" for k, t in trees.items()}, counts, bridge)
    except Exception as exc:  # noqa: BLE001 - the timings are kept; the report names why
        return {"error": f"{type(exc).__name__}: {exc}"}


def bench_speed_ab(baseline: Optional[Path], reps: int, stop: float, calls_stop: float,
                   floor_calls: int, identity_stop: float, count_instructions: bool = True
                   ) -> Dict[str, Any]:
    """Before/after timings (alternating children), the targets, the identity check.

    Parameters
    ----------
    baseline : Path, optional
        Source tree of the code before (None: this tree only, no before column).
    reps : int
        Repetitions per tree.
    stop : float
        Simulated time of the master and direct runs [s].
    calls_stop : float
        Simulated time of the per-call timing [s].
    floor_calls : int
        Calls per call type of the floor measurement.
    identity_stop : float
        Simulated time of the identity check [s] (0: skipped).
    count_instructions : bool
        Also count the instructions per step with callgrind (:mod:`benchmarks.instructions`;
        about a minute per tree).
    """
    trees = {"after": ROOT} if baseline is None else {"before": baseline, "after": ROOT}
    harness = str(ROOT / "benchmarks" / "run.py")
    runs: Dict[str, List[Dict[str, Any]]] = {k: [] for k in trees}
    load = []
    t0 = time.perf_counter()
    for rep in range(reps):
        order = list(trees) if rep % 2 == 0 else list(reversed(trees))  # ABBA
        for label in order:
            load.append(os.getloadavg()[0])
            code = _TIMING_CHILD.format(tree=str(trees[label]), harness=harness, stop=stop,
                                        calls_stop=calls_stop, floor_calls=floor_calls)
            result = json.loads(_child(trees[label], code))
            for kind in (RUNS if rep % 2 == 0 else tuple(reversed(RUNS))):
                result[f"{kind}_s"] = json.loads(_child(trees[label], _RUN_CHILD.format(
                    tree=str(trees[label]), harness=harness, kind=kind, stop=stop)))
            runs[label].append(result)
    res: Dict[str, Any] = {
        "baseline": None if baseline is None else str(baseline), "reps": reps,
        "simulated_s": stop, "calls_simulated_s": calls_stop, "step_s": 0.01,
        "load_average_1min": {"min": min(load), "median": _median(load), "max": max(load)},
        "cores": os.cpu_count(), "targets": TARGETS,
    }
    for label, rs in runs.items():
        res[label] = _summary(rs, stop)
    res["target_rows"] = _targets(res["after"])
    res["timing_wall_s"] = time.perf_counter() - t0
    if count_instructions:
        res["instructions"] = _instructions(trees, res["after"]["values_per_call"])
    if baseline is not None and identity_stop > 0:
        res["identity"] = identity(baseline, identity_stop)
    return res


def _call_type(key: str) -> str:
    return {"set": "fmi2SetReal (1 value)", "doStep": "fmi2DoStep",
            "get": "fmi2GetReal (1 value)"}[key.rsplit(" ", 1)[1]]


def markdown(res: Dict[str, Any]) -> str:
    """The before/after report."""
    after, before = res["after"], res.get("before")
    floor = after["floor_us_per_call"]
    ld = res["load_average_1min"]
    lines = [
        "# Speed of the FMU route, before and after (issue #12)", "",
        f"{res['date']} on {res['host']} ({res['machine']}); load average (1 min) while "
        f"measuring {ld['min']:.2f} ... {ld['max']:.2f} (median {ld['median']:.2f}) on "
        f"{res['cores']} cores shared with other work, so single figures are noisy: medians of "
        f"{res['reps']} repetitions per tree, the trees alternating (ABBA). Paper's case, "
        f"h = {res['step_s']} s; per-call timing over {res['calls_simulated_s']:g} s "
        f"(no profiler); runs over {res['simulated_s']:g} s.",
        "", f"Before: `{res['baseline']}` (the code at the start of the issue). After: this "
        "tree. Made with `python -m benchmarks.run --only speed_ab --baseline DIR` (see "
        "`benchmarks/speed_ab.py`).", "",
        "## Per FMI call (us per macro step)", "",
        "The floor is one call of that type into a do-nothing pythonfmu FMU (one value; "
        "pythonfmu's own accessors; called as the master calls: fmi2DoStep through fmpy's "
        "ctypes prototype, the getters and setters bare, their arguments converted once), "
        "the basis of the targets. The bridge "
        "floor is the same call with the number of values the real call moves (n) into an "
        "FMU whose accessors do no work at all: pythonfmu's C++ bridge and ctypes alone, "
        "what no master or adapter can remove (a line a + b n fitted over 1 to 16 values).",
        "",
        "| call | n | GS before | GS after | Jacobi before | Jacobi after | floor | "
        "bridge floor (n) | GS after - bridge floor |", "|---|---|---|---|---|---|---|---|---|"]

    def fmt(d: Optional[Dict[str, Any]], *path: str) -> str:
        if d is None:
            return "-"
        for p in path:
            d = d[p]
        return f"{d:.1f}"

    bj = before["jacobi"] if before else None
    bridge = after["bridge_floor_us"]
    for key, v in after["fmu_us_per_step"].items():
        fl = floor[_call_type(key)]
        n = after["values_per_call"][key]
        lines.append(f"| {key} | {n if n else '-'} | {fmt(before, 'fmu_us_per_step', key)} | "
                     f"{v:.1f} | {fmt(bj, 'fmu_us_per_step', key)} | "
                     f"{after['jacobi']['fmu_us_per_step'][key]:.1f} | {fl:.2f} | "
                     f"{bridge[key]:.2f} | {v - bridge[key]:.1f} |")
    fb9 = after["bridge_floor_9_calls_us"]
    lines.append(f"| **all 9 calls** | | {fmt(before, 'fmu_total_us')} | "
                 f"{after['fmu_total_us']:.1f} | {fmt(bj, 'fmu_total_us')} | "
                 f"{after['jacobi']['fmu_total_us']:.1f} | {after['floor_9_calls_us']:.1f} | "
                 f"{fb9:.1f} | {after['fmu_total_us'] - fb9:.1f} |")
    lines += ["", "The same component work in-process (us per step), timed in lock-step with "
              "the calls above:", "",
              "| part | GS before | GS after | Jacobi before | Jacobi after |",
              "|---|---|---|---|---|"]
    for key, v in after["in_process_us_per_step"].items():
        lines.append(f"| {key} | {fmt(before, 'in_process_us_per_step', key)} | {v:.1f} | "
                     f"{fmt(bj, 'in_process_us_per_step', key)} | "
                     f"{after['jacobi']['in_process_us_per_step'][key]:.1f} |")
    lines.append(f"| **components, total** | {fmt(before, 'in_process_total_us')} | "
                 f"{after['in_process_total_us']:.1f} | {fmt(bj, 'in_process_total_us')} | "
                 f"{after['jacobi']['in_process_total_us']:.1f} |")
    lines.append(f"| **overhead (calls - components)** | {fmt(before, 'overhead_us')} | "
                 f"{after['overhead_us']:.1f} | {fmt(bj, 'overhead_us')} | "
                 f"{after['jacobi']['overhead_us']:.1f} |")
    lines += ["", "## Whole runs (600 s simulated)", "",
              "| run | before [s] | after [s] | before RTF | after RTF | after us/step |",
              "|---|---|---|---|---|---|"]
    for key, st in after["runs_s"].items():
        bs = before["runs_s"][key] if before else None
        lines.append(f"| {key} | {bs['median']:.2f} | " if bs else f"| {key} | - | ")
        lines[-1] += (f"{st['median']:.2f} | {bs['real_time_factor']:.0f} | " if bs else
                      f"{st['median']:.2f} | - | ")
        lines[-1] += f"{st['real_time_factor']:.0f} | {st['us_per_step']:.1f} |"
    lines += ["", "## Targets", "", "Medians (pass/fail on them); \"best\": the least "
              "loaded of the repetitions.", "",
              "| target | before | after | after, best | limit | |",
              "|---|---|---|---|---|---|"]
    before_rows = _targets(before) if before else None
    for i, row in enumerate(res["target_rows"]):
        unit = " us" if "value_us" in row else ""
        val = row.get("value_us", row.get("value"))
        bval = (before_rows[i].get("value_us", before_rows[i].get("value"))
                if before_rows else None)
        ratio = f" ({row['ratio_to_floor']:.2f} x floor)" if "ratio_to_floor" in row else ""
        best = f"{row['best']:.1f}{unit}" if "best" in row else "-"
        lines.append(f"| {row['target']} | {'-' if bval is None else f'{bval:.1f}{unit}'} | "
                     f"{val:.1f}{unit}{ratio} | {best} | {row['limit']} | "
                     f"{'pass' if row['pass'] else 'FAIL'} |")
    comp, fl9 = after["in_process_total_us"], after["floor_9_calls_us"]
    lines += ["", f"Floor of the 9 calls of a macro step: {fl9:.1f} us (fmi2DoStep "
              f"{floor['fmi2DoStep']:.2f}, fmi2SetReal {floor['fmi2SetReal (1 value)']:.2f}, "
              f"fmi2GetReal {floor['fmi2GetReal (1 value)']:.2f} us per call). With the "
              f"components as measured ({comp:.1f} us) and nothing but that floor on top, the "
              f"real-time factor would be at most {0.01 / ((comp + fl9) * 1e-6):.0f}; with an "
              f"overhead of exactly 2 x floor, {0.01 / ((comp + 2 * fl9) * 1e-6):.0f}. "
              f"The bridge floor of the same 9 calls at the numbers of values they move: "
              f"{fb9:.1f} us; the components and that alone: a real-time factor of at most "
              f"{0.01 / ((comp + fb9) * 1e-6):.0f}. What the calls cost above the bridge floor "
              f"and the components ({after['fmu_total_us'] - fb9 - comp:.1f} us, Gauss-Seidel) "
              "is the adapters' Python (copying values in and out, the output cache, the "
              "checks) and the master's call wrappers. The per-call sums also hold the "
              f"harness's own timing of each call ({after['timing_us_per_call']:.2f} us per "
              f"call, {9 * after['timing_us_per_call']:.1f} us per step: a perf_counter pair "
              "around a Python method call that does nothing), not subtracted; the floors "
              "are timed in plain loops."]
    ins = res.get("instructions")
    if ins and "after" in ins:
        from benchmarks import instructions

        lines += [""] + instructions.markdown(ins)
    elif ins:
        lines += ["", f"Instructions per step were not counted: "
                  f"{ins.get('skipped') or ins.get('error')}."]
    ident = res.get("identity")
    if ident:
        lines += ["", f"## Results unchanged ({ident['simulated_s']:g} s, recorded at every "
                  "step, this tree against the baseline)", "",
                  "| run | values | differing | largest relative difference |",
                  "|---|---|---|---|"]
        for name in ("direct_gs", "direct_jacobi", "master_gs", "master_jacobi"):
            c = ident[name]
            if not c.get("same_length"):
                lines.append(f"| {name} | {c['values']} | lengths differ | - |")
            else:
                lines.append(f"| {name} | {c['values']} | {c['differ']} | "
                             f"{c['max_relative_difference']:.1e} |")
    return "\n".join(lines) + "\n"
