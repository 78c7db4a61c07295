"""Leave-one-out study of the calibration learned from motion capture (ECE276A train sets 1-9).

For each set, fit on the other eight, then report on the held-out set: the gyro-rate residual (VICON window
increments vs calibrated gyro, rad/s; datasheet for comparison), and the scores of gyro-only integration with
dropouts held (no rotation across a lock-up) and, with --solver gn, of the GN solver, under the learned and the
datasheet calibration. Scoring uses the learned R_body_vicon and median clock offset, never the held-out set's
own ground truth for anything but the scores (heading offsets are fitted by the score, as documented).

Usage: python benchmarks/loo_calibration.py [--solver gyro|gn] [--no-bias] [--offset median|est] [--world-up]
       [--still 0.3] [--sets 1,2,...]
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import numpy as np

from orientrack import so3
from orientrack.calibration import apply_calibration, calibrate_datasheet
from orientrack.calibration_fit import (
    calibration_from_learned,
    estimate_clock_offset,
    fit_calibration,
    gyro_rate_residual,
)
from orientrack.dropouts import detect_gyro_dropouts, dropout_mask
from orientrack.evaluate import score_trajectory
from orientrack.io import load_imu, load_vicon

REPO = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("ORIENTRACK_DATA", REPO / ".." / "shared" / "data")) / "ece276a" / "trainset"


def _track(imu, mask, solver: str, estimate_bias: bool = True):
    from orientrack.trajectory import SolverOptions, integrate_gyro, solve

    if solver == "gyro":
        return integrate_gyro(imu.t_s, imu.omega_body_rad_s, dropout_mask=mask)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = SolverOptions(estimate_bias=estimate_bias)
        return solve(imu, solver="gn", options=opts, dropout_mask=mask).q_world_body


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--solver", default="gyro", choices=["gyro", "gn"])
    ap.add_argument("--world-up", action="store_true")
    ap.add_argument("--still", type=float, default=0.3)
    ap.add_argument("--sets", default="1,2,3,4,5,6,7,8,9")
    ap.add_argument("--no-bias", action="store_true", help="GN without the gyro-bias state (diagnostic)")
    ap.add_argument(
        "--offset",
        default="median",
        choices=["median", "est"],
        help="clock offset for scoring: the learned median, or estimated per held-out set from its own VICON "
        "(an evaluation-time alignment like the heading offset)",
    )
    args = ap.parse_args()
    sets = [int(s) for s in args.sets.split(",")]
    recs = {
        i: (load_imu(DATA / "imu" / f"imuRaw{i}.p"), load_vicon(DATA / "vicon" / f"viconRot{i}.p"))
        for i in range(1, 10)
    }
    hdr = (
        f"{'set':>3} {'fit s':>6} {'rate res':>8} {'ds res':>7} | {args.solver + ' learned: rms':>18} {'tilt':>5} "
        f"{'head':>5} {'seg':>5} | {'datasheet: rms':>14} {'tilt':>5} {'head':>5} {'seg':>5}"
    )
    print(hdr)
    rows = []
    for i in sets:
        train = [recs[j] for j in range(1, 10) if j != i]
        t0 = time.perf_counter()
        L = fit_calibration(train, fit_world_up=args.world_up, still_rate_rad_s=args.still)
        fit_s = time.perf_counter() - t0
        raw, truth = recs[i]
        offset = L.clock_offset_s if args.offset == "median" else estimate_clock_offset(raw, truth, L)
        res = gyro_rate_residual(L, raw, truth, clock_offset_s=offset)
        drops = detect_gyro_dropouts(raw)
        mask = dropout_mask(raw.t_s.shape[0], drops)
        out = []
        for cal in (calibration_from_learned(L, raw), calibrate_datasheet(raw)):
            imu = apply_calibration(raw, cal)
            q = _track(imu, mask, args.solver, not args.no_bias)
            sc = score_trajectory(
                imu.t_s,
                q,
                truth,
                clock_offset_s=offset,
                R_body_truth=L.R_body_vicon,
                dropouts=drops,
            )
            out.append(sc)
        a, d = out
        rows.append((i, res["rms_rad_s"], a, d))
        print(
            f"{i:>3} {fit_s:6.2f} {res['rms_rad_s']:8.4f} {res['datasheet_rms_rad_s']:7.4f} | {a.rms_deg:18.2f} "
            f"{a.tilt_rms_deg:5.2f} {a.rms_heading_aligned_deg:5.2f} {a.rms_segment_aligned_deg:5.2f} | "
            f"{d.rms_deg:14.2f} {d.tilt_rms_deg:5.2f} {d.rms_heading_aligned_deg:5.2f} {d.rms_segment_aligned_deg:5.2f}"
            f"   gyro x{np.round(L.gyro_scale_ratio, 3)} acc {np.round(1e3 * L.acc_sensitivity_v_per_g, 1)} mV/g "
            f"R_bv {np.round(np.rad2deg(so3.log(L.R_body_vicon)), 2)} deg"
        )
    for name, k in (("median", np.median), ("mean", np.mean)):
        a = [r[2] for r in rows]
        print(
            f"{name:>6}: rate res {k([r[1] for r in rows]):.4f} rad/s; learned rms {k([s.rms_deg for s in a]):.2f} "
            f"tilt {k([s.tilt_rms_deg for s in a]):.2f} head {k([s.rms_heading_aligned_deg for s in a]):.2f} "
            f"seg {k([s.rms_segment_aligned_deg for s in a]):.2f} deg"
        )


if __name__ == "__main__":
    main()
