"""Panorama stitching speed: camera pixels per second for splat and warp, 320x240 frames into 4096x2048.

Frames are rendered once (before timing) from the Rhein 3 equirect photo along the VICON trajectories of
ECE276A sets 1 and 2 at 20 Hz (2000 frames by default), then stitched with

* splat + overwrite (NumPy; the original method),
* warp + feather, warp + average and warp + multiband with OpenCV's remap (the ``refine`` extra), OpenCV limited
  to one thread,
* warp + feather in pure NumPy (on a subset, once: it is the slow fallback).

Prints wall and CPU seconds, camera megapixels per second (best of --repeat runs), the peak RSS of the process
and the load average before and after. Threads are pinned to one (OpenCV, OpenMP, OpenBLAS).

The host's speed can change by 1.6x between minutes, so the splat (fixed NumPy work) is the yardstick: the
configurations run in turn within each repeat (splat, the three warps), and the last line gives
the warp + feather / splat throughput ratio of each repeat, from runs a few seconds apart.

    python benchmarks/panorama_speed.py [--frames 2000] [--numpy-frames 200] [--repeat 1] [--data ../shared/data]
"""

# ruff: noqa: E402 - the thread variables must be set before NumPy is imported
from __future__ import annotations

import argparse
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core: before NumPy loads its BLAS

import resource
import time
from pathlib import Path

from _data import stitch_scene

from orientrack.panorama import camera_from_fov, render_frames_from_equirect, stitch


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--numpy-frames", type=int, default=200)
    ap.add_argument("--size", type=int, nargs=2, default=(4096, 2048))
    ap.add_argument("--repeat", type=int, default=1, help="runs per configuration; the best is printed")
    args = ap.parse_args()
    print(f"load average at start {_load()} ({os.cpu_count()} cores)")

    photo, q_all = stitch_scene(args.data, args.frames)
    cam = camera_from_fov(320, 240)
    t0 = time.perf_counter()
    frames = render_frames_from_equirect(photo, q_all, cam)
    print(f"rendered {len(frames)} frames 320x240 in {time.perf_counter() - t0:.1f} s")
    size = tuple(args.size)

    runs: dict[str, list[tuple[int, float, float, float, str]]] = {}

    def run(label: str, k: int, **kw) -> None:
        w0, c0 = time.perf_counter(), time.process_time()
        res = stitch(frames[:k], q_all[:k], cam, projection="equirect", extent="full", size=size, **kw)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        runs.setdefault(label, []).append((k, wall, cpu, res.coverage.mean(), res.meta["backend"]))

    try:
        import cv2

        cv2.setNumThreads(1)
        have_cv2 = True
    except ImportError:
        have_cv2 = False
    splat, feather = "splat + overwrite (numpy)", "warp + feather (opencv, 1 thr)"
    for _ in range(max(1, args.repeat)):
        run(splat, args.frames, method="splat", blend="overwrite")
        if have_cv2:
            run(feather, args.frames, method="warp", blend="feather", backend="opencv")
            run(
                "warp + average (opencv, 1 thr)",
                args.frames,
                method="warp",
                blend="average",
                backend="opencv",
            )
            run(
                "warp + multiband (opencv, 1 thr)",
                args.frames,
                method="warp",
                blend="multiband",
                backend="opencv",
            )
    # The NumPy fallback is not a speed target: once.
    run("warp + feather (numpy)", min(args.frames, args.numpy_frames), method="warp", blend="feather",
        backend="numpy")  # fmt: skip
    for label, rows in runs.items():
        k, _, _, coverage, backend = rows[0]
        wall, cpu = min(r[1] for r in rows), min(r[2] for r in rows)
        px = k * cam.width * cam.height
        print(
            f"{label:<32} {k:5d} frames  wall {wall:7.2f} s  cpu {cpu:7.2f} s  "
            f"{px / wall / 1e6:6.2f} Mpx/s (wall)  {px / cpu / 1e6:6.2f} Mpx/s (cpu)  "
            f"coverage {coverage:.3f}  backend {backend}"
        )
    if have_cv2:
        ratios = " ".join(f"{s[1] / f[1]:.3f}" for s, f in zip(runs[splat], runs[feather], strict=True))
        print(f"warp + feather / splat throughput, per repeat: {ratios}")
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {rss_mib:.0f} MiB (frames in memory: {frames.nbytes / 2**20:.0f} MiB)")
    print(f"load average at end {_load()}")


if __name__ == "__main__":
    main()
