"""ROS 2 params files: a loader that agrees with rcl, and a small schema validator.

Every ftc_ros node reads its parameters with ``--ros-args --params-file FILE``
and the offline engine reads the very same file. The file is parsed for the
nodes by rcl's C parser (``rcl_yaml_param_parser``), not by PyYAML, so this
module reads it the way rcl does; otherwise a scenario could pass an offline
run and then fail, or worse, type differently, when the nodes load it. It
uses PyYAML only to build the YAML node tree (PyYAML's own typing is wrong for
this: it reads ``1e-3`` as a string and ``yes`` as a bool) and types every
scalar with rcl's rules (``rcl_yaml_param_parser/src/parse.c``, ``get_value``):

* quoted (``'...'``, ``"..."``) or ``!!str`` scalars are strings; other tags
  (``!!float 1``) are ignored, as rcl ignores them;
* ``Y y yes Yes YES true True TRUE on On ON`` are true and ``N n no No NO
  false False FALSE off Off OFF`` false;
* then C ``strtoll(text, 0)``: ``1``, ``-7``, ``0x1F`` (hex) and ``010``
  (octal, 8!) are integers; beyond int64 it falls through to a double;
* then C ``strtod``: ``1.0``, ``1e-3``, ``1E5``, ``.5``, ``-2.``, ``08``,
  ``0x1p3``, ``inf``, ``nan`` and YAML's ``.inf`` / ``-.inf`` / ``.nan`` are
  doubles; a value that overflows or underflows (``1e999``, ``1e-310``) makes
  strtod report ERANGE and stays a string;
* anything else is a string (``1_000``, ``1e``, ``~``).

Structure, as rcl and rclpy accept it:

* the top level maps node names to ``{ros__parameters: {...}}``; node-name
  levels may nest (``/ns: {node: {ros__parameters: ...}}`` is ``/ns/node``);
  names are ``/**``, ``/*``, ``node``, ``/ns/node``, ``/**/node``, ``/ns/*``
  (``*`` is one name token, ``**`` any number of them);
* nested mappings under ``ros__parameters`` flatten to dotted names
  (``plant: {a_d: [...]}`` is ``plant.a_d``);
* values are bool, int, float, string, or a non-empty list of one of those
  types.

Rejected, each with a :class:`ParamsError` naming the file, the key, what was
expected and what was found: nested lists, lists of mappings, empty lists and
empty mappings (rcl leaves the parameter unset and the node refuses it), lists
mixing types (``[1, 2.0]``: rcl refuses it), aliases, collections nested more
than :data:`MAX_DEPTH` levels deep, empty values, and node names that rmw refuses.
Stricter than rcl, because rcl's reading is surely not
what was meant: ``~`` / ``null`` (rcl makes them the string ``'null'``; quote
them if a string is meant), a parameter set twice in one node section (rcl
keeps the type of the first and the value of the last), keys that look like
numbers or booleans (``1:``, ``true:``; quote them), nested lists rcl would
silently flatten (``[[1.0, 2.0]]``), lists of mappings rcl would turn into a
dotted list (``a: [{x: 1}]`` is ``a.x: [1]`` to rcl), and a node mapping that
holds anything besides ``ros__parameters``.

Which node sections a node receives (:meth:`ParamsFile.params_for`) follows
rclpy (Kilted): every section whose name, as a pattern, matches the node's
fully qualified name, applied in the order the sections first appear in the
file, so a later section overrides an earlier one whether or not it is a
wildcard.

:func:`validate` then checks a flat parameter dict against a declarative
schema (:class:`Field`) as strictly as a node declaring typed parameters would:
a double parameter does not take an integer, so ``1`` where a float is
expected is an error with the hint to write ``1.0``. :func:`apply_overrides`
applies command-line ``KEY=VALUE`` overrides (there an integer is promoted
for a float field, for convenience). :func:`to_params_yaml` writes a flat dict
back as a params file that this loader, and rcl, read back to the same values.

This module imports neither rclpy nor numpy.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import re
from collections.abc import Callable, Iterable
from decimal import Decimal
from fractions import Fraction
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.events import AliasEvent
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode
from yaml.parser import Parser
from yaml.reader import Reader, ReaderError
from yaml.resolver import BaseResolver
from yaml.scanner import Scanner

PARAMS_KEY = 'ros__parameters'
WILDCARD = '/**'

Scalar = bool | int | float | str
Value = Scalar | list[bool] | list[int] | list[float] | list[str]

KINDS = ('float', 'int', 'bool', 'str', 'float[]', 'int[]', 'bool[]', 'str[]')

_STR_TAG = 'tag:yaml.org,2002:str'
_IMPLICIT_TAG = 'tag:ftc_ros:implicit'
_INT64_MIN, _INT64_MAX = -(2 ** 63), 2 ** 63 - 1
_TRUE = frozenset(['Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'])
_FALSE = frozenset(['N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF'])
# YAML 1.1 booleans (PyYAML and most YAML tools) that are not single letters:
# as a plain key they are most likely not meant as a name.
_BOOL_WORDS = frozenset(w for w in _TRUE | _FALSE if len(w) > 1)
_NULLS = frozenset(('~', 'null', 'Null', 'NULL'))
_SPECIAL_FLOATS = {
    '.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan,
    '.inf': math.inf, '.Inf': math.inf, '.INF': math.inf,
    '+.inf': math.inf, '+.Inf': math.inf, '+.INF': math.inf,
    '-.inf': -math.inf, '-.Inf': -math.inf, '-.INF': -math.inf,
}
_WS = r'[ \t\n\v\f\r]*'  # C isspace()
_INT_RE = re.compile(_WS + r'([+-]?)(?:0[xX]([0-9a-fA-F]+)|(0[0-7]*)|([1-9][0-9]*))')
_DEC_RE = re.compile(_WS + r'([+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)')
_HEX_RE = re.compile(
    _WS + r'([+-]?)0[xX]([0-9a-fA-F]*)\.?([0-9a-fA-F]*)(?:[pP]([+-]?[0-9]+))?')
_HEX_OK_RE = re.compile(
    _WS + r'[+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?[0-9]+)?')
_INFNAN_RE = re.compile(_WS + r'([+-]?)(?:(inf(?:inity)?)|nan(?:\([0-9A-Za-z_]*\))?)',
                        re.IGNORECASE)
_NAME_TOKEN_RE = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_PLAIN_STR_RE = re.compile(r'[A-Za-z_][A-Za-z0-9_.\-]*')
_FLOAT_MIN_NORMAL = 2.2250738585072014e-308
_TYPE_NAMES = {bool: 'bool', int: 'integer', float: 'double', str: 'string'}


class _Missing:
    """Stands for a value that is not there (shown as ``<missing>``)."""

    def __repr__(self) -> str:
        return '<missing>'


MISSING = _Missing()


class ParamsError(ValueError):
    """A params file, override or parameter dict that is refused.

    ``file``: the file (or ``--set``, ``<memory>``); ``key``: the dotted
    parameter name, or a location such as ``<top level>``; ``expected``: what
    would have been accepted; ``found``: what was there (:data:`MISSING` when
    nothing was); ``line``: the 1-based line in the file where known, else None.
    """

    def __init__(self, file: str, key: str, expected: str, found: Any,
                 line: int | None = None) -> None:
        """Record the parts; the message is ``file: key: expected ..., found ...``."""
        self.file = str(file)
        self.key = str(key)
        self.expected = expected
        self.found = found
        self.line = line
        super().__init__(f'{self.file}: {self.key}: expected {expected}, found {found!r}')

    def __reduce__(self):
        """Pickle with all the parts (for multiprocessing)."""
        return (type(self), (self.file, self.key, self.expected, self.found, self.line))


# --------------------------------------------------------------------------
# scalars, typed as rcl_yaml_param_parser types them


def _strtoll(text: str) -> int | None:
    """C ``strtoll(text, &end, 0)`` consuming all of ``text`` without ERANGE, else None."""
    m = _INT_RE.fullmatch(text)
    if m is None:
        return None
    sign, hexd, octd, decd = m.groups()
    if decd is not None and len(decd) > 19:
        return None  # beyond int64 (and past Python's int() digit limit for long ones)
    if hexd is not None:
        v = int(hexd, 16)
    elif octd is not None:
        v = int(octd, 8)
    else:
        v = int(decd, 10)
    if sign == '-':
        v = -v
    return v if _INT64_MIN <= v <= _INT64_MAX else None


def _inexact_tiny(exact: Fraction, result: float) -> bool:
    """Tell whether glibc's strtod sets ERANGE for underflow: a tiny, inexact result."""
    if exact == 0:
        return False
    if result != 0.0 and abs(result) >= _FLOAT_MIN_NORMAL:
        return False
    return Fraction(result) != exact


def _strtod(text: str) -> float | None:
    """C (glibc) ``strtod`` consuming all of ``text`` without ERANGE, else None."""
    m = _DEC_RE.fullmatch(text)
    if m is not None:
        s = m.group(1)
        v = float(s)
        if math.isinf(v):
            return None  # overflow: ERANGE
        if v == 0.0 or abs(v) < _FLOAT_MIN_NORMAL:
            digits = re.split('[eE]', s.lstrip('+-'))[0].replace('.', '')
            if digits.strip('0') and (v == 0.0 or _inexact_tiny(Fraction(Decimal(s)), v)):
                return None  # underflow: ERANGE
        return v
    if _HEX_OK_RE.fullmatch(text):
        sign, ip, fp, exp = _HEX_RE.fullmatch(text).groups()
        s = text.strip(' \t\n\v\f\r')
        try:
            v = float.fromhex(s)
        except OverflowError:
            return None
        if v == 0.0 or abs(v) < _FLOAT_MIN_NORMAL:
            mant = int((ip or '') + (fp or ''), 16)
            if mant:
                if v == 0.0:
                    return None  # underflow to zero: ERANGE
                exact = Fraction(mant) * Fraction(2) ** (int(exp or 0) - 4 * len(fp or ''))
                if _inexact_tiny(-exact if sign == '-' else exact, v):
                    return None  # inexact subnormal: ERANGE
        return v
    m = _INFNAN_RE.fullmatch(text)
    if m is not None:
        sign, inf = m.groups()
        if inf is None:
            return math.nan
        return -math.inf if sign == '-' else math.inf
    return None


def rcl_scalar(text: str, quoted: bool = False, str_tag: bool = False) -> Scalar:
    """Type one scalar as rcl does: bool, then int64, then double, else string.

    ``quoted``: the scalar was single- or double-quoted; ``str_tag``: it carried
    ``!!str``. Either makes it a string. Example: ``rcl_scalar('1e-3')`` is
    ``0.001`` (PyYAML would say ``'1e-3'``), ``rcl_scalar('010')`` is ``8``.
    """
    if quoted or str_tag:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    i = _strtoll(text)
    if i is not None:
        return i
    if text in _SPECIAL_FLOATS:
        return _SPECIAL_FLOATS[text]
    f = _strtod(text)
    if f is not None:
        return f
    return text


def _describe_type(v: Any) -> str:
    return _TYPE_NAMES.get(type(v), type(v).__name__)


# --------------------------------------------------------------------------
# the YAML node tree (PyYAML composer, no implicit typing)


class _AliasFound(Exception):
    def __init__(self, mark) -> None:
        super().__init__('alias')
        self.mark = mark


class _Resolver(BaseResolver):
    """Leaves untagged nodes marked as such; typing is done by :func:`rcl_scalar`."""

    def resolve(self, kind, value, implicit):
        return _IMPLICIT_TAG


class _TooDeep(Exception):
    def __init__(self, mark) -> None:
        super().__init__('too deep')
        self.mark = mark


#: the deepest nesting of YAML collections the loader takes (PyYAML's composer recurses:
#: deeper input would end in a RecursionError; a params file is a few levels deep)
MAX_DEPTH = 100


class _Composer(Composer):
    _depth = 0

    def compose_node(self, parent, index):
        if self.check_event(AliasEvent):
            raise _AliasFound(self.peek_event().start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _TooDeep(self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


class _Loader(Reader, Scanner, Parser, _Composer, _Resolver):
    def __init__(self, stream: str) -> None:
        Reader.__init__(self, stream)
        Scanner.__init__(self)
        Parser.__init__(self)
        Composer.__init__(self)
        _Resolver.__init__(self)


def _compose_all(text: str, file: str) -> list[Node]:
    try:
        loader = _Loader(text)
    except ReaderError as exc:  # a character YAML does not allow
        line = text.count('\n', 0, exc.position) + 1
        raise ParamsError(file, f'<line {line}>', 'valid YAML', str(exc), line) from None
    try:
        docs = []
        while loader.check_node():
            docs.append(loader.get_node())
        return docs
    except _AliasFound as exc:
        line = exc.mark.line + 1
        raise ParamsError(file, f'<line {line}>', 'no YAML aliases (rcl refuses them)',
                          '*alias', line) from None
    except _TooDeep as exc:
        line = exc.mark.line + 1
        raise ParamsError(file, f'<line {line}>', f'YAML nested at most {MAX_DEPTH} levels '
                          f'deep', 'deeper nesting', line) from None
    except RecursionError:
        line = loader.line + 1
        raise ParamsError(file, f'<line {line}>', 'YAML nested less deeply',
                          'nesting beyond the recursion limit', line) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        where = f'<line {line}>' if line else '<yaml>'
        raise ParamsError(file, where, 'valid YAML', exc.problem or str(exc), line) from None
    except yaml.YAMLError as exc:
        raise ParamsError(file, '<yaml>', 'valid YAML', str(exc)) from None
    finally:
        loader.dispose()


def _line(node: Node) -> int:
    return node.start_mark.line + 1


def _is_quoted(node: ScalarNode) -> bool:
    return node.style in ("'", '"')


def _plain(node: Node) -> Any:
    """Render a node as Python values, for error messages."""
    if isinstance(node, ScalarNode):
        return _typed(node)
    if isinstance(node, SequenceNode):
        return [_plain(n) for n in node.value]
    return {_plain(k): _plain(v) for k, v in node.value}


def _typed(node: ScalarNode) -> Scalar:
    return rcl_scalar(node.value, _is_quoted(node), node.tag == _STR_TAG)


def _scalar_value(node: ScalarNode, file: str, key: str) -> Scalar:
    """Type a parameter value (or list element), refusing empty and null values."""
    text = node.value
    if text == '' and not _is_quoted(node):
        raise ParamsError(file, key, "a value (for an empty string write '')", MISSING,
                          _line(node))
    if text in _NULLS and node.style is None and node.tag != _STR_TAG:
        raise ParamsError(file, key, f'a value; rcl reads {text} as the string {text!r} '
                          '(quote it if that string is meant)', text, _line(node))
    return _typed(node)


def _list_value(node: SequenceNode, file: str, key: str, mixed: bool = False) -> list:
    if not node.value:
        raise ParamsError(file, key, 'a non-empty list (rcl cannot type an empty list and '
                          'the node refuses the parameter)', [], _line(node))
    out = []
    for item in node.value:
        if isinstance(item, SequenceNode):
            raise ParamsError(file, key, 'a flat list of scalars (no nested lists: write a '
                              'matrix as a flat row-major list with its sizes)',
                              _plain(node), _line(item))
        if isinstance(item, MappingNode):
            raise ParamsError(file, key, 'a flat list of scalars (no lists of mappings: use '
                              'parallel lists)', _plain(node), _line(item))
        out.append(_scalar_value(item, file, key))
    if not mixed:
        types = [type(v) for v in out]
        if any(t is not types[0] for t in types):
            names = sorted({_describe_type(v) for v in out})
            hint = ''
            if set(types) == {int, float}:
                bad = next(v for v in out if type(v) is int)
                hint = f'; write {float(bad)!r} instead of {bad}'
            raise ParamsError(file, key, f'a list whose elements all have one type (rcl '
                              f'refuses a mix of {" and ".join(names)}{hint})', out,
                              _line(node))
    return out


# --------------------------------------------------------------------------
# the file structure


def _check_node_name(name: str, file: str, line: int) -> None:
    """Refuse a node name that rcl (rmw_validate_node_name/_namespace) refuses."""
    if name in ('/**', '/*'):
        return
    body = name.removeprefix('/')
    tokens = body.split('/')
    for i, tok in enumerate(tokens):
        last = i == len(tokens) - 1
        ok = tok in ('*', '**') or (_NAME_TOKEN_RE.fullmatch(tok) is not None
                                    and (not last or len(tok) <= 255))
        if not ok:
            what = 'node name' if last else 'namespace'
            raise ParamsError(file, f'<node {name}>', f'a valid {what} token (letters, digits '
                              f'and _, not starting with a digit; or * or **)', tok, line)


def _check_key(knode: Node, file: str, where: str) -> str:
    if not isinstance(knode, ScalarNode):
        raise ParamsError(file, where, 'a string key (rcl refuses sequences or mappings as '
                          'keys)', _plain(knode), _line(knode))
    text = knode.value
    if text == '':
        raise ParamsError(file, where, 'a non-empty key', text, _line(knode))
    return text


def _check_param_key(knode: Node, file: str, prefix: str) -> str:
    where = prefix or '<ros__parameters>'
    text = _check_key(knode, file, where)
    plain = knode.style is None and knode.tag != _STR_TAG
    if plain and (type(rcl_scalar(text)) in (int, float) or text in _BOOL_WORDS
                  or text in _NULLS):
        name = f'{prefix}.{text}' if prefix else text
        raise ParamsError(file, name, 'a parameter name, not a key that reads as a number, '
                          f"bool or null (quote it, '{text}', if it is meant)", text,
                          _line(knode))
    return text


def _flatten(mnode: MappingNode, prefix: str, out: dict[str, Value], lines: dict[str, int],
             file: str) -> None:
    for knode, vnode in mnode.value:
        k = _check_param_key(knode, file, prefix)
        key = f'{prefix}.{k}' if prefix else k
        if isinstance(vnode, MappingNode):
            if not vnode.value:
                raise ParamsError(file, key, 'a value or a non-empty mapping (rcl leaves the '
                                  'parameter unset and the node refuses it)', {},
                                  _line(vnode))
            _flatten(vnode, key, out, lines, file)
            continue
        if key in out:
            raise ParamsError(file, key, f'each parameter once per node section (first set '
                              f'on line {lines[key]}; rcl would keep the first type and the '
                              f'last value)', _plain(vnode), _line(knode))
        if isinstance(vnode, SequenceNode):
            out[key] = _list_value(vnode, file, key)
        else:
            out[key] = _scalar_value(vnode, file, key)
        lines[key] = _line(knode)


def _node_level(mnode: Node, name: str, nodes: dict[str, dict[str, Value]],
                lines: dict[str, dict[str, int]], file: str, line: int) -> None:
    where = f'<node {name}>'
    if not isinstance(mnode, MappingNode) or not mnode.value:
        raise ParamsError(file, where, f'a mapping holding {PARAMS_KEY}: (or nested node '
                          f'names)', _plain(mnode), _line(mnode))
    keys = [_check_key(k, file, where) for k, _ in mnode.value]
    for k, (knode, _) in zip(keys, mnode.value):
        if k.startswith(PARAMS_KEY) and k != PARAMS_KEY:
            raise ParamsError(file, where, f'{PARAMS_KEY}:', k, _line(knode))
    if PARAMS_KEY in keys:
        if len(keys) != 1:
            other = next(k for k in keys if k != PARAMS_KEY)
            raise ParamsError(file, where, f'only {PARAMS_KEY}: in a node mapping (rcl '
                              f'misreads siblings of it)', other, _line(mnode))
        _check_node_name(name, file, line)
        pnode = mnode.value[0][1]
        if not isinstance(pnode, MappingNode):
            raise ParamsError(file, f'{where} {PARAMS_KEY}', 'a mapping of parameters',
                              _plain(pnode), _line(pnode))
        _flatten(pnode, '', nodes.setdefault(name, {}), lines.setdefault(name, {}), file)
        return
    for k, (knode, vnode) in zip(keys, mnode.value):
        _node_level(vnode, f'{name}/{k}', nodes, lines, file, _line(knode))


def _parse_text(text: str, file: str) -> tuple[dict[str, dict[str, Value]],
                                               dict[str, dict[str, int]]]:
    nodes: dict[str, dict[str, Value]] = {}
    lines: dict[str, dict[str, int]] = {}
    for doc in _compose_all(text, file):
        if not isinstance(doc, MappingNode):
            raise ParamsError(file, '<top level>', f'a mapping of node names to '
                              f'{{{PARAMS_KEY}: ...}}', _plain(doc), _line(doc))
        for knode, vnode in doc.value:
            name = _check_key(knode, file, '<top level>')
            _node_level(vnode, name, nodes, lines, file, _line(knode))
    return nodes, lines


def _fqn(name: str) -> str:
    return name if name.startswith('/') else '/' + name


def _name_pattern(name: str) -> re.Pattern[str]:
    # rclpy: each '/*' becomes '(/\w+)', so '/**' becomes '(/\w+)*'; full match.
    return re.compile(_fqn(name).replace('/*', r'(/\w+)'), re.ASCII)


@dataclasses.dataclass
class ParamsFile:
    """A params file as rcl reads it.

    ``nodes`` maps each node section's name, as rcl builds it from the file
    (``'/**'``, ``'probe'``, ``'/ns/probe'``; nested name levels joined with
    ``/``), to its flat ``{dotted_name: value}`` dict, in the order the
    sections first appear; a section that appears twice is merged. ``lines``
    gives the line of each parameter, ``lines[node][key]``.
    """

    path: str
    text: str
    nodes: dict[str, dict[str, Value]]
    lines: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict, repr=False)

    def params_for(self, node_name: str | None = None) -> dict[str, Value]:
        """Return the parameters a node receives from this file.

        ``node_name``: the node's name or fully qualified name (``'probe'`` is
        ``'/probe'``, ``'/ns/probe'``). As rclpy does, every section whose
        name matches it (``/**``, ``/*``, ``/**/probe``, ``/ns/*``, the name
        itself) is applied in file order, later sections overriding earlier
        ones. ``None``: only the ``/**`` sections, i.e. what every node
        receives whatever its name (the offline engine's view of a scenario).
        """
        if node_name is None:
            sections = [p for n, p in self.nodes.items() if _fqn(n) == WILDCARD]
        else:
            fqn = _fqn(node_name)
            if '*' in fqn:
                raise ValueError(f'params_for: expected a node name, found pattern {fqn!r}')
            sections = [p for n, p in self.nodes.items() if _name_pattern(n).fullmatch(fqn)]
        out: dict[str, Value] = {}
        for p in sections:
            for k, v in p.items():
                out[k] = list(v) if isinstance(v, list) else v
        return out


def load_params_text(text: str, file: str = '<string>') -> ParamsFile:
    """Parse params-file text (see :func:`load_params_file`); ``file`` names it in errors."""
    nodes, lines = _parse_text(text, file)
    return ParamsFile(path=file, text=text, nodes=nodes, lines=lines)


def load_params_file(path) -> ParamsFile:
    """Read a ROS 2 params file as rcl would, or raise :class:`ParamsError`."""
    path = str(path)
    try:
        with open(path, encoding='utf-8') as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsError(path, '<file>', 'a readable UTF-8 params file', str(exc)) from None
    return load_params_text(text, path)


# --------------------------------------------------------------------------
# schema


@dataclasses.dataclass(frozen=True)
class Field:
    """One parameter of a schema.

    ``kind``: ``'float' 'int' 'bool' 'str'`` or a list of one of them
    (``'float[]'`` ...). ``required``: must be given (else ``default`` is
    used; a ``None`` default leaves the value ``None`` = not given).
    ``size`` (lists): an int, or a callable taking the validated dict (all
    fields type-checked, defaults filled) and returning the length, e.g.
    ``lambda p: p['plant.n'] ** 2``. ``min``/``max`` (numbers, element-wise
    for lists), exclusive when ``min_exclusive``/``max_exclusive``.
    ``choices``: allowed values (element-wise for lists). ``finite``: refuse
    NaN and infinities in floats. ``doc``: one line for help and reports.
    """

    kind: str
    required: bool = True
    default: Any = None
    size: None | int | Callable[[dict[str, Any]], int] = None
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False
    choices: Iterable[Any] | None = None
    doc: str = ''
    finite: bool = True
    max_exclusive: bool = False

    def __post_init__(self) -> None:
        """Check the field itself (kind, size, range options, default)."""
        if self.kind not in KINDS:
            raise ValueError(f'Field: kind must be one of {", ".join(KINDS)}, not {self.kind!r}')
        if self.size is not None and not self.is_list:
            raise ValueError(f'Field: size is for list kinds, not {self.kind!r}')
        if isinstance(self.size, int) and self.size < 1:
            raise ValueError('Field: size must be >= 1 (rcl has no empty lists)')
        if (self.min is not None or self.max is not None) and self.base not in ('float', 'int'):
            raise ValueError(f'Field: min/max are for numeric kinds, not {self.kind!r}')
        if self.choices is not None:
            object.__setattr__(self, 'choices', tuple(self.choices))
        if self.default is not None:
            try:
                _check_field('<default>', self, self.default, '<schema>')
            except ParamsError as exc:
                raise ValueError(f'Field: bad default: {exc}') from None

    @property
    def is_list(self) -> bool:
        """True for the list kinds (``'float[]'`` ...)."""
        return self.kind.endswith('[]')

    @property
    def base(self) -> str:
        """The element kind: ``'float[]'`` -> ``'float'``."""
        return self.kind[:-2] if self.is_list else self.kind


_KIND_WORDS = {'float': 'a float', 'int': 'an integer', 'bool': 'a bool', 'str': 'a string'}


def _range_text(f: Field) -> str:
    lo = '' if f.min is None else ('> ' if f.min_exclusive else '>= ') + repr(f.min)
    hi = '' if f.max is None else ('< ' if f.max_exclusive else '<= ') + repr(f.max)
    return ' and '.join(s for s in (lo, hi) if s)


def _check_scalar(key: str, f: Field, v: Any, file: str, index: int | None) -> Scalar:
    """Check one value (``index`` None) or list element; return it as a plain Python value."""
    base = f.base
    at = '' if index is None else f' (element [{index}] of the {f.kind} list)'
    if base == 'float':
        ok = isinstance(v, float)
    elif base == 'int':
        ok = isinstance(v, numbers.Integral) and not isinstance(v, bool)
    elif base == 'bool':
        ok = isinstance(v, bool)
    else:
        ok = isinstance(v, str)
    if not ok:
        hint = ''
        if base == 'float' and isinstance(v, numbers.Integral) and not isinstance(v, bool):
            hint = (f'; write {float(v)!r} instead of {v}: a node declares a double parameter '
                    f'and refuses an integer')
        elif base == 'str' and isinstance(v, (bool, int, float)):
            hint = '; quote it in the file'
        raise ParamsError(file, key, f'{_KIND_WORDS[base]}{at}{hint}', v)
    if base == 'float':
        v = float(v)
        if f.finite and not math.isfinite(v):
            raise ParamsError(file, key, f'a finite float{at}', v)
    elif base == 'int':
        v = int(v)
        if not _INT64_MIN <= v <= _INT64_MAX:
            raise ParamsError(file, key, f'an int64 integer{at}', v)
    if base in ('float', 'int') and (f.min is not None or f.max is not None):
        bad = ((f.min is not None and (v <= f.min if f.min_exclusive else v < f.min))
               or (f.max is not None and (v >= f.max if f.max_exclusive else v > f.max)))
        if bad or (isinstance(v, float) and math.isnan(v)):
            raise ParamsError(file, key, f'a value {_range_text(f)}{at}', v)
    if f.choices is not None and v not in f.choices:
        opts = ', '.join(repr(c) for c in f.choices)
        raise ParamsError(file, key, f'one of {opts}{at}', v)
    return v


def _as_list(v: Any) -> Any:
    if isinstance(v, tuple):
        return list(v)
    if not isinstance(v, (list, str, bytes, dict)) and hasattr(v, 'tolist'):
        return v.tolist()  # numpy arrays and scalars, without importing numpy
    return v


def _check_field(key: str, f: Field, v: Any, file: str) -> Value:
    """Type, finiteness, range, choices and a fixed size of one value (not a callable size)."""
    v = _as_list(v)
    if not f.is_list:
        if isinstance(v, (list, dict)):
            raise ParamsError(file, key, f'{_KIND_WORDS[f.base]}, not a list', v)
        return _check_scalar(key, f, v, file, None)
    if not isinstance(v, list):
        hint = f'; write [{v!r}]' if isinstance(v, (bool, int, float, str)) else ''
        raise ParamsError(file, key, f'a list ({f.kind}){hint}', v)
    if not v:
        raise ParamsError(file, key, f'a non-empty list ({f.kind}; rcl has no empty lists)', v)
    out = [_check_scalar(key, f, e, file, i) for i, e in enumerate(v)]
    if isinstance(f.size, int) and len(out) != f.size:
        raise ParamsError(file, key, f'a list of {f.size} elements (this one has {len(out)})', v)
    return out


def _suggest(key: str, known: Iterable[str]) -> str:
    known = list(known)
    best = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if not best:
        last = key.rsplit('.', 1)[-1]
        tails = {k.rsplit('.', 1)[-1]: k for k in known}
        best = [tails[t] for t in difflib.get_close_matches(last, list(tails), n=1, cutoff=0.75)]
    return f'did you mean {best[0]!r}?' if best else 'no known parameter is close'


def validate(params: dict[str, Any], schema: dict[str, Field],
             file: str = '<memory>') -> dict[str, Value]:
    """Check ``params`` (flat, dotted names) against ``schema``; return the complete dict.

    Refuses (``ParamsError``) unknown keys (naming the closest known key),
    missing required keys, wrong types (an int for a float field, as a
    node's double parameter would), non-finite floats, out-of-range values,
    values not in ``choices`` and lists of the wrong size. Types, ranges and
    choices are checked first for every field, then sizes, so a size may
    depend on any other field. ``None`` for an optional field means not
    given. The result has every schema key, in schema order, defaults filled.
    """
    for key, value in params.items():
        if key not in schema:
            raise ParamsError(file, key, f'a known parameter ({_suggest(key, schema)})', value)
    out: dict[str, Value] = {}
    for key, f in schema.items():
        v = params.get(key)
        if v is None:
            if f.required:
                raise ParamsError(file, key, f'a value ({f.kind}, required)', MISSING)
            d = f.default
            out[key] = list(d) if isinstance(d, (list, tuple)) else d
            continue
        out[key] = _check_field(key, f, v, file)
    for key, f in schema.items():
        v = out[key]
        if v is None or f.size is None or isinstance(f.size, int):
            continue
        n = f.size(out)
        if len(v) != n:
            raise ParamsError(file, key, f'a list of {n} elements (this one has {len(v)})', v)
    return out


def _parse_override(text: str, f: Field, source: str, key: str) -> Value:
    stripped = text.strip()
    if f.kind == 'str' and stripped and stripped[0] not in '\'"':
        return stripped  # a string field takes the text as written
    try:
        docs = _compose_all(text, source)
    except ParamsError as exc:
        raise ParamsError(source, key, f'a YAML flow scalar or flow list ({exc.expected})',
                          text) from None
    if len(docs) != 1 or not stripped:
        raise ParamsError(source, key, f'a value ({f.kind})', text)
    node = docs[0]
    if isinstance(node, MappingNode):
        raise ParamsError(source, key, f'a scalar or a flow list ({f.kind}), not a mapping',
                          text)
    if isinstance(node, SequenceNode):
        if not f.is_list:
            raise ParamsError(source, key, f'{_KIND_WORDS[f.base]}, not a list', text)
        items = _list_value(node, source, key, mixed=True)
        if f.base == 'str':
            items = [n.value for n in node.value]  # the text as written
    else:
        if f.is_list:
            raise ParamsError(source, key, f'a list ({f.kind}): write [{stripped}]', text)
        items = [_scalar_value(node, source, key)]
    if f.base == 'float':
        items = [float(v) if type(v) is int else v for v in items]
    return items if f.is_list else items[0]


def apply_overrides(params: dict[str, Any], overrides: Iterable[str],
                    schema: dict[str, Field], source: str = '--set') -> dict[str, Any]:
    """Apply ``KEY=VALUE`` overrides to ``params``; return a new dict (``params`` is unchanged).

    VALUE is a YAML flow scalar or flow list, typed as rcl types a params
    file (``0.5``, ``1e-3``, ``[1.0, 2.0]``, ``true``, ``abc``); for a float
    field an integer is promoted (``--set scenario.dt=1`` is ``1.0``), and a
    string field takes the text as written (``--set scenario.name=yes``).
    An unknown KEY, or a value of the wrong type, range or fixed size, raises
    :class:`ParamsError` naming ``source`` and the key. A size given as a
    callable is checked by :func:`validate`, which the caller runs next.
    """
    out = dict(params)
    for item in overrides:
        key, sep, text = str(item).partition('=')
        key = key.strip()
        if not sep or not key:
            raise ParamsError(source, item, 'KEY=VALUE', item)
        if key not in schema:
            raise ParamsError(source, key, f'a known parameter ({_suggest(key, schema)})', text)
        f = schema[key]
        out[key] = _check_field(key, f, _parse_override(text, f, source, key), source)
    return out


# --------------------------------------------------------------------------
# writing


def _plain_ok(s: str) -> bool:
    return (_PLAIN_STR_RE.fullmatch(s) is not None and type(rcl_scalar(s)) is str
            and s not in _NULLS and s not in _BOOL_WORDS)


def _fmt_str(s: str) -> str:
    if _plain_ok(s):
        return s
    if all(' ' <= ch and ch != '\x7f' for ch in s):
        return "'" + s.replace("'", "''") + "'"
    return json.dumps(s, ensure_ascii=True)


def _fmt_key(k: str) -> str:
    # keys are text to rcl; plain unless the loader would take them for a number/bool/null
    if (_PLAIN_STR_RE.fullmatch(k) and type(rcl_scalar(k)) not in (int, float)
            and k not in _NULLS and k not in _BOOL_WORDS):
        return k
    return _fmt_str(k)


def _elem_kind(v: Any) -> type:
    if isinstance(v, bool):
        return bool
    if isinstance(v, numbers.Integral):
        return int
    if isinstance(v, float):
        return float
    return type(v)


def _fmt_scalar(v: Any, key: str) -> str:
    kind = _elem_kind(v)
    if kind is bool:
        return 'true' if v else 'false'
    if kind is int:
        if not _INT64_MIN <= int(v) <= _INT64_MAX:
            raise ParamsError('<to_params_yaml>', key, 'an int64 integer', v)
        return str(int(v))
    if kind is float:
        v = float(v)
        if math.isnan(v):
            return '.nan'
        if math.isinf(v):
            return '.inf' if v > 0 else '-.inf'
        return repr(v)  # always has '.' or 'e': stays a double
    if kind is str:
        return _fmt_str(v)
    raise ParamsError('<to_params_yaml>', key, 'a bool, int, float or str', v)


def _fmt_value(v: Any, key: str, col: int, indent: int) -> str:
    """Format a value that starts at column ``col``; wrapped list lines start at ``indent``."""
    v = _as_list(v)
    if not isinstance(v, list):
        return _fmt_scalar(v, key)
    if not v:
        raise ParamsError('<to_params_yaml>', key, 'a non-empty list (rcl has no empty '
                          'lists)', v)
    if len({_elem_kind(e) for e in v}) != 1:
        raise ParamsError('<to_params_yaml>', key, 'a list of one type', v)
    items = [_fmt_scalar(e, key) for e in v]
    one = '[' + ', '.join(items) + ']'
    if col + len(one) <= 99:
        return one
    lines: list[str] = []
    cur, start = '', col + 1
    for i, item in enumerate(items):
        item += ',' if i < len(items) - 1 else ']'
        if cur and start + len(cur) + 1 + len(item) > 99:
            lines.append(cur)
            cur, start = '', indent
        cur = f'{cur} {item}' if cur else item
    lines.append(cur)
    return '[' + ('\n' + ' ' * indent).join(lines)


def _emit(items: list[tuple[str, Any]], indent: int, out: list[str]) -> None:
    leaves = {k for k, _ in items}
    groups: dict[str, list[tuple[str, Any]]] = {}
    order: list[tuple[str, Any]] = []
    for k, v in items:
        head, dot, tail = k.partition('.')
        if dot and head and tail and head not in leaves:
            if head not in groups:
                groups[head] = []
                order.append(('group', head))
            groups[head].append((tail, v))
        else:
            order.append(('leaf', (k, v)))
    pad = ' ' * indent
    for what, x in order:
        if what == 'group':
            out.append(f'{pad}{_fmt_key(x)}:')
            _emit(groups[x], indent + 2, out)
        else:
            k, v = x
            head = f'{pad}{_fmt_key(k)}: '
            out.append(head + _fmt_value(v, k, len(head), indent + 2))


def to_params_yaml(params: dict[str, Any], node: str = WILDCARD) -> str:
    """Write ``params`` as a params file (``node: ros__parameters: ...``, nested mappings).

    ``params`` is flat (dotted names); ``None`` values (optional, not given)
    are left out. Floats keep a decimal point or an exponent (``1.0``,
    ``1e-05``), strings are quoted where rcl would otherwise type them, so
    :func:`load_params_file` of the result gives back the same dict.
    """
    items = [(str(k), v) for k, v in params.items() if v is not None]
    for k, _ in items:
        if not k or k.startswith('.') or k.endswith('.') or '..' in k:
            raise ParamsError('<to_params_yaml>', k, 'a dotted parameter name', k)
    name = node if re.fullmatch(r'/[A-Za-z0-9_/*]*|[A-Za-z_][A-Za-z0-9_/*]*', node) else None
    out = [f'{name or _fmt_str(node)}:', f'  {PARAMS_KEY}:']
    if not items:
        out[-1] += ' {}'
    _emit(items, 4, out)
    return '\n'.join(out) + '\n'


__all__ = [
    'KINDS',
    'MISSING',
    'PARAMS_KEY',
    'WILDCARD',
    'Field',
    'ParamsError',
    'ParamsFile',
    'apply_overrides',
    'load_params_file',
    'load_params_text',
    'rcl_scalar',
    'to_params_yaml',
    'validate',
]
