"""Cooperating planar manipulators holding a rigid object, in task space.

The model of the cooperating-manipulators paper (eq. (1)-(6), (12)),
reconstructed from the OCR-garbled text and standard robotics; every choice
is written down in ``docs/cooperating_arms.md``.

m arms, each a serial chain of n revolute joints moving in a vertical plane,
hold one rigid object without slipping. The object pose x_c = (x, y, phi) is
the pose of its centre of mass (n_c = 3). Arm i (0-based):

* joint angles q_i (relative, q_i1 measured from the base direction
  ``base_angle_i``), absolute link angles th_ik = base_angle_i + sum_{s<=k} q_is;
* end-effector pose h_i(q_i) = (b_i + sum_k l_ik u(th_ik), th_i,n-1),
  u(a) = (cos a, sin a); J_i = dh_i/dq_i (eq. (1));
* grasp map pi_i(x_c) = (p_c + R(phi) o_i, phi + psi_i) with a fixed grasp
  offset o_i (object frame) and relative angle psi_i; A_i = dpi_i/dx_c (eq. (3));
  the constraint h_i(q_i) = pi_i(x_c) (eq. (4));
* inverse kinematics q_i(x_c) for n = 3 (the only n for which J_i is square):
  wrist point from the pose, two-link solution with the configured elbow
  branch (sign of q_i2), wrist angle from the orientation;
* E_i = J_i^-1 A_i, q_i' = E_i x_c', E_i' = J_i^-1 (A_i' - J_i' E_i).

Joint-space dynamics of one arm (eq. (1)), general n, written with the
*lumped* (base) parameters of a planar chain in a vertical plane. For link k
with mass m_k, centre of mass at (c_k, d_k) in the link frame (c along the
link, d to its left), inertia I_k about the centre of mass, and the mass
beyond it S_k = sum_{p>k} m_p:

    beta_k1 = I_k + m_k (c_k^2 + d_k^2) + l_k^2 S_k     (inertia about joint k)
    beta_k2 = m_k c_k + l_k S_k                          (first moment along the link)
    beta_k3 = m_k d_k                                    (first moment across it)

In absolute angles the inertia matrix is
M_jj = beta_j1, M_jk = M_kj = l_j (beta_k2 cos(th_j - th_k) + beta_k3 sin(th_j - th_k))
for j < k; with M'_jk its derivative in (th_j - th_k) (antisymmetric), the
Christoffel matrix is C_th[j, k] = -M'_jk th_k' (so M' - 2 C_th is skew), and
the gravity torque g_th[j] = -(g . u'(th_j)) beta_j2 + (g . u(th_j)) beta_j3,
u' = (-sin, cos). In relative coordinates th = T q (T lower-triangular ones):
D = T^T M T, C = T^T C_th T, g = T^T g_th. Every entry is linear in beta,
which gives the regressor Y_i(q, q', w, a) beta_i = D_i a + C_i(q, q') w + g_i.

Object (eq. (2)): D_o = diag(m_o, m_o, I_o), C_o = 0 (planar rigid body,
pose of its centre of mass), g_o = -m_o (g_x, g_y, 0).

Task-space model (eq. (5)-(6)):

    D' x_c'' + C' x_c' + g' = E^T tau,
    D' = sum E_i^T D_i E_i + D_o,  C' = sum (E_i^T C_i E_i + E_i^T D_i E_i') + C_o,
    g' = sum E_i^T g_i + g_o,      E = [E_1; ...; E_m] (nm x 3).

D'' - 2 C' = sum (E_i'^T D_i E_i - E_i^T D_i E_i' + E_i^T (D_i' - 2 C_i) E_i) is skew.
Parameter vector theta_z = [beta_1 (3n), ..., beta_m (3n), m_o, I_o]
(n_theta = 3 n m + 2) and the regressor of eq. (12):

    Y_z(x_c, x_c', v, v') theta_z = D' v' + C' v + g'
        = sum_i E_i^T Y_i(q_i, q_i', E_i v, E_i v' + E_i' v) beta_i + D_o v' + g_o.

Plant: the state is (x_c, x_c') -- the joint states follow from the
constraint, so the closed chain never drifts off it. One control period is
integrated with tau held (zero-order hold) by classical fourth-order
Runge-Kutta: the plant integrator is of order 4 in dt for a fixed tau.
"""
from __future__ import annotations

import math

import numpy as np

from ...core.jit import njit

NC = 3  # task-space dimension (x, y, phi)

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_BOUND = 2
STATUS_IK = 5            # the grasp pose is out of an arm's reach
STATUS_SINGULAR = 6      # det J_i ~ 0 (arm at a singular configuration)

STATUS_TEXT = {
    STATUS_OK: 'ok',
    STATUS_NONFINITE: 'plant state became non-finite',
    STATUS_BOUND: 'plant state exceeded the divergence bound',
    STATUS_IK: "inverse kinematics failed (object pose out of an arm's reach)",
    STATUS_SINGULAR: 'an arm reached a singular configuration (det J_i ~ 0)',
}

# columns of the packed per-arm geometry array ``geo`` (m, GEO_COLS)
GEO_BX, GEO_BY, GEO_BANGLE, GEO_ELBOW, GEO_OX, GEO_OY, GEO_PSI = range(7)
GEO_COLS = 7


def lumped_parameters(lengths, masses, com, com_lateral, inertias) -> np.ndarray:
    """Beta (3n,) of one arm from its physical link parameters (module docstring)."""
    lengths = np.asarray(lengths, float)
    masses = np.asarray(masses, float)
    com = np.asarray(com, float)
    lat = np.asarray(com_lateral, float)
    inertias = np.asarray(inertias, float)
    n = lengths.shape[0]
    beta = np.empty(3 * n)
    for k in range(n):
        s_k = masses[k + 1:].sum()
        beta[3 * k] = inertias[k] + masses[k] * (com[k] ** 2 + lat[k] ** 2) + lengths[k] ** 2 * s_k
        beta[3 * k + 1] = masses[k] * com[k] + lengths[k] * s_k
        beta[3 * k + 2] = masses[k] * lat[k]
    return beta


def parameter_names(m: int, n: int):
    """Names of the entries of theta_z."""
    out = []
    for i in range(m):
        for k in range(n):
            out += [f'arm{i + 1}_link{k + 1}_inertia', f'arm{i + 1}_link{k + 1}_moment_x',
                    f'arm{i + 1}_link{k + 1}_moment_y']
    return out + ['object_mass', 'object_inertia']


# --------------------------------------------------------------------------- small algebra

@njit
def inv3(A, out):
    """Out = A^-1 for a 3 x 3 matrix; returns det A (out untouched when det == 0)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if det == 0.0:
        return det
    r = 1.0 / det
    out[0, 0] = c00 * r
    out[1, 0] = c01 * r
    out[2, 0] = c02 * r
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) * r
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) * r
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) * r
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) * r
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) * r
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * r
    return det


@njit
def _wrap(a):
    """Angle in (-pi, pi]."""
    two_pi = 2.0 * math.pi
    b = (a + math.pi) - two_pi * math.floor((a + math.pi) / two_pi)
    if b <= 0.0:
        b += two_pi
    return b - math.pi


# --------------------------------------------------------------------------- kinematics

@njit
def grasp_pose(xc, geo_i, pose):
    """pi_i(x_c): end-effector pose of arm i from the object pose (eq. (4))."""
    c = math.cos(xc[2])
    s = math.sin(xc[2])
    ox = geo_i[GEO_OX]
    oy = geo_i[GEO_OY]
    pose[0] = xc[0] + c * ox - s * oy
    pose[1] = xc[1] + s * ox + c * oy
    pose[2] = xc[2] + geo_i[GEO_PSI]


@njit
def grasp_jacobian(xc, dxc, geo_i, A, Ad):
    """A_i = dpi_i/dx_c (eq. (3)) and its time derivative A_i' along x_c'."""
    c = math.cos(xc[2])
    s = math.sin(xc[2])
    ox = geo_i[GEO_OX]
    oy = geo_i[GEO_OY]
    for a in range(3):
        for b in range(3):
            A[a, b] = 1.0 if a == b else 0.0
            Ad[a, b] = 0.0
    A[0, 2] = -(s * ox + c * oy)
    A[1, 2] = c * ox - s * oy
    Ad[0, 2] = -dxc[2] * (c * ox - s * oy)
    Ad[1, 2] = -dxc[2] * (s * ox + c * oy)


@njit
def arm_forward(q, geo_i, ln, th, pose):
    """Absolute link angles th and end-effector pose h_i(q) (eq. (4))."""
    n = q.shape[0]
    a = geo_i[GEO_BANGLE]
    x = geo_i[GEO_BX]
    y = geo_i[GEO_BY]
    for k in range(n):
        a += q[k]
        th[k] = a
        x += ln[k] * math.cos(a)
        y += ln[k] * math.sin(a)
    pose[0] = x
    pose[1] = y
    pose[2] = a


@njit
def arm_jacobian(th, ln, J):
    """J_i = dh_i/dq_i (3 x n) at absolute angles th."""
    n = th.shape[0]
    sx = 0.0
    sy = 0.0
    for s in range(n - 1, -1, -1):
        sx -= ln[s] * math.sin(th[s])
        sy += ln[s] * math.cos(th[s])
        J[0, s] = sx
        J[1, s] = sy
        J[2, s] = 1.0


@njit
def arm_jacobian_dot(th, dth, ln, Jd):
    """J_i' (3 x n) for absolute angle rates dth."""
    n = th.shape[0]
    sx = 0.0
    sy = 0.0
    for s in range(n - 1, -1, -1):
        sx -= ln[s] * math.cos(th[s]) * dth[s]
        sy -= ln[s] * math.sin(th[s]) * dth[s]
        Jd[0, s] = sx
        Jd[1, s] = sy
        Jd[2, s] = 0.0


@njit
def arm_ik(pose, geo_i, ln, q):
    """q_i with h_i(q_i) = pose for n = 3 and the elbow branch geo_i[GEO_ELBOW].

    Returns STATUS_OK or STATUS_IK (wrist point out of reach). q_i1 and q_i3
    are wrapped to (-pi, pi].
    """
    ba = geo_i[GEO_BANGLE]
    wx = pose[0] - ln[2] * math.cos(pose[2]) - geo_i[GEO_BX]
    wy = pose[1] - ln[2] * math.sin(pose[2]) - geo_i[GEO_BY]
    c2 = (wx * wx + wy * wy - ln[0] * ln[0] - ln[1] * ln[1]) / (2.0 * ln[0] * ln[1])
    if not (abs(c2) <= 1.0):
        return STATUS_IK
    q1 = geo_i[GEO_ELBOW] * math.acos(c2)
    q0 = math.atan2(wy, wx) - math.atan2(ln[1] * math.sin(q1), ln[0] + ln[1] * math.cos(q1)) - ba
    q0 = _wrap(q0)
    q[0] = q0
    q[1] = q1
    q[2] = _wrap(pose[2] - ba - q0 - q1)
    return STATUS_OK


@njit
def arms_kinematics(xc, dxc, geo, lengths, sing_tol, q, dq, th, dth, E, Ed):
    """Joint states and E, E' of all arms at the object state (x_c, x_c').

    q, dq, th, dth: (m, n) joint angles/rates and absolute angles/rates;
    E, Ed: (n m, 3) stacked E_i = J_i^-1 A_i and E_i'. Returns a STATUS_* code
    (STATUS_IK, or STATUS_SINGULAR when |det J_i| < sing_tol l_i1 l_i2).
    """
    m = geo.shape[0]
    n = lengths.shape[1]
    pose = np.empty(3)
    A = np.empty((3, 3))
    Ad = np.empty((3, 3))
    J = np.empty((3, n))
    Jd = np.empty((3, n))
    Ji = np.empty((3, 3))
    Ei = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for i in range(m):
        ln = lengths[i]
        grasp_pose(xc, geo[i], pose)
        st = arm_ik(pose, geo[i], ln, q[i])
        if st != STATUS_OK:
            return st
        a = geo[i, GEO_BANGLE]
        for k in range(n):
            a += q[i, k]
            th[i, k] = a
        arm_jacobian(th[i], ln, J)
        det = inv3(J, Ji)
        if not (abs(det) >= sing_tol * ln[0] * ln[1]):
            return STATUS_SINGULAR
        grasp_jacobian(xc, dxc, geo[i], A, Ad)
        for r in range(3):
            for c in range(3):
                acc = 0.0
                for s in range(3):
                    acc += Ji[r, s] * A[s, c]
                Ei[r, c] = acc
                E[i * n + r, c] = acc
        acc_t = 0.0
        for r in range(n):
            acc = 0.0
            for c in range(3):
                acc += Ei[r, c] * dxc[c]
            dq[i, r] = acc
            acc_t += acc
            dth[i, r] = acc_t
        arm_jacobian_dot(th[i], dth[i], ln, Jd)
        # E_i' = J^-1 (A' - J' E_i)
        for r in range(3):
            for c in range(3):
                acc = Ad[r, c]
                for s in range(3):
                    acc -= Jd[r, s] * Ei[s, c]
                tmp[r, c] = acc
        for r in range(3):
            for c in range(3):
                acc = 0.0
                for s in range(3):
                    acc += Ji[r, s] * tmp[s, c]
                Ed[i * n + r, c] = acc
    return STATUS_OK


# --------------------------------------------------------------------------- arm dynamics

@njit
def arm_dynamics(th, dth, ln, beta, gravity, D, C, g):
    """D_i(q), Christoffel C_i(q, q'), g_i(q) in relative joint coordinates (eq. (1)).

    th, dth: absolute link angles and rates; beta: the arm's 3n lumped parameters.
    """
    n = th.shape[0]
    M = np.zeros((n, n))
    Ct = np.zeros((n, n))
    gt = np.empty(n)
    gx = gravity[0]
    gy = gravity[1]
    for j in range(n):
        M[j, j] = beta[3 * j]
        for k in range(j + 1, n):
            c = math.cos(th[j] - th[k])
            s = math.sin(th[j] - th[k])
            mjk = ln[j] * (beta[3 * k + 1] * c + beta[3 * k + 2] * s)
            mp = ln[j] * (-beta[3 * k + 1] * s + beta[3 * k + 2] * c)
            M[j, k] = mjk
            M[k, j] = mjk
            Ct[j, k] = -mp * dth[k]
            Ct[k, j] = mp * dth[j]
        cj = math.cos(th[j])
        sj = math.sin(th[j])
        gt[j] = -(-sj * gx + cj * gy) * beta[3 * j + 1] + (cj * gx + sj * gy) * beta[3 * j + 2]
    # D = T^T M T: D[a, b] = sum_{j>=a} sum_{k>=b} M[j, k] (suffix sums), C likewise
    for a in range(n):
        for b in range(n):
            D[a, b] = M[a, b]
            C[a, b] = Ct[a, b]
    for b in range(n):
        for a in range(n - 2, -1, -1):
            D[a, b] += D[a + 1, b]
            C[a, b] += C[a + 1, b]
    for a in range(n):
        for b in range(n - 2, -1, -1):
            D[a, b] += D[a, b + 1]
            C[a, b] += C[a, b + 1]
    acc = 0.0
    for a in range(n - 1, -1, -1):
        acc += gt[a]
        g[a] = acc


@njit
def arm_regressor(th, dth, w, acc_ref, ln, gravity, Y):
    """Y_i (n x 3n) with Y_i beta = D_i acc_ref + C_i(q, q') w + g_i (relative coordinates).

    th, dth: absolute link angles and rates; w, acc_ref: joint-space reference
    velocity and acceleration (relative coordinates).
    """
    n = th.shape[0]
    W = np.empty(n)
    A = np.empty(n)
    sw = 0.0
    sa = 0.0
    for k in range(n):
        sw += w[k]
        sa += acc_ref[k]
        W[k] = sw
        A[k] = sa
    Yt = np.zeros((n, 3 * n))
    gx = gravity[0]
    gy = gravity[1]
    for k in range(n):
        Yt[k, 3 * k] += A[k]
        ck = math.cos(th[k])
        sk = math.sin(th[k])
        Yt[k, 3 * k + 1] += -(-sk * gx + ck * gy)
        Yt[k, 3 * k + 2] += ck * gx + sk * gy
        for j in range(k):
            c = math.cos(th[j] - th[k])
            s = math.sin(th[j] - th[k])
            lj = ln[j]
            # row j: M_jk A_k - M'_jk th_k' W_k
            Yt[j, 3 * k + 1] += lj * (c * A[k] + s * dth[k] * W[k])
            Yt[j, 3 * k + 2] += lj * (s * A[k] - c * dth[k] * W[k])
            # row k: M_kj A_j - M'_kj th_j' W_j, M'_kj = -M'_jk
            Yt[k, 3 * k + 1] += lj * (c * A[j] - s * dth[j] * W[j])
            Yt[k, 3 * k + 2] += lj * (s * A[j] + c * dth[j] * W[j])
    # T^T: row a = sum of rows r >= a
    for c in range(3 * n):
        acc = 0.0
        for a in range(n - 1, -1, -1):
            acc += Yt[a, c]
            Y[a, c] = acc


# --------------------------------------------------------------------------- task space

@njit
def task_regressor(v, dv, th, dth, E, Ed, lengths, gravity, Yz):
    """Y_z (3 x n_theta) of eq. (12): Y_z theta_z = D' v' + C' v + g'.

    th, dth, E, Ed from :func:`arms_kinematics` at the current (x_c, x_c').
    """
    m = lengths.shape[0]
    n = lengths.shape[1]
    nb = 3 * n
    w = np.empty(n)
    a = np.empty(n)
    Yi = np.empty((n, nb))
    for i in range(m):
        for r in range(n):
            accw = 0.0
            acca = 0.0
            for c in range(3):
                accw += E[i * n + r, c] * v[c]
                acca += E[i * n + r, c] * dv[c] + Ed[i * n + r, c] * v[c]
            w[r] = accw
            a[r] = acca
        arm_regressor(th[i], dth[i], w, a, lengths[i], gravity, Yi)
        for c3 in range(3):
            for p in range(nb):
                acc = 0.0
                for r in range(n):
                    acc += E[i * n + r, c3] * Yi[r, p]
                Yz[c3, i * nb + p] = acc
    o = m * nb
    Yz[0, o] = dv[0] - gravity[0]
    Yz[1, o] = dv[1] - gravity[1]
    Yz[2, o] = 0.0
    Yz[0, o + 1] = 0.0
    Yz[1, o + 1] = 0.0
    Yz[2, o + 1] = dv[2]


@njit
def task_matrices(dxc, th, dth, E, Ed, lengths, gravity, theta, Dp, Cp, gp):
    """D', C', g' of eq. (6) at the current state (arrays from :func:`arms_kinematics`)."""
    m = lengths.shape[0]
    n = lengths.shape[1]
    nb = 3 * n
    D = np.empty((n, n))
    C = np.empty((n, n))
    g = np.empty(n)
    for a in range(3):
        gp[a] = 0.0
        for b in range(3):
            Dp[a, b] = 0.0
            Cp[a, b] = 0.0
    for i in range(m):
        arm_dynamics(th[i], dth[i], lengths[i], theta[i * nb:(i + 1) * nb], gravity, D, C, g)
        o = i * n
        for a in range(3):
            for b in range(3):
                accd = 0.0
                accc = 0.0
                for r in range(n):
                    for s in range(n):
                        accd += E[o + r, a] * D[r, s] * E[o + s, b]
                        accc += E[o + r, a] * (C[r, s] * E[o + s, b] + D[r, s] * Ed[o + s, b])
                Dp[a, b] += accd
                Cp[a, b] += accc
            accg = 0.0
            for r in range(n):
                accg += E[o + r, a] * g[r]
            gp[a] += accg
    mo = theta[m * nb]
    Io = theta[m * nb + 1]
    Dp[0, 0] += mo
    Dp[1, 1] += mo
    Dp[2, 2] += Io
    gp[0] -= mo * gravity[0]
    gp[1] -= mo * gravity[1]


@njit
def task_accel(xc, dxc, tau, geo, lengths, gravity, theta, sing_tol, q, dq, th, dth, E, Ed,
               xdd):
    """x_c'' from eq. (6) for applied joint torques tau (n m); returns a STATUS_* code."""
    st = arms_kinematics(xc, dxc, geo, lengths, sing_tol, q, dq, th, dth, E, Ed)
    if st != STATUS_OK:
        return st
    m = lengths.shape[0]
    n = lengths.shape[1]
    nb = 3 * n
    D = np.empty((n, n))
    C = np.empty((n, n))
    g = np.empty(n)
    Dp = np.zeros((3, 3))
    rhs = np.zeros(3)
    jb = np.empty(n)
    eqd = np.empty(n)
    for i in range(m):
        arm_dynamics(th[i], dth[i], lengths[i], theta[i * nb:(i + 1) * nb], gravity, D, C, g)
        # joint-space bias C_i q_i' + D_i E_i' x_c' + g_i - tau_i
        for r in range(n):
            acc = 0.0
            for c in range(3):
                acc += Ed[i * n + r, c] * dxc[c]
            eqd[r] = acc
        for r in range(n):
            acc = g[r] - tau[i * n + r]
            for s in range(n):
                acc += C[r, s] * dq[i, s] + D[r, s] * eqd[s]
            jb[r] = acc
        for a in range(3):
            acc = 0.0
            for r in range(n):
                acc -= E[i * n + r, a] * jb[r]
            rhs[a] += acc
            for b in range(3):
                accd = 0.0
                for r in range(n):
                    for s in range(n):
                        accd += E[i * n + r, a] * D[r, s] * E[i * n + s, b]
                Dp[a, b] += accd
    mo = theta[m * nb]
    Io = theta[m * nb + 1]
    Dp[0, 0] += mo
    Dp[1, 1] += mo
    Dp[2, 2] += Io
    rhs[0] += mo * gravity[0]
    rhs[1] += mo * gravity[1]
    Di = np.empty((3, 3))
    det = inv3(Dp, Di)
    if not (det > 0.0):
        return STATUS_SINGULAR
    for a in range(3):
        val = 0.0
        for b in range(3):
            val += Di[a, b] * rhs[b]
        xdd[a] = val
    return STATUS_OK


@njit
def arms_plant_step(dt_ns, x, tau, geo, lengths, gravity, theta, sing_tol, bound):
    """Advance x = (x_c, x_c') over one period with tau held (RK4). Returns a STATUS_* code.

    Classical fourth-order Runge-Kutta on eq. (6): the plant integrator is of
    order 4 in dt. Each stage solves the inverse kinematics afresh, so the
    joint states always satisfy the closed-chain constraint exactly.
    """
    m = lengths.shape[0]
    n = lengths.shape[1]
    dt = dt_ns / 1e9
    q = np.empty((m, n))
    dq = np.empty((m, n))
    th = np.empty((m, n))
    dth = np.empty((m, n))
    E = np.empty((m * n, 3))
    Ed = np.empty((m * n, 3))
    k1 = np.empty(3)
    k2 = np.empty(3)
    k3 = np.empty(3)
    k4 = np.empty(3)
    xs = np.empty(3)
    vs = np.empty(3)
    v1 = x[3:6].copy()
    st = task_accel(x[0:3], v1, tau, geo, lengths, gravity, theta, sing_tol, q, dq, th, dth,
                    E, Ed, k1)
    if st != STATUS_OK:
        return st
    for a in range(3):
        xs[a] = x[a] + 0.5 * dt * v1[a]
        vs[a] = v1[a] + 0.5 * dt * k1[a]
    v2 = vs.copy()
    st = task_accel(xs, v2, tau, geo, lengths, gravity, theta, sing_tol, q, dq, th, dth,
                    E, Ed, k2)
    if st != STATUS_OK:
        return st
    for a in range(3):
        xs[a] = x[a] + 0.5 * dt * v2[a]
        vs[a] = v1[a] + 0.5 * dt * k2[a]
    v3 = vs.copy()
    st = task_accel(xs, v3, tau, geo, lengths, gravity, theta, sing_tol, q, dq, th, dth,
                    E, Ed, k3)
    if st != STATUS_OK:
        return st
    for a in range(3):
        xs[a] = x[a] + dt * v3[a]
        vs[a] = v1[a] + dt * k3[a]
    v4 = vs.copy()
    st = task_accel(xs, v4, tau, geo, lengths, gravity, theta, sing_tol, q, dq, th, dth,
                    E, Ed, k4)
    if st != STATUS_OK:
        return st
    big = 0.0
    for a in range(3):
        x[a] = x[a] + dt / 6.0 * (v1[a] + 2.0 * v2[a] + 2.0 * v3[a] + v4[a])
        x[3 + a] = v1[a] + dt / 6.0 * (k1[a] + 2.0 * k2[a] + 2.0 * k3[a] + k4[a])
    for a in range(6):
        if not math.isfinite(x[a]):
            return STATUS_NONFINITE
        big = max(big, abs(x[a]))
    if big > bound:
        return STATUS_BOUND
    # the state reached must itself be admissible (reach, singularity)
    return arms_kinematics(x[0:3], x[3:6], geo, lengths, sing_tol, q, dq, th, dth, E, Ed)


@njit
def arms_joint_states(x, geo, lengths, sing_tol, q, dq):
    """Joint angles and rates of all arms at plant state x (for joint_states)."""
    m = lengths.shape[0]
    n = lengths.shape[1]
    th = np.empty((m, n))
    dth = np.empty((m, n))
    E = np.empty((m * n, 3))
    Ed = np.empty((m * n, 3))
    return arms_kinematics(x[0:3], x[3:6], geo, lengths, sing_tol, q, dq, th, dth, E, Ed)


class ArmsModel:
    """Geometry and (true) parameters of m cooperating n-joint planar arms and their object."""

    def __init__(self, lengths, masses, com, com_lateral, inertias, bases, base_angles,
                 elbows, grasp_offsets, grasp_angles, object_mass, object_inertia,
                 gravity=(0.0, -9.81), sing_tol=1e-3):
        self.lengths = np.ascontiguousarray(lengths, dtype=float)
        self.m, self.n = self.lengths.shape
        if self.n != 3:
            raise ValueError(f'arms.joints: expected 3 (J_i square for the pose (x, y, phi)), '
                             f'found {self.n}')
        shp = self.lengths.shape
        self.masses = np.asarray(masses, float).reshape(shp)
        self.com = np.asarray(com, float).reshape(shp)
        self.com_lateral = np.asarray(com_lateral, float).reshape(shp)
        self.inertias = np.asarray(inertias, float).reshape(shp)
        self.geo = np.zeros((self.m, GEO_COLS))
        self.geo[:, GEO_BX:GEO_BY + 1] = np.asarray(bases, float).reshape(self.m, 2)
        self.geo[:, GEO_BANGLE] = np.asarray(base_angles, float)
        self.geo[:, GEO_ELBOW] = np.sign(np.asarray(elbows, float))
        self.geo[:, GEO_OX:GEO_OY + 1] = np.asarray(grasp_offsets, float).reshape(self.m, 2)
        self.geo[:, GEO_PSI] = np.asarray(grasp_angles, float)
        self.object_mass = float(object_mass)
        self.object_inertia = float(object_inertia)
        self.gravity = np.asarray(gravity, float).copy()
        self.sing_tol = float(sing_tol)
        betas = [lumped_parameters(self.lengths[i], self.masses[i], self.com[i],
                                   self.com_lateral[i], self.inertias[i]) for i in range(self.m)]
        self.theta = np.concatenate(betas + [np.array([self.object_mass, self.object_inertia])])

    @property
    def N(self) -> int:
        """Number of actuators n m."""
        return self.m * self.n

    @property
    def n_theta(self) -> int:
        """Length of theta_z."""
        return self.theta.shape[0]

    @property
    def parameter_names(self):
        """Names of the entries of theta_z."""
        return parameter_names(self.m, self.n)

    def kinematics(self, xc, dxc=None):
        """(status, q (m,n), dq (m,n), th, dth, E (nm,3), E' (nm,3)) at (x_c, x_c')."""
        m, n = self.m, self.n
        xc = np.asarray(xc, float)
        dxc = np.zeros(3) if dxc is None else np.asarray(dxc, float)
        q, dq, th, dth = (np.zeros((m, n)) for _ in range(4))
        E = np.zeros((m * n, 3))
        Ed = np.zeros((m * n, 3))
        st = arms_kinematics(xc, dxc, self.geo, self.lengths, self.sing_tol, q, dq, th, dth, E,
                             Ed)
        return st, q, dq, th, dth, E, Ed

    def task_matrices(self, xc, dxc, theta=None):
        """(D', C', g') of eq. (6); ValueError where the kinematics fail."""
        st, q, dq, th, dth, E, Ed = self.kinematics(xc, dxc)
        if st != STATUS_OK:
            raise ValueError(STATUS_TEXT[st])
        Dp = np.zeros((3, 3))
        Cp = np.zeros((3, 3))
        gp = np.zeros(3)
        task_matrices(np.asarray(dxc, float), th, dth, E, Ed, self.lengths, self.gravity,
                      self.theta if theta is None else np.asarray(theta, float), Dp, Cp, gp)
        return Dp, Cp, gp

    def regressor(self, xc, dxc, v, dv):
        """Y_z(x_c, x_c', v, v') (3 x n_theta) of eq. (12)."""
        st, q, dq, th, dth, E, Ed = self.kinematics(xc, dxc)
        if st != STATUS_OK:
            raise ValueError(STATUS_TEXT[st])
        Yz = np.zeros((3, self.n_theta))
        task_regressor(np.asarray(v, float), np.asarray(dv, float), th, dth, E, Ed,
                       self.lengths, self.gravity, Yz)
        return Yz

    def accel(self, xc, dxc, tau):
        """x_c'' of eq. (6) for joint torques tau; ValueError where the kinematics fail."""
        m, n = self.m, self.n
        q, dq, th, dth = (np.zeros((m, n)) for _ in range(4))
        E = np.zeros((m * n, 3))
        Ed = np.zeros((m * n, 3))
        out = np.zeros(3)
        st = task_accel(np.asarray(xc, float), np.asarray(dxc, float), np.asarray(tau, float),
                        self.geo, self.lengths, self.gravity, self.theta, self.sing_tol, q, dq,
                        th, dth, E, Ed, out)
        if st != STATUS_OK:
            raise ValueError(STATUS_TEXT[st])
        return out


class ArmsPlant:
    """Plant state (x_c, x_c') of the closed chain; :meth:`step` is the per-step function."""

    def __init__(self, model: ArmsModel, x0, dt_ns: int, bound: float = 1e3):
        self.model = model
        self.x = np.asarray(x0, dtype=float).copy()
        self.dt_ns = int(dt_ns)
        self.bound = float(bound)
        self.k = 0
        self.status = STATUS_OK
        self.q = np.zeros((model.m, model.n))
        self.dq = np.zeros((model.m, model.n))

    def output(self):
        """(y = x_c, y' = x_c')."""
        return self.x[0:3].copy(), self.x[3:6].copy()

    def joint_states(self):
        """(q (n m,), dq (n m,)) in actuator order, for joint_states."""
        md = self.model
        arms_joint_states(self.x, md.geo, md.lengths, md.sing_tol, self.q, self.dq)
        return self.q.ravel().copy(), self.dq.ravel().copy()

    def step(self, tau) -> int:
        """Advance one control period with tau held; returns the STATUS_* code."""
        md = self.model
        self.status = arms_plant_step(self.dt_ns, self.x, np.asarray(tau, dtype=float), md.geo,
                                      md.lengths, md.gravity, md.theta, md.sing_tol, self.bound)
        self.k += 1
        return self.status
