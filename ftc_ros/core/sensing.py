"""The sensor layer inside an offline block loop: one call per step, the same as the nodes'.

plant_sim runs :func:`ftc_ros.core.sensors.sensor_step` on the true sensed
field and publishes the result on ``sensors/measured``; the controller node
holds the invalid entries (:func:`ftc_ros.core.sensors.hold_invalid`) and
steps its law on what is left. :func:`sense_step` does both, in that order,
inside a compiled block loop, and logs the measured samples as sent (NaN where
invalid) and the fired sensor events, so an offline run equals a lockstep one
bit for bit. :func:`sensor_failure_records` turns the fired log into
:class:`~ftc_ros.core.result.FailureRecord` rows (target ``sensor``).
"""
from __future__ import annotations

from collections import namedtuple
from typing import List

import numpy as np

from .blocks import log_fired
from .codes import MODE_NAMES, SOURCE_EXPIRED, SOURCE_NAMES
from .jit import njit
from .result import FailureRecord
from .sensors import hold_invalid, sensor_step

#: what a block loop needs of the sensor layer besides its bundle: the consumer's hold
#: (last valid values, held count), the fired-event log and its row count (1-element array)
SenseLog = namedtuple('SenseLog', 'last count fired_log nfl')


@njit
def sense_step(k, s, dt_ns, z, zm, valid, sb, n_ev, sl, log_m, log_valid):
    """Step k (row s of the block's logs): the sensor layer on z, then the consumer's hold.

    zm receives what the controller uses (measured, invalid entries held); log_m[s]
    and log_valid[s] what the sensor layer sent.
    """
    nf = sensor_step(k, dt_ns, z, zm, valid, sb, n_ev)
    sl.nfl[0] = log_fired(k, nf, sb.fired, sl.fired_log, sl.nfl[0])
    for i in range(zm.shape[0]):
        log_m[s, i] = zm[i]
        log_valid[s, i] = valid[i]
    hold_invalid(zm, valid, sl.last, sl.count)


def sense_log(layer, hold_n: int) -> SenseLog:
    """A fresh :class:`SenseLog` for a run of ``layer`` (room for every event twice, and more)."""
    return SenseLog(np.zeros(hold_n), np.zeros(1, dtype=np.int64),
                    np.zeros((4 * layer.n_ev + 16, 2), dtype=np.int64),
                    np.zeros(1, dtype=np.int64))


def sensor_failure_records(layer, fired_log, dt_ns: int) -> List[FailureRecord]:
    """FailureRecords (target ``sensor``) from (k, event code) rows of a sensor fired log."""
    out = []
    for k, code in fired_log:
        k = int(k)
        code = int(code)
        e = code if code >= 0 else -code - 1
        f = layer.specs[e]
        on = code >= 0
        out.append(FailureRecord(
            t=(k * dt_ns) / 1e9, step=k, actuator=layer.names[f.signal], index=int(f.signal),
            mode=MODE_NAMES[f.mode] if on else 'healthy', value=float(f.value),
            applied_value=float(f.value) if on else 0.0,
            source=SOURCE_NAMES[f.source] if on else SOURCE_NAMES[SOURCE_EXPIRED],
            duration=float(f.duration), target='sensor',
            inner=MODE_NAMES[f.inner] if f.inner and on else '', value2=float(f.value2),
            period=float(f.period), duty=float(f.duty), random=bool(f.random),
            seed=int(f.seed or layer.seed)))
    return out
