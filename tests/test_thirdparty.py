"""Third-party hosts: SSP/OSP export, libcosim (C++), a C host, fmpy from a CSV."""

from __future__ import annotations

import os
import shutil
import subprocess
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.util import read_csv
from helpers import fmu_dir, master_run, max_rel_diff
from lxml import etree

from components import controller
from orchestrator.direct import MEAS, VEL
from orchestrator.export import ExportError, export, read_ssp_parameters, scenario_parameter_texts
from orchestrator.replay import inputs_csv
from orchestrator.scenario import load_scenario, resolve_scenario_path

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parent.parent


# -- export -----------------------------------------------------------------------------------
def test_ssp_round_trips_the_parameter_values(built_fmus, tmp_path):
    sc = load_scenario("paper", {"scheme": "jacobi"})
    path = export(sc, "ssp", tmp_path / "paper.ssp", fmu_dir(built_fmus))
    assert read_ssp_parameters(path) == scenario_parameter_texts(sc, fmu_dir(built_fmus))
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        ssd = etree.fromstring(zf.read("SystemStructure.ssd"))
    assert {"SystemStructure.ssd", "resources/AuvPlant.fmu", "resources/TargetSensor.fmu",
            "resources/AntsmcController.fmu", "resources/plant.ssv",
            "resources/controller.ssv"} <= names
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
    step = ssd.find(".//osp:FixedStepAlgorithm", ns).get("baseStepSize")
    assert float(step) == 0.01
    # every connection end is a declared connector (libcosim requires it)
    connectors = {(c.getparent().getparent().get("name"), c.get("name"))
                  for c in ssd.iterfind(".//ssd:Connector", ns)}
    for conn in ssd.iterfind(".//ssd:Connection", ns):
        assert (conn.get("startElement"), conn.get("startConnector")) in connectors
        assert (conn.get("endElement"), conn.get("endConnector")) in connectors
    # the literal prefixes libcosim's reader matches
    text = zipfile.ZipFile(path).read("SystemStructure.ssd").decode()
    assert "<ssd:System " in text and "<ssc:Real" in text and "<osp:Algorithm>" in text


def test_export_refuses_to_overwrite_and_to_change_the_scheme(built_fmus, tmp_path):
    sc = load_scenario("paper", {"scheme": "jacobi"})
    target = tmp_path / "osp"
    export(sc, "osp", target, fmu_dir(built_fmus))
    with pytest.raises(ExportError, match="exists; use --force to overwrite it"):
        export(sc, "osp", target, fmu_dir(built_fmus))
    export(sc, "osp", target, fmu_dir(built_fmus), force=True)
    gs = load_scenario("paper")
    with pytest.raises(ExportError) as err:
        export(gs, "ssp", tmp_path / "x.ssp", fmu_dir(built_fmus))
    assert "Gauss-Seidel scheme, which SSP cannot express" in str(err.value)
    assert str(err.value).startswith(f"{resolve_scenario_path('paper')}:")
    assert not (tmp_path / "x.ssp").exists()


def test_cli_export_exit_codes(built_fmus, tmp_path):
    from orchestrator.cli import main

    out = tmp_path / "p.ssp"
    args = ["export", "--format", "ssp", "--fmu-dir", str(fmu_dir(built_fmus)), "--no-build",
            "--out", str(out)]
    assert main(args) == 2  # Gauss-Seidel refused
    assert main(args + ["--scheme", "jacobi"]) == 0 and out.exists()
    assert main(args + ["--scheme", "jacobi"]) == 2  # exists, no --force


# -- libcosim ---------------------------------------------------------------------------------
libcosim = pytest.importorskip("libcosimpy.CosimExecution",
                               reason="libcosimpy has wheels for Linux x86_64, Python >= 3.10")


def compare(rec, res, cols):
    """Max relative difference between our recording and libcosim's, aligned on time."""
    return max_rel_diff(rec, res.times, res.columns, cols)


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_libcosim_agrees_with_the_master(built_fmus, tmp_path, fmt):
    """libcosim (fixed-step: step all, then transfer) against our Jacobi master, 0.01 s, 30 s.

    Measured: relative 1.9e-11 over all outputs; the residual is the communication time, which
    libcosim passes as integer nanoseconds converted to double (an ulp away from ours) into the
    target law (49). Tolerance 1e-9 relative; a one-step delay anywhere would give ~1e-2.
    """
    from orchestrator.libcosim_run import run_libcosim

    sc = load_scenario("paper", {"stop": 30.0, "scheme": "jacobi", "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    path = export(sc, fmt, tmp_path / ("paper.ssp" if fmt == "ssp" else "osp"),
                  fmu_dir(built_fmus))
    integers = {f"controller.{v.name}" for v in controller.OUTPUTS if v.type != "Real"}
    cols = [c for c in rec.columns if c != "time" and c not in integers]  # Real outputs
    res = run_libcosim(path, 30.0, 0.01, cols)
    assert res.steps >= 3000
    assert compare(rec, res, cols) < 1e-9


def test_libcosim_step_multiple(built_fmus, tmp_path):
    """A controller stepping every 0.02 s (rate 2): OSP stepSize / SSP osp:StepSizeHint."""
    from orchestrator.libcosim_run import run_libcosim

    text = resolve_scenario_path("paper").read_text().replace(
        'fmu = "AntsmcController"', 'fmu = "AntsmcController"\nrate = 2')
    src = tmp_path / "rate2.toml"
    src.write_text(text)
    sc = load_scenario(src, {"stop": 10.0, "scheme": "jacobi", "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    cols = ["plant.xi", "plant.theta", "target.delta", "controller.tau_u"]
    for fmt in ("ssp", "osp"):
        path = export(sc, fmt, tmp_path / f"r2.{fmt}", fmu_dir(built_fmus))
        res = run_libcosim(path, 10.0, 0.01, cols)
        assert len(res.times["controller.tau_u"]) < 0.6 * len(res.times["plant.xi"])
        assert compare(rec, res, cols) < 1e-9, fmt


# -- a non-Python host ------------------------------------------------------------------------
def libpython() -> str:
    return os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME"))


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler (cc) is needed to build the test host"
    exe = tmp_path_factory.mktemp("chost") / "fmu_host"
    subprocess.run([cc, "-O1", "-Wall", "-Werror", f"-I{ROOT / 'fmus'}", "-o", str(exe),
                    str(ROOT / "tests" / "c_host" / "fmu_host.c"), "-ldl"], check=True)
    return exe


def _host_script(built_fmus, tmp_path):
    sc = load_scenario("paper", {"stop": 5.0, "record_interval": 0.01})
    rec = master_run(built_fmus, sc)
    fmu = built_fmus["AntsmcController"]
    md = read_model_description(str(fmu))
    unzipped = Path(extract(str(fmu), unzipdir=str(tmp_path / "ctrl")))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = list(MEAS) + list(VEL)
    sources = [f"target.{n}" for n in MEAS] + [f"plant.{n}" for n in VEL]
    outs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    rows = np.array([rec.column(c) for c in sources]).T
    lines = [f"{len(ins)} {len(outs)} 0.01 0.0 {len(rows)}",
             " ".join(str(vr[n]) for n in ins), " ".join(str(vr[n]) for n in outs)]
    lines += [" ".join(repr(float(x)) for x in r) for r in rows]
    script = tmp_path / "script.txt"
    script.write_text("\n".join(lines) + "\n")
    expected = np.array([rec.column(f"controller.{n}") for n in outs]).T
    binary = unzipped / "binaries" / "linux64" / "AntsmcController.so"
    return binary, (unzipped / "resources").as_uri(), md.guid, script, expected


def _clean_env(extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "LD_PRELOAD")}
    env.update(extra)
    return env


@pytest.mark.skipif(not sysconfig.get_config_var("Py_ENABLE_SHARED"),
                    reason="needs a Python built with --enable-shared (libpython.so)")
def test_c_host_reproduces_the_recorded_controller_outputs(built_fmus, tmp_path, c_host):
    """The C host drives the controller through the inputs of a Gauss-Seidel co-simulation
    (5 s, 501 points): its outputs equal the recorded ones. The host's embedded Python has
    only the standard library and the FMU's resources on its path (not this project).

    Same code, same inputs (written with 17 significant digits): identical up to round-off;
    tolerance 1e-12 relative.
    """
    binary, uri, guid, script, expected = _host_script(built_fmus, tmp_path)
    out = tmp_path / "out.txt"
    proc = subprocess.run([str(c_host), str(binary), uri, guid, "ctrl", str(script), str(out)],
                          env=_clean_env({"LD_PRELOAD": libpython()}), cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = np.loadtxt(out)
    assert got.shape == expected.shape == (501, expected.shape[1])
    rel = np.abs(got - expected) / np.maximum(1.0, np.abs(expected))
    assert rel.max() < 1e-12


def test_c_host_without_libpython_preload_fails_as_documented(built_fmus, tmp_path, c_host):
    """Without the preload the FMU's binary (the status shim) loads, but fmi2Instantiate fails:
    the shim cannot load pythonfmu's binary, and says why through the logger."""
    binary, uri, guid, script, _ = _host_script(built_fmus, tmp_path)
    proc = subprocess.run([str(c_host), str(binary), uri, guid, "ctrl", str(script),
                           str(tmp_path / "o.txt")], env=_clean_env({}), cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 5 and "fmi2Instantiate failed" in proc.stderr
    assert "pythonfmu-export.so" in proc.stderr and "undefined symbol: _Py" in proc.stderr


# -- fmpy from a CSV --------------------------------------------------------------------------
def test_controller_alone_from_a_csv_of_recorded_inputs(built_fmus, tmp_path):
    """Recorded inputs -> CSV -> fmpy simulate_fmu: the controller reproduces the run's thrust.

    fmpy sets the inputs at t_k, steps from t_k, then reads the outputs: from the controller's
    side that is the Jacobi scheme, so a Jacobi recording (every 0.01 s point) is replayed
    exactly; 1e-9 relative. (A Gauss-Seidel run gives its controller the inputs of t_{k+1} for
    the step from t_k: replayed with fmpy it differs by the one-step shift.)
    """
    from orchestrator.run import run_scenario

    sc = load_scenario("paper", {"stop": 5.0, "record_interval": 0.01, "scheme": "jacobi"})
    run_scenario(sc, tmp_path / "run", fmu_dir(built_fmus), progress=False, figures=False)
    csv = tmp_path / "inputs.csv"
    names = inputs_csv(tmp_path / "run", "controller", csv)
    assert names == list(MEAS) + list(VEL)
    signals = read_csv(str(csv))
    res = simulate_fmu(str(built_fmus["AntsmcController"]), input=signals, step_size=0.01,
                       stop_time=5.0, output_interval=0.01, output=["tau_u", "tau_q"])
    ref = np.genfromtxt(tmp_path / "run" / "results.csv", delimiter=",", names=True,
                        deletechars="")
    for name in ("tau_u", "tau_q"):
        a, b = res[name], ref[f"controller.{name}"]
        assert len(a) == len(b) == 501
        assert np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))) < 1e-9, name
