"""BROAD with a rate calibration learned from the other trials (leave-one-out), for GN and offlineVQF.

BROAD's samples come calibrated, yet every method's heading follows the gyro's turn about the vertical 0.05-0.54 %
short (``benchmarks/broad_heading_drift.py``). This script fits, for each trial, a rate calibration
(:func:`orientrack.calibration_rates.fit_rate_calibration`, backward gyro timing as BROAD's sensor) on the other
seven trials and their optical truth, applies it to the held-out trial, and runs GN (BROAD preset) and
offlineVQF (native timing) on the samples as given and as corrected: both methods get the same samples. Scores
are on BROAD's movement mask, first as the bench scores them (the truth as stated: clock offset 0, no body
rotation), then with the calibration's clock offset and body rotation, as ``track --calibration`` scores.

Usage: python benchmarks/broad_rate_calibration.py
"""

from __future__ import annotations

import warnings

import numpy as np
from _data import broad_trials

from orientrack import evaluate, io, so3
from orientrack.bench import run_method
from orientrack.calibration_rates import fit_rate_calibration
from orientrack.presets import preset_options

METHODS = ("gn", "offline_vqf")


def main() -> None:
    files = broad_trials()
    if len(files) < 2:
        raise SystemExit("expected at least two BROAD trials (set ORIENTRACK_DATA)")
    trials = [io.load_broad(p) for p in files]
    options = preset_options(None, "broad")
    columns = [
        f"{m} {what}" for what in ("as given", "calibrated", "cal. + its offset, rotation") for m in METHODS
    ]
    print("BROAD, leave-one-out rate calibration: heading-aligned / tilt RMS (deg) on the movement mask")
    print("| trial | gyro scales | offset (ms) | rotation (deg) | " + " | ".join(columns) + " |")
    print("|" + "---|" * (4 + len(columns)))
    table = []
    for k, (path, trial) in enumerate(zip(files, trials, strict=True)):
        others = [(t.imu, t.truth) for j, t in enumerate(trials) if j != k]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal = fit_rate_calibration(others, gyro_timing="backward")
        fixed = cal.apply(trial.imu)
        row = []
        for imu, score_kw in (
            (trial.imu, {}),
            (fixed, {}),
            (fixed, {"clock_offset_s": cal.clock_offset_s, "R_body_truth": cal.R_body_truth}),
        ):
            for method in METHODS:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    q, _, _ = run_method(method, imu, None, options, "native")
                s = evaluate.score_trajectory(
                    imu.t_s, q, trial.truth, mask=trial.movement, interpolate=True, **score_kw
                )
                row.append((s.rms_heading_aligned_deg, s.tilt_rms_deg))
        table.append(row)
        scales = ", ".join(f"{x:.4f}" for x in np.linalg.eigvalsh(cal.gyro_correction))
        cells = [f"{h:.3f} / {t:.3f}" for h, t in row]
        print(
            f"| {path.stem[:2]} | {scales} | {1e3 * cal.clock_offset_s:+.2f} | "
            f"{np.degrees(so3.angle(cal.R_body_truth)):.2f} | " + " | ".join(cells) + " |",
            flush=True,
        )
    med = np.median(np.array(table), axis=0)
    print("| **median** | | | | " + " | ".join(f"{h:.3f} / {t:.3f}" for h, t in med) + " |")


if __name__ == "__main__":
    main()
