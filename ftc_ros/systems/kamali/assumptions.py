"""Checks of the assumptions Kamali 2017 relies on, for every reachable failure pattern.

For a failure pattern (which actuators are stuck, with which effectiveness the
others act), equal control (eq. (8)) gives B_a, whose column i sums
k_j b_ij over the live actuators j of group i, and W_a(s) = C (sI - A)^-1 B_a
(eq. (10), delay-free). Checked here:

* A1 -- every group keeps at least one live actuator;
* A2 -- the transmission zeros of W_a(s) lie in the open left half plane
  (finite generalised eigenvalues of the Rosenbrock pencil);
* A3 -- nu0 is at least the observability index of (C, A);
* A4 -- W_a strictly proper (by construction), of full normal rank, with
  relative degree one: K_pa = C B_a nonsingular;
* A6 -- the leading principal minors Delta_l of K_pa are nonzero and the
  signs of d_l = Delta_l / Delta_(l-1) (Lemma 1, Delta_0 = 1) equal the
  configured sign(d_ai), the same for every pattern;
* the delay: dt <= d(t) <= delay_max over the run.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np
import scipy.linalg

from ...core.patterns import failed_mask, pattern_label, reachable_patterns


@dataclass
class PatternCheck:
    """Result of the checks for one failure pattern."""

    label: str
    failed: Tuple[int, ...]
    problems: List[str] = field(default_factory=list)
    zeros: Optional[np.ndarray] = None
    minors: Optional[np.ndarray] = None
    d_signs: Optional[np.ndarray] = None

    @property
    def ok(self) -> bool:
        """True when no assumption is violated."""
        return not self.problems


def input_matrix(B, groups, M, failed, eff=None) -> np.ndarray:
    """B_a (n x M) of eq. (10) for a pattern (failed: bool per actuator)."""
    Ba = np.zeros((B.shape[0], M))
    for j in range(B.shape[1]):
        if failed[j]:
            continue
        Ba[:, groups[j]] += (1.0 if eff is None else eff[j]) * B[:, j]
    return Ba


def transmission_zeros(A, B, C) -> np.ndarray:
    """Finite invariant zeros of the square system (A, B, C, 0)."""
    n = A.shape[0]
    m = B.shape[1]
    pencil_a = np.block([[A, B], [-C, np.zeros((C.shape[0], m))]])
    pencil_b = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((C.shape[0], n + m))]])
    vals = scipy.linalg.eigvals(pencil_a, pencil_b)
    # infinite generalised eigenvalues come out as inf or as huge finite numbers
    big = 1e8 * (1.0 + np.abs(pencil_a).max())
    return vals[np.isfinite(vals) & (np.abs(vals) < big)]


def observability_index(A, C) -> int:
    """Smallest nu with rank [C; CA; ...; C A^(nu-1)] = n (n + 1 if unobservable)."""
    n = A.shape[0]
    blocks = []
    Ak = np.eye(n)
    for nu in range(1, n + 1):
        blocks.append(C @ Ak)
        if np.linalg.matrix_rank(np.vstack(blocks)) == n:
            return nu
        Ak = Ak @ A
    return n + 1


def leading_minors(K) -> np.ndarray:
    """Delta_1 .. Delta_M of K."""
    return np.array([np.linalg.det(K[:i, :i]) for i in range(1, K.shape[0] + 1)])


def check_pattern(A, B, C, groups, nu0, sign_d, failed, eff=None, label='') -> PatternCheck:
    """All pattern-dependent checks (A1, A2, A4, A6) for one pattern."""
    M = C.shape[0]
    res = PatternCheck(label=label, failed=tuple(int(j) for j in np.flatnonzero(failed)))
    for i in range(M):
        live = [j for j in range(B.shape[1]) if groups[j] == i and not failed[j]]
        if not live:
            res.problems.append(f'A1: group {i + 1} has no live actuator')
    if res.problems:
        return res
    Ba = input_matrix(B, groups, M, failed, eff)
    Kpa = C @ Ba
    scale = max(1.0, np.abs(Kpa).max())
    minors = leading_minors(Kpa)
    res.minors = minors
    if abs(np.linalg.det(Kpa)) < 1e-9 * scale ** M:
        res.problems.append(f'A4: K_pa = C B_a is singular (relative degree is not one), '
                            f'det = {np.linalg.det(Kpa):.3g}')
        return res
    s_test = 0.7 + 1.3j
    G = C @ np.linalg.solve(s_test * np.eye(A.shape[0]) - A, Ba)
    if np.linalg.matrix_rank(G) < M:
        res.problems.append('A4: W_a(s) does not have full rank')
    z = transmission_zeros(A, Ba, C)
    res.zeros = z
    bad = z[z.real >= -1e-9]
    if bad.size:
        res.problems.append('A2: transmission zeros of W_a(s) not in the open left half plane: '
                            + ', '.join(f'{v.real:.4g}{v.imag:+.4g}j' for v in bad))
    if np.any(np.abs(minors) < 1e-12 * scale ** np.arange(1, M + 1)):
        res.problems.append(f'A6: a leading principal minor of K_pa is zero: {minors}')
        return res
    d = minors / np.concatenate([[1.0], minors[:-1]])
    res.d_signs = np.sign(d)
    if not np.array_equal(np.sign(d), np.sign(np.asarray(sign_d, float))):
        res.problems.append(f'A6: sign(d_a) of K_pa is {np.sign(d).astype(int).tolist()} '
                            f'(minors {np.round(minors, 6).tolist()}), configured '
                            f'controller.sign_d is {np.asarray(sign_d).astype(int).tolist()}')
    return res





def admissible_stuck_patterns(N, groups, M):
    """Every stuck pattern with at least one live actuator per group (the set A1 covers)."""
    for failed in itertools.product([False, True], repeat=N):
        f = np.array(failed)
        if all((~f)[np.asarray(groups) == i].any() for i in range(M)):
            yield f


@dataclass
class CheckReport:
    """Outcome of ``ftc-ros check`` for a scenario."""

    patterns: List[PatternCheck]
    general: List[str]
    notes: List[str]

    @property
    def ok(self) -> bool:
        """True when the scenario satisfies every assumption."""
        return not self.general and all(p.ok for p in self.patterns)

    def text(self) -> str:
        """Human-readable report."""
        lines = []
        for msg in self.general:
            lines.append(f'FAIL  {msg}')
        for p in self.patterns:
            if p.ok:
                signs = ('' if p.d_signs is None else
                         f', sign(d) = {p.d_signs.astype(int).tolist()}')
                zs = '' if p.zeros is None else (
                    ', zeros ' + ', '.join(f'{z.real:.3g}' if abs(z.imag) < 1e-12 else
                                           f'{z.real:.3g}{z.imag:+.3g}j' for z in p.zeros))
                lines.append(f'ok    pattern [{p.label}]: A1 A2 A4 A6 hold{signs}{zs}')
            else:
                for msg in p.problems:
                    lines.append(f'FAIL  pattern [{p.label}]: {msg}')
        lines.extend(self.notes)
        lines.append('assumptions hold for every reachable pattern' if self.ok else
                     'assumptions violated: `ftc-ros run` refuses this scenario unless --force')
        return '\n'.join(lines)


def check_scenario(scn) -> CheckReport:
    """Check A1-A4, A6 for every pattern the schedule reaches, plus the delay bounds."""
    general = []
    notes = []
    obs = observability_index(scn.A, scn.C)
    if obs > scn.A.shape[0]:
        general.append('A3: (C, A) is not observable')
    elif scn.nu0 < obs:
        general.append(f'A3: nu0 = {scn.nu0} (controller.lambda of degree {scn.nu0 - 1}) is '
                       f'below the observability index {obs}')
    else:
        notes.append(f'ok    A3: nu0 = {scn.nu0} >= observability index {obs}')
    from ...core.timebase import steps_for
    K = steps_for(scn.duration, scn.dt_ns)
    t = (np.arange(0, 2 * K + 1, dtype=np.int64) * scn.dt_ns) / 2e9
    d = scn.delay(t)
    if not np.all(np.isfinite(d)):
        general.append('delay: d(t) is not finite over the run')
    else:
        if d.min() < scn.dt:
            general.append(f'delay: d_min = {d.min():.6g} s is below dt = {scn.dt:g} s')
        if d.max() > scn.delay_max:
            general.append(f'delay: d(t) reaches {d.max():.6g} s, above plant.delay_max = '
                           f'{scn.delay_max:g} s')
        if not general:
            notes.append(f'ok    delay: {d.min():.4g} s <= d(t) <= {d.max():.4g} s, dt = '
                         f'{scn.dt:g} s, delay_max = {scn.delay_max:g} s')
    pats = []
    for modes, eff in reachable_patterns(scn):
        label = pattern_label(scn.actuator_names, modes, eff)
        if any(p.label == label for p in pats):
            continue
        pats.append(check_pattern(scn.A, scn.B, scn.C, scn.groups, scn.nu0, scn.sign_d,
                                  failed_mask(modes), eff, label))
    # the controller does not know which failures come: report the A1-admissible stuck set too
    bad = []
    count = 0
    for f in admissible_stuck_patterns(scn.N, scn.groups, scn.M):
        count += 1
        pc = check_pattern(scn.A, scn.B, scn.C, scn.groups, scn.nu0, scn.sign_d, f)
        if not pc.ok:
            bad.append(pattern_label(scn.actuator_names, [1 if x else 0 for x in f]))
    if bad:
        notes.append(f'note  {len(bad)} of {count} stuck patterns allowed by A1 violate A2/A4/A6 '
                     f'(not reached by the schedule; the injector refuses them): '
                     + '; '.join(bad[:8]))
    else:
        notes.append(f'ok    all {count} stuck patterns allowed by A1 satisfy A2, A4, A6')
    return CheckReport(pats, general, notes)


def kamali_pattern_check(scn, modes, eff) -> Tuple[bool, str]:
    """Would the failure set (modes, eff) keep A1, A2, A4 and A6? (the injector asks)."""
    pc = check_pattern(scn.A, scn.B, scn.C, scn.groups, scn.nu0, scn.sign_d,
                       failed_mask(modes), eff, pattern_label(scn.actuator_names, modes, eff))
    if pc.ok:
        return True, f'pattern [{pc.label}] satisfies A1, A2, A4, A6'
    return False, f'pattern [{pc.label}] violates ' + '; '.join(pc.problems)
