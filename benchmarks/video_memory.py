"""Memory of a panorama from a video: its frames streamed (what ``orientrack panorama`` does) or loaded first.

Renders 320x240 frames at 20 Hz out of the Rhein 3 equirect photo along the VICON trajectories of ECE276A sets
1, 2, 8 and 9 (as ``panorama_speed.py``), writes them as an MJPG AVI and their orientations as a trajectory CSV,
then stitches a 4096 x 2048 warp + feather panorama from the video in a fresh process per mode:

* ``stream``: ``io.load_camera(video, stream=True)``, the frames decoded while the panorama is stitched (the CLI),
* ``in memory``: ``io.load_camera(video)``, every frame decoded into one array first (before session 13).

Prints each process's wall time, peak RSS and the panorama's checksum (the same in both).

    python benchmarks/video_memory.py [--frames 4000] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MODES = ("stream", "in memory")


def _child(video: Path, traj_csv: Path, mode: str) -> None:
    from orientrack import io, pipeline

    t0 = time.perf_counter()
    frames = io.load_camera(video, stream=mode == "stream", max_array_bytes=1 << 40)
    traj = io.load_trajectory_csv(traj_csv)
    config = pipeline.TrackConfig(projection="equirect", time_rule="slerp")
    res = pipeline.build_panorama(frames, traj, config, extent="full", size=(4096, 2048))
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    digest = hashlib.sha256(res.image.tobytes()).hexdigest()[:12]
    print(
        f"{mode:<10} {res.n_frames:5d} frames  wall {wall:6.1f} s  peak RSS {rss:6.0f} MiB  "
        f"coverage {res.coverage.mean():.3f}  image sha256 {digest}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--child", nargs=3, metavar=("VIDEO", "TRAJ", "MODE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(Path(args.child[0]), Path(args.child[1]), args.child[2])
        return

    import cv2
    from _data import stitch_scene

    from orientrack import io
    from orientrack.panorama import camera_from_fov, render_frames_from_equirect

    photo, q_all = stitch_scene(args.data, args.frames)
    t_s = np.arange(len(q_all)) / 20.0
    cam = camera_from_fov(320, 240)
    with tempfile.TemporaryDirectory() as tmp:
        video, traj = Path(tmp) / "rig.avi", Path(tmp) / "traj.csv"
        traj.write_text(io.format_trajectory_csv(t_s, q_all))
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (320, 240))
        t0 = time.perf_counter()
        for k0 in range(0, len(q_all), 200):  # rendered and written 200 at a time
            for img in render_frames_from_equirect(photo, q_all[k0 : k0 + 200], cam):
                writer.write(np.ascontiguousarray(img[..., ::-1]))
        writer.release()
        size_mib = video.stat().st_size / 2**20
        print(
            f"wrote {len(q_all)} frames 320x240 (MJPG AVI, {size_mib:.0f} MiB; "
            f"{len(q_all) * 320 * 240 * 3 / 2**20:.0f} MiB decoded) in {time.perf_counter() - t0:.1f} s"
        )
        for mode in MODES:
            subprocess.run([sys.executable, __file__, "--child", str(video), str(traj), mode], check=True)


if __name__ == "__main__":
    main()
