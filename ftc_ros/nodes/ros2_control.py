"""The ros2_control command convention (``graph.interface: ros2_control``): message mapping.

Under it the plant is a robot as ros2_control presents one, and the controller
drives one, with no ftc_msgs on the robot's side:

* ``joint_states`` (``sensor_msgs/msg/JointState``, as the joint_state_broadcaster
  publishes it: name, position, velocity, effort, header stamp; reliable):
  plant_sim -> adaptive_controller (and failure_injector, for its clock). Read
  **by name**: the joints may come in any order, with others among them
  (:class:`JointMap`).
* ``effort_controller/commands`` (``std_msgs/msg/Float64MultiArray``, the forward
  command controllers' ``<controller>/commands``): failure_injector -> plant_sim.
  The array has no names: entry i is the joint ``graph.joints[i]``, which is
  actuator i (``actuators.names`` order); a forward command controller is
  configured with the same ``joints`` list.
* ``controller/commands`` (the same type): adaptive_controller -> failure_injector,
  which applies the actuator layer (failures by schedule and service) and
  publishes the result on ``effort_controller/commands``. Remap it to
  ``effort_controller/commands`` to drive a robot without the injector.

Both command topics are RELIABLE, KEEP_LAST 1 (:func:`command_qos`): the forward
command controller subscribes with the system-default QoS (reliable), which a
best-effort publisher would not match. ``object/pose`` and ``object/twist``
(geometry_msgs PoseStamped / TwistStamped) carry the object state for viewers;
the controller does not need them (the system's joint interface computes it
from the joint states through the grasp).

Those messages carry no step counter, so this is realtime only. The
controller's step comes from the joint state's header stamp (:class:`StampClock`,
``graph.stamp_origin``), and so does the failure injector's (it follows
``joint_states`` for that alone: its schedule runs on the plant's time, which
may lag the wall clock); the watchdogs run on receive time, as in the ftc
interface. For the bag and the report the plant still publishes
``plant/state`` and, as ``actuators/applied``, the input it integrated over
each step, and the controller ``actuators/command`` and ``controller/status``
(ftc_ros's side).
"""
from __future__ import annotations

import array
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

INTERFACES = ('ftc', 'ros2_control')
#: graph.stamp_origin: what a joint state's stamp counts from
STAMP_ORIGINS = ('zero', 'reference')

JOINT_STATES = 'joint_states'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
#: the robot's effort input (a forward command controller's ``~/commands``)
COMMANDS = 'effort_controller/commands'
#: the adaptive controller's output, before the actuator layer (the failure injector)
CONTROLLER_COMMANDS = 'controller/commands'
COMMAND_TYPE = 'std_msgs/msg/Float64MultiArray'
OBJECT_TWIST = 'object/twist'

#: matched endpoints each node needs before it reports ready under ros2_control (see
#: common.READY_NEEDS; the recorder's needs do not change: every contract topic still has
#: its publisher)
READY_NEEDS: Dict[str, Dict[str, Dict[str, int]]] = {
    'plant_sim': {'pub': {'plant/state': 1, JOINT_STATES: 3, 'actuators/applied': 1,
                          'failures/events': 1, 'sensors/measured': 1},
                  'sub': {COMMANDS: 1}},
    'failure_injector': {'pub': {COMMANDS: 2, 'failures/events': 1, 'failures/state': 1},
                         'sub': {CONTROLLER_COMMANDS: 1, JOINT_STATES: 1}},
    'adaptive_controller': {'pub': {CONTROLLER_COMMANDS: 2, 'actuators/command': 1,
                                    'controller/status': 1},
                            'sub': {JOINT_STATES: 1, 'reference/state': 1}},
}


def command_qos() -> QoSProfile:
    """Effort commands: RELIABLE, KEEP_LAST 1, volatile (matches a system-default subscriber)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def joint_state_qos() -> QoSProfile:
    """joint_states as the joint_state_broadcaster offers it: reliable, keep last 10."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def joint_state_sub_qos() -> QoSProfile:
    """The controller's joint_states subscription: the newest only, best effort.

    A best-effort reader matches a reliable writer (the broadcaster) and a
    best-effort one alike.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def recorded_topics() -> List[str]:
    """``bag.topics`` entries (name:type) the recorder adds under ros2_control."""
    return [f'/{JOINT_STATES}:{JOINT_STATE_TYPE}', f'/{COMMANDS}:{COMMAND_TYPE}',
            f'/{CONTROLLER_COMMANDS}:{COMMAND_TYPE}',
            '/object/pose:geometry_msgs/msg/PoseStamped',
            f'/{OBJECT_TWIST}:geometry_msgs/msg/TwistStamped']


class JointStateError(ValueError):
    """A joint state that cannot be mapped onto graph.joints (the message says why)."""


class JointMap:
    """JointState -> joint vectors in ``graph.joints`` order, by name.

    The joints may come in any order and with other joints among them; the
    index is computed once per distinct name list. A joint of ``graph.joints``
    that the message lacks, a name given twice, position/velocity arrays that
    do not match the names, or a non-finite value raise :class:`JointStateError`.
    """

    def __init__(self, joints: Sequence[str], topic: str = JOINT_STATES):
        self.joints = list(joints)
        self.topic = topic
        self._names: Optional[list] = None
        self._idx: Optional[np.ndarray] = None

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Position of each graph.joints entry in ``names``."""
        if self._names is not None and names == self._names:
            return self._idx
        names = list(names)
        pos = {}
        for i, name in enumerate(names):
            if name in pos:
                raise JointStateError(f'{self.topic}: joint {name!r} named twice in the '
                                      f'message (names: {names})')
            pos[name] = i
        missing = [j for j in self.joints if j not in pos]
        if missing:
            raise JointStateError(f'{self.topic}: no joint {missing[0]!r} of graph.joints in the '
                                  f'message (graph.joints: {self.joints}; the message names: '
                                  f'{names})')
        self._idx = np.array([pos[j] for j in self.joints], dtype=np.intp)
        self._names = names
        return self._idx

    def vectors(self, msg) -> Tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) of graph.joints from a JointState."""
        idx = self.index(msg.name)
        n = len(msg.name)
        for field in ('position', 'velocity'):
            got = len(getattr(msg, field))
            if got != n:
                raise JointStateError(f'{self.topic}: {field}: expected {n} values (one per '
                                      f'name), found {got}' +
                                      (' (the controller needs joint velocities)'
                                       if field == 'velocity' and got == 0 else ''))
        q = np.asarray(msg.position, dtype=float)[idx]
        dq = np.asarray(msg.velocity, dtype=float)[idx]
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            raise JointStateError(f'{self.topic}: a non-finite position or velocity')
        return q, dq


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time in integer ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class StampClock:
    """A node's step from joint-state stamps (ros2_control messages have no step counter).

    ``zero``: the stamps count from the run's start (plant_sim stamps step k with
    k dt, as its /clock; a simulator started with the run): k = round(stamp / dt).
    ``reference``: the stamps are another clock (a robot's ROS time, a simulator
    already running): the first joint state is placed at ``k_now``, the caller's
    estimate of the run's current step (the controller: from the newest reference
    held; the injector: its wall clock since the start), and every later one
    round((stamp - that stamp) / dt) steps after it.
    """

    def __init__(self, dt_ns: int, origin: str = 'zero'):
        if origin not in STAMP_ORIGINS:
            raise ValueError(f'graph.stamp_origin: expected one of {", ".join(STAMP_ORIGINS)}, '
                             f'found {origin!r}')
        self.dt_ns = int(dt_ns)
        self.origin = origin
        self.offset_ns: Optional[int] = 0 if origin == 'zero' else None

    @property
    def placed(self) -> bool:
        """True once the stamps' origin is known (always for ``zero``)."""
        return self.offset_ns is not None

    def step(self, t_ns: int, k_now: Optional[int] = None) -> Optional[int]:
        """Step of a joint state stamped ``t_ns`` (None: not placed yet, k_now unknown)."""
        if self.offset_ns is None:
            if k_now is None:
                return None
            self.offset_ns = int(t_ns) - max(0, int(k_now)) * self.dt_ns
        return (int(t_ns) - self.offset_ns + self.dt_ns // 2) // self.dt_ns


#: ``zero``: a joint state this many steps ahead of the newest reference (plus 10 windows)
#: cannot be of the run's time: its stamps are another clock
AHEAD_LIMIT = 200


def stamp_problem(clock: StampClock, k: int, newest_reference: Optional[int],
                  window: int) -> Optional[str]:
    """Why step ``k`` cannot be the run's (``zero`` stamps from a robot's clock), or None.

    The reference model keeps at most W steps ahead of the run's clock and the plant
    cannot be ahead of it, so a joint state far ahead of every reference has stamps
    that do not count from the run's start.
    """
    if clock.origin != 'zero' or newest_reference is None:
        return None
    if k <= newest_reference + 10 * int(window) + AHEAD_LIMIT:
        return None
    return (f'{JOINT_STATES} stamped {k * clock.dt_ns / 1e9:.3f} s (step {k}) while the '
            f'reference model is at step {newest_reference}: the stamps do not count from the '
            f"run's start (a robot's or a running simulator's clock); set "
            f'graph.stamp_origin:=reference (dropped)')


def reference_now(held_steps, window: int) -> Optional[int]:
    """The reference model's current step from the references held (None: none yet).

    It keeps between W/2 and W steps ahead of its clock (reference_model), so the
    newest held minus 3W/4 is within W/4 of it.
    """
    if not held_steps:
        return None
    return max(held_steps) - (3 * int(window)) // 4


def command_message(values, cls=None):
    """std_msgs/Float64MultiArray of ``values`` (empty layout, as ``ros2 topic pub`` sends)."""
    if cls is None:
        from std_msgs.msg import Float64MultiArray as cls
    msg = cls()
    a = array.array('d')
    a.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    msg.data = a
    return msg


def joint_state_message(names: List[str], q, dq, effort, stamp, cls=None):
    """sensor_msgs/JointState (name, position, velocity, effort, header stamp)."""
    if cls is None:
        from sensor_msgs.msg import JointState as cls
    from .common import float_array
    msg = cls()
    msg.header.stamp = stamp
    msg.name = names
    msg.position = float_array(q)
    msg.velocity = float_array(dq)
    msg.effort = float_array(effort)
    return msg
