"""Verdict rules (orchestrator/auv/verdict.py) on synthetic observer feeds, without FMUs.

A fake master hands :class:`MetricsObserver` prescribed signals at each point; the observer is
finished with the run's status and error as the master would, and its verdict checked. The
signals are exact (no tolerance needed): times are k * 1.0 s.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from orchestrator.auv.metrics import MetricsObserver
from orchestrator.auv.verdict import VERDICTS, Evidence, VerdictCriteria, decide, distinct
from orchestrator.cli import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_NOT_TRACKED, EXIT_OK, exit_status
from orchestrator.core.master import MasterError
from orchestrator.core.scenario import ScenarioError, load_scenario, resolve_scenario_path

ROOT = Path(__file__).resolve().parent.parent
BASE = ("target.delta_true", "target.alpha_true", "target.beta_true", "controller.tau_u",
        "controller.tau_q", "controller.tau_r")
DEMANDS = ("controller.tau_u_demand", "controller.tau_q_demand", "controller.tau_r_demand")


class FakeMaster:
    """Only what observers use: value(column)."""

    def __init__(self) -> None:
        self.values: dict = {}

    def value(self, column: str) -> float:
        return self.values[column]


def fake_system(controller_params=None, fmu_starts=None):
    """A system with (optionally) a controller whose parameters the observer can look up."""
    if controller_params is None and fmu_starts is None:
        return SimpleNamespace(instances={}, scenario=SimpleNamespace(instances={}))
    variables = {n: SimpleNamespace(causality="parameter", start=str(v))
                 for n, v in (fmu_starts or {}).items()}
    inst = SimpleNamespace(variables=variables)
    spec = SimpleNamespace(parameters=dict(controller_params or {}))
    return SimpleNamespace(instances={"controller": inst},
                           scenario=SimpleNamespace(instances={"controller": spec}))


def sample(delta=4.0, alpha=0.0, beta=0.0, tau=(1.0, 1.0, 1.0), demand=None):
    row = dict(zip(BASE, (delta, alpha, beta) + tuple(tau)))
    if demand is not None:
        row.update(zip(DEMANDS, demand))
    return row


def feed(rows, status="completed", error=None, criteria=None, columns=BASE, system=None,
         delta_0=4.0):
    """Run a MetricsObserver over rows (one per second from t = 0); return it."""
    obs = MetricsObserver(delta_0=delta_0, criteria=criteria)
    obs.start(system or fake_system(), list(columns))
    master = FakeMaster()
    for k, row in enumerate(rows):
        master.values = row
        obs.observe(k, float(k), master)
    obs.finish(status, error)
    return obs


def settling(n_out=2, n_in=4, **kw):
    """Outside the band for n_out points, then inside for n_in points."""
    return [sample(delta=5.0, **kw)] * n_out + [sample(delta=4.01, **kw)] * n_in


def plant_error(t, message, category=""):
    """The plant's failed doStep; ``category``: the FMI log category of its message."""
    return MasterError("plant", "fmi2DoStep", t, "error", message, category)


# -- the five outcomes of a judged run --------------------------------------------------------
def test_tracked():
    v = feed(settling()).verdict()
    assert v["verdict"] == "tracked" and v["time"] == 2.0
    assert v["reason"] == "settled at 2 s, band held to 5 s"
    assert v["criteria"]["band"] == [0.05, 0.01, 0.01]


def test_not_settled_never_entered():
    v = feed([sample(delta=5.0)] * 3).verdict()
    assert v["verdict"] == "not settled" and v["time"] is None
    assert "never entered the band" in v["reason"]


def test_not_settled_left_the_band():
    rows = settling() + [sample(alpha=0.5)] * 2
    v = feed(rows).verdict()
    assert v["verdict"] == "not settled" and v["time"] == 6.0   # the last exit
    assert "left the band at 6 s" in v["reason"]


def test_default_settle_within_is_the_middle_of_the_run():
    """No settle_within given: settling after the middle of the run is "not settled"."""
    late = feed(settling(n_out=4, n_in=2)).verdict()      # settles at 4 s of 0..5 s
    assert late["verdict"] == "not settled"
    assert "later than the middle of the run = 2.5 s" in late["reason"]
    early = feed(settling(n_out=2, n_in=6)).verdict()     # settles at 2 s of 0..7 s
    assert early["verdict"] == "tracked"


def test_not_settled_when_later_than_settle_within():
    v = feed(settling(n_out=4), criteria=VerdictCriteria(settle_within=3.0)).verdict()
    assert v["verdict"] == "not settled" and v["time"] == 4.0
    assert "later than settle_within = 3 s" in v["reason"]
    assert feed(settling(n_out=3), criteria=VerdictCriteria(settle_within=3.0)
                ).verdict()["verdict"] == "tracked"


def test_band_comes_from_the_criteria():
    crit = VerdictCriteria(band=(2.0, 0.01, 0.01))
    assert feed([sample(delta=5.0)] * 3, criteria=crit).verdict()["verdict"] == "tracked"


def test_lost_by_default_range():
    # delta_0 = 4 m, delta(t0) = 8.66 m: default lost range max(50, 40, 17.3) = 50 m
    rows = [sample(delta=8.66), sample(delta=49.9), sample(delta=50.1)] + settling()
    obs = feed(rows)
    v = obs.verdict()
    assert v["verdict"] == "lost" and v["time"] == 2.0    # lost beats a later settling
    assert v["criteria"]["lost_range"] == 50.0
    assert "exceeded the lost range 50 m" in v["reason"]


def test_default_lost_range_grows_with_the_initial_range_and_stand_off():
    assert VerdictCriteria().lost_range_for(4.0, 8.66) == 50.0
    assert VerdictCriteria().lost_range_for(8.0, 1.0) == 80.0
    assert VerdictCriteria().lost_range_for(4.0, 40.0) == 80.0
    assert VerdictCriteria(lost_range=12.0).lost_range_for(4.0, 40.0) == 12.0
    far = [sample(delta=40.0), sample(delta=70.0)] + settling()
    late_ok = VerdictCriteria(settle_within=1e9)            # only the lost-range rule here
    assert feed(far, criteria=late_ok).verdict()["verdict"] == "tracked"     # 70 < 2 * 40


def test_diverged_command_beats_lost_and_names_the_signal():
    rows = settling() + [sample(delta=80.0), sample(tau=(1.0, -2e6, 1.0))]
    v = feed(rows).verdict()
    assert v["verdict"] == "diverged" and v["time"] == 7.0
    assert v["reason"].startswith("tau_q = -2e+06 exceeded 1e+06 in magnitude at 7 s")


def test_diverged_on_a_non_finite_command():
    v = feed(settling() + [sample(tau=(math.nan, 0.0, 0.0))]).verdict()
    assert v["verdict"] == "diverged" and v["time"] == 6.0
    assert "became non-finite" in v["reason"]


def test_diverged_on_a_demand_when_the_controller_has_them():
    rows = [sample(demand=(1.0, 1.0, 1.0))] * 2 + [sample(tau=(100.0, 0, 0),
                                                          demand=(5e6, 1.0, 1.0))]
    obs = feed(rows, columns=BASE + DEMANDS)
    assert obs.demands == DEMANDS
    v = obs.verdict()
    assert v["verdict"] == "diverged" and "tau_u_demand" in v["reason"] and v["time"] == 2.0
    assert obs.summary()["controls"]["tau_u"]["demand_max_abs"] == 5e6


def test_diverged_when_the_run_failed_with_a_non_finite_state():
    err = plant_error(3.5, "AuvPlant: the state became non-finite during the step from t = 3.5",
                      "logNonFinite")
    v = feed(settling(), status="failed", error=err).verdict()
    assert v["verdict"] == "diverged" and v["time"] == 3.5
    assert "non-finite" in v["reason"]


def test_singular_beats_everything():
    err = plant_error(5.0, "AuvPlant: pitch angle theta = 1.5707 rad reached +-pi/2 at t = 5",
                      "logSingular")
    rows = settling() + [sample(delta=80.0, tau=(2e6, 0, 0))]
    v = feed(rows, status="failed", error=err).verdict()
    assert v["verdict"] == "singular" and v["time"] == 5.0
    assert "plant: " in v["reason"] and "pi/2" in v["reason"]


def test_other_failure_is_not_settled_and_says_so():
    err = MasterError("controller", "fmi2ExitInitializationMode", 0.0, "error",
                      "p_u = 8 must be a positive odd integer")
    v = feed([], status="failed", error=err).verdict()
    assert v["verdict"] == "not settled" and v["time"] == 0.0
    assert v["reason"].startswith("the run failed at 0 s: controller: p_u = 8")


def test_interrupted_unless_divergence_was_already_seen():
    v = feed(settling(), status="interrupted", error=KeyboardInterrupt()).verdict()
    assert v["verdict"] == "interrupted" and v["time"] == 5.0
    rows = settling() + [sample(tau=(math.inf, 0, 0))]
    assert feed(rows, status="interrupted").verdict()["verdict"] == "diverged"


def test_without_tracking_signals_only_failure_rules_apply():
    obs = feed([{}] * 3, columns=("plant.xi",))
    assert not obs.enabled and obs.summary() == {} and obs.verdict() is None
    err = plant_error(1.0, "pitch reached +-pi/2", "logSingular")
    assert feed([{}], status="failed", error=err, columns=()).verdict()["verdict"] == "singular"


@pytest.mark.parametrize("category, verdict", [
    ("logSingular", "singular"), ("logNonFinite", "diverged"), ("logStatusError", "not settled"),
    ("", "not settled")])
def test_the_kind_of_a_failure_is_its_category_never_its_text(category, verdict):
    """The same text gives each verdict: only the FMU's log category decides (issue #21).

    The message names both "pi/2" and "non-finite": a rule on the text would call it singular
    whatever the FMU said; a user's FMU with such words in a plain error is "not settled".
    """
    err = plant_error(2.0, "user FMU: near pi/2 a value went non-finite (overflow)", category)
    v = feed(settling(), status="failed", error=err).verdict()
    assert v["verdict"] == verdict and v["time"] == 2.0


def test_fraction_at_limit_only_for_controller_limits_above_zero():
    # tau_u_max from the scenario (10 N), tau_q_max from the FMU's start value (5 N m),
    # tau_r_max = 0 (no limit)
    system = fake_system({"tau_u_max": 10.0}, {"tau_q_max": 5.0, "tau_r_max": 0.0})
    rows = [sample(tau=(10.0, 5.0, 3.0)), sample(tau=(1.0, -5.0, 3.0))]
    c = feed(rows, system=system).summary()["controls"]
    assert c["tau_u"]["fraction_at_limit"] == 0.5 and c["tau_u"]["limit"] == 10.0
    assert c["tau_q"]["fraction_at_limit"] == 1.0
    assert "fraction_at_limit" not in c["tau_r"]
    assert "demand_max_abs" not in c["tau_u"]                 # no demand columns


def test_every_verdict_is_reachable_and_precedence_is_documented():
    """decide() alone, one Evidence per rule; docs/verdicts.md lists each verdict."""
    cases = {
        "singular": Evidence("failed", 1.0, failure_time=1.0, failure_message="+-pi/2",
                             failure_kind="singular",
                             command_alarm=(0.5, "tau_u", 1e7)),
        "diverged": Evidence("completed", 9.0, command_alarm=(0.5, "tau_u", 1e7),
                             lost_time=0.2, lost_value=99.0, lost_range=50.0),
        "collided": Evidence("completed", 9.0, collision_time=0.3, collision_range=0.5,
                             safety_radius=1.0, lost_time=0.2, lost_value=99.0,
                             lost_range=50.0, settling_time=1.0, ever_inside=True),
        "lost": Evidence("interrupted", 9.0, lost_time=0.2, lost_value=99.0, lost_range=50.0),
        "interrupted": Evidence("interrupted", 9.0),
        "infrastructure": Evidence("failed", 4.0, failure_time=4.0, failure_kind="infrastructure",
                                   failure_message="cannot write results.csv.part: No space",
                                   ever_inside=True, last_exit_time=3.0),
        "not settled": Evidence("completed", 9.0, ever_inside=True, last_exit_time=8.0),
        "recovered": Evidence("completed", 9.0, settling_time=5.0, ever_inside=True,
                              first_settling_time=1.0, band_exits=1, time_out_of_band=2.0,
                              worst_excursion=(0.1, 0.0, 0.0), longest_recovery=2.0),
        "tracked": Evidence("completed", 9.0, settling_time=1.0, ever_inside=True),
    }
    crit = VerdictCriteria(settle_within=2.0, recover_within=3.0)
    assert set(cases) == set(VERDICTS)
    doc = (ROOT / "docs" / "verdicts.md").read_text()
    for name, ev in cases.items():
        assert decide(ev, crit).verdict == name
        assert f"`{name}`" in doc, name
    for key in VerdictCriteria.keys():
        assert f"`{key}`" in doc, key


# -- excursions after settling: recovered or not settled ---------------------------------------
def excursions():
    """Settles at 2 s, out at 5-6 s (0.5 m) and at 10 s (0.2 rad), inside from 11 s to 19 s."""
    return (settling(n_out=2, n_in=3) + [sample(delta=4.5)] * 2 + [sample(delta=4.01)] * 3
            + [sample(delta=4.01, alpha=0.2)] + [sample(delta=4.01)] * 9)


def test_a_run_that_never_leaves_stays_tracked_with_the_same_reason():
    for recover in (None, 0.5):
        obs = feed(settling(), criteria=VerdictCriteria(recover_within=recover))
        v = obs.verdict()
        assert v["verdict"] == "tracked" and v["time"] == 2.0
        assert v["reason"] == "settled at 2 s, band held to 5 s"
        assert v["criteria"]["recover_within"] == recover
        m = obs.summary()
        assert m["first_settling_time"] == 2.0 and m["band_exits"] == 0
        assert m["time_out_of_band"] == 0.0 and m["longest_recovery"] is None
        assert set(m["worst_excursion"].values()) == {None} and m["open_excursion"] is False


def test_exits_before_settle_within_are_still_tracked():
    """The last entry (10 s... 11 s) is by settle_within: tracked, whatever recover_within."""
    v = feed(excursions(), criteria=VerdictCriteria(settle_within=12.0,
                                                    recover_within=0.5)).verdict()
    assert v["verdict"] == "tracked" and v["reason"] == "settled at 11 s, band held to 19 s"


def test_recovered_when_every_excursion_came_back_within_recover_within():
    crit = VerdictCriteria(settle_within=3.0, recover_within=2.0)
    obs = feed(excursions(), criteria=crit)
    m = obs.summary()
    assert (m["band_exits"], m["time_out_of_band"], m["longest_recovery"]) == (2, 3.0, 2.0)
    assert m["worst_excursion"]["delta_minus_delta0"] == pytest.approx(0.5)
    v = obs.verdict()
    assert v["verdict"] == "recovered" and v["time"] == 2.0     # the first settling
    assert v["reason"] == ("settled at 2 s, then 2 exits, 3 s out of band, worst 0.5 m / "
                           "0.2 rad / 0 rad, longest recovery 2 s (recover_within = 2 s)")
    assert v["criteria"]["recover_within"] == 2.0


def test_not_settled_when_an_excursion_took_longer_than_recover_within():
    crit = VerdictCriteria(settle_within=3.0, recover_within=1.5)
    v = feed(excursions(), criteria=crit).verdict()
    assert v["verdict"] == "not settled" and v["time"] == 11.0   # the settling time
    assert v["reason"] == ("left the band 2 times after settling at 2 s: 3 s out of band, "
                           "worst 0.5 m / 0.2 rad / 0 rad, longest recovery 2 s (longer than "
                           "recover_within = 1.5 s); back in the band for good at 11 s, later "
                           "than settle_within = 3 s")


def test_without_recover_within_the_reason_gives_the_counts():
    v = feed(excursions(), criteria=VerdictCriteria(settle_within=3.0)).verdict()
    assert v["verdict"] == "not settled" and v["time"] == 11.0
    assert v["reason"].startswith("left the band 2 times after settling at 2 s: 3 s out of "
                                  "band, worst 0.5 m / 0.2 rad / 0 rad, longest recovery 2 s "
                                  "(no recover_within declared); back in the band for good at "
                                  "11 s, later than settle_within = 3 s")


def test_first_settling_after_settle_within_is_not_recovered():
    crit = VerdictCriteria(settle_within=1.0, recover_within=100.0)
    v = feed(excursions(), criteria=crit).verdict()
    assert v["verdict"] == "not settled"
    assert v["reason"].startswith("settled first at 2 s, later than settle_within = 1 s, "
                                  "then 2 exits, 3 s out of band")


def test_outside_at_the_end_is_not_settled_whatever_recover_within():
    rows = excursions() + [sample(beta=0.3)] * 2                 # out at 20 s to the end 21 s
    v = feed(rows, criteria=VerdictCriteria(settle_within=3.0, recover_within=100.0)).verdict()
    assert v["verdict"] == "not settled" and v["time"] == 20.0
    assert v["reason"] == ("left the band at 20 s and was outside at the end (21 s); after "
                           "settling at 2 s: 3 exits, 4 s out of band, worst 0.5 m / 0.2 rad / "
                           "0.3 rad, longest recovery 2 s")


def test_numbers_in_reasons_are_never_rounded_onto_their_limit():
    assert distinct(50.01, 50.0) == ("50.01", "50")
    assert distinct(50.00001, 50.0) == ("50.00001", "50")
    assert distinct(60.004, 60.0) == ("60.004", "60")
    assert distinct(2.0, 2.0) == ("2", "2")
    assert distinct(1.0 + 2 ** -52, 1.0)[0] == repr(1.0 + 2 ** -52)
    rows = [sample(delta=8.66), sample(delta=50.01)] + settling()
    v = feed(rows, criteria=VerdictCriteria(lost_range=50.0)).verdict()
    assert v["verdict"] == "lost"
    assert v["reason"] == "range 50.01 m exceeded the lost range 50 m at 1 s"
    rows = [sample(delta=8.66), sample(delta=50.0000001)]
    v = feed(rows, criteria=VerdictCriteria(lost_range=50.0)).verdict()
    assert v["reason"] == "range 50.0000001 m exceeded the lost range 50 m at 1 s"
    # a settling time just after settle_within
    ev = Evidence("completed", 120.0, settling_time=60.004, ever_inside=True,
                  first_settling_time=60.004)
    v = decide(ev, VerdictCriteria(settle_within=60.0))
    assert v.verdict == "not settled"
    assert v.reason == "settled at 60.004 s, later than settle_within = 60 s"
    # a recovery just longer than recover_within
    ev = Evidence("completed", 120.0, settling_time=90.0, ever_inside=True,
                  first_settling_time=10.0, band_exits=1, time_out_of_band=10.0001,
                  worst_excursion=(0.0500001, 0.0, 0.0), longest_recovery=10.0001)
    v = decide(ev, VerdictCriteria(settle_within=60.0, recover_within=10.0))
    assert v.verdict == "not settled"
    assert "worst 0.0500001 m / 0 rad / 0 rad" in v.reason
    assert "longest recovery 10.0001 s (longer than recover_within = 10 s)" in v.reason


# -- collided: closer than the safety radius -----------------------------------------------------
def test_collided_at_the_first_point_inside_the_safety_radius_whatever_else_happened():
    """Default radius 0.25 delta_0 = 1 m; the run then settles and is lost: collided at 3 s."""
    rows = ([sample(delta=8.0), sample(delta=2.0), sample(delta=1.0), sample(delta=0.75),
             sample(delta=0.5)] + settling(n_in=6) + [sample(delta=60.0)])
    v = feed(rows).verdict()
    assert v["verdict"] == "collided" and v["time"] == 3.0
    assert v["reason"] == ("range 0.75 m within the safety radius 1 m at 3 s (closest 0.5 m at "
                           "4 s)")
    assert v["criteria"]["safety_radius"] == 1.0
    # a declared radius, and a range written distinct from it
    v = feed([sample(delta=4.0), sample(delta=2.9999)],
             criteria=VerdictCriteria(safety_radius=3.0)).verdict()
    assert v["reason"] == "range 2.9999 m within the safety radius 3 m at 1 s"
    assert feed(settling(), criteria=VerdictCriteria(safety_radius=3.9)).verdict()[
        "verdict"] == "tracked"                                 # 4.01 m, never below 3.9 m


def test_singular_and_diverged_beat_collided_and_name_the_close_approach():
    err = plant_error(5.0, "pitch reached +-pi/2", "logSingular")
    rows = [sample(delta=8.0), sample(delta=0.3)] + settling()
    v = feed(rows, status="failed", error=err).verdict()
    assert v["verdict"] == "singular"
    assert v["reason"].endswith("; before that, range 0.3 m within the safety radius 1 m at 1 s")
    rows = [sample(delta=8.0), sample(delta=0.3), sample(tau=(2e6, 0, 0))]
    v = feed(rows).verdict()
    assert v["verdict"] == "diverged" and "before that, range 0.3 m" in v["reason"]
    late = [sample(delta=8.0), sample(tau=(2e6, 0, 0)), sample(delta=0.3)]
    assert "before that" not in feed(late).verdict()["reason"]  # after the divergence
    assert feed(late, status="interrupted").verdict()["verdict"] == "diverged"
    v = feed([sample(delta=8.0), sample(delta=0.3)], status="interrupted").verdict()
    assert v["verdict"] == "collided"                           # beats interrupted


# -- the estimator in the reasons -------------------------------------------------------------
EST = ("estimator.delta", "estimator.alpha", "estimator.beta", "estimator.valid",
       "estimator.nis", "target.sample_fresh")


def feed_est(rows, criteria=None, columns=BASE + EST, r_scale=None):
    """rows: (sample, estimate error of delta, valid, nis or None); ``r_scale``: an
    ``estimator.r_scale`` column, 1 but for this value at the middle row."""
    from orchestrator.auv.roles import Roles

    obs = MetricsObserver(delta_0=4.0, criteria=criteria, roles=Roles(estimator="estimator"))
    if r_scale is not None:
        columns = tuple(columns) + ("estimator.r_scale",)
    obs.start(fake_system(), list(columns))
    master = FakeMaster()
    for k, (row, err, valid, nis) in enumerate(rows):
        master.values = dict(row)
        master.values.update({"estimator.delta": row["target.delta_true"] + err,
                              "estimator.alpha": row["target.alpha_true"],
                              "estimator.beta": row["target.beta_true"],
                              "estimator.valid": 1.0 if valid else 0.0,
                              "estimator.nis": 0.0 if nis is None else nis,
                              "target.sample_fresh": 0.0 if nis is None else 1.0})
        if r_scale is not None:
            master.values["estimator.r_scale"] = r_scale if k == len(rows) // 2 else 1.0
        obs.observe(k, float(k), master)
    obs.finish("completed", None)
    return obs


def test_a_not_settled_run_names_an_invalid_and_inconsistent_estimator():
    """Settles at 2 s, out at the end; invalid at 4 and 5 s: 2 of the 6 s after settling;
    NIS 30 at 8 measurements: far above the bounds of 3 (about 1.8-4.4 for n = 8)."""
    rows = [(sample(delta=5.0), 0.1, True, 0.0), (sample(delta=5.0), 0.1, True, 30.0)]
    rows += [(sample(delta=4.01), 0.02, k not in (2, 3), 30.0) for k in range(6)]
    rows += [(sample(delta=5.0), 0.02, True, 30.0)]
    obs = feed_est(rows)
    v = obs.verdict()
    assert v["verdict"] == "not settled"
    est = obs.summary()["estimator"]
    lo, hi = est["nis_bounds"]
    assert est["nis_count"] == 8 and est["nis_mean"] == 30.0 and est["nis_consistent"] is False
    assert v["reason"].endswith(
        f"; the estimator was invalid 33.3 % of the time after settling (2 s of 6 s); NIS mean "
        f"30 against 3 "
        f"(95 % bounds {lo:.3g}-{hi:.3g} over 8 measurements)")
    # the same run with a consistent, valid estimator: its reason does not name it
    rows = [(r, e, True, None if n is None else 3.0) for r, e, _, n in rows]
    assert "estimator" not in feed_est(rows).verdict()["reason"]


def test_a_tracked_run_keeps_its_reason_and_lost_or_collided_names_the_estimator():
    rows = [(r, 0.01, False, 30.0) for r in settling()]
    v = feed_est(rows).verdict()
    assert v["verdict"] == "tracked" and v["reason"] == "settled at 2 s, band held to 5 s"
    rows = ([(sample(delta=8.0), 0.1, True, 0.0), (sample(delta=8.0), 0.1, True, 3.0)]
            + [(sample(delta=8.0), 0.1, False, None)] * 2 + [(sample(delta=0.5), 0.1, True, 3.0)])
    v = feed_est(rows).verdict()
    assert v["verdict"] == "collided"
    assert v["reason"].endswith("; the estimator was invalid 66.7 % of the time (2 s of 3 s "
                                "from its first innovation)")
    # one measurement and then none (p_dropout = 1): no innovation, the reason says so
    rows = [(sample(delta=8.0), 0.1, False, 0.0)] * 3 + [(sample(delta=60.0), 0.1, False, 0.0)]
    v = feed_est(rows).verdict()
    assert v["verdict"] == "lost"
    assert v["reason"].endswith("; the estimator had no innovation (no measurement after its "
                                "first): it only predicted"), v["reason"]
    # a noise adaptation above 2 (R_SCALE_NOTE) is named; at 1.9 it is not
    for top, named in ((9.4, True), (1.9, False)):   # a run that is not tracked
        obs = feed_est([(r, 0.01, True, 3.0) for r in settling()]
                       + [(sample(delta=5.0), 0.01, True, 3.0)], r_scale=top)
        est = obs.summary()["estimator"]
        assert est["r_scale_max"] == top
        reason = obs.verdict()["reason"]
        assert ("the estimator scaled its declared measurement noise by up to 9.4 (its "
                "innovations were larger than it expected: a noise declared too small, a "
                "latency not declared, or a prediction worse than its covariance)"
                in reason) is named, reason
    # an estimator without valid and nis outputs: diagnostics that need them are None
    obs = feed_est([(r, 0.01, True, None) for r in settling()],
                   columns=BASE + EST[:3])
    est = obs.summary()["estimator"]
    assert est["invalid_time"] is None and est["nis_mean"] is None
    assert est["error_p95_after_settling"]["delta"] == pytest.approx(0.01, rel=0.005)


# -- --save-state / --from-state of the new quantities ------------------------------------------
def split_feed(rows, k_split, strip=()):
    """Feed rows[:k_split + 1], save the state, resume a new observer at k_split, feed the rest.

    ``strip``: attribute names removed from the saved tree (a state of an older auv-cosim).
    """
    from orchestrator.auv.roles import Roles

    whole = feed_est(rows)
    first = feed_est(rows[:k_split + 1])
    tree = first.state()

    def drop(node):
        if isinstance(node, dict):
            for key in ("a", "d"):
                if key in node:
                    node[key] = [[k, drop(v)] for k, v in node[key] if k not in strip]
            for key in ("l", "t"):
                if key in node:
                    node[key] = [drop(v) for v in node[key]]
        return node

    tree = drop(tree)
    obs = MetricsObserver(delta_0=4.0, roles=Roles(estimator="estimator"))
    obs.start(fake_system(), list(BASE + EST))
    master = FakeMaster()
    obs.resume(k_split, float(k_split), master, tree)
    for k in range(k_split + 1, len(rows)):
        row, err, valid, nis = rows[k]
        master.values = dict(row)
        master.values.update({"estimator.delta": row["target.delta_true"] + err,
                              "estimator.alpha": 0.0, "estimator.beta": 0.0,
                              "estimator.valid": 1.0 if valid else 0.0,
                              "estimator.nis": 0.0 if nis is None else nis,
                              "target.sample_fresh": 0.0 if nis is None else 1.0})
        obs.observe(k, float(k), master)
    obs.finish("completed", None)
    return whole, obs


def split_rows():
    rows = [(sample(delta=5.0), 0.1, True, 0.0), (sample(delta=4.5), 0.1, True, 2.0),
            (sample(delta=4.01), 0.05, True, None), (sample(delta=0.9), 0.05, False, 4.0)]
    rows += [(sample(delta=4.0 + 0.001 * k), 0.001 * k, k % 3 != 0, 3.0 if k % 2 else None)
             for k in range(12)]
    return rows


def test_the_new_quantities_survive_save_and_resume():
    whole, resumed = split_feed(split_rows(), 7)
    assert resumed.summary() == whole.summary()
    assert resumed.verdict() == whole.verdict()
    assert whole.verdict()["verdict"] == "collided"


def test_an_older_state_without_the_new_quantities_is_accepted(caplog):
    """Without them (a state of the code before issue #28) the run resumes; what they measure
    covers only the resumed part, and a warning says so."""
    strip = ("safety_radius", "collision_time", "collision_value", "estimator", "settled",
             "pending", "window_last", "valid_last", "dwell", "candidate_entry", "nis_last")
    with caplog.at_level("WARNING"):
        whole, resumed = split_feed(split_rows(), 7, strip)
    assert "saved by an older auv-cosim" in caplog.text and "estimator" in caplog.text
    m, w = resumed.summary(), whole.summary()
    assert m["settling_time"] == w["settling_time"] and m["iae"] == w["iae"]
    assert m["collision_time"] is None and w["collision_time"] == 3.0   # before the resume
    assert m["estimator"]["nis_count"] < w["estimator"]["nis_count"]


# -- exit statuses ----------------------------------------------------------------------------
@pytest.mark.parametrize("status,verdict,code", [
    ("completed", "tracked", EXIT_OK),
    ("completed", None, EXIT_OK),
    ("completed", "not settled", EXIT_NOT_TRACKED),
    ("completed", "recovered", EXIT_NOT_TRACKED),
    ("completed", "lost", EXIT_NOT_TRACKED),
    ("completed", "collided", EXIT_NOT_TRACKED),
    ("completed", "diverged", EXIT_NOT_TRACKED),
    ("failed", "singular", EXIT_FAILED),
    ("interrupted", "interrupted", EXIT_INTERRUPTED),
])
def test_exit_status(status, verdict, code):
    summary = {"status": status, "verdict": None if verdict is None else {"verdict": verdict}}
    assert exit_status(summary) == code
    assert str(code) in (ROOT / "docs" / "verdicts.md").read_text()


# -- the [verdict] table of a scenario --------------------------------------------------------
PAPER_TEXT = resolve_scenario_path("paper").read_text()
PAPER_TEXT = PAPER_TEXT[:PAPER_TEXT.index("\n[verdict]")]  # the tests write their own table


def with_verdict(tmp_path, table: str) -> Path:
    path = tmp_path / "case.toml"
    path.write_text(PAPER_TEXT + "\n[verdict]\n" + table)
    return path


def line_of(path: Path, fragment: str) -> int:
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if fragment in ln)


def test_scenario_verdict_table_is_read_and_reported(tmp_path):
    path = with_verdict(tmp_path, "band = [0.1, 0.02, 0.02]\nsettle_within = 60.0\n"
                                  "lost_range = 30\ndiverged_command = 1e5\n")
    sc = load_scenario(path)
    assert sc.tables["verdict"] == VerdictCriteria((0.1, 0.02, 0.02), 60.0, 30.0, 1e5)
    assert sc.to_dict()["verdict"] == {"band": [0.1, 0.02, 0.02], "settle_within": 60.0,
                                       "lost_range": 30.0, "diverged_command": 1e5,
                                       "recover_within": None, "safety_radius": None,
                                       "settle_dwell": 1.0}
    sc = load_scenario(with_verdict(tmp_path, "recover_within = 10\n"))
    assert sc.tables["verdict"] == VerdictCriteria(recover_within=10.0)
    assert sc.to_dict()["verdict"]["recover_within"] == 10.0
    sc = load_scenario(with_verdict(tmp_path, "safety_radius = 0.5\nsettle_dwell = 0\n"))
    assert sc.tables["verdict"] == VerdictCriteria(safety_radius=0.5, settle_dwell=0.0)
    assert load_scenario("paper").tables["verdict"].recover_within is None
    # its table
    assert load_scenario("paper").tables["verdict"] == VerdictCriteria(settle_within=60.0)
    assert load_scenario("paper").to_dict()["verdict"]["lost_range"] is None


@pytest.mark.parametrize("table,key,fragment", [
    ("settle_witin = 60.0\n", "settle_witin",
     "unknown key 'settle_witin' in [verdict] (did you mean 'settle_within'?)"),
    ("band = [0.1, 0.02]\n", "band", "verdict.band = [0.1, 0.02] must be a list of three"),
    ("band = [0.1, -0.02, 0.02]\n", "band", "each value must be positive"),
    ("band = [0.1, \"x\", 0.02]\n", "band", "verdict.band = 'x' must be a finite number"),
    ("lost_range = -3.0\n", "lost_range", "verdict.lost_range = -3.0 m must be positive"),
    ("diverged_command = 0\n", "diverged_command", "verdict.diverged_command = 0 N or N.m"),
    ("settle_within = -1.0\n", "settle_within",
     "verdict.settle_within = -1.0 s must be after start = 0.0 s"),
    ("lost_range = \"far\"\n", "lost_range", "verdict.lost_range = 'far' must be a finite"),
    ("recover_within = -1.0\n", "recover_within",
     "verdict.recover_within = -1.0 s must be positive"),
    ("recover_within = 0\n", "recover_within", "verdict.recover_within = 0 s must be positive"),
    ("recover_within = inf\n", "recover_within",
     "verdict.recover_within = inf must be a finite number"),
    ("recover_within = \"10 s\"\n", "recover_within",
     "verdict.recover_within = '10 s' must be a finite number"),
    ("recover_witin = 10\n", "recover_witin",
     "unknown key 'recover_witin' in [verdict] (did you mean 'recover_within'?)"),
    ("safety_radius = 0\n", "safety_radius", "verdict.safety_radius = 0 m must be positive"),
    ("safety_radius = \"1 m\"\n", "safety_radius",
     "verdict.safety_radius = '1 m' must be a finite number"),
    ("settle_dwell = -0.5\n", "settle_dwell",
     "verdict.settle_dwell = -0.5 s must be 0 or positive"),
    ("settle_dwel = 1\n", "settle_dwel",
     "unknown key 'settle_dwel' in [verdict] (did you mean 'settle_dwell'?)"),
])
def test_bad_verdict_values_name_file_line_and_key(tmp_path, table, key, fragment):
    path = with_verdict(tmp_path, "band = [0.05, 0.01, 0.01]\n" * (key != "band") + table)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert fragment in msg, msg
    assert msg.startswith(f"{path}:{line_of(path, key + ' =')}:"), msg


def test_verdict_must_be_a_table(tmp_path):
    path = tmp_path / "case.toml"
    path.write_text("verdict = 3\n" + PAPER_TEXT)
    with pytest.raises(ScenarioError, match="verdict must be a table"):
        load_scenario(path)


# -- through the FMUs -------------------------------------------------------------------------
@pytest.mark.fmu
def test_paper_run_verdict_and_per_interval_extremes(built_fmus, tmp_path):
    """30 s of the paper's case (rows every 0.1 s, h = 0.01 s): tracked, settling at 15.8 s
    (measured; 15-17 s accepted); the :min/:max columns bracket every recorded value and hold
    the peak thrust that falls between the first two rows. Extremes and metrics come from the
    same every-step samples, and the reference run repeats the same arithmetic, so those
    comparisons are exact."""
    from helpers import fmu_dir, master_run

    from orchestrator.auv.plots import load_results, plot_results
    from orchestrator.run import run_scenario

    sc = load_scenario("paper", {"stop": 30.0})
    result = run_scenario(sc, tmp_path, fmu_dir(built_fmus), progress=False)
    v = result.summary["verdict"]
    assert v["verdict"] == "tracked" and 15.0 < v["time"] < 17.0, v
    assert v["reason"].endswith("band held to 30 s")
    r = load_results(tmp_path)
    assert len(r["time"]) == 301
    metrics = result.summary["metrics"]
    names = [f"controller.tau_{c}" for c in "uqr"]
    names += [f"{n}_demand" for n in names if f"{n}_demand" in r]
    for name in names:
        lo, hi, x = r[f"{name}:min"], r[f"{name}:max"], r[name]
        assert (lo <= x).all() and (x <= hi).all(), name
        assert lo[0] == hi[0] == x[0], name                 # the first row is t0 alone
        peak = max(abs(lo).max(), abs(hi).max())
        key = name.split(".")[1]
        if key.endswith("_demand"):
            assert peak == metrics["controls"][key[:-len("_demand")]]["demand_max_abs"]
        else:
            assert peak == metrics["controls"][key]["max_abs"], name
    # every point of the first 0.1 s, from a run that records them all
    ref = master_run(built_fmus, load_scenario("paper", {"stop": 1.0,
                                                         "record_interval": 0.01}))
    tau_u = ref.column("controller.tau_u")
    assert r["controller.tau_u:max"][1] == max(tau_u[1:11])
    assert r["controller.tau_u:min"][1] == min(tau_u[1:11])
    # the thrust peak lies between the rows at 0 and 0.1 s: the recorded rows miss it
    assert r["controller.tau_u:max"][1] > max(r["controller.tau_u"][0], r["controller.tau_u"][1])
    assert metrics["controls"]["tau_u"]["max_abs"] == r["controller.tau_u:max"][1]
    assert (tmp_path / "figures" / "fig8_control_efforts.png").exists()
    # an old results folder without the extremes columns still plots
    lines = (tmp_path / "results.csv").read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, c in enumerate(header) if ":" not in c]
    (tmp_path / "results.csv").write_text("\n".join(
        ",".join(ln.split(",")[i] for i in keep) for ln in lines) + "\n")
    assert "controller.tau_u:max" not in load_results(tmp_path)
    assert len(plot_results(tmp_path)) == 6


@pytest.mark.fmu
def test_cli_run_not_tracked_exits_3(built_fmus, tmp_path, capsys):
    """10 s of the paper's case: completes, but the errors settle only at 15.8 s."""
    from helpers import fmu_dir

    from orchestrator.cli import main

    code = main(["run", "paper", "--stop", "10", "--out", str(tmp_path), "--fmu-dir",
                 str(fmu_dir(built_fmus)), "--no-build", "--no-figures", "-q"])
    out = capsys.readouterr().out
    assert code == EXIT_NOT_TRACKED, out
    assert "verdict: not settled (" in out


@pytest.mark.fmu
@pytest.mark.closed_loop
def test_a_run_closer_than_the_safety_radius_is_collided_and_exits_3(built_fmus, tmp_path,
                                                                   capsys):
    """The paper's case closes from 8.66 m to its 4 m stand-off: with safety_radius = 4.5 m
    it is collided at the first point below 4.5 m (every point recorded: the verdict's time
    and range are that point's, exactly, as the same every-step samples feed both)."""
    from helpers import fmu_dir

    from orchestrator.auv.plots import load_results
    from orchestrator.cli import main

    path = with_verdict(tmp_path, "settle_within = 60.0\nsafety_radius = 4.5\n")
    path.write_text(path.read_text().replace("record_interval = 0.1", "record_interval = 0.01"))
    out = tmp_path / "out"
    code = main(["run", str(path), "--stop", "10", "--out", str(out), "--fmu-dir",
                 str(fmu_dir(built_fmus)), "--no-build", "--no-figures", "-q"])
    assert code == EXIT_NOT_TRACKED
    assert "verdict: collided (range " in capsys.readouterr().out
    import json

    summary = json.loads((out / "summary.json").read_text())
    v, m = summary["verdict"], summary["metrics"]
    r = load_results(out)
    delta = r["target.delta_true"]
    first = next(i for i, d in enumerate(delta) if d < 4.5)
    assert v["verdict"] == "collided" and v["time"] == r["time"][first]
    assert (m["collision_time"], m["collision_range"]) == (r["time"][first], delta[first])
    value, radius = distinct(delta[first], 4.5)
    closest = int(delta.argmin())
    assert v["reason"] == (f"range {value} m within the safety radius {radius} m at "
                           f"{r['time'][first]:.4g} s (closest {delta[closest]:.4g} m at "
                           f"{r['time'][closest]:.4g} s)")
    assert v["criteria"]["safety_radius"] == 4.5
    assert m["min_range"] == delta[closest] > 3.0  # it passes the radius, never near the target


@pytest.mark.fmu
@pytest.mark.closed_loop
def test_estimator_diagnostics_of_a_vehicle_run_agree_with_its_recorded_points(built_fmus,
                                                                              tmp_path):
    """vehicles/lag-0.1 for 20 s, every point recorded: the streamed percentiles after the
    first settling agree with numpy's nearest-rank ones of the recorded points to the
    sketch's 0.5 % (1 % for their ratio, the control share), the NIS mean with the mean of
    the recorded NIS at the fresh samples to 1e-12 (the same doubles, summed in another
    order), and every kpis.csv column of issue #28 is filled."""
    import numpy as np
    from helpers import fmu_dir

    from orchestrator.auv.kpis import QUANTILE_ACCURACY
    from orchestrator.auv.plots import load_results
    from orchestrator.run import run_scenario
    from orchestrator.study.columns import kpi_values

    sc = load_scenario(ROOT / "scenarios" / "vehicles" / "lag-0.1.toml",
                       {"stop": 20.0, "record_interval": 0.01})
    res = run_scenario(sc, tmp_path, fmu_dir(built_fmus), progress=False, figures=False)
    m = res.summary["metrics"]
    r = load_results(tmp_path)
    t = r["time"]
    t1 = m["first_settling_time"]
    assert t1 is not None and t1 < 18.0, t1            # measured: 12.97 s
    after = t >= t1 - 1e-9

    def p95(x):
        x = np.sort(np.abs(x[after]))
        return x[int(np.ceil(round(0.95 * len(x), 9))) - 1]

    acc = QUANTILE_ACCURACY
    track = p95(r["target.delta_true"] - 4.0)
    est = p95(r["estimator.delta"] - r["target.delta_true"])
    assert m["tracking_p95_after_settling"]["delta_minus_delta0"] == pytest.approx(track,
                                                                                   rel=acc)
    e = m["estimator"]
    assert e["error_p95_after_settling"]["delta"] == pytest.approx(est, rel=acc)
    assert m["control_share"]["delta"] == pytest.approx(track / est, rel=2 * acc)
    fresh = (r["target.sample_fresh"] >= 0.5) & (r["estimator.nis"] != 0.0)
    # 10 Hz from 0.1 s to 20 s: the sample at 0 s initialises; each measurement is applied at
    # its own instant under Gauss-Seidel (T1, input_timing 1)
    assert e["nis_count"] == int(fresh.sum()) == 200
    assert e["nis_mean"] == pytest.approx(float(r["estimator.nis"][fresh].mean()), rel=1e-12)
    assert e["first_innovation_time"] == pytest.approx(0.1, abs=1e-9)
    valid = r["estimator.valid"][t >= 0.1 - 1e-9]   # from the first innovation
    assert e["invalid_time"] == pytest.approx(0.01 * float((valid < 0.5)[:-1].sum()),
                                              abs=1e-9)
    assert (e["n_restarts"] is None) == ("estimator.n_restarts" not in r)
    row = kpi_values(m)
    for name in ("tracking_p95_delta", "est_p95_delta", "est_p95_alpha", "nis_mean",
                 "nis_consistent", "est_invalid_time", "est_invalid_fraction",
                 "control_share_delta", "control_share_alpha", "control_share_beta",
                 "min_range_time"):
        assert row[name] is not None, name
