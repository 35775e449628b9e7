"""Composition: the nodes in one process (graph_container), bit-identical and visible."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from conftest import CONFIG, KAMALI, node_exe
from ftc_ros.bag import result_from_bag
from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of
from test_graph import LOCKSTEP_SETS, assert_bit_identical

ARMS = CONFIG / 'cooperating_arms.yaml'
NODES = ['plant_sim', 'failure_injector', 'adaptive_controller', 'reference_model']


def ftc_ros(*args, timeout=600):
    """Run the ftc-ros command line in a child process."""
    cmd = [sys.executable, '-m', 'ftc_ros.cli', *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ))


def _chunk_compressions(bag_dir):
    from mcap.reader import make_reader
    (f,) = sorted(bag_dir.glob('*.mcap'))
    with open(f, 'rb') as fh:
        return {c.compression for c in make_reader(fh).get_summary().chunk_indexes}


def test_composed_lockstep_is_bit_identical_to_offline(tmp_path, domain_id, compiled_kernels):
    """Composed lockstep == offline, bit for bit; the recorder writing zstd chunks."""
    out = tmp_path / 'run'
    sets = [a for s in LOCKSTEP_SETS for a in ('--set', s)]
    proc = ftc_ros('run', KAMALI, '--mode', 'lockstep', '--compose', '--out', out,
                   '--no-baselines', '--domain-id', domain_id, '--inject-at', '12.0',
                   '--bag-compression', 'zstd', *sets)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _chunk_compressions(out / 'bag') == {'zstd'}
    scn = load_scenario(KAMALI, LOCKSTEP_SETS)
    graph = result_from_bag(out / 'bag', scn, 'lockstep')
    offline = system_of(scn).run_offline(scn)
    assert graph.steps == offline.steps == 10_000
    assert_bit_identical(graph, offline, scn.dt)
    run = json.loads((out / 'run.json').read_text())
    assert run['composed'] is True
    assert set(run['exit_codes']) == {'graph_container'}       # the recorder composed too
    assert all(code == 0 for code in run['exit_codes'].values()), (run['exit_codes'],
                                                                    run['hung_at_stop'])
    assert [(f.actuator, f.t, f.source) for f in graph.failures] == [
        ('u12', 5.0, 'schedule'), ('u21', 12.0, 'service')]


def test_composed_arms_lockstep_is_bit_identical_to_offline(tmp_path, domain_id,
                                                            compiled_kernels):
    out = tmp_path / 'arms'
    sets = ['scenario.duration=2.0', 'failures.times=[1.0]']
    proc = ftc_ros('run', ARMS, '--mode', 'lockstep', '--compose', '--out', out,
                   '--no-baselines', '--domain-id', domain_id,
                   *[a for s in sets for a in ('--set', s)])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scn = load_scenario(ARMS, sets)
    graph = result_from_bag(out / 'bag', scn, 'lockstep')
    offline = system_of(scn).run_offline(scn)
    assert graph.steps == offline.steps
    assert_bit_identical(graph, offline, scn.dt)


def test_offline_bag_compression_option(tmp_path):
    """Offline bags are zstd by default, plain with --bag-compression none; others refused."""
    short = ['--set', 'scenario.duration=0.5', '--no-baselines']
    for opt, want in (([], {'zstd'}), (['--bag-compression', 'none'], {''})):
        out = tmp_path / f'run{len(opt)}'
        proc = ftc_ros('run', KAMALI, '--out', out, *short, *opt)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert _chunk_compressions(out / 'bag') == want, opt
    proc = ftc_ros('run', KAMALI, '--out', tmp_path / 'bad', *short, '--bag-compression', 'lz4')
    assert proc.returncode == 2 and '--bag-compression' in proc.stderr
    assert not (tmp_path / 'bad').exists()


def _graph_node(domain_id):
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('observer', context=ctx)
    return rclpy, ctx, node


def test_container_nodes_are_separate_nodes_seen_from_another_process(procs, domain_id):
    """Each composed node has its name, its services, its own (node-scoped) parameters."""
    p = procs.start([node_exe('graph_container'), '--ros-args', '--params-file', KAMALI,
                     '-p', 'graph.wait_for_start:=true',
                     '-p', 'adaptive_controller:controller.freeze_time:=7.0'], 'container')
    rclpy, ctx, node = _graph_node(domain_id)
    try:
        t_end = time.monotonic() + 120
        names = set()
        while time.monotonic() < t_end and not set(NODES) <= names:
            assert p.poll() is None, p.log.read_text()
            names = {n for n, _ in node.get_node_names_and_namespaces()}
            time.sleep(0.2)
        assert set(NODES) <= names, names
        services = dict(node.get_service_names_and_types_by_node('failure_injector', '/'))
        for srv in ('inject', 'clear', 'list'):
            assert f'/failure_injector/{srv}' in services, services
        from rcl_interfaces.srv import GetParameters
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)

        def param(of: str, name: str):
            cli = node.create_client(GetParameters, f'/{of}/get_parameters')
            assert cli.wait_for_service(timeout_sec=30)
            fut = cli.call_async(GetParameters.Request(names=[name]))
            ex.spin_until_future_complete(fut, timeout_sec=30)
            assert fut.result() is not None, f'no answer from /{of}/get_parameters'
            return fut.result().values[0].double_value

        # the node-scoped override reached the controller only; the file's value the others
        assert param('adaptive_controller', 'controller.freeze_time') == 7.0
        assert param('plant_sim', 'controller.freeze_time') == 50.0
        assert param('reference_model', 'scenario.dt') == 0.0005
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    p.send_signal(2)
    assert p.wait(30) == 0, p.log.read_text()


def test_in_process_topics_still_reach_other_processes(procs, domain_id):
    """Messages between composed nodes go in-process; a subscriber elsewhere still gets them."""
    p = procs.start([node_exe('graph_container'), '--ros-args', '--params-file', KAMALI,
                     '-p', 'scenario.duration:=100.0'], 'container')
    rclpy, ctx, node = _graph_node(domain_id)
    from ftc_msgs.msg import ActuatorCommand, PlantState
    from rclpy.qos import QoSProfile
    got = {'state': [], 'applied': []}
    qos = QoSProfile(depth=1000)
    node.create_subscription(PlantState, '/plant/state', lambda m: got['state'].append(m.step),
                             qos)
    node.create_subscription(ActuatorCommand, '/actuators/applied',
                             lambda m: got['applied'].append(m.step), qos)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and min(len(v) for v in got.values()) < 200:
            assert p.poll() is None, p.log.read_text()
            ex.spin_once(timeout_sec=0.1)
        for name, steps in got.items():
            assert len(steps) >= 200, (name, len(steps))
            # the lockstep chain ran in-process meanwhile: consecutive steps (a resend of
            # a step is part of the protocol, a gap is not)
            seen = sorted(set(steps))
            assert seen[-1] - seen[0] + 1 == len(seen), (name, steps[:5], steps[-5:])
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    p.send_signal(2)
    assert p.wait(30) == 0, p.log.read_text()


def test_container_refuses_unknown_nodes_and_a_bad_file(tmp_path, domain_id):
    proc = subprocess.run([node_exe('graph_container'), '--nodes', 'plant_sim,oracle'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and '--nodes' in proc.stderr and 'oracle' in proc.stderr
    bad = tmp_path / 'bad.yaml'
    bad.write_text(KAMALI.read_text().replace('a_m: [1.0, 1.0]', 'a_m: [1.0, -1.0]'))
    proc = subprocess.run([node_exe('graph_container'), '--ros-args', '--params-file', str(bad)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert 'reference.a_m' in proc.stdout + proc.stderr


@pytest.mark.parametrize('args', [['--mode', 'offline']])
def test_compose_is_refused_offline(args, tmp_path):
    proc = ftc_ros('run', KAMALI, *args, '--compose', '--out', tmp_path / 'o')
    assert proc.returncode == 2 and '--compose' in proc.stderr
    assert not (tmp_path / 'o').exists()
