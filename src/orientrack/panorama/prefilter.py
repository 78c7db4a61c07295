"""Frames finer than the panorama, low-pass filtered before the backward warp: bilinear sampling of a frame at a
fraction of its own resolution reads one pixel in several and aliases (moiré, crawling edges).

The panorama's finest density is at its horizon (the equirect's columns crowd toward the poles, a cylinder's rows
away from the horizon), ``max(cols_per_rad, rows_per_unit)`` pixels per radian; a pinhole frame's coarsest is at its
centre, ``min(fx, fy)``. With r their ratio, each frame is blurred by a Gaussian of ``0.5 (r - 1.3)`` frame pixels
(none below a quarter pixel, r < 1.8) and warped as it is. A camera's frames are band-limited at their own pixel
pitch, and bilinear sampling blurs them a little, so up to r = 1.8 a blur costs more than the aliasing it removes.
``python benchmarks/prefilter.py`` scores the factor (0.35, 0.5, 0.7), no filter, and shrinking by whole boxes at
r = 1.7-5, on frames rendered from a real photo and from the synthetic scene band-limited to the frames' density,
against Lanczos-downsampled references (``benchmarks/results/prefilter.txt``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from orientrack.panorama.camera import Camera
from orientrack.panorama.projection import PanoGrid

SIGMA_FACTOR = 0.5
"""The Gaussian's σ in frame pixels per unit of ``r - SIGMA_START`` (r: the frames' density over the panorama's)."""

SIGMA_START = 1.3
"""The ratio the σ grows from."""

MIN_SIGMA_PX = 0.25
"""Below this σ (r under 1.8) frames are warped as they are."""


def prefilter_sigma(camera: Camera, grid: PanoGrid) -> float:
    """The Gaussian σ (frame pixels) frames of ``camera`` are blurred by before the warp into ``grid``; 0: none.

    Args:
        camera: the frames' pinhole camera.
        grid: the panorama grid.
    Returns:
        ``SIGMA_FACTOR * (r - SIGMA_START)`` for ``r = min(fx, fy) / max(cols_per_rad, rows_per_unit)``, or 0 when
        that is below :data:`MIN_SIGMA_PX`.
    """
    return sigma_for_ratio(min(camera.fx, camera.fy) / max(grid.cols_per_rad, grid.rows_per_unit))


def sigma_for_ratio(ratio: float) -> float:
    """The Gaussian σ (frame pixels) for frames ``ratio`` times as fine as the panorama: ``SIGMA_FACTOR * (ratio -
    SIGMA_START)``, or 0 below :data:`MIN_SIGMA_PX`."""
    sigma = SIGMA_FACTOR * (float(ratio) - SIGMA_START)
    return sigma if sigma >= MIN_SIGMA_PX else 0.0


def blur_frame(frame: NDArray[np.uint8], sigma_px: float, cv2=None) -> NDArray[np.uint8]:  # noqa: ANN001
    """One (H, W, 3) uint8 frame blurred by a Gaussian of ``sigma_px`` (mirrored at the border), or as it is for 0.

    Args:
        frame: (H, W, 3) uint8.
        sigma_px: the Gaussian's σ in pixels.
        cv2: the cv2 module (faster) or None (SciPy).
    Returns:
        (H, W, 3) uint8.
    """
    if sigma_px <= 0.0:
        return frame
    if cv2 is not None:
        return cv2.GaussianBlur(frame, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT_101)
    from scipy.ndimage import gaussian_filter

    blurred = gaussian_filter(
        frame.astype(np.float32), sigma=(sigma_px, sigma_px, 0.0), mode="mirror", truncate=4.0
    )
    return np.rint(blurred).astype(np.uint8)  # rounded, as OpenCV's (SciPy's own uint8 output truncates)
