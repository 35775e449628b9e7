"""The example system's roles: objects with one per-step method each.

The ROS nodes hold one role each and call its ``step``; :func:`.engine.run_block`
calls the same kernels (:mod:`.kernels`) in the same order on the same arrays.
Inputs and outputs are float64 arrays (CDR keeps every bit). The named inputs
and outputs of each role are those of :mod:`ftc_ros.core.system`.
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
from ftc_ros.core.signals import SignalTable
from ftc_ros.core.system import StateArrays

from .engine import ESTIMATE_NAMES
from .kernels import (STATUS_TEXT, CtrlBundle, PlantBundle, RefBundle, gain_norms,
                      linear_output, mrac_step, plant_step, reference_step)


class ExamplePlantRole(StateArrays):
    """plant_sim: x_k, y_k = C x_k; x_(k+1) = Phi x_k + Gam u_k (zero-order hold)."""

    inputs = ('u',)
    outputs = ('x', 'y', 'y_dot')
    STATE = ('x',)
    SCALARS = ('k',)

    def __init__(self, scn):
        d = scn.design
        self.x = np.asarray(scn.x0, dtype=float).copy()
        self.C = np.ascontiguousarray(scn.C)
        self.Phi = d.Phi
        self.Gam = d.Gam
        self.bound = float(scn.bound)
        self.tmp = np.empty(scn.n)
        self.state_names = scn.state_names
        self.k = 0
        #: the arrays as one kernel argument (changed in place, never replaced)
        self.bundle = PlantBundle(self.x, self.C, self.Phi, self.Gam, self.bound, self.tmp)

    def status_text(self, code: int) -> str:
        """Why the plant stopped, for a status code of :meth:`step`."""
        return STATUS_TEXT.get(code, f'plant error {code}')

    def state(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_k, y_k, y_dot_k) -- y_dot empty for this plant."""
        y = np.empty(self.C.shape[0])
        linear_output(self.C, self.x, y)
        return self.x.copy(), y, np.empty(0)

    def step(self, u) -> int:
        """Advance one period with u held; returns 0 or a plant status code."""
        st = plant_step(self.x, self.Phi, self.Gam, np.asarray(u, dtype=float), self.bound,
                        self.tmp)
        self.k += 1
        return int(st)


class ExampleReferenceRole(StateArrays):
    """reference_model: r_k and y_m,k of y_m' = -a_m y_m + a_m r (zero-order hold on r)."""

    inputs = ()
    outputs = ('r', 'y_m', 'y_m_dot', 'y_m_ddot')
    STATE = ('ym',)
    SCALARS = ('k',)

    def __init__(self, scn):
        d = scn.design
        self.a = np.asarray(scn.a_m, dtype=float).copy()
        self.phi = d.ref_phi
        self.gam = d.ref_gam
        self.ym = np.asarray(scn.y_m0, dtype=float).copy()
        self.rtab = SignalTable(scn.reference, scn.dt_ns)
        self.k = 0
        self.bundle = RefBundle(self.ym, self.a, self.phi, self.gam)

    def step(self):
        """(r_k, y_m,k, y_m,k', empty) and advance to k + 1."""
        r = self.rtab.at_step(self.k)
        ym = np.empty(self.ym.shape[0])
        ymd = np.empty(self.ym.shape[0])
        reference_step(self.ym, self.a, self.phi, self.gam, r, ym, ymd)
        self.k += 1
        return r, ym, ymd, np.empty(0)


class ExampleControllerRole(StateArrays):
    """adaptive_controller: direct MRAC (or the fixed nominal gains) from (y_k, r_k, y_m,k)."""

    inputs = ('x', 'y', 'y_dot', 'r', 'y_m', 'y_m_dot', 'y_m_ddot')
    outputs = ('v', 'e')
    STATE = ('Kx', 'Kr', 'kb')
    SCALARS = ('k',)
    estimate_names = list(ESTIMATE_NAMES)

    def __init__(self, scn, kind: Optional[str] = None):
        d = scn.design
        self.kind = kind or scn.kind
        if self.kind not in ('adaptive', 'fixed'):
            raise ValueError(f'controller.kind: expected adaptive or fixed, found {self.kind!r}')
        M = scn.M
        nominal = self.kind == 'fixed' or scn.k0 == 'nominal'
        self.Kx = d.Kx0.copy() if nominal else np.zeros((M, M))
        self.Kr = d.Kr0.copy() if nominal else np.zeros((M, M))
        self.kb = np.zeros(M)
        self.PBS = d.PBS
        self.dt = scn.dt
        self.gx = float(scn.gamma_x)
        self.gr = float(scn.gamma_r)
        self.gb = float(scn.gamma_b)
        self.adapt = self.kind == 'adaptive'
        self.groups = np.asarray(scn.groups, dtype=np.int64)
        self.vg = np.empty(M)
        self.s = np.empty(M)
        self._norms = np.empty(len(ESTIMATE_NAMES))
        self.k = 0
        self.bundle = CtrlBundle(self.Kx, self.Kr, self.kb, self.PBS, self.gx, self.gr, self.gb,
                                 self.adapt, self.groups, self.vg, self.s)

    def step(self, x, y, y_dot, r, y_m, y_m_dot, y_m_ddot):
        """Command v_k (N) and tracking error e_k = y_k - y_m,k; advances the gains."""
        y = np.asarray(y, dtype=float)
        y_m = np.asarray(y_m, dtype=float)
        v = np.empty(self.groups.shape[0])
        mrac_step(self.dt, y, y_m, np.asarray(r, dtype=float), self.Kx, self.Kr, self.kb,
                  self.PBS, self.gx, self.gr, self.gb, self.adapt, self.groups, self.vg,
                  self.s, v)
        self.k += 1
        return v, y - y_m

    def set_step(self, k: int) -> None:
        """Realtime: the step of the state about to be used (a step may be skipped)."""
        self.k = int(k)

    def estimate_norms(self) -> np.ndarray:
        """||K_x||_F, ||K_r||_F, ||k_b|| after the last step."""
        gain_norms(self.Kx, self.Kr, self.kb, self._norms)
        return self._norms.copy()

    @property
    def adapting(self) -> bool:
        """True for the adaptive law (the fixed baseline never adapts)."""
        return self.adapt
