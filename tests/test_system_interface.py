"""The System interface of every registered system: roles, named signals, state round trip.

For each system with a shipped scenario: the roles the registry builds step the
closed loop one period at a time; ``get_state`` after some steps and
``set_state`` later make the loop continue with the very same bits (what a
checkpoint of a respawned node needs), failure events included; the signal
sizes the system declares are the sizes its roles produce.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT
from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of

#: (scenario file, overrides putting failures inside the short window)
CASES = {
    'kamali': (ROOT / 'config' / 'kamali2017.yaml',
               ['scenario.duration=0.2', 'failures.times=[0.02, 0.04]']),
    'cooperating_arms': (ROOT / 'config' / 'cooperating_arms.yaml',
                         ['scenario.duration=0.2', 'failures.times=[0.04]']),
}


def step_loop(roles, steps):
    """Run the closed loop of the roles for ``steps`` periods; (x, v, u) rows."""
    out = []
    for _ in range(steps):
        r = roles.reference.step()
        x, y, y_dot = roles.sensors.step(*roles.plant.state())
        v, _ = roles.controller.step(x, y, y_dot, *r)
        u = roles.actuators.step(v)
        assert roles.plant.step(u) == 0
        out.append(np.concatenate([x, v, u]))
    return np.array(out)


def snapshot(roles):
    """get_state of every role."""
    return {name: getattr(roles, name).get_state()
            for name in ('plant', 'actuators', 'reference', 'controller', 'sensors')}


def restore(roles, snap):
    """set_state of every role."""
    for name, st in snap.items():
        getattr(roles, name).set_state(st)


@pytest.fixture(params=sorted(CASES), scope='module')
def case(request):
    """(system, scenario) of one shipped system."""
    path, sets = CASES[request.param]
    scn = load_scenario(path, sets)
    system = system_of(scn)
    assert system.name == request.param
    system.warm_up(scn)
    return system, scn


def test_roles_produce_the_declared_signal_sizes(case):
    system, scn = case
    roles = system.roles(scn)
    sizes = system.signal_sizes(scn)
    x, y, y_dot = roles.plant.state()
    r, ym, ymd, ymdd = roles.reference.step()
    assert (len(x), len(y), len(y_dot)) == (sizes['x'], sizes['y'], sizes['y_dot'])
    assert (len(r), len(ym), len(ymd), len(ymdd)) == (sizes['r'], sizes['y_m'], sizes['y_m_dot'],
                                                      sizes['y_m_ddot'])
    names = system.signal_names(scn)
    assert len(names['x']) == sizes['x'] and len(names['y']) == sizes['y']
    assert names['u'] == list(scn.actuator_names)
    v, e = roles.controller.step(x, y, y_dot, r, ym, ymd, ymdd)
    assert len(v) == len(scn.actuator_names) and len(e) == sizes['y']
    for role in (roles.plant, roles.reference, roles.controller):
        assert role.inputs is not None and role.outputs
    assert len(roles.controller.estimate_norms()) == len(roles.controller.estimate_names)


def test_get_state_set_state_continues_bit_identically(case):
    system, scn = case
    roles = system.roles(scn)
    step_loop(roles, 30)                       # before the first failure (step 40)
    snap = snapshot(roles)
    first = step_loop(roles, 100)              # through the failures
    restore(roles, snap)
    again = step_loop(roles, 100)
    assert np.array_equal(first, again)
    # and a fresh set of roles, restored from the snapshot, continues the same way
    fresh = system.roles(scn)
    restore(fresh, snap)
    assert np.array_equal(step_loop(fresh, 100), first)
    assert fresh.actuators.fired_events() == roles.actuators.fired_events()


def test_the_state_round_trip_is_not_vacuous(case):
    """Without set_state the continuation differs (the estimates and the state moved on)."""
    system, scn = case
    roles = system.roles(scn)
    step_loop(roles, 30)
    first = step_loop(roles, 100)
    second = step_loop(roles, 100)
    assert not np.array_equal(first, second)
