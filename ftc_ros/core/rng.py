"""Counter-based random numbers: a draw is a pure function of (seed, stream, step).

A stateful generator shifts every later draw when one draw more or less is
taken (a service call injecting a fault, a resumed run, a campaign case run
in another order). Here each draw hashes its coordinates instead: the
SplitMix64 finaliser (Steele, Lea, Flood 2014, the mixer of
``java.util.SplittableRandom``) applied to seed, stream and step in turn.
A stream is a name (``'graph.state_drop'``) turned into a stable 32-bit
number (CRC-32 of its UTF-8 text), so streams do not depend on the order in
which a program creates them.
"""
from __future__ import annotations

import zlib

_MASK = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15


def mix64(z: int) -> int:
    """SplitMix64 finaliser of a 64-bit integer (a bijection with good avalanche)."""
    z = (z + _GOLDEN) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def stream_id(name: str) -> int:
    """The stable number of a named stream."""
    return zlib.crc32(name.encode('utf-8'))


def bits64(seed: int, stream: int, step: int) -> int:
    """64 random bits for (seed, stream, step)."""
    return mix64(mix64(mix64(int(seed) & _MASK) ^ (int(stream) & _MASK)) ^ (int(step) & _MASK))


def uniform(seed: int, stream: int, step: int) -> float:
    """A uniform draw in [0, 1) for (seed, stream, step) (53 random bits)."""
    return (bits64(seed, stream, step) >> 11) * (1.0 / (1 << 53))


class Bernoulli:
    """Events of probability ``p`` at each step of one stream: ``happens(step)``."""

    def __init__(self, p: float, seed: int, stream: str):
        if not 0.0 <= p < 1.0:
            raise ValueError(f'probability: expected a value in [0, 1), found {p!r}')
        self.p = float(p)
        self.seed = int(seed)
        self.stream = stream_id(stream)

    def happens(self, step: int) -> bool:
        """True with probability p, the same answer for the same step every time."""
        return self.p > 0.0 and uniform(self.seed, self.stream, step) < self.p
