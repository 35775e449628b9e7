"""How many CPUs this process may use: the affinity set, capped by the cgroup's CPU quota.

``os.cpu_count()`` counts the machine's CPUs; a container or ``taskset`` may
grant fewer. :func:`usable_cpus` takes the affinity set
(``os.sched_getaffinity``) and, where a cgroup v2 ``cpu.max`` quota (or the
v1 ``cpu.cfs_quota_us`` / ``cpu.cfs_period_us`` pair) is set, the quota rounded
up to whole CPUs, whichever is smaller; at least 1.
"""
from __future__ import annotations

import math
import os
from pathlib import Path


def _cgroup_quota(root: Path = Path('/sys/fs/cgroup')) -> float | None:
    """CPUs granted by the cgroup quota (``None``: no quota found)."""
    try:
        text = (root / 'cpu.max').read_text().split()
        if len(text) == 2 and text[0] != 'max':
            return int(text[0]) / int(text[1])
    except (OSError, ValueError, ZeroDivisionError):
        pass
    try:
        quota = int((root / 'cpu' / 'cpu.cfs_quota_us').read_text())
        period = int((root / 'cpu' / 'cpu.cfs_period_us').read_text())
        if quota > 0 and period > 0:
            return quota / period
    except (OSError, ValueError):
        pass
    return None


def usable_cpus() -> int:
    """CPUs this process may run on (affinity set, cgroup quota), at least 1."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    quota = _cgroup_quota()
    if quota is not None:
        n = min(n, max(1, math.ceil(quota)))
    return max(1, n)
