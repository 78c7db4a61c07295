"""Tests of orientrack.calibration_fit: calibration learned from motion capture."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import require_data

from orientrack import so3
from orientrack.calibration import apply_calibration, calibrate_datasheet
from orientrack.calibration_fit import (
    LearnedCalibration,
    calibration_from_learned,
    fit_calibration,
    frame_numbers,
    gyro_rate_residual,
    load_calibration,
    regularize_times,
    save_calibration,
)
from orientrack.data import GroundTruth, RawImu
from orientrack.errors import OrientrackError

DS_GYRO = np.deg2rad(3.3 / 1023 / 3.33e-3)
G_TRUE = DS_GYRO * np.array([[0.92, 0.01, -0.005], [-0.008, 0.95, 0.004], [0.006, -0.003, 1.03]])
S_TRUE = 3.3 / 1023 / np.array([0.337, 0.333, 0.336])
B_ACC = np.array([-511.3, -500.6, 512.4])
R_BV = so3.exp(np.deg2rad([0.4, -0.9, 0.6]))
OFFSET = 0.023  # VICON clock minus IMU clock, s


def _true_rotvec(t: np.ndarray, phase: float) -> np.ndarray:
    """Smooth body orientation (world z up): still for 1.5 s, then yaw sweeps with roll/pitch wobble."""
    u = np.clip(t - 1.5, 0.0, None)
    ramp = 1.0 - np.exp(-u * 2.0)
    rpy = np.stack(
        [
            0.6 * ramp * np.sin(1.3 * u + phase),
            0.5 * ramp * np.sin(0.9 * u + 2 * phase),
            0.9 * ramp * np.sin(0.45 * u + phase) + 0.6 * u * ramp,
        ],
        axis=-1,
    )
    return rpy


def _recording(seed: int, duration_s: float = 14.0, lock: tuple[float, float] | None = None):
    rng = np.random.default_rng(seed)
    phase = 0.7 * seed
    n = int(duration_s * 100)
    t0 = 1.0e9 + 100.0 * seed
    t_imu = t0 + np.arange(n) * 0.01 + rng.uniform(-0.001, 0.001, n)
    R_wi = so3.from_rpy(_true_rotvec(t_imu - t0, phase))
    # Zero-order-hold body rates that the integrator reproduces exactly.
    omega = np.zeros((n, 3))
    omega[:-1] = so3.log(np.swapaxes(R_wi[:-1], -1, -2) @ R_wi[1:]) / np.diff(t_imu)[:, None]
    omega[-1] = omega[-2]
    b_w = np.array([373.6, 375.4, 369.6])
    gyro = omega @ np.linalg.inv(G_TRUE).T + b_w + rng.normal(0, 0.6, (n, 3))
    acc_g = np.einsum("nji,j->ni", R_wi, [0.0, 0.0, 1.0]) + rng.normal(0, 0.004, (n, 3))
    acc = acc_g / S_TRUE + B_ACC
    gyro, acc = np.round(gyro), np.round(acc)
    if lock is not None:
        a, b = (int(x * 100) for x in lock)
        gyro[a:b] = np.array([383.0, 384.0, 382.0])
    raw = RawImu(t_imu, acc, gyro, f"synthetic-{seed}")
    # VICON at 100 Hz on its own clock: the frame stamped tau shows the body at IMU time tau - OFFSET.
    tau = t0 + 0.2 + np.arange(int((duration_s - 0.5) * 100)) * 0.01
    R_wv = so3.from_rpy(_true_rotvec(tau - OFFSET - t0, phase)) @ R_BV  # R_world_vicon = R_world_imu R_bv
    R_wv[300:310] = np.nan  # a short tracking loss
    glitch = R_wv[500:503].copy()
    R_wv[500:503] = glitch @ so3.exp(np.array([0.0, 0.3, 0.0]))  # a VICON glitch
    return raw, GroundTruth(tau, R_wv, f"synthetic-vicon-{seed}")


@pytest.fixture(scope="module")
def synthetic_fit():
    recs = [_recording(s, lock=(8.0, 9.5) if s == 1 else None) for s in range(3)]
    return recs, fit_calibration(recs)


def test_recovers_known_gyro_matrix_offset_and_alignment(synthetic_fit):
    _, L = synthetic_fit
    rel = np.abs(L.gyro_matrix_rad_s_per_count - G_TRUE) / DS_GYRO
    assert rel.max() < 0.006  # every entry within 0.6 % of the datasheet scale
    assert L.clock_offsets_s == pytest.approx(np.full(3, OFFSET), abs=0.003)
    assert L.clock_offset_s == pytest.approx(OFFSET, abs=0.003)
    ang = np.rad2deg(so3.angle(L.R_body_vicon.T @ R_BV))
    assert ang < 0.15
    assert L.acc_scale_g_per_count == pytest.approx(S_TRUE, rel=0.01)
    assert L.acc_bias_counts == pytest.approx(B_ACC, abs=1.0)
    assert L.acc_residual_rms_g < 0.02  # noise 0.004 g per axis plus 1-count quantisation
    assert L.up_vicon_world.tolist() == [0.0, 0.0, 1.0]  # not fitted by default
    assert L.gyro_residual_rms_rad_s < 0.03
    assert L.n_windows > 500


def test_dropout_left_out_of_the_fit(synthetic_fit):
    recs, L = synthetic_fit
    # Fitting only the recording with the lock-up still recovers the matrix (the lock is detected and skipped).
    L1 = fit_calibration([recs[1]])
    assert np.abs(L1.gyro_matrix_rad_s_per_count - G_TRUE).max() / DS_GYRO < 0.012
    assert L1.clock_offset_s == pytest.approx(OFFSET, abs=0.003)


def test_round_trip_and_new_recording(tmp_path, synthetic_fit):
    recs, L = synthetic_fit
    path = tmp_path / "cal.json"
    save_calibration(path, L)
    L2 = load_calibration(path)
    assert isinstance(L2, LearnedCalibration)
    np.testing.assert_allclose(L2.gyro_matrix_rad_s_per_count, L.gyro_matrix_rad_s_per_count)
    np.testing.assert_allclose(L2.R_body_vicon, L.R_body_vicon)
    assert L2.clock_offset_s == L.clock_offset_s
    assert LearnedCalibration.from_dict(L.to_dict()).sources == L.sources
    raw, truth = _recording(7)
    cal = calibration_from_learned(L, raw)
    imu = apply_calibration(raw, cal)
    k = cal.static.n_samples
    assert np.linalg.norm(imu.acc_body_g[:k].mean(axis=0)) == pytest.approx(1.0, abs=0.01)
    assert np.abs(imu.omega_body_rad_s[:k].mean(axis=0)).max() < 1e-9
    res = gyro_rate_residual(L, raw, truth)
    assert res["rms_rad_s"] < 0.6 * res["datasheet_rms_rad_s"]
    with pytest.raises(OrientrackError, match="acc_bias"):
        calibration_from_learned(L, raw, acc_bias="nope")


def test_bad_inputs(tmp_path):
    with pytest.raises(OrientrackError, match="at least one"):
        fit_calibration([])
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(OrientrackError, match="bad.json"):
        load_calibration(p)
    with pytest.raises(OrientrackError, match="format"):
        LearnedCalibration.from_dict({"format": "other"})
    raw, truth = _recording(0, duration_s=6.0)
    far = GroundTruth(truth.t_s + 1000.0, truth.R_world_body)
    with pytest.raises(OrientrackError, match="overlap"):
        fit_calibration([(raw, far)])


def test_regularize_times_removes_jitter():
    rng = np.random.default_rng(0)
    t = 5.0 + np.arange(2000) * 0.01
    jitter = np.abs(rng.normal(0, 0.004, t.shape))  # arrival delays
    reg = regularize_times(t + jitter)
    assert np.diff(reg) == pytest.approx(np.full(1999, 0.01), abs=1e-6)
    assert np.abs(reg - (t + np.median(jitter))).max() < 1e-3


def test_regularize_times_keeps_the_times_of_a_reference_that_dropped_frames():
    """Frames left out (not written as NaN): their numbers count them, so every stamp after the gap stays on its
    grid instead of moving by the frames missing before it; jitter of a few periods is not a gap."""
    rng = np.random.default_rng(4)
    grid = 100.0 + np.arange(3000) * 0.01
    jitter = np.where(rng.random(3000) < 0.05, rng.uniform(0, 0.025, 3000), rng.normal(0, 0.002, 3000))
    keep = np.ones(3000, bool)
    keep[1200:1228] = False  # 0.28 s
    keep[2000:2101] = False  # 1.01 s
    t = np.sort((grid + jitter)[keep])
    np.testing.assert_array_equal(frame_numbers(grid), np.arange(3000.0))
    np.testing.assert_array_equal(frame_numbers(np.sort(grid + jitter)), np.arange(3000.0))
    np.testing.assert_array_equal(frame_numbers(t), np.flatnonzero(keep).astype(float))
    assert np.abs(regularize_times(t) - grid[keep]).max() < 0.005
    with_nan = t.copy()
    with_nan[500] = np.nan
    assert frame_numbers(with_nan)[500] == 500.0


def test_real_gyro_scales_near_reference():
    from orientrack.io import load_imu, load_vicon

    recs = [
        (
            load_imu(require_data(f"ece276a/trainset/imu/imuRaw{i}.p")),
            load_vicon(require_data(f"ece276a/trainset/vicon/viconRot{i}.p")),
        )
        for i in (3, 4, 5, 6, 7)
    ]
    L = fit_calibration(recs)
    # Reference: a quick least-squares fit on sets 3-7 gave 0.915, 0.943, 1.03 of the datasheet.
    assert L.gyro_scale_ratio == pytest.approx([0.915, 0.943, 1.03], abs=0.012)
    # ADXL335 at 3.3 V: about 335 mV/g (dataset README), not the 300 mV/g datasheet figure at 3 V.
    assert L.acc_sensitivity_v_per_g == pytest.approx([0.335, 0.335, 0.335], abs=0.008)
    assert np.rad2deg(so3.angle(L.R_body_vicon)) < 2.0  # sub-2-degree mounting rotation
    assert np.abs(L.clock_offsets_s).max() < 0.05
    # The learned scales beat the datasheet on a held-out set (set 8 is not in the fit).
    raw8 = load_imu(require_data("ece276a/trainset/imu/imuRaw8.p"))
    vic8 = load_vicon(require_data("ece276a/trainset/vicon/viconRot8.p"))
    res = gyro_rate_residual(L, raw8, vic8)
    assert res["rms_rad_s"] < 0.8 * res["datasheet_rms_rad_s"]
    assert calibrate_datasheet(raw8).method == "datasheet"
