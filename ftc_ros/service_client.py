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
    from .nodes.common import localhost_default
    localhost_default()         # unset or empty: LOCALHOST, as the nodes do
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


def inject_request(args):
    """The InjectFailure request of ``ftc-ros inject``'s arguments.

    FaultError when a field is outside its domain: nothing is sent then.
    """
    from ftc_msgs.srv import InjectFailure
    from .core.codes import INTERMITTENT, TARGET_ACTUATOR, TARGET_SENSOR
    from .core.faults import FaultError, check_fault
    target = TARGET_SENSOR if args.sensor else TARGET_ACTUATOR
    mode = mode_from_name(args.mode)
    inner = mode_from_name(args.inner) if args.inner else 0
    if args.inner and mode != INTERMITTENT:
        raise FaultError('--inner', 'only with --mode intermittent')
    import math
    for name in ('value2', 'period', 'duty', 'duration'):
        if not math.isfinite(getattr(args, name)):     # NaN or inf anywhere is refused
            raise FaultError(f'--{name}', f'expected a finite number, found '
                                          f'{getattr(args, name)!r}')
    if not 0 <= args.seed < 2 ** 64:
        raise FaultError('--seed', f'expected an integer in [0, 2^64), found {args.seed}')
    try:
        check_fault(target, mode, args.value, args.value2, inner, args.period, args.duty,
                    args.random, float(args.at or 0.0), float(args.duration))
    except FaultError as exc:
        field = {'inner_mode': 'inner', 'start_time': 'at'}.get(exc.field, exc.field)
        raise FaultError(f'--{field}', exc.text) from None
    return InjectFailure.Request(
        actuator=args.actuator or '', sensor=args.sensor or '', target=target, mode=mode,
        value=float(args.value or 0.0), value2=float(args.value2), inner_mode=inner,
        period=float(args.period), duty=float(args.duty), random=bool(args.random),
        seed=int(args.seed), now=args.at is None, start_time=float(args.at or 0.0),
        duration=float(args.duration), force=bool(args.force))


def cmd_inject(args) -> int:
    """Inject a failure (accepted: exit 0; refused: the message and exit 1)."""
    from ftc_msgs.srv import InjectFailure
    from .core.faults import FaultError
    try:
        req = inject_request(args)
    except FaultError as exc:
        print(f'ftc-ros inject: {exc}', file=sys.stderr)
        return 2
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
