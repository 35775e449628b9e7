"""``ftc-ros run --respawn``: a node that dies is replaced, and goes on from its last checkpoint.

The launcher's :class:`Respawner` watches the processes of the nodes named
respawnable (:data:`ftc_ros.launch.RESPAWNABLE`: the injector, the controller and
the reference model; the field ``respawn`` of each node, as ros2 launch has it).

* It keeps the newest checkpoint of every node (``<node>/checkpoint``,
  :mod:`ftc_ros.nodes.checkpoint`): a DDS writer's history dies with its process,
  so the launcher is where a checkpoint outlives the node.
* It keeps **hot standbys** of each respawnable node (``standbys``, 2 by default): processes
  forked from the warm :mod:`ftc_ros.zygote` with the node's own arguments plus
  ``graph.standby:=true`` (:class:`ftc_ros.nodes.checkpoint.Standby`): built,
  discovered and matched, but silent. A process started after a crash needs
  0.1-3 s of DDS discovery before its first message reaches it (measured here,
  bimodal), time in which the plant runs on a held input; a standby needs none.
  The standbys start with the nodes and the run starts once the launcher has seen
  each of them report ready (:meth:`Respawner.wait_standbys`). In a realtime run no
  standby is forked after the start: every process of the graph opens a new
  participant's shared-memory ports, and an opening that meets the new port's idle
  listener just after a check of it waits the port's wait timeout (333 ms, Fast DDS's
  ``healthy_check``) while it holds its participant's send lock, so a replacement
  forked after a takeover stalled a node of the running graph for ~0.3 s, 1.5-3 s
  later (docs/architecture.md). In lockstep, where a stall costs only time, a new
  standby is forked after each takeover, so the pool stays full.
* When a node's process has ended, it records a node event (``NODE_DIED``, with
  the exit code), waits the back-off (:meth:`Respawner.delay`: 0 s before the first
  restart, then doubling from RESPAWN_BACKOFF_S, at most RESPAWN_BACKOFF_MAX_S),
  writes the kept checkpoint into the oldest standby's ``graph.resume_from`` file and
  sends it SIGUSR1: the standby restores it and takes over. Without a standby
  (it has not come up yet, or died) the node is forked anew with
  ``graph.resume:=true graph.resume_from:=<file>`` (a cold restart: the discovery
  time above, and that process's own start-up).
* The node is back when its ``resumed`` checkpoint arrives (a standby's; the
  launcher's subscription is long matched) or, for a new process, when it reports
  ready on ``/ftc/ready``: ``NODE_RESTARTED``, with the restart count and the
  seconds from the death seen to then.
  After ``limit`` restarts a death is final (``NODE_GAVE_UP``): the run goes on
  under the watchdogs and ends ``error``.

The events go on ``failures/events`` (``FailureEvent`` with target ``TARGET_NODE``,
source ``SOURCE_LAUNCHER``), so the bag and the report hold them; :attr:`records`
goes into run.json. Their simulated time is the launcher's estimate (realtime: wall
time since the start signal; lockstep: the plant's step from /diagnostics).
"""
from __future__ import annotations

import signal
import subprocess
import time
from functools import partial
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

from .core.codes import (NODE_DIED, NODE_EVENT_NAMES, NODE_GAVE_UP, NODE_RESTARTED,
                         SOURCE_LAUNCHER, TARGET_NODE)

UP, PENDING, STARTING, GAVE_UP = 'up', 'pending', 'starting', 'gave up'
#: after the standbys are up, how long the launcher waits before it starts the run (s)
STANDBY_SETTLE_S = 0.5
#: hot standbys per respawnable node, made before the start (``--respawn-standbys``)
STANDBYS = 2


class Respawner:
    """Restarts, standbys, checkpoint keeping and node events of one run (module docstring)."""

    def __init__(self, node, graph, names: Sequence[str], dt_ns: int,
                 sim_now: Callable[[], float], limit: int, backoff_s: float,
                 backoff_max_s: float, standbys: int = STANDBYS, refill: bool = True):
        from ftc_msgs.msg import Checkpoint, FailureEvent

        from .nodes.checkpoint import checkpoint_qos, checkpoint_topic
        from .nodes.common import events_qos
        self.node, self.graph, self.names = node, graph, list(names)
        self.dt_ns, self.sim_now = int(dt_ns), sim_now
        self.limit, self.backoff_s, self.backoff_max_s = int(limit), backoff_s, backoff_max_s
        self.FailureEvent = FailureEvent
        self.kept: Dict[str, object] = {}
        self.taken = 0                          # checkpoints taken (the launcher's poll)
        for name in self.names:
            # deep enough that a restarted node's `resumed` checkpoint (its sign of being
            # back) is still queued when the next one comes before this loop takes it:
            # with depth 1 a lockstep run (a checkpoint every ~0.1 s of wall time)
            # once lost it and recorded no `restarted` event
            node.create_subscription(Checkpoint, checkpoint_topic(name),
                                     partial(self._keep, name), checkpoint_qos(depth=100))
        self.event_pub = node.create_publisher(FailureEvent, 'failures/events', events_qos())
        self.state = {n: UP for n in self.names}
        self.restarts = {n: 0 for n in self.names}
        self.due: Dict[str, float] = {}
        self.open: Dict[str, dict] = {}         # name -> the record of its current outage
        self.records: List[dict] = []
        #: name -> its standbys, oldest first: (process, its resume_from file)
        self.standbys: Dict[str, List[tuple]] = {n: [] for n in self.names}
        self.pool = int(standbys)
        #: fork a new standby after each takeover (lockstep), or only before the start
        self.refill = bool(refill)
        self.forked = 0                         # standbys forked, for the file names
        self.start_time: Optional[float] = None
        self.t0 = time.monotonic()
        self.next_id = 1

    # -- standbys ----------------------------------------------------------------------------
    def start_standbys(self) -> None:
        """Fork the standbys of each node (with the nodes, before the start)."""
        for _ in range(self.pool):
            for name in self.names:
                self._fork_standby(name)

    @staticmethod
    def standby_label(name: str, pid: int) -> str:
        """What the standby of ``name`` in process ``pid`` reports on /ftc/ready."""
        return f'{name}:standby:{pid}'

    def waiting(self, ready: set) -> List[str]:
        """The standbys (their /ftc/ready labels) not yet reported ready."""
        return [self.standby_label(n, p.pid) for n, sbs in self.standbys.items()
                for p, _ in sbs if self.standby_label(n, p.pid) not in ready]

    def wait_standbys(self, spin: Callable[[], None], ready: set, timeout_s: float) -> float:
        """Spin until every standby has reported ready, then STANDBY_SETTLE_S more; seconds.

        A standby reports ``<name>:standby:<pid>`` on /ftc/ready once matched; the settling
        time lets the other participants finish their side of the discovery. One not
        up by the timeout is left to come up during the run.
        """
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s and self.waiting(ready):
            spin()
        t_settle = time.monotonic() + STANDBY_SETTLE_S
        while time.monotonic() < t_settle:
            spin()
        return time.monotonic() - t0

    def started(self, start_time: float) -> None:
        """The run started at ``start_time`` (monotonic clock): told to standbys at takeover."""
        self.start_time = float(start_time)

    def _resume_args(self, path) -> List[str]:
        args = ['-p', f'graph.resume_from:={path}']
        if self.start_time is not None:
            args += ['-p', f'graph.start_time:={self.start_time!r}']
        return args

    def _fork_standby(self, name: str) -> None:
        if self.graph.zygote is None or \
                self.restarts[name] + len(self.standbys[name]) >= self.limit:
            return
        self.forked += 1
        path = self.graph.out / 'checkpoints' / f'{name}-standby-{self.forked}.cdr'
        path.parent.mkdir(exist_ok=True)
        with open(self.graph.logs[name], 'a') as fh:
            fh.write(f'\n--- ftc-ros run: standby {self.forked} of {name} (forked by the '
                     f'zygote) ---\n')
        proc = self.graph.zygote.start(name, self.graph.args[name] + [
            # (the run's start, which a standby forked before it cannot be told as a
            # parameter, goes in a file beside its checkpoint at the takeover)
            '-p', 'graph.standby:=true', '-p', f'graph.resume_from:={path}'],
            self.graph.logs[name])
        self.standbys[name].append((proc, path))

    # -- the loop ----------------------------------------------------------------------------
    def _keep(self, name: str, msg) -> None:
        self.taken += 1
        if msg.resumed and self.state.get(name) == STARTING:
            self._back(name)                    # the restored state: it is back
        old = self.kept.get(name)
        if old is None or msg.step >= old.step:
            self.kept[name] = msg

    def delay(self, n: int) -> float:
        """Back-off before the n-th restart (n = 0, 1, ...): 0, then doubling, capped."""
        return 0.0 if n == 0 else min(self.backoff_s * 2 ** (n - 1), self.backoff_max_s)

    def poll(self) -> None:
        """Deaths seen, restarts due: call every loop turn of the launcher."""
        now = time.monotonic()
        for name in self.names:
            st = self.state[name]
            if st in (UP, STARTING) and self.graph.proc(name).poll() is not None:
                self._died(name, now)
                st = self.state[name]
            if st == PENDING and now >= self.due[name]:
                self._restart(name, now)
            # a standby that died is one less
            self.standbys[name] = [sb for sb in self.standbys[name] if sb[0].poll() is None]

    def on_ready(self, name: str) -> None:
        """A node reported ready on /ftc/ready: a node started anew is back."""
        if ':standby' in name:
            return
        if self.state.get(name) == STARTING and not self.open[name].get('standby'):
            self._back(name)

    def _back(self, name: str) -> None:
        now = time.monotonic()
        rec = self.open.pop(name)
        self.state[name] = UP
        rec['back_wall_s'] = now - self.t0
        rec['down_s'] = now - self.t0 - rec['died_wall_s']
        rec['back_t'] = self.sim_now()
        how = f', resumed from step {rec["resumed_step"]}' if rec['resumed'] else ''
        via = 'its standby took over' if rec.get('standby') else 'a new process'
        self._event(name, NODE_RESTARTED, float(self.restarts[name]), rec['down_s'],
                    f'{name} restarted ({self.restarts[name]} of at most {self.limit}: '
                    f'{via}), down {rec["down_s"]:.2f} s{how}')
        if self.refill:
            self._fork_standby(name)            # for the next time

    def _died(self, name: str, now: float) -> None:
        code = self.graph.proc(name).returncode
        rec = self.open.get(name)
        if rec is None:
            rec = {'node': name, 'died_wall_s': now - self.t0, 'died_t': self.sim_now(),
                   'exit_codes': []}
            self.open[name] = rec
            self.records.append(rec)
        rec['exit_codes'].append(code)
        self._event(name, NODE_DIED, float(code), 0.0, f'{name} died (exit code {code})')
        if self.restarts[name] >= self.limit:
            self.state[name] = GAVE_UP
            rec['gave_up'] = True
            self._event(name, NODE_GAVE_UP, float(self.restarts[name]), 0.0,
                        f'{name} not restarted again: {self.limit} restarts used')
            return
        self.state[name] = PENDING
        self.due[name] = now + self.delay(self.restarts[name])

    def _restart(self, name: str, now: float) -> None:
        from rclpy.serialization import serialize_message
        kept = self.kept.get(name)
        sb = self.standbys[name].pop(0) if self.standbys[name] else None
        rec = self.open[name]
        if kept is not None and sb is not None:
            proc, path = sb
            path.write_bytes(serialize_message(kept))
            if self.start_time is not None:
                Path(f'{path}.start').write_text(repr(self.start_time))
            proc.send_signal(signal.SIGUSR1)
            self.graph.adopt(name, proc)
            rec['standby'] = True
        else:
            extra = []
            if kept is not None:
                path = self.graph.out / 'checkpoints' / f'{name}-{self.restarts[name] + 1}.cdr'
                path.parent.mkdir(exist_ok=True)
                path.write_bytes(serialize_message(kept))
                extra = ['-p', 'graph.resume:=true', *self._resume_args(path)]
            self.graph.restart(name, extra)
            rec['standby'] = False
        self.restarts[name] += 1
        self.state[name] = STARTING
        rec.update(restarted_wall_s=now - self.t0, restarts=self.restarts[name],
                   resumed=kept is not None,
                   resumed_step=int(kept.step) if kept is not None else None)

    def _event(self, name: str, what: int, value: float, value2: float, text: str) -> None:
        t = max(0.0, float(self.sim_now()))
        ev = self.FailureEvent()
        k = int(round(t * 1e9 / self.dt_ns))
        ev.header.stamp.sec, ev.header.stamp.nanosec = divmod(k * self.dt_ns, 1_000_000_000)
        ev.event_id = self.next_id
        self.next_id += 1
        ev.target = TARGET_NODE
        ev.node = name
        ev.node_event = what
        ev.source = SOURCE_LAUNCHER
        ev.start_time = k * self.dt_ns / 1e9
        ev.step = k
        ev.value = value
        ev.value2 = value2
        ev.message = text
        self.event_pub.publish(ev)
        print(f'respawn: {text} [{NODE_EVENT_NAMES[what]} at t = {ev.start_time:.3f} s]',
              flush=True)

    def close(self, timeout: float = 5.0) -> Dict[str, int]:
        """Stop the standbys that never took over (SIGINT, then SIGKILL); their exit codes."""
        codes = {}
        left = [(n, proc) for n, sbs in self.standbys.items() for proc, _ in sbs]
        for _, proc in left:
            proc.send_signal(signal.SIGINT)
        for name, proc in left:
            try:
                code = proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
            codes[f'{name}:{proc.pid}'] = code
        self.standbys = {n: [] for n in self.names}
        return codes

    @property
    def failed(self) -> List[str]:
        """Nodes whose restarts ran out (dead for the rest of the run)."""
        return [n for n in self.names if self.state[n] == GAVE_UP]

    @property
    def down(self) -> List[str]:
        """Nodes not running now (waiting for their restart or its ready)."""
        return [n for n in self.names if self.state[n] in (PENDING, STARTING)]
