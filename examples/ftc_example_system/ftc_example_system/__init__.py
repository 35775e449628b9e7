"""An outside ftc_ros system (``scenario.system: example_mrac``): see :mod:`.system`.

Registered with ftc_ros through the entry point ``ftc_ros.systems``
(``example_mrac = "ftc_example_system:SYSTEM"`` in ``pyproject.toml``).
"""
from .system import SYSTEM

__all__ = ['SYSTEM']
