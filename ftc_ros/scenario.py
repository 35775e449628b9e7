"""Scenario files: one ROS 2 params file that every node and the offline engine read.

A scenario is a standard params file (``/**: ros__parameters: ...``) so that
``ros2 run ftc_ros <node> --ros-args --params-file SCENARIO.yaml`` works for
every node, and the same file drives ``ftc-ros run``. Its ``scenario.system``
key names the system (:mod:`ftc_ros.systems`), whose schema types and bounds
every other key and whose builder turns the validated dict into its scenario
object. What every system shares lives here: the failure schedule's keys, the
error type, the file loader.

Conventions (rcl's parser): matrices are flat row-major float lists with their
sizes given by other keys; schedules are parallel lists; signals of time are
strings parsed by :mod:`ftc_ros.core.expr`. Write floats with a decimal point
(``1.0``): a node declares them as double parameters and rcl refuses an int
there.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .core.actuators import MODE_ALIASES, FailureSpec, mode_from_name
from .core.codes import SOURCE_SCHEDULE, TARGET_ACTUATOR, TARGET_SENSOR
from .core.faults import FaultError, check_fault
from .core.expr import ExprError, Signal
from .params import Field, ParamsError, apply_overrides, load_params_file

BIG = 1.0e9

_MODES = sorted(MODE_ALIASES)


def _wrapper_fields(prefix: str, count) -> Dict[str, Field]:
    """The optional parallel lists of intermittent faults and seeds (actuators and sensors)."""
    return {
        f'{prefix}.inner_modes': Field('str[]', required=False, default=None, size=count,
                                       choices=['', *_MODES],
                                       doc='mode intermittent: the mode switched ("" otherwise)'),
        f'{prefix}.periods': Field('float[]', required=False, default=None, size=count,
                                   min=0.0, doc='mode intermittent: period (s)'),
        f'{prefix}.duties': Field('float[]', required=False, default=None, size=count,
                                  doc='mode intermittent: on share of a period, (0, 1]'),
        f'{prefix}.random': Field('bool[]', required=False, default=None, size=count,
                                  doc='mode intermittent: each period on with probability duty'),
        f'{prefix}.seeds': Field('int[]', required=False, default=None, size=count, min=0,
                                 doc='random draws: the seed (0 = faults.seed)'),
    }


#: the failure schedule: parallel lists, the same keys for every system
FAILURE_SCHEMA: Dict[str, Field] = {
    'failures.actuators': Field('str[]', required=False, default=None,
                                doc='scheduled failures: actuator names'),
    'failures.modes': Field('str[]', required=False, default=None,
                            size=lambda p: _nfail(p), choices=_MODES,
                            doc='scheduled failures: modes'),
    'failures.values': Field('float[]', required=False, default=None,
                             size=lambda p: _nfail(p), doc='scheduled failures: values'),
    'failures.times': Field('float[]', required=False, default=None, min=0.0,
                            size=lambda p: _nfail(p), doc='scheduled failures: start times (s)'),
    'failures.durations': Field('float[]', required=False, default=None, min=0.0,
                                size=lambda p: _nfail(p),
                                doc='scheduled failures: durations (s, 0 = permanent)'),
    **_wrapper_fields('failures', lambda p: _nfail(p)),
    'sensor_faults.signals': Field('str[]', required=False, default=None,
                                   doc='scheduled sensor faults: measured signal names'),
    'sensor_faults.modes': Field('str[]', required=False, default=None,
                                 size=lambda p: _nsens(p), choices=_MODES,
                                 doc='scheduled sensor faults: modes'),
    'sensor_faults.values': Field('float[]', required=False, default=None,
                                  size=lambda p: _nsens(p),
                                  doc="scheduled sensor faults: values (the modes' parameters)"),
    'sensor_faults.values2': Field('float[]', required=False, default=None,
                                   size=lambda p: _nsens(p),
                                   doc='scheduled sensor faults: garbage upper bounds'),
    'sensor_faults.times': Field('float[]', required=False, default=None, min=0.0,
                                 size=lambda p: _nsens(p),
                                 doc='scheduled sensor faults: start times (s)'),
    'sensor_faults.durations': Field('float[]', required=False, default=None, min=0.0,
                                     size=lambda p: _nsens(p),
                                     doc='scheduled sensor faults: durations (s, 0 = permanent)'),
    **_wrapper_fields('sensor_faults', lambda p: _nsens(p)),
    'faults.seed': Field('int', required=False, default=0, min=0,
                         doc='seed of the random faults (noise, garbage, random intermittent)'),
    'report.variants': Field('str[]', required=False, default=None,
                             doc='comparison runs: each "KEY=VALUE; KEY=VALUE" overrides, run '
                                 'offline beside the main run, drawn like the baselines and '
                                 'in variants.png'),
}

def modification_schema(law: str, leak: str, error: str, groups: str, bounds_size,
                        docs: str) -> Dict[str, Field]:
    """The ``controller.modification`` keys of an adaptive law (:mod:`ftc_ros.core.modifications`).

    ``law``: what is modified; ``leak``: the estimate term a leak multiplies (``Gamma
    Theta``); ``error``: the error norm the e-modification and the dead zone use;
    ``groups``: the estimate groups in projection_bounds' order; ``bounds_size``: their
    count (a Field size); ``docs``: the docs file with the equations.
    """
    pos = {'required': False, 'default': None, 'min': 0.0, 'min_exclusive': True}
    return {
        'controller.modification': Field(
            'str', required=False, default='none',
            choices=['none', 'sigma', 'e_mod', 'projection', 'dead_zone'],
            doc=f"robust modification of {law}: none (the paper's law), sigma, e_mod, "
                f'projection or dead_zone ({docs}, "Robust modifications")'),
        'controller.sigma': Field('float', **pos, doc=f'sigma-modification: leak - sigma {leak}; '
                                                      f'needed by modification sigma'),
        'controller.e_mod_nu': Field('float', **pos,
                                     doc=f'e-modification: leak - nu {error} {leak}; needed by '
                                         f'modification e_mod'),
        'controller.projection_bounds': Field(
            'float[]', **pos, size=bounds_size,
            doc=f'projection: radius M_g of the ball |.| <= M_g of each estimate group '
                f'({groups}); needed by modification projection'),
        'controller.dead_zone': Field('float', **pos,
                                      doc=f'dead zone e0: no adaptation while {error} <= e0; '
                                          f'needed by modification dead_zone'),
    }


#: the parameter each robust modification needs
MODIFICATION_KEYS = {'sigma': 'controller.sigma', 'e_mod': 'controller.e_mod_nu',
                     'projection': 'controller.projection_bounds',
                     'dead_zone': 'controller.dead_zone'}


def modification_params(p: Dict[str, object], schema, file: str) -> Dict[str, object]:
    """The modification's fields of a typed scenario; the parameter it needs must be given."""
    import numpy as np
    mod = p['controller.modification']
    key = MODIFICATION_KEYS.get(mod)
    if key is not None and p[key] is None:
        raise ScenarioError(f'{file}: {key}: expected a value with controller.modification = '
                            f'{mod} ({schema[key].doc}), found none')
    b = p['controller.projection_bounds']
    return dict(modification=mod, sigma=p['controller.sigma'], e_mod_nu=p['controller.e_mod_nu'],
                projection_bounds=None if b is None else np.asarray(b, float),
                dead_zone=p['controller.dead_zone'])


def _nfail(p: dict) -> int:
    names = p.get('failures.actuators')
    return len(names) if names else 0


def _nsens(p: dict) -> int:
    names = p.get('sensor_faults.signals')
    return len(names) if names else 0


class ScenarioError(ValueError):
    """A scenario that cannot be built (message names the file and the key)."""


def parse_signal(expr: str, key: str, file: str) -> Signal:
    """A signal of time from the expression of ``key`` (a ScenarioError naming it otherwise)."""
    try:
        return Signal(expr)
    except ExprError as exc:
        raise ScenarioError(f'{file}: {key}: expected an expression in t, found {expr!r}: {exc}')


def _schedule(p: Dict[str, object], prefix: str, what: str, names: Sequence[str],
              target: int, file: str, force: bool = False):
    """Rows of one parallel-list schedule, checked.

    Each row: (index, mode, value, start, duration, value2, inner, period, duty, random, seed).
    """
    items = p[f'{prefix}.{what}'] or []
    need = [f'{prefix}.modes', f'{prefix}.times']
    if target == TARGET_ACTUATOR:
        need.append(f'{prefix}.values')
    for key in need:
        if items and p[key] is None:
            raise ScenarioError(f'{file}: {key}: expected {len(items)} entries (one per '
                                f'{"failure" if target == TARGET_ACTUATOR else "fault"}), '
                                f'found missing')
    kind = 'actuators' if target == TARGET_ACTUATOR else 'measured signals'

    def col(key, i, default):
        vals = p.get(f'{prefix}.{key}')
        return vals[i] if vals else default
    rows = []
    for i, name in enumerate(items):
        if name not in names:
            raise ScenarioError(f'{file}: {prefix}.{what}[{i}]: expected one of the {kind} '
                                f'{", ".join(names)}, found {name!r}')
        mode = mode_from_name(p[f'{prefix}.modes'][i])
        inner_name = col('inner_modes', i, '')
        inner = mode_from_name(inner_name) if inner_name else 0
        row = (names.index(name), mode, col('values', i, None), p[f'{prefix}.times'][i],
               col('durations', i, 0.0), col('values2', i, 0.0), inner,
               col('periods', i, 0.0), col('duties', i, 0.0), bool(col('random', i, False)),
               int(col('seeds', i, 0)))
        try:
            check_fault(target, mode, row[2], row[5], inner, row[7], row[8], row[9], row[3],
                        row[4])
        except FaultError as exc:
            key = {'inner_mode': 'inner_modes', 'period': 'periods', 'duty': 'duties',
                   'start_time': 'times', 'duration': 'durations', 'value': 'values',
                   'value2': 'values2', 'mode': 'modes', 'target': what}.get(exc.field,
                                                                             exc.field)
            raise ScenarioError(f'{file}: {prefix}.{key}[{i}]: {exc.text}')
        rows.append(row)
    return rows


def parse_failures(p: Dict[str, object], names: Sequence[str], file: str) -> List[FailureSpec]:
    """The failure schedule (parallel lists ``failures.*``) as FailureSpecs, checked."""
    return [FailureSpec(j, mode, val, t, dur, SOURCE_SCHEDULE, inner, per, duty, rnd, seed)
            for j, mode, val, t, dur, _, inner, per, duty, rnd, seed in
            _schedule(p, 'failures', 'actuators', names, TARGET_ACTUATOR, file)]


def parse_sensor_faults(p: Dict[str, object], names: Sequence[str], file: str):
    """The sensor-fault schedule (parallel lists ``sensor_faults.*``) as SensorSpecs, checked.

    ``names``: the measured signals the sensor layer acts on (the system's
    ``sensor_names``). Assumption refusals (a permanent stuck sensor, scale <= 0)
    are the checker's (``ftc-ros check``, ``--force``), not the loader's.
    """
    from .core.sensors import SensorSpec
    return [SensorSpec(j, mode, 0.0 if val is None else val, t, dur, SOURCE_SCHEDULE, v2, inner,
                       per, duty, rnd, seed)
            for j, mode, val, t, dur, v2, inner, per, duty, rnd, seed in
            _schedule(p, 'sensor_faults', 'signals', names, TARGET_SENSOR, file)]


def parse_variants(p: Dict[str, object], schema, file: str) -> List[tuple]:
    """``report.variants`` as (label, overrides dict) pairs, each checked against ``schema``.

    An entry is ``KEY=VALUE`` items separated by ``;`` (``--set`` syntax); its label is
    the entry with the ``controller.`` prefixes left out.
    """
    from .params import apply_overrides
    out = []
    for i, entry in enumerate(p.get('report.variants') or []):
        items = [x.strip() for x in str(entry).split(';') if x.strip()]
        if not items:
            raise ScenarioError(f'{file}: report.variants[{i}]: expected KEY=VALUE items, '
                                f'found {entry!r}')
        if any(x.split('=', 1)[0].strip() == 'report.variants' for x in items):
            raise ScenarioError(f'{file}: report.variants[{i}]: a variant cannot set '
                                f'report.variants')
        try:
            changed = apply_overrides(dict(p), items, schema)
        except ParamsError as exc:
            raise ScenarioError(f'{file}: report.variants[{i}]: {exc}') from None
        over = {k: v for k, v in changed.items() if p.get(k) != v or k not in p}
        out.append(('; '.join(x.replace('controller.', '') for x in items), over))
    return out


class SensorFaults:
    """Mixin of the scenario classes: the sensor layer's inputs from the ``sensor_faults.*`` keys.

    ``SENSED`` is the field the sensor layer acts on (``'y'``, or ``'x'`` where the
    controller feeds back the state); the scenario builder has checked the schedule.
    """

    SENSED = 'y'

    @property
    def sensor_names(self) -> List[str]:
        """The measured signals a sensor fault may name (the names of the sensed field)."""
        return list(self.output_names if self.SENSED == 'y' else self.state_names)

    @property
    def sensor_faults(self):
        """The scheduled sensor faults as SensorSpecs (fresh objects each time)."""
        return parse_sensor_faults(self.params, self.sensor_names, self.file)

    @property
    def faults_seed(self) -> int:
        """``faults.seed``: the seed of random faults that give none of their own."""
        return int(self.params.get('faults.seed') or 0)


def load_with(path, overrides: Optional[Sequence[str]], schema, build):
    """Read a scenario file, apply ``KEY=VALUE`` overrides against ``schema``, ``build`` it.

    ``build(params, path, text)`` validates and returns the scenario object.
    """
    path = str(path)
    params = load_params_file(path).params_for(None)
    if overrides:
        params = apply_overrides(params, list(overrides), schema)
    return check_sensor_support(build(params, path, Path(path).read_text()), path)


def check_sensor_support(scn, file: str):
    """``scn``, or a ScenarioError when it schedules sensor faults its system cannot apply.

    A system supports them with the :class:`SensorFaults` mixin on its scenario class (and
    the sensor layer in its offline loop: docs/adding_a_system.md); an outside system
    without it gets the identity sensor layer, which would ignore the schedule.
    """
    params = getattr(scn, 'params', None) or {}
    if params.get('sensor_faults.signals') and getattr(scn, 'SENSED', None) is None:
        raise ScenarioError(f'{file}: sensor_faults.signals: expected none: system '
                            f'{getattr(scn, "system", "?")} has no sensor layer (its scenario '
                            f'class lacks ftc_ros.scenario.SensorFaults)')
    return scn


#: actuator limit when the file gives none
BIG = 1.0e9


def scenario_dt_ns(p: Dict[str, object], file: str) -> int:
    """``scenario.dt`` as integer nanoseconds (a ScenarioError naming the key otherwise)."""
    from .core.timebase import dt_to_ns
    try:
        return dt_to_ns(p['scenario.dt'])
    except ValueError as exc:
        raise ScenarioError(f'{file}: scenario.{exc}')


def parse_actuators(p: Dict[str, object], file: str, N: int, M: int):
    """(names, groups, lower, upper) of the ``actuators.*`` keys, checked.

    Names unique; every group index in 0..M-1 and every group with at least one
    actuator; lower limits below upper limits (default -BIG, BIG). ``N`` is the
    number of actuators the system's schema sized the lists with.
    """
    import numpy as np
    names = list(p['actuators.names'])
    if len(set(names)) != len(names):
        raise ScenarioError(f'{file}: actuators.names: expected unique names, found {names}')
    groups = np.asarray(p['actuators.groups'], dtype=np.int64)
    if groups.max() >= M:
        raise ScenarioError(f'{file}: actuators.groups: expected group indices 0..{M - 1}, '
                            f'found {groups.tolist()}')
    missing = sorted(set(range(M)) - set(groups.tolist()))
    if missing:
        raise ScenarioError(f'{file}: actuators.groups: expected every group 0..{M - 1} to have '
                            f'an actuator, found none in {missing}')
    lower = np.asarray(p['actuators.lower_limits'] or [-BIG] * N, dtype=float)
    upper = np.asarray(p['actuators.upper_limits'] or [BIG] * N, dtype=float)
    if np.any(lower >= upper):
        raise ScenarioError(f'{file}: actuators.lower_limits: expected below upper_limits, '
                            f'found {lower.tolist()} vs {upper.tolist()}')
    return names, groups, lower, upper


def load_scenario(path, overrides: Optional[Sequence[str]] = None):
    """Read, validate and build a scenario file of any registered system.

    ``overrides`` are ``KEY=VALUE`` strings (``--set``), checked against the
    system's schema. The system is the file's ``scenario.system``.
    """
    from .systems import system_named
    path = str(path)
    params = load_params_file(path).params_for(None)
    system = system_named(params.get('scenario.system'), f'{path}: scenario.system')
    return load_with(path, overrides, system.schema, system.build_scenario)


def build_scenario(params: Dict[str, object], file: str = '<memory>', text: str = ''):
    """Typed scenario of any registered system from a flat parameter dict."""
    from .systems import system_named
    system = system_named(params.get('scenario.system'), f'{file}: scenario.system')
    return check_sensor_support(system.build_scenario(params, file, text), file)


def common_schema(system_name: str) -> Dict[str, Field]:
    """The keys every system's schema starts with (``scenario.*``)."""
    return {
        'scenario.name': Field('str', doc='scenario name used in reports'),
        'scenario.system': Field('str', choices=[system_name],
                                 doc='which plant/controller family (a registered system)'),
        'scenario.description': Field('str', required=False, default='', doc='free text'),
        'scenario.dt': Field('float', min=1e-6, max=1.0, doc='control period in s'),
        'scenario.duration': Field('float', min=0.0, min_exclusive=True, max=1e6,
                                   doc='run length in s'),
    }


__all__ = ['BIG', 'FAILURE_SCHEMA', 'ScenarioError', 'SensorFaults', 'ParamsError',
           'build_scenario', 'check_sensor_support', 'modification_params', 'modification_schema',
           'common_schema', 'load_scenario', 'load_with', 'parse_actuators', 'parse_failures',
           'parse_sensor_faults', 'parse_signal', 'parse_variants', 'scenario_dt_ns']

