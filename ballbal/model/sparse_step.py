"""The discrete linear plant ``x+ = A_d x + B_d u`` in compressed-row form, for hot loops.

The linearised plant's matrices over a frame are sparse: the robot inner loop couples each
axis' three states only and the ball rows read a few robot states (A_d: 76 of 400 entries
non-zero for the 20-state model, B_d: 23 of 100). A dense step is a chain of 25 dependent
additions per row; the compressed form multiplies the non-zeros only (~5x less work, and short
chains). ``sparse_affine`` packs ``[A_d | B_d]`` once; ``sparse_affine_step`` applies it in
place without allocating.
"""

from __future__ import annotations

from ballbal._numba import numba
import numpy as np

from ballbal.model.stack import stack_buffer

#: Longest state + input vector the compiled step handles (20 states, 5 inputs).
MAX_STATE_AND_INPUT = 32


def sparse_affine(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compressed rows of ``[a | b]`` for a (n, n), b (n, m), n + m <= 32.

    Returns
    -------
    (row_start (n + 1,) int64, column (nnz,) int64, value (nnz,)): row i's non-zeros are
    ``value[row_start[i]:row_start[i + 1]]`` at columns ``column[...]`` of ``[x; u]``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or b.ndim != 2 or b.shape[0] != a.shape[0]:
        raise ValueError(f"need a (n, n) and b (n, m), got {a.shape} and {b.shape}")
    if a.shape[0] + b.shape[1] > MAX_STATE_AND_INPUT:
        raise ValueError(f"n + m must be <= {MAX_STATE_AND_INPUT}, got {a.shape[0] + b.shape[1]}")
    full = np.hstack([a, b])
    rows, columns = np.nonzero(full)
    row_start = np.searchsorted(rows, np.arange(a.shape[0] + 1)).astype(np.int64)
    return row_start, columns.astype(np.int64), np.ascontiguousarray(full[rows, columns])


@numba.njit(cache=True)
def sparse_affine_step(x, u, row_start, column, value):
    """x (n,) <- A_d x + B_d u in place, from ``sparse_affine``'s packing; u (m,)."""
    n, m = x.shape[0], u.shape[0]
    v = stack_buffer(32)
    for i in range(n):
        v[i] = x[i]
    for i in range(m):
        v[n + i] = u[i]
    for i in range(n):
        acc = 0.0
        for p in range(row_start[i], row_start[i + 1]):
            acc += value[p] * v[column[p]]
        x[i] = acc
