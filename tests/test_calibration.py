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
    find_rest,
    format_calibration_summary,
    rest_tilt_deg,
    static_biases,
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


def _moving_then_resting(seed: int = 1) -> tuple[RawImu, np.ndarray, tuple[int, int], tuple[int, int]]:
    """10 s at 100 Hz: moving from the first sample, a 2.5 s gyro lock-up at the nominal zero (the accelerometer
    moving on), more motion, then 1.5 s at rest. Returns the recording, the true gyro bias (counts), the lock-up's
    and the rest's samples."""
    rng = np.random.default_rng(seed)
    n = 1000
    t = 50.0 + np.arange(n) / 100.0
    bias = np.array([373.6, 375.4, 369.7])
    k = np.arange(n)
    gyro = bias + rng.normal(0, 0.6, (n, 3))
    gyro[:, 0] += 25.0 * np.sin(0.04 * k)
    gyro[:, 2] += 15.0 * np.cos(0.03 * k) + 8.0
    acc = np.array([-511.0, -501.0, 606.0]) + rng.normal(0, 0.4, (n, 3))
    acc[:, 0] += 30.0 * np.sin(0.02 * k)
    acc[:, 1] += 20.0 * np.cos(0.025 * k)
    lock, rest = (200, 450), (850, 1000)
    gyro[lock[0] : lock[1]] = [383.0, 384.0, 382.0]  # locked: flat, while the body keeps moving
    gyro[rest[0] :] = bias + rng.normal(0, 0.6, (rest[1] - rest[0], 3))
    acc[rest[0] :] = acc[rest[0]] + rng.normal(0, 0.4, (rest[1] - rest[0], 3))
    raw = RawImu(t_s=t, acc_counts=np.round(acc), gyro_counts=np.round(gyro), source="synthetic")
    return raw, bias, lock, rest


def test_a_recording_that_starts_in_motion_takes_the_gyro_bias_from_its_later_rest():
    """No rest at the start: the gyro bias comes from the later rest (not from the moving first samples, and
    not from a lock-up, whose gyro is flat too), and the warning and summary say so."""
    raw, bias, lock, rest = _moving_then_resting()
    with pytest.warns(RuntimeWarning, match=r"gyro bias from the rest at 8\.\d\d-9\.90 s"):
        s = detect_static_interval(raw)
    assert s.minimal and s.gyro_rest is not None
    r0, r1 = s.gyro_rest
    assert rest[0] <= r0 < r1 <= rest[1] and r1 - r0 >= 100
    _, gyro_bias = static_biases(raw, s, np.full(3, ACC_G))
    np.testing.assert_allclose(gyro_bias, bias, atol=0.2)
    moving = np.asarray(raw.gyro_counts)[: s.n_samples].mean(axis=0)
    assert np.abs(moving - bias).max() > 5.0  # what the first samples would have given
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = calibrate_datasheet(raw)
    np.testing.assert_allclose(cal.gyro_bias_counts, gyro_bias)
    summary = calibration_summary(cal, raw)
    assert summary["gyro_bias_rest_s"][0] == pytest.approx((r0) / 100.0)
    text = format_calibration_summary(summary)
    assert "gyro bias from rest" in text and "(MINIMAL: no rest at the start)" in text  # not "no rest found"
    # Without the final rest, nothing else qualifies (the lock-up fails the accelerometer test).
    cut = RawImu(raw.t_s[: rest[0]], raw.acc_counts[: rest[0]], raw.gyro_counts[: rest[0]], source="cut")
    assert find_rest(cut) is None
    with pytest.warns(RuntimeWarning, match="no rest of 1 s found later either"):
        s = detect_static_interval(cut)
    assert s.gyro_rest is None and not s.gyro_bias_at_rest
    assert detect_static_interval(raw).gyro_bias_at_rest  # the later rest measured it


def test_a_short_rest_before_the_first_motion_gives_the_gyro_bias():
    """0.2 s at rest, then motion with no rest later: shorter than the minimal window (0.25 s: it takes in motion),
    long enough for the gyro bias (MIN_START_REST_S, up to the first motion)."""
    raw, bias, _, rest = _moving_then_resting(seed=3)
    n0 = 20
    gyro = np.array(raw.gyro_counts[: rest[0]])
    acc = np.array(raw.acc_counts[: rest[0]])
    rng = np.random.default_rng(4)
    gyro = np.vstack([np.round(bias + rng.normal(0, 0.6, (n0, 3))), gyro])
    acc = np.vstack([np.round(acc[0] + rng.normal(0, 0.4, (n0, 3))), acc])
    t = 50.0 + np.arange(len(gyro)) / 100.0
    short = RawImu(t, acc, gyro, source="short rest")
    with pytest.warns(RuntimeWarning, match=r"gyro bias from the rest at 0\.00-0\.\d\d s"):
        s = detect_static_interval(short)
    assert s.minimal and s.gyro_bias_at_rest
    assert s.gyro_rest is not None and s.gyro_rest[0] == 0 and 10 <= s.gyro_rest[1] <= n0
    _, gyro_bias = static_biases(short, s, np.full(3, ACC_G))
    np.testing.assert_allclose(gyro_bias, bias, atol=0.6)
    moving = gyro[: s.n_samples].mean(axis=0)
    assert np.abs(moving - bias).max() > 2.0  # the minimal window's mean: off by the motion in it


def test_a_slow_turn_is_not_a_rest():
    """A steady 3 deg/s turn about a horizontal axis: the gyro is flat, the accelerometer creeps (about 1.2 counts
    per 0.25 s block); blocks chain only while their levels agree, so no 1 s rest is found."""
    rng = np.random.default_rng(2)
    n = 600
    t = np.arange(n) / 100.0
    gyro = np.array([376.6, 375.4, 369.7]) + rng.normal(0, 0.6, (n, 3))
    acc = np.array([-511.0, -501.0, 606.0]) + rng.normal(0, 0.4, (n, 3))
    acc[:, 1] += 4.9 * t  # gravity turning into body y at 3 deg/s: 93 counts/g * sin(3 deg) per s
    raw = RawImu(t_s=t, acc_counts=np.round(acc), gyro_counts=np.round(gyro), source="turn")
    assert find_rest(raw) is None
    still = RawImu(
        t_s=t, acc_counts=np.round(acc - acc[:, 1:2] * [0, 1, 0] + [0, -501, 0]), gyro_counts=raw.gyro_counts
    )
    assert find_rest(still) is not None  # the same without the creep: one long rest


def test_a_real_set_cut_to_start_moving_tracks_as_well_as_the_whole_set(tmp_path):
    """ECE276A set 3 from its first motion on: the gyro bias comes from its final rest, within 0.6 counts of the
    initial interval's, and GN's heading-aligned error stays near the whole set's 0.74 deg."""
    import pickle

    from orientrack import pipeline
    from orientrack.io import load_imu

    path = require_data(_imu_path(3))
    full = load_imu(path)
    k = detect_static_interval(full, max_duration_s=100.0).n_samples + 12
    with open(path, "rb") as fh:
        arr = pickle.load(fh)
    cut = tmp_path / "imuRaw3_cut.p"
    with open(cut, "wb") as fh:
        pickle.dump(np.asfortranarray(arr[:, k:]), fh, protocol=4)
    with pytest.warns(RuntimeWarning, match="gyro bias from the rest"):
        s = detect_static_interval(load_imu(cut))
    _, b_cut = static_biases(load_imu(cut), s, np.full(3, ACC_G))
    _, b_full = static_biases(full, detect_static_interval(full), np.full(3, ACC_G))
    np.testing.assert_allclose(b_cut, b_full, atol=0.6)
    vicon = require_data("ece276a/trainset/vicon/viconRot3.p")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = pipeline.track(cut, vicon, config=pipeline.TrackConfig(calibration_path="ece276a"))
    assert out.metrics["gn"]["rms_heading_aligned_deg"] < 1.2


def test_a_tilted_rest_is_flagged_for_the_datasheet_calibration():
    """The datasheet biases take the rest as level; a board resting 25 deg tilted (its accelerometer at the 0 g level
    of the datasheet) is told so; a level one (and the rig, 5-7 deg by this measure) is not."""
    rng = np.random.default_rng(3)
    n = 600
    t = np.arange(n) / 100.0
    zero_g = DatasheetParams().acc_zero_g_counts
    for roll_deg, warns in ((25.0, True), (0.0, False)):
        r = np.radians(roll_deg)
        g_body = np.array([0.0, np.sin(r), np.cos(r)])  # gravity's reading along the body axes, g
        acc = zero_g + 104.0 * g_body * [-1.0, -1.0, 1.0] + rng.normal(0, 0.4, (n, 3))  # x, y sign-flipped
        gyro = np.array([374.0, 375.0, 370.0]) + rng.normal(0, 0.6, (n, 3))
        raw = RawImu(t_s=t, acc_counts=np.round(acc), gyro_counts=np.round(gyro), source=f"roll{roll_deg:g}")
        static = detect_static_interval(raw)
        assert rest_tilt_deg(raw, static) == pytest.approx(roll_deg, abs=1.0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            calibrate_datasheet(raw)
        assert any("points 25 deg away from body z" in str(w.message) for w in caught) == warns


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


def test_every_real_log_rests_level_by_the_datasheet_0g_level(data_dir):
    """The tilted-rest warning's measure on the real logs: 4-8 deg (the y axis's 0 g level is 0.1 g off nominal),
    well under the 15 deg that warns; none warns."""
    from orientrack.calibration import LEVEL_REST_DEG
    from orientrack.io import load_imu

    paths = sorted((data_dir / "ece276a").glob("*/imu/imuRaw*"))  # train, test and the ESE650 originals
    assert len(paths) == 24
    for path in paths:
        raw = load_imu(path)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            calibrate_datasheet(raw)
        assert 4.0 < rest_tilt_deg(raw, detect_static_interval(raw)) < 8.0 < LEVEL_REST_DEG, path
