"""Writing rosbag2 bags (MCAP storage): BagWriter, and the bulk path of write_result.

A bag is a directory ``NAME/`` holding ``NAME_0.mcap`` and ``metadata.yaml``, as
``ros2 bag record -s mcap`` writes it (rosbag2 metadata version 9), so rosbag2,
rosbags, Foxglove and the ``mcap`` tools read it.

:class:`BagWriter` frames the MCAP records itself with the ``mcap`` package's
record classes (``mcap.records``) for everything but the messages, whose
records it packs with one ``struct`` call each, or, in :func:`write_result`,
with numpy for thousands of steps at once (:class:`~ftc_ros.bag.cdr.RowPacker`):
``mcap.writer.Writer`` has no such bulk path (one ``add_message`` call per
message). Measured (``bench/bench_bag.py``): write_result 280 000 msg/s;
``write_raw`` 259 000 msg/s (3.9 us per message) against 89 000 msg/s for
``mcap.writer.Writer.add_message``. rosbags' writer closes a chunk only at
1 MiB, so a killed writer loses up to 1 MiB. Here every chunk (``chunk_size``
bytes, 32 KiB by default) is written and flushed to the OS as it closes; schemas, channels and
metadata records go to the data section at once, outside chunks, so a killed
writer loses only the chunk in progress. See :mod:`ftc_ros.bag.live` for the
live recorder's writer and the measured comparison (``bench/bench_bag.py``).
"""
from __future__ import annotations

import collections
import contextlib
import itertools
import json
import os
import struct
import threading
import zlib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import numpy as np
import yaml

from .cdr import Layout, RowPacker
from .common import (CONTRACT_TOPICS, FAILURE_MODES, FAILURE_SOURCES, MCAP_MAGIC, META_PROVENANCE,
                     META_SCENARIO, META_SERIES, MODE_ALIASES, MSG_HEADER, OP_MESSAGE,
                     OP_MESSAGE_INDEX, PROVENANCE_TOPIC, ROS_DISTRO, SCENARIO_TOPIC, BagError,
                     fq, msgtype_name)
from .provenance import dist_version, flat_strings, provenance_info
from .qos import default_qos_yaml, parse_qos, qos_yaml
from .types import constants, message, msgdef_text, require_type, stamp, type_hash, typestore


#: zstd level of compressed chunks (1: about 2x the speed of the default 3, 4 % larger)
ZSTD_LEVEL = 1
_THREAD = threading.local()


class _Channel:
    __slots__ = ('count', 'id', 'msgtype', 'qos', 'qos_text', 'topic', 'type_hash')

    def __init__(self, cid: int, topic: str, msgtype: str, qos_text: str, thash: str):
        self.id = cid
        self.topic = topic
        self.msgtype = msgtype
        self.qos_text = qos_text
        self.qos = parse_qos(qos_text)
        self.type_hash = thash
        self.count = 0

    def metadata(self) -> dict[str, str]:
        """The MCAP Channel record's metadata, as rosbag2 writes it."""
        return {'offered_qos_profiles': self.qos_text, 'topic_type_hash': self.type_hash}

    def topic_metadata(self) -> dict[str, Any]:
        """The topic's entry in metadata.yaml's topics_with_message_count."""
        return {'topic_metadata': {'name': self.topic, 'type': self.msgtype,
                                   'serialization_format': 'cdr',
                                   'offered_qos_profiles': self.qos,
                                   'type_description_hash': self.type_hash},
                'message_count': self.count}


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
                 provenance: Mapping[str, Any] | None = None, mcap_name: str | None = None,
                 compress_threads: int = 0, fsync: bool = True):
        """Create ``path`` (new, or an empty directory) and start the MCAP file.

        ``mcap_name``: the file's name (default ``<directory name>_0.mcap``, as rosbag2).
        ``compress_threads``: chunks are checksummed and compressed by this many
        threads while the caller packs the next ones (zstd and zlib release the
        GIL; 0: in the caller's thread); the file keeps chunk order.
        ``fsync``: sync the file to disk on close (the recorder's crash safety; a
        bag written in bulk after a run can leave that to the OS).
        """
        if compression not in (None, '', 'none', 'zstd'):
            raise ValueError(f"compression: expected None or 'zstd', found {compression!r}")
        if int(chunk_size) <= 0:
            raise ValueError(f'chunk_size: expected a positive byte count, found {chunk_size!r}')
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f'{self.path} exists already and is not an empty directory; '
                           f'not overwriting')
        self._compression = 'zstd' if compression == 'zstd' else ''
        self.chunk_size = int(chunk_size)
        self._fsync = bool(fsync)
        self._pool = None
        self._threads = max(0, int(compress_threads))
        self._sealed: collections.deque = collections.deque()
        if int(compress_threads) > 0:
            from concurrent.futures import ThreadPoolExecutor
            self._pool = ThreadPoolExecutor(int(compress_threads),
                                            thread_name_prefix='bag-compress')
        self.path.mkdir(parents=True, exist_ok=True)
        name = self.path.resolve().name or 'bag'
        self.mcap_path = self.path / (Path(mcap_name).name if mcap_name else f'{name}_0.mcap')
        self._file = open(self.mcap_path, 'xb')  # noqa: SIM115 (closed in close())
        self._closed = False
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self.custom_data: dict[str, str] = {}
        self.message_count = 0
        self._t_min: int | None = None
        self._t_max = 0
        self._start()
        self._pending_info: list[tuple[str, str]] = []
        if scenario_text is not None:
            scenario_text = str(scenario_text)
            self.add_metadata(META_SCENARIO, {'text': scenario_text})
            self.custom_data[META_SCENARIO] = scenario_text
            self._pending_info.append((SCENARIO_TOPIC, scenario_text))
        if provenance is not None:
            prov_json = json.dumps(dict(provenance), sort_keys=True)
            self.add_metadata(META_PROVENANCE, flat_strings(provenance))
            self.custom_data[META_PROVENANCE] = prov_json
            self._pending_info.append((PROVENANCE_TOPIC, prov_json))
        for topic, _ in self._pending_info:
            self.add_topic(topic, 'std_msgs/msg/String', qos_yaml(durability='transient_local',
                                                                  depth=1))
        self._file.flush()

    # -- records ---------------------------------------------------------------------
    def _start(self) -> None:
        """Write the MCAP magic and Header record."""
        from mcap.data_stream import RecordBuilder
        from mcap.records import Header

        from ftc_ros import __version__
        self._zstd = None
        if self._compression:
            import zstandard
            self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._pos = 0
        self._schema_records: list[Any] = []
        self._channel_records: list[Any] = []
        self._metadata_index: list[Any] = []
        self._chunk_index: list[Any] = []
        self._new_chunk()
        self._write(MCAP_MAGIC)
        rb = RecordBuilder()
        Header(profile='ros2', library=f'ftc_ros {__version__} (mcap {dist_version("mcap")} '
                                       f'records)').write(rb)
        self._write(rb.end())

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
        self._check_open()
        self._write_metadata(str(name), flat_strings(data))

    def _write_metadata(self, name: str, data: dict[str, str]) -> None:
        from mcap.data_stream import RecordBuilder
        from mcap.records import Metadata, MetadataIndex
        rb = RecordBuilder()
        Metadata(name=name, metadata=data).write(rb)
        rec = rb.end()
        self._metadata_index.append(MetadataIndex(offset=self._pos, length=len(rec), name=name))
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
        self._check_open()
        topic = fq(name)
        if schema_text is not None:
            msgtype = msgtype_name(msgtype)
        else:
            msgtype = require_type(msgtype)
        if topic in self._channels:
            if self._channels[topic].msgtype != msgtype:
                raise BagError(f'topic {topic} already recorded with type '
                               f'{self._channels[topic].msgtype}, not {msgtype}')
            return
        qos_text = qos_yaml if qos_yaml is not None else default_qos_yaml()
        text = None
        if msgtype not in self._schemas:
            text = schema_text if schema_text is not None else msgdef_text(msgtype)
            self._schemas[msgtype] = len(self._schemas) + 1
        thash = topic_type_hash if schema_text is not None else type_hash(msgtype)
        ch = _Channel(len(self._channels) + 1, topic, msgtype, qos_text, thash or '')
        self._channels[topic] = ch
        self._write_topic(ch, self._schemas[msgtype], text)

    def _write_topic(self, ch: _Channel, schema_id: int, schema_text: str | None) -> None:
        """Write the Schema record (when ``schema_text`` is given) and the Channel record."""
        from mcap.data_stream import RecordBuilder
        from mcap.records import Channel, Schema
        rb = RecordBuilder()
        if schema_text is not None:
            schema = Schema(id=schema_id, name=ch.msgtype, encoding='ros2msg',
                            data=schema_text.encode('utf-8'))
            self._schema_records.append(schema)
            schema.write(rb)
        record = Channel(id=ch.id, topic=ch.topic, message_encoding='cdr', schema_id=schema_id,
                         metadata=ch.metadata())
        record.write(rb)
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
        buf += MSG_HEADER.pack(OP_MESSAGE, 22 + len(data), ch.id, 0, log_time_ns, pub)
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
        Whole chunks are cut from ``rows`` without copying when no chunk is in
        progress (the bulk path); the rest goes to the chunk in progress.
        """
        self._check_open()
        n = len(times)
        if n == 0:
            return
        if self._pending_info:
            self._emit_info(int(times[0]))
        chans = {c.id: c for c in self._channels.values()}
        rows = memoryview(np.ascontiguousarray(rows).view(np.uint8).reshape(-1))
        times = np.ascontiguousarray(times, dtype=np.uint64)
        per_chunk = max(1, -(-self.chunk_size // row_size))
        i = 0
        while i < n:
            direct = not self._buf and not self._chunk_msgs and n - i >= per_chunk
            m = min(n - i, per_chunk if direct else
                    max(1, -(-(self.chunk_size - len(self._buf)) // row_size)))
            t = times[i:i + m]
            if direct:
                self._buf = rows[i * row_size:(i + m) * row_size]   # a view: no copy
                base = 0
            else:
                base = len(self._buf)
                self._buf += rows[i * row_size:(i + m) * row_size]
            if int(t[0]) < self._chunk_t1 or (m > 1 and bool(np.any(t[1:] < t[:-1]))):
                self._chunk_sorted = False
            rel = np.arange(base, base + m * row_size, row_size, dtype=np.uint64)
            for cid, off in parts:
                self._bulk_idx.setdefault(cid, []).append((t, rel + np.uint64(off)))
                chans[cid].count += m
            self.message_count += m * len(parts)
            self._chunk_msgs += m * len(parts)
            self._note_time(int(t[0]) if self._chunk_sorted else int(t.min()),
                            int(t[-1]) if self._chunk_sorted else int(t.max()))
            i += m
            if len(self._buf) >= self.chunk_size:
                self._close_chunk()

    def _chunk_indexes(self) -> list[tuple[int, bytes]]:
        """(channel id, MessageIndex record) of the chunk in progress, offsets in the chunk."""
        out = []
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
            out.append((cid, struct.pack('<BQHI', OP_MESSAGE_INDEX, 2 + 4 + len(body), cid,
                                         len(body)) + body))
        return out

    @staticmethod
    def _seal(data: Any, zstd: Any) -> tuple[int, Any]:
        """(CRC of the chunk's records, its payload): run in a compression thread or inline.

        ``zstd``: the writer's compressor (inline) or ``True`` (a compression
        thread: zstandard compressors are not thread-safe, each thread has its own).
        """
        if zstd is True:
            zstd = getattr(_THREAD, 'zstd', None)
            if zstd is None:
                import zstandard
                zstd = _THREAD.zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        return zlib.crc32(data), (zstd.compress(data) if zstd is not None else data)

    def _close_chunk(self) -> None:
        if self._chunk_msgs == 0:
            return
        data = self._buf if isinstance(self._buf, memoryview) else bytes(self._buf)
        job = (len(data), self._chunk_t0, self._chunk_t1, self._chunk_indexes())
        if self._pool is not None:
            zstd = True if self._zstd is not None else None     # the thread's own compressor
            self._sealed.append((self._pool.submit(self._seal, data, zstd), job))
            self._new_chunk()
            while len(self._sealed) > 2 * self._threads or (
                    self._sealed and self._sealed[0][0].done()):
                self._write_sealed()
            return
        self._sealed.append((self._seal(data, self._zstd), job))
        self._new_chunk()
        self._write_sealed()

    def _write_sealed(self) -> None:
        """Write the oldest sealed chunk: Chunk record, MessageIndex records, ChunkIndex entry."""
        sealed, (size, t0, t1, indexes) = self._sealed.popleft()
        crc, payload = sealed.result() if hasattr(sealed, 'result') else sealed
        comp = self._compression.encode()
        # Chunk record (mcap.records.Chunk's layout), written in pieces (no copy of the payload)
        head = struct.pack('<BQQQQI', 0x06, 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(payload),
                           t0, t1, size, crc)
        chunk_start = self._pos
        self._write(b''.join((head, struct.pack('<I', len(comp)), comp,
                              struct.pack('<Q', len(payload)))))
        self._write(payload)
        chunk_len = self._pos - chunk_start
        index_start = self._pos
        offsets: dict[int, int] = {}
        pos = index_start
        for cid, rec in indexes:
            offsets[cid] = pos
            pos += len(rec)
        self._write(b''.join(rec for _, rec in indexes))
        # ChunkIndex record for the summary (mcap.records.ChunkIndex's layout)
        offs = b''.join(struct.pack('<HQ', c, o) for c, o in offsets.items())
        body = b''.join((
            struct.pack('<QQQQI', t0, t1, chunk_start, chunk_len, len(offs)), offs,
            struct.pack('<QI', self._pos - index_start, len(comp)), comp,
            struct.pack('<QQ', len(payload), size)))
        self._chunk_index.append(struct.pack('<BQ', 0x08, len(body)) + body)
        if self._pool is None or not self._sealed:
            self._file.flush()

    def flush(self) -> None:
        """Close the chunk in progress (if any) and flush it to the OS."""
        self._check_open()
        self._close_chunk()
        while self._sealed:
            self._write_sealed()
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
            'topics_with_message_count': [c.topic_metadata() for c in self._channels.values()],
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
        if self._closed:
            return
        if self._pending_info:
            self._emit_info(self._t_min if self._t_min is not None else 0)
        self.flush()
        meta = self._metadata_dict()
        meta_text = yaml.dump(meta, Dumper=_LiteralDumper, sort_keys=False,
                              default_flow_style=False, allow_unicode=True, width=1 << 16)
        self.add_metadata('rosbag2', {'serialized_metadata': meta_text.rstrip('\n')})
        self._finish()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._file.close()
        self._closed = True
        if self._pool is not None:
            self._pool.shutdown()
        text = yaml.dump({'rosbag2_bagfile_information': meta}, Dumper=_LiteralDumper,
                         sort_keys=False, default_flow_style=False, allow_unicode=True,
                         width=1 << 16)
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(text, encoding='utf-8')
        tmp.replace(self.path / 'metadata.yaml')

    def _finish(self) -> None:
        """Write DataEnd, the summary section, the footer and the closing magic."""
        from mcap.data_stream import RecordBuilder
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset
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
        self._write(MCAP_MAGIC)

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



_BLOCK_STEPS = 4096   # rows of a block stay in cache while their fields are filled
#: chunk size of bags written in bulk (write_result)
BULK_CHUNK = 1 << 20


def _series_shape(a: np.ndarray, k: int, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a.reshape(-1, 1) if k else a.reshape(0, -1)
    if a.ndim != 2 or a.shape[0] != k:
        raise ValueError(f'RunResult.{what}: expected {k} rows, found shape {a.shape}')
    return np.ascontiguousarray(a)


def _mode_code(mode: str) -> int:
    key = MODE_ALIASES.get(str(mode).lower(), str(mode).lower())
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
    sensor = getattr(f, 'target', 'actuator') == 'sensor'
    inner = getattr(f, 'inner', '') or ''
    what = f'{f.mode} {inner}'.strip()
    return message(
        'ftc_msgs/msg/FailureEvent', header={'stamp': stamp(t_ns)}, event_id=event_id,
        actuator='' if sensor else str(f.actuator), index=int(f.index), mode=_mode_code(f.mode),
        value=float(f.value), applied_value=float(f.applied_value), start_time=float(f.t),
        duration=float(getattr(f, 'duration', 0.0)), source=_source_code(f.source),
        message=f'{"sensor " if sensor else ""}{f.actuator}: {what} (value {float(f.value):g}) '
                f'from {f.source}',
        target=1 if sensor else 0, sensor=str(f.actuator) if sensor else '',
        inner_mode=_mode_code(inner) if inner else 0, value2=float(getattr(f, 'value2', 0.0)),
        period=float(getattr(f, 'period', 0.0)), duty=float(getattr(f, 'duty', 0.0)),
        random=bool(getattr(f, 'random', False)), seed=int(getattr(f, 'seed', 0)),
        step=max(0, int(f.step)))


def write_result(result: Any, path: os.PathLike | str, scenario_text: str | None = None,
                 provenance: Mapping[str, Any] | None = None, *, chunk_size: int = BULK_CHUNK,
                 compression: str | None = None, compress_threads: int | None = None,
                 every: int = 1) -> Path:
    """Write a :class:`ftc_ros.core.result.RunResult` as a bag with the contract topics.

    ``every`` > 1 records only every ``every``-th step (steps 0, every, 2 every, ...; their
    step fields and stamps are the real ones) and every failure event: a long run's bag
    stays small (``ftc-ros run --record-every``); the report is drawn from all steps.

    Per step k (header.stamp = log time = k * dt_ns, dt_ns = round(dt * 1e9)):
    PlantState (x, y, y_dot from ``extra['y_dot']`` if present; status RUNNING,
    the last one FINISHED, DIVERGED or ERROR after ``result.status``), ReferenceState (r, y_m, and
    ``extra['y_m_dot']`` / ``extra['y_m_ddot']`` if present), ActuatorCommand on
    actuators/command (v) and actuators/applied (u), ControllerStatus (e,
    e_norm, estimate norms); each failure as a FailureEvent at its step. Names,
    shapes and run information go to the ``ftc_ros.series`` record (JSON) that
    :func:`ftc_ros.bag.result.result_from_bag` reads back. ``provenance`` defaults to
    :func:`provenance_info`. Other ``extra`` series and ``timing`` are not
    stored. Messages are packed with numpy (fixed layouts), not one by one, into
    chunks of ``chunk_size`` bytes (1 MiB, as rosbags writes them) cut from the
    packed rows without a copy; ``compress_threads`` (default: one per CPU this
    process may use, at most 2) checksum and compress them meanwhile. The file is
    not fsynced (the run can be written again; the live recorder syncs).
    """
    every = int(every)
    if every < 1:
        raise ValueError(f'every: expected a whole number of steps >= 1, found {every}')
    if compress_threads is None:
        from ftc_ros.cpus import usable_cpus
        compress_threads = min(2, usable_cpus())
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
    sensed = str(getattr(result, 'sensed', '') or '')
    measured = getattr(result, 'measured', None)
    if sensed and measured is not None:
        if sensed not in ('x', 'y'):
            raise ValueError(f"RunResult.sensed: expected 'x' or 'y', found {sensed!r}")
        measured = _series_shape(measured, k_steps, 'measured')
        valid = np.ascontiguousarray(np.asarray(result.measured_valid, dtype=bool).reshape(
            measured.shape))
    else:
        measured = None
    extra = dict(getattr(result, 'extra', None) or {})
    opt = {}
    for key in ('y_dot', 'y_m_dot', 'y_m_ddot'):
        if key in extra:
            opt[key] = _series_shape(extra[key], k_steps, f"extra['{key}']")
    if every > 1:       # decimated recording: the kept rows only
        x, y, r, y_m, e, v, u, est = (a[::every] for a in (x, y, r, y_m, e, v, u, est))
        opt = {key: a[::every] for key, a in opt.items()}
        if measured is not None:
            measured, valid = measured[::every], valid[::every]
        k_steps = x.shape[0]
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
        'extra': sorted(opt), 'every': every,
    }
    if measured is not None:
        series['sensed'] = sensed
        series['sensor_names'] = [str(n) for n in getattr(result, 'sensor_names', [])]
        series['shapes']['measured'] = measured.shape[1]
    if provenance is None:
        provenance = provenance_info()
    topics = {k: fq(k) for k in CONTRACT_TOPICS
              if measured is not None or k != 'sensors/measured'}
    adapting = str(result.controller).startswith('adaptive')
    codes = constants('ftc_msgs/msg/PlantState')
    last_status = {'ok': codes.get('STATUS_FINISHED', 2), 'diverged': codes.get(
        'STATUS_DIVERGED', 1), 'error': codes.get('STATUS_ERROR', 0)}.get(str(result.status), 0)
    empty = np.zeros(0)

    def lay(msgtype: str, vals: dict[str, Any]) -> Layout:
        return Layout(msgtype, {'header.frame_id': '', **vals})

    with BagWriter(path, chunk_size=chunk_size, compression=compression,
                   scenario_text=scenario_text, provenance=provenance,
                   compress_threads=compress_threads, fsync=False) as writer:
        series_json = json.dumps(series, sort_keys=True)
        writer.add_metadata(META_SERIES, {'json': series_json})
        writer.set_custom_data(META_SERIES, series_json)
        for rel, full in topics.items():
            writer.add_topic(full, CONTRACT_TOPICS[rel])
        cid = {rel: writer._channels[full].id for rel, full in topics.items()}
        if measured is not None:
            # what the controller read: the true signals with the sensed field measured
            meas = {'x': x, 'y': y, 'y_dot': opt.get('y_dot')}
            meas[sensed] = measured
            sensor_rec = [(cid['sensors/measured'], lay('ftc_msgs/msg/MeasuredState', {
                'x': meas['x'][0] if k_steps else empty,
                'y': meas['y'][0] if k_steps else empty,
                'y_dot': meas['y_dot'][0] if meas['y_dot'] is not None and k_steps else empty,
                'sensed': sensed,
                'valid': valid[0] if k_steps else np.zeros(0, dtype=bool)}))]
        else:
            sensor_rec = []
        packer = RowPacker([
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
            *sensor_rec,
        ])
        e_norm = np.linalg.norm(e, axis=1) if e.shape[1] else np.zeros(k_steps)
        failures = sorted(getattr(result, 'failures', None) or [], key=lambda f: int(f.step))
        # each event goes after the last recorded row at or before its step
        events = [(int(f.step) // every if int(f.step) >= 0 else -1, i, f)
                  for i, f in enumerate(failures)]
        fail_cuts = sorted({s for s, _, _ in events if 0 <= s < k_steps})
        bounds = sorted({0, k_steps, *[s + 1 for s in fail_cuts]})
        ev_pos = 0
        if k_steps == 0 and writer._pending_info:
            writer._emit_info(0)
        for a, b in itertools.pairwise(bounds):
            for lo in range(a, b, _BLOCK_STEPS):
                hi = min(b, lo + _BLOCK_STEPS)
                ks = np.arange(lo, hi, dtype=np.int64) * np.int64(every)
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
                cols = [
                    plant, ref, {**head, 'effort': v[lo:hi]}, {**head, 'effort': u[lo:hi]},
                    {**head, 'e': e[lo:hi], 'e_norm': e_norm[lo:hi],
                     'estimate_norms': est[lo:hi], 'adapting': adapting},
                ]
                if measured is not None:
                    mc = {**head, 'status': status, 'valid': valid[lo:hi]}
                    for key, arr in meas.items():
                        if arr is not None:
                            mc[key] = arr[lo:hi]
                    cols.append(mc)
                rows = packer.pack(t_ns, cols)
                writer._write_rows(rows.view(np.uint8), packer.row_size, t_ns,
                                packer.parts)
            while ev_pos < len(events) and events[ev_pos][0] < b:
                _, i, f = events[ev_pos]
                ev_pos += 1
                t_ev = max(0, int(f.step)) * dt_ns
                writer.write(topics['failures/events'], t_ev, _failure_message(f, i + 1, t_ev))
        for _, i, f in events[ev_pos:]:   # failures at or after the last step
            t_ev = max(0, int(f.step)) * dt_ns
            writer.write(topics['failures/events'], t_ev, _failure_message(f, i + 1, t_ev))
    return Path(path)
