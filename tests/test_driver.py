"""The reactive nodes' step protocol (ftc_ros.nodes.driver.StepSync), without ROS."""
from __future__ import annotations

import pytest

from ftc_ros.nodes.driver import JUMP, READY, RESEND, STALE, WAIT, StepSync


def test_lockstep_waits_for_every_input_of_the_step_in_any_order():
    s = StepSync('lockstep', ('state', 'reference'), trigger='state')
    # references run ahead of the plant (a window): held until their step comes
    assert s.offer('reference', 0, 'r0', 0) == (WAIT, None)
    assert s.offer('reference', 1, 'r1', 0) == (WAIT, None)
    assert s.offer('state', 0, 'x0', 0) == (READY, {'state': 'x0', 'reference': 'r0',
                                                    'step': 0})
    # state first, reference later
    assert s.offer('state', 1, 'x1', 1) == (READY, {'state': 'x1', 'reference': 'r1',
                                                    'step': 1})
    assert s.offer('state', 2, 'x2', 2) == (WAIT, None)
    assert s.offer('reference', 2, 'r2', 2)[0] == READY


def test_lockstep_resend_gets_the_cached_answer_and_a_jump_is_an_error():
    s = StepSync('lockstep', ('command',), trigger='command')
    assert s.offer('command', 0, 'v0', 0)[0] == READY
    s.sent(0, 'u0')
    sent = []
    assert s.offer('command', 0, 'v0', 1) == (RESEND, None)
    assert s.answer_resend(0, sent.append) and sent == ['u0']
    assert s.offer('command', 3, 'v3', 1) == (JUMP, None)
    # a resent input of a step already done changes nothing
    s2 = StepSync('lockstep', ('state', 'reference'), trigger='state')
    assert s2.offer('reference', 0, 'r0', 1) == (WAIT, None)
    assert s2.held['reference'] == {}


def test_the_resend_cache_keeps_the_last_steps_only():
    s = StepSync('lockstep', ('command',), trigger='command', keep=3)
    for k in range(6):
        s.sent(k, f'u{k}')
    assert s.cached(5) == 'u5' and s.cached(3) == 'u3' and s.cached(2) is None
    assert not s.answer_resend(0, lambda m: None)


def test_realtime_drops_stale_triggers_and_holds_the_newest_other_input():
    s = StepSync('realtime', ('state', 'reference'), trigger='state')
    assert s.offer('state', 0, 'x0', 0) == (WAIT, None)          # no reference yet
    s.offer('reference', 1, 'r1', 0)
    s.offer('reference', 2, 'r2', 0)
    # the reference of the state's own step when it came, else the newest (zero-order hold)
    assert s.offer('state', 1, 'x1', 0)[1]['reference'] == 'r1'
    assert s.offer('state', 5, 'x5', 2)[1] == {'state': 'x5', 'reference': 'r2', 'step': 5}
    assert s.offer('state', 4, 'x4', 6) == (STALE, None)


def test_realtime_late_take_uses_a_late_input_as_the_newest():
    s = StepSync('realtime', ('applied',), trigger='applied', late='take')
    assert s.offer('applied', 3, 'u3', 5) == (READY, {'applied': 'u3', 'step': 3})
    lock = StepSync('lockstep', ('applied',), trigger='applied', late='take')
    assert lock.offer('applied', 3, 'u3', 5) == (RESEND, None)     # lockstep: never


def test_bad_arguments_are_refused_by_name():
    with pytest.raises(ValueError, match='graph.mode'):
        StepSync('fast', ('a',), 'a')
    with pytest.raises(ValueError, match='trigger'):
        StepSync('lockstep', ('a',), 'b')
    with pytest.raises(ValueError, match='late'):
        StepSync('lockstep', ('a',), 'a', late='maybe')


def test_realtime_inputs_far_ahead_of_a_lagging_trigger_are_kept():
    """A plant lagging behind the reference's wall clock still finds its step's reference.

    (A trim relative to the newest reference once dropped them all.)
    """
    s = StepSync('realtime', ('state', 'reference'), trigger='state', keep=40)
    for j in range(0, 120):                 # 120 references out, the plant still at 0..
        s.offer('reference', j, f'r{j}', 0)
    for k in range(0, 60):
        verdict, got = s.offer('state', k, f'x{k}', k)
        assert verdict == READY and got['reference'] == f'r{k}', (k, got)
    # a lost reference: the newest one before the step is used, never one ahead of it
    s = StepSync('realtime', ('state', 'reference'), trigger='state', keep=4)
    for j in (0, 1, 2, 5, 6):
        s.offer('reference', j, f'r{j}', 0)
    assert s.offer('state', 3, 'x3', 0)[1]['reference'] == 'r2'
    assert s.offer('state', 4, 'x4', 4)[1]['reference'] == 'r2'
    assert s.offer('state', 5, 'x5', 5)[1]['reference'] == 'r5'


def test_finite_vector_refuses_exactly_the_bad_fields():
    import array
    import math

    from ftc_ros.nodes.common import finite_vector
    ok = finite_vector(array.array('d', [1.0, -2.5, 0.0]), 3)
    assert ok is not None and ok.tolist() == [1.0, -2.5, 0.0]
    # finite entries whose sum overflows are still finite entries
    assert finite_vector(array.array('d', [1e308, 1e308]), 2) is not None
    for bad in ([math.nan, 1.0], [1.0, math.inf], [-math.inf, math.inf], [1e308, math.inf]):
        assert finite_vector(array.array('d', bad), 2) is None, bad
    assert finite_vector(array.array('d', [1.0, 2.0]), 3) is None
    assert finite_vector([], 0) is not None
