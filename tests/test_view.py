"""Issue #32 item 7: the 3-D replay (orchestrator/auv/view.py, orchestrator/study/replay.py).

The HTML is checked as text (self-contained, frames, slider) and in Debian's headless Chromium
(tests/browser.py): no console error, a WebGL scene, and an animation frame that moves the
vehicle to the recorded position of its time. A made-up run (a results folder written here)
keeps those fast; the FMU tests replay a real run and a study of two controllers.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from orchestrator.auv.view import (
    MAX_FRAMES,
    NEEDED,
    current_of,
    frame_times,
    replay_figure,
    replay_run,
    track_from_run,
)
from orchestrator.cli import main

ROOT = Path(__file__).resolve().parents[1]


def fake_run(folder: Path, n: int = 101, dt: float = 0.1, current=(0.3, -0.4, 0.0),
             extra: dict = None, summary: dict = None) -> Path:
    """A results folder of a made-up run: the vehicle on a helix about a moving target."""
    folder.mkdir(parents=True, exist_ok=True)
    t = np.arange(n) * dt
    cols = {"time": t,
            "plant.xi": 95 + 0.6 * t, "plant.eta": 95 + 3 * np.sin(0.5 * t),
            "plant.zeta": 95 + 0.2 * t, "plant.psi": 0.1 * t, "plant.theta": 0.05 + 0 * t,
            "target.xi_d": 100 + 0.5 * t, "target.eta_d": 100 + 0 * t,
            "target.zeta_d": 100 + 0.1 * t}
    d = np.sqrt(sum((cols[f"target.{k}_d"] - cols[f"plant.{k}"]) ** 2
                    for k in ("xi", "eta", "zeta")))
    cols.update({"target.delta_true": d, "target.alpha_true": 0.3 * np.exp(-t),
                 "target.beta_true": -0.2 * np.exp(-t), "controller.tau_u": 100 * np.exp(-t),
                 "controller.tau_q": np.sin(t), "controller.tau_r": np.cos(t)})
    cols.update(extra or {})
    names = list(cols)
    lines = [",".join(names)] + [",".join(repr(float(cols[c][i])) for c in names)
                                 for i in range(n)]
    (folder / "results.csv").write_text("\n".join(lines) + "\n")
    if summary is None:
        summary = {"status": "completed", "delta_0": 4.0, "verdict": {"verdict": "tracked"},
                   "roles": {"plant": "plant", "target": "target", "estimator": None,
                             "controller": "controller"},
                   "scenario": {"name": "fake", "instances": {"plant": {
                       "fmu": "AuvPlant", "parameters": {
                           "V_c_xi": current[0], "V_c_eta": current[1],
                           "V_c_zeta": current[2]}}}, "connections": []}}
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder


# -- the figure and the file, without a browser ---------------------------------------------
def test_frames_are_every_kth_row_and_the_last_at_most_300(tmp_path):
    short = track_from_run(fake_run(tmp_path / "a", n=51))
    assert frame_times([short]) == pytest.approx(list(short.columns["time"]))
    long = track_from_run(fake_run(tmp_path / "b", n=1001, dt=0.01))
    times = frame_times([long])
    k = math.ceil(1001 / MAX_FRAMES)  # 4: rows 0, 4, 8, ..., 1000 (the last)
    assert len(times) == 251 <= MAX_FRAMES
    assert times[0] == 0.0 and times[-1] == pytest.approx(10.0)
    assert times[:3] == pytest.approx([0.0, k * 0.01, 2 * k * 0.01])
    seven = frame_times([long], most=7)  # every 143rd row, and the last instead of row 858
    assert len(seven) == 7 and seven[-1] == pytest.approx(10.0)


def test_the_replay_is_one_self_contained_file_with_frames_and_a_slider(tmp_path):
    run = fake_run(tmp_path / "run")
    path = replay_run(run)
    assert path == run / "replay.html"
    html = path.read_text(encoding="utf-8")
    assert len(html) > 3_000_000  # plotly.js inside
    assert not re.search(r"<script[^>]+src=", html)  # no script loaded from anywhere
    assert not re.search(r"""<link[^>]+href=["']https?:""", html)
    assert '"frames"' in html or "frames" in html
    fig = replay_figure([track_from_run(run)], "t")
    assert len(fig.frames) == 101
    assert len(fig.layout.sliders[0].steps) == 101
    assert [b.label for b in fig.layout.updatemenus[0].buttons] == ["play", "pause"]
    assert fig.layout.scene.aspectmode == "data"
    z = fig.layout.scene.zaxis.range
    assert z[0] > z[1]  # depth drawn downwards
    names = [d.name for d in fig.data]
    assert "line of sight" in names and "target" in names
    assert any("current" in (n or "") for n in names)
    # the frame at row 50 puts the vehicle where the run was (plot x = eta, y = xi, z = zeta)
    vehicle = names.index("vehicle (nose: delta_0/2 along its x axis)")
    frame = fig.frames[50]
    moved = frame.data[frame.traces.index(vehicle)]
    t = 5.0
    assert moved.y[0] == pytest.approx(95 + 0.6 * t)
    assert moved.x[0] == pytest.approx(95 + 3 * math.sin(0.5 * t))
    assert moved.z[0] == pytest.approx(95 + 0.2 * t)


def test_the_current_comes_from_the_plant_parameters_or_its_recorded_inputs(tmp_path):
    tr = track_from_run(fake_run(tmp_path / "p", current=(0.3, -0.4, 0.1)))
    assert [float(c[0]) for c in tr.current] == [0.3, -0.4, 0.1]
    assert "parameters" in tr.current_from
    # AuvPlant with current_source = 1: the columns connected to V_c_*_in
    n = 101
    extra = {"current.V_c_xi": np.linspace(0, 1, n), "current.V_c_eta": np.zeros(n),
             "current.V_c_zeta": np.full(n, 0.05)}
    summary = {"delta_0": 3.0, "scenario": {"instances": {"plant": {
        "fmu": "AuvPlant", "parameters": {"current_source": 1}}}, "connections": [
        f"current.V_c_{k} -> plant.V_c_{k}_in" for k in ("xi", "eta", "zeta")]}}
    r = {**{c: np.zeros(n) for c in NEEDED}, **extra}
    vc, where = current_of(r, summary)
    assert "recorded" in where and float(vc[0][-1]) == 1.0 and float(vc[2][0]) == 0.05
    # not recorded, or no scenario: no arrow, and said so
    assert current_of({c: np.zeros(n) for c in NEEDED}, summary)[0] is None
    assert current_of({c: np.zeros(n) for c in NEEDED}, {})[0] is None
    # the plant's declared default when the scenario does not set it (the paper's 0.5 m/s)
    vc, _ = current_of(r, {"scenario": {"instances": {"plant": {"fmu": "AuvPlant"}}}})
    assert [float(c[0]) for c in vc] == [0.5, 0.0, 0.0]


def test_a_folder_without_results_is_one_line_and_status_2(tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no results.csv" in err and "Traceback" not in err
    bad = fake_run(tmp_path / "cols")
    (bad / "results.csv").write_text("time,plant.xi\n0.0,1.0\n")
    assert main(["view", str(bad)]) == 2
    assert "lack the columns" in capsys.readouterr().err
    study = tmp_path / "study"
    study.mkdir()
    (study / "study.json").write_text(json.dumps({"name": "s", "representatives": [
        {"scenario": "paper", "controller": "a", "case": "abc"}]}))
    assert main(["view", str(study)]) == 2
    assert "no results or trace of scenario 'paper'" in capsys.readouterr().err
    assert main(["view", str(study), "--scenario", "other"]) == 2
    assert "no scenario 'other'" in capsys.readouterr().err
    assert not (study / "replay.html").exists()


# -- in headless Chromium --------------------------------------------------------------------
def _browser():
    from browser import find_browser

    if find_browser() is None:
        pytest.skip("no headless Chromium on this machine (Debian: apt-get install "
                    "chromium-headless-shell); the HTML is checked without it above")


PROBE = """(async () => {
    const gd = document.getElementById('replay');
    const vehicle = gd.data.findIndex(d => (d.name || '').startsWith('vehicle'));
    const at = () => [gd._fullData[vehicle].x[0], gd._fullData[vehicle].y[0]];
    const before = at();
    await Plotly.animate(gd, ['%d'], {frame: {duration: 0, redraw: true}, mode: 'immediate',
                                      transition: {duration: 0}});
    const after = at();
    const canvases = Array.from(document.querySelectorAll('.gl-container canvas'));
    return JSON.stringify({before, after, frames: gd._transitionData._frames.length,
        scenes: Object.keys(gd._fullLayout).filter(k => /^scene\\d*$/.test(k)).length,
        webgl: canvases.some(c => !!c.getContext('webgl')), canvases: canvases.length,
        slider: gd._fullLayout.sliders[0].active,
        vehicles: gd.data.filter(d => (d.name || '').endsWith('vehicle path and errors'))
                         .length});
})()"""


def _open(html: Path, frame: int) -> dict:
    from browser import open_page

    page = open_page(html.resolve().as_uri(), PROBE % frame, timeout=120.0)
    assert page.errors == []
    return json.loads(page.value)


def test_the_replay_opens_in_headless_chromium_and_a_frame_moves_the_vehicle(tmp_path):
    _browser()
    run = fake_run(tmp_path / "run")
    got = _open(replay_run(run), 50)
    assert got["frames"] == 101 and got["scenes"] == 1
    assert got["webgl"] and got["canvases"] >= 1
    assert got["before"] == pytest.approx([95.0, 95.0])  # (eta, xi) at t = 0
    assert got["after"] == pytest.approx([95 + 3 * math.sin(2.5), 95 + 0.6 * 5.0])
    assert got["slider"] == 50  # the slider follows the animation


# -- real runs through the FMUs --------------------------------------------------------------
@pytest.mark.fmu
def test_view_of_a_run_through_the_command_line(built_fmus, tmp_path, capsys):
    fmu_dir = built_fmus["AuvPlant"].parent
    out = tmp_path / "run"
    rc = main(["run", "paper", "--stop", "8", "--fmu-dir", str(fmu_dir), "--no-build", "-q",
               "--no-figures", "--out", str(out)])
    assert rc in (0, 3)
    capsys.readouterr()
    assert main(["view", str(out), "--frames", "40"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out / 'replay.html'}"
    tr = track_from_run(out)
    assert [float(c[0]) for c in tr.current] == [0.5, 0.0, 0.0]  # the paper's current
    assert len(tr.columns["time"]) == 81  # 8 s recorded every 0.1 s
    assert len(frame_times([tr], 40)) == 28  # rows 0, 3, ..., 78 and 80 (every ceil(81/40))
    if _has_browser():
        got = _open(out / "replay.html", 27)
        assert got["frames"] == 28 and got["webgl"]
        assert got["after"] != got["before"]


def _has_browser() -> bool:
    from browser import find_browser

    return find_browser() is not None


@pytest.mark.fmu
def test_view_of_a_study_puts_its_controllers_side_by_side(built_fmus, tmp_path, capsys):
    fmu_dir = built_fmus["AuvPlant"].parent
    study = tmp_path / "two.toml"
    study.write_text(f"""name = "two"
scenarios = ["{ROOT / 'scenarios' / 'suite' / 'paper.toml'}"]
[set]
"simulation.stop" = 6.0
"verdict.settle_within" = 3.0
[controllers.paper]
fmu = "AntsmcController"
parameters = {{ mode = 0 }}
[controllers.robust]
fmu = "AntsmcController"
parameters = {{ mode = 1 }}
""")
    out = tmp_path / "study"
    assert main(["study", str(study), "--out", str(out), "--fmu-dir", str(fmu_dir),
                 "--no-build", "-q", "--workers", "2"]) in (0, 3)
    capsys.readouterr()
    # no --keep-results: the study's traces (no attitude, no current), nothing run again
    assert main(["view", str(out)]) == 0
    from orchestrator.study.replay import study_tracks

    name, tracks = study_tracks(out)
    assert name == "paper" and [t.label for t in tracks] == ["paper", "robust"]
    assert all(t.current is None for t in tracks)
    fig = replay_figure(tracks, "t")
    assert fig.layout.scene2.aspectmode == "data"
    assert sum(1 for d in fig.data if d.type == "scatter3d"
               and (d.name or "").endswith("vehicle path and errors")) == 2
    if _has_browser():
        got = _open(out / "replay.html", 30)
        assert got["scenes"] == 2 and got["vehicles"] == 2 and got["canvases"] >= 2
