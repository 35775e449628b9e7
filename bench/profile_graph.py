"""Where a realtime step's CPU goes, per node (prints figures; asserts nothing).

    python bench/profile_graph.py [--seconds S] [--rate HZ] [--compose] [--window S]
                                  [--keep DIR]

Runs ``config/kamali2017.yaml`` in realtime (Gamma as the realtime test, no failures
in the run) through the five node processes (or, ``--compose``, the composed graph) with
:func:`ftc_ros.launch.run_graph`, and after 5 s of settling measures, per node process:

* over a first window, untouched: CPU per step of the whole process and of its main
  thread (``/proc/PID/task/PID/stat``), the rest being the middleware's own threads
  (Fast DDS receive, event and discovery threads, the EventsExecutor's timer thread);
* over a second window, with py-spy (``pip install py-spy``; without it only the split
  above is printed): a native profile of the main thread (``py-spy record --native``),
  each sample put in a class by its innermost frame that names one:

  - ``wait``: blocked in the executor (a condition-variable or futex wait): not CPU, left
    out of the shares;
  - ``wake others``: a publish's ``sem_post`` / ``pthread_cond_signal``, the kernel
    waking the receiving process (a cost of one process per node);
  - ``publish``: the rest of ``rcl_publish`` (serialisation, Fast DDS history, SHM push);
  - ``convert``: message <-> Python conversion (``*__convert_from_py``/``convert_to_py``);
  - ``take``: ``rmw_take`` / ``rcl_take``;
  - ``kernel``: the numerics (``ftc_ros/core``, ``ftc_ros/systems``, numba);
  - ``executor``: rclpy's executor and the spin loop (dispatch, timers);
  - ``node python``: the nodes' own Python (``ftc_ros/nodes``, ``ftc_ros/bag``, rclpy's
    Python), numpy calls included;
  - ``other``: frames of none of these (the interpreter, libc).

  A class's microseconds per step are its share of the main thread's busy samples times
  the main thread's CPU per step of the first window (py-spy's sampling wakes every
  thread it samples, so CPU is not measured while it runs).

``--cprofile`` (no py-spy then): every node process runs its spin loop under cProfile
timed by the main thread's CPU clock (FTC_ROS_CPROFILE, :class:`ftc_ros.nodes.common.
CpuProfile`), and for each node the CPU per step of each class below and of the costliest
functions (self time) is printed, over the whole run. A wait costs nothing there, and the
work inside a call into rclpy's C++ is charged to that call: ``spin_once`` (take, message
conversion to Python, dispatch), ``publish`` (conversion, serialisation, the middleware's
write). The profiler's own cost a Python call (two reads of a thread clock, a syscall on
this VM) inflates the Python-heavy entries, so the totals run well above the untouched
figures: read the shares and the call counts, not the sums.

The figures depend on the machine and on what else it runs (load and the host's steal
share are printed).
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Dict, Optional

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / 'bench'):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from bench_graph import (KAMALI, RT_GAMMA, _START_LINE, cpu_counters, loadavg,  # noqa: E402
                         proc_cpu, processes_of, steal_share)
from ftc_ros.launch import run_graph  # noqa: E402
from ftc_ros.scenario import load_scenario  # noqa: E402

SETTLE_S = 5.0

#: (class, substrings of a frame that put a sample in it): the innermost frame that holds
#: one of them decides (numpy frames hold none, so their caller decides)
CLASSES = (
    ('wait', ('pthread_cond_timedwait', 'pthread_cond_wait', 'pthread_cond_clockwait',
              'futex_wait', 'sem_timedwait', 'epoll_wait', '__futex_abstimed_wait')),
    ('wake others', ('sem_post', 'pthread_cond_signal', 'pthread_cond_broadcast')),
    ('publish', ('rcl_publish', 'rmw_publish')),
    ('convert', ('convert_from_py', 'convert_to_py')),
    ('take', ('rmw_take', 'rcl_take')),
    ('kernel', ('ftc_ros/core/', 'ftc_ros/systems/', 'numba')),
    ('executor', ('spin_once', 'run_nodes', 'EventsExecutor')),
    ('node python', ('ftc_ros/nodes/', 'ftc_ros/bag/', 'rclpy/')),
)
SHOWN = [c for c, _ in CLASSES if c != 'wait'] + ['other']

#: (class, test of a pstats key (file, line, function)) for --cprofile: the first that holds
CP_CLASSES = (
    ('spin_once', lambda f, fn: f == '~' and 'spin_once' in fn),
    ('take', lambda f, fn: f == '~' and 'take' in fn),
    ('publish', lambda f, fn: f == '~' and 'publish' in fn),
    ('messages', lambda f, fn: '/msg/_' in f or '/srv/_' in f),
    ('kernel', lambda f, fn: 'ftc_ros/core/' in f or 'ftc_ros/systems/' in f),
    ('node python', lambda f, fn: 'ftc_ros/' in f),
    ('rclpy python', lambda f, fn: '/rclpy/' in f),
)
CP_SHOWN = [c for c, _ in CP_CLASSES] + ['other']
TOP = 12


def cprofile_table(path: Path, steps: float) -> list:
    """Lines for one node's cProfile dump: CPU per step by class, then the costliest."""
    import pstats
    st = pstats.Stats(str(path))
    by_class: Dict[str, float] = collections.Counter()
    rows = []
    for (f, line, fn), (_cc, nc, tt, ct, _callers) in st.stats.items():
        cls = next((c for c, test in CP_CLASSES if test(f, fn)), 'other')
        by_class[cls] += tt
        rows.append((tt, ct, nc, f'{os.path.basename(f)}:{line} {fn}' if f != '~' else fn))
    total = sum(by_class.values())
    out = [f'{path.stem.rsplit("-", 1)[0]}: {1e6 * total / steps:.0f} us/step profiled; '
           + ', '.join(f'{c} {1e6 * by_class.get(c, 0.0) / steps:.0f}' for c in CP_SHOWN)]
    out.append(f'    {"self":>7s} {"cum":>7s} {"calls":>6s}  (us/step, calls/step)')
    for tt, ct, nc, name in sorted(rows, reverse=True)[:TOP]:
        out.append(f'    {1e6 * tt / steps:7.1f} {1e6 * ct / steps:7.1f} {nc / steps:6.2f}  '
                   f'{name[:90]}')
    return out


def classify(stack: str) -> str:
    """The class of one collapsed py-spy stack (frames joined by ';', innermost last)."""
    for frame in reversed(stack.split(';')):
        for name, keys in CLASSES:
            if any(k in frame for k in keys):
                return name
    return 'other'


def shares(raw: Path) -> Dict[str, float]:
    """Share of each class among the non-waiting samples of a py-spy raw file."""
    counts: Dict[str, int] = collections.Counter()
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(' ')
        if stack:
            counts[classify(stack)] += int(n)
    busy = sum(n for c, n in counts.items() if c != 'wait')
    return {c: counts.get(c, 0) / busy for c in SHOWN} if busy else {}


class Window(threading.Thread):
    """Waits for the run's start, then measures the window (CPU, and py-spy if present)."""

    def __init__(self, out: Path, window_s: float, spy: Optional[str], rate: float):
        super().__init__(daemon=True)
        self.out, self.window_s, self.spy, self.rate = out, window_s, spy, rate
        self.pids: Dict[str, int] = {}
        self.cpu: Dict[str, tuple] = {}
        self.steps = 0.0

    def run(self) -> None:
        logs = [self.out / 'logs' / 'plant_sim.log', self.out / 'logs' / 'graph_container.log']
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any(
                log.exists() and _START_LINE.search(log.read_text()) for log in logs):
            time.sleep(0.05)
        time.sleep(SETTLE_S)
        self.pids = processes_of(json.loads((self.out / 'pids.json').read_text()))
        before = {n: (proc_cpu(p), proc_cpu(p, p)) for n, p in self.pids.items()}
        t0 = time.monotonic()
        time.sleep(self.window_s)
        elapsed = time.monotonic() - t0
        after = {n: (proc_cpu(p), proc_cpu(p, p)) for n, p in self.pids.items()}
        self.steps = elapsed * self.rate
        for name in self.pids:
            (a0, m0), (a1, m1) = before[name], after[name]
            if None not in (a0, m0, a1, m1):
                self.cpu[name] = (a1 - a0, m1 - m0)
        spies = []
        if self.spy:
            for name, pid in self.pids.items():
                cmd = [self.spy, 'record', '--native', '-p', str(pid), '-r', '250', '-d',
                       str(int(self.window_s)), '-f', 'raw', '-o',
                       str(self.out / f'profile_{name}.txt')]
                spies.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                              stderr=subprocess.DEVNULL))
        for p in spies:
            p.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=40.0, help='run length (simulated s)')
    ap.add_argument('--rate', type=float, default=200.0, help='control rate (Hz)')
    ap.add_argument('--window', type=float, default=15.0, help='each measured window (s)')
    ap.add_argument('--compose', action='store_true', help='the composed graph')
    ap.add_argument('--keep', type=Path, help='keep the run (and the raw profiles) in DIR')
    ap.add_argument('--cprofile', action='store_true',
                    help='cProfile (thread CPU clock) of each node process instead of py-spy')
    args = ap.parse_args(argv)
    if args.seconds < SETTLE_S + 2 * args.window + 2:
        ap.error(f'--seconds must be at least 2 x --window + {SETTLE_S + 2:g}')
    spy = None if args.cprofile else shutil.which('py-spy')
    sets = [f'scenario.dt={1.0 / args.rate:g}', f'scenario.duration={args.seconds}',
            f'failures.times=[{args.seconds + 1:g}, {args.seconds + 2:g}]', RT_GAMMA]
    scn = load_scenario(KAMALI, sets)
    ctx = tempfile.TemporaryDirectory(prefix='profile_graph_') if args.keep is None else None
    out = (Path(ctx.name) if ctx else args.keep) / 'run'
    out.mkdir(parents=True, exist_ok=True)
    prof_dir = out.parent / 'cprofile'
    if args.cprofile:
        prof_dir.mkdir(exist_ok=True)
        os.environ['FTC_ROS_CPROFILE'] = str(prof_dir)
    print(f'profile_graph: kamali2017.yaml realtime {args.rate:g} Hz, '
          f'{"composed" if args.compose else "five processes"}, window {args.window:g} s, '
          f'{os.cpu_count()} cores, load {loadavg()}'
          + ('; cProfile of each node (CPU per step below with the profiler on)'
             if args.cprofile else
             '' if spy else '; py-spy not found (pip install py-spy): CPU split only'))
    win = Window(out, args.window, spy, args.rate)
    win.start()
    c0 = cpu_counters()
    metrics = run_graph(scn, out, mode='realtime', domain_id=1 + os.getpid() % 101,
                        baselines=False, compose=args.compose)
    win.join(5.0)
    timing = metrics.get('timing', {})
    print(f'status {metrics.get("status")}, missed {timing.get("missed_fraction", 0):.2%} of '
          f'the periods (the py-spy window included), steal '
          f'{steal_share(c0, cpu_counters()):.1%}, load {loadavg()}')
    if not win.cpu:
        print('no window measured (the run ended early?)')
        return 1
    head = f'{"node":28s} {"us/step":>8s} {"DDS thr":>8s} {"main":>6s}'
    if spy:
        head += ''.join(f' {c[:11]:>11s}' for c in SHOWN)
    print(head)
    total = 0.0
    for name, (cpu_all, cpu_main) in win.cpu.items():
        per_all = 1e6 * cpu_all / win.steps
        per_main = 1e6 * cpu_main / win.steps
        total += per_all
        line = f'{name:28s} {per_all:8.0f} {per_all - per_main:8.0f} {per_main:6.0f}'
        raw = out / f'profile_{name}.txt'
        if spy and raw.exists():
            sh = shares(raw)
            line += ''.join(f' {per_main * sh.get(c, 0.0):11.0f}' for c in SHOWN)
        print(line)
    print(f'{"all nodes":28s} {total:8.0f}   (us of CPU per step; DDS thr = the '
          f'middleware threads, the rest the main thread by class)')
    if args.cprofile:
        steps = args.seconds * args.rate
        for path in sorted(prof_dir.glob('*.prof')):
            print('\n'.join(cprofile_table(path, steps)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
