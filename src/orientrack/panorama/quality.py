"""Panorama quality metrics against a reference image: PSNR, SSIM, coverage, holes."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from orientrack.errors import OrientrackError


def _check_pair(image: NDArray, reference: NDArray, mask: NDArray | None) -> NDArray[np.bool_]:
    if image.shape != reference.shape or image.ndim != 3 or image.shape[2] != 3:
        raise OrientrackError(
            f"expected image and reference of the same (H, W, 3) shape, got {image.shape} and {reference.shape}"
        )
    m = np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if m.shape != image.shape[:2]:
        raise OrientrackError(f"expected a mask of shape {image.shape[:2]}, got {m.shape}")
    return m


def psnr(
    image: NDArray[np.uint8], reference: NDArray[np.uint8], mask: NDArray[np.bool_] | None = None
) -> float:
    """Peak signal-to-noise ratio in dB over the masked pixels (all three channels), peak 255.

    Args:
        image, reference: (H, W, 3) uint8.
        mask: optional (H, W) bool, the pixels to score (e.g. the panorama's coverage).
    Returns:
        dB (inf for identical images, nan for an empty mask).
    """
    m = _check_pair(image, reference, mask)
    if not np.any(m):
        return float("nan")
    err = image[m].astype(np.float64) - reference[m]
    mse = float(np.mean(err * err))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def ssim(
    image: NDArray[np.uint8], reference: NDArray[np.uint8], mask: NDArray[np.bool_] | None = None
) -> float:
    """Mean structural similarity (scikit-image, grey level, 7x7 window) over the masked pixels.

    The mask is eroded by the window radius so windows straddling uncovered pixels don't count.

    Args:
        image, reference: (H, W, 3) uint8.
        mask: optional (H, W) bool.
    Returns:
        SSIM in [-1, 1] (nan for an empty mask).
    """
    m = _check_pair(image, reference, mask)
    try:
        from skimage.metrics import structural_similarity
    except ImportError:
        raise OrientrackError("SSIM needs scikit-image: pip install 'orientrack[bench]'") from None
    from scipy.ndimage import binary_erosion

    g1 = image.astype(np.float64).mean(axis=2)
    g2 = reference.astype(np.float64).mean(axis=2)
    _, smap = structural_similarity(g1, g2, data_range=255.0, full=True, win_size=7)
    inner = binary_erosion(m, structure=np.ones((7, 7), bool)) if mask is not None else m
    if not np.any(inner):
        return float("nan")
    return float(np.mean(smap[inner]))


def coverage_fraction(coverage: NDArray[np.bool_]) -> float:
    """Fraction of panorama pixels covered."""
    return float(np.mean(np.asarray(coverage, bool)))


def hole_mask(coverage: NDArray[np.bool_], wraps: bool = True, max_hole_px: int = 64) -> NDArray[np.bool_]:
    """Holes inside the covered region: small uncovered islands enclosed by covered pixels.

    A hole is a 4-connected component of uncovered pixels of at most ``max_hole_px`` pixels that touches
    neither the top nor the bottom edge (nor the left/right edge unless the panorama wraps): the pinholes
    and cracks a forward splat leaves between its samples. Large uncovered areas are a matter of coverage.

    Args:
        coverage: (H, W) bool.
        wraps: whether columns wrap around (a 360° panorama).
        max_hole_px: largest island counted as a hole.
    Returns:
        (H, W) bool holes.
    """
    from scipy import ndimage

    c = np.asarray(coverage, bool)
    labels, n = ndimage.label(~c)
    if n == 0:
        return np.zeros_like(c)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    outside = np.zeros(n + 1, bool)
    outside[0] = True  # label 0 is the covered pixels
    edges = [labels[0], labels[-1]] + ([] if wraps else [labels[:, 0], labels[:, -1]])
    for e in edges:
        outside[np.unique(e)] = True
    is_hole = (sizes <= max_hole_px) & ~outside
    return is_hole[labels]


def detail_ratio(image: NDArray[np.uint8], reference: NDArray[np.uint8], region: NDArray[np.bool_]) -> float:
    """How much fine detail a panorama keeps: the RMS of its grey level's Laplacian over the region, over the
    reference's (1: as much as the reference; below 1: blurred, e.g. misaligned frames averaged; above 1: noise or
    aliasing the reference does not have). A measure of sharpness only: an image of the right sharpness in the wrong
    place scores as well as the reference, where PSNR and SSIM count the misplacement.

    Args:
        image, reference: (H, W, 3) uint8.
        region: (H, W) bool; the Laplacian is taken where the region holds a pixel and its four neighbours.
    Returns:
        The ratio (nan when the region holds no such pixel or the reference is flat there).
    """
    inner = _check_pair(image, reference, region)
    inner = inner[1:-1, 1:-1] & inner[:-2, 1:-1] & inner[2:, 1:-1] & inner[1:-1, :-2] & inner[1:-1, 2:]
    if not inner.any():
        return float("nan")

    def rms_laplacian(img: NDArray[np.uint8]) -> float:
        g = img.astype(np.float32).mean(axis=2)
        lap = g[:-2, 1:-1] + g[2:, 1:-1] + g[1:-1, :-2] + g[1:-1, 2:] - 4.0 * g[1:-1, 1:-1]
        return float(np.sqrt(np.mean(np.square(lap[inner], dtype=np.float64))))

    ref = rms_laplacian(reference)
    return rms_laplacian(image) / ref if ref > 0 else float("nan")


def score_panorama(
    image: NDArray[np.uint8],
    coverage: NDArray[np.bool_],
    reference: NDArray[np.uint8],
    wraps: bool = True,
    region: NDArray[np.bool_] | None = None,
) -> dict:
    """PSNR, SSIM, coverage fraction and holes of a panorama against its reference.

    Args:
        image: (H, W, 3) uint8 panorama; coverage: its (H, W) bool coverage.
        reference: (H, W, 3) uint8 known answer.
        wraps: whether columns wrap around.
        region: optional (H, W) bool region to score PSNR / SSIM on (e.g. the union of the frames'
            footprints, the same for every method, so that uncovered pixels inside it count as errors);
            default: the panorama's own coverage.
    Returns:
        dict with psnr_db, ssim, detail (:func:`detail_ratio`; all three over region), psnr_own_db (over the
        panorama's own coverage), coverage (fraction of all pixels) and holes_px (:func:`hole_mask`).
    """
    r = coverage if region is None else region
    return {
        "psnr_db": psnr(image, reference, r),
        "ssim": ssim(image, reference, r),
        "detail": detail_ratio(image, reference, r),
        "psnr_own_db": psnr(image, reference, coverage),
        "coverage": coverage_fraction(coverage),
        "holes_px": int(np.sum(hole_mask(coverage, wraps))),
    }
