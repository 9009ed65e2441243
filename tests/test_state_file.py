"""``auv-cosim run --save-state T FILE`` and ``--from-state FILE`` (orchestrator/core/state.py).

A run split at T (0..stop saving at T, then from the state T..stop) must equal the unbroken
run bit for bit in every recorded column from T on (``np.array_equal``), and its summary's
metrics and verdict must be the unbroken run's. Bad state files: one line, exit status 2,
nothing written (docs/errors.md). Every command goes through ``orchestrator.cli.main``.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
from pathlib import Path
from typing import Any, Dict, Tuple

import numpy as np
import pytest

from orchestrator.auv.plots import load_results
from orchestrator.cli import main
from orchestrator.core.state import canonical

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
STOP = "10"


def scenario_file(tmp_path: Path, case: str) -> Path:
    """The paper's or the robust scenario, the paper's with the sensor at rate 2, or a
    vehicle scenario with the target estimator (``lag``)."""
    if case == "robust":
        return ROOT / "scenarios" / "robust.toml"
    if case == "lag":
        return ROOT / "scenarios" / "vehicles" / "lag-0.1.toml"
    if case != "rate2":
        return PAPER
    path = tmp_path / "rate2.toml"
    text = PAPER.read_text().replace('name = "paper"', 'name = "rate2"')
    path.write_text(text.replace('[instances.target]\nfmu = "TargetSensor"\n',
                                 '[instances.target]\nfmu = "TargetSensor"\nrate = 2\n'))
    return path


def run(args: list, fmus: Path) -> int:
    return main(["run", *args, "--fmu-dir", str(fmus), "--no-build", "-q", "--no-figures"])


def results(folder: Path) -> Tuple[list, np.ndarray]:
    data = load_results(folder)
    names = list(data)
    return names, np.column_stack([np.asarray(data[n], dtype=float) for n in names])


def summary(folder: Path) -> Dict[str, Any]:
    return json.loads((folder / "summary.json").read_text())


@pytest.fixture(scope="module")
def fmus(built_fmus) -> Path:
    return built_fmus["AuvPlant"].parent


# case, scheme, T: on a row (0.1 s) or between rows, inside a rate-2 macro step (k odd);
# lag: the estimator's diagnostics, saved inside the settle_dwell after its entry at 12.97 s
# (measured), with the percentiles' window not yet confirmed
SPLITS = [("paper", "gs", "5"), ("paper", "jacobi", "5.03"), ("robust", "gs", "4"),
          ("rate2", "gs", "5.01"), ("rate2", "jacobi", "3"), ("lag", "gs", "13.5")]
STOPS = {"lag": "16"}  # past the first settling and its dwell


@pytest.mark.parametrize("case, scheme, t_save", SPLITS)
def test_split_run_equals_the_unbroken_run(case, scheme, t_save, fmus, tmp_path, capsys):
    sc = scenario_file(tmp_path, case)
    state = tmp_path / "state.json"
    common = [str(sc), "--stop", STOPS.get(case, STOP), "--scheme", scheme]
    rc_full = run(common + ["--out", str(tmp_path / "full"), "--save-state", t_save,
                            str(state)], fmus)
    assert f"state at t = {float(t_save):.6g} s saved in {state}" in capsys.readouterr().out
    rc_resumed = run(common + ["--out", str(tmp_path / "resumed"), "--from-state", str(state)],
                     fmus)
    assert rc_full == rc_resumed
    names, full = results(tmp_path / "full")
    names_r, resumed = results(tmp_path / "resumed")
    assert names == names_r
    t = float(t_save)
    tail = full[full[:, 0] >= t - 1e-9]
    assert resumed.shape == tail.shape and resumed.shape[0] > 10
    assert np.array_equal(resumed, tail, equal_nan=True)
    assert np.ptp(tail[:, 1:], axis=0).max() > 0.0  # the signals move: the check can fail
    s_full, s_resumed = summary(tmp_path / "full"), summary(tmp_path / "resumed")
    assert s_resumed["metrics"] == s_full["metrics"]
    assert s_resumed["verdict"] == s_full["verdict"]
    assert s_resumed["resumed_from"]["time"] == t
    assert s_full["state_saved"] == {"file": str(state), "time": s_resumed["resumed_from"]
                                     ["time"]}
    assert s_resumed["steps"] + s_resumed["resumed_from"]["k"] == s_full["steps"]


def test_a_resumed_run_can_save_again_and_a_longer_stop(fmus, tmp_path):
    """From 3 s (saving at 6 s) to 8 s, then from 6 s to 10 s: the 0..10 s run from 6 s."""
    s3, s6 = tmp_path / "s3.json", tmp_path / "s6.json"
    run([str(PAPER), "--stop", "10", "--out", str(tmp_path / "full")], fmus)
    run([str(PAPER), "--stop", "4", "--out", str(tmp_path / "a"), "--save-state", "3",
         str(s3)], fmus)
    run([str(PAPER), "--stop", "8", "--out", str(tmp_path / "b"), "--from-state", str(s3),
         "--save-state", "6", str(s6)], fmus)
    run([str(PAPER), "--stop", "10", "--out", str(tmp_path / "c"), "--from-state", str(s6)],
        fmus)
    _, full = results(tmp_path / "full")
    _, c = results(tmp_path / "c")
    assert np.array_equal(c, full[full[:, 0] >= 6.0 - 1e-9], equal_nan=True)
    assert summary(tmp_path / "c")["metrics"] == summary(tmp_path / "full")["metrics"]


def test_state_file_contents(fmus, tmp_path, built_fmus):
    from fmpy import read_model_description

    state = tmp_path / "s.json"
    run([str(PAPER), "--stop", "2", "--out", str(tmp_path / "o"), "--save-state", "1",
         str(state)], fmus)
    data = json.loads(state.read_text())
    assert (data["format"], data["version"], data["time"], data["k"]) == (
        "auv-cosim system state", 1, 1.0, 100)
    body = {k: v for k, v in data.items() if k != "sha256"}
    assert data["sha256"] == hashlib.sha256(canonical(body)).hexdigest()
    assert data["scenario"]["name"] == "paper"
    assert "stop" not in data["scenario"]["identity"]["simulation"]
    assert data["scenario"]["sha256"] == hashlib.sha256(
        canonical(data["scenario"]["identity"])).hexdigest()
    for name, ident in (("plant", "AuvPlant"), ("target", "TargetSensor"),
                        ("controller", "AntsmcController")):
        entry = data["instances"][name]
        assert entry["fmu"] == ident
        assert entry["guid"] == read_model_description(str(built_fmus[ident])).guid
        assert base64.b64decode(entry["state"])[:8] == b"AUVFMUST"
        assert "tau_u" in entry["outputs"]["Real"] or name != "controller"
    assert set(data["observers"]) == {"CsvRecorder", "MetricsObserver"}


# -- bad state files and bad --save-state times: one line, exit status 2, nothing written ----
def _resave(data: Dict[str, Any]) -> str:
    body = {k: v for k, v in data.items() if k != "sha256"}
    data["sha256"] = hashlib.sha256(canonical(body)).hexdigest()
    return json.dumps(data)


def _altered_blob(data: Dict[str, Any]) -> str:
    blob = bytearray(base64.b64decode(data["instances"]["controller"]["state"]))
    blob[len(blob) // 2] ^= 0x04
    data["instances"]["controller"]["state"] = base64.b64encode(bytes(blob)).decode()
    return _resave(data)


def _swap_guid(data: Dict[str, Any]) -> str:
    data["instances"]["plant"]["guid"] = "00000000-0000-0000-0000-000000000000"
    return _resave(data)


def _other_fmu_blob(data: Dict[str, Any]) -> str:
    data["instances"]["controller"]["state"] = data["instances"]["plant"]["state"]
    return _resave(data)


BAD_FILES = {
    "missing": (None, ["cannot read the state file"]),
    "empty": (lambda d, text: "", ["is empty (0 bytes), not a state file"]),
    "not JSON": (lambda d, text: "no json", ["not JSON"]),
    "truncated": (lambda d, text: text[:len(text) // 2], ["not JSON", "truncated"]),
    "not UTF-8": (lambda d, text: b"\xff\xfe", ["not UTF-8 text"]),
    "not a state file": (lambda d, text: json.dumps({"a": 1}),
                         ["not an auv-cosim state file"]),
    "other version": (lambda d, text: json.dumps(dict(d, version=9)),
                      ["state file version 9"]),
    "altered": (lambda d, text: text.replace('"k": 150', '"k": 151'),
                ["the checksum does not match"]),
    "inconsistent time": (lambda d, text: _resave(dict(d, k=151)),
                          ["its time 1.5 s and step counter 151 disagree"]),
    "other FMU build": (lambda d, text: _swap_guid(d),
                        ["instance 'plant' was saved with FMU AuvPlant (GUID 00000000-",
                         "a state needs the same FMU build"]),
    "altered FMU state": (lambda d, text: _altered_blob(d),
                          ["instance 'controller': fmi2DeSerializeFMUstate refused the saved "
                           "state", "CRC-32"]),
    "FMU state of another type": (lambda d, text: _other_fmu_blob(d),
                                  ["instance 'controller': fmi2DeSerializeFMUstate refused",
                                   "it is a state of the FMU AuvPlant"]),
}


@pytest.fixture(scope="module")
def good_state(fmus, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("good_state")
    state = folder / "s.json"
    assert run([str(PAPER), "--stop", "2", "--out", str(folder / "o"), "--save-state", "1.5",
                str(state)], fmus) == 3  # completed, not settled by 2 s
    return state


def one_error_line(capsys: pytest.CaptureFixture, *fragments: str) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_state_files(case, good_state, fmus, tmp_path, capsys):
    change, fragments = BAD_FILES[case]
    path = tmp_path / "bad.json"
    if change is not None:
        text = good_state.read_text()
        out = change(json.loads(text), text)
        path.write_bytes(out if isinstance(out, bytes) else out.encode())
    capsys.readouterr()
    out_dir = tmp_path / "out"
    rc = run([str(PAPER), "--stop", "2", "--out", str(out_dir), "--from-state", str(path)],
             fmus)
    assert rc == 2
    one_error_line(capsys, str(path), *fragments)
    assert not out_dir.exists()  # nothing written


@pytest.mark.parametrize("args, fragments", [
    (["--step", "0.005"], ["other settings", "first difference: simulation.step"]),
    (["--scheme", "jacobi"], ["first difference: simulation.scheme"]),
    (["--stop", "1"], ["its time 1.5: outside the run (0.0 s to 1.0 s)"]),
])
def test_a_state_of_other_settings_is_refused(args, fragments, good_state, fmus, tmp_path,
                                              capsys):
    capsys.readouterr()
    rc = run([str(PAPER), "--stop", "2", *args, "--out", str(tmp_path / "o"), "--from-state",
              str(good_state)], fmus)
    assert rc == 2
    one_error_line(capsys, *fragments)
    assert not (tmp_path / "o").exists()


def test_a_state_of_another_scenario_is_refused(good_state, fmus, tmp_path, capsys):
    capsys.readouterr()
    rc = run([str(ROOT / "scenarios" / "robust.toml"), "--stop", "2", "--out",
              str(tmp_path / "o"), "--from-state", str(good_state)], fmus)
    assert rc == 2
    one_error_line(capsys, "was saved from scenario 'paper' with other settings than 'robust'")


@pytest.mark.parametrize("t_save, fragments", [
    ("5.005", ["--save-state 5.005: not a communication point of paper (t0 = 0.0 s, "
               "h = 0.01 s; the nearest are 5 s and 5.01 s)"]),
    ("11", ["--save-state 11.0: outside the run (0.0 s to 10.0 s)"]),
    ("-1", ["outside the run"]),
    ("abc", ["--save-state 'abc': T is not a number"]),
    ("nan", ["not a finite time"]),
])
def test_save_state_at_a_time_that_is_not_a_communication_point(t_save, fragments, fmus,
                                                                 tmp_path, capsys):
    capsys.readouterr()
    rc = run([str(PAPER), "--stop", "10", "--out", str(tmp_path / "o"), "--save-state", t_save,
              str(tmp_path / "s.json")], fmus)
    assert rc == 2
    one_error_line(capsys, *fragments)
    assert not (tmp_path / "o").exists() and not (tmp_path / "s.json").exists()


def test_save_state_into_a_missing_folder_or_a_folder(fmus, tmp_path, capsys):
    capsys.readouterr()
    for target, text in ((tmp_path / "no" / "s.json", f"the folder {tmp_path / 'no'} does not "
                          "exist"), (tmp_path, "is a folder, not a file")):
        rc = run([str(PAPER), "--stop", "2", "--out", str(tmp_path / "o"), "--save-state", "1",
                  str(target)], fmus)
        assert rc == 2
        one_error_line(capsys, f"--save-state {target}: {text}")
        assert not (tmp_path / "o").exists()


def test_save_state_before_the_resumed_point_is_refused(good_state, fmus, tmp_path, capsys):
    capsys.readouterr()
    rc = run([str(PAPER), "--stop", "2", "--out", str(tmp_path / "o"), "--from-state",
              str(good_state), "--save-state", "1", str(tmp_path / "s.json")], fmus)
    assert rc == 2
    one_error_line(capsys, "--save-state 1.0: before the time of --from-state (1.5 s)")


# -- issue #31, rows 4 and 10: the file checked completely, observers included, before any
# folder is made; exact types; NaN never a time. Each file is recomputed with a valid checksum
# (as anyone can: write_state), so only the schema can refuse it.
def _fmu_payload(data: Dict[str, Any], name: str, change: Any) -> Dict[str, Any]:
    """``data`` with instance ``name``'s FMU state changed by ``change(attributes pairs)`` and
    its header (length, CRC-32) recomputed."""
    from helpers import state_payload, with_payload

    blob = base64.b64decode(data["instances"][name]["state"])
    payload = json.loads(state_payload(blob))
    change({pair[0]: pair for pair in payload["attributes"]["d"]})
    text = json.dumps(payload, separators=(",", ":"), allow_nan=True).encode()
    data["instances"][name]["state"] = base64.b64encode(with_payload(blob, text)).decode()
    return data


def _set(pairs: Dict[str, list], key: str, value: Any) -> None:
    pairs[key][1] = value


def _observers(change: Any) -> Any:
    def edit(d: Dict[str, Any]) -> Dict[str, Any]:
        change(d["observers"])
        return d
    return edit


def _metrics_tree(change: Any) -> Any:
    """A change of the metrics' restored values, saved back as a tree."""
    from components import state as snap

    def edit(d: Dict[str, Any]) -> Dict[str, Any]:
        values = snap.restore(d["observers"]["MetricsObserver"], ("orchestrator.auv.kpis",))
        change(values)
        d["observers"]["MetricsObserver"] = snap.snapshot(values, ("orchestrator.auv.kpis",))
        return d
    return edit


def _nan_row(obs: Dict[str, Any]) -> None:
    obs["CsvRecorder"]["row"] = [math.nan] * len(obs["CsvRecorder"]["row"])


def _shorter(*keys: str) -> Any:
    def change(obs: Dict[str, Any]) -> None:
        for key in keys:
            obs["CsvRecorder"][key] = obs["CsvRecorder"][key][:-1]
    return change


def _drop_iae(values: Dict[str, Any]) -> None:
    values["kpis"].errors.iae.pop()


def _nan_time(values: Dict[str, Any]) -> None:
    values["kpis"].errors.t_last = math.nan


# case: (change of the parsed good state, fragments of the one error line)
CRAFTED = {
    # row 4: the observers section
    "observers 'x'": (lambda d: dict(d, observers="x"),
                      ["key 'observers': expected a table of the observers' states by name, "
                       "found 'x' (a str)"]),
    "observers {}": (lambda d: dict(d, observers={}),
                     ["key 'observers': no saved state of observer 'CsvRecorder'"]),
    "observers missing": (lambda d: {k: v for k, v in d.items() if k != "observers"},
                          ["incomplete state file (no key 'observers')"]),
    "MetricsObserver deleted": (_observers(lambda o: o.pop("MetricsObserver")),
                                ["no saved state of observer 'MetricsObserver'",
                                 "could not go on as the unbroken one"]),
    # the bad-input campaign (benchmarks/bad_inputs.py): a key of the metrics' tree made an
    # integer (sorted() of str and int raised a TypeError traceback)
    "metrics tree with an integer key": (
        _metrics_tree(lambda v: v.__setitem__(-1, v.pop("t_last"))),
        ["key 'observers.MetricsObserver': expected the entries", "-1"]),
    "an observer the run does not have": (
        _observers(lambda o: o.update(Benchmark={"a": 1})),
        ["the state of observer 'Benchmark', which this run does not have"]),
    "recorder lists of different lengths": (
        _observers(_shorter("lo")),
        ["key 'observers.CsvRecorder': lo, hi and nan have 5, 6 and 6 items"]),
    "recorder extremes one signal short": (  # consistent: found with the run's columns
        _observers(_shorter("lo", "hi", "nan")),
        ["key 'observers.CsvRecorder': lo has 5 items, expected 6"]),
    "recorder row one value short": (
        _observers(_shorter("row")),
        ["key 'observers.CsvRecorder': row: expected 80 values", "found 79"]),
    "recorder row all NaN": (_observers(_nan_row),
                             ["key 'observers.CsvRecorder': row[0]: expected a number",
                              "not NaN, found nan (a float)"]),
    "recorder row not the saved outputs": (
        _observers(lambda o: o["CsvRecorder"]["row"].__setitem__(3, 1.25)),
        ["key 'observers.CsvRecorder': its row at t = 1.5 s has ", " = 1.25, the saved "
         "outputs "]),
    "recorder row_k a string": (
        _observers(lambda o: o["CsvRecorder"].__setitem__("row_k", "150")),
        ["row_k: expected an integer, found '150' (a str)"]),
    "metrics IAE list one short": (_metrics_tree(_drop_iae),
                                   ["key 'observers.MetricsObserver': ",
                                    "errors.iae has 2 items, where this run's metrics holds 3"]),
    "metrics time NaN": (_metrics_tree(_nan_time),
                         ["key 'observers.MetricsObserver': kpis.errors.t_last: expected a "
                          "finite time (a float) or None, found nan"]),
    "metrics band changed": (
        _metrics_tree(lambda v: setattr(v["kpis"].errors, "band", (0.5, 0.01, 0.01))),
        ["errors.band is not what this run's metrics makes of the state's parameters"]),
    "controller._model null": (
        lambda d: _fmu_payload(d, "controller", lambda p: _set(p, "_model", None)),
        ["instance 'controller': fmi2SetFMUstate refused the saved state",
         "state['_model'] is None, where this FMU holds"]),
    # row 10: exact types and ranges
    "version true": (lambda d: dict(d, version=True),
                     ["key 'version': expected the integer 1, found True (a bool)"]),
    "k a string": (lambda d: dict(d, k="150"),
                   ["key 'k': expected the step counter (an integer), found '150' (a str)"]),
    "k a float": (lambda d: dict(d, k=150.5),
                  ["key 'k': expected the step counter (an integer), found 150.5 (a float)"]),
    "k true": (lambda d: dict(d, k=True), ["key 'k': expected the step counter (an integer), "
                                           "found True (a bool)"]),
    "time a string": (lambda d: dict(d, time="1.5"),
                      ["key 'time': expected a time in seconds (a float), found '1.5'"]),
    "k beyond the run": (lambda d: dict(d, k=2 ** 70, time=2.0 ** 70 * 0.01),
                         ["outside the run (0.0 s to 2.0 s)"]),
    "FMU steps 2^70": (
        lambda d: _fmu_payload(d, "target", lambda p: _set(p, "steps", 2 ** 70)),
        ["instance 'target': fmi2SetFMUstate refused the saved state",
         "state['steps'] = 1180591620717411303424: a step counter is from 0 to 2^53"]),
    "an unknown key": (lambda d: dict(d, note="hi"), ["unknown key 'note'"]),
    "a Real output as text": (
        lambda d: (d["instances"]["plant"]["outputs"]["Real"].update(xi="1.0"), d)[1],
        ["key 'instances.plant.outputs.Real.xi': expected a finite float", "found '1.0'"]),
    "a Real output NaN": (
        lambda d: (d["instances"]["plant"]["outputs"]["Real"].update(xi=math.nan), d)[1],
        ["key 'instances.plant.outputs.Real.xi': expected a finite float", "found nan"]),
    "scenario checksum": (
        lambda d: (d["scenario"].update(sha256="0" * 64), d)[1],
        ["key 'scenario.sha256': not the SHA-256 of the scenario's identity"]),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_a_crafted_state_file_is_refused_before_any_folder(case, good_state, fmus, tmp_path,
                                                           capsys):
    """A crafted file with a valid checksum: one line naming the file, the key, what was
    expected and found; exit status 2; no --out folder (not even results.csv.part)."""
    change, fragments = CRAFTED[case]
    path = tmp_path / "crafted.json"
    path.write_text(_resave(change(json.loads(good_state.read_text()))))  # checksum anew
    capsys.readouterr()
    out_dir = tmp_path / "out"
    rc = run([str(PAPER), "--stop", "2", "--out", str(out_dir), "--from-state", str(path)],
             fmus)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: "), err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert not out_dir.exists()


def test_the_good_state_passes_the_schema_and_resumes(good_state, fmus, tmp_path):
    """The file the crafted ones come from resumes (the tail of the unbroken run: the split
    tests above compare it bit for bit)."""
    from orchestrator.core.scenario import load_scenario
    from orchestrator.core.state import read_state
    from orchestrator.run import state_observers

    scenario = load_scenario(PAPER, {"stop": 2.0})
    assert read_state(good_state, scenario, observers=state_observers()).k == 150
    assert run([str(PAPER), "--stop", "2", "--out", str(tmp_path / "o"), "--from-state",
                str(good_state)], fmus) == 3
    assert (tmp_path / "o" / "results.csv").exists()
