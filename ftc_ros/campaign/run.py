"""``ftc-ros campaign run``: the driver (spec -> cases -> workers -> database).

The driver alone writes ``DIR/campaign.sqlite``; each row is committed as it
arrives. ``resume``: the same spec (its hash, which covers the base scenario's
text) runs only the cases without a row; a changed spec is refused. An existing
directory without ``resume`` is refused.
"""
from __future__ import annotations

import platform
import socket
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

from ..params import ParamsError
from .db import DB_NAME, METRIC_COLUMNS, CampaignDB
from .spec import CampaignSpec, load_spec
from .worker import plan_of


class CampaignError(RuntimeError):
    """A campaign that cannot start (directory in use, changed spec, bad option)."""


def axes_meta(spec: CampaignSpec) -> List[Dict[str, Any]]:
    """The ``axes`` entry of the campaign table."""
    return [{'key': a.label, 'column': a.column, 'kind': 'numeric' if a.numeric else
             'categorical', 'scale': a.scale} for a in spec.axes]


def _provenance() -> Dict[str, Any]:
    import subprocess
    git = ''
    try:
        root = Path(__file__).resolve().parents[2]
        git = subprocess.run(['git', '-C', str(root), 'rev-parse', 'HEAD'], capture_output=True,
                             text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    from .. import __version__ as version
    return {'created': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'host': socket.gethostname(),
            'python': platform.python_version(), 'ftc_ros': version, 'git': git,
            'argv': sys.argv}


def open_campaign(spec: CampaignSpec, out: Path, resume: bool) -> CampaignDB:
    """Create ``out`` and its database, or reopen it for ``resume`` (same spec only)."""
    out = Path(out)
    db_path = out / DB_NAME
    if resume:
        if not db_path.exists():
            raise CampaignError(f'{out}: --resume: no {DB_NAME} here (start it without '
                                '--resume)')
        db = CampaignDB(db_path, axes_meta(spec))
        meta = db.meta()
        if meta.get('spec_hash') != spec.spec_hash:
            db.close()
            raise CampaignError(f'{out}: --resume: the spec (or its base scenario) changed '
                                f'since this campaign started ({spec.file}); run the changed '
                                'spec into a new directory')
        return db
    if out.exists() and any(out.iterdir()):
        raise CampaignError(f'{out}: exists and is not empty (--resume continues the campaign '
                            'in it; or choose a new --out)')
    out.mkdir(parents=True, exist_ok=True)
    db = CampaignDB(db_path, axes_meta(spec))
    scn_th = spec.base_params.get('report.recovery_threshold')
    db.set_meta({'spec': spec.normalised, 'spec_hash': spec.spec_hash, 'spec_file': spec.file,
                 'base': spec.base_file, 'system': spec.system,
                 'scenario': spec.base_params.get('scenario.name'),
                 'axes': axes_meta(spec), 'n_cases': len(spec.cases()),
                 'recovery_threshold': scn_th, **_provenance()})
    return db


def run_campaign(spec_path, out, *, workers: Optional[int] = None,
                 scheduler: Optional[str] = None, resume: bool = False,
                 force: Optional[bool] = None, bags: Optional[str] = None,
                 worst_by: str = 'peak_error', progress: bool = True,
                 stream=None) -> Dict[str, Any]:
    """Run a campaign; returns a summary dict (counts by status, wall time, workers)."""
    stream = stream or sys.stderr
    spec = load_spec(spec_path)
    if force is not None:
        spec.force = bool(force) or spec.force
    if worst_by not in METRIC_COLUMNS:
        raise CampaignError(f'--worst-by: expected one of {", ".join(METRIC_COLUMNS)}, found '
                            f'{worst_by!r}')
    n_bags = _parse_bags(bags)
    from ..cpus import usable_cpus
    if workers is not None and workers < 1:
        raise CampaignError(f'--workers: expected a whole number >= 1, found {workers}')
    n = workers or usable_cpus()
    out = Path(out)
    cases = spec.cases()
    db = open_campaign(spec, out, resume)
    t0 = time.monotonic()
    try:
        done = db.done_ids()
        todo = [c for c in cases if c.case_id not in done]
        counts = dict(db.counts())
        from ..progress import Progress
        bar = Progress(total=len(cases), dt=None, desc='campaign', unit='case',
                       enabled=progress, stream=stream)
        bar.update(len(done))
        bar.postfix = _counts_text(counts)

        def on_row(row: Dict[str, Any]) -> None:
            db.add([row])
            counts[row['status']] = counts.get(row['status'], 0) + 1
            bar.postfix = _counts_text(counts)
            bar.update(bar.step + 1)

        plan = plan_of(spec)
        where = f'Dask scheduler {scheduler}' if scheduler else f'{n} local worker(s)'
        if progress:
            print(f'campaign {spec.name}: {len(cases)} cases ({len(done)} done before, '
                  f'{len(todo)} to run) on {where} -> {out / DB_NAME}', file=stream)
        interrupted = False
        try:
            if scheduler:
                from .pool import run_dask
                n = run_dask(plan, todo, on_row, scheduler)
            else:
                from .pool import LocalPool
                LocalPool(plan, n, on_row).run(todo)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            bar.close()
        wall = time.monotonic() - t0
        summary = {'name': spec.name, 'cases': len(cases), 'ran_now': sum(counts.values())
                   - len(done), 'counts': counts, 'wall_s': wall, 'workers': n,
                   'scheduler': scheduler, 'interrupted': interrupted, 'out': str(out)}
        db.set_meta({f'run_{int(time.time())}': {k: v for k, v in summary.items()
                                                 if k != 'out'}})
    finally:
        db.close()
    if not interrupted and n_bags:
        summary['bags'] = write_worst_bags(spec, out, n_bags, worst_by, stream=stream)
    return summary


def _counts_text(counts: Dict[str, int]) -> str:
    order = ('ok', 'diverged', 'refused', 'error', 'crashed')
    return ', '.join(f'{k} {counts[k]}' for k in order if counts.get(k))


def _parse_bags(bags: Optional[str]) -> int:
    if not bags:
        return 0
    what, _, k = bags.partition(':')
    if what != 'worst' or not k.isdigit() or int(k) < 1:
        raise CampaignError(f'--bags: expected worst:K (K >= 1), found {bags!r}')
    return int(k)


def write_worst_bags(spec: CampaignSpec, out: Path, k: int, worst_by: str,
                     stream=None) -> List[str]:
    """Bag + report of the ``k`` worst cases (``ftc-ros run`` of each) under ``out/worst``."""
    from ..runner import run_offline_to
    from ..systems import system_named
    system = system_named(spec.system, 'scenario.system')
    from .report import load_campaign, worst_cases
    ranked = worst_cases(load_campaign(out), by=worst_by, top=None)
    written = []
    for row in [r for r in ranked if r['status'] in ('ok', 'diverged', 'error')][:k]:
        params = dict(spec.base_params)
        params.update(row['sets'] or {})
        scn = system.build_scenario(params, spec.base_file,
                                    Path(spec.base_file).read_text('utf-8'))
        target = Path(out) / 'worst' / row['case_id']
        run_offline_to(scn, target, baselines=False, progress=False)
        written.append(str(target))
        if stream is not None:
            print(f'worst case {row["case_id"]} ({row["status"]}, {worst_by} = '
                  f'{row.get(worst_by)}): bag and report in {target}', file=stream)
    return written


def main_run(args) -> int:
    """The ``ftc-ros campaign run`` command.

    Exit 0 once every case has a row, whatever its status; 2 for a bad spec or option;
    130 when interrupted.
    """
    try:
        summary = run_campaign(args.spec, args.out, workers=args.workers,
                               scheduler=args.scheduler, resume=args.resume,
                               force=True if args.force else None, bags=args.bags,
                               worst_by=args.worst_by)
    except (ParamsError, CampaignError) as exc:
        print(f'ftc-ros campaign run: {exc}', file=sys.stderr)
        return 2
    c = summary['counts']
    print(f'campaign {summary["name"]}: {summary["cases"]} cases in {summary["wall_s"]:.1f} s '
          f'({summary["ran_now"]} run now, {summary["workers"]} worker(s)): '
          f'{_counts_text(c) or "nothing"}; database {Path(args.out) / DB_NAME}')
    if summary['interrupted']:
        print('interrupted: the cases in flight are lost; --resume runs what is missing',
              file=sys.stderr)
        return 130
    return 0


def main_report(args) -> int:
    """The ``ftc-ros campaign report`` command."""
    from .report import CampaignReportError, write_campaign_report
    try:
        res = write_campaign_report(args.dir, args.out, csv=args.csv, parquet=args.parquet,
                                    worst_by=args.worst_by, top=args.top, pairs=args.pair)
    except (CampaignReportError, RuntimeError) as exc:
        print(f'ftc-ros campaign report: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(args.dir) / 'report'
    print(f'campaign report in {out}: {", ".join(res["figures"])}, worst.md, summary.json'
          + (f', {Path(res["csv"]).name}' if res.get('csv') else ''))
    return 0


__all__ = ['CampaignError', 'main_report', 'main_run', 'run_campaign', 'write_worst_bags']
