"""Find and remove Fast DDS shared-memory files that no live process owns.

Fast DDS 3.x leaves files in /dev/shm when a process is SIGKILLed, in groups sharing a base
name: a segment ``fastdds_<16 chars>`` with its lock file ``<segment>_el``; a port
``fastdds_port<N>`` with lock files ``<port>_el`` (ReadExclusive listener) and/or ``<port>_sl``
(ReadShared listeners) and its named mutex, the POSIX semaphore ``sem.<port>_mutex``.
A live owner holds a BSD ``flock`` on each lock file, ``LOCK_EX`` on ``_el``
(``src/cpp/utils/shared_memory/RobustExclusiveLock.hpp``) and ``LOCK_SH`` on ``_sl``
(``RobustSharedLock.hpp``). ``Port::is_zombie`` (``src/cpp/rtps/transport/shared_mem/
SharedMemGlobal.hpp``) and ``fastdds shm clean`` (``tools/fastdds/shm/clean.py``) call a lock
file free, hence its group a zombie, when ``flock(LOCK_EX | LOCK_NB)`` on it succeeds. flock
locks belong to open files, not processes, so the probe also sees the caller's own locks.
"""
from __future__ import annotations

import fcntl
import os
import re
import time

SHM_DIR = '/dev/shm'
LOCK_MIN_AGE_S = 1.0  # a newer lock file may be between its creator's open() and flock()
UNLOCKED_MIN_AGE_S = 10.0  # a newer group without lock files may still be being set up
#: Fast DDS's port numbers: PB + DG * domain + offset, the offset below DG (RTPS 9.6.1.1)
PORT_BASE, DOMAIN_GAIN = 7400, 250

_NAME = re.compile(r'^(?:sem\.(fastdds_port\d+)_mutex|(fastdds_(?:port\d+|[0-9a-z]{16}))'
                   r'(?:_el|_sl)?)$')


def fastdds_files(root: str = SHM_DIR) -> set[str]:
    """Names of the Fast DDS files (``fastdds_*``, ``sem.fastdds_*``) in *root*."""
    try:
        names = os.listdir(root)
    except FileNotFoundError:
        return set()
    return {n for n in names if n.startswith(('fastdds_', 'sem.fastdds_'))}


def domain_ports(domain_id: int) -> range:
    """The port numbers (UDP and shared memory) of the participants of ``domain_id``."""
    first = PORT_BASE + DOMAIN_GAIN * int(domain_id)
    return range(first, first + DOMAIN_GAIN)


def _mapped(root: str, skip_pid: int | None = None) -> set[str]:
    """Names of files in *root* that a live process maps, per ``/proc/<pid>/maps``.

    Processes whose maps cannot be read are skipped: they run as other users, whose files in
    the sticky /dev/shm we could not delete anyway; so is ``skip_pid``.
    """
    prefix, found = os.path.join(os.path.realpath(root), ''), set()
    for pid in filter(str.isdigit, os.listdir('/proc')):
        if skip_pid is not None and int(pid) == skip_pid:
            continue
        try:
            with open(f'/proc/{pid}/maps') as maps:
                for line in maps:
                    if (i := line.find(prefix)) >= 0:
                        found.add(line[i + len(prefix):].rstrip('\n').removesuffix(' (deleted)'))
        except OSError:
            continue
    return found


def _try_lock(path: str) -> int | None:
    """A descriptor of *path* holding ``flock(LOCK_EX)``, or None if anyone holds a lock on it.

    Never blocks (``LOCK_NB``), never creates the file; closing the descriptor drops the lock.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _claim(root: str, members: list[str], mapped: set[str], now: float,
           ended: bool = False) -> list[int] | None:
    """Locks of a stale group, held by us; None when the group may belong to a live process.

    ``ended``: the group's processes have all ended, so a group without lock files needs no
    minimum age.
    """
    locks = [n for n in members if n.endswith(('_el', '_sl'))]
    min_age = LOCK_MIN_AGE_S if locks else 0.0 if ended else UNLOCKED_MIN_AGE_S
    try:
        if not mapped.isdisjoint(members) or any(
                now - os.stat(os.path.join(root, n)).st_mtime < min_age for n in locks or members):
            return None
    except FileNotFoundError:
        return None
    fds = []
    for name in locks:
        if (fd := _try_lock(os.path.join(root, name))) is None:
            for held in fds:
                os.close(held)
            return None
        fds.append(fd)
    return fds


def _stale_groups(root: str, after_run: int | None = None):
    """Yield each stale group's file names while holding its locks (dropped on resume)."""
    groups: dict[str, list[str]] = {}
    for name in fastdds_files(root):
        if m := _NAME.match(name):
            groups.setdefault(m[1] or m[2], []).append(name)
    mapped = _mapped(root, skip_pid=os.getpid() if after_run is not None else None)
    ended = domain_ports(after_run) if after_run is not None else range(0)
    now = time.time()
    for key, members in sorted(groups.items()):
        port = int(key[len('fastdds_port'):]) if key.startswith('fastdds_port') else -1
        if (fds := _claim(root, members, mapped, now, port in ended)) is None:
            continue
        try:
            yield sorted(members)
        finally:
            for fd in fds:
                os.close(fd)


def stale_fastdds_files(root: str = SHM_DIR, after_run: int | None = None) -> list[str]:
    """Fast DDS files in *root* that belong to no live process, group by group.

    A group with lock files is stale when each can be ``flock``-ed ``LOCK_EX | LOCK_NB`` (the
    Fast DDS rule; the probe lock is dropped at once). Stricter than Fast DDS, a group is kept
    while a live process maps a member or a lock file is under ``LOCK_MIN_AGE_S`` old; a group
    with no lock file (a port left without one, a lone ``sem.<port>_mutex``; ``fastdds shm
    clean`` never removes those) is stale once nobody maps it and all of it is
    ``UNLOCKED_MIN_AGE_S`` old. Names of other forms are never reported.

    ``after_run``: the domain id of a run whose participants, the caller's aside, have all
    ended (the launcher, after its nodes). Then what the caller itself maps does not count
    (Fast DDS can keep a segment it received from mapped after its participant is gone;
    a killed node's segment stayed behind after one chaos run, probably so), and a port
    of that domain without lock files needs no minimum age: such a port is made during
    the shutdown, by a participant sending to one whose owner had just removed it.
    """
    return [name for members in _stale_groups(root, after_run) for name in members]


def clean_stale_fastdds(root: str = SHM_DIR, after_run: int | None = None) -> list[str]:
    """Remove the files :func:`stale_fastdds_files` reports; return the names removed.

    A group is unlinked while its probe locks are still held, so that a process starting up
    cannot lock and reuse it meanwhile; files that vanish meanwhile are skipped.
    """
    removed = []
    for members in _stale_groups(root, after_run):
        for name in members:
            try:
                os.unlink(os.path.join(root, name))
            except FileNotFoundError:
                continue
            removed.append(name)
    return removed
