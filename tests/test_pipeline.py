"""The pipeline's stages through their Python interface: the input's gyro timing, decided in one place
(:func:`orientrack.pipeline.load_recording`) for the command line and for Python callers alike."""

from dataclasses import asdict, fields, replace

import numpy as np
import pytest
from conftest import require_data

from orientrack import calibration, calibration_rates, io, pipeline, quat, synth, trajectory
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.pipeline import tracking


def _identity_rate_calibration(gyro_timing: str) -> calibration_rates.RateCalibration:
    return calibration_rates.RateCalibration(
        gyro_correction=np.eye(3),
        acc_scale=np.ones(3),
        acc_bias_g=np.zeros(3),
        R_body_truth=np.eye(3),
        clock_offset_s=0.0,
        clock_offsets_s=np.zeros(1),
        gyro_residual_rms_rad_s=0.0,
        acc_residual_rms_g=0.0,
        windows=1,
        still_samples=1,
        gyro_timing=gyro_timing,
    )


@pytest.fixture(scope="module")
def csv_log(tmp_path_factory):
    rec = synth.make_recording(synth.SynthConfig(duration_s=8.0, cam_rate_hz=0.0, seed=3))
    imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
    path = tmp_path_factory.mktemp("log") / "imu.csv"
    path.write_text(io.format_imu_csv(ImuSamples(imu.t_s, imu.omega_body_rad_s, imu.acc_body_g)))
    return path


def test_a_csv_log_takes_its_rate_calibrations_gyro_timing_unless_told_otherwise(csv_log, tmp_path):
    """No timing asked for: the calibration's (both ways); the other one asked for: refused, naming both files and
    the fix; the same one asked for: taken. Without a calibration: the one asked for, else the options'."""
    for timing in ("forward", "backward"):
        cal = tmp_path / f"{timing}.json"
        calibration_rates.save_rate_calibration(cal, _identity_rate_calibration(timing))
        rec = pipeline.load_recording(csv_log, None, pipeline.TrackConfig(calibration_path=cal))
        assert rec.gyro_timing == timing and rec.kind == "calibrated"
        assert rec.rate_calibration is not None and rec.rate_calibration.gyro_timing == timing
        assert rec.calibration_summary["rate_calibration"]["gyro_timing"] == timing
        same = pipeline.TrackConfig(calibration_path=cal, gyro_timing=timing)
        assert pipeline.load_recording(csv_log, None, same).gyro_timing == timing
        other = "forward" if timing == "backward" else "backward"
        with pytest.raises(
            OrientrackError, match=f"fitted with gyro timing '{timing}'.*--gyro-timing {timing}"
        ):
            pipeline.load_recording(
                csv_log, None, pipeline.TrackConfig(calibration_path=cal, gyro_timing=other)
            )
    assert pipeline.load_recording(csv_log, None, pipeline.TrackConfig()).gyro_timing == "forward"
    asked = pipeline.TrackConfig(gyro_timing="backward")
    assert pipeline.load_recording(csv_log, None, asked).gyro_timing == "backward"
    by_options = pipeline.TrackConfig(options=trajectory.SolverOptions(gyro_timing="backward"))
    assert pipeline.load_recording(csv_log, None, by_options).gyro_timing == "backward"


def test_track_runs_the_solvers_with_the_resolved_gyro_timing(csv_log, tmp_path):
    """pipeline.track with a backward-fitted calibration and no timing asked for integrates backward: the same
    trajectory as asking for backward without the calibration (an identity one changes no sample)."""
    cal = tmp_path / "backward.json"
    calibration_rates.save_rate_calibration(cal, _identity_rate_calibration("backward"))
    by_cal = pipeline.track(csv_log, config=pipeline.TrackConfig(calibration_path=cal))
    asked = pipeline.track(csv_log, config=pipeline.TrackConfig(gyro_timing="backward"))
    forward = pipeline.track(csv_log, config=pipeline.TrackConfig())
    q_cal, q_asked = by_cal.results["gn"].q_world_body, asked.results["gn"].q_world_body
    np.testing.assert_allclose(q_cal, q_asked, atol=1e-9)
    assert np.abs(q_cal - forward.results["gn"].q_world_body).max() > 1e-4


def test_a_broad_trial_refuses_the_forward_timing_from_python_too(tmp_path):
    """The refusal is the pipeline's, not only the command line's (it used to be checked in cli.py alone)."""
    trial = sorted(require_data("broad/data_mat").glob("01_*.mat"))[0]
    with pytest.raises(
        OrientrackError, match="expected no --gyro-timing \\(or backward\\) for the BROAD trial"
    ):
        pipeline.load_recording(trial, None, pipeline.TrackConfig(gyro_timing="forward"))
    rec = pipeline.load_recording(trial, None, pipeline.TrackConfig(gyro_timing="backward"))
    assert rec.kind == "broad" and rec.gyro_timing == "backward" and rec.movement is not None


def test_a_calibration_file_is_read_once_and_a_damaged_one_says_what_is_wrong(csv_log, tmp_path, monkeypatch):
    """Either kind is told from its own content in one read; a rate calibration with a bad field, or bytes that are
    not JSON, get the reader's message naming the file, not "not a rate calibration"."""
    from orientrack.io import json_file

    rates = tmp_path / "rates.json"
    calibration_rates.save_rate_calibration(rates, _identity_rate_calibration("forward"))
    reads = []
    real = json_file.open_capped
    monkeypatch.setattr(json_file, "open_capped", lambda *a, **k: reads.append(a[0]) or real(*a, **k))
    assert isinstance(pipeline.read_calibration(rates), calibration_rates.RateCalibration)
    learned = pipeline.read_calibration("ece276a")
    assert type(learned).__name__ == "LearnedCalibration"
    pipeline.load_recording(csv_log, None, pipeline.TrackConfig(calibration_path=rates))
    assert len(reads) == 3  # one per read_calibration, one for load_recording
    bad = tmp_path / "bad.json"
    bad.write_text(rates.read_text().replace('"gyro_correction"', '"gyro_corection"'))
    with pytest.raises(OrientrackError, match=r"bad.json: expected a complete rate calibration"):
        pipeline.load_recording(csv_log, None, pipeline.TrackConfig(calibration_path=bad))
    junk = tmp_path / "junk.json"
    junk.write_bytes(b"\x80 not json")
    with pytest.raises(OrientrackError, match=r"junk.json: expected a JSON calibration"):
        pipeline.load_recording(csv_log, None, pipeline.TrackConfig(calibration_path=junk))


def test_camera_frames_outside_the_trajectory_are_left_out_of_the_panorama():
    """Frames taken before the trajectory starts have no orientation (the lookup would clamp them onto its first
    sample): they are left out and counted, and the panorama is that of the frames inside; a camera on another clock
    entirely is refused, naming --time-offset-s."""
    from orientrack.data import CameraFrames, Trajectory

    rec = synth.make_recording(synth.SynthConfig(duration_s=8.0, cam_rate_hz=4.0, cam_size=(64, 48), seed=6))
    frames = rec.camera
    t_imu, q = rec.truth.t_s, quat.from_matrix(rec.truth.R_world_body)
    late = t_imu >= frames.t_s[10]  # the trajectory starts at the 11th frame
    traj = Trajectory(t_imu[late], q[late], "truth")
    config = pipeline.TrackConfig(pixels_per_rad=60.0)
    got = pipeline.build_panorama(frames, traj, config, extent="full")
    assert got.meta["frames_outside_trajectory"] == 10 and got.n_frames == len(frames.t_s) - 10
    inside = CameraFrames(frames.t_s[10:], frames.images[10:], frames.source)
    want = pipeline.build_panorama(inside, traj, config, extent="full")
    np.testing.assert_array_equal(got.image, want.image)
    with pytest.raises(OrientrackError, match="--time-offset-s"):
        pipeline.build_panorama(frames, traj, replace(config, time_offset_s=1e4))
    # A frame a fraction of a sample before the first (an estimated offset of -0.1 ms on a camera that starts with
    # the IMU) takes the first orientation; a whole sample before it is outside.
    from orientrack.pipeline.stitching import frames_within

    period = float(np.median(np.diff(traj.t_s)))
    t0 = traj.t_s[0]
    assert frames_within([t0 - 1e-4, t0 - period, traj.t_s[-1] + 0.9 * period], traj.t_s).tolist() == [
        True,
        False,
        True,
    ]


def test_a_video_longer_than_the_memory_cap_is_stitched_from_its_stream(tmp_path):
    """A video through a lens (k1 -0.3) stamped from 0, with --time-offset-s auto: streamed (capped at 8 frames
    in memory, a tenth of it) it gives the panorama and the clock of its frames loaded, bit for bit, with gain
    compensation too (the stream read again) and with the frames' refinement (which keeps their features only);
    frames outside the trajectory left out as before. Reading the stream whole is refused the cap by name."""
    import cv2

    from orientrack.data import Trajectory
    from orientrack.panorama import camera_from_fov, frame_orientations, render_frames_from_equirect

    rec = synth.make_recording(synth.SynthConfig(duration_s=12.0, cam_rate_hz=8.0, cam_size=(96, 72), seed=3))
    cam = camera_from_fov(96, 72)
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    dist = (-0.3, 0.08)
    images = render_frames_from_equirect(
        rec.scene, frame_orientations(rec.camera.t_s, rec.truth.t_s, q_truth, "slerp"), cam, distortion=dist
    )
    path = tmp_path / "rig.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 8.0, (96, 72))
    for img in images:
        writer.write(np.ascontiguousarray(img[..., ::-1]))
    writer.release()
    offset = float(rec.camera.t_s[0])  # the video stamps its first frame 0
    late = rec.truth.t_s >= rec.truth.t_s[0] + 1.0
    traj = Trajectory(rec.truth.t_s[late] - offset, q_truth[late], "truth")  # on the video clock, 1 s late
    config = pipeline.TrackConfig(
        intrinsics=(cam.fx, cam.fy, cam.cx, cam.cy),
        distortion=dist,
        time_offset_auto=True,
        projection="equirect",
        time_rule="slerp",
    )
    eager = io.load_camera(path)
    lazy = io.load_camera(path, stream=True, max_array_bytes=8 * images[0].nbytes)
    assert isinstance(lazy.images, io.FrameStream) and len(lazy.images) == len(images) > 80
    for gains in (False, True):
        want = pipeline.build_panorama(
            eager, traj, config, extent="full", size=(300, 150), gain_compensation=gains
        )
        got = pipeline.build_panorama(
            lazy, traj, config, extent="full", size=(300, 150), gain_compensation=gains
        )
        np.testing.assert_array_equal(got.image, want.image)
        assert got.meta["time_offset_s"] == want.meta["time_offset_s"] == pytest.approx(0.0, abs=0.02)
        assert got.meta["frames_outside_trajectory"] == want.meta["frames_outside_trajectory"] > 0
    assert got.coverage.mean() > 0.3
    # The refinement reads a stream once for its features (the frames themselves are not kept): the same result.
    given = replace(config, time_offset_auto=False)
    refined = [pipeline.build_panorama(f, traj, given, refine_frames=True) for f in (eager, lazy)]
    np.testing.assert_array_equal(refined[1].image, refined[0].image)
    with pytest.raises(OrientrackError, match="cap of frames held in memory"):
        np.asarray(lazy.images)


def test_a_reference_csv_that_leaves_lost_frames_out_scores_as_the_vicon_file(tmp_path):
    """ECE276A set 6's VICON has 129 NaN frames; written as a CSV without them (as exports do), the learned
    calibration's regularised stamps still count the missing frames, so the scores are those of the VICON file
    (numbered by position, every frame after the first gap moved by 0.28 s: GN tilt 0.83 -> 23 deg)."""
    import warnings

    imu = require_data("ece276a/trainset/imu/imuRaw6.p")
    vicon = io.load_vicon(require_data("ece276a/trainset/vicon/viconRot6.p"))
    ok = np.isfinite(vicon.R_world_body).all(axis=(1, 2))
    csv = tmp_path / "vicon6.csv"
    csv.write_text(io.format_trajectory_csv(vicon.t_s[ok], quat.from_matrix(vicon.R_world_body[ok])))
    config = pipeline.TrackConfig(calibration_path="ece276a")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from_csv = pipeline.track(imu, csv, config=config).metrics["gn"]
        from_p = pipeline.track(
            imu, require_data("ece276a/trainset/vicon/viconRot6.p"), config=config
        ).metrics["gn"]
    assert (
        from_csv["tilt_rms_deg"] == pytest.approx(from_p["tilt_rms_deg"], abs=0.02)
        and from_p["tilt_rms_deg"] < 1
    )
    assert from_csv["rms_heading_aligned_deg"] == pytest.approx(from_p["rms_heading_aligned_deg"], abs=0.05)


def test_a_reference_that_does_not_follow_the_imu_is_named_with_the_likely_cause(tmp_path):
    """Set 3's VICON written as q_body_world (inverted), or with its quaternions in x, y, z, w order under
    w, x, y, z names: the truth check names the mix-up and that undone it agrees to under a degree; another set's
    VICON: the note asks about the recording, the body and the clock, and --align-truth refuses it; set 3's own
    VICON: no such note."""
    import warnings

    imu = require_data("ece276a/trainset/imu/imuRaw3.p")
    config = pipeline.TrackConfig(calibration_path="ece276a")
    cases = {}
    for label, n in (("own", 3), ("inverted", 3), ("xyzw", 3), ("other", 8)):
        vicon = io.load_vicon(require_data(f"ece276a/trainset/vicon/viconRot{n}.p"))
        ok = np.isfinite(vicon.R_world_body).all(axis=(1, 2))
        q = quat.from_matrix(vicon.R_world_body[ok])
        q = {"inverted": quat.conjugate(q), "xyzw": q[:, [1, 2, 3, 0]]}.get(label, q)
        t = (
            vicon.t_s[ok] if n == 3 else vicon.t_s[ok] - vicon.t_s[0] + io.load_imu(imu).t_s[0]
        )  # set 3's times
        csv = tmp_path / f"{label}.csv"
        csv.write_text(io.format_trajectory_csv(t, q))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = pipeline.track(imu, csv, config=config)
        cases[label] = (out.metrics["truth_check"], " ".join(out.notes))
    own, inverted, xyzw, other = (cases[k] for k in ("own", "inverted", "xyzw", "other"))
    assert own[0]["median_disagreement_deg"] < 1.0 and own[0]["fixes_median_disagreement_deg"] is None
    assert "disagree by a median" not in own[1]
    for case, fix in ((inverted, "stores q_body_world instead of q_world_body"),
                      (xyzw, "stores x, y, z, w under w, x, y, z column names")):  # fmt: skip
        assert case[0]["median_disagreement_deg"] > 10 and case[0]["fixes_median_disagreement_deg"][fix] < 1.0
        assert f"if the reference {fix}" in case[1]
    assert other[0]["median_disagreement_deg"] > 5 and "another recording, another body" in other[1]
    # Aligned on the recording itself, another set's VICON is refused: no clock offset makes it follow the gyro.
    with pytest.raises(OrientrackError, match="turns unexplained"):
        pipeline.track(imu, tmp_path / "other.csv", config=replace(config, align_truth=True))


def test_a_camera_mounted_otherwise_stitches_with_its_axes():
    """Frames rendered from a scene by a camera looking along body +y (image right along body +x): stitched with
    --camera-axes +y +x they match the scene; with the default mount (the ECE276A rig's, +x -y) they land a
    quarter turn away. The default mount is conventions.R_BODY_CAM; parallel or unknown axes are refused."""
    from orientrack import panorama
    from orientrack.conventions import R_BODY_CAM
    from orientrack.data import CameraFrames, Trajectory

    np.testing.assert_array_equal(panorama.camera_mount("+x", "-y"), R_BODY_CAM)
    with pytest.raises(OrientrackError, match="perpendicular"):
        panorama.camera_mount("+x", "-x")
    with pytest.raises(OrientrackError, match="body axis"):
        panorama.camera_mount("+w", "y")
    scene = synth.procedural_scene(512, 256, seed=2)
    t = np.arange(40) * 0.1
    q = quat.from_rotvec(np.stack([np.zeros(40), np.zeros(40), np.linspace(0.0, 2.0 * np.pi, 40)], -1))
    cam = panorama.camera_from_fov(64, 48, np.radians(60.0), np.radians(45.0))
    mount = panorama.camera_mount("+y", "+x")
    frames = CameraFrames(
        t, panorama.render_frames_from_equirect(scene, q, cam, R_body_cam=mount), "synthetic"
    )
    traj = Trajectory(t, q, "truth")
    scores = {}
    for axes in (("+y", "+x"), ("+x", "-y")):
        config = pipeline.TrackConfig(camera_axes=axes, projection="equirect", fov_deg=(60.0, 45.0))
        result = pipeline.build_panorama(frames, traj, config, extent="full", size=(512, 256))
        scores[axes] = panorama.psnr(result.image, scene, result.coverage)
    assert scores[("+y", "+x")] > 20.0 and scores[("+y", "+x")] > scores[("+x", "-y")] + 5.0


def test_a_raw_log_in_motion_throughout_gets_its_gyro_bias_from_the_accelerometer(tmp_path, monkeypatch):
    """A raw log moving from its first sample, with no rest anywhere: its first samples' mean is no bias
    measurement, so the calibration says so and the solvers widen the bias prior; the accelerometer then finds
    the bias (synthetic, seed 8: GN heading-aligned error 39 deg with the tight prior)."""
    import warnings

    rec = synth.make_recording(synth.SynthConfig(static_s=0.0, seed=8, cam_rate_hz=1.0, cam_size=(32, 24)))
    files = pipeline.write_synthetic_files(rec, tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the no-static-interval warning, expected
        out = pipeline.track(files["imu"], files["vicon"])
        assert out.calibration_summary["gyro_bias_at_rest"] is False
        assert "left to the solvers" in calibration.format_calibration_summary(out.calibration_summary)
        assert any("no rest anywhere" in note for note in out.metrics["notes"])
        assert out.metrics["gn"]["rms_heading_aligned_deg"] < 3.0
        monkeypatch.setattr(tracking, "unmeasured_bias_options", lambda options, user=None: options)
        tight = pipeline.track(files["imu"], files["vicon"])
    assert tight.metrics["gn"]["rms_heading_aligned_deg"] > 20.0
    # A log that rests first is measured there, and keeps the tight prior (the defaults, unchanged).
    rested = synth.make_recording(synth.SynthConfig(static_s=3.0, seed=8, cam_rate_hz=1.0, cam_size=(32, 24)))
    rec_files = pipeline.write_synthetic_files(rested, tmp_path / "rested")
    loaded = pipeline.load_recording(rec_files["imu"], None, pipeline.TrackConfig())
    assert loaded.gyro_bias_at_rest and loaded.calibration_summary["gyro_bias_at_rest"] is True
    opts = tracking.solver_options(
        pipeline.TrackConfig(), loaded.kind, loaded.gyro_timing, loaded.gyro_bias_at_rest
    )
    assert opts.bias_prior_rad_s == trajectory.SolverOptions().bias_prior_rad_s


def test_a_csv_logs_gyro_bias_is_found_in_full_at_its_rest(tmp_path, monkeypatch):
    """A CSV log whose gyro carries 0.03 rad/s, with 3 s at rest: the bias state is the whole bias, its prior as
    wide as a turn-on bias (the calibrated preset), so the rest measures it; the narrow prior of a correction to a
    measured bias held it a tenth short (synthetic, seed 5: GN heading-aligned 1.71 deg)."""
    from orientrack import presets

    rec = synth.make_recording(synth.SynthConfig(static_s=3.0, seed=5, cam_rate_hz=1.0, cam_size=(32, 24)))
    files = pipeline.write_synthetic_files(rec, tmp_path)
    cal = replace(
        calibration.calibrate_datasheet(rec.raw), gyro_bias_counts=np.array(rec.config.gyro_bias_counts)
    )
    imu = calibration.apply_calibration(rec.raw, cal)
    log = tmp_path / "biased.csv"
    log.write_text(io.format_imu_csv(ImuSamples(imu.t_s, imu.omega_body_rad_s + 0.03, imu.acc_body_g)))
    out = pipeline.track(log, files["vicon"])
    assert out.metrics["gn"]["rms_heading_aligned_deg"] < 0.8
    narrow = {k: v for k, v in presets.SOLVER_PRESETS["calibrated"].items() if k != "bias_prior_rad_s"}
    monkeypatch.setitem(presets.SOLVER_PRESETS, "calibrated", narrow)
    assert pipeline.track(log, files["vicon"]).metrics["gn"]["rms_heading_aligned_deg"] > 1.2


def test_a_px4_log_in_frd_axes_scores_against_its_ned_attitude_as_the_same_log_in_orientracks_axes(tmp_path):
    """A PX4-style log: sensor_combined in the body's forward-right-down axes (µs stamps, m/s^2), and the
    attitude in a north-east-down world (vehicle_attitude's q[0]-q[3]). The reference is turned to the z-up world;
    the estimate is of the FRD body: the same scores as the same log in orientrack's axes with a z-up reference."""
    import warnings

    from orientrack.conventions import G_M_S2

    rec = synth.make_recording(synth.SynthConfig(duration_s=20.0, cam_rate_hz=1.0, cam_size=(32, 24), seed=4))
    cal = replace(
        calibration.calibrate_datasheet(rec.raw), gyro_bias_counts=np.array(rec.config.gyro_bias_counts)
    )
    imu = calibration.apply_calibration(rec.raw, cal)
    D = np.diag([1.0, -1.0, -1.0])  # body x-forward/y-left/z-up -> FRD, and world z-up -> NED (about x)
    ours, truth_csv = tmp_path / "imu.csv", tmp_path / "truth.csv"
    ours.write_text(io.format_imu_csv(ImuSamples(imu.t_s, imu.omega_body_rad_s, imu.acc_body_g)))
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    truth_csv.write_text(io.format_trajectory_csv(rec.truth.t_s, q_truth))
    t_us = np.round(imu.t_s * 1e6).astype(np.int64)
    g, a = imu.omega_body_rad_s @ D, imu.acc_body_g @ D * G_M_S2
    px4 = tmp_path / "log_sensor_combined_0.csv"
    rows = [
        ",".join([str(t), *map(repr, [*g[k].tolist(), *a[k].tolist()])]) for k, t in enumerate(t_us.tolist())
    ]
    px4.write_text(
        "timestamp,gyro_rad[0],gyro_rad[1],gyro_rad[2],accelerometer_m_s2[0],accelerometer_m_s2[1],"
        "accelerometer_m_s2[2]\n" + "\n".join(rows) + "\n"
    )
    q_ned = quat.from_matrix(D @ rec.truth.R_world_body @ D)  # R_ned_frd
    att = tmp_path / "log_vehicle_attitude_0.csv"
    att.write_text(
        "timestamp,q[0],q[1],q[2],q[3]\n"
        + "\n".join(
            f"{int(round(t * 1e6))},{float(w)!r},{float(x)!r},{float(y)!r},{float(z)!r}"
            for t, (w, x, y, z) in zip(rec.truth.t_s, q_ned, strict=True)
        )
        + "\n"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a_out = pipeline.track(ours, truth_csv).metrics["gn"]
        b_out = pipeline.track(px4, att).metrics["gn"]
    for key in ("rms_heading_aligned_deg", "tilt_rms_deg"):
        assert b_out[key] == pytest.approx(a_out[key], abs=0.05), key
    assert a_out["tilt_rms_deg"] < 2.0


def test_a_preset_fills_only_the_options_the_user_left_at_their_defaults():
    """The input's preset sets its fields where the user's options keep the default; a field the user set keeps
    the user's value (a sweep over a preset field is honoured), and use_preset=False runs the options as given
    with the input's gyro timing. A bias prior the user set is not widened for an unmeasured bias either."""
    from orientrack import presets

    learned = presets.SOLVER_PRESETS["learned"]
    plain = tracking.solver_options(pipeline.TrackConfig(), "learned", "forward")
    assert plain.velocity_prior_m_s == learned["velocity_prior_m_s"]
    assert plain.dropout_acc_noise_g == learned["dropout_acc_noise_g"]
    mine = trajectory.SolverOptions(velocity_prior_m_s=0.3, acc_noise_g=0.05)
    opts = tracking.solver_options(pipeline.TrackConfig(options=mine), "learned", "backward")
    assert opts.velocity_prior_m_s == 0.3 and opts.acc_noise_g == 0.05 and opts.gyro_timing == "backward"
    assert opts.dropout_acc_noise_g == learned["dropout_acc_noise_g"]
    bare = tracking.solver_options(
        pipeline.TrackConfig(options=mine, use_preset=False, cost="original"), "broad", "backward"
    )
    assert bare == replace(mine, gyro_timing="backward", cost="original")
    wide = tracking.solver_options(pipeline.TrackConfig(), "learned", "forward", gyro_bias_at_rest=False)
    assert wide.bias_prior_rad_s == presets.BIAS_PRIOR_UNMEASURED_RAD_S
    tight = trajectory.SolverOptions(bias_prior_rad_s=0.001)
    kept = tracking.solver_options(pipeline.TrackConfig(options=tight), "learned", "forward", False)
    assert kept.bias_prior_rad_s == 0.001
    with pytest.raises(OrientrackError, match="expected a preset in"):
        presets.preset_options(None, "sensor")
    # The cost is in TrackConfig and in the options: the options' holds unless TrackConfig sets another.
    original = trajectory.SolverOptions(cost="original")
    assert (
        tracking.solver_options(pipeline.TrackConfig(options=original), "learned", "forward").cost
        == "original"
    )
    assert (
        tracking.solver_options(pipeline.TrackConfig(cost="original"), "learned", "forward").cost
        == "original"
    )


def test_metrics_record_the_preset_and_the_options_the_solvers_ran_with(tmp_path):
    """metrics.json names the input's preset and every solver option used (a datasheet file: the datasheet
    preset's gyro scale sigma); with use_preset=False the plain defaults, and the preset null."""
    rec = synth.make_recording(synth.SynthConfig(duration_s=6.0, seed=3, cam_rate_hz=1.0, cam_size=(32, 24)))
    files = pipeline.write_synthetic_files(rec, tmp_path)
    out = pipeline.track(files["imu"], files["vicon"])
    assert out.metrics["preset"] == "datasheet"
    assert out.metrics["solver_options"]["gyro_scale_sigma"] == 0.05
    assert set(out.metrics["solver_options"]) == {f.name for f in fields(trajectory.SolverOptions)}
    bare = pipeline.track(files["imu"], files["vicon"], config=pipeline.TrackConfig(use_preset=False))
    assert bare.metrics["preset"] is None
    assert bare.metrics["solver_options"] == asdict(trajectory.SolverOptions())
