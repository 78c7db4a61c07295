"""A rate calibration learned from CSV logs, checked leave-one-out on the ECE276A train sets.

Each set is exported as a user with another IMU would have it: the IMU in rad/s and g with the datasheet's scales
(the ADC stage of ``orientrack.calibration``), the gyro's biases from the static interval and the accelerometer's
at its datasheet zero-g level, the VICON as a reference CSV with its own stamps. For each set, a rate calibration
(``orientrack calibrate`` on CSV logs) is fitted on the other eight, and ``orientrack track`` runs on the set with
and without it; GN's scores are printed beside each other, with the fitted gyro scale factors and accelerometer
scales, and the medians over the sets.

    python benchmarks/rate_calibration_ece276a.py [--data ../shared/data] [--out DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import io as _io
import json
import os
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from orientrack import calibration, io, quat
from orientrack.cli import main as cli

SETS = range(1, 10)
ZERO_G_COUNTS = 511.5  # ADXL335 zero-g output, Vs / 2, in counts of a 10-bit ADC at Vref = Vs = 3.3 V
KEYS = ("rms_deg", "rms_heading_aligned_deg", "rms_segment_aligned_deg", "tilt_rms_deg")


def _export(data: Path, out: Path) -> dict[int, tuple[Path, Path]]:
    files = {}
    for i in SETS:
        raw = io.load_imu(data / f"ece276a/trainset/imu/imuRaw{i}.p")
        ds = calibration.calibrate_datasheet(raw)
        # The accelerometer at its datasheet zero-g level (ratiometric, half the 3.3 V supply: 511.5 counts; x and
        # y are sign-flipped in this layout), not at the static interval's: those biases make the start read
        # level, which discards the rig's initial tilt (set 4 starts 1.7 deg off level) where another IMU's log
        # keeps it.
        ds = replace(ds, acc_bias_counts=np.array([-ZERO_G_COUNTS, -ZERO_G_COUNTS, ZERO_G_COUNTS]))
        imu = calibration.apply_calibration(raw, ds)
        vicon = io.load_vicon(data / f"ece276a/trainset/vicon/viconRot{i}.p")
        q = np.full((len(vicon.t_s), 4), np.nan)
        ok = np.isfinite(vicon.R_world_body).all(axis=(1, 2))
        q[ok] = quat.from_matrix(vicon.R_world_body[ok])
        imu_csv, truth_csv = out / f"imu{i}.csv", out / f"vicon{i}.csv"
        imu_csv.write_text(io.format_imu_csv(imu))
        text = io.format_trajectory_csv(vicon.t_s, np.nan_to_num(q, nan=0.0))
        lines = text.splitlines()  # lost frames as nan rows
        for k in np.flatnonzero(~ok):
            lines[k + 1] = f"{vicon.t_s[k]:.6f},nan,nan,nan,nan"
        truth_csv.write_text("\n".join(lines) + "\n")
        files[i] = (imu_csv, truth_csv)
    return files


def _quiet(argv: list[str]) -> None:
    with contextlib.redirect_stdout(_io.StringIO()):
        status = cli(argv)
    if status != 0:
        raise SystemExit(f"orientrack {' '.join(argv)} failed with status {status}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    ap.add_argument("--out", type=Path, default=None, help="keep the exported files and outputs here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        files = _export(args.data, out)
        header = [
            "set",
            *(f"{k} (datasheet)" for k in KEYS),
            *(f"{k} (rate cal.)" for k in KEYS),
            "gyro scales",
            "acc scales",
        ]
        print("| " + " | ".join(header) + " |")
        print("|" + "---|" * len(header))
        rows: list[list[float]] = []
        for i in SETS:
            others = [j for j in SETS if j != i]
            cal = out / f"cal_without_{i}.json"
            argv = ["calibrate", "--out", str(cal), "--force"]
            for j in others:
                argv += ["--imu", str(files[j][0]), "--truth", str(files[j][1])]
            _quiet(argv)
            row = [str(i)]
            for extra in ([], ["--calibration", str(cal)]):
                run = out / f"set{i}_{'cal' if extra else 'ds'}"
                _quiet(
                    [
                        "track",
                        str(files[i][0]),
                        "--truth",
                        str(files[i][1]),
                        *extra,
                        "--out",
                        str(run),
                        "--force",
                    ]
                )
                gn = json.loads((run / "metrics.json").read_text())["gn"]
                row += [f"{gn[k]:.2f}" for k in KEYS]
            d = json.loads(cal.read_text())
            row.append(", ".join(f"{x:.3f}" for x in d["gyro_scale_factors"]))
            row.append(", ".join(f"{x:.3f}" for x in d["acc_scale"]))
            rows.append([float(x) for x in row[1 : 1 + 2 * len(KEYS)]])
            print("| " + " | ".join(row) + " |", flush=True)
        med = np.median(np.array(rows), axis=0)
        print("| **median** | " + " | ".join(f"{x:.2f}" for x in med) + " | | |")


if __name__ == "__main__":
    main()
