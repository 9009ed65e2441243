"""The compiled route of the components (issue #33): the same doubles as the pure route.

The modules of ``components.native.COMPILED`` are compiled once per test run by
``fmus.compiled`` (Cython, ``-ffp-contract=off``) into the run's private cache folder
(tests/conftest.py ``compiled_cache``, shared with tests/test_compiled_fmus.py, where the
FMUs built with them are checked); each route
then runs in its own child process (the route is chosen once per process, at the import of
``components``). The comparisons are exact (bytes of the recorded doubles): the compiled
code performs the same IEEE operations in the same order and calls the same C library, so
any difference at all is a defect (the first one found, ``a ** b`` of doubles compiled as a
complex power, gave a 1-ulp difference in tau_u at t = 0).
"""

from __future__ import annotations

import json
import os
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

