"""Campaign report (ftc_ros.campaign.report) on synthetic campaign databases."""
from __future__ import annotations

import csv
import hashlib
import json
import math
import shlex
import sqlite3
import struct
from pathlib import Path

import numpy as np
import pytest

from ftc_ros.campaign.report import (
    CampaignReportError,
    format_set_value,
    load_campaign,
    rerun_command,
    worst_cases,
    write_campaign_report,
)

BASE = '/work/configs/kamali 2017.yaml'   # a space: the command must quote it
ACTUATORS = ['u11', 'u12', 'u21', 'u22']
VALUES = [-1.0, -0.5, 0.0, 0.5, 1.0]
TIMES = [40.0, 60.0, 80.0]

AX_ACT = {'key': 'failures.actuators[0]', 'column': 'ax_failures_actuators_0',
          'kind': 'categorical', 'scale': False}
AX_VAL = {'key': 'failures.values[0]', 'column': 'ax_failures_values_0', 'kind': 'numeric',
          'scale': False}
AX_TIME = {'key': 'failures.times[0]', 'column': 'ax_failures_times_0', 'kind': 'numeric',
           'scale': False}
AX_SCALE = {'key': 'plant.b', 'column': 'ax_plant_b', 'kind': 'numeric', 'scale': True}

# the cases table of /tmp/campaign_db.md, ax_ columns go after `sets`
HEAD_COLS = [('case_id', 'TEXT PRIMARY KEY'), ('idx', 'INTEGER'), ('params', 'TEXT'),
             ('sets', 'TEXT')]
TAIL_COLS = [('status', 'TEXT'), ('check_result', 'TEXT'), ('check_message', 'TEXT'),
             ('error', 'TEXT'), ('peak_error', 'REAL'), ('recovery_time', 'REAL'),
             ('recovered_all', 'INTEGER'), ('n_failures', 'INTEGER'),
             ('n_recovered', 'INTEGER'), ('max_error', 'REAL'), ('rms_error', 'REAL'),
             ('final_error', 'REAL'), ('max_error_last_window', 'REAL'),
             ('max_abs_v', 'REAL'), ('max_abs_u', 'REAL'), ('estimate_growth', 'REAL'),
             ('end_time', 'REAL'), ('failures', 'TEXT'), ('metrics', 'TEXT'),
             ('wall_s', 'REAL'), ('worker', 'TEXT'), ('attempts', 'INTEGER')]
NOT_RUN_NULL = ('peak_error', 'recovery_time', 'recovered_all', 'n_recovered', 'max_error',
                'rms_error', 'final_error', 'max_error_last_window', 'max_abs_v', 'max_abs_u',
                'estimate_growth', 'end_time')


def make_campaign(folder: Path, axes: list[dict], cases: list[dict],
                  meta: dict | None = None) -> Path:
    """Write folder/campaign.sqlite as the driver does (WAL mode); return its path.

    ``cases``: per case the swept values under ``'params'`` ({axis key: value}),
    ``'sets'`` and any cases-table columns (the rest defaults to an ok,
    recovered run).
    """
    folder.mkdir(parents=True, exist_ok=True)
    db = folder / 'campaign.sqlite'
    con = sqlite3.connect(db)
    con.execute('PRAGMA journal_mode=WAL')
    con.execute('CREATE TABLE campaign (key TEXT PRIMARY KEY, value TEXT)')
    ax_cols = [(a['column'], 'TEXT' if a['kind'] == 'categorical' else 'REAL') for a in axes]
    cols = HEAD_COLS + ax_cols + TAIL_COLS
    con.execute('CREATE TABLE cases (' + ', '.join(f'{n} {t}' for n, t in cols) + ')')
    info = {'spec': {'base': BASE, 'axes': [a['key'] for a in axes]}, 'spec_hash': 'ab' * 32,
            'spec_file': 'campaign.yaml', 'base': BASE, 'system': 'kamali',
            'scenario': 'kamali2017', 'axes': axes, 'n_cases': len(cases),
            'created': '2025-01-01T00:00:00', 'host': 'test', 'python': '3.11',
            'ftc_ros': '0', 'git': 'deadbeef', 'recovery_threshold': 0.01}
    info.update(meta or {})
    con.executemany('INSERT INTO campaign VALUES (?, ?)',
                    [(k, json.dumps(v)) for k, v in info.items()])
    names = [n for n, _ in cols]
    for i, c in enumerate(cases):
        row = {'case_id': f'c{i:05d}', 'idx': i, 'status': 'ok', 'check_result': 'ok',
               'check_message': '', 'error': '', 'peak_error': 0.1, 'recovery_time': 5.0,
               'recovered_all': 1, 'n_failures': 1, 'n_recovered': 1, 'max_error': 0.1,
               'rms_error': 0.01, 'final_error': 1e-4, 'max_error_last_window': 1e-3,
               'max_abs_v': 3.0, 'max_abs_u': 3.0, 'estimate_growth': 1.5, 'end_time': 200.0,
               'wall_s': 1.25, 'worker': 'test:1', 'attempts': 1}
        row.update({k: v for k, v in c.items() if k not in ('params', 'sets')})
        row['params'] = json.dumps(c['params'])
        row['sets'] = json.dumps(c.get('sets', {}))
        for a in axes:
            row[a['column']] = c['params'][a['key']]
        if row['status'] in ('refused', 'crashed', 'error'):    # nothing ran
            for k in NOT_RUN_NULL:
                row[k] = None
        row.setdefault('failures', json.dumps([{
            'label': 'u12 stuck', 'time': 60.0, 'peak_error': row['peak_error'],
            'recovery_time': row['recovery_time'], 'recovered': bool(row['recovered_all'])}]))
        row.setdefault('metrics', json.dumps({'max_error': row['max_error']}))
        con.execute(f'INSERT INTO cases ({", ".join(names)}) VALUES '
                    f'({", ".join("?" * len(names))})', [row.get(n) for n in names])
    con.commit()
    con.close()
    return db


def grid_cases() -> list[dict]:
    """4 actuators x 5 values x 3 times; diverged, refused, crashed, forced, never recovered."""
    out = []
    for a_i, act in enumerate(ACTUATORS):
        for v in VALUES:
            for t in TIMES:
                i = len(out)
                params = {AX_ACT['key']: act, AX_VAL['key']: v, AX_TIME['key']: t}
                sets = {'failures.actuators': [act, 'u21'], 'failures.values': [v, 0.5],
                        'failures.times': [t, 100.0],
                        'scenario.description': f"Kamali's case {i}"}
                c = {'params': params, 'sets': sets,
                     'peak_error': 0.01 * (1 + a_i) * (1 + abs(v)) * (1 + t / 100)
                     * (1 + 1e-4 * i),
                     'recovery_time': 2 + 3 * a_i + 4 * abs(v) + t / 40}
                if act == 'u22' and v == 1.0:
                    c.update(status='diverged', peak_error=1e3 * (1 + t / 100),
                             recovery_time=None, recovered_all=0, n_recovered=0,
                             end_time=t + 5)
                elif act == 'u11' and v == 0.0:
                    c.update(status='refused', check_result='refused',
                             check_message='assumption A3 fails: u11 alone cannot track')
                elif act == 'u12' and v == -1.0 and t == 80.0:
                    c.update(status='crashed', error='worker died (signal 9)')
                elif act == 'u12' and v == -0.5 and t == 40.0:
                    c.update(status='error', error='ValueError: bad | thing')
                elif act == 'u12' and v == -1.0:
                    c.update(check_result='forced', check_message='assumption A3 fails')
                elif act == 'u21' and v == 1.0:
                    c.update(recovery_time=None, recovered_all=0, n_recovered=0,
                             peak_error=0.8 + 1e-3 * i)
                out.append(c)
    return out


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n', path
    w, h = struct.unpack('>II', data[16:24])
    return w, h


@pytest.fixture(scope='module')
def grid(tmp_path_factory):
    folder = tmp_path_factory.mktemp('campaign')
    cases = grid_cases()
    db = make_campaign(folder, [AX_ACT, AX_VAL, AX_TIME], cases)
    digest = hashlib.sha256(db.read_bytes()).hexdigest()
    res = write_campaign_report(folder, csv=True)
    return folder, cases, res, db, digest


def test_figures_exist_and_are_pictures(grid):
    folder, _, res, _, _ = grid
    report = folder / 'report'
    cols = ['ax_failures_actuators_0', 'ax_failures_values_0', 'ax_failures_times_0']
    expected = [f'heatmap_{a}__{b}_{m}.png' for i, a in enumerate(cols) for b in cols[i + 1:]
                for m in ('peak_error', 'recovery_time')] + ['recovery_times.png']
    assert res['figures'] == expected
    for name in expected:
        p = report / name
        assert p.stat().st_size > 15_000, name
        w, h = png_size(p)
        assert w >= 600 and h >= 450, (name, w, h)
    assert (report / 'worst.md').is_file()
    assert not any(n.startswith('sweep_') for n in res['figures'])
    act_val = res['plots'][0]
    assert act_val['x_labels'] == ACTUATORS and act_val['y_labels'] == ['-1', '-0.5', '0',
                                                                        '0.5', '1']
    assert not act_val['x_binned'] and not act_val['y_binned']


def test_database_untouched(grid):
    _, _, _, db, digest = grid
    assert hashlib.sha256(db.read_bytes()).hexdigest() == digest


def test_summary_counts(grid):
    folder, cases, res, _, _ = grid
    s = res['summary']
    assert s['n_cases'] == 60 and s['n_planned'] == 60
    assert s['status'] == {'ok': 52, 'diverged': 3, 'error': 1, 'refused': 3, 'crashed': 1}
    assert s['forced'] == 2
    assert s['ran'] == 55 and s['never_recovered'] == 3 and s['diverged'] == 3
    assert s['recovered'] == 49
    assert s['share_recovered'] == pytest.approx(49 / 55)
    times = [c['recovery_time'] for c in cases if c.get('status', 'ok') == 'ok'
             and c['recovery_time'] is not None and c.get('recovered_all', 1) == 1]
    assert len(times) == 49
    assert s['recovery_time_median'] == pytest.approx(float(np.median(times)))
    assert s['recovery_time_max'] == pytest.approx(max(times))
    on_disk = json.loads((folder / 'report' / 'summary.json').read_text())
    assert on_disk == json.loads(json.dumps(s))


def test_worst_order(grid):
    _, cases, res, _, _ = grid
    worst = res['worst']
    assert len(worst) == 10
    assert [w['status'] for w in worst[:3]] == ['diverged'] * 3
    assert [w['peak_error'] for w in worst[:3]] == sorted(
        (w['peak_error'] for w in worst[:3]), reverse=True)
    rest = sorted((c for c in cases if c.get('status', 'ok') != 'diverged'
                   and c['peak_error'] is not None and c.get('status', 'ok') == 'ok'),
                  key=lambda c: -c['peak_error'])
    assert [w['peak_error'] for w in worst[3:]] == pytest.approx(
        [c['peak_error'] for c in rest[:7]])
    # the never-recovered u21/1.0 cases (peak 0.8) lead the non-diverged ones
    assert all(w['axes']['failures.actuators[0]'] == 'u21' for w in worst[3:6])
    md = (Path(res['markdown'])).read_text()
    assert md.index(worst[0]['case_id']) < md.index(worst[3]['case_id'])
    assert 'Kamali' in md and 'refused' in md and 'bad \\| thing' in md


def test_rerun_command_parses_back(grid):
    _, cases, res, _, _ = grid
    for w in res['worst']:
        argv = shlex.split(w['command'])
        assert argv[:3] == ['ftc-ros', 'run', BASE]
        items = argv[3:]
        forced = w['check_result'] == 'forced'
        if forced:
            assert items[-1] == '--force'
            items = items[:-1]
        assert items[0::2] == ['--set'] * (len(items) // 2)
        got = dict(item.split('=', 1) for item in items[1::2])
        c = cases[w['idx']]
        act, v, t = (c['params'][a['key']] for a in (AX_ACT, AX_VAL, AX_TIME))
        assert got == {'failures.actuators': f'[{act}, u21]',
                       'failures.values': f'[{v!r}, 0.5]',
                       'failures.times': f'[{t!r}, 100.0]',
                       'scenario.description': f"Kamali's case {w['idx']}"}


def test_forced_rerun_gets_force(grid):
    folder, cases, _, _, _ = grid
    worst = worst_cases(load_campaign(folder), 'idx', top=None)
    assert [w['idx'] for w in worst[:3]] == [59, 58, 57]     # diverged first, then idx down
    assert len(worst) == 60
    by_id = {w['idx']: w for w in worst}
    forced = [i for i, c in enumerate(cases) if c.get('check_result') == 'forced']
    assert len(forced) == 2
    for i in forced:
        assert by_id[i]['command'].endswith(' --force')
    assert not by_id[0]['command'].endswith('--force')


def test_csv(grid):
    folder, cases, res, _, _ = grid
    assert res['csv'] == str(folder / 'report' / 'cases.csv')
    with open(res['csv'], newline='') as fh:
        rows = list(csv.reader(fh))
    con = sqlite3.connect(folder / 'campaign.sqlite')
    cols = [r[1] for r in con.execute('PRAGMA table_info(cases)')]
    con.close()
    assert rows[0] == [c for c in cols if c != 'metrics']
    assert len(rows) == 1 + len(cases)
    assert [r[0] for r in rows[1:]] == [f'c{i:05d}' for i in range(len(cases))]


def test_parquet(tmp_path):
    make_campaign(tmp_path, [AX_ACT, AX_VAL, AX_TIME], grid_cases()[:6])
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        with pytest.raises(RuntimeError, match='pyarrow is not installed'):
            write_campaign_report(tmp_path, parquet=True)
        assert not (tmp_path / 'report').exists()
    else:
        res = write_campaign_report(tmp_path, parquet=True)
        assert Path(res['parquet']).stat().st_size > 0


def test_worst_by_recovery_time(grid):
    worst = worst_cases(load_campaign(grid[0]), 'recovery_time', top=8)
    st = [(w['status'], w['recovered_all']) for w in worst]
    assert st[:3] == [('diverged', 0)] * 3
    assert st[3:6] == [('ok', 0)] * 3              # never recovered: an infinite time
    times = [w['recovery_time'] for w in worst[6:]]
    assert times == sorted(times, reverse=True) and None not in times


def test_missing_database_and_no_cases(tmp_path):
    with pytest.raises(CampaignReportError, match='no campaign.sqlite'):
        write_campaign_report(tmp_path)
    make_campaign(tmp_path / 'empty', [AX_ACT], [])
    with pytest.raises(CampaignReportError, match='no cases'):
        write_campaign_report(tmp_path / 'empty')
    assert issubclass(CampaignReportError, ValueError)
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'campaign.sqlite').write_bytes(b'not a database at all' * 100)
    with pytest.raises(CampaignReportError, match='not a campaign database'):
        write_campaign_report(tmp_path / 'junk')
    sqlite3.connect(tmp_path / 'junk2.sqlite').close()
    (tmp_path / 'nocases').mkdir()
    (tmp_path / 'junk2.sqlite').rename(tmp_path / 'nocases' / 'campaign.sqlite')
    with pytest.raises(CampaignReportError, match='no cases table'):
        write_campaign_report(tmp_path / 'nocases')


def test_bad_arguments(tmp_path):
    make_campaign(tmp_path, [AX_ACT, AX_VAL], [
        {'params': {AX_ACT['key']: a, AX_VAL['key']: v}} for a in ACTUATORS for v in VALUES])
    with pytest.raises(CampaignReportError, match='not a column'):
        write_campaign_report(tmp_path, worst_by='nope')
    with pytest.raises(CampaignReportError, match='not a swept axis'):
        write_campaign_report(tmp_path, pairs=[('failures.actuators[0]', 'plant.x')])


def test_pairs_choose_heatmaps(tmp_path):
    make_campaign(tmp_path, [AX_ACT, AX_VAL, AX_TIME], grid_cases())
    res = write_campaign_report(tmp_path, pairs=[('failures.times[0]', 'ax_failures_values_0')])
    assert res['figures'] == [
        'heatmap_ax_failures_times_0__ax_failures_values_0_peak_error.png',
        'heatmap_ax_failures_times_0__ax_failures_values_0_recovery_time.png',
        'recovery_times.png']
    assert sorted(p.name for p in (tmp_path / 'report').glob('*.png')) == sorted(res['figures'])


def test_one_axis_gives_sweep_plot(tmp_path):
    cases = [{'params': {AX_TIME['key']: t}, 'sets': {'failures.times': [t, 100.0]},
              'peak_error': 0.02 + 0.001 * t + 0.001 * k, 'recovery_time': 3 + t / 20}
             for t in (20.0, 40.0, 60.0, 80.0, 100.0, 120.0) for k in range(3)]
    cases[-1].update(status='diverged', recovered_all=0, recovery_time=None)
    cases[-4].update(recovered_all=0, recovery_time=None)
    make_campaign(tmp_path, [AX_TIME], cases)
    res = write_campaign_report(tmp_path)
    assert res['figures'] == ['sweep_ax_failures_times_0.png', 'recovery_times.png']
    assert png_size(tmp_path / 'report' / 'sweep_ax_failures_times_0.png')[1] >= 600
    assert res['plots'][0]['kind'] == 'sweep' and not res['plots'][0]['x_binned']
    assert res['summary']['status']['diverged'] == 1
    assert res['summary']['never_recovered'] == 1


def test_random_axis_is_binned(tmp_path):
    rng = np.random.default_rng(7)
    scales = rng.uniform(0.5, 1.5, 50)
    cases = []
    for i, s in enumerate(scales):
        act = ACTUATORS[i % 2]
        cases.append({'params': {AX_SCALE['key']: float(s), AX_ACT['key']: act},
                      'sets': {'plant.b': [0.5 * s, 1.0 * s], 'failures.actuators': [act]},
                      'peak_error': 0.05 / s, 'recovery_time': 4 / s})
    cases[3].update(status='diverged', recovered_all=0)
    make_campaign(tmp_path, [AX_SCALE, AX_ACT], cases)
    res = write_campaign_report(tmp_path)
    heat = res['plots'][0]
    assert heat['kind'] == 'heatmap' and heat['x'] == 'plant.b'
    assert heat['x_binned'] and len(heat['x_labels']) == 8 and not heat['y_binned']
    assert heat['y_labels'] == ['u11', 'u12']
    assert all(png_size(tmp_path / 'report' / f)[0] >= 600 for f in res['figures'])
    # one random axis alone: the sweep plot, worst line per bin
    make_campaign(tmp_path / 'one', [AX_SCALE],
                  [{'params': {AX_SCALE['key']: c['params'][AX_SCALE['key']]},
                    'peak_error': c['peak_error'], 'recovery_time': c['recovery_time']}
                   for c in cases])
    res = write_campaign_report(tmp_path / 'one')
    assert res['plots'][0]['kind'] == 'sweep' and res['plots'][0]['x_binned']


def test_format_set_value():
    assert format_set_value(1e-05) == '1e-05'
    assert format_set_value(60.0) == '60.0'
    assert format_set_value(0.1 + 0.2) == repr(0.1 + 0.2)
    assert format_set_value([1.0, -0.5, 3]) == '[1.0, -0.5, 3]'
    assert format_set_value(['u11', 'u21']) == '[u11, u21]'
    assert format_set_value(True) == 'true' and format_set_value('4 + sin(t)') == '4 + sin(t)'
    assert format_set_value(math.inf) == '.inf'
    cmd = rerun_command('a b.yaml', {'plant.delay': '4 + 0.5*sin(t)', 'x': [1.0]})
    assert shlex.split(cmd) == ['ftc-ros', 'run', 'a b.yaml',
                                '--set', 'plant.delay=4 + 0.5*sin(t)', '--set', 'x=[1.0]']


def test_axes_without_metadata(tmp_path):
    """No axis list in the campaign table: the ax_ columns, kind from the column type."""
    make_campaign(tmp_path, [AX_ACT, AX_VAL], [
        {'params': {AX_ACT['key']: a, AX_VAL['key']: v}} for a in ACTUATORS for v in VALUES],
        meta={'axes': []})
    camp = load_campaign(tmp_path)
    assert [(a.column, a.kind) for a in camp.axes] == [
        ('ax_failures_actuators_0', 'categorical'), ('ax_failures_values_0', 'numeric')]
