"""Benchmark of failure campaigns (prints figures; asserts nothing).

    python bench/bench_campaign.py [--cases N] [--duration S] [--repeat R] [--no-dask]
                                   [--sweep] [--keep DIR]

* **Workers**: one spec of ``--cases`` Kamali cases (which actuator sticks x
  the stuck value; default 32), ``--duration`` 60 s each at the paper's dt = 5e-4) run with
  ``--workers 1`` and ``--workers 2`` in turn, ``--repeat`` times, alternating: cases
  per second of each and their ratio (floor 1.8 on 2 CPUs).
* **Overhead per case**: the 1-worker run's wall time per case less the worker's engine
  and metrics time of the case (``timings`` of each row). What remains is spec
  expansion, scenario build, check, scheduling, the pipe, the database write and the
  driver's start-up, amortised over the run. It is printed against the engine's own
  time (floor 10 %), with the worker's median build and check times.
* **Dask** (unless ``--no-dask``): a local cluster (``dask scheduler`` and ``dask worker
  --no-nanny`` as separate processes). A warm-up campaign first (the workers load the
  compiled kernels), then the same spec on 2 workers, then on 1 after the other is
  retired: the ratio (floor 1.6).
* ``--sweep``: the shipped ``config/campaigns/kamali_stuck_sweep.yaml`` (224 cases of
  200 s) with every usable CPU: its wall time (the README states it).

Every figure comes with the load average and the share of CPU the hypervisor stole.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (str(ROOT), str(ROOT / 'bench')):
    if p not in sys.path:
        sys.path.insert(0, p)

from bench_graph import cpu_counters, loadavg, steal_share  # noqa: E402

from ftc_ros.campaign.run import run_campaign  # noqa: E402

KAMALI = ROOT / 'config' / 'kamali2017.yaml'
SWEEP = ROOT / 'config' / 'campaigns' / 'kamali_stuck_sweep.yaml'
FLOOR_WORKERS = 1.8
FLOOR_OVERHEAD = 0.10
FLOOR_DASK = 1.6


def write_spec(path: Path, cases: int, duration: float) -> Path:
    """A grid of one-failure Kamali cases: 4 actuators x max(2, cases/4) stuck values."""
    per = max(2, cases // 4)
    path.write_text(f"""\
campaign: {{name: bench, base: {KAMALI}}}
set:
  scenario.duration: {float(duration)}
  failures.actuators: [u11]
  failures.modes: [stuck]
  failures.values: [0.0]
  failures.times: [{min(20.0, duration / 3):.1f}]
  failures.durations: [0.0]
axes:
  - key: failures.actuators[0]
    values: [u11, u12, u21, u22]
  - key: failures.values[0]
    range: [-1.5, 1.5]
    num: {per}
""")
    return path


def _timings(out: Path) -> list:
    con = sqlite3.connect(out / 'campaign.sqlite')
    try:
        return [json.loads(t) for (t,) in con.execute('SELECT timings FROM cases') if t]
    finally:
        con.close()


def measure(spec: Path, tmp: Path, label: str, **kw) -> dict:
    """One campaign run: wall time, cases per second, per-case worker timings."""
    out = tmp / f'{label}_{time.monotonic_ns()}'
    c0, load0 = cpu_counters(), loadavg()
    t0 = time.perf_counter()
    summary = run_campaign(spec, out, progress=False, **kw)
    wall = time.perf_counter() - t0
    tm = _timings(out)
    n = summary['cases']
    return {'label': label, 'wall': wall, 'cases': n, 'rate': n / wall, 'timings': tm,
            'counts': summary['counts'], 'steal': steal_share(c0, cpu_counters()),
            'load': f'{load0} -> {loadavg()}'}


def _line(f: dict) -> str:
    return (f'{f["label"]:>10}: {f["cases"]} cases in {f["wall"]:.2f} s = {f["rate"]:.2f} '
            f'cases/s ({", ".join(f"{k} {v}" for k, v in f["counts"].items())}; load '
            f'{f["load"]}, steal {100 * f["steal"]:.1f} %)')


def overhead(f: dict, workers: int = 1) -> dict:
    """Per-case overhead of a run against its cases' engine time."""
    tm = f['timings']
    engine = statistics.fmean(t.get('engine', 0.0) for t in tm)
    metrics = statistics.fmean(t.get('metrics', 0.0) for t in tm)
    per_case = f['wall'] * workers / f['cases']
    over = per_case - engine - metrics
    return {'engine': engine, 'metrics': metrics, 'per_case': per_case, 'overhead': over,
            'share': over / engine if engine > 0 else float('nan'),
            'build': statistics.median(t.get('build', 0.0) for t in tm),
            'check': statistics.median(t.get('check', 0.0) for t in tm),
            'check_max': max(t.get('check', 0.0) for t in tm)}


class DaskCluster:
    """A scheduler and workers started with the ``dask`` command, in their own sessions."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.dask = str(Path(sys.executable).parent / 'dask')
        self.env = {**os.environ, 'PYTHONPATH': os.pathsep.join(
            [str(ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p])}
        self.procs = []
        self.file = tmp / 'scheduler.json'
        self._start([self.dask, 'scheduler', '--port', '0', '--host', '127.0.0.1',
                     '--scheduler-file', str(self.file), '--no-dashboard'])
        t_end = time.monotonic() + 60
        while not self.file.exists() and time.monotonic() < t_end:
            time.sleep(0.1)
        self.address = json.loads(self.file.read_text())['address']

    def _start(self, cmd):
        self.procs.append(subprocess.Popen(cmd, env=self.env, stdout=subprocess.DEVNULL,
                                           stderr=subprocess.DEVNULL, start_new_session=True))

    def add_worker(self, i: int) -> None:
        """One more single-threaded worker without a nanny."""
        self._start([self.dask, 'worker', '--scheduler-file', str(self.file), '--nthreads',
                     '1', '--memory-limit', '0', '--no-nanny', '--no-dashboard', '--host',
                     '127.0.0.1', '--local-directory', str(self.tmp / f'w{i}')])

    def wait_for(self, n: int) -> None:
        """Until ``n`` workers are connected."""
        from distributed import Client
        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(n, timeout=120)

    def retire_one(self) -> None:
        """Retire (and close) one of the workers."""
        from distributed import Client
        with Client(self.address, timeout=60) as c:
            workers = sorted(c.scheduler_info()['workers'])
            c.retire_workers(workers=workers[-1:], close_workers=True)
            t_end = time.monotonic() + 30
            while len(c.scheduler_info()['workers']) > len(workers) - 1 and \
                    time.monotonic() < t_end:
                time.sleep(0.1)

    def close(self) -> None:
        """SIGTERM every process group, SIGKILL after 10 s."""
        for p in self.procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except OSError:
                pass
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)


def main(argv=None) -> int:
    """Run the benchmark; print the figures and the floors."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--cases', type=int, default=32)
    ap.add_argument('--duration', type=float, default=60.0)
    ap.add_argument('--repeat', type=int, default=2)
    ap.add_argument('--no-dask', action='store_true')
    ap.add_argument('--sweep', action='store_true', help='also the shipped 224-case sweep')
    ap.add_argument('--keep', type=Path, help='keep the campaign directories here')
    args = ap.parse_args(argv)
    os.environ.setdefault('NUMBA_CACHE_DIR', str(ROOT / 'build' / 'numba_cache'))
    from ftc_ros.cpus import usable_cpus
    tmp = args.keep or Path(tempfile.mkdtemp(prefix='bench_campaign_'))
    tmp.mkdir(parents=True, exist_ok=True)
    print(f'bench_campaign: {args.cases} Kamali cases of {args.duration:g} s (dt 5e-4), '
          f'{usable_cpus()} usable CPU(s), repeat {args.repeat}')
    spec = write_spec(tmp / 'spec.yaml', args.cases, args.duration)
    measure(write_spec(tmp / 'warm.yaml', 8, 1.0), tmp, 'warm-up', workers=1)
    runs = {1: [], 2: []}
    for _ in range(args.repeat):
        for w in (1, 2):
            f = measure(spec, tmp, f'{w} worker' + ('s' if w > 1 else ''), workers=w)
            runs[w].append(f)
            print(_line(f))
    r1 = statistics.median(f['rate'] for f in runs[1])
    r2 = statistics.median(f['rate'] for f in runs[2])
    ratio = r2 / r1
    print(f'workers 2 / 1: {ratio:.2f}x (median cases/s {r2:.2f} / {r1:.2f})')
    ov = overhead(min(runs[1], key=lambda f: f['wall']))
    print(f'per case (best 1-worker run): {1e3 * ov["per_case"]:.1f} ms wall, engine '
          f'{1e3 * ov["engine"]:.1f} ms, metrics {1e3 * ov["metrics"]:.1f} ms; overhead '
          f'{1e3 * ov["overhead"]:.1f} ms = {100 * ov["share"]:.1f} % of the engine (build '
          f'median {1e3 * ov["build"]:.2f} ms, check median {1e3 * ov["check"]:.3f} ms, '
          f'uncached {1e3 * ov["check_max"]:.1f} ms)')
    dask_ratio = None
    if not args.no_dask:
        cl = DaskCluster(tmp)
        try:
            cl.add_worker(0)
            cl.add_worker(1)
            cl.wait_for(2)
            measure(write_spec(tmp / 'warm.yaml', 8, 1.0), tmp, 'dask warm',
                    scheduler=cl.address)
            d2 = measure(spec, tmp, 'dask 2', scheduler=cl.address)
            print(_line(d2))
            cl.retire_one()
            d1 = measure(spec, tmp, 'dask 1', scheduler=cl.address)
            print(_line(d1))
            dask_ratio = d2['rate'] / d1['rate']
            print(f'dask 2 workers / 1: {dask_ratio:.2f}x')
        finally:
            cl.close()
    sweep = None
    if args.sweep:
        sweep = measure(SWEEP, tmp, 'sweep')
        print(_line(sweep) + f' [the shipped sweep, {usable_cpus()} worker(s)]')
    print('floors (issue 11):')
    print(f'  workers 2 / 1 >= {FLOOR_WORKERS}: {ratio:.2f} '
          f'{"met" if ratio >= FLOOR_WORKERS else "NOT met"}')
    print(f'  overhead <= {100 * FLOOR_OVERHEAD:.0f} % of the engine: '
          f'{100 * ov["share"]:.1f} % {"met" if ov["share"] <= FLOOR_OVERHEAD else "NOT met"}')
    if dask_ratio is not None:
        print(f'  dask 2 / 1 >= {FLOOR_DASK}: {dask_ratio:.2f} '
              f'{"met" if dask_ratio >= FLOOR_DASK else "NOT met"}')
    if sweep is not None:
        print(f'  shipped sweep: {sweep["cases"]} cases in {sweep["wall"]:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
