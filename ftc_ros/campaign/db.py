"""The campaign database: ``DIR/campaign.sqlite`` (SQLite, WAL), written by the driver only.

Table ``campaign`` (key, value as JSON text): the spec, its hash and provenance.
Table ``cases``: one row per case (columns in :data:`COLUMNS`, plus one ``ax_*``
column per swept axis). Rows are committed as results arrive, so a driver killed
mid-campaign loses at most the cases in flight (``--resume`` runs those).
The layout is documented in ``docs/campaigns.md``.
"""
from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence

DB_NAME = 'campaign.sqlite'

#: (column, SQL type) of the cases table, before the axis columns
COLUMNS = (
    ('case_id', 'TEXT PRIMARY KEY'), ('idx', 'INTEGER'), ('params', 'TEXT'), ('sets', 'TEXT'),
    ('status', 'TEXT'), ('check_result', 'TEXT'), ('check_message', 'TEXT'), ('error', 'TEXT'),
    ('peak_error', 'REAL'), ('recovery_time', 'REAL'), ('recovered_all', 'INTEGER'),
    ('n_failures', 'INTEGER'), ('n_recovered', 'INTEGER'), ('max_error', 'REAL'),
    ('rms_error', 'REAL'), ('final_error', 'REAL'), ('max_error_last_window', 'REAL'),
    ('max_abs_v', 'REAL'), ('max_abs_u', 'REAL'), ('estimate_growth', 'REAL'),
    ('end_time', 'REAL'), ('failures', 'TEXT'), ('metrics', 'TEXT'), ('wall_s', 'REAL'),
    ('worker', 'TEXT'), ('attempts', 'INTEGER'), ('timings', 'TEXT'),
)
#: metric columns a campaign may rank by (``--worst-by``)
METRIC_COLUMNS = tuple(c for c, t in COLUMNS if t in ('REAL', 'INTEGER') and c != 'idx')


def _json(v: Any) -> Optional[str]:
    if v is None:
        return None
    return json.dumps(v, sort_keys=True, allow_nan=False, default=_nan_none)


def _nan_none(v):
    raise TypeError(f'not JSON: {type(v).__name__}')


def _real(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class CampaignDB:
    """The driver's connection (the only writer)."""

    def __init__(self, path: Path, axes: Sequence[Dict[str, Any]]):
        self.path = Path(path)
        self.axes = list(axes)
        self.con = sqlite3.connect(str(self.path), isolation_level=None, timeout=30)
        self.con.execute('PRAGMA journal_mode=WAL')
        self.con.execute('PRAGMA synchronous=NORMAL')
        cols = [f'{c} {t}' for c, t in COLUMNS]
        cols += [f'{a["column"]} {"REAL" if a["kind"] == "numeric" else "TEXT"}'
                 for a in self.axes]
        self.con.execute('CREATE TABLE IF NOT EXISTS campaign (key TEXT PRIMARY KEY, '
                         'value TEXT)')
        self.con.execute(f'CREATE TABLE IF NOT EXISTS cases ({", ".join(cols)})')
        self.names = [c for c, _ in COLUMNS] + [a['column'] for a in self.axes]
        self._insert = (f'INSERT OR REPLACE INTO cases ({", ".join(self.names)}) VALUES '
                        f'({", ".join("?" * len(self.names))})')

    def set_meta(self, items: Dict[str, Any]) -> None:
        """Write ``campaign`` rows (JSON values), in one transaction."""
        with self.con:
            self.con.executemany('INSERT OR REPLACE INTO campaign (key, value) VALUES (?, ?)',
                                 [(k, json.dumps(v, default=str)) for k, v in items.items()])

    def meta(self) -> Dict[str, Any]:
        """The ``campaign`` table as a dict."""
        return {k: json.loads(v) for k, v in self.con.execute('SELECT key, value FROM campaign')}

    def done_ids(self) -> set:
        """The case ids with a row."""
        return {r[0] for r in self.con.execute('SELECT case_id FROM cases')}

    def add(self, rows: Iterable[Dict[str, Any]]) -> None:
        """Insert result rows and commit (one transaction)."""
        vals = []
        for row in rows:
            v = []
            for c in self.names:
                if c == 'params':
                    v.append(_json(row['values']))
                elif c in ('sets', 'failures', 'metrics', 'timings'):
                    v.append(_json(row.get(c)))
                elif c.startswith('ax_'):
                    label = next(a['key'] for a in self.axes if a['column'] == c)
                    x = row['values'].get(label)
                    v.append(_real(x) if isinstance(x, (int, float)) and not isinstance(
                        x, bool) else (json.dumps(x) if not isinstance(x, str) else x))
                else:
                    v.append(_real(row.get(c)))
            vals.append(v)
        with self.con:
            self.con.executemany(self._insert, vals)

    def counts(self) -> Dict[str, int]:
        """Rows by status."""
        return dict(self.con.execute('SELECT status, COUNT(*) FROM cases GROUP BY status'))

    def close(self) -> None:
        """Checkpoint the WAL into the main file and close."""
        try:
            self.con.execute('PRAGMA wal_checkpoint(TRUNCATE)')
        finally:
            self.con.close()


def read_cases(path: Path, columns: str = '*') -> List[Dict[str, Any]]:
    """Every row of a campaign database's ``cases`` table (read-only), by ``idx``."""
    con = sqlite3.connect(f'file:{Path(path)}?mode=ro', uri=True)
    try:
        con.row_factory = sqlite3.Row
        return [dict(r) for r in con.execute(f'SELECT {columns} FROM cases ORDER BY idx')]
    finally:
        con.close()


def read_meta(path: Path) -> Dict[str, Any]:
    """The ``campaign`` table of a database (read-only)."""
    con = sqlite3.connect(f'file:{Path(path)}?mode=ro', uri=True)
    try:
        return {k: json.loads(v) for k, v in con.execute('SELECT key, value FROM campaign')}
    finally:
        con.close()


__all__ = ['COLUMNS', 'CampaignDB', 'DB_NAME', 'METRIC_COLUMNS', 'read_cases', 'read_meta']
