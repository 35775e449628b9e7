"""The arms as a joint-level robot (``graph.interface: ros2_control``): joints in, joints out.

A ros2_control robot offers joint states (``sensor_msgs/JointState``) and takes
joint efforts (``std_msgs/Float64MultiArray``); it knows nothing of the
object. The task-space law needs the object state x = (x_c, x_c'). With the
object held without slipping (the grasp constraint, eq. (4)), that state is a
function of the joint states: for each arm i,

    h_i(q_i) = pi_i(x_c):   phi = th_i,n - psi_i,   p_c = p_e,i - R(phi) o_i,
    J_i q_i' = A_i x_c':    phi' = w_e,i,           p_c' = p_e,i' - (dR(phi)/dphi) o_i phi',

with (p_e,i, th_i,n) the end-effector pose by forward kinematics and
(p_e,i', w_e,i) = J_i q_i' its twist. :class:`ArmsJoints` averages this over
the arms (the plant's closed chain makes them agree to rounding; a real one
averages out small grasp and encoder errors) and unwraps phi against the
previous value (the joint angles, hence th_i,n, are known only modulo 2 pi).

No ROS here: the nodes (``ftc_ros/nodes/ros2_control.py``) move the arrays in
and out of messages. The message builder of ``object/twist`` imports its class
when it builds one, as :mod:`.messages` does.
"""
from __future__ import annotations

import math
from typing import List, Sequence, Tuple

import numpy as np

from ...core.system import ViewerTopic
from .manipulators import GEO_BANGLE, GEO_BX, GEO_BY, GEO_OX, GEO_OY, GEO_PSI


def _wrap(a: float) -> float:
    """The angle a wrapped to (-pi, pi]."""
    b = math.fmod(a + math.pi, 2.0 * math.pi)
    if b <= 0.0:
        b += 2.0 * math.pi
    return b - math.pi


def object_twist(plant_role, y, stamp):
    """geometry_msgs/TwistStamped of the object: (x_c', y_c') linear, phi' angular (z)."""
    from geometry_msgs.msg import TwistStamped
    xd = plant_role.p.x
    t = TwistStamped()
    t.header.stamp = stamp
    t.header.frame_id = 'world'
    t.twist.linear.x = float(xd[3])
    t.twist.linear.y = float(xd[4])
    t.twist.angular.z = float(xd[5])
    return t


class ArmsJoints:
    """The joint-level view of one scenario's arms (see the module docstring).

    ``joint_names``: the joints in actuator order (arm-major, ``actuators.names``);
    :meth:`plant_joints` the plant's joint states in that order;
    :meth:`controller_inputs` the controller's (x, y, y_dot) from joint states.
    """

    def __init__(self, scn):
        from .engine import build_model
        md = build_model(scn)
        self.m, self.n = md.m, md.n
        self.joint_names: List[str] = list(scn.actuator_names)
        self.geo = [[float(v) for v in row] for row in md.geo]
        self.lengths = [[float(v) for v in row] for row in md.lengths]
        #: the previous orientation, for unwrapping (the scenario's initial one at first)
        self.phi = float(scn.x0[2])
        #: extra topics plant_sim publishes under ros2_control (the object's twist; its pose
        #: is a viewer topic already)
        self.topics: Tuple[ViewerTopic, ...] = (
            ViewerTopic('object/twist', 'geometry_msgs/msg/TwistStamped', object_twist),)

    def plant_joints(self, plant_role) -> Tuple[np.ndarray, np.ndarray]:
        """(q, q') of every joint of the plant, in actuator order."""
        _, q, dq = plant_role.joint_states()
        return q, dq

    def object_state(self, q: Sequence[float], dq: Sequence[float]) -> np.ndarray:
        """The object state (x_c, y_c, phi, x_c', y_c', phi') from joint angles and rates.

        q, dq: every joint, in actuator order.
        """
        m, n = self.m, self.n
        px = py = dphi_sum = vx = vy = 0.0
        phis = []
        for i in range(m):
            g = self.geo[i]
            ln = self.lengths[i]
            a = g[GEO_BANGLE]
            ex, ey = g[GEO_BX], g[GEO_BY]
            ths = []
            for k in range(n):
                a += float(q[i * n + k])
                ths.append(a)
                ex += ln[k] * math.cos(a)
                ey += ln[k] * math.sin(a)
            # end-effector twist J_i q_i' (J[0, s] = -sum_{r>=s} l_r sin th_r, J[1, s] = +cos)
            tx = ty = w = 0.0
            sx = sy = 0.0
            for s in range(n - 1, -1, -1):
                sx -= ln[s] * math.sin(ths[s])
                sy += ln[s] * math.cos(ths[s])
                d = float(dq[i * n + s])
                tx += sx * d
                ty += sy * d
                w += d
            phi = self.phi + _wrap(a - g[GEO_PSI] - self.phi)
            c, s_ = math.cos(phi), math.sin(phi)
            ox, oy = g[GEO_OX], g[GEO_OY]
            px += ex - (c * ox - s_ * oy)
            py += ey - (s_ * ox + c * oy)
            # p_e' = p_c' + phi' dR/dphi o  =>  p_c' = p_e' - phi' (-(s ox + c oy), c ox - s oy)
            vx += tx + w * (s_ * ox + c * oy)
            vy += ty - w * (c * ox - s_ * oy)
            dphi_sum += w
            phis.append(phi)
        phi = sum(phis) / m
        self.phi = phi
        return np.array([px / m, py / m, phi, vx / m, vy / m, dphi_sum / m])

    def controller_inputs(self, q, dq) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The controller role's (x, y, y_dot) from joint states: (x, x_c, x_c')."""
        x = self.object_state(q, dq)
        return x, x[0:3].copy(), x[3:6].copy()
