"""``ftc-ros inject | clear | actuators``: the failure injector's services from a shell.

The same calls ``ros2 service call /failure_injector/inject ...`` makes, through
rclpy, for installs without ros2cli. They use the environment's
ROS_DOMAIN_ID (and ROS_AUTOMATIC_DISCOVERY_RANGE, LOCALHOST unless set).
"""
from __future__ import annotations

import os
import sys

from .core.actuators import MODE_NAMES, mode_from_name


def _call(srv_type, name: str, request, timeout: float):
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    rclpy.init(args=[])
    node = rclpy.create_node('ftc_ros_cli')
    try:
        client = node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout):
            print(f'ftc-ros: service {name} not available after {timeout:g} s (is the '
                  f'failure_injector running on ROS_DOMAIN_ID='
                  f'{os.environ.get("ROS_DOMAIN_ID", "0")}?)', file=sys.stderr)
            return None
        fut = client.call_async(request)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=timeout)
        if fut.result() is None:
            print(f'ftc-ros: no answer from {name} within {timeout:g} s', file=sys.stderr)
        return fut.result()
    finally:
        node.destroy_node()
        rclpy.shutdown()


def cmd_inject(args) -> int:
    """Inject a failure (accepted: exit 0; refused: the message and exit 1)."""
    from ftc_msgs.srv import InjectFailure
    req = InjectFailure.Request(actuator=args.actuator, mode=mode_from_name(args.mode),
                                value=float(args.value), now=args.at is None,
                                start_time=float(args.at or 0.0),
                                duration=float(args.duration), force=bool(args.force))
    resp = _call(InjectFailure, f'{args.node}/inject', req, args.timeout)
    if resp is None:
        return 1
    print(('accepted: ' if resp.accepted else 'refused: ') + resp.message)
    return 0 if resp.accepted else 1


def cmd_clear(args) -> int:
    """Repair one actuator or all."""
    from ftc_msgs.srv import ClearFailures
    resp = _call(ClearFailures, f'{args.node}/clear', ClearFailures.Request(
        actuator=args.actuator), args.timeout)
    if resp is None:
        return 1
    print(('ok: ' if resp.accepted else 'refused: ') + resp.message)
    return 0 if resp.accepted else 1


def cmd_actuators(args) -> int:
    """Print the injector's actuators, groups, limits and modes."""
    from ftc_msgs.srv import ListActuators
    resp = _call(ListActuators, f'{args.node}/list', ListActuators.Request(), args.timeout)
    if resp is None:
        return 1
    print(f'{"actuator":12s} {"group":>5s} {"mode":>9s} {"value":>9s} {"since":>9s} '
          f'{"limits":>22s}')
    for i, name in enumerate(resp.names):
        print(f'{name:12s} {resp.groups[i]:5d} {MODE_NAMES[resp.modes[i]]:>9s} '
              f'{resp.values[i]:9.4g} {resp.since[i]:9.4g} '
              f'[{resp.lower_limits[i]:.3g}, {resp.upper_limits[i]:.3g}]')
    print(resp.message)
    return 0
