"""Unit tests of the ANTSMC controller (18)-(47) and the RBF network (38)-(40)."""

from __future__ import annotations

import math

import pytest

from components import controller
from components.antsmc_law import ntsm_terms
from components.controller import AntsmcController
from components.rbf import RbfNetwork
from components.variables import InputError, ParameterError

OUT = {name: i for i, name in enumerate(controller.OUTPUT_NAMES)}


def inputs(delta=10.0, alpha=0.0, beta=0.0, chi=(0.0, 0.0, 0.0), u=0.0, v=0.0, w=0.0, q=0.0,
           r=0.0, theta=0.0):
    return [delta, alpha, beta, *chi, u, v, w, q, r, theta]


def test_filters_are_integrated_exactly():
    """x_cf follows kappa x_cf_dot + x_cf = x_c exactly for a held x_c, even with h = 2 kappa.

    Explicit Euler at h = 2 kappa would oscillate (x_cf - x_c flips sign each step).
    Tolerance 1e-12: exact arithmetic up to round-off of ~10 multiplications.
    """
    ctrl = AntsmcController()
    h, kappa = 0.02, 0.01
    a = ctrl.evaluate(inputs(delta=10.0))       # u_c = 1.5 (10 - 4) = 9 m/s, u_cf(0) = u_c(0)
    assert a[OUT["u_cf"]] == a[OUT["u_c"]] == pytest.approx(9.0, abs=1e-12)
    ctrl.advance(h)
    for n in range(1, 6):
        b = ctrl.evaluate(inputs(delta=6.0))    # u_c = 3 m/s
        expected = 3.0 + (9.0 - 3.0) * math.exp(-(n - 1) * h / kappa)
        assert abs(b[OUT["u_cf"]] - expected) < 1e-12
        assert abs(b[OUT["u_cf_dot"]] - (3.0 - expected) / kappa) < 1e-9
        ctrl.advance(h)


@pytest.mark.parametrize("e", [0.3, -0.3, 1e-6, -1e-6, 2.5, -2.5])
def test_sign_term_cancels_e_in_eq25(e):
    """rho * cancel = e, so with lambda = k = 0, f = 0 and no network, S_dot = 0 in (25)."""
    mu, ratio = 2.0, 9.0 / 7.0
    _, rho, cancel = ntsm_terms(e, mu, ratio)
    M = 90.46
    tau = -M * cancel                  # first term of (41)
    S_dot = e + rho / M * tau          # (25) with f = tau_e = 0
    assert abs(S_dot) < 1e-12 * max(1.0, abs(e))
    # the printed (41) without sign(e) only cancels e for e > 0
    printed = -M * mu / ratio * abs(e) ** (2 - ratio)
    assert (abs(e + rho / M * printed) < 1e-12) == (e > 0)


def test_surface_24():
    s_term, rho, _ = ntsm_terms(-0.5, 0.4, 9 / 7)
    assert s_term == pytest.approx(-(0.5 ** (9 / 7)) / 0.4, rel=1e-15)
    assert rho == pytest.approx((9 / 7) * 0.5 ** (2 / 7) / 0.4, rel=1e-15)
    assert ntsm_terms(0.0, 0.4, 9 / 7) == (0.0, 0.0, 0.0)


def surge_loop(params, f, seconds=20.0, h=0.01):
    """Close the surge loop on m11 u_dot = tau_u - f (f an unknown constant force)."""
    ctrl = AntsmcController(params)
    M = ctrl.p.M_u
    u, history = 0.0, []
    for _ in range(int(round(seconds / h))):
        y = ctrl.evaluate(inputs(delta=4.5, u=u))   # u_c = 1.5 * 0.5 = 0.75 m/s, held
        ctrl.advance(h)
        u += h * (y[OUT["tau_u"]] - f) / M
        history.append(y)
    return history


def test_weight_law_sign_underestimated_f_makes_estimate_grow():
    """With f underestimated (W_hat = 0, f = 20 N), S goes negative and W_hat . sigma grows.

    The printed sign of (47) would drive the estimate negative, away from f.
    """
    hist = surge_loop({"gamma_lambda_u": 0.0, "gamma_k_u": 0.0}, f=20.0)
    f_hat = [y[OUT["f_hat_u"]] for y in hist]
    assert min(y[OUT["S_u"]] for y in hist[:50]) < 0.0
    assert f_hat[0] == 0.0 and f_hat[-1] > 5.0
    assert all(b >= a - 1e-12 for a, b in zip(f_hat, f_hat[1:500]))
    # the velocity error is driven to a small neighbourhood of 0
    assert abs(hist[-1][OUT["u_e"]]) < 0.02


def test_adaptive_gains_grow_and_switches_freeze_them():
    hist = surge_loop({}, f=20.0, seconds=5.0)
    assert hist[-1][OUT["lambda_hat_u"]] > 0.0 and hist[-1][OUT["k_hat_u"]] > 0.0
    frozen = surge_loop({"adaptation_enabled": False, "lambda_0_u": 1.0, "k_0_u": 2.0}, f=20.0,
                        seconds=5.0)
    assert {y[OUT["lambda_hat_u"]] for y in frozen} == {1.0}
    assert {y[OUT["k_hat_u"]] for y in frozen} == {2.0}
    assert {y[OUT["f_hat_u"]] for y in frozen} == {0.0}
    no_nn = surge_loop({"nn_enabled": False}, f=20.0, seconds=5.0)
    assert {y[OUT["f_hat_u"]] for y in no_nn} == {0.0}


def test_evaluate_has_no_side_effects():
    ctrl = AntsmcController()
    ctrl.evaluate(inputs())
    ctrl.advance(0.01)
    a = ctrl.evaluate(inputs(u=0.2, alpha=0.1))
    b = ctrl.evaluate(inputs(u=0.2, alpha=0.1))
    assert a == b


def test_advance_needs_an_evaluation():
    ctrl = AntsmcController()
    with pytest.raises(InputError, match="advance"):
        ctrl.advance(0.01)


def test_nan_input_is_named():
    with pytest.raises(InputError, match="input beta = nan is not finite"):
        AntsmcController().evaluate(inputs(beta=float("nan")))


@pytest.mark.parametrize("overrides,fragment", [
    ({"p_u": 8}, "p_u = 8 must be a positive odd integer"),
    ({"q_r": 9}, "p_r/q_r = 9/9 = 1 must lie in the open interval (1, 2)"),
    ({"p_q": 15}, "p_q/q_q = 15/7 = 2.143 must lie in the open interval (1, 2)"),
    ({"delta_0": 0.0}, "delta_0 = 0.0 is outside the allowed range (0, inf)"),
    ({"kappa_r": -0.01}, "kappa_r = -0.01 is outside the allowed range (0, inf)"),
    ({"nn_width_q": 0.0}, "nn_width_q = 0.0 is outside the allowed range (0, inf)"),
    ({"nn_nodes_u": 0}, "nn_nodes_u = 0 is outside the allowed range [1, 200]"),
    ({"nn_c_min_u": 3.0}, "nn_c_max_u = 2.0 is below nn_c_min_u = 3.0"),
    ({"gamma_W_u": -1.0}, "gamma_W_u = -1.0 is outside the allowed range [0, inf)"),
])
def test_bad_parameters_are_named(overrides, fragment):
    with pytest.raises(ParameterError) as err:
        controller.make_controller_params(overrides)
    assert fragment in str(err.value)
    assert str(err.value).startswith("controller: ")


def test_rbf_network():
    net = RbfNetwork(2, 3, -1.0, 1.0, 0.5, w0=2.0)
    assert net.centres == [-1.0, 0.0, 1.0]
    sigma = net.activations([0.0, 0.0])
    assert sigma[1] == 1.0 and sigma[0] == pytest.approx(math.exp(-2 / 0.25), rel=1e-15)
    assert net.output(sigma) == pytest.approx(2.0 * sum(sigma), rel=1e-15)
    net.update(sigma, gain=-1.0, h=0.1)
    assert net.weights[1] == pytest.approx(1.9, rel=1e-15)
