"""The compiled route of the components inside the FMUs (issue #33): the same doubles as the
pure FMUs.

Every FMU is built once for this module with the compiled route (``build_all(pure=False)``:
the compiled modules of the test run's cache, tests/conftest.py ``compiled_cache``, bundled
beside their sources); every bundled scenario through those FMUs then has the committed
fingerprint (tests/data/fingerprints.json, made by the pure code), and the compiled
controller in the C host, on the build's Python and on a second CPython, gives the pure
FMUs' outputs bit for bit and falls back to its sources when asked; in a host that had
imported this package, the compiled controller FMU runs its own bundle's modules and keeps its
state (saved, restored in a fresh instance, continued bit for bit). The route's own tests
(the direct loop, the bundles' and the cache's choice of module) are tests/test_compiled.py;
the two files share one compile and run on either xdist worker.
"""

from __future__ import annotations

import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.closed_loop]


@pytest.fixture(scope="module")
def compiled_fmus(compiled_cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Every FMU built with the compiled route (the modules beside their sources)."""
    from fmus.build import build_all

    out = tmp_path_factory.mktemp("fmus-compiled")
    build_all(out, pure=False)
    return out


# the fingerprints (tests/fingerprint.py) of every bundled scenario through the FMUs, and the
# route each FMU's bundle took
_FMU_CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from fingerprint import main
main([sys.argv[2], sys.argv[3]])
routes = {name: mod.route(name.rsplit(".", 1)[0]) for name, mod in list(sys.modules.items())
          if name.startswith("antsmc_") and name.endswith(".components.native")}
print(json.dumps(routes))
"""


@pytest.mark.fmu
def test_every_bundled_scenario_through_compiled_fmus_has_the_committed_fingerprint(
        compiled_fmus, tmp_path):
    """tests/test_fingerprints.py on the compiled route: results.csv, metrics and verdict of
    every bundled scenario, SHA-256 equal to tests/data/fingerprints.json (made by the pure
    code before issue #21); the bundles report the compiled modules as loaded."""
    from fingerprint import platform_key

    saved = json.loads((ROOT / "tests" / "data" / "fingerprints.json").read_text())
    if platform_key() != saved["platform"]:
        pytest.skip(f"fingerprints made on {saved['platform']}, this is {platform_key()}")
    out = tmp_path / "fp.json"
    env = dict(os.environ, AUV_COSIM_PURE="0", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", _FMU_CHILD, str(ROOT / "tests"), str(out),
                           str(compiled_fmus)], env=env, capture_output=True, text=True,
                          timeout=1800, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    routes = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(routes) >= 5, routes  # the bundles of the FMUs the scenarios load
    for pkg, route in routes.items():
        assert route and all(v.startswith("compiled: ") for v in route.values()), (pkg, route)
    got = json.loads(out.read_text())["scenarios"]
    differ = sorted(n for n in saved["scenarios"] if got.get(n) != saved["scenarios"][n])
    assert not differ, f"the compiled FMUs differ from the committed fingerprints on {differ}"


# a second interpreter of the build's version: Debian's CPython beside the build's (pyenv)
SECOND_LIBPYTHON = Path(f"/usr/lib/x86_64-linux-gnu/libpython{sys.version_info.major}."
                        f"{sys.version_info.minor}.so.1.0")


@pytest.fixture(scope="module")
def compiled_case(compiled_fmus: Path, built_fmus: dict,
                  tmp_path_factory: pytest.TempPathFactory):
    """test_thirdparty's hosted controller (its inputs and recorded outputs, made with the
    pure FMUs), with the binary and resources of the compiled FMU."""
    from fmpy import extract, read_model_description
    from test_thirdparty import HostCase, host_case

    tmp_path = tmp_path_factory.mktemp("compiled-host")
    (tmp_path / "hosted").mkdir()
    case = host_case("AntsmcController", built_fmus, tmp_path / "hosted", {})
    fmu = compiled_fmus / "AntsmcController.fmu"
    unzipped = Path(extract(str(fmu), unzipdir=str(tmp_path / "unzipped")))
    return HostCase(case.ident, fmu, unzipped / "binaries" / "linux64" / "AntsmcController.so",
                    (unzipped / "resources").as_uri(), read_model_description(str(fmu)).guid,
                    case.script, case.expected)


def _loaded(stderr: str, module: str) -> str:
    """How PYTHONVERBOSE says ``<bundle>.components.<module>`` was imported."""
    hits = [ln for ln in stderr.splitlines()
            if f".components.{module}'" in ln and ln.startswith("import ")]
    assert hits, stderr[-3000:]
    return hits[0]


@pytest.mark.fmu
@pytest.mark.parametrize("python", ["build", "second"])
def test_the_compiled_controller_in_a_c_host_is_bit_identical_and_falls_back(
        python, compiled_case, c_host, tmp_path):
    """The compiled controller FMU in the C host with no Python set-up (tests/test_thirdparty),
    on the build's Python and on a second CPython of the same version (Debian's, through
    AUV_FMU_LIBPYTHON and AUV_FMU_PYTHONHOME): its compiled modules load (the same ABI) and the
    outputs over 5 s equal the pure FMUs' co-simulation bit for bit; with AUV_COSIM_PURE=1 the
    same FMU runs its sources (the fallback, forced), with the same outputs."""
    from test_thirdparty import _native_env, assert_reproduces, run_host

    if python == "second" and not SECOND_LIBPYTHON.exists():
        pytest.skip(f"no second CPython {sys.version_info[:2]} here ({SECOND_LIBPYTHON}); the "
                    "fallback is tested on the build's Python")
    extra = {"PYTHONVERBOSE": "1"}
    if python == "second":
        extra.update(AUV_FMU_LIBPYTHON=str(SECOND_LIBPYTHON), AUV_FMU_PYTHONHOME="/usr")
    case = compiled_case
    # compiled: components.native's _CompiledLoader, an ExtensionFileLoader
    for pure, loader in (("0", "native._CompiledLoader"), ("1", "SourceFileLoader")):
        out = tmp_path / f"out-{pure}.txt"
        proc = run_host(c_host, case, out, _native_env({**extra, "AUV_COSIM_PURE": pure}))
        assert_reproduces(proc, case, out)
        for module in ("controller", "rbf", "antsmc_law"):
            assert loader in _loaded(proc.stderr, module)
        if python == "second":  # that interpreter ran it, and it is not the build's
            runtime = re.search(r"Python runtime: (\S+) \(Python ([0-9.]+)\)", proc.stderr)
            assert runtime and runtime.group(1) == str(SECOND_LIBPYTHON), proc.stderr[-2000:]
            assert runtime.group(2) != platform.python_version(), runtime.group(0)


# a host process that has imported this package's compiled components, then drives the
# compiled controller FMU: its bundle's modules, and its state saved, restored, continued
_STATE_CHILD = r"""
import json, sys
import components.controller as host
from components import native
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu = sys.argv[1]
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
outs = [vr[n] for n in ("tau_u", "tau_q", "tau_r", "S_u", "lambda_hat_q", "W_norm_r")]
ins = [vr[n] for n in ("delta", "alpha", "beta", "u", "q", "r")]
def make(name):
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), instanceName=name,
                  modelIdentifier=md.coSimulation.modelIdentifier)
    s.instantiate(); s.setupExperiment(startTime=0.0)
    s.enterInitializationMode(); s.exitInitializationMode()
    return s
def run(s, k0, k1):
    rows = []
    for k in range(k0, k1):
        s.setReal(ins, [10.0 - 0.02 * k, 0.1, 0.05, 0.01 * k, 0.001, -0.002])
        rows.append(s.getReal(outs))
        s.doStep(k * 0.01, 0.01)
    return rows
a = make("a")
run(a, 0, 50)
state = bytes(a.serializeFMUstate(a.getFMUstate()))
rest = run(a, 50, 100)
b = make("b")
b.setFMUstate(b.deSerializeFMUstate(state))
again = run(b, 50, 100)
bundle = {k.rsplit(".", 1)[1]: m for k, m in sys.modules.items()
          if k.startswith("antsmc_") and k.endswith((".controller", ".antsmc_law"))}
ctrl, law = bundle["controller"], bundle["antsmc_law"]
print(json.dumps({
    "same": rest == again, "rows": len(again),
    "own": ctrl.channel_law is law.channel_law and ctrl.Channel is law.Channel,
    "not_host": ctrl.channel_law is not host.channel_law,
    "class_module": ctrl.AntsmcController.__module__ == ctrl.__name__,
    "compiled": [m.__file__.endswith(native.suffix()) for m in (ctrl, law, host)],
    "baked": sorted(k for k in sys.modules if k.startswith(native.COMPILE_PACKAGE))}))
"""


@pytest.mark.fmu
def test_a_compiled_fmu_runs_its_own_modules_and_keeps_its_state(compiled_fmus, compiled_cache):
    """Cython bakes a module's compile-time name in: it enters the module in ``sys.modules``
    by that name, resolves ``from .antsmc_law import ...`` by it first, and names its classes'
    module by it. Compiled as ``components.*``, the controller FMU's bundle, in a host that had
    imported this package, bound the host's ``components.antsmc_law``, and fmi2GetFMUstate
    failed: its classes were not its bundle's (found in the review of issue #33; the tests of
    FMU state ran pure). Here, in such a host: the bundle's modules are its own, compiled, no
    compile-time name is left in ``sys.modules``, and the state saved at 0.5 s, restored in a
    fresh instance and continued gives the same 50 rows, bit for bit."""
    env = dict(os.environ, AUV_COSIM_PURE="0", AUV_COSIM_CACHE=str(compiled_cache))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + env.get("PYTHONPATH", "").split(os.pathsep))
    proc = subprocess.run([sys.executable, "-c", _STATE_CHILD,
                           str(compiled_fmus / "AntsmcController.fmu")], env=env,
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got == {"same": True, "rows": 50, "own": True, "not_host": True,
                   "class_module": True, "compiled": [True, True, True], "baked": []}, got
