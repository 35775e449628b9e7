"""The Fast DDS profile `ftc-ros run` gives its node processes: a shorter shared-memory check.

Fast DDS's shared-memory transport keeps, per participant, ports (rings of buffer
descriptors in ``/dev/shm``) that listener threads of its process wait on. A process that
opens another's port to send to it first checks that the port's waiting listeners are
alive (``healthy_check``): a listener re-arms a counter whenever it starts waiting and
whenever its wait times out, and a check that finds a counter already verified by a
watchdog sleeps for the port's wait timeout before it looks again. Both timeouts belong
to the port, set by the process that made it: ``healthy_check_timeout_ms`` (1000 by
default) and a wait timeout of a third of it (333 ms). When a killed node's standby takes
over, the launcher forks a new standby, and every process of the graph opens the new
participant's ports; an opening that meets an idle listener waits one wait timeout in the
thread that opens it (a publishing main thread, or a receive thread, whose other messages
then wait too). In the chaos test (realtime 200 Hz, three SIGKILLs) this showed as a
stall of one process's traffic about 1-2 s after a takeover (the new standby's start-up):
0.28-0.33 s with the default, in about one run of four; with the timeout at 300 ms the
same stalls measured 0.10 s (2 in 4 runs), at 150 ms none above 0.05 s in 3 runs
(docs/architecture.md).

:data:`HEALTHY_CHECK_TIMEOUT_MS` is 300 ms, a wait of 100 ms: shorter stalls than the
0.25 s the chaos test allows a gap outside an outage, while a listener must still be
starved of CPU for about 0.3 s before the check takes it for dead (its port is then
rebuilt and messages meanwhile lost; at 150 ms one run of three had a 1 s disruption,
not explained). The cost is the idle listeners' wake-ups: every 100 ms instead of 333 ms.

The profile sets the shared-memory transport only and turns Fast DDS's built-in transports
off; rmw_fastrtps still applies ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (discovery on this
host only) on top of it, so it widens nothing:
:func:`is_own_profile` lets the exposure rule (``nodes/common.py``) tell it from a
profile of the user's. A user's own profile (FASTDDS_DEFAULT_PROFILES_FILE and the
variables beside it, or the working directory's) always wins: the launcher then writes
none.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, MutableMapping, Optional

#: the ports' health-check timeout (ms) in ftc_ros's profile; the wait timeout is a third
HEALTHY_CHECK_TIMEOUT_MS = 300
#: the file name of the profile in a run's directory
PROFILE_NAME = 'fastdds_profile.xml'
#: the variable through which Fast DDS loads a profile
PROFILE_VARIABLE = 'FASTDDS_DEFAULT_PROFILES_FILE'

PROFILE_TEXT = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by ftc-ros run (ftc_ros/fastdds.py): Fast DDS's shared-memory transport with a
     {HEALTHY_CHECK_TIMEOUT_MS} ms port health check instead of 1000 ms; nothing else -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ftc_ros_shm</transport_id>
        <type>SHM</type>
        <healthy_check_timeout_ms>{HEALTHY_CHECK_TIMEOUT_MS}</healthy_check_timeout_ms>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ftc_ros" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>ftc_ros_shm</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def is_own_profile(path: str) -> bool:
    """True when ``path`` is a file whose text is exactly :data:`PROFILE_TEXT`."""
    try:
        return Path(path).read_text() == PROFILE_TEXT
    except (OSError, UnicodeDecodeError, ValueError):
        return False


def user_profile(env: Mapping[str, str], cwd: Optional[str] = None) -> Optional[str]:
    """The Fast DDS set-up of the user's that ``env`` (and the working directory) hands over.

    None when there is none, or when the only one is ftc_ros's own profile.
    """
    from .nodes.common import DEFAULT_PROFILE_FILE, PROFILE_VARIABLES
    for var in PROFILE_VARIABLES:
        value = env.get(var, '').strip()
        if value and not (var == PROFILE_VARIABLE and is_own_profile(value)):
            return f'{var}={value}'
    if env.get('SKIP_DEFAULT_XML_FILE', '') != '1':
        path = Path(cwd or '.') / DEFAULT_PROFILE_FILE
        if path.is_file():
            return str(path.resolve())
    return None


def give_profile(env: MutableMapping[str, str], directory: Path) -> Optional[Path]:
    """Write the profile into ``directory`` and name it in ``env``, unless the user has one.

    Returns the profile's path, or None when ``env`` already hands Fast DDS a set-up of
    the user's (which then applies unchanged).
    """
    if user_profile(env) is not None:
        return None
    path = Path(directory) / PROFILE_NAME
    if not is_own_profile(str(path)):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(PROFILE_TEXT)
    env[PROFILE_VARIABLE] = str(path)
    return path


def fastdds_info(env: Mapping[str, str]) -> dict:
    """What run.json says of the Fast DDS set-up the node processes had."""
    path = env.get(PROFILE_VARIABLE, '').strip()
    if path and is_own_profile(path):
        return {'profile': path, 'healthy_check_timeout_ms': HEALTHY_CHECK_TIMEOUT_MS}
    return {'user_setup': user_profile(env)}
