"""The command line end to end: main([...]) on synthetic and real files, checking what it writes."""

import csv
import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data

from orientrack import calibration_fit, io, pipeline, quat, synth
from orientrack.cli import main
from orientrack.errors import OrientrackError
from orientrack.pipeline import tracking

TRACK_OUTPUTS = [
    "calibration.json",
    "trajectory.csv",
    "trajectory_gyro.csv",
    "metrics.json",
    "rpy.png",
    "error.png",
    "cost.png",
]


@pytest.fixture(scope="module")
def synthetic_files(tmp_path_factory):
    rec = synth.make_recording(
        synth.SynthConfig(duration_s=16.0, cam_rate_hz=5.0, dropouts=((9.0, 1.2),), cam_size=(96, 72), seed=5)
    )
    return rec, pipeline.write_synthetic_files(rec, tmp_path_factory.mktemp("synth"))


def _track_argv(files, out, *extra, cam=False):
    """``track`` of the synthetic IMU file against its VICON file (and camera file), writing into ``out``."""
    argv = ["track", str(files["imu"]), "--vicon", str(files["vicon"])]
    if cam:
        argv += ["--cam", str(files["cam"])]
    return [*argv, "--out", str(out), *extra]


def test_track_synthetic_writes_every_output(synthetic_files, tmp_path, capsys):
    rec, files = synthetic_files
    out = tmp_path / "out"
    status = main(_track_argv(files, out, "--pixels-per-rad", "80", "--compare", cam=True))
    assert status == 0, capsys.readouterr().err
    for name in [*TRACK_OUTPUTS, "panorama.png"]:
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    for solver in ("gyro", "pgd", "gn"):
        m = metrics[solver]
        for key in (
            "rms_deg",
            "tilt_rms_deg",
            "rms_heading_aligned_deg",
            "valid_samples",
            "skipped_samples",
            "final_cost",
            "iterations",
            "seconds",
        ):
            assert key in m and m[key] is not None and math.isfinite(m[key]), (solver, key)
    assert len(metrics["gyro_dropouts"]) == 1
    a, b = metrics["gyro_dropouts"][0]
    assert abs(a - 9.0) < 0.3 and abs(b - 10.2) < 0.3
    # The known answer: tilt is recovered through the dropout, heading up to one offset per stretch between
    # dropouts (the heading change inside a dropout is unobservable).
    assert metrics["gn"]["tilt_rms_deg"] < 1.0
    assert metrics["gn"]["rms_segment_aligned_deg"] < 2.0
    assert metrics["gyro"]["tilt_rms_deg"] > 5.0, "integrating through the dropout must visibly hurt"
    traj = io.load_trajectory_csv(out / "trajectory.csv")
    assert traj.q_world_body.shape == (len(rec.raw.t_s), 4)
    np.testing.assert_allclose(np.linalg.norm(traj.q_world_body, axis=1), 1.0, atol=1e-6)
    before = (rec.raw.t_s - rec.raw.t_s[0]) < 9.0
    err = np.degrees(quat.angle_between(traj.q_world_body[before], rec.q_world_body_true[before]))
    assert np.sqrt(np.mean(err**2)) < 2.0, (
        "before the dropout the whole orientation, heading included, is known"
    )
    assert "wrote:" in capsys.readouterr().out


def test_track_no_preset_runs_the_plain_defaults(synthetic_files, tmp_path, capsys):
    """--no-preset: metrics.json records no preset and the plain SolverOptions defaults (the datasheet file's
    preset would set a gyro scale sigma); without it the preset's value is recorded."""
    _, files = synthetic_files
    for label, extra in (("preset", ()), ("bare", ("--no-preset",))):
        assert main(_track_argv(files, tmp_path / label, *extra)) == 0, capsys.readouterr().err
    with_preset = json.loads((tmp_path / "preset" / "metrics.json").read_text())
    bare = json.loads((tmp_path / "bare" / "metrics.json").read_text())
    assert with_preset["preset"] == "datasheet" and with_preset["solver_options"]["gyro_scale_sigma"] == 0.05
    assert bare["preset"] is None and bare["solver_options"]["gyro_scale_sigma"] == 0.0
    assert with_preset["gn"]["rms_deg"] != bare["gn"]["rms_deg"]


def test_a_count_calibration_refuses_another_gyro_timing(tmp_path, capsys):
    """The shipped calibration of ADC counts was fitted pairing each gyro sample with the interval that starts at
    it; --gyro-timing backward with it is refused before any work, as for a rate calibration."""
    imu = require_data("ece276a/trainset/imu/imuRaw3.p")
    argv = [
        "track",
        str(imu),
        "--calibration",
        "ece276a",
        "--gyro-timing",
        "backward",
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(argv) == 2
    assert "pairs each gyro sample with the interval that starts at it" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_outputs_that_cannot_be_made_and_special_files_end_in_one_line(synthetic_files, tmp_path, capsys):
    """An output directory under a file, or one that cannot be created, is refused in one line with status 2 (it
    was an internal error, after the work for report); a FIFO as input is refused, not waited on for ever."""
    import os

    _, files = synthetic_files
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for argv in (
        ["track", str(files["imu"]), "--solver", "gyro", "--out", str(blocker / "sub")],
        ["track", str(files["imu"]), "--solver", "gyro", "--out", str(blocker)],
        ["report", "--data", str(tmp_path), "--out", str(blocker)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("orientrack: error: ") and err.count("\n") == 1 and "internal" not in err, err
    with pytest.raises(OrientrackError, match="cannot create"):
        pipeline.prepare_out_dir(Path("/proc/orientrack_no_such_dir"), False, pipeline.TRACK_FILES)
    # Every command checks its output place before the work: a directory the system will not make is refused at
    # once (it was an internal error, or came after the work), and the probe leaves nothing behind.
    bad = "/proc/orientrack_no_such_dir"
    for argv in (
        ["demo", "--out", bad],
        ["panorama", str(files["cam"]), "--imu", str(files["imu"]), "--out", f"{bad}/p.png"],
        ["calibrate", "--imu", str(files["imu"]), "--vicon", str(files["vicon"]), "--out", f"{bad}/c.json"],
        ["panorama", str(files["cam"]), "--imu", str(files["imu"]), "--out", str(blocker / "p.png")],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and ("cannot create" in err or "is a file" in err), err
    fresh = tmp_path / "fresh" / "sub"
    assert main(["track", str(tmp_path / "missing.p"), "--out", str(fresh)]) == 2
    assert "no such file" in capsys.readouterr().err and not (tmp_path / "fresh").exists()
    fifo = tmp_path / "fifo.p"
    os.mkfifo(fifo)
    assert main(["track", str(fifo), "--out", str(tmp_path / "o")]) == 2
    assert "expected a regular file, got a FIFO" in capsys.readouterr().err


def test_track_refuses_to_overwrite_without_force(synthetic_files, tmp_path, capsys):
    _, files = synthetic_files
    out = tmp_path / "out"
    assert main(["track", str(files["imu"]), "--out", str(out), "--solver", "gyro"]) == 0
    capsys.readouterr()
    assert main(["track", str(files["imu"]), "--out", str(out), "--solver", "gyro"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--force" in err
    assert main(["track", str(files["imu"]), "--out", str(out), "--solver", "gyro", "--force"]) == 0
    # --force removes the earlier run's outputs this run does not write: no stale error plot or panorama beside it.
    full = tmp_path / "full"
    assert main(_track_argv(files, full, "--pixels-per-rad", "40", cam=True)) == 0
    (full / "notes.txt").write_text("mine")
    assert main(["track", str(files["imu"]), "--out", str(full), "--solver", "gyro", "--force"]) == 0
    assert not (full / "error.png").exists() and not (full / "panorama.png").exists()
    assert (full / "metrics.json").exists() and (full / "notes.txt").read_text() == "mine"


def test_track_without_truth_prints_the_solvers_figures_not_empty_scores(synthetic_files, tmp_path, capsys):
    """No --vicon: the table has each solver's original (ECE276A) cost, its own final cost, iterations and
    seconds, says nothing was scored, and has no column of n/a scores; metrics.json has no score keys."""
    _, files = synthetic_files
    out = tmp_path / "out"
    assert main(["track", str(files["imu"]), "--out", str(out), "--compare"]) == 0
    printed = capsys.readouterr().out
    assert "nothing scored" in printed and "n/a" not in printed and "rms_deg" not in printed
    lines = {line.split()[0]: line.split() for line in printed.splitlines() if line.split()}
    metrics = json.loads((out / "metrics.json").read_text())
    for solver in ("gyro", "pgd", "gn"):
        assert float(lines[solver][1]) == pytest.approx(metrics[solver]["final_original_cost"], rel=1e-5)
        assert int(lines[solver][3]) == metrics[solver]["iterations"]
        if solver != "gyro":
            assert float(lines[solver][2]) == pytest.approx(metrics[solver]["final_cost"], rel=1e-5)
        assert "rms_deg" not in metrics[solver]
    # the comparable column: PGD, descending the original cost from the gyro's result, fits the IMU better
    assert lines["gyro"][2] == "-" and float(lines["pgd"][1]) < float(lines["gyro"][1])


def test_track_with_a_truth_on_another_clock_says_to_align_it(synthetic_files, tmp_path, capsys):
    """A reference CSV stamped 1000 s away shares no time with the IMU: the error names the file, both time spans
    and --align-truth; with --align-truth the same files track and score (the offset comes back to 1 ms)."""
    rec, files = synthetic_files
    truth = tmp_path / "mocap.csv"
    truth.write_text(
        io.format_trajectory_csv(rec.truth.t_s + 1000.0, quat.from_matrix(rec.truth.R_world_body))
    )
    argv = ["track", str(files["imu"]), "--truth", str(truth), "--solver", "gyro"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(truth) in err and "pass --align-truth" in err
    assert main([*argv, "--align-truth", "--out", str(tmp_path / "b")]) == 0
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert metrics["clock_offset_s"] == pytest.approx(1000.0, abs=1e-3)


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    bad = tmp_path / "imuRawBad.p"
    bad.write_bytes(pickle.dumps(np.zeros((6, 3)), protocol=4))
    assert main(["track", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "imuRawBad.p" in err and "Traceback" not in err
    assert main(["track", str(tmp_path / "missing.p"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.p" in capsys.readouterr().err


def test_panorama_from_trajectory_csv(synthetic_files, tmp_path, capsys):
    rec, files = synthetic_files
    csv_path = tmp_path / "truth.csv"
    csv_path.write_text(io.format_trajectory_csv(rec.raw.t_s, rec.q_world_body_true))
    png = tmp_path / "pano.png"
    status = main(
        [
            "panorama",
            str(files["cam"]),
            "--trajectory",
            str(csv_path),
            "--out",
            str(png),
            "--projection",
            "equirect",
            "--extent",
            "full",
            "--size",
            "400",
            "200",
            "--method",
            "warp",
            "--blend",
            "feather",
        ]
    )
    assert status == 0, capsys.readouterr().err
    from PIL import Image

    img = np.asarray(Image.open(png))
    assert img.shape == (200, 400, 3)
    assert img.std() > 10
    # The synthetic rig's camera is the default mount: naming it gives the same panorama, another one a different
    # one, and axes that are no camera mount are refused before any work.
    argv = [
        "panorama",
        str(files["cam"]),
        "--trajectory",
        str(csv_path),
        "--extent",
        "full",
        "--size",
        "400",
        "200",
    ]
    for axes, name in (("+x,-y", "same"), ("-z,-y", "other")):
        assert main([*argv, f"--camera-axes={axes}", "--out", str(tmp_path / f"{name}.png")]) == 0
    same = np.asarray(Image.open(tmp_path / "same.png"))
    other = np.asarray(Image.open(tmp_path / "other.png"))
    default = tmp_path / "default.png"
    assert main([*argv, "--out", str(default)]) == 0
    np.testing.assert_array_equal(same, np.asarray(Image.open(default)))
    assert np.abs(other.astype(int) - same.astype(int)).mean() > 5
    capsys.readouterr()
    assert main([*argv, "--camera-axes", "+x,+x", "--out", str(tmp_path / "bad.png")]) == 2
    assert "perpendicular" in capsys.readouterr().err
    assert main([*argv, "--camera-axes", "+x", "--out", str(tmp_path / "bad.png")]) == 2
    assert "FORWARD,RIGHT" in capsys.readouterr().err
    # The multiband blend: sharper than the feather blend where orientations disagree, here (the truth) the same
    # panorama within a few grey levels; with the splat, or a band sigma without it, refused before any work.
    for extra, name in (
        (["--blend", "multiband"], "mb"),
        (["--blend", "multiband", "--band-sigma-px", "3"], "mb3"),
    ):
        assert main([*argv, *extra, "--out", str(tmp_path / f"{name}.png")]) == 0, capsys.readouterr().err
    mb, mb3 = (np.asarray(Image.open(tmp_path / f"{name}.png")).astype(int) for name in ("mb", "mb3"))
    assert 0 < np.abs(mb - same).mean() < 3 and 0 < np.abs(mb3 - mb).mean() < 3
    capsys.readouterr()
    for extra, message in (
        (["--blend", "multiband", "--method", "splat"], "expected --method warp for --blend multiband"),
        (["--band-sigma-px", "2"], "with --blend multiband only"),
        (["--blend", "multiband", "--band-sigma-px", "0"], "expected --band-sigma-px > 0"),
    ):
        assert main([*argv, *extra, "--out", str(tmp_path / "bad.png")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "bad.png").exists()


def test_demo_runs_everything(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--duration-s", "12"]) == 0, capsys.readouterr().err
    for name in [*TRACK_OUTPUTS, "panorama.png"]:
        assert (out / name).exists(), name
    printed = capsys.readouterr().out
    assert str(out / "metrics.json") in printed


def test_demo_refine_recovers_the_heading(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--duration-s", "8", "--refine"]) == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert (out / "trajectory_refined.csv").exists() and metrics["panorama"]["refined"] is True
    # The lock-up costs GN its heading; the frames give it back.
    assert metrics["gn"]["rms_heading_aligned_deg"] > 5.0
    assert metrics["refined"]["rms_heading_aligned_deg"] < 1.0
    assert "refine" in capsys.readouterr().out


def test_track_real_set_with_nan_truth(data_dir, tmp_path, capsys):
    """Set 6 has 129 all-NaN VICON frames: every metric is still finite and the skipped frames are counted."""
    root = data_dir / "ece276a" / "trainset"
    out = tmp_path / "set6"
    status = main(
        [
            "track",
            str(root / "imu" / "imuRaw6.p"),
            "--vicon",
            str(root / "vicon" / "viconRot6.p"),
            "--out",
            str(out),
        ]
    )
    assert status == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    for solver in ("gyro", "gn"):
        assert math.isfinite(metrics[solver]["rms_deg"])
        assert metrics[solver]["skipped_samples"] > 0
    assert metrics["gn"]["tilt_rms_deg"] < 5.0


def test_track_broad_trial(data_dir, tmp_path, capsys):
    trial = data_dir / "broad" / "data_mat" / "01_undisturbed_slow_rotation_A.mat"
    out = tmp_path / "broad"
    assert main(["track", str(trial), "--out", str(out)]) == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    calib = json.loads((out / "calibration.json").read_text())
    assert "skipped" in calib["stage"]
    assert metrics["gn"]["rms_heading_aligned_deg"] < 5.0
    assert metrics["gn"]["valid_samples"] < metrics["samples"]  # scored on the movement mask only
    check = metrics["truth_check"]
    assert check["windows"] > 100 and check["median_disagreement_deg"] < 1.0
    assert check["flagged"] == []  # with the solvers' backward gyro timing


def test_track_reports_where_the_truth_turns_without_the_gyro(data_dir, tmp_path, capsys):
    """ECE276A set 5 with the shipped calibration: VICON turns as the rig is picked up (3.6-4.2 s) while the gyro
    rests; metrics.json flags that window and a note says so. The datasheet run skips the check."""
    root = data_dir / "ece276a" / "trainset"
    args = ["track", str(root / "imu" / "imuRaw5.p"), "--vicon", str(root / "vicon" / "viconRot5.p")]
    out = tmp_path / "set5"
    assert main([*args, "--calibration", "ece276a", "--solver", "gyro", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    flagged = metrics["truth_check"]["flagged"]
    assert any(3.5 < start < 3.8 and disagreement > 1.2 for start, _, disagreement in flagged), flagged
    assert all(end - start == pytest.approx(0.5, abs=0.03) for start, end, _ in flagged)
    assert any("truth_check" in note for note in metrics["notes"])
    assert main([*args, "--solver", "gyro", "--out", str(tmp_path / "ds")]) == 0
    assert "skipped" in json.loads((tmp_path / "ds" / "metrics.json").read_text())["truth_check"]


def test_track_refine_recovers_heading_lost_in_a_dropout(tmp_path, capsys):
    """The frames see the heading that the locked gyro missed: --refine brings the whole trajectory back."""
    rec = synth.make_recording(
        synth.SynthConfig(
            duration_s=12.0, cam_rate_hz=4.0, dropouts=((7.0, 1.2),), cam_size=(160, 120), seed=7
        )
    )
    files = pipeline.write_synthetic_files(rec, tmp_path / "data")
    out = tmp_path / "out"
    status = main(_track_argv(files, out, "--refine", "--pixels-per-rad", "100", cam=True))
    assert status == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["gn"]["rms_heading_aligned_deg"] > 10.0, "the dropout loses heading without the frames"
    assert metrics["refined"]["rms_heading_aligned_deg"] < 2.0
    assert metrics["refined"]["pairs_used"] > 20
    refined = io.load_trajectory_csv(out / "trajectory_refined.csv")
    err = np.degrees(quat.angle_between(refined.q_world_body, rec.q_world_body_true))
    assert np.sqrt(np.mean(err**2)) < 2.0
    # The same camera on a clock of its own (times from 0) and --time-offset-s: the frames meet the same IMU
    # orientations, so the refinement is the same.
    frames = io.load_camera(files["cam"])
    offset = float(frames.t_s[0])
    cam = tmp_path / "cam_from_zero.p"
    io.save_camera_pickle(cam, frames.images, frames.t_s - offset)
    shifted = tmp_path / "shifted"
    argv = ["track", str(files["imu"]), "--vicon", str(files["vicon"]), "--cam", str(cam), "--refine"]
    argv += ["--pixels-per-rad", "100", "--time-offset-s", repr(offset), "--out", str(shifted)]
    assert main(argv) == 0, capsys.readouterr().err
    again = io.load_trajectory_csv(shifted / "trajectory_refined.csv")
    assert np.degrees(quat.angle_between(again.q_world_body, refined.q_world_body)).max() < 1e-6
    # Frames after the IMU's last sample (here the first dozen images again, stamped after it) are left out of
    # the refinement, not paired with the last orientation held: the same refined trajectory, and counted.
    tail_t = rec.raw.t_s[-1] + 1.0 + np.arange(12) / 4.0
    extended = tmp_path / "cam_extended.p"
    io.save_camera_pickle(
        extended, np.concatenate([frames.images, frames.images[:12]]), np.concatenate([frames.t_s, tail_t])
    )
    longer = tmp_path / "longer"
    argv = ["track", str(files["imu"]), "--vicon", str(files["vicon"]), "--cam", str(extended), "--refine"]
    assert main([*argv, "--pixels-per-rad", "100", "--out", str(longer)]) == 0, capsys.readouterr().err
    again = io.load_trajectory_csv(longer / "trajectory_refined.csv")
    assert np.degrees(quat.angle_between(again.q_world_body, refined.q_world_body)).max() < 1e-6
    longer_metrics = json.loads((longer / "metrics.json").read_text())
    assert longer_metrics["refined"]["frames_outside_trajectory"] == 12
    pano = longer_metrics["panorama"]
    assert pano["frames"] == len(frames.t_s) + 12 and pano["frames_stitched"] == len(frames.t_s)


def test_refine_progress_reaches_the_progress_bar_as_stage_done_total(capsys):
    """refine reports (stage, fraction); track's bar takes (stage, done, total): the adapter must not pass a stage
    name where a count goes (it did: `track --refine` with stderr on a terminal stopped with a TypeError)."""
    from orientrack.cli import ProgressBar

    assert tracking._stage_progress(None) is None
    bar = ProgressBar(enabled=True)
    report = tracking._stage_progress(bar)
    assert report is not None
    report("features", 0.5)
    report("adjust", 1.0)
    bar.close()
    err = capsys.readouterr().err
    assert "refine features" in err and "50/100" in err
    assert "refine adjust" in err and "100/100" in err


def test_track_with_learned_calibration_slerps_the_truth_as_the_offset_was_fitted(
    synthetic_files, tmp_path, capsys
):
    """The learned clock offset lives on a continuous time axis, so scores under it slerp the truth at t + offset
    (the closest frame in the past would add up to a frame of lag); datasheet runs keep the past frame."""
    from orientrack import calibration_fit, evaluate

    rec, files = synthetic_files
    learned = calibration_fit.fit_calibration([(rec.raw, rec.truth)])
    cal_path = tmp_path / "cal.json"
    calibration_fit.save_calibration(cal_path, learned)
    out = tmp_path / "out"
    assert main(_track_argv(files, out, "--calibration", str(cal_path))) == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["truth_lookup"] == "slerp"
    assert metrics["truth_check"]["windows"] > 10 and metrics["truth_check"]["flagged"] == []
    traj = io.load_trajectory_csv(out / "trajectory.csv")
    truth = calibration_fit.truth_for_scoring(rec.truth, learned)
    kwargs = dict(clock_offset_s=metrics["clock_offset_s"], R_body_truth=learned.R_body_vicon)
    slerped = evaluate.score_trajectory(traj.t_s, traj.q_world_body, truth, interpolate=True, **kwargs)
    past = evaluate.score_trajectory(traj.t_s, traj.q_world_body, truth, interpolate=False, **kwargs)
    # trajectory.csv holds 9 digits: the scores agree to about 1e-7.
    assert metrics["gn"]["tilt_rms_deg"] == pytest.approx(slerped.tilt_rms_deg, rel=1e-5)
    assert metrics["gn"]["rms_deg"] == pytest.approx(slerped.rms_deg, rel=1e-5)
    assert abs(metrics["gn"]["rms_deg"] - past.rms_deg) > 1e-3, "the two lookups differ on this recording"
    datasheet = tmp_path / "ds"
    assert main(_track_argv(files, datasheet, "--solver", "gyro")) == 0
    assert json.loads((datasheet / "metrics.json").read_text())["truth_lookup"] == "past"


def _ece_subset(tmp_path, sets):
    """A data directory holding only the given ECE276A train sets (symlinks into the shared data)."""
    src = require_data("ece276a/trainset")
    root = tmp_path / "data" / "ece276a" / "trainset"
    for kind, stem in (("imu", "imuRaw"), ("vicon", "viconRot")):
        (root / kind).mkdir(parents=True)
        for n in sets:
            (root / kind / f"{stem}{n}.p").symlink_to(src / kind / f"{stem}{n}.p")
    return tmp_path / "data"


def test_report_reproduces_table_ii_for_a_set(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", "--data", str(_ece_subset(tmp_path, [9])), "--out", str(out)]) == 0, (
        capsys.readouterr().err
    )
    printed = capsys.readouterr().out
    rows = list(csv.DictReader((out / "table2.csv").open()))
    assert [r["set"] for r in rows] == ["9"]
    # README's Table II, set 9: gyro-only 6.98, PGD 5.82, GN 5.17 deg; GN's tilt 0.79 deg.
    for key, deg in [
        ("gyro_rms_deg", 6.98),
        ("pgd_rms_deg", 5.82),
        ("gn_rms_deg", 5.17),
        ("gn_tilt_rms_deg", 0.79),
    ]:
        assert float(rows[0][key]) == pytest.approx(deg, abs=0.006), key
    assert (out / "table2.md").read_text() in printed and "| 9 |" in printed


def test_calibrate_fits_sets_and_refuses_bad_arguments(tmp_path, capsys):
    root = require_data("ece276a/trainset")
    out = tmp_path / "cal.json"
    argv = ["calibrate"]
    for n in (3, 4, 6):
        argv += [
            "--imu",
            str(root / "imu" / f"imuRaw{n}.p"),
            "--vicon",
            str(root / "vicon" / f"viconRot{n}.p"),
        ]
    argv += ["--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    learned = calibration_fit.load_calibration(out)
    # The issue's quick fit on sets 3-7: gyro scales about 0.915, 0.943 and 1.03 of the datasheet.
    assert learned.gyro_scale_ratio == pytest.approx([0.915, 0.943, 1.03], abs=0.015)
    assert f"wrote {out}" in printed
    assert main(argv) == 2 and "pass --force" in capsys.readouterr().err  # no silent overwrite
    assert main([*argv, "--force"]) == 0
    mismatched = ["calibrate", "--imu", argv[2], "--vicon", argv[4], "--vicon", argv[8], "--out", str(out)]
    assert main(mismatched) == 2
    assert "expected one --vicon per --imu, got 1 --imu and 2 --vicon" in capsys.readouterr().err
    # The same VICON frames as reference CSVs (t_s,qw,qx,qy,qz), as --truth takes them: the same fit.
    as_csv = list(argv[:-2])
    for k, n in enumerate((3, 4, 6)):
        vicon = io.load_vicon(root / "vicon" / f"viconRot{n}.p")
        ok = np.isfinite(vicon.R_world_body).all(axis=(1, 2))
        ref = tmp_path / f"vicon{n}.csv"
        ref.write_text(io.format_trajectory_csv(vicon.t_s[ok], quat.from_matrix(vicon.R_world_body[ok])))
        as_csv[4 + 4 * k] = str(ref)
    assert main([*as_csv, "--out", str(tmp_path / "csv.json")]) == 0, capsys.readouterr().err
    from_csv = calibration_fit.load_calibration(tmp_path / "csv.json")
    assert from_csv.gyro_scale_ratio == pytest.approx(learned.gyro_scale_ratio, abs=2e-3)
    assert from_csv.clock_offset_s == pytest.approx(learned.clock_offset_s, abs=2e-3)


def test_bench_and_pano_bench_quick_write_their_tables(data_dir, tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--data", str(data_dir), "--out", str(out), "--quick"]) == 0, (
        capsys.readouterr().err
    )
    printed = capsys.readouterr().out
    rows = list(csv.DictReader((out / "bench.csv").open()))
    assert {r["method"] for r in rows} == {"gn", "offline_vqf"} and {r["dataset"] for r in rows} == {
        "ece276a",
        "broad",
    }
    assert all(math.isfinite(float(r["rms_heading_aligned_deg"])) for r in rows)
    assert "### ece276a" in printed and f"wrote results to {out}" in printed
    pano = tmp_path / "pano"
    assert main(["pano-bench", "--data", str(data_dir), "--out", str(pano), "--quick"]) == 0, (
        capsys.readouterr().err
    )
    table = {
        (r["source"], r["method"]): float(r["psnr_db"])
        for r in csv.DictReader((pano / "pano_bench.csv").open())
    }
    assert table[("vicon", "warp+feather")] > table[("vicon", "splat+overwrite")]  # the warp beats the splat
    assert any(p.suffix == ".png" for p in pano.iterdir())


def test_panorama_from_the_imu_matches_the_truth_panorama(synthetic_files, tmp_path, capsys):
    # panorama CAM --imu IMU runs the tracker first; on this synthetic recording (a 1.2 s lock-up, the frames after it
    # a heading off) it still gives a panorama of the same size and much of the same content as the truth's.
    from PIL import Image

    rec, files = synthetic_files
    common = ["--projection", "equirect", "--extent", "full", "--size", "400", "200", "--method", "warp"]
    csv_path = tmp_path / "truth.csv"
    csv_path.write_text(io.format_trajectory_csv(rec.raw.t_s, rec.q_world_body_true))
    truth_png, imu_png = tmp_path / "truth.png", tmp_path / "imu.png"
    assert (
        main(["panorama", str(files["cam"]), "--trajectory", str(csv_path), "--out", str(truth_png), *common])
        == 0
    )
    assert (
        main(["panorama", str(files["cam"]), "--imu", str(files["imu"]), "--out", str(imu_png), *common]) == 0
    ), capsys.readouterr().err
    a = np.asarray(Image.open(truth_png)).astype(float)
    b = np.asarray(Image.open(imu_png)).astype(float)
    assert a.shape == b.shape == (200, 400, 3)
    seen_a, seen_b = a.sum(axis=2) > 0, b.sum(axis=2) > 0
    assert (seen_a & seen_b).sum() > 0.5 * seen_a.sum()
    assert (
        main(["panorama", str(files["cam"]), "--imu", str(files["imu"]), "--out", str(imu_png), *common]) == 2
    )
    assert "pass --force" in capsys.readouterr().err


def test_panorama_from_the_imu_takes_a_calibration(synthetic_files, tmp_path, capsys):
    """panorama --imu --calibration tracks with that calibration: its panorama is the one stitched from track
    --calibration's trajectory.csv (to the CSV's rounding), and far from the datasheet's; with --trajectory the
    flag is refused."""
    from PIL import Image

    _, files = synthetic_files
    common = ["--projection", "equirect", "--extent", "full", "--size", "400", "200", "--method", "warp"]
    assert main([*_track_argv(files, tmp_path / "t", "--calibration", "ece276a")]) == 0
    pngs = {k: tmp_path / f"{k}.png" for k in ("via_csv", "calibrated", "datasheet")}
    traj = str(tmp_path / "t" / "trajectory.csv")
    runs = {
        "via_csv": ["--trajectory", traj],
        "calibrated": ["--imu", str(files["imu"]), "--calibration", "ece276a"],
        "datasheet": ["--imu", str(files["imu"])],
    }
    for key, extra in runs.items():
        assert main(["panorama", str(files["cam"]), *extra, "--out", str(pngs[key]), *common]) == 0
    img = {k: np.asarray(Image.open(p)).astype(float) for k, p in pngs.items()}
    near = np.abs(img["calibrated"] - img["via_csv"]).mean()
    far = np.abs(img["datasheet"] - img["via_csv"]).mean()
    assert far > 1.0 and near < 0.05 * far
    capsys.readouterr()
    argv = ["panorama", str(files["cam"]), "--trajectory", traj, "--calibration", "ece276a"]
    assert main([*argv, "--out", str(tmp_path / "x.png"), *common]) == 2
    assert "expected --calibration with --imu only" in capsys.readouterr().err


def test_panorama_from_the_imu_takes_the_gyro_timing(synthetic_files, tmp_path, capsys):
    """panorama --imu --gyro-timing backward tracks as track --gyro-timing backward does (the panorama of its
    trajectory.csv, to the CSV's rounding), not as the default forward; with --trajectory the flag is refused."""
    from PIL import Image

    _, files = synthetic_files
    common = ["--projection", "equirect", "--extent", "full", "--size", "400", "200", "--method", "warp"]
    assert main([*_track_argv(files, tmp_path / "t", "--gyro-timing", "backward")]) == 0
    traj = str(tmp_path / "t" / "trajectory.csv")
    runs = {
        "via_csv": ["--trajectory", traj],
        "backward": ["--imu", str(files["imu"]), "--gyro-timing", "backward"],
        "forward": ["--imu", str(files["imu"])],
    }
    pngs = {k: tmp_path / f"{k}.png" for k in runs}
    for key, extra in runs.items():
        assert main(["panorama", str(files["cam"]), *extra, "--out", str(pngs[key]), *common]) == 0
    img = {k: np.asarray(Image.open(p)).astype(float) for k, p in pngs.items()}
    near = np.abs(img["backward"] - img["via_csv"]).mean()
    other = np.abs(img["forward"] - img["via_csv"]).mean()
    assert other > 0.5 and near < 0.05 * other  # measured: 0.0 and 1.66 (mean absolute difference, 8-bit)
    capsys.readouterr()
    argv = ["panorama", str(files["cam"]), "--trajectory", traj, "--gyro-timing", "backward"]
    assert main([*argv, "--out", str(tmp_path / "x.png"), *common]) == 2
    assert "expected --gyro-timing with --imu only" in capsys.readouterr().err
    argv = ["panorama", str(files["cam"]), "--trajectory", traj, "--solver", "pgd"]
    assert main([*argv, "--out", str(tmp_path / "x.png"), *common]) == 2
    assert "expected --solver with --imu only" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--max-iterations", "0", "expected --max-iterations >= 1, got 0"),
        ("--step-size", "-1", "expected --step-size > 0, got -1.0"),
        ("--step-size", "nan", "expected --step-size > 0, got nan"),
        ("--pixels-per-rad", "0", "expected --pixels-per-rad > 0, got 0.0"),
        ("--max-static-s", "0", "expected --max-static-s > 0, got 0.0"),
        ("--time-offset-s", "inf", "expected --time-offset-s a finite number of seconds or auto, got inf"),
        ("--distortion-model", "fisheye", "expected --distortion K1 ... with --distortion-model fisheye"),
        ("--fov-deg", "90 70 --intrinsics 100 100 80 60", "expected --fov-deg or --intrinsics"),
        ("--cam-every", "3", "expected --cam with --cam-every"),
        ("--time-offset-s", "auto", "expected --cam with --time-offset-s"),
        ("--fov-deg", "50 40", "expected --cam with --fov-deg"),
    ],
)
def test_track_refuses_bad_numbers(synthetic_files, tmp_path, capsys, flag, value, message):
    _, files = synthetic_files
    assert main(_track_argv(files, tmp_path / "o", flag, *value.split())) == 2
    err = capsys.readouterr().err
    assert err.startswith("orientrack: error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_track_refine_without_a_camera_is_refused(synthetic_files, tmp_path, capsys):
    """--refine registers the camera frames: without --cam it would do nothing, so it is refused."""
    _, files = synthetic_files
    assert main(_track_argv(files, tmp_path / "o", "--refine")) == 2
    assert "expected --cam with --refine" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_interrupts_and_internal_errors_end_in_one_line(monkeypatch, tmp_path, capsys):
    from orientrack import cli

    def interrupted(args, bar):  # noqa: ANN001, ANN202
        raise KeyboardInterrupt

    def broken(args, bar):  # noqa: ANN001, ANN202
        raise ZeroDivisionError("division by zero")

    monkeypatch.setitem(cli.COMMANDS, "demo", interrupted)
    assert main(["demo", "--out", str(tmp_path / "d")]) == 130
    assert capsys.readouterr().err == "orientrack: interrupted; no partial output was left behind\n"
    monkeypatch.setitem(cli.COMMANDS, "demo", broken)
    monkeypatch.delenv("ORIENTRACK_DEBUG", raising=False)
    assert main(["demo", "--out", str(tmp_path / "d")]) == 1
    err = capsys.readouterr().err
    assert (
        err.startswith("orientrack: internal error: ZeroDivisionError: division by zero")
        and err.count("\n") == 1
    )
    monkeypatch.setenv("ORIENTRACK_DEBUG", "1")
    with pytest.raises(ZeroDivisionError):  # asked for the traceback: it propagates
        main(["demo", "--out", str(tmp_path / "d")])


def test_refine_says_so_when_no_frame_pair_matches(synthetic_files, tmp_path, capsys):
    """Flat grey frames have no features: --refine cannot register any pair, and panorama and track say that
    the rotations are the IMU's, unrefined (it used to pass in silence)."""
    rec, files = synthetic_files
    cam = io.load_camera(files["cam"])
    flat = tmp_path / "flat.p"
    io.save_camera_pickle(flat, np.full_like(cam.images, 128), cam.t_s)
    argv = ["panorama", str(flat), "--imu", str(files["imu"]), "--size", "200", "100", "--refine"]
    assert main([*argv, "--out", str(tmp_path / "p.png")]) == 0, capsys.readouterr().err
    assert "note: refine: no pair of frames matched" in capsys.readouterr().out
    out = tmp_path / "t"
    assert main(["track", str(files["imu"]), "--cam", str(flat), "--refine", "--out", str(out)]) == 0
    assert "refine: no pair of frames matched" in capsys.readouterr().out
    assert json.loads((out / "metrics.json").read_text())["refined"]["pairs_used"] == 0


def test_panorama_refine_registers_the_frames(synthetic_files, tmp_path, capsys):
    # After the lock-up the IMU's heading is off, so the frames after it land in the wrong place; --refine aligns
    # the frames by their content, and the panorama covers what the ground truth's covers.
    from PIL import Image

    rec, files = synthetic_files
    common = ["--projection", "equirect", "--extent", "full", "--size", "400", "200", "--method", "warp"]
    csv_path = tmp_path / "truth.csv"
    csv_path.write_text(io.format_trajectory_csv(rec.raw.t_s, rec.q_world_body_true))
    pngs = {k: tmp_path / f"{k}.png" for k in ("truth", "imu", "refined")}
    assert (
        main(
            [
                "panorama",
                str(files["cam"]),
                "--trajectory",
                str(csv_path),
                "--out",
                str(pngs["truth"]),
                *common,
            ]
        )
        == 0
    )
    assert (
        main(["panorama", str(files["cam"]), "--imu", str(files["imu"]), "--out", str(pngs["imu"]), *common])
        == 0
    )
    argv = ["panorama", str(files["cam"]), "--imu", str(files["imu"]), "--out", str(pngs["refined"]), *common]
    assert main([*argv, "--refine"]) == 0, capsys.readouterr().err
    seen = {k: np.asarray(Image.open(p)).sum(axis=2) > 0 for k, p in pngs.items()}

    def iou(k: str) -> float:  # overlap of the panorama's footprint with the ground truth's
        return float((seen[k] & seen["truth"]).sum() / (seen[k] | seen["truth"]).sum())

    assert iou("imu") < 0.85 and iou("refined") > 0.95, (iou("imu"), iou("refined"))  # measured 0.76 and 0.97


def _calibrated_csv_files(rec, folder):
    """The synthetic recording as a calibrated IMU CSV (datasheet counts -> rad/s, g) and a truth CSV."""
    from orientrack import calibration

    imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
    imu_csv, truth_csv = folder / "imu.csv", folder / "truth.csv"
    imu_csv.write_text(io.format_imu_csv(imu))
    truth_csv.write_text(io.format_trajectory_csv(rec.truth.t_s, quat.from_matrix(rec.truth.R_world_body)))
    return imu, imu_csv, truth_csv


def _split_csv(imu, folder, stem):
    """A log as a logger writing each sensor to its own file does: the gyro's file, and the accelerometer's at half
    the rate and 2 ms late (its own clock's samples, interpolated)."""
    gyro_csv, acc_csv = folder / f"gyro{stem}.csv", folder / f"acc{stem}.csv"
    gyro_csv.write_text("t_s,gx_rad_s,gy_rad_s,gz_rad_s\n" + "\n".join(
        ",".join(map(repr, row)) for row in np.column_stack([imu.t_s, imu.omega_body_rad_s]).tolist()
    ))  # fmt: skip
    t_a = imu.t_s[::2] + 0.002
    acc = np.column_stack([np.interp(t_a, imu.t_s, imu.acc_body_g[:, k]) for k in range(3)])
    acc_csv.write_text("t_s,ax_g,ay_g,az_g\n" + "\n".join(
        ",".join(map(repr, row)) for row in np.column_stack([t_a, acc]).tolist()
    ))  # fmt: skip
    return gyro_csv, acc_csv


def test_track_calibrated_csv_against_a_truth_csv(synthetic_files, tmp_path, capsys):
    """A log in physical units from any IMU, and its motion capture, as CSV: the lock-up is found in the
    calibrated rates, the truth is slerped at the IMU times, and GN recovers tilt and the segment-aligned
    heading as it does from the counts."""
    rec, _ = synthetic_files
    imu, imu_csv, truth_csv = _calibrated_csv_files(rec, tmp_path)
    out = tmp_path / "out"
    assert main(["track", str(imu_csv), "--truth", str(truth_csv), "--out", str(out)]) == 0, (
        capsys.readouterr()
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["calibration"] == "none: the input is in rad/s and g"
    assert json.loads((out / "calibration.json").read_text())["stage"].startswith("skipped: a CSV log")
    ((start, end),) = metrics["gyro_dropouts"]
    s, e = rec.dropout_intervals[0]
    t_rel = imu.t_s - imu.t_s[0]
    assert abs(start - t_rel[s]) < 0.05 and abs(end - t_rel[e]) < 0.05
    assert metrics["truth_lookup"] == "slerp"
    gn = metrics["gn"]
    assert gn["tilt_rms_deg"] < 0.6 and gn["rms_segment_aligned_deg"] < 0.8
    assert metrics["gyro"]["tilt_rms_deg"] > 3 * gn["tilt_rms_deg"]
    # A learned calibration maps ADC counts: with a CSV log it is refused, not ignored.
    status = main(["track", str(imu_csv), "--calibration", "ece276a", "--out", str(tmp_path / "o2")])
    assert status == 2 and "expected a rate calibration" in capsys.readouterr().err
    # The same log as a gyro file and an accelerometer file (every other accelerometer sample, 2 ms late: its own
    # clock's samples), with --acc-csv: the same estimate to within the interpolation.
    gyro_csv, acc_csv = _split_csv(imu, tmp_path, "")
    two = tmp_path / "two"
    argv = ["track", str(gyro_csv), "--acc-csv", str(acc_csv), "--truth", str(truth_csv), "--out", str(two)]
    assert main(argv) == 0, capsys.readouterr().err
    both = json.loads((two / "metrics.json").read_text())["gn"]
    assert both["tilt_rms_deg"] == pytest.approx(gn["tilt_rms_deg"], abs=0.05)
    assert both["rms_segment_aligned_deg"] == pytest.approx(gn["rms_segment_aligned_deg"], abs=0.05)
    status = main(
        ["track", str(synthetic_files[1]["imu"]), "--acc-csv", str(acc_csv), "--out", str(tmp_path / "o3")]
    )
    assert status == 2 and "expected a CSV log's gyro file with --acc-csv" in capsys.readouterr().err


def test_track_csv_estimate_does_not_depend_on_the_body_axes(tmp_path, capsys):
    """The same log given in axes with x up (rates, specific forces and truth rotated alike): the same scores,
    since the estimate is of whatever frame the log is in."""
    from orientrack import calibration, so3
    from orientrack.data import ImuSamples

    rec = synth.make_recording(synth.SynthConfig(duration_s=12.0, cam_rate_hz=0.0, seed=5))
    imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
    scores = {}
    for label, R_body_sensor in (
        ("body", np.eye(3)),
        ("x_up", so3.from_rpy(np.array([0.0, -np.pi / 2, 0.3]))),
    ):
        sensor = ImuSamples(imu.t_s, imu.omega_body_rad_s @ R_body_sensor, imu.acc_body_g @ R_body_sensor)
        (tmp_path / f"{label}.csv").write_text(io.format_imu_csv(sensor))
        q_world_sensor = quat.from_matrix(rec.truth.R_world_body @ R_body_sensor)
        (tmp_path / f"{label}_truth.csv").write_text(io.format_trajectory_csv(rec.truth.t_s, q_world_sensor))
        argv = ["track", str(tmp_path / f"{label}.csv"), "--truth", str(tmp_path / f"{label}_truth.csv")]
        assert main([*argv, "--out", str(tmp_path / label)]) == 0, capsys.readouterr().err
        scores[label] = json.loads((tmp_path / label / "metrics.json").read_text())["gn"]
    assert abs(sensor.acc_body_g[0, 0] - 1.0) < 0.05  # the second log's x axis points up at the start
    for key in ("tilt_rms_deg", "rms_heading_aligned_deg"):
        assert scores["body"][key] < 0.5
        assert scores["x_up"][key] == pytest.approx(scores["body"][key], abs=0.02)


def test_track_peers_run_on_the_same_samples_and_are_scored(synthetic_files, tmp_path, capsys):
    """--peers: every installed peer filter on the calibrated samples, scored as our solvers are, in
    metrics.json and in a second table; an unknown name is refused."""
    from orientrack import peers

    rec, files = synthetic_files
    out = tmp_path / "out"
    assert main([*_track_argv(files, out), "--peers"]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    installed = [p for p in peers.PEERS if peers.peer_available(p)]
    assert list(metrics["peers"]) == installed and "offline_vqf" in installed  # the test extra has them all
    for name, m in metrics["peers"].items():
        assert m["gyro_timing"] == "forward" and m["seconds"] > 0
        assert m["valid_samples"] == metrics["gn"]["valid_samples"]
        # With the accelerometer every peer's tilt beats the gyro alone, through the lock-up (5-10° vs 11.6°).
        assert 0 < m["tilt_rms_deg"] < metrics["gyro"]["tilt_rms_deg"]
        assert any(line.startswith(name) for line in printed.splitlines())
    # The peers cannot know the lock-up: their tilt is no better than GN's, which drops it.
    assert min(m["tilt_rms_deg"] for m in metrics["peers"].values()) > metrics["gn"]["tilt_rms_deg"]
    assert main([*_track_argv(files, tmp_path / "o2"), "--peers", "vqf", "kalman"]) == 2
    assert "expected --peers from vqf, offline_vqf" in capsys.readouterr().err
    assert main([*_track_argv(files, tmp_path / "o3"), "--peers", "offline_vqf"]) == 0
    assert list(json.loads((tmp_path / "o3" / "metrics.json").read_text())["peers"]) == ["offline_vqf"]


def test_track_align_truth_fits_a_mocap_clock_and_marker_frame(synthetic_files, tmp_path, capsys):
    """A reference 137 ms late, of a marker frame turned by 11.7° from the IMU's: scored as it is, GN looks
    12° off in tilt; with --align-truth the offset and rotation are fitted on the recording, reported, and the
    scores are those against the IMU's own truth."""
    from orientrack import so3

    rec, _ = synthetic_files
    imu, imu_csv, truth_csv = _calibrated_csv_files(rec, tmp_path)
    R_bt = so3.from_rpy(np.radians([5.0, 10.0, -3.0]))
    mocap = tmp_path / "mocap.csv"
    mocap.write_text(
        io.format_trajectory_csv(rec.truth.t_s + 0.137, quat.from_matrix(rec.truth.R_world_body @ R_bt))
    )
    scores = {}
    for label, extra in (("own", ["--truth", str(truth_csv)]), ("mocap", ["--truth", str(mocap)]),
                         ("aligned", ["--truth", str(mocap), "--align-truth"])):  # fmt: skip
        assert main(["track", str(imu_csv), *extra, "--out", str(tmp_path / label)]) == 0
        scores[label] = json.loads((tmp_path / label / "metrics.json").read_text())
    printed = capsys.readouterr().out
    assert scores["mocap"]["gn"]["tilt_rms_deg"] > 5.0
    al = scores["aligned"]["truth_alignment"]
    assert (
        al["clock_offset_s"] == pytest.approx(0.137, abs=1e-3)
        and al["fitted_on"] == "this recording's own truth"
    )
    assert al["body_rotation_deg"] == pytest.approx(np.degrees(so3.angle(R_bt)), abs=0.1)
    assert scores["aligned"]["clock_offset_s"] == al["clock_offset_s"]
    for key in ("tilt_rms_deg", "rms_segment_aligned_deg"):
        assert scores["aligned"]["gn"][key] == pytest.approx(scores["own"]["gn"][key], abs=0.05)
    assert "the truth was aligned to the IMU on this recording (clock offset +0.1370 s" in printed
    assert main(["track", str(imu_csv), "--align-truth", "--out", str(tmp_path / "none")]) == 2
    assert "expected --truth (or --vicon) with --align-truth" in capsys.readouterr().err


def test_calibrate_csv_logs_then_track_a_held_out_log(tmp_path, capsys):
    """calibrate on two CSV logs from a gyro 4-5 % off in scale with its mocap 0.1 s late in a marker frame, then
    track a third: with the rate calibration, heading drift is gone (the held-out log is never in the fit).
    A calibration of the wrong kind is refused either way."""
    from orientrack import calibration, so3
    from orientrack.data import ImuSamples

    E = np.diag([1.05, 0.96, 1.04])
    R_bt = so3.from_rpy(np.radians([3.0, -4.0, 8.0]))
    paths = []
    for seed in (11, 12, 13):
        rec = synth.make_recording(
            synth.SynthConfig(duration_s=30.0, cam_rate_hz=0.0, seed=seed, yaw_turns=2.0)
        )
        imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
        imu_csv, truth_csv = tmp_path / f"imu{seed}.csv", tmp_path / f"mocap{seed}.csv"
        imu_csv.write_text(io.format_imu_csv(ImuSamples(imu.t_s, imu.omega_body_rad_s @ E.T, imu.acc_body_g)))
        q = quat.from_matrix(rec.truth.R_world_body @ R_bt)
        truth_csv.write_text(io.format_trajectory_csv(rec.truth.t_s + 0.1, q))
        paths.append((imu_csv, truth_csv))
    cal = tmp_path / "cal.json"
    argv = ["calibrate", "--out", str(cal)]
    for imu_csv, truth_csv in paths[:2]:
        argv += ["--imu", str(imu_csv), "--truth", str(truth_csv)]
    assert main(argv) == 0, capsys.readouterr().err
    assert "gyro scale factors" in capsys.readouterr().out
    fitted = json.loads(cal.read_text())
    np.testing.assert_allclose(sorted(fitted["gyro_scale_factors"]), sorted(1 / np.diag(E)), atol=2e-3)
    # The same two logs as gyro and accelerometer files (--acc-csv, one per --imu): the same fit, to within the
    # accelerometer's interpolation; a count of --acc-csv other than the --imu's, or with ADC-count files, refused.
    split = ["calibrate", "--out", str(tmp_path / "split.json")]
    for k, (imu_csv, truth_csv) in enumerate(paths[:2]):
        gyro_csv, acc_csv = _split_csv(io.load_imu_csv(imu_csv), tmp_path, str(k))
        split += ["--imu", str(gyro_csv), "--acc-csv", str(acc_csv), "--truth", str(truth_csv)]
    assert main(split) == 0, capsys.readouterr().err
    capsys.readouterr()
    from_split = json.loads((tmp_path / "split.json").read_text())
    np.testing.assert_allclose(from_split["gyro_scale_factors"], fitted["gyro_scale_factors"], atol=2e-4)
    assert from_split["clock_offset_s"] == pytest.approx(fitted["clock_offset_s"], abs=1e-3)
    assert main([*split[:-4], *split[-2:], "--force"]) == 2  # the second log's --acc-csv left out
    assert "expected one --acc-csv per --imu" in capsys.readouterr().err
    imu_csv, truth_csv = paths[2]
    scores = {}
    for label, extra in (("plain", ["--align-truth"]), ("calibrated", ["--calibration", str(cal)])):
        assert (
            main(["track", str(imu_csv), "--truth", str(truth_csv), *extra, "--out", str(tmp_path / label)])
            == 0
        )
        scores[label] = json.loads((tmp_path / label / "metrics.json").read_text())
    capsys.readouterr()
    assert scores["calibrated"]["clock_offset_s"] == pytest.approx(0.1, abs=2e-3)
    plain, calibrated = scores["plain"]["gn"], scores["calibrated"]["gn"]
    assert calibrated["rms_heading_aligned_deg"] < 0.5 * plain["rms_heading_aligned_deg"]
    assert calibrated["tilt_rms_deg"] < 1.0
    # The fitted recordings share one clock offset: no note; had they spread by 60 ms, the median need not be the
    # held-out log's, and a note says so and names --align-truth.
    assert not any("clock offsets" in n for n in scores["calibrated"]["notes"])
    spread = dict(fitted, clock_offsets_s=[0.07, 0.1, 0.13])
    (tmp_path / "spread.json").write_text(json.dumps(spread))
    argv = ["track", str(imu_csv), "--truth", str(truth_csv), "--calibration", str(tmp_path / "spread.json")]
    assert main([*argv, "--out", str(tmp_path / "spread")]) == 0
    notes = json.loads((tmp_path / "spread" / "metrics.json").read_text())["notes"]
    assert any("clock offsets 60 ms apart" in n and "--align-truth" in n for n in notes), notes
    # The wrong kind of calibration, or a mix of inputs, is refused with a message that says why.
    raw_rec = synth.make_recording(synth.SynthConfig(duration_s=10.0, cam_rate_hz=0.0, seed=2))
    files = pipeline.write_synthetic_files(raw_rec, tmp_path / "raw")
    assert main(["track", str(files["imu"]), "--calibration", str(cal), "--out", str(tmp_path / "x1")]) == 2
    assert "a rate calibration applies to CSV logs" in capsys.readouterr().err
    counts = [
        "calibrate",
        "--imu",
        str(files["imu"]),
        "--vicon",
        str(files["vicon"]),
        "--acc-csv",
        str(acc_csv),
    ]
    assert main([*counts, "--out", str(tmp_path / "c3.json")]) == 2
    assert "expected --acc-csv with CSV logs only" in capsys.readouterr().err
    mixed = [
        "calibrate",
        "--out",
        str(tmp_path / "c2.json"),
        "--imu",
        str(imu_csv),
        "--truth",
        str(truth_csv),
    ]
    mixed += ["--imu", str(files["imu"]), "--truth", str(files["vicon"])]
    assert main(mixed) == 2 and "expected every --imu a CSV log" in capsys.readouterr().err


def test_calibrate_keeps_the_gyro_timing_and_track_integrates_with_it(tmp_path, capsys):
    """CSV logs whose gyro sample closes its interval: calibrate --gyro-timing backward writes that timing, track
    --calibration then integrates backward without being told (and scores with the offset fitted for it); asking
    track for the other timing is refused, naming both, and so is --gyro-timing for ADC-count logs."""
    from orientrack import calibration
    from orientrack.data import ImuSamples

    paths = []
    for seed in (21, 22):
        rec = synth.make_recording(synth.SynthConfig(duration_s=20.0, cam_rate_hz=0.0, seed=seed))
        imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
        late = np.concatenate([imu.omega_body_rad_s[:1], imu.omega_body_rad_s[:-1]])
        imu_csv, truth_csv = tmp_path / f"imu{seed}.csv", tmp_path / f"mocap{seed}.csv"
        imu_csv.write_text(io.format_imu_csv(ImuSamples(imu.t_s, late, imu.acc_body_g)))
        truth_csv.write_text(
            io.format_trajectory_csv(rec.truth.t_s + 0.05, quat.from_matrix(rec.truth.R_world_body))
        )
        paths.append((imu_csv, truth_csv))
    cal = tmp_path / "cal.json"
    argv = ["calibrate", "--out", str(cal), "--gyro-timing", "backward"]
    argv += ["--imu", str(paths[0][0]), "--truth", str(paths[0][1])]
    assert main(argv) == 0, capsys.readouterr().err
    assert "(gyro timing backward)" in capsys.readouterr().out
    assert json.loads(cal.read_text())["gyro_timing"] == "backward"
    imu_csv, truth_csv = paths[1]
    out = tmp_path / "run"
    assert (
        main(["track", str(imu_csv), "--truth", str(truth_csv), "--calibration", str(cal), "--out", str(out)])
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["clock_offset_s"] == pytest.approx(0.05, abs=2e-3)
    assert metrics["gn"]["tilt_rms_deg"] < 1.0
    capsys.readouterr()
    argv = [
        "track",
        str(imu_csv),
        "--calibration",
        str(cal),
        "--gyro-timing",
        "forward",
        "--out",
        str(tmp_path / "x"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "fitted with gyro timing 'backward'" in err and "--gyro-timing backward" in err
    files = pipeline.write_synthetic_files(
        synth.make_recording(synth.SynthConfig(duration_s=10.0, cam_rate_hz=0.0)), tmp_path / "raw"
    )
    argv = ["calibrate", "--out", str(tmp_path / "c.json"), "--gyro-timing", "backward"]
    assert main([*argv, "--imu", str(files["imu"]), "--vicon", str(files["vicon"])]) == 2
    assert "expected --gyro-timing with CSV logs only" in capsys.readouterr().err


def test_calibrate_broad_trials_then_track_another(tmp_path, capsys):
    """calibrate on BROAD trials 04 and 08 (their own optical truth, backward gyro timing) and track trial 01 with
    it: the heading-aligned RMS falls from 4.48° to 2.73° (measured; asserted: by a third) and tilt stays within
    0.05° of its 0.36°. A calibration of ADC counts, a --vicon beside a trial and the forward timing (to calibrate
    or to track) are refused, each with a message."""
    root = require_data("broad/data_mat")
    trials = {p.name[:2]: p for p in root.glob("*.mat")}
    cal = tmp_path / "broad.json"
    assert main(["calibrate", "--imu", str(trials["04"]), "--imu", str(trials["08"]), "--out", str(cal)]) == 0
    assert "(gyro timing backward)" in capsys.readouterr().out
    scores = {}
    for label, extra in (("given", []), ("calibrated", ["--calibration", str(cal)])):
        assert main(["track", str(trials["01"]), *extra, "--out", str(tmp_path / label)]) == 0
        scores[label] = json.loads((tmp_path / label / "metrics.json").read_text())
    capsys.readouterr()
    given, fixed = scores["given"]["gn"], scores["calibrated"]["gn"]
    assert fixed["rms_heading_aligned_deg"] < 0.67 * given["rms_heading_aligned_deg"]
    assert fixed["tilt_rms_deg"] == pytest.approx(given["tilt_rms_deg"], abs=0.05)
    assert scores["calibrated"]["calibration"] == str(cal)
    assert scores["calibrated"]["clock_offset_s"] == pytest.approx(-0.0023, abs=5e-4)
    out = tmp_path / "x"
    assert main(["track", str(trials["01"]), "--calibration", "ece276a", "--out", str(out)]) == 2
    assert "expected a rate calibration" in capsys.readouterr().err
    assert main(["track", str(trials["01"]), "--gyro-timing", "forward", "--out", str(out)]) == 2
    assert "expected no --gyro-timing (or backward) for the BROAD trial" in capsys.readouterr().err
    forward = tmp_path / "forward.json"  # as if fitted on forward-timed logs
    forward.write_text(json.dumps({**json.loads(cal.read_text()), "gyro_timing": "forward"}))
    assert main(["track", str(trials["01"]), "--calibration", str(forward), "--out", str(out)]) == 2
    assert "fit the calibration on BROAD trials" in capsys.readouterr().err
    for argv, message in (
        (["--imu", str(trials["04"]), "--vicon", str(trials["08"])], "no --vicon/--truth"),
        (["--imu", str(trials["04"]), "--gyro-timing", "forward"], "expected --gyro-timing backward"),
    ):
        assert main(["calibrate", *argv, "--out", str(tmp_path / "c.json")]) == 2
        assert message in capsys.readouterr().err


def test_track_levels_a_reference_with_another_up_axis(tmp_path, capsys):
    """A CSV log with its reference given in a y-up world (OptiTrack's default): track finds the up axis from the
    accelerometer, scores in the world turned to z up, says so, and the tilt and heading-aligned scores are those
    of the z-up reference (without the turn the tilt would be about 90° off). A reference with -z up is only
    noted: turning it would hide an accelerometer that reports gravity instead of specific force."""
    from orientrack import calibration, so3
    from orientrack.data import ImuSamples

    rec = synth.make_recording(synth.SynthConfig(duration_s=20.0, cam_rate_hz=0.0, seed=31))
    imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
    imu_csv = tmp_path / "imu.csv"
    imu_csv.write_text(io.format_imu_csv(ImuSamples(imu.t_s, imu.omega_body_rad_s, imu.acc_body_g)))
    R_yup_zup = so3.exp(np.array([-np.pi / 2, 0.0, 0.0]))
    metrics = {}
    R_zdown_zup = so3.exp(np.array([np.pi, 0.0, 0.0]))
    for label, R in (("zup", np.eye(3)), ("yup", R_yup_zup), ("zdown", R_zdown_zup)):
        ref = tmp_path / f"{label}.csv"
        ref.write_text(io.format_trajectory_csv(rec.truth.t_s, quat.from_matrix(R @ rec.truth.R_world_body)))
        assert main(["track", str(imu_csv), "--truth", str(ref), "--out", str(tmp_path / label)]) == 0
        metrics[label] = json.loads((tmp_path / label / "metrics.json").read_text())
    out = capsys.readouterr().out
    assert "has its up along +y" in out
    assert metrics["yup"]["truth_world_up"]["axis"] == "+y" and metrics["yup"]["truth_world_up"]["levelled"]
    assert (
        metrics["zup"]["truth_world_up"]["axis"] == "+z" and not metrics["zup"]["truth_world_up"]["levelled"]
    )
    for key in ("tilt_rms_deg", "rms_heading_aligned_deg"):
        assert metrics["yup"]["gn"][key] == pytest.approx(metrics["zup"]["gn"][key], abs=1e-6)
    assert metrics["zup"]["gn"]["tilt_rms_deg"] < 1.0
    # Up along -z: a z-down world, or an accelerometer reporting gravity? Said, and scored as given (~180° off).
    assert (
        metrics["zdown"]["truth_world_up"]["axis"] == "-z"
        and not metrics["zdown"]["truth_world_up"]["levelled"]
    )
    assert "a z-down (NED) world, or an accelerometer that reports gravity" in out
    assert metrics["zdown"]["gn"]["tilt_rms_deg"] > 170.0


def test_track_puts_a_camera_on_another_clock_with_time_offset(synthetic_files, tmp_path, capsys):
    """A camera whose times start at 0 (a video's, a logger's) shares no time with the IMU: track refuses it, naming
    --time-offset-s, and with the offset (IMU clock minus camera clock) stitches every frame."""
    rec, files = synthetic_files
    frames = io.load_camera(files["cam"])
    offset = float(frames.t_s[0])
    cam = tmp_path / "cam_from_zero.p"
    io.save_camera_pickle(cam, frames.images, frames.t_s - offset)
    argv = ["track", str(files["imu"]), "--cam", str(cam)]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 2
    assert "--time-offset-s" in capsys.readouterr().err
    assert main([*argv, "--time-offset-s", repr(offset), "--out", str(tmp_path / "b")]) == 0, (
        capsys.readouterr().err
    )
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert (
        metrics["panorama"]["frames"] == len(frames.t_s)
        and metrics["panorama"]["frames_outside_trajectory"] == 0
    )
    # Or estimated from the frames: their rotation rate against the IMU trajectory's finds the offset.
    pytest.importorskip("cv2")
    assert main([*argv, "--time-offset-s", "auto", "--out", str(tmp_path / "c")]) == 0, (
        capsys.readouterr().err
    )
    auto = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert auto["camera_time_offset"]["time_offset_s"] == pytest.approx(offset, abs=0.005)
    assert auto["camera_time_offset"]["correlation"] > 0.9
    assert auto["panorama"]["frames_outside_trajectory"] <= 1  # the first frame is at the IMU's first sample
    assert any("camera clock" in note for note in auto["notes"])
