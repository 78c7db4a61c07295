"""Calibrated logs whose gyro still carries a bias: the ECE276A train sets as CSV logs with a constant rate added.

Each set is exported as a user's calibrated log would come: rates in rad/s and specific force in g (the shipped
calibration's scales applied per axis, gyro bias removed), and the VICON as a reference CSV on the IMU's clock. A
constant rate b is then added to every gyro axis (b = 0, 0.01, 0.03, 0.1 rad/s: a MEMS gyro's turn-on bias is often
0.01-0.05 rad/s), and ``orientrack track LOG.csv --truth mocap.csv --align-truth`` runs on it. The solver has to
find b, at the recording's rests (its zero-rate pseudo-measurement) and from the accelerometer; the truth alignment
fits it beside the body rotation. Printed: GN's segment-aligned and tilt RMS per set and bias, and the medians.

    python benchmarks/csv_gyro_bias.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from orientrack import calibration, calibration_fit, io, pipeline, quat
from orientrack.data import ImuSamples

SETS = range(1, 10)
BIASES = (0.0, 0.01, 0.03, 0.1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    args = ap.parse_args()
    root = args.data / "ece276a/trainset"
    learned = calibration_fit.load_calibration(calibration_fit.resolve_calibration_path("ece276a"))
    table: dict[int, list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in SETS:
            raw = io.load_imu(root / f"imu/imuRaw{i}.p")
            cal = calibration_fit.calibration_from_learned(learned, raw)
            # Per-axis scales only (a sub-degree misalignment left in): each logged axis is then one sensor axis,
            # whose quantisation steps show the lock-ups (dropouts.detect_stuck_gyro).
            G = np.diag(np.diag(cal.gyro_matrix_rad_s_per_count))
            imu = calibration.apply_calibration(raw, replace(cal, gyro_matrix_rad_s_per_count=G))
            vicon = io.load_vicon(root / f"vicon/viconRot{i}.p")
            ok = np.isfinite(vicon.R_world_body).all(axis=(1, 2))
            mocap = Path(tmp) / f"mocap{i}.csv"
            q = quat.from_matrix(vicon.R_world_body[ok])
            mocap.write_text(io.format_trajectory_csv(vicon.t_s[ok] + learned.clock_offset_s, q))
            table[i] = []
            for b in BIASES:
                log = Path(tmp) / f"imu{i}_{b}.csv"
                log.write_text(
                    io.format_imu_csv(ImuSamples(imu.t_s, imu.omega_body_rad_s + b, imu.acc_body_g))
                )
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    out = pipeline.track(log, mocap, config=pipeline.TrackConfig(align_truth=True))
                gn = out.metrics["gn"]
                table[i].append((gn["rms_segment_aligned_deg"], gn["tilt_rms_deg"]))
    print("GN on CSV logs with a gyro bias b added; segment-aligned / tilt RMS, deg")
    print("set " + "".join(f"{f'b = {b} rad/s':>18}" for b in BIASES))
    for i, row in table.items():
        print(f"{i:>3} " + "".join(f"{f'{s:.2f} / {t:.2f}':>18}" for s, t in row))
    med = [
        (np.median([table[i][k][0] for i in SETS]), np.median([table[i][k][1] for i in SETS]))
        for k in range(4)
    ]
    print("med " + "".join(f"{f'{s:.2f} / {t:.2f}':>18}" for s, t in med))


if __name__ == "__main__":
    main()
