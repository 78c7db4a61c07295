"""Write a 10^6-sample IMU log and a 5000-frame camera file, for measuring peak memory of the command line.

Usage:
    python benchmarks/large_input.py DIR
    /usr/bin/time -v orientrack track DIR/imuRaw_synthetic.p --vicon DIR/viconRot_synthetic.p --out DIR/out_imu
    /usr/bin/time -v orientrack panorama DIR/cam/cam_synthetic.p --trajectory DIR/cam/truth.csv --out DIR/pano.png

The script prints the commands with the real paths. "Maximum resident set size" in the output of
/usr/bin/time -v is the peak memory.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from orientrack import io, pipeline, synth


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # 10^6 IMU samples at 100 Hz (about 2.8 hours), no camera.
    rec = synth.make_recording(synth.SynthConfig(duration_s=9999.99, cam_rate_hz=0.0, seed=1))
    files = pipeline.write_synthetic_files(rec, out)
    print(f"IMU: {len(rec.raw.t_s)} samples -> {files['imu']} ({time.perf_counter() - t0:.1f} s)")
    # 5000 camera frames of 320 x 240 at 20 Hz (250 s).
    t0 = time.perf_counter()
    rec_cam = synth.make_recording(synth.SynthConfig(duration_s=250.0, cam_rate_hz=20.0, seed=2))
    cam_files = pipeline.write_synthetic_files(rec_cam, out / "cam")
    (out / "cam" / "truth.csv").write_text(
        io.format_trajectory_csv(rec_cam.raw.t_s, rec_cam.q_world_body_true)
    )
    n_frames = len(rec_cam.camera.t_s)
    print(f"camera: {n_frames} frames -> {cam_files['cam']} ({time.perf_counter() - t0:.1f} s)")
    print("measure with:")
    print(
        f"  /usr/bin/time -v orientrack track {files['imu']} --vicon {files['vicon']} "
        f"--out {out / 'out_imu'} --force"
    )
    print(
        f"  /usr/bin/time -v orientrack panorama {cam_files['cam']} --trajectory {out / 'cam' / 'truth.csv'} "
        f"--out {out / 'pano.png'} --force"
    )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(Path(sys.argv[1]))
