"""RunResult from a bag: :func:`result_from_bag`, the one path for every bag ftc_ros writes.

Two kinds of bag, one function:

* offline bags (:func:`ftc_ros.bag.writer.write_result`, with the
  ``ftc_ros.series`` record): the exact inverse of write_result. Steps are
  the plant/state steps (a repeated step keeps its first message), other
  topics are matched by their ``step`` field (rows without a message are
  NaN), t = header.stamp, e and the estimates from controller/status.
* graph bags (the live recorder, lockstep or realtime, and recorded
  replays): the steps are the plant states with status RUNNING that also
  have a command, an applied input and a reference (the last message of a
  step wins); lockstep keeps only the gap-free prefix 0..K-1; t = k dt;
  e = y - y_m; the estimates from controller/status messages with status 0
  and a non-empty e (NaN where a step has none); failures from
  failures/events without the watchdog's actuator ``*``; status diverged
  when the plant's end status is DIVERGED.

Both decode the contract topics with the column reader
(:func:`ftc_ros.bag.reader.contract_columns`), never message by message.
Names: the scenario object's (``state_names``, ``output_names``,
``actuator_names``) when one is given and has them, else the series record's,
else what the messages carry (actuator and estimate names), else generic
1-based names (``x1``, ``y1``, ``u1``).
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .cdr import stack_rows
from .common import FAILURE_MODES, FAILURE_SOURCES, BagError
from .reader import (bag_path, contract_columns, guess_mode, read_info, recording_info,
                     series_info)
from .types import constants

#: Modes whose bags are read with the graph rules (see the module docstring).
GRAPH_MODES = ('lockstep', 'realtime')

_MODE_OF = {c: m for m, c in FAILURE_MODES.items()}
_SOURCE_OF = {c: s for s, c in FAILURE_SOURCES.items()}

Columns = dict[str, np.ndarray]


def _rows_per_step(steps: np.ndarray, keep: np.ndarray | None, last: bool
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(sorted unique steps, the row of each): the first or the last kept row of a step."""
    idx = np.arange(len(steps)) if keep is None else np.flatnonzero(keep)
    if last:
        idx = idx[::-1]
    uniq, pos = np.unique(np.asarray(steps, dtype=np.int64)[idx], return_index=True)
    return uniq, idx[pos]


def _lengths(col: np.ndarray) -> np.ndarray:
    """Length of each row's sequence in a column."""
    if col.dtype == object:
        return np.fromiter((len(v) for v in col), dtype=np.int64, count=len(col))
    return np.full(len(col), col.shape[1] if col.ndim == 2 else 1, dtype=np.int64)


def _stamp_ns(cols: Mapping[str, np.ndarray]) -> np.ndarray:
    return (cols['header.stamp.sec'].astype(np.int64) * 1_000_000_000
            + cols['header.stamp.nanosec'].astype(np.int64))


def _signal_names(scn, series, cmd_names, x, y, v, k_steps) -> dict:
    """Actuator, output and state names: the scenario's, else the record's, else generic."""
    return {
        'actuator_names': _names([getattr(scn, 'actuator_names', None),
                                  series.get('actuator_names'), cmd_names], v.shape[1], 'u',
                                 k_steps),
        'output_names': _names([getattr(scn, 'output_names', None), series.get('output_names')],
                               y.shape[1], 'y', k_steps),
        'state_names': _names([getattr(scn, 'state_names', None), series.get('state_names')],
                              x.shape[1], 'x', k_steps)}


def _names(candidates: Sequence[Any], width: int, prefix: str, k_steps: int) -> list[str]:
    """The first candidate list that fits ``width`` (any list when there are no steps)."""
    for names in candidates:
        if names is not None and (len(names) == width or not k_steps):
            return [str(n) for n in names]
    return [f'{prefix}{j + 1}' for j in range(width)]


def _split_node_events(events: list) -> tuple:
    """(fault events, node events as dicts): FailureEvents with target node are the launcher's."""
    from ftc_ros.core.codes import NODE_EVENT_NAMES, TARGET_NODE
    faults, nodes = [], []
    for ev in events:
        if int(getattr(ev, 'target', 0)) == TARGET_NODE:
            nodes.append({'t': float(ev.start_time), 'step': int(getattr(ev, 'step', 0)),
                          'node': str(ev.node),
                          'event': NODE_EVENT_NAMES.get(int(ev.node_event),
                                                        str(ev.node_event)),
                          'value': float(ev.value), 'value2': float(ev.value2),
                          'message': str(ev.message)})
        else:
            faults.append(ev)
    return faults, sorted(nodes, key=lambda d: d['t'])


def _failure(ev: Any, step: int) -> Any:
    """A FailureRecord of a FailureEvent.

    The fields appended for sensor faults default (an older bag's events have none).
    """
    from ftc_ros.core.result import FailureRecord
    sensor = int(getattr(ev, 'target', 0)) == 1
    inner = int(getattr(ev, 'inner_mode', 0))
    return FailureRecord(
        t=float(ev.start_time), step=step,
        actuator=str(ev.sensor) if sensor else str(ev.actuator), index=int(ev.index),
        mode=_MODE_OF.get(int(ev.mode), str(ev.mode)), value=float(ev.value),
        applied_value=float(ev.applied_value),
        source=_SOURCE_OF.get(int(ev.source), str(ev.source)), duration=float(ev.duration),
        target='sensor' if sensor else 'actuator',
        inner=_MODE_OF.get(inner, str(inner)) if inner else '',
        value2=float(getattr(ev, 'value2', 0.0)), period=float(getattr(ev, 'period', 0.0)),
        duty=float(getattr(ev, 'duty', 0.0)), random=bool(getattr(ev, 'random', False)),
        seed=int(getattr(ev, 'seed', 0)))


def _measured(cols: dict, pick_rows, series: Mapping[str, Any], what: str) -> dict:
    """RunResult's sensor fields from sensors/measured ({} for a bag without the topic).

    ``pick_rows(field)`` gives the field's rows aligned with the run's steps.
    """
    if 'sensors/measured' not in cols:
        return {}
    c, consts, _ = cols['sensors/measured']
    sensed = str(consts.get('sensed') or series.get('sensed') or '')
    if sensed not in ('x', 'y') or 'valid' not in c:
        return {}
    vals = pick_rows(sensed)
    valid = pick_rows('valid')
    return {'sensed': sensed, 'measured': vals,
            'measured_valid': np.nan_to_num(valid, nan=0.0).astype(bool),
            'sensor_names': list(series.get('sensor_names') or [])}


def _period(scn: Any, series: Mapping[str, Any], pcols: Columns) -> tuple[float, int]:
    """(dt in s, dt in ns): the scenario's, the series record's, or the plant stamps' median."""
    dt = getattr(scn, 'dt', None) if scn is not None else None
    if dt is None:
        dt = series.get('dt')
    if dt is None:
        steps, first = np.unique(pcols['step'].astype(np.int64), return_index=True)
        t_ns = _stamp_ns(pcols)[first]
        dt = float(np.median(np.diff(t_ns) / np.diff(steps)) / 1e9) if len(steps) > 1 else 0.0
    dt_ns = getattr(scn, 'dt_ns', None) if scn is not None else None
    if dt_ns is None:
        dt_ns = round(float(dt) * 1e9) if dt else 0
    return float(dt), int(dt_ns)


def result_from_bag(path: os.PathLike | str, scn: Any = None, mode: str | None = None, *,
                    info: Mapping[str, Any] | None = None) -> Any:
    """Rebuild a :class:`ftc_ros.core.result.RunResult` from any bag ftc_ros wrote.

    ``scn``: the scenario object the run used (optional: names, dt, system and
    controller then come from it). ``mode``: ``lockstep`` or ``realtime`` read
    the bag with the graph rules, anything else with the offline rules (see
    the module docstring); None: offline for a bag with the ``ftc_ros.series``
    record, else the mode the recorder recorded (``ftc_ros.recording``), else
    lockstep when the plant states' log times equal their stamps, realtime
    otherwise. ``info``: :func:`~ftc_ros.bag.reader.read_info` of the bag, if
    the caller has it. Raises :class:`BagError` for anything that is not a
    run bag.
    """
    p = bag_path(path)
    info = read_info(p) if info is None else info
    series = series_info(p, info)
    if mode is None:
        mode = 'offline' if series else (recording_info(info).get('mode') or guess_mode(p))
    cols = contract_columns(p)
    if 'plant/state' not in cols:
        raise BagError(f'{p}: no plant/state messages: not a run bag')
    events = cols.pop('failures/events', None)
    events, node_events = _split_node_events(events[2] if events else [])
    if mode in GRAPH_MODES:
        res = _graph_result(p, cols, events, scn, str(mode), series)
    else:
        res = _offline_result(p, cols, events, scn, series)
    res.node_events = node_events
    return res


def read_result(path: os.PathLike | str) -> Any:
    """:func:`result_from_bag` of a bag with no scenario object and the mode it records."""
    return result_from_bag(path)


# --------------------------------------------------------------------------------------
# graph bags
# --------------------------------------------------------------------------------------

def _graph_result(p: os.PathLike, cols: dict[str, tuple[Columns, dict[str, Any], list]],
                  events: list, scn: Any, mode: str, series: Mapping[str, Any]) -> Any:
    from ftc_ros.core.result import STATUS_DIVERGED, RunResult
    pc = cols['plant/state'][0]
    status = pc['status'].astype(np.int64)
    running = status == constants('ftc_msgs/msg/PlantState').get('STATUS_RUNNING', 0)
    per = {'plant/state': _rows_per_step(pc['step'], running, last=True)}
    ended = np.flatnonzero(~running)
    end_status = int(status[ended[-1]]) if len(ended) else None
    steps = per['plant/state'][0]
    for rel in ('actuators/applied', 'actuators/command', 'reference/state'):
        if rel in cols:
            per[rel] = _rows_per_step(cols[rel][0]['step'], None, last=True)
            steps = np.intersect1d(steps, per[rel][0])
        else:
            steps = steps[:0]
    if mode == 'lockstep':       # every step up to the end is present (a gap would be a bug)
        ok = steps == np.arange(len(steps))
        if not ok.all():
            steps = steps[:int(np.argmin(ok))]
    k_steps = len(steps)

    def pick(rel: str, field: str) -> np.ndarray:
        if not k_steps:
            return np.zeros((0, 0))
        uniq, rows = per[rel]
        return stack_rows(cols[rel][0][field], rows[np.searchsorted(uniq, steps)],
                          f'{p}: {rel} {field}')

    x, y = pick('plant/state', 'x'), pick('plant/state', 'y')
    r, y_m = pick('reference/state', 'r'), pick('reference/state', 'y_m')
    if 'sensors/measured' in cols:
        per['sensors/measured'] = _rows_per_step(cols['sensors/measured'][0]['step'], None,
                                                 last=True)
    meas = {}
    if 'sensors/measured' in cols and k_steps and np.isin(
            steps, per['sensors/measured'][0]).all():
        meas = _measured(cols, lambda f: pick('sensors/measured', f), series, str(p))
    v, u = pick('actuators/command', 'effort'), pick('actuators/applied', 'effort')
    est_names: list[str] = []
    est = None
    recorded_controller = None
    if 'controller/status' in cols:
        cc, consts, _ = cols['controller/status']
        recorded_controller = consts.get('controller')
        keep = (cc['status'].astype(np.int64) == 0) & (_lengths(cc['e']) > 0)
        kept = np.flatnonzero(keep)
        if len(kept):
            est_names = [str(n) for n in cc['estimate_names'][kept[-1]]]
            uniq, rows = _rows_per_step(cc['step'], keep, last=True)
            est = np.full((k_steps, len(est_names)), np.nan)
            have = np.isin(steps, uniq)
            if have.any():
                est[have] = stack_rows(cc['estimate_norms'],
                                       rows[np.searchsorted(uniq, steps[have])],
                                       f'{p}: controller/status estimate_norms')
    if est is None:
        est = np.zeros((k_steps, len(est_names)))
    dt, dt_ns = _period(scn, series, pc)
    failures = [_failure(ev, round(ev.start_time / dt) if dt else 0)
                for ev in events if ev.actuator != '*']
    t = (steps.astype(np.int64) * np.int64(dt_ns)) / 1e9
    cmd_names = cols['actuators/command'][1].get('names') if 'actuators/command' in cols \
        else None
    if scn is not None:
        name, controller = scn.name, getattr(scn, 'kind', 'adaptive')
    else:
        name = series.get('scenario', p.name)
        controller = series.get('controller') or recorded_controller or 'adaptive'
    res = RunResult(
        scenario=name, system=getattr(scn, 'system', None) or series.get('system', ''),
        controller=controller, dt=dt, t=t, x=x, y=y, r=r, y_m=y_m,
        e=y - y_m if k_steps else y.copy(), v=v, u=u, estimate_norms=est,
        estimate_names=est_names,
        **_signal_names(scn, series, cmd_names, x, y, v, k_steps),
        failures=sorted(failures, key=lambda f: f.t), mode=mode, **meas)
    if meas and not res.sensor_names:
        res.sensor_names = _names([getattr(scn, 'sensor_names', None)],
                                  res.measured.shape[1], res.sensed, k_steps)
    if end_status == constants('ftc_msgs/msg/PlantState').get('STATUS_DIVERGED', 1):
        res.status = STATUS_DIVERGED
        res.message = f'plant diverged at t = {t[-1] + dt:.3f} s' if k_steps else 'diverged'
    return res


# --------------------------------------------------------------------------------------
# offline bags (and any other bag read with the offline rules)
# --------------------------------------------------------------------------------------

def _offline_result(p: os.PathLike, cols: dict[str, tuple[Columns, dict[str, Any], list]],
                    events: list, scn: Any, series: Mapping[str, Any]) -> Any:
    from ftc_ros.core.result import RunResult
    pcols = cols['plant/state'][0]
    steps, first = _rows_per_step(pcols['step'], None, last=False)
    k_steps = len(steps)
    shapes = series.get('shapes', {})

    def aligned(rel: str, field: str, name: str) -> np.ndarray:
        if rel not in cols or field not in cols[rel][0]:
            return np.full((k_steps, int(shapes.get(name, 0))), np.nan)
        c = cols[rel][0]
        data = stack_rows(c[field], np.arange(len(c[field])), f'{p}: {rel} {field}')
        out = np.full((k_steps, data.shape[1]), np.nan)
        s = c['step'].astype(np.int64)
        pos = np.searchsorted(steps, s)
        ok = (pos < k_steps) & (steps[np.minimum(pos, k_steps - 1)] == s) if k_steps else s < 0
        # first message per step wins: assign in reverse so earlier rows overwrite later ones
        idx = np.nonzero(ok)[0][::-1]
        out[pos[idx]] = data[idx]
        return out

    t_ns = _stamp_ns(pcols)[first]
    if k_steps:
        x = stack_rows(pcols['x'], first, f'{p}: plant/state x')
        y = stack_rows(pcols['y'], first, f'{p}: plant/state y')
    else:
        x = np.zeros((0, int(shapes.get('x', 0))))
        y = np.zeros((0, int(shapes.get('y', 0))))
    dt = series.get('dt')
    if dt is None:
        dt, _ = _period(scn, series, pcols)
    r = aligned('reference/state', 'r', 'r')
    y_m = aligned('reference/state', 'y_m', 'y_m')
    v = aligned('actuators/command', 'effort', 'v')
    u = aligned('actuators/applied', 'effort', 'u')
    if 'controller/status' in cols:
        e = aligned('controller/status', 'e', 'e')
        est = aligned('controller/status', 'estimate_norms', 'estimate_norms')
        consts = cols['controller/status'][1]
        est_names = list(series.get('estimate_names') or consts.get('estimate_names') or [])
        controller = series.get('controller') or consts.get('controller', '')
    else:
        e = y - y_m if y.shape == y_m.shape else np.full((k_steps, 0), np.nan)
        est = np.zeros((k_steps, 0))
        est_names = list(series.get('estimate_names') or [])
        controller = series.get('controller', '')
    if not controller and scn is not None:
        controller = getattr(scn, 'kind', '')
    cmd_names = cols['actuators/command'][1].get('names') if 'actuators/command' in cols \
        else None
    extra = {}
    y_dot = pcols.get('y_dot')
    if y_dot is not None and y_dot.dtype != object and y_dot.size:
        extra['y_dot'] = y_dot[first].reshape(k_steps, -1)
    for key in ('y_m_dot', 'y_m_ddot'):
        if 'reference/state' in cols and cols['reference/state'][0].get(key, np.zeros(0)).size:
            extra[key] = aligned('reference/state', key, key)
    status = series.get('status')
    if status is None:
        codes = constants('ftc_msgs/msg/PlantState')
        last = int(pcols['status'][first][-1]) if k_steps else 0
        status = ('diverged' if last == codes.get('STATUS_DIVERGED', 1) else
                  'error' if last == codes.get('STATUS_ERROR', -1) else 'ok')
    dt_ns = round(float(dt) * 1e9) if dt else 0
    failures = []
    for ev in events:
        ns = int(ev.header.stamp.sec) * 1_000_000_000 + int(ev.header.stamp.nanosec)
        failures.append(_failure(ev, round(ns / dt_ns) if dt_ns else 0))
    meas = _measured(cols, lambda f: aligned('sensors/measured', f, 'measured'), series, str(p))
    if meas and not meas['sensor_names']:
        meas['sensor_names'] = _names([getattr(scn, 'sensor_names', None)],
                                      meas['measured'].shape[1], meas['sensed'], k_steps)
    return RunResult(
        scenario=series.get('scenario', scn.name if scn is not None else p.name),
        system=getattr(scn, 'system', None) or series.get('system', ''),
        controller=controller, dt=float(dt), t=t_ns / 1e9, x=x, y=y, r=r, y_m=y_m, e=e,
        v=v, u=u, estimate_norms=est, estimate_names=est_names,
        **_signal_names(scn, series, cmd_names, x, y, v, k_steps),
        failures=failures, status=status, message=series.get('message', ''),
        mode=series.get('mode', 'replay'), extra=extra, **meas)
