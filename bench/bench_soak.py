"""Soak benchmark: the realtime graph for minutes, watched per node (prints; asserts nothing).

    python bench/bench_soak.py [--minutes M] [--compose] [--sample S] [--keep DIR]

Runs ``config/kamali2017.yaml`` through ``ftc-ros run --mode realtime`` (200 Hz,
dt = 5 ms, Gamma = (50, 10) as the realtime test, the two failures at 10 s and 20 s)
for ``--minutes`` (default 30) and samples every node process each ``--sample``
seconds (default 1): resident memory (``VmRSS``), open file descriptors
(``/proc/PID/fd``) and CPU time. It then prints per node:

* the RSS at the end of minute 1 and of the last minute, the growth per minute
  between them, and the largest one-minute growth after the first minute;
* open descriptors at the end of minute 1 and at the end (and their maximum);
* CPU per minute (s of CPU per minute of run);
* the missed-period rate per minute of the run (``timing.json``: one flag per step).

:func:`soak` is what ``tests/test_soak.py`` runs for 2 minutes.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:          # run from a checkout
    sys.path.insert(0, str(ROOT))
KAMALI = ROOT / 'config' / 'kamali2017.yaml'
#: the realtime test's settings (tests/test_graph.py): 200 Hz, the gains that hold there
SETS = ['scenario.dt=0.005', 'controller.gamma=[50.0, 10.0]', 'failures.times=[10.0, 20.0]']
_TICK = os.sysconf('SC_CLK_TCK')
_PAGE = os.sysconf('SC_PAGE_SIZE')


def sample(pid: int) -> Optional[Dict[str, float]]:
    """RSS (bytes), open descriptors and CPU seconds of a live process (None once gone)."""
    try:
        statm = Path(f'/proc/{pid}/statm').read_text().split()
        stat = Path(f'/proc/{pid}/stat').read_text()
        fds = len(os.listdir(f'/proc/{pid}/fd'))
    except OSError:
        return None
    fields = stat[stat.rindex(')') + 2:].split()
    cpu = (int(fields[11]) + int(fields[12])) / _TICK
    return {'rss': int(statm[1]) * _PAGE, 'fds': fds, 'cpu': cpu}


def soak(minutes: float, out: Path, compose: bool = False, sample_s: float = 1.0,
         domain_id: Optional[int] = None, env: Optional[dict] = None) -> dict:
    """Run the realtime graph for ``minutes`` and sample its nodes; return the series.

    ``{'nodes': {name: [{'t', 'rss', 'fds', 'cpu'}, ...]}, 't_start', 'returncode',
    'output', 'missed': [flags per step], 'dt'}``; ``t`` counts from the plant's start.
    """
    out = Path(out)
    duration = 60.0 * minutes
    cmd = [sys.executable, '-m', 'ftc_ros.cli', 'run', str(KAMALI), '--mode', 'realtime',
           '--out', str(out), '--no-baselines']
    if compose:
        cmd.append('--compose')
    if domain_id is not None:
        cmd += ['--domain-id', str(domain_id)]
    for s in SETS + [f'scenario.duration={duration}']:
        cmd += ['--set', s]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, **(env or {})}, cwd=ROOT)
    series: Dict[str, List[dict]] = {}
    t_start = None
    try:
        pids_file = out / 'pids.json'
        deadline = time.monotonic() + 180
        while not pids_file.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        if not pids_file.exists():
            raise RuntimeError(f'no pids.json: {proc.communicate(timeout=60)[0][-2000:]}')
        pids = json.loads(pids_file.read_text())
        by_pid: Dict[int, str] = {}
        for name, pid in pids.items():          # composed: one process for several nodes
            by_pid.setdefault(pid, name if not compose else 'graph_container')
        log = out / 'logs' / ('graph_container.log' if compose else 'plant_sim.log')
        while proc.poll() is None and time.monotonic() < deadline:
            if log.exists() and ']: start' in log.read_text(errors='replace'):
                break
            time.sleep(0.2)
        t_start = time.monotonic()
        next_t = t_start
        while proc.poll() is None:
            now = time.monotonic()
            for pid, name in by_pid.items():
                s = sample(pid)
                if s is not None:
                    s['t'] = now - t_start
                    series.setdefault(name, []).append(s)
            next_t += sample_s
            time.sleep(max(0.0, next_t - time.monotonic()))
        output = proc.communicate(timeout=600)[0]
    finally:
        if proc.poll() is None:         # the launcher stops its nodes on SIGINT
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        from ftc_ros.launch import kill_leftover_nodes
        kill_leftover_nodes(out)
    timing = out / 'timing.json'
    data = json.loads(timing.read_text()) if timing.exists() else {}
    return {'nodes': series, 'returncode': proc.returncode, 'output': output,
            'missed': data.get('missed', []), 'dt': 0.005, 'minutes': minutes}


def at(series: List[dict], t: float) -> dict:
    """The last sample at or before ``t`` s (the first one if none)."""
    best = series[0]
    for s in series:
        if s['t'] <= t:
            best = s
    return best


def summary(res: dict) -> Dict[str, dict]:
    """Per node: RSS and descriptors at 60 s and at the run's end, growth per minute, CPU/min.

    Samples of the last second (the shutdown, when descriptors close) are left out.
    """
    out = {}
    run_end = 60.0 * res['minutes'] - 1.0     # samples after it may be of the shutdown
    for name, s in sorted(res['nodes'].items()):
        s = [x for x in s if x['t'] <= run_end] or s[:1]
        end = s[-1]
        m1 = at(s, 60.0)
        span_min = max((end['t'] - m1['t']) / 60.0, 1e-9)
        steps = []
        for k in range(2, int(end['t'] // 60) + 1):
            steps.append(at(s, 60.0 * k)['rss'] - at(s, 60.0 * (k - 1))['rss'])
        out[name] = {'rss_min1': m1['rss'], 'rss_end': end['rss'],
                     'rss_growth_per_min': (end['rss'] - m1['rss']) / span_min,
                     'rss_max_minute_growth': max(steps) if steps else 0,
                     'fds_min1': m1['fds'], 'fds_end': end['fds'],
                     'fds_max': max(x['fds'] for x in s),
                     'cpu_per_min': (end['cpu'] - s[0]['cpu']) / max(
                         (end['t'] - s[0]['t']) / 60.0, 1e-9),
                     't_end': end['t']}
    return out


def missed_per_minute(res: dict) -> List[float]:
    """The share of missed periods in each minute of the run."""
    flags = res['missed']
    per = int(round(60.0 / res['dt']))
    return [sum(flags[i:i + per]) / max(len(flags[i:i + per]), 1)
            for i in range(0, len(flags), per)]


def main(argv=None) -> int:
    """Run the soak and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=30.0)
    ap.add_argument('--compose', action='store_true')
    ap.add_argument('--sample', type=float, default=1.0)
    ap.add_argument('--keep', type=Path)
    args = ap.parse_args(argv)
    os.environ.setdefault('NUMBA_CACHE_DIR', str(ROOT / 'build' / 'numba_cache'))
    base = args.keep or Path(tempfile.mkdtemp(prefix='bench_soak_'))
    out = base / 'soak'
    print(f'bench_soak: realtime 200 Hz, {args.minutes:g} min, '
          f'{"composed" if args.compose else "five processes"} -> {out}')
    res = soak(args.minutes, out, compose=args.compose, sample_s=args.sample)
    print(f'run exit code {res["returncode"]}')
    mib = 2.0 ** 20
    for name, f in summary(res).items():
        print(f'{name:>20}: RSS {f["rss_min1"] / mib:.1f} MiB at 1 min -> '
              f'{f["rss_end"] / mib:.1f} MiB at {f["t_end"] / 60:.1f} min '
              f'({f["rss_growth_per_min"] / 1024:+.1f} KiB/min, largest minute '
              f'{f["rss_max_minute_growth"] / 1024:+.0f} KiB); fds {f["fds_min1"]} -> '
              f'{f["fds_end"]} (max {f["fds_max"]}); CPU {f["cpu_per_min"]:.1f} s/min')
    rates = missed_per_minute(res)
    print('missed periods per minute: ' + ', '.join(f'{100 * r:.2f} %' for r in rates))
    return 0


if __name__ == '__main__':
    sys.exit(main())
