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
    QUANTILE_ACCURACY,
    ErrorStats,
    QuantileSketch,
    SignalStats,
    TrackingAccumulator,
    after_key,
    chi2_mean_bounds,
    tracking_metrics,
    wrap_angle,
)

TOL = 1e-12
BAND = (0.05, 0.01, 0.01)


def feed_errors(times, e0, e1=None, e2=None, band=BAND, after=60.0, dwell=0.0):
    stats = ErrorStats(band, after, dwell)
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
    """Floats and counters, and the percentiles' buckets: one per distinct ln|e| / ln gamma.

    The error repeats every 100 samples (the same doubles), so after 100 samples every
    bucket exists; from there only counters grow: from 20 000 to 40 000 samples each stays
    a 2-byte integer of the pickle (256 <= count < 65536), the size grows by a few bytes.
    """
    def size_after(n, estimator=False):
        acc = TrackingAccumulator(BAND, 0.5, demands=("tau_u", "tau_q", "tau_r"),
                                  estimator=estimator)
        for k in range(n):
            t = 0.01 * k
            e = 0.04 * math.sin(2.0 * math.pi * (k % 100) / 100.0)
            acc.update(t, (e, 0.0, 0.0), (t, -t, 1.0), (t, t, t), 4.0 + t,
                       (e, e, e, k % 7 != 0, 3.0 + e if k % 10 == 0 else None, 2.0)
                       if estimator else None)
        return len(pickle.dumps(acc))

    assert size_after(40_000) - size_after(20_000) < 64
    assert size_after(40_000, True) - size_after(20_000, True) < 64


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


# -- the first settling held for a dwell (verdict.settle_dwell) --------------------------------
def test_a_pass_through_the_band_shorter_than_the_dwell_is_not_the_first_settling():
    # inside at 1, 1.5 (a pass of 1 s: exit at 2), then inside from 3 to the end at 8
    times = [0, 1, 1.5, 2, 3, 4, 5, 6, 7, 8]
    e0 = [1, 0, 0, 1, 0, 0, 0, 1, 0, 0]      # and an excursion at 6 s after settling at 3 s
    held = feed_errors(times, e0, dwell=1.5).summary()
    assert held["first_settling_time"] == 3            # the pass 1 -> 2 s lasted 1 s < 1.5 s
    assert held["settling_time"] == 7                  # the last entry: no dwell
    assert (held["band_exits"], held["time_out_of_band"]) == (1, 1.0)   # only the 6 s exit
    old = feed_errors(times, e0, dwell=0.0).summary()  # dwell 0: the first point inside
    assert old["first_settling_time"] == 1 and old["band_exits"] == 2
    assert old["time_out_of_band"] == 2.0 and old["settling_time"] == 7
    # a stretch that lasts exactly the dwell is held (t_exit - t_entry >= dwell)
    assert feed_errors(times, e0, dwell=1.0).summary()["first_settling_time"] == 1


def test_an_entry_still_inside_at_the_end_is_the_first_settling_however_short():
    s = feed_errors([0, 1, 2, 2.5], [1, 1, 0, 0], dwell=1.0).summary()
    assert s["first_settling_time"] == 2 == s["settling_time"]
    assert (s["band_exits"], s["open_excursion"]) == (0, False)
    never = feed_errors([0, 1, 2, 3], [1, 0, 1, 1], dwell=1.5).summary()  # a pass, then out
    assert never["first_settling_time"] is None and never["band_exits"] is None
    assert never["last_exit_time"] == 2 and never["time_out_of_band"] is None


def test_a_long_step_over_the_dwell_confirms_the_settling_and_its_exit_counts():
    # inside at 1; the next point, outside, comes 3 s later: the stretch lasted 3 s >= 1 s
    s = feed_errors([0, 1, 4, 5], [1, 0, 1, 0], dwell=1.0).summary()
    assert s["first_settling_time"] == 1 and s["band_exits"] == 1
    assert s["longest_recovery"] == 1 and s["worst_excursion"]["delta_minus_delta0"] == 1


# -- percentiles (QuantileSketch) ---------------------------------------------------------------
def nearest_rank(xs, p):
    ys = sorted(xs)
    return ys[max(1, math.ceil(round(p * len(ys) / 100.0, 9))) - 1]


def test_percentiles_are_within_the_sketch_accuracy_of_an_exact_sort(rng: random.Random):
    """Log-normal samples over 6 decades: each percentile within QUANTILE_ACCURACY (0.5 %)
    of the exact nearest-rank one, plus 1e-12 relative for the round-off of gamma^i (the
    guarantee of the buckets: every x in (gamma^(i-1), gamma^i] is within a of the value)."""
    xs = [math.exp(rng.gauss(-3.0, 2.5)) for _ in range(5000)]
    sk = QuantileSketch()
    for x in xs:
        sk.add(x)
    for p in (1.0, 25.0, 50.0, 90.0, 95.0, 99.0, 100.0):
        exact = nearest_rank(xs, p)
        assert abs(sk.percentile(p) - exact) <= (QUANTILE_ACCURACY + 1e-12) * exact, p
    halves = QuantileSketch(), QuantileSketch()
    for i, x in enumerate(xs):
        halves[i % 2].add(x)
    halves[0].merge(halves[1])
    assert halves[0].percentile(95.0) == sk.percentile(95.0) and halves[0].n == 5000


def test_percentile_ranks_zeros_and_non_finite_samples():
    sk = QuantileSketch()
    assert sk.percentile(95.0) is None
    for x in [0.0] * 19 + [2.0]:           # 20 samples: the 95th is the 19th, a zero
        sk.add(x)
    assert sk.percentile(95.0) == 0.0
    assert abs(sk.percentile(100.0) - 2.0) <= QUANTILE_ACCURACY * 2.0
    sk.add(math.nan)                        # 21: rank ceil(19.95) = 20, still the 2.0
    assert abs(sk.percentile(95.0) - 2.0) <= QUANTILE_ACCURACY * 2.0
    assert math.isnan(sk.percentile(100.0))


def test_nis_bounds_against_scipy_chi_square():
    """Wilson-Hilferty against scipy's exact chi-square quantiles. Its relative error falls
    fast with k = 3 n degrees of freedom (measured: 0.16 for the lower bound at n = 1, 7e-4
    at n = 10, 1.2e-5 at n = 100, 2e-8 at n = 6000, a run's 10 Hz for 600 s); the tolerances
    are those with a margin of about 1.3 to 5."""
    chi2 = pytest.importorskip("scipy.stats").chi2
    for n, tol in ((1, 0.2), (10, 1e-3), (100, 2e-5), (6000, 1e-7)):
        lo, hi = chi2_mean_bounds(n)
        assert lo == pytest.approx(chi2.ppf(0.025, 3 * n) / n, rel=tol), n
        assert hi == pytest.approx(chi2.ppf(0.975, 3 * n) / n, rel=tol), n
    assert chi2_mean_bounds(0) is None
    assert wrap_angle(3.0 * math.pi / 2.0) == pytest.approx(-math.pi / 2.0, abs=1e-15)


# -- after settling: tracking and estimation percentiles, NIS, validity, control share -------
def feed_estimator(rows, dwell=1.0, band=BAND):
    """rows: (t, tracking errors, estimation errors, valid, nis or None)."""
    acc = TrackingAccumulator(band, 60.0, dwell=dwell, estimator=True, safety_radius=1.0)
    for t, err, est, valid, nis in rows:
        acc.update(t, err, (0.0, 0.0, 0.0), (), 4.0 + err[0], (*est, valid, nis, None))
    return acc


def test_estimator_diagnostics_on_a_synthetic_series():
    """1 s points; out of the band at 0, 1; inside from 2 s (held): settled at 2 s.

    After settling (2 .. 21 s, 20 points) the tracking error delta is 0.001 k (k = 1 .. 20)
    and the estimation error 0.002 k: p95 are the 19th values, 0.019 and 0.038 (to 0.5 %),
    the share 0.5; invalid at 5 and 6 s (2 of the 19 s after settling); NIS at every other
    point, its first (0: the initialisation) left out.
    """
    rows = [(0.0, (1.0, 0, 0), (0.5, 0, 0), False, 0.0), (1.0, (1.0, 0, 0), (0.5, 0, 0), True,
                                                           None)]
    for k in range(1, 21):
        t = 1.0 + k
        rows.append((t, (0.001 * k, 0.0, 0.0), (0.002 * k, 0.0, -0.001 * k),
                     t not in (5.0, 6.0), 2.0 + k % 3 if k % 2 == 0 else None))
    m = feed_estimator(rows).summary()
    assert m["first_settling_time"] == 2.0
    tol = QUANTILE_ACCURACY
    assert m["tracking_p95_after_settling"]["delta_minus_delta0"] == pytest.approx(0.019,
                                                                                   rel=tol)
    assert m["tracking_p95_after_settling"]["alpha"] == 0.0
    est = m["estimator"]
    assert est["error_p95_after_settling"]["delta"] == pytest.approx(0.038, rel=tol)
    assert est["error_p95_after_settling"]["beta"] == pytest.approx(0.019, rel=tol)
    assert m["control_share"]["delta"] == pytest.approx(0.5, rel=2 * tol)   # a ratio: 2a
    assert m["control_share"]["alpha"] is None                             # 0 / 0
    nis = [2.0 + k % 3 for k in range(2, 21, 2)]
    assert est["nis_count"] == 10 and est["nis_mean"] == pytest.approx(sum(nis) / 10, abs=1e-12)
    assert est["first_innovation_time"] == 3.0
    assert est["invalid_time"] == 2.0 and est["judged_time"] == 18.0   # from 3 s to 21 s
    assert est["invalid_time_after_settling"] == 2.0
    assert est["invalid_fraction_after_settling"] == pytest.approx(2.0 / 19.0, abs=1e-15)
    lo, hi = est["nis_bounds"]
    assert est["nis_consistent"] is (lo <= est["nis_mean"] <= hi)
    assert est["n_restarts"] is None


def test_the_samples_of_a_pass_shorter_than_the_dwell_are_not_after_settling():
    # a pass at 1 s (0.5 s long, tracking error 0.04), then settled from 3 s with 0.01
    rows = [(0.0, (1.0, 0, 0), (0, 0, 0), True, None),
            (1.0, (0.04, 0, 0), (0.04, 0, 0), True, None),
            (1.5, (1.0, 0, 0), (0, 0, 0), True, None)]
    rows += [(3.0 + k, (0.01, 0, 0), (0.02, 0, 0), True, None) for k in range(5)]
    m = feed_estimator(rows, dwell=1.0).summary()
    assert m["first_settling_time"] == 3.0
    p95 = m["tracking_p95_after_settling"]["delta_minus_delta0"]
    assert p95 == pytest.approx(0.01, rel=QUANTILE_ACCURACY)
    assert m["estimator"]["invalid_fraction_after_settling"] == 0.0
    # a stretch still inside at the end, shorter than the dwell, is after settling too
    m = feed_estimator(rows[:3] + [(3.0, (0.01, 0, 0), (0.02, 0, 0), True, None),
                                   (3.5, (0.01, 0, 0), (0.03, 0, 0), True, None)]).summary()
    assert m["first_settling_time"] == 3.0
    assert m["estimator"]["error_p95_after_settling"]["delta"] == pytest.approx(
        0.03, rel=QUANTILE_ACCURACY)
    none = feed_estimator(rows[:3]).summary()              # outside at the end: never settled
    assert none["tracking_p95_after_settling"]["delta_minus_delta0"] is None
    assert none["control_share"] == {"delta": None, "alpha": None, "beta": None}


def test_collision_is_the_first_point_inside_the_safety_radius():
    acc = TrackingAccumulator(BAND, 60.0, safety_radius=1.0)
    for t, d in ((0.0, 8.0), (1.0, 1.0), (2.0, 0.7), (3.0, 0.4), (4.0, 3.0)):
        acc.update(t, (d - 4.0, 0.0, 0.0), (0.0, 0.0, 0.0), (), d)
    m = acc.summary()
    assert (m["collision_time"], m["collision_range"]) == (2.0, 0.7)   # 1.0 is not < 1.0
    assert (m["min_range"], m["min_range_time"]) == (0.4, 3.0)
    assert m["safety_radius"] == 1.0 and "estimator" not in m and "control_share" not in m
