"""Simulated time in integer nanoseconds (never from a clock read).

t_k = k * dt_ns / 1e9: the product is exact in int64, the one division is
correctly rounded, so every process computes the same t_k bits.
"""
from __future__ import annotations

import math

import numpy as np


def dt_to_ns(dt: float) -> int:
    """Control period in integer nanoseconds (dt must be a whole number of ns)."""
    dt_ns = int(round(dt * 1e9))
    if dt_ns <= 0 or abs(dt_ns - dt * 1e9) > 1e-3:
        raise ValueError(f'dt: expected a positive whole number of nanoseconds, found {dt!r}')
    return dt_ns


def step_time(k: int, dt_ns: int) -> float:
    """t_k in seconds."""
    return (int(k) * int(dt_ns)) / 1e9


def step_times(k0: int, count: int, dt_ns: int) -> np.ndarray:
    """t_k for k = k0 .. k0+count-1."""
    return (np.arange(k0, k0 + count, dtype=np.int64) * np.int64(dt_ns)) / 1e9


def first_step_at_or_after(t: float, dt_ns: int) -> int:
    """The first step k with t_k >= t (a failure at t takes effect at that step)."""
    t_ns = int(round(t * 1e9))
    return max(0, -((-t_ns) // dt_ns))


def steps_for(duration: float, dt_ns: int) -> int:
    """Number of control steps in a run of the given duration (t_k < duration)."""
    return int(math.ceil(round(duration * 1e9) / dt_ns))
