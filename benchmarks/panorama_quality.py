"""Panorama quality benchmark with a known answer (see :mod:`orientrack.panorama.bench`).

Renders 320x240 frames at 20 Hz out of a real 360° photo along the VICON trajectories of ECE276A train sets,
stitches them back with VICON / gyro / PGD / GN orientations (splat and warp + feather) at 2048x1024 and
4096x2048, and scores each panorama against the photo. Writes pano_bench.md / .csv / side-by-side PNGs.

    python benchmarks/panorama_quality.py [--sets 1 2 8 9] [--sizes 2048x1024 4096x2048] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from orientrack.panorama.bench import ALL_SETS, default_sources, run_pano_bench


def check_targets(rows: list[dict]) -> list[str]:
    """Issue-5 targets on the VICON rows: warp+feather beats splat by >= 0.5 dB (2048) / 3 dB (4096), no holes."""
    out = []
    need = {"2048x1024": 0.5, "4096x2048": 3.0}
    by = {(r["set"], r["size"], r["method"]): r for r in rows if r["source"] == "vicon"}
    for (n, size, method), r in sorted(by.items()):
        if method != "warp+feather":
            continue
        s = by.get((n, size, "splat+overwrite"))
        gain = r["psnr_db"] - s["psnr_db"] if s else float("nan")
        ok_gain = gain >= need.get(size, 0.0)
        ok_holes = r["holes_px"] == 0
        out.append(
            f"set {n} {size}: warp+feather - splat = {gain:+.2f} dB (target >= {need.get(size, 0.0)}) "
            f"{'PASS' if ok_gain else 'FAIL'}; holes inside coverage {r['holes_px']} {'PASS' if ok_holes else 'FAIL'}"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    ap.add_argument("--out", type=Path, default=Path("pano_bench_out"))
    ap.add_argument("--sets", type=int, nargs="+", default=list(ALL_SETS))
    ap.add_argument("--sizes", nargs="+", default=["2048x1024", "4096x2048"])
    ap.add_argument("--sources", nargs="+", default=None, help=f"subset of {list(default_sources())}")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="set 1, 512x256, 2 Hz, 60 frames, vicon + gyro")
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes]
    sources = None
    if args.sources:
        allsrc = default_sources()
        sources = {k: allsrc[k] for k in args.sources}
    t0 = time.perf_counter()

    def progress(stage: str, done: int, total: int) -> None:
        print(f"  [{stage}] {done}/{total}  {time.perf_counter() - t0:6.0f} s", flush=True)

    res = run_pano_bench(
        args.data,
        args.out,
        quick=args.quick,
        sets=None if args.quick else args.sets,
        sizes=None if args.quick else sizes,
        sources=sources,
        max_frames=args.max_frames,
        progress=progress,
    )
    print(res.to_markdown())
    for line in check_targets(res.rows):
        print(line)
    print(f"wrote {', '.join(str(f) for f in res.files)} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
