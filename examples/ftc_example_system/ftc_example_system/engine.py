"""One control period of the example system, and its offline engine.

Step k (t_k = k dt_ns / 1e9), the order of ftc_ros's node graph:
  1. reference model: r_k, y_m,k, y_m,k';                :func:`kernels.reference_step`
  2. plant output: y_k = C x_k;                           :func:`kernels.linear_output`
  3. controller: v_k, then one step of the adaptive laws; :func:`kernels.mrac_step`
  4. actuator layer (ftc_ros's): events due at k, u_k;    ``actuator_step``
  5. plant: x_(k+1) = Phi x_k + Gam u_k.                  :func:`kernels.plant_step`

:func:`run_block` calls these kernels in that order from compiled code; the
roles (:mod:`.roles`, what the nodes hold) call the same kernels one step at a
time, so a lockstep graph run is bit-identical to :func:`run_offline`.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from ftc_ros.core.actuators import actuator_step
from ftc_ros.core.blocks import drive_blocks, failure_records, log_actuation
from ftc_ros.core.jit import njit
from ftc_ros.core.result import STATUS_DIVERGED, STATUS_OK, RunResult
from ftc_ros.core.timebase import steps_for

from .kernels import (STATUS_TEXT, Logs, gain_norms, linear_output, mrac_step, plant_step,
                      reference_step)

#: the estimate groups of ControllerStatus.estimate_norms
ESTIMATE_NAMES = ['K_x', 'K_r', 'k_b']


@njit
def run_block(k0, count, dt, rtab, rb, pb, cb, ab, n_ev, logs, fired_log, n_fired_log):
    """Steps k0 .. k0+count-1 of the closed loop; returns (steps done, plant status, nfl).

    rb, pb, cb: the reference, plant and controller roles' bundles
    (:mod:`.kernels`); ab: the actuator layer's (``ActuatorLayer.bundle``), n_ev of
    its events live. rtab holds half-step rows of r(t) (row 2 (k - k0) = step k);
    logs (:data:`.kernels.Logs`) are indexed by k - k0; fired_log rows: (k, event code).
    """
    ym, a_m, ref_phi, ref_gam = rb
    x, C, Phi, Gam, bound, xtmp = pb
    Kx, Kr, kb, PBS, gx, gr, gb, adapt, groups, vg, sv = cb
    log_x, log_y, log_r, log_ym, log_v, log_u, log_est = logs
    M = C.shape[0]
    N = groups.shape[0]
    y = np.empty(M)
    ymk = np.empty(M)
    ymd = np.empty(M)
    v = np.empty(N)
    u = np.empty(N)
    nfl = n_fired_log
    for s in range(count):
        k = k0 + s
        r = rtab[2 * s]
        reference_step(ym, a_m, ref_phi, ref_gam, r, ymk, ymd)
        linear_output(C, x, y)
        for i in range(x.shape[0]):
            log_x[s, i] = x[i]
        for i in range(M):
            log_y[s, i] = y[i]
            log_ym[s, i] = ymk[i]
        for i in range(r.shape[0]):
            log_r[s, i] = r[i]
        mrac_step(dt, y, ymk, r, Kx, Kr, kb, PBS, gx, gr, gb, adapt, groups, vg, sv, v)
        nf = actuator_step(k, v, ab, n_ev, u)
        nfl = log_actuation(k, s, nf, ab.fired, fired_log, nfl, v, u, log_v, log_u)
        gain_norms(Kx, Kr, kb, log_est[s])
        st = plant_step(x, Phi, Gam, u, bound, xtmp)
        if st != 0:
            return s + 1, st, nfl
    return count, 0, nfl


def run_offline(scn, kind: Optional[str] = None, duration: Optional[float] = None) -> RunResult:
    """Run a scenario offline (deterministic, compiled); returns the time series.

    Builds the very role objects the nodes hold and hands their arrays to
    :func:`run_block`.
    """
    from .roles import ExampleControllerRole, ExamplePlantRole, ExampleReferenceRole
    from .system import SYSTEM
    plant = ExamplePlantRole(scn)
    ref = ExampleReferenceRole(scn)
    ctrl = ExampleControllerRole(scn, kind)
    act = SYSTEM.actuators(scn)
    dur = scn.duration if duration is None else duration
    K = steps_for(dur, scn.dt_ns)
    n, M, N = scn.n, scn.M, scn.N
    Mr = scn.reference.size
    logs = dict(x=np.empty((K, n)), y=np.empty((K, M)), r=np.empty((K, Mr)),
                ym=np.empty((K, M)), v=np.empty((K, N)), u=np.empty((K, N)),
                est=np.empty((K, len(ESTIMATE_NAMES))))
    fired_log = np.zeros((4 * act.n_ev + 16, 2), dtype=np.int64)

    def block(k, cnt, sl, nfl):
        return run_block(k, cnt, scn.dt, ref.rtab.range(k, cnt), ref.bundle, plant.bundle,
                         ctrl.bundle, act.bundle, act.n_ev,
                         Logs(*(logs[f][sl] for f in Logs._fields)), fired_log, nfl)

    K_done, status, nfl = drive_blocks(K, block, logs)
    t = (np.arange(K_done, dtype=np.int64) * np.int64(scn.dt_ns)) / 1e9
    res = RunResult(
        scenario=scn.name, system=scn.system, controller=ctrl.kind, dt=scn.dt, t=t,
        x=logs['x'], y=logs['y'], r=logs['r'], y_m=logs['ym'], e=logs['y'] - logs['ym'],
        v=logs['v'], u=logs['u'], estimate_norms=logs['est'],
        estimate_names=list(ESTIMATE_NAMES), actuator_names=list(scn.actuator_names),
        output_names=scn.output_names, state_names=scn.state_names,
        failures=failure_records(act, fired_log[:nfl], scn.dt_ns))
    if status != 0:
        res.status = STATUS_DIVERGED
        res.message = f'{STATUS_TEXT.get(status, "plant error")} at t = {t[-1] + scn.dt:.3f} s'
    else:
        res.status = STATUS_OK
    return res
