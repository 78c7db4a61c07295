"""Tests of orientrack.calibration: datasheet conversion, static interval, biases, summary."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from conftest import require_data

from orientrack.calibration import (
    Calibration,
    DatasheetParams,
    StaticInterval,
    apply_calibration,
    calibrate_datasheet,
    calibration_summary,
    detect_static_interval,
    format_calibration_summary,
)
from orientrack.data import RawImu
from orientrack.errors import OrientrackError

ACC_G = 3.3 / 1023 / 0.300
GYRO_RAD = np.deg2rad(3.3 / 1023 / 3.33e-3)

# Static interval per ECE276A set found with max_duration_s=100 (samples): checked against plots of the raw
# counts (motion starts 0.1-0.2 s after the interval ends).
EXPECTED_STATIC_SAMPLES = {
    1: 764,
    2: 805,
    3: 604,
    4: 512,
    5: 400,
    6: 427,
    7: 464,
    8: 533,
    9: 509,
    10: 474,
    11: 387,
}


def _imu_path(i: int) -> str:
    return f"ece276a/{'trainset' if i < 10 else 'testset'}/imu/imuRaw{i}.p"


def _load(i: int) -> RawImu:
    from orientrack.io import load_imu

    return load_imu(require_data(_imu_path(i)))


def _synthetic(n_static: int, n_total: int = 600, rate_hz: float = 100.0, seed: int = 0) -> RawImu:
    rng = np.random.default_rng(seed)
    t = 1000.0 + np.arange(n_total) / rate_hz
    gyro = np.array([374.0, 375.0, 370.0]) + rng.normal(0, 0.6, (n_total, 3))
    acc = np.array([-511.0, -501.0, 606.0]) + rng.normal(0, 0.4, (n_total, 3))
    k = np.arange(n_total - n_static)
    gyro[n_static:, 2] += 30.0 * np.sin(0.05 * k + 0.3) + 10.0  # turning
    acc[n_static:, 0] += 20.0 * np.sin(0.03 * k + 0.5)
    return RawImu(t_s=t, acc_counts=np.round(acc), gyro_counts=np.round(gyro), source="synthetic")


def test_datasheet_constants():
    p = DatasheetParams()
    assert p.acc_scale_g_per_count == pytest.approx(ACC_G)
    assert p.gyro_scale_rad_s_per_count == pytest.approx(GYRO_RAD)
    assert 1.0 / p.acc_scale_g_per_count == pytest.approx(93.0, abs=0.1)  # counts per g


def test_static_interval_synthetic_known_length():
    raw = _synthetic(n_static=300)
    s = detect_static_interval(raw, max_duration_s=10.0)
    # Motion starts at sample 300; the 0.1 s margin and smoothing take at most ~15 samples off.
    assert 280 <= s.n_samples <= 300
    assert not s.capped and not s.minimal
    assert s.duration_s == pytest.approx(s.n_samples / 100.0, abs=0.011)


def test_static_interval_capped():
    raw = _synthetic(n_static=500)
    s = detect_static_interval(raw, max_duration_s=2.0)
    assert s.capped
    assert s.n_samples == 200


def test_no_static_interval_warns_and_uses_minimal_window():
    raw = _synthetic(n_static=0)
    with pytest.warns(RuntimeWarning, match="no static interval"):
        s = detect_static_interval(raw)
    assert s.minimal
    assert s.n_samples == 25  # min_duration_s = 0.25 s at 100 Hz
    cal = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = calibrate_datasheet(raw)
    assert np.all(np.isfinite(cal.gyro_bias_counts))


def test_very_short_recording_never_crashes():
    raw = _synthetic(n_static=3, n_total=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = detect_static_interval(raw)
    assert 1 <= s.n_samples <= 4


def test_apply_datasheet_on_synthetic_rest_reads_one_g_and_zero_rate():
    raw = _synthetic(n_static=400)
    cal = calibrate_datasheet(raw)
    imu = apply_calibration(raw, cal)
    k = cal.static.n_samples
    assert np.mean(imu.acc_body_g[:k], axis=0) == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    assert np.mean(imu.omega_body_rad_s[:k], axis=0) == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    # A +10 count z rate reads 10 * 0.9687 deg/s.
    c2 = Calibration(
        acc_bias_counts=np.zeros(3),
        gyro_bias_counts=np.zeros(3),
        acc_scale_g_per_count=np.full(3, ACC_G),
        gyro_matrix_rad_s_per_count=np.eye(3) * GYRO_RAD,
        static=StaticInterval(1, 0.01, False),
    )
    one = RawImu(np.array([0.0, 0.01]), np.zeros((2, 3)), np.tile([0.0, 0.0, 10.0], (2, 1)))
    assert apply_calibration(one, c2).omega_body_rad_s[0, 2] == pytest.approx(
        np.deg2rad(10 * 3.3 / 1023 / 3.33e-3)
    )


def test_bad_input_messages():
    with pytest.raises(OrientrackError, match="expected a RawImu"):
        detect_static_interval(np.zeros((7, 10)))  # type: ignore[arg-type]
    bad = RawImu(np.arange(5.0), np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(OrientrackError, match=r"expected RawImu with t_s \(N,\)"):
        calibrate_datasheet(bad)
    nan = RawImu(np.arange(5.0), np.full((5, 3), np.nan), np.zeros((5, 3)))
    with pytest.raises(OrientrackError, match="expected finite"):
        calibrate_datasheet(nan)


@pytest.mark.parametrize("i", list(range(1, 12)))
def test_static_interval_real_sets(i):
    raw = _load(i)
    s = detect_static_interval(raw, max_duration_s=100.0)
    assert abs(s.n_samples - EXPECTED_STATIC_SAMPLES[i]) <= 5
    assert not s.minimal
    # The default cap (5 s) applies to the long ones.
    s5 = detect_static_interval(raw)
    assert s5.capped == (EXPECTED_STATIC_SAMPLES[i] > s5.n_samples)
    assert s5.duration_s <= 5.0 + 0.02


@pytest.mark.parametrize("i", [1, 5, 7, 10])
def test_real_biases_plausible_and_summary(i):
    raw = _load(i)
    cal = calibrate_datasheet(raw)
    # Zero-rate level near 1.2 V (373-376 counts: below the nominal 1.23 V / 381 counts).
    assert np.all((cal.gyro_bias_counts > 368) & (cal.gyro_bias_counts < 378))
    # Accelerometer zero-g near Vs/2 = 511.5 counts (x, y stored sign-flipped).
    assert cal.acc_bias_counts == pytest.approx([-511.0, -501.0, 513.0], abs=3.0)
    summary = calibration_summary(cal, raw)
    json.dumps(summary)  # JSON-serialisable
    for key in (
        "static_duration_s",
        "static_samples",
        "acc_bias_counts",
        "acc_bias_v",
        "gyro_bias_counts",
        "gyro_bias_v",
        "acc_scale_g_per_count",
        "gyro_matrix_rad_s_per_count",
        "static_mean_gyro_norm_rad_s",
        "static_mean_acc_norm_g",
    ):
        assert key in summary
    assert summary["static_mean_acc_norm_g"] == pytest.approx(1.0, abs=0.01)
    assert summary["static_mean_gyro_norm_rad_s"] < 0.03  # noise only: ~0.6 counts rms per axis
    assert summary["gyro_bias_v"][0] == pytest.approx(1.205, abs=0.01)
    text = format_calibration_summary(summary)
    assert "static window" in text and f"{summary['static_samples']} samples" in text
    assert "300.0" in text  # datasheet acc sensitivity in mV/g
