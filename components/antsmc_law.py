"""The ANTSMC law of one velocity channel: the pieces (21)-(47) both modes compose.

Cao et al. (2020), "Dynamic controller design", as corrected in ``docs/equations.md``: the
terms of the NTSM surface (24) and of the control law (41) (:func:`ntsm_terms`), the state of
one of the u, q, r loops (:class:`Channel`: command filter, integral, adaptive gains, RBF
network), the sums of the networks' inputs (47) for (39) (:func:`nn_input_sums`,
:func:`nn_sums`) and one channel's error, surface, network and demand (:func:`channel_law`).
The paper's mode (:class:`components.controller.AntsmcController`) and the robust mode
(:mod:`components.robust_mode`) are two compositions of these.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from typing import Any, List, Optional, Sequence, Tuple

from .rbf import RbfNetwork

__all__ = ["Channel", "channel_law", "nn_input_sums", "nn_sums", "ntsm_terms"]


def ntsm_terms(e: float, mu: float, ratio: float) -> Tuple[float, float, float]:
    """Terms of (24), (36) and (41) for one channel.

    Parameters
    ----------
    e : float
        Velocity error e_i (21).
    mu : float
        Surface gain mu_i.
    ratio : float
        p_i / q_i in (1, 2).

    Returns
    -------
    s_term : float
        (1/mu) |e|^(p/q) sign(e), the non-integral part of S_i (24).
    rho : float
        (1/mu) (p/q) |e|^(p/q - 1) >= 0, the factor of (25), (36), (47).
    cancel : float
        mu (q/p) |e|^(2 - p/q) sign(e), so that the first term of (41) is -M_i * cancel and
        rho * cancel = e (the cancellation of e in (25)).
    """
    ae = abs(e)
    if ae == 0.0:
        return 0.0, 0.0, 0.0
    a1 = ae ** (ratio - 1.0)              # one power: |e|^(p/q) = a1 |e|, |e|^(2-p/q) = |e| / a1
    s_term = a1 * e / mu                  # sign(e) |e|^(p/q) / mu
    rho = ratio * a1 / mu
    cancel = mu * e / (a1 * ratio)        # sign(e) mu (q/p) |e|^(2 - p/q)
    return s_term, rho, cancel


class Channel:
    """State of one of the u, q, r loops."""

    __slots__ = ("kappa", "mu", "ratio", "gamma", "g_lambda", "g_k", "g_W", "M", "net",
                 "x_cf", "integral", "lam", "k", "lam0", "k0", "W0", "tau_max", "rate_max",
                 "rho_min", "S_dead", "lam_min", "lam_max", "k_min", "k_max", "W_max", "W_norm",
                 "cf_gain")

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters)
    STATE_FIXED = frozenset({
        "kappa", "mu", "ratio", "gamma", "g_lambda", "g_k", "g_W", "M", "lam0", "k0", "W0",
        "tau_max", "rate_max", "rho_min", "S_dead", "lam_min", "lam_max", "k_min", "k_max",
        "W_max"})

    def __init__(self, p: Any, i: str, n_inputs: int) -> None:
        self.kappa = getattr(p, f"kappa_{i}")
        self.mu = getattr(p, f"mu_{i}")
        self.ratio = int(getattr(p, f"p_{i}")) / int(getattr(p, f"q_{i}"))
        self.gamma = getattr(p, f"gamma_{i}")
        self.g_lambda = getattr(p, f"gamma_lambda_{i}")
        self.g_k = getattr(p, f"gamma_k_{i}")
        self.g_W = getattr(p, f"gamma_W_{i}")
        self.M = getattr(p, f"M_{i}")  # m11, m55, m66 of (41)
        self.net = RbfNetwork(n_inputs, int(getattr(p, f"nn_nodes_{i}")),
                              getattr(p, f"nn_c_min_{i}"), getattr(p, f"nn_c_max_{i}"),
                              getattr(p, f"nn_width_{i}"), getattr(p, f"nn_W0_{i}"))
        self.x_cf = 0.0
        self.integral = 0.0
        self.lam = self.lam0 = getattr(p, f"lambda_0_{i}")
        self.k = self.k0 = getattr(p, f"k_0_{i}")
        self.W0 = getattr(p, f"nn_W0_{i}")
        self.W_norm = abs(self.W0) * math.sqrt(self.net.n_nodes)
        self.tau_max = getattr(p, f"tau_{i}_max")
        self.rate_max = getattr(p, f"{i}_cf_rate_max")
        self.rho_min = getattr(p, f"rho_min_{i}")
        self.S_dead = getattr(p, f"S_dead_{i}")
        self.lam_min = getattr(p, f"lambda_min_{i}")
        self.lam_max = getattr(p, f"lambda_max_{i}")
        if int(p.mode) == 1 and self.lam < self.lam_min:
            self.lam = self.lam0 = self.lam_min    # (R7): lambda_hat in [lambda_min, lambda_max]
        self.k_min = getattr(p, f"k_min_{i}")
        self.k_max = getattr(p, f"k_max_{i}")
        if int(p.mode) == 1 and self.k < self.k_min:
            self.k = self.k0 = self.k_min          # (R7): k_hat in [k_min, k_max] from t0
        self.W_max = getattr(p, f"W_max_{i}")
        self.cf_gain = (0.0, 0.0, 0.0)  # (h, kappa, 1 - exp(-h / kappa)) of (18)-(20)


def nn_input_sums(u: float, v: float, w: float, q: float, r: float, theta: float
                   ) -> Tuple[float, float, float, float, float, float]:
    """sum(x_i) and sum(x_i^2) of the three networks' inputs (47), but the last input, for (39).

    x_u = [u, v, w, q, r, u_cf_dot], x_q = [u, w, q, theta, q_cf_dot], x_r = [u, v, r,
    r_cf_dot]: these sums depend on the controller's inputs only (cached with the virtual
    laws); :func:`nn_sums` adds the filter derivatives. Summed left to right as
    :meth:`RbfNetwork.activations` sums them, so :meth:`RbfNetwork.activations_from_sums`
    gives the same sigma to the bit.

    Returns
    -------
    tuple of float
        (s1_u, s2_u, s1_q, s2_q, s1_r, s2_r) without the last inputs.
    """
    uv, uu_vv = u + v, u * u + v * v
    return (uv + w + q + r, uu_vv + w * w + q * q + r * r,
            u + w + q + theta, u * u + w * w + q * q + theta * theta,
            uv + r, uu_vv + r * r)


def nn_sums(base: Sequence[float], du: float, dq: float, dr: float
             ) -> Tuple[float, float, float, float, float, float]:
    """The sums of (47) for (39): :func:`nn_input_sums` with the filter derivatives added.

    ``base`` from :func:`nn_input_sums`; u_cf_dot, q_cf_dot, r_cf_dot are the last terms of
    the left-to-right sums.

    Returns
    -------
    tuple of float
        (s1_u, s2_u, s1_q, s2_q, s1_r, s2_r).
    """
    s1u, s2u, s1q, s2q, s1r, s2r = base
    return s1u + du, s2u + du * du, s1q + dq, s2q + dq * dq, s1r + dr, s2r + dr * dr


def channel_law(ch: Channel, x: float, s1: float, s2: float, use_nn: bool
                 ) -> Tuple[float, float, float, float, Optional[List[float]], float, float]:
    """One channel's error (21), surface (24), network (39)-(40) and law (41).

    Returns ``(e, S, tanh(gamma S), rho, sigma, f_hat, tau_demand)`` for the measured
    velocity ``x`` and the sums ``s1``, ``s2`` of the network inputs (:func:`nn_sums`;
    ``sigma`` is None without the network).
    """
    # C doubles where compiled (components/native.py); Python ignores a local's annotation
    e: float; s_term: float; rho: float; cancel: float; S: float; th: float  # noqa: E702
    f_hat: float; x_cf: float; integral: float; M: float; lam: float; k: float  # noqa: E702
    x_cf, integral, M, lam, k = ch.x_cf, ch.integral, ch.M, ch.lam, ch.k
    e = x - x_cf                                                # (21)
    s_term, rho, cancel = ntsm_terms(e, ch.mu, ch.ratio)
    S = integral + s_term                                       # (24)
    th = math.tanh(ch.gamma * S)
    if use_nn:
        sigma, f_hat = ch.net.estimate(s1, s2)                  # (39), (40)
    else:
        sigma, f_hat = None, 0.0
    return e, S, th, rho, sigma, f_hat, -M * cancel - lam * th - k * S + f_hat  # (41)
