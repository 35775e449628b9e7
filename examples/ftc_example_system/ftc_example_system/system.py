"""The example system as an ftc_ros plug-in (:class:`ftc_ros.core.system.System`).

A linear MIMO plant without delay, x' = A x + B u, y = C x, with groups of
redundant actuators that receive the same command (equal control), and a direct
model reference adaptive controller (MRAC, Lyapunov / gradient laws) that adapts
a feedback gain K_x, a feedforward gain K_r and a bias k_b so that y follows the
first-order reference model y_m' = -a_m y_m + a_m r while actuators lose
effectiveness at unknown times (Lavretsky & Wise, "Robust and Adaptive
Control", Springer 2013, ch. 9, MIMO MRAC with an unknown diagonal input gain
Lambda of known sign). Equations and choices: the package's README.md.

Nothing in ftc_ros names this package: ftc_ros finds it through the entry-point
group ``ftc_ros.systems``.
"""
from __future__ import annotations

from typing import Dict, Optional

from ftc_ros.core.system import System

from .scenario import SYSTEM_NAME


class ExampleMracSystem(System):
    """Linear MIMO plant, grouped actuators, direct MRAC against loss of effectiveness."""

    name = SYSTEM_NAME
    title = 'example: linear MIMO plant, grouped actuators, direct MRAC (Lavretsky & Wise ch. 9)'
    baselines = {'fixed': 'fixed gains'}

    @property
    def schema(self):
        """The params-file keys (:data:`scenario.SCHEMA`)."""
        from .scenario import SCHEMA
        return SCHEMA

    def build_scenario(self, params, file='<memory>', text=''):
        """:class:`scenario.ExampleScenario` from a flat parameter dict."""
        from .scenario import build_scenario
        return build_scenario(params, file, text)

    def plant(self, scn):
        """Zero-order-hold plant role."""
        from .roles import ExamplePlantRole
        return ExamplePlantRole(scn)

    def reference(self, scn):
        """First-order reference model role."""
        from .roles import ExampleReferenceRole
        return ExampleReferenceRole(scn)

    def controller(self, scn, kind: Optional[str] = None):
        """MRAC role, or the fixed nominal gains (kind 'fixed')."""
        from .roles import ExampleControllerRole
        return ExampleControllerRole(scn, kind)

    def signal_sizes(self, scn) -> Dict[str, int]:
        """x: n, y: M, r: M, y_m and y_m': M; no y_dot, no y_m''."""
        return {'x': scn.n, 'y': scn.M, 'y_dot': 0, 'r': scn.reference.size, 'y_m': scn.M,
                'y_m_dot': scn.M, 'y_m_ddot': 0}

    def run_offline(self, scn, kind=None, duration=None):
        """The compiled offline engine (:func:`engine.run_offline`)."""
        from .engine import run_offline
        return run_offline(scn, kind=kind, duration=duration)

    def check(self, scn):
        """A_m Hurwitz, matching, live groups and Lambda per reachable pattern."""
        from .checks import check_scenario
        return check_scenario(scn)

    def pattern_checker(self, scn):
        """Refuses a failure set that leaves a group without a live actuator (or breaks Lambda)."""
        from .checks import pattern_check
        return lambda modes, eff: pattern_check(scn, modes, eff)


SYSTEM = ExampleMracSystem()
