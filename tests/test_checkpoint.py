"""Checkpoints (issue 14): a node's roles' states through ftc_msgs/Checkpoint and back.

The record must be exact: a fresh set of roles restored from a packed (and
serialised) checkpoint continues bit for bit like the roles it was taken from,
with failures, sensor faults and noise in the window.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT
from ftc_ros.core.checkpoint import CheckpointError, pack, unpack
from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of
from test_system_interface import restore, snapshot, step_loop

CASES = {
    'kamali': (ROOT / 'config' / 'kamali2017.yaml',
               ['scenario.duration=0.2', 'failures.times=[0.02, 0.04]',
                'sensor_faults.signals=["y1", "y2"]', 'sensor_faults.modes=["noise", "bias"]',
                'sensor_faults.values=[0.01, 0.02]', 'sensor_faults.times=[0.0, 0.03]',
                'faults.seed=9007199254740993']),
    'cooperating_arms': (ROOT / 'config' / 'cooperating_arms.yaml',
                         ['scenario.duration=0.2', 'failures.times=[0.04]']),
}


@pytest.fixture(params=sorted(CASES), scope='module')
def case(request):
    path, sets = CASES[request.param]
    scn = load_scenario(path, sets)
    system = system_of(scn)
    system.warm_up(scn)
    return system, scn


def through_message(parts):
    """The parts after pack -> ftc_msgs/Checkpoint -> CDR bytes -> message -> unpack."""
    from ftc_msgs.msg import Checkpoint
    from rclpy.serialization import deserialize_message, serialize_message
    names, offsets, data, meta = pack(parts)
    msg = Checkpoint(step=7, node='n', names=names, offsets=offsets, data=data.tolist(),
                     meta=meta)
    back = deserialize_message(serialize_message(msg), Checkpoint)
    return unpack(back.names, back.offsets, back.data, back.meta)


def assert_same(a, b):
    assert a.keys() == b.keys()
    for part in a:
        assert a[part].keys() == b[part].keys(), part
        for key, va in a[part].items():
            vb = b[part][key]
            assert type(va) is type(vb), (part, key, type(va), type(vb))
            if isinstance(va, np.ndarray):
                assert va.dtype == vb.dtype and va.shape == vb.shape, (part, key)
                assert np.array_equal(va, vb, equal_nan=va.dtype.kind == 'f'), (part, key)
            else:
                assert va == vb, (part, key)


def test_a_restored_checkpoint_continues_bit_for_bit(case):
    system, scn = case
    roles = system.roles(scn)
    step_loop(roles, 30)
    snap = snapshot(roles)
    back = through_message(snap)
    assert_same(snap, back)
    first = step_loop(roles, 100)
    fresh = system.roles(scn)
    restore(fresh, back)
    assert np.array_equal(step_loop(fresh, 100), first)


def test_big_integers_and_specs_travel_exactly():
    parts = {'a': {'seed': np.array([2 ** 64 - 59, 3], dtype=np.uint64), 'k': 12,
                   'flag': True, 'x': 0.1, 'specs': [(1, 2, 0.5, 'y1'), (0, 1, -1.0, 'u')],
                   'ids': {3: 4, 5: 6}, 'empty': np.zeros((0, 3)), 'i8': np.int64(-5)}}
    back = through_message(parts)
    assert_same(parts, back)


@pytest.mark.parametrize('names, offsets, n, meta, what', [
    (['a/x'], [0], 1, '{"a/x": {"dtype": "<f8", "shape": [1]}}', 'offsets'),
    (['a/x'], [0, 2], 1, '{"a/x": {"dtype": "<f8", "shape": [1]}}', 'offsets'),
    (['a/x'], [0, 1], 1, '{"a/x": {"dtype": "<f8", "shape": [2]}}', 'shape'),
    (['a/x'], [0, 1], 1, '{}', 'no meta'),
    (['a/x'], [0, 1], 1, '{', 'not JSON'),
])
def test_a_garbled_checkpoint_is_refused(names, offsets, n, meta, what):
    with pytest.raises(CheckpointError, match=what):
        unpack(names, offsets, np.zeros(n), meta)
