"""A failure campaign's spec: a YAML file read, checked and expanded into cases.

    campaign:
      name: stuck_sweep
      base: ../my_scenario.yaml         # the scenario every case starts from
    set:                                 # fixed overrides for every case (--set keys)
      scenario.duration: 60.0
    sampling: {method: grid}             # grid | random | sobol | lhs (+ samples, seed)
    force: false                         # run the cases the checker refuses ('forced')
    axes:
      - key: failures.actuators[0]
        values: [a1, a2, a3]
      - key: failures.values[0]
        range: [-2.0, 2.0]
        num: 5
      - key: plant.a[1,1]                # a matrix entry, scaled by each value
        scale: true
        range: [0.8, 1.2]
        num: 3
    zip:                                 # axes varied together (one dimension)
      - ['failures.times[0]', 'failures.times[1]']   # (quoted: brackets in a flow list)

Every error is a :class:`~ftc_ros.params.ParamsError` naming the spec file and the key
(``axes[2].range``, ``sampling.seed``), and nothing is written before the spec is whole.
The format is documented in ``docs/campaigns.md``.
"""
from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..params import (MISSING, ParamsError, _check_field, _compose_all, _plain, _typed,
                      load_params_file)

METHODS = ('grid', 'random', 'sobol', 'lhs')
TOP_KEYS = ('campaign', 'set', 'sampling', 'force', 'axes', 'zip', 'metrics')
CAMPAIGN_KEYS = ('name', 'base', 'description')
SAMPLING_KEYS = ('method', 'samples', 'seed')
AXIS_KEYS = ('key', 'values', 'range', 'num', 'log', 'scale')
#: scenario keys a campaign never sweeps: it runs offline, one case per scenario
REFUSED_PREFIXES = ('graph.', 'watchdog.')
_KEY_RE = re.compile(r'^([A-Za-z_][\w.]*?)(?:\[(\d+)(?:\s*,\s*(\d+))?\])?$')


@dataclass
class Axis:
    """One swept parameter: a scenario key, optionally one element, and its values."""

    label: str                       # as written: 'failures.times[1]', 'plant.a[1,1]'
    key: str                         # the scenario key: 'failures.times'
    index: Optional[int]             # flat element index, None for the whole key
    values: Optional[List[Any]]      # a list of values, or
    lo: Optional[float] = None       # a range [lo, hi]
    hi: Optional[float] = None
    num: Optional[int] = None        # grid points of a range
    log: bool = False
    scale: bool = False              # values are factors of the base value
    base: str = 'float'              # the field's element kind
    column: str = ''

    @property
    def numeric(self) -> bool:
        """The axis' values are numbers (a REAL column), else categories (TEXT)."""
        if self.values is None:
            return True
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.values)

    def grid(self) -> List[Any]:
        """The axis' points on a grid."""
        if self.values is not None:
            return list(self.values)
        if self.log:
            pts = np.geomspace(self.lo, self.hi, self.num)
        else:
            pts = np.linspace(self.lo, self.hi, self.num)
        return [self._typed(float(v)) for v in pts]

    def at(self, u: float) -> Any:
        """The value at the unit coordinate ``u`` in [0, 1) (sampled methods)."""
        if self.values is not None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        if self.log:
            v = math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        else:
            v = self.lo + u * (self.hi - self.lo)
        return self._typed(v)

    def _typed(self, v: float) -> Any:
        return int(round(v)) if self.base == 'int' and not self.scale else float(v)

    def size(self) -> int:
        """Grid points (values or num)."""
        return len(self.values) if self.values is not None else int(self.num)


@dataclass
class Case:
    """One scenario of a campaign."""

    case_id: str
    index: int
    values: Dict[str, Any]           # axis label -> value (a factor for a scale axis)
    sets: Dict[str, Any]             # scenario key -> the whole value (what --set gets)


@dataclass
class CampaignSpec:
    """A checked spec: the base scenario, the axes and how they are sampled."""

    file: str
    name: str
    base_file: str
    base_params: Dict[str, Any]      # the base scenario's parameters with `set` applied
    system: str
    fixed: Dict[str, Any]
    method: str
    samples: Optional[int]
    seed: Optional[int]
    force: bool
    axes: List[Axis]
    groups: List[List[int]]          # dimensions: axis indices varied together
    description: str = ''
    normalised: Dict[str, Any] = field(default_factory=dict)

    @property
    def spec_hash(self) -> str:
        """sha256 of the normalised spec and of the base scenario file's text."""
        text = json.dumps(self.normalised, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def cases(self) -> List[Case]:
        """Every case, in a fixed order (grid: the last dimension varies fastest)."""
        dims = self.groups
        if self.method == 'grid':
            import itertools
            points = [list(zip(*[self.axes[i].grid() for i in g])) for g in dims]
            combos = itertools.product(*points)
        else:
            u = _unit_samples(self.method, self.samples, len(dims), self.seed)
            combos = (tuple(tuple(self.axes[i].at(float(row[d])) for i in g)
                            for d, g in enumerate(dims)) for row in u)
        out = []
        for n, combo in enumerate(combos):
            values: Dict[str, Any] = {}
            for g, vals in zip(dims, combo):
                for i, v in zip(g, vals):
                    values[self.axes[i].label] = v
            out.append(Case(case_id=f'c{n:05d}', index=n, values=values,
                            sets=self.sets_for(values)))
        return out

    def sets_for(self, values: Dict[str, Any]) -> Dict[str, Any]:
        """The ``--set`` values (whole keys) of one case's axis values."""
        sets: Dict[str, Any] = {k: (list(v) if isinstance(v, list) else v)
                                for k, v in self.fixed.items()}
        for ax in self.axes:
            v = values[ax.label]
            base = sets[ax.key] if ax.key in sets else self.base_params.get(ax.key)
            if ax.index is None:
                new = base * v if ax.scale else v
            else:
                new = list(base)
                new[ax.index] = new[ax.index] * v if ax.scale else v
            sets[ax.key] = new
        return sets


def _unit_samples(method: str, n: int, d: int, seed: int) -> np.ndarray:
    """``n`` points in [0, 1)^d: uniform, scrambled Sobol' or Latin hypercube (scipy.stats.qmc)."""
    if method == 'random':
        return np.random.default_rng(seed).random((n, d))
    from scipy.stats import qmc
    if method == 'sobol':
        import warnings
        with warnings.catch_warnings():      # n need not be a power of 2 here
            warnings.simplefilter('ignore', UserWarning)
            return qmc.Sobol(d, scramble=True, seed=seed).random(n)
    return qmc.LatinHypercube(d, seed=seed).random(n)


# ------------------------------------------------------------------------- reading

def _mapping(node, file: str, where: str) -> Dict[str, Tuple[Any, Any]]:
    """A YAML mapping node as {key: (key node, value node)}; duplicate keys refused."""
    from yaml.nodes import MappingNode
    if not isinstance(node, MappingNode):
        raise ParamsError(file, where, 'a mapping', _plain(node), node.start_mark.line + 1)
    out: Dict[str, Tuple[Any, Any]] = {}
    for k, v in node.value:
        name = str(k.value)
        key = f'{where}.{name}' if where and where != '<top level>' else name
        if name in out:
            raise ParamsError(file, key, 'each key once (a duplicate key)', name,
                              k.start_mark.line + 1)
        out[name] = (k, v)
    return out


def _unknown(m: Dict[str, Any], allowed: Sequence[str], file: str, where: str) -> None:
    import difflib
    for name, (k, _) in m.items():
        if name not in allowed:
            best = difflib.get_close_matches(name, allowed, n=1)
            hint = f'; did you mean {best[0]!r}?' if best else ''
            key = f'{where}.{name}' if where else name
            raise ParamsError(file, key, f'one of {", ".join(allowed)}{hint}', name,
                              k.start_mark.line + 1)


def _scalar(node, file: str, key: str) -> Any:
    from yaml.nodes import ScalarNode
    if not isinstance(node, ScalarNode):
        raise ParamsError(file, key, 'a scalar', _plain(node), node.start_mark.line + 1)
    if node.value == '' and node.style is None:
        raise ParamsError(file, key, 'a value', MISSING, node.start_mark.line + 1)
    return _typed(node)


def _seq(node, file: str, key: str) -> List[Any]:
    from yaml.nodes import SequenceNode
    if not isinstance(node, SequenceNode):
        raise ParamsError(file, key, 'a list', _plain(node), node.start_mark.line + 1)
    return list(node.value)


def _number(v: Any, file: str, key: str, line: int) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParamsError(file, key, 'a finite number', v, line)
    return float(v)


def _int(v: Any, file: str, key: str, line: int, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ParamsError(file, key, f'a whole number >= {lo}', v, line)
    return int(v)


def _bool(v: Any, file: str, key: str, line: int) -> bool:
    if not isinstance(v, bool):
        raise ParamsError(file, key, 'true or false', v, line)
    return v


def _column(label: str) -> str:
    return 'ax_' + re.sub(r'[^0-9A-Za-z]+', '_', label).strip('_')


def load_spec(path, max_cases: int = 1_000_000) -> CampaignSpec:
    """Read and check a campaign spec; the base scenario is loaded and built once.

    Raises :class:`~ftc_ros.params.ParamsError` naming the key (and line) of what is
    wrong; nothing is written.
    """
    path = Path(path)
    file = str(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as exc:
        raise ParamsError(file, '<file>', 'a readable campaign spec', str(exc)) from None
    docs = _compose_all(text, file)
    if len(docs) != 1:
        raise ParamsError(file, '<top level>', 'one YAML document', f'{len(docs)} documents')
    top = _mapping(docs[0], file, '<top level>')
    _unknown(top, TOP_KEYS, file, '')
    for need in ('campaign', 'axes'):
        if need not in top:
            raise ParamsError(file, need, 'a value (required)', MISSING)
    camp = _mapping(top['campaign'][1], file, 'campaign')
    _unknown(camp, CAMPAIGN_KEYS, file, 'campaign')
    if 'base' not in camp:
        raise ParamsError(file, 'campaign.base', 'the base scenario file (required)', MISSING)
    base_rel = str(_scalar(camp['base'][1], file, 'campaign.base'))
    base = Path(base_rel)
    if not base.is_absolute():
        base = (path.parent / base).resolve()
    name = str(_scalar(camp['name'][1], file, 'campaign.name')) if 'name' in camp else path.stem
    desc = (str(_scalar(camp['description'][1], file, 'campaign.description'))
            if 'description' in camp else '')

    # the base scenario: it must load and build as it is
    from ..scenario import ScenarioError
    from ..systems import UnknownSystem, system_named
    try:
        base_params = load_params_file(base).params_for(None)
        system = system_named(base_params.get('scenario.system'), f'{base}: scenario.system')
    except (ParamsError, UnknownSystem, OSError) as exc:
        raise ParamsError(file, 'campaign.base', 'a scenario file that loads', str(exc)) from None
    schema = system.schema

    fixed: Dict[str, Any] = {}
    if 'set' in top:
        for k, (knode, vnode) in _mapping(top['set'][1], file, 'set').items():
            key = f'set.{k}'
            _campaign_key(k, schema, file, key, knode.start_mark.line + 1)
            from yaml.nodes import SequenceNode
            val = ([_scalar(n, file, key) for n in vnode.value] if isinstance(vnode, SequenceNode)
                   else _scalar(vnode, file, key))
            fixed[k] = _check_field(k, schema[k], val, f'{file}: {key}')
    params = dict(base_params)
    params.update(fixed)
    base_text = base.read_text(encoding='utf-8')
    try:
        scn = system.build_scenario(params, str(base), base_text)
    except (ParamsError, ScenarioError) as exc:
        raise ParamsError(file, 'campaign.base', 'a scenario that builds with `set`',
                          str(exc)) from None
    params = dict(scn.params)

    method, samples, seed = 'grid', None, None
    if 'sampling' in top:
        sm = _mapping(top['sampling'][1], file, 'sampling')
        _unknown(sm, SAMPLING_KEYS, file, 'sampling')
        if 'method' in sm:
            method = str(_scalar(sm['method'][1], file, 'sampling.method'))
            if method not in METHODS:
                raise ParamsError(file, 'sampling.method', f'one of {", ".join(METHODS)}',
                                  method, sm['method'][1].start_mark.line + 1)
        if 'samples' in sm:
            samples = _int(_scalar(sm['samples'][1], file, 'sampling.samples'), file,
                           'sampling.samples', sm['samples'][1].start_mark.line + 1)
        if 'seed' in sm:
            seed = _int(_scalar(sm['seed'][1], file, 'sampling.seed'), file, 'sampling.seed',
                        sm['seed'][1].start_mark.line + 1, lo=0)
    if method != 'grid':
        if samples is None:
            raise ParamsError(file, 'sampling.samples', f'a sample count >= 1 ({method} '
                              'sampling)', MISSING)
        if seed is None:
            raise ParamsError(file, 'sampling.seed', f'a seed (an integer >= 0): {method} '
                              'sampling must be reproducible', MISSING)
    elif samples is not None:
        raise ParamsError(file, 'sampling.samples', 'no sample count with grid sampling (the '
                          'grid sets the count)', samples)
    force = False
    if 'force' in top:
        force = _bool(_scalar(top['force'][1], file, 'force'), file, 'force',
                      top['force'][1].start_mark.line + 1)

    axes = [_axis(n, i, file, schema, params, method)
            for i, n in enumerate(_seq(top['axes'][1], file, 'axes'))]
    if not axes:
        raise ParamsError(file, 'axes', 'at least one axis', [])
    labels = [a.label for a in axes]
    for i, lab in enumerate(labels):
        if lab in labels[:i]:
            raise ParamsError(file, f'axes[{i}].key', 'each axis once', lab)
    by_label = {a.label: i for i, a in enumerate(axes)}
    groups: List[List[int]] = []
    used: Dict[int, str] = {}
    if 'zip' in top:
        for gi, gnode in enumerate(_seq(top['zip'][1], file, 'zip')):
            where = f'zip[{gi}]'
            members = [str(_scalar(n, file, where)) for n in _seq(gnode, file, where)]
            if len(members) < 2:
                raise ParamsError(file, where, 'two or more axis keys', members)
            g = []
            for m in members:
                if m not in by_label:
                    raise ParamsError(file, where, f'axis keys ({", ".join(labels)})', m)
                if by_label[m] in used:
                    raise ParamsError(file, where, 'an axis in one zip group only', m)
                used[by_label[m]] = where
                g.append(by_label[m])
            if method == 'grid':
                sizes = {axes[i].label: axes[i].size() for i in g}
                if len(set(sizes.values())) != 1:
                    raise ParamsError(file, where, 'axes with the same number of points '
                                      '(zipped axes vary together)', sizes)
            groups.append(g)
    for i in range(len(axes)):
        if i not in used:
            groups.append([i])
    groups.sort(key=lambda g: min(g))

    count = (int(np.prod([axes[g[0]].size() for g in groups])) if method == 'grid'
             else int(samples))
    if count > max_cases:
        raise ParamsError(file, 'axes', f'at most {max_cases} cases', count)
    normalised = {
        'name': name, 'base': str(base), 'base_sha256': hashlib.sha256(
            base_text.encode()).hexdigest(), 'set': fixed, 'method': method,
        'samples': samples, 'seed': seed, 'force': force,
        'axes': [{k: getattr(a, k) for k in ('label', 'values', 'lo', 'hi', 'num', 'log',
                                               'scale')} for a in axes],
        'zip': [[axes[i].label for i in g] for g in groups if len(g) > 1],
    }
    spec = CampaignSpec(file=file, name=name, base_file=str(base), base_params=params,
                        system=system.name, fixed=fixed, method=method, samples=samples,
                        seed=seed, force=force, axes=axes, groups=groups, description=desc,
                        normalised=normalised)
    _check_values(spec, schema)
    return spec


def _campaign_key(key: str, schema, file: str, where: str, line: Optional[int]) -> None:
    from ..params import _suggest
    if key.startswith(REFUSED_PREFIXES):
        raise ParamsError(file, where, 'a scenario key (graph.* and watchdog.* belong to the '
                          'node graph; a campaign runs offline)', key, line)
    if key not in schema:
        raise ParamsError(file, where, 'a key `ftc-ros run --set` accepts '
                          f'({_suggest(key, schema)})', key, line)


def _axis(node, i: int, file: str, schema, params, method: str) -> Axis:
    where = f'axes[{i}]'
    m = _mapping(node, file, where)
    _unknown(m, AXIS_KEYS, file, where)

    def line(k):
        return m[k][1].start_mark.line + 1

    if 'key' not in m:
        raise ParamsError(file, f'{where}.key', 'a scenario key (required)', MISSING)
    label = str(_scalar(m['key'][1], file, f'{where}.key'))
    mt = _KEY_RE.match(label)
    if mt is None:
        raise ParamsError(file, f'{where}.key', 'KEY, KEY[i] or KEY[row,col]', label, line('key'))
    key, i1, i2 = mt.group(1), mt.group(2), mt.group(3)
    _campaign_key(key, schema, file, f'{where}.key', line('key'))
    f = schema[key]
    index = None
    if i1 is not None:
        if not f.is_list:
            raise ParamsError(file, f'{where}.key', f'an index only on a list key ({key} is '
                              f'{f.kind})', label, line('key'))
        base = params.get(key)
        if base is None:
            raise ParamsError(file, f'{where}.key', f'a key the base scenario gives ({key} is '
                              'not set: give it under `set`)', label, line('key'))
        if i2 is not None:
            rows, cols = _matrix_shape(key, params, len(base))
            if cols is None:
                raise ParamsError(file, f'{where}.key', f'a flat index KEY[i] ({key} is not a '
                                  'matrix with known rows and columns)', label, line('key'))
            r, c = int(i1), int(i2)
            if r >= rows or c >= cols:
                raise ParamsError(file, f'{where}.key', f'row < {rows} and column < {cols}',
                                  label, line('key'))
            index = r * cols + c
        else:
            index = int(i1)
        if index >= len(base):
            raise ParamsError(file, f'{where}.key', f'an index below {len(base)} (the length '
                              f'of {key})', label, line('key'))
    elif f.is_list:
        raise ParamsError(file, f'{where}.key', f'an element ({key}[i]): {key} is a list',
                          label, line('key'))
    scale = _bool(_scalar(m['scale'][1], file, f'{where}.scale'), file, f'{where}.scale',
                  line('scale')) if 'scale' in m else False
    log = _bool(_scalar(m['log'][1], file, f'{where}.log'), file, f'{where}.log',
                line('log')) if 'log' in m else False
    if scale and f.base not in ('float', 'int'):
        raise ParamsError(file, f'{where}.scale', f'a numeric key ({key} is {f.kind})', label)
    if scale and f.base == 'int':
        raise ParamsError(file, f'{where}.scale', f'a float key ({key} is {f.kind}: a '
                          'factor would leave whole numbers)', label)
    if scale and (params.get(key) is None or (index is None and f.is_list)):
        raise ParamsError(file, f'{where}.scale', f'a value to scale ({key} is not set in the '
                          'base scenario: give it under `set`)', label, line('scale'))
    has_v, has_r = 'values' in m, 'range' in m
    if has_v == has_r:
        raise ParamsError(file, where, 'either `values` or `range`', 'both' if has_v else
                          MISSING)
    ax = Axis(label=label, key=key, index=index, values=None, log=log, scale=scale,
              base=f.base, column=_column(label))
    if has_v:
        items = _seq(m['values'][1], file, f'{where}.values')
        if not items:
            raise ParamsError(file, f'{where}.values', 'a non-empty list', [], line('values'))
        ax.values = [_scalar(n, file, f'{where}.values') for n in items]
        if f.base == 'float' or scale:      # 1 is 1.0 for a float key (as --set reads it)
            ax.values = [float(v) if type(v) is int else v for v in ax.values]
        if log:
            raise ParamsError(file, f'{where}.log', 'log only with a range', True, line('log'))
        if 'num' in m:
            raise ParamsError(file, f'{where}.num', 'num only with a range', 'num', line('num'))
        if len({json.dumps(v) for v in ax.values}) != len(ax.values):
            raise ParamsError(file, f'{where}.values', 'distinct values', ax.values,
                              line('values'))
    else:
        if f.base not in ('float', 'int'):
            raise ParamsError(file, f'{where}.range', f'`values` for a {f.base} key ({key})',
                              'range', line('range'))
        r = [_scalar(n, file, f'{where}.range') for n in _seq(m['range'][1], file,
                                                                 f'{where}.range')]
        if len(r) != 2:
            raise ParamsError(file, f'{where}.range', '[min, max]', r, line('range'))
        lo = _number(r[0], file, f'{where}.range', line('range'))
        hi = _number(r[1], file, f'{where}.range', line('range'))
        if lo > hi:
            raise ParamsError(file, f'{where}.range', 'min <= max', r, line('range'))
        if log and lo <= 0:
            raise ParamsError(file, f'{where}.range', 'min > 0 with log: true', r, line('range'))
        ax.lo, ax.hi = lo, hi
        if method == 'grid':
            if 'num' not in m:
                raise ParamsError(file, f'{where}.num', 'a number of grid points >= 1 (a '
                                  'range on a grid)', MISSING)
            ax.num = _int(_scalar(m['num'][1], file, f'{where}.num'), file, f'{where}.num',
                          line('num'))
            if ax.num == 1 and lo != hi:
                raise ParamsError(file, f'{where}.num', '>= 2 points for a range with min < max',
                                  1, line('num'))
        elif 'num' in m:
            raise ParamsError(file, f'{where}.num', f'no num with {method} sampling (the '
                              'sample count sets the points)', 'num', line('num'))
    return ax


def _matrix_shape(key: str, params: Dict[str, Any], length: int) -> Tuple[int, Optional[int]]:
    """(rows, cols) of a matrix key: from the system's scenario (``MATRIX_SHAPES``)."""
    from ..systems import system_named
    system = system_named(params.get('scenario.system'), 'scenario.system')
    shapes = getattr(system, 'matrix_shapes', None)
    shape = shapes(params).get(key) if callable(shapes) else None
    if shape is None:
        return length, None
    return int(shape[0]), int(shape[1])


def _check_values(spec: CampaignSpec, schema) -> None:
    """Every axis value, placed in its key, passes the key's field check."""
    for i, ax in enumerate(spec.axes):
        f = schema[ax.key]
        pts = ax.grid() if spec.method == 'grid' else (
            ax.values if ax.values is not None else [ax.lo, ax.hi])
        for v in pts:
            if ax.scale:
                _number(v, spec.file, f'axes[{i}]', 0)
            sets = spec.sets_for({**{a.label: (a.values[0] if a.values is not None else
                                               (a.lo if not a.scale else 1.0))
                                     for a in spec.axes}, ax.label: v})
            try:
                _check_field(ax.key, f, sets[ax.key], f'{spec.file}: axes[{i}] ({ax.label})')
            except ParamsError as exc:
                raise ParamsError(spec.file, f'axes[{i}].values' if ax.values is not None
                                  else f'axes[{i}].range', f'values {ax.key} accepts '
                                  f'({exc.expected})', v) from None


__all__ = ['Axis', 'CampaignSpec', 'Case', 'METHODS', 'load_spec']
