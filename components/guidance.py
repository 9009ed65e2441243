"""Line-of-sight guidance: error dynamics (9), (11), (13) and virtual laws (10), (12), (14).

Cao et al. (2020), "Kinematic controller design", as corrected in ``docs/equations.md``:
(10) as printed has wrong signs and (14) closes its bracket too early; the forms below follow from
(9), (11), (13) with delta_dot = -k_delta (delta - delta_0), beta_dot = -k_beta beta and
alpha_dot = -k_alpha alpha. Here u, v, w are the over-ground body velocities and chi is the target
velocity in {B} (7).

Singular denominators and what the guard does
---------------------------------------------
The laws divide by cb ca (10), ca (12), delta (12), (14), delta cb (14) and
tan(theta) tan(beta) ca - 1 (14). Each denominator d is replaced by
``copysign(max(|d|, d_min), d)`` (sign kept, magnitude floored at ``d_min``; the range by
``delta_min``). Away from the singular sets the laws are exact; near them the commands stay
finite (bounded by |numerator| / d_min) instead of overflowing, and :class:`Guard` flags which
floor was active so the host can see it.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from typing import Tuple


class Guard:
    """Bit flags of the denominators that hit their floor (output ``guard`` of the controller)."""

    COS_BETA_COS_ALPHA = 1   # (10): cb ca
    COS_ALPHA = 2            # (12): ca
    DELTA = 4                # (12), (14): delta
    COS_BETA = 8             # (14): cb
    HEADING = 16             # (14): tan(theta) tan(beta) ca - 1


def safe_den(d: float, d_min: float) -> float:
    """``d`` with its magnitude floored at ``d_min`` and its sign kept (0 counts as +)."""
    if abs(d) >= d_min:
        return d
    return d_min if d >= 0.0 else -d_min


def delta_dot(delta: float, alpha: float, beta: float, u: float, v: float, w: float,
              chi1: float, chi2: float, chi3: float) -> float:
    """Range dynamics (9) [m/s] (delta is not needed; kept for a uniform signature)."""
    cb, sb, ca, sa = math.cos(beta), math.sin(beta), math.cos(alpha), math.sin(alpha)
    return (-u * cb * ca - v * cb * sa + w * sb
            + chi1 * cb * ca + chi2 * cb * sa - chi3 * sb)


def beta_dot(delta: float, alpha: float, beta: float, theta: float, u: float, v: float,
             w: float, q: float, r: float, chi1: float, chi2: float, chi3: float) -> float:
    """Vertical bearing dynamics (11) [rad/s]."""
    cb, sb, ca, sa = math.cos(beta), math.sin(beta), math.cos(alpha), math.sin(alpha)
    return (-q * ca - r * math.tan(theta) * sa
            + sb * ca * (u - chi1) / delta + sb * sa * (v - chi2) / delta
            + cb * (w - chi3) / delta)


def alpha_dot(delta: float, alpha: float, beta: float, theta: float, u: float, v: float,
              q: float, r: float, chi1: float, chi2: float) -> float:
    """Horizontal bearing dynamics (13) [rad/s]."""
    cb, ca, sa = math.cos(beta), math.cos(alpha), math.sin(alpha)
    tb = math.tan(beta)
    return (r * (math.tan(theta) * tb * ca - 1.0)
            + (u - chi1) * sa / (delta * cb)
            - q * tb * sa + (-v + chi2) * ca / (delta * cb))


def virtual_laws(delta: float, alpha: float, beta: float, theta: float,
                 u: float, v: float, w: float, q: float, r: float,
                 chi1: float, chi2: float, chi3: float,
                 delta_0: float, k_delta: float, k_beta: float, k_alpha: float,
                 d_min: float, delta_min: float) -> Tuple[float, float, float, int]:
    """Virtual surge, pitch-rate and yaw-rate commands (10), (12), (14), corrected.

    Parameters
    ----------
    delta : float
        Range [m].
    alpha, beta : float
        Bearings (4) [rad].
    theta : float
        Pitch angle [rad].
    u, v, w : float
        Body velocities over ground [m/s].
    q, r : float
        Pitch and yaw rates [rad/s].
    chi1, chi2, chi3 : float
        Target velocity in {B} (7) [m/s].
    delta_0 : float
        Stand-off range [m].
    k_delta, k_beta, k_alpha : float
        Kinematic gains [1/s].
    d_min : float
        Floor of the trigonometric denominators [-].
    delta_min : float
        Floor of the range in denominators [m].

    Returns
    -------
    u_c : float
        Surge command [m/s], (10).
    q_c : float
        Pitch-rate command [rad/s], (12).
    r_c : float
        Yaw-rate command [rad/s], (14).
    guard : int
        :class:`Guard` flags of the floors that were active.
    """
    cb, sb, ca, sa = math.cos(beta), math.sin(beta), math.cos(alpha), math.sin(alpha)
    flags = 0
    # the guarded denominators: safe_den written out (the same comparisons; a NaN is floored
    # but not flagged, as before)
    den_u = cb * ca
    if not abs(den_u) >= d_min:
        if abs(den_u) < d_min:
            flags |= Guard.COS_BETA_COS_ALPHA
        den_u = d_min if den_u >= 0.0 else -d_min
    den_q = ca
    if not abs(ca) >= d_min:
        if abs(ca) < d_min:
            flags |= Guard.COS_ALPHA
        den_q = d_min if ca >= 0.0 else -d_min
    if delta < delta_min:
        flags |= Guard.DELTA
    den_cb = cb
    if not abs(cb) >= d_min:
        if abs(cb) < d_min:
            flags |= Guard.COS_BETA
        den_cb = d_min if cb >= 0.0 else -d_min
    dl = delta if delta >= delta_min else delta_min
    dlcb = dl * den_cb
    tb = sb / den_cb
    tt = math.tan(theta)
    # (10)
    u_c = (k_delta * (delta - delta_0) - v * cb * sa + w * sb
           + chi1 * cb * ca + chi2 * cb * sa - chi3 * sb) / den_u
    # (12)
    q_c = (k_beta * beta - r * tt * sa + sb * ca * (u - chi1) / dl
           + sb * sa * (v - chi2) / dl + cb * (w - chi3) / dl) / den_q
    # (14), with the last term inside the bracket
    heading = tt * tb * ca - 1.0
    if abs(heading) < d_min:
        flags |= Guard.HEADING
    r_c = (-k_alpha * alpha + q * tb * sa - (u - chi1) * sa / dlcb
           - (chi2 - v) * ca / dlcb) / safe_den(heading, d_min)
    return u_c, q_c, r_c, flags
