"""Observed order of the fixed-step integrators (log-log fit of the global error)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.integrators import ORDERS, integrate, substeps_for


def oscillator(t, x):
    # x'' + x = cos(2t): non-autonomous, so the time argument of each stage is exercised
    return [x[1], -x[0] + math.cos(2.0 * t)]


def exact(t):
    # x(0) = 1, x'(0) = 0: x = (4/3) cos t - (1/3) cos 2t
    return (4.0 / 3.0) * math.cos(t) - math.cos(2.0 * t) / 3.0


@pytest.mark.parametrize("method", ["euler", "heun", "rk4"])
def test_observed_order(method):
    t_end = 2.0
    ns = [20, 40, 80, 160, 320]
    errors = []
    for n in ns:
        x = integrate(oscillator, 0.0, [1.0, 0.0], t_end, n, method)
        errors.append(abs(x[0] - exact(t_end)))
    slope = np.polyfit(np.log([t_end / n for n in ns]), np.log(errors), 1)[0]
    # the fitted slope must match the theoretical order within 0.15 (asymptotic regime)
    assert abs(slope - ORDERS[method]) < 0.15, (method, slope, errors)


def test_integrate_does_not_mutate_input():
    x0 = [1.0, 0.0]
    integrate(oscillator, 0.0, x0, 0.5, 5)
    assert x0 == [1.0, 0.0]


@pytest.mark.parametrize("h,max_sub,n", [(0.01, 0.01, 1), (0.05, 0.01, 5), (0.03, 0.01, 3),
                                         (0.011, 0.01, 2), (0.001, 0.01, 1)])
def test_substeps_for(h, max_sub, n):
    assert substeps_for(h, max_sub) == n
