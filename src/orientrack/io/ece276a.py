"""Loaders for the ECE276A / ESE650 orientation-tracking files: raw IMU logs and VICON ground truth.

File layouts (checked against every file in the shared data; see its README.txt):

* ``imuRawN.p`` (ECE276A 2025): float64 ``(7, N)``, rows ``[ts, Ax, Ay, Az, Wx, Wy, Wz]`` in 10-bit ADC counts,
  Ax and Ay already negated (the static first sample reads about ``[-511, -501, 606]``).
* ``imuRawN.mat`` (ESE650) and pre-2025 ECE276A dict pickles: ``{'vals': (6, N), 'ts': (1, N)}`` with rows
  ``[Ax, Ay, Az, Wz, Wx, Wy]`` and Ax/Ay sign-flipped by the device, so the 2025 layout is
  ``[ts, -v0, -v1, v2, v4, v5, v3]`` (exactly, on sets 1-11).
* ``viconRotN.p`` (a Python 2 protocol-0 pickle) / ``.mat``: ``{'rots': (3, 3, N), 'ts': (1, N)}``;
  all-NaN frames mark lost tracking (sets 6 and 7 have 129 and 130).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from orientrack.data import GroundTruth, RawImu
from orientrack.errors import OrientrackError
from orientrack.io._files import (
    PathLike,
    describe,
    load_container,
    real_array,
    repair_time_order,
    time_vector,
    warn,
)
from orientrack.io.safe_pickle import DEFAULT_MAX_FILE_BYTES

ADC_MAX_COUNTS = 1023
"""Largest 10-bit ADC reading; readings at 0 or at this value are saturated."""

_IMU_EXPECTED = "expected IMU array of shape (7, N) or dict with 'vals' and 'ts'"
_CHANNELS = ("Ax", "Ay", "Az", "Wx", "Wy", "Wz")


def _imu_rows(obj: Any, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s (N,), acc (N, 3), gyro (N, 3)) in the 2025 layout, from any supported file content."""
    if isinstance(obj, np.ndarray):
        a = real_array(obj, name, "the IMU array", "(7, N)")
        if a.ndim != 2 or a.shape[0] != 7:
            hint = (
                " (transposed? the rows are [ts, Ax, Ay, Az, Wx, Wy, Wz])"
                if a.ndim == 2 and a.shape[1] == 7
                else ""
            )
            raise OrientrackError(f"{name}: {_IMU_EXPECTED}, got {describe(obj)}{hint}")
        return a[0], a[1:4].T, a[4:7].T
    if isinstance(obj, dict) and "vals" in obj and "ts" in obj:
        vals = real_array(obj["vals"], name, "IMU 'vals'", "(6, N)")
        if vals.ndim != 2 or vals.shape[0] != 6:
            raise OrientrackError(f"{name}: expected IMU 'vals' of shape (6, N), got {describe(obj['vals'])}")
        t = time_vector(obj["ts"], name, "IMU 'ts'", vals.shape[1])
        # ESE650 row order [Ax, Ay, Az, Wz, Wx, Wy], Ax/Ay flipped by the device (README.txt)
        acc = np.stack([-vals[0], -vals[1], vals[2]], axis=-1)
        gyro = np.stack([vals[4], vals[5], vals[3]], axis=-1)
        return t, acc, gyro
    raise OrientrackError(f"{name}: {_IMU_EXPECTED}, got {describe(obj)}")


def validate_raw_imu(
    t_s: np.ndarray, acc_counts: np.ndarray, gyro_counts: np.ndarray, name: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a raw IMU log and repair what can be repaired (see :func:`load_imu` for the policy).

    Args:
        t_s: (N,) sample times, s.
        acc_counts: (N, 3) accelerometer ADC counts, 2025 layout (Ax, Ay negated).
        gyro_counts: (N, 3) gyroscope ADC counts.
        name: the source, for messages.
    Returns:
        (t_s, acc_counts, gyro_counts), possibly with duplicate-time samples removed.
    """
    n = t_s.size
    if n < 2:
        raise OrientrackError(f"{name}: expected at least 2 IMU samples, got {n}")
    bad_t = np.flatnonzero(~np.isfinite(t_s))
    if bad_t.size:
        raise OrientrackError(
            f"{name}: expected finite IMU timestamps, got {t_s[bad_t[0]]} at sample {bad_t[0]}"
        )
    counts = np.concatenate([acc_counts, gyro_counts], axis=1)
    bad = np.argwhere(~np.isfinite(counts))
    if bad.size:
        i, c = bad[0]
        raise OrientrackError(
            f"{name}: expected finite IMU readings, got {counts[i, c]} in {_CHANNELS[c]} at sample {i} "
            f"({len(bad)} non-finite value(s) in all)"
        )
    out = np.argwhere(np.abs(counts) > ADC_MAX_COUNTS)
    if out.size:
        i, c = out[0]
        raise OrientrackError(
            f"{name}: expected 10-bit ADC counts (|value| <= {ADC_MAX_COUNTS}), got {counts[i, c]:g} in "
            f"{_CHANNELS[c]} at sample {i}"
        )
    keep = repair_time_order(t_s, name, "IMU timestamps")
    if keep.size < n:
        t_s, acc_counts, gyro_counts, counts = t_s[keep], acc_counts[keep], gyro_counts[keep], counts[keep]
        if t_s.size < 2:
            raise OrientrackError(
                f"{name}: expected at least 2 IMU samples with distinct times, got {t_s.size}"
            )
    magnitude = np.abs(counts)
    saturated = (magnitude <= 0) | (magnitude >= ADC_MAX_COUNTS)
    if saturated.any():
        per_channel = ", ".join(
            f"{ch}: {k}" for ch, k in zip(_CHANNELS, saturated.sum(axis=0), strict=True) if k
        )
        warn(
            f"{name}: {int(saturated.any(axis=1).sum())} IMU sample(s) at the ADC limits (0 or "
            f"{ADC_MAX_COUNTS}) ({per_channel}); the calibration stage flags them"
        )
    return t_s, acc_counts, gyro_counts


def load_imu(path: PathLike, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> RawImu:
    """Load a raw ECE276A/ESE650 IMU log (2025 ``.p``, legacy dict ``.p``, or ESE650 ``.mat``).

    Policy for bad data: fewer than 2 samples, non-finite values, counts outside +-1023 or a timestamp that goes
    backwards -> OrientrackError (the first bad index is named). Repeated timestamps -> the later sample is
    dropped with a DataWarning. Gaps and ADC-saturated readings (0 or 1023) load fine with a DataWarning.

    Args:
        path: the file.
        max_bytes: refuse larger files.
    Returns:
        RawImu in the 2025 body-axis layout: ``t_s`` (N,) s; ``acc_counts`` (N, 3) [Ax, Ay, Az] with Ax, Ay
        negated; ``gyro_counts`` (N, 3) [Wx, Wy, Wz]; float64 counts.
    Raises:
        OrientrackError: naming the file and saying what was expected and what came.
    """
    name = str(path)
    t_s, acc, gyro = _imu_rows(load_container(path, max_bytes=max_bytes), name)
    t_s, acc, gyro = validate_raw_imu(t_s, acc, gyro, name)
    return RawImu(
        t_s=np.ascontiguousarray(t_s),
        acc_counts=np.ascontiguousarray(acc),
        gyro_counts=np.ascontiguousarray(gyro),
        source=name,
    )


def validate_rotations(
    t_s: np.ndarray, R_world_body: np.ndarray, name: str, what: str = "VICON"
) -> tuple[np.ndarray, np.ndarray]:
    """Check reference orientations: NaN frames stay NaN; damaged frames become NaN with a warning.

    Args:
        t_s: (M,) finite times, s.
        R_world_body: (M, 3, 3) rotation matrices (all-NaN frames are missing samples).
        name: the source, for messages.
        what: the data's name in messages.
    Returns:
        (t_s, R_world_body) with duplicate-time frames dropped.
    """
    keep = repair_time_order(t_s, name, f"{what} timestamps")
    if keep.size < 2:
        raise OrientrackError(
            f"{name}: expected at least 2 {what} frames with distinct times, got {keep.size}"
        )
    t_s, R = t_s[keep], R_world_body[keep].copy()
    finite = np.isfinite(R).all(axis=(1, 2))
    all_nan = np.isnan(R).all(axis=(1, 2))
    damaged = ~finite & ~all_nan
    if damaged.any():
        warn(
            f"{name}: {int(damaged.sum())} {what} frame(s) with some NaN/Inf entries set to missing "
            f"(first at frame {keep[np.flatnonzero(damaged)[0]]})"
        )
        R[damaged] = np.nan
    if not finite.any():
        raise OrientrackError(
            f"{name}: expected some valid {what} frames, got {t_s.size} frames, all missing"
        )
    valid = R[finite]
    err = np.abs(np.einsum("nji,njk->nik", valid, valid) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(valid)
    wrong = np.flatnonzero((err > 1e-3) | (det < 0))
    if wrong.size:
        j = wrong[0]
        frame = keep[np.flatnonzero(finite)[j]]
        raise OrientrackError(
            f"{name}: expected rotation matrices, got {what} frame {frame} with |R^T R - I| = {err[j]:.3g} "
            f"and det = {det[j]:.3g} ({wrong.size} such frame(s))"
        )
    return t_s, R


def load_vicon(path: PathLike, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> GroundTruth:
    """Load VICON ground truth (``viconRotN.p``, a Python 2 pickle, or ``viconRotN.mat``).

    All-NaN frames (lost tracking) are kept as NaN; frames with only some non-finite entries are set to NaN with
    a DataWarning; a non-rotation frame, a backwards timestamp or no valid frame at all -> OrientrackError.
    Repeated timestamps -> later frame dropped with a DataWarning.

    Args:
        path: the file.
        max_bytes: refuse larger files.
    Returns:
        GroundTruth with ``t_s`` (M,) s and ``R_world_body`` (M, 3, 3).
    Raises:
        OrientrackError: naming the file and saying what was expected and what came.
    """
    name = str(path)
    obj = load_container(path, max_bytes=max_bytes)
    if not (isinstance(obj, dict) and "rots" in obj and "ts" in obj):
        raise OrientrackError(
            f"{name}: expected VICON dict with 'rots' (3, 3, N) and 'ts' (1, N), got {describe(obj)}"
        )
    rots = real_array(obj["rots"], name, "VICON 'rots'", "(3, 3, N)")
    if rots.ndim != 3 or rots.shape[:2] != (3, 3):
        raise OrientrackError(
            f"{name}: expected VICON 'rots' of shape (3, 3, N), got {describe(obj['rots'])}"
        )
    t_s = time_vector(obj["ts"], name, "VICON 'ts'", rots.shape[2])
    t_s, R = validate_rotations(t_s, np.moveaxis(rots, -1, 0), name)
    return GroundTruth(t_s=np.ascontiguousarray(t_s), R_world_body=np.ascontiguousarray(R), source=name)
