"""The panorama stage: camera model, projections, splat and backward warp, blending, gains, rendering.

Conventions: pinhole optical frame z forward, x right, y down (:mod:`~orientrack.panorama.camera`);
R_world_cam = R_world_body @ R_body_cam (default :data:`orientrack.conventions.R_BODY_CAM`); equirect and
cylindrical maps with world +x at the centre column, -y to its right, up at the top
(:mod:`~orientrack.panorama.projection`).

Modules: ``camera`` (pinhole model), ``lens`` (distortion: the warp's map through it, or frames resampled to a
pinhole), ``projection`` (grids), ``timing`` (frame orientations), ``splat`` and ``warp`` (forward / backward
mapping), ``blend`` (overwrite, average, feather, median, multiband), ``gain`` (exposure compensation), ``stitch``
(the driver), ``render`` (frames out of an equirect scene), ``quality`` (PSNR, SSIM, detail, coverage, holes),
``bench`` (the known-answer benchmark behind ``orientrack pano-bench``).
"""

from orientrack.panorama.blend import BLENDS, feather_weights
from orientrack.panorama.camera import (
    Camera,
    bearings_from_pixels,
    cam_rotations,
    camera_from_focal,
    camera_from_fov,
    camera_mount,
    pixel_bearings,
    project,
)
from orientrack.panorama.gain import estimate_gains
from orientrack.panorama.lens import distortion_coefficients, frame_undistorter, pinhole_for, undistort_frames
from orientrack.panorama.projection import (
    PROJECTIONS,
    PanoGrid,
    auto_grid,
    dirs_from_equirect,
    equirect_from_dirs,
    full_grid,
    grid_dirs,
    grid_from_dirs,
)
from orientrack.panorama.quality import hole_mask, psnr, score_panorama, ssim
from orientrack.panorama.render import iter_render_frames, render_frames_from_equirect, sample_equirect
from orientrack.panorama.stitch import METHODS, PanoramaResult, pano_grid_for, stitch
from orientrack.panorama.timing import frame_orientations

__all__ = [
    "BLENDS",
    "METHODS",
    "PROJECTIONS",
    "Camera",
    "PanoGrid",
    "PanoramaResult",
    "auto_grid",
    "bearings_from_pixels",
    "cam_rotations",
    "camera_mount",
    "camera_from_focal",
    "camera_from_fov",
    "dirs_from_equirect",
    "distortion_coefficients",
    "equirect_from_dirs",
    "estimate_gains",
    "feather_weights",
    "frame_orientations",
    "full_grid",
    "grid_dirs",
    "grid_from_dirs",
    "hole_mask",
    "psnr",
    "score_panorama",
    "ssim",
    "iter_render_frames",
    "pano_grid_for",
    "pinhole_for",
    "pixel_bearings",
    "project",
    "render_frames_from_equirect",
    "sample_equirect",
    "stitch",
    "undistort_frames",
    "frame_undistorter",
]
