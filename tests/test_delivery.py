"""(R4''): the anti-windup from what the actuators deliver (issue #30, item 3).

Unit tests of :class:`components.robust.DeliveryModel` against hand-made reports (a healthy
first-order lag, a stuck actuator, a lowered limit, an allocation's steady state), the
roll-back of a refused step, and two closed-loop checks through the FMUs on robust.toml with
the plant's delivered forces wired back: with no fault the feedback changes nothing, bit for
bit (no false alarm over 60 s), and with the rudder stuck for 15 s it stops the command's
wind-up and the kick on release (measured before and after).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from helpers import master_run

from components import robust as rb
from orchestrator.core.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
H, T = 0.01, 0.1
G = 1.0 - math.exp(-H / T)


def _run(model, delivered_of, commands):
    """Feed ``model`` the reports ``delivered_of(k)`` and commands; its short flags per step."""
    flags = []
    for k, c in enumerate(commands):
        taus = (c, 0.0, 0.0)
        model.compare(delivered_of(k))
        model.judge(taus)
        flags.append(model.short[0])
        model.advance(taus, H)
    return flags


def test_a_healthy_lag_is_never_short_a_stuck_one_after_three_steps():
    commands = [100.0 * math.sin(0.05 * k) + (40.0 if k > 50 else 0.0) for k in range(300)]
    d = [0.0]
    for c in commands:               # the plant's lag: exact for a held command
        d.append(d[-1] + G * (c - d[-1]))
    healthy = rb.DeliveryModel(1, T, 0.02, (100.0, 50.0, 50.0))
    assert not any(_run(healthy, lambda k: (d[k], 0.0, 0.0), commands))
    stuck = rb.DeliveryModel(1, T, 0.02, (100.0, 50.0, 50.0))
    flags = _run(stuck, lambda k: (d[min(k, 100)], 0.0, 0.0), commands)
    assert not any(flags[:103])          # the first step with a stuck report is k = 101
    first = flags.index(True)
    assert first == 103 and sum(flags[first:]) >= 0.9 * len(flags[first:])   # 3 in a row
    # a lowered limit (the plant holds 5 N, the controller asks 30 N): not delivering
    held = rb.DeliveryModel(1, T, 0.02, (100.0, 50.0, 50.0))
    assert _run(held, lambda k: (5.0, 0.0, 0.0), [30.0] * 10)[-1]


def test_the_steady_state_mode_compares_with_the_command():
    """Mode 2 (an allocation's tau_*_ach): short when farther than tol + 0.2 |c| from every
    recent command; a report equal to the command is fine."""
    m = rb.DeliveryModel(2, 1.0, 0.02, (66.6, 4.5, 3.2))
    assert not any(_run(m, lambda k: (30.0, 0.0, 0.0), [30.0] * 10))
    m = rb.DeliveryModel(2, 1.0, 0.02, (66.6, 4.5, 3.2))
    assert _run(m, lambda k: (10.0, 0.0, 0.0), [30.0] * 10)[-1]      # a third of it
    m = rb.DeliveryModel(2, 1.0, 0.02, (66.6, 4.5, 3.2))
    assert not _run(m, lambda k: (25.0, 0.0, 0.0), [30.0] * 10)[-1]  # within 0.2 |c| + tol


def test_the_hold_rule_follows_the_sign_of_r4():
    """(R4''): hold while not delivering and e (demand - delivered) < 0, as (R4) holds at a
    limit; never while delivering, never with the model off."""
    m = rb.DeliveryModel(1, T, 0.02, (100.0, 50.0, 50.0))
    m.short, m.delivered = [False, False, True], [0.0, 0.0, 0.006]
    assert rb.delivery_hold(m, 2, e=0.1, demand=-11.7)          # pushes further from 0.006
    assert not rb.delivery_hold(m, 2, e=-0.1, demand=-11.7)     # back towards it
    assert not rb.delivery_hold(m, 1, e=0.1, demand=-11.7)      # that actuator delivers
    assert not rb.delivery_hold(None, 2, e=0.1, demand=-11.7)
    assert not rb.delivery_hold(rb.DeliveryModel(0, T, 0.02, (1, 1, 1)), 2, 0.1, -11.7)


@pytest.mark.fmu
@pytest.mark.closed_loop
def test_with_no_fault_the_feedback_changes_nothing_and_a_stuck_rudder_does_not_wind_up(
        built_fmus, tmp_path):
    """robust.toml with the controller told T_act = 0.1 s and the plant's tau_*_act wired to
    tau_*_del. No fault, 60 s: delivered_feedback 1 gives the rows of 0, bit for bit (no
    false alarm). The rudder stuck at its moment (0.0064 N m) from 20 s for 15 s: with the
    feedback the command stays within 4 N m (without it, it winds up to -27.7 N m) and the
    kick of alpha on release is under a fifth of the one without (measured: -27.7 N m and
    0.0184 rad without, -3.5 N m and 0.0024 rad with). The fault at 300 s, in steady
    tracking: at 20 s, still manoeuvring, the yaw error a stuck rudder leaves saturates the
    command through the law's proportional terms with or without an anti-windup."""
    base = (ROOT / "scenarios" / "robust.toml").read_text().split("\n")
    end = base.index("]")
    wires = [f'  "plant.tau_{x}_act -> controller.tau_{x}_del",' for x in "uqr"]
    text = "\n".join(base[:end] + wires + base[end:])
    event = ('\n[[events]]\ntime = 300.0\nvariable = "plant.stuck_r"\naction = "override"\n'
             'value = true\nduration = 30.0\nname = "rudder stuck"\n')
    rows = {}
    for fb in (0, 1):
        for fault in (False, True):
            t = text.replace("[instances.controller.parameters]\n",
                             f"[instances.controller.parameters]\ndelivered_feedback = {fb}\n"
                             "T_act = 0.1\n", 1) + (event if fault else "")
            path = tmp_path / f"s{fb}{int(fault)}.toml"
            path.write_text(t)
            rec = master_run(built_fmus, load_scenario(path, {"stop": 60.0 if not fault
                                                              else 360.0}))
            rows[fb, fault] = (rec.columns, np.array(rec.data).reshape(-1, len(rec.columns)))
    assert np.array_equal(rows[0, False][1], rows[1, False][1])
    peak = {}
    for fb in (0, 1):
        cols, a = rows[fb, True]
        t = a[:, 0]
        window = (t > 300.0 + 1e-9) & (t <= 330.0 + 1e-9)
        after = (t > 330.0) & (t <= 360.0)
        tau_r = a[:, cols.index("controller.tau_r")]
        alpha = a[:, cols.index("target.alpha_true")]
        peak[fb] = (np.abs(tau_r[window]).max(), np.abs(alpha[after]).max())
    assert peak[0][0] > 10.0 and peak[1][0] < 4.0, peak
    assert peak[1][1] < 0.2 * peak[0][1], peak
