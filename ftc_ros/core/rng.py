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


# -- the compiled twins (one kernel each; the sensor and actuator layers call them) ----------
# uint64 arithmetic wraps modulo 2**64 in numba as in C; the Python functions above give
# the same bits (a test compares them).
import numpy as _np  # noqa: E402

from .jit import njit  # noqa: E402

_U_GOLDEN = _np.uint64(_GOLDEN)
_U_M1 = _np.uint64(0xBF58476D1CE4E5B9)
_U_M2 = _np.uint64(0x94D049BB133111EB)


@njit
def mix64_k(z):
    """:func:`mix64` of a uint64 (compiled)."""
    z = z + _U_GOLDEN
    z = (z ^ (z >> _np.uint64(30))) * _U_M1
    z = (z ^ (z >> _np.uint64(27))) * _U_M2
    return z ^ (z >> _np.uint64(31))


@njit
def uniform_k(seed, stream, counter):
    """:func:`uniform` of (seed, stream, counter), all int64 or uint64 (compiled)."""
    z = mix64_k(mix64_k(mix64_k(_np.uint64(seed)) ^ _np.uint64(stream)) ^ _np.uint64(counter))
    return float(z >> _np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit
def normal_k(seed, stream, counter):
    """A standard normal draw for (seed, stream, counter): Box-Muller of two uniforms.

    The uniforms are those of counters 2 counter and 2 counter + 1; 1 - u keeps the
    logarithm's argument in (0, 1].
    """
    u1 = 1.0 - uniform_k(seed, stream, 2 * counter)
    u2 = uniform_k(seed, stream, 2 * counter + 1)
    return _np.sqrt(-2.0 * _np.log(u1)) * _np.cos(2.0 * _np.pi * u2)


#: salts xor-ed into a signal's stream (its 32-bit :func:`stream_id`) per kind of draw, so a
#: signal's noise, garbage and intermittent draws never share a counter
SALT_NOISE = 1 << 32
SALT_GARBAGE = 2 << 32
SALT_INTERMITTENT = 3 << 32


@njit
def intermittent_on(k, k0, period_steps, duty, random, seed, stream):
    """Whether an intermittent fault that started at step k0 is on at step k.

    Periodic: on for the first ceil(duty * period_steps) steps of every period of
    period_steps steps since k0 (duty 1: always on). Random (``random`` != 0): the
    whole w-th period (w = (k - k0) // period_steps) is on with probability duty, a
    pure function of (seed, stream, w) (pass the signal's stream xor SALT_INTERMITTENT).
    """
    if k < k0:
        return False
    p = period_steps if period_steps > 0 else 1
    d = k - k0
    if random:
        w = d // p
        return uniform_k(seed, stream, w) < duty
    on = int(_np.ceil(duty * p - 1e-9))
    if on < 1:
        on = 1
    return (d % p) < on
