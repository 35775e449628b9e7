"""Checkpoints of a node (issue 14): published on ``~/checkpoint``, restored with graph.resume.

A stateful node (plant_sim, failure_injector, adaptive_controller,
reference_model) hands a :class:`Checkpointer` three callables: ``parts()`` (its
roles' ``get_state()`` dicts, by part name), ``restore(parts)`` and ``step()``
(its step counter). The Checkpointer publishes ``ftc_msgs/Checkpoint`` on
``<node>/checkpoint`` (reliable, transient local, depth 1) whenever the step has
passed a multiple of ``graph.checkpoint_period`` (s of simulated time; 0: never),
at its first step, and on a clean exit (``final``). Packing is :mod:`ftc_ros.core.checkpoint`.

A DDS writer's history ends with its process, so a checkpoint outlives a crashed
node only where someone else holds it: the launcher (``ftc-ros run --respawn``)
subscribes to every node's checkpoints and keeps the newest. It starts the node
again with ``graph.resume:=true`` and ``graph.resume_from:=FILE``, the kept
checkpoint serialised into a file: a restarted process's DDS discovery took
0.1-1.9 s here, time in which the plant runs without its controller. Without
``graph.resume_from`` (a node started by hand) :meth:`Checkpointer.resume` takes
the newest checkpoint it receives on its topic within ``graph.resume_timeout``
(wall s) from any transient-local publisher (``ftc-ros bag play`` of a bag holding
the topic, say). Either way the node restores it before it creates any other
subscription or timer, and publishes it again with ``resumed = true`` (what it
restored, for the record and the tests).
"""
from __future__ import annotations

import os
import signal
import threading
import time
from collections import deque
from typing import Callable, Dict, Optional

from ftc_msgs.msg import Checkpoint
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.checkpoint import CheckpointError, pack, unpack
from ..core.timebase import steps_for
from ..params import ParamsError
from . import interrupt
from .common import stamp_from_ns

#: the nodes that publish checkpoints (the launcher keeps theirs)
CHECKPOINTED = ('plant_sim', 'failure_injector', 'adaptive_controller', 'reference_model')
#: after the first checkpoint has come, how long a resuming node waits for a newer one (s)
SETTLE_S = 0.05


def checkpoint_qos(depth: int = 1) -> QoSProfile:
    """Reliable, transient local, depth 1: a late joiner gets the newest checkpoint.

    A reader that must see every checkpoint between two takes (the launcher, waiting
    for a restarted node's ``resumed`` one) asks for a deeper queue; the writers keep
    depth 1, so a late joiner still gets only the newest.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def checkpoint_topic(node_name: str) -> str:
    """The absolute topic of a node's checkpoints."""
    return f'/{node_name}/checkpoint'


def checkpoint_message(node_name: str, step: int, dt_ns: int, parts, resumed=False):
    """A Checkpoint message of ``parts`` taken at ``step``."""
    names, offsets, data, meta = pack(parts)
    msg = Checkpoint()
    msg.header.stamp = stamp_from_ns(int(step) * dt_ns)
    msg.step = int(step)
    msg.node = node_name
    msg.resumed = bool(resumed)
    msg.names = names
    msg.offsets = offsets
    msg.data = data.tolist()
    msg.meta = meta
    return msg


class Checkpointer:
    """Periodic and final checkpoints of one node, and its resume (module docstring)."""

    def __init__(self, node: Node, g: Dict[str, object], dt_ns: int,
                 parts: Callable[[], Dict[str, dict]],
                 restore: Callable[[Dict[str, dict]], None], step: Callable[[], int]):
        self.node = node
        self.name = node.get_name()
        self.dt_ns = int(dt_ns)
        self.parts, self.restore, self.step = parts, restore, step
        period = float(g['graph.checkpoint_period'])
        self.every = max(1, steps_for(period, self.dt_ns)) if period > 0 else 0
        self.pub = node.create_publisher(Checkpoint, checkpoint_topic(self.name),
                                         checkpoint_qos())
        self.next = 0                   # the first step publishes one: never none to resume
        self.published = 0
        self.resumed_from: Optional[int] = None
        #: tests: FTC_ROS_TEST_DIE_AT=NODE:STEP makes this node SIGKILL itself when its
        #: step reaches STEP (its first life only: a resumed node goes on)
        node_at, _, at = os.environ.get('FTC_ROS_TEST_DIE_AT', '').partition(':')
        self.die_at = int(at) if node_at == self.name and at else None

    def maybe(self) -> None:
        """Publish when the step has reached the next multiple of the period (per step)."""
        if self.next >= 0 and self.step() >= self.next:
            self.publish()
        if self.die_at is not None and self.step() >= self.die_at and self.resumed_from is None:
            os.kill(os.getpid(), signal.SIGKILL)        # the tests' crash at a known step

    def publish(self, resumed: bool = False) -> None:
        """Publish the node's state now."""
        k = int(self.step())
        self.pub.publish(checkpoint_message(self.name, k, self.dt_ns, self.parts(), resumed))
        self.published += 1
        self.next = (k // self.every + 1) * self.every if self.every else -1

    def final(self) -> None:
        """On a clean exit: the last state (on_shutdown, before the publishers are flushed)."""
        try:
            self.publish()
        except Exception:  # noqa: BLE001 - the context may be gone already (SIGINT)
            pass

    def resume(self, timeout_s: float, path: str = '') -> int:
        """Restore the checkpoint in file ``path``, or the newest on this node's topic.

        Returns its step. Called from the node's constructor, before its other
        subscriptions and timers exist (waiting for the topic spins the node alone).
        ParamsError (naming graph.resume or graph.resume_from) when none comes within
        ``timeout_s``, the file does not hold one, or it does not fit this node's
        roles: the node then stops before it has moved.
        """
        t0 = time.monotonic()
        where = f'<parameters of {self.node.get_fully_qualified_name()}>'
        if path:
            from rclpy.serialization import deserialize_message
            try:
                with open(path, 'rb') as fh:
                    msg = deserialize_message(fh.read(), Checkpoint)
            except Exception as exc:  # noqa: BLE001 - any unreadable file, said as such
                raise ParamsError(where, 'graph.resume_from', 'a file holding a serialised '
                                  f'ftc_msgs/Checkpoint ({type(exc).__name__}: {exc})',
                                  path) from None
            return self._restore_msg(msg, where, f'file {path}', t0)
        msg = self._wait_topic(timeout_s, where)
        return self._restore_msg(msg, where, checkpoint_topic(self.name), t0)

    def _wait_topic(self, timeout_s: float, where: str):
        from rclpy.executors import SingleThreadedExecutor
        got = []
        topic = checkpoint_topic(self.name)
        sub = self.node.create_subscription(Checkpoint, topic, got.append, checkpoint_qos())
        ex = SingleThreadedExecutor(context=self.node.context)
        ex.add_node(self.node)
        try:
            t_end = time.monotonic() + timeout_s
            while not got and time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.05)
            t_settle = time.monotonic() + SETTLE_S
            while got and time.monotonic() < t_settle:
                ex.spin_once(timeout_sec=0.02)
        finally:
            ex.remove_node(self.node)
            self.node.destroy_subscription(sub)
        if not got:
            raise ParamsError(where, 'graph.resume', f'a checkpoint on {topic} within '
                              f'graph.resume_timeout = {timeout_s:g} s (none came: nothing '
                              f'serves one)', True)
        return max(got, key=lambda m: m.step)

    def _restore_msg(self, msg, where: str, source: str, t0: float) -> int:
        if msg.node != self.name:
            raise ParamsError(where, 'graph.resume', f'a checkpoint of {self.name} (the one '
                              f'from {source} is of {msg.node!r})', True)
        try:
            self.restore(unpack(msg.names, msg.offsets, msg.data, msg.meta))
        except (CheckpointError, KeyError, ValueError, TypeError) as exc:
            raise ParamsError(where, 'graph.resume', f'a checkpoint of this node and scenario '
                              f'(the one of step {msg.step} from {source} does not restore: '
                              f'{exc})', True) from None
        self.resumed_from = int(msg.step)
        self.node.get_logger().info(f'resumed from the checkpoint of step {msg.step} '
                                    f'({len(msg.names)} entries, {source}, '
                                    f'{time.monotonic() - t0:.3f} s)')
        self.publish(resumed=True)
        return int(msg.step)


#: how often a standby started by hand looks whether it was told to take over (s)
TAKEOVER_POLL_S = 0.01
#: how often a standby of the zygote looks, in case its wake message did not come (s)
TAKEOVER_FALLBACK_S = 0.5

_TAKEOVER_ASKED = [False]


def ask_takeover(signum=None, frame=None) -> None:  # noqa: ARG001 - signal handler signature
    """Note a takeover request (SIGUSR1's handler, or the sigwait thread): see :class:`Standby`."""
    _TAKEOVER_ASKED[0] = True


class Standby:
    """``graph.standby``: a node built and matched but silent, until it is told to take over.

    ``ftc-ros run --respawn`` keeps one standby of each respawnable node (forked by the
    zygote, with the node's own arguments plus graph.standby and graph.resume_from).
    Its endpoints are discovered long before it is needed, which a process started
    after a crash is not (DDS discovery of a new participant took 0.1-3 s here).
    The launcher writes the dead node's last checkpoint to graph.resume_from and sends
    SIGUSR1; the standby restores it, publishes it as its ``resumed`` checkpoint (the
    launcher's sign that it is back) and calls ``on_takeover``. Until then the node
    drops what it receives (its callbacks check :attr:`active`) and publishes nothing.

    The zygote blocks SIGUSR1 in its children before any thread exists, so a request
    that comes while the standby is still being built stays pending until a thread
    of the standby takes it (``sigwait``); started by hand (SIGUSR1 not blocked), a
    handler does. Either notes the request. The EventsExecutor has no guard conditions
    (and its ``wake`` does not end a ``spin_once`` that waits), so the sigwait thread
    wakes the executor with a message to the standby itself, on a topic of its own
    (``/_ftc_standby_<pid>/takeover``, hidden), whose callback takes over; a timer
    looks every TAKEOVER_FALLBACK_S in case that message did not come. A standby
    started by hand, whose handler runs only once the executor returns, looks every
    TAKEOVER_POLL_S. (Every standby had looked every 10 ms: an rclpy timer, woken from
    the executor's timer thread, 1.9 thread wakes and about 0.1 ms of CPU a 200 Hz step
    for each standby, 0.6 ms a step for the six of a realtime run with respawn.)
    """

    def __init__(self, node: Node, ckpt: Checkpointer, g: Dict[str, object],
                 on_takeover: Callable[[], None]):
        self.node, self.ckpt, self.on_takeover = node, ckpt, on_takeover
        self.path = str(g['graph.resume_from'])
        if not self.path:
            raise ParamsError(f'<parameters of {node.get_fully_qualified_name()}>',
                              'graph.resume_from', 'the file a standby resumes from (with '
                              'graph.standby)', '')
        self.active = False
        #: the run's start on the monotonic clock, as the launcher wrote it at the takeover
        self.start_time = 0.0
        #: topic -> (type, the raw messages kept while dormant: standby_subscription's keep)
        self.held: Dict[str, tuple] = {}
        #: subscriptions out of the executor's sight while dormant (standby_subscription)
        self.parked: list = []
        from .common import create_timer
        if signal.SIGUSR1 in signal.pthread_sigmask(signal.SIG_BLOCK, []):
            from std_msgs.msg import Empty
            self.wake_msg = Empty()
            topic = f'/_ftc_standby_{os.getpid()}/takeover'
            qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
            self.wake_sub = node.create_subscription(
                Empty, topic, interrupt.guard(node.context, lambda _msg: self._poll(),
                                              'subscription'), qos)
            self.wake_pub = node.create_publisher(Empty, topic, qos)
            self.timer = create_timer(node, TAKEOVER_FALLBACK_S, self._poll)
            threading.Thread(target=self._wait_signal, name='standby-sigwait',
                             daemon=True).start()
        else:
            signal.signal(signal.SIGUSR1, ask_takeover)
            self.timer = create_timer(node, TAKEOVER_POLL_S, self._poll)

    def _wait_signal(self) -> None:
        signal.sigwait({signal.SIGUSR1})
        ask_takeover()
        try:
            self.wake_pub.publish(self.wake_msg)    # wakes the executor: _poll takes over
        except Exception:  # noqa: BLE001 - shut down meanwhile: the fallback timer looks
            pass

    def park(self, sub) -> None:
        """Take ``sub`` out of the executor's sight until the takeover (standby_subscription)."""
        self.node._subscriptions.remove(sub)    # rclpy's list (no public way to pause one)
        self.parked.append(sub)
        self.node._wake_executor()

    def unpark(self) -> None:
        """Put the parked subscriptions back (the takeover; also before the node's destroy)."""
        if self.parked:
            self.node._subscriptions.extend(self.parked)
            self.parked = []
            self.node._wake_executor()

    def kept(self, topic: str) -> list:
        """The messages kept on ``topic`` while dormant, oldest first (emptied)."""
        from rclpy.serialization import deserialize_message
        msg_type, held = self.held.get(topic, (None, ()))
        out = [deserialize_message(d, msg_type) for d in held]
        if held:
            held.clear()
        return out

    def _poll(self) -> None:
        if not _TAKEOVER_ASKED[0] or self.active:
            return
        self.timer.cancel()
        self.ckpt.resume(0.0, self.path)
        start = f'{self.path}.start'        # the run's start (monotonic), if the launcher knows
        if os.path.exists(start):
            with open(start) as fh:
                self.start_time = float(fh.read())
        self.active = True
        self.node.get_logger().info('standby: taking over')
        self.on_takeover()
        self.unpark()


def standby_or_resume(node: Node, ckpt: Checkpointer, g: Dict[str, object],
                      on_takeover: Callable[[], None]):
    """How a checkpointed node starts: ``(standby, resync)``.

    graph.standby: a dormant :class:`Standby` (``resync`` False: its takeover sets it);
    graph.resume: the checkpoint restored now, before the node's other subscriptions
    and timers exist, and ``resync`` True (the node's next input says where the run
    is); neither: ``(None, False)``.
    """
    if g['graph.standby']:
        return Standby(node, ckpt, g, on_takeover), False
    if g['graph.resume']:
        ckpt.resume(g['graph.resume_timeout'], g['graph.resume_from'])
        return None, True
    return None, False


def standby_subscription(node: Node, standby: Optional['Standby'], msg_type, topic: str,
                         callback: Callable, qos, keep: int = 0):
    """A subscription of ``node``; a standby's is matched from its start but costs nothing.

    A standby is subscribed from its start, so its readers are matched long before a
    takeover (a reader made at the takeover took 0.1-0.6 s to match here, time the
    plant runs on a held input). But each message woke it to be deserialised and
    dropped: 0.15-0.2 of a core for the controller's 200 Hz state, enough to make the
    2-core realtime graph miss periods. So:

    * a bounded-history subscription (KEEP_LAST: realtime's) is **parked**: taken out
      of the node's subscriptions, so the executor does not wait on it (the
      EventsExecutor unregisters its callback) while the DDS reader stays matched and
      keeps the newest ``depth`` messages; at the takeover it is put back and the
      executor delivers what the reader holds (the references sent ahead, the newest
      state), then the rest as it comes;
    * a KEEP_ALL one (lockstep's: parked, its reader would fill and stall a reliable
      writer) takes raw bytes and drops them until the node is active; with ``keep``
      the standby holds the newest ``keep`` messages meanwhile (:meth:`Standby.kept`).
    """
    from rclpy.qos import HistoryPolicy

    from .intra import create_subscription
    if standby is None:
        return create_subscription(node, msg_type, topic, callback, qos)
    if qos.history == HistoryPolicy.KEEP_LAST:
        sub = node.create_subscription(
            msg_type, topic, interrupt.guard(node.context, callback, 'subscription'), qos)
        standby.park(sub)
        return sub
    from rclpy.serialization import deserialize_message
    held = standby.held.setdefault(topic, (msg_type, deque(maxlen=max(1, keep))))[1]

    def raw(data: bytes) -> None:
        if standby.active:
            callback(deserialize_message(data, msg_type))
        elif keep:
            held.append(data)
    return node.create_subscription(
        msg_type, topic, interrupt.guard(node.context, raw, 'subscription'), qos, raw=True)
