"""The actuator layer: commanded v -> applied u, with failures (design.md).

Per actuator j at step k (period dt), v_k the command, u_{k-1} the value applied
at the step before (``last_u``; 0 before step 0), every result clipped to
[lower_j, upper_j]. The failure modes (sigma = 1) follow
u_j = sigma_j * u_bar_j + (1 - sigma_j) * k_j * v_j. Modes
(``ftc_msgs/FailureEvent.MODE_*``):

=====================  =====  ===================================================
mode                   sigma  law
=====================  =====  ===================================================
HEALTHY                0      u = v (k = 1)
STUCK                  1      u = u_bar = value                (a stuck failure)
LOCK_IN_PLACE          1      u = u_bar = u applied at the step before failure
FLOAT                  1      u = u_bar = 0
HARD_OVER              1      u = u_bar = upper limit (value >= 0) or lower limit
LOSS_OF_EFFECTIVENESS  0      u = k v, k = value, 0 < value < 1
LAG                    0      u_k = a u_{k-1} + (1 - a) v_k, a = exp(-dt / tau),
                              tau = value > 0 (s)
RATE_LIMIT             0      u_k = u_{k-1} + clip(v_k - u_{k-1}, -r dt, r dt),
                              r = value > 0 (units per second)
INTERMITTENT           -      ``inner`` (any mode above but HEALTHY) with the
                              event's value while on, HEALTHY while off
=====================  =====  ===================================================

LAG is the exact discretisation of tau du/dt = -u + v with v held over the
period: the solution over one period [t_{k-1}, t_k] from u(t_{k-1}) = u_{k-1}
with v = v_k constant, sampled at the period's end, is
u(t_k) = a u_{k-1} + (1 - a) v_k. (The held v is the current command: the
actuator responds within the step, as the other modes do; the result is then
clipped like every mode's.) a is computed once, when the event is scheduled.
RATE_LIMIT moves the applied value by at most value * dt per step towards v.
Neither takes an actuator away from the controller (sigma = 0: not a failed
mode for the pattern checks). Both start from the value applied at the step
before the event took effect.

INTERMITTENT is on at step k when ``rng.intermittent_on(k, k_on, period_steps,
duty, random, seed, stream)``: k_on the step at which the event took effect,
period_steps = max(1, round(period / dt)), seed the event's (0: the layer's, the
scenario's ``faults.seed``), stream = ``rng.stream_id(actuator name) ^
SALT_INTERMITTENT``. Periodic: on for the first ceil(duty * period_steps) steps
of every period; random: each period on with probability duty. Off: u = v,
clipped (healthy). On: the inner mode's law, u_bar resolved as: stuck: value;
lock in place: the value applied at the step before each on phase starts;
hard-over: the limit; float: 0; loe: k = value; lag and rate limit continue from
u_{k-1} (the value applied while off). ``mode`` reads INTERMITTENT while such an
event owns the actuator (``inner`` its inner mode, ``inner_on`` 1 while on).
For the pattern checks (:meth:`ActuatorLayer.pattern_after`,
``patterns.reachable_patterns``) an intermittent event counts as its inner mode:
the controller must face the worst case.

``ubar`` is u_bar in the sigma = 1 modes (also while intermittent, resolved as
above) and the mode's value for lag, rate limit and intermittent loe (what
FailureState's ``values`` shows); ``eff`` is k.

Failures live in an event table; event e takes effect at the first step k
with t_k >= its start time, and, with a finite duration, is repaired
(HEALTHY) at the first step at or after start + duration. Repairs and finite
durations are offered for experiments but leave the papers' proofs, which
assume finitely many failures and none repaired. A later event on the same
actuator replaces the one in effect (it owns the actuator; the replaced one's
expiry then changes nothing). Intermittent on/off switches are not events.

The per-step function :func:`actuator_step` is what the failure-injector node
and the offline engine both call.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import astuple, dataclass
from typing import List, Optional, Sequence

import numpy as np

# the codes are re-exported: they are the actuator layer's modes and event sources
from .codes import (ACTUATOR_MODES, FAILED_MODES, HEALTHY, INTERMITTENT, LAG,  # noqa: F401
                    LOSS_OF_EFFECTIVENESS, MODE_ALIASES, MODE_NAMES, RATE_LIMIT, SOURCE_EXPIRED,
                    SOURCE_NAMES, SOURCE_SCHEDULE, SOURCE_SERVICE, SOURCE_WATCHDOG, STUCK,
                    LOCK_IN_PLACE, FLOAT, HARD_OVER, mode_from_name)
from .faults import mode_name
from .jit import njit
from .rng import SALT_INTERMITTENT, intermittent_on, stream_id
from .timebase import first_step_at_or_after

EV_PENDING, EV_ACTIVE, EV_DONE, EV_CANCELLED = range(4)

_MASK64 = (1 << 64) - 1

#: the modes an intermittent event may switch on and off
INNER_MODES = tuple(m for m in ACTUATOR_MODES if m not in (HEALTHY, INTERMITTENT))


#: the actuator layer's arrays as one kernel argument (limits, the per-actuator intermittent
#: streams, per-actuator state, the event table, the fired list); a namedtuple, so numba
#: caches the kernels that take it
ActBundle = namedtuple('ActBundle', 'lower upper stream mode ubar eff since_k owner last_u '
                                    'inner inner_on coef ev_k ev_end ev_act ev_mode ev_val '
                                    'ev_state ev_inner ev_coef ev_pstep ev_duty ev_rand ev_seed '
                                    'fired')


@njit
def actuator_step(k, v, a, n_ev, u):
    """Apply the events due at step k, then the actuator law. Returns #events fired.

    ``a`` is the layer's :data:`ActBundle`; its first ``n_ev`` events are live.
    ``a.fired`` receives the indices of the events that changed a mode at this
    step (expiries written as -(index + 1), then activations).
    """
    lower, upper, stream, mode, ubar, eff, since_k, owner, last_u = (
        a.lower, a.upper, a.stream, a.mode, a.ubar, a.eff, a.since_k, a.owner, a.last_u)
    inner, inner_on, coef = a.inner, a.inner_on, a.coef
    ev_k, ev_end, ev_act, ev_mode, ev_val, ev_state, fired = (
        a.ev_k, a.ev_end, a.ev_act, a.ev_mode, a.ev_val, a.ev_state, a.fired)
    ev_inner, ev_coef, ev_pstep, ev_duty, ev_rand, ev_seed = (
        a.ev_inner, a.ev_coef, a.ev_pstep, a.ev_duty, a.ev_rand, a.ev_seed)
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
                inner[j] = 0
                inner_on[j] = 0
                coef[j] = 0.0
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
            inner[j] = 0
            inner_on[j] = 0
            coef[j] = ev_coef[e]
            im = m
            if m == 16:
                im = ev_inner[e]
                inner[j] = im
            if im == 1:
                ubar[j] = ev_val[e]
            elif im == 2:
                ubar[j] = last_u[j]
            elif im == 4:
                ubar[j] = upper[j] if ev_val[e] >= 0.0 else lower[j]
            elif im == 5:
                eff[j] = ev_val[e]
                if m == 16:
                    ubar[j] = ev_val[e]
            elif im == 6 or im == 7:
                ubar[j] = ev_val[e]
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
        if m == 16:
            e = owner[j]
            if intermittent_on(k, since_k[j], ev_pstep[e], ev_duty[e], ev_rand[e], ev_seed[e],
                               stream[j]):
                m = inner[j]
                if m == 2 and inner_on[j] == 0:
                    ubar[j] = last_u[j]         # lock in place: anew at each on phase
                inner_on[j] = 1
            else:
                m = -1                          # off: healthy
                inner_on[j] = 0
        if m == 1 or m == 2 or m == 3 or m == 4:
            val = ubar[j]
        elif m == 6:
            c = coef[j]
            val = c * last_u[j] + (1.0 - c) * v[j]
        elif m == 7:
            d = v[j] - last_u[j]
            r = coef[j]
            if d > r:
                d = r
            elif d < -r:
                d = -r
            val = last_u[j] + d
        elif m == -1:
            val = v[j]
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
    """A failure to apply: actuator index, mode, value, start time, duration (0 = permanent).

    ``mode`` INTERMITTENT switches ``inner`` (with ``value``) on and off: every
    ``period`` s for the first ``duty`` share of it, or (``random``) each period on
    with probability ``duty``, drawn from (``seed``, the actuator's name, period);
    seed 0: the layer's (the scenario's ``faults.seed``).
    """

    actuator: int
    mode: int
    value: float = 0.0
    start_time: float = 0.0
    duration: float = 0.0
    source: int = SOURCE_SCHEDULE
    inner: int = 0
    period: float = 0.0
    duty: float = 1.0
    random: bool = False
    seed: int = 0




#: per-event arrays: name -> (dtype, value of an unused slot)
_EV_ARRAYS = {
    'ev_k': (np.int64, 0), 'ev_end': (np.int64, -1), 'ev_act': (np.int64, 0),
    'ev_mode': (np.int64, 0), 'ev_val': (np.float64, 0.0), 'ev_state': (np.int64, 0),
    'ev_inner': (np.int64, 0), 'ev_coef': (np.float64, 0.0), 'ev_pstep': (np.int64, 1),
    'ev_duty': (np.float64, 1.0), 'ev_rand': (np.int64, 0), 'ev_seed': (np.uint64, 0),
}
#: the per-event arrays derived from the specs alone (not from running)
_EV_DERIVED = ('ev_inner', 'ev_coef', 'ev_pstep', 'ev_duty', 'ev_rand', 'ev_seed')


class ActuatorLayer:
    """N actuators with limits, modes and an event table (the failure injector's state).

    ``seed``: that of random intermittent events whose spec gives none (seed 0).
    """

    def __init__(self, names: Sequence[str], groups: Sequence[int], lower, upper, dt_ns: int,
                 capacity: int = 64, seed: int = 0):
        self.names = list(names)
        self.groups = np.asarray(groups, dtype=np.int64)
        self.N = len(self.names)
        self.lower = np.asarray(lower, dtype=float).copy()
        self.upper = np.asarray(upper, dtype=float).copy()
        self.dt_ns = int(dt_ns)
        self.seed = int(seed) & _MASK64
        self.stream = np.array([stream_id(nm) ^ SALT_INTERMITTENT for nm in self.names],
                               dtype=np.int64)
        self.mode = np.zeros(self.N, dtype=np.int64)
        self.ubar = np.zeros(self.N)
        self.eff = np.ones(self.N)
        self.since_k = np.zeros(self.N, dtype=np.int64)
        self.owner = -np.ones(self.N, dtype=np.int64)
        self.last_u = np.zeros(self.N)
        self.inner = np.zeros(self.N, dtype=np.int64)
        self.inner_on = np.zeros(self.N, dtype=np.int64)
        self.coef = np.zeros(self.N)
        self._bundle: Optional[ActBundle] = None
        self._alloc(capacity)
        self.n_ev = 0
        self.specs: List[FailureSpec] = []
        self.fired = np.zeros(4 * self.N + 8, dtype=np.int64)
        self.k = 0

    def _alloc(self, cap: int) -> None:
        n = getattr(self, 'n_ev', 0)
        for key, (dtype, fill) in _EV_ARRAYS.items():
            arr = np.full(cap, fill, dtype=dtype)
            old = getattr(self, key, None)
            if old is not None:
                arr[:n] = old[:n]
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

    def _check(self, spec: FailureSpec) -> None:
        """ValueError for a spec the law cannot apply (the domains of faults.check_fault)."""
        mode = int(spec.mode)
        if mode not in ACTUATOR_MODES:
            allowed = ', '.join(MODE_NAMES[m] for m in ACTUATOR_MODES)
            raise ValueError(f'actuator mode: expected one of {allowed}, found '
                             f'{mode_name(mode)!r}')
        if not 0 <= int(spec.actuator) < self.N:
            raise ValueError(f'actuator index: expected 0 .. {self.N - 1}, found '
                             f'{spec.actuator!r}')
        base = mode
        if mode == INTERMITTENT:
            base = int(spec.inner)
            if base not in INNER_MODES:
                allowed = ', '.join(MODE_NAMES[m] for m in INNER_MODES)
                raise ValueError(f'intermittent inner mode: expected one of {allowed}, found '
                                 f'{mode_name(base)!r}')
            if not 0.0 < float(spec.duty) <= 1.0:
                raise ValueError(f'duty: expected a value in (0, 1], found {spec.duty!r}')
            if not 0.0 <= float(spec.period) < math.inf:
                raise ValueError(f'period: expected a value >= 0 (s), found {spec.period!r}')
        if base in (LAG, RATE_LIMIT) and not 0.0 < float(spec.value) < math.inf:
            what = 'a time constant tau' if base == LAG else 'a rate'
            raise ValueError(f'{MODE_NAMES[base]}: expected {what} > 0, found {spec.value!r}')

    def _derived(self, spec: FailureSpec):
        """The per-event values of :data:`_EV_DERIVED` for a spec (computed once)."""
        mode = int(spec.mode)
        base = int(spec.inner) if mode == INTERMITTENT else mode
        dt = self.dt_ns / 1e9
        c = 0.0
        if base == LAG:
            c = math.exp(-dt / float(spec.value))
        elif base == RATE_LIMIT:
            c = float(spec.value) * dt
        if mode != INTERMITTENT:
            return 0, c, 1, 1.0, 0, 0
        pstep = max(1, int(round(float(spec.period) * 1e9 / self.dt_ns)))
        seed = (int(spec.seed) if spec.seed else self.seed) & _MASK64
        return base, c, pstep, float(spec.duty), 1 if spec.random else 0, seed

    def schedule(self, spec: FailureSpec) -> int:
        """Add a failure event; returns its event index (ValueError for a spec out of domain)."""
        self._check(spec)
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
        for key, x in zip(_EV_DERIVED, self._derived(spec)):
            getattr(self, key)[e] = x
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
        st.update(k=self.k, n_ev=self.n_ev, specs=[astuple(f) for f in self.specs])
        return st

    def set_state(self, st: dict) -> None:
        """Restore a :meth:`get_state` checkpoint (the event tables may have grown).

        A checkpoint from before the intermittent, lag and rate-limit modes (without
        their arrays, specs of six fields) is completed: the per-event arrays from
        its specs, the per-actuator ones from the events that own the actuators.
        """
        for key in ACTUATOR_STATE:
            if key in st:
                setattr(self, key, np.array(st[key], dtype=getattr(self, key).dtype))
        self._bundle = None
        self.k = int(st['k'])
        self.n_ev = int(st['n_ev'])
        self.specs = [FailureSpec(*f) for f in st['specs']]
        cap = self.ev_k.shape[0]
        for key in _EV_ARRAYS:
            if key not in st:
                dtype, fill = _EV_ARRAYS[key]
                setattr(self, key, np.full(cap, fill, dtype=dtype))
        missing = [key for key in _EV_DERIVED if key not in st]
        for e, spec in enumerate(self.specs[:self.n_ev]):
            for key, x in zip(_EV_DERIVED, self._derived(spec)):
                if key in missing:
                    getattr(self, key)[e] = x
        for key, fill in (('inner', 0), ('inner_on', 0), ('coef', 0.0)):
            if key not in st:
                arr = np.full(self.N, fill, dtype=np.float64 if key == 'coef' else np.int64)
                for j in range(self.N):
                    e = int(self.owner[j])
                    if e >= 0 and key == 'inner':
                        arr[j] = self.ev_inner[e]
                    elif e >= 0 and key == 'coef':
                        arr[j] = self.ev_coef[e]
                setattr(self, key, arr)

    def pattern_after(self, actuator: int, mode: int, value: float, inner: int = 0):
        """(modes, eff) once the current, the pending and one more failure are all applied.

        Pending events (scheduled, not yet in effect) count: the controller will face
        them too, so a failure is judged against the set it will join. An intermittent
        failure (``inner`` its inner mode) counts as its inner mode, on for good (the
        worst case). ``modes`` is a :class:`ftc_ros.core.patterns.PatternModes`: it
        carries what ``pattern_label`` shows (which are intermittent, lag / rate values).
        """
        from .patterns import PatternModes
        modes = self.mode.copy()
        eff = self.eff.copy()
        vals = self.ubar.copy()
        wrapped = modes == INTERMITTENT
        modes[wrapped] = self.inner[wrapped]
        for j in range(self.N):
            if modes[j] != LOSS_OF_EFFECTIVENESS:
                eff[j] = 1.0
        for e in range(self.n_ev):
            if self.ev_state[e] == EV_PENDING:
                j = int(self.ev_act[e])
                modes[j], eff[j], vals[j], wrapped[j] = pattern_entry(
                    int(self.ev_mode[e]), int(self.ev_inner[e]), float(self.ev_val[e]))
        modes[actuator], eff[actuator], vals[actuator], wrapped[actuator] = pattern_entry(
            int(mode), int(inner), float(value))
        return PatternModes.of(modes, wrapped, vals), eff


def pattern_entry(mode: int, inner: int, value: float):
    """(mode, eff, value, intermittent) an event contributes to a failure pattern.

    An intermittent event counts as its inner mode (on for good: the worst case).
    """
    wrapped = mode == INTERMITTENT
    m = inner if wrapped else mode
    return m, (value if m == LOSS_OF_EFFECTIVENESS else 1.0), value, wrapped


def build_actuator_layer(scn) -> ActuatorLayer:
    """The actuator layer of any scenario at step 0, its failure schedule loaded.

    Reads the attributes every scenario has: ``actuator_names``, ``groups``,
    ``lower``, ``upper``, ``dt_ns`` and ``failures`` (FailureSpecs), and
    ``faults_seed`` where it has one (the seed of random intermittent failures).
    """
    act = ActuatorLayer(scn.actuator_names, scn.groups, scn.lower, scn.upper, scn.dt_ns,
                        seed=int(getattr(scn, 'faults_seed', 0) or 0))
    for f in scn.failures:
        act.schedule(FailureSpec(f.actuator, f.mode, f.value, f.start_time, f.duration,
                                 f.source, getattr(f, 'inner', 0), getattr(f, 'period', 0.0),
                                 getattr(f, 'duty', 1.0), bool(getattr(f, 'random', False)),
                                 int(getattr(f, 'seed', 0))))
    return act


#: the actuator layer's per-step state (get_state / set_state, checkpoints)
ACTUATOR_STATE = ('mode', 'ubar', 'eff', 'since_k', 'owner', 'last_u', 'inner', 'inner_on',
                  'coef', 'ev_k', 'ev_end', 'ev_act', 'ev_mode', 'ev_val', 'ev_state',
                  'ev_inner', 'ev_coef', 'ev_pstep', 'ev_duty', 'ev_rand', 'ev_seed')
