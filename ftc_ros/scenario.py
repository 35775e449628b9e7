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

from .core.actuators import MODE_ALIASES, LOSS_OF_EFFECTIVENESS, FailureSpec, mode_from_name
from .core.expr import ExprError, Signal
from .params import Field, ParamsError, apply_overrides, load_params_file

BIG = 1.0e9

_MODES = sorted(MODE_ALIASES)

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
}

def _nfail(p: dict) -> int:
    names = p.get('failures.actuators')
    return len(names) if names else 0


class ScenarioError(ValueError):
    """A scenario that cannot be built (message names the file and the key)."""


def parse_signal(expr: str, key: str, file: str) -> Signal:
    """A signal of time from the expression of ``key`` (a ScenarioError naming it otherwise)."""
    try:
        return Signal(expr)
    except ExprError as exc:
        raise ScenarioError(f'{file}: {key}: expected an expression in t, found {expr!r}: {exc}')


def parse_failures(p: Dict[str, object], names: Sequence[str], file: str) -> List[FailureSpec]:
    """The failure schedule (parallel lists ``failures.*``) as FailureSpecs, checked."""
    failures = []
    fa = p['failures.actuators'] or []
    for key in ('failures.modes', 'failures.values', 'failures.times'):
        if fa and p[key] is None:
            raise ScenarioError(f'{file}: {key}: expected {len(fa)} entries (one per failure), '
                                f'found missing')
    for i, act in enumerate(fa):
        if act not in names:
            raise ScenarioError(f'{file}: failures.actuators[{i}]: expected one of '
                                f'{", ".join(names)}, found {act!r}')
        mode = mode_from_name(p['failures.modes'][i])
        val = p['failures.values'][i]
        if mode == LOSS_OF_EFFECTIVENESS and not 0.0 < val < 1.0:
            raise ScenarioError(f'{file}: failures.values[{i}]: expected a loss-of-effectiveness '
                                f'factor in (0, 1), found {val}')
        dur = p['failures.durations'][i] if p['failures.durations'] else 0.0
        failures.append(FailureSpec(names.index(act), mode, val, p['failures.times'][i], dur))
    return failures


def load_with(path, overrides: Optional[Sequence[str]], schema, build):
    """Read a scenario file, apply ``KEY=VALUE`` overrides against ``schema``, ``build`` it.

    ``build(params, path, text)`` validates and returns the scenario object.
    """
    path = str(path)
    params = load_params_file(path).params_for(None)
    if overrides:
        params = apply_overrides(params, list(overrides), schema)
    return build(params, path, Path(path).read_text())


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
    return system.build_scenario(params, file, text)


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


__all__ = ['BIG', 'FAILURE_SCHEMA', 'ScenarioError', 'ParamsError', 'build_scenario',
           'common_schema', 'load_scenario', 'load_with', 'parse_actuators', 'parse_failures',
           'parse_signal', 'scenario_dt_ns']

