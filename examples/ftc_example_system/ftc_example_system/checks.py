"""``ftc-ros check`` for the example system, and the injector's pattern refusal.

The MRAC of this package (README.md) is proven for z' = A_z z + B_z Lambda u_g
with B_z known, Lambda unknown, diagonal, of known sign, constant between
failures (Lavretsky & Wise 2013, ch. 9). For a failure pattern (which
actuators have failed, with which effectiveness the others act), equal control
gives the effective input matrix C B_eff, whose column i sums eff_j C b_j over
the live actuators j of group i, and Lambda = B_z^-1 C B_eff. Checked:

* the reference model: A_m = -diag(a_m) Hurwitz;
* C invertible and B_z = C B_nom invertible (the nominal matching gains exist);
* per reachable pattern: every group keeps a live actuator; Lambda diagonal
  (the group's columns are parallel, so a loss of effectiveness only scales its
  column); sign(Lambda_ii) = controller.sign_i;
* every loss-of-effectiveness factor of the schedule in (0, 1);
* note: actuator limits (saturation) are outside the proof.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np
from ftc_ros.core.actuators import LOSS_OF_EFFECTIVENESS
from ftc_ros.core.patterns import failed_mask, pattern_label, reachable_patterns
from ftc_ros.scenario import BIG

from .scenario import nominal_input_matrix

#: |off-diagonal of Lambda| / max |diagonal| above which Lambda is not diagonal
DIAG_TOL = 1e-9


@dataclass
class PatternResult:
    """The checks of one failure pattern."""

    label: str
    problems: List[str] = field(default_factory=list)
    lam: Optional[np.ndarray] = None

    @property
    def ok(self) -> bool:
        """True when the pattern satisfies every condition."""
        return not self.problems


@dataclass
class CheckReport:
    """Outcome of ``ftc-ros check`` (``.ok``, ``.text()``)."""

    general: List[str]
    patterns: List[PatternResult]
    notes: List[str]

    @property
    def ok(self) -> bool:
        """True when nothing failed."""
        return not self.general and all(p.ok for p in self.patterns)

    def text(self) -> str:
        """Readable report, one line per condition and pattern."""
        lines = [f'FAIL  {m}' for m in self.general]
        for p in self.patterns:
            if p.ok:
                lam = ', '.join(f'{v:.4g}' for v in np.diag(p.lam))
                lines.append(f'ok    pattern [{p.label}]: every group live, Lambda diagonal '
                             f'[{lam}], signs as configured')
            else:
                lines.extend(f'FAIL  pattern [{p.label}]: {m}' for m in p.problems)
        lines.extend(self.notes)
        lines.append('conditions hold for every reachable pattern' if self.ok else
                     'conditions violated: `ftc-ros run` refuses this scenario unless --force')
        return '\n'.join(lines)


def check_pattern(scn, modes, eff, B_z=None) -> PatternResult:
    """Live groups, Lambda diagonal with the configured signs, for one pattern."""
    failed = failed_mask(modes)
    res = PatternResult(pattern_label(scn.actuator_names, modes, eff))
    for i in range(scn.M):
        live = [j for j in range(scn.N) if scn.groups[j] == i and not failed[j]]
        if not live:
            names = [scn.actuator_names[j] for j in range(scn.N) if scn.groups[j] == i]
            res.problems.append(f'group {i + 1} ({", ".join(names)}) has no live actuator')
    for j, m in enumerate(modes):
        if m == LOSS_OF_EFFECTIVENESS and not 0.0 < eff[j] < 1.0:
            res.problems.append(f'{scn.actuator_names[j]}: loss-of-effectiveness factor '
                                f'{eff[j]} outside (0, 1)')
    if res.problems:
        return res
    if B_z is None:
        B_z = scn.C @ nominal_input_matrix(scn.B, scn.groups, scn.M)
    B_eff = scn.C @ nominal_input_matrix(scn.B, scn.groups, scn.M, failed, eff)
    lam = np.linalg.solve(B_z, B_eff)
    res.lam = lam
    diag = np.diag(lam)
    off = lam - np.diag(diag)
    if np.abs(off).max() > DIAG_TOL * max(1.0, np.abs(diag).max()):
        res.problems.append(f'Lambda = B_z^-1 C B_eff is not diagonal (the columns of a group '
                            f'are not parallel): {np.round(lam, 6).tolist()}')
    sgn = np.sign(diag).astype(int)
    if not np.array_equal(sgn, np.asarray(scn.sign, dtype=int)):
        res.problems.append(f'sign(Lambda_ii) is {sgn.tolist()}, controller.sign is '
                            f'{np.asarray(scn.sign).astype(int).tolist()}')
    return res


def check_scenario(scn) -> CheckReport:
    """Every condition of the module docstring, for every pattern the schedule reaches."""
    general: List[str] = []
    notes: List[str] = []
    A_m = -np.diag(scn.a_m)
    ev = np.linalg.eigvals(A_m)
    if np.all(ev.real < 0):
        notes.append(f'ok    A_m Hurwitz, eigenvalues {", ".join(f"{v.real:g}" for v in ev)}')
    else:
        general.append(f'A_m = -diag(a_m) is not Hurwitz: {ev.tolist()}')
    if np.linalg.matrix_rank(scn.C) < scn.M:
        general.append('C is singular: y = C x cannot serve as the fed-back state')
        return CheckReport(general, [], notes)
    B_z = scn.C @ nominal_input_matrix(scn.B, scn.groups, scn.M)
    if np.linalg.matrix_rank(B_z) < scn.M:
        general.append("B_z = C B_nom (each group's columns summed) is singular: no "
                       'nominal matching gains')
        return CheckReport(general, [], notes)
    notes.append(f'ok    B_z = C B_nom invertible (cond {np.linalg.cond(B_z):.3g}), '
                 f'nominal matching gains exist')
    for i, f in enumerate(scn.failures):
        if f.mode == LOSS_OF_EFFECTIVENESS and not 0.0 < f.value < 1.0:
            general.append(f'failures.values[{i}]: loss-of-effectiveness factor {f.value} '
                           f'outside (0, 1)')
    pats: List[PatternResult] = []
    for modes, eff in reachable_patterns(scn):
        pr = check_pattern(scn, modes, eff, B_z)
        if all(p.label != pr.label for p in pats):
            pats.append(pr)
    if np.any(scn.lower > -BIG) or np.any(scn.upper < BIG):
        notes.append('note  actuator limits are set: saturation is outside the MRAC proof')
    if scn.gamma_b == 0.0 and any(failed_mask([f.mode for f in scn.failures])):
        notes.append('note  a scheduled failure holds an actuator at a value but '
                     'controller.gamma_b = 0: no bias term absorbs it')
    return CheckReport(general, pats, notes)


def pattern_check(scn, modes, eff) -> Tuple[bool, str]:
    """May the controller face this failure set? (the failure injector asks)."""
    pr = check_pattern(scn, modes, eff)
    if pr.ok:
        return True, f'pattern [{pr.label}]: every group live, Lambda diagonal, signs known'
    return False, f'pattern [{pr.label}]: ' + '; '.join(pr.problems)
