"""Tests of the adaptive failure compensation of the cooperating arms (eq. (10)-(16)).

Covers the pattern set and its pruning, the matching conditions and the sign
of every update law (V' = -r_z^T K_0 r_z, eq. (20)), the paper's scenario
against the computed-torque baseline, bit-identity of the per-step path and
the compiled loop, the order of the closed loop in dt, and the checks that
refuse bad scenarios.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from ftc_ros.core.actuators import FLOAT, LOSS_OF_EFFECTIVENESS, STUCK
from ftc_ros.systems.cooperating_arms import SYSTEM
from ftc_ros.systems.cooperating_arms.controller import (KIND_ADAPTIVE, ArmsController,
                                                         candidate_patterns)
from ftc_ros.systems.cooperating_arms.engine import (build_arms_system, build_model,
                                                     build_patterns, check_arms_scenario,
                                                     make_arms_controller, make_reference,
                                                     pattern_checker, run_offline)
from ftc_ros.systems.cooperating_arms.scenario import (ARMS_SCHEMA, ScenarioError,
                                                       load_arms_scenario)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config' / 'cooperating_arms.yaml'
STUCK_CONFIG = ROOT / 'config' / 'cooperating_arms_stuck.yaml'
T_FAIL = 3.0


@pytest.fixture(scope='module')
def scn():
    return load_arms_scenario(CONFIG)


@pytest.fixture(scope='module')
def patterns(scn):
    return build_patterns(scn)


@pytest.fixture(scope='module')
def runs(scn):
    return {kind: run_offline(scn, kind=kind) for kind in ('adaptive', 'computed_torque')}


def _errors(x, ym, ymd, lam):
    e = x[:3] - ym
    ed = x[3:] - ymd
    return e, ed, ed + lam * e


# --------------------------------------------------------------------------- scenario files

def test_files_load_and_match_the_paper(scn):
    assert scn.system == 'cooperating_arms' and scn.m == 2 and scn.n == 3
    np.testing.assert_allclose(scn.lengths[:, :2], [[2.0, 1.0], [2.0, 1.0]])
    np.testing.assert_allclose(scn.masses[:, :2], [[4.0, 2.0], [4.0, 2.0]])
    assert (scn.object_mass, scn.object_inertia, scn.object_length) == (1.0, 4.0, 0.5)
    np.testing.assert_allclose(scn.ref_start[:2], [1.0, 1.0])
    np.testing.assert_allclose(scn.ref_goal[:2], [2.0, 2.0])
    assert scn.ref_move_time == 10.0 and scn.duration == 10.0
    [f] = scn.failures
    assert scn.actuator_names[f.actuator] == 'arm2_joint2'
    assert f.mode == FLOAT and f.start_time == T_FAIL
    stuck = load_arms_scenario(STUCK_CONFIG)
    [g] = stuck.failures
    assert g.mode == STUCK and g.value != 0.0
    assert stuck.actuator_names[g.actuator] != 'arm2_joint2'
    assert set(ARMS_SCHEMA) >= {'scenario.name', 'scenario.system', 'scenario.dt',
                                'scenario.duration', 'actuators.names', 'actuators.groups',
                                'failures.modes', 'report.recovery_threshold',
                                'controller.kind'}


def test_bad_files_are_refused(scn):
    with pytest.raises(ScenarioError, match='actuators.groups'):
        scn.with_params({'actuators.groups': [0, 1, 0, 1, 0, 1]})
    with pytest.raises(ScenarioError, match='failures.actuators'):
        scn.with_params({'failures.actuators': ['arm3_joint1']})
    with pytest.raises(ScenarioError, match='max_failures'):
        scn.with_params({'controller.max_failures': 4})
    with pytest.raises(ValueError, match='scenario.system'):
        scn.with_params({'scenario.system': 'kamali'})


def test_overrides(scn):
    s = load_arms_scenario(CONFIG, ['controller.kind=computed_torque', 'scenario.duration=2.0'])
    assert s.kind == 'computed_torque' and s.duration == 2.0


def test_quintic_reference(scn):
    ref = make_reference(scn)
    K = int(round(scn.ref_move_time / scn.dt))
    ym, ymd, ymdd = ref.step(0)
    np.testing.assert_array_equal(ym, scn.ref_start)
    assert not ymd.any() and not ymdd.any()
    ym, ymd, ymdd = ref.step(K + 500)
    np.testing.assert_array_equal(ym, scn.ref_goal)
    assert not ymd.any() and not ymdd.any()
    k, h = 3456, 1e-3
    y0, d0, a0 = ref.step(k)
    yp, dp, _ = ref.step(k + 1)
    ym1, dm, _ = ref.step(k - 1)
    np.testing.assert_allclose(d0, (yp - ym1) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(a0, (dp - dm) / (2 * h), atol=1e-8)
    # peak speed of the quintic: 15/8 |goal - start| / T at mid-move
    _, dmid, _ = ref.step(K // 2)
    np.testing.assert_allclose(dmid, 1.875 * (scn.ref_goal - scn.ref_start) / scn.ref_move_time)


# --------------------------------------------------------------------------- pattern set

def test_pattern_set_and_pruning(scn, patterns):
    total = sum(math.comb(6, k) for k in range(4))
    assert total == len(list(candidate_patterns(6, 3))) == 42
    assert patterns.N + len(patterns.pruned) == total
    assert patterns.failed[0] == ()
    assert 0 < len(patterns.pruned) < 12
    # only triple failures lose rank on this path, each nearly exactly
    for pp in patterns.pruned:
        assert len(pp.failed) == 3 and pp.ratio < patterns.threshold
    assert patterns.ratios.min() >= patterns.threshold
    text = patterns.text()
    assert f'{patterns.N} of 42' in text and patterns.pruned[0].label in text


def test_pattern_allowed(scn, patterns):
    names = scn.actuator_names
    idx = {a: i for i, a in enumerate(names)}

    def modes(**kw):
        out = [0] * len(names)
        for a, md in kw.items():
            out[idx[a]] = md
        return out
    ok, msg = patterns.allowed(modes(arm2_joint2=FLOAT))
    assert ok and 'arm2_joint2' in msg
    pp = patterns.pruned[0]
    bad = [0] * len(names)
    for j in pp.failed:
        bad[j] = STUCK
    ok, msg = patterns.allowed(bad)
    assert not ok and pp.label in msg and 'pruned' in msg
    ok, msg = patterns.allowed(modes(arm1_joint1=FLOAT, arm1_joint2=FLOAT, arm1_joint3=FLOAT,
                                     arm2_joint1=FLOAT))
    assert not ok and 'fewer than n_c = 3' in msg
    ok, msg = patterns.allowed(modes(arm1_joint1=LOSS_OF_EFFECTIVENESS))
    assert ok and 'outside' in msg
    sysm = build_arms_system(scn)
    assert sysm.pattern_allowed(modes(arm2_joint2=FLOAT))[0]


# --------------------------------------------------------------------------- the law

def _controller(scn, patterns, rng, random_estimates=True):
    md = build_model(scn)
    ctrl = ArmsController(md, patterns, scn.lam, scn.k0, 3.0, 5.0, 7.0, 1, kind='adaptive')
    if random_estimates:
        ctrl.theta[:] = rng.normal(size=ctrl.theta.shape)
        ctrl.rho[:] = rng.normal(size=ctrl.rho.shape)
        ctrl.kh[:] = rng.normal(size=ctrl.kh.shape)
    return md, ctrl


def _state(scn, rng):
    ref = make_reference(scn)
    ym, ymd, ymdd = ref.step(4321)
    x = np.concatenate([ym + rng.normal(scale=0.01, size=3), ymd + rng.normal(scale=0.05,
                                                                               size=3)])
    return x, ym, ymd, ymdd


def test_matching_values_give_the_designed_closed_loop(scn, patterns):
    """With theta*, rho*, K* of a failure pattern: E^T tau = Y_z theta_z - K_0 r_z."""
    rng = np.random.default_rng(2)
    md, ctrl = _controller(scn, patterns, rng, random_estimates=False)
    ctrl.adapt = False
    p = patterns.index_of([scn.actuator_names.index('arm2_joint2'),
                           scn.actuator_names.index('arm1_joint3')])
    assert p > 0
    sigma = 1.0 - patterns.live[p]
    tau_bar = np.array([0.0, 0.0, 4.0, 0.0, -2.5, 0.0]) * sigma      # stuck torques
    x, ym, ymd, ymdd = _state(scn, rng)
    E = md.kinematics(x[:3], x[3:])[5]
    k0 = np.array([7.0, 8.0, 9.0])
    ctrl.theta[:] = 0.0
    ctrl.kh[:] = 0.0
    ctrl.theta[:, p, :] = md.theta
    ctrl.rho[:, p, :] = E.T @ (sigma * tau_bar)
    ctrl.kh[:, p, :] = k0
    v = ctrl.step(x, ym, ymd, ymdd)
    tau = sigma * tau_bar + (1.0 - sigma) * v
    e, ed, r = _errors(x, ym, ymd, scn.lam)
    Yz = md.regressor(x[:3], x[3:], ymd - scn.lam * e, ymdd - scn.lam * ed)
    np.testing.assert_allclose(E.T @ tau, Yz @ md.theta - k0 * r, atol=1e-10)
    assert np.all(v[sigma == 1.0] == v[sigma == 1.0])   # finite


@pytest.mark.parametrize('failed', [(), ('arm2_joint2',), ('arm1_joint1', 'arm2_joint3')])
def test_update_laws_make_v_dot_negative(scn, patterns, failed):
    """Signs of (14)-(16): along the closed loop V' = -r_z^T K_0 r_z (eq. (18)-(20))."""
    rng = np.random.default_rng(len(failed) + 5)
    md, ctrl = _controller(scn, patterns, rng)
    names = scn.actuator_names
    p = patterns.index_of([names.index(a) for a in failed])
    assert p >= 0
    live = patterns.live[p]
    x, ym, ymd, ymdd = _state(scn, rng)
    th0, rho0, k0_est = ctrl.theta.copy(), ctrl.rho.copy(), ctrl.kh.copy()
    v = ctrl.step(x, ym, ymd, ymdd)
    dt = ctrl.dt
    dth, drho, dk = (ctrl.theta - th0) / dt, (ctrl.rho - rho0) / dt, (ctrl.kh - k0_est) / dt
    tau = live * v                                    # float failures: tau_bar = 0
    acc = md.accel(x[:3], x[3:], tau)
    e, ed, r = _errors(x, ym, ymd, scn.lam)
    dr = (acc - ymdd) + scn.lam * ed
    h = 1e-6
    Dp = md.task_matrices(x[:3], x[3:])[0]
    dDp = (md.task_matrices(x[:3] + h * x[3:], x[3:])[0]
           - md.task_matrices(x[:3] - h * x[3:], x[3:])[0]) / (2 * h)
    K0 = np.array([7.0, 8.0, 9.0])           # any positive matching value of K
    th_star = np.zeros_like(th0)
    th_star[:, p, :] = md.theta
    k_star = np.zeros_like(k0_est)
    k_star[:, p, :] = K0
    vdot = r @ Dp @ dr + 0.5 * r @ dDp @ r
    for j in np.flatnonzero(live):
        vdot += np.sum((th0[j] - th_star[j]) * dth[j]) / 3.0
        vdot += np.sum(rho0[j] * drho[j]) / 5.0          # rho* = E^T sigma tau_bar = 0
        vdot += np.sum((k0_est[j] - k_star[j]) * dk[j]) / 7.0
    want = -r @ (K0 * r)
    scale = abs(r @ Dp @ dr) + abs(want) + 1e-12
    assert abs(vdot - want) < 1e-5 * scale


# --------------------------------------------------------------------------- the scenario

def test_paper_scenario_against_computed_torque(scn, runs):
    """Error below 1e-3 m after the failure, below 1e-4 m at 10 s; CT at least 10x worse."""
    ad, ct = runs['adaptive'], runs['computed_torque']
    assert ad.status == 'ok' and ct.status == 'ok'
    assert ad.steps == ct.steps == 10000
    en = np.linalg.norm(ad.e[:, :2], axis=1)
    after = ad.t >= T_FAIL
    assert en[after].max() < 1e-3
    assert en[-1] < 1e-4
    ct_final = np.linalg.norm(ct.e[-1, :2])
    assert ct_final > 10 * en[-1]
    assert ct_final > 1e-2                         # the failure-unaware baseline drifts
    for res in (ad, ct):
        for arr in (res.x, res.v, res.u, res.estimate_norms):
            assert np.all(np.isfinite(arr))
        assert np.abs(res.u).max() < 200.0
    assert ad.estimate_norms.max() < 1e3
    assert len(ad.estimate_names) == ad.estimate_norms.shape[1] == 18
    # the failed joint applies no torque from the failure on
    j = scn.actuator_names.index('arm2_joint2')
    assert np.all(ad.u[after, j] == 0.0)
    [rec] = ad.failures
    assert rec.actuator == 'arm2_joint2' and rec.t == T_FAIL
    assert set(ad.extra) >= {'velocity_error', 'joint_q'}
    assert ad.extra['joint_q'].shape == (ad.steps, 6)


def test_stuck_scenario_stays_bounded():
    stuck = load_arms_scenario(STUCK_CONFIG)
    res = run_offline(stuck)
    assert res.status == 'ok'
    en = np.linalg.norm(res.e[:, :2], axis=1)
    assert en.max() < 1e-2
    assert np.all(np.isfinite(res.estimate_norms))


@pytest.mark.parametrize('kind', ['adaptive', 'computed_torque'])
def test_stepwise_roles_are_bit_identical_to_the_compiled_loop(scn, kind):
    """The node roles stepped one at a time give run_offline's bits (one implementation)."""
    s = scn.with_params({'scenario.duration': 0.3, 'failures.times': [0.1]})
    res = run_offline(s, kind=kind)
    roles = SYSTEM.roles(s, kind)
    plant, act, ref, ctrl = roles.plant, roles.actuators, roles.reference, roles.controller
    K = res.steps
    xs, vs, us, es = (np.empty((K, 6)) for _ in range(4))
    qs = np.empty((K, 6))
    for k in range(K):
        r, ym, ymd, ymdd = ref.step()
        x, y, y_dot = plant.state()
        xs[k] = x
        qs[k] = plant.joint_states()[1]
        v, e = ctrl.step(x, y, y_dot, r, ym, ymd, ymdd)
        u = act.step(v)
        vs[k], us[k] = v, u
        assert plant.step(u) == 0
    assert np.array_equal(xs, res.x)
    assert np.array_equal(vs, res.v)
    assert np.array_equal(us, res.u)
    assert np.array_equal(qs, res.extra['joint_q'])
    assert np.array_equal(res.r[-1], r)
    norms = ctrl.estimate_norms()
    assert np.array_equal(norms, res.estimate_norms[-1])
    assert list(ctrl.estimate_names) == list(res.estimate_names)
    assert ctrl.adapting == (kind == 'adaptive')


def test_pattern_checker(scn, patterns):
    check = pattern_checker(scn, patterns)
    modes = [0] * 6
    modes[scn.actuator_names.index('arm2_joint2')] = FLOAT
    assert check(modes, np.ones(6))[0]
    bad = [0] * 6
    for j in patterns.pruned[0].failed:
        bad[j] = FLOAT
    ok, msg = check(bad, np.ones(6))
    assert not ok and 'pruned' in msg


def test_closed_loop_is_first_order_in_dt(scn):
    """Sampled control (hold + Euler estimates): x_c(0.8 s) converges with order 1."""
    def at(kind, dt):
        s = scn.with_params({'scenario.dt': dt, 'scenario.duration': 0.81,
                             'failures.times': [0.4], 'reference.move_time': 2.0})
        r = run_offline(s, kind=kind)
        k = int(round(0.8 / dt))
        return r.x[k]
    for kind, dts in (('computed_torque', (0.004, 0.002, 0.001)),
                      ('adaptive', (0.002, 0.001, 0.0005))):
        x = [at(kind, dt) for dt in dts]
        ratio = np.abs(x[0] - x[1]).max() / np.abs(x[1] - x[2]).max()
        assert 1.6 < ratio < 2.5, (kind, ratio)


# --------------------------------------------------------------------------- checks

def test_check_accepts_the_paper_scenario(scn):
    rep = check_arms_scenario(scn)
    assert rep.ok, rep.text()
    assert 'arm2_joint2' in rep.text() and 'pruned' in rep.text()
    rep = check_arms_scenario(load_arms_scenario(STUCK_CONFIG))
    assert rep.ok and 'outside the paper' in rep.text()


def test_check_refuses_too_many_failures(scn):
    s = scn.with_params({
        'failures.actuators': ['arm1_joint1', 'arm1_joint2', 'arm2_joint1', 'arm2_joint2'],
        'failures.modes': ['float'] * 4, 'failures.values': [0.0] * 4,
        'failures.times': [1.0, 2.0, 3.0, 4.0], 'failures.durations': [0.0] * 4})
    rep = check_arms_scenario(s)
    assert not rep.ok
    text = rep.text()
    assert 'fewer than n_c = 3' in text
    assert 'arm1_joint1 + arm1_joint2 + arm2_joint1 + arm2_joint2' in text
    assert 't = 4.000 s' in text


def test_check_refuses_a_pruned_pattern(scn, patterns):
    pp = patterns.pruned[0]
    acts = [scn.actuator_names[j] for j in pp.failed]
    s = scn.with_params({'failures.actuators': acts, 'failures.modes': ['float'] * 3,
                         'failures.values': [0.0] * 3, 'failures.times': [1.0, 2.0, 3.0],
                         'failures.durations': [0.0] * 3})
    rep = check_arms_scenario(s)
    assert not rep.ok and pp.label in rep.text() and 'pruned' in rep.text()


def test_check_refuses_a_singular_base_placement(scn):
    """Arm 2's base moved so that the path runs out of its reach: refused, with the time."""
    s = scn.with_params({'arms.bases': [-0.5, 0.0, 4.5, -0.5]})
    rep = check_arms_scenario(s)
    assert not rep.ok
    assert 'arm 2' in rep.text() and 'at t = ' in rep.text()
    # arm 2 placed so that it is stretched out (det J = 0) as the object reaches the goal
    s = scn.with_params({'arms.bases': [-0.5, 0.0, 2.5 + 1.5, 2.0 - 1.5 * math.sqrt(3.0)]})
    rep = check_arms_scenario(s)
    assert not rep.ok
    assert 'arm 2' in rep.text() and 'singular' in rep.text() and 'at t = 9.9' in rep.text()


def test_controller_kinds(scn, patterns):
    md = build_model(scn)
    ctrl = make_arms_controller(scn, md, patterns)
    assert ctrl.kind_id == KIND_ADAPTIVE
    assert ctrl.state_size == 6 * patterns.N * (md.n_theta + 6)
    ct = make_arms_controller(scn, md, patterns, 'computed_torque')
    assert ct.pattern_allowed([0] * 6)[0]
    assert ct.estimate_names
