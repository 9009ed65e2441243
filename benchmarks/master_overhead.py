"""The master's own overhead toward the floor (issue #33, item 2): per-step breakdown, before/after.

``python -m benchmarks.master_overhead [--baseline COMMIT] [--reps N] [--stop T] [--out DIR]``
(run by hand; several minutes) checks out ``COMMIT`` (default :data:`BASELINE`, the commit
this work started from) into a temporary ``git worktree``, builds the pure FMUs of each tree
(``AUV_COSIM_PURE=1``: the pure route; the compiled route is measured by
:mod:`benchmarks.compiled`), and times the paper's case (h = 0.01 s, ``--stop`` s) in child
processes, the two trees alternating in ABBA order over the repetitions, so a slow phase of
a shared machine hits both. Every figure is a median over the repetitions of a child's CPU
time (``time.process_time``) per macro step. Writes ``master-overhead.json`` and
``master-overhead.md`` into ``--out`` (default ``benchmarks/results``).

Per repetition and tree, one child (:data:`_TIMED_CHILD`) times, after a first run of 1 s
(imports, FMU loading):

* the API's run (``orchestrator.api.run``: what ``auv-cosim run`` does: FMUs, master, the
  CSV recorder and the metrics, summary.json): a run of STOP s less one of 1 s, so loading,
  set-up and the summary cancel out;
* the master's run phase (``Master.run``) over a loaded system with the observers of
  :func:`orchestrator.run.run_scenario` added one by one: none, the CSV recorder, the recorder
  and the metrics. Their differences are the recorder's and the metrics' cost per step.

and a second child (:data:`_SPLIT_CHILD`) splits the step of the full observer set with
timers (``time.perf_counter``, exclusive time: a wrapped call's own time less that of the
wrapped calls inside it; the timers' own cost is calibrated in the child and taken off):
the FMI calls from the master (fmpy's ctypes call, the status shim, pythonfmu's C++ bridge:
everything but the Python callbacks), the adapters' Python (``fmus/slave_base.py``'s
``get_real``, ``set_real``, ``do_step``: copying values in and out, the output cache, the
input and time checks), the components (the adapters' ``evaluate`` / ``advance`` hooks and
the pure models under them), the master's own Python (``Master.step``: the wiring loops,
the slice copies between the caches; and the run loop around it), the recorder and the
metrics. The shares are then applied to the child's own CPU time of the same run without
timers (timers change what they time: the split is a share, the total is the CPU time).

The floor is :func:`benchmarks.run.bench_fmi_floor` (this tree's harness): the 9 calls of a
step (set, doStep, get per FMU) into a do-nothing pythonfmu FMU, and the same calls at the
numbers of values the real calls move into an FMU whose accessors do no work (the bridge
floor), timed here in CPU time (the harness's loops with their clock replaced by
``time.process_time``; medians of 7 interleaved rounds).

With valgrind (``--instructions``, default when it is installed), the instructions per macro
step of the API's observer set (recorder and metrics) and of the bare master are counted for
both trees (callgrind, macro steps 100 to 1100, :mod:`benchmarks.instructions`' toggle): a
ratio the machine's load cannot move.

Nothing here changes what is computed: both trees' results.csv of the timed runs are
compared (SHA-256) and reported.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

ROOT = Path(__file__).resolve().parent.parent
#: the commit the master-overhead work started from (branch master-overhead)
BASELINE = "6ae1c8e"
HARNESS = str(Path(__file__).resolve().parent / "run.py")

# the observers of run_scenario (orchestrator/run.py), built the way it builds them
_OBSERVERS = r"""
def observers(kind, sc, system, out):
    from orchestrator.auv.metrics import MetricsObserver, delta_0_of, extremes
    from orchestrator.auv.roles import roles_of_system
    from orchestrator.core.recorder import CsvRecorder
    roles = roles_of_system(system)
    obs = []
    if kind in ("recorder", "recorder+metrics"):
        obs.append(CsvRecorder(out, every=sc.record_every, extremes=extremes(roles)))
    if kind == "recorder+metrics":
        obs.append(MetricsObserver(delta_0=delta_0_of(sc, system, roles),
                                   criteria=sc.tables["verdict"], roles=roles))
    return obs
"""

# one repetition's totals in one tree (the tree's packages first on sys.path)
_TIMED_CHILD = _OBSERVERS + r"""
import hashlib, json, sys, tempfile, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
stop, fmu_dir = float(sys.argv[2]), sys.argv[3]
from orchestrator.api import run
from orchestrator.core.master import Master
from orchestrator.core.scenario import load_scenario
from orchestrator.core.signals import reset_pythonfmu_at_exit
from orchestrator.core.system import free_system, load_system
run("paper", stop=1.0, fmu_dir=fmu_dir, build=False)  # warm: the imports of a first run
out = {}
cpu = []
with tempfile.TemporaryDirectory() as tmp:
    for s in (1.0, stop):
        t0 = time.process_time()
        r = run("paper", stop=s, fmu_dir=fmu_dir, build=False, out=Path(tmp) / str(s))
        cpu.append(time.process_time() - t0)
    out["digest"] = hashlib.sha256((Path(tmp) / str(stop) / "results.csv").read_bytes()).hexdigest()
sc = load_scenario("paper", {"stop": stop})
out["api"] = (cpu[1] - cpu[0]) / (sc.n_steps - 100) * 1e6
reset_pythonfmu_at_exit()
for kind in ("none", "recorder", "recorder+metrics"):
    system = load_system(sc, Path(fmu_dir))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            master = Master(system, observers(kind, sc, system, Path(tmp)))
            t0 = time.process_time()
            master.run()
            out[kind] = (time.process_time() - t0) / sc.n_steps * 1e6
    finally:
        free_system(system)
print("RESULT " + json.dumps(out))
"""

# the split of one step with exclusive timers (see the module notes); works on both trees: the
# master's plans (orchestrator.core.master._Plan) are wrapped, then bound again where the tree
# binds them into flat tuples (Master._bind_steps)
_SPLIT_CHILD = _OBSERVERS + r"""
import json, sys, tempfile, time
from collections import defaultdict
from pathlib import Path
sys.path.insert(0, sys.argv[1])
stop, fmu_dir = float(sys.argv[2]), Path(sys.argv[3])
from orchestrator.core.master import Master
from orchestrator.core.scenario import load_scenario
from orchestrator.core.signals import reset_pythonfmu_at_exit
from orchestrator.core.system import free_system, load_system
reset_pythonfmu_at_exit()
pc = time.perf_counter
acc, calls, children = defaultdict(float), defaultdict(int), defaultdict(int)
stack = []  # per open wrapped call: [time of the wrapped calls inside, their number]

def wrap(key, f):
    def timed(*a):
        stack.append([0.0, 0])
        t = pc()
        try:
            return f(*a)
        finally:
            dt = pc() - t
            inner, n = stack.pop()
            acc[key] += dt - inner
            calls[key] += 1
            children[key] += n
            if stack:
                stack[-1][0] += dt
                stack[-1][1] += 1
    return timed

def instrument(master, obs):
    for o in obs:  # (finish: the recorder's last rows, written there)
        o.observe = wrap(type(o).__name__, o.observe)
        o.finish = wrap(type(o).__name__, o.finish)
    master.initialize = wrap("master initialize", master.initialize)
    for plan in master._plans.values():
        plan.sets = [(wrap("fmi set", c), *rest) for c, *rest in plan.sets]
        plan.hot = [(wrap("fmi get", c), n) for c, n in plan.hot]
        plan.full = [(wrap("fmi get (full rows)", c), n) for c, n in plan.full]
        plan.do_step = wrap("fmi doStep", plan.do_step)
    if hasattr(master, "_bind_steps"):
        master._bind_steps()
    master.step = wrap("master step", master.step)
    seen = set()
    for name, mod in list(sys.modules.items()):  # each FMU's bundled adapters
        base = getattr(mod, "ComponentSlave", None)
        if name.endswith(".slave_base") and isinstance(base, type) and id(base) not in seen:
            seen.add(id(base))
            for meth in ("get_real", "set_real", "do_step", "get_integer", "get_boolean"):
                setattr(base, meth, wrap("adapters", getattr(base, meth)))
    for name, mod in list(sys.modules.items()):
        for cls in list(vars(mod).values()) if name.count(".") == 0 else ():
            if (isinstance(cls, type) and "evaluate" in vars(cls) and id(cls) not in seen
                    and any(b.__name__ == "ComponentSlave" for b in cls.__mro__[1:])):
                seen.add(id(cls))
                cls.evaluate = wrap("components", cls.evaluate)
                cls.advance = wrap("components", cls.advance)

def one(timers):
    sc = load_scenario("paper", {"stop": stop})
    system = load_system(sc, fmu_dir)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            obs = observers("recorder+metrics", sc, system, Path(tmp))
            master = Master(system, obs)
            if timers:
                instrument(master, obs)
            t0, c0 = pc(), time.process_time()
            master.run()
            return pc() - t0, time.process_time() - c0, sc.n_steps
    finally:
        free_system(system)

one(False)  # warm
_, cpu, n = one(False)
wall, _, _ = one(True)
# the timers' own cost: a timed call of nothing (its own share) and, around one timed call, the
# share its caller is charged for it
acc_run = dict(acc); calls_run = dict(calls); children_run = dict(children)
acc.clear(); calls.clear(); children.clear()
nothing = wrap("inner", lambda: None)
outer = wrap("outer", lambda: nothing())
bare = lambda: None
plain = lambda: bare()
N = 50000
for _ in range(N):
    outer()
t0 = pc()
for _ in range(N):
    plain()
plain_s = (pc() - t0) / N
own = acc["inner"] / N
charged = max(0.0, acc["outer"] / N - plain_s)
split = {}
for key, s in acc_run.items():
    split[key] = max(0.0, s - calls_run[key] * own - children_run[key] * charged)
top = sum(n_ for k, n_ in calls_run.items()
          if k in ("master step", "master initialize") or k.endswith(("Recorder", "Observer")))
split["run loop"] = max(0.0, wall - sum(acc_run.values()) - top * charged)
total = sum(split.values())
print("RESULT " + json.dumps({"cpu_us": cpu / n * 1e6, "wall_timed_us": wall / n * 1e6,
                               "timer_own_us": own * 1e6, "timer_charged_us": charged * 1e6,
                               "calls_per_step": {k: v / n for k, v in calls_run.items()},
                               "share": {k: v / total for k, v in split.items()}}))
"""

# the floor: this tree's harness, the do-nothing FMU and the bridge FMU (benchmarks/run.py)
_FLOOR_CHILD = r"""
import json, runpy, sys, tempfile, time, types
from pathlib import Path
h = runpy.run_path(sys.argv[1])
# timed in CPU time, as everything else here (the harness's loops use perf_counter)
h["_time_calls"].__globals__["time"] = types.SimpleNamespace(perf_counter=time.process_time)
with tempfile.TemporaryDirectory() as work:
    f = h["bench_fmi_floor"](Path(work), int(sys.argv[2]))
    values = json.loads(sys.argv[3])
    f["bridge_at_values"] = h["bridge_floor"](f, values)
print("RESULT " + json.dumps(f))
"""

# callgrind: instructions per step of the master with the API's observers, steps K_ON..K_OFF
_COUNT_CHILD = _OBSERVERS + r"""
import ctypes, sys, tempfile
from pathlib import Path
sys.path.insert(0, {tree!r})
toggle = ctypes.CDLL({lib!r}).cg_toggle
kind, k_on, k_off = {kind!r}, {k_on!r}, {k_off!r}
from orchestrator.core.master import Master
from orchestrator.core.observer import Observer
from orchestrator.core.scenario import load_scenario
from orchestrator.core.signals import reset_pythonfmu_at_exit
from orchestrator.core.system import free_system, load_system

class Toggle(Observer):
    def observe(self, k, t, master):
        if k == k_on or k == k_off:
            toggle()

reset_pythonfmu_at_exit()
sc = load_scenario("paper", {{"stop": (k_off + 5) * 0.01}})
system = load_system(sc, Path({fmu_dir!r}))
try:
    with tempfile.TemporaryDirectory() as tmp:
        Master(system, observers(kind, sc, system, Path(tmp)) + [Toggle()]).run()
finally:
    free_system(system)
print("RESULT done")
"""
COUNTED = ("none", "recorder", "recorder+metrics")
K_ON, K_OFF = 100, 1100

#: the parts of the split, in the order of the table, with what each holds
PARTS = {
    "fmi": "FMI calls (fmpy's ctypes call, status shim, pythonfmu's C++ bridge)",
    "adapters": "adapters' Python (fmus/slave_base.py: get_real, set_real, do_step)",
    "components": "components (the adapters' evaluate/advance hooks and the models)",
    "master": "master's own Python (Master.step's wiring loops and copies, the run loop)",
    "recorder": "CSV recorder (extremes, rows, CSV text)",
    "metrics": "metrics observer (KPIs, verdict evidence)",
}


def _env(pure: bool = True) -> Dict[str, str]:
    env = dict(os.environ, AUV_COSIM_PURE="1" if pure else "0", PYTHONHASHSEED="0")
    env.pop("PYTHONPATH", None)
    return env


def _child(code: str, args: Sequence[str], cwd: Path, timeout: float = 3600) -> Any:
    proc = subprocess.run([sys.executable, "-c", code, *args], env=_env(), cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)
    line = next((ln for ln in reversed(proc.stdout.splitlines()) if ln.startswith("RESULT ")),
                None)
    if proc.returncode != 0 or line is None:
        raise RuntimeError(f"child in {cwd} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(line[len("RESULT "):])


def group(share: Dict[str, float]) -> Dict[str, float]:
    """The timers' keys of :data:`_SPLIT_CHILD` summed into the :data:`PARTS` (shares)."""
    out = {part: 0.0 for part in PARTS}
    for key, value in share.items():
        if key.startswith("fmi"):
            out["fmi"] += value
        elif key in ("adapters", "components"):
            out[key] += value
        elif key in ("master step", "master initialize", "run loop"):
            out["master"] += value
        elif key.endswith("Recorder"):
            out["recorder"] += value
        elif key.endswith("Observer"):
            out["metrics"] += value
        else:
            raise KeyError(f"a timer of no part: {key!r}")
    return out


def abba(reps: int) -> List[Sequence[str]]:
    """The order of the trees in each repetition: before, after; after, before; ..."""
    return [("before", "after") if k % 2 == 0 else ("after", "before") for k in range(reps)]


def _worktree(commit: str, where: Path) -> Path:
    tree = where / "baseline"
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), commit], cwd=ROOT,
                   check=True, capture_output=True, text=True, timeout=300)
    return tree


def _build(tree: Path, out: Path) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "fmus.build", "--out", str(out)], cwd=tree,
                          env=dict(_env(), PYTHONPATH=str(tree)), capture_output=True,
                          text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"building the FMUs of {tree} failed:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def _instructions(trees: Dict[str, Path], fmus: Dict[str, Path], work: Path
                  ) -> Dict[str, Dict[str, float]]:
    from benchmarks.instructions import _toggle_library

    lib = _toggle_library(work)
    out: Dict[str, Dict[str, float]] = {}
    for label, tree in trees.items():
        out[label] = {}
        for kind in COUNTED:
            code = _COUNT_CHILD.format(tree=str(tree), lib=str(lib), kind=kind, k_on=K_ON,
                                       k_off=K_OFF, fmu_dir=str(fmus[label]))
            proc = subprocess.run(
                ["valgrind", "--tool=callgrind", "--collect-atstart=no",
                 "--callgrind-out-file=/dev/null", sys.executable, "-c", code],
                cwd=tree, env=_env(), capture_output=True, text=True, timeout=3600)
            m = re.search(r"Collected\s*:\s*(\d+)", proc.stderr)
            if proc.returncode != 0 or "RESULT done" not in proc.stdout or m is None:
                raise RuntimeError(f"callgrind child {label} {kind} failed:\n"
                                   f"{proc.stderr[-2000:]}")
            out[label][kind] = int(m.group(1)) / (K_OFF - K_ON)
    return out


def _load() -> Optional[float]:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def measure(baseline: str, reps: int, stop: float, instructions: bool) -> Dict[str, Any]:
    """Build both trees' FMUs, time them ABBA, split the step, count instructions."""
    commit = subprocess.run(["git", "rev-parse", "--short", baseline], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout.strip()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                          capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=ROOT, capture_output=True, text=True).stdout.strip())
    with tempfile.TemporaryDirectory(prefix="auv-bench-mo-") as tmp:
        work = Path(tmp)
        trees = {"before": _worktree(commit, work), "after": ROOT}
        try:
            fmus = {label: work / f"fmus-{label}" for label in trees}
            build_s = {label: _build(tree, fmus[label]) for label, tree in trees.items()}
            values = _values(trees["after"], fmus["after"])
            floor = _child(_FLOOR_CHILD, [HARNESS, "70000", json.dumps(values)], ROOT)
            timed: Dict[str, List[Dict[str, Any]]] = {label: [] for label in trees}
            split: Dict[str, List[Dict[str, Any]]] = {label: [] for label in trees}
            loads = [_load()]
            for order in abba(reps):
                for label in order:
                    timed[label].append(_child(_TIMED_CHILD, [str(trees[label]), str(stop),
                                                              str(fmus[label])], trees[label]))
                for label in reversed(order):
                    split[label].append(_child(_SPLIT_CHILD, [str(trees[label]), str(stop),
                                                              str(fmus[label])], trees[label]))
                loads.append(_load())
            counts = _instructions(trees, fmus, work) if instructions else None
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(trees["before"])],
                           cwd=ROOT, capture_output=True, timeout=300)
    return summarize(timed, split, floor, counts, {
        "when": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.machine(),
        "python": platform.python_version(), "cpus": os.cpu_count(), "reps": reps,
        "stop_s": stop, "baseline": commit, "head": head + (" (with changes)" if dirty else ""),
        "build_s": build_s, "load_1min": [x for x in loads if x is not None],
        "command": "python -m benchmarks.master_overhead " + " ".join(sys.argv[1:])})


_VALUES_CHILD = _OBSERVERS + r"""
import json, sys, tempfile
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from orchestrator.core.master import Master
from orchestrator.core.scenario import load_scenario
from orchestrator.core.signals import reset_pythonfmu_at_exit
from orchestrator.core.system import free_system, load_system
reset_pythonfmu_at_exit()
sc = load_scenario("paper", {"stop": 1.0})
system = load_system(sc, Path(sys.argv[2]))
try:
    with tempfile.TemporaryDirectory() as tmp:
        master = Master(system, observers("recorder+metrics", sc, system, Path(tmp)))
        values = {}
        for inst in master.order:
            values[f"{inst.name} set"] = sum(len(s) for _, _, s in inst.inputs.values())
            values[f"{inst.name} doStep"] = 0
            values[f"{inst.name} get"] = sum(p.n_hot for p in inst.outputs.values())
finally:
    free_system(system)
print("RESULT " + json.dumps(values))
"""


def _values(tree: Path, fmu_dir: Path) -> Dict[str, int]:
    """Values each FMI call of a step moves (the API's observers: the hot outputs)."""
    return _child(_VALUES_CHILD, [str(tree), str(fmu_dir)], tree)


def summarize(timed: Dict[str, List[Dict[str, Any]]], split: Dict[str, List[Dict[str, Any]]],
              floor: Dict[str, Any], counts: Optional[Dict[str, Dict[str, float]]],
              head: Dict[str, Any]) -> Dict[str, Any]:
    """Medians, the per-step breakdown of each tree and the ratios (JSON-ready)."""
    med = {label: {k: statistics.median(r[k] for r in rs) for k in
                   ("api", "none", "recorder", "recorder+metrics")}
           for label, rs in timed.items()}
    breakdown = {}
    for label, rs in split.items():
        shares = [group(r["share"]) for r in rs]
        cpu = statistics.median(r["cpu_us"] for r in rs)
        breakdown[label] = {"cpu_us": cpu, "parts_us": {
            part: cpu * statistics.median(s[part] for s in shares) for part in PARTS}}
    digests = {label: sorted({r["digest"] for r in rs}) for label, rs in timed.items()}
    floor_9 = floor["us_per_macro_step_9_calls"]
    bridge_n = sum(floor["bridge_at_values"].values())
    out = {**head, "us_per_step": med, "breakdown": breakdown,
           "floor_us": {"do_nothing_9_calls": floor_9, "bridge_at_values": bridge_n,
                        "per_call": floor["us_per_call"]},
           "ratio_before_over_after": {k: med["before"][k] / med["after"][k]
                                       for k in med["before"]},
           "results_identical": digests["before"] == digests["after"]
           and len(digests["after"]) == 1,
           "raw": {"timed": timed, "split": split}}
    if counts is not None:
        out["instructions_per_step"] = counts
        out["instructions_ratio_before_over_after"] = {
            k: counts["before"][k] / counts["after"][k] for k in counts["before"]}
    return out


def markdown(r: Dict[str, Any]) -> str:
    """The results as a Markdown page."""
    b, a = r["us_per_step"]["before"], r["us_per_step"]["after"]
    loads = r["load_1min"]
    load = (f"{min(loads):.2f} ... {max(loads):.2f} (median {statistics.median(loads):.2f})"
            if loads else "not known")
    lines = [
        "# The master's own overhead toward the floor (issue #33, item 2)", "",
        f"`{r['command'].strip()}`, {r['when']}, {r['machine']}, Python {r['python']}, "
        f"{r['cpus']} CPUs, pure route (`AUV_COSIM_PURE=1`). Before: `{r['baseline']}` (a "
        f"temporary `git worktree`); after: `{r['head']}`. The paper's case, {r['stop_s']:g} s "
        f"at h = 0.01 s; medians of {r['reps']} child processes per tree, the trees "
        "alternating (ABBA); CPU time (`time.process_time`) per macro step.", "",
        f"**Machine load**: the 1-minute load average during the runs was {load} on "
        f"{r['cpus']} cores shared with other work (other engineers' test suites): absolute "
        "figures move with it by tens of per cent; CPU time is less exposed than wall time "
        "and the ratios are of runs alternated in one command"
        + (", and the instruction counts below do not depend on it." if
           "instructions_per_step" in r else "."), "",
        "## Per step [us, CPU time]", "",
        "| run | before | after | before / after |", "|---|---|---|---|"]
    names = {"api": "`auv-cosim run` (API's run: master, CSV recorder, metrics, summary)",
             "none": "master alone (no observer)", "recorder": "master + CSV recorder",
             "recorder+metrics": "master + CSV recorder + metrics (run_scenario's observers)"}
    for k, label in names.items():
        lines.append(f"| {label} | {b[k]:.1f} | {a[k]:.1f} | "
                     f"{r['ratio_before_over_after'][k]:.3f} |")
    lines += ["", "From these: the recorder costs "
              f"{b['recorder'] - b['none']:.1f} us per step before, "
              f"{a['recorder'] - a['none']:.1f} after; the metrics "
              f"{b['recorder+metrics'] - b['recorder']:.1f} before, "
              f"{a['recorder+metrics'] - a['recorder']:.1f} after.", "",
              "## Breakdown of a step (master + recorder + metrics)", "",
              "Exclusive time of each part, measured with timers in a second child per "
              "repetition and applied as shares to that child's CPU time of the same run "
              "without timers (the timers' own cost, calibrated in the child, is taken off).",
              "", "| part | before [us] | after [us] | before - after |", "|---|---|---|---|"]
    bb, ab = r["breakdown"]["before"], r["breakdown"]["after"]
    for part, label in PARTS.items():
        x, y = bb["parts_us"][part], ab["parts_us"][part]
        lines.append(f"| {label} | {x:.1f} | {y:.1f} | {x - y:+.1f} |")
    lines.append(f"| **total (CPU time of the run)** | {bb['cpu_us']:.1f} | {ab['cpu_us']:.1f} "
                 f"| {bb['cpu_us'] - ab['cpu_us']:+.1f} |")
    f = r["floor_us"]
    lines += ["", f"**Floor**: the 9 calls of a step into a do-nothing pythonfmu FMU "
              f"({', '.join(f'{k} {v:.2f}' for k, v in f['per_call'].items())} us per call): "
              f"{f['do_nothing_9_calls']:.1f} us per step; the same calls at the numbers of "
              f"values the real calls move, into an FMU whose accessors do no work (the "
              f"bridge floor: ctypes and pythonfmu's C++ alone): {f['bridge_at_values']:.1f} "
              "us (CPU time, this tree's harness, benchmarks/run.py). The FMI calls' "
              "part above is to be read against the bridge floor; the adapters' and the "
              "master's parts are what lies above it and the components."]
    if "instructions_per_step" in r:
        ib, ia = r["instructions_per_step"]["before"], r["instructions_per_step"]["after"]
        lines += ["", "## Instructions per macro step (callgrind, macro steps "
                  f"{K_ON} to {K_OFF}: independent of the load)", "",
                  "| run | before [k] | after [k] | before / after |", "|---|---|---|---|"]
        for k in COUNTED:
            lines.append(f"| {names[k]} | {ib[k] / 1e3:.1f} | {ia[k] / 1e3:.1f} | "
                         f"{ib[k] / ia[k]:.3f} |")
    lines += ["", "results.csv of the timed runs identical between the trees: "
              f"**{r['results_identical']}** (SHA-256)."]
    return "\n".join(lines) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the benchmark and write its results."""
    from benchmarks.instructions import available

    ap = argparse.ArgumentParser(prog="python -m benchmarks.master_overhead",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default=BASELINE, help="the commit timed as 'before'")
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--stop", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--instructions", action=argparse.BooleanOptionalAction,
                    default=available() is None, help="count instructions with callgrind")
    args = ap.parse_args(argv)
    r = measure(args.baseline, args.reps, args.stop, args.instructions)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "master-overhead.json").write_text(json.dumps(r, indent=2) + "\n")
    (args.out / "master-overhead.md").write_text(markdown(r))
    print(markdown(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
