"""Property-based fuzzing (hypothesis) of everything that reads user or file input.

Issue 14, "Fuzzing with hypothesis": the params loader and ``--set`` overrides,
the scenario loader, the expression parser, the bag reader on truncated or
bit-flipped MCAP files and ``InjectFailure`` requests through the real
service. Each property: only the documented error type, with a message naming
the key or the position; no input file modified; no ``eval``/``exec``/``compile``
reached from user text; bounded memory; no hang (pytest-timeout per test:
hypothesis' ``deadline`` cannot stop a hang, so it is off and the timeout
stands in for it).

Profiles: ``ci`` (the default) is seeded (``derandomize=True``, no example
database) with 200 examples per test; ``FTC_ROS_FUZZ_EXAMPLES=N`` raises the
count (N examples per test; the timeouts grow with it), ``FTC_ROS_FUZZ_PROFILE=dev``
keeps hypothesis' random search and its example database instead.
"""
from __future__ import annotations

import builtins
import contextlib
import functools
import json
import math
import os
import re
import resource
import shutil
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest

hypothesis = pytest.importorskip('hypothesis')
from hypothesis import HealthCheck, Phase, event, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from ftc_ros.bag import BagError, read_messages  # noqa: E402
from ftc_ros.core.expr import ExprError, Signal  # noqa: E402
from ftc_ros.params import ParamsError, apply_overrides, load_params_file  # noqa: E402
from ftc_ros.scenario import ScenarioError, load_scenario  # noqa: E402
from ftc_ros.systems import UnknownSystem, system_named  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KAMALI = ROOT / 'config' / 'kamali2017.yaml'
FIXTURE_BAG = ROOT / 'tests' / 'data' / 'bag_v0_cebc9ed'

# -- profiles ------------------------------------------------------------------------------

EXAMPLES = max(200, int(os.environ.get('FTC_ROS_FUZZ_EXAMPLES') or 200))
SCALE = EXAMPLES / 200          # the timeouts grow with the example count
_COMMON = dict(deadline=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.filter_too_much])
settings.register_profile('ci', derandomize=True, database=None, max_examples=EXAMPLES,
                          **_COMMON)
settings.register_profile('dev', max_examples=EXAMPLES, **_COMMON)
PROFILE = settings.get_profile(os.environ.get('FTC_ROS_FUZZ_PROFILE') or 'ci')


def fuzz(**kw) -> settings:
    """The module's profile with ``kw`` changed (applied per test, not loaded globally)."""
    return settings(PROFILE, **kw)


def timeout(seconds: float):
    """pytest-timeout for one fuzz test, scaled with the example count."""
    return pytest.mark.timeout(int(math.ceil(seconds * SCALE)))


# -- helpers -------------------------------------------------------------------------------

@contextlib.contextmanager
def no_dynamic_code():
    """``eval``, ``exec`` and ``compile`` raise inside the block (no user text gets there)."""
    saved = builtins.eval, builtins.exec, builtins.compile

    def refuse(*args, **kwargs):
        raise AssertionError(f'eval/exec/compile reached from user text: {args[:1]!r}')
    builtins.eval = builtins.exec = builtins.compile = refuse
    try:
        yield
    finally:
        builtins.eval, builtins.exec, builtins.compile = saved


def note(what: str) -> None:
    """A hypothesis event (``--hypothesis-show-statistics``), when inside a hypothesis test."""
    if hypothesis.currently_in_test_context():
        event(what)


def max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def file_stamp(path: Path) -> tuple[bytes, int]:
    return path.read_bytes(), path.stat().st_mtime_ns


LINE_RE = re.compile(r'<line (\d+)>')


def check_params_error(exc: ParamsError, file: str, items=()) -> None:
    """A ParamsError names the file and a key or a position (``<line N>``, ``<yaml>``...).

    ``items``: the ``--set`` items; an item without ``=`` is named whole (also when empty).
    """
    assert exc.file == file, (exc.file, file)
    assert exc.key or exc.key in items, exc
    assert str(exc).startswith(f'{file}: {exc.key}: expected '), str(exc)
    m = LINE_RE.fullmatch(exc.key)
    if m:
        assert exc.line == int(m.group(1)), (exc.key, exc.line)


_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(min_value=-1e3, max_value=1e3),
                    st.floats(min_value=1e6).map(lambda x: x if math.isfinite(x) else 1e308),
                    st.sampled_from([0.0, -0.0, 0.5, 1.0, -1.0, 2.0, 1e-300, 5e-324, 1e300,
                                     1.7976931348623157e308, -1e300, math.inf, -math.inf,
                                     math.nan, 1e10, 9.3e9, 60.0]))


# -- strategies: YAML text ------------------------------------------------------------------

_PLAIN_WORDS = ['1', '-7', '0x1F', '010', '08', '1e-3', '1E5', '.5', '-2.', '0x1p3', 'inf', 'nan',
                '.inf', '-.inf', '.nan', 'yes', 'No', 'on', 'true', 'False', '~', 'null', '1_000',
                '1e', '1e999', '1e-310', '9' * 30, '0x' + 'f' * 40, '0' + '7' * 30, 'nan(abc)',
                'infinity', '', 'a', 'plant.a_d', '/**', '*', '&a',
                '*a', '!!str 1', '!!float 1', '!!binary aGk=', '|', '>', '%', '@', '`', '#x',
                "'q'", '"\\u00e9"', '"\\x00"', "''", 'ros__parameters']


def yaml_scalar():
    return st.one_of(
        st.sampled_from(_PLAIN_WORDS),
        # long digit strings (past Python's int() limit of 4300 digits) and numbers
        st.sampled_from([20, 4301, 5000]).map(lambda n: '1' * n),
        st.sampled_from([20, 4400]).map(lambda n: '-' + '9' * n),
        st.integers(min_value=-(2 ** 70), max_value=2 ** 70).map(str),
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.text(max_size=20),
        st.text(max_size=20).map(lambda s: "'" + s.replace("'", "''") + "'"),
    )


def _indent(text: str, n: int) -> str:
    return '\n'.join(' ' * n + line for line in text.splitlines())


def yaml_value():
    """A YAML value as flow text: scalars, flow lists and flow maps, nested."""
    return st.recursive(
        yaml_scalar(),
        lambda inner: st.one_of(
            st.lists(inner, max_size=4).map(lambda xs: '[' + ', '.join(xs) + ']'),
            st.lists(st.tuples(yaml_scalar(), inner), max_size=3).map(
                lambda kvs: '{' + ', '.join(f'{k}: {v}' for k, v in kvs) + '}')),
        max_leaves=12)


def params_yaml():
    """Whole params-file texts: well-formed sections with random parameters, or noise."""
    key = st.one_of(st.sampled_from(['a', 'plant.n', 'scenario.dt', 'x', '1', 'true', '~',
                                     "'q'", '', 'ros__parameters', '"k"']),
                    st.text(max_size=10))
    node = st.sampled_from(['/**', 'probe', '/ns/probe', '/**/probe', '/*', '/ns/*', '1bad',
                            '/a//b', '"/**"', 'ros__parameters'])
    param = st.tuples(key, yaml_value()).map(lambda kv: f'{kv[0]}: {kv[1]}')
    section = st.tuples(node, st.lists(param, max_size=5)).map(
        lambda s: f'{s[0]}:\n  ros__parameters:\n' + _indent('\n'.join(s[1]) or '{}', 4))
    return st.one_of(
        st.lists(section, min_size=1, max_size=3).map('\n'.join),
        yaml_value(),
        st.text(max_size=200),
        st.lists(section, min_size=1, max_size=2).map('\n---\n'.join),
    )


def deep_text():
    """Deeply nested flow lists / maps / block maps, and anchors with aliases."""
    # PyYAML's scanner looks up to 1024 characters ahead at every '[': deeper text costs
    # ~0.4 s an example and no new code path; the big cases are in test_deep_yaml_regressions
    depth = st.integers(min_value=1, max_value=300)
    return st.one_of(
        depth.map(lambda d: '/**: {ros__parameters: {a: ' + '[' * d + '1' + ']' * d + '}}'),
        depth.map(lambda d: '/**: {ros__parameters: ' + '{a: ' * d + '1' + '}' * d + '}'),
        depth.map(lambda d: '[' * d),
        depth.map(lambda d: '{a: ' * d),
        st.integers(min_value=1, max_value=300).map(
            lambda d: '/**:\n  ros__parameters:\n' + ''.join(
                ' ' * (4 + 2 * i) + f'k{i}:\n' for i in range(d)) + ' ' * (4 + 2 * d) + 'v: 1'),
        st.integers(min_value=1, max_value=12).map(billion_laughs),
    )


def billion_laughs(levels: int) -> str:
    lines = ['a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]']
    for i in range(1, levels + 1):
        refs = ', '.join([f'*a{i - 1}'] * 9)
        lines.append(f'a{i}: &a{i} [{refs}]')
    return '/**:\n  ros__parameters:\n' + _indent('\n'.join(lines), 4) + '\n'


# -- 1. the params loader and the scenario loader --------------------------------------------

@pytest.fixture(scope='module', autouse=True)
def imported_first():
    """Every system and everything the loaders import lazily, imported before the patching.

    Python's import machinery calls ``compile`` on a module's first import; that is
    not user text reaching it, so it happens here, outside :func:`no_dynamic_code`.
    """
    from ftc_ros import systems
    for name in systems.registered():
        system_named(name)
    for cfg in sorted((ROOT / 'config').glob('*.yaml')):
        with contextlib.suppress(ScenarioError, ParamsError, UnknownSystem):
            load_scenario(cfg)
    Signal('sin(t)')(0.0)

@pytest.fixture(scope='module')
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp('fuzz')


def _load_file(path: Path) -> None:
    """Both loaders on ``path``: only their documented errors, and the file unchanged."""
    before = file_stamp(path)
    try:
        with no_dynamic_code():
            pf = load_params_file(path)
        # what the loader accepted is typed as rcl types it
        for sec in pf.nodes.values():
            for k, v in sec.items():
                assert k and isinstance(k, str)
                assert isinstance(v, (bool, int, float, str, list)), (k, v)
                if isinstance(v, list):
                    assert v and len({type(e) for e in v}) == 1, (k, v)
    except ParamsError as exc:
        check_params_error(exc, str(path))
    try:
        with no_dynamic_code():
            load_scenario(path)
        note('scenario: built')
    except ParamsError as exc:
        check_params_error(exc, str(path))
        note('scenario: ParamsError')
    except (ScenarioError, UnknownSystem) as exc:
        assert str(path) in str(exc), str(exc)
        note(f'scenario: {type(exc).__name__}')
    assert file_stamp(path) == before, 'the loader modified its input file'


@timeout(60)
@fuzz()
@given(text=params_yaml())
@example(text='/**:\n  ros__parameters:\n    a: ' + '1' * 5000)     # int() digit limit
@example(text='/**:\n  ros__parameters:\n    a: \x1f')    # ReaderError escaped
@example(text='/**:\n  ros__parameters:\n    a: [' + '9' * 4400 + ']')
@example(text='/**: {ros__parameters: {a: ' + '[' * 2000 + ']' * 2000 + '}}')  # recursion
def test_params_loader_on_random_yaml(fuzz_dir, text):
    path = fuzz_dir / 'random.yaml'
    path.write_text(text, encoding='utf-8', errors='surrogatepass')
    _load_file(path)


@timeout(60)
@fuzz()
@given(text=deep_text())
def test_params_loader_on_deep_nesting_and_alias_bombs(fuzz_dir, text):
    path = fuzz_dir / 'deep.yaml'
    path.write_text(text, encoding='utf-8')
    rss = max_rss_mb()
    _load_file(path)
    assert max_rss_mb() - rss < 100, 'the loader took > 100 MB more memory'


DEEP_CASES = {
    'billion laughs': billion_laughs(12),
    'flow lists 1e6 deep': '[' * 1_000_000,
    'closed flow lists 5000 deep': '/**: {ros__parameters: {a: ' + '[' * 5000 + '1' + ']' * 5000
                                   + '}}',
    'flow maps 5000 deep': '/**: {ros__parameters: ' + '{a: ' * 5000 + '1' + '}' * 5000 + '}',
    'block maps 2000 deep': '/**:\n  ros__parameters:\n' + ''.join(
        ' ' * (4 + 2 * i) + f'k{i}:\n' for i in range(2000)) + ' ' * 4004 + 'v: 1',
}


@pytest.mark.timeout(60)
@pytest.mark.parametrize('name', sorted(DEEP_CASES))
def test_deep_yaml_regressions(fuzz_dir, name):
    """RecursionError escaped the loader on these before MAX_DEPTH; memory stays bounded."""
    path = fuzz_dir / 'deep_case.yaml'
    path.write_text(DEEP_CASES[name], encoding='utf-8')
    tracemalloc.start()
    try:
        with pytest.raises(ParamsError) as info:
            load_params_file(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    check_params_error(info.value, str(path))
    assert info.value.line is not None, str(info.value)
    assert peak < 100 * 2 ** 20 + 50 * len(DEEP_CASES[name]), f'peak {peak / 2 ** 20:.0f} MiB'
    _load_file(path)


def float_text(x: float) -> str:
    """A float as a params file writes it (always typed as a double)."""
    if math.isnan(x):
        return '.nan'
    if math.isinf(x):
        return '.inf' if x > 0 else '-.inf'
    return repr(x)


def _flow(v) -> str:
    if isinstance(v, list):
        return '[' + ', '.join(_flow(e) for e in v) + ']'
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return float_text(v)
    if isinstance(v, int):
        return str(v)
    return json.dumps(v)


KAMALI_PARAMS = load_params_file(KAMALI).params_for(None)


@functools.lru_cache(maxsize=1)
def _kamali_lines() -> tuple[str, ...]:
    """The Kamali scenario as one ``dotted.key: value`` line per parameter."""
    return ('/**:', '  ros__parameters:',
            *(f'    {k}: {_flow(v)}' for k, v in KAMALI_PARAMS.items()))


def like(orig):
    """Values of the type of ``orig`` (lists: about its length, some elements kept)."""
    if isinstance(orig, list):
        elem = st.one_of(st.sampled_from(orig), like(orig[0]))
        n = len(orig)
        return st.lists(elem, min_size=max(1, n - 1), max_size=n + 1)
    if isinstance(orig, bool):
        return st.booleans()
    if isinstance(orig, float):
        return _FLOATS
    if isinstance(orig, int):
        return st.one_of(st.integers(-3, 10), st.integers(-(2 ** 63), 2 ** 63 - 1))
    words = ['kamali', 'adaptive', 'abs', 'zero', 'none', 'stuck', 'loe', 'u11', 'y1', '']
    return st.one_of(st.deferred(expr_text), st.sampled_from(words), st.text(max_size=12))


@timeout(90)
@fuzz()
@given(data=st.data())
def test_scenario_loader_on_mutated_kamali_file(fuzz_dir, data):
    """The real scenario with values, keys or lines changed: only the documented errors."""
    lines = list(_kamali_lines())
    value_lines = list(range(2, len(lines)))
    for _ in range(data.draw(st.sampled_from([1, 1, 1, 2, 3]), label='edits')):
        i = data.draw(st.sampled_from(value_lines), label='line')
        what = data.draw(st.sampled_from(['value', 'typed', 'typed', 'typed', 'typed', 'typed',
                                          'numbers', 'drop', 'dup', 'key']), label='edit')
        head, _, _ = lines[i].partition(': ')
        if what == 'value':
            lines[i] = f'{head}: {data.draw(yaml_value(), label="value")}'
        elif what == 'typed':
            # of the type the schema wants: reaches the ranges, the sizes and the builders
            orig = KAMALI_PARAMS.get(head.strip())
            if orig is not None:
                lines[i] = f'{head}: {_flow(data.draw(like(orig), label="typed"))}'
        elif what == 'numbers':
            num = st.one_of(_FLOATS.map(float_text), st.integers(-3, 10).map(str))
            text = data.draw(st.lists(num, min_size=1, max_size=10).map(
                lambda xs: '[' + ', '.join(xs) + ']'), label='numbers')
            lines[i] = f'{head}: {text}'
        elif what == 'drop':
            lines[i] = ''
        elif what == 'dup':
            lines.insert(i, lines[i])
        else:
            key = data.draw(st.text(min_size=1, max_size=12), label='key')
            pad = head[:len(head) - len(head.lstrip())]
            lines[i] = f'{pad}{key}: {lines[i].partition(": ")[2]}'
    path = fuzz_dir / 'scenario.yaml'
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    _load_file(path)


# -- 2. --set overrides ----------------------------------------------------------------------

@pytest.fixture(scope='module')
def kamali_params():
    from ftc_ros.params import validate
    schema = system_named('kamali').schema
    params = validate(load_params_file(KAMALI).params_for(None), schema, str(KAMALI))
    return schema, params


def override_items(schema):
    keys = sorted(schema)
    key = st.one_of(st.sampled_from(keys), st.sampled_from(keys).map(lambda k: k + 'x'),
                    st.text(max_size=15), st.sampled_from(['', ' ', '=', 'scenario.', '.']))
    value = st.one_of(yaml_value(), st.text(max_size=30))
    return st.one_of(
        st.tuples(key, value).map(lambda kv: f'{kv[0]}={kv[1]}'),
        st.text(max_size=30))


def test_override_regressions(kamali_params):
    schema, params = kamali_params
    for item in ('scenario.duration=' + '1' * 5000, 'failures.seeds=[' + '7' * 4400 + ']',
                 'scenario.dt=' + '[' * 5000, 'scenario.name="' + '\\' * 3 + '"',
                 'actuators.groups=\x1f'):
        with pytest.raises(ParamsError) as info:
            apply_overrides(params, [item], schema)
        check_params_error(info.value, '--set')
        assert info.value.key == item.partition('=')[0]


@timeout(60)
@fuzz()
@given(data=st.data())
def test_set_overrides(kamali_params, data):
    schema, params = kamali_params
    items = data.draw(st.lists(override_items(schema), min_size=1, max_size=3), label='items')
    snapshot = {k: (list(v) if isinstance(v, list) else v) for k, v in params.items()}
    try:
        with no_dynamic_code():
            out = apply_overrides(params, items, schema)
    except ParamsError as exc:
        check_params_error(exc, '--set', items)
        keys = {str(i).partition('=')[0].strip() for i in items}
        assert exc.key in keys or exc.key in items, (exc.key, items)
    else:
        # a valid typed value for every key set
        for item in items:
            k = item.partition('=')[0].strip()
            f = schema[k]
            v = out[k]
            base = {'float': float, 'int': int, 'bool': bool, 'str': str}[f.base]
            for e in (v if f.is_list else [v]):
                assert type(e) is base, (item, v)
                if base is float and f.finite:
                    assert math.isfinite(e), (item, v)
    assert params == snapshot, 'apply_overrides changed its input dict'


# -- 3. the expression parser -----------------------------------------------------------------

_EXPR_ATOMS = ['t', 'pi', '1', '0.5', '1e3', '.5', '2.', '1e999', 'sin', 'cos', 'exp', 'step',
               'abs', 'sqrt', 'tanh', 'sat', '(', ')', '+', '-', '*', '/', '^', '**', ' ',
               '__import__', 'eval', 'os', 'x', '[', ']', '.', ',', 'lambda', '\u0663', '\x00',
               ';', '=', '"', "'"]


def expr_text():
    return st.one_of(
        st.text(max_size=40),
        st.lists(st.sampled_from(_EXPR_ATOMS), max_size=30).map(''.join),
        st.integers(1, 3000).map(lambda d: '(' * d + 't' + ')' * d),
        st.integers(1, 3000).map(lambda d: '-' * d + 't'),
        st.integers(1, 3000).map(lambda d: 'sin(' * d + 't' + ')' * d),
        st.integers(1, 3000).map(lambda d: 't^' * d + 't'),
    )


@timeout(60)
@fuzz()
@given(text=expr_text())
@example(text='(' * 5000 + 't' + ')' * 5000)       # RecursionError escaped
@example(text='-' * 5000 + 't')
@example(text='sin(' * 3000 + 't' + ')' * 3000)
@example(text='__import__("os").system("true")')
def test_expression_parser_on_random_strings(text):
    import numpy as np
    try:
        with no_dynamic_code():
            sig = Signal(text)
    except ExprError as exc:
        msg = str(exc)
        assert 'position' in msg or 'expected a non-empty expression' in msg, msg
        return
    with no_dynamic_code():
        out = sig(np.array([0.0, 0.5, 1.0]))
    assert out.shape == (3,) and out.dtype == float


# -- 4. the bag reader ------------------------------------------------------------------------

@pytest.fixture(scope='module')
def small_bag(tmp_path_factory) -> Path:
    """A small offline bag of our own (uncompressed chunks, so flipped bits reach messages)."""
    out = tmp_path_factory.mktemp('bag') / 'run'
    env = {**os.environ, 'FTC_ROS_PROGRESS': '0'}
    proc = subprocess.run([sys.executable, '-m', 'ftc_ros.cli', 'run', str(KAMALI), '--out',
                           str(out), '--set', 'scenario.duration=0.01', '--no-baselines',
                           '--bag-compression', 'none'],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out / 'bag'


@pytest.fixture(scope='module')
def bag_sources(small_bag, tmp_path_factory) -> dict[str, Path]:
    # the checked-in fixture is copied first and never touched itself
    fixture = tmp_path_factory.mktemp('fixture') / 'bag'
    shutil.copytree(FIXTURE_BAG, fixture)
    return {'small': small_bag, 'fixture': fixture}


def _read_all(path: Path) -> None:
    """Every message decoded, then what ``ftc-ros report BAG`` reads (:func:`load_run`)."""
    from ftc_ros.bag_tools import load_run
    for topic, t, msg in read_messages(path):
        assert isinstance(topic, str) and isinstance(t, int)
        assert msg is not None
    load_run(path)      # read_info, the scenario it records, result_from_bag


@timeout(120)
@fuzz()
@given(data=st.data())
def test_bag_reader_on_truncated_or_flipped_mcap(bag_sources, fuzz_dir, data):
    src = bag_sources[data.draw(st.sampled_from(['small', 'small', 'small', 'fixture']),
                                label='bag')]
    work = fuzz_dir / 'bag'
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(src, work)
    mcap = next(work.glob('*.mcap'))
    raw = bytearray(mcap.read_bytes())
    how = data.draw(st.sampled_from(['truncate', 'flip', 'flip', 'bytes', 'meta']), label='how')
    if how == 'truncate':
        raw = raw[:data.draw(st.integers(0, len(raw) - 1), label='cut')]
    elif how == 'flip':
        for _ in range(data.draw(st.integers(1, 8), label='flips')):
            pos = data.draw(st.integers(0, len(raw) - 1), label='pos')
            raw[pos] ^= 1 << data.draw(st.integers(0, 7), label='bit')
    elif how == 'bytes':
        pos = data.draw(st.integers(0, len(raw) - 1), label='pos')
        junk = data.draw(st.binary(min_size=1, max_size=16), label='junk')
        raw[pos:pos + len(junk)] = junk
    else:
        meta = work / 'metadata.yaml'
        lines = meta.read_text().splitlines()
        i = data.draw(st.integers(0, len(lines) - 1), label='line')
        lines[i] = data.draw(st.sampled_from(['', 'x', '  - bag_9.mcap', 'relative_file_paths: 1',
                                              '- [', 'message_count: -1', '  custom_data: 7']),
                             label='meta line')
        meta.write_text('\n'.join(lines) + '\n')
    mcap.write_bytes(bytes(raw))
    stamps = {f.name: file_stamp(f) for f in work.iterdir()}
    target = data.draw(st.sampled_from([work, mcap]), label='read')
    try:
        _read_all(target)
        event(f'{how}: read')
    except BagError:
        event(f'{how}: BagError')
    assert {f.name: file_stamp(f) for f in work.iterdir()} == stamps, 'the reader wrote'


def test_fixture_bag_untouched():
    """The checked-in bag is read, never written by these tests."""
    names = sorted(f.name for f in FIXTURE_BAG.iterdir())
    assert names == ['README.md', 'bag_0.mcap', 'metadata.yaml']


# -- 5. InjectFailure through the real service --------------------------------------------

_UINT = {'uint8': 8, 'uint16': 16, 'uint32': 32, 'uint64': 64, 'byte': 8, 'octet': 8, 'char': 8}
_INT = {'int8': 8, 'int16': 16, 'int32': 32, 'int64': 64}

def field_strategy(name: str, typ: str, names: list[str]):
    """The domain of one message field, from its type string (new fields are fuzzed too)."""
    if typ == 'boolean':
        return st.booleans()
    if typ in _UINT:
        n = _UINT[typ]
        return st.one_of(st.integers(0, 20), st.integers(0, 2 ** n - 1),
                         st.sampled_from([2 ** n - 1]))
    if typ in _INT:
        n = _INT[typ]
        return st.one_of(st.integers(-2, 20), st.integers(-(2 ** (n - 1)), 2 ** (n - 1) - 1))
    if typ in ('double', 'float'):
        return _FLOATS if typ == 'double' else st.floats(width=32)
    if typ == 'string' or typ.startswith('string<'):
        return st.one_of(st.sampled_from(names), st.text(max_size=20),
                         st.text(max_size=20).filter(lambda s: '\x00' not in s))
    raise AssertionError(f'InjectFailure.{name}: no strategy for field type {typ!r}: add one')


@pytest.fixture(scope='module')
def injector_service(tmp_path_factory):
    """One failure_injector node (the Kamali scenario) and a client context of our own."""
    import rclpy
    from ament_index_python import get_package_prefix
    from ftc_msgs.msg import FailureEvent
    from ftc_msgs.srv import InjectFailure, ListActuators
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    did = 1 + (os.getpid() * 7 + 31) % 100
    exe = Path(get_package_prefix('ftc_ros')) / 'lib' / 'ftc_ros' / 'failure_injector'
    log = tmp_path_factory.mktemp('injector') / 'injector.log'
    env = {**os.environ, 'ROS_DOMAIN_ID': str(did), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    fh = open(log, 'w')
    proc = subprocess.Popen([str(exe), '--ros-args', '--params-file', str(KAMALI)], stdout=fh,
                            stderr=subprocess.STDOUT, env=env, start_new_session=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=did)
    node = None
    try:
        node = rclpy.create_node('fuzz_tester', context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        h = type('H', (), {})()
        h.proc, h.log, h.ex = proc, log, ex
        h.sensor_requests, h.events = [], []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(FailureEvent, '/sensors/requests', h.sensor_requests.append,
                                 qos)
        node.create_subscription(FailureEvent, '/failures/events', h.events.append, qos)
        h.inject = node.create_client(InjectFailure, '/failure_injector/inject')
        h.list = node.create_client(ListActuators, '/failure_injector/list')
        assert h.inject.wait_for_service(timeout_sec=60), log.read_text()
        assert h.list.wait_for_service(timeout_sec=30), log.read_text()

        def call(client, req, timeout_sec=10.0):
            fut = client.call_async(req)
            ex.spin_until_future_complete(fut, timeout_sec=timeout_sec)
            assert fut.done(), f'no response within {timeout_sec} s\n{log.read_text()[-3000:]}'
            return fut.result()

        h.call = call
        lst = call(h.list, ListActuators.Request())
        h.actuators = list(lst.names)
        h.ids = {'actuator': 0, 'sensor': None}
        yield h
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=ctx)
        if proc.poll() is None:
            proc.send_signal(2)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        fh.close()


def _listing(resp) -> tuple:
    return (list(resp.names), list(resp.groups), list(resp.modes), list(resp.values),
            list(resp.since), list(resp.lower_limits), list(resp.upper_limits), resp.message)


#: requests the Kamali injector accepts; the fuzzer changes some of their fields
VALID_REQUESTS = [
    dict(actuator='u22', mode=5, value=0.5, now=True),
    dict(actuator='u22', mode=1, value=0.0, start_time=3.0),
    dict(use_index=True, index=3, mode=7, value=2.0, start_time=1.0, duration=0.5),
    dict(actuator='u21', mode=16, inner_mode=1, value=0.5, period=1.0, duty=0.5,
         start_time=2.0, random=True, seed=5),
    dict(actuator='u11', mode=1, now=True, force=True),
    dict(target=1, sensor='y2', mode=8, value=0.05, start_time=3.0, duration=2.0),
    dict(target=1, sensor='y1', mode=11, value=0.01, now=True, seed=3),
    dict(target=1, sensor='y1', mode=12, value=-1.0, value2=1.0, duration=1.0),
    dict(target=1, sensor='y2', mode=13, value=3.0, now=True),
]


def inject_requests(names: list[str]):
    """Whole requests over every field's domain, and valid ones with some fields changed."""
    from ftc_msgs.srv import InjectFailure
    fields = InjectFailure.Request.get_fields_and_field_types()
    per_field = {k: field_strategy(k, t, names) for k, t in fields.items()}
    for base in VALID_REQUESTS:
        assert set(base) <= set(fields), set(base) - set(fields)

    @st.composite
    def mutated(draw):
        req = dict(draw(st.sampled_from(VALID_REQUESTS)))
        # accepted failures pile up (none fires: no command comes), and soon every
        # unforced actuator request breaks A1; force half of them to reach the rest
        req['force'] = req.get('force', False) or draw(st.booleans())
        for k in draw(st.lists(st.sampled_from(sorted(fields)), min_size=1, max_size=3,
                               unique=True)):
            req[k] = draw(per_field[k])
        return req
    return st.one_of(st.fixed_dictionaries(per_field), mutated(), mutated())


@timeout(150)
@fuzz(deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(data=st.data())
def test_inject_failure_requests_through_the_service(injector_service, data):
    """Random requests through ``~/inject`` (no shrinking: the node keeps state)."""
    from ftc_msgs.srv import InjectFailure, ListActuators
    h = injector_service
    assert h.proc.poll() is None, f'the injector is dead\n{h.log.read_text()[-3000:]}'
    names = h.actuators + ['y1', 'y2', '']
    fields = data.draw(inject_requests(names), label='request')
    req = InjectFailure.Request(**fields)
    before = _listing(h.call(h.list, ListActuators.Request()))
    n_sensor = len(h.sensor_requests)
    t0 = time.monotonic()
    resp = h.call(h.inject, req)
    assert time.monotonic() - t0 < 10.0
    assert h.proc.poll() is None, f'the injector died\n{h.log.read_text()[-3000:]}'
    assert isinstance(resp.message, str) and resp.message
    after = _listing(h.call(h.list, ListActuators.Request()))
    assert after == before      # nothing fires before a command step, accepted or not
    kind = 'sensor' if (req.target == 1 or req.sensor) else 'actuator'
    event(f'{kind}: {"accepted" if resp.accepted else "refused"}')
    h.ex.spin_once(timeout_sec=0.0)
    if not resp.accepted:
        # a refusal names a field, records nothing, forwards nothing and takes no event id
        assert re.match(r'[a-z_0-9 ]+[:;]|sensor \w+: |A\d', resp.message) or \
            'allowed' in resp.message, resp.message
        assert len(h.sensor_requests) == n_sensor, resp.message
        assert h.events == []
        return
    # accepted: ids count up by one per accepted request of each kind, none skipped
    last = h.ids[kind]
    if last is not None:
        assert resp.event_id == last + 1, (kind, last, resp.event_id, resp.message)
    h.ids[kind] = resp.event_id
    if kind == 'sensor':
        t_end = time.monotonic() + 5.0
        while len(h.sensor_requests) == n_sensor and time.monotonic() < t_end:
            h.ex.spin_once(timeout_sec=0.05)
        assert len(h.sensor_requests) == n_sensor + 1
        assert h.sensor_requests[-1].event_id == resp.event_id


#: these crashed the injector (OverflowError in the service callback: the step of the time
#: did not fit an int64) before faults.check_fault bounded the times with MAX_TIME
HUGE_TIME_REQUESTS = [
    dict(actuator='u22', mode=1, value=0.0, start_time=1e300, force=True),
    dict(actuator='u22', mode=1, value=0.0, start_time=10.0, duration=1e300, force=True),
    dict(actuator='u21', mode=16, inner_mode=1, value=0.5, period=1e300, duty=0.5,
         now=True, force=True),
    dict(actuator='u22', mode=5, value=0.5, start_time=1e19, force=True),
    dict(target=1, sensor='y2', mode=8, value=0.05, start_time=1e300, force=True),
]


@pytest.mark.timeout(60)
def test_inject_huge_times_are_refused(injector_service):
    from ftc_msgs.srv import InjectFailure
    h = injector_service
    for fields in HUGE_TIME_REQUESTS:
        resp = h.call(h.inject, InjectFailure.Request(**fields))
        assert not resp.accepted, (fields, resp.message)
        assert 'expected <= 1e+09 s' in resp.message, resp.message
        assert h.proc.poll() is None, h.log.read_text()[-3000:]


def test_injector_survived(injector_service):
    """After the fuzzing the injector still answers."""
    from ftc_msgs.srv import ListActuators
    h = injector_service
    assert h.proc.poll() is None, h.log.read_text()[-3000:]
    assert list(h.call(h.list, ListActuators.Request()).names) == h.actuators


# -- 6. ruff S307 (eval) ----------------------------------------------------------------------

def _ruff() -> str:
    exe = Path(sys.executable).with_name('ruff')
    return str(exe) if exe.exists() else (shutil.which('ruff') or pytest.skip('no ruff'))


def test_ruff_s307_is_on_and_the_package_passes(tmp_path):
    try:
        import tomllib
    except ModuleNotFoundError:    # Python 3.10
        tomllib = pytest.importorskip('tomli')
    cfg = tomllib.loads((ROOT / 'ruff.toml').read_text())
    lint = cfg.get('lint', {})
    selected = lint.get('select', []) + lint.get('extend-select', [])
    assert 'S307' in selected or 'S' in selected, selected
    assert 'S307' not in lint.get('ignore', [])
    for pattern, codes in lint.get('per-file-ignores', {}).items():
        assert 'S307' not in codes and 'S' not in codes, (pattern, codes)
    # the rule fires with the repository's configuration ...
    probe = tmp_path / 'probe.py'
    probe.write_text('"""Probe."""\n\nx = eval(input())\n')
    proc = subprocess.run([_ruff(), 'check', '--no-cache', '--config', str(ROOT / 'ruff.toml'),
                           str(probe)], capture_output=True, text=True)
    assert proc.returncode == 1 and 'S307' in proc.stdout, proc.stdout + proc.stderr
    # ... and the package passes with it
    proc = subprocess.run([_ruff(), 'check', '--no-cache', 'ftc_ros'], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
