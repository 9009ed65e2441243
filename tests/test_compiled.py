"""The compiled route of the components (issue #33): the same doubles as the pure route.

The modules of ``components.native.COMPILED`` are compiled once for this module by
``fmus.compiled`` (Cython, ``-ffp-contract=off``) into a private cache folder; each route
then runs in its own child process (the route is chosen once per process, at the import of
``components``). The comparisons are exact (bytes of the recorded doubles): the compiled
code performs the same IEEE operations in the same order and calls the same C library, so
any difference at all is a defect (the first one found, ``a ** b`` of doubles compiled as a
complex power, gave a 1-ulp difference in tau_u at t = 0).
"""

from __future__ import annotations

import json
import os
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from components import native

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.closed_loop]

# one child: every bundled scenario the direct loop runs, for the fingerprints' horizon
_CHILD = r"""
import hashlib, json, sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from fingerprint import bundled_scenarios, stop_for
import components
from components import native
from orchestrator.core.scenario import ScenarioError, load_scenario
from orchestrator.auv.direct import run_direct
out = {}
for name in bundled_scenarios():
    path = Path(sys.argv[2]) / f"{name}.toml"
    try:
        sc = load_scenario(path, {"stop": stop_for(path)})
        res = run_direct(sc)
    except ScenarioError:
        continue  # not the direct loop's wiring (REMUS, allocation, baselines)
    out[name] = hashlib.sha256(res.data.tobytes()).hexdigest()
print(json.dumps({"digests": out, "route": native.route()}))
"""


def _child(env_extra: dict) -> dict:
    env = dict(os.environ, **env_extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + env.get("PYTHONPATH", "").split(os.pathsep))
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(ROOT / "tests"),
                           str(ROOT / "scenarios")], env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def compiled_cache() -> Path:
    """The test session's cache folder (``$AUV_COSIM_CACHE``, tests/conftest.py) holding the
    compiled modules of today's sources (compiled once; the FMU build below reuses them)."""
    from fmus.compiled import compile_into, unavailable

    why = unavailable()
    assert why is None, f"the compiled route cannot be tested here: {why}"
    compile_into()  # into native.compiled_home(), its folders made private
    return native.cache_home()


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


def test_every_direct_scenario_is_byte_identical_between_the_routes(compiled_cache):
    pure = _child({native.PURE_ENV: "1", "AUV_COSIM_CACHE": str(compiled_cache)})
    fast = _child({native.PURE_ENV: "0", "AUV_COSIM_CACHE": str(compiled_cache)})
    assert all(v.startswith("compiled: ") for v in fast["route"].values()), fast["route"]
    assert all(v.startswith("pure: ") for v in pure["route"].values()), pure["route"]
    assert len(pure["digests"]) >= 20, sorted(pure["digests"])  # the paper's wiring's scenarios
    differ = sorted(n for n in pure["digests"] if fast["digests"].get(n) != pure["digests"][n])
    assert not differ, f"compiled differs from pure on {differ}"


def test_the_compiled_power_is_the_real_power(compiled_cache):
    """ntsm_terms' |e|^(p/q - 1) is C pow(), not a complex power (Cython's default for
    ``**`` of doubles in Python 3 semantics): the same numbers as Python's float power."""
    code = ("import random, json\nfrom components.antsmc_law import ntsm_terms\n"
            "from components import native\nrng = random.Random(7)\n"
            "out = [ntsm_terms(rng.uniform(-3, 3) * 10 ** rng.randint(-8, 2), "
            "rng.uniform(0.1, 5), rng.uniform(1.01, 1.99)) for _ in range(2000)]\n"
            "print(json.dumps([native.route()['antsmc_law'], [[x.hex() for x in t] "
            "for t in out]]))")
    runs = {}
    for pure in ("1", "0"):
        env = dict(os.environ, AUV_COSIM_PURE=pure, AUV_COSIM_CACHE=str(compiled_cache),
                   PYTHONPATH=str(ROOT))
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        runs[pure] = json.loads(proc.stdout)
    assert runs["0"][0].startswith("compiled: ") and runs["1"][0].startswith("pure: ")
    assert runs["0"][1] == runs["1"][1]


def _route_in(package_dir: Path, env_extra: dict) -> dict:
    """The route chosen for the package whose folder is ``package_dir`` (``.../<parent>/
    components``, imported as ``<parent>.components``, or ``components`` for the project's)."""
    if package_dir == ROOT / "components":
        entry, pkg = ROOT, "components"
    else:
        entry, pkg = package_dir.parent.parent, f"{package_dir.parent.name}.components"
    code = (f"import sys; sys.path.insert(0, {str(entry)!r})\n"
            "import importlib, json\n"
            f"importlib.import_module({pkg!r} + '.rbf')\n"
            f"print(json.dumps(importlib.import_module({pkg!r} + '.native').route({pkg!r})))")
    env = dict(os.environ, **env_extra)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120, cwd=entry)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _bundle(tmp_path: Path, compiled_cache: Path, name: str) -> Path:
    """``components`` copied as an FMU's bundle does (``antsmc_<id>_<digest>/components``),
    with the compiled rbf beside its source."""
    pkg = tmp_path / "resources" / name
    shutil.copytree(ROOT / "components", pkg / "components",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "__init__.py").write_text("")
    key = native.module_key(ROOT / "components", "rbf")
    shutil.copyfile(compiled_cache / "compiled" / f"rbf-{key}{native.suffix()}",
                    pkg / "components" / f"rbf{native.suffix()}")
    return pkg / "components"


def test_a_bundle_loads_its_own_compiled_module_and_never_the_cache(tmp_path, compiled_cache):
    folder = _bundle(tmp_path, compiled_cache, "antsmc_test_0123456789ab")
    got = _route_in(folder, {native.PURE_ENV: "0", "AUV_COSIM_CACHE": str(compiled_cache)})
    assert got["rbf"] == f"compiled: {folder / ('rbf' + native.suffix())}"
    # the others are compiled in the cache, but a bundle is self-contained: pure
    assert got["plant"].startswith("pure: not compiled into this FMU"), got
    forced = _route_in(folder, {native.PURE_ENV: "1"})
    assert forced["rbf"] == f"pure: ${native.PURE_ENV} is set"


def test_another_pythons_compiled_module_falls_back_to_the_source(tmp_path, compiled_cache):
    folder = _bundle(tmp_path, compiled_cache, "antsmc_test_0123456789ab")
    own = folder / f"rbf{native.suffix()}"
    own.rename(folder / "rbf.cpython-39-x86_64-linux-gnu.so")  # as built for another Python
    got = _route_in(folder, {native.PURE_ENV: "0"})
    assert got["rbf"].startswith("pure: compiled for another Python than"), got


def test_an_unsafe_or_stale_cache_file_is_not_loaded(tmp_path, compiled_cache):
    cache = tmp_path / "cache"
    shutil.copytree(compiled_cache, cache)
    os.chmod(cache / "compiled", 0o700)
    key = native.module_key(ROOT / "components", "rbf")
    so = cache / "compiled" / f"rbf-{key}{native.suffix()}"
    os.chmod(so, 0o666)  # writable by anyone: could have been replaced
    got = _route_in(ROOT / "components", {native.PURE_ENV: "0", "AUV_COSIM_CACHE": str(cache)})
    assert got["rbf"] == f"pure: refused: {so} has mode 666", got
    assert got["plant"].startswith("compiled: "), got
    os.chmod(so, 0o600)
    os.chmod(cache / "compiled", 0o755)  # a folder others can read into
    got = _route_in(ROOT / "components", {native.PURE_ENV: "0", "AUV_COSIM_CACHE": str(cache)})
    assert got["rbf"] == f"pure: refused: {cache / 'compiled'} has mode 755", got


def test_an_edited_source_never_runs_its_old_compiled_module(tmp_path, compiled_cache):
    folder = tmp_path / "repo" / "checkout" / "components"  # not a bundle: the cache is used
    shutil.copytree(ROOT / "components", folder, ignore=shutil.ignore_patterns("__pycache__"))
    (folder.parent / "__init__.py").write_text("")
    with open(folder / "rbf.py", "a") as f:
        f.write("\n# an edit\n")
    got = _route_in(folder, {native.PURE_ENV: "0", "AUV_COSIM_CACHE": str(compiled_cache)})
    assert got["rbf"].startswith("pure: not compiled for these sources"), got
    assert got["plant"].startswith("compiled: "), got


def test_the_route_is_logged_once(compiled_cache):
    code = ("import logging; logging.basicConfig(level=logging.INFO, format='%(message)s')\n"
            "import components.rbf, components.plant, components.controller")
    env = dict(os.environ, AUV_COSIM_PURE="0", AUV_COSIM_CACHE=str(compiled_cache),
               PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("components: ")]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("components: compiled " + ", ".join(sorted(native.COMPILED)))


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


def test_compiling_first_leaves_a_cache_the_fmu_cache_accepts(tmp_path, monkeypatch):
    """compile_into on a fresh machine makes the cache folder itself (mode 0700, as the FMU
    cache makes it), so a later FMU build there is not refused (before: made 0755 by mkdir's
    parents, and the FMU cache refused it)."""
    from fmus.compiled import compile_into
    from orchestrator.fmu_cache import cached_fmu_dir

    root = tmp_path / "home" / "auv-cosim"
    monkeypatch.setenv("AUV_COSIM_CACHE", str(root))
    files = compile_into(modules=("guidance",))
    assert files["guidance"].parent == root / "compiled" and files["guidance"].is_file()
    assert os.stat(root).st_mode & 0o777 == os.stat(root / "compiled").st_mode & 0o777 == 0o700
    assert cached_fmu_dir(build=False) == root / "fmus" / cached_fmu_dir(build=False).name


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
