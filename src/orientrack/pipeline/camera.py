"""The run's camera: its model (intrinsics or field of view, lens distortion), its mounting on the body, and its
frames as the stitcher and the refinement take them (pinhole images)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import io
from orientrack.errors import OrientrackError
from orientrack.pipeline.config import TrackConfig


def load_frames(cam_path: Any, config: TrackConfig) -> Any:
    """The run's camera frames (:func:`orientrack.io.load_camera` with its rate, downscale and frame step); a video's,
    image files' or a course-layout stack's as a stream, read while the panorama is stitched
    (:class:`orientrack.io.FrameStream`)."""
    return io.load_camera(
        cam_path,
        rate_hz=config.cam_rate_hz,
        downscale=config.cam_downscale,
        every=config.cam_every,
        stream=True,
    )


def camera_for_frames(frames: Any, config: TrackConfig) -> Any:
    """The camera of a frame stack (its image size) with the run's intrinsics, or its field of view."""
    from orientrack import panorama

    h, w = frames.images.shape[1:3]
    if config.intrinsics is None:
        return panorama.camera_from_fov(
            w, h, math.radians(config.fov_deg[0]), math.radians(config.fov_deg[1])
        )
    size = config.intrinsics_size
    intrinsics = config.intrinsics
    if size is None and config.cam_downscale > 1:  # given for the frames as recorded: shrunk with them
        n = float(config.cam_downscale)
        fx, fy, cx, cy = (float(x) for x in intrinsics)
        intrinsics = (fx / n, fy / n, (cx + 0.5) / n - 0.5, (cy + 0.5) / n - 0.5)
    fx, fy, cx, cy = io.scale_intrinsics(intrinsics, size, w, h)
    if not (fx > 0 and fy > 0 and math.isfinite(cx) and math.isfinite(cy)):
        raise OrientrackError(
            f"expected intrinsics fx fy cx cy with positive focal lengths, got {config.intrinsics}"
        )
    return panorama.Camera(int(w), int(h), fx, fy, cx, cy)


def body_cam_rotation(config: TrackConfig) -> NDArray[np.float64]:
    """R_body_cam of the run's camera: ``camera_rotation`` if given, else the mount of ``camera_axes``."""
    from orientrack import panorama

    if config.camera_rotation is not None:
        return np.asarray(config.camera_rotation, dtype=float)
    return panorama.camera_mount(*config.camera_axes)


def pinhole_frames(frames: Any, config: TrackConfig, images: Any = None) -> tuple[Any, Any]:
    """The frames as the stitcher and the refinement take them: pinhole images and their camera.

    Args:
        frames: CameraFrames.
        config: the run's camera (``intrinsics`` or ``fov_deg``, ``distortion``).
        images: (K, H, W, 3) uint8 or a FrameStream, a selection of the frames' images (default all).
    Returns:
        (images, camera): as given for a pinhole camera; resampled to :func:`orientrack.panorama.pinhole_for`'s
        camera for a distorted lens (a stream: each frame as it is read).
    """
    from orientrack import panorama

    cam = camera_for_frames(frames, config)
    imgs = frames.images if images is None else images
    if config.distortion is None:
        return imgs, cam
    if isinstance(imgs, io.FrameStream):
        undistort, pinhole = panorama.frame_undistorter(cam, config.distortion, config.distortion_model)
        return imgs.mapped(undistort), pinhole
    return panorama.undistort_frames(np.asarray(imgs), cam, config.distortion, config.distortion_model)


def panorama_frames(frames: Any, config: TrackConfig, images: Any = None) -> tuple[Any, Any, Any]:
    """The frames as the panorama stitches them: :func:`pinhole_frames`, except that a lens's frames are not
    resampled at all; the warp samples them through the lens (:func:`orientrack.panorama.lens.lens_view`; the
    pinhole of the frame's own size must shrink the focal length to hold a wide lens's view, and gives up what lies
    past 90 degrees).

    Returns:
        (images, camera, lens): ``lens`` the LensView to stitch with, or None (a pinhole camera).
    """
    from orientrack.panorama import lens

    if config.distortion is None:
        return (*pinhole_frames(frames, config, images), None)
    cam = camera_for_frames(frames, config)
    imgs = frames.images if images is None else images
    return imgs, cam, lens.lens_view(cam, config.distortion, config.distortion_model)


def resolve_time_offset(
    frames: Any, config: TrackConfig, ref_t_s: Any, **reference: Any
) -> tuple[TrackConfig, dict[str, Any] | None]:
    """The run's config with ``time_offset_auto`` resolved: the camera-IMU offset estimated from the frames'
    rotation against the body's (:func:`orientrack.refine.clock.estimate_time_offset`; ``reference``: its
    ``omega_rad_s``, the calibrated gyro with its dropouts NaN, or ``q_world_body``, a trajectory).

    Returns:
        (config with ``time_offset_s`` set and ``time_offset_auto`` off, the estimate's figures for metrics.json),
        or (config, None) when the offset was given.
    """
    if not config.time_offset_auto:
        return config, None
    from dataclasses import replace

    from orientrack.refine.clock import estimate_time_offset, pair_starts

    if config.distortion is None and isinstance(frames.images, np.ndarray):
        source, cam = pinhole_frames(frames, config)  # the stack itself
    else:  # only the measured pairs' frames read (a stream) and resampled to the pinhole (a lens): a copy of a long
        starts = pair_starts(len(frames.t_s))  # video's stack would double its memory here
        used = np.union1d(starts, starts + 1)
        images, cam = pinhole_frames(frames, config, frames.images[used])
        source = _Frames(used, images)
    est = estimate_time_offset(source, frames.t_s, cam.K, ref_t_s, **reference)
    info = {
        "time_offset_s": est.offset_s,
        "correlation": est.correlation,
        "pairs": est.pairs,
        "pairs_left_out": est.pairs_left_out,
    }
    return replace(config, time_offset_s=est.offset_s, time_offset_auto=False), info


class _Frames:
    """Frames ``indices`` of a stack, as ``frames[k]`` of the whole stack, read in increasing k (the clock's order):
    ``images`` (an array or a stream of those frames) is iterated as far as the frame asked for, the last two kept
    (a pair's first frame is the previous pair's second when pairs touch)."""

    def __init__(self, indices: NDArray[np.int64], images: Any) -> None:
        self._next = zip(indices.tolist(), images, strict=True)
        self._kept: dict[int, NDArray[np.uint8]] = {}

    def __getitem__(self, k: int) -> NDArray[np.uint8]:
        k = int(k)
        while k not in self._kept:
            j, img = next(self._next, (-1, None))
            if img is None or j > k:
                raise OrientrackError(f"frame {k} is not among the frames to read, or was read already")
            last = max(self._kept, default=None)
            self._kept = {} if last is None else {last: self._kept[last]}
            self._kept[j] = img
        return self._kept[k]


def describe_clock(clock: dict[str, Any], reference: str) -> str:
    """One line on an estimated camera clock (:func:`resolve_time_offset`'s figures) against ``reference``."""
    wild = clock.get("pairs_left_out", 0)
    left = f", {wild} wild pairs left out" if wild else ""
    return (
        f"camera clock: {clock['time_offset_s']:+.4f} s added to the frames' times (estimated from their rotation "
        f"against the {reference}'s, correlation {clock['correlation']:.3f} over {clock['pairs']} pairs{left})"
    )
