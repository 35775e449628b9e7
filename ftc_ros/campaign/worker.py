"""One campaign case in a worker: build, check (cached), run offline, metrics only.

The same function runs in a local pool process and on a Dask worker
(:func:`run_chunk`); only the row (metrics, no series) travels back.

Two environment variables serve the tests:

* ``FTC_ROS_CAMPAIGN_LOG=FILE``: every case a worker starts is appended to FILE
  (``case_id pid``), so a resumed campaign can be shown to recompute nothing.
* ``FTC_ROS_CAMPAIGN_EXIT=c00003,small/c00007``: a worker starting one of these cases
  (of any campaign, or of the campaign named before the slash) ends its process with
  ``os._exit(70)`` (a crash the driver must survive).
"""
from __future__ import annotations

import json
import os
import socket
import time
import traceback
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

from .spec import Case

STATUS_REFUSED = 'refused'
STATUS_CRASHED = 'crashed'
#: 'ok' | 'diverged' | 'error' come from the run (RunResult.status)
STATUSES = ('ok', 'diverged', 'error', STATUS_REFUSED, STATUS_CRASHED)


@dataclass
class Plan:
    """What every case shares: the base scenario (parameters and text) and the options."""

    base_file: str
    base_text: str
    base_params: Dict[str, Any]
    system: str
    force: bool
    name: str = ''


def plan_of(spec) -> Plan:
    """The worker's part of a :class:`~ftc_ros.campaign.spec.CampaignSpec`."""
    from pathlib import Path
    return Plan(base_file=spec.base_file, base_text=Path(spec.base_file).read_text('utf-8'),
                base_params=dict(spec.base_params), system=spec.system, force=spec.force,
                name=spec.name)


#: check results of this process, by (parameters but the failures, reachable patterns)
_CHECKS: Dict[Tuple[str, str], Tuple[bool, str]] = {}


def _check_key(scn) -> Tuple[str, str]:
    from ..core.patterns import reachable_patterns
    params = {k: v for k, v in scn.params.items() if not k.startswith('failures.')}
    pats = [(m.tolist(), e.tolist()) for m, e in reachable_patterns(scn)]
    return json.dumps(params, sort_keys=True, default=str), json.dumps(pats)


def check_cached(system, scn) -> Tuple[bool, str]:
    """``system.check(scn)`` as (ok, text), cached per plant and failure pattern.

    The key is every parameter except the failure schedule, plus the failure sets the
    schedule reaches (modes and effectiveness): the checkers look at the patterns, not
    at when or with which stuck value they arrive.
    """
    key = _check_key(scn)
    hit = _CHECKS.get(key)
    if hit is None:
        rep = system.check(scn)
        hit = (bool(rep.ok), rep.text())
        if len(_CHECKS) > 4096:
            _CHECKS.clear()
        _CHECKS[key] = hit
    return hit


def worker_name() -> str:
    """``host:pid``."""
    return f'{socket.gethostname()}:{os.getpid()}'


def _log_start(case_id: str, campaign: str = '') -> None:
    path = os.environ.get('FTC_ROS_CAMPAIGN_LOG')
    if path:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, f'{case_id} {os.getpid()}\n'.encode())
        finally:
            os.close(fd)
    crash = os.environ.get('FTC_ROS_CAMPAIGN_EXIT')
    if crash and (case_id in crash.split(',') or f'{campaign}/{case_id}' in crash.split(',')):
        os._exit(70)


def empty_row(case: Case) -> Dict[str, Any]:
    """The row of a case before any result (every metric None)."""
    return {'case_id': case.case_id, 'idx': case.index, 'values': case.values,
            'sets': case.sets, 'status': None, 'check_result': None, 'check_message': '',
            'error': '', 'peak_error': None, 'recovery_time': None, 'recovered_all': None,
            'n_failures': None, 'n_recovered': None, 'max_error': None, 'rms_error': None,
            'final_error': None, 'max_error_last_window': None, 'max_abs_v': None,
            'max_abs_u': None, 'estimate_growth': None, 'end_time': None, 'failures': None,
            'metrics': None, 'wall_s': None, 'worker': worker_name(), 'attempts': 1,
            'timings': None}


def crashed_row(case: Case, attempts: int, message: str) -> Dict[str, Any]:
    """The row of a case whose worker died on every attempt."""
    row = empty_row(case)
    row.update(status=STATUS_CRASHED, error=message, attempts=attempts, worker='')
    return row


def failed_row(case: Case, message: str) -> Dict[str, Any]:
    """The row of a case whose task failed outside the case (e.g. a worker without ftc_ros)."""
    row = empty_row(case)
    row.update(status='error', error=message, worker='')
    return row


def metrics_columns(m: Dict[str, Any]) -> Dict[str, Any]:
    """The table's metric columns from a ``metrics.json`` dict."""
    fails = [f for f in m.get('failures') or [] if f.get('kind', 'failure') == 'failure']
    peaks = [f['peak_error'] for f in fails if f.get('peak_error') is not None]
    ran_ok = m.get('status') == 'ok'
    recovered = [bool(f.get('recovered')) for f in fails]
    rec_times = [f.get('recovery_time') for f in fails]
    all_rec = ran_ok and all(recovered)
    return {
        'peak_error': max(peaks) if peaks else m.get('max_error'),
        'recovery_time': (max((t for t in rec_times if t is not None), default=0.0)
                          if all_rec else None),
        'recovered_all': int(all_rec),
        'n_failures': len(fails), 'n_recovered': int(sum(recovered)),
        'max_error': m.get('max_error'), 'rms_error': m.get('rms_error'),
        'final_error': m.get('final_error'),
        'max_error_last_window': m.get('max_error_last_50s'),
        'max_abs_v': m.get('max_abs_v'), 'max_abs_u': m.get('max_abs_u'),
        'estimate_growth': m.get('estimate_growth'), 'end_time': m.get('end_time'),
        'failures': [{'label': f.get('label'), 'time': f.get('time'),
                      'peak_error': f.get('peak_error'),
                      'recovery_time': f.get('recovery_time'),
                      'recovered': bool(f.get('recovered'))} for f in fails],
    }


def run_case(plan: Plan, case: Case) -> Dict[str, Any]:
    """Build, check, run and measure one case; never raises for the case's own faults."""
    _log_start(case.case_id, plan.name)
    t0 = time.perf_counter()
    row = empty_row(case)
    tm = {}
    from ..params import ParamsError
    from ..scenario import ScenarioError, check_sensor_support
    from ..systems import system_named
    system = system_named(plan.system, 'scenario.system')
    try:
        params = dict(plan.base_params)
        params.update(case.sets)
        scn = check_sensor_support(system.build_scenario(params, plan.base_file,
                                                         plan.base_text), plan.base_file)
        tm['build'] = time.perf_counter() - t0
    except (ParamsError, ScenarioError) as exc:
        row.update(status=STATUS_REFUSED, check_result='refused',
                   check_message=f'invalid scenario: {exc}', wall_s=time.perf_counter() - t0)
        return row
    try:
        t1 = time.perf_counter()
        ok, text = check_cached(system, scn)
        tm['check'] = time.perf_counter() - t1
        if not ok and not plan.force:
            row.update(status=STATUS_REFUSED, check_result='refused', check_message=text,
                       wall_s=time.perf_counter() - t0, timings=tm)
            return row
        row.update(check_result='ok' if ok else 'forced', check_message='' if ok else text)
        from ..report import compute_metrics
        t2 = time.perf_counter()
        res = system.run_offline(scn)
        t3 = time.perf_counter()
        m = compute_metrics(res, {'recovery': scn.recovery_threshold})
        del res
        tm['engine'] = t3 - t2
        tm['metrics'] = time.perf_counter() - t3
        row.update(metrics_columns(m))
        row.update(status=m['status'], error=m.get('message') or '' if m['status'] != 'ok'
                   else '', metrics=m)
    except Exception as exc:  # noqa: BLE001 - a case that raises is recorded, the rest go on
        row.update(status='error', error=f'{type(exc).__name__}: {exc}',
                   metrics={'traceback': traceback.format_exc(limit=8)})
    row['wall_s'] = time.perf_counter() - t0
    row['timings'] = tm
    return row


_BLAS_LIMIT = []


def one_blas_thread() -> None:
    """Limit this process's BLAS / OpenMP pools to one thread (threadpoolctl), once.

    A worker runs one case at a time; OpenBLAS threads that spin after each small
    matrix product would take the CPU the other workers need (measured: one worker
    used 1.6 CPUs, and with 2 workers each case ran 30 % slower). numpy and scipy
    each bundle an OpenBLAS; the compiled kernels call scipy's, so it is loaded first
    (threadpoolctl limits the libraries loaded when it is called).
    """
    if _BLAS_LIMIT:
        return
    import scipy.linalg  # noqa: F401 - its own OpenBLAS (numba's np.dot) must be loaded to limit
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:   # pragma: no cover - threadpoolctl is in requirements.lock
        _BLAS_LIMIT.append(None)
        return
    _BLAS_LIMIT.append(threadpool_limits(limits=1))


def run_chunk(plan: Plan, cases: List[Case]) -> List[Dict[str, Any]]:
    """Rows of several cases, in order (the unit a Dask task carries)."""
    one_blas_thread()
    return [run_case(plan, c) for c in cases]


def warm(plan: Plan, case: Optional[Case] = None) -> None:
    """Load the compiled kernels and the metrics' imports into this process.

    A few steps of a case's scenario and their metrics: workers forked after it start
    with all of it loaded.
    """
    from ..systems import system_named
    system = system_named(plan.system, 'scenario.system')
    params = dict(plan.base_params)
    if case is not None:
        params.update(case.sets)
    try:
        scn = system.build_scenario(params, plan.base_file, plan.base_text)
        res = system.run_offline(scn, duration=20 * float(scn.dt))
        from ..report import compute_metrics     # (imports matplotlib: ~0.4 s)
        compute_metrics(res, {'recovery': scn.recovery_threshold})
    except Exception:  # noqa: BLE001 - warming is an optimisation; the case reports errors
        pass


__all__ = ['Plan', 'STATUSES', 'check_cached', 'crashed_row', 'empty_row', 'failed_row',
           'metrics_columns',
           'one_blas_thread', 'plan_of', 'run_case', 'run_chunk', 'warm', 'worker_name']
