"""Per-frame gain compensation: least squares on the frames' overlaps (Brown & Lowe, IJCV 2007, eq. 29).

Each frame k gets a gain g_k minimising
``e = ½ Σ_ij N_ij [ (g_i Ī_ij - g_j Ī_ji)² / σ_N² + (1 - g_i)² / σ_g² ]``, where N_ij is the number of
(coarse) panorama cells both frames see and Ī_ij the mean grey level of frame i over them. The prior
term pins the overall scale (gains near 1); it is weaker here than in the paper (see sigma_g).
Setting ∂e/∂g = 0 gives one sparse linear system.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from orientrack.panorama.camera import Camera
from orientrack.panorama.lens import LensView, view_bearings
from orientrack.panorama.projection import full_grid
from orientrack.panorama.splat import splat_indices


def estimate_gains(
    frames: Iterable[NDArray[np.uint8]],
    R_world_cam: NDArray,  # noqa: N803
    camera: Camera,
    sigma_n: float = 10.0,
    sigma_g: float = 1.0,
    cell_px: float = 4.0,
    saturated: int = 250,
    lens: LensView | None = None,
) -> NDArray[np.float64]:
    """Gains that make the frames agree on their overlaps.

    Args:
        frames: K frames (H, W, 3) uint8, in the order of R_world_cam.
        R_world_cam: (K, 3, 3) camera orientations.
        camera: the camera.
        sigma_n: standard deviation of the grey-level error (0..255 units).
        sigma_g: prior standard deviation of a gain around 1. Brown & Lowe use 0.1, which pulls a frame
            with a 30 % exposure change most of the way back to 1; 1.0 only fixes the overall scale.
        cell_px: coarse cell size in frame pixels (at the image centre).
        saturated: grey levels at or above this are left out (clipped highlights carry no gain information).
        lens: optional distortion of the frames (:func:`orientrack.panorama.lens.lens_view`).
    Returns:
        (K,) gains; multiply frame k's colours by gains[k].
    """
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    k_frames = len(R_world_cam)
    grid = full_grid("equirect", pixels_per_rad=camera.fx / cell_px)
    step = max(1, int(cell_px // 2))
    b = np.ascontiguousarray(view_bearings(camera, lens, dtype=np.float32)[::step, ::step].reshape(-1, 3).T)
    rows, cols, vals = [], [], []
    for k, img in enumerate(frames):
        if k >= k_frames:
            break
        g = np.asarray(img)[::step, ::step].reshape(-1, 3).mean(axis=1)
        lin, valid = splat_indices(grid, R_world_cam[k], b)
        g = g[valid]
        ok = g < saturated
        lin, g = lin[ok], g[ok]
        cells, inv = np.unique(lin, return_inverse=True)
        mean = np.bincount(inv, weights=g) / np.bincount(inv)
        rows.append(np.full(len(cells), k))
        cols.append(cells)
        vals.append(mean)
    n_cells = grid.width * grid.height
    r = np.concatenate(rows) if rows else np.zeros(0, int)
    c = np.concatenate(cols) if cols else np.zeros(0, int)
    v = np.concatenate(vals) if vals else np.zeros(0)
    S = sparse.csr_matrix((np.ones(len(r)), (r, c)), shape=(k_frames, n_cells))
    V = sparse.csr_matrix((v, (r, c)), shape=(k_frames, n_cells))
    N = (S @ S.T).tocoo()
    A_sum = (V @ S.T).tocsr()  # A_sum[i, j] = Σ over shared cells of frame i's mean
    off = N.row != N.col
    i, j, n = N.row[off], N.col[off], N.data[off]
    I_ij = np.asarray(A_sum[i, j]).ravel() / n
    I_ji = np.asarray(A_sum[j, i]).ravel() / n
    sn2, sg2 = sigma_n**2, sigma_g**2
    diag = np.bincount(i, weights=2 * n * I_ij**2 / sn2 + n / sg2, minlength=k_frames)
    rhs = np.bincount(i, weights=n / sg2, minlength=k_frames)
    # Frames that overlap no other frame keep gain 1.
    lonely = diag == 0
    diag[lonely] = 1.0
    rhs[lonely] = 1.0
    A = sparse.csr_matrix((-2 * n * I_ij * I_ji / sn2, (i, j)), shape=(k_frames, k_frames))
    A = A + sparse.diags(diag)
    return np.asarray(spsolve(A.tocsc(), rhs), dtype=float)
