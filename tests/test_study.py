"""Studies (issue #10): the study file's checks, case expansion and digests, the local and Dask
back-ends giving the same kpis.csv, resuming, Ctrl-C, a worker that dies, the report.

The study file's checks and the expansion need no FMU (unit tier); checks against the FMUs are
``fmu``; runs are ``closed_loop``. The smoke study (scenarios/studies/smoke.toml, 8 cases of
40 s) runs once locally (interrupted after its first row, then resumed, then rerun to check
that nothing runs again) and once on a ``dask.distributed.LocalCluster`` started here.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest

from orchestrator.auv.kpis import TrackingAccumulator
from orchestrator.cli import main
from orchestrator.study import LocalBackend, StudyError, load_study, prepare, run_study
from orchestrator.study.cases import check_cases, expand
from orchestrator.study.columns import KPIS, kpi_values, read_rows
from orchestrator.study.worker import run_case

ROOT = Path(__file__).resolve().parent.parent
SUITE = ROOT / "scenarios" / "suite"
SMOKE = ROOT / "scenarios" / "studies" / "smoke.toml"
BENCHMARK = ROOT / "scenarios" / "studies" / "benchmark.toml"
NOISE_KEYS = ", ".join(f'"instances.target.parameters.{k}"' for k in (
    "sigma_delta", "sigma_alpha", "sigma_beta", "sigma_chi", "p_dropout"))


def study_file(tmp_path: Path, body: str, scenarios=("paper",), name: str = "s.toml") -> Path:
    """A study file in tmp_path over suite scenarios; ``body`` follows the scenarios line."""
    files = ", ".join(f'"{SUITE / s}.toml"' for s in scenarios)
    path = tmp_path / name
    path.write_text(f'name = "t"\nscenarios = [{files}]\n' + textwrap.dedent(body))
    return path


def line_of(path: Path, fragment: str) -> int:
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if fragment in line)


def error_of(path: Path, fmu_dir=None) -> str:
    with pytest.raises(StudyError) as info:
        study = load_study(path)
        cases = expand(study)
        if fmu_dir is not None:
            check_cases(study, cases, fmu_dir)
    return str(info.value)


# -- the study file alone ----------------------------------------------------------------------
@pytest.mark.parametrize("body, fragment, expected", [
    ('scenario = "x"\n', "scenario =", ["unknown key 'scenario'", "did you mean 'scenarios'"]),
    ('[grid]\n"simulaton.step" = [0.01]\n', "simulaton",
     ["unknown key 'simulaton'", "did you mean 'simulation'"]),
    ('[grid]\nsimulation.recordinterval = [0.1]\n', "recordinterval",
     ["unknown key 'recordinterval'", "did you mean 'record_interval'"]),
    ('[set]\n"instances.plant.paramters.m" = 80.0\n', "paramters",
     ["unknown key 'paramters'", "did you mean 'parameters'"]),
    ('[controllers.a]\nfmu = "AntsmcController"\nparamters = { mode = 1 }\n', "paramters",
     ["unknown key 'paramters' in [controllers.a]", "did you mean 'parameters'"]),
    ('[controllers.a]\nparameters = { mode = 1 }\n', "[controllers.a]", ["needs fmu = "]),
    ('[grid]\n"simulation.step" = []\n', "simulation.step", ["non-empty list"]),
    ('[grid]\n"simulation.step" = [0.01, 0.01]\n', "simulation.step", ["listed twice"]),
    ('[set]\n"instances.plant.parameters.m" = 80.0\n[grid]\n'
     '"instances.plant.parameters.m" = [80.0, 90.0]\n', "[80.0, 90.0]",
     ["given twice", "[set]"]),
    ('[seeds]\nvalues = [1, 2]\ncount = 3\n', "[seeds]", ["either values", "or count"]),
    ('[seeds]\nvalues = [1, -2]\n', "values", ["integer >= 0"]),
    ('[seeds]\ncount = 2\nif_nonzero = ["instances.target.sigma_delta"]\n', "if_nonzero",
     ["unknown key 'sigma_delta'"]),
])
def test_bad_study_files_name_the_line(tmp_path, body, fragment, expected):
    path = study_file(tmp_path, body)
    text = error_of(path)
    assert text.startswith(f"{path}:{line_of(path, fragment)}: "), text
    for e in expected:
        assert e in text, text
    assert "\n" not in text


MC = '[monte_carlo]\nn = 3\nseed = 1\n[monte_carlo.factors]\n"instances.plant.parameters.m" = '


@pytest.mark.parametrize("spec, expected", [
    ('{ distribution = "unifrom", low = 80.0, high = 90.0 }',
     ["unknown distribution 'unifrom'", "did you mean 'uniform'"]),
    ('{ distribution = "gauss", mean = 80.0, std = 1.0 }', ["unknown distribution 'gauss'",
                                                            "normal"]),
    ('{ distribution = "uniform", low = 90.0, high = 80.0 }', ["low = 90.0 must be below"]),
    ('{ distribution = "uniform", low = 80.0 }', ["needs low and high", "missing high"]),
    ('{ distribution = "normal", mean = 80.0, std = 0.0 }', ["std = 0.0 must be positive"]),
    ('{ distribution = "normal", mean = 80.0, std = 1.0, min = 100.0 }',
     ["less than 0.001 of the probability"]),
    ('{ distribution = "normal", mean = 80.0, sd = 1.0 }', ["unknown key 'sd'",
                                                            "did you mean 'std'"]),
    ('{ distribution = "loguniform", low = 0.0, high = 1.0 }', ["needs low > 0"]),
    ('{ distribution = "choice", values = [] }', ["non-empty list"]),
    ('80.0', ["must be a table { distribution"]),
])
def test_bad_distributions(tmp_path, spec, expected):
    path = study_file(tmp_path, MC + spec + "\n")
    text = error_of(path)
    assert text.startswith(f"{path}:{line_of(path, 'parameters.m')}: "), text
    for e in expected:
        assert e in text, text


def test_a_case_that_does_not_load_names_the_study_line(tmp_path):
    path = study_file(tmp_path, '[grid]\n"simulation.step" = [0.01, 0.07]\n')
    text = error_of(path)
    assert text.startswith(f"{path}:{line_of(path, 'simulation.step')}: [grid] simulation.step"
                           " = 0.07 makes the case"), text
    assert "not a whole number of steps of 0.07 s" in text and "paper.toml:" in text


def test_an_unknown_instance_is_named_with_a_suggestion(tmp_path):
    path = study_file(tmp_path, '[set]\n"instances.plnt.parameters.m" = 80.0\n')
    text = error_of(path)
    assert text.startswith(f"{path}:{line_of(path, 'plnt')}: ") and "did you mean 'plant'" in text


def test_missing_scenario_file_and_glob(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('scenarios = ["nowhere.toml"]\n')
    assert "no such file" in error_of(p) and error_of(p).startswith(f"{p}:1: ")
    p.write_text('scenarios = ["../nothing/*.toml"]\n')
    assert "matches no file" in error_of(p)


# -- the study file against the FMUs ---------------------------------------------------------
@pytest.fixture(scope="module")
def fmu_dir(built_fmus) -> Path:
    return built_fmus["AuvPlant"].parent


@pytest.mark.fmu
@pytest.mark.parametrize("body, fragment, expected", [
    ('[controllers.a]\nfmu = "PidControler"\n', "PidControler",
     ["the FMU 'PidControler' of instance 'controller' is missing",
      "did you mean 'PidController'"]),
    ('[controllers.a]\nfmu = "missing/x.fmu"\n', "missing/x.fmu",
     ["is missing", "x.fmu does not exist"]),
    ('[controllers.a]\nfmu = "AntsmcController"\nparameters = { mode = 1, k_delt = 2.0 }\n',
     "k_delt", ["has no variable 'k_delt'", "did you mean 'k_delta'"]),
    ('[controllers.a]\nfmu = "AntsmcController"\n[controllers.a.parameters]\nmode = 1.5\n',
     "mode = 1.5", ["expected an Integer value for 'mode'"]),
    ('[controllers.a]\nfmu = "PidController"\ninherit = true\n', "inherit",
     ["inherit = true keeps the scenario's controller parameters", "'AntsmcController'"]),
    ('[controllers.a]\nfmu = "PidController"\ncarry = ["delta_0", "mu_u"]\n', "carry",
     ["carry", "has no variable 'mu_u'"]),
    ('[grid]\n"instances.controller.fmu" = ["AntsmcController", "PidController"]\n',
     "instances.controller.fmu", ["= 'PidController'", "has no variable", "[controllers."]),
    ('[set]\n"instances.plant.parameters.xi" = 1.0\n', "parameters.xi", ["is an output",
                                                                         "not a parameter"]),
])
def test_bad_cases_name_the_study_line(tmp_path, fmu_dir, body, fragment, expected):
    path = study_file(tmp_path, body)
    text = error_of(path, fmu_dir)
    assert text.startswith(f"{path}:{line_of(path, fragment)}: "), text
    for e in expected:
        assert e in text, text


@pytest.mark.fmu
def test_benchmark_and_smoke_studies_check(fmu_dir):
    smoke = prepare(load_study(SMOKE), fmu_dir)
    assert len(smoke) <= 8 and all(c.scenario.stop <= 60.0 for c in smoke)
    bench = prepare(load_study(BENCHMARK), fmu_dir)
    labels = {c.factors["controller"] for c in bench}
    assert labels == {"antsmc-paper", "antsmc-robust", "pid", "smc"}
    assert {c.factors["scenario"] for c in bench} == {p.stem for p in SUITE.glob("*.toml")}
    noisy = [c for c in bench if c.factors["seed"] is not None]
    assert {c.factors["scenario"] for c in noisy} == {"sensor-noise", "sensor-dropout"}
    assert len({c.factors["seed"] for c in noisy}) >= 10
    pid = next(c for c in bench if c.factors["controller"] == "pid"
               and c.factors["scenario"] == "sensor-noise")
    params = pid.scenario.instances["controller"].parameters
    assert params["k_beta"] == 2.0 and "mu_u" not in params  # carried, not inherited


@pytest.mark.fmu
@pytest.mark.parametrize("name", sorted(p.stem for p in SUITE.glob("*.toml")))
def test_suite_scenarios_stand_alone(name, fmu_dir):
    from orchestrator.core.scenario import load_scenario
    from orchestrator.core.system import load_system

    scenario = load_scenario(SUITE / f"{name}.toml")
    assert scenario.name == name
    load_system(scenario, fmu_dir, instantiate=False)  # FMUs, parameters, wiring


@pytest.mark.fmu
def test_a_controller_fmu_that_is_not_built(tmp_path, fmu_dir):
    """A controller FMU missing from the FMU folder: one clear line before anything runs."""
    partial = tmp_path / "fmus"
    partial.mkdir()
    for name in ("AuvPlant", "TargetSensor", "AntsmcController"):
        os.symlink(fmu_dir / f"{name}.fmu", partial / f"{name}.fmu")
    text = error_of(BENCHMARK, partial)
    assert text.startswith(f"{BENCHMARK}:{line_of(BENCHMARK, 'PidController')}: [controllers."
                           "pid]: the FMU 'PidController'"), text
    assert "auv-cosim build" in text


@pytest.mark.fmu
def test_a_bad_study_through_the_cli_is_one_line_and_leaves_nothing(tmp_path, fmu_dir, capsys):
    path = study_file(tmp_path, '[controllers.x]\nfmu = "Nope"\n')
    out = tmp_path / "out"
    rc = main(["study", str(path), "--out", str(out), "--fmu-dir", str(fmu_dir), "--no-build"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {path}:{line_of(path, 'Nope')}: [controllers.x]: the FMU "
                             "'Nope'")
    assert not out.exists()


# -- expansion and digests ---------------------------------------------------------------------
def test_expansion_order_grid_seeds_and_gating(tmp_path):
    path = study_file(tmp_path, f"""
        [controllers.p]
        fmu = "AntsmcController"
        parameters = {{ mode = 0 }}
        [controllers.r]
        fmu = "AntsmcController"
        parameters = {{ mode = 1 }}
        [grid]
        "simulation.step" = [0.01, 0.02]
        [seeds]
        values = [5, 6, 7]
        if_nonzero = [{NOISE_KEYS}]
        """, scenarios=("paper", "sensor-noise"))
    study = load_study(path)
    cases = expand(study)
    # paper: 2 controllers x 2 steps, no noise (1 case each); noise: x 3 seeds
    assert len(cases) == 2 * 2 + 2 * 2 * 3
    assert study.factor_columns() == ["scenario", "controller", "simulation.step", "seed"]
    first = cases[0]
    assert first.factors == {"scenario": "paper", "controller": "p", "simulation.step": 0.01,
                             "seed": None}
    assert first.scenario.step == 0.01
    assert first.scenario.instances["controller"].parameters["mode"] == 0
    noisy = [c for c in cases if c.factors["scenario"] == "sensor-noise"]
    assert [c.factors["seed"] for c in noisy[:3]] == [5, 6, 7]
    assert [c.scenario.instances["target"].parameters["seed"] for c in noisy[:3]] == [5, 6, 7]
    # inherited: the scenario's own tuning stays, the mode is set
    params = noisy[0].scenario.instances["controller"].parameters
    assert params["k_beta"] == 2.0 and params["kappa_u"] == 0.3


def test_monte_carlo_samples_are_seeded_and_independent_of_n(tmp_path):
    body = """
        [monte_carlo]
        n = {n}
        seed = 7
        [monte_carlo.factors]
        "instances.plant.parameters.V_c_xi" = {{ distribution = "uniform", low = 0.0, high = 0.5 }}
        "instances.plant.parameters.T_act" = {{ distribution = "choice", values = [0.0, 0.1] }}
        [monte_carlo.factors."instances.plant.parameters.m"]
        distribution = "normal"
        mean = 83.7
        std = 4.0
        min = 80.0
        [monte_carlo.factors.instances.controller.parameters.k_delta]
        distribution = "loguniform"
        low = 0.5
        high = 3.0
        """
    a = expand(load_study(study_file(tmp_path, body.format(n=20), name="a.toml")))
    b = expand(load_study(study_file(tmp_path, body.format(n=5), name="b.toml")))
    assert [c.factors for c in a[:5]] == [c.factors for c in b]
    again = expand(load_study(study_file(tmp_path, body.format(n=20), name="a.toml")))
    assert [c.factors for c in again] == [c.factors for c in a]
    v = [c.factors["instances.plant.parameters.V_c_xi"] for c in a]
    m = [c.factors["instances.plant.parameters.m"] for c in a]
    k = [c.factors["instances.controller.parameters.k_delta"] for c in a]
    assert all(0.0 <= x < 0.5 for x in v) and len(set(v)) == 20
    assert all(x >= 80.0 for x in m) and all(0.5 <= x <= 3.0 for x in k)
    assert {c.factors["instances.plant.parameters.T_act"] for c in a} == {0.0, 0.1}
    assert [c.factors["sample"] for c in a] == list(range(20))
    assert a[3].scenario.instances["plant"].parameters["V_c_xi"] == v[3]


@pytest.mark.fmu
def test_digests_are_deterministic_and_follow_the_simulation(tmp_path, fmu_dir):
    body = """
        [controllers.{label}]
        fmu = "AntsmcController"
        parameters = {{ mode = 1 }}
        [grid]
        "simulation.step" = [0.01, 0.02]
        """
    one = prepare(load_study(study_file(tmp_path, body.format(label="x"), name="a.toml")),
                  fmu_dir)
    two = prepare(load_study(study_file(tmp_path, body.format(label="y"), name="b.toml")),
                  fmu_dir)
    ids = [c.id for c in one]
    assert len(set(ids)) == 2 and all(len(i) == 12 for i in ids)
    assert ids == [c.id for c in two]  # a label is not the simulation: same cases
    other = prepare(load_study(study_file(tmp_path, body.format(label="x").replace(
        "mode = 1", "mode = 0"), name="c.toml")), fmu_dir)
    assert not set(ids) & {c.id for c in other}


@pytest.mark.fmu
def test_two_cases_that_are_the_same_simulation_are_refused(tmp_path, fmu_dir):
    path = study_file(tmp_path, """
        [controllers.a]
        fmu = "AntsmcController"
        [controllers.b]
        fmu = "AntsmcController"
        """)
    assert "are the same simulation" in error_of(path, fmu_dir)


# -- KPIs come from the shared streaming accumulator --------------------------------------------
def test_kpi_columns_are_the_runs_streaming_metrics():
    acc = TrackingAccumulator((0.05, 0.01, 0.01), 60.0, limits=(100.0, None, None))
    for t, e, tau in ((0.0, (1.0, 0.1, 0.0), (100.0, 1.0, 0.0)),
                      (1.0, (0.0, 0.0, 0.0), (50.0, -1.0, 2.0)),
                      (2.0, (0.02, 0.005, 0.0), (0.0, 1.0, 2.0))):
        acc.update(t, e, tau, delta=4.0 + e[0])
    m = acc.summary()
    row = kpi_values(m)
    assert set(row) == {c.name for c in KPIS}
    assert row["settling_time"] == 1.0
    assert row["max_after_settling_delta"] == 0.02 and row["max_after_settling_alpha"] == 0.005
    assert row["iae_delta"] == pytest.approx(0.5 * 1.0 + 0.5 * 0.02)   # trapezoids
    assert row["ise_alpha"] == pytest.approx(0.5 * 0.01 + 0.5 * 0.005 ** 2)
    assert row["itae_delta"] == pytest.approx(0.5 * (0 * 1.0 + 1 * 0.0) + 0.5 * (1 * 0 + 2 * 0.02))
    assert row["energy_tau_u"] == pytest.approx(0.5 * (100 ** 2 + 50 ** 2) + 0.5 * 50 ** 2)
    assert row["tv_tau_u"] == 100.0 and row["tv_tau_q"] == 4.0
    assert row["max_abs_tau_u"] == 100.0 and row["rms_tau_r"] == pytest.approx(
        (0.5 * 4.0 + 4.0) ** 0.5 / 2 ** 0.5)
    assert row["at_limit_tau_u"] == pytest.approx(1 / 3) and row["at_limit_tau_q"] is None
    assert row["min_range"] == 4.0


def test_kpi_columns_of_safety_estimator_and_control_share():
    """With an estimator: every column of issue #28 is filled (percentiles to the sketch's
    0.5 %, the share, a ratio of two of them, to 1 %); without one its columns are empty."""
    from orchestrator.auv.kpis import QUANTILE_ACCURACY

    acc = TrackingAccumulator((0.05, 0.01, 0.01), 60.0, estimator=True, safety_radius=3.99,
                              dwell=1.0)
    for k in range(10):
        e = 0.01 * (k + 1) if k < 9 else 0.04
        acc.update(float(k), (e - 0.1 * (k == 0), 0.0, 0.0), (0.0, 0.0, 0.0),
                   delta=4.0 + e - 0.1 * (k == 0),
                   estimate=(2 * e, 0.0, 0.0, k != 5, 3.0 if k % 2 else None, 1.0))
    row = kpi_values(acc.summary())
    assert row["min_range"] == pytest.approx(3.91) and row["min_range_time"] == 0.0
    assert row["collision_time"] == 0.0
    assert row["first_settling_time"] == 1.0   # 1 .. 4 s inside (0.02 .. 0.05), held 1 s
    tol = QUANTILE_ACCURACY
    # after settling, 1 .. 9 s: 0.02 .. 0.09 and 0.04; p95 of 9 samples: the 9th, 0.09
    assert row["tracking_p95_delta"] == pytest.approx(0.09, rel=tol)
    assert row["est_p95_delta"] == pytest.approx(0.18, rel=tol)
    assert row["control_share_delta"] == pytest.approx(0.5, rel=2 * tol)
    assert row["control_share_alpha"] is None and row["tracking_p95_alpha"] == 0.0
    assert row["nis_mean"] == 3.0 and row["nis_consistent"] is True
    assert row["est_invalid_time"] == 1.0 and row["n_restarts"] == 1.0
    assert row["est_invalid_fraction"] == pytest.approx(1.0 / 8.0)   # of 1 .. 9 s
    plain = TrackingAccumulator((0.05, 0.01, 0.01), 60.0)
    plain.update(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), delta=4.0)
    row = kpi_values(plain.summary())
    assert all(row[c] is None for c in ("est_p95_delta", "nis_mean", "control_share_beta",
                                        "n_restarts", "collision_time", "max_abs_phi"))
    rolled = dict(plain.summary(), max_abs_phi=0.061)   # a plant with roll (issue #29)
    assert kpi_values(rolled)["max_abs_phi"] == 0.061


def test_every_kpi_column_is_documented():
    text = (ROOT / "docs" / "studies.md").read_text()
    missing = [c.name for c in KPIS if f"`{c.name}`" not in text]
    assert not missing, missing


class _Var(SimpleNamespace):
    causality = "parameter"


def _fake_system(controller_limits, plant_limits):
    def inst(limits):
        return SimpleNamespace(variables={n: _Var(start=v) for n, v in limits.items()})

    return SimpleNamespace(
        instances={"controller": inst(controller_limits), "plant": inst(plant_limits)},
        scenario=SimpleNamespace(instances={"controller": SimpleNamespace(parameters={}),
                                            "plant": SimpleNamespace(parameters={})}))


def test_fraction_at_limit_falls_back_to_the_plants_limits():
    """A controller that knows no limit (tau_*_max = 0, or none): the plant's limits count."""
    from orchestrator.auv.metrics import MetricsObserver

    obs = MetricsObserver()
    cols = list(obs.signals + obs.controls)
    taus = [(0.0, 50.0, 0.0), (90.0, -50.0, 0.0), (100.0, 0.0, 0.0), (50.0, 0.0, 49.96)]
    plant = {"tau_u_max": 100.0, "tau_q_max": 50.0, "tau_r_max": 50.0}
    for ctrl, expected in (({"tau_u_max": 0.0, "tau_q_max": 0.0}, (1 / 4, 2 / 4, 1 / 4)),
                           ({"tau_u_max": 80.0, "tau_q_max": 0.0}, (2 / 4, 2 / 4, 1 / 4))):
        obs = MetricsObserver()
        obs.start(_fake_system(ctrl, plant), cols)
        for k, tau in enumerate(taus):
            values = dict(zip(cols, (4.0, 0.0, 0.0) + tau))
            obs.observe(k, float(k), SimpleNamespace(value=values.__getitem__))
        got = tuple(obs.summary()["controls"][n]["fraction_at_limit"]
                    for n in ("tau_u", "tau_q", "tau_r"))
        assert got == pytest.approx(expected)


# -- runs ---------------------------------------------------------------------------------------
def _kpis_without_wall_time(path: Path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    i = rows[0].index("wall_time")
    return [r[:i] + r[i + 1:] for r in rows]


@pytest.fixture(scope="module")
def smoke_local(built_fmus, tmp_path_factory):
    """The smoke study locally with 2 workers: interrupted after its first row, resumed, rerun."""
    fmu_dir = built_fmus["AuvPlant"].parent
    out = tmp_path_factory.mktemp("smoke_local")
    study = load_study(SMOKE)
    cases = prepare(study, fmu_dir)

    def interrupt_once(row):
        if not interrupted:
            interrupted.append(row)
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C: recorded, acted on between results

    interrupted: list = []
    first = run_study(study, cases, out, fmu_dir, LocalBackend(2), progress=False,
                      report=False, on_row=interrupt_once)
    after_first = read_rows(out / "kpis.csv")
    second = run_study(study, cases, out, fmu_dir, LocalBackend(2), progress=False)
    return SimpleNamespace(out=out, cases=cases, first=first, after_first=after_first,
                           second=second, fmu_dir=fmu_dir, study=study)


@pytest.mark.closed_loop
def test_ctrl_c_keeps_finished_rows_and_a_rerun_finishes(smoke_local):
    s = smoke_local
    assert s.first.interrupted
    assert 1 <= len(s.after_first) < len(s.cases)
    assert s.second.skipped == len(s.after_first) and not s.second.interrupted
    assert s.second.skipped + s.second.ran == len(s.cases) == 8


@pytest.mark.closed_loop
def test_smoke_study_rows(smoke_local):
    rows = read_rows(smoke_local.out / "kpis.csv")
    assert [r["case"] for r in rows] == sorted(c.id for c in smoke_local.cases)
    by = {(r["scenario"], r["controller"], r["seed"]): r for r in rows}
    assert by[("paper", "antsmc-paper", "")]["verdict"] == "tracked"
    assert float(by[("paper", "antsmc-paper", "")]["settling_time"]) == pytest.approx(15.8)
    singular = by[("lateral-current", "antsmc-paper", "")]
    assert singular["status"] == "failed" and singular["verdict"] == "singular"
    assert singular["iae_delta"] != ""  # the metrics up to the failure
    robust = [r for r in rows if r["controller"] == "antsmc-robust"]
    assert all(r["verdict"] == "tracked" for r in robust)
    noisy = [r for r in robust if r["scenario"] == "sensor-noise"]
    assert {r["seed"] for r in noisy} == {"1", "2"}
    assert noisy[0]["iae_delta"] != noisy[1]["iae_delta"]  # the seed matters
    assert all(r["at_limit_tau_u"] != "" for r in robust if r["scenario"] != "paper")
    report = (smoke_local.out / "report.md").read_text()
    assert "| paper | 1/1 (100 %) | 1/1 (100 %) |" in report
    assert "| **all** | 1/4 (25 %) | 4/4 (100 %) |" in report
    for name in ("success_rate", "kpi_iae_delta", "kpi_settling_time", "kpi_score"):
        assert (smoke_local.out / "figures" / f"{name}.png").stat().st_size > 1000
    assert not (smoke_local.out / "cases").exists()  # only kpis without --keep-results
    assert {r["duration"] for r in rows} == {"40.0"}


@pytest.mark.closed_loop
def test_the_study_keeps_one_trace_per_scenario_and_controller(smoke_local):
    """Issue #22: the representative case (the first seed) of each scenario x controller."""
    s = smoke_local
    meta = json.loads((s.out / "study.json").read_text())
    reps = {(r["scenario"], r["controller"]): r["case"] for r in meta["representatives"]}
    assert len(reps) == 3 * 2
    rows = {r["case"]: r for r in read_rows(s.out / "kpis.csv")}
    for case in reps.values():
        assert rows[case]["seed"] in ("", "1"), rows[case]  # the first seed, or none
        trace = (s.out / "traces" / f"{case}.csv").read_text().splitlines()
        header = trace[0].split(",")
        assert "plant.xi" in header and "target.delta_true" in header
        # 40 s recorded every 0.1 s (the suite's record_interval): 401 rows, all kept (fewer
        # than traces.MAX_POINTS; the thinning: tests/test_report.py); a failed run's trace
        # ends where the run did (the paper's law goes singular on lateral-current)
        end = float(trace[-1].split(",")[0])
        if rows[case]["status"] == "completed":
            assert len(trace) - 1 == 401 and end == pytest.approx(40.0, abs=1e-9)
        else:
            assert len(trace) - 1 < 401 and end < 40.0
    figures = sorted(p.name for p in (s.out / "figures").glob("trajectory_*.png"))
    assert figures == ["trajectory_lateral-current.png", "trajectory_paper.png",
                       "trajectory_sensor-noise.png"]
    controllers = json.loads((s.out / "controllers.json").read_text())["controllers"]
    assert controllers["antsmc-robust"]["parameters"] == {"mode": 1}
    assert controllers["antsmc-robust"]["by_scenario"]["paper"]["mode"] == 1


@pytest.mark.closed_loop
def test_report_html_opens_in_headless_chromium(smoke_local):
    """Issue #22: report.html in Debian's headless Chromium: no console error, every figure
    decoded (complete, with its pixel size), the headline and the ranking there."""
    from browser import find_browser, open_page

    if find_browser() is None:
        pytest.skip("no headless Chromium on this machine (Debian: apt-get install "
                    "chromium-headless-shell); the HTML is checked without it in "
                    "tests/test_report.py")
    html = smoke_local.out / "report.html"
    page = open_page(html.resolve().as_uri(), "JSON.stringify({images: Array.from("
                     "document.images).map(i => [i.complete, i.naturalWidth]), text: "
                     "document.body.innerText})")
    assert page.errors == []
    got = json.loads(page.value)
    figures = list((smoke_local.out / "figures").glob("*.png"))
    assert len(got["images"]) == len(figures) >= 10
    assert all(ok and width > 100 for ok, width in got["images"]), got["images"]
    assert "ranks first overall" in got["text"] and "Ranking" in got["text"]


def _row(case, scenario, controller, verdict, iae, status="completed"):
    return {"case": case, "scenario": scenario, "controller": controller, "duration": "10.0",
            "status": status, "verdict": verdict, "iae_delta": iae, "iae_alpha": "0.0",
            "iae_beta": "0.0", "time_out_of_band": "0.0"}


def test_kpis_csv_gets_the_score_and_the_rank_when_it_is_finished(tmp_path):
    """Issue #32 row 6: each row's score (the report's) and its controller's rank in its
    scenario are cells of kpis.csv, filled for every row when the file is finished (kept rows
    of an older file too); an infrastructure row has neither."""
    from orchestrator.study.analysis import annotate
    from orchestrator.study.columns import KpiFile, columns
    from orchestrator.study.score import case_score

    header = columns(["scenario", "controller"])
    assert header.index("reason") < header.index("score") < header.index("rank") \
        < header.index("settling_time")
    kpis = KpiFile(tmp_path / "kpis.csv", header)
    kept = {"c1": {h: _row("c1", "s", "a", "tracked", "0.5").get(h, "") for h in header}}
    kpis.start(kept)  # a row of an older file: no score yet
    kpis.add({**_row("c2", "s", "b", "tracked", "0.1"), "score": 999.0})  # recomputed
    kpis.add(_row("c3", "t", "a", "lost", "0.1", status="failed"))
    kpis.add(_row("c4", "t", "b", "tracked", "0.2"))
    kpis.add(_row("c5", "t", "b", "", "", status="infrastructure"))
    kpis.finish(derive=annotate)
    rows = {r["case"]: r for r in read_rows(tmp_path / "kpis.csv")}
    for cid in ("c1", "c2", "c3", "c4"):
        assert rows[cid]["score"] == repr(case_score(rows[cid])), cid
    assert float(rows["c1"]["score"]) == pytest.approx(0.5 / 0.05 / 10)
    assert float(rows["c3"]["score"]) == pytest.approx(0.1 / 0.05 / 10 + 100)  # the penalty
    assert [rows[c]["rank"] for c in ("c1", "c2", "c3", "c4")] == ["2", "1", "2", "1"]
    assert rows["c5"]["score"] == rows["c5"]["rank"] == ""


def test_ranking_csv_is_the_reports_ranking_table(tmp_path):
    from orchestrator.study.analysis import RANKING_COLUMNS, rank, write_ranking

    rows = [_row("1", "s", "a", "tracked", "0.5"), _row("2", "s", "b", "tracked", "0.1"),
            _row("3", "t", "a", "lost", "0.1", status="failed"),
            _row("4", "t", "b", "tracked", "0.2")]
    write_ranking(tmp_path / "ranking.csv", rank(rows, ["a", "b"], ["s", "t"]))
    with open(tmp_path / "ranking.csv", newline="") as fh:
        got = list(csv.DictReader(fh))
    assert tuple(got[0]) == RANKING_COLUMNS == (
        "rank", "controller", "score", "mean_rank", "first_in", "scenarios", "ok", "cases")
    assert [(r["rank"], r["controller"], r["mean_rank"], r["first_in"], r["scenarios"],
             r["ok"], r["cases"]) for r in got] == [("1", "b", "1.0", "2", "2", "2", "2"),
                                                    ("2", "a", "2.0", "0", "2", "1", "2")]
    assert float(got[0]["score"]) == pytest.approx((0.1 + 0.2) / 0.05 / 10 / 2)


@pytest.mark.closed_loop
def test_the_smoke_studys_score_rank_and_ranking_csv(smoke_local):
    from orchestrator.study.score import case_score

    rows = read_rows(smoke_local.out / "kpis.csv")
    assert all(r["score"] == repr(case_score(r)) for r in rows)
    assert all(r["score"] != "" for r in smoke_local.after_first)  # an interrupted study too
    by = {(r["scenario"], r["controller"]): r["rank"] for r in rows}
    assert by[("lateral-current", "antsmc-robust")] == "1"  # the paper mode goes singular
    assert by[("lateral-current", "antsmc-paper")] == "2"
    with open(smoke_local.out / "ranking.csv", newline="") as fh:
        ranking = list(csv.DictReader(fh))
    report = (smoke_local.out / "report.md").read_text()
    for r in ranking:  # the report's ranking table, row by row
        assert f"| {r['rank']} | `{r['controller']}` | {float(r['mean_rank']):.2f} | " \
               f"{r['first_in']} of {r['scenarios']} | {r['ok']} of {r['cases']} |" in report
    assert ranking[0]["controller"] == "antsmc-robust"


@pytest.mark.closed_loop
def test_a_rerun_skips_finished_cases(smoke_local, capsys):
    s = smoke_local
    before = (s.out / "kpis.csv").read_text()
    rc = main(["study", str(SMOKE), "--out", str(s.out), "--fmu-dir", str(s.fmu_dir),
               "--no-build", "-q", "--workers", "2"])
    assert rc == 0
    assert "8 cases, 0 run, 8 already in" in capsys.readouterr().out
    assert (s.out / "kpis.csv").read_text() == before


@pytest.mark.closed_loop
def test_dask_cluster_gives_the_same_kpis(smoke_local, tmp_path):
    from dask.distributed import LocalCluster

    from orchestrator.study import DaskBackend

    s = smoke_local
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        backend = DaskBackend(cluster.scheduler_address)
        try:
            run = run_study(s.study, s.cases, tmp_path, s.fmu_dir, backend, progress=False,
                            report=False)
        finally:
            backend.close()
    assert run.ran == 8
    assert _kpis_without_wall_time(tmp_path / "kpis.csv") == _kpis_without_wall_time(
        s.out / "kpis.csv")


def test_an_unreachable_scheduler_is_one_line(tmp_path, monkeypatch, capsys):
    from orchestrator.study import execute

    monkeypatch.setattr(execute, "CONNECT_TIMEOUT", 1.0)
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    rc = main(["study", str(SMOKE), "--out", str(tmp_path / "out"), "--scheduler",
               f"tcp://127.0.0.1:{port}", "--no-build"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith(
        f"error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}: "), err
    assert not (tmp_path / "out").exists()


CRASH_SEED = 2


def crash_on_seed(payload):
    """A case function for the workers: the worker dies (os._exit) in the case of CRASH_SEED."""
    if payload["data"]["instances"]["target"]["parameters"].get("seed") == CRASH_SEED:
        os._exit(1)
    return run_case(payload)


@pytest.mark.closed_loop
def test_a_worker_that_dies_is_a_failed_row(tmp_path, built_fmus):
    fmu_dir = built_fmus["AuvPlant"].parent
    path = study_file(tmp_path, """
        [set]
        "simulation.stop" = 2.0
        [seeds]
        values = [1, 2, 3]
        """, scenarios=("sensor-noise",))
    study = load_study(path)
    cases = prepare(study, fmu_dir)
    backend = LocalBackend(2, case_function=crash_on_seed)
    run = run_study(study, cases, tmp_path / "out", fmu_dir, backend, progress=False,
                    report=False)
    rows = {r["seed"]: r for r in read_rows(tmp_path / "out" / "kpis.csv")}
    assert set(rows) == {"1", "2", "3"} and run.ran == 3 and not run.interrupted
    dead = rows[str(CRASH_SEED)]
    assert dead["status"] == "failed" and dead["verdict"] == ""
    assert dead["reason"] == "the worker process died (exit status 1) while running the case"
    assert dead["settling_time"] == ""
    for seed in ("1", "3"):
        assert rows[seed]["status"] == "completed" and rows[seed]["iae_delta"] != ""
    assert backend.pools >= 2  # the study went on with a fresh pool
    again = run_study(study, cases, tmp_path / "out", fmu_dir, LocalBackend(2), progress=False,
                      report=False)
    assert again.ran == 0 and again.skipped == 3  # a failed row is a finished case


@pytest.mark.closed_loop
def test_keep_results_keeps_each_case_folder(tmp_path, built_fmus):
    fmu_dir = built_fmus["AuvPlant"].parent
    path = study_file(tmp_path, '[set]\n"simulation.stop" = 1.0\n')
    rc = main(["study", str(path), "--out", str(tmp_path / "out"), "--fmu-dir", str(fmu_dir),
               "--no-build", "-q", "--workers", "1", "--keep-results"])
    assert rc == 0
    (row,) = read_rows(tmp_path / "out" / "kpis.csv")
    folder = tmp_path / "out" / "cases" / row["case"]
    assert (folder / "results.csv").exists() and (folder / "summary.json").exists()


class _FakePool:
    """A stand-in for ProcessPoolExecutor: runs cases at submit; broken after ``breaks_at``
    submits of its lifetime (None: never), as a pool is when a worker died between two waits."""

    plan: list = []  # breaks_at of each pool made, in order
    made: list = []

    def __init__(self, *args, **kwargs):
        self.breaks_at = _FakePool.plan.pop(0) if _FakePool.plan else None
        self.count = 0
        _FakePool.made.append(self)

    def submit(self, fn, payload):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        if self.breaks_at is not None and self.count >= self.breaks_at:
            raise BrokenProcessPool("a worker died")
        self.count += 1
        fut = Future()
        fut.set_result(fn(payload))
        return fut

    def shutdown(self, wait=True, cancel_futures=False):
        pass


def _echo(payload):
    return {"id": payload["id"], "status": "completed"}


@pytest.mark.parametrize("plan, pools, unrun", [
    ([1, None], 2, []),        # broke at the 2nd submit: that case runs in the next pool
    ([0, 0, 0], 1, ["a", "b", "c"]),  # broken before any case: no case ran, no retry loop
])
def test_a_pool_that_breaks_at_submit(monkeypatch, plan, pools, unrun):
    """BrokenProcessPool raised by ``submit`` (the pool broke since the last wait) is not an
    error of the study: the case was never started and goes to a fresh pool; a pool that is
    broken before its first case (a failing worker initializer) ends the cases as
    infrastructure rows (not started: run again next time, issue #32) instead of starting
    pools forever."""
    from orchestrator.study import execute

    _FakePool.plan, _FakePool.made = list(plan), []
    monkeypatch.setattr(execute, "ProcessPoolExecutor", _FakePool)
    backend = LocalBackend(1, case_function=_echo)
    results = []
    backend.run([{"id": i} for i in "abc"], results.append, lambda: False)
    assert sorted(r["id"] for r in results) == ["a", "b", "c"]  # each case once
    assert sorted(r["id"] for r in results if r["status"] == "infrastructure") == unrun
    assert not [r for r in results if r["status"] == "failed"]
    assert backend.pools == len(_FakePool.made) == pools
