"""Failure patterns: which actuators a failure set takes away, and the sets a schedule reaches.

Shared by every system's assumption checks and by the failure injector's
refusal of a pattern the controller cannot face.
"""
from __future__ import annotations

from typing import List, Sequence, Tuple

import numpy as np

from .actuators import FAILED_MODES, LOSS_OF_EFFECTIVENESS, MODE_NAMES


def failed_mask(modes: Sequence[int]) -> np.ndarray:
    """True for actuators in a mode with sigma = 1 (no longer following the command)."""
    return np.array([m in FAILED_MODES for m in modes], dtype=bool)


def pattern_label(names, modes, eff=None) -> str:
    """Readable label: 'no failure' or 'u12 stuck, u21 loe 0.5'."""
    parts = []
    for j, m in enumerate(modes):
        if m == 0:
            continue
        txt = f'{names[j]} {MODE_NAMES[m]}'
        if m == LOSS_OF_EFFECTIVENESS and eff is not None:
            txt += f' {eff[j]:g}'
        parts.append(txt)
    return ', '.join(parts) if parts else 'no failure'


def reachable_patterns(scn) -> List[Tuple[np.ndarray, np.ndarray]]:
    """(modes, eff) of every failure set the scenario's schedule goes through."""
    from .timebase import first_step_at_or_after
    events = []
    for f in scn.failures:
        k0 = first_step_at_or_after(f.start_time, scn.dt_ns)
        events.append((k0, 1, f))
        if f.duration > 0:
            events.append((first_step_at_or_after(f.start_time + f.duration, scn.dt_ns), 0, f))
    events.sort(key=lambda e: (e[0], e[1]))
    modes = np.zeros(scn.N, dtype=int)
    eff = np.ones(scn.N)
    out = [(modes.copy(), eff.copy())]
    for _, on, f in events:
        if on:
            modes[f.actuator] = f.mode
            eff[f.actuator] = f.value if f.mode == LOSS_OF_EFFECTIVENESS else 1.0
        else:
            modes[f.actuator] = 0
            eff[f.actuator] = 1.0
        out.append((modes.copy(), eff.copy()))
    return out
