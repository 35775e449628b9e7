"""The outside example system (examples/ftc_example_system): registry, offline, graph, report.

The package registers itself through the entry-point group ``ftc_ros.systems``;
``./dev setup`` installs it (editable) into .venv. Without that install every
test here is skipped with the reason; after it none is.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata

import numpy as np
import pytest

from conftest import ROOT

EXAMPLE = ROOT / 'examples' / 'ftc_example_system'
SCENARIO = EXAMPLE / 'scenario.yaml'
NAME = 'example_mrac'

#: the lockstep graph run: 4 s at dt = 2 ms, one loss of effectiveness at 2 s (by service)
ONE_FAILURE = ['failures.actuators=[u12]', 'failures.modes=[loe]', 'failures.values=[0.3]',
               'failures.durations=[0.0]']
LOCKSTEP_SETS = ['scenario.duration=4.0', 'scenario.dt=0.002', 'failures.times=[2.0]',
                 *ONE_FAILURE]
#: realtime at 100 Hz (five processes on two cores came late for up to a third of the 200 Hz
#: periods here; 1 of 6 runs at 200 Hz failed); gains low enough for dt = 10 ms (Gamma dt
#: |P B_z| well under 1; offline peak 0.10 as at 5 ms)
REALTIME_SETS = ['scenario.duration=6.0', 'scenario.dt=0.01', 'failures.times=[2.0]',
                 'controller.gamma_x=60.0', 'controller.gamma_r=60.0', *ONE_FAILURE]


def _installed() -> bool:
    return any(ep.name == NAME for ep in metadata.entry_points(group='ftc_ros.systems'))


NOT_INSTALLED = ('examples/ftc_example_system is not installed (no ftc_ros.systems entry '
                 'point example_mrac): run ./dev setup')


def ftc_ros(*args, timeout=600):
    """Run the ftc-ros command line in a child process."""
    cmd = [sys.executable, '-m', 'ftc_ros.cli', *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ))


def sets_args(sets):
    """--set KEY=VALUE arguments."""
    return [a for s in sets for a in ('--set', s)]


def own_domain_id(tag: str) -> int:
    """A ROS_DOMAIN_ID for a module fixture (the domain_id fixture is per test)."""
    return 1 + (abs(hash(f'{__name__}:{tag}')) + os.getpid()) % 100


@pytest.fixture(scope='module')
def system():
    """The System object, found through the registry (skips without the install)."""
    if not _installed():
        pytest.skip(NOT_INSTALLED)
    from ftc_ros.systems import system_named
    return system_named(NAME)


@pytest.fixture(scope='module')
def scn(system):
    """The example scenario, its kernels compiled (or loaded from numba's cache) once."""
    from ftc_ros.scenario import load_scenario
    s = load_scenario(SCENARIO)
    for kind in ('adaptive', 'fixed'):
        system.warm_up(s, kind=kind)
    system.run_offline(s, duration=0.01)        # the block kernel
    return s


@pytest.fixture(scope='module')
def offline(system, scn):
    """Adaptive and fixed-gain runs of the example scenario."""
    return system.run_offline(scn), system.run_offline(scn, kind='fixed')


def first_difference(a, b):
    """Index of the first row where a and b differ (bitwise), or None."""
    neq = np.flatnonzero(np.any(a != b, axis=1))
    return int(neq[0]) if neq.size else None


def assert_bit_identical(a, b, dt, names=('y', 'u', 'e', 'v', 'x')):
    """The named series of two runs equal at every step; else the first step differing."""
    for name in names:
        k = first_difference(getattr(a, name), getattr(b, name))
        assert k is None, f'{name} differs first at step {k} (t = {k * dt} s)'


# -- (a) the registry -----------------------------------------------------------------------

def test_registry_finds_the_example_through_its_entry_point():
    if not _installed():
        pytest.skip(NOT_INSTALLED)
    from ftc_ros.systems import BUILTIN, registered, system_named
    assert NAME not in BUILTIN
    assert registered()[NAME] == 'ftc_example_system:SYSTEM'
    sysm = system_named(NAME)
    assert sysm.name == NAME and sysm.baselines == {'fixed': 'fixed gains'}
    # the kernel cache key covers the outside package's sources
    from ftc_ros.systems import source_roots
    assert any((r / 'kernels.py').exists() for r in source_roots() if r.is_dir())


def test_scenario_object_has_what_the_interface_names(scn):
    for attr in ('file', 'params', 'name', 'dt', 'dt_ns', 'duration', 'kind', 'actuator_names',
                 'groups', 'lower', 'upper', 'failures', 'recovery_threshold', 'baselines',
                 'state_names', 'output_names', 'system'):
        assert hasattr(scn, attr), attr
    assert scn.system == NAME
    shorter = scn.with_params({'scenario.duration': 2.0})
    assert shorter.duration == 2.0 and scn.duration == 30.0


# -- (b) offline ----------------------------------------------------------------------------

def test_sensor_faults_are_refused_for_a_system_without_a_sensor_layer(scn):
    """A sensor-fault schedule the example's scenario class cannot apply is refused.

    It has no SensorFaults mixin, so its sensor layer is the identity: refused at load,
    naming the key, rather than ignored.
    """
    from ftc_ros.scenario import ScenarioError, load_scenario
    with pytest.raises(ScenarioError, match='sensor_faults.signals: expected none'):
        load_scenario(SCENARIO, ['sensor_faults.signals=["y1"]', 'sensor_faults.modes=["bias"]',
                                 'sensor_faults.values=[0.1]', 'sensor_faults.times=[1.0]'])


def test_offline_recovers_after_each_failure_and_beats_fixed_gains(scn, offline):
    from ftc_ros.report import compute_metrics
    res, fixed = offline
    thr = scn.recovery_threshold
    assert res.status == 'ok' and fixed.status == 'ok'
    assert np.isfinite(res.x).all() and np.abs(res.x).max() < 10.0
    m = compute_metrics(res, {'recovery': thr})
    mf = compute_metrics(fixed, {'recovery': thr})
    fails = [f for f in m['failures'] if f['kind'] == 'failure']
    assert [(f['actuator'], f['time']) for f in fails] == [('u12', 10.0), ('u21', 20.0)]
    en, enf, t = res.e_norm, fixed.e_norm, res.t
    # before any failure both track closely (nominal gains match the healthy plant)
    assert en[t < 10.0].max() < 0.1 * thr and enf[t < 10.0].max() < 0.1 * thr
    for f, ff in zip(fails, mf['failures']):
        assert f['recovered'] and f['recovery_time'] < 3.0, f
        assert f['peak_error'] < 0.2, f
        # the rest of the window, after a few seconds: under the threshold, mostly well under
        late = (t >= f['time'] + 4.0) & (t < f['window_end'])
        assert en[late].max() < thr, (f['time'], en[late].max())
        assert np.sqrt(np.mean(en[late] ** 2)) < 0.5 * thr, f['time']
        # the fixed gains never come back: a lasting error many times the adaptive one
        assert not ff['recovered'] and enf[late].min() > 0.1 * thr, ff
        assert enf[late].max() > 10.0 * en[late].max()


def test_python_loop_of_the_roles_is_bit_identical_to_the_offline_engine(system, scn):
    short = scn.with_params({'scenario.duration': 10.5, 'failures.times': [10.0, 10.2]})
    off = system.run_offline(short)
    roles = system.roles(short)
    K = off.steps
    x, y, v, u = (np.empty((K, short.n)), np.empty((K, short.M)), np.empty((K, short.N)),
                  np.empty((K, short.N)))
    for k in range(K):
        r, ym, ymd, ymdd = roles.reference.step()
        xk, yk, ydk = roles.sensors.step(*roles.plant.state())
        vk, _ = roles.controller.step(xk, yk, ydk, r, ym, ymd, ymdd)
        uk = roles.actuators.step(vk)
        x[k], y[k], v[k], u[k] = xk, yk, vk, uk
        assert roles.plant.step(uk) == 0
    for name, arr in (('x', x), ('y', y), ('v', v), ('u', u)):
        k = first_difference(arr, getattr(off, name))
        assert k is None, f'{name} differs first at step {k}'


# -- (c) ftc-ros check ----------------------------------------------------------------------

def test_check_accepts_the_scenario_and_refuses_a_group_without_live_actuator(system, scn):
    proc = ftc_ros('check', SCENARIO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'conditions hold for every reachable pattern' in proc.stdout
    bad = ['failures.actuators=[u11, u12]', 'failures.modes=[float, stuck]',
           'failures.values=[0.0, 0.2]', 'failures.times=[5.0, 8.0]',
           'failures.durations=[0.0, 0.0]']
    proc = ftc_ros('check', SCENARIO, *sets_args(bad))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'group 1 (u11, u12) has no live actuator' in proc.stdout
    # ... and `run` refuses it without --force
    proc = ftc_ros('run', SCENARIO, '--out', ROOT / 'out' / 'never', *sets_args(bad))
    assert proc.returncode == 1 and 'refused' in proc.stderr, proc.stdout + proc.stderr
    # the injector asks the same question of a failure set at run time
    check = system.pattern_checker(scn)
    ok, msg = check(np.array([3, 1, 0, 0]), np.ones(4))
    assert not ok and 'group 1' in msg
    ok, msg = check(np.array([5, 0, 1, 0]), np.array([0.5, 1.0, 1.0, 1.0]))
    assert ok, msg      # a loss of effectiveness and a stuck actuator in different groups


# -- (d) lockstep through the node graph, (f) its report ------------------------------------

@pytest.fixture(scope='module')
def lockstep_run(system, scn, tmp_path_factory):
    """One lockstep graph run (the failure sent through the injector's ~/inject service)."""
    out = tmp_path_factory.mktemp('example_lockstep') / 'run'
    proc = ftc_ros('run', SCENARIO, '--mode', 'lockstep', '--out', out, '--no-baselines',
                   '--domain-id', own_domain_id('lockstep'), '--inject-at', '2.0',
                   *sets_args(LOCKSTEP_SETS))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def test_lockstep_graph_is_bit_identical_to_offline(system, lockstep_run):
    from ftc_ros.bag import result_from_bag
    from ftc_ros.scenario import load_scenario
    s = load_scenario(SCENARIO, LOCKSTEP_SETS)
    graph = result_from_bag(lockstep_run / 'bag', s, 'lockstep')
    off = system.run_offline(s)
    assert graph.steps == off.steps == 2000
    assert_bit_identical(graph, off, s.dt)
    assert [(f.actuator, f.t, f.source) for f in graph.failures] == [('u12', 2.0, 'service')]
    run = json.loads((lockstep_run / 'run.json').read_text())
    assert all(code == 0 for code in run['exit_codes'].values()), (run['exit_codes'],
                                                                    run['hung_at_stop'])


def test_report_of_the_lockstep_bag_writes_figures(lockstep_run, tmp_path):
    out = tmp_path / 'report'
    proc = ftc_ros('report', lockstep_run / 'bag', '--out', out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for png in ('error.png', 'outputs.png', 'inputs.png', 'estimates.png'):
        assert (out / png).stat().st_size > 10_000, png
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['system'] == NAME and metrics['mode'] == 'lockstep'
    assert metrics['status'] == 'ok' and metrics['verdict']['bounded']


def test_replay_and_controller_in_the_loop_on_the_lockstep_bag(lockstep_run):
    """`ftc-ros replay` plays the example's bag; `bag check-controller` re-runs its controller."""
    bag_dir = lockstep_run / 'bag'
    proc = ftc_ros('replay', bag_dir, '--topics', 'plant/state', '--rate', '8')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'replayed 2001 messages on 1 topics' in proc.stdout, proc.stdout
    proc = ftc_ros('bag', 'check-controller', bag_dir)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # a changed gain gives other commands after the failure: the check must see it
    proc = ftc_ros('bag', 'check-controller', bag_dir, '--set', 'controller.gamma_x=20.0')
    assert proc.returncode == 1, proc.stdout + proc.stderr


# -- (e) realtime ---------------------------------------------------------------------------

def test_realtime_100hz_tracks_like_offline(system, scn, tmp_path, domain_id):
    from ftc_ros.report import compute_metrics
    from ftc_ros.scenario import load_scenario
    out = tmp_path / 'rt'
    proc = ftc_ros('run', SCENARIO, '--mode', 'realtime', '--out', out, '--no-baselines',
                   '--domain-id', domain_id, *sets_args(REALTIME_SETS))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = load_scenario(SCENARIO, REALTIME_SETS)
    rt = json.loads((out / 'report' / 'metrics.json').read_text())
    off = compute_metrics(system.run_offline(s), {'recovery': s.recovery_threshold})
    timing = rt.get('timing')          # in the messages: late periods explain a high peak
    assert rt['status'] == 'ok' and rt['verdict']['bounded'], (rt['status'], timing)
    assert rt['max_abs_u'] < 5.0 * off['max_abs_u'], (rt['max_abs_u'], timing)
    fails = [f for f in rt['failures'] if f['kind'] == 'failure']
    assert [f['actuator'] for f in fails] == ['u12']
    # a missed period holds the last command for longer: a generous factor, and a floor
    # at the threshold for the peaks that sampling alone makes
    limit = max(3.0 * off['failures'][0]['peak_error'], 0.1)
    assert fails[0]['peak_error'] < limit, (fails[0]['peak_error'], limit, timing)
    assert rt['final_error'] < max(5.0 * off['max_error_last_50s'], 0.1), (rt, timing)


# -- (g) get_state / set_state --------------------------------------------------------------

def _drive(roles, steps):
    """Step the roles of one closed loop; returns the stacked (x, y, v, u, r, y_m)."""
    rows = []
    for _ in range(steps):
        r, ym, ymd, ymdd = roles.reference.step()
        x, y, yd = roles.sensors.step(*roles.plant.state())
        v, _ = roles.controller.step(x, y, yd, r, ym, ymd, ymdd)
        u = roles.actuators.step(v)
        roles.plant.step(u)
        rows.append(np.concatenate([x, y, v, u, r, ym, roles.controller.estimate_norms()]))
    return np.array(rows)


def test_get_state_set_state_continues_bit_identically(system, scn):
    short = scn.with_params({'failures.times': [0.3, 0.6]})
    roles = system.roles(short)
    _drive(roles, 250)
    names = ('plant', 'reference', 'controller', 'actuators')
    saved = {n: getattr(roles, n).get_state() for n in names}
    k_saved = (roles.plant.k, roles.reference.k, roles.controller.k)
    first = _drive(roles, 600)          # crosses both failures
    for n in names:
        getattr(roles, n).set_state(saved[n])
    assert (roles.plant.k, roles.reference.k, roles.controller.k) == k_saved
    again = _drive(roles, 600)
    assert first.shape == again.shape and np.array_equal(first, again)
    # a fresh set of roles restored from the checkpoint continues the same way
    fresh = system.roles(short)
    for n in names:
        getattr(fresh, n).set_state(saved[n])
    assert np.array_equal(_drive(fresh, 600), first)
    # the checkpoint is a copy: running on did not change it
    assert saved['controller']['k'] == k_saved[2]
