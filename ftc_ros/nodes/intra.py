"""Intra-process delivery between the nodes of one process (rclcpp's, for rclpy).

rclpy has no intra-process communication of its own.

In a composed process (``graph_container``) the step chain plant -> controller ->
actuator layer -> plant would otherwise cross the middleware three times per step:
serialise, hand to DDS, wake the executor, take, deserialise. Here a message
published by one node of the process reaches the subscriptions of the other nodes
of the process as the same Python object, through a queue the process loop drains
(:class:`BusExecutor`), in publication order. The middleware still carries every
message that a subscriber in another process (the bag recorder, ``ros2 topic
echo``) is matched to, so what other processes see does not change.

Rules (documented in docs/architecture.md):

* a subscription is delivered in-process when a node of the process publishes its
  topic (decided after every node is built, :meth:`IntraProcess.connect`, or when a
  subscription is made later); then publishers of that topic in other processes are
  not heard by it (rclpy has no ``ignore_local_publications``; the project's nodes
  never share a topic that way); a raw subscription (the bag recorder) is handed
  the CDR bytes the middleware would have carried (:mod:`ftc_ros.bag.encode`);
* a volatile publisher hands a message to the middleware only while a subscriber in
  another process is matched (the count is kept by rmw, 1 us to read); a
  transient-local one always does, so a late joiner still gets the history;
* a subscriber must not change a message it is given (rclcpp hands out const
  shared pointers for the same reason); the nodes here never do.

Outside a container (one node per process) :func:`create_publisher` publishes every
message, as rclpy's publisher, and :func:`create_subscription` is rclpy's.
"""
from __future__ import annotations

import os
from collections import deque
from typing import Callable, Dict, List, Optional, Tuple

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message, serialize_message

from ..bag.decode import decoder_for
from ..bag.encode import encoder_for
from . import interrupt

#: the process's bus while a container builds and runs its nodes (None: one node alone)
_BUS: Optional['IntraProcess'] = None

#: wall time the loop spends delivering in-process before it lets the executor run
#: timers, services and middleware messages (an idle ``spin_once(0)`` of the
#: EventsExecutor costs ~70 us here, so it is not called between every delivery)
SLICE_S = 0.02

#: publishers hand the middleware CDR bytes and subscriptions take them raw and decode
#: them here (:func:`middleware_subscription`); FTC_ROS_FAST_CDR=0: rclpy's conversions
#: both ways (the baseline to measure them against)
FAST_CDR = os.environ.get('FTC_ROS_FAST_CDR', '1') != '0'


class Publisher:
    """A node's publisher: in-process subscribers first, then the middleware if needed."""

    __slots__ = ('pub', 'handle', 'local', 'always', 'queue', 'topic_name', 'msg_type', 'enc')

    def __init__(self, pub, queue: Optional[deque]):
        self.pub = pub
        self.handle = pub.handle
        self.topic_name = pub.topic_name
        self.msg_type = pub.msg_type
        self.local: Tuple[Callable, ...] = ()
        # outside a container every message goes to the middleware, as rclpy's publisher
        # does; in one, only while a subscriber elsewhere is matched (transient local: always)
        self.always = queue is None or \
            pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        self.queue = queue
        self.enc = encoder_for(self.msg_type) if FAST_CDR else None

    def publish(self, msg) -> None:
        """Deliver to in-process subscribers (queued) and to matched other processes.

        To the middleware as CDR bytes from :func:`ftc_ros.bag.encode.encoder_for`
        (the bytes rclpy's conversion would give, ~35 us less a message to another
        process here); a message of another type, or one the encoder cannot pack, goes
        to rclpy's publish, which converts it or raises.
        """
        if self.local:
            q = self.queue
            for cb in self.local:
                q.append((cb, msg))
        if self.always or self.handle.get_subscription_count():
            enc = self.enc
            if enc is not None and type(msg) is self.msg_type:
                try:
                    data = enc(msg)
                except Exception:   # noqa: BLE001 - rclpy's conversion decides (and raises)
                    data = None
                if data is not None:
                    self.pub.publish(data)
                    return
            self.pub.publish(msg)

    def get_subscription_count(self) -> int:
        """Subscriptions matched: in other processes (middleware) and in this one."""
        return self.pub.get_subscription_count() + len(self.local)

    def wait_for_all_acked(self, timeout):
        """As rclpy's."""
        return self.pub.wait_for_all_acked(timeout)


class IntraProcess:
    """The in-process links of one process: publishers by topic, queued deliveries."""

    def __init__(self):
        self.queue: deque = deque()
        self.publishers: Dict[str, List[Publisher]] = {}
        self.pending: List[tuple] = []
        self.local_subs: Dict[Tuple[str, str], int] = {}   # (node fqn, topic) -> count
        self.connected = False
        self.delivered = 0

    def publisher(self, node: Node, msg_type, topic: str, qos: QoSProfile) -> Publisher:
        """A publisher of ``node`` whose in-process subscriptions this bus links."""
        pub = Publisher(node.create_publisher(msg_type, topic, qos), self.queue)
        self.publishers.setdefault(pub.topic_name, []).append(pub)
        return pub

    def subscription(self, node: Node, msg_type, topic: str, callback, qos, **kw):
        """A subscription of ``node``: linked in-process, or made in the middleware.

        Before :meth:`connect`: kept until then; after it (a recorder subscribing to
        what discovery shows): linked at once. Returns the rclpy subscription when
        one is made.
        """
        sub = (node, msg_type, topic, node.resolve_topic_name(topic), callback, qos, kw)
        if not self.connected:
            self.pending.append(sub)
            return None
        return self._link(sub)

    def _link(self, sub):
        node, msg_type, topic, name, cb, qos, kw = sub
        pubs = self.publishers.get(name, [])
        if not pubs or any(p.msg_type is not msg_type for p in pubs):
            return middleware_subscription(node, msg_type, topic, cb, qos, **kw)
        if kw.get('raw'):               # a raw subscriber gets the bytes the middleware would
            raw_cb, enc = cb, encoder_for(msg_type)

            if enc is None:             # a field type the fast encoder does not handle
                def cb(msg):
                    raw_cb(serialize_message(msg))
            else:
                def cb(msg):
                    try:
                        data = enc(msg)
                    except Exception:   # a value it cannot pack: rclpy's conversion decides
                        data = serialize_message(msg)
                    raw_cb(data)
        key = (node.get_fully_qualified_name(), name)
        self.local_subs[key] = self.local_subs.get(key, 0) + len(pubs)
        for p in pubs:
            p.local = p.local + (cb,)
        return None

    def connect(self) -> None:
        """Link each pending subscription in-process, or create it in the middleware."""
        self.connected = True
        for sub in self.pending:
            self._link(sub)
        self.pending = []

    def matched(self, node: Node, topic_name: str, kind: str) -> int:
        """In-process peers of a node's endpoint (kind 'pub': subscriptions; 'sub': publishers)."""
        if kind == 'sub':
            return self.local_subs.get((node.get_fully_qualified_name(), topic_name), 0)
        own = [p for p in self.publishers.get(topic_name, ())
               if p.pub in node.publishers]
        return sum(len(p.local) for p in own)

    def drain(self, budget_s: float = SLICE_S) -> int:
        """Deliver queued messages for up to ``budget_s`` of wall time; returns how many."""
        import time
        q = self.queue
        t_end = time.monotonic() + budget_s
        n = 0
        while q:
            cb, msg = q.popleft()
            cb(msg)
            n += 1
            if not n & 31 and time.monotonic() > t_end:
                break
        self.delivered += n
        return n


class BusExecutor:
    """An executor that also drains the process's in-process queue (``spin_once`` alike)."""

    def __init__(self, executor, bus: Optional[IntraProcess]):
        self.executor = executor
        self.bus = bus

    def spin_once(self, timeout_sec: Optional[float] = None) -> None:
        """Deliver in-process messages if any (then poll the executor), else wait on it."""
        bus = self.bus
        if bus is not None and bus.queue:
            bus.drain()
            self.executor.spin_once(timeout_sec=0)
        else:
            self.executor.spin_once(timeout_sec=timeout_sec)

    def __getattr__(self, name):
        return getattr(self.executor, name)


#: how many nodes this process runs (set by run_nodes before it builds them)
_NODES = 1


def begin(enabled: bool = True, nodes: int = 1) -> Optional[IntraProcess]:
    """Start building a process's ``nodes`` nodes with in-process delivery (or without)."""
    global _BUS, _NODES
    _BUS = IntraProcess() if enabled else None
    _NODES = int(nodes)
    return _BUS


def end() -> None:
    """No bus any more (the process's nodes are gone)."""
    global _BUS, _NODES
    _BUS = None
    _NODES = 1


def composed() -> bool:
    """True while this process runs more than one node (a container)."""
    return _NODES > 1


def bus() -> Optional[IntraProcess]:
    """The process's bus, if a container runs one."""
    return _BUS


def create_publisher(node: Node, msg_type, topic: str, qos: QoSProfile) -> Publisher:
    """A publisher of ``node`` (in-process aware when a container runs a bus)."""
    if _BUS is not None:
        return _BUS.publisher(node, msg_type, topic, qos)
    return Publisher(node.create_publisher(msg_type, topic, qos), None)


def create_subscription(node: Node, msg_type, topic: str, callback, qos, **kw):
    """A subscription of ``node``: in-process when a node of the process publishes the topic."""
    if _BUS is not None:
        return _BUS.subscription(node, msg_type, topic, callback, qos, **kw)
    return middleware_subscription(node, msg_type, topic, callback, qos, **kw)


def middleware_subscription(node: Node, msg_type, topic: str, callback, qos, **kw):
    """``node.create_subscription``; a typed one takes raw bytes and decodes them here.

    :func:`ftc_ros.bag.decode.decoder_for` gives the message rclpy's typed take would
    (same field types), at a fifth of rclpy's conversion cost; a type it does not read, a
    raw subscription, or FTC_ROS_FAST_CDR=0: rclpy's own. Bytes the decoder refuses go
    to ``deserialize_message``.
    """
    dec = decoder_for(msg_type) if FAST_CDR and not kw.get('raw') else None
    if dec is not None:
        typed_cb = callback

        def callback(data):
            try:
                msg = dec(data)
            except Exception:  # noqa: BLE001 - rclpy's conversion decides (and raises)
                msg = deserialize_message(data, msg_type)
            typed_cb(msg)
        kw = dict(kw, raw=True)
    return node.create_subscription(
        msg_type, topic, interrupt.guard(node.context, callback, 'subscription'), qos, **kw)
