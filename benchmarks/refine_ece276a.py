"""Benchmark: image refinement of gyro-only orientations on ECE276A sets with gyro dropouts.

The ECE276A camera files are not public, so frames are rendered from a real equirectangular photo along the
VICON trajectory of each set (320x240, 60 deg HFOV, R_BODY_CAM mounting). The starting orientations are the
gyro-only integration of the real IMU log (datasheet calibration, static biases), which loses heading during
the gyro lock-ups. Printed per set: frame rotation error against VICON and PSNR (re-rendered frames and
stitched panorama) for gyro-only vs refined; heading error of the IMU trajectory before/after
correct_trajectory; and a "good start" check (VICON with a small drift) showing refinement does not hurt.

    python benchmarks/refine_ece276a.py [--sets 1 2 8 9] [--fps 10] [--out benchmarks/refine_out]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from PIL import Image

from orientrack import quat, so3
from orientrack.calibration import apply_calibration, calibrate_datasheet
from orientrack.conventions import R_BODY_CAM
from orientrack.dropouts import detect_gyro_dropouts
from orientrack.evaluate import align_truth
from orientrack.io import load_imu, load_vicon
from orientrack.panorama import camera_from_fov, render_frames_from_equirect, stitch
from orientrack.panorama import psnr as pano_psnr_db
from orientrack.refine import RefineOptions, correct_trajectory, refine_rotations
from orientrack.trajectory.integrate import integrate_gyro

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("ORIENTRACK_DATA", REPO.parent / "shared" / "data"))
W, H, HFOV_DEG = 320, 240, 60.0
PANO_W = 1024


def heading_error_rad(R_est: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """Angle of the world-z component of R_est R_true^T (the heading part of the error)."""
    E = R_est @ np.swapaxes(R_true, -1, -2)
    return np.abs(np.arctan2(E[..., 1, 0] - E[..., 0, 1], E[..., 0, 0] + E[..., 1, 1]))


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    return pano_psnr_db(a, b, mask)


def load_scene(width: int) -> np.ndarray:
    Image.MAX_IMAGE_PIXELS = None
    im = Image.open(DATA / "images" / "equirect" / "huginsample_durlach_saumarkt.jpg").convert("RGB")
    return np.asarray(im.resize((width, width // 2), Image.Resampling.LANCZOS))


def run_set(
    k: int, scene: np.ndarray, scene_pano: np.ndarray, fps: float, opt: RefineOptions, out: Path
) -> dict:
    raw = load_imu(DATA / "ece276a" / "trainset" / "imu" / f"imuRaw{k}.p")
    truth = load_vicon(DATA / "ece276a" / "trainset" / "vicon" / f"viconRot{k}.p")
    imu = apply_calibration(raw, calibrate_datasheet(raw))
    drops = detect_gyro_dropouts(raw)
    drop_s = sum(float(imu.t_s[min(b, len(imu.t_s) - 1)] - imu.t_s[a]) for a, b in drops)
    R_true_imu, ok_imu = align_truth(imu.t_s, truth, interpolate=True)
    i0 = int(np.argmax(ok_imu))
    q_gyro = integrate_gyro(imu.t_s[i0:], imu.omega_body_rad_s[i0:], quat.from_matrix(R_true_imu[i0]))
    t_imu = imu.t_s[i0:]
    R_true_imu, ok_imu = R_true_imu[i0:], ok_imu[i0:]

    t_lo, t_hi = max(t_imu[0], truth.t_s[0]), min(t_imu[-1], truth.t_s[-1])
    cam_t = np.arange(t_lo + 0.05, t_hi - 0.05, 1.0 / fps)
    R_true_body, ok = align_truth(cam_t, truth, interpolate=True)
    cam_t, R_true_body = cam_t[ok], R_true_body[ok]
    q_true_cam = quat.from_matrix(R_true_body @ R_BODY_CAM)
    camera = camera_from_fov(
        W, H, np.deg2rad(HFOV_DEG), 2 * np.arctan(np.tan(np.deg2rad(HFOV_DEG) / 2) * H / W)
    )
    K = camera.K
    q_bc = quat.from_matrix(R_BODY_CAM)

    def body(q_world_cam: np.ndarray) -> np.ndarray:
        return quat.multiply(q_world_cam, quat.conjugate(q_bc))

    frames = render_frames_from_equirect(scene, quat.from_matrix(R_true_body), camera)
    q_init = quat.multiply(quat.interpolate(t_imu, q_gyro, cam_t), q_bc)

    res = refine_rotations(frames, q_init, K, opt)
    err0 = np.rad2deg(quat.angle_between(q_init, q_true_cam))
    err1 = np.rad2deg(quat.angle_between(res.q_world_cam, q_true_cam))

    def frame_psnr(q: np.ndarray) -> float:
        idx = np.arange(0, len(q), 5)
        rr = render_frames_from_equirect(scene, body(q[idx]), camera)
        return float(np.mean([psnr(rr[i], frames[j]) for i, j in enumerate(idx)]))

    mosaics = {}
    pano_psnr = {}
    for name, q in (("gyro", q_init), ("refined", res.q_world_cam), ("vicon", q_true_cam)):
        pano = stitch(
            frames, body(q), camera, projection="equirect", method="warp", blend="feather", extent="full",
            size=(PANO_W, PANO_W // 2),
        )  # fmt: skip
        mosaics[name] = pano.image
        pano_psnr[name] = psnr(pano.image, scene_pano, pano.coverage)
    out.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate([mosaics["gyro"], mosaics["refined"], mosaics["vicon"]], axis=0)).save(
        out / f"refine_set{k}_gyro_refined_vicon.png"
    )

    valid = np.ones(len(cam_t), dtype=bool)
    valid[res.rejected_frames] = False
    q_corr = correct_trajectory(t_imu, q_gyro, cam_t, res.q_world_cam, valid=valid)
    R_gyro = quat.to_matrix(q_gyro)[ok_imu]
    R_corr = quat.to_matrix(q_corr)[ok_imu]
    R_t = R_true_imu[ok_imu]
    head0 = np.rad2deg(heading_error_rad(R_gyro, R_t))
    head1 = np.rad2deg(heading_error_rad(R_corr, R_t))
    ang0 = np.rad2deg(so3.angle(np.swapaxes(R_t, -1, -2) @ R_gyro))
    ang1 = np.rad2deg(so3.angle(np.swapaxes(R_t, -1, -2) @ R_corr))

    # Good start: VICON with a slow random-walk drift (about 1 deg over the set): must not get worse.
    rng = np.random.default_rng(k)
    walk = np.cumsum(rng.normal(0, np.deg2rad(0.06), (len(cam_t), 3)), axis=0)
    q_good = quat.multiply(quat.from_rotvec(walk - walk[0]), q_true_cam)
    res_good = refine_rotations(frames, q_good, K, opt)
    errg0 = np.rad2deg(quat.angle_between(q_good, q_true_cam))
    errg1 = np.rad2deg(quat.angle_between(res_good.q_world_cam, q_true_cam))

    return {
        "set": k,
        "frames": len(cam_t),
        "dropout_s": drop_s,
        "pairs": len(res.pairs_used),
        "loops": int((np.diff(res.pairs_used, axis=1)[:, 0] > opt.max_pair_gap).sum()),
        "rejected": len(res.rejected_frames),
        "seconds": res.seconds,
        "err_gyro_mean": err0.mean(),
        "err_gyro_max": err0.max(),
        "err_ref_mean": err1.mean(),
        "err_ref_p95": np.percentile(err1, 95),
        "err_ref_max": err1.max(),
        "psnr_frame_gyro": frame_psnr(q_init),
        "psnr_frame_ref": frame_psnr(res.q_world_cam),
        "psnr_pano_gyro": pano_psnr["gyro"],
        "psnr_pano_ref": pano_psnr["refined"],
        "psnr_pano_vicon": pano_psnr["vicon"],
        "imu_head_gyro_rms": float(np.sqrt(np.mean(head0**2))),
        "imu_head_corr_rms": float(np.sqrt(np.mean(head1**2))),
        "imu_ang_gyro_rms": float(np.sqrt(np.mean(ang0**2))),
        "imu_ang_corr_rms": float(np.sqrt(np.mean(ang1**2))),
        "good_before_mean": errg0.mean(),
        "good_before_max": errg0.max(),
        "good_after_mean": errg1.mean(),
        "good_after_max": errg1.max(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, nargs="+", default=[9, 8, 2, 1])
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--feature", default="sift", choices=["orb", "sift"])
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "refine_out")
    args = ap.parse_args()
    scene = load_scene(2048)
    scene_pano = load_scene(PANO_W)
    opt = RefineOptions(feature=args.feature)
    rows = []
    for k in args.sets:
        t0 = time.perf_counter()
        r = run_set(k, scene, scene_pano, args.fps, opt, args.out)
        rows.append(r)
        print(f"set {k}: done in {time.perf_counter() - t0:.0f} s: {r}", flush=True)

    print(f"\nECE276A VICON trajectories rendered from durlach_saumarkt, {W}x{H} {HFOV_DEG:.0f} deg, {args.fps:g} fps, "
          f"feature={args.feature}")  # fmt: skip
    print("\nFrame rotation error vs VICON (deg) and PSNR (dB): gyro-only start -> refined")
    print(
        "| set | frames | dropout s | pairs (loops) | rejected | err mean gyro -> ref | err max gyro -> ref "
        "| ref p95 | frame PSNR gyro -> ref | pano PSNR gyro -> ref (VICON) | refine s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['set']} | {r['frames']} | {r['dropout_s']:.1f} | {r['pairs']} ({r['loops']}) | {r['rejected']} "
            f"| {r['err_gyro_mean']:.2f} -> {r['err_ref_mean']:.2f} "
            f"| {r['err_gyro_max']:.2f} -> {r['err_ref_max']:.2f} "
            f"| {r['err_ref_p95']:.2f} | {r['psnr_frame_gyro']:.1f} -> {r['psnr_frame_ref']:.1f} "
            f"| {r['psnr_pano_gyro']:.1f} -> {r['psnr_pano_ref']:.1f} ({r['psnr_pano_vicon']:.1f}) "
            f"| {r['seconds']:.0f} |"
        )
    print(
        "\nIMU trajectory (all IMU samples) vs VICON, RMS deg: gyro-only -> correct_trajectory(refined frames)"
    )
    print("| set | heading RMS | total angle RMS |")
    print("|---|---|---|")
    for r in rows:
        print(
            f"| {r['set']} | {r['imu_head_gyro_rms']:.2f} -> {r['imu_head_corr_rms']:.2f} "
            f"| {r['imu_ang_gyro_rms']:.2f} -> {r['imu_ang_corr_rms']:.2f} |"
        )
    print("\nGood start (VICON + ~1 deg random-walk drift): frame error deg, before -> after")
    print("| set | drift mean -> after | drift max -> after |")
    print("|---|---|---|")
    for r in rows:
        print(
            f"| {r['set']} | {r['good_before_mean']:.2f} -> {r['good_after_mean']:.2f} "
            f"| {r['good_before_max']:.2f} -> {r['good_after_max']:.2f} |"
        )


if __name__ == "__main__":
    main()
