"""Loader for BROAD benchmark trials (Laidig et al., Data 6(7):72, 2021), as distributed in ``data_mat/*.mat``.

Each trial file holds ``imu_gyr`` (N, 3) rad/s, ``imu_acc`` (N, 3) m/s^2, ``imu_mag`` (N, 3) uT,
``opt_quat`` (N, 4) wxyz orientation of the IMU w.r.t. ENU (NaN rows where the optical system lost track),
``opt_pos`` (N, 3) m, ``movement`` (N, 1) logical and ``sampling_rate`` (1, 1) Hz (285.714 for all trials).
The IMU and the optical reference share one clock and one sample grid.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from orientrack import quat
from orientrack.conventions import G_M_S2
from orientrack.data import BroadTrial, GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.io._files import PathLike, describe, load_container, real_array, warn
from orientrack.io.safe_pickle import DEFAULT_MAX_FILE_BYTES

BROAD_KEYS = ("imu_gyr", "imu_acc", "opt_quat", "movement", "sampling_rate")

BROAD_GYRO_TIMING = "backward"
"""BROAD's gyro sample k describes the interval (k-1, k] that ends at it (the sensor reports the rate over the
last sample period), so the solvers integrate it backward; measured on the 8 trials here, GN's median tilt
error falls from 1.10 to 0.89 deg and heading-aligned from 1.72 to 1.43 deg (pass
``SolverOptions(gyro_timing=BROAD_GYRO_TIMING)``)."""
"""Variables a BROAD trial file must hold."""


def is_broad_file(path: PathLike) -> bool:
    """Whether ``path`` is a MATLAB file with the BROAD trial variables (read from its directory, not its data).

    Never raises: a missing or unreadable file is simply not a BROAD file.
    """
    try:
        if not os.path.isfile(path):
            return False
        with open(path, "rb") as fh:
            if fh.read(6) != b"MATLAB":
                return False
        import scipy.io

        names = {entry[0] for entry in scipy.io.whosmat(os.fspath(path))}
    except Exception:  # whosmat on a damaged file can raise almost anything; the answer is simply "no"
        return False
    return all(key in names for key in BROAD_KEYS)


def _columns(value: object, name: str, key: str, n_cols: int, n_rows: int | None) -> np.ndarray:
    a = real_array(value, name, f"BROAD '{key}'", f"(N, {n_cols})")
    if a.ndim != 2 or a.shape[1] != n_cols or (n_rows is not None and a.shape[0] != n_rows):
        rows = "N" if n_rows is None else str(n_rows)
        raise OrientrackError(
            f"{name}: expected BROAD '{key}' of shape ({rows}, {n_cols}), got {describe(value)}"
        )
    return a


def load_broad(path: PathLike, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> BroadTrial:
    """Load one BROAD trial.

    Non-finite IMU values, a bad sampling rate or mismatched lengths -> OrientrackError. NaN quaternion rows
    are missing reference samples and give NaN rotation matrices; quaternions of zero norm are treated the same
    way (with a DataWarning).

    Args:
        path: the trial ``.mat`` file.
        max_bytes: refuse larger files.
    Returns:
        BroadTrial: ``imu`` with ``t_s = arange(N) / rate`` s, ``omega_body_rad_s`` (N, 3) and ``acc_body_g``
        (N, 3) (m/s^2 divided by G_M_S2); ``truth`` on the same times with ``R_world_body`` (N, 3, 3), world =
        ENU; ``movement`` (N,) bool; ``rate_hz``; ``name`` the file stem.
    Raises:
        OrientrackError: naming the file and saying what was expected and what came.
    """
    name = str(path)
    obj = load_container(path, max_bytes=max_bytes)
    if not isinstance(obj, dict) or not all(k in obj for k in BROAD_KEYS):
        missing = [k for k in BROAD_KEYS if not isinstance(obj, dict) or k not in obj]
        raise OrientrackError(
            f"{name}: expected a BROAD trial with {list(BROAD_KEYS)}, got {describe(obj)} (missing {missing})"
        )
    rate = real_array(obj["sampling_rate"], name, "BROAD 'sampling_rate'", "(1, 1)")
    if rate.size != 1 or not np.isfinite(rate).all() or float(rate.reshape(-1)[0]) <= 0:
        raise OrientrackError(
            f"{name}: expected a positive scalar 'sampling_rate' in Hz, got {describe(rate)} "
            f"{rate.reshape(-1)[:3]}"
        )
    rate_hz = float(rate.reshape(-1)[0])
    gyr = _columns(obj["imu_gyr"], name, "imu_gyr", 3, None)
    n = gyr.shape[0]
    if n < 2:
        raise OrientrackError(f"{name}: expected at least 2 BROAD samples, got {n}")
    acc = _columns(obj["imu_acc"], name, "imu_acc", 3, n)
    q = _columns(obj["opt_quat"], name, "opt_quat", 4, n)
    movement = real_array(obj["movement"], name, "BROAD 'movement'", "(N, 1)")
    if movement.size != n or (movement.ndim == 2 and 1 not in movement.shape) or movement.ndim > 2:
        raise OrientrackError(
            f"{name}: expected BROAD 'movement' of shape ({n}, 1), got {describe(obj['movement'])}"
        )
    movement = movement.reshape(-1)
    for key, a in (("imu_gyr", gyr), ("imu_acc", acc)):
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            raise OrientrackError(
                f"{name}: expected finite '{key}', got {a[tuple(bad[0])]} at sample {bad[0][0]}"
            )
    if not np.isfinite(movement).all():
        raise OrientrackError(f"{name}: expected a 0/1 'movement' mask, got non-finite values")
    q_ok = np.isfinite(q).all(axis=1)
    norm = np.linalg.norm(np.where(q_ok[:, None], q, 0.0), axis=1)
    zero = q_ok & (norm < 1e-6)
    if zero.any():
        warn(f"{name}: {int(zero.sum())} 'opt_quat' row(s) of zero norm treated as missing")
    q_ok &= ~zero
    if np.isinf(q).any():
        warn(f"{name}: 'opt_quat' rows with Inf treated as missing")
    R = np.full((n, 3, 3), np.nan)
    R[q_ok] = quat.to_matrix(q[q_ok] / norm[q_ok, None])
    t_s = np.arange(n) / rate_hz
    trial_name = Path(name).stem
    imu = ImuSamples(
        t_s=t_s, omega_body_rad_s=np.ascontiguousarray(gyr), acc_body_g=acc / G_M_S2, source=name
    )
    truth = GroundTruth(t_s=t_s, R_world_body=R, source=name)
    return BroadTrial(imu=imu, truth=truth, movement=movement != 0, rate_hz=rate_hz, name=trial_name)
