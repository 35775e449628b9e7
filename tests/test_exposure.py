"""Exposure: LOCALHOST unless told otherwise, ~/inject and ~/clear only where discovery stays home.

The rule is one function, :func:`ftc_ros.nodes.common.exposure`; every node's main
(``run_nodes``) sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST when it is unset, and
the failure injector serves ``~/inject`` and ``~/clear`` in a wider set-up only with
``graph.allow_remote_inject:=true``. The services a node serves are seen through
rclpy's graph API from a test node (LOCALHOST, the test's own domain).
"""
from __future__ import annotations

import os
import time

import pytest

from conftest import KAMALI, node_exe
from ftc_ros.nodes.common import (DEFAULT_PROFILE_FILE, GRAPH_SCHEMA, LOCALHOST_NOTE, exposure,
                                  localhost_default)

RANGE = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
NOT_SERVED = '~/inject and ~/clear are NOT served'
EXPOSED = '~/inject and ~/clear are exposed beyond this host'
LOCAL = '~/inject and ~/clear served on this host only'
#: how each of the injector's lines on its services begins (logged once, at start-up)
SERVICES_LINE = '~/inject and ~/clear '


# -- (a) the rule --------------------------------------------------------------------------

@pytest.mark.parametrize('env, wider, cause', [
    ({}, True, f'{RANGE} unset'),
    ({RANGE: ''}, True, f'{RANGE} unset'),
    ({RANGE: 'SUBNET'}, True, f'{RANGE}=SUBNET'),
    ({RANGE: 'SYSTEM_DEFAULT'}, True, f'{RANGE}=SYSTEM_DEFAULT'),
    ({RANGE: 'LOCALHOST'}, False, f'{RANGE}=LOCALHOST'),
    ({RANGE: 'OFF'}, False, f'{RANGE}=OFF'),
    # rcl compares case-sensitively and takes any other value as LOCALHOST (with a warning)
    ({RANGE: 'subnet'}, False, f'{RANGE}=subnet'),
    ({RANGE: 'LOCALHOST', 'ROS_STATIC_PEERS': '127.0.0.1'}, True, 'ROS_STATIC_PEERS=127.0.0.1'),
    ({RANGE: 'LOCALHOST', 'ROS_STATIC_PEERS': ' 10.0.0.2 ; ;host.lan'}, True,
     'ROS_STATIC_PEERS=10.0.0.2;host.lan'),
    ({RANGE: 'LOCALHOST', 'ROS_STATIC_PEERS': ' ; '}, False, 'no static peers'),
    # rcl ignores the static peers when automatic discovery is OFF
    ({RANGE: 'OFF', 'ROS_STATIC_PEERS': '10.0.0.2'}, False, f'{RANGE}=OFF'),
    ({RANGE: 'LOCALHOST', 'FASTDDS_DEFAULT_PROFILES_FILE': '/etc/p.xml'}, True,
     'FASTDDS_DEFAULT_PROFILES_FILE=/etc/p.xml'),
    ({RANGE: 'LOCALHOST', 'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/p.xml'}, True,
     'FASTRTPS_DEFAULT_PROFILES_FILE=/etc/p.xml'),
    ({RANGE: 'OFF', 'ROS_DISCOVERY_SERVER': '10.0.0.2:11811'}, True,
     'ROS_DISCOVERY_SERVER=10.0.0.2:11811'),
    ({RANGE: 'LOCALHOST', 'FASTDDS_DEFAULT_PROFILES_FILE': ''}, False, 'no Fast DDS profile'),
    # the QoS switch alone brings no profile
    ({RANGE: 'LOCALHOST', 'RMW_FASTRTPS_USE_QOS_FROM_XML': '1'}, False, 'no Fast DDS profile'),
    ({RANGE: 'SUBNET', 'ROS_STATIC_PEERS': '10.0.0.2'}, True,
     f'{RANGE}=SUBNET; ROS_STATIC_PEERS=10.0.0.2'),
])
def test_exposure_rule(tmp_path, env, wider, cause):
    got, reason = exposure(env, cwd=str(tmp_path))
    assert got is wider, reason
    assert cause in reason, reason


def test_exposure_profile_in_working_directory(tmp_path):
    """Fast DDS loads DEFAULT_FASTDDS_PROFILES.xml from the working directory (not if skipped)."""
    env = {RANGE: 'LOCALHOST'}
    (tmp_path / DEFAULT_PROFILE_FILE).write_text('<profiles/>')
    wider, reason = exposure(env, cwd=str(tmp_path))
    assert wider and DEFAULT_PROFILE_FILE in reason, reason
    assert not exposure({**env, 'SKIP_DEFAULT_XML_FILE': '1'}, cwd=str(tmp_path))[0]


@pytest.mark.parametrize('before, after, changed', [
    ({}, 'LOCALHOST', True), ({RANGE: ''}, 'LOCALHOST', True),
    ({RANGE: 'SUBNET'}, 'SUBNET', False), ({RANGE: 'OFF'}, 'OFF', False),
])
def test_localhost_default(before, after, changed):
    env = dict(before)
    assert localhost_default(env) is changed
    assert env[RANGE] == after


def test_allow_remote_inject_is_a_graph_key_ftc_ros_run_passes_on():
    from ftc_ros.launch import _override_text, graph_overrides
    f = GRAPH_SCHEMA['graph.allow_remote_inject']
    assert f.kind == 'bool' and f.default is False and f.doc
    gp = graph_overrides(['graph.allow_remote_inject=true'], 'lockstep')
    assert gp == {'graph.allow_remote_inject': True}
    # the text Graph puts behind -p for every node
    assert _override_text(gp['graph.allow_remote_inject']) == 'true'


def test_launcher_refuses_inject_in_a_wider_setup(tmp_path, monkeypatch, compiled_kernels):
    """--inject-at needs ~/inject: refused before any node starts, with the way out."""
    from ftc_ros.launch import GraphError, run_graph
    from ftc_ros.scenario import load_scenario
    monkeypatch.setenv('ROS_STATIC_PEERS', '127.0.0.1')
    (tmp_path / 'run').mkdir()
    with pytest.raises(GraphError, match='graph.allow_remote_inject=true') as exc:
        run_graph(load_scenario(KAMALI), tmp_path / 'run', inject=[60.0], domain_id=1)
    assert 'ROS_STATIC_PEERS=127.0.0.1' in str(exc.value)
    assert not (tmp_path / 'run' / 'pids.json').exists()      # no node was started


# -- (b), (c) a real injector process ------------------------------------------------------

def _start_injector(procs, name, env=None, unset=(), args=()):
    """The injector with the Kamali scenario; ``unset``: variables removed from its env."""
    saved = {k: os.environ.pop(k) for k in unset if k in os.environ}
    try:
        return procs.start([node_exe('failure_injector'), '--ros-args', '--params-file', KAMALI,
                            *args], name, env=env)
    finally:
        os.environ.update(saved)


@pytest.fixture
def observer(domain_id):
    """A test node in the test's domain (LOCALHOST: conftest)."""
    import rclpy
    assert os.environ[RANGE] == 'LOCALHOST' and not os.environ.get('ROS_STATIC_PEERS')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('exposure_observer', context=ctx)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def _served(node, proc, timeout=90.0):
    """The injector's service names, once the graph shows ~/list and it logged its services.

    ~/list is created after ~/inject and ~/clear, and a node's graph entry is sent whole
    each time it changes: once ~/list is seen, a missing ~/inject is not a late one.
    """
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.log.read_text()
        names = {n for n, ns in node.get_node_names_and_namespaces() if ns == '/'}
        if 'failure_injector' in names:
            services = {s for s, _ in
                        node.get_service_names_and_types_by_node('failure_injector', '/')}
            if '/failure_injector/list' in services and SERVICES_LINE in proc.log.read_text():
                return services
        time.sleep(0.1)
    raise AssertionError(f'no /failure_injector/list after {timeout} s:\n{proc.log.read_text()}')


def test_unset_range_becomes_localhost_and_inject_is_served(procs, observer):
    """An injector started without the variable takes LOCALHOST, says so, serves ~/inject."""
    p = _start_injector(procs, 'unset', unset=(RANGE,))
    services = _served(observer, p)     # seen from a LOCALHOST node: it is on LOCALHOST
    assert {'/failure_injector/inject', '/failure_injector/clear'} <= services, services
    log = p.log.read_text()
    assert LOCALHOST_NOTE in log, log
    assert f'{LOCAL} ({RANGE}=LOCALHOST' in log, log
    assert NOT_SERVED not in log and EXPOSED not in log, log


@pytest.mark.parametrize('allow', [False, True])
def test_static_peers_serve_inject_only_when_allowed(procs, observer, allow):
    """ROS_STATIC_PEERS=127.0.0.1 is wider: ~/inject and ~/clear need allow_remote_inject."""
    args = ['-p', 'graph.allow_remote_inject:=true'] if allow else []
    p = _start_injector(procs, 'peers', env={RANGE: 'LOCALHOST', 'ROS_STATIC_PEERS': '127.0.0.1'},
                        args=args)
    services = _served(observer, p)
    log = p.log.read_text()
    assert LOCALHOST_NOTE not in log, log      # the range was set: left as it is
    inject = {'/failure_injector/inject', '/failure_injector/clear'}
    if allow:
        assert inject <= services, services
        assert EXPOSED in log and 'ROS_STATIC_PEERS=127.0.0.1' in log, log
    else:
        assert not inject & services, services
        assert NOT_SERVED in log and 'graph.allow_remote_inject:=true' in log, log
        assert 'ROS_STATIC_PEERS=127.0.0.1' in log, log
