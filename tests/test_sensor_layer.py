"""The sensor layer (issue 12): each mode against its definition on hand-computed sequences.

Expected values are written out by hand or computed here from the definition in
plain Python (``ftc_ros.core.rng.uniform`` and a Python Box-Muller), never by the
kernel under test.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from ftc_ros.core import rng
from ftc_ros.core.codes import (BIAS, DELAYED, DRIFT, DROPOUT, GARBAGE, HEALTHY, INTERMITTENT,
                                NOISE, SCALE, SLOW, STUCK)
from ftc_ros.core.sensors import (SensorHold, SensorLayer, SensorSpec, hold_invalid,
                                  sensor_step)
from ftc_ros.core.timebase import step_time

DT = 100_000_000          # 0.1 s
NAMES = ['y1', 'y2']
S1 = rng.stream_id('y1')
S2 = rng.stream_id('y2')


def layer(seed=0, capacity=16, names=NAMES):
    return SensorLayer(names, 'y', DT, seed=seed, capacity=capacity)


def y2_of(k):
    """The second signal's true value: not exactly representable, so bit checks mean it."""
    return 1.0 / 3.0 + 0.1 * k


def run(L, col0, col1=None):
    """Step L over the true sequences; (measured rows, valid rows) as arrays."""
    col0 = [float(v) for v in col0]
    col1 = [y2_of(k) for k in range(len(col0))] if col1 is None else col1
    outs, valids = [], []
    for a, b in zip(col0, col1):
        outs.append(L.step_vector(np.array([a, b])).copy())
        valids.append(L.valid.copy())
    return np.array(outs), np.array(valids)


def same_bits(a, b):
    return np.asarray(a, dtype=float).tobytes() == np.asarray(b, dtype=float).tobytes()


def py_normal(seed, stream, k):
    u1 = 1.0 - rng.uniform(seed, stream, 2 * k)
    u2 = rng.uniform(seed, stream, 2 * k + 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def py_on_random(k, k0, p, duty, seed, stream):
    return k >= k0 and rng.uniform(seed, stream, (k - k0) // p) < duty


# -- one mode each ---------------------------------------------------------------------------

def test_bias():
    L = layer()
    L.schedule(SensorSpec(0, BIAS, 0.5, start_time=0.3))
    out, valid = run(L, [1, 2, 3, 4, 5, 6, 7])
    assert list(out[:, 0]) == [1.0, 2.0, 3.0, 4.5, 5.5, 6.5, 7.5]
    assert same_bits(out[:, 1], [y2_of(k) for k in range(7)])
    assert valid.all()


def test_drift():
    L = layer()
    L.schedule(SensorSpec(0, DRIFT, 2.0, start_time=0.2))
    z = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    out, _ = run(L, z)
    exp = [1.0, 1.0] + [1.0 + 2.0 * (step_time(k, DT) - step_time(2, DT)) for k in range(2, 6)]
    assert same_bits(out[:, 0], exp)
    assert out[:, 0] == pytest.approx([1.0, 1.0, 1.0, 1.2, 1.4, 1.6], abs=1e-12)


def test_drift_counts_from_the_step_it_took_effect_when_scheduled_late():
    L = layer()
    run(L, [0, 0, 0, 0])                     # k = 0..3 run
    L.schedule(SensorSpec(0, DRIFT, 1.0, start_time=0.1))   # due at k = 1, runs from k = 4
    out, _ = run(L, [0, 0, 0])
    assert same_bits(out[:, 0], [step_time(k, DT) - step_time(4, DT) for k in (4, 5, 6)])


def test_scale():
    L = layer()
    L.schedule(SensorSpec(1, SCALE, 3.0, start_time=0.1))
    out, _ = run(L, [5, 5, 5], [1.0, 2.0, -4.0])
    assert list(out[:, 1]) == [1.0, 6.0, -12.0]
    assert list(out[:, 0]) == [5.0, 5.0, 5.0]


def test_stuck_holds_the_chain_input_of_its_first_step():
    L = layer()
    L.schedule(SensorSpec(0, STUCK, 99.0, start_time=0.2))      # value unused
    out, _ = run(L, [1, 2, 3, 4, 5])
    assert list(out[:, 0]) == [1.0, 2.0, 3.0, 3.0, 3.0]
    L = layer()
    L.schedule(SensorSpec(0, BIAS, 10.0, start_time=0.0))
    L.schedule(SensorSpec(0, STUCK, start_time=0.2))
    L.schedule(SensorSpec(0, BIAS, 1.0, start_time=0.3))
    out, _ = run(L, [1, 2, 3, 4, 5])
    assert list(out[:, 0]) == [11.0, 12.0, 13.0, 14.0, 14.0]


def test_noise_exact_draws():
    L = layer(seed=42)
    L.schedule(SensorSpec(0, NOISE, 0.5, start_time=0.2))
    z = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    out, _ = run(L, z)
    exp = [z[k] if k < 2 else z[k] + 0.5 * py_normal(42, S1 ^ rng.SALT_NOISE, k)
           for k in range(8)]
    assert same_bits(out[:, 0], exp)
    assert not same_bits(out[2:, 0], z[2:])
    # an event's own seed wins over the layer's
    L = layer(seed=42)
    L.schedule(SensorSpec(0, NOISE, 0.5, seed=7))
    out, _ = run(L, z)
    assert same_bits(out[:, 0], [z[k] + 0.5 * py_normal(7, S1 ^ rng.SALT_NOISE, k)
                                 for k in range(8)])


def test_noise_statistics():
    L = layer(seed=3)
    L.schedule(SensorSpec(1, NOISE, 0.5))
    z = np.zeros(2)
    vals = np.array([L.step_vector(z)[1] for _ in range(20000)])
    assert abs(vals.mean()) < 0.02
    assert abs(vals.std() - 0.5) < 0.02


def test_garbage():
    L = layer(seed=5)
    L.schedule(SensorSpec(0, GARBAGE, -2.0, start_time=0.1, value2=3.0))
    z = [float(k) for k in range(2000)]
    out, _ = run(L, z)
    exp = [z[0]] + [-2.0 + 5.0 * rng.uniform(5, S1 ^ rng.SALT_GARBAGE, k) for k in range(1, 2000)]
    assert same_bits(out[:, 0], exp)
    g = out[1:, 0]
    assert g.min() >= -2.0 and g.max() < 3.0
    assert g.min() < -1.9 and g.max() > 2.9


def test_delayed_one_step():
    L = layer()
    L.schedule(SensorSpec(0, DELAYED, 1.0, start_time=0.2))
    out, _ = run(L, [1, 2, 3, 4, 5, 6])
    assert list(out[:, 0]) == [1.0, 2.0, 3.0, 3.0, 4.0, 5.0]


def test_delayed_three_steps_before_the_ring_fills():
    L = layer()
    L.schedule(SensorSpec(0, DELAYED, 3.0, start_time=0.1))
    out, _ = run(L, [1, 2, 3, 4, 5, 6, 7, 8])
    assert list(out[:, 0]) == [1.0, 2.0, 2.0, 2.0, 2.0, 3.0, 4.0, 5.0]


def test_slow():
    L = layer()
    L.schedule(SensorSpec(0, SLOW, 3.0, start_time=0.1))
    out, _ = run(L, [1, 2, 3, 4, 5, 6, 7, 8])
    assert list(out[:, 0]) == [1.0, 2.0, 2.0, 2.0, 5.0, 5.0, 5.0, 8.0]
    L = layer()
    L.schedule(SensorSpec(0, SLOW, 1.0))
    out, _ = run(L, [1, 2, 3])
    assert list(out[:, 0]) == [1.0, 2.0, 3.0]


def test_dropout():
    L = layer()
    L.schedule(SensorSpec(0, DROPOUT, start_time=0.2, duration=0.3))
    out, valid = run(L, [1, 2, 3, 4, 5, 6, 7])
    assert list(valid[:, 0]) == [True, True, False, False, False, True, True]
    assert valid[:, 1].all()
    assert np.isnan(out[2:5, 0]).all()
    assert list(out[[0, 1, 5, 6], 0]) == [1.0, 2.0, 6.0, 7.0]
    # whatever follows the dropout in the chain, the entry reads NaN while invalid
    L = layer()
    L.schedule(SensorSpec(0, DROPOUT, start_time=0.1, duration=0.1))
    L.schedule(SensorSpec(0, GARBAGE, 1.0, value2=2.0))
    out, valid = run(L, [1, 2, 3])
    assert list(valid[:, 0]) == [True, False, True]
    assert np.isnan(out[1, 0]) and 1.0 <= out[0, 0] < 2.0 and 1.0 <= out[2, 0] < 2.0


# -- intermittent ----------------------------------------------------------------------------

def test_intermittent_periodic_bias():
    L = layer()
    L.schedule(SensorSpec(0, INTERMITTENT, 10.0, start_time=0.1, inner=BIAS, period=0.4,
                          duty=0.5))
    out, _ = run(L, [0] * 11)
    # on for 2 of every 4 steps from k = 1
    assert list(out[:, 0]) == [0, 10, 10, 0, 0, 10, 10, 0, 0, 10, 10]
    L = layer()
    L.schedule(SensorSpec(1, INTERMITTENT, inner=DROPOUT, period=0.3, duty=0.34))
    _, valid = run(L, [0] * 7)
    # ceil(0.34 * 3) = 2 of every 3 steps on
    assert list(valid[:, 1]) == [False, False, True, False, False, True, False]
    assert valid[:, 0].all()


def test_intermittent_stateful_inner_modes_keep_running_when_off():
    z = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
    # on at k = 0, 1 | off 2, 3 | on 4, 5 | off 6, 7 | on 8, 9
    kw = dict(start_time=0.0, period=0.4, duty=0.5)
    L = layer()
    L.schedule(SensorSpec(0, INTERMITTENT, inner=STUCK, **kw))
    out, _ = run(L, z)
    assert list(out[:, 0]) == [1, 1, 3, 4, 5, 5, 7, 8, 9, 9]
    L = layer()
    L.schedule(SensorSpec(0, INTERMITTENT, 2.0, inner=DELAYED, **kw))
    out, _ = run(L, z)
    assert list(out[:, 0]) == [1, 1, 3, 4, 3, 4, 7, 8, 7, 8]
    L = layer()
    L.schedule(SensorSpec(0, INTERMITTENT, 3.0, inner=SLOW, **kw))
    out, _ = run(L, z)
    # samples at k = 0, 3, 6, 9 (taken while off too)
    assert list(out[:, 0]) == [1, 1, 3, 4, 4, 4, 7, 8, 7, 10]
    L = layer()
    L.schedule(SensorSpec(0, INTERMITTENT, 1.0, inner=DRIFT, **kw))
    out, _ = run(L, [0.0] * 10)
    on = [1, 1, 0, 0, 1, 1, 0, 0, 1, 1]
    assert same_bits(out[:, 0], [step_time(k, DT) - 0.0 if on[k] else 0.0 for k in range(10)])


def test_intermittent_random():
    def pattern(seed, ev_seed=0, n=4000):
        L = layer(seed=seed)
        L.schedule(SensorSpec(0, INTERMITTENT, inner=DROPOUT, start_time=0.2, period=0.5,
                              duty=0.3, random=True, seed=ev_seed))
        _, valid = run(L, [0.0] * n)
        return ~valid[:, 0]

    a = pattern(11)
    exp = [py_on_random(k, 2, 5, 0.3, 11, S1 ^ rng.SALT_INTERMITTENT) for k in range(4000)]
    assert list(a) == exp
    assert np.array_equal(a, pattern(11))
    assert np.array_equal(pattern(0, ev_seed=11), a)
    b = pattern(12)
    assert not np.array_equal(a, b)
    # whole periods of 5 steps, on with probability 0.3
    per = a[2:2 + 5 * 799].reshape(799, 5)
    assert (per.all(axis=1) | ~per.any(axis=1)).all()
    assert abs(per[:, 0].mean() - 0.3) < 0.05


# -- composition -----------------------------------------------------------------------------

def test_stacking_in_event_index_order():
    L = layer(seed=9)
    L.schedule(SensorSpec(0, NOISE, 0.2, start_time=0.0))
    L.schedule(SensorSpec(0, BIAS, 5.0, start_time=0.3))
    z = [1.5 * k for k in range(6)]
    out, _ = run(L, z)
    exp = []
    for k in range(6):
        v = z[k] + 0.2 * py_normal(9, S1 ^ rng.SALT_NOISE, k)
        exp.append(v + 5.0 if k >= 3 else v)
    assert same_bits(out[:, 0], exp)
    L = layer()
    L.schedule(SensorSpec(0, SCALE, 2.0))
    L.schedule(SensorSpec(0, BIAS, 1.0))
    L.schedule(SensorSpec(1, BIAS, 1.0))
    L.schedule(SensorSpec(1, SCALE, 2.0))
    out, _ = run(L, [3.0], [3.0])
    assert list(out[0]) == [7.0, 8.0]


def test_finite_duration_healthy_repair_and_fired_list():
    L = layer()
    e0 = L.schedule(SensorSpec(0, BIAS, 1.0, start_time=0.2, duration=0.3))   # k 2..4
    e1 = L.schedule(SensorSpec(0, SCALE, 2.0, start_time=0.5))                 # k 5..
    e2 = L.schedule(SensorSpec(1, BIAS, 100.0, start_time=0.1))                # k 1..
    e3 = L.schedule(SensorSpec(0, HEALTHY, start_time=0.8))                    # k 8
    assert (e0, e1, e2, e3) == (0, 1, 2, 3)
    fired, outs = [], []
    for k in range(10):
        outs.append(L.step_vector(np.array([1.0, 0.0])).copy())
        fired.append(L.fired_events())
        if k == 6:
            assert [e for e, _ in L.active()] == [1, 2]
            assert L.active()[0][1].mode == SCALE
    assert fired == [[], [2], [0], [], [], [-1, 1], [], [], [3], []]
    assert [o[0] for o in outs] == [1, 1, 2, 2, 2, 2, 2, 2, 1, 1]
    assert [o[1] for o in outs] == [0] + [100] * 9     # the repair is of y1 only
    assert [e for e, _ in L.active()] == [2]


def test_healthy_repairs_every_active_event_and_later_ones_still_apply():
    L = layer()
    L.schedule(SensorSpec(0, BIAS, 1.0))
    L.schedule(SensorSpec(0, DELAYED, 2.0))
    L.schedule(SensorSpec(0, SCALE, 3.0, start_time=0.2))
    L.schedule(SensorSpec(0, HEALTHY, start_time=0.2))
    L.schedule(SensorSpec(0, BIAS, 0.5, start_time=0.2))
    out, _ = run(L, [10, 20, 30, 40])
    assert list(out[:, 0]) == [11.0, 11.0, 30.5, 40.5]
    assert L.fired_events() == []


def test_zero_step_event():
    L = layer()
    L.schedule(SensorSpec(0, BIAS, 1.0, start_time=0.15, duration=0.01))   # k 2 .. 2
    fired = []
    for k in range(4):
        assert list(L.step_vector(np.zeros(2))) == [0.0, 0.0]
        fired.append(L.fired_events())
    assert fired == [[], [], [0], []] and L.active() == []


def test_untouched_entries_pass_bit_for_bit():
    L = layer(seed=1, names=['a', 'b', 'c'])
    L.schedule(SensorSpec(1, NOISE, 1.0))
    L.schedule(SensorSpec(1, DELAYED, 2.0))
    L.schedule(SensorSpec(1, DROPOUT, start_time=0.1))
    specials = [-0.0, np.nan, np.inf, 5e-324, 1.0 / 3.0]
    for v in specials:
        z = np.array([v, 1.0, -v])
        out = L.step_vector(z)
        assert out[0:1].tobytes() == z[0:1].tobytes() and out[2:].tobytes() == z[2:].tobytes()
    E = SensorLayer(['a'], 'x', DT)
    z = np.array([-0.0])
    assert E.step_vector(z).tobytes() == z.tobytes()


def test_draws_do_not_depend_on_schedule_order_or_other_signals():
    z = [0.0] * 50

    def y1_of(specs, seed=4):
        L = layer(seed=seed)
        for s in specs:
            L.schedule(s)
        return run(L, z, [0.0] * 50)[0][:, 0]

    noise = SensorSpec(0, NOISE, 1.0, start_time=0.5, duration=2.0)     # k 5 .. 24
    garb = SensorSpec(0, GARBAGE, -1.0, start_time=3.0, value2=1.0)
    others = [SensorSpec(1, NOISE, 1.0), SensorSpec(1, GARBAGE, 0.0, value2=9.0),
              SensorSpec(1, INTERMITTENT, 2.0, inner=NOISE, period=0.2, duty=0.5,
                         random=True)]
    base = y1_of([noise, garb])
    exp = ([0.0] * 5 + [py_normal(4, S1 ^ rng.SALT_NOISE, k) for k in range(5, 25)]
           + [0.0] * 5 + [-1.0 + 2.0 * rng.uniform(4, S1 ^ rng.SALT_GARBAGE, k)
                          for k in range(30, 50)])
    assert same_bits(base, exp)
    assert same_bits(base, y1_of([garb, noise]))
    assert same_bits(base, y1_of(others[:2] + [garb] + others[2:] + [noise]))
    assert same_bits(base[:30], y1_of([noise])[:30])


# -- checkpoints, the consumer, the API ------------------------------------------------------

def _busy_layer(capacity=2):
    L = layer(seed=21, capacity=capacity)
    L.schedule(SensorSpec(0, NOISE, 0.3))
    L.schedule(SensorSpec(0, DELAYED, 4.0, start_time=0.5))
    L.schedule(SensorSpec(1, INTERMITTENT, inner=STUCK, start_time=0.2, period=0.3, duty=0.5,
                          random=True))
    L.schedule(SensorSpec(1, SLOW, 3.0, start_time=0.4, duration=2.0))
    L.schedule(SensorSpec(0, DRIFT, 0.1, start_time=1.0))
    L.schedule(SensorSpec(1, INTERMITTENT, inner=DROPOUT, start_time=0.7, period=0.5,
                          duty=0.4))
    return L


def _seq(k0, n):
    return [math.sin(0.3 * k) for k in range(k0, k0 + n)], [math.cos(0.7 * k) for k in
                                                            range(k0, k0 + n)]


def test_checkpoint_round_trip_continues_with_the_same_bits():
    ref = _busy_layer()
    a0, b0 = _seq(0, 80)
    whole, whole_valid = run(ref, a0, b0)

    L = _busy_layer()
    run(L, a0[:33], b0[:33])
    st = L.get_state()
    assert st['k'] == 33 and st['n_ev'] == 6

    M = layer(seed=21)                      # a fresh layer, no events of its own
    M.set_state(st)
    rest, rest_valid = run(M, a0[33:], b0[33:])
    assert same_bits(rest, whole[33:]) and np.array_equal(rest_valid, whole_valid[33:])
    assert not np.isnan(whole[33:, 0]).any() and (~whole_valid[33:, 1]).any()
    assert [s.mode for s in M.specs] == [s.mode for s in ref.specs]

    L.set_state(st)                         # rewinding the same layer
    again, _ = run(L, a0[33:], b0[33:])
    assert same_bits(again, whole[33:])
    # the checkpoint is a copy: running on did not change it
    M.set_state(st)
    assert M.k == 33
    again, _ = run(M, a0[33:], b0[33:])
    assert same_bits(again, whole[33:])


def test_checkpoint_mid_delay_ring():
    L = layer()
    L.schedule(SensorSpec(0, DELAYED, 3.0))
    run(L, [1, 2])
    st = L.get_state()
    M = layer()
    M.set_state(st)
    out, _ = run(M, [3, 4, 5, 6])
    assert list(out[:, 0]) == [1.0, 1.0, 2.0, 3.0]


def test_tables_and_ring_pool_grow():
    L = layer(capacity=1)
    for j in range(5):
        L.schedule(SensorSpec(j % 2, DELAYED, 10.0, start_time=0.1 * j))
    assert L.n_ev == 5 and L.ev_k.shape[0] >= 5 and L.ring.shape[0] >= 50
    z = [float(v) for v in range(1, 41)]
    out, _ = run(L, z, z)

    def delay(seq, n, k0):          # the definition, from step k0 on
        return [seq[k] if k < k0 else seq[max(k - n, k0)] for k in range(len(seq))]

    y1 = delay(delay(delay(z, 10, 0), 10, 2), 10, 4)
    y2 = delay(delay(z, 10, 1), 10, 3)
    assert list(out[:, 0]) == y1 and list(out[:, 1]) == y2
    assert y1[35] == 6.0 and y2[35] == 16.0
    L2 = layer()
    L2.schedule(SensorSpec(0, DELAYED, 30.0))
    assert list(L2.step_vector(np.array([7.0, 0.0]))) == [7.0, 0.0]


def test_sensor_hold():
    H = SensorHold(2)
    z = np.array([1.0, np.nan])
    assert list(H.apply(z, np.array([True, False]))) == [1.0, 0.0] and H.held == 1
    z = np.array([np.nan, 5.0])
    H.apply(z, [False, True])
    assert list(z) == [1.0, 5.0] and H.held == 2
    st = H.get_state()
    z = np.array([np.nan, np.nan])
    H.apply(z, [False, False])
    assert list(z) == [1.0, 5.0] and H.held == 4
    H2 = SensorHold(2)
    H2.set_state(st)
    assert H2.held == 2 and list(H2.last) == [1.0, 5.0]
    last, count = np.array([3.0]), np.zeros(1, dtype=np.int64)
    z = np.array([9.0])
    hold_invalid(z, np.array([False]), last, count)
    assert z[0] == 3.0 and count[0] == 1


def test_layer_with_hold_reads_last_valid_value():
    L = layer()
    L.schedule(SensorSpec(0, DROPOUT, start_time=0.2, duration=0.2))
    H = SensorHold(2)
    seen = []
    for k in range(6):
        zm = L.step_vector(np.array([float(k), 0.0]))
        seen.append(H.apply(zm, L.valid)[0])
    assert seen == [0.0, 1.0, 1.0, 1.0, 4.0, 5.0] and H.held == 2


def test_role_step_and_kernel_fast_path():
    L = SensorLayer(['y1', 'y2'], 'y', DT)
    L.schedule(SensorSpec(1, BIAS, 1.0))
    x, y, yd = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0]), np.empty(0)
    xm, ym, ydm = L.step(x, y, yd)
    assert list(xm) == [1, 2, 3] and list(ym) == [4, 6] and ydm.shape == (0,)
    assert xm is not x and ydm is not yd and list(y) == [4, 5]
    assert L.k == 1 and L.valid.all()
    X = SensorLayer(['x1', 'x2', 'x3'], 'x', DT)
    X.schedule(SensorSpec(2, DROPOUT))
    xm, ym, _ = X.step(x, y, yd)
    assert list(xm[:2]) == [1, 2] and np.isnan(xm[2]) and list(ym) == [4, 5]
    assert list(X.valid) == [True, True, False]
    E = SensorLayer(['y1', 'y2'], 'y', DT)
    out, valid = np.full(2, 7.0), np.zeros(2, dtype=np.bool_)
    assert sensor_step(0, DT, np.array([1.5, 2.5]), out, valid, E.bundle, 0) == 0
    assert list(out) == [1.5, 2.5] and valid.all()


def test_index_of_and_schedule_errors():
    L = layer()
    assert L.index_of('y2') == 1
    with pytest.raises(ValueError, match=r"^sensor: expected one of y1, y2, found 'y3'$"):
        L.index_of('y3')
    assert L.schedule(SensorSpec('y2', BIAS, 1.0)) == 0 and L.ev_sig[0] == 1
    with pytest.raises(ValueError, match='delayed: expected a value >= 1'):
        L.schedule(SensorSpec(0, DELAYED, 0.0))
    with pytest.raises(ValueError, match='intermittent inner mode'):
        L.schedule(SensorSpec(0, INTERMITTENT, inner=HEALTHY))
    with pytest.raises(ValueError, match='sensor mode'):
        L.schedule(SensorSpec(0, 2))            # lock-in-place is an actuator mode
    with pytest.raises(ValueError, match='sensor index'):
        L.schedule(SensorSpec(2, BIAS))
    with pytest.raises(ValueError, match='garbage'):
        L.schedule(SensorSpec(0, GARBAGE, 1.0, value2=0.0))
    with pytest.raises(ValueError, match='sensed'):
        SensorLayer(NAMES, 'u', DT)
    assert L.n_ev == 1


def test_full_range_seed_and_spec_stored_with_its_index():
    seed = (1 << 64) - 1
    L = layer(seed=seed)
    spec = SensorSpec('y2', GARBAGE, 0.0, value2=1.0)
    L.schedule(spec)
    L.schedule(SensorSpec(0, NOISE, 1.0, seed=(1 << 63) + 5))
    out, _ = run(L, [0.0] * 4, [0.0] * 4)
    assert same_bits(out[:, 1], [rng.uniform(seed, S2 ^ rng.SALT_GARBAGE, k) for k in range(4)])
    assert same_bits(out[:, 0], [py_normal((1 << 63) + 5, S1 ^ rng.SALT_NOISE, k)
                                 for k in range(4)])
    assert L.specs[0].signal == 1 and spec.signal == 'y2'
    with pytest.raises(ValueError, match='y: expected 2 entries'):
        L.step_vector(np.zeros(3))
