"""The robust modifications of an adaptive law: names, codes and their checked parameters.

Every built-in system's adaptive law takes ``controller.modification`` (each
system's docs, "Robust modifications", give the equations it implements):
``none`` (the paper's law), ``sigma`` (a leak -sigma Gamma theta), ``e_mod`` (a
leak -nu ||e|| Gamma theta), ``projection`` (each estimate group kept in a ball
of radius M_g) and ``dead_zone`` (no adaptation while ||e|| <= e0).
:func:`resolve_modification` checks a law's parameters, the same for every law.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

#: the modification codes the kernels branch on (0: the law unmodified)
MOD_NONE, MOD_SIGMA, MOD_E_MOD, MOD_PROJECTION, MOD_DEAD_ZONE = 0, 1, 2, 3, 4
MOD_NAMES = {'none': MOD_NONE, 'sigma': MOD_SIGMA, 'e_mod': MOD_E_MOD,
             'projection': MOD_PROJECTION, 'dead_zone': MOD_DEAD_ZONE}


@dataclass(frozen=True)
class Modification:
    """A checked modification: its code, the leak rate (sigma or nu), e0, the ball radii."""

    name: str
    code: int
    rate: float
    e0: float
    bounds: np.ndarray


def resolve_modification(modification: str, sigma: Optional[float], e_mod_nu: Optional[float],
                         projection_bounds: Optional[Sequence[float]],
                         dead_zone: Optional[float], groups: Sequence[str]) -> Modification:
    """The modification and its parameter, checked (ValueError naming the scenario key).

    ``groups``: the names of the law's estimate groups (one projection radius each).
    Parameters a modification does not use are ignored; the one it uses must be a
    finite float > 0 (radii: one per group).
    """
    if modification not in MOD_NAMES:
        raise ValueError(f'controller.modification: expected one of {", ".join(MOD_NAMES)}, '
                         f'found {modification!r}')
    n = len(groups)
    rate = e0 = 0.0
    bounds = np.zeros(n)
    need = {'sigma': ('controller.sigma', sigma), 'e_mod': ('controller.e_mod_nu', e_mod_nu),
            'dead_zone': ('controller.dead_zone', dead_zone)}
    if modification in need:
        key, val = need[modification]
        if val is None or not float(val) > 0.0 or not math.isfinite(float(val)):
            raise ValueError(f'{key}: expected a float > 0 with controller.modification = '
                             f'{modification}, found {val!r}')
        if modification == 'dead_zone':
            e0 = float(val)
        else:
            rate = float(val)
    elif modification == 'projection':
        b = None if projection_bounds is None else np.asarray(projection_bounds, float)
        if b is None or b.shape != (n,) or not np.all(b > 0.0) or not np.all(np.isfinite(b)):
            raise ValueError(f'controller.projection_bounds: expected {n} floats > 0 (one per '
                             f'estimate group: {", ".join(groups)}) with '
                             f'controller.modification = projection, found '
                             f'{projection_bounds!r}')
        bounds[:] = b
    return Modification(modification, MOD_NAMES[modification], rate, e0, bounds)
