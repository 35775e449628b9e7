"""rosbag2 bags with the MCAP storage plugin: writing, reading, the contract topics.

A bag is a directory ``NAME/`` holding ``NAME_0.mcap`` and ``metadata.yaml``, as
``ros2 bag record -s mcap`` writes it (rosbag2 metadata version 9), so rosbag2,
rosbags, Foxglove and the ``mcap`` tools read it. The modules:

* :mod:`~ftc_ros.bag.common`: contract topics, record names, :class:`BagError`, MCAP framing
* :mod:`~ftc_ros.bag.types`: the type store with ftc_msgs, ros2msg schema text, RIHS01 hashes
* :mod:`~ftc_ros.bag.qos`: offered_qos_profiles YAML, recording and replay QoS
* :mod:`~ftc_ros.bag.provenance`: where a bag came from
* :mod:`~ftc_ros.bag.cdr`: fixed CDR layouts (numpy packing, the column decoder)
* :mod:`~ftc_ros.bag.scan`: the MCAP record scanner (no index needed)
* :mod:`~ftc_ros.bag.writer`: :class:`BagWriter` and :func:`write_result` (numpy bulk path)
* :mod:`~ftc_ros.bag.live`: :class:`LiveBagWriter` (``mcap.writer.Writer``), the recorder's
* :mod:`~ftc_ros.bag.reader`: :func:`read_messages`, :func:`read_info`, the column reader
* :mod:`~ftc_ros.bag.result`: :func:`result_from_bag`, RunResult from any ftc_ros bag
* :mod:`~ftc_ros.bag.repair`: :func:`repair_bag` after a crash

rclpy is optional: no module here imports it at module level.
"""
from __future__ import annotations

from .cdr import Layout, RawMessages, RowPacker, decode_columns, stack_rows
from .common import (CONTRACT_TOPICS, FAILURE_MODES, FAILURE_SOURCES, META_PROVENANCE,
                     META_RECORDING, META_REPAIR, META_SCENARIO, META_SERIES, PROVENANCE_TOPIC,
                     ROS_DISTRO, SCENARIO_TOPIC, BagError, fq, msgtype_name)
from .live import LiveBagWriter
from .provenance import provenance_info
from .qos import (offered_qos_yaml, parse_qos, qos_compatible, qos_dict, qos_profiles, qos_yaml,
                  recording_qos, replay_qos)
from .reader import (bag_files, bag_path, contract_columns, guess_mode, read_info,
                     read_messages, recording_info, scenario_text, series_info)
from .repair import repair_bag
from .result import read_result, result_from_bag
from .scan import Scan, scan_mcap
from .types import (constants, deserialize, known, message, msg_dir, msgdef_text, stamp,
                    type_hash, typestore)
from .writer import BagWriter, write_result

__all__ = [
    'CONTRACT_TOPICS',
    'FAILURE_MODES',
    'FAILURE_SOURCES',
    'META_PROVENANCE',
    'META_RECORDING',
    'META_REPAIR',
    'META_SCENARIO',
    'META_SERIES',
    'PROVENANCE_TOPIC',
    'ROS_DISTRO',
    'SCENARIO_TOPIC',
    'BagError',
    'BagWriter',
    'Layout',
    'LiveBagWriter',
    'RawMessages',
    'RowPacker',
    'Scan',
    'bag_files',
    'bag_path',
    'constants',
    'contract_columns',
    'decode_columns',
    'deserialize',
    'fq',
    'guess_mode',
    'known',
    'message',
    'msg_dir',
    'msgdef_text',
    'msgtype_name',
    'offered_qos_yaml',
    'parse_qos',
    'provenance_info',
    'qos_compatible',
    'qos_dict',
    'qos_profiles',
    'qos_yaml',
    'read_info',
    'read_messages',
    'read_result',
    'recording_info',
    'recording_qos',
    'repair_bag',
    'replay_qos',
    'result_from_bag',
    'scan_mcap',
    'scenario_text',
    'series_info',
    'stack_rows',
    'stamp',
    'type_hash',
    'typestore',
    'write_result',
]
