"""The MCAP scanner: a linear walk over MCAP records, noting where each message lies.

No index is needed, so it reads what a killed writer left as well as finished
files (``tolerant``), and it decodes nothing: message payloads stay in the
loaded file (or the joined decompressed chunks) and are handed on as
:class:`~ftc_ros.bag.cdr.RawMessages` to the column reader, the player and
repair.
"""
from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from .cdr import RawMessages
from .common import MCAP_MAGIC, OP_MESSAGE, BagError, fq


class Scan:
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

    def topic(self, topic: str) -> tuple[str, dict[str, str], RawMessages, np.ndarray] | None:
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
        raws = RawMessages(spaces=self.spaces, space=space[order],
                            offsets=np.asarray(off, dtype=np.int64)[order],
                            lengths=np.asarray(ln, dtype=np.int64)[order])
        _, msgtype, meta = self.channels[cids[0]]
        return msgtype, meta, raws, times[order]

    def in_file_order(self) -> tuple[np.ndarray, np.ndarray, RawMessages]:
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
        raws = RawMessages(spaces=self.spaces, space=space_a[order],
                            offsets=np.asarray(off, dtype=np.int64)[order],
                            lengths=np.asarray(ln, dtype=np.int64)[order])
        return (np.asarray(cid, dtype=np.int64)[order], np.asarray(tm, dtype=np.uint64)[order],
                raws)

    def publish_time(self, raws: RawMessages, i: int) -> int:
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

    def __init__(self, scan: Scan, want: set[str] | None, tolerant: bool):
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
            if op == OP_MESSAGE:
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


