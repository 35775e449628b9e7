"""adaptive_controller: the adaptive law (or a baseline) between the state and the command.

Subscribes sensors/measured (the plant's signals after the sensor layer, which
plant_sim runs) and reference/state, publishes actuators/command and
controller/status. Invalid measured samples (dropouts) are replaced by the
last valid ones (:class:`ftc_ros.core.sensors.SensorHold`, counted in
ControllerStatus.held_samples), as the offline engines do. The step protocol
is :class:`driver.StepSync`'s (trigger: sensors/measured). Lockstep: computes
step k once it holds measured state k and reference k; a resent state k gets
the same command again. Realtime: computes
on every new plant state with reference k (the reference model runs half a
period ahead), or the newest reference when k's is not there (zero-order hold).

graph.interface ros2_control (realtime; :mod:`ftc_ros.nodes.ros2_control`):
subscribes ``joint_states`` (sensor_msgs/JointState, mapped by name onto
graph.joints; the system's joint interface gives the controller's state from
them) instead of plant/state, with the step from the header stamp
(graph.stamp_origin), and publishes its command as std_msgs/Float64MultiArray
on ``controller/commands`` (RELIABLE, depth 1; graph.joints order), the failure
injector's input; actuators/command and controller/status still go out for
the bag.
"""
from __future__ import annotations

from typing import Dict

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from ftc_msgs.msg import (ActuatorCommand, ControllerStatus, MeasuredState, PlantState,
                          ReferenceState)
from rclpy.node import Node

from ..core.sensors import SensorHold
from ..systems import system_of
from . import ros2_control as r2c
from .common import (Diagnostics, ReadyReporter, check_graph_scenario, control_qos,
                     create_timer, finite_vector, float_array, graph_parameters, reference_qos,
                     run_node, scenario_from_parameters)
from .checkpoint import Checkpointer, standby_or_resume, standby_subscription
from .driver import JUMP, READY, RESEND, WAIT, StepSync
from .intra import create_publisher
from .reference_model import realtime_window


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
        self.pub = create_publisher(self, ActuatorCommand, 'actuators/command', qos)
        self.status_pub = create_publisher(self, ControllerStatus, 'controller/status', qos)
        self.diag = Diagnostics(self)
        # realtime: references come up to W steps ahead (reference_model), kept by step
        ahead = realtime_window(self.g) if self.mode == 'realtime' else 0
        self.sync = StepSync(self.mode, ('state', 'reference'), trigger='state',
                             keep=20 + ahead)
        self.error = ''
        self.bad_inputs = 0
        self.interface = self.g['graph.interface']
        joints = check_graph_scenario(self.g, self.scn, f'<parameters of '
                                      f'{self.get_fully_qualified_name()}>')
        self.r2c = None
        self.waiting = None
        sensed = system.sensors(self.scn).sensed
        self.sensed = sensed
        self.hold = SensorHold(size[sensed]) if sensed else None
        self.ckpt = Checkpointer(self, self.g, self.scn.dt_ns, self._parts, self._restore,
                                 lambda: self.ctrl.k)
        #: resync: resumed, the first state's step is reached by resume_to; a standby
        #: (graph.standby) drops its input until it takes over
        self.standby, self.resync = standby_or_resume(self, self.ckpt, self.g, self._take_over)
        self.active = self.standby is None
        if self.interface == 'ros2_control':
            from sensor_msgs.msg import JointState
            from std_msgs.msg import Float64MultiArray
            self.r2c = system.joint_interface(self.scn)
            self.joint_map = r2c.JointMap(joints)
            self.clock = r2c.StampClock(self.scn.dt_ns, self.g['graph.stamp_origin'])
            self.window = ahead
            self.ref_newest = -1            # the newest reference step received
            self.ahead_limit = 10 * ahead + r2c.AHEAD_LIMIT
            self.Float64MultiArray = Float64MultiArray
            self.cmd_pub = create_publisher(self, Float64MultiArray, r2c.CONTROLLER_COMMANDS,
                                            r2c.command_qos())
            standby_subscription(self, self.standby, JointState, r2c.JOINT_STATES,
                                 self._joint_state, r2c.joint_state_sub_qos())
        else:
            standby_subscription(self, self.standby, MeasuredState, 'sensors/measured',
                                 self._state, qos)
        standby_subscription(self, self.standby, ReferenceState, 'reference/state',
                             self._reference, qos if not ahead else reference_qos(ahead),
                             keep=int(self.g['graph.reference_window']) + 10)
        create_timer(self, 1.0, self._diagnostics)
        if self.g['graph.wait_for_start']:
            self.ready = ReadyReporter(self, self.get_name(), standby=self.standby is not None)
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

    def _take_over(self) -> None:
        """Standby: the checkpoint is restored; from now on this is the controller."""
        self.active = True
        self.resync = True
        for msg in self.standby.kept('reference/state'):     # those published ahead
            self._reference(msg)

    def _reference(self, msg: ReferenceState) -> None:
        if not self.active or self.error:
            return
        vals = (finite_vector(msg.r, self.ref_sizes[0]), finite_vector(msg.y_m, self.ref_sizes[1]),
                finite_vector(msg.y_m_dot, self.ref_sizes[2]),
                finite_vector(msg.y_m_ddot, self.ref_sizes[3]))
        if any(v is None for v in vals):
            self._bad('reference/state', msg.step)
            return
        verdict, got = self.sync.offer('reference', msg.step, vals, self.ctrl.k)
        if self.r2c is not None and msg.step > self.ref_newest:
            self.ref_newest = msg.step
        if verdict == READY:
            self._compute(got)
        elif self.waiting is not None:
            # ros2_control: a joint state came before any reference (the plant's first, at
            # the start): computed now, else the plant would integrate its period with no
            # command at all
            k, state = self.waiting
            self.waiting = None
            verdict, got = self.sync.offer('state', k, state, self.ctrl.k)
            if verdict == READY:
                self._compute(got)

    def _state(self, msg: MeasuredState) -> None:
        if not self.active or self.error or msg.status != PlantState.STATUS_RUNNING:
            return
        verdict, got = self.sync.offer('state', msg.step, msg, self.ctrl.k)
        if verdict == JUMP and self.resync:
            # lockstep, resumed: the plant waits at a step past the checkpoint's
            self._resume_to(msg.step)
            verdict, got = self.sync.offer('state', msg.step, msg, self.ctrl.k)
        if verdict == RESEND:
            self.sync.answer_resend(msg.step, self.pub.publish)
        elif verdict == JUMP:
            self.error = f'plant/state jumped to step {msg.step}, expected {self.ctrl.k}'
            self.get_logger().error(self.error)
        elif verdict == READY:
            self._compute(got)

    def _joint_state(self, msg) -> None:
        """ros2_control: a joint state (no step counter: the step is its stamp's)."""
        if not self.active or self.error:
            return
        k_now = None
        if not self.clock.placed:       # graph.stamp_origin reference: the first state
            k_now = r2c.reference_now(self.sync.held['reference'], self.window)
        k = self.clock.step(r2c.stamp_ns(msg.header.stamp), k_now)
        if k is None:
            return
        if k > self.ref_newest + self.ahead_limit:
            why = r2c.stamp_problem(self.clock, k, self.ref_newest if self.ref_newest >= 0
                                    else None, self.window)
            if why:
                self.bad_inputs += 1
                self.get_logger().error(why, throttle_duration_sec=5.0)
                return
        verdict, got = self.sync.offer('state', k, msg, self.ctrl.k)
        if verdict == READY:
            self._compute(got)
        elif verdict == WAIT:
            self.waiting = (k, msg)     # no reference yet: computed when one comes

    def _compute(self, got: Dict[str, object]) -> None:
        """Step k of the role from plant state k and reference k (or the newest, realtime)."""
        msg, ref, k = got['state'], got['reference'], got['step']
        if self.r2c is not None:
            try:
                x, y, y_dot = self.r2c.controller_inputs(*self.joint_map.vectors(msg))
            except r2c.JointStateError as exc:
                self.bad_inputs += 1
                self.get_logger().warning(f'dropped a joint state: {exc}',
                                          throttle_duration_sec=1.0)
                return
            self._set_step(k)
        else:
            if self.mode == 'realtime':
                self._set_step(k)
            if self.hold is not None:
                self._hold(msg)
            x = finite_vector(msg.x, self.sizes[0])
            y = finite_vector(msg.y, self.sizes[1])
            y_dot = finite_vector(msg.y_dot, self.sizes[2])
            if x is None or y is None or y_dot is None:
                self._bad('sensors/measured', k)
                return
        self.resync = False
        v, e = self.ctrl.step(x, y, y_dot, *ref)
        if self.r2c is not None:        # the loop's message first
            self.cmd_pub.publish(r2c.command_message(v, self.Float64MultiArray))
        cmd = ActuatorCommand()
        cmd.header = msg.header
        cmd.step = k
        cmd.names = self.names
        cmd.effort = float_array(np.asarray(v, dtype=float))
        self.pub.publish(cmd)
        self.sync.sent(k, cmd)
        st = ControllerStatus()
        st.header = msg.header
        st.step = k
        st.controller = self.ctrl.kind
        st.e = float_array(np.asarray(e, dtype=float))
        st.e_norm = float(np.linalg.norm(e))
        st.estimate_names = list(self.ctrl.estimate_names)
        st.estimate_norms = float_array(self.ctrl.estimate_norms())
        st.adapting = bool(self.ctrl.adapting)
        if self.hold is not None:
            st.held_samples = self.hold.held
        self.status_pub.publish(st)
        self.ckpt.maybe()

    def _set_step(self, k: int) -> None:
        if self.resync:
            self._resume_to(k)
        else:
            self.ctrl.set_step(k)

    def _resume_to(self, k: int) -> None:
        """Resumed: step k of the plant follows the checkpoint's; the gap is re-synchronised.

        The role's ``resume_to`` (filters over the gap, estimates kept: no measurement
        came while this node was down), or its elapsed-time ``set_step`` for a system
        without one.
        """
        self.resync = False
        gap = k - self.ctrl.k
        getattr(self.ctrl, 'resume_to', self.ctrl.set_step)(k)
        self.get_logger().info(f'resumed at step {k}: {gap} steps after the checkpoint')

    def _parts(self):
        parts = {'controller': self.ctrl.get_state()}
        if self.hold is not None:
            parts['hold'] = self.hold.get_state()
        return parts

    def _restore(self, parts) -> None:
        self.ctrl.set_state(parts['controller'])
        if self.hold is not None:
            self.hold.set_state(parts['hold'])

    def on_shutdown(self) -> None:
        """A clean exit: the last checkpoint (none from a standby that never took over)."""
        if self.active:
            self.ckpt.final()

    def _hold(self, msg: MeasuredState) -> None:
        """Replace the invalid samples of the sensed field by the last valid ones (in place)."""
        z = np.array(getattr(msg, self.sensed), dtype=float)
        valid = np.asarray(msg.valid, dtype=bool)
        if z.shape != valid.shape or z.shape[0] != self.hold.last.shape[0]:
            return                  # a wrong length: refused by the finite check next
        self.hold.apply(z, valid)           # also keeps the last valid values up to date
        if not valid.all():
            setattr(msg, self.sensed, float_array(z))

    def _diagnostics(self) -> None:
        if not self.active:
            return
        level = DiagnosticStatus.ERROR if self.error else DiagnosticStatus.OK
        self.diag.publish(level, self.error or 'ok', {'step': self.ctrl.k,
                                                      'bad_inputs': self.bad_inputs})


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros adaptive_controller`)."""
    return run_node(AdaptiveController, argv)


if __name__ == '__main__':
    raise SystemExit(main())
