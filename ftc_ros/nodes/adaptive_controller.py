"""adaptive_controller: the adaptive law (or a baseline) between the state and the command.

Subscribes plant/state and reference/state, publishes actuators/command and
controller/status. Lockstep: computes step k once it holds plant state k and
reference k; a resent state k gets the same command again. Realtime: computes
on every new plant state with reference k (the reference model runs half a
period ahead), or the newest reference when k's is not there (zero-order hold).
"""
from __future__ import annotations

from typing import Dict

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from ftc_msgs.msg import ActuatorCommand, ControllerStatus, PlantState, ReferenceState
from rclpy.node import Node

from ..systems import system_of
from .common import (Diagnostics, ReadyReporter, control_qos, create_timer, finite_vector,
                     float_array, graph_parameters, run_node, scenario_from_parameters)


class AdaptiveController(Node):
    """Controller node: the system's adaptive law (or a baseline, ``controller.kind``)."""

    def __init__(self):
        super().__init__('adaptive_controller')
        self.scn = scenario_from_parameters(self)
        self.g = graph_parameters(self)
        system = system_of(self.scn)
        system.warm_up(self.scn, ('controller',))
        self.mode = self.g['graph.mode']
        self.ctrl = system.controller(self.scn)
        self.names = list(self.scn.actuator_names)
        self.N = len(self.names)
        size = system.signal_sizes(self.scn)
        self.sizes = (size['x'], size['y'], size['y_dot'])
        self.ref_sizes = (size['r'], size['y_m'], size['y_m_dot'], size['y_m_ddot'])
        qos = control_qos(self.mode)
        self.pub = self.create_publisher(ActuatorCommand, 'actuators/command', qos)
        self.status_pub = self.create_publisher(ControllerStatus, 'controller/status', qos)
        self.diag = Diagnostics(self)
        self.refs: Dict[int, tuple] = {}
        self.latest_ref = None
        self.pending: Dict[int, PlantState] = {}
        self.cache: Dict[int, ActuatorCommand] = {}
        self.error = ''
        self.bad_inputs = 0
        self.create_subscription(PlantState, 'plant/state', self._state, qos)
        self.create_subscription(ReferenceState, 'reference/state', self._reference, qos)
        create_timer(self, 1.0, self._diagnostics)
        if self.g['graph.wait_for_start']:
            self.ready = ReadyReporter(self, self.get_name())
        self.get_logger().info(f'{self.scn.name}: controller {self.ctrl.kind}, {self.mode}')

    def _bad(self, what: str, step: int) -> None:
        if self.mode == 'lockstep':
            self.error = f'bad {what} for step {step}: wrong length or a non-finite entry'
            self.get_logger().error(self.error)
            st = ControllerStatus()
            st.step = step
            st.controller = self.ctrl.kind
            st.status = ControllerStatus.STATUS_BAD_INPUT
            st.message = self.error
            self.status_pub.publish(st)
            self.diag.publish(DiagnosticStatus.ERROR, self.error)
        else:
            self.bad_inputs += 1
            self.get_logger().warning(f'dropped {what} with a wrong length or a non-finite entry',
                                   throttle_duration_sec=1.0)

    def _reference(self, msg: ReferenceState) -> None:
        if self.error:
            return
        vals = (finite_vector(msg.r, self.ref_sizes[0]), finite_vector(msg.y_m, self.ref_sizes[1]),
                finite_vector(msg.y_m_dot, self.ref_sizes[2]),
                finite_vector(msg.y_m_ddot, self.ref_sizes[3]))
        if any(v is None for v in vals):
            self._bad('reference/state', msg.step)
            return
        if self.mode == 'realtime':
            self.latest_ref = vals
            self.refs[msg.step] = vals
            if len(self.refs) > 32:         # keep the last 16 steps' (best effort drops some)
                for old in [j for j in self.refs if j < msg.step - 16]:
                    del self.refs[old]
            return
        if msg.step >= self.ctrl.k:
            self.refs[msg.step] = vals
        st = self.pending.pop(msg.step, None)
        if st is not None:
            self._state(st)

    def _state(self, msg: PlantState) -> None:
        if self.error or msg.status != PlantState.STATUS_RUNNING:
            return
        k = msg.step
        if self.mode == 'lockstep':
            if k < self.ctrl.k:
                old = self.cache.get(k)
                if old is not None:
                    self.pub.publish(old)
                return
            if k > self.ctrl.k:
                self.error = f'plant/state jumped to step {k}, expected {self.ctrl.k}'
                self.get_logger().error(self.error)
                return
            ref = self.refs.pop(k, None)
            if ref is None:
                self.pending[k] = msg
                return
        else:
            # the reference of this step (it runs half a period ahead), else the newest
            ref = self.refs.get(k, self.latest_ref)
            if ref is None:
                return
            self.ctrl.set_step(k)
        x = finite_vector(msg.x, self.sizes[0])
        y = finite_vector(msg.y, self.sizes[1])
        y_dot = finite_vector(msg.y_dot, self.sizes[2])
        if x is None or y is None or y_dot is None:
            self._bad('plant/state', k)
            return
        v, e = self.ctrl.step(x, y, y_dot, *ref)
        cmd = ActuatorCommand()
        cmd.header = msg.header
        cmd.step = k
        cmd.names = self.names
        cmd.effort = float_array(np.asarray(v, dtype=float))
        self.pub.publish(cmd)
        self.cache[k] = cmd
        self.cache.pop(k - 20, None)
        st = ControllerStatus()
        st.header = msg.header
        st.step = k
        st.controller = self.ctrl.kind
        st.e = float_array(np.asarray(e, dtype=float))
        st.e_norm = float(np.linalg.norm(e))
        st.estimate_names = list(self.ctrl.estimate_names)
        st.estimate_norms = float_array(self.ctrl.estimate_norms())
        st.adapting = bool(self.ctrl.adapting)
        self.status_pub.publish(st)

    def _diagnostics(self) -> None:
        level = DiagnosticStatus.ERROR if self.error else DiagnosticStatus.OK
        self.diag.publish(level, self.error or 'ok', {'step': self.ctrl.k,
                                                      'bad_inputs': self.bad_inputs})


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros adaptive_controller`)."""
    return run_node(AdaptiveController, argv)


if __name__ == '__main__':
    raise SystemExit(main())
