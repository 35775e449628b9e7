"""Robust adaptive failure-compensating MRAC of Kamali, Sheikholeslam, Askari 2017.

Controller structure, eq. (37), with the SDU parameterisation of eq. (35)-(36):

    v_oi(t) = theta_i^T omega_i(t) - k_Ii sign(e_i) integral_0^t |e_i| dtau,   i = M .. 1
    omega_i = [e^T, x_1^T, x_2^T, r^T, 1, v_o(i+1), ..., v_oM]^T               (eq. (36))
    x_1 = H_M(s)[v_o],  x_2 = H_M(s)[y]                                            (eq. (14))
    H_M(s) = [I, sI, ..., s^(nu0-2) I]^T / Lambda(s)

update laws, eq. (43):

    theta_i' = -sign(d_ai) Gamma_i e_i omega_i,      k_Ii = gamma_Ii sign(d_ai)

and equal control within a group, eq. (8): every actuator of group i gets v_oi.

Order within a step (design.md): v_oM first (omega_M holds no v), then
v_o(M-1) with the same instant's v_oM, ... down to v_o1. Then the estimates
advance by forward Euler over [t_k, t_k + dt] with e_k, omega_k held, the
integral of |e| likewise, and the filters H_M(s) by their exact zero-order-hold
discretisation with v_o,k and y_k held. With ``controller.substeps`` S > 1 that
advance is done in S sub-steps of dt/S, the regressor's filter blocks refreshed
after each (v_o,k, e_k, y_k, r_k held); S = 1 is the one-step law bit for bit.

Elapsed time (realtime, a late or lost plant state): when the next step asked
for is k_last + m, m > 1, :func:`kamali_catch_up` first advances the law over
the (m - 1) dt in which the plant held v_o,k_last: filters exactly, the
integral by the rectangle rule, the estimates by one normalised
(backward-Euler) step that is bounded for any gap. Elapsed time comes from
step counters, never from time stamps (docs/kamali2017.md, "Elapsed time").

Choices where the paper is silent or the extraction garbled (docs/kamali2017.md):
* robust term: ``abs`` (default) uses integral |e_i| -- the reading that makes
  the Lyapunov term of eq. (44) cancel; ``signed`` uses integral e_i; ``none``.
* x_2 filters y (eq. (14)); e replaces y only as the first regressor block.
* initial estimates: ``zero`` (default) or ``nominal`` (model matching of the
  delay-free, failure-free plant, see :func:`nominal_matching`).

Robust modifications (``controller.modification``; docs/kamali2017.md, "Robust
modifications"), applied to theta and to the integral term alike: ``sigma``
(leak sigma Gamma_i theta_i, integral sigma I_i) and ``e_mod`` (leak
nu |e| Gamma_i theta_i, integral nu |e| I_i), both integrated exactly over the
step (exp(-a h) theta + phi(a h) delta theta); ``projection`` (each group
theta_1 .. theta_M, then the integral vector, scaled back onto its ball after
the update); ``dead_zone`` (no adaptation while |e_k| <= e0). ``none`` skips
every branch: the law above bit for bit.

The same kernel serves the baselines: adaptation frozen from step
``freeze_k`` on, and the fixed nominal model-matching law of eq. (14) with
K_3 = 0 (``use_y`` puts y in place of e, no robust term, no adaptation).
"""
from __future__ import annotations

import math
from collections import namedtuple
from typing import List, Optional

import numpy as np
import scipy.linalg

from ...core.jit import njit
from ...core.modifications import resolve_modification

ROBUST_NONE, ROBUST_ABS, ROBUST_SIGNED = 0, 1, 2
ROBUST_NAMES = {'none': ROBUST_NONE, 'abs': ROBUST_ABS, 'signed': ROBUST_SIGNED}


#: the controller's arrays and constants as one kernel argument
CtrlBundle = namedtuple('CtrlBundle', 'zv zy phi gam theta offs integ sign_d gamma gamma_i '
                                      'robust boundary adapt_until use_y x2_e groups w vo '
                                      'subs el yl mod mod_rate dead_zone bounds')



@njit
def _filter_blocks(zv, zy, w):
    """Write the x_1, x_2 blocks of the base regressor (after the M entries of e) from zv, zy."""
    M = zv.shape[0]
    nf = zv.shape[1]
    p = M
    for q in range(nf):
        for i in range(M):
            w[p] = zv[i, q]
            p += 1
    for q in range(nf):
        for i in range(M):
            w[p] = zy[i, q]
            p += 1


@njit
def _filter_step(zv, zy, phi, gam, vo, yin, tmp):
    """One exact ZOH step (phi, gam) of every channel of H_M(s) (eq. (14)), inputs vo, yin held."""
    M = zv.shape[0]
    nf = zv.shape[1]
    for i in range(M):
        for a in range(nf):
            acc = gam[a] * vo[i]
            for b in range(nf):
                acc += phi[a, b] * zv[i, b]
            tmp[a] = acc
        for a in range(nf):
            zv[i, a] = tmp[a]
        for a in range(nf):
            acc = gam[a] * yin[i]
            for b in range(nf):
                acc += phi[a, b] * zy[i, b]
            tmp[a] = acc
        for a in range(nf):
            zy[i, a] = tmp[a]


@njit
def _update_row(i, g, h, e_i, cb, P):
    """Add g * omega_i to estimate row i (eq. (43)) and h |e_i| (or h e_i) to its integral."""
    theta, offs, w, vo, integ, robust = cb.theta, cb.offs, cb.w, cb.vo, cb.integ, cb.robust
    M = vo.shape[0]
    o = offs[i]
    for c in range(P):
        theta[o + c] += g * w[c]
    for c in range(i + 1, M):
        theta[o + P + (c - i - 1)] += g * vo[c]
    if robust == 1:
        integ[i] += h * abs(e_i)
    elif robust == 2:
        integ[i] += h * e_i


@njit
def _leak_factors(x):
    """(exp(-x), (1 - exp(-x)) / x) for x >= 0: the exact step of z' = -a z + b over h, x = a h.

    z(h) = exp(-a h) z(0) + h (1 - exp(-a h)) / (a h) b, with b held; (1, 1) at x = 0.
    """
    if x <= 0.0:
        return 1.0, 1.0
    return math.exp(-x), -math.expm1(-x) / x


@njit
def _update_row_leak(i, g, h, e_i, cb, P, a_th, a_in):
    """:func:`_update_row` with a leak (sigma / e-modification) integrated exactly over h.

    theta_i <- exp(-a_th h) theta_i + phi(a_th h) g omega_i, the integral likewise
    with a_in and h |e_i| (or h e_i); phi(x) = (1 - exp(-x)) / x. The increment
    g omega_i (h |e_i|) is the unmodified law's over h, held: the exact solution
    of theta' = b - a theta with b = g omega_i / h held.
    """
    theta, offs, w, vo, integ, robust = cb.theta, cb.offs, cb.w, cb.vo, cb.integ, cb.robust
    M = vo.shape[0]
    o = offs[i]
    d, f = _leak_factors(a_th * h)
    gf = g * f
    for c in range(P):
        theta[o + c] = d * theta[o + c] + gf * w[c]
    for c in range(i + 1, M):
        theta[o + P + (c - i - 1)] = d * theta[o + P + (c - i - 1)] + gf * vo[c]
    if robust != 0:
        d, f = _leak_factors(a_in * h)
        inc = h * abs(e_i) if robust == 1 else h * e_i
        integ[i] = d * integ[i] + f * inc


@njit
def _project(theta, offs, integ, bounds):
    """Scale each estimate group back onto its ball |.| <= bounds[g] when it left it.

    Groups: rows theta_1 .. theta_M (bounds[0 .. M-1]), then the integral vector
    (bounds[M]). The Euclidean projection onto a ball centred at 0.
    """
    M = offs.shape[0] - 1
    for i in range(M):
        acc = 0.0
        for c in range(offs[i], offs[i + 1]):
            acc += theta[c] * theta[c]
        nrm = np.sqrt(acc)
        if nrm > bounds[i]:
            s = bounds[i] / nrm
            for c in range(offs[i], offs[i + 1]):
                theta[c] *= s
    acc = 0.0
    for i in range(integ.shape[0]):
        acc += integ[i] * integ[i]
    nrm = np.sqrt(acc)
    if nrm > bounds[M]:
        s = bounds[M] / nrm
        for i in range(integ.shape[0]):
            integ[i] *= s


@njit
def _modified_update(i, g, h, e_i, cb, P, en):
    """Row i's update over h under the robust modification cb.mod (not MOD_NONE).

    en = ||e|| held over h. sigma: leak sigma Gamma_i (integral: sigma); e-mod:
    nu ||e|| Gamma_i (integral: nu ||e||); projection and dead zone: the plain
    update here (:func:`_project` after all rows; the dead zone skips the call).
    """
    mod = cb.mod
    if mod == 1:
        _update_row_leak(i, g, h, e_i, cb, P, cb.mod_rate * cb.gamma[i], cb.mod_rate)
    elif mod == 2:
        a = cb.mod_rate * en
        _update_row_leak(i, g, h, e_i, cb, P, a * cb.gamma[i], a)
    else:
        _update_row(i, g, h, e_i, cb, P)


@njit
def _norm(e):
    acc = 0.0
    for i in range(e.shape[0]):
        acc += e[i] * e[i]
    return np.sqrt(acc)


@njit
def kamali_step(k, dt, y, ym, r, cb, v):
    """One control step of eq. (35)-(37), (43). Writes cb.vo (M) and v (N); advances states.

    cb is the controller's :data:`CtrlBundle`. zv, zy: (M, nf) filter states of
    H_M(s) for v_o and y; theta: flat estimates, row i at offs[i]:offs[i+1];
    integ: (M,) integral of |e| (or e); w: work (P+M); el, yl: e_k and y_k kept
    for :func:`kamali_catch_up`; phi, gam: the ZOH matrices of one sub-step dt/subs.

    v_o,k is computed once (the plant holds it over the period). Then ``subs``
    sub-steps of h = dt/subs: theta by forward Euler over h with e_k and the
    current regressor, the integral by h |e_k|, the filters by their exact ZOH
    over h (v_o,k and y_k held), and the regressor's x_1, x_2 blocks refreshed
    from the new filter states (e_k, r_k, 1 and v_o,k stay). subs = 1 is the
    one-step law: Euler over dt with omega_k held.

    cb.mod != MOD_NONE applies the robust modification to every sub-step's
    update (:func:`_modified_update`, :func:`_project`); the dead zone is
    decided once, on e_k.
    """
    (zv, zy, phi, gam, theta, offs, integ, sign_d, gamma, gamma_i, robust, boundary,
     adapt_until, use_y, x2_e, groups, w, vo, subs, el, yl, mod, mod_rate, dead_zone,
     bounds) = cb
    M = y.shape[0]
    nf = zv.shape[1]
    Mr = r.shape[0]
    # base regressor [e or y, x1, x2, r, 1]
    for i in range(M):
        w[i] = y[i] if use_y else y[i] - ym[i]
    _filter_blocks(zv, zy, w)
    p = M + 2 * M * nf
    for i in range(Mr):
        w[p] = r[i]
        p += 1
    w[p] = 1.0
    P = p + 1
    adapting = k < adapt_until
    # v_oM first, then down to v_o1 (eq. (36): row i uses v_o(i+1..M) of this instant)
    for ii in range(M):
        i = M - 1 - ii
        o = offs[i]
        acc = 0.0
        for c in range(P):
            acc += theta[o + c] * w[c]
        for c in range(i + 1, M):
            acc += theta[o + P + (c - i - 1)] * vo[c]
        e_i = y[i] - ym[i]
        if robust != 0:
            if boundary > 0.0:
                s = e_i / boundary
                s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
            else:
                s = 1.0 if e_i > 0.0 else (-1.0 if e_i < 0.0 else 0.0)
            acc -= gamma_i[i] * sign_d[i] * s * integ[i]
        vo[i] = acc
    for j in range(groups.shape[0]):
        v[j] = vo[groups[j]]
    for i in range(M):
        el[i] = y[i] - ym[i]
        yl[i] = y[i]
    yin = el if x2_e else yl
    h = dt / subs
    tmp = np.empty(nf)
    # robust modification (docs/kamali2017.md, "Robust modifications"): MOD_NONE skips it all
    upd = adapting
    en = 0.0
    if mod != 0:
        en = _norm(el)
        if mod == 4 and en <= dead_zone:
            upd = False                 # dead zone: no adaptation while ||e_k|| <= e0
    for sub in range(subs):
        if sub > 0:
            _filter_blocks(zv, zy, w)
        if upd:
            if mod == 0:
                for i in range(M):
                    e_i = el[i]
                    _update_row(i, -h * sign_d[i] * gamma[i] * e_i, h, e_i, cb, P)
            else:
                for i in range(M):
                    e_i = el[i]
                    _modified_update(i, -h * sign_d[i] * gamma[i] * e_i, h, e_i, cb, P, en)
                if mod == 3:
                    _project(theta, offs, integ, bounds)
        # filters: exact ZOH step of the controllable canonical form of 1/Lambda(s)
        _filter_step(zv, zy, phi, gam, vo, yin, tmp)
    return adapting


@njit
def kamali_catch_up(k_next, n, dt, cb):
    """Account for n control periods in which no step was computed (a late or lost state).

    The controller last computed step k_next - 1 and advanced over its own period;
    the next step it computes is k_next + n. Meanwhile the plant held
    v_o = cb.vo (zero-order hold) and the controller's last samples are
    e = cb.el, y = cb.yl. Over the elapsed h = n dt (from step counters):

    * filters H_M(s) (eq. (14)): n * subs exact ZOH sub-steps with v_o and y held;
    * robust integral (eq. (37)): + h_a |e| (rectangle rule, e held);
    * estimates (eq. (43)), row i with omega_i = [e, x_1, x_2, r, 1, v_o(i+1..M)]
      taken at the start of the gap (x_1, x_2 from the current filter states):

          delta theta_i = -sign(d_ai) Gamma_i e_i omega_i h_a / (1 + h_a Gamma_i |omega_i|^2)

      the backward-Euler step of eq. (43) for the relative-degree-one error model
      e(theta) = e_i + sign(d_ai) omega_i^T (theta - theta_i), solved in closed form
      (Sherman-Morrison). First order consistent with eq. (43) (it differs from
      forward Euler by O(h_a^2)) and bounded for any gap:
      |delta theta_i| <= |e_i| / |omega_i| (docs/kamali2017.md).

    h_a = n_a dt counts only the periods that still adapt (step < adapt_until),
    so the frozen baseline stops at the same step and the fixed law never adapts.
    A robust modification (cb.mod) acts over the gap as over a step: the leak
    (sigma, e_mod with |e| held) integrated exactly around the normalised
    step, projection at the end of the gap, the dead zone decided on e = cb.el
    (the error that starts the gap).
    Returns the number of adapting periods n_a.
    """
    (zv, zy, phi, gam, theta, offs, integ, sign_d, gamma, gamma_i, robust, boundary,
     adapt_until, use_y, x2_e, groups, w, vo, subs, el, yl, mod, mod_rate, dead_zone,
     bounds) = cb
    M = zv.shape[0]
    nf = zv.shape[1]
    P = w.shape[0] - M
    n_a = adapt_until - k_next
    if n_a > n:
        n_a = n
    if n_a < 0:
        n_a = 0
    upd = n_a > 0
    en = 0.0
    if mod != 0:
        en = _norm(el)
        if mod == 4 and en <= dead_zone:
            upd = False                 # dead zone on the error that starts the gap
    if upd:
        _filter_blocks(zv, zy, w)
        ha = n_a * dt
        for i in range(M):
            nw = 0.0
            for c in range(P):
                nw += w[c] * w[c]
            for c in range(i + 1, M):
                nw += vo[c] * vo[c]
            e_i = el[i]
            g = -ha * sign_d[i] * gamma[i] * e_i / (1.0 + ha * gamma[i] * nw)
            if mod == 0:
                _update_row(i, g, ha, e_i, cb, P)
            else:
                # leak integrated exactly over the gap around the normalised step
                _modified_update(i, g, ha, e_i, cb, P, en)
        if mod == 3:
            _project(theta, offs, integ, bounds)     # projection at the end of the gap
    yin = el if x2_e else yl
    tmp = np.empty(nf)
    for s in range(n * subs):
        _filter_step(zv, zy, phi, gam, vo, yin, tmp)
    return n_a


def filter_realisation(lam):
    """Companion form of 1/Lambda(s): z' = F z + g u, z = [w, w', ..., w^(nf-1)].

    With Lambda(s) w = u, the outputs s^q / Lambda(s) u = z_q, q = 0 .. nf-1,
    are the entries of H_M(s) u (eq. (14)).
    """
    lam = np.asarray(lam, dtype=float)
    lam = lam / lam[0]
    nf = lam.shape[0] - 1
    F = np.zeros((nf, nf))
    F[:-1, 1:] = np.eye(nf - 1)
    F[-1, :] = -lam[1:][::-1]
    g = np.zeros(nf)
    g[-1] = 1.0
    return F, g


def zoh(F, g, dt):
    """Exact zero-order-hold discretisation (phi, gam) of z' = F z + g u."""
    nf = F.shape[0]
    big = np.zeros((nf + 1, nf + 1))
    big[:nf, :nf] = F * dt
    big[:nf, nf] = g * dt
    ex = scipy.linalg.expm(big)
    return np.ascontiguousarray(ex[:nf, :nf]), np.ascontiguousarray(ex[:nf, nf])


def regressor_size(M: int, nf: int, Mr: int) -> int:
    """Length P of the base regressor [e, x1, x2, r, 1]."""
    return M + 2 * M * nf + Mr + 1


def nominal_matching(A, Ba, C, lam, a_m, samples: int = 64):
    """Plant-model matching gains of eq. (14)/(17) for the delay-free plant (A, B_a, C).

    Solves I - K1^T H(s) - (K2^T H(s) + K_e) G(s) = K_r W_m(s)^-1 G(s) with
    K_r = K_pa^-1 (K_pa = C B_a) in least squares over sample points s on a
    contour in the right half plane. Returns (Ke (M,M), K1 (M, M nf),
    K2 (M, M nf), Kr (M,M), residual). A small residual means exact matching.
    """
    A = np.asarray(A, float)
    Ba = np.asarray(Ba, float)
    C = np.asarray(C, float)
    M = C.shape[0]
    n = A.shape[0]
    lam = np.asarray(lam, float) / lam[0]
    nf = lam.shape[0] - 1
    Kpa = C @ Ba
    Kr = np.linalg.inv(Kpa)
    rows = []
    rhs = []
    s_pts = 0.5 + 2.0 * np.exp(1j * np.linspace(-np.pi / 2, np.pi / 2, samples))
    for s in s_pts:
        G = C @ np.linalg.solve(s * np.eye(n) - A, Ba)
        L = np.polyval(lam, s)
        S = np.vstack([s ** q * np.eye(M) for q in range(nf)])  # (M nf, M)
        Wm_inv = np.diag(s + np.asarray(a_m, float))
        R = L * np.eye(M) - Kr @ (L * Wm_inv @ G)   # = K1^T S + K2^T S G + L Ke G
        # unknown row vector per output i: [K1_i (M nf), K2_i (M nf), Ke_i (M)]
        Phi = np.hstack([S.T, (S @ G).T, L * G.T])  # (M, 2 M nf + M) acting on column form
        rows.append(Phi)
        rhs.append(R.T)
    Phi = np.vstack(rows)
    R = np.vstack(rhs)
    Phi_r = np.vstack([Phi.real, Phi.imag])
    R_r = np.vstack([R.real, R.imag])
    X, *_ = np.linalg.lstsq(Phi_r, R_r, rcond=None)   # (2 M nf + M, M), column i = row i
    resid = float(np.linalg.norm(Phi_r @ X - R_r) / max(1.0, np.linalg.norm(R_r)))
    K1 = X[:M * nf].T
    K2 = X[M * nf:2 * M * nf].T
    Ke = X[2 * M * nf:].T
    return Ke, K1, K2, Kr, resid


class KamaliController:
    """Estimates, filters and gains of eq. (35)-(37), (43); :meth:`step` is the per-step call."""

    def __init__(self, M: int, groups, Mr: int, lam, gamma, gamma_i, sign_d, dt_ns: int,
                 robust: str = 'abs', kind: str = 'adaptive', freeze_time: float = 0.0,
                 theta0: Optional[np.ndarray] = None, boundary: float = 0.0,
                 substeps: int = 1, modification: str = 'none',
                 sigma: Optional[float] = None, e_mod_nu: Optional[float] = None,
                 projection_bounds=None, dead_zone: Optional[float] = None):
        self.M = int(M)
        self.groups = np.asarray(groups, dtype=np.int64)
        self.Mr = int(Mr)
        self.dt_ns = int(dt_ns)
        self.dt = self.dt_ns / 1e9
        self.subs = int(substeps)
        if self.subs < 1:
            raise ValueError(f'controller.substeps: expected an integer >= 1, found {substeps}')
        F, g = filter_realisation(lam)
        self.nf = F.shape[0]
        # ZOH of one sub-step dt / subs (subs = 1: one period, as before)
        self.phi, self.gam = zoh(F, g, self.dt / self.subs)
        self.P = regressor_size(self.M, self.nf, self.Mr)
        sizes = [self.P + (self.M - 1 - i) for i in range(self.M)]
        self.offs = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.theta = np.zeros(int(self.offs[-1]))
        if theta0 is not None:
            self.theta[:] = theta0
        self.zv = np.zeros((self.M, self.nf))
        self.zy = np.zeros((self.M, self.nf))
        self.integ = np.zeros(self.M)
        self.sign_d = np.asarray(sign_d, dtype=float)
        self.gamma = np.asarray(gamma, dtype=float)
        self.gamma_i = np.asarray(gamma_i, dtype=float)
        self.kind = kind
        self.robust = ROBUST_NAMES[robust] if kind != 'fixed' else ROBUST_NONE
        self.use_y = kind == 'fixed'
        self.x2_e = False
        self.boundary = float(boundary)
        big = np.iinfo(np.int64).max
        if kind == 'adaptive':
            self.adapt_until = big
        elif kind == 'frozen':
            self.adapt_until = int(-((-round(freeze_time * 1e9)) // self.dt_ns))
        else:
            self.adapt_until = 0
        self.w = np.zeros(self.P + self.M)
        self.vo = np.zeros(self.M)
        self.el = np.zeros(self.M)     # e and y of the last computed step (catch-up)
        self.yl = np.zeros(self.M)
        self._set_modification(modification, sigma, e_mod_nu, projection_bounds, dead_zone)
        self.k = 0
        self._bundle: Optional[CtrlBundle] = None

    def _set_modification(self, modification, sigma, e_mod_nu, projection_bounds,
                          dead_zone) -> None:
        """Check and store the robust modification (docs/kamali2017.md, "Robust modifications")."""
        m = resolve_modification(modification, sigma, e_mod_nu, projection_bounds, dead_zone,
                                 self.estimate_names)
        self.modification = m.name
        self.mod = m.code
        self.mod_rate = m.rate
        self.dead_zone = m.e0
        self.bounds = m.bounds

    @property
    def estimate_names(self) -> List[str]:
        """Names of the estimate groups reported in ControllerStatus."""
        return [f'theta_{i + 1}' for i in range(self.M)] + ['robust_integral']

    def estimate_norms(self) -> np.ndarray:
        """||theta_i|| for each row and ||integral|e||| ."""
        out = [np.linalg.norm(self.theta[self.offs[i]:self.offs[i + 1]]) for i in range(self.M)]
        return np.array(out + [np.linalg.norm(self.integ)])

    def set_nominal(self, Ke, K1, K2, Kr) -> None:
        """Load model-matching gains (rows of [K_e, K_1, K_2, K_r, 0]) into theta."""
        for i in range(self.M):
            o = self.offs[i]
            row = np.concatenate([Ke[i], K1[i], K2[i], Kr[i], [0.0]])
            self.theta[o:o + self.P] = row

    @property
    def bundle(self) -> CtrlBundle:
        """The arrays and constants as one kernel argument (built at the first step)."""
        if self._bundle is None:
            self._bundle = CtrlBundle(*(getattr(self, f) for f in CtrlBundle._fields))
        return self._bundle

    def step(self, y, ym, r, v: Optional[np.ndarray] = None) -> np.ndarray:
        """Per-step function: command v_k (N) from y_k, y_m,k, r_k; advances the states."""
        if v is None:
            v = np.empty(self.groups.shape[0])
        kamali_step(self.k, self.dt, np.asarray(y, dtype=float), np.asarray(ym, dtype=float),
                    np.asarray(r, dtype=float), self.bundle, v)
        self.k += 1
        return v

    def advance_to(self, k: int) -> int:
        """Make k the next step to compute, accounting for the periods k - self.k skipped.

        Elapsed time from step counters only: (k - self.k) dt. The plant held
        v_o of the last computed step meanwhile; :func:`kamali_catch_up`
        advances the filters, the robust integral and the estimates over that
        time. k == self.k does nothing; k < self.k raises ValueError (a
        controller is never moved backwards). Returns the periods caught up.
        """
        k = int(k)
        if k < self.k:
            raise ValueError(f'controller: asked for step {k}, but steps up to {self.k - 1} '
                             f'are already computed (a controller does not go backwards)')
        n = k - self.k
        if n > 0:
            kamali_catch_up(self.k, n, self.dt, self.bundle)
            self.k = k
        return n
