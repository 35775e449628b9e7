"""ftc_ros.bag.encode: the generated CDR encoders against rclpy's serialize_message.

rmw_serialize leaves CDR padding uninitialised (heap garbage) and sizes its buffer
from an estimate that counts an alignment before every empty sequence of 8-byte
elements, so the comparison with ``serialize_message`` is: our bytes are a prefix
of its bytes except at padding, where ours are zero; the bytes deserialise back to
the message; and (through the middleware, in a private domain) the bytes a raw
subscription takes have exactly our length.
"""
from __future__ import annotations

import array
import importlib
import math
import os
import random
import struct
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosidl_parser import definition as d  # noqa: E402

from ftc_ros.bag import encode  # noqa: E402
from ftc_ros.bag.encode import encoder_for  # noqa: E402

PROJECT_TYPES = [
    'ftc_msgs/msg/PlantState', 'ftc_msgs/msg/ReferenceState', 'ftc_msgs/msg/ActuatorCommand',
    'ftc_msgs/msg/ControllerStatus', 'ftc_msgs/msg/FailureEvent', 'ftc_msgs/msg/FailureState',
    'diagnostic_msgs/msg/DiagnosticArray', 'std_msgs/msg/String', 'rosgraph_msgs/msg/Clock',
    'sensor_msgs/msg/JointState', 'geometry_msgs/msg/PoseStamped',
]
#: more field kinds: octet / uint8 / bool / int8 / float32 sequences, fixed numpy arrays,
#: nested sequences, fixed arrays of messages
EXTRA_TYPES = [
    'std_msgs/msg/ByteMultiArray', 'std_msgs/msg/UInt8MultiArray', 'std_msgs/msg/Int8MultiArray',
    'std_msgs/msg/Int16MultiArray', 'std_msgs/msg/UInt16MultiArray',
    'std_msgs/msg/Int64MultiArray', 'std_msgs/msg/UInt64MultiArray',
    'std_msgs/msg/Float32MultiArray', 'std_msgs/msg/Bool', 'std_msgs/msg/Byte',
    'std_msgs/msg/Char', 'std_msgs/msg/Empty', 'std_msgs/msg/Float32', 'std_msgs/msg/Int8',
    'std_msgs/msg/ColorRGBA',
    'sensor_msgs/msg/Imu', 'sensor_msgs/msg/PointCloud2', 'sensor_msgs/msg/CameraInfo',
    'sensor_msgs/msg/Image', 'sensor_msgs/msg/MultiDOFJointState',
    'geometry_msgs/msg/PoseWithCovarianceStamped', 'geometry_msgs/msg/PolygonStamped',
    'unique_identifier_msgs/msg/UUID', 'diagnostic_msgs/msg/KeyValue',
]

_INT = {'int8': (-2**7, 2**7 - 1), 'uint8': (0, 2**8 - 1), 'int16': (-2**15, 2**15 - 1),
        'uint16': (0, 2**16 - 1), 'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1),
        'int64': (-2**63, 2**63 - 1), 'uint64': (0, 2**64 - 1)}
_TC = {'int8': 'b', 'uint8': 'B', 'int16': 'h', 'uint16': 'H', 'int32': 'i', 'uint32': 'I',
       'int64': 'q', 'uint64': 'Q', 'float': 'f', 'double': 'd'}
_NP = {'int8': np.int8, 'uint8': np.uint8, 'int16': np.int16, 'uint16': np.uint16,
       'int32': np.int32, 'uint32': np.uint32, 'int64': np.int64, 'uint64': np.uint64,
       'float': np.float32, 'double': np.float64}
_WORDS = ['', 'a', 'ab', 'abc', 'abcd', 'plant', 'Größe', 'ünïcödé', '日本語', '😀 emoji',
          'x' * 37, 'multi\nline\ttext', '/namespace/topic_name']
_F64 = [0.0, -0.0, 1.0, -1.5, math.pi, 1e308, -1e308, 5e-324, math.inf, -math.inf, math.nan]
_F32 = [0.0, -0.0, 1.0, -2.5, 3.4e38, -3.4e38, 1e-45, math.inf, -math.inf, math.nan]


def msg_class(name: str) -> type:
    pkg, _, ty = name.split('/')
    return getattr(importlib.import_module(pkg + '.msg'), ty)


def _nested_class(t) -> type:
    return getattr(importlib.import_module('.'.join(t.namespaces)), t.name)


def _basic(rng: random.Random, name: str):
    if name == 'boolean':
        return rng.random() < 0.5
    if name == 'octet':
        return bytes([rng.randrange(256)])
    if name in _INT:
        lo, hi = _INT[name]
        return rng.choice([lo, hi, 0, 1, rng.randint(lo, hi), rng.randint(lo, hi)])
    if name == 'double':
        return rng.choice(_F64 + [rng.uniform(-1e6, 1e6)] * 4)
    if name == 'float':
        v = rng.choice(_F32 + [rng.uniform(-1e3, 1e3)] * 4)
        return struct.unpack('<f', struct.pack('<f', v))[0]
    raise AssertionError(name)


def _length(rng: random.Random, bound=None) -> int:
    n = rng.choice([0, 0, 1, 2, 3, 5, 7, 8, 13])
    return min(n, bound) if bound is not None else n


def _string(rng: random.Random, bound=None) -> str:
    s = rng.choice(_WORDS)
    return s[:bound] if bound is not None else s


def random_value(rng: random.Random, t):
    if isinstance(t, d.BasicType):
        return _basic(rng, t.typename)
    if isinstance(t, d.AbstractString):
        return _string(rng, getattr(t, 'maximum_size', None))
    if isinstance(t, d.NamespacedType):
        return random_msg(rng, _nested_class(t))
    assert isinstance(t, d.AbstractNestedType), t
    vt = t.value_type
    if isinstance(t, d.Array):
        n = t.size
    else:
        n = _length(rng, getattr(t, 'maximum_size', None))
    items = [random_value(rng, vt) for _ in range(n)]
    if isinstance(vt, d.BasicType) and vt.typename in _TC:
        if isinstance(t, d.Array):
            return np.array(items, dtype=_NP[vt.typename])
        return array.array(_TC[vt.typename], items)
    return items


def random_msg(rng: random.Random, cls: type):
    m = cls()
    for name, t in zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES):
        setattr(m, name, random_value(rng, t))
    return m


def same(a, b) -> bool:
    """Field-wise equality; NaN equals NaN, -0.0 differs from 0.0 (bit compare)."""
    if hasattr(type(a), 'get_fields_and_field_types'):
        return type(a) is type(b) and all(
            same(getattr(a, f), getattr(b, f)) for f in type(a).get_fields_and_field_types())
    if isinstance(a, float):
        return isinstance(b, float) and struct.pack('<d', a) == struct.pack('<d', b)
    if isinstance(a, (array.array, np.ndarray)):
        return type(a) is type(b) and len(a) == len(b) and a.tobytes() == b.tobytes()
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(same, a, b))
    return a == b


def check_against_rmw(msg, ours: bytes, ref: bytes) -> None:
    """``ours`` equals ``ref`` up to its length except where ours holds zero padding."""
    assert ours[:4] == b'\x00\x01\x00\x00'
    assert len(ours) <= len(ref)
    bad = [i for i in range(len(ours)) if ours[i] != ref[i] and ours[i] != 0]
    assert not bad, (bad[:10], ours.hex(), ref.hex())
    back = deserialize_message(ours, type(msg))
    assert same(back, msg)


def _messages(name: str, count: int, seed: int):
    cls = msg_class(name)
    rng = random.Random(seed)
    yield cls()                                    # defaults: empty sequences and strings
    for _ in range(count):
        yield random_msg(rng, cls)


@pytest.mark.parametrize('name', PROJECT_TYPES + EXTRA_TYPES)
def test_encoder_matches_serialize_message(name):
    cls = msg_class(name)
    enc = encoder_for(cls)
    assert enc is not None, name
    assert encoder_for(cls) is enc                 # cached
    for i, msg in enumerate(_messages(name, 60, hash(name) & 0xffff)):
        ours = enc(msg)
        assert isinstance(ours, bytes)
        check_against_rmw(msg, ours, serialize_message(msg))


def test_exact_bytes_simple_types():
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    for s in ['', 'a', 'abc', 'abcd', 'Größe']:  # no padding at all in a String
        m = String(data=s)
        assert encoder_for(String)(m) == serialize_message(m)
    m = Clock(clock=Time(sec=-5, nanosec=999999999))
    assert encoder_for(Clock)(m) == serialize_message(m)


def test_plant_state_layout():
    from ftc_msgs.msg import PlantState
    m = PlantState()
    m.header.stamp.sec, m.header.frame_id, m.step = 3, 'ab', 7
    m.x = array.array('d', [1.0, 2.0])
    m.status = 2
    got = encoder_for(PlantState)(m)
    want = (b'\x00\x01\x00\x00' + struct.pack('<iII', 3, 0, 3) + b'ab\x00' + b'\x00'
            + struct.pack('<QI', 7, 2) + b'\x00' * 4 + struct.pack('<2d', 1.0, 2.0)
            + struct.pack('<II', 0, 0) + b'\x02')         # empty y, y_dot: no alignment
    assert got == want


def test_values_not_in_rclpy_form():
    """Sequences set with check_fields off (lists, numpy) encode like rclpy converts them."""
    from ftc_msgs.msg import FailureState
    m = FailureState(check_fields=False)
    m.names = ['a', 'bb']
    m.groups = [1, 2]
    m.modes = [0, 3]
    m.values = np.array([0.5, 1.5])
    m.since = [0.0, 2.0]
    ours = encoder_for(FailureState)(m)
    check_against_rmw(FailureState(names=['a', 'bb'], groups=[1, 2], modes=[0, 3],
                                   values=[0.5, 1.5], since=[0.0, 2.0]),
                      ours, serialize_message(m))


def test_embedded_nul_truncates_like_rclpy():
    from std_msgs.msg import String
    m = String(data='ab\x00cd')
    assert encoder_for(String)(m) == serialize_message(m)


def test_unsupported_type_falls_back():
    class Fake:
        __slots__ = ['_w', '_check_fields']
        SLOT_TYPES = (d.UnboundedWString(),)
    assert encoder_for(Fake) is None
    assert encoder_for(Fake) is None               # the None is cached too


def test_value_encoder_cannot_pack_falls_back():
    from std_msgs.msg import Float32
    m = Float32(check_fields=False)
    m.data = 1e300                                  # struct 'f' refuses; rclpy casts to inf
    with pytest.raises((OverflowError, struct.error)):
        encoder_for(Float32)(m)
    assert encode.serialize(m) == serialize_message(m)
    m2 = Float32(data=1.5)
    assert encode.serialize(m2) == serialize_message(m2)


def _publish_once_matched(pubs, sent) -> None:
    """Wait (5 s at most) until every publisher has matched, then publish what ``sent`` holds."""
    t0 = time.monotonic()
    while (any(p.get_subscription_count() == 0 for p in pubs.values())
           and time.monotonic() - t0 < 5):
        time.sleep(0.05)
    for topic, msgs in sent.items():
        for m in msgs:
            pubs[topic].publish(m)


def test_length_equals_wire_length():
    """What a raw subscription takes through the middleware has our bytes' length."""
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=100 + os.getpid() % 100)
    try:
        node = rclpy.create_node('encode_wire_test', context=ctx)
        got = {}
        sent = {}
        pubs = {}
        for k, name in enumerate(PROJECT_TYPES + EXTRA_TYPES):
            cls = msg_class(name)
            topic = '/encode_test_%d' % k
            got[topic] = []
            node.create_subscription(cls, topic, got[topic].append, 50, raw=True)
            pubs[topic] = node.create_publisher(cls, topic, 50)
            sent[topic] = list(_messages(name, 6, k))
        _publish_once_matched(pubs, sent)
        t0 = time.monotonic()
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        while (sum(map(len, got.values())) < sum(map(len, sent.values()))
               and time.monotonic() - t0 < 10):
            ex.spin_once(timeout_sec=0.05)
        for topic, msgs in sent.items():
            assert len(got[topic]) == len(msgs), topic
            for m, wire in zip(msgs, got[topic]):
                ours = encoder_for(type(m))(m)
                assert len(wire) == len(ours), (topic, wire.hex(), ours.hex())
                check_against_rmw(m, ours, wire)
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_string_sequence_cache():
    from ftc_msgs.msg import ActuatorCommand
    enc = encoder_for(ActuatorCommand)
    m = ActuatorCommand(names=['u0', 'ü1', ''], effort=[1.0, 2.0, 3.0])
    first = enc(m)
    assert enc(m) == first                          # from the cache
    encode._STRSEQ.clear()
    assert enc(m) == first
    check_against_rmw(m, first, serialize_message(m))
    m.names = ['a\x00b']                              # rclpy cuts at NUL: the fallback does it
    with pytest.raises(ValueError):
        enc(m)
    assert deserialize_message(encode.serialize(m), ActuatorCommand).names == ['a']


def test_intra_raw_subscriber_gets_encoded_bytes():
    """IntraProcess hands a raw in-process subscriber the encoder's bytes."""
    from types import SimpleNamespace

    from ftc_msgs.msg import PlantState
    from std_msgs.msg import Float32

    from ftc_ros.nodes.intra import IntraProcess

    bus = IntraProcess()
    node = SimpleNamespace(get_fully_qualified_name=lambda: '/rec')
    got = []
    for ty, topic in ((PlantState, '/plant/state'), (Float32, '/f')):
        pub = SimpleNamespace(msg_type=ty, local=())
        bus.publishers[topic] = [pub]
        assert bus._link((node, ty, topic, topic, got.append, 10, {'raw': True})) is None
        (cb,) = pub.local
        m = random_msg(random.Random(1), ty) if ty is PlantState else Float32(check_fields=False)
        if ty is Float32:
            m.data = 1e300                        # the encoder refuses: serialize_message
        cb(m)
        if ty is PlantState:
            assert got[-1] == encoder_for(ty)(m)
        else:                                     # 1e300 as float32: inf, like rclpy
            assert deserialize_message(got[-1], Float32).data == math.inf


class _RecordingPublisher:
    """Stands in for an rclpy publisher: keeps what publish() is handed."""

    def __init__(self, msg_type):
        from rclpy.qos import QoSProfile
        self.msg_type = msg_type
        self.topic_name = '/t'
        self.handle = None
        self.qos_profile = QoSProfile(depth=1)
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)


def test_node_publisher_hands_the_middleware_encoded_bytes(monkeypatch):
    """intra.Publisher (every node's) publishes the encoder's bytes, else rclpy's message.

    A value the encoder refuses (a float32 overflow, a NUL in a string of a sequence) and
    a message of another type go to rclpy's publish as the message itself (rclpy converts
    or raises there); FTC_ROS_FAST_CDR=0 turns the bytes off.
    """
    from ftc_msgs.msg import ActuatorCommand
    from std_msgs.msg import Float32, String

    from ftc_ros.nodes import intra

    cmd = ActuatorCommand(names=['u1', 'u2'], effort=[1.0, -2.0], step=7)
    pub = intra.Publisher(_RecordingPublisher(ActuatorCommand), None)
    pub.publish(cmd)
    assert pub.pub.sent[-1] == encoder_for(ActuatorCommand)(cmd)
    assert same(deserialize_message(pub.pub.sent[-1], ActuatorCommand), cmd)
    nul = ActuatorCommand(names=['a\x00b'], effort=[1.0])
    pub.publish(nul)
    assert pub.pub.sent[-1] is nul
    other = String(data='x')
    pub.publish(other)
    assert pub.pub.sent[-1] is other
    f = Float32(check_fields=False)
    f.data = 1e300
    fpub = intra.Publisher(_RecordingPublisher(Float32), None)
    fpub.publish(f)
    assert fpub.pub.sent[-1] is f
    monkeypatch.setattr(intra, 'FAST_CDR', False)
    slow = intra.Publisher(_RecordingPublisher(ActuatorCommand), None)
    slow.publish(cmd)
    assert slow.pub.sent[-1] is cmd


def test_node_publisher_bytes_arrive_as_the_message():
    """Through the middleware, what intra.Publisher sent arrives as the message.

    Both at rclpy's typed subscription and at the nodes' (intra.create_subscription: raw
    bytes decoded by ftc_ros.bag.decode), with the same field types.
    """
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from ftc_ros.nodes import intra
    ctx = Context()
    rclpy.init(context=ctx, domain_id=100 + (os.getpid() + 37) % 100)
    try:
        node = rclpy.create_node('encode_publish_test', context=ctx)
        got, ours, sent, pubs = {}, {}, {}, {}
        for k, name in enumerate(PROJECT_TYPES):
            cls = msg_class(name)
            topic = '/encode_publish_%d' % k
            got[topic], ours[topic] = [], []
            node.create_subscription(cls, topic, got[topic].append, 50)
            sub = intra.create_subscription(node, cls, topic, ours[topic].append, 50)
            assert sub.raw
            pubs[topic] = intra.Publisher(node.create_publisher(cls, topic, 50), None)
            assert pubs[topic].enc is not None
            sent[topic] = list(_messages(name, 6, 100 + k))
        _publish_once_matched(pubs, sent)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        t0 = time.monotonic()
        while (sum(map(len, got.values())) + sum(map(len, ours.values()))
               < 2 * sum(map(len, sent.values())) and time.monotonic() - t0 < 10):
            ex.spin_once(timeout_sec=0.05)
        for topic, msgs in sent.items():
            assert len(got[topic]) == len(msgs) == len(ours[topic]), topic
            for m, back, mine in zip(msgs, got[topic], ours[topic]):
                assert same(back, m), topic
                assert same(mine, back), topic
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.parametrize('name', PROJECT_TYPES + EXTRA_TYPES)
def test_decoder_matches_deserialize_message(name):
    """decode.decoder_for gives what rclpy's deserialize_message gives, field types too."""
    from ftc_ros.bag.decode import decoder_for
    cls = msg_class(name)
    dec = decoder_for(cls)
    fixed = any(isinstance(t, d.Array) for t in _all_slot_types(cls))
    octet = any(isinstance(t, d.BasicType) and t.typename == 'char'
                or isinstance(getattr(t, 'value_type', None), d.BasicType)
                and t.value_type.typename in ('octet', 'char') for t in _all_slot_types(cls))
    if fixed or octet:
        assert dec is None, name                   # numpy arrays, bytes: rclpy's conversion
        return
    assert dec is not None, name
    for m in _messages(name, 25, 7):
        for data in (serialize_message(m), encoder_for(cls)(m)):
            back = dec(data)
            ref = deserialize_message(data, cls)
            assert same(back, ref), (name, back, ref)
            assert same(back, m), name
            assert back._check_fields == ref._check_fields


def _all_slot_types(cls):
    """Every field type of ``cls`` and of the messages it holds."""
    out = []
    for t in cls.SLOT_TYPES:
        out.append(t)
        inner = getattr(t, 'value_type', t)
        if isinstance(inner, d.NamespacedType):
            out += _all_slot_types(_nested_class(inner))
    return out


def test_decode_falls_back_on_bytes_it_cannot_read():
    from ftc_msgs.msg import ActuatorCommand

    from ftc_ros.bag.decode import decode, decoder_for
    m = ActuatorCommand(names=['a', 'b'], effort=[1.0, 2.0], step=3)
    data = serialize_message(m)
    with pytest.raises(struct.error):
        decoder_for(ActuatorCommand)(data[:20])          # short: the decoder raises ...
    with pytest.raises(Exception):
        decode(data[:20], ActuatorCommand)                # ... and so does rclpy's
    big = b'\x00\x00' + data[2:]                          # a big-endian header: refused
    with pytest.raises(ValueError):
        decoder_for(ActuatorCommand)(big)
    assert same(decode(data, ActuatorCommand), m)
