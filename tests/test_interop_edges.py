"""The rough edges of the FMUs in other hosts (issue #23 item 3): fmpy's step for a
co-simulation FMU, libcosim's stop sample, a native host in the C locale with a non-ASCII
folder, the FMU's own pythonfmu in a host that has another, and the host's sys.path."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.util import read_csv
from helpers import fmu_dir, master_run

from orchestrator.core.scenario import load_scenario
from orchestrator.interop.export import export
from orchestrator.interop.replay import inputs_csv

pytestmark = pytest.mark.fmu

#: fmpy's replay of a Jacobi recording: measured 3.3e-13 relative (fmpy interpolates the input
#: table at its own communication times, an ulp or so from the recorded ones).
REPLAY = 1e-9


def test_fmpy_steps_a_co_simulation_fmu_at_the_output_interval(built_fmus, tmp_path):
    """fmpy ignores ``step_size`` for a co-simulation FMU: it steps at ``output_interval``,
    by default the FMU's DefaultExperiment step (0.01 s) doubled until at most 1000 steps
    remain (0.02 s for 10.5 s). docs/controller-fmu.md recipe 2 passes the interval."""
    from orchestrator.run import run_scenario

    stop = 10.5
    sc = load_scenario("paper", {"stop": stop, "record_interval": 0.01, "scheme": "jacobi"})
    run_scenario(sc, tmp_path / "run", fmu_dir(built_fmus), progress=False, figures=False)
    inputs_csv(tmp_path / "run", "controller", tmp_path / "in.csv")
    ref = np.genfromtxt(tmp_path / "run" / "results.csv", delimiter=",", names=True,
                        deletechars="")
    fmu, signals = str(built_fmus["AntsmcController"]), read_csv(str(tmp_path / "in.csv"))

    def worst(res):
        idx = np.searchsorted(ref["time"], res["time"] - 1e-9)
        b = ref["controller.tau_u"][idx]
        return float(np.max(np.abs(res["tau_u"] - b) / np.maximum(1.0, np.abs(b))))

    ignored = simulate_fmu(fmu, input=signals, step_size=0.01, stop_time=stop,
                           output=["tau_u"])
    assert np.allclose(np.diff(ignored["time"]), 0.02)
    assert worst(ignored) > 1e-2  # a controller stepped at 0.02 s: another trajectory
    right = simulate_fmu(fmu, input=signals, output_interval=0.01, stop_time=stop,
                         output=["tau_u"])
    assert len(right) == 1051 and worst(right) < REPLAY


def test_libcosim_records_the_stop_sample(built_fmus, tmp_path):
    """libcosim's time series holds the values at the start of each step; run_libcosim adds
    those at the end (the last-value observer), equal to our master's at the stop."""
    pytest.importorskip("libcosimpy.CosimExecution",
                        reason="libcosimpy has wheels for Linux x86_64, Python >= 3.10")
    from orchestrator.interop.libcosim_run import run_libcosim

    sc = load_scenario("paper", {"stop": 1.0, "scheme": "jacobi", "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    path = export(sc, "ssp", tmp_path / "p.ssp", fmu_dir(built_fmus))
    cols = ["plant.xi", "target.delta_true", "controller.tau_u"]
    res = run_libcosim(path, 1.0, 0.01, cols)
    for c in cols:
        assert len(res.times[c]) == 101 and res.times[c][-1] == 1.0, c
        ours = rec.column(c)[-1]
        assert abs(res.columns[c][-1] - ours) <= 1e-9 * max(1.0, abs(ours)), c


# -- a native host in the C locale, an FMU under a non-ASCII folder ---------------------------
CALLS = ["instantiate 1", "setup 0", "enter", "exit", "step 0 0.01", "terminate", "free"]


@pytest.mark.parametrize("locale", [None, "xx_YY.UTF-8", "C.UTF-8"])
def test_c_host_in_the_c_locale_loads_an_fmu_from_a_non_ascii_folder(built_fmus, c_host,
                                                                     tmp_path, locale):
    """The C host with an empty environment (the C locale, as under ``env -i``), or with a
    locale that is not installed (the C locale again), and the FMU extracted under
    ``é ü 日本``: the shim turns on the interpreter's UTF-8 mode, without which pythonfmu fails
    with UnicodeEncodeError ('ascii'); in a UTF-8 locale it leaves the interpreter alone."""
    folder = tmp_path / "é ü 日本" / "controller"
    unzipped = Path(extract(str(built_fmus["AntsmcController"]), unzipdir=str(folder)))
    md = read_model_description(str(built_fmus["AntsmcController"]))
    script = tmp_path / "calls.txt"
    script.write_text("\n".join(CALLS) + "\n")
    env = {"PATH": "/usr/bin:/bin"}
    if locale:
        env["LC_ALL"] = locale
    binary = unzipped / "binaries" / "linux64" / "AntsmcController.so"
    proc = subprocess.run([str(c_host), "--calls", str(binary), (unzipped / "resources").as_uri(),
                           md.guid, "controller", str(script)], env=env, capture_output=True,
                          text=True, errors="replace", timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "instantiate -> instance" in proc.stdout, proc.stderr[-2000:]
    assert "step 0 0.01 -> OK" in proc.stdout and "UnicodeEncodeError" not in proc.stderr
    switched = "UTF-8 mode set by the FMU (the locale's character set is ANSI_X3.4-1968" \
        in proc.stderr
    assert switched == (locale != "C.UTF-8"), proc.stderr[-2000:]


# -- a Python host with a pythonfmu of its own; its sys.path ----------------------------------
HOST = textwrap.dedent('''
    import gc, json, sys
    import pythonfmu  # the host's own: a stand-in with nothing in it
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmu = sys.argv[1]
    before = list(sys.path)
    folder = str(extract(fmu))
    md = read_model_description(folder)
    slaves = []
    for i in range(2):
        s = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"c{i}")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(0.0, 0.01)
        slaves.append(s)
    during = sys.path.count(folder + "/resources")
    slave_modules = [m for m in sys.modules if m.endswith(".pythonfmu.fmi2slave")]
    for s in slaves:
        s.terminate()
        s.freeInstance()
    del slaves, s
    gc.collect()
    print(json.dumps({"host_pythonfmu": pythonfmu.__file__, "during": during,
                      "slave_modules": slave_modules, "restored": sys.path == before}))
''')


def test_the_fmu_runs_on_its_own_pythonfmu_and_gives_sys_path_back(built_fmus, tmp_path):
    """A host that imported a ``pythonfmu`` of its own (here an empty stand-in) before the
    FMU: the FMU runs on its bundled copy, under the bundle's name, and leaves the host's
    module alone; each instance's resources folder leaves sys.path when it is freed."""
    import json

    fake = tmp_path / "hostlib" / "pythonfmu"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('__version__ = "0.6.3-host"\n')
    host = tmp_path / "host.py"
    host.write_text(HOST)
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "hostlib"))
    proc = subprocess.run([sys.executable, str(host), str(built_fmus["AntsmcController"])],
                          env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["host_pythonfmu"] == str(fake / "__init__.py")
    assert len(out["slave_modules"]) == 1
    assert out["slave_modules"][0].startswith("antsmc_antsmccontroller_")
    assert out["during"] == 2  # pythonfmu inserts the folder once per instance
    assert out["restored"]


# -- the glibc floor -----------------------------------------------------------------------------
def _glibc_needed(binary: Path) -> tuple:
    """The newest ``GLIBC_x.y`` symbol version ``binary`` needs (readelf's version needs)."""
    import re
    import shutil

    readelf = shutil.which("readelf")
    if not readelf:
        pytest.skip("readelf (binutils) is not installed")
    out = subprocess.run([readelf, "-V", "--wide", str(binary)], capture_output=True,
                         text=True, check=True).stdout
    versions = {tuple(int(x) for x in m.groups())
                for m in re.finditer(r"Name: GLIBC_(\d+)\.(\d+)", out)}
    return max(versions)


def test_the_documented_glibc_floor_holds(built_fmus, tmp_path):
    """docs/controller-fmu.md: the shim needs glibc 2.34 (dlopen and the other dl* functions
    in libc), pythonfmu's binary 2.32, when built on this project's machines (Debian 12); a
    newer need would make the documented floor wrong."""
    unzipped = Path(extract(str(built_fmus["AntsmcController"]), unzipdir=str(tmp_path / "c")))
    linux = unzipped / "binaries" / "linux64"
    assert _glibc_needed(linux / "AntsmcController.so") <= (2, 34)
    assert _glibc_needed(linux / "pythonfmu-export.so") <= (2, 32)
    doc = (Path(__file__).resolve().parent.parent / "docs" / "controller-fmu.md").read_text()
    assert "glibc 2.34" in doc and "2.32" in doc
