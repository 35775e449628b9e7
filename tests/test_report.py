"""Tests of ftc_ros.report on synthetic runs whose metrics are known analytically."""
import csv
import json
import math

import matplotlib.image
import numpy as np
import pytest

from ftc_ros import report
from ftc_ros.core.result import STATUS_DIVERGED, FailureRecord, RunResult

DT = 0.01
K = 20_000                      # 200 s
THR = 1e-2
T1, A1, TAU1 = 60.0, 0.31, 0.5  # jump to A1, then exp decay
T2, A2, TAU2 = 120.0, 0.12, 0.4  # gamma bump A2 (s/tau) exp(1 - s/tau), peak A2 at s = tau
ACT = ['u11', 'u12', 'u21', 'u22']
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def _bump(s):
    return A2 * (s / TAU2) * np.exp(1.0 - s / TAU2)


def _bump_recovery():
    """Solve _bump(s) = THR for s > TAU2 by bisection (the decaying branch is monotone)."""
    lo, hi = TAU2, 100.0 * TAU2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _bump(mid) > THR else (lo, mid)
    return 0.5 * (lo + hi)


def _error_norm(t, plateau=0.0, second_excursion=None):
    """||e|| of the synthetic run: small before T1, exp decay after T1, bump after T2."""
    en = 1e-4 * np.exp(-t) + 1e-6
    s1 = t - T1
    seg1 = (t >= T1) & (t < T2)
    en[seg1] = A1 * np.exp(-s1[seg1] / TAU1) + plateau
    if second_excursion is not None:
        a, b = second_excursion
        en[(s1 >= a) & (s1 < b)] = 0.05
    seg2 = t >= T2
    en[seg2] = _bump(t[seg2] - T2)
    return en


def _failures():
    return [
        FailureRecord(t=T2, step=round(T2 / DT), actuator='u22', index=3, mode='loe',
                      value=0.5, applied_value=0.5, source='schedule'),
        FailureRecord(t=T1, step=round(T1 / DT), actuator='u12', index=1, mode='stuck',
                      value=-1.0, applied_value=-1.0, source='schedule'),
    ]


def make_result(k=K, en=None, status='ok', controller='adaptive', timing=None, **kw):
    """Build a RunResult with 2 outputs, 3 states, 4 actuators and ||e|| = ``en``."""
    t = np.arange(k) * DT
    if en is None:
        en = _error_norm(t, **kw)
    th = 0.3 * t
    e = np.column_stack([en * np.cos(th), en * np.sin(th)])
    y_m = np.column_stack([np.sin(0.2 * t), 0.5 * np.cos(0.13 * t)])
    x = np.column_stack([y_m[:, 0] + e[:, 0], y_m[:, 1] + e[:, 1], 0.3 * np.sin(0.05 * t)])
    v = np.column_stack([np.sin(0.1 * t + i) * (1 + i) for i in range(4)])
    v[k // 3, 2] = 25.0                     # a one-step spike that must survive downsampling
    u = v.copy()
    u[t >= T1, 1] = -1.0
    u[t >= T2, 3] *= 0.5
    est = np.column_stack([1e-3 + 10 * (1 - np.exp(-t / 30)), 0.5 + 0.1 * np.sin(t),
                           2.0 + 0 * t])
    return RunResult(
        scenario='kamali_two_failures', system='kamali', controller=controller, dt=DT, t=t,
        x=x, y=y_m + e, r=np.column_stack([np.sin(0.2 * t), np.cos(0.13 * t)]), y_m=y_m, e=e,
        v=v, u=u, estimate_norms=est, estimate_names=['theta_1', 'theta_2', 'k_3'],
        actuator_names=list(ACT), output_names=['y1', 'y2'], state_names=['x1', 'x2', 'x3'],
        failures=_failures(), status=status, timing=timing)


def make_diverged(k=8000):
    """Frozen-adaptation baseline: ||e|| grows after the T1 failure until the state blows up."""
    t = np.arange(k) * DT
    en = np.where(t < T1, 1e-4, 1e-2 * np.exp(np.clip(t - T1, 0, None) / 2.0))
    res = make_result(k=k, en=en, status=STATUS_DIVERGED, controller='frozen')
    res.failures = [f for f in res.failures if f.t < t[-1]]
    res.x[-1] = np.inf
    res.message = 'state beyond bound'
    return res


def _check_png(path):
    with open(path, 'rb') as fh:
        data = fh.read()
    assert len(data) > 5000, path
    assert data[:8] == PNG_SIGNATURE, path
    img = matplotlib.image.imread(path)
    h, w = img.shape[:2]
    assert 300 <= h <= 3000 and 600 <= w <= 3000, (path, img.shape)
    assert img[..., :3].std() > 0.02, path          # not a blank canvas


@pytest.fixture(scope='module')
def two_failures():
    """The 200 s run with failures at 60 s and 120 s."""
    return make_result()


@pytest.fixture(scope='module')
def metrics(two_failures):
    """Metrics of the two-failure run."""
    return report.compute_metrics(two_failures)


def test_failures_in_time_order(metrics):
    """Failures are reported sorted by time, with their labels and windows."""
    fails = metrics['failures']
    assert [f['time'] for f in fails] == [T1, T2]
    assert [f['actuator'] for f in fails] == ['u12', 'u22']
    assert fails[0]['mode'] == 'stuck' and fails[0]['value'] == -1.0
    assert fails[0]['label'] == 'u12 stuck -1.0 @ 60 s'
    assert fails[0]['window_end'] == T2


def test_peak_and_recovery_match_analytic(metrics):
    """Peaks and recovery times match the analytic signal to within a step."""
    f1, f2 = metrics['failures']
    # exponential decay: peak A1 right at the failure, back under THR after TAU1 ln(A1/THR)
    assert f1['peak_error'] == pytest.approx(A1, rel=1e-9)
    assert abs(f1['t_peak'] - T1) <= DT
    s1 = TAU1 * math.log(A1 / THR)
    assert f1['recovered'] is True
    assert abs(f1['recovery_time'] - s1) <= DT
    assert f1['recovery_time'] >= s1 - 1e-9          # the first sample under, not before
    # gamma bump: peak A2 at TAU2 after the failure
    assert f2['peak_error'] == pytest.approx(A2, rel=1e-3)
    assert abs(f2['t_peak'] - (T2 + TAU2)) <= DT
    assert f2['recovered'] is True
    assert abs(f2['recovery_time'] - _bump_recovery()) <= DT


def test_window_and_summary_metrics(metrics, two_failures):
    """Window maxima, input maxima, final/rms error and the verdict line."""
    en = two_failures.e_norm
    t = two_failures.t
    assert metrics['steps'] == K
    assert metrics['duration'] == pytest.approx(K * DT)
    assert metrics['max_error_last_50s_window_s'] == 50.0
    assert metrics['max_error_last_50s'] == pytest.approx(en[t > t[-1] - 50].max())
    assert metrics['max_error_after']['60'] == pytest.approx(A1)
    assert metrics['max_abs_v'] == pytest.approx(25.0)
    assert metrics['max_abs_u'] == pytest.approx(25.0)
    assert metrics['final_error'] == pytest.approx(en[-1])
    assert metrics['rms_error'] == pytest.approx(np.sqrt(np.mean(en ** 2)))
    v = metrics['verdict']
    assert v['bounded'] is True and v['recovered_all'] is True
    assert v['summary'].startswith('adaptive: bounded, recovered from 2/2 failures')
    assert 'peaks 0.31, 0.12' in v['summary']
    assert 'back under 1e-2 in 1.7 s' in v['summary']


def test_short_run_uses_final_half_and_custom_after_times():
    """A 60 s run uses its final 30 s; custom after-times past the end are null."""
    res = make_result(k=6000)                       # 60 s, shorter than 2 x 50 s
    m = report.compute_metrics(res, {'after': [10.0, 100.0]})
    assert m['max_error_last_50s_window_s'] == pytest.approx(30.0)
    assert m['max_error_after']['100'] is None
    assert set(m['max_error_after']) == {'10', '100'}
    assert report.compute_metrics(res)['max_error_after'] == {}


def test_never_recovers_when_plateau_above_threshold():
    """An error that settles above the threshold is not recovered."""
    m = report.compute_metrics(make_result(plateau=0.05))
    f1 = m['failures'][0]
    assert f1['recovered'] is False and f1['recovery_time'] is None
    assert m['failures'][1]['recovered'] is True
    assert m['verdict']['recovered_all'] is False
    assert m['verdict']['bounded'] is True
    assert 'recovered from 1/2 failures' in m['verdict']['summary']
    assert 'never' in m['verdict']['summary']


def test_recovery_requires_staying_below_threshold():
    """Recovery is the last entry under the threshold, not the first dip."""
    # dips under THR after ~1.7 s, but is above it again on [5 s, 6 s): recovery at 6 s
    m = report.compute_metrics(make_result(second_excursion=(5.0, 6.0)))
    f1 = m['failures'][0]
    assert f1['recovered'] is True
    assert abs(f1['recovery_time'] - 6.0) <= DT


def test_recovery_threshold_is_configurable(two_failures):
    """thresholds["recovery"] changes the recovery time as the analytics say."""
    m = report.compute_metrics(two_failures, {'recovery': 1e-3})
    s1 = TAU1 * math.log(A1 / 1e-3)
    assert abs(m['failures'][0]['recovery_time'] - s1) <= DT
    assert m['thresholds']['recovery'] == 1e-3


def test_diverged_verdict():
    """A diverged run says DIVERGED, after which failure, and is not bounded."""
    m = report.compute_metrics(make_diverged(), label='frozen adaptation')
    v = m['verdict']
    assert m['status'] == STATUS_DIVERGED
    assert v['bounded'] is False
    assert v['recovered_all'] is False
    assert v['summary'].startswith('frozen adaptation: DIVERGED at t = 79.99 s after u12 stuck')
    assert m['all_finite'] is False
    assert len(m['failures']) == 1 and m['failures'][0]['recovered'] is False


def test_write_report_files(tmp_path, two_failures):
    """write_report writes valid PNGs and a metrics.json equal to its return value."""
    baselines = {'frozen adaptation': make_diverged(),
                 'fixed model matching': make_result(plateau=0.05, controller='fixed')}
    out = tmp_path / 'rep'
    m = report.write_report(two_failures, out, baselines=baselines)
    names = ['outputs.png', 'error.png', 'states.png', 'inputs.png', 'estimates.png']
    assert m['figures'] == names
    assert 'figure_errors' not in m
    for name in names:
        _check_png(out / name)
    assert not (out / 'timing.png').exists()
    with open(out / 'metrics.json', encoding='utf-8') as fh:
        on_disk = json.load(fh)
    assert on_disk == m
    b = on_disk['baselines']
    assert b['frozen adaptation']['verdict']['bounded'] is False
    assert 'DIVERGED' in b['frozen adaptation']['verdict']['summary']
    assert b['fixed model matching']['verdict']['recovered_all'] is False
    text = report.summary_text(m)
    assert 'adaptive: bounded' in text
    assert 'baseline frozen adaptation: DIVERGED' in text
    assert len(text.splitlines()) >= 4


def test_diverged_main_run_figures(tmp_path):
    """Figures of a diverged run (red end line, non-finite state) still draw."""
    res = make_diverged()
    report.plot_error(res, tmp_path / 'error.png')
    report.plot_states(res, tmp_path / 'states.png')
    _check_png(tmp_path / 'error.png')
    _check_png(tmp_path / 'states.png')


def test_write_csv(tmp_path, two_failures):
    """CSV header names every column; one row per step."""
    path = tmp_path / 'sub' / 'run.csv'
    report.write_csv(two_failures, path)
    with open(path, newline='', encoding='utf-8') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == (['t', 'x_x1', 'x_x2', 'x_x3', 'y_y1', 'y_y2', 'r_y1', 'r_y2',
                        'y_m_y1', 'y_m_y2', 'e_y1', 'e_y2']
                       + ['v_' + a for a in ACT] + ['u_' + a for a in ACT]
                       + ['est_theta_1', 'est_theta_2', 'est_k_3'])
    assert len(rows) == K + 1
    assert all(len(r) == len(rows[0]) for r in rows[1:100])
    last = np.array(rows[-1], dtype=float)
    assert last[0] == pytest.approx(two_failures.t[-1])
    assert last[rows[0].index('u_u12')] == -1.0


def test_envelope_keeps_spikes_and_limits_points():
    """The min/max envelope keeps single-sample spikes and gaps."""
    n = 200_000
    t = np.arange(n) * 1e-3
    y = np.sin(t)
    y[123_457] = 9.0
    y[77_777] = -7.0
    y[150_000] = np.inf
    td, yd = report.envelope(t, y)
    assert len(td) <= report.MAX_POINTS + 2
    assert np.all(np.diff(td) > 0)
    assert np.nanmax(yd) == 9.0 and np.nanmin(yd) == -7.0
    assert td[np.nanargmax(yd)] == t[123_457]
    assert np.isnan(yd).any()                      # the non-finite sample stays a gap
    assert td[0] == t[0] and td[-1] == t[-1]
    short_t, short_y = report.envelope(t[:100], y[:100])
    assert len(short_t) == 100 and np.array_equal(short_y, y[:100])


def _column_extremes(line, t, y):
    """Per device pixel column (floor of x in pixels through the line's transform): min, max."""
    xy = np.column_stack([t, np.where(np.isfinite(y), y, 0.0)])
    col = np.floor(line.get_transform().transform(xy)[:, 0]).astype(np.int64)
    out = {}
    for c, v in zip(col, y, strict=True):
        if np.isfinite(v):
            lo, hi = out.get(c, (v, v))
            out[c] = (min(lo, v), max(hi, v))
    return out


@pytest.mark.parametrize('size', [(10.0, 4.0), (3.3, 2.0)])
def test_drawn_curves_keep_every_pixel_columns_min_and_max(tmp_path, size):
    """A figure's decimated curves show, in every pixel column, the full data's min and max.

    400 000 samples with isolated one-sample spikes and a gap; the drawn line has a few
    thousand points; the check maps both through the drawn transform, as Agg does.
    """
    from matplotlib.figure import Figure
    n = 400_000
    t = np.arange(n) * 5e-4
    rng = np.random.default_rng(7)
    y = np.sin(0.3 * t) + 0.01 * rng.standard_normal(n)
    spikes = rng.choice(n, 25, replace=False)
    y[spikes] = rng.uniform(-30, 30, spikes.size)
    y[123_456:123_500] = np.nan
    fig = Figure(figsize=size, dpi=110, layout='constrained')
    ax = fig.subplots()
    line = report.curve(ax, t, y, lw=1.0)
    ax.set_title('spikes')
    fig.savefig(tmp_path / 'spikes.png')
    td, yd = line.get_data()
    assert 0 < len(td) < 5 * size[0] * 110     # a few points per pixel column, not 400 000
    full = _column_extremes(line, t, y)
    drawn = _column_extremes(line, np.asarray(td), np.asarray(yd))
    assert drawn == full
    assert np.isnan(yd).any()                  # the gap stays a gap
    # the old sample-count buckets (4000 points) lose column extremes: the check can fail
    te, ye = report.envelope(t, y)
    assert _column_extremes(line, te, ye) != full


def test_report_figures_are_drawn_from_full_data_envelopes(tmp_path):
    """Every curve of the report figures keeps its pixel columns' extremes (one-step spike)."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib.figure import Figure
    res = make_result(k=60_000)
    drawn = []
    orig = Figure.savefig

    def spy(fig, *a, **kw):
        orig(fig, *a, **kw)
        drawn.extend(ln for ax in fig.axes for ln in ax.lines
                     if isinstance(ln, report.EnvelopeLine))
    Figure.savefig = spy
    try:
        report.plot_inputs(res, str(tmp_path / 'inputs.png'))
    finally:
        Figure.savefig = orig
    assert len(drawn) == 8                      # v and u of 4 actuators
    for line in drawn:
        t, y = line._full
        td, yd = line.get_data()
        assert len(td) < 10_000
        assert _column_extremes(line, np.asarray(td), np.asarray(yd)) == \
            _column_extremes(line, t, y)
    assert max(line.get_data()[1].max() for line in drawn) == 25.0   # the spike is drawn


def test_many_actuators_close_failures_and_restore(tmp_path):
    """Close failures share a label; a restore ends a window but is no failure."""
    # 8 actuators (two-column grid), two failures 1.5 s apart (one shared label) and a
    # restore ('healthy'), which ends the first window but is not counted as a failure
    res = make_result(k=4000)
    n = 8
    res.v = np.column_stack([np.sin(0.1 * res.t + i) for i in range(n)])
    res.u = res.v.copy()
    res.actuator_names = [f'tau_{i}' for i in range(n)]
    res.failures = [
        FailureRecord(10.0, 1000, 'tau_1', 1, 'stuck', 0.25, 0.25, 'schedule'),
        FailureRecord(11.5, 1150, 'tau_5', 5, 'hardover', 2.0, 2.0, 'service'),
        FailureRecord(11.5, 1150, 'tau_6', 6, 'float', float('nan'), 0.0, 'service'),
        FailureRecord(30.0, 3000, 'tau_1', 1, 'healthy', 0.0, 0.0, 'service')]
    m = report.compute_metrics(res)
    assert [f['kind'] for f in m['failures']] == ['failure'] * 3 + ['restore']
    assert m['failures'][0]['window_end'] == 11.5
    assert m['failures'][2]['label'] == 'tau_6 float @ 11.5 s'
    assert m['verdict']['failures'] == 3
    assert 'from 3/3 failures' in m['verdict']['summary']
    report.plot_inputs(res, tmp_path / 'inputs.png')
    _check_png(tmp_path / 'inputs.png')


def test_long_realtime_run(tmp_path):
    """200 000 steps with timing data: every figure incl. timing.png (its time: bench_report)."""
    rng = np.random.default_rng(1)
    k = 200_000
    lat = rng.lognormal(np.log(2e-4), 0.3, size=k)
    missed = np.zeros(k, dtype=bool)
    missed[[1000, 50_000, 50_001, 190_000]] = True
    lat[missed] = 0.02
    timing = {'latency_s': lat, 'missed': missed,
              'watchdog': [{'t': 500.0, 'message': 'command stale'}]}
    res = make_result(k=k, timing=timing)
    res.mode = 'realtime'
    m = report.write_report(res, tmp_path)
    assert m['figures'] == list(report.FIGURES)
    for name in m['figures']:
        _check_png(tmp_path / name)
    tm = m['timing']
    assert tm['missed_periods'] == 4
    assert tm['missed_fraction'] == pytest.approx(4 / k)
    assert tm['watchdog_events'] == 1
    assert tm['latency_median_ms'] == pytest.approx(np.median(lat) * 1e3)
    assert tm['latency_max_ms'] == pytest.approx(20.0)
    assert 'timing: latency median' in report.summary_text(m)
