"""The master-overhead benchmark's pure helpers (benchmarks/master_overhead.py): its parts, ABBA.

The benchmark itself is run by hand (``python -m benchmarks.master_overhead``, minutes);
these check what its tables are made of, never a timing.
"""

from __future__ import annotations

import pytest

from benchmarks.master_overhead import PARTS, abba, group, markdown


def test_every_timer_falls_into_one_part():
    share = {"fmi set": 0.1, "fmi doStep": 0.05, "fmi get": 0.05, "fmi get (full rows)": 0.01,
             "adapters": 0.1, "components": 0.45, "master step": 0.05,
             "master initialize": 0.01, "run loop": 0.02, "CsvRecorder": 0.06,
             "MetricsObserver": 0.1}
    parts = group(share)
    assert set(parts) == set(PARTS)
    assert parts["fmi"] == pytest.approx(0.21) and parts["master"] == pytest.approx(0.08)
    assert sum(parts.values()) == pytest.approx(sum(share.values()))
    with pytest.raises(KeyError):
        group({"something else": 1.0})


def test_the_trees_alternate_abba():
    assert abba(4) == [("before", "after"), ("after", "before"), ("before", "after"),
                       ("after", "before")]


def test_the_page_names_the_load_and_the_ratio():
    runs = {"api": 100.0, "none": 70.0, "recorder": 80.0, "recorder+metrics": 90.0}
    parts = {"cpu_us": 90.0, "parts_us": {p: 15.0 for p in PARTS}}
    r = {"command": "python -m benchmarks.master_overhead", "when": "now", "machine": "x",
         "python": "3", "cpus": 2, "reps": 2, "stop_s": 60.0, "baseline": "abc",
         "head": "def", "load_1min": [1.0, 3.0],
         "us_per_step": {"before": runs, "after": {k: v / 2 for k, v in runs.items()}},
         "ratio_before_over_after": {k: 2.0 for k in runs},
         "breakdown": {"before": parts, "after": parts},
         "floor_us": {"do_nothing_9_calls": 12.0, "bridge_at_values": 10.0,
                      "per_call": {"fmi2DoStep": 1.0}},
         "results_identical": True}
    text = markdown(r)
    assert "1.00 ... 3.00" in text and "| 2.000 |" in text and "**True**" in text
