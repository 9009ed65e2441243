"""Ocean current at the vehicle's position: constant, Gauss-Markov, tidal or a depth profile.

The current velocity V_c in {I} for the plant's relative-velocity form of (1)-(2)
(``current_source = 1`` of :mod:`components.plant`; the derivation for a time-varying current
is in ``docs/plant.md``), as a speed and two angles, (C1)-(C8) of ``docs/equations.md``:

* (C1) V_c^I = V_c Rz(psi_c) Ry(beta_c) e_1
  = V_c (cos(beta_c) cos(psi_c), cos(beta_c) sin(psi_c), -sin(beta_c)): the current flows
  as a vehicle with yaw psi_c and pitch beta_c moves forward in (1); beta_c > 0 flows up
  (towards smaller zeta). V_c is a signed speed along that direction.
* (C2) ``model = 0``, constant: V_c = V_c0, psi_c = psi_c0, beta_c = beta_c0.
* (C3) ``model = 1``, first-order Gauss-Markov speed and direction (Fossen 2021, Sec. 10.3:
  V_c_dot + mu V_c = w, bounded by V_min <= V_c <= V_max, and the same for the angles), here
  about a mean: x_dot = -(x - x_0) / T + w for x in (V_c, psi_c, beta_c), with x_0 its mean
  (V_c0, psi_c0, beta_c0), T = 1/mu its time constant and w white noise of intensity
  q = 2 sigma^2 / T, so that the unbounded process has the stationary standard deviation
  sigma (the parameter) and the autocorrelation sigma^2 exp(-|tau| / T).
* (C4) exact over a communication step h (the transition of the Ornstein-Uhlenbeck process):
  x_{k+1} = x_0 + exp(-h/T) (x_k - x_0) + sigma sqrt(1 - exp(-2h/T)) n_k, n_k ~ N(0, 1)
  drawn from ``random.Random(f"antsmc-current:{seed}:{k}")`` at the communication point k,
  so the sequence is a function of the seed and k only (not of how often the outputs are
  read) and restorable from an FMU state; x_0 at t0.
* (C5) bounded by saturation after each step: x_{k+1} <- min(max(x_{k+1}, x_min), x_max).
* (C6) ``model = 2``, tidal: V_c = V_c0 + A_tide sin(2 pi t / T_tide + phi_tide), direction
  fixed.
* (C7) ``model = 3``, depth profile, linear: V_c = V_c0 + dV_dzeta (zeta - zeta_ref);
* (C8) or a table ``profile = "zeta:V; zeta:V; ..."``: V_c piecewise linear in zeta, constant
  beyond the first and the last depth; direction fixed.

The models do not combine (a Gauss-Markov or tidal current with a depth profile would need a
profile shape for the fluctuation; left out). Only the depth profile depends on the position
input (zeta); the others are uniform, as the derivation in docs/plant.md assumes.

T. I. Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2nd ed., Wiley,
2021, Sec. 10.3 (ocean current models; Sec. 8.3 of the 2011 edition).

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
import random
from types import SimpleNamespace
from typing import Any, List, Mapping, Optional, Sequence, Tuple

from .variables import (
    InputError,
    ParameterError,
    check_finite,
    integer,
    make_params,
    real,
    string,
)

NAME = "current"
CONSTANT, GAUSS_MARKOV, TIDAL, PROFILE = 0, 1, 2, 3
V_LIMIT = 100.0  # m/s: bound of the declared speeds (ocean currents are below 3 m/s)
PSI_LIMIT = 2.0 * math.pi  # rad: bound of the declared horizontal directions
HALF_PI = 0.5 * math.pi
# default bounds of the vertical angle, just inside +-pi/2: a start value the modelDescription
# holds exactly (pythonfmu writes 16 significant digits; +-pi/2 needs 17, and its 16-digit
# form lies outside the range)
BETA_BOUND = 1.57
M2_PERIOD = 44712.0  # s: the principal lunar semi-diurnal tide M2, 12.42 h

_P = "parameter"
PARAMETERS = (
    integer("model", CONSTANT, "current model: 0 constant (C2); 1 first-order Gauss-Markov "
            "speed and direction (C3)-(C5); 2 tidal (C6); 3 depth profile (C7)-(C8)",
            "(C2)-(C8)", choices={CONSTANT: "constant", GAUSS_MARKOV: "Gauss-Markov",
                                  TIDAL: "tidal", PROFILE: "depth profile"}),
    real("V_c0", _P, 0.5, "m/s", "speed V_c along (psi_c, beta_c), signed: constant; "
         "Gauss-Markov: the mean and the value at t0; tidal: the mean; linear depth "
         "profile: the speed at zeta_ref", "(C1)-(C7), simulation section",
         low=-V_LIMIT, high=V_LIMIT),
    real("psi_c0", _P, 0.0, "rad", "horizontal direction psi_c the current flows to, from xi "
         "towards eta (as the yaw in (1)); Gauss-Markov: the mean and the value at t0",
         "(C1)-(C3)", low=-PSI_LIMIT, high=PSI_LIMIT),
    real("beta_c0", _P, 0.0, "rad", "vertical angle beta_c, positive upwards (as the pitch in "
         "(1): V_c_zeta = -V_c sin(beta_c)); Gauss-Markov: the mean and the value at t0",
         "(C1)-(C3)", low=-HALF_PI, high=HALF_PI),
    # Gauss-Markov (model 1)
    real("T_V", _P, 300.0, "s", "Gauss-Markov: time constant T = 1/mu of the speed",
         "(C3)-(C4)", low=0.0, low_open=True),
    real("sigma_V", _P, 0.05, "m/s", "Gauss-Markov: stationary standard deviation of the "
         "unbounded speed process (noise intensity 2 sigma_V^2 / T_V)", "(C3)-(C4)", low=0.0),
    real("V_min", _P, 0.0, "m/s", "Gauss-Markov: lower bound of the speed", "(C5)",
         low=-V_LIMIT, high=V_LIMIT),
    real("V_max", _P, 3.0, "m/s", "Gauss-Markov: upper bound of the speed", "(C5)",
         low=-V_LIMIT, high=V_LIMIT),
    real("T_psi", _P, 300.0, "s", "Gauss-Markov: time constant of the horizontal direction",
         "(C3)-(C4)", low=0.0, low_open=True),
    real("sigma_psi", _P, 0.1, "rad", "Gauss-Markov: stationary standard deviation of the "
         "unbounded direction process (noise intensity 2 sigma_psi^2 / T_psi)", "(C3)-(C4)",
         low=0.0),
    real("psi_min", _P, -PSI_LIMIT, "rad", "Gauss-Markov: lower bound of the direction psi_c",
         "(C5)", low=-PSI_LIMIT, high=PSI_LIMIT),
    real("psi_max", _P, PSI_LIMIT, "rad", "Gauss-Markov: upper bound of the direction psi_c",
         "(C5)", low=-PSI_LIMIT, high=PSI_LIMIT),
    real("T_beta", _P, 300.0, "s", "Gauss-Markov: time constant of the vertical angle",
         "(C3)-(C4)", low=0.0, low_open=True),
    real("sigma_beta", _P, 0.0, "rad", "Gauss-Markov: stationary standard deviation of the "
         "unbounded vertical-angle process (noise intensity 2 sigma_beta^2 / T_beta)",
         "(C3)-(C4)", low=0.0),
    real("beta_min", _P, -BETA_BOUND, "rad", "Gauss-Markov: lower bound of the vertical angle",
         "(C5)", low=-HALF_PI, high=HALF_PI),
    real("beta_max", _P, BETA_BOUND, "rad", "Gauss-Markov: upper bound of the vertical angle",
         "(C5)", low=-HALF_PI, high=HALF_PI),
    integer("seed", 1, "Gauss-Markov: seed of the noise n_k", "(C4)", low=0),
    # tidal (model 2)
    real("A_tide", _P, 0.0, "m/s", "tidal: amplitude of the speed", "(C6)",
         low=-V_LIMIT, high=V_LIMIT),
    real("T_tide", _P, M2_PERIOD, "s", "tidal: period (default M2, 12.42 h)", "(C6)",
         low=0.0, low_open=True),
    real("phi_tide", _P, 0.0, "rad", "tidal: phase at t = 0", "(C6)",
         low=-PSI_LIMIT, high=PSI_LIMIT),
    # depth profile (model 3)
    real("zeta_ref", _P, 0.0, "m", "depth profile, linear: reference depth", "(C7)"),
    real("dV_dzeta", _P, 0.0, "1/s", "depth profile, linear: speed gradient dV_c/dzeta "
         "(positive: faster deeper)", "(C7)"),
    string("profile", "", "depth profile, table 'zeta:V; zeta:V; ...' (m: m/s, zeta strictly "
           "increasing, at least two entries): linear between the entries, constant beyond the "
           "ends; empty: the linear profile (C7)", "(C8)"),
)

_I = "input"
INPUTS = (
    real("xi", _I, 95.0, "m", "vehicle position xi in {I}", "(1)"),
    real("eta", _I, 95.0, "m", "vehicle position eta in {I}", "(1)"),
    real("zeta", _I, 95.0, "m", "vehicle position zeta (depth, down) in {I}; the depth "
         "profile's argument", "(1), (C7)-(C8)"),
)

_O = "output"
OUTPUTS = (
    real("V_c_xi", _O, 0.5, "m/s", "current velocity, xi component in {I}", "(C1)"),
    real("V_c_eta", _O, 0.0, "m/s", "current velocity, eta component in {I}", "(C1)"),
    real("V_c_zeta", _O, 0.0, "m/s", "current velocity, zeta component in {I}", "(C1)"),
    real("V_c", _O, 0.5, "m/s", "speed along (psi_c, beta_c), signed", "(C1)-(C8)"),
    real("psi_c", _O, 0.0, "rad", "horizontal direction of the current", "(C1)-(C5)"),
    real("beta_c", _O, 0.0, "rad", "vertical angle of the current, positive upwards",
         "(C1)-(C5)"),
)

INPUT_NAMES = tuple(v.name for v in INPUTS)
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)
Profile = Tuple[Tuple[float, float], ...]


def parse_profile(text: str) -> Profile:
    """Parse ``'zeta:V; zeta:V; ...'`` into ((zeta [m], V [m/s]), ...), (C8).

    Raises
    ------
    ParameterError
        Naming the parameter and the bad entry: not two finite numbers, a speed beyond
        +-100 m/s, depths not strictly increasing, fewer than two entries.
    """
    points: List[Tuple[float, float]] = []
    for i, chunk in enumerate(c for c in text.replace("\n", ";").split(";") if c.strip()):
        parts = chunk.split(":")
        try:
            values = [float(s) for s in parts] if len(parts) == 2 else []
        except ValueError:
            values = []
        if len(values) != 2 or not all(math.isfinite(v) for v in values):
            raise ParameterError(f"{NAME}: parameter profile: entry {i + 1} {chunk.strip()!r} "
                                 "is not 'zeta:V' with two finite numbers")
        zeta, speed = values
        if not abs(speed) <= V_LIMIT:
            raise ParameterError(f"{NAME}: parameter profile: entry {i + 1}: the speed "
                                 f"{speed!r} m/s is beyond +-{V_LIMIT:g} m/s")
        if points and not (zeta > points[-1][0] and math.isfinite(zeta - points[-1][0])):
            raise ParameterError(f"{NAME}: parameter profile: entry {i + 1}: the depth "
                                 f"{zeta!r} m does not follow {points[-1][0]!r} m (the depths "
                                 "must increase strictly, by a finite step)")
        points.append((zeta, speed))
    if len(points) < 2:
        raise ParameterError(f"{NAME}: parameter profile = {text!r} must hold at least two "
                             "entries 'zeta:V'")
    return tuple(points)


def check_params(p: Any) -> None:
    """Cross-parameter checks: the Gauss-Markov bounds around the means; a parseable table.

    Only the selected model's parameters are checked together (as the target checks its
    waypoints only for the waypoint trajectory).
    """
    model = int(p.model)
    if model == GAUSS_MARKOV:
        for x0, lo, hi, unit in (("V_c0", "V_min", "V_max", "m/s"),
                                 ("psi_c0", "psi_min", "psi_max", "rad"),
                                 ("beta_c0", "beta_min", "beta_max", "rad")):
            a, b, c = getattr(p, lo), getattr(p, x0), getattr(p, hi)
            if not a <= b <= c:
                raise ParameterError(
                    f"{NAME}: parameter {x0} = {b!r} {unit} must lie within {lo} = {a!r} and "
                    f"{hi} = {c!r} {unit}, the bounds of the Gauss-Markov process (C5)")
    elif model == PROFILE and p.profile.strip():
        parse_profile(p.profile)


def make_current_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated ocean-current parameters (defaults: the paper's (0.5, 0, 0) m/s)."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


def direction(psi_c: float, beta_c: float) -> Tuple[float, float, float]:
    """Rz(psi_c) Ry(beta_c) e_1 of (C1): the unit vector the current flows along in {I}."""
    cb = math.cos(beta_c)
    return (cb * math.cos(psi_c), cb * math.sin(psi_c), -math.sin(beta_c))


def gauss_markov_step(x: float, mean: float, T: float, sigma: float, lo: float, hi: float,
                      h: float, n: float) -> float:
    """One exact step (C4) of a bounded (C5) first-order Gauss-Markov process.

    Parameters
    ----------
    x : float
        Value at t_k (any unit).
    mean : float
        The mean x_0 the process reverts to.
    T : float
        Time constant 1/mu [s], > 0.
    sigma : float
        Stationary standard deviation of the unbounded process (the unit of ``x``).
    lo, hi : float
        Bounds (C5).
    h : float
        Step t_{k+1} - t_k [s], > 0.
    n : float
        Standard-normal draw of the step.

    Returns
    -------
    float
        x_{k+1}, within [lo, hi].
    """
    a = math.exp(-h / T)                                     # (C4): exp(-h/T)
    s = sigma * math.sqrt(-math.expm1(-2.0 * h / T))         # (C4): sqrt(1 - exp(-2h/T))
    y = mean + a * (x - mean) + s * n                        # (C4)
    return lo if y < lo else (hi if y > hi else y)          # (C5)


def interpolate(profile: Profile, zeta: float) -> float:
    """V_c(zeta) of (C8): linear between the entries, constant beyond the ends [m/s]."""
    if zeta <= profile[0][0]:
        return profile[0][1]
    for (z_a, v_a), (z_b, v_b) in zip(profile, profile[1:]):
        if zeta <= z_b:
            # the fraction lies in [0, 1]: no overflow for any finite entries
            return v_a + (v_b - v_a) * ((zeta - z_a) / (z_b - z_a))
    return profile[-1][1]


class OceanCurrent:
    """The current (C1)-(C8) at the vehicle's position, as a sampled-data system (pure, no FMI).

    Parameters
    ----------
    params : mapping or namespace, optional
        Overrides of :data:`PARAMETERS` or a validated namespace.

    Notes
    -----
    Use: ``y = current.evaluate(t, position)`` at each communication point (any number of
    times; the state does not change), then ``current.advance(h)`` to move to the next one.
    The state: the communication-point index ``k`` and the Gauss-Markov values ``V``, ``psi``,
    ``beta`` at that point (the means at t0; unused by the other models). ``advance`` draws
    the noise of point k (:meth:`draws`) and applies (C4)-(C5), so the sequence depends on the
    seed and the steps only.
    """

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters)
    STATE_FIXED = frozenset({"model", "noisy", "_direction", "_profile"})

    def __init__(self, params: Any = None) -> None:
        if params is None or isinstance(params, Mapping):
            params = make_current_params(params)
        p = self.p = params
        self.model = int(p.model)
        self.noisy = self.model == GAUSS_MARKOV and (
            p.sigma_V > 0.0 or p.sigma_psi > 0.0 or p.sigma_beta > 0.0)
        self._direction = direction(p.psi_c0, p.beta_c0)  # (C1), the fixed direction
        self._profile: Profile = (parse_profile(p.profile)
                                  if self.model == PROFILE and p.profile.strip() else ())
        self.k = 0  # communication-point index of the state
        self.V = float(p.V_c0)  # Gauss-Markov state at point k (C4), the means at t0
        self.psi = float(p.psi_c0)
        self.beta = float(p.beta_c0)

    def draws(self, k: int) -> Tuple[float, float, float]:
        """The standard-normal n_k of (C4) for the speed, the direction, the vertical angle.

        A pure function of (seed, k) (string seeds are hashed with SHA-512 by
        ``random.Random``, stable across Python versions), as the sensor's draws.
        """
        rng = random.Random(f"antsmc-current:{int(self.p.seed)}:{k}")
        g = rng.gauss
        return g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0)

    def speed_direction(self, t: float, zeta: float) -> Tuple[float, float, float]:
        """(V_c [m/s], psi_c [rad], beta_c [rad]) at time ``t`` [s] and depth ``zeta`` [m]."""
        p, model = self.p, self.model
        if model == GAUSS_MARKOV:
            return self.V, self.psi, self.beta
        if model == CONSTANT:                                                    # (C2)
            speed = p.V_c0
        elif model == TIDAL:  # (C6); fmod keeps the phase accurate for long times
            speed = p.V_c0 + p.A_tide * math.sin(
                2.0 * math.pi * (math.fmod(t, p.T_tide) / p.T_tide) + p.phi_tide)
        elif self._profile:                                                      # (C8)
            speed = interpolate(self._profile, zeta)
        else:                                                                    # (C7)
            speed = p.V_c0 + p.dV_dzeta * (zeta - p.zeta_ref)
        return speed, p.psi_c0, p.beta_c0

    def evaluate(self, t: float, position: Sequence[float], check: bool = True
                 ) -> Tuple[float, ...]:
        """Outputs in the order of :data:`OUTPUTS` at time ``t`` [s], the vehicle at ``position``.

        Parameters
        ----------
        t : float
            Time of the communication point [s] (the tidal model's argument).
        position : sequence of float
            (xi, eta, zeta) of the vehicle in {I} [m]; zeta is the depth profile's argument.
        check : bool
            Check that the position is finite (False: the caller has, as the FMU adapter).

        Returns
        -------
        tuple of float
            (V_c_xi, V_c_eta, V_c_zeta [m/s] in {I}, V_c [m/s], psi_c, beta_c [rad]).
        """
        if check:
            check_finite(INPUT_NAMES, position, NAME)
        speed, psi, beta = self.speed_direction(t, position[2])
        d = self._direction if self.model != GAUSS_MARKOV else direction(psi, beta)
        # (C1); + 0.0 turns a -0.0 (V_c0 > 0 times -sin(0)) into 0.0: the paper's (0.5, 0, 0)
        return (speed * d[0] + 0.0, speed * d[1] + 0.0, speed * d[2] + 0.0, speed + 0.0,
                psi + 0.0, beta + 0.0)

    def advance(self, h: float) -> None:
        """Move from communication point k to k + 1, a step of ``h`` [s]: (C4)-(C5).

        Raises
        ------
        InputError
            If ``h`` is not positive and finite.
        """
        if not 0.0 < h < math.inf:
            raise InputError(f"{NAME}: step size h = {h!r} s must be positive and finite")
        if self.model == GAUSS_MARKOV:
            p = self.p
            n = self.draws(self.k) if self.noisy else (0.0, 0.0, 0.0)
            self.V = gauss_markov_step(self.V, p.V_c0, p.T_V, p.sigma_V, p.V_min, p.V_max,
                                       h, n[0])
            self.psi = gauss_markov_step(self.psi, p.psi_c0, p.T_psi, p.sigma_psi, p.psi_min,
                                         p.psi_max, h, n[1])
            self.beta = gauss_markov_step(self.beta, p.beta_c0, p.T_beta, p.sigma_beta,
                                          p.beta_min, p.beta_max, h, n[2])
        self.k += 1
