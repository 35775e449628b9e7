"""The MCAP scanner: a linear walk over MCAP records, noting where each message lies.

No index is needed, so it reads what a killed writer left as well as finished
files (``tolerant``), and it decodes nothing: message payloads stay in the
loaded file (or the joined decompressed chunks) and are handed on as
:class:`~ftc_ros.bag.cdr.RawMessages` to the column reader, the player and
repair.
"""
from __future__ import annotations

import contextlib
import contextvars
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from .cdr import RawMessages
from .common import MCAP_MAGIC, OP_MESSAGE, BagError, fq


_PROGRESS: contextvars.ContextVar[Callable[[int, int], None] | None] = \
    contextvars.ContextVar('ftc_ros_scan_progress', default=None)


@contextlib.contextmanager
def scan_progress(callback: Callable[[int, int], None]) -> Iterator[None]:
    """Within the block, :func:`scan_mcap` calls ``callback(bytes_done, bytes_total)``.

    Called after each chunk (bytes of all files together).
    """
    token = _PROGRESS.set(callback)
    try:
        yield
    finally:
        _PROGRESS.reset(token)


class Locs:
    """Where one channel's messages lie: spaces, offsets, lengths, log times, file order.

    Filled a message at a time (:meth:`add`) or an array at a time (:meth:`add_arrays`,
    the compiled chunk walker); :meth:`arrays` joins them.
    """

    __slots__ = ('parts', 'pending')

    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.pending: tuple[list[int], ...] = ([], [], [], [], [])

    def add(self, space: int, off: int, length: int, log_time: int, seq: int) -> None:
        """One message."""
        p = self.pending
        p[0].append(space)
        p[1].append(off)
        p[2].append(length)
        p[3].append(log_time)
        p[4].append(seq)

    def _flush(self) -> None:
        if self.pending[0]:
            p = self.pending
            self.parts.append(tuple(np.asarray(x, dtype=np.uint64 if i == 3 else np.int64)
                                    for i, x in enumerate(p)))
            self.pending = ([], [], [], [], [])

    def add_arrays(self, space: int, off: np.ndarray, length: np.ndarray, log_time: np.ndarray,
                   seq: np.ndarray) -> None:
        """Messages in one space, as arrays."""
        self._flush()
        self.parts.append((np.full(len(off), space, dtype=np.int64), off, length, log_time, seq))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(spaces, offsets, lengths, log times, sequence numbers), each one array."""
        self._flush()
        if not self.parts:
            return tuple(np.zeros(0, dtype=np.uint64 if i == 3 else np.int64) for i in range(5))
        if len(self.parts) > 1:
            self.parts = [tuple(np.concatenate([p[i] for p in self.parts]) for i in range(5))]
        return self.parts[0]

    def __len__(self) -> int:
        return sum(len(p[0]) for p in self.parts) + len(self.pending[0])


class Scan:
    """What a linear scan of MCAP files found: channels and, per channel, message locations."""

    def __init__(self) -> None:
        self.channels: dict[int, tuple[str, str, dict[str, str]]] = {}
        self.spaces: list[np.ndarray] = []
        #: channel id -> where its messages lie (spaces, offsets, lengths, log times, file order)
        self.msgs: dict[int, Locs] = {}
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

    def topic(self, topic: str) -> tuple[str, dict[str, str], RawMessages, np.ndarray] | None:
        """Return (msgtype, channel metadata, messages in log-time order, log times)."""
        cids = [c for c, (t, _, _) in self.channels.items() if fq(t) == fq(topic)]
        cids = [c for c in cids if c in self.msgs]
        if not cids:
            return None
        parts = [self.msgs[c].arrays() for c in cids]
        space, off, ln, tm = (np.concatenate([p[i] for p in parts]) for i in range(4))
        times = tm.astype(np.uint64)
        order = np.argsort(times, kind='stable')
        space = space.copy()
        space[space == -1] = self.joined
        raws = RawMessages(spaces=self.spaces, space=space[order], offsets=off[order],
                           lengths=ln[order])
        _, msgtype, meta = self.channels[cids[0]]
        return msgtype, meta, raws, times[order]

    def in_file_order(self) -> tuple[np.ndarray, np.ndarray, RawMessages]:
        """Every kept message in file order: (channel ids, log times, messages)."""
        parts = {c: locs.arrays() for c, locs in self.msgs.items()}
        if not parts:
            parts = {0: Locs().arrays()}
        cid = np.concatenate([np.full(len(p[0]), c, dtype=np.int64) for c, p in parts.items()])
        space, off, ln, tm, seq = (np.concatenate([p[i] for p in parts.values()])
                                   for i in range(5))
        order = np.argsort(seq, kind='stable')
        space = space.copy()
        space[space == -1] = self.joined
        raws = RawMessages(spaces=self.spaces, space=space[order], offsets=off[order],
                           lengths=ln[order])
        return cid[order], tm.astype(np.uint64)[order], raws

    def publish_time(self, raws: RawMessages, i: int) -> int:
        """Publish time of message i of ``raws`` (read from its Message record)."""
        buf = self.spaces[int(raws.space[i])]
        off = int(raws.offsets[i])
        return int(buf[off - 8:off].view('<u8')[0])


_REC = struct.Struct('<BQ')
_MSG_FIELDS = struct.Struct('<HIQQ')


_WALK = None


def _message_walker():
    """The compiled walk over a run of Message records (None with ``FTC_ROS_NO_JIT=1``).

    ``walk(buf, pos, end, keep, offs, lens, times, cids, seqs, seq)`` reads Message
    records from ``pos`` while they are complete and their channel is known
    (``keep[cid]`` 0 or 1), noting the kept ones (payload offset, length, log time,
    channel, file-order number); returns (position of the first record not walked,
    messages noted, next file-order number, whether that record is a message:
    truncated or on an unknown channel, which the Python walk then reports).
    A 200 s run's 2.4 million messages: ~0.1 s instead of ~5 s.
    """
    global _WALK
    if _WALK is None:
        import os
        if os.environ.get('FTC_ROS_NO_JIT') == '1':
            return None
        from ..core.jit import njit

        @njit
        def walk(buf, pos, end, keep, offs, lens, times, cids, seqs, seq):  # pragma: no cover
            n = 0
            while pos + 9 <= end:
                if buf[pos] != 0x05:
                    return pos, n, seq, False
                length = np.int64(0)
                for b in range(8):
                    length |= np.int64(buf[pos + 1 + b]) << (8 * b)
                body = pos + 9
                if length < 22 or body + length > end:
                    return pos, n, seq, True
                cid = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
                k = keep[cid]
                if k == 2:
                    return pos, n, seq, True
                if k == 1:
                    t = np.uint64(0)
                    for b in range(8):
                        t |= np.uint64(buf[body + 6 + b]) << np.uint64(8 * b)
                    offs[n] = body + 22
                    lens[n] = length - 22
                    times[n] = t
                    cids[n] = cid
                    seqs[n] = seq
                    n += 1
                seq += 1
                pos = body + length
            return pos, n, seq, False
        _WALK = walk
    return _WALK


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

    def __init__(self, scan: Scan, want: set[str] | None, tolerant: bool):
        self.scan = scan
        self.want = want
        self.tolerant = tolerant
        self.keep: dict[int, bool] = {}
        #: per channel id: 1 kept, 0 skipped, 2 no Channel record yet (the compiled walker's view)
        self.keep_arr = np.full(65536, 2, dtype=np.uint8)
        self.schemas: dict[int, str] = {}
        self.payloads: list[bytes] = []      # decompressed chunks, joined at the end
        self.payload_base = 0
        self.seq = 0
        self.good_end = 0                    # end of the last complete top-level record
        self.progress: Callable[[int], None] | None = None   # called after each chunk
        self.file_base = 0                   # bytes of the files before this one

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
        walk = _message_walker()
        arr = None
        slow_at = -1
        while pos < end:
            if pos + 9 > end:
                return False
            op, length = unpack_rec(buf, pos)
            body = pos + 9
            if op == OP_MESSAGE and walk is not None and pos != slow_at and end - pos > 4096:
                if arr is None:
                    arr = np.frombuffer(buf, dtype=np.uint8)
                cap = (end - pos) // 31 + 1
                offs = np.empty(cap, dtype=np.int64)
                lens = np.empty(cap, dtype=np.int64)
                tms = np.empty(cap, dtype=np.uint64)
                cids = np.empty(cap, dtype=np.int64)
                sqs = np.empty(cap, dtype=np.int64)
                pos, n, self.seq, at_msg = walk(arr, pos, end, self.keep_arr, offs, lens, tms,
                                                cids, sqs, self.seq)
                if n:
                    self._add_walked(space, base, offs[:n], lens[:n], tms[:n], cids[:n],
                                     sqs[:n])
                if not in_chunk:
                    self.good_end = pos
                if at_msg:      # a message the walker leaves to the checks below
                    slow_at = pos
                continue
            if body + length > end:
                return False
            if op == OP_MESSAGE:
                cid, _, log_time, _ = unpack_msg(buf, body)
                wanted = keep.get(cid)
                if wanted is None:
                    raise BagError(f'{name}: a message on channel {cid} before its Channel')
                if wanted:
                    msgs[cid].add(space, base + body + 22, length - 22, log_time, self.seq)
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

    def _add_walked(self, space: int, base: int, offs: np.ndarray, lens: np.ndarray,
                    tms: np.ndarray, cids: np.ndarray, sqs: np.ndarray) -> None:
        """Messages the compiled walker found (all on kept channels), per channel."""
        uniq = np.unique(cids)
        for c in uniq.tolist():
            sel = cids == c if len(uniq) > 1 else slice(None)
            self.scan.msgs[c].add_arrays(space, offs[sel] + base, lens[sel], tms[sel], sqs[sel])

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
            self.keep_arr[cid] = 1 if self.keep[cid] else 0
            if self.keep[cid]:
                self.scan.msgs[cid] = Locs()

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
        if self.progress is not None:
            self.progress(start + rlen)
        return True

    def _bad(self, name: Path, pos: int, why: str) -> bool:
        if self.tolerant:
            return False
        raise BagError(f'{name}: corrupt chunk at byte {pos}: {why}')


def scan_mcap(files: Sequence[Path], topics: Iterable[str] | None = None, *,
               tolerant: bool = False) -> Scan:
    """Scan MCAP files record by record (no index needed); keep messages of ``topics``.

    With the numpy column decoder about 5 times faster than iterating through
    rosbags (4.4 against 23.7 us per message, ``bench/bench_bag.py`` 1b).
    ``tolerant``: stop quietly at a truncated or corrupt record (what a killed
    writer leaves) instead of raising :class:`BagError`;
    ``Scan.complete`` then tells whether every file reached its DataEnd record.
    """
    scan = Scan()
    walker = _Walker(scan, None if topics is None else {fq(t) for t in topics}, tolerant)
    progress = _PROGRESS.get()
    if progress is not None:
        sizes = [f.stat().st_size for f in files]
        total = sum(sizes)
        walker.progress = lambda pos: progress(walker.file_base + pos, total)
    for f in files:
        data = f.read_bytes()
        if data[:8] != MCAP_MAGIC:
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
        walker.file_base += len(data)
        if not ok:
            scan.complete = False
            if not tolerant:
                raise BagError(f'{f}: truncated or corrupt MCAP file (no DataEnd record)')
    scan.joined = len(scan.spaces)
    scan.spaces.append(np.frombuffer(b''.join(walker.payloads), dtype=np.uint8))
    walker.payloads.clear()
    used = {int(s) for locs in scan.msgs.values() for s in np.unique(locs.arrays()[0])}
    for i in range(scan.joined):
        if i not in used:   # a file whose messages all sit in compressed chunks
            scan.spaces[i] = np.zeros(0, dtype=np.uint8)
    return scan


