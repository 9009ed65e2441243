"""The target estimator's filter math: frames, the motion models' prediction, the EKF update.

Pure functions of lists (standard library only, bundled into the TargetEstimator FMU), shared
by the EKF of :mod:`components.estimator` (models 0, 1) and the IMM of :mod:`components.imm`
(model 2), so that neither imports the other. Equation labels (E1)-(E12) and (M5) are those
of docs/equations.md; the state is r = p_d - p and v_d (and a_d, model 1) in {I}.

References: Y. Bar-Shalom, X. R. Li, T. Kirubarajan, *Estimation with Applications to
Tracking and Navigation*, Wiley 2001 (BLK): the Kalman filter Sec. 5.2, the white-noise
acceleration and jerk models Sec. 6.2, the EKF Sec. 10.3.
"""

from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple

from .sensor import error_from_tracking, tracking_variables

NAME = "estimator"
Vec3 = Tuple[float, float, float]
Matrix = List[List[float]]
_TWO_PI = 2.0 * math.pi
_RHO2_MIN = 1e-12  # floor of x_e^2 + y_e^2 [m2] in (E3): the bearings are singular on the z_B axis


def to_inertial(theta: float, psi: float, a: float, b: float, c: float) -> Vec3:
    """R(theta, psi) (a, b, c): a {B} vector expressed in {I}; the inverse of ``to_body``."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return (ct * cp * a - sp * b + st * cp * c,
            ct * sp * a + cp * b + st * sp * c,
            -st * a + ct * c)


def _body_matrix(theta: float, psi: float) -> Matrix:
    """R(theta, psi)^T as rows (the matrix of ``to_body``)."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return [[ct * cp, ct * sp, -st], [-sp, cp, 0.0], [st * cp, st * sp, ct]]


def wrap_angle(a: float) -> float:
    """``a`` wrapped to (-pi, pi] [rad]."""
    if -math.pi < a <= math.pi:
        return a
    return a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)


# -- small dense-matrix helpers (lists of rows) ----------------------------------------------
def _matmul(a: Matrix, b: Matrix) -> Matrix:
    """A B."""
    bt = list(zip(*b))
    return [[sum(x * y for x, y in zip(row, col)) for col in bt] for row in a]


def _symmetric(a: Matrix) -> Matrix:
    """(A + A^T) / 2, exactly symmetric."""
    n = len(a)
    out = [row[:] for row in a]
    for i in range(n):
        for j in range(i + 1, n):
            m = 0.5 * (a[i][j] + a[j][i])
            out[i][j] = out[j][i] = m
    return out


def _inv3(a: Matrix) -> Matrix:
    """Inverse of a 3x3 matrix by cofactors.

    Raises
    ------
    ZeroDivisionError
        If the matrix is singular (its determinant is 0).
    """
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    d = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return [[c00 * d, (a02 * a21 - a01 * a22) * d, (a01 * a12 - a02 * a11) * d],
            [c01 * d, (a00 * a22 - a02 * a20) * d, (a02 * a10 - a00 * a12) * d],
            [c02 * d, (a01 * a20 - a00 * a21) * d, (a00 * a11 - a01 * a10) * d]]


# -- the filter's equations -------------------------------------------------------------------
def transition(h: float, order: int = 2) -> Matrix:
    """F of (E2) (order 2, CV) or of (E11) (order 3, CA).

    [[I, h I], [0, I]], or [[I, h I, h^2/2 I], [0, I, h I], [0, 0, I]].
    """
    n = 3 * order
    f = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    for i in range(n - 3):
        f[i][i + 3] = h
    if order == 3:
        for i in range(3):
            f[i][i + 6] = 0.5 * h * h
    return f


def process_noise(q: float, h: float, order: int = 2) -> Matrix:
    """Q of (E2) (order 2, CWNA, BLK 6.2.2) or of (E11) (order 3, BLK 6.2.3).

    q_a [[h^3/3 I, h^2/2 I], [h^2/2 I, h I]], or q_j [[h^5/20 I, h^4/8 I, h^3/6 I],
    [h^4/8 I, h^3/3 I, h^2/2 I], [h^3/6 I, h^2/2 I, h I]] (Wiener-process acceleration).
    """
    if order == 3:
        blocks = ((h ** 5 / 20.0, h ** 4 / 8.0, h ** 3 / 6.0),
                  (h ** 4 / 8.0, h ** 3 / 3.0, h * h / 2.0),
                  (h ** 3 / 6.0, h * h / 2.0, h))
    else:
        blocks = ((h * h * h / 3.0, h * h / 2.0), (h * h / 2.0, h))
    n = 3 * order
    out = [[0.0] * n for _ in range(n)]
    for a in range(order):
        for b in range(order):
            for i in range(3):
                out[3 * a + i][3 * b + i] = q * blocks[a][b]
    return out


def predict(x: Sequence[float], P: Matrix, v_I: Sequence[float], h: float, q_a: float
            ) -> Tuple[List[float], Matrix]:
    """(E2): the mean and covariance ``h`` later, the vehicle velocity ``v_I`` held.

    F P F^T is written out by blocks (F is sparse) and computed on the upper triangle only, so
    the result is exactly symmetric. New lists are returned; the arguments are not changed.
    A 9-state ``x`` is the CA model (E11), ``q_a`` then the jerk's density q_j.
    """
    if len(x) == 9:
        return _predict_ca(x, P, v_I, h, q_a)
    q3, q2, q1 = q_a * h * h * h / 3.0, q_a * h * h / 2.0, q_a * h
    xn = [x[0] + h * (x[3] - v_I[0]), x[1] + h * (x[4] - v_I[1]), x[2] + h * (x[5] - v_I[2]),
          x[3], x[4], x[5]]
    # M = F P: rows 0-2 are P_i + h P_(i+3), rows 3-5 unchanged
    m = [[a + h * b for a, b in zip(P[i], P[i + 3])] for i in range(3)] + [P[3], P[4], P[5]]
    pn = [[0.0] * 6 for _ in range(6)]
    for i in range(6):
        mi = m[i]
        for j in range(i, 6):
            v = mi[j] + h * mi[j + 3] if j < 3 else mi[j]   # (M F^T)_ij
            if j - i == 3:
                v += q2
            elif i == j:
                v += q3 if i < 3 else q1
            pn[i][j] = pn[j][i] = v
    return xn, pn


def _predict_ca(x: Sequence[float], P: Matrix, v_I: Sequence[float], h: float, q_j: float
                ) -> Tuple[List[float], Matrix]:
    """(E11): :func:`predict` of the nearly-constant-acceleration model (9 states)."""
    h2 = 0.5 * h * h
    xn = [x[i] + h * (x[i + 3] - v_I[i]) + h2 * x[i + 6] for i in range(3)]
    xn += [x[i + 3] + h * x[i + 6] for i in range(3)] + [x[6], x[7], x[8]]
    q = process_noise(q_j, h, 3)
    # M = F P by block rows, then (M F^T) on the upper triangle
    m = ([[a + h * b + h2 * c for a, b, c in zip(P[i], P[i + 3], P[i + 6])] for i in range(3)]
         + [[b + h * c for b, c in zip(P[i + 3], P[i + 6])] for i in range(3)]
         + [P[6], P[7], P[8]])
    pn = [[0.0] * 9 for _ in range(9)]
    for i in range(9):
        mi, qi = m[i], q[i]
        for j in range(i, 9):
            if j < 3:
                v = mi[j] + h * mi[j + 3] + h2 * mi[j + 6]
            elif j < 6:
                v = mi[j] + h * mi[j + 3]
            else:
                v = mi[j]
            pn[i][j] = pn[j][i] = v + qi[j]
    return xn, pn


def measurement_jacobian(r: Sequence[float], theta: float, psi: float
                         ) -> Tuple[Vec3, Matrix]:
    """g(R^T r) of (3)-(4) and the position block G R^T of H (E3).

    Parameters
    ----------
    r : sequence of float
        Relative position p_d - p in {I} [m] (the first three states).
    theta, psi : float
        Vehicle pitch and yaw [rad].

    Returns
    -------
    z_hat : tuple of float
        (delta [m], alpha [rad], beta [rad]) predicted.
    H_r : list of list of float
        3x3 Jacobian d z / d r (H = [H_r, 0]); x_e^2 + y_e^2 is floored at 1e-12 m2.
    """
    mb = _body_matrix(theta, psi)
    x_e = mb[0][0] * r[0] + mb[0][1] * r[1] + mb[0][2] * r[2]           # (3)
    y_e = mb[1][0] * r[0] + mb[1][1] * r[1]
    z_e = mb[2][0] * r[0] + mb[2][1] * r[1] + mb[2][2] * r[2]
    z_hat = tracking_variables(x_e, y_e, z_e)                            # (4)
    rho2 = max(x_e * x_e + y_e * y_e, _RHO2_MIN)
    rho = math.sqrt(rho2)
    d2 = rho2 + z_e * z_e
    d = math.sqrt(d2)
    g = ((x_e / d, y_e / d, z_e / d),                                     # (E3)
         (-y_e / rho2, x_e / rho2, 0.0),
         (z_e * x_e / (rho * d2), z_e * y_e / (rho * d2), -rho / d2))
    h_r = [[gk[0] * mb[0][j] + gk[1] * mb[1][j] + gk[2] * mb[2][j] for j in range(3)]
           for gk in g]
    return z_hat, h_r


def measured_sd(x: Sequence[float], P: Matrix, theta: float, psi: float) -> Vec3:
    """(M5): the std of (delta, alpha, beta) of the estimate, sqrt(diag(H P H^T)).

    H = [H_r, 0] of (E3) (:func:`measurement_jacobian`, here written out for the three
    quadratic forms only).

    Returns
    -------
    tuple of float
        (sd_delta [m], sd_alpha [rad], sd_beta [rad]).
    """
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    m0, m1, m2 = (ct * cp, ct * sp, -st), (-sp, cp, 0.0), (st * cp, st * sp, ct)   # R^T
    x_e = m0[0] * x[0] + m0[1] * x[1] + m0[2] * x[2]                     # (3)
    y_e = m1[0] * x[0] + m1[1] * x[1]
    z_e = m2[0] * x[0] + m2[1] * x[1] + m2[2] * x[2]
    rho2 = max(x_e * x_e + y_e * y_e, _RHO2_MIN)
    rho = math.sqrt(rho2)
    d2 = rho2 + z_e * z_e
    d = math.sqrt(d2)
    (p00, p01, p02), (p11, p12), p22 = P[0][:3], P[1][1:3], P[2][2]
    out = []
    for g0, g1, g2 in ((x_e / d, y_e / d, z_e / d),                      # G of (E3)
                       (-y_e / rho2, x_e / rho2, 0.0),
                       (z_e * x_e / (rho * d2), z_e * y_e / (rho * d2), -rho / d2)):
        a = g0 * m0[0] + g1 * m1[0] + g2 * m2[0]                          # (G R^T) row
        b = g0 * m0[1] + g1 * m1[1] + g2 * m2[1]
        c = g0 * m0[2] + g2 * m2[2]
        var = (a * a * p00 + b * b * p11 + c * c * p22
               + 2.0 * (a * b * p01 + a * c * p02 + b * c * p12))
        out.append(math.sqrt(var) if var > 0.0 else 0.0)
    return out[0], out[1], out[2]


def initial_estimate(z: Sequence[float], theta: float, psi: float, r_diag: Sequence[float],
                     v_d: Sequence[float], sigma_v0: float, a_d: Optional[Sequence[float]] = None,
                     sigma_a0: float = 0.0) -> Tuple[List[float], Matrix]:
    """(E7): single-point initialisation from one measurement ``z`` = (delta, alpha, beta).

    r = R e_B(z) by (5), P_rr = J R_z J^T with J = R d e_B / d z; the velocity mean ``v_d``
    with covariance sigma_v0^2 I, uncorrelated with r; with ``a_d`` (the CA model, (E11)) the
    acceleration mean ``a_d`` with covariance sigma_a0^2 I.
    """
    delta, alpha, beta = z
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    e = error_from_tracking(delta, alpha, beta)                          # (5)
    r = to_inertial(theta, psi, *e)
    # columns of d e_B / d (delta, alpha, beta), each mapped to {I}
    cols = (to_inertial(theta, psi, cb * ca, cb * sa, -sb),
            to_inertial(theta, psi, -delta * cb * sa, delta * cb * ca, 0.0),
            to_inertial(theta, psi, -delta * sb * ca, -delta * sb * sa, -delta * cb))
    n = 6 if a_d is None else 9
    P = [[0.0] * n for _ in range(n)]
    for i in range(3):
        for j in range(i, 3):
            v = sum(r_diag[k] * cols[k][i] * cols[k][j] for k in range(3))
            P[i][j] = P[j][i] = v
    s2 = sigma_v0 * sigma_v0
    for i in range(3, 6):
        P[i][i] = s2
    x = [r[0], r[1], r[2], float(v_d[0]), float(v_d[1]), float(v_d[2])]
    if a_d is not None:
        for i in range(6, 9):
            P[i][i] = sigma_a0 * sigma_a0
        x += [float(a_d[0]), float(a_d[1]), float(a_d[2])]
    return x, P


def innovation(x: Sequence[float], P: Matrix, z: Sequence[float], theta: float, psi: float,
               r_diag: Sequence[float]) -> Tuple[Vec3, float, Matrix, Matrix, Matrix]:
    """(E3)-(E4): innovation, NIS and the pieces of the update.

    Returns
    -------
    nu : tuple of float
        z - g(R^T r), the bearing alpha wrapped to (-pi, pi].
    nis : float
        nu^T S^-1 nu.
    H_r : list of list of float
        Position block of H (3x3).
    PHt : list of list of float
        P H^T (6x3).
    S_inv : list of list of float
        S^-1 (3x3), S = H P H^T + R_z.
    """
    z_hat, h_r = measurement_jacobian(x, theta, psi)
    nu = (z[0] - z_hat[0], wrap_angle(z[1] - z_hat[1]), z[2] - z_hat[2])
    # P H^T = P[:, 0:3] H_r^T (H's velocity block is zero)
    pht = [[row[0] * hk[0] + row[1] * hk[1] + row[2] * hk[2] for hk in h_r] for row in P]
    s = [[sum(h_r[k][n] * pht[n][m] for n in range(3)) for m in range(3)] for k in range(3)]
    for k in range(3):
        s[k][k] += r_diag[k]
    s_inv = _inv3(_symmetric(s))
    nis = sum(nu[k] * s_inv[k][m] * nu[m] for k in range(3) for m in range(3))
    return nu, nis, h_r, pht, s_inv


def correct(x: Sequence[float], P: Matrix, nu: Sequence[float], h_r: Matrix, pht: Matrix,
            s_inv: Matrix, r_diag: Sequence[float]) -> Tuple[List[float], Matrix]:
    """(E5): K = P H^T S^-1, x + K nu and the Joseph form of the covariance.

    With H = [H_r, 0] and A = I - K H: A P = P - K (H_r P[0:3, :]), and
    A P A^T + K R_z K^T = A P + W K^T with W = K R_z - (A P)[:, 0:3] H_r^T (6x3). Computed on
    the upper triangle and mirrored, so P stays exactly symmetric.
    """
    n = len(x)
    k = _matmul(pht, s_inv)                                              # n x 3
    xn = [x[i] + k[i][0] * nu[0] + k[i][1] * nu[1] + k[i][2] * nu[2] for i in range(n)]
    p0, p1, p2 = P[0], P[1], P[2]
    hp = [[hk[0] * a + hk[1] * b + hk[2] * c for a, b, c in zip(p0, p1, p2)]
          for hk in h_r]                                                 # H_r P[0:3, :], 3x6
    h0, h1, h2 = hp
    ap = [[pij - ki[0] * a - ki[1] * b - ki[2] * c
           for pij, a, b, c in zip(P[i], h0, h1, h2)]
          for i, ki in enumerate(k)]                                     # A P, 6x6
    r0, r1, r2 = r_diag
    hr0, hr1, hr2 = h_r
    w = [[ki[m] * rm - (api[0] * hm[0] + api[1] * hm[1] + api[2] * hm[2])
          for m, rm, hm in ((0, r0, hr0), (1, r1, hr1), (2, r2, hr2))]
         for ki, api in zip(k, ap)]                                      # 6x3
    pn = [[0.0] * n for _ in range(n)]
    for i in range(n):
        api, wi = ap[i], w[i]
        for j in range(i, n):
            kj = k[j]
            pn[i][j] = pn[j][i] = api[j] + wi[0] * kj[0] + wi[1] * kj[1] + wi[2] * kj[2]
    return xn, pn


def _restart(x: Sequence[float], z: Sequence[float], theta: float, psi: float,
             r_diag: Sequence[float], sigma_v0: float, sigma_a0: float = 0.0
             ) -> Tuple[List[float], Matrix]:
    """(E6): the position from ``z`` by (E7), the velocity mean of ``x`` kept, P_vv re-inflated.

    In the CA model (E11) the acceleration restarts at 0 with covariance sigma_a0^2 I (a
    manoeuvre ended the old one).
    """
    a_d = None if len(x) == 6 else (0.0, 0.0, 0.0)
    return initial_estimate(z, theta, psi, r_diag, x[3:6], sigma_v0, a_d, sigma_a0)
