"""The one place that decides how per-step kernels are compiled.

Every per-step function of ftc_ros is a numba ``njit`` kernel (compiled once,
cached on disk). The offline engine calls the kernels from a compiled loop,
the nodes call the very same kernels once per message: one implementation,
hence bit-identical results. No fast-math: IEEE semantics are kept so the
loop and the single call give the same bits.

Set ``FTC_ROS_NO_JIT=1`` to run the kernels as plain Python (debugging).
"""
from __future__ import annotations

import os

if os.environ.get('FTC_ROS_NO_JIT') == '1':  # pragma: no cover - debugging aid
    def njit(*args, **kwargs):
        """Identity decorator (JIT disabled)."""
        if args and callable(args[0]):
            return args[0]
        return lambda f: f
else:
    import numba

    def njit(*args, **kwargs):
        """numba.njit with on-disk caching and no fast-math."""
        kwargs.setdefault('cache', True)
        kwargs.setdefault('fastmath', False)
        kwargs.setdefault('nogil', True)
        return numba.njit(*args, **kwargs)
