"""Message mapping of the manipulators for viewers: joint states and the object pose.

Only plant_sim calls these (through :meth:`System.viewer_topics`); the message
classes are imported when a message is built, so the numerics never import ROS.
"""
from __future__ import annotations

import math


def joint_state(plant_role, y, stamp):
    """sensor_msgs/JointState of every joint, in actuator order."""
    from sensor_msgs.msg import JointState
    names, q, dq = plant_role.joint_states()
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(a) for a in q]
    msg.velocity = [float(a) for a in dq]
    return msg


def object_pose(plant_role, y, stamp):
    """geometry_msgs/PoseStamped of the object's planar pose (x, y, phi) in frame 'world'."""
    from geometry_msgs.msg import PoseStamped
    p = PoseStamped()
    p.header.stamp = stamp
    p.header.frame_id = 'world'
    p.pose.position.x = float(y[0])
    p.pose.position.y = float(y[1])
    p.pose.orientation.z = math.sin(0.5 * float(y[2]))
    p.pose.orientation.w = math.cos(0.5 * float(y[2]))
    return p
