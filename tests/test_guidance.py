"""Error dynamics (9), (11), (13) against finite differences, and the virtual laws (10)-(14)."""

from __future__ import annotations

import math

import pytest

from components import guidance
from components.guidance import Guard, virtual_laws
from components.plant import rotation
from components.sensor import body_error, target_velocity_body, tracking_variables

GAINS = dict(delta_0=4.0, k_delta=1.5, k_beta=4.8, k_alpha=4.8, d_min=0.05, delta_min=0.1)


def random_case(rng):
    p = [rng.uniform(-20, 20) for _ in range(3)]
    p_d = [pi + rng.uniform(-15, 15) for pi in p]
    theta, psi = rng.uniform(-0.8, 0.8), rng.uniform(-3.0, 3.0)
    nu = [rng.uniform(-1.5, 1.5) for _ in range(3)] + [rng.uniform(-0.4, 0.4) for _ in range(2)]
    v_d = [rng.uniform(-1.0, 1.0) for _ in range(3)]
    return p, p_d, theta, psi, nu, v_d


def tracking_along_path(case, t):
    """(delta, alpha, beta) after moving for t along the kinematics (1) and the target path."""
    p, p_d, theta, psi, nu, v_d = case
    R = rotation(theta, psi)
    pt = [p[i] + t * sum(R[i][k] * nu[k] for k in range(3)) for i in range(3)]
    th = theta + t * nu[3]
    ps = psi + t * nu[4] / math.cos(theta)
    pdt = [p_d[i] + t * v_d[i] for i in range(3)]
    return tracking_variables(*body_error(pt, th, ps, pdt))


def test_error_dynamics_match_finite_differences(rng):
    """(9), (11), (13) as printed are the time derivatives of (4) along (1).

    Central differences with eps = 1e-5 s have truncation error eps^2 |f'''| / 6 and
    round-off ~1e-16 |f| / eps; for ranges down to ~1 m |f'''| reaches ~1e2 |f'|, so the
    tolerance is 1e-6 relative to max(1, |f'|): far above both errors and far below the size
    of any sign or bracket error (O(0.1) relative).
    """
    eps = 1e-5
    for _ in range(50):
        case = random_case(rng)
        p, p_d, theta, psi, nu, v_d = case
        delta, alpha, beta = tracking_variables(*body_error(p, theta, psi, p_d))
        chi = target_velocity_body(theta, psi, v_d)
        plus, minus = tracking_along_path(case, eps), tracking_along_path(case, -eps)
        fd = [(a - b) / (2 * eps) for a, b in zip(plus, minus)]
        u, v, w, q, r = nu
        d_dot = guidance.delta_dot(delta, alpha, beta, u, v, w, *chi)
        b_dot = guidance.beta_dot(delta, alpha, beta, theta, u, v, w, q, r, *chi)
        a_dot = guidance.alpha_dot(delta, alpha, beta, theta, u, v, q, r, chi[0], chi[1])
        assert abs(d_dot - fd[0]) < 1e-6 * max(1.0, abs(fd[0]))
        assert abs(a_dot - fd[1]) < 1e-6 * max(1.0, abs(fd[1]))
        assert abs(b_dot - fd[2]) < 1e-6 * max(1.0, abs(fd[2]))


def test_virtual_laws_impose_first_order_error_dynamics(rng):
    """With u = u_c, q = q_c, r = r_c each error obeys its target law (10), (12), (14)."""
    checked = 0
    for _ in range(200):
        p, p_d, theta, psi, nu, v_d = random_case(rng)
        delta, alpha, beta = tracking_variables(*body_error(p, theta, psi, p_d))
        chi = target_velocity_body(theta, psi, v_d)
        u, v, w, q, r = nu
        u_c, q_c, r_c, flags = virtual_laws(delta, alpha, beta, theta, u, v, w, q, r, *chi,
                                            **GAINS)
        if flags:
            continue  # near a singular set the guard changes the law on purpose
        checked += 1
        d_dot = guidance.delta_dot(delta, alpha, beta, u_c, v, w, *chi)
        b_dot = guidance.beta_dot(delta, alpha, beta, theta, u, v, w, q_c, r, *chi)
        a_dot = guidance.alpha_dot(delta, alpha, beta, theta, u, v, q, r_c, chi[0], chi[1])
        # exact algebra; 1e-9 covers round-off of the divisions by small denominators
        assert abs(d_dot + 1.5 * (delta - 4.0)) < 1e-9
        assert abs(b_dot + 4.8 * beta) < 1e-9
        assert abs(a_dot + 4.8 * alpha) < 1e-9
    assert checked > 150


def test_printed_eq10_is_wrong_and_corrected_one_is_not(rng):
    """The printed (10) (all signs negative) does not give delta_dot = -k (delta - delta_0)."""
    p, p_d, theta, psi, nu, v_d = random_case(rng)
    delta, alpha, beta = tracking_variables(*body_error(p, theta, psi, p_d))
    chi1, chi2, chi3 = target_velocity_body(theta, psi, v_d)
    u, v, w, q, r = nu
    cb, sb, ca, sa = math.cos(beta), math.sin(beta), math.cos(alpha), math.sin(alpha)
    printed = (-1.5 * (delta - 4.0) - v * cb * sa - w * sb - chi1 * cb * ca - chi2 * cb * sa
               - chi3 * sb) / (cb * ca)
    d_dot = guidance.delta_dot(delta, alpha, beta, printed, v, w, chi1, chi2, chi3)
    assert abs(d_dot + 1.5 * (delta - 4.0)) > 1e-3


@pytest.mark.parametrize("alpha,beta,theta,delta,flag", [
    (math.pi / 2, 0.1, 0.0, 5.0, Guard.COS_BETA_COS_ALPHA | Guard.COS_ALPHA),
    (0.2, 0.1, 0.0, 0.0, Guard.DELTA),
    (0.2, math.pi / 2, 0.0, 5.0, Guard.COS_BETA_COS_ALPHA | Guard.COS_BETA),
    (0.0, math.pi / 4, math.pi / 4, 5.0, Guard.HEADING),
])
def test_guards_keep_commands_finite_and_flag_them(alpha, beta, theta, delta, flag):
    u_c, q_c, r_c, flags = virtual_laws(delta, alpha, beta, theta, 0.5, 0.1, -0.1, 0.05, 0.02,
                                        0.3, 0.2, 0.1, **GAINS)
    assert all(math.isfinite(x) for x in (u_c, q_c, r_c))
    assert flags & flag == flag
    # the floored denominators bound the commands: |numerator| <= ~10 here, d_min = 0.05,
    # delta_min = 0.1 m, so |command| <= 10 / (0.05 * 0.05 * 0.1) at the very worst
    assert max(abs(u_c), abs(q_c), abs(r_c)) < 10 / (0.05 * 0.05 * 0.1)


def test_safe_den_keeps_sign():
    assert guidance.safe_den(-1e-9, 0.05) == -0.05
    assert guidance.safe_den(0.0, 0.05) == 0.05
    assert guidance.safe_den(0.3, 0.05) == 0.3
