"""Benchmark: refinement alone on real overlapping photo sets (no IMU), against Hugin and cv2.Stitcher.

durlach_saumarkt: 25 photos (1280x960, fx = 924.5 px from Hugin's HFOV), full sphere. Rotations start at the
identity (or a rough guess: Hugin's angles plus 15 deg noise); after one global alignment the per-photo angle
to Hugin's solved orientation is reported, and the mosaic (in Hugin's frame) is compared with the same mosaic
drawn with Hugin's angles (PSNR over the common coverage). weir_1..3 + the unrelated weir_noise: the focal
lengths are unknown, so they are self-calibrated first (estimate_focals); weir_noise must be rejected. Both
sets are also given to cv2.Stitcher (PANORAMA mode) and the two results are saved side by side (PNG).

    python benchmarks/refine_photos.py [--out benchmarks/refine_out] [--skip-opencv]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from PIL import Image

from orientrack import quat, so3
from orientrack.conventions import R_BODY_CAM
from orientrack.refine import RefineOptions, fit_rotation, refine_rotations
from orientrack.refine._views import stitch_equirect
from orientrack.refine.calib import estimate_focals

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("ORIENTRACK_DATA", REPO.parent / "shared" / "data"))
DURLACH_FX_PX = 924.5
PANO_W = 2048


def hugin_table() -> dict[str, tuple[float, float, float]]:
    """Hugin yaw, pitch, roll (deg) per durlach photo, from SOURCES.txt."""
    out = {}
    for line in (DATA / "images" / "SOURCES.txt").read_text().splitlines():
        if line.startswith("overlap/durlach_saumarkt/P"):
            cols = [c.strip() for c in line.split("|")]
            y, p, r = (float(v) for v in cols[-1].split())
            out[Path(cols[0]).stem] = (y, p, r)
    return out


def hugin_to_R_world_cam(ypr_deg: np.ndarray, roll_sign: float) -> np.ndarray:
    """PanoTools yaw (right +), pitch (up +), roll -> R_world_cam (world x forward, y left, z up)."""
    y, p, r = np.deg2rad(ypr_deg).T
    Rz = so3.rot_z(-y)
    Ry = so3.exp(np.stack([0 * p, -p, 0 * p], -1))
    Rx = so3.exp(np.stack([roll_sign * r, 0 * r, 0 * r], -1))
    return Rz @ Ry @ Rx @ R_BODY_CAM


def align_global(R_est: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Best G (Procrustes) with G R_est ≈ R_ref; returns G R_est."""
    # G maps est-world to ref-world: fit on the optical axes and the x axes of every frame.
    a = np.concatenate([R_est[:, :, 2], R_est[:, :, 0]])
    b = np.concatenate([R_ref[:, :, 2], R_ref[:, :, 0]])
    G = fit_rotation(a, b)
    return G @ R_est


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    d = a.astype(float)[mask] - b.astype(float)[mask]
    return 10 * np.log10(255.0**2 / max(float(np.mean(d**2)), 1e-12))


def opencv_stitch(images: list[np.ndarray]) -> tuple[np.ndarray | None, str, float]:
    import cv2

    t0 = time.perf_counter()
    st = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
    st.setCompositingResol(0.5)
    status, pano = st.stitch([cv2.cvtColor(im, cv2.COLOR_RGB2BGR) for im in images])
    dt = time.perf_counter() - t0
    if status != cv2.Stitcher_OK:
        return None, f"status {status}", dt
    return cv2.cvtColor(pano, cv2.COLOR_BGR2RGB), "ok", dt


def side_by_side(left: np.ndarray, right: np.ndarray | None, height: int) -> np.ndarray:
    def fit(im: np.ndarray) -> np.ndarray:
        w = round(im.shape[1] * height / im.shape[0])
        return np.asarray(Image.fromarray(im).resize((w, height), Image.Resampling.LANCZOS))

    parts = [fit(left)]
    if right is not None:
        parts += [np.full((height, 8, 3), 255, np.uint8), fit(right)]
    return np.concatenate(parts, axis=1)


def crop_to_cover(mosaic: np.ndarray, cover: np.ndarray) -> np.ndarray:
    rows = np.flatnonzero(cover.any(1))
    cols = np.flatnonzero(cover.any(0))
    return mosaic[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]


def durlach(out: Path, run_opencv: bool) -> None:
    table = hugin_table()
    names = sorted(table)
    d = DATA / "images" / "overlap" / "durlach_saumarkt"
    imgs = [np.asarray(Image.open(d / f"{n}.jpg").convert("RGB")) for n in names]
    h, w = imgs[0].shape[:2]
    K = np.array([[DURLACH_FX_PX, 0, 0.5 * (w - 1)], [0, DURLACH_FX_PX, 0.5 * (h - 1)], [0, 0, 1.0]])
    ypr = np.array([table[n] for n in names])
    rng = np.random.default_rng(0)
    R_hugin = {s: hugin_to_R_world_cam(ypr, s) for s in (1.0, -1.0)}
    starts = {
        "identity": quat.identity((len(names),)),
        "rough (Hugin + 15 deg noise)": quat.multiply(
            quat.from_matrix(R_hugin[1.0]),
            quat.from_rotvec(rng.normal(0, np.deg2rad(15 / np.sqrt(3)), (25, 3))),
        ),
    }
    print(
        "\ndurlach_saumarkt: 25 photos 1280x960, fx 924.5 px, no prior; angle to Hugin after one global alignment"
    )
    print(
        "| start | feature | pairs | rejected | mean deg | median | max | roll sign | refine s | PSNR vs Hugin mosaic |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    hugin_mosaics = {s: stitch_equirect(imgs, Rh, K, PANO_W) for s, Rh in R_hugin.items()}
    best_mosaic = None
    runs = [("identity", "sift"), ("rough (Hugin + 15 deg noise)", "sift"), ("identity", "orb")]
    for start_name, feature in runs:
        opt = RefineOptions(prior_weight=0.0, feature=feature, n_features=2000, max_loops_per_frame=None)
        res = refine_rotations(imgs, starts[start_name], K, opt)
        R = quat.to_matrix(res.q_world_cam)
        ok = np.setdiff1d(np.arange(len(names)), res.rejected_frames)
        best = None
        for s, Rh in R_hugin.items():
            Ra = align_global(R[ok], Rh[ok])
            err = np.rad2deg(so3.angle(np.swapaxes(Rh[ok], -1, -2) @ Ra))
            if best is None or err.mean() < best[1].mean():
                best = (s, err, Ra)
        s, err, Ra = best
        mos, cover = stitch_equirect([imgs[i] for i in ok], Ra, K, PANO_W)
        mos_h, cov_h = hugin_mosaics[s]
        p = psnr(mos, mos_h, cover & cov_h)
        print(
            f"| {start_name} | {feature} | {len(res.pairs_used)} | {len(res.rejected_frames)} "
            f"| {err.mean():.2f} | {np.median(err):.2f} | {err.max():.2f} | {s:+.0f} | {res.seconds:.0f} "
            f"| {p:.1f} dB |",
            flush=True,
        )
        if best_mosaic is None:
            best_mosaic = mos
    out.mkdir(parents=True, exist_ok=True)
    cv_pano, status, dt = opencv_stitch(imgs) if run_opencv else (None, "skipped", 0.0)
    size = f", output {cv_pano.shape[1]}x{cv_pano.shape[0]}" if cv_pano is not None else ""
    print(f"cv2.Stitcher on durlach: {status} in {dt:.0f} s{size}")
    assert best_mosaic is not None
    Image.fromarray(side_by_side(best_mosaic, cv_pano, 600)).save(
        out / "refine_durlach_orientrack_vs_opencv.png"
    )


def weir(out: Path, run_opencv: bool) -> None:
    d = DATA / "images" / "overlap" / "weir"
    names = ["weir_1", "weir_2", "weir_noise", "weir_3"]
    imgs = [np.asarray(Image.open(d / f"{n}.jpg").convert("RGB")) for n in names]
    print(
        "\nweir_1..3 + weir_noise (order 1, 2, noise, 3): focal lengths self-calibrated, identity start, no prior"
    )
    t0 = time.perf_counter()
    f_px = estimate_focals(imgs)
    t_f = time.perf_counter() - t0
    f_fill = np.where(np.isfinite(f_px), f_px, np.nanmedian(f_px))
    Ks = np.stack(
        [
            np.array([[f, 0, 0.5 * (im.shape[1] - 1)], [0, f, 0.5 * (im.shape[0] - 1)], [0, 0, 1.0]])
            for f, im in zip(f_fill, imgs, strict=True)
        ]
    )
    hfov = [
        f"{np.rad2deg(2 * np.arctan2(0.5 * im.shape[1], f)):.1f}" for f, im in zip(f_px, imgs, strict=True)
    ]
    print(f"estimate_focals: f_px {np.round(f_px, 0).tolist()} (HFOV deg {hfov}) in {t_f:.0f} s")
    res = refine_rotations(imgs, quat.identity((4,)), Ks, RefineOptions(prior_weight=0.0))
    print(
        f"refine_rotations: pairs {res.pairs_used.tolist()}, inliers {res.inlier_counts.tolist()}, "
        f"rms px {np.round(res.rms_px, 2).tolist()}, {res.seconds:.0f} s"
    )
    ok = np.setdiff1d(np.arange(4), res.rejected_frames)
    R = quat.to_matrix(res.q_world_cam)
    yaw = [float(np.rad2deg(np.arctan2((R[0].T @ R[k][:, 2])[0], (R[0].T @ R[k][:, 2])[2]))) for k in ok]
    print(f"rejected: {[names[i] for i in res.rejected_frames]}; "
          f"yaw of each kept view relative to weir_1 (right +): {np.round(yaw, 1).tolist()}")  # fmt: skip
    # Mosaic centred on the middle view, cropped to its coverage.
    centre = R[ok[len(ok) // 2]]
    # World := the middle camera's body frame (x forward, z up), so the mosaic is centred and level.
    R_c = R_BODY_CAM @ centre.T @ R[ok]
    mos, cover = stitch_equirect([imgs[i] for i in ok], R_c, Ks[ok], 4096)
    mos = crop_to_cover(mos, cover)
    cv_pano, status, dt = opencv_stitch(imgs) if run_opencv else (None, "skipped", 0.0)
    size = f", output {cv_pano.shape[1]}x{cv_pano.shape[0]}" if cv_pano is not None else ""
    print(f"cv2.Stitcher on weir (with weir_noise): {status} in {dt:.0f} s{size}")
    out.mkdir(parents=True, exist_ok=True)
    Image.fromarray(side_by_side(mos, cv_pano, 500)).save(out / "refine_weir_orientrack_vs_opencv.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "refine_out")
    ap.add_argument("--skip-opencv", action="store_true")
    ap.add_argument("--only", choices=["durlach", "weir"], default=None)
    args = ap.parse_args()
    if args.only in (None, "weir"):
        weir(args.out, not args.skip_opencv)
    if args.only in (None, "durlach"):
        durlach(args.out, not args.skip_opencv)


if __name__ == "__main__":
    main()
