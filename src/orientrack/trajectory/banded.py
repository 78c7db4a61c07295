"""O(T) solves of symmetric positive definite block-tridiagonal systems, optionally with a dense border.

The normal equations of the trajectory problem couple only neighbouring samples, so H is block tridiagonal
with m x m blocks (m = 3, or 6 with a per-sample bias). It is written into LAPACK's symmetric band storage
(half bandwidth 2m - 1) and factorised by LAPACK ``pbsv`` (banded Cholesky, the routine behind
``scipy.linalg.solveh_banded``; O(T m³) time and O(T m²) memory). A constant gyro bias adds a dense
border of k = 3 columns that every sample couples to; it is eliminated with a Schur complement, which costs
k extra forward substitutions with the same banded Cholesky factor (``pbtrf`` + ``tbtrs``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import get_lapack_funcs

Array = NDArray[np.float64]

_CHUNK_ENTRIES = 12288  # block rows x samples per pass of to_band: 4096 samples of 3x3 blocks, 2048 of 6x6

_pbsv, _pbtrf, _tbtrs = get_lapack_funcs(("pbsv", "pbtrf", "tbtrs"), dtype=np.float64)


def block_bandwidth(upper_pattern: NDArray[np.bool_]) -> int:
    """Lower bandwidth of a block-tridiagonal matrix whose off-diagonal blocks have this sparsity pattern.

    Args:
        upper_pattern: (m, m) bool, True where H[t, t+1][i, j] can be nonzero for some t.
    Returns:
        kd: H[i, j] = 0 whenever i - j > kd (at most 2m - 1; m - 1 when the blocks are diagonal-only).
    """
    m = upper_pattern.shape[0]
    rows, cols = np.nonzero(upper_pattern)  # H[t, t+1][col, k] lands at band row m + k - col
    return max(m - 1, int(np.max(m + cols - rows))) if rows.size else m - 1


def to_band(
    diag_blocks: Array,
    upper_blocks: Array,
    diag_scale: float = 1.0,
    bandwidth: int | None = None,
    order: NDArray[np.intp] | None = None,
) -> Array:
    """Symmetric band storage (LAPACK lower form, Fortran order) of a block-tridiagonal matrix.

    Args:
        diag_blocks: (m, m, T) component-major symmetric diagonal blocks, diag_blocks[:, :, t] = H[t, t].
        upper_blocks: (m, m, T-1) off-diagonal blocks, upper_blocks[:, :, t] = H[t, t+1].
        diag_scale: the diagonal of H is multiplied by this (Levenberg-Marquardt damping 1 + λ).
        bandwidth: kd, the lower bandwidth to store (default 2m - 1, the full block band); entries further
            from the diagonal must be zero (:func:`block_bandwidth` finds kd from the blocks' pattern).
        order: (m,) permutation of the per-sample components: component k of sample t is stored at position
            m t + k of H = the blocks' component order[k] (default: as given). The same matrix as permuting
            the blocks first (``diag_blocks[np.ix_(order, order)]``), without the copies.
    Returns:
        (kd + 1, T m) array ``ab`` with ab[i - j, j] = H[i, j] for 0 <= i - j <= kd (the lower form is
        measurably faster in LAPACK's unblocked band Cholesky than the upper one).
    """
    m, _, T = diag_blocks.shape
    kd = 2 * m - 1 if bandwidth is None else int(bandwidth)
    if not m - 1 <= kd <= 2 * m - 1:
        raise ValueError(f"expected bandwidth in [{m - 1}, {2 * m - 1}] for {m}x{m} blocks, got {kd}")
    o = range(m) if order is None else [int(k) for k in order]
    ab = np.empty((kd + 1, T * m), order="F")
    # ab in memory is (T, m, kd + 1) C-ordered: ab_rows[t, col, r] = H[m t + col + r, m t + col]. A chunk of
    # samples is first gathered from the component-major blocks into a small (m, kd + 1, n) buffer with
    # contiguous writes, then transposed into ab in one copy: faster than writing each block entry with a
    # stride of m (kd + 1) doubles (6 instead of 9 ms for 6x6 blocks, kd = 8, on 57k samples).
    ab_rows = ab.T.reshape(T, m, kd + 1)
    chunk = max(1, _CHUNK_ENTRIES // m)
    buffer = np.zeros((m, kd + 1, min(chunk, T)))  # entries no block reaches (kd = 2m - 1) stay 0
    for lo in range(0, T, chunk):
        hi = min(lo + chunk, T)
        part = buffer[:, :, : hi - lo]
        up = min(hi, T - 1) - lo  # blocks H[t, t+1] of this chunk
        for col in range(m):
            if diag_scale != 1.0:
                np.multiply(diag_blocks[o[col], o[col], lo:hi], diag_scale, out=part[col, 0])
            else:
                part[col, 0] = diag_blocks[o[col], o[col], lo:hi]
            for k in range(col + 1, m):
                part[col, k - col] = diag_blocks[o[k], o[col], lo:hi]
            for k in range(m):
                # H[t+1, t][k, col] = H[t, t+1][col, k], at row m(t+1) + k, column m t + col.
                if m + k - col <= kd:
                    part[col, m + k - col, : max(up, 0)] = upper_blocks[o[col], o[k], lo : lo + max(up, 0)]
                    part[col, m + k - col, max(up, 0) :] = 0.0  # past the last sample
        ab_rows[lo:hi] = part.transpose(2, 0, 1)
    return ab


def solve_band(ab: Array, rhs: Array, overwrite_rhs: bool = False) -> Array:
    """Solve H x = rhs with H in the band form of :func:`to_band` (ab is overwritten).

    Args:
        ab: (2m, n) band storage of an SPD matrix.
        rhs: (n,) or (n, k) (Fortran order avoids a copy).
        overwrite_rhs: let LAPACK overwrite rhs.
    Returns:
        x with the shape of rhs.
    Raises:
        np.linalg.LinAlgError: H is not positive definite.
    """
    _, x, info = _pbsv(ab, rhs, lower=1, overwrite_ab=1, overwrite_b=int(overwrite_rhs))
    if info != 0:
        raise np.linalg.LinAlgError(f"banded Cholesky failed (LAPACK pbsv info={info})")
    return x


def solve_bordered(ab: Array, packed: Array, corner: Array, rhs_b: Array) -> tuple[Array, Array]:
    """Solve [[H, C], [C^T, D]] [x; y] = [rhs_x; rhs_b] with H banded, via the Schur complement on y.

    S = D - C^T H^{-1} C,  y = S^{-1} (rhs_b - C^T H^{-1} rhs_x),  x = H^{-1} (rhs_x - C y).

    Args:
        ab: band storage of H (n x n), overwritten.
        packed: (n, k + 1) Fortran-ordered [rhs_x, C], overwritten (callers build it in place: no copy of the
            border).
        corner: (k, k) D; rhs_b: (k,).
    Returns:
        x (n,), y (k,).
    """
    # Factor H = L Lᵀ once; only forward substitutions for the k border columns (Cᵀ H⁻¹ C = (L⁻¹C)ᵀ(L⁻¹C)),
    # and a single backward substitution for x: k + 2 triangular sweeps instead of pbsv's 2 (k + 1).
    factor, info = _pbtrf(ab, lower=1, overwrite_ab=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"banded Cholesky failed (LAPACK pbtrf info={info})")
    Y, info = _tbtrs(factor, packed, uplo="L", trans="N", overwrite_b=1)  # [L⁻¹ rhs_x, L⁻¹ C]
    if info != 0:
        raise np.linalg.LinAlgError(f"banded triangular solve failed (LAPACK tbtrs info={info})")
    # einsum, not BLAS: threaded BLAS on these thin products costs more in thread overhead than it saves.
    ct_sol = np.einsum("nk,nl->kl", Y[:, 1:], Y)  # [C^T H^{-1} rhs_x, C^T H^{-1} C]
    schur = corner - ct_sol[:, 1:]
    y = np.asarray(np.linalg.solve(schur, rhs_b - ct_sol[:, 0]), dtype=np.float64)
    z = Y[:, :1] - np.einsum("nk,k->n", Y[:, 1:], y)[:, None]  # L⁻¹ (rhs_x - C y)
    x, info = _tbtrs(factor, z, uplo="L", trans="T", overwrite_b=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"banded triangular solve failed (LAPACK tbtrs info={info})")
    return x[:, 0], y


def inverse_diagonal_blocks(
    diag_blocks: Array, upper_blocks: Array, border: Array | None = None, corner: Array | None = None
) -> Array:
    """The diagonal blocks of H⁻¹ for a symmetric positive definite block-tridiagonal H, optionally bordered.

    The block recursion of the factorisation H = L S Lᵀ (L unit block-bidiagonal): forward
    S_0 = A_0, S_t = A_t - U_{t-1}ᵀ S_{t-1}⁻¹ U_{t-1}; backward Σ_{T-1} = S_{T-1}⁻¹,
    Σ_t = S_t⁻¹ + G_t Σ_{t+1} G_tᵀ with G_t = S_t⁻¹ U_t. O(T m³), one Python step per sample (about 10-20 µs).
    With a border [[H, C], [Cᵀ, D]], the per-sample marginals of the whole inverse:
    Σ_t + W_t (D - Cᵀ W)⁻¹ W_tᵀ, W = H⁻¹ C.

    Args:
        diag_blocks: (m, m, T) component-major diagonal blocks H[t, t].
        upper_blocks: (m, m, T-1) H[t, t+1].
        border: (m, k, T) coupling of each sample's states to k border states, or None.
        corner: (k, k) the border states' block D (with ``border``).
    Returns:
        (T, m, m) covariance blocks (the marginal covariance of each sample's states under the Gaussian with
        information matrix H).
    Raises:
        np.linalg.LinAlgError: H (or the border's Schur complement) is not positive definite.
    """
    A = np.ascontiguousarray(np.moveaxis(diag_blocks, -1, 0))
    U = np.ascontiguousarray(np.moveaxis(upper_blocks, -1, 0))
    T, m, _ = A.shape
    S_inv = np.empty((T, m, m))
    G = np.empty((max(T - 1, 0), m, m))
    S = A[0]
    for t in range(T):
        if t > 0:
            S = A[t] - U[t - 1].T @ G[t - 1]
        c = np.linalg.cholesky(S)  # raises LinAlgError when S is not positive definite
        c_inv = np.linalg.inv(c)
        S_inv[t] = c_inv.T @ c_inv
        if t < T - 1:
            G[t] = S_inv[t] @ U[t]
    cov = np.empty((T, m, m))
    cov[T - 1] = S_inv[T - 1]
    for t in range(T - 2, -1, -1):
        cov[t] = S_inv[t] + G[t] @ cov[t + 1] @ G[t].T
    if border is None:
        return cov
    if corner is None:
        raise ValueError("expected the border's corner block D with a border")
    k = border.shape[1]
    C = np.ascontiguousarray(np.moveaxis(border, -1, 0)).reshape(T * m, k)
    W = solve_band(to_band(diag_blocks, upper_blocks), np.asfortranarray(C))
    schur = np.asarray(corner, dtype=float) - C.T @ W
    Ws = W.reshape(T, m, k)
    return cov + np.einsum("tik,kl,tjl->tij", Ws, np.linalg.inv(schur), Ws)
