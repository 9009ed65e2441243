"""The per-case score of a study: a declared combination of its KPI columns (lower is better).

One definition serves the report's ranking (:mod:`orchestrator.study.analysis`) and the
tuner's objective (:mod:`orchestrator.study.tune`), so that "ranked first" and "tuned for"
mean the same number.

A case's score is

    score = sum_k w_k * term_k  +  penalty * [verdict not in ok]

with ``term_k = value_k / scale_k`` (divided once more by the case's duration T [s] when
``per_duration``; a term whose cell is empty, e.g. the time out of the band of a run that never
entered it, is ``missing_k``). The default, :data:`BENCHMARK`, is the score of the baselines'
tuning (docs/baselines.md, ``benchmarks/tune_baselines.py``) written with the study's KPIs:

    sum_j IAE_j / (T b_j)                      b = (0.05 m, 0.01 rad, 0.01 rad): the paper's band
    + 0.1 sum_i E_i / (T L_i^2)                 L = (100 N, 50 N m, 50 N m): the suite's limits
    + 10 time_out_of_band / T                   (never inside the band: 1)
    + 100 [verdict neither tracked nor recovered]

so a case that is not tracked costs 100, some 30 times a tracked case's score (about 3 on the
suite): the heavy penalty of issue #22. ``recovered`` counts as success: it is the best verdict
a fault scenario can give when the fault pushes the errors out of the band.

A case's score is **capped** at :data:`SCORE_CAP_FACTOR` times the penalty (1000 for the
benchmark; :attr:`Objective.cap`): a run that blew up (``singular``: IAE and energy of
10^7 and more up to its failure) would otherwise score 3.6e8 and swamp every mean it enters
(issue #32 row 8). At the cap a case has failed by ten penalties; a larger number says nothing
more about it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from orchestrator.core.errors import AuvCosimError

__all__ = ["BENCHMARK", "SCORE_CAP_FACTOR", "Objective", "ObjectiveError", "Term", "case_score",
           "mean_score", "objective_from_table"]

#: A case's score is at most this many times the objective's penalty (module notes): one
#: diverged run (a score of 3.6e8 uncapped) must not swamp the mean over a scenario's cases,
#: and ten penalties already say "failed badly". The report states it (docs/studies.md).
SCORE_CAP_FACTOR = 10.0


class ObjectiveError(AuvCosimError, ValueError):
    """An ``[objective]`` table that does not declare a usable score (names the key)."""


@dataclass(frozen=True)
class Term:
    """One term of the score: ``weight * value / scale`` (per second of run if ``per_duration``).

    Attributes
    ----------
    kpi : str
        A KPI column of kpis.csv (:data:`orchestrator.study.columns.KPIS`).
    weight : float
        Its weight (dimensionless).
    scale : float
        The value's unit of account, in the KPI's unit (times s when ``per_duration``).
    per_duration : bool
        Divide by the case's duration T [s] (an integral becomes a mean).
    missing : float
        The term's value (after scaling) when the cell is empty.
    """

    kpi: str
    weight: float = 1.0
    scale: float = 1.0
    per_duration: bool = False
    missing: float = 0.0


@dataclass(frozen=True)
class Objective:
    """A declared score: terms, a penalty and the verdicts that escape it."""

    name: str
    terms: Tuple[Term, ...]
    penalty: float = 100.0
    ok: Tuple[str, ...] = ("tracked", "recovered")
    description: str = ""
    extra: Dict[str, Any] = field(default_factory=dict)

    @property
    def cap(self) -> float:
        """The largest score of a case: :data:`SCORE_CAP_FACTOR` x the penalty (no penalty: inf)."""
        return SCORE_CAP_FACTOR * self.penalty if self.penalty > 0 else math.inf

    def text(self) -> str:
        """The formula in one line (for reports and best.toml), with its cap."""
        parts = []
        for t in self.terms:
            div = f"{t.scale:g}" + (" T" if t.per_duration else "")
            parts.append(f"{t.weight:g} {t.kpi} / ({div})")
        ok = " or ".join(self.ok)
        text = " + ".join(parts) + f" + {self.penalty:g} [verdict not {ok}]"
        if math.isfinite(self.cap):
            text += f", capped at {self.cap:g} ({SCORE_CAP_FACTOR:g} x the penalty)"
        return text


_BAND = (("delta", 0.05), ("alpha", 0.01), ("beta", 0.01))
_LIMITS = (("tau_u", 100.0), ("tau_q", 50.0), ("tau_r", 50.0))

#: The benchmark's score (module notes): the baselines' tuning score from the study's KPIs.
BENCHMARK = Objective(
    "benchmark",
    tuple([Term(f"iae_{e}", 1.0, b, True) for e, b in _BAND]
          + [Term(f"energy_{u}", 0.1, lim * lim, True) for u, lim in _LIMITS]
          + [Term("time_out_of_band", 10.0, 1.0, True, missing=1.0)]),
    penalty=100.0, ok=("tracked", "recovered"),
    description="the baselines' tuning score (docs/baselines.md) from the study's KPIs, with "
                "a penalty of 100 for a case neither tracked nor recovered")


def _cell(row: Mapping[str, Any], name: str) -> Optional[float]:
    value = row.get(name)
    if value in (None, ""):
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def case_score(row: Mapping[str, Any], objective: Objective = BENCHMARK) -> Optional[float]:
    """The score of one kpis.csv row (lower is better); None for a row that is no result.

    Parameters
    ----------
    row : mapping
        A kpis.csv row (strings, as :func:`~orchestrator.study.columns.read_rows` gives, or
        numbers); it needs ``duration`` [s] for the terms per duration.
    objective : Objective
        The declared score (default :data:`BENCHMARK`).

    Returns
    -------
    float or None
        At most ``objective.cap`` (:data:`SCORE_CAP_FACTOR`); None for an infrastructure row
        (not a result) or a row without a duration where a term needs it.
    """
    if row.get("status") not in ("completed", "failed"):
        return None
    duration = _cell(row, "duration")
    total = 0.0
    for t in objective.terms:
        value = _cell(row, t.kpi)
        if value is None:
            total += t.weight * t.missing
            continue
        if t.per_duration:
            if not duration or duration <= 0:
                return None
            value /= duration
        total += t.weight * value / t.scale
    if row.get("verdict") not in objective.ok:
        total += objective.penalty
    return min(total, objective.cap)


def mean_score(rows: Sequence[Mapping[str, Any]], objective: Objective = BENCHMARK
               ) -> Optional[float]:
    """The mean score over the rows that are results (None when there is none)."""
    scores = [s for s in (case_score(r, objective) for r in rows) if s is not None]
    return sum(scores) / len(scores) if scores else None


def _number(table: Mapping[str, Any], key: str, default: float, where: str,
            positive: bool = False) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or (positive and value <= 0):
        need = "a positive number" if positive else "a finite number"
        raise ObjectiveError(f"{where}: {key} = {value!r} must be {need}")
    return float(value)


def objective_from_table(table: Optional[Mapping[str, Any]], where: str = "[objective]"
                         ) -> Objective:
    """An :class:`Objective` from a TOML ``[objective]`` table (None: :data:`BENCHMARK`).

    Keys: ``terms`` (a list of ``{ kpi, weight, scale, per_duration, missing }``; default the
    benchmark's), ``penalty`` (default 100), ``ok`` (verdicts without the penalty; default
    ``["tracked", "recovered"]``).

    Raises
    ------
    ObjectiveError
        An unknown key, a KPI that kpis.csv does not have, a scale that is not positive.
    """
    from orchestrator.study.columns import KPIS

    if table is None:
        return BENCHMARK
    if not isinstance(table, Mapping):
        raise ObjectiveError(f"{where}: must be a table")
    extra = sorted(set(table) - {"terms", "penalty", "ok"})
    if extra:
        raise ObjectiveError(f"{where}: unknown key {extra[0]!r} (known: terms, penalty, ok)")
    names = {c.name for c in KPIS}
    terms: List[Term] = list(BENCHMARK.terms)
    if "terms" in table:
        raw = table["terms"]
        if not isinstance(raw, list) or not raw:
            raise ObjectiveError(f"{where}: terms must be a non-empty list of tables")
        terms = []
        for i, t in enumerate(raw, 1):
            w = f"{where} term {i}"
            if not isinstance(t, Mapping):
                raise ObjectiveError(f"{w}: must be a table {{ kpi = \"...\", ... }}")
            bad = sorted(set(t) - {"kpi", "weight", "scale", "per_duration", "missing"})
            if bad:
                raise ObjectiveError(f"{w}: unknown key {bad[0]!r} (known: kpi, weight, "
                                     "scale, per_duration, missing)")
            kpi = t.get("kpi")
            if kpi not in names:
                import difflib

                close = difflib.get_close_matches(str(kpi), sorted(names), n=3)
                hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
                raise ObjectiveError(f"{w}: kpi = {kpi!r} is not a KPI column of kpis.csv"
                                     f"{hint}")
            per = t.get("per_duration", False)
            if not isinstance(per, bool):
                raise ObjectiveError(f"{w}: per_duration = {per!r} must be true or false")
            terms.append(Term(kpi, _number(t, "weight", 1.0, w), _number(t, "scale", 1.0, w,
                                                                          positive=True),
                              per, _number(t, "missing", 0.0, w)))
    ok = table.get("ok", list(BENCHMARK.ok))
    if not isinstance(ok, list) or not all(isinstance(v, str) for v in ok):
        raise ObjectiveError(f"{where}: ok = {ok!r} must be a list of verdicts")
    custom = "terms" in table or "penalty" in table or "ok" in table
    return Objective("custom" if custom else "benchmark", tuple(terms),
                     _number(table, "penalty", BENCHMARK.penalty, where), tuple(ok),
                     "declared in the tune file" if custom else BENCHMARK.description)
