"""Failure campaigns: the spec, the workers, the database, crashes, resume, Dask."""
from __future__ import annotations

import json
import os
import shlex
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ftc_ros.campaign.spec import load_spec
from ftc_ros.params import ParamsError

ROOT = Path(__file__).resolve().parents[1]
KAMALI = ROOT / 'config' / 'kamali2017.yaml'
ARMS = ROOT / 'config' / 'cooperating_arms.yaml'

# six short cases: the second failure's actuator x the divergence bound. u12 with u11
# leaves group 1 with no live actuator (A1: refused); a bound of 0.6 is below the state
# the tracking needs, so those runs end 'diverged' by construction.
SMALL = f"""\
campaign:
  name: small
  base: {KAMALI}
set:
  scenario.duration: 6.0
  failures.actuators: [u11, u21]
  failures.times: [2.0, 4.0]
axes:
  - key: failures.actuators[1]
    values: [u12, u21, u22]
  - key: plant.divergence_bound
    values: [1000.0, 0.6]
"""


def _spec(tmp_path: Path, text: str, name: str = 'spec.yaml') -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _cli(*args, env=None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'ftc_ros.cli', *map(str, args)],
                          capture_output=True, text=True, env={**os.environ, **(env or {})},
                          cwd=ROOT, timeout=600, **kw)


def _rows(out: Path) -> dict:
    con = sqlite3.connect(out / 'campaign.sqlite')
    con.row_factory = sqlite3.Row
    try:
        return {r['case_id']: dict(r) for r in con.execute('SELECT * FROM cases')}
    finally:
        con.close()


# ------------------------------------------------------------------ the spec

@pytest.mark.parametrize('text, key', [
    ('campaign: {base: BASE}\naxes: [{key: "failures.times[0]", values: [1.0]}]\nextra: 1\n',
     'extra'),
    ('campaign: {base: BASE}\naxes: [{key: "plant.nonsense", values: [1.0]}]\n', 'axes[0].key'),
    ('campaign: {base: BASE}\ncampaign: {base: BASE}\naxes: [{key: "plant.delay_max", '
     'values: [5.0]}]\n', 'campaign'),
    ('campaign: {base: BASE}\naxes: [{key: "plant.delay_max", values: []}]\n', 'axes[0].values'),
    ('campaign: {base: BASE}\naxes: [{key: "plant.delay_max", range: [6.0, 5.0], num: 2}]\n',
     'axes[0].range'),
    ('campaign: {base: BASE}\nsampling: {method: sobol, samples: 0, seed: 1}\n'
     'axes: [{key: "plant.delay_max", range: [5.0, 6.0]}]\n', 'sampling.samples'),
    ('campaign: {base: BASE}\nsampling: {method: random, samples: 8}\n'
     'axes: [{key: "plant.delay_max", range: [5.0, 6.0]}]\n', 'sampling.seed'),
    ('campaign: {base: /nonexistent/scenario.yaml}\n'
     'axes: [{key: "plant.delay_max", values: [5.0]}]\n', 'campaign.base'),
    ('campaign: {base: BASE}\naxes: [{key: "failures.times[7]", values: [1.0]}]\n',
     'axes[0].key'),
    ('campaign: {base: BASE}\naxes: [{key: "plant.delay_max", values: [-1.0]}]\n',
     'axes[0].values'),
    ('campaign: {base: BASE}\naxes: [{key: "graph.state_drop", values: [0.1]}]\n',
     'axes[0].key'),
    ('campaign: {base: BASE}\nzip: [[plant.delay_max, "failures.times[0]"]]\naxes:\n'
     '  - {key: "plant.delay_max", values: [5.0, 6.0]}\n'
     '  - {key: "failures.times[0]", values: [1.0, 2.0, 3.0]}\n', 'zip[0]'),
])
def test_a_bad_spec_names_the_key_and_writes_nothing(tmp_path, text, key):
    """Unknown / duplicate key, empty axis, min > max, 0 samples, no seed, a bad base."""
    p = _spec(tmp_path, text.replace('BASE', str(KAMALI)))
    with pytest.raises(ParamsError) as exc:
        load_spec(p)
    assert exc.value.key == key, str(exc.value)
    assert str(p) in str(exc.value)
    out = tmp_path / 'out'
    r = _cli('campaign', 'run', p, '--out', out)
    assert r.returncode == 2, r.stderr
    assert key in r.stderr
    assert not out.exists()


def test_grid_zip_elements_and_matrix_entries_expand_into_whole_keys(tmp_path):
    """A grid is the product of its dimensions; zipped axes vary together.

    KEY[i] and a scaled KEY[r,c] become the --set value of the whole key.
    """
    p = _spec(tmp_path, f"""\
campaign: {{base: {KAMALI}}}
axes:
  - {{key: 'failures.times[0]', range: [20.0, 40.0], num: 3}}
  - {{key: 'failures.times[1]', values: [100.0, 110.0, 120.0]}}
  - {{key: 'plant.a[1,1]', scale: true, values: [0.5, 2.0]}}
  - {{key: 'failures.actuators[1]', values: [u21, u22]}}
zip: [['failures.times[0]', 'failures.times[1]']]
""")
    spec = load_spec(p)
    cases = spec.cases()
    assert len(cases) == 3 * 2 * 2
    assert [c.case_id for c in cases[:2]] == ['c00000', 'c00001']
    base_a = spec.base_params['plant.a']
    for c in cases:
        t0, t1 = c.sets['failures.times']
        assert (t0, t1) in [(20.0, 100.0), (30.0, 110.0), (40.0, 120.0)]
        a = c.sets['plant.a']
        f = c.values['plant.a[1,1]']
        assert a[4] == base_a[4] * f and a[:4] == base_a[:4] and a[5:] == base_a[5:]
        assert c.sets['failures.actuators'] == ['u12', c.values['failures.actuators[1]']]
    assert len({json.dumps(c.sets, sort_keys=True) for c in cases}) == len(cases)


@pytest.mark.parametrize('method', ['random', 'sobol', 'lhs'])
def test_sampled_specs_are_reproducible_and_inside_their_ranges(tmp_path, method):
    """Random, Sobol' and Latin hypercube samples: the same seed gives the same cases."""
    text = f"""\
campaign: {{base: {KAMALI}}}
sampling: {{method: {method}, samples: 32, seed: SEED}}
axes:
  - {{key: 'failures.times[0]', range: [20.0, 40.0]}}
  - {{key: 'controller.gamma[0]', range: [10.0, 1000.0], log: true}}
  - {{key: 'failures.actuators[0]', values: [u11, u12]}}
"""
    a = load_spec(_spec(tmp_path, text.replace('SEED', '5'), 'a.yaml')).cases()
    b = load_spec(_spec(tmp_path, text.replace('SEED', '5'), 'b.yaml')).cases()
    c = load_spec(_spec(tmp_path, text.replace('SEED', '6'), 'c.yaml')).cases()
    assert len(a) == 32
    assert [x.values for x in a] == [x.values for x in b]
    assert [x.values for x in a] != [x.values for x in c]
    for x in a:
        assert 20.0 <= x.values['failures.times[0]'] <= 40.0
        assert 10.0 <= x.values['controller.gamma[0]'] <= 1000.0
    assert {x.values['failures.actuators[0]'] for x in a} == {'u11', 'u12'}


def test_the_spec_example_in_the_docs_loads(tmp_path):
    """docs/campaigns.md's example spec is a valid spec with the count it states."""
    text = (ROOT / 'docs' / 'campaigns.md').read_text()
    yaml_text = text.split('```yaml\n', 1)[1].split('```', 1)[0]
    spec = load_spec(_spec(tmp_path, yaml_text.replace('../kamali2017.yaml', str(KAMALI))))
    n = len(spec.cases())
    assert f'has 2 x 5 x 3 x 3 x 2 = {n} cases' in text and n == 180


def test_the_shipped_campaigns_load():
    """Both shipped specs load; the Kamali sweep has at least 200 cases of 200 s."""
    k = load_spec(ROOT / 'config' / 'campaigns' / 'kamali_stuck_sweep.yaml')
    assert len(k.cases()) >= 200 and k.base_params['scenario.duration'] == 200.0
    a = load_spec(ROOT / 'config' / 'campaigns' / 'arms_joint_sweep.yaml')
    assert a.system == 'cooperating_arms' and len(a.cases()) >= 24


# ------------------------------------------------------------------ running

@pytest.fixture(scope='module')
def small_campaign(tmp_path_factory):
    """The small spec run once with 2 workers (shared by the tests below)."""
    tmp = tmp_path_factory.mktemp('small')
    spec = _spec(tmp, SMALL)
    out = tmp / 'out'
    r = _cli('campaign', 'run', spec, '--out', out, '--workers', '2', '--bags', 'worst:1')
    assert r.returncode == 0, r.stdout + r.stderr
    return spec, out, r


def test_a_small_campaign_records_every_case_with_its_status(small_campaign):
    """A1 violations are refused with the reason, the tight bound diverges, the rest ok."""
    spec, out, r = small_campaign
    rows = _rows(out)
    assert len(rows) == 6
    by = {(json.loads(x['params'])['failures.actuators[1]'],
           json.loads(x['params'])['plant.divergence_bound']): x for x in rows.values()}
    for bound in (1000.0, 0.6):
        ref = by[('u12', bound)]
        assert ref['status'] == 'refused' and ref['check_result'] == 'refused'
        assert 'A1' in ref['check_message'] and ref['metrics'] is None
    for act in ('u21', 'u22'):
        assert by[(act, 0.6)]['status'] == 'diverged'
        assert by[(act, 0.6)]['end_time'] < 6.0
        ok = by[(act, 1000.0)]
        assert ok['status'] == 'ok' and ok['check_result'] == 'ok'
        assert ok['n_failures'] == 2 and ok['peak_error'] > 0 and ok['wall_s'] > 0
        assert ok['ax_failures_actuators_1'] == act and ok['worker']
    workers = {x['worker'] for x in rows.values() if x['status'] != 'refused'}
    assert len(workers) >= 1
    con = sqlite3.connect(out / 'campaign.sqlite')
    meta = dict(con.execute('SELECT key, value FROM campaign'))
    con.close()
    assert json.loads(meta['n_cases']) == 6 and json.loads(meta['system']) == 'kamali'
    assert 'refused 2' in r.stderr + r.stdout


def test_the_worst_case_gets_a_bag_and_a_report(small_campaign):
    """--bags worst:1: the first diverged case, rerun with a bag (rosbags reads it)."""
    _, out, _ = small_campaign
    rows = _rows(out)
    dirs = sorted((out / 'worst').iterdir())
    assert len(dirs) == 1
    row = rows[dirs[0].name]
    assert row['status'] == 'diverged'
    m = json.loads((dirs[0] / 'report' / 'metrics.json').read_text())
    assert m['status'] == 'diverged' and m['max_error'] == json.loads(row['metrics'])['max_error']
    from rosbags.highlevel import AnyReader
    with AnyReader([dirs[0] / 'bag']) as reader:
        assert '/plant/state' in {c.topic for c in reader.connections}
        assert reader.message_count > 0


def test_force_runs_a_refused_case_and_records_it_forced(tmp_path):
    """`force: true`: the A1 case runs, with check_result 'forced' and the checker's text."""
    spec = _spec(tmp_path, f"""\
campaign: {{base: {KAMALI}}}
set: {{scenario.duration: 3.0, failures.times: [1.0, 2.0], failures.actuators: [u11, u21]}}
force: true
axes:
  - {{key: 'failures.actuators[1]', values: [u12]}}
""")
    out = tmp_path / 'out'
    r = _cli('campaign', 'run', spec, '--out', out, '--workers', '1')
    assert r.returncode == 0, r.stderr
    row = _rows(out)['c00000']
    assert row['check_result'] == 'forced' and 'A1' in row['check_message']
    assert row['status'] in ('ok', 'diverged') and row['metrics'] is not None


@pytest.mark.parametrize('which', [('u21', 1000.0), ('u22', 0.6)])
def test_case_metrics_equal_those_of_ftc_ros_run(small_campaign, tmp_path, which):
    """The metrics a worker records are those `ftc-ros run` writes for the same scenario."""
    spec, out, _ = small_campaign
    rows = _rows(out)
    row = next(x for x in rows.values()
               if (json.loads(x['params'])['failures.actuators[1]'],
                   json.loads(x['params'])['plant.divergence_bound']) == which)
    sets = json.loads(row['sets'])
    args = []
    for k, v in sets.items():
        args += ['--set', f'{k}={json.dumps(v)}']     # JSON is a YAML flow value
    run_out = tmp_path / 'run'
    r = _cli('run', KAMALI, '--out', run_out, '--no-baselines', *args)
    assert r.returncode in (0, 1), r.stderr
    want = json.loads((run_out / 'report' / 'metrics.json').read_text())
    got = json.loads(row['metrics'])
    for k in ('figures', 'figure_errors', 'baselines'):
        want.pop(k, None)
        got.pop(k, None)
    assert got == want


def _live(pids):
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
        except OSError:
            continue
        try:
            state = Path(f'/proc/{pid}/stat').read_text().split()[2]
        except OSError:
            continue
        if state != 'Z':
            alive.append(pid)
    return alive


def _children(pid: int):
    try:
        out = subprocess.run(['pgrep', '-P', str(pid)], capture_output=True, text=True).stdout
    except OSError:
        return []
    return [int(x) for x in out.split()]


def test_sigkill_of_the_driver_leaves_no_worker_and_resume_finishes_the_rest(tmp_path):
    """SIGKILL mid-campaign: the workers die with the driver; --resume runs only the rest.

    Every case ends up in the table once; none that had finished runs again.
    """
    spec = _spec(tmp_path, f"""\
campaign: {{base: {KAMALI}}}
set: {{scenario.duration: 4.0}}
axes:
  - {{key: 'failures.values[0]', range: [-1.0, 1.0], num: 6}}
  - {{key: 'failures.times[0]', values: [1.0, 2.0]}}
""")
    out = tmp_path / 'out'
    log = tmp_path / 'executed.log'
    env = {**os.environ, 'FTC_ROS_CAMPAIGN_LOG': str(log), 'FTC_ROS_PROGRESS': '0'}
    p = subprocess.Popen([sys.executable, '-m', 'ftc_ros.cli', 'campaign', 'run', str(spec),
                          '--out', str(out), '--workers', '2'], env=env, cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # wait until some, not all, cases have a row
        t_end = time.monotonic() + 300
        done = 0
        workers = []
        while time.monotonic() < t_end:
            workers = sorted(set(workers) | set(_children(p.pid)))
            if (out / 'campaign.sqlite').exists():
                try:
                    done = len(_rows(out))
                except sqlite3.OperationalError:
                    done = 0
                if done >= 3:
                    break
            assert p.poll() is None, 'the campaign ended before it was killed'
            time.sleep(0.05)
        assert 3 <= done < 12, done
        workers = sorted(set(workers) | set(_children(p.pid)))
        assert workers, 'no worker process seen'
        p.kill()
        p.wait(10)
        t_kill = time.monotonic()
        while _live(workers) and time.monotonic() - t_kill < 5:
            time.sleep(0.1)
        assert not _live(workers), f'workers alive 5 s after the driver: {_live(workers)}'
    finally:
        if p.poll() is None:
            p.kill()
    before = _rows(out)
    executed_before = log.read_text().split('\n')
    r = subprocess.run([sys.executable, '-m', 'ftc_ros.cli', 'campaign', 'run', str(spec),
                        '--out', str(out), '--workers', '2', '--resume'], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    after = _rows(out)
    assert sorted(after) == [f'c{i:05d}' for i in range(12)]
    for cid, row in before.items():
        assert after[cid] == row          # a finished case was not recomputed
    resumed = [line.split()[0] for line in log.read_text().split('\n')[len(executed_before)
                                                                          - 1:] if line]
    assert not set(resumed) & set(before), set(resumed) & set(before)
    assert set(resumed) | set(before) == set(after)
    # the same spec again without --resume: refused; a changed spec with --resume: refused
    r = _cli('campaign', 'run', spec, '--out', out)
    assert r.returncode == 2 and 'not empty' in r.stderr
    spec.write_text(spec.read_text().replace('num: 6', 'num: 5'))
    r = _cli('campaign', 'run', spec, '--out', out, '--resume')
    assert r.returncode == 2 and 'changed' in r.stderr


def test_a_case_that_kills_its_worker_ends_crashed_and_the_rest_finish(tmp_path):
    """os._exit() in a case: retried twice, then 'crashed'; the other cases all finish."""
    spec = _spec(tmp_path, f"""\
campaign: {{base: {KAMALI}}}
set: {{scenario.duration: 2.0}}
axes:
  - {{key: 'failures.times[0]', values: [0.5, 1.0, 1.5, 1.75]}}
""")
    out = tmp_path / 'out'
    log = tmp_path / 'executed.log'
    r = _cli('campaign', 'run', spec, '--out', out, '--workers', '2',
             env={'FTC_ROS_CAMPAIGN_EXIT': 'c00001', 'FTC_ROS_CAMPAIGN_LOG': str(log)})
    assert r.returncode == 0, r.stderr
    rows = _rows(out)
    assert rows['c00001']['status'] == 'crashed' and rows['c00001']['attempts'] == 3
    assert 'exit code 70' in rows['c00001']['error']
    assert all(rows[c]['status'] == 'ok' for c in ('c00000', 'c00002', 'c00003'))
    started = [line.split()[0] for line in log.read_text().split('\n') if line]
    assert started.count('c00001') == 3


def test_the_same_campaign_through_a_dask_cluster_gives_the_same_table(small_campaign,
                                                                      tmp_path):
    """A real `dask scheduler` and two `dask worker` processes: the pool's rows.

    Equal but for wall_s, worker and timings. A case that kills its Dask worker ends
    `crashed` (KilledWorker) and the others finish.
    """
    pytest.importorskip('distributed')
    spec, pool_out, _ = small_campaign
    sched_file = tmp_path / 'scheduler.json'
    bindir = Path(sys.executable).parent
    dask = str(bindir / 'dask')
    # the workers need ftc_ros importable, as on any host of a cluster (here: this tree);
    # a case of the campaign 'crashy' kills its worker (the nanny starts a new one), and
    # the scheduler gives a task no second try, so the chunk ends in KilledWorker at once
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]),
        'FTC_ROS_CAMPAIGN_EXIT': 'crashy/c00001',
        'DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES': '0'}
    procs = []
    try:
        procs.append(subprocess.Popen([dask, 'scheduler', '--port', '0', '--host', '127.0.0.1',
                                       '--scheduler-file', str(sched_file), '--no-dashboard'],
                                      env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True))
        t_end = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < t_end:
            time.sleep(0.1)
        assert sched_file.exists(), 'the scheduler wrote no scheduler file'
        for i in range(2):
            procs.append(subprocess.Popen(
                [dask, 'worker', '--scheduler-file', str(sched_file), '--nthreads', '1',
                 '--memory-limit', '0', '--local-directory', str(tmp_path / f'w{i}'),
                 '--host', '127.0.0.1', '--no-dashboard'], env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        address = json.loads(sched_file.read_text())['address']
        from distributed import Client
        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        out = tmp_path / 'dask'
        r = _cli('campaign', 'run', spec, '--out', out, '--scheduler', address)
        assert r.returncode == 0, r.stdout + r.stderr
        crashy = _spec(tmp_path, f"""\
campaign: {{name: crashy, base: {KAMALI}}}
set: {{scenario.duration: 1.0}}
axes:
  - {{key: 'failures.times[0]', values: [0.25, 0.5, 0.75]}}
""", 'crashy.yaml')
        r = _cli('campaign', 'run', crashy, '--out', tmp_path / 'crashy', '--scheduler',
                 address)
        assert r.returncode == 0, r.stdout + r.stderr
        crashed = _rows(tmp_path / 'crashy')
        assert crashed['c00001']['status'] == 'crashed', crashed['c00001']
        assert 'KilledWorker' in crashed['c00001']['error']
        assert crashed['c00000']['status'] == crashed['c00002']['status'] == 'ok'
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except OSError:
                pass
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
    a, b = _rows(pool_out), _rows(out)
    assert sorted(a) == sorted(b)
    for cid in a:
        for k in ('wall_s', 'worker', 'timings'):
            a[cid].pop(k)
            b[cid].pop(k)
        assert a[cid] == b[cid], cid


def test_the_check_is_cached_per_plant_and_pattern(monkeypatch):
    """Two cases that differ only in a failure's time and value share one check."""
    from ftc_ros.campaign import worker
    from ftc_ros.scenario import load_scenario
    from ftc_ros.systems import system_of
    worker._CHECKS.clear()
    scn1 = load_scenario(KAMALI, ['failures.times=[30.0, 100.0]', 'failures.values=[1.0, 0.5]'])
    scn2 = load_scenario(KAMALI, ['failures.times=[40.0, 110.0]', 'failures.values=[-1.0, 0.2]'])
    scn3 = load_scenario(KAMALI, ['failures.actuators=[u11, u21]'])
    system = system_of(scn1)
    calls = []
    real = type(system).check
    monkeypatch.setattr(type(system), 'check', lambda self, s: calls.append(s) or real(self, s))
    assert worker.check_cached(system, scn1)[0]
    assert worker.check_cached(system, scn2)[0]
    assert len(calls) == 1
    worker.check_cached(system, scn3)
    assert len(calls) == 2


def test_the_rerun_command_of_a_case_is_a_valid_ftc_ros_run(small_campaign):
    """The report's rerun command for a case loads as that case's scenario."""
    from ftc_ros.campaign.report import write_campaign_report
    from ftc_ros.cli import build_parser
    spec, out, _ = small_campaign
    res = write_campaign_report(out, out / 'report_test')
    cmd = res['worst'][0]['command']
    argv = shlex.split(cmd)
    assert argv[:2] == ['ftc-ros', 'run']
    args = build_parser().parse_args(argv[1:])
    from ftc_ros.scenario import load_scenario
    scn = load_scenario(args.scenario, args.set)
    row = next(r for r in _rows(out).values() if r['case_id'] == res['worst'][0]['case_id'])
    for k, v in json.loads(row['sets']).items():
        assert scn.params[k] == v, k
