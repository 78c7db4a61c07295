"""Tests of orientrack.evaluate: alignment, angle/tilt errors, heading offset, scores."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import require_data, smooth_rotations
from scipy.spatial.transform import Rotation

from orientrack import quat, so3
from orientrack.data import BroadTrial, GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.evaluate import (
    align_truth,
    best_heading_offset,
    rotation_angle_error,
    score_broad,
    score_rotations,
    score_trajectory,
    tilt_error,
)


def test_identity_has_zero_error():
    _, R = smooth_rotations()
    assert np.max(rotation_angle_error(R, R)) < 1e-7
    assert np.max(tilt_error(R, R)) < 1e-7


def test_angle_error_matches_scipy_including_near_pi():
    rng = np.random.default_rng(3)
    A = Rotation.random(50, random_state=rng).as_matrix()
    B = Rotation.random(50, random_state=rng).as_matrix()
    want = (Rotation.from_matrix(B).inv() * Rotation.from_matrix(A)).magnitude()
    assert rotation_angle_error(A, B) == pytest.approx(want, abs=1e-9)
    near_pi = so3.exp(np.array([np.pi - 1e-9, 0.0, 0.0]))
    assert rotation_angle_error(near_pi, np.eye(3)) == pytest.approx(np.pi, abs=1e-6)
    tiny = so3.exp(np.array([1e-9, 0.0, 0.0]))
    assert rotation_angle_error(tiny, np.eye(3)) == pytest.approx(1e-9, rel=1e-3)


def test_known_yaw_offset_removed_exactly_and_tilt_ignores_heading():
    _, R = smooth_rotations()
    psi_true = 0.7
    R_est = so3.rot_z(-psi_true) @ R  # estimate's world turned by -0.7 rad about z
    assert np.max(tilt_error(R_est, R)) < 1e-9
    assert np.min(rotation_angle_error(R_est, R)) > 0.5
    psi = best_heading_offset(R_est, R)
    assert psi == pytest.approx(psi_true, abs=1e-7)
    sc = score_rotations(R_est, R, np.ones(len(R), bool))
    assert sc.rms_heading_aligned_deg < 1e-5
    assert sc.rms_deg < 1e-5  # start-heading alignment removes a constant offset too
    assert sc.rms_raw_deg == pytest.approx(np.rad2deg(psi_true), abs=1e-6)
    assert sc.heading_offset_deg == pytest.approx(np.rad2deg(psi_true), abs=1e-5)


def test_best_heading_offset_is_a_minimum_with_noise():
    rng = np.random.default_rng(7)
    _, R = smooth_rotations()
    R_est = so3.rot_z(0.3) @ R @ so3.exp(rng.normal(0, 0.05, (len(R), 3)))
    psi = best_heading_offset(R_est, R)

    def f(p):
        return np.mean(rotation_angle_error(so3.rot_z(p) @ R_est, R) ** 2)

    h = 1e-4
    assert abs(f(psi + h) - f(psi - h)) / (2 * h) < 1e-5  # central FD derivative ~ 0 at the optimum
    assert f(psi) <= f(psi + 1e-3) and f(psi) <= f(psi - 1e-3)
    # A fifth of the samples a radian off in heading: the chordal closed form and the geodesic optimum part, and
    # the refinement finds the geodesic one (a dense grid of the geodesic objective agrees).
    R_out = R_est.copy()
    R_out[::5] = so3.rot_z(1.0) @ R_out[::5]
    psi = best_heading_offset(R_out, R)
    grid = np.linspace(psi - 0.05, psi + 0.05, 2001)
    g = [np.mean(rotation_angle_error(so3.rot_z(p) @ R_out, R) ** 2) for p in grid]
    assert abs(grid[int(np.argmin(g))] - psi) < 1e-4
    with pytest.raises(OrientrackError, match="at least one sample"):
        best_heading_offset(R_est, R, np.zeros(len(R), bool))


def test_tilt_error_known_value():
    R_true = np.eye(3)
    R_est = so3.exp(np.array([0.1, 0.0, 0.0])) @ so3.rot_z(1.0)
    assert tilt_error(R_est, R_true) == pytest.approx(0.1, abs=1e-12)


def test_align_truth_previous_rule_offset_and_span():
    t_gt = np.array([0.0, 0.1, 0.2, 0.3])
    R_gt = so3.rot_z(np.array([0.0, 1.0, 2.0, 3.0]))
    R_gt[2] = np.nan
    truth = GroundTruth(t_gt, R_gt)
    t_imu = np.array([-0.05, 0.0, 0.05, 0.1, 0.15, 0.25, 0.3, 0.35])
    R, valid = align_truth(t_imu, truth)
    assert valid.tolist() == [False, True, True, True, True, False, True, False]
    yaw = so3.to_rpy(R)[:, 2]
    assert yaw[[1, 2, 3, 4, 6]] == pytest.approx([0.0, 0.0, 1.0, 1.0, 3.0])
    assert np.all(np.isfinite(R))
    # truth clock = IMU clock + offset
    R2, v2 = align_truth(np.array([0.0]), truth, clock_offset_s=0.1)
    assert v2[0] and so3.to_rpy(R2)[0, 2] == pytest.approx(1.0)
    # slerp variant halfway between frames 0 and 1
    R3, v3 = align_truth(np.array([0.05]), truth, interpolate=True)
    assert v3[0] and so3.to_rpy(R3)[0, 2] == pytest.approx(0.5)
    # no overlap at all
    _, v4 = align_truth(np.array([5.0, 6.0]), truth)
    assert not v4.any()


def test_score_trajectory_counts_skips_and_rejects_no_overlap():
    t, R = smooth_rotations()
    R_gt = R.copy()
    R_gt[100:130] = np.nan
    truth = GroundTruth(t, R_gt, "synthetic")
    q = quat.from_matrix(R)
    sc = score_trajectory(t, q, truth)
    assert sc.skipped_samples == 30 and sc.skipped_nan_truth == 30
    assert sc.valid_samples == len(t) - 30
    assert sc.rms_deg < 1e-5
    d = sc.to_dict()
    assert set(d) >= {"rms_deg", "tilt_rms_deg", "rms_heading_aligned_deg", "rms_segment_aligned_deg"}
    with pytest.raises(OrientrackError, match="expected ground truth overlapping"):
        score_trajectory(t + 100.0, q, truth)
    with pytest.raises(OrientrackError, match="expected t_s"):
        score_trajectory(t, q[:, :3], truth)


@pytest.mark.parametrize("interpolate", [False, True])
def test_a_gap_in_the_truth_is_not_bridged(interpolate):
    """Frames a motion-capture export left out (an occlusion of 1 s): the samples there are skipped, not scored
    against the frame before the gap held, or a slerp across it; small gaps (jittered stamps) stay bridged."""
    t, R = smooth_rotations()
    period = float(np.median(np.diff(t)))
    keep = np.ones(len(t), bool)
    keep[100:200] = False
    truth = GroundTruth(t[keep], R[keep], "mocap with a gap")
    q = quat.from_matrix(R)
    sc = score_trajectory(t, q, truth, interpolate=interpolate)
    if interpolate:
        assert sc.rms_deg < 1e-5 and sc.tilt_rms_deg < 1e-5
    else:  # the frame before the gap is still held for up to the limit (50 ms of a 2 rad/s turn)
        assert sc.rms_deg < 0.6
    limit = max(0.05, 5 * period)
    in_gap = (t > t[99] + limit) & (t < t[200]) if not interpolate else (t > t[99]) & (t < t[200])
    assert abs(sc.skipped_samples - int(in_gap.sum())) <= 1 and sc.skipped_nan_truth == 0
    _, valid = align_truth(t, truth, interpolate=interpolate, max_gap_s=2.0)  # told to bridge it
    assert valid[120:180].all()
    bridged = score_trajectory(t, q, truth, interpolate=interpolate, max_truth_gap_s=2.0)
    assert bridged.skipped_samples == 0 and bridged.rms_deg > 10 * max(sc.rms_deg, 0.1)
    jitter = t[keep] + np.where(np.arange(keep.sum()) % 7 == 3, 2.5 * period, 0.0)  # late stamps, no gap
    order = np.argsort(jitter)
    _, v = align_truth(t, GroundTruth(jitter[order], R[keep][order]), interpolate=interpolate)
    assert v[:90].all()


def test_r_body_truth_applied_as_documented():
    t, R_imu = smooth_rotations()
    R_body_truth = so3.exp(np.array([0.02, -0.03, 0.05]))
    R_world_truth = R_imu @ R_body_truth  # R_world_imu = R_world_truth @ R_body_truth.T
    truth = GroundTruth(t, R_world_truth)
    q = quat.from_matrix(R_imu)
    good = score_trajectory(t, q, truth, R_body_truth=R_body_truth)
    bad = score_trajectory(t, q, truth)
    assert good.rms_heading_aligned_deg < 1e-5
    assert bad.tilt_rms_deg > 1.0


def test_segment_alignment_refits_heading_after_dropout():
    t, R = smooth_rotations(600)
    R_est = R.copy()
    R_est[300:] = so3.rot_z(0.2) @ R[300:]  # heading jump across a dropout
    R_est[280:300] = so3.exp(np.array([0.0, 0.0, 0.5])) @ R[280:300]  # garbage heading inside the dropout
    q = quat.from_matrix(R_est)
    sc = score_trajectory(t, q, GroundTruth(t, R), dropouts=[(280, 300)])
    assert sc.rms_segment_aligned_deg < 1e-5
    assert sc.rms_heading_aligned_deg > 3.0
    assert sc.segments == 2 and sc.dropout_samples == 20


def test_mask_and_broad_scoring():
    t, R = smooth_rotations()
    movement = np.zeros(len(t), bool)
    movement[50:350] = True
    R_est = so3.rot_z(1.0) @ R
    R_est[:50] = np.eye(3)  # junk outside the movement mask
    trial = BroadTrial(
        imu=ImuSamples(t, np.zeros((len(t), 3)), np.zeros((len(t), 3))),
        truth=GroundTruth(t, R),
        movement=movement,
        rate_hz=100.0,
        name="synthetic",
    )
    sc = score_broad(trial, quat.from_matrix(R_est))
    assert sc.valid_samples == 300 and sc.skipped_samples == 0
    assert sc.rms_heading_aligned_deg < 1e-5


@pytest.mark.parametrize("i,nan_frames", [(6, 129), (7, 130)])
def test_real_nan_frames_skipped_and_counted(i, nan_frames):
    from orientrack.io import load_imu, load_vicon

    raw = load_imu(require_data(f"ece276a/trainset/imu/imuRaw{i}.p"))
    truth = load_vicon(require_data(f"ece276a/trainset/vicon/viconRot{i}.p"))
    assert int(np.isnan(truth.R_world_body[:, 0, 0]).sum()) == nan_frames
    # Score the truth against itself at the IMU times: zero error, NaN-frame samples skipped and counted.
    R, valid = align_truth(raw.t_s, truth)
    q = quat.from_matrix(np.where(valid[:, None, None], R, np.eye(3)))
    sc = score_trajectory(raw.t_s, q, truth)
    assert sc.rms_heading_aligned_deg < 1e-6
    # ~1.04 IMU samples per VICON frame; the NaN frames come in runs.
    assert nan_frames - 5 <= sc.skipped_nan_truth <= nan_frames * 1.1
    assert sc.skipped_samples >= sc.skipped_nan_truth


def test_truth_at_samples_once_scores_every_estimate_as_score_trajectory_does():
    """The truth put on the samples once (truth_at_samples), then any estimate scored against it
    (score_at_samples): the same Scores as score_trajectory, field for field, with NaN truth, a marker swap
    (glitch), a mask, a body alignment, slerp and dropouts."""
    from orientrack.evaluate import score_at_samples, truth_at_samples

    t, R = smooth_rotations()
    R_gt = R.copy()
    R_gt[100:130] = np.nan
    R_gt[200:203] = R_gt[200:203] @ so3.rot_z(np.pi / 2)  # a marker swap: a jump and back
    truth = GroundTruth(t + 0.004, R_gt, "synthetic")
    mask = np.ones(len(t), bool)
    mask[:20] = False
    R_bt = so3.from_rpy(np.array([0.01, -0.02, 0.03]))
    kw = dict(clock_offset_s=0.004, R_body_truth=R_bt, mask=mask, interpolate=True)
    at = truth_at_samples(t, truth, **kw)
    assert at.glitch_truth > 0 and at.nan_truth > 0
    rng = np.random.default_rng(0)
    for noise in (0.0, 0.01, 0.05):
        q = quat.multiply(quat.from_matrix(R), quat.from_rotvec(rng.normal(0, noise, (len(t), 3))))
        expected = score_trajectory(t, q, truth, dropouts=[(150, 170)], **kw)
        assert score_at_samples(q, at, dropouts=[(150, 170)]) == expected
    with pytest.raises(OrientrackError, match=rf"expected q_world_body of shape \({len(t)}, 4\)"):
        score_at_samples(q[:10], at)
