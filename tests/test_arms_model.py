"""Tests that keep the cooperating-manipulators model honest (systems/cooperating_arms).

The task-space model (lumped parameters, Christoffel C, E = J^-1 A) is checked
against an independent formulation: each arm's inertia matrix built from the
physical link parameters through centre-of-mass Jacobians, Coriolis and
gravity terms from Lagrange's equations by complex-step differentiation, and
the closed chain (both arms + object) integrated in joint space with Lagrange
multipliers for the grasp constraints (scipy's DOP853, tight tolerances).
"""
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ftc_ros.systems.cooperating_arms.engine import build_model, make_reference
from ftc_ros.systems.cooperating_arms.manipulators import (STATUS_IK, STATUS_OK, STATUS_SINGULAR,
                                                           ArmsModel, ArmsPlant, arm_dynamics,
                                                           arm_regressor, lumped_parameters)
from ftc_ros.systems.cooperating_arms.scenario import load_arms_scenario

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'cooperating_arms.yaml'
HC = 1e-30  # complex-step size


@pytest.fixture(scope='module')
def scn():
    return load_arms_scenario(CONFIG)


@pytest.fixture(scope='module')
def model(scn):
    return build_model(scn)


def lateral_model(scn):
    """The scenario's model with lateral centre-of-mass offsets (exercises beta_k3)."""
    lat = np.array([[0.05, -0.03, 0.01], [-0.02, 0.04, -0.01]])
    return ArmsModel(scn.lengths, scn.masses, scn.com, lat, scn.inertias, scn.bases,
                     scn.base_angles, scn.elbows, scn.grasp_offsets, scn.grasp_angles,
                     scn.object_mass, scn.object_inertia, scn.gravity, scn.sing_tol)


def path_states(scn, count=41):
    """Reference poses and velocities along the scenario's path."""
    ref = make_reference(scn)
    ks = np.linspace(0, int(round(scn.duration / scn.dt)) - 1, count).astype(int)
    out = []
    for k in ks:
        ym, ymd, _ = ref.step(int(k))
        out.append((ym, ymd))
    return out


# --------------------------------------------------------------------------- independent model

class IndepArm:
    """One arm from physical parameters: COM Jacobians, Lagrange by complex step."""

    def __init__(self, base, base_angle, lengths, masses, com, lat, inertias):
        self.b = np.asarray(base, float)
        self.ba = float(base_angle)
        self.l = np.asarray(lengths, float)
        self.m = np.asarray(masses, float)
        self.c = np.asarray(com, float)
        self.d = np.asarray(lat, float)
        self.inertia = np.asarray(inertias, float)
        self.n = self.l.shape[0]
        self.low = np.tril(np.ones((self.n, self.n)))     # omega_k = sum_{s<=k} q_s'

    def _uv(self, q):
        th = self.ba + np.cumsum(q)
        U = np.stack([np.cos(th), np.sin(th)], 1)
        Up = np.stack([-np.sin(th), np.cos(th)], 1)
        return th, U, Up

    def fk(self, q):
        th, U, _ = self._uv(q)
        p = self.b + (self.l[:, None] * U).sum(0)
        return np.array([p[0], p[1], th[-1]])

    def jac(self, q):
        _, _, Up = self._uv(q)
        tail = np.cumsum((self.l[:, None] * Up)[::-1], 0)[::-1]
        return np.vstack([tail.T, np.ones(self.n)])

    def mass(self, q):
        _, U, Up = self._uv(q)
        P = self.l[:, None] * Up
        W = self.c[:, None] * Up - self.d[:, None] * U
        D = self.low.T @ np.diag(self.inertia) @ self.low + 0j * q[0]
        for k in range(self.n):
            J = np.zeros((2, self.n), dtype=D.dtype)
            for s in range(k + 1):
                J[:, s] = P[s:k].sum(0) + W[k]
            D = D + self.m[k] * J.T @ J
        return D

    def potential(self, q, g):
        _, U, Up = self._uv(q)
        heads = self.b + np.vstack([np.zeros(2), np.cumsum(self.l[:, None] * U, 0)[:-1]])
        pc = heads + self.c[:, None] * U + self.d[:, None] * Up
        return -(self.m * (pc @ g)).sum()

    def bias(self, q, dq, g):
        """C(q, q') q' + g(q) from Lagrange: D' q' - 1/2 d(q'^T D q')/dq + dV/dq."""
        h = (np.imag(self.mass(q + 1j * HC * dq)) / HC) @ dq
        for ll in range(self.n):
            qc = q + 1j * HC * np.eye(self.n)[ll]
            h[ll] += (-0.5 * dq @ (np.imag(self.mass(qc)) / HC) @ dq
                      + np.imag(self.potential(qc, g)) / HC)
        return h

    def jdot_dq(self, q, dq):
        return (np.imag(self.jac(q + 1j * HC * dq)) / HC) @ dq


def indep_arms(md):
    return [IndepArm(md.geo[i, 0:2], md.geo[i, 2], md.lengths[i], md.masses[i], md.com[i],
                     md.com_lateral[i], md.inertias[i]) for i in range(md.m)]


def grasp_map(xc, o, psi):
    c, s = np.cos(xc[2]), np.sin(xc[2])
    return np.array([xc[0] + c * o[0] - s * o[1], xc[1] + s * o[0] + c * o[1], xc[2] + psi])


def grasp_A(xc, o):
    c, s = np.cos(xc[2]), np.sin(xc[2])
    A = np.eye(3) + 0j * xc[0]
    A[0, 2] = -(s * o[0] + c * o[1])
    A[1, 2] = c * o[0] - s * o[1]
    return A


def chain_rhs(md, arms, tau):
    """Joint-space closed chain: [M -Phi^T; Phi 0] [z''; lambda] = [Q - h; -Phi' z']."""
    m, n = md.m, md.n
    nz = m * n + 3
    g = md.gravity

    def f(_t, y):
        z, dz = y[:nz], y[nz:]
        xc, dxc = z[m * n:], dz[m * n:]
        M = np.zeros((nz, nz))
        F = np.zeros(nz)
        Phi = np.zeros((3 * m, nz))
        rhs_c = np.zeros(3 * m)
        for i, arm in enumerate(arms):
            sl = slice(n * i, n * i + n)
            q, dq = z[sl], dz[sl]
            o = md.geo[i, 4:6]
            M[sl, sl] = arm.mass(q).real
            F[sl] = tau[sl] - arm.bias(q, dq, g)
            Phi[3 * i:3 * i + 3, sl] = arm.jac(q)
            Phi[3 * i:3 * i + 3, m * n:] = -grasp_A(xc, o).real
            Ad = np.imag(grasp_A(xc + 1j * HC * dxc, o)) / HC
            rhs_c[3 * i:3 * i + 3] = -(arm.jdot_dq(q, dq) - Ad @ dxc)
        M[m * n:, m * n:] = np.diag([md.object_mass, md.object_mass, md.object_inertia])
        F[m * n:] = [md.object_mass * g[0], md.object_mass * g[1], 0.0]
        K = np.block([[M, -Phi.T], [Phi, np.zeros((3 * m, 3 * m))]])
        sol = np.linalg.solve(K, np.concatenate([F, rhs_c]))
        return np.concatenate([dz, sol[:nz]])
    return f


# --------------------------------------------------------------------------- tests

def test_lumped_dynamics_match_physical_parameters(scn):
    """D_i, C_i q_i' + g_i from the lumped beta equal the independent physical model."""
    md = lateral_model(scn)
    arm = indep_arms(md)[0]
    rng = np.random.default_rng(3)
    n = md.n
    beta = md.theta[:3 * n]
    for _ in range(10):
        q = rng.uniform(-math.pi, math.pi, n)
        dq = rng.normal(size=n)
        th = md.geo[0, 2] + np.cumsum(q)
        D, C, g = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
        arm_dynamics(th, np.cumsum(dq), md.lengths[0], beta, md.gravity, D, C, g)
        np.testing.assert_allclose(D, arm.mass(q).real, atol=1e-12)
        np.testing.assert_allclose(C @ dq + g, arm.bias(q, dq, md.gravity), atol=1e-11)


def test_lumped_parameters_of_a_two_link_arm():
    """The lumped beta against the textbook two-link inertia matrix."""
    m1, m2, l1, l2, c1, c2, i1, i2 = 4.0, 2.0, 2.0, 1.0, 1.0, 0.5, 1.3, 0.2
    beta = lumped_parameters([l1, l2], [m1, m2], [c1, c2], [0.0, 0.0], [i1, i2])
    q2 = 0.7
    th = np.array([0.3, 0.3 + q2])
    D, C, g = np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2)
    arm_dynamics(th, np.zeros(2), np.array([l1, l2]), beta, np.array([0.0, -9.81]), D, C, g)
    d11 = m1 * c1 ** 2 + m2 * (l1 ** 2 + c2 ** 2 + 2 * l1 * c2 * math.cos(q2)) + i1 + i2
    d12 = m2 * (c2 ** 2 + l1 * c2 * math.cos(q2)) + i2
    d22 = m2 * c2 ** 2 + i2
    np.testing.assert_allclose(D, [[d11, d12], [d12, d22]], atol=1e-12)
    g1 = 9.81 * ((m1 * c1 + m2 * l1) * math.cos(0.3) + m2 * c2 * math.cos(0.3 + q2))
    np.testing.assert_allclose(g, [g1, 9.81 * m2 * c2 * math.cos(0.3 + q2)], atol=1e-12)


def test_arm_regressor_is_linear_in_beta(scn):
    """Y_i(q, q', w, a) beta = D_i a + C_i w + g_i."""
    md = lateral_model(scn)
    rng = np.random.default_rng(5)
    n = md.n
    for _ in range(10):
        th = rng.uniform(-3, 3, n)
        dth = rng.normal(size=n)
        w, a = rng.normal(size=n), rng.normal(size=n)
        beta = rng.normal(size=3 * n)
        D, C, g = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
        arm_dynamics(th, dth, md.lengths[0], beta, md.gravity, D, C, g)
        Y = np.zeros((n, 3 * n))
        arm_regressor(th, dth, w, a, md.lengths[0], md.gravity, Y)
        np.testing.assert_allclose(Y @ beta, D @ a + C @ w + g, atol=1e-12)


def test_kinematics_close_the_chain(model, scn):
    """IK inverts FK for the configured branch; J_i E_i = A_i; E_i' by finite differences."""
    arms = indep_arms(model)
    for xc, dxc in path_states(scn, 11):
        st, q, dq, th, dth, E, Ed = model.kinematics(xc, dxc)
        assert st == STATUS_OK
        for i, arm in enumerate(arms):
            np.testing.assert_allclose(arm.fk(q[i]), grasp_map(xc, model.geo[i, 4:6],
                                                               model.geo[i, 6]), atol=1e-12)
            assert np.sign(q[i, 1]) == model.geo[i, 3]
            np.testing.assert_allclose(arm.jac(q[i]) @ E[3 * i:3 * i + 3],
                                       grasp_A(xc, model.geo[i, 4:6]).real, atol=1e-12)
            np.testing.assert_allclose(dq[i], E[3 * i:3 * i + 3] @ dxc, atol=1e-14)
        h = 1e-6
        Ep = model.kinematics(xc + h * dxc)[5]
        Em = model.kinematics(xc - h * dxc)[5]
        np.testing.assert_allclose(Ed, (Ep - Em) / (2 * h), atol=1e-7)


def test_task_inertia_spd_along_path(model, scn):
    """D' symmetric positive definite at every sampled pose of the path."""
    for xc, dxc in path_states(scn):
        Dp, _, _ = model.task_matrices(xc, dxc)
        np.testing.assert_allclose(Dp, Dp.T, atol=1e-12)
        assert np.linalg.eigvalsh(Dp).min() > 0.1


def test_skew_symmetry(scn):
    """D_i' - 2 C_i and D'' - 2 C' are skew (D' by central differences along x_c')."""
    md = lateral_model(scn)
    rng = np.random.default_rng(7)
    for xc, dxc in path_states(scn, 11):
        dxc = dxc + rng.normal(scale=0.3, size=3)
        h = 1e-6
        Dp, Cp, _ = md.task_matrices(xc, dxc)
        Dplus = md.task_matrices(xc + h * dxc, dxc)[0]
        Dminus = md.task_matrices(xc - h * dxc, dxc)[0]
        N = (Dplus - Dminus) / (2 * h) - 2 * Cp
        assert np.abs(N + N.T).max() < 1e-7 * max(1.0, np.abs(N).max())
        # one arm, joint space
        st, q, dq, th, dth, E, Ed = md.kinematics(xc, dxc)
        n = md.n
        D, C, g = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
        arm_dynamics(th[0], dth[0], md.lengths[0], md.theta[:3 * n], md.gravity, D, C, g)
        D1, D2 = np.zeros((n, n)), np.zeros((n, n))
        arm_dynamics(th[0] + h * dth[0], dth[0], md.lengths[0], md.theta[:3 * n], md.gravity,
                     D1, np.zeros((n, n)), np.zeros(n))
        arm_dynamics(th[0] - h * dth[0], dth[0], md.lengths[0], md.theta[:3 * n], md.gravity,
                     D2, np.zeros((n, n)), np.zeros(n))
        Nj = (D1 - D2) / (2 * h) - 2 * C
        assert np.abs(Nj + Nj.T).max() < 1e-7


def test_task_regressor(scn):
    """Y_z(x_c, x_c', v, v') theta_z = D' v' + C' v + g' at random states."""
    md = lateral_model(scn)
    rng = np.random.default_rng(11)
    for xc, dxc in path_states(scn, 15):
        dxc = dxc + rng.normal(scale=0.2, size=3)
        v, dv = rng.normal(size=3), rng.normal(size=3)
        Dp, Cp, gp = md.task_matrices(xc, dxc)
        Yz = md.regressor(xc, dxc, v, dv)
        assert Yz.shape == (3, md.n_theta)
        np.testing.assert_allclose(Yz @ md.theta, Dp @ dv + Cp @ v + gp, atol=1e-11)
        tau = rng.normal(scale=10.0, size=md.N)
        acc = md.accel(xc, dxc, tau)
        E = md.kinematics(xc, dxc)[5]
        np.testing.assert_allclose(Dp @ acc + Cp @ dxc + gp, E.T @ tau, atol=1e-11)


def test_task_space_model_matches_constrained_joint_space_simulation(scn):
    """Same object trajectory (1e-6) as an independent Lagrange-multiplier simulation, 1 s."""
    md = lateral_model(scn)
    dt, K = 0.01, 100
    x0 = np.array([1.0, 1.0, 0.0, 0.05, -0.05, 0.02])
    st, q, dq, *_ = md.kinematics(x0[:3], x0[3:])
    assert st == STATUS_OK
    E = md.kinematics(x0[:3])[5]
    hold = E @ np.linalg.solve(E.T @ E, md.task_matrices(x0[:3], np.zeros(3))[2])
    rng = np.random.default_rng(1)
    amp, fr, ph = rng.uniform(2, 6, md.N), rng.uniform(0.5, 2, md.N), rng.uniform(0, 6, md.N)
    arms = indep_arms(md)
    plant = ArmsPlant(md, x0, int(dt * 1e9))
    y = np.concatenate([q.ravel(), x0[:3], dq.ravel(), x0[3:]])
    nz = md.N + 3
    worst = 0.0
    for k in range(K):
        tau = hold + amp * np.sin(2 * np.pi * fr * k * dt + ph)
        sol = solve_ivp(chain_rhs(md, arms, tau), (0.0, dt), y, method='DOP853', rtol=1e-11,
                        atol=1e-12)
        y = sol.y[:, -1]
        assert plant.step(tau) == STATUS_OK
        worst = max(worst, np.abs(y[md.N:nz] - plant.x[:3]).max(),
                    np.abs(y[nz + md.N:] - plant.x[3:]).max())
    assert np.abs(plant.x[:3] - x0[:3]).max() > 0.05       # it did move
    assert worst < 1e-6
    # the joint-space simulation stayed on the constraint
    for i, arm in enumerate(arms):
        np.testing.assert_allclose(arm.fk(y[3 * i:3 * i + 3]),
                                   grasp_map(y[md.N:nz], md.geo[i, 4:6], md.geo[i, 6]),
                                   atol=1e-8)
    # and the plant's joint states are the joint-space simulation's
    qj, dqj = plant.joint_states()
    np.testing.assert_allclose(qj, y[:md.N], atol=1e-6)
    np.testing.assert_allclose(dqj, y[nz:nz + md.N], atol=1e-6)


def test_rk4_order(model):
    """The plant integrator is of order 4 for a held torque (errors over dt, dt/2, dt/4)."""
    x0 = np.array([1.0, 1.0, 0.0, 0.1, 0.1, 0.0])
    E = model.kinematics(x0[:3])[5]
    tau = E @ np.linalg.solve(E.T @ E, model.task_matrices(x0[:3], np.zeros(3))[2]) + 3.0
    T = 0.4

    def final(dt):
        pl = ArmsPlant(model, x0, int(round(dt * 1e9)))
        for _ in range(int(round(T / dt))):
            assert pl.step(tau) == STATUS_OK
        return pl.x.copy()
    xs = [final(0.04 / 2 ** i) for i in range(4)]
    d1 = np.abs(xs[0] - xs[1]).max()
    d2 = np.abs(xs[1] - xs[2]).max()
    d3 = np.abs(xs[2] - xs[3]).max()
    assert 3.5 < math.log2(d1 / d2) < 4.5
    assert 3.5 < math.log2(d2 / d3) < 4.5


def test_plant_reports_reach_and_singularity(model):
    """Pushing the object out of reach or into a singular pose ends with a status code."""
    pl = ArmsPlant(model, [1.0, 1.0, 0.0, -30.0, 0.0, 0.0], int(1e7))
    codes = {pl.step(np.zeros(model.N)) for _ in range(20)}
    assert codes & {STATUS_IK, STATUS_SINGULAR}
    st = model.kinematics([-5.0, 1.0, 0.0])[0]
    assert st == STATUS_IK
    with pytest.raises(ValueError, match='inverse kinematics'):
        model.task_matrices([-5.0, 1.0, 0.0], np.zeros(3))
