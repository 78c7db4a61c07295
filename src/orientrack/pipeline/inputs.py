"""A recording in: its IMU samples in rad/s and g, its ground truth, its gyro dropouts, its calibration and the
solvers' gyro timing, for each kind of input (ECE276A/ESE650 ADC counts, a BROAD trial, a calibrated CSV log)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import calibration, calibration_fit, calibration_rates, dropouts, io, trajectory, units_check
from orientrack.data import GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.io.imu_csv import IMU_RATE_HZ, median_rate_hz
from orientrack.io.json_file import load_json_as
from orientrack.pipeline.config import TrackConfig


@dataclass
class Recording:
    """One recording as the solvers and the scores take it.

    Attributes:
        imu: calibrated samples (gyro rad/s, accelerometer g).
        truth: the ground truth, or None.
        dropout_intervals: gyro lock-ups, [start, end) sample ranges.
        time_gaps: gaps in the IMU's time stamps (:func:`orientrack.dropouts.detect_time_gaps`) too long to
            bridge, [start, end) sample ranges: no gyro information across them either.
        bridged_gaps: the shorter gaps, whose rate ``imu`` holds as the mean of the samples around each
            (:func:`orientrack.dropouts.bridge_time_gaps`).
        calibration_summary: what ``calibration.json`` reports.
        kind: the input's key of :data:`orientrack.presets.SOLVER_PRESETS` ("datasheet", "learned", "calibrated"
            or "broad").
        gyro_timing: the solvers' gyro timing (:class:`orientrack.trajectory.SolverOptions`).
        learned: the learned calibration of ADC counts (``orientrack calibrate`` on ECE276A files), or None.
        rate_calibration: the rate calibration of a log in rad/s and g, or None.
        movement: (N,) bool BROAD's movement mask (the samples scored), or None.
        notes: what the loading noticed, for the run's notes.
        gyro_bias_at_rest: False for a raw log whose gyro bias could not be measured at rest
            (:attr:`orientrack.calibration.StaticInterval.gyro_bias_at_rest`): the solvers widen the bias prior.
    """

    imu: ImuSamples
    truth: GroundTruth | None
    dropout_intervals: list[tuple[int, int]]
    calibration_summary: dict[str, Any]
    kind: str
    gyro_timing: str
    learned: calibration_fit.LearnedCalibration | None = None
    rate_calibration: calibration_rates.RateCalibration | None = None
    movement: NDArray[np.bool_] | None = None
    notes: list[str] = field(default_factory=list)
    time_gaps: list[tuple[int, int]] = field(default_factory=list)
    bridged_gaps: list[tuple[int, int]] = field(default_factory=list)
    gyro_bias_at_rest: bool = True

    @property
    def gyro_invalid(self) -> list[tuple[int, int]]:
        """The ranges the solvers and the segment-aligned score treat as dropouts: lock-ups and time gaps."""
        return dropouts.merge_intervals(self.dropout_intervals + self.time_gaps)


def load_truth(path: Path) -> GroundTruth:
    """Ground truth from a ``t_s,qw,qx,qy,qz`` CSV (``.csv``) or an ECE276A/ESE650 VICON file."""
    return io.load_truth_csv(path) if io.is_csv_file(path) else io.load_vicon(path)


def load_recording(imu_path: Path, vicon_path: Path | None, config: TrackConfig) -> Recording:
    """Load, calibrate and check one recording for :func:`orientrack.pipeline.track`.

    Args:
        imu_path: raw IMU file (.p or .mat), a BROAD trial .mat (recognised by its keys) or a calibrated IMU CSV.
        vicon_path: optional ground truth (VICON file or ``t_s,qw,qx,qy,qz`` CSV); a BROAD trial carries its own.
        config: the run's calibration, static-interval, dropout and gyro-timing settings.
    Returns:
        Recording.
    """
    imu_path = Path(imu_path)
    if config.acc_csv is not None and not io.is_csv_file(imu_path):
        raise OrientrackError(
            f"expected a CSV log's gyro file with --acc-csv (its accelerometer's), got {imu_path}"
        )
    if io.is_broad_file(imu_path):
        rec = _load_broad(imu_path, vicon_path, config)
    elif io.is_csv_file(imu_path):
        rec = _load_csv(imu_path, vicon_path, config)
    else:
        rec = _load_counts(imu_path, vicon_path, config)
    if config.handle_dropouts:
        gaps = dropouts.detect_time_gaps(rec.imu.t_s)
        rec.bridged_gaps, rec.time_gaps = dropouts.split_time_gaps(rec.imu.t_s, gaps)
        rec.imu = dropouts.bridge_time_gaps(rec.imu, rec.bridged_gaps, rec.gyro_timing)
    return rec


def _load_broad(imu_path: Path, vicon_path: Path | None, config: TrackConfig) -> Recording:
    timing = io.BROAD_GYRO_TIMING
    if config.gyro_timing not in (None, timing):
        raise OrientrackError(
            f"expected no --gyro-timing (or {timing}) for the BROAD trial {imu_path}: its gyro sample ends its "
            "interval, and the BROAD preset integrates it so"
        )
    trial = io.load_broad(imu_path)
    summary: dict[str, Any] = {
        "source": str(imu_path),
        "stage": "skipped: BROAD trials are already calibrated (gyro rad/s, accelerometer m/s^2 -> g)",
        "rate_hz": trial.rate_hz,
        "samples": int(len(trial.imu.t_s)),
    }
    notes = ["--vicon ignored: a BROAD trial carries its own ground truth"] if vicon_path is not None else []
    imu, rate_cal = trial.imu, None
    if config.calibration_path is not None:  # a rate calibration of BROAD's sensor (orientrack calibrate)
        rate_cal = _rate_calibration(imu_path, config.calibration_path, timing, summary)
        imu = rate_cal.apply(imu)
    return Recording(
        imu,
        trial.truth,
        [],
        summary,
        "broad",
        timing,
        rate_calibration=rate_cal,
        movement=trial.movement,
        notes=notes,
    )


def _load_csv(imu_path: Path, vicon_path: Path | None, config: TrackConfig) -> Recording:
    imu = io.load_imu_csv(imu_path, acc_path=config.acc_csv)
    # Times in another unit (the loader has warned) make every integrated rate wrong: no gyro hint on top of that.
    times_ok = IMU_RATE_HZ[0] <= median_rate_hz(imu.t_s) <= IMU_RATE_HZ[1]
    checks = (units_check.acc_unit_warning(imu), units_check.gyro_unit_warning(imu) if times_ok else None)
    for message in checks:
        if message is not None:  # a column in another unit than its name says runs, and gives nonsense
            warnings.warn(f"{imu_path}: {message}", io.DataWarning, stacklevel=2)
    # Lock-ups are found in the rates as logged (the test needs the sensor's own output steps).
    intervals = dropouts.detect_stuck_gyro(imu) if config.handle_dropouts else []
    summary: dict[str, Any] = {
        "source": str(imu_path),
        "stage": "skipped: a CSV log is already calibrated (gyro rad/s, accelerometer g)",
        "rate_hz": float(1.0 / np.median(np.diff(imu.t_s))),
        "samples": int(len(imu.t_s)),
    }
    timing, rate_cal = config.gyro_timing, None
    if config.calibration_path is not None:
        rate_cal = _rate_calibration(imu_path, config.calibration_path, timing, summary)
        imu, timing = rate_cal.apply(imu), rate_cal.gyro_timing
    truth = load_truth(Path(vicon_path)) if vicon_path is not None else None
    timing = timing or _options_timing(config)
    notes = []
    if rate_cal is not None and truth is not None and not config.align_truth:
        spread = float(np.ptp(rate_cal.clock_offsets_s)) if len(rate_cal.clock_offsets_s) else 0.0
        if spread > CLOCK_SPREAD_NOTE_S:
            notes.append(
                f"the calibration's recordings had clock offsets {1e3 * spread:.0f} ms apart; this log is scored at "
                f"their median, {1e3 * rate_cal.clock_offset_s:+.1f} ms: if its truth runs on its own clock, "
                "--align-truth fits this recording's (a wrong offset shows as truth turning without the gyro)"
            )
    return Recording(
        imu, truth, intervals, summary, "calibrated", timing, rate_calibration=rate_cal, notes=notes
    )


CLOCK_SPREAD_NOTE_S = 0.01
"""A rate calibration whose recordings' clock offsets spread wider than this (s) gets a note when it scores a log:
its median need not be this log's."""


def _load_counts(imu_path: Path, vicon_path: Path | None, config: TrackConfig) -> Recording:
    raw = io.load_imu(imu_path)
    learned = None
    if config.calibration_path is not None:
        read = read_calibration(config.calibration_path)
        if isinstance(read, calibration_rates.RateCalibration):
            raise OrientrackError(
                f"{config.calibration_path}: a rate calibration applies to CSV logs in rad/s and g, not to the "
                f"ADC counts of {imu_path}"
            )
        learned = read
        timing = config.gyro_timing or _options_timing(config)
        if timing != "forward":
            raise OrientrackError(
                f"{config.calibration_path}: a calibration of ADC counts pairs each gyro sample with the interval "
                f"that starts at it (its clock offset holds for that pairing), but the solvers would integrate "
                f"{imu_path} with {timing!r}: drop --gyro-timing {timing}, or track without the calibration"
            )
        cal = calibration_fit.calibration_from_learned(learned, raw, max_static_s=config.max_static_s)
    else:
        cal = calibration.calibrate_datasheet(raw, max_static_s=config.max_static_s)
    intervals = dropouts.detect_gyro_dropouts(raw) if config.handle_dropouts else []
    truth = load_truth(Path(vicon_path)) if vicon_path is not None else None
    return Recording(
        calibration.apply_calibration(raw, cal),
        truth,
        intervals,
        calibration.calibration_summary(cal, raw),
        "learned" if learned is not None else "datasheet",
        config.gyro_timing or _options_timing(config),
        learned=learned,
        gyro_bias_at_rest=cal.static.gyro_bias_at_rest,
    )


def read_calibration(
    name_or_path: str | Path,
) -> calibration_fit.LearnedCalibration | calibration_rates.RateCalibration:
    """Read a calibration JSON of either kind, or a built-in one by name (``ece276a``), in one read: a rate
    calibration (its ``kind`` is ``calibration_rates.KIND``) or a learned calibration of ADC counts (any other).

    Raises:
        OrientrackError: naming the file, for one that cannot be read or is not a complete calibration.
    """

    def parse(value: Any) -> calibration_fit.LearnedCalibration | calibration_rates.RateCalibration:
        if isinstance(value, dict) and value.get("kind") == calibration_rates.KIND:
            return calibration_rates.RateCalibration.from_dict(value)
        return calibration_fit.LearnedCalibration.from_dict(value)

    return load_json_as(calibration_fit.resolve_calibration_path(name_or_path), "calibration", parse)


def _options_timing(config: TrackConfig) -> str:
    return (config.options or trajectory.SolverOptions()).gyro_timing


def _rate_calibration(
    imu_path: Path, calibration_path: Path, gyro_timing: str | None, cal_summary: dict[str, Any]
) -> calibration_rates.RateCalibration:
    """The rate calibration for a log in rad/s and g (CSV, BROAD), entered in the calibration summary.

    A calibration of ADC counts is refused, and so is one fitted with another gyro timing than ``gyro_timing``
    (the one the solvers must use; None: any, the calibration's then holds), naming both files.
    """
    cal = read_calibration(calibration_path)
    if not isinstance(cal, calibration_rates.RateCalibration):
        raise OrientrackError(
            f"{imu_path}: expected a rate calibration (orientrack calibrate on CSV logs or BROAD trials) for a log "
            f"in rad/s and g, got {calibration_path}, a learned calibration of ADC counts"
        )
    if gyro_timing is not None and cal.gyro_timing != gyro_timing:
        fix = (
            f"fit the calibration on BROAD trials (their timing is {gyro_timing})"
            if io.is_broad_file(imu_path)
            else f"pass --gyro-timing {cal.gyro_timing} (or none) or fit the calibration with --gyro-timing "
            f"{gyro_timing}"
        )
        raise OrientrackError(
            f"{calibration_path}: fitted with gyro timing {cal.gyro_timing!r} (its clock offset holds for that "
            f"pairing), but the solvers integrate {imu_path} with {gyro_timing!r}: {fix}"
        )
    cal_summary["stage"] = f"rate calibration {calibration_path} (orientrack calibrate)"
    cal_summary["rate_calibration"] = cal.to_dict()
    return cal
