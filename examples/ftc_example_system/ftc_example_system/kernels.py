"""The per-step kernels of the example system (compiled with ``ftc_ros.core.jit.njit``).

Each role (:mod:`.roles`) calls one of them per step; the offline block loop
(:func:`.engine.run_block`) calls the same ones in the same order, so a
lockstep graph run is bit-identical to the offline run. Plain loops, no BLAS,
no fast-math.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from ftc_ros.core.jit import njit

#: each role's arrays as one kernel argument (namedtuples: numba caches kernels taking them)
PlantBundle = namedtuple('PlantBundle', 'x C Phi Gam bound tmp')
RefBundle = namedtuple('RefBundle', 'ym a phi gam')
CtrlBundle = namedtuple('CtrlBundle', 'Kx Kr kb PBS gx gr gb adapt groups vg s')
#: the offline logs, (K, .) each
Logs = namedtuple('Logs', 'x y r ym v u est')

#: plant step status codes (0 = ok, :data:`ftc_ros.core.system.PLANT_OK`)
STATUS_NONFINITE = 1
STATUS_BOUND = 2
STATUS_TEXT = {STATUS_NONFINITE: 'plant state not finite',
               STATUS_BOUND: 'plant state beyond plant.divergence_bound'}


@njit
def linear_output(C, x, y):
    """The output y = C x."""
    for i in range(C.shape[0]):
        acc = 0.0
        for j in range(C.shape[1]):
            acc += C[i, j] * x[j]
        y[i] = acc


@njit
def plant_step(x, Phi, Gam, u, bound, tmp):
    """x_(k+1) = Phi x_k + Gam u_k (exact for u held over the period); returns a status."""
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += Phi[i, j] * x[j]
        for j in range(u.shape[0]):
            acc += Gam[i, j] * u[j]
        tmp[i] = acc
    status = 0
    for i in range(n):
        x[i] = tmp[i]
        if not np.isfinite(tmp[i]):
            status = STATUS_NONFINITE
        elif abs(tmp[i]) > bound and status == 0:
            status = STATUS_BOUND
    return status


@njit
def reference_step(ym, a, phi, gam, r, ym_out, ymdot_out):
    """Write y_m,k and y_m,k' = a (r_k - y_m,k); advance ym to step k+1 (r_k held)."""
    for i in range(ym.shape[0]):
        ym_out[i] = ym[i]
        ymdot_out[i] = a[i] * (r[i] - ym[i])
        ym[i] = phi[i] * ym[i] + gam[i] * r[i]


@njit
def mrac_step(dt, y, ym, r, Kx, Kr, kb, PBS, gx, gr, gb, adapt, groups, vg, s, v):
    """Command v_k from the gains at step k, then one Euler step of the adaptive laws.

    u_g = K_x^T y + K_r^T r + k_b (M group commands), v_j = u_g[group j];
    with s = (e^T P B_z S)^T, e = y - y_m:
    K_x -= dt Gamma_x y s^T, K_r -= dt Gamma_r r s^T, k_b -= dt gamma_b s.
    """
    M = y.shape[0]
    for i in range(M):
        acc = kb[i]
        for j in range(M):
            acc += Kx[j, i] * y[j]
        for j in range(r.shape[0]):
            acc += Kr[j, i] * r[j]
        vg[i] = acc
    for j in range(groups.shape[0]):
        v[j] = vg[groups[j]]
    if adapt:
        for i in range(M):
            acc = 0.0
            for j in range(M):
                acc += (y[j] - ym[j]) * PBS[j, i]
            s[i] = acc
        for i in range(M):
            for j in range(M):
                Kx[j, i] -= dt * gx * y[j] * s[i]
            for j in range(r.shape[0]):
                Kr[j, i] -= dt * gr * r[j] * s[i]
            kb[i] -= dt * gb * s[i]


@njit
def gain_norms(Kx, Kr, kb, out):
    """||K_x||_F, ||K_r||_F, ||k_b|| (ControllerStatus.estimate_norms)."""
    acc = 0.0
    for i in range(Kx.shape[0]):
        for j in range(Kx.shape[1]):
            acc += Kx[i, j] * Kx[i, j]
    out[0] = np.sqrt(acc)
    acc = 0.0
    for i in range(Kr.shape[0]):
        for j in range(Kr.shape[1]):
            acc += Kr[i, j] * Kr[i, j]
    out[1] = np.sqrt(acc)
    acc = 0.0
    for i in range(kb.shape[0]):
        acc += kb[i] * kb[i]
    out[2] = np.sqrt(acc)
