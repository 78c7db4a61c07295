"""The truth against the gyro (:func:`truth_check_report`): where the reference turned without the IMU, and, when
nothing matches, the likely mix-up of its convention."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import evaluate, quat, truth_check
from orientrack.data import GroundTruth, ImuSamples

Array = NDArray[np.float64]


def _convention_fixes(R_world_body: Array) -> dict[str, Array]:
    """The truth's rotations read under the usual mix-ups of a reference's convention, each undone (NaN frames
    stay NaN): inverted (q_body_world stored), and the quaternion's scalar read from the wrong end."""
    R = np.asarray(R_world_body, dtype=float)
    ok = np.isfinite(R).all(axis=(1, 2))
    q = quat.from_matrix(R[ok])
    reordered = np.full_like(R, np.nan)
    reordered[ok] = quat.to_matrix(q[:, [3, 0, 1, 2]])  # read as w, x, y, z; stored x, y, z, w
    stored_wxyz = np.full_like(R, np.nan)
    stored_wxyz[ok] = quat.to_matrix(q[:, [1, 2, 3, 0]])  # read as x, y, z, w; stored w, x, y, z
    return {
        "stores q_body_world instead of q_world_body": np.swapaxes(R, -1, -2),
        "stores x, y, z, w under w, x, y, z column names": reordered,
        "stores w, x, y, z under x, y, z, w column names": stored_wxyz,
    }


MISMATCH_MEDIAN_DEG = 5.0
"""A truth whose median disagreement with the gyro exceeds this does not describe this IMU's motion (matching
references: ECE276A 0.2-0.6 deg with the learned calibration, BROAD trial 06 0.33 deg)."""


def truth_check_report(
    imu: ImuSamples,
    truth: GroundTruth,
    *,
    clock_offset_s: float,
    interpolate: bool,
    R_body_truth: Array | None,
    dropout_mask: NDArray[np.bool_] | None,
    gyro_timing: str,
    aligned: bool = False,
) -> tuple[dict[str, Any], str | None]:
    """The truth against the gyro over half-second windows (:func:`truth_check.truth_gyro_disagreement`), as
    ``metrics.json`` reports it, and a note naming the flagged windows (None when there are none).

    The truth is put on the IMU samples as the scores put it (glitch frames left out, the same clock offset and
    lookup) and into the IMU body frame.

    Args:
        imu: calibrated samples (a calibration learned from motion capture, or an already calibrated sensor).
        truth: the ground truth as scored.
        clock_offset_s: truth clock minus IMU clock, s.
        interpolate: slerp the truth between frames (else the closest frame in the past).
        R_body_truth: (3, 3) truth body to IMU body, or None for the same body.
        dropout_mask: (N,) bool gyro dropouts, or None.
        gyro_timing: the solvers' ``gyro_timing``.
        aligned: the clock offset and body rotation were fitted on this recording (``--align-truth``): a note on
            a truth that does not follow the gyro does not suggest that fit again.
    Returns:
        (report, note).
    """
    window_s = 0.5

    def disagreement(reference: GroundTruth) -> truth_check.TruthGyroCheck:
        R_true, valid = evaluate.align_truth(
            imu.t_s, truth_check.truth_without_glitches(reference), clock_offset_s, interpolate=interpolate
        )
        if R_body_truth is not None:
            R_true = R_true @ np.asarray(R_body_truth).T
        return truth_check.truth_gyro_disagreement(
            imu.t_s,
            imu.omega_body_rad_s,
            R_true,
            valid,
            window_s=window_s,
            invalid=dropout_mask,
            gyro_timing=gyro_timing,
        )

    check = disagreement(truth)
    angle, a, b = check.disagreement_rad, check.start, check.end
    flagged = np.flatnonzero(truth_check.flag_truth_windows(check))
    t_rel = imu.t_s - imu.t_s[0]
    windows = [
        [round(float(t_rel[a[k]]), 3), round(float(t_rel[b[k]]), 3), round(float(np.degrees(angle[k])), 3)]
        for k in flagged
    ]
    ok = np.isfinite(angle)
    note = None
    if windows:
        spans = ", ".join(f"{w[0]:.2f}-{w[1]:.2f} s" for w in windows[:4]) + (
            ", ..." if len(windows) > 4 else ""
        )
        note = (
            f"the ground truth turns where the gyro does not in {len(windows)} half-second window(s) ({spans}; "
            "truth_check): no IMU-only estimate can follow it there, and the scores count that against every method"
        )
    median_deg = float(np.degrees(np.median(angle[ok]))) if ok.any() else None
    fixes_deg: dict[str, float] = {}
    if median_deg is not None and median_deg > MISMATCH_MEDIAN_DEG:
        # Nothing matches: say what may be wrong instead of listing every window, trying the usual mix-ups.
        for fix, R_fixed in _convention_fixes(truth.R_world_body).items():
            check_fixed = disagreement(GroundTruth(truth.t_s, R_fixed, truth.source))
            fixed_ok = np.isfinite(check_fixed.disagreement_rad)
            if fixed_ok.any():
                fixes_deg[fix] = float(np.degrees(np.median(check_fixed.disagreement_rad[fixed_ok])))
        head = (
            f"the ground truth and the gyro disagree by a median {median_deg:.1f} deg per half second (a reference "
            "of this IMU's body agrees to about a degree): "
        )
        best = min(fixes_deg, key=lambda k: fixes_deg[k]) if fixes_deg else None
        if best is not None and fixes_deg[best] < min(0.5 * median_deg, MISMATCH_MEDIAN_DEG):
            note = head + f"it would agree to {fixes_deg[best]:.1f} deg if the reference {best}: does it?"
        else:
            note = head + (
                "is it another recording, another body, or on another clock"
                + ("?" if aligned else " (--align-truth fits the clock offset and the body rotation)?")
            )
    report = {
        "window_s": window_s,
        "windows": int(ok.sum()),
        "median_disagreement_deg": median_deg,
        "fixes_median_disagreement_deg": fixes_deg or None,
        "rule": (
            f"flagged: disagreement > {np.degrees(truth_check.TRUTH_CHECK_MIN_RAD):.1f} deg + "
            f"{truth_check.TRUTH_CHECK_TURN_ALLOWANCE} x the gyro's turn + its turn over one sample at each end"
        ),
        "flagged": windows,
    }
    return report, note
