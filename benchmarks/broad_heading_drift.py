"""Where BROAD's heading error comes from, for GN and offlineVQF: a scale of the turn about the vertical, a drift.

A 6-axis IMU cannot observe heading, so every method's heading follows the integrated gyro. This script splits
the heading error of each method (GN with the BROAD preset and offlineVQF with its native timing, as the bench
runs them; on BROAD's movement mask) by least squares into

* a part proportional to how far the body has turned about the vertical (∫ (R_true ω)_z dt): a gyro scale or
  misalignment error about the vertical, in % of the turn;
* a part proportional to time: a bias along the vertical that the method did not remove, in deg/min;
* a constant (the heading offset, which the metric removes) and what is left (the residual RMS).

When both methods show the same split, the heading error is in the sensor's data, not in either estimator, and
the heading comparison is decided by what is left over.

Usage: python benchmarks/broad_heading_drift.py
"""

from __future__ import annotations

import warnings

import numpy as np
from _data import broad_trials

from orientrack import evaluate, io, quat
from orientrack.bench import run_method
from orientrack.presets import preset_options

METHODS = ("gn", "offline_vqf")


def heading_error_rad(q_world_body: np.ndarray, R_world_true: np.ndarray) -> np.ndarray:
    """The heading angle of the world-frame error rotation R_est R_true^T, unwrapped (N,), rad."""
    N = quat.to_matrix(q_world_body) @ np.swapaxes(R_world_true, -1, -2)
    return np.unwrap(np.arctan2(N[:, 1, 0] - N[:, 0, 1], N[:, 0, 0] + N[:, 1, 1]))


def main() -> None:
    files = broad_trials()
    if not files:
        raise SystemExit("no BROAD trials found (set ORIENTRACK_DATA)")
    options = preset_options(None, "broad")
    print("BROAD heading error split: turn about the vertical (% of it), drift (deg/min), residual RMS (deg)")
    print(
        "trial | turned (rad) | "
        + " | ".join(f"{m}: heading-aligned, % of turn, deg/min, residual" for m in METHODS)
    )
    for path in files:
        trial = io.load_broad(path)
        t = trial.imu.t_s - trial.imu.t_s[0]
        R_true = trial.truth.R_world_body
        ok = np.isfinite(R_true).all(axis=(1, 2)) & np.asarray(trial.movement, dtype=bool)
        R_filled = np.where(np.isfinite(R_true), R_true, 0.0)
        w_up = np.einsum("nij,nj->ni", R_filled, trial.imu.omega_body_rad_s)[:, 2]
        turned = np.cumsum(np.where(ok, w_up, 0.0) * np.diff(t, prepend=t[0]))
        design = np.stack([turned[ok], t[ok] / 60.0, np.ones(int(ok.sum()))], axis=1)
        cells = [path.stem[:2], f"{turned[ok][-1] - turned[ok][0]:+.1f}"]
        for method in METHODS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                q, _, _ = run_method(method, trial.imu, None, options, "native")
            score = evaluate.score_trajectory(
                trial.imu.t_s, q, trial.truth, mask=trial.movement, interpolate=True
            )
            psi = heading_error_rad(q, np.where(np.isfinite(R_true), R_true, np.eye(3)))[ok]
            coef, *_ = np.linalg.lstsq(design, psi, rcond=None)
            resid = psi - design @ coef
            cells.append(
                f"{score.rms_heading_aligned_deg:.3f}, {100 * coef[0]:+.3f} %, {np.degrees(coef[1]):+.3f}, "
                f"{np.degrees(resid.std()):.3f}"
            )
        print(" | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
