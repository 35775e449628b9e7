"""ftc_ros's Fast DDS profile (:mod:`ftc_ros.fastdds`): written for the node processes, in effect.

The profile shortens the shared-memory ports' health check (a stall of up to 333 ms in a
process of the graph after a respawn: docs/architecture.md). Here: the launcher's
environment carries it unless the user has a set-up of their own; the exposure rule does
not count it as wider, while any other profile still is; and a participant started with
it really runs its ports on the shorter timeout (its idle shared-memory listeners wake
every 100 ms instead of every 333 ms), which the default set-up does not.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

from ftc_ros.fastdds import (HEALTHY_CHECK_TIMEOUT_MS, PROFILE_NAME, PROFILE_TEXT,
                             PROFILE_VARIABLE, fastdds_info, give_profile, is_own_profile,
                             user_profile)
from ftc_ros.launch import graph_env
from ftc_ros.nodes.common import DEFAULT_PROFILE_FILE, exposure

LOCAL = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def test_the_launcher_gives_its_profile_to_the_nodes(tmp_path, monkeypatch):
    for var in (PROFILE_VARIABLE, 'FASTRTPS_DEFAULT_PROFILES_FILE', 'ROS_DISCOVERY_SERVER'):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)
    env = graph_env(17, tmp_path / 'run')
    path = tmp_path / 'run' / PROFILE_NAME
    assert env[PROFILE_VARIABLE] == str(path) and path.read_text() == PROFILE_TEXT
    assert f'<healthy_check_timeout_ms>{HEALTHY_CHECK_TIMEOUT_MS}<' in PROFILE_TEXT
    assert fastdds_info(env) == {'profile': str(path),
                                 'healthy_check_timeout_ms': HEALTHY_CHECK_TIMEOUT_MS}
    # the exposure rule (run before a node serves ~/inject): not wider
    wider, reason = exposure(env, cwd=str(tmp_path))
    assert not wider and "only ftc_ros's shared-memory one" in reason, reason
    assert PROFILE_VARIABLE not in graph_env(17)        # no run directory: no profile


def test_a_profile_of_the_users_wins_and_stays_wider(tmp_path, monkeypatch):
    mine = tmp_path / 'mine.xml'
    mine.write_text(PROFILE_TEXT.replace(str(HEALTHY_CHECK_TIMEOUT_MS), '1000'))
    env = {**LOCAL, PROFILE_VARIABLE: str(mine)}
    assert give_profile(env, tmp_path / 'run') is None
    assert env[PROFILE_VARIABLE] == str(mine) and not (tmp_path / 'run').exists()
    assert fastdds_info(env) == {'user_setup': f'{PROFILE_VARIABLE}={mine}'}
    wider, reason = exposure(env, cwd=str(tmp_path))
    assert wider and f'{PROFILE_VARIABLE}={mine}' in reason, reason
    # a discovery server, or the working directory's profile, is the user's too
    env = {**LOCAL, 'ROS_DISCOVERY_SERVER': '10.0.0.2:11811'}
    assert give_profile(env, tmp_path / 'run') is None and PROFILE_VARIABLE not in env
    (tmp_path / DEFAULT_PROFILE_FILE).write_text('<dds/>')
    monkeypatch.chdir(tmp_path)
    assert user_profile(dict(LOCAL)) == str((tmp_path / DEFAULT_PROFILE_FILE).resolve())
    assert give_profile(dict(LOCAL), tmp_path / 'run') is None
    # ours, edited by hand, is no longer ours
    ours = give_profile(dict(LOCAL, SKIP_DEFAULT_XML_FILE='1'), tmp_path / 'run2')
    assert ours is not None and is_own_profile(str(ours))
    ours.write_text(PROFILE_TEXT + ' ')
    assert not is_own_profile(str(ours))
    assert exposure({**LOCAL, PROFILE_VARIABLE: str(ours)}, cwd=str(tmp_path / 'run2'))[0]
    assert not is_own_profile(str(tmp_path / 'missing.xml'))


#: a participant, idle for 3 s: voluntary context switches of each of its shared-memory
#: listener threads (Fast DDS names them dds.shm.<port>) over the last 2 s
CHILD = r"""
import glob, json, os, time
import rclpy
rclpy.init()
node = rclpy.create_node('fastdds_probe')
def switches():
    out = {}
    for f in glob.glob(f'/proc/{os.getpid()}/task/*/status'):
        st = dict(l.split(':\t', 1) for l in open(f).read().splitlines() if ':\t' in l)
        name = st['Name'].strip()
        if name.startswith('dds.shm.') and name != 'dds.shm.wdog':
            out[name] = out.get(name, 0) + int(st['voluntary_ctxt_switches'])
    return out
time.sleep(1.0)
a = switches()
time.sleep(2.0)
b = switches()
print(json.dumps({k: b[k] - a.get(k, 0) for k in b}))
node.destroy_node()
rclpy.shutdown()
"""


def _listener_wakes(env, domain_id: int) -> dict:
    """Wake-ups of the child's listeners on its own ports: those of its domain's range.

    (RTPS ports: 7400 + 250 * domain + offsets; a port outside the range, such as the
    host-wide discovery port, may have been made by another process, with its timeouts.)
    """
    out = subprocess.run([sys.executable, '-c', CHILD], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    wakes = json.loads(out.stdout.strip().splitlines()[-1])
    low = 7400 + 250 * domain_id
    return {k: n for k, n in wakes.items() if low <= int(k.rsplit('.', 1)[1]) < low + 250}


def test_a_participant_with_the_profile_runs_the_shorter_health_check(tmp_path, domain_id):
    base = {k: v for k, v in os.environ.items()
            if k not in (PROFILE_VARIABLE, 'FASTRTPS_DEFAULT_PROFILES_FILE')}
    base.update(LOCAL, SKIP_DEFAULT_XML_FILE='1')
    with_profile = dict(base)
    give_profile(with_profile, tmp_path)
    ours = _listener_wakes(with_profile, domain_id)
    default = _listener_wakes(base, domain_id)
    # an idle listener wakes once per wait timeout: 100 ms with the profile (20 in 2 s),
    # 333 ms without (6); the counts leave room for a loaded machine either way
    assert ours and default, (ours, default)
    assert min(ours.values()) >= 12, ours
    assert max(default.values()) <= 10, default
