"""Cooperating-arms controller over the actual elapsed time (realtime gaps).

* ``set_step(k)`` every step is the fixed-step law bit for bit (against the
  compiled offline loop, which calls the unchanged one-step kernel).
* With skipped steps (late or lost plant states) the catch-up of
  :func:`arms_catch_up` integrates eq. (14)-(16) over the elapsed time taken
  from step counters: first order convergent to the continuous estimate law
  under irregular gaps; bounded for any gap.
* Backwards steps are refused; ``get_state``/``set_state`` carries a pending gap.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of
from ftc_ros.systems.cooperating_arms.controller import (ArmsController, _task_terms,
                                                         arms_adaptive_step, arms_catch_up,
                                                         pattern_pinv)
from ftc_ros.systems.cooperating_arms.engine import build_model, build_patterns, run_offline

ARMS = Path(__file__).resolve().parents[1] / 'config' / 'cooperating_arms.yaml'


@pytest.fixture(scope='module')
def scn():
    return load_scenario(ARMS)


@pytest.fixture(scope='module')
def model(scn):
    return build_model(scn)


@pytest.fixture(scope='module')
def patterns(scn, model):
    return build_patterns(scn, model)


def closed_loop(s, kind, steps, how, gaps=None):
    """Roles in a closed loop; the controller is asked by ``how`` (plain, set_step, overwrite).

    With ``gaps`` (an rng) the controller computes only at steps k_next = k + m,
    m in {1, 2, 3}; the plant holds the last command in between.
    """
    roles = system_of(s).roles(s, kind)
    ctrl = roles.controller
    rows, nxt, v = [], 0, None
    for k in range(steps):
        ref = roles.reference.step()
        x, y, y_dot = roles.plant.state()
        if k == nxt:
            if how == 'set_step':
                ctrl.set_step(k)
            elif how == 'overwrite':          # what set_step did before: no catch-up
                ctrl.c.k = k
            v, _ = ctrl.step(x, y, y_dot, *ref)
            nxt = k + (1 if gaps is None else int(gaps.integers(1, 4)))
        u = roles.actuators.step(v)
        assert roles.plant.step(u) == 0
        rows.append(np.concatenate([x, v, u]))
    return np.array(rows), ctrl


@pytest.mark.parametrize('kind', ['adaptive', 'computed_torque'])
def test_set_step_every_step_is_the_fixed_step_law_bit_for_bit(scn, kind):
    s = scn.with_params({'scenario.duration': 0.4, 'failures.times': [0.15]})
    steps = 400
    plain, c_plain = closed_loop(s, kind, steps, 'plain')
    stepped, c_step = closed_loop(s, kind, steps, 'set_step')
    assert np.array_equal(plain, stepped)
    s1, s2 = c_plain.get_state(), c_step.get_state()
    assert s1.keys() == s2.keys()
    for key in s1:
        assert np.array_equal(np.asarray(s1[key]), np.asarray(s2[key])), key
    assert s2['c.k'] == steps and s2['c.pending'] == 0
    # and the compiled offline loop (the unchanged one-step kernel) gives the same bits
    res = run_offline(s, kind=kind, duration=steps * s.dt)
    assert np.array_equal(res.x, stepped[:, :6])
    assert np.array_equal(res.v, stepped[:, 6:12]) and np.array_equal(res.u, stepped[:, 12:])
    if kind == 'adaptive':
        assert np.array_equal(c_step.estimate_norms(), res.estimate_norms[-1])
        # not vacuous: a gap does change the law
        gappy, _ = closed_loop(s, kind, steps, 'set_step', gaps=np.random.default_rng(0))
        over, _ = closed_loop(s, kind, steps, 'overwrite', gaps=np.random.default_rng(0))
        assert not np.array_equal(gappy, over)


def test_set_step_never_goes_back(scn):
    role = system_of(scn).controller(scn)
    role.set_step(3)                      # before the first step: nothing to catch up
    assert role.k == 3 and role.c.pending == 0
    args = (np.array([1.0, 1.0, 0.0, 0.01, 0.0, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3),
            np.array([1.0, 1.0, 0.0]), np.zeros(3), np.zeros(3))
    role.step(*args)
    role.set_step(4)                      # the expected step: nothing happens
    assert role.k == 4 and role.c.pending == 0
    role.set_step(9)
    assert role.k == 9 and role.c.pending == 5
    snap = role.get_state()
    with pytest.raises(ValueError, match='backwards'):
        role.set_step(8)
    after = role.get_state()
    assert all(np.array_equal(np.asarray(snap[key]), np.asarray(after[key])) for key in snap)


# --------------------------------------------------------------------------------------
# convergence to the continuous estimate law under irregular gaps

T_END = 1.0
DT0 = 0.02
GAINS = (0.02, 0.2, 0.01)     # 1e-3 of the file's: h lambda(K_0^-1 S) ~ 0.2 at the largest gap


def signals(t):
    """Smooth x = (x_c, x_c'), x_cd, x_cd', x_cd'' near the file's path (every arm reaches)."""
    w = np.array([0.7, 0.9, 1.3])
    a = np.array([0.3, 0.25, 0.1])
    ym = np.array([1.2, 1.3, 0.0]) + a * np.sin(w * t)
    ymd = a * w * np.cos(w * t)
    ymdd = -a * w * w * np.sin(w * t)
    d = np.array([0.01 * np.sin(3 * t), 0.008 * np.cos(2 * t), 0.02 * np.sin(t + 0.3)])
    dd = np.array([0.03 * np.cos(3 * t), -0.016 * np.sin(2 * t), 0.02 * np.cos(t + 0.3)])
    return np.concatenate([ym + d, ymd + dd]), ym, ymd, ymdd


def synthetic(scn, model, patterns, dt):
    return ArmsController(model, patterns, scn.lam, scn.k0, *GAINS, int(round(dt * 1e9)),
                          theta0=0.9 * model.theta)


def estimates(c):
    return np.concatenate([c.theta.ravel(), c.rho.ravel(), c.kh.ravel()])


def run_gaps(c, gaps, overwrite=False):
    """Steps computed at 0, m_1, m_1 + m_2, ..., K; the estimates after the last one."""
    k = 0
    for m in list(gaps) + [None]:
        if overwrite:
            c.k = k
        else:
            c.advance_to(k)
        c.step(*signals(k * c.dt))
        if m is not None:
            k += m
    return estimates(c), (k + 1) * c.dt


def law_rhs(c, t):
    """The continuous law's right-hand side at t (eq. (14)-(16)).

    It does not depend on the estimates, so one step of the one-step kernel over
    unit time from zero estimates gives it.
    """
    th, rh, kk = np.zeros_like(c.theta), np.zeros_like(c.rho), np.zeros_like(c.kh)
    md = c.model
    x, ym, ymd, ymdd = signals(t)
    v = np.empty(md.N)
    assert arms_adaptive_step(1.0, x, ym, ymd, ymdd, md.geo, md.lengths, md.gravity,
                              md.sing_tol, c.lam, c.live, th, rh, kk, c.g_theta, c.g_rho,
                              c.g_k, True, v) == 0
    return np.concatenate([th.ravel(), rh.ravel(), kk.ravel()])


def continuous_law(c, theta0, t_end, intervals=2000):
    """theta(t_end) = theta(0) + integral of eq. (14)-(16) along the signals (Simpson)."""
    t = np.linspace(0.0, t_end, intervals + 1)
    f = np.array([law_rhs(c, ti) for ti in t])
    w = np.ones(intervals + 1)
    w[1:-1:2] = 4.0
    w[2:-1:2] = 2.0
    return theta0 + (t_end / intervals / 3.0) * (w @ f)


def test_law_rhs_is_eq_14_to_16(scn, model, patterns):
    """The reference's right-hand side, checked against eq. (14)-(16) written with numpy."""
    c = synthetic(scn, model, patterns, DT0)
    t = 0.37
    f = law_rhs(c, t)
    x, ym, ymd, ymdd = signals(t)
    e, ed = x[:3] - ym, x[3:] - ymd
    r = ed + c.lam * e
    E = model.kinematics(x[:3], x[3:])[5]
    Yz = model.regressor(x[:3], x[3:], ymd - c.lam * e, ymdd - c.lam * ed)
    th, rh, kk = np.zeros_like(c.theta), np.zeros_like(c.rho), np.zeros_like(c.kh)
    for p, live in enumerate(patterns.live):
        Hp = np.linalg.pinv((live[:, None] * E).T)            # E_(p) (E_(p)^T E_(p))^-1
        for j in range(model.N):
            s_j = E[j] @ r
            th[j, p] = -c.g_theta * (Hp[j] @ Yz) * s_j
            rh[j, p] = c.g_rho * Hp[j] * s_j
            kk[j, p] = c.g_k * Hp[j] * r * s_j
    want = np.concatenate([th.ravel(), rh.ravel(), kk.ravel()])
    assert np.abs(want).max() > 1e-4
    np.testing.assert_allclose(f, want, rtol=1e-8, atol=1e-12 * np.abs(want).max())


def gap_pattern(seed=3):
    """Seeded random gaps m in {1, 2, 3} summing to T_END / DT0."""
    rng = np.random.default_rng(seed)
    K = int(round(T_END / DT0))
    gaps = []
    while sum(gaps) < K:
        gaps.append(int(rng.integers(1, 4)))
    gaps[-1] -= sum(gaps) - K
    return [m for m in gaps if m > 0]


def test_catch_up_converges_to_the_continuous_law_at_first_order(scn, model, patterns):
    gaps = gap_pattern()
    assert max(gaps) == 3 and sum(m > 1 for m in gaps) > len(gaps) // 3
    errs, errs_old = [], []
    for lev in range(4):   # every gap halves: dt / 2, each gap split into two
        dt = DT0 / 2 ** lev
        g = list(np.repeat(gaps, 2 ** lev))
        c = synthetic(scn, model, patterns, dt)
        th0 = estimates(c)
        got, t_end = run_gaps(c, g)
        assert abs(t_end - (T_END + dt)) < 1e-12
        ref = continuous_law(c, th0, t_end)
        scale = np.abs(ref - th0).max()
        errs.append(np.abs(got - ref).max() / scale)
        old, _ = run_gaps(synthetic(scn, model, patterns, dt), g, overwrite=True)
        errs_old.append(np.abs(old - ref).max() / scale)
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 1.6) & (ratios < 2.6)), (errs, ratios)
    # without the catch-up (k overwritten) the controller's clock runs slow: no convergence
    assert errs_old[-1] > 0.5 * errs_old[0] and errs_old[-1] > 20 * errs[-1], errs_old


# --------------------------------------------------------------------------------------
# large gaps


def _held(scn, model, patterns):
    """The file's controller after a few steps, and the signals at which a gap ends."""
    c = ArmsController(model, patterns, scn.lam, scn.k0, scn.gamma_theta, scn.gamma_rho,
                       scn.gamma_k, scn.dt_ns, theta0=0.9 * model.theta)
    for k in range(20):
        c.step(*signals(k * c.dt))
    return c, signals(20 * c.dt)


def _regressors(c, sig):
    """r_z, E, and per actuator j: Gamma phi_j (flat, in theta, rho, K order) and phi_j."""
    md = c.model
    N, Np, nt = md.N, c.live.shape[0], c.theta.shape[2]
    r, E, Yz = np.empty(3), np.empty((N, 3)), np.empty((3, nt))
    assert _task_terms(*sig, md.geo, md.lengths, md.gravity, md.sing_tol, c.lam, r, E, Yz) == 0
    Hp = np.empty((Np, N, 3))
    pattern_pinv(E, c.live, Hp)
    phi = [np.concatenate([(Hp[:, j] @ Yz).ravel(), -Hp[:, j].ravel(), -(Hp[:, j] * r).ravel()])
           for j in range(N)]
    gam = np.concatenate([np.tile(c.g_theta, Np), np.tile(c.g_rho, Np), np.tile(c.g_k, Np)])
    return r, E, [gam * p for p in phi], phi


def _flat(c, j):
    return np.concatenate([c.theta[j].ravel(), c.rho[j].ravel(), c.kh[j].ravel()])


def test_a_large_gap_keeps_the_update_bounded(scn, model, patterns):
    c0, sig = _held(scn, model, patterns)
    md = c0.model
    r, E, gphi, phi = _regressors(c0, sig)
    N = md.N
    q = np.array([p @ g for p, g in zip(phi, gphi)])
    S = E.T @ (q[:, None] * E)
    k0 = c0.k0
    size = np.sqrt(r @ (k0 * r))                                       # |K_0^1/2 r_z|
    bound = [np.linalg.norm(gphi[j]) * np.linalg.norm(E[j] @ np.linalg.pinv(S) * np.sqrt(k0))
             * size for j in range(N)]
    limit = [np.linalg.norm(gphi[j] * (E[j] @ np.linalg.solve(S, k0 * r))) for j in range(N)]
    moves = []
    for m in (10, 1000, 100_000, 10_000_000):
        c = ArmsController(model, patterns, scn.lam, scn.k0, scn.gamma_theta, scn.gamma_rho,
                           scn.gamma_k, scn.dt_ns)
        c.theta[:], c.rho[:], c.kh[:] = c0.theta, c0.rho, c0.kh
        before = [_flat(c, j) for j in range(N)]
        h = (m - 1) * c.dt
        assert arms_catch_up(h, *sig, md.geo, md.lengths, md.gravity, md.sing_tol, c.lam,
                             c.k0, c.live, c.theta, c.rho, c.kh, c.g_theta, c.g_rho,
                             c.g_k) == 0
        d = [_flat(c, j) - before[j] for j in range(N)]
        assert all(np.all(np.isfinite(dj)) for dj in d)
        moves.append([np.linalg.norm(dj) for dj in d])
        for j in range(N):
            assert moves[-1][j] <= bound[j] * (1 + 1e-9), (m, j, moves[-1][j], bound[j])
            # the step lies along the law's direction Gamma phi_j
            assert abs(abs(d[j] @ gphi[j]) - moves[-1][j] * np.linalg.norm(gphi[j])) \
                <= 1e-9 * moves[-1][j] * np.linalg.norm(gphi[j])
        # the task force the step adds: |K_0^-1/2 E^T dv| <= |K_0^1/2 r_z|
        dv = np.array([phi[j] @ d[j] for j in range(N)])
        force = E.T @ dv
        assert np.sqrt(force @ (force / k0)) <= size * (1 + 1e-9)
        if m == 1000:
            # not vacuous: explicit Euler over the gap moves far beyond the bound
            euler = [h * abs(E[j] @ r) * np.linalg.norm(gphi[j]) for j in range(N)]
            assert all(eu > 5 * b for eu, b in zip(euler, bound)), (euler, bound)
    moves = np.array(moves)
    assert np.all(np.diff(moves, axis=0) > 0)            # grows with the gap ...
    np.testing.assert_allclose(moves[-1], limit, rtol=1e-4)   # ... to a finite limit


def test_a_huge_gap_through_the_role_stays_finite(scn):
    s = scn.with_params({'scenario.duration': 0.3})
    rows, ctrl = closed_loop(s, 'adaptive', 100, 'set_step')
    x = rows[-1, :6]
    ctrl.set_step(ctrl.k + 10 ** 9)       # about 11.6 days lost
    v, e = ctrl.step(x, x[:3], x[3:], np.zeros(3), x[:3] + 1e-3, x[3:], np.zeros(3))
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(ctrl.estimate_norms()))
    assert ctrl.c.pending == 0
    # computed torque: no estimates, the gap only moves the step counter
    ct = system_of(s).controller(s, 'computed_torque')
    ct.step(x, x[:3], x[3:], np.zeros(3), x[:3], x[3:], np.zeros(3))
    ct.set_step(ct.k + 5)
    assert ct.k == 6
    ct.step(x, x[:3], x[3:], np.zeros(3), x[:3], x[3:], np.zeros(3))
    assert ct.c.pending == 0


# --------------------------------------------------------------------------------------
# state


def test_state_round_trip_carries_a_pending_gap(scn):
    s = scn.with_params({'scenario.duration': 0.5})
    system = system_of(s)
    roles = system.roles(s)
    for _ in range(300):
        ref = roles.reference.step()
        x, y, y_dot = roles.plant.state()
        v, _ = roles.controller.step(x, y, y_dot, *ref)
        assert roles.plant.step(roles.actuators.step(v)) == 0
    ref = roles.reference.step()
    x, y, y_dot = roles.plant.state()
    roles.controller.set_step(roles.controller.k + 7)          # seven periods lost
    snap = roles.controller.get_state()
    assert snap['c.pending'] == 7
    fresh = system.controller(s)
    fresh.set_state(snap)
    outs = [ctrl.step(x, y, y_dot, *ref)[0] for ctrl in (roles.controller, fresh)]
    assert np.array_equal(outs[0], outs[1])
    a, b = roles.controller.get_state(), fresh.get_state()
    assert all(np.array_equal(np.asarray(a[key]), np.asarray(b[key])) for key in a)
    # not vacuous: the same step without the pending gap differs
    plain = system.controller(s)
    plain.set_state({**snap, 'c.pending': 0})
    assert not np.array_equal(plain.step(x, y, y_dot, *ref)[0], outs[0])
