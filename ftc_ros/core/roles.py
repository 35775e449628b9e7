"""The four roles of a scenario as objects with one per-step method each.

The ROS nodes hold one role each and call its ``step``; :func:`engine.run_block`
calls the same kernels in the same order. Inputs and outputs are float64
arrays, which travel through the node graph unchanged (CDR keeps every bit).
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

from .actuators import ActuatorLayer
from .engine import build_system, theta_norms
from .plant import linear_output


class KamaliPlantRole:
    """plant_sim: x_k, y_k; integrate one period with u_k held."""

    def __init__(self, sysm):
        self.p = sysm.plant
        self.dtab = sysm.delay_table
        self.ftab = sysm.disturbance_table
        self.state_names = [f'x{i + 1}' for i in range(self.p.n)]

    @property
    def k(self) -> int:
        """Current step."""
        return self.p.k

    def status_text(self, code: int) -> str:
        """Why the plant stopped, for a STATUS_* code."""
        from .plant import STATUS_TEXT
        return STATUS_TEXT.get(code, f'plant error {code}')

    def state(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_k, y_k, y_dot_k) -- y_dot empty for this plant."""
        y = np.empty(self.p.C.shape[0])
        linear_output(self.p.C, self.p.x, y)
        return self.p.x.copy(), y, np.empty(0)

    def step(self, u) -> int:
        """Integrate [t_k, t_k + dt] with u held; returns the plant STATUS_* code."""
        k = self.p.k
        return self.p.step(np.asarray(u, dtype=float), self.dtab.stages(k)[:, 0].copy(),
                           self.ftab.stages(k))


class KamaliReferenceRole:
    """reference_model: r_k and y_m,k (W_m(s) of eq. (12))."""

    def __init__(self, sysm):
        self.m = sysm.reference
        self.rtab = sysm.reference_table
        self.k = 0

    def step(self):
        """(r_k, y_m,k, y_m,k', empty) and advance to k + 1."""
        r = self.rtab.at_step(self.k)
        ym, ymd = self.m.step(r)
        self.k += 1
        return r, ym, ymd, np.empty(0)


class KamaliControllerRole:
    """adaptive_controller: v_k from (y_k, y_m,k, r_k) (eq. (35)-(37), (43))."""

    def __init__(self, sysm):
        self.c = sysm.controller
        self.kind = self.c.kind
        self.estimate_names = self.c.estimate_names
        self._norms = np.empty(self.c.offs.shape[0])

    @property
    def k(self) -> int:
        """Current step."""
        return self.c.k

    def step(self, x, y, y_dot, r, y_m, y_m_dot, y_m_ddot):
        """Command v_k (N) and tracking error e_k; advances filters and estimates."""
        y = np.asarray(y, dtype=float)
        y_m = np.asarray(y_m, dtype=float)
        v = self.c.step(y, y_m, np.asarray(r, dtype=float))
        return v, y - y_m

    def set_step(self, k: int) -> None:
        """Realtime: the step of the state about to be used (a step may be skipped)."""
        self.c.k = int(k)

    def estimate_norms(self) -> np.ndarray:
        """Norms of the estimate groups (after the last step)."""
        theta_norms(self.c.theta, self.c.offs, self.c.integ, self._norms)
        return self._norms.copy()

    @property
    def adapting(self) -> bool:
        """True while the estimates still adapt."""
        return self.c.k < self.c.adapt_until


def make_roles(scn, kind=None):
    """(plant, actuators, reference, controller) roles of a scenario at step 0."""
    if getattr(scn, 'system', 'kamali') == 'cooperating_arms':
        from .arms_engine import make_roles as arms_roles
        return arms_roles(scn, kind)
    sysm = build_system(scn, kind)
    act: ActuatorLayer = sysm.actuators
    return (KamaliPlantRole(sysm), act, KamaliReferenceRole(sysm), KamaliControllerRole(sysm))


def pattern_checker(scn):
    """Return a callable(modes, eff) -> (ok, message) for failure sets the injector gets."""
    if getattr(scn, 'system', 'kamali') == 'cooperating_arms':
        from .arms_engine import pattern_checker as arms_checker
        return arms_checker(scn)
    from .assumptions import kamali_pattern_check
    return lambda modes, eff: kamali_pattern_check(scn, modes, eff)


def warm_up(scn, kind=None) -> None:
    """Run one closed-loop step on throw-away roles, compiling every kernel.

    Compiled, or loaded from numba's cache, before a node starts: a realtime loop
    must not wait for the JIT.
    """
    plant, act, ref, ctrl = make_roles(scn, kind)
    x, y, y_dot = plant.state()
    r, ym, ymd, ymdd = ref.step()
    v, _ = ctrl.step(np.array(x), np.array(y), np.array(y_dot), np.array(r), np.array(ym),
                     np.array(ymd), np.array(ymdd))
    ctrl.estimate_norms()
    u = act.step(np.array(v))
    plant.step(np.array(u))
