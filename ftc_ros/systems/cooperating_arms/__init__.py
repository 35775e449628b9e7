"""Cooperating manipulators (``scenario.system: cooperating_arms``): see :mod:`.system`."""
from .system import SYSTEM

__all__ = ['SYSTEM']
