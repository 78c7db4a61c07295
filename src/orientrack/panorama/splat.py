"""Forward splat (the original method): every camera pixel goes to the panorama pixel its bearing lands in.

Nearest-neighbour, vectorised over the pixels of a frame. Where the panorama is finer than the camera, pixels
between the splatted ones stay empty (holes, moiré); :mod:`orientrack.panorama.warp` has no such holes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from orientrack.panorama.projection import TWO_PI, PanoGrid


def splat_indices(
    grid: PanoGrid,
    R_world_cam: NDArray,
    bearings_cam: NDArray[np.float32],  # noqa: N803
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Panorama pixel of every camera pixel of one frame.

    Args:
        grid: the panorama grid.
        R_world_cam: (3, 3) camera orientation.
        bearings_cam: (3, n) float32 unit pixel bearings in the optical frame, one row per axis
            (this layout makes the rotation three fast multiply-adds instead of a slow (n, 3) @ (3, 3)).
    Returns:
        lin: (m,) flat panorama indices (row * width + col) of the pixels that land on the grid.
        valid: (n,) bool, which camera pixels those are.
    """
    R = np.asarray(R_world_cam, dtype=np.float32)
    x, y, z = R @ bearings_cam
    theta = np.arctan2(-y, x)  # in [-π, π]
    theta -= np.float32(grid.az_left_rad)
    if not grid.wraps or grid.az_left_rad != -np.pi:
        theta[theta < 0] += np.float32(TWO_PI)
        theta[theta >= TWO_PI] -= np.float32(TWO_PI)
    theta *= np.float32(grid.cols_per_rad)
    ci = theta.astype(np.int64)  # theta >= 0, so truncation is floor
    if grid.wraps:
        ci[ci >= grid.width] -= grid.width
    if grid.projection == "equirect":
        vert = np.arcsin(np.clip(z, -1.0, 1.0))
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            vert = z / np.hypot(x, y)
    row = (np.float32(grid.top) - vert) * np.float32(grid.rows_per_unit)
    with np.errstate(invalid="ignore"):
        valid = (row >= 0) & (row < grid.height) & (ci < grid.width)
    ri = row[valid].astype(np.int64)
    return ri * grid.width + ci[valid], valid
