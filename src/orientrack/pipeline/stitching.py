"""Camera frames and a trajectory in, a panorama out (:func:`build_panorama`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.data import Trajectory
from orientrack.errors import OrientrackError
from orientrack.pipeline.camera import body_cam_rotation, panorama_frames, pinhole_frames, resolve_time_offset
from orientrack.pipeline.config import Progress, TrackConfig


def refine_counts(res: Any, inside: NDArray[np.bool_]) -> dict[str, Any]:
    """A refinement's ``pairs_used`` (how many frame pairs entered it) and ``rejected_frames`` (indices into all the
    camera's frames, of those ``inside`` the trajectory it was run on), as metrics.json reports them."""
    return {
        "pairs_used": int(len(res.pairs_used)),
        "rejected_frames": [int(k) for k in np.flatnonzero(inside)[res.rejected_frames]],
    }


def refine_note(pairs_used: int, rejected_frames: list[int], frames: int) -> str | None:
    """What to tell of a refinement that could not use every frame (None when it did): no pair matched at all
    (the rotations are the IMU's, unchanged), or frames without a verified link to the others (theirs kept)."""
    if pairs_used == 0:
        return (
            "refine: no pair of frames matched (too few features, or too little overlap): the rotations are the "
            "IMU's, unrefined"
        )
    if rejected_frames:
        shown = ", ".join(str(k) for k in rejected_frames[:8]) + (", ..." if len(rejected_frames) > 8 else "")
        return (
            f"refine: {len(rejected_frames)} of {frames} frame(s) matched no other frame ({shown}): their rotations "
            "are the IMU's, unrefined"
        )
    return None


def build_panorama(
    frames: Any,
    traj: Trajectory,
    config: TrackConfig,
    progress: Progress | None = None,
    *,
    extent: str = "auto",
    size: tuple[int, int] | None = None,
    gain_compensation: bool = False,
    refine_frames: bool = False,
) -> Any:
    """Stitch camera frames with orientations looked up in a trajectory.

    Args:
        frames: CameraFrames.
        traj: the IMU trajectory (q_world_body at IMU times).
        config: projection, method, blend, resolution, field of view, camera mount and the frames' time lookup
            (``time_rule``, ``time_offset_s``).
        progress: optional progress callback.
        extent, size: panorama extent ("auto" from the data, "full" sphere/cylinder) and size (W, H) in pixels.
        gain_compensation: equalise per-frame exposure before blending.
        refine_frames: refine the frame rotations by matching the frames (``track --refine`` corrects the
            trajectory instead, before it gets here).
    Returns:
        orientrack.panorama.PanoramaResult; ``meta["frames_outside_trajectory"]`` counts the frames left out because
        they were taken before the trajectory starts or after it ends (no orientation is known for them).
    Raises:
        OrientrackError: no frame lies within the trajectory's time span (another clock: ``time_offset_s``).
    """
    from orientrack import panorama

    config, clock = resolve_time_offset(frames, config, traj.t_s, q_world_body=traj.q_world_body)
    time_offset_s = config.time_offset_s
    inside = frames_inside(frames.t_s, traj.t_s, time_offset_s)
    t_cam = np.asarray(frames.t_s, dtype=float)
    q_frames = panorama.frame_orientations(
        t_cam[inside], traj.t_s, traj.q_world_body, rule=config.time_rule, offset_s=time_offset_s
    )
    used = frames.images if inside.all() else frames.images[inside]
    R_body_cam = body_cam_rotation(config)
    if refine_frames:  # on the pinhole frames of the frame's size: every pixel of them seen
        from orientrack import refine

        pin_images, pin_cam = pinhole_frames(frames, config, used)
        q_body_cam = quat.from_matrix(R_body_cam)
        res = refine.refine_rotations(pin_images, quat.multiply(q_frames, q_body_cam), pin_cam.K)
        q_frames = quat.multiply(res.q_world_cam, quat.conjugate(q_body_cam))
        refined_meta = refine_counts(res, inside)
    images, cam, lens = panorama_frames(frames, config, used)

    def cb(done: int, total: int) -> None:
        if progress is not None:
            progress("panorama", done, total)

    result = panorama.stitch(
        images,
        q_frames,
        cam,
        R_body_cam=R_body_cam,
        projection=config.projection,
        method=config.method,
        blend=config.blend,
        band_sigma_px=config.band_sigma_px,
        extent=extent,
        size=size,
        pixels_per_rad=config.pixels_per_rad,
        gain_compensation=gain_compensation,
        progress=cb,
        lens=lens,
    )
    result.meta["frames_outside_trajectory"] = int(np.sum(~inside))
    if refine_frames:
        result.meta["refine"] = refined_meta
    result.meta["time_offset_s"] = float(time_offset_s)
    if clock is not None:
        result.meta["time_offset_estimate"] = clock
    return result


def frames_inside(cam_t_s: Any, traj_t_s: Any, offset_s: float = 0.0) -> NDArray[np.bool_]:
    """:func:`frames_within` (the same arguments and mask, some True), refusing a camera with no frame inside the
    trajectory's time span.

    Raises:
        OrientrackError: no frame inside (the message names ``--time-offset-s``).
    """
    inside = frames_within(cam_t_s, traj_t_s, offset_s)
    if not inside.any():
        t_cam = np.asarray(cam_t_s, dtype=float) + float(offset_s)
        tr = np.asarray(traj_t_s, dtype=float)
        raise OrientrackError(
            f"expected camera frames within the trajectory's time span {tr[0]:.3f}..{tr[-1]:.3f} s, got "
            f"frames at {t_cam[0]:.3f}..{t_cam[-1]:.3f} s (camera times plus the offset {offset_s:g} s): "
            + (
                "a camera on another clock needs --time-offset-s (or auto)"
                if offset_s == 0
                else "is --time-offset-s right (IMU clock minus camera clock)?"
            )
        )
    return inside


def frames_within(cam_t_s: Any, traj_t_s: Any, offset_s: float = 0.0) -> NDArray[np.bool_]:
    """Which camera frames fall within a trajectory's time span, plus one of its sample periods at the end and half
    of one at the start (a frame stamped a fraction of a sample before the first, as an estimated clock offset of
    -0.1 ms puts the first frame of a camera that starts with the IMU, takes the first orientation).

    Args:
        cam_t_s: (K,) camera times, s (camera clock).
        traj_t_s: (N,) trajectory times, s (IMU clock).
        offset_s: added to the camera times to put them on the IMU clock, s.
    Returns:
        (K,) bool.
    """
    t = np.asarray(cam_t_s, dtype=float) + float(offset_s)
    tr = np.asarray(traj_t_s, dtype=float)
    period = float(np.median(np.diff(tr))) if tr.size > 1 else 0.0
    return (t >= tr[0] - 0.5 * period) & (t <= tr[-1] + period)
