"""Benchmark of the cooperating-arms controller and offline engine (prints figures).

    python bench/bench_arms.py [--steps N] [--config FILE]

Prints: one adaptive controller step (eq. (13)-(16)) with the scenario's
full, pruned pattern set -- median and p99 in microseconds over N calls of
the per-step method the node uses; the same for the computed-torque
baseline and one plant step (RK4); and the wall time of the 10 s scenario
offline (compiled loop, after a warm-up run that compiles and caches the
kernels).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:          # run from a checkout without the colcon environment
    sys.path.insert(0, str(ROOT))

from ftc_ros.systems.cooperating_arms.scenario import load_arms_scenario  # noqa: E402
from ftc_ros.systems.cooperating_arms.engine import build_arms_system, run_offline  # noqa: E402


def _timed(fn, steps: int) -> np.ndarray:
    for _ in range(min(200, steps)):
        fn()
    out = np.empty(steps)
    for i in range(steps):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3


def _line(label: str, us: np.ndarray) -> str:
    return (f'{label:44s} median {np.median(us):8.1f} us   p99 {np.percentile(us, 99):8.1f} us'
            f'   ({us.shape[0]} calls)')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=5000)
    ap.add_argument('--config', default=str(ROOT / 'config' / 'cooperating_arms.yaml'))
    args = ap.parse_args(argv)
    scn = load_arms_scenario(args.config)
    sysm = build_arms_system(scn)
    ctrl = sysm.controller
    pats = sysm.patterns
    print(f'scenario {scn.name}: {scn.m} arms x {scn.n} joints, dt = {scn.dt:g} s, '
          f'{pats.N} failure patterns ({len(pats.pruned)} pruned), '
          f'{ctrl.state_size} adaptive states')
    k = int(round(4.0 / scn.dt))
    ym, ymd, ymdd = sysm.reference.step(k)
    x = np.concatenate([ym + 1e-4, ymd + 1e-3])
    v = np.empty(ctrl.N)
    us = _timed(lambda: ctrl.step(x, ym, ymd, ymdd, v), args.steps)
    print(_line('adaptive controller step (full pattern set)', us))
    ct = build_arms_system(scn, 'computed_torque').controller
    print(_line('computed-torque controller step', _timed(lambda: ct.step(x, ym, ymd, ymdd, v),
                                                          args.steps)))
    plant = sysm.plant
    x0 = plant.x.copy()
    u = np.array(v)

    def plant_step():
        plant.x[:] = x0
        plant.step(u)
    print(_line('plant step (RK4, 4 IK + model evaluations)', _timed(plant_step, args.steps)))
    t0 = time.perf_counter()
    run_offline(scn, duration=0.01)             # compile / load the cached loop
    warm = time.perf_counter() - t0
    for kind in ('adaptive', 'computed_torque'):
        t0 = time.perf_counter()
        res = run_offline(scn, kind=kind)
        wall = time.perf_counter() - t0
        en = np.linalg.norm(res.e[:, :2], axis=1)
        print(f'offline {scn.duration:g} s scenario, {kind:16s} wall {wall:6.2f} s '
              f'({res.steps} steps, {1e6 * wall / res.steps:.1f} us/step; '
              f'|e| at end {en[-1]:.3g} m, status {res.status})')
    print(f'(first offline call incl. loading/compiling the loop: {warm:.2f} s)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
