"""plant_sim: integrates the plant; publishes plant/state, sensors/measured and /clock.

The sensor layer (:class:`ftc_ros.core.sensors.SensorLayer`, the scenario's
``sensor_faults``) runs here, on the true state of each step: ``plant/state``
carries the truth, ``sensors/measured`` what the controller reads (published
first: it is the loop's message). Sensor faults injected through the failure
injector's ``~/inject`` come on ``sensors/requests`` and take effect at their
step, or at the next step the layer has not measured yet when that one has
passed; each activation and expiry goes out on ``failures/events`` (target
sensor; event ids count per target).

Lockstep: publishes state k, waits for actuators/applied with step k, then
integrates one period with it (resending state k after graph.resend_timeout).
Realtime: a wall-clock timer at dt integrates with the latest applied input
(zero-order hold); a watchdog holds the input (or goes to a safe value) when
the latest applied input is older than watchdog.timeout.

graph.interface ros2_control (realtime; :mod:`ftc_ros.nodes.ros2_control`): the
plant is a robot as ros2_control presents one: it publishes ``joint_states``
(sensor_msgs/JointState, graph.joints, effort = the input of the last period)
and the object's ``object/pose`` and ``object/twist``, and takes the efforts as
std_msgs/Float64MultiArray on ``effort_controller/commands`` (graph.joints order).
For the bag it still publishes ``plant/state``, and ``actuators/applied``: the
input it integrated over each step.
"""
from __future__ import annotations

import json
from typing import Dict, List, Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from ftc_msgs.msg import ActuatorCommand, FailureEvent, MeasuredState, PlantState
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from ..core.codes import MODE_NAMES, SOURCE_EXPIRED, SOURCE_NAMES, TARGET_SENSOR
from ..core.rng import Bernoulli
from ..core.sensors import SensorSpec
from ..core.system import PLANT_OK
from ..core.timebase import steps_for
from ..params import ParamsError
from ..systems import system_of
from . import ros2_control as r2c
from .common import (Diagnostics, StartGate, check_graph_scenario, control_qos, create_timer,
                     events_qos, finite_vector, float_array, graph_parameters, loop_timer,
                     run_node, scenario_from_parameters, stamp_from_ns, wall)
from .checkpoint import Checkpointer
from .driver import READY, StepSync
from .intra import create_publisher, create_subscription


def message_class(msgtype: str):
    """The message class of ``'pkg/msg/Name'``."""
    import importlib
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


class R2CPlant:
    """The plant's ros2_control side: joint_states out, the applied inputs for the bag."""

    def __init__(self, node: 'PlantSim', joints):
        from sensor_msgs.msg import JointState
        self.node = node
        self.iface = node.system.joint_interface(node.scn)
        self.joints = list(joints)
        self.JointState = JointState
        self.js_pub = create_publisher(node, JointState, r2c.JOINT_STATES, r2c.joint_state_qos())
        # the input integrated over each step, for the bag and the report (the command
        # topic has no step counter)
        self.applied_pub = create_publisher(node, ActuatorCommand, 'actuators/applied',
                                            control_qos(node.mode))
        self.effort = np.zeros(node.N)

    def publish_joints(self, stamp) -> None:
        """joint_states of the current step (effort: the input of the period before)."""
        q, dq = self.iface.plant_joints(self.node.plant)
        self.js_pub.publish(r2c.joint_state_message(self.joints, q, dq, self.effort, stamp,
                                                    self.JointState))

    def applied(self, k: int, u: np.ndarray) -> None:
        """The plant integrates step k with u: record it on actuators/applied."""
        out = ActuatorCommand()
        out.header.stamp = stamp_from_ns(k * self.node.dt_ns)
        out.step = k
        out.names = self.node.names
        out.effort = float_array(u)
        self.applied_pub.publish(out)
        self.effort = u


class PlantSim(Node):
    """Plant simulation node (publishes plant/state, /clock)."""

    def __init__(self):
        super().__init__('plant_sim')
        self.scn = scenario_from_parameters(self)
        self.g = graph_parameters(self)
        self.system = system_of(self.scn)
        self.system.warm_up(self.scn, ('plant', 'sensors'))
        self.mode = self.g['graph.mode']
        self.plant = self.system.plant(self.scn)
        self.names = list(self.scn.actuator_names)
        self.N = len(self.names)
        self.dt_ns = self.scn.dt_ns
        self.K = steps_for(self.scn.duration, self.dt_ns)
        qos = control_qos(self.mode)
        self.interface = self.g['graph.interface']
        joints = check_graph_scenario(self.g, self.scn, f'<parameters of '
                                      f'{self.get_fully_qualified_name()}>')
        self.sensors = self.system.sensors(self.scn)
        self.sensor_ids = {e: e + 1 for e in range(self.sensors.n_ev)}
        if self.g['graph.resume']:
            raise ParamsError(f'<parameters of {self.get_fully_qualified_name()}>',
                              'graph.resume', "false for plant_sim: the plant is the run's "
                              'clock and holds the true state, so a run whose plant died is '
                              'started again (its checkpoints stay in the bag)', True)
        self.ckpt = Checkpointer(self, self.g, self.dt_ns, lambda: {
            'plant': self.plant.get_state(), 'sensors': self.sensors.get_state(),
            'plant_sim': {'sensor_ids': dict(self.sensor_ids)}}, None, lambda: self.plant.k)
        self._meas: Optional[MeasuredState] = None
        self.meas_pub = create_publisher(self, MeasuredState, 'sensors/measured', qos)
        self.pub = create_publisher(self, PlantState, 'plant/state', qos)
        self.clock_pub = create_publisher(self, Clock, '/clock', 10)
        self.event_pub = create_publisher(self, FailureEvent, 'failures/events', events_qos())
        self.diag = Diagnostics(self)
        viewer_topics = list(self.system.viewer_topics(self.scn))
        self.r2c = None
        if self.interface == 'ros2_control':
            self.r2c = R2CPlant(self, joints)
            # joint_states is the robot's own topic now (with efforts, graph.joints names)
            viewer_topics = [vt for vt in viewer_topics if vt.topic != r2c.JOINT_STATES] + \
                list(self.r2c.iface.topics)
        # the system's extra topics for viewers (RViz, Foxglove), e.g. joint states
        self.viewers = [(create_publisher(self, message_class(vt.msgtype), vt.topic, 10), vt.build)
                        for vt in viewer_topics]
        if self.r2c is None:
            self.sub = create_subscription(self, ActuatorCommand, 'actuators/applied',
                                           self._applied, qos)
            # sensor faults from ~/inject (under ros2_control the controller reads
            # joint_states: the injector refuses them there)
            create_subscription(self, FailureEvent, 'sensors/requests', self._sensor_request,
                                events_qos())
        else:
            self.sub = create_subscription(self, Float64MultiArray, r2c.COMMANDS,
                                           self._commands, r2c.command_qos())
        self.finished = False
        self.status = PlantState.STATUS_RUNNING
        self.status_text = ''
        self.last_pub_wall = 0.0
        self.resends = 0
        self.u = np.zeros(self.N)
        self.u_wall = None
        self.watchdog_on = False
        self.pub_wall: Dict[int, float] = {}
        self.latency: List[float] = []
        self.missed = 0
        self.missed_flags: List[bool] = []
        self.lag = 0            # realtime: periods the plant's time lags the wall clock
        self.skipped = 0
        self.applied_for: Optional[int] = None
        self.watchdog_events: List[dict] = []
        self.bad_inputs = 0
        # graph.state_drop (realtime only; refused in lockstep by graph_parameters)
        self.drop = Bernoulli(self.g['graph.state_drop'], self.g['graph.seed'],
                              'graph.state_drop') if self.g['graph.state_drop'] > 0 else None
        self.dropped = 0
        # realtime: a late applied input is still the newest the plant has (zero-order hold)
        self.sync = StepSync(self.mode, ('applied',), trigger='applied', late='take')
        self.gate = StartGate(self, self.g['graph.wait_for_start'], self._start)
        if not self.g['graph.wait_for_start']:
            self.gate.start_soon(self)
        self.get_logger().info(f'{self.scn.name}: {self.mode} plant, dt = {self.scn.dt:g} s, '
                               f'{self.K} steps')

    # -- common -----------------------------------------------------------------------------
    def _measure(self, k: int, x, y, y_dot, stamp) -> MeasuredState:
        """sensors/measured of step k.

        The sensor layer steps once per step: a resend or the final state reuses the message.
        """
        meas = self._meas
        if meas is not None and meas.step == k:
            meas.status = self.status
            return meas
        xm, ym, ydm = self.sensors.step(x, y, y_dot)
        meas = MeasuredState()
        meas.header.stamp = stamp
        meas.step = k
        meas.x = float_array(xm)
        meas.y = float_array(ym)
        meas.y_dot = float_array(ydm)
        meas.sensed = self.sensors.sensed
        meas.valid = [bool(b) for b in self.sensors.valid]
        meas.status = self.status
        self._meas = meas
        for code in self.sensors.fired_events():
            self._sensor_event(code, k)
        return meas

    def _sensor_request(self, ev: FailureEvent) -> None:
        """A sensor fault the injector accepted: due at its step, or at the next one measured."""
        layer = self.sensors
        if not hasattr(layer, 'schedule'):
            return
        start = max(float(ev.start_time), layer.k * self.dt_ns / 1e9)   # layer.k: not measured
        e = layer.schedule(SensorSpec(int(ev.index), int(ev.mode), float(ev.value), start,
                                      float(ev.duration), int(ev.source), float(ev.value2),
                                      int(ev.inner_mode), float(ev.period), float(ev.duty),
                                      bool(ev.random), int(ev.seed)))
        self.sensor_ids[e] = int(ev.event_id) or e + 1

    def _sensor_event(self, code: int, k: int) -> None:
        """failures/events for a sensor event that took effect (or ended) at step k."""
        layer = self.sensors
        e = code if code >= 0 else -code - 1
        spec = layer.specs[e]
        ev = FailureEvent()
        ev.header.stamp = stamp_from_ns(k * self.dt_ns)
        ev.event_id = self.sensor_ids.get(e, e + 1)
        ev.target = TARGET_SENSOR
        ev.sensor = layer.names[spec.signal]
        ev.index = int(spec.signal)
        ev.mode = int(spec.mode) if code >= 0 else 0
        ev.inner_mode = int(spec.inner) if code >= 0 else 0
        ev.value = float(spec.value)
        ev.applied_value = float(spec.value) if code >= 0 else 0.0
        ev.value2 = float(spec.value2)
        ev.period = float(spec.period)
        ev.duty = float(spec.duty)
        ev.random = bool(spec.random)
        ev.seed = int(spec.seed or layer.seed)
        ev.start_time = k * self.dt_ns / 1e9
        ev.duration = float(spec.duration)
        ev.source = int(spec.source) if code >= 0 else SOURCE_EXPIRED
        ev.step = k
        what = MODE_NAMES[ev.mode] + (f' {MODE_NAMES[spec.inner]}' if spec.inner and code >= 0
                                      else '')
        ev.message = (f'sensor {ev.sensor} {what} {spec.value:g} at t = {ev.start_time:g} s '
                      f'({SOURCE_NAMES[ev.source]})')
        self.event_pub.publish(ev)
        self.get_logger().info(ev.message)

    def _publish_state(self) -> None:
        k = self.plant.k
        x, y, y_dot = self.plant.state()
        msg = PlantState()
        t_ns = k * self.dt_ns
        msg.header.stamp = stamp_from_ns(t_ns)
        msg.step = k
        msg.x = float_array(x)
        msg.y = float_array(y)
        msg.y_dot = float_array(y_dot)
        msg.status = self.status
        meas = self._measure(k, x, y, y_dot, msg.header.stamp)
        if self.drop is not None and self.status == PlantState.STATUS_RUNNING and \
                self.drop.happens(k):
            self.dropped += 1           # graph.state_drop: lost in transport, for everyone
        else:
            if self.r2c is not None:    # the loop's state message first
                self.r2c.publish_joints(msg.header.stamp)
            self.meas_pub.publish(meas)
            self.pub.publish(msg)
        self.last_pub_wall = wall()
        self.pub_wall[k] = self.last_pub_wall
        if self.mode == 'lockstep' or k % 10 == 0:
            self.clock_pub.publish(Clock(clock=msg.header.stamp))
        for pub, build in self.viewers:
            pub.publish(build(self.plant, y, msg.header.stamp))

    def _finish(self, status: int, text: str) -> None:
        self.status = status
        self.status_text = text
        self._publish_state()
        level = DiagnosticStatus.OK if status == PlantState.STATUS_FINISHED else \
            DiagnosticStatus.ERROR
        self.diag.publish(level, text, {'step': self.plant.k, 'status': status})
        self.get_logger().info(f'run ended at step {self.plant.k}: {text}')
        self.finished = True

    def _advance(self, u: np.ndarray) -> None:
        st = self.plant.step(u)
        self.ckpt.maybe()
        if st != PLANT_OK:
            self._finish(PlantState.STATUS_DIVERGED, self.plant.status_text(st))
            return
        if self.plant.k >= self.K:
            self._finish(PlantState.STATUS_FINISHED, 'duration reached')
            return
        self._publish_state()

    def _start(self) -> None:
        self.get_logger().info('start')
        if self.mode == 'lockstep':
            self._publish_state()
            self.timer = create_timer(self, min(0.1, self.g['graph.resend_timeout']), self._resend)
        else:
            self.t_start = wall()
            self._publish_state()
            self.timer = loop_timer(self, self.scn.dt, self._tick)
        self.diag_timer = create_timer(self, 1.0, self._diagnostics)

    def _diagnostics(self) -> None:
        vals = {'step': self.plant.k, 'status': self.status, 'mode': self.mode,
                'bad_inputs': self.bad_inputs}
        if self.mode == 'realtime':
            vals.update({'missed': self.missed, 'skipped': self.skipped,
                         'watchdog': self.watchdog_on,
                         'states_dropped': self.dropped})
        level = DiagnosticStatus.WARN if self.watchdog_on else DiagnosticStatus.OK
        self.diag.publish(level, 'watchdog engaged' if self.watchdog_on else 'running', vals)

    # -- lockstep ---------------------------------------------------------------------------
    def _resend(self) -> None:
        if self.finished or not self.gate.started:
            return
        if wall() - self.last_pub_wall >= self.g['graph.resend_timeout']:
            self.resends += 1
            if self.resends > self.g['graph.max_resends']:
                self._finish(PlantState.STATUS_ERROR,
                             f'no applied input for step {self.plant.k} after '
                             f'{self.resends - 1} resends')
                return
            self._publish_state()

    def _applied(self, msg: ActuatorCommand) -> None:
        if self.finished or not self.gate.started:
            return
        verdict, _ = self.sync.offer('applied', msg.step, None, self.plant.k)
        if verdict != READY:
            return          # lockstep: the answer to a resend, or a step not ours
        u = finite_vector(msg.effort, self.N)
        if self.mode == 'lockstep':
            if u is None:
                self._finish(PlantState.STATUS_ERROR,
                             f'bad actuators/applied for step {msg.step}: expected {self.N} '
                             f'finite values, found {list(msg.effort)}')
                return
            self.resends = 0
            self._advance(u)
            return
        if u is None:
            self.bad_inputs += 1
            self.get_logger().warning(f'dropped actuators/applied with a wrong length or a '
                                   f'non-finite entry (step {msg.step})',
                                   throttle_duration_sec=1.0)
            return
        self._take_input(u, msg.step)

    def _take_input(self, u: np.ndarray, k: int) -> None:
        """Realtime: hold input ``u``, the answer to state ``k`` (latency, watchdog reset)."""
        now = wall()
        self.u = u
        self.u_wall = now
        if k in self.pub_wall:
            self.latency.append(now - self.pub_wall[k])
            self.applied_for = max(self.applied_for or 0, k)
        if self.watchdog_on:
            self.watchdog_on = False
            self._watchdog_event(False)

    def _commands(self, msg) -> None:
        """ros2_control: effort commands (Float64MultiArray, graph.joints order); no step."""
        if self.finished or not self.gate.started:
            return
        u = finite_vector(msg.data, self.N)
        if u is None:
            self.bad_inputs += 1
            self.get_logger().warning(f'dropped {r2c.COMMANDS} with a wrong length or a '
                                      f'non-finite entry (expected {self.N} values in the '
                                      f'order of graph.joints)', throttle_duration_sec=1.0)
            return
        self._take_input(u, self.plant.k)   # no step in the message: the newest state's

    # -- realtime ---------------------------------------------------------------------------
    def _watchdog_event(self, on: bool) -> None:
        t = self.plant.k * self.dt_ns / 1e9
        text = (f'plant watchdog: applied input older than {self.g["watchdog.timeout"]} s, '
                f'{self.g["watchdog.action"]}' if on else 'plant watchdog: input back')
        self.watchdog_events.append({'t': t, 'step': self.plant.k, 'message': text,
                                     'engaged': on})
        ev = FailureEvent()
        ev.header.stamp = stamp_from_ns(self.plant.k * self.dt_ns)
        ev.actuator = '*'
        ev.mode = FailureEvent.MODE_LOCK_IN_PLACE if on else FailureEvent.MODE_HEALTHY
        ev.start_time = t
        ev.source = FailureEvent.SOURCE_WATCHDOG
        ev.message = text
        self.event_pub.publish(ev)
        self.get_logger().warning(text)

    def _tick(self) -> None:
        if self.finished:
            return
        k = self.plant.k
        # a period is missed when its tick comes without the applied input of its step, or
        # when the tick does not come at all: the timer skips periods it is too late for
        # (the plant's time then lags the wall clock; each period of lag counts once)
        lag = int((wall() - self.t_start) / self.scn.dt) - (k + 1)
        if lag > self.lag:
            self.skipped += lag - self.lag
            self.missed += lag - self.lag
            self.missed_flags.extend([True] * (lag - self.lag))
            self.lag = lag
        late = self.applied_for is None or self.applied_for < k
        self.missed += int(late)
        self.missed_flags.append(late)
        self.pub_wall.pop(k - 50, None)
        u = self.u
        if self.u_wall is None or wall() - self.u_wall > self.g['watchdog.timeout']:
            if not self.watchdog_on and (self.u_wall is not None or k > 50):
                self.watchdog_on = True
                self._watchdog_event(True)
            if self.watchdog_on and self.g['watchdog.action'] == 'safe':
                u = np.full(self.N, self.g['watchdog.safe_value'])
        if self.r2c is not None:
            self.r2c.applied(k, u)
        self._advance(u)

    def on_shutdown(self) -> None:
        """The last checkpoint; write realtime timing data for the report."""
        self.ckpt.final()
        path = self.g['graph.timing_file']
        if path and self.mode == 'realtime':
            lat = np.asarray(self.latency)
            data = {'steps': self.plant.k, 'missed': self.missed_flags,
                    'missed_count': self.missed, 'latency_s': lat.tolist(),
                    'watchdog': self.watchdog_events, 'bad_inputs': self.bad_inputs,
                    'state_drop': self.g['graph.state_drop'], 'states_dropped': self.dropped,
                    'skipped_periods': self.skipped}
            with open(path, 'w') as fh:
                json.dump(data, fh)

    def linger(self, executor) -> None:
        """After the end, keep serving briefly so late subscribers get the final state."""
        t0 = wall()
        while wall() - t0 < 0.3:
            executor.spin_once(timeout_sec=0.05)


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros plant_sim`)."""
    return run_node(PlantSim, argv)


if __name__ == '__main__':
    raise SystemExit(main())
