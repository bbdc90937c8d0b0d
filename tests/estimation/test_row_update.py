"""The compiled replay's structured steps against the dense formulas, on random data.

``row_update.propagate`` skips the zero entries of F and ``selection_update`` applies the
Joseph form with H a row selection to one triangle of P: both must give what the dense
``F P F^T + Q`` and ``ekf.update`` with the full H give, to round-off.
"""

from __future__ import annotations

import numpy as np
import pytest

from ballbal.estimation import ekf
from ballbal.estimation.row_update import propagate, selection_update

N = 20


def _covariance(rng: np.random.Generator, n: int = N) -> np.ndarray:
    G = rng.standard_normal((n, n))
    P = G @ G.T / n + 0.1 * np.eye(n)
    return 0.5 * (P + P.T)


def _plant_like_jacobian(rng: np.random.Generator) -> np.ndarray:
    """A random F with the plant's pattern: each robot row couples its axis' pose, rate and
    acceleration, the ball rows are dense, the robot rows do not read the ball."""
    F = np.zeros((N, N))
    for axis in range(5):
        rows = [axis, 5 + axis, 10 + axis]
        F[np.ix_(rows, rows)] = rng.standard_normal((3, 3))
    F[15:] = rng.standard_normal((N - 15, N))
    F[15:, 3] = 0.0  # zeros in the ball rows too
    return F + np.eye(N)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("sparse", [True, False])
def test_propagate_equals_the_dense_product(seed, sparse):
    rng = np.random.default_rng(seed)
    F = _plant_like_jacobian(rng) if sparse else rng.standard_normal((N, N))
    P, Q = _covariance(rng), 0.01 * _covariance(rng)
    dense = F @ P @ F.T + Q
    out = P.copy()
    propagate(F, out, Q, np.full((N, N), np.nan), np.full(N, np.nan))
    np.testing.assert_allclose(out, 0.5 * (dense + dense.T), rtol=1e-12,
                               atol=1e-12 * np.abs(dense).max())
    assert np.array_equal(out, out.T)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("rows", [[0, 1, 2, 3, 4, 15, 16], [0, 1, 2, 3, 4], [15, 16], [16]])
def test_selection_update_equals_the_dense_joseph_update(seed, rows):
    rng = np.random.default_rng(seed)
    m = 7
    P = _covariance(rng)
    x = rng.standard_normal(N)
    R = 0.05 * _covariance(rng, m)
    # outputs: the plate pose (state rows 0-4) and the ball position (15, 16)
    state_row = np.array([0, 1, 2, 3, 4, 15, 16])
    out = np.array([int(np.flatnonzero(state_row == r)[0]) for r in rows])
    z = np.full(m, np.nan)
    z[out] = x[rows] + rng.standard_normal(len(rows))
    H = np.zeros((m, N))
    H[np.arange(m), state_row] = 1.0
    reference = ekf.update(x, P, z, None, H, R)
    k = len(rows)
    rows_k, out_k = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    rows_k[:k], out_k[:k] = rows, out
    scratch = (np.full((N, N), np.nan), np.zeros((m, N)), np.zeros((m, m)), np.zeros((2, m)),
               out_k)
    x_post, P_post = x.copy(), P.copy()
    nis, applied = selection_update(x_post, P_post, z, rows_k, k, R, scratch)
    assert applied
    np.testing.assert_allclose(nis, reference.nis, rtol=1e-12)
    np.testing.assert_allclose(x_post, reference.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(P_post, reference.P, rtol=1e-12,
                               atol=1e-12 * np.abs(reference.P).max())
    assert np.array_equal(P_post, P_post.T)
