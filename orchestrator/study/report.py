"""The study's report: DIR/report.md, DIR/report.html and DIR/figures/, from DIR/kpis.csv.

One report (:class:`~orchestrator.study.doc.Doc`), rendered as Markdown and as a
self-contained HTML file (figures embedded, no script: it opens offline). Its sections, in
order (issue #22):

* the **headline** and the **ranking** (per scenario and overall, by the stated rule
  :data:`~orchestrator.study.analysis.RANK_RULE` on the declared score
  :data:`~orchestrator.study.score.BENCHMARK`), computed, never written by hand;
* the **paired differences** against the reference controller (the study's ``reference``,
  default its first controller) with bootstrap intervals over the paired seeds;
* the success rate and verdicts per controller (share of cases whose verdict is ``tracked``);
* **per-scenario figures** of the score and the main KPIs (every case a point; the cases
  without a value counted and marked), and the **trajectories** of each scenario's
  representative case (:mod:`orchestrator.study.traces`);
* for each main KPI (:data:`columns.MAIN_KPIS`) the median and interquartile range [q1, q3]
  (numpy's linear percentiles) per controller x scenario over the completed cases with a value
  (their number k/n when some are left out);
* **why cases were not tracked** (the verdicts' reasons), the **controllers' definitions**
  (``controllers.json``) and the **scenarios**.

Infrastructure failures (issue #18 S5, status ``infrastructure``: a full disk, a killed worker,
a lost scheduler) are not results: they are left out of every count and statistic; the report
says how many cases failed that way and lists them with their reasons. Each file is written
through a temporary file and renamed; a write that fails raises
:class:`~orchestrator.core.output.OutputWriteError` naming the file, and no temporary file stays.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from orchestrator.core.output import OutputWriteError, write_text_atomic
from orchestrator.core.reading import json_or_none
from orchestrator.study import figures as figs
from orchestrator.study.analysis import RANK_RULE, Pair, Ranking, headline, paired, rank
from orchestrator.study.columns import INFRASTRUCTURE, KPIS, MAIN_KPIS, Column, read_rows
from orchestrator.study.doc import Details, Doc, Figure, Heading, Paragraph, Table
from orchestrator.study.model import Study
from orchestrator.study.score import BENCHMARK, Objective, case_score
from orchestrator.study.traces import TRACES, read_trace

__all__ = ["PER_SCENARIO", "group_rows", "not_applicable", "quartiles", "write_report",
           "FIGURE_GROUPS"]

VERDICT_ORDER = ("tracked", "recovered", "not settled", "collided", "lost", "diverged",
                 "singular", "interrupted", "infrastructure")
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
#: The per-scenario figures (``figures/kpi_<name>.png``): the score and one KPI of each group.
PER_SCENARIO = ("score", "settling_time", "max_after_settling_delta", "iae_delta",
                "energy_tau_u", "tv_tau_q", "at_limit_tau_u", "min_range")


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


def not_applicable(rows: Sequence[Dict[str, str]], column: Optional[Column]) -> int:
    """How many of ``rows`` the KPI does not apply to (an empty cell of such a column).

    A column that declares :attr:`~orchestrator.study.columns.Column.not_applicable` (the
    share of time at an actuator limit, for a vehicle without a limit) has an empty cell when
    it cannot apply: that is not a missing value, and the report shows it apart ("n/a").
    """
    if column is None or not column.not_applicable:
        return 0
    return sum(1 for r in rows if r.get(column.name, "") in ("", None))


def _cell(rows: Sequence[Dict[str, str]], column: Column) -> str:
    values = _values(rows, column.name)
    na = not_applicable(rows, column)
    if not values:
        return "n/a" if na and na == len(rows) else "-"
    if len(values) == 1:
        text = _g(values[0])
    else:
        q1, med, q3 = quartiles(values)
        text = f"{_g(med)} [{_g(q1)}, {_g(q3)}]"
    if len(values) == len(rows):
        return text
    return f"{text} ({len(values)}/{len(rows)}" + (f", {na} n/a)" if na else ")")


def _success(rows: Sequence[Dict[str, str]]) -> str:
    if not rows:
        return "-"
    k = sum(1 for r in rows if r.get("verdict") == "tracked")
    return f"{k}/{len(rows)} ({100.0 * k / len(rows):.0f} %)"


def _read_json(path: Path) -> Dict[str, Any]:
    data = json_or_none(Path(path))
    return data if isinstance(data, dict) else {}


def _ordered(found: List[str], wanted: Optional[List[str]]) -> List[str]:
    if wanted is None:
        return found
    return [x for x in wanted if x in found] + [x for x in found if x not in wanted]


def write_report(study: Study, out: Path, total: Optional[int] = None,
                 order: Optional[Tuple[List[str], List[str]]] = None,
                 objective: Objective = BENCHMARK) -> List[Path]:
    """Write ``out/report.md``, ``out/report.html`` and ``out/figures/*.png``; their paths.

    Everything comes from the files of the study folder: ``kpis.csv``, ``study.json`` (the
    scenarios, the representative cases, the reference), ``controllers.json`` and
    ``traces/``; so a changed KPI in kpis.csv gives a changed report.

    Parameters
    ----------
    study : Study
        The study (its name, description, file, reference controller, factor columns).
    out : Path
        The study's folder.
    total : int, optional
        The number of cases of the study (to say how many are missing).
    order : (controllers, scenarios), optional
        The study's order (default: as they appear in the rows).
    objective : Objective
        The score that ranks (default :data:`~orchestrator.study.score.BENCHMARK`).

    Raises
    ------
    OutputWriteError
        A file could not be written (names it).
    """
    out = Path(out)
    every = read_rows(out / "kpis.csv")
    rows = [r for r in every if r.get("status") != INFRASTRUCTURE]  # results only (#18 S5)
    infrastructure = [r for r in every if r.get("status") == INFRASTRUCTURE]
    controllers, scenarios, groups = group_rows(rows)
    if order is not None:
        controllers = _ordered(controllers, order[0])
        scenarios = _ordered(scenarios, order[1])
    meta = _read_json(out / "study.json")
    doc = Doc(f"Study `{study.name}`")
    if study.description:
        doc.add(Paragraph(study.description))
    n = len(rows)
    missing = (total - n - len(infrastructure)) if total is not None else 0
    doc.add(Paragraph(
        f"Study file `{study.path}`; {n} case(s) in `kpis.csv`"
        + (f" (and {len(infrastructure)} that failed for infrastructure reasons)"
           if infrastructure else "")
        + (f", {missing} not run yet (interrupted: rerun the same command to finish)"
           if missing > 0 else "")
        + ". Written by `auv-cosim study` from `kpis.csv` (docs/studies.md); every KPI is "
        "taken at every communication point. KPI cells: median [q1, q3] over the completed "
        "cases (with their number, k/n of all cases, when some cases failed or have no "
        "value)."))
    if infrastructure:
        doc.add(Paragraph(
            f"**{len(infrastructure)} case(s) failed for infrastructure reasons** (a full "
            "disk, a killed worker process, a lost scheduler; see the end of this report): "
            "they are not results and are left out of every table and figure; rerun the same "
            "command to run them again."))
    if not rows:
        doc.add(Paragraph("No finished case yet."))
        _infrastructure_blocks(doc, infrastructure)
        return _write(doc, out, [])
    folder = out / "figures"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputWriteError(folder, exc) from None
    for old in folder.glob("box_*.png"):  # the pooled box plots of earlier reports (#22)
        _unlink(old)
    reference = study.reference or meta.get("reference") or controllers[0]
    if reference not in controllers:
        reference = controllers[0]
    factor_columns = meta.get("factor_columns") or study.factor_columns()
    ranking = rank(rows, controllers, scenarios, objective)
    from orchestrator.study.analysis import write_ranking  # the ranking table as a CSV (#32)

    write_ranking(out / "ranking.csv", ranking)
    pairs = paired(rows, reference, controllers, scenarios, factor_columns, "score", objective)
    figures: List[Path] = []
    _headline_blocks(doc, rows, ranking, pairs, reference, objective)
    _ranking_blocks(doc, ranking, objective)
    _paired_blocks(doc, rows, ranking, pairs, reference, factor_columns, objective, folder,
                   figures)
    _success_blocks(doc, rows, controllers, scenarios, groups, folder, figures)
    _per_scenario_blocks(doc, rows, controllers, scenarios, groups, objective, folder, figures)
    _trajectory_blocks(doc, out, meta, rows, controllers, scenarios, folder, figures)
    for col in MAIN_KPIS:
        doc.add(Heading(2, f"`{col.name}` [{col.si}]: {col.meaning}"))
        body = [[s] + [_cell(groups.get((c, s), []), col) if groups.get((c, s)) else "-"
                       for c in controllers] for s in scenarios]
        doc.add(Table(["scenario"] + [f"`{c}`" for c in controllers], body))
    _reason_blocks(doc, rows, factor_columns)
    _controller_blocks(doc, out, controllers)
    _scenario_blocks(doc, meta, scenarios, groups, controllers)
    failed = [r for r in rows if r.get("status") == "failed" and not r.get("verdict")]
    if failed:
        doc.add(Heading(2, "Cases without a verdict"),
                Table(["case", "controller", "scenario", "reason"],
                      [[r["case"], r.get("controller", ""), r.get("scenario", ""),
                        r.get("reason", "")] for r in failed]))
    _infrastructure_blocks(doc, infrastructure)
    return _write(doc, out, figures)


def _write(doc: Doc, out: Path, figures: List[Path]) -> List[Path]:
    write_text_atomic(out / "report.md", doc.markdown(out))
    write_text_atomic(out / "report.html", doc.html())
    return [out / "report.md", out / "report.html", *figures]


def _headline_blocks(doc: Doc, rows: Sequence[Dict[str, str]], ranking: Ranking,
                     pairs: Sequence[Pair], reference: str, objective: Objective) -> None:
    doc.add(Heading(2, "Headline"))
    doc.add(Paragraph(" ".join(headline(ranking, pairs, reference, objective))))
    capped = sum(1 for r in rows if case_score(r, objective) == objective.cap)
    cap = (" The cap (orchestrator/study/score.py, SCORE_CAP_FACTOR) keeps one run that blew "
           "up from "
           "swamping every mean it enters: a case at the cap has failed by ten penalties, and "
           "a larger number would say nothing more. "
           + (f"{capped} case(s) of this study reach it." if capped else
              "No case of this study reaches it.")) if math.isfinite(objective.cap) else ""
    doc.add(Paragraph(f"Score of a case (lower is better): {objective.text()}, with T the "
                      f"case's duration [s] ({objective.description}; docs/studies.md, "
                      f"'The report').{cap}"))


def _ranking_blocks(doc: Doc, ranking: Ranking, objective: Objective) -> None:
    ok = " or ".join(objective.ok)
    doc.add(Heading(2, "Ranking"), Paragraph(f"Rule: {RANK_RULE}."))
    wins = ranking.winners()
    body = []
    for i, (c, mean_rank, mean_score, k, n) in enumerate(ranking.overall, 1):
        first = sum(1 for s in ranking.scenarios if c in wins.get(s, []))
        body.append([str(i), f"`{c}`", f"{mean_rank:.2f}", f"{first} of "
                     f"{len(ranking.scenarios)}", f"{k} of {n}", _g(mean_score)])
    doc.add(Table(["rank", "controller", "mean rank", "first in", f"cases {ok}",
                   "mean score"], body))
    body = []
    for s in ranking.scenarios:
        cells = ranking.by_scenario.get(s, {})
        row = [s]
        for c in ranking.controllers:
            v = cells.get(c)
            if v is None:
                row.append("-")
                continue
            r, mean, k, n = v
            extra = f", {k} of {n} scored" if k != n else ""
            row.append(("**1**" if r == 1 else str(r))
                       + (f" ({_g(mean)}{extra})" if k else " (no result)"))
        body.append(row)
    doc.add(Paragraph("Per scenario: the rank, and the mean score over the scenario's cases in "
                      "brackets."),
            Table(["scenario"] + [f"`{c}`" for c in ranking.controllers], body))


def _paired_blocks(doc: Doc, rows: Sequence[Dict[str, str]], ranking: Ranking,
                   pairs: Sequence[Pair], reference: str, factor_columns: Sequence[str],
                   objective: Objective, folder: Path, figures: List[Path]) -> None:
    from orchestrator.study.analysis import BOOTSTRAP, CONFIDENCE

    others = [c for c in ranking.controllers if c != reference]
    doc.add(Heading(2, f"Paired differences against `{reference}`"))
    if not others:
        doc.add(Paragraph("One controller only: nothing to compare."))
        return
    doc.add(Paragraph(
        f"Each case of a controller is paired with the case of `{reference}` that has the "
        "same other factors (scenario, grid values, Monte Carlo sample, noise seed). Cells: "
        f"the mean difference (controller - `{reference}`; negative: lower than the "
        f"reference) and its {100 * CONFIDENCE:.0f} % percentile bootstrap interval over the "
        f"pairs ({BOOTSTRAP} resamples, seeded), with the number of pairs; one pair (a "
        "deterministic scenario) gives the difference alone. The score counts every result; "
        "the KPIs only the pairs completed with a value on both sides."))
    settle = paired(rows, reference, ranking.controllers, ranking.scenarios, factor_columns,
                    "settling_time", objective)
    iae = paired(rows, reference, ranking.controllers, ranking.scenarios, factor_columns,
                 "iae_delta", objective)
    by_name = {c.name: c for c in KPIS}
    for title, table in (("score", pairs), (f"settling_time [{by_name['settling_time'].si}]",
                                            settle),
                         (f"iae_delta [{by_name['iae_delta'].si}]", iae)):
        body = []
        for s in ranking.scenarios:
            row = [s]
            for c in others:
                p = next((p for p in table if p.scenario == s and p.controller == c), None)
                row.append(p.text if p is not None else "-")
            body.append(row)
        doc.add(Paragraph(f"**{title}**"),
                Table(["scenario"] + [f"`{c}` - `{reference}`" for c in others], body))
    path = figs.paired_figure(pairs, reference, ranking.controllers, ranking.scenarios,
                              folder / f"paired_{figs.safe_stem(reference)}.png",
                              cap=objective.cap)
    figures.append(path)
    doc.add(Figure(path, f"paired score differences against {reference}"))


def _success_blocks(doc: Doc, rows: Sequence[Dict[str, str]], controllers: List[str],
                    scenarios: List[str], groups: Dict[Tuple[str, str], List[Dict[str, str]]],
                    folder: Path, figures: List[Path]) -> None:
    doc.add(Heading(2, "Success rate (verdict `tracked`)"))
    body = [[s] + [_success(groups.get((c, s), [])) for c in controllers] for s in scenarios]
    body.append(["**all**"] + [_success([r for r in rows if r.get("controller") == c])
                               for c in controllers])
    doc.add(Table(["scenario"] + [f"`{c}`" for c in controllers], body))
    doc.add(Heading(2, "Verdicts"))
    seen = [v for v in VERDICT_ORDER if any(r.get("verdict") == v for r in rows)]
    body = []
    for c in controllers:
        mine = [r for r in rows if r.get("controller") == c]
        cells = [str(sum(1 for r in mine if r.get("verdict") == v)) for v in seen]
        cells.append(str(sum(1 for r in mine if r.get("status") == "failed")))
        cells.append(str(sum(1 for r in mine if not r.get("verdict"))))
        body.append([f"`{c}`", str(len(mine))] + cells)
    doc.add(Table(["controller", "cases"] + seen + ["status failed", "no verdict"], body))
    path = figs.success_figure(rows, controllers, scenarios, folder / "success_rate.png")
    figures.append(path)
    doc.add(Figure(path, "success_rate"))


def _per_scenario_blocks(doc: Doc, rows: Sequence[Dict[str, str]], controllers: List[str],
                         scenarios: List[str],
                         groups: Dict[Tuple[str, str], List[Dict[str, str]]],
                         objective: Objective, folder: Path, figures: List[Path]) -> None:
    by_name = {c.name: c for c in KPIS}
    doc.add(Heading(2, "Per scenario"), Paragraph(
        "One figure per KPI: one panel per scenario on one y scale (the same KPI, compared "
        "across scenarios at a glance), one column per controller, each case a point (a box "
        "over them from 5 cases on). A red x at the top of a panel counts the cases of that "
        "controller without a value (a failed run, a run that never settled); a grey n/a marks "
        "the cases the KPI does not apply to (e.g. the time at the actuator limit of a vehicle "
        "without a limit); the tick label says k of n. The score has a value for every result, "
        "capped (a dashed line at the cap)."))
    for name in PER_SCENARIO:
        col = by_name.get(name)
        values: Dict[Tuple[str, str], Tuple[List[float], int, int]] = {}
        for (c, s), mine in groups.items():
            if name == "score":
                vs = [x for x in (case_score(r, objective) for r in mine) if x is not None]
            else:
                vs = _values(mine, name)
            values[(s, c)] = (vs, len(mine), not_applicable(mine, col))
        title, unit = (("score", "1") if col is None else (name, col.si))
        path = figs.kpi_figure(values, controllers, scenarios, title, unit,
                               folder / f"kpi_{name}.png",
                               cap=objective.cap if name == "score" else None,
                               not_applicable=col.not_applicable if col is not None else "")
        figures.append(path)
        doc.add(Figure(path, f"{title} per scenario"))


def _trajectory_blocks(doc: Doc, out: Path, meta: Dict[str, Any],
                       rows: Sequence[Dict[str, str]], controllers: List[str],
                       scenarios: List[str], folder: Path, figures: List[Path]) -> None:
    reps = {(r.get("scenario"), r.get("controller")): r.get("case")
            for r in meta.get("representatives") or [] if isinstance(r, dict)}
    if not reps:
        return
    ctrl = _read_json(out / "controllers.json").get("controllers") or {}
    by_case = {r["case"]: r for r in rows}
    doc.add(Heading(2, "Trajectories: one representative case per scenario"), Paragraph(
        "For each scenario, the first case of each controller in the study's order (the first "
        "grid value, sample and noise seed: the same situation for every controller), kept by "
        "the study in `traces/<case>.csv` (thinned to at most 1500 points). Legend: the "
        "case's verdict."))
    infos = meta.get("scenarios") or {}
    for s in scenarios:
        traces: Dict[str, Any] = {}
        verdicts: Dict[str, str] = {}
        delta_0: Dict[str, float] = {}
        for c in controllers:
            cid = reps.get((s, c))
            if cid is None:
                continue
            traces[c] = read_trace(out / TRACES / f"{cid}.csv")
            row = by_case.get(cid, {})
            verdicts[c] = row.get("verdict") or row.get("status") or "not run"
            params = ((ctrl.get(c) or {}).get("by_scenario") or {}).get(s) or {}
            delta_0[c] = float(params.get("delta_0", 4.0))  # the FMUs' default stand-off
        if not traces or all(t is None for t in traces.values()):
            doc.add(Paragraph(f"{s}: no trace kept yet."))
            continue
        band = tuple((infos.get(s) or {}).get("band") or (0.05, 0.01, 0.01))
        path = figs.trajectory_figure(s, traces, verdicts, delta_0, band,  # type: ignore
                                      folder / f"trajectory_{figs.safe_stem(s)}.png")
        figures.append(path)
        doc.add(Figure(path, f"{s}: trajectories and errors"))


def _reason_blocks(doc: Doc, rows: Sequence[Dict[str, str]],
                   factor_columns: Sequence[str]) -> None:
    """The reasons of the cases that were not tracked, grouped (count, an example case)."""
    others = [r for r in rows if r.get("verdict") != "tracked"]
    doc.add(Heading(2, "Why cases were not tracked"))
    if not others:
        doc.add(Paragraph("Every case was tracked."))
        return
    grouped: Dict[Tuple[str, str, str, str], List[Dict[str, str]]] = {}
    for r in others:
        key = (r.get("scenario", ""), r.get("controller", ""), r.get("verdict") or
               r.get("status", ""), r.get("reason", ""))
        grouped.setdefault(key, []).append(r)
    body = [[s, f"`{c}`", v, str(len(g)), g[0]["case"], reason]
            for (s, c, v, reason), g in grouped.items()]
    doc.add(Paragraph("Every case whose verdict is not `tracked`, grouped by scenario, "
                      "controller, verdict and the verdict's reason (docs/verdicts.md)."),
            Table(["scenario", "controller", "verdict", "cases", "e.g. case", "reason"], body))


def _controller_blocks(doc: Doc, out: Path, controllers: List[str]) -> None:
    table = _read_json(out / "controllers.json").get("controllers") or {}
    doc.add(Heading(2, "Controllers"))
    if not table:
        doc.add(Paragraph("(no controllers.json in the folder)"))
        return
    doc.add(Paragraph("The study's definition of each controller; `controllers.json` holds "
                      "the parameter table each one runs with in every scenario. Below, the "
                      "parameters that are the same in every scenario, and those that vary."))
    body = []
    for c in controllers:
        e = table.get(c)
        if not e:
            continue
        inherit = e.get("inherit")
        body.append([f"`{c}`", f"`{e.get('fmu')}`", "default" if inherit is None else
                     str(inherit).lower(), ", ".join(e.get("carry") or []) or "-",
                     _params(e.get("parameters") or {}) or "-",
                     (e.get("fmu_sha256") or "")[:12]])
    doc.add(Table(["controller", "fmu", "inherit", "carry", "parameters (study)",
                   "FMU sha256"], body))
    for c in controllers:
        e = table.get(c) or {}
        by = e.get("by_scenario") or {}
        if not by:
            continue
        names = sorted({k for p in by.values() for k in p})
        same = {k: next(iter(by.values())).get(k) for k in names
                if len({json.dumps(p.get(k)) for p in by.values()}) == 1}
        vary = [k for k in names if k not in same]
        blocks: List[Any] = [Paragraph(f"Same in every scenario: {_params(same) or '-'}.")]
        if vary:
            blocks.append(Table(["scenario"] + [f"`{k}`" for k in vary],
                                [[s] + [_fmt(p.get(k)) for k in vary] for s, p in by.items()]))
        doc.add(Details(f"`{c}`: parameters as run", blocks))


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _params(p: Dict[str, Any]) -> str:
    return ", ".join(f"{k} = {_fmt(v)}" for k, v in p.items())


def _scenario_blocks(doc: Doc, meta: Dict[str, Any], scenarios: List[str],
                     groups: Dict[Tuple[str, str], List[Dict[str, str]]],
                     controllers: List[str]) -> None:
    infos = meta.get("scenarios") or {}
    doc.add(Heading(2, "Scenarios"))
    body = []
    for s in scenarios:
        i = infos.get(s) or {}
        n = sum(len(groups.get((c, s), [])) for c in controllers)
        dur = (f"{i['stop'] - i['start']:g}" if isinstance(i.get("stop"), (int, float))
               and isinstance(i.get("start"), (int, float)) else "-")
        body.append([s, i.get("description") or "-", dur, _fmt(i.get("step")), str(n),
                     f"`{i.get('file') or '-'}`"])
    doc.add(Table(["scenario", "what it tests", "duration [s]", "step [s]", "cases", "file"],
                  body))


def _infrastructure_blocks(doc: Doc, rows: Sequence[Dict[str, str]]) -> None:
    """The cases that failed for infrastructure reasons, with their reasons (#18 S5)."""
    if not rows:
        return
    doc.add(Heading(2, "Cases that failed for infrastructure reasons (not results)"),
            Table(["case", "controller", "scenario", "reason"],
                  [[r["case"], r.get("controller", ""), r.get("scenario", ""),
                    r.get("reason", "")] for r in rows]))


def _unlink(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass
