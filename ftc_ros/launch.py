"""``ftc-ros run --mode lockstep|realtime``: the node graph as separate processes.

Starts plant_sim, failure_injector, adaptive_controller, reference_model and
bag_recorder (each resolved through the ament index as ``ros2 run`` resolves
it), waits until every node reports its publishers and subscriptions matched
(``/ftc/ready``), sends ``/ftc/start``, optionally injects failures through the
injector's ``~/inject`` service while the run goes, waits for the plant to end
the run (duration reached, divergence, error) or a node to die, stops every
process with SIGINT, and writes the report from the bag.

Each run uses its own ROS_DOMAIN_ID (unless told one) and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the environment sets it (the
nodes' own rule, :func:`ftc_ros.nodes.common.localhost_default`). In a discovery
set-up that reaches beyond this host (:func:`ftc_ros.nodes.common.exposure`) the
injector serves ``~/inject`` only with ``--set graph.allow_remote_inject=true``,
so ``inject`` is refused before any node starts without it.

The launcher itself watches the run on /diagnostics (the plant's step and
status, a controller error), polled every POLL_S (a node's death ends the wait
at once: :func:`wait_any_exit`): a subscriber to plant/state
would make the nodes hand every step's messages to the middleware for it. With
``priority`` (or FTC_ROS_PRIORITY) ``nice`` or ``fifo`` the control chain's
processes get a higher scheduling priority once every node is ready (off by
default; see PRIORITIES).
"""
from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

from .bag import result_from_bag
from .core.timebase import steps_for
from .progress import Progress
from .core.codes import MODE_NAMES
from .core.result import STATUS_DIVERGED, STATUS_ERROR, STATUS_OK, RunResult
from .nodes import interrupt

#: the run loop's polling period (s): end of run and controller errors are seen this late
POLL_S = 0.1
#: how long a process that outlived its stop gets to dump its stacks (s)
STACK_DUMP_WAIT_S = 1.0
#: then how long SIGTERM gets to end a process that outlived its SIGINT, before SIGKILL (s)
TERM_WAIT_S = 5.0
#: the longest gdb may take to write a hung process's native stacks (s)
NATIVE_STACKS_TIMEOUT_S = 30.0
#: most spin_once calls of one poll of the launcher's node (each takes one message)
POLL_MAX_CALLS = 200
#: how long the launcher waits for every node to report its endpoints matched (kernels are
#: compiled before the nodes start, so this covers process start-up and discovery)
STARTUP_TIMEOUT_S = 120.0

#: the nodes every step waits for in turn (plant/state -> command -> applied -> plant)
CHAIN = ('plant_sim', 'adaptive_controller', 'failure_injector')
#: ``priority`` of run_graph (or env FTC_ROS_PRIORITY): raise the chain's scheduling priority
#: once every node is ready: 'nice' (nice NICE) or 'fifo' (SCHED_FIFO at FIFO_PRIORITY, all
#: threads). Off by default: it needs CAP_SYS_NICE, and on a shared machine it takes CPU from
#: everything else (bench/bench_graph.py --priority measures it).
PRIORITIES = ('nice', 'fifo')
NICE = -5
FIFO_PRIORITY = 10

NODES = ['bag_recorder', 'plant_sim', 'failure_injector', 'adaptive_controller',
         'reference_model']
#: the nodes ``respawn`` restarts: plant_sim is the run's clock and holds the true state (a
#: run whose plant died is started again), bag_recorder holds the bag open
RESPAWNABLE = ('failure_injector', 'adaptive_controller', 'reference_model')
#: respawn back-off after a death was seen: the first restart of a node waits 0 s, the
#: (n+1)-th (n >= 1) min(RESPAWN_BACKOFF_S * 2**(n-1), RESPAWN_BACKOFF_MAX_S)
RESPAWN_BACKOFF_S = 0.1
RESPAWN_BACKOFF_MAX_S = 5.0
#: the most restarts of one node in one run (``respawn_limit``)
RESPAWN_LIMIT = 5
#: the executable that runs several nodes in one process (``--compose``)
CONTAINER = 'graph_container'


def scoped_args(node: str, args: Sequence[str]) -> List[str]:
    """``-p name:=v`` / ``-r a:=b`` made node-scoped (``-p node:name:=v``) for a container."""
    out, i = [], 0
    args = list(args)
    while i < len(args):
        if args[i] in ('-p', '--param', '-r', '--remap') and i + 1 < len(args):
            out += [args[i], f'{node}:{args[i + 1]}']
            i += 2
        else:
            out.append(args[i])
            i += 1
    return out


class GraphError(RuntimeError):
    """The node graph could not be started or ended abnormally."""


def interrupted_take(exc: BaseException, ctx) -> bool:
    """Whether a RuntimeError out of a spin is a signal that landed inside a take.

    A signal's tail as :func:`ftc_ros.nodes.interrupt.signal_ended` tells it; anything
    else is a real error.
    """
    return isinstance(exc, RuntimeError) and interrupt.signal_ended(ctx)


def executable(name: str) -> str:
    """Path of a node executable as ``ros2 run ftc_ros NAME`` resolves it."""
    from ament_index_python import get_package_prefix
    path = Path(get_package_prefix('ftc_ros')) / 'lib' / 'ftc_ros' / name
    if not path.exists():
        raise GraphError(f'{name}: no executable at {path} (build with ./dev setup)')
    return str(path)


def pick_domain_id() -> int:
    """A ROS_DOMAIN_ID for this run (1..101, from the pid and the clock)."""
    return 1 + (os.getpid() * 7 + int(time.time())) % 101


def kill_leftover_nodes(out: Path) -> None:
    """SIGKILL any node process of the run in ``out`` still alive (its pids.json).

    The launcher stops them itself; this is the safety net of callers that interrupt a
    run (tests, benchmarks). Only processes that still run ftc_ros code are killed (a pid
    may be reused).
    """
    try:
        pids = set(json.loads((Path(out) / 'pids.json').read_text()).values())
    except (OSError, ValueError):
        return
    for pid in pids:
        try:
            if b'ftc_ros' in Path(f'/proc/{pid}/cmdline').read_bytes():
                os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


def graph_env(domain_id: int) -> Dict[str, str]:
    """Environment of the node processes."""
    from .nodes.common import localhost_default     # the nodes' own rule (run_nodes)
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    localhost_default(env)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def wait_any_exit(procs, timeout: float) -> None:
    """Sleep up to ``timeout`` s, less if one of ``procs`` still running ends meanwhile.

    ``procs``: subprocess.Popen or zygote.ForkedNode objects (``pid``, ``poll()``). Waits
    on each running one's pidfd (``os.pidfd_open``: readable once it exits, a child of
    this process or not), so the run loop sees a node's death at once, not up to
    POLL_S later (a restart then starts that much sooner); a plain sleep where pidfds
    are not available.
    """
    fds: List[int] = []
    try:
        for p in procs:
            if p.poll() is None:
                fds.append(os.pidfd_open(p.pid))
        if fds:
            select.select(fds, [], [], timeout)
        else:
            time.sleep(timeout)
    except ProcessLookupError:
        pass                            # gone between poll() and pidfd_open: look now
    except (AttributeError, OSError):   # no pidfd_open (not Linux >= 5.3, Python < 3.9)
        time.sleep(timeout)
    finally:
        for fd in fds:
            os.close(fd)


class Graph:
    """The running node processes of one run."""

    def __init__(self, params_file: Path, out: Path, mode: str, domain_id: int,
                 bag_path: Path, extra: Optional[Dict[str, List[str]]] = None,
                 compose: bool = False, graph_params: Optional[Dict[str, object]] = None):
        self.procs: Dict[str, subprocess.Popen] = {}
        self.logs: Dict[str, Path] = {}
        self.args: Dict[str, List[str]] = {}
        self.out = out
        self.zygote = None
        #: processes that did not stop in time (stop): what their logs said of it
        self.hung: Dict[str, str] = {}
        #: node name -> the process it runs in (a process of its own, or the container)
        self.proc_of: Dict[str, str] = {}
        self.env = graph_env(domain_id)
        (out / 'logs').mkdir(parents=True, exist_ok=True)
        extra = extra or {}
        common = ['--params-file', str(params_file), '-p', f'graph.mode:={mode}']
        for key, value in (graph_params or {}).items():
            common += ['-p', f'{key}:={_override_text(value)}']
        recorder = ['-p', f'bag.path:={bag_path}', '-p',
                    f'bag.stamp_time:={"true" if mode == "lockstep" else "false"}',
                    '-p', f'bag.scenario_file:={params_file}']
        if (graph_params or {}).get('graph.interface') == 'ros2_control':
            # joint_states and the effort commands too (nodes/ros2_control.py)
            from .nodes.ros2_control import recorded_topics
            recorder += ['-p', 'bag.topics:=[' + ', '.join(f'"{t}"' for t in recorded_topics())
                         + ']']
        if compose:
            # the five nodes in one process, the recorder last (it drains and closes the bag
            # after the others have stopped); between them messages go in-process
            # (ftc_ros.nodes.intra), so no step message crosses the middleware
            inner = [n for n in NODES if n != 'bag_recorder'] + ['bag_recorder']
            args = [executable(CONTAINER), '--nodes', ','.join(inner), '--ros-args', *common,
                    *scoped_args('bag_recorder', recorder)]
            for name in inner:          # node-scoped: rcl applies a plain -p to every node
                if name != 'bag_recorder':
                    args += ['-p', f'{name}:graph.wait_for_start:=true']
                args += scoped_args(name, extra.get(name, []))
            self._start(CONTAINER, args, out)
            self.proc_of.update({n: CONTAINER for n in inner})
        else:
            for name in NODES:
                args = [executable(name), '--ros-args', *common]
                args += (recorder if name == 'bag_recorder' else
                         ['-p', 'graph.wait_for_start:=true'])
                args += extra.get(name, [])
                self._start(name, args, out)
                self.proc_of[name] = name
        self._write_pids()

    def _start(self, name: str, args: List[str], out: Path, append: bool = False) -> None:
        log = out / 'logs' / f'{name}.log'
        self.logs[name] = log
        self.args[name] = list(args)
        with open(log, 'a' if append else 'w') as fh:
            self.procs[name] = subprocess.Popen(args, env=self.env, stdout=fh,
                                                stderr=subprocess.STDOUT,
                                                start_new_session=True)

    def _write_pids(self) -> None:
        # written whole, then renamed: a reader never sees a half-written file
        tmp = self.out / 'pids.json.tmp'
        tmp.write_text(json.dumps({n: self.procs[p].pid for n, p in self.proc_of.items()}))
        os.replace(tmp, self.out / 'pids.json')

    def restart(self, name: str, extra: Sequence[str] = ()) -> None:
        """Start a node that died again, with its first arguments and ``extra`` ones.

        Only a node in a process of its own (not composed); its log goes on in the
        same file after a marker line.
        """
        if self.proc_of.get(name) != name:
            raise GraphError(f'{name}: only a node in a process of its own is restarted')
        first = list(self.args[name])
        args = first + list(extra)
        how = 'forked by the zygote' if self.zygote is not None else 'a new process'
        with open(self.logs[name], 'a') as fh:
            fh.write(f'\n--- ftc-ros run: restarting {name} {" ".join(extra)} ({how}) ---\n')
        if self.zygote is not None:
            self.procs[name] = self.zygote.start(name, args, self.logs[name])
        else:
            self._start(name, args, self.out, append=True)
        self.args[name] = first             # the next restart adds its own extra ones
        self._write_pids()

    def adopt(self, name: str, proc) -> None:
        """A standby process now runs node ``name`` (:mod:`ftc_ros.respawn`)."""
        self.procs[name] = proc
        self._write_pids()

    def start_zygote(self, params_file: Path) -> None:
        """Start the warm process restarts are forked from (:mod:`ftc_ros.zygote`)."""
        from .zygote import Zygote
        self.zygote = Zygote(params_file, self.env, self.out / 'logs' / 'zygote.log')

    def proc(self, node: str) -> subprocess.Popen:
        """The process a node runs in."""
        return self.procs[self.proc_of[node]]

    def raise_priority(self, how: str) -> Dict[str, str]:
        """Put the control chain (CHAIN) above other processes (see PRIORITIES).

        Returns, per node, what was done or why not (raising a priority needs
        CAP_SYS_NICE; without it nothing changes).
        """
        done = {}
        for name in dict.fromkeys(self.proc_of[n] for n in CHAIN):
            pid = self.procs[name].pid
            try:
                tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
                for tid in tids:          # policy and nice are per thread on Linux
                    try:
                        if how == 'fifo':
                            os.sched_setscheduler(tid, os.SCHED_FIFO,
                                                  os.sched_param(FIFO_PRIORITY))
                        else:
                            os.setpriority(os.PRIO_PROCESS, tid, NICE)
                    except ProcessLookupError:
                        pass            # a thread that has just ended
                if how == 'nice' and os.path.exists(f'/proc/{pid}/autogroup'):
                    # with autogroups (one per session: each node has its own) the group's
                    # nice is what weighs against other sessions
                    Path(f'/proc/{pid}/autogroup').write_text(str(NICE))
                done[name] = f'{how} ({len(tids)} threads)'
            except OSError as exc:
                done[name] = f'not raised: {exc.strerror}'
        return done

    def dead(self) -> List[str]:
        """Names of the nodes whose process has exited."""
        return [n for n, p in self.proc_of.items() if self.procs[p].poll() is not None]

    def log_tail(self, name: str, lines: int = 15) -> str:
        """The last lines of the log of a node's process."""
        try:
            return '\n'.join(self.logs[self.proc_of.get(name, name)].read_text()
                             .splitlines()[-lines:])
        except OSError:
            return ''

    def stop(self, timeout: float = 15.0) -> Dict[str, int]:
        """Stop the nodes, then the recorder; escalate on what outlives its time; exit codes.

        The nodes get SIGINT and, on their way out, wait (up to 2 s) until the recorder
        has acknowledged what they published; only once they are gone does the recorder
        get SIGTERM, take what is queued, and close the bag.
        """
        codes: Dict[str, int] = {}
        rec = self.proc_of['bag_recorder']
        others = [p for p in self.procs if p != rec]
        self._stop_group(others, signal.SIGINT, timeout, codes)
        self._stop_group([rec], signal.SIGTERM, timeout + 30.0, codes)
        if self.zygote is not None:
            self.zygote.close()
        return codes

    def _stop_group(self, names, sig, timeout: float, codes: Dict[str, int]) -> None:
        for name in names:
            p = self.procs[name]
            if p.poll() is None:
                p.send_signal(sig)
        deadline = time.monotonic() + timeout
        for name in names:
            p = self.procs[name]
            try:
                codes[name] = p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.hung[name] = self._dump_and_kill(name, p, sig, timeout)
                codes[name] = p.wait()

    def _dump_and_kill(self, name: str, p, sig, timeout: float) -> str:
        """A process that outlived its stop: its stacks into its log, SIGTERM, then SIGKILL.

        The nodes dump every thread's Python stack on SIGUSR1 (:func:`ftc_ros.nodes.common.
        run_nodes`, ``faulthandler``, which needs no GIL). Past a SIGINT, SIGTERM comes next
        (as ``ros2 launch`` escalates): its handler interrupts a clean-up that waits in
        Python, and the rest of the clean-up runs; a wait inside C code does not see it, and
        SIGKILL ends it ``TERM_WAIT_S`` later. Returns what is logged of it.
        """
        def wait(seconds: float) -> bool:
            try:
                p.wait(seconds)
                return True
            except subprocess.TimeoutExpired:
                return False
        p.send_signal(signal.SIGUSR1)
        ended = wait(STACK_DUMP_WAIT_S)
        how = f'ended within {STACK_DUMP_WAIT_S:.0f} s of SIGUSR1 (code {p.returncode})'
        native = '' if ended else native_stacks(p.pid, self.logs[self.proc_of.get(name, name)])
        if not ended and sig != signal.SIGTERM:
            p.send_signal(signal.SIGTERM)
            ended = wait(TERM_WAIT_S)
            how = f'exited with code {p.returncode} on SIGTERM'
        if not ended:
            p.kill()
            p.wait()
            how = 'SIGKILLed' if sig == signal.SIGTERM else \
                f'SIGKILLed ({TERM_WAIT_S:.0f} s after SIGTERM)'
        text = (f'{name} did not exit within {timeout:.0f} s of {signal.Signals(sig).name}: '
                f'{how}; the end of its log (the stacks it dumped on SIGUSR1 first):\n'
                f'{self.log_tail(name, 60)}{native}')
        print(text, file=sys.stderr, flush=True)
        return text


def native_stacks(pid: int, log: Path) -> str:
    """Every thread's native (C) stack of process ``pid``, by gdb, where gdb can attach.

    Written next to ``log`` (``<log>.native_stacks.txt``) and returned with a heading;
    '' where there is no gdb on PATH, or it fails (no ptrace permission) or takes over
    ``NATIVE_STACKS_TIMEOUT_S``. Python's own dump (faulthandler) ends at the call into
    C: this shows where in rcl or the middleware a hung clean-up waits. The returned
    lines are cut at 200 characters (the file keeps them whole).
    """
    import shutil
    gdb = shutil.which('gdb')
    if gdb is None:
        return ''
    try:
        r = subprocess.run([gdb, '-p', str(pid), '-batch', '-nx', '-ex', 'thread apply all bt 30'],
                           capture_output=True, text=True, timeout=NATIVE_STACKS_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError):
        return ''
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(('Thread ', '#'))]
    if r.returncode != 0 or not lines:
        return ''
    path = log.with_name(log.name + '.native_stacks.txt')
    text = '\n'.join(lines)
    try:
        path.write_text(text + '\n')
    except OSError:
        pass
    short = '\n'.join(ln[:200] for ln in lines)
    return f'\n-- native stacks (gdb; also in {path.name}):\n{short}'


#: the parallel-list schedules a scenario may hold: (prefix, the key naming the targets)
_SCHEDULES = (('failures', 'failures.actuators'), ('sensor_faults', 'sensor_faults.signals'))


def _moved_failures(scn, inject_at: Sequence[float]):
    """Split the schedules: faults at the given times go through the service instead.

    Returns (kept row indices per schedule prefix, the moved faults as (prefix, spec)).
    """
    sched = {'failures': list(scn.failures),
             'sensor_faults': list(getattr(scn, 'sensor_faults', []))}
    keep = {prefix: [] for prefix in sched}
    moved = []
    for prefix, specs in sched.items():
        for i, f in enumerate(specs):
            if any(abs(f.start_time - t) < 1e-9 for t in inject_at):
                moved.append((prefix, f))
            else:
                keep[prefix].append(i)
    times = [f.start_time for specs in sched.values() for f in specs]
    missing = [t for t in inject_at if not any(abs(x - t) < 1e-9 for x in times)]
    if missing:
        raise GraphError(f'--inject-at: no scheduled failure at t = {missing} (times: '
                         f'{times})')
    return keep, moved


def _schedule_params(scn, keep) -> Dict[str, object]:
    """The scenario's parameters with only the kept rows of each schedule's lists."""
    p = dict(scn.params)
    for prefix, target_key in _SCHEDULES:
        rows = keep.get(prefix, [])
        n = len(p.get(target_key) or [])
        for key in [k for k in p if k.startswith(prefix + '.')]:
            val = p[key]
            if isinstance(val, (list, tuple)) and len(val) == n:
                p[key] = [val[i] for i in rows] if rows else None
    return p


def _inject_request(scn, prefix: str, f):
    """The InjectFailure request that schedules a moved fault at its own time."""
    from ftc_msgs.srv import InjectFailure
    req = InjectFailure.Request(mode=int(f.mode), value=float(f.value),
                                start_time=float(f.start_time), duration=float(f.duration),
                                now=False, force=False, inner_mode=int(f.inner),
                                period=float(f.period), duty=float(f.duty),
                                random=bool(f.random), seed=int(f.seed))
    if prefix == 'sensor_faults':
        req.target = InjectFailure.Request.TARGET_SENSOR
        req.sensor = scn.sensor_names[f.signal]
        req.value2 = float(f.value2)
    else:
        req.actuator = scn.actuator_names[f.actuator]
    return req


def _override_text(value) -> str:
    """A parameter value as ``-p`` / ``--set`` text."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return repr(value) if isinstance(value, float) else str(value)


#: graph keys run_graph sets itself
_OWN_GRAPH_KEYS = ('graph.mode', 'graph.wait_for_start', 'graph.timing_file', 'graph.resume')


def graph_overrides(sets: Sequence[str], mode: str) -> Dict[str, object]:
    """``KEY=VALUE`` items of graph.* / watchdog.* keys, checked (ParamsError naming the key).

    Checked here, before any node starts, with the rules the nodes apply
    (:func:`ftc_ros.nodes.common.check_graph_values`), e.g. graph.state_drop only
    in realtime and in [0, 1).
    """
    from .nodes.common import GRAPH_SCHEMA, check_graph_values
    from .params import ParamsError, apply_overrides
    values = apply_overrides({}, sets, GRAPH_SCHEMA)
    for key in values:
        if key in _OWN_GRAPH_KEYS:
            raise ParamsError('--set', key, 'a key ftc-ros run does not set itself '
                              f'(not {", ".join(_OWN_GRAPH_KEYS)})', values[key])
    check_graph_values({**values, 'graph.mode': mode}, '--set')
    return values


def run_graph(scn, out: Path, mode: str = 'lockstep', domain_id: Optional[int] = None,
              inject: Optional[Sequence[float]] = None, baselines: bool = True,
              wall_limit: Optional[float] = None, priority: Optional[str] = None,
              compose: bool = False, graph_params: Optional[Dict[str, object]] = None,
              foxglove: Optional[str] = None, foxglove_rate: float = 50.0,
              foxglove_allow_remote: bool = False, bag_compression: str = 'none',
              respawn=False, respawn_limit: int = RESPAWN_LIMIT,
              respawn_standbys: Optional[int] = None) -> dict:
    """Run the scenario through the node graph; bag in out/bag, report in out/report.

    ``compose``: the five nodes in one process (``graph_container``), messages
    between them in-process. ``graph_params``: graph.* / watchdog.* values for
    every node (checked by :func:`graph_overrides` first). ``foxglove``:
    ``[HOST:]PORT`` of the live view the recorder serves (:mod:`ftc_ros.foxglove`;
    its address is written to out/foxglove.json), at most ``foxglove_rate``
    messages a second per topic. ``bag_compression``: the recorder's
    ``bag.compression`` (``none`` or ``zstd``). ``respawn``: True (every node of
    RESPAWNABLE) or the names of the nodes to restart when they die, from their
    last checkpoint, at most ``respawn_limit`` times each (:mod:`ftc_ros.respawn`;
    five processes only: composed, a crash takes the plant with it), with
    ``respawn_standbys`` hot standbys each made before the start (default
    :data:`ftc_ros.respawn.STANDBYS`; 0: every restart is a new process).
    """
    respawn = list(RESPAWNABLE) if respawn is True else list(respawn or [])
    for name in respawn:
        if name not in RESPAWNABLE:
            raise GraphError(f'respawn: {name!r} is not restarted (allowed: '
                             f'{", ".join(RESPAWNABLE)}; plant_sim is the run\'s clock, '
                             f'bag_recorder holds the bag)')
    if respawn and compose:
        raise GraphError('--respawn needs the five-process graph: composed, the nodes share '
                         "one process, so a crash ends the plant (the run's clock) too, and "
                         'a plant does not resume; run without --compose')
    if int(respawn_limit) < 1:
        raise GraphError(f'respawn_limit: expected at least 1 restart, found {respawn_limit}')
    from .respawn import STANDBYS
    respawn_standbys = STANDBYS if respawn_standbys is None else int(respawn_standbys)
    if not 0 <= respawn_standbys <= int(respawn_limit):
        raise GraphError(f'respawn_standbys: expected 0 to respawn_limit ({respawn_limit}), '
                         f'found {respawn_standbys}')
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from ftc_msgs.msg import PlantState
    from ftc_msgs.srv import InjectFailure
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from .nodes.common import latched_qos, localhost_default
    from .params import to_params_yaml

    out = Path(out)
    priority = priority if priority is not None else os.environ.get('FTC_ROS_PRIORITY', '')
    if priority and priority not in PRIORITIES:
        raise GraphError(f'priority: expected one of {", ".join(PRIORITIES)} or empty, '
                         f'found {priority!r}')
    prio_done: Dict[str, str] = {}
    live_info: Dict[str, object] = {}
    inject = list(inject or [])
    keep, moved = _moved_failures(scn, inject)
    params = _schedule_params(scn, keep)
    params_file = out / 'params.yaml'
    params_file.write_text(to_params_yaml(params))
    domain_id = pick_domain_id() if domain_id is None else int(domain_id)
    timing_file = out / 'timing.json'
    extra = {'plant_sim': ['-p', f'graph.timing_file:={timing_file}'],
             'bag_recorder': ['-p', f'bag.compression:={bag_compression}']}
    if foxglove:        # the live view: served by the recorder (ftc_ros.foxglove)
        from .foxglove import INFO_FILE, node_args
        extra['bag_recorder'] += node_args(foxglove, foxglove_rate, foxglove_allow_remote,
                                           out.resolve() / INFO_FILE)
    t_wall0 = time.monotonic()
    # Compile every kernel here, once, into numba's on-disk cache: the nodes then load it
    # in about a second each. Left to them, five processes on a cold cache compile the
    # same kernels side by side (17 s for one system here, minutes on a loaded 2-core box).
    from .systems import system_of
    system_of(scn).warm_up(scn)
    gp = graph_overrides([f'{k}={_override_text(v)}' for k, v in (graph_params or {}).items()],
                         mode)
    from .nodes.common import check_graph_scenario      # e.g. graph.interface for this system
    check_graph_scenario({**gp, 'graph.mode': mode}, scn, '--set')
    if moved and not gp.get('graph.allow_remote_inject'):
        # the injector would not serve ~/inject (failure_injector: exposure)
        from .nodes.common import exposure
        wider, why = exposure(graph_env(domain_id))
        if wider:
            raise GraphError(f'--inject-at needs the ~/inject service of the injector, which '
                             f'it does not serve when discovery reaches beyond this host '
                             f'({why}): add --set graph.allow_remote_inject=true, or keep '
                             f'discovery on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, '
                             f'no ROS_STATIC_PEERS, no Fast DDS profile)')
    graph = Graph(params_file, out, mode, domain_id, out / 'bag', extra, compose=compose,
                  graph_params=gp)
    localhost_default()
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    node = rclpy.create_node('ftc_run', context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    state = {'ready': set(), 'last': None, 'end': None, 'ctrl_error': '', 'taken': 0}
    respawner = None
    t_matched = None

    def sim_now() -> float:
        if mode == 'realtime':      # the plant's clock runs with the wall clock from the start
            return time.monotonic() - t_matched if t_matched is not None else 0.0
        return (state['last'] or 0) * scn.dt

    if respawn:
        from .respawn import Respawner
        graph.start_zygote(params_file)     # warms up while the nodes start
        # realtime: no standby forked after the start (its joining stalls the graph)
        respawner = Respawner(node, graph, respawn, scn.dt_ns, sim_now, respawn_limit,
                              RESPAWN_BACKOFF_S, RESPAWN_BACKOFF_MAX_S,
                              standbys=respawn_standbys, refill=mode == 'lockstep')
        respawner.start_standbys()          # they come up with the nodes

    def on_ready(msg) -> None:
        state['taken'] += 1
        state['ready'].add(msg.data)
        if respawner is not None:
            respawner.on_ready(msg.data)

    node.create_subscription(String, '/ftc/ready', on_ready,
                             QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=latched_qos().durability))
    start_pub = node.create_publisher(String, '/ftc/start', latched_qos())

    def on_diagnostics(msg):
        state['taken'] += 1
        for st in msg.status:
            name = st.name.rsplit('/', 1)[-1]
            if name == 'plant_sim':
                vals = {kv.key: kv.value for kv in st.values}
                if 'step' in vals:
                    state['last'] = int(vals['step'])
                code = int(vals.get('status', PlantState.STATUS_RUNNING))
                if code != PlantState.STATUS_RUNNING:
                    state['end'] = (code, int(vals['step']))
            elif name == 'adaptive_controller' and st.level == DiagnosticStatus.ERROR:
                state['ctrl_error'] = st.message

    # the run is followed on /diagnostics (each node: 1 Hz, and at once on an error or the
    # end), not on plant/state and controller/status: a subscriber here would make the
    # nodes hand every step's messages to the middleware for it (and, composed, a step
    # message would cross the middleware for this process alone)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics,
                             QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                        reliability=ReliabilityPolicy.RELIABLE))

    def taken() -> int:
        return state['taken'] + (respawner.taken if respawner is not None else 0)

    def poll(timeout: float = 0.0) -> None:
        # one callback per spin_once (~0.5 ms each, even with nothing to do): at least 3,
        # and on while they bring messages. /diagnostics brings ~6 a second; with
        # --respawn each node's checkpoint comes every 0.5 s simulated, some 50 a second
        # in a fast lockstep run, more than 3 a poll: a backlog would make the restart
        # restore an older checkpoint than the node had published (seen)
        for i in range(POLL_MAX_CALLS):
            before = taken()
            ex.spin_once(timeout_sec=timeout)
            timeout = 0.0
            if i >= 2 and taken() == before:
                break
    status, message = STATUS_OK, ''
    injected = []
    bar = None
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not set(NODES) <= state['ready']:
            ex.spin_once(timeout_sec=0.05)
            dead = graph.dead()
            if dead:
                raise GraphError(f'{dead[0]} exited during start-up:\n{graph.log_tail(dead[0])}')
            if time.monotonic() > deadline:
                waiting = sorted(set(NODES) - state['ready'])
                raise GraphError(f'nodes not matched after {STARTUP_TIMEOUT_S:.0f} s; not ready: '
                                 f'{", ".join(waiting)}; ready: {sorted(state["ready"])}')
        if respawner is not None:
            waited = respawner.wait_standbys(lambda: ex.spin_once(timeout_sec=0.05),
                                             state['ready'], STARTUP_TIMEOUT_S)
            print(f'respawn: {respawn_standbys} standby(s) each of {", ".join(respawner.names)} '
                  f'up ({waited:.1f} s after the nodes)', flush=True)
        if mode == 'realtime':
            waited = warm_up(node, lambda: ex.spin_once(timeout_sec=0.02), state['ready'])
            print(f'warm-up: every participant sent to every other ({waited:.1f} s)',
                  flush=True)
        if foxglove and (out / 'foxglove.json').exists():     # the recorder wrote it
            live_info = json.loads((out / 'foxglove.json').read_text())
            print(f'foxglove: serving on {live_info["url"]} (bag_recorder)', flush=True)
        if priority:
            prio_done = graph.raise_priority(priority)
        t_matched = time.monotonic()
        start_pub.publish(String(data='start'))
        if respawner is not None:
            respawner.started(t_matched)
        client = node.create_client(InjectFailure, '/failure_injector/inject')
        for prefix, f in moved:
            if not client.wait_for_service(timeout_sec=10.0):
                raise GraphError('failure_injector/inject service not available')
            req = _inject_request(scn, prefix, f)
            fut = client.call_async(req)
            ex.spin_until_future_complete(fut, timeout_sec=10.0)
            resp = fut.result()
            if resp is None or not resp.accepted:
                raise GraphError(f'inject refused: {resp.message if resp else "no answer"}')
            injected.append({'actuator': req.actuator or req.sensor, 'mode': MODE_NAMES[f.mode],
                             'target': 'sensor' if req.sensor else 'actuator',
                             'value': f.value, 'start_time': f.start_time,
                             'message': resp.message, 'at_step': state['last']})
        limit = wall_limit or max(120.0, 20.0 * scn.duration)
        tolerated = set()
        bar = Progress(steps_for(scn.duration, scn.dt_ns), scn.dt,
                       desc=f'{mode}{" composed" if compose else ""}')
        while state['end'] is None and not state['ctrl_error']:
            wait_any_exit(list(graph.procs.values()), POLL_S)    # a death ends the wait
            poll()
            if state['last'] is not None:
                bar.update(state['last'])
            if respawner is not None:
                respawner.poll()
                for d in respawner.failed:
                    if d not in tolerated:
                        tolerated.add(d)
                        message = message or f'{d} died more often than respawn allows ' \
                                             f'({respawn_limit} restarts); watchdogs engaged'
            dead = [d for d in graph.dead() if d not in tolerated and
                    (respawner is None or d not in respawner.names)]
            if mode == 'realtime':
                # realtime: the plant and the injector run on (watchdogs) when another dies
                for d in dead:
                    if d in ('adaptive_controller', 'reference_model', 'failure_injector'):
                        tolerated.add(d)
                        message = message or f'{d} died during the run (exit code ' \
                                             f'{graph.proc(d).returncode}); watchdogs engaged'
                dead = [d for d in dead if d not in tolerated]
            if dead and state['end'] is None:
                poll(0.5)
                if state['end'] is None:
                    status, message = STATUS_ERROR, (f'{dead[0]} exited during the run:\n'
                                                     f'{graph.log_tail(dead[0])}')
                    break
            if time.monotonic() - t_matched > limit:
                status, message = STATUS_ERROR, f'wall-time limit of {limit:.0f} s reached'
                break
        if state['end'] is not None:
            bar.update(state['end'][1])
        bar.close()
        if tolerated:
            status = STATUS_ERROR
        if state['ctrl_error']:
            status, message = STATUS_ERROR, f'controller: {state["ctrl_error"]}'
        elif state['end'] is not None:
            code, step = state['end']
            if code == PlantState.STATUS_DIVERGED:
                status, message = STATUS_DIVERGED, f'plant diverged at step {step}'
            elif code == PlantState.STATUS_ERROR:
                status, message = STATUS_ERROR, f'plant ended the run at step {step} ' \
                                                f'(see logs/plant_sim.log)'
        t_run = time.monotonic() - t_matched
        if state['end'] is not None:
            # the plant ends itself after publishing its last state: let it go first
            if graph.proc_of['plant_sim'] == 'plant_sim':     # (a container goes on spinning)
                try:
                    graph.proc('plant_sim').wait(5.0)
                except subprocess.TimeoutExpired:
                    pass
    except RuntimeError as exc:
        # Ctrl-C or SIGTERM inside a take of any spin here (start-up, standbys, the inject
        # call, the polls): the KeyboardInterrupt raised while pybind11 converted the
        # message comes out as "Unable to convert call argument" (seen in CI); it ends
        # the run as the signal elsewhere does
        if interrupted_take(exc, ctx):
            raise KeyboardInterrupt from None
        raise
    finally:
        if bar is not None:
            bar.close()
        if respawner is not None:
            respawner.close()
        codes = graph.stop()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        # the Fast DDS shared-memory files of processes that were killed (a crash, a test's
        # SIGKILL) stay behind: remove every file of a dead process (ftc_ros.shm)
        from .shm import clean_stale_fastdds
        shm_cleaned = clean_stale_fastdds(after_run=domain_id)
    wall_total = time.monotonic() - t_wall0
    res = result_from_bag(out / 'bag', scn, mode)
    res.status = status if status != STATUS_OK else res.status
    res.message = message or res.message
    if mode == 'lockstep' and state['end'] is not None:
        check_bag_complete(res, state['end'][1], out / 'bag', graph.proc_of['bag_recorder'])
    if mode == 'realtime' and timing_file.exists():
        res.timing = json.loads(timing_file.read_text())
    from .report import write_report
    from .runner import run_baselines
    base = run_baselines(scn) if baselines else {}
    metrics = write_report(res, out / 'report', baselines=base or None,
                           thresholds={'recovery': scn.recovery_threshold})
    run_info = {'mode': mode, 'composed': bool(compose), 'domain_id': domain_id,
                'exit_codes': codes, 'hung_at_stop': graph.hung,
                'wall_s_total': wall_total, 'wall_s_run': t_run,
                'steps': int(res.steps), 'steps_per_s': res.steps / max(t_run, 1e-9),
                'injected_by_service': injected, 'shm_files_removed': len(shm_cleaned)}
    if respawner is not None:
        run_info['respawn'] = {'nodes': respawner.names, 'limit': int(respawn_limit),
                               'standbys': respawn_standbys, 'refill': respawner.refill,
                               'backoff_s': [respawner.delay(n) for n in range(respawn_limit)],
                               'restarts': respawner.records}
    if priority:
        run_info['priority'] = {'how': priority, 'nodes': prio_done}
    if foxglove:
        run_info['foxglove'] = live_info
    (out / 'run.json').write_text(json.dumps(run_info, indent=2))
    metrics['run'] = run_info
    return metrics


#: how long the launcher waits for the warm-up's answers (s); how often it asks again
WARMUP_TIMEOUT_S, WARMUP_ASK_EVERY_S = 20.0, 0.25


def warm_up(node, spin: Callable[[], None], labels: set) -> float:
    """Have every node and standby send one message to every other before a realtime start.

    ``labels``: what they reported on /ftc/ready. The launcher asks on WARMUP_TOPIC
    (``ask:<n>``, n = their subscriptions there and its own) until each has answered,
    i.e. sent on that topic once all n subscriptions had matched its publisher
    (ReadyReporter: the first message to a participant opens its shared-memory port,
    which can wait up to 333 ms; better now than in the loop). Seconds taken. After
    WARMUP_TIMEOUT_S it says who did not answer and returns: the run can start without.
    """
    from std_msgs.msg import String

    from .nodes.common import WARMUP_ASK, WARMUP_TOPIC, warmup_qos
    answered: set = set()
    sub = node.create_subscription(String, WARMUP_TOPIC, lambda m: answered.add(m.data),
                                   warmup_qos())
    pub = node.create_publisher(String, WARMUP_TOPIC, warmup_qos())
    want = set(labels)
    ask = String(data=f'{WARMUP_ASK}{len(want) + 1}')
    t0 = time.monotonic()
    next_ask = t0
    # (the two endpoints stay: destroyed, their removal would be announced to every
    # participant as the run starts)
    node.ftc_warmup = (sub, pub)
    while not want <= answered:
        now = time.monotonic()
        if now - t0 > WARMUP_TIMEOUT_S:
            print(f'warm-up: no answer after {WARMUP_TIMEOUT_S:.0f} s from '
                  f'{", ".join(sorted(want - answered))}; starting without', flush=True)
            break
        if now >= next_ask:
            pub.publish(ask)
            next_ask = now + WARMUP_ASK_EVERY_S
        spin()
    return time.monotonic() - t0


#: the topics a lockstep bag holds every step of (what result_from_bag pairs by step)
STEP_TOPICS = ('plant/state', 'actuators/applied', 'actuators/command', 'reference/state')


def check_bag_complete(res: RunResult, plant_steps: int, bag: Optional[Path] = None,
                       log: str = 'bag_recorder') -> None:
    """Lockstep: the plant ran steps 0 .. plant_steps-1; a bag holding fewer lost its end.

    Such a result is marked STATUS_ERROR with a message saying how much is there (a
    run that is otherwise ok must not report ok on a truncated record) and, given the
    ``bag``, which topics lack which steps; ``log``: the recorder's process (its log).
    """
    if res.status == STATUS_OK and res.steps < plant_steps:
        res.status = STATUS_ERROR
        res.message = (f'the bag holds steps 0..{res.steps - 1} of the {plant_steps} the '
                       f'plant ran (see logs/{log}.log)')
        if bag is not None:
            res.message += '; ' + missing_steps(bag, plant_steps)


def missing_steps(bag: Path, plant_steps: int) -> str:
    """Which of :data:`STEP_TOPICS` lack which of the steps 0 .. plant_steps-1, in words."""
    import numpy as np

    from .bag import contract_columns
    cols = contract_columns(Path(bag))
    parts = []
    for rel in STEP_TOPICS:
        have = np.unique(cols[rel][0]['step']) if rel in cols else np.zeros(0, np.int64)
        gone = np.setdiff1d(np.arange(plant_steps), have)
        if len(gone):
            parts.append(f'{rel} lacks {len(gone)} (the first {gone[0]}, the last {gone[-1]})')
    return ', '.join(parts) or f'every topic holds steps 0..{plant_steps - 1}'


def demo(out: Optional[str]) -> int:
    """The README's main job: the default system's demo through the node graph in lockstep.

    The registry's default system names its demo (:class:`ftc_ros.core.system.DemoSpec`):
    a scenario file with overrides and the scheduled failures to take out of the
    schedule and inject through the injector's ``~/inject`` service while the run
    goes. The five nodes run composed in one process (``DemoSpec.compose``) or as
    five processes; bag, report (with the offline baselines beside it) and run.json
    are written, and the bag is compared, bit for bit, with the offline run of the
    same scenario (the line ``bit-identical to offline: ...``).
    """
    from .paths import find_config, prepare_out
    from .report import summary_text
    from .scenario import load_scenario
    from .systems import default_system
    spec = default_system().demo
    scn = load_scenario(find_config(spec.config), spec.sets)
    outp = prepare_out(out, 'demo')
    inj = ', '.join(f'{t:g} s' for t in spec.inject_at)
    how = 'one composed process' if spec.compose else 'five processes'
    print(f'ftc_ros demo: {scn.name} through the node graph (lockstep, {how}): {spec.text}; '
          f'{" ".join(spec.sets)}; failures at {inj} injected by service; out: {outp}',
          flush=True)
    metrics = run_graph(scn, outp, mode='lockstep', inject=spec.inject_at,
                        compose=spec.compose)
    print(summary_text(metrics))
    from .core.result import first_difference
    from .systems import system_of
    graph_res = result_from_bag(outp / 'bag', scn, 'lockstep')
    diff = first_difference(graph_res, system_of(scn).run_offline(scn))
    same = diff is None
    print(f'bit-identical to offline: {"yes" if same else "NO"} '
          + (f'(y, u, e, v, x at all {graph_res.steps} steps)' if same else
             f'({diff[0]} differs first at step {diff[1]})'))
    run = metrics['run']
    done = run['injected_by_service']
    print(f'graph: {run["steps"]} steps in {run["wall_s_run"]:.1f} s '
          f'({run["steps_per_s"]:.0f} steps/s, {run["wall_s_total"]:.0f} s with start-up); '
          f'by service: {done[0]["message"] if done else "-"}')
    print(f'bag:    {outp / "bag"}\nreport: {outp / "report"}')
    return 0 if metrics.get('status') == 'ok' and same else 1


if __name__ == '__main__':
    sys.exit(demo(sys.argv[1] if len(sys.argv) > 1 else None))
