"""The package as ROS 2 sees it: ament index, executables, interfaces over DDS, CLI."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import CONFIG, KAMALI

EXECUTABLES = ['plant_sim', 'failure_injector', 'adaptive_controller', 'reference_model',
               'bag_recorder', 'bag_player', 'ftc-ros']


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_executable_resolves_like_ros2_run_and_starts_with_help(exe):
    from ament_index_python import get_package_prefix, get_package_share_directory
    prefix = Path(get_package_prefix('ftc_ros'))
    path = prefix / 'lib' / 'ftc_ros' / exe
    assert path.is_file() and os.access(path, os.X_OK)
    assert not str(path).startswith(str(Path(sys.prefix) / 'bin'))
    share = Path(get_package_share_directory('ftc_ros'))
    assert (share / 'package.xml').exists() and (share / 'config' / 'kamali2017.yaml').exists()
    proc = subprocess.run([str(path), '--help'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip()


ECHO = r"""
import sys, rclpy
from rclpy.node import Node
from ftc_msgs.msg import PlantState, FailureEvent
from ftc_msgs.srv import InjectFailure
rclpy.init()
n = Node('echo')
pub = n.create_publisher(PlantState, 'echo', 10)
ev = n.create_publisher(FailureEvent, 'echo_event', 10)
n.create_subscription(PlantState, 'ping', lambda m: pub.publish(m), 10)
def srv(req, resp):
    resp.accepted = req.mode == InjectFailure.Request.MODE_STUCK and req.now
    resp.message = f'{req.actuator}:{req.value}:{req.start_time}'
    resp.event_id = 42
    e = FailureEvent(actuator=req.actuator, mode=req.mode, value=req.value, source=1)
    ev.publish(e)
    return resp
n.create_service(InjectFailure, 'inject', srv)
print('ready', flush=True)
try:
    rclpy.spin(n)
except Exception:
    pass
"""


def test_messages_and_inject_service_round_trip_between_processes(procs, domain_id, tmp_path):
    script = tmp_path / 'echo.py'
    script.write_text(ECHO)
    procs.start([sys.executable, script], 'echo')
    import rclpy
    from ftc_msgs.msg import FailureEvent, PlantState
    from ftc_msgs.srv import InjectFailure
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('pinger', context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got, events = [], []
    node.create_subscription(PlantState, 'echo', got.append, 10)
    node.create_subscription(FailureEvent, 'echo_event', events.append, 10)
    pub = node.create_publisher(PlantState, 'ping', 10)
    cli = node.create_client(InjectFailure, 'inject')
    try:
        assert cli.wait_for_service(timeout_sec=30)
        t_end = time.monotonic() + 30
        while (pub.get_subscription_count() == 0 or
               node.count_publishers('echo') == 0) and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        msg = PlantState(step=2 ** 40 + 3, x=[0.1, -2.5e-300, 7.0], y=[1.0, 2.0], status=2)
        msg.header.stamp.sec = 12
        msg.header.stamp.nanosec = 345
        while not got and time.monotonic() < t_end:
            pub.publish(msg)
            ex.spin_once(timeout_sec=0.2)
        assert got and got[0] == msg
        req = InjectFailure.Request(actuator='u12', mode=InjectFailure.Request.MODE_STUCK,
                                    value=-1.0, now=True, start_time=0.0)
        fut = cli.call_async(req)
        ex.spin_until_future_complete(fut, timeout_sec=10)
        resp = fut.result()
        assert resp.accepted and resp.event_id == 42 and resp.message == 'u12:-1.0:0.0'
        while not events and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.1)
        assert events[0].actuator == 'u12' and events[0].value == -1.0
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, '-m', 'ftc_ros.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def test_check_passes_on_the_paper_scenario():
    proc = cli('check', KAMALI)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'assumptions hold for every reachable pattern' in proc.stdout


def test_run_refuses_a_scenario_that_violates_the_assumptions(tmp_path):
    proc = cli('run', KAMALI, '--out', tmp_path / 'x', '--set', 'controller.sign_d=[1, 1]',
               '--no-baselines')
    assert proc.returncode == 1
    assert 'A6' in proc.stderr and '--force' in proc.stderr
    assert not (tmp_path / 'x' / 'bag').exists()


def test_offline_run_writes_bag_and_report_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / 'r'
    proc = cli('run', KAMALI, '--out', out, '--set', 'scenario.duration=70.0', '--no-baselines')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for f in ('outputs.png', 'error.png', 'states.png', 'inputs.png', 'estimates.png',
              'metrics.json'):
        assert (out / 'report' / f).stat().st_size > 1000
    assert (out / 'bag' / 'metadata.yaml').exists()
    again = cli('run', KAMALI, '--out', out, '--set', 'scenario.duration=1.0')
    assert again.returncode == 2 and 'already holds' in again.stderr


def test_ros_arguments_are_stripped_and_a_bad_bag_path_is_refused(tmp_path):
    proc = cli('check', KAMALI, '--ros-args', '-p', 'x:=1', '--')
    assert proc.returncode == 0, proc.stderr
    proc = cli('replay', tmp_path)
    assert proc.returncode == 2 and 'not a rosbag2 bag directory' in proc.stderr


@pytest.mark.parametrize('cfg', sorted(CONFIG.glob('*.yaml')), ids=lambda p: p.name)
def test_every_shipped_scenario_passes_check(cfg):
    proc = cli('check', cfg)
    assert proc.returncode == 0, proc.stdout + proc.stderr
