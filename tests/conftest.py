"""Shared fixtures: FMUs built once per test session into a temporary folder."""

from __future__ import annotations

import math
import os
import random
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# the pure route of the components in this process and its children, whatever the user's
# cache holds (components/native.py); tests/test_compiled.py sets the route of its children
os.environ.setdefault("AUV_COSIM_PURE", "1")


@pytest.fixture(scope="session", autouse=True)
def _pythonfmu_exit_guard() -> None:
    """Protect the test process from pythonfmu 0.7's at-exit use-after-free
    (orchestrator/core/signals.py: reset_pythonfmu_at_exit)."""
    from orchestrator.core.signals import reset_pythonfmu_at_exit

    reset_pythonfmu_at_exit()


@pytest.fixture(scope="session", autouse=True)
def _private_fmu_cache(tmp_path_factory: pytest.TempPathFactory):
    """$AUV_COSIM_CACHE in a temporary folder: no test builds into or reads the user's cache
    (orchestrator/fmu_cache.py); subprocesses inherit it."""
    old = os.environ.get("AUV_COSIM_CACHE")
    os.environ["AUV_COSIM_CACHE"] = str(tmp_path_factory.mktemp("auv-cosim-cache"))
    yield
    if old is None:
        os.environ.pop("AUV_COSIM_CACHE", None)
    else:
        os.environ["AUV_COSIM_CACHE"] = old


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Build the three FMUs once into a temporary folder; map model identifier -> path."""
    from fmus.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    paths = build_all(out)
    return {p.stem: p for p in paths}


@pytest.fixture(scope="session")
def c_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """tests/c_host/fmu_host.c compiled once: a native host that drives one FMU's binary."""
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler (cc) is needed to build the test host"
    exe = tmp_path_factory.mktemp("chost") / "fmu_host"
    subprocess.run([cc, "-O1", "-Wall", "-Werror", f"-I{ROOT / 'fmus'}", "-o", str(exe),
                    str(ROOT / "tests" / "c_host" / "fmu_host.c"), "-ldl"], check=True)
    return exe


@pytest.fixture
def rng() -> random.Random:
    return random.Random(20201)


def rel_err(a: float, b: float) -> float:
    return abs(a - b) / max(1.0, abs(b))


def assert_close(a: float, b: float, tol: float, what: str = "") -> None:
    assert math.isfinite(a), f"{what}: {a} is not finite"
    assert abs(a - b) <= tol, f"{what}: |{a} - {b}| = {abs(a - b):.3e} > {tol:.1e}"


@pytest.fixture
def tempdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh, empty ``tempfile.gettempdir()`` for this test (extractions show up there)."""
    d = tmp_path / "tempdir"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d
