"""Scenario files for the cooperating manipulators (the second system of ftc_ros).

Same conventions as :mod:`ftc_ros.scenario` (one ROS 2 params file read by
every node and by the offline engine; flat row-major float lists, parallel
lists for schedules, floats written with a decimal point). The common keys
(``scenario.*``, ``actuators.*``, ``failures.*``, ``report.recovery_threshold``,
``controller.kind``) mean what they mean for Kamali; the rest describe the
arms, the object, the reference move and the adaptive law of eq. (13)-(16)
(``docs/cooperating_arms.md``).

Per-arm lists are arm-major: entry i n + k belongs to arm i + 1, joint/link
k + 1; actuators are ordered the same way and their group is the arm index.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

from ...core.actuators import FailureSpec
from ...params import Field, ParamsError, validate
from ...scenario import (FAILURE_SCHEMA, ScenarioError, SensorFaults, common_schema,
                         modification_params, modification_schema, load_with,
                         parse_actuators, parse_failures, parse_sensor_faults, parse_variants,
                         scenario_dt_ns)
N_C = 3

def _m(p):
    return p['arms.count']


def _mn(p):
    return p['arms.count'] * p['arms.joints']


ARMS_SCHEMA: Dict[str, Field] = {
    **common_schema('cooperating_arms'),
    'arms.count': Field('int', min=1, max=8, doc='number of arms m'),
    'arms.joints': Field('int', choices=[3],
                         doc='revolute joints per arm n (3: J_i square for the pose x, y, phi)'),
    'arms.bases': Field('float[]', size=lambda p: 2 * _m(p),
                        doc='base position (x, y) of each arm, m x 2 row-major (m)'),
    'arms.base_angles': Field('float[]', required=False, default=None, size=_m,
                              doc='direction from which joint 1 is measured, per arm '
                                  '(rad, default 0)'),
    'arms.elbows': Field('int[]', size=_m, choices=[-1, 1],
                         doc='inverse-kinematics branch: sign of joint 2 per arm'),
    'arms.link_lengths': Field('float[]', size=_mn, min=0.0, min_exclusive=True,
                               doc='link lengths l_ik (m), arm-major'),
    'arms.link_masses': Field('float[]', size=_mn, min=0.0, doc='link masses (kg), arm-major'),
    'arms.link_com': Field('float[]', size=_mn,
                           doc='centre of mass along each link from its joint (m)'),
    'arms.link_com_lateral': Field('float[]', required=False, default=None, size=_mn,
                                   doc='centre of mass across each link, to its left '
                                       '(m, default 0)'),
    'arms.link_inertias': Field('float[]', size=_mn, min=0.0,
                                doc='link inertias about their centres of mass (kg m^2)'),
    'arms.grasp_offsets': Field('float[]', size=lambda p: 2 * _m(p),
                                doc='grasp point of each arm in the object frame, m x 2 (m)'),
    'arms.grasp_angles': Field('float[]', size=_m,
                               doc='end-effector orientation relative to the object (rad)'),
    'object.mass': Field('float', min=0.0, min_exclusive=True, doc='object mass (kg)'),
    'object.inertia': Field('float', min=0.0, min_exclusive=True,
                            doc='object inertia about its centre of mass (kg m^2)'),
    'object.length': Field('float', required=False, default=0.0, min=0.0,
                           doc='object length (m, for drawings; the grasp offsets place the '
                               'arms)'),
    'object.pose0': Field('float[]', required=False, default=None, size=3,
                          doc='initial pose (x, y, phi) of the centre of mass '
                              '(default reference.start)'),
    'object.velocity0': Field('float[]', required=False, default=None, size=3,
                              doc='initial velocity (default 0)'),
    'plant.gravity': Field('float[]', required=False, default=[0.0, -9.81], size=2,
                           doc='gravity in the plane of motion (m/s^2)'),
    'plant.divergence_bound': Field('float', required=False, default=100.0, min=0.0,
                                    min_exclusive=True,
                                    doc="|(x_c, x_c')|_inf beyond which the run ends as diverged"),
    'plant.singularity_threshold': Field('float', required=False, default=1.0e-3, min=0.0,
                                         min_exclusive=True,
                                         doc='|det J_i| / (l_i1 l_i2) under which an arm counts '
                                             'as singular'),
    'actuators.names': Field('str[]', size=_mn, doc='actuator (joint) names, arm-major'),
    'actuators.groups': Field('int[]', size=_mn, min=0, doc='arm index (0-based) of each joint'),
    'actuators.lower_limits': Field('float[]', required=False, default=None, size=_mn,
                                    doc='lower torque limit per joint (default -1e9)'),
    'actuators.upper_limits': Field('float[]', required=False, default=None, size=_mn,
                                    doc='upper torque limit per joint (default 1e9)'),
    **FAILURE_SCHEMA,
    'reference.start': Field('float[]', size=3, doc='start pose (x, y, phi) of the move'),
    'reference.goal': Field('float[]', size=3, doc='goal pose (x, y, phi) of the move'),
    'reference.start_time': Field('float', required=False, default=0.0, min=0.0,
                                  doc='time at which the move starts (s)'),
    'reference.move_time': Field('float', min=0.0, min_exclusive=True,
                                 doc='duration of the quintic move (s); the goal is held after'),
    'controller.kind': Field('str', required=False, default='adaptive',
                             choices=['adaptive', 'computed_torque'],
                             doc='adaptive law (13)-(16), or failure-unaware computed torque'),
    'controller.lambda': Field('float[]', size=N_C, min=0.0, min_exclusive=True,
                               doc='Lambda = diag(...) of eq. (10)'),
    'controller.k0': Field('float[]', size=N_C, min=0.0, min_exclusive=True,
                           doc='K_0 = diag(...): feedback gain (initial K estimate of the '
                               'failure-free pattern)'),
    'controller.gamma_theta': Field('float', min=0.0, doc='Gamma_theta_j = gamma_theta I (14)'),
    'controller.gamma_rho': Field('float', min=0.0, doc='Gamma_rho_j = gamma_rho I (15)'),
    'controller.gamma_k': Field('float', min=0.0, doc='gamma_jil = gamma_k (16)'),
    'controller.theta0_scale': Field('float', required=False, default=1.0, min=0.0,
                                     doc='initial theta estimate of the failure-free pattern: '
                                         'this factor times the true theta_z'),
    **modification_schema(
        'eq. (14)-(16) (theta, rho and K alike)', 'Gamma Theta', '|r_z| (eq. (10))',
        'theta_j (n m), rho_j (n m), K_j (n m), actuator order', lambda p: 3 * _mn(p),
        'docs/cooperating_arms.md'),
    'controller.max_failures': Field('int', required=False, default=None, min=0,
                                     doc='largest failure set the law carries '
                                         '(default n m - n_c)'),
    'controller.prune_threshold': Field('float', required=False, default=0.02, min=0.0,
                                        max=1.0,
                                        doc='drop patterns whose s_min/s_max of '
                                            'E^T (I - sigma) falls below this on the path'),
    'controller.prune_samples': Field('int', required=False, default=1001, min=2, max=100000,
                                      doc='path samples for the pruning and the checks'),
    'report.recovery_threshold': Field('float', required=False, default=1e-3, min=0.0,
                                       min_exclusive=True,
                                       doc='|e| under which a failure counts as recovered'),
    'report.baselines': Field('str[]', required=False, default=None,
                              choices=['computed_torque'],
                              doc='baselines run beside the main controller in reports'),
}


@dataclass
class ArmsScenario(SensorFaults):
    """Typed cooperating-arms scenario (docs/cooperating_arms.md)."""

    SENSED = 'x'     # the law feeds back the object's state (sensor faults act on x)

    file: str
    params: Dict[str, object]
    name: str
    description: str
    dt: float
    dt_ns: int
    duration: float
    m: int
    n: int
    lengths: np.ndarray           # (m, n)
    masses: np.ndarray            # (m, n)
    com: np.ndarray               # (m, n)
    com_lateral: np.ndarray       # (m, n)
    inertias: np.ndarray          # (m, n)
    bases: np.ndarray             # (m, 2)
    base_angles: np.ndarray       # (m,)
    elbows: np.ndarray            # (m,)
    grasp_offsets: np.ndarray     # (m, 2)
    grasp_angles: np.ndarray      # (m,)
    object_mass: float
    object_inertia: float
    object_length: float
    x0: np.ndarray                # (6,) initial (x_c, x_c')
    gravity: np.ndarray           # (2,)
    bound: float
    sing_tol: float
    actuator_names: List[str]
    groups: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    failures: List[FailureSpec]
    ref_start: np.ndarray
    ref_goal: np.ndarray
    ref_start_time: float
    ref_move_time: float
    kind: str
    lam: np.ndarray
    k0: np.ndarray
    gamma_theta: float
    gamma_rho: float
    gamma_k: float
    theta0_scale: float
    max_failures: int
    prune_threshold: float
    prune_samples: int
    recovery_threshold: float
    baselines: List[str] = field(default_factory=list)
    text: str = ''
    modification: str = 'none'
    sigma: Optional[float] = None
    e_mod_nu: Optional[float] = None
    projection_bounds: Optional[np.ndarray] = None
    dead_zone: Optional[float] = None

    system = 'cooperating_arms'
    state_names = ['x', 'y', 'phi', 'x_dot', 'y_dot', 'phi_dot']
    output_names = ['x', 'y', 'phi']

    @property
    def N(self) -> int:
        """Number of actuators (joints) n m."""
        return self.m * self.n

    @property
    def n_c(self) -> int:
        """Task-space dimension."""
        return N_C

    def with_params(self, overrides: Dict[str, object]) -> 'ArmsScenario':
        """A copy with some parameters replaced (validated again)."""
        p = dict(self.params)
        p.update(overrides)
        return build_arms_scenario(p, self.file, self.text)


def _arr(p, key, shape, default=0.0):
    val = p[key]
    if val is None:
        return np.full(shape, default, dtype=float)
    return np.asarray(val, dtype=float).reshape(shape)


def build_arms_scenario(p: Dict[str, object], file: str = '<memory>',
                        text: str = '') -> ArmsScenario:
    """Typed scenario from a flat parameter dict (validated here; raises ScenarioError)."""
    p = validate(dict(p), ARMS_SCHEMA, file)
    m, n = p['arms.count'], p['arms.joints']
    N = m * n
    dt_ns = scenario_dt_ns(p, file)
    groups = np.asarray(p['actuators.groups'], dtype=np.int64)
    want = np.repeat(np.arange(m), n)
    if not np.array_equal(groups, want):
        raise ScenarioError(f'{file}: actuators.groups: expected the arm index of each joint, '
                            f'arm-major ({want.tolist()}), found {groups.tolist()}')
    names, groups, lower, upper = parse_actuators(p, file, N, m)
    failures = parse_failures(p, names, file)
    parse_sensor_faults(p, ArmsScenario.state_names, file)   # checked now, built on use
    parse_variants(p, ARMS_SCHEMA, file)
    max_f = p['controller.max_failures']
    if max_f is None:
        max_f = N - N_C
    if max_f > N - N_C:
        raise ScenarioError(f'{file}: controller.max_failures: expected at most n m - n_c = '
                            f'{N - N_C} (at least n_c working actuators), found {max_f}')
    start = np.asarray(p['reference.start'], float)
    pose0 = np.asarray(p['object.pose0'], float) if p['object.pose0'] else start.copy()
    vel0 = np.asarray(p['object.velocity0'], float) if p['object.velocity0'] else np.zeros(3)
    shp = (m, n)
    return ArmsScenario(
        file=file, params=p, name=p['scenario.name'], description=p['scenario.description'],
        dt=dt_ns / 1e9, dt_ns=dt_ns, duration=p['scenario.duration'], m=m, n=n,
        lengths=_arr(p, 'arms.link_lengths', shp), masses=_arr(p, 'arms.link_masses', shp),
        com=_arr(p, 'arms.link_com', shp), com_lateral=_arr(p, 'arms.link_com_lateral', shp),
        inertias=_arr(p, 'arms.link_inertias', shp), bases=_arr(p, 'arms.bases', (m, 2)),
        base_angles=_arr(p, 'arms.base_angles', (m,)),
        elbows=np.asarray(p['arms.elbows'], dtype=float),
        grasp_offsets=_arr(p, 'arms.grasp_offsets', (m, 2)),
        grasp_angles=_arr(p, 'arms.grasp_angles', (m,)),
        object_mass=p['object.mass'], object_inertia=p['object.inertia'],
        object_length=p['object.length'], x0=np.concatenate([pose0, vel0]),
        gravity=np.asarray(p['plant.gravity'], float), bound=p['plant.divergence_bound'],
        sing_tol=p['plant.singularity_threshold'], actuator_names=names, groups=groups,
        lower=lower, upper=upper, failures=failures, ref_start=start,
        ref_goal=np.asarray(p['reference.goal'], float),
        ref_start_time=p['reference.start_time'], ref_move_time=p['reference.move_time'],
        kind=p['controller.kind'], lam=np.asarray(p['controller.lambda'], float),
        k0=np.asarray(p['controller.k0'], float), gamma_theta=p['controller.gamma_theta'],
        gamma_rho=p['controller.gamma_rho'], gamma_k=p['controller.gamma_k'],
        theta0_scale=p['controller.theta0_scale'], max_failures=int(max_f),
        prune_threshold=p['controller.prune_threshold'],
        prune_samples=p['controller.prune_samples'], **modification_params(p, ARMS_SCHEMA, file),
        recovery_threshold=p['report.recovery_threshold'],
        baselines=list(p['report.baselines'] or []), text=text)


def load_arms_scenario(path, overrides: Optional[Sequence[str]] = None) -> ArmsScenario:
    """Read, validate and build an arms scenario file; ``overrides`` are ``KEY=VALUE`` strings."""
    return load_with(path, overrides, ARMS_SCHEMA, build_arms_scenario)


__all__ = ['ARMS_SCHEMA', 'ArmsScenario', 'ScenarioError', 'ParamsError',
           'build_arms_scenario', 'load_arms_scenario']
