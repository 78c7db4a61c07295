"""The small frozen dataclasses that carry data between pipeline stages. No work happens here.

Arrays are stored as given; loaders and generators are responsible for shapes and dtypes, which each field
documents. Time stamps are seconds on the recording's own clock (unix seconds for ECE276A files).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from orientrack.io.frame_stream import FrameStream

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RawImu:
    """An IMU log in raw 10-bit ADC counts, in the body frame's axis order (x forward, y left, z up).

    Attributes:
        t_s: (N,) strictly increasing sample times in s.
        acc_counts: (N, 3) accelerometer counts [Ax, Ay, Az], Ax and Ay already sign-flipped to the body frame
            (the ECE276A 2025 layout).
        gyro_counts: (N, 3) gyroscope counts [Wx, Wy, Wz].
        source: where the data came from (a file path or "synthetic").
    """

    t_s: Array
    acc_counts: Array
    gyro_counts: Array
    source: str = ""


@dataclass(frozen=True)
class ImuSamples:
    """A calibrated IMU log.

    Attributes:
        t_s: (N,) strictly increasing sample times in s.
        omega_body_rad_s: (N, 3) angular rate in the body frame, rad/s.
        acc_body_g: (N, 3) specific force in the body frame, g (reads +1 g along body z when level and still).
        source: where the data came from.
    """

    t_s: Array
    omega_body_rad_s: Array
    acc_body_g: Array
    source: str = ""


@dataclass(frozen=True)
class GroundTruth:
    """Reference orientations (motion capture), possibly with missing (all-NaN) frames.

    Attributes:
        t_s: (M,) non-decreasing times in s, on the reference system's clock.
        R_world_body: (M, 3, 3) orientation of the tracked body; NaN frames mark missing samples.
        source: where the data came from.
    """

    t_s: Array
    R_world_body: Array
    source: str = ""


@dataclass(frozen=True)
class CameraFrames:
    """A stack of RGB camera images.

    Attributes:
        t_s: (K,) non-decreasing frame times in s.
        images: (K, H, W, 3) uint8 RGB images, row 0 at the top; or a FrameStream of them (a video, image files or
            an (H, W, 3, K) stack read while iterated: :func:`orientrack.io.load_camera` with ``stream``).
        source: where the data came from.
    """

    t_s: Array
    images: NDArray[np.uint8] | FrameStream
    source: str = ""


@dataclass(frozen=True)
class BroadTrial:
    """One trial of the BROAD benchmark: calibrated 6-axis IMU, optical ground truth, movement mask.

    Attributes:
        imu: calibrated samples (acceleration converted from m/s^2 to g).
        truth: optical orientation at the IMU times (same clock, same length as the IMU).
        movement: (N,) bool, the samples BROAD scores on.
        rate_hz: sampling rate stated in the file.
        name: trial name (file stem).
    """

    imu: ImuSamples
    truth: GroundTruth
    movement: NDArray[np.bool_]
    rate_hz: float
    name: str = ""


@dataclass(frozen=True)
class Trajectory:
    """An orientation trajectory.

    Attributes:
        t_s: (N,) sample times in s.
        q_world_body: (N, 4) wxyz unit quaternions.
        source: what produced it (solver name or file).
    """

    t_s: Array
    q_world_body: Array
    source: str = ""
    meta: dict = field(default_factory=dict)
