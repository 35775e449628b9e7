"""failure_injector: the actuator layer between controller and plant.

Subscribes actuators/command (v), publishes actuators/applied (u), every mode
change on failures/events and the current failure set on failures/state
(transient local). Failures come from the scenario's schedule and from the
services ``~/inject``, ``~/clear`` and ``~/list``. A request that names an
unknown actuator or mode, a field outside its domain
(:func:`ftc_ros.core.faults.check_fault`: non-finite values, a loss-of-effectiveness
factor outside (0, 1), tau or a rate limit <= 0, a duty outside (0, 1], nested
intermittent, ...), or a failure set the controller cannot face (the system's
pattern checker: its paper's assumptions) is refused unless ``force``:
nothing changes and no event is recorded.

Exposure: ``~/inject`` and ``~/clear`` change the running plant, so in a discovery
set-up that reaches beyond this host (:func:`ftc_ros.nodes.common.exposure`:
ROS_AUTOMATIC_DISCOVERY_RANGE SUBNET or SYSTEM_DEFAULT, a ROS_STATIC_PEERS, a Fast
DDS profile) they are served only with ``graph.allow_remote_inject:=true``; the node
logs a warning either way (exposed, or not served and how to serve them). ``~/list``
is always served.

Sensor faults (``target`` TARGET_SENSOR, ``sensor`` the measured signal's name)
are checked the same way (plus: a permanent stuck / dropout / garbage on a
signal the law feeds back, or a scale <= 0, needs ``force``) and forwarded to
plant_sim, whose sensor layer applies them, on ``sensors/requests`` (a
FailureEvent each, reliable, in order). ``now`` means the next step the plant
has not measured yet (the injector's next command step + 1); plant_sim
publishes the event on failures/events when it takes effect.

graph.interface ros2_control (realtime; :mod:`ftc_ros.nodes.ros2_control`): the
commands come as std_msgs/Float64MultiArray on ``controller/commands`` and the
applied inputs go out as the same type on ``effort_controller/commands`` (a
forward command controller's input; RELIABLE, depth 1), both in graph.joints
order. Those carry no step: the layer's step (the schedule's clock) is that of
the newest ``joint_states`` stamp (graph.stamp_origin, as the controller's), so
failures happen at the plant's time, which may lag the wall clock. The
watchdog works as in the ftc interface.
"""
from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from ftc_msgs.msg import ActuatorCommand, FailureEvent, FailureState
from ftc_msgs.srv import ClearFailures, InjectFailure, ListActuators
from rclpy.node import Node

from ..core.actuators import (HEALTHY, LOSS_OF_EFFECTIVENESS, MODE_NAMES, SOURCE_EXPIRED,
                              SOURCE_NAMES,
                              SOURCE_SERVICE, SOURCE_WATCHDOG, FailureSpec)
from ..core.codes import INTERMITTENT, TARGET_ACTUATOR, TARGET_SENSOR
from ..core.faults import FaultError, check_fault, sensor_assumption_problem
from ..systems import system_of
from . import interrupt
from . import ros2_control as r2c
from .common import (Diagnostics, ReadyReporter, StartGate, check_graph_scenario, control_qos,
                     create_timer, events_qos, exposure, finite_vector, float_array,
                     graph_parameters, latched_qos, loop_timer, run_node,
                     scenario_from_parameters, stamp_from_ns, wall)
from .checkpoint import Checkpointer, standby_or_resume, standby_subscription
from .driver import JUMP, READY, RESEND, StepSync
from .intra import create_publisher

MODE_HELP = ', '.join(f'{i} ({n})' for i, n in enumerate(MODE_NAMES))

#: engaged, the watchdog sends the held input this many times per watchdog.timeout (at most
#: once a step)
WATCHDOG_CHECKS = 5


def watchdog_period(dt: float, timeout: float) -> float:
    """Realtime: seconds between the engaged watchdog's held inputs, max(dt, timeout / 5).

    While commands come the watchdog does not look at all: each command moves its next
    look to ``watchdog.timeout`` after it (a deadline, :meth:`FailureInjector._apply`),
    so the process is not woken for it, and a trip comes when the timeout runs out.
    Once engaged it looks, and sends the held input, at this period, well inside the
    plant's own watchdog.timeout.
    """
    return max(float(dt), float(timeout) / WATCHDOG_CHECKS)


class FailureInjector(Node):
    """Actuator layer node: commands in, applied inputs out, failures by schedule or service."""

    def __init__(self):
        super().__init__('failure_injector')
        self.scn = scenario_from_parameters(self)
        self.g = graph_parameters(self)
        system = system_of(self.scn)
        system.warm_up(self.scn, ('actuators',))
        self.mode = self.g['graph.mode']
        self.layer = system.actuators(self.scn)
        self.check = system.pattern_checker(self.scn)
        self.N = self.layer.N
        self.dt_ns = self.scn.dt_ns
        sensors = system.sensors(self.scn)
        self.sensor_names = list(sensors.names)
        self.next_sensor_id = sensors.n_ev + 1      # the plant numbers them so
        self.event_ids = {}
        self.next_event_id = 1
        self.ckpt = Checkpointer(self, self.g, self.dt_ns, self._parts, self._restore,
                                 lambda: self.layer.k)
        #: resync: resumed, the first command's step is taken as it comes; a standby
        #: (graph.standby) drops its input, serves nothing, until it takes over
        self.standby, self.resync = standby_or_resume(self, self.ckpt, self.g, self._take_over)
        self.active = self.standby is None
        qos = control_qos(self.mode)
        self.interface = self.g['graph.interface']
        check_graph_scenario(self.g, self.scn, f'<parameters of '
                             f'{self.get_fully_qualified_name()}>')
        self.r2c = self.interface == 'ros2_control'
        if self.r2c:
            from std_msgs.msg import Float64MultiArray
            self.Float64MultiArray = Float64MultiArray
            self.pub = create_publisher(self, Float64MultiArray, r2c.COMMANDS, r2c.command_qos())
        else:
            self.pub = create_publisher(self, ActuatorCommand, 'actuators/applied', qos)
        self.event_pub = create_publisher(self, FailureEvent, 'failures/events', events_qos())
        self.sensor_pub = create_publisher(self, FailureEvent, 'sensors/requests', events_qos())
        self.state_pub = create_publisher(self, FailureState, 'failures/state', latched_qos())
        self.diag = Diagnostics(self)
        self.t_start = wall()
        if self.r2c:
            # the plant's time, for the schedule (the commands carry no step)
            self.clock = r2c.StampClock(self.dt_ns, self.g['graph.stamp_origin'])
            self.k_state = 0
        if self.r2c:
            from sensor_msgs.msg import JointState
            self.sub = standby_subscription(self, self.standby, Float64MultiArray,
                                            r2c.CONTROLLER_COMMANDS, self._command_array,
                                            r2c.command_qos())
            standby_subscription(self, self.standby, JointState, r2c.JOINT_STATES,
                                 self._joint_state, r2c.joint_state_sub_qos())
        else:
            self.sub = standby_subscription(self, self.standby, ActuatorCommand,
                                            'actuators/command', self._command, qos)
        # ~/inject and ~/clear change the running plant: in a discovery set-up that reaches
        # beyond this host (common.exposure) only with graph.allow_remote_inject
        wider, self.exposure = exposure()
        self.wider = wider
        self.serves_inject = not wider or bool(self.g['graph.allow_remote_inject'])
        if self.standby is None:
            self._serve()
        self.sync = StepSync(self.mode, ('command',), trigger='command')
        self.last_cmd_wall = None
        self.watchdog_on = False
        self.watchdog_timer = None      # realtime: a loop timer whose deadline commands move
        self.bad_inputs = 0
        self.error = ''
        if self.standby is None:
            self.gate = StartGate(self, self.g['graph.wait_for_start'], self._start)
            self._publish_failure_state()
        elif self.g['graph.wait_for_start']:
            self.ready = ReadyReporter(self, self.get_name(), standby=True)
        # the first log call costs tens of ms (rosout set-up): pay it now, not at a failure
        self.get_logger().info(f'{self.scn.name}: {self.N} actuators, {self.layer.n_ev} '
                               f'scheduled failures, {self.mode}'
                               f'{" (standby)" if self.standby is not None else ""}')
        self._log_exposure()
        if self.standby is None and not self.g['graph.wait_for_start']:
            self.gate.start_now()
        elif self.standby is None and self.resync:
            self.gate.start_soon(self)      # resumed: the run has started long ago

    def _serve(self) -> None:
        """The services (~/inject and ~/clear only where exposure allows them)."""
        def srv(srv_type, name, callback):
            self.create_service(srv_type, name, interrupt.guard(self.context, callback, 'service'))
        if self.serves_inject:
            srv(InjectFailure, '~/inject', self._inject)
            srv(ClearFailures, '~/clear', self._clear)
        srv(ListActuators, '~/list', self._list)

    def _take_over(self) -> None:
        """Standby: the checkpoint is restored; from now on this is the injector."""
        self.active = True
        self.resync = True
        self._serve()
        self._publish_failure_state()
        self._start()

    def _log_exposure(self) -> None:
        """One line on who can reach ~/inject; a warning when discovery goes beyond this host."""
        if not self.wider:
            self.get_logger().info(f'~/inject and ~/clear served on this host only '
                                   f'({self.exposure})')
            return
        if self.serves_inject:
            self.get_logger().warning(
                f'~/inject and ~/clear are exposed beyond this host: {self.exposure} '
                f'(graph.allow_remote_inject is true: whoever reaches this ROS_DOMAIN_ID can '
                f'change the plant)')
        else:
            self.get_logger().warning(
                f'~/inject and ~/clear are NOT served: discovery reaches beyond this host '
                f'({self.exposure}); to serve them set graph.allow_remote_inject:=true '
                f'(ftc-ros run --set graph.allow_remote_inject=true), or keep discovery on this '
                f'host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, no ROS_STATIC_PEERS, no Fast '
                f'DDS profile)')

    def _start(self) -> None:
        self.t_start = wall()
        create_timer(self, 1.0, self._diagnostics)
        if self.mode == 'realtime':
            self.watchdog_timer = loop_timer(
                self, watchdog_period(self.scn.dt, self.g['watchdog.timeout']), self._watchdog)

    # -- per step -----------------------------------------------------------------------------
    def _command(self, msg: ActuatorCommand) -> None:
        if not self.active or self.error:
            return
        verdict, _ = self.sync.offer('command', msg.step, msg, self.layer.k)
        if verdict == JUMP and self.resync:
            # lockstep, resumed: the controller is at a step past the checkpoint's
            verdict, _ = self.sync.offer('command', msg.step, msg, msg.step)
        if verdict == RESEND:
            self.sync.answer_resend(msg.step, self.pub.publish)     # same answer, no new step
            return
        if verdict == JUMP:
            self.error = (f'actuators/command jumped to step {msg.step}, expected '
                          f'{self.layer.k}')
            self.get_logger().error(self.error)
            return
        if verdict != READY:
            return
        v = finite_vector(msg.effort, self.N)
        if v is None:
            if self.mode == 'lockstep':
                self.error = (f'bad actuators/command for step {msg.step}: expected {self.N} '
                              f'finite values, found {list(msg.effort)}')
                self.get_logger().error(self.error)
                self.diag.publish(DiagnosticStatus.ERROR, self.error)
            else:
                self.bad_inputs += 1
                self.get_logger().warning('dropped actuators/command with a wrong length or a '
                                       'non-finite entry', throttle_duration_sec=1.0)
            return
        self._apply(v, msg.step, lambda u: self._publish_applied(msg, u))

    def _apply(self, v: np.ndarray, k: int, publish) -> None:
        """Command ``v`` of step ``k``: watchdog reset, the layer step, ``publish(u)``, events."""
        self.last_cmd_wall = wall()
        if self.watchdog_timer is not None:     # the next look: when this command is too old
            self.watchdog_timer.next = self.last_cmd_wall + self.g['watchdog.timeout']
        if self.watchdog_on:
            self.watchdog_on = False
            self._watchdog_event(False)
        if self.resync:
            self.resync = False
            self.get_logger().info(f'resumed at step {k}: {k - self.layer.k} steps after the '
                                   f'checkpoint')
        self.layer.k = k
        u = self.layer.step(v)
        publish(u)
        fired = self.layer.fired_events()
        if fired:
            for code in fired:
                self._publish_event(code, k)
            self._publish_failure_state()
        self.ckpt.maybe()

    def _joint_state(self, msg) -> None:
        """ros2_control: the newest joint state's step is the layer's time."""
        k_now = None if self.clock.placed else int((wall() - self.t_start) / self.scn.dt)
        k = self.clock.step(r2c.stamp_ns(msg.header.stamp), k_now)
        if k is not None and k > self.k_state:
            self.k_state = k

    def _command_array(self, msg) -> None:
        """ros2_control: a command without a step; its step is the newest joint state's."""
        if not self.active or self.error:
            return
        v = finite_vector(msg.data, self.N)
        if v is None:
            self.bad_inputs += 1
            self.get_logger().warning(f'dropped {r2c.CONTROLLER_COMMANDS} with a wrong length or '
                                      f'a non-finite entry (expected {self.N} values in the '
                                      f'order of graph.joints)', throttle_duration_sec=1.0)
            return
        self._apply(v, max(self.layer.k, self.k_state),
                    lambda u: self.pub.publish(r2c.command_message(u, self.Float64MultiArray)))

    def _publish_applied(self, cmd: ActuatorCommand, u: np.ndarray) -> None:
        out = ActuatorCommand()
        out.header = cmd.header
        out.step = cmd.step
        out.names = list(self.layer.names)
        out.effort = float_array(u)
        self.pub.publish(out)
        self.sync.sent(cmd.step, out)

    def _publish_event(self, code: int, step: int) -> None:
        e = code if code >= 0 else -code - 1
        spec = self.layer.specs[e]
        j = spec.actuator
        ev = FailureEvent()
        ev.header.stamp = stamp_from_ns(step * self.dt_ns)
        ev.event_id = self.event_ids.setdefault(e, 0) or self._new_id(e)
        ev.actuator = self.layer.names[j]
        ev.index = j
        ev.mode = int(spec.mode) if code >= 0 else HEALTHY
        ev.value = float(spec.value)
        ev.applied_value = float(self.layer.ubar[j] if self.layer.mode[j] != HEALTHY and
                                 self.layer.mode[j] != LOSS_OF_EFFECTIVENESS
                                 else self.layer.eff[j])
        ev.start_time = step * self.dt_ns / 1e9
        ev.duration = float(spec.duration)
        ev.source = int(spec.source) if code >= 0 else SOURCE_EXPIRED
        ev.step = step
        if code >= 0 and spec.mode == INTERMITTENT:
            ev.inner_mode = int(spec.inner)
            ev.period = float(spec.period)
            ev.duty = float(spec.duty)
            ev.random = bool(spec.random)
            ev.seed = int(spec.seed)
        src = SOURCE_NAMES[ev.source]
        inner = f' {MODE_NAMES[ev.inner_mode]}' if ev.inner_mode else ''
        ev.message = (f'{ev.actuator} {MODE_NAMES[ev.mode]}{inner} {spec.value:g} at '
                      f't = {ev.start_time:g} s ({src})')
        self.event_pub.publish(ev)
        self.get_logger().info(ev.message)

    def _parts(self):
        return {'actuators': self.layer.get_state(),
                'injector': {'next_event_id': self.next_event_id,
                             'event_ids': dict(self.event_ids),
                             'next_sensor_id': self.next_sensor_id}}

    def _restore(self, parts) -> None:
        self.layer.set_state(parts['actuators'])
        own = parts['injector']
        self.next_event_id = int(own['next_event_id'])
        self.event_ids = {int(e): int(i) for e, i in own['event_ids'].items()}
        self.next_sensor_id = int(own['next_sensor_id'])

    def on_shutdown(self) -> None:
        """A clean exit: the last checkpoint (none from a standby that never took over)."""
        if self.active:
            self.ckpt.final()

    def _new_id(self, e: int) -> int:
        self.event_ids[e] = self.next_event_id
        self.next_event_id += 1
        return self.event_ids[e]

    def _publish_failure_state(self) -> None:
        st = FailureState()
        st.header.stamp = stamp_from_ns(self.layer.k * self.dt_ns)
        st.step = self.layer.k
        st.names = list(self.layer.names)
        st.groups = [int(g) for g in self.layer.groups]
        st.modes = [int(m) for m in self.layer.mode]
        st.values = [float(self.layer.eff[j] if m == LOSS_OF_EFFECTIVENESS else self.layer.ubar[j])
                     for j, m in enumerate(self.layer.mode)]
        st.since = [float(k * self.dt_ns / 1e9) for k in self.layer.since_k]
        self.state_pub.publish(st)

    # -- services -----------------------------------------------------------------------------
    def _refuse(self, resp, message: str):
        resp.accepted = False
        resp.message = message
        self.get_logger().warning(f'inject refused: {message}')
        return resp

    def _inject(self, req: InjectFailure.Request, resp: InjectFailure.Response):
        if req.target == TARGET_SENSOR or req.sensor:
            return self._inject_sensor(req, resp)
        if req.target != TARGET_ACTUATOR:
            return self._refuse(resp, f'target: expected {TARGET_ACTUATOR} (actuator) or '
                                      f'{TARGET_SENSOR} (sensor), found {req.target}')
        names = self.layer.names
        if req.use_index:
            if not 0 <= req.index < self.N:
                return self._refuse(resp, f'index: expected 0..{self.N - 1}, found {req.index}')
            j = int(req.index)
        else:
            if req.actuator not in names:
                return self._refuse(resp, f'actuator: expected one of {", ".join(names)}, '
                                          f'found {req.actuator!r}')
            j = names.index(req.actuator)
        if req.mode >= len(MODE_NAMES):
            return self._refuse(resp, f'mode: expected one of {MODE_HELP}, found {req.mode}')
        try:        # every field's domain (finite values, loe factor, times, ...)
            self._check_fields(TARGET_ACTUATOR, req)
        except FaultError as exc:
            return self._refuse(resp, str(exc))
        t_now = self.layer.k * self.dt_ns / 1e9
        start = t_now if req.now else max(req.start_time, t_now)
        faced = int(req.inner_mode) if req.mode == INTERMITTENT else int(req.mode)
        modes, eff = self.layer.pattern_after(j, faced, float(req.value))
        ok, why = self.check(modes, eff)
        if not ok and not req.force:
            return self._refuse(resp, f'{why}; allowed: failures that keep every assumption '
                                      f'(force: true overrides)')
        e = self.layer.schedule(FailureSpec(j, int(req.mode), float(req.value), start,
                                            float(req.duration), SOURCE_SERVICE,
                                            int(req.inner_mode), float(req.period),
                                            float(req.duty), bool(req.random), int(req.seed)))
        resp.accepted = True
        resp.event_id = self._new_id(e)
        resp.message = (f'{names[j]} {self._what(req)} scheduled at '
                        f't = {start:g} s' + ('' if ok else f' (forced: {why})'))
        self.get_logger().info(resp.message)
        return resp

    @staticmethod
    def _what(req) -> str:
        inner = f' {MODE_NAMES[req.inner_mode]}' if req.mode == INTERMITTENT else ''
        return f'{MODE_NAMES[req.mode]}{inner} {req.value:g}'

    @staticmethod
    def _check_fields(target: int, req) -> None:
        """The request's fields against their domains (FaultError naming the field)."""
        for field in ('value', 'value2', 'period', 'duty', 'start_time', 'duration'):
            if not math.isfinite(getattr(req, field)):
                raise FaultError(field, f'expected a finite number, found {getattr(req, field)}')
        check_fault(target, int(req.mode), float(req.value), float(req.value2),
                    int(req.inner_mode), float(req.period), float(req.duty), bool(req.random),
                    0.0 if req.now else float(req.start_time), float(req.duration))

    def _inject_sensor(self, req: InjectFailure.Request, resp: InjectFailure.Response):
        """A sensor fault: checked here, applied by plant_sim's sensor layer (forwarded)."""
        names = self.sensor_names
        if req.target != TARGET_SENSOR:
            return self._refuse(resp, f'target: expected {TARGET_SENSOR} (sensor) with a sensor '
                                      f'name, found {req.target}')
        if req.actuator or req.use_index:
            return self._refuse(resp, 'actuator: expected empty (and use_index false) with '
                                      'target sensor: a request names an actuator or a sensor, '
                                      'not both')
        if not names:
            return self._refuse(resp, f'sensor: the {self.scn.system} system has no sensor layer')
        if self.r2c:
            return self._refuse(resp, 'target: sensor faults need graph.interface ftc (under '
                                      'ros2_control the controller reads joint_states)')
        if req.sensor not in names:
            return self._refuse(resp, f'sensor: expected one of {", ".join(names)}, found '
                                      f'{req.sensor!r}')
        try:
            self._check_fields(TARGET_SENSOR, req)
        except FaultError as exc:
            return self._refuse(resp, str(exc))
        why = sensor_assumption_problem(int(req.mode), float(req.value), int(req.inner_mode),
                                        float(req.duration))
        if why and not req.force:
            return self._refuse(resp, f'sensor {req.sensor}: {why} (force: true overrides)')
        # the plant has measured the step after the injector's next command step already
        t_next = (self.layer.k + 1) * self.dt_ns / 1e9
        start = t_next if req.now else max(float(req.start_time), t_next)
        ev = FailureEvent()
        ev.header.stamp = stamp_from_ns(self.layer.k * self.dt_ns)
        ev.event_id = self.next_sensor_id
        ev.target = TARGET_SENSOR
        ev.sensor = req.sensor
        ev.index = names.index(req.sensor)
        for field in ('mode', 'value', 'value2', 'inner_mode', 'period', 'duty', 'random',
                      'seed', 'duration'):
            setattr(ev, field, getattr(req, field))
        ev.start_time = start
        ev.source = SOURCE_SERVICE
        ev.message = f'sensor {req.sensor} {self._what(req)} requested for t = {start:g} s'
        self.sensor_pub.publish(ev)
        self.next_sensor_id += 1
        resp.accepted = True
        resp.event_id = ev.event_id
        resp.message = (f'sensor {req.sensor} {self._what(req)} scheduled at t = {start:g} s'
                        + (f' (forced: {why})' if why else ''))
        self.get_logger().info(resp.message)
        return resp

    def _clear(self, req: ClearFailures.Request, resp: ClearFailures.Response):
        names = self.layer.names
        if req.actuator and req.actuator not in names:
            resp.accepted = False
            resp.message = f'actuator: expected one of {", ".join(names)} or empty (all), ' \
                           f'found {req.actuator!r}'
            return resp
        targets = [names.index(req.actuator)] if req.actuator else range(self.N)
        t_now = self.layer.k * self.dt_ns / 1e9
        n = 0
        for j in targets:
            if self.layer.mode[j] != HEALTHY:
                self.layer.schedule(FailureSpec(j, HEALTHY, 0.0, t_now, 0.0, SOURCE_SERVICE))
                n += 1
        resp.accepted = True
        resp.cleared = n
        resp.message = f'{n} actuator(s) repaired at t = {t_now:g} s (repairs leave the ' \
                       f"papers' proofs)"
        return resp

    def _list(self, req, resp: ListActuators.Response):
        L = self.layer
        resp.names = list(L.names)
        resp.groups = [int(g) for g in L.groups]
        resp.modes = [int(m) for m in L.mode]
        resp.values = [float(L.eff[j] if m == LOSS_OF_EFFECTIVENESS else L.ubar[j])
                       for j, m in enumerate(L.mode)]
        resp.lower_limits = L.lower.tolist()
        resp.upper_limits = L.upper.tolist()
        resp.since = [float(k * self.dt_ns / 1e9) for k in L.since_k]
        resp.message = f'step {L.k}, {int(np.count_nonzero(L.mode))} failed'
        return resp

    # -- realtime watchdog ----------------------------------------------------------------------
    def _watchdog_event(self, on: bool) -> None:
        text = (f'injector watchdog: command older than {self.g["watchdog.timeout"]} s, '
                f'{self.g["watchdog.action"]}' if on else 'injector watchdog: commands back')
        ev = FailureEvent()
        ev.header.stamp = stamp_from_ns(self.layer.k * self.dt_ns)
        ev.actuator = '*'
        ev.mode = FailureEvent.MODE_LOCK_IN_PLACE if on else FailureEvent.MODE_HEALTHY
        ev.start_time = self.layer.k * self.dt_ns / 1e9
        ev.source = SOURCE_WATCHDOG
        ev.message = text
        self.event_pub.publish(ev)
        self.diag.publish(DiagnosticStatus.WARN if on else DiagnosticStatus.OK, text)
        self.get_logger().warning(text)

    def _watchdog(self) -> None:
        if self.last_cmd_wall is None:
            return
        if wall() - self.last_cmd_wall >= self.g['watchdog.timeout']:
            if not self.watchdog_on:
                self.watchdog_on = True
                self._watchdog_event(True)
            if self.g['watchdog.action'] == 'safe':
                u = np.clip(np.full(self.N, self.g['watchdog.safe_value']), self.layer.lower,
                            self.layer.upper)
            else:
                u = self.layer.last_u.copy()
            if self.r2c:
                self.pub.publish(r2c.command_message(u, self.Float64MultiArray))
                return
            out = ActuatorCommand()
            out.header.stamp = stamp_from_ns(self.layer.k * self.dt_ns)
            out.step = self.layer.k
            out.names = list(self.layer.names)
            out.effort = float_array(u)
            self.pub.publish(out)

    def _diagnostics(self) -> None:
        level = DiagnosticStatus.ERROR if self.error else (
            DiagnosticStatus.WARN if self.watchdog_on else DiagnosticStatus.OK)
        self.diag.publish(level, self.error or ('watchdog engaged' if self.watchdog_on else 'ok'),
                          {'step': self.layer.k, 'failed': int(np.count_nonzero(self.layer.mode)),
                           'bad_inputs': self.bad_inputs})


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros failure_injector`)."""
    return run_node(FailureInjector, argv)


if __name__ == '__main__':
    raise SystemExit(main())
