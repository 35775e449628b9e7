"""The live recorder's writer: LiveBagWriter, a rosbag2 bag written by mcap.writer.Writer.

The same bag as :class:`~ftc_ros.bag.writer.BagWriter` writes (rosbag2 layout,
metadata.yaml, ``ros2msg`` schemas, ``cdr`` channels with offered QoS and type
hash, the ftc_ros metadata records, ``/ftc/scenario`` and ``/ftc/provenance``),
but the MCAP framing is the ``mcap`` library's. Crash safety: a chunk is
closed and flushed to the OS (``Writer.flush()``) once it holds ``chunk_size``
bytes of messages, and the recorder calls :meth:`flush` at least every
``bag.flush_period`` s, so a SIGKILL loses only the chunk in progress;
metadata records go to the file at once. ``mcap.writer.Writer`` puts Schema
and Channel records into the chunk in progress, so a topic reaches the file
with its first closed chunk (a topic that never got a message before a
SIGKILL is not in the repaired bag).

Measured (``bench/bench_bag.py`` section 1: one process, rclpy's serialized
contract messages of 93-133 bytes prepared in advance, ``flush()`` every
15 000 messages, best of 3 on a shared 2-core machine): :data:`MEASURED`. It
holds 30 000 msg/s with a margin of about 3 (the bench's criterion is 2: the
recorder's rclpy callbacks need the rest of the core), so the recorder uses
it; the hand-framed :class:`~ftc_ros.bag.writer.BagWriter` is still about 2.7
times cheaper per message and stays for :func:`write_result` (numpy bulk
path, which ``mcap.writer.Writer`` lacks) and for repair.
"""
from __future__ import annotations

from typing import Any

from .common import BagError
from .writer import BagWriter, _Channel

#: bench/bench_bag.py on the development machine (2 cores, see the bench for the run)
MEASURED = ('LiveBagWriter.write_raw (mcap.writer.Writer): 94 000 msg/s flat out (10.6 us per '
            'message, 32 % of a core at 30 000 msg/s; paced at 30 000 msg/s for 2 s: held, '
            'worst lag 3.4 ms); bare mcap.writer.Writer.add_message: 89 000 msg/s (11.2 us); '
            'BagWriter.write_raw (hand-framed): 259 000 msg/s (3.9 us, 12 % of a core); '
            'under load from other work the mcap figures fell to 47 000-65 000 msg/s')


class LiveBagWriter(BagWriter):
    """A :class:`~ftc_ros.bag.writer.BagWriter` whose MCAP records ``mcap.writer.Writer`` writes.

    Same constructor and methods (``add_topic``, ``add_metadata``,
    ``set_custom_data``, ``write_raw``, ``write``, ``flush``, ``close``,
    ``buffered_messages``); no bulk path.
    """

    def _start(self) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        from ftc_ros import __version__

        from .provenance import dist_version
        self._mw = Writer(self._file, chunk_size=1 << 62,   # chunks are closed here, not there
                          compression=CompressionType.ZSTD if self._compression else
                          CompressionType.NONE, index_types=IndexType.ALL)
        self._mw.start(profile='ros2', library=f'ftc_ros {__version__} (mcap '
                                               f'{dist_version("mcap")} writer)')
        self._chunk_msgs = 0
        self._chunk_bytes = 0
        self._file.flush()

    def _write_topic(self, ch: _Channel, schema_id: int, schema_text: str | None) -> None:
        if schema_text is not None:
            sid = self._mw.register_schema(ch.msgtype, 'ros2msg', schema_text.encode('utf-8'))
            if sid != schema_id:    # pragma: no cover (both count from 1)
                raise BagError(f'schema id {sid} for {ch.msgtype}, expected {schema_id}')
        cid = self._mw.register_channel(ch.topic, 'cdr', schema_id, ch.metadata())
        if cid != ch.id:            # pragma: no cover (both count from 1)
            raise BagError(f'channel id {cid} for {ch.topic}, expected {ch.id}')

    def _write_metadata(self, name: str, data: dict[str, str]) -> None:
        self._mw.add_metadata(name, data)
        self._file.flush()

    @property
    def buffered_messages(self) -> int:
        """Messages in the chunk in progress (lost if the process dies now)."""
        return self._chunk_msgs

    def write_raw(self, topic: str, log_time_ns: int, data: bytes,
                  publish_time_ns: int | None = None) -> None:
        """Append one serialized CDR message (no decoding: the recording hot path)."""
        if self._closed:
            self._check_open()
        ch = self._channels.get(topic) or self._channel(topic)
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f'log time must be >= 0 ns, found {log_time_ns}')
        if self._pending_info:
            self._emit_info(log_time_ns)
        self._mw.add_message(ch.id, log_time_ns, data,
                             log_time_ns if publish_time_ns is None else int(publish_time_ns))
        ch.count += 1
        self.message_count += 1
        self._chunk_msgs += 1
        if self._t_min is None or log_time_ns < self._t_min:
            self._t_min = log_time_ns
        if log_time_ns > self._t_max:
            self._t_max = log_time_ns
        self._chunk_bytes += 31 + len(data)
        if self._chunk_bytes >= self.chunk_size:
            self._mw.flush()
            self._chunk_msgs = 0
            self._chunk_bytes = 0

    def _write_rows(self, *args: Any, **kw: Any) -> None:
        raise NotImplementedError('LiveBagWriter has no bulk path; use BagWriter')

    def flush(self) -> None:
        """Close the chunk in progress (if any) and flush it to the OS."""
        self._check_open()
        self._mw.flush()
        self._chunk_msgs = 0
        self._chunk_bytes = 0

    def _finish(self) -> None:
        self._mw.finish()
