"""Names every module of :mod:`ftc_ros.bag` shares: topics, record names, errors, MCAP framing.

Nothing here imports anything beyond the standard library and ftc_ros's code table.
"""
from __future__ import annotations

import struct

from ..core import codes as _codes

#: Contract topics (design.md, "Topics every bag holds") and their types.
#: The names are relative; bags record them fully qualified (``/plant/state``),
#: as rosbag2 does. Every function here accepts both spellings.
CONTRACT_TOPICS = {
    'plant/state': 'ftc_msgs/msg/PlantState',
    'reference/state': 'ftc_msgs/msg/ReferenceState',
    'actuators/command': 'ftc_msgs/msg/ActuatorCommand',
    'actuators/applied': 'ftc_msgs/msg/ActuatorCommand',
    'failures/events': 'ftc_msgs/msg/FailureEvent',
    'controller/status': 'ftc_msgs/msg/ControllerStatus',
    'sensors/measured': 'ftc_msgs/msg/MeasuredState',
}
#: contract topics that bags recorded before them lack (readers treat them as optional)
LATER_TOPICS = ('sensors/measured',)

#: Topics holding the scenario file text and the provenance (JSON), one message each.
SCENARIO_TOPIC = '/ftc/scenario'
PROVENANCE_TOPIC = '/ftc/provenance'

#: Names of the MCAP metadata records (and metadata.yaml custom_data keys).
META_SCENARIO = 'ftc_ros.scenario'
META_PROVENANCE = 'ftc_ros.provenance'
META_SERIES = 'ftc_ros.series'
#: How the live recorder recorded (mode, log-time rule, step gaps): JSON, see bag_recorder.
META_RECORDING = 'ftc_ros.recording'
#: What ``ftc-ros bag repair`` recovered (JSON).
META_REPAIR = 'ftc_ros.repair'

#: FailureRecord.mode -> FailureEvent.MODE_* (from the one table, ftc_ros.core.codes).
FAILURE_MODES = {name: code for code, name in enumerate(_codes.MODE_NAMES)}
#: other spellings accepted on writing -> the record's mode name
MODE_ALIASES = {**{alias: _codes.MODE_NAMES[code] for alias, code in _codes.MODE_ALIASES.items()
                   if alias not in FAILURE_MODES}, 'repair': 'healthy'}
#: FailureRecord.source -> FailureEvent.SOURCE_*.
FAILURE_SOURCES = {name: code for code, name in enumerate(_codes.SOURCE_NAMES)}

#: The distribution written to metadata.yaml's ros_distro when ROS_DISTRO is unset.
ROS_DISTRO = 'kilted'

MCAP_MAGIC = b'\x89MCAP0\r\n'
OP_MESSAGE = 0x05
OP_MESSAGE_INDEX = 0x07
MSG_HEADER = struct.Struct('<BQHIQQ')       # opcode, length, channel, sequence, log, publish
MSG_HEADER_SIZE = MSG_HEADER.size            # 31
CDR_LE = b'\x00\x01\x00\x00'                # CDR little-endian encapsulation header


class BagError(ValueError):
    """A bag could not be read or written as asked (bad path, corrupt file, unknown type)."""


def fq(topic: str) -> str:
    """Return the fully qualified form of a topic name (``plant/state`` -> ``/plant/state``)."""
    topic = str(topic)
    return topic if topic.startswith('/') else '/' + topic


def msgtype_name(msgtype: str) -> str:
    """Normalise ``pkg/Type`` to ``pkg/msg/Type``."""
    parts = str(msgtype).split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    return str(msgtype)
