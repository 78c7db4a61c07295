"""What ``orientrack track`` runs (:class:`TrackConfig`) and what a run produced (:class:`TrackOutputs`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import evaluate, trajectory
from orientrack.data import GroundTruth, ImuSamples

Array = NDArray[np.float64]
Progress = Callable[[str, int, int], None]
"""progress(stage, done, total): called as long steps advance, so a front end can draw a bar."""


SOLVERS = ("gyro", "pgd", "gn")


@dataclass(frozen=True)
class TrackConfig:
    """What ``orientrack track`` runs.

    Attributes:
        solver: the solver whose trajectory is written to trajectory.csv ("gyro", "pgd" or "gn").
        compare: also run every other solver and report each in metrics.json.
        options: solver knobs (None: the defaults of :class:`orientrack.trajectory.SolverOptions`). The input's
            preset (:data:`orientrack.presets.SOLVER_PRESETS`) fills the fields left at their defaults; a field set
            to anything else is kept.
        use_preset: apply the input's preset; False runs the solvers with ``options`` as given (the gyro timing
            still the input's), for ablations.
        cost: "full" (weights, robust loss, bias state; the default) or "original" (the original method's cost).
        calibration_path: a calibration JSON (``orientrack calibrate``) or a built-in name (``ece276a``): a learned
            calibration of ADC counts for ECE276A/ESE650 files, a rate calibration for a CSV log or a BROAD trial;
            None keeps the datasheet (counts) or the samples as logged.
        max_static_s: cap on the initial static interval used for the biases, s.
        handle_dropouts: detect gyro lock-ups and drop their gyro residuals.
        fov_deg: camera field of view (horizontal, vertical), degrees (a pinhole with its principal point at the
            image centre), unless ``intrinsics`` are given.
        intrinsics: (fx, fy, cx, cy) in pixels (index-centred principal point, as OpenCV's camera matrix), or None.
        intrinsics_size: (width, height) of the images the intrinsics were calibrated on, or None: frames of another
            size (the same aspect) get them scaled (:func:`orientrack.io.scale_intrinsics`).
        distortion: the lens's distortion coefficients k1 [k2 [p1 [p2 [k3]]]] (OpenCV's order), or None for a
            pinhole: the panorama samples the frames through it, the refinement and the clock resample them to a
            pinhole camera first (:mod:`orientrack.panorama.lens`).
        distortion_model: "radtan" (OpenCV's radial-tangential) or "fisheye" (``cv2.fisheye``, k1-k4).
        camera_axes: the body axes the camera's optical axis and its image's right point along
            (:func:`orientrack.panorama.camera_mount`; default the ECE276A rig's, "+x" and "-y").
        camera_rotation: R_body_cam as three rows (a camera-IMU calibration's mounting, any rotation), or None: the
            mount of ``camera_axes``.
        time_rule, time_offset_s: a frame's orientation lookup ("past": the closest IMU sample in the past, or
            "slerp") and what is added to the camera's times to put them on the IMU's clock (IMU clock minus camera
            clock), s (:func:`orientrack.panorama.frame_orientations`).
        time_offset_auto: estimate ``time_offset_s`` from the frames (their rotation rate against the trajectory's,
            :mod:`orientrack.refine.clock`; needs the ``refine`` extra).
        pixels_per_rad: panorama resolution.
        projection, method, blend, band_sigma_px: panorama options (see :func:`orientrack.panorama.stitch`;
            band_sigma_px None: the blend's default for the frames and the panorama).
        refine: refine the camera rotations from the frames themselves (needs the ``refine`` extra).
        uncertainty: also compute the GN solution's tilt and heading standard deviation at every sample (its
            orientation covariance, :attr:`orientrack.trajectory.SolverOptions.covariance`): ``uncertainty.csv``,
            metrics.json's ``gn`` ``uncertainty``, the 2σ tilt band in error.png. Needs ``solver="gn"``.
        peers: other projects' filters (names of :data:`orientrack.peers.PEERS`) to run on the same calibrated
            samples and score beside our solvers (the ``bench`` extra).
        align_truth: fit the truth's clock offset and body rotation on this recording
            (:func:`orientrack.truth_align.align_truth_to_imu`) and score with them.
        cam_rate_hz: frame rate when the camera input is a folder of image files.
        cam_downscale: integer shrink factor of the camera's frames as they are read (box filter; ``intrinsics``
            without ``intrinsics_size`` are taken as the full-size frames' and scaled with them).
        cam_every: keep every n-th camera frame as they are read (1: all).
        acc_csv: the accelerometer's own CSV file, for a CSV log whose gyro file is the IMU path
            (:func:`orientrack.io.load_imu_csv`'s ``acc_path``).
        gyro_timing: the solvers' gyro timing ("forward" or "backward", see
            :class:`orientrack.trajectory.SolverOptions`); None: the input's own (a BROAD trial's, the one a rate
            calibration was fitted with), else ``options.gyro_timing``. A BROAD trial, or a rate calibration, with
            another timing is refused.
    """

    solver: str = "gn"
    compare: bool = False
    options: trajectory.SolverOptions | None = None
    use_preset: bool = True
    cost: str = "full"
    calibration_path: Path | None = None
    max_static_s: float = 5.0
    handle_dropouts: bool = True
    fov_deg: tuple[float, float] = (60.0, 45.0)
    intrinsics: tuple[float, float, float, float] | None = None
    intrinsics_size: tuple[int, int] | None = None
    distortion: tuple[float, ...] | None = None
    distortion_model: str = "radtan"
    camera_axes: tuple[str, str] = ("+x", "-y")
    camera_rotation: tuple[tuple[float, float, float], ...] | None = None
    time_rule: str = "past"
    time_offset_s: float = 0.0
    time_offset_auto: bool = False
    pixels_per_rad: float = 300.0
    projection: str = "cylindrical"
    method: str = "warp"
    blend: str = "feather"
    band_sigma_px: float | None = None
    refine: bool = False
    uncertainty: bool = False
    peers: tuple[str, ...] = ()
    align_truth: bool = False
    cam_rate_hz: float | None = None
    cam_downscale: int = 1
    cam_every: int = 1
    gyro_timing: str | None = None
    acc_csv: Path | None = None


@dataclass
class TrackOutputs:
    """Everything a track run produced, before it is written out."""

    source: str
    imu: ImuSamples
    calibration_summary: dict[str, Any]
    results: dict[str, trajectory.SolveResult]
    metrics: dict[str, Any]
    dropout_intervals: list[tuple[int, int]]
    truth: GroundTruth | None = None
    truth_R_at_imu: Array | None = None
    truth_valid: NDArray[np.bool_] | None = None
    panorama: Any = None
    refined: Array | None = None
    # With TrackConfig.uncertainty: the GN solution's per-sample tilt and heading sigma, rad.
    sigma_tilt_rad: Array | None = None
    sigma_heading_rad: Array | None = None
    R_body_truth: Array | None = None
    movement: NDArray[np.bool_] | None = None
    notes: list[str] = field(default_factory=list)
    # Peer filters run beside our solvers: name -> (q_world_body (N, 4), seconds).
    peer_runs: dict[str, tuple[Array, float]] = field(default_factory=dict)
    # The truth on the IMU samples, made by the first score and kept for the others (see _score).
    truth_at_samples: evaluate.TruthAtSamples | None = None
    # Truth slerped at the IMU times (under a learned clock offset), else the closest frame in the past.
    truth_interpolated: bool = False
