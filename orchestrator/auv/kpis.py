"""Streaming key performance indicators of a tracking run (pure Python, constant memory).

One accumulator, :class:`TrackingAccumulator`, is updated at every communication point with
the three tracking errors (delta - delta_0 [m], alpha [rad], beta [rad]) and the control
inputs; its :meth:`~TrackingAccumulator.summary` gives every metric of the run. Memory does not
grow with the run's length: each quantity is a running sum, maximum or remembered time.

Definitions (samples (t_k, x_k), k = 0 .. n-1)

Inside the band
    A sample is inside if all three |errors| are <= their band values (a NaN is outside).
    Between samples the state of a sample holds until the next one (zero-order hold): an
    entry or exit happens at the time of the first sample inside or outside.
Settling time
    The time after which all three |errors| stay inside the band (each <= its band value) to
    the end: the time of the last entry into the band, or ``None`` if the last sample is
    outside. Streaming: the time of the latest entry is remembered, and forgotten at each exit.
First settling time and excursions
    ``first_settling_time``: the time of the first entry into the band that is then held for
    the dwell ``settle_dwell`` (default 0 here, 1 s in a run: ``verdict.settle_dwell``): the
    first sample inside, t_e, whose stretch inside lasts at least the dwell, i.e. the next
    exit (the first sample outside, t_x) has t_x - t_e >= dwell, or there is none (a stretch
    still inside at the last sample counts, however short: so first_settling_time <=
    settling_time whenever the run is settled). A pass through the band during an overshoot
    that is shorter than the dwell is not a settling. ``None``: no entry held. An
    *excursion* is a run of samples outside the band after the first settling: it
    starts at its exit (the first sample outside, at t_exit) and ends at its re-entry (the
    next sample inside, at t_in); by the zero-order hold it lasts t_in - t_exit. After the
    first settling: ``band_exits`` is the number of excursions; ``time_out_of_band`` their
    total duration, the one still open at the end counted up to the last sample;
    ``worst_excursion`` per error the max |error| over the samples of the excursions (None
    per error if the band was never left; a NaN sticks); ``longest_recovery`` the longest
    recovery of a closed excursion (None if none closed), each counted by
    :func:`recovery_time`: t_in - t_exit, or from the end of a fault that was on during the
    excursion if that is later (a fault is a scenario event with a duration; issue #30: the
    fault's own duration never counts against ``recover_within``, an excursion that closes
    while a fault is still on counts 0); ``open_excursion`` whether the last
    sample is outside (an excursion still open), ``open_excursion_duration`` its duration so
    far, t_last - t_exit (None if not open). Before the first settling nothing is counted;
    if the errors never entered the band, ``band_exits``, ``time_out_of_band`` and
    ``open_excursion`` are None too.
Integrals
    Trapezoidal: IAE = int |e| dt, ISE = int e^2 dt, ITAE = int (t - t_0) |e| dt; per control
    input the energy int tau^2 dt and RMS = sqrt(energy / (t_n-1 - t_0)).
Recovery after an event (:class:`EventRecovery`, issues #19, #30)
    Each scenario event opens a window that lasts to the next event (or the end). In it:
    ``peak`` per error the max |error|; ``left_band`` whether a sample was outside;
    ``back_in_band`` whether its last sample is inside, ``settled_after`` its last entry into
    the band minus the event's time (0 if the band was never left in it, None if not back in
    the band at its end). Every excursion after the first event
    is charged to the window in which its recovery clock starts (:func:`recovery_time`: its
    exit, or the end of a fault on during it; of several events at one time, the last owns
    the window): ``recovery_time`` the longest recovery charged to the window (0 if none),
    ``None`` if an excursion charged to it is still open at the end; ``recovered`` no
    excursion charged to it is open at the end or, with ``recover_within``, took longer. The
    verdict's ``recovered`` asks the same of every excursion after the first settling, with
    the same clock, so the two agree for excursions after the first event.
After settling: percentiles (:class:`QuantileSketch`, :class:`SettledWindow`)
    The samples from the first settling (its entry t_e included) to the end. Per error the
    95th percentile of |error| over those samples, ``tracking_p95_after_settling``: the true
    tracking error |delta_true - delta_0|, |alpha_true|, |beta_true| of the noise-free
    signals. A percentile p is the nearest-rank one, the r-th smallest sample with r =
    ceil(p n / 100), estimated by a sketch with relative accuracy :data:`QUANTILE_ACCURACY`
    (its estimate x' of the exact x has |x' - x| <= 0.005 x; |e| < :data:`ZERO_BELOW` counts
    as 0; a NaN or inf sample makes a percentile that reaches it NaN). Memory is bounded by
    the number of buckets, ln(max / min) / ln(gamma), not by the run's length.
Estimator diagnostics (:class:`EstimatorStats`, with an estimator role)
    Estimation error per channel: the estimator's delta - delta_true [m], alpha - alpha_true,
    beta - beta_true [rad] (the bearing differences wrapped to (-pi, pi]); its p95 after
    settling (as above), ``error_p95_after_settling``. NIS: the mean of the estimator's
    ``nis`` at the samples where a measurement was processed (the sensor's ``sample_fresh``
    is 1; without that output, where ``nis`` changed), leaving out an NIS of exactly 0 (the
    initialisation (E7), or the raw mode: no innovation); with n such samples of a 3-d
    measurement, n * mean is chi-square with 3 n degrees of freedom for a consistent filter
    (Bar-Shalom, Li and Kirubarajan 2001, Sec. 5.4.2, the time-average NIS test): its 95 %
    two-sided bounds of the mean are ``nis_bounds`` (Wilson-Hilferty), ``nis_consistent``
    whether the mean is inside. Invalid time: the time (zero-order hold) with ``valid`` <
    0.5, counted from the first innovation (the first processed measurement with an NIS
    other than 0: before it the filter is initialising), over the run and after the first
    settling (with its fraction of the time after settling). ``n_restarts``: the final value
    of that output, when the estimator has one; ``r_scale_max``: the largest value of its
    ``r_scale`` (the factor its noise adaptation put on the declared noise).
    ``control_share`` per channel: the tracking p95 over the estimation p95 after settling
    (1: the vehicle is as far from the stand-off as its estimate is from the truth; the
    controller adds nothing to what the estimate carries; None when the estimation p95 is 0).
Safety
    ``min_range`` and ``min_range_time``: the smallest range delta_true and its time;
    ``collision_time`` and ``collision_range``: the first sample with delta < the safety
    radius, and its range (None: never that close, or no radius given).
Total variation
    sum_k |tau_k+1 - tau_k| [N or N m]: how much the command moves (chattering).
At the limit
    A sample counts at the limit if |tau| >= 0.999 tau_max (only when a limit > 0 is given).
"""

from __future__ import annotations

import bisect
import math
from typing import Any, Dict, Optional, Sequence, Tuple

ERROR_NAMES = ("delta_minus_delta0", "alpha", "beta")
CHANNELS = ("delta", "alpha", "beta")  # estimation error and control share, per channel
CONTROL_NAMES = ("tau_u", "tau_q", "tau_r")
QUANTILE_ACCURACY = 0.005  # relative accuracy of the percentiles (QuantileSketch)
ZERO_BELOW = 1e-12     # |e| below this counts as 0 in a percentile
P95 = 95.0             # the percentile of the after-settling KPIs
NIS_DOF = 3            # dimension of the measurement (delta, alpha, beta) (E3)
NIS_CONFIDENCE = 0.95  # two-sided probability of the time-average NIS bounds
_Z975 = 1.959963984540054  # the standard normal's 97.5 % quantile
AT_LIMIT = 0.999       # |tau| >= AT_LIMIT * tau_max counts as saturated
TIME_EPS = 1e-9        # s: a sample at t >= after - TIME_EPS counts as "after"
_INF = math.inf


def after_key(prefix: str, after: float) -> str:
    """Summary key of a quantity taken after ``after`` seconds, e.g. ``max_after_60s``."""
    return f"{prefix}_after_{after:g}s"


class SignalStats:
    """Running statistics of one control input tau(t).

    Parameters
    ----------
    after : float
        Time [s] from which ``mean_abs_after_<after>s`` is averaged.
    limit : float, optional
        Saturation limit [N or N m]; if > 0, the fraction of samples at the limit is kept.
    alarm : float, optional
        Magnitude [N or N m] whose first exceedance (or the first non-finite sample) is
        remembered (:attr:`alarm_time`, :attr:`alarm_value`); default: only non-finite.
    """

    __slots__ = ("after", "limit", "alarm", "n", "t_first", "t_last", "x_last", "max_abs",
                 "energy", "total_variation", "sum_abs_after", "n_after", "n_at_limit",
                 "n_nonfinite", "alarm_time", "alarm_value", "_at_limit", "_after")
    #: what it makes of its parameters (a state file's must equal them: shape_problem)
    STATE_FIXED = frozenset({"after", "limit", "alarm", "_at_limit", "_after"})

    def __init__(self, after: float = 60.0, limit: Optional[float] = None,
                 alarm: Optional[float] = None) -> None:
        self.after = after
        self.limit = limit if limit is not None and limit > 0.0 else None
        self.alarm = _INF if alarm is None else float(alarm)
        self._at_limit = _INF if self.limit is None else AT_LIMIT * self.limit
        self._after = after - TIME_EPS
        self.n = 0
        self.t_first = self.t_last = self.x_last = 0.0
        self.max_abs = 0.0
        self.energy = self.total_variation = self.sum_abs_after = 0.0
        self.n_after = self.n_at_limit = self.n_nonfinite = 0
        self.alarm_time: Optional[float] = None
        self.alarm_value: Optional[float] = None

    def update(self, t: float, x: float) -> None:
        """Add the sample tau(t) = x (times strictly increasing)."""
        a = abs(x)
        if self.n:
            xp = self.x_last
            self.energy += 0.5 * (xp * xp + x * x) * (t - self.t_last)
            self.total_variation += abs(x - xp)
        else:
            self.t_first = t
        self.n += 1
        self.t_last, self.x_last = t, x
        if a > self.max_abs:
            self.max_abs = a
        if t >= self._after:
            self.sum_abs_after += a
            self.n_after += 1
        if a >= self._at_limit:
            self.n_at_limit += 1
        if not a <= self.alarm or a == _INF:  # above the alarm level, infinite or NaN
            if a != a or a == _INF:
                self.n_nonfinite += 1
            if self.alarm_time is None:
                self.alarm_time, self.alarm_value = t, x

    def summary(self) -> Dict[str, Any]:
        """Statistics so far (JSON-ready).

        Keys: ``max_abs``, ``rms``, ``energy``, ``mean_abs_after_<after>s`` (None if no sample
        is that late), ``total_variation``, ``non_finite_samples``, and ``limit`` and
        ``fraction_at_limit`` when a limit is set. ``max_abs`` is NaN if a NaN was seen.
        """
        duration = self.t_last - self.t_first
        out: Dict[str, Any] = {
            "max_abs": self.max_abs if self.n_nonfinite == 0 or self.max_abs == _INF
            else math.nan,
            "rms": (math.sqrt(self.energy / duration) if duration > 0
                    else abs(self.x_last)),
            "energy": self.energy,
            after_key("mean_abs", self.after): (self.sum_abs_after / self.n_after
                                                if self.n_after else None),
            "total_variation": self.total_variation,
            "non_finite_samples": self.n_nonfinite,
        }
        if self.limit is not None:
            out["limit"] = self.limit
            out["fraction_at_limit"] = self.n_at_limit / self.n if self.n else None
        return out


def chi2_mean_bounds(n: int, dof: int = NIS_DOF,
                     confidence: float = NIS_CONFIDENCE) -> Optional[Tuple[float, float]]:
    """Two-sided bounds of the mean of ``n`` NIS values of a consistent filter.

    n * mean is chi-square with n * dof degrees of freedom (Bar-Shalom, Li and Kirubarajan
    2001, Sec. 5.4.2); its quantiles by the Wilson-Hilferty cube-root approximation,
    k (1 - 2 / (9 k) +- z sqrt(2 / (9 k)))^3 with k = n dof (relative error below 1e-3 for
    k >= 30, 2e-8 at k = 18000; 0.16 for the lower bound at k = 3: tests/test_kpis.py).
    Only ``confidence`` = 0.95 is tabulated (z = 1.96).

    Parameters
    ----------
    n : int
        Number of NIS values (processed measurements).
    dof : int
        Dimension of each measurement [1].
    confidence : float
        Probability inside the bounds (0.95).

    Returns
    -------
    (float, float) or None
        (low, high) bounds of the mean [1]; None when n < 1.
    """
    if confidence != NIS_CONFIDENCE:
        raise ValueError(f"confidence {confidence!r}: only {NIS_CONFIDENCE} is tabulated")
    if n < 1:
        return None
    k = float(n * dof)
    c, s = 1.0 - 2.0 / (9.0 * k), _Z975 * math.sqrt(2.0 / (9.0 * k))
    return max(0.0, k * (c - s) ** 3) / n, k * (c + s) ** 3 / n


def wrap_angle(x: float) -> float:
    """``x`` [rad] wrapped to [-pi, pi) (a bearing difference)."""
    return (x + math.pi) % (2.0 * math.pi) - math.pi


class QuantileSketch:
    """Percentiles of non-negative samples in bounded memory, to a relative accuracy.

    Logarithmic buckets (the DDSketch of Masson, Rim and Lee, "DDSketch: a fast and
    fully-mergeable quantile sketch with relative-error guarantees", VLDB 2019): a sample x >
    0 falls into bucket i = ceil(log_gamma x), gamma = (1 + a) / (1 - a), whose value
    2 gamma^i / (gamma + 1) is within a relative a of every x in it. Samples below
    :data:`ZERO_BELOW` count as 0, NaN and inf apart (a percentile that reaches them is NaN).

    Parameters
    ----------
    accuracy : float
        Relative accuracy a of the percentiles (default :data:`QUANTILE_ACCURACY`).
    """

    __slots__ = ("accuracy", "log_gamma", "bins", "zeros", "nonfinite", "n")
    STATE_FIXED = frozenset({"accuracy", "log_gamma"})
    STATE_VARIABLE = frozenset({"bins"})  # the buckets filled so far

    def __init__(self, accuracy: float = QUANTILE_ACCURACY) -> None:
        self.accuracy = accuracy
        self.log_gamma = math.log((1.0 + accuracy) / (1.0 - accuracy))
        self.bins: Dict[int, int] = {}
        self.zeros = 0
        self.nonfinite = 0
        self.n = 0

    def add(self, x: float) -> None:
        """Add the sample ``x`` (>= 0, e.g. an |error|)."""
        self.n += 1
        if not x < _INF:  # inf or NaN
            self.nonfinite += 1
        elif x < ZERO_BELOW:
            self.zeros += 1
        else:
            i = math.ceil(math.log(x) / self.log_gamma)
            bins = self.bins
            bins[i] = bins.get(i, 0) + 1

    def merge(self, other: QuantileSketch) -> None:
        """Add the samples of ``other`` (same accuracy)."""
        for i, c in other.bins.items():
            self.bins[i] = self.bins.get(i, 0) + c
        self.zeros += other.zeros
        self.nonfinite += other.nonfinite
        self.n += other.n

    def percentile(self, p: float) -> Optional[float]:
        """The nearest-rank p-th percentile (p in (0, 100]); None without samples."""
        if self.n == 0:
            return None
        rank = max(1, math.ceil(round(p * self.n / 100.0, 9)))
        if rank <= self.zeros:
            return 0.0
        seen = self.zeros
        gamma = math.exp(self.log_gamma)
        for i in sorted(self.bins):
            seen += self.bins[i]
            if rank <= seen:
                return 2.0 * gamma ** i / (gamma + 1.0)
        return math.nan


class SettledWindow:
    """Samples after the first settling: percentiles of |error| per channel, times.

    Parameters
    ----------
    channels : int
        Number of |error| channels (3 tracking errors, + 3 estimation errors).
    t_start : float
        The entry into the band the window starts at [s].
    """

    __slots__ = ("sketches", "t_start", "duration", "invalid_time")

    def __init__(self, channels: int, t_start: float) -> None:
        self.sketches = [QuantileSketch() for _ in range(channels)]
        self.t_start = t_start
        self.duration = 0.0       # s, zero-order hold of the samples in the window
        self.invalid_time = 0.0   # s, of that with the estimator not valid

    def add(self, values: Sequence[float]) -> None:
        """One sample's |errors|, one per channel."""
        for sk, x in zip(self.sketches, values):
            sk.add(x)

    def merge(self, other: SettledWindow) -> None:
        """Append the samples and times of ``other``."""
        for a, b in zip(self.sketches, other.sketches):
            a.merge(b)
        self.duration += other.duration
        self.invalid_time += other.invalid_time

    def p95(self, i: int) -> Optional[float]:
        """The 95th percentile of channel ``i`` (None without samples)."""
        return self.sketches[i].percentile(P95)


class EstimatorStats:
    """Running diagnostics of the target estimator over the run (see the module notes)."""

    __slots__ = ("n", "t_last", "valid_last", "t_innovation", "judged_time", "invalid_time",
                 "nis_sum", "nis_n", "n_restarts", "r_scale_max")

    def __init__(self) -> None:
        self.n = 0
        self.t_last = 0.0
        self.valid_last: Optional[bool] = None  # the last sample's validity (None: no output)
        self.t_innovation: Optional[float] = None  # the first processed NIS other than 0
        self.judged_time = 0.0   # s from the first innovation
        self.invalid_time = 0.0  # s of it with valid < 0.5
        self.nis_sum = 0.0
        self.nis_n = 0
        self.n_restarts: Optional[float] = None
        self.r_scale_max: Optional[float] = None  # the largest noise scale (M3) seen

    def update(self, t: float, valid: Optional[bool], nis: Optional[float],
               n_restarts: Optional[float], r_scale: Optional[float] = None) -> None:
        """One sample of the estimator.

        ``valid``: its validity (None: no such output); ``nis``: the NIS of a measurement
        processed at this sample (None: none); ``n_restarts``: its restart count (None: no
        such output); ``r_scale``: the factor on its declared measurement noise (None: no
        such output).
        """
        if self.n and self.t_innovation is not None:
            dt = t - self.t_last
            self.judged_time += dt
            if self.valid_last is False:
                self.invalid_time += dt
        if nis is not None and nis != 0.0:
            self.nis_sum += nis
            self.nis_n += 1
            if self.t_innovation is None:
                self.t_innovation = t
        self.n += 1
        self.t_last, self.valid_last = t, valid
        self.n_restarts = n_restarts
        if r_scale is not None and (self.r_scale_max is None or r_scale > self.r_scale_max):
            self.r_scale_max = r_scale

    def nis_mean(self) -> Optional[float]:
        """Mean NIS over the processed measurements (None: none)."""
        return self.nis_sum / self.nis_n if self.nis_n else None


class ErrorStats:
    """Running settling, maxima and integrals of the three tracking errors.

    Parameters
    ----------
    band : three floats
        Settling band: |delta - delta_0| [m], |alpha| [rad], |beta| [rad].
    after : float
        Time [s] after which ``max_after_<after>s`` is taken.
    dwell : float
        Time [s] an entry into the band must be held to be the first settling (0: the first
        sample inside, the definition before ``settle_dwell`` existed).
    faults : sequence of (float, float)
        The faults' windows (start, end) [s] (:meth:`EventSchedule.fault_windows`): their
        durations do not count in ``longest_recovery`` (:func:`recovery_time`).
    """

    STATE_FIXED = frozenset({"band", "after", "_after", "dwell"})

    def __init__(self, band: Sequence[float], after: float = 60.0, dwell: float = 0.0,
                 faults: Sequence[Tuple[float, float]] = ()) -> None:
        if len(band) != 3:
            raise ValueError(f"band {tuple(band)!r}: expected three values")
        self.band: Tuple[float, float, float] = (float(band[0]), float(band[1]),
                                                 float(band[2]))
        self.after = after
        self._after = after - TIME_EPS
        self.n = 0
        self.t_first = self.t_last = 0.0
        self.abs_last = (0.0, 0.0, 0.0)
        self.iae = [0.0, 0.0, 0.0]
        self.ise = [0.0, 0.0, 0.0]
        self.itae = [0.0, 0.0, 0.0]
        self.entry_time: Optional[float] = None      # latest entry into the band (None: out)
        self.max_since_entry = [0.0, 0.0, 0.0]
        self.max_after: Optional[list] = None
        self.ever_inside = False
        self.last_exit_time: Optional[float] = None  # latest sample outside after one inside
        # excursions after the first settling (module notes)
        self.dwell = float(dwell)
        self.first_entry_time: Optional[float] = None  # first entry held (None: not yet)
        self.candidate_entry: Optional[float] = None   # entry of the stretch not yet held
        self.band_exits = 0
        self.time_out_closed = 0.0                   # s: total of the closed excursions
        self.longest_recovery: Optional[float] = None  # s: longest closed excursion
        self.worst_excursion: Optional[list] = None  # max |e| over the excursions' samples
        self.faults = tuple((float(a), float(b)) for a, b in faults)

    def update(self, t: float, e0: float, e1: float, e2: float) -> None:
        """Add the errors at time t [s] (times strictly increasing)."""
        a0, a1, a2 = abs(e0), abs(e1), abs(e2)
        if self.n:
            dt = t - self.t_last
            p0, p1, p2 = self.abs_last
            s, tp = t - self.t_first, self.t_last - self.t_first
            iae, ise, itae = self.iae, self.ise, self.itae
            iae[0] += 0.5 * (p0 + a0) * dt
            iae[1] += 0.5 * (p1 + a1) * dt
            iae[2] += 0.5 * (p2 + a2) * dt
            ise[0] += 0.5 * (p0 * p0 + a0 * a0) * dt
            ise[1] += 0.5 * (p1 * p1 + a1 * a1) * dt
            ise[2] += 0.5 * (p2 * p2 + a2 * a2) * dt
            itae[0] += 0.5 * (tp * p0 + s * a0) * dt
            itae[1] += 0.5 * (tp * p1 + s * a1) * dt
            itae[2] += 0.5 * (tp * p2 + s * a2) * dt
        else:
            self.t_first = t
        self.n += 1
        self.t_last, self.abs_last = t, (a0, a1, a2)
        c = self.candidate_entry
        if c is not None and t - c >= self.dwell - TIME_EPS:  # its stretch held the dwell
            self.first_entry_time, self.candidate_entry = c, None
        b0, b1, b2 = self.band
        if a0 <= b0 and a1 <= b1 and a2 <= b2:
            if self.entry_time is None:
                self.entry_time = t
                self.max_since_entry = [a0, a1, a2]
                if self.first_entry_time is None:
                    if self.dwell > 0.0:
                        self.candidate_entry = t
                    else:
                        self.first_entry_time = t
                elif self.last_exit_time is not None:  # re-entry: an excursion closes
                    d = t - self.last_exit_time
                    self.time_out_closed += d
                    if self.faults:
                        d = recovery_time(self.last_exit_time, t, self.faults)[0]
                    if self.longest_recovery is None or d > self.longest_recovery:
                        self.longest_recovery = d
            else:
                m = self.max_since_entry
                if a0 > m[0]:
                    m[0] = a0
                if a1 > m[1]:
                    m[1] = a1
                if a2 > m[2]:
                    m[2] = a2
            self.ever_inside = True
        elif self.entry_time is not None and self.first_entry_time is None:
            # an exit before the dwell was held: a pass through the band, not a settling
            self.entry_time = self.candidate_entry = None
            self.last_exit_time = t
        elif self.entry_time is not None:  # an exit: an excursion opens
            self.entry_time = None
            self.last_exit_time = t
            self.band_exits += 1
            w = self.worst_excursion
            if w is None:
                self.worst_excursion = [a0, a1, a2]
            else:
                self._worse(w, a0, a1, a2)
        elif self.first_entry_time is not None:  # still outside, in an excursion
            self._worse(self.worst_excursion, a0, a1, a2)
        if t >= self._after:
            m = self.max_after
            if m is None:
                self.max_after = [a0, a1, a2]
            else:
                if a0 > m[0] or a0 != a0:
                    m[0] = a0
                if a1 > m[1] or a1 != a1:
                    m[1] = a1
                if a2 > m[2] or a2 != a2:
                    m[2] = a2

    @staticmethod
    def _worse(w: list, a0: float, a1: float, a2: float) -> None:
        """Raise the maxima ``w`` to the |errors| a0, a1, a2 (a NaN sticks)."""
        if a0 > w[0] or a0 != a0:
            w[0] = a0
        if a1 > w[1] or a1 != a1:
            w[1] = a1
        if a2 > w[2] or a2 != a2:
            w[2] = a2

    def first_settling(self) -> Optional[float]:
        """The first settling time [s] (None: no such entry).

        The first entry held for the dwell, or the entry of a stretch still inside at the
        last sample.
        """
        if self.first_entry_time is not None:
            return self.first_entry_time
        return self.candidate_entry if self.entry_time is not None else None

    def open_excursion_duration(self) -> Optional[float]:
        """Duration so far [s] of the excursion open at the last sample (None: none open)."""
        if self.entry_time is None and self.first_entry_time is not None:
            return self.t_last - self.last_exit_time
        return None

    def time_out_of_band(self) -> Optional[float]:
        """Total time [s] outside the band after the first settling (None: never settled)."""
        if self.first_settling() is None:
            return None
        return self.time_out_closed + (self.open_excursion_duration() or 0.0)

    def summary(self) -> Dict[str, Any]:
        """Error metrics so far (JSON-ready).

        Keys: ``band``, ``settling_time``, ``last_exit_time``, ``first_settling_time``,
        ``band_exits``, ``time_out_of_band``, ``longest_recovery``, ``open_excursion``,
        ``open_excursion_duration`` (module notes), and per error ``worst_excursion``,
        ``max_after_settling``, ``max_after_<after>s`` (values None when there is no such
        sample), ``iae``, ``ise``, ``itae``.
        """
        settled = self.entry_time is not None
        first = self.first_settling() is not None
        open_for = self.open_excursion_duration()

        def per(values: Optional[Sequence[float]]) -> Dict[str, Optional[float]]:
            return {nm: (None if values is None else values[i])
                    for i, nm in enumerate(ERROR_NAMES)}

        return {
            "band": dict(zip(ERROR_NAMES, self.band)),
            "settling_time": self.entry_time,
            "last_exit_time": self.last_exit_time,
            "first_settling_time": self.first_settling(),
            "band_exits": self.band_exits if first else None,
            "time_out_of_band": self.time_out_of_band(),
            "worst_excursion": per(self.worst_excursion),
            "longest_recovery": self.longest_recovery,
            "open_excursion": (open_for is not None) if first else None,
            "open_excursion_duration": open_for,
            "max_after_settling": per(self.max_since_entry if settled else None),
            after_key("max", self.after): per(self.max_after),
            "iae": per(self.iae),
            "ise": per(self.ise),
            "itae": per(self.itae),
        }


class TrackingAccumulator:
    """All metrics of a tracking run, updated at each communication point.

    Parameters
    ----------
    band : three floats
        Settling band (|delta - delta_0| [m], |alpha| [rad], |beta| [rad]).
    after : float
        Time [s] after which the "claim" maxima and mean commands are taken (paper: 60 s).
    limits : three floats, optional
        Saturation limits of tau_u [N], tau_q, tau_r [N m] (0 or None: no limit).
    command_alarm : float, optional
        Magnitude [N or N m] of a command (or demand) whose first exceedance is remembered.
    demands : sequence of str
        Names of the demand signals fed to :meth:`update` (e.g. ``("tau_u", "tau_q")`` for
        ``tau_u_demand``, ``tau_q_demand``); their ``max_abs`` is reported beside the command.
    range_alarm : float, optional
        Range [m] whose first exceedance by delta is remembered (may be set before the first
        update, see :attr:`range_alarm`).
    dwell : float
        Time [s] an entry into the band must be held to be the first settling
        (:class:`ErrorStats`).
    estimator : bool
        Keep the estimator diagnostics (:meth:`update`'s ``estimate``; module notes).
    safety_radius : float, optional
        Range [m] whose first undercut by delta is remembered (``collision_time``; may be set
        before the first update, see :attr:`safety_radius`).
    faults : sequence of (float, float)
        The faults' windows (start, end) [s] (:class:`ErrorStats`).
    """

    def __init__(self, band: Sequence[float] = (0.05, 0.01, 0.01), after: float = 60.0,
                 limits: Optional[Sequence[Optional[float]]] = None,
                 command_alarm: Optional[float] = None, demands: Sequence[str] = (),
                 range_alarm: Optional[float] = None, dwell: float = 0.0,
                 estimator: bool = False, safety_radius: Optional[float] = None,
                 faults: Sequence[Tuple[float, float]] = ()) -> None:
        limits = tuple(limits) if limits is not None else (None, None, None)
        self.after = after
        self.errors = ErrorStats(band, after, dwell, faults)
        self.controls = [SignalStats(after, lim, command_alarm)
                         for lim in limits]
        self.demand_names = tuple(demands)
        self.demands = [SignalStats(after, None, command_alarm) for _ in self.demand_names]
        self.range_alarm = range_alarm
        self.min_range: Optional[float] = None
        self.min_range_time: Optional[float] = None
        self.range_alarm_time: Optional[float] = None
        self.range_alarm_value: Optional[float] = None
        self._init_added(estimator, safety_radius)

    # attributes added with issue #28 (absent from older state files: :meth:`upgrade`)
    ADDED_STATE = ("safety_radius", "collision_time", "collision_value", "estimator",
                   "settled", "pending", "window_last", "valid_last")
    # a state file's accumulator (orchestrator.auv.metrics: the schema is a new one with a
    # window in each slot): the windows exist only after an entry into the band
    STATE_FIXED = frozenset({"after", "demand_names", "safety_radius"})
    STATE_OPTIONAL = frozenset({"settled", "pending"})

    def _init_added(self, estimator: bool, safety_radius: Optional[float]) -> None:
        self.safety_radius = safety_radius
        self.collision_time: Optional[float] = None
        self.collision_value: Optional[float] = None
        self.estimator: Optional[EstimatorStats] = EstimatorStats() if estimator else None
        self.settled: Optional[SettledWindow] = None  # from the first settling
        self.pending: Optional[SettledWindow] = None  # an entry not yet held for the dwell
        self.window_last: Optional[str] = None  # the last sample's: "settled", "pending"
        self.valid_last = True                  # the last sample's estimator validity

    def upgrade(self, dwell: float, estimator: bool,
                safety_radius: Optional[float]) -> Tuple[str, ...]:
        """Give an accumulator restored from an older state file the attributes it lacks.

        Those quantities then cover only the samples from now on (the estimator diagnostics,
        the percentiles after settling, the safety radius); a first settling not yet reached
        is held for ``dwell``. Returns the names that were missing (empty: none).
        """
        missing = tuple(n for n in self.ADDED_STATE if not hasattr(self, n))
        e = self.errors
        if not hasattr(e, "dwell"):
            missing += ("errors.dwell",)
            e.dwell, e.candidate_entry = float(dwell), None
        if any(n in missing for n in self.ADDED_STATE):
            self._init_added(estimator, safety_radius)
        return missing

    @property
    def n(self) -> int:
        """Number of samples so far."""
        return self.errors.n

    def update(self, t: float, errors: Sequence[float], taus: Sequence[float],
               demands: Sequence[float] = (), delta: Optional[float] = None,
               estimate: Optional[Sequence[Any]] = None) -> None:
        """Add one communication point.

        Parameters
        ----------
        t : float
            Time [s], strictly increasing from call to call.
        errors : three floats
            delta - delta_0 [m], alpha [rad], beta [rad].
        taus : three floats
            tau_u [N], tau_q, tau_r [N m].
        demands : floats
            The demand signals named at construction, in that order.
        delta : float, optional
            Range [m] (for ``min_range``, the range alarm and the safety radius).
        estimate : sequence, optional
            With ``estimator``: the estimation errors delta_hat - delta_true [m], alpha_hat -
            alpha_true, beta_hat - beta_true [rad] (wrapped), the validity (bool, None: no
            output), the NIS of a measurement processed at this point (None: none), the
            restart count (None: no output) and, optionally, the noise scale r_scale (None
            or left out: no output).
        """
        e = self.errors
        settled_before = e.first_entry_time is not None
        t_prev = e.t_last
        e.update(t, errors[0], errors[1], errors[2])
        self._after_settling(t, t_prev, errors, estimate, settled_before)
        c = self.controls
        c[0].update(t, taus[0])
        c[1].update(t, taus[1])
        c[2].update(t, taus[2])
        for stats, x in zip(self.demands, demands):
            stats.update(t, x)
        if delta is not None:
            if self.min_range is None or delta < self.min_range:
                self.min_range, self.min_range_time = delta, t
            alarm = self.range_alarm
            if (alarm is not None and self.range_alarm_time is None
                    and not delta <= alarm):  # beyond the alarm range, or NaN
                self.range_alarm_time, self.range_alarm_value = t, delta
            radius = self.safety_radius
            if radius is not None and self.collision_time is None and delta < radius:
                self.collision_time, self.collision_value = t, delta

    def _after_settling(self, t: float, t_prev: float, errors: Sequence[float],
                        estimate: Optional[Sequence[Any]], settled_before: bool) -> None:
        """The windows after the first settling and the estimator's statistics (notes)."""
        e = self.errors
        est = self.estimator
        # the time since the last sample (zero-order hold) goes to that sample's window
        if self.window_last is not None:
            w = self.settled if self.window_last == "settled" else self.pending
            if w is not None:
                dt = t - t_prev
                w.duration += dt
                if self.valid_last is False:
                    w.invalid_time += dt
        channels = 6 if est is not None else 3
        if e.first_entry_time is not None:
            if not settled_before or self.settled is None:  # confirmed at this sample (or
                # an accumulator of an older state file, settled before it kept the window)
                self.settled = self.pending or SettledWindow(channels, e.first_entry_time)
                self.pending = None
            where: Optional[str] = "settled"
        elif e.candidate_entry is not None:
            if self.pending is None or self.pending.t_start != e.candidate_entry:
                self.pending = SettledWindow(channels, e.candidate_entry)
            where = "pending"
        else:
            self.pending, where = None, None
        values = [abs(errors[0]), abs(errors[1]), abs(errors[2])]
        valid = True
        if est is not None and estimate is not None:
            values += [abs(estimate[0]), abs(estimate[1]), abs(estimate[2])]
            valid = estimate[3]
            est.update(t, valid, estimate[4], estimate[5],
                       estimate[6] if len(estimate) > 6 else None)
            if est.t_innovation is None:  # initialising: not judged
                valid = None
        elif est is not None:
            values += [math.nan, math.nan, math.nan]
        if where is not None:
            (self.settled if where == "settled" else self.pending).add(values)
        self.window_last, self.valid_last = where, valid

    def settled_window(self) -> Optional[SettledWindow]:
        """The samples after the first settling, or None.

        With a stretch still inside at the end whose dwell is not over: that stretch.
        """
        if self.settled is not None:
            return self.settled
        if self.errors.first_settling() is not None:
            return self.pending
        return None

    def command_alarm(self) -> Optional[Tuple[float, str, float]]:
        """The first command or demand beyond the alarm level, or non-finite.

        Returns
        -------
        (float, str, float) or None
            Time [s], signal (``tau_u``, ``tau_u_demand``, ...) and its value; None if none.
        """
        first: Optional[Tuple[float, str, float]] = None
        signals = list(zip(CONTROL_NAMES, self.controls))
        signals += [(f"{nm}_demand", s) for nm, s in zip(self.demand_names, self.demands)]
        for name, stats in signals:
            if stats.alarm_time is not None and (first is None or stats.alarm_time < first[0]):
                first = (stats.alarm_time, name, stats.alarm_value)
        return first

    def summary(self) -> Dict[str, Any]:
        """Every metric (JSON-ready).

        The keys of :meth:`ErrorStats.summary`; ``min_range`` [m] and ``min_range_time`` [s]
        (None if no range was given); ``safety_radius`` [m], ``collision_time`` [s] and
        ``collision_range`` [m] (the first point closer than the radius; None: none);
        ``tracking_p95_after_settling`` per error (None: never settled); with an estimator
        ``estimator`` (:meth:`estimator_summary`) and ``control_share`` per channel; and
        ``controls``: per input the keys of :meth:`SignalStats.summary`, plus
        ``demand_max_abs`` when the input's demand was fed.
        """
        out = self.errors.summary()
        out["min_range"] = self.min_range
        out["min_range_time"] = self.min_range_time
        out["safety_radius"] = self.safety_radius
        out["collision_time"] = self.collision_time
        out["collision_range"] = self.collision_value
        window = self.settled_window()
        tracking = [None if window is None else window.p95(i) for i in range(3)]
        out["tracking_p95_after_settling"] = dict(zip(ERROR_NAMES, tracking))
        if self.estimator is not None:
            out["estimator"] = self.estimator_summary()
            est = [None if window is None else window.p95(3 + i) for i in range(3)]
            out["control_share"] = {
                nm: (None if a is None or b is None or not b > 0.0 else a / b)
                for nm, a, b in zip(CHANNELS, tracking, est)}
        controls: Dict[str, Any] = {nm: s.summary() for nm, s in zip(CONTROL_NAMES,
                                                                      self.controls)}
        for nm, s in zip(self.demand_names, self.demands):
            controls[nm]["demand_max_abs"] = s.summary()["max_abs"]
        out["controls"] = controls
        return out

    def estimator_summary(self) -> Dict[str, Any]:
        """The estimator diagnostics (module notes; JSON-ready).

        Keys: ``error_p95_after_settling`` per channel (``delta`` [m], ``alpha``, ``beta``
        [rad]); ``nis_mean``, ``nis_count``, ``nis_dof``, ``nis_bounds`` [low, high] and
        ``nis_consistent`` (None without a processed measurement); ``first_innovation_time``
        [s]; ``invalid_time`` and ``judged_time`` [s] from the first innovation;
        ``invalid_time_after_settling`` [s], ``time_after_settling`` [s] and
        ``invalid_fraction_after_settling`` [1] (None: never settled); ``n_restarts`` (None:
        no such output); ``r_scale_max``, the largest factor the estimator's noise adaptation
        put on its declared measurement noise (None: no such output; above 1: the declared
        noise was too small, or a latency not declared).
        """
        est = self.estimator
        if est is None:
            return {}
        window = self.settled_window()
        mean = est.nis_mean()
        bounds = chi2_mean_bounds(est.nis_n)
        has_valid = est.valid_last is not None
        after = None if window is None or not has_valid else window.invalid_time
        return {
            "error_p95_after_settling": {nm: (None if window is None else window.p95(3 + i))
                                         for i, nm in enumerate(CHANNELS)},
            "nis_mean": mean,
            "nis_count": est.nis_n,
            "nis_dof": NIS_DOF,
            "nis_bounds": None if bounds is None else list(bounds),
            "nis_consistent": (None if mean is None or bounds is None
                               else bounds[0] <= mean <= bounds[1]),
            "first_innovation_time": est.t_innovation,
            "invalid_time": est.invalid_time if has_valid else None,
            "judged_time": est.judged_time,
            "invalid_time_after_settling": after,
            "time_after_settling": None if window is None else window.duration,
            "invalid_fraction_after_settling": (
                None if after is None or not window.duration > 0.0
                else after / window.duration),
            "n_restarts": est.n_restarts,
            "r_scale_max": getattr(est, "r_scale_max", None),
        }


def tracking_metrics(times: Sequence[float], errors: Sequence[Sequence[float]],
                     taus: Sequence[Sequence[float]], band: Sequence[float],
                     after: float, delta_0: Optional[float] = None) -> Dict[str, Any]:
    """Metrics of recorded tracking signals, through :class:`TrackingAccumulator`.

    Parameters
    ----------
    times : sequence of float
        Communication points [s], strictly increasing.
    errors : three sequences
        delta - delta_0 [m], alpha [rad], beta [rad] at each point.
    taus : three sequences
        tau_u [N], tau_q, tau_r [N m] at each point.
    band : three floats
        Settling band of each error.
    after : float
        Time [s] after which the "claim" maxima are reported (the paper: 60 s).
    delta_0 : float, optional
        Stand-off range [m]; if given, ``min_range`` is min(delta_0 + errors[0]).

    Returns
    -------
    dict
        :meth:`TrackingAccumulator.summary`.
    """
    acc = TrackingAccumulator(band, after)
    e0, e1, e2 = errors
    t0, t1, t2 = taus
    for i, t in enumerate(times):
        acc.update(t, (e0[i], e1[i], e2[i]), (t0[i], t1[i], t2[i]),
                   delta=None if delta_0 is None else delta_0 + e0[i])
    return acc.summary()


def recovery_time(t_exit: float, t_in: float, faults: Sequence[Tuple[float, float]]
                  ) -> Tuple[float, float]:
    """The recovery of an excursion from ``t_exit`` to ``t_in`` [s], and when its clock starts.

    The clock starts at the exit, or at the end of a fault on during the excursion (a window
    (start, end) of ``faults`` with start <= t_in and end >= t_exit) if that is later; the
    recovery is t_in minus that start, 0 if the excursion closed while a fault was still on.
    """
    start = t_exit
    for a, b in faults:
        if a <= t_in + TIME_EPS and b >= t_exit - TIME_EPS and b > start:
            start = b
    return max(0.0, t_in - start), start


class EventRecovery:
    """Peak errors and recovery time after each scenario event (see the module notes).

    Parameters
    ----------
    band : three floats
        The settling band: |delta - delta_0| [m], |alpha| [rad], |beta| [rad].
    events : sequence of (time [s], name) or (time, name, judged)
        The events, time-ordered (several at one time share one window: the last of them
        owns it; the earlier ones get an empty window at that time). ``judged`` False: a
        window that ends while a fault is still on (:meth:`EventSchedule.judged`), reported
        but not counted as "not recovered" (default True).
    faults : sequence of (float, float)
        The faults' windows (start, end) [s] (:func:`recovery_time`).
    recover_within : float, optional
        The verdict's ``recover_within`` [s]: a window with a longer recovery charged to it is
        not recovered (None: only one still open at the end is not).
    """

    #: attributes added with issue #30 (absent from older state files: :meth:`upgrade`)
    ADDED_STATE = ("faults", "recover_within", "exit_time", "charged", "bound", "tested")
    STATE_FIXED = frozenset({"band", "times", "names", "judged", "faults", "recover_within"})

    def __init__(self, band: Sequence[float], events: Sequence[Tuple[Any, ...]],
                 faults: Sequence[Tuple[float, float]] = (),
                 recover_within: Optional[float] = None) -> None:
        self.band = (float(band[0]), float(band[1]), float(band[2]))
        self.times = [float(e[0]) for e in events]
        self.names = [str(e[1]) for e in events]
        self.judged = [bool(e[2]) if len(e) > 2 else True for e in events]
        self.current = -1  # the window of the latest event passed (-1: before the first)
        n = len(self.times)
        self.peak = [[0.0, 0.0, 0.0] for _ in range(n)]
        self.samples = [0] * n
        self.left_band = [False] * n
        self.inside = [True] * n     # the window's latest sample inside
        self.entry = [None] * n      # type: list  # the latest entry into the band, s
        self.t_end = [None] * n      # type: list  # the window's last sample, s
        self._init_added(faults, recover_within)

    def _init_added(self, faults: Sequence[Tuple[float, float]],
                    recover_within: Optional[float]) -> None:
        self.faults = tuple((float(a), float(b)) for a, b in faults)
        self.recover_within = None if recover_within is None else float(recover_within)
        self.exit_time: Optional[float] = None   # the open excursion's exit (None: inside)
        self.charged = [None] * len(self.times)  # type: list  # longest recovery charged, s
        self.bound = [0] * len(self.times)       # samples at which the window's fault bound
        self.tested = [0] * len(self.times)      # samples at which that was tested

    def upgrade(self, faults: Sequence[Tuple[float, float]],
                recover_within: Optional[float]) -> bool:
        """Set the scenario's faults and criterion.

        Returns True if restored from an older state without the excursions (they then
        count from now on).
        """
        missing = not all(hasattr(self, n) for n in self.ADDED_STATE)
        if missing:
            self._init_added(faults, recover_within)
        self.faults = tuple((float(a), float(b)) for a, b in faults)
        self.recover_within = None if recover_within is None else float(recover_within)
        return missing

    def note_binding(self, bound: Optional[bool]) -> None:
        """Whether the current window's event binds at the latest sample (None: not tested).

        For a limit: the command beyond the limit in force; for an input's override or bias:
        the value applied differs from the one it replaces (issue #30).
        """
        i = self.current
        if i >= 0 and bound is not None:
            self.tested[i] += 1
            self.bound[i] += 1 if bound else 0

    def _window_of(self, t: float) -> int:
        """The window in force at ``t``: the last event at or before it (-1: before all)."""
        i = bisect.bisect_right(self.times, t + TIME_EPS) - 1
        return i

    def update(self, t: float, e: Sequence[float]) -> None:
        """One sample at time ``t`` [s] with the three errors ``e``."""
        times = self.times
        while self.current + 1 < len(times) and t >= times[self.current + 1] - TIME_EPS:
            self.current += 1
        i = self.current
        if i < 0:
            return
        a0, a1, a2 = abs(e[0]), abs(e[1]), abs(e[2])
        b0, b1, b2 = self.band
        inside = a0 <= b0 and a1 <= b1 and a2 <= b2  # a NaN is outside
        if not inside and self.exit_time is None:     # an excursion opens
            self.exit_time = t
        elif inside and self.exit_time is not None:   # it closes: charge its recovery
            r, start = recovery_time(self.exit_time, t, self.faults)
            j = self._window_of(start)
            if j >= 0 and (self.charged[j] is None or r > self.charged[j]):
                self.charged[j] = r
            self.exit_time = None
        p = self.peak[i]
        if self.samples[i] == 0:
            self.entry[i] = t if inside else None
        elif inside and not self.inside[i]:
            self.entry[i] = t
        if not inside:
            self.left_band[i] = True
            self.entry[i] = None
        self.inside[i] = inside
        self.samples[i] += 1
        self.t_end[i] = t
        for j, a in enumerate((a0, a1, a2)):
            if not a <= p[j]:  # also a NaN: it sticks
                p[j] = a

    def summary(self) -> list:
        """Per event: its window's figures (module notes).

        name, time, window_end, judged, peak errors, left_band, back_in_band,
        settled_after [s], recovered, recovery_time [s], bound_share (the share of the
        window's samples at which its event bound, :meth:`note_binding`; None: not tested).
        """
        open_in = -1
        if self.exit_time is not None:   # an excursion open at the end: its clock's window
            t_last = max((x for x in self.t_end if x is not None), default=self.exit_time)
            open_in = self._window_of(recovery_time(self.exit_time, t_last, self.faults)[1])
        out = []
        for i, (t, name) in enumerate(zip(self.times, self.names)):
            seen = self.samples[i] > 0
            r = self.charged[i]
            if i == open_in:
                recovered, recovery = False, None
            else:
                recovery = 0.0 if r is None else r
                recovered = self.recover_within is None or recovery <= self.recover_within
            back = seen and self.inside[i]
            out.append({
                "name": name, "time": t, "window_end": self.t_end[i], "judged": self.judged[i],
                "peak": dict(zip(ERROR_NAMES, self.peak[i])) if seen else None,
                "left_band": self.left_band[i] if seen else None,
                "back_in_band": self.inside[i] if seen else None,
                "settled_after": (None if not back else 0.0 if not self.left_band[i]
                                  else self.entry[i] - t),
                "recovered": recovered if seen else None,
                "recovery_time": recovery if seen else None,
                "bound_share": (self.bound[i] / self.tested[i]) if self.tested[i] else None})
        return out
