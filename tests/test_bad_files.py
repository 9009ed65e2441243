"""Bad files and output locations (issue #9): one line naming the file and the problem, the
documented exit status (docs/errors.md), nothing lost, nothing left behind.

Every command goes through ``orchestrator.cli.main``. ``tempfile.gettempdir()`` is pointed at
a fresh folder for each test, so a folder that an FMU extraction (fmpy's ``mkdtemp``, this
project's ``auv_cosim_*``) leaves behind shows up, whatever other processes do in /tmp.
"""

from __future__ import annotations

import errno
import json
import os
import random
import re
import zipfile
from pathlib import Path
from types import SimpleNamespace

import pytest

from orchestrator.auv.plots import load_results
from orchestrator.cli import main
from orchestrator.core import output as output_mod
from orchestrator.core import recorder as recorder_mod
from orchestrator.core.lock import LOCK_NAME as LOCK  # the folder's lock file stays (lock.py)
from orchestrator.core.recorder import CsvRecorder
from orchestrator.core.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
CONTROLLER = 'fmu = "AntsmcController"'


def one_error_line(capsys: pytest.CaptureFixture, *fragments: str) -> str:
    """The single line on stderr; it starts with ``error:`` and contains every fragment."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("error: "), line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    return line


# -- broken FMU files -------------------------------------------------------------------------
def _rewrite(src: Path, dst: Path, change) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = change(item.filename, zin.read(item.filename))
            if data is not None:
                zout.writestr(item.filename, data)
    return dst


def _flip_middle(raw: bytes) -> bytes:
    b = bytearray(raw)
    for i in range(len(b) // 3, len(b) // 3 + 200):
        b[i] ^= 0xFF
    return bytes(b)


SO = "binaries/linux64/AntsmcController.so"
MD = "modelDescription.xml"
# name: (how to make it from the controller FMU, what the message says)
CASES = {
    "truncated": (lambda src, dst: dst.write_bytes(src.read_bytes()[:len(src.read_bytes()) // 2]),
                  "is not a zip archive"),
    "empty": (lambda src, dst: dst.write_bytes(b""), "is empty (0 bytes)"),
    "random": (lambda src, dst: dst.write_bytes(random.Random(9).randbytes(4096)),
               "is not a zip archive"),
    "text": (lambda src, dst: dst.write_text("not an FMU\n"), "is not a zip archive"),
    "damaged": (lambda src, dst: dst.write_bytes(_flip_middle(src.read_bytes())),
                "is a damaged zip archive"),
    "broken_xml": (lambda src, dst: _rewrite(src, dst, lambda n, d: d[:len(d) // 2]
                                             if n == MD else d),
                   "modelDescription.xml is not well-formed XML"),
    "no_model_description": (lambda src, dst: _rewrite(src, dst, lambda n, d: None
                                                       if n == MD else d),
                             "has no modelDescription.xml"),
    "no_binary": (lambda src, dst: _rewrite(src, dst, lambda n, d: None
                                            if n.startswith("binaries/linux64/") else d),
                  "has no binary for this platform: binaries/linux64/AntsmcController.so is "
                  "missing"),
    "not_a_library": (lambda src, dst: _rewrite(src, dst, lambda n, d: b"junk" * 100
                                                if n == SO else d),
                      "is not a shared library"),
}
# loads with dlopen only in a run: the extraction exists when it fails
UNLOADABLE = (lambda src, dst: _rewrite(src, dst, lambda n, d: b"\x7fELF" + b"\x00" * 4000
                                        if n == SO else d), "cannot be loaded")


@pytest.fixture(scope="module")
def bad_fmus(built_fmus: dict, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Each broken variant of the controller FMU, by case name (each alone in its folder)."""
    base = tmp_path_factory.mktemp("bad_fmus")
    out = {}
    for name, (make, _) in {**CASES, "unloadable": UNLOADABLE}.items():
        folder = base / name
        folder.mkdir()
        make(built_fmus["AntsmcController"], folder / f"{name}.fmu")
        out[name] = folder / f"{name}.fmu"
    return out


def scenario_with(tmp_path: Path, fmu: Path) -> Path:
    """The paper's scenario with the controller taken from ``fmu`` (a path)."""
    text = PAPER.read_text()
    assert CONTROLLER in text
    path = tmp_path / "case.toml"
    path.write_text(text.replace(CONTROLLER, f'fmu = "{fmu}"'))
    return path


@pytest.mark.fmu
@pytest.mark.parametrize("case", [*CASES, "unloadable"])
def test_run_with_a_broken_fmu(case, bad_fmus, built_fmus, tmp_path, tempdir, capsys):
    fmu, fragment = bad_fmus[case], (CASES.get(case) or UNLOADABLE)[1]
    sc = scenario_with(tmp_path, fmu)
    out = tmp_path / "results" / "out"
    cwd = os.getcwd()
    rc = main(["run", str(sc), "--fmu-dir", str(built_fmus["AuvPlant"].parent), "--no-build",
               "--stop", "0.1", "-q", "--no-figures", "--out", str(out)])
    assert rc == 2
    line = one_error_line(capsys, str(fmu), fragment, "instance 'controller'")
    assert re.search(r"case\.toml:\d+: ", line), line           # and the scenario line
    assert list(tempdir.iterdir()) == []                         # every extraction removed
    assert not (tmp_path / "results").exists()                   # no empty results folder
    assert os.getcwd() == cwd


@pytest.mark.fmu
def test_an_fmu_never_freed_leaves_nothing_at_exit(built_fmus, tmp_path):
    import subprocess
    import sys

    tmp = tmp_path / "tmpdir"
    tmp.mkdir()
    code = ("from orchestrator.core.fmi import load_slave; import sys; "
            "s = load_slave(sys.argv[1], 'kept'); print(s.unzip_dir)")
    proc = subprocess.run([sys.executable, "-c", code, str(built_fmus["AuvPlant"])], cwd=ROOT,
                          env={**os.environ, "TMPDIR": str(tmp)}, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().startswith(str(tmp / "auv_cosim_kept_"))
    assert list(tmp.iterdir()) == []


BROKEN_CODE_HOST = """
import sys
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description(sys.argv[1])
s = FMU2Slave(guid=md.guid, unzipDirectory=sys.argv[1], modelIdentifier="AuvPlant",
              instanceName="p")
try:
    s.instantiate()
    print("instantiated")
except Exception as exc:
    print("refused:", exc)
"""


@pytest.mark.fmu
def test_an_fmu_whose_python_code_fails_to_import_is_refused_cleanly(built_fmus, tmp_path):
    """pythonfmu's fmi2Instantiate fails (its script raises on import): the shim returns NULL
    with pythonfmu's reason logged, and the host lives on (the shim freed the resource path
    twice on this path, and glibc aborted the host: "double free or corruption")."""
    import subprocess
    import sys

    from fmpy import extract

    folder = Path(extract(str(built_fmus["AuvPlant"]), unzipdir=str(tmp_path / "fmu")))
    script = next(p for p in (folder / "resources").glob("*.py"))
    script.write_text(script.read_text() + "\nraise RuntimeError('broken on purpose')\n")
    proc = subprocess.run([sys.executable, "-c", BROKEN_CODE_HOST, str(folder)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "refused: Failed to instantiate model" in proc.stdout, proc.stdout
    assert "broken on purpose" in proc.stdout + proc.stderr  # pythonfmu's reason, logged


@pytest.mark.fmu
@pytest.mark.parametrize("case", list(CASES))
def test_validate_a_broken_fmu(case, bad_fmus, tempdir, capsys):
    fmu = bad_fmus[case]
    rc = main(["validate", str(fmu.parent)])
    assert rc == 2
    one_error_line(capsys, str(fmu), CASES[case][1])
    assert list(tempdir.iterdir()) == []


@pytest.mark.fmu
def test_validate_reports_the_good_fmus_beside_a_broken_one(bad_fmus, built_fmus, tmp_path,
                                                            capsys):
    folder = tmp_path / "mixed"
    folder.mkdir()
    (folder / "AuvPlant.fmu").write_bytes(built_fmus["AuvPlant"].read_bytes())
    (folder / "truncated.fmu").write_bytes(bad_fmus["truncated"].read_bytes())
    assert main(["validate", str(folder)]) == 2
    captured = capsys.readouterr()
    assert "AuvPlant.fmu: valid (0 problems)" in captured.out
    assert captured.err.count("\n") == 1 and "truncated.fmu: is not a zip" in captured.err


@pytest.mark.fmu
@pytest.mark.parametrize("case", list(CASES))
def test_export_with_a_broken_fmu(case, bad_fmus, built_fmus, tmp_path, tempdir, capsys):
    fmu = bad_fmus[case]
    sc = scenario_with(tmp_path, fmu)
    target = tmp_path / "export" / "case.ssp"
    rc = main(["export", str(sc), "--format", "ssp", "--scheme", "jacobi", "--fmu-dir",
               str(built_fmus["AuvPlant"].parent), "--no-build", "--out", str(target)])
    assert rc == 2
    one_error_line(capsys, str(fmu), CASES[case][1])
    assert list(tempdir.iterdir()) == []
    assert not (tmp_path / "export").exists()


# -- scenario files ---------------------------------------------------------------------------
def test_a_non_utf8_scenario_is_one_line_with_the_offset(tmp_path, capsys):
    raw = PAPER.read_bytes()
    at = raw.index(b'fmu = "AuvPlant"')
    path = tmp_path / "latin1.toml"
    path.write_bytes(raw[:at] + b"# caf\xe9\n" + raw[at:])
    line_no = raw.count(b"\n", 0, at) + 1
    rc = main(["run", str(path), "--no-build", "-q", "--out", str(tmp_path / "out")])
    assert rc == 2
    one_error_line(capsys, f"{path}:{line_no}: not UTF-8", f"offset {at + 5}", "0xe9")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["c%s%s%s%s", "my plant", "ctl.x", "1ctl", "ctl-1",
                                  'c"q', "c'q", "regler\u00e9"])
def test_instance_names_must_be_identifiers(name, tmp_path):
    text = PAPER.read_text()
    quoted = f"'{name}'" if '"' in name else f'"{name}"'
    text = text.replace("[instances.controller]", f"[instances.{quoted}]")
    text = text.replace("[instances.controller.parameters]", f"[instances.{quoted}.parameters]")
    path = tmp_path / "names.toml"
    path.write_text(text, encoding="utf-8")
    line = next(i for i, s in enumerate(text.splitlines(), 1)
                if s.strip() == f"[instances.{quoted}]")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:{line}: instance name {name!r} must be an identifier"), msg
    assert "printf" in msg and "\n" not in msg


def test_a_percent_instance_name_is_refused_by_the_cli(tmp_path, capsys):
    text = PAPER.read_text().replace("[instances.controller]", '[instances."c%s%s"]')
    path = tmp_path / "pct.toml"
    path.write_text(text)
    assert main(["run", str(path), "--no-build", "-q", "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, str(path), "instance name 'c%s%s' must be an identifier")


@pytest.mark.parametrize("name", ["../../elsewhere", "a/b", ".hidden", ""])
def test_the_scenario_name_must_be_a_plain_file_name(name, tmp_path):
    path = tmp_path / "n.toml"
    path.write_text(re.sub(r'(?m)^name = ".*"$', f'name = "{name}"', PAPER.read_text(),
                           count=1))
    with pytest.raises(ScenarioError, match="must be a plain file name"):
        load_scenario(path)


# -- output locations -------------------------------------------------------------------------
def _run_to(out: Path) -> int:
    # --no-build and a folder without FMUs: the output check comes before anything is loaded
    return main(["run", "paper", "--no-build", "--fmu-dir", str(out) + "-no-fmus", "-q",
                 "--no-figures", "--out", str(out)])


def test_out_is_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert _run_to(tmp_path / "f") == 2
    one_error_line(capsys, f"{tmp_path / 'f'}: is a file, not a folder")


def test_out_below_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert _run_to(tmp_path / "f" / "a" / "b") == 2
    one_error_line(capsys, str(tmp_path / "f" / "a" / "b"), f"{tmp_path / 'f'} is a file")


def test_out_that_cannot_be_created(tmp_path, capsys):
    out = Path("/sys/auv-cosim-test/out")  # sysfs: no one may create folders there
    if not Path("/sys").is_dir() or out.parent.exists():
        pytest.skip("no /sys, or /sys/auv-cosim-test exists")
    assert _run_to(out) == 2
    one_error_line(capsys, f"{out}: cannot create the folder:")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_out_in_a_read_only_folder(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert _run_to(ro / "out") == 2
        one_error_line(capsys, str(ro / "out"), "Permission denied")
        assert _run_to(ro) == 2
        one_error_line(capsys, f"{ro}: cannot write into the folder: Permission denied")
    finally:
        ro.chmod(0o755)


def test_build_out_below_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(["build", "--out", str(tmp_path / "f" / "fmus")]) == 2
    one_error_line(capsys, f"{tmp_path / 'f'} is a file")


@pytest.mark.fmu
@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_export_below_a_file(fmt, built_fmus, tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    rc = main(["export", "paper", "--format", fmt, "--scheme", "jacobi", "--fmu-dir",
               str(built_fmus["AuvPlant"].parent), "--no-build",
               "--out", str(tmp_path / "f" / "x")])
    assert rc == 2
    one_error_line(capsys, "cannot export to", f"{tmp_path / 'f'}")


# -- a full disk during the run ---------------------------------------------------------------
def full_disk_after(monkeypatch, name: str, ok_writes: int) -> None:
    """Files called ``name`` accept ``ok_writes`` writes; the next writes half, then ENOSPC.

    Calls for several names chain (each wraps the opener in place)."""
    real = output_mod._open_text

    def opener(path):
        fh = real(path)
        # a temporary file's name is unique to the process: <name>.<pid>-<hex>.tmp
        if re.sub(r"\.\d+-[0-9a-f]{6}\.tmp$", ".tmp", Path(path).name) != name:
            return fh
        write, count = fh.write, [0]

        def failing_write(text):
            count[0] += 1
            if count[0] > ok_writes:
                write(text[:len(text) // 2])
                fh.flush()
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return write(text)

        fh.write = failing_write
        return fh

    monkeypatch.setattr(output_mod, "_open_text", opener)


def _run_paper(built_fmus, out: Path, stop: float) -> int:
    return main(["run", "paper", "--fmu-dir", str(built_fmus["AuvPlant"].parent), "--no-build",
                 "--stop", str(stop), "-q", "--no-figures", "--out", str(out)])


def _assert_rows(out: Path, rows: int, t_last: float) -> None:
    lines = (out / "results.partial.csv").read_text().splitlines()
    assert len(lines) == rows + 1
    n = len(lines[0].split(","))
    assert all(len(s.split(",")) == n for s in lines)              # every row complete
    r = load_results(out)
    assert len(r["time"]) == rows and abs(r["time"][-1] - t_last) < 1e-9


@pytest.mark.fmu
def test_disk_full_during_the_run_keeps_the_flushed_rows(built_fmus, tmp_path, monkeypatch,
                                                         capsys):
    monkeypatch.setattr(recorder_mod, "FLUSH_ROWS", 20)
    full_disk_after(monkeypatch, "results.csv.part", ok_writes=2)  # header, rows 0-19
    out = tmp_path / "out"
    assert _run_paper(built_fmus, out, 6.0) == 1                   # 61 rows at 0.1 s
    one_error_line(capsys, f"cannot write {out / 'results.csv.part'}: No space left on device",
                   f"the 20 rows up to t = 1.9 s are kept in {out / 'results.partial.csv'}",
                   f"summary.json (status failed, with the verdict so far) is in {out}")
    assert sorted(p.name for p in out.iterdir()) == [LOCK, "results.partial.csv", "summary.json"]
    _assert_rows(out, 20, 1.9)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "No space left on device" in summary["error"]
    assert summary["failure"]["file"] == "results.csv.part"
    assert "20 rows up to t = 1.9 s" in summary["failure"]["kept"]
    # issue #31 row 14: a full disk is no judgement of the controller (was "not settled")
    assert summary["verdict"]["verdict"] == "infrastructure", summary["verdict"]
    assert summary["results_file"] == "results.partial.csv"


@pytest.mark.fmu
def test_disk_full_for_results_and_summary(built_fmus, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(recorder_mod, "FLUSH_ROWS", 20)
    full_disk_after(monkeypatch, "results.csv.part", ok_writes=2)
    full_disk_after(monkeypatch, "summary.json.tmp", ok_writes=0)
    out = tmp_path / "out"
    assert _run_paper(built_fmus, out, 6.0) == 1
    one_error_line(capsys, f"cannot write {out / 'results.csv.part'}: No space left on device",
                   "the 20 rows up to t = 1.9 s are kept", "summary.json was not written")
    assert sorted(p.name for p in out.iterdir()) == [LOCK, "results.partial.csv"]
    _assert_rows(out, 20, 1.9)


@pytest.mark.fmu
def test_disk_full_at_the_last_flush(built_fmus, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(recorder_mod, "FLUSH_ROWS", 20)
    full_disk_after(monkeypatch, "results.csv.part", ok_writes=2)
    out = tmp_path / "out"
    assert _run_paper(built_fmus, out, 3.0) == 1                   # 31 rows: the 2nd flush
    one_error_line(capsys, "No space left on device", "the 20 rows up to t = 1.9 s are kept")
    assert sorted(p.name for p in out.iterdir()) == [LOCK, "results.partial.csv", "summary.json"]
    _assert_rows(out, 20, 1.9)


@pytest.mark.fmu
def test_disk_full_writing_the_summary(built_fmus, tmp_path, monkeypatch, capsys):
    full_disk_after(monkeypatch, "summary.json.tmp", ok_writes=0)
    out = tmp_path / "out"
    assert _run_paper(built_fmus, out, 1.0) == 1
    one_error_line(capsys, f"cannot write {out / 'summary.json'}: No space left on device",
                   "on disk in", "results.csv")
    assert sorted(p.name for p in out.iterdir()) == [LOCK, "results.csv"]  # no .json.tmp


# -- memory and size --------------------------------------------------------------------------
class _FakeMaster:
    def __init__(self, n: int) -> None:
        self.values = [float(i) for i in range(n)]

    def row(self):
        return self.values

    def value(self, column):
        return 0.0


def test_csv_recorder_keeps_only_the_unflushed_rows(tmp_path):
    columns = [f"x.c{i}" for i in range(40)]
    rec = CsvRecorder(tmp_path, every=1, flush_rows=100, extremes=())
    rec.start(SimpleNamespace(scenario=SimpleNamespace(n_steps=4999)), columns)
    master = _FakeMaster(len(columns))
    for k in range(5000):
        rec.observe(k, k * 0.01, master)
        assert len(rec._buffer) < 100 * (len(columns) + 1)
    assert not hasattr(rec, "data")
    rec.finish("completed", None)
    assert rec.n_rows == rec.rows_written == 5000 and rec.size_warning is None
    assert len(load_results(tmp_path)["time"]) == 5000


def test_a_huge_run_is_warned_about_and_not_refused(tmp_path, caplog):
    rec = CsvRecorder(tmp_path, every=10)
    with caplog.at_level("WARNING", logger="auv_cosim.recorder"):
        rec.start(SimpleNamespace(scenario=SimpleNamespace(n_steps=10 ** 14)), ["x.a"] * 66)
    assert rec.size_warning and "results.csv will be about" in rec.size_warning
    assert "TB" in rec.size_warning and "more than 2 GB" in rec.size_warning
    assert rec.size_warning in caplog.text
    rec.finish("interrupted", None)
    assert (tmp_path / "results.partial.csv").exists()
