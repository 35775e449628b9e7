"""The node graph: lockstep bit-identical to offline, realtime, services, bad input."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import KAMALI, node_exe
from ftc_ros.systems.kamali.engine import run_offline
from ftc_ros.bag import result_from_bag
from ftc_ros.core.result import first_difference
from ftc_ros.report import compute_metrics
from ftc_ros.scenario import load_scenario

LOCKSTEP_SETS = ['scenario.duration=20.0', 'scenario.dt=0.002', 'failures.times=[5.0, 12.0]']


def ftc_ros(*args, timeout=600, env=None):
    """Run the ftc-ros command line in a child process."""
    cmd = [sys.executable, '-m', 'ftc_ros.cli', *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def assert_bit_identical(graph, offline, dt):
    """y, u, e, v and x of two runs equal at every step; else name the first step differing."""
    diff = first_difference(graph, offline)
    assert diff is None, f'{diff[0]} differs first at step {diff[1]} (t = {diff[1] * dt} s)'


def test_lockstep_graph_is_bit_identical_to_offline(tmp_path, domain_id):
    out = tmp_path / 'run'
    sets = [a for s in LOCKSTEP_SETS for a in ('--set', s)]
    # the failure at 12 s is sent through the injector's ~/inject service while it runs
    proc = ftc_ros('run', KAMALI, '--mode', 'lockstep', '--out', out, '--no-baselines',
                   '--domain-id', domain_id, '--inject-at', '12.0', *sets)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scn = load_scenario(KAMALI, LOCKSTEP_SETS)
    graph = result_from_bag(out / 'bag', scn, 'lockstep')
    offline = run_offline(scn)
    assert graph.steps == offline.steps == 10_000
    assert_bit_identical(graph, offline, scn.dt)
    run = json.loads((out / 'run.json').read_text())
    assert run['injected_by_service'][0]['actuator'] == 'u21'
    assert [(f.actuator, f.t, f.source) for f in graph.failures] == [
        ('u12', 5.0, 'schedule'), ('u21', 12.0, 'service')]
    assert all(code == 0 for code in run['exit_codes'].values()), (run['exit_codes'],
                                                                    run['hung_at_stop'])
    metrics = json.loads((out / 'report' / 'metrics.json').read_text())
    assert metrics['status'] == 'ok' and metrics['mode'] == 'lockstep'


@pytest.fixture
def busy_cpu():
    """A competing load: a busy process pinned to one CPU this process may use, killed after."""
    cpus = sorted(os.sched_getaffinity(0))
    hog = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    try:
        os.sched_setaffinity(hog.pid, {cpus[-1]})
        yield cpus[-1]
    finally:
        hog.kill()
        hog.wait()


#: the realtime tracking runs: as they are (five processes), and, composed in one process,
#: with a fifth of the plant states lost in transport (graph.state_drop) and beside a busy
#: process on one of the two CPUs. Five processes need ~5 ms of CPU a step here; under the
#: busy process (or with state_drop) their failure peaks reached 2-8x offline on a fresh
#: clone (0.92 against 0.11 once): the stressed runs use the composed graph (~2 ms a step)
REALTIME_CASES = {'plain': [], 'state_drop': ['graph.state_drop=0.2', 'graph.seed=7'],
                  'busy_cpu': []}
COMPOSED_CASES = ('state_drop', 'busy_cpu')


@pytest.mark.parametrize('case', list(REALTIME_CASES))
def test_realtime_200hz_tracks_like_offline(case, tmp_path, domain_id, request):
    """The node graph at 200 Hz follows the offline run through two failures.

    No reruns: a late or lost plant state is integrated over (the controller catches up
    over the elapsed steps, docs/kamali2017.md), so missed periods cost accuracy, not
    stability. Gamma_1 = 250 is the paper's gain for dt = 5e-4; at dt = 0.005 its discrete
    law has no margin left for a held command (a realtime run with it diverged here), so
    Gamma = (50, 10), and the offline run it is compared with uses the same settings.
    """
    if case == 'busy_cpu':
        request.getfixturevalue('busy_cpu')
    out = tmp_path / 'rt'
    sets = ['scenario.duration=40.0', 'scenario.dt=0.005', 'failures.times=[10.0, 20.0]',
            'controller.gamma=[50.0, 10.0]']
    graph_sets = REALTIME_CASES[case]
    compose = ['--compose'] if case in COMPOSED_CASES else []
    proc = ftc_ros('run', KAMALI, '--mode', 'realtime', '--out', out, '--no-baselines',
                   '--domain-id', domain_id, *compose,
                   *[a for s in sets + graph_sets for a in ('--set', s)])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scn = load_scenario(KAMALI, sets)
    rt = json.loads((out / 'report' / 'metrics.json').read_text())
    off = compute_metrics(run_offline(scn))
    timing = rt.get('timing')     # in the messages: late periods explain a high peak
    assert rt['status'] == 'ok' and rt['verdict']['bounded'], (rt['status'], timing)
    assert len(rt['failures']) == 2
    # late periods hold the command for longer and lost states adapt less: a failure's peak
    # may grow, within a factor of the offline one (with a floor for the small second
    # peak), the error over the run stays within a factor of the offline one, and over the
    # last 5 s it stays below the failures' own peaks: the loop does not drift off after
    # recovering (the error at one instant oscillates too much to compare with offline:
    # 0.15 against 0.03 once; offline, too, it rises again at 35-40 s, to 0.05)
    for f_rt, f_off in zip(rt['failures'], off['failures']):
        limit = max(3.0 * f_off['peak_error'], 0.5)
        assert f_rt['peak_error'] < limit, (f_rt['peak_error'], f_off['peak_error'], timing)
    assert rt['rms_error'] < max(2.5 * off['rms_error'], 0.05), \
        (rt['rms_error'], off['rms_error'], timing)
    res = result_from_bag(out / 'bag', scn, 'realtime')
    err = np.linalg.norm(res.e, axis=1)
    peaks = [f['peak_error'] for f in rt['failures']]
    assert err[res.t >= 35.0].max() < max(peaks), (err[res.t >= 35.0].max(), peaks, timing)
    # the report carries the loop timing (figures, not asserted: tests do not time)
    assert rt['timing']['latency_samples'] > 1000 and 'missed_fraction' in rt['timing']
    data = json.loads((out / 'timing.json').read_text())
    if case == 'state_drop':
        # the knob did what it says: about a fifth of the states never left the plant
        share = data['states_dropped'] / data['steps']
        assert 0.15 < share < 0.25, share
    else:
        assert data['states_dropped'] == 0


def test_realtime_controller_killed_watchdog_engages(tmp_path, domain_id):
    out = tmp_path / 'kill'
    sets = ['scenario.duration=8.0', 'scenario.dt=0.005', 'failures.times=[50.0, 60.0]']
    cmd = [sys.executable, '-m', 'ftc_ros.cli', 'run', str(KAMALI), '--mode', 'realtime',
           '--out', str(out), '--no-baselines', '--domain-id', str(domain_id)]
    cmd += [a for s in sets for a in ('--set', s)]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 90
        pids = out / 'pids.json'
        while not pids.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        pid = json.loads(pids.read_text())['adaptive_controller']
        log = out / 'logs' / 'plant_sim.log'
        while 'start' not in (log.read_text() if log.exists() else '') and \
                time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)                 # let it run, then kill the controller mid-run
        os.kill(pid, signal.SIGKILL)
        text, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    from ftc_ros.bag import read_info, read_messages
    events = [m for t, _, m in read_messages(out / 'bag', ['/failures/events'])]
    wd = [e for e in events if e.source == 2]
    assert wd, text
    # the injector's watchdog engages (the plant's may fire too: same timeout, a race)
    assert any('injector watchdog' in e.message for e in wd), [e.message for e in wd]
    info = read_info(out / 'bag')
    assert info['topics']['/plant/state'][1] > 1000
    metrics = json.loads((out / 'report' / 'metrics.json').read_text())
    assert 'adaptive_controller died' in metrics['message']
    # the plant kept running to the end of the duration
    states = [m for _, _, m in read_messages(out / 'bag', ['/plant/state'])]
    assert states[-1].status == 2 and states[-1].step == 1600


# -- the injector's services ---------------------------------------------------------------

@pytest.fixture
def injector(procs, domain_id):
    p = procs.start([node_exe('failure_injector'), '--ros-args', '--params-file', KAMALI],
                    'injector')
    import rclpy
    from ftc_msgs.msg import ActuatorCommand, FailureEvent
    from ftc_msgs.srv import InjectFailure, ListActuators
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('tester', context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    h = type('H', (), {})()
    h.node, h.ex, h.proc = node, ex, p
    h.events, h.applied, h.sensor_requests = [], [], []
    node.create_subscription(FailureEvent, '/failures/events', h.events.append,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    # what the injector forwards to plant_sim's sensor layer
    node.create_subscription(FailureEvent, '/sensors/requests', h.sensor_requests.append,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    node.create_subscription(ActuatorCommand, '/actuators/applied', h.applied.append,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    h.cmd = node.create_publisher(ActuatorCommand, '/actuators/command',
                                  QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    h.inject = node.create_client(InjectFailure, '/failure_injector/inject')
    h.list = node.create_client(ListActuators, '/failure_injector/list')
    assert h.inject.wait_for_service(timeout_sec=30), p.log.read_text()
    assert h.list.wait_for_service(timeout_sec=30)

    def call(client, req):
        fut = client.call_async(req)
        ex.spin_until_future_complete(fut, timeout_sec=10)
        return fut.result()

    h.call = call
    yield h
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def _wait(h, pred, timeout=10.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        h.ex.spin_once(timeout_sec=0.05)
        if pred():
            return True
    return False


BAD_REQUESTS = [
    (dict(actuator='u99', mode=1, value=0.0, now=True), 'actuator: expected one of u11'),
    (dict(use_index=True, index=7, mode=1, now=True), 'index: expected 0..3'),
    (dict(actuator='u11', mode=99, now=True), 'mode: expected one of 0 (healthy)'),
    (dict(actuator='u11', mode=9, value=1.0, now=True), 'mode: drift is a mode of a sensor only'),
    (dict(actuator='u11', mode=6, value=0.0, now=True), 'value: lag needs a time constant'),
    (dict(actuator='u11', mode=7, value=-1.0, now=True), 'value: rate_limit needs a rate > 0'),
    (dict(actuator='u11', mode=16, inner_mode=1, period=1.0, duty=1.5, now=True),
     'duty: expected a share in (0, 1]'),
    (dict(actuator='u11', mode=16, inner_mode=16, period=1.0, duty=0.5, now=True),
     'inner_mode: intermittent cannot wrap intermittent'),
    (dict(actuator='u11', mode=16, inner_mode=1, period=math.inf, duty=0.5, now=True),
     'period: expected a finite number'),
    # sensor faults: checked by the injector, forwarded to the plant only when accepted
    (dict(target=1, sensor='y9', mode=8, value=0.1, now=True), 'sensor: expected one of y1, y2'),
    (dict(target=1, sensor='y1', mode=11, value=-0.1, now=True),
     'value: noise needs a standard deviation > 0'),
    (dict(target=1, sensor='y1', mode=8, value=math.nan, now=True), 'value: expected a finite'),
    (dict(target=1, sensor='y1', mode=9, value=math.inf, now=True), 'value: expected a finite'),
    (dict(target=1, sensor='y1', mode=12, value=1.0, value2=1.0, now=True),
     'value2: garbage needs min < max'),
    (dict(target=1, sensor='y1', mode=13, value=0.0, now=True),
     'value: delayed needs a whole number of steps'),
    (dict(target=1, sensor='y1', mode=14, value=2.5, now=True),
     'value: slow needs a whole number of steps'),
    (dict(target=1, sensor='y1', mode=16, inner_mode=8, value=0.1, period=1.0, duty=0.0,
          now=True), 'duty: expected a share in (0, 1]'),
    (dict(target=1, sensor='y1', mode=16, inner_mode=16, period=1.0, duty=0.5, now=True),
     'inner_mode: intermittent cannot wrap intermittent'),
    (dict(target=1, sensor='y1', mode=5, value=0.5, now=True),
     'mode: loe is a mode of an actuator only'),
    (dict(target=1, sensor='y1', actuator='u11', mode=8, value=0.1, now=True),
     'actuator: expected empty'),
    (dict(target=0, sensor='y1', mode=8, value=0.1, now=True), 'target: expected 1 (sensor)'),
    (dict(target=3, actuator='u11', mode=1, now=True), 'target: expected 0 (actuator)'),
    (dict(target=1, sensor='y1', mode=1, now=True), 'permanent stuck leaves the controller'),
    (dict(target=1, sensor='y2', mode=15, now=True), 'permanent dropout leaves the controller'),
    (dict(target=1, sensor='y2', mode=10, value=-1.0, now=True), 'scale -1 <= 0 flips'),
    (dict(actuator='u11', mode=1, value=math.nan, now=True), 'value: expected a finite'),
    (dict(actuator='u22', mode=5, value=1.5, now=True), 'factor in (0, 1)'),
    (dict(actuator='u22', mode=1, value=0.0, start_time=-1.0), 'start_time: expected >= 0'),
    # u12 sticks at 60 s by schedule: u11 too would leave group 1 without a live actuator
    (dict(actuator='u11', mode=1, value=0.0, now=True), 'A1: group 1 has no live actuator'),
]


def test_inject_refusals_change_nothing(injector):
    from ftc_msgs.msg import ActuatorCommand
    from ftc_msgs.srv import InjectFailure, ListActuators
    h = injector
    before = h.call(h.list, ListActuators.Request())
    for fields, text in BAD_REQUESTS:
        resp = h.call(h.inject, InjectFailure.Request(**fields))
        assert resp is not None and not resp.accepted, fields
        assert text in resp.message, (fields, resp.message)
    after = h.call(h.list, ListActuators.Request())
    assert list(after.modes) == list(before.modes) == [0, 0, 0, 0]
    assert h.events == [] and h.sensor_requests == []
    # the applied inputs are those of healthy actuators
    assert _wait(h, lambda: h.cmd.get_subscription_count() > 0)
    h.cmd.publish(ActuatorCommand(step=0, names=['u11', 'u12', 'u21', 'u22'],
                                  effort=[1.0, 1.0, 2.0, 2.0]))
    assert _wait(h, lambda: h.applied)
    assert list(h.applied[0].effort) == [1.0, 1.0, 2.0, 2.0]
    assert h.events == []
    # forced, the same A1 violation is accepted; a valid one is accepted and takes effect
    resp = h.call(h.inject, InjectFailure.Request(actuator='u22', mode=5, value=0.5, now=True))
    assert resp.accepted, resp.message
    h.cmd.publish(ActuatorCommand(step=1, names=['u11', 'u12', 'u21', 'u22'],
                                  effort=[1.0, 1.0, 2.0, 2.0]))
    assert _wait(h, lambda: len(h.applied) >= 2 and h.events)
    assert list(h.applied[1].effort) == [1.0, 1.0, 2.0, 1.0]
    assert h.events[0].actuator == 'u22' and h.events[0].source == 1
    forced = h.call(h.inject, InjectFailure.Request(actuator='u11', mode=1, now=True,
                                                    force=True))
    assert forced.accepted and 'forced' in forced.message
    # an accepted sensor fault is forwarded to the plant once, with its fields and an id
    sens = h.call(h.inject, InjectFailure.Request(target=1, sensor='y2', mode=8, value=0.05,
                                                  start_time=3.0, duration=2.0))
    assert sens.accepted, sens.message
    assert _wait(h, lambda: h.sensor_requests)
    req = h.sensor_requests[0]
    assert (req.target, req.sensor, req.index, req.mode, req.value, req.start_time,
            req.duration, req.event_id) == (1, 'y2', 1, 8, 0.05, 3.0, 2.0, sens.event_id)
    forced_s = h.call(h.inject, InjectFailure.Request(target=1, sensor='y1', mode=15, now=True,
                                                      force=True))
    assert forced_s.accepted and 'forced' in forced_s.message
    assert _wait(h, lambda: len(h.sensor_requests) == 2)
    assert h.sensor_requests[1].event_id == sens.event_id + 1


# -- bad input to the nodes ---------------------------------------------------------------

def test_realtime_injector_watchdog_looks_only_when_the_last_command_is_too_old(
        compiled_kernels, domain_id):
    """Each command moves the watchdog's next look to watchdog.timeout after it.

    So the injector process is not woken for the watchdog while commands come (a
    periodic look every timeout / 5 cost half a wake a step at 200 Hz), and it trips
    once the timeout has run out, not up to a period later.
    """
    import rclpy
    from ftc_ros.nodes import common
    from ftc_ros.nodes.failure_injector import FailureInjector
    timeout = 1.0                       # looks every 0.2 s once engaged
    rclpy.init(args=['--ros-args', '--params-file', str(KAMALI), '-p', 'graph.mode:=realtime',
                     '-p', 'graph.wait_for_start:=false', '-p', f'watchdog.timeout:={timeout}'],
               domain_id=domain_id)
    common._LOOP_TIMERS.clear()
    inj = None
    try:
        inj = FailureInjector()
        timer = inj.watchdog_timer
        assert timer is not None and timer.period == pytest.approx(timeout / 5)
        sent = []
        inj._apply(np.zeros(inj.N), 1, sent.append)
        assert len(sent) == 1 and timer.next == inj.last_cmd_wall + timeout
        time.sleep(0.3)                 # past a period, inside the timeout
        common._run_due_timers()
        assert not inj.watchdog_on and timer.next == inj.last_cmd_wall + timeout
        inj._apply(np.zeros(inj.N), 2, sent.append)       # a command: the deadline moves on
        assert timer.next == inj.last_cmd_wall + timeout
        while common.wall() < timer.next:
            time.sleep(0.05)
        common._run_due_timers()
        assert inj.watchdog_on          # tripped at the deadline, then looks every period
        assert timer.next > common.wall() and \
            timer.next - common.wall() <= timeout / 5 + 1e-9
    finally:
        common._LOOP_TIMERS.clear()
        if inj is not None:
            inj.destroy_node()
        rclpy.shutdown()


def test_rejected_params_file_stops_the_node_with_the_loaders_message(tmp_path, domain_id):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(KAMALI.read_text().replace('a_m: [1.0, 1.0]', 'a_m: [1.0, -1.0]'))
    proc = subprocess.run([node_exe('plant_sim'), '--ros-args', '--params-file', str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'reference.a_m' in proc.stdout + proc.stderr


def _plant_harness(procs, domain_id, mode):
    p = procs.start([node_exe('plant_sim'), '--ros-args', '--params-file', KAMALI, '-p',
                     f'graph.mode:={mode}', '-p', 'scenario.dt:=0.01'], f'plant_{mode}')
    import rclpy
    from ftc_msgs.msg import ActuatorCommand, PlantState
    from ftc_ros.nodes.common import control_qos
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('tester', context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    states = []
    node.create_subscription(PlantState, '/plant/state', states.append, control_qos(mode))
    pub = node.create_publisher(ActuatorCommand, '/actuators/applied', control_qos(mode))
    return p, ctx, node, ex, states, pub


def test_lockstep_bad_message_ends_run_with_clear_status(procs, domain_id):
    import rclpy
    from ftc_msgs.msg import ActuatorCommand, PlantState
    p, ctx, node, ex, states, pub = _plant_harness(procs, domain_id, 'lockstep')
    try:
        t_end = time.monotonic() + 30
        while not states and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        assert states and states[0].step == 0, p.log.read_text()
        pub.publish(ActuatorCommand(step=0, names=['u11'], effort=[1.0]))   # 1 of 4 values
        while states[-1].status == PlantState.STATUS_RUNNING and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        assert states[-1].status == PlantState.STATUS_ERROR
        assert p.wait(10) == 0
        assert 'expected 4 finite values' in p.log.read_text()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_realtime_bad_message_is_dropped_with_a_warning(procs, domain_id):
    import rclpy
    from ftc_msgs.msg import ActuatorCommand
    p, ctx, node, ex, states, pub = _plant_harness(procs, domain_id, 'realtime')
    try:
        t_end = time.monotonic() + 30
        while len(states) < 5 and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        assert states, p.log.read_text()
        for _ in range(5):
            pub.publish(ActuatorCommand(step=states[-1].step, names=['u11'] * 4,
                                        effort=[1.0, math.inf, 0.0, 0.0]))
            ex.spin_once(timeout_sec=0.05)
        k = states[-1].step
        while states[-1].step < k + 20 and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        assert states[-1].step >= k + 20 and states[-1].status == 0
        assert p.poll() is None
        assert 'dropped actuators/applied' in p.log.read_text()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_cli_inject_and_actuators_call_the_services(injector):
    env = {'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID']}
    ok = ftc_ros('inject', '--actuator', 'u22', '--mode', 'loe', '--value', '0.5', env=env,
                 timeout=120)
    assert ok.returncode == 0 and 'accepted' in ok.stdout, ok.stdout + ok.stderr
    bad = ftc_ros('inject', '--actuator', 'u22', '--mode', 'loe', '--value', '2.0', env=env,
                  timeout=120)
    # a field outside its domain is refused by the command line itself: nothing is sent
    assert bad.returncode == 2 and '--value: loe needs an effectiveness factor in (0, 1)' \
        in bad.stderr
    # what only the injector knows (the failure set it would make) comes back refused
    a1 = ftc_ros('inject', '--actuator', 'u11', '--mode', 'stuck', '--value', '0.0', env=env,
                 timeout=120)
    assert a1.returncode == 1 and 'refused' in a1.stdout and 'A1' in a1.stdout, a1.stdout
    sens = ftc_ros('inject', '--sensor', 'y1', '--mode', 'bias', '--value', '0.05', env=env,
                   timeout=120)
    assert sens.returncode == 0 and 'accepted: sensor y1 bias 0.05' in sens.stdout, \
        sens.stdout + sens.stderr
    lst = ftc_ros('actuators', env=env, timeout=120)
    assert lst.returncode == 0 and 'u22' in lst.stdout


ARMS = KAMALI.parent / 'cooperating_arms.yaml'
ARMS_STUCK = KAMALI.parent / 'cooperating_arms_stuck.yaml'


def test_arms_lockstep_graph_is_bit_identical_to_offline(tmp_path, domain_id):
    from ftc_ros.systems.cooperating_arms.engine import run_offline as arms_offline
    from ftc_ros.scenario import load_scenario
    out = tmp_path / 'arms'
    sets = ['scenario.duration=5.0']
    proc = ftc_ros('run', ARMS, '--mode', 'lockstep', '--out', out, '--no-baselines',
                   '--domain-id', domain_id, '--set', sets[0])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scn = load_scenario(ARMS, sets)
    graph = result_from_bag(out / 'bag', scn, 'lockstep')
    offline = arms_offline(scn)
    assert graph.steps == offline.steps == 5000
    assert_bit_identical(graph, offline, scn.dt)
    from ftc_ros.bag import read_info
    topics = read_info(out / 'bag')['topics']
    assert topics['/plant/state'][1] == 5001


def test_arms_stuck_torque_injected_by_service_stays_bounded(tmp_path, domain_id):
    from ftc_ros.scenario import load_scenario
    scn = load_scenario(ARMS_STUCK)
    f = scn.failures[0]
    out = tmp_path / 'stuck'
    proc = ftc_ros('run', ARMS_STUCK, '--mode', 'lockstep', '--out', out, '--no-baselines',
                   '--domain-id', domain_id, '--set', 'scenario.duration=5.0',
                   '--inject-at', f.start_time)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = json.loads((out / 'report' / 'metrics.json').read_text())
    assert m['status'] == 'ok' and m['verdict']['bounded']
    fail = m['failures'][0]
    assert fail['actuator'] == scn.actuator_names[f.actuator]
    assert fail['mode'] == 'stuck' and fail['value'] == f.value and fail['source'] == 'service'
    assert fail['time'] == f.start_time
    assert fail['peak_error'] < 1e-3
    assert f'{fail["actuator"]} stuck' in proc.stdout


@pytest.mark.parametrize('exe', ['plant_sim', 'failure_injector', 'adaptive_controller',
                                 'reference_model'])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_node_shuts_down_cleanly_on_signal(exe, sig, procs, domain_id):
    import rclpy
    p = procs.start([node_exe(exe), '--ros-args', '--params-file', KAMALI], exe)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('watcher', context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        t_end = time.monotonic() + 120

        def up():
            # the node is fully built once its /diagnostics publisher exists
            if exe not in node.get_node_names():
                return False
            pubs = node.get_publisher_names_and_types_by_node(exe, '/')
            return any(name == '/diagnostics' for name, _ in pubs)

        while not up() and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.1)
        assert up(), p.log.read_text()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    p.send_signal(sig)
    assert p.wait(20) == 0
    text = p.log.read_text()
    assert 'Traceback' not in text and 'Error' not in text, text


@pytest.mark.parametrize('mode,value', [('lockstep', '0.2'), ('realtime', '1.0'),
                                        ('realtime', '-0.1'), ('realtime', 'nan'),
                                        ('offline', '0.2')])
def test_state_drop_is_refused_in_lockstep_and_out_of_range(mode, value, tmp_path):
    """Refused before any node starts, with a message naming graph.state_drop."""
    out = tmp_path / 'o'
    proc = ftc_ros('run', KAMALI, '--mode', mode, '--out', out, '--no-baselines',
                   '--set', f'graph.state_drop={value}', timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'graph.state_drop' in proc.stderr, proc.stderr
    assert not out.exists()


def test_plant_refuses_state_drop_in_lockstep(tmp_path, domain_id):
    """The node applies the same rule (a node started by hand, not by ftc-ros run)."""
    proc = subprocess.run([node_exe('plant_sim'), '--ros-args', '--params-file', str(KAMALI),
                           '-p', 'graph.state_drop:=0.2'], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'graph.state_drop' in proc.stdout + proc.stderr
