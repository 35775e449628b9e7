"""The mode and source codes of failures: the one table every module uses.

They are the constants of ``ftc_msgs/msg/FailureEvent`` (``MODE_*``,
``SOURCE_*``; a test compares them with the ``.msg`` file). No numba, no
ROS: the command line and the bag reader import this without the kernels.
"""
from __future__ import annotations

HEALTHY, STUCK, LOCK_IN_PLACE, FLOAT, HARD_OVER, LOSS_OF_EFFECTIVENESS = range(6)
#: actuator modes of issue 12: first-order lag (value = tau), rate limit (value = rate)
LAG, RATE_LIMIT = 6, 7
#: sensor modes (``stuck`` and ``healthy`` are shared with the actuators)
BIAS, DRIFT, SCALE, NOISE, GARBAGE, DELAYED, SLOW, DROPOUT = range(8, 16)
#: a wrapper: its ``inner_mode`` switched on and off (period and duty, or seeded random)
INTERMITTENT = 16

MODE_NAMES = ['healthy', 'stuck', 'lock', 'float', 'hardover', 'loe', 'lag', 'rate_limit',
              'bias', 'drift', 'scale', 'noise', 'garbage', 'delayed', 'slow', 'dropout',
              'intermittent']
MODE_ALIASES = {
    'healthy': HEALTHY, 'stuck': STUCK, 'lock': LOCK_IN_PLACE, 'lock_in_place': LOCK_IN_PLACE,
    'float': FLOAT, 'hardover': HARD_OVER, 'hard_over': HARD_OVER, 'loe': LOSS_OF_EFFECTIVENESS,
    'loss_of_effectiveness': LOSS_OF_EFFECTIVENESS, 'lag': LAG, 'rate_limit': RATE_LIMIT,
    'rate-limit': RATE_LIMIT, 'bias': BIAS, 'drift': DRIFT, 'scale': SCALE, 'noise': NOISE,
    'garbage': GARBAGE, 'delayed': DELAYED, 'delay': DELAYED, 'slow': SLOW,
    'dropout': DROPOUT, 'intermittent': INTERMITTENT,
}
#: modes in which the actuator no longer follows the command (sigma = 1)
FAILED_MODES = (STUCK, LOCK_IN_PLACE, FLOAT, HARD_OVER)
#: the modes an actuator takes (INTERMITTENT wraps one of the others)
ACTUATOR_MODES = (HEALTHY, STUCK, LOCK_IN_PLACE, FLOAT, HARD_OVER, LOSS_OF_EFFECTIVENESS, LAG,
                  RATE_LIMIT, INTERMITTENT)
#: the modes a sensor (a measured signal) takes
SENSOR_MODES = (HEALTHY, STUCK, BIAS, DRIFT, SCALE, NOISE, GARBAGE, DELAYED, SLOW, DROPOUT,
                INTERMITTENT)

#: what an event concerns (``FailureEvent.target``): a fault of an actuator or a sensor, or
#: a node of the graph that died or was restarted (the launcher's record; not injectable)
TARGET_ACTUATOR, TARGET_SENSOR, TARGET_NODE = 0, 1, 2
TARGET_NAMES = ['actuator', 'sensor', 'node']

SOURCE_SCHEDULE, SOURCE_SERVICE, SOURCE_WATCHDOG, SOURCE_EXPIRED, SOURCE_LAUNCHER = range(5)
SOURCE_NAMES = ['schedule', 'service', 'watchdog', 'expired', 'launcher']

#: what happened to a node (``FailureEvent.node_event`` with target TARGET_NODE)
NODE_DIED, NODE_RESTARTED, NODE_GAVE_UP = 1, 2, 3
NODE_EVENT_NAMES = {NODE_DIED: 'died', NODE_RESTARTED: 'restarted', NODE_GAVE_UP: 'gave up'}


def mode_from_name(name: str) -> int:
    """Mode constant for a mode name; ValueError naming the allowed names."""
    try:
        return MODE_ALIASES[str(name).lower()]
    except KeyError:
        raise ValueError(f'mode: expected one of {", ".join(MODE_NAMES)}, found {name!r}')
