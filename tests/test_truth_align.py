"""Tests of orientrack.truth_align: the reference's clock offset and body rotation fitted on one recording."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import require_data

from orientrack import calibration, dropouts, so3
from orientrack.data import GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.truth_align import (
    MAX_RELATIVE_RESIDUAL,
    align_truth_from_any_clock,
    align_truth_to_imu,
    coarse_clock_offset,
)

R_BODY_TRUTH = so3.from_rpy(np.radians([5.0, 10.0, -3.0]))


@pytest.fixture
def recording(recording_with_lockup):
    return recording_with_lockup  # conftest's: (rec, imu, mask)


@pytest.mark.parametrize("offset_s", [0.137, -0.42, 0.0])
def test_known_clock_offset_and_body_rotation_are_recovered(recording, offset_s):
    """A reference 137 ms (or -420 ms) late and of a marker frame turned by 11.7°: both come back, to 1 ms and
    0.1°; the truth of the IMU body is R_world_truthbody R_body_truth^T, as the scores take it."""
    rec, imu, mask = recording
    truth = GroundTruth(rec.truth.t_s + offset_s, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    al = align_truth_to_imu(imu, truth, dropout_mask=mask)
    assert al.clock_offset_s == pytest.approx(offset_s, abs=1e-3)
    assert np.degrees(so3.angle(al.R_body_truth.T @ R_BODY_TRUTH)) < 0.1
    assert al.rate_residual_rad_s < 0.02 and al.windows > 1000
    d = al.to_dict()
    assert d["body_rotation_deg"] == pytest.approx(np.degrees(so3.angle(R_BODY_TRUTH)), abs=0.1)


def test_a_gyro_bias_is_fitted_beside_the_rotation_not_absorbed_by_it(recording):
    """Rates carrying 0.1 rad/s per axis (a log in rad/s with its bias left in): Procrustes alone turns the body
    rotation to absorb it; with estimate_bias, what track --align-truth uses, rotation, offset and bias come back."""
    from orientrack.data import ImuSamples

    rec, imu, mask = recording
    bias = np.array([0.1, -0.1, 0.1])
    biased = ImuSamples(imu.t_s, imu.omega_body_rad_s + bias, imu.acc_body_g, imu.source)
    truth = GroundTruth(rec.truth.t_s + 0.137, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    plain = align_truth_to_imu(biased, truth, dropout_mask=mask)
    fitted = align_truth_to_imu(biased, truth, dropout_mask=mask, estimate_bias=True)
    assert np.degrees(so3.angle(plain.R_body_truth.T @ R_BODY_TRUTH)) > 2.0 and plain.gyro_bias_rad_s is None
    assert np.degrees(so3.angle(fitted.R_body_truth.T @ R_BODY_TRUTH)) < 0.1
    assert fitted.clock_offset_s == pytest.approx(0.137, abs=1e-3)
    np.testing.assert_allclose(fitted.gyro_bias_rad_s, bias, atol=2e-3)
    assert fitted.to_dict()["gyro_bias_rad_s"] == pytest.approx(list(fitted.gyro_bias_rad_s))
    # On unbiased rates the fitted bias is nothing and the rotation is the plain fit's.
    clean = align_truth_to_imu(imu, truth, dropout_mask=mask, estimate_bias=True)
    assert np.abs(clean.gyro_bias_rad_s).max() < 2e-3
    assert np.degrees(so3.angle(clean.R_body_truth.T @ R_BODY_TRUTH)) < 0.1


def test_dropouts_are_left_out(recording):
    """Through the lock-up the gyro reads nothing: with the dropout mask the windows there are left out and
    the fit's residual stays at the noise; without it the lock-up's windows inflate it."""
    rec, imu, mask = recording
    truth = GroundTruth(rec.truth.t_s, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    with_mask = align_truth_to_imu(imu, truth, dropout_mask=mask)
    without = align_truth_to_imu(imu, truth)
    assert without.windows > with_mask.windows
    assert without.rate_residual_rad_s > 3 * with_mask.rate_residual_rad_s


def test_refusals(recording):
    rec, imu, mask = recording
    with pytest.raises(OrientrackError, match=r"overlap the IMU within \+0\.000 ± 0\.5 s"):
        align_truth_to_imu(imu, GroundTruth(rec.truth.t_s + 100.0, rec.truth.R_world_body), search_s=0.5)
    with pytest.raises(OrientrackError, match="expected gyro_timing"):
        align_truth_to_imu(imu, rec.truth, gyro_timing="midpoint")
    with pytest.raises(OrientrackError, match="expected dropout_mask of shape"):
        align_truth_to_imu(imu, rec.truth, dropout_mask=mask[:10])
    with pytest.raises(OrientrackError, match="expected window_s > 0"):
        align_truth_to_imu(imu, rec.truth, window_s=0.0)


@pytest.mark.parametrize("i", [1, 3, 6, 9])
def test_real_sets_agree_with_the_learned_calibration(i):
    """On ECE276A sets calibrated with the shipped calibration, the offset fitted on the set alone lands within
    2 ms of the calibration's per-set offset, and the body rotation within 0.5° of its R_body_vicon (measured:
    0.2-0.7 ms, 0.04-0.23°)."""
    from orientrack import calibration_fit, io

    learned = calibration_fit.load_calibration(calibration_fit.resolve_calibration_path("ece276a"))
    raw = io.load_imu(require_data(f"ece276a/trainset/imu/imuRaw{i}.p"))
    imu = calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
    vicon = io.load_vicon(require_data(f"ece276a/trainset/vicon/viconRot{i}.p"))
    truth = calibration_fit.truth_for_scoring(vicon, learned)
    mask = dropouts.dropout_mask(len(imu.t_s), dropouts.detect_gyro_dropouts(raw))
    al = align_truth_to_imu(imu, truth, dropout_mask=mask)
    k = [s.endswith(f"imuRaw{i}.p") for s in learned.sources].index(True)
    angle_deg = float(np.degrees(so3.angle(al.R_body_truth.T @ learned.R_body_vicon)))
    print(
        f"set {i}: offset {1e3 * al.clock_offset_s:.1f} ms (calibration: {1e3 * learned.clock_offsets_s[k]:.1f} ms), "
        f"body rotation {angle_deg:.2f} deg from the calibration's"
    )
    assert al.clock_offset_s == pytest.approx(learned.clock_offsets_s[k], abs=2e-3)
    assert angle_deg < 0.5


@pytest.mark.parametrize("offset_s", [0.137, -3.21, 1000.37, -1.4e9 + 12.5])
def test_coarse_offset_finds_a_clock_of_another_epoch(recording, offset_s):
    """A reference seconds or a whole epoch away: the rate magnitudes' best correlation lands within 10 ms, and
    the fit around it recovers the offset to 1 ms."""
    rec, imu, mask = recording
    truth = GroundTruth(rec.truth.t_s + offset_s, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    center = coarse_clock_offset(imu, truth, dropout_mask=mask)
    assert center == pytest.approx(offset_s, abs=0.01)
    al = align_truth_to_imu(imu, truth, dropout_mask=mask, center_s=center, search_s=0.1)
    assert al.clock_offset_s == pytest.approx(offset_s, abs=1e-3)


def test_coarse_offset_ignores_near_duplicate_stamps(recording):
    """One reference frame in 50 stamped 15 us after the one before it, as the ECE276A VICON stamps some: a rate
    over that frame pair is a spike of hundreds of rad/s, which decided the correlation before the rates were
    taken over a baseline of frames (ECE276A set 1 came out 24 s off). The offset still lands within 10 ms."""
    rec, imu, mask = recording
    t = rec.truth.t_s + 0.137
    bad = np.arange(25, len(t) - 1, 50)
    t = t.copy()
    t[bad] = t[bad - 1] + 15e-6
    truth = GroundTruth(t, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    step = so3.angle(np.swapaxes(truth.R_world_body[bad - 1], -1, -2) @ truth.R_world_body[bad]) / 15e-6
    assert np.median(step) > 100.0  # the spikes are there
    assert coarse_clock_offset(imu, truth, dropout_mask=mask) == pytest.approx(0.137, abs=0.01)


@pytest.mark.parametrize("i", [1, 3])
def test_coarse_offset_on_raw_vicon_stamps(i):
    """ECE276A sets 1 and 3 with the datasheet's gyro scales and the VICON's own stamps (near-duplicates
    included): within 10 ms of the shipped calibration's offsets (these came out 24 s and 0.9 s off when one
    frame pair's rate fed the correlation)."""
    from orientrack import calibration_fit, io

    learned = calibration_fit.load_calibration(calibration_fit.resolve_calibration_path("ece276a"))
    raw = io.load_imu(require_data(f"ece276a/trainset/imu/imuRaw{i}.p"))
    imu = calibration.apply_calibration(raw, calibration.calibrate_datasheet(raw))
    vicon = io.load_vicon(require_data(f"ece276a/trainset/vicon/viconRot{i}.p"))
    mask = dropouts.dropout_mask(len(imu.t_s), dropouts.detect_gyro_dropouts(raw))
    k = [s.endswith(f"imuRaw{i}.p") for s in learned.sources].index(True)
    assert coarse_clock_offset(imu, vicon, dropout_mask=mask) == pytest.approx(
        learned.clock_offsets_s[k], abs=0.01
    )


def _cut(imu: ImuSamples, mask: np.ndarray, keep: np.ndarray) -> tuple[ImuSamples, np.ndarray]:
    return ImuSamples(imu.t_s[keep], imu.omega_body_rad_s[keep], imu.acc_body_g[keep]), mask[keep]


def test_a_short_log_against_a_long_reference_of_another_epoch(recording):
    """8 s cut from the middle of the log against the whole 30 s reference, 1000.37 s away: the correlation over
    each lag's overlap (not the plain sum, which favours the reference's most energetic stretch) finds the lag,
    and the fit recovers offset and body rotation; its relative residual is small."""
    rec, imu, mask = recording
    t = imu.t_s - imu.t_s[0]
    short, short_mask = _cut(imu, mask, (t > 14.0) & (t < 22.0))
    truth = GroundTruth(rec.truth.t_s + 1000.37, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    assert coarse_clock_offset(short, truth, dropout_mask=short_mask) == pytest.approx(1000.37, abs=0.01)
    al = align_truth_from_any_clock(short, truth, dropout_mask=short_mask)
    assert al.clock_offset_s == pytest.approx(1000.37, abs=1e-3)
    assert np.degrees(so3.angle(al.R_body_truth.T @ R_BODY_TRUTH)) < 0.2
    assert al.relative_residual < 0.2 and al.to_dict()["relative_residual"] == al.relative_residual


def test_a_log_at_rest_or_a_reference_of_another_recording_is_refused(recording):
    """No fit is returned that leaves most of the gyro unexplained: a log that only rests (no motion to align
    on), and a reference of another recording (another seed), are refused with the share left unexplained."""
    from orientrack import synth

    rec, imu, mask = recording
    t = imu.t_s - imu.t_s[0]
    truth = GroundTruth(rec.truth.t_s, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    rest, rest_mask = _cut(imu, mask, t < 2.5)
    with pytest.raises(OrientrackError, match="unexplained|expected"):
        align_truth_from_any_clock(rest, truth, dropout_mask=rest_mask)
    other = synth.make_recording(synth.SynthConfig(duration_s=30.0, cam_rate_hz=0.0, seed=11)).truth
    with pytest.raises(OrientrackError, match="turns unexplained"):
        align_truth_from_any_clock(imu, other, dropout_mask=mask)
    assert 0.0 < MAX_RELATIVE_RESIDUAL < 1.0


@pytest.mark.parametrize("i", [3, 4, 6])
def test_the_first_10_s_of_a_real_set_align_to_its_whole_vicon(i):
    """ECE276A sets 3, 4 and 6 cut to their first 10 s (5 s of rest, then motion), shipped calibration, against
    their whole VICON: within 10 ms of the learned offset and 1.5 deg of the learned body rotation (the plain
    correlation put sets 3 and 6 4.6 and 6.9 s off, with 78 and 158 deg); sets 3 and 6 also against a VICON 1000 s
    away, where set 4's cut is refused (no coarse candidate near the lag; its best wrong fit leaves 43 % of the
    gyro's turns unexplained). Set 1's first 10 s hold little motion beside a lock-up: refused on either epoch.
    Its first 5 s, at rest, are refused too (a bias fitted to a gyro at rest could mimic the reference's motion)."""
    from orientrack import calibration_fit, io

    learned = calibration_fit.load_calibration(calibration_fit.resolve_calibration_path("ece276a"))
    for n in (i, 1):
        raw = io.load_imu(require_data(f"ece276a/trainset/imu/imuRaw{n}.p"))
        imu = calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
        mask = dropouts.dropout_mask(len(imu.t_s), dropouts.detect_gyro_dropouts(raw))
        t = imu.t_s - imu.t_s[0]
        cut, cut_mask = _cut(imu, mask, t < 10.0)
        vicon = io.load_vicon(require_data(f"ece276a/trainset/vicon/viconRot{n}.p"))
        k = [s.endswith(f"imuRaw{n}.p") for s in learned.sources].index(True)
        for shift in (0.0, -1000.0):
            ref = GroundTruth(vicon.t_s + shift, vicon.R_world_body, vicon.source)
            if n == 1 or (n == 4 and shift):
                with pytest.raises(OrientrackError, match="enough motion"):
                    align_truth_from_any_clock(cut, ref, dropout_mask=cut_mask, estimate_bias=True)
                continue
            al = align_truth_from_any_clock(cut, ref, dropout_mask=cut_mask, estimate_bias=True)
            assert al.clock_offset_s == pytest.approx(learned.clock_offsets_s[k] + shift, abs=0.01)
            assert np.degrees(so3.angle(al.R_body_truth.T @ learned.R_body_vicon)) < 1.5
        rest, rest_mask = _cut(imu, mask, t < 4.5)
        with pytest.raises(OrientrackError, match="unexplained"):
            align_truth_from_any_clock(rest, vicon, dropout_mask=rest_mask, estimate_bias=True)


def test_a_stray_reference_stamp_does_not_blow_up_the_coarse_search(recording):
    """A reference on the unix epoch whose first frame carries an unset stamp (0): gridding 1.6e9 s at 10 ms ran
    out of memory; the coarse search keeps the reference's longest stretch and the fit recovers the offset."""
    rec, imu, mask = recording
    t = rec.truth.t_s + 1.6e9
    t = np.r_[0.0, t[1:]]
    truth = GroundTruth(t, rec.truth.R_world_body @ R_BODY_TRUTH, "mocap")
    al = align_truth_from_any_clock(imu, truth, dropout_mask=mask)
    assert al.clock_offset_s == pytest.approx(1.6e9, abs=1e-3)
