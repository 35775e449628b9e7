"""Figures, metrics and CSV export of one run (:class:`~ftc_ros.core.result.RunResult`).

:func:`write_report` writes into a folder

* ``outputs.png``   plant outputs y_i against the reference-model outputs y_m,i (and,
  with sensor faults, the measured y_i the controller read),
* ``error.png``     tracking-error norm ||e|| (log scale) with the baselines overlaid,
* ``states.png``    plant states (measured too where the sensor layer acts on x),
* ``inputs.png``    commanded (v) and applied (u) input of every actuator,
* ``estimates.png`` norms of the parameter-estimate groups,
* ``timing.png``    latency and missed periods (realtime runs only),
* ``variants.png``  ||theta|| and ||e|| of this run and each ``report.variants`` run,
* ``metrics.json``  the metrics of :func:`compute_metrics` (and of every baseline),

and returns the metrics dict. Every time axis marks the failure events (dotted
vertical lines with a label such as ``u12 stuck -1.0 @ 60 s`` or ``sensor y1 bias
0.05 @ 150 s``) and, for a diverged
run, the end of the run (red line). Curves are drawn from each pixel column's
first, last, lowest and highest sample (:class:`EnvelopeLine`), so short spikes
stay visible while a 400 000-step run plots in well under a second per figure.
(:func:`envelope`, reducing to :data:`MAX_POINTS` samples in equal buckets, is
kept as a plain reduction for callers outside the figures.)

:func:`write_csv` writes the series as one CSV file and :func:`summary_text` turns
a metrics dict into a few console lines. No ROS imports: this runs anywhere
numpy and matplotlib do.
"""
from __future__ import annotations

import csv
import json
import logging
import math
import multiprocessing as mp
import os
import re
import threading
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ftc_ros.core.result import STATUS_DIVERGED, STATUS_OK, FailureRecord, RunResult

_LOG = logging.getLogger(__name__)

#: Largest number of points drawn per curve (min/max envelope beyond that).
MAX_POINTS = 4000
#: Floor under ||e|| (and other norms) on log axes.
LOG_FLOOR = 1e-12
#: Default thresholds (see :func:`compute_metrics`).
DEFAULT_THRESHOLDS: dict[str, object] = {
    'recovery': 1e-2,       # ||e|| below this (and staying below) counts as recovered
    'last_window': 50.0,    # max ||e|| over the final ... s (final half if the run is shorter)
    'after': None,          # times t for max ||e|| over [t, end]; None: [60] if the run is longer
}
#: Names of the figures :func:`write_report` writes (timing only for realtime results; besides
#: them variants.png with report.variants runs, and a system's own figures).
FIGURES = ('outputs.png', 'error.png', 'states.png', 'inputs.png', 'estimates.png',
           'timing.png')

_DPI = 110
_FAIL_COLOR = '0.35'
#: node outages of a respawned run (died .. restarted), shaded on every time axis
_NODE_COLOR = '#8e44ad'
_DIVERGED_COLOR = 'red'
_MAIN_COLOR = 'C0'
_MODEL_COLOR = 'C1'
_NO_VALUE_MODES = ('healthy', 'float', 'dropout')
#: what the controller read (sensors/measured), drawn under the true signal
_MEASURED_COLOR = 'C2'

_BASELINE_COLORS = ('C1', 'C2', 'C4', 'C5', 'C6', 'C8', 'C9')


# --------------------------------------------------------------------------- helpers

def _as_float(x) -> float | None:
    """Return a finite Python float, or None for None / NaN / inf."""
    if x is None:
        return None
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _jsonable(obj):
    """Recursively convert numpy scalars/arrays to JSON types; non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _as_float(obj)
    return obj


def _finite_max(a) -> float | None:
    """Largest finite entry of ``a`` (None if there is none)."""
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else None


def _fmt_num(x: float | None, sig: int = 2) -> str:
    """Short number for the summary line: 2 significant digits, no exponent below 1e5."""
    if x is None or not math.isfinite(x):
        return 'n/a'
    ax = abs(x)
    if ax == 0:
        return '0'
    if ax >= 1e5 or ax < 1e-3:
        return f'{x:.{sig - 1}e}'
    if ax >= 10 ** sig:
        return f'{x:.0f}'
    return f'{x:.{sig}g}'


def _fmt_threshold(x: float) -> str:
    """``1e-2`` for powers of ten, else ``%g``."""
    if x > 0:
        exp = math.log10(x)
        if abs(exp - round(exp)) < 1e-9:
            return f'1e{round(exp)}'
    return f'{x:g}'


def _fmt_t(t: float) -> str:
    """Time in seconds without trailing zeros (``60``, ``73.2``)."""
    return f'{t:.6g}'


def _fmt_value(v: float) -> str:
    """Failure value: ``-1.0`` for integral values, else 3 significant digits."""
    if float(v).is_integer():
        return f'{v:.1f}'
    return f'{v:.3g}'


def failure_label(f: FailureRecord) -> str:
    """Short label of a failure event, e.g. ``'u12 stuck -1.0 @ 60 s'``.

    Sensor faults and wrappers: ``'sensor y1 bias 0.05 @ 50 s'``,
    ``'u21 intermittent stuck 0.5 @ 80 s'``.
    """
    sensor = getattr(f, 'target', 'actuator') == 'sensor'
    parts = (['sensor'] if sensor else []) + [str(f.actuator), str(f.mode)]
    inner = getattr(f, 'inner', '') or ''
    if inner and f.mode == 'intermittent':
        parts.append(inner)
    mode = inner or f.mode
    value = f.applied_value if f.mode == 'lock' else f.value
    if sensor and mode == 'stuck':
        value = None                # a stuck sensor holds its own value
    if mode not in _NO_VALUE_MODES and _as_float(value) is not None:
        parts.append(_fmt_value(float(value)))
    label = ' '.join(parts) + f' @ {_fmt_t(f.t)} s'
    if f.duration and f.duration > 0:
        label += f' ({_fmt_t(f.duration)} s)'
    return label


def _sorted_failures(result: RunResult) -> list[FailureRecord]:
    return sorted(result.failures, key=lambda f: (f.t, f.step))


def _names(names: Sequence[str], n: int, prefix: str) -> list[str]:
    """``names`` if it has ``n`` entries, else ``prefix0 .. prefix{n-1}``."""
    names = list(names or [])
    if len(names) == n:
        return [str(s) for s in names]
    return [f'{prefix}{i}' for i in range(n)]


def _cols(a, k: int) -> np.ndarray:
    """Return ``a`` as a (k, m) float array (m = 0 when empty / missing)."""
    a = np.asarray(a if a is not None else np.zeros((k, 0)), dtype=float)
    if a.ndim == 1:
        a = a.reshape(-1, 1) if a.size == k else np.zeros((k, 0))
    if a.shape[0] != k:
        a = np.zeros((k, 0))
    return a


def envelope(t, y, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a curve to at most ~``max_points`` samples keeping each bucket's min and max.

    The retained samples are original samples (in time order), so spikes keep
    their height and position. Non-finite values become NaN (gaps in the line).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    y = np.where(np.isfinite(y), y, np.nan)
    n = y.shape[0]
    if n <= max_points:
        return t, y
    nb = max(1, max_points // 2 - 1)
    w = -(-n // nb)
    nb = -(-n // w)
    pad = nb * w - n
    nan = np.isnan(y)
    lo = np.concatenate([np.where(nan, np.inf, y), np.full(pad, np.inf)]).reshape(nb, w)
    hi = np.concatenate([np.where(nan, -np.inf, y), np.full(pad, -np.inf)]).reshape(nb, w)
    base = np.arange(nb) * w
    idx = [[0, n - 1], base + lo.argmin(axis=1), base + hi.argmax(axis=1)]
    if nan.any():   # keep one NaN per bucket that has any, so gaps stay gaps
        gaps = np.concatenate([nan, np.zeros(pad, dtype=bool)]).reshape(nb, w)
        has = gaps.any(axis=1)
        idx.append((base + gaps.argmax(axis=1))[has])
    idx = np.concatenate(idx)
    idx = np.unique(np.minimum(idx, n - 1))
    return t[idx], y[idx]


class EnvelopeLine(Line2D):
    """A curve drawn from its per-pixel-column envelope, recomputed at every draw.

    Holds the full samples; :meth:`draw` maps them through the line's
    transform, and keeps for every pixel column of the device (``floor`` of the
    x pixel coordinate) its first, last, lowest and highest sample (and one
    non-finite sample, which stays a gap), so every pixel column shows the
    full data's min and max, at any figure size or layout, from a few thousand
    points instead of hundreds of thousands. Until the first draw the line
    holds the end points and the extremes (for the data limits and legends).
    """

    def __init__(self, t, y, **kw):
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        y = np.where(np.isfinite(y), y, np.nan)
        self._full = (t, y)
        self._kept = None
        idx = [0, t.shape[0] - 1]       # until drawn: the end points and the extremes
        if t.shape[0] and not np.isnan(y).all():
            idx += [int(np.nanargmin(y)), int(np.nanargmax(y))]
        idx = sorted(set(idx)) if t.shape[0] else []
        super().__init__(t[idx], y[idx], **kw)

    def columns(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples kept for the current transform (device pixel columns)."""
        t, y = self._full
        n = t.shape[0]
        if n <= 2:
            return t, y
        trans = self.get_transform()
        if self.axes is not None and self.axes.get_xscale() == 'linear':
            # x pixel = a t + e: the affine part's x row, the same arithmetic as transform()
            m = trans.get_affine().get_matrix()
            xpix = t * m[0, 0] + m[0, 2]
        else:
            xy = np.column_stack([t, np.where(np.isnan(y), 0.0, y)])
            xpix = trans.transform(xy)[:, 0]
        idx = _column_samples(np.floor(xpix), y)
        if idx is None:                 # fewer samples than columns: draw them all
            return t, y
        return t[idx], y[idx]

    def draw(self, renderer):
        """Reduce to the pixel columns of this draw, then draw as a Line2D.

        The reduction is kept while the axes' place, limits and scale stay (a
        figure with a layout engine is drawn twice on saving).
        """
        ax = self.axes
        key = (tuple(ax.bbox.bounds), tuple(ax.viewLim.bounds), ax.get_xscale(),
               ax.get_yscale(), self.figure.dpi) if ax is not None else None
        if key is None or self._kept is None or self._kept[0] != key:
            self._kept = (key, self.columns())
            self.set_data(*self._kept[1])
        super().draw(renderer)


_COLUMNS = None


def _column_samples(col: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """Indices of the samples kept for columns ``col`` (non-decreasing), in order.

    Per run of equal ``col``: its first and last sample, its lowest and highest
    (the first of equals; NaN skipped) and its first NaN; None when the columns
    are so many that every sample is drawn anyway. One compiled pass (plain
    Python with ``FTC_ROS_NO_JIT=1``).
    """
    global _COLUMNS
    if _COLUMNS is None:
        from ftc_ros.core.jit import njit

        @njit
        def kernel(col, y):  # pragma: no cover - compiled
            n = col.shape[0]
            out = np.empty(5 * n, dtype=np.int64)
            m = 0
            segs = 0
            i = 0
            while i < n:
                j = i
                lo = -1
                hi = -1
                first_nan = -1
                while j < n and col[j] == col[i]:
                    v = y[j]
                    if v != v:
                        if first_nan < 0:
                            first_nan = j
                    else:
                        if lo < 0 or v < y[lo]:
                            lo = j
                        if hi < 0 or v > y[hi]:
                            hi = j
                    j += 1
                segs += 1
                # in index order, each once
                a = np.array([i, lo, hi, first_nan, j - 1])
                a.sort()
                last = -1
                for q in range(5):
                    if a[q] >= 0 and a[q] != last:
                        out[m] = a[q]
                        m += 1
                        last = a[q]
                i = j
            return out[:m], segs
        _COLUMNS = kernel
    idx, segs = _COLUMNS(col, y)
    if segs * 4 >= col.shape[0]:
        return None
    return idx


def curve(ax, t, y, **kw) -> EnvelopeLine:
    """Add ``y`` against ``t`` to ``ax`` as an :class:`EnvelopeLine` (``ax.plot`` keywords).

    Without a colour the line takes the next one of the axes' colour cycle, as ``plot``.
    """
    if 'color' not in kw and 'c' not in kw:
        kw['color'] = ax._get_lines.get_next_color()
    line = EnvelopeLine(t, y, **kw)
    ax.add_line(line)
    ax.autoscale_view()
    return line


# --------------------------------------------------------------------------- metrics

def _thresholds(thresholds: Mapping[str, object] | None) -> dict[str, object]:
    th = dict(DEFAULT_THRESHOLDS)
    if thresholds:
        th.update(thresholds)
    return th


def _nonfinite_index(result: RunResult) -> int | None:
    """First step at which any of x, y, e, v, u is non-finite (None if all finite)."""
    k = result.steps
    first = None
    for a in (result.x, result.y, result.e, result.v, result.u):
        a = _cols(a, k)
        if a.size == 0:
            continue
        if np.isfinite(a.sum()):    # all finite (a sum that overflows is checked in full)
            continue
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            first = i if first is None else min(first, i)
    return first


def _failure_metrics(result: RunResult, en: np.ndarray, thr: float) -> list[dict]:
    t = np.asarray(result.t, dtype=float)
    k = t.shape[0]
    dt = float(result.dt)
    fails = _sorted_failures(result)
    out = []
    for j, f in enumerate(fails):
        i0 = int(np.searchsorted(t, f.t - 0.5 * dt, side='left'))
        later = [g.t for g in fails[j + 1:] if g.t > f.t + 0.5 * dt]
        t_next = later[0] if later else None
        i1 = int(np.searchsorted(t, t_next - 0.5 * dt, side='left')) if later else k
        rec = {
            'time': float(f.t), 'step': int(f.step), 'actuator': f.actuator,
            'index': int(f.index), 'mode': f.mode, 'value': _as_float(f.value),
            'applied_value': _as_float(f.applied_value), 'source': f.source,
            'duration': float(f.duration), 'label': failure_label(f),
            'kind': 'restore' if f.mode == 'healthy' else 'failure',
            'window_end': float(t_next) if later else (float(t[-1]) if k else None),
            'peak_error': None, 't_peak': None, 'recovery_time': None, 'recovered': False,
            'first_return_time': None,
        }
        if i0 >= k or i1 <= i0:
            out.append(rec)
            continue
        seg = en[i0:i1]
        finite = np.isfinite(seg)
        if finite.any():
            ip = int(np.argmax(np.where(finite, seg, -np.inf)))
            rec['peak_error'] = float(seg[ip])
            rec['t_peak'] = float(t[i0 + ip])
        if not finite.all():
            rec['peak_error'] = None            # unbounded in this window
        above = ~(seg < thr)                    # NaN / inf count as above
        ends_run = i1 >= k
        diverged_here = ends_run and result.status == STATUS_DIVERGED
        # first return: the error is back under the threshold for the first time after
        # the failure transient took it above (recovery_time: back under for good)
        if above.any():
            ia = int(np.flatnonzero(above)[0])
            below_after = np.flatnonzero(~above[ia:])
            if below_after.size:
                rec['first_return_time'] = float(t[i0 + ia + int(below_after[0])] - f.t)
        else:
            rec['first_return_time'] = 0.0
        if not above.any():
            rec['recovery_time'] = 0.0
            rec['recovered'] = not diverged_here
        else:
            last = int(np.flatnonzero(above)[-1])
            if last < seg.shape[0] - 1 and not diverged_here:
                rec['recovery_time'] = float(t[i0 + last + 1] - f.t)
                rec['recovered'] = True
        out.append(rec)
    return out


def _timing_metrics(result: RunResult) -> dict | None:
    timing = result.timing
    if not timing:
        return None
    out: dict[str, object] = {}
    lat = timing.get('latency_s')
    if lat is not None:
        lat = np.asarray(lat, dtype=float).ravel()
        lat = lat[np.isfinite(lat)] * 1e3
        if lat.size:
            out['latency_median_ms'] = float(np.median(lat))
            out['latency_p99_ms'] = float(np.percentile(lat, 99))
            out['latency_max_ms'] = float(lat.max())
            out['latency_mean_ms'] = float(lat.mean())
        out['latency_samples'] = int(lat.size)
    missed = timing.get('missed')
    if missed is not None:
        missed = np.asarray(missed, dtype=bool).ravel()
        out['missed_periods'] = int(missed.sum())
        out['missed_fraction'] = float(missed.mean()) if missed.size else 0.0
    events = timing.get('watchdog') or []
    out['watchdog_events'] = len(events)
    return out


def _verdict(m: dict, label: str, thr: float) -> dict:
    status = m['status']
    all_finite = m['all_finite']
    bounded = status == STATUS_OK and all_finite
    fails = [f for f in m['failures'] if f['kind'] == 'failure']    # restores don't count
    recovered_all = bool(all(f['recovered'] for f in fails))
    n_rec = sum(1 for f in fails if f['recovered'])
    t_end = m['end_time']
    if status == STATUS_DIVERGED:
        before = [f for f in fails if f['time'] <= t_end + 1e-9]
        summary = f'{label}: DIVERGED at t = {_fmt_num(t_end, 4)} s'
        if before:
            summary += f' after {before[-1]["actuator"]} {before[-1]["mode"]}'
    elif status == STATUS_OK and not all_finite:
        summary = f'{label}: NOT BOUNDED (non-finite values from t = {_fmt_num(t_end, 4)} s)'
    elif status != STATUS_OK:
        summary = f'{label}: {status.upper()} at t = {_fmt_num(t_end, 4)} s'
        if m.get('message'):
            summary += f' ({m["message"]})'
    elif not fails:
        summary = (f'{label}: bounded, no failures (max ||e|| {_fmt_num(m["max_error"])}, '
                   f'final {_fmt_num(m["final_error"])})')
    else:
        peaks = ', '.join(_fmt_num(f['peak_error']) for f in fails)
        recs = ', '.join(f'{_fmt_num(f["recovery_time"])} s' if f['recovered'] else 'never'
                         for f in fails)
        back = f'back under {_fmt_threshold(thr)}' + (' in ' if recovered_all else ': ')
        summary = (f'{label}: bounded, recovered from {n_rec}/{len(fails)} failures '
                   f'(peaks {peaks}; {back}{recs})')
    return {'bounded': bool(bounded), 'recovered_all': recovered_all,
            'recovered': n_rec, 'failures': len(fails), 'summary': summary}


def compute_metrics(result: RunResult, thresholds: Mapping[str, object] | None = None,
                    *, label: str | None = None) -> dict:
    """Metrics of one run as a JSON-ready dict (non-finite numbers become None).

    ``thresholds`` may override ``'recovery'`` (||e|| level, default 1e-2),
    ``'last_window'`` (s, default 50) and ``'after'`` (list of times, default [60]
    when the run is longer than 60 s). ``label`` names the run in the verdict
    summary (default: the controller kind).
    """
    th = _thresholds(thresholds)
    thr = float(th['recovery'])
    t = np.asarray(result.t, dtype=float)
    k = t.shape[0]
    en = np.asarray(result.e_norm, dtype=float) if k else np.zeros(0)
    t0 = float(t[0]) if k else 0.0
    t_end = float(t[-1]) if k else 0.0
    duration = (t_end - t0 + float(result.dt)) if k else 0.0
    bad = _nonfinite_index(result)
    m: dict[str, object] = {
        'scenario': result.scenario, 'system': result.system,
        'controller': result.controller, 'mode': result.mode,
        'status': result.status, 'message': result.message,
        'dt': float(result.dt), 'duration': duration, 'steps': int(k),
        'start_time': t0, 'end_time': float(t[bad]) if bad is not None else t_end,
        'all_finite': bad is None,
    }
    m['failures'] = _failure_metrics(result, en, thr)
    if getattr(result, 'node_events', None):
        m['node_events'] = list(result.node_events)

    # max ||e|| over the final window (50 s, or the final half if the run is shorter)
    window = min(float(th['last_window']), 0.5 * duration) if k else 0.0
    sel = t >= t_end - window + 0.5 * float(result.dt) if window > 0 else np.arange(k) == k - 1
    m['max_error_last_50s'] = _finite_max(en[sel]) if k else None
    m['max_error_last_50s_window_s'] = window
    m['max_error_last_window'] = [float(t[sel][0]) if k else None, t_end]

    after = th['after']
    if after is None:
        after = [60.0] if duration > 60.0 else []
    m['thresholds'] = {'recovery': thr, 'last_window': float(th['last_window']),
                       'after': [float(a) for a in after]}
    m['max_error_after'] = {
        f'{float(a):g}': (_finite_max(en[t >= float(a) - 0.5 * float(result.dt)])
                          if k and float(a) <= t_end else None)
        for a in after}

    v = _cols(result.v, k)
    u = _cols(result.u, k)
    act = _names(result.actuator_names, v.shape[1], 'a')
    m['max_abs_v'] = _finite_max(np.abs(v)) if v.size else None
    m['max_abs_u'] = _finite_max(np.abs(u)) if u.size else None
    m['max_abs_v_per_actuator'] = {a: _finite_max(np.abs(v[:, i])) for i, a in enumerate(act)}
    if u.shape[1] == v.shape[1]:
        m['max_abs_u_per_actuator'] = {a: _finite_max(np.abs(u[:, i]))
                                       for i, a in enumerate(act)}
    m['max_error'] = _finite_max(en) if k else None
    m['final_error'] = _as_float(en[-1]) if k else None
    fin = en[np.isfinite(en)]
    m['rms_error'] = float(np.sqrt(np.mean(fin ** 2))) if fin.size else None
    # max ||theta|| over the second half against the first (drift: docs, "Noise")
    m['estimate_growth'] = estimate_growth(result)
    timing = _timing_metrics(result)
    if timing is not None:
        m['timing'] = timing
    system = _system(result)
    if system is not None and k:
        m.update(system.metrics(result))
    m['verdict'] = _verdict(m, label or result.controller, thr)
    return _jsonable(m)


# --------------------------------------------------------------------------- figures

def _title(result: RunResult, what: str, t_div: float | None) -> tuple[str, str]:
    title = f'{result.scenario} \u2014 {result.controller} controller: {what}'
    sub = f'{result.system}, {result.mode}'
    if t_div is not None:
        return (f'{title}\nDIVERGED at t = {_fmt_num(t_div, 4)} s ({sub})',
                _DIVERGED_COLOR)
    if result.status != STATUS_OK:
        end = _fmt_num(float(result.t[-1]), 4) if result.steps else '0'
        return f'{title}\n{result.status} at t = {end} s ({sub})', _DIVERGED_COLOR
    return f'{title}\n({sub})', 'black'


def _end_marker(result: RunResult) -> float | None:
    """Time of the red end line: the end of a diverged (or non-finite) run."""
    if result.steps == 0:
        return None
    bad = _nonfinite_index(result)
    if result.status == STATUS_DIVERGED:
        return float(result.t[bad]) if bad is not None else float(result.t[-1])
    if bad is not None:
        return float(result.t[bad])
    return None


def _failure_groups(result: RunResult) -> list[tuple[float, str]]:
    """(time, label) per distinct failure time (simultaneous labels joined)."""
    groups: list[tuple[float, list[str]]] = []
    tol = 0.5 * float(result.dt)
    for f in _sorted_failures(result):
        if groups and abs(groups[-1][0] - f.t) <= tol:
            groups[-1][1].append(failure_label(f))
        else:
            groups.append((float(f.t), [failure_label(f)]))
    return [(tf, '\n'.join(labels)) for tf, labels in groups]


def node_outages(result: RunResult) -> list[tuple[float, float, str]]:
    """(died, back, node) of each node outage of a respawned run (back: the run's end if never)."""
    t_end = float(result.t[-1]) if result.steps else 0.0
    out, down = [], {}
    for ev in getattr(result, 'node_events', None) or []:
        if ev['event'] == 'died':
            down.setdefault(ev['node'], ev['t'])
        elif ev['event'] == 'restarted' and ev['node'] in down:
            out.append((down.pop(ev['node']), ev['t'], ev['node']))
    out += [(t0, t_end, name) for name, t0 in down.items()]
    return sorted(out)


def _mark_time_axis(ax, result: RunResult, t_div: float | None, *, labels: bool,
                    span: tuple[float, float]) -> None:
    """Dotted failure lines, the red divergence line and (``labels``) their labels on top."""
    marks = [(tf, text, '0.15') for tf, text in _failure_groups(result)]
    for tf, _, _ in marks:
        ax.axvline(tf, color=_FAIL_COLOR, ls=':', lw=1.2, zorder=1)
    for t_died, t_back, name in node_outages(result):
        ax.axvspan(t_died, t_back, color=_NODE_COLOR, alpha=0.13, lw=0, zorder=0)
        marks.append((t_died, f'{name} down', _NODE_COLOR))
    if t_div is not None:
        ax.axvline(t_div, color=_DIVERGED_COLOR, lw=1.6, zorder=6)
        marks.append((t_div, 'diverged', _DIVERGED_COLOR))
    lo, hi = span
    marks = sorted(m for m in marks if lo <= m[0] <= hi)
    if not labels or not marks:
        return
    # labels on a secondary x axis above the panel (they never cover a curve); marks too
    # close for their labels side by side share one multi-line label
    fontsize = 7
    width_in = ax.figure.get_figwidth() * ax.get_position().width
    char_frac = 0.62 * fontsize / 72.0 / max(width_in, 1e-3)
    clusters: list[dict] = []
    for tm, text, color in marks:
        lines = text.split('\n')
        half = 0.5 * char_frac * max(len(line) for line in lines)
        pos = (tm - lo) / (hi - lo)
        c = clusters[-1] if clusters else None
        if c is not None and pos - c['pos'] < c['half'] + half + 0.01:
            c['times'].append(tm)
            c['lines'] += lines
            c['half'] = max(c['half'], half)
            c['colors'].add(color)
        else:
            clusters.append({'pos': pos, 'half': half, 'times': [tm], 'lines': list(lines),
                             'colors': {color}})
    ticks, texts, colors = [], [], []
    for c in clusters:
        lines = c['lines'] if len(c['lines']) <= 4 else (
            [*c['lines'][:3], f'(+{len(c["lines"]) - 3} more)'])
        color = next(iter(c['colors'])) if len(c['colors']) == 1 else '0.15'
        for j, tm in enumerate(c['times']):
            ticks.append(tm)
            texts.append('\n'.join(lines) if j == 0 else '')
            colors.append(color)
    sec = ax.secondary_xaxis('top')
    sec.set_xticks(ticks, labels=texts)
    sec.tick_params(axis='x', labelsize=fontsize, length=3, pad=1.5)
    for lab, color in zip(sec.get_xticklabels(), colors, strict=False):
        lab.set_color(color)


def _panels(n: int, *, what: str, result: RunResult, t_div, row_h: float = 1.9):
    """Figure with ``n`` time-axis panels sharing x; returns (fig, axes)."""
    n = max(n, 1)
    ncols = 1 if n <= 5 else (2 if n <= 12 else 3)
    nrows = -(-n // ncols)
    width = 10.0 if ncols == 1 else 6.0 * ncols
    fig = Figure(figsize=(width, 1.3 + row_h * nrows), dpi=_DPI, layout='constrained')
    grid = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
    axes = list(grid.flat)
    for i, ax in enumerate(axes):
        r = i // ncols
        if i >= n:
            ax.set_visible(False)
            continue
        last_in_col = (r == nrows - 1) or (i + ncols >= n)
        if last_in_col:
            ax.xaxis.set_tick_params(labelbottom=True)
            ax.set_xlabel('t [s]')
        ax.grid(True, alpha=0.3)
    title, color = _title(result, what, t_div)
    fig.suptitle(title, fontsize=11, color=color)
    return fig, axes[:n], ncols


def _finish_time_axes(axes, ncols: int, result: RunResult, t_div, t_max=None) -> None:
    t = np.asarray(result.t, dtype=float)
    lo = float(t[0]) if t.size else 0.0
    hi = float(t[-1]) if t.size else 1.0
    if t_max is not None:
        hi = max(hi, t_max)
    if hi <= lo:
        hi = lo + max(float(result.dt), 1e-9)
    if t_div is not None and t_div >= hi - 0.005 * (hi - lo):
        hi = t_div + 0.01 * (hi - lo)    # keep the red end line off the axis spine
    for i, ax in enumerate(axes):
        ax.set_xlim(lo, hi)
        _mark_time_axis(ax, result, t_div, labels=i < ncols, span=(lo, hi))


def _save(fig: Figure, path: str) -> None:
    fig.savefig(path, dpi=_DPI)


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha='center', va='center', color='0.4')


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, framealpha=0.85, **kw)


def _fig_legend(fig: Figure, ax) -> None:
    """One legend for the whole figure, below the panels (curves of ``ax`` as examples)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc='outside lower center', ncol=len(handles), fontsize=8,
                   frameon=False)


def _measured_curve(ax, result: RunResult, field: str, i: int, color: str | None = None) -> None:
    """The measured samples of ``field``[i] (what the controller read), under the true curve.

    Drawn thin, only when the run had sensor faults (gaps where a sample was invalid).
    """
    if result.sensed != field or not result.has_sensor_faults:
        return
    m = _cols(result.measured, result.steps)
    if i >= m.shape[1]:
        return
    names = list(result.sensor_names or [])
    what = names[i] if i < len(names) else f'{field}{i + 1}'
    curve(ax, result.t, m[:, i], color=color or _MEASURED_COLOR, lw=0.7, alpha=0.55,
          zorder=1, label=f'measured {what} (sensors/measured)' if color is None else
          '_nolegend_')


def plot_outputs(result: RunResult, path: str) -> None:
    """``outputs.png``: one panel per output channel, y_i and y_m,i against t."""
    k = result.steps
    y = _cols(result.y, k)
    ym = _cols(result.y_m, k)
    names = _names(result.output_names, y.shape[1], 'y')
    t_div = _end_marker(result)
    fig, axes, ncols = _panels(y.shape[1], what='outputs y and reference-model outputs y_m',
                               result=result, t_div=t_div)
    if y.shape[1] == 0:
        _no_data(axes[0], 'no outputs recorded')
    for i, ax in enumerate(axes[:y.shape[1]]):
        curve(ax, result.t, y[:, i], color=_MAIN_COLOR, lw=1.4,
                label='plant output $y_i$')
        _measured_curve(ax, result, 'y', i)
        if i < ym.shape[1]:
            curve(ax, result.t, ym[:, i], color=_MODEL_COLOR, lw=1.2, ls='--',
                    label='reference-model output $y_{m,i}$')
        ax.set_ylabel(names[i])
    _fig_legend(fig, axes[0])
    _finish_time_axes(axes, ncols, result, t_div)
    _save(fig, path)


def plot_error(result: RunResult, path: str, *, baselines: Mapping[str, RunResult] | None = None,
               threshold: float = 1e-2) -> None:
    """``error.png``: ||e|| (log) with dashed baselines and the recovery-threshold line."""
    t_div = _end_marker(result)
    fig, axes, ncols = _panels(1, what='tracking-error norm ||e||', result=result, t_div=t_div,
                               row_h=4.0)
    ax = axes[0]
    t_max = None
    for j, (name, b) in enumerate((baselines or {}).items()):
        if b.steps == 0:
            continue
        en_b = np.clip(np.nan_to_num(b.e_norm, nan=np.nan, posinf=np.nan), LOG_FLOOR, None)
        b_div = _end_marker(b)
        lab = f'{name} ({b.controller})' if name != b.controller else name
        if b_div is not None:
            lab += f' \u2014 diverged at {_fmt_num(b_div, 4)} s'
        color = _BASELINE_COLORS[j % len(_BASELINE_COLORS)]
        curve(ax, b.t, en_b, color=color, ls='--', lw=1.1, label=lab, zorder=2)
        if b_div is not None:
            finite = np.flatnonzero(np.isfinite(en_b))
            if finite.size:
                i = finite[-1]
                ax.plot([b.t[i]], [en_b[i]], 'x', color=color, ms=8, mew=2, zorder=4)
        t_max = max(t_max or 0.0, float(b.t[-1]))
    if result.steps:
        en = np.clip(np.nan_to_num(result.e_norm, nan=np.nan, posinf=np.nan), LOG_FLOOR, None)
        curve(ax, result.t, en, color='black', lw=1.3,
                label=f'{result.controller} (this run)', zorder=3)
    else:
        _no_data(ax, 'no samples')
    ax.axhline(threshold, color='0.45', lw=1.0, ls='-.', zorder=1,
               label=f'recovery threshold {_fmt_threshold(threshold)}')
    ax.set_yscale('log')
    ax.set_ylabel('||e||')
    _legend(ax, loc='best')
    _finish_time_axes(axes, ncols, result, t_div, t_max)
    _save(fig, path)


def _state_groups(n: int, max_panels: int = 12) -> list[list[int]]:
    per = max(1, -(-n // max_panels))
    return [list(range(i, min(n, i + per))) for i in range(0, n, per)]


def plot_states(result: RunResult, path: str) -> None:
    """``states.png``: plant states against t (one panel per state, grouped if many)."""
    k = result.steps
    x = _cols(result.x, k)
    names = _names(result.state_names, x.shape[1], 'x')
    groups = _state_groups(x.shape[1]) or [[]]
    t_div = _end_marker(result)
    fig, axes, ncols = _panels(len(groups), what='plant states x', result=result, t_div=t_div,
                               row_h=1.7)
    if x.shape[1] == 0:
        _no_data(axes[0], 'no states recorded')
    for ax, g in zip(axes, groups, strict=False):
        for c, i in enumerate(g):
            curve(ax, result.t, x[:, i], color=f'C{c}', lw=1.2, label=names[i])
            _measured_curve(ax, result, 'x', i, color=f'C{c}' if len(g) > 1 else None)
        if len(g) == 1:
            ax.set_ylabel(names[g[0]])
        elif g:
            _legend(ax, loc='best', ncol=min(len(g), 4))
    _finish_time_axes(axes, ncols, result, t_div)
    _save(fig, path)


def _failed_spans(result: RunResult, actuator: str, t_end: float) -> list[tuple[float, float]]:
    """Time intervals during which ``actuator`` is in a failure mode."""
    spans = []
    start = None
    for f in _sorted_failures(result):
        if f.actuator != actuator or getattr(f, 'target', 'actuator') != 'actuator':
            continue
        if start is not None:
            spans.append((start, f.t))
            start = None
        if f.mode != 'healthy':
            if f.duration and f.duration > 0:
                spans.append((f.t, min(f.t + f.duration, t_end)))
            else:
                start = f.t
    if start is not None:
        spans.append((start, t_end))
    return [(a, b) for a, b in spans if b > a]


def plot_inputs(result: RunResult, path: str) -> None:
    """``inputs.png``: commanded v and applied u, one panel per actuator."""
    k = result.steps
    v = _cols(result.v, k)
    u = _cols(result.u, k)
    n = max(v.shape[1], u.shape[1])
    names = _names(result.actuator_names, n, 'a')
    t_div = _end_marker(result)
    t_end = float(result.t[-1]) if k else 0.0
    fig, axes, ncols = _panels(n, what='actuator inputs (commanded v, applied u)',
                               result=result, t_div=t_div, row_h=1.6)
    if n == 0:
        _no_data(axes[0], 'no actuators recorded')
    for i, ax in enumerate(axes[:n]):
        if i < v.shape[1]:
            curve(ax, result.t, v[:, i], color=_MAIN_COLOR, lw=3.0, alpha=0.5,
                    label='commanded v')
        if i < u.shape[1]:
            curve(ax, result.t, u[:, i], color='black', lw=0.9, label='applied u')
        for a, b in _failed_spans(result, names[i], t_end):
            ax.axvspan(a, b, color='C1', alpha=0.12, lw=0, zorder=0)
        ax.set_ylabel(names[i])
    if any(_failed_spans(result, a, t_end) for a in names):
        axes[0].axvspan(0, 0, color='C1', alpha=0.12, lw=0, label='actuator failed')
    _fig_legend(fig, axes[0])
    _finish_time_axes(axes, ncols, result, t_div)
    _save(fig, path)


def plot_estimates(result: RunResult, path: str) -> None:
    """``estimates.png``: norms of the estimate groups (log y when spanning decades)."""
    k = result.steps
    est = _cols(result.estimate_norms, k)
    names = _names(result.estimate_names, est.shape[1], 'est')
    t_div = _end_marker(result)
    fig, axes, ncols = _panels(1, what='parameter-estimate norms', result=result, t_div=t_div,
                               row_h=3.6)
    ax = axes[0]
    vals = est[np.isfinite(est)]
    pos = vals[vals > 0]
    log = bool(pos.size and pos.max() / pos.min() > 1e3)
    floor = max(float(pos.min()) * 0.5, LOG_FLOOR) if log else None
    for i in range(est.shape[1]):
        yy = np.clip(est[:, i], floor, None) if log else est[:, i]
        curve(ax, result.t, yy, color=f'C{i % 10}', lw=1.3, label=names[i])
    if est.shape[1] == 0:
        _no_data(ax, 'no estimates recorded')
    if log:
        ax.set_yscale('log')
    ax.set_ylabel('||estimate||')
    _legend(ax, loc='best', ncol=min(max(est.shape[1], 1), 4))
    _finish_time_axes(axes, ncols, result, t_div)
    _save(fig, path)


def estimate_total(result: RunResult) -> np.ndarray:
    """||theta|| of all estimate groups together at every step (sqrt of the sum of squares)."""
    est = _cols(result.estimate_norms, result.steps)
    return np.sqrt(np.sum(est ** 2, axis=1)) if est.shape[1] else np.zeros(result.steps)


def estimate_growth(result: RunResult) -> float | None:
    """The drift ratio: max ||theta|| over [T/2, T] / max over [0, T/2] (None: no estimates).

    The drift test of the long noisy runs (docs): bounded means <= 1.05.
    """
    tot = estimate_total(result)
    k = tot.shape[0]
    if k < 2 or not _cols(result.estimate_norms, k).shape[1]:
        return None
    first, second = tot[:k // 2], tot[k // 2:]
    a, b = _finite_max(first), _finite_max(second)
    if a is None or b is None or a == 0:
        return None
    return float(b / a)


#: drift test of the long noisy runs (the noise study in docs/): growth <= this is "bounded"
GROWTH_BOUNDED = 1.05


def _window_s(result: RunResult) -> float:
    """The moving window of the variants' tracking panel: 5 s, at most 1/100 of the run.

    Rounded to 1, 2 or 5 times a power of ten, and never under 10 steps.
    """
    t = np.asarray(result.t, dtype=float)
    span = float(t[-1] - t[0]) if t.size > 1 else float(result.dt)
    w = max(min(5.0, span / 100.0 * 1.001), 10.0 * float(result.dt), 1e-9)
    p = 10.0 ** math.floor(math.log10(w))
    return max((m * p for m in (1.0, 2.0, 5.0, 10.0) if m * p <= w * (1 + 1e-9)), default=p)


def moving_rms(t, y, window: float, hop: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RMS of ``y`` over the preceding ``window`` seconds, every ``hop`` s (default window/4).

    (times, values): each value is the RMS of the finite samples with t in
    (tau - window, tau] (fewer at the start of the run), from a cumulative sum
    of y^2, so any sampling (decimated, gaps) is fine. NaN where a window holds
    no finite sample. Cost: one pass over ``y`` plus two searches per point.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size == 0:
        return np.zeros(0), np.zeros(0)
    hop = window / 4.0 if hop is None else hop
    ok = np.isfinite(y)
    c = np.concatenate([[0.0], np.cumsum(np.where(ok, y * y, 0.0))])
    n = np.concatenate([[0], np.cumsum(ok)])
    tau = np.arange(t[0] + hop, t[-1] + 0.5 * hop, hop) if t[-1] > t[0] else t[-1:]
    tau[-1:] = np.minimum(tau[-1:], t[-1])
    hi = np.searchsorted(t, tau, side='right')
    lo = np.searchsorted(t, tau - window, side='right')
    cnt = n[hi] - n[lo]
    with np.errstate(invalid='ignore', divide='ignore'):
        val = np.sqrt(np.maximum(c[hi] - c[lo], 0.0) / cnt)
    return tau, np.where(cnt > 0, val, np.nan)


def tracking_floor(result: RunResult, t_from: float | None = None) -> float | None:
    """RMS of ||e|| over t >= ``t_from`` (default: the last quarter of the run).

    None without finite samples there.
    """
    if result.steps == 0:
        return None
    t = np.asarray(result.t, dtype=float)
    if t_from is None:
        t_from = t[-1] - 0.25 * (t[-1] - t[0])
    en = result.e_norm
    m = (t >= t_from) & np.isfinite(en)
    return float(np.sqrt(np.mean(en[m] ** 2))) if m.any() else None


def plot_variants(result: RunResult, variants: Mapping[str, RunResult], path: str,
                  main_label: str | None = None) -> None:
    """``variants.png``: ||theta|| (all groups) and the moving RMS of ||e||, per run.

    This run and each ``report.variants`` run: the comparison the long noisy runs
    are about. Top: ||theta|| of all estimate groups together (log), with T/2
    marked; the legend gives each run's :func:`estimate_growth` (max over
    [T/2, T] / max over [0, T/2]) and calls it bounded when <= 1.05. Bottom: the
    RMS of ||e|| over a moving window of a few seconds (:func:`moving_rms`; the raw
    ||e|| of millions of steps would be a solid band), and each run's tracking
    floor (:func:`tracking_floor`: RMS of ||e|| over the last quarter of the longest run,
    the same window for every run; none for a run that did not end ok) in the legend.
    """
    t_div = _end_marker(result)
    win = _window_s(result)
    fig, axes, ncols = _panels(2, what='estimate norm ||theta|| and tracking error ||e||: '
                                       'this run and the report.variants runs',
                               result=result, t_div=t_div, row_h=3.3)
    runs = [(f'{main_label or result.controller} (this run)', result), *variants.items()]
    t0 = float(result.t[0]) if result.steps else 0.0
    # the floor's window: the last quarter of the longest run, the same for every run
    t1 = max([float(r.t[-1]) for _, r in runs if r.steps] or [1.0])
    span = t1 - t0
    t_floor = t1 - 0.25 * span
    for j, (name, run) in enumerate(runs):
        if run.steps == 0:
            continue
        color = 'black' if j == 0 else f'C{(j - 1) % 10}'
        lw = 1.5 if j == 0 else 1.1
        g = estimate_growth(run)
        facts = []
        if g is not None:
            verdict = 'bounded' if g <= GROWTH_BOUNDED else f'> {GROWTH_BOUNDED:g}, grows'
            facts.append(f'growth {g:#.3g}'.rstrip('.') + ': ' + verdict)
        fl = tracking_floor(run, t_floor) if run.status == STATUS_OK else None
        if fl is not None:
            facts.append(f'floor {fl:.2g}')
        end = _end_marker(run)
        if run.status != STATUS_OK:
            at = end if end is not None else float(run.t[-1])
            facts.append(f'{run.status} at {_fmt_num(at, 4)} s')
        lab = name + (' \u2014 ' + ', '.join(facts) if facts else '')
        curve(axes[0], run.t, np.clip(estimate_total(run), LOG_FLOOR, None), color=color,
              lw=lw, label=lab)
        tau, rms = moving_rms(run.t, run.e_norm, win)
        axes[1].plot(tau, np.clip(rms, LOG_FLOOR, None), color=color, lw=lw)
        if end is not None and run is not result:
            tot = estimate_total(run)
            tot = tot[np.isfinite(tot)]
            if tot.size:
                axes[0].plot([end], [max(float(tot[-1]), LOG_FLOOR)], 'x', color=color, ms=7)
    if result.steps > 1:
        tm = t0 + 0.5 * span            # T/2 of the full-length runs (their growth's split)
        for ax in axes:
            ax.axvline(tm, color='0.55', ls='--', lw=0.9, zorder=1)
        axes[0].text(tm, 0.98, ' T/2 ', transform=axes[0].get_xaxis_transform(), ha='left',
                     va='top', fontsize=7, color='0.35')
    axes[0].set_yscale('log')
    axes[0].set_ylabel('||theta|| (all groups)')
    axes[1].set_yscale('log')
    axes[1].set_ylabel(f'RMS of ||e|| over the\npreceding {_fmt_num(win, 3)} s')
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc='outside lower center', ncol=1, fontsize=8,
                   frameon=False, title=f'growth = max ||theta|| over [T/2, T] / over [0, T/2] '
                   f'(bounded: <= {GROWTH_BOUNDED:g}); floor = RMS of ||e|| over '
                   f'[{_fmt_num(t_floor, 4)}, {_fmt_num(t1, 4)}] s', title_fontsize=8)
    _finish_time_axes(axes, ncols, result, t_div, t_max=t1)
    _save(fig, path)


def plot_timing(result: RunResult, path: str) -> None:
    """``timing.png``: latency histogram, latency against t and missed periods over time."""
    timing = result.timing or {}
    dt = float(result.dt)
    lat = np.asarray(timing.get('latency_s', []), dtype=float).ravel() * 1e3
    missed = np.asarray(timing.get('missed', []), dtype=bool).ravel()
    t0 = float(result.t[0]) if result.steps else 0.0

    def time_base(n: int) -> np.ndarray:
        if n == result.steps:
            return np.asarray(result.t, dtype=float)
        return t0 + np.arange(n) * dt

    t_div = _end_marker(result)
    fig = Figure(figsize=(10.0, 8.5), dpi=_DPI, layout='constrained')
    gs = fig.add_gridspec(3, 1, height_ratios=[1.2, 1.0, 1.0])
    ax_h = fig.add_subplot(gs[0])
    ax_l = fig.add_subplot(gs[1])
    ax_m = fig.add_subplot(gs[2], sharex=ax_l)
    title, color = _title(result, 'control-step timing', t_div)
    fig.suptitle(title, fontsize=11, color=color)

    fin = lat[np.isfinite(lat)]
    if fin.size:
        med, p99, mx = np.median(fin), np.percentile(fin, 99), fin.max()
        lo = float(fin[fin > 0].min()) if (fin > 0).any() else 0.0
        if lo > 0 and mx / lo > 20.0:    # long tail: log-spaced bins on a log axis
            ax_h.hist(fin[fin > 0], bins=np.geomspace(lo, mx, 81), color='C0', alpha=0.8)
            ax_h.set_xscale('log')
        else:
            ax_h.hist(fin, bins=80, color='C0', alpha=0.8)
        ax_h.set_yscale('log')
        ax_h.axvline(med, color='C2', lw=1.2, label=f'median {med:.3g} ms')
        ax_h.axvline(p99, color='C1', lw=1.2, label=f'p99 {p99:.3g} ms')
        ax_h.axvline(dt * 1e3, color='C3', ls='--', lw=1.2, label=f'period {dt * 1e3:.3g} ms')
        ax_h.set_title(f'latency: median {med:.3g} ms, p99 {p99:.3g} ms, max {mx:.3g} ms',
                       fontsize=10)
        _legend(ax_h, loc='upper right')
        tl = time_base(lat.size)
        curve(ax_l, tl, np.clip(lat, 1e-6, None), color='C0', lw=0.9,
                  label='latency')
        ax_l.axhline(dt * 1e3, color='C3', ls='--', lw=1.0, label='period')
        ax_l.set_yscale('log')
        _legend(ax_l, loc='upper right')
    else:
        _no_data(ax_h, 'no latency data')
        _no_data(ax_l, 'no latency data')
    ax_h.set_xlabel('latency [ms]')
    ax_h.set_ylabel('steps')
    ax_l.set_ylabel('latency [ms]')

    if missed.size:
        tm = time_base(missed.size)
        curve(ax_m, tm, np.cumsum(missed), color='C3', lw=1.3,
                  label=f'missed periods (total {int(missed.sum())}, '
                        f'{100.0 * missed.mean():.2g} %)')
        idx = np.flatnonzero(missed)
        if idx.size:
            shown = idx if idx.size <= MAX_POINTS else idx[:: -(-idx.size // MAX_POINTS)]
            ax_m.plot(tm[shown], np.zeros(shown.size), '|', color='C3', ms=8, alpha=0.6)
    else:
        _no_data(ax_m, 'no missed-period data')
    for ev in timing.get('watchdog') or []:
        te = _as_float(ev.get('t')) if isinstance(ev, Mapping) else None
        if te is not None:
            ax_m.axvline(te, color='C4', lw=1.0, alpha=0.7)
    n_wd = len(timing.get('watchdog') or [])
    if n_wd:
        ax_m.plot([], [], color='C4', lw=1.0, label=f'watchdog events ({n_wd})')
    ax_m.set_ylabel('missed (cumulative)')
    ax_m.set_xlabel('t [s]')
    _legend(ax_m, loc='upper left')
    ax_l.xaxis.set_tick_params(labelbottom=False)
    for ax in (ax_h, ax_l, ax_m):
        ax.grid(True, alpha=0.3)
    _finish_time_axes([ax_l, ax_m], 1, result, t_div)
    _save(fig, path)


# --------------------------------------------------------------------------- entry points

def _system(result: RunResult):
    """The registered System of a result, or None (a bag of an unknown system still reports)."""
    from .systems import UnknownSystem, system_named
    try:
        return system_named(result.system or None)
    except UnknownSystem:
        return None


def _has_timing(result: RunResult) -> bool:
    timing = result.timing
    return bool(timing) and ('latency_s' in timing or 'missed' in timing)


_JOBS: list = []


def _draw_job(i: int) -> tuple[str, str | None]:
    """Draw figure ``i`` of :data:`_JOBS` (in a forked worker or inline): (name, error)."""
    name, job, path = _JOBS[i]
    try:
        job(path)
        return name, None
    except Exception as exc:  # noqa: BLE001 - a broken figure must not lose the metrics
        _LOG.exception('report: could not draw %s', name)
        return name, f'{type(exc).__name__}: {exc}'


class ReportJob:
    """A report being written: figures drawn by forked worker processes, metrics at :meth:`wait`.

    With ``processes`` > 1 (and the ``fork`` start method) the figures are
    drawn by a pool of that many forked processes (they inherit the result; only
    names and errors come back), so the caller can do other work meanwhile
    (``ftc-ros run`` writes the bag); otherwise everything happens in
    :meth:`wait`. Fork only from a process with no other threads running (the
    pool is created in the constructor, before the caller starts any).
    """

    def __init__(self, result: RunResult, out_dir, *,
                 baselines: Mapping[str, RunResult] | None = None,
                 thresholds: Mapping[str, object] | None = None, processes: int = 1,
                 variants: Mapping[str, RunResult] | None = None,
                 main_label: str | None = None):
        self.result = result
        self.out_dir = os.fspath(out_dir)
        os.makedirs(self.out_dir, exist_ok=True)
        variants = dict(variants or {})
        # variants are compared like baselines (error.png, metrics), and get their own figure
        self.baselines = {**dict(baselines or {}), **variants}
        self.th = _thresholds(thresholds)
        baselines = self.baselines
        th = self.th
        jobs = [
            ('outputs.png', lambda p: plot_outputs(result, p)),
            ('error.png', lambda p: plot_error(result, p, baselines=baselines,
                                               threshold=float(th['recovery']))),
            ('states.png', lambda p: plot_states(result, p)),
            ('inputs.png', lambda p: plot_inputs(result, p)),
            ('estimates.png', lambda p: plot_estimates(result, p)),
        ]
        system = _system(result)
        if system is not None:
            jobs += list(system.report_figures(result, baselines))
        if _has_timing(result):
            jobs.append(('timing.png', lambda p: plot_timing(result, p)))
        if variants:
            jobs.append(('variants.png', lambda p: plot_variants(result, variants, p,
                                                                 main_label)))
        self.jobs = [(name, job, os.path.join(self.out_dir, name)) for name, job in jobs]
        self._pool = self._async = None
        n = min(int(processes), len(self.jobs))
        # fork only a process with no other threads (a forked copy of a lock another thread
        # holds would never be released: rclpy's executors, bag compression threads)
        if n > 1 and 'fork' in mp.get_all_start_methods() and threading.active_count() == 1:
            _JOBS[:] = self.jobs
            self._pool = mp.get_context('fork').Pool(n)
            # the costliest figures (most panels, baselines) first
            first = [i for i, (name, _, _) in enumerate(self.jobs)
                     if name in ('inputs.png', 'error.png')]
            order = first + [i for i in range(len(self.jobs)) if i not in first]
            self._async = self._pool.map_async(_draw_job, order, chunksize=1)

    def wait(self) -> dict:
        """Finish the figures, compute and write ``metrics.json``; return the metrics."""
        metrics = compute_metrics(self.result, self.th)
        if self.baselines:
            metrics['baselines'] = {name: compute_metrics(b, self.th, label=name)
                                    for name, b in self.baselines.items()}
        if self._async is not None:
            try:
                done = self._async.get()
            finally:
                self._pool.close()
                self._pool.join()
                _JOBS.clear()
        else:
            _JOBS[:] = self.jobs
            try:
                done = [_draw_job(i) for i in range(len(self.jobs))]
            finally:
                _JOBS.clear()
        errs = dict(done)
        figures = [name for name, _, _ in self.jobs if errs.get(name, '') is None]
        errors = {name: err for name, err in done if err is not None}
        metrics['figures'] = figures
        if errors:
            metrics['figure_errors'] = errors
        with open(os.path.join(self.out_dir, 'metrics.json'), 'w', encoding='utf-8') as fh:
            json.dump(metrics, fh, indent=2, allow_nan=False)
            fh.write('\n')
        return metrics


def write_report(result: RunResult, out_dir, *,
                 baselines: Mapping[str, RunResult] | None = None,
                 thresholds: Mapping[str, object] | None = None, processes: int = 1) -> dict:
    """Write the figures and ``metrics.json`` of ``result`` into ``out_dir``; return the metrics.

    ``baselines`` maps a name (e.g. ``'frozen adaptation'``) to a comparison run of
    the same scenario: it gets its own metrics under ``metrics['baselines'][name]``
    and is overlaid (dashed) in ``error.png``. ``thresholds``: see
    :func:`compute_metrics`. A figure that fails to draw is logged and listed under
    ``metrics['figure_errors']``; ``metrics.json`` is written regardless.
    ``processes``: draw the figures in that many forked processes (see :class:`ReportJob`).
    """
    return ReportJob(result, out_dir, baselines=baselines, thresholds=thresholds,
                     processes=processes).wait()


def _csv_name(s: str) -> str:
    return re.sub(r'[\s,;"]+', '_', str(s).strip()) or '_'


def write_csv(result: RunResult, path) -> None:
    """Write all series of ``result`` as one CSV file, one row per control step.

    Header: ``t, x_*, y_*, r_*, y_m_*, e_*, v_<actuator>, u_<actuator>, est_<name>``.
    """
    k = result.steps
    x = _cols(result.x, k)
    y = _cols(result.y, k)
    r = _cols(result.r, k)
    ym = _cols(result.y_m, k)
    e = _cols(result.e, k)
    v = _cols(result.v, k)
    u = _cols(result.u, k)
    est = _cols(result.estimate_norms, k)
    out_names = _names(result.output_names, y.shape[1], '')
    r_names = out_names if r.shape[1] == y.shape[1] else [str(i) for i in range(r.shape[1])]
    act = _names(result.actuator_names, max(v.shape[1], u.shape[1]), '')
    header = ['t']
    header += ['x_' + _csv_name(s) for s in _names(result.state_names, x.shape[1], '')]
    header += ['y_' + _csv_name(s) for s in out_names]
    header += ['r_' + _csv_name(s) for s in r_names]
    header += ['y_m_' + _csv_name(s) for s in _names(result.output_names, ym.shape[1], '')]
    header += ['e_' + _csv_name(s) for s in _names(result.output_names, e.shape[1], '')]
    header += ['v_' + _csv_name(s) for s in act[:v.shape[1]]]
    header += ['u_' + _csv_name(s) for s in act[:u.shape[1]]]
    header += ['est_' + _csv_name(s) for s in _names(result.estimate_names, est.shape[1], '')]
    data = np.column_stack([np.asarray(result.t, dtype=float).reshape(k, 1),
                            x, y, r, ym, e, v, u, est]) if k else np.zeros((0, len(header)))
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    with open(path, 'w', encoding='utf-8', newline='') as fh:
        csv.writer(fh).writerow(header)
        if k:
            np.savetxt(fh, data, delimiter=',', fmt='%.10g')


def summary_text(metrics: Mapping[str, object]) -> str:
    """Return a few console lines: run, verdict, per-failure numbers, timing, baselines."""
    m = metrics
    lines = [(f"{m.get('scenario')} [{m.get('system')}, {m.get('controller')}, "
              f"{m.get('mode')}]: status {m.get('status')}, {m.get('steps')} steps of "
              f"{_fmt_num(m.get('dt'), 3)} s ({_fmt_num(m.get('duration'), 4)} s)")]
    verdict = m.get('verdict') or {}
    lines.append('  verdict: ' + str(verdict.get('summary', '')))
    if m.get('message'):
        lines.append(f"  message: {m['message']}")
    for f in m.get('failures') or []:
        rec = (f"back under threshold for good after {_fmt_num(f.get('recovery_time'), 3)} s"
               if f.get('recovered') else 'NOT recovered')
        lines.append(f"  {f.get('label')}: peak ||e|| {_fmt_num(f.get('peak_error'), 3)} "
                     f"at t = {_fmt_num(f.get('t_peak'), 4)} s, {rec}")
    lines.append(f"  max ||e|| over the last {_fmt_num(m.get('max_error_last_50s_window_s'), 3)}"
                 f" s: {_fmt_num(m.get('max_error_last_50s'), 3)}, final "
                 f"{_fmt_num(m.get('final_error'), 3)}, rms {_fmt_num(m.get('rms_error'), 3)}; "
                 f"max |v| {_fmt_num(m.get('max_abs_v'), 3)}, "
                 f"max |u| {_fmt_num(m.get('max_abs_u'), 3)}")
    timing = m.get('timing')
    if timing:
        lines.append(f"  timing: latency median {_fmt_num(timing.get('latency_median_ms'), 3)} ms,"
                     f" p99 {_fmt_num(timing.get('latency_p99_ms'), 3)} ms, "
                     f"max {_fmt_num(timing.get('latency_max_ms'), 3)} ms; "
                     f"missed {timing.get('missed_periods', 0)} periods; "
                     f"{timing.get('watchdog_events', 0)} watchdog events")
    for ev in m.get('node_events') or []:
        lines.append(f"  node: {ev['message']} (t = {_fmt_num(ev['t'], 4)} s)")
    for name, b in (m.get('baselines') or {}).items():
        lines.append(f"  baseline {(b.get('verdict') or {}).get('summary', name)}")
    return '\n'.join(lines)
