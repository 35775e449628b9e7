"""Crash survival (issue 14): checkpoints, ``--respawn``, resume, and the chaos run.

* Each stateful role killed at a known step of a lockstep run (the node SIGKILLs
  itself, FTC_ROS_TEST_DIE_AT) is restarted by the launcher and restores exactly the
  checkpoint it published last: the checkpoint it publishes after the restore
  (``resumed``) equals it entry for entry, and the run goes on to its end.
* The chaos run: 60 s of realtime Kamali at 200 Hz in which the controller is
  SIGKILLed twice and the reference model once, at seeded random times.

The bounds of the chaos test come from measured runs on this machine kind (2 cores;
docs/architecture.md, "Checkpoints and respawn"): with a hot standby the node is back
(death seen to its resumed checkpoint) in 0.10-0.21 s; the error stays well under
E_OUTAGE_MAX during an outage (the plant's unstable mode at +0.5 runs on the
watchdog's held input) and is back in the band it had before the kill within
T_RECOVER_S. Each kill is taken by one of the two standbys per node made before the
start: until 25 December a replacement was forked after each takeover, and its joining
stalled a node of the running graph for ~0.3 s 1.5-3 s later (Fast DDS's shared-memory
health check), which failed about one run in four (a gap no outage covers, or a
divergence). The runs since: docs/architecture.md.
"""
from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import KAMALI, kill_run_leftovers, node_exe
from test_bag import read_rosbags
from test_graph import ftc_ros

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'bench'))
from bench_graph import spare_processes  # noqa: E402

ROLES = ('adaptive_controller', 'reference_model', 'failure_injector')
#: a lockstep run: checkpoints every 100 steps, the node dies at step DIE_AT
LOCKSTEP_SETS = ['scenario.duration=4.0', 'scenario.dt=0.005', 'failures.times=[1.0, 2.5]',
                 'controller.gamma=[50.0, 10.0]']
DIE_AT = 250
#: the chaos run and its bounds (measured: see the module docstring)
CHAOS_SETS = ['scenario.duration=60.0', 'scenario.dt=0.005', 'failures.times=[20.0, 40.0]',
              'controller.gamma=[50.0, 10.0]']
CHAOS_SEED = 14
T_R_MAX_S = 3.0              # death seen -> ready again
E_OUTAGE_MAX = 4.0           # max ||e|| from a kill to 1 s after the node is back
T_RECOVER_S = 6.0            # back within the band it had before the kill, after this long
#: a gap in a node's messages longer than this (s) must lie inside one of its outages
GAP_S = 0.25
#: the launcher dates node events by its own clock (realtime: wall time since the start),
#: up to about this much after the plant's
EVENT_SLACK_S = 0.6


def checkpoints(bag, node):
    from ftc_ros.bag import read_messages
    return [m for _, _, m in read_messages(bag, [f'/{node}/checkpoint'])]


def same_checkpoint(a, b):
    return (list(a.names) == list(b.names) and list(a.offsets) == list(b.offsets)
            and np.array_equal(np.asarray(a.data), np.asarray(b.data)) and a.meta == b.meta
            and a.step == b.step)


@pytest.mark.parametrize('node', ROLES)
def test_a_role_killed_at_a_known_step_resumes_from_its_checkpoint(node, tmp_path, domain_id,
                                                                  compiled_kernels):
    out = tmp_path / 'run'
    proc = ftc_ros('run', KAMALI, '--mode', 'lockstep', '--out', out, '--no-baselines',
                   '--domain-id', domain_id, '--respawn',
                   *[a for s in LOCKSTEP_SETS for a in ('--set', s)],
                   env={'FTC_ROS_TEST_DIE_AT': f'{node}:{DIE_AT}'})
    kill_run_leftovers(out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run = json.loads((out / 'run.json').read_text())
    (rec,) = run['respawn']['restarts']
    assert rec['node'] == node and rec['exit_codes'] == [-9] and rec['resumed'], rec
    # the last checkpoint before the death is that of step 200 (every 0.5 s = 100 steps)
    assert rec['resumed_step'] == 200, rec
    cps = checkpoints(out / 'bag', node)
    before = [c for c in cps if not c.resumed and c.step <= DIE_AT]
    resumed = [c for c in cps if c.resumed]
    # (the first after the first step; the launcher serves the kept one again until the
    # restarted node has it, so step 200 may be there more than once)
    assert sorted({c.step for c in before}) == [1, 100, 200] and len(resumed) == 1
    assert same_checkpoint(before[-1], resumed[0]), 'the restored state is not the checkpoint'
    # and the run went on to its end: every plant step, a command for each
    from ftc_ros.bag import read_messages
    steps = [m.step for _, _, m in read_messages(out / 'bag', ['/plant/state'])]
    assert sorted(set(steps)) == list(range(801))
    cmds = {m.step for _, _, m in read_messages(out / 'bag', ['/actuators/applied'])}
    assert cmds == set(range(800))
    metrics = json.loads((out / 'report' / 'metrics.json').read_text())
    assert metrics['status'] == 'ok', metrics['message']
    assert [e['event'] for e in metrics['node_events']] == ['died', 'restarted']


def test_a_resumed_controller_keeps_its_estimates():
    """resume_to: filters over the gap, theta and the integral as the checkpoint has them."""
    from ftc_ros.scenario import load_scenario
    from ftc_ros.systems import system_of
    for cfg, sets in ((KAMALI, LOCKSTEP_SETS),
                      (KAMALI.parent / 'cooperating_arms.yaml', ['scenario.duration=1.0'])):
        scn = load_scenario(cfg, sets)
        roles = system_of(scn).roles(scn)
        for _ in range(60):
            r = roles.reference.step()
            x, y, y_dot = roles.sensors.step(*roles.plant.state())
            v, _ = roles.controller.step(x, y, y_dot, *r)
            roles.plant.step(roles.actuators.step(v))
        norms = roles.controller.estimate_norms()
        assert np.all(norms > 0)
        gap = roles.controller.get_state()
        roles.controller.resume_to(roles.controller.k + 300)
        assert roles.controller.k == 360
        assert np.array_equal(roles.controller.estimate_norms(), norms)
        # the elapsed-time catch-up (a late state, not a restart) adapts over the gap
        roles.controller.set_state(gap)
        roles.controller.set_step(roles.controller.k + 300)
        r = roles.reference.step()
        x, y, y_dot = roles.sensors.step(*roles.plant.state())
        roles.controller.step(x, y, y_dot, *r)
        assert not np.array_equal(roles.controller.estimate_norms(), norms)


def test_plant_sim_refuses_to_resume(tmp_path, procs, domain_id):
    p = procs.start([node_exe('plant_sim'), '--ros-args', '--params-file', KAMALI, '-p',
                     'graph.resume:=true'], 'plant')
    assert p.wait(60) == 2
    text = p.log.read_text()
    assert 'graph.resume' in text and "run's clock" in text, text


@pytest.mark.parametrize('args, why', [
    (['--compose', '--respawn'], 'without --compose'),
    (['--respawn', '--respawn-nodes', 'plant_sim'], 'plant_sim'),
    (['--respawn-limit', '2'], 'needs --respawn'),
    (['--respawn', '--respawn-limit', '0'], 'at least 1'),
    (['--respawn-standbys', '1'], 'needs --respawn'),
    (['--respawn', '--respawn-standbys', '-1'], '--respawn-standbys: expected 0 to'),
    (['--respawn', '--respawn-limit', '2', '--respawn-standbys', '3'], 'limit (2), found 3'),
])
def test_bad_respawn_options_are_refused(args, why, tmp_path):
    proc = ftc_ros('run', KAMALI, '--mode', 'realtime', '--out', tmp_path / 'x', *args)
    assert proc.returncode == 2 and why in proc.stderr, proc.stderr
    assert not (tmp_path / 'x').exists()


@contextlib.contextmanager
def respawn_run(out, domain_id, sets, extra=()):
    """``ftc-ros run --mode realtime --respawn`` in a child process, from its plant's start.

    On the way out the run is killed if it still runs, and so is what is left of it.
    """
    cmd = [sys.executable, '-m', 'ftc_ros.cli', 'run', str(KAMALI), '--mode', 'realtime',
           '--out', str(out), '--no-baselines', '--domain-id', str(domain_id), '--respawn',
           *extra, *[a for s in sets for a in ('--set', s)]]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        log = out / 'logs' / 'plant_sim.log'
        deadline = time.monotonic() + 120
        while 'start' not in (log.read_text() if log.exists() else '') and \
                time.monotonic() < deadline and run.poll() is None:
            time.sleep(0.02)
        yield run
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        kill_run_leftovers(out)


def _main_thread_wakes(pid):
    """Voluntary context switches of the main thread of ``pid`` so far."""
    with open(f'/proc/{pid}/task/{pid}/status') as fh:
        return int(next(ln for ln in fh if ln.startswith('voluntary_ctxt_switches')).split()[1])


def test_a_dormant_standby_is_not_woken_at_the_control_rate(tmp_path, domain_id,
                                                            compiled_kernels):
    """A realtime run's standby waits for its takeover without a poll of the control rate.

    The standby (a child of the zygote, itself a child of the launcher) is told to take
    over by SIGUSR1, which its sigwait thread turns into a message to the standby itself
    (nodes/checkpoint.py, Standby). Its main thread slept through the run's 200 Hz
    messages already (parked subscriptions), but a 10 ms takeover timer woke it 100 times
    a second; over 2 s of the run (400 steps) it must now wake less than 60 times.
    """
    out = tmp_path / 'run'
    with respawn_run(out, domain_id, CHAOS_SETS[1:] + ['scenario.duration=8.0'],
                     ['--respawn-nodes', 'adaptive_controller',
                      '--respawn-standbys', '1']) as run:
        spares = spare_processes(run.pid)       # the zygote and its children, named by log
        (standby,) = [pid for name, pid in spares.items() if name.startswith('(standby')]
        assert set(spares) == {'(zygote)', f'(standby adaptive_controller {standby})'}, spares
        w0 = _main_thread_wakes(standby)
        time.sleep(2.0)
        wakes = _main_thread_wakes(standby) - w0
        text, _ = run.communicate(timeout=120)
    assert run.returncode == 0, text
    assert wakes < 60, f"the dormant standby's main thread woke {wakes} times in 2 s"


def test_the_zygote_sleeps_while_idle_and_reports_a_killed_child(tmp_path, domain_id,
                                                                 compiled_kernels):
    """The zygote waits on stdin and its SIGCHLD pipe: no look every 20 ms; exits reported."""
    from ftc_ros.zygote import Zygote, ForkedNode
    z = Zygote(KAMALI, dict(os.environ), tmp_path / 'zygote.log')
    try:
        w0 = _main_thread_wakes(z.proc.pid)
        time.sleep(1.0)
        idle = _main_thread_wakes(z.proc.pid) - w0
        child = z.start('reference_model', ['reference_model', '--ros-args', '--params-file',
                                            str(KAMALI)], tmp_path / 'child.log')
        assert isinstance(child, ForkedNode)
        os.kill(child.pid, signal.SIGKILL)
        msg = z._wait(lambda m: m.get('exit') == child.pid, 10.0)
        assert msg['code'] == -signal.SIGKILL and child.poll() == -signal.SIGKILL
    finally:
        z.close()
    assert idle < 10, f'the idle zygote woke {idle} times in 1 s'


def test_the_run_loop_wait_ends_when_a_node_process_ends():
    """wait_any_exit: a process that ends cuts the wait short; one already ended does not."""
    from ftc_ros.launch import wait_any_exit
    done = subprocess.Popen([sys.executable, '-c', 'pass'])
    done.wait()
    quick = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(0.3)'])
    try:
        t0 = time.monotonic()
        wait_any_exit([done, quick], 30.0)
        waited = time.monotonic() - t0
        assert quick.wait(5.0) == 0
        # it ended with the 0.3 s process, not at once for the one that had ended before
        assert 0.3 <= waited < 20.0, waited
        t0 = time.monotonic()
        wait_any_exit([done, quick], 0.2)      # nothing left running: a plain sleep
        assert time.monotonic() - t0 >= 0.2
    finally:
        quick.kill()
        quick.wait()


def chaos_kills(seed):
    """(time, node) of the chaos run's kills: the controller twice, the reference once."""
    rng = random.Random(seed)
    return [(rng.uniform(8.0, 15.0), 'adaptive_controller'),
            (rng.uniform(26.0, 33.0), 'reference_model'),
            (rng.uniform(46.0, 53.0), 'adaptive_controller')]


def run_chaos(out, domain_id, seed=CHAOS_SEED):
    """The chaos run: ftc-ros run --respawn, with SIGKILLs at the seeded times."""
    from ftc_ros.shm import fastdds_files, stale_fastdds_files
    shm_before = fastdds_files()
    kills = []
    with respawn_run(out, domain_id, CHAOS_SETS) as run:
        t0 = time.monotonic()
        for t_kill, node in chaos_kills(seed):
            while time.monotonic() - t0 < t_kill and run.poll() is None:
                time.sleep(0.005)
            pid = json.loads((out / 'pids.json').read_text())[node]
            os.kill(pid, signal.SIGKILL)
            kills.append((time.monotonic() - t0, node, pid))
        text, _ = run.communicate(timeout=240)
    # what is left in /dev/shm: nothing of this run's processes
    new_stale = set(stale_fastdds_files(after_run=domain_id)) & (fastdds_files() - shm_before)
    return run.returncode, text, kills, new_stale


def test_chaos_controller_and_reference_killed_the_run_goes_on(tmp_path, domain_id,
                                                               compiled_kernels):
    out = tmp_path / 'chaos'
    code, text, kills, new_stale = run_chaos(out, domain_id)
    assert code == 0, text
    assert len(kills) == 3, (kills, text)
    metrics = json.loads((out / 'report' / 'metrics.json').read_text())
    run = json.loads((out / 'run.json').read_text())
    assert metrics['status'] == 'ok' and metrics['verdict']['bounded'], (metrics['message'], text)
    recs = run['respawn']['restarts']
    assert [r['node'] for r in recs] == [k[1] for k in kills], (recs, kills)
    for rec in recs:                   # each came back from its checkpoint, in time
        assert rec['resumed'] and rec['exit_codes'] == [-9] and 'down_s' in rec, rec
        assert rec['down_s'] < T_R_MAX_S, (rec, text)

    from ftc_ros.bag import read_messages, result_from_bag
    from ftc_ros.scenario import load_scenario
    scn = load_scenario(KAMALI, CHAOS_SETS)
    res = result_from_bag(out / 'bag', scn, 'realtime')
    outages = [(d['t'], b['t'], d['node']) for d, b in
               zip(res.node_events[0::2], res.node_events[1::2])]
    assert [(d, b) for d, b, _ in outages] == sorted((d, b) for d, b, _ in outages)
    assert [e['event'] for e in res.node_events] == ['died', 'restarted'] * 3
    status = [(m.step, m) for _, _, m in read_messages(out / 'bag', ['/controller/status'])]
    err = {k: m.e_norm for k, m in status}
    steps = np.array(sorted(err))
    t_of = steps * scn.dt
    en = np.array([err[k] for k in steps])
    # the error meanwhile stays bounded, and comes back into the band it had before
    for (t_kill, node, _), (t_died, t_back, name) in zip(kills, outages):
        assert name == node
        during = en[(t_of >= t_died - EVENT_SLACK_S) & (t_of <= t_back + 1.0)]
        assert during.max() < E_OUTAGE_MAX, (node, during.max())
        band = en[(t_of >= t_died - 3.0 - EVENT_SLACK_S) & (t_of < t_died - EVENT_SLACK_S)]
        later = en[(t_of >= t_back + T_RECOVER_S) & (t_of < t_back + T_RECOVER_S + 2.0)]
        assert later.max() < max(1.5 * band.max(), scn.recovery_threshold), \
            (node, t_back, later.max(), band.max())
    # no reset: the controller restored the estimates of its last checkpoint
    cps = checkpoints(out / 'bag', 'adaptive_controller')
    resumed = [c for c in cps if c.resumed]
    assert len(resumed) == 2
    for c in resumed:
        last = [p for p in cps if not p.resumed and p.step <= c.step][-1]
        assert same_checkpoint(last, c)
        # the restarted controller's first status: the one after the outage's gap, the
        # widest within 2 s past c.step (the dead one's last status and the new one's first)
        ks = [k for k, _ in status if c.step < k <= c.step + 2.0 / scn.dt]
        _, k_first = max(zip(ks, ks[1:]), key=lambda ab: ab[1] - ab[0])
        first = dict(status)[k_first]
        from ftc_ros.core.checkpoint import unpack
        from ftc_ros.systems import system_of
        role = system_of(scn).controller(scn)
        role.set_state(unpack(c.names, c.offsets, c.data, c.meta)['controller'])
        assert np.allclose(first.estimate_norms, role.estimate_norms(), rtol=0.25), \
            (list(first.estimate_norms), list(role.estimate_norms()))
    # the bag is complete except for gaps an outage covers
    for topic, node in (('/controller/status', 'adaptive_controller'),
                        ('/reference/state', 'reference_model')):
        ks = np.array(sorted({m.step for _, _, m in read_messages(out / 'bag', [topic])}))
        for a, b in zip(ks[:-1], ks[1:]):
            if (b - a) * scn.dt > GAP_S:
                assert any(n == node and d - EVENT_SLACK_S <= a * scn.dt and
                           b * scn.dt <= bk + EVENT_SLACK_S for d, bk, n in outages), \
                    (topic, a * scn.dt, b * scn.dt, outages)
    plant_steps = sorted({m.step for _, _, m in read_messages(out / 'bag', ['/plant/state'])})
    assert plant_steps == list(range(plant_steps[-1] + 1)) and plant_steps[-1] == 12000
    # third-party readers take the whole bag
    from mcap.reader import make_reader
    (f,) = sorted((out / 'bag').glob('*.mcap'))
    with open(f, 'rb') as fh:
        n_mcap = sum(1 for _ in make_reader(fh).iter_messages())
    assert n_mcap == len(read_rosbags(out / 'bag', lenient=True)) > 12000
    # nothing left behind: no process of the run, no shared-memory file of its processes
    pids = set(json.loads((out / 'pids.json').read_text()).values()) | {k[2] for k in kills}
    alive = [p for p in pids if os.path.exists(f'/proc/{p}') and
             b'ftc_ros' in open(f'/proc/{p}/cmdline', 'rb').read()]
    assert not alive, alive
    assert not new_stale, sorted(new_stale)
