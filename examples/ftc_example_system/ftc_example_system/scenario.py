"""Scenario files of the example system: the schema of every key and the typed scenario.

The keys (``plant.*``, ``actuators.*``, ``failures.*``, ``reference.*``,
``controller.*``, ``report.*``) and the equations they parametrise are in the
package's ``README.md``. The conventions (flat row-major matrices, parallel
failure lists, signals of time as strings, floats with a decimal point) are
ftc_ros's (:mod:`ftc_ros.scenario`).

What the closed loop needs beyond the file -- the zero-order-hold
discretisation, the Lyapunov matrix P, the nominal matching gains -- is
computed once per scenario object (:attr:`ExampleScenario.design`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Dict, List

import numpy as np
from ftc_ros.core.actuators import FailureSpec
from ftc_ros.core.expr import VectorSignal
from ftc_ros.params import Field, validate
from ftc_ros.scenario import (FAILURE_SCHEMA, ScenarioError, common_schema, parse_actuators,
                             parse_failures, scenario_dt_ns)

#: the value of ``scenario.system`` (and the entry-point name)
SYSTEM_NAME = 'example_mrac'

#: actuator limits when the file gives none
SCHEMA: Dict[str, Field] = {
    **common_schema(SYSTEM_NAME),
    'plant.n': Field('int', min=1, max=16, doc='number of states n (= number of outputs M)'),
    'plant.num_inputs': Field('int', min=1, max=64, doc='number of actuators N'),
    'plant.num_outputs': Field('int', min=1, max=16, doc='number of outputs M (= groups)'),
    'plant.a': Field('float[]', size=lambda p: p['plant.n'] ** 2, doc='A, row-major n x n'),
    'plant.b': Field('float[]', size=lambda p: p['plant.n'] * p['plant.num_inputs'],
                     doc='B, row-major n x N (one column per actuator)'),
    'plant.c': Field('float[]', size=lambda p: p['plant.num_outputs'] * p['plant.n'],
                     doc='C, row-major M x n (square and invertible)'),
    'plant.x0': Field('float[]', size=lambda p: p['plant.n'], doc='x(0)'),
    'plant.divergence_bound': Field('float', required=False, default=1.0e6, min=0.0,
                                    min_exclusive=True,
                                    doc='|x|_inf beyond which the run ends as diverged'),
    'actuators.names': Field('str[]', size=lambda p: p['plant.num_inputs'],
                             doc='actuator names, in input order'),
    'actuators.groups': Field('int[]', size=lambda p: p['plant.num_inputs'], min=0,
                              doc='group (0-based output channel) of each actuator; the '
                                  'actuators of a group get the same command'),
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
                           min_exclusive=True,
                           doc="reference model y_m' = -a_m y_m + a_m r, per output"),
    'reference.y_m0': Field('float[]', required=False, default=None,
                            size=lambda p: p['plant.num_outputs'], doc='y_m(0) (default 0)'),
    'controller.kind': Field('str', required=False, default='adaptive',
                             choices=['adaptive', 'fixed'],
                             doc='MRAC, or the gains frozen at the nominal matching values'),
    'controller.gamma_x': Field('float', min=0.0, doc='adaptation gain Gamma_x of K_x'),
    'controller.gamma_r': Field('float', min=0.0, doc='adaptation gain Gamma_r of K_r'),
    'controller.gamma_b': Field('float', required=False, default=0.0, min=0.0,
                                doc='adaptation gain gamma_b of the bias k_b (0: no bias term)'),
    'controller.q': Field('float[]', required=False, default=None,
                          size=lambda p: p['plant.num_outputs'], min=0.0, min_exclusive=True,
                          doc='diagonal of Q in A_m^T P + P A_m = -Q (default 1)'),
    'controller.sign': Field('int[]', required=False, default=None,
                             size=lambda p: p['plant.num_outputs'], choices=[-1, 1],
                             doc='known sign of each diagonal entry of Lambda (default +1)'),
    'controller.k0': Field('str', required=False, default='nominal',
                           choices=['nominal', 'zero'],
                           doc='initial gains: nominal matching (healthy actuators) or zero'),
    'report.recovery_threshold': Field('float', required=False, default=2e-2, min=0.0,
                                       min_exclusive=True,
                                       doc='||e|| under which a failure counts as recovered'),
    'report.baselines': Field('str[]', required=False, default=None, choices=['fixed'],
                              doc='baselines run beside the main controller in reports'),
}


@dataclass
class Design:
    """What the closed loop computes once from a scenario (equations: README.md).

    Output coordinates z = y = C x (C invertible): z' = A_z z + B_z Lambda u_g.
    """

    Phi: np.ndarray          # exp(A dt)                      (n x n)
    Gam: np.ndarray          # int_0^dt exp(A s) ds B         (n x N), zero-order hold
    B_nom: np.ndarray        # n x M: each group's columns summed (equal control, healthy)
    A_z: np.ndarray          # C A C^-1                       (M x M)
    B_z: np.ndarray          # C B_nom                        (M x M)
    A_m: np.ndarray          # -diag(a_m)
    B_m: np.ndarray          # diag(a_m)
    P: np.ndarray            # A_m^T P + P A_m = -Q
    PBS: np.ndarray          # P B_z S, S = diag(sign)        (M x M)
    Kx0: np.ndarray          # nominal K_x: K_x^T = B_z^-1 (A_m - A_z)
    Kr0: np.ndarray          # nominal K_r: K_r^T = B_z^-1 B_m
    ref_phi: np.ndarray      # exp(-a_m dt)
    ref_gam: np.ndarray      # 1 - exp(-a_m dt)


@dataclass(eq=False)
class ExampleScenario:
    """Typed scenario of the example MRAC system."""

    file: str
    params: Dict[str, object]
    name: str
    dt: float
    dt_ns: int
    duration: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: np.ndarray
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
    gamma_x: float
    gamma_r: float
    gamma_b: float
    q: np.ndarray
    sign: np.ndarray
    k0: str
    recovery_threshold: float
    baselines: List[str] = field(default_factory=list)
    text: str = ''

    system = SYSTEM_NAME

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
    def state_names(self) -> List[str]:
        """x1 .. xn."""
        return [f'x{i + 1}' for i in range(self.n)]

    @property
    def output_names(self) -> List[str]:
        """y1 .. yM."""
        return [f'y{i + 1}' for i in range(self.M)]

    @cached_property
    def design(self) -> Design:
        """Discretisation, Lyapunov matrix and nominal gains (computed once).

        Raises ScenarioError when C or B_z = C B_nom is singular (``check`` reports it
        before anything asks for the design).
        """
        return make_design(self)

    def with_params(self, overrides: Dict[str, object]) -> 'ExampleScenario':
        """A copy with some parameters replaced (validated again)."""
        p = dict(self.params)
        p.update(overrides)
        return build_scenario(p, self.file, self.text)


def nominal_input_matrix(B, groups, M, failed=None, eff=None) -> np.ndarray:
    """The n x M matrix whose column i sums eff_j b_j over group i's live actuators."""
    out = np.zeros((B.shape[0], M))
    for j in range(B.shape[1]):
        if failed is not None and failed[j]:
            continue
        out[:, groups[j]] += (1.0 if eff is None else eff[j]) * B[:, j]
    return out


def make_design(scn: ExampleScenario) -> Design:
    """The :class:`Design` of a scenario (scipy: expm once, one Lyapunov solve)."""
    import scipy.linalg
    n, N, M = scn.n, scn.N, scn.M
    where = f'{scn.file}: plant.c'
    if np.linalg.matrix_rank(scn.C) < M:
        raise ScenarioError(f'{where}: expected an invertible C (y = C x is the fed-back '
                            f'state), found rank {np.linalg.matrix_rank(scn.C)}')
    # zero-order hold, exactly: expm([[A, B], [0, 0]] dt) = [[Phi, Gam], [0, I]]
    aug = np.zeros((n + N, n + N))
    aug[:n, :n] = scn.A
    aug[:n, n:] = scn.B
    E = scipy.linalg.expm(aug * scn.dt)
    Phi = np.ascontiguousarray(E[:n, :n])
    Gam = np.ascontiguousarray(E[:n, n:])
    B_nom = nominal_input_matrix(scn.B, scn.groups, M)
    Cinv = np.linalg.inv(scn.C)
    A_z = scn.C @ scn.A @ Cinv
    B_z = scn.C @ B_nom
    if np.linalg.matrix_rank(B_z) < M:
        raise ScenarioError(f'{scn.file}: plant.b: expected C B_nom (groups summed) '
                            f'invertible, found rank {np.linalg.matrix_rank(B_z)}')
    A_m = -np.diag(scn.a_m)
    B_m = np.diag(scn.a_m)
    P = scipy.linalg.solve_continuous_lyapunov(A_m.T, -np.diag(scn.q))
    P = 0.5 * (P + P.T)
    PBS = np.ascontiguousarray(P @ B_z @ np.diag(scn.sign.astype(float)))
    Kx0 = np.ascontiguousarray(np.linalg.solve(B_z, A_m - A_z).T)
    Kr0 = np.ascontiguousarray(np.linalg.solve(B_z, B_m).T)
    return Design(Phi=Phi, Gam=Gam, B_nom=B_nom, A_z=A_z, B_z=B_z, A_m=A_m, B_m=B_m, P=P,
                  PBS=PBS, Kx0=Kx0, Kr0=Kr0, ref_phi=np.exp(-scn.a_m * scn.dt),
                  ref_gam=-np.expm1(-scn.a_m * scn.dt))


def build_scenario(p: Dict[str, object], file: str = '<memory>',
                   text: str = '') -> ExampleScenario:
    """Typed scenario from a flat parameter dict (raises ParamsError / ScenarioError)."""
    p = validate(dict(p), SCHEMA, file)
    n, N, M = p['plant.n'], p['plant.num_inputs'], p['plant.num_outputs']
    if M != n:
        raise ScenarioError(f'{file}: plant.num_outputs: expected n = {n} (the law feeds back '
                            f'y = C x as the state, C square), found {M}')
    dt_ns = scenario_dt_ns(p, file)
    names, groups, lower, upper = parse_actuators(p, file, N, M)
    failures = parse_failures(p, names, file)
    try:
        reference = VectorSignal(p['reference.r'])
    except ValueError as exc:
        raise ScenarioError(f'{file}: reference.r: expected expressions in t, found '
                            f'{p["reference.r"]}: {exc}')
    return ExampleScenario(
        file=file, params=p, name=p['scenario.name'], dt=dt_ns / 1e9, dt_ns=dt_ns,
        duration=p['scenario.duration'],
        A=np.asarray(p['plant.a'], float).reshape(n, n),
        B=np.asarray(p['plant.b'], float).reshape(n, N),
        C=np.asarray(p['plant.c'], float).reshape(M, n),
        x0=np.asarray(p['plant.x0'], float), bound=p['plant.divergence_bound'],
        actuator_names=names, groups=groups, lower=lower, upper=upper, failures=failures,
        reference=reference, a_m=np.asarray(p['reference.a_m'], float),
        y_m0=np.asarray(p['reference.y_m0'] or [0.0] * M, float),
        kind=p['controller.kind'], gamma_x=p['controller.gamma_x'],
        gamma_r=p['controller.gamma_r'], gamma_b=p['controller.gamma_b'],
        q=np.asarray(p['controller.q'] or [1.0] * M, float),
        sign=np.asarray(p['controller.sign'] or [1] * M, dtype=np.int64),
        k0=p['controller.k0'], recovery_threshold=p['report.recovery_threshold'],
        baselines=list(p['report.baselines'] or []), text=text)
