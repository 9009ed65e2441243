"""The report as a dashboard and the run figures (issue #32 rows 8 and 9).

Unit tier, no FMU: the report is written from a kpis.csv made here, the run figures from a
results folder made here (the columns ``auv-cosim run`` writes). The figures are inspected as
matplotlib objects (``build_*`` return them unsaved; the report's are caught on their way to
``save_png``).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from orchestrator.study import figures as figs
from orchestrator.study.columns import KPIS, columns
from orchestrator.study.model import Study
from orchestrator.study.report import write_report
from orchestrator.study.score import BENCHMARK, case_score, mean_score

FACTORS = ["scenario", "controller", "seed"]


@pytest.fixture(autouse=True)
def _close_figures():
    """The figures a test inspects are closed after it (build_* leave them open)."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def _row(scenario: str, controller: str, iae: float = 1.0, verdict: str = "tracked",
         status: str = "completed", **kpis: str) -> dict:
    row = {h: "" for h in columns(FACTORS)}
    row.update(case=f"{scenario}-{controller}", scenario=scenario, controller=controller,
               seed="", duration="100.0", status=status, verdict=verdict,
               iae_delta=repr(iae), iae_alpha="0.1", iae_beta="0.1", energy_tau_u="1000.0",
               time_out_of_band="0.0", settling_time="10.0", at_limit_tau_u="0.01")
    row.update(kpis)
    return row


def _report(folder: Path, rows: list, monkeypatch: pytest.MonkeyPatch) -> dict:
    """Write the report of ``rows``; its figures by file name (caught before saving)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "kpis.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns(FACTORS), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    caught = {}
    real = figs.save_png

    def keep(fig, path, dpi=100):
        caught[Path(path).name] = fig
        return real(fig, path, dpi=dpi)

    monkeypatch.setattr(figs, "save_png", keep)
    s = Study("synthetic", Path("synthetic.toml"), "", [], "synthetic.toml:1")
    s.reference = "a"
    write_report(s, folder)
    return caught


# --- the report -------------------------------------------------------------------------------

def test_a_case_that_blew_up_is_capped_and_the_cap_is_stated(tmp_path, monkeypatch):
    # a singular run: IAE 1.8e9 m s in 100 s would score 3.6e8 uncapped (the case)
    blown = _row("line", "a", iae=1.8e9, verdict="singular", status="failed")
    assert case_score(blown) == 1000.0
    from orchestrator.study.score import SCORE_CAP_FACTOR

    assert BENCHMARK.cap == SCORE_CAP_FACTOR * BENCHMARK.penalty == 1000.0
    tracked = _row("line", "b")
    assert case_score(tracked) < 1.0                  # a tracked case is far below the cap
    assert mean_score([blown, tracked]) < 501.0       # not 1.8e8: the mean is not swamped
    caught = _report(tmp_path / "s", [blown, tracked], monkeypatch)
    md = (tmp_path / "s" / "report.md").read_text()
    assert "capped at 1000 (10 x the penalty)" in md
    assert "1 case(s) of this study reach it" in md
    # the score's figure: a dashed line at the cap, and every point at most the cap
    fig = caught["kpi_score.png"]
    assert any(ln.get_gid() == "cap" for ax in fig.axes for ln in ax.lines)
    points = [y for ax in fig.axes for ln in ax.lines if ln.get_marker() == "o"
              for y in ln.get_ydata()]
    assert max(points) == 1000.0


def test_kpi_panels_share_one_y_scale_with_plain_tick_labels(tmp_path, monkeypatch):
    # min_range 23.510 to 23.522 m in one scenario, 20 m in the other: one scale, no offset
    rows = [_row("calm", "a", min_range="23.510"), _row("calm", "b", min_range="23.522"),
            _row("rough", "a", min_range="20.0"), _row("rough", "b", min_range="21.0")]
    fig = _report(tmp_path / "s", rows, monkeypatch)["kpi_min_range.png"]
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
    assert len(panels) == 2
    assert panels[0].get_ylim() == panels[1].get_ylim()
    assert panels[0].get_ylim()[0] <= 20.0 and panels[0].get_ylim()[1] >= 23.522
    fig.canvas.draw()
    for ax in panels:
        assert ax.yaxis.get_offset_text().get_text() == ""   # no "+2.35e1" over the axis
        labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
        assert labels and all(float(x.replace("\u2212", "-")) >= 19 for x in labels), labels
        assert ax.get_yticklabels()[0].get_fontsize() >= 8


def test_units_are_written_in_si_notation(tmp_path, monkeypatch):
    caught = _report(tmp_path / "s", [_row("line", "a"), _row("line", "b")], monkeypatch)
    md = (tmp_path / "s" / "report.md").read_text()
    assert "`energy_tau_q` [N\u00b2 m\u00b2 s]" in md and "`iae_delta` [m s]" in md
    assert "**iae_delta [m s]**" in md
    assert "N2.m2.s" not in md and "[m.s]" not in md and "N2.s" not in md
    assert "[N\u00b2 s]" in caught["kpi_energy_tau_u.png"]._suptitle.get_text()
    from orchestrator.study.columns import si_unit

    assert si_unit("N2.m2.s") == "N\u00b2 m\u00b2 s"
    assert si_unit("N.m") == "N m" and si_unit("m.s2") == "m s\u00b2" and si_unit("1") == "1"
    assert {c.name: c.si for c in KPIS}["energy_tau_q"] == "N\u00b2 m\u00b2 s"


def test_a_kpi_that_does_not_apply_is_shown_apart_from_a_missing_value(tmp_path, monkeypatch):
    # paper: no actuator limit, so at_limit_tau_u is empty for both controllers (n/a); line:
    # a has a limit and a value, b failed (no value)
    rows = [_row("paper", "a", at_limit_tau_u=""), _row("paper", "b", at_limit_tau_u=""),
            _row("line", "a"), _row("line", "b", verdict="singular", status="failed")]
    fig = _report(tmp_path / "s", rows, monkeypatch)["kpi_at_limit_tau_u.png"]
    by_title = {ax.get_title(): ax for ax in fig.axes if ax.get_title()}
    na = [t for t in by_title["paper"].texts if t.get_gid() == "not-applicable"]
    assert [t.get_text() for t in na] == ["n/a", "n/a"]
    assert not [ln for ln in by_title["paper"].lines if ln.get_gid() == "no-value"]
    # the failed case is a red x, not an n/a
    assert len([ln for ln in by_title["line"].lines if ln.get_gid() == "no-value"]) == 1
    assert not [t for t in by_title["line"].texts if t.get_gid() == "not-applicable"]
    assert na[0].get_color() != figs.FAILED_COLOR
    md = (tmp_path / "s" / "report.md").read_text()
    assert "| paper | n/a | n/a |" in md


def test_each_controller_is_drawn_with_its_own_target_path():
    t = np.linspace(0.0, 40.0, 401)
    full = {"time": t, "plant.xi": t, "plant.eta": 0 * t, "target.xi_d": t + 5.0,
            "target.eta_d": 0.5 * t, "target.delta_true": 4.0 + 0 * t,
            "target.alpha_true": 0 * t, "target.beta_true": 0 * t}
    short = {k: v[:101] for k, v in full.items()}       # failed at 10 s
    short["target.eta_d"] = -0.5 * short["time"]         # another target
    fig = figs.build_trajectory_figure("s", {"a": short, "b": full},
                                       {"a": "singular", "b": "tracked"},
                                       {"a": 4.0, "b": 4.0}, (0.05, 0.01, 0.01))
    targets = {ln.get_gid()[len("target:"):]: ln for ln in fig.axes[0].lines
               if str(ln.get_gid()).startswith("target:")}
    assert set(targets) == {"a", "b"}
    assert len(targets["b"].get_xdata()) == 401         # not cut where a failed
    assert list(targets["a"].get_ydata()) == list(short["target.eta_d"])
    assert targets["a"].get_color() != targets["b"].get_color()


# --- the run figures ----------------------------------------------------------------------

def _results(folder: Path, stop: float = 60.0) -> Path:
    """A results folder like the paper's run: 0.1 s rows, the columns the figures read."""
    from orchestrator.auv.plots import NEEDED

    folder.mkdir(parents=True)
    t = np.round(np.arange(0.0, stop + 1e-9, 0.1), 10)
    s = t / stop
    cols = {"time": t, "plant.xi": 100 + 300 * s, "plant.eta": 100 + 50 * np.sin(6 * s),
            "plant.zeta": 100 - 50 * np.sin(6 * s), "target.delta_true": 4 + 5 * np.exp(-t),
            "target.alpha_true": 0.8 * np.exp(-t), "target.beta_true": -0.6 * np.exp(-t)}
    for name in NEEDED:
        if name not in cols:
            base = name.replace("_d", "").replace("target.", "plant.")
            cols[name] = cols.get(base, 0.1 * np.cos(t)) + (3.0 if "target" in name else 0)
    with open(folder / "results.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for i in range(len(t)):
            fh.write(",".join(repr(float(v[i])) for v in cols.values()) + "\n")
    (folder / "summary.json").write_text(json.dumps({"delta_0": 4.0, "metrics": {
        "band": {"delta_minus_delta0": 0.05, "alpha": 0.01, "beta": 0.01},
        "settling_time": 5.0}}))
    return folder


def _time_axes(figures):
    return [ax for name, fig in figures if not name.startswith("fig5") for ax in fig.axes]


def test_plot_from_to_limits_every_time_axis_and_the_data(tmp_path):
    from orchestrator.auv.plots import build_figures

    figures = build_figures(_results(tmp_path / "r"), t_from=5.0, t_to=20.0)
    assert [n for n, _ in figures][:4] == ["fig5_trajectories.png", "fig6_velocities.png",
                                           "fig7_tracking_errors.png",
                                           "fig8_control_efforts.png"]
    for ax in _time_axes(figures):
        assert ax.get_xlim() == (5.0, 20.0)
        for ln in ax.lines:
            x = np.asarray(ln.get_xdata(), dtype=float)
            if len(x) > 2:                           # a curve, not a marker line
                assert x.min() >= 5.0 and x.max() <= 20.0
    # Figure 5: the trajectories over the range alone (xi = 100 + 5 t)
    xi = figures[0][1].axes[1].lines[0].get_xdata()
    assert xi.min() == pytest.approx(125.0) and xi.max() == pytest.approx(200.0)
    linear = build_figures(tmp_path / "r")
    assert all(ax.get_xscale() == "linear" for ax in _time_axes(linear))
    assert _time_axes(linear)[0].get_xlim() == (0.0, 60.0)


def test_plot_log_time_sets_a_symlog_time_axis(tmp_path):
    from orchestrator.auv.plots import LOG_TIME_LINEAR, build_figures

    figures = build_figures(_results(tmp_path / "r"), log_time=True)
    axes = _time_axes(figures)
    assert axes and all(ax.get_xscale() == "symlog" for ax in axes)
    assert axes[0].xaxis.get_transform().linthresh == LOG_TIME_LINEAR
    fig5 = figures[0][1]
    assert all(ax.get_xscale() == "linear" for ax in fig5.axes)   # xi, not time


def test_fig7_right_column_has_units(tmp_path):
    from orchestrator.auv.plots import build_figures

    fig7 = dict(build_figures(_results(tmp_path / "r")))["fig7_tracking_errors.png"]
    right = [ax.get_ylabel() for ax in fig7.axes[1::2]]
    assert right == ["|delta - delta_0| [m]", "|beta| [rad]", "|alpha| [rad]"]


def test_fig5_3d_axis_labels_are_set_off_from_few_ticks(tmp_path):
    """Fig. 5 (a): "xi [m]" ran into the tick "250" and the eta ticks into each other.

    (The window extents of a 3-D axis's tick labels are not where they are drawn in
    matplotlib 3.11, so the geometry is not measured: the cure is, labels padded off the
    ticks and at most 4 ticks on an axis.)
    """
    from orchestrator.auv.plots import build_figures

    fig5 = dict(build_figures(_results(tmp_path / "r")))["fig5_trajectories.png"]
    ax = fig5.axes[0]
    assert ax.name == "3d"
    fig5.canvas.draw()
    for axis, limits in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim()),
                         (ax.zaxis, ax.get_zlim())):
        shown = [v for v in axis.get_ticklocs() if min(limits) <= v <= max(limits)]
        assert 2 <= len(shown) <= 4, (axis.axis_name, shown)
    assert ax.xaxis.labelpad >= 8 and ax.yaxis.labelpad >= 8


def test_plot_of_runs_of_different_lengths_uses_the_common_range(tmp_path, capsys):
    from orchestrator.auv.plots import build_overlay
    from orchestrator.cli import main

    short, long = _results(tmp_path / "short", 60.0), _results(tmp_path / "long", 300.0)
    fig = build_overlay([long, short])
    assert fig.axes[0].get_xlim() == (0.0, 60.0)
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert labels == ["long (runs 0 to 300 s)", "short (runs 0 to 60 s)"]
    assert "the range every run covers" in fig.axes[0].get_title()
    fig = build_overlay([long, short], t_from=1.0, t_to=200.0, log_time=True)
    assert fig.axes[-1].get_xlim() == (1.0, 200.0) and fig.axes[-1].get_xscale() == "symlog"
    out = tmp_path / "cmp.png"
    assert main(["plot", str(long), str(short), "--to", "30", "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert main(["plot", str(short), "--from", "5", "--to", "20", "--log-time"]) == 0
    assert main(["plot", str(short), "--from", "50", "--to", "10"]) == 2
    assert main(["plot", str(short), "--from", "100"]) == 2
    err = capsys.readouterr().err
    assert "--from 50 s must be before --to 10 s" in err
    assert "no recorded row in [100, inf] s (the run covers [0, 60] s)" in err


def test_report_md_links_its_figures_relative_to_itself_whatever_the_cwd(tmp_path,
                                                                         monkeypatch):
    """Issue #32 row 3: with a relative --out (results/smoke) the report's images were
    written as results/smoke/figures/x.png inside results/smoke/report.md: broken. Now each
    link is relative to the report's folder, for a relative and an absolute --out alike."""
    from orchestrator.study.doc import Doc, Figure

    monkeypatch.chdir(tmp_path)
    for out in (Path("results") / "smoke", tmp_path / "abs" / "smoke"):
        (out / "figures").mkdir(parents=True)
        (out / "figures" / "x.png").write_bytes(b"png")
        md = Doc("t").add(Figure(out / "figures" / "x.png", "x")).markdown(out)
        assert "![x](figures/x.png)" in md, md
        link = md.split("](")[1].split(")")[0]
        assert (out / link).is_file()
