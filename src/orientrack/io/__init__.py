"""Files in and out: one loader per file family (ECE276A/ESE650, BROAD, calibrated CSV, camera), a
restricted unpickler and atomic writers.

Every loader raises :class:`orientrack.errors.OrientrackError` naming the file and saying what was expected and
what came; data that load but deserve attention (repaired timestamps, ADC saturation, gray frames) raise a
:class:`DataWarning`. Pickles are always read with :func:`safe_pickle_load`, never plain ``pickle.load``.
"""

from orientrack.io._files import DataWarning, load_container
from orientrack.io.atomic import (
    IMAGE_FORMATS,
    atomic_save_image,
    atomic_save_png,
    atomic_write_bytes,
    atomic_write_text,
    atomic_write_with,
    image_format,
)
from orientrack.io.broad import BROAD_GYRO_TIMING, is_broad_file, load_broad
from orientrack.io.camera import load_camera, load_image, save_camera_pickle
from orientrack.io.camera_calibration import CameraCalibration, load_camera_calibration, scale_intrinsics
from orientrack.io.ece276a import ADC_MAX_COUNTS, load_imu, load_vicon
from orientrack.io.frame_stream import FrameStream
from orientrack.io.imu_csv import format_imu_csv, is_csv_file, load_imu_csv, load_truth_csv
from orientrack.io.safe_pickle import (
    DEFAULT_MAX_ARRAY_BYTES,
    DEFAULT_MAX_FILE_BYTES,
    UnsafePickleError,
    safe_pickle_load,
    safe_pickle_loads,
)
from orientrack.io.trajectory_csv import format_trajectory_csv, load_trajectory_csv

__all__ = [
    "ADC_MAX_COUNTS",
    "DEFAULT_MAX_ARRAY_BYTES",
    "DEFAULT_MAX_FILE_BYTES",
    "DataWarning",
    "UnsafePickleError",
    "IMAGE_FORMATS",
    "atomic_save_image",
    "atomic_save_png",
    "image_format",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_with",
    "BROAD_GYRO_TIMING",
    "CameraCalibration",
    "FrameStream",
    "format_imu_csv",
    "format_trajectory_csv",
    "is_csv_file",
    "is_broad_file",
    "load_broad",
    "load_camera",
    "load_camera_calibration",
    "load_container",
    "load_image",
    "load_imu",
    "load_imu_csv",
    "load_trajectory_csv",
    "load_truth_csv",
    "load_vicon",
    "safe_pickle_load",
    "scale_intrinsics",
    "safe_pickle_loads",
    "save_camera_pickle",
]
