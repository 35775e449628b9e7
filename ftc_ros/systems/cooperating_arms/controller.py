"""Adaptive actuator-failure compensation for cooperating manipulators, eq. (10)-(16).

Filtered errors (eq. (10)), with x_cd the reference pose from the reference model:

    e_z = x_c - x_cd,   r_z = e_z' + Lambda e_z,   v_z = x_cd' - Lambda e_z,
    v_z' = x_cd'' - Lambda e_z'                        (e_z' = x_c' - x_cd' is measured)

Failure patterns sigma_p (p = 1 .. N_p): every set of up to n m - n_c failed
actuators, less those pruned for the geometry and the reference path
(:func:`build_pattern_set`). With E_(p) = (I - sigma_p) E and its
pseudo-inverse H_p = E_(p) (E_(p)^T E_(p))^-1 (n m x n_c; the rows of the
failed actuators are zero), the regressor of eq. (13) is
Y = [H_1 Y_z, ..., H_Np Y_z], H = [H_1, ..., H_Np]. Control law, eq. (13),
for each actuator j (rows j of Y and H):

    v_j = sum_p ( H_p[j] Y_z theta_jp - H_p[j] rho_jp - sum_l H_p[j, l] K_jpl r_zl )

Update laws, eq. (14)-(16), with E_(j) the j-th row of E (signs chosen so
that, with the matching values theta_jp* = theta_z, rho_jp* = E^T sigma tau_bar,
K_jpl* = K_0l for the true pattern p and 0 for all others, the Lyapunov
function (18) has V' = -r_z^T K_0 r_z, eq. (20)):

    theta_jp' = -Gamma_theta (H_p[j] Y_z)^T (E_(j) r_z)          (14)
    rho_jp'   = +Gamma_rho H_p[j]^T (E_(j) r_z)                  (15)
    K_jpl'    = +gamma_K H_p[j, l] r_zl (E_(j) r_z)              (16)

Derivation: the closed loop (17) is D' r_z' + C' r_z = -K_0 r_z +
sum_{j live} E_(j)^T (Y_j theta~_j - H_j rho~_j - H_j K~_j r_z), and each term
r_z^T E_(j)^T (...) of V' is cancelled by the matching update term.

Estimates advance by Euler over [t_k, t_k + dt] with the step's signals held
(first order in dt), semi-implicitly: the estimates are advanced first and
v_k uses the advanced estimates. (The explicit order -- v_k from the old
estimates -- grows a 20-30 Hz discrete-time oscillation for useful gains,
docs/cooperating_arms.md.) The estimates of
a failed actuator keep adapting ("virtually", as the paper says); the
estimates of pattern p for an actuator j that fails in p never move (their
regressor row is zero).

Elapsed time (realtime, a late or lost plant state): when the step computed
is k = k_last + m, m > 1, :func:`arms_catch_up` first advances the estimates
over the (m - 1) dt in which the plant held v_k_last, with the signals of
step k held (the newest error, which already shows the held command), by one
normalised (backward-Euler) step of eq. (14)-(16) that is bounded for any
gap; then step k runs as always. The law has no other time-integrating state.
Elapsed time comes from step counters (docs/cooperating_arms.md, "Elapsed time").

Robust modifications (``controller.modification``; docs/cooperating_arms.md,
"Robust modifications") act on theta, rho and K alike: ``sigma`` / ``e_mod``
(leak sigma Gamma Theta / nu |r_z| Gamma Theta, integrated exactly over the
step), ``projection`` (theta_j, rho_j, K_j each scaled back onto its ball) and
``dead_zone`` (no adaptation while |r_z| <= e0). They travel in the gain vector
g_k (layout ``GK_*``), which every caller already passes; with ``none`` g_k is
the 3 gains of eq. (16) and the kernels run the law above bit for bit.

Baseline (``computed_torque``): failure-unaware computed-torque control with
the true model and the same gains, the torque distributed over all n m
actuators by the pseudo-inverse of E^T:

    tau = E (E^T E)^-1 (D' (x_cd'' - Lambda e_z') + C' v_z + g' - K_0 r_z)
        = H_healthy (Y_z theta_z - K_0 r_z)
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ...core.actuators import FAILED_MODES, LOSS_OF_EFFECTIVENESS, MODE_NAMES
from ...core.jit import njit
from ...core.modifications import MOD_NONE, resolve_modification
from .manipulators import STATUS_OK, STATUS_TEXT, ArmsModel, arms_kinematics, inv3, \
    task_regressor

KIND_ADAPTIVE, KIND_COMPUTED_TORQUE = 0, 1
KIND_NAMES = {'adaptive': KIND_ADAPTIVE, 'computed_torque': KIND_COMPUTED_TORQUE}

#: layout of the law vector g_k: the gains gamma_K of eq. (16) (3), then, with a
#: modification only, [code, sigma or nu, e0, bounds (3 N: theta_j, rho_j, K_j)]; every
#: kernel that takes g_k so receives the modification (:class:`ArmsController`)
GK_MOD, GK_RATE, GK_E0, GK_BOUNDS = 3, 4, 5, 6


@njit
def _errors(x, ym, ymd, ymdd, lam, e, ed, r, vz, dvz):
    """e_z, e_z', r_z, v_z, v_z' of eq. (10)."""
    for a in range(3):
        e[a] = x[a] - ym[a]
        ed[a] = x[3 + a] - ymd[a]
        r[a] = ed[a] + lam[a] * e[a]
        vz[a] = ymd[a] - lam[a] * e[a]
        dvz[a] = ymdd[a] - lam[a] * ed[a]


@njit
def _task_terms(x, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam, r, E, Yz):
    """What both control laws start from: r_z (eq. (10)), E and Y_z at the pose x.

    Writes r (3), E (nm, 3), Yz (3, n_theta); returns the kinematics' STATUS_* code
    (E and Yz are not written when it is not ok).
    """
    m = lengths.shape[0]
    n = lengths.shape[1]
    e = np.empty(3)
    ed = np.empty(3)
    vz = np.empty(3)
    dvz = np.empty(3)
    _errors(x, ym, ymd, ymdd, lam, e, ed, r, vz, dvz)
    q = np.empty((m, n))
    dq = np.empty((m, n))
    th = np.empty((m, n))
    dth = np.empty((m, n))
    Ed = np.empty((m * n, 3))
    st = arms_kinematics(x[0:3], x[3:6], geo, lengths, sing_tol, q, dq, th, dth, E, Ed)
    if st == STATUS_OK:
        task_regressor(vz, dvz, th, dth, E, Ed, lengths, gravity, Yz)
    return st


@njit
def pattern_pinv(E, live, Hp):
    """H_p = E_(p) (E_(p)^T E_(p))^-1 for every pattern (live: (Np, nm) 0/1 masks).

    Hp: (Np, nm, 3). Returns the smallest |det(E_(p)^T E_(p))| met (0 when singular).
    """
    Np = live.shape[0]
    N = E.shape[0]
    G = np.empty((3, 3))
    Gi = np.empty((3, 3))
    dmin = np.inf
    for p in range(Np):
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for j in range(N):
                    if live[p, j] != 0.0:
                        acc += E[j, a] * E[j, b]
                G[a, b] = acc
        det = inv3(G, Gi)
        if abs(det) < dmin:
            dmin = abs(det)
        if det == 0.0:
            for j in range(N):
                for a in range(3):
                    Hp[p, j, a] = 0.0
            continue
        for j in range(N):
            for a in range(3):
                if live[p, j] != 0.0:
                    Hp[p, j, a] = E[j, 0] * Gi[0, a] + E[j, 1] * Gi[1, a] + E[j, 2] * Gi[2, a]
                else:
                    Hp[p, j, a] = 0.0
    return dmin


@njit
def _leak_factors(x):
    """(exp(-x), (1 - exp(-x)) / x) for x >= 0: the exact step of z' = -a z + b over h, x = a h."""
    if x <= 0.0:
        return 1.0, 1.0
    return math.exp(-x), -math.expm1(-x) / x


@njit
def _mod_setup(h, r, g_theta, g_rho, g_k, dth, fth, d3, f3):
    """Whether the modification g_k[GK_MOD] lets the estimates move over h; the leak factors.

    ||r_z|| decides the dead zone and scales the e-modification's leak. Writes
    dth, fth (n_theta) and d3, f3 ((2, 3): rho, K) with :func:`_leak_factors` of
    a Gamma h, a = sigma (sigma), nu ||r_z|| (e_mod) or 0 (projection, dead zone).
    """
    mod = int(g_k[GK_MOD])
    rn = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if mod == 4 and rn <= g_k[GK_E0]:
        return False
    a = 0.0
    if mod == 1:
        a = g_k[GK_RATE]
    elif mod == 2:
        a = g_k[GK_RATE] * rn
    for c in range(g_theta.shape[0]):
        dth[c], fth[c] = _leak_factors(a * g_theta[c] * h)
    for b in range(3):
        d3[0, b], f3[0, b] = _leak_factors(a * g_rho[b] * h)
        d3[1, b], f3[1, b] = _leak_factors(a * g_k[b] * h)
    return True


@njit
def _mod_update(gs, j, live, Hp, Yz, r, theta, rho, kh, g_theta, g_rho, g_k, dth, fth, d3, f3,
                z):
    """Eq. (14)-(16) for actuator j, every live pattern, leak factors of :func:`_mod_setup`.

    gs = h E_(j) r_z: Theta <- d Theta + f (the unmodified increment over h)
    component-wise (d = f = 1 without a leak: the plain increment, exactly).
    """
    nt = theta.shape[2]
    for p in range(live.shape[0]):
        if live[p, j] == 0.0:
            continue
        h0 = Hp[p, j, 0]
        h1 = Hp[p, j, 1]
        h2 = Hp[p, j, 2]
        th_jp = theta[j, p]
        rh = rho[j, p]
        kk = kh[j, p]
        for c in range(nt):
            z[c] = h0 * Yz[0, c] + h1 * Yz[1, c] + h2 * Yz[2, c]
        for c in range(nt):
            th_jp[c] = dth[c] * th_jp[c] - fth[c] * (gs * g_theta[c] * z[c])   # eq. (14)
        rh[0] = d3[0, 0] * rh[0] + f3[0, 0] * (gs * g_rho[0] * h0)          # eq. (15)
        rh[1] = d3[0, 1] * rh[1] + f3[0, 1] * (gs * g_rho[1] * h1)
        rh[2] = d3[0, 2] * rh[2] + f3[0, 2] * (gs * g_rho[2] * h2)
        kk[0] = d3[1, 0] * kk[0] + f3[1, 0] * (gs * g_k[0] * h0 * r[0])     # eq. (16)
        kk[1] = d3[1, 1] * kk[1] + f3[1, 1] * (gs * g_k[1] * h1 * r[1])
        kk[2] = d3[1, 2] * kk[2] + f3[1, 2] * (gs * g_k[2] * h2 * r[2])


@njit
def _scale_onto(a, bound):
    """Scale the 2-D array a (one estimate group) back onto the ball |a| <= bound."""
    acc = 0.0
    for p in range(a.shape[0]):
        for c in range(a.shape[1]):
            acc += a[p, c] * a[p, c]
    nrm = np.sqrt(acc)
    if nrm > bound:
        s = bound / nrm
        for p in range(a.shape[0]):
            for c in range(a.shape[1]):
                a[p, c] *= s


@njit
def _mod_project(j, theta, rho, kh, g_k):
    """Projection: the groups theta_j, rho_j, K_j (over every pattern) onto their balls."""
    N = theta.shape[0]
    _scale_onto(theta[j], g_k[GK_BOUNDS + j])
    _scale_onto(rho[j], g_k[GK_BOUNDS + N + j])
    _scale_onto(kh[j], g_k[GK_BOUNDS + 2 * N + j])


@njit
def _arms_modified_law(dt, r, E, Yz, Hp, live, theta, rho, kh, g_theta, g_rho, g_k, adapting,
                       v):
    """The rest of :func:`arms_adaptive_step` under a robust modification (g_k longer than 3).

    Same semi-implicit order: for each actuator j the estimates advance first
    (leaked, or frozen in the dead zone), are projected (projection), then v_j
    uses them.
    """
    N = E.shape[0]
    Np = live.shape[0]
    nt = theta.shape[2]
    z = np.empty(nt)
    dth = np.empty(nt)
    fth = np.empty(nt)
    d3 = np.empty((2, 3))
    f3 = np.empty((2, 3))
    upd = adapting
    if upd:
        upd = _mod_setup(dt, r, g_theta, g_rho, g_k, dth, fth, d3, f3)
    proj = int(g_k[GK_MOD]) == 3
    for j in range(N):
        if upd:
            s_j = E[j, 0] * r[0] + E[j, 1] * r[1] + E[j, 2] * r[2]      # E_(j) r_z
            _mod_update(dt * s_j, j, live, Hp, Yz, r, theta, rho, kh, g_theta, g_rho, g_k,
                        dth, fth, d3, f3, z)
            if proj:
                _mod_project(j, theta, rho, kh, g_k)
        acc = 0.0
        for p in range(Np):
            if live[p, j] == 0.0:
                continue
            h0 = Hp[p, j, 0]
            h1 = Hp[p, j, 1]
            h2 = Hp[p, j, 2]
            th_jp = theta[j, p]
            rh = rho[j, p]
            kk = kh[j, p]
            yth = 0.0
            for c in range(nt):
                yth += (h0 * Yz[0, c] + h1 * Yz[1, c] + h2 * Yz[2, c]) * th_jp[c]
            acc += (yth - (h0 * rh[0] + h1 * rh[1] + h2 * rh[2])
                    - (h0 * kk[0] * r[0] + h1 * kk[1] * r[1] + h2 * kk[2] * r[2]))
        v[j] = acc


@njit
def arms_adaptive_step(dt, x, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam, live,
                       theta, rho, kh, g_theta, g_rho, g_k, adapting, v):
    """One control step of eq. (10), (13)-(16). Writes v (n m); advances the estimates.

    x = (x_c, x_c'); ym, ymd, ymdd = x_cd, x_cd', x_cd''; live: (Np, nm) masks
    1 - sigma_p; theta (nm, Np, n_theta), rho (nm, Np, 3), kh (nm, Np, 3).
    g_k: the gains of eq. (16), followed by the robust modification when
    there is one (``GK_*``; :func:`_arms_modified_law`).
    Returns a STATUS_* code of the kinematics (v = 0 when it is not ok).
    """
    N = lengths.shape[0] * lengths.shape[1]
    Np = live.shape[0]
    nt = theta.shape[2]
    r = np.empty(3)
    E = np.empty((N, 3))
    Yz = np.empty((3, nt))
    st = _task_terms(x, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam, r, E, Yz)
    if st != STATUS_OK:
        for j in range(N):
            v[j] = 0.0
        return st
    Hp = np.empty((Np, N, 3))
    pattern_pinv(E, live, Hp)
    if g_k.shape[0] > 3:
        # a robust modification (docs/cooperating_arms.md, "Robust modifications")
        _arms_modified_law(dt, r, E, Yz, Hp, live, theta, rho, kh, g_theta, g_rho, g_k,
                           adapting, v)
        return STATUS_OK
    z = np.empty(nt)
    for j in range(N):
        s_j = E[j, 0] * r[0] + E[j, 1] * r[1] + E[j, 2] * r[2]      # E_(j) r_z
        acc = 0.0
        for p in range(Np):
            if live[p, j] == 0.0:
                continue
            h0 = Hp[p, j, 0]
            h1 = Hp[p, j, 1]
            h2 = Hp[p, j, 2]
            th_jp = theta[j, p]
            rh = rho[j, p]
            kk = kh[j, p]
            for c in range(nt):
                z[c] = h0 * Yz[0, c] + h1 * Yz[1, c] + h2 * Yz[2, c]   # (H_p[j] Y_z)_c
            if adapting:
                # semi-implicit Euler: the estimates advance first (signals of t_k held),
                # the command uses the advanced estimates
                gs = dt * s_j
                for c in range(nt):
                    th_jp[c] -= gs * g_theta[c] * z[c]                  # eq. (14)
                rh[0] += gs * g_rho[0] * h0                            # eq. (15)
                rh[1] += gs * g_rho[1] * h1
                rh[2] += gs * g_rho[2] * h2
                kk[0] += gs * g_k[0] * h0 * r[0]                        # eq. (16)
                kk[1] += gs * g_k[1] * h1 * r[1]
                kk[2] += gs * g_k[2] * h2 * r[2]
            yth = 0.0
            for c in range(nt):
                yth += z[c] * th_jp[c]
            acc += (yth - (h0 * rh[0] + h1 * rh[1] + h2 * rh[2])
                    - (h0 * kk[0] * r[0] + h1 * kk[1] * r[1] + h2 * kk[2] * r[2]))
        v[j] = acc
    return STATUS_OK


@njit
def arms_catch_up(h, x, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam, k0, live,
                  theta, rho, kh, g_theta, g_rho, g_k):
    """Advance the estimates over h seconds in which no step was computed (a late or lost state).

    The plant held the last command meanwhile. The signals passed (x, ym, ymd,
    ymdd of the step about to be computed, from which r_z, E, Y_z, H_p follow)
    are held over h (rectangle rule at the end of the gap). With
    phi_j the regressor of actuator j (v_j = phi_j^T Theta_j, Theta_j = all
    theta_jp, rho_jp, K_jp), eq. (14)-(16) read Theta_j' = -Gamma phi_j s_j,
    s_j = E_(j) r_z. One backward-Euler step of that law for the quasi-static
    closed loop of eq. (17)/(20), K_0 r_z = sum_j E_(j)^T delta v_j:

        q_j = phi_j^T Gamma phi_j = sum_p ( |Gamma_theta^1/2 H_p[j] Y_z|^2
              + sum_l (Gamma_rho,l + gamma_K,l r_zl^2) H_p[j, l]^2 )
        S   = sum_j q_j E_(j)^T E_(j)                          (3 x 3)
        r'  = (K_0 + h S)^-1 K_0 r_z                          (the error after the update)

    then eq. (14)-(16) over h with E_(j) r' in place of E_(j) r_z. First order
    consistent (r' = r_z + O(h)) and bounded for any h: the task force the step
    adds, E^T delta v, has |K_0^-1/2 E^T delta v| <= |K_0^1/2 r_z|, and
    |delta Theta_j| <= |Gamma phi_j| |E_(j) S^+ K_0^1/2| |K_0^1/2 r_z|
    (docs/cooperating_arms.md, "Elapsed time"). A robust modification in g_k
    acts over the gap: the dead zone on the held r_z, the leak integrated
    exactly around the normalised step, projection at the end. Returns a STATUS_* code of the
    kinematics at the held pose (nothing moves when it is not ok or h <= 0).
    """
    if not h > 0.0:
        return STATUS_OK
    N = lengths.shape[0] * lengths.shape[1]
    Np = live.shape[0]
    nt = theta.shape[2]
    r = np.empty(3)
    E = np.empty((N, 3))
    Yz = np.empty((3, nt))
    st = _task_terms(x, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam, r, E, Yz)
    if st != STATUS_OK:
        return st
    Hp = np.empty((Np, N, 3))
    pattern_pinv(E, live, Hp)
    # q_j = phi_j^T Gamma phi_j over every pattern and every estimate kind of actuator j
    q = np.zeros(N)
    for j in range(N):
        acc = 0.0
        for p in range(Np):
            if live[p, j] == 0.0:
                continue
            for c in range(nt):
                zc = Hp[p, j, 0] * Yz[0, c] + Hp[p, j, 1] * Yz[1, c] + Hp[p, j, 2] * Yz[2, c]
                acc += g_theta[c] * zc * zc
            for a in range(3):
                acc += (g_rho[a] + g_k[a] * r[a] * r[a]) * Hp[p, j, a] * Hp[p, j, a]
        q[j] = acc
    # r' = (K_0 + h S)^-1 K_0 r_z, S = E^T diag(q) E
    A = np.empty((3, 3))
    Ai = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for j in range(N):
                acc += q[j] * E[j, a] * E[j, b]
            A[a, b] = h * acc
        A[a, a] += k0[a]
    if inv3(A, Ai) == 0.0:
        return st
    rp = np.empty(3)
    for a in range(3):
        rp[a] = Ai[a, 0] * k0[0] * r[0] + Ai[a, 1] * k0[1] * r[1] + Ai[a, 2] * k0[2] * r[2]
    z = np.empty(nt)
    if g_k.shape[0] > 3:
        # robust modification: dead zone on the held r_z, the leak exactly over h around
        # the normalised step, projection at the end of the gap
        dth = np.empty(nt)
        fth = np.empty(nt)
        d3 = np.empty((2, 3))
        f3 = np.empty((2, 3))
        if _mod_setup(h, r, g_theta, g_rho, g_k, dth, fth, d3, f3):
            for j in range(N):
                gs = h * (E[j, 0] * rp[0] + E[j, 1] * rp[1] + E[j, 2] * rp[2])
                _mod_update(gs, j, live, Hp, Yz, r, theta, rho, kh, g_theta, g_rho, g_k,
                            dth, fth, d3, f3, z)
                if int(g_k[GK_MOD]) == 3:
                    _mod_project(j, theta, rho, kh, g_k)
        return st
    for j in range(N):
        gs = h * (E[j, 0] * rp[0] + E[j, 1] * rp[1] + E[j, 2] * rp[2])     # h E_(j) r'
        for p in range(Np):
            if live[p, j] == 0.0:
                continue
            h0 = Hp[p, j, 0]
            h1 = Hp[p, j, 1]
            h2 = Hp[p, j, 2]
            th_jp = theta[j, p]
            rh = rho[j, p]
            kk = kh[j, p]
            for c in range(nt):
                z[c] = h0 * Yz[0, c] + h1 * Yz[1, c] + h2 * Yz[2, c]
            for c in range(nt):
                th_jp[c] -= gs * g_theta[c] * z[c]                  # eq. (14)
            rh[0] += gs * g_rho[0] * h0                            # eq. (15)
            rh[1] += gs * g_rho[1] * h1
            rh[2] += gs * g_rho[2] * h2
            kk[0] += gs * g_k[0] * h0 * r[0]                        # eq. (16)
            kk[1] += gs * g_k[1] * h1 * r[1]
            kk[2] += gs * g_k[2] * h2 * r[2]
    return st


@njit
def arms_computed_torque_step(x, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam, k0,
                              theta_true, v):
    """Failure-unaware computed torque with the true model: v = H_healthy (Y_z theta - K_0 r_z)."""
    N = lengths.shape[0] * lengths.shape[1]
    nt = theta_true.shape[0]
    r = np.empty(3)
    E = np.empty((N, 3))
    Yz = np.empty((3, nt))
    st = _task_terms(x, ym, ymd, ymdd, geo, lengths, gravity, sing_tol, lam, r, E, Yz)
    if st != STATUS_OK:
        for j in range(N):
            v[j] = 0.0
        return st
    f = np.empty(3)
    for a in range(3):
        acc = -k0[a] * r[a]
        for c in range(nt):
            acc += Yz[a, c] * theta_true[c]
        f[a] = acc
    live = np.ones((1, N))
    Hp = np.empty((1, N, 3))
    pattern_pinv(E, live, Hp)
    for j in range(N):
        v[j] = Hp[0, j, 0] * f[0] + Hp[0, j, 1] * f[1] + Hp[0, j, 2] * f[2]
    return STATUS_OK


@njit
def arms_estimate_norms(theta, rho, kh, out):
    """||theta_j||, ||rho_j||, ||K_j|| per actuator j (out: 3 N, in that order)."""
    N = theta.shape[0]
    for j in range(N):
        a = 0.0
        for p in range(theta.shape[1]):
            for c in range(theta.shape[2]):
                a += theta[j, p, c] * theta[j, p, c]
        out[j] = np.sqrt(a)
        b = 0.0
        c2 = 0.0
        for p in range(rho.shape[1]):
            for c in range(3):
                b += rho[j, p, c] * rho[j, p, c]
                c2 += kh[j, p, c] * kh[j, p, c]
        out[N + j] = np.sqrt(b)
        out[2 * N + j] = np.sqrt(c2)


# --------------------------------------------------------------------------- pattern set

def failure_label(names: Sequence[str], failed: Sequence[int]) -> str:
    """'no failure' or 'arm1_joint3 + arm2_joint2'."""
    return ' + '.join(names[j] for j in failed) if len(failed) else 'no failure'


@dataclass
class PrunedPattern:
    """A failure pattern left out of the controller's set, and why."""

    failed: Tuple[int, ...]
    label: str
    ratio: float          # min over the path of s_min / s_max of E^T (I - sigma)
    t: float              # where the minimum was met (s)


@dataclass
class PatternSet:
    """The failure patterns the adaptive law carries (index 0: no failure)."""

    names: List[str]
    n_c: int
    max_failures: int
    threshold: float
    failed: List[Tuple[int, ...]]
    ratios: np.ndarray                         # min conditioning ratio of each kept pattern
    pruned: List[PrunedPattern] = field(default_factory=list)
    samples: int = 0

    @property
    def N(self) -> int:
        """Number of patterns kept."""
        return len(self.failed)

    @property
    def live(self) -> np.ndarray:
        """(N_p, n m) masks 1 - sigma_p."""
        out = np.ones((len(self.failed), len(self.names)))
        for p, f in enumerate(self.failed):
            out[p, list(f)] = 0.0
        return out

    @property
    def labels(self) -> List[str]:
        """Readable pattern labels."""
        return [failure_label(self.names, f) for f in self.failed]

    def index_of(self, failed: Sequence[int]) -> int:
        """Index of the pattern with exactly these failed actuators, -1 if not in the set."""
        key = tuple(sorted(int(j) for j in failed))
        try:
            return self.failed.index(key)
        except ValueError:
            return -1

    def allowed(self, modes: Sequence[int]) -> Tuple[bool, str]:
        """Whether the adaptive law covers the failure set given by actuator modes.

        Actuators in a failed mode (stuck, lock, float, hard-over) count as
        failed; loss of effectiveness keeps an actuator live (outside the
        paper's failure model, so noted in the message).
        """
        failed = tuple(j for j, md in enumerate(modes) if int(md) in FAILED_MODES)
        label = failure_label(self.names, failed)
        live = len(self.names) - len(failed)
        if live < self.n_c:
            return False, (f'pattern [{label}] leaves {live} working actuators, fewer than '
                           f'n_c = {self.n_c}')
        if len(failed) > self.max_failures:
            return False, (f'pattern [{label}] has {len(failed)} failures, more than the '
                           f'{self.max_failures} the controller carries')
        for pp in self.pruned:
            if pp.failed == failed:
                return False, (f'pattern [{label}] was pruned: E^T (I - sigma) is near rank '
                               f'loss on the path (s_min/s_max = {pp.ratio:.3g} at t = '
                               f'{pp.t:.3f} s, threshold {self.threshold:g})')
        if self.index_of(failed) < 0:
            return False, f"pattern [{label}] is not in the controller's pattern set"
        notes = []
        loe = [self.names[j] for j, md in enumerate(modes) if int(md) == LOSS_OF_EFFECTIVENESS]
        if loe:
            notes.append(f'loss of effectiveness on {", ".join(loe)} is outside the paper\'s '
                         f'failure model')
        msg = f"pattern [{label}] is in the controller's set"
        return True, msg + ('; ' + '; '.join(notes) if notes else '')

    def text(self) -> str:
        """Summary: kept and pruned patterns."""
        total = self.N + len(self.pruned)
        lines = [f'{self.N} of {total} failure patterns kept (up to {self.max_failures} '
                 f'failures; pruned where s_min/s_max of E^T (I - sigma) < {self.threshold:g} '
                 f'on {self.samples} path samples)']
        for pp in self.pruned:
            lines.append(f'  pruned [{pp.label}]: s_min/s_max = {pp.ratio:.3g} at t = '
                         f'{pp.t:.3f} s')
        return '\n'.join(lines)


def candidate_patterns(N: int, max_failures: int):
    """Every failed set of size 0 .. max_failures, smallest first."""
    for k in range(max_failures + 1):
        yield from itertools.combinations(range(N), k)


@njit
def _path_E(poses, geo, lengths, sing_tol, out, status):
    """E at every sampled pose (zero velocity); status[s] the kinematics code of sample s."""
    m = lengths.shape[0]
    n = lengths.shape[1]
    q = np.empty((m, n))
    dq = np.empty((m, n))
    th = np.empty((m, n))
    dth = np.empty((m, n))
    Ed = np.empty((m * n, 3))
    zero = np.zeros(3)
    for s in range(poses.shape[0]):
        status[s] = arms_kinematics(poses[s], zero, geo, lengths, sing_tol, q, dq, th, dth,
                                    out[s], Ed)


def path_jacobians(model: ArmsModel, t: np.ndarray, poses: np.ndarray):
    """(E (K, nm, 3) at the sampled poses, [(t, status text) where the kinematics fail])."""
    poses = np.ascontiguousarray(poses, dtype=float)
    out = np.zeros((poses.shape[0], model.N, 3))
    status = np.zeros(poses.shape[0], dtype=np.int64)
    _path_E(poses, model.geo, model.lengths, model.sing_tol, out, status)
    bad = [(float(t[s]), STATUS_TEXT[int(status[s])]) for s in np.flatnonzero(status)]
    out[status != 0] = 0.0
    return out, bad


def build_pattern_set(model: ArmsModel, names: Sequence[str], t: np.ndarray,
                      poses: np.ndarray, max_failures: int, threshold: float) -> PatternSet:
    """Patterns of up to max_failures failures, pruned along the sampled path.

    A pattern is dropped when, at some sample, s_min / s_max of E^T (I - sigma)
    (n_c x n m) falls below ``threshold``: there the pseudo-inverse H_p blows
    up (rank loss) and the paper's assumption that every pattern keeps
    E^T (I - sigma) full row rank fails.
    """
    Es, _ = path_jacobians(model, t, poses)
    N = model.N
    kept = []
    ratios = []
    pruned = []
    for f in candidate_patterns(N, max_failures):
        live = [j for j in range(N) if j not in f]
        if len(live) < 3:
            continue
        sv = np.linalg.svd(Es[:, live, :], compute_uv=False)
        with np.errstate(divide='ignore', invalid='ignore'):
            rat = np.where(sv[:, 0] > 0, sv[:, -1] / sv[:, 0], 0.0)
        i = int(np.argmin(rat))
        if rat[i] < threshold:
            pruned.append(PrunedPattern(tuple(f), failure_label(names, f), float(rat[i]),
                                        float(t[i])))
        else:
            kept.append(tuple(f))
            ratios.append(float(rat[i]))
    return PatternSet(list(names), 3, int(max_failures), float(threshold), kept,
                      np.asarray(ratios), pruned, int(poses.shape[0]))


# --------------------------------------------------------------------------- controller

class ArmsController:
    """Estimates and gains of eq. (13)-(16) (or the computed-torque baseline).

    :meth:`step` is the per-step function; :meth:`pattern_allowed` is what the
    failure injector asks before applying a failure.
    """

    def __init__(self, model: ArmsModel, patterns: PatternSet, lam, k0, gamma_theta, gamma_rho,
                 gamma_k, dt_ns: int, kind: str = 'adaptive', theta0: Optional[np.ndarray] = None,
                 adapt: bool = True, modification: str = 'none', sigma: Optional[float] = None,
                 e_mod_nu: Optional[float] = None, projection_bounds=None,
                 dead_zone: Optional[float] = None):
        self.model = model
        self.patterns = patterns
        self.kind = kind
        self.kind_id = KIND_NAMES[kind]
        self.dt_ns = int(dt_ns)
        self.dt = self.dt_ns / 1e9
        self.lam = np.asarray(lam, float).copy()
        self.k0 = np.asarray(k0, float).copy()
        nt = model.n_theta
        self.g_theta = np.broadcast_to(np.asarray(gamma_theta, float), (nt,)).copy()
        self.g_rho = np.broadcast_to(np.asarray(gamma_rho, float), (3,)).copy()
        self.g_k = np.broadcast_to(np.asarray(gamma_k, float), (3,)).copy()
        self._set_modification(modification, sigma, e_mod_nu, projection_bounds, dead_zone)
        self.live = np.ascontiguousarray(patterns.live)
        N, Np = model.N, patterns.N
        self.theta = np.zeros((N, Np, nt))
        self.rho = np.zeros((N, Np, 3))
        self.kh = np.zeros((N, Np, 3))
        # matching values of the healthy pattern (index 0): theta_z, rho = 0, K = K_0
        self.theta[:, 0, :] = model.theta if theta0 is None else np.asarray(theta0, float)
        self.kh[:, 0, :] = self.k0
        self.theta_true = model.theta.copy()
        self.adapt = bool(adapt)
        self.k = 0
        self.status = STATUS_OK
        # realtime gaps: periods elapsed since the last computed step beyond its own dt,
        # caught up at the next step (:meth:`advance_to`); step of the last computed step
        # (-1: none yet)
        self.pending = 0
        self.k_last = -1

    def _set_modification(self, modification, sigma, e_mod_nu, projection_bounds,
                          dead_zone) -> None:
        """Check the robust modification and append it to g_k (layout GK_*).

        ``none`` leaves g_k the 3 gains of eq. (16): the paper's law bit for bit.
        """
        m = resolve_modification(modification, sigma, e_mod_nu, projection_bounds, dead_zone,
                                 self.estimate_names)
        self.modification = m.name
        if m.code == MOD_NONE:
            return
        self.g_k = np.concatenate([self.g_k, [float(m.code), m.rate, m.e0], m.bounds])

    @property
    def N(self) -> int:
        """Number of actuators."""
        return self.model.N

    @property
    def estimate_names(self) -> List[str]:
        """Names of the estimate norms (ControllerStatus.estimate_norms)."""
        names = self.patterns.names
        return ([f'theta_{a}' for a in names] + [f'rho_{a}' for a in names]
                + [f'k_{a}' for a in names])

    def estimate_norms(self) -> np.ndarray:
        """||theta_j||, ||rho_j||, ||K_j|| per actuator."""
        out = np.empty(3 * self.N)
        arms_estimate_norms(self.theta, self.rho, self.kh, out)
        return out

    @property
    def state_size(self) -> int:
        """Number of adaptive states."""
        return self.theta.size + self.rho.size + self.kh.size

    def pattern_allowed(self, modes) -> Tuple[bool, str]:
        """(allowed, message) for the failure set the actuator modes describe."""
        if self.kind_id == KIND_COMPUTED_TORQUE:
            return True, 'computed-torque baseline: failure-unaware, every pattern accepted'
        return self.patterns.allowed(modes)

    def step(self, x, ym, ymd, ymdd, v: Optional[np.ndarray] = None) -> np.ndarray:
        """Per-step function: command v_k (n m) from x_k = (x_c, x_c') and the reference."""
        if v is None:
            v = np.empty(self.N)
        md = self.model
        x = np.asarray(x, dtype=float)
        ym = np.asarray(ym, dtype=float)
        ymd = np.asarray(ymd, dtype=float)
        ymdd = np.asarray(ymdd, dtype=float)
        if self.kind_id == KIND_ADAPTIVE:
            if self.pending > 0:
                # the periods the plant held the last command: estimates first, with the
                # signals of this step (:func:`arms_catch_up`)
                if self.adapt:
                    arms_catch_up((self.pending * self.dt_ns) / 1e9, x, ym, ymd, ymdd, md.geo,
                                  md.lengths, md.gravity, md.sing_tol, self.lam, self.k0,
                                  self.live, self.theta, self.rho, self.kh, self.g_theta,
                                  self.g_rho, self.g_k)
                self.pending = 0
            self.status = arms_adaptive_step(
                self.dt, x, ym, ymd, ymdd, md.geo, md.lengths, md.gravity, md.sing_tol,
                self.lam, self.live, self.theta, self.rho, self.kh, self.g_theta, self.g_rho,
                self.g_k, self.adapt, v)
        else:
            self.pending = 0
            self.status = arms_computed_torque_step(
                x, ym, ymd, ymdd, md.geo, md.lengths, md.gravity, md.sing_tol, self.lam,
                self.k0, self.theta_true, v)
        self.k_last = self.k
        self.k += 1
        return v

    def advance_to(self, k: int) -> int:
        """Make k the next step to compute, accounting for the periods k - self.k skipped.

        Elapsed time from step counters only. The last computed step advanced
        the estimates over its own dt; over the other (k - self.k) dt the plant
        held its command. Those periods are added to :attr:`pending`, and the
        next :meth:`step` first advances the estimates over pending * dt by the
        normalised step of :func:`arms_catch_up`, with that step's signals
        held, then computes as always. Before the first computed step nothing
        is caught up (the controller was not running). k == self.k does nothing
        (calling it every step is the fixed-step law bit for bit); k < self.k
        raises ValueError (a controller never goes backwards). Returns the
        periods skipped.
        """
        k = int(k)
        if k < self.k:
            raise ValueError(f'controller: asked for step {k}, but steps up to {self.k - 1} '
                             f'are already computed (a controller does not go backwards)')
        n = k - self.k
        if n > 0:
            if self.k_last >= 0:
                self.pending += n
            self.k = k
        return n


def mode_label(names: Sequence[str], modes: Sequence[int]) -> str:
    """'no failure' or 'arm2_joint2 float'."""
    parts = [f'{names[j]} {MODE_NAMES[int(md)]}' for j, md in enumerate(modes) if int(md) != 0]
    return ', '.join(parts) if parts else 'no failure'
