"""Kalman updates for an output matrix H that selects state rows, in place and allocation-free.

The plant's filter measures the plate pose and the ball position: H = I[rows], so H P is rows
of P and the innovation covariance a sub-block of P plus R. These are the compiled replay's
steps (``replay_kernel``): the covariance prediction, the Joseph-form update with the gain from
a Cholesky solve, the steady-state filter's constant-gain update and the ball's NIS.
"""

from __future__ import annotations

from ballbal._numba import numba
import numpy as np

from ballbal.estimation.ekf import _backward_transposed, _forward

_jit = numba.njit(cache=True)
#: Outputs of the filter: the plate pose (5) and the ball position (2).
_M = 7


@_jit
def propagate(F, P, Q):
    """P <- F P F^T + Q (n, n) in place, symmetrised."""
    P[:, :] = F @ P @ F.T + Q
    n = P.shape[0]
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
def selection_update(x, P, z, rows, k, R, scratch):
    """Joseph-form update in place with the outputs ``rows[:k]`` (state rows, H = I[rows]).

    z (m,) holds the measurements of all outputs, indexed through ``out`` in ``scratch``; R (m, m)
    their noise covariance. Returns (nis, applied); x (n,) and P (n, n) are left unchanged when S
    is not positive definite. ``scratch`` = (A (n, n), K^T (m, n), L (m, m),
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
    # Joseph form (I - K H) P (I - K H)^T + K R K^T. With A = (I - K H) P = P - K (H P) it is
    # A + D K^T, D = K R - A H^T (n, k): two rank-k products, then symmetrised.
    K = np.ascontiguousarray(Kt[:k].T)
    HP = np.empty((k, n))
    R_used = np.empty((k, k))
    for a in range(k):
        HP[a] = P[rows[a]]
        for b in range(k):
            R_used[a, b] = R[out[a], out[b]]
    A[:, :] = P - K @ HP
    D = K @ R_used
    for i in range(n):
        for a in range(k):
            D[i, a] -= A[i, rows[a]]
    P[:, :] = A + D @ Kt[:k]
    for i in range(n):
        for c in range(i):
            v = 0.5 * (P[i, c] + P[c, i])
            P[i, c] = v
            P[c, i] = v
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
