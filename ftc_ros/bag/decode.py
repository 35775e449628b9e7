"""Fast CDR decoding to rclpy messages: what a typed take does, in Python.

A typed rclpy subscription converts each message it takes from its C struct into a
Python message: the message class is called (its ``__init__`` builds every default,
a nested Header and Time included) and each field is set through its property: 19-23 us
a message back to back here, against 2.5-5 us for the functions below. In the skeleton
of the five-process graph (``bench/bench_skeleton.py --all``) typed takes cost about
0.1 ms of CPU a message more than raw ones; in the graph itself the gain was smaller,
inside the spread between runs (README, "Benchmarks"). :func:`decoder_for`
instead generates, once per message type, a Python function from the type's
introspection (``SLOT_TYPES``) that reads the CDR bytes a raw take gives with
precompiled ``struct`` formats and ``array.frombytes`` and fills a message made with
``__new__`` slot by slot: the same message rclpy's conversion gives (same field
types: ``array.array`` for numeric sequences, lists for strings, booleans and
messages), without the defaults it throws away.

The bytes are the middleware's: little-endian plain CDR, the 4-byte encapsulation
header, each primitive aligned to its size (at most 8) from the end of that header, no
alignment before the elements of an empty sequence (:mod:`ftc_ros.bag.encode` writes
the same layout). A type with a field this module does not read (fixed-size arrays,
which rclpy gives as numpy arrays; ``char``, ``wchar``, sequences of ``octet``, ``long
double``, ``wstring``; a class whose slots are not rosidl's ``_<field>`` and
``_check_fields``; a big-endian host) gets ``None``. A decoder raises on bytes it
cannot read (a big-endian encapsulation, a short buffer, bad UTF-8);
:func:`decode` falls back to ``deserialize_message`` then.
"""
from __future__ import annotations

import array
import struct
import sys
from typing import Any, Callable, Dict, Optional

from .encode import _nested_class

#: rosidl basic type -> (struct code, size, array.array typecode or None for a list)
_BASIC = {
    'boolean': ('?', 1, None),
    'uint8': ('B', 1, 'B'), 'int8': ('b', 1, 'b'),
    'uint16': ('H', 2, 'H'), 'int16': ('h', 2, 'h'),
    'uint32': ('I', 4, 'I'), 'int32': ('i', 4, 'i'),
    'uint64': ('Q', 8, 'Q'), 'int64': ('q', 8, 'q'),
    'float': ('f', 4, 'f'), 'double': ('d', 8, 'd'),
}

_CACHE: Dict[type, Optional[Callable[[bytes], Any]]] = {}


class Unsupported(TypeError):
    """A field type (or message class) the generated decoders do not read."""


def _check_fields_default(cls: type) -> bool:
    """What a new message of ``cls`` sets ``_check_fields`` to (ROS_PYTHON_CHECK_FIELDS)."""
    return getattr(sys.modules[cls.__module__], 'ros_python_check_fields', '') == '1'


class _Gen:
    """Source of one function ``dec_<n>(b, p) -> (msg, p)`` per message class met."""

    def __init__(self):
        self.funcs: Dict[type, str] = {}
        self.sources: list = []
        self.ns: Dict[str, Any] = {'_unpack': struct.unpack_from, '_array': array.array}

    def func(self, cls: type) -> str:
        if cls in self.funcs:
            return self.funcs[cls]
        from rosidl_parser import definition as d
        fields = list(cls.get_fields_and_field_types())
        slots = set(getattr(cls, '__slots__', ()))
        if slots != {'_' + f for f in fields} | {'_check_fields'}:
            raise Unsupported(f'{cls.__name__}: slots {sorted(slots)}')
        name = f'dec_{len(self.funcs)}'
        self.funcs[cls] = name
        cname = f'C_{name}'
        self.ns[cname] = cls
        self.ns[f'CF_{name}'] = _check_fields_default(cls)
        lines = [f'def {name}(b, p):', f'    m = {cname}.__new__({cname})',
                 f'    m._check_fields = CF_{name}']
        for i, (f, t) in enumerate(zip(fields, cls.SLOT_TYPES)):
            v = f'v{i}'
            lines += ['    ' + s for s in self.value(t, v, d)]
            lines.append(f'    m._{f} = {v}')
        lines.append('    return m, p')
        self.sources.append('\n'.join(lines))
        return name

    def value(self, t, v: str, d) -> list:
        """Lines that read one value of type ``t`` at ``p`` into ``v`` (and move ``p``)."""
        if isinstance(t, d.BasicType):
            if t.typename == 'octet':                # rclpy: a bytes object of length 1
                return [f'{v} = b[4 + p:5 + p]', 'p += 1']
            if t.typename not in _BASIC:
                raise Unsupported(t.typename)
            code, size, _ = _BASIC[t.typename]
            out = [] if size == 1 else [f'p = (p + {size - 1}) & {-size}']
            return out + [f"{v} = _unpack('<{code}', b, 4 + p)[0]", f'p += {size}']
        if isinstance(t, d.AbstractWString):
            raise Unsupported('wstring')
        if isinstance(t, d.AbstractString):
            return ['p = (p + 3) & -4', "n = _unpack('<I', b, 4 + p)[0]", 'p += 4',
                    f"{v} = b[4 + p:3 + p + n].decode() if n else ''", 'p += n']
        if isinstance(t, d.NamespacedType):
            return [f'{v}, p = {self.func(_nested_class(t))}(b, p)']
        if isinstance(t, d.Array) or not isinstance(t, d.AbstractSequence):
            raise Unsupported(f'fixed array {t}')   # rclpy gives numpy arrays for these
        vt = t.value_type
        head = ['p = (p + 3) & -4', "n = _unpack('<I', b, 4 + p)[0]", 'p += 4']
        if isinstance(vt, d.BasicType):
            if vt.typename not in _BASIC:
                raise Unsupported(vt.typename)
            _, size, tc = _BASIC[vt.typename]
            if tc is None:                          # booleans: a list, as rclpy gives
                return head + [f'{v} = [x != 0 for x in b[4 + p:4 + p + n]]', 'p += n']
            align = [] if size == 1 else [f'    p = (p + {size - 1}) & {-size}']
            return head + [f"{v} = _array('{tc}')", 'if n:'] + align + [
                f'    {v}.frombytes(b[4 + p:4 + p + n * {size}])', f'    p += n * {size}']
        if isinstance(vt, d.AbstractWString):
            raise Unsupported('wstring')
        if isinstance(vt, d.AbstractString):
            return head + [f'{v} = []', 'for _ in range(n):',
                           '    p = (p + 3) & -4', "    k = _unpack('<I', b, 4 + p)[0]",
                           '    p += 4',
                           f"    {v}.append(b[4 + p:3 + p + k].decode() if k else '')",
                           '    p += k']
        if isinstance(vt, d.NamespacedType):
            fn = self.func(_nested_class(vt))
            return head + [f'{v} = []', 'for _ in range(n):', f'    e, p = {fn}(b, p)',
                           f'    {v}.append(e)']
        raise Unsupported(f'sequence of {vt}')


def _build(cls: type) -> Callable[[bytes], Any]:
    if sys.byteorder != 'little':
        raise Unsupported('big-endian host')
    g = _Gen()
    top = g.func(cls)
    src = '\n\n'.join(g.sources) + (
        f"\n\ndef decode(b):\n    if b[1] != 1:\n        raise ValueError('not little-endian "
        f"plain CDR')\n    return {top}(b, 0)[0]\n")
    ns = dict(g.ns)
    exec(compile(src, f'<decode {cls.__name__}>', 'exec'), ns)
    fn = ns['decode']
    fn.source = src
    return fn


def decoder_for(msg_class: type) -> Optional[Callable[[bytes], Any]]:
    """Return a cached function ``CDR bytes -> msg`` for ``msg_class``, or None (unsupported)."""
    try:
        return _CACHE[msg_class]
    except KeyError:
        pass
    try:
        fn: Optional[Callable[[bytes], Any]] = _build(msg_class)
    except Unsupported:
        fn = None
    _CACHE[msg_class] = fn
    return fn


def decode(data: bytes, msg_class: type) -> Any:
    """``deserialize_message(data, msg_class)`` through the fast decoder where it can."""
    dec = decoder_for(msg_class)
    if dec is not None:
        try:
            return dec(data)
        except Exception:  # noqa: BLE001 - rclpy's conversion decides (and raises)
            pass
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, msg_class)
