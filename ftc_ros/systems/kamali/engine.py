"""One control period, the same everywhere (design.md), and the offline engine.

Step k (t_k = k dt_ns / 1e9):
  1. reference model: r_k, y_m,k (and y_m,k');          :func:`reference_step`
  2. plant output: x_k, y_k = C x_k;                     :func:`linear_output`
  2b. sensor layer: measured y_k (faults, noise), the
      controller's hold of invalid samples;              :func:`~ftc_ros.core.sensing.sense_step`
  3. controller: v_k from the measured y_k, advance
     filters and estimates;                              :func:`kamali_step`
  4. actuator layer: events due at k, u_k = law(v_k);    :func:`actuator_step`
  5. plant: integrate [t_k, t_k + dt] with u_k held.     :func:`delay_plant_step`

:func:`run_block` calls these kernels, in that order, from compiled code; the
nodes call the same kernels one step at a time, so a lockstep graph run is
bit-identical to the offline run.
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass
from typing import Optional

import numpy as np

from . import plant as plant_mod
from ...core.actuators import ActuatorLayer, actuator_step, build_actuator_layer
from ...core.blocks import drive_blocks, failure_records, log_actuation
from .controller import KamaliController, kamali_step, nominal_matching
from ...core.jit import njit
from ...core.sensing import sense_log, sense_step, sensor_failure_records
from .plant import (DelayPlant, delay_plant_step, delay_vector, disturbance_vector,
                    linear_output, make_plant)
from .reference import ReferenceModel, reference_step
from ...core.result import STATUS_DIVERGED, STATUS_OK, RunResult
from ...core.signals import SignalTable
from ...core.timebase import steps_for


@njit
def theta_norms(theta, offs, integ, out):
    """||theta_i|| per row and ||integral|| (ControllerStatus.estimate_norms)."""
    M = offs.shape[0] - 1
    for i in range(M):
        acc = 0.0
        for c in range(offs[i], offs[i + 1]):
            acc += theta[c] * theta[c]
        out[i] = np.sqrt(acc)
    acc = 0.0
    for i in range(integ.shape[0]):
        acc += integ[i] * integ[i]
    out[M] = np.sqrt(acc)



#: the reference model's arrays as one kernel argument (y_m state, a_m, zoh constants)
RefBundle = namedtuple('RefBundle', 'ym a phi gam')
#: the offline logs, (K, .) each, as one kernel argument
KamaliLogs = namedtuple('KamaliLogs', 'x y r ym v u est ymeas yvalid')


@njit
def run_block(k0, count, dt_ns, rtab, dtab, ftab, rb, C, pb, cb, ab, n_ev, sb, n_sev, sl, logs,
              fired_log, n_fired_log):
    """Run steps k0 .. k0+count-1 of the closed loop; returns (steps done, plant status, #fired).

    rb, pb, cb, ab: the reference, plant, controller and actuator bundles
    (:data:`RefBundle`, :data:`~.plant.PlantBundle`, :data:`~.controller.CtrlBundle`,
    :data:`ftc_ros.core.actuators.ActBundle`); ``n_ev`` live events. sb, n_sev, sl:
    the sensor layer's bundle, its live events and :data:`~ftc_ros.core.sensing.SenseLog`.
    Tables hold half-step rows (row 2 (k - k0) + s = stage s of step k).
    Logs (:data:`KamaliLogs`) are indexed by k - k0. fired_log rows: (k, event code).
    """
    dt = dt_ns / 1e9
    M = C.shape[0]
    N = cb.groups.shape[0]
    x = pb.x
    y = np.empty(M)
    yms = np.empty(M)
    yvalid = np.empty(M, dtype=np.bool_)
    ymk = np.empty(M)
    ymd = np.empty(M)
    v = np.empty(N)
    u = np.empty(N)
    nfl = n_fired_log
    for s in range(count):
        k = k0 + s
        r = rtab[2 * s]
        reference_step(rb.ym, rb.a, rb.phi, rb.gam, r, ymk, ymd)
        linear_output(C, x, y)
        for i in range(x.shape[0]):
            logs.x[s, i] = x[i]
        for i in range(M):
            logs.y[s, i] = y[i]
            logs.ym[s, i] = ymk[i]
        for i in range(r.shape[0]):
            logs.r[s, i] = r[i]
        if n_sev > 0:
            sense_step(k, s, dt_ns, y, yms, yvalid, sb, n_sev, sl, logs.ymeas, logs.yvalid)
            kamali_step(k, dt, yms, ymk, r, cb, v)
        else:           # no sensor fault in the run: measured is true (logged as y)
            kamali_step(k, dt, y, ymk, r, cb, v)
        nf = actuator_step(k, v, ab, n_ev, u)
        nfl = log_actuation(k, s, nf, ab.fired, fired_log, nfl, v, u, logs.v, logs.u)
        theta_norms(cb.theta, cb.offs, cb.integ, logs.est[s])
        st = delay_plant_step(k, dt_ns, pb, u, dtab[2 * s:2 * s + 3, 0], ftab[2 * s:2 * s + 3])
        if st != 0:
            return s + 1, st, nfl
    return count, 0, nfl


@dataclass
class KamaliParts:
    """The numerical objects of one scenario's closed loop at step 0 (the offline engine's)."""

    scenario: object
    plant: DelayPlant
    actuators: ActuatorLayer
    reference: ReferenceModel
    controller: KamaliController
    delay_table: SignalTable
    disturbance_table: SignalTable
    reference_table: SignalTable
    matching_residual: Optional[float] = None
    sensors: object = None              # the sensor layer (core.sensors.SensorLayer)


def make_controller(scn, kind: Optional[str] = None):
    """The controller of a scenario (kind: adaptive, frozen or fixed; default from the file)."""
    kind = kind or scn.kind
    ctrl = KamaliController(scn.M, scn.groups, scn.reference.size, scn.lam, scn.gamma,
                            scn.gamma_i, scn.sign_d, scn.dt_ns, robust=scn.robust, kind=kind,
                            freeze_time=scn.freeze_time, boundary=scn.robust_boundary,
                            substeps=scn.substeps, modification=scn.modification,
                            sigma=scn.sigma, e_mod_nu=scn.e_mod_nu,
                            projection_bounds=scn.projection_bounds, dead_zone=scn.dead_zone)
    resid = None
    if kind == 'fixed' or scn.theta0 == 'nominal':
        Ba = nominal_input_matrix(scn)
        Ke, K1, K2, Kr, resid = nominal_matching(scn.A, Ba, scn.C, scn.lam, scn.a_m)
        ctrl.set_nominal(Ke, K1, K2, Kr)
    return ctrl, resid


def nominal_input_matrix(scn, eff=None, failed=None) -> np.ndarray:
    """B_a of eq. (10): columns summed over each group's live actuators (equal control)."""
    Ba = np.zeros((scn.n, scn.M))
    for j in range(scn.N):
        if failed is not None and failed[j]:
            continue
        k = 1.0 if eff is None else eff[j]
        Ba[:, scn.groups[j]] += k * scn.B[:, j]
    return Ba


def build_system(scn, kind: Optional[str] = None) -> KamaliParts:
    """Fresh numerical objects for a scenario at step 0."""
    plant = make_plant(scn)
    act = build_actuator_layer(scn)
    ref = ReferenceModel(scn.a_m, scn.y_m0, scn.dt_ns)
    ctrl, resid = make_controller(scn, kind)
    from .system import SYSTEM
    return KamaliParts(scn, plant, act, ref, ctrl,
                       SignalTable(delay_vector(scn), scn.dt_ns),
                       SignalTable(disturbance_vector(scn), scn.dt_ns),
                       SignalTable(scn.reference, scn.dt_ns), resid, SYSTEM.sensors(scn))



def run_offline(scn, kind: Optional[str] = None, duration: Optional[float] = None) -> RunResult:
    """Run a scenario offline (deterministic, compiled); returns the time series."""
    sysm = build_system(scn, kind)
    kind = kind or scn.kind
    dur = scn.duration if duration is None else duration
    K = steps_for(dur, scn.dt_ns)
    n, M, N = scn.n, scn.M, scn.N
    Mr = scn.reference.size
    ctrl, act, pl, ref = sysm.controller, sysm.actuators, sysm.plant, sysm.reference
    P = ctrl.offs.shape[0]
    logs = dict(x=np.empty((K, n)), y=np.empty((K, M)), r=np.empty((K, Mr)),
                ym=np.empty((K, M)), v=np.empty((K, N)), u=np.empty((K, N)),
                est=np.empty((K, P)))
    sens = sysm.sensors
    # the measured logs only for a run with sensor faults (else measured = y, bit for bit)
    km = K if sens.n_ev else 0
    logs.update(ymeas=np.empty((km, M)), yvalid=np.empty((km, M), dtype=np.bool_))
    fired_log = np.zeros((4 * act.n_ev + 16, 2), dtype=np.int64)
    sl = sense_log(sens, M)

    rb = RefBundle(ref.ym, ref.a, ref.phi, ref.gam)

    def block(k, cnt, rows, nfl):
        return run_block(
            k, cnt, scn.dt_ns, sysm.reference_table.range(k, cnt),
            sysm.delay_table.range(k, cnt), sysm.disturbance_table.range(k, cnt),
            rb, pl.C, pl.bundle, ctrl.bundle, act.bundle, act.n_ev, sens.bundle, sens.n_ev, sl,
            KamaliLogs(*(logs[f][rows] for f in KamaliLogs._fields)), fired_log, nfl)
    K_done, status, nfl = drive_blocks(K, block, logs)
    t = (np.arange(K_done, dtype=np.int64) * np.int64(scn.dt_ns)) / 1e9
    failures = failure_records(act, fired_log[:nfl], scn.dt_ns)
    failures += sensor_failure_records(sens, sl.fired_log[:sl.nfl[0]], scn.dt_ns)
    failures.sort(key=lambda f: f.step)
    res = RunResult(
        scenario=scn.name, system='kamali', controller=kind, dt=scn.dt, t=t, x=logs['x'],
        y=logs['y'], r=logs['r'], y_m=logs['ym'], e=logs['y'] - logs['ym'], v=logs['v'],
        u=logs['u'], estimate_norms=logs['est'], estimate_names=ctrl.estimate_names,
        actuator_names=list(scn.actuator_names),
        output_names=scn.output_names, state_names=scn.state_names, failures=failures,
        sensed='y', sensor_names=list(scn.sensor_names),
        measured=logs['ymeas'] if km else logs['y'],
        measured_valid=logs['yvalid'] if km else np.ones(logs['y'].shape, dtype=bool))
    if status != 0:
        res.status = STATUS_DIVERGED
        res.message = (f'{plant_mod.STATUS_TEXT.get(status, "plant error")} at t = '
                       f'{t[-1] + scn.dt:.3f} s')
    else:
        res.status = STATUS_OK
    return res


