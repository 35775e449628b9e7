"""Block evaluation of time signals on the half-step grid.

RK4 needs the delay d(t) and the disturbance f(t) at t_k, t_k + dt/2 and
t_k + dt; the reference needs r(t_k). A :class:`SignalTable` evaluates a
:class:`~ftc_ros.core.expr.VectorSignal` on the half-step grid
t_i = i * dt_ns / 2e9 in fixed blocks of ``BLOCK`` steps, so whichever
process asks for step k gets the values computed from the same numpy call
on the same array: the same bits offline and in the node graph.
"""
from __future__ import annotations

from typing import Dict

import numpy as np

from .expr import VectorSignal

BLOCK = 4096  # steps per block


class SignalTable:
    """Half-step table of a vector signal, evaluated lazily block by block."""

    def __init__(self, signal: VectorSignal, dt_ns: int, block: int = BLOCK):
        self.signal = signal
        self.dt_ns = int(dt_ns)
        self.block = int(block)
        self._cache: Dict[int, np.ndarray] = {}

    @property
    def size(self) -> int:
        """Number of signal components."""
        return self.signal.size

    def block_values(self, b: int) -> np.ndarray:
        """Values at half-step indices 2 b B .. 2 (b+1) B - 1: shape (2B, size).

        Every half-step index belongs to exactly one block, so its value has
        one source whoever asks.
        """
        vals = self._cache.get(b)
        if vals is None:
            i = np.arange(2 * b * self.block, 2 * (b + 1) * self.block, dtype=np.int64)
            vals = np.ascontiguousarray(self.signal((i * np.int64(self.dt_ns)) / 2e9))
            if len(self._cache) > 4:
                self._cache.pop(min(self._cache))
            self._cache[b] = vals
        return vals

    def half(self, i0: int, count: int) -> np.ndarray:
        """Values at half-step indices i0 .. i0+count-1: (count, size)."""
        out = np.empty((count, self.size))
        per = 2 * self.block
        row = 0
        i = int(i0)
        while row < count:
            b, off = divmod(i, per)
            n = min(per - off, count - row)
            out[row:row + n] = self.block_values(b)[off:off + n]
            row += n
            i += n
        return out

    def stages(self, k: int) -> np.ndarray:
        """(3, size): values at t_k, t_k + dt/2, t_k + dt."""
        return self.half(2 * int(k), 3)

    def at_step(self, k: int) -> np.ndarray:
        """(size,): the value at t_k."""
        return self.half(2 * int(k), 1)[0]

    def range(self, k0: int, count: int) -> np.ndarray:
        """Half-step values for steps k0 .. k0+count-1: (2 count + 1, size).

        Row 2 (k - k0) + s is stage s of step k, the same bits :meth:`stages` gives.
        """
        return self.half(2 * int(k0), 2 * int(count) + 1)
