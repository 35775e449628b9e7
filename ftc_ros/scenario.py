"""Scenario files: one ROS 2 params file that every node and the offline engine read.

A scenario is a standard params file (``/**: ros__parameters: ...``) so that
``ros2 run ftc_ros <node> --ros-args --params-file config/kamali2017.yaml``
works for every node, and the same file drives ``ftc-ros run``. This module
holds the schema (every key, its type, size and range) and turns a validated
parameter dict into typed objects (:class:`KamaliScenario`).

Conventions (rcl's parser): matrices are flat row-major float lists with their
sizes given by other keys; schedules are parallel lists; signals of time are
strings parsed by :mod:`ftc_ros.core.expr`. Write floats with a decimal point
(``1.0``): a node declares them as double parameters and rcl refuses an int
there.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from .core.actuators import MODE_ALIASES, LOSS_OF_EFFECTIVENESS, FailureSpec, mode_from_name
from .core.expr import ExprError, Signal, VectorSignal
from .params import Field, ParamsError, apply_overrides, load_params_file, validate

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

KAMALI_SCHEMA: Dict[str, Field] = {
    'scenario.name': Field('str', doc='scenario name used in reports'),
    'scenario.system': Field('str', choices=['kamali'], doc='which plant/controller family'),
    'scenario.description': Field('str', required=False, default='', doc='free text'),
    'scenario.dt': Field('float', min=1e-6, max=1.0, doc='control period in s'),
    'scenario.duration': Field('float', min=0.0, min_exclusive=True, max=1e6,
                               doc='run length in s'),
    'plant.n': Field('int', min=1, max=64, doc='number of states'),
    'plant.num_inputs': Field('int', min=1, max=64, doc='number of actuators N'),
    'plant.num_outputs': Field('int', min=1, max=16, doc='number of outputs M (= groups)'),
    'plant.num_disturbances': Field('int', min=0, max=16, required=False, default=0,
                                    doc='number of disturbance channels'),
    'plant.a': Field('float[]', size=lambda p: p['plant.n'] ** 2, doc='A, row-major n x n'),
    'plant.a_d': Field('float[]', size=lambda p: p['plant.n'] ** 2,
                       doc='A_d (delayed-state matrix), row-major n x n'),
    'plant.b': Field('float[]', size=lambda p: p['plant.n'] * p['plant.num_inputs'],
                     doc='B, row-major n x N'),
    'plant.b_f': Field('float[]', required=False, default=None,
                       size=lambda p: p['plant.n'] * p['plant.num_disturbances'],
                       doc='B_f, row-major n x n_f (omit when num_disturbances is 0)'),
    'plant.c': Field('float[]', size=lambda p: p['plant.num_outputs'] * p['plant.n'],
                     doc='C, row-major M x n'),
    'plant.x0': Field('float[]', size=lambda p: p['plant.n'], doc='x(0)'),
    'plant.x_history': Field('float[]', required=False, default=None,
                             size=lambda p: p['plant.n'],
                             doc='x(t) for t < 0 (default: x0)'),
    'plant.delay': Field('str', doc='d(t), expression in t'),
    'plant.delay_max': Field('float', min=0.0, max=1e4, doc='bound on d(t) (history length)'),
    'plant.disturbance': Field('str[]', required=False, default=None,
                               size=lambda p: p['plant.num_disturbances'],
                               doc='f(t), one expression per channel'),
    'plant.divergence_bound': Field('float', required=False, default=1.0e6, min=0.0,
                                    min_exclusive=True,
                                    doc='|x|_inf beyond which the run ends as diverged'),
    'actuators.names': Field('str[]', size=lambda p: p['plant.num_inputs'],
                             doc='actuator names, in input order'),
    'actuators.groups': Field('int[]', size=lambda p: p['plant.num_inputs'], min=0,
                              doc='group (0-based) of each actuator (equal control, eq. (8))'),
    'actuators.lower_limits': Field('float[]', required=False, default=None,
                                    size=lambda p: p['plant.num_inputs'],
                                    doc='lower limit per actuator (default -1e9)'),
    'actuators.upper_limits': Field('float[]', required=False, default=None,
                                    size=lambda p: p['plant.num_inputs'],
                                    doc='upper limit per actuator (default 1e9)'),
    **FAILURE_SCHEMA,
    'reference.r': Field('str[]', size=lambda p: p['plant.num_outputs'],
                         doc='reference input r(t), one expression per output'),
    'reference.a_m': Field('float[]', size=lambda p: p['plant.num_outputs'], min=0.0,
                           min_exclusive=True, doc='W_m(s) = diag(1/(s + a_m))'),
    'reference.y_m0': Field('float[]', required=False, default=None,
                            size=lambda p: p['plant.num_outputs'], doc='y_m(0) (default 0)'),
    'controller.kind': Field('str', required=False, default='adaptive',
                             choices=['adaptive', 'frozen', 'fixed'],
                             doc='adaptive law, adaptation frozen at freeze_time, or fixed'),
    'controller.lambda': Field('float[]', doc='Lambda(s) coefficients, highest power first '
                               '(monic, degree nu0 - 1 >= 1)'),
    'controller.gamma': Field('float[]', size=lambda p: p['plant.num_outputs'], min=0.0,
                              min_exclusive=True, doc='adaptation gains Gamma_i (eq. (43))'),
    'controller.gamma_i': Field('float[]', size=lambda p: p['plant.num_outputs'], min=0.0,
                                doc='robust integral gains gamma_Ii (eq. (43))'),
    'controller.sign_d': Field('int[]', size=lambda p: p['plant.num_outputs'], choices=[-1, 1],
                               doc='sign(d_ai) of the SDU factor D_a (assumption A6)'),
    'controller.robust': Field('str', required=False, default='abs',
                               choices=['abs', 'signed', 'none'],
                               doc='robust integral term: of |e| (abs), of e, or none'),
    'controller.robust_boundary': Field('float', required=False, default=0.0, min=0.0,
                                        doc='boundary layer phi: sat(e/phi) replaces sign(e) '
                                            'in the robust term (0 = sign, as in the paper)'),
    'controller.theta0': Field('str', required=False, default='zero',
                               choices=['zero', 'nominal'],
                               doc='initial estimates: zero or nominal model matching'),
    'controller.freeze_time': Field('float', required=False, default=50.0, min=0.0,
                                    doc='frozen baseline: adaptation stops at this time'),
    'report.recovery_threshold': Field('float', required=False, default=1e-2, min=0.0,
                                       min_exclusive=True,
                                       doc='|e| under which a failure counts as recovered'),
    'report.baselines': Field('str[]', required=False, default=None,
                              choices=['frozen', 'fixed'],
                              doc='baselines run beside the main controller in reports'),
}


def _nfail(p: dict) -> int:
    names = p.get('failures.actuators')
    return len(names) if names else 0


class ScenarioError(ValueError):
    """A scenario that cannot be built (message names the file and the key)."""


@dataclass
class KamaliScenario:
    """Typed Kamali 2017 scenario (eq. (1), (5), (8), (12), (37), (43))."""

    file: str
    params: Dict[str, object]
    name: str
    dt: float
    dt_ns: int
    duration: float
    A: np.ndarray
    Ad: np.ndarray
    B: np.ndarray
    Bf: np.ndarray
    C: np.ndarray
    x0: np.ndarray
    x_hist: np.ndarray
    delay: Signal
    delay_max: float
    disturbance: VectorSignal
    bound: float
    actuator_names: List[str]
    groups: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    failures: List[FailureSpec]
    reference: VectorSignal
    a_m: np.ndarray
    y_m0: np.ndarray
    kind: str
    lam: np.ndarray
    gamma: np.ndarray
    gamma_i: np.ndarray
    sign_d: np.ndarray
    robust: str
    robust_boundary: float
    theta0: str
    freeze_time: float
    recovery_threshold: float
    baselines: List[str] = field(default_factory=list)
    text: str = ''

    system = 'kamali'

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def N(self) -> int:
        """Number of actuators."""
        return self.B.shape[1]

    @property
    def M(self) -> int:
        """Number of outputs (= groups)."""
        return self.C.shape[0]

    @property
    def nu0(self) -> int:
        """nu0 = deg Lambda + 1 (A3)."""
        return self.lam.shape[0]

    def with_params(self, overrides: Dict[str, object]) -> 'KamaliScenario':
        """A copy with some parameters replaced (validated again)."""
        p = dict(self.params)
        p.update(overrides)
        return build_scenario(p, self.file, self.text)


def _signal(expr: str, key: str, file: str) -> Signal:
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


def build_scenario(p: Dict[str, object], file: str = '<memory>', text: str = '') -> KamaliScenario:
    """Typed scenario from a validated flat parameter dict (raises ScenarioError)."""
    p = validate(dict(p), KAMALI_SCHEMA, file)
    n, N, M = p['plant.n'], p['plant.num_inputs'], p['plant.num_outputs']
    nd = p['plant.num_disturbances']
    if nd > 0 and (p['plant.b_f'] is None or p['plant.disturbance'] is None):
        raise ScenarioError(f'{file}: plant.b_f / plant.disturbance: expected both with '
                            f'num_disturbances = {nd}, found missing')
    from .core.timebase import dt_to_ns
    try:
        dt_ns = dt_to_ns(p['scenario.dt'])
    except ValueError as exc:
        raise ScenarioError(f'{file}: scenario.{exc}')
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
    lam = np.asarray(p['controller.lambda'], dtype=float)
    if lam.shape[0] < 2 or lam[0] != 1.0:
        raise ScenarioError(f'{file}: controller.lambda: expected a monic polynomial of degree '
                            f'>= 1 (first coefficient 1.0), found {lam.tolist()}')
    if np.any(np.roots(lam).real >= 0):
        raise ScenarioError(f'{file}: controller.lambda: expected a Hurwitz polynomial, found '
                            f'roots {np.roots(lam).tolist()}')
    failures = parse_failures(p, names, file)
    delay = _signal(p['plant.delay'], 'plant.delay', file)
    dist_texts = p['plant.disturbance'] or []
    for i, s in enumerate(dist_texts):
        _signal(s, f'plant.disturbance[{i}]', file)
    for i, s in enumerate(p['reference.r']):
        _signal(s, f'reference.r[{i}]', file)
    bf = (np.asarray(p['plant.b_f'], float).reshape(n, nd) if nd else np.zeros((n, 0)))
    x0 = np.asarray(p['plant.x0'], float)
    return KamaliScenario(
        file=file, params=p, name=p['scenario.name'], dt=dt_ns / 1e9, dt_ns=dt_ns,
        duration=p['scenario.duration'],
        A=np.asarray(p['plant.a'], float).reshape(n, n),
        Ad=np.asarray(p['plant.a_d'], float).reshape(n, n),
        B=np.asarray(p['plant.b'], float).reshape(n, N), Bf=bf,
        C=np.asarray(p['plant.c'], float).reshape(M, n), x0=x0,
        x_hist=np.asarray(p['plant.x_history'], float) if p['plant.x_history'] else x0.copy(),
        delay=delay, delay_max=p['plant.delay_max'], disturbance=VectorSignal(dist_texts),
        bound=p['plant.divergence_bound'], actuator_names=names, groups=groups,
        lower=lower, upper=upper, failures=failures,
        reference=VectorSignal(p['reference.r']), a_m=np.asarray(p['reference.a_m'], float),
        y_m0=np.asarray(p['reference.y_m0'] or [0.0] * M, float),
        kind=p['controller.kind'], lam=lam, gamma=np.asarray(p['controller.gamma'], float),
        gamma_i=np.asarray(p['controller.gamma_i'], float),
        sign_d=np.asarray(p['controller.sign_d'], float), robust=p['controller.robust'],
        robust_boundary=p['controller.robust_boundary'],
        theta0=p['controller.theta0'], freeze_time=p['controller.freeze_time'],
        recovery_threshold=p['report.recovery_threshold'],
        baselines=list(p['report.baselines'] or []), text=text)


def load_with(path, overrides: Optional[Sequence[str]], schema, build):
    """Read a scenario file, apply ``KEY=VALUE`` overrides against ``schema``, ``build`` it.

    ``build(params, path, text)`` validates and returns the scenario object.
    """
    path = str(path)
    params = load_params_file(path).params_for(None)
    if overrides:
        params = apply_overrides(params, list(overrides), schema)
    return build(params, path, Path(path).read_text())


def load_scenario(path, overrides: Optional[Sequence[str]] = None) -> KamaliScenario:
    """Read, validate and build a scenario file; ``overrides`` are ``KEY=VALUE`` strings."""
    return load_with(path, overrides, KAMALI_SCHEMA, build_scenario)


def load_any_scenario(path, overrides: Optional[Sequence[str]] = None):
    """Load a scenario of any system (dispatch on ``scenario.system``)."""
    path = str(path)
    pf = load_params_file(path)
    params = pf.params_for(None)
    system = params.get('scenario.system', 'kamali')
    if system == 'cooperating_arms':
        from .arms_scenario import load_arms_scenario
        return load_arms_scenario(path, overrides)
    if system != 'kamali':
        raise ScenarioError(f'{path}: scenario.system: expected one of kamali, cooperating_arms, '
                            f'found {system!r}')
    return load_scenario(path, overrides)


__all__ = ['load_any_scenario', 'KAMALI_SCHEMA', 'KamaliScenario', 'ScenarioError',
           'ParamsError', 'build_scenario', 'load_scenario']
