"""Benchmark: the Kamali 2017 scenario offline, compiled step vs a plain numpy step.

Prints wall time and real-time factor of the 200 s scenario at dt = 1e-3 (and at
the shipped dt), beside a straightforward numpy implementation of the same
equations (plant RK4 with Hermite-interpolated delay, the controller of
eq. (35)-(37)/(43), the actuator law) timed in the same process over a shorter
span, and the largest difference between the two trajectories there.
Then the end-to-end figure of issue 13: ``ftc-ros run config/kamali2017.yaml --out DIR``
(the paper's 200 s, baselines, bag, report) as a new process, three times after one
warm-up run (numba cache warm), the median and its parts (engine, baselines, bag,
report, the rest: interpreter start and imports), and the CPU steal meanwhile.
Figures, not asserts: run with ``./dev bench`` or ``python bench/bench_kamali.py``
(``--e2e`` for the end-to-end part only).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ftc_ros.systems.kamali.controller import filter_realisation, zoh  # noqa: E402
from ftc_ros.systems.kamali.engine import run_offline  # noqa: E402
from ftc_ros.scenario import load_scenario  # noqa: E402


def numpy_run(scn, duration):
    """The same closed loop, one numpy operation at a time (the baseline)."""
    dt = scn.dt
    K = int(round(duration / dt))
    n, M, N = scn.n, scn.M, scn.N
    A, Ad, B, Bf, C = scn.A, scn.Ad, scn.B, scn.Bf, scn.C
    cap = int(math.ceil(scn.delay_max / dt)) + 4
    hist_x = np.zeros((cap, n))
    hist_dx = np.zeros((cap, n))
    x = scn.x0.copy()
    F, g = filter_realisation(scn.lam)
    phi, gam = zoh(F, g, dt)
    nf = F.shape[0]
    zv = np.zeros((M, nf))
    zy = np.zeros((M, nf))
    P = M + 2 * M * nf + scn.reference.size + 1
    theta = [np.zeros(P + (M - 1 - i)) for i in range(M)]
    integ = np.zeros(M)
    ym = scn.y_m0.copy()
    a_m = scn.a_m
    ephi = np.exp(-a_m * dt)
    egam = -np.expm1(-a_m * dt) / a_m
    stuck = np.zeros(N, bool)
    ubar = np.zeros(N)
    fails = sorted(scn.failures, key=lambda f: f.start_time)
    ys = np.empty((K, M))

    def delayed(tau, k):
        if tau < 0:
            return scn.x_hist
        s = tau / dt
        j = int(math.floor(s))
        th = s - j
        a, b = j % cap, (j + 1) % cap
        h00 = 2 * th ** 3 - 3 * th ** 2 + 1
        h10 = th ** 3 - 2 * th ** 2 + th
        h01 = -2 * th ** 3 + 3 * th ** 2
        h11 = th ** 3 - th ** 2
        return h00 * hist_x[a] + h10 * dt * hist_dx[a] + h01 * hist_x[b] + h11 * dt * hist_dx[b]

    def f(t, xx, xd, u):
        return A @ xx + Ad @ xd + B @ u + Bf @ scn.disturbance(np.array([t]))[0]

    for k in range(K):
        t = k * dt
        r = scn.reference(np.array([t]))[0]
        ymk = ym.copy()
        ym = ephi * ym + egam * r
        y = C @ x
        ys[k] = y
        e = y - ymk
        base = np.concatenate([e, zv.T.ravel(), zy.T.ravel(), r, [1.0]])
        vo = np.zeros(M)
        omegas = [None] * M
        for i in range(M - 1, -1, -1):
            om = np.concatenate([base, vo[i + 1:]])
            omegas[i] = om
            s = np.clip(e[i] / scn.robust_boundary, -1, 1) if scn.robust_boundary > 0 \
                else np.sign(e[i])
            vo[i] = theta[i] @ om - scn.gamma_i[i] * scn.sign_d[i] * s * integ[i]
        for i in range(M):
            theta[i] = theta[i] - dt * scn.sign_d[i] * scn.gamma[i] * e[i] * omegas[i]
        integ = integ + dt * np.abs(e)
        zv = zv @ phi.T + np.outer(vo, gam)
        zy = zy @ phi.T + np.outer(y, gam)
        v = vo[scn.groups]
        for fl in fails:
            if not stuck[fl.actuator] and t >= fl.start_time - 1e-12:
                stuck[fl.actuator] = True
                ubar[fl.actuator] = fl.value
        u = np.where(stuck, ubar, v)
        d = [scn.delay(np.array([t + c * dt]))[0] for c in (0.0, 0.5, 1.0)]
        slot = k % cap
        hist_x[slot] = x
        hist_dx[slot] = hist_dx[(k - 1) % cap]
        k1 = f(t, x, delayed(t - d[0], k), u)
        hist_dx[slot] = k1
        xd = delayed(t + 0.5 * dt - d[1], k)
        k2 = f(t + 0.5 * dt, x + 0.5 * dt * k1, xd, u)
        k3 = f(t + 0.5 * dt, x + 0.5 * dt * k2, xd, u)
        k4 = f(t + dt, x + dt * k3, delayed(t + dt - d[2], k), u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ys


def _steal_ticks() -> int:
    """CPU steal (USER_HZ ticks, all CPUs) from /proc/stat (0 where there is none)."""
    try:
        with open('/proc/stat', encoding='ascii') as fh:
            fields = fh.readline().split()
        return int(fields[8]) if len(fields) > 8 else 0
    except OSError:
        return 0


def end_to_end(repeats: int = 3) -> None:
    """``ftc-ros run`` of the paper's scenario as a user runs it: median and parts."""
    exe = shutil.which('ftc-ros') or str(ROOT / 'install' / 'ftc_ros' / 'bin' / 'ftc-ros')
    tmp = Path(tempfile.mkdtemp(prefix='bench_e2e_'))
    env = dict(os.environ, FTC_ROS_PROGRESS='0')
    rows = []
    try:
        for i in range(repeats + 1):              # the first run warms the caches
            out = tmp / f'run{i}'
            env['FTC_ROS_TIMINGS_FILE'] = str(tmp / f't{i}.json')
            steal0 = _steal_ticks()
            t0 = time.perf_counter()
            subprocess.run([exe, 'run', str(ROOT / 'config' / 'kamali2017.yaml'), '--out',
                            str(out)], check=True, env=env, stdout=subprocess.DEVNULL)
            wall = time.perf_counter() - t0
            steal = (_steal_ticks() - steal0) / os.sysconf('SC_CLK_TCK')
            parts = json.loads((tmp / f't{i}.json').read_text())
            if i:
                rows.append((wall, steal, parts))
            shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rows.sort(key=lambda r: r[0])
    wall, steal, parts = rows[len(rows) // 2]
    rest = wall - sum(parts.get(k, 0.0) for k in ('engine', 'baselines', 'bag', 'report'))
    print(f'end to end, ftc-ros run config/kamali2017.yaml (200 s, 400 000 steps, baselines, '
          f'bag, report), median of {len(rows)}: {wall:.2f} s '
          f'(runs: {", ".join(f"{r[0]:.2f}" for r in sorted(rows, key=lambda r: r[0]))} s; '
          f'steal {steal:.2f} s)')
    print(f'  parts: engine {parts["engine"]:.2f} s, baselines (after the engine) '
          f'{parts["baselines"]:.2f} s, bag {parts["bag"]:.2f} s, report (after the bag) '
          f'{parts["report"]:.2f} s, start-up, imports and the rest {rest:.2f} s; '
          f'CPU {parts["process"]:.2f} s in all')
    med = statistics.median(r[0] for r in rows)
    print(f'  floor 5 s, goal 2.5 s; median of the runs {med:.2f} s on {os.cpu_count()} '
          f'cores, load average {os.getloadavg()[0]:.2f}')


def main():
    if '--e2e' in sys.argv:
        end_to_end()
        return
    cfg = ROOT / 'config' / 'kamali2017.yaml'
    print(f'machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}')
    for dt in (1e-3, None):
        scn = load_scenario(cfg, [f'scenario.dt={dt}'] if dt else [])
        run_offline(scn, duration=0.1)              # compile / load the cache
        t0 = time.perf_counter()
        res = run_offline(scn)
        wall = time.perf_counter() - t0
        print(f'compiled step, 200 s at dt = {scn.dt:g} s ({res.steps} steps): {wall:.2f} s '
              f'wall, {scn.duration / wall:.0f} x real time, {wall / res.steps * 1e6:.2f} us '
              f'per step ({res.status})')
    scn = load_scenario(cfg, ['scenario.dt=0.001'])
    span = 10.0
    t0 = time.perf_counter()
    ys = numpy_run(scn, span)
    wall_np = time.perf_counter() - t0
    ref = run_offline(scn, duration=span)
    t0 = time.perf_counter()
    run_offline(scn, duration=span)
    wall_c = time.perf_counter() - t0
    diff = np.abs(ys - ref.y).max()
    steps = ys.shape[0]
    print(f'numpy baseline, {span:g} s at dt = 1e-3 ({steps} steps): {wall_np:.2f} s wall, '
          f'{wall_np / steps * 1e6:.1f} us per step, {span / wall_np:.1f} x real time')
    print(f'compiled, same span: {wall_c:.3f} s: {wall_np / wall_c:.0f} x faster than numpy; '
          f'max |y_numpy - y_compiled| = {diff:.2e}')
    print('floor: 100 x faster than real time at dt = 1e-3 (200 s in under 2 s)')
    end_to_end()


if __name__ == '__main__':
    main()
