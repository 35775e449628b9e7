"""The live view in Foxglove: ``--foxglove`` on graph runs and replays, the shipped layout.

A WebSocket client (``websockets``, the sdk's subprotocol) connects to the server
on port 0 (the port read back from ``foxglove.json`` or the logged line), reads
the channel advertisements, subscribes and decodes the binary message frames
(opcode 1: subscription id u32, timestamp u64, CDR payload) with the advertised
``ros2msg`` schema (mcap_ros2's decoder, which knows nothing of ftc_ros). No
timing is asserted: every wait is for a condition, with a generous timeout.
"""
from __future__ import annotations

import asyncio
import json
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import CONFIG, KAMALI, kill_run_leftovers, node_exe
from ftc_ros import foxglove as fx
from ftc_ros.bag import CONTRACT_TOPICS
from ftc_ros.bag.types import msgdef_text, typestore

LAYOUT = CONFIG / 'foxglove' / 'ftc_ros.json'
#: every topic a graph run's live view must advertise
GRAPH_TOPICS = {f'/{t}': ty for t, ty in CONTRACT_TOPICS.items()} | {
    '/failures/state': 'ftc_msgs/msg/FailureState'}
#: subprotocols a client offers: the sdk's, and the protocol's older name
SUBPROTOCOLS = [fx.SUBPROTOCOL, 'foxglove.websocket.v1']
OP_MESSAGE_DATA = 1


def cli(*args, timeout=120, **kw):
    """``ftc-ros ARGS`` in a child process (captured)."""
    return subprocess.run([sys.executable, '-m', 'ftc_ros.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, **kw)


# --------------------------------------------------------------------------------------
# A Foxglove WebSocket client
# --------------------------------------------------------------------------------------

class LiveClient:
    """Connects, subscribes to every advertised channel, decodes what arrives (per topic)."""

    def __init__(self, port: int, name: str = 'client'):
        self.url = f'ws://127.0.0.1:{port}'
        self.name = name
        self.channels: dict[int, dict] = {}     # channel id -> advertisement
        self.decoders: dict[int, object] = {}
        self.messages: dict[str, list] = {}     # topic -> decoded messages, in arrival order
        self.stamps: list[int] = []             # frame timestamps (ns)
        self.server_info: dict = {}
        self.errors: list[str] = []
        self.ws = None
        self.task = None

    async def start(self) -> None:
        """Connect (retrying while the server is not there yet) and start reading."""
        import websockets
        deadline = time.monotonic() + 30
        while True:
            try:
                self.ws = await websockets.connect(self.url, subprotocols=SUBPROTOCOLS,
                                                   max_size=None, open_timeout=10)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        assert self.ws.subprotocol == fx.SUBPROTOCOL
        self.task = asyncio.ensure_future(self._read())

    async def _read(self) -> None:
        from mcap.records import Schema
        from mcap_ros2.decoder import DecoderFactory
        factory = DecoderFactory()
        try:
            async for frame in self.ws:
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op['op'] == 'serverInfo':
                        self.server_info = op
                    elif op['op'] == 'advertise':
                        subs = []
                        for ch in op['channels']:
                            self.channels[ch['id']] = ch
                            schema = Schema(id=ch['id'], name=ch['schemaName'],
                                            encoding=ch['schemaEncoding'],
                                            data=ch['schema'].encode())
                            self.decoders[ch['id']] = factory.decoder_for(ch['encoding'],
                                                                          schema)
                            subs.append({'id': ch['id'], 'channelId': ch['id']})
                        await self.ws.send(json.dumps({'op': 'subscribe',
                                                       'subscriptions': subs}))
                    elif op['op'] == 'unadvertise':
                        for cid in op['channelIds']:
                            self.channels.pop(cid, None)
                    continue
                if frame[0] != OP_MESSAGE_DATA:
                    continue
                sub_id, stamp = struct.unpack_from('<IQ', frame, 1)
                ch = self.channels.get(sub_id)      # subscription id = channel id here
                if ch is None:
                    continue
                self.stamps.append(stamp)
                msg = self.decoders[sub_id](bytes(frame[13:]))
                self.messages.setdefault(ch['topic'], []).append(msg)
        except Exception as exc:  # noqa: BLE001 - the connection closing at the end
            if not type(exc).__name__.startswith('Connection'):
                self.errors.append(f'{type(exc).__name__}: {exc}')

    def topics(self) -> dict[str, dict]:
        """Advertised channels by topic."""
        return {ch['topic']: ch for ch in self.channels.values()}

    def count(self, topic: str) -> int:
        """Messages received on a topic."""
        return len(self.messages.get(topic, ()))

    async def wait_for(self, what: str, cond, timeout: float = 45.0, alive=None) -> None:
        """Wait until cond() holds (AssertionError naming ``what`` after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while not cond():
            assert not self.errors, self.errors
            assert self.task is None or not self.task.done(), \
                f'{self.name}: connection closed while waiting for {what}'
            if alive is not None:
                alive()
            if time.monotonic() > deadline:
                got = {t: self.count(t) for t in self.topics()}
                raise AssertionError(f'{self.name}: no {what} after {timeout:g} s; '
                                     f'advertised and received: {got}')
            await asyncio.sleep(0.05)

    async def close(self) -> None:
        """Close the connection."""
        if self.ws is not None:
            await self.ws.close()
        if self.task is not None:
            await asyncio.wait([self.task], timeout=5)


def check_advertised(client: LiveClient, topics: dict[str, str]) -> None:
    """Each topic advertised with encoding cdr and its ros2msg schema as the bags store it."""
    adv = client.topics()
    for topic, msgtype in topics.items():
        ch = adv[topic]
        assert (ch['encoding'], ch['schemaEncoding'], ch['schemaName']) == \
            ('cdr', 'ros2msg', msgtype), ch
        assert ch['schema'] == msgdef_text(msgtype)


def increasing_steps(msgs) -> bool:
    """The steps go up: at least 4 rises, never down except to a replay loop's start.

    (Equal steps are a lockstep resend of a state that came late.)
    """
    steps = [int(m.step) for m in msgs]
    pairs = list(zip(steps, steps[1:]))
    return sum(b > a for a, b in pairs) >= 4 and all(b >= a or b < 200 for a, b in pairs)


def check_plant_states(msgs, dt: float) -> None:
    """Decoded plant/state messages are sane: sizes, finite values, stamp = step * dt."""
    import math
    assert increasing_steps(msgs), [m.step for m in msgs]
    for m in msgs:
        assert len(m.x) == 3 and len(m.y) == 2 and all(math.isfinite(v) for v in m.x)
        t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        assert abs(t - m.step * dt) < 1e-6, (t, m.step)


def frames_stamped_with_wall_time(client: LiveClient) -> None:
    """Frame timestamps are the wall clock (receive time in Foxglove), in ns."""
    assert client.stamps
    assert all(abs(s / 1e9 - time.time()) < 3600 for s in client.stamps)


# --------------------------------------------------------------------------------------
# Addresses, rate cap, refusals (no ROS graph)
# --------------------------------------------------------------------------------------

def test_addresses_parse_and_only_loopback_binds_unless_asked():
    assert fx.parse_address('8765') == ('127.0.0.1', 8765)
    assert fx.parse_address('0') == ('127.0.0.1', 0)
    assert fx.parse_address('127.0.0.1:0') == ('127.0.0.1', 0)
    assert fx.parse_address('localhost') == ('localhost', 8765)
    assert fx.parse_address('[::1]:9000') == ('::1', 9000)
    assert fx.parse_address('0.0.0.0:1') == ('0.0.0.0', 1)
    for bad in ('', 'host:port', '1.2.3.4:70000', '[::1', ':80'):
        with pytest.raises(fx.AddressError):
            fx.parse_address(bad)
    for host in ('127.0.0.1', '127.0.0.2', '::1', 'localhost'):
        assert fx.is_loopback(host), host
    for host in ('0.0.0.0', '192.168.1.10', '::', '8.8.8.8'):
        assert not fx.is_loopback(host), host
        with pytest.raises(fx.AddressError, match='--foxglove-allow-remote'):
            fx.check_address(f'{host}:0' if ':' not in host else f'[{host}]:0')
    # the server itself refuses too, and binds off loopback only when asked
    with pytest.raises(fx.AddressError, match='not a loopback address'):
        fx.LiveView('0.0.0.0', 0)
    live = fx.LiveView('0.0.0.0', 0, allow_remote=True)
    try:
        assert live.port > 0 and live.url == f'ws://0.0.0.0:{live.port}'
    finally:
        live.stop()
    from ftc_ros.cli import FOXGLOVE_DEFAULT
    assert FOXGLOVE_DEFAULT == fx.DEFAULT_ADDRESS


def test_rate_cap_per_channel_failures_always_and_latched_resent_on_subscribe():
    """50 Hz per channel on a fake clock; failures always; a late subscriber gets the latch."""
    now = [10**18]
    live = fx.LiveView('127.0.0.1', 0, rate=50.0, clock=lambda: now[0])
    try:
        state = live.add_topic('plant/state', 'ftc_msgs/msg/PlantState')
        events = live.add_topic('failures/events', 'ftc_msgs/msg/FailureEvent')
        latched = live.add_topic('failures/state', 'ftc_msgs/msg/FailureState', latched=True)
        assert live.add_topic('/x', 'nobody_msgs/msg/Unknown') is None
        store = typestore()
        from ftc_ros.bag.types import message
        raw = {t: bytes(store.serialize_cdr(message(t, step=1), t))
               for t in ('ftc_msgs/msg/PlantState',)}
        ev = bytes(store.serialize_cdr(message('ftc_msgs/msg/FailureEvent', actuator='u12',
                                               mode=1), 'ftc_msgs/msg/FailureEvent'))
        fs = bytes(store.serialize_cdr(message('ftc_msgs/msg/FailureState', step=7,
                                               names=['u11', 'u12'], modes=[0, 1]),
                                       'ftc_msgs/msg/FailureState'))
        for _ in range(100):               # 100 messages 1 ms apart: one per 20 ms goes out
            state(raw['ftc_msgs/msg/PlantState'])
            events(ev)
            now[0] += 1_000_000
        assert live.stats['/plant/state'] == [5, 95]
        assert live.stats['/failures/events'] == [100, 0]
        latched(fs)

        async def late_client():
            c = LiveClient(live.port, 'late')
            await c.start()
            await c.wait_for('the latched failures/state', lambda: c.count('/failures/state'))
            await c.close()
            return c
        c = asyncio.run(late_client())
        check_advertised(c, {'/plant/state': 'ftc_msgs/msg/PlantState',
                             '/failures/state': 'ftc_msgs/msg/FailureState',
                             '/failures/events': 'ftc_msgs/msg/FailureEvent'})
        got = c.messages['/failures/state'][0]
        assert (got.step, list(got.names), list(got.modes)) == (7, ['u11', 'u12'], [0, 1])
        assert c.stamps == [now[0]]
    finally:
        live.stop()


def test_bad_foxglove_options_are_refused_before_anything_starts(tmp_path, domain_id):
    out = tmp_path / 'run'
    p = cli('run', KAMALI, '--out', out, '--foxglove')                # offline (default)
    assert p.returncode == 2, p.stdout + p.stderr
    assert '--foxglove' in p.stderr and '--mode lockstep' in p.stderr
    assert 'ftc-ros replay' in p.stderr
    p = cli('run', KAMALI, '--mode', 'lockstep', '--out', out, '--foxglove', '0.0.0.0:0')
    assert p.returncode == 2 and '--foxglove-allow-remote' in p.stderr, p.stderr
    p = cli('run', KAMALI, '--mode', 'lockstep', '--out', out, '--foxglove-rate', '10')
    assert p.returncode == 2 and 'needs --foxglove' in p.stderr, p.stderr
    p = cli('run', KAMALI, '--mode', 'realtime', '--out', out, '--foxglove', '1:2:x')
    assert p.returncode == 2 and '--foxglove 1:2:x' in p.stderr, p.stderr
    assert not out.exists()
    p = cli('replay', tmp_path / 'nobag', '--foxglove', '192.168.1.10:8765')
    assert p.returncode == 2 and '--foxglove-allow-remote' in p.stderr, p.stderr
    # the recorder node refuses the same address (exit 2, naming the parameter)
    p = subprocess.run([node_exe('bag_recorder'), '--ros-args', '-p',
                        f'bag.path:={tmp_path / "bag"}', '-p', 'foxglove.address:=0.0.0.0:0'],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert 'foxglove.address' in p.stderr + p.stdout and not (tmp_path / 'bag').exists()


# --------------------------------------------------------------------------------------
# The shipped layout
# --------------------------------------------------------------------------------------

_PATH_TOKEN = re.compile(r'\.([A-Za-z_][A-Za-z0-9_]*)|\[(\d+|:|\d*:\d*)\]|\{([^}]*)\}')


def layout_paths(doc: dict) -> list[str]:
    """Every message path of a Foxglove layout (panels' paths, topic paths)."""
    out = []
    for panel_id, cfg in doc['configById'].items():
        for series in cfg.get('paths', []):
            out.append(series['value'])
        if 'topicPath' in cfg:
            out.append(cfg['topicPath'])
        assert panel_id.split('!')[0] in ('Plot', 'StateTransitions', 'RawMessages'), panel_id
    return out


def resolve(path: str, sizes: dict[str, int]) -> str:
    """Resolve a message path against the ftc_msgs schemas; returns the leaf's type.

    Topic, then ``.field``, ``[i]`` / ``[:]`` and ``{field==value}`` filters; every
    field must exist in its message type (msg_defs/msg/*.msg and the ROS base types
    of the type store), an index must follow an array and stay below ``sizes``.
    """
    from rosbags.interfaces import Nodetype
    m = re.match(r'(/[A-Za-z0-9_/]+)', path)
    assert m, path
    topic = m.group(1)
    assert topic in GRAPH_TOPICS, f'{path}: {topic} is not a topic the live view serves'
    fields = typestore().fielddefs
    cur = ('msg', GRAPH_TOPICS[topic])
    rest, last_field = path[m.end():], None
    while rest:
        t = _PATH_TOKEN.match(rest)
        assert t, f'{path}: cannot parse {rest!r}'
        rest = rest[t.end():]
        name, index, filt = t.groups()
        if filt is not None:
            assert cur[0] == 'msg', f'{path}: a filter on a non-message'
            key = re.split(r'==|!=|<=|>=|<|>', filt)[0].strip()
            assert key in dict(fields[cur[1]][1]), f'{path}: {cur[1]} has no field {key}'
        elif name is not None:
            assert cur[0] == 'msg', f'{path}: .{name} after a non-message'
            fdefs = dict(fields[cur[1]][1])
            assert name in fdefs, f'{path}: {cur[1]} has no field {name!r} ({sorted(fdefs)})'
            kind, detail = fdefs[name]
            last_field = name
            if kind == Nodetype.NAME:
                cur = ('msg', detail)
            elif kind == Nodetype.BASE:
                cur = ('base', detail[0])
            else:
                (sub_kind, sub_detail), _ = detail
                cur = ('array', sub_detail if sub_kind == Nodetype.NAME else sub_detail[0],
                       sub_kind == Nodetype.NAME)
        else:
            assert cur[0] == 'array', f'{path}: [{index}] after a field that is no array'
            if index.isdigit() and (topic, last_field) in sizes:
                assert int(index) < sizes[(topic, last_field)], \
                    f'{path}: index {index} beyond {sizes[(topic, last_field)]}'
            cur = ('msg', cur[1]) if cur[2] else ('base', cur[1])
    assert cur[0] in ('base', 'msg'), f'{path}: ends on an array'
    return cur[1]


def test_layout_message_paths_exist_in_the_schemas():
    from ftc_ros.scenario import load_scenario
    from ftc_ros.systems import system_of
    doc = json.loads(LAYOUT.read_text())
    assert set(doc) >= {'configById', 'layout', 'globalVariables', 'userNodes'}
    scn = load_scenario(KAMALI)
    system = system_of(scn)
    n = system.signal_sizes(scn)
    nu = len(scn.actuator_names)
    groups = len(system.controller(scn).estimate_names)
    sizes = {('/plant/state', 'x'): n['x'], ('/plant/state', 'y'): n['y'],
             ('/reference/state', 'y_m'): n['y_m'], ('/reference/state', 'r'): n['r'],
             ('/actuators/command', 'effort'): nu, ('/actuators/applied', 'effort'): nu,
             ('/controller/status', 'e'): n['y'], ('/controller/status', 'estimate_norms'):
             groups, ('/failures/state', 'modes'): nu}
    paths = layout_paths(doc)
    leaves = {p: resolve(p, sizes) for p in paths}
    numeric = {'float64', 'uint8', 'uint32', 'uint64'}
    for p, leaf in leaves.items():
        if p != '/failures/events':
            assert leaf in numeric, f'{p}: plots {leaf}'
    # what the issue asks the layout to show
    assert '/controller/status.e_norm' in paths
    for i in range(n['y']):
        assert {f'/plant/state.y[{i}]', f'/reference/state.y_m[{i}]'} <= set(paths)
    for j in range(nu):
        assert {f'/actuators/command.effort[{j}]', f'/actuators/applied.effort[{j}]',
                f'/failures/events{{index=={j}}}.applied_value'} <= set(paths)
    assert {f'/controller/status.estimate_norms[{i}]' for i in range(groups)} <= set(paths)
    assert '/failures/events' in paths
    # every panel is placed in the mosaic, and only those
    def panels(node):
        return [node] if isinstance(node, str) else panels(node['first']) + \
            panels(node['second'])
    assert sorted(panels(doc['layout'])) == sorted(doc['configById'])
    # the resolver itself refuses what does not exist
    for bad in ('/plant/state.z', '/plant/state.y', '/plant/state.y[5]', '/nope.x',
                '/failures/events{idx==0}.value', '/plant/state.step[0]'):
        with pytest.raises(AssertionError):
            resolve(bad, sizes)


# --------------------------------------------------------------------------------------
# Live: a lockstep run, a replay
# --------------------------------------------------------------------------------------

#: a lockstep run far longer than the test (it is stopped by SIGINT once the clients are
#: done), its scheduled failures far beyond; the test injects one through the service
LONG_RUN = ['scenario.duration=600.0', 'scenario.dt=0.002', 'failures.times=[500.0, 550.0]']
DT = 0.002


def _wait_file(path: Path, proc, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.log.read_text()[-3000:]
        assert time.monotonic() < deadline, f'no {path} after {timeout:g} s:\n' + \
            proc.log.read_text()[-3000:]
        time.sleep(0.05)
    return json.loads(path.read_text())


def _stop_run(proc, out: Path) -> None:
    """SIGINT the launcher (it stops the graph), then make sure no node process is left."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    kill_run_leftovers(out)                     # normally gone already


@pytest.mark.parametrize('compose', [True, False], ids=['composed', 'five_processes'])
def test_live_view_of_a_lockstep_run_two_clients(tmp_path, domain_id, procs, compose):
    out = tmp_path / 'run'
    sets = [a for s in LONG_RUN for a in ('--set', s)]
    run = procs.start([sys.executable, '-m', 'ftc_ros.cli', 'run', KAMALI, '--mode', 'lockstep',
                       *(['--compose'] if compose else []), '--out', out, '--no-baselines',
                       '--domain-id', domain_id, *sets, '--foxglove', '127.0.0.1:0'], 'run')
    try:
        info = _wait_file(out / 'foxglove.json', run)
        assert info['host'] == '127.0.0.1' and info['port'] > 0
        assert info['url'] == f'ws://127.0.0.1:{info["port"]}'
        assert info['layout'].endswith('config/foxglove/ftc_ros.json')

        async def scenario():
            a = LiveClient(info['port'], 'first client')
            await a.start()
            alive = lambda: None if run.poll() is None else pytest.fail(  # noqa: E731
                'the run ended:\n' + run.log.read_text()[-3000:])
            await a.wait_for('advertisement of the contract topics',
                             lambda: set(GRAPH_TOPICS) <= set(a.topics()), alive=alive)
            check_advertised(a, GRAPH_TOPICS)
            assert a.server_info['name'] == 'ftc_ros bag_recorder'
            await a.wait_for('plant states with rising steps',
                             lambda: increasing_steps(a.messages.get('/plant/state', [])) and
                             all(a.count(t) >= 3 for t in ('/controller/status',
                                                           '/actuators/applied',
                                                           '/reference/state')), alive=alive)
            # a failure injected through the service while the client watches
            inj = await asyncio.to_thread(cli, 'inject', '--actuator', 'u12', '--mode',
                                          'stuck', '--value', '-1.0', '--timeout', '30')
            assert inj.returncode == 0, inj.stdout + inj.stderr
            await a.wait_for('the failure event', lambda: a.count('/failures/events') and
                             a.count('/failures/state'), alive=alive)
            b = LiveClient(info['port'], 'second client')      # connects mid-run
            await b.start()
            await b.wait_for('advertisements, plant states and the latched failure set',
                             lambda: set(GRAPH_TOPICS) <= set(b.topics()) and
                             increasing_steps(b.messages.get('/plant/state', [])) and
                             b.count('/failures/state') and b.count('/controller/status') >= 3,
                             alive=alive)
            check_advertised(b, GRAPH_TOPICS)
            n_a = a.count('/plant/state')
            await a.wait_for('more messages after the second client came',
                             lambda: a.count('/plant/state') > n_a + 3, alive=alive)
            await b.close()
            await a.close()
            return a, b
        a, b = asyncio.run(scenario())
    finally:
        _stop_run(run, out)
    for c in (a, b):
        check_plant_states(c.messages['/plant/state'], DT)
        frames_stamped_with_wall_time(c)
        st = c.messages['/controller/status'][-1]
        assert list(st.estimate_names) == ['theta_1', 'theta_2', 'robust_integral']
        assert len(st.e) == 2 and st.controller == 'adaptive'
        cmd = c.messages['/actuators/applied'][-1]
        assert list(cmd.names) == ['u11', 'u12', 'u21', 'u22'] and len(cmd.effort) == 4
        fs = c.messages['/failures/state'][-1]
        assert list(fs.names) == ['u11', 'u12', 'u21', 'u22'] and list(fs.modes) == [0, 1, 0, 0]
    ev = a.messages['/failures/events'][0]
    assert (ev.actuator, ev.index, ev.mode, ev.value) == ('u12', 1, 1, -1.0)
    # the rate cap held the stream down: the bag got every step, the clients a share
    assert a.count('/plant/state') < b.messages['/plant/state'][-1].step
    log = (out / 'logs' / ('graph_container' if compose else 'bag_recorder')).with_suffix(
        '.log').read_text()
    assert re.search(r'foxglove: serving on ws://127\.0\.0\.1:\d+', log), log[-2000:]
    assert re.search(r'foxglove: \d+ messages forwarded, [1-9]\d* dropped', log), log[-2000:]


@pytest.fixture(scope='module')
def offline_bag(tmp_path_factory):
    """The bag of a 5 s offline run (10 000 steps)."""
    out = tmp_path_factory.mktemp('offline') / 'run'
    p = cli('run', KAMALI, '--out', out, '--set', 'scenario.duration=5.0', '--no-baselines',
            timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return out / 'bag'


def test_live_view_of_a_replay_two_clients(tmp_path, domain_id, procs, offline_bag):
    rp = procs.start([sys.executable, '-m', 'ftc_ros.cli', 'replay', offline_bag, '--loop',
                      '--foxglove', '127.0.0.1:0', '--foxglove-rate', '100'], 'replay')
    deadline = time.monotonic() + 90
    while not (m := re.search(r'foxglove: serving on ws://127\.0\.0\.1:(\d+)',
                              rp.log.read_text())):
        assert rp.poll() is None and time.monotonic() < deadline, rp.log.read_text()
        time.sleep(0.05)
    port = int(m.group(1))
    contract = {f'/{t}': ty for t, ty in CONTRACT_TOPICS.items()}

    async def scenario():
        a = LiveClient(port, 'first client')
        await a.start()
        await a.wait_for('advertisement of the contract topics',
                         lambda: set(contract) <= set(a.topics()))
        check_advertised(a, contract)
        await a.wait_for('plant states and controller status',
                         lambda: increasing_steps(a.messages.get('/plant/state', [])) and
                         a.count('/controller/status') >= 5)
        b = LiveClient(port, 'second client')
        await b.start()
        await b.wait_for('advertisements and plant states',
                         lambda: set(contract) <= set(b.topics()) and
                         increasing_steps(b.messages.get('/plant/state', [])))
        check_advertised(b, contract)
        await b.close()
        await a.close()
        return a, b
    try:
        a, b = asyncio.run(scenario())
    finally:
        rp.send_signal(signal.SIGINT)
        try:
            rp.wait(30)
        except subprocess.TimeoutExpired:
            rp.kill()
            rp.wait()
    for c in (a, b):
        check_plant_states(c.messages['/plant/state'], 5e-4)
        frames_stamped_with_wall_time(c)
        st = c.messages['/controller/status'][-1]
        assert st.e_norm >= 0 and len(st.estimate_norms) == 3
    log = rp.log.read_text()
    assert 'at most 100 msg/s per topic' in log
    assert re.search(r'foxglove: \d+ messages forwarded, [1-9]\d* dropped by the rate cap', log), \
        log[-2000:]
