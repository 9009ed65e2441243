"""The Python API (issue #20 item 5): orchestrator.run / orchestrator.study, and the examples.

The examples in examples/ are run as a user would (a subprocess in an empty folder, the
session's FMUs through $AUV_COSIM_FMU_DIR) and their printed output checked; the API is
checked against the command line's files: the same rows, the same summary.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.api import run, study
from orchestrator.core.scenario import ScenarioError

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parent.parent


def _fmu_dir(built_fmus) -> Path:
    return built_fmus["AuvPlant"].parent


def test_run_returns_the_columns_summary_and_verdict(built_fmus, tmp_path):
    r = run("paper", stop=5.0, set={"plant.V_c_xi": 0.3}, fmu_dir=_fmu_dir(built_fmus),
            build=False, out=tmp_path / "out")
    assert r.status == "completed" and r.verdict == "not settled"
    assert r.time[0] == 0.0 and r.time[-1] == pytest.approx(5.0)
    assert isinstance(r["plant.xi"], np.ndarray) and len(r["plant.xi"]) == len(r.time)
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert r.summary == on_disk
    assert on_disk["scenario"]["instances"]["plant"]["parameters"]["V_c_xi"] == 0.3
    with pytest.raises(KeyError, match=r"did you mean \['plant.xi'"):
        r["plant.xii"]


def test_run_without_out_keeps_a_temporary_folder_while_the_result_lives(built_fmus):
    r = run("paper", stop=2.0, fmu_dir=_fmu_dir(built_fmus), build=False)
    folder = r.out
    assert (folder / "results.csv").is_file()
    paths = r.plot()
    assert sorted(p.name for p in paths)[0] == "fig10_adaptive_gains.png"
    del r, paths
    import gc

    gc.collect()
    assert not folder.exists()


def test_bad_input_is_the_command_lines_error(built_fmus):
    with pytest.raises(ScenarioError,
                       match=r"set\['plant.V_c_xii'\]: .*did you mean 'V_c_xi'"):
        run("paper", stop=2.0, set={"plant.V_c_xii": 0.3}, fmu_dir=_fmu_dir(built_fmus),
            build=False)
    with pytest.raises(ScenarioError, match=r"no instance 'plnt' \(did you mean 'plant'\?\)"):
        run("paper", stop=2.0, set={"plnt.V_c_xi": 0.3}, fmu_dir=_fmu_dir(built_fmus),
            build=False)
    with pytest.raises(ScenarioError, match=r"did you mean 'suite/line'"):
        run("line", fmu_dir=_fmu_dir(built_fmus), build=False)


def test_study_returns_the_rows_of_kpis_csv(built_fmus, tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text('name = "tiny"\nscenarios = ["paper"]\n[set]\n"simulation.stop" = 3.0\n'
                    '[grid]\n"instances.plant.parameters.V_c_xi" = [0.2, 0.4]\n')
    res = study(spec, tmp_path / "tiny", fmu_dir=_fmu_dir(built_fmus), build=False,
                workers=1)
    assert len(res.rows) == 2 and {r["status"] for r in res.rows} == {"completed"}
    assert sorted(float(r["instances.plant.parameters.V_c_xi"]) for r in res.rows) == [0.2, 0.4]
    assert (res.out / "report.md").is_file()


@pytest.mark.parametrize("example, args, expect", [
    ("run_paper.py", ["16"], ["status completed, verdict tracked", "figures: fig5"]),
    ("what_if.py", ["61"], ["V_c_xi = 0.25 m/s: verdict", "V_c_xi = 0.4 m/s: verdict"]),
])
def test_the_examples_run_as_a_user_runs_them(built_fmus, tmp_path, example, args, expect):
    env = dict(os.environ, AUV_COSIM_FMU_DIR=str(_fmu_dir(built_fmus)),
               PYTHONPATH=os.pathsep.join([str(ROOT)] + ([os.environ["PYTHONPATH"]]
                                                         if os.environ.get("PYTHONPATH")
                                                         else [])))
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / example), *args],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for text in expect:
        assert text in proc.stdout, proc.stdout
    assert "building the FMUs" not in proc.stderr  # the given FMUs were used


def test_plot_overlays_several_runs(built_fmus, tmp_path, capsys):
    from orchestrator.cli import main

    for name, current in (("a", 0.3), ("b", 0.6)):
        run("paper", stop=3.0, set={"plant.V_c_xi": current}, fmu_dir=_fmu_dir(built_fmus),
            build=False, out=tmp_path / name)
    out = tmp_path / "figs" / "compare.png"
    assert main(["plot", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not list(out.parent.glob(".*tmp*"))
    assert main(["plot", str(tmp_path / "a"), str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing" in err
