"""Benchmark of the node graph on the Kamali scenario (prints figures; asserts nothing).

    python bench/bench_graph.py [--lockstep-steps N] [--lockstep-dt S] [--rates HZ,...]
                                [--rt-seconds S] [--repeat N] [--executor events|single]
                                [--compose off|on|both] [--no-lockstep] [--no-realtime]
                                [--respawn] [--keep DIR]

Runs ``config/kamali2017.yaml`` through the five node processes and, in turn,
through the composed graph (``--compose``: the five nodes in one
``graph_container`` process, messages between them in-process) with
:func:`ftc_ros.launch.run_graph` (no baselines), each run in its own temporary
directory and ROS domain, and prints:

* lockstep: steps per second over the run (``run.json``: steps / wall time
  from the start signal to the plant's last state);
* realtime at each rate: missed-period fraction (``timing.json``: missed /
  steps), loop latency (plant state k published -> applied input k back at
  the plant) median / p99 / max, and the period of plant/state as the
  recorder received it (median, p99, max, share of intervals > 1.5 dt);
* for every run: CPU seconds of each node process (``/proc/PID/stat``,
  sampled every 0.1 s while it lives; the last sample is taken as its total)
  split into start-up (up to the plant's ``start`` log line), the run (to its
  ``run ended`` line) and after the run (drain, last checkpoints, the bag's
  close, the exit), plus the launcher process (this one) over the run; CPU per
  step is the run's CPU over its steps (printed with what comes after, too);
* for every run: the thread wakes a step of each node process (voluntary
  context switches of all its threads, ``/proc/PID/task/*/status``, over the
  run), a figure of the graph's design that does not move with the machine;
* before each realtime run: the CPU of one tick of a bare Python loop
  sleeping to 200 Hz deadlines in a process of its own (the hour: on this
  machine kind it moves by about 3x, and so does every CPU figure here; the
  CPU-per-step floor line states the step in such ticks too);
* the load average (``/proc/loadavg``) before and after each run, and the
  share of CPU time the hypervisor stole from this VM during it (``steal``,
  /proc/stat): the figures depend on what else the machine, and its host, runs.

Realtime runs use Gamma = (50, 10), as the realtime test does (RT_GAMMA).
Then, unless ``--no-stress``, the five-process 200 Hz run again with
``graph.state_drop=0.2`` and beside a busy process pinned to one CPU, their
failure peaks against the offline run's.

``--respawn``: the five-process 200 Hz run once more with ``respawn=True`` (every
respawnable node restarted when it dies, from its checkpoints, with the default hot
standbys: :mod:`ftc_ros.respawn`), no node killed: what respawn costs while nothing
dies. The standbys (the zygote's children, named by the log their standard output
goes to) and the zygote are sampled like the nodes and printed apart from them; the
nodes' figure then holds their checkpoints.

The floors of issue 10 (a benchmark, not a test; README, "Benchmarks"): lockstep
composed >= 1500 steps/s and >= 2x the five processes of the same bench run,
five processes >= 800 steps/s, realtime five processes at 200 Hz <= 1 % missed
and <= 1.5 ms of CPU per step (all nodes summed), composed at 500 Hz <= 1 %
missed (1 kHz printed), the stressed 200 Hz runs bounded with failure peaks
<= 2x offline; the last lines say which hold.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:          # run from a checkout
    sys.path.insert(0, str(ROOT))

from ftc_ros.launch import NODES, run_graph  # noqa: E402
from ftc_ros.scenario import load_scenario  # noqa: E402

KAMALI = ROOT / 'config' / 'kamali2017.yaml'
FLOOR_LOCKSTEP = 800.0          # steps/s, five processes, Kamali at dt 5e-4
#: realtime runs (dt 1-5 ms) use the realtime test's gains: the paper's Gamma_1 = 250 is for
#: dt = 5e-4 and has no margin left at 5 ms for a held command (docs/kamali2017.md)
RT_GAMMA = 'controller.gamma=[50.0, 10.0]'
FLOOR_LOCKSTEP_COMPOSED = 1500.0
GOAL_LOCKSTEP_COMPOSED = 5000.0
_TICK = os.sysconf('SC_CLK_TCK')
_START_LINE = re.compile(r'\]: start$', re.M)
#: the plant's line when its last step is done (the nodes then drain, write and exit)
_END_LINE = re.compile(r'\]: run ended at step ', re.M)
_VOLUNTARY = re.compile(r'^voluntary_ctxt_switches:\s+(\d+)', re.M)


def loadavg() -> str:
    """The 1/5/15-minute load averages."""
    return ' '.join(Path('/proc/loadavg').read_text().split()[:3])


def cpu_counters() -> List[int]:
    """The machine's aggregate CPU counters (jiffies, the ``cpu`` line of /proc/stat)."""
    return [int(v) for v in Path('/proc/stat').read_text().split('\n', 1)[0].split()[1:]]


def steal_share(before: List[int], after: List[int]) -> float:
    """Share of CPU time the hypervisor took from this VM between two cpu_counters()."""
    d = [b - a for a, b in zip(before, after)]
    return d[7] / max(sum(d), 1) if len(d) > 7 else float('nan')


def proc_cpu(pid, tid: Optional[int] = None) -> Optional[float]:
    """CPU time (user + system) of a process, or of its thread ``tid``, in s (None once gone)."""
    path = f'/proc/{pid}/stat' if tid is None else f'/proc/{pid}/task/{tid}/stat'
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()    # after "pid (comm) "
    if fields[0] in ('Z', 'X'):
        return None                 # a zombie's times may already be folded away
    return (int(fields[11]) + int(fields[12])) / _TICK


def proc_wakes(pid) -> Optional[int]:
    """Voluntary context switches of all threads of a process so far (None once gone).

    Each is a thread going to sleep on a wait (the middleware's receive threads, the
    executor): a count of the wakes the process paid, which does not depend on how fast
    the machine is at the hour.
    """
    total = 0
    try:
        tasks = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return None
    for tid in tasks:
        try:
            text = Path(f'/proc/{pid}/task/{tid}/status').read_text()
        except OSError:
            continue                # a thread that just ended
        m = _VOLUNTARY.search(text)
        if m:
            total += int(m.group(1))
    return total


#: a bare loop that sleeps to 200 Hz deadlines: its CPU per tick is what one wake of an
#: idle process costs here at this hour (run in a process of its own)
_IDLE_TICK = """
import sys, time
seconds, period = float(sys.argv[1]), float(sys.argv[2])
t0 = time.monotonic(); nxt = t0; n = 0; c0 = time.process_time()
while nxt - t0 < seconds:
    nxt += period
    d = nxt - time.monotonic()
    if d > 0:
        time.sleep(d)
    n += 1
print((time.process_time() - c0) / n)
"""


def idle_tick_us(seconds: float = 3.0, period: float = 0.005) -> float:
    """CPU in us of one tick of a bare Python loop sleeping to 200 Hz deadlines.

    On this machine kind it moves by about 3x with the hour (tens of us where a
    bare-metal host takes a few), and the graph's CPU per step moves with it: printed
    beside the figures so that a run can be read against the hour it ran in.
    """
    import subprocess
    try:
        out = subprocess.run([sys.executable, '-c', _IDLE_TICK, str(seconds), str(period)],
                             capture_output=True, text=True, timeout=seconds + 30)
        return float(out.stdout.strip()) * 1e6
    except (OSError, ValueError, subprocess.SubprocessError):
        return float('nan')


def children(pid: int) -> List[int]:
    """The child processes of ``pid`` (``/proc/PID/task/*/children``; [] once gone)."""
    out: List[int] = []
    try:
        for tid in os.listdir(f'/proc/{pid}/task'):
            out += [int(c) for c in Path(f'/proc/{pid}/task/{tid}/children').read_text().split()]
    except OSError:
        pass
    return out


def spare_processes(launcher: Optional[int] = None) -> Dict[str, int]:
    """The respawn processes of a run: its zygote and the standbys.

    ``{'(zygote)': pid, '(standby NODE PID)': pid, ...}``: the zygote is the child of
    the launcher (default: this process) running ``ftc_ros.zygote``, the standbys are its
    children, each named by the log its standard output goes to (``logs/NODE.log``).
    """
    out: Dict[str, int] = {}
    for pid in children(os.getpid() if launcher is None else launcher):
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if b'ftc_ros.zygote' not in cmd:
            continue
        out['(zygote)'] = pid
        for c in children(pid):
            try:
                node = Path(os.readlink(f'/proc/{c}/fd/1')).stem
            except OSError:
                continue
            out[f'(standby {node} {c})'] = c
    return out


def processes_of(by_node: Dict[str, int]) -> Dict[str, int]:
    """One entry per process of pids.json's {node: pid}: a container's nodes share its line."""
    by_pid: Dict[int, List[str]] = {}
    for name, pid in by_node.items():
        by_pid.setdefault(pid, []).append(name)
    return {'+'.join(names): pid for pid, names in by_pid.items()}


def _logged(logs: List[Path], line: re.Pattern) -> bool:
    """Whether one of the (growing) log files holds ``line`` yet."""
    for log in logs:
        try:
            if line.search(log.read_text()):
                return True
        except OSError:
            pass
    return False


class CpuMonitor(threading.Thread):
    """Samples the CPU time of the run's node processes (pids.json) until they exit."""

    def __init__(self, out: Path, period: float = 0.1):
        super().__init__(daemon=True)
        self.out = out
        self.period = period
        self.pids: Dict[str, int] = {}
        self.last: Dict[str, float] = {}
        self.at_start: Dict[str, float] = {}
        self.at_end: Dict[str, float] = {}
        self.wakes_start: Dict[str, int] = {}
        self.wakes_end: Dict[str, int] = {}
        self.t_end: Optional[float] = None
        self.self_at_start: Optional[float] = None
        self.self_at_end: Optional[float] = None
        self.t_start: Optional[float] = None
        self.plant_pid: Optional[int] = None
        #: the zygote and the standbys of a run with respawn (spare_processes), found at
        #: the start (the launcher starts once every standby is up)
        self.spares: Dict[str, int] = {}
        self.stop_flag = threading.Event()

    def run(self) -> None:
        pids_file = self.out / 'pids.json'
        logs = [self.out / 'logs' / 'plant_sim.log', self.out / 'logs' / 'graph_container.log']
        while not self.stop_flag.is_set() and not self.pids:
            if pids_file.exists():
                try:
                    by_node = json.loads(pids_file.read_text())
                except ValueError:
                    continue
                self.pids = processes_of(by_node)
                self.plant_pid = by_node.get('plant_sim')
            time.sleep(0.02)
        while not self.stop_flag.is_set():
            alive = self._sample(self.pids)
            self._sample(self.spares)
            if self.t_start is None:
                if _logged(logs, _START_LINE):
                    self.spares = spare_processes()
                    self._sample(self.spares)
                    self.t_start = time.monotonic()
                    self.at_start = dict(self.last)
                    self.wakes_start = self._wakes()
                    self.self_at_start = time.process_time()
            if self.t_start is not None and self.t_end is None:
                if _logged(logs, _END_LINE):
                    self.t_end = time.monotonic()
                    self.at_end = dict(self.last)
                    self.wakes_end = self._wakes()
            if self.t_start is not None and self.self_at_end is None and \
                    proc_cpu(self.plant_pid) is None:
                self.self_at_end = time.process_time()    # the plant has ended the run
            if alive == 0:
                break
            time.sleep(self.period)

    def _sample(self, procs: Dict[str, int]) -> int:
        """Each process's CPU so far into ``last``; how many still live."""
        alive = 0
        for name, pid in procs.items():
            c = proc_cpu(pid)
            if c is not None:
                self.last[name] = c
                alive += 1
        return alive

    def _wakes(self) -> Dict[str, int]:
        out = {}
        for name, pid in list(self.pids.items()) + list(self.spares.items()):
            w = proc_wakes(pid)
            if w is not None:
                out[name] = w
        return out

    def wakes(self) -> Dict[str, int]:
        """Per node process: its threads' voluntary context switches during the run."""
        return {n: self.wakes_end[n] - w for n, w in self.wakes_start.items()
                if n in self.wakes_end}

    def table(self) -> Dict[str, tuple]:
        """Per node: (start-up CPU s, run CPU s, CPU s after the run).

        The run is from the plant's ``start`` line to its ``run ended`` line (sampled
        every ``period``); after it, the drain, the last checkpoints, the bag's close and
        the exit (nan when the end line was not seen: the run then counts to the exit).
        """
        out = {}
        for name in list(self.pids) + list(self.spares):
            total = self.last.get(name, float('nan'))
            s0 = self.at_start.get(name, float('nan'))
            end = self.at_end.get(name, total)
            out[name] = (s0, end - s0, total - end if self.at_end else float('nan'))
        if self.self_at_start is not None and self.self_at_end is not None:
            out['(launcher)'] = (float('nan'), self.self_at_end - self.self_at_start,
                                 float('nan'))
        return out


def _domain(i: int) -> int:
    return 1 + (os.getpid() * 13 + i * 7) % 101


class BusyCpu:
    """A competing load: a busy process pinned to one CPU this process may use."""

    def __enter__(self):
        import subprocess
        self.cpu = sorted(os.sched_getaffinity(0))[-1]
        self.proc = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
        os.sched_setaffinity(self.proc.pid, {self.cpu})
        return self

    def __exit__(self, *exc):
        self.proc.kill()
        self.proc.wait()


def run_once(label: str, sets: List[str], mode: str, i: int, keep: Optional[Path],
             compose: bool = False, graph_params: Optional[dict] = None,
             busy: bool = False, respawn: bool = False) -> dict:
    """One run_graph call in a temporary directory; the figures of the run."""
    import contextlib
    scn = load_scenario(KAMALI, sets)
    ctx = tempfile.TemporaryDirectory(prefix='bench_graph_') if keep is None else None
    base = Path(ctx.name) if ctx else keep / f'{i:02d}_{label}'
    out = base / 'run'
    out.mkdir(parents=True, exist_ok=True)
    tick = idle_tick_us() if mode == 'realtime' else float('nan')
    mon = CpuMonitor(out)
    la0 = loadavg()
    c0 = cpu_counters()
    mon.start()
    try:
        with BusyCpu() if busy else contextlib.nullcontext():
            metrics = run_graph(scn, out, mode=mode, domain_id=_domain(i), baselines=False,
                                compose=compose, graph_params=graph_params, respawn=respawn)
    finally:
        mon.stop_flag.set()
        mon.join(2.0)
    extra = ''.join([' composed' if compose else '', ' busy CPU' if busy else '',
                     ' respawn' if respawn else '',
                     ''.join(f' {k}={v}' for k, v in (graph_params or {}).items()
                             if k != 'graph.seed')])
    fig = {'label': label + extra, 'extra': extra, 'mode': mode, 'dt': scn.dt,
           'peaks': [f['peak_error'] for f in metrics.get('failures', [])],
           'scenario': scn,
           'compose': compose, 'load_before': la0,
           'load_after': loadavg(), 'status': metrics.get('status'),
           'message': metrics.get('message', ''), 'run': metrics['run'], 'cpu': mon.table(),
           'wakes': mon.wakes(), 'idle_tick_us': tick,
           'wall_run': metrics['run']['wall_s_run'], 'steal': steal_share(c0, cpu_counters())}
    if mode == 'realtime':
        fig.update(_realtime_figures(out, scn.dt, metrics))
    if ctx:
        ctx.cleanup()
    return fig


def _realtime_figures(out: Path, dt: float, metrics: dict) -> dict:
    from ftc_ros.bag import read_messages
    f: Dict[str, object] = {}
    tf = out / 'timing.json'
    if tf.exists():
        t = json.loads(tf.read_text())
        # periods: the ticks run and those the timer skipped (the plant lagged the clock)
        steps = max(int(t.get('steps', 0)) + int(t.get('skipped_periods', 0)), 1)
        missed = t.get('missed_count', t.get('missed', 0))     # count, or per-tick flags
        n_missed = int(np.sum(missed)) if isinstance(missed, list) else int(missed)
        f['steps'] = int(t.get('steps', 0))
        f['missed'] = n_missed
        f['missed_fraction'] = n_missed / steps
        lat = np.asarray(t.get('latency_s', []), float) * 1e3
        lat = lat[np.isfinite(lat)]
        f['latency_ms'] = ((float(np.median(lat)), float(np.percentile(lat, 99)),
                            float(lat.max())) if lat.size else (np.nan,) * 3)
        f['latency_n'] = int(lat.size)
        f['watchdog'] = len(t.get('watchdog') or [])
    f['report_timing'] = metrics.get('timing')
    times = np.array([tn for _, tn, _ in read_messages(out / 'bag', ['/plant/state'],
                                                        raw=True)], dtype=np.int64)
    if times.size > 2:
        d = np.diff(times) / 1e6
        f['period_ms'] = (float(np.median(d)), float(np.percentile(d, 99)), float(d.max()),
                          float(np.mean(d > 1.5 * dt * 1e3)))
    return f


def _cpu_lines(fig: dict) -> List[str]:
    wall = max(fig['wall_run'], 1e-9)
    names = [n for n in NODES if n in fig['cpu']] + \
        [n for n in fig['cpu'] if n not in NODES]
    nodes = [n for n in names if not n.startswith('(')]
    steps = fig.get('steps') or fig['run'].get('steps') or 0
    wakes = fig.get('wakes') or {}
    lines = []
    for n in names:
        s0, run, after = fig['cpu'][n]
        w = f'   {wakes[n] / steps:5.2f} wakes a step' if steps and n in wakes else ''
        lines.append(f'    {n:20s} start-up {s0:6.2f} s   run {run:6.2f} s '
                     f'({100 * run / wall:5.1f} % of a core)   after the run {after:5.2f} s{w}')
    total = sum(v[1] for v in fig['cpu'].values() if np.isfinite(v[1]))
    lines.append(f'    {"total":20s} {"":17s}run {total:6.2f} s ({100 * total / wall:5.1f} % '
                 f'of a core; {os.cpu_count()} cores)')
    if steps and wakes:
        lines.append(f'    thread wakes a step (voluntary context switches, all threads of '
                     f'the nodes): {sum(w for n, w in wakes.items() if n in nodes) / steps:.2f}')
    spares = [n for n in fig['cpu'] if n.startswith('(standby') or n == '(zygote)']
    if steps and spares:
        cpu = sum(fig['cpu'][n][1] for n in spares if np.isfinite(fig['cpu'][n][1]))
        sb = sum(n.startswith('(standby') for n in spares)
        lines.append(f'    respawn, nothing killed: {sb} dormant standbys and the zygote '
                     f'{1e3 * cpu / steps:.3f} ms of CPU a step, '
                     f'{sum(wakes.get(n, 0) for n in spares) / steps:.2f} thread wakes a step '
                     "(in none of the nodes' figures)")
    if np.isfinite(fig.get('idle_tick_us', np.nan)):
        lines.append(f'    the hour: an idle 200 Hz tick of a bare Python loop cost '
                     f'{fig["idle_tick_us"]:.0f} us of CPU just before this run')
    if steps:
        lines.append(f'    CPU per step (the nodes, all summed; start to the last step): '
                     f'{1e3 * node_cpu_per_step(fig):.2f} ms; with what they do after the '
                     f'run (to their exit): {1e3 * node_cpu_per_step(fig, after=True):.2f} ms')
    return lines


def node_cpu_per_step(fig: dict, after: bool = False) -> float:
    """CPU seconds of the node processes (not the launcher nor respawn's) per step of the run.

    The run's CPU (start line to end line); ``after``: with the CPU after the run too.
    """
    steps = fig.get('steps') or fig['run'].get('steps') or 1
    cpu = 0.0
    for n, (_, run, aft) in fig['cpu'].items():
        if not n.startswith('(') and np.isfinite(run):      # not the launcher, zygote, standbys
            cpu += run + (aft if after and np.isfinite(aft) else 0.0)
    return cpu / steps


def print_lockstep(fig: dict) -> None:
    r = fig['run']
    print(f'{fig["label"]} dt {fig["dt"]:g} s: {r["steps"]} steps in {r["wall_s_run"]:.2f} s = '
          f'{r["steps_per_s"]:.0f} steps/s   status {fig["status"]}   '
          f'load {fig["load_before"]} -> {fig["load_after"]}, steal {100 * fig["steal"]:.1f} %')
    _priority_line(fig)
    for line in _cpu_lines(fig):
        print(line)


def _priority_line(fig: dict) -> None:
    prio = fig['run'].get('priority')
    if prio:
        print(f'    priority {prio["how"]}: ' +
              ', '.join(f'{n} {v}' for n, v in prio['nodes'].items()))


def print_realtime(fig: dict) -> None:
    hz = 1.0 / fig['dt']
    lat = fig.get('latency_ms', (np.nan,) * 3)
    per = fig.get('period_ms', (np.nan,) * 4)
    tag = fig['extra']
    print(f'realtime {hz:5.0f} Hz{tag}: {fig.get("steps", 0)} steps, missed '
          f'{fig.get("missed", 0)} ({100 * fig.get("missed_fraction", np.nan):.2f} %), '
          f'latency median/p99/max {lat[0]:.3f}/{lat[1]:.3f}/{lat[2]:.1f} ms '
          f'({fig.get("latency_n", 0)} samples), status {fig["status"]}, '
          f'watchdog events {fig.get("watchdog", 0)}   '
          f'load {fig["load_before"]} -> {fig["load_after"]}, steal {100 * fig["steal"]:.1f} %')
    print(f'    state period at the recorder median/p99/max {per[0]:.3f}/{per[1]:.3f}/'
          f'{per[2]:.1f} ms, {100 * per[3]:.2f} % > 1.5 dt')
    rt = fig.get('report_timing') or {}
    if rt:
        print(f'    report timing block: missed_periods {rt.get("missed_periods")}, '
              f'missed_fraction {rt.get("missed_fraction")}')
    if fig['message']:
        print(f'    message: {fig["message"].splitlines()[0]}')
    _priority_line(fig)
    for line in _cpu_lines(fig):
        print(line)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--lockstep-steps', type=int, default=20000)
    ap.add_argument('--lockstep-dt', type=float, default=0.0005)
    ap.add_argument('--rates', default='200,500,1000',
                    help='realtime rates in Hz (five processes: 200 Hz only, with '
                         '--compose both)')
    ap.add_argument('--no-stress', action='store_true',
                    help='skip the 200 Hz runs with graph.state_drop=0.2 and with a busy CPU')
    ap.add_argument('--rt-seconds', type=float, default=15.0)
    ap.add_argument('--repeat', type=int, default=1, help='lockstep runs')
    ap.add_argument('--executor', choices=['events', 'single'], default=None,
                    help='FTC_ROS_EXECUTOR of the node processes (default: as set)')
    ap.add_argument('--priority', choices=['off', 'nice', 'fifo'], default=None,
                    help='FTC_ROS_PRIORITY of the runs: raise the control chain (plant, '
                         'controller, injector) once the nodes are ready (default: as set)')
    ap.add_argument('--compose', choices=['off', 'on', 'both'], default='both',
                    help='five processes (off), the four nodes in one graph_container (on), '
                         'or each in turn (both, default: the ratio of the same bench run)')
    ap.add_argument('--no-lockstep', action='store_true')
    ap.add_argument('--no-realtime', action='store_true')
    ap.add_argument('--respawn', action='store_true',
                    help='the five-process 200 Hz run again with respawn (hot standbys), '
                         'nothing killed: the cost of the standbys and checkpoints')
    ap.add_argument('--keep', type=Path, default=None, help='keep the runs under DIR')
    args = ap.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('MPLBACKEND', 'Agg')
    os.environ.setdefault('FTC_ROS_PROGRESS', '0')     # the bench prints its own lines
    if args.executor:
        os.environ['FTC_ROS_EXECUTOR'] = args.executor
    if args.priority:
        os.environ['FTC_ROS_PRIORITY'] = '' if args.priority == 'off' else args.priority
    print(f'bench_graph: {KAMALI.name}, executor {os.environ.get("FTC_ROS_EXECUTOR", "events")}'
          f', priority {os.environ.get("FTC_ROS_PRIORITY") or "off"}, {os.cpu_count()} cores, '
          f'load {loadavg()}')
    i = 0
    lock, rts = [], []
    if not args.no_lockstep:
        dur = args.lockstep_steps * args.lockstep_dt
        sets = [f'scenario.dt={args.lockstep_dt}', f'scenario.duration={dur}',
                f'failures.times=[{0.3 * dur:g}, {0.6 * dur:g}]']
        composes = {'off': [False], 'on': [True], 'both': [False, True]}[args.compose]
        for _ in range(args.repeat):
            for compose in composes:
                fig = run_once('lockstep', sets, 'lockstep', i, args.keep, compose)
                i += 1
                print_lockstep(fig)
                lock.append(fig)
    if not args.no_realtime:
        dur = args.rt_seconds
        for hz in [float(h) for h in args.rates.split(',') if h.strip()]:
            sets = [f'scenario.dt={1.0 / hz:g}', f'scenario.duration={dur}',
                    f'failures.times=[{dur / 3:g}, {2 * dur / 3:g}]', RT_GAMMA]
            composes = {'off': [False], 'on': [True], 'both': [False, True]}[args.compose]
            if args.compose == 'both' and abs(hz - 200.0) > 1e-6:
                composes = [True]           # five processes: the 200 Hz floor only
            for compose in composes:
                fig = run_once(f'rt{hz:g}', sets, 'realtime', i, args.keep, compose)
                i += 1
                print_realtime(fig)
                rts.append(fig)
        sets = [f'scenario.dt={1.0 / 200:g}', f'scenario.duration={dur}',
                f'failures.times=[{dur / 3:g}, {2 * dur / 3:g}]', RT_GAMMA]
        if args.respawn and args.compose != 'on':
            fig = run_once('rt200', sets, 'realtime', i, args.keep, False, respawn=True)
            i += 1
            print_realtime(fig)         # not a floor: kept out of rts
        if not args.no_stress and args.compose != 'on':
            for gp, busy in (({'graph.state_drop': 0.2, 'graph.seed': 7}, False), (None, True)):
                fig = run_once('rt200', sets, 'realtime', i, args.keep, False, gp, busy)
                i += 1
                print_realtime(fig)
                rts.append(fig)
    print_floors(lock, rts)
    print(f'load at the end {loadavg()}')
    return 0


def _verdict(ok: bool) -> str:
    return 'met' if ok else 'MISSED'


def print_floors(lock: List[dict], rts: List[dict]) -> None:
    """The issue's floors (README, "Benchmarks"): which hold in this bench run."""
    print('floors (steal share per run above):')
    multi = [f['run']['steps_per_s'] for f in lock if not f['compose']]
    comp = [f['run']['steps_per_s'] for f in lock if f['compose']]
    if comp:
        best = max(comp)
        print(f'  lockstep composed >= {FLOOR_LOCKSTEP_COMPOSED:.0f} steps/s: {best:.0f} '
              f'({_verdict(best >= FLOOR_LOCKSTEP_COMPOSED)}; goal {GOAL_LOCKSTEP_COMPOSED:.0f})')
    if multi:
        best = max(multi)
        print(f'  lockstep five processes >= {FLOOR_LOCKSTEP:.0f} steps/s: {best:.0f} '
              f'({_verdict(best >= FLOOR_LOCKSTEP)})')
    if multi and comp:
        ratio = np.median(comp) / np.median(multi)
        print(f'  composed / five processes >= 2 (medians, this bench run): {ratio:.2f} x '
              f'({_verdict(ratio >= 2.0)})')
    plain = [f for f in rts if not f['extra'].replace(' composed', '')]
    for f in plain:
        hz = 1.0 / f['dt']
        if 'missed_fraction' not in f:
            continue
        mf = f['missed_fraction']
        if not f['compose'] and abs(hz - 200.0) < 1e-6:
            print(f'  realtime five processes 200 Hz missed <= 1 %: {100 * mf:.2f} % '
                  f'({_verdict(mf <= 0.01)})')
            cps = node_cpu_per_step(f)
            tick = f.get('idle_tick_us', np.nan)
            hour = (f'; {1e6 * cps / tick:.0f} idle ticks of the hour, {tick:.0f} us each'
                    if np.isfinite(tick) and tick > 0 else '')
            print(f'  CPU per step, five processes, 200 Hz <= 1.5 ms: {1e3 * cps:.2f} ms '
                  f'({_verdict(cps <= 1.5e-3)}{hour})')
        if f['compose'] and abs(hz - 500.0) < 1e-6:
            print(f'  realtime composed 500 Hz missed <= 1 %: {100 * mf:.2f} % '
                  f'({_verdict(mf <= 0.01)})')
        if f['compose'] and abs(hz - 1000.0) < 1e-6:
            print(f'  (realtime composed 1 kHz missed: {100 * mf:.2f} %; goal <= 1 %)')
    stressed = [f for f in rts if f['extra'].replace(' composed', '')]
    if stressed:
        from ftc_ros.report import compute_metrics
        from ftc_ros.systems import system_of
        scn = stressed[0]['scenario']
        off = [fl['peak_error'] for fl in compute_metrics(system_of(scn).run_offline(scn))
               ['failures']]
        for f in stressed:
            ratios = [p / o for p, o in zip(f['peaks'], off)] if len(f['peaks']) == len(off) \
                else []
            worst = max(ratios) if ratios else float('inf')
            ok = f['status'] == 'ok' and worst <= 2.0
            print(f'  realtime 200 Hz{f["extra"]}: status {f["status"]}, failure peaks / '
                  f'offline {", ".join(f"{r:.2f}" for r in ratios) or "-"} (bounded and '
                  f'<= 2x: {_verdict(ok)}; goal 1.3x)')


if __name__ == '__main__':
    raise SystemExit(main())
