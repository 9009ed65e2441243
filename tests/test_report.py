"""The study report (issue #22): the score, the computed ranking and headline, the paired
differences with bootstrap intervals, the self-contained HTML.

Unit tier: the report is written from a kpis.csv made here (no FMU, no run). The browser test
and the kept trajectories of a real study are in tests/test_study.py (the smoke study).
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from orchestrator.study.analysis import bootstrap_ci, paired, rank
from orchestrator.study.columns import KPIS, columns
from orchestrator.study.model import Study
from orchestrator.study.report import write_report
from orchestrator.study.score import BENCHMARK, ObjectiveError, case_score, objective_from_table

FACTORS = ["scenario", "controller", "seed"]


def _row(scenario: str, controller: str, seed: str, iae: float, verdict: str = "tracked",
         status: str = "completed") -> dict:
    row = {h: "" for h in columns(FACTORS)}
    row.update(case=f"{scenario}-{controller}-{seed}", scenario=scenario, controller=controller,
               seed=seed, duration="100.0", status=status, verdict=verdict,
               iae_delta=repr(iae), iae_alpha="0.1", iae_beta="0.1", energy_tau_u="1000.0",
               time_out_of_band="0.0", settling_time="10.0")
    return row


def _write(folder: Path, rows: list) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "kpis.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns(FACTORS), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return folder


def _study(reference: str = "a") -> Study:
    s = Study("synthetic", Path("synthetic.toml"), "", [], "synthetic.toml:1")
    s.reference = reference
    return s


def _rows() -> list:
    # two controllers, a deterministic scenario (one case each) and a noisy one (4 seeds)
    rows = [_row("calm", "a", "", 1.0), _row("calm", "b", "", 1.2)]
    for seed, (ia, ib) in enumerate([(2.0, 2.5), (2.1, 2.4), (1.9, 2.6), (2.0, 2.3)], 1):
        rows += [_row("noisy", "a", str(seed), ia), _row("noisy", "b", str(seed), ib)]
    return rows


def test_the_benchmark_score_of_a_row():
    row = _row("calm", "a", "", 1.0)
    # 1.0 / (0.05 * 100) + 2 * 0.1 / (0.01 * 100) + 0.1 * 1000 / (1e4 * 100): exact arithmetic
    expected = 1.0 / 5.0 + 0.2 / 1.0 + 0.1 * 1000.0 / 1e6
    assert case_score(row) == pytest.approx(expected, rel=1e-12)  # rounding only
    assert case_score(dict(row, verdict="not settled")) == pytest.approx(expected + 100.0,
                                                                         rel=1e-12)
    assert case_score(dict(row, verdict="recovered")) == pytest.approx(expected, rel=1e-12)
    # never inside the band: the share out of the band counts as the whole run
    assert case_score(dict(row, time_out_of_band="")) == pytest.approx(expected + 10.0,
                                                                       rel=1e-12)
    assert case_score(dict(row, status="infrastructure")) is None  # not a result


def test_objective_tables_are_checked():
    custom = objective_from_table({"terms": [{"kpi": "settling_time", "weight": 2.0}],
                                   "penalty": 5.0})
    assert case_score(_row("calm", "a", "", 1.0), custom) == pytest.approx(20.0, rel=1e-12)
    assert objective_from_table(None) is BENCHMARK
    with pytest.raises(ObjectiveError, match="did you mean 'settling_time'"):
        objective_from_table({"terms": [{"kpi": "setling_time"}]})
    with pytest.raises(ObjectiveError, match="scale = 0"):
        objective_from_table({"terms": [{"kpi": "iae_delta", "scale": 0}]})
    with pytest.raises(ObjectiveError, match="unknown key 'weights'"):
        objective_from_table({"weights": 1})


def test_changing_one_kpi_changes_the_ranking(tmp_path):
    rows = _rows()
    out = _write(tmp_path / "s", rows)
    write_report(_study(), out)
    md = (out / "report.md").read_text()
    assert "**`a` ranks first overall**" in md
    assert re.search(r"^\| calm \| \*\*1\*\* \(", md, re.M), md   # a first in calm
    # one cell: the IAE of a's only case in calm, made worse than b's
    for r in rows:
        if r["case"] == "calm-a-":
            r["iae_delta"] = "50.0"
    _write(out, rows)
    write_report(_study(), out)
    md2 = (out / "report.md").read_text()
    assert re.search(r"^\| calm \| 2 \(", md2, re.M), md2          # now second in calm
    # overall: a and b first once each (mean rank 1.5); the tie goes to the mean score
    ranking = rank(rows, ["a", "b"], ["calm", "noisy"])
    assert [c for c, *_ in ranking.overall] == ["b", "a"]
    assert "**`b` ranks first overall**" in md2
    assert md2 != md


def test_a_failed_case_is_counted_not_dropped(tmp_path):
    rows = _rows()
    rows[0] = _row("calm", "a", "", 0.5, verdict="singular", status="failed")
    ranking = rank(rows, ["a", "b"], ["calm", "noisy"])
    assert ranking.by_scenario["calm"]["a"][0] == 2  # the penalty counts in the mean
    out = _write(tmp_path / "s", rows)
    paths = write_report(_study(), out)
    md = (out / "report.md").read_text()
    assert "| calm | `a` | singular | 1 |" in md     # the reasons table counts it
    assert (out / "figures" / "kpi_settling_time.png") in paths


def test_paired_differences_and_bootstrap_intervals():
    rows = _rows()
    pairs = {p.scenario: p for p in paired(rows, "a", ["a", "b"], ["calm", "noisy"], FACTORS,
                                           "iae_delta")}
    assert pairs["calm"].n == 1 and pairs["calm"].ci is None  # one pair: no interval
    assert pairs["calm"].mean == pytest.approx(0.2, rel=1e-12)
    noisy = pairs["noisy"]
    assert noisy.n == noisy.of == 4
    assert noisy.mean == pytest.approx((0.5 + 0.3 + 0.7 + 0.3) / 4, rel=1e-12)
    lo, hi = noisy.ci
    # a percentile interval of resampled means lies within the range of the differences (to
    # 1e-12: 2.4 - 2.1 is 0.29999999999999982 in binary floating point)
    assert 0.3 - 1e-12 <= lo <= noisy.mean <= hi <= 0.7 + 1e-12
    # seeded by the scenario, controller and KPI: the report gives the same interval each time
    diffs = [2.5 - 2.0, 2.4 - 2.1, 2.6 - 1.9, 2.3 - 2.0]
    assert bootstrap_ci(diffs, ("noisy", "b", "iae_delta")) == (lo, hi)
    assert bootstrap_ci(diffs[:1], ("noisy", "b", "iae_delta")) is None
    # unpaired seeds do not pair
    odd = rows + [_row("noisy", "b", "9", 9.0)]
    p = next(p for p in paired(odd, "a", ["a", "b"], ["noisy"], FACTORS) if p.controller == "b")
    assert p.of == 4


def test_html_report_is_self_contained(tmp_path):
    out = _write(tmp_path / "s", _rows())
    paths = write_report(_study(), out)
    html = (out / "report.html").read_text()
    pngs = [p for p in paths if p.suffix == ".png"]
    assert pngs and html.count('src="data:image/png;base64,') == len(pngs)
    assert "<script" not in html and "http://" not in html and "https://" not in html
    assert "ranks first overall" in html
    every = {c.name for c in KPIS}
    assert "iae_delta" in every  # the columns the synthetic rows fill are KPIs


def test_a_trace_is_thinned_to_at_most_max_points_and_keeps_the_end(tmp_path):
    from orchestrator.study.traces import TRACE_COLUMNS, read_trace, trace_from_results, write_trace

    n = 4001  # 40 s at h = 0.01 s
    with open(tmp_path / "results.csv", "w") as fh:
        fh.write(",".join(TRACE_COLUMNS + ("plant.u",)) + "\n")
        for k in range(n):
            fh.write(",".join([repr(0.01 * k)] + ["1.5"] * len(TRACE_COLUMNS)) + "\n")
    trace = trace_from_results(tmp_path, max_points=1500)
    assert set(trace) == set(TRACE_COLUMNS)  # only the trace's columns
    t = trace["time"]
    assert len(t) <= 1500 + 1 and t[0] == 0.0 and t[-1] == pytest.approx(40.0, abs=1e-9)
    assert t[1] == pytest.approx(0.03, abs=1e-12)  # every 3rd row: ceil(4001 / 1500) = 3
    back = read_trace(write_trace(tmp_path / "traces" / "x.csv", trace))
    assert list(back["time"]) == t  # written exactly (repr)
