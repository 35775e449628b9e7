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
    import hashlib
    from pathlib import Path

    import numba

    # numba keys a cached kernel on its own file only: a cached caller keeps stale copies
    # of kernels it calls from other modules. One cache directory per content hash of
    # all kernel sources (ftc_ros/core, every registered system's package, built-in or
    # outside) makes any edit start a fresh cache.
    if not os.environ.get('FTC_ROS_NUMBA_SHARED_CACHE'):
        from ..systems import source_roots
        _h = hashlib.sha256()
        _files = sorted(Path(__file__).resolve().parent.glob('*.py'))
        for _root in source_roots():
            _files.extend(sorted(_root.rglob('*.py')) if _root.is_dir() else [_root])
        for _f in _files:
            _h.update(str(_f.name).encode())
            _h.update(_f.read_bytes())
        _base = os.environ.get('NUMBA_CACHE_DIR') or str(
            Path(os.environ.get('XDG_CACHE_HOME', Path.home() / '.cache')) / 'ftc_ros' / 'numba')
        numba.config.CACHE_DIR = str(Path(_base) / _h.hexdigest()[:16])

    def njit(*args, **kwargs):
        """numba.njit with on-disk caching and no fast-math."""
        kwargs.setdefault('cache', True)
        kwargs.setdefault('fastmath', False)
        kwargs.setdefault('nogil', True)
        return numba.njit(*args, **kwargs)
