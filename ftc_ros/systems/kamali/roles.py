"""The Kamali 2017 roles as objects with one per-step method each.

The ROS nodes hold one role each and call its ``step``; :func:`engine.run_block`
calls the same kernels in the same order. Inputs and outputs are float64
arrays, which travel through the node graph unchanged (CDR keeps every bit).
Named inputs and outputs: :mod:`ftc_ros.core.system`.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

from ...core.signals import SignalTable
from ...core.system import StateArrays
from .plant import STATUS_TEXT, delay_vector, disturbance_vector, linear_output, make_plant
from .reference import ReferenceModel


class KamaliPlantRole(StateArrays):
    """plant_sim: x_k, y_k; integrate one period with u_k held (eq. (1), (5))."""

    inputs = ('u',)
    outputs = ('x', 'y', 'y_dot')
    STATE = ('p.x', 'p.ring_x', 'p.ring_dx')
    SCALARS = ('p.k', 'p.status')

    def __init__(self, scn):
        self.p = make_plant(scn)
        self.dtab = SignalTable(delay_vector(scn), scn.dt_ns)
        self.ftab = SignalTable(disturbance_vector(scn), scn.dt_ns)
        self.state_names = scn.state_names

    @property
    def k(self) -> int:
        """Current step."""
        return self.p.k

    def status_text(self, code: int) -> str:
        """Why the plant stopped, for a STATUS_* code."""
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


class KamaliReferenceRole(StateArrays):
    """reference_model: r_k and y_m,k (W_m(s) of eq. (12))."""

    inputs = ()
    outputs = ('r', 'y_m', 'y_m_dot', 'y_m_ddot')
    STATE = ('m.ym',)
    SCALARS = ('k',)

    def __init__(self, scn):
        self.m = ReferenceModel(scn.a_m, scn.y_m0, scn.dt_ns)
        self.rtab = SignalTable(scn.reference, scn.dt_ns)
        self.k = 0

    def step(self):
        """(r_k, y_m,k, y_m,k', empty) and advance to k + 1."""
        r = self.rtab.at_step(self.k)
        ym, ymd = self.m.step(r)
        self.k += 1
        return r, ym, ymd, np.empty(0)


class KamaliControllerRole(StateArrays):
    """adaptive_controller: v_k from (y_k, y_m,k, r_k) (eq. (35)-(37), (43))."""

    inputs = ('x', 'y', 'y_dot', 'r', 'y_m', 'y_m_dot', 'y_m_ddot')
    outputs = ('v', 'e')
    STATE = ('c.zv', 'c.zy', 'c.theta', 'c.integ', 'c.w', 'c.vo', 'c.el', 'c.yl')
    SCALARS = ('c.k',)

    def __init__(self, scn, kind=None):
        # the controller's modules (and scipy) are imported by the node that runs it only
        from .engine import make_controller, theta_norms
        self._theta_norms = theta_norms
        self.c, _ = make_controller(scn, kind)
        self.kind = self.c.kind
        self.estimate_names = self.c.estimate_names
        self._norms = np.empty(self.c.offs.shape[0])
        # compile (or load) the catch-up kernel now, not at the first late state: n = 0
        # changes nothing
        from .controller import kamali_catch_up
        kamali_catch_up(self.c.k, 0, self.c.dt, self.c.bundle)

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
        """Realtime: k is the step of the state about to be used (steps may be skipped).

        Skipped steps are caught up at once (:meth:`KamaliController.advance_to`):
        over the (k - k_next) dt, with k_next = :attr:`k` the step expected next,
        the plant held the last command, and the filters, the robust integral and
        the estimates advance accordingly (elapsed time from step counters).
        k == k_next changes nothing, so calling it every step gives the plain
        fixed-step law bit for bit. k < k_next raises ValueError: the controller
        never goes backwards (the node drops late states before asking).
        """
        self.c.advance_to(k)

    def resume_to(self, k: int) -> None:
        """After a restart from a checkpoint: make k the next step, the estimates kept.

        The node was down from the checkpoint's step to k: no error was measured
        meanwhile, so theta and the robust integral stay as the checkpoint has them
        (no adaptation on data that never came). The filters H_M(s)[v_o], H_M(s)[y]
        are advanced over the gap exactly as :meth:`set_step` does, with the
        checkpoint's v_o and y held (the plant's watchdog held the last applied
        input, which may be a later command than the checkpoint's: the filters'
        remaining error decays at Lambda(s)'s rate). docs/architecture.md,
        "Checkpoints and respawn".
        """
        theta, integ = self.c.theta.copy(), self.c.integ.copy()
        self.c.advance_to(k)
        np.copyto(self.c.theta, theta)
        np.copyto(self.c.integ, integ)

    def estimate_norms(self) -> np.ndarray:
        """Norms of the estimate groups (after the last step)."""
        self._theta_norms(self.c.theta, self.c.offs, self.c.integ, self._norms)
        return self._norms.copy()

    @property
    def adapting(self) -> bool:
        """True while the estimates still adapt."""
        return self.c.k < self.c.adapt_until
