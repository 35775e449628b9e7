"""The measurement-noise study of ``config/kamali2017_noise.yaml``.

See docs/kamali2017.md, "Measurement noise and the robust modifications". The
shipped scenario runs 2000 s (4 M steps per run); CI runs at most 200 s of it per test,
offline: the projection variant over the paper's first 200 s, sigma against the paper's
law over 100 s each with the failures moved early (see that test), and a 20 s
``ftc-ros run`` of the file with a decimated bag. Every check compares a modified run
with the unmodified one, or a run with the bound it must keep, so each can fail.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ftc_ros.core.result import STATUS_OK
from ftc_ros.report import GROWTH_BOUNDED, estimate_growth
from ftc_ros.runner import variant_scenarios
from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of

ROOT = Path(__file__).resolve().parents[1]
NOISE = ROOT / 'config' / 'kamali2017_noise.yaml'
PAPER = ROOT / 'config' / 'kamali2017.yaml'
MODIFICATIONS = ('sigma', 'e_mod', 'projection', 'dead_zone')


def _variant(modification, *sets):
    """The config's report.variants scenario of ``modification`` (as the report builds it)."""
    scn = load_scenario(NOISE, list(sets))
    found = [v for v in variant_scenarios(scn).values() if v.modification == modification]
    assert len(found) == 1, f'report.variants: expected one {modification} entry'
    return found[0]


def _run(scn):
    res = system_of(scn).run_offline(scn)
    assert res.status == STATUS_OK, res.message
    return res


def _rms_e(res, t_from):
    en = res.e_norm[res.t >= t_from]
    return float(np.sqrt(np.mean(en ** 2)))


def test_config_loads_and_passes_its_checks():
    """The file loads as shipped: the paper's scenario, long, noisy, one variant each."""
    scn = load_scenario(NOISE)
    assert system_of(scn).check(scn).ok
    paper = load_scenario(PAPER)
    assert scn.dt == paper.dt == 5e-4 and scn.duration >= 2000.0
    for name in ('A', 'Ad', 'B', 'Bf', 'C', 'x0', 'gamma', 'gamma_i', 'lam'):
        assert np.array_equal(getattr(scn, name), getattr(paper, name)), name  # the paper's
    assert [(f.actuator, f.mode, f.value, f.start_time) for f in scn.failures] == \
        [(f.actuator, f.mode, f.value, f.start_time) for f in paper.failures]
    assert scn.modification == 'none' and not paper.sensor_faults
    assert len(scn.sensor_faults) == 3 and all(s.value > 0 for s in scn.sensor_faults)
    built = variant_scenarios(scn)
    assert sorted(v.modification for v in built.values()) == sorted(MODIFICATIONS)
    for v in built.values():
        assert system_of(v).check(v).ok and v.duration == scn.duration


def test_projection_keeps_every_estimate_inside_its_bounds():
    """Projection (the config's bounds), the noisy scenario's first 200 s (CI's limit).

    Every estimate group's norm stays inside its ball at every step (up to rounding:
    the norm recomputed after the radial scaling may exceed the radius by a few ulp),
    the balls bind (so projection is what keeps them: the paper's law leaves them in the
    same window), and tracking is kept (the 2000 s run: the same, see docs).
    """
    scn = _variant('projection', 'scenario.duration=200')
    res = _run(scn)
    bounds = np.asarray(scn.projection_bounds, dtype=float)
    est = res.estimate_norms
    assert est.shape == (res.steps, bounds.size) == (400000, 3)
    assert np.all(np.isfinite(est))
    for g, name in enumerate(res.estimate_names):
        worst = int(np.argmax(est[:, g]))
        assert est[worst, g] <= bounds[g] * (1.0 + 1e-12), \
            f'{name}: {est[worst, g]!r} > bound {bounds[g]} at t = {res.t[worst]} s'
    peak = est.max(axis=0)
    assert np.all(peak >= bounds * (1.0 - 1e-6)), f'bounds never reached: {peak} < {bounds}'
    base = _run(load_scenario(NOISE, ['scenario.duration=200']))
    assert np.all(base.estimate_norms.max(axis=0) > bounds)     # none leaves every ball
    # tracking: the bias floor (0.02) plus a little, as the paper's law over [150, 200] s
    assert _rms_e(res, 150.0) < 1.2 * _rms_e(base, 150.0) < 0.03


def test_projection_bounds_hold_the_noise_free_estimates():
    """The bounds are the noise-free paper run's maxima with >= 20 % margin (the config).

    So every ball holds theta* of the failure patterns the run reaches: projection
    costs nothing without noise (the noise-free run, 200 s, is not the noisy scenario).
    """
    bounds = np.asarray(_variant('projection').projection_bounds, dtype=float)
    clean = _run(load_scenario(PAPER))
    peak = clean.estimate_norms.max(axis=0)
    assert np.all(peak * 1.2 <= bounds), f'noise-free maxima {peak}, bounds {bounds}'
    proj = _run(load_scenario(PAPER, ['controller.modification=projection',
                                      f'controller.projection_bounds={bounds.tolist()}']))
    assert np.array_equal(proj.estimate_norms, clean.estimate_norms)    # never active
    assert np.array_equal(proj.e, clean.e)


EARLY = ['scenario.duration=100', 'failures.times=[10.0, 20.0]']


def test_sigma_keeps_the_estimates_bounded_where_none_drifts():
    """The config's sigma against the paper's law, 100 s each: 200 s in all.

    Growth (max ||theta|| over [T/2, T] / over [0, T/2]) needs both halves past the
    failures' transients: on the paper's timeline (failures at 60 and 100 s) that takes
    the whole 2000 s run. Here the failures come at 10 and 20 s and the bias at 30 s,
    so [0, 50] s holds every transient and [50, 100] s is steady state, and 100 s per
    run keeps the test within CI's 200 s of the noisy scenario. The noise-free law
    over the same window is bounded: what grows under noise is drift, not the failures.
    """
    none = _run(load_scenario(NOISE, EARLY + ['sensor_faults.times=[0.0, 0.0, 30.0]']))
    sigma = _run(_variant('sigma', *EARLY, 'sensor_faults.times=[0.0, 0.0, 30.0]'))
    clean = _run(load_scenario(PAPER, EARLY))
    g_none, g_sigma, g_clean = (estimate_growth(r) for r in (none, sigma, clean))
    assert g_clean <= GROWTH_BOUNDED, g_clean      # noise-free: bounded in this window
    assert g_none > 1.2, g_none                    # noisy: the paper's law drifts
    assert g_sigma <= GROWTH_BOUNDED, g_sigma      # sigma: bounded
    # sigma pays in tracking (docs) but still tracks; none's floor is the bias (0.02)
    assert 0.019 < _rms_e(none, 50.0) < _rms_e(sigma, 50.0) < 0.06


def _topic_counts(bag: Path) -> dict:
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {x['topic_metadata']['name']: x['message_count']
            for x in meta['topics_with_message_count']}


def test_cli_run_records_every_20th_step_and_draws_variants(tmp_path):
    """``ftc-ros run`` of the file for 20 s with --record-every 20 (5 runs: 100 s in all)."""
    out = tmp_path / 'noise'
    proc = subprocess.run([sys.executable, '-m', 'ftc_ros.cli', 'run', str(NOISE),
                           '--duration', '20', '--out', str(out), '--record-every', '20'],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, 'MPLBACKEND': 'Agg'})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    steps = 40000                       # 20 s at dt 5e-4
    counts = _topic_counts(out / 'bag')
    assert abs(counts['/plant/state'] - steps // 20) <= 5, counts
    assert abs(counts['/sensors/measured'] - steps // 20) <= 5, counts
    png = out / 'report' / 'variants.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20000
    metrics = json.loads((out / 'report' / 'metrics.json').read_text())
    assert metrics['steps'] == steps and metrics['estimate_growth'] is not None
    runs = metrics['baselines']
    assert sorted(k.split(';')[0] for k in runs) == sorted(f'modification={m}'
                                                           for m in MODIFICATIONS)
    assert all(r['steps'] == steps and r['estimate_growth'] is not None
               for r in runs.values())


if __name__ == '__main__':      # pragma: no cover
    sys.exit(pytest.main([__file__, '-v']))
