"""Private helpers for the refine benchmarks: pinhole intrinsics and an equirect mosaic with PER-FRAME intrinsics
(photo sets whose frames differ in size or zoom, which :func:`orientrack.panorama.stitch` with its single camera
does not cover). Same equirect convention as :mod:`orientrack.panorama.projection`:
world direction d -> longitude atan2(d_y, d_x), latitude asin(d_z); equirect column
(0.5 - lon / 2π) W - 0.5 (world +x at the centre, +y to the left), row (0.5 - lat / π) H - 0.5.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.panorama.prefilter import blur_frame, sigma_for_ratio
from orientrack.panorama.projection import TWO_PI
from orientrack.panorama.warp import load_cv2

Array = NDArray[np.float64]


def intrinsics(width_px: int, height_px: int, hfov_rad: float) -> Array:
    """Pinhole K with square pixels and the principal point at the image centre ((W-1)/2, (H-1)/2)."""
    f = 0.5 * width_px / np.tan(0.5 * hfov_rad)
    return np.array([[f, 0.0, 0.5 * (width_px - 1)], [0.0, f, 0.5 * (height_px - 1)], [0.0, 0.0, 1.0]])


def _bilinear(img: NDArray[np.floating], x: Array, y: Array, wrap_x: bool) -> Array:
    H, W = img.shape[:2]
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    if wrap_x:
        xa, xb = x0 % W, (x0 + 1) % W
    else:
        xa, xb = np.clip(x0, 0, W - 1), np.clip(x0 + 1, 0, W - 1)
    ya, yb = np.clip(y0, 0, H - 1), np.clip(y0 + 1, 0, H - 1)
    top = img[ya, xa] * (1 - fx) + img[ya, xb] * fx
    bot = img[yb, xa] * (1 - fx) + img[yb, xb] * fx
    return top * (1 - fy) + bot * fy


def equirect_directions(width_px: int, height_px: int) -> Array:
    """(H, W, 3) unit world directions of equirect pixel centres (the module's convention)."""
    x, y = np.meshgrid(np.arange(width_px, dtype=float), np.arange(height_px, dtype=float))
    lon = (0.5 - (x + 0.5) / width_px) * 2 * np.pi
    lat = (0.5 - (y + 0.5) / height_px) * np.pi
    return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=-1)


def stitch_equirect(
    images: list[NDArray[np.uint8]] | NDArray[np.uint8],
    R_world_cam: ArrayLike,
    K_matrix: ArrayLike,
    width_px: int,
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """Feather-blend frames into an equirectangular mosaic (frames finer than it blurred first, as
    :func:`orientrack.panorama.stitch` does: :mod:`orientrack.panorama.prefilter`).

    Args:
        images: K frames (H_k, W_k, 3) uint8.
        R_world_cam: (K, 3, 3) orientations.
        K_matrix: (3, 3) or (K, 3, 3) intrinsics.
        width_px: mosaic width (height is half).
    Returns:
        ((width/2, width, 3) uint8 mosaic, (width/2, width) bool coverage).
    """
    R = np.asarray(R_world_cam, dtype=float)
    Km = np.asarray(K_matrix, dtype=float)
    Km = np.broadcast_to(Km, (len(R), 3, 3)) if Km.shape == (3, 3) else Km
    H = width_px // 2
    d = equirect_directions(width_px, H)
    acc = np.zeros((H, width_px, 3))
    wsum = np.zeros((H, width_px))
    cv2 = load_cv2("auto")
    for k in range(len(R)):
        # Frames finer than the mosaic are low-pass filtered first, as panorama.stitch does (its prefilter).
        sigma = sigma_for_ratio(min(Km[k, 0, 0], Km[k, 1, 1]) * TWO_PI / width_px)
        img = blur_frame(np.asarray(images[k]), sigma, cv2).astype(np.float32)
        h, w = img.shape[:2]
        b = d @ R[k]  # R_cam_world d, row-vector form
        front = b[..., 2] > 1e-6
        z = np.where(front, b[..., 2], 1.0)
        u = Km[k, 0, 0] * b[..., 0] / z + Km[k, 0, 2]
        v = Km[k, 1, 1] * b[..., 1] / z + Km[k, 1, 2]
        inside = front & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        if not inside.any():
            continue
        wt = np.minimum.reduce([u + 1, w - u, v + 1, h - v]) / (0.5 * min(w, h))
        wt = np.where(inside, np.clip(wt, 0, 1), 0.0)
        ii = np.nonzero(inside)
        acc[ii] += wt[ii][:, None] * _bilinear(img, u[ii], v[ii], wrap_x=False)
        wsum[ii] += wt[ii]
    cover = wsum > 0
    mosaic = np.zeros((H, width_px, 3), dtype=np.uint8)
    mosaic[cover] = np.clip(acc[cover] / wsum[cover][:, None] + 0.5, 0, 255).astype(np.uint8)
    return mosaic, cover
