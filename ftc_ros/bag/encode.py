"""Fast CDR encoding of rclpy messages: what ``serialize_message`` does, in Python.

``rclpy.serialization.serialize_message`` converts a Python message to its C
struct and then to CDR (27-43 us a message here). :func:`encoder_for` instead
generates, once per message type, a Python function from the type's
introspection (``SLOT_TYPES``) that packs the fields with precompiled
``struct.Struct`` objects and hands numeric sequences over as buffers (no
per-element loop).

The bytes are the ones the middleware carries (what a raw subscription in another
process takes): little-endian plain CDR as rmw_fastrtps writes it, a 4-byte
encapsulation header ``00 01 00 00``, each primitive aligned to its size (at most
8) counted from the end of that header, no alignment before the elements of an
empty sequence, no padding at the end. Padding bytes are zero. Two differences
from ``serialize_message``'s buffer, neither seen by a reader: rmw_serialize
leaves padding bytes uninitialised (heap garbage), and it reports the buffer
length its size estimate gave, which counts an alignment before every empty
sequence of 8-byte elements, so its buffer has up to 4 trailing bytes of garbage
per such sequence; the bytes here stop at the end of the data, as on the wire.

A type that holds something not handled here (``char``/``wchar``, ``long double``,
``wstring``; a big-endian host) gets ``None`` from :func:`encoder_for`: the caller
uses ``serialize_message``. An encoder raises (``struct.error``, ``OverflowError``,
``ValueError``, ...) on a value it cannot pack; a caller falls back then too
(:func:`serialize`).
"""
from __future__ import annotations

import array
import importlib
import struct
import sys
from typing import Any, Callable, Dict, List, Optional, Tuple

#: rosidl basic type -> (struct code, size, array.array typecode or None)
_BASIC = {
    'boolean': ('?', 1, None), 'octet': ('c', 1, None),
    'uint8': ('B', 1, 'B'), 'int8': ('b', 1, 'b'),
    'uint16': ('H', 2, 'H'), 'int16': ('h', 2, 'h'),
    'uint32': ('I', 4, 'I'), 'int32': ('i', 4, 'i'),
    'uint64': ('Q', 8, 'Q'), 'int64': ('q', 8, 'q'),
    'float': ('f', 4, 'f'), 'double': ('d', 8, 'd'),
}
_NP_DTYPE = {'uint8': 'u1', 'int8': 'i1', 'uint16': '<u2', 'int16': '<i2', 'uint32': '<u4',
             'int32': '<i4', 'uint64': '<u8', 'int64': '<i8', 'float': '<f4', 'double': '<f8'}

#: zero padding of each length 0..7
_Z = tuple(b'\0' * i for i in range(8))

#: a string element of a sequence, from a 4-aligned offset: NUL and the padding that
#: aligns the next element, by the encoded length mod 4; and that padding alone
_NULPAD = tuple(b'\0' * (1 + (-(n + 1) & 3)) for n in range(4))
_PADLEN = tuple(-(n + 1) & 3 for n in range(4))

_U32 = struct.Struct('<I').pack

#: encoded string sequences (the elements, after the length) by their contents: the
#: names of a run's actuators, joints, estimate groups are the same in every message
_STRSEQ: Dict[tuple, bytes] = {}
_STRSEQ_MAX = 4096


def _strseq(t: tuple) -> bytes:
    """Encode the elements of a string sequence ``t`` (from a 4-aligned offset).

    Each one is its length, its bytes, NUL and the padding to 4, less the last
    one's padding.
    """
    if '\0' in ''.join(t):
        raise ValueError('NUL in a string of a sequence')   # rclpy would cut it there
    es = [s.encode() for s in t]
    b = b''.join([_U32(len(e) + 1) + e + _NULPAD[len(e) & 3] for e in es])
    if es:
        b = b[:len(b) - _PADLEN[len(es[-1]) & 3]]
    if len(_STRSEQ) >= _STRSEQ_MAX:
        _STRSEQ.clear()
    _STRSEQ[t] = b
    return b


_CACHE: Dict[type, Optional[Callable[[Any], bytes]]] = {}


class Unsupported(TypeError):
    """The message type holds a field this module does not encode."""


def _layout(items: List[Tuple[str, int]], start: int, tail: int = 1) -> Tuple[str, int]:
    """Return the struct format and size of a run of primitives at body offset ``start``.

    The run is padded at its end to a multiple of ``tail``.
    """
    fmt = []
    p = start
    for code, size in items + [('', tail)]:
        if code == 'x':          # a string's NUL terminator
            fmt.append('x')
            p += 1
            continue
        pad = -p & (size - 1)
        if pad:
            fmt.append('%dx' % pad)
        if not code:
            p += pad
            break
        fmt.append(code)
        p += pad + size
    return '<' + ''.join(fmt), p - start


def _nested_class(t) -> type:
    mod = importlib.import_module('.'.join(t.namespaces))
    return getattr(mod, t.name)


class _Gen:
    """Emits the source of one message type's encoder."""

    def __init__(self):
        self.lines: List[str] = []
        self.ns: Dict[str, Any] = {'_Z': _Z, '_array': array.array, '_strseq': _strseq,
                                   '_strseq_get': _STRSEQ.get}
        self.const: Optional[int] = 0     # body offset when known statically, else None (in p)
        self.chunk: List[Tuple[str, int, Optional[str]]] = []
        self.depth = 1
        self.n = 0

    # -- helpers -------------------------------------------------------------------
    def emit(self, line: str) -> None:
        self.lines.append('    ' * self.depth + line)

    def tmp(self, stem: str = 'v') -> str:
        self.n += 1
        return '%s%d' % (stem, self.n)

    def obj(self, value: Any, stem: str = 'K') -> str:
        name = self.tmp('_' + stem)
        self.ns[name] = value
        return name

    def prim(self, code: str, size: int, expr: Optional[str]) -> None:
        self.chunk.append((code, size, expr))

    def flush(self, align8_if: Optional[str] = None) -> None:
        """Emit the pending run of primitives as one struct.pack.

        Where the expression ``align8_if`` is true, the padding to a multiple of 8
        follows.
        """
        chunk, self.chunk = self.chunk, []
        if not chunk:
            return
        items = [(c, s) for c, s, _ in chunk]
        args = ', '.join(e for c, _, e in chunk if c != 'x')
        if all(c == 'x' for c, _, _ in chunk) and align8_if is None:   # NULs only
            self.emit('a(%s)' % self.obj(b'\0' * len(chunk), 'B'))
            if self.const is not None:
                self.const += len(chunk)
            else:
                self.emit('p += %d' % len(chunk))
            return
        if align8_if is not None:
            if self.const is not None:
                self.emit('p = %d' % self.const)
                self.const = None
            variants = [_layout(items, r, 8 if k else 1) for k in (0, 1) for r in range(8)]
            packs = self.obj(tuple(struct.Struct(f).pack for f, _ in variants), 'SV')
            sizes = self.obj(tuple(s for _, s in variants), 'SZ')
            self.emit('r = (p & 7) | 8 if %s else p & 7' % align8_if)
            self.emit('a(%s[r](%s))' % (packs, args))
            self.emit('p += %s[r]' % sizes)
            return
        if self.const is not None:
            fmt, size = _layout(items, self.const)
            pack = self.obj(struct.Struct(fmt).pack, 'S')
            self.emit('a(%s(%s))' % (pack, args))
            self.const += size
            return
        variants = [_layout(items, r) for r in range(8)]
        if len(set(variants)) == 1:
            fmt, size = variants[0]
            pack = self.obj(struct.Struct(fmt).pack, 'S')
            self.emit('a(%s(%s))' % (pack, args))
            self.emit('p += %d' % size)
            return
        packs = self.obj(tuple(struct.Struct(f).pack for f, _ in variants), 'SV')
        sizes = self.obj(tuple(s for _, s in variants), 'SZ')
        self.emit('r = p & 7')
        self.emit('a(%s[r](%s))' % (packs, args))
        self.emit('p += %s[r]' % sizes)

    def dynamic(self) -> None:
        """Flush and keep the offset in the runtime variable ``p`` from here on."""
        self.flush()
        if self.const is not None:
            self.emit('p = %d' % self.const)
            self.const = None

    def data(self, expr: str, align: int, size: Optional[str],
             fixed: Optional[int] = None) -> None:
        """Append a bytes-like ``expr`` of ``size`` bytes aligned to ``align``.

        ``fixed`` is its size when known statically.
        """
        self.flush()
        if self.const is not None and fixed is not None:
            pad = -self.const & (align - 1)
            if pad:
                self.emit('a(_Z[%d])' % pad)
            self.emit('a(%s)' % expr)
            self.const += pad + fixed
            return
        self.dynamic()
        if align > 1:
            self.emit('q = -p & %d' % (align - 1))
            self.emit('a(_Z[q])')
            self.emit('a(%s)' % expr)
            self.emit('p += q + %s' % size)
        else:
            self.emit('a(%s)' % expr)
            self.emit('p += %s' % size)

    def loop(self, var: str, seq: str) -> None:
        self.dynamic()
        self.emit('for %s in %s:' % (var, seq))
        self.depth += 1

    def end_loop(self) -> None:
        self.flush()
        self.depth -= 1

    # -- fields --------------------------------------------------------------------
    def message(self, cls: type, expr: str) -> None:
        from rosidl_parser import definition as d
        if sys.byteorder != 'little':
            raise Unsupported('big-endian host')
        slots = [s for s in cls.__slots__ if s != '_check_fields']
        types = cls.SLOT_TYPES
        if len(slots) != len(types):
            raise Unsupported('%s: slots and SLOT_TYPES differ' % cls.__name__)
        for slot, t in zip(slots, types):
            self.field(t, '%s.%s' % (expr, slot), d)
        if not types:           # the C struct's structure_needs_at_least_one_member
            self.prim('B', 1, '0')

    def string(self, expr: str) -> None:
        v = self.tmp('s')
        self.emit('%s = %s.encode()' % (v, expr))
        # rclpy copies a str into the C struct as a NUL-terminated string
        self.emit("if b'\\0' in %s: %s = %s[:%s.index(b'\\0')]" % (v, v, v, v))
        self.prim('I', 4, 'len(%s) + 1' % v)
        self.data(v, 1, 'len(%s)' % v)
        self.prim('x', 1, None)

    def field(self, t, expr: str, d) -> None:
        if isinstance(t, d.BasicType):
            if t.typename not in _BASIC:
                raise Unsupported(t.typename)
            code, size, _ = _BASIC[t.typename]
            self.prim(code, size, expr)
        elif isinstance(t, d.AbstractWString):
            raise Unsupported('wstring')
        elif isinstance(t, d.AbstractString):
            self.string(expr)
        elif isinstance(t, d.NamespacedType):
            v = self.tmp('m')
            self.emit('%s = %s' % (v, expr))
            self.message(_nested_class(t), v)
        elif isinstance(t, d.AbstractNestedType):        # sequences and arrays
            self.nested(t, expr, d)
        else:
            raise Unsupported(repr(t))

    @staticmethod
    def _strings_only(t, d) -> bool:
        types = _nested_class(t).SLOT_TYPES
        return bool(types) and all(isinstance(x, d.AbstractString)
                                   and not isinstance(x, d.AbstractWString) for x in types)

    def nested(self, t, expr: str, d) -> None:
        vt = t.value_type
        fixed = t.size if isinstance(t, d.Array) else None
        v = self.tmp()
        self.emit('%s = %s' % (v, expr))
        numeric = (isinstance(vt, d.BasicType) and fixed is None
                   and _BASIC.get(vt.typename, (0, 0, None))[2] is not None)
        if numeric:
            tc = _BASIC[vt.typename][2]
            self.emit("if %s.__class__ is not _array or %s.typecode != '%s': "
                      "%s = _array('%s', %s)" % (v, v, tc, v, tc, v))
        if fixed is None:
            self.prim('I', 4, 'len(%s)' % v)
        if isinstance(vt, d.BasicType):
            if vt.typename not in _BASIC:
                raise Unsupported(vt.typename)
            code, size, tc = _BASIC[vt.typename]
            if vt.typename == 'boolean':
                b = self.tmp('b')
                self.emit('%s = bytes(map(bool, %s))' % (b, v))
                self.data(b, 1, 'len(%s)' % b, fixed)
            elif vt.typename == 'octet':
                b = self.tmp('b')
                self.emit('%s = %s if %s.__class__ is bytes else b"".join(%s)' % (b, v, v, v))
                self.emit('if len(%s) != len(%s): raise ValueError("octet elements must be '
                          'bytes of length 1")' % (b, v))
                self.data(b, 1, 'len(%s)' % b, fixed)
            elif fixed is not None:                    # numpy array
                import numpy
                dt = self.obj(numpy.dtype(_NP_DTYPE[vt.typename]), 'DT')
                asarray = self.obj(numpy.ascontiguousarray, 'NP')
                b = self.tmp('b')
                self.emit('%s = %s(%s, %s).tobytes()' % (b, asarray, v, dt))
                self.emit('if len(%s) != %d: raise ValueError("array size")' % (b, size * fixed))
                self.data(b, size, str(size * fixed), size * fixed)
            else:                                      # array.array
                if size == 8:                          # no alignment when empty
                    self.flush(align8_if=v)
                    self.emit('if %s:' % v)
                    self.depth += 1
                    self.data(v, 1, 'len(%s) * 8' % v)
                    self.depth -= 1
                else:
                    self.data(v, size, 'len(%s) * %d' % (v, size) if size > 1 else 'len(%s)' % v)
            return
        if fixed is not None:
            self.emit('if len(%s) != %d: raise ValueError("array size")' % (v, fixed))
        elif isinstance(vt, d.AbstractString) and not isinstance(vt, d.AbstractWString):
            # the elements start 4-aligned, after the length (_strseq)
            t, b = self.tmp('t'), self.tmp('b')
            self.emit('%s = tuple(%s)' % (t, v))
            self.emit('%s = _strseq_get(%s)' % (b, t))
            self.emit('if %s is None: %s = _strseq(%s)' % (b, b, t))
            self.data(b, 1, 'len(%s)' % b)
            return
        elif isinstance(vt, d.NamespacedType) and self._strings_only(vt, d):
            # a sequence of messages of strings only (KeyValue): a string sequence
            fields = [s for s in _nested_class(vt).__slots__ if s != '_check_fields']
            t, b, e = self.tmp('t'), self.tmp('b'), self.tmp('e')
            self.emit('%s = tuple([x for %s in %s for x in (%s)])'
                      % (t, e, v, ''.join('%s.%s, ' % (e, f) for f in fields)))
            self.emit('%s = _strseq_get(%s)' % (b, t))
            self.emit('if %s is None: %s = _strseq(%s)' % (b, b, t))
            self.data(b, 1, 'len(%s)' % b)
            return
        e = self.tmp('e')
        self.loop(e, v)
        if isinstance(vt, d.AbstractWString):
            raise Unsupported('wstring')
        if isinstance(vt, d.AbstractString):
            self.string(e)
        elif isinstance(vt, d.NamespacedType):
            self.message(_nested_class(vt), e)
        else:
            raise Unsupported(repr(vt))
        self.end_loop()


def _build(cls: type) -> Callable[[Any], bytes]:
    g = _Gen()
    g.prim('H', 2, '256')        # encapsulation header 00 01 00 00 (CDR_LE, no options),
    g.prim('H', 2, '0')          # packed with the first fields
    g.const = -4                 # ... so that the body starts at offset 0
    g.message(cls, 'm')
    g.flush()
    while g.lines and g.lines[-1].startswith('    p '):     # no offset needed after the end
        g.lines.pop()
    body = '\n'.join(g.lines)
    src = ('def encode(m):\n    parts = []\n    a = parts.append\n%s\n'
           "    return b''.join(parts)\n" % body)
    ns = dict(g.ns)
    exec(compile(src, '<encode %s>' % cls.__name__, 'exec'), ns)
    fn = ns['encode']
    fn.source = src
    return fn


def encoder_for(msg_class: type) -> Optional[Callable[[Any], bytes]]:
    """Return a cached function ``msg -> CDR bytes`` for ``msg_class``, or None.

    None: the type holds a field type this module does not encode (use
    ``serialize_message`` then).
    """
    try:
        return _CACHE[msg_class]
    except KeyError:
        pass
    try:
        fn: Optional[Callable[[Any], bytes]] = _build(msg_class)
    except Unsupported:
        fn = None
    _CACHE[msg_class] = fn
    return fn


def serialize(msg: Any) -> bytes:
    """``serialize_message(msg)`` through the fast encoder where it can."""
    enc = encoder_for(type(msg))
    if enc is not None:
        try:
            return enc(msg)
        except Exception:
            pass
    from rclpy.serialization import serialize_message
    return serialize_message(msg)
