"""The arrays one run produces, whatever mode ran it (offline, lockstep, realtime).

A :class:`RunResult` is what the offline engine returns, what the report module
plots, and what is rebuilt from a bag (``ftc_ros.bag``) for ``ftc-ros report``.
All series are sampled at the control steps k = 0 .. K-1 (t_k = k dt).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

#: Run status strings (``RunResult.status``).
STATUS_OK = 'ok'                # ran for the whole duration, every signal finite and in bounds
STATUS_DIVERGED = 'diverged'    # ended early: plant state non-finite or beyond the bound
STATUS_ERROR = 'error'          # ended early for another reason (see ``RunResult.message``)


@dataclass
class FailureRecord:
    """One applied failure event (schedule, service or watchdog) of an actuator or a sensor."""

    t: float                    # simulated time at which it took effect (s)
    step: int                   # control step k at which it took effect
    actuator: str               # the actuator's name, or the sensor's (target 'sensor')
    index: int                  # its index (actuators; sensors: in the sensed field)
    mode: str                   # a name of ftc_ros.core.codes.MODE_NAMES
    value: float                # mode parameter as requested
    applied_value: float        # u_bar actually used
    source: str                 # schedule, service, watchdog, expired
    duration: float = 0.0       # 0 = permanent
    target: str = 'actuator'    # actuator or sensor (codes.TARGET_NAMES)
    inner: str = ''             # mode 'intermittent': the mode switched on and off
    value2: float = 0.0         # garbage: upper bound
    period: float = 0.0         # intermittent: period (s)
    duty: float = 0.0           # intermittent: on share
    random: bool = False        # intermittent: seeded random periods
    seed: int = 0               # noise, garbage, random intermittent: the seed used


@dataclass
class RunResult:
    """Time series of one run. Shapes: K steps, n states, M outputs, N actuators."""

    scenario: str                       # scenario name
    system: str                         # the registered system's name (scenario.system)
    controller: str                     # adaptive, frozen, fixed, computed_torque
    dt: float
    t: np.ndarray                       # (K,)
    x: np.ndarray                       # (K, n) plant state
    y: np.ndarray                       # (K, M) plant output
    r: np.ndarray                       # (K, M_r) reference input
    y_m: np.ndarray                     # (K, M) reference-model output
    e: np.ndarray                       # (K, M) tracking error y - y_m
    v: np.ndarray                       # (K, N) commanded actuator inputs
    u: np.ndarray                       # (K, N) applied actuator inputs
    estimate_norms: np.ndarray          # (K, P) norms of the estimate groups
    estimate_names: List[str]
    actuator_names: List[str]
    output_names: List[str]
    state_names: List[str]
    failures: List[FailureRecord] = field(default_factory=list)
    status: str = STATUS_OK
    message: str = ''
    mode: str = 'offline'               # offline, lockstep, realtime, replay
    #: extra series by name, each (K, ...) (a system's own, e.g. a velocity error)
    extra: Dict[str, np.ndarray] = field(default_factory=dict)
    #: realtime-only timing data: 'latency_s' (array), 'missed' (bool array), watchdog events...
    timing: Optional[Dict[str, object]] = None
    #: the sensor layer (sensors/measured): which field it acts on ('x' or 'y'), its signals'
    #: names, the measured samples as sent (K, n_s; NaN where invalid) and their validity
    sensed: str = ''
    sensor_names: List[str] = field(default_factory=list)
    measured: Optional[np.ndarray] = None
    measured_valid: Optional[np.ndarray] = None
    #: node events of the graph (``ftc-ros run --respawn``): dicts with t, step, node,
    #: event ('died', 'restarted', 'gave up'), value, value2 (seconds down) and message
    node_events: List[dict] = field(default_factory=list)

    @property
    def has_sensor_faults(self) -> bool:
        """True when any measured sample differs from the true one (or was invalid)."""
        if self.measured is None or not self.sensed:
            return False
        true = getattr(self, self.sensed)
        m = np.asarray(self.measured)
        if m.shape != np.asarray(true).shape:
            return True
        return bool(np.any(m != true) or not np.all(self.measured_valid))

    @property
    def steps(self) -> int:
        """Number of recorded control steps."""
        return int(self.t.shape[0])

    @property
    def e_norm(self) -> np.ndarray:
        """Euclidean norm of the tracking error at every step."""
        return np.linalg.norm(self.e, axis=1)


#: the series two runs are compared on, bit for bit (lockstep graph vs offline); a run
#: that has none of a series (``measured`` of an older bag) is not compared on it
COMPARED = ('y', 'u', 'e', 'v', 'x', 'measured')


def first_difference(a: RunResult, b: RunResult, names=COMPARED):
    """(series name, first step) where two runs differ bit for bit, or None if they do not.

    Runs of different lengths differ at the first step one of them lacks.
    """
    import numpy as np
    if a.steps != b.steps:
        return 'steps', min(a.steps, b.steps)
    for name in names:
        if getattr(a, name) is None and getattr(b, name) is None:
            continue
        if getattr(a, name) is None or getattr(b, name) is None:
            return name, 0
        xa, xb = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        if xa.shape != xb.shape:
            return name, 0
        fa, fb = xa.reshape(len(xa), -1), xb.reshape(len(xb), -1)
        # NaN (an invalid measured sample) equals NaN here: bit-identity, not arithmetic
        neq = np.flatnonzero(np.any((fa != fb) & ~(np.isnan(fa) & np.isnan(fb)), axis=1))
        if neq.size:
            return name, int(neq[0])
    return None
