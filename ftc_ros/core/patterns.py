"""Failure patterns: which actuators a failure set takes away, and the sets a schedule reaches.

Shared by every system's assumption checks and by the failure injector's
refusal of a pattern the controller cannot face. A pattern is (modes, eff):
the mode of every actuator and its effectiveness k. An intermittent failure
counts as its inner mode (on for good: the controller must face the worst
case); lag and rate limit are not failed modes (sigma = 0). The modes come as
a :class:`PatternModes`, an int array that also carries, for the labels, which
entries are intermittent and the modes' values.
"""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np

from .actuators import (FAILED_MODES, HEALTHY, LAG, LOSS_OF_EFFECTIVENESS, MODE_NAMES,
                        RATE_LIMIT, pattern_entry)


class PatternModes(np.ndarray):
    """The modes of a pattern (int64) with ``intermittent`` (bool) and ``values`` (float).

    A plain integer array everywhere (comparisons, indexing, ``tolist``); the two
    attributes (None when unknown) let :func:`pattern_label` write
    'u12 intermittent stuck' and 'u11 lag 0.2'.
    """

    intermittent: Optional[np.ndarray] = None
    values: Optional[np.ndarray] = None

    @classmethod
    def of(cls, modes, intermittent=None, values=None) -> 'PatternModes':
        """A PatternModes of copies of the three arrays."""
        out = np.array(modes, dtype=np.int64).view(cls)
        out.intermittent = None if intermittent is None else np.array(intermittent, dtype=bool)
        out.values = None if values is None else np.array(values, dtype=float)
        return out

    def __array_finalize__(self, obj):
        self.intermittent = getattr(obj, 'intermittent', None)
        self.values = getattr(obj, 'values', None)

    def copy(self, order='C') -> 'PatternModes':  # noqa: D102 - keeps the attributes' copies
        return PatternModes.of(np.asarray(self), self.intermittent, self.values)


def failed_mask(modes: Sequence[int]) -> np.ndarray:
    """True for actuators in a mode with sigma = 1 (no longer following the command)."""
    return np.array([m in FAILED_MODES for m in modes], dtype=bool)


def _per_actuator(arr, n: int):
    return arr if arr is not None and len(arr) == n else None


def pattern_label(names, modes, eff=None, values=None, intermittent=None) -> str:
    """Readable label: 'no failure' or 'u12 stuck, u21 loe 0.5, u11 lag 0.2'.

    ``values`` (lag and rate-limit values) and ``intermittent`` (bool per actuator:
    'u12 intermittent stuck') default to what a :class:`PatternModes` carries.
    """
    n = len(modes)
    values = _per_actuator(values if values is not None else getattr(modes, 'values', None), n)
    wrapped = _per_actuator(intermittent if intermittent is not None
                            else getattr(modes, 'intermittent', None), n)
    parts = []
    for j, m in enumerate(modes):
        m = int(m)
        if m == HEALTHY:
            continue
        name = MODE_NAMES[m] if 0 <= m < len(MODE_NAMES) else f'code {m}'
        if wrapped is not None and wrapped[j]:
            name = f'intermittent {name}'
        txt = f'{names[j]} {name}'
        if m == LOSS_OF_EFFECTIVENESS and eff is not None:
            txt += f' {eff[j]:g}'
        elif m in (LAG, RATE_LIMIT) and values is not None:
            txt += f' {values[j]:g}'
        parts.append(txt)
    return ', '.join(parts) if parts else 'no failure'


def reachable_patterns(scn) -> List[Tuple[np.ndarray, np.ndarray]]:
    """(modes, eff) of every failure set the scenario's schedule goes through.

    As the actuator layer runs it: expiries before activations at a step, events in
    schedule order, a later event on an actuator replacing the one in effect (whose
    expiry then changes nothing); an intermittent event counts as its inner mode.
    """
    from .timebase import first_step_at_or_after
    events = []
    for i, f in enumerate(scn.failures):
        k0 = first_step_at_or_after(f.start_time, scn.dt_ns)
        events.append((k0, 1, i, f))
        if f.duration > 0:
            events.append((first_step_at_or_after(f.start_time + f.duration, scn.dt_ns), 0,
                           i, f))
    events.sort(key=lambda e: (e[0], e[1]))
    modes = np.zeros(scn.N, dtype=np.int64)
    eff = np.ones(scn.N)
    vals = np.zeros(scn.N)
    wrapped = np.zeros(scn.N, dtype=bool)
    owner = [-1] * scn.N
    out = [(PatternModes.of(modes, wrapped, vals), eff.copy())]
    for _, on, i, f in events:
        j = f.actuator
        if on:
            modes[j], eff[j], vals[j], wrapped[j] = pattern_entry(
                int(f.mode), int(getattr(f, 'inner', 0)), float(f.value))
            owner[j] = i if f.mode != HEALTHY else -1
        elif owner[j] == i:
            modes[j], eff[j], vals[j], wrapped[j] = HEALTHY, 1.0, 0.0, False
            owner[j] = -1
        out.append((PatternModes.of(modes, wrapped, vals), eff.copy()))
    return out
