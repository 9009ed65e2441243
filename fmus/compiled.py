"""Compile the components of :data:`components.native.COMPILED` from their own source (Cython).

The same ``.py`` files the pure route runs are compiled by Cython 3 (pure-Python mode), with
their augmenting ``.pxd`` files where there is one (``from libc cimport math``: the math
module's functions called as C functions, docs/compiled.md); where it pays, a hot function's
locals are annotated ``float``, which Cython compiles to C doubles and Python ignores. The C is
compiled with ``-O2 -ffp-contract=off -fno-fast-math``: no fused multiply-add and no
reassociation, so each operation rounds as Python's does; ``math.exp``, ``sin``, ``cos``,
``tanh``, ``sqrt`` and ``**`` call the same C library functions as CPython, so the compiled
route gives the same doubles (tests/test_compiled_fmus.py: every bundled scenario's
fingerprint through the compiled FMUs). Each module is compiled alone, with its own ``.pxd``
and no other's, under the package name :data:`components.native.COMPILE_PACKAGE`, which no
module is imported by (``components.native`` loads the modules as their bundle's or this
package's own: see there).

:func:`compile_into` (``python -m fmus.compiled``) writes ``<module>-<key><suffix>`` files
into the user's cache (:func:`components.native.compiled_home`); the key hashes the source,
its ``.pxd`` and the compile settings (:func:`components.native.module_key`), so an edited
module is never run stale. The FMU build bundles the same files beside the sources.

Cython and a C compiler are needed at build time only; without them the build says why and
the pure route is used (``auv-cosim build --pure`` asks for it).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, Optional, Sequence

from components import native

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
COMPONENTS_DIR = ROOT / "components"
# declared once, with the key's tag
CFLAGS, DIRECTIVES, COMPILE_PACKAGE = native.CFLAGS, native.DIRECTIVES, native.COMPILE_PACKAGE

#: the child that compiles (a fresh process: setuptools and Cython stay out of the caller)
_CHILD = r"""
import json, os, sys
from setuptools import Distribution, Extension
from Cython.Build import cythonize
stage, out, jobs = sys.argv[1], sys.argv[2], int(sys.argv[3])
mods = json.loads(sys.argv[4]); directives = json.loads(sys.argv[5]); pkg = sys.argv[6]
exts = []
for m in mods:  # each module from its own stage: its .py and its own .pxd, no other's
    os.chdir(os.path.join(stage, m))
    ext = Extension(f"{pkg}.{m}", [os.path.join(stage, m, pkg, f"{m}.py")])
    exts += cythonize([ext], compiler_directives=directives, quiet=True)
os.chdir(stage)
dist = Distribution({"ext_modules": exts, "script_name": "compile", "name": pkg})
cmd = dist.get_command_obj("build_ext")
cmd.build_lib, cmd.build_temp, cmd.parallel, cmd.inplace = out, "tmp", jobs, False
dist.run_command("build_ext")
"""


class CompileError(RuntimeError):
    """The components could not be compiled: one message naming why (the pure route stays)."""


def unavailable() -> Optional[str]:
    """Why the components cannot be compiled here (None: Cython 3 and a C compiler are found)."""
    try:
        import Cython
    except ImportError:
        return "Cython is not installed (pip install 'Cython>=3')"
    if int(Cython.__version__.split(".")[0]) < 3:
        return f"Cython {Cython.__version__} is older than 3"
    try:
        import setuptools  # noqa: F401 - the compile's driver (not in every venv since 3.12)
    except ImportError:
        return "setuptools is not installed (pip install setuptools)"
    cc = os.environ.get("CC", "").split()[:1] or ["cc"]
    if not shutil.which(cc[0]) and not shutil.which("gcc"):
        return f"no C compiler ({cc[0]}) on PATH"
    return None


def _run_compile(modules: Sequence[str], tmp: Path, jobs: int) -> Dict[str, Path]:
    why = unavailable()
    if why:
        raise CompileError(f"the components cannot be compiled: {why}")
    stage = tmp / "stage"
    for mod in modules:
        # a stage of its own per module, with its .pxd and no other's: given another module's
        # .pxd declaring a class, Cython would turn ``from .rbf import RbfNetwork`` into a C
        # import of that type by its absolute compile-time name, which no bundle has
        folder = stage / mod / COMPILE_PACKAGE
        folder.mkdir(parents=True)
        (folder / "__init__.py").write_text("")
        shutil.copy2(COMPONENTS_DIR / f"{mod}.py", folder / f"{mod}.py")
        if (COMPONENTS_DIR / f"{mod}.pxd").is_file():
            shutil.copy2(COMPONENTS_DIR / f"{mod}.pxd", folder / f"{mod}.pxd")
    out = tmp / "out"
    env = dict(os.environ)
    env["CFLAGS"] = " ".join(CFLAGS + tuple(env.get("CFLAGS", "").split()))
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, str(stage), str(out), str(jobs), json.dumps(list(modules)),
         json.dumps(DIRECTIVES), COMPILE_PACKAGE], cwd=stage, env=env, capture_output=True,
        text=True, timeout=1800)
    if proc.returncode != 0:
        raise CompileError("compiling the components failed:\n" + proc.stderr[-3000:])
    found = {}
    for mod in modules:
        found[mod] = out / COMPILE_PACKAGE / f"{mod}{native.suffix()}"
        if not found[mod].is_file():
            raise CompileError(f"compiling components/{mod}.py wrote no {found[mod].name}")
    log.info("compiled %d modules in %.0f s", len(found), time.perf_counter() - t0)
    return found


def compile_into(home: Optional[Path] = None, modules: Sequence[str] = native.COMPILED,
                 jobs: int = 2) -> Dict[str, Path]:
    """Compile the modules whose current source has no compiled file in ``home``.

    ``home`` defaults to :func:`components.native.compiled_home`; it (and the cache folder
    above it, when made here) is made with mode 0700 and checked as the FMU cache's folders are.
    Returns module -> file for all of ``modules``; each file is written under a temporary
    name and renamed, and the files of older sources of the same modules are removed.
    """
    from orchestrator.core.private import check_base, private_folder

    def refuse(path: Path, fault: str) -> CompileError:
        return CompileError(f"the compiled modules' folder {path} {fault}; refused")

    if home is None:  # the cache's folders made as the FMU cache makes them: 0700, checked
        root = native.cache_home()
        root.parent.mkdir(parents=True, exist_ok=True)
        check_base(root.parent, refuse)
        home = private_folder(private_folder(root, refuse) / "compiled", refuse)
    else:
        home = private_folder(Path(home), refuse)
    want = {mod: home / f"{mod}-{native.module_key(COMPONENTS_DIR, mod)}{native.suffix()}"
            for mod in modules}
    todo = [mod for mod, path in want.items() if not path.is_file()]
    if todo:
        with tempfile.TemporaryDirectory(prefix="antsmc_cc_") as tmp:
            for mod, path in _run_compile(todo, Path(tmp), jobs).items():
                part = want[mod].with_name(f".{want[mod].name}.{os.getpid()}.part")
                shutil.copyfile(path, part)
                os.chmod(part, 0o600)
                os.replace(part, want[mod])
    for mod, path in want.items():  # another key of the same module: an older source's
        for old in home.glob(f"{mod}-*{native.suffix()}"):
            if old != path and not old.is_symlink():
                old.unlink()
    return want


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m fmus.compiled [--home DIR]``: compile the components into the cache."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m fmus.compiled", description=__doc__.split("\n")[0])
    ap.add_argument("--home", type=Path, default=None, help="folder (default: the user cache)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for mod, path in compile_into(args.home, jobs=args.jobs).items():
        print(f"{mod}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
