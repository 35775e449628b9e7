"""Subscriptions a node takes from on its own schedule, not one executor wake per message.

An rclpy subscription hands each message to the executor, which wakes the node's main
thread for it: in the five-process realtime graph the recorder takes about six
messages a step, and each wake costs a context switch (tens of microseconds of CPU on
this machine kind, more on a busy host). A recorder needs the messages, not their
moment: :class:`PolledSubscriptions` creates rcl subscriptions of the node that the
executor does not know of (rclpy's own ``_rclpy.Subscription``, as
``Node.create_subscription`` builds it, without registering it in the node's
callback group), and :meth:`take_all` takes whatever each holds, with the time the
middleware received it (``received_timestamp``), from a timer of the node.

The subscriptions are the node's in the ROS graph (``ros2 node info`` lists them,
publishers match them as any other). What waits between two takes is held by the
reader's history, so the QoS depth must cover a take period (the recorder's best
effort queue of 1000 holds 5 s at 200 Hz). The middleware's receive thread still
wakes per message.
"""
from __future__ import annotations

from typing import Callable, List, Tuple

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.type_support import check_is_valid_msg_type

#: the most messages one take reads from one subscription (the rest waits for the next)
TAKE_MAX = 10_000


class PolledSubscriptions:
    """Raw subscriptions of ``node`` read by :meth:`take_all` (see the module docstring)."""

    def __init__(self, node: Node):
        self.node = node
        self.subs: List[Tuple[object, type, Callable[[bytes, int], None]]] = []

    def add(self, msg_type, topic: str, qos, callback: Callable[[bytes, int], None]) -> None:
        """Subscribe ``topic``; ``callback(data, received_ns)`` gets each message's bytes."""
        check_is_valid_msg_type(msg_type)        # imports the type support
        with self.node.handle:
            handle = _rclpy.Subscription(self.node.handle, msg_type, topic,
                                         qos.get_c_qos_profile(), None)
        self.subs.append((handle, msg_type, callback))

    def publisher_count(self, name: str) -> int:
        """Publishers matched by the subscriptions of the resolved topic ``name``."""
        total = 0
        for handle, _, _ in self.subs:
            with handle:
                if handle.get_topic_name() == name:
                    total += handle.get_publisher_count()
        return total

    def take_all(self) -> int:
        """Take what every subscription holds, in turn; returns the number of messages."""
        n = 0
        for handle, msg_type, callback in self.subs:
            for _ in range(TAKE_MAX):
                with handle:
                    got = handle.take_message(msg_type, True)
                if got is None:
                    break
                callback(got[0], got[1]['received_timestamp'])
                n += 1
        return n

    def destroy(self) -> None:
        """Destroy the subscriptions (before the node)."""
        for handle, _, _ in self.subs:
            handle.destroy_when_not_in_use()
        self.subs = []
