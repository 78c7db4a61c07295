"""``orientrack track``: one recording in, every solver's trajectory, the peers beside them, the scores and the
panorama out (:func:`track`)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import dropouts, trajectory
from orientrack.data import ImuSamples, Trajectory
from orientrack.errors import OrientrackError
from orientrack.pipeline.camera import (
    body_cam_rotation,
    describe_clock,
    load_frames,
    pinhole_frames,
    resolve_time_offset,
)
from orientrack.pipeline.config import SOLVERS, Progress, TrackConfig, TrackOutputs
from orientrack.pipeline.inputs import load_recording
from orientrack.pipeline.scoring import score, score_truth
from orientrack.pipeline.stitching import build_panorama, frames_inside, refine_counts, refine_note
from orientrack.pipeline.uncertainty import orientation_sigmas, uncertainty_metrics
from orientrack.presets import preset_options, unmeasured_bias_options, user_set

Array = NDArray[np.float64]


_UNCERTAINTY_COST = (
    "expected the full cost with uncertainty: the original cost weighs every residual 1, so its inverse "
    "Gauss-Newton matrix is no covariance (drop --cost original)"
)


def solver_options(
    config: TrackConfig, kind: str, gyro_timing: str, gyro_bias_at_rest: bool = True
) -> trajectory.SolverOptions:
    """The solvers' options for a run: the user's (with the run's cost); with ``config.use_preset``, the input's
    preset on the fields the user left at their defaults and, for a gyro bias not measured at rest, a wider bias
    prior unless the user set one (:class:`orientrack.pipeline.inputs.Recording`); always the gyro timing the input
    was resolved to."""
    user = config.options or trajectory.SolverOptions()
    # The cost is in both: TrackConfig's wins unless it is the default and the options set another.
    if config.cost != user.cost and not (config.cost == TrackConfig.cost and user_set(user, "cost")):
        user = replace(user, cost=config.cost)
    if config.uncertainty:
        user = replace(user, covariance=True)
    if not config.use_preset:
        return replace(user, gyro_timing=gyro_timing)
    options = replace(preset_options(user, kind), gyro_timing=gyro_timing)
    return options if gyro_bias_at_rest else unmeasured_bias_options(options, user)


def _solve_all(
    imu: ImuSamples,
    config: TrackConfig,
    options: trajectory.SolverOptions,
    dropout_mask: NDArray[np.bool_] | None,
    progress: Progress | None,
) -> dict[str, trajectory.SolveResult]:
    if config.solver not in SOLVERS:
        raise OrientrackError(f"expected solver in {SOLVERS}, got {config.solver!r}")
    names = list(SOLVERS) if config.compare else ["gyro", config.solver]
    names = list(dict.fromkeys(names))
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
        The outputs (see :func:`orientrack.pipeline.write_track_outputs`).
    """
    config = config or TrackConfig()
    if config.uncertainty and config.solver != "gn":
        raise OrientrackError(
            f"expected solver 'gn' with uncertainty (the covariance is the GN solution's), got {config.solver!r}"
        )
    if config.uncertainty and config.cost == "original":
        raise OrientrackError(_UNCERTAINTY_COST)
    rec = load_recording(Path(imu_path), vicon_path, config)
    if config.align_truth and rec.truth is None:
        raise OrientrackError("expected --truth (or --vicon) with --align-truth: there is no truth to align")
    imu, intervals = rec.imu, rec.gyro_invalid
    mask = dropouts.dropout_mask(len(imu.t_s), intervals) if intervals else None
    options = solver_options(config, rec.kind, rec.gyro_timing, rec.gyro_bias_at_rest)
    if options.covariance and options.cost == "original":
        raise OrientrackError(_UNCERTAINTY_COST)
    results = _solve_all(imu, config, options, mask, progress)
    t_rel = imu.t_s - imu.t_s[0]
    metrics: dict[str, Any] = {
        "source": str(imu_path),
        "samples": int(len(imu.t_s)),
        "duration_s": float(t_rel[-1]),
        "solver": config.solver,
        "cost": options.cost,
        "calibration": (
            str(config.calibration_path)
            if config.calibration_path
            else ("none: the input is in rad/s and g" if rec.kind in ("broad", "calibrated") else "datasheet")
        ),
        "preset": rec.kind if config.use_preset else None,
        "solver_options": dataclasses.asdict(options),
        "gyro_dropouts": _dropouts_seconds(t_rel, rec.dropout_intervals),
        "imu_time_gaps": _dropouts_seconds(t_rel, rec.time_gaps),
        "imu_time_gaps_bridged": _dropouts_seconds(t_rel, rec.bridged_gaps),
    }
    notes = list(rec.notes)
    if not rec.gyro_bias_at_rest:
        notes.append(
            "no rest anywhere in the log to measure the gyro bias at: the solvers estimate it from the accelerometer "
            f"(bias prior widened to {options.bias_prior_rad_s:g} rad/s); heading drifts with what they miss"
        )
    if rec.dropout_intervals:
        notes.append(
            f"{len(rec.dropout_intervals)} gyro dropout(s): heading change inside them is unobservable from the "
            "IMU; tilt is carried by the accelerometer, heading is held by a smoothness prior"
        )
    if rec.time_gaps:
        notes.append(
            f"{len(rec.time_gaps)} gap(s) over {dropouts.MAX_BRIDGED_GAP_S:g} s in the IMU's time stamps: no gyro "
            "information across them, handled as gyro dropouts"
        )
    if rec.bridged_gaps:
        notes.append(
            f"{len(rec.bridged_gaps)} gap(s) of up to {dropouts.MAX_BRIDGED_GAP_S:g} s in the IMU's time stamps: "
            "the rate across each is the mean of the samples on either side"
        )
    outputs = TrackOutputs(
        source=str(imu_path),
        imu=imu,
        calibration_summary=rec.calibration_summary,
        results=results,
        metrics=metrics,
        dropout_intervals=intervals,
        truth=rec.truth,
        movement=rec.movement,
        notes=notes,
    )
    for name, result in results.items():
        metrics[name] = _result_metrics(result)
    if config.peers:
        # The peers take the sample our solvers integrate over the interval that starts at it ("forward"), or,
        # for a sensor whose sample describes the interval that ends at it, the packages' own pairing.
        timing = "native" if options.gyro_timing == "backward" else "forward"
        outputs.peer_runs = _run_peers(
            imu, config.peers, results[config.solver].q_world_body[0], timing, progress
        )
        metrics["peers"] = {
            name: {"seconds": seconds, "gyro_timing": timing}
            for name, (_, seconds) in outputs.peer_runs.items()
        }
    if rec.truth is not None:
        score_truth(outputs, rec, align=config.align_truth, dropout_mask=mask)
    if config.uncertainty:
        gn = results["gn"]
        outputs.sigma_tilt_rad, outputs.sigma_heading_rad = orientation_sigmas(gn, intervals)
        metrics["gn"]["uncertainty"] = uncertainty_metrics(
            outputs, outputs.sigma_tilt_rad, outputs.sigma_heading_rad, gn.q_world_body
        )
    if cam_path is not None:
        frames = load_frames(Path(cam_path), config)
        q_traj = results[config.solver].q_world_body
        t_rate, omega = _gyro_rates(imu, mask, options.gyro_timing)
        config, clock = resolve_time_offset(frames, config, t_rate, omega_rad_s=omega)
        if clock is not None:
            metrics["camera_time_offset"] = clock
            notes.append(describe_clock(clock, "IMU"))
        if config.refine:
            q_traj = _refine(outputs, frames, q_traj, config, progress)
        traj = Trajectory(imu.t_s, q_traj, config.solver)
        outputs.panorama = build_panorama(frames, traj, config, progress)
        outside = outputs.panorama.meta["frames_outside_trajectory"]
        if outside:
            notes.append(
                f"{outside} of {len(frames.t_s)} camera frames lie outside the IMU's time span: left out of the "
                "panorama (no orientation is known for them)"
            )
        metrics["panorama"] = {
            "frames": int(len(frames.t_s)),
            "frames_outside_trajectory": int(outside),
            "frames_stitched": int(len(frames.t_s) - outside),
            "size": list(outputs.panorama.image.shape[1::-1]),
            "coverage": float(np.mean(outputs.panorama.coverage)),
            "projection": config.projection,
            "method": config.method,
            "blend": config.blend,
            "refined": bool(config.refine),
            "prefilter_sigma_px": float(outputs.panorama.meta.get("prefilter_sigma_px", 0.0)),
        }
    metrics["notes"] = notes
    return outputs


def _gyro_rates(imu: ImuSamples, mask: NDArray[np.bool_] | None, gyro_timing: str) -> tuple[Array, Array]:
    """The calibrated gyro's rates at the middle of the interval each describes (after it with "forward" timing,
    before it with "backward"), NaN on dropout samples: the reference the camera's clock is found against."""
    half = 0.5 * np.diff(imu.t_s)
    if gyro_timing == "forward":
        t_mid = imu.t_s + np.append(half, half[-1:])
    else:
        t_mid = imu.t_s - np.insert(half, 0, half[:1])
    omega = imu.omega_body_rad_s if mask is None else np.where(mask[:, None], np.nan, imu.omega_body_rad_s)
    return t_mid, omega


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
    """Correct the IMU trajectory by the camera frames (rotation-only bundle adjustment with an IMU prior).

    Frames outside the IMU's time span are left out (their IMU orientation would be the first or last one, held).
    """
    from orientrack import quat, refine

    imu = outputs.imu
    inside = frames_inside(frames.t_s, imu.t_s, config.time_offset_s)
    images, camera = pinhole_frames(frames, config, frames.images if inside.all() else frames.images[inside])
    q_refined, res = refine.refine_trajectory(
        imu.t_s,
        q_world_body,
        np.asarray(frames.t_s, dtype=float)[inside] + config.time_offset_s,  # the frames on the IMU clock
        images,  # read once for their features (a stream: one frame in memory at a time)
        camera.K,
        q_body_cam=quat.from_matrix(body_cam_rotation(config)),
        progress=_stage_progress(progress),
    )
    outputs.refined = q_refined
    counts = refine_counts(res, inside)
    info: dict[str, Any] = {
        "pairs_used": counts["pairs_used"],
        "frames_outside_trajectory": int(np.sum(~inside)),
        "rejected_frames": counts["rejected_frames"],
        "median_pair_rms_px": float(np.median(res.rms_px)) if len(res.rms_px) else math.nan,
        "seconds": float(res.seconds),
    }
    if outputs.truth is not None:
        info.update(score(outputs, q_refined))
    outputs.metrics["refined"] = info
    note = refine_note(info["pairs_used"], info["rejected_frames"], int(inside.sum()))
    if note:
        outputs.notes.append(note)
    return q_refined
