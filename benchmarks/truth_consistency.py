"""Where the VICON truth of the ECE276A train sets turns in a way the IMU's own gyro does not.

For each set, the calibration is fitted on the other train sets (as in ``orientrack bench``), the truth is put
on the IMU clock (learned offset, slerp) and into the IMU body frame (learned R_body_vicon), and over
consecutive windows the truth's rotation is compared with the integrated calibrated gyro
(:func:`orientrack.truth_check.truth_gyro_disagreement`; windows with a gyro dropout are skipped). Over half a
second the gyro's own error is about a tenth of a degree plus a small fraction of the turn (scale), and a
sub-sample clock misalignment adds up to the turn over one sample at each end, so a window that disagrees by
more than ``--flag-deg`` plus ``--turn-allowance`` times the gyro's turn plus those end turns is one where the
truth moved without the IMU: no IMU-only estimate can follow it there, or after it until the truth
comes back. With --estimate the script also runs the GN solver (the "learned" preset, as the bench does) and prints
its tilt error per window around each flagged one.

Usage: python benchmarks/truth_consistency.py [--sets 1,2,...] [--window 0.5] [--flag-deg 1.0]
       [--turn-allowance 0.02] [--estimate]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from _data import DATA

from orientrack import (
    calibration,
    calibration_fit,
    dropouts,
    evaluate,
    io,
    quat,
    so3,
    trajectory,
    truth_check,
)
from orientrack.presets import preset_options


def _load(n: int):  # noqa: ANN202 - (raw, truth, dropout intervals)
    root = DATA / "ece276a" / "trainset"
    raw = io.load_imu(root / "imu" / f"imuRaw{n}.p")
    truth = io.load_vicon(root / "vicon" / f"viconRot{n}.p")
    return raw, truth, list(dropouts.detect_gyro_dropouts(raw))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default="1,2,3,4,5,6,7,8,9")
    ap.add_argument("--window", type=float, default=0.5, help="window length, s")
    ap.add_argument(
        "--flag-deg",
        type=float,
        default=float(np.degrees(truth_check.TRUTH_CHECK_MIN_RAD)),
        help="disagreement always allowed, deg",
    )
    ap.add_argument(
        "--turn-allowance",
        type=float,
        default=truth_check.TRUTH_CHECK_TURN_ALLOWANCE,
        help="disagreement allowed per degree the gyro turns",
    )
    ap.add_argument("--estimate", action="store_true", help="also print the GN solver's tilt error")
    args = ap.parse_args()
    wanted = [int(s) for s in args.sets.split(",")]
    loaded = {n: _load(n) for n in range(1, 10)}
    print(
        f"window {args.window} s; flagged (*): disagreement > {args.flag_deg} deg + {args.turn_allowance} x the "
        "gyro's turn + its turn over one sample at each end; calibration fitted on the other train sets"
    )
    for n in wanted:
        raw, truth, intervals = loaded[n]
        others = [m for m in loaded if m != n]
        learned = calibration_fit.fit_calibration(
            [(loaded[m][0], loaded[m][1]) for m in others], [loaded[m][2] for m in others]
        )
        imu = calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
        # The truth as the scores see it: on the regularised, levelled grid, detected glitches left out.
        scored = truth_check.truth_without_glitches(calibration_fit.truth_for_scoring(truth, learned))
        R_true, valid = evaluate.align_truth(
            imu.t_s, scored, float(learned.clock_offset_s), interpolate=calibration_fit.TRUTH_SLERPED
        )
        R_true = R_true @ np.asarray(learned.R_body_vicon).T
        mask = dropouts.dropout_mask(len(imu.t_s), intervals) if intervals else np.zeros(len(imu.t_s), bool)
        check = truth_check.truth_gyro_disagreement(
            imu.t_s, imu.omega_body_rad_s, R_true, valid, window_s=args.window, invalid=mask
        )
        a, b = check.start, check.end
        deg, gyro_turn = np.degrees(check.disagreement_rad), np.degrees(check.gyro_turn_rad)
        t = imu.t_s - imu.t_s[0]
        flagged = np.flatnonzero(
            truth_check.flag_truth_windows(check, np.radians(args.flag_deg), args.turn_allowance)
        )
        ok = np.isfinite(deg)
        print(
            f"set {n}: {ok.sum()} windows, disagreement median {np.median(deg[ok]):.2f} deg, "
            f"95th percentile {np.percentile(deg[ok], 95):.2f}, {len(flagged)} flagged"
            + (
                f", dropouts at {', '.join(f'{t[s]:.2f}-{t[min(e, len(t) - 1)]:.2f} s' for s, e in intervals)}"
                if intervals
                else ""
            )
        )
        tilt = None
        if args.estimate:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = trajectory.solve(
                    imu, "gn", preset_options(None, "learned"), dropout_mask=mask if intervals else None
                )
            tilt = np.degrees(evaluate.tilt_error(quat.to_matrix(result.q_world_body), R_true))
            tilt[~valid] = np.nan
            print(f"    GN tilt RMS over the set {np.sqrt(np.nanmean(tilt**2)):.3f} deg")
        shown = sorted({k for f in flagged for k in range(f - 1, f + 3) if 0 <= k < len(a)})
        for k in shown:
            dR = R_true[a[k]].T @ R_true[b[k]]
            line = (
                f"    {t[a[k]]:6.2f}-{t[b[k]]:6.2f} s  truth turns {np.degrees(so3.angle(dR)):6.2f} deg, gyro "
                f"{gyro_turn[k]:6.2f} deg, they disagree by {deg[k]:5.2f} deg"
                + (" *" if k in flagged else "  ")
            )
            if tilt is not None:
                line += f"   GN tilt error {np.sqrt(np.nanmean(tilt[a[k] : b[k]] ** 2)):5.2f} deg RMS"
            print(line)


if __name__ == "__main__":
    main()
