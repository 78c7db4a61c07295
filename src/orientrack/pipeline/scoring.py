"""A run's trajectories against its ground truth: the truth on the IMU samples (clock offset, body rotation, world
up) and the scores; the check of the truth against the gyro is :mod:`~orientrack.pipeline.checking`'s."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import calibration_fit, evaluate, truth_align, truth_world
from orientrack.errors import OrientrackError
from orientrack.pipeline.checking import truth_check_report
from orientrack.pipeline.config import TrackOutputs
from orientrack.pipeline.inputs import Recording

Array = NDArray[np.float64]


def score_truth(
    outputs: TrackOutputs,
    rec: Recording,
    *,
    align: bool,
    dropout_mask: NDArray[np.bool_] | None,
) -> None:
    """Score every trajectory of a run (solvers and peers) against its truth, and check the truth against the gyro.

    The truth goes on the IMU samples with the clock offset and body rotation of the recording's calibration (a
    learned or rate calibration), or of :func:`orientrack.truth_align.align_truth_to_imu` on the recording itself
    (``align``); a reference in SI units from any system is turned to z up where its world has x or y up.
    Fills ``outputs`` (truth, truth_R_at_imu, truth_valid, R_body_truth) and its metrics and notes.

    Args:
        outputs: the run so far, with its results and peer runs; ``outputs.truth`` is the recording's.
        rec: the recording.
        align: fit the clock offset and body rotation on this recording.
        dropout_mask: (N,) bool gyro dropouts, or None.
    """
    imu, truth, metrics, notes = rec.imu, outputs.truth, outputs.metrics, outputs.notes
    if truth is None:
        raise OrientrackError("expected ground truth to score against; this run has none")
    clock_offset, R_body_truth = 0.0, None
    if rec.learned is not None:
        # The learned clock offset refers to regularised VICON stamps, in a levelled VICON world.
        truth = outputs.truth = calibration_fit.truth_for_scoring(truth, rec.learned)
        clock_offset = float(rec.learned.clock_offset_s)
        R_body_truth = rec.learned.R_body_vicon
        outputs.truth_interpolated = calibration_fit.TRUTH_SLERPED
    if rec.kind == "calibrated":  # a reference in SI units from any system: the accurate lookup
        outputs.truth_interpolated = True
    rate_cal = rec.rate_calibration
    if rate_cal is not None:  # its clock offset and body rotation, fitted with the gyro correction
        clock_offset, R_body_truth = rate_cal.clock_offset_s, rate_cal.R_body_truth
        outputs.truth_interpolated = True  # a fraction of a sample off the truth's own stamps
    if align:
        # Fits around the best correlations of the rate magnitudes: the two clocks may share nothing.
        aligned = truth_align.align_truth_from_any_clock(
            imu,
            truth,
            dropout_mask=dropout_mask,
            gyro_timing=rec.gyro_timing,
            estimate_bias=True,  # a log in rad/s may carry one; Procrustes alone would turn R to absorb it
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
    if not valid.any() and not align:
        t_truth = np.asarray(truth.t_s, dtype=float)
        raise OrientrackError(
            f"{truth.source or 'the truth'}: expected ground truth overlapping the IMU times, got none (IMU "
            f"{imu.t_s[0]:.3f}..{imu.t_s[-1]:.3f} s + offset {clock_offset:.3f} s, truth "
            f"{np.nanmin(t_truth):.3f}..{np.nanmax(t_truth):.3f} s): for a truth on another clock, pass --align-truth"
        )
    if R_body_truth is not None:
        R_true = R_true @ np.asarray(R_body_truth).T
    if rec.kind == "calibrated":  # a reference from any system: its world may not be z up (OptiTrack's: y up)
        use = truth_world.slow_samples(imu.omega_body_rad_s, valid, dropout_mask)
        up = truth_world.world_up_from_samples(R_true[use], imu.acc_body_g[use])
        R_zup_world = _level_world(up, metrics, notes)
        if R_zup_world is not None:
            truth = outputs.truth = truth_world.levelled(truth, R_zup_world)
            R_true = R_zup_world @ R_true
    outputs.R_body_truth = R_body_truth
    metrics["clock_offset_s"] = clock_offset
    metrics["truth_lookup"] = "slerp" if outputs.truth_interpolated else "past"
    for name, result in outputs.results.items():
        metrics[name].update(score(outputs, result.q_world_body))
    for name, (q_peer, _) in outputs.peer_runs.items():
        metrics["peers"][name].update(score(outputs, q_peer))
    outputs.truth_R_at_imu = R_true
    outputs.truth_valid = valid if rec.movement is None else valid & rec.movement
    if rec.kind == "datasheet":  # 5-10 % scale errors: the check would blame the truth for the calibration's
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
            dropout_mask=dropout_mask,
            gyro_timing=rec.gyro_timing,
            aligned=align,
        )
        notes += [note] if note else []


def _level_world(up: truth_world.WorldUp | None, metrics: dict[str, Any], notes: list[str]) -> Array | None:
    """What to do with a reference whose world up the accelerometer measured
    (:func:`orientrack.truth_world.world_up_from_samples`): the quarter turn R_zup_world to score it in a z-up
    world when its up is +x or +y, with a note; None otherwise (a -x, -y or -z up is only noted,
    :data:`orientrack.truth_world.LEVELLED_AXES` says why). Records ``truth_world_up`` in the metrics."""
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


def score(outputs: TrackOutputs, q_world_body: Array) -> dict[str, Any]:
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
