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
