"""Tests for orientrack.refine: Jacobians, RANSAC, the bundle adjustment, refinement of rendered frames,
distractor rejection on real photos, and the trajectory correction."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from orientrack import quat, so3
from orientrack.conventions import R_BODY_CAM
from orientrack.errors import OrientrackError
from orientrack.panorama import camera_from_focal, render_frames_from_equirect
from orientrack.refine import (
    BundleProblem,
    RefineOptions,
    correct_trajectory,
    fit_rotation,
    image_residuals,
    prior_residuals,
    ransac_rotation,
    refine_rotations,
    refine_trajectory,
    solve_bundle,
)
from orientrack.refine._views import intrinsics
from orientrack.refine.calib import estimate_focals
from orientrack.refine.features import focals_from_homography

REPO = Path(__file__).resolve().parents[1]


def _data_dir() -> Path:
    d = Path(os.environ.get("ORIENTRACK_DATA", REPO.parent / "shared" / "data"))
    if not d.is_dir():
        if os.environ.get("ORIENTRACK_REQUIRE_DATA") == "1":
            pytest.fail(f"ORIENTRACK_REQUIRE_DATA=1 but the data directory {d} is missing")
        pytest.skip(f"data directory {d} missing")
    return d


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _random_problem(rng: np.random.Generator, K: int = 5, M: int = 40, prior_weight: float = 50.0):
    R = so3.exp(rng.normal(0, 0.8, (K, 3)))
    fi = rng.integers(0, K, M)
    fj = (fi + rng.integers(1, K, M)) % K
    bw = _unit(rng.normal(size=(M, 3)))
    bi = np.einsum("mba,mb->ma", R[fi], bw)
    bj = np.einsum("mba,mb->ma", R[fj], bw)
    edges = np.stack([np.arange(K - 1), np.arange(1, K)], 1)
    Z = np.swapaxes(R[:-1], -1, -2) @ R[1:] @ so3.exp(rng.normal(0, 0.05, (K - 1, 3)))
    return R, BundleProblem(fi, fj, bi, bj, np.full(M, 300.0), edges, Z, prior_weight)


def _fd_jacobian(fun, R: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    K = R.shape[0]
    cols = []
    for k in range(K):
        for a in range(3):
            d = np.zeros((K, 3))
            d[k, a] = eps
            rp = fun(R @ so3.exp(d))
            rm = fun(R @ so3.exp(-d))
            cols.append((rp - rm) / (2 * eps))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("which", ["image", "prior"])
def test_jacobians_match_central_differences(which: str) -> None:
    rng = np.random.default_rng(3)
    R, prob = _random_problem(rng)
    R = R @ so3.exp(rng.normal(0, 0.3, R.shape[:1] + (3,)))  # away from the optimum
    f = image_residuals if which == "image" else prior_residuals
    r, J = f(R, prob, jacobian=True)
    J_fd = _fd_jacobian(lambda RR: f(RR, prob)[0], R)
    assert J.shape == J_fd.shape
    np.testing.assert_allclose(J.toarray(), J_fd, atol=1e-5 * max(1.0, np.abs(J_fd).max()))
    assert np.abs(r).max() > 1.0  # the check ran away from the trivial zero-residual point


def test_fit_rotation_and_ransac_recover_rotation_with_outliers() -> None:
    rng = np.random.default_rng(0)
    R_true = so3.exp([0.2, -0.4, 0.1])
    bi = _unit(rng.normal(size=(200, 3)) * [1, 1, 0.2] + [0, 0, 1])
    bj = bi @ R_true.T
    np.testing.assert_allclose(fit_rotation(bi, bj), R_true, atol=1e-12)
    bj_noisy = bj.copy()
    out = rng.choice(200, 70, replace=False)
    bj_noisy[out] = _unit(rng.normal(size=(70, 3)))
    R, inl = ransac_rotation(bi, bj_noisy, threshold_rad=1e-3)
    assert so3.angle(R.T @ R_true) < 1e-9
    assert inl.sum() == 130 and not inl[out].any()


def test_solve_bundle_recovers_truth_from_perturbed_start() -> None:
    rng = np.random.default_rng(1)
    R, prob = _random_problem(rng, K=6, M=120, prior_weight=0.0)
    free = np.ones(6, dtype=bool)
    free[0] = False
    R0 = R @ so3.exp(np.vstack([np.zeros(3), rng.normal(0, 0.15, (5, 3))]))
    R_hat, hist = solve_bundle(R0, prob, free)
    assert hist[-1] < 1e-12 * max(hist[0], 1.0) + 1e-12
    assert np.all(np.diff(hist) < 0)
    assert so3.angle(np.swapaxes(R_hat, -1, -2) @ R).max() < 1e-6


def test_prior_only_frames_follow_the_prior_chain() -> None:
    # No image term: a free frame must land exactly at its neighbour composed with the prior rotation.
    rng = np.random.default_rng(2)
    R, prob = _random_problem(rng, K=3, M=0, prior_weight=100.0)
    free = np.array([False, True, True])
    R_hat, _ = solve_bundle(R, prob, free)
    np.testing.assert_allclose(R_hat[1], R_hat[0] @ prob.Z_prior[0], atol=1e-6)
    np.testing.assert_allclose(R_hat[2], R_hat[1] @ prob.Z_prior[1], atol=1e-6)


@pytest.fixture(scope="module")
def rendered_sweep():
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None
    path = _data_dir() / "images" / "equirect" / "huginsample_rhein3_rodenkirchen.jpg"
    eq = np.asarray(Image.open(path).convert("RGB").resize((1536, 768), Image.Resampling.LANCZOS))
    camera = camera_from_focal(240, 180, float(intrinsics(240, 180, np.deg2rad(60.0))[0, 0]))
    K = camera.K
    n = 24
    yaw = np.linspace(0.0, 2.1 * np.pi, n)  # a full turn and a bit: the last frames close the loop
    R_world_body = so3.from_rpy(np.stack([0.1 * np.sin(3 * yaw), 0.15 * np.cos(2 * yaw), yaw], -1))
    frames = render_frames_from_equirect(eq, quat.from_matrix(R_world_body), camera)
    return frames, quat.from_matrix(R_world_body @ R_BODY_CAM), K


def test_refine_recovers_rendered_frames_from_drifting_start(rendered_sweep) -> None:
    frames, q_true, K = rendered_sweep
    n = len(frames)
    drift = np.zeros((n, 3))
    drift[n // 2 :, 2] = np.deg2rad(25.0)  # a dropout: heading jumps by 25 deg halfway through
    drift += np.cumsum(np.random.default_rng(4).normal(0, 0.01, (n, 3)), axis=0)
    drift[0] = 0.0
    q_init = quat.multiply(quat.from_rotvec(drift), q_true)
    err_init = np.rad2deg(quat.angle_between(q_init, q_true))
    res = refine_rotations(frames, q_init, K, RefineOptions(max_pair_gap=2))
    err = np.rad2deg(quat.angle_between(res.q_world_cam, q_true))
    assert err_init.max() > 20.0
    assert err.max() < 0.5, err
    assert len(res.rejected_frames) == 0
    # Loop closures found: some used pair is far apart in time.
    assert (np.diff(res.pairs_used, axis=1) > 2).any()
    assert res.cost_history[-1] < res.cost_history[0]


def test_refine_keeps_good_start_good(rendered_sweep) -> None:
    frames, q_true, K = rendered_sweep
    for init in ("given", "graph"):
        res = refine_rotations(frames, q_true, K, RefineOptions(init=init, loop_closures=False))
        err = np.rad2deg(quat.angle_between(res.q_world_cam, q_true))
        assert err.max() < 0.3, (init, err)
        assert np.median(res.rms_px) < 1.5


def test_refine_from_identity_without_prior(rendered_sweep) -> None:
    frames, q_true, K = rendered_sweep
    n = len(frames)
    res = refine_rotations(frames, quat.identity((n,)), K, RefineOptions(prior_weight=0.0))
    # Only relative rotations are observable: compare R_0^T R_k.
    rel_est = quat.multiply(quat.conjugate(res.q_world_cam[0]), res.q_world_cam)
    rel_true = quat.multiply(quat.conjugate(q_true[0]), q_true)
    assert np.rad2deg(quat.angle_between(rel_est, rel_true)).max() < 0.5
    np.testing.assert_allclose(res.q_world_cam[0], quat.identity(), atol=1e-12)  # anchor kept


def test_weir_distractor_is_rejected() -> None:
    from PIL import Image

    d = _data_dir() / "images" / "overlap" / "weir"
    names = ["weir_1", "weir_noise", "weir_2", "weir_3"]
    imgs, Ks = [], []
    for nm in names:
        im = Image.open(d / f"{nm}.jpg").convert("RGB")
        im = im.resize((im.width // 2, im.height // 2), Image.Resampling.LANCZOS)
        imgs.append(np.asarray(im))
        # Focal length unknown: a 65 deg HFOV guess; RANSAC's threshold absorbs the focal error at this scale.
        Ks.append(intrinsics(im.width, im.height, np.deg2rad(65.0)))
    res = refine_rotations(
        imgs,
        quat.identity((4,)),
        np.stack(Ks),
        RefineOptions(prior_weight=0.0, ransac_threshold_px=6.0, feature="sift"),
    )
    assert res.rejected_frames.tolist() == [1]
    used = {tuple(p) for p in res.pairs_used.tolist()}
    assert (0, 2) in used and (2, 3) in used
    assert not any(1 in p for p in used)
    # Left-to-right: each next view is turned right, i.e. its optical axis has a positive x in frame 0.
    R = quat.to_matrix(res.q_world_cam)
    x_in_0 = [float((R[0].T @ R[k][:, 2])[0]) for k in (2, 3)]
    assert 0.05 < x_in_0[0] < x_in_0[1]


def test_correct_trajectory_removes_a_heading_step() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    q_true = quat.from_rotvec(np.stack([0.2 * np.sin(t), 0.1 * np.cos(t), 0.5 * t], -1))
    step = np.where(t > 4.0, np.deg2rad(30.0), 0.0)
    q_imu = quat.multiply(quat.from_rotvec(np.stack([0 * t, 0 * t, step], -1)), q_true)
    cam_t = np.arange(0.05, 10.0, 0.1)
    q_bc = quat.from_matrix(R_BODY_CAM)
    q_frames = quat.multiply(quat.interpolate(t, q_true, cam_t), q_bc)
    q_corr = correct_trajectory(t, q_imu, cam_t, q_frames)
    err = np.rad2deg(quat.angle_between(q_corr, q_true))
    away = np.abs(t - 4.0) > 0.1
    assert np.rad2deg(quat.angle_between(q_imu, q_true))[t > 4.1].min() > 29.0
    assert err[away].max() < 0.05
    # Rejected frames are ignored: all frames invalid gives the input back.
    same = correct_trajectory(t, q_imu, cam_t, q_frames, valid=np.zeros(len(cam_t), bool))
    np.testing.assert_allclose(same, quat.normalize(q_imu))


def test_focals_from_homography_exact() -> None:
    R = so3.exp([0.05, 0.3, -0.02])
    K_i, K_j = np.diag([500.0, 500.0, 1.0]), np.diag([650.0, 650.0, 1.0])
    f_i, f_j = focals_from_homography(-2.5 * K_j @ R @ np.linalg.inv(K_i))
    assert f_i == pytest.approx(500.0, rel=1e-9) and f_j == pytest.approx(650.0, rel=1e-9)
    assert np.isnan(focals_from_homography(np.eye(3))).all()  # no rotation: focal unobservable


def test_estimate_focals_on_rendered_frames(rendered_sweep) -> None:
    frames, _, K = rendered_sweep
    f = estimate_focals(frames[:6], max_pair_gap=1)
    assert np.all(np.abs(f / K[0, 0] - 1.0) < 0.03), (f, K[0, 0])


def test_refine_trajectory_recovers_imu_heading_loss(rendered_sweep) -> None:
    frames, q_true_cam, K = rendered_sweep
    n = len(frames)
    q_bc = quat.from_matrix(R_BODY_CAM)
    cam_t = np.arange(n, dtype=float)
    t = np.linspace(0.0, n - 1.0, 20 * (n - 1) + 1)
    q_true = quat.interpolate(cam_t, quat.multiply(q_true_cam, quat.conjugate(q_bc)), t)
    # A gyro lock-up between frames 11 and 12 loses 25 deg of heading for the rest of the run.
    lost = np.deg2rad(25.0) * np.clip(t - 11.0, 0.0, 1.0)
    q_imu = quat.multiply(quat.from_rotvec(np.stack([0 * t, 0 * t, lost], -1)), q_true)
    q_corr, res = refine_trajectory(t, q_imu, cam_t, frames, K)
    before = np.rad2deg(quat.angle_between(q_imu, q_true))
    after = np.rad2deg(quat.angle_between(q_corr, q_true))
    assert before[t >= 12.0].min() > 24.0
    assert after.max() < 0.5, after.max()
    assert len(res.rejected_frames) == 0


def test_bad_input_messages() -> None:
    frames = np.zeros((3, 20, 20, 3), np.uint8)
    with pytest.raises(OrientrackError, match="expected q_world_cam_init of shape"):
        refine_rotations(frames, quat.identity((2,)), np.eye(3))
    with pytest.raises(OrientrackError, match="expected K_matrix"):
        refine_rotations(frames, quat.identity((3,)), np.eye(2))
    with pytest.raises(OrientrackError, match="expected frame 1"):
        refine_rotations([frames[0], frames[1, :, :, 0], frames[2]], quat.identity((3,)), np.eye(3))
    with pytest.raises(OrientrackError, match="expected options.feature"):
        refine_rotations(frames, quat.identity((3,)), np.eye(3), RefineOptions(feature="surf"))
    with pytest.raises(OrientrackError, match=r"expected options.anchor a frame index in 0..2, got 99"):
        refine_rotations(frames, quat.identity((3,)), np.eye(3), RefineOptions(anchor=99))
    with pytest.raises(OrientrackError, match="expected finite, non-zero quaternions"):
        refine_rotations(frames, np.full((3, 4), np.nan), np.eye(3))
    with pytest.raises(OrientrackError, match="expected cam_t_s"):
        correct_trajectory(np.arange(3.0), quat.identity((3,)), np.arange(2.0), quat.identity((3,)))


def test_featureless_frames_are_rejected_not_crashing() -> None:
    frames = np.full((3, 60, 80, 3), 128, np.uint8)
    res = refine_rotations(frames, quat.identity((3,)), intrinsics(80, 60, 1.0))
    assert res.rejected_frames.tolist() == [0, 1, 2]
    np.testing.assert_allclose(res.q_world_cam, quat.identity((3,)))


def test_sift_matching_equals_opencv_brute_force(rendered_sweep) -> None:
    # The matrix-product matcher against OpenCV's BFMatcher(NORM_L2) knnMatch with the same ratio test, on real
    # SIFT descriptors of neighbouring and unrelated frames, and on random descriptors.
    import cv2

    from orientrack.refine.features import FrameFeatures, detect, match_descriptors

    def reference(fa: FrameFeatures, fb: FrameFeatures, ratio: float) -> set[tuple[int, int]]:
        knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(fa.descriptors, fb.descriptors, k=2)
        pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if m[0].distance < ratio * m[1].distance]
        idx = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        _, inv, counts = np.unique(idx[:, 1], return_inverse=True, return_counts=True)
        return set(map(tuple, idx[counts[inv] == 1].tolist()))

    frames = rendered_sweep[0]
    feats = [detect(frames[k], "sift") for k in (0, 1, 2, 12)]
    rng = np.random.default_rng(5)
    noise = [
        FrameFeatures(np.zeros((n, 2)), rng.random((n, 128), np.float32) * 100, "sift") for n in (300, 450)
    ]
    cases = [(feats[0], feats[1]), (feats[0], feats[2]), (feats[1], feats[3]), tuple(noise)]
    for fa, fb in cases:
        for ratio in (0.6, 0.8, 0.95):  # 0.95: the random descriptors pass too
            got = match_descriptors(fa, fb, ratio)
            assert got.dtype == np.int64 and got.shape[1] == 2
            assert set(map(tuple, got.tolist())) == reference(fa, fb, ratio)
    assert len(match_descriptors(feats[0], feats[1])) > 50  # neighbours share many features


def test_per_frame_intrinsics_mosaic_follows_the_panorama_convention(rendered_sweep) -> None:
    # refine._views.stitch_equirect (the photo benchmarks' mosaic, per-frame intrinsics) and panorama.stitch must put
    # a frame at the same place: with one frame the blend weights cancel, so both mosaics are its bilinear samples.
    from orientrack.panorama import camera_from_focal, stitch
    from orientrack.refine._views import stitch_equirect

    frames, q_world_cam, K = rendered_sweep
    camera = camera_from_focal(frames.shape[2], frames.shape[1], float(K[0, 0]))
    q_body = quat.multiply(q_world_cam, quat.from_matrix(R_BODY_CAM.T))
    for k in (0, 5, 17):
        ours, cover = stitch_equirect(frames[k : k + 1], quat.to_matrix(q_world_cam[k : k + 1]), K, 512)
        ref = stitch(
            frames[k : k + 1], q_body[k : k + 1], camera, projection="equirect", method="warp", blend="average",
            extent="full", size=(512, 256), backend="numpy",  # both blur the frame alike (the prefilter)
        )  # fmt: skip
        assert (
            ref.meta["prefilter_sigma_px"] > 0
        )  # the frames are finer than the mosaic: the blur is checked too
        both = cover & ref.coverage
        assert both.sum() > 0.8 * min(cover.sum(), ref.coverage.sum()) > 1000
        diff = np.abs(ours[both].astype(int) - ref.image[both].astype(int))
        assert np.median(diff) == 0 and np.mean(diff) < 0.5  # a 2-pixel shift of the frame gives about 30


# ---------------------------------------------------------------- the camera's clock


def test_wild_pairs_do_not_move_the_camera_clock(monkeypatch):
    """Four pairs 5 rad/s off (frames that jump, as along set 2's VICON glitches), one of them next to the end of
    the reference's span: plain Pearson correlation puts the clock tens of ms off (offsets that push that pair out
    of the span look best); left out as wild, the offset is exact."""
    from orientrack import synth
    from orientrack.refine import clock

    rec = synth.make_recording(synth.SynthConfig(duration_s=16.0, seed=3))
    q, t = quat.from_matrix(rec.truth.R_world_body), rec.truth.t_s
    t_r, rate = clock.trajectory_rates(t, q, 0.05)
    ok = np.isfinite(rate)
    t_r, rate = t_r[ok][::4], rate[ok][::4]
    offset = 12.3456
    rate[[49, 120, 180, len(rate) - 2]] += 5.0
    est = clock.offset_from_rates(t_r - offset, rate, 0.05, t, q_world_body=q)
    assert est.offset_s == pytest.approx(offset, abs=5e-4) and est.correlation > 0.99
    assert 4 <= est.pairs_left_out <= 6 and est.pairs == len(rate) - est.pairs_left_out
    monkeypatch.setattr(clock, "WILD_SIGMAS", np.inf)
    plain = clock.offset_from_rates(t_r - offset, rate, 0.05, t, q_world_body=q)
    assert abs(plain.offset_s - offset) > 0.02 and plain.pairs_left_out == 0


def test_the_clock_of_a_lens_camera_resamples_only_the_frames_it_measures():
    """--time-offset-s auto with a distorted lens: only the measured pairs' frames are resampled to the pinhole (not
    a copy of the whole stack), and the offset is the one the whole resampled stack gives, exactly."""
    from orientrack import synth
    from orientrack.data import CameraFrames
    from orientrack.panorama import frame_orientations, undistort_frames
    from orientrack.pipeline import TrackConfig
    from orientrack.pipeline.camera import camera_for_frames, resolve_time_offset
    from orientrack.refine.clock import estimate_time_offset, pair_starts

    rec = synth.make_recording(
        synth.SynthConfig(duration_s=24.0, cam_rate_hz=30.0, cam_size=(96, 72), seed=3)
    )
    cam = camera_from_focal(96, 72, 83.0)
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    dist = (-0.3, 0.08)
    q_frames = frame_orientations(rec.camera.t_s, rec.truth.t_s, q_truth, "slerp")
    images = render_frames_from_equirect(rec.scene, q_frames, cam, distortion=dist)
    offset = float(rec.camera.t_s[0]) - 0.5
    frames = CameraFrames(rec.camera.t_s - offset, images, "lens")
    config = TrackConfig(intrinsics=(cam.fx, cam.fy, cam.cx, cam.cy), distortion=dist, time_offset_auto=True)
    resolved, info = resolve_time_offset(frames, config, rec.truth.t_s, q_world_body=q_truth)
    starts = pair_starts(len(images))
    assert len(np.union1d(starts, starts + 1)) < 0.9 * len(images)  # 720 frames, 300 pairs
    pinhole, pin_cam = undistort_frames(images, camera_for_frames(frames, config), dist)
    whole = estimate_time_offset(pinhole, frames.t_s, pin_cam.K, rec.truth.t_s, q_world_body=q_truth)
    assert resolved.time_offset_s == whole.offset_s and info["pairs"] == whole.pairs
    assert resolved.time_offset_s == pytest.approx(offset, abs=0.005) and not resolved.time_offset_auto


def test_the_camera_clock_is_found_from_the_frames_rotation_against_the_trajectorys(tmp_path, capsys):
    """Frames stamped from 0 (a video's clock): their rotation rate against the trajectory's gives the offset
    within 3 ms (frames every 100 ms); panorama --time-offset-s auto stitches as with the offset given; frames in
    shuffled order follow no offset and are refused, naming --time-offset-s."""
    from PIL import Image

    from orientrack import synth
    from orientrack.cli import main
    from orientrack.io import format_trajectory_csv, save_camera_pickle
    from orientrack.panorama import camera_from_fov, psnr
    from orientrack.refine.clock import estimate_time_offset

    rec = synth.make_recording(
        synth.SynthConfig(duration_s=16.0, cam_rate_hz=10.0, cam_size=(96, 72), seed=3)
    )
    cam = camera_from_fov(96, 72)
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    offset = float(rec.camera.t_s[0]) - 0.5
    t_cam = rec.camera.t_s - offset
    est = estimate_time_offset(rec.camera.images, t_cam, cam.K, rec.truth.t_s, q_world_body=q_truth)
    assert est.offset_s == pytest.approx(offset, abs=0.003) and est.correlation > 0.95
    # A camera that ran longer than the IMU: the trajectory's last half only.
    half = slice(len(rec.truth.t_s) // 2, None)
    late = estimate_time_offset(
        rec.camera.images, t_cam, cam.K, rec.truth.t_s[half], q_world_body=q_truth[half]
    )
    assert late.offset_s == pytest.approx(offset, abs=0.005)
    shuffled = np.random.default_rng(0).permutation(len(t_cam))
    with pytest.raises(OrientrackError, match="give --time-offset-s"):
        estimate_time_offset(rec.camera.images[shuffled], t_cam, cam.K, rec.truth.t_s, q_world_body=q_truth)

    path, traj = tmp_path / "cam.p", tmp_path / "traj.csv"
    save_camera_pickle(path, rec.camera.images, t_cam)
    traj.write_text(format_trajectory_csv(rec.truth.t_s, q_truth))
    argv = ["panorama", str(path), "--trajectory", str(traj), "--projection", "equirect", "--extent", "full"]
    argv += ["--size", "300", "150", "--time-rule", "slerp"]
    assert main([*argv, "--time-offset-s", "auto", "--out", str(tmp_path / "auto.png")]) == 0
    assert "camera clock: +" in capsys.readouterr().out
    assert main([*argv, "--time-offset-s", repr(offset), "--out", str(tmp_path / "given.png")]) == 0
    ref = np.asarray(Image.fromarray(rec.scene).resize((300, 150), Image.BILINEAR))
    scores = [
        psnr(img, ref, img.any(axis=-1))
        for img in (np.asarray(Image.open(tmp_path / f)) for f in ("auto.png", "given.png"))
    ]
    print(
        f"offset error {1e3 * (est.offset_s - offset):.2f} ms, PSNR auto / given {scores[0]:.2f} / {scores[1]:.2f} dB"
    )
    assert scores[0] > scores[1] - 0.3  # against the scene, as good as with the offset given
