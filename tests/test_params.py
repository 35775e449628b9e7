"""Tests of ftc_ros.params: the rcl-compatible params loader, the schema and the writer.

The rcl agreement tests start a real rclpy node on each file in a subprocess
(so rclpy's init/shutdown cannot leak into this process) and compare what the
node receives, values and types, with what the loader says it receives.
"""
import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ftc_ros.params import (
    MISSING,
    Field,
    ParamsError,
    ParamsFile,
    apply_overrides,
    load_params_file,
    load_params_text,
    rcl_scalar,
    to_params_yaml,
    validate,
)

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / 'config').glob('*.yaml'))
DOMAIN_ID = '57'
BUILTIN = ('use_sim_time', 'start_type_description_service')

needs_rclpy = pytest.mark.skipif(importlib.util.find_spec('rclpy') is None,
                                 reason='rclpy is not installed')

# Runs in a subprocess: for each job, a fresh context, rclpy.init with the file
# as --params-file, one node declaring whatever the file gives it; prints JSON.
PROBE = r"""
import json
import sys

import rclpy
from rclpy.node import Node


def enc(v):
    if isinstance(v, float):
        return ['float', v.hex()]
    if isinstance(v, (list, tuple)) or hasattr(v, 'tolist'):
        return [enc(e) for e in list(v)]
    return [type(v).__name__, v]


results = []
for job in json.load(sys.stdin):
    ctx = rclpy.context.Context()
    try:
        rclpy.init(args=['--ros-args', '--params-file', job['file']], context=ctx)
        node = Node(job['name'], namespace=job['ns'], context=ctx,
                    automatically_declare_parameters_from_overrides=True,
                    start_parameter_services=False, enable_rosout=False)
        params = {name: [p.type_.name, enc(p.value)]
                  for name, p in node.get_parameters_by_prefix('').items()}
        node.destroy_node()
        results.append({'ok': True, 'params': params})
    except Exception as exc:  # rcl refusing the file is what some jobs test
        results.append({'ok': False, 'error': f'{type(exc).__name__}: {exc}'})
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)
print(json.dumps(results))
"""

_TYPES = {bool: 'BOOL', int: 'INTEGER', float: 'DOUBLE', str: 'STRING'}


def _enc(v):
    if isinstance(v, float):
        return ['float', v.hex()]
    if isinstance(v, list):
        return [_enc(e) for e in v]
    return [type(v).__name__, v]


def _expected(params: dict) -> dict:
    """Say what rclpy should report for a loader dict: ``{name: [TYPE, tagged value]}``."""
    out = {}
    for k, v in params.items():
        t = _TYPES[type(v[0])] + '_ARRAY' if isinstance(v, list) else _TYPES[type(v)]
        out[k] = [t, _enc(v)]
    return json.loads(json.dumps(out))


def _rcl_probe(jobs):
    """Run PROBE on ``jobs`` (dicts: file, name, ns) in a fresh interpreter."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=DOMAIN_ID)
    proc = subprocess.run([sys.executable, '-c', PROBE], input=json.dumps(jobs), env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(results) == len(jobs)
    return results


def _job(path, fqn):
    ns, _, name = fqn.rpartition('/')
    return {'file': str(path), 'name': name, 'ns': ns or '/'}


def _assert_agrees(job, result, pf: ParamsFile, fqn: str):
    assert result['ok'], f'rcl refused {job["file"]} for {fqn}: {result.get("error")}'
    want = _expected(pf.params_for(fqn))
    got = {k: v for k, v in result['params'].items() if k not in BUILTIN or k in want}
    assert got == want, f'{job["file"]} for {fqn}'


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def _params_file(body: str, node: str = '/**') -> str:
    lines = ''.join(f'    {line}\n' for line in body.strip('\n').splitlines())
    return f'{node}:\n  ros__parameters:\n{lines}'


def _load_err(tmp_path, body: str) -> ParamsError:
    p = _write(tmp_path, 'bad.yaml', _params_file(body))
    with pytest.raises(ParamsError) as info:
        load_params_file(p)
    assert info.value.file == str(p)
    assert str(p) in str(info.value)
    return info.value


# ---------------------------------------------------------------- rcl agreement

VALID = """\
# every value type, nested mappings, and the scalars PyYAML types differently
/**:
  ros__parameters:
    scenario:
      name: probe_test
      dt: 1e-3
      big: 1E5
      half: .5
      neg: -2.
      description: "Kamali et al. 2017, eq. (55)"
    plant:
      n: 3
      a_d: [-0.1, 0.4, 0.4,
            0.1, -0.7, 0.3,
            0.2, 0.3, 0.1]
      gains: [1e-3, 2.5e+2, .5]
      sign_d: [1, -1]
      flags: [true, no, On]
      names: [u11, 'u12', "010"]
      octal: 010
      hex: 0x1F
      limit: .inf
      huge: 99999999999999999999
    text: "1.0"
    empty: ''
    tagged_str: !!str yes
    tagged_float: !!float 1
    block: |-
      42
    y: n
probe:
  ros__parameters:
    plant:
      n: 4
/**/probe:
  ros__parameters:
    extra: 1.5
/other:
  ros__parameters:
    plant.n: 7
/ns:
  probe:
    ros__parameters:
      in_ns: true
"""

# rclpy applies every matching section in file order, wildcard or not.
ORDER = """\
probe:
  ros__parameters: {a: 1, b: 1}
/**:
  ros__parameters: {a: 2}
/probe:
  ros__parameters: {b: 3}
"""

# Files both rcl and the loader refuse (for empty ones, the node refuses them).
INVALID = {
    'nested_list': 'a: [[1.0, 2.0], [3.0, 4.0]]',
    'empty_list': 'a: []',
    'mixed_int_float': 'a: [1, 2.0]',
    'mixed_float_int': 'a: [1.0, 2]',
    'non_numeric_in_float_list': 'a: [1.0, abc, 2.0]',
    'empty_value': 'a:',
    'empty_mapping': 'p: {}',
    'alias': 'a: &x 1.0\nb: *x',
}


@needs_rclpy
def test_rcl_agrees_with_loader(tmp_path):
    """Valid files give a node exactly the loader's values; invalid ones are refused by both."""
    valid = _write(tmp_path, 'valid.yaml', VALID)
    order = _write(tmp_path, 'order.yaml', ORDER)
    pf, po = load_params_file(valid), load_params_file(order)
    # the loader's reading, spelled out (PyYAML would say '1e-3', True, ...)
    p = pf.params_for('probe')
    assert p['scenario.dt'] == 1e-3 and type(p['scenario.dt']) is float
    assert p['scenario.big'] == 1e5 and p['scenario.half'] == 0.5 and p['scenario.neg'] == -2.0
    assert p['plant.n'] == 4 and p['plant.sign_d'] == [1, -1]
    assert p['plant.flags'] == [True, False, True]
    assert p['plant.names'] == ['u11', 'u12', '010']
    assert p['plant.octal'] == 8 and p['plant.hex'] == 31 and p['plant.limit'] == math.inf
    assert p['plant.huge'] == 1e20 and type(p['plant.huge']) is float
    assert p['text'] == '1.0' and p['empty'] == '' and p['tagged_str'] == 'yes'
    assert p['tagged_float'] == 1 and type(p['tagged_float']) is int
    assert p['block'] == 42 and p['y'] is False and p['extra'] == 1.5
    assert 'in_ns' not in p
    assert pf.params_for(None)['plant.n'] == 3 and 'extra' not in pf.params_for(None)
    assert pf.params_for('/ns/probe')['in_ns'] is True
    assert pf.params_for('other')['plant.n'] == 7
    assert po.params_for('probe') == {'a': 2, 'b': 3}

    bad = {}
    for name, body in INVALID.items():
        path = _write(tmp_path, f'{name}.yaml', _params_file(body))
        with pytest.raises(ParamsError):
            load_params_file(path)
        bad[name] = path
    bad['bad_node_name'] = _write(tmp_path, 'bad_node_name.yaml',
                                  '1probe:\n  ros__parameters:\n    a: 1\n')
    bad['empty_document'] = _write(tmp_path, 'empty_document.yaml', '---\n')
    for name in ('bad_node_name', 'empty_document'):
        with pytest.raises(ParamsError):
            load_params_file(bad[name])

    rt = _write(tmp_path, 'roundtrip.yaml', to_params_yaml(ROUND_TRIP))
    good = [(valid, pf, '/probe'), (valid, pf, '/ns/probe'), (valid, pf, '/other'),
            (valid, pf, '/elsewhere/probe'), (valid, pf, '/nobody'), (order, po, '/probe'),
            (rt, load_params_file(rt), '/probe')]
    jobs = [_job(path, fqn) for path, _, fqn in good] + [_job(path, '/probe')
                                                         for path in bad.values()]
    results = _rcl_probe(jobs)
    for (path, loaded, fqn), job, result in zip(good, jobs, results):
        _assert_agrees(job, result, loaded, fqn)
    for name, result in zip(bad, results[len(good):]):
        assert not result['ok'], f'rcl accepted {name}: {result}'


@needs_rclpy
@pytest.mark.parametrize(
    'path', CONFIGS or [pytest.param(None, marks=pytest.mark.skip(reason='no config/*.yaml'))],
    ids=lambda p: p.name if p else 'none')
def test_config_files_load_and_rcl_agrees(path):
    """Every shipped scenario file loads and a node reads it with identical values."""
    pf = load_params_file(path)
    assert pf.nodes
    names = {'/probe'} | {('' if n.startswith('/') else '/') + n
                          for n in pf.nodes if '*' not in n}
    fqns = sorted(names)
    results = _rcl_probe([_job(path, fqn) for fqn in fqns])
    for fqn, result in zip(fqns, results):
        _assert_agrees({'file': str(path)}, result, pf, fqn)


# ---------------------------------------------------------------- loader rejections


def test_nested_list_is_refused(tmp_path):
    """No nested lists, not even the one-element kind rcl silently flattens."""
    for body in ('plant:\n  a_d: [[1.0, 2.0], [3.0, 4.0]]', 'plant:\n  a_d: [[1.0, 2.0]]'):
        err = _load_err(tmp_path, body)
        assert err.key == 'plant.a_d' and 'plant.a_d' in str(err)
        assert 'expected' in str(err) and 'nested' in err.expected


def test_empty_list_is_refused(tmp_path):
    """An empty list has no type for rcl; the node would refuse it."""
    err = _load_err(tmp_path, 'plant:\n  x0: []')
    assert err.key == 'plant.x0' and 'expected' in str(err) and 'non-empty' in err.expected
    assert err.found == [] and err.line == 4


def test_mixed_int_float_list_is_refused(tmp_path):
    """Refuse [1, 2.0] as rcl does, saying how to fix it."""
    err = _load_err(tmp_path, 'controller:\n  gamma: [250.0, 20]')
    assert err.key == 'controller.gamma' and 'expected' in str(err)
    assert 'write 20.0 instead of 20' in err.expected and err.found == [250.0, 20]


def test_non_numeric_entry_in_float_list_is_refused(tmp_path):
    """A word among floats makes a mixed list in the file and a type error in validate."""
    err = _load_err(tmp_path, 'plant:\n  a: [1.0, abc, 2.0]')
    assert err.key == 'plant.a' and 'expected' in str(err)
    schema = {'plant.a': Field('float[]', size=3)}
    with pytest.raises(ParamsError) as info:
        validate({'plant.a': [1.0, 'abc', 2.0]}, schema, 'f.yaml')
    assert info.value.key == 'plant.a' and 'expected' in str(info.value)
    assert 'element [1]' in info.value.expected and info.value.found == 'abc'


@pytest.mark.parametrize('body, key', [
    ('a: [{x: 1}]', 'a'),                   # rcl: a.x = [1]
    ('a: ~', 'a'),                          # rcl: the string '~'
    ('a: null', 'a'),                       # rcl: the string 'null'
    ('a: 1\na: 2.0', 'a'),                  # rcl: INTEGER 2?? (first type, last value)
    ('a:\n  b: 1\na.b: 2', 'a.b'),          # the same parameter twice
    ('1: 2.0', '1'),                        # a key that reads as a number
    ('true: 2.0', 'true'),                  # a key that reads as a bool
    ('a: ""\nb:', 'b'),                     # no value
    ('p: {}', 'p'),                         # an empty mapping leaves p unset
])
def test_loader_refusals_name_the_key(tmp_path, body, key):
    """What rcl refuses or misreads is refused with the key named."""
    err = _load_err(tmp_path, body)
    assert err.key == key and f': {key}: expected ' in str(err)


def test_structure_refusals(tmp_path):
    """The top level and node levels must be node-name mappings holding ros__parameters."""
    cases = {
        '---\n': '<top level>',
        '- a\n': '<top level>',
        'probe: 5\n': '<node probe>',
        'probe:\n  ros__parameters: 5\n': '<node probe> ros__parameters',
        'probe:\n  ros__parameters: {a: 1}\n  other: 2\n': '<node probe>',
        'probe:\n  ros__parameter: {a: 1}\n': '<node probe/ros__parameter/a>',
        '1probe:\n  ros__parameters: {a: 1}\n': '<node 1probe>',
        '/ns//probe:\n  ros__parameters: {a: 1}\n': '<node /ns//probe>',
        'a: [1\n': '<line 2>',
    }
    for text, key in cases.items():
        with pytest.raises(ParamsError) as info:
            load_params_text(text, 'f.yaml')
        assert info.value.key == key, text
        assert str(info.value).startswith(f'f.yaml: {key}: expected ')


def test_rcl_scalar_typing():
    """Scalars are typed by rcl's rules, not PyYAML's."""
    cases = {
        '1': 1, '-7': -7, '+3': 3, '0x1F': 31, '010': 8, '08': 8.0, '1.0': 1.0, '1e-3': 1e-3,
        '1E5': 1e5, '.5': 0.5, '-2.': -2.0, '0x1p3': 8.0, '.inf': math.inf, '-.Inf': -math.inf,
        'inf': math.inf, 'yes': True, 'Off': False, 'y': True, 'N': False, 'abc': 'abc',
        '1_000': '1_000', '1e': '1e', '1e999': '1e999', '1e-310': '1e-310', '0.0e-400': 0.0,
        '9223372036854775807': 2 ** 63 - 1, '9223372036854775808': 9223372036854775808.0,
        '+.nan': '+.nan', '~': '~', 'null': 'null', 'TRUE': True, 'tRue': 'tRue',
    }
    for text, want in cases.items():
        got = rcl_scalar(text)
        assert got == want and type(got) is type(want), text
    assert math.isnan(rcl_scalar('.nan')) and math.isnan(rcl_scalar('nan(1)'))
    assert rcl_scalar('1', quoted=True) == '1' and rcl_scalar('1', str_tag=True) == '1'


def test_params_error_format():
    """The message is 'file: key: expected E, found F!r'."""
    err = ParamsError('a.yaml', 'plant.n', 'an integer', 'three')
    assert str(err) == "a.yaml: plant.n: expected an integer, found 'three'"
    assert isinstance(err, ValueError) and err.found == 'three' and err.line is None
    assert repr(MISSING) == '<missing>'


def test_missing_file():
    """A file that cannot be read is a ParamsError too."""
    with pytest.raises(ParamsError) as info:
        load_params_file('/nonexistent/x.yaml')
    assert info.value.key == '<file>'


# ---------------------------------------------------------------- schema

SCHEMA = {
    'scenario.name': Field('str'),
    'scenario.dt': Field('float', min=0.0, min_exclusive=True, max=1.0),
    'plant.n': Field('int', min=1, max=64),
    'plant.a_d': Field('float[]', size=lambda p: p['plant.n'] ** 2),
    'plant.x0': Field('float[]', size=lambda p: p['plant.n']),
    'plant.x_history': Field('float[]', required=False, size=lambda p: p['plant.n']),
    'controller.kind': Field('str', required=False, default='adaptive',
                             choices=['adaptive', 'frozen', 'fixed']),
    'controller.sign_d': Field('int[]', required=False, choices=[-1, 1]),
    'controller.gains': Field('float[]', required=False, default=[1.0, 2.0], min=0.0),
    'report.enabled': Field('bool', required=False, default=True),
    'report.threshold': Field('float', required=False, default=1e-2, finite=True),
    'report.limit': Field('float', required=False, default=math.inf, finite=False),
}

GOOD = {
    'scenario.name': 'test', 'scenario.dt': 1e-3, 'plant.n': 2,
    'plant.a_d': [1.0, 0.0, 0.0, 1.0], 'plant.x0': [0.1, 0.2],
}


def _verr(params, schema=SCHEMA) -> ParamsError:
    with pytest.raises(ParamsError) as info:
        validate(params, schema, 'f.yaml')
    assert str(info.value).startswith('f.yaml: ')
    return info.value


def test_validate_fills_defaults_in_schema_order():
    """A complete dict in schema order; optional fields without default are None."""
    out = validate(dict(GOOD), SCHEMA, 'f.yaml')
    assert list(out) == list(SCHEMA)
    assert out['controller.kind'] == 'adaptive' and out['plant.x_history'] is None
    assert out['controller.gains'] == [1.0, 2.0] and out['report.enabled'] is True
    assert out['report.limit'] == math.inf
    out['controller.gains'].append(3.0)
    assert SCHEMA['controller.gains'].default == [1.0, 2.0]  # a copy was filled in
    assert validate(validate(dict(GOOD), SCHEMA), SCHEMA) == validate(dict(GOOD), SCHEMA)


def test_wrong_list_size():
    """A size computed from an int field is enforced."""
    err = _verr(dict(GOOD, **{'plant.a_d': [1.0, 0.0, 1.0]}))
    assert err.key == 'plant.a_d' and 'plant.a_d' in str(err) and 'expected' in str(err)
    assert 'a list of 4 elements (this one has 3)' in err.expected
    err = _verr(dict(GOOD, **{'plant.x_history': [0.0]}))
    assert err.key == 'plant.x_history'
    err = _verr({'a': [1.0]}, {'a': Field('float[]', size=2)})
    assert err.key == 'a' and '2 elements' in err.expected


def test_unknown_key_suggests_closest():
    """An unknown key names itself and the closest known key."""
    err = _verr(dict(GOOD, **{'plant.a_dd': [1.0]}))
    assert err.key == 'plant.a_dd' and 'expected' in str(err)
    assert "did you mean 'plant.a_d'?" in err.expected
    err = _verr(dict(GOOD, zzz=1))
    assert err.key == 'zzz' and 'no known parameter is close' in err.expected


def test_missing_required_key():
    """A required key that is absent (or None) is named, found <missing>."""
    params = dict(GOOD)
    del params['scenario.dt']
    err = _verr(params)
    assert err.key == 'scenario.dt' and 'expected' in str(err) and err.found is MISSING
    assert str(err).endswith('found <missing>')
    err = _verr(dict(GOOD, **{'plant.n': None}))
    assert err.key == 'plant.n'


def test_int_for_float_field(tmp_path):
    """An int in the file where a float is expected: refused, with the hint to write 1.0."""
    p = _write(tmp_path, 's.yaml', _params_file(
        'scenario: {name: x, dt: 1}\nplant: {n: 1, a_d: [1.0], x0: [0.0]}'))
    err = _verr(load_params_file(p).params_for(None))
    assert err.key == 'scenario.dt' and 'expected' in str(err)
    assert 'write 1.0 instead of 1' in err.expected and err.found == 1
    err = _verr(dict(GOOD, **{'plant.x0': [0, 1]}))
    assert err.key == 'plant.x0' and 'element [0]' in err.expected
    assert 'write 0.0 instead of 0' in err.expected


def test_other_type_errors():
    """Bools are not ints, lists are not scalars, strings are not numbers, and so on."""
    for key, value in [('plant.n', True), ('plant.n', 2.0), ('scenario.name', 3),
                       ('report.enabled', 1), ('plant.x0', 0.5), ('scenario.dt', [1e-3]),
                       ('controller.sign_d', [1.0])]:
        err = _verr(dict(GOOD, **{key: value}))
        assert err.key == key and 'expected' in str(err), (key, value)


def test_range_choices_finite():
    """Ranges (element-wise for lists), choices and finiteness."""
    for key, value, word in [
        ('scenario.dt', 0.0, '> 0.0'), ('scenario.dt', 2.0, '<= 1.0'),
        ('plant.n', 0, '>= 1'), ('controller.gains', [1.0, -1.0], 'element [1]'),
        ('controller.kind', 'adaptve', "one of 'adaptive'"),
        ('controller.sign_d', [1, 0], 'one of -1, 1'),
        ('report.threshold', math.nan, 'finite'), ('scenario.dt', math.inf, 'finite'),
    ]:
        err = _verr(dict(GOOD, **{key: value}))
        assert err.key == key and word in err.expected, (key, value, err)
    assert validate(dict(GOOD, **{'report.limit': -math.inf}), SCHEMA)['report.limit'] < 0


def test_field_checks_itself():
    """Schema mistakes fail when the schema is built."""
    for kwargs in [{'kind': 'double'}, {'kind': 'float', 'size': 3},
                   {'kind': 'str', 'min': 0.0}, {'kind': 'float', 'default': 1},
                   {'kind': 'str', 'choices': ['a'], 'default': 'b'}]:
        with pytest.raises(ValueError):
            Field(**kwargs)


# ---------------------------------------------------------------- overrides


def test_apply_overrides_good_cases():
    """KEY=VALUE typed as rcl types a file; ints promoted for float fields."""
    base = dict(GOOD)
    before = json.dumps(base)
    out = apply_overrides(base, [
        'scenario.dt=1e-3', 'plant.x0=[1, 2.5]', 'controller.gains = [0.5, .25]',
        'report.enabled=false', 'scenario.name=yes', 'plant.n=3', 'report.threshold=1',
        "controller.kind='fixed'", 'controller.sign_d=[1, -1]',
    ], SCHEMA)
    assert json.dumps(base) == before  # input unchanged
    assert out['scenario.dt'] == 1e-3 and type(out['scenario.dt']) is float
    assert out['plant.x0'] == [1.0, 2.5] and all(type(v) is float for v in out['plant.x0'])
    assert out['controller.gains'] == [0.5, 0.25] and out['report.enabled'] is False
    assert out['scenario.name'] == 'yes' and out['plant.n'] == 3
    assert out['report.threshold'] == 1.0 and type(out['report.threshold']) is float
    assert out['controller.kind'] == 'fixed' and out['controller.sign_d'] == [1, -1]
    assert apply_overrides(base, ['scenario.name=a: b'], SCHEMA)['scenario.name'] == 'a: b'
    # sizes given as callables are validate()'s job, with the overridden n
    with pytest.raises(ParamsError) as info:
        validate(out, SCHEMA, '--set')
    assert info.value.key == 'plant.a_d'


def test_apply_overrides_refusals():
    """Unknown keys, malformed items and wrong types are named."""
    with pytest.raises(ParamsError) as info:
        apply_overrides(GOOD, ['plant.a_dd=[1.0]'], SCHEMA)
    err = info.value
    assert err.file == '--set' and err.key == 'plant.a_dd' and "'plant.a_d'" in err.expected
    for item, key in [('plant.n', 'plant.n'), ('plant.n=1.5', 'plant.n'),
                      ('plant.x0=0.5', 'plant.x0'), ('scenario.dt=[1.0]', 'scenario.dt'),
                      ('plant.x0=[]', 'plant.x0'), ('plant.x0=[[1.0]]', 'plant.x0'),
                      ('scenario.dt=', 'scenario.dt'), ('scenario.dt=abc', 'scenario.dt'),
                      ('scenario.dt=-1.0', 'scenario.dt'), ('plant.x0=[1.0', 'plant.x0')]:
        with pytest.raises(ParamsError) as info:
            apply_overrides(GOOD, [item], SCHEMA, source='cli')
        assert info.value.key == key and info.value.file == 'cli', item


# ---------------------------------------------------------------- writing

ROUND_TRIP = {
    'scenario.name': 'kamali2017',
    'scenario.dt': 1e-3,
    'scenario.duration': 200.0,
    'scenario.tiny': 1e-300,
    'scenario.big': 1e20,
    'scenario.neg_zero': -0.0,
    'scenario.limit': math.inf,
    'plant.n': 3,
    'plant.a': [float(i) for i in range(40)],
    'plant.sign_d': [1, -1],
    'plant.flags': [True, False],
    'plant.words': ['yes', '1.0', 'u11', "it's", 'a: b', '', 'null', 'é', 'tab\tnew\nline'],
    'strings.yes': 'yes',
    'strings.num': '1.0',
    'strings.octal': '010',
    'strings.empty': '',
    'strings.y': 'y',
    'strings.nan': 'nan',
    'a': 1.0,
    'a.b': 2.0,
    'odd key.with space': 'x',
    '1': 'numeric key',
}


def test_round_trip(tmp_path):
    """to_params_yaml then load_params_file gives the same dict, types included."""
    text = to_params_yaml(ROUND_TRIP)
    assert text.startswith('/**:\n  ros__parameters:\n')
    assert 'duration: 200.0\n' in text and 'n: 3\n' in text
    assert max(len(line) for line in text.splitlines()) <= 99
    path = _write(tmp_path, 'rt.yaml', text)
    back = load_params_file(path).params_for(None)
    assert _enc_dict(back) == _enc_dict(ROUND_TRIP)
    named = load_params_text(to_params_yaml({'x': 1.5}, node='/ns/probe'))
    assert named.nodes == {'/ns/probe': {'x': 1.5}}
    assert to_params_yaml({'x': None, 'y': 1}) == '/**:\n  ros__parameters:\n    y: 1\n'
    assert load_params_text(to_params_yaml({})).nodes == {'/**': {}}
    for bad in ({'x': []}, {'x': [1, 2.0]}, {'x': {'a': 1}}, {'': 1.0}):
        with pytest.raises(ParamsError):
            to_params_yaml(bad)


def test_round_trip_of_validated_config():
    """A shipped scenario survives validate-free dump and reload unchanged."""
    for path in CONFIGS:
        params = load_params_file(path).params_for(None)
        again = load_params_text(to_params_yaml(params), 'dump').params_for(None)
        assert _enc_dict(again) == _enc_dict(params), path


def _enc_dict(d):
    return {k: _enc(v) for k, v in d.items()}
