"""Closed-loop tier of the robust mode (issue #8): the bundled robust scenarios, shortened.

Each case runs through the FMUs with the project's master, as ``auv-cosim run`` does, and is
judged by the run's verdict (docs/verdicts.md), the pitch envelope and the actuator limits,
all measured at every communication point (benchmarks.robust.Peaks). The full-length runs
(3000 s, every step size) are in benchmarks/results/robust.md (``python -m benchmarks.robust``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
from helpers import fmu_dir

from benchmarks.robust import Peaks
from orchestrator.core.scenario import load_scenario
from orchestrator.run import run_scenario

pytestmark = pytest.mark.closed_loop
SCEN = Path(__file__).resolve().parent.parent / "scenarios"
LIMITS = (100.0, 50.0, 50.0)          # N, N m, N m: the robust scenarios' actuator limits
THETA_MAX = math.radians(60.0)        # rad: the pitch envelope of issue #8


def run(built_fmus, tmp_path, name, stop, settle_within=120.0, **overrides):
    sc = load_scenario(SCEN / f"{name}.toml", dict(stop=stop, **overrides))
    sc.tables["verdict"] = replace(sc.tables["verdict"], settle_within=settle_within)
    peaks = Peaks()
    out = run_scenario(sc, tmp_path, fmu_dir(built_fmus), progress=False, figures=False,
                       observers=[peaks])
    return out.summary, peaks


@pytest.mark.parametrize("name", ["robust", "robust-lateral-current", "robust-3d-current",
                                  "robust-target-behind", "robust-helix",
                                  "robust-model-mismatch", "robust-sensor-noise"])
def test_robust_scenarios_track_within_the_envelope(built_fmus, tmp_path, name):
    """Settled within 120 s, band held to 200 s, |theta| <= 60 deg, commands within limits.

    The limits are exact (the controller saturates its own output), so the tolerance on them
    is zero.
    """
    summary, peaks = run(built_fmus, tmp_path, name, stop=200.0)
    assert summary["verdict"]["verdict"] == "tracked", summary["verdict"]
    assert summary["metrics"]["settling_time"] <= 120.0
    assert peaks.theta_max <= THETA_MAX
    assert all(m <= lim for m, lim in zip(peaks.tau_max, LIMITS)), peaks.tau_max


def test_robust_case_holds_at_a_coarse_and_a_fine_step(built_fmus, tmp_path):
    """robust.toml at h = 0.05 s and 0.0025 s (the long runs at every step are benchmarked)."""
    for h in (0.05, 0.0025):
        summary, peaks = run(built_fmus, tmp_path / str(h), "robust", stop=60.0 if h < 0.01
                             else 200.0, settle_within=None, step=h, record_interval=0.05)
        assert summary["verdict"]["verdict"] == "tracked", (h, summary["verdict"])
        assert peaks.theta_max <= THETA_MAX


def test_paper_mode_with_actuator_limits_is_judged_not_tracked(built_fmus, tmp_path):
    """The paper's law on robust.toml's vehicle (limits, lag, mode = 0): not "tracked"; the
    verdict names what happened (diverged, lost or singular), never just "completed"."""
    sc = load_scenario(SCEN / "robust.toml", {"stop": 300.0})
    sc.instances["controller"].parameters["mode"] = 0
    try:
        out = run_scenario(sc, tmp_path, fmu_dir(built_fmus), progress=False, figures=False)
        verdict = out.summary["verdict"]
    except Exception:  # the run may fail (singular pitch); the summary is on disk
        import json
        verdict = json.loads((tmp_path / "summary.json").read_text())["verdict"]
    assert verdict["verdict"] in ("diverged", "lost", "singular"), verdict


def test_the_network_estimates_f_in_the_robust_mode_and_stalls_in_the_paper_mode():
    """f_hat against the true f of (22) (benchmarks.robust.true_f), 100-300 s, direct loop.

    Each residual is compared with the RMS of the true f of the same run. Measured:
    paper.toml, paper mode: u-residual 18.5 N against rms f 4.84 N (the rho = 0 stall: f_hat_u
    ~ 37 N is carried against f_u ~ 4 N), q 0.47 / 6.88 N m; paper.toml, robust mode: u 4.30 /
    4.15 N (stall cured, but on this case the diagonal-centre network does not reduce the
    u-channel RMS), q 1.61 / 6.70 N m; robust.toml: u 3.87 / 6.68 N, q 1.32 / 4.83 N m.
    Bounds with margin around those: the paper mode's u-residual above 3 rms f; the robust
    mode's below 1.1 rms f on the paper case and below 0.7 rms f on robust.toml; q below
    0.3 rms f everywhere.
    """
    import numpy as np

    from benchmarks.robust import SCEN as BSCEN
    from benchmarks.robust import direct_columns, true_f

    def ratios(path, mode):
        d = direct_columns(path, 300.0, {"mode": mode})
        m = d["time"] >= 100.0
        out = {}
        for ch in ("u", "q"):
            f, fh = true_f(d, ch)[m], d[f"controller.f_hat_{ch}"][m]
            out[ch] = np.sqrt(np.mean((f - fh) ** 2)) / np.sqrt(np.mean(f ** 2))
        return out

    paper, robust, vehicle = (ratios(BSCEN / "paper.toml", 0), ratios(BSCEN / "paper.toml", 1),
                              ratios(BSCEN / "robust.toml", 1))
    assert paper["u"] > 3.0
    assert robust["u"] < 1.1
    assert vehicle["u"] < 0.7
    for r in (paper, robust, vehicle):
        assert r["q"] < 0.3


def test_reversal_turns_round_in_yaw_inside_the_band(built_fmus, tmp_path):
    """robust-reversal.toml to 350 s: the target's motion through the water reverses at
    157 s, the vehicle backs, detects it (R9) and turns round through level pitch (theta
    passes 0 while psi turns by about 180 deg) without leaving the paper's band."""
    import numpy as np

    from orchestrator.auv.plots import load_results

    summary, peaks = run(built_fmus, tmp_path, "robust-reversal", stop=350.0)
    assert summary["verdict"]["verdict"] == "tracked", summary["verdict"]
    assert peaks.theta_max <= math.radians(50.0)      # it never went near the envelope
    d = load_results(tmp_path)
    t, theta, psi = d["time"], d["plant.theta"], d["plant.psi"]
    before, after = t < 150.0, t > 330.0
    assert abs(np.degrees(theta[before][-1]) + 45.0) < 1.0     # trailing: pitched -45 deg
    assert abs(np.degrees(theta[after][-1]) - 45.0) < 1.0      # trailing on the other side
    turn = (t > 157.0) & (t < 330.0)
    assert np.min(np.abs(theta[turn])) < math.radians(2.0)     # through level pitch
    assert abs(abs(psi[after][-1] - psi[before][-1]) - math.pi) < math.radians(2.0)


def _direct_every_step(path, stop, estimator=None):
    """The direct loop's every-step columns (numpy) and the run's verdict (docs/verdicts.md).

    The verdict comes from the MetricsObserver an FMU run uses, fed the direct loop's rows
    (the limits from the scenario's controller parameters).
    """
    from types import SimpleNamespace

    import numpy as np

    from orchestrator.auv.direct import run_direct
    from orchestrator.auv.metrics import MetricsObserver, delta_0_of

    sc = load_scenario(path, {"stop": stop})
    sc.record_every = 1
    sc.instances["estimator"].parameters.update(estimator or {})
    res = run_direct(sc)
    d = np.frombuffer(res.data, dtype=float).reshape(-1, len(res.columns))
    metrics = MetricsObserver(delta_0=delta_0_of(sc), criteria=sc.tables["verdict"])
    system = SimpleNamespace(scenario=sc, instances={n: SimpleNamespace(variables={})
                                                     for n in sc.instances})
    metrics.start(system, res.columns)
    index = {c: i for i, c in enumerate(res.columns)}
    for k, row in enumerate(d):
        metrics.observe(k, float(row[0]), SimpleNamespace(value=lambda c, r=row: r[index[c]]))
    metrics.finish("completed", None)
    return {c: d[:, i] for i, c in enumerate(res.columns)}, metrics.verdict(), delta_0_of(sc)


def test_robust_mode_with_the_estimator_on_a_lagging_vehicle():
    """scenarios/vehicles/lag-0.3.toml (0.3 s actuator lag, sensor A: range and bearings only,
    10 Hz) for 120 s through the direct loop: the robust controller fed by the estimator.

    Loose behavioural bounds on the true errors after 60 s (target.delta_true - delta_0,
    target.alpha_true, target.beta_true): range below 0.15 m, bearings below 0.03 rad
    (measured: 0.058 m, 0.0062 and 0.0068 rad; the paper's band is not the claim here, sensor
    A's noise does not hold it everywhere), and the verdict none of singular, diverged, lost
    (measured: tracked). With estimator.mode = 1 (the raw measurements, chi = 0) the same
    case is clearly worse: p95 of the range error after 60 s measured 0.578 m against 0.040 m
    with the filter; asserted: above 3 times the filter's and above 0.15 m.
    """
    import numpy as np

    path = SCEN / "vehicles" / "lag-0.3.toml"
    d, verdict, delta_0 = _direct_every_step(path, 120.0)
    assert verdict["verdict"] not in ("singular", "diverged", "lost"), verdict
    after = d["time"] >= 60.0
    e_delta = np.abs(d["target.delta_true"][after] - delta_0)
    assert delta_0 == 4.0 and e_delta.max() < 0.15
    assert np.abs(d["target.alpha_true"][after]).max() < 0.03
    assert np.abs(d["target.beta_true"][after]).max() < 0.03
    raw, _, _ = _direct_every_step(path, 120.0, {"mode": 1})
    assert set(raw["estimator.chi1"]) == {0.0}  # the raw mode indeed ran
    e_raw = np.abs(raw["target.delta_true"][raw["time"] >= 60.0] - delta_0)
    p95, p95_raw = np.percentile(e_delta, 95), np.percentile(e_raw, 95)
    assert p95_raw > 3.0 * p95 and p95_raw > 0.15, (p95, p95_raw)
