"""bag_recorder: records the run's topics to a rosbag2 bag with the MCAP storage plugin.

Subscribes to the contract topics (design.md) plus any named in
``bag.topics``, with raw (serialized) callbacks: the bytes go to the MCAP
file as they arrive, no decode and re-encode. In lockstep the log time of a
message is its header stamp (read from the CDR bytes); in realtime the
receive time. SIGINT/SIGTERM finalize the bag (index and metadata.yaml).
"""
from __future__ import annotations

import struct
import time
from typing import Dict, List

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag import CONTRACT_TOPICS, BagWriter, provenance_info, qos_yaml
from ..params import Field, validate
from .common import ReadyReporter, declare_schema, run_node

RECORDER_SCHEMA = {
    'bag.path': Field('str', doc='output bag directory (must not exist or be empty)'),
    'bag.topics': Field('str[]', required=False, default=None,
                        doc='extra topics to record (name:type, e.g. /joint_states:'
                            'sensor_msgs/msg/JointState)'),
    'bag.stamp_time': Field('bool', required=False, default=True,
                            doc='log time = header stamp (lockstep); false: receive time'),
    'bag.scenario_file': Field('str', required=False, default='',
                               doc='scenario file recorded into the bag'),
    'graph.mode': Field('str', required=False, default='lockstep',
                        choices=['lockstep', 'realtime']),
}

EXTRA_TOPICS = {'failures/state': 'ftc_msgs/msg/FailureState',
                '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}

_TYPES_PY = {
    'ftc_msgs/msg/PlantState': ('ftc_msgs.msg', 'PlantState'),
    'ftc_msgs/msg/ReferenceState': ('ftc_msgs.msg', 'ReferenceState'),
    'ftc_msgs/msg/ActuatorCommand': ('ftc_msgs.msg', 'ActuatorCommand'),
    'ftc_msgs/msg/FailureEvent': ('ftc_msgs.msg', 'FailureEvent'),
    'ftc_msgs/msg/FailureState': ('ftc_msgs.msg', 'FailureState'),
    'ftc_msgs/msg/ControllerStatus': ('ftc_msgs.msg', 'ControllerStatus'),
    'diagnostic_msgs/msg/DiagnosticArray': ('diagnostic_msgs.msg', 'DiagnosticArray'),
    'sensor_msgs/msg/JointState': ('sensor_msgs.msg', 'JointState'),
    'rosgraph_msgs/msg/Clock': ('rosgraph_msgs.msg', 'Clock'),
}


def header_stamp_ns(data: bytes) -> int:
    """header.stamp (first field) of a CDR message in integer ns."""
    sec, nsec = struct.unpack_from('<iI' if data[1] in (1, 3) else '>iI', data, 4)
    return sec * 1_000_000_000 + nsec


def _py_type(msgtype: str):
    import importlib
    mod, name = _TYPES_PY.get(msgtype) or (msgtype.rsplit('/', 2)[0].replace('/', '.') + '.msg',
                                           msgtype.rsplit('/', 1)[1])
    return getattr(importlib.import_module(mod), name)


class BagRecorder(Node):
    """Recorder node: contract topics -> rosbag2/MCAP."""

    def __init__(self):
        super().__init__('bag_recorder')
        p = validate(declare_schema(self, RECORDER_SCHEMA), RECORDER_SCHEMA,
                     '<parameters of bag_recorder>')
        self.stamp_time = p['bag.stamp_time']
        scenario_text = None
        if p['bag.scenario_file']:
            with open(p['bag.scenario_file']) as fh:
                scenario_text = fh.read()
        topics: Dict[str, str] = {('/' + t if not t.startswith('/') else t): ty
                                  for t, ty in {**CONTRACT_TOPICS, **EXTRA_TOPICS}.items()}
        for spec in p['bag.topics'] or []:
            name, _, ty = spec.partition(':')
            topics[name if name.startswith('/') else '/' + name] = ty
        self.writer = BagWriter(p['bag.path'], scenario_text=scenario_text,
                                provenance=provenance_info())
        lockstep = p['graph.mode'] == 'lockstep'
        self.subs: List = []
        self.counts: Dict[str, int] = {}
        self.last_step: Dict[str, int] = {}
        self.gaps: Dict[str, int] = {}
        for topic, ty in topics.items():
            latched = topic in ('/failures/state', '/failures/events')
            if latched:
                qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
                qtext = qos_yaml(durability='transient_local', depth=1000)
            elif lockstep and topic != '/diagnostics':
                qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                                 reliability=ReliabilityPolicy.RELIABLE)
                qtext = qos_yaml(history='keep_all')
            else:
                qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                                 reliability=ReliabilityPolicy.BEST_EFFORT)
                qtext = qos_yaml(reliability='best_effort', depth=1)
            self.writer.add_topic(topic, ty, qtext)
            self.counts[topic] = 0
            self.subs.append(self.create_subscription(
                _py_type(ty), topic, lambda data, t=topic, ty=ty: self._msg(t, ty, data), qos,
                raw=True))
        self.ready = ReadyReporter(self, 'bag_recorder')
        self.get_logger().info(f'recording {len(topics)} topics to {p["bag.path"]}')

    def _msg(self, topic: str, msgtype: str, data: bytes) -> None:
        has_stamp = msgtype != 'rosgraph_msgs/msg/Clock'
        t = header_stamp_ns(data) if (self.stamp_time and has_stamp) else time.time_ns()
        self.writer.write_raw(topic, t, data)
        self.counts[topic] += 1

    def drain(self, executor) -> None:
        """On SIGTERM: take what is still in flight until the topics are quiet for 0.3 s."""
        quiet_since = time.monotonic()
        last = sum(self.counts.values())
        t_end = quiet_since + 5.0
        while time.monotonic() < t_end and time.monotonic() - quiet_since < 0.3:
            executor.spin_once(timeout_sec=0.05)
            now = sum(self.counts.values())
            if now != last:
                last = now
                quiet_since = time.monotonic()

    def on_shutdown(self) -> None:
        """Finalize the bag (index, metadata.yaml)."""
        self.writer.close()
        self.get_logger().info(f'bag closed: {sum(self.counts.values())} messages')


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros bag_recorder`)."""
    return run_node(BagRecorder, argv)


if __name__ == '__main__':
    raise SystemExit(main())
