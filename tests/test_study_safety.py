"""No study loses or mixes data; every input bounded and checked first (issue #18 S4, S5, S7, S8).

* S4: a study holds its folder's lock for its whole run (a second writer is refused at once,
  naming the holder); a folder holding another study's rows is refused instead of losing them.
* S5: an infrastructure failure of a case (a full disk, a worker killed from outside, a lost
  Dask task) is a row of status ``infrastructure``, never a controller verdict; it is not a
  result, the study exits 1 with one line naming the file, the next run runs it again, and no
  temporary file stays. The full disk is simulated where files are opened
  (``orchestrator.core.output._open_text``, ``Figure.savefig``, kpis.csv's own openers).
* S7: a study is counted from its axes before it is expanded and refused above a limit
  (``--max-cases``), with nothing created.
* S8: a scheduler that accepts and never answers, or an address that is no URL: one line
  within the timeout, status 2, no traceback, no stall at exit.

Unmarked tests need no FMU (a few seconds together); ``fmu`` ones run cases of 1 s.
"""

from __future__ import annotations

import csv
import errno
import json
import os
import re
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.core.lock import OutputLockedError, output_lock
from orchestrator.study import LocalBackend, load_study, prepare
from orchestrator.study.cases import StudySizeError, count_cases, expand
from orchestrator.study.columns import KpiFile, read_rows
from orchestrator.study.run import StudyFolderError, payload, run_study, study_lock
from orchestrator.study.worker import died_result, run_case

ROOT = Path(__file__).resolve().parent.parent
SUITE = ROOT / "scenarios" / "suite"
STUDIES = ROOT / "scenarios" / "studies"
TEMPORARY = (".tmp", ".tmp.png", ".part")


def study_file(tmp_path: Path, body: str, scenarios=("paper",), name: str = "t") -> Path:
    files = ", ".join(f'"{SUITE / s}.toml"' for s in scenarios)
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\nscenarios = [{files}]\n' + textwrap.dedent(body))
    return path


def temporary_files(folder: Path) -> list:
    return [p for p in folder.rglob("*") if p.name.endswith(TEMPORARY)]


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


# -- S4: one study per folder ------------------------------------------------------------------
def test_s4_a_study_into_a_locked_folder_is_refused(tmp_path, capsys):
    path = study_file(tmp_path, '[set]\n"simulation.stop" = 1.0\n')
    out = tmp_path / "out"
    out.mkdir()
    (out / "kpis.csv").write_text("case,status\nabc,completed\n")
    with output_lock(out, what="auv-cosim study other"):
        rc = main(["study", str(path), "--out", str(out), "--fmu-dir", str(tmp_path / "none"),
                   "--no-build", "-q"])
    err = one_line(capsys.readouterr().err)
    assert rc == 2
    assert err.startswith(f"error: {out}: another writer is using this output folder: "
                          f"process {os.getpid()} (auv-cosim study other"), err
    assert (out / "kpis.csv").read_text() == "case,status\nabc,completed\n"
    assert not (out / "study.json").exists()


def test_s4_run_study_takes_the_lock_and_only_once(tmp_path):
    study = load_study(study_file(tmp_path, ""))
    out = tmp_path / "out"
    out.mkdir()
    with output_lock(out, what="auv-cosim run x"):  # the Python API is covered too
        with pytest.raises(OutputLockedError, match="auv-cosim run x"):
            run_study(study, [], out, tmp_path, LocalBackend(1), progress=False, report=False)
    assert not (out / "kpis.csv").exists()
    with study_lock(out, study.name):  # as auv-cosim study does: not taken twice (flock)
        run = run_study(study, [], out, tmp_path, LocalBackend(1), progress=False,
                        report=False)
    assert run.total == 0 and (out / "kpis.csv").exists()


def _other_study_folder(out: Path, name: str = "other") -> str:
    out.mkdir(parents=True)
    (out / "study.json").write_text(json.dumps({"name": name, "file": f"/x/{name}.toml"}))
    with open(out / "kpis.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["case", "scenario", "controller", "status", "verdict"])
        w.writerow(["0123456789ab", "paper", "pid", "completed", "tracked"])
    return (out / "kpis.csv").read_text()


def test_s4_another_studys_rows_are_not_dropped(tmp_path, capsys):
    path = study_file(tmp_path, '[set]\n"simulation.stop" = 1.0\n')
    out = tmp_path / "out"
    before = _other_study_folder(out)
    rc = main(["study", str(path), "--out", str(out), "--fmu-dir", str(tmp_path / "none"),
               "--no-build", "-q"])
    err = one_line(capsys.readouterr().err)
    assert rc == 2
    assert "of the study 'other' (/x/other.toml)" in err and "another --out" in err, err
    assert (out / "kpis.csv").read_text() == before
    with pytest.raises(StudyFolderError, match="'other'"):  # the Python API too
        run_study(load_study(path), [], out, tmp_path, LocalBackend(1), progress=False)
    assert (out / "kpis.csv").read_text() == before
    assert json.loads((out / "study.json").read_text())["name"] == "other"
    # the same study (its name) resumes there: its rows are those of cases no longer in it,
    # dropped as documented
    same = load_study(study_file(tmp_path, "", name="other"))
    run = run_study(same, [], out, tmp_path, LocalBackend(1), progress=False, report=False)
    assert run.total == 0 and read_rows(out / "kpis.csv") == []


# -- S7: the size of a study, before it is expanded -------------------------------------------
TEN = ", ".join(str(float(v)) for v in range(10))
HUGE = "".join(f'"instances.plant.parameters.p{i}" = [{TEN}]\n' for i in range(7))


def test_s7_a_study_of_ten_million_cases_is_refused_before_expansion(tmp_path, capsys):
    path = study_file(tmp_path, "[grid]\n" + HUGE)
    out = tmp_path / "out"
    rc = main(["study", str(path), "--out", str(out), "--no-build", "-q"])
    err = one_line(capsys.readouterr().err)
    assert rc == 2
    assert err.startswith(f"error: {path}: the study has 10000000 cases (1 scenario x 10 "
                          "values of instances.plant.parameters.p0 x "), err
    assert "more than the limit of 10000" in err and "--max-cases 10000000" in err
    assert not out.exists()
    mc = study_file(tmp_path, '[monte_carlo]\nn = 10000000\nseed = 1\n[monte_carlo.factors]\n'
                              '"instances.plant.parameters.m" = { distribution = "uniform", '
                              'low = 80.0, high = 90.0 }\n', name="mc")
    with pytest.raises(StudySizeError, match="10000000 cases"):  # the Python API too
        expand(load_study(mc))


NOISE = ", ".join(f'"instances.target.parameters.{k}"' for k in (
    "sigma_delta", "sigma_alpha", "sigma_beta", "sigma_chi", "p_dropout"))


def test_s7_the_count_is_the_number_of_cases(tmp_path):
    # the benchmark: 4 controllers x (19 deterministic scenarios + 2 x 10 seeded) = 156
    for path, n in ((STUDIES / "benchmark.toml", 156), (STUDIES / "smoke.toml", 8)):
        study = load_study(path)
        count = count_cases(study)
        assert count.exact and count.n == n == len(expand(study)), path
    gated = load_study(study_file(tmp_path, f"""
        [grid]
        "instances.target.parameters.sigma_delta" = [0.0, 0.1]
        "simulation.step" = [0.01, 0.02]
        [seeds]
        values = [1, 2, 3]
        if_nonzero = [{NOISE}]
        """, scenarios=("paper", "sensor-noise")))
    # paper: sigma_delta 0 -> once, 0.1 -> 3 seeds; sensor-noise: noisy anyway -> 3 seeds
    assert count_cases(gated).n == len(expand(gated)) == 2 * (1 + 3) + 2 * (3 + 3)


# -- S5: infrastructure failures ---------------------------------------------------------------
class FullFile:
    """A file on a full disk: created (0 bytes), every write fails with ENOSPC."""

    def __init__(self, path: Path, mode: str = "w") -> None:
        self._fh = open(path, mode, newline="", encoding="utf-8")

    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def fill_the_disk_for_results(monkeypatch_setattr=None) -> None:
    """results.csv.part is on a full disk; summary.json still fits (as in the issue)."""
    from orchestrator.core import output as recorder

    real = recorder._open_text

    def opener(path):
        return FullFile(path) if str(path).endswith(".part") else real(path)

    (monkeypatch_setattr or setattr)(recorder, "_open_text", opener)


FULL_SEED = 2


def full_disk_on_seed(case_payload):
    """A worker's case function: the disk is full for the case of seed FULL_SEED."""
    from orchestrator.core import output as recorder

    if case_payload["data"]["instances"]["target"]["parameters"].get("seed") == FULL_SEED:
        real = recorder._open_text
        fill_the_disk_for_results()
        try:
            return run_case(case_payload)
        finally:
            recorder._open_text = real
    return run_case(case_payload)


class FullDiskBackend(LocalBackend):
    def __init__(self, workers=None):
        super().__init__(workers, case_function=full_disk_on_seed)


@pytest.fixture(scope="module")
def fmu_dir(built_fmus) -> Path:
    return built_fmus["AuvPlant"].parent


@pytest.mark.fmu
def test_s5_a_full_disk_in_a_case_is_not_a_verdict(tmp_path, fmu_dir, monkeypatch):
    study = load_study(study_file(tmp_path, '[set]\n"simulation.stop" = 1.0\n'))
    (case,) = prepare(study, fmu_dir)
    fill_the_disk_for_results(monkeypatch.setattr)
    result = run_case(payload(case, tmp_path / "out", fmu_dir, keep=True))
    assert result["status"] == "infrastructure" and result["verdict"] is None, result
    assert result["metrics"] == {}
    folder = tmp_path / "out" / "cases" / case.id
    assert result["error"].startswith(f"cannot write {folder / 'results.csv.part'}: No space "
                                      "left on device"), result["error"]
    assert not temporary_files(tmp_path)


@pytest.mark.fmu
def test_s5_infrastructure_rows_fail_the_study_and_run_again(tmp_path, fmu_dir, monkeypatch,
                                                            capsys):
    from matplotlib.figure import Figure

    from orchestrator.study import execute

    path = study_file(tmp_path, """
        [set]
        "simulation.stop" = 1.0
        [seeds]
        values = [1, 2]
        """, scenarios=("sensor-noise",))
    out = tmp_path / "out"
    argv = ["study", str(path), "--out", str(out), "--fmu-dir", str(fmu_dir), "--no-build",
            "-q", "--workers", "1", "--keep-results"]
    with monkeypatch.context() as m:
        m.setattr(execute, "LocalBackend", FullDiskBackend)
        rc = main(argv)
    captured = capsys.readouterr()
    err = one_line(captured.err)
    assert rc == 1, captured
    assert err.startswith("error: 1 of 2 cases failed for infrastructure reasons, not results "
                          "(first: case "), err
    assert "results.csv.part: No space left on device" in err and "rerun the same" in err
    rows = {r["seed"]: r for r in read_rows(out / "kpis.csv")}
    full = rows[str(FULL_SEED)]
    assert full["status"] == "infrastructure" and full["verdict"] == "", full
    assert "No space left on device" in full["reason"] and full["settling_time"] == ""
    assert rows["1"]["status"] == "completed" and rows["1"]["verdict"] != ""
    report = (out / "report.md").read_text()
    assert "1 case(s) failed for infrastructure reasons" in report
    assert re.search(r"^\| \*\*all\*\* \| [01]/1 \(", report, re.M), report  # 1 result
    assert not temporary_files(out)
    # the rerun runs the infrastructure case again, and only it
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 0, captured
    assert "2 cases, 1 run, 1 already in" in captured.out
    assert {r["status"] for r in read_rows(out / "kpis.csv")} == {"completed"}
    assert "failed for infrastructure reasons" not in (out / "report.md").read_text()
    # a full disk under the report: one line naming the figure, no .tmp.png left
    real_savefig = Figure.savefig

    def savefig(self, fname, *args, **kwargs):  # a path or the file object save_png opens
        fname.write(b"") if hasattr(fname, "write") else Path(fname).write_bytes(b"")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    before = (out / "kpis.csv").read_text()
    monkeypatch.setattr(Figure, "savefig", savefig)
    rc = main(argv)
    monkeypatch.setattr(Figure, "savefig", real_savefig)
    err = one_line(capsys.readouterr().err)
    assert rc == 1
    assert err.startswith(f"error: the study stopped: cannot write {out / 'figures'}/"), err
    assert ".png: No space left on device; every finished row is in" in err
    assert (out / "kpis.csv").read_text() == before
    assert not temporary_files(out)


def test_s5_a_full_disk_under_kpis_csv_names_it(tmp_path, monkeypatch):
    from orchestrator.study import columns

    path = tmp_path / "kpis.csv"
    real_write = columns._open_write
    kpis = KpiFile(path, ["case", "status"])
    kpis.start({})
    kpis.add({"case": "a", "status": "completed"})
    monkeypatch.setattr(columns, "_open_write", FullFile)
    with pytest.raises(OSError) as info:
        kpis.finish()
    assert str(info.value).startswith(f"cannot write {path}: No space left on device")
    assert not temporary_files(tmp_path)
    assert read_rows(path) == [{"case": "a", "status": "completed"}]
    kpis = KpiFile(path, ["case", "status"])
    monkeypatch.setattr(columns, "_open_write", real_write)
    monkeypatch.setattr(columns, "_open_append", lambda p: FullFile(p, "a"))
    kpis.start(kpis.earlier({"a": {}}))
    with pytest.raises(OSError) as info:
        kpis.add({"case": "b", "status": "completed"})
    assert str(info.value).startswith(f"cannot write {path}: No space left on device; the "
                                      "rows of the 1 case(s) finished before are in it")


def test_s5_a_worker_killed_from_outside_is_infrastructure():
    assert died_result("a", -9)["status"] == "infrastructure"  # SIGKILL: the OOM killer
    assert "killed by SIGKILL from outside" in died_result("a", -9)["error"]
    assert died_result("a", -11)["status"] == "failed"  # its own segfault
    assert died_result("a", 1)["status"] == "failed"


def test_s5_a_lost_dask_task_is_infrastructure():
    from distributed.client import FutureCancelledError

    from orchestrator.study import DaskBackend

    class Future:
        def done(self):
            return True

        def result(self):
            raise FutureCancelledError("k", reason="scheduler-connection-lost")

    class Client:
        def submit(self, *args, **kwargs):
            return Future()

        def cancel(self, futures):
            if futures:
                raise OSError("the scheduler is gone")

    backend = DaskBackend("tcp://127.0.0.1:1")
    backend.client = Client()
    results = []
    backend.run([{"id": "a", "fmus": {}}], results.append, lambda: False)
    (result,) = results
    assert result["status"] == "infrastructure" and result["verdict"] is None, result
    assert "FutureCancelledError" in result["error"]


# -- S7, with cases that run ------------------------------------------------------------------
@pytest.mark.fmu
def test_s7_max_cases_above_the_count_lets_a_study_run(tmp_path, fmu_dir, capsys):
    path = study_file(tmp_path, '[set]\n"simulation.stop" = 1.0\n[grid]\n'
                                '"simulation.step" = [0.01, 0.02]\n')
    out = tmp_path / "out"
    argv = ["study", str(path), "--out", str(out), "--fmu-dir", str(fmu_dir), "--no-build",
            "-q", "--workers", "1"]
    rc = main(argv + ["--max-cases", "1"])
    err = one_line(capsys.readouterr().err)
    assert rc == 2 and "the study has 2 cases" in err and "limit of 1;" in err, err
    assert not out.exists()
    rc = main(argv + ["--max-cases", "2"])
    captured = capsys.readouterr()
    assert rc == 0, captured
    assert "study t: 2 cases (1 scenario x 2 values of simulation.step)" in captured.out
    assert len(read_rows(out / "kpis.csv")) == 2


# -- S8: a scheduler that does not answer -----------------------------------------------------
def _study_cli(tmp_path: Path, *extra: str, timeout: float = 60.0):
    cmd = [sys.executable, "-m", "orchestrator.cli", "study", str(STUDIES / "smoke.toml"),
           "--out", str(tmp_path / "out"), "--no-build", "-q", *extra]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    return proc, time.monotonic() - t0


def test_s8_a_scheduler_that_never_answers_is_one_line_within_the_timeout(tmp_path):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    port = server.getsockname()[1]
    accepted = []

    def accept():
        while True:
            try:
                accepted.append(server.accept()[0])  # and never answers
            except OSError:
                return

    threading.Thread(target=accept, daemon=True).start()
    try:
        proc, elapsed = _study_cli(tmp_path, "--scheduler", f"tcp://127.0.0.1:{port}",
                                   "--scheduler-timeout", "1")
    finally:
        server.close()
        for conn in accepted:
            conn.close()
    assert proc.returncode == 2, proc.stderr
    assert one_line(proc.stderr) == (f"error: cannot reach the Dask scheduler at "
                                     f"tcp://127.0.0.1:{port}: it did not answer within 1 s "
                                     "(--scheduler-timeout)")
    assert accepted  # it did connect: the silence was the scheduler's
    assert elapsed < 1 + 15, elapsed  # the timeout, the interpreter's start, no stall at exit
    assert not (tmp_path / "out").exists()


def test_s8_an_address_that_is_no_url_is_one_line_without_a_traceback(tmp_path):
    proc, elapsed = _study_cli(tmp_path, "--scheduler", "notaurl")
    assert proc.returncode == 2, proc.stderr
    assert one_line(proc.stderr) == ("error: cannot reach the Dask scheduler at notaurl: "
                                     "missing port number in address 'notaurl'")
    assert "Traceback" not in proc.stderr
    assert elapsed < 15, elapsed  # no 20 s stall in Client.__del__ at exit


# -- issue #31 row 1: the Dask workers' FMU cache, private and verified on use ----------------
def _fake_fmu(text: str = "the study's FMU") -> tuple:
    import hashlib

    blob = text.encode() * 100
    sha = hashlib.sha256(blob).hexdigest()
    return {"plant": {"name": "AuvPlant.fmu", "sha": sha}}, {sha: blob}


def _sha_of(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_31_a_cached_fmu_with_other_bytes_or_a_link_is_replaced_never_loaded(tempdir, caplog):
    """What the Dask task loads (``_materialize``, as ``run_case_in_subprocess`` calls it):
    a file at the cache's path with other bytes, or a symbolic link to another user's file,
    is replaced by the study's bytes; the link's target is not touched."""
    from orchestrator.study.worker import _materialize

    fmus, blobs = _fake_fmu()
    (sha,) = blobs
    path = _materialize(fmus, blobs)["plant"]
    assert path.read_bytes() == blobs[sha] and sha in path.parts
    path.write_bytes(b"another user's binary")  # other bytes, the right name
    again = _materialize(fmus, blobs)["plant"]
    assert again == path and _sha_of(again) == sha
    assert "is not the FMU of SHA-256" in caplog.text
    evil = tempdir / "evil.fmu"
    evil.write_bytes(b"evil")
    path.unlink()
    path.symlink_to(evil)  # a link to a file of someone else's: never followed
    again = _materialize(fmus, blobs)["plant"]
    assert not again.is_symlink() and _sha_of(again) == sha
    assert evil.read_bytes() == b"evil"
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def test_31_a_cache_folder_that_is_not_private_is_refused(tempdir):
    """A cache folder of mode 0755, a symbolic link, another user's (when the test may chown)
    or a temporary folder writable by all without the sticky bit: one line naming the folder,
    nothing loaded from it."""
    from orchestrator.study.worker import FmuCacheError, _materialize

    fmus, blobs = _fake_fmu()
    path = _materialize(fmus, blobs)["plant"]
    root = path.parent.parent
    assert (root.stat().st_mode & 0o777) == 0o700 and (path.parent.stat().st_mode & 0o777) == 0o700
    for folder in (root, path.parent):
        folder.chmod(0o755)
        with pytest.raises(FmuCacheError) as info:
            _materialize(fmus, blobs)
        assert one_line(str(info.value)) == (f"FMU cache {folder}: has mode 0755, not 0700 "
                                             "(other users could read or replace the FMUs in "
                                             "it); refused (remove it, or make it a folder of "
                                             "this user's with mode 0700)")
        folder.chmod(0o700)
    if os.geteuid() == 0:  # another user's folder (only root can make one for the test)
        os.chown(root, 4242, -1)
        with pytest.raises(FmuCacheError, match=f"{re.escape(str(root))}: is owned by user id "
                                                f"4242, not by this user \\(0\\)"):
            _materialize(fmus, blobs)
        os.chown(root, 0, -1)
    private = tempdir / "elsewhere"
    private.mkdir(mode=0o700)
    root.rename(tempdir / "moved")
    root.symlink_to(private)  # a link in the cache's place: refused, not followed
    with pytest.raises(FmuCacheError, match=f"{re.escape(str(root))}: is a symbolic link"):
        _materialize(fmus, blobs)
    assert list(private.iterdir()) == []
    root.unlink()
    shared = tempdir / "shared"
    shared.mkdir()
    shared.chmod(0o777)  # TMPDIR writable by all, no sticky bit: the cache could be swapped
    with pytest.raises(FmuCacheError, match="writable by other users and has no sticky bit"):
        _materialize(fmus, blobs, shared)
    wrong = {sha: b"not these bytes" for sha in blobs}  # the study's bytes are checked too
    with pytest.raises(FmuCacheError, match="do not have the SHA-256"):
        _materialize(fmus, wrong)


@pytest.mark.fmu
def test_31_the_dask_task_never_loads_a_planted_fmu(tmp_path, fmu_dir, tempdir):
    """The Dask task function itself: a symbolic link to another FMU planted at the cached
    plant's path; the case runs the study's plant (completed, the same KPIs as a clean run)."""
    from orchestrator.study.worker import run_case_in_subprocess

    study = load_study(study_file(tmp_path, '[set]\n"simulation.stop" = 1.0\n'))
    (case,) = prepare(study, fmu_dir)
    p = payload(case, tmp_path / "out", fmu_dir, keep=False)
    blobs = {info["sha"]: (fmu_dir / info["name"]).read_bytes() for info in p["fmus"].values()}
    clean = run_case_in_subprocess(p, blobs)
    assert clean["status"] == "completed", clean
    (cached,) = [f for f in tempdir.rglob("AuvPlant.fmu")]
    cached.unlink()
    cached.symlink_to(fmu_dir / "TargetSensor.fmu")  # another FMU's binary, the right name
    again = run_case_in_subprocess(p, blobs)
    assert again["status"] == "completed" and again["metrics"] == clean["metrics"], again
    assert not cached.is_symlink() and _sha_of(cached) == p["fmus"]["plant"]["sha"]


# -- issue #31 row 6: workers die with the study's main process -------------------------------
def _children(pid: int) -> dict:
    """The processes whose parent is ``pid``: pid -> command line (from /proc)."""
    kids = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            kids[int(entry.name)] = cmd
    return kids


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped by init, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _stepping(tmp: Path, pids) -> set:
    """The pids among ``pids`` whose case is stepping (its results.csv.part in TMPDIR)."""
    return {pid for pid in pids
            if any(tmp.glob(f"auv_cosim_case_{pid}_*/results.csv.part"))}


#: Bound on how long the orphans may live after the kill: the parent-death SIGTERM stops the
#: run at its next step (milliseconds) and the worker exits once its case is cleaned up, or
#: the watchdog ends it PARENT_POLL (0.5 s) + ORPHAN_GRACE (3 s) after the parent's death;
#: the resource tracker ends with the last worker (its pipe closed). 10 s: that, and room for
#: a loaded 2-core machine.
ORPHAN_BOUND = 10.0


def _kill_and_wait_for_orphans(parent: subprocess.Popen, kids: dict) -> list:
    parent.kill()
    parent.wait(timeout=30)
    deadline = time.monotonic() + ORPHAN_BOUND
    while time.monotonic() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    left = [f"{k}: {kids[k][:120]}" for k in kids if _alive(k)]
    for k in kids:  # the test's own clean-up (on today's main they run on for minutes)
        if _alive(k):
            try:
                os.kill(k, 9)
            except OSError:
                pass
    return left


def _wait_for(condition, what: str, proc: subprocess.Popen, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        assert proc.poll() is None, (what, proc.communicate())
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.fmu
def test_31_a_study_killed_by_sigkill_leaves_no_worker_nor_resource_tracker(tmp_path, fmu_dir):
    path = study_file(tmp_path, '[set]\n"simulation.stop" = 600.0\n[grid]\n'
                                '"simulation.step" = [0.01, 0.02]\n')
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "study", str(path),
                             "--out", str(tmp_path / "out"), "--fmu-dir", str(fmu_dir),
                             "--no-build", "-q", "--workers", "2"], cwd=ROOT,
                            env={**os.environ, "TMPDIR": str(tmp)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        # both workers stepping a case (the hard case: a run defers SIGTERM), the tracker up
        _wait_for(lambda: len(_stepping(tmp, _children(proc.pid))) == 2, "two cases stepping",
                  proc)
        kids = _wait_for(lambda: (lambda k: k if any("resource_tracker" in c for c in
                                                     k.values()) else None)(
            _children(proc.pid)), "the resource tracker", proc)
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    assert len(kids) == 3, kids  # 2 workers and the resource tracker
    left = _kill_and_wait_for_orphans(proc, kids)
    assert not left, f"alive {ORPHAN_BOUND:g} s after the main process's SIGKILL: {left}"


DASK_PARENT = """
import json, sys
from pathlib import Path
from orchestrator.study.worker import run_case_in_subprocess
payload = json.loads(Path(sys.argv[1]).read_text())
blobs = {i["sha"]: Path(sys.argv[2], i["name"]).read_bytes() for i in payload["fmus"].values()}
run_case_in_subprocess(payload, blobs)
"""


@pytest.mark.fmu
def test_31_the_dask_tasks_case_process_dies_with_the_dask_worker(tmp_path, fmu_dir):
    """The process a Dask task starts (``python -m orchestrator.study.worker``): its parent,
    standing in for the Dask worker process, killed by SIGKILL; the case process ends too."""
    # 300,000 steps of 2 ms: about a minute of stepping, beyond the bound (the paper's case
    # leaves the Euler angles' range after 628 s, so a longer stop would only fail sooner)
    study = load_study(study_file(tmp_path, '[set]\n"simulation.stop" = 600.0\n'
                                            '"simulation.step" = 0.002\n'))
    (case,) = prepare(study, fmu_dir)
    src = tmp_path / "payload.json"
    src.write_text(json.dumps(payload(case, tmp_path / "out", fmu_dir, keep=False)))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", DASK_PARENT, str(src), str(fmu_dir)],
                            cwd=ROOT, env={**os.environ, "TMPDIR": str(tmp)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        kids = _wait_for(lambda: (lambda k: k if _stepping(tmp, k) else None)(
            _children(proc.pid)), "the case stepping", proc)
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    assert len(kids) == 1 and "orchestrator.study.worker" in next(iter(kids.values())), kids
    left = _kill_and_wait_for_orphans(proc, kids)
    assert not left, f"alive {ORPHAN_BOUND:g} s after its parent's SIGKILL: {left}"


def test_31_the_ecos_programs_cache_must_be_private(tempdir):
    """The other cache in a shared temporary folder (ECOS's programs, which are run): a
    folder of mode 0755 or a symbolic link in its place is refused, not used."""
    pytest.importorskip("ecospy")
    from orchestrator.interop import ecos_run

    cache = tempdir / f"auv-cosim-ecospy-{os.getuid()}"
    try:
        first = ecos_run.ecos_binaries()
    except ecos_run.EcosError as exc:  # no ECOS programs for this platform
        pytest.skip(str(exc))
    if first != cache:
        pytest.skip("the installed ECOS programs are executable: no cache is used")
    cache.chmod(0o755)
    with pytest.raises(ecos_run.EcosError, match=f"{re.escape(str(cache))} is not a private "
                                                 "folder of this user's .* mode 0755"):
        ecos_run.ecos_binaries()
    cache.rename(tempdir / "moved")
    (tempdir / "moved").chmod(0o700)
    cache.symlink_to(tempdir / "moved")
    with pytest.raises(ecos_run.EcosError, match="is not a private folder"):
        ecos_run.ecos_binaries()
