"""ftc_ros.shm: stale Fast DDS shared-memory files are found and removed, live ones kept."""
from __future__ import annotations

import fcntl
import importlib.util
import mmap
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ftc_ros import shm

SEG_LIVE, SEG_DEAD, SEG_YOUNG = 'fastdds_' + 'a' * 16, 'fastdds_' + 'b' * 16, 'fastdds_' + 'c' * 16

# A child that flocks each PATH (MODE ex|sh), prints 'locked' and holds until stdin closes.
HOLDER = r"""
import fcntl, os, sys
fds = []
for arg in sys.argv[1:]:
    mode, path = arg.split(':', 1)
    fd = os.open(path, os.O_RDONLY)
    fcntl.flock(fd, {'ex': fcntl.LOCK_EX, 'sh': fcntl.LOCK_SH}[mode] | fcntl.LOCK_NB)
    fds.append(fd)
print('locked', flush=True)
sys.stdin.read()
"""

# A ROS 2 process with a publisher and a subscription on one topic (Fast DDS SHM transport).
PUBSUB = r"""
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('shm_probe')
pub = node.create_publisher(String, 'shm_probe', 10)
sub = node.create_subscription(String, 'shm_probe', lambda msg: None, 10)
print('ready', flush=True)
rclpy.spin(node)
"""


def make(root: Path, *names: str, age: float = 60.0) -> None:
    for name in names:
        (root / name).write_bytes(b'')
        t = time.time() - age
        os.utime(root / name, (t, t))


def wait_line(proc: subprocess.Popen, want: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], deadline - time.monotonic())
        if not ready:
            break
        line = proc.stdout.readline()
        if not line:
            pytest.fail(f'child exited (rc {proc.wait()}) before printing {want!r}')
        if line.strip() == want:
            return
    pytest.fail(f'no {want!r} from the child within {timeout} s')


def start(code: str, *args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-c', code, *args], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, **(env or {})}, start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    proc.kill()
    proc.wait(10)
    for f in (proc.stdin, proc.stdout):
        f.close()


def test_fastdds_files_lists_only_fastdds_names(tmp_path):
    make(tmp_path, SEG_DEAD, 'fastdds_port7_el', 'sem.fastdds_port7_mutex', 'other', 'sem.x')
    assert shm.fastdds_files(tmp_path) == {SEG_DEAD, 'fastdds_port7_el',
                                           'sem.fastdds_port7_mutex'}
    assert shm.fastdds_files(tmp_path / 'missing') == set()
    assert shm.stale_fastdds_files(tmp_path / 'missing') == []


def test_locked_groups_kept_and_free_ones_removed(tmp_path):
    live = {SEG_LIVE, SEG_LIVE + '_el',
            'fastdds_port1', 'fastdds_port1_el', 'sem.fastdds_port1_mutex',  # ReadExclusive
            'fastdds_port2', 'fastdds_port2_sl', 'sem.fastdds_port2_mutex',  # ReadShared
            'fastdds_port3', 'fastdds_port3_el', 'fastdds_port3_sl'}  # _el free, _sl held
    dead = {SEG_DEAD, SEG_DEAD + '_el',
            'fastdds_port4', 'fastdds_port4_el', 'sem.fastdds_port4_mutex',
            'fastdds_port5', 'fastdds_port5_sl', 'sem.fastdds_port5_mutex',
            'fastdds_port6', 'sem.fastdds_port6_mutex',  # no lock file left, nobody maps it
            'sem.fastdds_port7_mutex'}  # port gone
    make(tmp_path, *live, *dead, 'fastdds_unknown_kind', 'unrelated')
    make(tmp_path, SEG_YOUNG, SEG_YOUNG + '_el', 'fastdds_port8', age=-30)  # just created
    held = ['ex:' + str(tmp_path / n) for n in (SEG_LIVE + '_el', 'fastdds_port1_el')]
    held += ['sh:' + str(tmp_path / n) for n in ('fastdds_port2_sl', 'fastdds_port3_sl')]
    holder = start(HOLDER, *held)
    try:
        wait_line(holder, 'locked')
        assert sorted(shm.stale_fastdds_files(tmp_path)) == sorted(dead)
        assert sorted(shm.clean_stale_fastdds(tmp_path)) == sorted(dead)
        assert {p.name for p in tmp_path.iterdir()} == live | {
            SEG_YOUNG, SEG_YOUNG + '_el', 'fastdds_port8', 'fastdds_unknown_kind', 'unrelated'}
        assert holder.poll() is None
    finally:
        stop(holder)
    # Its owner gone, each live group is stale now (the young ones are still spared).
    assert set(shm.clean_stale_fastdds(tmp_path)) == live


def test_probe_releases_its_lock_and_sees_own_locks(tmp_path):
    make(tmp_path, SEG_DEAD, SEG_DEAD + '_el', SEG_LIVE, SEG_LIVE + '_el')
    fd = os.open(tmp_path / (SEG_LIVE + '_el'), os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # held by this very process
        assert shm.stale_fastdds_files(tmp_path) == [SEG_DEAD, SEG_DEAD + '_el']
        probe = os.open(tmp_path / (SEG_DEAD + '_el'), os.O_RDONLY)
        try:
            fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)  # raises if it was kept
        finally:
            os.close(probe)
    finally:
        os.close(fd)


def test_mapped_files_are_kept(tmp_path):
    make(tmp_path, 'fastdds_port9', 'sem.fastdds_port9_mutex', SEG_DEAD, SEG_DEAD + '_el')
    (tmp_path / 'fastdds_port9').write_bytes(b'\0' * 4096)
    os.utime(tmp_path / 'fastdds_port9', (time.time() - 60,) * 2)
    with open(tmp_path / 'fastdds_port9', 'r+b') as f, mmap.mmap(f.fileno(), 4096):
        assert shm.stale_fastdds_files(tmp_path) == [SEG_DEAD, SEG_DEAD + '_el']
    assert shm.stale_fastdds_files(tmp_path) == [
        SEG_DEAD, SEG_DEAD + '_el', 'fastdds_port9', 'sem.fastdds_port9_mutex']


def test_after_run_young_ports_of_its_domain_and_own_maps_count_as_stale(tmp_path):
    # Domain 3's ports are 8150-8399. A port made at the run's shutdown (no lock file, one
    # second old) is stale after that run (domain 3), not after another's (5); a young port
    # of domain 4 is stale after neither. A dead owner's segment that this process maps is
    # stale after a run only.
    assert shm.domain_ports(3) == range(8150, 8400)
    mine = ['fastdds_port8161', 'sem.fastdds_port8161_mutex']
    other = ['fastdds_port8411', 'sem.fastdds_port8411_mutex']
    make(tmp_path, *mine, *other, age=1.0)
    make(tmp_path, SEG_DEAD, SEG_DEAD + '_el')
    (tmp_path / SEG_DEAD).write_bytes(b'\0' * 4096)
    with open(tmp_path / SEG_DEAD, 'r+b') as f, mmap.mmap(f.fileno(), 4096):
        assert shm.stale_fastdds_files(tmp_path) == []
        assert shm.stale_fastdds_files(tmp_path, after_run=5) == [SEG_DEAD, SEG_DEAD + '_el']
        assert sorted(shm.clean_stale_fastdds(tmp_path, after_run=3)) == sorted(
            [SEG_DEAD, SEG_DEAD + '_el', *mine])
    assert {p.name for p in tmp_path.iterdir()} == set(other)


def flock_free(path: Path) -> bool:
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    finally:
        os.close(fd)


def base(name: str) -> str:
    name = name.removeprefix('sem.').removesuffix('_mutex')
    return name.removesuffix('_el').removesuffix('_sl')


def shm_files_of(pid: int) -> set[str]:
    """The /dev/shm Fast DDS files a process maps or has open."""
    names = set()
    for line in Path(f'/proc/{pid}/maps').read_text().splitlines():
        if '/dev/shm/' in line:
            names.add(line.split('/dev/shm/', 1)[1].removesuffix(' (deleted)'))
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        target = os.readlink(fd) if fd.is_symlink() else ''
        if target.startswith('/dev/shm/'):
            names.add(target[len('/dev/shm/'):])
    return {n for n in names if n.startswith(('fastdds_', 'sem.fastdds_'))}


@pytest.mark.skipif(importlib.util.find_spec('rclpy') is None, reason='needs rclpy')
def test_real_process_files_stale_only_after_sigkill():
    before = shm.fastdds_files()
    stale_before = set(shm.stale_fastdds_files())
    proc = start(PUBSUB, env={'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                              'ROS_DOMAIN_ID': '219', 'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'})
    try:
        wait_line(proc, 'ready')
        owned = shm_files_of(proc.pid)
        # What it created (other processes on this machine may create files meanwhile).
        new = {n for n in shm.fastdds_files() - before if base(n) in {base(o) for o in owned}}
        assert any(n.endswith('_el') for n in new), sorted(new)
        # Let its lock files pass LOCK_MIN_AGE_S, so that only the lock keeps them live.
        locks = [Path('/dev/shm', n) for n in owned if n.endswith(('_el', '_sl'))]
        deadline = time.monotonic() + 10
        while any(time.time() - p.stat().st_mtime <= shm.LOCK_MIN_AGE_S for p in locks):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert not owned & set(shm.stale_fastdds_files()), sorted(owned)
        assert not any(flock_free(p) for p in locks)  # Fast DDS holds a flock on each
        assert proc.poll() is None
    finally:
        stop(proc)
    assert all(flock_free(p) for p in locks)
    assert new <= set(shm.stale_fastdds_files()), sorted(new)
    removed = set(shm.clean_stale_fastdds())
    assert new <= removed
    assert not removed & (before - stale_before), sorted(removed & before)
    assert not new & shm.fastdds_files()
