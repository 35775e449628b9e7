"""Live recording, replay, repair, controller-in-the-loop and reports of bags.

Bags from offline, lockstep and realtime runs are read back by two independent
readers (rosbags; mcap + mcap_ros2), every message decoded and the counts
compared with metadata.yaml. Messages are compared after decoding, never as
bytes. No test asserts on wall-clock durations; processes are awaited by what
they publish or write, never by fixed sleeps.
"""
from __future__ import annotations

import argparse
import collections
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import KAMALI, node_exe
from ftc_ros import bag, bag_tools

LOCKSTEP_SETS = ['scenario.dt=0.01', 'scenario.duration=3.0']


@pytest.fixture
def domain_id(domain_id):
    """The conftest's domain, or FTC_ROS_TEST_DOMAIN where other graphs share the machine."""
    env = os.environ.get('FTC_ROS_TEST_DOMAIN')
    if env:
        os.environ['ROS_DOMAIN_ID'] = env
        return int(env)
    return domain_id


def ftc_ros(*args, timeout=600):
    """Run the ftc-ros command line in a child process."""
    return subprocess.run([sys.executable, '-m', 'ftc_ros.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------

def plain(m):
    """A decoded message (rosbags or mcap_ros2) as plain Python values."""
    if hasattr(m, '__dataclass_fields__'):
        return {k: plain(getattr(m, k)) for k in m.__dataclass_fields__
                if not k.isupper() and not k.startswith('__')}
    if isinstance(m, np.ndarray):
        return m.tolist()
    if isinstance(m, (list, tuple)):
        return [plain(x) for x in m]
    return m


def per_topic(path):
    """Map topic -> [decoded message, ...] in log-time order (ftc_ros's reader)."""
    out = collections.defaultdict(list)
    for topic, _, msg in bag.read_messages(path):
        out[topic].append(plain(msg))
    return out


def check_readers(path):
    """Check rosbags and mcap + mcap_ros2 decode every message, counts as in metadata.yaml."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    path = Path(path)
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    want = {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']}
    assert meta['message_count'] == sum(want.values())
    by_rosbags = collections.Counter()
    with AnyReader([path]) as reader:     # the bag's own schemas, no ftc_ros types
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            by_rosbags[conn.topic] += 1
    by_mcap = collections.Counter()
    for name in meta['relative_file_paths']:
        with open(path / name, 'rb') as fh:
            for _, channel, _, decoded in make_reader(
                    fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                assert decoded is not None
                by_mcap[channel.topic] += 1
    nonzero = {t: n for t, n in want.items() if n}
    assert dict(by_rosbags) == nonzero
    assert dict(by_mcap) == nonzero
    return want


def tree(root):
    """Every file under root with its size and hash (to show nothing was touched)."""
    out = {}
    for p in sorted(Path(root).rglob('*')):
        if p.is_file():
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[str(p.relative_to(root))] = 'dir'
    return out


def plant_steps(path):
    return [m['step'] for m in per_topic(path)['/plant/state'] if m['status'] == 0]


def kamali_offline_bag(tmp_path, sets=('scenario.duration=2.0',), name='off'):
    """An offline run written as `ftc-ros run --mode offline` writes it, the params recorded."""
    from ftc_ros.systems.kamali.engine import run_offline
    from ftc_ros.params import to_params_yaml
    from ftc_ros.scenario import load_scenario
    scn = load_scenario(KAMALI, list(sets))
    res = run_offline(scn)
    path = bag.write_result(res, tmp_path / name, scenario_text=to_params_yaml(dict(scn.params)),
                            compression='zstd')
    return path, scn, res


# ---------------------------------------------------------------------------------------
# no ROS graph
# ---------------------------------------------------------------------------------------

def test_step_of_reads_the_step_after_any_frame_id_and_gaps_are_counted():
    from ftc_msgs.msg import ActuatorCommand, PlantState
    from rclpy.serialization import serialize_message
    for frame in ('', 'a', 'ab', 'abc', 'abcd', 'world', 'x' * 13):
        for cls in (PlantState, ActuatorCommand):
            msg = cls()
            msg.header.frame_id = frame
            msg.header.stamp.sec = 3
            msg.step = 2 ** 40 + len(frame)
            assert bag_tools.step_of(serialize_message(msg)) == 2 ** 40 + len(frame)
    assert bag_tools.step_of(b'\x00\x01\x00\x00') is None
    g = bag_tools.StepGaps()
    for s in [0, 1, 2, 2, 5, 6, 10, 9, 11]:
        g.add(s)
    assert g.as_dict() == {'messages': 9, 'first_step': 0, 'last_step': 11,
                           'missing_steps': 2 + 3, 'gaps': 2, 'repeats': 2}


def test_qos_mapping_offered_recorded_replayed():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from ftc_ros.nodes.common import control_qos, events_qos
    prof = [bag_tools.qos_dict(control_qos('lockstep'))]
    assert prof[0]['reliability'] == 'reliable' and prof[0]['history'] == 'keep_all'
    assert prof[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807} or \
        prof[0]['deadline'] == {'sec': 0, 'nsec': 0}
    q = bag_tools.replay_qos(prof)
    assert (q.reliability, q.history) == (ReliabilityPolicy.RELIABLE, HistoryPolicy.KEEP_ALL)
    rt = [bag_tools.qos_dict(control_qos('realtime'))]
    q = bag_tools.replay_qos(rt)
    assert q.reliability == ReliabilityPolicy.BEST_EFFORT
    assert bag_tools.recording_qos(rt).reliability == ReliabilityPolicy.BEST_EFFORT
    # discovery reports history unknown: reliable volatile -> KEEP_ALL, latched -> deep keep-last
    unknown = [{**prof[0], 'history': 'unknown', 'depth': 0}]
    assert bag_tools.replay_qos(unknown).history == HistoryPolicy.KEEP_ALL
    ev = [{**bag_tools.qos_dict(events_qos()), 'history': 'unknown', 'depth': 0}]
    q = bag_tools.replay_qos(ev)
    assert q.durability == DurabilityPolicy.TRANSIENT_LOCAL and q.depth >= 1000
    # a best-effort publisher among reliable ones: the recorder must subscribe best effort
    mixed = prof + rt
    assert bag_tools.recording_qos(mixed).reliability == ReliabilityPolicy.BEST_EFFORT
    assert bag_tools.recording_qos(prof).history == HistoryPolicy.KEEP_ALL
    assert isinstance(bag_tools.replay_qos([]), QoSProfile)


def _killed_copy(tmp_path, name='killed', steps=3000):
    """A bag whose writer died (the .mcap as a killed process leaves it), and what it wrote."""
    path = tmp_path / name
    w = bag.BagWriter(path, scenario_text='name: killed\n', provenance={'who': 'test'})
    w.add_topic('plant/state', 'ftc_msgs/msg/PlantState', bag.qos_yaml(history='keep_all'))
    w.add_topic('actuators/applied', 'ftc_msgs/msg/ActuatorCommand')
    for k in range(steps):
        t = k * 1_000_000
        w.write('plant/state', t, bag.message('ftc_msgs/msg/PlantState', step=k,
                                              x=np.full(3, k * 0.5), y=[1.0, 2.0]))
        w.write('actuators/applied', t, bag.message('ftc_msgs/msg/ActuatorCommand', step=k,
                                                    names=['a', 'b'], effort=[k, -k]))
    written, buffered = w.message_count, w.buffered_messages
    data = w.mcap_path.read_bytes()
    w._file.close()                     # never closed: no summary, no metadata.yaml
    w._closed = True
    w.mcap_path.write_bytes(data)
    return path, written, buffered


def test_repair_rebuilds_a_killed_writers_bag(tmp_path):
    path, written, buffered = _killed_copy(tmp_path)
    with pytest.raises(bag.BagError, match='no metadata.yaml'):
        bag.read_info(path)
    rep = bag.repair_bag(path)
    assert rep['repaired'] and rep['recovered_messages'] == written - buffered
    assert rep['recovered_messages'] > 0.9 * written
    want = check_readers(path)
    assert want['/plant/state'] == rep['topics']['/plant/state']
    msgs = per_topic(path)
    assert [m['step'] for m in msgs['/plant/state']] == list(range(len(msgs['/plant/state'])))
    assert msgs['/ftc/scenario'][0]['data'] == 'name: killed\n'
    info = bag.read_info(path)
    assert info['custom_data'][bag.META_SCENARIO] == 'name: killed\n'
    assert json.loads(info['custom_data'][bag.META_PROVENANCE]) == {'who': 'test'}
    assert json.loads(info['custom_data'][bag.META_REPAIR])['recovered_messages'] == \
        rep['recovered_messages']
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles'][0]
           for t in meta['topics_with_message_count']}
    assert qos['/plant/state']['history'] == 'keep_all'      # the channel's QoS is kept
    assert (path / 'killed_0.mcap.damaged').exists()
    again = bag.repair_bag(path)                   # intact now: nothing to do
    assert not again['repaired'] and 'intact' in again['message']
    before = tree(tmp_path)
    assert bag_tools.cmd_repair(argparse.Namespace(bag=str(path))) == 0
    assert tree(tmp_path) == before


def test_repair_uses_the_projects_definitions_when_the_file_has_none(tmp_path):
    """A writer that registered schemas without definitions, killed mid-way."""
    from mcap.writer import CompressionType, Writer
    store = bag.typestore()
    path = tmp_path / 'nodefs'
    path.mkdir()
    mcap = path / 'nodefs_0.mcap'
    with open(mcap, 'wb') as f:
        w = Writer(f, compression=CompressionType.NONE, chunk_size=4096)
        w.start('ros2', 'test')
        sid = w.register_schema('ftc_msgs/msg/PlantState', 'ros2msg', b'')
        cid = w.register_channel('/plant/state', 'cdr', sid)
        for k in range(500):
            raw = bytes(store.serialize_cdr(bag.message('ftc_msgs/msg/PlantState', step=k,
                                                        x=[k * 1.0]), 'ftc_msgs/msg/PlantState'))
            w.add_message(cid, k * 1000, raw, k * 1000)
        w.finish()
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) * 2 // 3])           # cut: no footer, a partial chunk
    rep = bag.repair_bag(path)
    assert rep['own_definitions'] == ['/plant/state']
    assert 0 < rep['recovered_messages'] < 500 and rep['lost_bytes'] > 0
    check_readers(path)                                   # mcap_ros2 needs the definition
    steps = [m['step'] for m in per_topic(path)['/plant/state']]
    assert steps == list(range(rep['recovered_messages']))


def _unknown_type_bag(tmp_path):
    from mcap.writer import CompressionType, Writer
    path = tmp_path / 'unknown'
    path.mkdir()
    with open(path / 'unknown_0.mcap', 'wb') as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start('ros2', 'test')
        sid = w.register_schema('foo_msgs/msg/Bar', '', b'')
        cid = w.register_channel('/bar', 'cdr', sid)
        w.add_message(cid, 5, b'\x00\x01\x00\x00\x01\x00\x00\x00', 5)
        w.finish()
    return path


def test_bad_input_gives_a_clear_error_and_changes_nothing(tmp_path, capsys):
    good, _, _ = kamali_offline_bag(tmp_path, name='good')
    plain_dir = tmp_path / 'plain'
    plain_dir.mkdir()
    (plain_dir / 'notes.txt').write_text('hello')
    text_file = tmp_path / 'notes.txt'
    text_file.write_text('not a bag')
    fake = tmp_path / 'fake'
    fake.mkdir()
    (fake / 'fake_0.mcap').write_bytes(b'PK\x03\x04' + b'\x00' * 100)
    cut = tmp_path / 'cut'
    shutil.copytree(good, cut)
    data = (good / 'good_0.mcap').read_bytes()
    (cut / 'good_0.mcap').write_bytes(data[:len(data) // 2])
    unknown_dir = _unknown_type_bag(tmp_path)
    unknown = unknown_dir / 'unknown_0.mcap'
    used_out = tmp_path / 'used_out'
    used_out.mkdir()
    (used_out / 'keep.txt').write_text('mine')
    backup_clash = tmp_path / 'clash'
    shutil.copytree(cut, backup_clash)
    (backup_clash / 'good_0.mcap.damaged').write_text('an earlier backup')

    def replay(p, **kw):
        ns = argparse.Namespace(bag=str(p), rate=1.0, loop=False, topics=None, start_offset=0.0,
                                clock=False, wait_for_subscribers=0)
        vars(ns).update(kw)
        return bag_tools.cmd_replay(ns)

    def repair(p):
        return bag_tools.cmd_repair(argparse.Namespace(bag=str(p)))

    def check(p):
        return bag_tools.cmd_check_controller(argparse.Namespace(
            bag=str(p), set=[], scenario=None, controller=None, atol=0.0, rtol=0.0, json=None))

    def report(p, out=None):
        try:
            bag_tools.write_bag_report(p, out or tmp_path / 'new_report')
        except (bag.BagError, FileExistsError) as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
        return 0

    cases = [
        (replay, tmp_path / 'missing', 'no such bag'),
        (replay, plain_dir, 'not a rosbag2 bag directory'),
        (replay, text_file, 'not a bag'),
        (replay, fake, 'not a rosbag2 bag directory|not an MCAP file'),
        (replay, cut, 'truncated'),
        (replay, unknown, "unknown message type 'foo_msgs/msg/Bar'"),
        (lambda p: replay(p, topics=['/nope']), good, 'no topic /nope'),
        (lambda p: replay(p, rate=0.0), good, 'rate: expected a positive number'),
        (lambda p: replay(p, start_offset=99.0), good, 'beyond the bag'),
        (repair, tmp_path / 'missing', 'no such bag'),
        (repair, plain_dir, 'no .mcap file'),
        (repair, text_file, 'not a bag'),
        (repair, fake, 'not an MCAP file'),
        (repair, unknown_dir, "unknown message type 'foo_msgs/msg/Bar'"),
        (repair, backup_clash, 'exists already'),
        (check, plain_dir, 'not a rosbag2 bag directory'),
        (check, cut, 'truncated'),
        (check, unknown, 'unknown message type'),
        (report, cut, 'truncated'),
        (report, unknown, 'unknown message type'),
        (report, text_file, 'not a bag'),
        (lambda p: report(p, used_out), good, 'exists already and is not empty'),
    ]
    before = tree(tmp_path)
    for func, path, message in cases:
        capsys.readouterr()
        assert func(path) == 2, (path, message)
        err = capsys.readouterr().err
        assert __import__('re').search(message, err), (path, message, err)
    assert tree(tmp_path) == before


def test_offline_bag_check_controller_report_and_readers(tmp_path):
    path, scn, res = kamali_offline_bag(tmp_path, sets=('scenario.duration=2.0',
                                                        'failures.times=[0.5, 1.0]'))
    check_readers(path)
    out = bag_tools.check_controller(path)
    assert out['equal'] and out['steps'] == res.steps == 4000 and out['max_abs_diff'] == 0.0
    # a changed adaptation gain: the commands part from the first adapted step on
    changed = bag_tools.check_controller(path, ['controller.gamma=[200.0, 20.0]'])
    assert not changed['equal']
    assert changed['first_difference']['step'] == 1
    assert changed['max_abs_diff'] > 1e-3
    # a baseline in place of the adaptive law differs too; a tolerance hides tiny changes
    assert not bag_tools.check_controller(path, kind='fixed')['equal']
    tiny = bag_tools.check_controller(path, ['controller.gamma_i=[0.0100000001, 0.01]'])
    assert not tiny['equal']
    assert bag_tools.check_controller(path, ['controller.gamma_i=[0.0100000001, 0.01]'],
                                      atol=1e-6)['equal']
    proc = ftc_ros('bag', 'check-controller', path, '--set', 'controller.gamma=[200.0, 20.0]',
                   '--json', tmp_path / 'cc.json')
    assert proc.returncode == 1, proc.stderr
    assert 'differ first at step 1' in proc.stdout
    assert json.loads((tmp_path / 'cc.json').read_text())['first_difference']['step'] == 1
    proc = ftc_ros('report', path, '--out', tmp_path / 'rep', '--csv')
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / 'rep' / 'metrics.json').read_text())
    assert metrics['steps'] == 4000 and len(metrics['failures']) == 2
    rows = (tmp_path / 'rep' / 'series.csv').read_text().splitlines()
    assert len(rows) == 4001


def test_a_lockstep_bag_that_lost_its_end_is_never_reported_ok(tmp_path):
    from ftc_ros.bag import result_from_bag
    from ftc_ros.launch import check_bag_complete
    path, scn, res = kamali_offline_bag(tmp_path, sets=('scenario.duration=0.5',))
    whole = result_from_bag(path, scn, 'lockstep')
    K = whole.steps          # the offline bag's last state carries FINISHED: K = 999 of 1000
    assert K >= res.steps - 1 and whole.status == 'ok'
    check_bag_complete(whole, K)
    assert whole.status == 'ok', whole.message
    short = result_from_bag(path, scn, 'lockstep')
    check_bag_complete(short, K + 3, path)          # the plant ran 3 steps the bag lacks
    assert short.status == 'error'
    assert f'steps 0..{K - 1} of the {K + 3}' in short.message
    # which topics lack which steps (the bag holds 0..K: its last state is the FINISHED one)
    for rel in ('plant/state', 'actuators/applied', 'actuators/command', 'reference/state'):
        assert f'{rel} lacks 2 (the first {K + 1}, the last {K + 2})' in short.message


def _graph_like_bag(path, end_status):
    """A bag as the recorder leaves it: resends, a gap, a BAD_INPUT status, a watchdog event."""
    dt_ns = 10_000_000
    names = ['a', 'b']
    with bag.BagWriter(path) as w:
        for topic, ty in bag.CONTRACT_TOPICS.items():
            w.add_topic(topic, ty)

        def head(k):
            return {'stamp': bag.stamp(k * dt_ns)}
        for k in [0, 1, 1, 2, 3, 5, 6]:       # step 1 resent (the later message wins), 4 lost
            t = k * dt_ns
            x = [k + 0.5, -k] if k != 1 else [9.0, 9.0]
            w.write('plant/state', t, bag.message('ftc_msgs/msg/PlantState', header=head(k),
                                                  step=k, x=x, y=[k * 1.0]))
            w.write('reference/state', t, bag.message('ftc_msgs/msg/ReferenceState',
                                                      header=head(k), step=k, r=[1.0],
                                                      y_m=[k * 0.25]))
            for topic in ('actuators/command', 'actuators/applied'):
                w.write(topic, t, bag.message('ftc_msgs/msg/ActuatorCommand', header=head(k),
                                              step=k, names=names, effort=[k, -k]))
            if k == 2:    # a status without e (STATUS_BAD_INPUT): other arrays, other size
                w.write('controller/status', t, bag.message(
                    'ftc_msgs/msg/ControllerStatus', header=head(k), step=k, status=1,
                    controller='adaptive'))
            else:
                w.write('controller/status', t, bag.message(
                    'ftc_msgs/msg/ControllerStatus', header=head(k), step=k,
                    controller='adaptive', e=[0.1, 0.2], estimate_names=['th1'],
                    estimate_norms=[k * 2.0]))
            if k == 1:
                w.write('plant/state', t, bag.message('ftc_msgs/msg/PlantState', header=head(k),
                                                      step=k, x=[k + 0.5, -k], y=[k * 1.0]))
        w.write('plant/state', 7 * dt_ns, bag.message('ftc_msgs/msg/PlantState',
                                                      header=head(7), step=7, status=end_status,
                                                      x=[0.0, 0.0], y=[0.0]))
        for actuator, mode, source in (('b', 1, 0), ('*', 1, 2)):
            w.write('failures/events', 3 * dt_ns, bag.message(
                'ftc_msgs/msg/FailureEvent', header=head(3), actuator=actuator, index=1,
                mode=mode, value=0.5, applied_value=0.5, start_time=0.03, source=source))


@pytest.mark.parametrize('end_status', [1, 2])
def test_result_from_bag_graph_rules(tmp_path, end_status):
    """Lockstep: the gap-free prefix; realtime: every complete step; names, estimates, status."""
    import types
    path = tmp_path / 'graphlike'
    _graph_like_bag(path, end_status)
    scn = types.SimpleNamespace(name='s', dt=0.01, dt_ns=10_000_000, actuator_names=['A', 'B'],
                                state_names=['p', 'q'], kind='fixed')
    lock = bag.result_from_bag(path, scn, 'lockstep')
    assert lock.steps == 4 and lock.mode == 'lockstep'
    np.testing.assert_array_equal(lock.t, np.arange(4) * 0.01)
    np.testing.assert_array_equal(lock.x, [[k + 0.5, -k] for k in range(4)])   # resend wins
    np.testing.assert_array_equal(lock.e, lock.y - lock.y_m)
    np.testing.assert_array_equal(lock.estimate_norms[:, 0], [0.0, 2.0, np.nan, 6.0])
    assert lock.estimate_names == ['th1'] and lock.actuator_names == ['A', 'B']
    assert lock.state_names == ['p', 'q'] and lock.output_names == ['y1']   # scn has none
    assert lock.controller == 'fixed' and lock.system == ''
    assert [(f.actuator, f.step, f.mode, f.source) for f in lock.failures] == [
        ('b', 3, 'stuck', 'schedule')]                      # the watchdog's '*' left out
    assert lock.status == ('diverged' if end_status == 1 else 'ok')
    real = bag.result_from_bag(path, scn, 'realtime')
    np.testing.assert_array_equal(real.t, np.array([0, 1, 2, 3, 5, 6]) * 0.01)
    # no scenario object: what the bag records, generic 1-based names
    bare = bag.result_from_bag(path, None, 'lockstep')
    assert bare.actuator_names == ['a', 'b'] and bare.state_names == ['x1', 'x2']
    assert bare.controller == 'adaptive' and bare.dt == 0.01 and bare.steps == 4


# ---------------------------------------------------------------------------------------
# through the node graph
# ---------------------------------------------------------------------------------------

def test_cli_replay_selects_topics_and_offset(tmp_path, domain_id):
    """`ftc-ros replay` with --topics, --start-offset, --clock and --rate (no subscriber)."""
    path, _, res = kamali_offline_bag(tmp_path, sets=('scenario.duration=1.0',))
    proc = ftc_ros('replay', path, '--topics', 'plant/state', 'failures/events',
                   '--start-offset', '0.5', '--rate', '4', '--clock', timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # plant/state at t >= 0.5 s: steps 1000 .. 1999 (dt 0.5 ms); no failure events then
    assert 'replayed 1000 messages on 2 topics' in proc.stdout, proc.stdout
    pb = bag_tools.Playback(path, ['plant/state'])
    assert len(pb) == res.steps and pb.start_ns == 0
    assert np.all(np.diff(pb.times) >= 0)



def test_lockstep_bag_readers_replay_round_trip_and_reports(tmp_path, domain_id, procs):
    """Record lockstep at 100 Hz; replay at rate 2 while recording again: same messages."""
    run = tmp_path / 'run'
    sets = [a for s in LOCKSTEP_SETS for a in ('--set', s)]
    proc = ftc_ros('run', KAMALI, '--mode', 'lockstep', '--out', run, '--no-baselines',
                   '--domain-id', domain_id, '--force', *sets)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    first = run / 'bag'
    counts = check_readers(first)
    info = bag.read_info(first)
    rec = bag.recording_info(info)
    assert rec['mode'] == 'lockstep' and rec['finalized'] and rec['missing_steps'] == 0
    assert rec['steps']['/plant/state']['first_step'] == 0
    assert rec['steps']['/plant/state']['last_step'] == 300
    # one command per step (a plant that waited graph.resend_timeout on a loaded machine
    # resends its state and gets the same command again: a repeat, not a new step)
    cmd_steps = [m.step for _, _, m in bag.read_messages(first, ['/actuators/command'])]
    assert sorted(set(cmd_steps)) == list(range(300)) and counts['/actuators/command'] >= 300
    for topic, n in rec['messages'].items():        # what the recorder took is in the file
        assert counts.get(topic, 0) == n, topic
    # lockstep: every log time is simulated time (the wall-stamped diagnostics included);
    # the reference model runs up to graph.reference_window (20) steps ahead
    assert info['end_ns'] <= 3_000_000_000 + 21 * 10_000_000
    for topic, t, msg in bag.read_messages(first):
        if hasattr(msg, 'header') and topic != '/diagnostics':
            assert t == msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    assert bag_tools.check_controller(first)['equal']

    second = tmp_path / 'replayed'
    recorder = procs.start([node_exe('bag_recorder'), '--ros-args', '-r',
                            '__node:=bag_recorder_b', '-p', f'bag.path:={second}',
                            '-p', 'graph.mode:=lockstep'], name='recorder_b')
    stats = tmp_path / 'player.json'
    player = subprocess.run([node_exe('bag_player'), '--ros-args', '-p', f'bag.path:={first}',
                             '-p', 'bag.rate:=2.0', '-p', 'bag.wait_for_subscribers:=1',
                             '-p', f'bag.stats_file:={stats}'],
                            capture_output=True, text=True, timeout=300, env=dict(os.environ))
    assert player.returncode == 0, player.stdout + player.stderr
    st = json.loads(stats.read_text())
    assert st['matched'] and st['published'] == info['message_count'] and not st['error']
    assert st['rate'] == 2.0
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(60) == 0, recorder.log.read_text()
    a, b = per_topic(first), per_topic(second)
    for topic in sorted(set(a) | set(b)):
        if topic == '/ftc/provenance':            # the second recorder's own
            continue
        got = b[topic]
        if topic == '/diagnostics':               # the second recorder publishes its own too
            got = [m for m in got if m['status'][0]['name'] != '/bag_recorder_b']
        assert got == a[topic], f'{topic}: {len(got)} vs {len(a[topic])} messages'
    check_readers(second)
    # reports of both bags; the replayed bag records the scenario it was played with
    for src, out in ((first, tmp_path / 'rep1'), (second, tmp_path / 'rep2')):
        metrics, _ = bag_tools.write_bag_report(src, out)
        assert metrics['steps'] == 300 and metrics['mode'] == 'lockstep'
        assert (out / 'outputs.png').stat().st_size > 1000
    assert bag_tools.check_controller(second)['equal']


def _start_graph(tmp_path, scn, mode, domain_id, extra_recorder, procs):
    """The five node processes (launch.Graph) plus a second recorder; started once matched."""
    import rclpy
    from ftc_msgs.msg import PlantState
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from ftc_ros.launch import NODES, Graph
    from ftc_ros.nodes.common import latched_qos
    from ftc_ros.params import to_params_yaml
    out = tmp_path / 'graph'
    out.mkdir()
    params = out / 'params.yaml'
    params.write_text(to_params_yaml(dict(scn.params)))
    rec2 = procs.start([node_exe('bag_recorder'), '--ros-args', '-r', '__node:=bag_recorder_b',
                        '-p', f'bag.path:={extra_recorder}',
                        '-p', f'graph.mode:={mode}', '-p', 'bag.stamp_time:=false',
                        '-p', f'bag.scenario_file:={params}'], name='recorder_b')
    graph = Graph(params, out, mode, domain_id, out / 'bag')
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    node = rclpy.create_node('test_graph', context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    state = {'ready': set(), 'step': -1}
    node.create_subscription(String, '/ftc/ready', lambda m: state['ready'].add(m.data),
                             QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=latched_qos().durability))

    def on_state(msg):
        state['step'] = max(state['step'], msg.step)
    node.create_subscription(PlantState, '/plant/state', on_state,
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    start = node.create_publisher(String, '/ftc/start', latched_qos())

    def spin_until(cond, timeout):
        deadline = time.monotonic() + timeout
        while not cond():
            ex.spin_once(timeout_sec=0.05)
            dead = graph.dead()
            assert not dead, f'{dead} died:\n{graph.log_tail(dead[0])}'
            assert time.monotonic() < deadline, f'timed out; ready: {state["ready"]}'

    def close():
        graph.stop()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    try:
        spin_until(lambda: state['ready'] >= {*NODES, 'bag_recorder_b'}, 120)
    except BaseException:
        close()
        raise
    start.publish(String(data='start'))
    return graph, rec2, state, spin_until, close, out


def test_realtime_sigkill_repair_and_sigint(tmp_path, domain_id, procs):
    """Realtime at 200 Hz: SIGKILL one recorder after 10 s, SIGINT another; repair the first."""
    from ftc_ros.scenario import load_scenario
    # the fixed model-matching law: the adaptive one (Gamma_1 = 250) can diverge at 200 Hz
    # on a loaded machine, ending the run before the 10 s this test needs
    scn = load_scenario(KAMALI, ['scenario.dt=0.005', 'scenario.duration=14.0',
                                 'controller.kind=fixed'])
    second = tmp_path / 'sigint_bag'
    graph, rec2, state, spin_until, close, out = _start_graph(tmp_path, scn, 'realtime',
                                                              domain_id, second, procs)
    try:
        spin_until(lambda: state['step'] >= 2000, 120)          # 10 s of the run
        killed_at = state['step']
        os.kill(graph.procs['bag_recorder'].pid, signal.SIGKILL)
        rec2.send_signal(signal.SIGINT)
        sigint_at = killed_at
        assert rec2.wait(60) == 0, rec2.log.read_text()
        assert graph.procs['bag_recorder'].wait(30) == -signal.SIGKILL
    finally:
        close()
    first = out / 'bag'
    assert not (first / 'metadata.yaml').exists()
    rep = bag.repair_bag(first)
    assert rep['repaired'] and rep['recovered_messages'] > 0
    check_readers(first)
    steps = plant_steps(first)
    print(f'SIGKILL at step {killed_at}: repaired bag holds plant/state {steps[0]} .. '
          f'{steps[-1]} ({rep["recovered_messages"]} messages, {rep["lost_bytes"]} bytes lost)')
    assert steps == list(range(steps[0], steps[-1] + 1))       # nothing lost before the cut
    assert steps[-1] >= killed_at - 200                         # at most the last second
    # SIGINT: the bag is finalized, holds every step up to the signal, no gap
    counts = check_readers(second)
    rec = bag.recording_info(bag.read_info(second))
    assert rec['finalized'] and rec['steps']['/plant/state']['missing_steps'] == 0
    assert not rec['drain']['cut']
    for topic, n in rec['messages'].items():        # every message taken is in the file
        assert counts.get(topic, 0) == n, topic
    steps2 = plant_steps(second)
    assert steps2 == list(range(steps2[0], steps2[-1] + 1))
    assert steps2[-1] >= sigint_at
    # realtime, alone in its process: taken on a timer (nodes/polled.py), yet each message
    # logged at its own receive time, not at the take's (a take holds several steps)
    assert rec['taken'] == 'every 0.02 s'
    from mcap.reader import make_reader
    with open(next(second.glob('*.mcap')), 'rb') as fh:
        log_times = [m.log_time for _, ch, m in make_reader(fh).iter_messages()
                     if ch.topic == '/plant/state']
    assert len(log_times) == len(steps2)
    # stamped at the take, four states in 20 ms would share one moment: 3 of 4 gaps ~0
    bunched = float(np.mean(np.diff(sorted(log_times)) < 500_000))
    assert bunched < 0.5, bunched
    # the realtime report from the bag: latency and missed periods
    metrics, rdir = bag_tools.write_bag_report(second, tmp_path / 'rt_report')
    assert metrics['mode'] == 'realtime', metrics
    assert 'timing.png' in metrics['figures'], metrics.get('figure_errors')
    assert metrics['timing']['latency_samples'] > 1000
    assert metrics['recording']['mode'] == 'realtime'
    metrics1, _ = bag_tools.write_bag_report(first, tmp_path / 'rt_report_repaired')
    # (a realtime run's steps are those with a command and an applied input: fewer under load)
    assert metrics1['mode'] == 'realtime' and 0 < metrics1['steps'] <= steps[-1] + 1
