"""Sensor faults and the newer actuator modes end to end.

Scenario files, the command line, the offline engines, the node graph (lockstep
bit-identity, realtime injection), bags old and new.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import KAMALI
from ftc_ros.bag import read_messages, result_from_bag
from ftc_ros.core.result import first_difference
from ftc_ros.scenario import ScenarioError, load_scenario
from ftc_ros.params import ParamsError
from ftc_ros.systems import system_of

ARMS = KAMALI.parent / 'cooperating_arms.yaml'
FIXTURE = Path(__file__).parent / 'data' / 'bag_v0_cebc9ed'


def ftc_ros(*args, timeout=600, env=None):
    """Run the ftc-ros command line in a child process."""
    cmd = [sys.executable, '-m', 'ftc_ros.cli', *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def _sets(**lists):
    """--set items of the sensor_faults.* keys from keyword lists."""
    return [f'sensor_faults.{k}={json.dumps(v)}' for k, v in lists.items()]


# -- scenario files: bad input names the key ---------------------------------------------------

BAD_SCHEDULES = [
    (dict(signals=['y7'], modes=['bias'], values=[0.1], times=[1.0]),
     'sensor_faults.signals[0]: expected one of the measured signals y1, y2'),
    (dict(signals=['y1'], modes=['bias'], times=[1.0]),
     'sensor_faults.values[0]: bias needs a value'),
    (dict(signals=['y1'], modes=['noise'], values=[-0.1], times=[1.0]),
     'sensor_faults.values[0]: noise needs a standard deviation > 0'),
    (dict(signals=['y1'], modes=['garbage'], values=[1.0], values2=[0.5], times=[1.0]),
     'sensor_faults.values2[0]: garbage needs min < max'),
    (dict(signals=['y1'], modes=['delayed'], values=[0.0], times=[1.0]),
     'sensor_faults.values[0]: delayed needs a whole number of steps'),
    (dict(signals=['y1'], modes=['intermittent'], inner_modes=['bias'], values=[0.1],
          periods=[1.0], duties=[1.2], times=[1.0]),
     'sensor_faults.duties[0]: expected a share in (0, 1]'),
    (dict(signals=['y1'], modes=['intermittent'], inner_modes=['intermittent'], values=[0.1],
          periods=[1.0], duties=[0.5], times=[1.0]),
     'sensor_faults.inner_modes[0]: intermittent cannot wrap intermittent'),
    (dict(signals=['y1'], modes=['loe'], values=[0.5], times=[1.0]),
     'sensor_faults.modes[0]: loe is a mode of an actuator only'),
]


@pytest.mark.parametrize('lists,text', BAD_SCHEDULES, ids=[t.split(':')[1].strip()[:30]
                                                            for _, t in BAD_SCHEDULES])
def test_bad_sensor_schedule_is_refused_naming_the_key(lists, text):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(KAMALI, _sets(**lists))
    assert text in str(exc.value)


@pytest.mark.parametrize('sets,text', [
    (['failures.modes=["bias", "stuck"]'], 'failures.modes[0]: bias is a mode of a sensor'),
    (['failures.modes=["lag", "stuck"]', 'failures.values=[0.0, 0.5]'],
     'failures.values[0]: lag needs a time constant tau > 0'),
    (['failures.modes=["rate_limit", "stuck"]', 'failures.values=[-2.0, 0.5]'],
     'failures.values[0]: rate_limit needs a rate > 0'),
    (['failures.modes=["intermittent", "stuck"]', 'failures.inner_modes=["stuck", ""]',
      'failures.periods=[2.0, 0.0]', 'failures.duties=[0.0, 0.0]'],
     'failures.duties[0]: expected a share in (0, 1]'),
])
def test_bad_actuator_schedule_is_refused_naming_the_key(sets, text):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(KAMALI, sets)
    assert text in str(exc.value)


def test_non_finite_fault_values_are_refused_by_the_params_loader():
    for key in ('sensor_faults.values', 'sensor_faults.times'):
        sets = _sets(signals=['y1'], modes=['drift'], values=[0.1], times=[1.0])
        sets = [s for s in sets if not s.startswith(key + '=')] + [f'{key}=[.inf]']
        with pytest.raises((ParamsError, ScenarioError)) as exc:
            load_scenario(KAMALI, sets)
        assert key in str(exc.value)


@pytest.mark.parametrize('entry,text', [
    ('controller.nonsense=1.0', 'report.variants[0]: --set: controller.nonsense: expected a'),
    ('controller.modification=wobble', 'report.variants[0]: --set: controller.modification: '
                                       "expected one of 'none'"),
    ('report.variants=["x=1"]', 'a variant cannot set report.variants'),
    ('  ;  ', 'report.variants[0]: expected KEY=VALUE items'),
])
def test_bad_report_variant_is_refused_at_load(entry, text):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(KAMALI, [f'report.variants={json.dumps([entry])}'])
    assert text in str(exc.value)


def test_check_refuses_a_permanent_stuck_sensor_and_a_negative_scale():
    for mode, val in (('stuck', 0.0), ('dropout', 0.0), ('garbage', -1.0)):
        scn = load_scenario(KAMALI, _sets(signals=['y2'], modes=[mode], values=[val],
                                          values2=[1.0], times=[30.0]))
        rep = system_of(scn).check(scn)
        assert not rep.ok and f'permanent {mode}' in rep.text()
        # with a duration it passes (the actuator patterns hold)
        ok = scn.with_params({'sensor_faults.durations': [5.0]})
        assert system_of(ok).check(ok).ok
    scn = load_scenario(KAMALI, _sets(signals=['y1'], modes=['scale'], values=[-0.5],
                                      times=[30.0]))
    assert 'scale -0.5 <= 0 flips' in system_of(scn).check(scn).text()


def test_cli_inject_refuses_sensor_with_actuator_and_a_missing_value():
    both = ftc_ros('inject', '--sensor', 'y1', '--actuator', 'u11', '--mode', 'bias',
                   '--value', '0.1', timeout=120)
    assert both.returncode == 2 and 'not allowed with argument' in both.stderr
    assert '--actuator' in both.stderr.splitlines()[-1] and '--sensor' in both.stderr
    none = ftc_ros('inject', '--sensor', 'y1', '--mode', 'bias', timeout=120)
    assert none.returncode == 2 and '--value: bias needs a value' in none.stderr
    nested = ftc_ros('inject', '--sensor', 'y1', '--mode', 'intermittent', '--inner',
                     'intermittent', '--period', '1', '--duty', '0.5', '--value', '1',
                     timeout=120)
    assert nested.returncode == 2 and '--inner: intermittent cannot wrap' in nested.stderr
    lag = ftc_ros('inject', '--actuator', 'u11', '--mode', 'lag', '--value', '-1', timeout=120)
    assert lag.returncode == 2 and '--value: lag needs a time constant' in lag.stderr


# -- the offline engines -----------------------------------------------------------------------

def test_offline_measured_is_true_plus_bias_from_its_step_and_noise_is_deterministic():
    base = ['scenario.duration=20.0', 'scenario.dt=0.002', 'failures.times=[5.0, 12.0]']
    sets = base + _sets(signals=['y1', 'y2', 'y1'], modes=['noise', 'noise', 'bias'],
                        values=[0.002, 0.002, 0.05], times=[0.0, 0.0, 8.0]) + ['faults.seed=3']
    scn = load_scenario(KAMALI, sets)
    a = system_of(scn).run_offline(scn)
    b = system_of(scn).run_offline(scn)
    assert first_difference(a, b) is None             # the same seed, the same bits
    assert a.sensed == 'y' and a.sensor_names == ['y1', 'y2']
    k8 = round(8.0 / scn.dt)
    noise = a.measured - a.y
    noise[k8:, 0] -= 0.05
    assert abs(noise.std() - 0.002) < 2e-4 and abs(noise.mean()) < 2e-4
    assert abs(np.mean(a.measured[k8:, 0] - a.y[k8:, 0]) - 0.05) < 2e-4
    assert np.mean(a.measured[:k8, 0] - a.y[:k8, 0]) < 2e-4
    assert [(f.target, f.actuator, f.mode) for f in a.failures] == [
        ('sensor', 'y1', 'noise'), ('sensor', 'y2', 'noise'), ('actuator', 'u12', 'stuck'),
        ('sensor', 'y1', 'bias'), ('actuator', 'u21', 'stuck')]
    other = system_of(scn).run_offline(scn.with_params({'faults.seed': 4}))
    assert first_difference(a, other) is not None
    # the controller tracks the measured output: the bias shows as an output offset
    assert abs(np.mean(a.y[-1000:, 0] - a.y_m[-1000:, 0]) + 0.05) < 0.01


def test_offline_dropout_is_held_and_the_arms_sense_their_state():
    sets = ['scenario.duration=4.0'] + _sets(signals=['x', 'phi_dot'],
                                             modes=['dropout', 'bias'], values=[0.0, 0.01],
                                             times=[1.0, 2.0], durations=[0.5, 0.0])
    scn = load_scenario(ARMS, sets)
    res = system_of(scn).run_offline(scn)
    assert res.status == 'ok' and res.sensed == 'x'
    k1, k15 = round(1.0 / scn.dt), round(1.5 / scn.dt)
    assert not res.measured_valid[k1:k15, 0].any() and res.measured_valid[k15:, 0].all()
    assert np.isnan(res.measured[k1:k15, 0]).all()
    assert np.array_equal(res.measured[:k1], res.x[:k1])
    k2 = round(2.0 / scn.dt)
    assert np.allclose(res.measured[k2:, 5] - res.x[k2:, 5], 0.01, atol=1e-12)
    assert float(np.max(res.e_norm)) < 0.05


# -- bags --------------------------------------------------------------------------------------

def test_fixture_bag_of_the_old_messages_reads_and_todays_law_reproduces_it():
    """A bag recorded before the fault fields and sensors/measured existed still reads.

    And the paper's law (controller.modification none) gives the very same bits today.
    """
    scn = load_scenario(KAMALI, ['failures.times=[0.3, 0.6]', 'scenario.dt=0.001',
                                 'scenario.duration=1.0'])
    old = result_from_bag(FIXTURE, scn, 'lockstep')
    assert old.steps == 1000 and old.measured is None
    assert [(f.actuator, f.mode, f.t, f.source, f.target) for f in old.failures] == [
        ('u12', 'stuck', 0.3, 'schedule', 'actuator'), ('u21', 'stuck', 0.6, 'service',
                                                         'actuator')]
    now = system_of(scn).run_offline(scn)
    assert first_difference(old, now, ('x', 'y', 'u', 'v', 'e')) is None
    assert np.array_equal(old.estimate_norms, now.estimate_norms)
    # and a third-party reader decodes its old FailureEvent definition
    from rosbags.highlevel import AnyReader
    with AnyReader([FIXTURE]) as reader:
        conns = [c for c in reader.connections if c.topic == '/failures/events']
        evs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    assert [e.actuator for e in evs] == ['u12', 'u21'] and not hasattr(evs[0], 'target')


def test_offline_bag_holds_measured_and_sensor_events(tmp_path):
    sets = ['scenario.duration=10.0', 'scenario.dt=0.002', 'failures.times=[3.0, 6.0]'] + \
        _sets(signals=['y2'], modes=['intermittent'], inner_modes=['bias'], values=[0.2],
              periods=[1.0], duties=[0.5], times=[4.0], durations=[3.0])
    scn = load_scenario(KAMALI, sets)
    res = system_of(scn).run_offline(scn)
    from ftc_ros.bag import write_result
    write_result(res, tmp_path / 'bag')
    back = result_from_bag(tmp_path / 'bag', scn)
    assert first_difference(res, back) is None
    assert [(f.target, f.actuator, f.mode, f.inner, f.t) for f in back.failures
            if f.target == 'sensor'] == [('sensor', 'y2', 'intermittent', 'bias', 4.0),
                                         ('sensor', 'y2', 'healthy', '', 7.0)]
    d = res.measured[:, 1] - res.y[:, 1]
    k4, k45, k5 = (round(t / scn.dt) for t in (4.0, 4.5, 5.0))
    assert np.allclose(d[k4:k45], 0.2) and np.all(d[k45:k5] == 0) and np.all(d[:k4] == 0)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(next((tmp_path / 'bag').glob('*.mcap')), 'rb') as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        meas = [m for _, _, _, m in r.iter_decoded_messages(topics=['/sensors/measured'])]
    assert len(meas) == res.steps and meas[k4].sensed == 'y'
    assert abs(meas[k4].y[1] - res.y[k4, 1] - 0.2) < 1e-12 and list(meas[k4].valid) == [1, 1]


# -- the node graph ----------------------------------------------------------------------------

LOCKSTEP = ['scenario.duration=12.0', 'scenario.dt=0.002', 'failures.times=[3.0, 8.0]',
            'failures.modes=["intermittent", "stuck"]', 'failures.inner_modes=["stuck", ""]',
            'failures.periods=[2.0, 0.0]', 'failures.duties=[0.5, 0.0]', 'faults.seed=11']


def test_lockstep_with_noise_bias_and_an_intermittent_actuator_is_bit_identical(tmp_path,
                                                                              domain_id):
    sets = LOCKSTEP + _sets(signals=['y1', 'y2', 'y1'], modes=['noise', 'noise', 'bias'],
                            values=[0.001, 0.001, 0.03], times=[0.0, 0.0, 6.0])
    out = tmp_path / 'run'
    args = [a for s in sets for a in ('--set', s)]
    # the bias at 6 s goes through ~/inject (the injector forwards it to plant_sim)
    proc = ftc_ros('run', KAMALI, '--mode', 'lockstep', '--compose', '--out', out,
                   '--no-baselines', '--domain-id', domain_id, '--inject-at', '6.0', *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scn = load_scenario(KAMALI, sets)
    graph = result_from_bag(out / 'bag', scn, 'lockstep')
    offline = system_of(scn).run_offline(scn)
    assert graph.steps == offline.steps == 6000
    diff = first_difference(graph, offline)
    assert diff is None, f'{diff[0]} differs first at step {diff[1]}'
    sens = [(f.actuator, f.mode, f.t, f.source) for f in graph.failures if f.target == 'sensor']
    assert sens == [('y1', 'noise', 0.0, 'schedule'), ('y2', 'noise', 0.0, 'schedule'),
                    ('y1', 'bias', 6.0, 'service')]
    act = [(f.actuator, f.mode, f.inner) for f in graph.failures if f.target == 'actuator']
    assert act == [('u12', 'intermittent', 'stuck'), ('u21', 'stuck', '')]
    # the controller regression check feeds what the controller read (sensors/measured)
    from ftc_ros.bag_tools import check_controller
    chk = check_controller(out / 'bag')
    assert chk['equal'] and chk['steps'] == 6000, chk


def test_realtime_sensor_fault_injected_by_service_reaches_measured_events_and_bag(tmp_path,
                                                                                  domain_id):
    sets = ['scenario.duration=6.0', 'scenario.dt=0.005', 'failures.times=[100.0, 200.0]',
            'controller.gamma=[50.0, 10.0]'] + \
        _sets(signals=['y2'], modes=['bias'], values=[0.25], times=[3.0])
    out = tmp_path / 'rt'
    args = [a for s in sets for a in ('--set', s)]
    proc = ftc_ros('run', KAMALI, '--mode', 'realtime', '--compose', '--out', out,
                   '--no-baselines', '--domain-id', domain_id, '--inject-at', '3.0', '--force',
                   *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    events = [m for _, _, m in read_messages(out / 'bag', ['/failures/events'])
              if m.target == 1]
    assert [(e.sensor, e.mode, e.value, e.source) for e in events] == [('y2', 8, 0.25, 1)]
    k_on = int(events[0].step)
    assert abs(k_on * 0.005 - 3.0) < 1e-9
    plant = {m.step: m for _, _, m in read_messages(out / 'bag', ['/plant/state'])}
    meas = {m.step: m for _, _, m in read_messages(out / 'bag', ['/sensors/measured'])}
    both = sorted(set(plant) & set(meas))
    before = [k for k in both if k < k_on]
    after = [k for k in both if k >= k_on]
    assert len(before) > 100 and len(after) > 100
    assert all(meas[k].y[1] == plant[k].y[1] for k in before)
    assert all(abs(meas[k].y[1] - plant[k].y[1] - 0.25) < 1e-12 for k in after)
    res = result_from_bag(out / 'bag', load_scenario(KAMALI, sets), 'realtime')
    assert [f.actuator for f in res.failures if f.target == 'sensor'] == ['y2']
