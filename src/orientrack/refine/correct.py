"""Carry image-refined frame orientations back onto the IMU trajectory.

The correction of frame k is a world-frame (left) rotation C_k = q_world_body_refined(t_k) ⊗ q_world_body_imu(t_k)*,
because heading drift and dropout losses are rotations of the whole estimate about world axes. Between frames
the correction is slerped in time; before the first and after the last valid frame it is held.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat
from orientrack.conventions import R_BODY_CAM
from orientrack.errors import OrientrackError
from orientrack.refine.bundle import Progress, RefineOptions, RefineResult, refine_rotations

Array = NDArray[np.float64]


def correct_trajectory(
    t_s: ArrayLike,
    q_world_body: ArrayLike,
    cam_t_s: ArrayLike,
    q_refined_frames: ArrayLike,
    q_body_cam: ArrayLike | None = None,
    valid: ArrayLike | None = None,
) -> Array:
    """Correct an IMU trajectory with image-refined camera orientations.

    q_corrected(t) = C(t) ⊗ q_world_body(t), with C slerped between the per-frame corrections
    C_k = (q_world_cam_k ⊗ q_body_cam*) ⊗ q_world_body(t_k)*.

    Args:
        t_s: (N,) IMU sample times, s, non-decreasing.
        q_world_body: (N, 4) wxyz IMU orientation estimate.
        cam_t_s: (K,) frame times on the same clock, s, non-decreasing.
        q_refined_frames: (K, 4) wxyz refined q_world_cam (e.g. RefineResult.q_world_cam).
        q_body_cam: (4,) wxyz camera mounting; default :data:`orientrack.conventions.R_BODY_CAM`. Pass the
            identity if q_refined_frames are already body orientations.
        valid: (K,) bool, frames to use (e.g. False for RefineResult.rejected_frames); default all.
    Returns:
        (N, 4) wxyz corrected q_world_body. With no valid frame, the input unchanged.
    """
    t = np.asarray(t_s, dtype=float)
    q_imu = quat.normalize(np.asarray(q_world_body, dtype=float))
    tc = np.asarray(cam_t_s, dtype=float)
    q_ref = np.asarray(q_refined_frames, dtype=float)
    if t.ndim != 1 or q_imu.shape != (len(t), 4):
        raise OrientrackError(f"expected t_s (N,) and q_world_body (N, 4), got {t.shape} and {q_imu.shape}")
    if tc.ndim != 1 or q_ref.shape != (len(tc), 4):
        raise OrientrackError(
            f"expected cam_t_s (K,) and q_refined_frames (K, 4), got {tc.shape} and {q_ref.shape}"
        )
    if len(t) == 0:
        raise OrientrackError("expected at least one IMU sample, got 0")
    mask = np.ones(len(tc), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if mask.shape != tc.shape:
        raise OrientrackError(f"expected valid of shape {tc.shape}, got {mask.shape}")
    if not mask.any():
        return q_imu.copy()
    q_bc = (
        quat.from_matrix(R_BODY_CAM) if q_body_cam is None else quat.normalize(np.asarray(q_body_cam, float))
    )
    tc, q_ref = tc[mask], quat.normalize(q_ref[mask])
    q_ref_body = quat.multiply(q_ref, quat.conjugate(q_bc))
    C = quat.multiply(q_ref_body, quat.conjugate(quat.interpolate(t, q_imu, tc)))
    # Make consecutive corrections share a hemisphere so the slerp takes the short way.
    C = quat.canonical(C)
    for k in range(1, len(C)):
        if np.dot(C[k], C[k - 1]) < 0:
            C[k] = -C[k]
    return quat.normalize(quat.multiply(quat.interpolate(tc, C, t), q_imu))


def refine_trajectory(
    t_s: ArrayLike,
    q_world_body: ArrayLike,
    cam_t_s: ArrayLike,
    images: NDArray[np.uint8] | list[NDArray[np.uint8]],
    K_matrix: ArrayLike,
    q_body_cam: ArrayLike | None = None,
    options: RefineOptions | None = None,
    progress: Progress | None = None,
) -> tuple[Array, RefineResult]:
    """``track --refine`` in one call: start the frames at the IMU orientation, refine, correct the trajectory.

    Args:
        t_s: (N,) IMU sample times, s.
        q_world_body: (N, 4) wxyz IMU orientation estimate.
        cam_t_s: (K,) frame times on the IMU clock, s.
        images: (K, H, W, 3) uint8 RGB frames (or a stream of them: :func:`refine_rotations`).
        K_matrix: (3, 3) or (K, 3, 3) intrinsics, pixels.
        q_body_cam: (4,) wxyz camera mounting; default :data:`orientrack.conventions.R_BODY_CAM`.
        options: refinement options (the IMU prior is on by default).
        progress: progress callback of :func:`refine_rotations`.
    Returns:
        ((N, 4) corrected q_world_body, the refinement result with the frames' q_world_cam).
    """
    q_bc = (
        quat.from_matrix(R_BODY_CAM) if q_body_cam is None else quat.normalize(np.asarray(q_body_cam, float))
    )
    q_init = quat.multiply(quat.interpolate(t_s, q_world_body, cam_t_s), q_bc)
    res = refine_rotations(images, q_init, K_matrix, options, progress)
    valid = np.ones(len(q_init), dtype=bool)
    valid[res.rejected_frames] = False
    return correct_trajectory(t_s, q_world_body, cam_t_s, res.q_world_cam, q_bc, valid), res
