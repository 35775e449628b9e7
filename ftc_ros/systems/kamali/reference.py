"""Reference model W_m(s) = diag(1 / (s + a_mi)) driven by r(t) (Kamali 2017, eq. (12)).

    y_m,i' = -a_mi y_m,i + r_i

Discretised exactly for r held over each control period (zero-order hold):
y_m,k+1 = exp(-a dt) y_m,k + (1 - exp(-a dt)) / a * r_k. The per-step function
:func:`reference_step` returns y_m,k and y_m,k' and advances the state.
"""
from __future__ import annotations

import numpy as np

from ...core.jit import njit


@njit
def reference_step(ym, a, phi, gam, r, ym_out, ymdot_out):
    """Write y_m,k and its derivative; advance ym to step k+1 (r_k held)."""
    for i in range(ym.shape[0]):
        ym_out[i] = ym[i]
        ymdot_out[i] = -a[i] * ym[i] + r[i]
        ym[i] = phi[i] * ym[i] + gam[i] * r[i]


class ReferenceModel:
    """First-order reference model per output channel."""

    def __init__(self, a_m, y_m0, dt_ns: int):
        self.a = np.asarray(a_m, dtype=float).copy()
        dt = dt_ns / 1e9
        self.phi = np.exp(-self.a * dt)
        self.gam = -np.expm1(-self.a * dt) / self.a
        self.ym = np.asarray(y_m0, dtype=float).copy()
        self.M = self.a.shape[0]

    def step(self, r):
        """Per-step function: (y_m,k, y_m,k') for r_k; advances the model."""
        out = np.empty(self.M)
        dout = np.empty(self.M)
        reference_step(self.ym, self.a, self.phi, self.gam, np.asarray(r, dtype=float), out,
                       dout)
        return out, dout
