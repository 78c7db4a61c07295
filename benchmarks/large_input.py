"""Write a 10^6-sample IMU log and a 5000-frame camera file, for measuring peak memory of the command line.

Usage:
    python benchmarks/large_input.py DIR
    python benchmarks/large_input.py --load-peak DIR/cam/cam_synthetic.p
    /usr/bin/time -v orientrack track DIR/imuRaw_synthetic.p --vicon DIR/viconRot_synthetic.p --out DIR/out_imu
    /usr/bin/time -v orientrack panorama DIR/cam/cam_synthetic.p --trajectory DIR/cam/truth.csv --out DIR/pano.png

The script prints the commands with the real paths. "Maximum resident set size" in the output of
/usr/bin/time -v is the peak memory. ``--load-peak FILE`` prints the peak resident memory and time of loading one
file, with ``safe_pickle_load``, with ``load_camera`` and with ``load_camera(stream=True)`` (its frames iterated),
each in a fresh process.
"""

from __future__ import annotations

import subprocess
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


_LOAD_PEAK = """
import resource, sys, time
from orientrack.io import load_camera, safe_pickle_load
t0 = time.perf_counter()
{call}
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"{label:<28} peak RSS {{peak:7.0f}} MiB  {{time.perf_counter() - t0:5.2f}} s")
"""


def load_peak(path: Path) -> None:
    """Peak memory of loading ``path`` with each loader, each in a fresh interpreter (the stream: its frames read
    too, one after another, as the panorama reads them)."""
    print(f"{path}: {path.stat().st_size / 2**20:.0f} MiB")
    for label, call in (
        ("safe_pickle_load", "safe_pickle_load(sys.argv[1])"),
        ("load_camera", "load_camera(sys.argv[1])"),
        ("load_camera(stream=True)", "for f in load_camera(sys.argv[1], stream=True).images: pass"),
    ):
        code = _LOAD_PEAK.format(call=call, label=label)
        subprocess.run([sys.executable, "-c", code, str(path)], check=True)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--load-peak":
        load_peak(Path(sys.argv[2]))
    elif len(sys.argv) == 2:
        main(Path(sys.argv[1]))
    else:
        sys.exit(__doc__)
