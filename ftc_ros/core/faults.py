"""What a fault request may say: one check for the scenario loader, the service and the CLI.

A fault is (target, mode, value, value2, inner mode, period, duty, random, seed,
start time, duration) with the codes of :mod:`ftc_ros.core.codes`. The check
here is about the request alone (its fields and their domains); whether the
controller can face it (the assumptions) is each system's pattern checker and
:func:`sensor_assumption_problem`. Errors are :class:`FaultError`, whose
``field`` is the name of the offending field (``value``, ``duty``, ...), so a
caller can prefix it with the key or the request field it came from.

Start time and duration are in [0, :data:`MAX_TIME`] s, an intermittent period in
(0, :data:`MAX_TIME`]. Domains (value is the mode's parameter):

============  =======  ==================================================
mode          target   value (value2)
============  =======  ==================================================
healthy       both     ignored (a repair)
stuck         both     actuator: the stuck value (any finite); sensor: ignored
                       (the measured value holds the value it had)
lock, float,  act.     ignored (hard-over: the sign picks the limit)
hardover
loe           act.     effectiveness factor in (0, 1)
lag           act.     time constant tau > 0 (s)
rate_limit    act.     rate > 0 (units per second)
bias, drift   sensor   offset / offset per second, any finite
scale         sensor   factor (> 0 unless forced: <= 0 flips the sign the law needs)
noise         sensor   standard deviation > 0
garbage       sensor   lower bound; value2 upper bound, value < value2
delayed       sensor   delay in steps, an integer >= 1
slow          sensor   sample period in steps, an integer >= 1
dropout       sensor   ignored
intermittent  both     wraps inner_mode (its value, value2 as above): period > 0 s,
                       duty in (0, 1], random on/off per period if ``random``;
                       the inner mode is neither healthy nor intermittent
============  =======  ==================================================
"""
from __future__ import annotations

import math
from typing import Optional

from .codes import (ACTUATOR_MODES, DELAYED, DROPOUT, GARBAGE, HEALTHY, INTERMITTENT, LAG,
                    LOSS_OF_EFFECTIVENESS, MODE_NAMES, NOISE, RATE_LIMIT, SCALE, SENSOR_MODES,
                    SLOW, STUCK, TARGET_ACTUATOR, TARGET_NAMES, TARGET_SENSOR, BIAS, DRIFT)

#: the most steps a delayed sensor may lag (its ring buffer's length)
MAX_DELAY_STEPS = 1_000_000

#: the latest start time, the longest duration and the longest intermittent period of a
#: fault (s, about 31 years): beyond, its step no longer fits the layers' int64 step counters
MAX_TIME = 1.0e9

#: modes whose value is their parameter (a request without a value is refused)
_NEEDS_VALUE = {
    TARGET_ACTUATOR: (STUCK, LOSS_OF_EFFECTIVENESS, LAG, RATE_LIMIT),
    TARGET_SENSOR: (BIAS, DRIFT, SCALE, NOISE, GARBAGE, DELAYED, SLOW),
}
#: permanent sensor modes that leave the controller without a usable measurement
SENSOR_BLINDING = (STUCK, DROPOUT, GARBAGE)


class FaultError(ValueError):
    """A fault request outside its domain; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        super().__init__(f'{field}: {message}')
        self.field = field
        self.text = message


def mode_name(mode: int) -> str:
    """The name of a mode code ('code 99' when unknown)."""
    return MODE_NAMES[mode] if 0 <= int(mode) < len(MODE_NAMES) else f'code {mode}'


def _allowed(target: int) -> str:
    modes = ACTUATOR_MODES if target == TARGET_ACTUATOR else SENSOR_MODES
    return ', '.join(MODE_NAMES[m] for m in modes)


def _finite(field: str, x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise FaultError(field, f'expected a number, found {x!r}')
    if not math.isfinite(v):
        raise FaultError(field, f'expected a finite number, found {v!r}')
    return v


def check_fault(target: int, mode: int, value: Optional[float] = 0.0, value2: float = 0.0,
                inner: int = 0, period: float = 0.0, duty: float = 0.0, random: bool = False,
                start_time: float = 0.0, duration: float = 0.0) -> None:
    """Raise :class:`FaultError` when the request's fields leave their domains.

    ``value`` None means "not given" (the command line, a scenario file): refused for
    a mode whose value is its parameter.
    """
    if target not in (TARGET_ACTUATOR, TARGET_SENSOR):
        raise FaultError('target', f'expected one of 0 ({TARGET_NAMES[0]}), 1 ({TARGET_NAMES[1]}),'
                                   f' found {target!r} (2, {TARGET_NAMES[2]}, is the '
                                   f"launcher's record of a node's restart, not a fault)")
    kind = TARGET_NAMES[target]
    modes = ACTUATOR_MODES if target == TARGET_ACTUATOR else SENSOR_MODES
    if mode not in modes:
        other = 'a sensor' if target == TARGET_ACTUATOR else 'an actuator'
        why = (f'{mode_name(mode)} is a mode of {other} only' if 0 <= mode < len(MODE_NAMES)
               else f'unknown mode code {mode}')
        raise FaultError('mode', f'{why}; {kind} modes: {_allowed(target)}')
    _finite('start_time', start_time)
    _finite('duration', duration)
    if start_time < 0:
        raise FaultError('start_time', f'expected >= 0 s, found {start_time!r}')
    if duration < 0:
        raise FaultError('duration', f'expected >= 0 s (0 = permanent), found {duration!r}')
    if start_time > MAX_TIME:
        raise FaultError('start_time', f'expected <= {MAX_TIME:g} s, found {start_time!r}')
    if duration > MAX_TIME:
        raise FaultError('duration', f'expected <= {MAX_TIME:g} s, found {duration!r}')
    m = mode
    if mode == INTERMITTENT:
        if inner == INTERMITTENT:
            raise FaultError('inner_mode', 'intermittent cannot wrap intermittent (not nestable)')
        if inner == HEALTHY or inner not in modes:
            wraps = ', '.join(MODE_NAMES[q] for q in modes if q not in (HEALTHY, INTERMITTENT))
            raise FaultError('inner_mode', f'expected the {kind} mode intermittent switches, one '
                             f'of {wraps}, found {mode_name(inner)}')
        p = _finite('period', period)
        if p <= 0:
            raise FaultError('period', f'expected > 0 s, found {period!r}')
        if p > MAX_TIME:
            raise FaultError('period', f'expected <= {MAX_TIME:g} s, found {period!r}')
        d = _finite('duty', duty)
        if not 0.0 < d <= 1.0:
            raise FaultError('duty', f'expected a share in (0, 1], found {duty!r}')
        m = inner
    if value is None:
        if m in _NEEDS_VALUE[target]:
            raise FaultError('value', f'{mode_name(m)} needs a value ({_value_doc(target, m)})')
        return
    v = _finite('value', value)
    v2 = _finite('value2', value2)
    if target == TARGET_ACTUATOR:
        if m == LOSS_OF_EFFECTIVENESS and not 0.0 < v < 1.0:
            raise FaultError('value', f'loe needs an effectiveness factor in (0, 1), found {v!r}')
        if m == LAG and v <= 0:
            raise FaultError('value', f'lag needs a time constant tau > 0 s, found {v!r}')
        if m == RATE_LIMIT and v <= 0:
            raise FaultError('value', f'rate_limit needs a rate > 0 per s, found {v!r}')
        return
    if m == NOISE and v <= 0:
        raise FaultError('value', f'noise needs a standard deviation > 0, found {v!r}')
    if m == GARBAGE and not v < v2:
        raise FaultError('value2', f'garbage needs min < max: value (min) {v!r} is not below '
                                   f'value2 (max) {v2!r}')
    if m in (DELAYED, SLOW):
        if v != math.floor(v) or not 1 <= v <= MAX_DELAY_STEPS:
            raise FaultError('value', f'{mode_name(m)} needs a whole number of steps in '
                                      f'[1, {MAX_DELAY_STEPS}], found {v!r}')


def _value_doc(target: int, mode: int) -> str:
    return {
        STUCK: 'the stuck value', LOSS_OF_EFFECTIVENESS: 'a factor in (0, 1)',
        LAG: 'a time constant > 0 s', RATE_LIMIT: 'a rate > 0 per s', BIAS: 'the offset',
        DRIFT: 'the drift rate per s', SCALE: 'the factor', NOISE: 'a standard deviation > 0',
        GARBAGE: 'the lower bound, value2 the upper', DELAYED: 'the delay in steps >= 1',
        SLOW: 'the sample period in steps >= 1',
    }.get(mode, 'a number')


def sensor_assumption_problem(mode: int, value: float, inner: int = 0,
                              duration: float = 0.0) -> str:
    """Why a sensor fault takes away what the controller's proof needs ('' when it does not).

    Permanent ``stuck``, ``dropout`` or ``garbage`` on a signal the law feeds back leave
    it without a measurement of that signal for good; ``scale`` <= 0 flips (or zeroes) the
    sign of the loop gain the law relies on (the papers assume the sign known, e.g. A6).
    Intermittent or finite faults pass. Refused unless forced.
    """
    m = inner if mode == INTERMITTENT else mode
    if m == SCALE and value <= 0:
        return (f'scale {value:g} <= 0 flips the sign of the measured signal, which the '
                f'adaptive law relies on (A6)')
    if mode != INTERMITTENT and duration == 0 and m in SENSOR_BLINDING:
        return (f'a permanent {mode_name(m)} leaves the controller without this measurement '
                f'(give a duration, make it intermittent, or force)')
    return ''
