"""Panoramas from frames through a lens: resampled to the pinhole of the frame's own size (before session 13), or
sampled as they are through the lens (what ``panorama`` does now), or taken as pinhole frames (no lens model), by
PSNR against the scene.

640 x 480 frames are rendered at 4 Hz along the VICON trajectory of ECE276A set 1 out of the real 360-degree photo
``huginsample_rhein3_rodenkirchen.jpg``, Lanczos-downsampled to the lenses' density at the centre (a camera's
frames are band-limited at their pixel pitch), through four lenses: radial-tangential k1 -0.3, k2 0.08 (fx 400);
fisheyes of 137 x 103, 167 x 125 and 190 x 142 degrees (fx 269, 220, 193; the last two see past 90 degrees at
their corners or edges, which no pinhole holds). Each is stitched (warp + feather) into 1024 x 512 and 2048 x 1024
equirects and scored against the photo Lanczos-downsampled to each, over the panorama's coverage and over the
pixels both lens-model panoramas cover; seconds include resampling the frames. At 1024 x 512 the radtan frames are
2.2-2.5 times as fine as the panorama: the warp blurs them first (``panorama.prefilter``), each by its own focal
length.

    python benchmarks/lens_frames.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np
from PIL import Image

from orientrack import pipeline
from orientrack.data import CameraFrames, Trajectory
from orientrack.panorama import (
    Camera,
    frame_orientations,
    psnr,
    render_frames_from_equirect,
    stitch,
    undistort_frames,
)
from orientrack.panorama.bench import _truth

SIZES = ((1024, 512), (2048, 1024))
LENSES = (
    ("radtan k1 -0.3", Camera(640, 480, 400.0, 400.0, 319.5, 239.5), (-0.3, 0.08), "radtan"),
    (
        "fisheye 137 deg",
        Camera(640, 480, 268.6, 268.6, 319.5, 239.5),
        (0.05, -0.02, 0.004, -0.001),
        "fisheye",
    ),
    ("fisheye 167 deg", Camera(640, 480, 220.0, 220.0, 319.5, 239.5), (0.02, -0.01), "fisheye"),
    ("fisheye 190 deg", Camera(640, 480, 193.0, 193.0, 319.5, 239.5), (0.0,), "fisheye"),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    args = ap.parse_args()
    Image.MAX_IMAGE_PIXELS = None
    with Image.open(args.data / "images/equirect/huginsample_rhein3_rodenkirchen.jpg") as im:
        photo = im.convert("RGB")
    t, q = _truth(args.data, 1)
    t_cam = np.arange(t[0], t[-1], 0.25)
    q_cam = frame_orientations(t_cam, t, q, "slerp")
    traj = Trajectory(t, q, "vicon")
    print(f"{len(t_cam)} frames 640x480 along set 1's VICON (warp + feather)")
    print(
        f"{'panorama':<10} {'lens':<16} {'frames as':<26} {'fx px':>6} {'coverage':>8} {'PSNR dB':>8} "
        f"{'both see':>8}  seconds"
    )
    for name, cam, dist, model in LENSES:
        w_scene = 2 * int(round(math.pi * cam.fx))
        scene = np.asarray(photo.resize((w_scene, w_scene // 2), Image.Resampling.LANCZOS))
        frames = render_frames_from_equirect(scene, q_cam, cam, distortion=dist, distortion_model=model)
        t0 = time.perf_counter()
        pin_frames, pin = undistort_frames(frames, cam, dist, model)
        t_pin = time.perf_counter() - t0  # the resampling, counted in each of its rows
        config = pipeline.TrackConfig(
            intrinsics=(cam.fx, cam.fy, cam.cx, cam.cy),
            distortion=dist,
            distortion_model=model,
            projection="equirect",
            time_rule="slerp",
        )
        for size in SIZES:
            ref = np.asarray(photo.resize(size, Image.Resampling.LANCZOS))
            kw = {
                "projection": "equirect",
                "extent": "full",
                "size": size,
                "method": "warp",
                "blend": "feather",
            }
            rows = {}
            t0 = time.perf_counter() - t_pin
            rows["own-size pinhole (before)"] = (
                stitch(pin_frames, q_cam, pin, **kw),
                pin.fx,
                time.perf_counter() - t0,
            )
            t0 = time.perf_counter()
            now = pipeline.build_panorama(CameraFrames(t_cam, frames), traj, config, extent="full", size=size)
            rows["through the lens (now)"] = (now, cam.fx, time.perf_counter() - t0)
            t0 = time.perf_counter()
            rows["pinhole (no lens model)"] = (
                stitch(frames, q_cam, cam, **kw),
                cam.fx,
                time.perf_counter() - t0,
            )
            both = rows["own-size pinhole (before)"][0].coverage & now.coverage
            for label, (res, fx, sec) in rows.items():
                print(
                    f"{size[0]}x{size[1]:<5} {name:<16} {label:<26} {fx:6.1f} {res.coverage.mean():8.3f} "
                    f"{psnr(res.image, ref, res.coverage):8.2f} {psnr(res.image, ref, both):8.2f}  {sec:6.1f}"
                )


if __name__ == "__main__":
    main()
