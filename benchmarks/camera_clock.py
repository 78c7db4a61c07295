"""The camera's clock found from its frames (``--time-offset-s auto``) on real motion and a real gyro.

For ECE276A sets 1, 2, 8 and 9, frames of 320x240 at 20 Hz (60 x 45 deg) are rendered out of the Rhein 3 equirect
photo along the set's VICON orientations (slerped), then stamped from 0, as a video's clock would. The offset is
estimated (a) against the VICON trajectory's rates (``refine.clock.trajectory_rates``), whose clock the frames are
on: the true offset is the first frame's VICON time; and (b) by ``track IMU --cam FRAMES --calibration ece276a
--time-offset-s auto`` against the calibrated gyro, on the IMU's clock: the true offset is the first frame's VICON
time minus the set's VICON-minus-IMU clock offset of the shipped calibration (fitted on all nine sets). Printed per
set: the pairs used (and, after a slash, those left out as wild), the correlation and the error of each estimate,
in ms. A last column checks that calibration offset the same way, without frames: the VICON's own rates
(``trajectory_rates``, 50 ms apart, its marker-swap glitches in) against the calibrated gyro's
(``refine.clock.offset_from_rates``), as the difference from the calibration's, in ms.

    python benchmarks/camera_clock.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from orientrack import dropouts, io, pipeline
from orientrack.panorama import camera_from_fov, frame_orientations, render_frames_from_equirect
from orientrack.panorama.bench import _load_photo, _resize, _truth
from orientrack.pipeline.tracking import _gyro_rates
from orientrack.refine.clock import estimate_time_offset, offset_from_rates, trajectory_rates

SETS = (1, 2, 8, 9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    args = ap.parse_args()
    photo = _resize(
        _load_photo(args.data / "images/equirect/huginsample_rhein3_rodenkirchen.jpg"), (2048, 1024)
    )
    cam = camera_from_fov(320, 240)
    learned = pipeline.read_calibration("ece276a")
    head = f"{'set':>3} {'frames':>6} {'vs VICON: pairs':>15} {'corr':>6} {'err ms':>7}"
    print(
        f"{head}   {'vs gyro: pairs':>14} {'corr':>6} {'err ms':>7}   {'VICON vs gyro: corr':>19} {'ms':>6}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for n in SETS:
            t_v, q_v = _truth(args.data, n)
            t_cam = np.arange(t_v[0], t_v[-1], 0.05)
            frames = render_frames_from_equirect(photo, frame_orientations(t_cam, t_v, q_v, "slerp"), cam)
            stamps = t_cam - t_cam[0]
            est = estimate_time_offset(frames, stamps, cam.K, t_v, q_world_body=q_v)
            err_vicon = 1e3 * (est.offset_s - t_cam[0])
            path = Path(tmp) / f"cam{n}.p"
            io.save_camera_pickle(path, frames, stamps)
            imu = args.data / f"ece276a/trainset/imu/imuRaw{n}.p"
            config = pipeline.TrackConfig(calibration_path="ece276a", time_offset_auto=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out = pipeline.track(imu, None, path, config)
            gyro = out.metrics["camera_time_offset"]
            true_imu = t_cam[0] - float(learned.clock_offsets_s[n - 1])
            err_gyro = 1e3 * (gyro["time_offset_s"] - true_imu)
            check = _vicon_against_gyro(imu, t_v, q_v)
            err_check = 1e3 * (check.offset_s + float(learned.clock_offsets_s[n - 1]))
            pairs = f"{est.pairs}/{est.pairs_left_out}"
            pairs_gyro = f"{gyro['pairs']}/{gyro['pairs_left_out']}"
            print(
                f"{n:>3} {len(t_cam):>6} {pairs:>15} {est.correlation:6.3f} {err_vicon:7.2f}   "
                f"{pairs_gyro:>14} {gyro['correlation']:6.3f} {err_gyro:7.2f}   {check.correlation:19.3f} "
                f"{err_check:6.2f}",
                flush=True,
            )


def _vicon_against_gyro(imu_path: Path, t_v: np.ndarray, q_v: np.ndarray):  # noqa: ANN202
    """The offset putting the VICON's times on the IMU's clock from the two rate magnitudes (no frames)."""
    rec = pipeline.load_recording(imu_path, None, pipeline.TrackConfig(calibration_path="ece276a"))
    mask = dropouts.dropout_mask(len(rec.imu.t_s), rec.gyro_invalid)
    t_mid, omega = _gyro_rates(rec.imu, mask, rec.gyro_timing)  # as track --time-offset-s auto takes them
    t_r, rate = trajectory_rates(t_v, q_v, 0.05)
    ok = np.isfinite(rate)
    return offset_from_rates(t_r[ok][::2], rate[ok][::2], 0.05, t_mid, omega_rad_s=omega)


if __name__ == "__main__":
    main()
