"""Tests of orientrack.truth_check: motion-capture glitches, and the truth's rotation against the gyro's."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import require_data, smooth_rotations

from orientrack import quat, so3
from orientrack.data import GroundTruth
from orientrack.errors import OrientrackError
from orientrack.evaluate import align_truth, score_trajectory
from orientrack.truth_check import (
    detect_truth_glitches,
    flag_truth_windows,
    truth_gyro_disagreement,
    truth_without_glitches,
)


def test_truth_glitch_detected_and_skipped():
    t, R = smooth_rotations(500)
    R_gt = R.copy()
    flip = so3.rot_z(0.28)  # a 16 deg marker-swap flip, as in ECE276A VICON set 2
    R_gt[200:245] = R_gt[200:245] @ flip
    truth = GroundTruth(t, R_gt)
    g = detect_truth_glitches(truth)
    assert np.flatnonzero(g).tolist() == list(range(200, 245))
    clean = truth_without_glitches(truth)
    assert np.isnan(clean.R_world_body[200:245]).all() and np.isfinite(clean.R_world_body[:200]).all()
    assert truth_without_glitches(GroundTruth(t, R)).R_world_body is R  # nothing to drop: the input itself
    q = quat.from_matrix(R)
    sc = score_trajectory(t, q, truth)
    assert sc.skipped_glitch_truth == 45 and sc.skipped_samples == 45 and sc.skipped_nan_truth == 0
    assert sc.rms_heading_aligned_deg < 1e-5
    kept = score_trajectory(t, q, truth, reject_truth_glitches=False)
    assert kept.rms_heading_aligned_deg > 4.0
    # A genuine fast turn (no jump back) is not a glitch.
    assert not detect_truth_glitches(GroundTruth(t, so3.rot_z(8.0 * t))).any()


def test_truth_gyro_disagreement_finds_a_truth_step_and_skips_bad_windows():
    t, R = smooth_rotations(600)
    # Rates that integrate exactly to the truth (forward rule): every window agrees to rounding.
    omega = np.zeros((600, 3))
    omega[:-1] = so3.log(np.swapaxes(R[:-1], -1, -2) @ R[1:]) / np.diff(t)[:, None]
    valid = np.ones(600, bool)
    c = truth_gyro_disagreement(t, omega, R, valid, window_s=0.5)
    assert c.start.tolist() == list(range(0, 550, 50)) and (c.end - c.start == 50).all()
    assert np.nanmax(c.disagreement_rad) < 1e-9
    np.testing.assert_allclose(
        c.gyro_turn_rad, so3.angle(np.swapaxes(R[c.start], -1, -2) @ R[c.end]), atol=1e-9
    )
    turn_step = np.linalg.norm(omega, axis=1) * 0.01
    np.testing.assert_allclose(c.endpoint_turn_rad, turn_step[c.start] + turn_step[c.end - 1])
    # The same rates stored one sample late are right under the backward rule, and off under the forward one.
    late = np.vstack([omega[:1], omega[:-1]])
    assert (
        np.nanmax(truth_gyro_disagreement(t, late, R, valid, gyro_timing="backward").disagreement_rad) < 1e-9
    )
    assert np.nanmin(truth_gyro_disagreement(t, late, R, valid).disagreement_rad) > 1e-4
    # The truth's world turns by 6 deg at sample 230 (and stays turned), a gyro dropout at 310, no truth at 420.
    R_gt = R.copy()
    R_gt[230:] = so3.rot_z(np.radians(6.0)) @ R_gt[230:]
    valid[420] = False
    invalid = np.zeros(600, bool)
    invalid[310] = True
    c = truth_gyro_disagreement(t, omega, R_gt, valid, window_s=0.5, invalid=invalid)
    deg = np.degrees(c.disagreement_rad)
    assert abs(deg[4] - 6.0) < 1e-6  # window 200..250
    assert np.isnan(deg[[6, 8]]).all()  # 300..350 (dropout); 400..450 (truth gap)
    assert np.nanmax(np.delete(deg, [4, 6, 8])) < 1e-6  # 350..400 and 450..500 are kept
    # Allowed here: 1 deg + 2 % of a 57 deg turn + 2 x 1.1 deg turned over one sample at the ends = 4.4 deg.
    assert flag_truth_windows(c).tolist() == [k == 4 for k in range(11)]
    assert not flag_truth_windows(c, min_rad=np.radians(2.7)).any()
    with pytest.raises(OrientrackError, match="expected t_s"):
        truth_gyro_disagreement(t, omega[:-1], R, valid)
    with pytest.raises(OrientrackError, match="gyro_timing"):
        truth_gyro_disagreement(t, omega, R, valid, gyro_timing="midpoint")


def test_real_set5_truth_turns_while_the_gyro_rests():
    # ECE276A set 5, shipped calibration: as the rig is picked up (3.64-4.16 s) VICON turns by over a degree while
    # the gyro stays at rest (the reason the set's tilt score misses 1 deg); at the final rest both are still.
    from orientrack import calibration, calibration_fit
    from orientrack.io import load_imu, load_vicon

    raw = load_imu(require_data("ece276a/trainset/imu/imuRaw5.p"))
    truth = load_vicon(require_data("ece276a/trainset/vicon/viconRot5.p"))
    learned = calibration_fit.load_calibration(calibration_fit.resolve_calibration_path("ece276a"))
    imu = calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
    R, valid = align_truth(
        imu.t_s, calibration_fit.truth_for_scoring(truth, learned), learned.clock_offset_s, interpolate=True
    )
    c = truth_gyro_disagreement(imu.t_s, imu.omega_body_rad_s, R @ learned.R_body_vicon.T, valid)
    t = imu.t_s[c.start] - imu.t_s[0]
    grab = np.flatnonzero((t > 3.5) & (t < 3.8))
    rest = np.flatnonzero((t > 29.5) & (t < 31.0))
    assert len(grab) == 1 and np.degrees(c.disagreement_rad[grab[0]]) > 1.2 and flag_truth_windows(c)[grab[0]]
    assert len(rest) >= 2 and np.degrees(c.disagreement_rad[rest]).max() < 0.2


def test_real_set2_vicon_glitches():
    from orientrack.io import load_vicon

    truth = load_vicon(require_data("ece276a/trainset/vicon/viconRot2.p"))
    g = detect_truth_glitches(truth)
    # Two yaw flips of 15.8 deg: frames 3475-3519 and 3524-3528.
    assert np.flatnonzero(g).tolist() == list(range(3475, 3520)) + list(range(3524, 3529))
    for i in (1, 3, 6, 7, 9):
        assert not detect_truth_glitches(
            load_vicon(require_data(f"ece276a/trainset/vicon/viconRot{i}.p"))
        ).any()
