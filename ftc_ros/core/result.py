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
    """One applied failure event (schedule, service or watchdog)."""

    t: float                    # simulated time at which it took effect (s)
    step: int                   # control step k at which it took effect
    actuator: str
    index: int
    mode: str                   # healthy, stuck, lock, float, hardover, loe
    value: float                # mode parameter as requested
    applied_value: float        # u_bar actually used
    source: str                 # schedule, service, watchdog, expired
    duration: float = 0.0       # 0 = permanent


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

    @property
    def steps(self) -> int:
        """Number of recorded control steps."""
        return int(self.t.shape[0])

    @property
    def e_norm(self) -> np.ndarray:
        """Euclidean norm of the tracking error at every step."""
        return np.linalg.norm(self.e, axis=1)


#: the series two runs are compared on, bit for bit (lockstep graph vs offline)
COMPARED = ('y', 'u', 'e', 'v', 'x')


def first_difference(a: RunResult, b: RunResult, names=COMPARED):
    """(series name, first step) where two runs differ bit for bit, or None if they do not.

    Runs of different lengths differ at the first step one of them lacks.
    """
    import numpy as np
    if a.steps != b.steps:
        return 'steps', min(a.steps, b.steps)
    for name in names:
        xa, xb = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        if xa.shape != xb.shape:
            return name, 0
        neq = np.flatnonzero(np.any(xa.reshape(len(xa), -1) != xb.reshape(len(xb), -1), axis=1))
        if neq.size:
            return name, int(neq[0])
    return None
