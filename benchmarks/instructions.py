"""Instructions per macro step, counted by callgrind: a figure the machine's load cannot move.

On a shared virtual machine the wall time of the same run varies by tens of per cent from one
minute to the next (the host's load is invisible inside: the load average stays below 1 while
a step takes 60 or 100 us). ``valgrind --tool=callgrind`` counts the instructions the CPU
executes instead, which depend only on the binary and its inputs: a before/after ratio of
instruction counts is repeatable to well under 1 %, whatever else the machine does.

Each figure is one child process under callgrind with collection off at the start
(``--collect-atstart=no``); a tiny C library (``CALLGRIND_TOGGLE_COLLECT``, compiled here from
valgrind's ``callgrind.h``) switches it on after macro step :data:`K_ON` and off after
:data:`K_OFF`, so only those steps are counted (no start-up, loading or initialization):

* ``master_gs``, ``master_jacobi``: :class:`orchestrator.core.master.Master` over the paper's case
  with a :class:`~orchestrator.core.recorder.MemoryRecorder` (every 10th step) as in the timed
  runs, the toggles in an observer after it;
* ``components``: the same component work in-process, Gauss-Seidel order (plant step and
  outputs, target and sensor, controller evaluate, advance, evaluate), as
  :func:`benchmarks.run.bench_calls` times it;
* ``bridge_floor``: the 9 calls of a step (set, doStep, get per instance, at the numbers of
  values the master's calls move, called as the master calls them) into the do-nothing bridge
  FMU of :func:`benchmarks.run.bench_fmi_floor`: the floor in instructions.

Instructions are not time (cache misses, branch mispredictions and the CPU's clock are not in
them), so these figures accompany the timings; they do not replace the real-time factor.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

K_ON, K_OFF = 100, 1100  # counted: the macro steps after K_ON up to K_OFF (1000 steps)
# this tree's harness (benchmarks/run.py): the children of every tree count the same loops
HARNESS = str(Path(__file__).resolve().parent / "run.py")

_TOGGLE_C = """
#include <valgrind/callgrind.h>
void cg_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }
"""

_CHILD = """
import ctypes, sys
from pathlib import Path
toggle = ctypes.CDLL({lib!r}).cg_toggle
what, fmu_dir, k_on, k_off = {what!r}, Path({fmu_dir!r}), {k_on!r}, {k_off!r}
from orchestrator.core.scenario import load_scenario
h = 0.01
stop = (k_off + 5) * h
if what.startswith("master"):
    from orchestrator.core.master import Master
    from orchestrator.core.observer import Observer
    from orchestrator.core.recorder import MemoryRecorder
    from orchestrator.core.signals import reset_pythonfmu_at_exit
    from orchestrator.core.system import free_system, load_system

    class Toggle(Observer):
        def observe(self, k, t, master):
            if k == k_on or k == k_off:
                toggle()

    reset_pythonfmu_at_exit()
    sc = load_scenario("paper", {{"stop": stop, "scheme": what.split("_")[1]}})
    system = load_system(sc, fmu_dir)
    try:
        Master(system, [MemoryRecorder(every=10), Toggle()]).run()
    finally:
        free_system(system)
elif what == "components":  # the in-process loop of benchmarks.run.bench_calls
    import runpy
    harness = runpy.run_path({harness!r})
    loop = harness["in_process_loop"](load_scenario("paper", {{"stop": stop}}))
    plant, ctrl, x, p_out = loop.plant, loop.ctrl, loop.x, loop.p_out
    sense, ctrl_in = loop.sense, loop.ctrl_in
    c_out = ctrl.evaluate(ctrl_in(sense(0, 0.0, p_out), p_out))
    for j in range(1, k_off + 2):
        t = j * h
        x = plant.step(t - h, x, h, c_out[0:3])
        p_out = plant.outputs(x)
        c_in = ctrl_in(sense(j, t, p_out), p_out)
        ctrl.evaluate(c_in)
        ctrl.advance(h)
        c_out = ctrl.evaluate(c_in)
        if j == k_on or j == k_off:
            toggle()
else:  # bridge_floor: the 9 calls of a step into the do-nothing bridge FMU, as the master
    import runpy
    from functools import partial
    harness = runpy.run_path({harness!r})
    counts = {counts!r}  # (set values, get values) per instance
    slave = harness["started_slave"](Path({bridge!r}), "bridge")
    dll, comp = slave.fmu.dll, slave.fmu.component
    vr_in = (ctypes.c_uint * 16)(*range(16))
    vr_out = (ctypes.c_uint * 16)(*range(16, 32))
    vals = (ctypes.c_double * 16)()
    bare_call = harness["bare_call"]
    plan = [(bare_call(dll.fmi2SetReal, comp, vr_in, n_set, vals),
             partial(dll.fmi2DoStep, comp),
             bare_call(dll.fmi2GetReal, comp, vr_out, n_get, vals)) for n_set, n_get in counts]
    for k in range(1, k_off + 2):
        t = (k - 1) * h
        for set_, do, get in plan:
            set_()
            do(t, h, 1)
            get()
        if k == k_on or k == k_off:
            toggle()
    slave.free()
print("RESULT done")
"""


def available() -> Optional[str]:
    """Why instructions cannot be counted here, or None if they can."""
    if shutil.which("valgrind") is None:
        return "valgrind is not installed"
    if not Path("/usr/include/valgrind/callgrind.h").exists():
        return "valgrind's callgrind.h is not installed (/usr/include/valgrind)"
    if shutil.which("cc") is None:
        return "no C compiler (cc)"
    return None


def _toggle_library(work: Path) -> Path:
    src, lib = work / "cg_toggle.c", work / "libcg_toggle.so"
    src.write_text(_TOGGLE_C)
    subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True,
                   capture_output=True, timeout=120)
    ctypes.CDLL(str(lib))  # loads (outside valgrind the request is a no-op)
    return lib


def _count(tree: Path, code: str, work: Path, label: str,
           env_extra: Optional[Dict[str, str]] = None) -> int:
    """Instructions collected by callgrind in one child (``code`` run from ``tree``)."""
    out = work / f"callgrind.{label}.out"
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONHASHSEED="0", **(env_extra or {}))
    proc = subprocess.run(
        ["valgrind", "--tool=callgrind", "--collect-atstart=no",
         f"--callgrind-out-file={out}", sys.executable, "-c", code],
        cwd=tree, env=env, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0 or "RESULT done" not in proc.stdout:
        raise RuntimeError(f"callgrind child {label} in {tree} failed ({proc.returncode}): "
                           f"{proc.stderr.strip()[-1500:]}")
    m = re.search(r"Collected\s*:\s*(\d+)", proc.stderr)
    if m is None:
        raise RuntimeError(f"callgrind child {label}: no 'Collected' line in its output")
    out.unlink(missing_ok=True)
    return int(m.group(1))


WHATS = ("master_gs", "master_jacobi", "components")


def count_instructions(trees: Dict[str, Path], fmu_dirs: Dict[str, Path],
                       counts: List[List[int]], bridge_fmu: Optional[Path],
                       k_on: int = K_ON, k_off: int = K_OFF,
                       whats: Sequence[str] = WHATS,
                       envs: Optional[Dict[str, Dict[str, str]]] = None) -> Dict[str, Any]:
    """Instructions per macro step of each tree (master GS, Jacobi, components) and the floor.

    Parameters
    ----------
    trees : dict
        Label ("before", "after") -> source tree.
    fmu_dirs : dict
        Label -> the tree's built FMUs.
    counts : list of [int, int]
        Per instance, the values its set and get move per step (for the floor).
    bridge_fmu : Path, optional
        The bridge FMU of :func:`benchmarks.run.bench_fmi_floor` (None: no floor counted).
    k_on, k_off : int
        Counted: the macro steps after ``k_on`` up to ``k_off``.
    whats : sequence of str
        The figures of each tree (of :data:`WHATS`).
    envs : dict, optional
        Label -> environment variables of that label's children (e.g. the components'
        route, ``AUV_COSIM_PURE``), over this process's.

    Returns
    -------
    dict
        ``{label: {"master_gs", "master_jacobi", "components": instructions per step},
        "bridge_floor": instructions per step, "steps": steps counted}``.
    """
    steps = k_off - k_on
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        lib = _toggle_library(work)
        jobs = []
        for label, tree in trees.items():
            for what in whats:
                jobs.append((label, what, tree, _CHILD.format(
                    lib=str(lib), what=what, fmu_dir=str(fmu_dirs[label]), k_on=k_on,
                    k_off=k_off, counts=counts, bridge="", harness=HARNESS)))
        if bridge_fmu is not None:
            jobs.append(("floor", "bridge_floor", next(iter(trees.values())), _CHILD.format(
                lib=str(lib), what="bridge_floor", fmu_dir="", k_on=k_on, k_off=k_off,
                counts=counts, bridge=str(bridge_fmu), harness=HARNESS)))
        # callgrind's counts do not depend on what else runs: use both cores
        with ThreadPoolExecutor(max_workers=max(1, min(2, os.cpu_count() or 1))) as pool:
            got = list(pool.map(lambda j: _count(j[2], j[3], work, f"{j[0]}-{j[1]}",
                                                 (envs or {}).get(j[0])), jobs))
    res: Dict[str, Any] = {"steps": steps, "k_on": k_on, "k_off": k_off}
    for (label, what, _, _), n in zip(jobs, got):
        if label == "floor":
            res["bridge_floor"] = n / steps
        else:
            res.setdefault(label, {})[what] = n / steps
    return res


def markdown(res: Dict[str, Any]) -> List[str]:
    """The section of the speed report (lines)."""
    before, after = res.get("before"), res["after"]
    lines = ["## Instructions per macro step (callgrind: independent of the machine's load)", "",
             f"Counted over the {res['steps']} macro steps after step {res['k_on']} (nothing "
             "else: no start-up or initialization); see `benchmarks/instructions.py`. "
             "Thousands of instructions per step.", "",
             "| figure | before | after | after / before |", "|---|---|---|---|"]
    rows = [("master, Gauss-Seidel", "master_gs"), ("master, Jacobi", "master_jacobi"),
            ("components in-process (Gauss-Seidel order)", "components")]
    for name, key in rows:
        b = before[key] if before else None
        a = after[key]
        lines.append(f"| {name} | {'-' if b is None else f'{b / 1e3:.1f}'} | {a / 1e3:.1f} | "
                     f"{'-' if b is None else f'{a / b:.3f}'} |")
    b_over = before["master_gs"] - before["components"] if before else None
    a_over = after["master_gs"] - after["components"]
    lines.append(f"| FMI route above the components (master GS - components) | "
                 f"{'-' if b_over is None else f'{b_over / 1e3:.1f}'} | {a_over / 1e3:.1f} | "
                 f"{'-' if b_over is None else f'{a_over / b_over:.3f}'} |")
    fl = res["bridge_floor"]
    lines += ["", f"The bridge floor (the 9 calls of a step into the do-nothing bridge FMU at "
              f"the same numbers of values): {fl / 1e3:.1f} thousand instructions per step; "
              f"the FMI route above the components is {a_over / fl:.2f} x that floor."]
    return lines


def value_counts(fmu_dir: Path) -> List[List[int]]:
    """Per instance of the paper's case, [values set, values read] per macro step."""
    from benchmarks.run import _scenario
    from orchestrator.core.master import Master
    from orchestrator.core.system import free_system, load_system

    system = load_system(_scenario({"stop": 1.0}), fmu_dir)
    try:
        master = Master(system, [])
        return [[sum(len(src) for _, _, src in inst.inputs.values()),
                 sum(port.n_hot for port in inst.outputs.values())] for inst in master.order]
    finally:
        free_system(system)


def main() -> int:
    """A quick look: this tree only, printed."""
    from benchmarks.run import _BRIDGE_SLAVE, _build_bench_fmu, _fmu_dir

    why = available()
    if why:
        print(f"cannot count instructions: {why}", file=sys.stderr)
        return 1
    root = Path(__file__).resolve().parent.parent
    fmu_dir = _fmu_dir()
    with tempfile.TemporaryDirectory() as tmp:
        bridge = _build_bench_fmu(Path(tmp) / "bridge", "bench_bridge_slave.py", _BRIDGE_SLAVE)
        result = count_instructions({"after": root}, {"after": fmu_dir},
                                    value_counts(fmu_dir), bridge)
    print(json.dumps(result, indent=2))
    print("\n".join(markdown(result)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
