"""Range/bearing sensor: tracking variables (3)-(5) and target velocity in {B} (7).

Cao et al. (2020), eqs. (3)-(5), (7), with atan2 in (4) as the design note prescribes:

* e_B = R(theta, psi)^T (p_d - p) = (x_e, y_e, z_e)                          (3)
* delta = |e_B|, beta = -atan2(z_e, hypot(x_e, y_e)), alpha = atan2(y_e, x_e)  (4)
* x_e = delta cb ca, y_e = delta cb sa, z_e = -delta sb                       (5)
* chi = R^T p_d_dot                                                            (7)

:class:`SensorModel` adds what a real sonar/USBL would: Gaussian noise, a constant bias, a sample
period with hold, random dropouts (the last sample is held), a latency (a sample is shown
``latency`` seconds after it was taken) and, optionally, no velocity measurement (range and
bearings only: chi = 0), all driven by a seeded ``random.Random`` so a run is repeatable.
Noise-free, undelayed, every communication point, by default.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
import random
from types import SimpleNamespace
from typing import Any, List, Mapping, Optional, Sequence, Tuple

from .target import PARAMETERS as TARGET_PARAMETERS
from .target import check_params as _check_target
from .variables import boolean, integer, make_params, real

NAME = "target"
Vec3 = Tuple[float, float, float]


def to_body(theta: float, psi: float, a: float, b: float, c: float) -> Vec3:
    """R(theta, psi)^T (a, b, c): an {I} vector expressed in {B}, as in (3) and (7)."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return (ct * cp * a + ct * sp * b - st * c,
            -sp * a + cp * b,
            st * cp * a + st * sp * b + ct * c)


def body_error(p: Sequence[float], theta: float, psi: float, p_d: Sequence[float]) -> Vec3:
    """Body-frame position error (x_e, y_e, z_e) of (3) [m].

    Parameters
    ----------
    p : sequence of float
        AUV position (xi, eta, zeta) in {I} [m].
    theta, psi : float
        AUV pitch and yaw [rad].
    p_d : sequence of float
        Target position (xi_d, eta_d, zeta_d) in {I} [m].
    """
    return to_body(theta, psi, p_d[0] - p[0], p_d[1] - p[1], p_d[2] - p[2])


def tracking_variables(x_e: float, y_e: float, z_e: float) -> Tuple[float, float, float]:
    """(delta [m], alpha [rad], beta [rad]) of (4) from the body-frame error (3).

    Uses atan2, so alpha is in (-pi, pi] and beta in [-pi/2, pi/2]; at delta = 0 both are 0.
    """
    delta = math.sqrt(x_e * x_e + y_e * y_e + z_e * z_e)
    beta = -math.atan2(z_e, math.hypot(x_e, y_e))
    alpha = math.atan2(y_e, x_e)
    return delta, alpha, beta


def error_from_tracking(delta: float, alpha: float, beta: float) -> Vec3:
    """Inverse map (5): (x_e, y_e, z_e) [m] from (delta, alpha, beta)."""
    cb = math.cos(beta)
    return delta * cb * math.cos(alpha), delta * cb * math.sin(alpha), -delta * math.sin(beta)


def target_velocity_body(theta: float, psi: float, v_d: Sequence[float]) -> Vec3:
    """Chi = (chi1, chi2, chi3) of (7): target velocity in {B} [m/s]."""
    return to_body(theta, psi, v_d[0], v_d[1], v_d[2])


def measure_true(p: Sequence[float], theta: float, psi: float, p_d: Sequence[float],
                 v_d: Sequence[float]) -> Tuple[float, float, float, float, float, float]:
    """Noise-free (delta, alpha, beta, chi1, chi2, chi3) from poses, (3), (4), (7).

    The same numbers as :func:`body_error`, :func:`tracking_variables` and
    :func:`target_velocity_body`, with R(theta, psi) evaluated once for (3) and (7).
    """
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    ctcp, ctsp, stcp, stsp = ct * cp, ct * sp, st * cp, st * sp
    a, b, c = p_d[0] - p[0], p_d[1] - p[1], p_d[2] - p[2]
    x_e = ctcp * a + ctsp * b - st * c                                  # (3)
    y_e = -sp * a + cp * b
    z_e = stcp * a + stsp * b + ct * c
    delta, alpha, beta = tracking_variables(x_e, y_e, z_e)              # (4)
    a, b, c = v_d[0], v_d[1], v_d[2]
    return (delta, alpha, beta, ctcp * a + ctsp * b - st * c,           # (7)
            -sp * a + cp * b, stcp * a + stsp * b + ct * c)


MAX_LATENCY = 60.0  # s, upper bound of the latency parameter (bounds the pending samples)
DUE_TOLERANCE = 1e-9  # s: a sample taken at t_j is due at t >= t_j + latency - this

_P = "parameter"
SENSOR_PARAMETERS = (
    real("sigma_delta", _P, 0.0, "m", "std of the Gaussian range noise", "chosen", low=0.0,
         tunable=True),
    real("sigma_alpha", _P, 0.0, "rad", "std of the Gaussian bearing noise on alpha", "chosen",
         low=0.0, tunable=True),
    real("sigma_beta", _P, 0.0, "rad", "std of the Gaussian bearing noise on beta", "chosen",
         low=0.0, tunable=True),
    real("sigma_chi", _P, 0.0, "m/s", "std of the Gaussian noise on each chi_i", "chosen",
         low=0.0, tunable=True),
    real("bias_delta", _P, 0.0, "m", "constant range bias", "chosen", tunable=True),
    real("bias_alpha", _P, 0.0, "rad", "constant bias on alpha", "chosen", tunable=True),
    real("bias_beta", _P, 0.0, "rad", "constant bias on beta", "chosen", tunable=True),
    real("T_s", _P, 0.0, "s", "sample period (0: a new sample at every communication point, "
         "else at least 1e-9 s); outputs are held between samples", "chosen", low=0.0),
    real("p_dropout", _P, 0.0, "1", "probability that a sample is lost (the last one is held; "
         "1: every sample is lost, a blackout)", "chosen", low=0.0, high=1.0, tunable=True),
    integer("seed", 1, "seed of the noise and dropout generator", "chosen", low=0),
    boolean("measure_chi", True, "measure the target velocity chi (7); False: range and "
            "bearings only (a sonar/USBL): chi1..chi3 are not measured: 0, sigma_chi is "
            "ignored", "chosen"),
    real("latency", _P, 0.0, "s", "measurement delay: a sample taken at t_j is shown from the "
         "first communication point at or after t_j + latency and held until the next one; "
         "until the first is due the outputs show the sample taken at t0 (a placeholder, "
         "sample_fresh = 0)", "chosen", low=0.0, high=MAX_LATENCY),
)

# The TargetSensor component = target trajectory + sensor
PARAMETERS = TARGET_PARAMETERS + SENSOR_PARAMETERS

_I = "input"
INPUTS = (
    real("xi", _I, 95.0, "m", "AUV position xi in {I}", "(3)"),
    real("eta", _I, 95.0, "m", "AUV position eta in {I}", "(3)"),
    real("zeta", _I, 95.0, "m", "AUV position zeta (depth) in {I}", "(3)"),
    real("theta", _I, 0.0, "rad", "AUV pitch angle", "(3), (7)"),
    real("psi", _I, 0.0, "rad", "AUV yaw angle", "(3), (7)"),
)

_O = "output"
OUTPUTS = (
    real("delta", _O, 0.0, "m", "measured range AUV-target", "(4)"),
    real("alpha", _O, 0.0, "rad", "measured bearing in the horizontal plane", "(4)"),
    real("beta", _O, 0.0, "rad", "measured bearing in the vertical plane", "(4)"),
    real("chi1", _O, 0.0, "m/s", "target velocity in {B}, x_B component", "(7)"),
    real("chi2", _O, 0.0, "m/s", "target velocity in {B}, y_B component", "(7)"),
    real("chi3", _O, 0.0, "m/s", "target velocity in {B}, z_B component", "(7)"),
    real("xi_d", _O, 100.0, "m", "target position xi in {I} (true)", "(49)"),
    real("eta_d", _O, 100.0, "m", "target position eta in {I} (true)", "(49)"),
    real("zeta_d", _O, 100.0, "m", "target position zeta in {I} (true)", "(49)"),
    real("xi_d_dot", _O, 0.5, "m/s", "target velocity xi in {I} (true)", "(49)"),
    real("eta_d_dot", _O, 0.5, "m/s", "target velocity eta in {I} (true)", "(49)"),
    real("zeta_d_dot", _O, 0.5, "m/s", "target velocity zeta in {I} (true)", "(49)"),
    real("delta_true", _O, 0.0, "m", "noise-free range", "(4)"),
    real("alpha_true", _O, 0.0, "rad", "noise-free alpha", "(4)"),
    real("beta_true", _O, 0.0, "rad", "noise-free beta", "(4)"),
    real("sample_fresh", _O, 1.0, "1", "1 if a new measurement is shown at this instant (taken "
         "now, or latency ago), 0 if it is held (between samples, dropped, or none due yet)",
         "chosen"),
)

INPUT_NAMES = tuple(v.name for v in INPUTS)
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)


def make_sensor_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated target + sensor parameters; see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, _check_target)


def sample_index(k: int, t: float, t0: float, T_s: float) -> int:
    """Index of the sample that is current at communication point ``k`` (time ``t``).

    With ``T_s = 0`` every communication point is a sample instant (index ``k``); otherwise the
    samples are at ``t0 + j T_s`` (a tolerance of 1e-9 periods absorbs round-off).
    """
    if T_s <= 0.0:
        return k
    return int(math.floor((t - t0) / T_s + 1e-9))


class SensorModel:
    """Noisy, sampled, delayed measurement of (4) and (7) (pure, no FMI).

    Parameters
    ----------
    params : namespace
        Sensor parameters (see :data:`SENSOR_PARAMETERS`).

    Notes
    -----
    A sample is taken at the first communication point of each sample index
    (:func:`sample_index`), from the noise-free values at that point, with the noise, bias and
    dropout draw of its index. It is shown from the first point ``t >= t_j + latency`` (less
    :data:`DUE_TOLERANCE`) and held until the next one is shown; a dropped sample is never
    shown. Before the first sample is due, the first sample taken is shown as a placeholder
    (not fresh). The samples taken and not yet shown wait in a plain list, trimmed as they
    are shown (at most latency / min(T_s, h) + 1 entries).

    The evaluation at a communication point is computed from the state at the end of the
    previous point, and the state moves on (the point's sample is queued, the samples shown
    are trimmed) only when a later point is evaluated. So calling :meth:`measure` again at the
    same point (the host re-set the inputs at the same instant) recomputes the sample taken
    there from the new inputs with the same noise draw (it replaces it, never queues it
    twice), and the number of evaluations does not change the random sequence.
    """

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters)
    STATE_FIXED = frozenset({
        "measure_chi", "latency", "noise_free", "exact"})

    #: FMU state schema (:func:`components.state.shape_problem`): the queue of samples grows
    STATE_VARIABLE = frozenset({"_pending"})

    def __init__(self, params: Any) -> None:
        self.p = params
        self.measure_chi = bool(getattr(params, "measure_chi", True))
        self.latency = float(getattr(params, "latency", 0.0))
        sigma_chi = params.sigma_chi if self.measure_chi else 0.0  # ignored without chi
        self.noise_free = (params.sigma_delta == params.sigma_alpha == params.sigma_beta
                           == sigma_chi == params.p_dropout == 0.0)
        # noise-free and unbiased: the measurement is the true value (no per-sample arithmetic)
        self.exact = self.noise_free and (params.bias_delta == params.bias_alpha
                                          == params.bias_beta == 0.0)
        # committed state: as at the end of the last point before the current one
        self._index: Optional[int] = None  # index of the last sample taken (queued)
        self._pending: List[Tuple[float, Tuple[float, ...], bool]] = []  # (t_j, values, dropped)
        self._shown: Optional[Tuple[float, ...]] = None  # values shown (None: none due yet)
        # the current point (recomputed by a re-evaluation, committed at the next point)
        self._point: Optional[int] = None
        self._new: Optional[Tuple[float, Tuple[float, ...], bool]] = None  # taken here
        self._due = 0  # leading samples of pending + [new] that are due here (shown or lost)
        self._out: Optional[Tuple[float, ...]] = None  # values shown here
        self._fresh = False
        # the index of the last sample drawn (a re-evaluation does not draw again)
        self._new_index: Optional[int] = None
        self._noise = (0.0,) * 6
        self._uniform = 1.0

    def draws(self, index: int) -> Tuple[Tuple[float, ...], float]:
        """Standard-normal noise (6 values) and a uniform draw for sample ``index``.

        A pure function of (seed, index), so the sequence does not depend on how often or at
        which instants the host evaluates the sensor (string seeds are hashed with SHA-512 by
        ``random.Random``, stable across Python versions).
        """
        rng = random.Random(f"antsmc-sensor:{int(self.p.seed)}:{index}")
        g = rng.gauss
        return (g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0),
                g(0.0, 1.0)), rng.random()

    def values(self, true: Sequence[float], noise: Sequence[float]) -> Tuple[float, ...]:
        """Measured (delta, alpha, beta, chi1, chi2, chi3) from the noise-free values.

        ``noise``: the six standard-normal draws of the sample; delta is clipped at 0; chi is 0
        without ``measure_chi``.
        """
        p = self.p
        if self.exact:
            # the general formula below with zero bias and noise: + 0.0 (turns -0.0 into 0.0)
            delta, alpha, beta, chi1, chi2, chi3 = true
            if not self.measure_chi:
                return max(0.0, delta + 0.0), alpha + 0.0, beta + 0.0, 0.0, 0.0, 0.0
            return (max(0.0, delta + 0.0), alpha + 0.0, beta + 0.0, chi1 + 0.0, chi2 + 0.0,
                    chi3 + 0.0)
        n = noise
        delta = true[0] + p.bias_delta + p.sigma_delta * n[0]
        alpha = true[1] + p.bias_alpha + p.sigma_alpha * n[1]
        beta = true[2] + p.bias_beta + p.sigma_beta * n[2]
        if not self.measure_chi:
            return max(0.0, delta), alpha, beta, 0.0, 0.0, 0.0
        return (max(0.0, delta), alpha, beta, true[3] + p.sigma_chi * n[3],
                true[4] + p.sigma_chi * n[4], true[5] + p.sigma_chi * n[5])

    def sample(self, k: int, t: float, t0: float, true: Sequence[float]
               ) -> Tuple[Tuple[float, ...], bool]:
        """The measurement at communication point ``k`` (time ``t``, start ``t0``).

        The one call of the FMU adapter and the direct loop: :func:`sample_index` and
        :meth:`measure`.
        """
        T_s = self.p.T_s
        index = k if T_s <= 0.0 else sample_index(k, t, t0, T_s)
        return self.measure(index, k, true, t)

    def measure(self, index: int, point: int, true: Sequence[float], t: float = 0.0
                ) -> Tuple[Tuple[float, ...], bool]:
        """Measured (delta, alpha, beta, chi1, chi2, chi3) shown at point ``point``.

        Parameters
        ----------
        index : int
            Sample index (:func:`sample_index`); non-decreasing between calls.
        point : int
            Communication-point counter: the sample is taken at the first point of its index;
            later points with the same index hold it.
        true : sequence of float
            Noise-free values from :func:`measure_true` at this point.
        t : float
            Time of the point [s] (non-decreasing); only the latency uses it.

        Returns
        -------
        values : tuple of float
            The measurement shown (held if no new sample is due or it was dropped; before
            the first is due, the first sample taken).
        fresh : bool
            True if a sample is shown for the first time at this point.
        """
        pending = self._pending
        if point != self._point:  # a new point: the last one's results become the state
            new = self._new
            if new is not None:
                self._index = self._new_index
                self._new = None
                if self._due > len(pending):  # due where it was taken (no latency)
                    pending.clear()
                else:
                    pending.append(new)
                    if self._due:
                        del pending[:self._due]
            elif self._due:
                del pending[:self._due]
            self._due = 0
            if self._fresh:
                self._shown = self._out
            self._point = point
            if index == self._index and not pending:  # between samples, none waiting: hold
                self._out, self._fresh = self._shown, False
                return self._shown, False
        new = None
        if index != self._index:  # the first point of a sample index: take the sample
            if index != self._new_index:
                self._new_index = index
                # noise-free: skip the generator (its draws would be multiplied by 0 anyway)
                self._noise, self._uniform = ((0.0,) * 6, 1.0) if self.noise_free \
                    else self.draws(index)
            # the first sample is never dropped (there is nothing to hold)
            dropped = self._uniform < self.p.p_dropout and self._index is not None
            new = (t, self.values(true, self._noise), dropped)
        self._new = new
        if not pending and not self.latency:  # no latency: the new sample is due at once
            self._due = 1 if new is not None else 0
            shown = new[1] if new is not None and not new[2] else None
        else:  # the leading samples of pending + [new] that are due; the last kept is shown
            limit = t - self.latency + DUE_TOLERANCE
            due, shown = 0, None
            for entry in pending:
                if entry[0] > limit:
                    break
                due += 1
                if not entry[2]:
                    shown = entry[1]
            else:
                if new is not None and new[0] <= limit:
                    due += 1
                    if not new[2]:
                        shown = new[1]
            self._due = due
        if shown is not None:
            out, fresh = shown, True
        elif self._shown is not None:
            out, fresh = self._shown, False  # hold
        else:  # nothing due yet: the first sample taken, as a placeholder
            out, fresh = (pending[0][1] if pending else new[1]), False  # type: ignore[index]
        self._out, self._fresh = out, fresh
        return out, fresh
