"""Reading bags: validation, :func:`read_messages`, :func:`read_info`, the column reader.

:func:`read_messages` and :func:`read_info` go through rosbags' ``AnyReader``
with the ftc_msgs types added, so bags without embedded definitions decode
too; the MCAP metadata records are read with ``mcap.reader``.
:func:`contract_columns` is the column reader: it scans the MCAP records
itself (:mod:`ftc_ros.bag.scan`) and decodes each topic's messages with numpy
in one go where they share one layout (:func:`ftc_ros.bag.cdr.decode_columns`);
``bench/bench_bag.py`` measures it against rosbags' per-message decoding (see
:data:`COLUMN_READER_MEASURED`). Problems with the input raise
:class:`~ftc_ros.bag.common.BagError` (a ``ValueError``); the input is never
modified.
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .cdr import RawMessages, decode_columns
from .common import (CONTRACT_TOPICS, MCAP_MAGIC, META_RECORDING, META_SCENARIO, META_SERIES,
                     SCENARIO_TOPIC, BagError, fq, msgtype_name)
from .scan import scan_mcap
from .types import deserialize, field_types, known, type_hash, typestore

#: bench/bench_bag.py section 1b (100 000 contract messages of a 20 000-step bag, 2 shared
#: cores): the column reader is kept because it is about 5 times faster than rosbags
COLUMN_READER_MEASURED = ('column reader (MCAP scan + numpy decode): 4.4 us per message; '
                          'rosbags AnyReader + deserialize_cdr: 23.7 us per message '
                          '(35 us under load from other work)')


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
    if head != MCAP_MAGIC:
        raise BagError(f'{path}: not an MCAP file (no MCAP magic at the start)')
    if size < 16 or tail != MCAP_MAGIC:
        raise BagError(f'{path}: truncated or unfinished MCAP file (no footer magic at the '
                       f'end): the writer was killed or the file was cut short; the chunks '
                       f'written before the cut may be recoverable with `ftc-ros bag repair`')


def bag_path(path: os.PathLike | str) -> Path:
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
        what = 'an MCAP file without the .mcap suffix' if head == MCAP_MAGIC else 'an MCAP file'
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
            todo += field_types(name)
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


def _wrap_errors(p: Path, exc: Exception) -> BagError:
    if isinstance(exc, BagError):
        return exc
    return BagError(f'{p}: cannot read the bag: {type(exc).__name__}: {exc}')


def _iter_raw(path: os.PathLike | str, topics: Iterable[str] | None
              ) -> Iterator[tuple[Any, int, bytes, Any]]:
    p = bag_path(path)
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
    p = bag_path(path)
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
    files = [f for f in bag_files(p) if f.suffix == '.mcap']
    out: dict[str, dict[str, str]] = {}
    for f in files:
        try:
            with open(f, 'rb') as stream:
                for rec in make_reader(stream).iter_metadata():
                    out[rec.name] = dict(rec.metadata)
        except Exception as exc:  # noqa: BLE001 (any reader failure -> BagError)
            raise BagError(f'{f}: cannot read MCAP metadata: {exc}') from None
    return out


def bag_files(p: Path) -> list[Path]:
    """The storage files of a bag (a checked directory, or one .mcap file)."""
    if p.is_file():
        return [p]
    info = yaml.safe_load((p / 'metadata.yaml').read_text(encoding='utf-8'))
    return [p / Path(x).name for x in info['rosbag2_bagfile_information']['relative_file_paths']]


def contract_columns(p: Path) -> dict[str, tuple[dict[str, np.ndarray], dict[str, Any], list]]:
    """Decode the contract topics of a bag: topic -> (columns, constants, messages).

    ``messages`` (decoded one by one) only for failures/events. MCAP bags whose
    types match ftc_ros's are scanned directly; anything else goes through rosbags.
    """
    files = bag_files(p)
    store = typestore()
    out: dict[str, tuple[dict[str, np.ndarray], dict[str, Any], list]] = {}
    if all(f.suffix == '.mcap' for f in files):
        scan = scan_mcap(files, list(CONTRACT_TOPICS))
        found = {rel: scan.topic(rel) for rel in CONTRACT_TOPICS}
        found = {rel: v for rel, v in found.items() if v is not None and len(v[2])}
        fast = all(known(mt) and meta.get('topic_type_hash', type_hash(mt)) == type_hash(mt)
                   for mt, meta, _, _ in found.values())
        if fast:
            for rel, (name, _, raws, _) in found.items():
                mt = msgtype_name(name)
                if rel == 'failures/events':
                    out[rel] = ({}, {}, [deserialize(store, raws.get(i), mt)
                                         for i in range(len(raws))])
                else:
                    out[rel] = (*decode_columns(mt, raws, store), [])
            return out
    items: dict[str, tuple[str, list[bytes]]] = {}
    for conn, _, data, reader in _iter_raw(p, list(CONTRACT_TOPICS)):
        store = reader.typestore
        items.setdefault(fq(conn.topic)[1:], (conn.msgtype, []))[1].append(bytes(data))
    for rel, (mt, lst) in items.items():
        if rel == 'failures/events':
            out[rel] = ({}, {}, [deserialize(store, x, mt) for x in lst])
        else:
            out[rel] = (*decode_columns(mt, RawMessages(lst), store), [])
    return out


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


def series_info(path: os.PathLike | str, info: Mapping[str, Any]) -> dict[str, Any]:
    """The ``ftc_ros.series`` record of a bag (what write_result stored), {} when there is none."""
    text = info['custom_data'].get(META_SERIES) or info['metadata'].get(META_SERIES, {}).get(
        'json')
    try:
        series = json.loads(text) if text else {}
    except json.JSONDecodeError as exc:
        raise BagError(f'{path}: {META_SERIES} is not JSON: {exc}') from None
    return series if isinstance(series, dict) else {}


def guess_mode(path: os.PathLike | str) -> str:
    """Lockstep when plant/state log times equal the header stamps, else realtime."""
    for _, t, msg in read_messages(path, ['plant/state']):
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        return 'lockstep' if stamp == t else 'realtime'
    return 'lockstep'
