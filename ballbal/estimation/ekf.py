"""Extended Kalman filter steps as pure functions: ``predict`` and ``update``.

The filter never owns a model. The caller passes the discrete transition as a callable

    ``transition(x, u) -> (x_next, F)``,  x, x_next of shape (n,), F = d x_next / d x of shape (n, n),

and the measurement as ``h(x) -> (m,)`` with its Jacobian ``H`` ((m, n) array, or a callable of x
giving one). The equations are those of thesis sect. 2.6 (eq. 2.18-2.24) with two changes for
numerical robustness: the covariance update is the Joseph form, and the gain is computed with a
linear solve, never with an explicit inverse of S.

Vectors are flat ``(n,)`` arrays (never ``(n, 1)`` columns). ``z=None`` means "no measurement in
this frame" (a dropped camera frame): ``update`` then returns the prior unchanged with
``applied=False``. A boolean ``mask`` of shape (m,) selects the output rows that are present
(e.g. the robot pose arrived, the ball did not); non-finite entries of z count as absent.

The matrix arithmetic runs in numba-compiled kernels: at n = 19 the per-call overhead of a dozen
numpy operations would otherwise dominate the step. The kernels ``propagate_covariance_kernel``,
``masked_update_kernel`` and ``innovation_kernel`` are public so that compiled code can fuse the
steps (see ``FilterModel.predict_update``); ``predict``/``update`` are the reference.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ballbal._numba import numba
import numpy as np

Transition = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
Measurement = Callable[[np.ndarray], np.ndarray]

_EMPTY_VECTOR = np.zeros(0)
_EMPTY_MATRIX = np.zeros((0, 0))
_EMPTY_VECTOR.flags.writeable = False
_EMPTY_MATRIX.flags.writeable = False


@dataclass(frozen=True, slots=True)
class UpdateResult:
    """Outcome of one measurement update.

    Attributes
    ----------
    x : (n,) posterior state (the prior if nothing was applied).
    P : (n, n) posterior covariance, symmetric positive definite.
    innovation : (k,) ``z - h(x_prior)`` on the k rows used (k = 0 when nothing was applied).
    S : (k, k) innovation covariance ``H P H^T + R`` on those rows.
    nis : squared Mahalanobis distance ``innovation^T S^-1 innovation`` (the normalised
        innovation squared, chi-square with k degrees of freedom for a consistent filter);
        NaN when nothing was applied.
    mask : (m,) bool, the output rows that were present.
    applied : whether the update was made: False without present rows, and False (prior kept,
        nis NaN) when rounding left S not positive definite.
    """

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    nis: float
    mask: np.ndarray
    applied: bool

    @property
    def mahalanobis(self) -> float:
        """Mahalanobis distance of the innovation, ``sqrt(nis)``."""
        return float(np.sqrt(self.nis))


@numba.njit(cache=True)
def propagate_covariance_kernel(F, P, Q):  # pragma: no cover - compiled
    """``F P F^T + Q`` (n, n), symmetrised."""
    P_next = F @ P @ F.T + Q
    return 0.5 * (P_next + P_next.T)


@numba.njit(cache=True)
def _cholesky(S):  # pragma: no cover - compiled
    """Lower Cholesky factor of S (k, k) and whether S was positive definite."""
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return L, False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, m):
            v = S[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    return L, True


@numba.njit(cache=True)
def _forward(L, B):  # pragma: no cover - compiled
    """B (k, c) <- L^-1 B in place (forward substitution)."""
    for i in range(L.shape[0]):
        for k in range(i):
            for j in range(B.shape[1]):
                B[i, j] -= L[i, k] * B[k, j]
        scale = 1.0 / L[i, i]
        for j in range(B.shape[1]):
            B[i, j] *= scale


@numba.njit(cache=True)
def _backward_transposed(L, B):  # pragma: no cover - compiled
    """B (k, c) <- L^-T B in place (back substitution with the transpose)."""
    for i in range(L.shape[0] - 1, -1, -1):
        for k in range(i + 1, L.shape[0]):
            for j in range(B.shape[1]):
                B[i, j] -= L[k, i] * B[k, j]
        scale = 1.0 / L[i, i]
        for j in range(B.shape[1]):
            B[i, j] *= scale


@numba.njit(cache=True)
def _joseph_update(x, P, y, H, R):  # pragma: no cover - compiled
    n = x.shape[0]
    m = y.shape[0]
    HP = H @ P  # (m, n); P is symmetric, so P H^T = HP^T
    S = HP @ H.T + R
    S = 0.5 * (S + S.T)
    L, ok = _cholesky(S)
    if not ok:  # S lost definiteness to rounding: skip the update rather than corrupt P
        return x, P, S, np.nan, False
    # K = P H^T S^-1 from two triangular solves with S = L L^T (S is never inverted):
    # W = L^-1 [HP | y]; then nis = |L^-1 y|^2 and K^T = L^-T (L^-1 HP).
    W = np.empty((m, n + 1))
    W[:, :n] = HP
    W[:, n] = y
    _forward(L, W)
    nis = 0.0
    for i in range(m):
        nis += W[i, n] * W[i, n]
    Kt = np.ascontiguousarray(W[:, :n])
    _backward_transposed(L, Kt)
    K = np.ascontiguousarray(Kt.T)
    x_post = x + K @ y
    # Joseph form (I - K H) P (I - K H)^T + K R K^T instead of (I - K H) P: it is a sum of two
    # symmetric positive semi-definite products, so rounding cannot make P indefinite, and it
    # stays right for a gain that is not exactly optimal. The short form subtracts nearly equal
    # numbers when a precise measurement (robot pose, 1 mm) meets a wide prior and can lose
    # definiteness.
    I_KH = -K @ H
    for i in range(n):
        I_KH[i, i] += 1.0
    P_post = I_KH @ P @ I_KH.T + K @ R @ K.T
    P_post = 0.5 * (P_post + P_post.T)
    return x_post, P_post, S, nis, True


def predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, transition: Transition,
            Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Propagate the estimate over one frame (thesis eq. 2.18-2.19).

    Parameters
    ----------
    x : (n,) state estimate at frame k-1 (float arrays throughout).
    P : (n, n) its covariance.
    u : (n_u,) input held over the frame.
    transition : ``transition(x, u) -> (x_next (n,), F (n, n))``, the discrete model and its
        state Jacobian at ``(x, u)``.
    Q : (n, n) process noise covariance over the frame.

    Returns
    -------
    x_pred : (n,) ``x_next`` as the transition returned it.
    P_pred : (n, n) ``F P F^T + Q``, symmetrised.
    """
    x_next, F = transition(x, u)
    return x_next, propagate_covariance_kernel(np.ascontiguousarray(F, dtype=float),
                                               np.ascontiguousarray(P, dtype=float),
                                               np.ascontiguousarray(Q, dtype=float))


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray | None, h: Measurement | None,
           H: np.ndarray | Callable[[np.ndarray], np.ndarray], R: np.ndarray,
           mask: np.ndarray | None = None) -> UpdateResult:
    """Fuse a measurement (thesis eq. 2.20-2.24, Joseph form).

    Parameters
    ----------
    x : (n,) prior state.
    P : (n, n) prior covariance.
    z : (m,) measurement, or None for "no measurement" (returns the prior, ``applied=False``).
    h : ``h(x) -> (m,)`` measurement function; None for the linear ``H @ x``.
    H : (m, n) measurement Jacobian, or a callable ``H(x) -> (m, n)`` evaluated at the prior.
    R : (m, m) measurement noise covariance.
    mask : (m,) bool rows present; None for all. Rows whose z is not finite are dropped too.

    Returns
    -------
    UpdateResult with the posterior, the innovation, S and the NIS on the rows used.
    """
    x = np.ascontiguousarray(x, dtype=float)
    P = np.ascontiguousarray(P, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    if z is None:
        return _unchanged(x, P, np.zeros(R.shape[0], dtype=bool))
    z = np.asarray(z, dtype=float)
    present = np.isfinite(z)
    if mask is not None:
        present &= mask
    H_full = np.asarray(H(x) if callable(H) else H, dtype=float)
    predicted = H_full @ x if h is None else np.asarray(h(x), dtype=float)
    x_post, P_post, y, S, nis, ok = masked_update_kernel(x, P, z, predicted, H_full, R, present)
    if not ok:
        return UpdateResult(x, P, y, S, nis, present, False)
    return UpdateResult(x_post, P_post, y, S, nis, present, True)


@numba.njit(cache=True)
def masked_update_kernel(x, P, z, predicted, H, R, present):  # pragma: no cover - compiled
    """Joseph update on the rows where ``present`` (m,) is True.

    Returns x (n,), P (n, n), innovation (k,), S (k, k), nis and whether it was applied.
    """
    rows = np.flatnonzero(present)
    k = rows.shape[0]
    if k == 0:
        return x, P, np.zeros(0), np.zeros((0, 0)), np.nan, False
    if k == z.shape[0]:
        y = z - predicted
        x_post, P_post, S, nis, ok = _joseph_update(x, P, y, np.ascontiguousarray(H), R)
        return x_post, P_post, y, S, nis, ok
    y = np.empty(k)
    H_used = np.empty((k, H.shape[1]))
    R_used = np.empty((k, k))
    for a in range(k):
        y[a] = z[rows[a]] - predicted[rows[a]]
        H_used[a] = H[rows[a]]
        for b in range(k):
            R_used[a, b] = R[rows[a], rows[b]]
    x_post, P_post, S, nis, ok = _joseph_update(x, P, y, H_used, R_used)
    return x_post, P_post, y, S, nis, ok


def innovation(P: np.ndarray, z: np.ndarray, z_predicted: np.ndarray, H: np.ndarray,
               R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Innovation, its covariance and NIS without updating (for a gate before the update).

    Parameters
    ----------
    P : (n, n) prior covariance.
    z : (k,) measurement of the rows in question. z_predicted : (k,) ``h(x_prior)`` of them.
    H : (k, n) Jacobian of those rows. R : (k, k) their noise covariance.

    Returns
    -------
    innovation (k,), S (k, k), nis (float, squared Mahalanobis distance).
    """
    y = np.asarray(z, dtype=float) - z_predicted
    S, nis = innovation_kernel(np.asarray(P, dtype=float), y, np.asarray(H, dtype=float),
                                np.asarray(R, dtype=float))
    return y, S, nis


@numba.njit(cache=True)
def innovation_kernel(P, y, H, R):  # pragma: no cover - compiled
    """S = H P H^T + R (k, k) and the NIS of innovation y (k,); NIS = inf if S is not PD."""
    S = H @ P @ H.T + R
    S = 0.5 * (S + S.T)
    L, ok = _cholesky(S)
    if not ok:
        return S, np.inf
    w = y.copy().reshape((-1, 1))
    _forward(L, w)
    nis = 0.0
    for i in range(w.shape[0]):
        nis += w[i, 0] * w[i, 0]
    return S, nis


def _unchanged(x: np.ndarray, P: np.ndarray, mask: np.ndarray) -> UpdateResult:
    return UpdateResult(x, P, _EMPTY_VECTOR, _EMPTY_MATRIX, float("nan"), mask, False)
