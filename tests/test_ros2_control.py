"""The ros2_control command convention (graph.interface: ros2_control) for the arms system.

Under it the plant is a robot as ros2_control presents one (sensor_msgs/JointState on
joint_states, std_msgs/Float64MultiArray effort commands on effort_controller/commands)
and the adaptive controller drives it with the same messages, the failure injector
between them (ftc_ros/nodes/ros2_control.py). Here: the name mapping and the step clock
without ROS, the joint interface of the arms against the plant, the refusals (before
any node starts), the nodes' command QoS, the realtime closed loop (composed) against
the offline run of the same scenario, and the topics, types and QoS seen through
rclpy's graph API while it runs (composed: the publishers; five processes: both ends).
"""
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

from conftest import CONFIG, KAMALI, kill_run_leftovers, node_exe
from ftc_ros.bag import read_messages, result_from_bag
from ftc_ros.nodes import ros2_control as r2c
from ftc_ros.nodes.common import GRAPH_SCHEMA, check_graph_scenario, check_graph_values
from ftc_ros.params import ParamsError
from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of

ARMS = CONFIG / 'cooperating_arms.yaml'
JOINTS = ['arm1_joint1', 'arm1_joint2', 'arm1_joint3', 'arm2_joint1', 'arm2_joint2',
          'arm2_joint3']

#: the realtime runs: the paper's scenario (10 s, arm 2 joint 2 floats at 3 s) at 200 Hz
#: (dt = 5 ms; offline the law gives the same errors at 1, 2, 4 and 5 ms: peak after the
#: failure 6.3-6.4e-5 m, rms 1.0e-5 m, max 1.4e-5 m over the last 5 s)
RATE_HZ = 200.0
REALTIME_SETS = [f'scenario.dt={1.0 / RATE_HZ}']
#: robot-side joint names of the five-process run (graph.joints: not the actuator names)
ROBOT_JOINTS = ['left_shoulder', 'left_elbow', 'left_wrist', 'right_shoulder', 'right_elbow',
                'right_wrist']


def ftc_ros(*args, timeout=600):
    """Run the ftc-ros command line in a child process."""
    cmd = [sys.executable, '-m', 'ftc_ros.cli', *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ))


# -- the name mapping and the step clock (no ROS graph) -----------------------------------

def joint_state(names, position, velocity, sec=0, nanosec=0):
    from sensor_msgs.msg import JointState
    msg = JointState(name=list(names), position=[float(v) for v in position],
                     velocity=[float(v) for v in velocity])
    msg.header.stamp.sec = sec
    msg.header.stamp.nanosec = nanosec
    return msg


def test_joint_state_is_mapped_by_name_in_graph_joints_order():
    jm = r2c.JointMap(JOINTS)
    order = [4, 0, 5, 2, 1, 3]
    names = [JOINTS[i] for i in order]
    # shuffled, with joints the controller does not know among them (a gripper, a base)
    names = names[:2] + ['gripper'] + names[2:] + ['base_yaw']
    q = {n: 0.1 * (i + 1) for i, n in enumerate(JOINTS)}
    q.update(gripper=9.0, base_yaw=-9.0)
    dq = {n: -v for n, v in q.items()}
    msg = joint_state(names, [q[n] for n in names], [dq[n] for n in names])
    pos, vel = jm.vectors(msg)
    assert pos.tolist() == [q[n] for n in JOINTS]
    assert vel.tolist() == [dq[n] for n in JOINTS]
    # the index is kept for the same names; another order is mapped anew
    rev = list(reversed(names))
    pos2, _ = jm.vectors(joint_state(rev, [q[n] for n in rev], [dq[n] for n in rev]))
    assert pos2.tolist() == pos.tolist()


def test_joint_state_errors_name_what_is_wrong():
    jm = r2c.JointMap(JOINTS)
    names = JOINTS[:4] + JOINTS[5:]             # arm2_joint2 missing
    with pytest.raises(r2c.JointStateError, match=r"no joint 'arm2_joint2' of graph.joints"):
        jm.vectors(joint_state(names, [0.0] * 5, [0.0] * 5))
    with pytest.raises(r2c.JointStateError, match="'arm1_joint1' named twice"):
        jm.vectors(joint_state(JOINTS + ['arm1_joint1'], [0.0] * 7, [0.0] * 7))
    with pytest.raises(r2c.JointStateError, match='velocity: expected 6 values.*velocities'):
        jm.vectors(joint_state(JOINTS, [0.0] * 6, []))
    with pytest.raises(r2c.JointStateError, match='non-finite'):
        jm.vectors(joint_state(JOINTS, [0.0] * 5 + [math.nan], [0.0] * 6))


def test_stamp_clock_steps():
    dt_ns = 5_000_000
    zero = r2c.StampClock(dt_ns, 'zero')
    assert zero.placed
    assert [zero.step(k * dt_ns) for k in (0, 1, 7, 2000)] == [0, 1, 7, 2000]
    # a robot's sampling jitter below half a period keeps the step
    assert zero.step(7 * dt_ns + 2_400_000) == 7 and zero.step(7 * dt_ns - 2_400_000) == 7
    # another clock: the first stamp is placed at the caller's step, later ones follow it
    ref = r2c.StampClock(dt_ns, 'reference')
    t0 = 1_750_000_000_123_456_789              # a robot's ROS time
    assert not ref.placed and ref.step(t0) is None
    assert ref.step(t0, k_now=40) == 40 and ref.placed
    assert ref.step(t0 + 3 * dt_ns) == 43
    # the reference model keeps W/2..W steps ahead of its clock
    assert r2c.reference_now([], 20) is None
    assert r2c.reference_now([30, 31, 45], 20) == 30
    with pytest.raises(ValueError, match='graph.stamp_origin'):
        r2c.StampClock(dt_ns, 'wall')
    # zero with a robot's clock: far ahead of every reference, refused with the way out
    k = zero.step(t0)
    why = r2c.stamp_problem(zero, k, 25, 20)
    assert why and 'graph.stamp_origin:=reference' in why, why
    assert r2c.stamp_problem(zero, 30, 25, 20) is None          # the run's own time
    assert r2c.stamp_problem(zero, k, None, 20) is None         # no reference yet
    assert r2c.stamp_problem(ref, 10 ** 9, 25, 20) is None


def test_command_and_joint_state_messages():
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Float64MultiArray
    cmd = r2c.command_message(np.arange(6.0))
    assert isinstance(cmd, Float64MultiArray)
    assert list(cmd.data) == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0] and not cmd.layout.dim
    js = r2c.joint_state_message(JOINTS, np.ones(6), np.zeros(6), np.full(6, 2.0),
                                 Time(sec=1, nanosec=5))
    assert js.name == JOINTS and list(js.effort) == [2.0] * 6
    assert js.header.stamp.sec == 1 and js.header.stamp.nanosec == 5


# -- the arms as a joint-level robot ------------------------------------------------------

def test_object_state_from_joint_states_is_the_plant_state():
    """The controller's state from the joint states (through the grasp) is the plant's."""
    scn = load_scenario(ARMS, REALTIME_SETS)
    system = system_of(scn)
    iface = system.joint_interface(scn)
    assert iface.joint_names == JOINTS
    assert [t.topic for t in iface.topics] == [r2c.OBJECT_TWIST]
    plant, ctrl, ref, act = (system.plant(scn), system.controller(scn), system.reference(scn),
                             system.actuators(scn))
    worst = 0.0
    for _ in range(1200):                       # 6 s: the move and the failure at 3 s
        x, y, y_dot = plant.state()
        x2, y2, yd2 = iface.controller_inputs(*iface.plant_joints(plant))
        worst = max(worst, np.abs(x2 - x).max())
        assert np.array_equal(y2, x2[0:3]) and np.array_equal(yd2, x2[3:6])
        v, _ = ctrl.step(x, y, y_dot, *ref.step())
        plant.step(act.step(v))
    assert worst < 1e-12, worst
    # joint angles are known modulo 2 pi: the orientation comes back unwrapped
    q, dq = iface.plant_joints(plant)
    q2 = q.copy()
    q2[2] += 2 * math.pi
    q2[3] -= 2 * math.pi
    assert np.abs(iface.object_state(q2, dq) - plant.state()[0]).max() < 1e-12


# -- refusals ------------------------------------------------------------------------------

def _graph(**kw):
    return check_graph_values({'graph.mode': 'realtime', **kw}, '<test>')


def test_graph_values_rules_name_the_field():
    g = _graph(**{'graph.interface': 'ros2_control'})
    assert g['graph.interface'] == 'ros2_control' and g['graph.joints'] is None
    assert GRAPH_SCHEMA['graph.interface'].default == 'ftc'
    cases = [
        ({'graph.interface': 'ros2'}, 'graph.interface', "one of 'ftc', 'ros2_control'"),
        ({'graph.interface': 'ros2_control', 'graph.mode': 'lockstep'}, 'graph.interface',
         'realtime'),
        ({'graph.interface': 'ros2_control', 'graph.joints': ['a', 'b', 'a']},
         'graph.joints', "'a' is there 2 times"),
        ({'graph.interface': 'ros2_control', 'graph.joints': ['a', '']}, 'graph.joints',
         'non-empty'),
        ({'graph.joints': ['a', 'b']}, 'graph.joints', 'graph.interface ftc'),
        ({'graph.interface': 'ros2_control', 'graph.stamp_origin': 'wall'},
         'graph.stamp_origin', "one of 'zero', 'reference'"),
    ]
    for kw, key, text in cases:
        with pytest.raises(ParamsError) as exc:
            _graph(**kw)
        assert exc.value.key == key and text in str(exc.value), (kw, str(exc.value))


def test_graph_scenario_rules():
    arms = load_scenario(ARMS)
    g = _graph(**{'graph.interface': 'ros2_control'})
    assert check_graph_scenario(g, arms, '<test>') == JOINTS         # the default joints
    assert check_graph_scenario(_graph(), arms, '<test>') is None
    g = _graph(**{'graph.interface': 'ros2_control', 'graph.joints': ROBOT_JOINTS})
    assert check_graph_scenario(g, arms, '<test>') == ROBOT_JOINTS
    g = _graph(**{'graph.interface': 'ros2_control', 'graph.joints': ROBOT_JOINTS[:5]})
    with pytest.raises(ParamsError, match='graph.joints: expected 6 joint names, one per '
                                          'actuator in the order of actuators.names'):
        check_graph_scenario(g, arms, '<test>')
    g = _graph(**{'graph.interface': 'ros2_control'})
    with pytest.raises(ParamsError, match='graph.interface: expected ftc for system kamali '
                                          r'\(allowed: ftc; ros2_control .*cooperating_arms'):
        check_graph_scenario(g, load_scenario(KAMALI), '<test>')


REFUSED = [
    (ARMS, 'lockstep', ['graph.interface=ros2_control'], 'graph.interface'),
    (KAMALI, 'realtime', ['graph.interface=ros2_control'], 'graph.interface'),
    (ARMS, 'realtime', ['graph.interface=ros_control'], 'graph.interface'),
    (ARMS, 'realtime', ['graph.interface=ros2_control', 'graph.joints=[a, b, c]'],
     'graph.joints'),
    (ARMS, 'realtime', ['graph.joints=[a, b, c, d, e, f]'], 'graph.joints'),
]


@pytest.mark.parametrize('scenario,mode,sets,key', REFUSED,
                         ids=['lockstep', 'kamali', 'bad_value', 'joint_count', 'ftc_joints'])
def test_run_refuses_bad_interface_settings_before_any_node_starts(scenario, mode, sets, key,
                                                                   tmp_path):
    out = tmp_path / 'o'
    proc = ftc_ros('run', scenario, '--mode', mode, '--out', out, '--no-baselines',
                   *[a for s in sets for a in ('--set', s)], timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f'--set: {key}: expected' in proc.stderr, proc.stderr
    assert not out.exists()


def test_a_node_started_by_hand_refuses_ros2_control_in_lockstep():
    proc = subprocess.run([node_exe('plant_sim'), '--ros-args', '--params-file', str(ARMS),
                           '-p', 'graph.interface:=ros2_control'], capture_output=True,
                          text=True, timeout=120, env=dict(os.environ))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    text = proc.stdout + proc.stderr
    assert 'graph.interface: expected ftc in lockstep (allowed: ftc, ros2_control' in text, text


def test_command_publishers_are_reliable_depth_1(compiled_kernels, domain_id):
    """The depth is not in the graph API (DDS does not send it): read it off the nodes."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
    from ftc_ros.nodes.adaptive_controller import AdaptiveController
    from ftc_ros.nodes.failure_injector import FailureInjector
    from ftc_ros.nodes.plant_sim import PlantSim
    rclpy.init(args=['--ros-args', '--params-file', str(ARMS), '-p', 'graph.mode:=realtime',
                     '-p', 'graph.interface:=ros2_control'], domain_id=domain_id)
    nodes = []
    try:
        for cls in (FailureInjector, AdaptiveController, PlantSim):
            nodes.append(cls())
        inj, ctrl, plant = nodes
        for pub, topic in ((inj.pub, '/effort_controller/commands'),
                           (ctrl.cmd_pub, '/controller/commands')):
            q = pub.pub.qos_profile
            assert pub.topic_name == topic and pub.msg_type.__name__ == 'Float64MultiArray'
            assert (q.reliability, q.history, q.depth, q.durability) == (
                ReliabilityPolicy.RELIABLE, HistoryPolicy.KEEP_LAST, 1, DurabilityPolicy.VOLATILE)
        q = plant.sub.qos_profile
        assert plant.sub.topic_name == '/effort_controller/commands'
        assert (q.reliability, q.depth) == (ReliabilityPolicy.RELIABLE, 1)
        js = plant.r2c.js_pub
        assert js.topic_name == '/joint_states' and js.msg_type.__name__ == 'JointState'
        assert js.pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.shutdown()


# -- the closed loop in realtime -------------------------------------------------------------

def _endpoints(node, topic, kind):
    infos = (node.get_publishers_info_by_topic(topic) if kind == 'pub'
             else node.get_subscriptions_info_by_topic(topic))
    return {i.node_name: i for i in infos}


#: what the graph API must show while the run goes (topic -> publisher node, its type,
#: the subscribing nodes)
GRAPH = {
    '/joint_states': ('plant_sim', 'sensor_msgs/msg/JointState',
                      {'adaptive_controller', 'failure_injector', 'bag_recorder'}),
    '/effort_controller/commands': ('failure_injector', 'std_msgs/msg/Float64MultiArray',
                                    {'plant_sim', 'bag_recorder'}),
    '/controller/commands': ('adaptive_controller', 'std_msgs/msg/Float64MultiArray',
                             {'failure_injector', 'bag_recorder'}),
}


def _introspect(domain_id, run, deadline, compose):
    """Poll rclpy's graph API until GRAPH is seen (or the run ends), then check it.

    Composed, the subscriptions of the process's nodes are linked in-process
    (nodes/intra.py) and not made in the middleware, so the graph shows the
    publishers only; as five processes it shows both ends.
    """
    import rclpy
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('ros2_control_observer', context=ctx)
    seen = {}
    try:
        while time.monotonic() < deadline and run.poll() is None:
            ok = True
            for topic, (pub_node, ty, subs) in GRAPH.items():
                pubs = _endpoints(node, topic, 'pub')
                got_subs = set(_endpoints(node, topic, 'sub'))
                if pub_node not in pubs or not (compose or subs <= got_subs):
                    ok = False
                    break
                seen[topic] = (pubs, got_subs)
            if ok:
                break
            time.sleep(0.2)
        assert len(seen) == len(GRAPH), (f'graph API: saw {sorted(seen)} of {sorted(GRAPH)} '
                                         f'before the run ended')
        for topic, (pub_node, ty, subs) in GRAPH.items():
            pubs, _ = seen[topic]
            assert set(pubs) == {pub_node}, (topic, set(pubs))         # one publisher
            info = pubs[pub_node]
            assert info.topic_type == ty, (topic, info.topic_type)
            assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE, topic
            assert info.qos_profile.durability == DurabilityPolicy.VOLATILE, topic
        if compose:
            return
        # the robot's side speaks no ftc_msgs: the plant subscribes only standard types
        subs = node.get_subscriber_names_and_types_by_node('plant_sim', '/')
        assert not [(n, t) for n, t in subs if any(x.startswith('ftc_msgs/') for x in t)], subs
        assert ('/effort_controller/commands', ['std_msgs/msg/Float64MultiArray']) in subs
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def _run_realtime(tmp_path, domain_id, compose, sets):
    """ftc-ros run (realtime, ros2_control) while the graph API is looked at; (out, output)."""
    out = tmp_path / 'rt'
    cmd = [sys.executable, '-m', 'ftc_ros.cli', 'run', str(ARMS), '--mode', 'realtime',
           '--out', str(out), '--no-baselines', '--domain-id', str(domain_id)]
    cmd += ['--compose'] if compose else []
    cmd += [a for s in REALTIME_SETS + ['graph.interface=ros2_control'] + sets
            for a in ('--set', s)]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        try:
            _introspect(domain_id, run, time.monotonic() + 300, compose)
        except AssertionError as exc:
            if run.poll() is not None:      # the run ended first: say why
                raise AssertionError(f'{exc}\n{run.communicate()[0]}') from None
            raise
        text, _ = run.communicate(timeout=400)
    finally:
        if run.poll() is None:          # a failed check: stop the run as Ctrl-C would
            run.send_signal(signal.SIGINT)
            try:
                run.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                run.kill()
                run.communicate()
        kill_run_leftovers(out)
    assert run.returncode == 0, text
    return out, text


@pytest.fixture
def own_domain(request, domain_id):
    """A ROS_DOMAIN_ID outside the range the shared fixtures and ``ftc-ros run`` draw from.

    Those draw from 1..101 (110..209 for the default one): on a machine where other test
    sessions run graphs at the same time, a shared domain lets another run's plant end this
    run on /diagnostics (seen here once). 215..232 are valid Linux domain ids above the
    ephemeral port range.
    """
    did = 215 + (abs(hash(request.node.nodeid)) + os.getpid()) % 18
    os.environ['ROS_DOMAIN_ID'] = str(did)
    return did


def _errors(res):
    return np.linalg.norm(res.e[:, :2], axis=1)


def test_arms_realtime_ros2_control_tracks_like_offline(tmp_path, own_domain, compiled_kernels):
    """The paper's scenario at 200 Hz through joint_states and Float64MultiArray commands.

    Composed (``--compose``): one process, so a CPU stall of a loaded machine stops
    the plant too instead of leaving it running on a held command. Measured here (2
    cores shared with other work), against offline at the same dt (failure peak
    6.3e-5 m, rms 1.0e-5 m, max 1.4e-5 m over the last 5 s): 3-22 of 2000 periods
    missed, peak 6.0-6.4e-5 m, rms 1.0-1.5e-5 m, last 5 s 1.4e-5 m, most runs equal to
    offline to 1e-15. Asserted: within 3x the offline figures.
    """
    out, text = _run_realtime(tmp_path, own_domain, True, [])
    scn = load_scenario(ARMS, REALTIME_SETS)
    off = system_of(scn).run_offline(scn)
    res = result_from_bag(out / 'bag', scn, 'realtime')
    metrics = json.loads((out / 'report' / 'metrics.json').read_text())
    timing = metrics.get('timing')
    assert metrics['status'] == 'ok' and metrics['verdict']['bounded'], (metrics['status'], text)
    assert res.steps > 0.95 * off.steps, (res.steps, off.steps, timing)
    e, e_off = _errors(res), _errors(off)
    after, after_off = res.t >= 3.0, off.t >= 3.0
    last, last_off = res.t >= 5.0, off.t >= 5.0
    rms = math.sqrt(float(np.mean(e ** 2)))
    rms_off = math.sqrt(float(np.mean(e_off ** 2)))
    figures = dict(max=e.max(), peak=e[after].max(), peak_off=e_off[after_off].max(), rms=rms,
                   rms_off=rms_off, last=e[last].max(), last_off=e_off[last_off].max(),
                   timing=timing)
    print(f'composed: {figures}')       # the figures of this run (shown with pytest -s)
    assert e.max() < 3.0 * e_off.max(), figures
    assert e[after].max() < 3.0 * e_off[after_off].max(), figures
    assert rms < 3.0 * rms_off, figures
    assert e[last].max() < 3.0 * e_off[last_off].max(), figures
    # the failure came at the plant's time (the injector follows the joint-state stamps)
    assert [(f.actuator, f.t) for f in res.failures] == [('arm2_joint2', 3.0)]
    k_fail = int(np.flatnonzero(res.u[:, 4] == 0.0)[0])
    assert abs(res.t[k_fail] - 3.0) <= 0.02, res.t[k_fail]
    # the robot-side topics were recorded: joint states with names, positions, velocities
    # and efforts in graph.joints order, the effort commands
    js = [m for _, _, m in read_messages(out / 'bag', ['/joint_states'])]
    assert len(js) > 0.95 * off.steps, len(js)
    assert list(js[-1].name) == JOINTS and len(js[-1].effort) == len(js[-1].velocity) == 6
    cmds = sum(1 for _ in read_messages(out / 'bag', ['/effort_controller/commands']))
    assert cmds > 0.95 * off.steps
    run = json.loads((out / 'run.json').read_text())
    assert all(code == 0 for code in run['exit_codes'].values()), (run['exit_codes'],
                                                                    run['hung_at_stop'])


def test_arms_ros2_control_graph_as_five_processes(tmp_path, own_domain, compiled_kernels):
    """The robot in a process of its own, with its own joint names (graph.joints).

    Across processes the graph API shows both ends of every robot-side topic (composed,
    the subscriptions are in-process and not in the middleware). Once seen, and a
    second into the run, the run is stopped (Ctrl-C): tracking is the composed test's.
    Five processes are not held to it: measured over the whole scenario they tracked
    (peak 5.8-7.6e-5 m, rms 1.0-1.6e-5 m, 6-134 of 2000 periods missed, also beside a
    busy process), but a loaded 2-core machine once stalled the controller's process
    for 340 ms while the plant ran on with the held command (7 mm, recovered), once gave
    a burst of missed periods that grew a 30 Hz oscillation to 5.1e-4 m (recovered), and
    once, beside a busy process, one at 0.3 s after which the law diverged (the file's
    gains at dt = 5 ms have little margin for held commands; the ftc interface's five
    processes share it).
    """
    out = tmp_path / 'rt'
    cmd = [sys.executable, '-m', 'ftc_ros.cli', 'run', str(ARMS), '--mode', 'realtime',
           '--out', str(out), '--no-baselines', '--domain-id', str(own_domain)]
    cmd += [a for s in REALTIME_SETS + ['graph.interface=ros2_control',
                                        f'graph.joints=[{", ".join(ROBOT_JOINTS)}]']
            for a in ('--set', s)]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        try:
            _introspect(own_domain, run, time.monotonic() + 300, False)
            log = out / 'logs' / 'plant_sim.log'
            t_end = time.monotonic() + 120
            while run.poll() is None and time.monotonic() < t_end and \
                    ']: start' not in (log.read_text() if log.exists() else ''):
                time.sleep(0.2)
            time.sleep(1.0)
            assert run.poll() is None, 'the run ended before it was stopped'
        except AssertionError as exc:
            if run.poll() is not None:
                raise AssertionError(f'{exc}\n{run.communicate()[0]}') from None
            raise
        run.send_signal(signal.SIGINT)          # stops the graph; the recorder closes the bag
        text, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
        kill_run_leftovers(out)
    assert run.returncode == 130, text          # interrupted, as asked
    for name, pid in json.loads((out / 'pids.json').read_text()).items():
        assert not os.path.exists(f'/proc/{pid}') or \
            b'ftc_ros' not in open(f'/proc/{pid}/cmdline', 'rb').read(), f'{name} left running'
    js = [m for _, _, m in read_messages(out / 'bag', ['/joint_states'])]
    assert len(js) > 50, len(js)
    assert list(js[-1].name) == ROBOT_JOINTS and len(js[-1].effort) == 6
    assert sum(1 for _ in read_messages(out / 'bag', ['/effort_controller/commands'])) > 50
