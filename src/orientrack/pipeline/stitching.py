"""Camera frames and a trajectory in, a panorama out (:func:`build_panorama`)."""

from __future__ import annotations

import math
from typing import Any

from orientrack import quat
from orientrack.data import Trajectory
from orientrack.pipeline.config import Progress, TrackConfig


def camera_for_frames(frames: Any, config: TrackConfig) -> Any:
    """The pinhole camera of a frame stack (its image size) with the run's field of view."""
    from orientrack import panorama

    h, w = frames.images.shape[1:3]
    return panorama.camera_from_fov(w, h, math.radians(config.fov_deg[0]), math.radians(config.fov_deg[1]))


def build_panorama(
    frames: Any,
    traj: Trajectory,
    config: TrackConfig,
    progress: Progress | None = None,
    *,
    extent: str = "auto",
    size: tuple[int, int] | None = None,
    time_rule: str = "past",
    time_offset_s: float = 0.0,
    gain_compensation: bool = False,
    refine_frames: bool = False,
) -> Any:
    """Stitch camera frames with orientations looked up in a trajectory.

    Args:
        frames: CameraFrames.
        traj: the IMU trajectory (q_world_body at IMU times).
        config: projection, method, blend, resolution and field of view.
        progress: optional progress callback.
        extent, size: panorama extent ("auto" from the data, "full" sphere/cylinder) and size (W, H) in pixels.
        time_rule, time_offset_s: frame orientation lookup ("past": closest in the past, "slerp"), and the
            camera clock minus the IMU clock, s.
        gain_compensation: equalise per-frame exposure before blending.
        refine_frames: refine the frame rotations by matching the frames (``track --refine`` corrects the
            trajectory instead, before it gets here).
    Returns:
        orientrack.panorama.PanoramaResult.
    """
    from orientrack import panorama

    cam = camera_for_frames(frames, config)
    q_frames = panorama.frame_orientations(
        frames.t_s, traj.t_s, traj.q_world_body, rule=time_rule, offset_s=time_offset_s
    )
    if refine_frames:
        from orientrack import refine
        from orientrack.conventions import R_BODY_CAM

        q_body_cam = quat.from_matrix(R_BODY_CAM)
        res = refine.refine_rotations(frames.images, quat.multiply(q_frames, q_body_cam), cam.K)
        q_frames = quat.multiply(res.q_world_cam, quat.conjugate(q_body_cam))

    def cb(done: int, total: int) -> None:
        if progress is not None:
            progress("panorama", done, total)

    return panorama.stitch(
        frames.images,
        q_frames,
        cam,
        projection=config.projection,
        method=config.method,
        blend=config.blend,
        extent=extent,
        size=size,
        pixels_per_rad=config.pixels_per_rad,
        gain_compensation=gain_compensation,
        progress=cb,
    )
