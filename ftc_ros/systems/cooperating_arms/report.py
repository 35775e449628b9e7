"""Report extras of the cooperating manipulators: the paper's Fig. 2-5 quantities.

``object_errors.png`` (object position and velocity errors, baselines dashed),
``joint_torques.png`` (applied torques per robot) and the object position
error metrics. Drawn with the helpers of :mod:`ftc_ros.report`.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ...core.result import RunResult
from ...report import (_BASELINE_COLORS, _MAIN_COLOR, _as_float, _cols, _end_marker,
                       _fig_legend, _finish_time_axes, _finite_max, _legend, _names, _panels,
                       _save, curve)


def object_error_metrics(result: RunResult) -> dict:
    """The object's position error (x, y) in m, the paper's Fig. 2 quantity."""
    k = result.steps
    e_pos = np.linalg.norm(_cols(result.e, k)[:, :2], axis=1)
    t = np.asarray(result.t, dtype=float)
    t_f = min((f.t for f in result.failures if f.mode != 'healthy'), default=None)
    return {'object_position_error': {
        'max': _finite_max(e_pos), 'at_end': _as_float(e_pos[-1]), 't_end': float(t[-1]),
        'max_after_first_failure': (_finite_max(e_pos[t >= t_f]) if t_f is not None
                                    and np.any(t >= t_f) else None)}}


def plot_object_errors(result: RunResult, path: str, *,
                       baselines: Mapping[str, RunResult] | None = None) -> None:
    """``object_errors.png``: object position and velocity errors per axis.

    Manipulators, like the paper's Fig. 2-3, with the baselines dashed beside them.
    """
    k = result.steps
    e = _cols(result.e, k)
    ev = result.extra.get('velocity_error') if result.extra else None
    ev = _cols(ev, k) if ev is not None else np.zeros((k, 0))
    axes_names = ['x [m]', 'y [m]', 'phi [rad]']
    n = e.shape[1] + ev.shape[1]
    t_div = _end_marker(result)
    fig, axes, ncols = _panels(n, what='object position and velocity errors', result=result,
                               t_div=t_div, row_h=1.6)
    series = [(e[:, i], f'pos. error {axes_names[i] if i < 3 else i}', 'e', i)
              for i in range(e.shape[1])]
    series += [(ev[:, i], f'vel. error {axes_names[i] if i < 3 else i}'.replace(' [m]', ' [m/s]')
                .replace(' [rad]', ' [rad/s]'), 'ev', i) for i in range(ev.shape[1])]
    for ax, (col, label, kind, i) in zip(axes, series, strict=False):
        for j, (name, b) in enumerate((baselines or {}).items()):
            bk = b.steps
            bcol = _cols(b.e, bk) if kind == 'e' else (
                _cols(b.extra['velocity_error'], bk) if b.extra and
                'velocity_error' in b.extra else None)
            if bcol is not None and i < bcol.shape[1] and bk:
                curve(ax, b.t, bcol[:, i], ls='--', lw=1.0,
                        color=_BASELINE_COLORS[j % len(_BASELINE_COLORS)], label=name)
        curve(ax, result.t, col, color=_MAIN_COLOR, lw=1.3,
                label=f'{result.controller} (this run)')
        ax.set_ylabel(label, fontsize=8)
    _fig_legend(fig, axes[0])
    _finish_time_axes(axes, ncols, result, t_div)
    _save(fig, path)


def plot_joint_torques(result: RunResult, path: str) -> None:
    """``joint_torques.png``: applied joint torques, one panel per robot.

    Manipulators, like the paper's Fig. 4-5: one curve per joint.
    """
    k = result.steps
    u = _cols(result.u, k)
    names = _names(result.actuator_names, u.shape[1], 'u')
    robots: dict[str, list[int]] = {}
    for j, name in enumerate(names):
        robots.setdefault(name.split('_')[0] if '_' in name else 'robot', []).append(j)
    t_div = _end_marker(result)
    fig, axes, ncols = _panels(len(robots), what='applied joint torques per robot',
                               result=result, t_div=t_div, row_h=2.4)
    for ax, (robot, idx) in zip(axes, robots.items(), strict=False):
        for j in idx:
            curve(ax, result.t, u[:, j], lw=1.2, label=names[j])
        ax.set_ylabel(f'{robot} [N m]')
        _legend(ax, loc='best')
    _finish_time_axes(axes, ncols, result, t_div)
    _save(fig, path)
