"""Run an exported SSP in ECOS (``ecospy``): its Python API in-process, or its ``ecos`` program.

ECOS (``pip install ecospy``; Linux x86_64 and Windows) is a C++ co-simulation engine with a
fixed-step algorithm: every instance steps from t_k to t_k+1, then the outputs are copied to
the connected inputs (Jacobi), as in libcosim and this project's Jacobi master. Its Linux
library needs Intel TBB (Debian's ``libtbb12``); without it ``import ecospy`` fails and
:func:`unavailable_reason` says so.

What ECOS does with our export (ecospy 0.7.2, measured; docs/controller-fmu.md, "ECOS"):

Parameter values
    The ``.ssv`` bindings are applied only for the parameter set named at initialization
    (``init(parameter_set=NAME)``, ``ecos simulate --parameterSet NAME``), by the name in
    ``ssv:ParameterSet name=...``; without one, every FMU runs on its defaults. The export
    names every ``.ssv`` :data:`~orchestrator.interop.export.PARAMETER_SET` (``scenario``),
    which :func:`run_ecos` and :func:`run_ecos_cli` pass.
Time and stop
    The time is a running sum of the step (``t += h``), and ``step_until(stop)`` (and the
    program's ``--stopTime``) stops when that sum reaches the stop minus about a step: 29 steps
    for 0.3 s at 0.01 s, 10 for 0.1 s. :func:`run_ecos` steps ``round(stop / h)`` times;
    :func:`run_ecos_cli` passes ``--stopTime stop + h/2``, which gives the same count.
Read point
    After each step ECOS copies the outputs to the inputs, sets them, and reads the outputs
    again, so what it reports at t_k+1 has the inputs of t_k+1: an output with direct
    feed-through (the sensor's range and bearings, the controller's commands) differs from
    what this project's master records at t_k+1 (read right after the step, on the inputs
    of t_k) by one step of its inputs. The states agree either way.
Failed steps
    An ``fmi2DoStep`` that returns fmi2Error is ignored: the run goes on. :func:`run_ecos`
    reads every instance's ``fmi_status`` (3 once a parameter was refused) after
    initialization and after each step and raises :class:`EcosError`.
CSV (the program)
    Every variable is written with ``std::to_string``: 6 decimals for a Real; a String value
    is written as it is, unquoted, so a value with a comma shifts every column after it.
    :func:`run_ecos_cli` records only the Real outputs asked for (a ``--csvConfig``).
Binaries
    The wheel installs ``ecos`` and ``proxyfmu`` without the execute bit. :func:`ecos_binaries`
    uses executable copies in a private folder when the installed files cannot be run.
"""

from __future__ import annotations

import csv
import logging
import os
import shutil
import stat
import subprocess
import tempfile
import time as _time
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence

from lxml import etree

from orchestrator.core.errors import AuvCosimError
from orchestrator.interop.export import NS, PARAMETER_SET
from orchestrator.interop.sampled import REPORT_COLUMNS, SampledRun, report_line

log = logging.getLogger(__name__)

BINARIES = ("ecos", "proxyfmu")


class EcosError(AuvCosimError, RuntimeError):
    """ECOS could not load or run the system, or an FMU failed under it (names file and call)."""


def unavailable_reason() -> Optional[str]:
    """Why ``ecospy`` cannot be used on this machine, or None if it can."""
    try:
        import ecospy  # noqa: F401
    except ImportError as exc:
        return f"ecospy is not installed ({exc}); pip install ecospy"
    except OSError as exc:  # its native library does not load: libtbb.so.12 missing
        return (f"ecospy's native library does not load ({exc}); on Debian: "
                "apt-get install libtbb12")
    return None


def available() -> bool:
    """True if ``ecospy`` imports and its native library loads."""
    return unavailable_reason() is None


def identifier(column: str) -> str:
    """ECOS's name of ``instance.variable``: ``instance::variable``."""
    inst, var = column.split(".", 1)
    return f"{inst}::{var}"


def ecos_binaries() -> Path:
    """The folder of executable ``ecos`` and ``proxyfmu`` programs of the installed ecospy.

    The package's own folder if its files are executable; else private copies (ecospy 0.7.2's
    wheel drops the execute bit) in ``<tmp>/auv-cosim-ecospy-<uid>/``, refreshed when the
    installed files change.

    Raises
    ------
    EcosError
        If ecospy is not installed or its binaries are missing.
    """
    import ecospy

    pkg = Path(ecospy.__file__).resolve().parent / "binaries"
    missing = [n for n in BINARIES if not (pkg / n).is_file()]
    if missing:
        raise EcosError(f"{pkg}: ecospy ships no {', '.join(missing)} for this platform")
    if all(os.access(pkg / n, os.X_OK) for n in BINARIES):
        return pkg
    cache = Path(tempfile.gettempdir()) / f"auv-cosim-ecospy-{os.getuid()}"
    cache.mkdir(mode=0o700, exist_ok=True)
    st = os.lstat(cache)  # a link is refused, not followed (issue #31)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() \
            or st.st_mode & 0o077:  # others could replace the programs it runs
        raise EcosError(f"{cache} is not a private folder of this user's (a link, another "
                        f"user's, or mode {stat.S_IMODE(st.st_mode):04o}, not 0700); cannot "
                        "place the ECOS programs")
    for name in BINARIES:
        src, dst = pkg / name, cache / name
        st = src.stat()
        if dst.is_file() and dst.stat().st_size == st.st_size and \
                dst.stat().st_mtime_ns >= st.st_mtime_ns and os.access(dst, os.X_OK):
            continue
        tmp = cache / f".{name}.{os.getpid()}.tmp"
        shutil.copyfile(src, tmp)
        tmp.chmod(0o755)
        os.replace(tmp, dst)
        log.info("ECOS: %s copied to %s with the execute bit (the wheel has none)", src, dst)
    return cache


@contextmanager
def _programs_on_path() -> Iterator[Path]:
    """``PATH`` with :func:`ecos_binaries` first (ECOS starts ``proxyfmu`` from ``PATH``)."""
    folder = ecos_binaries()
    old = os.environ.get("PATH")
    os.environ["PATH"] = str(folder) + (os.pathsep + old if old else "")
    try:
        yield folder
    finally:
        if old is None:
            os.environ.pop("PATH", None)
        else:
            os.environ["PATH"] = old


def with_proxy(ssp: Path, out: Path, instances: Sequence[str]) -> Path:
    """Copy ``ssp`` to ``out`` with ``instances`` loaded out of process by ECOS's proxyfmu.

    Each named component's ``source`` becomes ``proxyfmu://localhost?file=<source>``: ECOS
    then runs that FMU in a ``proxyfmu`` child process and talks to it over a local socket.
    (An ECOS extension: other SSP readers do not know the scheme.)

    Raises
    ------
    EcosError
        If an instance is not a component of the system.
    """
    ssp, out = Path(ssp), Path(out)
    with zipfile.ZipFile(ssp) as zin:
        root = etree.fromstring(zin.read("SystemStructure.ssd"))
        found = set()
        for comp in root.iter(f"{{{NS['ssd']}}}Component"):
            if comp.get("name") in instances:
                comp.set("source", f"proxyfmu://localhost?file={comp.get('source')}")
                found.add(comp.get("name"))
        unknown = sorted(set(instances) - found)
        if unknown:
            raise EcosError(f"{ssp}: no component {', '.join(map(repr, unknown))}")
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                data = (etree.tostring(root, xml_declaration=True, encoding="UTF-8")
                        if info.filename == "SystemStructure.ssd" else zin.read(info.filename))
                zout.writestr(info.filename, data)
    return out


def _status_columns(path: Path) -> List[str]:
    """``instance.fmi_status`` of every component whose FMU declares it (this project's)."""
    out = []
    with zipfile.ZipFile(path) as zin:
        root = etree.fromstring(zin.read("SystemStructure.ssd"))
        for comp in root.iter(f"{{{NS['ssd']}}}Component"):
            source = comp.get("source", "").split("file=")[-1]
            try:
                with zipfile.ZipFile(zin.open(source)) as fmu:
                    md = fmu.read("modelDescription.xml")
            except (KeyError, zipfile.BadZipFile):
                continue
            if b'name="fmi_status"' in md:
                out.append(f"{comp.get('name')}.fmi_status")
    return out


def run_ecos(path: Path, stop: float, step: float, variables: Sequence[str],
             integer_variables: Sequence[str] = (),
             parameter_set: Optional[str] = PARAMETER_SET) -> SampledRun:
    """Simulate the SSP ``path`` to ``stop`` in ECOS's Python API; sample after every step.

    Parameters
    ----------
    path : Path
        An exported ``.ssp`` (also one made by :func:`with_proxy`).
    stop : float
        Stop time [s]; ``round(stop / step)`` steps are taken from 0.
    step : float
        Communication step [s] (ECOS does not read the SSD's OSP base step).
    variables, integer_variables : sequence of str
        ``instance.variable`` Real and Integer variables to sample at 0 and after each step.
    parameter_set : str or None
        The parameter set applied at initialization (None: the FMUs' defaults).

    Returns
    -------
    SampledRun
        Samples at ECOS's read point (module notes), ``times`` ECOS's running sum.

    Raises
    ------
    EcosError
        If the system does not load, a variable is unknown, or an FMU reports a failure
        (``fmi_status``) that ECOS ignored.
    """
    from ecospy import EcosSimulation
    from ecospy.lib import EcosLib

    EcosLib.set_log_level("warn")  # not its per-step progress and proxyfmu's start-up lines
    path = Path(path)
    n_steps = int(round(stop / step))
    statuses = _status_columns(path)
    with _programs_on_path():
        try:
            sim = EcosSimulation(step_size=step, ssp_path=str(path))
        except Exception as exc:  # noqa: BLE001 - ecospy raises bare Exception
            raise EcosError(f"{path}: ECOS could not load the system: {exc}") from None
        try:
            ok = sim.init(0.0, parameter_set)
            if ok is False:
                raise EcosError(f"{path}: ECOS init(parameter_set={parameter_set!r}) failed")
            res = SampledRun()
            ids = [(c, identifier(c), sim.get_real) for c in variables]
            ids += [(c, identifier(c), sim.get_integer) for c in integer_variables]
            status_ids = [(c, identifier(c)) for c in statuses]

            def sample(t: float) -> None:
                for col, ident, get in ids:
                    try:
                        value = get(ident)
                    except Exception as exc:  # noqa: BLE001 - ecospy raises bare Exception
                        raise EcosError(f"{path}: ECOS has no variable {col!r}: {exc}") from None
                    res.columns.setdefault(col, []).append(value)
                    res.times.setdefault(col, []).append(t)
                for col, ident in status_ids:
                    if sim.get_integer(ident) != 0:
                        raise EcosError(
                            f"{path}: {col} = {sim.get_integer(ident)} at t = {t:.6g} s: the "
                            "FMU failed (see its log) and ECOS went on regardless")

            sample(sim.get_time())
            t0 = _time.perf_counter()
            for _ in range(n_steps):
                sample(sim.step(1))
            res.wall_time = _time.perf_counter() - t0
            res.steps = n_steps
            sim.terminate()
        finally:
            sim.free()
    return res


def csv_config(variables: Sequence[str]) -> bytes:
    """An ECOS ``--csvConfig`` document that records only ``variables`` (``instance.var``)."""
    ns = "https://github.com/Ecos-platform/ecos/resources/schema/CsvConfig"
    root = etree.Element(f"{{{ns}}}CsvConfig", nsmap={"ecos": ns})
    comps = etree.SubElement(root, f"{{{ns}}}components")
    by_inst: Dict[str, List[str]] = {}
    for col in variables:
        inst, var = col.split(".", 1)
        by_inst.setdefault(inst, []).append(var)
    for inst, names in by_inst.items():
        c = etree.SubElement(comps, f"{{{ns}}}component", name=inst)
        for var in names:
            etree.SubElement(c, f"{{{ns}}}variable", name=var)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def read_ecos_csv(path: Path) -> Dict[str, List[float]]:
    """ECOS's CSV as columns: ``time`` and ``instance.variable`` (Real, Integer, Boolean)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    if not rows:
        raise EcosError(f"{path}: ECOS wrote no CSV rows")
    names = []
    for head in rows[0]:
        name = head.split("[", 1)[0].replace("::", ".", 1)
        names.append(name)
    out: Dict[str, List[float]] = {n: [] for n in names}
    for i, row in enumerate(rows[1:], 2):
        if len(row) != len(names):
            raise EcosError(f"{path}:{i}: {len(row)} fields under {len(names)} names (an "
                            "unquoted String value with a comma?)")
        for n, v in zip(names, row):
            out[n].append(float(v))
    return out


def run_ecos_cli(path: Path, stop: float, step: float, variables: Sequence[str],
                 workdir: Path, parameter_set: Optional[str] = PARAMETER_SET,
                 timeout: float = 600.0) -> SampledRun:
    """Run ``ecos simulate`` on the SSP ``path`` to ``stop``; read the Real ``variables``.

    The program writes ``<workdir>/<name>.csv`` (the SSP's stem) with 6 decimals per value
    (module notes). ``--stopTime`` is ``stop + step/2`` so that ``round(stop / step)`` steps
    are taken.

    Raises
    ------
    EcosError
        If the program fails, or writes no usable CSV.
    """
    path, workdir = Path(path).resolve(), Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    config = workdir / "csv_config.xml"
    config.write_bytes(csv_config(variables))
    exe = ecos_binaries() / "ecos"
    cmd = [str(exe), "simulate", "--path", str(path), "--stepSize", repr(step),
           "--stopTime", repr(stop + step / 2), "--csvConfig", str(config), "-l", "warn"]
    if parameter_set:
        cmd += ["--parameterSet", parameter_set]
    t0 = _time.perf_counter()
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PATH": f"{exe.parent}{os.pathsep}"
                                                     f"{os.environ.get('PATH', '')}"})
    wall = _time.perf_counter() - t0
    out_csv = workdir / f"{path.stem}.csv"
    if proc.returncode != 0 or "[error]" in proc.stdout + proc.stderr or not out_csv.exists():
        raise EcosError(f"{path}: ecos simulate failed (exit {proc.returncode}): "
                        f"{(proc.stdout + proc.stderr).strip()[-2000:]}")
    data = read_ecos_csv(out_csv)
    res = SampledRun(wall_time=wall)
    for col in variables:
        if col not in data:
            raise EcosError(f"{out_csv}: no column {col!r}")
        res.columns[col] = data[col]
        res.times[col] = data["time"]
    res.steps = len(data["time"]) - 1
    return res


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m orchestrator.interop.ecos_run SYSTEM.ssp --stop T [--step H] [--cli]``."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m orchestrator.interop.ecos_run",
                                description="Run an exported .ssp in ECOS (ecospy).")
    p.add_argument("system", help="the .ssp file")
    p.add_argument("--stop", type=float, required=True, help="stop time [s]")
    p.add_argument("--step", type=float, default=0.01, help="communication step [s] "
                   "(default 0.01; ECOS does not read the SSD's OSP base step)")
    p.add_argument("--cli", action="store_true", help="run the ecos program, not the API")
    p.add_argument("--proxy", action="append", default=[], metavar="INSTANCE",
                   help="run INSTANCE out of process (proxyfmu); repeatable")
    args = p.parse_args(argv)
    reason = unavailable_reason()
    if reason:
        print(f"error: {reason}", file=sys.stderr)
        return 2
    try:
        with tempfile.TemporaryDirectory(prefix="auv-ecos-") as tmp:
            system = Path(args.system)
            if args.proxy:
                system = with_proxy(system, Path(tmp) / system.name, args.proxy)
            if args.cli:
                res = run_ecos_cli(system, args.stop, args.step, REPORT_COLUMNS, Path(tmp))
            else:
                res = run_ecos(system, args.stop, args.step, REPORT_COLUMNS)
    except (EcosError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report_line("ECOS" + (" (ecos program)" if args.cli else ""), args.system,
                      args.stop, res, "steps"))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
