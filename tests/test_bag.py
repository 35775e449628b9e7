"""Tests of ftc_ros.bag: rosbag2/MCAP bags that rosbags, mcap + mcap_ros2 and rclpy agree on.

Every message is compared after decoding (never as raw bytes: Fast CDR leaves
alignment padding uninitialised), field by field, against plain Python values
generated here from the ftc_msgs definitions.
"""
from __future__ import annotations

import array
import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from ftc_ros import bag
from ftc_ros.core.result import FailureRecord, RunResult

FTC_TYPES = sorted(f'ftc_msgs/msg/{p.stem}' for p in bag.msg_dir().glob('*.msg'))
SEQ_LENGTHS = (0, 1, 3, 7, 2)


# ---------------------------------------------------------------------------------------
# helpers: expected values, plain forms of decoded messages
# ---------------------------------------------------------------------------------------

def _value(kind, detail, k, j):
    """Return a non-trivial value for one field (message index k, field index j)."""
    from rosbags.interfaces import Nodetype
    if kind == Nodetype.NAME:
        return _expected(detail, k, j)
    if kind == Nodetype.BASE:
        typ = detail[0]
        if typ == 'string':
            return ['', 'a', 'θ₁ über', f'name_{k}_{j}'][(k + j) % 4]
        return _scalar(typ, k, j)
    (sub_kind, sub_detail), bound = detail
    n = bound if kind == Nodetype.ARRAY else SEQ_LENGTHS[(k + j) % len(SEQ_LENGTHS)]
    if sub_kind == Nodetype.NAME:
        return [_expected(sub_detail, k + i, j) for i in range(n)]
    typ = sub_detail[0]
    if typ == 'string':
        return [f's{k}{j}{i}' + 'é' * i for i in range(n)]
    return [_scalar(typ, k + i, j + i) for i in range(n)]


def _scalar(typ, k, j):
    if typ == 'bool':
        return (k + j) % 2 == 0
    if typ == 'float64':
        return [0.1 * (k + 1), -3.5e-7 * (j + 1), 1e300, -2.0 ** 60, np.pi * k][(k + j) % 5]
    if typ == 'float32':
        return 0.25 * (k + j + 1) * (-1) ** j
    if typ in ('uint8', 'byte', 'char'):
        return (17 * k + 3 * j + 1) % 256
    if typ == 'int8':
        return -((5 * k + j + 1) % 128)
    if typ in ('uint16', 'uint32'):
        return 40_000 + 7 * k + j
    if typ in ('int16', 'int32'):
        return -(12_345 + k + j)
    if typ == 'uint64':
        return 2 ** 63 + 11 * k + j
    if typ == 'int64':
        return -(2 ** 62) - k - j
    raise AssertionError(typ)


def _expected(msgtype, k, j0=0):
    """Plain dict of non-trivial values for every field of msgtype (message index k)."""
    _, fields = bag.typestore().fielddefs[msgtype]
    out = {}
    for j, (name, (kind, detail)) in enumerate(fields, start=j0):
        out[name] = _value(kind, detail, k, j)
    if msgtype == 'builtin_interfaces/msg/Time':
        out = {'sec': 1_700_000_000 + k, 'nanosec': (123_456_789 * (k + 1)) % 1_000_000_000}
    return out


def plain(obj):
    """Nested dicts / lists / Python scalars of a rosbags, mcap_ros2 or rclpy message."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.default is dataclasses.MISSING}   # not constants, not __msgtype__
    if hasattr(obj, 'get_fields_and_field_types'):               # rclpy
        return {name: plain(getattr(obj, name)) for name in obj.get_fields_and_field_types()}
    if hasattr(obj, '__slots__') and hasattr(obj, '_type'):      # mcap_ros2
        return {name: plain(getattr(obj, name)) for name in obj.__slots__}
    if isinstance(obj, np.ndarray):
        return [plain(x) for x in obj.tolist()]
    if isinstance(obj, array.array):
        return obj.tolist()
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    if isinstance(obj, (list, tuple)):
        return [plain(x) for x in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def read_rosbags(path, lenient=False):
    """(topic, log time, plain message) with rosbags' AnyReader and the bag's own schemas.

    ``lenient``: decode with rosbags' deserialiser but without its check that at
    most 3 bytes follow the message (rclpy's serialize_message leaves up to 8).
    """
    from rosbags.highlevel import AnyReader
    out = []
    with AnyReader([Path(path)]) as reader:
        for conn, t, raw in reader.messages():
            if lenient:
                msgdef = reader.typestore.get_msgdef(conn.msgtype)
                msg, pos = msgdef.deserialize_cdr_le(memoryview(raw)[4:], 0, msgdef.cls,
                                                     reader.typestore)
                assert 0 <= len(raw) - 4 - pos <= 8
            else:
                msg = reader.deserialize(raw, conn.msgtype)
            out.append((conn.topic, t, plain(msg)))
    return out


def read_mcap_ros2(mcap_file):
    """(topic, log time, plain message) with mcap + mcap_ros2 only (no ftc_ros code)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = []
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out.append((channel.topic, message.log_time, plain(decoded)))
    return out


def mcap_of(bag_dir):
    """Return the one .mcap file of a bag directory."""
    (f,) = sorted(Path(bag_dir).glob('*.mcap'))
    return f


def _topic_of(msgtype):
    return '/test/' + msgtype.rsplit('/', 1)[1]


# ---------------------------------------------------------------------------------------
# BagWriter: all types, both readers
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize('compression', [None, 'zstd'])
def test_every_type_decodes_equal_in_rosbags_and_mcap_ros2(tmp_path, compression):
    """Every ftc_msgs type, arrays of several lengths (0 included): all readers agree."""
    assert len(FTC_TYPES) >= 6
    expected = []
    with bag.BagWriter(tmp_path / 'b', chunk_size=512, compression=compression) as w:
        for msgtype in FTC_TYPES:
            w.add_topic(_topic_of(msgtype), msgtype)
        for k in range(5):
            for msgtype in FTC_TYPES:
                exp = _expected(msgtype, k)
                t = 1_000_000 * k + FTC_TYPES.index(msgtype)
                w.write(_topic_of(msgtype), t, bag.message(msgtype, **exp))
                expected.append((_topic_of(msgtype), t, exp))
    got_rosbags = read_rosbags(tmp_path / 'b')
    got_mcap = read_mcap_ros2(mcap_of(tmp_path / 'b'))
    assert len(got_rosbags) == len(expected) == len(got_mcap)
    for exp, a, b in zip(expected, got_rosbags, got_mcap, strict=True):
        assert a == exp
        assert b == exp
    # and through ftc_ros's own reader
    mine = [(t, ns, plain(m)) for t, ns, m in bag.read_messages(tmp_path / 'b')]
    assert mine == expected


def test_live_writer_bag_decodes_equal_and_repairs_after_a_kill(tmp_path):
    """LiveBagWriter (mcap.writer.Writer): the same bag for every reader; a kill loses a chunk."""
    from rosbags.rosbag2 import Reader
    expected = []
    with bag.LiveBagWriter(tmp_path / 'live', chunk_size=512, scenario_text='name: live\n',
                           provenance={'who': 'test'}) as w:
        for msgtype in FTC_TYPES:
            w.add_topic(_topic_of(msgtype), msgtype, bag.qos_yaml(history='keep_all'))
        for k in range(5):
            for msgtype in FTC_TYPES:
                exp = _expected(msgtype, k)
                t = 1_000_000 * k + FTC_TYPES.index(msgtype)
                w.write(_topic_of(msgtype), t, bag.message(msgtype, **exp))
                expected.append((_topic_of(msgtype), t, exp))
    got = [x for x in read_rosbags(tmp_path / 'live') if not x[0].startswith('/ftc/')]
    assert got == expected
    assert [x for x in read_mcap_ros2(mcap_of(tmp_path / 'live'))
            if not x[0].startswith('/ftc/')] == expected
    info = bag.read_info(tmp_path / 'live')
    assert info['custom_data'][bag.META_SCENARIO] == 'name: live\n'
    assert info['metadata'][bag.META_PROVENANCE] == {'who': 'test'}
    with Reader(tmp_path / 'live') as r:
        assert r.message_count == len(expected) + 2 == info['message_count']
    meta = yaml.safe_load((tmp_path / 'live' / 'metadata.yaml').read_text())
    qos = meta['rosbag2_bagfile_information']['topics_with_message_count'][-1]
    assert qos['topic_metadata']['offered_qos_profiles'][0]['history'] == 'keep_all'

    w = bag.LiveBagWriter(tmp_path / 'killed', scenario_text='name: killed\n')
    w.add_topic('plant/state', 'ftc_msgs/msg/PlantState')
    for k in range(3000):
        w.write('plant/state', k * 1000, bag.message('ftc_msgs/msg/PlantState', step=k,
                                                     x=np.full(3, k * 0.5)))
        if k == 1000:
            w.flush()                             # the recorder's periodic flush
    written, buffered = w.message_count, w.buffered_messages
    assert 0 < buffered < written
    data = w.mcap_path.read_bytes()               # the file as a killed process leaves it
    w._file.close()
    w._closed = True
    w.mcap_path.write_bytes(data)
    rep = bag.repair_bag(tmp_path / 'killed')
    assert rep['recovered_messages'] == written - buffered
    steps = [m.step for _, _, m in bag.read_messages(tmp_path / 'killed', ['plant/state'])]
    assert steps == list(range(len(steps)))


def test_message_and_stamp_helpers():
    """message() fills defaults and numpy arrays; stamp() takes integer nanoseconds."""
    m = bag.message('ftc_msgs/PlantState', header={'stamp': bag.stamp(1_500_000_001)},
                    x=[1, 2], step=4)
    assert m.__msgtype__ == 'ftc_msgs/msg/PlantState'
    assert m.x.dtype == np.float64 and m.x.tolist() == [1.0, 2.0]
    assert m.y.shape == (0,) and m.header.frame_id == ''
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_001)
    neg = bag.stamp(-1)
    assert (neg.sec, neg.nanosec) == (-1, 999_999_999)
    with pytest.raises(TypeError):
        bag.stamp(1.5)
    with pytest.raises(bag.BagError, match='no field'):
        bag.message('ftc_msgs/msg/PlantState', nonsense=1)
    with pytest.raises(bag.BagError, match='unknown message type'):
        bag.message('foo_msgs/msg/Bar')


# ---------------------------------------------------------------------------------------
# rclpy's bytes through write_raw
# ---------------------------------------------------------------------------------------

def _fill_rclpy(msg, values):
    for name, value in values.items():
        if isinstance(value, dict):
            _fill_rclpy(getattr(msg, name), value)
        else:
            setattr(msg, name, value)
    return msg


def test_rclpy_serialized_bytes_decode_equal(tmp_path):
    """Bytes from rclpy's serialize_message, written raw, decode equal everywhere."""
    pytest.importorskip('rclpy')
    ftc_msgs = pytest.importorskip('ftc_msgs.msg')
    from rclpy.serialization import deserialize_message, serialize_message
    classes = {t: getattr(ftc_msgs, t.rsplit('/', 1)[1]) for t in FTC_TYPES}
    expected = []
    raws = {}
    with bag.BagWriter(tmp_path / 'r') as w:
        for msgtype in FTC_TYPES:
            w.add_topic(_topic_of(msgtype), msgtype)
        for k in range(4):
            for msgtype, cls in classes.items():
                exp = _expected(msgtype, k)
                raw = serialize_message(_fill_rclpy(cls(), exp))
                t = 10 * k + FTC_TYPES.index(msgtype)
                w.write_raw(_topic_of(msgtype), t, raw)
                expected.append((_topic_of(msgtype), t, exp))
                raws[(_topic_of(msgtype), t)] = raw
    assert read_rosbags(tmp_path / 'r', lenient=True) == expected
    assert read_mcap_ros2(mcap_of(tmp_path / 'r')) == expected
    # the bytes come back unchanged, and rclpy decodes them to the same message
    for topic, t, data in bag.read_messages(tmp_path / 'r', raw=True):
        assert data == raws[(topic, t)]
        cls = classes['ftc_msgs/msg/' + topic.rsplit('/', 1)[1]]
        assert plain(deserialize_message(data, cls)) == next(
            e for tp, ts, e in expected if (tp, ts) == (topic, t))


# ---------------------------------------------------------------------------------------
# metadata.yaml, schemas, hashes
# ---------------------------------------------------------------------------------------

def test_metadata_yaml_matches_mcap_and_rosbags_reader_opens_it(tmp_path):
    """metadata.yaml counts match the MCAP file; rosbags' Reader opens the directory."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    path = tmp_path / 'meta_bag'
    with bag.BagWriter(path, scenario_text='a: 1\nb: [1, 2]\n',
                       provenance=bag.provenance_info()) as w:
        w.add_topic('plant/state', 'ftc_msgs/msg/PlantState')
        w.add_topic('/actuators/command', 'ftc_msgs/msg/ActuatorCommand',
                    qos_yaml=bag.qos_yaml(history='keep_all', depth=0))
        for k in range(300):
            w.write('plant/state', 1000 + k, bag.message('ftc_msgs/msg/PlantState', step=k))
            if k % 3 == 0:
                w.write('actuators/command', 1000 + k,
                        bag.message('ftc_msgs/msg/ActuatorCommand', step=k, names=['a'],
                                    effort=[0.5]))
    assert sorted(os.listdir(path)) == ['meta_bag_0.mcap', 'metadata.yaml']
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['meta_bag_0.mcap']
    assert meta['compression_format'] == '' and meta['compression_mode'] == ''
    assert meta['ros_distro']
    counts = {}
    with open(path / 'meta_bag_0.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        summary = reader.get_summary()
        header = reader.get_header()
    assert header.profile == 'ros2' and 'ftc_ros' in header.library
    by_topic = {x['topic_metadata']['name']: x for x in meta['topics_with_message_count']}
    assert {t: x['message_count'] for t, x in by_topic.items()} == counts
    assert counts == {'/plant/state': 300, '/actuators/command': 100, '/ftc/scenario': 1,
                      '/ftc/provenance': 1}
    assert meta['message_count'] == sum(counts.values()) == meta['files'][0]['message_count']
    assert meta['starting_time']['nanoseconds_since_epoch'] == 1000
    assert meta['duration']['nanoseconds'] == 299
    assert by_topic['/actuators/command']['topic_metadata']['offered_qos_profiles'][0][
        'history'] == 'keep_all'
    assert json.loads(meta['custom_data']['ftc_ros.provenance'])['ftc_ros'] == '0.1.0'
    assert meta['custom_data']['ftc_ros.scenario'] == 'a: 1\nb: [1, 2]\n'

    # channels as rosbag2 writes them: QoS YAML text and the RIHS01 hash
    for channel in summary.channels.values():
        tm = by_topic[channel.topic]['topic_metadata']
        assert channel.message_encoding == 'cdr'
        assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == tm[
            'offered_qos_profiles']
        assert channel.metadata['topic_type_hash'] == tm['type_description_hash']
        assert tm['type_description_hash'].startswith('RIHS01_')
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == 'ros2msg' and schema.name == tm['type']

    # rosbags' own Reader: directory, topics, counts, custom data
    with Reader(path) as r:
        assert r.message_count == meta['message_count']
        assert {c.topic: c.msgcount for c in r.connections} == counts
        assert {c.topic: c.digest for c in r.connections} == {
            t: x['topic_metadata']['type_description_hash'] for t, x in by_topic.items()}

    info = bag.read_info(path)
    assert info['metadata']['ftc_ros.scenario'] == {'text': 'a: 1\nb: [1, 2]\n'}
    assert info['custom_data']['ftc_ros.scenario'] == 'a: 1\nb: [1, 2]\n'
    (scenario,) = [m for t, _, m in bag.read_messages(path, ['/ftc/scenario'])]
    assert scenario.data == 'a: 1\nb: [1, 2]\n'
    first = next(iter(bag.read_messages(path)))
    assert first[0] == '/ftc/scenario' and first[1] == 1000


def _rosidl_hashes():
    """Map type -> RIHS01 hash from rosidl's generated .json files (None if not built)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('ftc_msgs')) / 'msg'
    except (ImportError, LookupError, OSError, ValueError):  # not built / not sourced
        return None
    out = {}
    for f in share.glob('*.json'):
        for entry in json.loads(f.read_text())['type_hashes']:
            out[entry['type_name']] = entry['hash_string']
    return out or None


def test_type_hashes_match_rosidl_and_schemas_match_msg_files():
    """RIHS01 hashes equal rosidl's; schemas start with the .msg file verbatim."""
    hashes = _rosidl_hashes()
    for msgtype in FTC_TYPES:
        text = bag.msgdef_text(msgtype)
        own = (bag.msg_dir() / (msgtype.rsplit('/', 1)[1] + '.msg')).read_text()
        assert text.startswith(own)      # the .msg file verbatim, comments included
        if 'std_msgs/Header' in own:
            assert '\n' + '=' * 80 + '\nMSG: std_msgs/Header\n' in text
            assert '\n' + '=' * 80 + '\nMSG: builtin_interfaces/Time\n' in text
        if hashes is not None:
            assert bag.type_hash(msgtype) == hashes[msgtype], msgtype
    if hashes is None:
        pytest.skip('ftc_msgs is not installed: rosidl hashes not compared')


# ---------------------------------------------------------------------------------------
# RunResult <-> bag
# ---------------------------------------------------------------------------------------

def make_result(k_steps=300, n=4, m=2, n_act=3, p=2, dt=1e-3, status='ok', seed=1):
    """Build a synthetic RunResult (random series, four failures)."""
    rng = np.random.default_rng(seed)
    dt_ns = round(dt * 1e9)
    t = (np.arange(k_steps, dtype=np.int64) * dt_ns) / 1e9
    y = rng.normal(size=(k_steps, m))
    y_m = rng.normal(size=(k_steps, m))
    a, b = 40 * k_steps // 300, 90 * k_steps // 300
    failures = [
        FailureRecord(t=t[a], step=a, actuator='u1', index=1, mode='stuck', value=0.3,
                      applied_value=0.3, source='schedule'),
        FailureRecord(t=t[a], step=a, actuator='u2', index=2, mode='hardover', value=1.0,
                      applied_value=2.5, source='service', duration=0.05),
        FailureRecord(t=t[a], step=a, actuator=f'y{m - 1}', index=m - 1, mode='intermittent',
                      value=0.1,
                      applied_value=0.1, source='schedule', target='sensor', inner='bias',
                      period=0.01, duty=0.5, seed=5),
        FailureRecord(t=t[b], step=b, actuator='u2', index=2, mode='healthy', value=0.0,
                      applied_value=0.0, source='expired'),
        FailureRecord(t=t[k_steps - 1], step=k_steps - 1, actuator='u0', index=0, mode='loe',
                      value=0.5, applied_value=0.0, source='watchdog'),
    ]
    # what the controller read: y with a bias on y1 after step a, a dropout at step b (the
    # sensor layer sends NaN there; a finite stand-in keeps the decoded messages comparable)
    measured = y.copy()
    measured[a:, m - 1] += 0.1
    valid = np.ones((k_steps, m), dtype=bool)
    valid[b, 0] = False
    measured[b, 0] = -7.0
    return RunResult(
        scenario='synthetic', system='kamali', controller='adaptive', dt=dt, t=t,
        x=rng.normal(size=(k_steps, n)), y=y, r=rng.normal(size=(k_steps, 1)), y_m=y_m,
        e=y - y_m, v=rng.normal(size=(k_steps, n_act)), u=rng.normal(size=(k_steps, n_act)),
        estimate_norms=np.abs(rng.normal(size=(k_steps, p))),
        estimate_names=[f'theta_{i + 1}' for i in range(p)],
        actuator_names=[f'u{i}' for i in range(n_act)],
        output_names=[f'y{i}' for i in range(m)], state_names=[f'x{i}' for i in range(n)],
        failures=failures, status=status, message='synthetic run', mode='offline',
        extra={'y_m_dot': rng.normal(size=(k_steps, m))}, sensed='y',
        sensor_names=[f'y{i}' for i in range(m)], measured=measured, measured_valid=valid)


ARRAYS = ('t', 'x', 'y', 'r', 'y_m', 'e', 'v', 'u', 'estimate_norms', 'measured',
          'measured_valid')


def assert_same_result(a, b):
    """Assert two RunResults hold equal arrays (NaN equal to NaN) and equal run data."""
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    for name in ('scenario', 'system', 'controller', 'dt', 'estimate_names', 'actuator_names',
                 'output_names', 'state_names', 'failures', 'status', 'message', 'mode'):
        assert getattr(a, name) == getattr(b, name), name


def test_write_result_read_result_round_trip(tmp_path):
    """read_result(write_result(r)) == r, from the directory and from the .mcap file."""
    res = make_result()
    out = bag.write_result(res, tmp_path / 'run', scenario_text='name: synthetic\n')
    back = bag.read_result(out)
    assert_same_result(res, back)
    np.testing.assert_array_equal(back.extra['y_m_dot'], res.extra['y_m_dot'])
    assert 'y_dot' not in back.extra
    # through a bare .mcap file as well
    assert_same_result(res, bag.read_result(mcap_of(out)))


@pytest.mark.parametrize('status', ['diverged', 'error'])
def test_write_result_edge_cases_round_trip(tmp_path, status):
    """No estimates, non-finite states, no failures, y_dot, a run that ended early."""
    res = make_result(k_steps=57, n=3, m=1, n_act=1, p=0, dt=0.002, status=status)
    res.x[-1] = [np.nan, np.inf, -np.inf]
    res.failures = []
    res.extra = {'y_dot': np.arange(57.0).reshape(57, 1)}
    back = bag.read_result(bag.write_result(res, tmp_path / 'edge'))
    assert_same_result(res, back)
    np.testing.assert_array_equal(back.extra['y_dot'], res.extra['y_dot'])
    last = [m for _, _, m in bag.read_messages(tmp_path / 'edge', ['plant/state'])][-1]
    assert last.status == getattr(last, f'STATUS_{status.upper()}', 0)


def test_read_result_of_a_recorded_rclpy_run(tmp_path):
    """A bag as the recorder writes it (rclpy bytes, no ftc_ros.series): arrays come back."""
    pytest.importorskip('rclpy')
    ftc_msgs = pytest.importorskip('ftc_msgs.msg')
    from rclpy.serialization import serialize_message
    res = make_result(k_steps=60, p=2)
    dt_ns = round(res.dt * 1e9)
    with bag.BagWriter(tmp_path / 'rec') as w:
        for topic, msgtype in bag.CONTRACT_TOPICS.items():
            w.add_topic(topic, msgtype)
        for k in range(60):
            t = k * dt_ns
            head = {'stamp': {'sec': t // 10**9, 'nanosec': t % 10**9}}
            msgs = {
                'plant/state': ftc_msgs.PlantState, 'reference/state': ftc_msgs.ReferenceState,
                'actuators/command': ftc_msgs.ActuatorCommand,
                'actuators/applied': ftc_msgs.ActuatorCommand,
                'controller/status': ftc_msgs.ControllerStatus,
                'sensors/measured': ftc_msgs.MeasuredState}
            values = {
                'plant/state': {'x': res.x[k].tolist(), 'y': res.y[k].tolist()},
                'reference/state': {'r': res.r[k].tolist(), 'y_m': res.y_m[k].tolist()},
                'actuators/command': {'names': res.actuator_names, 'effort': res.v[k].tolist()},
                'actuators/applied': {'names': res.actuator_names, 'effort': res.u[k].tolist()},
                'controller/status': {'e': res.e[k].tolist(), 'controller': 'adaptive',
                                      'estimate_names': res.estimate_names,
                                      'estimate_norms': res.estimate_norms[k].tolist()},
                'sensors/measured': {'x': res.x[k].tolist(), 'y': res.measured[k].tolist(),
                                     'sensed': 'y',
                                     'valid': res.measured_valid[k].tolist()}}
            for topic, cls in msgs.items():
                msg = _fill_rclpy(cls(), {'header': head, 'step': k, **values[topic]})
                w.write_raw(topic, t, serialize_message(msg))
    back = bag.read_result(tmp_path / 'rec')
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name), err_msg=name)
    assert back.actuator_names == res.actuator_names
    assert back.estimate_names == res.estimate_names
    assert back.state_names == ['x1', 'x2', 'x3', 'x4'] and back.dt == res.dt   # 1-based
    assert back.output_names == ['y1', 'y2'] and back.mode == 'lockstep'
    assert back.controller == 'adaptive' and back.status == 'ok' and back.failures == []


def test_packed_messages_decode_like_rosbags_serialises_them(tmp_path):
    """Prove write_result's numpy-packed CDR is what rosbags writes, byte for byte.

    And that rosbags and mcap_ros2 decode it to the RunResult's values.
    """
    res = make_result(k_steps=120)
    path = bag.write_result(res, tmp_path / 'packed')
    dt_ns = round(res.dt * 1e9)
    store = bag.typestore()
    checked = 0
    for topic, t, raw in bag.read_messages(path, list(bag.CONTRACT_TOPICS), raw=True):
        msgtype = bag.CONTRACT_TOPICS[topic.lstrip('/')]
        msg = store.deserialize_cdr(raw, msgtype)
        assert raw == bytes(store.serialize_cdr(msg, msgtype)), topic
        assert t == (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        if topic != '/failures/events':
            assert t == msg.step * dt_ns
        checked += 1
    assert checked == 6 * 120 + len(res.failures)

    by_topic = {}
    for topic, t, m in read_mcap_ros2(mcap_of(path)):
        by_topic.setdefault(topic, []).append((t, m))
    assert by_topic.keys() >= {'/' + k for k in bag.CONTRACT_TOPICS}
    for topic, rows in by_topic.items():
        assert rows == sorted(rows, key=lambda r: r[0]), topic
    rosbags_rows = read_rosbags(path)
    assert [(t, ns, m) for t, ns, m in rosbags_rows if not t.startswith('/ftc/')] == [
        (t, ns, m) for t, ns, m in read_mcap_ros2(mcap_of(path))
        if not t.startswith('/ftc/')]
    for k in (0, 1, 77, 119):
        _, ps = by_topic['/plant/state'][k]
        assert ps['step'] == k and ps['x'] == res.x[k].tolist() and ps['y'] == res.y[k].tolist()
        assert ps['header']['stamp'] == {'sec': (k * dt_ns) // 10**9,
                                         'nanosec': (k * dt_ns) % 10**9}
        _, rs = by_topic['/reference/state'][k]
        assert rs['r'] == res.r[k].tolist() and rs['y_m'] == res.y_m[k].tolist()
        assert rs['y_m_dot'] == res.extra['y_m_dot'][k].tolist() and rs['y_m_ddot'] == []
        _, cmd = by_topic['/actuators/command'][k]
        _, app = by_topic['/actuators/applied'][k]
        assert cmd['names'] == app['names'] == res.actuator_names
        assert cmd['effort'] == res.v[k].tolist() and app['effort'] == res.u[k].tolist()
        _, cs = by_topic['/controller/status'][k]
        assert cs['e'] == res.e[k].tolist() and cs['controller'] == 'adaptive'
        assert cs['e_norm'] == float(np.linalg.norm(res.e[k]))
        assert cs['estimate_names'] == res.estimate_names
        assert cs['estimate_norms'] == res.estimate_norms[k].tolist()
    events = [m for _, m in by_topic['/failures/events']]
    assert [(e['actuator'] or e['sensor'], e['mode'], e['source']) for e in events] == [
        ('u1', 1, 0), ('u2', 4, 1), ('y1', 16, 0), ('u2', 0, 3), ('u0', 5, 2)]
    assert events[1]['duration'] == 0.05 and events[1]['applied_value'] == 2.5
    assert (events[2]['target'], events[2]['inner_mode'], events[2]['duty'],
            events[2]['seed']) == (1, 8, 0.5, 5)
    assert [e['header']['stamp']['nanosec'] for e in events] == [
        16 * dt_ns, 16 * dt_ns, 16 * dt_ns, 36 * dt_ns, 119 * dt_ns]


def test_write_result_bulk_path_writes_every_message_in_step_order(tmp_path):
    """20 000 steps through the numpy bulk path: every message, no step missing or repeated.

    (The rate is a figure of bench/bench_bag.py; tests time nothing.)
    """
    res = make_result(k_steps=20_000)
    path = bag.write_result(res, tmp_path / 'bulk')
    info = bag.read_info(path)
    assert info['message_count'] == 6 * 20_000 + len(res.failures) + 1   # + /ftc/provenance
    for topic in bag.CONTRACT_TOPICS:
        if topic != 'failures/events':
            assert info['topics']['/' + topic][1] == 20_000, topic
    cols = bag.contract_columns(path)
    for topic, (c, _, _) in cols.items():
        if topic != 'failures/events':
            np.testing.assert_array_equal(c['step'], np.arange(20_000), err_msg=topic)
    assert_same_result(res, bag.read_result(path))


def test_bulk_chunks_and_compression_threads_change_no_message(tmp_path):
    """Bulk chunks and compression threads write the same messages as small inline chunks.

    The bulk path (1 MiB chunks cut from the packed rows, zstd in 2 threads) against
    small chunks written inline, with and without compression: the same messages in
    the same order, read back by rosbags and by mcap + mcap_ros2 (CRCs checked), and
    through the index.
    """
    res = make_result(k_steps=12_000)
    variants = {
        'bulk': bag.write_result(res, tmp_path / 'bulk', compression='zstd',
                                 compress_threads=2),
        'inline': bag.write_result(res, tmp_path / 'inline', chunk_size=32768,
                                   compression=None, compress_threads=0),
        'tiny': bag.write_result(res, tmp_path / 'tiny', chunk_size=1000,
                                 compression='zstd', compress_threads=1),
    }
    from mcap.reader import make_reader
    decoded = {}
    for name, path in variants.items():
        with open(mcap_of(path), 'rb') as f:
            summary = make_reader(f).get_summary()
        decoded[name] = (read_rosbags(path), read_mcap_ros2(mcap_of(path)))
        assert summary.statistics.message_count == 6 * 12_000 + len(res.failures) + 1
        assert sum(summary.statistics.channel_message_counts.values()) == \
            summary.statistics.message_count
        if name == 'bulk':
            assert len(summary.chunk_indexes) < 40      # ~1 MiB chunks
            assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    for name in ('inline', 'tiny'):
        assert decoded[name][0] == decoded['bulk'][0], name
        assert decoded[name][1] == decoded['bulk'][1], name
    raw = {name: [(tp, t, bytes(m)) for tp, t, m in
                  bag.read_messages(path, list(bag.CONTRACT_TOPICS), raw=True)]
           for name, path in variants.items()}
    assert raw['bulk'] == raw['inline'] == raw['tiny']
    assert_same_result(res, bag.read_result(variants['bulk']))


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------

def _tree(root):
    """Path -> (size, mtime, sha256) of everything under root."""
    out = {}
    for p in sorted(Path(root).rglob('*')):
        if p.is_file():
            st = p.stat()
            out[str(p)] = (st.st_size, st.st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
        else:
            out[str(p)] = 'dir'
    return out


def test_bad_input_raises_bag_error_and_writes_nothing(tmp_path):
    """Not a bag, not MCAP, cut in half: BagError with a clear message, input untouched."""
    good = bag.write_result(make_result(k_steps=100), tmp_path / 'good')
    plain_dir = tmp_path / 'plain'
    plain_dir.mkdir()
    (plain_dir / 'notes.txt').write_text('hello')
    text_file = tmp_path / 'notes.txt'
    text_file.write_text('not a bag')
    fake_mcap = tmp_path / 'fake.mcap'
    fake_mcap.write_bytes(b'PK\x03\x04' + b'\x00' * 100)
    data = mcap_of(good).read_bytes()
    cut_file = tmp_path / 'cut.mcap'
    cut_file.write_bytes(data[:len(data) // 2])
    cut_bag = tmp_path / 'cut_bag'
    shutil.copytree(good, cut_bag)
    mcap_of(cut_bag).write_bytes(data[:len(data) // 2])
    cases = {
        tmp_path / 'missing': 'no such bag',
        plain_dir: 'not a rosbag2 bag directory',
        text_file: 'not a bag',
        fake_mcap: 'not an MCAP file',
        cut_file: 'truncated',
        cut_bag: 'truncated',
    }
    before = _tree(tmp_path)
    for path, message in cases.items():
        for reader in (lambda p: list(bag.read_messages(p)), bag.read_result, bag.read_info):
            with pytest.raises(bag.BagError, match=message):
                reader(path)
    assert _tree(tmp_path) == before
    assert issubclass(bag.BagError, ValueError)


def test_unknown_types_and_bags_without_schemas(tmp_path):
    """A bag without definitions decodes when ftc_ros knows the type, else BagError."""
    from mcap.writer import CompressionType, Writer
    store = bag.typestore()
    raw = bytes(store.serialize_cdr(bag.message('ftc_msgs/msg/PlantState', step=9, x=[2.0]),
                                    'ftc_msgs/msg/PlantState'))

    def write(name, schema_name, encoding):
        path = tmp_path / name
        with open(path, 'wb') as f:
            w = Writer(f, compression=CompressionType.NONE)
            w.start('ros2', 'test')
            sid = w.register_schema(schema_name, encoding, b'')
            cid = w.register_channel('/plant/state', 'cdr', sid)
            w.add_message(cid, 5, raw, 5)
            w.finish()
        return path

    # no definition in the bag, but ftc_ros knows the type: decodes
    ((topic, t, msg),) = list(bag.read_messages(write('nodef.mcap', 'ftc_msgs/msg/PlantState',
                                                      '')))
    assert (topic, t, msg.step, msg.x.tolist()) == ('/plant/state', 5, 9, [2.0])
    with pytest.raises(bag.BagError, match="unknown message type 'foo_msgs/msg/Bar'"):
        list(bag.read_messages(write('unknown.mcap', 'foo_msgs/msg/Bar', '')))
    with pytest.raises(bag.BagError, match='unknown message type'):
        bag.BagWriter(tmp_path / 'w').add_topic('x', 'foo_msgs/msg/Bar')


def test_writer_refuses_to_overwrite(tmp_path):
    """An existing non-empty path is refused; a closed writer refuses writes."""
    bag.write_result(make_result(k_steps=5), tmp_path / 'once')
    with pytest.raises(bag.BagError, match='exists'):
        bag.BagWriter(tmp_path / 'once')
    (tmp_path / 'empty').mkdir()
    with bag.BagWriter(tmp_path / 'empty') as w:      # an empty directory is fine
        w.add_topic('a', 'std_msgs/msg/String')
    with pytest.raises(bag.BagError, match='closed'):
        w.write('a', 0, bag.message('std_msgs/msg/String', data='x'))


# ---------------------------------------------------------------------------------------
# a writer killed before close()
# ---------------------------------------------------------------------------------------

def _tolerant_count(path):
    """Messages a streaming, non-strict mcap reader gets before the file ends."""
    from mcap.reader import NonSeekingReader
    n = 0
    # the cut ends the stream with EndOfFile or a partial record: stop there
    with open(path, 'rb') as f, contextlib.suppress(Exception):
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            n += 1
    return n


@pytest.mark.parametrize('compression', [None, 'zstd'])
def test_killed_writer_keeps_closed_chunks(tmp_path, compression):
    """A writer never closed: every chunk closed so far is readable by a streaming reader."""
    path = tmp_path / 'killed'
    w = bag.BagWriter(path, chunk_size=32768, compression=compression,
                      scenario_text='name: killed\n')
    w.add_topic('plant/state', 'ftc_msgs/msg/PlantState')
    w.add_topic('actuators/applied', 'ftc_msgs/msg/ActuatorCommand')
    n_steps = 3000
    names = ['u0', 'u1', 'u2', 'u3']
    for k in range(n_steps):
        t = k * 1_000_000
        w.write('plant/state', t, bag.message('ftc_msgs/msg/PlantState', step=k,
                                              x=np.full(4, k * 0.5), y=[1.0, 2.0]))
        w.write('actuators/applied', t, bag.message('ftc_msgs/msg/ActuatorCommand', step=k,
                                                    names=names, effort=np.arange(4.0)))
    written = w.message_count
    buffered = w.buffered_messages
    copy = tmp_path / 'copy.mcap'
    shutil.copyfile(w.mcap_path, copy)          # the file as a killed process leaves it
    assert not (path / 'metadata.yaml').exists()
    got = _tolerant_count(copy)
    lost = written - got
    print(f'killed writer (chunk_size 32768, {compression or "no"} compression): '
          f'{got} of {written} messages readable, {lost} lost '
          f'({lost / written:.1%}; at most one chunk)')
    assert got == written - buffered
    assert 0 <= buffered < 400
    with pytest.raises(bag.BagError, match='truncated'):
        list(bag.read_messages(copy))
    scan = bag.scan_mcap([copy], tolerant=True)      # what a repair tool would recover
    assert not scan.complete
    assert sum(len(m) for m in scan.msgs.values()) == got
    with pytest.raises(bag.BagError, match=r'no metadata\.yaml'):
        list(bag.read_messages(path))
    w.close()
    assert len(list(bag.read_messages(path))) == written
