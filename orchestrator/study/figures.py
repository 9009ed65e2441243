"""The report's figures (matplotlib, Agg), each written through a temporary file.

* ``success_rate.png``: bars per controller and scenario, each labelled k/n;
* ``kpi_<group>.png``: one panel per scenario, all on one y scale (the same KPI; plain tick
  labels, no offset), one column of points per controller (each case a point; a box over them
  from 5 cases on); a case without a value (failed, never settled) is a red ``x`` at the top of
  the panel and the tick label says ``k of n`` (issue #22: a controller that completed 1 case
  of 4 is not drawn as one that completed 4); a case the KPI does not apply to (no actuator
  limit) a grey "n/a" (issue #32); the score's cap a dashed line;
* ``paired_<reference>.png``: the paired score differences against the reference controller
  per scenario, with their bootstrap intervals (:mod:`orchestrator.study.analysis`);
* ``trajectory_<scenario>.png``: the representative case of every controller
  (:mod:`orchestrator.study.traces`): the horizontal path of the vehicle and of its own target
  (each case's), and the errors |delta - delta_0|, |alpha|, |beta| against time with the band.

Each ``build_*`` function returns the matplotlib figure unsaved (the tests inspect it); the
function of the same name without ``build_`` saves it.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

from orchestrator.auv.plots import save_png

__all__ = ["build_kpi_figure", "build_paired_figure", "build_trajectory_figure", "kpi_figure",
           "paired_figure", "safe_stem", "success_figure", "trajectory_figure"]

Row = Mapping[str, str]
FAILED_COLOR = "#d62728"
NA_COLOR = "0.55"


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def safe_stem(name: str) -> str:
    """A file-name stem for a scenario or controller label (``suite/line`` -> ``suite_line``)."""
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", name).strip("_") or "x"


def success_figure(rows: Sequence[Row], controllers: Sequence[str], scenarios: Sequence[str],
                   path: Path) -> Path:
    """Bars of the share of ``tracked`` cases per controller and scenario (and over all)."""
    plt = _plt()
    labels = list(scenarios) + ["all"]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(labels) * max(1, len(controllers)) / 2
                                        + 2.0), 4.0))
    width = 0.8 / max(1, len(controllers))
    for j, c in enumerate(controllers):
        rates, counts = [], []
        for s in labels:
            mine = [r for r in rows if r.get("controller") == c
                    and (s == "all" or r.get("scenario") == s)]
            tracked = sum(r.get("verdict") == "tracked" for r in mine)
            rates.append(100.0 * tracked / len(mine) if mine else 0.0)
            counts.append(f"{tracked}/{len(mine)}")
        xs = [i + (j - (len(controllers) - 1) / 2) * width for i in range(len(labels))]
        bars = ax.bar(xs, rates, width, label=c)
        # each bar says k/n, so a 0 % bar (no height) is seen, and a rate over few cases too
        for x, rate, text, bar in zip(xs, rates, counts, bars):
            ax.text(x, rate + 1.5, text, ha="center", va="bottom", fontsize=6,
                    color=bar.get_facecolor(), rotation=90)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("tracked [% of cases]")
    ax.set_ylim(0, 125)
    ax.set_yticks(range(0, 101, 20))
    ax.legend(fontsize=8, loc="upper center", ncol=max(1, len(controllers)))
    ax.set_title("success rate (verdict tracked)", fontsize=10)
    fig.tight_layout()
    return save_png(fig, path)


def _grid(n: int) -> Tuple[int, int]:
    cols = min(n, 4)
    return int(math.ceil(n / cols)), cols


def _flat_axis(ax: Any) -> None:
    """Plain tick labels on a linear y axis: 23.51, 23.52, never "+2.351e1" and offsets."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    fmt = ScalarFormatter(useOffset=False)
    fmt.set_powerlimits((-3, 4))
    ax.yaxis.set_major_formatter(fmt)
    ax.yaxis.set_major_locator(MaxNLocator(5))


def build_kpi_figure(values: Mapping[Tuple[str, str], Sequence[Any]],
                     controllers: Sequence[str], scenarios: Sequence[str], title: str,
                     unit: str, cap: Optional[float] = None, not_applicable: str = "") -> Any:
    """The figure of :func:`kpi_figure` (a matplotlib Figure, not saved)."""
    plt = _plt()
    nr, nc = _grid(len(scenarios))
    fig, axes = plt.subplots(nr, nc, figsize=(max(3.3 * nc + 0.6, 7.0), 2.6 * nr + 1.2),
                             squeeze=False, sharey=True)
    every = [v for vs, *_ in values.values() for v in vs]
    top = max(every) if every else 1.0
    bottom = min(every) if every else 0.0
    # one y scale for the KPI in every panel (issue #32): log when it spans decades
    use_log = bool(every) and bottom > 0 and top / bottom > 100.0
    for k, s in enumerate(scenarios):
        ax = axes[k // nc][k % nc]
        ticks = []
        for j, c in enumerate(controllers):
            vs, n, *rest = values.get((s, c), ([], 0))
            na = int(rest[0]) if rest else 0
            ticks.append(f"{c}\n{len(vs)} of {n}" + (f"\n{na} n/a" if na else ""))
            if not n:
                continue
            if len(vs) >= 5:
                ax.boxplot([vs], positions=[j], widths=0.5, showfliers=False,
                           medianprops={"color": f"C{j % 10}"})
            if vs:
                offsets = [(i - (len(vs) - 1) / 2) * min(0.04, 0.5 / len(vs))
                           for i in range(len(vs))]
                ax.plot([j + o for o in offsets], vs, "o", ms=3.5, color=f"C{j % 10}",
                        alpha=0.8, ls="none")
            if na:  # the KPI does not apply (no actuator limit): grey, not a failure
                ax.text(j, 0.5, "n/a", transform=ax.get_xaxis_transform(), ha="center",
                        va="center", fontsize=8, color=NA_COLOR, gid="not-applicable")
            if len(vs) + na < n:  # the cases without a value: never dropped silently
                ax.plot([j], [1.0], "x", ms=8, mew=2, color=FAILED_COLOR,
                        transform=ax.get_xaxis_transform(), clip_on=False, gid="no-value")
                ax.annotate(f"{n - len(vs) - na}", (j, 1.0),
                            xycoords=("data", "axes fraction"), xytext=(6, -4),
                            textcoords="offset points", fontsize=7, color=FAILED_COLOR)
        if cap is not None and math.isfinite(cap) and every and top >= cap:
            ax.axhline(cap, color="0.4", ls="--", lw=0.8, gid="cap")
        ax.set_xticks(range(len(controllers)))
        ax.set_xticklabels(ticks, fontsize=6.5)
        ax.set_xlim(-0.6, len(controllers) - 0.4)
        ax.tick_params(axis="y", labelsize=8, labelleft=True)
        ax.set_title(s, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    first = axes[0][0]
    if use_log:
        first.set_yscale("log")
    elif every:
        _flat_axis(first)
        if top == bottom:  # one value everywhere: a visible range around it
            pad = abs(top) * 0.05 or 1.0
            first.set_ylim(bottom - pad, top + pad)
    for k in range(len(scenarios), nr * nc):
        axes[k // nc][k % nc].axis("off")
    notes = ["red x: the cases without a value (failed, not settled), counted in 'k of n'"]
    if not_applicable:
        notes.append(f"grey n/a: does not apply ({not_applicable})")
    if cap is not None and math.isfinite(cap):
        notes.append(f"each case's score capped at {cap:g} (dashed)")
    fig.suptitle(f"{title} [{unit}] per scenario, one point per case, one y scale\n"
                 + "; ".join(notes), fontsize=9.5)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.55 / (2.6 * nr + 1.2)))
    return fig


def kpi_figure(values: Mapping[Tuple[str, str], Sequence[Any]],
               controllers: Sequence[str], scenarios: Sequence[str], title: str,
               unit: str, path: Path, cap: Optional[float] = None,
               not_applicable: str = "") -> Path:
    """Per scenario, the values of one KPI per controller; cases without a value marked.

    Parameters
    ----------
    values : mapping
        ``values[(scenario, controller)] = (values, cases)`` or ``(values, cases, n_a)``: the
        values of the cases that have one, the number of cases of that group, and how many of
        them the KPI does not apply to (drawn as a grey "n/a", not as a red missing value).
    controllers, scenarios : sequence of str
        The columns of each panel and the panels, in order.
    title, unit : str
        The KPI's name and its unit (SI notation).
    path : Path
        The PNG file.
    cap : float, optional
        The score's cap (a dashed line where a value reaches it).
    not_applicable : str
        Why the KPI may not apply (said in the title when given).

    Returns
    -------
    Path
        ``path``. Every panel shares one y scale (the same KPI), with plain tick labels.
    """
    fig = build_kpi_figure(values, controllers, scenarios, title, unit, cap, not_applicable)
    return save_png(fig, path, dpi=90)


def paired_figure(pairs: Sequence[Any], reference: str, controllers: Sequence[str],
                  scenarios: Sequence[str], path: Path, cap: Optional[float] = None) -> Path:
    """The paired score differences against ``reference`` with their intervals, per scenario.

    ``cap``: the cap of each case's score (said in the title), so differences stay within
    +-cap.
    """
    fig = build_paired_figure(pairs, reference, controllers, scenarios, cap)
    return save_png(fig, path, dpi=90)


def build_paired_figure(pairs: Sequence[Any], reference: str, controllers: Sequence[str],
                        scenarios: Sequence[str], cap: Optional[float] = None) -> Any:
    """The figure of :func:`paired_figure` (a matplotlib Figure, not saved)."""
    plt = _plt()
    others = [c for c in controllers if c != reference]
    fig, ax = plt.subplots(figsize=(8.5, 0.32 * len(scenarios) * max(1, len(others)) / 2
                                    + 1.8))
    height = 0.8 / max(1, len(others))
    finite = [p for p in pairs if p.mean is not None]
    span = max([abs(p.mean) for p in finite] + [abs(x) for p in finite if p.ci
                                                 for x in p.ci] + [1e-9])
    use_symlog = span > 50.0
    for j, c in enumerate(others):
        ys, xs, lo, hi = [], [], [], []
        for i, s in enumerate(scenarios):
            p = next((p for p in pairs if p.scenario == s and p.controller == c), None)
            if p is None or p.mean is None:
                continue
            y = i + (j - (len(others) - 1) / 2) * height
            ys.append(y)
            xs.append(p.mean)
            lo.append(p.mean - (p.ci[0] if p.ci else p.mean))
            hi.append((p.ci[1] if p.ci else p.mean) - p.mean)
        ax.errorbar(xs, ys, xerr=[lo, hi], fmt="o", ms=4, capsize=2, color=f"C{j % 10}",
                    label=c, ls="none")
    ax.axvline(0.0, color="0.3", lw=0.8)
    ax.set_yticks(range(len(scenarios)))
    ax.set_yticklabels(scenarios, fontsize=7.5)
    ax.invert_yaxis()
    if use_symlog:
        from matplotlib.ticker import FuncFormatter

        ax.set_xscale("symlog", linthresh=1.0)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))  # -1000 ... 1000
    ax.set_xlabel(f"score - score of {reference} (paired cases; < 0: better than the "
                  "reference)", fontsize=8.5)
    capped = (f"\neach case's score capped at {cap:g}"
              if cap is not None and math.isfinite(cap) else "")
    ax.set_title(f"paired differences against {reference}: mean and 95 % bootstrap interval "
                 f"over the paired seeds (none: one pair){capped}", fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7.5, loc="best")
    fig.tight_layout()
    return fig


def trajectory_figure(scenario: str, traces: Mapping[str, Optional[Dict[str, Any]]],
                      verdicts: Mapping[str, str], delta_0: Mapping[str, float],
                      band: Tuple[float, float, float], path: Path) -> Path:
    """The representative case of each controller in one scenario (module notes).

    ``traces[controller]`` is its trace (:func:`~orchestrator.study.traces.read_trace`) or None
    (said in the legend); ``delta_0[controller]`` its stand-off range [m]; ``band`` the
    verdict's band (m, rad, rad). Each controller's own target path is drawn (dashed, in its
    colour): the target may differ from case to case, and a run that failed early has a short
    one.
    """
    fig = build_trajectory_figure(scenario, traces, verdicts, delta_0, band)
    return save_png(fig, path, dpi=80)


def build_trajectory_figure(scenario: str, traces: Mapping[str, Optional[Dict[str, Any]]],
                            verdicts: Mapping[str, str], delta_0: Mapping[str, float],
                            band: Tuple[float, float, float]) -> Any:
    """The figure of :func:`trajectory_figure` (a matplotlib Figure, not saved)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11.0, 7.0))
    ax_path, ax_d, ax_a, ax_b = axes[0][0], axes[0][1], axes[1][0], axes[1][1]
    for j, (c, tr) in enumerate(traces.items()):
        color = f"C{j % 10}"
        label = f"{c}: {verdicts.get(c) or 'no verdict'}"
        if tr is None or "time" not in tr:
            ax_path.plot([], [], color=color, label=f"{label} (no trace)")
            continue
        t = tr["time"]
        if "plant.xi" in tr and "plant.eta" in tr:
            ax_path.plot(tr["plant.xi"], tr["plant.eta"], color=color, lw=1.0, label=label)
        if "target.xi_d" in tr and "target.eta_d" in tr:  # this case's own target
            ax_path.plot(tr["target.xi_d"], tr["target.eta_d"], "--", color=color, lw=0.9,
                         alpha=0.8, gid=f"target:{c}")
        for ax, col, off in ((ax_d, "target.delta_true", delta_0.get(c, 0.0)),
                             (ax_a, "target.alpha_true", 0.0), (ax_b, "target.beta_true", 0.0)):
            if col in tr:
                y = [max(abs(v - off), 1e-7) for v in tr[col]]
                ax.plot(t, y, color=color, lw=0.9)
    ax_path.set_xlabel("xi [m]")
    ax_path.set_ylabel("eta [m]")
    ax_path.set_title("horizontal plane (vehicle solid, its target dashed)", fontsize=9)
    ax_path.legend(fontsize=7, loc="best")
    ax_path.grid(alpha=0.3)
    for ax, name, b in ((ax_d, "|delta - delta_0| [m]", band[0]), (ax_a, "|alpha| [rad]",
                                                                   band[1]),
                        (ax_b, "|beta| [rad]", band[2])):
        ax.axhline(b, color="0.4", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_ylabel(name)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    ax_d.set_title("errors (dashed: the band)", fontsize=9)
    fig.suptitle(f"{scenario}: the representative case of each controller", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.96))
    return fig
