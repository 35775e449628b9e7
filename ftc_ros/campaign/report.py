"""Report of a parameter campaign (``DIR/campaign.sqlite``): figures, worst cases, exports.

:func:`write_campaign_report` reads the campaign database the driver writes
(read-only, so it may run while the campaign does) and writes into
``DIR/report`` (or ``out_dir``)

* ``heatmap_<colA>__<colB>_peak_error.png`` and ``..._recovery_time.png`` for
  pairs of swept axes (all pairs, at most :data:`MAX_PAIRS`, or the ``pairs``
  asked for): each cell is the worst case with those two axis values, worst
  over every other axis (the largest peak error / the longest recovery time).
  Diverged cells are red with an ``x``, cells where a case never recovered are
  grey and hatched, cells whose cases did not run (refused, crashed, error)
  light grey; refused, crashed and error cases take no part in the colour and
  are counted in the subtitle. Numeric axes with more than
  :data:`MAX_CATEGORIES` distinct values (random or Sobol sampling) are binned
  into :data:`N_BINS` bins, categorical axes (TEXT columns) are categories.
  Peak error is on a log colour scale; cell values are written in when the
  grid is at most :data:`ANNOTATE_MAX` x :data:`ANNOTATE_MAX`.
* ``sweep_<col>.png`` instead when the campaign sweeps one axis only: peak
  error and recovery time of every case against that axis, the worst per
  value (or bin) joined by a line.
* ``recovery_times.png``: histogram of the recovery times of the cases that
  ran, with the counts that recovered, never recovered and diverged.
* ``worst.md``: the summary, the figures and the ``top`` worst cases, each with
  the ``ftc-ros run BASE --set KEY=VALUE ...`` command that reruns it as a
  normal scenario; ``summary.json``: the summary dict.
* ``cases.csv`` (``csv=True``): every column of the ``cases`` table but
  ``metrics``; ``cases.parquet`` (``parquet=True``, needs pyarrow).

"Worst" is diverged first, then the ``worst_by`` column descending, missing
values (NULL) last; for ``worst_by='recovery_time'`` a case that ran and never
recovered counts as an infinite recovery time. "Ran" is status ``ok`` or
``diverged``; the share recovered is ``recovered_all == 1`` among those.

No ROS imports; matplotlib is imported when a figure is drawn.
"""
from __future__ import annotations

import csv as _csv
import json
import math
import shlex
import sqlite3
import statistics
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from ..report import _as_float, _jsonable

#: Name of the campaign database inside the campaign folder.
DB_NAME = 'campaign.sqlite'
#: Case statuses, in the order the summary lists them.
STATUSES = ('ok', 'diverged', 'error', 'refused', 'crashed')
#: Statuses of cases that ran (the simulation went to its end or diverged).
RAN = ('ok', 'diverged')
#: Most axis pairs drawn when ``pairs`` is not given.
MAX_PAIRS = 6
#: A numeric axis with more distinct values than this is binned.
MAX_CATEGORIES = 12
#: Number of bins of a binned numeric axis.
N_BINS = 8
#: Cell values are written in up to this many rows and columns.
ANNOTATE_MAX = 12
#: Metrics drawn as heat maps (column of the cases table, file suffix).
METRICS = ('peak_error', 'recovery_time')

_DPI = 110
_DIVERGED_COLOR = '#d62728'
_NEVER_COLOR = '0.78'
_NOT_RUN_COLOR = '0.93'
_CMAP = 'viridis'
_MD_MAX_NOT_RUN = 20


class CampaignReportError(ValueError):
    """A campaign folder without a readable database, without cases, or a bad argument."""


@dataclass(frozen=True)
class Axis:
    """One swept axis: the scenario key, its column in ``cases`` and its kind."""

    key: str
    column: str
    kind: str = 'numeric'       # 'numeric' | 'categorical'
    scale: bool = False         # the column holds a factor applied to the base entry

    @property
    def label(self) -> str:
        """Axis label for figures and tables."""
        return f'{self.key} (× base)' if self.scale else self.key


@dataclass
class Campaign:
    """The content of a campaign database: metadata, axes, column names and case rows."""

    path: Path
    meta: dict[str, Any]
    axes: list[Axis]
    columns: list[str]
    cases: list[dict[str, Any]] = field(default_factory=list)

    @property
    def scenario(self) -> str:
        """Scenario name (or the folder name when the metadata has none)."""
        return str(self.meta.get('scenario') or self.path.parent.name)

    @property
    def name(self) -> str:
        """The campaign's name (the spec's ``campaign.name``), else the scenario's."""
        spec = self.meta.get('spec')
        return str(spec.get('name') if isinstance(spec, dict) and spec.get('name')
                   else self.scenario)

    @property
    def base(self) -> str:
        """Path of the base scenario file (``SCENARIO.yaml`` when unknown)."""
        return str(self.meta.get('base') or self.meta.get('spec_file') or 'SCENARIO.yaml')


# --------------------------------------------------------------------------- reading


def _db_path(campaign_dir) -> Path:
    p = Path(campaign_dir)
    if p.is_file() and p.name == DB_NAME:
        return p
    return p / DB_NAME


def _json_or_text(text):
    if not isinstance(text, str):
        return text
    try:
        return json.loads(text)
    except ValueError:
        return text


def load_campaign(campaign_dir) -> Campaign:
    """Read ``campaign_dir/campaign.sqlite`` (read-only); return a :class:`Campaign`.

    Raises :class:`CampaignReportError` when there is no database, it cannot
    be read, or it has no cases.
    """
    db = _db_path(campaign_dir)
    if not db.is_file():
        raise CampaignReportError(f'{campaign_dir}: no {DB_NAME} (not a campaign folder, or '
                                  'the campaign has not started)')
    uri = db.resolve().as_uri() + '?mode=ro'
    try:
        tables, meta, info, cases = _read(uri)
    except sqlite3.OperationalError:
        # a WAL database in a folder this process cannot write (no -shm to create): read
        # the file as it is, which is right once the driver has finished
        try:
            tables, meta, info, cases = _read(uri + '&immutable=1')
        except sqlite3.DatabaseError as exc:
            raise CampaignReportError(f'{db}: cannot read the database ({exc})') from None
    except sqlite3.DatabaseError as exc:
        raise CampaignReportError(f'{db}: not a campaign database ({exc})') from None
    if tables is None:
        raise CampaignReportError(f'{db}: no cases table (the campaign has no cases)')
    columns = [r[1] for r in info]
    types = {r[1]: str(r[2] or '').upper() for r in info}
    if not cases:
        raise CampaignReportError(f'{db}: the campaign has no cases')
    return Campaign(db, meta, _axes(meta, columns, types), columns, cases)


def _read(uri: str):
    """(tables, meta, table_info rows, case rows) of the database; tables None: no cases."""
    con = sqlite3.connect(uri, uri=True)
    try:
        con.row_factory = sqlite3.Row
        tables = {r[0] for r in con.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table'")}
        if 'cases' not in tables:
            return None, {}, [], []
        meta: dict[str, Any] = {}
        if 'campaign' in tables:
            for r in con.execute('SELECT key, value FROM campaign'):
                meta[str(r[0])] = _json_or_text(r[1])
        info = [tuple(r) for r in con.execute('PRAGMA table_info(cases)')]
        names = {r[1] for r in info}
        order = ' ORDER BY idx, case_id' if {'idx', 'case_id'} <= names else ''
        cases = [dict(r) for r in con.execute('SELECT * FROM cases' + order)]
    finally:
        con.close()
    return tables, meta, info, cases


def _axes(meta: Mapping[str, Any], columns: Sequence[str], types: Mapping[str, str]) -> list[Axis]:
    listed = meta.get('axes')
    out: list[Axis] = []
    if isinstance(listed, list) and listed:
        for a in listed:
            if not isinstance(a, Mapping) or a.get('column') not in columns:
                continue
            kind = 'categorical' if a.get('kind') == 'categorical' else 'numeric'
            out.append(Axis(str(a.get('key') or a['column']), str(a['column']), kind,
                            bool(a.get('scale', False))))
        return out
    for c in columns:   # no axis list: every ax_ column, kind from its declared type
        if c.startswith('ax_'):
            numeric = any(t in types.get(c, '') for t in ('REAL', 'INT', 'NUM', 'FLOA', 'DOUB'))
            out.append(Axis(c[3:], c, 'numeric' if numeric else 'categorical'))
    return out


# --------------------------------------------------------------------------- small helpers


def _num(x) -> float | None:
    """A finite float, or None (NULL, NaN, inf, text)."""
    return None if isinstance(x, (str, bytes)) else _as_float(x)


def _fmt(x, sig: int = 3) -> str:
    """Short number: ``sig`` significant digits, ``n/a`` for missing."""
    if x is None:
        return 'n/a'
    if isinstance(x, float) and math.isinf(x):
        return 'inf' if x > 0 else '-inf'
    f = _num(x)
    if f is None:
        return str(x)
    return f'{f:.{sig}g}'


def _status(row: Mapping[str, Any]) -> str:
    return str(row.get('status') or 'pending')


def _never_recovered(row: Mapping[str, Any]) -> bool:
    """A case that ran to its end (ok) and did not recover from every failure."""
    return _status(row) == 'ok' and row.get('recovered_all') == 0


def _case_json(row: Mapping[str, Any], col: str) -> Any:
    v = row.get(col)
    return _json_or_text(v) if isinstance(v, str) else v


# --------------------------------------------------------------------------- summary


def summarize(camp: Campaign) -> dict[str, Any]:
    """Counts by status, forced cases, share recovered and recovery-time statistics."""
    rows = camp.cases
    status = dict.fromkeys(STATUSES, 0)
    for r in rows:
        s = _status(r)
        status[s] = status.get(s, 0) + 1
    ran = [r for r in rows if _status(r) in RAN]
    ok = [r for r in rows if _status(r) == 'ok']
    recovered = sum(1 for r in ran if r.get('recovered_all') == 1)
    times = [t for t in (_num(r.get('recovery_time')) for r in ok) if t is not None]
    peaks = [p for p in (_num(r.get('peak_error')) for r in ok) if p is not None]
    walls = [w for w in (_num(r.get('wall_s')) for r in rows) if w is not None]
    meta = camp.meta
    return {
        'campaign': camp.name, 'scenario': camp.scenario,
        'system': meta.get('system'),
        'base': meta.get('base'),
        'spec_file': meta.get('spec_file'),
        'spec_hash': meta.get('spec_hash'),
        'created': meta.get('created'),
        'axes': [a.key for a in camp.axes],
        'n_cases': len(rows),
        'n_planned': meta.get('n_cases'),
        'status': status,
        'forced': sum(1 for r in rows if r.get('check_result') == 'forced'),
        'ran': len(ran),
        'recovered': recovered,
        'never_recovered': sum(1 for r in rows if _never_recovered(r)),
        'diverged': status['diverged'],
        'not_run': len(rows) - len(ran),
        'share_recovered': recovered / len(ran) if ran else None,
        'recovery_time_median': statistics.median(times) if times else None,
        'recovery_time_max': max(times) if times else None,
        'peak_error_median': statistics.median(peaks) if peaks else None,
        'peak_error_max': max(peaks) if peaks else None,
        'recovery_threshold': _num(meta.get('recovery_threshold')),
        'wall_s_total': sum(walls) if walls else None,
    }


def summary_text(summary: Mapping[str, Any]) -> str:
    """A few console lines from a :func:`summarize` dict."""
    st = summary.get('status', {})
    counts = ', '.join(f'{v} {k}' for k, v in st.items() if v)
    lines = [f"campaign {summary.get('scenario')}: {summary.get('n_cases')} cases ({counts})"]
    if summary.get('forced'):
        lines.append(f"  forced (ran although the checker refused): {summary['forced']}")
    share = summary.get('share_recovered')
    if share is not None:
        lines.append(f"  recovered: {summary['recovered']} of {summary['ran']} that ran "
                     f"({100 * share:.0f} %); never recovered {summary['never_recovered']}, "
                     f"diverged {summary['diverged']}")
    if summary.get('recovery_time_median') is not None:
        lines.append(f"  recovery time: median {_fmt(summary['recovery_time_median'])} s, "
                     f"max {_fmt(summary['recovery_time_max'])} s")
    return '\n'.join(lines)


# --------------------------------------------------------------------------- rerun commands


def format_set_value(value: Any) -> str:
    """A ``--set`` value as YAML flow text: floats with repr(), lists as ``[a, b]``, plain text.

    ``True`` is ``true``, ``None`` is ``null``, non-finite floats are
    ``.inf``/``-.inf``/``.nan``; strings are written as they are (a string
    field takes the text as written).
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if value is None:
        return 'null'
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if math.isnan(f):
            return '.nan'
        if math.isinf(f):
            return '.inf' if f > 0 else '-.inf'
        return repr(f)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(format_set_value(v) for v in value) + ']'
    if isinstance(value, Mapping):
        return '{' + ', '.join(f'{k}: {format_set_value(v)}' for k, v in value.items()) + '}'
    return str(value)


def rerun_command(base: str, sets: Mapping[str, Any] | None, *, force: bool = False) -> str:
    """The shell command that reruns a case: ``ftc-ros run BASE --set KEY=VALUE ...``.

    Each ``KEY=VALUE`` argument is quoted with :func:`shlex.quote`; ``force``
    adds ``--force`` (for a case the checker refused and the campaign forced).
    """
    parts = ['ftc-ros', 'run', shlex.quote(str(base))]
    for key, value in (sets or {}).items():
        parts += ['--set', shlex.quote(f'{key}={format_set_value(value)}')]
    if force:
        parts.append('--force')
    return ' '.join(parts)


# --------------------------------------------------------------------------- worst cases


def _sort_value(row: Mapping[str, Any], by: str):
    v = row.get(by)
    if by == 'recovery_time' and v is None and _status(row) in RAN \
            and row.get('recovered_all') == 0:
        return math.inf
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def _sort_key(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (1, float(v), '')
    return (0, 0.0, str(v))


def worst_cases(camp: Campaign, by: str = 'peak_error', top: int | None = 10
                ) -> list[dict[str, Any]]:
    """The ``top`` worst cases: diverged first, then by column ``by`` descending, NULL last.

    Each entry has the case's id, status, check result, swept values
    (``params``), main metrics, the value ranked by, a message (error or
    checker text) and ``command``, the ``ftc-ros run`` line that reruns it.
    """
    if by not in camp.columns:
        raise CampaignReportError(f'worst_by={by!r} is not a column of the cases table '
                                  f'(columns: {", ".join(camp.columns)})')

    def ordered(group: list[dict]) -> list[dict]:
        have = [r for r in group if _sort_value(r, by) is not None]
        missing = [r for r in group if _sort_value(r, by) is None]
        have.sort(key=lambda r: _sort_key(_sort_value(r, by)), reverse=True)  # stable
        return have + missing

    rows = camp.cases
    div = [r for r in rows if _status(r) == 'diverged']
    rest = [r for r in rows if _status(r) != 'diverged']
    ranked = ordered(div) + ordered(rest)
    if top is not None:
        ranked = ranked[:max(int(top), 0)]
    out = []
    for i, r in enumerate(ranked, 1):
        sets = _case_json(r, 'sets')
        params = _case_json(r, 'params')
        forced = r.get('check_result') == 'forced'
        out.append({
            'rank': i,
            'case_id': r.get('case_id'),
            'idx': r.get('idx'),
            'status': _status(r),
            'check_result': r.get('check_result'),
            'params': params if isinstance(params, dict) else {},
            'axes': {a.key: r.get(a.column) for a in camp.axes},
            'peak_error': r.get('peak_error'),
            'recovery_time': r.get('recovery_time'),
            'recovered_all': r.get('recovered_all'),
            'end_time': r.get('end_time'),
            'worst_by': by,
            'value': _sort_value(r, by),
            'message': (r.get('error') or r.get('check_message') or ''),
            'sets': sets if isinstance(sets, dict) else {},
            'command': rerun_command(camp.base, sets if isinstance(sets, dict) else {},
                                     force=forced),
        })
    return out


# --------------------------------------------------------------------------- axis grids


@dataclass
class _Grid:
    """Cells of one axis: labels, each case's cell (None: no value) and positions."""

    labels: list[str]
    index: list[int | None]
    binned: bool = False
    centres: list[float] | None = None   # numeric axes: the value (or bin centre) of each cell
    edges: list[float] | None = None


def _bin_edges(lo: float, hi: float, n: int) -> np.ndarray:
    if lo > 0 and hi / lo > 100:
        return np.geomspace(lo, hi, n + 1)
    return np.linspace(lo, hi, n + 1)


def _axis_grid(axis: Axis, rows: Sequence[Mapping[str, Any]]) -> _Grid:
    vals = [r.get(axis.column) for r in rows]
    nums = [_num(v) for v in vals] if axis.kind == 'numeric' else []
    distinct = sorted({v for v in nums if v is not None})
    if distinct:    # (a numeric axis of lists is stored as JSON text: categories below)
        if len(distinct) > MAX_CATEGORIES:
            edges = _bin_edges(distinct[0], distinct[-1], N_BINS)
            index = [None if v is None else
                     int(min(max(np.searchsorted(edges, v, side='right') - 1, 0), N_BINS - 1))
                     for v in nums]
            labels = [f'{_fmt(a)}–{_fmt(b)}' for a, b in zip(edges[:-1], edges[1:])]
            centres = [float(0.5 * (a + b)) for a, b in zip(edges[:-1], edges[1:])]
            return _Grid(labels, index, True, centres, [float(e) for e in edges])
        pos = {v: i for i, v in enumerate(distinct)}
        return _Grid([f'{v:.4g}' for v in distinct], [None if v is None else pos[v] for v in nums],
                     False, distinct)
    cats: dict[str, int] = {}
    index = []
    for v in vals:
        if v is None:
            index.append(None)
            continue
        s = str(v)
        index.append(cats.setdefault(s, len(cats)))
    labels = [s if len(s) <= 24 else s[:23] + '…' for s in cats]
    return _Grid(labels, index)


# --------------------------------------------------------------------------- figures


def _axis_label(axis: Axis, grid: _Grid) -> str:
    notes = (['× base'] if axis.scale else []) + ([f'{len(grid.labels)} bins'] if grid.binned
                                                   else [])
    return axis.key + (f' ({", ".join(notes)})' if notes else '')


def _new_figure(w: float, h: float):
    from matplotlib.figure import Figure
    return Figure(figsize=(w, h), dpi=_DPI, layout='constrained')


def _counts_line(camp: Campaign, rows: Sequence[Mapping[str, Any]],
                 excluded: str = 'not in the colours') -> str:
    st = Counter(_status(r) for r in rows)
    ran = st['ok'] + st['diverged']
    line = (f'scenario {camp.scenario}'
            + (f" ({camp.meta['system']})" if camp.meta.get('system') else '')
            + f' · {len(rows)} cases · {ran} ran: {st["ok"]} ok, {st["diverged"]} diverged')
    excl = [f'{st[s]} {s}' for s in sorted(st, key=_status_order) if s not in RAN and st[s]]
    if excl:
        line += f'\n{excluded}: ' + ', '.join(excl)
    return line


def _cases(n) -> str:
    n = int(n)
    return f'{n} case' if n == 1 else f'{n} cases'


def _status_order(s: str) -> int:
    return STATUSES.index(s) if s in STATUSES else len(STATUSES)


def _text_color(rgba) -> str:
    r, g, b = rgba[:3]
    return 'black' if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else 'white'


def _plain_log_ticks(axis, lo: float, hi: float) -> None:
    """Log-axis ticks as plain numbers (0.05, 0.1, 0.2), denser over a narrow range."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    decades = math.log10(hi / lo) if lo > 0 and hi > lo else 1.0
    subs = ((1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0) if decades < 1.2 else
            (1.0, 2.0, 5.0) if decades < 4 else (1.0,))
    axis.set_major_locator(LogLocator(base=10, subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: _fmt(v, 2)))
    axis.set_minor_formatter(NullFormatter())


def _recovery_note(camp: Campaign) -> str:
    thr = _num(camp.meta.get('recovery_threshold'))
    return f'recovered: ||e|| back below {thr:g} for good' if thr is not None else ''


def _heatmap(camp: Campaign, ax_x: Axis, ax_y: Axis, metric: str, path: Path) -> dict:
    import matplotlib
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Patch, Rectangle

    rows = camp.cases
    gx, gy = _axis_grid(ax_x, rows), _axis_grid(ax_y, rows)
    nx, ny = len(gx.labels), len(gy.labels)
    val = np.full((ny, nx), np.nan)
    n_cases = np.zeros((ny, nx), dtype=int)
    n_ran = np.zeros((ny, nx), dtype=int)
    n_div = np.zeros((ny, nx), dtype=int)
    n_never = np.zeros((ny, nx), dtype=int)
    not_run: dict[tuple[int, int], Counter] = {}
    for r, ix, iy in zip(rows, gx.index, gy.index):
        if ix is None or iy is None:
            continue
        n_cases[iy, ix] += 1
        st = _status(r)
        if st not in RAN:
            not_run.setdefault((iy, ix), Counter())[st] += 1
            continue
        n_ran[iy, ix] += 1
        if st == 'diverged':
            n_div[iy, ix] += 1
            continue
        if metric == 'recovery_time' and _never_recovered(r):
            n_never[iy, ix] += 1
            continue
        v = _num(r.get(metric))
        if v is not None and not v <= val[iy, ix]:
            val[iy, ix] = v
    show = np.isfinite(val) & (n_div == 0) & (n_never == 0)
    finite = val[show]
    if metric == 'peak_error':
        pos = finite[finite > 0]
        lo, hi = (float(pos.min()), float(pos.max())) if pos.size else (1e-3, 1.0)
        if hi <= lo * 1.0001:
            lo, hi = lo / 2, hi * 2
        norm = LogNorm(vmin=lo, vmax=hi)
        data = np.where(show, np.maximum(val, lo), np.nan)
        what, unit = r'peak tracking error $\|e\|$', r'peak $\|e\|$'
    else:
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        norm = Normalize(vmin=lo, vmax=hi)
        data = np.where(show, val, np.nan)
        what, unit = 'recovery time', 'recovery time [s]'

    w = min(max(6.6, 2.6 + 0.62 * nx + 0.09 * max(map(len, gy.labels), default=0)), 18)
    h = min(max(5.0, 2.6 + 0.45 * ny), 14)
    fig = _new_figure(w, h)
    ax = fig.add_subplot()
    if not nx or not ny:
        empty = ax_x if not nx else ax_y
        ax.text(0.5, 0.5, f'{empty.key}: no values in the cases table', ha='center',
                va='center', transform=ax.transAxes, color='0.4')
        ax.set_axis_off()
        fig.suptitle(f'{what[0].upper()}{what[1:]}: {ax_y.key} vs {ax_x.key}', fontsize=12,
                     fontweight='bold')
        fig.savefig(path, dpi=_DPI)
        return {'file': path.name, 'kind': 'heatmap', 'metric': metric, 'x': ax_x.key,
                'y': ax_y.key, 'x_labels': gx.labels, 'y_labels': gy.labels,
                'x_binned': gx.binned, 'y_binned': gy.binned}
    cmap = matplotlib.colormaps[_CMAP].with_extremes(bad='white')
    im = ax.imshow(np.ma.masked_invalid(data), cmap=cmap, norm=norm, origin='lower',
                   aspect='auto', interpolation='nearest')
    annotate = nx <= ANNOTATE_MAX and ny <= ANNOTATE_MAX
    fs = 9 if max(nx, ny) <= 8 else 7.5
    mark = max(6.0, min(22.0, 260.0 / max(nx, ny)))
    legend = []
    for iy in range(ny):
        for ix in range(nx):
            cell = (ix - 0.5, iy - 0.5)
            if n_div[iy, ix]:
                ax.add_patch(Rectangle(cell, 1, 1, facecolor=_DIVERGED_COLOR, lw=0))
                ax.plot(ix, iy + (0.12 if annotate else 0), marker='x', color='white',
                        ms=mark * (0.6 if annotate else 0.8), mew=2.2)
                if annotate:
                    ax.text(ix, iy - 0.27, f'{n_div[iy, ix]}/{n_ran[iy, ix]}', ha='center',
                            va='center', fontsize=fs - 1, color='white')
            elif n_never[iy, ix]:
                ax.add_patch(Rectangle(cell, 1, 1, facecolor=_NEVER_COLOR, hatch='///',
                                       edgecolor='0.45', lw=0))
                if annotate:
                    ax.text(ix, iy, f'never\n{n_never[iy, ix]}/{n_ran[iy, ix]}', ha='center',
                            va='center', fontsize=fs - 1, color='black',
                            bbox={'facecolor': _NEVER_COLOR, 'edgecolor': 'none', 'pad': 1})
            elif show[iy, ix]:
                if annotate:
                    ax.text(ix, iy, _fmt(val[iy, ix], 2 if metric == 'peak_error' else 3),
                            ha='center', va='center',
                            fontsize=fs, color=_text_color(cmap(norm(data[iy, ix]))))
            elif n_cases[iy, ix] and not n_ran[iy, ix]:
                ax.add_patch(Rectangle(cell, 1, 1, facecolor=_NOT_RUN_COLOR, lw=0))
                if annotate:
                    why = not_run[(iy, ix)].most_common(1)[0][0]
                    ax.text(ix, iy, why, ha='center', va='center', fontsize=fs - 1,
                            color='0.35', style='italic')
    if n_div.any():
        legend.append(Patch(facecolor=_DIVERGED_COLOR, label=f'diverged: {_cases(n_div.sum())}'
                            + (' (n/m: n of the m that ran)' if annotate else '')))
    if n_never.any():
        legend.append(Patch(facecolor=_NEVER_COLOR, hatch='///', edgecolor='0.45',
                            label=f'never recovered: {_cases(n_never.sum())}'))
    if any(n_cases[k] and not n_ran[k] for k in np.ndindex(ny, nx)):
        legend.append(Patch(facecolor=_NOT_RUN_COLOR, label='no case ran'))

    ax.set_xticks(range(nx), labels=gx.labels, rotation=35 if (
        nx > 6 or max(map(len, gx.labels), default=0) > 6) else 0,
        ha='right' if nx > 6 or max(map(len, gx.labels), default=0) > 6 else 'center')
    ax.set_yticks(range(ny), labels=gy.labels)
    ax.set_xticks(np.arange(-0.5, nx, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, ny, 1), minor=True)
    ax.grid(which='minor', color='white', lw=1.5)
    ax.tick_params(which='minor', length=0)
    ax.set_xlabel(_axis_label(ax_x, gx))
    ax.set_ylabel(_axis_label(ax_y, gy))
    cb = fig.colorbar(im, ax=ax, shrink=0.9)
    cb.set_label(f'{unit}, worst case in the cell')
    if metric == 'peak_error':
        _plain_log_ticks(cb.ax.yaxis, lo, hi)
    others = [a.key for a in camp.axes if a not in (ax_x, ax_y)]
    per = sorted({int(c) for c in n_cases.flat if c})
    per_txt = (f'{per[0]}' if len(per) == 1 else f'{per[0]}–{per[-1]}') if per else '0'
    if per == [1]:
        cell_txt = 'one case per cell'
    else:
        cell_txt = f'each cell: the worst of its {per_txt} cases'
        if others:
            cell_txt += ' (over ' + ', '.join(others) + ')'
    sub = _counts_line(camp, rows) + '\n' + cell_txt
    if metric == 'recovery_time' and _recovery_note(camp):
        sub += ' · ' + _recovery_note(camp)
    fig.suptitle(f'{what[0].upper()}{what[1:]}: {ax_y.key} vs {ax_x.key}', fontsize=12,
                 fontweight='bold')
    ax.set_title(sub, fontsize=8.5, color='0.25')
    if legend:
        wide = sum(len(h.get_label()) for h in legend) > 9 * w
        fig.legend(handles=legend, loc='outside lower center', ncol=1 if wide else len(legend),
                   fontsize=8, frameon=False)
    fig.savefig(path, dpi=_DPI)
    return {'file': path.name, 'kind': 'heatmap', 'metric': metric, 'x': ax_x.key,
            'y': ax_y.key, 'x_labels': gx.labels, 'y_labels': gy.labels,
            'x_binned': gx.binned, 'y_binned': gy.binned}


def _sweep(camp: Campaign, axis: Axis, path: Path) -> dict:
    from matplotlib.transforms import blended_transform_factory

    rows = camp.cases
    g = _axis_grid(axis, rows)
    numeric = g.centres is not None
    rng = np.random.default_rng(0)

    def xpos(r, i):
        if numeric:
            return _num(r.get(axis.column))
        return None if g.index[i] is None else g.index[i] + rng.uniform(-0.12, 0.12)

    fig = _new_figure(8.6, 7.0)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    top1 = blended_transform_factory(ax1.transData, ax1.transAxes)
    top2 = blended_transform_factory(ax2.transData, ax2.transAxes)
    pts = {k: ([], []) for k in ('peak', 'rec', 'div', 'never', 'notrun')}
    worst_p = [np.nan] * len(g.labels)
    worst_r = [np.nan] * len(g.labels)
    for i, r in enumerate(rows):
        x = xpos(r, i)
        if x is None:
            continue
        st = _status(r)
        if st == 'diverged':
            pts['div'][0].append(x)
            continue
        if st not in RAN:
            pts['notrun'][0].append(x)
            continue
        p = _num(r.get('peak_error'))
        if p is not None:
            pts['peak'][0].append(x)
            pts['peak'][1].append(p)
            c = g.index[i]
            worst_p[c] = p if not p <= worst_p[c] else worst_p[c]
        if _never_recovered(r):
            pts['never'][0].append(x)
            continue
        t = _num(r.get('recovery_time'))
        if t is not None:
            pts['rec'][0].append(x)
            pts['rec'][1].append(t)
            c = g.index[i]
            worst_r[c] = t if not t <= worst_r[c] else worst_r[c]
    cx = g.centres if numeric else list(range(len(g.labels)))
    how = 'worst per bin' if g.binned else 'worst per value'
    ax1.scatter(pts['peak'][0], pts['peak'][1], s=16, color='C0', alpha=0.55, label='case')
    ax1.plot(cx, worst_p, '-o', color='C0', ms=4, lw=1.6, label=how)
    if pts['peak'][1] and min(pts['peak'][1]) > 0:
        ax1.set_yscale('log')
    ax2.scatter(pts['rec'][0], pts['rec'][1], s=16, color='C2', alpha=0.6, label='case')
    ax2.plot(cx, worst_r, '-o', color='C2', ms=4, lw=1.6, label=how)
    for ax, tr in ((ax1, top1), (ax2, top2)):
        if pts['div'][0]:
            ax.scatter(pts['div'][0], [0.95] * len(pts['div'][0]), transform=tr, marker='x',
                       color=_DIVERGED_COLOR, s=40, lw=2,
                       label=f'diverged ({len(pts["div"][0])})')
    if pts['never'][0]:
        ax2.scatter(pts['never'][0], [0.88] * len(pts['never'][0]), transform=top2,
                    marker='v', color='0.35', s=30,
                    label=f'never recovered ({len(pts["never"][0])})')
    if pts['notrun'][0]:
        ax1.scatter(pts['notrun'][0], [0.04] * len(pts['notrun'][0]), transform=top1,
                    marker='|', color='0.55', s=60,
                    label=f'did not run ({len(pts["notrun"][0])})')
    _headroom(ax1, pts['peak'][1] + [p for p in worst_p if p == p],
              bool(pts['div'][0] or pts['notrun'][0]))
    _headroom(ax2, pts['rec'][1] + [t for t in worst_r if t == t],
              bool(pts['div'][0] or pts['never'][0]))
    ax1.set_ylabel(r'peak $\|e\|$')
    ax2.set_ylabel('recovery time [s]')
    ax2.set_xlabel(axis.label)
    if not numeric:
        ax2.set_xticks(range(len(g.labels)), labels=g.labels)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, framealpha=0.85, loc='center left', bbox_to_anchor=(1.01, 0.5))
    ax1.set_title(_counts_line(camp, rows, 'not run (grey ticks)'), fontsize=8.5, color='0.25')
    if _recovery_note(camp):
        ax2.set_title(_recovery_note(camp), fontsize=8.5, color='0.25')
    fig.suptitle(f'Peak error and recovery time against {axis.key}', fontsize=12,
                 fontweight='bold')
    fig.savefig(path, dpi=_DPI)
    return {'file': path.name, 'kind': 'sweep', 'metric': 'peak_error+recovery_time',
            'x': axis.key, 'x_labels': g.labels, 'x_binned': g.binned}


def _headroom(ax, values: Sequence[float], markers: bool) -> None:
    """Y limits with room at the top (and bottom) for the marker rows, plain log ticks."""
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return
    lo, hi = min(v), max(v)
    room_top, room_bot = (0.25, 0.1) if markers else (0.06, 0.06)
    if ax.get_yscale() == 'log':
        span = math.log10(hi / lo) if hi > lo else 0.3
        ax.set_ylim(lo / 10 ** (room_bot * span), hi * 10 ** (room_top * span))
        _plain_log_ticks(ax.yaxis, lo, hi)
    else:
        span = hi - lo if hi > lo else max(abs(hi), 1.0) * 0.2
        ax.set_ylim(lo - room_bot * span, hi + room_top * span)


def _recovery_hist(camp: Campaign, summary: Mapping[str, Any], path: Path) -> dict:
    rows = camp.cases
    times = [t for t in (_num(r.get('recovery_time')) for r in rows if _status(r) == 'ok')
             if t is not None]
    fig = _new_figure(8.6, 5.0)
    ax = fig.add_subplot()
    if times:
        nb = int(min(30, max(6, round(math.sqrt(len(times)) * 1.5))))
        ax.hist(times, bins=nb, color='C0', edgecolor='white', label='cases that recovered')
        med = statistics.median(times)
        ax.axvline(med, color='black', ls='--', lw=1.2, label=f'median {_fmt(med)} s')
        ax.axvline(max(times), color='C3', ls=':', lw=1.4, label=f'max {_fmt(max(times))} s')
        ax.legend(fontsize=8.5, loc='upper left', framealpha=0.9)
    else:
        ax.text(0.5, 0.5, 'no case recovered', transform=ax.transAxes, ha='center',
                va='center', color='0.4', fontsize=12)
    share = summary.get('share_recovered')
    lines = [f"recovered: {summary['recovered']} of {summary['ran']} that ran"
             + (f' ({100 * share:.0f} %)' if share is not None else ''),
             f"never recovered: {summary['never_recovered']}",
             f"diverged: {summary['diverged']}"]
    if summary['not_run']:
        st = summary['status']
        lines.append('did not run: ' + ', '.join(f'{st[s]} {s}' for s in st
                                                 if s not in RAN and st[s]))
    ax.text(0.98, 0.96, '\n'.join(lines), transform=ax.transAxes, ha='right', va='top',
            fontsize=10, bbox={'boxstyle': 'round', 'facecolor': 'white', 'edgecolor': '0.6'})
    ax.set_xlabel('recovery time [s] (max over the failures of a case)')
    ax.set_ylabel('cases')
    ax.grid(True, alpha=0.3)
    fig.suptitle(f'Recovery times, campaign {camp.name}', fontsize=12, fontweight='bold')
    sub = (f"{summary['n_cases']} cases, {len(times)} recovery times"
           + (f' · {_recovery_note(camp)}' if _recovery_note(camp) else ''))
    ax.set_title(sub, fontsize=8.5, color='0.25')
    fig.savefig(path, dpi=_DPI)
    return {'file': path.name, 'kind': 'histogram', 'metric': 'recovery_time'}


# --------------------------------------------------------------------------- pairs


def _find_axis(camp: Campaign, name: str) -> Axis:
    for a in camp.axes:
        if name in (a.key, a.column):
            return a
    raise CampaignReportError(f'{name!r} is not a swept axis of this campaign (axes: '
                              f'{", ".join(a.key for a in camp.axes) or "none"})')


def _pairs(camp: Campaign, pairs: Iterable[Sequence[str]] | None) -> tuple[list, int]:
    if pairs is None:
        allp = list(combinations(camp.axes, 2))
        return allp[:MAX_PAIRS], max(len(allp) - MAX_PAIRS, 0)
    out = []
    for p in pairs:
        if isinstance(p, str) or len(p) != 2:
            raise CampaignReportError(f'pairs: {p!r} is not a pair of axis keys')
        a, b = _find_axis(camp, p[0]), _find_axis(camp, p[1])
        if a == b:
            raise CampaignReportError(f'pairs: {p!r} names the same axis twice')
        out.append((a, b))
    return out, 0


# --------------------------------------------------------------------------- markdown


def _md(v) -> str:
    s = v if isinstance(v, str) else _fmt(v)
    return s.replace('|', '\\|').replace('\n', ' ')


def _markdown(camp: Campaign, summary: Mapping[str, Any], worst: list[dict],
              figures: list[str], worst_by: str, skipped: int) -> str:
    s = summary
    out = [f'# Campaign report: {camp.name}', '', f'- scenario: `{camp.scenario}`']
    for k, label in (('system', 'system'), ('base', 'base scenario'), ('spec_file', 'spec'),
                     ('spec_hash', 'spec hash'), ('created', 'created')):
        if s.get(k):
            out.append(f'- {label}: `{s[k]}`')
    planned = f" of {s['n_planned']} planned" if s.get('n_planned') not in (None, '') else ''
    out.append(f"- cases: {s['n_cases']}{planned}; axes: "
               + (', '.join(f'`{a}`' for a in s['axes']) or 'none'))
    out += ['', '| status | cases |', '|---|---:|']
    out += [f'| {k} | {v} |' for k, v in s['status'].items()]
    out.append(f"| forced (ran although the checker refused) | {s['forced']} |")
    out.append('')
    if s['share_recovered'] is not None:
        out.append(f"Recovered: {s['recovered']} of the {s['ran']} cases that ran "
                   f"({100 * s['share_recovered']:.0f} %); never recovered "
                   f"{s['never_recovered']}, diverged {s['diverged']}.")
    if s['recovery_time_median'] is not None:
        out.append(f"Recovery time: median {_fmt(s['recovery_time_median'])} s, "
                   f"max {_fmt(s['recovery_time_max'])} s. Peak error (ok cases): median "
                   f"{_fmt(s['peak_error_median'])}, max {_fmt(s['peak_error_max'])}.")
    out += ['', '## Figures', '']
    out += [f'![{f}]({f})' for f in figures]
    if skipped:
        out += ['', f'({skipped} further axis pairs not drawn; pass pairs= to choose.)']
    axes = camp.axes
    out += ['', f'## Worst {len(worst)} cases (diverged first, then by `{worst_by}`, '
                'descending)', '']
    head = ['#', 'case', 'status'] + [f'`{a.key}`' for a in axes] + [
        'peak error', 'recovery time', 'end time']
    if worst_by not in ('peak_error', 'recovery_time', 'end_time'):
        head.append(f'`{worst_by}`')
    out.append('| ' + ' | '.join(head) + ' |')
    out.append('|' + '---|' * len(head))
    for w in worst:
        st = w['status'] + (' (forced)' if w['check_result'] == 'forced' else '')
        rt = ('never' if w['recovered_all'] == 0 and w['status'] == 'ok' else
              '—' if w['recovery_time'] is None else _fmt(w['recovery_time']))
        cells = [str(w['rank']), f"`{w['case_id']}`", st] + [
            _md(w['axes'].get(a.key)) for a in axes] + [
            _fmt(w['peak_error']), rt, _fmt(w['end_time'])]
        if worst_by not in ('peak_error', 'recovery_time', 'end_time'):
            cells.append(_md(w['value']))
        out.append('| ' + ' | '.join(cells) + ' |')
    out += ['', '### Rerun a case as a normal scenario', '']
    for w in worst:
        msg = f" — {_md(w['message'][:160])}" if w['message'] else ''
        out += [f"{w['rank']}. `{w['case_id']}` ({w['status']}){msg}", '',
                '   ```bash', f"   {w['command']}", '   ```', '']
    not_run = [r for r in camp.cases if _status(r) not in RAN]
    if not_run:
        out += [f'## Cases that did not run ({len(not_run)}'
                + (f', first {_MD_MAX_NOT_RUN}' if len(not_run) > _MD_MAX_NOT_RUN else '')
                + ')', '', '| case | status | message |', '|---|---|---|']
        for r in not_run[:_MD_MAX_NOT_RUN]:
            msg = str(r.get('error') or r.get('check_message') or '')[:200]
            out.append(f"| `{r.get('case_id')}` | {_status(r)} | {_md(msg)} |")
        out.append('')
    return '\n'.join(out).rstrip() + '\n'


# --------------------------------------------------------------------------- exports


def _export_columns(camp: Campaign) -> list[str]:
    return [c for c in camp.columns if c != 'metrics']


def write_cases_csv(camp: Campaign, path) -> str:
    """Write every column of the cases table but ``metrics`` to ``path`` (header row)."""
    cols = _export_columns(camp)
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = _csv.writer(fh)
        w.writerow(cols)
        for r in camp.cases:
            w.writerow(['' if r.get(c) is None else r.get(c) for c in cols])
    return str(path)


def _require_pyarrow():
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise RuntimeError('parquet=True: pyarrow is not installed (pip install pyarrow, or '
                           'use csv=True)') from None
    return pyarrow


def write_cases_parquet(camp: Campaign, path) -> str:
    """Write the cases table but ``metrics`` to ``path`` as Parquet (needs pyarrow)."""
    pa = _require_pyarrow()
    import pyarrow.parquet as pq
    cols = _export_columns(camp)
    table = pa.table({c: [r.get(c) for r in camp.cases] for c in cols})
    pq.write_table(table, str(path))
    return str(path)


# --------------------------------------------------------------------------- main entry


def _clear_stale(out: Path) -> None:
    """Remove the figures of an earlier report in ``out`` (one that left summary.json)."""
    if not (out / 'summary.json').is_file():
        return
    for pattern in ('heatmap_*.png', 'sweep_*.png'):
        for p in out.glob(pattern):
            try:
                p.unlink()
            except OSError:
                pass


def write_campaign_report(campaign_dir, out_dir=None, *, csv: bool = False,
                          parquet: bool = False, worst_by: str = 'peak_error', top: int = 10,
                          pairs: Iterable[Sequence[str]] | None = None) -> dict[str, Any]:
    """Write the report of the campaign in ``campaign_dir`` to ``out_dir`` (``DIR/report``).

    Writes the heat maps (or the one-axis sweep plot), ``recovery_times.png``,
    ``worst.md``, ``summary.json`` and, when asked, ``cases.csv`` and
    ``cases.parquet`` (see the module docstring). ``pairs`` lists the axis
    pairs (axis keys or column names) to draw; None draws all pairs, at most
    :data:`MAX_PAIRS`. Returns ``{'summary', 'worst', 'figures', 'csv',
    'parquet', 'markdown', 'summary_json', 'plots', 'out_dir'}``; ``figures``
    are file names in ``out_dir``, ``plots`` says per figure what it shows
    (axes, their cell labels, whether binned). Raises
    :class:`CampaignReportError` for a folder without database or cases, an
    unknown ``worst_by`` column or axis in ``pairs``, and RuntimeError for
    ``parquet=True`` without pyarrow.
    """
    if parquet:
        _require_pyarrow()
    camp = load_campaign(campaign_dir)
    pair_list, skipped = _pairs(camp, pairs)
    summary = summarize(camp)
    worst = worst_cases(camp, worst_by, top)
    out = Path(out_dir) if out_dir is not None else _db_path(campaign_dir).parent / 'report'
    out.mkdir(parents=True, exist_ok=True)
    _clear_stale(out)

    plots: list[dict] = []
    if len(camp.axes) == 1 and pairs is None:
        ax = camp.axes[0]
        plots.append(_sweep(camp, ax, out / f'sweep_{ax.column}.png'))
    for a, b in pair_list:
        for metric in METRICS:
            plots.append(_heatmap(camp, a, b, metric,
                                  out / f'heatmap_{a.column}__{b.column}_{metric}.png'))
    plots.append(_recovery_hist(camp, summary, out / 'recovery_times.png'))
    figures = [p['file'] for p in plots]

    md_path = out / 'worst.md'
    md_path.write_text(_markdown(camp, summary, worst, figures, worst_by, skipped),
                       encoding='utf-8')
    json_path = out / 'summary.json'
    json_path.write_text(json.dumps(_jsonable(summary), indent=2) + '\n', encoding='utf-8')
    csv_path = write_cases_csv(camp, out / 'cases.csv') if csv else None
    pq_path = write_cases_parquet(camp, out / 'cases.parquet') if parquet else None
    return {'summary': summary, 'worst': worst, 'figures': figures, 'csv': csv_path,
            'parquet': pq_path, 'markdown': str(md_path), 'summary_json': str(json_path),
            'plots': plots, 'out_dir': str(out)}
