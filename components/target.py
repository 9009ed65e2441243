"""Target motion: the paper's timing law (49) and other parametrised trajectories.

Cao et al. (2020), Simulation section, eq. (49):
xi_d = 100 + 0.5 t, eta_d = 100 + 50 sin(0.01 t), zeta_d = 100 + 50 sin(0.01 t) [m].
Generalised here as xi_d = xi_d0 + U_d t, eta_d = eta_d0 + A_eta sin(omega_d t),
zeta_d = zeta_d0 + A_zeta sin(omega_d t), with the paper's numbers as defaults.

Other shapes (``trajectory`` parameter): a straight line at constant velocity, a circle or helix
(constant turn rate and climb rate), and piecewise-linear waypoints at constant speed. All give
the position p_d(t) [m] and velocity p_d_dot(t) [m/s] in {I}, analytically.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, List, Mapping, Optional, Tuple

from .variables import ParameterError, boolean, integer, make_params, real, string

NAME = "target"
Vec3 = Tuple[float, float, float]

PAPER, LINE, HELIX, WAYPOINTS = 0, 1, 2, 3
_P = "parameter"
PARAMETERS = (
    integer("trajectory", PAPER, "target motion: 0 paper law (49), 1 straight line, "
            "2 circle/helix, 3 waypoints", "(49)",
            choices={PAPER: "paper (49)", LINE: "line", HELIX: "helix", WAYPOINTS: "waypoints"}),
    real("xi_d0", _P, 100.0, "m", "target start xi (paper law, line)", "(49)"),
    real("eta_d0", _P, 100.0, "m", "target start eta (paper law, line)", "(49)"),
    real("zeta_d0", _P, 100.0, "m", "target start zeta (paper law, line)", "(49)"),
    real("U_d", _P, 0.5, "m/s", "paper law: xi speed", "(49)", tunable=True),
    real("A_eta", _P, 50.0, "m", "paper law: eta amplitude", "(49)"),
    real("A_zeta", _P, 50.0, "m", "paper law: zeta amplitude", "(49)"),
    real("omega_d", _P, 0.01, "rad/s", "paper law: angular frequency", "(49)"),
    real("V_xi", _P, 0.5, "m/s", "line: velocity, xi component", "chosen", tunable=True),
    real("V_eta", _P, 0.0, "m/s", "line: velocity, eta component", "chosen", tunable=True),
    real("V_zeta", _P, 0.0, "m/s", "line: velocity, zeta component", "chosen", tunable=True),
    real("c_xi", _P, 100.0, "m", "helix: centre xi", "chosen"),
    real("c_eta", _P, 100.0, "m", "helix: centre eta", "chosen"),
    real("c_zeta", _P, 100.0, "m", "helix: zeta at t = 0", "chosen"),
    real("R_c", _P, 30.0, "m", "helix: radius", "chosen", low=0.0),
    real("omega_c", _P, 0.02, "rad/s", "helix: turn rate (sign gives the direction)", "chosen",
         tunable=True),
    real("w_c", _P, 0.0, "m/s", "helix: zeta rate (0: horizontal circle)", "chosen",
         tunable=True),
    real("phase_c", _P, 0.0, "rad", "helix: angle at t = 0", "chosen"),
    string("waypoints", "100,100,100; 150,100,100; 150,150,120; 100,150,120",
           "waypoints: 'xi,eta,zeta; xi,eta,zeta; ...' in m (at least two)"),
    real("U_wp", _P, 0.5, "m/s", "waypoints: speed along the path", "chosen",
         low=0.0, low_open=True),
    boolean("wp_loop", False, "waypoints: return to the first point and repeat (else stop at "
            "the last)"),
)


def parse_waypoints(text: str) -> List[Vec3]:
    """Parse ``'x,y,z; x,y,z; ...'`` into points [m].

    Raises
    ------
    ParameterError
        Naming the parameter and the bad entry.
    """
    points: List[Vec3] = []
    for i, chunk in enumerate(c for c in text.replace("\n", ";").split(";") if c.strip()):
        parts = [s for s in chunk.replace(" ", ",").split(",") if s.strip()]
        try:
            values = [float(s) for s in parts]
        except ValueError:
            values = []
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise ParameterError(
                f"{NAME}: parameter waypoints: entry {i + 1} {chunk.strip()!r} is not "
                "'xi,eta,zeta' with three finite numbers")
        points.append((values[0], values[1], values[2]))
    if len(points) < 2:
        raise ParameterError(
            f"{NAME}: parameter waypoints = {text!r} must hold at least two points")
    return points


# Smallest positive sample period T_s of the TargetSensor (components.sensor): below it
# (t - t0) / T_s overflows towards inf in sensor.sample_index for ordinary times.
T_S_MIN = 1e-9


def check_params(p: Any) -> None:
    """Cross-parameter checks: parseable waypoints with a path of non-zero length.

    Also the cross-check of the TargetSensor FMU (target + sensor parameters): there the
    sample period must be ``T_s = 0`` or ``T_s >= T_S_MIN`` (1e-9 s).
    """
    T_s = getattr(p, "T_s", None)
    if T_s is not None and 0.0 < T_s < T_S_MIN:
        raise ParameterError(
            f"{NAME}: parameter T_s = {T_s!r} must be 0 (a sample at every communication "
            f"point) or at least {T_S_MIN:g} s: a shorter sample period makes the sample index "
            "(t - t0) / T_s overflow")
    if int(p.trajectory) == WAYPOINTS:
        pts = parse_waypoints(p.waypoints)
        if sum(math.dist(a, b) for a, b in zip(pts, pts[1:])) <= 0.0:
            raise ParameterError(f"{NAME}: parameter waypoints: the path has zero length")


def make_target_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated target parameters (defaults: law (49)); see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


class Trajectory:
    """Target position and velocity as functions of time (pure, no FMI).

    Parameters
    ----------
    params : mapping or namespace, optional
        Overrides of :data:`PARAMETERS` or a validated namespace.
    """

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters; ``offset`` is state)
    STATE_FIXED = frozenset({"kind", "points", "cum", "paper"})
    #: the offset is None until a manoeuvre (see :meth:`continued_from`)
    STATE_OPTIONAL = frozenset({"offset"})

    def __init__(self, params: Any = None) -> None:
        if params is None or isinstance(params, Mapping):
            params = make_target_params(params)
        self.p = params
        self.offset: Optional[Vec3] = None  # added to the position after a manoeuvre
        self.kind = int(params.trajectory)
        if self.kind == WAYPOINTS:
            pts = parse_waypoints(params.waypoints)
            if params.wp_loop:
                pts = pts + [pts[0]]
            self.points = pts
            lengths = [math.dist(a, b) for a, b in zip(pts, pts[1:])]
            self.cum = [0.0]
            for seg in lengths:
                self.cum.append(self.cum[-1] + seg)
        # the constants of (49), bound once: (xi_d0, U_d, eta_d0, A_eta, zeta_d0, A_zeta,
        # omega_d, A_eta omega_d, A_zeta omega_d)
        self.paper = (params.xi_d0, params.U_d, params.eta_d0, params.A_eta, params.zeta_d0,
                      params.A_zeta, params.omega_d, params.A_eta * params.omega_d,
                      params.A_zeta * params.omega_d)

    def continued_from(self, old: Trajectory, t: float) -> None:
        """Go on from where ``old`` is at time ``t`` [s]: a manoeuvre (issue #19).

        This trajectory is made from changed parameters (a tunable speed, velocity or turn
        rate set by a scenario event at ``t``); its position is shifted by the constant
        ``offset`` = p_old(t) - p_new(t) so that the target does not jump: the position is
        continuous at ``t`` and the velocity changes there (a turn, a sprint).
        """
        self.offset = None
        (a, b, c), _ = old(t)
        (x, y, z), _ = self(t)
        self.offset = (a - x, b - y, c - z)

    def __call__(self, t: float) -> Tuple[Vec3, Vec3]:
        """Position [m] and velocity [m/s] of the target at time ``t`` [s]."""
        if self.offset is not None:
            (x, y, z), vel = self._at(t)
            dx, dy, dz = self.offset
            return (x + dx, y + dy, z + dz), vel
        return self._at(t)

    def _at(self, t: float) -> Tuple[Vec3, Vec3]:
        """Position and velocity of the trajectory's own law (no offset)."""
        p = self.p
        if self.kind == PAPER:  # (49)
            xi_d0, U_d, eta_d0, A_eta, zeta_d0, A_zeta, omega_d, A_eta_w, A_zeta_w = self.paper
            wt = omega_d * t
            s, c = math.sin(wt), math.cos(wt)
            pos = (xi_d0 + U_d * t, eta_d0 + A_eta * s, zeta_d0 + A_zeta * s)
            vel = (U_d, A_eta_w * c, A_zeta_w * c)
            return pos, vel
        if self.kind == LINE:
            vel = (p.V_xi, p.V_eta, p.V_zeta)
            return (p.xi_d0 + vel[0] * t, p.eta_d0 + vel[1] * t, p.zeta_d0 + vel[2] * t), vel
        if self.kind == HELIX:
            ang = p.phase_c + p.omega_c * t
            s, c = math.sin(ang), math.cos(ang)
            pos = (p.c_xi + p.R_c * c, p.c_eta + p.R_c * s, p.c_zeta + p.w_c * t)
            vel = (-p.R_c * p.omega_c * s, p.R_c * p.omega_c * c, p.w_c)
            return pos, vel
        return self._waypoint(t)

    def _waypoint(self, t: float) -> Tuple[Vec3, Vec3]:
        total = self.cum[-1]
        dist = max(0.0, t) * self.p.U_wp
        if self.p.wp_loop:
            dist = math.fmod(dist, total)
        elif dist >= total:
            return self.points[-1], (0.0, 0.0, 0.0)
        # segment index j with cum[j] <= dist < cum[j+1]
        j = 0
        while j + 2 < len(self.cum) and self.cum[j + 1] <= dist:
            j += 1
        a, b = self.points[j], self.points[j + 1]
        seg = self.cum[j + 1] - self.cum[j]
        if seg <= 0.0:
            return a, (0.0, 0.0, 0.0)
        f = (dist - self.cum[j]) / seg
        direction = tuple((bi - ai) / seg for ai, bi in zip(a, b))
        pos = tuple(ai + f * (bi - ai) for ai, bi in zip(a, b))
        vel = tuple(self.p.U_wp * d for d in direction)
        return (pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2])
