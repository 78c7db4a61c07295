"""The end-to-end runs behind the command line: files in, calibrated samples, trajectories, scores, pictures out.

This module strings the stages together and writes the outputs; it holds no math of its own. Every output file
is written through a temporary file and renamed, so an interrupted run never leaves a half-written one.
"""

from __future__ import annotations

import csv
import io as _text_io
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import (
    calibration,
    calibration_rates,
    dropouts,
    evaluate,
    io,
    quat,
    trajectory,
    truth_align,
    truth_check,
)
from orientrack.data import BroadTrial, GroundTruth, ImuSamples, RawImu, Trajectory
from orientrack.errors import OrientrackError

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
        options: solver knobs (None: the defaults of :class:`orientrack.trajectory.SolverOptions`).
        cost: "full" (weights, robust loss, bias state; the default) or "original" (the original method's cost).
        calibration_path: a learned calibration JSON (``orientrack calibrate``); None keeps the datasheet.
        max_static_s: cap on the initial static interval used for the biases, s.
        handle_dropouts: detect gyro lock-ups and drop their gyro residuals.
        fov_deg: camera field of view (horizontal, vertical), degrees.
        pixels_per_rad: panorama resolution.
        projection, method, blend: panorama options (see :func:`orientrack.panorama.stitch`).
        refine: refine the camera rotations from the frames themselves (needs the ``refine`` extra).
        peers: other projects' filters (names of :data:`orientrack.peers.PEERS`) to run on the same calibrated
            samples and score beside our solvers (the ``bench`` extra).
        align_truth: fit the truth's clock offset and body rotation on this recording
            (:func:`orientrack.truth_align.align_truth_to_imu`) and score with them.
        cam_rate_hz: frame rate when the camera input is a folder of image files.
    """

    solver: str = "gn"
    compare: bool = False
    options: trajectory.SolverOptions | None = None
    cost: str = "full"
    calibration_path: Path | None = None
    max_static_s: float = 5.0
    handle_dropouts: bool = True
    fov_deg: tuple[float, float] = (60.0, 45.0)
    pixels_per_rad: float = 300.0
    projection: str = "cylindrical"
    method: str = "warp"
    blend: str = "feather"
    refine: bool = False
    peers: tuple[str, ...] = ()
    align_truth: bool = False
    cam_rate_hz: float | None = None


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
    R_body_truth: Array | None = None
    movement: NDArray[np.bool_] | None = None
    notes: list[str] = field(default_factory=list)
    # Peer filters run beside our solvers: name -> (q_world_body (N, 4), seconds).
    peer_runs: dict[str, tuple[Array, float]] = field(default_factory=dict)
    # The truth on the IMU samples, made by the first score and kept for the others (see _score).
    truth_at_samples: evaluate.TruthAtSamples | None = None
    # Truth slerped at the IMU times (under a learned clock offset), else the closest frame in the past.
    truth_interpolated: bool = False


SOLVER_PRESETS: dict[str, dict[str, Any]] = {
    # Datasheet scales are 5-10 % off on the ECE276A rig (a fit against VICON gives 0.92, 0.95, 1.03): the
    # gyro residual's sigma grows with the rate, so the accelerometer may correct fast turns (set 6 tilt
    # 11.9 -> 1.6 deg).
    "datasheet": {"gyro_scale_sigma": 0.05},
    # A calibration learned from motion capture: the specific-force model (world velocity state, sigma_v 0.1 m/s)
    # lets only the low-frequency accelerometer inform tilt (ECE276A leave-one-out tilt: set 4 1.01 -> 0.95,
    # set 5 1.80 -> 1.29 deg, median 0.89 -> 0.83).
    # Across gyro dropouts the accelerometer is the only tilt information: its gravity residual keeps sigma
    # <= 0.1 g there (set 5 tilt 1.29 -> 1.18 deg, set 4 0.95 -> 0.90; segment-aligned max 1.43 -> 1.33).
    # (These figures were scored with the closest VICON frame in the past; with the slerped truth that scores now
    # use, set 5 tilt is 1.007 deg.)
    "learned": {"velocity_prior_m_s": 0.1, "dropout_acc_noise_g": 0.1},
    # BROAD: gyro samples describe the period ending at them; the trials include vibration and taps, so the
    # gravity residual is also trusted less where the accelerometer spreads about its local mean (median
    # tilt over the 8 trials 0.89 -> 0.64 deg); the specific-force model brings it to 0.51 deg (worst trial
    # 1.15 -> 0.62; offlineVQF 0.51). Its accelerometer sample t is rotated by R_t, as in the gravity residual
    # and in offlineVQF (pairing it with R_{t-1} left trial 15 with a 0.06 deg larger world tilt offset: tilt
    # 0.61 vs offlineVQF's 0.56); its sigma grows where the specific force jumps within a step (the taps of
    # trial 24: tilt 0.54 -> 0.51); the gyro bias is a slow random walk (4e-5 rad/s per sqrt s), re-measured at
    # every rest (offlineVQF's bias also drifts; heading 04 3.94 -> 3.92, 15 1.50 -> 1.47 deg).
    # A log that comes calibrated (CSV), from any IMU: what the learned calibration uses, the specific-force
    # model and the accelerometer's tilt across dropouts, none of it specific to one sensor.
    "calibrated": {"velocity_prior_m_s": 0.1, "dropout_acc_noise_g": 0.1},
    "broad": {
        "gyro_timing": io.BROAD_GYRO_TIMING,
        "gyro_scale_sigma": 0.05,
        "acc_local_std_factor": 6.0,
        "velocity_prior_m_s": 0.1,
        "inertial_acc_timing": "forward",
        "inertial_step_change_factor": 0.5,
        "bias_random_walk_rad_s2": 4e-5,
    },
}
"""Solver settings that follow from what is known about the input (calibration source, sensor), applied on
top of the user's options by ``track`` and ``bench``; ``orientrack.trajectory.SolverOptions`` holds the rest."""


def preset_options(options: trajectory.SolverOptions | None, kind: str) -> trajectory.SolverOptions:
    """The options for one kind of input: the preset's fields over ``options`` (or the defaults).

    Args:
        options: the user's options (None: defaults).
        kind: a key of :data:`SOLVER_PRESETS`.
    Returns:
        SolverOptions.
    """
    return replace(options or trajectory.SolverOptions(), **SOLVER_PRESETS[kind])


def _solver_options(config: TrackConfig, kind: str) -> trajectory.SolverOptions:
    options = config.options or trajectory.SolverOptions()
    if config.cost != options.cost:
        options = replace(options, cost=config.cost)
    return preset_options(options, kind)


def _solve_all(
    imu: ImuSamples,
    config: TrackConfig,
    dropout_mask: NDArray[np.bool_] | None,
    progress: Progress | None,
    kind: str,
) -> dict[str, trajectory.SolveResult]:
    if config.solver not in SOLVERS:
        raise OrientrackError(f"expected solver in {SOLVERS}, got {config.solver!r}")
    names = list(SOLVERS) if config.compare else ["gyro", config.solver]
    names = list(dict.fromkeys(names))
    options = _solver_options(config, kind)
    results = {}
    for name in names:
        cb = None
        if progress is not None and name != "gyro":

            def cb(it: int, total: int, cost: float, _name: str = name) -> None:
                progress(f"solve {_name}", it, total)

        results[name] = trajectory.solve(
            imu, solver=name, options=options, dropout_mask=dropout_mask, progress=cb
        )
    return results


def _result_metrics(result: trajectory.SolveResult) -> dict[str, Any]:
    out: dict[str, Any] = {
        "final_cost": float(result.final_cost),
        "final_original_cost": float(result.final_original_cost),
        "iterations": int(result.iterations),
        "seconds": float(result.seconds),
        "gradient_norm": float(result.gradient_norm),
        "converged": bool(result.converged),
    }
    if result.bias_rad_s is not None:
        b = np.asarray(result.bias_rad_s)
        out["estimated_gyro_bias_rad_s"] = (b if b.ndim == 1 else b.mean(axis=0)).tolist()
    return out


def _dropouts_seconds(t_rel_s: Array, intervals: Sequence[tuple[int, int]]) -> list[list[float]]:
    n = len(t_rel_s)
    return [[float(t_rel_s[a]), float(t_rel_s[min(b, n - 1)])] for a, b in intervals]


def _rate_calibration(
    imu_path: Path, calibration_path: Path, gyro_timing: str, cal_summary: dict[str, Any]
) -> calibration_rates.RateCalibration:
    """The rate calibration for a log in rad/s and g (CSV, BROAD), fitted with the solvers' gyro timing, entered in
    the calibration summary; a calibration of ADC counts, or one fitted with the other timing, is refused, naming
    both files."""
    if not calibration_rates.is_rate_calibration(calibration_path):
        raise OrientrackError(
            f"{imu_path}: expected a rate calibration (orientrack calibrate on CSV logs or BROAD trials) for a log "
            f"in rad/s and g, got {calibration_path}, which is not one (a learned calibration of ADC counts?)"
        )
    cal = calibration_rates.load_rate_calibration(calibration_path)
    if cal.gyro_timing != gyro_timing:
        fix = (
            f"fit the calibration on BROAD trials (their timing is {gyro_timing})"
            if io.is_broad_file(imu_path)
            else f"pass --gyro-timing {cal.gyro_timing} or fit the calibration with --gyro-timing {gyro_timing}"
        )
        raise OrientrackError(
            f"{calibration_path}: fitted with gyro timing {cal.gyro_timing!r} (its clock offset holds for that "
            f"pairing), but the solvers integrate {imu_path} with {gyro_timing!r}: {fix}"
        )
    cal_summary["stage"] = f"rate calibration {calibration_path} (orientrack calibrate)"
    cal_summary["rate_calibration"] = cal.to_dict()
    return cal


def load_truth(path: Path) -> GroundTruth:
    """Ground truth from a ``t_s,qw,qx,qy,qz`` CSV (``.csv``) or an ECE276A/ESE650 VICON file."""
    return io.load_truth_csv(path) if io.is_csv_file(path) else io.load_vicon(path)


def _level_world(up: truth_align.WorldUp | None, metrics: dict[str, Any], notes: list[str]) -> Array | None:
    """What to do with a reference whose world up the accelerometer measured
    (:func:`orientrack.truth_align.world_up_from_samples`): the quarter turn R_zup_world to score it in a z-up
    world when its up is +x or +y, with a note; None otherwise (a -x, -y or -z up is only noted,
    :data:`orientrack.truth_align.LEVELLED_AXES` says why). Records ``truth_world_up`` in the metrics."""
    if up is None:
        return None
    metrics["truth_world_up"] = {
        "up_world": up.up_world.tolist(),
        "axis": up.axis,
        "off_axis_deg": up.off_axis_deg,
        "samples": up.samples,
        "levelled": up.levels,
    }
    seen = f"{up.off_axis_deg:.1f} deg off it, as the accelerometer sees it at {up.samples} slow samples"
    if up.levels:
        notes.append(
            f"the reference's world has its up along {up.axis} ({seen}), not +z: it is scored in the world turned "
            "to z up"
        )
        return up.R_zup_world
    if up.axis != "+z":
        notes.append(
            f"the reference's world has its up along {up.axis} ({seen}): a z-down (NED) world, or an accelerometer "
            "that reports gravity rather than specific force (+1 g up at rest)? Scored as given; check the "
            "conventions"
        )
    elif up.off_axis_deg > 10.0:
        notes.append(
            f"the reference's world up is {up.off_axis_deg:.1f} deg from its z axis, as the accelerometer sees it: "
            "every tilt score includes that much"
        )
    return None


def track(
    imu_path: Path,
    vicon_path: Path | None = None,
    cam_path: Path | None = None,
    config: TrackConfig | None = None,
    progress: Progress | None = None,
) -> TrackOutputs:
    """Run the whole pipeline on one recording (ECE276A/ESE650 IMU file, BROAD trial or calibrated CSV log).

    Args:
        imu_path: raw IMU file (.p or .mat), a BROAD trial .mat (recognised by its keys, already calibrated,
            scored against its own ground truth on its movement mask) or a calibrated IMU CSV (``.csv``,
            :mod:`orientrack.io.imu_csv`).
        vicon_path: optional ground truth: an ECE276A VICON file, or a ``t_s,qw,qx,qy,qz`` CSV (slerped at the
            IMU times).
        cam_path: optional camera file; a panorama is built from it.
        config: what to run.
        progress: optional progress callback.
    Returns:
        The outputs (see :func:`write_track_outputs`).
    """
    config = config or TrackConfig()
    imu_path = Path(imu_path)
    notes: list[str] = []
    learned = None
    rate_cal = None
    movement: NDArray[np.bool_] | None = None
    calibrated_input = False
    if io.is_broad_file(imu_path):
        trial: BroadTrial = io.load_broad(imu_path)
        imu = trial.imu
        truth: GroundTruth | None = trial.truth
        movement = trial.movement
        intervals: list[tuple[int, int]] = []
        cal_summary: dict[str, Any] = {
            "source": str(imu_path),
            "stage": "skipped: BROAD trials are already calibrated (gyro rad/s, accelerometer m/s^2 -> g)",
            "rate_hz": trial.rate_hz,
            "samples": int(len(imu.t_s)),
        }
        if vicon_path is not None:
            notes.append("--vicon ignored: a BROAD trial carries its own ground truth")
        if config.calibration_path is not None:  # a rate calibration of BROAD's sensor (orientrack calibrate)
            rate_cal = _rate_calibration(imu_path, config.calibration_path, io.BROAD_GYRO_TIMING, cal_summary)
            imu = rate_cal.apply(imu)
    elif io.is_csv_file(imu_path):
        imu = io.load_imu_csv(imu_path)
        # Lock-ups are found in the rates as logged (the test needs the sensor's own output steps).
        intervals = dropouts.detect_stuck_gyro(imu) if config.handle_dropouts else []
        cal_summary = {
            "source": str(imu_path),
            "stage": "skipped: a CSV log is already calibrated (gyro rad/s, accelerometer g)",
            "rate_hz": float(1.0 / np.median(np.diff(imu.t_s))),
            "samples": int(len(imu.t_s)),
        }
        if config.calibration_path is not None:
            timing = _solver_options(config, "calibrated").gyro_timing
            rate_cal = _rate_calibration(imu_path, config.calibration_path, timing, cal_summary)
            imu = rate_cal.apply(imu)
        truth = load_truth(Path(vicon_path)) if vicon_path is not None else None
        calibrated_input = True
    else:
        raw = io.load_imu(imu_path)
        if config.calibration_path is not None:
            from orientrack import calibration_fit

            if calibration_rates.is_rate_calibration(config.calibration_path):
                raise OrientrackError(
                    f"{config.calibration_path}: a rate calibration applies to CSV logs in rad/s and g, not to the "
                    f"ADC counts of {imu_path}"
                )

            learned = calibration_fit.load_calibration(
                calibration_fit.resolve_calibration_path(config.calibration_path)
            )
            cal = calibration_fit.calibration_from_learned(learned, raw, max_static_s=config.max_static_s)
        else:
            cal = calibration.calibrate_datasheet(raw, max_static_s=config.max_static_s)
        imu = calibration.apply_calibration(raw, cal)
        cal_summary = calibration.calibration_summary(cal, raw)
        intervals = dropouts.detect_gyro_dropouts(raw) if config.handle_dropouts else []
        truth = load_truth(Path(vicon_path)) if vicon_path is not None else None

    if config.align_truth and truth is None:
        raise OrientrackError("expected --truth (or --vicon) with --align-truth: there is no truth to align")
    mask = dropouts.dropout_mask(len(imu.t_s), intervals) if intervals else None
    if movement is not None:
        kind = "broad"
    elif calibrated_input:
        kind = "calibrated"
    else:
        kind = "learned" if learned is not None else "datasheet"
    results = _solve_all(imu, config, mask, progress, kind)
    t_rel = imu.t_s - imu.t_s[0]
    metrics: dict[str, Any] = {
        "source": str(imu_path),
        "samples": int(len(imu.t_s)),
        "duration_s": float(t_rel[-1]),
        "solver": config.solver,
        "cost": config.cost,
        "calibration": (
            str(config.calibration_path)
            if config.calibration_path
            else ("none: the input is in rad/s and g" if kind in ("broad", "calibrated") else "datasheet")
        ),
        "gyro_dropouts": _dropouts_seconds(t_rel, intervals),
    }
    if intervals:
        notes.append(
            f"{len(intervals)} gyro dropout(s): heading change inside them is unobservable from the IMU; "
            "tilt is carried by the accelerometer, heading is held by a smoothness prior"
        )
    outputs = TrackOutputs(
        source=str(imu_path),
        imu=imu,
        calibration_summary=cal_summary,
        results=results,
        metrics=metrics,
        dropout_intervals=intervals,
        truth=truth,
        movement=movement,
        notes=notes,
    )
    for name, result in results.items():
        metrics[name] = _result_metrics(result)
    if config.peers:
        # The peers take the sample our solvers integrate over the interval that starts at it ("forward"), or,
        # for a sensor whose sample describes the interval that ends at it, the packages' own pairing.
        timing = "native" if _solver_options(config, kind).gyro_timing == "backward" else "forward"
        outputs.peer_runs = _run_peers(
            imu, config.peers, results[config.solver].q_world_body[0], timing, progress
        )
        metrics["peers"] = {
            name: {"seconds": seconds, "gyro_timing": timing}
            for name, (_, seconds) in outputs.peer_runs.items()
        }

    if truth is not None:
        clock_offset, R_body_truth = 0.0, None
        if learned is not None:
            from orientrack import calibration_fit

            # The learned clock offset refers to regularised VICON stamps, in a levelled VICON world.
            truth = calibration_fit.truth_for_scoring(truth, learned)
            outputs.truth = truth
            clock_offset = float(learned.clock_offset_s)
            R_body_truth = learned.R_body_vicon
            outputs.truth_interpolated = calibration_fit.TRUTH_SLERPED
        if calibrated_input:  # a reference in SI units from any system: the accurate lookup
            outputs.truth_interpolated = True
        if rate_cal is not None:  # its clock offset and body rotation, fitted with the gyro correction
            clock_offset, R_body_truth = rate_cal.clock_offset_s, rate_cal.R_body_truth
            outputs.truth_interpolated = True  # a fraction of a sample off the truth's own stamps
        if config.align_truth:
            # Start at the best correlation of the rate magnitudes: the two clocks may share nothing.
            center = truth_align.coarse_clock_offset(imu, truth, dropout_mask=mask)
            aligned = truth_align.align_truth_to_imu(
                imu,
                truth,
                dropout_mask=mask,
                center_s=center,
                search_s=0.25,
                gyro_timing=_solver_options(config, kind).gyro_timing,
            )
            clock_offset, R_body_truth = aligned.clock_offset_s, aligned.R_body_truth
            outputs.truth_interpolated = True
            metrics["truth_alignment"] = {**aligned.to_dict(), "fitted_on": "this recording's own truth"}
            notes.append(
                f"the truth was aligned to the IMU on this recording (clock offset {clock_offset:+.4f} s, "
                f"body rotation {metrics['truth_alignment']['body_rotation_deg']:.2f} deg): the scores measure the "
                "estimator, not the rig's calibration"
            )
        R_true, valid = evaluate.align_truth(
            imu.t_s, truth, clock_offset_s=clock_offset, interpolate=outputs.truth_interpolated
        )
        if R_body_truth is not None:
            R_true = R_true @ np.asarray(R_body_truth).T
        if calibrated_input:  # a reference from any system: its world may not be z up (OptiTrack's is y up)
            use = truth_align.slow_samples(imu.omega_body_rad_s, valid, mask)
            up = truth_align.world_up_from_samples(R_true[use], imu.acc_body_g[use])
            R_zup_world = _level_world(up, metrics, notes)
            if R_zup_world is not None:
                truth = outputs.truth = truth_align.levelled(truth, R_zup_world)
                R_true = R_zup_world @ R_true
        outputs.R_body_truth = R_body_truth
        metrics["clock_offset_s"] = clock_offset
        metrics["truth_lookup"] = "slerp" if outputs.truth_interpolated else "past"
        for name, result in results.items():
            metrics[name].update(_score(outputs, result.q_world_body))
        for name, (q_peer, _) in outputs.peer_runs.items():
            metrics["peers"][name].update(_score(outputs, q_peer))
        outputs.truth_R_at_imu = R_true
        outputs.truth_valid = valid if movement is None else valid & movement
        if kind == "datasheet":  # 5-10 % scale errors: the check would blame the truth for the calibration's
            metrics["truth_check"] = {
                "skipped": "datasheet gyro scales can be 5-10 % off; run with --calibration for this check"
            }
        else:
            metrics["truth_check"], note = truth_check_report(
                imu,
                truth,
                clock_offset_s=clock_offset,
                interpolate=outputs.truth_interpolated,
                R_body_truth=R_body_truth,
                dropout_mask=mask,
                gyro_timing=_solver_options(config, kind).gyro_timing,
            )
            notes += [note] if note else []

    if cam_path is not None:
        frames = io.load_camera(Path(cam_path), rate_hz=config.cam_rate_hz)
        q_traj = results[config.solver].q_world_body
        if config.refine:
            q_traj = _refine(outputs, frames, q_traj, config, progress)
        traj = Trajectory(imu.t_s, q_traj, config.solver)
        outputs.panorama = build_panorama(frames, traj, config, progress)
        metrics["panorama"] = {
            "frames": int(len(frames.t_s)),
            "size": list(outputs.panorama.image.shape[1::-1]),
            "coverage": float(np.mean(outputs.panorama.coverage)),
            "projection": config.projection,
            "method": config.method,
            "blend": config.blend,
            "refined": bool(config.refine),
        }
    metrics["notes"] = notes
    return outputs


def truth_check_report(
    imu: ImuSamples,
    truth: GroundTruth,
    *,
    clock_offset_s: float,
    interpolate: bool,
    R_body_truth: Array | None,
    dropout_mask: NDArray[np.bool_] | None,
    gyro_timing: str,
) -> tuple[dict[str, Any], str | None]:
    """The truth against the gyro over half-second windows (:func:`truth_check.truth_gyro_disagreement`), as
    ``metrics.json`` reports it, and a note naming the flagged windows (None when there are none).

    The truth is put on the IMU samples as the scores put it (glitch frames left out, the same clock offset and
    lookup) and into the IMU body frame.

    Args:
        imu: calibrated samples (a calibration learned from motion capture, or an already calibrated sensor).
        truth: the ground truth as scored.
        clock_offset_s: truth clock minus IMU clock, s.
        interpolate: slerp the truth between frames (else the closest frame in the past).
        R_body_truth: (3, 3) truth body to IMU body, or None for the same body.
        dropout_mask: (N,) bool gyro dropouts, or None.
        gyro_timing: the solvers' ``gyro_timing``.
    Returns:
        (report, note).
    """
    R_true, valid = evaluate.align_truth(
        imu.t_s, truth_check.truth_without_glitches(truth), clock_offset_s, interpolate=interpolate
    )
    if R_body_truth is not None:
        R_true = R_true @ np.asarray(R_body_truth).T
    window_s = 0.5
    check = truth_check.truth_gyro_disagreement(
        imu.t_s,
        imu.omega_body_rad_s,
        R_true,
        valid,
        window_s=window_s,
        invalid=dropout_mask,
        gyro_timing=gyro_timing,
    )
    angle, a, b = check.disagreement_rad, check.start, check.end
    flagged = np.flatnonzero(truth_check.flag_truth_windows(check))
    t_rel = imu.t_s - imu.t_s[0]
    windows = [
        [round(float(t_rel[a[k]]), 3), round(float(t_rel[b[k]]), 3), round(float(np.degrees(angle[k])), 3)]
        for k in flagged
    ]
    ok = np.isfinite(angle)
    note = None
    if windows:
        spans = ", ".join(f"{w[0]:.2f}-{w[1]:.2f} s" for w in windows[:4]) + (
            ", ..." if len(windows) > 4 else ""
        )
        note = (
            f"the ground truth turns where the gyro does not in {len(windows)} half-second window(s) ({spans}; "
            "truth_check): no IMU-only estimate can follow it there, and the scores count that against every method"
        )
    report = {
        "window_s": window_s,
        "windows": int(ok.sum()),
        "median_disagreement_deg": float(np.degrees(np.median(angle[ok]))) if ok.any() else None,
        "rule": (
            f"flagged: disagreement > {np.degrees(truth_check.TRUTH_CHECK_MIN_RAD):.1f} deg + "
            f"{truth_check.TRUTH_CHECK_TURN_ALLOWANCE} x the gyro's turn + its turn over one sample at each end"
        ),
        "flagged": windows,
    }
    return report, note


def _camera(frames: Any, config: TrackConfig) -> Any:
    from orientrack import panorama

    h, w = frames.images.shape[1:3]
    return panorama.camera_from_fov(w, h, math.radians(config.fov_deg[0]), math.radians(config.fov_deg[1]))


def _run_peers(
    imu: ImuSamples, names: Sequence[str], q0: Array, gyro_timing: str, progress: Progress | None
) -> dict[str, tuple[Array, float]]:
    """Run peer filters on the calibrated samples, their heading at the first sample set to q0's.

    Args:
        imu: calibrated samples.
        names: peers (:data:`orientrack.peers.PEERS`), each run once in the given order.
        q0: (4,) wxyz our solver's first orientation.
        gyro_timing: :func:`orientrack.peers.run_peer`'s.
        progress: optional (stage, done, total) callback.
    Returns:
        name -> (q_world_body (N, 4) wxyz, seconds).
    """
    from orientrack import peers  # the optional peer packages load only when asked for

    out = {}
    unique = list(dict.fromkeys(names))
    for k, name in enumerate(unique):
        if progress is not None:
            progress("peers", k, len(unique))
        t0 = time.perf_counter()
        q = peers.run_peer(name, imu, q0, gyro_timing=gyro_timing)
        out[name] = (q, time.perf_counter() - t0)
    return out


def _score(outputs: TrackOutputs, q_world_body: Array) -> dict[str, Any]:
    """Scores of one trajectory against the run's truth, with the run's clock offset, alignment and masks (the
    truth is put on the IMU samples once per run, for every trajectory scored)."""
    if outputs.truth is None:
        raise OrientrackError("expected ground truth to score against; this run has none")
    if outputs.truth_at_samples is None:
        outputs.truth_at_samples = evaluate.truth_at_samples(
            outputs.imu.t_s,
            outputs.truth,
            clock_offset_s=outputs.metrics.get("clock_offset_s", 0.0),
            R_body_truth=outputs.R_body_truth,
            mask=outputs.movement,
            interpolate=outputs.truth_interpolated,
        )
    scores = evaluate.score_at_samples(
        q_world_body, outputs.truth_at_samples, dropouts=outputs.dropout_intervals or None
    )
    return scores.to_dict()


def _stage_progress(progress: Progress | None) -> Callable[[str, float], None] | None:
    """Adapt a (stage, done, total) progress callback to refine's (stage, fraction in [0, 1]) one."""
    if progress is None:
        return None

    def report(stage: str, fraction: float) -> None:
        progress(f"refine {stage}", int(round(100 * min(max(fraction, 0.0), 1.0))), 100)

    return report


def _refine(
    outputs: TrackOutputs,
    frames: Any,
    q_world_body: Array,
    config: TrackConfig,
    progress: Progress | None,
) -> Array:
    """Correct the IMU trajectory by the camera frames (rotation-only bundle adjustment with an IMU prior)."""
    from orientrack import refine

    imu = outputs.imu
    q_refined, res = refine.refine_trajectory(
        imu.t_s,
        q_world_body,
        frames.t_s,
        frames.images,
        _camera(frames, config).K,
        progress=_stage_progress(progress),
    )
    outputs.refined = q_refined
    info: dict[str, Any] = {
        "pairs_used": int(len(res.pairs_used)),
        "rejected_frames": [int(k) for k in res.rejected_frames],
        "median_pair_rms_px": float(np.median(res.rms_px)) if len(res.rms_px) else math.nan,
        "seconds": float(res.seconds),
    }
    if outputs.truth is not None:
        info.update(_score(outputs, q_refined))
    outputs.metrics["refined"] = info
    return q_refined


def build_panorama(
    frames: Any,
    traj: Trajectory,
    config: TrackConfig,
    progress: Progress | None = None,
    *,
    extent: str = "auto",
    size: tuple[int, int] | None = None,
    time_rule: str = "past",
    time_offset_s: float = 0.0,
    gain_compensation: bool = False,
    refine_frames: bool = False,
) -> Any:
    """Stitch camera frames with orientations looked up in a trajectory.

    Args:
        frames: CameraFrames.
        traj: the IMU trajectory (q_world_body at IMU times).
        config: projection, method, blend, resolution and field of view.
        progress: optional progress callback.
        extent, size: panorama extent ("auto" from the data, "full" sphere/cylinder) and size (W, H) in pixels.
        time_rule, time_offset_s: frame orientation lookup ("past": closest in the past, "slerp"), and the
            camera clock minus the IMU clock, s.
        gain_compensation: equalise per-frame exposure before blending.
        refine_frames: refine the frame rotations by matching the frames (``track --refine`` corrects the
            trajectory instead, before it gets here).
    Returns:
        orientrack.panorama.PanoramaResult.
    """
    from orientrack import panorama

    cam = _camera(frames, config)
    q_frames = panorama.frame_orientations(
        frames.t_s, traj.t_s, traj.q_world_body, rule=time_rule, offset_s=time_offset_s
    )
    if refine_frames:
        from orientrack import refine
        from orientrack.conventions import R_BODY_CAM

        q_body_cam = quat.from_matrix(R_BODY_CAM)
        res = refine.refine_rotations(frames.images, quat.multiply(q_frames, q_body_cam), cam.K)
        q_frames = quat.multiply(res.q_world_cam, quat.conjugate(q_body_cam))

    def cb(done: int, total: int) -> None:
        if progress is not None:
            progress("panorama", done, total)

    return panorama.stitch(
        frames.images,
        q_frames,
        cam,
        projection=config.projection,
        method=config.method,
        blend=config.blend,
        extent=extent,
        size=size,
        pixels_per_rad=config.pixels_per_rad,
        gain_compensation=gain_compensation,
        progress=cb,
    )


def _json(obj: Any) -> str:
    def default(o: Any) -> Any:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    def clean(o: Any) -> Any:  # JSON has no NaN: write null
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        return o

    return json.dumps(clean(json.loads(json.dumps(obj, default=default))), indent=2) + "\n"


def prepare_out_dir(out_dir: Path, force: bool, expected: Sequence[str], create: bool = True) -> Path:
    """Create the output directory; refuse to overwrite earlier outputs without ``force``.

    Args:
        out_dir: directory to write into.
        force: allow overwriting files from an earlier run.
        expected: file names this run will write.
        create: create the directory (False: only check, so a run that fails on its input leaves nothing).
    Returns:
        The directory path.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OrientrackError(f"{out_dir}: expected a directory for the outputs, got a file")
    clash = [name for name in expected if (out_dir / name).exists()]
    if clash and not force:
        raise OrientrackError(
            f"{out_dir}: holds outputs of an earlier run ({', '.join(clash)}); pass --force to overwrite"
        )
    if create:
        out_dir.mkdir(parents=True, exist_ok=True)
    return out_dir


TRACK_FILES = (
    "calibration.json",
    "trajectory.csv",
    "trajectory_gyro.csv",
    "metrics.json",
    "rpy.png",
    "error.png",
    "cost.png",
    "panorama.png",
    "trajectory_refined.csv",
)


def write_track_outputs(outputs: TrackOutputs, out_dir: Path, force: bool = False) -> list[Path]:
    """Write calibration.json, trajectory.csv, trajectory_gyro.csv, metrics.json and the figures.

    Args:
        outputs: what :func:`track` returned.
        out_dir: output directory (created).
        force: overwrite an earlier run's files.
    Returns:
        The paths written, in order.
    """
    from orientrack import plots

    out_dir = prepare_out_dir(out_dir, force, TRACK_FILES)
    written: list[Path] = []

    def put_text(name: str, text: str) -> None:
        io.atomic_write_text(out_dir / name, text)
        written.append(out_dir / name)

    t = outputs.imu.t_s
    main = outputs.metrics["solver"]
    put_text("calibration.json", _json(outputs.calibration_summary))
    put_text("trajectory.csv", io.format_trajectory_csv(t, outputs.results[main].q_world_body))
    put_text("trajectory_gyro.csv", io.format_trajectory_csv(t, outputs.results["gyro"].q_world_body))
    if outputs.refined is not None:
        put_text("trajectory_refined.csv", io.format_trajectory_csv(t, outputs.refined))
    put_text("metrics.json", _json(outputs.metrics))

    t_rel = t - t[0]
    drop_s = [tuple(x) for x in outputs.metrics["gyro_dropouts"]]
    estimates = {name: r.q_world_body for name, r in outputs.results.items()}
    if outputs.refined is not None:
        estimates["refined"] = outputs.refined
    truth_curve = None
    if outputs.truth_R_at_imu is not None:
        q_truth = np.full((len(t), 4), np.nan)
        ok = outputs.truth_valid
        q_truth[ok] = quat.from_matrix(outputs.truth_R_at_imu[ok])
        truth_curve = (t_rel, q_truth)
    plots.plot_rpy(
        out_dir / "rpy.png", t_rel, estimates, truth_curve, drop_s, title=Path(outputs.source).name
    )
    written.append(out_dir / "rpy.png")
    if outputs.truth_R_at_imu is not None:
        errs, tilts = {}, {}
        ok = outputs.truth_valid
        for name, r in outputs.results.items():
            R_est = quat.to_matrix(r.q_world_body)
            e = np.full(len(t), np.nan)
            ti = np.full(len(t), np.nan)
            e[ok] = evaluate.rotation_angle_error(R_est[ok], outputs.truth_R_at_imu[ok])
            ti[ok] = evaluate.tilt_error(R_est[ok], outputs.truth_R_at_imu[ok])
            errs[name], tilts[name] = e, ti
        faults = [(a, b) for a, b, _ in outputs.metrics.get("truth_check", {}).get("flagged", [])]
        plots.plot_errors(
            out_dir / "error.png",
            t_rel,
            errs,
            tilts,
            drop_s,
            title=Path(outputs.source).name,
            truth_faults_s=faults,
        )
        written.append(out_dir / "error.png")
    histories = {n: r.cost_history for n, r in outputs.results.items() if n != "gyro"}
    plots.plot_costs(out_dir / "cost.png", histories, title=Path(outputs.source).name)
    written.append(out_dir / "cost.png")
    if outputs.panorama is not None:
        io.atomic_save_png(out_dir / "panorama.png", outputs.panorama.image)
        written.append(out_dir / "panorama.png")
    return written


def report(
    data_dir: Path, out_dir: Path | None = None, progress: Progress | None = None
) -> tuple[str, str, list[dict]]:
    """The original report's Table II: RMS error before and after optimisation for every ECE276A train set.

    Runs gyro-only, PGD (original cost, 1000 iterations) and GN (best configuration) with the datasheet
    calibration on every ``trainset/imu/imuRawN.p`` that has a ``trainset/vicon/viconRotN.p`` under ``data_dir``
    (``data_dir`` may be the data root or its ``ece276a`` folder).

    Args:
        data_dir: data directory.
        out_dir: where to save ``table2.md`` and ``table2.csv`` (optional).
        progress: optional progress callback.
    Returns:
        (markdown, csv, rows).
    """
    data_dir = Path(data_dir)
    root = data_dir / "ece276a" if (data_dir / "ece276a").is_dir() else data_dir
    imu_dir, vicon_dir = root / "trainset" / "imu", root / "trainset" / "vicon"
    sets = sorted(
        (int(p.stem.removeprefix("imuRaw")), p)
        for p in imu_dir.glob("imuRaw*.p")
        if (vicon_dir / p.name.replace("imuRaw", "viconRot")).exists()
    )
    if not sets:
        raise OrientrackError(
            f"{data_dir}: expected ECE276A trainset/imu/imuRawN.p with trainset/vicon/viconRotN.p"
        )
    rows = []
    for k, (n, imu_path) in enumerate(sets):
        if progress is not None:
            progress("report", k, len(sets))
        out = track(
            imu_path,
            vicon_dir / imu_path.name.replace("imuRaw", "viconRot"),
            config=TrackConfig(solver="gn", compare=True),
        )
        row: dict[str, Any] = {"set": n, "skipped_samples": out.metrics["gyro"].get("skipped_samples", 0)}
        for name in SOLVERS:
            m = out.metrics[name]
            row[f"{name}_rms_deg"] = m["rms_deg"]
            row[f"{name}_rms_heading_aligned_deg"] = m["rms_heading_aligned_deg"]
            row[f"{name}_tilt_rms_deg"] = m["tilt_rms_deg"]
        row["pgd_seconds"] = out.metrics["pgd"]["seconds"]
        row["gn_seconds"] = out.metrics["gn"]["seconds"]
        rows.append(row)
    if progress is not None:
        progress("report", len(sets), len(sets))
    cols = list(rows[0].keys())
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        md.append("| " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    markdown = "\n".join(md) + "\n"
    buf = _text_io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        io.atomic_write_text(out_dir / "table2.md", markdown)
        io.atomic_write_text(out_dir / "table2.csv", buf.getvalue())
    return markdown, buf.getvalue(), rows


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.2f}" if math.isfinite(v) else "n/a"
    return str(v)


def write_synthetic_files(rec: Any, out_dir: Path) -> dict[str, Path]:
    """Save a synthetic recording in the ECE276A file formats (IMU 2025 .p, VICON .p, camera .p).

    Args:
        rec: orientrack.synth.SyntheticRecording.
        out_dir: directory to write into (created).
    Returns:
        {"imu": path, "vicon": path, "cam": path (if frames)}.
    """
    import pickle

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    raw: RawImu = rec.raw
    imu_arr = np.asfortranarray(np.vstack([raw.t_s, raw.acc_counts.T, raw.gyro_counts.T]))
    paths = {"imu": out_dir / "imuRaw_synthetic.p", "vicon": out_dir / "viconRot_synthetic.p"}
    io.atomic_write_bytes(paths["imu"], pickle.dumps(imu_arr, protocol=4))
    vicon = {"rots": np.moveaxis(rec.truth.R_world_body, 0, -1).copy(), "ts": rec.truth.t_s[None, :]}
    io.atomic_write_bytes(paths["vicon"], pickle.dumps(vicon, protocol=2))
    if rec.camera is not None:
        paths["cam"] = out_dir / "cam_synthetic.p"
        cam = {"cam": np.moveaxis(rec.camera.images, 0, -1).copy(), "ts": rec.camera.t_s[None, :]}
        io.atomic_write_bytes(paths["cam"], pickle.dumps(cam, protocol=4))
    return paths
