"""``auv-cosim tune`` (issue #22): the tune file's checks, and a small tuning that is the same
with 1 and 2 local workers and on Dask, the same when interrupted and resumed, and better than
the untuned controller on its training cases.

The small, honest case: the PID baseline detuned on purpose (Kp_u = Kp_q = 1 1/s instead of its
tuned 5 1/s) on two deterministic suite scenarios cut to 12 s (settled within 10 s); the tuner
searches Kp_u and Kp_q in [0.5, 8] 1/s (log) with 4 TPE trials. Detuned, neither case settles
in time (mean score ~180, the penalty included); a trial with Kp_q >= ~5 settles both.
"""

from __future__ import annotations

import os
import signal
import sys
import textwrap
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.study import LocalBackend, load_study
from orchestrator.study.cases import expand
from orchestrator.study.tune import TuneError, TuneFolderError, load_tune, run_tune

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent
SUITE = ROOT / "scenarios" / "suite"
CARRY = ('["delta_0", "k_delta", "k_beta", "k_alpha", "kappa_u", "kappa_q", "kappa_r", '
         '"tau_u_max", "tau_q_max", "tau_r_max", "M_u", "M_q", "M_r"]')


def _files(folder: Path, tune_body: str = "", trials: int = 4) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "train.toml").write_text(textwrap.dedent(f"""\
        name = "train"
        scenarios = ["{SUITE / 'lateral-current.toml'}", "{SUITE / 'current-3d.toml'}"]
        [set]
        "simulation.stop" = 12.0
        "verdict.settle_within" = 10.0
        [controllers.pid]
        fmu = "PidController"
        inherit = false
        carry = {CARRY}
        parameters = {{ Kp_u = 1.0, Kp_q = 1.0 }}
        """))
    (folder / "tune.toml").write_text(textwrap.dedent(f"""\
        name = "pid-detuned"
        study = "train.toml"
        controller = "pid"
        [parameters]
        Kp_u = {{ low = 0.5, high = 8.0, log = true }}
        Kp_q = {{ low = 0.5, high = 8.0, log = true }}
        [search]
        trials = {trials}
        seed = 7
        startup_trials = 2
        """) + textwrap.dedent(tune_body))
    return folder / "tune.toml"


# -- the tune file alone -----------------------------------------------------------------------
@pytest.mark.parametrize("body, expected", [
    ('[objective]\nterms = [{ kpi = "iae_delt" }]\n', "did you mean 'iae_delta'"),
    ('sampler = "grid"\n', "sampler = 'grid' must be one of tpe, cmaes"),
    ('trial = 3\n', "unknown key 'trial' in [search]"),
    ('paramters = 1\n', "did you mean 'parameters'"),
])
def test_bad_tune_files_name_the_key(tmp_path, body, expected):
    path = _files(tmp_path)  # [search] is the file's last table: a key there goes at the end
    if body.startswith("paramters"):
        path.write_text(body + path.read_text())
    else:
        path.write_text(path.read_text() + body)
    with pytest.raises(TuneError) as info:
        load_tune(path)
    assert expected in str(info.value) and str(path) in str(info.value)


def test_a_bad_range_and_an_unknown_controller(tmp_path):
    path = _files(tmp_path)
    text = path.read_text()
    path.write_text(text.replace("low = 0.5, high = 8.0, log = true }\nKp_q",
                                 "low = 8.0, high = 0.5 }\nKp_q"))
    with pytest.raises(TuneError, match="low = 8.0 must be below high = 0.5"):
        load_tune(path)
    path.write_text(text.replace('controller = "pid"', 'controller = "pdi"'))
    with pytest.raises(TuneError, match=r"'pdi' is not a .*\(it has: pid\)"):
        load_tune(path)


# -- a small tuning --------------------------------------------------------------------------
def _trials(out: Path) -> str:
    return (out / "trials.csv").read_text()


class InterruptingBackend(LocalBackend):
    """Local workers; a SIGINT (as Ctrl-C) to this process after the ``after``-th case result."""

    def __init__(self, workers: int, after: int) -> None:
        super().__init__(workers)
        self.after = after
        self.seen = 0

    def run(self, payloads, on_result, should_stop):
        def counted(result):
            on_result(result)
            self.seen += 1
            if self.seen == self.after:
                os.kill(os.getpid(), signal.SIGINT)

        super().run(payloads, counted, should_stop)


@pytest.fixture(scope="module")
def tuned(built_fmus, tmp_path_factory):
    """The small tuning, once with 1 worker through the command line, once with 2."""
    fmu_dir = built_fmus["AuvPlant"].parent
    root = tmp_path_factory.mktemp("tune")
    path = _files(root)
    rc = main(["tune", str(path), "--out", str(root / "one"), "--fmu-dir", str(fmu_dir),
               "--no-build", "--workers", "1", "-q"])
    spec = load_tune(path)
    two = run_tune(spec, root / "two", fmu_dir, LocalBackend(2))
    return rc, root, path, spec, two, fmu_dir


@pytest.mark.closed_loop
def test_tuning_is_deterministic_with_1_and_2_workers(tuned):
    rc, root, _, _, two, _ = tuned
    assert rc == 0
    assert len(two.trials) == 4 and all(t["state"] == "COMPLETE" for t in two.trials)
    # the same trials, values to the last bit (each case is deterministic, kpis.csv is exact)
    assert _trials(root / "one") == _trials(root / "two")
    assert two.trials[0]["params"] == {"Kp_u": 1.0, "Kp_q": 1.0}  # trial 0: the start point


@pytest.mark.closed_loop
def test_tuned_beats_the_untuned_controller_on_the_training_cases(tuned):
    _, root, path, spec, two, _ = tuned
    assert two.defaults is not None and two.best is not None
    # detuned: both cases miss the 10 s settling (penalty 100 each); tuned: both settle
    assert two.defaults > 100.0
    assert two.best["value"] < 0.5 * two.defaults, (two.best, two.defaults)
    assert two.best["ok"] == two.best["cases"] == 2
    # best.toml is a [controllers.<label>] table a study file takes as it is
    best = (root / "two" / "best.toml").read_text()
    table = tomllib.loads(best)["controllers"]["pid-tuned"]
    assert table["parameters"]["Kp_q"] == two.best["params"]["Kp_q"]
    study = root / "check.toml"
    study.write_text((path.parent / "train.toml").read_text().split("[controllers.pid]")[0]
                     + best)
    cases = expand(load_study(study))
    params = cases[0].scenario.instances["controller"].parameters
    assert params["Kp_u"] == two.best["params"]["Kp_u"] and "delta_0" in params  # carried
    assert (root / "two" / "convergence.png").stat().st_size > 1000


@pytest.mark.closed_loop
def test_an_interrupted_tuning_resumes_to_the_same_trials(tuned, tmp_path):
    _, root, _, spec, _, fmu_dir = tuned
    out = tmp_path / "resumed"
    # 2 cases of the untuned controller, then 1 of trial 0's 2: stopped inside trial 0
    first = run_tune(spec, out, fmu_dir, InterruptingBackend(1, after=3))
    assert first.interrupted
    assert [t["state"] for t in first.trials] == ["RUNNING"]
    second = run_tune(spec, out, fmu_dir, LocalBackend(2))
    assert not second.interrupted and second.ran == 4
    assert _trials(out) == _trials(root / "two")
    # another search in the same folder is refused, not mixed in
    spec.seed = 8
    with pytest.raises(TuneFolderError, match="another search"):
        run_tune(spec, out, fmu_dir, LocalBackend(1))
    spec.seed = 7


@pytest.mark.closed_loop
def test_tuning_on_dask_gives_the_same_trials(tuned, tmp_path):
    from dask.distributed import LocalCluster

    from orchestrator.study import DaskBackend

    _, root, _, spec, _, fmu_dir = tuned
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        backend = DaskBackend(cluster.scheduler_address)
        try:
            run_tune(spec, tmp_path / "dask", fmu_dir, backend)
        finally:
            backend.close()
    assert _trials(tmp_path / "dask") == _trials(root / "two")


def test_a_tied_parameter_takes_the_value_of_the_searched_one(tmp_path):
    path = _files(tmp_path, 'Kp_r = { same_as = "Kp_q" }\n')
    text = path.read_text().replace('Kp_r = { same_as = "Kp_q" }\n', "")
    path.write_text(text.replace("[search]", 'Kp_r = { same_as = "Kp_q" }\n[search]'))
    spec = load_tune(path)
    assert [p.name for p in spec.searched] == ["Kp_u", "Kp_q"]
    assert spec.full({"Kp_u": 1.5, "Kp_q": 2.5}) == {"Kp_u": 1.5, "Kp_q": 2.5, "Kp_r": 2.5}
    path.write_text(text.replace("[search]", 'Kp_r = { same_as = "Kp_x" }\n[search]'))
    with pytest.raises(TuneError, match="same_as = 'Kp_x' is not a searched parameter"):
        load_tune(path)
