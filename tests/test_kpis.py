"""Streaming KPIs (orchestrator/auv/kpis.py) against hand-computed values on synthetic signals.

Tolerances: the hand-computed values are sums of a few exactly representable terms, so they
are compared to 1e-12 (round-off of a handful of additions); the random-signal cross-check
against a direct (list-based) computation allows 1e-9 relative, for the different order of
summation over 2000 terms.
"""

from __future__ import annotations

import math
import pickle
import random

import pytest

from orchestrator.auv.kpis import (
    ErrorStats,
    SignalStats,
    TrackingAccumulator,
    after_key,
    tracking_metrics,
)

TOL = 1e-12
BAND = (0.05, 0.01, 0.01)


def feed_errors(times, e0, e1=None, e2=None, band=BAND, after=60.0):
    stats = ErrorStats(band, after)
    zeros = [0.0] * len(times)
    for t, a, b, c in zip(times, e0, e1 or zeros, e2 or zeros):
        stats.update(t, a, b, c)
    return stats


# -- settling ------------------------------------------------------------------------------
def test_settling_is_the_last_entry_into_the_band():
    # inside at t = 1, 2; out at 3; inside again from t = 4 to the end
    s = feed_errors([0, 1, 2, 3, 4, 5], [1.0, 0.01, 0.02, 1.0, 0.03, 0.0]).summary()
    assert s["settling_time"] == 4
    assert s["last_exit_time"] == 3
    assert s["max_after_settling"] == {"delta_minus_delta0": 0.03, "alpha": 0.0, "beta": 0.0}


def test_any_of_the_three_errors_outside_means_outside():
    s = feed_errors([0, 1, 2], [0.0, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, -0.005]).summary()
    assert s["settling_time"] == 2 and s["last_exit_time"] == 1
    assert s["max_after_settling"]["beta"] == 0.005


def test_not_settled_when_the_last_sample_is_outside():
    stats = feed_errors([0, 1, 2], [0.0, 0.0, 0.2])
    s = stats.summary()
    assert s["settling_time"] is None and s["last_exit_time"] == 2
    assert set(s["max_after_settling"].values()) == {None}
    never = feed_errors([0, 1], [1.0, 1.0])
    assert never.summary()["settling_time"] is None and not never.ever_inside
    assert never.summary()["last_exit_time"] is None


def test_inside_from_the_start_settles_at_the_first_sample_and_band_edge_counts():
    s = feed_errors([2.0, 3.0], [0.05, -0.05]).summary()  # |e| <= band: inside
    assert s["settling_time"] == 2.0


def test_nan_error_counts_as_outside():
    s = feed_errors([0, 1, 2], [0.0, math.nan, 0.0]).summary()
    assert s["settling_time"] == 2 and s["last_exit_time"] == 1


# -- maxima after a time, integrals --------------------------------------------------------
def test_max_after_counts_samples_at_the_time_up_to_round_off():
    times = [59.0, 60.0 - 1e-12, 61.0]
    s = feed_errors(times, [5.0, 0.5, 0.1], after=60.0).summary()
    assert s["max_after_60s"]["delta_minus_delta0"] == 0.5
    short = feed_errors([0, 1], [1.0, 2.0], after=60.0).summary()
    assert short[after_key("max", 60.0)] == {"delta_minus_delta0": None, "alpha": None,
                                             "beta": None}


def test_iae_ise_itae_of_a_ramp():
    # e = 0, -1, -2 at t = 0, 1, 2 (sign ignored). Trapezoids:
    # IAE = (0+1)/2 + (1+2)/2 = 2; ISE = (0+1)/2 + (1+4)/2 = 3;
    # ITAE = (0*0 + 1*1)/2 + (1*1 + 2*2)/2 = 3
    s = feed_errors([0.0, 1.0, 2.0], [0.0, -1.0, -2.0]).summary()
    assert abs(s["iae"]["delta_minus_delta0"] - 2.0) < TOL
    assert abs(s["ise"]["delta_minus_delta0"] - 3.0) < TOL
    assert abs(s["itae"]["delta_minus_delta0"] - 3.0) < TOL
    # ITAE measures time from the first sample: the same ramp from t = 10 gives the same value
    s = feed_errors([10.0, 11.0, 12.0], [0.0, -1.0, -2.0]).summary()
    assert abs(s["itae"]["delta_minus_delta0"] - 3.0) < TOL


def test_unequal_steps_integrate_by_trapezoids():
    # |e| = 1 on [0, 0.5], then 1 -> 3 on [0.5, 2]: IAE = 0.5 + 1.5 * 2 = 3.5
    s = feed_errors([0.0, 0.5, 2.0], [1.0, 1.0, 3.0]).summary()
    assert abs(s["iae"]["delta_minus_delta0"] - 3.5) < TOL


# -- control inputs ------------------------------------------------------------------------
def feed_signal(times, xs, **kw):
    stats = SignalStats(**kw)
    for t, x in zip(times, xs):
        stats.update(t, x)
    return stats


def test_control_statistics_by_hand():
    # tau = 3, -4, 0 at t = 0, 1, 2
    s = feed_signal([0.0, 1.0, 2.0], [3.0, -4.0, 0.0], after=1.0).summary()
    assert s["max_abs"] == 4.0
    assert abs(s["energy"] - 20.5) < TOL            # (9+16)/2 + (16+0)/2
    assert abs(s["rms"] - math.sqrt(20.5 / 2.0)) < TOL
    assert abs(s["total_variation"] - 11.0) < TOL   # |-4-3| + |0+4|
    assert s["mean_abs_after_1s"] == 2.0            # (4 + 0) / 2
    assert "fraction_at_limit" not in s and s["non_finite_samples"] == 0
    late = feed_signal([0.0, 1.0], [1.0, 1.0], after=60.0).summary()
    assert late["mean_abs_after_60s"] is None       # no sample that late
    one = feed_signal([0.0], [-7.0]).summary()
    assert one["rms"] == 7.0 and one["energy"] == 0.0


def test_fraction_at_limit():
    # limit 10: a sample counts if |tau| >= 9.99
    s = feed_signal(range(5), [10.0, 9.995, 9.98, -10.0, 0.0], limit=10.0).summary()
    assert s["fraction_at_limit"] == 0.6 and s["limit"] == 10.0
    assert "fraction_at_limit" not in feed_signal([0], [1.0], limit=0.0).summary()


def test_alarm_remembers_the_first_exceedance_and_non_finite_values():
    s = feed_signal([0, 1, 2, 3], [1.0, 150.0, 200.0, 1.0], alarm=100.0)
    assert (s.alarm_time, s.alarm_value) == (1, 150.0)
    s = feed_signal([0, 1, 2], [1.0, math.nan, 1.0])
    assert s.alarm_time == 1 and math.isnan(s.alarm_value)
    summary = s.summary()
    assert summary["non_finite_samples"] == 1 and math.isnan(summary["max_abs"])
    s = feed_signal([0, 1], [1.0, -math.inf])
    assert s.alarm_time == 1 and s.summary()["max_abs"] == math.inf
    assert feed_signal([0, 1], [1.0, 1e300]).alarm_time is None  # no alarm level: finite ok


# -- the whole accumulator -----------------------------------------------------------------
def test_accumulator_range_demands_and_command_alarm():
    acc = TrackingAccumulator(BAND, 60.0, limits=(None, 5.0, None), command_alarm=100.0,
                              demands=("tau_u",), range_alarm=20.0)
    rows = [(0.0, 8.0, (1.0, 5.0, 0.0), (1.0,)),
            (1.0, 3.5, (2.0, -5.0, 0.0), (300.0,)),   # demand beyond the alarm
            (2.0, 25.0, (2.0, 1.0, 500.0), (2.0,))]   # range beyond 20 m, tau_r beyond
    for t, delta, taus, demands in rows:
        acc.update(t, (delta - 4.0, 0.0, 0.0), taus, demands, delta)
    s = acc.summary()
    assert s["min_range"] == 3.5 and s["min_range_time"] == 1.0
    assert (acc.range_alarm_time, acc.range_alarm_value) == (2.0, 25.0)
    assert s["controls"]["tau_u"]["demand_max_abs"] == 300.0
    assert "demand_max_abs" not in s["controls"]["tau_q"]
    assert s["controls"]["tau_q"]["fraction_at_limit"] == 2 / 3
    assert acc.command_alarm() == (1.0, "tau_u_demand", 300.0)  # the earliest of the two


def test_tracking_metrics_is_the_accumulator_and_keeps_its_keys():
    times = [0.1 * k for k in range(11)]
    errors = [[1.0 - 0.1 * k for k in range(11)], [0.0] * 11, [0.0] * 11]
    taus = [[float(k) for k in range(11)], [0.0] * 11, [0.0] * 11]
    m = tracking_metrics(times, errors, taus, BAND, 0.5, delta_0=4.0)
    acc = TrackingAccumulator(BAND, 0.5)
    for i, t in enumerate(times):
        acc.update(t, [e[i] for e in errors], [x[i] for x in taus], delta=4.0 + errors[0][i])
    assert m == acc.summary()
    for key in ("band", "settling_time", "max_after_settling", "max_after_0.5s", "iae",
                "controls"):
        assert key in m
    assert set(m["controls"]["tau_u"]) >= {"max_abs", "rms", "energy", "mean_abs_after_0.5s"}
    # the error reaches 0.05 at k = 9.5: samples k = 10 (0.0) is the first inside
    assert m["settling_time"] == times[10]
    assert abs(m["min_range"] - 4.0) < TOL


def test_random_signals_agree_with_a_direct_computation(rng: random.Random):
    n = 2000
    times = [0.01 * k for k in range(n)]
    errors = [[rng.gauss(0.0, 0.02) * math.exp(-t / 5) for t in times] for _ in range(3)]
    errors[1] = [e / 5 for e in errors[1]]
    errors[2] = [e / 5 for e in errors[2]]
    taus = [[rng.uniform(-50, 50) for _ in times] for _ in range(3)]
    m = tracking_metrics(times, errors, taus, BAND, 10.0)
    inside = [all(abs(e[i]) <= b for e, b in zip(errors, BAND)) for i in range(n)]
    last_out = max(i for i in range(n) if not inside[i])
    assert m["settling_time"] == times[last_out + 1]

    def trap(ys):
        return sum(0.5 * (ys[i] + ys[i + 1]) * (times[i + 1] - times[i]) for i in range(n - 1))

    for nm, e in zip(("delta_minus_delta0", "alpha", "beta"), errors):
        assert m["iae"][nm] == pytest.approx(trap([abs(x) for x in e]), rel=1e-9)
        assert m["ise"][nm] == pytest.approx(trap([x * x for x in e]), rel=1e-9)
        assert m["itae"][nm] == pytest.approx(trap([t * abs(x) for t, x in zip(times, e)]),
                                              rel=1e-9)
        assert m["max_after_settling"][nm] == max(abs(x) for x in e[last_out + 1:])
        assert m["max_after_10s"][nm] == max(abs(x) for t, x in zip(times, e) if t >= 10.0)
    for nm, x in zip(("tau_u", "tau_q", "tau_r"), taus):
        c = m["controls"][nm]
        assert c["energy"] == pytest.approx(trap([v * v for v in x]), rel=1e-9)
        assert c["total_variation"] == pytest.approx(
            sum(abs(x[i + 1] - x[i]) for i in range(n - 1)), rel=1e-9)


def test_memory_does_not_grow_with_the_run():
    def size_after(n):
        acc = TrackingAccumulator(BAND, 0.5, demands=("tau_u", "tau_q", "tau_r"))
        for k in range(n):
            t = 0.01 * k
            acc.update(t, (math.sin(t), 0.0, 0.0), (t, -t, 1.0), (t, t, t), 4.0 + t)
        return len(pickle.dumps(acc))

    # the pickled state holds floats and counters only; counters grow by a few bytes
    assert size_after(20_000) - size_after(10) < 64


# -- excursions after the first settling ---------------------------------------------------
NO_EXCURSION = {"delta_minus_delta0": None, "alpha": None, "beta": None}


def test_three_excursions_of_known_length_and_depth():
    # t:     0    1    2    3    4    5    6     7    8    9    10   11   12   13
    e0 = [1.0, 0.0, 0.2, 0.3, 0.0, 0.0, -0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    e1 = [0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05, -0.02, 0.03, 0.0, 0.0]
    # before the first settling (t = 0) nothing counts: 1.0 m and 0.9 rad are not excursions
    s = feed_errors(list(range(14)), e0, e1).summary()
    assert s["first_settling_time"] == 1
    assert s["band_exits"] == 3                   # at t = 2, 6, 9
    assert s["time_out_of_band"] == 6.0           # (4 - 2) + (7 - 6) + (12 - 9)
    assert s["longest_recovery"] == 3.0           # the third: out 9, 10, 11, back at 12
    assert s["worst_excursion"] == {"delta_minus_delta0": 0.4, "alpha": 0.05, "beta": 0.0}
    assert s["open_excursion"] is False and s["open_excursion_duration"] is None
    # the existing keys keep their meaning: the last entry, held to the end
    assert s["settling_time"] == 12 and s["last_exit_time"] == 9


def test_an_excursion_open_at_the_end():
    s = feed_errors([0, 1, 2, 3, 4, 5], [0.0, 0.0, 0.2, 0.0, 0.3, 0.7]).summary()
    assert s["settling_time"] is None and s["first_settling_time"] == 0
    assert s["band_exits"] == 2
    assert s["open_excursion"] is True and s["open_excursion_duration"] == 1.0   # 5 - 4
    assert s["time_out_of_band"] == 2.0           # (3 - 2) closed + (5 - 4) so far
    assert s["longest_recovery"] == 1.0           # the closed one only
    assert s["worst_excursion"]["delta_minus_delta0"] == 0.7
    # an exit at the very last sample: open, for 0 s so far; nothing closed yet
    s = feed_errors([0, 1, 2], [0.0, 0.0, 0.2]).summary()
    assert s["band_exits"] == 1 and s["open_excursion_duration"] == 0.0
    assert s["time_out_of_band"] == 0.0 and s["longest_recovery"] is None


def test_a_run_that_never_leaves_has_the_none_values():
    s = feed_errors([0, 1, 2, 3], [1.0, 0.04, 0.0, -0.05]).summary()
    assert s["first_settling_time"] == s["settling_time"] == 1
    assert s["band_exits"] == 0 and s["time_out_of_band"] == 0.0
    assert s["worst_excursion"] == NO_EXCURSION and s["longest_recovery"] is None
    assert s["open_excursion"] is False and s["open_excursion_duration"] is None


def test_never_inside_has_no_excursion_metrics():
    s = feed_errors([0, 1, 2], [1.0, 0.5, 0.2]).summary()
    for key in ("first_settling_time", "band_exits", "time_out_of_band", "longest_recovery",
                "open_excursion", "open_excursion_duration"):
        assert s[key] is None, key
    assert s["worst_excursion"] == NO_EXCURSION


def test_excursion_time_is_zero_order_hold_on_unequal_steps():
    # out from the sample at 0.5 s to the sample inside at 2.25 s: 1.75 s
    s = feed_errors([0.0, 0.5, 2.0, 2.25], [0.0, 1.0, 1.0, 0.0]).summary()
    assert s["time_out_of_band"] == 1.75 and s["longest_recovery"] == 1.75


def test_nan_in_an_excursion_sticks_in_the_worst():
    s = feed_errors([0, 1, 2, 3], [0.0, 1.0, math.nan, 0.0]).summary()
    assert s["band_exits"] == 1 and s["longest_recovery"] == 2
    assert math.isnan(s["worst_excursion"]["delta_minus_delta0"])


def test_excursions_agree_with_a_direct_computation(rng: random.Random):
    """Random walks crossing the band often, on random steps, against a list-based count."""
    for _ in range(20):
        n = 300
        times = [0.0]
        for _ in range(n - 1):
            times.append(times[-1] + rng.choice((0.01, 0.02, 0.05)))
        errors = [[rng.gauss(0.0, 0.06) for _ in times], [rng.gauss(0.0, 0.004) for _ in times],
                  [0.0] * n]
        s = feed_errors(times, *errors).summary()
        inside = [all(abs(e[i]) <= b for e, b in zip(errors, BAND)) for i in range(n)]
        first = inside.index(True)
        exits = [i for i in range(first + 1, n) if inside[i - 1] and not inside[i]]
        spans = []
        for i in exits:
            j = next((j for j in range(i, n) if inside[j]), None)
            spans.append((i, j))
        closed = [times[j] - times[i] for i, j in spans if j is not None]
        out_samples = [k for i, j in spans for k in range(i, n if j is None else j)]
        assert s["first_settling_time"] == times[first]
        assert s["band_exits"] == len(exits)
        open_for = times[-1] - times[spans[-1][0]] if spans and spans[-1][1] is None else None
        assert s["open_excursion_duration"] == pytest.approx(open_for)
        assert s["time_out_of_band"] == pytest.approx(sum(closed) + (open_for or 0.0),
                                                      rel=1e-9)
        assert s["longest_recovery"] == (max(closed) if closed else None)
        for nm, e in zip(("delta_minus_delta0", "alpha", "beta"), errors):
            assert s["worst_excursion"][nm] == (max(abs(e[k]) for k in out_samples)
                                                if out_samples else None)
