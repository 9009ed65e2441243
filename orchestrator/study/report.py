"""The study's report: DIR/report.md and DIR/figures/, from DIR/kpis.csv.

report.md: the verdicts per controller; the success rate (share of cases whose verdict is
``tracked``) per controller x scenario; for each main KPI (:data:`columns.MAIN_KPIS`) the
median and the interquartile range [q1, q3] (numpy's linear percentiles) per controller x
scenario, over the completed cases where the KPI has a value (a failed run's metrics stop at
its failure; their number is shown when some cases are left out, e.g. the settling time of
runs that never settled).

figures/: ``success_rate.png`` (bars per controller and scenario), and one box plot per group
of main KPIs (``box_<group>.png``): per controller, over the completed cases of every
scenario (matplotlib, Agg).

Infrastructure failures (issue #18 S5, status ``infrastructure``: a full disk, a killed worker,
a lost scheduler) are not results: they are left out of every count and statistic; the report
says how many cases failed that way and lists them with their reasons. Each file is written
through a temporary file and renamed; a write that fails raises
:class:`~orchestrator.core.output.OutputWriteError` naming the file, and no temporary file stays.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from orchestrator.auv.plots import save_png
from orchestrator.core.output import OutputWriteError
from orchestrator.study.columns import INFRASTRUCTURE, KPIS, MAIN_KPIS, Column, read_rows
from orchestrator.study.model import Study

__all__ = ["group_rows", "quartiles", "write_report", "FIGURE_GROUPS"]

VERDICT_ORDER = ("tracked", "recovered", "not settled", "lost", "diverged", "singular",
                 "interrupted")
#: file stem -> (title, KPI column names)
FIGURE_GROUPS: Dict[str, Tuple[str, Tuple[str, ...]]] = dict([
    ("settling_time", ("settling time", ("settling_time",))),
    ("max_after_settling", ("max error after settling",
                            tuple(c.name for c in KPIS if c.name.startswith("max_after_")))),
    ("iae", ("IAE", ("iae_delta", "iae_alpha", "iae_beta"))),
    ("energy", ("control energy", ("energy_tau_u", "energy_tau_q", "energy_tau_r"))),
    ("total_variation", ("total variation (chattering)", ("tv_tau_u", "tv_tau_q",
                                                          "tv_tau_r"))),
    ("at_limit", ("fraction of time at the actuator limit", ("at_limit_tau_u",
                                                            "at_limit_tau_q",
                                                            "at_limit_tau_r"))),
    ("min_range", ("minimum range", ("min_range",))),
])


def _float(text: str) -> Optional[float]:
    if text in ("", None):
        return None
    try:
        x = float(text)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def quartiles(values: Sequence[float]) -> Tuple[float, float, float]:
    """(q1, median, q3) with numpy's linear interpolation."""
    import numpy as np

    q = np.percentile(np.asarray(values, dtype=float), [25.0, 50.0, 75.0])
    return float(q[0]), float(q[1]), float(q[2])


def group_rows(rows: Sequence[Dict[str, str]]) -> Tuple[List[str], List[str],
                                                        Dict[Tuple[str, str],
                                                             List[Dict[str, str]]]]:
    """Controllers and scenarios in order of appearance, and the rows per (controller, scenario)."""
    controllers: List[str] = []
    scenarios: List[str] = []
    groups: Dict[Tuple[str, str], List[Dict[str, str]]] = {}
    for r in rows:
        c, s = r.get("controller", ""), r.get("scenario", "")
        if c not in controllers:
            controllers.append(c)
        if s not in scenarios:
            scenarios.append(s)
        groups.setdefault((c, s), []).append(r)
    return controllers, scenarios, groups


def _g(x: float) -> str:
    return f"{x:.4g}"


def _values(rows: Sequence[Dict[str, str]], column: str) -> List[float]:
    """The column's values over the completed cases (a failed run's metrics stop early)."""
    return [v for v in (_float(r.get(column, "")) for r in rows
                        if r.get("status") == "completed") if v is not None]


def _cell(rows: Sequence[Dict[str, str]], column: str) -> str:
    values = _values(rows, column)
    if not values:
        return "-"
    if len(values) == 1:
        text = _g(values[0])
    else:
        q1, med, q3 = quartiles(values)
        text = f"{_g(med)} [{_g(q1)}, {_g(q3)}]"
    return text if len(values) == len(rows) else f"{text} ({len(values)}/{len(rows)})"


def _success(rows: Sequence[Dict[str, str]]) -> str:
    if not rows:
        return "-"
    k = sum(1 for r in rows if r.get("verdict") == "tracked")
    return f"{k}/{len(rows)} ({100.0 * k / len(rows):.0f} %)"


def _table(head: Sequence[str], body: Sequence[Sequence[str]]) -> List[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return lines


def write_report(study: Study, out: Path, total: Optional[int] = None,
                 order: Optional[Tuple[List[str], List[str]]] = None) -> List[Path]:
    """Write ``out/report.md`` and ``out/figures/*.png`` from ``out/kpis.csv``; their paths.

    ``total`` is the number of cases of the study (to say how many are missing); ``order``
    the controllers and scenarios in the study's order (default: as they appear in the rows).
    """
    out = Path(out)
    every = read_rows(out / "kpis.csv")
    rows = [r for r in every if r.get("status") != INFRASTRUCTURE]  # results only (#18 S5)
    infrastructure = [r for r in every if r.get("status") == INFRASTRUCTURE]
    controllers, scenarios, groups = group_rows(rows)
    if order is not None:
        controllers = [c for c in order[0] if c in controllers] + [
            c for c in controllers if c not in order[0]]
        scenarios = [s for s in order[1] if s in scenarios] + [
            s for s in scenarios if s not in order[1]]
    lines = [f"# Study `{study.name}`", ""]
    if study.description:
        lines += [study.description, ""]
    n = len(rows)
    missing = (total - n - len(infrastructure)) if total is not None else 0
    lines += [f"Study file `{study.path}`; {n} case(s) in `kpis.csv`"
              + (f" (and {len(infrastructure)} that failed for infrastructure reasons)"
                 if infrastructure else "")
              + (f", {missing} not run yet (interrupted: rerun the same command to finish)"
                 if missing > 0 else "")
              + ". Written by `auv-cosim study` from `kpis.csv` (docs/studies.md); every KPI "
              "is taken at every communication point. KPI cells: median [q1, q3] over the "
              "completed cases (with their number, k/n of all cases, when some cases failed "
              "or have no value).", ""]
    if infrastructure:
        lines += [f"**{len(infrastructure)} case(s) failed for infrastructure reasons** (a "
                  "full disk, a killed worker process, a lost scheduler; see the end of this "
                  "report): they are not results and are left out of every table and figure; "
                  "rerun the same command to run them again.", ""]
    tail = _infrastructure_section(infrastructure)
    if not rows:
        _write_text(out / "report.md", "\n".join(lines + ["No finished case yet.", ""] + tail))
        return [out / "report.md"]
    lines += ["## Success rate (verdict `tracked`)", ""]
    body = [[s] + [_success(groups.get((c, s), [])) for c in controllers] for s in scenarios]
    body.append(["**all**"] + [_success([r for r in rows if r.get("controller") == c])
                               for c in controllers])
    lines += _table(["scenario"] + [f"`{c}`" for c in controllers], body) + [""]
    lines += ["## Verdicts", ""]
    seen = [v for v in VERDICT_ORDER if any(r.get("verdict") == v for r in rows)]
    body = []
    for c in controllers:
        mine = [r for r in rows if r.get("controller") == c]
        cells = [str(sum(1 for r in mine if r.get("verdict") == v)) for v in seen]
        cells.append(str(sum(1 for r in mine if r.get("status") == "failed")))
        cells.append(str(sum(1 for r in mine if not r.get("verdict"))))
        body.append([f"`{c}`", str(len(mine))] + cells)
    lines += _table(["controller", "cases"] + seen + ["status failed", "no verdict"], body)
    lines += [""]
    figures = _figures(rows, controllers, scenarios, groups, out / "figures")
    if figures:
        lines += [f"![{p.stem}](figures/{p.name})" for p in figures] + [""]
    for col in MAIN_KPIS:
        lines += [f"## `{col.name}` [{col.unit}]: {col.meaning}", ""]
        body = [[s] + [_cell(groups.get((c, s), []), col.name) if groups.get((c, s)) else "-"
                       for c in controllers] for s in scenarios]
        lines += _table(["scenario"] + [f"`{c}`" for c in controllers], body) + [""]
    failed = [r for r in rows if r.get("status") == "failed" and not r.get("verdict")]
    if failed:
        lines += ["## Cases without a verdict", ""]
        lines += _table(["case", "controller", "scenario", "reason"],
                        [[r["case"], r.get("controller", ""), r.get("scenario", ""),
                          r.get("reason", "").replace("|", "/")] for r in failed]) + [""]
    _write_text(out / "report.md", "\n".join(lines + tail))
    return [out / "report.md", *figures]


def _infrastructure_section(rows: Sequence[Dict[str, str]]) -> List[str]:
    """The cases that failed for infrastructure reasons, with their reasons (#18 S5)."""
    if not rows:
        return []
    return (["## Cases that failed for infrastructure reasons (not results)", ""]
            + _table(["case", "controller", "scenario", "reason"],
                     [[r["case"], r.get("controller", ""), r.get("scenario", ""),
                       r.get("reason", "").replace("|", "/")] for r in rows]) + [""])


def _write_text(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file (issue #18 S5: none stays after a failure).

    Raises
    ------
    OutputWriteError
        Naming ``path`` and the reason; ``path`` is unchanged.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
        tmp.replace(path)
    except OSError as exc:
        _unlink(tmp)
        raise OutputWriteError(path, exc) from None


def _unlink(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def _figures(rows: Sequence[Dict[str, str]], controllers: List[str], scenarios: List[str],
             groups: Dict[Tuple[str, str], List[Dict[str, str]]], folder: Path) -> List[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputWriteError(folder, exc) from None
    paths: List[Path] = []
    # success rate
    labels = scenarios + ["all"]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(labels) * max(1, len(controllers)) / 2
                                        + 2.0), 4.0))
    width = 0.8 / max(1, len(controllers))
    for j, c in enumerate(controllers):
        rates, counts = [], []
        for s in labels:
            mine = ([r for r in rows if r.get("controller") == c] if s == "all"
                    else groups.get((c, s), []))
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
    paths.append(save_png(fig, folder / "success_rate.png"))
    by_name: Dict[str, Column] = {c.name: c for c in KPIS}
    for stem, (title, names) in FIGURE_GROUPS.items():
        fig, axes = plt.subplots(1, len(names), figsize=(max(4.0 * len(names), 7.0), 3.9),
                                 squeeze=False)
        for ax, name in zip(axes[0], names):
            col = by_name[name]
            mine = {c: [r for r in rows if r.get("controller") == c] for c in controllers}
            data = [_values(mine[c], name) for c in controllers]
            shown = [(c, d) for c, d in zip(controllers, data) if d]
            if shown:
                ax.boxplot([d for _, d in shown], showfliers=True)
                ax.set_xticks(range(1, len(shown) + 1))
                # how many cases each box has of the controller's cases: a box of 1 case of
                # 4 is not one of 4 of 4 (failed and unsettled cases have no value)
                ax.set_xticklabels([f"{c}\n({len(d)} of {len(mine[c])})" for c, d in shown],
                                   rotation=30, ha="right", fontsize=8)
                flat = [v for _, d in shown for v in d]
                if min(flat) > 0 and max(flat) / min(flat) > 100.0:
                    ax.set_yscale("log")
            else:
                ax.text(0.5, 0.5, "no values", ha="center", va="center",
                        transform=ax.transAxes)
            ax.set_title(f"{name} [{col.unit}]", fontsize=9)
        fig.suptitle(f"{title}, per controller\n(the cases with a value, of every scenario)",
                     fontsize=10)
        fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.9))  # room for the two-line title
        paths.append(save_png(fig, folder / f"box_{stem}.png"))
    return paths
