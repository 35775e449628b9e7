"""Kamali 2017 scenario files: the schema of every key and the typed scenario.

The keys and their meaning (eq. (1), (5), (8), (12), (37), (43) of the paper)
are in ``docs/kamali2017.md``; the conventions are :mod:`ftc_ros.scenario`'s.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from ...core.actuators import FailureSpec
from ...core.expr import Signal, VectorSignal
from ...params import Field, validate
from ...scenario import (FAILURE_SCHEMA, ScenarioError, SensorFaults, common_schema,
                         modification_params, modification_schema,
                         parse_actuators, parse_failures, parse_sensor_faults, parse_signal,
                         parse_variants,
                         scenario_dt_ns)

KAMALI_SCHEMA: Dict[str, Field] = {
    **common_schema('kamali'),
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
    'controller.substeps': Field('int', required=False, default=1, min=1, max=1000,
                                 doc='sub-steps S per control period: v_o is computed once per '
                                     'period (the plant holds it), then the filters H_M(s), '
                                     'the regressor and the estimates advance in S steps of '
                                     'dt/S with e, y, r held (1 = one step per period)'),
    **modification_schema(
        'the adaptive law (43) and of the integral term (integral: the same leak, clip or '
        'freeze)', 'Gamma_i theta_i', '|e|', 'theta_1 .. theta_M, then the integral vector',
        lambda p: p['plant.num_outputs'] + 1, 'docs/kamali2017.md'),
    'controller.freeze_time': Field('float', required=False, default=50.0, min=0.0,
                                    doc='frozen baseline: adaptation stops at this time'),
    'report.recovery_threshold': Field('float', required=False, default=1e-2, min=0.0,
                                       min_exclusive=True,
                                       doc='|e| under which a failure counts as recovered'),
    'report.baselines': Field('str[]', required=False, default=None,
                              choices=['frozen', 'fixed'],
                              doc='baselines run beside the main controller in reports'),
}


@dataclass
class KamaliScenario(SensorFaults):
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
    substeps: int = 1
    modification: str = 'none'
    sigma: Optional[float] = None
    e_mod_nu: Optional[float] = None
    projection_bounds: Optional[np.ndarray] = None
    dead_zone: Optional[float] = None
    baselines: List[str] = field(default_factory=list)
    text: str = ''

    system = 'kamali'

    @property
    def state_names(self) -> List[str]:
        """x1 .. xn."""
        return [f'x{i + 1}' for i in range(self.n)]

    @property
    def output_names(self) -> List[str]:
        """y1 .. yM."""
        return [f'y{i + 1}' for i in range(self.M)]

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


def build_scenario(p: Dict[str, object], file: str = '<memory>', text: str = '') -> KamaliScenario:
    """Typed scenario from a validated flat parameter dict (raises ScenarioError)."""
    p = validate(dict(p), KAMALI_SCHEMA, file)
    n, N, M = p['plant.n'], p['plant.num_inputs'], p['plant.num_outputs']
    nd = p['plant.num_disturbances']
    if nd > 0 and (p['plant.b_f'] is None or p['plant.disturbance'] is None):
        raise ScenarioError(f'{file}: plant.b_f / plant.disturbance: expected both with '
                            f'num_disturbances = {nd}, found missing')
    dt_ns = scenario_dt_ns(p, file)
    names, groups, lower, upper = parse_actuators(p, file, N, M)
    lam = np.asarray(p['controller.lambda'], dtype=float)
    if lam.shape[0] < 2 or lam[0] != 1.0:
        raise ScenarioError(f'{file}: controller.lambda: expected a monic polynomial of degree '
                            f'>= 1 (first coefficient 1.0), found {lam.tolist()}')
    if np.any(np.roots(lam).real >= 0):
        raise ScenarioError(f'{file}: controller.lambda: expected a Hurwitz polynomial, found '
                            f'roots {np.roots(lam).tolist()}')
    failures = parse_failures(p, names, file)
    parse_sensor_faults(p, [f'y{i + 1}' for i in range(M)], file)   # checked now, built on use
    parse_variants(p, KAMALI_SCHEMA, file)
    delay = parse_signal(p['plant.delay'], 'plant.delay', file)
    dist_texts = p['plant.disturbance'] or []
    for i, s in enumerate(dist_texts):
        parse_signal(s, f'plant.disturbance[{i}]', file)
    for i, s in enumerate(p['reference.r']):
        parse_signal(s, f'reference.r[{i}]', file)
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
        substeps=p['controller.substeps'], **modification_params(p, KAMALI_SCHEMA, file),
        recovery_threshold=p['report.recovery_threshold'],
        baselines=list(p['report.baselines'] or []), text=text)
