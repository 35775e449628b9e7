"""The cooperating manipulators as an ftc_ros plug-in (:class:`ftc_ros.core.system.System`).

m planar arms holding one object, adaptive failure compensation in task space
(``docs/cooperating_arms.md``).
"""
from __future__ import annotations

from typing import Dict, Optional

from ...core.system import System, ViewerTopic


class CooperatingArmsSystem(System):
    """Cooperating multiple manipulators, adaptive failure compensation in task space."""

    name = 'cooperating_arms'
    title = 'cooperating manipulators holding one object, task-space adaptive compensation'
    baselines = {'computed_torque': 'computed torque'}

    @property
    def schema(self):
        """The params-file keys (:data:`scenario.ARMS_SCHEMA`)."""
        from .scenario import ARMS_SCHEMA
        return ARMS_SCHEMA

    def build_scenario(self, params, file='<memory>', text=''):
        """:class:`scenario.ArmsScenario` from a flat parameter dict."""
        from .scenario import build_arms_scenario
        return build_arms_scenario(params, file, text)

    def plant(self, scn):
        """Object + arms dynamics role (RK4)."""
        from .engine import ArmsPlantRole
        return ArmsPlantRole(scn)

    def reference(self, scn):
        """Quintic move of the object."""
        from .engine import ArmsReferenceRole
        return ArmsReferenceRole(scn)

    def controller(self, scn, kind: Optional[str] = None):
        """Task-space adaptive law (eq. (13)-(16)) or the computed-torque baseline."""
        from .engine import ArmsControllerRole
        return ArmsControllerRole(scn, kind)

    def signal_sizes(self, scn) -> Dict[str, int]:
        """x: pose and velocity (6), y and y_dot: the pose (3), reference: 3 each."""
        return {'x': 6, 'y': 3, 'y_dot': 3, 'r': 3, 'y_m': 3, 'y_m_dot': 3, 'y_m_ddot': 3}

    def run_offline(self, scn, kind=None, duration=None):
        """The compiled offline engine (:func:`engine.run_offline`)."""
        from .engine import run_offline
        return run_offline(scn, kind=kind, duration=duration)

    def check(self, scn):
        """Reach and singularity along the path, the pattern set, every scheduled pattern."""
        from .engine import check_arms_scenario
        rep = check_arms_scenario(scn)
        rep.general.extend(self.sensor_problems(scn))
        return rep

    def pattern_checker(self, scn):
        """Refuses patterns the law does not carry (pruned, too many failures)."""
        from .engine import pattern_checker
        return pattern_checker(scn)

    def metrics(self, result):
        """Object position error metrics."""
        from .report import object_error_metrics
        return object_error_metrics(result)

    def report_figures(self, result, baselines):
        """object_errors.png and joint_torques.png."""
        from .report import plot_joint_torques, plot_object_errors
        return [('object_errors.png',
                 lambda p: plot_object_errors(result, p, baselines=baselines)),
                ('joint_torques.png', lambda p: plot_joint_torques(result, p))]

    def viewer_topics(self, scn):
        """joint_states and object/pose for RViz / Foxglove."""
        from .messages import joint_state, object_pose
        return (ViewerTopic('joint_states', 'sensor_msgs/msg/JointState', joint_state),
                ViewerTopic('object/pose', 'geometry_msgs/msg/PoseStamped', object_pose))

    def joint_interface(self, scn):
        """The arms as a joint-level robot, for ``graph.interface: ros2_control``.

        Joint names (actuator order), the plant's joint states, and the controller's
        object state from joint states through the grasp (:mod:`.joints`).
        """
        from .joints import ArmsJoints
        return ArmsJoints(scn)


SYSTEM = CooperatingArmsSystem()
