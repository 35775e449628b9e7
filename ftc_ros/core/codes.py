"""The mode and source codes of failures: the one table every module uses.

They are the constants of ``ftc_msgs/msg/FailureEvent`` (``MODE_*``,
``SOURCE_*``; a test compares them with the ``.msg`` file). No numba, no
ROS: the command line and the bag reader import this without the kernels.
"""
from __future__ import annotations

HEALTHY, STUCK, LOCK_IN_PLACE, FLOAT, HARD_OVER, LOSS_OF_EFFECTIVENESS = range(6)

MODE_NAMES = ['healthy', 'stuck', 'lock', 'float', 'hardover', 'loe']
MODE_ALIASES = {
    'healthy': HEALTHY, 'stuck': STUCK, 'lock': LOCK_IN_PLACE, 'lock_in_place': LOCK_IN_PLACE,
    'float': FLOAT, 'hardover': HARD_OVER, 'hard_over': HARD_OVER, 'loe': LOSS_OF_EFFECTIVENESS,
    'loss_of_effectiveness': LOSS_OF_EFFECTIVENESS,
}
#: modes in which the actuator no longer follows the command (sigma = 1)
FAILED_MODES = (STUCK, LOCK_IN_PLACE, FLOAT, HARD_OVER)

SOURCE_SCHEDULE, SOURCE_SERVICE, SOURCE_WATCHDOG, SOURCE_EXPIRED = range(4)
SOURCE_NAMES = ['schedule', 'service', 'watchdog', 'expired']


def mode_from_name(name: str) -> int:
    """Mode constant for a mode name; ValueError naming the allowed names."""
    try:
        return MODE_ALIASES[str(name).lower()]
    except KeyError:
        raise ValueError(f'mode: expected one of {", ".join(MODE_NAMES)}, found {name!r}')
