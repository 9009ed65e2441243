"""5-DOF model of the WL-4 AUV: kinematics (1) and dynamics (2) of Cao et al. (2020).

Cao, Sun, Zhang, Jiao, Wang, Liu, "Target tracking control of underactuated AUV based on
adaptive nonsingular terminal sliding mode control", Int. J. Adv. Robotic Systems 17(2), 2020,
DOI 10.1177/1729881420919941. Equation numbers below are the paper's; corrections follow
``docs/equations.md``.

State and frames (SNAME notation, Fossen, *Handbook of Marine Craft Hydrodynamics and Motion
Control*, 2nd ed., 2021): position (xi, eta, zeta) in the inertial frame {I} with zeta positive
down, pitch theta and yaw psi (roll ignored), body velocities (u, v, w, q, r) in {B}.

* Kinematics (1): p_dot = R(theta, psi) nu_lin, theta_dot = q, psi_dot = r / cos(theta), with
  R = Rz(psi) Ry(theta).
* Dynamics (2) with m11 = m - X_udot, m22 = m - Y_vdot, m33 = m - Z_wdot, m55 = I_y - M_qdot,
  m66 = I_z - N_rdot (Table 1) and restoring moment m g GM_L sin(theta).
* Damping d_i: linear + quadratic + coupling terms (below), every coefficient a parameter. The
  paper does not publish them. Defaults: Prestero (2001) REMUS coefficients scaled to WL-4 size
  (geometric factor 1.42) with the Munk parts removed, as derived in the design note; the
  surge drag X_uu is chosen inside the derived range so that the steady thrust is the paper's
  ~10 N. (Prestero, "Verification of a six-degree of freedom simulation model for the REMUS
  AUV", MIT/WHOI MS thesis, 2001, Table 4.2.)
* Ocean current V_c (constant, in {I}; irrotational): ``current_model = 0`` (default) is the
  physical relative-velocity form (Fossen 2021, Sec. 10.3): (2) is integrated for
  nu_r = nu - nu_c, nu_c = R^T V_c, and the vehicle drifts, p_dot = R nu_r + V_c.
  ``current_model = 1`` is the paper's alternative reading "current as additive tau_e, no drift":
  tau_e,i = d_i(nu) - d_i(nu - nu_c) enters (2) and p_dot = R nu.
  ``current_source = 0`` (default) takes V_c from the parameters V_c_xi, V_c_eta, V_c_zeta;
  ``current_source = 1`` from the inputs V_c_xi_in, V_c_eta_in, V_c_zeta_in (e.g. an
  ``OceanCurrent`` FMU, :mod:`components.current`), held over each communication step (C9): a
  uniform current that varies in time enters the relative form exactly as a constant one for
  a neutrally buoyant vehicle (the derivation in ``docs/plant.md``).
* Optional additive disturbances tau_e (inputs) enter (2) with the paper's minus sign, and
  optional actuator limits and a first-order actuator lag (off by default, as in the paper).

The integrator (RK4, :func:`components.integrators.rk4_step`) lives in
:mod:`components.integrators`; :meth:`PlantModel.step` runs its sub-steps (the same ones as
``integrate``) and checks |theta| < theta_limit after each (one comparison): the kinematics (1)
are singular at theta = +-pi/2, and a sub-step can step over the singular point without any
stage landing near it, so the run stops with :class:`PlantDomainError` at the limit instead.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
import struct
from math import degrees, pi, radians  # not in C's math.h (plant.pxd: math is C's)
from types import SimpleNamespace
from typing import Any, Callable, List, Mapping, Optional, Sequence, Tuple

from .integrators import substeps_for
from .variables import InputError, ParameterError, boolean, check_finite, integer, make_params, real

NAME = "plant"

_P = "parameter"
V_C_MAX = 3.0  # m/s: the largest |component| of the current parameters V_c_* (below)
PARAMETERS = (
    # Table 1 of the paper
    real("m", _P, 83.7, "kg", "vehicle mass m", "Table 1", low=0.0, low_open=True),
    real("GM_L", _P, 0.0118, "m", "metacentric height h (11.8 mm) of the restoring moment "
         "m g h sin(theta)", "(2), Table 1", low=0.0),
    real("g", _P, 9.81, "m/s2", "acceleration of gravity", "(2)", low=0.0, low_open=True),
    real("I_y", _P, 22.27, "kg.m2", "moment of inertia about y_B", "Table 1",
         low=0.0, low_open=True),
    real("I_z", _P, 22.16, "kg.m2", "moment of inertia about z_B", "Table 1",
         low=0.0, low_open=True),
    real("X_udot", _P, -6.76, "kg", "added mass in surge", "Table 1"),
    real("Y_vdot", _P, -102.8, "kg", "added mass in sway", "Table 1"),
    real("Z_wdot", _P, -106.8, "kg", "added mass in heave", "Table 1"),
    real("M_qdot", _P, -27.84, "kg.m2", "added inertia in pitch", "Table 1"),
    real("N_rdot", _P, -27.04, "kg.m2", "added inertia in yaw", "Table 1"),
    # Damping d_i(u, v, w, q, r) of (2): chosen (design note, scaled Prestero 2001)
    real("X_u", _P, -4.5, "kg/s", "linear surge damping (d_u += X_u u)", "(2), chosen"),
    real("X_uu", _P, -12.0, "kg/m", "quadratic surge drag (d_u += X_uu u|u|)", "(2), chosen"),
    real("Y_v", _P, -9.3, "kg/s", "linear sway damping (d_v += Y_v v)", "(2), chosen"),
    real("Y_vv", _P, -264.0, "kg/m", "cross-flow drag (d_v += Y_vv v|v|)", "(2), chosen"),
    real("Y_uv", _P, -57.7, "kg/m", "body/fin lift (d_v += Y_uv u v)", "(2), chosen"),
    real("Y_ur", _P, 17.6, "kg", "fin lift, rate (d_v += Y_ur u r)", "(2), chosen"),
    real("Y_rr", _P, 2.6, "kg.m", "cross-flow drag (d_v += Y_rr r|r|)", "(2), chosen"),
    real("Z_w", _P, -9.5, "kg/s", "linear heave damping (d_w += Z_w w)", "(2), chosen"),
    real("Z_ww", _P, -264.0, "kg/m", "cross-flow drag (d_w += Z_ww w|w|)", "(2), chosen"),
    real("Z_uw", _P, -57.7, "kg/m", "body/fin lift (d_w += Z_uw u w)", "(2), chosen"),
    real("Z_uq", _P, -17.6, "kg", "fin lift, rate (d_w += Z_uq u q)", "(2), chosen"),
    real("Z_qq", _P, -2.6, "kg.m", "cross-flow drag (d_w += Z_qq q|q|)", "(2), chosen"),
    real("M_q", _P, -35.0, "kg.m2/s", "linear pitch damping (d_q += M_q q)", "(2), chosen"),
    real("M_qq", _P, -54.0, "kg.m2", "quadratic pitch damping (d_q += M_qq q|q|)",
         "(2), chosen"),
    real("M_uw", _P, -30.2, "kg", "body/fin lift moment (d_q += M_uw u w)", "(2), chosen"),
    real("M_uq", _P, -8.1, "kg.m", "fin lift moment, rate (d_q += M_uq u q)", "(2), chosen"),
    real("M_ww", _P, 9.1, "kg", "cross-flow moment (d_q += M_ww w|w|)", "(2), chosen"),
    real("N_r", _P, -49.0, "kg.m2/s", "linear yaw damping (d_r += N_r r)", "(2), chosen"),
    real("N_rr", _P, -54.0, "kg.m2", "quadratic yaw damping (d_r += N_rr r|r|)", "(2), chosen"),
    real("N_uv", _P, 30.2, "kg", "body/fin lift moment (d_r += N_uv u v)", "(2), chosen"),
    real("N_ur", _P, -8.1, "kg.m", "fin lift moment, rate (d_r += N_ur u r)", "(2), chosen"),
    real("N_vv", _P, -9.1, "kg", "cross-flow moment (d_r += N_vv v|v|)", "(2), chosen"),
    # Ocean current (paper: steady, (0.5, 0, 0) m/s). Each component within +-V_C_MAX: the
    # strongest ocean currents (the Gulf Stream's core, tidal races) run at about 2.5 m/s,
    # faster than this vehicle can swim; a value beyond is a typo (-1e9 blew up at t = 0)
    real("V_c_xi", _P, 0.5, "m/s", "ocean current velocity, xi component in {I} (|V_c_xi| <= "
         "3 m/s: the strongest ocean currents run at about 2.5 m/s)", "Simulation section",
         tunable=True, low=-V_C_MAX, high=V_C_MAX),
    real("V_c_eta", _P, 0.0, "m/s", "ocean current velocity, eta component in {I} "
         "(|V_c_eta| <= 3 m/s)", "Simulation section", tunable=True, low=-V_C_MAX,
         high=V_C_MAX),
    real("V_c_zeta", _P, 0.0, "m/s", "ocean current velocity, zeta component in {I} "
         "(|V_c_zeta| <= 3 m/s)", "Simulation section", tunable=True, low=-V_C_MAX,
         high=V_C_MAX),
    integer("current_model", 0, "how the current acts: 0 physical relative velocity with "
            "drift; 1 additive tau_e forces, no drift", "(2), design note",
            choices={0: "relative velocity", 1: "additive tau_e"}),
    integer("current_source", 0, "where V_c comes from: 0 the parameters V_c_xi, V_c_eta, "
            "V_c_zeta; 1 the inputs V_c_xi_in, V_c_eta_in, V_c_zeta_in, held over each "
            "communication step (e.g. from an OceanCurrent FMU)", "(C9), docs/plant.md",
            choices={0: "parameters", 1: "inputs"}),
    # Actuators (not in the paper; off by default)
    real("tau_u_max", _P, 0.0, "N", "thrust limit |tau_u| (0: no limit)", "chosen", low=0.0,
         tunable=True),
    real("tau_q_max", _P, 0.0, "N.m", "elevator moment limit |tau_q| (0: no limit)", "chosen",
         low=0.0, tunable=True),
    real("tau_r_max", _P, 0.0, "N.m", "rudder moment limit |tau_r| (0: no limit)", "chosen",
         low=0.0, tunable=True),
    real("T_act", _P, 0.0, "s", "first-order actuator time constant (0: ideal actuators)",
         "chosen", low=0.0),
    # Actuator faults (issue #30): a stuck actuator holds the force it delivers when it sticks
    boolean("stuck_u", False, "actuator fault: the thruster stuck, delivering the thrust "
            "tau_u_act it delivers when it sticks, whatever the command, until released",
            "chosen, docs/events.md", tunable=True),
    boolean("stuck_q", False, "actuator fault: the elevator stuck at the moment tau_q_act it "
            "delivers when it sticks, whatever the command, until released",
            "chosen, docs/events.md", tunable=True),
    boolean("stuck_r", False, "actuator fault: the rudder stuck at the moment tau_r_act it "
            "delivers when it sticks, whatever the command, until released",
            "chosen, docs/events.md", tunable=True),
    # Initial conditions (paper's simulation section)
    real("xi_0", _P, 95.0, "m", "initial xi position", "Simulation section"),
    real("eta_0", _P, 95.0, "m", "initial eta position", "Simulation section"),
    real("zeta_0", _P, 95.0, "m", "initial zeta position (depth)", "Simulation section"),
    real("theta_0", _P, 0.0, "rad", "initial pitch angle", "Simulation section",
         low=-pi / 2, high=pi / 2, low_open=True, high_open=True),
    real("psi_0", _P, 0.0, "rad", "initial yaw angle", "Simulation section"),
    real("u_0", _P, 0.0, "m/s", "initial surge velocity over ground", "Simulation section"),
    real("v_0", _P, 0.0, "m/s", "initial sway velocity over ground", "Simulation section"),
    real("w_0", _P, 0.0, "m/s", "initial heave velocity over ground", "Simulation section"),
    real("q_0", _P, 0.0, "rad/s", "initial pitch rate", "Simulation section"),
    real("r_0", _P, 0.0, "rad/s", "initial yaw rate", "Simulation section"),
    # Numerics
    real("max_substep", _P, 0.01, "s", "longest internal RK4 step; a communication step h is "
         "split into ceil(h/max_substep) sub-steps", "chosen", low=0.0, low_open=True),
    integer("max_substeps_per_step", 100000, "bound on the RK4 sub-steps of one communication "
            "step: a step with ceil(h/max_substep) above it is refused (bounded work per "
            "doStep; the paper's case takes 1)", "chosen", low=1),
    # theta_limit = 89 deg: RK4's error in psi grows with |q| dt / cos(theta); integrating
    # psi_dot = r / cos(theta) of (1) up to the limit (q = 0.15 rad/s, dt = 0.01 s) gives 1e-7 rad
    # at 89 deg but 2e-4 rad at 89.9 deg. Within the limit the model is trustworthy; the check
    # stops the run there. paper.toml peaks at 78.8 deg, paper-prestero-mqq.toml at 85.0 deg;
    # paper-additive-current.toml reaches 89.48 deg and stops at the limit (docs/plant.md).
    real("theta_limit", _P, radians(89.0), "rad", "pitch limit of the model (89 deg): a "
         "sub-step that ends with |theta| >= theta_limit stops the run with an error, before "
         "the singularity of (1) at +-pi/2", "(1), chosen",
         low=0.0, high=pi / 2, low_open=True, high_open=True),
    boolean("wrap_psi", False, "wrap the yaw output to (-pi, pi] (default: continuous yaw)"),
)

_I = "input"
INPUTS = (
    real("tau_u", _I, 0.0, "N", "commanded thrust", "(2)"),
    real("tau_q", _I, 0.0, "N.m", "commanded pitch moment (elevators)", "(2)"),
    real("tau_r", _I, 0.0, "N.m", "commanded yaw moment (rudders)", "(2)"),
    real("tau_eu", _I, 0.0, "N", "additive disturbance force, surge (enters with minus)", "(2)"),
    real("tau_ev", _I, 0.0, "N", "additive disturbance force, sway", "(2)"),
    real("tau_ew", _I, 0.0, "N", "additive disturbance force, heave", "(2)"),
    real("tau_eq", _I, 0.0, "N.m", "additive disturbance moment, pitch", "(2)"),
    real("tau_er", _I, 0.0, "N.m", "additive disturbance moment, yaw", "(2)"),
    # the current from inputs (current_source = 1; ignored otherwise), held over each step
    real("V_c_xi_in", _I, 0.5, "m/s", "ocean current velocity from an input, xi component in "
         "{I} (current_source = 1)", "(C9)"),
    real("V_c_eta_in", _I, 0.0, "m/s", "ocean current velocity from an input, eta component "
         "in {I} (current_source = 1)", "(C9)"),
    real("V_c_zeta_in", _I, 0.0, "m/s", "ocean current velocity from an input, zeta component "
         "in {I} (current_source = 1)", "(C9)"),
)

_O = "output"
OUTPUTS = (
    real("xi", _O, 95.0, "m", "position xi in {I}", "(1)"),
    real("eta", _O, 95.0, "m", "position eta in {I}", "(1)"),
    real("zeta", _O, 95.0, "m", "position zeta (depth, down) in {I}", "(1)"),
    real("theta", _O, 0.0, "rad", "pitch angle", "(1)"),
    real("psi", _O, 0.0, "rad", "yaw angle", "(1)"),
    real("u", _O, 0.0, "m/s", "surge velocity over ground, in {B}", "(1), (2)"),
    real("v", _O, 0.0, "m/s", "sway velocity over ground, in {B}", "(1), (2)"),
    real("w", _O, 0.0, "m/s", "heave velocity over ground, in {B}", "(1), (2)"),
    real("q", _O, 0.0, "rad/s", "pitch rate", "(1), (2)"),
    real("r", _O, 0.0, "rad/s", "yaw rate", "(1), (2)"),
    real("u_r", _O, 0.0, "m/s", "surge velocity relative to the water", "(2), design note"),
    real("v_r", _O, 0.0, "m/s", "sway velocity relative to the water", "(2), design note"),
    real("w_r", _O, 0.0, "m/s", "heave velocity relative to the water", "(2), design note"),
    real("tau_u_act", _O, 0.0, "N", "thrust applied (after limits and lag)", "(2)"),
    real("tau_q_act", _O, 0.0, "N.m", "pitch moment applied (after limits and lag)", "(2)"),
    real("tau_r_act", _O, 0.0, "N.m", "yaw moment applied (after limits and lag)", "(2)"),
)

INPUT_NAMES = tuple(v.name for v in INPUTS)
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)

DAMPING_NAMES = ("X_u", "X_uu", "Y_v", "Y_vv", "Y_uv", "Y_ur", "Y_rr", "Z_w", "Z_ww", "Z_uw",
                 "Z_uq", "Z_qq", "M_q", "M_qq", "M_uw", "M_uq", "M_ww", "N_r", "N_rr", "N_uv",
                 "N_ur", "N_vv")

# Indices into the state vector
XI, ETA, ZETA, THETA, PSI, U, V, W, Q, R, TU, TQ, TR = range(13)
COS_THETA_MIN = 1e-6  # below this |cos(theta)| the Euler kinematics (1) are singular


class PlantDomainError(ArithmeticError):
    """The state left the domain of the model (e.g. theta = +-pi/2 where (1) is singular).

    ``kind`` (:func:`components.variables.failure_kind`): ``"singular"`` (the pitch reached
    its limit on the way to +-pi/2) or ``"non_finite"`` (the state blew up).
    """

    def __init__(self, message: str, kind: str = "singular") -> None:
        super().__init__(message)
        self.kind = kind


class SingularPitchError(PlantDomainError):
    """A right-hand-side evaluation met |cos(theta)| < :data:`COS_THETA_MIN` (a stage value).

    Parameters
    ----------
    message : str
        The message.
    theta : float
        The pitch angle of the evaluation [rad].
    """

    def __init__(self, message: str, theta: float) -> None:
        super().__init__(message)
        self.theta = theta


def check_params(p: Any) -> None:
    """Cross-parameter checks: m11 ... m66 of (2) positive, |theta_0| < theta_limit."""
    masses = {
        "m - X_udot (m11)": p.m - p.X_udot, "m - Y_vdot (m22)": p.m - p.Y_vdot,
        "m - Z_wdot (m33)": p.m - p.Z_wdot, "I_y - M_qdot (m55)": p.I_y - p.M_qdot,
        "I_z - N_rdot (m66)": p.I_z - p.N_rdot,
    }
    for label, value in masses.items():
        if not value > 0.0:
            raise ParameterError(f"{NAME}: {label} = {value:.6g} must be positive")
    if not abs(p.theta_0) < p.theta_limit:
        raise ParameterError(
            f"{NAME}: |theta_0| = {abs(p.theta_0):.6g} rad must be below theta_limit = "
            f"{p.theta_limit:.6g} rad ({degrees(p.theta_limit):.2f} deg)")


def make_plant_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated plant parameters (defaults: the paper's case); see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


def rotation(theta: float, psi: float) -> Tuple[Tuple[float, float, float], ...]:
    """R(theta, psi) = Rz(psi) Ry(theta) of (1), row-major 3x3 [-]."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return ((cp * ct, -sp, cp * st),
            (sp * ct, cp, sp * st),
            (-st, 0.0, ct))


def current_in_body(p: Any, theta: float, psi: float,
                    current: Optional[Sequence[float]] = None) -> Tuple[float, float, float]:
    """nu_c = R^T V_c: the current expressed in {B} [m/s].

    ``current``: V_c in {I} [m/s]; None: the parameters V_c_xi, V_c_eta, V_c_zeta of ``p``.
    """
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    a, b, c = (p.V_c_xi, p.V_c_eta, p.V_c_zeta) if current is None else current
    return (ct * cp * a + ct * sp * b - st * c,
            -sp * a + cp * b,
            st * cp * a + st * sp * b + ct * c)


class PlantModel:
    """The WL-4 plant as a right-hand side and a stepper (pure, no FMI).

    Parameters
    ----------
    params : mapping or namespace, optional
        Overrides of :data:`PARAMETERS` (a mapping) or an already validated namespace.

    Notes
    -----
    The state vector is ``[xi, eta, zeta, theta, psi, u_s, v_s, w_s, q, r, ta_u, ta_q, ta_r]``
    where (u_s, v_s, w_s) are the velocities (2) is integrated for: relative to the water for
    ``current_model = 0``, over ground for ``current_model = 1``; ta_* are the applied actuator
    forces (states only when ``T_act > 0``).

    The current V_c in {I}: the parameters (``current_source = 0``), or, with
    ``current_source = 1`` (:attr:`current_inputs`), the ``current`` argument of
    :meth:`initial_state`, :meth:`outputs`, :meth:`derivatives`, :meth:`rhs`,
    :meth:`dynamics` and :meth:`step`, held over the step (C9). A current given as an
    argument is used whatever ``current_source`` says; None (the default) means the
    parameters.
    """

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (made from the parameters; the state vector is
    #: the adapter's; ``_substeps`` is a cache of the last step size's split)
    STATE_FIXED = frozenset({
        "m11", "m22", "m33", "m55", "m66", "mgh", "relative", "limits", "limited", "T_act",
        "_current", "_damping", "theta_limit", "current_inputs", "stuck"})

    #: caches rebuilt on demand: saved as None in an FMU state (:mod:`components.state`)
    STATE_DERIVED = frozenset({"_dynamics"})

    def __init__(self, params: Any = None) -> None:
        if params is None or isinstance(params, Mapping):
            params = make_plant_params(params)
        p = params
        self.p = p
        self.m11 = p.m - p.X_udot      # (2)
        self.m22 = p.m - p.Y_vdot
        self.m33 = p.m - p.Z_wdot
        self.m55 = p.I_y - p.M_qdot
        self.m66 = p.I_z - p.N_rdot
        self.mgh = p.m * p.g * p.GM_L  # restoring moment coefficient [N.m]
        self.relative = int(p.current_model) == 0
        self.limits = (p.tau_u_max, p.tau_q_max, p.tau_r_max)
        self.limited = any(lim > 0.0 for lim in self.limits)
        self.T_act = p.T_act
        #: the actuators stuck at what they deliver (issue #30), (thrust, elevator, rudder)
        self.stuck = (bool(p.stuck_u), bool(p.stuck_q), bool(p.stuck_r))
        self._current = (p.V_c_xi, p.V_c_eta, p.V_c_zeta)
        self.current_inputs = int(p.current_source) == 1  # V_c from the inputs (C9)
        self._damping = tuple(getattr(p, n) for n in DAMPING_NAMES)
        self.theta_limit = p.theta_limit
        self._substeps = (0.0, 0.0, 1)  # (h, max_substep, ceil(h / max_substep)), last step
        # (bytes of tau_e [and V_c], g): dynamics() of the last disturbances [and current]
        self._dynamics: Any = None

    # -- state <-> outputs ---------------------------------------------------------------
    def initial_state(self, current: Optional[Sequence[float]] = None) -> List[float]:
        """State at t0 from the initial-condition parameters (velocities over ground).

        ``current``: V_c in {I} at t0 [m/s] (None: the parameters); in the relative form the
        integrated velocity is nu_r(t0) = nu_0 - R^T V_c(t0).
        """
        p = self.p
        u, v, w = p.u_0, p.v_0, p.w_0
        if self.relative:
            cu, cv, cw = current_in_body(p, p.theta_0, p.psi_0, current)
            u, v, w = u - cu, v - cv, w - cw
        return [p.xi_0, p.eta_0, p.zeta_0, p.theta_0, p.psi_0, u, v, w, p.q_0, p.r_0,
                0.0, 0.0, 0.0]

    def outputs(self, x: Sequence[float], current: Optional[Sequence[float]] = None
                ) -> Tuple[float, ...]:
        """Outputs in the order of :data:`OUTPUTS` for state ``x``.

        ``current``: V_c in {I} [m/s] that the over-ground (relative form) or the relative
        (additive form) velocities are made with; None: the parameters.
        """
        theta, psi = x[THETA], x[PSI]
        ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
        a, b, c = self._current if current is None else current
        # nu_c = R^T V_c, as in current_in_body
        cu, cv, cw = (ct * cp * a + ct * sp * b - st * c, -sp * a + cp * b,
                      st * cp * a + st * sp * b + ct * c)
        if self.relative:
            u_r, v_r, w_r = x[U], x[V], x[W]
            u, v, w = u_r + cu, v_r + cv, w_r + cw
        else:
            u, v, w = x[U], x[V], x[W]
            u_r, v_r, w_r = u - cu, v - cv, w - cw
        if self.p.wrap_psi:
            psi = math.atan2(math.sin(psi), math.cos(psi))
        return (x[XI], x[ETA], x[ZETA], theta, psi, u, v, w, x[Q], x[R], u_r, v_r, w_r,
                x[TU], x[TQ], x[TR])

    # -- dynamics ------------------------------------------------------------------------
    def saturate(self, tau: Sequence[float]) -> Tuple[float, float, float]:
        """Apply the actuator limits (0: none) to (tau_u, tau_q, tau_r)."""
        lu, lq, lr = self.limits
        tu, tq, tr = tau
        return (min(lu, max(-lu, tu)) if lu > 0.0 else tu,
                min(lq, max(-lq, tq)) if lq > 0.0 else tq,
                min(lr, max(-lr, tr)) if lr > 0.0 else tr)

    def derivatives(self, t: float, x: Sequence[float], tau: Sequence[float],
                    tau_e: Sequence[float], current: Optional[Sequence[float]] = None
                    ) -> List[float]:
        """Right-hand side of (1)-(2).

        Parameters
        ----------
        t : float
            Time [s] (the model is autonomous; kept for the integrator interface).
        x : sequence of float
            State (see the class notes).
        tau : sequence of float
            Commanded (tau_u [N], tau_q [N.m], tau_r [N.m]), held over the step.
        tau_e : sequence of float
            Additive disturbances (tau_eu, tau_ev, tau_ew [N], tau_eq, tau_er [N.m]).
        current : sequence of float, optional
            V_c in {I} [m/s], held over the step (C9); None: the parameters.

        Returns
        -------
        list of float
            dx/dt.

        Raises
        ------
        SingularPitchError
            (a :class:`PlantDomainError`) if |cos(theta)| < 1e-6, where psi_dot = r / cos(theta)
            of (1) is singular. Inside :meth:`step` ``x`` is an RK4 stage value, which may be far
            off the trajectory; :meth:`step` then reports the last accepted sub-step instead.
        """
        rhs = self.rhs(tau, tau_e, current)
        return list(rhs(t, x[THETA], x[PSI], x[U], x[V], x[W], x[Q], x[R], x[TU], x[TQ],
                        x[TR]))

    def rhs(self, tau: Sequence[float], tau_e: Sequence[float],
            current: Optional[Sequence[float]] = None) -> Callable[..., Tuple[float, ...]]:
        """The right-hand side of (1)-(2) for inputs held over a step, on scalars.

        Parameters
        ----------
        tau, tau_e : sequence of float
            As in :meth:`derivatives` [N, N.m].
        current : sequence of float, optional
            As in :meth:`derivatives` [m/s].

        Returns
        -------
        callable
            ``f(t, theta, psi, u_s, v_s, w_s, q, r, ta_u, ta_q, ta_r)`` -> dx/dt as a tuple in
            state order (the positions do not enter (1)-(2)): :meth:`dynamics` (the one
            implementation of (1)-(2), which :meth:`step` integrates) with the actuator
            states.
        """
        g = self.dynamics(tau_e, current)
        T_act = self.T_act
        su, sq, sr = self.saturate(tau) if (T_act > 0.0 or self.limited) else tau
        if T_act > 0.0 and any(self.stuck):
            ku, kq, kr = (0.0 if s else 1.0 / T_act for s in self.stuck)

            def f(t: float, theta: float, psi: float, us: float, vs: float, ws: float,
                  q: float, r: float, tu: float, tq: float, tr: float) -> Tuple[float, ...]:
                # a stuck actuator's state does not move (issue #30); the others lag
                return g(t, theta, psi, us, vs, ws, q, r, tu, tq, tr) + (
                    (su - tu) * ku, (sq - tq) * kq, (sr - tr) * kr)
        elif T_act > 0.0:
            def f(t: float, theta: float, psi: float, us: float, vs: float, ws: float,
                  q: float, r: float, tu: float, tq: float, tr: float) -> Tuple[float, ...]:
                # the applied forces are states: first-order lag towards the commands
                return g(t, theta, psi, us, vs, ws, q, r, tu, tq, tr) + (
                    (su - tu) / T_act, (sq - tq) / T_act, (sr - tr) / T_act)
        else:
            def f(t: float, theta: float, psi: float, us: float, vs: float, ws: float,
                  q: float, r: float, tu: float, tq: float, tr: float) -> Tuple[float, ...]:
                # ideal actuators: the applied forces are the (limited) commands
                return g(t, theta, psi, us, vs, ws, q, r, su, sq, sr) + (0.0, 0.0, 0.0)
        return f

    def dynamics(self, tau_e: Sequence[float], current: Optional[Sequence[float]] = None
                 ) -> Callable[..., Tuple[float, ...]]:
        """(1)-(2) on scalars, with the disturbances ``tau_e`` held over a step.

        Parameters
        ----------
        tau_e : sequence of float
            Additive disturbances (tau_eu, tau_ev, tau_ew [N], tau_eq, tau_er [N.m]).
        current : sequence of float, optional
            V_c in {I} [m/s], held over the step (C9); None: the parameters.

        Returns
        -------
        callable
            ``g(t, theta, psi, u_s, v_s, w_s, q, r, ta_u, ta_q, ta_r)`` -> the derivatives of
            (xi, eta, zeta, theta, psi, u_s, v_s, w_s, q, r) as a tuple, for the applied forces
            ta_u [N], ta_q, ta_r [N.m] (:meth:`rhs` adds the actuator states; :meth:`step`
            with ideal actuators holds the forces and integrates ``g`` alone).
        """
        # the closure depends on tau_e (and a current given) only (the other constants are
        # fixed at build): kept for the next step while the disturbances and the current are
        # the same to the bit (a -0.0 is not a 0.0; 40 bytes never equal 64)
        key = _PACK_TAU_E(*tau_e) if current is None else _PACK_TAU_E_CURRENT(*tau_e, *current)
        cached = self._dynamics
        if cached is None or cached[0] != key:
            cached = self._dynamics = (key, self._make_dynamics(tau_e, current))
        return cached[1]

    def _make_dynamics(self, tau_e: Sequence[float],
                       current: Optional[Sequence[float]] = None
                       ) -> Callable[..., Tuple[float, ...]]:
        """The closure of :meth:`dynamics` for ``tau_e`` (built anew: not cached here)."""
        # constants of the step, bound once (the stages below only read locals); the current
        # is held over the step (C9): for a uniform current (2) in nu_r is unchanged
        # C doubles where the components are compiled (Cython reads these annotations;
        # Python does not evaluate a local's annotation): the closure's constants
        a: float; b: float; c: float  # noqa: E702
        X_u: float; X_uu: float; Y_v: float; Y_vv: float; Y_uv: float; Y_ur: float  # noqa: E702
        Y_rr: float; Z_w: float; Z_ww: float; Z_uw: float; Z_uq: float; Z_qq: float  # noqa: E702
        M_q: float; M_qq: float; M_uw: float; M_uq: float; M_ww: float; N_r: float  # noqa: E702
        N_rr: float; N_uv: float; N_ur: float; N_vv: float  # noqa: E702
        m11: float; m22: float; m33: float; m55: float; m66: float; mgh: float  # noqa: E702
        eu: float; ev: float; ew: float; eq: float; er: float  # noqa: E702
        a, b, c = self._current if current is None else current
        (X_u, X_uu, Y_v, Y_vv, Y_uv, Y_ur, Y_rr, Z_w, Z_ww, Z_uw, Z_uq, Z_qq, M_q, M_qq, M_uw,
         M_uq, M_ww, N_r, N_rr, N_uv, N_ur, N_vv) = self._damping
        m11, m22, m33, m55, m66 = self.m11, self.m22, self.m33, self.m55, self.m66
        m33_11, m11_22, neg_m11 = m33 - m11, m11 - m22, -m11  # Coriolis coefficients of (2)
        mgh, relative = self.mgh, self.relative
        eu, ev, ew, eq, er = tau_e
        cos, sin = math.cos, math.sin

        def g(t: float, theta: float, psi: float, us: float, vs: float, ws: float, q: float,
              r: float, tu: float, tq: float, tr: float) -> Tuple[float, ...]:
            ct: float; st: float; cp: float; sp: float  # noqa: E702 - C doubles if compiled
            ct, st, cp, sp = cos(theta), sin(theta), cos(psi), sin(psi)
            if abs(ct) < COS_THETA_MIN:
                raise SingularPitchError(
                    f"{NAME}: pitch angle theta = {theta!r} rad ({degrees(theta):.2f} deg) "
                    f"reached +-pi/2 at t = {t!r} s, where the Euler-angle kinematics (1) are "
                    "singular", theta)
            ctcp, ctsp, stcp, stsp = ct * cp, ct * sp, st * cp, st * sp  # entries of R
            # nu_c = R^T V_c
            cu = ctcp * a + ctsp * b - st * c
            cv = -sp * a + cp * b
            cw = stcp * a + stsp * b + ct * c
            if relative:
                # (2) in the relative velocity nu_r (Coriolis and damping), drift in (1)
                u, v, w = us, vs, ws
                ug, vg, wg = us + cu, vs + cv, ws + cw
            else:
                # current as additive tau_e = d(nu) - d(nu_r): damping sees nu_r, no drift
                u, v, w = us - cu, vs - cv, ws - cw
                ug, vg, wg = us, vs, ws
            # damping d_i of (2), as in damping_terms
            au, av, aw, aq, ar = abs(u), abs(v), abs(w), abs(q), abs(r)
            d_u = X_u * u + X_uu * u * au
            d_v = Y_v * v + Y_vv * v * av + Y_uv * u * v + Y_ur * u * r + Y_rr * r * ar
            d_w = Z_w * w + Z_ww * w * aw + Z_uw * u * w + Z_uq * u * q + Z_qq * q * aq
            d_q = M_q * q + M_qq * q * aq + M_uw * u * w + M_uq * u * q + M_ww * w * aw
            d_r = N_r * r + N_rr * r * ar + N_uv * u * v + N_ur * u * r + N_vv * v * av
            # (2), Coriolis terms in the integrated velocities (us, vs, ws)
            du = (m22 * vs * r - m33 * ws * q + d_u + tu - eu) / m11
            dv = (neg_m11 * us * r + d_v - ev) / m22
            dw = (m11 * us * q + d_w - ew) / m33
            dq = (m33_11 * us * ws + d_q - mgh * st + tq - eq) / m55
            dr = (m11_22 * us * vs + d_r + tr - er) / m66
            # (1), plus the drift V_c in the relative form
            dxi = ctcp * ug - sp * vg + stcp * wg
            deta = ctsp * ug + cp * vg + stsp * wg
            dzeta = -st * ug + ct * wg
            return dxi, deta, dzeta, q, r / ct, du, dv, dw, dq, dr

        return g

    def step(self, t: float, x: Sequence[float], h: float, tau: Sequence[float],
             tau_e: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0), check: bool = True,
             current: Optional[Sequence[float]] = None) -> List[float]:
        """Advance the state from ``t`` to ``t + h`` with ``tau``, ``tau_e`` (and V_c) held.

        Uses RK4 with ``ceil(h / max_substep)`` equal sub-steps and checks the pitch limit
        |theta| < theta_limit at the start of the step and after every sub-step.

        Parameters
        ----------
        t : float
            Start time [s].
        x : sequence of float
            State at ``t`` (not modified).
        h : float
            Step [s], > 0.
        tau, tau_e : sequence of float
            Control and disturbance inputs, see :meth:`derivatives`.
        check : bool
            Check that the inputs are finite (False: the caller has checked them, as the FMU
            adapter does).
        current : sequence of float, optional
            The current V_c in {I} [m/s], held over the step (zero-order hold, (C9)); None:
            the parameters V_c_xi, V_c_eta, V_c_zeta.

        Returns
        -------
        list of float
            State at ``t + h``.

        Raises
        ------
        PlantDomainError
            If a sub-step ends with |theta| >= theta_limit (the message names theta in rad and
            deg, the sub-step's end time, the last accepted sub-step and the interpolated
            crossing time), if an RK4 stage meets |cos(theta)| < 1e-6 (the message names the
            last accepted sub-step), or if the state blows up or becomes non-finite (the
            message then says "non-finite" and not "pi/2": a divergence, not the singularity).
        InputError
            If ``h`` is not positive, an input is not finite, or the step needs more than
            ``max_substeps_per_step`` sub-steps (refused before integrating).
        """
        if not h > 0.0:
            raise InputError(f"{NAME}: step size h = {h!r} s must be positive")
        if check:
            check_finite(("tau_u", "tau_q", "tau_r"), tau, NAME)
            check_finite(("tau_eu", "tau_ev", "tau_ew", "tau_eq", "tau_er"), tau_e, NAME)
            if current is not None:
                check_finite(("V_c_xi_in", "V_c_eta_in", "V_c_zeta_in"), current, NAME)
        tau = tuple(tau)
        tau_e = tuple(tau_e)
        if current is not None:
            current = tuple(current)
        bound, max_substep = self.p.max_substeps_per_step, self.p.max_substep
        if not h / max_substep - 1e-9 <= bound:  # before integrating (also NaN, inf)
            raise InputError(
                f"{NAME}: the step h = {h!r} s needs ceil(h/max_substep) = "
                f"ceil({h!r} / {max_substep!r}) sub-steps, more than "
                f"max_substeps_per_step = {bound}; refused before integrating (shorten the "
                "communication step, raise max_substep or the bound)")
        cached_h, cached_max, n = self._substeps
        if h != cached_h or max_substep != cached_max:
            n = substeps_for(h, max_substep)
            self._substeps = (h, max_substep, n)
        limit = self.theta_limit
        if abs(x[THETA]) >= limit:
            raise PlantDomainError(
                f"{NAME}: pitch angle theta = {_angle(x[THETA])} at the start of the step at "
                f"t = {t:.10g} s is beyond theta_limit = {_angle(limit)}, near +-pi/2 where the "
                "Euler-angle kinematics (1) are singular")
        if self.T_act > 0.0:
            f, forces = self.rhs(tau, tau_e, current), None
            if self.limited:  # the limit in force bounds what the actuators deliver: a limit
                held = self.saturate((x[TU], x[TQ], x[TR]))   # lowered (a scenario event)
                if any(self.stuck):  # a stuck actuator keeps what it delivers
                    held = tuple(x[j] if s else h for j, s, h in zip((TU, TQ, TR), self.stuck,
                                                                       held))
                if held != (x[TU], x[TQ], x[TR]):             # clips the lag's state at once
                    x = list(x)
                    x[TU], x[TQ], x[TR] = held
        else:  # ideal actuators: (1)-(2) alone, the applied forces held over the step
            f = self.dynamics(tau_e, current)
            forces = self.saturate(tau) if self.limited else tau
            if any(self.stuck):  # a stuck actuator delivers what it delivered (issue #30)
                forces = tuple(x[j] if s else v for j, s, v in zip((TU, TQ, TR), self.stuck,
                                                                    forces))
        dt = h / n
        y = x  # the last accepted sub-step; rk4_substep returns a new list, x is not modified
        j = 0
        try:
            # the sub-steps of integrators.integrate (times t + j*dt), checked one by one
            for j in range(n):
                if forces is None:
                    y_b = rk4_substep(f, t + j * dt, y, dt)
                else:
                    y_b = rk4_substep_held(f, t + j * dt, y, dt, forces)
                if abs(y_b[THETA]) >= limit:  # the pitch limit: one comparison per sub-step
                    raise self._limit_error(t + j * dt, y, t + (j + 1) * dt, y_b)
                y = y_b
        except SingularPitchError as exc:  # a stage value, possibly far off: not reported
            raise self._stage_error(t + j * dt, y, exc.theta) from exc
        except ValueError as exc:  # math.sin/cos of an infinite stage angle: a blow-up
            raise PlantDomainError(
                f"{NAME}: the state blew up (overflow towards non-finite values) in the RK4 "
                f"sub-step after t = {t + j * dt:.10g} s: a stage had a non-finite angle; "
                f"theta at t = {t + j * dt:.10g} s was {_angle(y[THETA])}",
                "non_finite") from exc
        if forces is not None:  # ideal actuators: the applied forces are the actuator states
            y[TU], y[TQ], y[TR] = forces
        if not math.isfinite(sum(y)):  # one sum: a NaN or an infinity anywhere makes it so
            for value in y:
                if not math.isfinite(value):
                    raise PlantDomainError(
                        f"{NAME}: the state became non-finite during the step from t = {t!r} s "
                        f"(h = {h!r} s)", "non_finite")
        return y

    def _limit_error(self, t_a: float, y_a: Sequence[float], t_b: float,
                     y_b: Sequence[float]) -> PlantDomainError:
        """The error of a sub-step from (t_a, y_a) to (t_b, y_b) that passed theta_limit.

        A sub-step that ends non-finite or with |theta| > pi did not approach +-pi/2, the state
        blew up (e.g. an unstable parameter set): that is reported as such, without "pi/2".
        """
        theta_a, theta_b = y_a[THETA], y_b[THETA]
        if _blown_up(theta_b) or not all(math.isfinite(v) for v in y_b):
            return PlantDomainError(
                f"{NAME}: the state blew up (overflow towards non-finite values) in the RK4 "
                f"sub-step from t = {t_a:.10g} s to t = {t_b:.10g} s: theta went from "
                f"{_angle(theta_a)} to {theta_b:.6g} rad, largest |state| "
                f"{max(abs(v) for v in y_b):.3g}", "non_finite")
        limit = math.copysign(self.theta_limit, theta_b)
        # |theta_a| < theta_limit <= |theta_b|: the fraction is in (0, 1]
        t_c = t_a + (t_b - t_a) * (limit - theta_a) / (theta_b - theta_a)
        return PlantDomainError(
            f"{NAME}: pitch angle theta = {_angle(theta_b)} passed the limit theta_limit = "
            f"{_angle(self.theta_limit)} on the way to +-pi/2 at t = {t_b:.10g} s, where the "
            f"Euler-angle kinematics (1) are singular (the RK4 sub-step from t = {t_a:.10g} s, "
            f"theta = {_angle(theta_a)}; linear interpolation puts the crossing at "
            f"t = {t_c:.10g} s)")

    def _stage_error(self, t_a: float, y_a: Sequence[float], theta: float) -> PlantDomainError:
        """The error of an RK4 stage at ``theta`` with |cos(theta)| < 1e-6.

        The stage lies in the sub-step after the last accepted one (t_a, y_a); the stage value
        itself is named only if it blew up (|theta| > pi), as a blow-up, not as +-pi/2.
        """
        if _blown_up(theta):
            return PlantDomainError(
                f"{NAME}: the state blew up (overflow towards non-finite values) in the RK4 "
                f"sub-step after t = {t_a:.10g} s: a stage had theta = {theta:.6g} rad; theta "
                f"at t = {t_a:.10g} s was {_angle(y_a[THETA])}", "non_finite")
        return PlantDomainError(
            f"{NAME}: pitch angle theta reached +-pi/2 (|cos(theta)| < {COS_THETA_MIN:g} at an "
            f"RK4 stage, where the Euler-angle kinematics (1) are singular) in the sub-step "
            f"after t = {t_a:.10g} s; theta there was {_angle(y_a[THETA])}, theta_limit = "
            f"{_angle(self.theta_limit)}")


def rk4_substep(f: Callable[..., Tuple[float, ...]], t: float, x: Sequence[float],
                h: float) -> List[float]:
    """One classical RK4 step of the plant, on its scalar right-hand side.

    The operations of :func:`components.integrators.rk4_step` (Butcher (235a)) with the
    right-hand side ``f`` of :meth:`PlantModel.rhs`, in the same order, so the result is the
    same to the bit; the stage values are scalars (no lists) and the positions, which do not
    enter (1)-(2), get no stage values.

    Parameters
    ----------
    f : callable
        :meth:`PlantModel.rhs` for the inputs held over the step.
    t : float
        Time at the start of the step [s].
    x : sequence of float
        State at ``t`` (13 values, not modified).
    h : float
        Step size [s].

    Returns
    -------
    list of float
        State at ``t + h``.
    """
    x0, x1, x2, th, ps, us, vs, ws, q, r, tu, tq, tr = x
    hh = 0.5 * h
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12 = f(
        t, th, ps, us, vs, ws, q, r, tu, tq, tr)
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12 = f(
        t + hh, th + hh * a3, ps + hh * a4, us + hh * a5, vs + hh * a6, ws + hh * a7,
        q + hh * a8, r + hh * a9, tu + hh * a10, tq + hh * a11, tr + hh * a12)
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12 = f(
        t + hh, th + hh * b3, ps + hh * b4, us + hh * b5, vs + hh * b6, ws + hh * b7,
        q + hh * b8, r + hh * b9, tu + hh * b10, tq + hh * b11, tr + hh * b12)
    d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11, d12 = f(
        t + h, th + h * c3, ps + h * c4, us + h * c5, vs + h * c6, ws + h * c7,
        q + h * c8, r + h * c9, tu + h * c10, tq + h * c11, tr + h * c12)
    h6 = h / 6.0
    return [x0 + h6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0), x1 + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
            x2 + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2), th + h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3),
            ps + h6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4), us + h6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5),
            vs + h6 * (a6 + 2.0 * b6 + 2.0 * c6 + d6), ws + h6 * (a7 + 2.0 * b7 + 2.0 * c7 + d7),
            q + h6 * (a8 + 2.0 * b8 + 2.0 * c8 + d8), r + h6 * (a9 + 2.0 * b9 + 2.0 * c9 + d9),
            tu + h6 * (a10 + 2.0 * b10 + 2.0 * c10 + d10),
            tq + h6 * (a11 + 2.0 * b11 + 2.0 * c11 + d11),
            tr + h6 * (a12 + 2.0 * b12 + 2.0 * c12 + d12)]


def rk4_substep_held(g: Callable[..., Tuple[float, ...]], t: float, x: Sequence[float],
                     h: float, forces: Tuple[float, float, float]) -> List[float]:
    """:func:`rk4_substep` with ideal actuators: the applied forces held, no actuator states.

    The actuator states have zero derivatives; their RK4 update would leave them unchanged
    (x + h/6 (0 + 0 + 0 + 0) = x), so they are copied. The other states get the operations
    of :func:`rk4_substep`, in the same order (the same numbers as
    :func:`components.integrators.rk4_step` on :meth:`PlantModel.derivatives`).

    Parameters
    ----------
    g : callable
        :meth:`PlantModel.dynamics` for the disturbances held over the step.
    t, x, h
        As in :func:`rk4_substep`.
    forces : tuple of float
        The applied forces (ta_u [N], ta_q, ta_r [N.m]) of :meth:`PlantModel.dynamics`,
        held over the step.

    Returns
    -------
    list of float
        State at ``t + h`` (the actuator states copied from ``x``).
    """
    # C doubles where compiled (components/native.py); Python ignores a local's annotation
    x0: float; x1: float; x2: float; th: float; ps: float; us: float; vs: float  # noqa: E702
    ws: float; q: float; r: float; fu: float; fq: float; fr: float; hh: float  # noqa: E702
    a0: float; a1: float; a2: float; a3: float; a4: float; a5: float; a6: float  # noqa: E702
    a7: float; a8: float; a9: float; b0: float; b1: float; b2: float; b3: float  # noqa: E702
    b4: float; b5: float; b6: float; b7: float; b8: float; b9: float; c0: float  # noqa: E702
    c1: float; c2: float; c3: float; c4: float; c5: float; c6: float; c7: float  # noqa: E702
    c8: float; c9: float; d0: float; d1: float; d2: float; d3: float; d4: float  # noqa: E702
    d5: float; d6: float; d7: float; d8: float; d9: float; h6: float  # noqa: E702
    x0, x1, x2, th, ps, us, vs, ws, q, r, tu, tq, tr = x
    fu, fq, fr = forces  # held: ideal actuators
    hh = 0.5 * h
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9 = g(t, th, ps, us, vs, ws, q, r, fu, fq, fr)
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9 = g(
        t + hh, th + hh * a3, ps + hh * a4, us + hh * a5, vs + hh * a6, ws + hh * a7,
        q + hh * a8, r + hh * a9, fu, fq, fr)
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = g(
        t + hh, th + hh * b3, ps + hh * b4, us + hh * b5, vs + hh * b6, ws + hh * b7,
        q + hh * b8, r + hh * b9, fu, fq, fr)
    d0, d1, d2, d3, d4, d5, d6, d7, d8, d9 = g(
        t + h, th + h * c3, ps + h * c4, us + h * c5, vs + h * c6, ws + h * c7,
        q + h * c8, r + h * c9, fu, fq, fr)
    h6 = h / 6.0
    return [x0 + h6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0), x1 + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
            x2 + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2), th + h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3),
            ps + h6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4), us + h6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5),
            vs + h6 * (a6 + 2.0 * b6 + 2.0 * c6 + d6), ws + h6 * (a7 + 2.0 * b7 + 2.0 * c7 + d7),
            q + h6 * (a8 + 2.0 * b8 + 2.0 * c8 + d8), r + h6 * (a9 + 2.0 * b9 + 2.0 * c9 + d9),
            tu, tq, tr]


_PACK_TAU_E = struct.Struct("5d").pack  # the 5 disturbances as bytes: the key of dynamics()
_PACK_TAU_E_CURRENT = struct.Struct("8d").pack  # with the current V_c given (C9)


def _blown_up(theta: float) -> bool:
    """True if ``theta`` [rad] is non-finite or more than half a turn: a blow-up, not a pitch."""
    return not abs(theta) <= pi


def _angle(theta: float) -> str:
    """``'-1.5533 rad (-89.00 deg)'``: an angle for error messages."""
    return f"{theta:.4f} rad ({degrees(theta):.2f} deg)"
