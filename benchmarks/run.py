"""Benchmarks: speed, where the time goes, cost growth, co-simulation accuracy, memory.

``python -m benchmarks.run [--quick] [--out DIR] [--reps N]`` writes
``DIR/<date>-<host>.json`` and ``.md`` (default ``benchmarks/results/``) and prints the table.
Every speed figure is measured in this process, in the same command, so ratios compare like
with like; the machine's load is whatever it is, so repetitions report medians and spreads.

1. Speed on the paper's case (600 s, h = 0.01 s): (a) the project's fmpy master with the three
   FMUs (Gauss-Seidel as in the paper's scenario, and Jacobi), (b) the direct in-process loop
   of the same components (the floor of this design), (c) libcosim running the exported SSP
   (its fixed-step algorithm is Jacobi). Run phase only (after loading); loading is reported
   apart.
2. Where the time goes: cProfile of the FMU master; time inside the components (plant step,
   target + sensor, controller evaluate + advance) against everything else (the FMI layers:
   master, fmpy/ctypes, pythonfmu's wrapper and the adapters), per macro step; and, without a
   profiler, the wall time of each FMI call of each instance beside the same component work
   timed in-process.
3. Cost growth: wall time against simulated time and against the step; least-squares line
   wall = a + b * steps and the log-log slope (1 = linear). On scenarios/robust.toml (the
   paper's law is singular at 628.68 s on the paper's case, so it cannot run 2000 s).
4. Accuracy: the co-simulation against a monolithic reference of the same sampled-data
   system: the plant integrated by scipy's DOP853 (rtol 1e-10, atol 1e-12) between samples,
   the controller and sensor evaluated at every sample with the inputs of that sample
   (tau_k = g(x_k, y_k), x_k+1 = F(x_k, y_k)). Error in position and in delta over the first
   seconds, for steps 0.1 ... 0.001 s, both schemes; observed order from a log-log fit.
5. Memory: peak RSS of one paper run (a child process), and RSS over back-to-back runs in one
   process (instantiate, run, free).
6. FMI floor: the cost of one call into a do-nothing pythonfmu FMU (the part of the overhead
   that no master or adapter can remove), and the same calls with 1 to 16 values into an FMU
   whose accessors do no work (pythonfmu's bridge alone: the floor at any number of values).
7. ``--only speed_ab --baseline DIR`` (:mod:`benchmarks.speed_ab`): the code in DIR against
   this tree, alternating child processes: each FMI call against the floor, the component
   work in-process, whole runs, the targets of issue #12, an identity check of the results
   and the instructions per step counted by callgrind (:mod:`benchmarks.instructions`, not
   moved by the machine's load; ``--no-instructions`` leaves them out); writes ``speed.json``
   and ``speed.md``.
"""

from __future__ import annotations

import argparse
import cProfile
import ctypes
import datetime as _dt
import gc
import json
import logging
import math
import os
import platform
import pstats
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

ROOT = Path(__file__).resolve().parent.parent
log = logging.getLogger("benchmarks.run")
RESULTS = ROOT / "benchmarks" / "results"

TARGETS = {"a_over_b_max": 1.25, "a_over_c_max": 1.0, "rtf_min": 300.0}


# -- helpers ----------------------------------------------------------------------------------
def _scenario(overrides: Dict[str, Any], name: str = "paper"):
    from orchestrator.core.scenario import load_scenario

    return load_scenario(name, overrides)


# The cost-growth runs go to 2000 s: the paper's law on the paper's case pitches through the
# Euler singularity at 628.68 s (a `singular` run, docs/robust-mode.md), so they run the robust
# mode on a vehicle (scenarios/robust.toml, tracked to 3000 s at every step size used here).
GROWTH_SCENARIO = "robust"


def _fmu_dir() -> Path:
    from fmus.build import build_all, is_stale

    out = ROOT / "build" / "fmus"
    if is_stale(out):
        build_all(out)
    return out


def time_master(sc, fmu_dir: Path, every: int = 10) -> Tuple[float, float]:
    """(load seconds, run seconds) of the FMU master with an in-memory recorder."""
    from orchestrator.core.master import Master
    from orchestrator.core.recorder import MemoryRecorder
    from orchestrator.core.signals import reset_pythonfmu_at_exit
    from orchestrator.core.system import free_system, load_system

    reset_pythonfmu_at_exit()  # pythonfmu's at-exit use-after-free (orchestrator/core/signals.py)
    t0 = time.perf_counter()
    system = load_system(sc, fmu_dir)
    master = Master(system, [MemoryRecorder(every=every)])
    t1 = time.perf_counter()
    try:
        master.run()
    finally:
        t2 = time.perf_counter()
        free_system(system)
    return t1 - t0, t2 - t1


def time_direct(sc) -> float:
    """Seconds of the direct in-process loop."""
    from orchestrator.auv.direct import run_direct

    t0 = time.perf_counter()
    run_direct(sc)
    return time.perf_counter() - t0


def _stats(xs: Sequence[float]) -> Dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs),
            "spread_pct": 100.0 * (max(xs) - min(xs)) / statistics.median(xs), "n": len(xs)}


# -- 1. speed ---------------------------------------------------------------------------------
def bench_speed(fmu_dir: Path, stop: float, reps: int, work: Path) -> Dict[str, Any]:
    """Wall time and real-time factor of (a) master GS and Jacobi, (b) direct, (c) libcosim."""
    from orchestrator.interop.export import export
    from orchestrator.interop.libcosim_run import available, run_libcosim

    gs, jac = _scenario({"stop": stop}), _scenario({"stop": stop, "scheme": "jacobi"})
    ssp = export(jac, "ssp", work / "paper.ssp", fmu_dir, force=True) if available() else None
    runs: Dict[str, List[float]] = {"a_master_gs": [], "a_master_jacobi": [], "b_direct": [],
                                    "c_libcosim": []}
    loads: Dict[str, List[float]] = {"master": [], "libcosim": []}
    for _ in range(reps):  # interleaved, so slow phases of the machine hit all variants
        load, run = time_master(gs, fmu_dir)
        runs["a_master_gs"].append(run)
        loads["master"].append(load)
        runs["a_master_jacobi"].append(time_master(jac, fmu_dir)[1])
        runs["b_direct"].append(time_direct(gs))
        if ssp is not None:
            t0 = time.perf_counter()
            res = run_libcosim(ssp, stop, jac.step, [], record=False)
            runs["c_libcosim"].append(res.wall_time)
            loads["libcosim"].append(time.perf_counter() - t0 - res.wall_time)
    out: Dict[str, Any] = {"simulated_s": stop, "step_s": gs.step, "reps": reps, "runs": {}}
    for name, xs in runs.items():
        if xs:
            st = _stats(xs)
            st["real_time_factor"] = stop / st["median"]
            st["us_per_step"] = 1e6 * st["median"] / gs.n_steps
            out["runs"][name] = st
    out["load_s"] = {k: statistics.median(v) for k, v in loads.items() if v}
    med = {k: v["median"] for k, v in out["runs"].items()}
    out["ratios"] = {"a_over_b (master GS / direct)": med["a_master_gs"] / med["b_direct"]}
    if "c_libcosim" in med:
        out["ratios"]["a_over_c (master Jacobi / libcosim)"] = (med["a_master_jacobi"]
                                                                / med["c_libcosim"])
        out["ratios"]["a_gs_over_c (master GS / libcosim)"] = (med["a_master_gs"]
                                                               / med["c_libcosim"])
    else:
        out["libcosim"] = "libcosimpy not available on this machine"
    return out


# -- 2. profile -------------------------------------------------------------------------------
_COMPONENT_ENTRIES = {
    "plant (RK4 step)": ("plant.py", "step"),
    "target + sensor": ("sensor.py", "measure"),
    "target trajectory": ("target.py", "__call__"),
    "sensor geometry (3)-(7)": ("sensor.py", "measure_true"),
    "controller evaluate": ("controller.py", "evaluate"),
    "controller advance": ("controller.py", "advance"),
}


def bench_profile(fmu_dir: Path, stop: float) -> Dict[str, Any]:
    """Per macro step: time inside each component against the FMI layers (cProfile)."""
    from orchestrator.core.master import Master
    from orchestrator.core.recorder import MemoryRecorder
    from orchestrator.core.system import free_system, load_system

    sc = _scenario({"stop": stop})
    system = load_system(sc, fmu_dir)
    master = Master(system, [MemoryRecorder(every=10)])
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    try:
        master.run()
    finally:
        prof.disable()
        wall = time.perf_counter() - t0
        free_system(system)
    stats = pstats.Stats(prof)
    total = 0.0
    parts: Dict[str, float] = {}
    for (filename, _line, func), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():
        for label, (fname, fn) in _COMPONENT_ENTRIES.items():
            if filename.endswith(fname) and "components" in filename and func == fn:
                parts[label] = parts.get(label, 0.0) + ct
    profiled_total = sum(v[3] for k, v in stats.stats.items()
                         if k[2] == "run" and k[0].endswith("master.py"))
    total = profiled_total or wall
    sensor_total = parts.pop("target + sensor", 0.0) + parts.get("target trajectory", 0.0) \
        + parts.get("sensor geometry (3)-(7)", 0.0)
    parts.pop("target trajectory", None)
    parts.pop("sensor geometry (3)-(7)", None)
    parts["target + sensor"] = sensor_total
    inside = sum(parts.values())
    n = sc.n_steps
    top = sorted(((v[2], f"{Path(k[0]).name}:{k[2]}") for k, v in stats.stats.items()),
                 reverse=True)[:12]
    note = "cProfile inflates Python call costs; compare the shares, not the absolute us"
    if inside == 0.0:  # the entry points never showed: compiled (Cython's are not profiled)
        return {"simulated_s": stop, "steps": n, "us_per_step_profiled": 1e6 * total / n,
                "us_per_step_by_part": None, "us_per_step_fmi_layers": None,
                "share_components_pct": None, "share_fmi_layers_pct": None,
                "note": "the FMUs' components run compiled, which cProfile does not see: no "
                        "shares (build the FMUs with auv-cosim build --pure to profile them)",
                "top_self_time": [{"function": name, "us_per_step": 1e6 * tt / n}
                                  for tt, name in top]}
    return {
        "simulated_s": stop, "steps": n, "note": note,
        "us_per_step_profiled": 1e6 * total / n,
        "us_per_step_by_part": {k: 1e6 * v / n for k, v in parts.items()},
        "us_per_step_fmi_layers": 1e6 * (total - inside) / n,
        "share_components_pct": 100.0 * inside / total,
        "share_fmi_layers_pct": 100.0 * (total - inside) / total,
        "top_self_time": [{"function": name, "us_per_step": 1e6 * tt / n} for tt, name in top],
    }


def in_process_loop(sc: Any) -> Any:
    """The paper's three components in-process, as the timed loops step them.

    Returns a namespace: ``plant``, ``ctrl`` (the pure models with the scenario's
    parameters), ``x`` and ``p_out`` (the plant's state and outputs at t0), ``sense(j, t,
    pose)`` (target (49) and sensor (3)-(4), (7) at point j: the six measurements) and
    ``ctrl_in(meas, p_out)`` (the controller's 12 inputs). Used by :func:`bench_calls` and the
    instruction counts (:mod:`benchmarks.instructions`), so both count the same work.
    """
    from types import SimpleNamespace

    from components import controller as ctrl_mod
    from components import plant as plant_mod
    from components import sensor as sensor_mod
    from components import target as target_mod

    plant = plant_mod.PlantModel(dict(sc.instances["plant"].parameters))
    sp = sensor_mod.make_sensor_params(dict(sc.instances["target"].parameters))
    traj, sensor = target_mod.Trajectory(sp), sensor_mod.SensorModel(sp)
    ctrl = ctrl_mod.AntsmcController(dict(sc.instances["controller"].parameters))
    x = plant.initial_state()

    def sense(j: int, t: float, pose: Sequence[float]) -> Tuple[float, ...]:
        p_d, v_d = traj(t)
        true = sensor_mod.measure_true(pose[0:3], pose[3], pose[4], p_d, v_d)
        return sensor.measure(j, j, true)[0]

    def ctrl_in(meas: Sequence[float], p: Sequence[float]) -> List[float]:
        return list(meas) + [p[5], p[6], p[7], p[8], p[9], p[3]]

    return SimpleNamespace(plant=plant, ctrl=ctrl, x=x, p_out=plant.outputs(x), sense=sense,
                           ctrl_in=ctrl_in)


def started_slave(path: Path, name: str) -> Any:
    """:func:`orchestrator.core.fmi.load_slave` of ``path``, set up at t = 0 and initialized."""
    from orchestrator.core.fmi import load_slave

    slave = load_slave(path, name)
    fmu = slave.fmu
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
    except BaseException:
        slave.free()
        raise
    return slave


def bench_calls(fmu_dir: Path, stop: float, chunk: int = 100, scheme: str = "gs"
                ) -> Dict[str, Any]:
    """Wall time of each FMI call of each instance per macro step, beside the same work.

    No profiler; ``scheme`` "gs" (Gauss-Seidel: set, doStep, get instance by instance) or
    "jacobi" (all sets, all doSteps, all gets). The FMU route and the same component work
    in-process, in the same order, run in lock-step: ``chunk`` macro steps of one, then the
    same steps of the other, so that a slow phase of a shared machine hits both (the overhead
    is their difference). Per-call figures still vary from run to run (the aggregate much
    less).
    """
    from orchestrator.core.master import Master
    from orchestrator.core.system import free_system, load_system

    sc = _scenario({"stop": stop, "scheme": scheme})
    jacobi = scheme == "jacobi"
    n, h = sc.n_steps, sc.step
    system = load_system(sc, fmu_dir)
    master = Master(system, [])
    pc = time.perf_counter
    fmi: Dict[str, float] = {f"{inst.name} {call}": 0.0 for inst in master.order
                             for call in ("set", "doStep", "get")}
    # the same work in-process, in the same order
    loop = in_process_loop(sc)
    plant, ctrl, x, p_out = loop.plant, loop.ctrl, loop.x, loop.p_out
    sense, ctrl_in = loop.sense, loop.ctrl_in
    direct = {"plant step + outputs": 0.0, "target + sensor": 0.0,
              "controller evaluate + advance": 0.0, "controller evaluate (outputs)": 0.0}

    # the state at t0, as the master's initialization leaves it: outputs for the inputs at t0
    meas = sense(0, sc.start, p_out)
    c_out = ctrl.evaluate(ctrl_in(meas, p_out))
    keys = [(inst, tuple(f"{inst.name} {c}" for c in ("set", "doStep", "get")))
            for inst in master.order]
    values = {}  # values moved per call at a step: every connected input, the hot outputs
    for inst, (k_set, k_do, k_get) in keys:
        values[k_set] = sum(len(sources) for _, _, sources in inst.inputs.values())
        values[k_do] = 0
        values[k_get] = sum(port.n_hot for port in inst.outputs.values())
    try:
        master.initialize()
        k = 0
        while k < n:
            m = min(chunk, n - k)
            for j in range(k, k + m):  # the FMU route
                t = sc.start + j * h
                if jacobi:
                    for inst, (k_set, _, _) in keys:
                        a = pc()
                        master.transfer(inst, t)
                        fmi[k_set] += pc() - a
                    for inst, (_, k_do, _) in keys:
                        a = pc()
                        master._do_step(inst, t, h)
                        fmi[k_do] += pc() - a
                    for inst, (_, _, k_get) in keys:
                        a = pc()
                        master.read(inst, t + h, False)
                        fmi[k_get] += pc() - a
                else:
                    for inst, (k_set, k_do, k_get) in keys:
                        a = pc()
                        master.transfer(inst, t)
                        b = pc()
                        master._do_step(inst, t, h)
                        c = pc()
                        master.read(inst, t + h, False)
                        d = pc()
                        fmi[k_set] += b - a
                        fmi[k_do] += c - b
                        fmi[k_get] += d - c
                master.k += 1
            for j in range(k + 1, k + m + 1):  # the same steps in-process
                t = sc.start + j * h
                if jacobi:  # every input from the outputs at t_{j-1}
                    c_in = ctrl_in(meas, p_out)
                    pose = p_out
                a = pc()
                x = plant.step(t - h, x, h, c_out[0:3])
                p_out = plant.outputs(x)
                b = pc()
                meas = sense(j, t, pose if jacobi else p_out)
                c = pc()
                if not jacobi:
                    c_in = ctrl_in(meas, p_out)
                ctrl.evaluate(c_in)
                ctrl.advance(h)
                d = pc()
                c_out = ctrl.evaluate(c_in)
                e = pc()
                for key, dt in zip(direct, (b - a, c - b, d - c, e - d)):
                    direct[key] += dt
            k += m
    finally:
        free_system(system)
    # what the timing of one call adds by itself: a perf_counter pair around a Python method
    # call that does nothing (in the sums above, not subtracted from them)
    class _Empty:
        def call(self, inst: Any, t: float) -> None:
            pass

    empty, acc = _Empty(), 0.0
    for _ in range(20000):
        a = pc()
        empty.call(None, 0.0)
        acc += pc() - a
    fmi_us = {k: 1e6 * v / n for k, v in fmi.items()}
    direct_us = {k: 1e6 * v / n for k, v in direct.items()}
    return {"simulated_s": stop, "scheme": scheme, "chunk_steps": chunk,
            "values_per_call": values, "timing_us_per_call": 1e6 * acc / 20000,
            "fmu_us_per_step": fmi_us,
            "fmu_total_us": sum(fmi_us.values()),
            "in_process_us_per_step": direct_us,
            "in_process_total_us": sum(direct_us.values()),
            "overhead_us": sum(fmi_us.values()) - sum(direct_us.values())}


_FLOOR_SLAVE = '''
from pythonfmu.fmi2slave import Fmi2Slave, Fmi2Causality, Real


class BenchFloorSlave(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.y = 0.0
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        return True
'''

# The pythonfmu bridge alone: 16 inputs and 16 outputs whose accessors do no work (a slice of
# a list of zeros; a set that keeps nothing). What a call with n values costs in pythonfmu's
# C++ (a Python int and float per value, the call, the conversion back, the log-buffer check)
# and in ctypes: the floor of any adapter, at any number of values.
_BRIDGE_SLAVE = '''
from pythonfmu.fmi2slave import Fmi2Slave, Fmi2Causality, Real

N = 16


class BenchBridgeSlave(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.zeros = [0.0] * N
        for i in range(N):
            setattr(self, f"x{i}", 0.0)
            setattr(self, f"y{i}", 0.0)
            self.register_variable(Real(f"x{i}", causality=Fmi2Causality.input))
        for i in range(N):
            self.register_variable(Real(f"y{i}", causality=Fmi2Causality.output))

    def get_real(self, vrs):
        return self.zeros[:len(vrs)]

    def set_real(self, vrs, values):
        pass

    def do_step(self, t, h):
        return True
'''

BRIDGE_COUNTS = (1, 3, 5, 6, 10, 12, 16)  # values per call measured on the bridge


def _build_bench_fmu(src: Path, script: str, text: str) -> Path:
    src.mkdir(exist_ok=True)
    (src / script).write_text(text)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(src / script), "-d",
                    str(src)], check=True, capture_output=True, cwd=src, timeout=300)
    return next(src.glob("*.fmu"))


def _time_calls(calls: int, named: Sequence[Tuple[str, Any]], rounds: int = 7
                ) -> Dict[str, float]:
    """Time per call [us] of each ``(name, call)``: the median of ``rounds`` interleaved rounds.

    Each round times every call ``calls // rounds`` times in turn, so a slow phase of a
    shared machine hits all of them, and the median drops the rounds it hit hardest.
    """
    per = max(1, calls // rounds)
    times: Dict[str, List[float]] = {name: [] for name, _ in named}
    for _ in range(rounds):
        for name, call in named:
            t0 = time.perf_counter()
            for _ in range(per):
                call()
            times[name].append(1e6 * (time.perf_counter() - t0) / per)
    return {name: statistics.median(ts) for name, ts in times.items()}


def bare_call(func: Any, comp: int, *args: Any) -> Any:
    """``func(comp, *args)`` as the master calls a getter or setter: no ctypes prototype.

    The C function behind fmpy's prototype with the instance as ``c_void_p`` and counts as
    ``c_size_t`` bound once (as :func:`orchestrator.core.fmi.bare_function` and the master do; here
    inline, since a baseline tree timed by this harness may have no such function).
    """
    bare = ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(func, ctypes.c_void_p).value)
    conv = [ctypes.c_size_t(a) if isinstance(a, int) else a for a in args]
    return partial(bare, ctypes.c_void_p(comp), *conv)


def bench_fmi_floor(work: Path, calls: int) -> Dict[str, Any]:
    """Cost of one FMI call into a do-nothing pythonfmu FMU (one input, one output).

    This is the floor of any pythonfmu co-simulation: the master makes 9 such calls per macro
    step here (set, doStep, get for each of the three FMUs). Each call is made as the master
    makes it: fmi2DoStep through fmpy's prototype, the getters and setters through
    :func:`bare_call` (no per-call ctypes conversion). ``bridge_us_per_call``: the same
    calls with n values (:data:`BRIDGE_COUNTS`) into an FMU whose accessors do no work at all
    (pythonfmu's C++ bridge and ctypes alone), the floor at the numbers of values the real
    calls move.
    """
    slave = started_slave(_build_bench_fmu(work / "floor", "bench_floor_slave.py",
                                           _FLOOR_SLAVE), "floor")
    try:
        dll, comp = slave.fmu.dll, slave.fmu.component
        vr_in, vr_out = (ctypes.c_uint * 1)(0), (ctypes.c_uint * 1)(1)
        val = (ctypes.c_double * 1)(1.0)
        out = _time_calls(calls, (
            ("fmi2DoStep", partial(dll.fmi2DoStep, comp, 0.0, 0.01, 1)),
            ("fmi2SetReal (1 value)", bare_call(dll.fmi2SetReal, comp, vr_in, 1, val)),
            ("fmi2GetReal (1 value)", bare_call(dll.fmi2GetReal, comp, vr_out, 1, val))))
    finally:
        slave.free()
    bridge = started_slave(_build_bench_fmu(work / "bridge", "bench_bridge_slave.py",
                                            _BRIDGE_SLAVE), "bridge")
    try:
        dll, comp = bridge.fmu.dll, bridge.fmu.component
        n_max = max(BRIDGE_COUNTS)
        vr_in = (ctypes.c_uint * n_max)(*range(n_max))
        vr_out = (ctypes.c_uint * n_max)(*range(n_max, 2 * n_max))
        vals = (ctypes.c_double * n_max)()
        named = [("fmi2DoStep", partial(dll.fmi2DoStep, comp, 0.0, 0.01, 1))]
        for n in BRIDGE_COUNTS:
            named.append((f"fmi2SetReal {n}", bare_call(dll.fmi2SetReal, comp, vr_in, n, vals)))
            named.append((f"fmi2GetReal {n}", bare_call(dll.fmi2GetReal, comp, vr_out, n, vals)))
        bridge_us = _time_calls(calls, named)
    finally:
        bridge.free()
    per_step = 3 * sum(out.values())
    return {"us_per_call": out, "us_per_macro_step_9_calls": per_step,
            "max_real_time_factor_with_zero_model_time": 0.01 / (per_step * 1e-6),
            "bridge_us_per_call": bridge_us}


def bridge_floor(floor: Dict[str, Any], values: Dict[str, int]) -> Dict[str, float]:
    """The bridge's cost of each call of a macro step, at the number of values it moves.

    Parameters
    ----------
    floor : dict
        :func:`bench_fmi_floor`'s result.
    values : dict
        ``"<instance> <set|doStep|get>"`` -> values per call (:func:`bench_calls`).

    Returns
    -------
    dict
        The same keys -> us per call: for sets and gets the least-squares line a + b n over
        the measured counts (the bridge makes one Python object per value, so the cost grows
        by a constant per value; a line smooths the noise of single counts).
    """
    import numpy as np

    bridge = floor["bridge_us_per_call"]
    lines = {}
    for name in ("fmi2SetReal", "fmi2GetReal"):
        pts = [(int(k.rsplit(" ", 1)[1]), v) for k, v in bridge.items() if k.startswith(name)]
        b, a = np.polyfit([n for n, _ in pts], [v for _, v in pts], 1)
        lines[name] = (float(a), float(b))
    out = {}
    for key, n in values.items():
        kind = key.rsplit(" ", 1)[1]
        if kind == "doStep":
            out[key] = bridge["fmi2DoStep"]
        else:
            a, b = lines["fmi2SetReal" if kind == "set" else "fmi2GetReal"]
            out[key] = a + b * n
    return out


# -- 3. cost growth ---------------------------------------------------------------------------
def _fit(xs: Sequence[float], ys: Sequence[float]) -> Dict[str, float]:
    import numpy as np

    x, y = np.asarray(xs, float), np.asarray(ys, float)
    b, a = np.polyfit(x, y, 1)
    resid = y - (a + b * x)
    loglog = float(np.polyfit(np.log(x), np.log(y), 1)[0])
    return {"intercept_s": float(a), "slope_s_per_step": float(b),
            "us_per_step": 1e6 * float(b), "max_rel_residual": float(np.max(np.abs(resid) / y)),
            "loglog_slope": loglog}


def bench_growth(fmu_dir: Path, stops: Sequence[float], steps: Sequence[float],
                 stop_for_steps: float) -> Dict[str, Any]:
    """Wall time of the FMU master against simulated time and against the step."""
    rows_t = []
    for stop in stops:
        sc = _scenario({"stop": stop}, GROWTH_SCENARIO)
        rows_t.append({"simulated_s": stop, "steps": sc.n_steps,
                       "wall_s": time_master(sc, fmu_dir)[1]})
    rows_h = []
    for h in steps:
        sc = _scenario({"stop": stop_for_steps, "step": h, "record_interval": h},
                       GROWTH_SCENARIO)
        rows_h.append({"step_s": h, "steps": sc.n_steps, "wall_s": time_master(sc, fmu_dir)[1]})
    return {
        "scenario": GROWTH_SCENARIO,
        "vs_simulated_time": {"rows": rows_t, "fit": _fit([r["steps"] for r in rows_t],
                                                          [r["wall_s"] for r in rows_t])},
        "vs_step": {"simulated_s": stop_for_steps, "rows": rows_h,
                    "fit": _fit([r["steps"] for r in rows_h], [r["wall_s"] for r in rows_h])},
    }


# -- 4. accuracy ------------------------------------------------------------------------------
def reference_run(h: float, stop: float) -> Dict[str, List[float]]:
    """Monolithic sampled-data reference (see the module notes) on the paper's case."""
    from scipy.integrate import solve_ivp

    from components import controller as ctrl_mod
    from components import plant as plant_mod
    from components import sensor as sensor_mod
    from components import target as target_mod

    sc = _scenario({"stop": stop, "step": h, "record_interval": h})
    plant = plant_mod.PlantModel(dict(sc.instances["plant"].parameters))
    sparams = sensor_mod.make_sensor_params(dict(sc.instances["target"].parameters))
    traj = target_mod.Trajectory(sparams)
    ctrl = ctrl_mod.AntsmcController(dict(sc.instances["controller"].parameters))
    x = plant.initial_state()
    out: Dict[str, List[float]] = {"time": [], "xi": [], "eta": [], "zeta": [], "delta": []}
    for k in range(sc.n_steps + 1):
        t = sc.start + k * h
        y = plant.outputs(x)
        p_d, v_d = traj(t)
        meas = sensor_mod.measure_true(y[0:3], y[3], y[4], p_d, v_d)
        out["time"].append(t)
        for i, name in enumerate(("xi", "eta", "zeta")):
            out[name].append(y[i])
        out["delta"].append(meas[0])
        if k == sc.n_steps:
            break
        c_out = ctrl.evaluate(list(meas) + [y[5], y[6], y[7], y[8], y[9], y[3]])
        tau = c_out[0:3]
        ctrl.advance(h)
        sol = solve_ivp(plant.derivatives, (t, t + h), x, method="DOP853", rtol=1e-10,
                        atol=1e-12, args=(tau, (0.0,) * 5))
        x = list(sol.y[:, -1])
        x[plant_mod.TU], x[plant_mod.TQ], x[plant_mod.TR] = tau
    return out


def bench_accuracy(steps: Sequence[float], horizon: float) -> Dict[str, Any]:
    """Co-simulation (direct loop = FMU route to round-off) against the reference."""
    from orchestrator.auv.direct import run_direct

    rows = []
    for h in steps:
        row: Dict[str, Any] = {"step_s": h}
        try:
            ref = reference_run(h, horizon)
        except (ArithmeticError, ValueError) as exc:  # the sampled-data loop itself diverges
            row["reference"] = f"diverged: {exc}"
            row["gs"] = row["jacobi"] = {"max_position_error_m": None, "max_delta_error_m": None}
            rows.append(row)
            continue
        for scheme in ("gs", "jacobi"):
            sc = _scenario({"stop": horizon, "step": h, "record_interval": h,
                            "scheme": scheme})
            try:
                res = run_direct(sc)
            except (ArithmeticError, ValueError) as exc:
                row[scheme] = {"max_position_error_m": None, "max_delta_error_m": None,
                               "diverged": str(exc)}
                continue
            pos = max(math.dist((a, b, c), (ra, rb, rc)) for a, b, c, ra, rb, rc in zip(
                res.column("plant.xi"), res.column("plant.eta"), res.column("plant.zeta"),
                ref["xi"], ref["eta"], ref["zeta"]))
            dlt = max(abs(a - b) for a, b in zip(res.column("target.delta_true"), ref["delta"]))
            finite = math.isfinite(pos) and math.isfinite(dlt)
            row[scheme] = {"max_position_error_m": pos if finite else None,
                           "max_delta_error_m": dlt if finite else None}
        rows.append(row)
    orders = {}
    for scheme in ("gs", "jacobi"):
        pts = [(r["step_s"], r[scheme]["max_position_error_m"]) for r in rows
               if r[scheme]["max_position_error_m"] and r["step_s"] <= 0.02]
        if len(pts) >= 2:
            import numpy as np

            orders[scheme] = float(np.polyfit(np.log([p[0] for p in pts]),
                                              np.log([p[1] for p in pts]), 1)[0])
    return {"horizon_s": horizon, "reference": "plant by DOP853 rtol 1e-10 between samples, "
            "controller sampled at the same rate", "rows": rows,
            "observed_order_position (fit over h <= 0.02 s)": orders}


# -- 5. memory --------------------------------------------------------------------------------
def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def bench_memory(fmu_dir: Path, stop: float, runs: int, short_stop: float) -> Dict[str, Any]:
    """Peak RSS of one run (child process); RSS over back-to-back runs in this process."""
    code = (f"import resource, sys; sys.path.insert(0, {str(ROOT)!r})\n"
            "from benchmarks.run import _scenario, time_master\n"
            "from pathlib import Path\n"
            f"time_master(_scenario({{'stop': {stop!r}}}), Path({str(fmu_dir)!r}))\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=900, cwd=ROOT)
    peak: Optional[float] = None
    child_error: Optional[str] = None
    try:
        if proc.returncode != 0:
            raise ValueError(f"exit status {proc.returncode}")
        peak = float(proc.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError) as exc:  # the child failed, or printed no figure
        last = (proc.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        child_error = f"the memory child process failed ({exc}): {last}"
        log.warning("%s", child_error)
    sc = _scenario({"stop": short_stop})
    samples = []
    for _ in range(runs):
        time_master(sc, fmu_dir)
        gc.collect()
        samples.append(_rss_mb())
    warm = min(len(samples) - 1, max(1, runs // 10))
    return {"peak_rss_one_run_mb": peak, "child_error": child_error, "one_run_simulated_s": stop,
            "back_to_back_runs": runs, "each_simulated_s": short_stop,
            "rss_mb_after_run": {"first": samples[0], f"after_{warm + 1}": samples[warm],
                                 "last": samples[-1]},
            "growth_mb_after_warmup": samples[-1] - samples[warm],
            "growth_kb_per_run_after_warmup": 1024 * (samples[-1] - samples[warm])
            / max(1, len(samples) - 1 - warm)}


# -- report -----------------------------------------------------------------------------------
def markdown(res: Dict[str, Any]) -> str:
    """The results as a short markdown report."""
    s = res["speed"]
    lines = [f"# Benchmarks {res['date']} on {res['host']} ({res['machine']})", "",
             f"Paper's case, {s['simulated_s']:g} s simulated, h = {s['step_s']} s, "
             f"{s['reps']} repetitions (median, spread = (max - min) / median).", "",
             "| variant | wall [s] | spread | real-time factor | us / step |",
             "|---|---|---|---|---|"]
    for name, st in s["runs"].items():
        lines.append(f"| {name} | {st['median']:.3f} | {st['spread_pct']:.0f} % | "
                     f"{st['real_time_factor']:.0f} | {st['us_per_step']:.1f} |")
    lines += ["", "| ratio | value | target |", "|---|---|---|"]
    for name, val in s["ratios"].items():
        target = ("<= 1.25" if name.startswith("a_over_b") else
                  "<= 1.0" if name.startswith("a_over_c") else "")
        lines.append(f"| {name} | {val:.2f} | {target} |")
    rtf = s["runs"]["a_master_gs"]["real_time_factor"]
    lines.append(f"| real-time factor, master GS | {rtf:.0f} | >= 300 |")
    p = res.get("profile")
    if p and p["share_components_pct"] is None:
        lines += ["", f"Where the time goes (cProfile): not measured: {p['note']}."]
    elif p:
        lines += ["", f"Where the time goes (cProfile, {p['simulated_s']:g} s): components "
                  f"{p['share_components_pct']:.0f} %, FMI layers "
                  f"{p['share_fmi_layers_pct']:.0f} % of {p['us_per_step_profiled']:.0f} "
                  "us per profiled step.", "", "| part | us / step (profiled) |", "|---|---|"]
        for k, v in p["us_per_step_by_part"].items():
            lines.append(f"| {k} | {v:.1f} |")
        lines.append(f"| FMI layers (master, fmpy, pythonfmu, adapters) | "
                     f"{p['us_per_step_fmi_layers']:.1f} |")
    cl = res.get("calls")
    if cl and "fmu_us_per_step" in cl:
        lines += ["", f"FMI calls per macro step (no profiler, {cl['simulated_s']:g} s, "
                  f"Gauss-Seidel): {cl['fmu_total_us']:.1f} us in all, against "
                  f"{cl['in_process_total_us']:.1f} us for the same component work in-process "
                  f"(overhead {cl['overhead_us']:.1f} us).", "",
                  "| call | us / step |", "|---|---|"]
        for k, v in cl["fmu_us_per_step"].items():
            lines.append(f"| {k} | {v:.1f} |")
        for k, v in cl["in_process_us_per_step"].items():
            lines.append(f"| in-process: {k} | {v:.1f} |")
    f = res.get("fmi_floor")
    if f and "us_per_call" in f:
        calls = ", ".join(f"{k} {v:.2f} us" for k, v in f["us_per_call"].items())
        lines += ["", "FMI floor (a do-nothing pythonfmu FMU, called as the master calls): "
                  f"{calls}; 9 calls per macro step = {f['us_per_macro_step_9_calls']:.1f} us, "
                  "so even with zero model time the real-time factor at h = 0.01 s would be "
                  f"at most {f['max_real_time_factor_with_zero_model_time']:.0f}."]
    g = res.get("growth")
    if g:
        ft, fh = g["vs_simulated_time"]["fit"], g["vs_step"]["fit"]
        lines += ["", f"Cost growth ({g.get('scenario', 'paper')}.toml): against simulated time "
                  "(100 ... 2000 s) the wall time is "
                  f"linear, {ft['us_per_step']:.1f} us/step (log-log slope "
                  f"{ft['loglog_slope']:.3f}, max residual {100 * ft['max_rel_residual']:.1f} "
                  f"%); against the step (0.05 ... 0.002 s) {fh['us_per_step']:.1f} us/step "
                  f"(log-log slope {fh['loglog_slope']:.3f} in the number of steps: a step "
                  "longer than the plant's max_substep = 0.01 s costs extra RK4 sub-steps)."]
    a = res.get("accuracy")
    if a:
        lines += ["", f"Accuracy against the sampled-data reference over {a['horizon_s']:g} s "
                  "(max error):", "",
                  "| h [s] | GS position [m] | GS delta [m] | Jacobi position [m] | "
                  "Jacobi delta [m] |", "|---|---|---|---|---|"]

        def fmt(x: Optional[float]) -> str:
            return "diverged" if x is None else f"{x:.2e}"

        for r in a["rows"]:
            lines.append(f"| {r['step_s']} | {fmt(r['gs']['max_position_error_m'])} | "
                         f"{fmt(r['gs']['max_delta_error_m'])} | "
                         f"{fmt(r['jacobi']['max_position_error_m'])} | "
                         f"{fmt(r['jacobi']['max_delta_error_m'])} |")
        orders = a["observed_order_position (fit over h <= 0.02 s)"]
        lines.append("")
        lines.append("Observed order (position): " + ", ".join(
            f"{k} {v:.2f}" for k, v in orders.items()))
    m = res.get("memory")
    if m:
        peak = m["peak_rss_one_run_mb"]
        lines += ["", f"Memory: peak RSS of one {m['one_run_simulated_s']:g} s run "
                  + (f"{peak:.0f} MB" if peak else f"n/a ({m.get('child_error')})")
                  + f"; {m['back_to_back_runs']} back-to-back runs: growth after warm-up "
                  f"{m['growth_mb_after_warmup']:.1f} MB "
                  f"({m['growth_kb_per_run_after_warmup']:.1f} kB per run)."]
    return "\n".join(lines) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the benchmarks and write the results file."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(RESULTS), help="results folder")
    ap.add_argument("--reps", type=int, default=3, help="repetitions of the speed runs")
    ap.add_argument("--quick", action="store_true",
                    help="a tiny case (harness check, seconds; figures meaningless)")
    ap.add_argument("--only", nargs="*", default=None,
                    choices=["speed", "profile", "calls", "fmi_floor", "growth", "accuracy",
                             "memory", "speed_ab"])
    ap.add_argument("--baseline", default=None,
                    help="source tree of the code before (e.g. `git archive cb6bd84 | tar -x "
                         "-C DIR`): section speed_ab (benchmarks/speed_ab.py) times it against "
                         "this tree and writes speed.json / speed.md; selected by default when "
                         "given")
    ap.add_argument("--ab-reps", type=int, default=5,
                    help="repetitions per tree of section speed_ab")
    ap.add_argument("--no-instructions", action="store_true",
                    help="section speed_ab without the instruction counts (callgrind, "
                         "benchmarks/instructions.py; about two minutes)")
    args = ap.parse_args(argv)
    if args.quick:
        cfg = dict(stop=1.0, reps=1, prof=1.0, stops=[0.5, 1.0], steps=[0.02, 0.01],
                   stop_steps=0.5, acc_steps=[0.02, 0.01], horizon=0.2, mem_stop=0.5,
                   mem_runs=3, mem_short=0.1, floor_calls=200)
    else:
        cfg = dict(stop=600.0, reps=args.reps, prof=60.0, stops=[100, 200, 500, 1000, 2000],
                   steps=[0.05, 0.02, 0.01, 0.005, 0.002], stop_steps=50.0,
                   acc_steps=[0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001], horizon=10.0,
                   mem_stop=600.0, mem_runs=200, mem_short=0.5, floor_calls=50_000)
    only = set(args.only or ["speed", "profile", "calls", "fmi_floor", "growth", "accuracy",
                             "memory"] + (["speed_ab"] if args.baseline else []))
    now = _dt.datetime.now()
    header = {"date": now.strftime("%Y-%m-%d %H:%M"), "host": socket.gethostname(),
              "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python "
                         f"{platform.python_version()}", "quick": args.quick}
    out = Path(args.out)
    if "speed_ab" in only:
        from benchmarks import speed_ab

        ab_cfg = (dict(reps=1, stop=1.0, calls_stop=1.0, floor_calls=200, identity_stop=1.0,
                       count_instructions=False)
                  if args.quick else dict(reps=args.ab_reps, stop=600.0, calls_stop=60.0,
                                          floor_calls=50_000, identity_stop=600.0,
                                          count_instructions=not args.no_instructions))
        ab = speed_ab.bench_speed_ab(Path(args.baseline) if args.baseline else None, **ab_cfg)
        ab = {**header, **ab}
        out.mkdir(parents=True, exist_ok=True)
        stem = "speed" + ("-quick" if args.quick else "")
        (out / f"{stem}.json").write_text(json.dumps(ab, indent=2) + "\n")
        text = speed_ab.markdown(ab)
        (out / f"{stem}.md").write_text(text)
        print(text)
        print(f"wrote {out / (stem + '.json')} and .md ({ab['timing_wall_s']:.0f} s of timing)")
        only.discard("speed_ab")
        if not only:
            return 0
    fmu_dir = _fmu_dir()
    res: Dict[str, Any] = {**header, "targets": TARGETS}
    t_all = time.perf_counter()
    sections = {
        "speed": lambda work: bench_speed(fmu_dir, cfg["stop"], cfg["reps"], work),
        "profile": lambda work: bench_profile(fmu_dir, cfg["prof"]),
        "fmi_floor": lambda work: bench_fmi_floor(work, cfg["floor_calls"]),
        "calls": lambda work: bench_calls(fmu_dir, cfg["prof"]),
        "growth": lambda work: bench_growth(fmu_dir, cfg["stops"], cfg["steps"],
                                            cfg["stop_steps"]),
        "accuracy": lambda work: bench_accuracy(cfg["acc_steps"], cfg["horizon"]),
        "memory": lambda work: bench_memory(fmu_dir, cfg["mem_stop"], cfg["mem_runs"],
                                            cfg["mem_short"]),
    }
    with tempfile.TemporaryDirectory() as work:
        for name, func in sections.items():
            if name in only:
                try:
                    res[name] = func(Path(work))
                except Exception as exc:  # noqa: BLE001 - keep the other sections' results
                    res[name] = {"error": f"{type(exc).__name__}: {exc}"}
                    print(f"benchmark section {name} failed: {exc}", file=sys.stderr)
    res["benchmark_wall_s"] = time.perf_counter() - t_all
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{now.strftime('%Y-%m-%d')}-{socket.gethostname()}" + ("-quick" if args.quick
                                                                    else "")
    (out / f"{stem}.json").write_text(json.dumps(res, indent=2) + "\n")
    failed = {k: v["error"] for k, v in res.items() if isinstance(v, dict) and set(v) == {"error"}}
    try:
        text = markdown({k: v for k, v in res.items() if k not in failed})
    except (KeyError, TypeError):  # a section's results lack a figure: the JSON has them all
        text = json.dumps(res, indent=2)
    if failed:
        text += "\nFailed sections (no figures; the JSON has the error):\n" + "".join(
            f"- {k}: {v}\n" for k, v in failed.items())
    (out / f"{stem}.md").write_text(text)
    print(text)
    print(f"wrote {out / (stem + '.json')} and .md ({res['benchmark_wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
