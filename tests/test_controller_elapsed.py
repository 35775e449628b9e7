"""Kamali 2017 controller over the actual elapsed time, and its sub-stepping (issue 10, point 3).

* ``set_step(k)`` every step is the fixed-step law bit for bit (a verbatim copy
  of the one-step kernel as it was before elapsed-time integration is the oracle),
  offline and role-by-role.
* With skipped steps (late or lost plant states) the catch-up of
  :func:`kamali_catch_up` integrates the law over the elapsed time taken from
  step counters: first order convergent to the continuous law of eq. (37),
  (43), (14) under irregular gaps; bounded for any gap.
* ``controller.substeps`` S: converges (order one in 1/S) to the exact
  in-period integration of the sampled-data law; it does not bring the
  discrete law closer to the continuous one (e is sampled once per period).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import KAMALI
from ftc_ros.scenario import load_scenario
from ftc_ros.systems import system_of
from ftc_ros.systems.kamali.controller import KamaliController, filter_realisation, zoh
from ftc_ros.systems.kamali.engine import run_offline

# --------------------------------------------------------------------------------------
# the fixed-step law as it was (oracle for bit identity), plain Python


def today_step(k, dt, y, ym, r, c, v):
    """The one-step kernel before elapsed-time integration, verbatim, on a KamaliController."""
    zv, zy, phi, gam, theta, offs, integ = c.zv, c.zy, c.phi, c.gam, c.theta, c.offs, c.integ
    sign_d, gamma, gamma_i, w, vo = c.sign_d, c.gamma, c.gamma_i, c.w, c.vo
    M, nf, Mr = y.shape[0], zv.shape[1], r.shape[0]
    p = 0
    for i in range(M):
        w[p] = y[i] if c.use_y else y[i] - ym[i]
        p += 1
    for q in range(nf):
        for i in range(M):
            w[p] = zv[i, q]
            p += 1
    for q in range(nf):
        for i in range(M):
            w[p] = zy[i, q]
            p += 1
    for i in range(Mr):
        w[p] = r[i]
        p += 1
    w[p] = 1.0
    P = p + 1
    adapting = k < c.adapt_until
    for ii in range(M):
        i = M - 1 - ii
        o = offs[i]
        acc = 0.0
        for cc in range(P):
            acc += theta[o + cc] * w[cc]
        for cc in range(i + 1, M):
            acc += theta[o + P + (cc - i - 1)] * vo[cc]
        e_i = y[i] - ym[i]
        if c.robust != 0:
            if c.boundary > 0.0:
                s = e_i / c.boundary
                s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
            else:
                s = 1.0 if e_i > 0.0 else (-1.0 if e_i < 0.0 else 0.0)
            acc -= gamma_i[i] * sign_d[i] * s * integ[i]
        vo[i] = acc
    for j in range(c.groups.shape[0]):
        v[j] = vo[c.groups[j]]
    if adapting:
        for i in range(M):
            e_i = y[i] - ym[i]
            g = -dt * sign_d[i] * gamma[i] * e_i
            o = offs[i]
            for cc in range(P):
                theta[o + cc] += g * w[cc]
            for cc in range(i + 1, M):
                theta[o + P + (cc - i - 1)] += g * vo[cc]
            if c.robust == 1:
                integ[i] += dt * abs(e_i)
            elif c.robust == 2:
                integ[i] += dt * e_i
    tmp = np.empty(nf)
    for i in range(M):
        for a in range(nf):
            acc = gam[a] * vo[i]
            for b in range(nf):
                acc += phi[a, b] * zv[i, b]
            tmp[a] = acc
        zv[i, :] = tmp
        yin = y[i] - ym[i] if c.x2_e else y[i]
        for a in range(nf):
            acc = gam[a] * yin
            for b in range(nf):
                acc += phi[a, b] * zy[i, b]
            tmp[a] = acc
        zy[i, :] = tmp


SHORT = ['scenario.duration=1.5', 'failures.times=[0.5, 1.0]', 'controller.freeze_time=0.75']


def closed_loop(scn, kind, steps, how, gaps=None):
    """Roles in a closed loop; the controller computed by ``how`` (plain, set_step, today).

    With ``gaps`` (an rng), the controller computes only at steps k_next = k + m,
    m in {1, 2, 3}; the plant holds the last command in between.
    """
    roles = system_of(scn).roles(scn, kind)
    ctrl = roles.controller
    rows, nxt, v = [], 0, None
    for k in range(steps):
        ref = roles.reference.step()
        x, y, y_dot = roles.plant.state()
        if k == nxt:
            if how == 'today':
                v = np.empty(len(scn.actuator_names))
                today_step(ctrl.c.k, ctrl.c.dt, y, ref[1], ref[0], ctrl.c, v)
                ctrl.c.k += 1
            else:
                if how == 'set_step':
                    ctrl.set_step(k)
                elif how == 'overwrite':          # what set_step did before: no catch-up
                    ctrl.c.k = k
                v, _ = ctrl.step(x, y, y_dot, *ref)
            nxt = k + (1 if gaps is None else int(gaps.integers(1, 4)))
        u = roles.actuators.step(v)
        assert roles.plant.step(u) == 0
        rows.append(np.concatenate([y, v, u]))
    return np.array(rows), ctrl


@pytest.fixture(scope='module')
def short_scn():
    return load_scenario(KAMALI, SHORT)


@pytest.mark.parametrize('kind', ['adaptive', 'frozen', 'fixed'])
def test_set_step_every_step_is_the_fixed_step_law_bit_for_bit(short_scn, kind):
    steps = 2200                    # through both failures and the freeze (step 1500)
    plain, c_plain = closed_loop(short_scn, kind, steps, 'plain')
    stepped, c_step = closed_loop(short_scn, kind, steps, 'set_step')
    today, c_today = closed_loop(short_scn, kind, steps, 'today')
    assert np.array_equal(plain, stepped) and np.array_equal(plain, today)
    s1, s2, s3 = c_plain.get_state(), c_step.get_state(), c_today.get_state()
    for key in ('c.zv', 'c.zy', 'c.theta', 'c.integ', 'c.w', 'c.vo'):
        assert np.array_equal(s1[key], s2[key]) and np.array_equal(s1[key], s3[key]), key
    assert s1['c.k'] == s2['c.k'] == s3['c.k'] == steps
    # and the offline engine (compiled loop, same kernel) gives the same commands
    res = run_offline(short_scn, kind=kind, duration=steps * short_scn.dt)
    assert np.array_equal(res.v, plain[:, 2:6])


@pytest.mark.parametrize('subs', [1, 5])
def test_offline_and_role_by_role_agree_bit_for_bit_with_substeps(subs):
    scn = load_scenario(KAMALI, SHORT + [f'controller.substeps={subs}'])
    assert scn.substeps == subs
    rows, _ = closed_loop(scn, 'adaptive', 1200, 'set_step')
    res = run_offline(scn, duration=1200 * scn.dt)
    assert np.array_equal(res.v, rows[:, 2:6]) and np.array_equal(res.y, rows[:, :2])
    if subs > 1:   # not vacuous: sub-stepping changes the law
        base, _ = closed_loop(load_scenario(KAMALI, SHORT), 'adaptive', 1200, 'plain')
        assert not np.array_equal(base, rows)


def test_substeps_is_validated():
    for bad in ('0', '2.5', '-3', '1001'):
        with pytest.raises(Exception, match='controller.substeps'):
            load_scenario(KAMALI, [f'controller.substeps={bad}'])
    assert load_scenario(KAMALI).substeps == 1


def test_set_step_never_goes_back(short_scn):
    role = system_of(short_scn).controller(short_scn)
    role.set_step(0)                      # the expected step: nothing happens
    assert role.k == 0
    role.step(np.zeros(3), np.ones(2), np.empty(0), np.ones(2), np.zeros(2), np.zeros(2),
              np.empty(0))
    role.set_step(4)
    assert role.k == 4
    with pytest.raises(ValueError, match='backwards'):
        role.set_step(3)
    assert role.k == 4


# --------------------------------------------------------------------------------------
# convergence to the continuous law under irregular gaps

LAM = [1.0, 2.0, 1.0]
GAMMA = [1.0, 0.5]
GI = [0.2, 0.1]
SIGN = [1.0, -1.0]
BND = 1.0           # sat(e / 1) is linear on the range of e: a smooth law
T_END = 2.0


def e_of(t):
    return np.array([0.3 + 0.2 * np.sin(2 * t), -0.2 + 0.1 * np.cos(3 * t)])


def y_of(t):
    return np.array([np.sin(t) + 0.5, 0.8 * np.cos(1.5 * t)])


def r_of(t):
    return np.array([1.0, np.cos(t)])


def synthetic(dt, subs=1, kind='adaptive', gamma=GAMMA, freeze=0.0):
    return KamaliController(2, [0, 0, 1, 1], 2, LAM, gamma, GI, SIGN, int(round(dt * 1e9)),
                            robust='abs', kind=kind, boundary=BND, substeps=subs,
                            freeze_time=freeze)


def state_of(c):
    return np.concatenate([c.theta, c.zv.ravel(), c.zy.ravel(), c.integ])


def run_gaps(dt, gaps, subs=1, overwrite=False):
    """Controller computed at steps 0, m_1, m_1 + m_2, ...; its state at the final step."""
    c = synthetic(dt, subs)
    k = 0
    for m in gaps:
        if overwrite:
            c.k = k
        else:
            c.advance_to(k)
        t = k * dt
        y = y_of(t)
        c.step(y, y - e_of(t), r_of(t))
        k += m
    if overwrite:
        c.k = k
    else:
        c.advance_to(k)
    assert abs(k * dt - T_END) < 1e-9
    return state_of(c)


def continuous_law(t_end, h=2e-3):
    """RK4 of the continuous law: eq. (37) with v_o(t) algebraic, eq. (43), filters eq. (14).

    theta_i' = -sign(d_i) Gamma_i e(t) omega_i(t), (integral)' = |e(t)|,
    x_1' = F x_1 + g v_o(t), x_2' = F x_2 + g y(t), with y, y_m, r the smooth
    functions above. The discrete law samples e, y, r at its computed steps and
    holds v_o between them (as the plant does): first order consistent with this.
    """
    c = synthetic(0.001)                       # the layout (offsets) only
    F, g = filter_realisation(LAM)
    M, nf, offs = 2, F.shape[0], c.offs
    nth = int(offs[-1])

    def rhs(t, s):
        th = s[:nth]
        zv = s[nth:nth + M * nf].reshape(M, nf)
        zy = s[nth + M * nf:nth + 2 * M * nf].reshape(M, nf)
        integ = s[nth + 2 * M * nf:]
        e, y, r = e_of(t), y_of(t), r_of(t)
        w = np.concatenate([e, zv.T.ravel(), zy.T.ravel(), r, [1.0]])
        vo = np.zeros(M)
        for i in range(M - 1, -1, -1):
            wi = np.concatenate([w, vo[i + 1:]])
            vo[i] = th[offs[i]:offs[i + 1]] @ wi - GI[i] * SIGN[i] * np.clip(e[i] / BND, -1, 1) \
                * integ[i]
        dth = np.empty(nth)
        for i in range(M):
            dth[offs[i]:offs[i + 1]] = -SIGN[i] * GAMMA[i] * e[i] * np.concatenate([w, vo[i + 1:]])
        return np.concatenate([dth, (zv @ F.T + np.outer(vo, g)).ravel(),
                               (zy @ F.T + np.outer(y, g)).ravel(), np.abs(e)])

    s = np.zeros(nth + 2 * M * nf + M)
    for j in range(int(round(t_end / h))):
        t = j * h
        k1 = rhs(t, s)
        k2 = rhs(t + h / 2, s + h / 2 * k1)
        k3 = rhs(t + h / 2, s + h / 2 * k2)
        k4 = rhs(t + h, s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def gap_pattern(dt0, seed=3):
    """Seeded random gaps m in {1, 2, 3} summing to T_END / dt0."""
    rng = np.random.default_rng(seed)
    K = int(round(T_END / dt0))
    gaps = []
    while sum(gaps) < K:
        gaps.append(int(rng.integers(1, 4)))
    gaps[-1] -= sum(gaps) - K
    return [m for m in gaps if m > 0]


@pytest.fixture(scope='module')
def reference_law():
    return continuous_law(T_END)


DT0 = 0.02


def test_catch_up_converges_to_the_continuous_law_at_first_order(reference_law):
    gaps = gap_pattern(DT0)
    assert max(gaps) == 3 and sum(m > 1 for m in gaps) > len(gaps) // 3
    errs, errs_old = [], []
    for lev in range(4):   # every gap halves: dt / 2, each gap split into two
        dt = DT0 / 2 ** lev
        g = list(np.repeat(gaps, 2 ** lev))
        errs.append(np.abs(run_gaps(dt, g) - reference_law).max())
        errs_old.append(np.abs(run_gaps(dt, g, overwrite=True) - reference_law).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 1.6) & (ratios < 2.6)), (errs, ratios)
    # without the catch-up (k overwritten) the controller's clock runs slow: no convergence
    assert errs_old[-1] > 0.5 * errs_old[0] and errs_old[-1] > 20 * errs[-1], errs_old


def test_substeps_converge_to_the_exact_in_period_integral_but_not_closer_to_the_continuous_law(
        reference_law):
    gaps = gap_pattern(DT0)
    fine = run_gaps(DT0, gaps, subs=512)
    errs = [np.abs(run_gaps(DT0, gaps, subs=S) - fine).max() for S in (1, 2, 4, 8)]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 1.6) & (ratios < 2.6)), (errs, ratios)
    # against the continuous law the sampled e and the held v_o dominate: S = 10 changes
    # the error by a few per cent at most (docs/kamali2017.md, substeps table)
    e1 = np.abs(run_gaps(DT0, gaps, subs=1) - reference_law).max()
    e10 = np.abs(run_gaps(DT0, gaps, subs=10) - reference_law).max()
    assert abs(e10 - e1) < 0.05 * e1 and e1 > 10 * errs[0]


# --------------------------------------------------------------------------------------
# large gaps, adaptation windows, state


def _prepared(kind='adaptive', freeze=0.0, steps=40, dt=5e-4):
    c = synthetic(dt, kind=kind, gamma=[250.0, 20.0], freeze=freeze)
    for k in range(steps):
        t = k * dt
        y = y_of(t)
        c.step(y, y - e_of(t), r_of(t))
    return c


def test_a_large_gap_keeps_the_update_bounded():
    c = _prepared()
    m = 1000
    th0, zv0, zy0, vo, el = (c.theta.copy(), c.zv.copy(), c.zy.copy(), c.vo.copy(),
                             c.el.copy())
    w0 = c.w.copy()
    w0[2:2 + 8] = np.concatenate([zv0.T.ravel(), zy0.T.ravel()])   # regressor at the gap start
    k0 = c.k
    c.advance_to(k0 + m - 1)              # last computed k0 - 1, next k0 - 1 + m: m - 1 extra
    assert c.k == k0 + m - 1 and np.all(np.isfinite(c.theta))
    ha = (m - 1) * c.dt
    for i in range(2):
        o0, o1 = c.offs[i], c.offs[i + 1]
        wi = np.concatenate([w0, vo[i + 1:]])
        d = np.linalg.norm(c.theta[o0:o1] - th0[o0:o1])
        bound = abs(el[i]) / np.linalg.norm(wi)
        assert d <= bound * (1 + 1e-12), (i, d, bound)
        # not vacuous: explicit Euler over the gap would move theta far beyond the bound
        assert ha * c.gamma[i] * abs(el[i]) * np.linalg.norm(wi) > 5 * bound
    # the filters advanced exactly over the gap (ZOH with v_o and y held)
    F, g = filter_realisation(LAM)
    phi, gam = zoh(F, g, (m - 1) * c.dt)
    assert np.allclose(c.zv, zv0 @ phi.T + np.outer(vo, gam), rtol=1e-10, atol=1e-12)
    assert np.allclose(c.zy, zy0 @ phi.T + np.outer(c.yl, gam), rtol=1e-10, atol=1e-12)
    # the update saturates at the bound however long the gap (explicit Euler grows like m)
    steps = []
    for m in (10, 1000, 100_000):
        c = _prepared()
        th0 = c.theta.copy()
        c.advance_to(c.k + m - 1)
        assert np.all(np.isfinite(c.theta)) and np.all(np.isfinite(c.zv))
        steps.append(np.linalg.norm(c.theta[:c.offs[1]] - th0[:c.offs[1]]))
    wi = np.concatenate([w0, vo[1:]])
    bound = abs(el[0]) / np.linalg.norm(wi)
    assert steps[0] < steps[1] < steps[2] <= bound * (1 + 1e-12) and steps[2] > 0.99 * bound


def test_frozen_and_fixed_do_not_adapt_over_a_gap():
    dt = 5e-4
    fixed = _prepared('fixed')
    th = fixed.theta.copy()
    integ = fixed.integ.copy()
    fixed.advance_to(fixed.k + 500)
    assert np.array_equal(fixed.theta, th) and np.array_equal(fixed.integ, integ)
    # frozen at step 100: a gap across the freeze adapts up to step 100 only
    a = _prepared('frozen', freeze=100 * dt)
    b = _prepared('frozen', freeze=100 * dt)
    assert a.adapt_until == 100
    a.advance_to(100)
    b.advance_to(900)
    assert np.array_equal(a.theta, b.theta) and np.array_equal(a.integ, b.integ)
    th = a.theta.copy()
    a.advance_to(700)
    assert np.array_equal(a.theta, th) and not np.array_equal(a.zv, b.zv)
    # and the adaptive law did adapt over the same gap
    c = _prepared()
    th = c.theta.copy()
    c.advance_to(900)
    assert not np.array_equal(c.theta, th)


def test_state_round_trip_carries_what_the_catch_up_needs(short_scn):
    system = system_of(short_scn)
    roles = system.roles(short_scn)
    for _ in range(300):
        ref = roles.reference.step()
        x, y, y_dot = roles.plant.state()
        v, _ = roles.controller.step(x, y, y_dot, *ref)
        assert roles.plant.step(roles.actuators.step(v)) == 0
    snap = roles.controller.get_state()
    fresh = system.controller(short_scn)
    fresh.set_state(snap)
    ref = roles.reference.step()
    x, y, y_dot = roles.plant.state()
    outs = []
    for ctrl in (roles.controller, fresh):
        ctrl.set_step(ctrl.k + 7)            # seven periods lost
        outs.append(ctrl.step(x, y, y_dot, *ref)[0])
    assert np.array_equal(outs[0], outs[1])
    assert all(np.array_equal(a, b) for a, b in zip(roles.controller.get_state().values(),
                                                     fresh.get_state().values()))


def test_catch_up_keeps_a_gappy_closed_loop_near_the_gap_free_one():
    # the plant steps every period, the controller sees only some states (m in {1, 2, 3});
    # compared with the gap-free loop at dt / 4 (close to the continuous loop)
    sets = ['scenario.dt=0.0005', 'scenario.duration=6.0', 'failures.times=[3.0, 5.0]']
    scn = load_scenario(KAMALI, sets)
    K = 12000
    fine = run_offline(scn.with_params({'scenario.dt': 0.000125})).y[::4][:K]
    dev = {}
    for how in ('set_step', 'overwrite'):
        rows, _ = closed_loop(scn, 'adaptive', K, how, gaps=np.random.default_rng(1))
        dev[how] = np.abs(rows[:, :2] - fine).max()
    assert dev['set_step'] < 0.7 * dev['overwrite'], dev
