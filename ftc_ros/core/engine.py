"""One control period, the same everywhere (design.md), and the offline engine.

Step k (t_k = k dt_ns / 1e9):
  1. reference model: r_k, y_m,k (and y_m,k');          :func:`reference_step`
  2. plant output: x_k, y_k = C x_k;                     :func:`linear_output`
  3. controller: v_k, advance filters and estimates;     :func:`kamali_step`
  4. actuator layer: events due at k, u_k = law(v_k);    :func:`actuator_step`
  5. plant: integrate [t_k, t_k + dt] with u_k held.     :func:`delay_plant_step`

:func:`run_block` calls these kernels, in that order, from compiled code; the
nodes call the same kernels one step at a time, so a lockstep graph run is
bit-identical to the offline run.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, List, Optional

import numpy as np

from . import plant as plant_mod
from .actuators import (MODE_NAMES, SOURCE_EXPIRED, SOURCE_NAMES, ActuatorLayer, FailureSpec,
                        actuator_step)
from .controller import KamaliController, kamali_step, nominal_matching
from .jit import njit
from .plant import DelayPlant, delay_plant_step, linear_output
from .reference import ReferenceModel, reference_step
from .result import STATUS_DIVERGED, STATUS_OK, FailureRecord, RunResult
from .signals import BLOCK, SignalTable
from .timebase import steps_for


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


@njit
def log_actuation(k, s, nf, fired, fired_log, nfl, v, u, log_v, log_u):
    """Log one step of a block loop after actuator_step (both offline engines).

    Its nf fired events go to fired_log as (k, code) rows while room is left; v and
    u go to row s of log_v and log_u. Returns the new row count of fired_log.
    """
    for q in range(min(nf, fired.shape[0])):
        if nfl < fired_log.shape[0]:
            fired_log[nfl, 0] = k
            fired_log[nfl, 1] = fired[q]
            nfl += 1
    for j in range(v.shape[0]):
        log_v[s, j] = v[j]
        log_u[s, j] = u[j]
    return nfl


@njit
def run_block(k0, count, dt_ns, rtab, dtab, ftab,
              ym, a_m, ref_phi, ref_gam,
              x, C, ring_x, ring_dx, x_hist, A, Ad, B, Bf, bound,
              zv, zy, fphi, fgam, theta, offs, integ, sign_d, gamma, gamma_i, robust,
              boundary, adapt_until, use_y, x2_e, groups, w, vo,
              lower, upper, mode, ubar, eff, since_k, owner, last_u,
              ev_k, ev_end, ev_act, ev_mode, ev_val, ev_state, n_ev, fired,
              log_x, log_y, log_r, log_ym, log_v, log_u, log_est, fired_log, n_fired_log):
    """Run steps k0 .. k0+count-1 of the closed loop; returns (steps done, plant status).

    Tables hold half-step rows (row 2 (k - k0) + s = stage s of step k).
    Logs are indexed by k - k0. fired_log rows: (k, event code).
    """
    dt = dt_ns / 1e9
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
        kamali_step(k, dt, y, ymk, r, zv, zy, fphi, fgam, theta, offs, integ, sign_d, gamma,
                    gamma_i, robust, boundary, adapt_until, use_y, x2_e, groups, w, vo, v)
        nf = actuator_step(k, v, lower, upper, mode, ubar, eff, since_k, owner, last_u,
                           ev_k, ev_end, ev_act, ev_mode, ev_val, ev_state, n_ev, fired, u)
        nfl = log_actuation(k, s, nf, fired, fired_log, nfl, v, u, log_v, log_u)
        theta_norms(theta, offs, integ, log_est[s])
        st = delay_plant_step(k, dt_ns, x, ring_x, ring_dx, x_hist, A, Ad, B, Bf, u,
                              dtab[2 * s:2 * s + 3, 0], ftab[2 * s:2 * s + 3], bound)
        if st != 0:
            return s + 1, st, nfl
    return count, 0, nfl


@dataclass
class KamaliSystem:
    """The four roles of one Kamali scenario, each with its own state."""

    scenario: object
    plant: DelayPlant
    actuators: ActuatorLayer
    reference: ReferenceModel
    controller: KamaliController
    delay_table: SignalTable
    disturbance_table: SignalTable
    reference_table: SignalTable
    matching_residual: Optional[float] = None


def _delay_vector(scn):
    from .expr import VectorSignal
    return VectorSignal([scn.delay.text])


def _disturbance_vector(scn):
    from .expr import VectorSignal
    # a zero-width disturbance still needs a (rows, 0) table; use one dummy channel
    return scn.disturbance if scn.disturbance.size else VectorSignal(['0'])


def make_controller(scn, kind: Optional[str] = None):
    """The controller of a scenario (kind: adaptive, frozen or fixed; default from the file)."""
    kind = kind or scn.kind
    ctrl = KamaliController(scn.M, scn.groups, scn.reference.size, scn.lam, scn.gamma,
                            scn.gamma_i, scn.sign_d, scn.dt_ns, robust=scn.robust, kind=kind,
                            freeze_time=scn.freeze_time, boundary=scn.robust_boundary)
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


def build_system(scn, kind: Optional[str] = None) -> KamaliSystem:
    """Fresh role objects for a scenario at step 0."""
    plant = DelayPlant(scn.A, scn.Ad, scn.B, scn.Bf if scn.Bf.shape[1] else np.zeros((scn.n, 1)),
                       scn.C, scn.x0, scn.x_hist, scn.dt_ns, scn.delay_max, scn.bound)
    act = ActuatorLayer(scn.actuator_names, scn.groups, scn.lower, scn.upper, scn.dt_ns)
    for f in scn.failures:
        act.schedule(FailureSpec(f.actuator, f.mode, f.value, f.start_time, f.duration,
                                 f.source))
    ref = ReferenceModel(scn.a_m, scn.y_m0, scn.dt_ns)
    ctrl, resid = make_controller(scn, kind)
    return KamaliSystem(scn, plant, act, ref, ctrl,
                        SignalTable(_delay_vector(scn), scn.dt_ns),
                        SignalTable(_disturbance_vector(scn), scn.dt_ns),
                        SignalTable(scn.reference, scn.dt_ns), resid)


def drive_blocks(K: int, block: Callable, logs: Dict[str, np.ndarray]):
    """Run a compiled block kernel over K steps, BLOCK steps per call (both systems).

    ``block(k, count, log_slice, nfl) -> (done, status, nfl)`` runs steps k .. k+count-1
    into the preallocated logs; nfl counts the fired-event rows. Stops at the first
    nonzero plant status, trims the logs to the steps done; returns (steps, status, nfl).
    """
    k = 0
    status = 0
    nfl = 0
    while k < K:
        cnt = min(BLOCK - (k % BLOCK), K - k)
        done, status, nfl = block(k, cnt, slice(k, k + cnt), nfl)
        k += done
        if status != 0:
            break
    for key in logs:
        logs[key] = logs[key][:k]
    return k, status, nfl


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
    fired_log = np.zeros((4 * act.n_ev + 16, 2), dtype=np.int64)

    def block(k, cnt, sl, nfl):
        return run_block(
            k, cnt, scn.dt_ns, sysm.reference_table.range(k, cnt),
            sysm.delay_table.range(k, cnt), sysm.disturbance_table.range(k, cnt),
            ref.ym, ref.a, ref.phi, ref.gam,
            pl.x, pl.C, pl.ring_x, pl.ring_dx, pl.x_hist, pl.A, pl.Ad, pl.B, pl.Bf, pl.bound,
            ctrl.zv, ctrl.zy, ctrl.phi, ctrl.gam, ctrl.theta, ctrl.offs, ctrl.integ,
            ctrl.sign_d, ctrl.gamma, ctrl.gamma_i, ctrl.robust, ctrl.boundary,
            ctrl.adapt_until, ctrl.use_y,
            ctrl.x2_e, ctrl.groups, ctrl.w, ctrl.vo,
            act.lower, act.upper, act.mode, act.ubar, act.eff, act.since_k, act.owner,
            act.last_u, act.ev_k, act.ev_end, act.ev_act, act.ev_mode, act.ev_val,
            act.ev_state, act.n_ev, act.fired,
            logs['x'][sl], logs['y'][sl], logs['r'][sl], logs['ym'][sl], logs['v'][sl],
            logs['u'][sl], logs['est'][sl], fired_log, nfl)
    K_done, status, nfl = drive_blocks(K, block, logs)
    t = (np.arange(K_done, dtype=np.int64) * np.int64(scn.dt_ns)) / 1e9
    failures = failure_records(act, fired_log[:nfl], scn.dt_ns)
    res = RunResult(
        scenario=scn.name, system='kamali', controller=kind, dt=scn.dt, t=t, x=logs['x'],
        y=logs['y'], r=logs['r'], y_m=logs['ym'], e=logs['y'] - logs['ym'], v=logs['v'],
        u=logs['u'], estimate_norms=logs['est'], estimate_names=ctrl.estimate_names,
        actuator_names=list(scn.actuator_names),
        output_names=[f'y{i + 1}' for i in range(M)],
        state_names=[f'x{i + 1}' for i in range(n)], failures=failures)
    if status != 0:
        res.status = STATUS_DIVERGED
        res.message = (f'{plant_mod.STATUS_TEXT.get(status, "plant error")} at t = '
                       f'{t[-1] + scn.dt:.3f} s')
    else:
        res.status = STATUS_OK
    return res


def failure_records(act: ActuatorLayer, fired_log, dt_ns: int) -> List[FailureRecord]:
    """FailureRecords from (k, event code) rows of the actuator layer's fired log."""
    out = []
    for k, code in fired_log:
        k = int(k)
        code = int(code)
        e = code if code >= 0 else -code - 1
        spec = act.specs[e]
        mode = spec.mode if code >= 0 else 0
        applied = spec.value
        if code >= 0 and mode == 2:
            applied = float('nan')
        out.append(FailureRecord(
            t=(k * dt_ns) / 1e9, step=k, actuator=act.names[spec.actuator],
            index=spec.actuator, mode=MODE_NAMES[mode], value=spec.value,
            applied_value=applied if code >= 0 else 0.0,
            source=SOURCE_NAMES[spec.source] if code >= 0 else SOURCE_NAMES[SOURCE_EXPIRED],
            duration=spec.duration))
    return out
