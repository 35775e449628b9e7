"""A node's roles' states as one flat record (``ftc_msgs/msg/Checkpoint``), and back.

A checkpoint is a dict of parts (``{'controller': role.get_state(), 'hold': ...}``);
each part is the ``get_state()`` dict of a role or layer. :func:`pack` flattens it
into ``names`` ("part/key"), ``offsets`` and one float64 ``data`` vector, with a
JSON ``meta`` that gives each numeric entry's dtype and shape. Entries that are
not numbers -- the event specs (lists of tuples), maps -- and integers that a
float64 would not hold exactly (beyond 2**53, e.g. 64-bit seeds) go into ``meta``
by value. :func:`unpack` is the inverse, exact: ``unpack(*pack(s))`` equals ``s``
entry for entry, dtypes and shapes included (tests/test_checkpoint.py).

Pure numpy and json: the nodes build the message from these four values.
"""
from __future__ import annotations

import json
from typing import Dict, List, Tuple

import numpy as np

#: the largest integer magnitude a float64 holds exactly
_EXACT = 2 ** 53


class CheckpointError(ValueError):
    """A checkpoint that does not unpack (wrong lengths, bad meta)."""


def _as_json(value):
    """Value -> something json.dumps takes, with tuples kept as lists."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_as_json(v) for v in value]
    if isinstance(value, dict):
        return {'__map__': [[_as_json(k), _as_json(v)] for k, v in value.items()]}
    if isinstance(value, np.generic):
        return value.item()
    return value


def _from_json(value, kind: str):
    if isinstance(value, dict) and '__map__' in value:
        return {_hashable(k): _from_json(v, 'list') for k, v in value['__map__']}
    if kind == 'tuples':
        return [tuple(v) for v in value]
    return value


def _hashable(k):
    return tuple(k) if isinstance(k, list) else k


def pack(parts: Dict[str, Dict[str, object]]) -> Tuple[List[str], List[int], np.ndarray, str]:
    """(names, offsets, data, meta) of a checkpoint's parts (see the module docstring)."""
    names: List[str] = []
    offsets = [0]
    chunks: List[np.ndarray] = []
    meta: Dict[str, dict] = {}
    size = 0
    for part, state in parts.items():
        for key, value in state.items():
            name = f'{part}/{key}'
            arr = None
            if isinstance(value, (np.ndarray, np.generic, bool, int, float)) and not \
                    isinstance(value, str):
                a = np.asarray(value)
                if a.dtype.kind in 'biuf' and (a.dtype.kind not in 'iu' or a.size == 0
                                               or np.abs(a).max() <= _EXACT):
                    arr = a
            if arr is not None:
                info = {'dtype': arr.dtype.str, 'shape': list(arr.shape)}
                if not isinstance(value, np.ndarray):
                    plain = isinstance(value, (bool, int, float))
                    info['scalar'] = type(value).__name__ if plain else 'numpy'
                meta[name] = info
                flat = arr.astype(np.float64).ravel()
                chunks.append(flat)
                size += flat.size
            else:
                kind = ('tuples' if isinstance(value, list) and value and
                        all(isinstance(v, tuple) for v in value) else 'value')
                if isinstance(value, np.ndarray):
                    meta[name] = {'dtype': value.dtype.str, 'shape': list(value.shape),
                                  'value': value.ravel().tolist()}
                else:
                    meta[name] = {'kind': kind, 'value': _as_json(value)}
            names.append(name)
            offsets.append(size)
    data = np.concatenate(chunks) if chunks else np.empty(0)
    return names, offsets, data, json.dumps(meta, separators=(',', ':'))


def unpack(names, offsets, data, meta: str) -> Dict[str, Dict[str, object]]:
    """The parts :func:`pack` was given, from its four values (CheckpointError if garbled)."""
    names = list(names)
    offsets = [int(o) for o in offsets]
    data = np.asarray(data, dtype=np.float64)
    if len(offsets) != len(names) + 1 or offsets[0] != 0 or offsets[-1] != data.size \
            or any(b < a for a, b in zip(offsets, offsets[1:])):
        raise CheckpointError(f'checkpoint: {len(names)} names need {len(names) + 1} '
                              f'non-decreasing offsets from 0 to len(data) = {data.size}, '
                              f'found {offsets}')
    try:
        info_of = json.loads(meta)
    except ValueError as exc:
        raise CheckpointError(f'checkpoint: meta is not JSON ({exc})') from None
    parts: Dict[str, Dict[str, object]] = {}
    for i, name in enumerate(names):
        part, _, key = name.partition('/')
        info = info_of.get(name)
        if info is None:
            raise CheckpointError(f'checkpoint: no meta for entry {name!r}')
        if 'kind' in info:
            value = _from_json(info['value'], info['kind'])
        elif 'value' in info:
            value = np.array(info['value'], dtype=np.dtype(info['dtype'])).reshape(
                info['shape'])
        else:
            flat = data[offsets[i]:offsets[i + 1]]
            shape = tuple(info['shape'])
            if int(np.prod(shape)) != flat.size:
                raise CheckpointError(f'checkpoint: entry {name!r} has {flat.size} values, '
                                      f'its shape {list(shape)} needs {int(np.prod(shape))}')
            arr = flat.astype(np.dtype(info['dtype'])).reshape(shape)
            scalar = info.get('scalar')
            if scalar == 'bool':
                value = bool(arr)
            elif scalar == 'int':
                value = int(arr)
            elif scalar == 'float':
                value = float(arr)
            elif scalar == 'numpy':
                value = arr[()]
            else:
                value = arr
        parts.setdefault(part, {})[key] = value
    return parts
