"""Which route the components run: compiled (Cython, from these same files) or pure Python.

The modules of :data:`COMPILED` can be compiled by Cython from their own ``.py`` source (no
second copy of any equation; :mod:`fmus.compiled` builds them with floating-point contraction
off, so that both routes give the same doubles). This module decides, once per package and
process, which route each of them is imported from, and says so once (logger ``components``,
level INFO); it is standard library only, and never compiled.

* ``$AUV_COSIM_PURE`` set to anything but ``""`` or ``0``: the pure source, always.
* a compiled module beside its source (an FMU's bundle: ``rbf.cpython-311-x86_64-linux-gnu.so``
  beside ``rbf.py``): that one, when this interpreter's ABI is the build's (its file suffix is
  one of ``importlib.machinery.EXTENSION_SUFFIXES``); another Python falls back to the source.
* otherwise (the package as installed or checked out) a compiled module in the user's cache,
  ``<cache>/compiled/<module>-<key><suffix>``, where ``<key>`` hashes the module's source
  and its ``.pxd`` (:func:`module_key`), so an edited source never runs stale code; the
  cache folder is the FMU cache's (:func:`cache_home`), and it and the file must be this
  user's and not writable by others, or the source is used and the reason logged.

:func:`route` tells what was chosen (the FMU adapters write it to the FMU's log once).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import logging
import os
import stat
import sys
import types
from pathlib import Path
from typing import Dict, Optional, Union

__all__ = ["COMPILED", "PURE_ENV", "cache_home", "compiled_home", "install", "module_key",
           "route"]

log = logging.getLogger("components")

#: The modules compiled (the hot path of a macro step: the plant's RK4, the controller's
#: laws and networks, guidance and sensing); every other module is pure everywhere.
COMPILED = ("antsmc_law", "controller", "guidance", "plant", "rbf", "sensor", "target",
            "variables")
#: Set (not "" or "0"): the pure source for every module, compiled files present or not.
PURE_ENV = "AUV_COSIM_PURE"
CACHE_ENV = "AUV_COSIM_CACHE"
#: How :mod:`fmus.compiled` compiles: the C compiler's flags (no fused multiply-add, no
#: reassociation: each operation rounds as Python's; -g0: no debug information) and Cython's
#: directives (cpow: ``a ** b`` of doubles is C pow(), a double, as Python's for a >= 0, not
#: the complex power of Cython's Python-3 default, which rounded tau_u 1 ulp off at t = 0)
CFLAGS = ("-O2", "-ffp-contract=off", "-fno-fast-math", "-g0")
DIRECTIVES = {"language_level": 3, "binding": True, "cpow": True}
#: The package name the modules are compiled under, which no module is ever imported by.
#: Cython bakes a module's compile-time name in: at its import it enters itself in
#: ``sys.modules`` under that name (when absent), finds ``from .antsmc_law import channel_law``
#: by that name first, and gives it to the classes it defines as ``__module__``. Compiled as
#: ``components.*``, an FMU bundle's controller bound the host's own ``components.antsmc_law``
#: (or another FMU's) and its classes were not its bundle's, so the FMU state refused them.
#: :class:`_CompiledLoader` undoes all three (the name is unique to make that safe).
COMPILE_PACKAGE = "_auv_cosim_compiled"
#: What a compiled module is made with, part of its key: a change rebuilds every module.
COMPILE_TAG = " ".join(("cython3", f"package={COMPILE_PACKAGE}") + CFLAGS
                       + tuple(f"{k}={v}" for k, v in sorted(DIRECTIVES.items())))

_ROUTES: Dict[str, Dict[str, str]] = {}  # package -> module -> "compiled: <file>" / "pure: why"


def pure_forced() -> bool:
    """True if ``$AUV_COSIM_PURE`` asks for the pure route."""
    return os.environ.get(PURE_ENV, "") not in ("", "0")


def module_key(folder: Union[str, Path], mod: str) -> str:
    """The key of ``mod``'s compiled file: SHA-256 (16 hex) of what it is compiled from.

    :data:`COMPILE_TAG`, the module's source ``<folder>/<mod>.py`` and its Cython declarations
    ``<folder>/<mod>.pxd`` when there is one (:mod:`fmus.compiled` compiles each module with
    its own ``.pxd`` and no other's).

    Raises
    ------
    OSError
        If a file cannot be read.
    """
    folder = Path(folder)
    digest = hashlib.sha256(COMPILE_TAG.encode() + b"\0" + (folder / f"{mod}.py").read_bytes())
    pxd = folder / f"{mod}.pxd"
    if pxd.is_file():
        digest.update(b"\0pxd\0" + pxd.read_bytes())
    return digest.hexdigest()[:16]


def cache_home() -> Path:
    """auv-cosim's cache folder for this user (not made here).

    ``$AUV_COSIM_CACHE``, else the platform's (``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux,
    ``~/Library/Caches`` on macOS, ``%LOCALAPPDATA%`` on Windows) under ``auv-cosim``.
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    home = Path.home()
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or home / "AppData" / "Local")
        return base / "auv-cosim" / "Cache"
    if sys.platform == "darwin":
        return home / "Library" / "Caches" / "auv-cosim"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else home / ".cache"  # XDG: relative ignored
    return base / "auv-cosim"


def compiled_home() -> Path:
    """Where the compiled modules of the installed package are cached: ``<cache>/compiled``."""
    return cache_home() / "compiled"


def suffix() -> str:
    """The file suffix of an extension module for this interpreter (``.cpython-311-...so``)."""
    return importlib.machinery.EXTENSION_SUFFIXES[0]


def _unsafe(path: Path, folder: bool) -> Optional[str]:
    """Why ``path`` may not be loaded from, or None.

    None: this user's, not a link, not writable by others (a folder: no access for others).
    """
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f"{path}: {exc.strerror}"
    if stat.S_ISLNK(st.st_mode):
        return f"{path} is a symbolic link"
    if not (stat.S_ISDIR(st.st_mode) if folder else stat.S_ISREG(st.st_mode)):
        return f"{path} is not a {'folder' if folder else 'regular file'}"
    uid = getattr(os, "geteuid", lambda: None)()
    if uid is not None and st.st_uid != uid:
        return f"{path} is not this user's"
    if st.st_mode & (0o077 if folder else 0o022):
        return f"{path} has mode {stat.S_IMODE(st.st_mode):o}"
    return None


class _CompiledLoader(importlib.machinery.ExtensionFileLoader):
    """Loads a compiled module as the module it is loaded as, not by its compile-time name.

    After the module runs: its entry in ``sys.modules`` under :data:`COMPILE_PACKAGE` is
    removed (so the next compiled module's relative imports resolve in its own package), and
    its classes' ``__module__`` is the name it was loaded by (what ``components/state.py``
    records, and pickle finds).
    """

    def exec_module(self, module: types.ModuleType) -> None:  # noqa: D102 - the ABC's
        super().exec_module(module)
        baked = f"{COMPILE_PACKAGE}.{module.__name__.rpartition('.')[2]}"
        if baked != module.__name__ and sys.modules.get(baked) is module:
            del sys.modules[baked]
        for value in list(vars(module).values()):
            if isinstance(value, type) and value.__module__ == baked:
                try:
                    value.__module__ = module.__name__
                except TypeError:  # an extension type's name is fixed (none is compiled here)
                    pass


class _Finder(importlib.abc.MetaPathFinder):
    """Imports ``<package>.<module>`` of :data:`COMPILED` by the route chosen at install."""

    def __init__(self, package: str, folder: Path) -> None:
        self.package, self.folder = package, folder
        self.choice: Dict[str, Union[Path, str]] = {
            mod: (f"${PURE_ENV} is set" if pure_forced() else self._compiled(mod))
            for mod in COMPILED}
        _ROUTES[package] = {mod: (f"compiled: {c}" if isinstance(c, Path) else f"pure: {c}")
                            for mod, c in self.choice.items()}
        done = sorted(m for m, c in self.choice.items() if isinstance(c, Path))
        if done:
            log.info("%s: compiled %s (%s)%s", package, ", ".join(done),
                     self.choice[done[0]].parent,
                     "" if len(done) == len(COMPILED) else "; the others pure")
        else:
            log.info("%s: pure Python (%s)", package, self.choice[COMPILED[0]])

    def find_spec(self, fullname, path=None, target=None):  # noqa: ANN001 - the ABC's
        pkg, _, mod = fullname.rpartition(".")
        if pkg != self.package or mod not in self.choice:
            return None
        chosen = self.choice[mod]
        if isinstance(chosen, Path):
            loader: importlib.abc.Loader = _CompiledLoader(fullname, str(chosen))
            return importlib.util.spec_from_file_location(fullname, str(chosen), loader=loader)
        source = str(self.folder / f"{mod}.py")
        loader = importlib.machinery.SourceFileLoader(fullname, source)
        return importlib.util.spec_from_file_location(fullname, source, loader=loader)

    def _compiled(self, mod: str) -> Union[Path, str]:
        """The compiled file of ``mod`` to load, or why the source is used."""
        beside = self.folder / f"{mod}{suffix()}"
        if beside.is_file():  # an FMU's bundle, built for this interpreter
            return beside
        if any(p.suffix in (".so", ".pyd") for p in self.folder.glob(f"{mod}.*")):
            return f"compiled for another Python than {sys.version.split()[0]}"
        if self.folder.parent.name.startswith("antsmc_"):  # an FMU's bundle: never the cache
            return "not compiled into this FMU (auv-cosim build --pure)"
        home = compiled_home()
        try:
            key = module_key(self.folder, mod)
        except OSError as exc:
            return f"source unreadable: {exc}"
        cand = home / f"{mod}-{key}{suffix()}"
        if not os.path.lexists(cand):
            return f"not compiled for these sources in {home} (auv-cosim build)"
        fault = _unsafe(home, folder=True) or _unsafe(cand, folder=False)
        return cand if fault is None else f"refused: {fault}"


def route(package: str = __package__ or "components") -> Dict[str, str]:
    """``{module: "compiled: <file>" or "pure: <reason>"}`` for the modules imported so far."""
    return dict(_ROUTES.get(package, {}))


def install(package: str, folder: str) -> None:
    """Put the route finder for ``package`` (its folder ``folder``) first on ``sys.meta_path``."""
    if not any(isinstance(f, _Finder) and f.package == package for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder(package, Path(folder)))
