"""What the report concludes from kpis.csv: rankings, paired differences, the headline.

Everything here is computed from the rows (strings, as :func:`~orchestrator.study.columns.
read_rows` gives them) and the declared score (:mod:`orchestrator.study.score`), so changing one
KPI in kpis.csv and writing the report again changes the ranking it states.

The ranking rule (:data:`RANK_RULE`): in each scenario, the controllers are ranked by their
mean score over the scenario's cases (lower is better; a case that is not tracked nor
recovered carries the penalty, so a failure is never dropped from the mean); equal means (to
1e-9 relative) share a rank. Overall, by the mean of the per-scenario ranks (each scenario
counts once, however many seeds it has), ties broken by the mean score over all cases.

Paired differences (:func:`paired`): a case of controller C and one of the reference R are a
pair when every other factor is equal (scenario, grid values, Monte Carlo sample, seed: the
study pairs them by construction). Per scenario, the mean of d = x_C - x_R over the pairs and a
95 % percentile bootstrap interval (:data:`BOOTSTRAP` resamples of the pairs with replacement,
numpy's PCG64 seeded from the scenario and controller names, so the report is reproducible);
with one pair (a deterministic scenario) the difference alone.

Machine-readable (issue #32): :func:`annotate` writes each case's score and its controller's
rank in its scenario into the ``score`` and ``rank`` cells of kpis.csv, and
:func:`write_ranking` the overall ranking of the report as ``ranking.csv``
(:data:`RANKING_COLUMNS`), both from :func:`rank`, so that the files and the report agree.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from orchestrator.study.score import BENCHMARK, Objective, case_score

__all__ = ["BOOTSTRAP", "CONFIDENCE", "Pair", "RANKING_COLUMNS", "RANK_RULE", "Ranking",
           "annotate", "bootstrap_ci", "headline", "paired", "pair_key", "rank",
           "ranking_rows", "relative_margin", "write_ranking"]

BOOTSTRAP = 2000       # resamples of the pairs
CONFIDENCE = 0.95      # two-sided percentile interval
TIE = 1e-9             # relative: equal mean scores share a rank
RANK_RULE = ("in each scenario, by the mean score over its cases (lower is better; a case "
             "neither tracked nor recovered carries the penalty, so failures count); equal "
             "means share a rank. Overall: by the mean of the per-scenario ranks (each "
             "scenario counts once), ties broken by the mean score over all cases")
Row = Mapping[str, str]


@dataclass
class Ranking:
    """The ranks per scenario and overall (:func:`rank`)."""

    controllers: List[str]
    scenarios: List[str]
    #: scenario -> controller -> (rank, mean score, results, cases): results are the cases
    #: with a score (completed or failed runs), cases every row of that group
    by_scenario: Dict[str, Dict[str, Tuple[int, float, int, int]]]
    #: controllers in overall order: (controller, mean rank, mean score, successes, cases)
    overall: List[Tuple[str, float, float, int, int]]

    def winners(self) -> Dict[str, List[str]]:
        """Scenario -> the controllers ranked first there (several on a tie)."""
        return {s: [c for c, v in cells.items() if v[0] == 1]
                for s, cells in self.by_scenario.items()}


def _ranks(means: Dict[str, float]) -> Dict[str, int]:
    """Competition ranks (1, 1, 3, ...) of ``means`` (lower first; ties within :data:`TIE`)."""
    order = sorted(means, key=lambda c: means[c])
    out: Dict[str, int] = {}
    for i, c in enumerate(order):
        prev = order[i - 1] if i else None
        if prev is not None and math.isclose(means[c], means[prev], rel_tol=TIE, abs_tol=0.0):
            out[c] = out[prev]
        else:
            out[c] = i + 1
    return out


def rank(rows: Sequence[Row], controllers: Sequence[str], scenarios: Sequence[str],
         objective: Objective = BENCHMARK) -> Ranking:
    """Rank the controllers per scenario and overall by :data:`RANK_RULE`.

    A controller without any scored case in a scenario is ranked last there (after every
    controller with one), so a controller whose every case was lost to the infrastructure is not
    promoted.
    """
    by: Dict[str, Dict[str, Tuple[int, float, int, int]]] = {}
    success: Dict[str, int] = {c: 0 for c in controllers}
    count: Dict[str, int] = {c: 0 for c in controllers}
    all_scores: Dict[str, List[float]] = {c: [] for c in controllers}
    for s in scenarios:
        means: Dict[str, float] = {}
        sizes: Dict[str, Tuple[int, int]] = {}
        for c in controllers:
            mine = [r for r in rows if r.get("scenario") == s and r.get("controller") == c]
            scores = [x for x in (case_score(r, objective) for r in mine) if x is not None]
            success[c] += sum(1 for r in mine if r.get("verdict") in objective.ok)
            count[c] += len(mine)
            all_scores[c] += scores
            sizes[c] = (len(scores), len(mine))
            if scores:
                means[c] = sum(scores) / len(scores)
        ranks = _ranks(means)
        last = len(means) + 1
        by[s] = {c: (ranks.get(c, last), means.get(c, math.nan), *sizes[c])
                 for c in controllers if sizes[c][1]}
    mean_rank = {}
    for c in controllers:
        mine = [by[s][c][0] for s in scenarios if c in by[s]]
        mean_rank[c] = sum(mine) / len(mine) if mine else math.inf
    mean_all = {c: (sum(v) / len(v) if v else math.inf) for c, v in all_scores.items()}
    order = sorted(controllers, key=lambda c: (mean_rank[c], mean_all[c]))
    overall = [(c, mean_rank[c], mean_all[c], success[c], count[c]) for c in order]
    return Ranking(list(controllers), list(scenarios), by, overall)


#: The columns of ``ranking.csv``, one row per controller in the overall order (the report's
#: ranking table): its position, the mean score over all its cases, the mean of its
#: per-scenario ranks, the scenarios it ranks first in (of how many), its cases tracked or
#: recovered (the objective's ``ok``) and all its cases.
RANKING_COLUMNS = ("rank", "controller", "score", "mean_rank", "first_in", "scenarios", "ok",
                   "cases")


def ranking_rows(ranking: Ranking) -> List[Dict[str, object]]:
    """The rows of ``ranking.csv`` (:data:`RANKING_COLUMNS`), numbers as numbers."""
    wins = ranking.winners()
    rows: List[Dict[str, object]] = []
    for i, (c, mean_rank, mean_score, ok, n) in enumerate(ranking.overall, 1):
        first = sum(1 for s in ranking.scenarios if c in wins.get(s, []))
        rows.append({"rank": i, "controller": c,
                     "score": mean_score if math.isfinite(mean_score) else None,
                     "mean_rank": mean_rank if math.isfinite(mean_rank) else None,
                     "first_in": first, "scenarios": len(ranking.scenarios), "ok": ok,
                     "cases": n})
    return rows


def write_ranking(path: Path, ranking: Ranking) -> Path:
    """Write ``ranking.csv`` at ``path`` (atomically; numbers exact, empty: no value).

    Raises
    ------
    OutputWriteError
        The file could not be written (names it).
    """
    import csv
    import io

    from orchestrator.core.output import write_text_atomic
    from orchestrator.study.columns import fmt

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RANKING_COLUMNS)
    for row in ranking_rows(ranking):
        w.writerow([fmt(row[k]) for k in RANKING_COLUMNS])
    write_text_atomic(path, buf.getvalue())
    return path


def annotate(rows: Sequence[Dict[str, str]], objective: Objective = BENCHMARK) -> None:
    """Fill the ``score`` and ``rank`` cells of kpis.csv rows (strings), in place.

    ``score``: :func:`~orchestrator.study.score.case_score` (empty for a row that is no
    result); ``rank``: the rank of the row's controller in the row's scenario by
    :data:`RANK_RULE`, over the rows that are results (the report's per-scenario ranking;
    empty for an infrastructure row).
    """
    from orchestrator.study.columns import INFRASTRUCTURE, fmt

    results = [r for r in rows if r.get("status") != INFRASTRUCTURE]
    controllers = list(dict.fromkeys(r.get("controller", "") for r in results))
    scenarios = list(dict.fromkeys(r.get("scenario", "") for r in results))
    ranking = rank(results, controllers, scenarios, objective)
    for r in rows:
        r["score"] = fmt(case_score(r, objective))
        cell = (ranking.by_scenario.get(r.get("scenario", ""), {}).get(r.get("controller", ""))
                if r.get("status") != INFRASTRUCTURE else None)
        r["rank"] = str(cell[0]) if cell else ""


def pair_key(row: Row, factor_columns: Sequence[str]) -> Tuple[str, ...]:
    """The factors that pair two cases: every factor column but the controller."""
    return tuple(row.get(f, "") for f in factor_columns if f != "controller")


def _seed(*names: str) -> int:
    return int(hashlib.sha256("/".join(names).encode()).hexdigest()[:16], 16)


def bootstrap_ci(diffs: Sequence[float], seed_names: Sequence[str],
                 resamples: int = BOOTSTRAP, confidence: float = CONFIDENCE
                 ) -> Optional[Tuple[float, float]]:
    """A percentile bootstrap interval of the mean of ``diffs`` (None for fewer than 2)."""
    import numpy as np

    if len(diffs) < 2:
        return None
    rng = np.random.Generator(np.random.PCG64(_seed(*seed_names)))
    x = np.asarray(diffs, dtype=float)
    idx = rng.integers(0, len(x), size=(resamples, len(x)))
    means = x[idx].mean(axis=1)
    lo, hi = np.percentile(means, [50.0 * (1 - confidence), 50.0 * (1 + confidence)])
    return float(lo), float(hi)


@dataclass
class Pair:
    """The paired difference of one controller against the reference in one scenario."""

    scenario: str
    controller: str
    kpi: str
    n: int            # pairs with a value on both sides
    of: int           # pairs in all
    mean: Optional[float]
    ci: Optional[Tuple[float, float]]

    @property
    def text(self) -> str:
        """``-0.12 [-0.2, -0.05] (10 pairs)`` or ``-0.3 (1 pair)``; ``-`` without a pair."""
        if self.mean is None:
            return "-" if not self.of else f"- (0 of {self.of} pairs)"
        head = f"{self.mean:+.3g}"
        if self.ci is not None:
            head += f" [{self.ci[0]:+.3g}, {self.ci[1]:+.3g}]"
        n = f"{self.n} pair{'s' if self.n != 1 else ''}"
        return f"{head} ({n if self.n == self.of else f'{self.n} of {self.of} pairs'})"


def _value(row: Row, kpi: str, objective: Objective) -> Optional[float]:
    if kpi == "score":
        return case_score(row, objective)
    if row.get("status") != "completed":
        return None  # a failed run's KPIs stop at its failure: not comparable
    try:
        x = float(row.get(kpi, ""))
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def paired(rows: Sequence[Row], reference: str, controllers: Sequence[str],
           scenarios: Sequence[str], factor_columns: Sequence[str], kpi: str = "score",
           objective: Objective = BENCHMARK) -> List[Pair]:
    """Paired differences ``x_C - x_ref`` per scenario and controller (module notes).

    ``kpi`` is ``"score"`` (the declared score, every result counted) or a KPI column (the
    completed cases with a value on both sides of a pair; their number is given).
    """
    out: List[Pair] = []
    for s in scenarios:
        ref = {pair_key(r, factor_columns): r for r in rows
               if r.get("scenario") == s and r.get("controller") == reference}
        for c in controllers:
            if c == reference:
                continue
            mine = {pair_key(r, factor_columns): r for r in rows
                    if r.get("scenario") == s and r.get("controller") == c}
            keys = sorted(set(mine) & set(ref))
            diffs = []
            for k in keys:
                a, b = _value(mine[k], kpi, objective), _value(ref[k], kpi, objective)
                if a is not None and b is not None:
                    diffs.append(a - b)
            mean = sum(diffs) / len(diffs) if diffs else None
            out.append(Pair(s, c, kpi, len(diffs), len(keys), mean,
                            bootstrap_ci(diffs, (s, c, kpi))))
    return out


def relative_margin(ranking: Ranking, scenario: str) -> Optional[Tuple[str, str, float]]:
    """(winner, runner-up, how much lower the winner's mean score is, as a fraction)."""
    cells = ranking.by_scenario.get(scenario, {})
    order = sorted((v[1], c) for c, v in cells.items() if not math.isnan(v[1]))
    if len(order) < 2:
        return None
    (best, c1), (second, c2) = order[0], order[1]
    if second <= 0:
        return None
    return c1, c2, (second - best) / second


def headline(ranking: Ranking, pairs: Sequence[Pair], reference: Optional[str],
             objective: Objective = BENCHMARK) -> List[str]:
    """The report's headline: who ranks first overall, who wins where, by how much, how sure.

    Returns a few sentences (Markdown, with `code` for labels), each computed from the ranking
    and the paired differences of the score.
    """
    if not ranking.overall:
        return ["No finished case yet."]
    out: List[str] = []
    first = ranking.overall[0]
    n_s = len(ranking.scenarios)
    wins = ranking.winners()
    won: Dict[str, List[str]] = {c: [] for c in ranking.controllers}
    for s, cs in wins.items():
        for c in cs:
            won[c].append(s)
    ok = " or ".join(objective.ok)
    out.append(f"**`{first[0]}` ranks first overall**: mean rank {first[1]:.2f} over {n_s} "
               f"scenario{'s' if n_s != 1 else ''}, first in {len(won[first[0]])}, "
               f"{first[3]} of {first[4]} cases {ok}, mean score {first[2]:.3g}.")
    rest = [f"`{c}` (mean rank {m:.2f}, first in {len(won[c])}, {k} of {n} {ok})"
            for c, m, _, k, n in ranking.overall[1:]]
    if rest:
        out.append("Then " + ", ".join(rest) + ".")
    for c in ranking.controllers:
        if not won[c]:
            continue
        margins = [m[2] for m in (relative_margin(ranking, s) for s in won[c])
                   if m is not None and m[0] == c]
        where = ", ".join(won[c])
        how = (f" (mean score lower than the runner-up's by a median of "
               f"{100 * sorted(margins)[len(margins) // 2]:.0f} %)" if margins else "")
        out.append(f"`{c}` wins {where}{how}.")
    if reference is not None:
        for c in ranking.controllers:
            if c == reference:
                continue
            mine = [p for p in pairs if p.controller == c and p.kpi == "score"
                    and p.mean is not None]
            if not mine:
                continue
            better = [p for p in mine if p.mean < 0]
            sure_better = [p for p in mine if p.ci is not None and p.ci[1] < 0]
            sure_worse = [p for p in mine if p.ci is not None and p.ci[0] > 0]
            seeded = [p for p in mine if p.ci is not None]
            text = (f"Against the reference `{reference}`, `{c}` has the lower score in "
                    f"{len(better)} of {len(mine)} scenarios")
            if seeded:
                text += (f"; of the {len(seeded)} with several paired seeds, the 95 % "
                         f"interval is below zero in {len(sure_better)} and above in "
                         f"{len(sure_worse)}")
            out.append(text + ".")
    return out
