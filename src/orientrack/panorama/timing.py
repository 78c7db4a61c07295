"""Orientation of each camera frame, looked up in an IMU trajectory."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat
from orientrack.errors import OrientrackError

Array = NDArray[np.float64]

RULES = ("past", "slerp")


def frame_orientations(
    cam_t_s: ArrayLike,
    traj_t_s: ArrayLike,
    q_world_body: ArrayLike,
    rule: str = "past",
    offset_s: float = 0.0,
) -> Array:
    """Body orientation at each camera time.

    The camera time ``t`` is first moved onto the trajectory clock: ``t_imu = t + offset_s``.

    * ``rule="past"`` (the original method): the latest trajectory sample at or before ``t_imu`` (binary
      search); times before the first sample take the first one.
    * ``rule="slerp"``: slerp between the two samples around ``t_imu``; clamped to the first/last sample
      outside the trajectory's time span.

    Args:
        cam_t_s: (K,) camera frame times in s.
        traj_t_s: (N,) non-decreasing trajectory times in s.
        q_world_body: (N, 4) wxyz orientations at traj_t_s.
        rule: "past" or "slerp".
        offset_s: camera-to-IMU clock offset in s (added to the camera times).
    Returns:
        (K, 4) wxyz q_world_body per frame.
    """
    t_cam = np.asarray(cam_t_s, dtype=float).reshape(-1) + float(offset_s)
    t = np.asarray(traj_t_s, dtype=float).reshape(-1)
    q = np.asarray(q_world_body, dtype=float)
    if rule not in RULES:
        raise OrientrackError(f"expected rule in {RULES}, got {rule!r}")
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] != t.shape[0] or t.shape[0] == 0:
        raise OrientrackError(
            f"expected q_world_body of shape (N, 4) matching traj_t_s of shape (N,), N >= 1, "
            f"got {q.shape} and {t.shape}"
        )
    if np.any(np.diff(t) < 0):
        raise OrientrackError("expected non-decreasing trajectory times traj_t_s")
    n = len(t)
    if rule == "past":
        idx = np.clip(np.searchsorted(t, t_cam, side="right") - 1, 0, n - 1)
        return q[idx].copy()
    return quat.interpolate(t, q, t_cam)
