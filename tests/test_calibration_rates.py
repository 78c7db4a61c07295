"""Tests of orientrack.calibration_rates: a calibration of logs in rad/s and g, learned from motion capture."""

from __future__ import annotations

import json

import numpy as np
import pytest

from orientrack import calibration, so3, synth
from orientrack.calibration_rates import (
    RateCalibration,
    fit_rate_calibration,
    format_rate_calibration,
    is_rate_calibration,
    load_rate_calibration,
    save_rate_calibration,
)
from orientrack.data import GroundTruth, ImuSamples
from orientrack.errors import OrientrackError

# What the sensor reports: measured = E true (scale errors of -4..+5 %, axes off by about a degree).
E = np.array([[1.05, 0.01, -0.02], [0.01, 0.96, 0.015], [-0.02, 0.015, 1.02]])
ACC_BIAS = np.array([0.01, -0.02, 0.015])  # g, added by the sensor
R_BODY_TRUTH = so3.from_rpy(np.radians([5.0, 10.0, -3.0]))
OFFSETS = (0.137, -0.05, 0.3)


@pytest.fixture(scope="module")
def recordings():
    out = []
    for seed, offset in zip((3, 4, 5), OFFSETS, strict=True):
        rec = synth.make_recording(synth.SynthConfig(duration_s=30.0, cam_rate_hz=0.0, seed=seed))
        imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
        measured = ImuSamples(imu.t_s, imu.omega_body_rad_s @ E.T, imu.acc_body_g + ACC_BIAS, f"rec{seed}")
        out.append((measured, GroundTruth(rec.truth.t_s + offset, rec.truth.R_world_body @ R_BODY_TRUTH)))
    return out


def test_gyro_correction_body_rotation_offsets_and_bias_are_recovered(recordings):
    """Three logs with a known gyro error matrix, accelerometer bias, marker-frame rotation and clock offsets:
    C E = I to 1e-3, the rotation to 0.05°, each offset to 1 ms, the bias to 5 mg."""
    cal = fit_rate_calibration(recordings)
    assert np.abs(cal.gyro_correction @ E - np.eye(3)).max() < 1e-3
    np.testing.assert_allclose(cal.gyro_correction, cal.gyro_correction.T)  # symmetric: the gauge
    assert np.degrees(so3.angle(cal.R_body_truth.T @ R_BODY_TRUTH)) < 0.05
    np.testing.assert_allclose(cal.clock_offsets_s, OFFSETS, atol=1e-3)
    assert cal.clock_offset_s == pytest.approx(np.median(OFFSETS), abs=1e-3)
    np.testing.assert_allclose(cal.acc_scale, 1.0, atol=0.01)  # the synthetic accelerometer's scale is right
    # A level body's corrected reading is gravity, to 5 mg.
    np.testing.assert_allclose(
        cal.acc_scale * (np.array([0.0, 0.0, 1.0]) + ACC_BIAS) + cal.acc_bias_g, [0, 0, 1], atol=0.005
    )
    assert cal.gyro_residual_rms_rad_s < 0.02 and cal.windows > 3000 and cal.still_samples > 100
    fixed = cal.apply(recordings[0][0])
    np.testing.assert_allclose(
        fixed.omega_body_rad_s, recordings[0][0].omega_body_rad_s @ cal.gyro_correction.T
    )


def _level_right(acc_g, gain):
    """What a datasheet calibration with static-interval biases reports for a sensor whose gain is off: the level
    reading is right (the biases make it so), every departure from it is scaled by the gain."""
    return (acc_g - np.array([0.0, 0.0, 1.0])) * gain + np.array([0.0, 0.0, 1.0]) + ACC_BIAS


@pytest.mark.parametrize("tilt_rad", [0.35, 1.2])
def test_accelerometer_scales_are_recovered(tilt_rad):
    """An accelerometer reading 9-10 % high on every axis (a datasheet sensitivity 10 % off, as on the ECE276A
    rig), three 60 s logs: the common scale comes back to 1 %, each axis's to 2 % (the samples turning slowly
    enough, about 1000-2000, set that precision). x and y are seen at levels spanning 0.68 g
    with a 20° wobble; z, which that body sees only between 0.88 and 1 g, is not fitted and takes the common
    scale; tilting 69° shows z at enough levels to fit it too. The corrected reading of a level or tilted body
    then points along gravity to 0.5° (uncorrected: 1.5-1.7° at 17° tilt) and measures 1 g to 1 %."""
    gain = np.array([1.10, 1.09, 1.095])
    recs = []
    for seed, offset in zip((3, 4, 5), OFFSETS, strict=True):
        cfg = synth.SynthConfig(duration_s=60.0, cam_rate_hz=0.0, tilt_amplitude_rad=tilt_rad, seed=seed)
        rec = synth.make_recording(cfg)
        imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
        acc = _level_right(imu.acc_body_g, gain)
        measured = ImuSamples(imu.t_s, imu.omega_body_rad_s, acc, f"rec{seed}")
        recs.append((measured, GroundTruth(rec.truth.t_s + offset, rec.truth.R_world_body)))
    cal = fit_rate_calibration(recs)
    assert cal.meta["acc_scale_fitted"] == [True, True, tilt_rad > 1.0]
    assert ("z: the pooled scale" in format_rate_calibration(cal)) == (tilt_rad < 1.0)
    assert np.mean(cal.acc_scale) == pytest.approx(np.mean(1.0 / gain), rel=0.01)
    np.testing.assert_allclose(cal.acc_scale, 1.0 / gain, rtol=0.02)
    for g in ([0.0, 0.0, 1.0], [np.sin(0.3), 0.0, np.cos(0.3)], [0.0, -np.sin(0.3), np.cos(0.3)]):
        reading = _level_right(np.asarray(g), gain)  # level, and tilted 17° about y and x
        fixed = cal.acc_scale * reading + cal.acc_bias_g
        assert np.degrees(np.arccos(fixed @ g / np.linalg.norm(fixed))) < 0.5  # the tilt it reads
        assert np.linalg.norm(fixed) == pytest.approx(1.0, abs=0.01)


def test_json_round_trip_and_refusals(recordings, tmp_path):
    cal = fit_rate_calibration(recordings[:2])
    path = tmp_path / "cal.json"
    save_rate_calibration(path, cal)
    assert is_rate_calibration(path) and not is_rate_calibration(tmp_path / "none.json")
    back = load_rate_calibration(path)
    np.testing.assert_array_equal(back.gyro_correction, cal.gyro_correction)
    np.testing.assert_array_equal(back.R_body_truth, cal.R_body_truth)
    assert back.clock_offsets_s.tolist() == cal.clock_offsets_s.tolist() and back.sources == cal.sources
    d = json.loads(path.read_text())
    assert d["kind"] == "rates" and len(d["gyro_scale_factors"]) == 3
    d["R_body_truth"] = (2 * np.eye(3)).tolist()
    path.write_text(json.dumps(d))
    with pytest.raises(OrientrackError, match="R_body_truth to be a rotation"):
        load_rate_calibration(path)
    del d["gyro_correction"]
    path.write_text(json.dumps(d))
    with pytest.raises(OrientrackError, match="bad field"):
        load_rate_calibration(path)
    with pytest.raises(OrientrackError, match="expected a rate calibration"):
        RateCalibration.from_dict({"kind": "counts"})
    path.write_text("{")
    with pytest.raises(OrientrackError, match="expected a JSON rate calibration"):
        load_rate_calibration(path)
    with pytest.raises(OrientrackError, match="expected at least one"):
        fit_rate_calibration([])
    with pytest.raises(OrientrackError, match="expected one dropout mask per recording"):
        fit_rate_calibration(recordings[:2], [None])


def test_gyro_timing_backward():
    """Logs whose gyro sample describes the interval that ends at it (BROAD's sensor): fitted with that pairing,
    each clock offset comes back to 1.5 ms; fitted with the forward pairing, the offsets come out about one sample early
    (10 ms), which is why the calibration keeps the timing it was fitted with."""
    recs = []
    for seed, offset in zip((3, 4), OFFSETS[:2], strict=True):
        rec = synth.make_recording(synth.SynthConfig(duration_s=30.0, cam_rate_hz=0.0, seed=seed))
        imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
        late = np.concatenate([imu.omega_body_rad_s[:1], imu.omega_body_rad_s[:-1]])  # sample k: (k-1, k]
        recs.append(
            (
                ImuSamples(imu.t_s, late, imu.acc_body_g, f"rec{seed}"),
                GroundTruth(rec.truth.t_s + offset, rec.truth.R_world_body),
            )
        )
    back = fit_rate_calibration(recs, gyro_timing="backward")
    assert back.gyro_timing == "backward"
    np.testing.assert_allclose(back.clock_offsets_s, OFFSETS[:2], atol=1.5e-3)
    fwd = fit_rate_calibration(recs)
    assert fwd.gyro_timing == "forward"
    np.testing.assert_allclose(fwd.clock_offsets_s - back.clock_offsets_s, -0.01, atol=3e-3)
    assert RateCalibration.from_dict(back.to_dict()).gyro_timing == "backward"
    with pytest.raises(OrientrackError, match="expected gyro_timing in"):
        RateCalibration.from_dict({**back.to_dict(), "gyro_timing": "sideways"})
    with pytest.raises(OrientrackError, match="expected gyro_timing in"):
        fit_rate_calibration(recs, gyro_timing="sideways")


def test_reference_with_another_up_axis(recordings):
    """References in a y-up world (OptiTrack's default): the gyro fit never looks at the world, and the
    accelerometer fit turns each reference to z up first, so the calibration is the z-up one's (the world's turn
    shows only in meta)."""
    R_yup_zup = so3.exp(np.array([-np.pi / 2, 0.0, 0.0]))
    yup = [(imu, GroundTruth(truth.t_s, R_yup_zup @ truth.R_world_body)) for imu, truth in recordings]
    a, b = fit_rate_calibration(recordings), fit_rate_calibration(yup)
    assert a.meta["reference_up_axes"] == ["+z"] * 3 and b.meta["reference_up_axes"] == ["+y"] * 3
    np.testing.assert_allclose(b.gyro_correction, a.gyro_correction, atol=1e-9)
    np.testing.assert_allclose(b.acc_scale, a.acc_scale, atol=1e-9)
    np.testing.assert_allclose(b.acc_bias_g, a.acc_bias_g, atol=1e-9)


@pytest.mark.parametrize("kind", ["rates", "counts"])
def test_calibration_files_read_like_every_other_input(tmp_path, kind):
    """Both calibration kinds are read through the size cap and the loaders' messages: a missing file, a
    directory, an empty file, a file past the cap, bytes that are not JSON; each names the file."""
    from orientrack.calibration_fit import load_calibration

    load = load_rate_calibration if kind == "rates" else load_calibration
    what = "rate calibration" if kind == "rates" else "learned calibration"
    junk = tmp_path / "junk.json"
    junk.write_bytes(b"\x80\x04\x95 not json \xff")
    big = tmp_path / "big.json"
    big.write_text("{" + " " * 5000 + "}")
    (tmp_path / "empty.json").write_bytes(b"")
    cases = [
        (tmp_path / "missing.json", "missing.json: no such file"),
        (tmp_path, "expected a file, got a directory"),
        (tmp_path / "empty.json", "file is empty"),
        (junk, f"junk.json: expected a JSON {what}"),
    ]
    for path, message in cases:
        with pytest.raises(OrientrackError, match=message):
            load(path)
    assert not is_rate_calibration(junk) and not is_rate_calibration(tmp_path)
    from orientrack.io.json_file import load_json

    with pytest.raises(OrientrackError, match="big.json.*cap"):  # the loaders' cap, here set low
        load_json(big, what, max_bytes=1000)
