"""The actuator layer: commanded v -> applied u, with failures (design.md).

Per actuator j:  u_j = sigma_j * u_bar_j + (1 - sigma_j) * k_j * v_j, clipped to
[lower_j, upper_j]. Modes (``ftc_msgs/FailureEvent.MODE_*``):

=====================  =====  ===========================================
mode                   sigma  u_bar / k
=====================  =====  ===========================================
HEALTHY                0      k = 1
STUCK                  1      u_bar = value          (a stuck failure)
LOCK_IN_PLACE          1      u_bar = u_j applied at the step before failure
FLOAT                  1      u_bar = 0
HARD_OVER              1      u_bar = upper limit (value >= 0) or lower limit
LOSS_OF_EFFECTIVENESS  0      k = value, 0 < value < 1
=====================  =====  ===========================================

Failures live in an event table; event e takes effect at the first step k
with t_k >= its start time, and, with a finite duration, is repaired
(HEALTHY) at the first step at or after start + duration. Repairs and finite
durations are offered for experiments but leave the papers' proofs, which
assume finitely many failures and none repaired.

The per-step function :func:`actuator_step` is what the failure-injector node
and the offline engine both call.
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np

# the codes are re-exported: they are the actuator layer's modes and event sources
from .codes import (FAILED_MODES, HEALTHY, LOSS_OF_EFFECTIVENESS, MODE_ALIASES,  # noqa: F401
                    MODE_NAMES, SOURCE_EXPIRED, SOURCE_NAMES, SOURCE_SCHEDULE, SOURCE_SERVICE,
                    SOURCE_WATCHDOG, STUCK, LOCK_IN_PLACE, FLOAT, HARD_OVER, mode_from_name)
from .jit import njit
from .timebase import first_step_at_or_after

EV_PENDING, EV_ACTIVE, EV_DONE, EV_CANCELLED = range(4)


#: the actuator layer's arrays as one kernel argument (limits, per-actuator state, the
#: event table, the fired list); a namedtuple, so numba caches the kernels that take it
ActBundle = namedtuple('ActBundle', 'lower upper mode ubar eff since_k owner last_u ev_k ev_end '
                                    'ev_act ev_mode ev_val ev_state fired')


@njit
def actuator_step(k, v, a, n_ev, u):
    """Apply the events due at step k, then the actuator law. Returns #events fired.

    ``a`` is the layer's :data:`ActBundle`; its first ``n_ev`` events are live.
    ``a.fired`` receives the indices of the events that changed a mode at this
    step (activations, then expiries written as -(index + 1)).
    """
    lower, upper, mode, ubar, eff, since_k, owner, last_u = (
        a.lower, a.upper, a.mode, a.ubar, a.eff, a.since_k, a.owner, a.last_u)
    ev_k, ev_end, ev_act, ev_mode, ev_val, ev_state, fired = (
        a.ev_k, a.ev_end, a.ev_act, a.ev_mode, a.ev_val, a.ev_state, a.fired)
    nf = 0
    # expiries first: an actuator repaired at k can fail again at k
    for e in range(n_ev):
        if ev_state[e] == 1 and ev_end[e] >= 0 and ev_end[e] <= k:
            ev_state[e] = 2
            j = ev_act[e]
            if owner[j] == e:
                mode[j] = 0
                ubar[j] = 0.0
                eff[j] = 1.0
                since_k[j] = k
                owner[j] = -1
                if nf < fired.shape[0]:
                    fired[nf] = -(e + 1)
                nf += 1
    for e in range(n_ev):
        if ev_state[e] == 0 and ev_k[e] <= k:
            j = ev_act[e]
            m = ev_mode[e]
            mode[j] = m
            eff[j] = 1.0
            ubar[j] = 0.0
            if m == 1:
                ubar[j] = ev_val[e]
            elif m == 2:
                ubar[j] = last_u[j]
            elif m == 4:
                ubar[j] = upper[j] if ev_val[e] >= 0.0 else lower[j]
            elif m == 5:
                eff[j] = ev_val[e]
            since_k[j] = k
            if m == 0:
                owner[j] = -1
                ev_state[e] = 2
            else:
                owner[j] = e
                ev_state[e] = 1
                if ev_end[e] >= 0 and ev_end[e] <= k:
                    ev_state[e] = 2
            if nf < fired.shape[0]:
                fired[nf] = e
            nf += 1
    for j in range(v.shape[0]):
        m = mode[j]
        if m == 1 or m == 2 or m == 3 or m == 4:
            val = ubar[j]
        else:
            val = eff[j] * v[j]
        if val < lower[j]:
            val = lower[j]
        elif val > upper[j]:
            val = upper[j]
        u[j] = val
        last_u[j] = val
    return nf


@dataclass
class FailureSpec:
    """A failure to apply: actuator index, mode, value, start time, duration (0 = permanent)."""

    actuator: int
    mode: int
    value: float = 0.0
    start_time: float = 0.0
    duration: float = 0.0
    source: int = SOURCE_SCHEDULE


class ActuatorLayer:
    """N actuators with limits, modes and an event table (the failure injector's state)."""

    def __init__(self, names: Sequence[str], groups: Sequence[int], lower, upper, dt_ns: int,
                 capacity: int = 64):
        self.names = list(names)
        self.groups = np.asarray(groups, dtype=np.int64)
        self.N = len(self.names)
        self.lower = np.asarray(lower, dtype=float).copy()
        self.upper = np.asarray(upper, dtype=float).copy()
        self.dt_ns = int(dt_ns)
        self.mode = np.zeros(self.N, dtype=np.int64)
        self.ubar = np.zeros(self.N)
        self.eff = np.ones(self.N)
        self.since_k = np.zeros(self.N, dtype=np.int64)
        self.owner = -np.ones(self.N, dtype=np.int64)
        self.last_u = np.zeros(self.N)
        self._bundle: Optional[ActBundle] = None
        self._alloc(capacity)
        self.n_ev = 0
        self.specs: List[FailureSpec] = []
        self.fired = np.zeros(4 * self.N + 8, dtype=np.int64)
        self.k = 0

    def _alloc(self, cap: int) -> None:
        old = getattr(self, 'ev_k', None)
        n = getattr(self, 'n_ev', 0)
        new = {
            'ev_k': np.zeros(cap, dtype=np.int64), 'ev_end': -np.ones(cap, dtype=np.int64),
            'ev_act': np.zeros(cap, dtype=np.int64), 'ev_mode': np.zeros(cap, dtype=np.int64),
            'ev_val': np.zeros(cap), 'ev_state': np.zeros(cap, dtype=np.int64),
        }
        if old is not None:
            for key, arr in new.items():
                arr[:n] = getattr(self, key)[:n]
        for key, arr in new.items():
            setattr(self, key, arr)
        self._bundle = None

    @property
    def bundle(self) -> ActBundle:
        """The arrays as one kernel argument (rebuilt when the event table grows)."""
        if self._bundle is None:
            self._bundle = ActBundle(*(getattr(self, f) for f in ActBundle._fields))
        return self._bundle

    def index_of(self, name: str) -> int:
        """Actuator index for a name; ValueError listing the names."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f'actuator: expected one of {", ".join(self.names)}, found {name!r}')

    def schedule(self, spec: FailureSpec) -> int:
        """Add a failure event; returns its event index."""
        if self.n_ev >= self.ev_k.shape[0]:
            self._alloc(2 * self.ev_k.shape[0])
        e = self.n_ev
        k0 = first_step_at_or_after(spec.start_time, self.dt_ns)
        self.ev_k[e] = k0
        self.ev_end[e] = (first_step_at_or_after(spec.start_time + spec.duration, self.dt_ns)
                          if spec.duration > 0 else -1)
        self.ev_act[e] = spec.actuator
        self.ev_mode[e] = spec.mode
        self.ev_val[e] = spec.value
        self.ev_state[e] = EV_PENDING
        self.specs.append(spec)
        self.n_ev += 1
        return e

    def step(self, v, u: Optional[np.ndarray] = None) -> np.ndarray:
        """Per-step function: events due at step k, then u = actuator law(v)."""
        if u is None:
            u = np.empty(self.N)
        self.n_fired = actuator_step(self.k, np.asarray(v, dtype=float), self.bundle, self.n_ev,
                                     u)
        self.k += 1
        return u

    def fired_events(self) -> List[int]:
        """Event indices fired at the last step (negative = -(e+1) for an expiry)."""
        return [int(e) for e in self.fired[:min(self.n_fired, self.fired.shape[0])]]

    def get_state(self) -> dict:
        """Copies of everything that changes while the layer runs (a checkpoint)."""
        st = {key: getattr(self, key).copy() for key in ACTUATOR_STATE}
        st.update(k=self.k, n_ev=self.n_ev,
                  specs=[(f.actuator, f.mode, f.value, f.start_time, f.duration, f.source)
                         for f in self.specs])
        return st

    def set_state(self, st: dict) -> None:
        """Restore a :meth:`get_state` checkpoint (the event tables may have grown)."""
        for key in ACTUATOR_STATE:
            setattr(self, key, np.array(st[key], dtype=getattr(self, key).dtype))
        self._bundle = None
        self.k = int(st['k'])
        self.n_ev = int(st['n_ev'])
        self.specs = [FailureSpec(*f) for f in st['specs']]

    def pattern_after(self, actuator: int, mode: int, value: float):
        """(modes, eff) once the current, the pending and one more failure are all applied.

        Pending events (scheduled, not yet in effect) count: the controller will face
        them too, so a failure is judged against the set it will join.
        """
        modes = self.mode.copy()
        eff = self.eff.copy()
        for e in range(self.n_ev):
            if self.ev_state[e] == EV_PENDING:
                j = int(self.ev_act[e])
                modes[j] = self.ev_mode[e]
                eff[j] = self.ev_val[e] if self.ev_mode[e] == LOSS_OF_EFFECTIVENESS else 1.0
        modes[actuator] = mode
        eff[actuator] = value if mode == LOSS_OF_EFFECTIVENESS else 1.0
        return modes, eff


def build_actuator_layer(scn) -> ActuatorLayer:
    """The actuator layer of any scenario at step 0, its failure schedule loaded.

    Reads the attributes every scenario has: ``actuator_names``, ``groups``,
    ``lower``, ``upper``, ``dt_ns`` and ``failures`` (FailureSpecs).
    """
    act = ActuatorLayer(scn.actuator_names, scn.groups, scn.lower, scn.upper, scn.dt_ns)
    for f in scn.failures:
        act.schedule(FailureSpec(f.actuator, f.mode, f.value, f.start_time, f.duration,
                                 f.source))
    return act


#: the actuator layer's per-step state (get_state / set_state, checkpoints)
ACTUATOR_STATE = ('mode', 'ubar', 'eff', 'since_k', 'owner', 'last_u', 'ev_k', 'ev_end',
                  'ev_act', 'ev_mode', 'ev_val', 'ev_state')
