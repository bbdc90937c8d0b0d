"""Kalman updates for an output matrix H that selects state rows, in place and allocation-free.

The plant's filter measures the plate pose and the ball position: H = I[rows], so H P is rows
of P and the innovation covariance a sub-block of P plus R. These are the compiled replay's
steps (``replay_kernel``): the covariance prediction, the Joseph-form update with the gain from
a Cholesky solve, the steady-state filter's constant-gain update and the ball's NIS.

They allocate nothing and call no BLAS: at n = 20 the dense products ``F @ P @ F.T`` and the
temporaries of the Joseph form cost more in calls and allocations than in arithmetic. Measured
(CPU per call, a numba driver looping 20,000 times, basketball run): the prediction 2.9 -> 1.8
us (F has 98 of 400 entries non-zero), the update of 7 outputs 4.7 -> 2.3 us and of 5 outputs
4.2 -> 1.7 us; the estimator step of ``simulate`` 26 -> 16 us per frame.
"""

from __future__ import annotations

from ballbal._numba import numba
import numpy as np

from ballbal.estimation.ekf import _backward_transposed, _forward
from ballbal.model.stack import stack_buffer

_jit = numba.njit(cache=True)
#: Outputs of the filter: the plate pose (5) and the ball position (2).
_M = 7
#: Entries of the innovation covariance of all outputs (a literal for ``stack_buffer``).
_M2 = _M * _M


@_jit
def propagate(F, P, Q, W, row):
    """P <- F P F^T + Q (n, n) in place, symmetrised; W (>= n, n) and row (n,) are scratch.

    Both products are sums of rows scaled by the entries of F and skip its zero entries: the
    plant's F has three per robot row (its axis' pose, rate and acceleration) and 8-14 per ball
    row, about a quarter of the dense products. W takes the rows of F P as its columns, W =
    (F P)^T, then P gets the rows of F W = (F P F^T)^T, which the symmetrisation makes P.
    """
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            row[j] = 0.0
        for c in range(n):
            s = F[i, c]
            if s != 0.0:
                for j in range(n):
                    row[j] += s * P[c, j]
        for j in range(n):
            W[j, i] = row[j]
    for i in range(n):
        for j in range(n):
            row[j] = Q[i, j]
        for c in range(n):
            s = F[i, c]
            if s != 0.0:
                for j in range(n):
                    row[j] += s * W[c, j]
        for j in range(n):
            P[i, j] = row[j]
    for i in range(n):
        for c in range(i):
            v = 0.5 * (P[i, c] + P[c, i])
            P[i, c] = v
            P[c, i] = v


@_jit
def cholesky_inplace(L, k):
    """L[:k, :k] (holding S in its lower triangle) <- its lower Cholesky factor; False if S is
    not positive definite."""
    for j in range(k):
        d = L[j, j]
        for a in range(j):
            d -= L[j, a] * L[j, a]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, k):
            v = L[i, j]
            for a in range(j):
                v -= L[i, a] * L[j, a]
            L[i, j] = v / d
    return True


@_jit
def selection_update(x, P, z, rows, k, R, scratch, covariance=True):
    """Joseph-form update in place with the outputs ``rows[:k]`` (state rows, H = I[rows]);
    ``covariance=False`` updates x alone (P is left as it was).

    z (m,) holds the measurements of all outputs, indexed through ``out`` in ``scratch``; R (m, m)
    their noise covariance. Returns (nis, applied); x (n,) and P (n, n) are left unchanged when S
    is not positive definite. P must be symmetric (as ``propagate`` leaves it). ``scratch`` =
    (A (>= 2 k, n), K^T (m, n), L (m, m),
    innovation and its whitened form (2, m), output indices (m,)) with the output index of each
    used row in its last array.
    """
    A, Kt, L, yw, out = scratch
    y, w = yw[0], yw[1]
    n = x.shape[0]
    for a in range(k):
        for b in range(a + 1):
            L[a, b] = 0.5 * (P[rows[a], rows[b]] + P[rows[b], rows[a]]) + 0.5 * (
                R[out[a], out[b]] + R[out[b], out[a]])
    if not cholesky_inplace(L, k):
        return np.nan, False
    # K^T = S^-1 H P from two triangular solves (S = L L^T is never inverted); nis = |L^-1 y|^2
    for a in range(k):
        y[a] = z[out[a]] - x[rows[a]]
        for c in range(n):
            Kt[a, c] = P[rows[a], c]
    nis = 0.0
    for a in range(k):
        v = y[a]
        for b in range(a):
            v -= L[a, b] * w[b]
        w[a] = v / L[a, a]
        nis += w[a] * w[a]
    _forward(L[:k, :k], Kt[:k])
    _backward_transposed(L[:k, :k], Kt[:k])
    for c in range(n):
        v = 0.0
        for a in range(k):
            v += Kt[a, c] * y[a]
        x[c] += v
    if not covariance:
        return nis, True
    # Joseph form (I - K H) P (I - K H)^T + K R K^T. With A = (I - K H) P = P - K (H P) it is
    # P - K (H P) + D K^T, D = K R - A H^T = K (R + H P H^T) - P H^T (n, k), two rank-k
    # corrections of P. P is symmetric (P H^T = (H P)^T): the rows H P (kept in A[:k] before P
    # changes) give D^T (in A[k:2k]) as sums of the rows of K^T, and the corrections are
    # applied to the lower triangle, then mirrored.
    HP, Dt = A[:k], A[k:2 * k]
    S = stack_buffer(_M2)
    for a in range(k):
        for c in range(n):
            HP[a, c] = P[rows[a], c]
    for b in range(k):
        for a in range(k):
            S[b * _M + a] = R[out[b], out[a]] + HP[b, rows[a]]
    for a in range(k):
        d = Dt[a]
        for c in range(n):
            d[c] = -HP[a, c]
        for b in range(k):
            s = S[b * _M + a]
            for c in range(n):
                d[c] += s * Kt[b, c]
    for i in range(n):
        for a in range(k):
            g, e = Dt[a, i], Kt[a, i]
            for c in range(i + 1):
                P[i, c] += g * Kt[a, c] - e * HP[a, c]
    for i in range(n):
        for c in range(i):
            P[c, i] = P[i, c]
    return nis, True


@_jit
def constant_gain_update(x, z, state_row, gains, innovation):
    """x (n,) += the steady-state gain of z's pattern (robot pose, ball, both) times the
    innovation; a robot pose counts as present when all its rows are."""
    robot = True
    for r in range(5):
        robot = robot and np.isfinite(z[r])
    ball = np.isfinite(z[5]) and np.isfinite(z[6])
    pattern = int(robot) + 2 * int(ball)
    if pattern == 0:
        return
    for r in range(_M):
        present = robot if r < 5 else ball
        innovation[r] = z[r] - x[state_row[r]] if present else 0.0
    G = gains[pattern - 1]
    first, stop = (0 if robot else 5), (_M if ball else 5)  # the columns of absent outputs are 0
    for i in range(x.shape[0]):
        v = 0.0
        for r in range(first, stop):
            v += G[i, r] * innovation[r]
        x[i] += v


@_jit
def ball_nis(P, y, rows, R_ball):
    """NIS of the ball innovation y (2,) with S = P[rows, rows] + R_ball (2, 2); inf if S is not
    positive definite."""
    s00 = P[rows[0], rows[0]] + R_ball[0, 0]
    s10 = 0.5 * (P[rows[1], rows[0]] + P[rows[0], rows[1]]) + 0.5 * (R_ball[1, 0] + R_ball[0, 1])
    s11 = P[rows[1], rows[1]] + R_ball[1, 1]
    if not s00 > 0.0:
        return np.inf
    l00 = np.sqrt(s00)
    l10 = s10 / l00
    d = s11 - l10 * l10
    if not d > 0.0:
        return np.inf
    w0 = y[0] / l00
    w1 = (y[1] - l10 * w0) / np.sqrt(d)
    return w0 * w0 + w1 * w1
