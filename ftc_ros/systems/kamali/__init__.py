"""Kamali, Sheikholeslam, Askari 2017 (``scenario.system: kamali``): see :mod:`.system`."""
from .system import SYSTEM

__all__ = ['SYSTEM']
