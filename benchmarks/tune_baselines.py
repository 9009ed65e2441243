"""Tuning of the baseline controllers (PID, SMC) on scenarios/robust.toml's vehicle.

``python -m benchmarks.tune_baselines [--stop 200] [--out DIR] [--only pid smc]`` tunes the
inner-loop gains of :class:`components.pid.PidController` and
:class:`components.smc.SmcController` and writes ``DIR/baselines-tuning.md`` and
``DIR/baselines-tuning.json`` (default ``benchmarks/results/``). The defaults in
``components/pid.py`` and ``components/smc.py`` are its result (``docs/baselines.md``).

The case: scenarios/robust.toml (the WL-4 with 100 N / 50 N m limits, a 0.1 s actuator lag,
the current (0.25, 0.1, 0) m/s, the paper's target (49)), the first ``--stop`` seconds
(200 s), h = 0.01 s, the scenario's controller gains of (10)-(14), filter constants and
limits. Everything the outer loop does is the ANTSMC robust mode's; only the inner gains move.

The loop: the components stepped in-process in the master's Gauss-Seidel order (plant ->
target -> controller), as ``orchestrator/auv/direct.py`` does for the ANTSMC controller
(:func:`simulate`); noise-free, so a run is deterministic.

The score (lower is better), every quantity at every step over [0, T]:

    J = sum_j mean(|e_j| / b_j)                       tracking: IAE / T of delta - delta_0,
                                                      alpha, beta, each in units of its band b_j
      + W_ENERGY * sum_i mean((tau_i / tau_i_max)^2)  control energy, per unit of the limits
      + W_BAND * (share of [T_BAND, T] outside the band)

with the paper's band b = (0.05 m, 0.01 rad, 0.01 rad), W_ENERGY = 0.1, W_BAND = 10,
T_BAND = 60 s; a run that fails (pitch singular, target lost beyond 50 m, a non-finite value)
scores FAIL + the share of the run it did not complete.

The search: deterministic coordinate descent over fixed grids (:func:`search_steps`): from
the start point, each coordinate in turn takes the first candidate (grids run from the
mildest gains; the SMC's layer width phi from the thinnest) whose score is within 0.2 % of the
best along it, the others held, for ``ROUNDS`` rounds or until a round changes
nothing. The channels q and r share their gains (nearly the same inertia, the same limit: the
same loop about two axes). PID: (Kp, Ti) as one coordinate, Td another, for u and for q = r;
SMC: (c, a) and phi, with K = a M phi, i.e. a = K / (M phi) is the gain per unit of inertia
inside the boundary layer.

The score is noise-free; the controllers do not model the 0.1 s actuator lag (the plant has
it). Candidates are admitted only with a linear loop bandwidth (Kp for the PID; c + a for the
SMC, whose poles inside the layer are -c and -a) of at most 1 / (2 T_act) = 5 rad/s, so the lag
costs at most atan(0.5) = 27 deg of phase, and, for the PID, a nominal damping ratio
sqrt(Kp Ti) / 2 >= 0.7 (poles of s^2 + Kp s + Kp / Ti).

The scenario's own controller (ANTSMC, robust mode) is scored the same way, as the reference.
About 3-4 minutes on one core (1.6 s per 200 s run).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

from components import controller as antsmc_mod
from components import pid as pid_mod
from components import plant as plant_mod
from components import sensor as sensor_mod
from components import smc as smc_mod
from components import target as target_mod
from components.plant import PlantDomainError
from orchestrator.core.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
SCENARIO = ROOT / "scenarios" / "robust.toml"
BAND = (0.05, 0.01, 0.01)      # m, rad, rad: the paper's band
W_ENERGY = 0.1
W_BAND = 10.0
T_BAND = 60.0                  # s
FAIL = 1000.0
LOST = 50.0                    # m
# scenario parameters of the controller that the baselines share with AntsmcController
SHARED = tuple(v.name for v in pid_mod.bl.PARAMETERS)
ROUNDS = 3

CONTROLLERS = {"pid": (pid_mod.PidController, pid_mod.make_pid_params),
               "smc": (smc_mod.SmcController, smc_mod.make_smc_params)}
# the reference: the scenario's own controller (ANTSMC, robust mode), scored the same way
REFERENCE = (antsmc_mod.AntsmcController, antsmc_mod.make_controller_params)


def base_parameters(path: Path = SCENARIO) -> Dict[str, Dict[str, Any]]:
    """Plant, target and the shared controller parameters of the scenario at ``path``."""
    sc = load_scenario(path)
    table = dict(sc.instances["controller"].parameters)
    return {"plant": dict(sc.instances["plant"].parameters),
            "target": dict(sc.instances["target"].parameters),
            "controller": {k: v for k, v in table.items() if k in SHARED},
            "antsmc": table, "step": sc.step}


def make_controller(kind: str, gains: Dict[str, Any], base: Dict[str, Dict[str, Any]]) -> Any:
    """The pure controller ``kind`` with the scenario's shared parameters and ``gains``.

    ``kind = "antsmc"`` is the scenario's own ANTSMC controller (robust mode), the reference.
    """
    if kind == "antsmc":
        cls, make = REFERENCE
        return cls(make({**base["antsmc"], **gains}))
    cls, make = CONTROLLERS[kind]
    return cls(make({**base["controller"], **gains}))


def closed_loop(kind: str, gains: Dict[str, Any], stop: float,
                base: Dict[str, Dict[str, Any]]
                ) -> Iterator[Tuple[float, Tuple[Any, ...], Tuple[Any, ...], Tuple[Any, ...]]]:
    """(t, plant outputs, true measurement, controller outputs) at every point, t = 0 ... stop.

    Gauss-Seidel as the master (and orchestrator/auv/direct.py): over [t - h, t] the plant steps
    with the commands of t - h, then the controller with its inputs at t. Raises what the
    components raise (PlantDomainError, InputError, OutputError).
    """
    ctrl = make_controller(kind, gains, base)
    plant = plant_mod.PlantModel(dict(base["plant"]))
    traj = target_mod.Trajectory(sensor_mod.make_sensor_params(dict(base["target"])))
    h = base["step"]
    x = plant.initial_state()
    tau: Sequence[float] = (0.0, 0.0, 0.0)
    for k in range(int(round(stop / h)) + 1):
        t = k * h
        if k > 0:
            x = plant.step(t - h, x, h, tau)
        p_out = plant.outputs(x)
        p_d, v_d = traj(t)
        meas = sensor_mod.measure_true(p_out[0:3], p_out[3], p_out[4], p_d, v_d)
        c_in = list(meas) + [p_out[5], p_out[6], p_out[7], p_out[8], p_out[9], p_out[3]]
        if k > 0:
            ctrl.evaluate(c_in)
            ctrl.advance(h)
        out = ctrl.evaluate(c_in)
        tau = out[0:3]
        yield t, p_out, meas, out


def simulate(kind: str, gains: Dict[str, Any], stop: float,
             base: Optional[Dict[str, Dict[str, Any]]] = None) -> Dict[str, Any]:
    """Metrics of :func:`closed_loop` with ``kind`` ("pid", "smc"; "antsmc") and ``gains``.

    Returns
    -------
    dict
        ``score`` (J above), ``iae`` (per error), ``energy`` (per tau, N^2 s or N^2 m^2 s),
        ``out_of_band`` (share of [T_BAND, stop]), ``settling_time`` (last entry into the band,
        None if outside at the end), ``max_after_settling``, ``max_abs_theta_deg``,
        ``failed`` (None or the reason) and ``t_end``.
    """
    base = base or base_parameters()
    limits = [base["plant"][f"tau_{i}_max"] for i in ("u", "q", "r")]
    delta_0 = base["controller"].get("delta_0", 4.0)
    h = base["step"]
    n = int(round(stop / h))
    iae = [0.0, 0.0, 0.0]
    energy = [0.0, 0.0, 0.0]
    norm_energy = 0.0
    outside = 0
    n_band = 0
    last_entry: Optional[float] = None
    inside_prev = False
    theta_max = 0.0
    history: List[Tuple[float, float, float, float]] = []
    failed = None
    k_end = -1
    try:
        for t, p_out, meas, out in closed_loop(kind, gains, stop, base):
            k_end += 1
            tau = out[0:3]
            err = (abs(meas[0] - delta_0), abs(meas[1]), abs(meas[2]))
            inside = all(a <= b for a, b in zip(err, BAND))
            if inside and not inside_prev:
                last_entry = t
            if not inside:
                last_entry = None
            inside_prev = inside
            history.append((t,) + err)
            theta_max = max(theta_max, abs(p_out[3]))
            if meas[0] > LOST:
                failed = f"lost (delta = {meas[0]:.3g} m at {t:.2f} s)"
                break
            w = 0.5 * h if k_end in (0, n) else h  # trapezoidal weights over [0, stop]
            for j in range(3):
                iae[j] += w * err[j]
                energy[j] += w * tau[j] * tau[j]
                norm_energy += w * (tau[j] / limits[j]) ** 2
            if t >= T_BAND - 1e-9:
                n_band += 1
                outside += not inside
    except (PlantDomainError, ValueError) as exc:
        failed = f"{type(exc).__name__}: {exc}"
        k_end += 1
    T = stop
    score = (sum(a / b for a, b in zip(iae, BAND)) / T + W_ENERGY * norm_energy / T
             + W_BAND * (outside / n_band if n_band else 1.0))
    if failed:
        score = FAIL + (n - k_end) / n
    settle = last_entry if not failed else None
    after = None
    if settle is not None:
        after = [max((r[j + 1] for r in history if r[0] >= settle), default=0.0)
                 for j in range(3)]
    return {"score": score, "iae": iae, "energy": energy,
            "out_of_band": outside / n_band if n_band else None, "settling_time": settle,
            "max_after_settling": after, "max_abs_theta_deg": math.degrees(theta_max),
            "failed": failed, "t_end": k_end * h}


# -- the search ---------------------------------------------------------------------------
# A point of the search: gains per channel group, "u" and "qr" (q and r share their gains).
# PID: Kp [1/s], Ti [s], Td [s]. SMC: c [1/s], a = K / (M phi) [1/s] (the gain per unit of
# inertia inside the boundary layer, so that the bandwidth c + a is a sum), phi [m/s, rad/s].
GROUPS = {"u": ("u",), "qr": ("q", "r")}
T_ACT = 0.1      # s: robust.toml's actuator lag, which the controllers do not model
OMEGA_MAX = 1.0 / (2.0 * T_ACT)   # rad/s: the largest admissible loop bandwidth
ZETA_MIN = 0.7   # the PID's nominal damping ratio sqrt(Kp Ti) / 2 at least this
TOL = 0.002      # relative: candidates within this of the best count as ties (first wins)
KP = (0.5, 1.0, 2.0, 3.0, 5.0)
TI = (0.0, 20.0, 10.0, 5.0, 2.0, 1.0, 0.5)       # 0: no integral, then slow to fast
TD = (0.0, 0.05, 0.1, 0.2)
C = (0.0, 0.5, 1.0, 2.0, 3.0, 4.0)
A = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0)
# phi from the thinnest layer on: once the actuator saturates before S leaves the layer, a
# wider layer scores the same and only means a switching term that never acts
PHI = (0.05, 0.1, 0.25, 0.5, 1.0)


def _pid_pair_ok(kp: float, ti: float) -> bool:
    return kp <= OMEGA_MAX and (ti == 0.0 or math.sqrt(kp * ti) / 2.0 >= ZETA_MIN - 1e-12)


def search_steps(kind: str) -> List[Tuple[Tuple[str, ...], List[Tuple[float, ...]]]]:
    """The coordinates of the descent: (gain names, candidate values in order of preference).

    Coupled gains move together, over their admissible pairs: the PID's (Kp, Ti) with
    Kp <= OMEGA_MAX and a damping ratio sqrt(Kp Ti) / 2 >= ZETA_MIN (or Ti = 0), the SMC's
    (c, a) with c + a <= OMEGA_MAX (inside the layer the loop's poles are -c and -a).
    """
    steps: List[Tuple[Tuple[str, ...], List[Tuple[float, ...]]]] = []
    for g in GROUPS:
        if kind == "pid":
            pairs = [(kp, ti) for kp in KP for ti in TI if _pid_pair_ok(kp, ti)]
            steps += [((f"Kp_{g}", f"Ti_{g}"), pairs), ((f"Td_{g}",), [(x,) for x in TD])]
        else:
            pairs = sorted(((c, a) for c in C for a in A if c + a <= OMEGA_MAX + 1e-12),
                           key=lambda ca: (ca[0] + ca[1], ca[0]))
            steps += [((f"c_{g}", f"a_{g}"), pairs), ((f"phi_{g}",), [(x,) for x in PHI])]
    return steps


START = {"pid": {"Kp_u": 1.0, "Ti_u": 10.0, "Td_u": 0.0, "Kp_qr": 1.0, "Ti_qr": 10.0,
                 "Td_qr": 0.0},
         "smc": {"c_u": 0.5, "a_u": 1.0, "phi_u": 0.5, "c_qr": 0.5, "a_qr": 1.0,
                 "phi_qr": 0.5}}


def _inertia(channel: str) -> float:
    return next(v.start for v in smc_mod.PARAMETERS if v.name == pid_mod.bl.INERTIA[channel])


def expand(kind: str, point: Dict[str, float]) -> Dict[str, float]:
    """Controller parameters of a point of the search (SMC: K_i = a M_i phi, M_i default)."""
    out: Dict[str, float] = {}
    for g, channels in GROUPS.items():
        for i in channels:
            if kind == "pid":
                for n in ("Kp", "Ti", "Td"):
                    out[f"{n}_{i}"] = point[f"{n}_{g}"]
            else:
                out[f"c_{i}"] = point[f"c_{g}"]
                out[f"phi_{i}"] = point[f"phi_{g}"]
                out[f"K_{i}"] = point[f"a_{g}"] * _inertia(i) * point[f"phi_{g}"]
    return out


TRACE_KEYS = ("score", "failed", "settling_time", "out_of_band", "wall_time")


def tune(kind: str, stop: float, log: Callable[[str], None] = print,
         rounds: int = ROUNDS) -> Dict[str, Any]:
    """Coordinate descent over :func:`search_steps` from :data:`START`; best point and trace.

    In each round every coordinate in turn takes the first candidate whose score is within
    :data:`TOL` of the best score along it, the others held. Stops after ``rounds`` rounds or
    a round without change.
    """
    base = base_parameters()
    cache: Dict[Tuple[Tuple[str, float], ...], Dict[str, Any]] = {}
    trace: List[Dict[str, Any]] = []

    def score(point: Dict[str, float]) -> float:
        key = tuple(sorted(point.items()))
        if key not in cache:
            t0 = time.perf_counter()
            res = simulate(kind, expand(kind, point), stop, base)
            res["wall_time"] = time.perf_counter() - t0
            cache[key] = res
            trace.append({"point": dict(point), **{k: res[k] for k in TRACE_KEYS}})
            log(f"{kind} {_point(point)}: J = {res['score']:.4g}"
                + (f" ({res['failed']})" if res["failed"] else ""))
        return cache[key]["score"]

    point = dict(START[kind])
    score(point)
    for _ in range(rounds):
        changed = False
        for names, candidates in search_steps(kind):
            scores = [score({**point, **dict(zip(names, c))}) for c in candidates]
            low = min(scores)
            pick = candidates[next(j for j, x in enumerate(scores) if x <= low * (1.0 + TOL))]
            if pick != tuple(point[n] for n in names):
                point.update(zip(names, pick))
                changed = True
        if not changed:
            break
    return {"kind": kind, "best": point, "parameters": expand(kind, point),
            "result": cache[tuple(sorted(point.items()))], "start": START[kind],
            "start_result": cache[tuple(sorted(START[kind].items()))], "runs": len(cache),
            "trace": trace}


# -- the tuned controllers on robust.toml, through the FMUs -----------------------------------
EVALUATED = ("robust", "robust-pid", "robust-smc")
FMU_SECTION = "## On robust.toml through the FMUs"


def evaluate(fmu_dir: Path, stop: Optional[float] = None) -> List[Dict[str, Any]]:
    """The three scenarios of :data:`EVALUATED` through the FMUs; verdicts and metrics.

    As ``auv-cosim run`` does, full length unless ``stop``; every figure at every step.
    """
    import tempfile

    from benchmarks.robust import Peaks
    from orchestrator.run import run_scenario

    rows = []
    for name in EVALUATED:
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml", {"stop": stop} if stop else {})
        peaks = Peaks()
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            out = run_scenario(sc, Path(tmp), fmu_dir, progress=False, figures=False,
                               observers=[peaks])
        m = out.summary["metrics"]
        rows.append({"scenario": name, "controller": sc.instances["controller"].fmu,
                     "stop": sc.stop, "status": out.summary["status"],
                     "verdict": out.summary["verdict"], "settling_time": m["settling_time"],
                     "max_after_settling": m["max_after_settling"],
                     "max_after_60s": m["max_after_60s"], "iae": m["iae"],
                     "controls": m["controls"], "max_abs_theta_deg": math.degrees(peaks.theta_max),
                     "wall_time": time.perf_counter() - t0})
        print(f"{name}: {out.summary['verdict']['reason']}")
    return rows


def fmu_markdown(rows: List[Dict[str, Any]], command: str) -> List[str]:
    """The section of the report on the FMU runs (made by ``command``)."""
    keys = ("delta_minus_delta0", "alpha", "beta")
    lines = [FMU_SECTION, "",
             f"`{command}`: each scenario at full length "
             f"({rows[0]['stop']:g} s, h = 0.01 s) through the FMUs and the project's master, "
             "every figure measured at every communication point.", "",
             "| scenario | controller | verdict | settled [s] | max after settling: delta - "
             "delta_0 [m], alpha, beta [rad] | max after 60 s | IAE delta, alpha, beta | energy "
             "tau_u, tau_q, tau_r | total variation tau_u, tau_q, tau_r | max abs(theta) [deg] "
             "|", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c = r["controls"]
        ms, m60, iae = (r["max_after_settling"] or {}), r["max_after_60s"] or {}, r["iae"]
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {r['verdict']['verdict']} | "
            f"{_f(r['settling_time'], '.2f')} | " + ", ".join(_f(ms.get(k)) for k in keys)
            + " | " + ", ".join(_f(m60.get(k)) for k in keys) + " | "
            + ", ".join(_f(iae.get(k)) for k in keys) + " | "
            + ", ".join(_f(c[t]["energy"]) for t in ("tau_u", "tau_q", "tau_r")) + " | "
            + ", ".join(_f(c[t]["total_variation"]) for t in ("tau_u", "tau_q", "tau_r"))
            + f" | {r['max_abs_theta_deg']:.1f} |")
    return lines + [""]


def write_markdown(res: Dict[str, Any], path: Path) -> None:
    """The tuning report."""
    lines = ["# Tuning of the baseline controllers", "",
             f"Made by `{res['command']}` on {res['date']} ({res['host']}, "
             f"{res['wall_time']:.0f} s wall"
             + (f", {res['cpu_time']:.0f} s CPU" if "cpu_time" in res else "")
             + "). Method and score: the docstring of `benchmarks/tune_baselines.py` and "
             "`docs/baselines.md`.", "",
             f"Case: scenarios/robust.toml, the first {res['stop']:g} s, h = 0.01 s, in-process "
             "loop (noise-free, deterministic). Score J = sum of IAE/T of the three errors in "
             f"units of the band + {W_ENERGY:g} x mean sum (tau_i / tau_i_max)^2 + {W_BAND:g} x "
             f"share of [{T_BAND:g} s, T] outside the band; a failed run scores {FAIL:g}+. "
             f"Admitted: loop bandwidth <= {OMEGA_MAX:g} rad/s in every channel (PID: Kp; SMC: "
             f"c + K / (M phi)), PID damping ratio sqrt(Kp Ti) / 2 >= {ZETA_MIN:g}.", "",
             "Reference, the scenario's own controller (AntsmcController, robust mode):", "",
             HEAD, _row("ANTSMC (robust.toml)", res["reference"]), ""]
    for kind in ("pid", "smc"):
        if kind not in res:
            continue
        r = res[kind]
        best, s = r["result"], r["start_result"]
        lines += [f"## {kind.upper()}", "",
                  f"{r['runs']} runs. Start {_point(r['start'])}: J = {s['score']:.4g}. "
                  f"Best {_point(r['best'])}: **J = {best['score']:.4g}**.", "",
                  "Parameters (the defaults in components/"
                  f"{kind}.py): " + ", ".join(f"`{k} = {v:g}`"
                                              for k, v in r["parameters"].items()), "",
                  HEAD]
        for label, x in (("start", s), ("best", best)):
            lines.append(_row(label, x))
        lines += ["", "<details><summary>every run</summary>", "",
                  "| point | J | failed |", "|---|---|---|"]
        for t in r["trace"]:
            lines.append(f"| {_point(t['point'])} | {t['score']:.4g} | {t['failed'] or ''} |")
        lines += ["", "</details>", ""]
    if res.get("fmu_runs"):
        lines += fmu_markdown(res["fmu_runs"], res["fmu_runs_command"])
    path.write_text("\n".join(lines) + "\n")


HEAD = ("| | J | IAE delta, alpha, beta [m s, rad s] | energy tau_u, tau_q, tau_r [N2 s, "
        "N2 m2 s] | out of band after 60 s | settled [s] | max after settling: delta - "
        "delta_0, alpha, beta | max abs(theta) [deg] |\n|---|---|---|---|---|---|---|---|")


def _point(p: Dict[str, float]) -> str:
    return ", ".join(f"{k} = {v:g}" for k, v in p.items())


def _f(x: Optional[float], fmt: str = ".3g") -> str:
    return "-" if x is None else format(x, fmt)


def _row(label: str, x: Dict[str, Any]) -> str:
    ms = x["max_after_settling"] or [None] * 3
    return (f"| {label} | {x['score']:.4g} | " + ", ".join(_f(v) for v in x["iae"]) + " | "
            + ", ".join(_f(v) for v in x["energy"]) + f" | {_f(x['out_of_band'], '.1%')} | "
            f"{_f(x['settling_time'], '.2f')} | " + ", ".join(_f(v) for v in ms)
            + f" | {x['max_abs_theta_deg']:.1f} |")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns 0."""
    import datetime as _dt
    import socket
    import sys

    ap = argparse.ArgumentParser(prog="python -m benchmarks.tune_baselines",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--stop", type=float, default=200.0, help="simulated time per run [s]")
    ap.add_argument("--only", nargs="*", choices=tuple(CONTROLLERS), help="controllers")
    ap.add_argument("--rounds", type=int, default=ROUNDS, help="coordinate-descent rounds")
    ap.add_argument("--out", default=str(RESULTS), help="results folder")
    ap.add_argument("--evaluate", action="store_true", help="then run robust.toml, "
                    "robust-pid.toml and robust-smc.toml through the FMUs (full length)")
    ap.add_argument("--no-tune", action="store_true", help="keep the tuning in --out "
                    "(with --evaluate: only add the FMU runs)")
    ap.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus"))
    ap.add_argument("--no-build", action="store_true", help="use the FMUs of --fmu-dir as they are")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "baselines-tuning.md", out / "baselines-tuning.json"
    command = " ".join(["python -m benchmarks.tune_baselines"]
                       + list(sys.argv[1:] if argv is None else argv))
    if args.no_tune:
        res = json.loads(js.read_text())
        text = md.read_text()
        head = text.split(FMU_SECTION)[0].rstrip("\n") + "\n\n"
    else:
        t0 = time.perf_counter()
        res = {"date": _dt.date.today().isoformat(), "host": socket.gethostname(),
               "command": command, "stop": args.stop}
        res["reference"] = simulate("antsmc", {}, args.stop)
        for kind in args.only or tuple(CONTROLLERS):
            res[kind] = tune(kind, args.stop, rounds=args.rounds)
        res["wall_time"] = time.perf_counter() - t0
        res["cpu_time"] = time.process_time()
    if args.evaluate:
        from fmus.build import build_all, is_stale

        fmu_dir = Path(args.fmu_dir)
        if not args.no_build and is_stale(fmu_dir):
            build_all(fmu_dir)
        res["fmu_runs"] = evaluate(fmu_dir)
        res["fmu_runs_command"] = command
    if args.no_tune:
        md.write_text(head + ("\n".join(fmu_markdown(res["fmu_runs"], command)) + "\n"
                              if res.get("fmu_runs") else ""))
    else:
        write_markdown(res, md)  # with every run
    slim = {k: ({x: y for x, y in v.items() if x != "trace"} if k in CONTROLLERS else v)
            for k, v in res.items()}
    js.write_text(json.dumps(slim, indent=1) + "\n")
    print(f"wrote {md}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
