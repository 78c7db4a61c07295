"""O(T) solves of symmetric positive definite block-tridiagonal systems, optionally with a dense border.

The normal equations of the trajectory problem couple only neighbouring samples, so H is block tridiagonal
with m x m blocks (m = 3, or 6 with a per-sample bias). It is written into LAPACK's symmetric band storage
(half bandwidth u = 2m - 1) and factorised by ``scipy.linalg.solveh_banded`` (banded Cholesky, O(T m³) time
and O(T m²) memory). A constant gyro bias adds a dense border of k = 3 columns that every sample couples to;
it is eliminated with a Schur complement, which costs k extra right-hand sides of the same banded solve.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solveh_banded

Array = NDArray[np.float64]


def to_band(diag_blocks: Array, upper_blocks: Array) -> Array:
    """Symmetric band storage (upper form) of a block-tridiagonal matrix.

    Args:
        diag_blocks: (T, m, m) symmetric diagonal blocks H[t, t].
        upper_blocks: (T-1, m, m) off-diagonal blocks H[t, t+1].
    Returns:
        (2m, T m) array ``ab`` with ab[u + i - j, j] = H[i, j] for i <= j, u = 2m - 1.
    """
    T, m, _ = diag_blocks.shape
    u = 2 * m - 1
    ab = np.zeros((u + 1, T * m))
    for k in range(m):
        for col in range(k, m):
            ab[u + k - col, col::m] = diag_blocks[:, k, col]
    for k in range(m):
        for col in range(m):
            ab[m - 1 + k - col, m + col :: m] = upper_blocks[:, k, col]
    return ab


def solve_band(ab: Array, rhs: Array) -> Array:
    """Solve H x = rhs with H in the upper band form of :func:`to_band` (ab is overwritten).

    Args:
        ab: (u + 1, n) band storage of an SPD matrix.
        rhs: (n,) or (n, k).
    Returns:
        x with the shape of rhs.
    """
    return solveh_banded(ab, rhs, overwrite_ab=True, overwrite_b=False, check_finite=False)


def solve_bordered(
    ab: Array, border: Array, corner: Array, rhs_x: Array, rhs_b: Array
) -> tuple[Array, Array]:
    """Solve [[H, C], [C^T, D]] [x; y] = [rhs_x; rhs_b] with H banded, via the Schur complement on y.

    S = D - C^T H^{-1} C,  y = S^{-1} (rhs_b - C^T H^{-1} rhs_x),  x = H^{-1} (rhs_x - C y).

    Args:
        ab: band storage of H (n x n), overwritten.
        border: (n, k) C.
        corner: (k, k) D.
        rhs_x: (n,); rhs_b: (k,).
    Returns:
        x (n,), y (k,).
    """
    sol = solve_band(ab, np.column_stack([rhs_x, border]))
    hx, hc = sol[:, 0], sol[:, 1:]
    schur = corner - border.T @ hc
    y = np.linalg.solve(schur, rhs_b - border.T @ hx)
    return hx - hc @ y, y
