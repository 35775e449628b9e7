"""Two minutes of the realtime graph: no node's memory or descriptors keep growing.

The 30-minute version is ``bench/bench_soak.py`` (figures in the README).
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'bench'))

import bench_soak  # noqa: E402

MB = 1e6
#: RSS growth allowed from the end of minute 1 to the end of minute 2, per node
RSS_GROWTH = 5 * MB
#: the recorder's MCAP writer keeps the bag's summary until it closes, by design: a chunk
#: index per chunk (a chunk at least every bag.flush_period = 0.5 s: 120 a minute) with a
#: message-index offset per channel (~12 channels x 26 B) and ~80 B of its own, about
#: 120 x 400 B = 48 kB a minute. The recorder grew more than that in the 30-minute soak
#: here (0.35 MiB a minute, steady; not broken down), so it gets 1 MB on top of the 5 MB
#: (plant_sim, whose timing record grows 0.56 MiB a minute by design, stays within 5 MB)
RECORDER_ALLOWANCE = 1 * MB


def test_two_minutes_of_realtime_leak_no_memory_and_no_descriptors(tmp_path, domain_id,
                                                                   compiled_kernels):
    """Per node: RSS from minute 1 to minute 2 grows <= 5 MB; open descriptors do not grow."""
    res = bench_soak.soak(2.0, tmp_path / 'soak', domain_id=domain_id)
    assert res['returncode'] == 0, res['output'][-3000:]
    figures = bench_soak.summary(res)
    assert set(figures) == {'plant_sim', 'failure_injector', 'adaptive_controller',
                            'reference_model', 'bag_recorder'}, sorted(figures)
    for name, f in figures.items():
        assert f['t_end'] > 110.0, (name, f)     # sampled to the end of the run
        allowed = RSS_GROWTH + (RECORDER_ALLOWANCE if name == 'bag_recorder' else 0)
        growth = f['rss_end'] - f['rss_min1']
        assert growth <= allowed, (name, growth / MB, f)
        assert f['fds_end'] <= f['fds_min1'], (name, f)
