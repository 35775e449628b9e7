"""The Kamali 2017 system as an ftc_ros plug-in (:class:`ftc_ros.core.system.System`).

MIMO linear plant with an unknown time-varying state delay and a disturbance,
grouped actuators with stuck failures, robust adaptive MRAC with SDU
factorisation and an integral term (``docs/kamali2017.md``).
"""
from __future__ import annotations

from typing import Dict, Optional

from ...core.system import DemoSpec, System


class KamaliSystem(System):
    """Kamali, Sheikholeslam, Askari 2017."""

    name = 'kamali'
    title = 'Kamali 2017: MIMO plant with state delay, robust adaptive MRAC'
    baselines = {'frozen': 'frozen adaptation', 'fixed': 'fixed model matching'}
    # the paper's scenario at the paper's step, both failures and their recoveries
    demo = DemoSpec(
        config='kamali2017.yaml',
        sets=['scenario.duration=120.0'],
        inject_at=[100.0],
        text="the paper's scenario at dt = 5e-4 s for 120 s: u12 stuck at 60 s, u21 at 100 s")

    @property
    def schema(self):
        """The params-file keys (:data:`scenario.KAMALI_SCHEMA`)."""
        from .scenario import KAMALI_SCHEMA
        return KAMALI_SCHEMA

    def build_scenario(self, params, file='<memory>', text=''):
        """:class:`scenario.KamaliScenario` from a flat parameter dict."""
        from .scenario import build_scenario
        return build_scenario(params, file, text)

    def matrix_shapes(self, params) -> Dict[str, tuple]:
        """(rows, cols) of the row-major matrix keys, for ``plant.a[1,1]`` in a campaign."""
        n, N, M = params['plant.n'], params['plant.num_inputs'], params['plant.num_outputs']
        return {'plant.a': (n, n), 'plant.a_d': (n, n), 'plant.b': (n, N), 'plant.c': (M, n),
                'plant.b_f': (n, params.get('plant.num_disturbances') or 0)}

    def plant(self, scn):
        """Delay plant role (eq. (1))."""
        from .roles import KamaliPlantRole
        return KamaliPlantRole(scn)

    def reference(self, scn):
        """Reference model role (eq. (12))."""
        from .roles import KamaliReferenceRole
        return KamaliReferenceRole(scn)

    def controller(self, scn, kind: Optional[str] = None):
        """Adaptive law role (eq. (35)-(37), (43)), or the frozen / fixed baseline."""
        from .roles import KamaliControllerRole
        return KamaliControllerRole(scn, kind)

    def signal_sizes(self, scn) -> Dict[str, int]:
        """x: n, y: M, r: one per output, y_m and y_m': M; no y_dot, no y_m''."""
        return {'x': scn.n, 'y': scn.M, 'y_dot': 0, 'r': scn.reference.size, 'y_m': scn.M,
                'y_m_dot': scn.M, 'y_m_ddot': 0}

    def run_offline(self, scn, kind=None, duration=None):
        """The compiled offline engine (:func:`engine.run_offline`)."""
        from .engine import run_offline
        return run_offline(scn, kind=kind, duration=duration)

    def check(self, scn):
        """A1-A4, A6 for every reachable pattern and the delay bounds."""
        from .assumptions import check_scenario
        rep = check_scenario(scn)
        rep.general.extend(self.sensor_problems(scn))
        return rep

    def pattern_checker(self, scn):
        """A1, A2, A4, A6 for the failure set the injector is asked for."""
        from .assumptions import kamali_pattern_check
        return lambda modes, eff: kamali_pattern_check(scn, modes, eff)


SYSTEM = KamaliSystem()
