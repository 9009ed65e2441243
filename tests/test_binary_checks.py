"""Issue #18, "every input checked; the binaries check what they are given": rows S14 and S15.

S14: the status shim's ``fmi2Instantiate`` refuses a resources folder of another FMU (the
controller's binary given the plant's resources ran the plant's model under the controller's
GUID). Every FMU's ``resources/fmu_identity.txt`` (written by fmus/build.py) names its model
identifier and GUID, which the shim compares with its own; the refusal is NULL and one line
through the host's logger. Tried through the C host (tests/c_host/fmu_host.c, a child process)
and through fmpy (a Python child), on copies of the extracted FMUs.

S15: the master's FMU reading and extraction (orchestrator/core/fmi.py: ``read_fmu``,
``load_slave``) refuse, before anything is inflated or extracted, an archive with a symbolic
link member, a member name or path over the platform's limits, a member or a total over the
declared size limits, or a path leaving the extraction folder: :class:`FmuFileError`, one line
naming the file and the member; ``auv-cosim run`` then exits with status 2 and that line. The
large members are declared, not written (a patched central directory), except one 300 MiB
member of zeros that deflates to about 1 MiB.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import struct
import subprocess
import sys
import sysconfig
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List

import pytest
from fmpy import extract, read_model_description
from helpers import HostRun, run_c_host, signal_text

from orchestrator.cli import main
from orchestrator.core import fmi
from orchestrator.core.fmi import FmuFileError, check_members, load_slave, path_limits, read_fmu

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
CONTROLLER = 'fmu = "AntsmcController"'
IDENTITY = "fmu_identity.txt"

needs_libpython = pytest.mark.skipif(
    not sysconfig.get_config_var("Py_ENABLE_SHARED"),
    reason="the C host needs a Python built with --enable-shared (libpython.so)")


# == S14: a resources folder of another FMU ====================================================
@dataclass
class Extracted:
    ident: str
    folder: Path
    guid: str

    @property
    def binary(self) -> Path:
        return self.folder / "binaries" / "linux64" / f"{self.ident}.so"

    @property
    def resources(self) -> Path:
        return self.folder / "resources"


@pytest.fixture(scope="module")
def extracted(built_fmus, tmp_path_factory) -> Dict[str, Extracted]:
    """The controller and the plant, each extracted once (copied by the tests that change
    them)."""
    out = {}
    for ident in ("AntsmcController", "AuvPlant"):
        folder = Path(extract(str(built_fmus[ident]),
                              unzipdir=str(tmp_path_factory.mktemp(ident))))
        out[ident] = Extracted(ident, folder, read_model_description(str(built_fmus[ident])).guid)
    return out


def copy_of(e: Extracted, where: Path, resources_of: Extracted = None) -> Extracted:
    """A copy of ``e``'s extracted folder, with the resources of ``resources_of`` if given."""
    target = where / f"{e.ident}-copy"
    shutil.copytree(e.folder, target)
    if resources_of is not None:
        shutil.rmtree(target / "resources")
        shutil.copytree(resources_of.resources, target / "resources")
    return Extracted(e.ident, target, e.guid)


def host(c_host: Path, e: Extracted, calls: List[str], tmp_path: Path) -> HostRun:
    """``calls`` on ``e``'s binary in the C host (a child); fail clearly if it crashed."""
    return run_c_host(c_host, e.binary, e.resources.as_uri(), e.guid, "h", calls, tmp_path)


def refusal(found: Extracted, expected: Extracted, folder: Path, other_build: bool = False) -> str:
    """The shim's line for ``expected``'s binary given ``found``'s resources in ``folder``."""
    whose = f"another build of {found.ident}" if other_build else f"the FMU {found.ident}"
    return (f"fmi2Instantiate: the resources folder belongs to {whose} (GUID {found.guid}), "
            f"not to this FMU {expected.ident} (GUID {expected.guid}) whose binary is loaded: "
            f"folder '{folder}' (fmuResourceLocation '{folder.as_uri()}'); give this FMU its "
            "own resources folder")


def test_every_fmu_says_whose_its_resources_are(built_fmus):
    for ident, path in built_fmus.items():
        with zipfile.ZipFile(path) as zf:
            text = zf.read(f"resources/{IDENTITY}").decode()
        guid = read_model_description(str(path)).guid
        assert f"\nmodelIdentifier={ident}\nguid={guid}\n" in text, (ident, text)


@needs_libpython
@pytest.mark.parametrize("binary, resources", [("AntsmcController", "AuvPlant"),
                                               ("AuvPlant", "AntsmcController")])
def test_a_binary_refuses_another_fmus_resources_in_a_c_host(c_host, extracted, tmp_path,
                                                             binary, resources):
    """The controller's binary (its own GUID) given the plant's resources folder, and the other
    way round: NULL and one line naming both identities and the folder; no crash, also with
    logging off and without a logger."""
    mixed = copy_of(extracted[binary], tmp_path, resources_of=extracted[resources])
    run = host(c_host, mixed, ["instantiate", "setup 0"], tmp_path)
    assert run.status("instantiate") == "NULL" and run.status("setup 0") == "Error"
    assert run.errors() == [refusal(extracted[resources], extracted[binary], mixed.resources)]
    assert len(run.log.strip().splitlines()) == 1, run.log
    run = host(c_host, mixed, ["instantiate 0", "instantiate_nolog", "free"], tmp_path)
    assert run.lines[:2] == ["instantiate -> NULL", "instantiate_nolog -> NULL"], run.lines
    assert len(run.errors()) == 1  # logging off: the reason still reaches the host; no logger: none


@needs_libpython
def test_the_unchanged_copy_still_runs_in_a_c_host(c_host, extracted, tmp_path):
    u = copy_of(extracted["AntsmcController"], tmp_path)
    calls = ["instantiate", "setup 0", "enter", "exit", "step 0 0.01", "terminate", "free"]
    run = host(c_host, u, calls, tmp_path)
    assert run.status("instantiate") == "instance", run.log
    assert all(run.status(c) == "OK" for c in calls[1:-1]), run.lines
    assert run.errors() == []


IDENTITY_CASES = {
    "missing": (None, "is not this FMU's resources folder: it has no fmu_identity.txt naming "
                      "the FMU it belongs to (this FMU: AntsmcController, GUID {guid}"),
    "no keys": (b"\xff\xfe garbage \x00\n" * 100 + b"x" * 5000,
                "is not this FMU's resources folder: its fmu_identity.txt names no "
                "modelIdentifier and no guid (expected modelIdentifier=AntsmcController and "
                "guid={guid})"),
    "no guid": (b"modelIdentifier=AntsmcController\n", "its fmu_identity.txt names no guid"),
    "another build": (b"modelIdentifier=AntsmcController\nguid=0000-other-build\n",
                      "the resources folder belongs to another build of AntsmcController "
                      "(GUID 0000-other-build), not to this FMU AntsmcController (GUID {guid})"),
    "same GUID, other model": (b"modelIdentifier=AuvPlant\nguid={guid}\n",
                               "the resources folder belongs to the FMU AuvPlant (GUID {guid}), "
                               "not to this FMU AntsmcController"),
    "non-ASCII values": (b"modelIdentifier=Auv\xc3\xa9%n%s\nguid=\x01{guid}\n",
                         "belongs to the FMU Auv??%n%s (GUID ?{guid})"),
}


@needs_libpython
@pytest.mark.parametrize("case", list(IDENTITY_CASES))
def test_a_missing_broken_or_foreign_identity_is_refused(c_host, extracted, tmp_path, case):
    content, fragment = IDENTITY_CASES[case]
    u = copy_of(extracted["AntsmcController"], tmp_path)
    ident = u.resources / IDENTITY
    ident.unlink()
    if content is not None:
        ident.write_bytes(content.replace(b"{guid}", u.guid.encode()))
    run = host(c_host, u, ["instantiate", "setup 0"], tmp_path)
    assert run.status("instantiate") == "NULL" and run.status("setup 0") == "Error"
    errors = run.errors()
    assert len(errors) == 1 and errors[0].startswith("fmi2Instantiate: "), run.log
    assert fragment.replace("{guid}", u.guid) in errors[0], errors[0]


def zip_folder(folder: Path, out: Path) -> Path:
    """An ``.fmu`` of an extracted folder (files only, relative names)."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(folder).as_posix())
    return out


FMPY_CHILD = '''
import json, sys
from collections import deque
from fmpy.fmi2 import FMU2Slave
from orchestrator.core.signals import reset_pythonfmu_at_exit
from orchestrator.core.fmi import FmuFileError, _make_callbacks, load_slave
reset_pythonfmu_at_exit()
foreign, good, folder, guid = sys.argv[1:5]
out = {}
try:
    load_slave(foreign, "c").free()
    out["foreign"] = "loaded"
except FmuFileError as exc:
    out["foreign"] = str(exc)
sink = deque()
callbacks, env = _make_callbacks(sink)
fmu = FMU2Slave(guid=guid, unzipDirectory=folder, modelIdentifier="AntsmcController",
                instanceName="d")
try:
    fmu.instantiate(loggingOn=True, callbacks=callbacks)
    out["direct"] = "instance"
except Exception as exc:
    out["direct"] = type(exc).__name__
out["messages"] = [[r.status, r.message] for r in sink]
s = load_slave(good, "g")
s.fmu.setupExperiment(startTime=0.0)
s.fmu.enterInitializationMode()
s.fmu.exitInitializationMode()
s.fmu.doStep(0.0, 0.01)
s.free()
out["good"] = "ran"
print(json.dumps(out))
'''


def test_the_controller_refuses_the_plants_resources_in_fmpy(extracted, tmp_path):
    """Through fmpy: load_slave of an FMU whose resources are the plant's gives one line (the
    shim's reason), fmpy on the extracted folder gets one error message; the unchanged FMU
    still loads and steps."""
    ctrl, plant = extracted["AntsmcController"], extracted["AuvPlant"]
    mixed = copy_of(ctrl, tmp_path / "mixed", resources_of=plant)
    foreign = zip_folder(mixed.folder, tmp_path / "foreign.fmu")
    good = zip_folder(copy_of(ctrl, tmp_path / "good").folder, tmp_path / "good.fmu")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]]
                                                       if env.get("PYTHONPATH") else []))
    proc = subprocess.run([sys.executable, "-c", FMPY_CHILD, str(foreign), str(good),
                           str(mixed.folder), ctrl.guid], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"the fmpy child {signal_text(proc.returncode)}:\n" \
                                 f"{proc.stderr[-3000:]}"
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    line = got["foreign"]
    assert "\n" not in line and line.startswith(f"{foreign}: fmi2Instantiate failed for instance "
                                                "'c': fmi2Instantiate: the resources folder "
                                                f"belongs to the FMU AuvPlant (GUID {plant.guid})"
                                                f", not to this FMU AntsmcController (GUID "
                                                f"{ctrl.guid}) whose binary is loaded"), line
    assert got["direct"] == "Exception", got  # fmpy: "Failed to instantiate model"
    assert got["messages"] == [["ERROR", refusal(plant, ctrl, mixed.resources)]], got
    assert got["good"] == "ran"


# == S15: archive members that may not be extracted ============================================
def _copy_with(src: Path, dst: Path, extra) -> Path:
    """``src`` rewritten to ``dst`` with the members ``extra`` ((ZipInfo or name, data)) added."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item.filename))
        for info, data in extra:
            zout.writestr(info, data)
    return dst


def _declare_size(fmu: Path, member: str, size: int) -> None:
    """Patch the central directory: ``member`` declares ``size`` bytes uncompressed (nothing
    of that size is written; zipfile reads the sizes from the central directory)."""
    data = bytearray(fmu.read_bytes())
    name = member.encode()
    i = data.find(b"PK\x01\x02")
    while i >= 0:
        n = struct.unpack_from("<H", data, i + 28)[0]
        if data[i + 46:i + 46 + n] == name:
            struct.pack_into("<I", data, i + 24, size)
            fmu.write_bytes(bytes(data))
            return
        i = data.find(b"PK\x01\x02", i + 4)
    raise AssertionError(f"{member} not in the central directory of {fmu}")


def _symlink(src: Path, dst: Path) -> Path:
    info = zipfile.ZipInfo("resources/link.py")
    info.create_system = 3
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    return _copy_with(src, dst, [(info, "/etc/passwd")])


def _fifo(src: Path, dst: Path) -> Path:
    info = zipfile.ZipInfo("resources/pipe")
    info.create_system = 3
    info.external_attr = (stat.S_IFIFO | 0o644) << 16
    return _copy_with(src, dst, [(info, "")])


LONG_NAME = "resources/" + "a" * 300 + ".txt"
LONG_PATH = "resources/" + ("d" * 200 + "/") * 21 + "f.txt"  # 4236 bytes


def _declared(member: str, size: int, count: int = 1):
    def make(src: Path, dst: Path) -> Path:
        names = [member.format(i) for i in range(count)]
        _copy_with(src, dst, [(n, b"x") for n in names])
        for n in names:
            _declare_size(dst, n, size)
        return dst
    return make


def _zeros(src: Path, dst: Path) -> Path:
    """A real member of 300 MiB of zeros (about 1 MiB deflated)."""
    _copy_with(src, dst, [])
    with zipfile.ZipFile(dst, "a", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open("resources/zeros.bin", "w", force_zip64=True) as fh:
            chunk = bytes(2**20)
            for _ in range(300):
                fh.write(chunk)
    return dst


# name: (how to make it from the controller FMU, fragments of the message)
BAD = {
    "symlink": (_symlink, ["has a member 'resources/link.py' that is a symbolic link; an FMU's "
                           "members must be plain files and folders"]),
    "fifo": (_fifo, ["has a member 'resources/pipe' that is a named pipe"]),
    "300-character name": (lambda s, d: _copy_with(s, d, [(LONG_NAME, b"x")]),
                           ["has a member 'resources/aaaaaaaaaaaaaaaaaaaaaaaaaaaaaa...",
                            "(314 characters) whose name 'aaaa", "is 304 bytes long, over this "
                            "platform's limit of 255 bytes for a file name (NAME_MAX)"]),
    "path over PATH_MAX": (lambda s, d: _copy_with(s, d, [(LONG_PATH, b"x")]),
                           ["has a member 'resources/dddd", "(4236 characters) whose path is "
                            "4236 bytes long, over this platform's limit of 4095 bytes for a "
                            "path (PATH_MAX)"]),
    "1 GiB member (declared)": (_declared("resources/big.bin", 2**30),
                                ["has a member 'resources/big.bin' of 1073741824 bytes "
                                 "uncompressed (1.0 GiB), over the limit of 256 MiB per member "
                                 "(orchestrator.core.fmi.MAX_MEMBER_BYTES)"]),
    "300 MiB of zeros": (_zeros, ["has a member 'resources/zeros.bin' of 314572800 bytes "
                                  "uncompressed (300 MiB), over the limit of 256 MiB"]),
    "1.25 GiB in all": (_declared("resources/blob{}.bin", 250 * 2**20, count=5),
                        ["its members hold more than 1.0 GiB uncompressed (the limit, "
                         "orchestrator.core.fmi.MAX_TOTAL_BYTES, is passed at member "
                         "'resources/blob4.bin'"]),
    "zip-slip ..": (lambda s, d: _copy_with(s, d, [(zipfile.ZipInfo("resources/../../evil.py"),
                                                    b"x")]),
                    ["has an illegal member path 'resources/../../evil.py' in its archive "
                     "(absolute, a drive, a backslash or '..': it would be written outside the "
                     "extraction folder)"]),
    "absolute path": (lambda s, d: _copy_with(s, d, [(zipfile.ZipInfo("/tmp/evil.py"), b"x")]),
                      ["has an illegal member path '/tmp/evil.py'", "outside the extraction"]),
}


@pytest.fixture(scope="module")
def bad_fmus(built_fmus, tmp_path_factory) -> Dict[str, Path]:
    """Each bad variant of the controller FMU, by case name (each alone in its folder)."""
    base = tmp_path_factory.mktemp("bad_members")
    out = {}
    for i, (name, (make, _)) in enumerate(BAD.items()):
        folder = base / f"case{i}"
        folder.mkdir()
        out[name] = make(built_fmus["AntsmcController"], folder / "bad.fmu")
    return out


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_member_is_refused_before_extraction(case, bad_fmus, built_fmus, tempdir):
    fmu, fragments = bad_fmus[case], BAD[case][1]
    with pytest.raises(FmuFileError) as info:
        read_fmu(fmu)
    line = str(info.value)
    assert line.startswith(f"{fmu}: ") and "\n" not in line, line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    # load_slave checks again (also when given the model description: nothing is extracted)
    md = read_model_description(str(built_fmus["AntsmcController"]))
    for kw in ({}, {"model_description": md}):
        with pytest.raises(FmuFileError) as info:
            load_slave(fmu, "c", **kw)
        assert fragments[0] in str(info.value), str(info.value)
        assert list(tempdir.iterdir()) == []


def test_a_path_too_long_for_the_extraction_folder_is_refused_by_load_slave(built_fmus,
                                                                            tmp_path, tempdir):
    """A member path that fits PATH_MAX alone but not below the extraction folder."""
    name = "resources/" + ("d" * 200 + "/") * 20 + "f" * 50  # 4080 bytes
    fmu = _copy_with(built_fmus["AntsmcController"], tmp_path / "deep.fmu", [(name, b"x")])
    read_fmu(fmu)  # alone it fits
    with pytest.raises(FmuFileError) as info:
        load_slave(fmu, "c")
    line = str(info.value)
    assert re.search(r"has a member 'resources/d+\.\.\.f+' \(4080 characters\) whose path "
                     rf"extracted into {re.escape(str(tempdir))}/auv_cosim_c_\w+ is \d+ bytes",
                     line), line
    assert list(tempdir.iterdir()) == []


@pytest.mark.parametrize("case", ["symlink", "300-character name", "1 GiB member (declared)"])
def test_run_with_a_bad_member_is_exit_2_and_one_line(case, bad_fmus, built_fmus, tmp_path,
                                                      tempdir, capsys):
    fmu, fragments = bad_fmus[case], BAD[case][1]
    text = PAPER.read_text()
    assert CONTROLLER in text
    sc = tmp_path / "case.toml"
    sc.write_text(text.replace(CONTROLLER, f'fmu = "{fmu}"'))
    out = tmp_path / "results" / "out"
    rc = main(["run", str(sc), "--fmu-dir", str(built_fmus["AuvPlant"].parent), "--no-build",
               "--stop", "0.1", "-q", "--no-figures", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    line = err[0]
    assert line.startswith("error: ") and re.search(r"case\.toml:\d+: instance 'controller': ",
                                                    line), line
    assert f"{fmu}: " in line and fragments[0] in line, line
    assert list(tempdir.iterdir()) == [] and not (tmp_path / "results").exists()


def test_the_cli_process_says_one_line_without_a_traceback(bad_fmus, built_fmus, tmp_path):
    """``auv-cosim run`` as its own process (what a study row runs): exit 2, one line."""
    fmu = bad_fmus["300-character name"]
    sc = tmp_path / "case.toml"
    sc.write_text(PAPER.read_text().replace(CONTROLLER, f'fmu = "{fmu}"'))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]]
                                                       if env.get("PYTHONPATH") else []))
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", str(sc), "--fmu-dir",
                           str(built_fmus["AuvPlant"].parent), "--no-build", "--stop", "0.1",
                           "-q", "--no-figures", "--out", str(tmp_path / "out")], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr and "[Errno" not in proc.stderr, \
        proc.stderr
    assert "whose name 'aaaa" in lines[0] and "NAME_MAX" in lines[0], lines[0]


def test_a_good_fmu_still_loads(built_fmus, tempdir):
    fmu = built_fmus["AntsmcController"]
    md = read_fmu(fmu)
    with zipfile.ZipFile(fmu) as zf:
        check_members(fmu, zf.infolist(), tempdir)
    slave = load_slave(fmu, "c", model_description=md)
    try:
        slave.fmu.setupExperiment(startTime=0.0)
        slave.fmu.enterInitializationMode()
        slave.fmu.exitInitializationMode()
        slave.fmu.doStep(0.0, 0.01)
    finally:
        slave.free()
    assert list(tempdir.iterdir()) == []


def test_the_limits_and_their_fallbacks(tmp_path, monkeypatch):
    assert fmi.MAX_MEMBER_BYTES == 256 * 2**20 and fmi.MAX_TOTAL_BYTES == 2**30
    name_max, path_max = path_limits(tmp_path)
    assert name_max >= 14 and path_max >= 256

    def no_pathconf(where, key):
        raise OSError(22, "Invalid argument")
    monkeypatch.setattr(os, "pathconf", no_pathconf)
    assert path_limits(tmp_path) == (255, 4096)
    monkeypatch.setattr(os, "pathconf", lambda where, key: -1)
    assert path_limits() == (255, 4096)
