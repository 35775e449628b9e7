"""The sensor layer: true z -> measured zm and a valid flag per entry, with sensor faults.

The mirror of the actuator layer (:mod:`ftc_ros.core.actuators`) for measured
signals. It sits between the plant and the controller and acts on ONE field's
vector z of length n (``sensed``: ``'x'`` or ``'y'``), one name per entry. At
step k (t_k = k * dt_ns / 1e9) it maps the true z_k to the measured zm_k and
``valid`` (one bool per entry). This docstring is the definition.

Events
    A table like the actuator layer's (grown by doubling). Event e takes effect
    at the first step k with t_k >= start_time (``first_step_at_or_after``; an
    event scheduled late takes effect at the next step run) and, with
    duration > 0, ends at the first step at or after start_time + duration (it
    is not applied at that step). Several events may be active on one signal at
    once: they STACK, applied in event-index order as a chain
    zm = f_eN(... f_e1(z)); each f sees the output of the one before it (noise
    from t = 0 plus a bias from t = 50 give z + noise + bias). An event of mode
    HEALTHY ends (repairs) every event active on its signal at its step, those
    of lower index that activate at that same step included, and is then done.
    Per step: expiries first, then activations (in index order), then the chain.

Modes (value = ``value``; each event's state lives in its own column of the
event table; t_on and k_on are the time and step at which the event took effect)
    =============  ====================================================================
    bias           in + value
    drift          in + value * (t_k - t_on)
    scale          value * in
    stuck          the chain input it had at its first step
    noise          in + value * N(0, 1); N = normal_k(seed, stream ^ SALT_NOISE, k)
    garbage        value + (value2 - value) * uniform_k(seed, stream ^ SALT_GARBAGE, k),
                   uniform in [value, value2) (value2 >= value)
    delayed        the chain input of N = int(value) >= 1 steps before, from a ring of
                   length N; before the ring is full, the oldest input recorded (the one
                   at the event's first step)
    slow           a new sample every N = int(value) >= 1 steps counted from k_on
                   (N = 1: every step), the chain input at that step held in between
    dropout        valid = False; the entry reads NaN
    intermittent   ``inner`` (with value / value2) switched on and off:
                   on = intermittent_on(k, k_on, period_steps, duty, random, seed,
                   stream ^ SALT_INTERMITTENT), period_steps = max(1, round(period / dt)).
                   Off: the input passes unchanged, but a stateful inner mode keeps its
                   state running (delayed records its ring, slow keeps its sample clock
                   and takes its samples, drift keeps the event's t_on); stuck captures
                   its input anew at each off -> on switch (and at k_on when on then).
    =============  ====================================================================

    ``stream`` is the signal's ``rng.stream_id(name)`` (CRC-32, < 2**32); ``seed`` is
    the event's seed if nonzero, else the layer's (the scenario's ``faults.seed``).
    Draws are pure functions of (seed, name, k): they depend neither on the order
    in which events were scheduled nor on other signals' events.

valid
    True unless a dropout is active and on for that entry; an invalid entry reads
    NaN whatever follows the dropout in the chain (events after it in the chain
    still run and keep their state, seeing NaN as their input). Every entry no
    active event touches is passed through bit-for-bit (zm[i] is z[i]).

fired
    As the actuator layer: the indices of the events that took effect at this
    step and -(e + 1) for the events that expired (their finite duration ended),
    expiries first, then activations; the kernel returns the count. Events ended
    by a HEALTHY repair are not listed (the repair's own index is). Intermittent
    on/off switches are not events. A finite event whose end step is its start
    step (duration < dt) takes effect for zero steps: listed once as activated.

The consumer (the controller node, the offline engines) replaces invalid
entries by the last valid value it saw: :func:`hold_invalid` / :class:`SensorHold`
(zero before any valid value).
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import astuple, dataclass, replace
from typing import List, Optional, Sequence, Tuple

import numpy as np

from .codes import (BIAS, DELAYED, DRIFT, DROPOUT, GARBAGE, HEALTHY, INTERMITTENT, MODE_NAMES,
                    NOISE, SCALE, SENSOR_MODES, SLOW, SOURCE_SCHEDULE, STUCK)
from .faults import mode_name
from .jit import njit
from .rng import (SALT_GARBAGE, SALT_INTERMITTENT, SALT_NOISE, intermittent_on, normal_k,
                  stream_id, uniform_k)
from .timebase import first_step_at_or_after

EV_PENDING, EV_ACTIVE, EV_DONE, EV_CANCELLED = range(4)

_MASK64 = (1 << 64) - 1

#: rows of the event table's integer part ``ev_i`` (one column per event): due step, end
#: step (-1: none), signal, mode, intermittent inner mode, intermittent period in steps,
#: random (0/1), seed (the uint64's bits as int64), state (EV_*), step it took effect,
#: on at the last step (0/1), ring offset, ring length / slow interval, ring position
(I_K, I_END, I_SIG, I_MODE, I_INNER, I_PSTEP, I_RAND, I_SEED, I_STATE, I_KON, I_ON, I_ROFF,
 I_RLEN, I_RPOS) = range(14)
#: rows of its float part ``ev_f``: value, value2, duty, the held value (stuck, slow)
F_VAL, F_VAL2, F_DUTY, F_HOLD = range(4)
_NI, _NF = 14, 4

#: the sensor layer's arrays as one kernel argument: per-signal stream ids, the event
#: table (int64 rows ``I_*`` and float rows ``F_*``, one column per event, the per-event
#: state included), the delayed-mode ring pool and the fired list. A namedtuple, so numba
#: caches the kernels that take it; few arrays, since a compiled caller pays a reference
#: count per array per call.
SensBundle = namedtuple('SensBundle', 'stream ev_i ev_f ring fired')


@njit
def sensor_step(k, dt_ns, z, out, valid, sb, n_ev):
    """Apply the events due at step k, then the fault chain: out, valid from z. Returns #fired.

    ``sb`` is the layer's :data:`SensBundle`; its first ``n_ev`` events are live.
    ``sb.fired`` receives the expiries (-(e + 1)), then the activations (e). With no
    events: a copy.
    """
    n = z.shape[0]
    for i in range(n):
        out[i] = z[i]
        valid[i] = True
    if n_ev == 0:
        return 0
    stream, ev, ef, ring, fired = sb.stream, sb.ev_i, sb.ev_f, sb.ring, sb.fired
    nf = 0
    for e in range(n_ev):
        if ev[I_STATE, e] == 1 and ev[I_END, e] >= 0 and ev[I_END, e] <= k:
            ev[I_STATE, e] = 2
            if nf < fired.shape[0]:
                fired[nf] = -(e + 1)
            nf += 1
    for e in range(n_ev):
        if ev[I_STATE, e] == 0 and ev[I_K, e] <= k:
            if ev[I_MODE, e] == HEALTHY:
                sig = ev[I_SIG, e]
                for f in range(n_ev):
                    if ev[I_STATE, f] == 1 and ev[I_SIG, f] == sig:
                        ev[I_STATE, f] = 2
                ev[I_STATE, e] = 2
            elif ev[I_END, e] >= 0 and ev[I_END, e] <= k:
                ev[I_STATE, e] = 2
            else:
                ev[I_STATE, e] = 1
                ev[I_KON, e] = k
                ev[I_ON, e] = 0
            if nf < fired.shape[0]:
                fired[nf] = e
            nf += 1
    t_k = (k * dt_ns) / 1e9
    invalid = False
    for e in range(n_ev):
        if ev[I_STATE, e] != 1:
            continue
        i = ev[I_SIG, e]
        x = out[i]
        m = ev[I_MODE, e]
        val = ef[F_VAL, e]
        on = True
        if m == INTERMITTENT:
            m = ev[I_INNER, e]
            on = intermittent_on(k, ev[I_KON, e], ev[I_PSTEP, e], ef[F_DUTY, e], ev[I_RAND, e],
                                 ev[I_SEED, e], stream[i] ^ SALT_INTERMITTENT)
        y = x
        if m == BIAS:
            if on:
                y = x + val
        elif m == DRIFT:
            if on:
                y = x + val * (t_k - (ev[I_KON, e] * dt_ns) / 1e9)
        elif m == SCALE:
            if on:
                y = val * x
        elif m == STUCK:
            if on:
                if ev[I_ON, e] == 0:
                    ef[F_HOLD, e] = x
                y = ef[F_HOLD, e]
        elif m == NOISE:
            if on:
                y = x + val * normal_k(ev[I_SEED, e], stream[i] ^ SALT_NOISE, k)
        elif m == GARBAGE:
            if on:
                y = val + (ef[F_VAL2, e] - val) * uniform_k(ev[I_SEED, e],
                                                             stream[i] ^ SALT_GARBAGE, k)
        elif m == DELAYED:
            off = ev[I_ROFF, e]
            nr = ev[I_RLEN, e]
            if k == ev[I_KON, e]:
                for j in range(nr):
                    ring[off + j] = x
                ev[I_RPOS, e] = 0
            p = ev[I_RPOS, e]
            old = ring[off + p]
            ring[off + p] = x
            p += 1
            ev[I_RPOS, e] = 0 if p >= nr else p
            if on:
                y = old
        elif m == SLOW:
            if (k - ev[I_KON, e]) % ev[I_RLEN, e] == 0:
                ef[F_HOLD, e] = x
            if on:
                y = ef[F_HOLD, e]
        elif m == DROPOUT:
            if on:
                valid[i] = False
                invalid = True
        ev[I_ON, e] = 1 if on else 0
        out[i] = y
    if invalid:
        for i in range(n):
            if not valid[i]:
                out[i] = np.nan
    return nf


@njit
def hold_invalid(z, valid, last, count):
    """The consumer's hold, in place: valid -> last[i] = z[i]; invalid -> z[i] = last[i].

    ``count`` (int64, length 1) is increased by one per entry held.
    """
    for i in range(z.shape[0]):
        if valid[i]:
            last[i] = z[i]
        else:
            z[i] = last[i]
            count[0] += 1


@dataclass
class SensorSpec:
    """A sensor fault: signal index, mode, value, start time, duration (0 = permanent).

    ``signal`` may also be given as a name (:meth:`SensorLayer.schedule` stores the index).

    ``value2``: the upper bound of GARBAGE. ``mode`` INTERMITTENT switches ``inner``
    (with ``value`` / ``value2``) on and off: every ``period`` s for the first ``duty``
    share of it, or (``random``) each period on with probability ``duty``. ``seed``:
    that of the NOISE / GARBAGE / random INTERMITTENT draws (0 = the layer's seed).
    """

    signal: int
    mode: int
    value: float = 0.0
    start_time: float = 0.0
    duration: float = 0.0
    source: int = SOURCE_SCHEDULE
    value2: float = 0.0
    inner: int = 0
    period: float = 0.0
    duty: float = 1.0
    random: bool = False
    seed: int = 0




class SensorLayer:
    """n measured signals of one field (``sensed``) with an event table of sensor faults."""

    inputs = ('x', 'y', 'y_dot')
    outputs = ('x', 'y', 'y_dot')

    def __init__(self, names: Sequence[str], sensed: str, dt_ns: int, seed: int = 0,
                 capacity: int = 16):
        if sensed not in ('x', 'y'):
            raise ValueError(f'sensed: expected one of x, y, found {sensed!r}')
        if int(dt_ns) <= 0:
            raise ValueError(f'dt_ns: expected a positive integer, found {dt_ns!r}')
        self.names = list(names)
        self.sensed = sensed
        self.n = len(self.names)
        self.dt_ns = int(dt_ns)
        self.seed = int(seed) & _MASK64
        self.stream = np.array([stream_id(nm) for nm in self.names], dtype=np.int64)
        self.n_ev = 0
        self.specs: List[SensorSpec] = []
        self._bundle: Optional[SensBundle] = None
        self._alloc(max(1, int(capacity)))
        self.ring = np.zeros(16)
        self.ring_used = 0
        self.valid = np.ones(self.n, dtype=np.bool_)
        self.n_fired = 0
        self.k = 0

    # -- tables ---------------------------------------------------------------------------

    def _alloc(self, cap: int) -> None:
        n = self.n_ev
        ev_i = np.zeros((_NI, cap), dtype=np.int64)
        ev_f = np.zeros((_NF, cap))
        if getattr(self, 'ev_i', None) is not None:
            ev_i[:, :n] = self.ev_i[:, :n]
            ev_f[:, :n] = self.ev_f[:, :n]
        self.ev_i, self.ev_f = ev_i, ev_f
        self.fired = np.zeros(cap, dtype=np.int64)
        self._bundle = None

    # views of the event table's rows (for reading; schedule writes through them)
    ev_k = property(lambda self: self.ev_i[I_K], doc='due step of each event')
    ev_end = property(lambda self: self.ev_i[I_END], doc='end step (-1: none)')
    ev_sig = property(lambda self: self.ev_i[I_SIG], doc='signal index')
    ev_mode = property(lambda self: self.ev_i[I_MODE], doc='mode')
    ev_state = property(lambda self: self.ev_i[I_STATE], doc='EV_* state')

    def _ring_reserve(self, length: int) -> int:
        off = self.ring_used
        need = off + length
        if need > self.ring.shape[0]:
            cap = max(16, self.ring.shape[0])
            while cap < need:
                cap *= 2
            ring = np.zeros(cap)
            ring[:off] = self.ring[:off]
            self.ring = ring
            self._bundle = None
        self.ring_used = need
        return off

    @property
    def bundle(self) -> SensBundle:
        """The arrays as one kernel argument (rebuilt when a table grows)."""
        if self._bundle is None:
            self._bundle = SensBundle(*(getattr(self, f) for f in SensBundle._fields))
        return self._bundle

    def index_of(self, name: str) -> int:
        """Signal index for a name; ValueError listing the names."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f'sensor: expected one of {", ".join(self.names)}, found {name!r}')

    def _check(self, spec: SensorSpec) -> Tuple[int, int]:
        """(signal index, base mode) of a spec, or ValueError."""
        sig = spec.signal
        if isinstance(sig, str):
            sig = self.index_of(sig)
        sig = int(sig)
        if not 0 <= sig < self.n:
            raise ValueError(f'sensor index: expected 0 .. {self.n - 1}, found {spec.signal!r}')
        mode = int(spec.mode)
        if mode not in SENSOR_MODES:
            allowed = ', '.join(MODE_NAMES[m] for m in SENSOR_MODES)
            raise ValueError(f'sensor mode: expected one of {allowed}, found '
                             f'{mode_name(mode)!r}')
        base = mode
        if mode == INTERMITTENT:
            base = int(spec.inner)
            if base not in SENSOR_MODES or base in (HEALTHY, INTERMITTENT):
                allowed = ', '.join(MODE_NAMES[m] for m in SENSOR_MODES
                                    if m not in (HEALTHY, INTERMITTENT))
                raise ValueError(f'intermittent inner mode: expected one of {allowed}, found '
                                 f'{mode_name(base)!r}')
            if not 0.0 < float(spec.duty) <= 1.0:
                raise ValueError(f'duty: expected a value in (0, 1], found {spec.duty!r}')
            if not float(spec.period) >= 0.0:
                raise ValueError(f'period: expected a value >= 0, found {spec.period!r}')
        if base in (DELAYED, SLOW) and not int(spec.value) >= 1:
            raise ValueError(f'{MODE_NAMES[base]}: expected a value >= 1 (steps), found '
                             f'{spec.value!r}')
        if base == GARBAGE and not float(spec.value2) >= float(spec.value):
            raise ValueError(f'garbage: expected value2 >= value ({spec.value!r}), found '
                             f'{spec.value2!r}')
        if not float(spec.duration) >= 0.0:
            raise ValueError(f'duration: expected a value >= 0, found {spec.duration!r}')
        return sig, base

    def schedule(self, spec: SensorSpec) -> int:
        """Add a sensor fault event (between steps); returns its event index."""
        sig, base = self._check(spec)
        if self.n_ev >= self.ev_k.shape[0]:
            self._alloc(2 * self.ev_k.shape[0])
        e = self.n_ev
        ev, ef = self.ev_i[:, e], self.ev_f[:, e]
        ev[:] = 0
        ef[:] = 0.0
        ev[I_K] = first_step_at_or_after(spec.start_time, self.dt_ns)
        ev[I_END] = (first_step_at_or_after(spec.start_time + spec.duration, self.dt_ns)
                     if spec.duration > 0 else -1)
        ev[I_SIG] = sig
        ev[I_MODE] = int(spec.mode)
        ev[I_INNER] = int(spec.inner) if spec.mode == INTERMITTENT else 0
        ev[I_PSTEP] = max(1, int(round(float(spec.period) * 1e9 / self.dt_ns)))
        ev[I_RAND] = 1 if spec.random else 0
        seed = (int(spec.seed) if spec.seed else self.seed) & _MASK64
        ev[I_SEED] = seed - (1 << 64) if seed >= 1 << 63 else seed     # the uint64's bits
        ev[I_STATE] = EV_PENDING
        ev[I_KON] = -1
        ef[F_VAL] = float(spec.value)
        ef[F_VAL2] = float(spec.value2)
        ef[F_DUTY] = float(spec.duty)
        if base in (DELAYED, SLOW):
            ev[I_RLEN] = int(spec.value)
        if base == DELAYED:
            ev[I_ROFF] = self._ring_reserve(int(spec.value))
        self.specs.append(replace(spec, signal=sig))
        self.n_ev += 1
        return e

    # -- stepping -------------------------------------------------------------------------

    def step_vector(self, z, out: Optional[np.ndarray] = None,
                    valid: Optional[np.ndarray] = None) -> np.ndarray:
        """One step on the sensed vector (events due at k, then the chain); k += 1."""
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (self.n,):
            raise ValueError(f'{self.sensed}: expected {self.n} entries, found {z.shape}')
        if out is None:
            out = np.empty(self.n)
        if valid is None:
            valid = self.valid
        self.n_fired = sensor_step(self.k, self.dt_ns, z, out, valid, self.bundle, self.n_ev)
        if valid is not self.valid:
            self.valid[:] = valid
        self.k += 1
        return out

    def step(self, x, y, y_dot):
        """The role's step: copies of (x, y, y_dot), the sensed field measured; sets ``valid``."""
        x = np.array(x, dtype=np.float64)
        y = np.array(y, dtype=np.float64)
        y_dot = np.array(y_dot, dtype=np.float64)
        if self.sensed == 'x':
            return self.step_vector(x), y, y_dot
        return x, self.step_vector(y), y_dot

    def fired_events(self) -> List[int]:
        """Event indices fired at the last step (negative = -(e+1) for an expiry)."""
        return [int(e) for e in self.fired[:min(self.n_fired, self.fired.shape[0])]]

    def active(self) -> List[Tuple[int, SensorSpec]]:
        """(event index, spec) of the events in effect now (after the last step)."""
        return [(e, self.specs[e]) for e in range(self.n_ev) if self.ev_state[e] == EV_ACTIVE]

    # -- checkpoints ----------------------------------------------------------------------

    def get_state(self) -> dict:
        """Copies of everything that changes while the layer runs (a checkpoint)."""
        st = {key: getattr(self, key).copy() for key in SENSOR_STATE}
        st.update(k=self.k, n_ev=self.n_ev, ring_used=self.ring_used, n_fired=self.n_fired,
                  specs=[astuple(s) for s in self.specs])
        return st

    def set_state(self, st: dict) -> None:
        """Restore a :meth:`get_state` checkpoint (the tables may have grown)."""
        for key in SENSOR_STATE:
            setattr(self, key, np.array(st[key], dtype=getattr(self, key).dtype))
        self.k = int(st['k'])
        self.n_ev = int(st['n_ev'])
        self.ring_used = int(st['ring_used'])
        self.n_fired = int(st.get('n_fired', 0))
        self.specs = [SensorSpec(*s) for s in st['specs']]
        self.fired = np.zeros(self.ev_k.shape[0], dtype=np.int64)
        self._bundle = None


#: the sensor layer's per-step state (get_state / set_state, checkpoints)
SENSOR_STATE = ('ev_i', 'ev_f', 'ring', 'valid')


class SensorHold:
    """The consumer side: invalid entries read the last valid value (0 before any)."""

    def __init__(self, n: int):
        self.last = np.zeros(int(n))
        self.count = np.zeros(1, dtype=np.int64)

    def apply(self, z: np.ndarray, valid) -> np.ndarray:
        """Hold the invalid entries of z in place; returns z."""
        hold_invalid(z, np.asarray(valid, dtype=np.bool_), self.last, self.count)
        return z

    @property
    def held(self) -> int:
        """Entries held so far."""
        return int(self.count[0])

    def get_state(self) -> dict:
        """A checkpoint."""
        return {'last': self.last.copy(), 'count': int(self.count[0])}

    def set_state(self, st: dict) -> None:
        """Restore a :meth:`get_state` checkpoint."""
        self.last = np.array(st['last'], dtype=np.float64)
        self.count = np.array([int(st['count'])], dtype=np.int64)
