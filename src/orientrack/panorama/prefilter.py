"""Frames much finer than the panorama, shrunk before the backward warp: bilinear sampling of a frame at a fraction
of its own resolution reads one pixel in several and aliases (moiré, crawling edges); a box filter of the right
size first does not.

The panorama's finest density is at its horizon (the equirect's columns crowd toward the poles, a cylinder's rows
away from the horizon), ``max(cols_per_rad, rows_per_unit)`` pixels per radian; a pinhole frame's coarsest is at its
centre, ``min(fx, fy)``. Every frame is averaged over n x n boxes, n the box size nearest the ratio of the two over
1.4 (none below 2.1, boxes of 2 from 2.1, of 3 from 3.5, of 4 from 4.9), and stitched with the camera scaled to
match. A box leaves the frame coarser than its ratio says and the bilinear sample blurs it further, so a box pays
off only well past each whole ratio: ``python benchmarks/prefilter.py`` measures box sizes 1-4 at ratios 1.3-5
against Lanczos-downsampled references of a real photo and of the synthetic scene, whose crossovers lie at
1.9-2.2, 3.3-3.7 and 4.8; the rule loses at most 1.9 dB to the best box there (the photo at ratio 2.0).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from orientrack.panorama.camera import Camera
from orientrack.panorama.projection import PanoGrid


def prefilter_factor(camera: Camera, grid: PanoGrid) -> int:
    """The box size (>= 1) frames of ``camera`` are shrunk by before stitching into ``grid`` (1: as they are).

    Args:
        camera: the frames' pinhole camera.
        grid: the panorama grid.
    Returns:
        ``round(ratio / 1.4)`` for ``ratio = min(fx, fy) / max(cols_per_rad, rows_per_unit)`` (1 below 2.1), at
        most what leaves the frame 2 x 2 pixels.
    """
    ratio = min(camera.fx, camera.fy) / max(grid.cols_per_rad, grid.rows_per_unit)
    n = int(math.floor(ratio / 1.4 + 0.5))
    return max(1, min(n, camera.width // 2, camera.height // 2))


def shrunk_camera(camera: Camera, n: int) -> Camera:
    """The camera of frames averaged over n x n boxes (the last ``width % n`` columns and ``height % n`` rows
    dropped): focal lengths over n, the principal point moved with the pixel centres (pixel i's centre is at i)."""
    if n == 1:
        return camera
    return Camera(
        camera.width // n,
        camera.height // n,
        camera.fx / n,
        camera.fy / n,
        (camera.cx + 0.5) / n - 0.5,
        (camera.cy + 0.5) / n - 0.5,
    )


def shrink_frame(frame: NDArray[np.uint8], n: int) -> NDArray[np.uint8]:
    """One (H, W, 3) uint8 frame averaged over n x n boxes, rounded: (H // n, W // n, 3) uint8."""
    if n == 1:
        return frame
    h, w = frame.shape[0] // n, frame.shape[1] // n
    boxes = frame[: h * n, : w * n].reshape(h, n, w, n, 3)
    return np.rint(boxes.mean(axis=(1, 3), dtype=np.float32)).astype(np.uint8)
