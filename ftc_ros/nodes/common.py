"""What every ftc_ros node shares: parameters from the scenario schema, QoS, start-up, shutdown.

Nodes are thin adapters: they read the scenario from their parameters (the
same schema and validation as the offline engine, the system's, found in the
registry :mod:`ftc_ros.systems`), build the one role object they run
(:class:`ftc_ros.core.system.System`), and move arrays between messages and it.
"""
from __future__ import annotations

import array
import faulthandler
import functools
import math
import os
import signal
import sys
import time
from typing import Callable, Dict, List, Mapping, MutableMapping, Optional, Sequence, Tuple

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from std_msgs.msg import String

from ..params import Field, ParamsError, validate
from . import interrupt, intra

#: node-graph parameters (not part of the scenario; set by `ftc-ros run` or `-p`)
GRAPH_SCHEMA: Dict[str, Field] = {
    'graph.mode': Field('str', required=False, default='lockstep',
                        choices=['lockstep', 'realtime'], doc='lockstep or realtime'),
    'graph.wait_for_start': Field('bool', required=False, default=False,
                                  doc='wait for /ftc/start (ftc-ros run sends it once matched)'),
    'graph.resend_timeout': Field('float', required=False, default=0.5, min=0.001,
                                  doc='lockstep: resend plant state after this wall time (s)'),
    'graph.max_resends': Field('int', required=False, default=40, min=1,
                               doc='lockstep: end the run after this many resends of a step'),
    'graph.reference_window': Field('int', required=False, default=20, min=1, max=100000,
                                    doc='lockstep: reference steps published ahead of the plant'),
    'graph.timing_file': Field('str', required=False, default='',
                               doc='plant: write realtime timing data (JSON) here at the end'),
    'graph.state_drop': Field('float', required=False, default=0.0, min=0.0, max=1.0,
                              max_exclusive=True,
                              doc='realtime: share of plant/state messages the plant drops '
                                  '(transport loss; a pure function of graph.seed and the step)'),
    'graph.seed': Field('int', required=False, default=0, min=0,
                        doc="seed of the graph's random draws (graph.state_drop)"),
    'graph.interface': Field('str', required=False, default='ftc',
                             choices=['ftc', 'ros2_control'],
                             doc='messages between the nodes and the robot: ftc (ftc_msgs, with '
                                 'step counters) or ros2_control (realtime only: joint_states '
                                 'in, Float64MultiArray effort commands out; '
                                 'nodes/ros2_control.py)'),
    'graph.joints': Field('str[]', required=False, default=None,
                          doc='ros2_control: the joint names, one per actuator in actuators.names '
                              'order; the order of the command array (default: the '
                              "system's joint names)"),
    'graph.stamp_origin': Field('str', required=False, default='zero',
                                choices=['zero', 'reference'],
                                doc='ros2_control: joint_states stamps count from the run start '
                                    '(zero: plant_sim, a simulator started with the run) or from '
                                    'another clock (reference: a robot; the first one is placed '
                                    "at the reference model's step)"),
    'graph.allow_remote_inject': Field('bool', required=False, default=False,
                                       doc='injector: serve ~/inject and ~/clear even when '
                                           'discovery reaches beyond this host (exposure(): '
                                           'ROS_AUTOMATIC_DISCOVERY_RANGE SUBNET or '
                                           'SYSTEM_DEFAULT, ROS_STATIC_PEERS, a Fast DDS '
                                           'profile or discovery server); without it they are '
                                           'served on LOCALHOST (or OFF) discovery only'),
    'graph.checkpoint_period': Field('float', required=False, default=0.5, min=0.0,
                                     doc='stateful nodes publish their state on '
                                         '<node>/checkpoint every this many s of simulated '
                                         'time (and on a clean exit); 0: only on exit'),
    'graph.resume': Field('bool', required=False, default=False,
                          doc='start from the newest checkpoint on <node>/checkpoint (ftc-ros '
                              'run --respawn serves it) instead of step 0'),
    'graph.resume_from': Field('str', required=False, default='',
                               doc='graph.resume: a file holding the checkpoint (a serialised '
                                   'ftc_msgs/Checkpoint, as ftc-ros run --respawn writes '
                                   'it); empty: the newest on <node>/checkpoint'),
    'graph.standby': Field('bool', required=False, default=False,
                           doc='start dormant, a hot standby of ftc-ros run --respawn: built '
                               'and matched but silent until SIGUSR1, then resume from '
                               'graph.resume_from and take over'),
    'graph.start_time': Field('float', required=False, default=0.0, min=0.0,
                              doc="realtime, graph.resume: the run's start on the monotonic "
                                  "clock (the launcher's /ftc/start); a resumed reference "
                                  'model places its steps on it (0: on the next plant state)'),
    'graph.resume_timeout': Field('float', required=False, default=10.0, min=0.0,
                                  min_exclusive=True,
                                  doc='graph.resume: wall s to wait for the checkpoint'),
    'watchdog.timeout': Field('float', required=False, default=0.05, min=0.0,
                              min_exclusive=True, doc='realtime: command age that trips (s)'),
    'watchdog.action': Field('str', required=False, default='hold', choices=['hold', 'safe'],
                             doc='realtime watchdog: hold the last value or go to safe_value'),
    'watchdog.safe_value': Field('float', required=False, default=0.0,
                                 doc='realtime watchdog: value for action safe'),
}

_TYPES = {
    'float': Parameter.Type.DOUBLE, 'int': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL, 'str': Parameter.Type.STRING,
    'float[]': Parameter.Type.DOUBLE_ARRAY, 'int[]': Parameter.Type.INTEGER_ARRAY,
    'bool[]': Parameter.Type.BOOL_ARRAY, 'str[]': Parameter.Type.STRING_ARRAY,
}


# -- exposure: who can reach the nodes (and the injector's services) ----------------------------

#: ROS_AUTOMATIC_DISCOVERY_RANGE values that reach beyond this host (rcl, case-sensitive; an
#: unset or empty variable is SUBNET too, any other value LOCALHOST, with a warning of rcl's)
WIDER_RANGES = ('SUBNET', 'SYSTEM_DEFAULT')
#: environment variables that hand Fast DDS a set-up of its own (an XML profile: locators,
#: initial peers, transports; a discovery server): any non-empty value counts as wider, the
#: file is not read. RMW_FASTRTPS_USE_QOS_FROM_XML alone is not: it only says whether the QoS
#: of such a profile apply.
PROFILE_VARIABLES = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                     'ROS_DISCOVERY_SERVER')
#: the profile Fast DDS loads from the working directory when no variable names one (unless
#: SKIP_DEFAULT_XML_FILE=1)
DEFAULT_PROFILE_FILE = 'DEFAULT_FASTDDS_PROFILES.xml'
#: what run_nodes logs when it set the range itself
LOCALHOST_NOTE = ('ROS_AUTOMATIC_DISCOVERY_RANGE was unset: set to LOCALHOST (discovery on '
                  'this host only; set the variable explicitly, e.g. SUBNET, to reach others)')


def localhost_default(env: Optional[MutableMapping[str, str]] = None) -> bool:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST in ``env`` (os.environ) if unset or empty.

    rcl takes an unset (or empty) variable as SUBNET. True when it set the value.
    """
    env = os.environ if env is None else env
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', ''):
        return False
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return True


def exposure(env: Optional[Mapping[str, str]] = None,
             cwd: Optional[str] = None) -> Tuple[bool, str]:
    """Whether discovery, as ``env`` sets it up, reaches beyond this host: (wider, reason).

    Wider: ROS_AUTOMATIC_DISCOVERY_RANGE unset, empty, SUBNET or SYSTEM_DEFAULT; a
    non-empty ROS_STATIC_PEERS (unless the range is OFF: rcl ignores the peers then); a
    non-empty variable of PROFILE_VARIABLES; DEFAULT_PROFILE_FILE in ``cwd`` (the working
    directory) unless SKIP_DEFAULT_XML_FILE=1. ``reason`` names every cause ('; '
    between them), or says why it is not wider.
    """
    env = os.environ if env is None else env
    why = []
    rng = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '')
    if not rng:
        why.append('ROS_AUTOMATIC_DISCOVERY_RANGE unset (rcl: SUBNET)')
    elif rng in WIDER_RANGES:
        why.append(f'ROS_AUTOMATIC_DISCOVERY_RANGE={rng}')
    peers = [p.strip() for p in env.get('ROS_STATIC_PEERS', '').split(';') if p.strip()]
    if peers and rng != 'OFF':
        why.append(f'ROS_STATIC_PEERS={";".join(peers)}')
    for var in PROFILE_VARIABLES:
        if env.get(var, '').strip():
            why.append(f'{var}={env[var].strip()} (a Fast DDS set-up of its own)')
    if env.get('SKIP_DEFAULT_XML_FILE', '') != '1':
        path = os.path.join(os.getcwd() if cwd is None else cwd, DEFAULT_PROFILE_FILE)
        if os.path.isfile(path):
            why.append(f'{path} (the Fast DDS profile of the working directory)')
    if why:
        return True, '; '.join(why)
    return False, f'ROS_AUTOMATIC_DISCOVERY_RANGE={rng}, no static peers, no Fast DDS profile'


def control_qos(mode: str) -> QoSProfile:
    """Control topics: reliable KEEP_ALL in lockstep, best-effort depth 1 in realtime."""
    if mode == 'lockstep':
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def reference_qos(window: int) -> QoSProfile:
    """Realtime reference/state subscription: best effort, a queue for the steps sent ahead."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(window) + 10,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Transient-local depth 1 (failures/state, /ftc/start)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def events_qos() -> QoSProfile:
    """Failure events: reliable, deep history (none may be lost)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _descriptor(key: str, f: Field) -> ParameterDescriptor:
    d = ParameterDescriptor(name=key, type=int(_TYPES[f.kind]), description=f.doc,
                            read_only=False)
    extra = []
    if f.choices:
        extra.append('one of ' + ', '.join(map(str, f.choices)))
    if f.is_list:
        extra.append('list')
    d.additional_constraints = '; '.join(extra)
    if not f.is_list and f.base == 'float' and f.min is not None and f.max is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(f.min),
                                                     to_value=float(f.max), step=0.0)]
    if not f.is_list and f.base == 'int' and f.min is not None and f.max is not None:
        d.integer_range = [IntegerRange(from_value=int(f.min), to_value=int(f.max), step=0)]
    return d


def declare_schema(node: Node, schema: Dict[str, Field]) -> Dict[str, object]:
    """Declare every schema key with its type and descriptor; return the given values."""
    values = {}
    for key, f in schema.items():
        if node.has_parameter(key):
            p = node.get_parameter(key)
        else:
            p = node.declare_parameter(key, _TYPES[f.kind], _descriptor(key, f),
                                       ignore_override=False)
        if p.type_ != Parameter.Type.NOT_SET and p.value is not None:
            v = p.value
            values[key] = list(v) if isinstance(v, (list, tuple, np.ndarray)) or \
                type(v).__name__ == 'array' else v
    return values


def scenario_from_parameters(node: Node):
    """Validate the node's parameters with the scenario schema and build the scenario.

    Raises ParamsError/ScenarioError (with the loader's message) before the
    node creates any publisher.
    """
    from ..systems import system_named
    where = f'<parameters of {node.get_fully_qualified_name()}>'
    sys_p = declare_schema(node, {'scenario.system': Field('str', required=False,
                                                           default=None)})
    system = system_named(sys_p.get('scenario.system'), f'{where}: scenario.system')
    values = declare_schema(node, system.schema)
    from ..scenario import check_sensor_support
    return check_sensor_support(system.build_scenario(values, where), where)


def graph_parameters(node: Node) -> Dict[str, object]:
    """The graph.* and watchdog.* parameters, validated."""
    values = declare_schema(node, GRAPH_SCHEMA)
    return check_graph_values(values, f'<parameters of {node.get_fully_qualified_name()}>')


def check_graph_values(values: Dict[str, object], where: str) -> Dict[str, object]:
    """GRAPH_SCHEMA's checks and the rules between keys (ParamsError naming the key)."""
    g = validate(values, GRAPH_SCHEMA, where)
    if g['graph.state_drop'] > 0.0 and g['graph.mode'] != 'realtime':
        raise ParamsError(where, 'graph.state_drop', '0 in lockstep (a dropped state would '
                          'stall the lockstep chain; realtime only)', g['graph.state_drop'])
    if g['graph.interface'] != 'ftc':
        if g['graph.mode'] != 'realtime':
            raise ParamsError(where, 'graph.interface', 'ftc in lockstep (allowed: ftc, '
                              'ros2_control; ros2_control messages carry no step counter, so '
                              'it needs graph.mode realtime: --mode realtime)',
                              g['graph.interface'])
    else:
        for key in ('graph.joints', 'graph.stamp_origin'):
            if values.get(key) is not None and g[key] != GRAPH_SCHEMA[key].default:
                raise ParamsError(where, key, 'no value with graph.interface ftc (a '
                                  'graph.interface=ros2_control setting)', g[key])
    joints = g['graph.joints']
    if joints is not None:
        for name in joints:
            if not name or name != name.strip():
                raise ParamsError(where, 'graph.joints', 'non-empty joint names without '
                                  'leading or trailing blanks', joints)
        dup = sorted({n for n in joints if joints.count(n) > 1})
        if dup:
            raise ParamsError(where, 'graph.joints', f'each joint once ({dup[0]!r} is there '
                              f'{joints.count(dup[0])} times)', joints)
    return g


def check_graph_scenario(g: Dict[str, object], scn, where: str) -> Optional[List[str]]:
    """The graph rules that need the scenario; returns graph.joints resolved (or None: ftc).

    graph.interface ros2_control needs a system with a joint interface
    (``System.joint_interface``) and graph.joints one name per actuator, and takes no
    scheduled sensor faults (its controller reads joint_states, the plant's true state,
    not sensors/measured: they would reach the bag but not the law).
    """
    if g.get('graph.interface', 'ftc') == 'ftc':
        return None
    from ..systems import names, system_named, system_of
    system = system_of(scn)
    if getattr(scn, 'params', {}).get('sensor_faults.signals'):
        raise ParamsError(where, 'graph.interface', 'ftc for a scenario with sensor_faults (under '
                          'ros2_control the controller reads joint_states, the true state)',
                          g['graph.interface'])
    if getattr(system, 'joint_interface', None) is None:
        able = [n for n in names() if getattr(system_named(n), 'joint_interface', None)]
        raise ParamsError(where, 'graph.interface', f'ftc for system {system.name} (allowed: '
                          f'ftc; ros2_control is offered by systems with joints: '
                          f'{", ".join(able) or "none"})', g['graph.interface'])
    joints = g.get('graph.joints')
    n = len(scn.actuator_names)
    if joints is None:
        return list(system.joint_interface(scn).joint_names)
    if len(joints) != n:
        raise ParamsError(where, 'graph.joints', f'{n} joint names, one per actuator in the '
                          f'order of actuators.names ({", ".join(scn.actuator_names)})',
                          list(joints))
    return list(joints)


def finite_vector(values, size: int) -> Optional[np.ndarray]:
    """The message field as a float array, or None if its length or a value is wrong.

    A finite sum means every entry is finite (a NaN or an infinity makes the sum NaN
    or infinite); only when it is not (or overflows) are the entries looked at one by
    one. The plain ``np.isfinite(a).all()`` was a tenth of a composed lockstep step.
    """
    if len(values) != size:
        return None
    a = np.asarray(values, dtype=float)
    total = sum(values)
    if total - total == 0.0 or np.isfinite(a).all():
        return a
    return None


def float_array(values) -> 'array.array':
    """float64[] field value from a numpy array (array.array('d') is taken without a copy loop)."""
    a = array.array('d')
    a.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return a


def stamp_from_ns(t_ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


class Diagnostics:
    """Publishes one DiagnosticStatus of this node on /diagnostics."""

    def __init__(self, node: Node):
        self.node = node
        self.pub = intra.create_publisher(node, DiagnosticArray, '/diagnostics', 10)

    def publish(self, level, message: str, values: Optional[Dict[str, object]] = None):
        """level: DiagnosticStatus.OK / WARN / ERROR / STALE."""
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        if not isinstance(level, bytes):
            level = bytes([int(level)])
        st = DiagnosticStatus(level=level, name=self.node.get_fully_qualified_name(),
                              message=message, hardware_id='ftc_ros')
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()]
        arr.status = [st]
        self.pub.publish(arr)


#: matched endpoints each node needs before it reports ready (publishers: subscriptions
#: matched on its topic; subscriptions: publishers matched), for `ftc-ros run`
READY_NEEDS = {
    'plant_sim': {'pub': {'sensors/measured': 2, 'plant/state': 2, 'failures/events': 1},
                  'sub': {'actuators/applied': 1, 'sensors/requests': 1}},
    'failure_injector': {'pub': {'actuators/applied': 2, 'failures/events': 1,
                                 'failures/state': 1, 'sensors/requests': 1},
                         'sub': {'actuators/command': 1}},
    'adaptive_controller': {'pub': {'actuators/command': 2, 'controller/status': 1},
                            'sub': {'sensors/measured': 1, 'reference/state': 1}},
    'reference_model': {'pub': {'reference/state': 2}, 'sub': {'plant/state': 1}},
    'bag_recorder': {'pub': {}, 'sub': {'plant/state': 1, 'reference/state': 1,
                                        'actuators/command': 1, 'actuators/applied': 1,
                                        'controller/status': 1, 'failures/events': 2,
                                        'sensors/measured': 1}},
}


#: realtime differences: the reference model does not follow plant/state
READY_NEEDS_REALTIME = {
    'plant_sim': {'pub': {'sensors/measured': 2, 'plant/state': 1, 'failures/events': 1},
                  'sub': {'actuators/applied': 1, 'sensors/requests': 1}},
    'reference_model': {'pub': {'reference/state': 2}, 'sub': {}},
}


def _matched(node: Node, topic: str, kind: str) -> int:
    name = topic if topic.startswith('/') else node.resolve_topic_name(topic)
    total = 0
    ents = list(node.publishers if kind == 'pub' else node.subscriptions)
    standby = getattr(node, 'standby', None)
    if kind == 'sub' and standby is not None:
        ents += standby.parked          # a standby's parked subscriptions (nodes/checkpoint)
    for ent in ents:
        if ent.topic_name == name:
            total += ent.get_subscription_count() if kind == 'pub' else \
                ent.get_publisher_count()
    polled = getattr(node, 'polled', None)      # subscriptions taken on a timer (nodes/polled)
    if kind == 'sub' and polled is not None:
        total += polled.publisher_count(name)
    bus = intra.bus()
    return total + (bus.matched(node, name, kind) if bus is not None else 0)


def create_timer(node: Node, period_s: float, callback: Callable[[], None]):
    """``node.create_timer`` for a callback that takes no TimerInfo (:func:`interrupt.guard`).

    The callback costs no signature inspection a call, and a signal may end it half-way.
    """
    return node.create_timer(period_s, interrupt.guard(node.context, callback))


class LoopTimer:
    """A periodic callback that the process's spin loop (:func:`run_nodes`) runs itself.

    An rclpy timer under the EventsExecutor fires from the executor's timer thread,
    which then wakes the main thread: about four context switches a tick. Here the
    spin loop waits on the executor until the next deadline (``spin_once`` with that
    timeout) and calls the callback from the main thread: one wake a tick. Measured
    on this machine kind, an idle 200 Hz tick: 350 against 150 us of CPU, 4.2 against
    1.2 context switches; the five-process 200 Hz graph with the plant's tick and the
    injector's watchdog on loop timers: 3.0-3.4 against 3.6-4.0 ms of CPU a step,
    0.07-0.18 % against 0.28-0.58 % of the periods missed (three runs each,
    alternating, a slow hour). Same schedule as an rcl timer: deadlines at start + n *
    period; a tick later than a whole period skips the deadlines it missed. In a
    container, in-process messages already queued go before a due tick, as they went
    before an rclpy timer's. Only for nodes spun by :func:`run_nodes` (every ftc_ros
    node is).
    """

    def __init__(self, period_s: float, callback: Callable[[], None], context):
        self.period = period_s
        self.next = wall() + period_s
        self.callback = interrupt.guard(context, callback)
        self.active = True

    def fire(self, now: float) -> None:
        """Run the callback (due at ``now``) and move to the next deadline after ``now``."""
        self.next += self.period
        if self.next <= now:
            self.next += self.period * (math.floor((now - self.next) / self.period) + 1)
        self.callback()

    def cancel(self) -> None:
        """No more calls."""
        self.active = False
        if self in _LOOP_TIMERS:
            _LOOP_TIMERS.remove(self)


#: the process's loop timers (run_nodes resets the list before it builds the nodes)
_LOOP_TIMERS: List[LoopTimer] = []


def loop_timer(node: Node, period_s: float, callback: Callable[[], None]) -> LoopTimer:
    """A :class:`LoopTimer` of ``node``'s process: for a callback at the control rate."""
    timer = LoopTimer(period_s, callback, node.context)
    _LOOP_TIMERS.append(timer)
    return timer


def _run_due_timers() -> float:
    """Fire the loop timers that are due; seconds until the next deadline (at most 0.1)."""
    if not _LOOP_TIMERS:                # most processes: no work and no clock read
        return 0.1
    now = wall()
    for timer in list(_LOOP_TIMERS):
        if timer.active and now >= timer.next:
            timer.fire(now)
    nearest = min((t.next for t in _LOOP_TIMERS), default=math.inf)
    return min(0.1, max(0.0, nearest - wall()))


#: the warm-up before a realtime start (ReadyReporter, ftc_ros.launch)
WARMUP_TOPIC = '/ftc/warmup'
#: the launcher's request on WARMUP_TOPIC: ``ask:<subscriptions it waits for>``
WARMUP_ASK = 'ask:'


def warmup_qos() -> QoSProfile:
    """The warm-up topic: reliable, volatile (a request and its answers, nothing kept)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class ReadyReporter:
    """Publishes the node's name on /ftc/ready once its endpoints have matched their peers.

    A standby (graph.standby) publishes ``<name>:standby:<pid>`` (the launcher waits for
    each of its standbys: ftc_ros.respawn).

    It also answers the launcher's warm-up (WARMUP_TOPIC, realtime runs): asked with
    ``ask:<n>``, once n subscriptions of the topic (every node, standby and the launcher)
    are matched it publishes its label there, and so sends one message to every other
    participant of the graph. Fast DDS opens the shared-memory port of a participant at
    the first message sent to it, and an opening that finds the port's listener idle
    just after a check of it waits the port's wait timeout (333 ms by default) holding
    the sender's send lock; without the warm-up those openings come with a realtime
    run's first messages (docs/architecture.md, "Checkpoints and respawn"). A standby
    answers too: its takeover then sends on opened ports.
    """

    def __init__(self, node: Node, key: str, standby: bool = False):
        self.node = node
        self.label = f'{node.get_name()}:standby:{os.getpid()}' if standby else node.get_name()
        self.needs = READY_NEEDS.get(key, {'pub': {}, 'sub': {}})
        if getattr(node, 'mode', 'lockstep') == 'realtime':
            self.needs = READY_NEEDS_REALTIME.get(key, self.needs)
        if getattr(node, 'interface', 'ftc') == 'ros2_control':
            from .ros2_control import READY_NEEDS as ROS2_CONTROL_NEEDS
            self.needs = ROS2_CONTROL_NEEDS.get(key, self.needs)
        self.pub = node.create_publisher(String, '/ftc/ready', latched_qos())
        self.done = False
        self.timer = create_timer(node, 0.05, self._poll)
        self.warm_pub = node.create_publisher(String, WARMUP_TOPIC, warmup_qos())
        self.warm_sub = node.create_subscription(
            String, WARMUP_TOPIC, interrupt.guard(node.context, self._warm, 'subscription'),
            warmup_qos())

    def _warm(self, msg: String) -> None:
        if not msg.data.startswith(WARMUP_ASK):
            return                      # another participant's answer
        try:
            need = int(msg.data[len(WARMUP_ASK):])
        except ValueError:
            return
        if self.warm_pub.get_subscription_count() >= need:
            self.warm_pub.publish(String(data=self.label))

    def _poll(self) -> None:
        if self.done:
            return
        for kind in ('pub', 'sub'):
            for topic, need in self.needs[kind].items():
                if _matched(self.node, topic, kind) < need:
                    return
        self.done = True
        self.pub.publish(String(data=self.label))
        self.timer.cancel()


class StartGate:
    """Waits for /ftc/start when graph.wait_for_start is true (ftc-ros run sends it)."""

    def __init__(self, node: Node, wait: bool, on_start: Callable[[], None]):
        self.started = False
        self._cb = on_start
        if wait:
            self.sub = node.create_subscription(
                String, '/ftc/start', interrupt.guard(node.context, self._msg, 'subscription'),
                latched_qos())
            self.ready = ReadyReporter(node, node.get_name())
        else:
            self.sub = None

    def _msg(self, _msg) -> None:
        if not self.started:
            self.started = True
            self._cb()

    def start_now(self) -> None:
        """Start without a signal (graph.wait_for_start false)."""
        if not self.started:
            self.started = True
            self._cb()

    def start_soon(self, node: Node) -> None:
        """Start without a signal once the process spins (its other nodes are built then)."""
        def once() -> None:
            timer.cancel()
            self.start_now()
        timer = create_timer(node, 0.001, once)


#: how long a node, on its way out, waits for its reliable subscribers to acknowledge what
#: it published (the bag recorder above all)
FLUSH_TIMEOUT_S = 2.0


def flush_publishers(node: Node, timeout_s: float = FLUSH_TIMEOUT_S) -> bool:
    """Wait until every reliable publisher's messages are acknowledged by its subscribers.

    A reliable writer destroyed with samples unacknowledged loses them for readers
    that had not received them yet (a process exits faster than DDS retransmits),
    so under load the last states and commands of a run could miss the bag.
    Best-effort publishers return at once. True when all were acknowledged within
    ``timeout_s``.
    """
    from rclpy.duration import Duration
    t_end = time.monotonic() + timeout_s
    ok = True
    for pub in list(node.publishers):
        left = max(0.0, t_end - time.monotonic())
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        except Exception:  # noqa: BLE001 - a publisher already gone: nothing to wait for
            pass
    return ok


class _StartupFailed(Exception):
    """The node could not be built from its parameters (already logged)."""


def make_executor():
    """The executor nodes spin: EventsExecutor (fast), or FTC_ROS_EXECUTOR=single.

    Spun with a spin_once loop: EventsExecutor.spin() was seen here not to
    deliver subscription callbacks and to ignore SIGINT.
    """
    if os.environ.get('FTC_ROS_EXECUTOR', 'events') == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


def run_node(factory: Callable[[], Node], argv=None) -> int:
    """Rclpy main loop of one node: build it, spin, exit 0 on SIGINT/SIGTERM (no traceback).

    A parameter or scenario error is logged and ends the process with code 2
    before the node has created its publishers (the factory raises first).
    """
    return run_nodes([factory], argv, doc=factory.__doc__)


def run_nodes(factories: Sequence[Callable[[], Node]], argv=None, doc: Optional[str] = None,
              usage: str = '<exe>', intra_process: bool = False) -> int:
    """Rclpy main loop of one or more nodes in one process and one executor.

    The nodes are built in order (a parameter or scenario error is logged and ends
    the process with code 2; the nodes built so far are destroyed, none has
    started), spun together until every node that can finish has finished (the
    plant at the end of a run; the others never: they run until SIGINT/SIGTERM),
    then each lingers, drains and shuts down as it would alone.

    ``intra_process``: messages between the nodes of the process go through
    :mod:`ftc_ros.nodes.intra` (in-process queue) instead of the middleware.

    Before ``rclpy.init`` an unset (or empty) ROS_AUTOMATIC_DISCOVERY_RANGE becomes
    LOCALHOST (:func:`localhost_default`; rcl would take SUBNET), logged once after it.
    """
    from ..scenario import ScenarioError
    from ..systems import UnknownSystem
    args = sys.argv if argv is None else argv
    if any(a in ('-h', '--help') for a in args[1:]) and '--ros-args' not in args:
        print(doc or 'ftc_ros node')
        print(f'\nUsage: ros2 run ftc_ros {usage} --ros-args --params-file SCENARIO.yaml '
              '[-p name:=value ...]')
        return 0
    set_localhost = localhost_default()
    rclpy.init(args=args)
    if set_localhost:
        rclpy.logging.get_logger('ftc_ros').info(LOCALHOST_NOTE)
    nodes: List[Node] = []
    code = 0
    profile = None

    def _term(signum, frame):  # noqa: ARG001 - signal handler signature
        interrupt.note_terminate()
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    # a process that does not stop is sent SIGUSR1 before SIGTERM and SIGKILL (the
    # launcher's stop): every thread's Python stack goes to stderr (its log), GIL or not
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    interrupt.reset()
    _LOOP_TIMERS.clear()
    bus = intra.begin(intra_process and len(factories) > 1, len(factories))
    executor = intra.BusExecutor(make_executor(), bus)
    try:
        try:
            for factory in factories:
                nodes.append(factory())
            if bus is not None:
                bus.connect()
        except (ParamsError, ScenarioError, UnknownSystem) as exc:
            rclpy.logging.get_logger('ftc_ros').fatal(f'bad parameters: {exc}')
            return_code = 2
            raise _StartupFailed() from exc
        except Exception:
            if rclpy.ok():
                raise
            # SIGINT/SIGTERM arrived while a node was being built: a clean exit
            return_code = 0
            raise _StartupFailed() from None
        for node in nodes:
            executor.add_node(node)
        # a process ends by itself only when every node in it can finish (the plant alone)
        can_end = all(hasattr(n, 'finished') for n in nodes)
        profile = cpu_profile(nodes)
        while rclpy.ok() and not interrupt.requested() and \
                not (can_end and all(n.finished for n in nodes)):
            if bus is not None and bus.queue:
                # in-process messages first (the applied input of a composed graph's
                # step k must reach the plant before its tick), as with rclpy timers
                timeout = 0.0
            else:
                timeout = _run_due_timers()
            executor.spin_once(timeout_sec=timeout)
        if interrupt.requested():        # a signal ended a callback half-way
            raise KeyboardInterrupt
        for node in nodes:
            if hasattr(node, 'linger'):
                node.linger(executor)
    except _StartupFailed:
        code = return_code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
        interrupt.await_sigint_shutdown(rclpy.get_default_context())
        _drain(nodes, executor)
    except Exception:
        if not interrupt.signal_ended(rclpy.get_default_context()):
            raise
        # SIGINT: rclpy's C handler shut the context down in the middle of a callback, so
        # a publish raised RCLError before Python's KeyboardInterrupt was delivered (that
        # one arrives during the clean-up below and is absorbed there); SIGTERM inside a
        # take: pybind11 turned the handler's KeyboardInterrupt into a RuntimeError, and
        # the context still runs: drain as for the signal itself
        code = 0
        _drain(nodes, executor)
    finally:
        if profile is not None:
            profile.dump()
        _clean_up(nodes)
    return code


class CpuProfile:
    """cProfile of the spin loop that counts the main thread's CPU time, not wall time.

    Set FTC_ROS_CPROFILE=DIR and each node process writes ``DIR/<node>-<pid>.prof``
    (pstats; ``bench/profile_graph.py --cprofile`` reads them) when it stops. Timed with
    ``time.thread_time``, a wait inside the executor costs nothing and the work inside a
    call into rclpy's C++ (take, conversion, publish) is charged to that call. The
    profiler's own cost per Python call inflates the Python-heavy entries.
    """

    def __init__(self, path: str):
        import cProfile
        self.path = path
        self.prof = cProfile.Profile(time.thread_time)
        self.prof.enable()

    def dump(self) -> None:
        """Stop profiling and write the stats."""
        self.prof.disable()
        try:
            self.prof.dump_stats(self.path)
        except OSError:
            pass


def cpu_profile(nodes: Sequence[Node]) -> Optional[CpuProfile]:
    """A :class:`CpuProfile` of this process's spin loop where FTC_ROS_CPROFILE names a folder."""
    folder = os.environ.get('FTC_ROS_CPROFILE')
    if not folder or not nodes:
        return None
    name = nodes[0].get_name() if len(nodes) == 1 else 'graph_container'
    return CpuProfile(os.path.join(folder, f'{name}-{os.getpid()}.prof'))


def _drain(nodes: Sequence[Node], executor) -> None:
    """After a signal: each node that drains (the recorder) takes what is queued."""
    for node in nodes:
        if hasattr(node, 'drain') and rclpy.ok():
            try:
                node.drain(executor)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass


def _clean_up(nodes: Sequence[Node]) -> None:
    """Shut each node down, end the in-process bus and the context.

    A KeyboardInterrupt here is the tail of the signal that ended the run (delivered to
    Python after rclpy's own handler had already acted): it must not skip the rest, nor
    escape after it. A SIGINT still pending is dropped (Python skips the handler of a
    signal that is ignored by the time it runs). SIGTERM (the launcher's escalation on a
    clean-up that hangs) ends the step that waits in Python, and the node's next steps
    and the other nodes' still run; SIGKILL ends any.
    """
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: no handlers to change
        pass
    for node in nodes:
        standby = getattr(node, 'standby', None)
        # each step on its own: one that fails, or that a SIGTERM ends (the launcher's
        # escalation on a hung clean-up), leaves the node's next steps to run
        for step in (getattr(node, 'on_shutdown', None),
                     standby.unpark if standby is not None else None,  # destroyed with it
                     functools.partial(flush_publishers, node), node.destroy_node):
            if step is None:
                continue
            try:
                step()
            except (Exception, KeyboardInterrupt):  # noqa: BLE001 - shutting down anyway
                pass
    intra.end()
    if rclpy.ok():
        try:
            rclpy.shutdown()
        except (Exception, KeyboardInterrupt):  # noqa: BLE001
            pass


def wall() -> float:
    """Monotonic wall time in s."""
    return time.monotonic()


def is_finite(x: float) -> bool:
    """math.isfinite for floats."""
    return math.isfinite(x)
