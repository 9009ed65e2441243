"""Figures 5-10 of the paper from a results folder (``auv-cosim plot DIR``).

``auv-cosim plot DIR [DIR2 ...] [--from T0] [--to T1] [--log-time]``: the time range drawn and
a symmetric-log time axis (:data:`LOG_TIME_LINEAR`), for a long run whose transient is in its
first seconds. Each ``build_*`` function returns the figures unsaved (the tests inspect them);
:func:`plot_results` and :func:`plot_overlay` save them.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from orchestrator.auv.metrics import DELTA_0_DEFAULT
from orchestrator.auv.roles import ROLES, Roles
from orchestrator.core.errors import AuvCosimError
from orchestrator.core.output import OutputWriteError, prepare_output_dir
from orchestrator.core.recorder import PARTIAL, RESULTS, extreme_columns


class ResultsError(AuvCosimError, ValueError):
    """A results folder is missing its files or columns (names the file and what is missing)."""


def load_results(out_dir: Path) -> Dict[str, object]:
    """Columns of ``results.csv`` (or ``results.partial.csv``) as numpy arrays."""
    import numpy as np

    out_dir = Path(out_dir)
    for name in (RESULTS, PARTIAL):
        path = out_dir / name
        if path.exists():
            break
    else:
        raise ResultsError(f"{out_dir}: no {RESULTS} or {PARTIAL}")
    try:
        data = np.genfromtxt(path, delimiter=",", names=True, deletechars="", ndmin=1)
    except ValueError as exc:
        raise ResultsError(f"{path}: not a readable results file: {exc}") from None
    if data.dtype.names is None:
        raise ResultsError(f"{path}: no header row")
    return {n: np.atleast_1d(data[n]) for n in data.dtype.names}


def _summary(out_dir: Path) -> Dict[str, Any]:
    """A run's summary.json, or {} (missing or unreadable: the figures use the defaults)."""
    try:
        summary = json.loads((Path(out_dir) / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return summary if isinstance(summary, dict) else {}


def _roles(summary: Dict[str, Any]) -> Roles:
    """The run's role map (summary.json ``roles``; older runs: today's instance names)."""
    saved = summary.get("roles")
    if isinstance(saved, dict) and set(saved) <= set(ROLES):
        return Roles(**saved)
    return Roles()


def _delta_0(summary: Dict[str, Any]) -> float:
    """The stand-off range [m] the run was judged against (summary.json ``delta_0``).

    A summary written before that key: the first instance's ``delta_0`` parameter, else 4 m.
    """
    value = summary.get("delta_0")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    try:
        for spec in summary["scenario"]["instances"].values():
            if "delta_0" in spec.get("parameters", {}):
                return float(spec["parameters"]["delta_0"])
    except (KeyError, TypeError, AttributeError, ValueError):
        pass
    return DELTA_0_DEFAULT


def by_role(r: Dict[str, Any], roles: Roles) -> Dict[str, Any]:
    """``r`` with each role's columns also under the role's name (``plant.xi`` for ``auv.xi``).

    The figures read ``<role>.<variable>``: a scenario that renames its instances draws the
    same figures.
    """
    out = dict(r)
    for role in ROLES:
        name = getattr(roles, role)
        if name is None or name == role:
            continue
        prefix = f"{name}."
        for column, values in r.items():
            if column.startswith(prefix):
                out[f"{role}.{column[len(prefix):]}"] = values
    return out


NEEDED = ("time", "plant.xi", "plant.eta", "plant.zeta", "target.xi_d", "target.eta_d",
          "target.zeta_d", "plant.u", "plant.v", "plant.w", "plant.q", "plant.r",
          "target.delta_true", "target.alpha_true", "target.beta_true", "controller.tau_u",
          "controller.tau_q", "controller.tau_r")
# Figures 9 and 10 (network estimates, adaptive gains): drawn when the controller has them
# (AntsmcController; the baselines of docs/baselines.md do not)
ADAPTIVE = ("controller.f_hat_u", "controller.f_hat_q", "controller.f_hat_r",
            "controller.lambda_hat_u", "controller.lambda_hat_q", "controller.lambda_hat_r",
            "controller.k_hat_u", "controller.k_hat_q", "controller.k_hat_r")


def _envelope(ax: Any, t: Any, r: Dict[str, Any], column: str) -> None:
    """Shade the per-row min/max of ``column`` (the recorder's ``:min``/``:max`` columns).

    Each row's extremes cover the points since the previous row, so the band is drawn as a
    step that ends at the row's time (``step="pre"``). Results without them: nothing drawn.
    """
    lo, hi = extreme_columns(column)
    if lo in r and hi in r:
        # labelled only where it shows: wider than the line somewhere (issue #20: a legend
        # entry for a band no reader can see)
        y = r[column]
        scale = max(float(abs(y).max()), 1e-12)
        visible = bool((r[hi] - r[lo] > 0.01 * scale).any())
        ax.fill_between(t, r[lo], r[hi], step="pre", color="C0", alpha=0.3, lw=0,
                        label="min/max between rows" if visible else None)


def _band_and_settling(summary: Dict[str, Any]
                       ) -> Tuple[Tuple[float, float, float], Optional[float]]:
    """The run's band (|delta - delta_0|, |alpha|, |beta|) and settling time (:func:`_summary`).

    The paper's band and no settling time if the summary is missing or has no metrics.
    """
    try:
        m = summary["metrics"]
        b = m["band"]
        return (b["delta_minus_delta0"], b["alpha"], b["beta"]), m.get("settling_time")
    except (KeyError, TypeError, AttributeError):
        return (0.05, 0.01, 0.01), None


FIGURES = ("fig5_trajectories.png", "fig6_velocities.png", "fig7_tracking_errors.png",
           "fig8_control_efforts.png", "fig9_nn_estimates.png", "fig10_adaptive_gains.png")


def remove_figures(out_dir: Path) -> None:
    """Remove the figures :func:`plot_results` made in ``out_dir/figures`` (an earlier run's).

    A run that makes no figures (``--no-figures``, or it did not complete) calls it, so no
    figure stays beside results it does not show; other files there are left alone.
    """
    fig_dir = Path(out_dir) / "figures"
    for name in FIGURES:
        try:
            (fig_dir / name).unlink(missing_ok=True)
        except OSError:
            pass
    try:
        fig_dir.rmdir()  # only if empty
    except OSError:
        pass


def _events(summary: Dict[str, Any]) -> List[Tuple[float, str]]:
    """(time, name) of the scenario events applied in a run (:func:`_summary`), or []."""
    try:
        return [(float(e["time"]), str(e["name"])[:40])
                for e in (summary.get("events") or {}).get("applied") or []]
    except (ValueError, KeyError, TypeError, AttributeError):
        return []


#: The linear stretch of ``--log-time`` [s]: the time axis is symmetric-log (linear from 0 to
#: this, logarithmic beyond), so t = 0 stays on the axis and the first seconds, where the
#: transient is, get as much width as the last hundreds.
LOG_TIME_LINEAR = 1.0


class TimeRangeError(ResultsError):
    """A ``--from``/``--to`` range that is empty or holds no recorded row (names the range)."""


def check_bounds(t_from: Optional[float], t_to: Optional[float]) -> None:
    """Raise :class:`TimeRangeError` for a bound that is not finite or ``t_from >= t_to``."""
    import math

    for name, v in (("--from", t_from), ("--to", t_to)):
        if v is not None and not math.isfinite(v):
            raise TimeRangeError(f"{name} {v}: must be a finite time [s]")
    if t_from is not None and t_to is not None and t_from >= t_to:
        raise TimeRangeError(f"--from {t_from:g} s must be before --to {t_to:g} s")


def time_window(t: Any, t_from: Optional[float], t_to: Optional[float], where: str) -> Any:
    """The rows of ``t`` in ``[t_from, t_to]`` (a boolean mask; None: that end open).

    Raises
    ------
    TimeRangeError
        ``t_from >= t_to``, a bound that is not finite, or no recorded time in the range.
    """
    import numpy as np

    check_bounds(t_from, t_to)
    mask = np.ones(len(t), dtype=bool)
    if t_from is not None:
        mask &= t >= t_from
    if t_to is not None:
        mask &= t <= t_to
    if not mask.any():
        lo = "-inf" if t_from is None else f"{t_from:g}"
        hi = "inf" if t_to is None else f"{t_to:g}"
        raise TimeRangeError(f"{where}: no recorded row in [{lo}, {hi}] s (the run covers "
                             f"[{float(t[0]):g}, {float(t[-1]):g}] s)")
    return mask


def _sliced(r: Dict[str, Any], mask: Any) -> Dict[str, Any]:
    """Every column of ``r`` at the rows of ``mask`` (all columns have one value a row)."""
    return {k: v[mask] for k, v in r.items()}


def _time_axis(ax: Any, lo: float, hi: float, log_time: bool) -> None:
    """The x axis of a time panel: [lo, hi] s, symmetric-log with ``log_time``."""
    if log_time:
        from matplotlib.ticker import FuncFormatter

        ax.set_xscale("symlog", linthresh=LOG_TIME_LINEAR, linscale=0.5)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))  # 1, 10, 100
    if hi > lo:
        ax.set_xlim(lo, hi)


def build_figures(out_dir: Path, t_from: Optional[float] = None, t_to: Optional[float] = None,
                  log_time: bool = False) -> List[Tuple[str, Any]]:
    """Figures 5-10 of a results folder as (file name, matplotlib Figure), not saved.

    Parameters
    ----------
    out_dir : Path
        The results folder (``results.csv`` or ``results.partial.csv``, ``summary.json``).
    t_from, t_to : float, optional
        The time range drawn [s] (``plot --from/--to``): every figure shows the rows in it
        alone (Figure 5 the trajectories over it; the others their time axes limited to it).
    log_time : bool
        A symmetric-log time axis (``plot --log-time``; :data:`LOG_TIME_LINEAR`).

    Raises
    ------
    ResultsError
        No readable results, or columns missing; :class:`TimeRangeError` for a range without
        a recorded row.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    out_dir = Path(out_dir)
    summary = _summary(out_dir)
    r = by_role(load_results(out_dir), _roles(summary))
    missing = [c for c in NEEDED if c not in r]
    if missing:
        raise ResultsError(f"{out_dir}: results lack the columns {', '.join(missing)}")
    if t_from is not None or t_to is not None:
        r = _sliced(r, time_window(r["time"], t_from, t_to, str(out_dir)))
    t = r["time"]
    lo = float(t[0]) if t_from is None else float(t_from)
    hi = float(t[-1]) if t_to is None else float(t_to)
    figures: List[Tuple[str, Any]] = []
    events = [(t_e, label) for t_e, label in _events(summary) if lo <= t_e <= hi]

    def done(fig: Any, name: str) -> None:
        if name != FIGURES[0]:  # time axes: the range, the scale, the scenario events
            for j, ax in enumerate(fig.axes):
                _time_axis(ax, lo, hi, log_time)
                for t_e, label in events:
                    ax.axvline(t_e, color="0.45", ls=":", lw=0.9, zorder=0)
                    if j == 0:
                        ax.annotate(label, (t_e, 1.0), xycoords=("data", "axes fraction"),
                                    rotation=90, va="top", ha="right", fontsize=7,
                                    color="0.35")
            if log_time:
                for ax in fig.axes:
                    if ax.get_xlabel():
                        ax.set_xlabel(f"{ax.get_xlabel()} (log scale beyond "
                                      f"{LOG_TIME_LINEAR:g} s)")
        if not any(getattr(a, "name", "") == "3d" for a in fig.axes):
            fig.tight_layout()  # (a 3-D panel's figure sets its margins itself)
        figures.append((name, fig))

    # Figure 5: trajectories
    # the 3-D panel gets more width, few ticks and its labels set off from them (issue #32:
    # "xi [m]" ran into the tick labels, and the eta ticks into each other)
    fig = plt.figure(figsize=(16.0, 5.0))
    grid = fig.add_gridspec(1, 3, width_ratios=(1.45, 1.0, 1.0), wspace=0.3, left=0.0,
                            right=0.98, top=0.9, bottom=0.12)
    ax = fig.add_subplot(grid[0, 0], projection="3d")
    ax.plot(r["plant.xi"], r["plant.eta"], r["plant.zeta"], label="AUV")
    ax.plot(r["target.xi_d"], r["target.eta_d"], r["target.zeta_d"], "--", label="target")
    for axis, n in ((ax.xaxis, 4), (ax.yaxis, 3), (ax.zaxis, 3)):
        axis.set_major_locator(MaxNLocator(n))  # ticks that do not crowd (short axes: 3)
    ax.tick_params(labelsize=8, pad=1)
    ax.set_xlabel("xi [m]", labelpad=8)
    ax.set_ylabel("eta [m]", labelpad=8)
    # no z label: beside panel (b) it ran into that panel's y label; the title says it
    ax.invert_zaxis()
    spans = [max(max(r[f"plant.{k}"].max(), r[f"target.{k}_d"].max())
                 - min(r[f"plant.{k}"].min(), r[f"target.{k}_d"].min()), 1e-3)
             for k in ("xi", "eta", "zeta")]
    ax.set_box_aspect(spans, zoom=0.9)  # equal scales: the 3-D geometry is not distorted
    ax.view_init(elev=25, azim=-55)
    span = "" if t_from is None and t_to is None else f", t in [{lo:g}, {hi:g}] s"
    ax.set_title(f"(a) 3-D space: xi, eta, zeta [m] (down), equal scales{span}")
    ax.legend(loc="upper right")
    for i, (yk, lab, title) in enumerate((("eta", "eta [m]", "(b) horizontal plane"),
                                          ("zeta", "zeta [m] (down)", "(c) vertical plane"))):
        ax = fig.add_subplot(grid[0, i + 1])
        ax.plot(r["plant.xi"], r[f"plant.{yk}"], label="AUV")
        ax.plot(r["target.xi_d"], r[f"target.{yk}_d"], "--", label="target")
        ax.set_xlabel("xi [m]")
        ax.set_ylabel(lab)
        if yk == "zeta":
            ax.invert_yaxis()
        ax.set_title(title)
        ax.legend()
    done(fig, "fig5_trajectories.png")

    # Figure 6: velocities
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for name in ("u", "v", "w"):
        axes[0].plot(t, r[f"plant.{name}"], label=name)
    axes[0].set_ylabel("[m/s]")
    axes[0].set_title("(a) linear velocities (over ground)")
    for name in ("q", "r"):
        axes[1].plot(t, r[f"plant.{name}"], label=name)
    axes[1].set_ylabel("[rad/s]")
    axes[1].set_title("(b) angular velocities")
    for a in axes:
        a.set_xlabel("t [s]")
        a.legend()
        a.grid(alpha=0.3)
    done(fig, "fig6_velocities.png")

    # Figure 7: tracking errors; left as the paper draws them, right |error| on a log scale
    # with the paper's band and the settling time, so that the band is seen to hold
    d0 = _delta_0(summary)
    band, settled = _band_and_settling(summary)
    fig, axes = plt.subplots(3, 2, figsize=(12, 7), sharex=True)
    for row, (y, name, unit, title, b) in enumerate((
            (r["target.delta_true"] - d0, "delta - delta_0", "m", "(a) distance error",
             band[0]),
            (r["target.beta_true"], "beta", "rad", "(b) bearing, vertical plane", band[2]),
            (r["target.alpha_true"], "alpha", "rad", "(c) bearing, horizontal plane",
             band[1]))):
        a, z = axes[row]
        a.plot(t, y)
        a.set_ylabel(f"{name} [{unit}]")
        a.set_title(title)
        a.grid(alpha=0.3)
        z.semilogy(t, [abs(v) + 1e-12 for v in y], lw=0.8)
        z.axhline(b, color="r", ls="--", lw=0.8, label=f"band {b:g} {unit}")
        if settled is not None and lo <= settled <= hi:
            z.axvline(settled, color="k", ls=":", lw=0.8, label=f"settled {settled:.1f} s")
        z.set_ylim(1e-7, max(10.0 * b, 1e-6))
        z.set_ylabel(f"|{name}| [{unit}]")  # issue #32: the right column had no units
        z.set_title(f"{title}: magnitude and the paper's band", fontsize=9)
        z.legend(loc="upper right", fontsize="small")
        z.grid(alpha=0.3, which="both")
    for a in axes[-1]:
        a.set_xlabel("t [s]")
    done(fig, "fig7_tracking_errors.png")

    # Figures 8 and 9: control efforts and network estimates
    adaptive = all(c in r for c in ADAPTIVE)
    for prefix, name, titles in (
            ("tau", "fig8_control_efforts.png",
             ("(a) thrust tau_u [N]", "(b) pitch moment tau_q [N m]",
              "(c) yaw moment tau_r [N m]")),
            ("f_hat", "fig9_nn_estimates.png",
             ("(a) surge force f_hat_u [N]", "(b) pitch moment f_hat_q [N m]",
              "(c) yaw moment f_hat_r [N m]")))[:2 if adaptive else 1]:
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for a, ch, title in zip(axes, "uqr", titles):
            column = f"controller.{prefix}_{ch}"
            if prefix == "tau":
                _envelope(a, t, r, column)
                demand = f"controller.tau_{ch}_demand"
                if demand in r:  # labelled only if it ever differs from the command
                    shows = bool((abs(r[demand] - r[column]) >
                                  1e-9 * max(float(abs(r[column]).max()), 1.0)).any())
                    a.plot(t, r[demand], "--", lw=0.8, color="C1",
                           label="demand (before the limit)" if shows else None)
            a.plot(t, r[column], color="C0", label="recorded")
            if prefix == "tau" and len(a.get_legend_handles_labels()[0]) > 1:
                a.legend(loc="upper right", fontsize="small")
            a.set_title(title)
            a.grid(alpha=0.3)
        axes[-1].set_xlabel("t [s]")
        done(fig, name)

    if not adaptive:
        return figures
    # Figure 10: adaptive gains
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for a, g, title in ((axes[0], "lambda_hat", "(a) lambda-gains"),
                        (axes[1], "k_hat", "(b) k-gains")):
        for ch in "uqr":
            a.plot(t, r[f"controller.{g}_{ch}"], label=f"{g}_{ch}")
        a.set_title(title)
        a.set_xlabel("t [s]")
        a.legend()
        a.grid(alpha=0.3)
    done(fig, "fig10_adaptive_gains.png")
    return figures


def plot_results(out_dir: Path, t_from: Optional[float] = None, t_to: Optional[float] = None,
                 log_time: bool = False) -> List[Path]:
    """Draw Figures 5-10 into ``out_dir/figures`` and return the PNG paths.

    ``t_from``, ``t_to`` and ``log_time`` as in :func:`build_figures` (``auv-cosim plot DIR
    --from T0 --to T1 --log-time``); the defaults draw the whole run on a linear axis.

    Raises
    ------
    ResultsError
        No readable results, or columns missing (:class:`TimeRangeError`: an empty range).
    OutputDirError, OutputWriteError
        The figures folder cannot be written, or a figure could not be saved.
    """
    import matplotlib.pyplot as plt

    figures = build_figures(out_dir, t_from, t_to, log_time)
    paths: List[Path] = []
    try:
        fig_dir = Path(out_dir) / "figures"
        prepare_output_dir(fig_dir)  # OutputDirError: one line naming the folder
        for name, fig in figures:
            paths.append(save_png(fig, fig_dir / name, dpi=110))  # a full disk: no half figure
    finally:
        for _, fig in figures:
            plt.close(fig)
    return paths


def build_overlay(run_dirs: Sequence[Path], t_from: Optional[float] = None,
                  t_to: Optional[float] = None, log_time: bool = False) -> Any:
    """The figure of :func:`plot_overlay` (a matplotlib Figure, not saved)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = []
    for d in run_dirs:
        summary = _summary(Path(d))
        r = by_role(load_results(Path(d)), _roles(summary))
        missing = [c for c in ("time", "target.delta_true", "target.alpha_true",
                               "target.beta_true") if c not in r]
        if missing:
            raise ResultsError(f"{d}: results lack the columns {', '.join(missing)}")
        runs.append((Path(d), r, summary))
    spans = [(float(r["time"][0]), float(r["time"][-1])) for _, r, _ in runs]
    # the default range: the times every run covers (a 600 s run beside a 3000 s one is not
    # squeezed into a fifth of the width; --from/--to choose another)
    common = (max(a for a, _ in spans), min(b for _, b in spans))
    check_bounds(t_from, t_to)
    lo = common[0] if t_from is None else float(t_from)
    hi = common[1] if t_to is None else float(t_to)
    if hi <= lo:
        covered = ", ".join(f"{d.name}: {a:g} to {b:g} s" for (d, _, _), (a, b)
                            in zip(runs, spans))
        raise TimeRangeError(f"the runs cover no common time ({covered}): give --from and "
                             "--to")
    band, _ = _band_and_settling(runs[0][2])
    delta_0 = _delta_0(runs[0][2])
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    labels = ("delta - delta_0 [m]", "alpha [rad]", "beta [rad]")
    differ = len(set(spans)) > 1
    shown = 0
    for i, ((d, r, summary), (a, b)) in enumerate(zip(runs, spans)):
        mask = (r["time"] >= lo) & (r["time"] <= hi)
        t = r["time"][mask]
        name = d.name or str(d)
        label = f"{name} (runs {a:g} to {b:g} s)" if differ else name
        if not mask.any():
            label += ": nothing in the range"
        shown += bool(mask.any())
        series = (r["target.delta_true"][mask] - delta_0, r["target.alpha_true"][mask],
                  r["target.beta_true"][mask])
        for ax, y in zip(axes, series):
            ax.plot(t, y, lw=0.9, color=f"C{i % 10}", label=label)
        for t_e, _ in _events(summary):
            if lo <= t_e <= hi:
                for ax in axes:
                    ax.axvline(t_e, color=f"C{i % 10}", ls=":", lw=0.8)
    if not shown:
        raise TimeRangeError(f"no run has a recorded row in [{lo:g}, {hi:g}] s")
    for ax, label, b in zip(axes, labels, band):
        for sign in (1, -1):
            ax.axhline(sign * b, color="0.4", ls="--", lw=0.7)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        _time_axis(ax, lo, hi, log_time)
    axes[0].legend(fontsize="small", loc="upper right")
    rng = (f"t from {lo:g} to {hi:g} s" + (": the range every run covers"
                                           if differ and t_from is None and t_to is None
                                           else ""))
    axes[0].set_title(f"tracking errors of {len(runs)} runs, {rng}\n(dashed: the band of "
                      f"{runs[0][0].name})", fontsize=10)
    axes[-1].set_xlabel("t [s]" + (f" (log scale beyond {LOG_TIME_LINEAR:g} s)"
                                   if log_time else ""))
    fig.tight_layout()
    return fig


def plot_overlay(run_dirs: Sequence[Path], out: Path, t_from: Optional[float] = None,
                 t_to: Optional[float] = None, log_time: bool = False) -> Path:
    """The tracking errors of several runs over each other (``auv-cosim plot A B ...``).

    One panel per error (delta - delta_0 [m], alpha [rad], beta [rad]) against time, one
    line per run labelled by its folder's name, the band of the first run dashed; each run's
    scenario events marked. By default over the times every run covers (runs of different
    lengths: the legend says each one's span); ``t_from``/``t_to`` choose the range [s],
    ``log_time`` a symmetric-log time axis. Written to ``out`` (a PNG file) through a
    temporary file.

    Raises
    ------
    ResultsError
        A folder without readable results or without the tracking columns, naming it;
        :class:`TimeRangeError` for a range no run has a row in.
    OutputWriteError
        The figure could not be written.
    """
    fig = build_overlay(run_dirs, t_from, t_to, log_time)
    out = Path(out)
    if out.parent != Path("."):
        prepare_output_dir(out.parent)
    return save_png(fig, out, dpi=110)


def save_png(fig: Any, path: Path, dpi: int = 100) -> Path:
    """Save ``fig`` as ``path`` through a temporary file, and close it.

    Raises
    ------
    OutputWriteError
        Naming ``path`` and the reason (a full disk; ``path`` a symbolic link, issue #31
        row 3); no ``.tmp.png`` stays (issue #18 S5).
    """
    import matplotlib.pyplot as plt

    from orchestrator.core.output import create_new, refuse_link

    path = Path(path)
    # created new under a name of this process (never a planted file, never a link)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}-{secrets.token_hex(3)}.tmp.png")
    created = False
    try:
        refuse_link(path)
        with os.fdopen(create_new(tmp), "wb") as fh:
            created = True
            fig.savefig(fh, dpi=dpi, format="png")
        tmp.replace(path)
    except OSError as exc:
        if created:
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OutputWriteError):
            raise
        raise OutputWriteError(path, exc) from None
    finally:
        plt.close(fig)
    return path
