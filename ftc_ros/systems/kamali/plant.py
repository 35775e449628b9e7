"""Linear MIMO plant with a time-varying state delay (Kamali 2017, eq. (1)).

    x'(t) = A x(t) + A_d x(t - d(t)) + B u(t) + B_f f(t),    y(t) = C x(t)

Integration over one control period [t_k, t_k + dt] with u_k held (zero-order
hold): classical fourth-order Runge-Kutta. The delayed state x(t - d(t)) at
each stage comes from a ring buffer of past grid values x_j with their
derivatives x'_j, interpolated by cubic Hermite polynomials (fourth-order
accurate for a smooth trajectory). Before t = 0 the state is the configured
history x_hist (constant). The plant integrator alone is therefore of order
4 in dt for a smooth input; the closed loop with a sampled controller is of
order 1 (the hold), which the convergence test checks.

The derivative stored for grid point k is the right derivative
f(t_k, x_k, u_k) (first RK4 stage); x(t) has a kink at each t_k where u
jumps, which limits the interpolation there to O(dt |u_k - u_{k-1}|).
The delay must satisfy d(t) >= dt (checked by ``ftc-ros check``), so every
delayed time lies in the already-computed past.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ...core.expr import VectorSignal
from ...core.jit import njit

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_BOUND = 2
STATUS_HISTORY = 3       # delay exceeds the history buffer
STATUS_FUTURE = 4        # delay shorter than dt: delayed time not yet computed

STATUS_TEXT = {
    STATUS_OK: 'ok',
    STATUS_NONFINITE: 'plant state became non-finite',
    STATUS_BOUND: 'plant state exceeded the divergence bound',
    STATUS_HISTORY: 'delay exceeded the history buffer (plant.delay_max too small)',
    STATUS_FUTURE: 'delay shorter than one control period',
}


@njit
def _delayed(tau, k, dt, ring_x, ring_dx, x_hist, out):
    """x(tau) for tau <= t_k by cubic Hermite interpolation of the ring buffer."""
    n = out.shape[0]
    cap = ring_x.shape[0]
    if tau < 0.0:
        for i in range(n):
            out[i] = x_hist[i]
        return STATUS_OK
    s = tau / dt
    j = int(math.floor(s))
    th = s - j
    if j >= k:
        if j > k or th > 1e-9:
            return STATUS_FUTURE
        j = k
        th = 0.0
    if j < k - cap + 2:
        return STATUS_HISTORY
    a = j % cap
    if th == 0.0:
        for i in range(n):
            out[i] = ring_x[a, i]
        return STATUS_OK
    b = (j + 1) % cap
    th2 = th * th
    th3 = th2 * th
    h00 = 2.0 * th3 - 3.0 * th2 + 1.0
    h10 = th3 - 2.0 * th2 + th
    h01 = -2.0 * th3 + 3.0 * th2
    h11 = th3 - th2
    for i in range(n):
        out[i] = (h00 * ring_x[a, i] + h10 * dt * ring_dx[a, i]
                  + h01 * ring_x[b, i] + h11 * dt * ring_dx[b, i])
    return STATUS_OK


@njit
def _deriv(x, xd, A, Ad, B, Bf, u, f, out):
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += A[i, j] * x[j] + Ad[i, j] * xd[j]
        for j in range(u.shape[0]):
            acc += B[i, j] * u[j]
        for j in range(f.shape[0]):
            acc += Bf[i, j] * f[j]
        out[i] = acc


#: the delay plant's arrays as one kernel argument (state, ring buffers, matrices, bound)
PlantBundle = namedtuple('PlantBundle', 'x ring_x ring_dx x_hist A Ad B Bf bound')


@njit
def delay_plant_step(k, dt_ns, pb, u, d3, f3):
    """Advance x from t_k to t_k + dt in place (RK4, u held). Returns a STATUS_* code.

    pb: the plant's :data:`PlantBundle` (x, ring buffers, history, matrices, bound).
    d3: (3,) delay at t_k, t_k + dt/2, t_k + dt; f3: (3, n_f) disturbance there.
    The ring buffer holds x_j and x'_j at slot j % capacity; slot k is filled
    here with x_k and its right derivative.
    """
    x, ring_x, ring_dx, x_hist, A, Ad, B, Bf, bound = pb
    n = x.shape[0]
    cap = ring_x.shape[0]
    dt = dt_ns / 1e9
    t0 = (k * dt_ns) / 1e9
    th = ((2 * k + 1) * dt_ns) / 2e9
    t1 = ((k + 1) * dt_ns) / 1e9
    slot = k % cap
    prev = (k - 1) % cap
    for i in range(n):
        ring_x[slot, i] = x[i]
        ring_dx[slot, i] = ring_dx[prev, i] if k > 0 else 0.0
    xd = np.empty(n)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xs = np.empty(n)
    st = _delayed(t0 - d3[0], k, dt, ring_x, ring_dx, x_hist, xd)
    if st != STATUS_OK:
        return st
    _deriv(x, xd, A, Ad, B, Bf, u, f3[0], k1)
    for i in range(n):
        ring_dx[slot, i] = k1[i]
        xs[i] = x[i] + 0.5 * dt * k1[i]
    st = _delayed(th - d3[1], k, dt, ring_x, ring_dx, x_hist, xd)
    if st != STATUS_OK:
        return st
    _deriv(xs, xd, A, Ad, B, Bf, u, f3[1], k2)
    for i in range(n):
        xs[i] = x[i] + 0.5 * dt * k2[i]
    _deriv(xs, xd, A, Ad, B, Bf, u, f3[1], k3)
    for i in range(n):
        xs[i] = x[i] + dt * k3[i]
    st = _delayed(t1 - d3[2], k, dt, ring_x, ring_dx, x_hist, xd)
    if st != STATUS_OK:
        return st
    _deriv(xs, xd, A, Ad, B, Bf, u, f3[2], k4)
    big = 0.0
    for i in range(n):
        x[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if not math.isfinite(x[i]):
            return STATUS_NONFINITE
        big = max(big, abs(x[i]))
    if big > bound:
        return STATUS_BOUND
    return STATUS_OK


@njit
def linear_output(C, x, y):
    """Y = C x (Kamali 2017, eq. (1))."""
    for i in range(C.shape[0]):
        acc = 0.0
        for j in range(C.shape[1]):
            acc += C[i, j] * x[j]
        y[i] = acc


class DelayPlant:
    """State and parameters of the delay plant; :meth:`step` is the per-step function."""

    def __init__(self, A, Ad, B, Bf, C, x0, x_hist, dt_ns, delay_max, bound=1e6):
        self.A = np.ascontiguousarray(A, dtype=float)
        self.Ad = np.ascontiguousarray(Ad, dtype=float)
        self.B = np.ascontiguousarray(B, dtype=float)
        self.Bf = np.ascontiguousarray(Bf, dtype=float)
        self.C = np.ascontiguousarray(C, dtype=float)
        self.n = self.A.shape[0]
        self.dt_ns = int(dt_ns)
        self.dt = self.dt_ns / 1e9
        cap = int(math.ceil(delay_max / self.dt)) + 4
        self.ring_x = np.zeros((cap, self.n))
        self.ring_dx = np.zeros((cap, self.n))
        self.x = np.array(x0, dtype=float)
        self.x_hist = np.array(x_hist, dtype=float)
        self.bound = float(bound)
        self.k = 0
        self.status = STATUS_OK
        #: the arrays as one kernel argument (they are changed in place, never replaced)
        self.bundle = PlantBundle(self.x, self.ring_x, self.ring_dx, self.x_hist, self.A,
                                  self.Ad, self.B, self.Bf, self.bound)

    def output(self) -> np.ndarray:
        """y_k = C x_k."""
        y = np.empty(self.C.shape[0])
        linear_output(self.C, self.x, y)
        return y

    def step(self, u, d3, f3) -> int:
        """Advance one control period with u held; returns the STATUS_* code."""
        self.status = delay_plant_step(self.k, self.dt_ns, self.bundle,
                                       np.asarray(u, dtype=float), d3, f3)
        self.k += 1
        return self.status


def make_plant(scn) -> DelayPlant:
    """The delay plant of eq. (1) at step 0."""
    return DelayPlant(scn.A, scn.Ad, scn.B, scn.Bf if scn.Bf.shape[1] else np.zeros((scn.n, 1)),
                      scn.C, scn.x0, scn.x_hist, scn.dt_ns, scn.delay_max, scn.bound)


def delay_vector(scn):
    """d(t) as a one-component vector signal (the plant's delay table)."""
    return VectorSignal([scn.delay.text])


def disturbance_vector(scn):
    """f(t), at least one component wide (a zero-width table still needs a column)."""
    # a zero-width disturbance still needs a (rows, 0) table; use one dummy channel
    return scn.disturbance if scn.disturbance.size else VectorSignal(['0'])
