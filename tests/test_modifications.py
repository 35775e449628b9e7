"""Robust modifications of both adaptive laws (``controller.modification``, issue 12).

sigma-modification, e-modification, projection and dead zone, in the Kamali
law (eq. (43) and its integral term) and the cooperating-arms law (eq. (14)-(16):
theta, rho and K); docs/kamali2017.md and docs/cooperating_arms.md, "Robust
modifications". Noise-free paper scenarios, short: every check compares a
modified run with the unmodified one, so each can fail.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from ftc_ros.core.result import STATUS_OK
from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of

ROOT = Path(__file__).resolve().parents[1]
KAMALI = ROOT / 'config' / 'kamali2017.yaml'
ARMS = ROOT / 'config' / 'cooperating_arms.yaml'
N_ARMS = 6                        # actuators of the arms scenario (3 estimate groups each)


@functools.lru_cache(maxsize=None)
def _run(path, sets=()):
    scn = load_scenario(path, list(sets))
    return scn, system_of(scn).run_offline(scn)


def kamali(duration, *sets):
    """(scenario, RunResult) of the Kamali paper scenario over ``duration`` s with overrides."""
    return _run(KAMALI, (f'scenario.duration={duration}',) + sets)


def arms(*sets):
    """(scenario, RunResult) of the cooperating-arms paper scenario (10 s) with overrides."""
    return _run(ARMS, sets)


def _same(a, b):
    for f in ('x', 'y', 'v', 'u', 'estimate_norms'):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert np.array_equal(a.t, b.t)


def _frozen_steps(est, err_norm, e0):
    """(steps inside the zone, of them changed; steps outside, of them changed).

    est[k] is logged after the update of step k, which used the error of step k,
    so est[k] == est[k-1] must hold wherever |e_k| <= e0. A 1 % margin on each
    side keeps the error recomputed here (numpy) from deciding a step the kernel
    decided the other way.
    """
    changed = np.any(est[1:] != est[:-1], axis=1)
    inside = err_norm[1:] < 0.99 * e0
    outside = err_norm[1:] > 1.01 * e0
    return inside.sum(), changed[inside].sum(), outside.sum(), changed[outside].sum()


# --------------------------------------------------------------------------- none

@pytest.mark.parametrize('system', ['kamali', 'arms'])
def test_none_is_the_law_without_the_key_bit_for_bit(system):
    if system == 'kamali':
        _, base = kamali(40.0)
        scn, res = kamali(40.0, 'controller.modification=none')
    else:
        _, base = arms()
        scn, res = arms('controller.modification=none')
    assert scn.modification == 'none' and res.status == STATUS_OK
    _same(base, res)
    # a parameter of another modification is ignored by none
    _, res2 = (kamali(40.0, 'controller.sigma=3.0') if system == 'kamali'
               else arms('controller.sigma=3.0'))
    _same(base, res2)


# --------------------------------------------------------------------------- projection

def test_kamali_projection_keeps_every_group_in_its_ball_and_tracks():
    bounds = np.array([4.0, 0.5, 0.2])             # theta_1, theta_2, integral
    sets = ('controller.modification=projection',
            'controller.projection_bounds=' + str(bounds.tolist()))
    _, base = kamali(80.0)
    _, res = kamali(80.0, *sets)
    assert res.status == STATUS_OK, res.message
    est = res.estimate_norms
    assert res.estimate_names == ['theta_1', 'theta_2', 'robust_integral']
    # the unmodified law leaves every ball; the projected one never does, and touches each
    assert np.all(base.estimate_norms.max(axis=0) > bounds * 1.02)
    assert np.all(est <= bounds * (1 + 1e-12))
    assert np.all(est.max(axis=0) >= bounds * (1 - 1e-12))
    # and still tracks, through the failure of u12 at 60 s
    assert res.e_norm[res.t >= 70.0].max() < 1e-2
    assert res.e_norm[-1] < 1e-4


def test_arms_projection_keeps_every_group_in_its_ball_and_tracks():
    bounds = np.array([23.0] * N_ARMS + [0.03] * N_ARMS + [173.0] * N_ARMS)
    sets = ('controller.modification=projection',
            'controller.projection_bounds=' + str(bounds.tolist()))
    _, base = arms()
    _, res = arms(*sets)
    assert res.status == STATUS_OK, res.message
    est = res.estimate_norms
    assert est.shape[1] == bounds.size == len(res.estimate_names)
    assert np.all(base.estimate_norms[:, :N_ARMS] > bounds[:N_ARMS])       # theta: binds
    assert np.all(base.estimate_norms[:, 2 * N_ARMS:] > bounds[2 * N_ARMS:])  # K: binds
    assert np.any(base.estimate_norms > bounds * 1.5)                       # rho: binds
    assert np.all(est <= bounds * (1 + 1e-12))
    # the paper's thresholds (test_arms_control): below 1e-3 m after the failure at 3 s
    assert res.e_norm[res.t >= 3.0].max() < 1e-3
    assert res.e_norm[-1] < 1e-4


# --------------------------------------------------------------------------- leaks

def test_kamali_sigma_and_e_mod_bound_the_estimates():
    _, base = kamali(40.0)
    top = base.estimate_norms[:, :2].max(axis=0)            # theta_1, theta_2
    for sets in (('controller.modification=sigma', 'controller.sigma=2.0'),
                 ('controller.modification=e_mod', 'controller.e_mod_nu=5.0')):
        _, res = kamali(40.0, *sets)
        assert res.status == STATUS_OK, (sets, res.message)
        assert np.all(res.estimate_norms[:, :2].max(axis=0) < 0.6 * top), sets
        assert np.all(np.isfinite(res.y)) and np.abs(res.y).max() < 10


def test_arms_sigma_and_e_mod_bound_the_estimates():
    _, base = arms()
    total = np.linalg.norm(base.estimate_norms[-1])
    for sets in (('controller.modification=sigma', 'controller.sigma=5.0'),
                 ('controller.modification=e_mod', 'controller.e_mod_nu=1000.0')):
        _, res = arms(*sets)
        assert res.status == STATUS_OK, (sets, res.message)
        # every adapted quantity (theta, rho and K) leaks
        for g in range(3):
            part = res.estimate_norms[-1, g * N_ARMS:(g + 1) * N_ARMS]
            ref = base.estimate_norms[-1, g * N_ARMS:(g + 1) * N_ARMS]
            assert np.linalg.norm(part) < 0.5 * np.linalg.norm(ref), (sets, g)
        assert np.linalg.norm(res.estimate_norms[-1]) < 0.1 * total, sets


def test_kamali_sigma_keeps_the_integral_term_bounded():
    # with the leak integrated exactly, integral_i <- d integral_i + (1 - d) |e_i| / sigma:
    # never above sup |e_i| / sigma. The paper's integral of |e| only grows.
    sigma = 5.0
    _, base = kamali(80.0)
    _, res = kamali(80.0, 'controller.modification=sigma', f'controller.sigma={sigma}')
    assert res.status == STATUS_OK, res.message

    def bound(r):
        return np.linalg.norm(np.maximum.accumulate(np.abs(r.e), axis=0), axis=1) / sigma

    integ = res.estimate_norms[:, -1]
    assert np.all(integ <= bound(res) * (1 + 1e-9))
    assert np.any(base.estimate_norms[:, -1] > 1.2 * bound(base))     # the check can fail
    assert np.all(np.diff(base.estimate_norms[:, -1]) >= 0.0)          # none: only grows
    assert np.any(np.diff(integ) < 0.0)                                # sigma: leaks


# --------------------------------------------------------------------------- dead zone

def test_kamali_dead_zone_freezes_the_estimates_inside_the_zone():
    e0 = 0.01
    _, res = kamali(80.0, 'controller.modification=dead_zone', f'controller.dead_zone={e0}')
    assert res.status == STATUS_OK, res.message
    n_in, ch_in, n_out, ch_out = _frozen_steps(res.estimate_norms, res.e_norm, e0)
    assert n_in > 10_000 and n_out > 10_000
    assert ch_in == 0                  # integral included
    assert ch_out == n_out
    # the cost: a residual error up to e0 (the unmodified law drives it to ~1e-5)
    _, base = kamali(80.0)
    assert base.e_norm[-1] < 1e-4 < res.e_norm[-1] <= e0 * 1.01


def test_arms_dead_zone_freezes_the_estimates_inside_the_zone():
    e0 = 1e-4
    scn, res = arms('controller.modification=dead_zone', f'controller.dead_zone={e0}')
    assert res.status == STATUS_OK, res.message
    # the zone is on the filtered error r_z = e_z' + Lambda e_z of eq. (10)
    rz = res.extra['velocity_error'] + scn.lam * res.e
    n_in, ch_in, n_out, ch_out = _frozen_steps(res.estimate_norms,
                                               np.linalg.norm(rz, axis=1), e0)
    assert n_in > 1000 and n_out > 1000
    assert ch_in == 0 and ch_out == n_out
    assert res.e_norm[res.t >= 3.0].max() < 1e-3


# --------------------------------------------------------------------------- elapsed time

def _kamali_controller(*sets):
    from ftc_ros.systems.kamali.engine import make_controller
    scn = load_scenario(KAMALI, list(sets))
    ctrl, _ = make_controller(scn)
    rng = np.random.default_rng(3)
    ctrl.theta[:] = rng.normal(size=ctrl.theta.shape)
    ctrl.integ[:] = [0.3, 0.2]
    ctrl.w[:] = 1.0          # the regressor of the last step (its filter blocks: zero states)
    return ctrl


def test_kamali_catch_up_applies_the_modification_over_the_gap():
    n = 400
    # sigma, e = 0: no drive, the leak integrated exactly over n dt
    c = _kamali_controller('controller.modification=sigma', 'controller.sigma=0.7')
    th, it = c.theta.copy(), c.integ.copy()
    c.advance_to(n)
    h = n * c.dt
    for i in range(c.M):
        o, o2 = c.offs[i], c.offs[i + 1]
        np.testing.assert_allclose(c.theta[o:o2], math.exp(-0.7 * c.gamma[i] * h) * th[o:o2],
                                   rtol=1e-13)
    np.testing.assert_allclose(c.integ, math.exp(-0.7 * h) * it, rtol=1e-13)
    # e-modification with e = 0: no leak at all
    c = _kamali_controller('controller.modification=e_mod', 'controller.e_mod_nu=0.7')
    th = c.theta.copy()
    c.advance_to(n)
    assert np.array_equal(c.theta, th)
    # projection at the end of the gap
    c = _kamali_controller('controller.modification=projection',
                           'controller.projection_bounds=[0.5, 0.25, 0.1]')
    c.advance_to(n)
    np.testing.assert_allclose(c.estimate_norms(), [0.5, 0.25, 0.1], rtol=1e-12)
    # dead zone, decided on the error that starts the gap
    c = _kamali_controller('controller.modification=dead_zone', 'controller.dead_zone=0.05')
    th, it = c.theta.copy(), c.integ.copy()
    c.el[:] = [0.03, -0.02]
    c.advance_to(n)
    assert np.array_equal(c.theta, th) and np.array_equal(c.integ, it)
    c.el[:] = [0.06, -0.02]
    c.advance_to(2 * n)
    assert not np.array_equal(c.theta, th) and np.all(c.integ > it)


def test_arms_catch_up_applies_the_modification_over_the_gap():
    from ftc_ros.systems.cooperating_arms.controller import arms_catch_up
    from ftc_ros.systems.cooperating_arms.engine import (build_model, build_patterns,
                                                         make_arms_controller, make_reference)
    base = load_scenario(ARMS)
    md = build_model(base)
    patterns = build_patterns(base, md)
    ym, ymd, ymdd = make_reference(base).step(4321)
    x = np.concatenate([ym, ymd])            # r_z = 0: no drive over the gap
    h = 0.05

    def controller(*sets):
        c = make_arms_controller(load_scenario(ARMS, list(sets)), md, patterns)
        rng = np.random.default_rng(4)
        for a in (c.theta, c.rho, c.kh):
            a[:] = rng.normal(size=a.shape)
        return c

    def catch_up(c):
        assert arms_catch_up(h, x, ym, ymd, ymdd, md.geo, md.lengths, md.gravity, md.sing_tol,
                             c.lam, c.k0, c.live, c.theta, c.rho, c.kh, c.g_theta, c.g_rho,
                             c.g_k) == 0

    live = patterns.live.T.astype(bool)          # (N, Np): j live in pattern p
    c = controller('controller.modification=sigma', 'controller.sigma=0.3')
    th, rh, kk = c.theta.copy(), c.rho.copy(), c.kh.copy()
    catch_up(c)
    s = 0.3
    np.testing.assert_allclose(c.theta[live], np.exp(-s * c.g_theta * h) * th[live], rtol=1e-13)
    np.testing.assert_allclose(c.rho[live], np.exp(-s * c.g_rho * h) * rh[live], rtol=1e-13)
    np.testing.assert_allclose(c.kh[live], np.exp(-s * c.g_k[:3] * h) * kk[live], rtol=1e-13)
    assert np.array_equal(c.theta[~live], th[~live])   # patterns where j failed: unused
    # dead zone: r_z = 0 is inside, nothing moves
    c = controller('controller.modification=dead_zone', 'controller.dead_zone=1e-6')
    th = c.theta.copy()
    catch_up(c)
    assert np.array_equal(c.theta, th)
    # projection at the end of the gap: every group back on its ball
    bounds = [1.0] * N_ARMS + [0.5] * N_ARMS + [2.0] * N_ARMS
    c = controller('controller.modification=projection',
                   'controller.projection_bounds=' + str(bounds))
    catch_up(c)
    np.testing.assert_allclose(c.estimate_norms(), bounds, rtol=1e-12)


# --------------------------------------------------------------------------- the keys

BAD = [
    (['controller.modification=leaky'], 'controller.modification', 'one of'),
    (['controller.modification=sigma', 'controller.sigma=0.0'], 'controller.sigma', '> 0'),
    (['controller.sigma=-1.0'], 'controller.sigma', '> 0'),
    (['controller.sigma=.inf'], 'controller.sigma', 'finite'),
    (['controller.e_mod_nu=0.0'], 'controller.e_mod_nu', '> 0'),
    (['controller.dead_zone=-0.01'], 'controller.dead_zone', '> 0'),
    (['controller.projection_bounds=[1.0, 0.0, 1.0]'], 'controller.projection_bounds', '> 0'),
    (['controller.projection_bounds=[1.0]'], 'controller.projection_bounds', 'elements'),
    (['controller.modification=sigma'], 'controller.sigma', 'with controller.modification'),
    (['controller.modification=e_mod'], 'controller.e_mod_nu', 'with controller.modification'),
    (['controller.modification=dead_zone'], 'controller.dead_zone',
     'with controller.modification'),
    (['controller.modification=projection'], 'controller.projection_bounds',
     'with controller.modification'),
]


@pytest.mark.parametrize('path', [KAMALI, ARMS], ids=['kamali', 'arms'])
@pytest.mark.parametrize('sets, key, what', BAD)
def test_bad_values_are_refused_naming_the_key(path, sets, key, what):
    with pytest.raises(ValueError) as info:
        load_scenario(path, sets)
    msg = str(info.value)
    assert key in msg and what in msg, msg


def test_projection_bounds_take_one_radius_per_estimate_group():
    scn = load_scenario(KAMALI, ['controller.modification=projection',
                                 'controller.projection_bounds=[1.0, 2.0, 3.0]'])
    assert scn.projection_bounds.tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match='controller.projection_bounds.*3 elements'):
        load_scenario(KAMALI, ['controller.projection_bounds=[1.0, 2.0]'])
    with pytest.raises(ValueError, match='controller.projection_bounds.*18 elements'):
        load_scenario(ARMS, ['controller.projection_bounds=' + str([1.0] * 6)])
