"""reference_model: r(t) and the reference-model output y_m (and derivatives).

Lockstep: publishes reference/state for steps up to the plant's step plus
graph.reference_window (it follows plant/state). Realtime: the reference is a
function of time alone, so it is published ahead on the wall clock (no
subscription): W = min(graph.reference_window, REALTIME_WINDOW) steps at the
start signal, then, every W/2 periods, the steps up to W ahead of the wall
clock's step, so reference k is out at least W/2 periods before plant state k
(one wake of this node, and of its subscribers, every W/2 steps instead of one
per step; the controller's reference queue holds W + a margin).
"""
from __future__ import annotations

from ftc_msgs.msg import PlantState, ReferenceState
from rclpy.node import Node

from ..systems import system_of
from .common import (Diagnostics, ReadyReporter, StartGate, control_qos, create_timer, float_array,
                     graph_parameters, run_node, scenario_from_parameters, stamp_from_ns,
                     wall)
from .checkpoint import Checkpointer, standby_or_resume, standby_subscription
from .intra import create_publisher, create_subscription

#: realtime: the most steps published ahead of the wall clock (see the module docstring)
REALTIME_WINDOW = 20


def realtime_window(g) -> int:
    """W of the module docstring, from the graph parameters."""
    return max(2, min(int(g['graph.reference_window']), REALTIME_WINDOW))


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
        self.window = realtime_window(self.g) if self.mode == 'realtime' else \
            self.g['graph.reference_window']
        self.pub = create_publisher(self, ReferenceState, 'reference/state', qos)
        self.diag = Diagnostics(self)
        self.plant_k = 0
        self.recent = {}
        self.ckpt = Checkpointer(self, self.g, self.scn.dt_ns,
                                 lambda: {'reference': self.ref.get_state()},
                                 lambda parts: self.ref.set_state(parts['reference']),
                                 lambda: self.ref.k)
        #: resync: resumed, the plant's next state (or the run's start time) says where
        #: the run is; a standby (graph.standby) publishes nothing until it takes over
        self.standby, self.resync = standby_or_resume(self, self.ckpt, self.g, self._take_over)
        self.active = self.standby is None
        if self.mode == 'lockstep':
            # lockstep paces the window on the plant's step; realtime runs on the timer alone
            # (following every state there cost the plant a delivery and this node a wake-up
            # per step for nothing)
            standby_subscription(self, self.standby, PlantState, 'plant/state', self._plant,
                                 qos)
        if self.standby is not None and self.g['graph.wait_for_start']:
            self.ready = ReadyReporter(self, self.get_name(), standby=True)
        if self.standby is None:
            self.gate = StartGate(self, self.g['graph.wait_for_start'], self._start)
            if not self.g['graph.wait_for_start'] or self.resync:
                self.gate.start_soon(self)      # resumed: the run has started long ago

    def _take_over(self) -> None:
        """Standby: the checkpoint is restored; from now on this is the reference model."""
        self.active = True
        self.resync = True
        self._start()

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
        self.ckpt.maybe()

    def _catch_up(self, k: int) -> None:
        """Resumed: step the role, unpublished, to step k of the plant.

        The reference is a function of time alone, so the steps the node missed
        while it was down are computed again (the same values an uninterrupted
        run has); those the controller needed meanwhile it held (zero-order hold).
        """
        gap = max(0, int(k) - self.ref.k)
        while self.ref.k < k:
            self.ref.step()
        self.resync = False
        self.get_logger().info(f'resumed at plant step {k}: {gap} steps after the checkpoint')

    def _fill(self) -> None:
        while self.ref.k <= self.plant_k + self.g['graph.reference_window']:
            self._publish_next()

    def _start(self) -> None:
        start = self.g['graph.start_time'] or (self.standby.start_time if self.standby else 0)
        if self.mode == 'lockstep':
            self._fill()
        elif self.resync and start > 0:
            # realtime, resumed, told when the run started (on this host's monotonic clock)
            self._place(int((wall() - start) / self.scn.dt))
        elif self.resync:
            # realtime, resumed: placed on the plant's clock by its next state
            self._first = create_subscription(self, PlantState, 'plant/state',
                                              self._resumed_at, control_qos(self.mode))
        else:
            self.t_start = wall()
            self._ahead()
            # half a period off the plant's ticks (k dt), so the two do not wake together
            self._lead = create_timer(self, 0.5 * self.scn.dt, self._begin_periodic)
        create_timer(self, 1.0, lambda: self.diag.publish(0, 'ok', {'step': self.ref.k}))

    def _resumed_at(self, msg: PlantState) -> None:
        """Realtime, resumed: plant state k was sent at about k dt on the run's clock."""
        if not self.resync:
            return
        self.destroy_subscription(self._first)
        self._place(msg.step)

    def _place(self, k: int) -> None:
        """Realtime, resumed: step k is now; publish ahead of it from here on."""
        self._catch_up(k)
        self.t_start = wall() - k * self.scn.dt
        self._ahead()
        create_timer(self, 0.5 * self.window * self.scn.dt, self._ahead)

    def on_shutdown(self) -> None:
        """A clean exit: the last checkpoint (none from a standby that never took over)."""
        if self.active:
            self.ckpt.final()

    def _ahead(self) -> None:
        """Realtime: publish up to W steps ahead of the wall clock's step."""
        k_wall = int((wall() - self.t_start) / self.scn.dt)
        while self.ref.k < k_wall + self.window:
            self._publish_next()

    def _begin_periodic(self) -> None:
        self._lead.cancel()
        self._ahead()
        create_timer(self, 0.5 * self.window * self.scn.dt, self._ahead)

    def _plant(self, msg: PlantState) -> None:
        if not self.active or self.mode != 'lockstep' or \
                (self.standby is None and not self.gate.started):
            return
        if self.resync:
            self._catch_up(msg.step)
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
