"""The reference's world: which way is up in it, as the accelerometer sees it, and the reference turned to z up.

Motion capture worlds are not all z up (OptiTrack's default is y up). At rest and at slow turns the accelerometer
reads +1 g along up, so the specific force rotated into the reference's world points along its up axis
(:func:`world_up`). A reference with x or y up is turned to z up by a quarter turn (:func:`levelled`); one with
-x, -y or -z up is only reported (:data:`LEVELLED_AXES` says why).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import so3
from orientrack.calibration import check_imu_samples
from orientrack.conventions import SIGNED_AXES
from orientrack.data import GroundTruth, ImuSamples

Array = NDArray[np.float64]


_NAMES = tuple(SIGNED_AXES)
_AXES = np.array([SIGNED_AXES[name] for name in _NAMES])


@dataclass(frozen=True)
class WorldUp:
    """The reference world's up direction, as the accelerometer sees it, and the axis convention it points to.

    Attributes:
        up_world: (3,) unit up direction in the reference's world frame.
        axis: the world axis nearest to it: "+x", "-x", "+y", "-y", "+z" or "-z".
        off_axis_deg: angle between up_world and that axis, deg.
        R_zup_world: (3, 3) the rotation taking that axis to +z (a quarter or half turn about a world axis;
            identity for "+z"): R_zup_world @ R_world_body is the reference in a z-up world.
        samples: slowly turning samples averaged.
    """

    up_world: Array
    axis: str
    off_axis_deg: float
    R_zup_world: Array
    samples: int

    @property
    def levels(self) -> bool:
        """Whether a reference is turned to z up by R_zup_world (:data:`LEVELLED_AXES`: x or y up)."""
        return self.axis in LEVELLED_AXES


def world_up(
    imu: ImuSamples,
    truth: GroundTruth,
    *,
    clock_offset_s: float = 0.0,
    R_body_truth: ArrayLike | None = None,
    dropout_mask: ArrayLike | None = None,
    still_rate_rad_s: float = 0.3,
) -> WorldUp | None:
    """Where the reference's world has its up: the specific force at slow turns, rotated into that world.

    Motion capture worlds are not all z up (OptiTrack's default is y up). At rest the accelerometer reads +1 g
    along up, so up_world = mean of R_world_truthbody R_body_truth^T a_t over samples turning slower than
    ``still_rate_rad_s``, normalised. Only the nearest axis is used to level a reference (the mean carries the
    accelerometer's bias and the linear accelerations, a few degrees), never the measured direction itself.

    Args:
        imu: calibrated samples (rates rad/s, specific force g).
        truth: the reference, on its own clock and in its own body frame (NaN frames allowed).
        clock_offset_s: truth clock minus IMU clock, s.
        R_body_truth: (3, 3) truth-body -> IMU-body rotation (None: identity).
        dropout_mask: (N,) bool gyro dropouts (left out: their rates say nothing).
        still_rate_rad_s: slowly turning: |ω| below this, rad/s.
    Returns:
        WorldUp, or None when fewer than 20 slowly turning samples have a truth frame.
    """
    from orientrack.evaluate import align_truth

    t, omega, acc = check_imu_samples(imu)
    R_truth, valid = align_truth(t, truth, clock_offset_s, interpolate=True)
    use = slow_samples(omega, valid, dropout_mask, still_rate_rad_s)
    R_bt = np.eye(3) if R_body_truth is None else np.asarray(R_body_truth, dtype=float)
    return world_up_from_samples(R_truth[use] @ R_bt.T, acc[use])


def slow_samples(
    omega_body_rad_s: Array,
    valid: NDArray[np.bool_],
    dropout_mask: ArrayLike | None = None,
    still_rate_rad_s: float = 0.3,
) -> NDArray[np.bool_]:
    """The samples :func:`world_up` averages: with a truth frame (``valid``), turning slower than
    ``still_rate_rad_s`` (rad/s, of the (N, 3) rates), outside the gyro dropouts."""
    use = valid & (np.linalg.norm(omega_body_rad_s, axis=1) < still_rate_rad_s)
    if dropout_mask is not None:
        use &= ~np.asarray(dropout_mask, dtype=bool)
    return use


def world_up_from_samples(R_world_imu: Array, acc_body_g: Array) -> WorldUp | None:
    """:func:`world_up` from samples already chosen: the IMU body's reference orientation and its specific force.

    Args:
        R_world_imu: (K, 3, 3) R_world_truthbody R_body_truth^T at the chosen samples.
        acc_body_g: (K, 3) specific force there, g.
    Returns:
        WorldUp, or None for fewer than 20 samples.
    """
    if len(acc_body_g) < 20:
        return None
    v = np.einsum("nij,nj->i", R_world_imu, acc_body_g)
    up = v / max(float(np.linalg.norm(v)), 1e-12)
    k = int(np.argmax(_AXES @ up))
    off = float(np.degrees(np.arccos(np.clip(_AXES[k] @ up, -1.0, 1.0))))
    return WorldUp(up, _NAMES[k], off, _to_z(_AXES[k]), int(len(acc_body_g)))


def _to_z(axis: Array) -> Array:
    """The rotation taking a unit world axis to +z: a quarter turn about a perpendicular axis, or a half turn."""
    if axis[2] > 0.5:
        return np.eye(3)
    if axis[2] < -0.5:
        return so3.exp(np.array([np.pi, 0.0, 0.0]))
    rot_axis = np.cross(axis, [0.0, 0.0, 1.0])
    return so3.exp(rot_axis / np.linalg.norm(rot_axis) * (np.pi / 2))


LEVELLED_AXES = ("+x", "+y")
"""World up axes a reference is turned from (a quarter turn to z up): y up is OptiTrack's (and many graphics
tools') convention. A reference whose up comes out along -x, -y or -z is left as it is: that is as likely an
accelerometer that reports gravity instead of specific force (+1 g up at rest) as a z-down (NED) world, and
turning the reference to agree would hide the first."""


def levelled(truth: GroundTruth, R_zup_world: ArrayLike) -> GroundTruth:
    """The reference in the z-up world: R_zup_world @ R_world_body for every frame (NaN frames stay NaN)."""
    R = np.einsum(
        "ij,njk->nik", np.asarray(R_zup_world, dtype=float), np.asarray(truth.R_world_body, dtype=float)
    )
    return GroundTruth(np.asarray(truth.t_s, dtype=float), R, truth.source)
