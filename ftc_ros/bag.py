"""rosbag2 bags with the MCAP storage plugin: writing, reading, the contract topics.

A bag is a directory ``NAME/`` holding ``NAME_0.mcap`` and ``metadata.yaml``, as
``ros2 bag record -s mcap`` writes it (rosbag2 metadata version 9), so rosbag2,
rosbags, Foxglove and the ``mcap`` tools read it.

Writing (:class:`BagWriter`) frames the MCAP records itself with the ``mcap``
package's record classes (``mcap.records``): ``mcap.writer.Writer`` adds about
120 000 messages/s here and has no bulk path, which is too slow for a 200 s
run at 1 kHz (1 million messages); rosbags' writer closes a chunk only at
1 MiB, so a killed writer loses up to 1 MiB. Here every chunk (``chunk_size``
bytes, 32 KiB by default) is written and flushed to the OS as it closes;
schemas, channels and metadata records go to the data section at once, outside
chunks, so a killed writer loses only the chunk in progress.

Schemas are ``ros2msg`` text as rosbag2's ``LocalMessageDefinitionSource``
builds it: the type's .msg file verbatim (comments included), then each
dependency after a line of 80 ``=`` and ``MSG: pkg/Type`` (the name as the
.msg file spells it), depth first, each type once. Channels carry
``offered_qos_profiles`` (YAML text) and ``topic_type_hash`` (RIHS01, computed
by rosbags; it matches the hash rosidl generates for ftc_msgs).

Reading (:func:`read_messages`, :func:`read_info`) goes through rosbags'
``AnyReader`` with the ftc_msgs types added, so bags without embedded
definitions decode too. :func:`read_result` scans the MCAP records itself and
decodes each topic's messages with numpy in one go when they share one layout
(30 us per message through rosbags would make a 200 s run take 30 s). Problems
with the input raise :class:`BagError` (a ``ValueError``); the input is never
modified.

rclpy is optional: nothing here imports it.
"""
from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import itertools
import json
import operator
import os
import re
import struct
import subprocess
import sys
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import numpy as np
import yaml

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
}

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

#: FailureRecord.mode -> FailureEvent.MODE_* (aliases accepted on writing).
FAILURE_MODES = {'healthy': 0, 'stuck': 1, 'lock': 2, 'float': 3, 'hardover': 4, 'loe': 5}
_MODE_ALIASES = {'lock_in_place': 'lock', 'hard_over': 'hardover',
                 'loss_of_effectiveness': 'loe', 'repair': 'healthy'}
#: FailureRecord.source -> FailureEvent.SOURCE_*.
FAILURE_SOURCES = {'schedule': 0, 'service': 1, 'watchdog': 2, 'expired': 3}

#: The distribution written to metadata.yaml's ros_distro when ROS_DISTRO is unset.
ROS_DISTRO = 'kilted'

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_SEP = '=' * 80 + '\n'
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_MSG_HEADER = struct.Struct('<BQHIQQ')      # opcode, length, channel, sequence, log, publish
_MSG_HEADER_SIZE = _MSG_HEADER.size          # 31
_CDR_LE = b'\x00\x01\x00\x00'               # CDR little-endian encapsulation header
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}   # RMW_DURATION_INFINITE as rosbag2 writes it


class BagError(ValueError):
    """A bag could not be read or written as asked (bad path, corrupt file, unknown type)."""


def fq(topic: str) -> str:
    """Return the fully qualified form of a topic name (``plant/state`` -> ``/plant/state``)."""
    topic = str(topic)
    return topic if topic.startswith('/') else '/' + topic


def _msgtype_name(msgtype: str) -> str:
    """Normalise ``pkg/Type`` to ``pkg/msg/Type``."""
    parts = str(msgtype).split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    return str(msgtype)


# --------------------------------------------------------------------------------------
# Type registry
# --------------------------------------------------------------------------------------

def msg_dir() -> Path:
    """Directory holding the ftc_msgs ``.msg`` files.

    The installed package's share directory when ament can find ftc_msgs (a
    sourced workspace), otherwise the source tree's ``msg_defs/msg``.
    """
    # ftc_msgs not installed, no ament index, or AMENT_PREFIX_PATH unset: the source tree
    with contextlib.suppress(ImportError, LookupError, OSError, ValueError):
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('ftc_msgs')) / 'msg'
        if share.is_dir() and any(share.glob('*.msg')):
            return share
    return Path(__file__).resolve().parents[1] / 'msg_defs' / 'msg'


@functools.cache
def _project_msg_texts() -> dict[str, str]:
    """``ftc_msgs/msg/Type`` -> .msg text for every ftc_msgs message."""
    folder = msg_dir()
    texts = {f'ftc_msgs/msg/{p.stem}': p.read_text(encoding='utf-8')
             for p in sorted(folder.glob('*.msg'))}
    if not texts:
        raise BagError(f'no ftc_msgs .msg files found in {folder}')
    return texts


def _base_store_name() -> Any:
    from rosbags.typesys import Stores
    for name in ('ROS2_KILTED', 'ROS2_JAZZY', 'ROS2_IRON', 'ROS2_HUMBLE'):
        if hasattr(Stores, name):
            return getattr(Stores, name)
    return Stores.LATEST  # pragma: no cover


@functools.cache
def typestore() -> Any:
    """Return the rosbags Typestore: ROS 2 Kilted's types plus ftc_msgs (cached, shared).

    Kilted is the distribution the project runs (and rosbags 0.11's ``LATEST``);
    JAZZY is the fallback on an older rosbags.
    """
    from rosbags.typesys import get_types_from_msg, get_typestore
    store = get_typestore(_base_store_name())
    types: dict[str, Any] = {}
    for name, text in _project_msg_texts().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _require_type(msgtype: str) -> str:
    name = _msgtype_name(msgtype)
    if name not in typestore().fielddefs:
        raise BagError(f'unknown message type {msgtype!r}: neither ftc_msgs nor the ROS 2 '
                       f'base types define it')
    return name


_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVE_NAMES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                    'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}


def _share_msg_file(pkg: str, name: str) -> Path | None:
    """Find the installed .msg file of pkg/name (None if there is none)."""
    candidates = []
    with contextlib.suppress(ImportError, LookupError, OSError, ValueError):
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(pkg)))
    candidates.append(Path(sys.prefix) / 'share' / pkg)   # the ros-* wheels install here
    for share in candidates:
        path = share / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
    return None


@functools.cache
def _own_msg_text(msgtype: str) -> str:
    """Return the .msg text of one type (without its dependencies)."""
    full = _msgtype_name(msgtype)
    if full in _project_msg_texts():
        return _project_msg_texts()[full]
    pkg, _, name = full.split('/')
    path = _share_msg_file(pkg, name)
    if path is not None:
        return path.read_text(encoding='utf-8')
    # No .msg file installed: rosbags' own rendering of the definition.
    text, _ = typestore().generate_msgdef(full, ros_version=2)
    return text.split(_SEP, 1)[0]


@functools.cache
def msgdef_text(msgtype: str) -> str:
    """Return the complete ``ros2msg`` definition of a type, as rosbag2 stores it."""
    root = _require_type(msgtype)
    seen = set()

    def deps(text: str, pkg: str) -> list[str]:
        found = set()
        for match in _FIELD_TYPE_RE.finditer(text):
            typ = match.group(1)
            if typ in _PRIMITIVE_NAMES:
                continue
            found.add(typ if '/' in typ else f'{pkg}/{typ}')
        return sorted(found)

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'definition of {root} nests too deep')
        text = _own_msg_text(name)
        out = text
        for dep in deps(text, name.split('/', 1)[0]):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + _SEP + 'MSG: ' + dep + '\n' + append(dep, depth - 1)
        return out

    return append(root, 50)


@functools.cache
def type_hash(msgtype: str) -> str:
    """RIHS01 type description hash of a type (as rosidl generates it)."""
    return typestore().hash_rihs01(_require_type(msgtype))


_NP_OF = {'bool': np.bool_, 'byte': np.uint8, 'char': np.uint8, 'octet': np.uint8,
          'int8': np.int8, 'uint8': np.uint8, 'int16': np.int16, 'uint16': np.uint16,
          'int32': np.int32, 'uint32': np.uint32, 'int64': np.int64, 'uint64': np.uint64,
          'float32': np.float32, 'float64': np.float64}


def _default_value(desc: tuple[Any, Any]) -> Any:
    from rosbags.interfaces import Nodetype
    kind, detail = desc
    if kind == Nodetype.NAME:
        return message(detail)
    if kind == Nodetype.BASE:
        typ = detail[0]
        if typ in ('string', 'wstring'):
            return ''
        return False if typ == 'bool' else (0.0 if typ.startswith('float') else 0)
    (sub_kind, sub_detail), size = detail
    if sub_kind == Nodetype.BASE and sub_detail[0] in _NP_OF:
        n = size if kind == Nodetype.ARRAY else 0
        return np.zeros(n, dtype=_NP_OF[sub_detail[0]])
    if kind == Nodetype.ARRAY:
        return [_default_value((sub_kind, sub_detail)) for _ in range(size)]
    return []


def _coerce_value(desc: tuple[Any, Any], value: Any) -> Any:
    from rosbags.interfaces import Nodetype
    kind, detail = desc
    if kind == Nodetype.NAME:
        return message(detail, **value) if isinstance(value, Mapping) else value
    if kind in (Nodetype.SEQUENCE, Nodetype.ARRAY):
        (sub_kind, sub_detail), _ = detail
        if sub_kind == Nodetype.BASE and sub_detail[0] in _NP_OF:
            return np.ascontiguousarray(np.asarray(value, dtype=_NP_OF[sub_detail[0]]).ravel())
        if sub_kind == Nodetype.NAME:
            return [message(sub_detail, **v) if isinstance(v, Mapping) else v for v in value]
        return list(value)
    if kind == Nodetype.BASE:
        typ = detail[0]
        if typ == 'bool':
            return bool(value)
        if typ.startswith('float'):
            return float(value)
        if typ in ('string', 'wstring'):
            return str(value)
        return int(value)
    return value  # pragma: no cover


def message(msgtype: str, **fields: Any) -> Any:
    """Build a rosbags message object of ``msgtype`` (``pkg/msg/Type`` or ``pkg/Type``).

    Missing fields get zero / empty defaults; numeric arrays become numpy arrays
    (``float64[]`` -> ``np.float64``); nested messages may be given as dicts.
    """
    name = _require_type(msgtype)
    store = typestore()
    _, fdefs = store.fielddefs[name]
    known = {fname for fname, _ in fdefs}
    if unknown := set(fields) - known:
        raise BagError(f'{name} has no field(s) {sorted(unknown)}; fields: {sorted(known)}')
    values = {}
    for fname, desc in fdefs:
        values[fname] = (_coerce_value(desc, fields[fname]) if fname in fields
                         else _default_value(desc))
    return store.types[name](**values)


def stamp(t_ns: int) -> Any:
    """builtin_interfaces/msg/Time from integer nanoseconds (floats are refused)."""
    t_ns = operator.index(t_ns)
    sec, nanosec = divmod(t_ns, 1_000_000_000)
    return typestore().types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)


def deserialize(store: Any, raw: bytes, msgtype: str) -> Any:
    """Decode CDR bytes with a rosbags Typestore, tolerating slack after the message.

    rosbags refuses more than 3 bytes after the message's end ("CDR message size
    mismatch"), but ``rclpy.serialization.serialize_message`` (rmw_fastrtps)
    returns its size estimate, up to 8 bytes more than the message with
    uninitialised content; Fast CDR, rclpy and mcap_ros2 ignore such bytes.
    Here they are ignored too (the message itself must be complete).
    """
    from rosbags.serde import SerdeError
    try:
        return store.deserialize_cdr(raw, msgtype)
    except SerdeError as exc:
        if 'size mismatch' not in str(exc):
            raise
    msgdef = store.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    msg, _ = func(memoryview(raw)[4:], 0, msgdef.cls, store)
    return msg


# --------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------

def qos_profiles(reliability: str = 'reliable', durability: str = 'volatile',
                 history: str = 'keep_last', depth: int = 10) -> list[dict[str, Any]]:
    """One offered QoS profile in rosbag2's version-9 form (a list of one dict)."""
    return [{
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': dict(_INFINITE),
        'lifespan': dict(_INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }]


def qos_yaml(reliability: str = 'reliable', durability: str = 'volatile',
             history: str = 'keep_last', depth: int = 10) -> str:
    """offered_qos_profiles YAML text as rosbag2 puts it in the MCAP channel metadata."""
    return _dump_qos(qos_profiles(reliability, durability, history, depth))


def _default_qos_yaml() -> str:
    return qos_yaml()


def _dump_qos(profiles: list[dict[str, Any]]) -> str:
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip('\n')


_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


def _parse_qos(text: str) -> list[dict[str, Any]]:
    try:
        profiles = yaml.safe_load(text) if text.strip() else []
    except yaml.YAMLError as exc:
        raise BagError(f'offered QoS profiles: not YAML: {exc}') from None
    if not isinstance(profiles, list) or not all(isinstance(p, dict) for p in profiles):
        raise BagError('offered QoS profiles: expected a YAML list of profiles')
    for prof in profiles:
        if missing := [k for k in _QOS_KEYS if k not in prof]:
            raise BagError(f'offered QoS profile lacks {missing}')
    return profiles


# --------------------------------------------------------------------------------------
# Provenance
# --------------------------------------------------------------------------------------

_PROVENANCE_PACKAGES = {
    'numpy': ('numpy',), 'scipy': ('scipy',), 'numba': ('numba',),
    'rclpy': ('ros-rclpy', 'rclpy'), 'rosbags': ('rosbags',), 'mcap': ('mcap',),
    'mcap_ros2': ('mcap-ros2-support',),
}


def provenance_info() -> dict[str, str]:
    """Where a bag came from: ftc_ros version, git commit, Python and package versions.

    Flat ``str -> str``; entries that cannot be determined are left out
    (no git checkout or no commit, a package not installed).
    """
    from ftc_ros import __version__
    info = {'ftc_ros': __version__, 'python': sys.version.split()[0]}
    root = Path(__file__).resolve().parents[1]
    if (root / '.git').exists():
        try:
            out = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=root, capture_output=True,
                                 text=True, timeout=10, check=False)
            commit = out.stdout.strip()
            if out.returncode == 0 and re.fullmatch(r'[0-9a-f]{40,64}', commit):
                info['git_commit'] = commit
                dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                                       cwd=root, capture_output=True, text=True, timeout=10,
                                       check=False)
                if dirty.returncode == 0:
                    info['git_dirty'] = 'true' if dirty.stdout.strip() else 'false'
        except (OSError, subprocess.SubprocessError):
            pass
    for key, dists in _PROVENANCE_PACKAGES.items():
        for dist in dists:
            try:
                info[key] = importlib.metadata.version(dist)
                break
            except importlib.metadata.PackageNotFoundError:
                continue
    return info


def _flat_strings(data: Mapping[str, Any]) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
            for k, v in data.items()}


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------

class _Channel:
    __slots__ = ('count', 'id', 'msgtype', 'qos', 'qos_text', 'topic', 'type_hash')

    def __init__(self, cid: int, topic: str, msgtype: str, qos_text: str, thash: str):
        self.id = cid
        self.topic = topic
        self.msgtype = msgtype
        self.qos_text = qos_text
        self.qos = _parse_qos(qos_text)
        self.type_hash = thash
        self.count = 0


class _LiteralDumper(yaml.SafeDumper):
    """YAML dumper writing multi-line strings (the scenario file) as literal blocks."""


def _str_representer(dumper: yaml.SafeDumper, value: str) -> Any:
    style = '|' if '\n' in value else None
    return dumper.represent_scalar('tag:yaml.org,2002:str', value, style=style)


_LiteralDumper.add_representer(str, _str_representer)


class BagWriter:
    """Write a rosbag2 bag directory (MCAP storage), chunk by chunk.

    ``path/`` receives ``<name>_0.mcap`` and, on :meth:`close`, ``metadata.yaml``.
    ``compression='zstd'`` compresses chunks inside the MCAP file (rosbag2's
    storage-level compression, which metadata.yaml does not mention); ``None``
    writes them plain. ``scenario_text`` and ``provenance`` (a dict) are recorded
    as MCAP metadata records (at once), as one std_msgs/String message each on
    ``/ftc/scenario`` and ``/ftc/provenance`` (JSON) at the first log time, and in
    metadata.yaml's custom_data. A context manager; it closes (writing the
    index and metadata.yaml) also when the block raises, so the bag keeps what
    was written.
    """

    def __init__(self, path: os.PathLike | str, *, chunk_size: int = 32768,
                 compression: str | None = None, scenario_text: str | None = None,
                 provenance: Mapping[str, Any] | None = None, mcap_name: str | None = None):
        """Create ``path`` (new, or an empty directory) and start the MCAP file.

        ``mcap_name``: the file's name (default ``<directory name>_0.mcap``, as rosbag2).
        """
        from mcap.data_stream import RecordBuilder
        from mcap.records import Header

        from ftc_ros import __version__

        if compression not in (None, '', 'none', 'zstd'):
            raise ValueError(f"compression: expected None or 'zstd', found {compression!r}")
        if int(chunk_size) <= 0:
            raise ValueError(f'chunk_size: expected a positive byte count, found {chunk_size!r}')
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f'{self.path} exists already and is not an empty directory; '
                           f'not overwriting')
        self._compression = 'zstd' if compression == 'zstd' else ''
        self._zstd = None
        if self._compression:
            import zstandard
            self._zstd = zstandard.ZstdCompressor()
        self.chunk_size = int(chunk_size)
        self.path.mkdir(parents=True, exist_ok=True)
        name = self.path.resolve().name or 'bag'
        self.mcap_path = self.path / (Path(mcap_name).name if mcap_name else f'{name}_0.mcap')
        self._file = open(self.mcap_path, 'xb')  # noqa: SIM115 (closed in close())
        self._pos = 0
        self._closed = False
        self._schemas: dict[str, int] = {}
        self._schema_records: list[Any] = []
        self._channels: dict[str, _Channel] = {}
        self._channel_records: list[Any] = []
        self._metadata_index: list[Any] = []
        self._chunk_index: list[Any] = []
        self.custom_data: dict[str, str] = {}
        self.message_count = 0
        self._t_min: int | None = None
        self._t_max = 0
        self._new_chunk()
        self._write(_MCAP_MAGIC)
        rb = RecordBuilder()
        Header(profile='ros2', library=f'ftc_ros {__version__} (mcap {_dist_version("mcap")} '
                                       f'records)').write(rb)
        self._write(rb.end())
        self._pending_info: list[tuple[str, str]] = []
        if scenario_text is not None:
            scenario_text = str(scenario_text)
            self.add_metadata(META_SCENARIO, {'text': scenario_text})
            self.custom_data[META_SCENARIO] = scenario_text
            self._pending_info.append((SCENARIO_TOPIC, scenario_text))
        if provenance is not None:
            prov_json = json.dumps(dict(provenance), sort_keys=True)
            self.add_metadata(META_PROVENANCE, _flat_strings(provenance))
            self.custom_data[META_PROVENANCE] = prov_json
            self._pending_info.append((PROVENANCE_TOPIC, prov_json))
        for topic, _ in self._pending_info:
            self.add_topic(topic, 'std_msgs/msg/String', qos_yaml(durability='transient_local',
                                                                  depth=1))
        self._file.flush()

    # -- records ---------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._file.write(data)
        self._pos += len(data)

    def _new_chunk(self) -> None:
        self._buf = bytearray()
        self._chunk_msgs = 0
        self._chunk_t0: int | None = None
        self._chunk_t1 = 0
        self._chunk_sorted = True
        self._idx: dict[int, tuple[list[int], list[int]]] = {}
        self._bulk_idx: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.path}: the bag writer is closed')

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP metadata record now (``mcap info`` and Foxglove show it)."""
        from mcap.data_stream import RecordBuilder
        from mcap.records import Metadata, MetadataIndex
        self._check_open()
        rb = RecordBuilder()
        Metadata(name=str(name), metadata=_flat_strings(data)).write(rb)
        rec = rb.end()
        self._metadata_index.append(MetadataIndex(offset=self._pos, length=len(rec),
                                                  name=str(name)))
        self._write(rec)
        self._file.flush()

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one metadata.yaml custom_data entry (written on close)."""
        if not isinstance(value, str):
            raise TypeError(f'custom_data values are strings, found {type(value).__name__}')
        self.custom_data[str(key)] = value

    def add_topic(self, name: str, msgtype: str, qos_yaml: str | None = None, *,
                  schema_text: str | None = None, topic_type_hash: str | None = None) -> None:
        """Add a topic (recorded fully qualified); ``msgtype`` like ``ftc_msgs/msg/PlantState``.

        ``qos_yaml``: the publisher's offered QoS profiles as rosbag2 writes them
        (see :func:`qos_yaml`); default reliable, volatile, keep-last 10. Adding
        a topic again with the same type is a no-op. ``schema_text`` and
        ``topic_type_hash`` (both or neither) record a type ftc_ros need not know
        (repair copies them from the damaged file).
        """
        from mcap.data_stream import RecordBuilder
        from mcap.records import Channel, Schema
        self._check_open()
        topic = fq(name)
        if schema_text is not None:
            msgtype = _msgtype_name(msgtype)
        else:
            msgtype = _require_type(msgtype)
        if topic in self._channels:
            if self._channels[topic].msgtype != msgtype:
                raise BagError(f'topic {topic} already recorded with type '
                               f'{self._channels[topic].msgtype}, not {msgtype}')
            return
        qos_text = qos_yaml if qos_yaml is not None else _default_qos_yaml()
        rb = RecordBuilder()
        if msgtype not in self._schemas:
            text = schema_text if schema_text is not None else msgdef_text(msgtype)
            schema = Schema(id=len(self._schemas) + 1, name=msgtype, encoding='ros2msg',
                            data=text.encode('utf-8'))
            self._schemas[msgtype] = schema.id
            self._schema_records.append(schema)
            schema.write(rb)
        thash = topic_type_hash if schema_text is not None else type_hash(msgtype)
        ch = _Channel(len(self._channels) + 1, topic, msgtype, qos_text, thash or '')
        record = Channel(id=ch.id, topic=topic, message_encoding='cdr',
                         schema_id=self._schemas[msgtype],
                         metadata={'offered_qos_profiles': ch.qos_text,
                                   'topic_type_hash': ch.type_hash})
        record.write(rb)
        self._channels[topic] = ch
        self._channel_records.append(record)
        self._write(rb.end())
        self._file.flush()

    @property
    def topics(self) -> dict[str, str]:
        """Recorded topics -> message types."""
        return {t: c.msgtype for t, c in self._channels.items()}

    @property
    def buffered_messages(self) -> int:
        """Messages in the chunk in progress (lost if the process dies now)."""
        return self._chunk_msgs

    def _channel(self, topic: str) -> _Channel:
        ch = self._channels.get(topic) or self._channels.get(fq(topic))
        if ch is None:
            raise BagError(f'topic {topic!r} was not added to the bag (add_topic first)')
        return ch

    def _emit_info(self, t_ns: int) -> None:
        pending, self._pending_info = self._pending_info, []
        for topic, text in pending:
            self.write(topic, t_ns, message('std_msgs/msg/String', data=text))

    def _note_time(self, t0: int, t1: int) -> None:
        if self._chunk_t0 is None or t0 < self._chunk_t0:
            self._chunk_t0 = t0
        self._chunk_t1 = max(self._chunk_t1, t1)
        if self._t_min is None or t0 < self._t_min:
            self._t_min = t0
        self._t_max = max(self._t_max, t1)

    def write_raw(self, topic: str, log_time_ns: int, data: bytes,
                  publish_time_ns: int | None = None) -> None:
        """Append one serialized CDR message (no decoding: the recording hot path)."""
        self._check_open()
        ch = self._channel(topic)
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f'log time must be >= 0 ns, found {log_time_ns}')
        if self._pending_info:
            self._emit_info(log_time_ns)
        pub = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        buf = self._buf
        offset = len(buf)
        buf += _MSG_HEADER.pack(_OP_MESSAGE, 22 + len(data), ch.id, 0, log_time_ns, pub)
        buf += data
        entry = self._idx.get(ch.id)
        if entry is None:
            entry = self._idx[ch.id] = ([], [])
        entry[0].append(log_time_ns)
        entry[1].append(offset)
        if log_time_ns < self._chunk_t1:
            self._chunk_sorted = False
        ch.count += 1
        self.message_count += 1
        self._chunk_msgs += 1
        self._note_time(log_time_ns, log_time_ns)
        if len(buf) >= self.chunk_size:
            self._close_chunk()

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object (see :func:`message`) and append it."""
        ch = self._channel(topic)
        have = getattr(msg, '__msgtype__', None)
        if have != ch.msgtype:
            raise BagError(f'topic {ch.topic} records {ch.msgtype}, given a {have or type(msg)}')
        self.write_raw(ch.topic, log_time_ns, bytes(typestore().serialize_cdr(msg, ch.msgtype)))

    def _write_rows(self, rows: np.ndarray, row_size: int, times: np.ndarray,
                    parts: Sequence[tuple[int, int]]) -> None:
        """Append rows of equal size, each a run of complete Message records at one log time.

        ``parts``: (channel id, offset of the record inside the row) per record.
        """
        self._check_open()
        n = len(times)
        if n == 0:
            return
        if self._pending_info:
            self._emit_info(int(times[0]))
        chans = {c.id: c for c in self._channels.values()}
        rows = memoryview(np.ascontiguousarray(rows).view(np.uint8).reshape(-1))
        i = 0
        while i < n:
            room = self.chunk_size - len(self._buf)
            m = min(n - i, max(1, -(-room // row_size)))
            base = len(self._buf)
            self._buf += rows[i * row_size:(i + m) * row_size]
            t = np.ascontiguousarray(times[i:i + m], dtype=np.uint64)
            if int(t[0]) < self._chunk_t1 or np.any(t[1:] < t[:-1]):
                self._chunk_sorted = False
            rel = np.arange(m, dtype=np.uint64) * np.uint64(row_size) + np.uint64(base)
            for cid, off in parts:
                self._bulk_idx.setdefault(cid, []).append((t, rel + np.uint64(off)))
                chans[cid].count += m
            self.message_count += m * len(parts)
            self._chunk_msgs += m * len(parts)
            self._note_time(int(t.min()), int(t.max()))
            i += m
            if len(self._buf) >= self.chunk_size:
                self._close_chunk()

    def _close_chunk(self) -> None:
        if self._chunk_msgs == 0:
            return
        data = bytes(self._buf)
        crc = zlib.crc32(data)
        payload = self._zstd.compress(data) if self._zstd is not None else data
        comp = self._compression.encode()
        # Chunk record (mcap.records.Chunk's layout, packed in one go)
        head = struct.pack('<BQQQQI', 0x06, 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(payload),
                           self._chunk_t0, self._chunk_t1, len(data), crc)
        chunk_rec = b''.join((head, struct.pack('<I', len(comp)), comp,
                              struct.pack('<Q', len(payload)), payload))
        chunk_start = self._pos
        self._write(chunk_rec)
        index_start = self._pos
        offsets: dict[int, int] = {}
        pieces = []
        pos = index_start
        for cid in sorted(set(self._idx) | set(self._bulk_idx)):
            ts = []
            os_ = []
            if cid in self._idx:
                ts.append(np.asarray(self._idx[cid][0], dtype=np.uint64))
                os_.append(np.asarray(self._idx[cid][1], dtype=np.uint64))
            for t, o in self._bulk_idx.get(cid, ()):
                ts.append(t)
                os_.append(o)
            t_all = np.concatenate(ts) if len(ts) > 1 else ts[0]
            o_all = np.concatenate(os_) if len(os_) > 1 else os_[0]
            entries = np.empty((len(t_all), 2), dtype='<u8')
            if self._chunk_sorted and len(ts) == 1:
                entries[:, 0] = t_all
                entries[:, 1] = o_all
            else:   # message index entries in log-time order (file order among equals)
                order = np.lexsort((o_all, t_all))
                entries[:, 0] = t_all[order]
                entries[:, 1] = o_all[order]
            body = entries.tobytes()
            rec = struct.pack('<BQHI', _OP_MESSAGE_INDEX, 2 + 4 + len(body), cid,
                              len(body)) + body
            offsets[cid] = pos
            pos += len(rec)
            pieces.append(rec)
        self._write(b''.join(pieces))
        # ChunkIndex record for the summary (mcap.records.ChunkIndex's layout)
        offs = b''.join(struct.pack('<HQ', c, o) for c, o in offsets.items())
        body = b''.join((
            struct.pack('<QQQQI', self._chunk_t0, self._chunk_t1, chunk_start, len(chunk_rec),
                        len(offs)), offs,
            struct.pack('<QI', self._pos - index_start, len(comp)), comp,
            struct.pack('<QQ', len(payload), len(data))))
        self._chunk_index.append(struct.pack('<BQ', 0x08, len(body)) + body)
        self._file.flush()
        self._new_chunk()

    def flush(self) -> None:
        """Close the chunk in progress (if any) and flush it to the OS."""
        self._check_open()
        self._close_chunk()
        self._file.flush()

    def _metadata_dict(self) -> dict[str, Any]:
        start = self._t_min if self._t_min is not None else 0
        duration = max(0, self._t_max - start) if self._t_min is not None else 0
        rel = self.mcap_path.name
        return {
            'version': 9,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': c.topic, 'type': c.msgtype,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': c.qos,
                                    'type_description_hash': c.type_hash},
                 'message_count': c.count}
                for c in self._channels.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [rel],
            'files': [{'path': rel, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.message_count}],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': os.environ.get('ROS_DISTRO') or ROS_DISTRO,
        }

    def close(self) -> None:
        """Write the last chunk, the summary and index, the footer, then metadata.yaml."""
        from mcap.data_stream import RecordBuilder
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset
        if self._closed:
            return
        if self._pending_info:
            self._emit_info(self._t_min if self._t_min is not None else 0)
        self._close_chunk()
        meta = self._metadata_dict()
        meta_text = yaml.dump(meta, Dumper=_LiteralDumper, sort_keys=False,
                              default_flow_style=False, allow_unicode=True, width=1 << 16)
        self.add_metadata('rosbag2', {'serialized_metadata': meta_text.rstrip('\n')})
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)
        self._write(rb.end())

        summary_start = self._pos
        sb = RecordBuilder()
        offsets = []

        def group(opcode: int, records: Iterable[Any]) -> None:
            begin = sb.count
            for rec in records:
                rec.write(sb)
            if sb.count > begin:
                offsets.append(SummaryOffset(group_opcode=opcode,
                                             group_start=summary_start + begin,
                                             group_length=sb.count - begin))

        stats = Statistics(
            message_count=self.message_count, schema_count=len(self._schema_records),
            channel_count=len(self._channel_records), attachment_count=0,
            metadata_count=len(self._metadata_index), chunk_count=len(self._chunk_index),
            message_start_time=self._t_min or 0, message_end_time=self._t_max,
            channel_message_counts={c.id: c.count for c in self._channels.values()})
        group(Opcode.SCHEMA, self._schema_records)
        group(Opcode.CHANNEL, self._channel_records)
        group(Opcode.STATISTICS, [stats])
        begin = sb.count
        sb.write(b''.join(self._chunk_index))
        if sb.count > begin:
            offsets.append(SummaryOffset(group_opcode=Opcode.CHUNK_INDEX,
                                         group_start=summary_start + begin,
                                         group_length=sb.count - begin))
        group(Opcode.METADATA_INDEX, self._metadata_index)
        summary_offset_start = summary_start + sb.count
        for off in offsets:
            off.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack('<BQQQ', Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        self._write(summary)
        fb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(fb)
        self._write(fb.end())
        self._write(_MCAP_MAGIC)
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self._closed = True
        text = yaml.dump({'rosbag2_bagfile_information': meta}, Dumper=_LiteralDumper,
                         sort_keys=False, default_flow_style=False, allow_unicode=True,
                         width=1 << 16)
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(text, encoding='utf-8')
        tmp.replace(self.path / 'metadata.yaml')

    def __enter__(self) -> Self:
        """Return the writer itself."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the bag, also when the block raised (the bag keeps what was written)."""
        self.close()

    def __del__(self) -> None:
        """Flush what is buffered when a writer is dropped without close()."""
        f = getattr(self, '_file', None)
        if f is not None and not f.closed:
            with contextlib.suppress(Exception):
                f.flush()


def _dist_version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return 'unknown'


# --------------------------------------------------------------------------------------
# Fixed CDR layouts: vectorised packing and unpacking of many messages of one shape
# --------------------------------------------------------------------------------------

_PRIM = {'bool': ('u1', 1), 'byte': ('u1', 1), 'char': ('u1', 1), 'octet': ('u1', 1),
         'int8': ('i1', 1), 'uint8': ('u1', 1), 'int16': ('<i2', 2), 'uint16': ('<u2', 2),
         'int32': ('<i4', 4), 'uint32': ('<u4', 4), 'int64': ('<i8', 8), 'uint64': ('<u8', 8),
         'float32': ('<f4', 4), 'float64': ('<f8', 8)}


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) & -size


class _Layout:
    """The CDR (little-endian) layout of one message type for fixed sequence lengths.

    Sequence lengths and all strings are fixed (given in ``values``); numeric
    fields sit at fixed offsets, so K messages form a K-row numpy structured
    array. Offsets are relative to the start of the CDR body (after the
    4-byte encapsulation header), where CDR alignment is counted from.

    ``values`` maps dotted field paths (``header.stamp.sec``, ``x``) to: a
    string or list of strings (constant), a 1-D array for a numeric sequence
    (its length fixes the layout). Numeric scalars need no entry.
    """

    def __init__(self, msgtype: str, values: Mapping[str, Any], store: Any = None):
        self.msgtype = msgtype
        self.store = store if store is not None else typestore()
        self.fields: list[tuple[str, str, int, tuple[int, ...]]] = []
        self.blobs: list[tuple[int, bytes]] = []
        self.size = self._walk(msgtype, '', 0, values)

    def _blob(self, pos: int, data: bytes) -> int:
        self.blobs.append((pos, data))
        return pos + len(data)

    def _string(self, pos: int, text: Any, path: str) -> int:
        if not isinstance(text, str):
            raise BagError(f'{self.msgtype}.{path}: expected a string, found {text!r}')
        raw = text.encode('utf-8') + b'\x00'
        pos = _align(pos, 4)
        return self._blob(pos, struct.pack('<I', len(raw)) + raw)

    def _walk(self, msgtype: str, prefix: str, pos: int, values: Mapping[str, Any]) -> int:
        from rosbags.interfaces import Nodetype
        _, fdefs = self.store.fielddefs[msgtype]
        for name, (kind, detail) in fdefs:
            path = prefix + name
            if kind == Nodetype.NAME:
                pos = self._walk(detail, path + '.', pos, values)
            elif kind == Nodetype.BASE:
                typ = detail[0]
                if typ == 'string':
                    pos = self._string(pos, values.get(path, ''), path)
                elif typ in _PRIM:
                    fmt, size = _PRIM[typ]
                    pos = _align(pos, size)
                    self.fields.append((path, fmt, pos, ()))
                    pos += size
                else:
                    raise NotImplementedError(f'{msgtype}.{name}: type {typ}')
            else:
                (sub_kind, sub_detail), bound = detail
                if sub_kind != Nodetype.BASE:
                    raise NotImplementedError(f'{msgtype}.{name}: sequence of messages')
                typ = sub_detail[0]
                if kind == Nodetype.SEQUENCE:
                    value = values.get(path, ())
                else:
                    value = values.get(path, [''] * bound if typ == 'string' else ())
                if typ == 'string':
                    items = list(value) if value is not None else []
                    if kind == Nodetype.SEQUENCE:
                        pos = self._blob(_align(pos, 4), struct.pack('<I', len(items)))
                    for j, item in enumerate(items):
                        pos = self._string(pos, item, f'{path}[{j}]')
                    continue
                if typ not in _PRIM:
                    raise NotImplementedError(f'{msgtype}.{name}: type {typ}[]')
                fmt, size = _PRIM[typ]
                n = int(np.shape(value)[-1]) if np.ndim(value) else 0
                if kind == Nodetype.ARRAY:
                    n = bound
                else:
                    pos = self._blob(_align(pos, 4), struct.pack('<I', n))
                if n:
                    pos = _align(pos, size)
                    self.fields.append((path, fmt, pos, (n,)))
                    pos += n * size
        return pos

    def dtype_items(self, prefix: str, base: int) -> list[tuple[str, Any, int]]:
        """(name, format, offset) of every field and constant blob, shifted by ``base``."""
        items = [(prefix + path, fmt if not shape else (fmt, shape), base + off)
                 for path, fmt, off, shape in self.fields]
        items += [(f'{prefix}#blob{j}', ('u1', (len(data),)), base + off)
                  for j, (off, data) in enumerate(self.blobs)]
        return items


def _structured(items: list[tuple[str, Any, int]], itemsize: int) -> np.dtype:
    return np.dtype({'names': [i[0] for i in items], 'formats': [i[1] for i in items],
                     'offsets': [i[2] for i in items], 'itemsize': itemsize})


class _RowPacker:
    """Pack rows of several MCAP Message records (fixed layouts) with numpy."""

    def __init__(self, records: Sequence[tuple[int, _Layout]]):
        items = []
        self.parts = []
        self.layouts = []
        base = 0
        for i, (cid, layout) in enumerate(records):
            p = f'{i}/'
            items += [(p + '#op', 'u1', base), (p + '#len', '<u8', base + 1),
                      (p + '#cid', '<u2', base + 9), (p + '#seq', '<u4', base + 11),
                      (p + '#log', '<u8', base + 15), (p + '#pub', '<u8', base + 23),
                      (p + '#enc', ('u1', (4,)), base + 31)]
            items += layout.dtype_items(p, base + _MSG_HEADER_SIZE + 4)
            self.parts.append((cid, base))
            self.layouts.append(layout)
            base += _MSG_HEADER_SIZE + 4 + layout.size
        self.row_size = base
        self.dtype = _structured(items, base)

    def pack(self, times_ns: np.ndarray, columns: Sequence[Mapping[str, Any]]) -> np.ndarray:
        """Rows for log times ``times_ns``; ``columns[i]``: field path -> per-row values."""
        m = len(times_ns)
        arr = np.zeros(m, dtype=self.dtype)
        enc = np.frombuffer(_CDR_LE, dtype=np.uint8)
        for i, layout in enumerate(self.layouts):
            p = f'{i}/'
            arr[p + '#op'] = _OP_MESSAGE
            arr[p + '#len'] = 22 + 4 + layout.size
            arr[p + '#cid'] = self.parts[i][0]
            arr[p + '#log'] = times_ns
            arr[p + '#pub'] = times_ns
            arr[p + '#enc'] = enc
            for j, (_, data) in enumerate(layout.blobs):
                arr[f'{p}#blob{j}'] = np.frombuffer(data, dtype=np.uint8)
            cols = columns[i]
            for path, _, _, _ in layout.fields:
                if path in cols:
                    arr[p + path] = cols[path]
        return arr


def _flatten(msg: Any, msgtype: str, store: Any, prefix: str = '',
             out: dict[str, Any] | None = None) -> dict[str, Any]:
    """Field path -> value of a decoded message (the inverse of :class:`_Layout` input)."""
    from rosbags.interfaces import Nodetype
    out = {} if out is None else out
    for name, (kind, detail) in store.fielddefs[msgtype][1]:
        value = getattr(msg, name)
        if kind == Nodetype.NAME:
            _flatten(value, detail, store, prefix + name + '.', out)
        else:
            out[prefix + name] = value
    return out


class _RawMessages:
    """Serialized messages of one topic: bytes objects, or (buffer, offset, length) triples."""

    def __init__(self, items: Sequence[bytes] | None = None, *,
                 spaces: Sequence[np.ndarray] = (), space: np.ndarray | None = None,
                 offsets: np.ndarray | None = None, lengths: np.ndarray | None = None):
        self.items = list(items) if items is not None else None
        self.spaces = list(spaces)
        self.space = space
        self.offsets = offsets
        if self.items is not None:
            self.lengths = np.fromiter((len(x) for x in self.items), dtype=np.int64,
                                       count=len(self.items))
        else:
            self.lengths = np.asarray(lengths, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.lengths)

    def get(self, i: int) -> bytes:
        """Return message i as bytes."""
        if self.items is not None:
            return bytes(self.items[i])
        buf = self.spaces[int(self.space[i])]
        off = int(self.offsets[i])
        return buf[off:off + int(self.lengths[i])].tobytes()

    def rows(self, size: int) -> np.ndarray:
        """Return all messages (each ``size`` bytes long) as one buffer of n * size bytes."""
        if self.items is not None:
            return np.frombuffer(b''.join(self.items), dtype=np.uint8)
        out = np.empty((len(self), size), dtype=np.uint8)
        cols = np.arange(size, dtype=np.int64)
        for s, buf in enumerate(self.spaces):
            sel = np.nonzero(self.space == s)[0]
            if len(sel):
                out[sel] = buf[self.offsets[sel][:, None] + cols]
        return out.reshape(-1)


def _decode_columns(msgtype: str, raws: _RawMessages, store: Any
                    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Decode many messages of one type into per-field columns.

    Fast path: all messages have one size and the fixed layout of the first one
    (same sequence lengths, same strings: checked on every row). Otherwise each
    message is deserialised. Returns (numeric columns, strings and string lists of
    the first message).
    """
    n = len(raws)
    first = _flatten(deserialize(store, raws.get(0), msgtype), msgtype, store)
    consts = {k: v for k, v in first.items() if isinstance(v, (str, list))}
    try:
        layout = _Layout(msgtype, first, store)
    except NotImplementedError:   # e.g. a sequence of messages: no fixed layout
        layout = None
    size = int(raws.lengths[0])
    if layout is not None and bool(np.all(raws.lengths == size)) and size >= 4 + layout.size:
        items = [*layout.dtype_items('', 4), ('#enc', ('u1', (2,)), 0)]
        arr = raws.rows(size).view(_structured(items, size))
        ok = bool(np.all(arr['#enc'] == np.frombuffer(_CDR_LE[:2], np.uint8)))
        for j, (_, data) in enumerate(layout.blobs):
            ok = ok and bool(np.all(arr[f'#blob{j}'] == np.frombuffer(data, np.uint8)))
        if ok:
            cols = {path: np.array(arr[path]) for path, _, _, _ in layout.fields}
            for path, value in first.items():   # empty sequences: no field in the layout
                if isinstance(value, np.ndarray) and path not in cols:
                    cols[path] = np.zeros((n, 0), dtype=value.dtype)
            return cols, consts
    rows = [_flatten(deserialize(store, raws.get(i), msgtype), msgtype, store)
            for i in range(n)]
    cols = {}
    for path, value in first.items():
        if isinstance(value, (str, list)):
            continue
        try:
            cols[path] = np.array([row[path] for row in rows])
        except ValueError:
            raise BagError(f'{msgtype}.{path}: array lengths vary between messages') from None
    return cols, consts


class _Scan:
    """What a linear scan of MCAP files found: channels and, per channel, message locations."""

    def __init__(self) -> None:
        self.channels: dict[int, tuple[str, str, dict[str, str]]] = {}
        self.spaces: list[np.ndarray] = []
        #: channel id -> (spaces, offsets, lengths, log times, file-order sequence numbers)
        self.msgs: dict[int, tuple[list[int], list[int], list[int], list[int], list[int]]] = {}
        #: schema id -> (name, encoding, data); channel id -> (schema id, message encoding)
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channel_info: dict[int, tuple[int, str]] = {}
        #: Metadata records outside chunks, in file order: (name, dict)
        self.metadata: list[tuple[str, dict[str, str]]] = []
        #: per file: bytes up to the end of the last complete top-level record, total bytes
        self.valid_bytes: list[int] = []
        self.file_bytes: list[int] = []
        self.compressions: set[str] = set()
        self.complete = True
        self.joined = -1

    def topic(self, topic: str) -> tuple[str, dict[str, str], _RawMessages, np.ndarray] | None:
        """Return (msgtype, channel metadata, messages in log-time order, log times)."""
        cids = [c for c, (t, _, _) in self.channels.items() if fq(t) == fq(topic)]
        cids = [c for c in cids if c in self.msgs]
        if not cids:
            return None
        space, off, ln, tm = ([], [], [], [])
        for c in cids:
            a, b, d, e, _ = self.msgs[c]
            space += a
            off += b
            ln += d
            tm += e
        times = np.asarray(tm, dtype=np.uint64)
        order = np.argsort(times, kind='stable')
        space = np.asarray(space, dtype=np.int64)
        space[space == -1] = self.joined
        raws = _RawMessages(spaces=self.spaces, space=space[order],
                            offsets=np.asarray(off, dtype=np.int64)[order],
                            lengths=np.asarray(ln, dtype=np.int64)[order])
        _, msgtype, meta = self.channels[cids[0]]
        return msgtype, meta, raws, times[order]

    def in_file_order(self) -> tuple[np.ndarray, np.ndarray, _RawMessages]:
        """Every kept message in file order: (channel ids, log times, messages)."""
        cid, space, off, ln, tm, seq = [], [], [], [], [], []
        for c, (a, b, d, e, q) in self.msgs.items():
            cid += [c] * len(a)
            space += a
            off += b
            ln += d
            tm += e
            seq += q
        order = np.argsort(np.asarray(seq, dtype=np.int64), kind='stable')
        space_a = np.asarray(space, dtype=np.int64)
        space_a[space_a == -1] = self.joined
        raws = _RawMessages(spaces=self.spaces, space=space_a[order],
                            offsets=np.asarray(off, dtype=np.int64)[order],
                            lengths=np.asarray(ln, dtype=np.int64)[order])
        return (np.asarray(cid, dtype=np.int64)[order], np.asarray(tm, dtype=np.uint64)[order],
                raws)

    def publish_time(self, raws: _RawMessages, i: int) -> int:
        """Publish time of message i of ``raws`` (read from its Message record)."""
        buf = self.spaces[int(raws.space[i])]
        off = int(raws.offsets[i])
        return int(buf[off - 8:off].view('<u8')[0])


_REC = struct.Struct('<BQ')
_MSG_FIELDS = struct.Struct('<HIQQ')


def _read_str(buf: bytes, pos: int) -> tuple[str, int]:
    n, = struct.unpack_from('<I', buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _decompress(comp: str, payload: bytes, size: int) -> bytes:
    if comp == 'zstd':
        import zstandard
        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if comp == 'lz4':
        import lz4.frame
        return lz4.frame.decompress(payload)
    raise BagError(f'unknown chunk compression {comp!r}')


class _Walker:
    """Walk the records of MCAP files, noting where each wanted message lies."""

    def __init__(self, scan: _Scan, want: set[str] | None, tolerant: bool):
        self.scan = scan
        self.want = want
        self.tolerant = tolerant
        self.keep: dict[int, bool] = {}
        self.schemas: dict[int, str] = {}
        self.payloads: list[bytes] = []      # decompressed chunks, joined at the end
        self.payload_base = 0
        self.seq = 0
        self.good_end = 0                    # end of the last complete top-level record

    def records(self, buf: bytes, start: int, end: int, space: int, base: int,
                in_chunk: bool, name: Path) -> bool:
        """Walk buf[start:end]; False at a truncated record or a missing DataEnd.

        Messages are noted as (space, base + offset): ``space`` -1 stands for the
        joined decompressed chunks.
        """
        pos = start
        unpack_rec = _REC.unpack_from
        unpack_msg = _MSG_FIELDS.unpack_from
        msgs = self.scan.msgs
        keep = self.keep
        while pos < end:
            if pos + 9 > end:
                return False
            op, length = unpack_rec(buf, pos)
            body = pos + 9
            if body + length > end:
                return False
            if op == _OP_MESSAGE:
                cid, _, log_time, _ = unpack_msg(buf, body)
                wanted = keep.get(cid)
                if wanted is None:
                    raise BagError(f'{name}: a message on channel {cid} before its Channel')
                if wanted:
                    entry = msgs[cid]
                    entry[0].append(space)
                    entry[1].append(base + body + 22)
                    entry[2].append(length - 22)
                    entry[3].append(log_time)
                    entry[4].append(self.seq)
                self.seq += 1
            elif op == 0x03:    # Schema
                sid, = struct.unpack_from('<H', buf, body)
                self.schemas[sid], p2 = _read_str(buf, body + 2)
                enc, p2 = _read_str(buf, p2)
                dlen, = struct.unpack_from('<I', buf, p2)
                self.scan.schemas.setdefault(sid, (self.schemas[sid], enc,
                                                   bytes(buf[p2 + 4:p2 + 4 + dlen])))
            elif op == 0x04:    # Channel
                self._channel(buf, body)
            elif op == 0x06 and not in_chunk and not self._chunk(buf, body, pos, name):
                return False
            elif op == 0x0C and not in_chunk:     # Metadata
                self._metadata(buf, body)
            elif op == 0x0F:    # DataEnd: the summary section follows
                self.good_end = body + length
                return True
            pos = body + length
            if not in_chunk:
                self.good_end = pos
        return in_chunk   # a chunk's records end with it; a file's end with DataEnd

    def _metadata(self, buf: bytes, body: int) -> None:
        rec_name, p2 = _read_str(buf, body)
        mlen, = struct.unpack_from('<I', buf, p2)
        p2 += 4
        stop = p2 + mlen
        data: dict[str, str] = {}
        while p2 < stop:
            key, p2 = _read_str(buf, p2)
            data[key], p2 = _read_str(buf, p2)
        self.scan.metadata.append((rec_name, data))

    def _channel(self, buf: bytes, body: int) -> None:
        cid, sid = struct.unpack_from('<HH', buf, body)
        topic, p2 = _read_str(buf, body + 4)
        encoding, p2 = _read_str(buf, p2)
        mlen, = struct.unpack_from('<I', buf, p2)
        p2 += 4
        meta: dict[str, str] = {}
        stop = p2 + mlen
        while p2 < stop:
            key, p2 = _read_str(buf, p2)
            meta[key], p2 = _read_str(buf, p2)
        if cid not in self.scan.channels:
            self.scan.channels[cid] = (topic, self.schemas.get(sid, ''), meta)
            self.scan.channel_info[cid] = (sid, encoding)
            self.keep[cid] = self.want is None or fq(topic) in self.want
            if self.keep[cid]:
                self.scan.msgs[cid] = ([], [], [], [], [])

    def _chunk(self, buf: bytes, body: int, pos: int, name: Path) -> bool:
        usize, = struct.unpack_from('<Q', buf, body + 16)
        comp, p2 = _read_str(buf, body + 28)
        rlen, = struct.unpack_from('<Q', buf, p2)
        start = p2 + 8
        self.scan.compressions.add(comp)
        if not comp:    # uncompressed: the messages stay where they are in the file
            return self.records(buf, start, start + rlen, len(self.scan.spaces) - 1, 0, True,
                                name) or self._bad(name, pos, 'truncated chunk')
        try:
            payload = _decompress(comp, bytes(buf[start:start + rlen]), usize)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 (any decompressor failure -> BagError)
            return self._bad(name, pos, str(exc))
        if len(payload) != usize or not self.records(payload, 0, len(payload), -1,
                                                     self.payload_base, True, name):
            return self._bad(name, pos, 'bad chunk content')
        self.payloads.append(payload)
        self.payload_base += len(payload)
        return True

    def _bad(self, name: Path, pos: int, why: str) -> bool:
        if self.tolerant:
            return False
        raise BagError(f'{name}: corrupt chunk at byte {pos}: {why}')


def _scan_mcap(files: Sequence[Path], topics: Iterable[str] | None = None, *,
               tolerant: bool = False) -> _Scan:
    """Scan MCAP files record by record (no index needed); keep messages of ``topics``.

    Much faster than iterating through rosbags (about 1-2 us per message instead
    of 30). ``tolerant``: stop quietly at a truncated or corrupt record (what a
    killed writer leaves) instead of raising :class:`BagError`;
    ``_Scan.complete`` then tells whether every file reached its DataEnd record.
    """
    scan = _Scan()
    walker = _Walker(scan, None if topics is None else {fq(t) for t in topics}, tolerant)
    for f in files:
        data = f.read_bytes()
        if data[:8] != _MCAP_MAGIC:
            raise BagError(f'{f}: not an MCAP file (no MCAP magic at the start)')
        scan.spaces.append(np.frombuffer(data, dtype=np.uint8))
        walker.good_end = 8
        try:
            ok = walker.records(data, 8, len(data), len(scan.spaces) - 1, 0, False, f)
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            if not tolerant:
                raise BagError(f'{f}: corrupt MCAP file: {exc}') from None
            ok = False
        scan.valid_bytes.append(walker.good_end)
        scan.file_bytes.append(len(data))
        if not ok:
            scan.complete = False
            if not tolerant:
                raise BagError(f'{f}: truncated or corrupt MCAP file (no DataEnd record)')
    scan.joined = len(scan.spaces)
    scan.spaces.append(np.frombuffer(b''.join(walker.payloads), dtype=np.uint8))
    walker.payloads.clear()
    used = {s for entry in scan.msgs.values() for s in set(entry[0])}
    for i in range(scan.joined):
        if i not in used:   # a file whose messages all sit in compressed chunks
            scan.spaces[i] = np.zeros(0, dtype=np.uint8)
    return scan


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------

def _check_mcap_file(path: Path) -> None:
    try:
        size = path.stat().st_size
        with open(path, 'rb') as f:
            head = f.read(8)
            if size >= 16:
                f.seek(size - 8)
            tail = f.read(8)
    except OSError as exc:
        raise BagError(f'{path}: cannot read: {exc}') from None
    if head != _MCAP_MAGIC:
        raise BagError(f'{path}: not an MCAP file (no MCAP magic at the start)')
    if size < 16 or tail != _MCAP_MAGIC:
        raise BagError(f'{path}: truncated or unfinished MCAP file (no footer magic at the '
                       f'end): the writer was killed or the file was cut short; the chunks '
                       f'written before the cut may be recoverable with `ftc-ros bag repair`')


def _bag_path(path: os.PathLike | str) -> Path:
    """Validate a bag directory or .mcap file before rosbags opens it."""
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag (neither a directory nor a file)')
    if p.is_dir():
        meta = p / 'metadata.yaml'
        if not meta.is_file():
            mcaps = sorted(x.name for x in p.glob('*.mcap'))
            hint = (f'; it holds {", ".join(mcaps)}: a writer killed before closing? '
                    f'Read the .mcap file itself or run `ftc-ros bag repair`') if mcaps else ''
            raise BagError(f'{p} is not a rosbag2 bag directory: no metadata.yaml{hint}')
        try:
            info = yaml.safe_load(meta.read_text(encoding='utf-8'))
            info = info['rosbag2_bagfile_information']
            files = [p / Path(x).name for x in info['relative_file_paths']]
        except (yaml.YAMLError, KeyError, TypeError, OSError) as exc:
            raise BagError(f'{meta}: not a rosbag2 metadata file ({exc})') from None
        if missing := [str(f) for f in files if not f.exists()]:
            raise BagError(f'{p}: files named in metadata.yaml are missing: {missing}')
        for f in files:
            if f.suffix == '.mcap':
                _check_mcap_file(f)
        return p
    if p.suffix != '.mcap':
        with open(p, 'rb') as f:
            head = f.read(8)
        what = 'an MCAP file without the .mcap suffix' if head == _MCAP_MAGIC else 'an MCAP file'
        raise BagError(f'{p}: not a bag: expected a rosbag2 directory or {what}')
    _check_mcap_file(p)
    return p


def _open_reader(p: Path) -> Any:
    from rosbags.highlevel import AnyReader
    reader = AnyReader([p], default_typestore=typestore())
    reader.open()
    try:
        have = reader.typestore.fielddefs
        missing: dict[str, Any] = {}
        todo = [c.msgtype for c in reader.connections]
        while todo:   # the types the bag lacks (and their dependencies) that ftc_ros knows
            name = todo.pop()
            if name in have or name in missing or name not in typestore().fielddefs:
                continue
            missing[name] = typestore().fielddefs[name]
            todo += _field_types(name)
        if missing:
            reader.typestore.register(missing)
        for conn in reader.connections:
            if conn.msgtype not in reader.typestore.fielddefs:
                raise BagError(f'{p}: unknown message type {conn.msgtype!r} on topic '
                               f'{conn.topic}: the bag has no definition for it and ftc_ros '
                               f'does not know it')
    except BaseException:
        reader.close()
        raise
    return reader


def _field_types(msgtype: str) -> list[str]:
    """Message types used by the fields of msgtype (in ftc_ros's store)."""
    from rosbags.interfaces import Nodetype
    out = []
    for _, (kind, detail) in typestore().fielddefs[msgtype][1]:
        if kind == Nodetype.NAME:
            out.append(detail)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) and detail[0][0] == Nodetype.NAME:
            out.append(detail[0][1])
    return out


def _wrap_errors(p: Path, exc: Exception) -> BagError:
    if isinstance(exc, BagError):
        return exc
    return BagError(f'{p}: cannot read the bag: {type(exc).__name__}: {exc}')


def _iter_raw(path: os.PathLike | str, topics: Iterable[str] | None
              ) -> Iterator[tuple[Any, int, bytes, Any]]:
    p = _bag_path(path)
    want = None if topics is None else {fq(t) for t in topics}
    try:
        reader = _open_reader(p)
    except Exception as exc:  # noqa: BLE001 (any reader failure -> BagError)
        raise _wrap_errors(p, exc) from None
    try:
        conns = [c for c in reader.connections if want is None or fq(c.topic) in want]
        if conns:
            for conn, t, raw in reader.messages(connections=conns):
                yield conn, t, raw, reader
    except Exception as exc:  # noqa: BLE001 (any reader failure -> BagError)
        raise _wrap_errors(p, exc) from None
    finally:
        reader.close()


def read_messages(path: os.PathLike | str, topics: Iterable[str] | None = None,
                  raw: bool = False) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, msg)`` in log-time order from a bag directory or .mcap file.

    ``topics``: names to keep (``plant/state`` or ``/plant/state``); None = all.
    ``raw=True`` yields the serialized CDR bytes instead of decoded messages.
    Raises :class:`BagError` for a path that is not a bag, a truncated or
    corrupt MCAP file, or a message type neither the bag nor ftc_ros defines.
    """
    p = Path(path)
    for conn, t, data, reader in _iter_raw(path, topics):
        if raw:
            yield conn.topic, t, bytes(data)
            continue
        try:
            msg = deserialize(reader.typestore, data, conn.msgtype)
        except Exception as exc:  # noqa: BLE001 (any reader failure -> BagError)
            raise BagError(f'{p}: cannot decode a {conn.msgtype} message on {conn.topic} '
                           f'at {t} ns: {exc}') from None
        yield conn.topic, t, msg


def read_info(path: os.PathLike | str) -> dict[str, Any]:
    """Summarise a bag: topics, counts, times, custom data, MCAP metadata records.

    Keys: ``topics`` (topic -> (type, count)), ``message_count``, ``start_ns``
    and ``end_ns`` (first and last log time), ``duration_ns``, ``custom_data``
    (metadata.yaml's), ``metadata`` (MCAP metadata records, name -> dict, e.g.
    ``ftc_ros.scenario``).
    """
    p = _bag_path(path)
    try:
        reader = _open_reader(p)
    except Exception as exc:  # noqa: BLE001 (any reader failure -> BagError)
        raise _wrap_errors(p, exc) from None
    try:
        topics = {}
        for conn in reader.connections:
            old = topics.get(conn.topic, (conn.msgtype, 0))
            topics[conn.topic] = (conn.msgtype, old[1] + conn.msgcount)
        count = reader.message_count
        start = reader.start_time if count else 0
        end = reader.end_time - 1 if count else 0     # rosbags' end_time is last + 1
        info = {'topics': topics, 'message_count': count, 'start_ns': start, 'end_ns': end,
                'duration_ns': end - start}
    finally:
        reader.close()
    info['metadata'] = _mcap_metadata(p)
    custom = None
    if p.is_dir():
        custom = yaml.safe_load((p / 'metadata.yaml').read_text(encoding='utf-8'))[
            'rosbag2_bagfile_information'].get('custom_data')
    elif 'rosbag2' in info['metadata']:
        try:
            custom = yaml.safe_load(info['metadata']['rosbag2'].get('serialized_metadata', ''))
            custom = custom.get('custom_data') if isinstance(custom, dict) else None
        except yaml.YAMLError:
            custom = None
    info['custom_data'] = {str(k): str(v) for k, v in (custom or {}).items()}
    return info


def _mcap_metadata(p: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader
    files = [f for f in _bag_files(p) if f.suffix == '.mcap']
    out: dict[str, dict[str, str]] = {}
    for f in files:
        try:
            with open(f, 'rb') as stream:
                for rec in make_reader(stream).iter_metadata():
                    out[rec.name] = dict(rec.metadata)
        except Exception as exc:  # noqa: BLE001 (any reader failure -> BagError)
            raise BagError(f'{f}: cannot read MCAP metadata: {exc}') from None
    return out


# --------------------------------------------------------------------------------------
# RunResult <-> bag
# --------------------------------------------------------------------------------------

_BLOCK_STEPS = 16384


def _series_shape(a: np.ndarray, k: int, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a.reshape(-1, 1) if k else a.reshape(0, -1)
    if a.ndim != 2 or a.shape[0] != k:
        raise ValueError(f'RunResult.{what}: expected {k} rows, found shape {a.shape}')
    return np.ascontiguousarray(a)


def _mode_code(mode: str) -> int:
    key = _MODE_ALIASES.get(str(mode).lower(), str(mode).lower())
    if key not in FAILURE_MODES:
        raise ValueError(f'failure mode {mode!r}: expected one of {sorted(FAILURE_MODES)}')
    return FAILURE_MODES[key]


def _source_code(source: str) -> int:
    key = str(source).lower()
    if key not in FAILURE_SOURCES:
        raise ValueError(f'failure source {source!r}: expected one of {sorted(FAILURE_SOURCES)}')
    return FAILURE_SOURCES[key]


def _failure_message(f: Any, event_id: int, t_ns: int) -> Any:
    """FailureEvent of a FailureRecord (header.stamp = the step's time)."""
    return message(
        'ftc_msgs/msg/FailureEvent', header={'stamp': stamp(t_ns)}, event_id=event_id,
        actuator=str(f.actuator), index=int(f.index), mode=_mode_code(f.mode),
        value=float(f.value), applied_value=float(f.applied_value), start_time=float(f.t),
        duration=float(getattr(f, 'duration', 0.0)), source=_source_code(f.source),
        message=f'{f.actuator}: {f.mode} (value {float(f.value):g}) from {f.source}')


def write_result(result: Any, path: os.PathLike | str, scenario_text: str | None = None,
                 provenance: Mapping[str, Any] | None = None, *, chunk_size: int = 32768,
                 compression: str | None = None) -> Path:
    """Write a :class:`ftc_ros.core.result.RunResult` as a bag with the contract topics.

    Per step k (header.stamp = log time = k * dt_ns, dt_ns = round(dt * 1e9)):
    PlantState (x, y, y_dot from ``extra['y_dot']`` if present; status RUNNING,
    the last one FINISHED, DIVERGED or ERROR after ``result.status``), ReferenceState (r, y_m, and
    ``extra['y_m_dot']`` / ``extra['y_m_ddot']`` if present), ActuatorCommand on
    actuators/command (v) and actuators/applied (u), ControllerStatus (e,
    e_norm, estimate norms); each failure as a FailureEvent at its step. Names,
    shapes and run information go to the ``ftc_ros.series`` record (JSON) that
    :func:`read_result` reads back. ``provenance`` defaults to
    :func:`provenance_info`. Other ``extra`` series and ``timing`` are not
    stored. Messages are packed with numpy (fixed layouts), not one by one.
    """
    k_steps = int(np.asarray(result.t).shape[0])
    dt = float(result.dt)
    dt_ns = round(dt * 1e9)
    if dt_ns <= 0:
        raise ValueError(f'RunResult.dt: expected a positive period, found {result.dt!r}')
    x = _series_shape(result.x, k_steps, 'x')
    y = _series_shape(result.y, k_steps, 'y')
    r = _series_shape(result.r, k_steps, 'r')
    y_m = _series_shape(result.y_m, k_steps, 'y_m')
    e = _series_shape(result.e, k_steps, 'e')
    v = _series_shape(result.v, k_steps, 'v')
    u = _series_shape(result.u, k_steps, 'u')
    est = _series_shape(result.estimate_norms, k_steps, 'estimate_norms')
    extra = dict(getattr(result, 'extra', None) or {})
    opt = {}
    for key in ('y_dot', 'y_m_dot', 'y_m_ddot'):
        if key in extra:
            opt[key] = _series_shape(extra[key], k_steps, f"extra['{key}']")
    names = [str(n) for n in result.actuator_names]
    est_names = [str(n) for n in result.estimate_names]
    if len(names) != v.shape[1] or len(names) != u.shape[1]:
        raise ValueError(f'RunResult: {len(names)} actuator names for v {v.shape}, u {u.shape}')
    if len(est_names) != est.shape[1]:
        raise ValueError(f'RunResult: {len(est_names)} estimate names for estimate_norms '
                         f'{est.shape}')
    series = {
        'scenario': result.scenario, 'system': result.system, 'controller': result.controller,
        'dt': dt, 'dt_ns': dt_ns, 'steps': k_steps, 'status': result.status,
        'message': result.message, 'mode': result.mode,
        'state_names': list(map(str, result.state_names)),
        'output_names': list(map(str, result.output_names)),
        'estimate_names': est_names, 'actuator_names': names,
        'shapes': {'x': x.shape[1], 'y': y.shape[1], 'r': r.shape[1], 'y_m': y_m.shape[1],
                   'e': e.shape[1], 'v': v.shape[1], 'u': u.shape[1],
                   'estimate_norms': est.shape[1]},
        'extra': sorted(opt),
    }
    if provenance is None:
        provenance = provenance_info()
    topics = {k: fq(k) for k in CONTRACT_TOPICS}
    adapting = str(result.controller).startswith('adaptive')
    codes = {name: value for name, _, value in
             typestore().fielddefs['ftc_msgs/msg/PlantState'][0]}
    last_status = {'ok': codes.get('STATUS_FINISHED', 2), 'diverged': codes.get(
        'STATUS_DIVERGED', 1), 'error': codes.get('STATUS_ERROR', 0)}.get(str(result.status), 0)
    empty = np.zeros(0)

    def lay(msgtype: str, vals: dict[str, Any]) -> _Layout:
        return _Layout(msgtype, {'header.frame_id': '', **vals})

    with BagWriter(path, chunk_size=chunk_size, compression=compression,
                   scenario_text=scenario_text, provenance=provenance) as writer:
        series_json = json.dumps(series, sort_keys=True)
        writer.add_metadata(META_SERIES, {'json': series_json})
        writer.set_custom_data(META_SERIES, series_json)
        for rel, full in topics.items():
            writer.add_topic(full, CONTRACT_TOPICS[rel])
        cid = {rel: writer._channels[full].id for rel, full in topics.items()}
        packer = _RowPacker([
            (cid['plant/state'], lay('ftc_msgs/msg/PlantState', {
                'x': x[0] if k_steps else empty, 'y': y[0] if k_steps else empty,
                'y_dot': opt['y_dot'][0] if 'y_dot' in opt and k_steps else empty})),
            (cid['reference/state'], lay('ftc_msgs/msg/ReferenceState', {
                'r': r[0] if k_steps else empty, 'y_m': y_m[0] if k_steps else empty,
                'y_m_dot': opt['y_m_dot'][0] if 'y_m_dot' in opt and k_steps else empty,
                'y_m_ddot': opt['y_m_ddot'][0] if 'y_m_ddot' in opt and k_steps else empty})),
            (cid['actuators/command'], lay('ftc_msgs/msg/ActuatorCommand', {
                'names': names, 'effort': v[0] if k_steps else empty})),
            (cid['actuators/applied'], lay('ftc_msgs/msg/ActuatorCommand', {
                'names': names, 'effort': u[0] if k_steps else empty})),
            (cid['controller/status'], lay('ftc_msgs/msg/ControllerStatus', {
                'controller': str(result.controller), 'e': e[0] if k_steps else empty,
                'estimate_names': est_names,
                'estimate_norms': est[0] if k_steps else empty})),
        ])
        e_norm = np.linalg.norm(e, axis=1) if e.shape[1] else np.zeros(k_steps)
        failures = sorted(getattr(result, 'failures', None) or [], key=lambda f: int(f.step))
        events = [(int(f.step), i, f) for i, f in enumerate(failures)]
        fail_cuts = sorted({s for s, _, _ in events if 0 <= s < k_steps})
        bounds = sorted({0, k_steps, *[s + 1 for s in fail_cuts]})
        ev_pos = 0
        if k_steps == 0 and writer._pending_info:
            writer._emit_info(0)
        for a, b in itertools.pairwise(bounds):
            for lo in range(a, b, _BLOCK_STEPS):
                hi = min(b, lo + _BLOCK_STEPS)
                ks = np.arange(lo, hi, dtype=np.int64)
                t_ns = ks * np.int64(dt_ns)
                sec, nsec = np.divmod(t_ns, np.int64(1_000_000_000))
                head = {'header.stamp.sec': sec, 'header.stamp.nanosec': nsec, 'step': ks}
                status = np.zeros(hi - lo, dtype=np.uint8)
                if hi == k_steps:
                    status[-1] = last_status
                plant = {**head, 'x': x[lo:hi], 'y': y[lo:hi], 'status': status}
                if 'y_dot' in opt:
                    plant['y_dot'] = opt['y_dot'][lo:hi]
                ref = {**head, 'r': r[lo:hi], 'y_m': y_m[lo:hi]}
                for key in ('y_m_dot', 'y_m_ddot'):
                    if key in opt:
                        ref[key] = opt[key][lo:hi]
                rows = packer.pack(t_ns, [
                    plant, ref, {**head, 'effort': v[lo:hi]}, {**head, 'effort': u[lo:hi]},
                    {**head, 'e': e[lo:hi], 'e_norm': e_norm[lo:hi],
                     'estimate_norms': est[lo:hi], 'adapting': adapting},
                ])
                writer._write_rows(rows.view(np.uint8), packer.row_size, t_ns,
                                packer.parts)
            while ev_pos < len(events) and events[ev_pos][0] < b:
                step, i, f = events[ev_pos]
                ev_pos += 1
                t_ev = max(0, step) * dt_ns
                writer.write(topics['failures/events'], t_ev, _failure_message(f, i + 1, t_ev))
        for step, i, f in events[ev_pos:]:   # failures at or after the last step
            t_ev = max(0, step) * dt_ns
            writer.write(topics['failures/events'], t_ev, _failure_message(f, i + 1, t_ev))
    return Path(path)


def _stamp_ns(cols: Mapping[str, np.ndarray]) -> np.ndarray:
    return (cols['header.stamp.sec'].astype(np.int64) * 1_000_000_000
            + cols['header.stamp.nanosec'].astype(np.int64))


def _bag_files(p: Path) -> list[Path]:
    if p.is_file():
        return [p]
    info = yaml.safe_load((p / 'metadata.yaml').read_text(encoding='utf-8'))
    return [p / Path(x).name for x in info['rosbag2_bagfile_information']['relative_file_paths']]


def _contract_columns(p: Path) -> dict[str, tuple[dict[str, np.ndarray], dict[str, Any], list]]:
    """Decode the contract topics of a bag: topic -> (columns, constants, messages).

    ``messages`` (decoded one by one) only for failures/events. MCAP bags whose
    types match ftc_ros's are scanned directly; anything else goes through rosbags.
    """
    files = _bag_files(p)
    store = typestore()
    out: dict[str, tuple[dict[str, np.ndarray], dict[str, Any], list]] = {}
    if all(f.suffix == '.mcap' for f in files):
        scan = _scan_mcap(files, list(CONTRACT_TOPICS))
        found = {rel: scan.topic(rel) for rel in CONTRACT_TOPICS}
        found = {rel: v for rel, v in found.items() if v is not None}
        fast = all(_known(mt) and meta.get('topic_type_hash', type_hash(mt)) == type_hash(mt)
                   for mt, meta, _, _ in found.values())
        if fast:
            for rel, (name, _, raws, _) in found.items():
                mt = _msgtype_name(name)
                if rel == 'failures/events':
                    out[rel] = ({}, {}, [deserialize(store, raws.get(i), mt)
                                         for i in range(len(raws))])
                else:
                    out[rel] = (*_decode_columns(mt, raws, store), [])
            return out
    items: dict[str, tuple[str, list[bytes]]] = {}
    for conn, _, data, reader in _iter_raw(p, list(CONTRACT_TOPICS)):
        store = reader.typestore
        items.setdefault(fq(conn.topic)[1:], (conn.msgtype, []))[1].append(bytes(data))
    for rel, (mt, lst) in items.items():
        if rel == 'failures/events':
            out[rel] = ({}, {}, [deserialize(store, x, mt) for x in lst])
        else:
            out[rel] = (*_decode_columns(mt, _RawMessages(lst), store), [])
    return out


def _known(msgtype: str) -> bool:
    return _msgtype_name(msgtype) in typestore().fielddefs


def read_result(path: os.PathLike | str) -> Any:
    """Rebuild a :class:`ftc_ros.core.result.RunResult` from a bag (inverse of write_result).

    Steps come from plant/state (a repeated step keeps its first message);
    other topics are matched by their ``step`` field, rows without a message
    are NaN. t = header.stamp in ns / 1e9. Names, system, controller, status
    and the other run information come from the ``ftc_ros.series`` record when
    the bag has one (written by :func:`write_result`), else generic names
    (``x0``, ``y0``, ...) and what the messages tell.
    """
    from ftc_ros.core.result import FailureRecord, RunResult
    p = _bag_path(path)
    info = read_info(p)
    text = info['custom_data'].get(META_SERIES) or info['metadata'].get(META_SERIES, {}).get(
        'json')
    try:
        series = json.loads(text) if text else {}
    except json.JSONDecodeError as exc:
        raise BagError(f'{p}: {META_SERIES} is not JSON: {exc}') from None

    cols = _contract_columns(p)
    if 'plant/state' not in cols:
        raise BagError(f'{p}: no plant/state messages: not a run bag')
    events = cols.pop('failures/events', None)
    events = events[2] if events else []
    pcols = cols['plant/state'][0]
    steps_all = pcols['step'].astype(np.int64)
    steps, first = np.unique(steps_all, return_index=True)
    k_steps = len(steps)
    shapes = series.get('shapes', {})

    def width(name: str, arr: np.ndarray | None) -> int:
        if arr is not None and arr.ndim == 2:
            return arr.shape[1]
        return int(shapes.get(name, 0))

    def aligned(rel: str, field: str, name: str) -> np.ndarray:
        if rel not in cols or field not in cols[rel][0]:
            return np.full((k_steps, int(shapes.get(name, 0))), np.nan)
        c = cols[rel][0]
        data = c[field]
        data = data.reshape(len(data), -1) if data.ndim == 1 else data
        out = np.full((k_steps, data.shape[1]), np.nan)
        s = c['step'].astype(np.int64)
        pos = np.searchsorted(steps, s)
        ok = (pos < k_steps) & (steps[np.minimum(pos, k_steps - 1)] == s) if k_steps else s < 0
        # first message per step wins: assign in reverse so earlier rows overwrite later ones
        idx = np.nonzero(ok)[0][::-1]
        out[pos[idx]] = data[idx]
        return out

    t_ns = _stamp_ns(pcols)[first]
    x = pcols['x'][first].reshape(k_steps, -1)
    y = pcols['y'][first].reshape(k_steps, -1)
    dt = series.get('dt')
    if dt is None:
        dt = float(np.median(np.diff(t_ns) / np.diff(steps)) / 1e9) if k_steps > 1 else 0.0
    r = aligned('reference/state', 'r', 'r')
    y_m = aligned('reference/state', 'y_m', 'y_m')
    v = aligned('actuators/command', 'effort', 'v')
    u = aligned('actuators/applied', 'effort', 'u')
    if 'controller/status' in cols:
        e = aligned('controller/status', 'e', 'e')
        est = aligned('controller/status', 'estimate_norms', 'estimate_norms')
        consts = cols['controller/status'][1]
        est_names = list(series.get('estimate_names') or consts.get('estimate_names') or [])
        controller = series.get('controller') or consts.get('controller', '')
    else:
        e = y - y_m if y.shape == y_m.shape else np.full((k_steps, 0), np.nan)
        est = np.zeros((k_steps, 0))
        est_names = list(series.get('estimate_names') or [])
        controller = series.get('controller', '')
    act_names = list(series.get('actuator_names') or
                     cols.get('actuators/command', ({}, {}, []))[1].get('names') or
                     [f'u{j}' for j in range(v.shape[1])])
    extra = {}
    if pcols.get('y_dot') is not None and pcols['y_dot'].size:
        extra['y_dot'] = pcols['y_dot'][first].reshape(k_steps, -1)
    for key in ('y_m_dot', 'y_m_ddot'):
        if 'reference/state' in cols and cols['reference/state'][0].get(key, np.zeros(0)).size:
            extra[key] = aligned('reference/state', key, key)
    status = series.get('status')
    if status is None:
        codes = {name: value for name, _, value in
                 typestore().fielddefs['ftc_msgs/msg/PlantState'][0]}
        last = int(pcols['status'][first][-1]) if k_steps else 0
        status = ('diverged' if last == codes.get('STATUS_DIVERGED', 1) else
                  'error' if last == codes.get('STATUS_ERROR', -1) else 'ok')
    dt_ns = round(float(dt) * 1e9) if dt else 0
    failures = []
    for ev in events:
        ns = int(ev.header.stamp.sec) * 1_000_000_000 + int(ev.header.stamp.nanosec)
        failures.append(FailureRecord(
            t=float(ev.start_time), step=round(ns / dt_ns) if dt_ns else 0,
            actuator=ev.actuator, index=int(ev.index),
            mode={c: m for m, c in FAILURE_MODES.items()}.get(int(ev.mode), str(ev.mode)),
            value=float(ev.value), applied_value=float(ev.applied_value),
            source={c: s for s, c in FAILURE_SOURCES.items()}.get(int(ev.source),
                                                                  str(ev.source)),
            duration=float(ev.duration)))
    state_names = list(series.get('state_names') or [f'x{j}' for j in range(x.shape[1])])
    output_names = list(series.get('output_names') or [f'y{j}' for j in range(y.shape[1])])
    if not k_steps:
        x = np.zeros((0, width('x', None)))
        y = np.zeros((0, width('y', None)))
    return RunResult(
        scenario=series.get('scenario', p.name), system=series.get('system', ''),
        controller=controller, dt=float(dt), t=t_ns / 1e9, x=x, y=y, r=r, y_m=y_m, e=e,
        v=v, u=u, estimate_norms=est, estimate_names=est_names, actuator_names=act_names,
        output_names=output_names, state_names=state_names, failures=failures,
        status=status, message=series.get('message', ''), mode=series.get('mode', 'replay'),
        extra=extra)


# --------------------------------------------------------------------------------------
# Run information recorded in a bag; repair after a crash
# --------------------------------------------------------------------------------------

def scenario_text(path: os.PathLike | str, info: Mapping[str, Any] | None = None) -> str | None:
    """The scenario file text a bag records (custom_data, MCAP metadata or /ftc/scenario)."""
    info = read_info(path) if info is None else info
    text = info['custom_data'].get(META_SCENARIO) or info['metadata'].get(
        META_SCENARIO, {}).get('text')
    if text:
        return text
    for _, _, msg in read_messages(path, [SCENARIO_TOPIC]):
        return str(msg.data)
    return None


def recording_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """The live recorder's ``ftc_ros.recording`` record of a bag ({} when there is none)."""
    text = info['custom_data'].get(META_RECORDING) or info['metadata'].get(
        META_RECORDING, {}).get('json')
    if not text:
        return {}
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return data if isinstance(data, dict) else {}


def _intact(bag_dir: Path, files: Sequence[Path]) -> bool:
    """True when metadata.yaml and every MCAP file are finished and their counts agree."""
    from mcap.reader import make_reader
    try:
        _bag_path(bag_dir)
        meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text(encoding='utf-8'))
        want = int(meta['rosbag2_bagfile_information']['message_count'])
        have = 0
        for f in files:
            with open(f, 'rb') as fh:
                summary = make_reader(fh).get_summary()
            if summary is None or summary.statistics is None:
                return False
            have += summary.statistics.message_count
    except (BagError, OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return False
    except Exception:  # noqa: BLE001 (any mcap reader failure: not intact)
        return False
    return want == have


def repair_bag(path: os.PathLike | str) -> dict[str, Any]:
    """Rebuild a bag whose writer died: a finished MCAP file (index, summary) and metadata.yaml.

    ``path``: the bag directory (or one .mcap file in it). The MCAP file is read
    record by record up to the first truncated or corrupt record (what a killed
    writer leaves); every complete chunk's messages are written, in file order
    with their log and publish times, to a new MCAP file of the same name, with
    the channels' offered QoS, the metadata records (scenario, provenance) and
    metadata.yaml (counts, custom_data rebuilt from the metadata records). A
    schema the file lacks (empty data) is taken from the project's own .msg
    definitions (ftc_msgs, or the installed ROS 2 types).

    Nothing is deleted: the damaged file is renamed ``<name>.mcap.damaged`` (and
    an old metadata.yaml ``metadata.yaml.damaged``). Raises :class:`BagError`,
    changing nothing, for a path that is not an MCAP bag, a channel of an
    unknown type without a definition, a non-CDR channel, or a backup name that
    exists already. A bag already intact is left alone (``repaired`` False).
    Returns a summary: ``recovered_messages``, ``topics`` (topic -> count),
    ``lost_bytes`` (the unreadable tail), ``own_definitions``, ``backups``...
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag (neither a directory nor a file)')
    if p.is_file():
        if p.suffix != '.mcap':
            raise BagError(f'{p}: not a bag: expected a rosbag2 directory or an MCAP file')
        bag_dir, files = p.parent, [p]
    else:
        bag_dir = p
        files = []
        with contextlib.suppress(OSError, KeyError, TypeError, yaml.YAMLError):
            meta = yaml.safe_load((p / 'metadata.yaml').read_text(encoding='utf-8'))
            files = [p / Path(x).name for x in
                     meta['rosbag2_bagfile_information']['relative_file_paths']]
            files = [f for f in files if f.is_file()]
        files = files or sorted(x for x in p.glob('*.mcap') if x.is_file())
        if not files:
            raise BagError(f'{p}: not a bag: no .mcap file in it (bag repair rebuilds rosbag2 '
                           f'bags with the MCAP storage plugin)')
    for f in files:
        with open(f, 'rb') as fh:
            head = fh.read(8)
        if head != _MCAP_MAGIC:
            raise BagError(f'{f}: not an MCAP file (no MCAP magic at the start); nothing was '
                           f'changed')
    meta_file = bag_dir / 'metadata.yaml'
    if meta_file.is_file() and _intact(bag_dir, files):
        info = read_info(bag_dir)
        return {'bag': str(bag_dir), 'repaired': False, 'files': [f.name for f in files],
                'recovered_messages': info['message_count'],
                'topics': {t: c for t, (_, c) in info['topics'].items()},
                'message': 'the bag is intact (finished MCAP file, metadata.yaml agrees): '
                           'nothing to repair'}
    backups = [f.with_name(f.name + '.damaged') for f in files]
    if meta_file.is_file():
        backups.append(meta_file.with_name('metadata.yaml.damaged'))
    tmp = bag_dir / '.repair-tmp'
    if clash := [str(b) for b in [*backups, tmp] if b.exists()]:
        raise BagError(f'{bag_dir}: {", ".join(clash)} exists already (an earlier repair?); move '
                       f'it away first; nothing was changed')

    scan = _scan_mcap(files, None, tolerant=True)
    topics: list[tuple[int, str, str, str | None, str, str | None]] = []
    own, problems = [], []
    for cid, (topic, sname, meta) in sorted(scan.channels.items()):
        sid, enc = scan.channel_info.get(cid, (0, 'cdr'))
        if enc != 'cdr':
            problems.append(f'{topic}: message encoding {enc!r} (only cdr is supported)')
            continue
        name, senc, sdata = scan.schemas.get(sid, (sname, '', b''))
        text = None
        if senc == 'ros2msg' and sdata.strip():
            text = sdata.decode('utf-8', errors='replace')
        elif _known(name):
            own.append(fq(topic))
        else:
            problems.append(f'{topic}: unknown message type {name!r}: the file holds no '
                            f'definition and ftc_ros does not know it')
            continue
        thash = meta.get('topic_type_hash') or (type_hash(name) if _known(name) else None)
        topics.append((cid, fq(topic), name, meta.get('offered_qos_profiles') or None,
                       text, thash))
    if problems:
        raise BagError(f'{bag_dir}: cannot repair: ' + '; '.join(problems) +
                       '; nothing was changed')

    custom: dict[str, str] = {}
    for rec_name, data in scan.metadata:
        if rec_name == META_SCENARIO and 'text' in data:
            custom[META_SCENARIO] = data['text']
        elif rec_name == META_PROVENANCE:
            custom[META_PROVENANCE] = json.dumps(data, sort_keys=True)
        elif rec_name in (META_SERIES, META_RECORDING) and 'json' in data:
            custom[rec_name] = data['json']
    with contextlib.suppress(OSError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        old = yaml.safe_load(meta_file.read_text(encoding='utf-8'))
        custom.update({str(k): str(v) for k, v in
                       (old['rosbag2_bagfile_information'].get('custom_data') or {}).items()})
    cids, times, raws = scan.in_file_order()
    counts: dict[str, int] = {}
    topic_of = {cid: t for cid, t, *_ in topics}
    summary = {
        'bag': str(bag_dir), 'repaired': True, 'files': [f.name for f in files],
        'recovered_messages': len(raws), 'topics': counts,
        'file_bytes': sum(scan.file_bytes), 'valid_bytes': sum(scan.valid_bytes),
        'lost_bytes': sum(scan.file_bytes) - sum(scan.valid_bytes),
        'complete_before': scan.complete, 'own_definitions': own,
        'first_ns': int(times.min()) if len(times) else None,
        'last_ns': int(times.max()) if len(times) else None,
        'backups': [b.name for b in backups],
    }
    comp = 'zstd' if scan.compressions - {''} else None
    try:
        writer = BagWriter(tmp, mcap_name=files[0].name, compression=comp)
        with writer:
            for _, topic, name, qos_text, text, thash in topics:
                writer.add_topic(topic, name, qos_text, schema_text=text, topic_type_hash=thash)
                counts[topic] = 0
            for rec_name, data in scan.metadata:
                if rec_name != 'rosbag2':
                    writer.add_metadata(rec_name, data)
            for i in range(len(raws)):
                topic = topic_of[int(cids[i])]
                writer.write_raw(topic, int(times[i]), raws.get(i), scan.publish_time(raws, i))
                counts[topic] += 1
            for key, value in custom.items():
                writer.set_custom_data(key, value)
            writer.set_custom_data(META_REPAIR, json.dumps(
                {k: v for k, v in summary.items() if k != 'topics'}, sort_keys=True))
    except BaseException:
        with contextlib.suppress(OSError):
            for x in tmp.iterdir():
                x.unlink()
            tmp.rmdir()
        raise
    for f, b in zip(files, backups, strict=False):
        f.rename(b)
    if meta_file.is_file():
        meta_file.rename(backups[-1])
    (tmp / files[0].name).rename(bag_dir / files[0].name)
    (tmp / 'metadata.yaml').rename(meta_file)
    tmp.rmdir()
    return summary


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
    'SCENARIO_TOPIC',
    'BagError',
    'BagWriter',
    'deserialize',
    'fq',
    'message',
    'msg_dir',
    'msgdef_text',
    'provenance_info',
    'qos_profiles',
    'qos_yaml',
    'read_info',
    'read_messages',
    'read_result',
    'recording_info',
    'repair_bag',
    'scenario_text',
    'stamp',
    'type_hash',
    'typestore',
    'write_result',
]
