"""reference_model: r(t) and the reference-model output y_m (and derivatives).

Lockstep: publishes reference/state for steps up to the plant's step plus
graph.reference_window (it follows plant/state). Realtime: a wall-clock timer
at dt (no subscription), half a period ahead of the plant's: reference k is
published at (k - 1/2) dt after the start signal.
"""
from __future__ import annotations

from ftc_msgs.msg import PlantState, ReferenceState
from rclpy.node import Node

from ..systems import system_of
from .common import (Diagnostics, StartGate, control_qos, create_timer, float_array,
                     graph_parameters, run_node, scenario_from_parameters, stamp_from_ns)


class ReferenceModelNode(Node):
    """Reference model node: the system's reference role (r and y_m with derivatives)."""

    def __init__(self):
        super().__init__('reference_model')
        self.scn = scenario_from_parameters(self)
        self.g = graph_parameters(self)
        system = system_of(self.scn)
        system.warm_up(self.scn, ('reference',))
        self.mode = self.g['graph.mode']
        self.ref = system.reference(self.scn)
        qos = control_qos(self.mode)
        self.pub = self.create_publisher(ReferenceState, 'reference/state', qos)
        self.diag = Diagnostics(self)
        self.plant_k = 0
        self.recent = {}
        if self.mode == 'lockstep':
            # lockstep paces the window on the plant's step; realtime runs on the timer alone
            # (following every state there cost the plant a delivery and this node a wake-up
            # per step for nothing)
            self.create_subscription(PlantState, 'plant/state', self._plant, qos)
        self.gate = StartGate(self, self.g['graph.wait_for_start'], self._start)
        if not self.g['graph.wait_for_start']:
            self.gate.start_now()

    def _publish_next(self) -> None:
        k = self.ref.k
        r, ym, ymd, ymdd = self.ref.step()
        msg = ReferenceState()
        msg.header.stamp = stamp_from_ns(k * self.scn.dt_ns)
        msg.step = k
        msg.r = float_array(r)
        msg.y_m = float_array(ym)
        msg.y_m_dot = float_array(ymd)
        msg.y_m_ddot = float_array(ymdd)
        self.pub.publish(msg)
        self.recent[k] = msg
        self.recent.pop(k - 4 * self.g['graph.reference_window'] - 10, None)

    def _fill(self) -> None:
        while self.ref.k <= self.plant_k + self.g['graph.reference_window']:
            self._publish_next()

    def _start(self) -> None:
        if self.mode == 'lockstep':
            self._fill()
        else:
            # half a period ahead of the plant: reference k goes out at (k - 1/2) dt after the
            # start, so it is there when plant state k is (the plant's tick k is at k dt), and
            # the two timers do not wake at the same instant on a machine with few cores
            self._publish_next()
            self._lead = create_timer(self, 0.5 * self.scn.dt, self._begin_periodic)
        create_timer(self, 1.0, lambda: self.diag.publish(0, 'ok', {'step': self.ref.k}))

    def _begin_periodic(self) -> None:
        self._lead.cancel()
        self._publish_next()
        create_timer(self, self.scn.dt, self._publish_next)

    def _plant(self, msg: PlantState) -> None:
        if self.mode != 'lockstep' or not self.gate.started:
            return
        if msg.step > self.plant_k:
            self.plant_k = msg.step
            self._fill()
        elif msg.step == self.plant_k:
            # the plant resent its state: a subscriber may have missed our messages
            for k in sorted(self.recent):
                if k >= msg.step:
                    self.pub.publish(self.recent[k])


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros reference_model`)."""
    return run_node(ReferenceModelNode, argv)


if __name__ == '__main__':
    raise SystemExit(main())
