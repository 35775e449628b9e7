"""The System interface: everything ftc_ros needs of one plant/controller family.

A system (``ftc_ros/systems/<name>/``, or an outside package registered under
the entry-point group ``ftc_ros.systems``) exports one :class:`System` object.
The rest of ftc_ros -- the nodes, the launcher, the CLI, the report, the bag
tools -- reaches a system only through it, so adding a system edits nothing
outside its own folder. Pure numerics: nothing here imports rclpy (the message
mapping, :meth:`System.viewer_topics`, imports message classes lazily).

Roles (the objects the nodes hold, one each, and the offline engine runs
together) have named inputs and outputs:

==============  =================================  ==================================
role            step inputs                        step outputs
==============  =================================  ==================================
plant           u (N applied inputs)               status; ``state()`` -> x, y, y_dot
sensors         x, y, y_dot (true)                 x, y, y_dot (measured)
actuators       v (N commands)                     u (N applied inputs)
reference       --                                 r, y_m, y_m_dot, y_m_ddot
controller      x, y, y_dot, r, y_m, y_m_dot,      v (N commands), e (tracking error)
                y_m_ddot
==============  =================================  ==================================

Every stateful role has ``get_state()`` (a dict of copies) and
``set_state(d)`` (restores it in place, so compiled kernels keep their arrays).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .actuators import ActuatorLayer, build_actuator_layer

#: the role names, in the order of one control period (design.md)
ROLE_NAMES = ('reference', 'plant', 'sensors', 'controller', 'actuators')


class StateArrays:
    """Mixin: ``get_state`` / ``set_state`` over named array attributes and scalars.

    ``STATE`` lists dotted attribute paths (``'c.theta'``) of numpy arrays that
    are restored in place (kernels hold them); ``SCALARS`` dotted paths of plain
    values (step counters) that are assigned.
    """

    STATE: Tuple[str, ...] = ()
    SCALARS: Tuple[str, ...] = ()

    def _owner(self, path: str):
        obj = self
        parts = path.split('.')
        for part in parts[:-1]:
            obj = getattr(obj, part)
        return obj, parts[-1]

    def get_state(self) -> Dict[str, object]:
        """Copies of everything that changes while the role runs."""
        out: Dict[str, object] = {}
        for path in self.STATE:
            obj, name = self._owner(path)
            out[path] = np.array(getattr(obj, name), copy=True)
        for path in self.SCALARS:
            obj, name = self._owner(path)
            out[path] = copy.deepcopy(getattr(obj, name))
        return out

    def set_state(self, state: Dict[str, object]) -> None:
        """Restore a :meth:`get_state` result (arrays in place; shapes must agree)."""
        for path in self.STATE:
            obj, name = self._owner(path)
            np.copyto(getattr(obj, name), np.asarray(state[path]))
        for path in self.SCALARS:
            obj, name = self._owner(path)
            setattr(obj, name, copy.deepcopy(state[path]))


class IdentitySensors:
    """The sensor layer of a system without one: measured = true, no faults, no field sensed.

    It has the attributes the nodes read of :class:`ftc_ros.core.sensors.SensorLayer`
    (no names, no events, nothing invalid), so they need no special case for it.
    """

    inputs = ('x', 'y', 'y_dot')
    outputs = ('x', 'y', 'y_dot')
    sensed = ''
    names: Tuple[str, ...] = ()
    n_ev = 0
    valid: Tuple[bool, ...] = ()

    def step(self, x, y, y_dot):
        """Measured (x, y, y_dot) from the true ones: unchanged."""
        return x, y, y_dot

    def fired_events(self) -> List[int]:
        """No events ever fire."""
        return []

    def get_state(self) -> Dict[str, object]:
        """Stateless."""
        return {}

    def set_state(self, state: Dict[str, object]) -> None:
        """Stateless."""


@dataclass
class Roles:
    """One scenario's roles at step 0, each with its own state."""

    plant: object
    actuators: ActuatorLayer
    reference: object
    controller: object
    sensors: object = field(default_factory=IdentitySensors)


@dataclass
class DemoSpec:
    """The node-graph demo a system offers (``ftc-ros demo``)."""

    config: str                         # a scenario file under config/
    sets: List[str]                     # --set overrides
    inject_at: List[float]              # scheduled failures moved to the ~/inject service
    text: str = ''                      # one line for the demo's banner
    compose: bool = True                # one graph_container process (else five processes)


@dataclass
class ViewerTopic:
    """An extra topic plant_sim publishes for viewers (RViz, Foxglove), e.g. joint_states.

    ``msgtype`` is ``'pkg/msg/Name'``; ``build(plant_role, y, stamp)`` returns the message.
    """

    topic: str
    msgtype: str
    build: Callable


class System:
    """Base class of a system plug-in; a subclass fills in what its family needs.

    Required: ``name`` (the value of ``scenario.system``), ``schema`` (the
    params-file keys, :class:`ftc_ros.params.Field`), :meth:`build_scenario`,
    the role builders, :meth:`run_offline`, :meth:`check`. The rest has defaults.
    """

    #: the value of ``scenario.system`` in a scenario file
    name: str = ''
    #: one line for listings
    title: str = ''
    #: params-file schema: key -> ftc_ros.params.Field
    schema: Dict[str, object] = {}
    #: controller kinds the system offers besides its adaptive law, with report labels
    baselines: Dict[str, str] = {}
    #: the demo scenario (only the registry's default system needs one)
    demo: Optional[DemoSpec] = None

    # -- scenario ---------------------------------------------------------------------------
    def build_scenario(self, params: Dict[str, object], file: str = '<memory>',
                       text: str = ''):
        """Typed scenario from a flat parameter dict (raises ScenarioError / ParamsError).

        The scenario object has at least: ``file, params, name, dt, dt_ns,
        duration, kind, actuator_names, groups, lower, upper, failures,
        recovery_threshold, baselines, state_names, output_names, system`` and
        ``with_params(overrides)``.
        """
        raise NotImplementedError

    # -- roles --------------------------------------------------------------------------------
    def plant(self, scn):
        """The plant role at step 0."""
        raise NotImplementedError

    def reference(self, scn):
        """The reference role at step 0."""
        raise NotImplementedError

    def controller(self, scn, kind: Optional[str] = None):
        """The controller role at step 0 (kind: the file's, or a baseline)."""
        raise NotImplementedError

    def actuators(self, scn) -> ActuatorLayer:
        """The actuator layer at step 0, the scenario's schedule loaded."""
        return build_actuator_layer(scn)

    def sensors(self, scn):
        """The sensor layer at step 0, the scenario's sensor faults loaded.

        A scenario with the :class:`ftc_ros.scenario.SensorFaults` mixin gets a
        :class:`ftc_ros.core.sensors.SensorLayer` on its sensed field (``SENSED``);
        any other (an outside system's) the identity.
        """
        if getattr(scn, 'SENSED', None) is None:
            return IdentitySensors()
        from .sensors import SensorLayer
        layer = SensorLayer(scn.sensor_names, scn.SENSED, scn.dt_ns, seed=scn.faults_seed)
        for spec in scn.sensor_faults:
            layer.schedule(spec)
        return layer

    def sensor_problems(self, scn) -> List[str]:
        """Scheduled sensor faults that take away what the controller needs (``check``).

        Every sensed signal is fed back by the law (the default), so a permanent
        stuck / dropout / garbage fault or a scale <= 0 on any of them is a problem
        (:func:`ftc_ros.core.faults.sensor_assumption_problem`).
        """
        if getattr(scn, 'SENSED', None) is None:
            return []
        from .faults import sensor_assumption_problem
        out = []
        names = scn.sensor_names
        for i, f in enumerate(scn.sensor_faults):
            why = sensor_assumption_problem(f.mode, f.value, f.inner, f.duration)
            if why:
                out.append(f'sensor_faults[{i}] ({names[f.signal]}): {why}')
        return out

    def roles(self, scn, kind: Optional[str] = None) -> Roles:
        """Every role of a scenario at step 0."""
        return Roles(self.plant(scn), self.actuators(scn), self.reference(scn),
                     self.controller(scn, kind), self.sensors(scn))

    def signal_sizes(self, scn) -> Dict[str, int]:
        """Lengths of the signals between roles: x, y, y_dot, r, y_m, y_m_dot, y_m_ddot."""
        raise NotImplementedError

    def matrix_shapes(self, params: Dict[str, object]) -> Dict[str, Tuple[int, int]]:
        """(rows, cols) of row-major matrix keys, by key (a campaign's ``KEY[row,col]``)."""
        return {}

    def signal_names(self, scn) -> Dict[str, List[str]]:
        """Names of the measured signals: x (states), y (outputs), v and u (actuators).

        The estimate groups are named by the controller role (``estimate_names``).
        """
        act = list(scn.actuator_names)
        return {'x': list(scn.state_names), 'y': list(scn.output_names), 'v': act, 'u': act}

    # -- offline, checks, report -------------------------------------------------------------
    def run_offline(self, scn, kind: Optional[str] = None, duration: Optional[float] = None):
        """The closed loop offline (deterministic, compiled): a RunResult."""
        raise NotImplementedError

    def check(self, scn):
        """The paper's assumptions for the scenario: an object with ``.ok`` and ``.text()``."""
        raise NotImplementedError

    def pattern_checker(self, scn) -> Callable[[np.ndarray, np.ndarray], Tuple[bool, str]]:
        """A callable(modes, eff) -> (ok, message): may the controller face this failure set."""
        return lambda modes, eff: (True, 'no pattern restrictions')

    def metrics(self, result) -> Dict[str, object]:
        """Extra metrics for ``metrics.json`` (merged into the common ones)."""
        return {}

    def report_figures(self, result, baselines) -> List[Tuple[str, Callable[[str], None]]]:
        """Extra figures: (file name, draw(path)) pairs."""
        return []

    def viewer_topics(self, scn) -> Sequence[ViewerTopic]:
        """Extra topics plant_sim publishes for viewers (joint_states, a pose, ...)."""
        return ()

    def warm_up(self, scn, roles: Sequence[str] = ROLE_NAMES, kind: Optional[str] = None) -> None:
        """Compile (or load from the cache) the kernels of the named roles.

        Runs one step on throw-away role objects, so a realtime loop does not wait
        for the JIT. The controller's inputs come from a throw-away plant and
        reference.
        """
        need = set(roles)
        plant = ref = None
        if need & {'plant', 'controller', 'sensors'}:
            plant = self.plant(scn)
        if need & {'reference', 'controller'}:
            ref = self.reference(scn)
        v = np.zeros(len(scn.actuator_names))
        if plant is not None:
            x, y, y_dot = self.sensors(scn).step(*plant.state())
        if 'controller' in need:
            r = ref.step()
            ctrl = self.controller(scn, kind)
            v, _ = ctrl.step(np.array(x), np.array(y), np.array(y_dot), *map(np.array, r))
            ctrl.estimate_norms()
            # the controller node holds invalid sensor samples (its first state compiled
            # this kernel: a 0.55 s stall at a realtime start on a fresh cache)
            from .sensors import SensorHold
            SensorHold(1).apply(np.zeros(1), np.ones(1, dtype=np.bool_))
        elif ref is not None:
            ref.step()
        u = v
        if 'actuators' in need:
            u = self.actuators(scn).step(np.array(v))
        if 'plant' in need:
            plant.step(np.array(u))


#: the plant role's step status for a step that went well (any other code ends the run)
PLANT_OK = 0
