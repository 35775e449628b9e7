"""Fixed CDR layouts: vectorised packing and unpacking of many messages of one shape.

A message type with fixed sequence lengths and fixed strings has its numeric
fields at fixed offsets, so K messages form a K-row numpy structured array:
:class:`RowPacker` packs whole MCAP Message records that way (the bulk path of
:func:`ftc_ros.bag.writer.write_result`) and :func:`decode_columns` reads a
topic's messages back as per-field columns (the column reader).
"""
from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .common import CDR_LE, MSG_HEADER_SIZE, OP_MESSAGE, BagError
from .types import deserialize, typestore

_PRIM = {'bool': ('u1', 1), 'byte': ('u1', 1), 'char': ('u1', 1), 'octet': ('u1', 1),
         'int8': ('i1', 1), 'uint8': ('u1', 1), 'int16': ('<i2', 2), 'uint16': ('<u2', 2),
         'int32': ('<i4', 4), 'uint32': ('<u4', 4), 'int64': ('<i8', 8), 'uint64': ('<u8', 8),
         'float32': ('<f4', 4), 'float64': ('<f8', 8)}


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) & -size


class Layout:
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


class RowPacker:
    """Pack rows of several MCAP Message records (fixed layouts) with numpy."""

    def __init__(self, records: Sequence[tuple[int, Layout]]):
        """``records``: (channel id, layout) of each Message record in a row."""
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
            items += layout.dtype_items(p, base + MSG_HEADER_SIZE + 4)
            self.parts.append((cid, base))
            self.layouts.append(layout)
            base += MSG_HEADER_SIZE + 4 + layout.size
        self.row_size = base
        self.dtype = _structured(items, base)
        self._row: np.ndarray | None = None

    def _template(self) -> np.ndarray:
        """One row with every constant byte set (record headers, encapsulation, strings)."""
        row = np.zeros(1, dtype=self.dtype)
        enc = np.frombuffer(CDR_LE, dtype=np.uint8)
        for i, layout in enumerate(self.layouts):
            p = f'{i}/'
            row[p + '#op'] = OP_MESSAGE
            row[p + '#len'] = 22 + 4 + layout.size
            row[p + '#cid'] = self.parts[i][0]
            row[p + '#enc'] = enc
            for j, (_, data) in enumerate(layout.blobs):
                row[f'{p}#blob{j}'] = np.frombuffer(data, dtype=np.uint8)
        return row

    def pack(self, times_ns: np.ndarray, columns: Sequence[Mapping[str, Any]],
             out: np.ndarray | None = None) -> np.ndarray:
        """Rows for log times ``times_ns``; ``columns[i]``: field path -> per-row values.

        The constant bytes come from one template row (a byte-wise broadcast copy), so only
        the log times and the given fields are written per row. ``out``: a
        structured array of at least ``len(times_ns)`` rows to fill (reused
        between blocks); the rows are returned.
        """
        m = len(times_ns)
        if self._row is None:
            self._row = self._template()
            self._slots = [[(path, np.dtype(fmt if not shape else (fmt, shape)),
                             self.dtype.fields[f'{i}/{path}'][1])
                            for path, fmt, _, shape in layout.fields]
                           for i, layout in enumerate(self.layouts)]
        arr = np.empty(m, dtype=self.dtype) if out is None or len(out) < m else out[:m]
        dst = arr.view(np.uint8).reshape(m, -1)
        # raw bytes, padding included (a structured assignment would skip the padding)
        dst[:] = self._row.view(np.uint8)
        put = _put_bytes()
        times = _row_bytes(times_ns, np.dtype('<u8'), m)
        for i, slots in enumerate(self._slots):
            base = self.parts[i][1]
            put(dst, times, base + 15)      # log time
            put(dst, times, base + 23)      # publish time
            cols = columns[i]
            for path, dtype, off in slots:
                if path in cols:
                    put(dst, _row_bytes(cols[path], dtype, m), off)
        return arr


def _row_bytes(values: Any, dtype: np.dtype, m: int) -> np.ndarray:
    """``values`` (per row, or one value for all) as an (m, itemsize) uint8 array."""
    a = np.asarray(values)
    if a.dtype != dtype.base or a.shape != (m, *dtype.shape):
        a = np.broadcast_to(np.asarray(values, dtype=dtype.base), (m, *dtype.shape))
    return np.ascontiguousarray(a).reshape(m, -1).view(np.uint8)


_PUT = None


def _put_bytes():
    """The compiled byte copier ``put(dst, src, off)``: ``dst[:, off:off + w] = src`` row by row.

    numpy's structured-field assignment costs ~35 ns per field and row; this
    loop ~14 ns (``bench/bench_bag.py``). Compiled on first use (numba is not
    imported with the bag package: the recorder never packs rows).
    """
    global _PUT
    if _PUT is None:
        from ..core.jit import njit

        @njit
        def put(dst, src, off):  # pragma: no cover - compiled
            m, w = src.shape
            for r in range(m):
                for j in range(w):
                    dst[r, off + j] = src[r, j]
        _PUT = put
    return _PUT


def flatten(msg: Any, msgtype: str, store: Any, prefix: str = '',
            out: dict[str, Any] | None = None) -> dict[str, Any]:
    """Field path -> value of a decoded message (the inverse of :class:`Layout` input)."""
    from rosbags.interfaces import Nodetype
    out = {} if out is None else out
    for name, (kind, detail) in store.fielddefs[msgtype][1]:
        value = getattr(msg, name)
        if kind == Nodetype.NAME:
            flatten(value, detail, store, prefix + name + '.', out)
        else:
            out[prefix + name] = value
    return out


class RawMessages:
    """Serialized messages of one topic: bytes objects, or (buffer, offset, length) triples."""

    def __init__(self, items: Sequence[bytes] | None = None, *,
                 spaces: Sequence[np.ndarray] = (), space: np.ndarray | None = None,
                 offsets: np.ndarray | None = None, lengths: np.ndarray | None = None):
        """Either ``items`` (bytes) or buffers ``spaces`` with per-message space/offset/length."""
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
        """Number of messages."""
        return len(self.lengths)

    def get(self, i: int) -> bytes:
        """Return message i as bytes."""
        if self.items is not None:
            return bytes(self.items[i])
        buf = self.spaces[int(self.space[i])]
        off = int(self.offsets[i])
        return buf[off:off + int(self.lengths[i])].tobytes()

    def subset(self, idx: np.ndarray) -> RawMessages:
        """The messages at positions ``idx`` (in that order)."""
        if self.items is not None:
            return RawMessages([self.items[int(i)] for i in idx])
        return RawMessages(spaces=self.spaces, space=self.space[idx], offsets=self.offsets[idx],
                           lengths=self.lengths[idx])

    def rows(self, size: int) -> np.ndarray:
        """Return all messages (each ``size`` bytes long) as one buffer of n * size bytes."""
        if self.items is not None:
            return np.frombuffer(b''.join(self.items), dtype=np.uint8)
        out = np.empty((len(self), size), dtype=np.uint8)
        cols = np.arange(size, dtype=np.int64)
        gather = _gather_rows()
        for s, buf in enumerate(self.spaces):
            sel = np.nonzero(self.space == s)[0]
            if len(sel) and gather is not None:
                gather(out, buf, self.offsets, sel)
            elif len(sel):
                out[sel] = buf[self.offsets[sel][:, None] + cols]
        return out.reshape(-1)


_GATHER = None


def _gather_rows():
    """The compiled ``gather(out, buf, offsets, sel)``: each message's bytes into its row.

    ``out[i] = buf[offsets[i]:offsets[i] + size]`` for i in ``sel`` (numpy's
    fancy-index gather builds an n x size index array first).

    None with ``FTC_ROS_NO_JIT=1`` (numpy then).
    """
    global _GATHER
    if _GATHER is None:
        import os
        if os.environ.get('FTC_ROS_NO_JIT') == '1':
            return None
        from ..core.jit import njit

        @njit
        def gather(out, buf, offsets, sel):  # pragma: no cover - compiled
            size = out.shape[1]
            for i in sel:
                o = offsets[i]
                for j in range(size):
                    out[i, j] = buf[o + j]
        _GATHER = gather
    return _GATHER


def _filled(n: int, value: Any) -> np.ndarray:
    """An object array of n references to ``value``."""
    one = np.empty(1, dtype=object)
    one[0] = value
    return np.repeat(one, n)


def _as_column(values: list[Any]) -> np.ndarray:
    """One field's values of several messages: an n-row array; object array if ragged or text."""
    if values and not isinstance(values[0], (str, list)):
        try:
            arr = np.array(values)
            if arr.dtype != object:
                return arr
        except ValueError:
            pass
    out = np.empty(len(values), dtype=object)
    for i, v in enumerate(values):
        out[i] = v
    return out


def _decode_group(msgtype: str, raws: RawMessages, store: Any
                  ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns of messages of one size: the fixed layout of the first, else one by one."""
    n = len(raws)
    first = flatten(deserialize(store, raws.get(0), msgtype), msgtype, store)
    consts = {k: v for k, v in first.items() if isinstance(v, (str, list))}
    try:
        layout = Layout(msgtype, first, store)
    except NotImplementedError:   # e.g. a sequence of messages: no fixed layout
        layout = None
    size = int(raws.lengths[0])
    if layout is not None and size >= 4 + layout.size:
        items = [*layout.dtype_items('', 4), ('#enc', ('u1', (2,)), 0)]
        arr = raws.rows(size).view(_structured(items, size))
        ok = bool(np.all(arr['#enc'] == np.frombuffer(CDR_LE[:2], np.uint8)))
        for j, (_, data) in enumerate(layout.blobs):
            ok = ok and bool(np.all(arr[f'#blob{j}'] == np.frombuffer(data, np.uint8)))
        if ok:
            cols = {path: np.array(arr[path]) for path, _, _, _ in layout.fields}
            for path, value in first.items():   # empty sequences: no field in the layout
                if isinstance(value, np.ndarray) and path not in cols:
                    cols[path] = np.zeros((n, 0), dtype=value.dtype)
            for path, value in consts.items():  # strings: the same in every row
                cols[path] = _filled(n, value)
            return cols, consts
    rows = [flatten(deserialize(store, raws.get(i), msgtype), msgtype, store)
            for i in range(n)]
    return {path: _as_column([row[path] for row in rows]) for path in first}, consts


def decode_columns(msgtype: str, raws: RawMessages, store: Any
                   ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Decode many messages of one type into per-field columns (one row per message).

    Messages are grouped by size; a group whose messages all have the fixed
    layout of its first one (same sequence lengths, same strings: checked on
    every row) is decoded with one numpy view, any other message one by one.
    Numeric fields become n-row arrays (``(n,)`` or ``(n, length)``), or object
    arrays of 1-D arrays where sequence lengths vary between messages; string
    fields object arrays. Returns (columns, strings and string lists of the
    first message).
    """
    n = len(raws)
    sizes = raws.lengths
    if n == 0:
        return {}, {}
    if bool(np.all(sizes == sizes[0])):
        return _decode_group(msgtype, raws, store)
    groups = []
    for size in np.unique(sizes):
        idx = np.flatnonzero(sizes == size)
        groups.append((idx, *_decode_group(msgtype, raws.subset(idx), store)))
    consts = next(g[2] for g in groups if g[0][0] == 0)
    cols: dict[str, np.ndarray] = {}
    for path in groups[0][1]:
        parts = [(idx, c[path]) for idx, c, _ in groups if path in c]
        shapes = {c.shape[1:] for _, c in parts if c.dtype != object}
        if len(shapes) == 1 and all(c.dtype != object for _, c in parts):
            out = np.empty((n, *shapes.pop()), dtype=np.result_type(*[c for _, c in parts]))
            for idx, c in parts:
                out[idx] = c
        else:
            out = np.empty(n, dtype=object)
            for idx, c in parts:
                for i, v in zip(idx.tolist(), c, strict=True):
                    out[i] = v
        cols[path] = out
    return cols, consts


def stack_rows(col: np.ndarray, rows: np.ndarray, what: str) -> np.ndarray:
    """``col[rows]`` as a 2-D float array (rows of an object column must share a length)."""
    if col.dtype != object:
        sel = col[rows]
        return np.asarray(sel.reshape(len(sel), -1) if sel.ndim == 1 else sel, dtype=np.float64)
    sel = [np.asarray(v, dtype=np.float64).ravel() for v in col[rows]]
    if not sel:
        return np.zeros((0, 0))
    try:
        return np.stack(sel)
    except ValueError:
        raise BagError(f'{what}: array lengths vary between messages') from None
