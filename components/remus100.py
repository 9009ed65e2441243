"""6-DOF model of the REMUS 100 AUV with its tail rudder, stern planes and propeller.

T. I. Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2nd ed., Wiley
2021 (below "F"), Sec. 8.4.2 (the REMUS 100 as a spheroid-shaped AUV); B. Allen, W. S. Vorus,
T. Prestero, "Propulsion system performance enhancements on REMUS AUVs", OCEANS 2000 (the
drag coefficient, the propeller and its wake); T. Prestero, MS thesis, MIT/WHOI 2001. The
reference implementation is Fossen's Python Vehicle Simulator (PVS,
cybergalactic/PythonVehicleSimulator, ``vehicles/remus100.py`` and ``lib/gnc.py``); this
module is written from the equations, not from that code, and is checked against trajectories
PVS produced (``tests/test_remus100.py``, ``docs/remus100.md``). The labels (V1)-(V13) in the
comments are the equations as numbered in docs/remus100.md, each with its source in the book.

State: eta = (x, y, z, phi, theta, psi) in NED with zyx Euler angles, nu = (u, v, w, p, q, r)
in {b} over ground, and the actuator states delta_r, delta_s [rad] and n [rpm]. Inputs: the
commands delta_r_c, delta_s_c [rad], n_c [rpm] (and the current, if from inputs).

* (V1) kinematics eta_dot = J(eta) nu; (V2) the kinetics in the relative velocity
  nu_r = nu - nu_c of an irrotational current (F Sec. 10.3):
  M (nu_dot - nu_c_dot) + C_RB(nu_r) nu_r + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta)
  = tau + tau_liftdrag + tau_crossflow.
* M = M_RB + M_A: the rigid body of a homogeneous spheroid moved to the CO (V3) and Lamb's
  k-factors for its added mass (V4); C from M (F Theorem 3.2) with the Munk-moment terms
  removed (V5), as the reference does; linear damping from time constants and damping ratios
  (V6), hull lift and drag (V7), cross-flow drag (V8), restoring forces (V9).
* Actuators: fins as lifting surfaces (V10), the propeller from a linear fit of the
  Wageningen B-series K_T(J), K_Q(J) (V11), first-order servos with amplitude limits (V12).
* The current (V13): a speed and direction (``current_source = 0``, the reference's), an NED
  vector from the parameters (1) or from the inputs V_c_xi_in, V_c_eta_in, V_c_zeta_in (2),
  held over each step, the names of the WL-4 plant (:mod:`components.plant`); rotated into
  {b} by the yaw angle only (``current_rotation = 0``, the reference's) or by the whole R.

The integrator is :mod:`components.integrators`: RK4 (default), or the forward/backward Euler
of F (B.27)-(B.28) (``integrator = 1``), the reference's scheme. After every sub-step the
actuator states are held within their limits (the servo stops at its end stop) and the pitch
is checked against ``theta_limit``: the Euler-angle kinematics (V1) are singular at
theta = +-pi/2, where the run stops with :class:`Remus100DomainError`.

Standard library only: this module is to be bundled into an FMU.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Callable, List, Mapping, Optional, Sequence, Tuple

from .integrators import partitioned_euler_step, rk4_step, substeps_for
from .plant import V_C_MAX, PlantDomainError
from .variables import InputError, ParameterError, boolean, check_finite, integer, make_params, real

NAME = "remus100"
D2R = math.pi / 180.0

_P = "parameter"
PARAMETERS = (
    # -- hull and mass (F Sec. 8.4.2; a spheroid with semi-axes a = L/2, b = D/2)
    real("rho", _P, 1026.0, "kg/m3", "density of sea water", "F Sec. 8.4.2",
         low=0.0, low_open=True),
    real("g", _P, 9.81, "m/s2", "acceleration of gravity", "(V9)", low=0.0, low_open=True),
    real("L", _P, 1.6, "m", "hull length (spheroid major axis 2a)", "F Sec. 8.4.2",
         low=0.0, low_open=True),
    real("D", _P, 0.19, "m", "hull diameter (spheroid minor axis 2b)", "F Sec. 8.4.2",
         low=0.0, low_open=True),
    real("x_g", _P, 0.0, "m", "CG x-coordinate w.r.t. the CO (mid-body on the axis)", "(V3)"),
    real("y_g", _P, 0.0, "m", "CG y-coordinate w.r.t. the CO", "(V3)"),
    real("z_g", _P, 0.02, "m", "CG z-coordinate w.r.t. the CO (below: metacentric height "
         "z_g - z_b)", "(V3), (V9)"),
    real("x_b", _P, 0.0, "m", "CB x-coordinate w.r.t. the CO", "(V9)"),
    real("y_b", _P, 0.0, "m", "CB y-coordinate w.r.t. the CO", "(V9)"),
    real("z_b", _P, 0.0, "m", "CB z-coordinate w.r.t. the CO", "(V9)"),
    real("r44", _P, 0.3, "1", "added inertia in roll as a share of I_x: A44 = r44 I_x", "(V4)",
         low=0.0),
    # -- hydrodynamics
    real("Cd", _P, 0.42, "1", "axial drag coefficient on the frontal area pi b^2 (Allen et "
         "al. 2000)", "(V7)", low=0.0),
    real("S_ratio", _P, 0.7, "1", "hull planform area S as a share of L D (S = 0.7 L D)",
         "(V7)", low=0.0, low_open=True),
    real("e_oswald", _P, 0.7, "1", "Oswald efficiency number of the hull as a wing", "(V7)",
         low=0.0, low_open=True),
    real("T_surge", _P, 20.0, "s", "time constant of the linear surge damping", "(V6)",
         low=0.0, low_open=True),
    real("T_sway", _P, 20.0, "s", "time constant of the linear sway damping", "(V6)",
         low=0.0, low_open=True),
    real("T_heave", _P, 20.0, "s", "time constant of the linear heave damping (= T_sway for "
         "a body of revolution)", "(V6)", low=0.0, low_open=True),
    real("zeta_roll", _P, 0.3, "1", "relative damping ratio in roll", "(V6)", low=0.0),
    real("zeta_pitch", _P, 0.8, "1", "relative damping ratio in pitch", "(V6)", low=0.0),
    real("T_yaw", _P, 1.0, "s", "time constant of the linear yaw damping", "(V6)",
         low=0.0, low_open=True),
    real("damping_fade", _P, 3.0, "s/m", "the linear surge and sway damping fade as "
         "exp(-damping_fade U_r), where drag and lift dominate", "(V6)", low=0.0),
    integer("n_strips", 20, "cross-flow strips: the integral is summed at the n_strips + 1 "
            "points x_k = -L/2 + k L/n_strips, each with weight L/n_strips (the reference's "
            "rule; its error falls as 1/n_strips: 1000 strips are within 5e-4 of 4000 after "
            "10 s, and a step's work grows with n_strips)", "(V8)", low=1, high=1000),
    # -- fins (F Sec. 8.4.2; two fins per surface of S_fin = 0.00665 m2 each)
    real("A_r", _P, 0.0133, "m2", "tail rudder area (2 fins)", "(V10)", low=0.0),
    real("A_s", _P, 0.0133, "m2", "stern-plane area (2 fins)", "(V10)", low=0.0),
    real("CL_delta_r", _P, 0.5, "1", "rudder lift coefficient per rad", "(V10)", low=0.0),
    real("CL_delta_s", _P, 0.7, "1", "stern-plane lift coefficient per rad", "(V10)", low=0.0),
    real("x_r", _P, -0.8, "m", "rudder x-position w.r.t. the CO (-L/2)", "(V10)"),
    real("x_s", _P, -0.8, "m", "stern-plane x-position w.r.t. the CO (-L/2)", "(V10)"),
    real("delta_r_max", _P, 30.0 * D2R, "rad", "rudder angle limit (issue #29: 30 deg; the "
         "reference since 2024: 15 deg)", "(V12)", low=0.0, low_open=True),
    real("delta_s_max", _P, 30.0 * D2R, "rad", "stern-plane angle limit (issue #29: 30 deg; "
         "the reference since 2024: 15 deg)", "(V12)", low=0.0, low_open=True),
    real("T_delta", _P, 1.0, "s", "fin servo time constant (issue #29: 1 s; the reference "
         "since 2024: 0.1 s)", "(V12)", low=0.0, low_open=True),
    # -- propeller (Allen et al. 2000: 5.5 in, 3 blades, blade-area ratio 0.718)
    real("n_max", _P, 1525.0, "rpm", "propeller speed limit (2.5 m/s in still water)", "(V12)",
         low=0.0, low_open=True),
    real("T_n", _P, 1.0, "s", "propeller speed time constant", "(V12)", low=0.0, low_open=True),
    # -- actuator faults (issue #30): a stuck actuator holds its state, whatever the command
    boolean("stuck_delta_r", False, "actuator fault: the rudder stuck at the angle delta_r it "
            "has when it sticks, whatever the command, until released", "(V12), docs/events.md",
            tunable=True),
    boolean("stuck_delta_s", False, "actuator fault: the stern planes stuck at their angle "
            "delta_s", "(V12), docs/events.md", tunable=True),
    boolean("stuck_n", False, "actuator fault: the propeller stuck at its speed n", "(V12), "
            "docs/events.md", tunable=True),
    real("D_prop", _P, 0.14, "m", "propeller diameter", "(V11)", low=0.0, low_open=True),
    real("t_prop", _P, 0.1, "1", "thrust deduction number", "(V11)", low=0.0, high=1.0),
    real("w_prop", _P, 0.056, "1", "wake fraction: advance speed V_a = (1 - w_prop) U",
         "(V11)", low=0.0, high=1.0, high_open=True),
    real("Ja_max", _P, 0.6632, "1", "advance number at full speed, 0.944 x 2.5 / (0.14 x "
         "1525/60), end of the linear K_T, K_Q fit", "(V11)", low=0.0, low_open=True),
    real("KT_0", _P, 0.4566, "1", "thrust coefficient K_T(0) (Wageningen B3-71.8)", "(V11)"),
    real("KQ_0", _P, 0.0700, "1", "torque coefficient K_Q(0) (Wageningen B3-71.8)", "(V11)"),
    real("KT_max", _P, 0.1798, "1", "thrust coefficient K_T(Ja_max)", "(V11)"),
    real("KQ_max", _P, 0.0312, "1", "torque coefficient K_Q(Ja_max)", "(V11)"),
    real("K_prop_scale", _P, 0.1, "1", "share of the propeller torque that rolls the hull "
         "(the reference: 1/10 'to match experimental results')", "(V11)"),
    integer("advance_speed", 0, "the speed the advance speed V_a is made of: 0 the speed over "
            "ground |(u, v, w)| (as the reference); 1 the speed through the water U_r",
            "(V11)", choices={0: "over ground", 1: "through the water"}),
    # -- current
    integer("current_source", 0, "where the current comes from: 0 the speed V_c and "
            "direction beta_c (the reference's); 1 the NED vector V_c_xi, V_c_eta, V_c_zeta; "
            "2 the inputs V_c_xi_in, V_c_eta_in, V_c_zeta_in, held over each step", "(V13)",
            choices={0: "speed and direction", 1: "NED vector", 2: "inputs"}),
    integer("current_rotation", 0, "how the current is put into {b}: 0 by the yaw angle only "
            "(as the reference; exact for phi = theta = 0); 1 by the whole R(phi, theta, psi)",
            "(V13)", choices={0: "yaw only", 1: "full rotation"}),
    # the current within V_C_MAX = 3 m/s (the strongest ocean currents run at about 2.5 m/s)
    real("V_c", _P, 0.0, "m/s", "current speed (current_source = 0; <= 3 m/s)", "(V13)",
         low=0.0, high=V_C_MAX, tunable=True),
    real("beta_c", _P, 0.0, "rad", "current direction, the direction it flows to, from north "
         "(current_source = 0)", "(V13)", tunable=True),
    real("V_c_xi", _P, 0.0, "m/s", "current velocity, north (x) component in NED "
         "(current_source = 1; |V_c_xi| <= 3 m/s)", "(V13)", tunable=True, low=-V_C_MAX,
         high=V_C_MAX),
    real("V_c_eta", _P, 0.0, "m/s", "current velocity, east (y) component in NED "
         "(current_source = 1; |V_c_eta| <= 3 m/s)", "(V13)", tunable=True, low=-V_C_MAX,
         high=V_C_MAX),
    real("V_c_zeta", _P, 0.0, "m/s", "current velocity, down (z) component in NED "
         "(current_source = 1; |V_c_zeta| <= 3 m/s)", "(V13)", tunable=True, low=-V_C_MAX,
         high=V_C_MAX),
    # -- initial conditions (the reference: at rest at the origin)
    real("x_0", _P, 0.0, "m", "initial north position", "(V1)"),
    real("y_0", _P, 0.0, "m", "initial east position", "(V1)"),
    real("z_0", _P, 0.0, "m", "initial depth", "(V1)"),
    real("phi_0", _P, 0.0, "rad", "initial roll angle", "(V1)"),
    real("theta_0", _P, 0.0, "rad", "initial pitch angle", "(V1)",
         low=-math.pi / 2, high=math.pi / 2, low_open=True, high_open=True),
    real("psi_0", _P, 0.0, "rad", "initial yaw angle", "(V1)"),
    real("u_0", _P, 0.0, "m/s", "initial surge velocity over ground", "(V2)"),
    real("v_0", _P, 0.0, "m/s", "initial sway velocity over ground", "(V2)"),
    real("w_0", _P, 0.0, "m/s", "initial heave velocity over ground", "(V2)"),
    real("p_0", _P, 0.0, "rad/s", "initial roll rate", "(V2)"),
    real("q_0", _P, 0.0, "rad/s", "initial pitch rate", "(V2)"),
    real("r_0", _P, 0.0, "rad/s", "initial yaw rate", "(V2)"),
    real("delta_r_0", _P, 0.0, "rad", "initial rudder angle", "(V12)"),
    real("delta_s_0", _P, 0.0, "rad", "initial stern-plane angle", "(V12)"),
    real("n_0", _P, 0.0, "rpm", "initial propeller speed", "(V12)"),
    # -- numerics
    integer("integrator", 0, "0 RK4; 1 forward Euler for the velocities and actuators, then "
            "backward Euler for the positions and angles (F (B.27)-(B.28), the reference's)",
            "chosen", choices={0: "RK4", 1: "forward/backward Euler"}),
    real("max_substep", _P, 0.02, "s", "longest internal step; a communication step h is "
         "split into ceil(h/max_substep) sub-steps", "chosen", low=0.0, low_open=True),
    integer("max_substeps_per_step", 100000, "bound on the sub-steps of one communication "
            "step (bounded work per step)", "chosen", low=1),
    real("theta_limit", _P, 89.0 * D2R, "rad", "pitch limit of the model: a sub-step that ends "
         "with |theta| >= theta_limit stops the run, before the singularity of (V1) at +-pi/2",
         "(V1), chosen", low=0.0, high=math.pi / 2, low_open=True, high_open=True),
    boolean("wrap_psi", False, "wrap the yaw output to (-pi, pi] (default: continuous yaw)"),
)

_I = "input"
INPUTS = (
    real("delta_r_c", _I, 0.0, "rad", "commanded tail rudder angle", "(V12)"),
    real("delta_s_c", _I, 0.0, "rad", "commanded stern-plane angle", "(V12)"),
    real("n_c", _I, 0.0, "rpm", "commanded propeller speed", "(V12)"),
    real("V_c_xi_in", _I, 0.0, "m/s", "current velocity from an input, north component in NED "
         "(current_source = 2)", "(V13)"),
    real("V_c_eta_in", _I, 0.0, "m/s", "current velocity from an input, east component in NED "
         "(current_source = 2)", "(V13)"),
    real("V_c_zeta_in", _I, 0.0, "m/s", "current velocity from an input, down component in "
         "NED (current_source = 2)", "(V13)"),
)

_O = "output"
OUTPUTS = (
    real("x", _O, 0.0, "m", "north position in NED", "(V1)"),
    real("y", _O, 0.0, "m", "east position in NED", "(V1)"),
    real("z", _O, 0.0, "m", "depth (down) in NED", "(V1)"),
    real("phi", _O, 0.0, "rad", "roll angle", "(V1)"),
    real("theta", _O, 0.0, "rad", "pitch angle", "(V1)"),
    real("psi", _O, 0.0, "rad", "yaw angle", "(V1)"),
    real("u", _O, 0.0, "m/s", "surge velocity over ground, in {b}", "(V2)"),
    real("v", _O, 0.0, "m/s", "sway velocity over ground, in {b}", "(V2)"),
    real("w", _O, 0.0, "m/s", "heave velocity over ground, in {b}", "(V2)"),
    real("p", _O, 0.0, "rad/s", "roll rate", "(V2)"),
    real("q", _O, 0.0, "rad/s", "pitch rate", "(V2)"),
    real("r", _O, 0.0, "rad/s", "yaw rate", "(V2)"),
    real("delta_r", _O, 0.0, "rad", "actual tail rudder angle", "(V12)"),
    real("delta_s", _O, 0.0, "rad", "actual stern-plane angle", "(V12)"),
    real("n", _O, 0.0, "rpm", "actual propeller speed", "(V12)"),
    # the WL-4 plant's names (components.plant.OUTPUTS), same units: the TargetSensor and the
    # controllers wire to these unchanged
    real("xi", _O, 0.0, "m", "position xi = x (north), the WL-4 plant's name", "(V1)"),
    real("eta", _O, 0.0, "m", "position eta = y (east), the WL-4 plant's name", "(V1)"),
    real("zeta", _O, 0.0, "m", "position zeta = z (depth, down), the WL-4 plant's name",
         "(V1)"),
    real("u_r", _O, 0.0, "m/s", "surge velocity relative to the water", "(V2), (V13)"),
    real("v_r", _O, 0.0, "m/s", "sway velocity relative to the water", "(V2), (V13)"),
    real("w_r", _O, 0.0, "m/s", "heave velocity relative to the water", "(V2), (V13)"),
    real("U", _O, 0.0, "m/s", "speed over ground |(u, v, w)|", "(V11)"),
    real("U_r", _O, 0.0, "m/s", "speed through the water |(u_r, v_r, w_r)|", "(V7)"),
    real("X_prop", _O, 0.0, "N", "propeller thrust (before the thrust deduction)", "(V11)"),
)

INPUT_NAMES = tuple(v.name for v in INPUTS)
OUTPUT_NAMES = tuple(v.name for v in OUTPUTS)

# Indices into the state vector
X, Y, Z, PHI, THETA, PSI, U, V, W, P, Q, R, DR, DS, N = range(15)
STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r",
               "delta_r", "delta_s", "n")
#: the positions and angles: advanced second by the forward/backward Euler of (B.27)-(B.28)
KINEMATIC = (X, Y, Z, PHI, THETA, PSI)
COS_THETA_MIN = 1e-6  # below this |cos(theta)| the Euler-angle kinematics (V1) are singular

#: Hoerner's 2-D cross-flow drag coefficient of a cylinder section against B/(2T), digitized
#: (S. F. Hoerner, Fluid-Dynamic Drag, 1965, as digitized in Fossen's MSS and PVS ``Hoerner``),
#: interpolated linearly, held constant beyond the ends
HOERNER_B_2T = (0.0109, 0.1766, 0.3530, 0.4519, 0.4728, 0.4929, 0.4933, 0.5585, 0.6464,
                0.8336, 0.9880, 1.3081, 1.6392, 1.8600, 2.3129, 2.6000, 3.0088, 3.4508,
                3.7379, 4.0031)
HOERNER_CD = (1.9661, 1.9657, 1.8976, 1.7872, 1.5837, 1.2786, 1.2108, 1.0836, 0.9986, 0.8796,
              0.8284, 0.7599, 0.6914, 0.6571, 0.6307, 0.5962, 0.5868, 0.5859, 0.5599, 0.5593)


class Remus100DomainError(PlantDomainError):
    """The state left the domain of the model (theta at its limit, or non-finite).

    ``kind``: ``"singular"`` (the pitch reached ``theta_limit`` on the way to +-pi/2, where
    (V1) is singular) or ``"non_finite"`` (the state blew up).
    """


def fin_gains(p: Any) -> Tuple[float, float]:
    """The fin lift gains 1/2 rho A CL_delta of the rudder and the stern planes [kg/m] (V10).

    A fin's lift is ``-gain * U^2 * delta`` [N] for the flow speed U [m/s] over it and its
    angle delta [rad]; the plant's right-hand side and the control allocation
    (:mod:`components.allocation`) both take the gains from here.
    """
    half_rho = 0.5 * p.rho
    return half_rho * p.A_r * p.CL_delta_r, half_rho * p.A_s * p.CL_delta_s


def fin_forces(fin_r: float, fin_s: float, dr: float, ds: float, U_rh2: float, U_rv2: float
               ) -> Tuple[float, float, float, float]:
    """Drag and lift of the rudder and the stern planes (V10).

    Parameters
    ----------
    fin_r, fin_s : float
        The gains of :func:`fin_gains` [kg/m].
    dr, ds : float
        Rudder and stern-plane angles [rad] (within their limits).
    U_rh2, U_rv2 : float
        Squares of the flow speeds over the rudder, u_r^2 + v_r^2, and over the stern planes,
        u_r^2 + w_r^2 [m2/s2].

    Returns
    -------
    tuple of float
        ``(X_r, X_s, Y_r, Z_s)`` [N]: the fins' drag in surge and their lift in sway and heave;
        their moments about the CO are ``N = x_r Y_r`` and ``M = -x_s Z_s`` [N.m].
    """
    return (-fin_r * U_rh2 * dr * dr, -fin_s * U_rv2 * ds * ds,
            -fin_r * U_rh2 * dr, -fin_s * U_rv2 * ds)


def propeller(p: Any, n: float, speed: float) -> Tuple[float, float]:
    """Thrust X_prop [N] and torque K_prop [N.m] at ``n`` [rpm] and speed [m/s] (V11).

    ``p``: the parameters (:data:`PARAMETERS`); ``n`` is held within +-n_max; ``speed`` is
    the one the advance speed V_a = (1 - w_prop) speed is made of (``advance_speed``).
    Forward (n > 0): the linear fit K_T(J) = KT_0 + (KT_max - KT_0) J / Ja_max, J = V_a / (n
    D), so T = rho D^4 K_T n|n| (n in rev/s); reversing (n <= 0): the bollard values K_T(0),
    K_Q(0), independent of the speed. Shared by the plant and the control allocation
    (:mod:`components.allocation`).
    """
    n = min(p.n_max, max(-p.n_max, n))
    n_rps = n / 60.0
    Va = (1.0 - p.w_prop) * speed
    rho, Dp = p.rho, p.D_prop
    if n_rps > 0.0:
        # K_T(J) = KT_0 + (KT_max - KT_0) J / Ja_max, J = V_a / (n D): T = rho D^4 K_T n|n|
        X_prop = rho * Dp ** 4 * (p.KT_0 * abs(n_rps) * n_rps
                                  + (p.KT_max - p.KT_0) / p.Ja_max * (Va / Dp) * abs(n_rps))
        K_prop = rho * Dp ** 5 * (p.KQ_0 * abs(n_rps) * n_rps
                                  + (p.KQ_max - p.KQ_0) / p.Ja_max * (Va / Dp) * abs(n_rps))
    else:  # reversing (braking): the bollard values K_T(0), K_Q(0)
        X_prop = rho * Dp ** 4 * p.KT_0 * abs(n_rps) * n_rps
        K_prop = rho * Dp ** 5 * p.KQ_0 * abs(n_rps) * n_rps
    return X_prop, K_prop


def hoerner(b_over_2t: float) -> float:
    """Hoerner's 2-D cross-flow drag coefficient at B/(2T) [-] (linear interpolation)."""
    xs, ys = HOERNER_B_2T, HOERNER_CD
    if b_over_2t <= xs[0]:
        return ys[0]
    for i in range(1, len(xs)):
        if b_over_2t <= xs[i]:
            f = (b_over_2t - xs[i - 1]) / (xs[i] - xs[i - 1])
            return ys[i - 1] + f * (ys[i] - ys[i - 1])
    return ys[-1]


def check_params(p: Any) -> None:
    """Cross-parameter checks: a prolate hull (L > D), a CG below the CB, |theta_0| in range."""
    if not p.L > p.D:
        raise ParameterError(
            f"{NAME}: L = {p.L!r} m must exceed D = {p.D!r} m (a prolate spheroid, a > b, "
            "for Lamb's k-factors (V4))")
    if not p.z_g - p.z_b > 0.0:
        raise ParameterError(
            f"{NAME}: z_g - z_b = {p.z_g - p.z_b!r} m must be positive (the CG below the CB): "
            "the roll and pitch damping (V6) are made of the natural frequencies "
            "sqrt(W (z_g - z_b) / M_ii)")
    if not abs(p.theta_0) < p.theta_limit:
        raise ParameterError(
            f"{NAME}: |theta_0| = {abs(p.theta_0):.6g} rad must be below theta_limit = "
            f"{p.theta_limit:.6g} rad")
    if p.CL_delta_r * p.A_r > 0.0 and not p.x_r < 0.0:
        raise ParameterError(f"{NAME}: x_r = {p.x_r!r} m must be negative (a tail rudder)")
    if p.CL_delta_s * p.A_s > 0.0 and not p.x_s < 0.0:
        raise ParameterError(f"{NAME}: x_s = {p.x_s!r} m must be negative (stern planes)")
    # values each inside its range can still make no model (L = 1e308 overflows the hull's
    # volume, D_prop = 1e308 the thrust's D^4): refused here, at initialization, by reason
    try:
        model = Remus100Model(p)
        model.outputs(model.initial_state())
    except ParameterError:
        raise
    except (ArithmeticError, ValueError) as exc:
        raise ParameterError(
            f"{NAME}: the parameters make no finite model ({type(exc).__name__}: {exc}): a "
            "value far outside any vehicle (the hull's L, D, rho, S_ratio, the propeller's "
            "D_prop, the initial velocities)") from None


def make_remus_params(overrides: Optional[Mapping[str, Any]] = None) -> SimpleNamespace:
    """Validated REMUS 100 parameters (defaults: F Sec. 8.4.2); see :data:`PARAMETERS`."""
    return make_params(PARAMETERS, overrides, NAME, check_params)


def _skew(a: Sequence[float]) -> List[List[float]]:
    """S(a), a x b = S(a) b (F Sec. 2, the cross-product operator)."""
    return [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]


def _inverse(m: Sequence[Sequence[float]]) -> List[List[float]]:
    """Inverse of a square matrix by Gauss-Jordan elimination with partial pivoting."""
    n = len(m)
    a = [list(map(float, row)) + [1.0 if i == j else 0.0 for j in range(n)]
         for i, row in enumerate(m)]
    for c in range(n):
        piv = max(range(c, n), key=lambda i: abs(a[i][c]))
        if a[piv][c] == 0.0:
            raise ParameterError(f"{NAME}: the mass matrix M = M_RB + M_A is singular")
        a[c], a[piv] = a[piv], a[c]
        inv = 1.0 / a[c][c]
        a[c] = [v * inv for v in a[c]]
        for i in range(n):
            if i != c and a[i][c] != 0.0:
                f = a[i][c]
                a[i] = [vi - f * vc for vi, vc in zip(a[i], a[c])]
    return [row[n:] for row in a]


def mass_matrices(p: Any) -> Tuple[float, List[List[float]], Tuple[float, ...]]:
    """The mass m [kg], M_RB in the CO (V3) and the diagonal of M_A (V4).

    Returns
    -------
    tuple
        ``(m, M_RB, (A11, ..., A66))`` with M_RB a 6x6 list [kg, kg.m, kg.m2].
    """
    a, b = p.L / 2.0, p.D / 2.0
    m = 4.0 / 3.0 * math.pi * p.rho * a * b * b                  # (V3) displaced mass
    I_g = (2.0 / 5.0 * m * b * b,                                # (V3) spheroid about CG
           1.0 / 5.0 * m * (a * a + b * b), 1.0 / 5.0 * m * (a * a + b * b))
    r_g = (p.x_g, p.y_g, p.z_g)
    S = _skew(r_g)
    # (V3) M_RB = [[m I, -m S(r_g)], [m S(r_g), I_g - m S(r_g)^2]] (parallel axes to the CO)
    MRB = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        MRB[i][i] = m
        for j in range(3):
            MRB[i][3 + j] = -m * S[i][j]
            MRB[3 + i][j] = m * S[i][j]
            s2 = sum(S[i][k] * S[k][j] for k in range(3))
            MRB[3 + i][3 + j] = (I_g[i] if i == j else 0.0) - m * s2
    # (V4) Lamb's k-factors of a prolate spheroid, eccentricity e
    e = math.sqrt(1.0 - (b / a) ** 2)
    log_e = math.log((1.0 + e) / (1.0 - e))
    alpha_0 = 2.0 * (1.0 - e * e) / e ** 3 * (0.5 * log_e - e)
    beta_0 = 1.0 / (e * e) - (1.0 - e * e) / (2.0 * e ** 3) * log_e
    k1 = alpha_0 / (2.0 - alpha_0)
    k2 = beta_0 / (2.0 - beta_0)
    k_prime = e ** 4 * (beta_0 - alpha_0) / (
        (2.0 - e * e) * (2.0 * e * e - (2.0 - e * e) * (beta_0 - alpha_0)))
    A = (k1 * m, k2 * m, k2 * m, p.r44 * I_g[0], k_prime * I_g[1], k_prime * I_g[1])
    return m, MRB, A


class Remus100Model:
    """The REMUS 100 as a right-hand side and a stepper (pure, no FMI).

    Parameters
    ----------
    params : mapping or namespace, optional
        Overrides of :data:`PARAMETERS` (a mapping) or an already validated namespace.

    Notes
    -----
    The state vector is ``[x, y, z, phi, theta, psi, u, v, w, p, q, r, delta_r, delta_s, n]``
    (:data:`STATE_NAMES`; velocities over ground, angles in rad, n in rpm). The current in
    NED: from the parameters, or with ``current_source = 2`` the ``current`` argument of
    :meth:`initial_state`, :meth:`outputs`, :meth:`derivatives` and :meth:`step`.
    """

    #: FMU state schema (components.state.shape_problem, carry): what the model makes of its
    #: parameters, which a restored state holds exactly as this FMU builds them and which a
    #: tunable parameter's change (the current) rebuilds; ``_substeps`` is a cache of the last
    #: step size's split
    STATE_FIXED = frozenset({
        "m", "MRB", "A", "M", "Minv", "W", "B", "d_lin", "S", "CD_0", "AR", "CL_alpha",
        "Cd_2D", "current_inputs", "_current", "limits", "stuck"})

    def __init__(self, params: Any = None) -> None:
        if params is None or isinstance(params, Mapping):
            params = make_remus_params(params)
        p = self.p = params
        self.m, self.MRB, self.A = mass_matrices(p)
        M = [[self.MRB[i][j] + (self.A[i] if i == j else 0.0) for j in range(6)]
             for i in range(6)]                                   # M = M_RB + M_A, (V2)
        self.M = M
        self.Minv = _inverse(M)
        self.W = self.m * p.g                                     # (V9) weight = buoyancy
        self.B = self.W
        bg = p.z_g - p.z_b
        w_roll = math.sqrt(self.W * bg / M[3][3])                 # (V6) natural frequencies
        w_pitch = math.sqrt(self.W * bg / M[4][4])
        self.d_lin = (M[0][0] / p.T_surge, M[1][1] / p.T_sway, M[2][2] / p.T_heave,  # (V6)
                      M[3][3] * 2.0 * p.zeta_roll * w_roll,
                      M[4][4] * 2.0 * p.zeta_pitch * w_pitch, M[5][5] / p.T_yaw)
        self.S = p.S_ratio * p.L * p.D                            # (V7) planform area
        b = p.D / 2.0
        self.CD_0 = p.Cd * math.pi * b * b / self.S               # (V7) on S
        AR = p.D * p.D / self.S                                   # (V7) aspect ratio b^2/S
        self.AR = AR
        self.CL_alpha = math.pi * AR / (1.0 + math.sqrt(1.0 + (AR / 2.0) ** 2))
        self.Cd_2D = hoerner(p.D / (2.0 * p.D))                   # (V8) B = T = D
        self.current_inputs = int(p.current_source) == 2
        if int(p.current_source) == 0:
            self._current = (p.V_c * math.cos(p.beta_c), p.V_c * math.sin(p.beta_c), 0.0)
        else:
            self._current = (p.V_c_xi, p.V_c_eta, p.V_c_zeta)
        self.limits = (p.delta_r_max, p.delta_s_max, p.n_max)
        #: the actuators stuck at their state (issue #30): rudder, stern planes, propeller
        self.stuck = (bool(p.stuck_delta_r), bool(p.stuck_delta_s), bool(p.stuck_n))
        self._substeps = (0.0, 0.0, 1)

    # -- state <-> outputs ---------------------------------------------------------------
    def initial_state(self, current: Optional[Sequence[float]] = None) -> List[float]:
        """State at t0 from the initial-condition parameters (``current`` is not needed)."""
        p = self.p
        x = [p.x_0, p.y_0, p.z_0, p.phi_0, p.theta_0, p.psi_0, p.u_0, p.v_0, p.w_0, p.p_0,
             p.q_0, p.r_0, p.delta_r_0, p.delta_s_0, p.n_0]
        self._clip(x)
        return x

    def current_in_body(self, phi: float, theta: float, psi: float,
                        current: Optional[Sequence[float]] = None
                        ) -> Tuple[float, float, float]:
        """nu_c = (u_c, v_c, w_c): the current in {b} [m/s] (V13).

        ``current``: V_c in NED [m/s]; None: the parameters.
        """
        a, b, c = self._current if current is None else current
        cp, sp = math.cos(psi), math.sin(psi)
        if int(self.p.current_rotation) == 0:  # Rz(psi)^T V_c: the reference's rotation
            return (cp * a + sp * b, -sp * a + cp * b, c)
        cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        R = _rotation(cf, sf, ct, st, cp, sp)
        return (R[0][0] * a + R[1][0] * b + R[2][0] * c,       # R^T V_c
                R[0][1] * a + R[1][1] * b + R[2][1] * c,
                R[0][2] * a + R[1][2] * b + R[2][2] * c)

    def outputs(self, x: Sequence[float], current: Optional[Sequence[float]] = None
                ) -> Tuple[float, ...]:
        """Outputs in the order of :data:`OUTPUTS` for state ``x``."""
        uc, vc, wc = self.current_in_body(x[PHI], x[THETA], x[PSI], current)
        ur, vr, wr = x[U] - uc, x[V] - vc, x[W] - wc
        speed = math.sqrt(x[U] ** 2 + x[V] ** 2 + x[W] ** 2)
        speed_r = math.sqrt(ur * ur + vr * vr + wr * wr)
        thrust = self.propeller(x[N], speed_r if int(self.p.advance_speed) else speed)[0]
        psi = x[PSI]
        if self.p.wrap_psi:
            psi = math.atan2(math.sin(psi), math.cos(psi))
        return (x[X], x[Y], x[Z], x[PHI], x[THETA], psi, x[U], x[V], x[W], x[P], x[Q], x[R],
                x[DR], x[DS], x[N], x[X], x[Y], x[Z], ur, vr, wr, speed, speed_r, thrust)

    # -- forces --------------------------------------------------------------------------
    def propeller(self, n: float, speed: float) -> Tuple[float, float]:
        """Thrust X_prop [N] and torque K_prop [N.m] at ``n`` [rpm] and speed [m/s] (V11).

        :func:`propeller` with this model's parameters.
        """
        return propeller(self.p, n, speed)

    # -- dynamics ------------------------------------------------------------------------
    def rhs(self, command: Sequence[float], current: Optional[Sequence[float]] = None
            ) -> Callable[[float, List[float]], List[float]]:
        """The right-hand side ``f(t, x)`` of (V1)-(V13) for the inputs held over a step.

        Parameters
        ----------
        command : sequence of float
            (delta_r_c [rad], delta_s_c [rad], n_c [rpm]).
        current : sequence of float, optional
            V_c in NED [m/s], held over the step; None: the parameters.

        Returns
        -------
        callable
            ``f(t, x) -> dx/dt`` (15 values, the order of :data:`STATE_NAMES`).
        """
        p = self.p
        dr_c, ds_c, n_c = (float(v) for v in command)
        Vx, Vy, Vz = self._current if current is None else tuple(current)
        full_rotation = int(p.current_rotation) == 1
        over_ground = int(p.advance_speed) == 0
        MRB, A, Minv = self.MRB, self.A, self.Minv
        A11, A22, A33, A44, A55, A66 = A
        d1, d2, d3, d4, d5, d6 = self.d_lin
        fade = p.damping_fade
        rho, L, Dh = p.rho, p.L, p.D
        half_rho = 0.5 * rho
        S, CD_0, CL_alpha = self.S, self.CD_0, self.CL_alpha
        induced = 1.0 / (math.pi * p.e_oswald * self.AR)
        cf_coef = half_rho * Dh * self.Cd_2D              # (V8) 1/2 rho T C_d^2D, T = D
        n_strips = int(p.n_strips)
        dx_strip = L / n_strips
        x_strips = tuple(-L / 2.0 + k * dx_strip for k in range(n_strips + 1))
        Wt, Bt = self.W, self.B  # weight and buoyancy [N] (W is the index of w)
        xg, yg, zg, xb, yb, zb = p.x_g, p.y_g, p.z_g, p.x_b, p.y_b, p.z_b
        WB = Wt - Bt
        xWB, yWB, zWB = xg * Wt - xb * Bt, yg * Wt - yb * Bt, zg * Wt - zb * Bt
        fin_r, fin_s = fin_gains(p)
        x_r, x_s = p.x_r, p.x_s
        dr_max, ds_max, n_max = self.limits
        T_delta, T_n = p.T_delta, p.T_n
        stuck_r, stuck_s, stuck_n = self.stuck
        one_t = 1.0 - p.t_prop
        k_scale = p.K_prop_scale
        propeller = self.propeller
        cos, sin, sqrt, exp, atan2 = math.cos, math.sin, math.sqrt, math.exp, math.atan2

        def f(t: float, s: List[float]) -> List[float]:
            phi, theta, psi = s[PHI], s[THETA], s[PSI]
            u, v, w, pp, q, r = s[U], s[V], s[W], s[P], s[Q], s[R]
            cf, sf, ct, st, cp, sp = cos(phi), sin(phi), cos(theta), sin(theta), cos(psi), \
                sin(psi)
            if abs(ct) < COS_THETA_MIN:
                raise Remus100DomainError(
                    f"{NAME}: pitch angle theta = {theta!r} rad ({math.degrees(theta):.2f} deg) "
                    f"reached +-pi/2 at t = {t!r} s, where the Euler-angle kinematics (V1) are "
                    "singular")
            # (V12) the angles and speed the actuators have (within their limits)
            dr = min(dr_max, max(-dr_max, s[DR]))
            ds = min(ds_max, max(-ds_max, s[DS]))
            n = min(n_max, max(-n_max, s[N]))
            Rm = _rotation(cf, sf, ct, st, cp, sp)
            # (V13) the current in {b} and its rate of change in {b}
            if full_rotation:  # nu_c = R^T V_c, d/dt nu_c = nu_c x omega
                uc = Rm[0][0] * Vx + Rm[1][0] * Vy + Rm[2][0] * Vz
                vc = Rm[0][1] * Vx + Rm[1][1] * Vy + Rm[2][1] * Vz
                wc = Rm[0][2] * Vx + Rm[1][2] * Vy + Rm[2][2] * Vz
                duc, dvc, dwc = vc * r - wc * q, wc * pp - uc * r, uc * q - vc * pp
            else:  # nu_c = Rz(psi)^T V_c, d/dt nu_c = (v_c r, -u_c r, 0): yaw only
                uc, vc, wc = cp * Vx + sp * Vy, -sp * Vx + cp * Vy, Vz
                duc, dvc, dwc = vc * r, -uc * r, 0.0
            ur, vr, wr = u - uc, v - vc, w - wc                   # (V2) nu_r
            nr = (ur, vr, wr, pp, q, r)
            U_g = sqrt(u * u + v * v + w * w)
            U_r = sqrt(ur * ur + vr * vr + wr * wr)
            alpha = atan2(wr, ur)                                 # (V7) angle of attack
            # (V5) C_RB(nu_r) nu_r = [nu2 x (M_RB nu_r)_1 ; nu1 x (M_RB nu_r)_1 + nu2 x (..)_2]
            h = [sum(MRB[i][j] * nr[j] for j in range(6)) for i in range(6)]
            c_rb = (q * h[2] - r * h[1], r * h[0] - pp * h[2], pp * h[1] - q * h[0],
                    vr * h[2] - wr * h[1] + q * h[5] - r * h[4],
                    wr * h[0] - ur * h[2] + r * h[3] - pp * h[5],
                    ur * h[1] - vr * h[0] + pp * h[4] - q * h[3])
            # (V5) C_A(nu_r) nu_r of a diagonal M_A without the Munk terms (the entries
            # C_A[0][4], [0][5], [1][5], [2][4] and their transposes set to zero)
            c_a = (0.0, -A33 * wr * pp, A22 * vr * pp,
                   A33 * wr * vr - A22 * vr * wr + A66 * r * q - A55 * q * r,
                   A44 * pp * r - A66 * r * pp, A55 * q * pp - A44 * pp * q)
            # (V6) linear damping, surge and sway fading with the speed through the water
            fd = exp(-fade * U_r)
            dmp = (d1 * fd * ur, d2 * fd * vr, d3 * wr, d4 * pp, d5 * q, d6 * r)
            # (V7) hull lift and drag in the flow axes, rotated into {b} by alpha
            CL = CL_alpha * alpha
            CD = CD_0 + CL * CL * induced
            qS = half_rho * U_r * U_r * S
            F_drag, F_lift = qS * CD, qS * CL
            ca, sa = cos(alpha), sin(alpha)
            X_ld = -ca * F_drag + sa * F_lift
            Z_ld = -sa * F_drag - ca * F_lift
            # (V8) cross-flow drag in sway and yaw, strip sum
            Y_cf = 0.0
            N_cf = 0.0
            for xk in x_strips:
                vk = vr + xk * r
                dY = -cf_coef * abs(vk) * vk * dx_strip
                Y_cf += dY
                N_cf += xk * dY
            # (V9) restoring forces and moments
            g = (WB * st, -WB * ct * sf, -WB * ct * cf,
                 -yWB * ct * cf + zWB * ct * sf,
                 zWB * st + xWB * ct * cf,
                 -xWB * ct * sf - yWB * st)
            # (V10) fins: lift from the horizontal/vertical speed through the water
            U_rh2 = ur * ur + vr * vr
            U_rv2 = ur * ur + wr * wr
            X_r, X_s, Y_r, Z_s = fin_forces(fin_r, fin_s, dr, ds, U_rh2, U_rv2)
            # (V11) propeller
            X_prop, K_prop = propeller(n, U_g if over_ground else U_r)
            tau = (one_t * X_prop + X_r + X_s, Y_r, Z_s, k_scale * K_prop,
                   -x_s * Z_s, x_r * Y_r)                         # moments r x F of the fins
            ext = (tau[0] + X_ld, tau[1] + Y_cf, tau[2] + Z_ld, tau[3], tau[4], tau[5] + N_cf)
            rest = [ext[i] - (c_rb[i] + c_a[i]) - dmp[i] - g[i] for i in range(6)]
            # (V2) nu_dot = nu_c_dot + M^-1 (tau + ... - C nu_r - D nu_r - g)
            acc = [sum(Minv[i][j] * rest[j] for j in range(6)) for i in range(6)]
            # (V1) p_dot = R nu_1, Theta_dot = T(Theta) nu_2
            tt = st / ct
            return [Rm[0][0] * u + Rm[0][1] * v + Rm[0][2] * w,
                    Rm[1][0] * u + Rm[1][1] * v + Rm[1][2] * w,
                    Rm[2][0] * u + Rm[2][1] * v + Rm[2][2] * w,
                    pp + sf * tt * q + cf * tt * r,
                    cf * q - sf * r,
                    sf / ct * q + cf / ct * r,
                    duc + acc[0], dvc + acc[1], dwc + acc[2], acc[3], acc[4], acc[5],
                    0.0 if stuck_r else (dr_c - dr) / T_delta,      # (V12) servos, a
                    0.0 if stuck_s else (ds_c - ds) / T_delta,      # stuck one held
                    0.0 if stuck_n else (n_c - n) / T_n]

        return f

    def derivatives(self, t: float, x: Sequence[float], command: Sequence[float],
                    current: Optional[Sequence[float]] = None) -> List[float]:
        """dx/dt of (V1)-(V13) at ``x`` with ``command`` (and the current) [SI, rpm/s].

        Raises
        ------
        Remus100DomainError
            If |cos(theta)| < 1e-6, where (V1) is singular.
        """
        return self.rhs(command, current)(t, list(x))

    def _clip(self, x: List[float]) -> None:
        """Hold the actuator states within their limits, in place (V12)."""
        dr_max, ds_max, n_max = self.limits
        x[DR] = min(dr_max, max(-dr_max, x[DR]))
        x[DS] = min(ds_max, max(-ds_max, x[DS]))
        x[N] = min(n_max, max(-n_max, x[N]))

    def step(self, t: float, x: Sequence[float], h: float, command: Sequence[float],
             current: Optional[Sequence[float]] = None, check: bool = True) -> List[float]:
        """Advance the state from ``t`` to ``t + h`` with the inputs held.

        Parameters
        ----------
        t : float
            Start time [s].
        x : sequence of float
            State at ``t`` (not modified).
        h : float
            Step [s], > 0; split into ``ceil(h / max_substep)`` equal sub-steps.
        command : sequence of float
            (delta_r_c [rad], delta_s_c [rad], n_c [rpm]), held over the step.
        current : sequence of float, optional
            V_c in NED [m/s], held over the step; None: the parameters.
        check : bool
            Check that the inputs are finite.

        Returns
        -------
        list of float
            State at ``t + h``.

        Raises
        ------
        InputError
            If ``h`` is not positive, an input is not finite, or the step needs more than
            ``max_substeps_per_step`` sub-steps.
        Remus100DomainError
            If a sub-step ends with |theta| >= theta_limit (kind ``singular``) or a
            non-finite state (kind ``non_finite``).
        """
        if not h > 0.0:
            raise InputError(f"{NAME}: step size h = {h!r} s must be positive")
        if check:
            check_finite(INPUT_NAMES[:3], command, NAME)
            if current is not None:
                check_finite(INPUT_NAMES[3:], current, NAME)
        bound, max_substep = self.p.max_substeps_per_step, self.p.max_substep
        if not h / max_substep - 1e-9 <= bound:
            raise InputError(
                f"{NAME}: the step h = {h!r} s needs ceil(h/max_substep) = "
                f"ceil({h!r} / {max_substep!r}) sub-steps, more than max_substeps_per_step "
                f"= {bound}")
        cached_h, cached_max, n = self._substeps
        if h != cached_h or max_substep != cached_max:
            n = substeps_for(h, max_substep)
            self._substeps = (h, max_substep, n)
        f = self.rhs(command, current)
        dt = h / n
        limit = self.p.theta_limit
        euler = int(self.p.integrator) == 1
        y = list(x)
        for j in range(n):
            t_j = t + j * dt
            try:
                if euler:
                    y_b = partitioned_euler_step(f, t_j, y, dt, KINEMATIC)
                else:
                    y_b = rk4_step(f, t_j, y, dt)
            except (OverflowError, ValueError) as exc:
                raise Remus100DomainError(
                    f"{NAME}: the state blew up (overflow) in the sub-step after "
                    f"t = {t_j:.10g} s", "non_finite") from exc
            self._clip(y_b)
            if not math.isfinite(sum(y_b)):
                bad = [nm for nm, v in zip(STATE_NAMES, y_b) if not math.isfinite(v)]
                raise Remus100DomainError(
                    f"{NAME}: the state became non-finite ({', '.join(bad)}) in the sub-step "
                    f"after t = {t_j:.10g} s", "non_finite")
            if abs(y_b[THETA]) >= limit:
                raise Remus100DomainError(
                    f"{NAME}: pitch angle theta = {y_b[THETA]:.4f} rad "
                    f"({math.degrees(y_b[THETA]):.2f} deg) passed theta_limit = "
                    f"{math.degrees(limit):.2f} deg at t = {t_j + dt:.10g} s, on the way to "
                    "+-pi/2 where the Euler-angle kinematics (V1) are singular")
            y = y_b
        return y


def _rotation(cf: float, sf: float, ct: float, st: float, cp: float, sp: float
              ) -> Tuple[Tuple[float, float, float], ...]:
    """R(phi, theta, psi) = Rz(psi) Ry(theta) Rx(phi) from the cosines and sines (V1)."""
    return ((cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st),
            (sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf),
            (-st, ct * sf, ct * cf))
