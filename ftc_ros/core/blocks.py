"""What every system's offline engine shares: the block driver and the actuation log.

An offline engine runs its closed loop in a compiled block kernel (BLOCK steps a
call); :func:`drive_blocks` calls it over the run, :func:`log_actuation` logs
the actuator layer's fired events, v and u from inside it, and
:func:`failure_records` turns the fired log into :class:`FailureRecord` rows.
"""
from __future__ import annotations

import contextlib
import contextvars
from typing import Callable, Dict, Iterator, List, Optional

import numpy as np

from .actuators import INTERMITTENT, MODE_NAMES, SOURCE_EXPIRED, SOURCE_NAMES, ActuatorLayer
from .jit import njit
from .result import FailureRecord
from .signals import BLOCK


@njit
def log_fired(k, nf, fired, fired_log, nfl):
    """A layer's nf events fired at step k to fired_log as (k, code) rows while room is left.

    Returns the new row count of fired_log (the actuator and the sensor layer's logs).
    """
    for q in range(min(nf, fired.shape[0])):
        if nfl < fired_log.shape[0]:
            fired_log[nfl, 0] = k
            fired_log[nfl, 1] = fired[q]
            nfl += 1
    return nfl


@njit
def log_actuation(k, s, nf, fired, fired_log, nfl, v, u, log_v, log_u):
    """Log one step of a block loop after actuator_step (every offline engine).

    Its nf fired events go to fired_log (:func:`log_fired`); v and u go to row s of
    log_v and log_u. Returns the new row count of fired_log.
    """
    nfl = log_fired(k, nf, fired, fired_log, nfl)
    for j in range(v.shape[0]):
        log_v[s, j] = v[j]
        log_u[s, j] = u[j]
    return nfl



_PROGRESS: contextvars.ContextVar[Optional[Callable[[int, int], None]]] = \
    contextvars.ContextVar('ftc_ros_block_progress', default=None)


@contextlib.contextmanager
def report_progress(callback: Callable[[int, int], None]) -> Iterator[None]:
    """Within the block, :func:`drive_blocks` calls ``callback(steps_done, K)`` after each block.

    A context variable: other threads (baselines run beside the main run) do not report.
    """
    token = _PROGRESS.set(callback)
    try:
        yield
    finally:
        _PROGRESS.reset(token)


def drive_blocks(K: int, block: Callable, logs: Dict[str, np.ndarray]):
    """Run a compiled block kernel over K steps, BLOCK steps per call (every system).

    ``block(k, count, log_slice, nfl) -> (done, status, nfl)`` runs steps k .. k+count-1
    into the preallocated logs; nfl counts the fired-event rows. Stops at the first
    nonzero plant status, trims the logs to the steps done; returns (steps, status, nfl).
    Progress goes to the callback of :func:`report_progress`, if one is set.
    """
    k = 0
    status = 0
    nfl = 0
    progress = _PROGRESS.get()
    while k < K:
        cnt = min(BLOCK - (k % BLOCK), K - k)
        done, status, nfl = block(k, cnt, slice(k, k + cnt), nfl)
        k += done
        if progress is not None:
            progress(k, K)
        if status != 0:
            break
    for key in logs:
        logs[key] = logs[key][:k]
    return k, status, nfl



def failure_records(act: ActuatorLayer, fired_log, dt_ns: int) -> List[FailureRecord]:
    """FailureRecords from (k, event code) rows of the actuator layer's fired log.

    ``applied_value``: the value asked for (NaN for lock in place, resolved only
    as it runs, intermittent lock included; 0 for a repair). An intermittent event's
    row names its inner mode and carries period, duty, random and seed (the seed
    used: the layer's where the spec gives 0); an expiry's row is a plain repair.
    """
    out = []
    for k, code in fired_log:
        k = int(k)
        code = int(code)
        e = code if code >= 0 else -code - 1
        spec = act.specs[e]
        mode = spec.mode if code >= 0 else 0
        intermittent = mode == INTERMITTENT
        applied = spec.value
        if code >= 0 and (mode == 2 or (intermittent and spec.inner == 2)):
            applied = float('nan')
        extra = {}
        if intermittent:
            extra = dict(inner=MODE_NAMES[spec.inner], period=float(spec.period),
                         duty=float(spec.duty), random=bool(spec.random),
                         seed=int(act.ev_seed[e]))
        out.append(FailureRecord(
            t=(k * dt_ns) / 1e9, step=k, actuator=act.names[spec.actuator],
            index=spec.actuator, mode=MODE_NAMES[mode], value=spec.value,
            applied_value=applied if code >= 0 else 0.0,
            source=SOURCE_NAMES[spec.source] if code >= 0 else SOURCE_NAMES[SOURCE_EXPIRED],
            duration=spec.duration, target='actuator', **extra))
    return out
