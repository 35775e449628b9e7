"""One control period of the cooperating arms, the offline engine and the scenario checks.

Step k (t_k = k dt_ns / 1e9), as for Kamali (design.md):
  1. reference model: x_cd, x_cd', x_cd'' (quintic move);   :func:`quintic_step`
  2. plant output: x_k = (x_c, x_c'), joint states;         :func:`arms_joint_states`
  3. controller: v_k, advance the estimates;                :func:`arms_adaptive_step`
                                                            (or the computed-torque baseline)
  4. actuator layer: events due at k, u_k = law(v_k);       :func:`actuator_step`
  5. plant: integrate [t_k, t_k + dt] with u_k held (RK4).  :func:`arms_plant_step`

:func:`arms_run_block` calls these kernels, in that order, from compiled code;
the nodes call the same kernels one step at a time (through the role
classes' ``step`` methods), so a lockstep graph run is bit-identical to the
offline run.

RunResult of an arms run: x = (x_c, x_c') (6 states: x, y, phi and their
rates); y = x_c; r = the goal pose the reference move is heading for;
y_m = x_cd; e = x_c - x_cd; v = commanded joint torques; u = applied joint
torques; estimate_norms = ||theta_j||, ||rho_j||, ||K_j|| per actuator j
(none for the computed-torque baseline); extra = {'velocity_error':
x_c' - x_cd', 'joint_q': joint angles, 'joint_dq': joint rates (actuator
order), 'reference_velocity': x_cd'}.
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from ...core.actuators import (FAILED_MODES, HARD_OVER, LOCK_IN_PLACE, LOSS_OF_EFFECTIVENESS,
                               STUCK, ActuatorLayer, actuator_step, build_actuator_layer)
from ...core.blocks import drive_blocks, failure_records, log_actuation
from ...core.system import StateArrays
from .controller import (KIND_ADAPTIVE, ArmsController, PatternSet,
                              arms_adaptive_step, arms_catch_up, arms_computed_torque_step,
                              arms_estimate_norms, build_pattern_set, failure_label,
                              path_jacobians)
from ...core.jit import njit
from ...core.sensing import sense_log, sense_step, sensor_failure_records
from ...core.patterns import reachable_patterns
from .manipulators import (GEO_BANGLE, STATUS_OK, STATUS_TEXT, ArmsModel, ArmsPlant, arm_ik,
                           arm_jacobian, arms_joint_states, arms_plant_step, grasp_pose, inv3)
from ...core.result import STATUS_DIVERGED, RunResult
from ...core.result import STATUS_OK as RESULT_OK
from ...core.timebase import steps_for


# --------------------------------------------------------------------------- reference model

@njit
def quintic_step(k, dt_ns, start, goal, t0, T, ym, ymd, ymdd):
    """x_cd, x_cd', x_cd'' at t_k of the quintic move start -> goal over [t0, t0 + T].

    s = (t - t0) / T clipped to [0, 1], p(s) = 10 s^3 - 15 s^4 + 6 s^5 (zero
    velocity and acceleration at both ends); the goal is held after t0 + T.
    """
    t = (k * dt_ns) / 1e9
    s = (t - t0) / T
    if s <= 0.0:
        p = 0.0
        dp = 0.0
        ddp = 0.0
    elif s >= 1.0:
        p = 1.0
        dp = 0.0
        ddp = 0.0
    else:
        p = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        dp = 30.0 * s * s * (1.0 - s) * (1.0 - s) / T
        ddp = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T)
    for a in range(start.shape[0]):
        d = goal[a] - start[a]
        ym[a] = start[a] + d * p
        ymd[a] = d * dp
        ymdd[a] = d * ddp


class QuinticReference:
    """Reference model of the object pose: quintic from start to goal in T s, then held."""

    def __init__(self, start, goal, move_time: float, dt_ns: int, start_time: float = 0.0):
        self.start = np.asarray(start, dtype=float).copy()
        self.goal = np.asarray(goal, dtype=float).copy()
        self.T = float(move_time)
        self.t0 = float(start_time)
        self.dt_ns = int(dt_ns)

    def step(self, k: int):
        """Per-step function: (y_m, y_m', y_m'') at step k (stateless in k)."""
        ym = np.empty(3)
        ymd = np.empty(3)
        ymdd = np.empty(3)
        quintic_step(int(k), self.dt_ns, self.start, self.goal, self.t0, self.T, ym, ymd, ymdd)
        return ym, ymd, ymdd

    def path(self, t: np.ndarray) -> np.ndarray:
        """Poses x_cd(t) at the given times (for checks and pruning)."""
        s = np.clip((np.asarray(t, float) - self.t0) / self.T, 0.0, 1.0)
        p = s ** 3 * (10.0 + s * (-15.0 + 6.0 * s))
        return self.start[None, :] + (self.goal - self.start)[None, :] * p[:, None]


# --------------------------------------------------------------------------- the loop

#: the quintic reference's constants as one kernel argument
ArmsRefBundle = namedtuple('ArmsRefBundle', 'start goal t0 T')
#: the true model (geometry, lumped parameters) as one kernel argument
ArmsModelBundle = namedtuple('ArmsModelBundle', 'geo lengths gravity theta sing_tol')
#: the task-space law's gains and estimates as one kernel argument
ArmsCtrlBundle = namedtuple('ArmsCtrlBundle', 'lam k0 live theta rho kh g_theta g_rho g_k '
                                              'adapt')
#: the offline logs, (K, .) each, as one kernel argument
ArmsLogs = namedtuple('ArmsLogs', 'x ym ymd v u est q dq xmeas xvalid')


@njit
def arms_run_block(k0, count, dt_ns, kind, rb, mb, x, bound, cb, ab, n_ev, sb, n_sev, sl, logs,
                   fired_log, n_fired_log):
    """Run steps k0 .. k0+count-1 of the closed loop; returns (steps done, status, #fired).

    rb, mb, cb, ab: the reference, model, controller and actuator bundles
    (:data:`ArmsRefBundle`, :data:`ArmsModelBundle`, :data:`ArmsCtrlBundle`,
    :data:`ftc_ros.core.actuators.ActBundle`); ``n_ev`` live events. sb, n_sev, sl: the
    sensor layer's bundle, live events and :data:`~ftc_ros.core.sensing.SenseLog` (the
    law feeds back the measured x).
    Logs (:data:`ArmsLogs`) are indexed by k - k0; fired_log rows: (k, event code).
    """
    ref_start, ref_goal, ref_t0, ref_T = rb
    geo, lengths, gravity, theta_true, sing_tol = mb
    lam, k0_gain, live, theta, rho, kh, g_theta, g_rho, g_k, adapting = cb
    log_x, log_ym, log_ymd, log_v, log_u, log_est, log_q, log_dq, log_xm, log_xv = logs
    fired = ab.fired
    dt = dt_ns / 1e9
    m = lengths.shape[0]
    n = lengths.shape[1]
    N = m * n
    xm = np.empty(6)
    xvalid = np.empty(6, dtype=np.bool_)
    ym = np.empty(3)
    ymd = np.empty(3)
    ymdd = np.empty(3)
    v = np.empty(N)
    u = np.empty(N)
    q = np.empty((m, n))
    dq = np.empty((m, n))
    nfl = n_fired_log
    for s in range(count):
        k = k0 + s
        quintic_step(k, dt_ns, ref_start, ref_goal, ref_t0, ref_T, ym, ymd, ymdd)
        for i in range(6):
            log_x[s, i] = x[i]
        for i in range(3):
            log_ym[s, i] = ym[i]
            log_ymd[s, i] = ymd[i]
        arms_joint_states(x, geo, lengths, sing_tol, q, dq)
        for i in range(m):
            for j in range(n):
                log_q[s, i * n + j] = q[i, j]
                log_dq[s, i * n + j] = dq[i, j]
        xs = x              # no sensor fault in the run: measured is true (logged as x)
        if n_sev > 0:
            sense_step(k, s, dt_ns, x, xm, xvalid, sb, n_sev, sl, log_xm, log_xv)
            xs = xm
        if kind == 0:
            st = arms_adaptive_step(dt, xs, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam,
                                    live, theta, rho, kh, g_theta, g_rho, g_k, adapting, v)
        else:
            st = arms_computed_torque_step(xs, ym, ymd, ymdd, geo, lengths, gravity, sing_tol,
                                           lam, k0_gain, theta_true, v)
        nf = actuator_step(k, v, ab, n_ev, u)
        nfl = log_actuation(k, s, nf, fired, fired_log, nfl, v, u, log_v, log_u)
        if kind == 0:
            arms_estimate_norms(theta, rho, kh, log_est[s])
        if st != STATUS_OK:
            return s + 1, st, nfl
        st = arms_plant_step(dt_ns, x, u, geo, lengths, gravity, theta_true, sing_tol, bound)
        if st != STATUS_OK:
            return s + 1, st, nfl
    return count, 0, nfl


# --------------------------------------------------------------------------- building

@dataclass
class ArmsParts:
    """The four roles of one cooperating-arms scenario, each with its own state."""

    scenario: object
    model: ArmsModel
    plant: ArmsPlant
    actuators: ActuatorLayer
    reference: QuinticReference
    controller: ArmsController
    patterns: PatternSet
    sensors: object = None              # the sensor layer (core.sensors.SensorLayer)

    def pattern_allowed(self, modes):
        """(allowed, message) for a failure set (what the failure injector asks)."""
        return self.controller.pattern_allowed(modes)


def build_model(scn) -> ArmsModel:
    """The true model (geometry and parameters) of a scenario."""
    return ArmsModel(scn.lengths, scn.masses, scn.com, scn.com_lateral, scn.inertias,
                     scn.bases, scn.base_angles, scn.elbows, scn.grasp_offsets,
                     scn.grasp_angles, scn.object_mass, scn.object_inertia, scn.gravity,
                     scn.sing_tol)


def make_reference(scn) -> QuinticReference:
    """The reference model of a scenario."""
    return QuinticReference(scn.ref_start, scn.ref_goal, scn.ref_move_time, scn.dt_ns,
                            scn.ref_start_time)


def sample_times(scn) -> np.ndarray:
    """The path sample times used by the pruning and the checks."""
    return np.linspace(0.0, scn.duration, int(scn.prune_samples))


def build_patterns(scn, model: Optional[ArmsModel] = None) -> PatternSet:
    """The pruned pattern set of a scenario (geometry + reference path)."""
    model = model or build_model(scn)
    t = sample_times(scn)
    return build_pattern_set(model, scn.actuator_names, t, make_reference(scn).path(t),
                             scn.max_failures, scn.prune_threshold)


def make_arms_controller(scn, model: ArmsModel, patterns: PatternSet,
                         kind: Optional[str] = None) -> ArmsController:
    """The controller of a scenario (kind: adaptive or computed_torque; default from the file)."""
    kind = kind or scn.kind
    return ArmsController(model, patterns, scn.lam, scn.k0, scn.gamma_theta, scn.gamma_rho,
                          scn.gamma_k, scn.dt_ns, kind=kind,
                          theta0=scn.theta0_scale * model.theta,
                          modification=scn.modification, sigma=scn.sigma,
                          e_mod_nu=scn.e_mod_nu, projection_bounds=scn.projection_bounds,
                          dead_zone=scn.dead_zone)


def build_arms_system(scn, kind: Optional[str] = None,
                      patterns: Optional[PatternSet] = None) -> ArmsParts:
    """Fresh role objects for a scenario at step 0."""
    model = build_model(scn)
    patterns = patterns or build_patterns(scn, model)
    plant = ArmsPlant(model, scn.x0, scn.dt_ns, scn.bound)
    act = build_actuator_layer(scn)
    ctrl = make_arms_controller(scn, model, patterns, kind)
    from .system import SYSTEM
    return ArmsParts(scn, model, plant, act, make_reference(scn), ctrl, patterns,
                     SYSTEM.sensors(scn))


def run_offline(scn, kind: Optional[str] = None, duration: Optional[float] = None,
                system: Optional[ArmsParts] = None) -> RunResult:
    """Run an arms scenario offline (deterministic, compiled); returns the time series."""
    sysm = system or build_arms_system(scn, kind)
    ctrl, act, pl, ref, md = (sysm.controller, sysm.actuators, sysm.plant, sysm.reference,
                              sysm.model)
    kind = ctrl.kind
    dur = scn.duration if duration is None else duration
    K = steps_for(dur, scn.dt_ns)
    N = md.N
    P = 3 * N if ctrl.kind_id == KIND_ADAPTIVE else 0
    logs = dict(x=np.empty((K, 6)), ym=np.empty((K, 3)), ymd=np.empty((K, 3)),
                v=np.empty((K, N)), u=np.empty((K, N)), est=np.empty((K, P)),
                q=np.empty((K, N)), dq=np.empty((K, N)))
    sens = sysm.sensors
    km = K if sens.n_ev else 0      # measured logs only with sensor faults (else = x)
    logs.update(xmeas=np.empty((km, 6)), xvalid=np.empty((km, 6), dtype=np.bool_))
    fired_log = np.zeros((4 * act.n_ev + 16, 2), dtype=np.int64)
    sl = sense_log(sens, 6)

    rb = ArmsRefBundle(ref.start, ref.goal, ref.t0, ref.T)
    mb = ArmsModelBundle(md.geo, md.lengths, md.gravity, md.theta, md.sing_tol)
    cb = ArmsCtrlBundle(ctrl.lam, ctrl.k0, ctrl.live, ctrl.theta, ctrl.rho, ctrl.kh,
                        ctrl.g_theta, ctrl.g_rho, ctrl.g_k, ctrl.adapt)

    def block(k, cnt, rows, nfl):
        return arms_run_block(k, cnt, scn.dt_ns, ctrl.kind_id, rb, mb, pl.x, pl.bound, cb,
                              act.bundle, act.n_ev, sens.bundle, sens.n_ev, sl,
                              ArmsLogs(*(logs[f][rows] for f in ArmsLogs._fields)), fired_log,
                              nfl)
    k, status, nfl = drive_blocks(K, block, logs)
    # keep the role objects' step counters in step with the compiled loop
    pl.k = ctrl.k = act.k = sens.k = k
    pl.status = status
    t = (np.arange(k, dtype=np.int64) * np.int64(scn.dt_ns)) / 1e9
    y = logs['x'][:, 0:3].copy()
    res = RunResult(
        scenario=scn.name, system=scn.system, controller=kind, dt=scn.dt, t=t,
        x=logs['x'], y=y, r=np.tile(ref.goal, (k, 1)), y_m=logs['ym'], e=y - logs['ym'],
        v=logs['v'], u=logs['u'], estimate_norms=logs['est'],
        estimate_names=ctrl.estimate_names if P else [],
        actuator_names=list(scn.actuator_names), output_names=['x', 'y', 'phi'],
        state_names=['x', 'y', 'phi', 'x_dot', 'y_dot', 'phi_dot'],
        failures=sorted(failure_records(act, fired_log[:nfl], scn.dt_ns) +
                        sensor_failure_records(sens, sl.fired_log[:sl.nfl[0]], scn.dt_ns),
                        key=lambda f: f.step),
        sensed='x', sensor_names=list(scn.sensor_names),
        measured=logs['xmeas'] if km else logs['x'],
        measured_valid=logs['xvalid'] if km else np.ones(logs['x'].shape, dtype=bool),
        extra={'velocity_error': logs['x'][:, 3:6] - logs['ymd'], 'joint_q': logs['q'],
               'joint_dq': logs['dq'], 'reference_velocity': logs['ymd']})
    if status != 0:
        # as for Kamali, every early end of the plant is 'diverged'; the message says why
        # (non-finite, bound, out of reach, singular)
        res.status = STATUS_DIVERGED
        res.message = f'{STATUS_TEXT.get(status, "plant error")} at t = {t[-1] + scn.dt:.3f} s'
    else:
        res.status = RESULT_OK
    return res


# --------------------------------------------------------------------------- node roles

class ArmsPlantRole(StateArrays):
    """plant_sim: x_k = (x_c, x_c'), y_k = x_c, y_k' = x_c'; integrate one period (RK4)."""

    inputs = ('u',)
    outputs = ('x', 'y', 'y_dot')
    state_names = ['x', 'y', 'phi', 'x_dot', 'y_dot', 'phi_dot']
    STATE = ('p.x', 'p.q', 'p.dq')
    SCALARS = ('p.k', 'p.status')

    def __init__(self, scn):
        self.p = ArmsPlant(build_model(scn), scn.x0, scn.dt_ns, scn.bound)
        self.names = list(scn.actuator_names)

    @property
    def k(self) -> int:
        """Current step."""
        return self.p.k

    def state(self):
        """(x_k, y_k, y_dot_k)."""
        return self.p.x.copy(), self.p.x[0:3].copy(), self.p.x[3:6].copy()

    def step(self, u) -> int:
        """Integrate [t_k, t_k + dt] with u held; returns a manipulators STATUS_* code."""
        return self.p.step(np.asarray(u, dtype=float))

    @staticmethod
    def status_text(code: int) -> str:
        """Text of a plant status code (manipulators.STATUS_TEXT)."""
        return STATUS_TEXT.get(int(code), 'plant error')

    def joint_states(self):
        """(names, q, dq) of all joints in actuator order."""
        q, dq = self.p.joint_states()
        return self.names, q, dq



class ArmsReferenceRole(StateArrays):
    """reference_model: r_k (goal pose), x_cd, x_cd', x_cd'' of the quintic move."""

    inputs = ()
    outputs = ('r', 'y_m', 'y_m_dot', 'y_m_ddot')
    SCALARS = ('k',)

    def __init__(self, scn):
        self.m = make_reference(scn)
        self.k = 0

    def step(self):
        """(r_k, y_m,k, y_m,k', y_m,k'') and advance to k + 1."""
        ym, ymd, ymdd = self.m.step(self.k)
        self.k += 1
        return self.m.goal.copy(), ym, ymd, ymdd


class ArmsControllerRole(StateArrays):
    """adaptive_controller: joint torques v_k from the object state and the reference."""

    inputs = ('x', 'y', 'y_dot', 'r', 'y_m', 'y_m_dot', 'y_m_ddot')
    outputs = ('v', 'e')
    STATE = ('c.theta', 'c.rho', 'c.kh')
    SCALARS = ('c.k', 'c.adapt', 'c.pending', 'c.k_last')

    def __init__(self, scn, kind: Optional[str] = None):
        model = build_model(scn)
        self.c = make_arms_controller(scn, model, build_patterns(scn, model), kind)
        self.kind = self.c.kind
        adaptive = self.c.kind_id == KIND_ADAPTIVE
        self.estimate_names = self.c.estimate_names if adaptive else []
        if adaptive:
            # compile (or load) the catch-up kernel now, not at the first late state:
            # h = 0 changes nothing
            c, md, z3 = self.c, model, np.zeros(3)
            arms_catch_up(0.0, np.zeros(6), z3, z3, z3, md.geo, md.lengths, md.gravity,
                          md.sing_tol, c.lam, c.k0, c.live, c.theta, c.rho, c.kh, c.g_theta,
                          c.g_rho, c.g_k)

    @property
    def k(self) -> int:
        """Current step."""
        return self.c.k

    def step(self, x, y, y_dot, r, y_m, y_m_dot, y_m_ddot):
        """Command v_k (n m) and tracking error e_k = x_c - x_cd; advances the estimates."""
        x = np.asarray(x, dtype=float)
        y_m = np.asarray(y_m, dtype=float)
        v = self.c.step(x, y_m, y_m_dot, y_m_ddot)
        return v, x[0:3] - y_m

    def set_step(self, k: int) -> None:
        """Realtime: k is the step of the state about to be used (steps may be skipped).

        Skipped steps are recorded (:meth:`ArmsController.advance_to`) and caught
        up by the next :meth:`step`: over the (k - k_next) dt, with k_next =
        :attr:`k` the step expected next, the plant held the last command, and
        the estimates advance by the normalised step of :func:`arms_catch_up`
        with the signals of step k held, before step k runs as always (elapsed
        time from step counters). k == k_next changes nothing, so
        calling it every step gives the fixed-step law bit for bit. k < k_next
        raises ValueError: the controller never goes backwards.
        """
        self.c.advance_to(k)

    def resume_to(self, k: int) -> None:
        """After a restart from a checkpoint: make k the next step, the estimates kept.

        No signal was measured while the node was down, so nothing is caught up
        (:meth:`set_step` would adapt over the gap with step k's signals): theta,
        rho and K stay as the checkpoint has them.
        """
        self.c.advance_to(k)
        self.c.pending = 0

    def estimate_norms(self) -> np.ndarray:
        """||theta_j||, ||rho_j||, ||K_j|| per actuator (empty for computed torque)."""
        if self.c.kind_id != KIND_ADAPTIVE:
            return np.empty(0)
        return self.c.estimate_norms()

    @property
    def adapting(self) -> bool:
        """True while the estimates adapt."""
        return self.c.kind_id == KIND_ADAPTIVE and self.c.adapt

    def pattern_allowed(self, modes):
        """(allowed, message) for a failure set."""
        return self.c.pattern_allowed(modes)


def pattern_checker(scn, patterns: Optional[PatternSet] = None):
    """callable(modes, eff) -> (ok, message): what the failure injector asks.

    Refuses a failure set that leaves fewer than n_c working actuators, has
    more failures than the law carries, or whose pattern was pruned.
    """
    if scn.kind == 'computed_torque':
        return lambda modes, eff=None: (True, 'computed-torque baseline: failure-unaware, every '
                                              'pattern accepted')
    pats = patterns or build_patterns(scn)
    return lambda modes, eff=None: pats.allowed(modes)


# --------------------------------------------------------------------------- checks

def arm_conditions(model: ArmsModel, pose) -> List[tuple]:
    """Per arm at an object pose: (status, |det J_i| / (l_i1 l_i2))."""
    out = []
    p = np.empty(3)
    q = np.empty(model.n)
    J = np.empty((3, model.n))
    Ji = np.empty((3, 3))
    for i in range(model.m):
        grasp_pose(np.asarray(pose, float), model.geo[i], p)
        st = arm_ik(p, model.geo[i], model.lengths[i], q)
        if st != STATUS_OK:
            out.append((st, 0.0))
            continue
        th = model.geo[i, GEO_BANGLE] + np.cumsum(q)
        arm_jacobian(th, model.lengths[i], J)
        det = inv3(J, Ji)
        rel = abs(det) / (model.lengths[i, 0] * model.lengths[i, 1])
        out.append((STATUS_OK if rel >= model.sing_tol else 6, rel))
    return out


@dataclass
class ArmsCheckReport:
    """Outcome of ``ftc-ros check`` for an arms scenario."""

    general: List[str]
    notes: List[str]
    patterns: Optional[PatternSet] = None
    reached: List[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when the scenario satisfies every assumption the controller needs."""
        return not self.general

    def text(self) -> str:
        """Human-readable report."""
        lines = [f'FAIL  {msg}' for msg in self.general]
        lines += self.reached
        lines += self.notes
        if self.patterns is not None:
            lines += ['note  ' + ln if i == 0 else '      ' + ln
                      for i, ln in enumerate(self.patterns.text().splitlines())]
        lines.append('assumptions hold for every reachable pattern' if self.ok else
                     'assumptions violated: `ftc-ros run` refuses this scenario unless --force')
        return '\n'.join(lines)


def check_arms_scenario(scn) -> ArmsCheckReport:
    """Reach and singularity along the path, the pattern set, and every scheduled pattern."""
    general: List[str] = []
    notes: List[str] = []
    reached: List[str] = []
    model = build_model(scn)
    names = scn.actuator_names
    t = sample_times(scn)
    ref = make_reference(scn)
    poses = ref.path(t)
    # the initial pose and the path
    for i, (st, rel) in enumerate(arm_conditions(model, scn.x0[:3])):
        if st != STATUS_OK:
            general.append(f'initial pose {np.round(scn.x0[:3], 6).tolist()}: arm {i + 1}: '
                           f'{STATUS_TEXT[st]} (|det J|/(l1 l2) = {rel:.3g})')
    worst = [(np.inf, 0.0)] * model.m
    first_bad = {}
    for s in range(t.shape[0]):
        for i, (st, rel) in enumerate(arm_conditions(model, poses[s])):
            if st != STATUS_OK and i not in first_bad:
                first_bad[i] = (float(t[s]), st, rel)
            if rel < worst[i][0]:
                worst[i] = (rel, float(t[s]))
    for i, (tb, st, rel) in sorted(first_bad.items()):
        general.append(f'reference path: arm {i + 1}: {STATUS_TEXT[st]} at t = {tb:.3f} s '
                       f'(pose {np.round(ref.path(np.array([tb]))[0], 4).tolist()}, '
                       f'|det J|/(l1 l2) = {rel:.3g}, threshold {model.sing_tol:g})')
    if not first_bad:
        notes.append('ok    reference path: every arm reaches every sample, min |det J_i|/'
                     '(l_i1 l_i2) = ' + ', '.join(f'arm {i + 1} {w:.3g} at t = {tw:.2f} s'
                                                  for i, (w, tw) in enumerate(worst)))
    if np.max(np.abs(scn.x0[:3] - scn.ref_start)) > 0:
        notes.append(f'note  initial pose {scn.x0[:3].tolist()} differs from reference.start '
                     f'{scn.ref_start.tolist()}')
    if first_bad or any(st != STATUS_OK for st, _ in arm_conditions(model, scn.x0[:3])):
        return ArmsCheckReport(general, notes, None, reached)
    patterns = build_patterns(scn, model)
    # the healthy pattern itself must be usable
    if patterns.index_of(()) != 0:
        general.append('pattern [no failure]: E^T loses rank on the path (pruned): the arms '
                       'cannot move the object there')
    # every failure set the schedule goes through
    seen = set()
    for modes, eff in reachable_patterns(scn):
        failed = tuple(j for j, md in enumerate(modes) if int(md) in FAILED_MODES)
        key = (failed, tuple(int(x) for x in modes))
        if key in seen:
            continue
        seen.add(key)
        when = _pattern_time(scn, modes)
        ok, msg = patterns.allowed(modes)
        if ok:
            reached.append(f'ok    scheduled pattern [{failure_label(names, failed)}] '
                           f"(from t = {when:.3f} s) is in the controller's set")
        else:
            general.append(f'scheduled pattern from t = {when:.3f} s: {msg}')
    for f in scn.failures:
        nm = names[f.actuator]
        if f.mode == STUCK and f.value != 0.0:
            notes.append(f'note  {nm} stuck at {f.value:g} N m (t = {f.start_time:g} s): a '
                         f'nonzero stuck torque makes rho* = E^T sigma tau_bar depend on the '
                         f"state, outside the paper's proof (which covers tau_bar = 0)")
        elif f.mode in (LOCK_IN_PLACE, HARD_OVER):
            notes.append(f'note  {nm} {("lock" if f.mode == LOCK_IN_PLACE else "hard-over")}: '
                         f"a nonzero held torque is outside the paper's proof")
        elif f.mode == LOSS_OF_EFFECTIVENESS:
            notes.append(f"note  {nm} loss of effectiveness: outside the paper's failure "
                         f'model (sigma = 0, k < 1)')
        if f.duration > 0:
            notes.append(f'note  {nm} repaired after {f.duration:g} s: repairs leave the '
                         f"paper's proof (finitely many failures, none repaired)")
    Es, _ = path_jacobians(model, t, poses)
    nominal = _nominal_torques(model, scn, Es, t)
    if nominal is not None:
        over = [(names[j], float(np.max(np.abs(nominal[:, j])))) for j in range(scn.N)
                if np.any(nominal[:, j] > scn.upper[j]) or np.any(nominal[:, j] < scn.lower[j])]
        if over:
            notes.append('note  failure-free computed torques along the path exceed the limits '
                         'of ' + ', '.join(f'{a} (|tau| up to {v:.3g} N m)' for a, v in over))
        else:
            notes.append(f'ok    failure-free torques along the path within the limits '
                         f'(max |tau| = {np.max(np.abs(nominal)):.3g} N m)')
    return ArmsCheckReport(general, notes, patterns, reached)


def _pattern_time(scn, modes) -> float:
    """Earliest scheduled failure start at which the given mode set holds (for messages)."""
    t = 0.0
    for f in scn.failures:
        if int(modes[f.actuator]) == f.mode and f.mode != 0:
            t = max(t, f.start_time)
    return t


def _nominal_torques(model: ArmsModel, scn, Es, t):
    """Pseudo-inverse distributed torques H_healthy (Y_z theta_z) along the reference."""
    ref = make_reference(scn)
    out = np.zeros((t.shape[0], model.N))
    k_of = np.round(t * 1e9 / scn.dt_ns).astype(np.int64)
    for s in range(t.shape[0]):
        ym, ymd, ymdd = ref.step(int(k_of[s]))
        try:
            Yz = model.regressor(ym, ymd, ymd, ymdd)
        except ValueError:
            return None
        E = Es[s]
        out[s] = E @ np.linalg.solve(E.T @ E, Yz @ model.theta)
    return out


__all__ = ['ArmsCheckReport', 'ArmsControllerRole', 'ArmsPlantRole', 'ArmsReferenceRole',
           'ArmsParts', 'QuinticReference', 'arms_run_block', 'build_arms_system', 'build_model',
           'build_patterns', 'check_arms_scenario', 'make_arms_controller', 'make_reference',
           'pattern_checker', 'quintic_step', 'run_offline']
