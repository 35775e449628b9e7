"""Benchmark: the report of a long realtime run (200 000 steps with timing data).

Prints the CPU and wall time of ``write_report`` (every figure, timing.png
included, and metrics.json) for a synthetic result shaped like the test
suite's, and the figure count. Figures, not asserts (tests never time).
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'tests'))

from ftc_ros import report  # noqa: E402
from test_report import make_result  # noqa: E402


def main() -> int:
    """Time write_report on 200 000 steps."""
    rng = np.random.default_rng(1)
    k = 200_000
    lat = rng.lognormal(np.log(2e-4), 0.3, size=k)
    missed = np.zeros(k, dtype=bool)
    missed[[1000, 50_000, 50_001, 190_000]] = True
    res = make_result(k=k, timing={'latency_s': lat, 'missed': missed, 'watchdog': []})
    res.mode = 'realtime'
    with tempfile.TemporaryDirectory() as tmp:
        c0, w0 = time.process_time(), time.perf_counter()
        m = report.write_report(res, tmp)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    print(f'report of {k} steps: {len(m["figures"])} figures, {cpu:.2f} s CPU, '
          f'{wall:.2f} s wall')
    return 0


if __name__ == '__main__':
    sys.exit(main())
