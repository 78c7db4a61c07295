"""``orientrack calibrate``: recordings with motion capture in, a calibration out (:func:`calibrate`).

Three kinds of input, one kind per call: ECE276A/ESE650 ADC counts with VICON (a learned calibration,
:mod:`orientrack.calibration_fit`), calibrated CSV logs with a reference CSV, and BROAD trials, which carry their
own optical truth (both a rate calibration, :mod:`orientrack.calibration_rates`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orientrack import calibration_fit, calibration_rates, dropouts, io
from orientrack.errors import OrientrackError
from orientrack.pipeline.inputs import load_truth
from orientrack.pipeline.writing import prepare_out_dir

CALIBRATION_INPUTS = ("counts", "csv", "broad")


def calibration_input(
    imu_paths: Sequence[Path],
    truth_paths: Sequence[Path],
    gyro_timing: str | None = None,
    acc_paths: Sequence[Path] = (),
) -> str:
    """Which kind of recordings a calibration is asked of (a key of :data:`CALIBRATION_INPUTS`), or an
    OrientrackError saying what does not fit: a mix of kinds, a reference too many or too few, a gyro timing where
    none may be chosen, accelerometer files other than one per CSV log. Cheap (file names and headers): a front end
    checks its arguments with it before the fit."""
    broad = [io.is_broad_file(p) for p in imu_paths]
    if any(broad) and (not all(broad) or truth_paths):
        raise OrientrackError(
            "expected every --imu a BROAD trial and no --vicon/--truth (a trial carries its own), or none"
        )
    if not any(broad) and len(imu_paths) != len(truth_paths):
        raise OrientrackError(
            f"expected one --vicon per --imu, got {len(imu_paths)} --imu and {len(truth_paths)} --vicon"
        )
    if any(broad):
        if (gyro_timing or io.BROAD_GYRO_TIMING) != io.BROAD_GYRO_TIMING:
            raise OrientrackError(
                f"expected --gyro-timing {io.BROAD_GYRO_TIMING} (or none) for BROAD trials: their gyro sample ends "
                f"its interval, and track integrates them so"
            )
        return "broad"
    csv_logs = [io.is_csv_file(p) for p in imu_paths]
    if any(csv_logs):
        if not all(csv_logs):
            raise OrientrackError(
                "expected every --imu a CSV log (rad/s, g) or none: a calibration is of one kind"
            )
        if acc_paths and len(acc_paths) != len(imu_paths):
            raise OrientrackError(
                f"expected one --acc-csv per --imu (each log's accelerometer file, in order) or none, got "
                f"{len(imu_paths)} --imu and {len(acc_paths)} --acc-csv"
            )
        return "csv"
    if acc_paths:
        raise OrientrackError(
            "expected --acc-csv with CSV logs only (the accelerometer file of a logger that writes each sensor to "
            "its own): the --imu here are not CSV logs"
        )
    if gyro_timing is not None:
        raise OrientrackError(
            "expected --gyro-timing with CSV logs only: the ADC-count calibration pairs each gyro sample with the "
            "interval that starts at it"
        )
    return "counts"


def calibrate(
    imu_paths: Sequence[Path],
    truth_paths: Sequence[Path],
    gyro_timing: str | None = None,
    acc_paths: Sequence[Path] = (),
) -> calibration_fit.LearnedCalibration | calibration_rates.RateCalibration:
    """Fit a calibration jointly over recordings of one kind (:func:`calibration_input` says which, or why not).

    Args:
        imu_paths: IMU files: all ADC-count files (.p/.mat), all calibrated CSV logs, or all BROAD trials.
        truth_paths: one reference per IMU file (a VICON file or a reference CSV); none for BROAD.
        gyro_timing: the gyro timing to fit with (CSV logs: default "forward"; BROAD: only its own, backward);
            refused for ADC counts, whose calibration pairs each sample with the interval that starts at it.
        acc_paths: CSV logs only: each IMU file's accelerometer file (the IMU files then the gyro's), or none.
    Returns:
        LearnedCalibration (ADC counts) or RateCalibration.
    """
    kind = calibration_input(imu_paths, truth_paths, gyro_timing, acc_paths)
    if kind == "broad":
        trials = [io.load_broad(p) for p in imu_paths]
        return calibration_rates.fit_rate_calibration(
            [(t.imu, t.truth) for t in trials], gyro_timing=io.BROAD_GYRO_TIMING
        )
    if kind == "csv":
        return _csv_logs(imu_paths, truth_paths, gyro_timing, acc_paths)
    recordings = []
    drops: list[list[tuple[int, int]] | None] = []
    for imu_path, vicon_path in zip(imu_paths, truth_paths, strict=True):
        raw = io.load_imu(imu_path)
        recordings.append((raw, load_truth(vicon_path)))  # a VICON file, or its frames as a reference CSV
        drops.append(dropouts.with_time_gaps(dropouts.detect_gyro_dropouts(raw), raw.t_s))
    return calibration_fit.fit_calibration(recordings, dropouts=drops)


def _csv_logs(
    imu_paths: Sequence[Path], truth_paths: Sequence[Path], gyro_timing: str | None, acc_paths: Sequence[Path]
) -> calibration_rates.RateCalibration:
    """A rate calibration of logs already in rad/s and g (each in one file, or with its accelerometer's file)."""
    recordings, masks = [], []
    accs: Sequence[Path | None] = acc_paths or [None] * len(imu_paths)
    for imu_path, truth_path, acc_path in zip(imu_paths, truth_paths, accs, strict=True):
        imu = io.load_imu_csv(imu_path, acc_path=acc_path)
        recordings.append((imu, load_truth(truth_path)))
        invalid = dropouts.with_time_gaps(dropouts.detect_stuck_gyro(imu), imu.t_s)
        masks.append(dropouts.dropout_mask(len(imu.t_s), invalid))
    return calibration_rates.fit_rate_calibration(recordings, masks, gyro_timing=gyro_timing or "forward")


def save_calibration(path: Path, cal: Any) -> str:
    """Write either kind of calibration as JSON (creating the folder); returns its printable summary."""
    prepare_out_dir(path.parent, True, ())
    if isinstance(cal, calibration_rates.RateCalibration):
        calibration_rates.save_rate_calibration(path, cal)
        return calibration_rates.format_rate_calibration(cal)
    calibration_fit.save_calibration(path, cal)
    return calibration_fit.format_learned_calibration(cal)
