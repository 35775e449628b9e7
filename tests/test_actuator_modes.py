"""The actuator modes of issue 12 (lag, rate limit, intermittent) against their definitions.

Every expected sequence is computed here from the law of the module docstring of
``ftc_ros.core.actuators`` (or written out by hand), never by the layer itself.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ftc_ros.core import rng
from ftc_ros.core.actuators import (FLOAT, HARD_OVER, HEALTHY, INTERMITTENT, LAG,
                                    LOCK_IN_PLACE, LOSS_OF_EFFECTIVENESS, RATE_LIMIT,
                                    SOURCE_SERVICE, STUCK, ActuatorLayer, FailureSpec,
                                    build_actuator_layer)
from ftc_ros.core.blocks import failure_records
from ftc_ros.core.patterns import failed_mask, pattern_label, reachable_patterns

DT_NS = 10_000_000          # 10 ms
DT = DT_NS / 1e9


def layer(n=1, lower=-10.0, upper=10.0, names=None, seed=0):
    names = names or [f'u{j + 1}' for j in range(n)]
    return ActuatorLayer(names, [0] * n, [lower] * n, [upper] * n, DT_NS, seed=seed)


def run(L, vs):
    """The applied u of each row of vs (one row per step)."""
    return np.array([L.step(np.atleast_1d(np.asarray(v, dtype=float))).copy() for v in vs])


def clip(x, lo=-10.0, hi=10.0):
    return lo if x < lo else hi if x > hi else x


def command(K, seed=3):
    """A fixed, varied command sequence (one actuator)."""
    t = np.arange(K) * DT
    return 2.0 * np.sin(7.0 * t) + 0.7 * np.cos(23.0 * t) + 0.1 * np.sign(np.sin(50.0 * t))


def on_reference(k, k_on, period_steps, duty, random=False, seed=0, stream=0):
    """intermittent_on written again from its docstring (pure Python)."""
    d = k - k_on
    if random:
        return rng.uniform(seed, stream, d // period_steps) < duty
    return d % period_steps < max(1, math.ceil(duty * period_steps - 1e-9))


# -- the modes before issue 12: unchanged ------------------------------------------------------

def test_old_modes_hand_values_on_a_fixed_sequence():
    L = ActuatorLayer(['a', 'b', 'c', 'd', 'e', 'f'], [0] * 6, [-2.0] * 6, [3.0] * 6, DT_NS)
    L.schedule(FailureSpec(0, STUCK, -1.25, 0.02))
    L.schedule(FailureSpec(1, LOCK_IN_PLACE, 0.0, 0.02))
    L.schedule(FailureSpec(2, FLOAT, 0.0, 0.02, 0.03))             # repaired at k = 5
    L.schedule(FailureSpec(3, HARD_OVER, 1.0, 0.02))
    L.schedule(FailureSpec(4, LOSS_OF_EFFECTIVENESS, 0.25, 0.02))
    L.schedule(FailureSpec(5, HARD_OVER, -1.0, 0.01, 0.01))        # k = 1 only
    vs = [[0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
          [1.0, 1.5, 4.0, -3.0, 2.0, 1.0],
          [2.0, 2.0, 2.0, 2.0, 2.0, 2.0],
          [9.0, -9.0, 1.0, -1.0, 9.0, -1.0],
          [0.1, 0.1, 0.1, 0.1, -9.0, 0.1],
          [0.3, 0.3, 0.3, 0.3, 0.3, 0.3]]
    u = run(L, vs)
    expect = [[0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
              [1.0, 1.5, 3.0, -2.0, 2.0, -2.0],          # clipped; f hard-over to the lower
              [-1.25, 1.5, 0.0, 3.0, 0.5, 2.0],          # failures at k = 2 (f repaired)
              [-1.25, 1.5, 0.0, 3.0, 2.25, -1.0],
              [-1.25, 1.5, 0.0, 3.0, -2.0, 0.1],         # 0.25 * -9 = -2.25 clipped
              [-1.25, 1.5, 0.3, 3.0, 0.075, 0.3]]        # c repaired at k = 5
    assert np.array_equal(u, expect)
    assert L.mode.tolist() == [STUCK, LOCK_IN_PLACE, HEALTHY, HARD_OVER, LOSS_OF_EFFECTIVENESS,
                               HEALTHY]
    assert L.ubar.tolist() == [-1.25, 1.5, 0.0, 3.0, 0.0, 0.0]


# -- lag -----------------------------------------------------------------------------------------

def test_lag_is_the_exact_first_order_discretisation():
    tau = 0.05
    K, k0 = 60, 5
    L = layer()
    L.schedule(FailureSpec(0, LAG, tau, k0 * DT))
    v = command(K)
    u = run(L, v[:, None])[:, 0]
    a = math.exp(-DT / tau)
    expect = list(v[:k0])
    for k in range(k0, K):
        expect.append(clip(a * expect[-1] + (1 - a) * v[k]))
    assert np.array_equal(u, expect)
    assert L.mode[0] == LAG and L.ubar[0] == tau and L.coef[0] == a
    # the step response of tau du/dt = -u + v sampled at t_k, exactly (up to rounding)
    S = layer()
    S.schedule(FailureSpec(0, LAG, tau, 0.0))
    step = run(S, np.ones((40, 1)))[:, 0]
    t = (np.arange(40) + 1) * DT
    assert np.allclose(step, 1.0 - np.exp(-t / tau), rtol=0, atol=1e-14)


def test_lag_clips_to_the_limits():
    L = layer(lower=-1.0, upper=0.5)
    L.schedule(FailureSpec(0, LAG, 0.1, 0.0))
    u = run(L, np.full((20, 1), 5.0))[:, 0]
    a = math.exp(-DT / 0.1)
    expect, prev = [], 0.0
    for _ in range(20):
        prev = clip(a * prev + (1 - a) * 5.0, -1.0, 0.5)
        expect.append(prev)
    assert np.array_equal(u, expect)
    assert u.max() == 0.5 and u[0] < 0.5


# -- rate limit ----------------------------------------------------------------------------------

def test_rate_limit_hitting_and_not_hitting_the_limit():
    rate = 2.0                       # 0.02 per 10 ms step
    L = layer()
    L.schedule(FailureSpec(0, RATE_LIMIT, rate, 0.01))
    vs = [0.0, 0.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.105, 0.1, -0.1, -0.1, 0.0]
    u = run(L, np.array(vs)[:, None])[:, 0]
    r = rate * DT
    expect = [0.0]
    for v in vs[1:]:
        expect.append(expect[-1] + min(max(v - expect[-1], -r), r))
    assert np.array_equal(u, expect)
    # by hand: a ramp of 0.02 per step up to 0.1, small moves followed exactly, ramp down
    assert np.allclose(u, [0, 0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.1, 0.105, 0.1, 0.08, 0.06,
                           0.04], rtol=0, atol=1e-15)
    assert u[8] == 0.105 and u[9] == 0.1            # |dv| < r: u = v exactly


def test_rate_limit_clips_to_the_limits():
    L = layer(lower=-0.05, upper=0.05)
    L.schedule(FailureSpec(0, RATE_LIMIT, 2.0, 0.0))
    u = run(L, np.full((5, 1), 1.0))[:, 0]
    assert np.allclose(u, [0.02, 0.04, 0.05, 0.05, 0.05], rtol=0, atol=1e-15)
    assert u.max() == 0.05


# -- intermittent --------------------------------------------------------------------------------

def test_intermittent_periodic_half_duty_over_stuck():
    L = layer(2)
    L.schedule(FailureSpec(1, INTERMITTENT, 1.5, 0.03, inner=STUCK, period=0.04, duty=0.5))
    u = run(L, np.tile([-1.0, -1.0], (15, 1)))
    # on for 2 of every 4 steps from k_on = 3
    expect = [-1.0] * 3 + [1.5, 1.5, -1.0, -1.0] * 3
    assert u[:, 1].tolist() == expect
    assert u[:, 0].tolist() == [-1.0] * 15
    assert L.mode.tolist() == [HEALTHY, INTERMITTENT] and L.inner[1] == STUCK
    assert L.since_k[1] == 3


def test_intermittent_duty_rounds_up_and_duty_one_is_always_on():
    L = layer(2)
    L.schedule(FailureSpec(0, INTERMITTENT, 2.0, 0.0, inner=STUCK, period=0.05, duty=0.3))
    L.schedule(FailureSpec(1, INTERMITTENT, 2.0, 0.0, inner=STUCK, period=0.05, duty=1.0))
    u = run(L, np.zeros((10, 2)))
    assert u[:, 0].tolist() == [2.0, 2.0, 0.0, 0.0, 0.0] * 2     # ceil(0.3 * 5) = 2 steps
    assert u[:, 1].tolist() == [2.0] * 10


def test_intermittent_scheduled_late_counts_periods_from_the_step_it_took_effect():
    L = layer()
    run(L, np.zeros((5, 1)))
    L.schedule(FailureSpec(0, INTERMITTENT, 1.0, 0.0, inner=STUCK, period=0.03, duty=0.3))
    u = run(L, np.zeros((7, 1)))[:, 0]
    assert L.since_k[0] == 5
    assert u.tolist() == [1.0, 0.0, 0.0] * 2 + [1.0]        # on at k = 5, 8, 11


def _random_layer(seed, duty=0.4, name='u7', layer_seed=0, period=0.03):
    L = layer(1, names=[name], seed=layer_seed)
    L.schedule(FailureSpec(0, INTERMITTENT, 3.0, 0.02, inner=STUCK, period=period, duty=duty,
                           random=True, seed=seed))
    return L


def test_intermittent_random_same_seed_same_periods_and_rng_uniform_predicts_them():
    K = 3 * 1500 + 2
    on1 = run(_random_layer(11), np.zeros((K, 1)))[:, 0] == 3.0
    on2 = run(_random_layer(11), np.zeros((K, 1)))[:, 0] == 3.0
    other = run(_random_layer(12), np.zeros((K, 1)))[:, 0] == 3.0
    assert np.array_equal(on1, on2)
    assert not np.array_equal(on1, other)
    assert not on1[:2].any()                                  # before k_on = 2
    per = on1[2:].reshape(-1, 3)
    assert (per == per[:, :1]).all()                          # whole periods on or off
    stream = rng.stream_id('u7') ^ rng.SALT_INTERMITTENT
    predicted = [rng.uniform(11, stream, w) < 0.4 for w in range(per.shape[0])]
    assert per[:, 0].tolist() == predicted
    assert abs(per[:, 0].mean() - 0.4) < 0.04                 # 1500 periods: sd 0.013
    # the draw depends on the actuator's name, and seed 0 means the layer's seed
    renamed = run(_random_layer(11, name='u8'), np.zeros((K, 1)))[:, 0] == 3.0
    assert not np.array_equal(on1, renamed)
    from_layer = run(_random_layer(0, layer_seed=11), np.zeros((K, 1)))[:, 0] == 3.0
    assert np.array_equal(on1, from_layer)


def test_intermittent_lock_resolves_anew_at_each_on_phase():
    K, k0 = 30, 4
    L = layer()
    L.schedule(FailureSpec(0, INTERMITTENT, 0.0, k0 * DT, inner=LOCK_IN_PLACE, period=0.05,
                           duty=0.4))
    v = command(K)
    u = run(L, v[:, None])[:, 0]
    expect, hold, was_on = [], 0.0, False
    for k in range(K):
        on = k >= k0 and on_reference(k, k0, 5, 0.4)
        if on and not was_on:
            hold = expect[-1]
        expect.append(hold if on else clip(v[k]))
        was_on = on
    assert np.array_equal(u, expect)
    # by hand: the on phases are k = 4, 5, 9, 10, ...; each holds u of the step before
    assert u[4] == u[5] == v[3] and u[9] == u[10] == v[8] and u[6] == v[6]
    assert len({u[4], u[9], u[14]}) == 3


@pytest.mark.parametrize('inner, value', [(HARD_OVER, 1.0), (HARD_OVER, -1.0), (FLOAT, 0.0),
                                          (LOSS_OF_EFFECTIVENESS, 0.3), (LAG, 0.04),
                                          (RATE_LIMIT, 3.0), (STUCK, 25.0)])
def test_intermittent_over_each_inner_mode(inner, value):
    K, k0, lo, hi = 40, 3, -2.0, 1.5
    L = layer(lower=lo, upper=hi)
    L.schedule(FailureSpec(0, INTERMITTENT, value, k0 * DT, inner=inner, period=0.06, duty=0.5))
    v = command(K)
    u = run(L, v[:, None])[:, 0]
    a, r = math.exp(-DT / value) if inner == LAG else 0.0, value * DT
    expect = []
    for k in range(K):
        prev = expect[-1] if expect else 0.0
        if not (k >= k0 and on_reference(k, k0, 6, 0.5)):
            x = v[k]
        elif inner == HARD_OVER:
            x = hi if value >= 0 else lo
        elif inner == FLOAT:
            x = 0.0
        elif inner == LOSS_OF_EFFECTIVENESS:
            x = value * v[k]
        elif inner == LAG:
            x = a * prev + (1 - a) * v[k]
        elif inner == RATE_LIMIT:
            x = prev + min(max(v[k] - prev, -r), r)
        else:
            x = value
        expect.append(clip(x, lo, hi))
    assert np.array_equal(u, expect)
    assert L.mode[0] == INTERMITTENT and L.inner[0] == inner
    # ubar: what FailureState shows (u_bar, or the value of a mode without one)
    assert L.ubar[0] == {HARD_OVER: hi if value >= 0 else lo, FLOAT: 0.0}.get(inner, value)
    if inner == STUCK:
        assert hi in u.tolist() and 25.0 not in u.tolist()      # the limits still clip


# -- repairs and expiry --------------------------------------------------------------------------

def test_new_modes_expire_and_are_repaired():
    L = layer(4)
    e_lag = L.schedule(FailureSpec(0, LAG, 0.1, 0.0, 0.05))              # k = 0 .. 4
    e_rate = L.schedule(FailureSpec(1, RATE_LIMIT, 1.0, 0.0, 0.03))      # k = 0 .. 2
    e_int = L.schedule(FailureSpec(2, INTERMITTENT, 4.0, 0.0, 0.07, inner=STUCK, period=0.02,
                                   duty=0.5))                            # k = 0 .. 6
    L.schedule(FailureSpec(3, INTERMITTENT, 4.0, 0.0, inner=STUCK, period=0.02, duty=0.5))
    L.schedule(FailureSpec(3, HEALTHY, 0.0, 0.04, 0.0, SOURCE_SERVICE))  # a repair at k = 4
    fired = {}
    us = []
    for k in range(10):
        us.append(L.step(np.full(4, 2.0)).copy())
        fired[k] = L.fired_events()
    u = np.array(us)
    assert fired[3] == [-(e_rate + 1)] and fired[5] == [-(e_lag + 1)]
    assert fired[7] == [-(e_int + 1)] and fired[4] == [4]
    assert u[5:, 0].tolist() == [2.0] * 5 and u[4, 0] < 2.0
    assert u[3:, 1].tolist() == [2.0] * 7 and u[2, 1] == pytest.approx(0.03, abs=1e-15)
    assert u[:7, 2].tolist() == [4.0, 2.0] * 3 + [4.0] and u[7:, 2].tolist() == [2.0] * 3
    assert u[:4, 3].tolist() == [4.0, 2.0] * 2 and u[4:, 3].tolist() == [2.0] * 6
    assert L.mode.tolist() == [HEALTHY] * 4
    assert L.inner.tolist() == [0] * 4 and L.inner_on.tolist() == [0] * 4
    assert L.coef.tolist() == [0.0] * 4 and L.owner.tolist() == [-1] * 4
    # a lag that returns later starts from the value applied the step before
    L.schedule(FailureSpec(0, LAG, 0.1, 0.1))
    x = L.step(np.zeros(4))[0]
    assert x == math.exp(-DT / 0.1) * 2.0


def test_refused_specs():
    L = layer(2)
    bad = [FailureSpec(0, INTERMITTENT, 1.0, inner=HEALTHY, period=0.1, duty=0.5),
           FailureSpec(0, INTERMITTENT, 1.0, inner=INTERMITTENT, period=0.1, duty=0.5),
           FailureSpec(0, INTERMITTENT, 1.0, inner=STUCK, period=0.1, duty=0.0),
           FailureSpec(0, INTERMITTENT, 1.0, inner=STUCK, period=-1.0, duty=0.5),
           FailureSpec(0, INTERMITTENT, 0.0, inner=LAG, period=0.1, duty=0.5),
           FailureSpec(0, LAG, 0.0), FailureSpec(0, LAG, float('nan')),
           FailureSpec(0, RATE_LIMIT, -1.0), FailureSpec(0, 8, 1.0), FailureSpec(2, STUCK)]
    for spec in bad:
        with pytest.raises(ValueError):
            L.schedule(spec)
    assert L.n_ev == 0


# -- checkpoints ---------------------------------------------------------------------------------

def _busy_layer():
    L = layer(6, lower=-3.0, upper=2.5, seed=5)
    L.schedule(FailureSpec(0, LAG, 0.07, 0.1))
    L.schedule(FailureSpec(1, RATE_LIMIT, 4.0, 0.05, 0.6))
    L.schedule(FailureSpec(2, INTERMITTENT, 0.0, 0.2, inner=LOCK_IN_PLACE, period=0.07,
                           duty=0.6))
    L.schedule(FailureSpec(3, INTERMITTENT, 0.06, 0.1, inner=LAG, period=0.05, duty=0.5,
                           random=True, seed=0))
    L.schedule(FailureSpec(4, INTERMITTENT, 0.5, 0.0, inner=LOSS_OF_EFFECTIVENESS,
                           period=0.03, duty=0.7, random=True, seed=9))
    L.schedule(FailureSpec(5, STUCK, 0.25, 0.3, 0.2))
    return L


def test_get_state_set_state_mid_run_continues_with_the_same_bits():
    K, k_snap = 200, 37
    V = np.stack([command(K + 5)[j:j + K] * (1 + 0.3 * j) for j in range(6)], axis=1)
    ref = _busy_layer()
    u_ref = run(ref, V)
    L = _busy_layer()
    run(L, V[:k_snap])
    snap = L.get_state()
    assert snap['specs'][3] == (3, INTERMITTENT, 0.06, 0.1, 0.0, 0, LAG, 0.05, 0.5, True, 0)
    u_a = run(L, V[k_snap:])
    fresh = layer(6, lower=-3.0, upper=2.5, seed=5)       # no schedule: the state brings it
    fresh.set_state(snap)
    u_b = run(fresh, V[k_snap:])
    assert np.array_equal(u_a, u_ref[k_snap:]) and np.array_equal(u_b, u_ref[k_snap:])
    # the snapshot is a copy: running on did not change it; a second restore repeats
    L.set_state(snap)
    assert np.array_equal(run(L, V[k_snap:]), u_ref[k_snap:])
    # without set_state the continuation differs
    other = _busy_layer()
    run(other, V[:k_snap + 10])
    assert not np.array_equal(run(other, V[k_snap:]), u_ref[k_snap:])


def test_old_checkpoint_without_the_new_fields():
    V = np.stack([command(120)] * 3, axis=1)
    def old_layer():
        L = layer(3)
        L.schedule(FailureSpec(0, STUCK, 0.5, 0.2))
        L.schedule(FailureSpec(1, LOSS_OF_EFFECTIVENESS, 0.4, 0.1, 0.5))
        L.schedule(FailureSpec(2, LOCK_IN_PLACE, 0.0, 0.4))
        return L
    ref = old_layer()
    u_ref = run(ref, V)
    L = old_layer()
    run(L, V[:30])
    st = L.get_state()
    old = {key: st[key] for key in ('mode', 'ubar', 'eff', 'since_k', 'owner', 'last_u', 'ev_k',
                                    'ev_end', 'ev_act', 'ev_mode', 'ev_val', 'ev_state', 'k',
                                    'n_ev')}
    old['specs'] = [tuple(s[:6]) for s in st['specs']]
    fresh = layer(3)
    fresh.set_state(old)
    assert np.array_equal(run(fresh, V[30:]), u_ref[30:])
    assert fresh.ev_pstep[:3].tolist() == [1, 1, 1] and fresh.specs[0].duty == 1.0


def test_checkpoint_with_new_specs_but_without_the_new_arrays():
    V = np.stack([command(150)] * 3, axis=1)

    def new_layer():
        L = layer(3)
        L.schedule(FailureSpec(0, LAG, 0.08, 0.1))
        L.schedule(FailureSpec(1, RATE_LIMIT, 5.0, 0.0))
        L.schedule(FailureSpec(2, INTERMITTENT, 0.9, 0.6, inner=STUCK, period=0.05, duty=0.4))
        return L
    u_ref = run(new_layer(), V)
    L = new_layer()
    run(L, V[:40])
    st = L.get_state()
    for key in ('inner', 'inner_on', 'coef', 'ev_inner', 'ev_coef', 'ev_pstep', 'ev_duty',
                'ev_rand', 'ev_seed'):
        del st[key]
    fresh = layer(3)
    fresh.set_state(st)
    assert np.array_equal(run(fresh, V[40:]), u_ref[40:])


# -- patterns ------------------------------------------------------------------------------------

def test_pattern_after_counts_an_intermittent_stuck_event_as_stuck():
    L = layer(3)
    L.schedule(FailureSpec(1, INTERMITTENT, 0.7, 0.5, inner=STUCK, period=0.1, duty=0.2))
    modes, eff = L.pattern_after(0, LAG, 0.2)                 # pending intermittent stuck
    assert modes.tolist() == [LAG, STUCK, HEALTHY] and eff.tolist() == [1.0, 1.0, 1.0]
    assert failed_mask(modes).tolist() == [False, True, False]
    assert pattern_label(L.names, modes, eff) == 'u1 lag 0.2, u2 intermittent stuck'
    run(L, np.zeros((60, 3)))                                  # now in effect (mode 16)
    assert L.mode[1] == INTERMITTENT
    modes, eff = L.pattern_after(2, INTERMITTENT, 0.25, inner=LOSS_OF_EFFECTIVENESS)
    assert modes.tolist() == [HEALTHY, STUCK, LOSS_OF_EFFECTIVENESS]
    assert eff.tolist() == [1.0, 1.0, 0.25]
    assert failed_mask(modes).tolist() == [False, True, False]
    assert pattern_label(L.names, modes, eff) == ('u2 intermittent stuck, '
                                                  'u3 intermittent loe 0.25')
    # rate limit is no failed mode either
    modes, _ = L.pattern_after(0, RATE_LIMIT, 3.0)
    assert failed_mask(modes).tolist() == [False, True, False]
    assert pattern_label(L.names, modes) == 'u1 rate_limit 3, u2 intermittent stuck'


def test_reachable_patterns_with_the_new_modes():
    fails = [FailureSpec(0, INTERMITTENT, 1.0, 1.0, 2.0, inner=HARD_OVER, period=0.1, duty=0.5),
             FailureSpec(1, LAG, 0.3, 2.0),
             FailureSpec(0, STUCK, 0.2, 2.5)]                   # replaces the intermittent
    scn = SimpleNamespace(failures=fails, dt_ns=DT_NS, N=2)
    pats = reachable_patterns(scn)
    labels = [pattern_label(['a', 'b'], m, e) for m, e in pats]
    assert labels == ['no failure', 'a intermittent hardover',
                      'a intermittent hardover, b lag 0.3', 'a stuck, b lag 0.3',
                      'a stuck, b lag 0.3']                # the expiry at 3 s changes nothing
    assert [failed_mask(m).tolist() for m, _ in pats][1] == [True, False]


def test_build_actuator_layer_passes_the_new_fields():
    spec = FailureSpec(1, INTERMITTENT, 0.3, 0.5, 1.0, 0, RATE_LIMIT, 0.2, 0.25, True, 0)
    scn = SimpleNamespace(actuator_names=['a', 'b'], groups=[0, 0], lower=[-1, -1],
                          upper=[1, 1], dt_ns=DT_NS, failures=[spec], faults_seed=77)
    L = build_actuator_layer(scn)
    assert L.specs == [spec]
    assert (L.ev_inner[0], L.ev_pstep[0], L.ev_duty[0], L.ev_rand[0], L.ev_seed[0]) == (
        RATE_LIMIT, 20, 0.25, 1, 77)
    assert L.ev_coef[0] == 0.3 * DT
    assert L.stream.tolist() == [rng.stream_id(n) ^ rng.SALT_INTERMITTENT for n in 'ab']


def test_failure_records_carry_the_new_fields():
    L = layer(2, seed=4)
    L.schedule(FailureSpec(0, INTERMITTENT, 0.0, 0.01, 0.02, inner=LOCK_IN_PLACE, period=0.1,
                           duty=0.5, random=True))
    L.schedule(FailureSpec(1, LAG, 0.2, 0.0))
    rows = []
    for k in range(5):
        L.step(np.zeros(2))
        rows += [(k, c) for c in L.fired_events()]
    recs = failure_records(L, rows, DT_NS)
    assert [(r.step, r.actuator, r.mode, r.inner) for r in recs] == [
        (0, 'u2', 'lag', ''), (1, 'u1', 'intermittent', 'lock'), (3, 'u1', 'healthy', '')]
    lag, inter, rep = recs
    assert lag.target == inter.target == rep.target == 'actuator'
    assert lag.applied_value == 0.2 and lag.period == 0.0 and lag.duty == 0.0
    assert math.isnan(inter.applied_value)
    assert (inter.period, inter.duty, inter.random, inter.seed) == (0.1, 0.5, True, 4)
    assert rep.source == 'expired' and rep.applied_value == 0.0
