"""Message types: the rosbags type store with ftc_msgs, ``ros2msg`` schema text, RIHS01 hashes.

Schemas are ``ros2msg`` text as rosbag2's ``LocalMessageDefinitionSource``
builds it: the type's .msg file verbatim (comments included), then each
dependency after a line of 80 ``=`` and ``MSG: pkg/Type`` (the name as the
.msg file spells it), depth first, each type once. Channels carry
``topic_type_hash`` (RIHS01, computed by rosbags; it matches the hash rosidl
generates for ftc_msgs).
"""
from __future__ import annotations

import contextlib
import functools
import operator
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .common import BagError, msgtype_name

SEP = '=' * 80 + '\n'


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
    return Path(__file__).resolve().parents[2] / 'msg_defs' / 'msg'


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


def require_type(msgtype: str) -> str:
    """``pkg/msg/Type`` of a type the store knows; :class:`BagError` otherwise."""
    name = msgtype_name(msgtype)
    if name not in typestore().fielddefs:
        raise BagError(f'unknown message type {msgtype!r}: neither ftc_msgs nor the ROS 2 '
                       f'base types define it')
    return name


def known(msgtype: str) -> bool:
    """Whether ftc_ros's type store defines ``msgtype``."""
    return msgtype_name(msgtype) in typestore().fielddefs


def field_types(msgtype: str) -> list[str]:
    """Message types used by the fields of msgtype (in ftc_ros's store)."""
    from rosbags.interfaces import Nodetype
    out = []
    for _, (kind, detail) in typestore().fielddefs[msgtype][1]:
        if kind == Nodetype.NAME:
            out.append(detail)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) and detail[0][0] == Nodetype.NAME:
            out.append(detail[0][1])
    return out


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
    full = msgtype_name(msgtype)
    if full in _project_msg_texts():
        return _project_msg_texts()[full]
    pkg, _, name = full.split('/')
    path = _share_msg_file(pkg, name)
    if path is not None:
        return path.read_text(encoding='utf-8')
    # No .msg file installed: rosbags' own rendering of the definition.
    text, _ = typestore().generate_msgdef(full, ros_version=2)
    return text.split(SEP, 1)[0]


@functools.cache
def msgdef_text(msgtype: str) -> str:
    """Return the complete ``ros2msg`` definition of a type, as rosbag2 stores it."""
    root = require_type(msgtype)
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
                out += '\n' + SEP + 'MSG: ' + dep + '\n' + append(dep, depth - 1)
        return out

    return append(root, 50)


@functools.cache
def type_hash(msgtype: str) -> str:
    """RIHS01 type description hash of a type (as rosidl generates it)."""
    return typestore().hash_rihs01(require_type(msgtype))


def constants(msgtype: str) -> dict[str, Any]:
    """The constants a type defines (``STATUS_RUNNING`` -> 0, ...)."""
    return {name: value for name, _, value in typestore().fielddefs[require_type(msgtype)][0]}


NP_OF = {'bool': np.bool_, 'byte': np.uint8, 'char': np.uint8, 'octet': np.uint8,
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
    if sub_kind == Nodetype.BASE and sub_detail[0] in NP_OF:
        n = size if kind == Nodetype.ARRAY else 0
        return np.zeros(n, dtype=NP_OF[sub_detail[0]])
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
        if sub_kind == Nodetype.BASE and sub_detail[0] in NP_OF:
            return np.ascontiguousarray(np.asarray(value, dtype=NP_OF[sub_detail[0]]).ravel())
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
    name = require_type(msgtype)
    store = typestore()
    _, fdefs = store.fielddefs[name]
    names = {fname for fname, _ in fdefs}
    if unknown := set(fields) - names:
        raise BagError(f'{name} has no field(s) {sorted(unknown)}; fields: {sorted(names)}')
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
