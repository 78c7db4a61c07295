"""Stitch camera frames with known orientations into a panorama (splat or backward warp, five blends)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.errors import OrientrackError
from orientrack.panorama.blend import (
    BLENDS,
    OverwriteAccumulator,
    SeamStats,
    band_sigma,
    feather_weights,
    make_accumulator,
    pack_rgb,
)
from orientrack.panorama.camera import (
    Camera,
    border_pixels,
    cam_rotations,
)
from orientrack.panorama.gain import estimate_gains
from orientrack.panorama.lens import LensView, project_lens, view_bearings
from orientrack.panorama.prefilter import blur_frame, prefilter_sigma
from orientrack.panorama.projection import PROJECTIONS, PanoGrid, auto_grid, full_grid
from orientrack.panorama.splat import splat_indices
from orientrack.panorama.warp import WarpContext, load_cv2, parts_ok

METHODS = ("splat", "warp")
EXTENTS = ("auto", "full")


@dataclass(frozen=True)
class PanoramaResult:
    """A stitched panorama.

    Attributes:
        image: (Hp, Wp, 3) uint8 RGB, black where nothing was seen.
        coverage: (Hp, Wp) bool, pixels some frame contributed to.
        grid: the panorama grid (projection, size, scale, offset): maps world directions to pixels.
        gains: (K,) per-frame gains applied, or None without gain compensation.
        n_frames: frames stitched.
        seconds: wall time of the stitch.
        seam_error: mean grey-level disagreement between overlapping frames before blending
            (see :class:`orientrack.panorama.blend.SeamStats`), or None unless requested.
        meta: method, blend, projection, backend.
    """

    image: NDArray[np.uint8]
    coverage: NDArray[np.bool_]
    grid: PanoGrid
    gains: NDArray[np.float64] | None = None
    n_frames: int = 0
    seconds: float = 0.0
    seam_error: float | None = None
    meta: dict = field(default_factory=dict)


def _check_frame(img: NDArray, camera: Camera, k: int) -> NDArray[np.uint8]:
    a = np.asarray(img)
    if a.shape != (camera.height, camera.width, 3) or a.dtype != np.uint8:
        raise OrientrackError(
            f"expected frame {k} as uint8 ({camera.height}, {camera.width}, 3) to match the camera, "
            f"got {a.dtype} {a.shape}"
        )
    return a


def _frames_and_count(
    images: NDArray | Iterable[NDArray], k_expected: int
) -> tuple[Iterable[NDArray], int | None]:
    if isinstance(images, np.ndarray):
        if images.ndim != 4 or images.shape[0] != k_expected:
            raise OrientrackError(
                f"expected images of shape (K, H, W, 3) with K = {k_expected} orientations, got {images.shape}"
            )
        return images, k_expected
    n = len(images) if hasattr(images, "__len__") else None  # type: ignore[arg-type]
    if n is not None and n != k_expected:
        raise OrientrackError(f"expected {k_expected} frames to match the orientations, got {n}")
    return images, n


def pano_grid_for(
    R_world_cam: NDArray,  # noqa: N803
    camera: Camera,
    projection: str,
    extent: str,
    size: tuple[int, int] | None,
    pixels_per_rad: float,
    lens: LensView | None = None,
) -> PanoGrid:
    """The panorama grid stitch() uses: full extent, or just large enough for every frame's border (seen through
    its lens, if given)."""
    if projection not in PROJECTIONS:
        raise OrientrackError(f"expected projection in {PROJECTIONS}, got {projection!r}")
    if extent == "full":
        return full_grid(projection, size, pixels_per_rad)
    if extent != "auto":
        raise OrientrackError(f"expected extent in {EXTENTS}, got {extent!r}")
    border = view_bearings(camera, lens, border_pixels(camera, 16))
    d = np.einsum("kij,pj->kpi", R_world_cam, border)
    # A frame sees a pole when the pole projects inside it.
    up_cam = R_world_cam[:, 2, :]  # R_cam_world @ z = row 2 of R_world_cam
    poles = []
    for s in (1.0, -1.0):
        z = s * up_cam[:, 2]
        if lens is None:
            with np.errstate(divide="ignore", invalid="ignore"):
                u = camera.fx * s * up_cam[:, 0] / z + camera.cx
                v = camera.fy * s * up_cam[:, 1] / z + camera.cy
            front = z > 0
        else:
            u, v, margin = project_lens(lens, *(s * up_cam.T))
            front = margin > 0
        inside = front & (u >= -0.5) & (u <= camera.width - 0.5) & (v >= -0.5) & (v <= camera.height - 0.5)
        poles.append(bool(np.any(inside)))
    return auto_grid(projection, d, size, pixels_per_rad, sees_pole=(poles[0], poles[1]))


def stitch(
    images: NDArray[np.uint8] | Iterable[NDArray[np.uint8]],
    q_world_body: ArrayLike,
    camera: Camera,
    *,
    R_body_cam: ArrayLike | None = None,  # noqa: N803
    projection: str = "cylindrical",
    method: str = "splat",
    blend: str = "overwrite",
    extent: str = "auto",
    size: tuple[int, int] | None = None,
    pixels_per_rad: float = 300.0,
    gain_compensation: bool = False,
    progress: Callable[[int, int], None] | None = None,
    backend: str = "auto",
    median_max_samples: int = 15,
    seam_stats: bool = False,
    grid: PanoGrid | None = None,
    map_step: int = 8,
    prefilter: bool = True,
    lens: LensView | None = None,
    band_sigma_px: float | None = None,
) -> PanoramaResult:
    """Stitch frames with known orientations into a panorama.

    Frames are streamed: memory is the panorama's accumulator plus one frame (and, for the warp, the footprint
    plans of the next few dozen, their coarse node maps), so thousands of frames are fine when ``images`` is a
    generator (except with ``gain_compensation``, which reads the frames twice and keeps a one-shot iterator in
    memory).

    Args:
        images: (K, H, W, 3) uint8 frames, or an iterable of K (H, W, 3) uint8 frames.
        q_world_body: (K, 4) wxyz body orientation of each frame (see :func:`frame_orientations`).
        camera: the pinhole camera.
        R_body_cam: (3, 3) camera-to-body rotation (default :data:`orientrack.conventions.R_BODY_CAM`);
            R_world_cam = R_world_body @ R_body_cam.
        projection: "cylindrical" or "equirect" (conventions in :mod:`orientrack.panorama.projection`).
        method: "splat" (forward nearest-neighbour, the original method) or "warp" (backward bilinear).
        blend: "overwrite", "average", "feather", "median" or "multiband" (the warp only; see
            :mod:`orientrack.panorama.blend`).
        extent: "auto" (bounds from the frames) or "full" (360°, and ±90° or the cylinder's cut).
        size: optional (width, height) of the panorama; default from pixels_per_rad.
        pixels_per_rad: resolution when size is None.
        gain_compensation: estimate and apply per-frame gains first (:mod:`orientrack.panorama.gain`).
        progress: optional callable(done, total) called after each frame.
        backend: "auto" (OpenCV's remap for the warp when installed), "numpy" or "opencv".
        median_max_samples: samples kept per pixel by the median blend (memory bound), 3..1000.
        seam_stats: also measure the seam error (slower).
        grid: optional explicit panorama grid (overrides projection, extent, size and pixels_per_rad).
        map_step: warp with OpenCV: exact frame coordinates every map_step panorama pixels, bilinear in
            between (error ~1e-3 px); 1 computes every pixel exactly.
        prefilter: warp frames finer than the panorama low-pass filtered first (a Gaussian,
            :mod:`orientrack.panorama.prefilter`; ``meta["prefilter_sigma_px"]`` its σ, 0 for none). The splat is
            left as it is: its average and feather blends sum every frame pixel into its panorama pixel, a box
            filter already.
        lens: optional distortion of the frames (:func:`orientrack.panorama.lens.lens_view` of ``camera``): they are
            sampled through it as they are, with no resampling to a pinhole first (every method and blend).
        band_sigma_px: the multiband blend's low band: each frame blurred by a Gaussian of this σ (frame pixels);
            None: :func:`orientrack.panorama.blend.band_sigma` (2 pixels of the frame or of the panorama, whichever
            is coarser; ``meta["band_sigma_px"]`` the one used).
    Returns:
        PanoramaResult.
    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise OrientrackError(f"expected method in {METHODS}, got {method!r}")
    if blend not in BLENDS:
        raise OrientrackError(f"expected blend in {BLENDS}, got {blend!r}")
    if blend == "multiband" and method != "warp":
        raise OrientrackError(f"expected method 'warp' for the multiband blend, got {method!r}")
    if not isinstance(camera, Camera):
        raise OrientrackError(f"expected a panorama.Camera, got {type(camera).__name__}")
    if lens is not None and lens.camera != camera:
        raise OrientrackError(f"expected the lens of this camera {camera}, got one of {lens.camera}")
    R_world_cam = cam_rotations(q_world_body, R_body_cam)
    k_total = len(R_world_cam)
    frames, n = _frames_and_count(images, k_total)
    if grid is None:
        grid = pano_grid_for(R_world_cam, camera, projection, extent, size, pixels_per_rad, lens)
    cv2 = load_cv2(backend) if method == "warp" else None
    sigma = prefilter_sigma(camera, grid) if prefilter and method == "warp" else 0.0
    if band_sigma_px is None:
        band_sigma_px = band_sigma(camera, grid)

    gains = None
    if gain_compensation:
        if not isinstance(frames, np.ndarray) and iter(frames) is frames:
            frames = list(frames)  # a one-shot iterator: keep it for the second pass
        gains = estimate_gains(
            (_check_frame(f, camera, k) for k, f in enumerate(frames)),
            R_world_cam,
            camera,
            lens=lens,
        )

    acc = make_accumulator(blend, grid.height, grid.width, median_max_samples, cv2)
    seams = SeamStats(grid.height, grid.width) if seam_stats else None
    feather = blend in ("feather", "multiband")
    w_cam = (
        feather_weights(camera.width, camera.height)
        if feather
        else np.ones((camera.height, camera.width), np.float32)
    )
    if method == "splat":
        b = np.ascontiguousarray(view_bearings(camera, lens, dtype=np.float32).reshape(-1, 3).T)
        w_flat = w_cam.reshape(-1)
    else:
        ctx = WarpContext(
            grid, camera, cv2, feather, map_step=map_step, lens=lens, band_sigma_px=band_sigma_px
        )
        sinks = acc.sinks() if seams is None else [*acc.sinks(), seams]
        plans = ctx.plan_frames(R_world_cam, ctx.planner.extents(R_world_cam), parts_ok(sinks))

    done = 0
    for k, img in enumerate(_iter_frames(frames)):
        if k >= k_total:
            raise OrientrackError(f"expected {k_total} frames to match the orientations, got more")
        a = blur_frame(_check_frame(img, camera, k), sigma, cv2)
        R = R_world_cam[k]
        if method == "splat":
            lin, valid = splat_indices(grid, R, b)
            flat = a.reshape(-1, 3)
            cols: NDArray | None = None
            if isinstance(acc, OverwriteAccumulator) and gains is None:
                acc.add_packed(lin, pack_rgb(flat)[valid])
            else:
                cols = flat[valid].astype(np.float32)
                if gains is not None:
                    cols *= np.float32(gains[k])
                acc.add_sparse(lin, cols, w_flat[valid])
            if seams is not None:
                seams.add_sparse(lin, (flat[valid] if cols is None else cols).mean(axis=1, dtype=np.float32))
        else:
            ctx.warp_planned(next(plans), R, a, 1.0 if gains is None else float(gains[k]), sinks)
        done = k + 1
        if progress is not None:
            progress(done, k_total)
    if done != k_total:
        raise OrientrackError(f"expected {k_total} frames to match the orientations, got {done}")
    image, coverage = acc.finish()
    return PanoramaResult(
        image=image,
        coverage=coverage,
        grid=grid,
        gains=gains,
        n_frames=done,
        seconds=time.perf_counter() - t0,
        seam_error=None if seams is None else seams.seam_error(),
        meta={
            "method": method,
            "blend": blend,
            "projection": grid.projection,
            "backend": "opencv" if cv2 is not None else "numpy",
            "prefilter_sigma_px": sigma,
            **({"band_sigma_px": float(band_sigma_px)} if blend == "multiband" else {}),
        },
    )


def _iter_frames(frames: Iterable[NDArray]) -> Iterator[NDArray]:
    yield from frames
