"""Calibrated IMU logs and reference orientations as CSV: recordings from any IMU, once in physical units.

IMU file: a header row naming the columns, then one row per sample, comma-separated.

* ``t_s``: sample time, s (increasing; a repeated time drops the later row, with a DataWarning).
* ``gx_rad_s, gy_rad_s, gz_rad_s``: angular rate in the body frame, rad/s (or ``gx_deg_s, ...`` in deg/s).
* ``ax_g, ay_g, az_g``: specific force in the body frame, g (or ``ax_m_s2, ...`` in m/s^2, divided by
  :data:`orientrack.conventions.G_M_S2`).

Columns may come in any order. Other columns (a magnetometer, a temperature) are ignored, with a DataWarning that
names them. The body frame is orientrack's (:mod:`orientrack.conventions`: x forward, y left, z up, and a level
accelerometer at rest reads +1 g along z); a log in other axes must be rotated into it first.

Reference file (motion capture): the trajectory CSV header ``t_s,qw,qx,qy,qz`` (q_world_body, wxyz, world z up),
one row per frame; a row whose quaternion is ``nan`` is a missing frame (lost tracking).
"""

from __future__ import annotations

import csv
import os
import warnings

import numpy as np

from orientrack import quat
from orientrack.calibration import check_imu_samples
from orientrack.conventions import G_M_S2
from orientrack.data import GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.io._files import PathLike, repair_time_order, warn
from orientrack.io.ece276a import validate_rotations
from orientrack.io.safe_pickle import DEFAULT_MAX_FILE_BYTES

IMU_CSV_UNITS = {
    "gyro": {"rad_s": 1.0, "deg_s": np.pi / 180.0},  # to rad/s
    "acc": {"g": 1.0, "m_s2": 1.0 / G_M_S2},  # to g
}
"""The unit suffixes an IMU CSV may use, and the factors to orientrack's units."""

TRUTH_CSV_HEADER = ("t_s", "qw", "qx", "qy", "qz")
_ROWS_PER_BLOCK = 50_000


def is_csv_file(path: PathLike) -> bool:
    """Whether ``path`` names a CSV file (by its suffix, ``.csv`` in any case)."""
    return os.path.splitext(os.fspath(path))[1].lower() == ".csv"


def read_csv_table(
    path: PathLike, what: str, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES
) -> tuple[list[str], np.ndarray]:
    """The header and the numbers of a comma-separated file with one header row.

    Args:
        path: the file.
        what: what the file should hold, for messages ("IMU CSV").
        max_bytes: refuse larger files.
    Returns:
        (column names, stripped), (N, K) float64 rows (``nan`` cells stay NaN).
    Raises:
        OrientrackError: unreadable or too large file, no header, a cell that is not a number, ragged rows.
    """
    name = str(path)
    try:
        size = os.path.getsize(path)
        if size > max_bytes:
            raise OrientrackError(f"{name}: expected a {what} of at most {max_bytes} bytes, got {size}")
        with open(path, newline="", encoding="utf-8-sig") as f:
            header = [h.strip() for h in next(csv.reader(f))]
            with warnings.catch_warnings():  # a header without rows: NumPy warns, the caller's check says it
                warnings.simplefilter("ignore", UserWarning)
                data = np.loadtxt(f, delimiter=",", ndmin=2, dtype=np.float64)
    except StopIteration:
        raise OrientrackError(f"{name}: expected a {what} with a header row, got an empty file") from None
    except UnicodeDecodeError as exc:
        raise OrientrackError(
            f"{name}: expected a {what} (UTF-8 text), got undecodable bytes ({exc})"
        ) from exc
    except ValueError as exc:  # NumPy names the row (counted after the header) and the column
        raise OrientrackError(
            f"{name}: expected a number in every cell of the {what}, with nan for a missing value ({exc})"
        ) from exc
    except OSError as exc:
        raise OrientrackError(f"{name}: cannot read the {what}: {exc}") from exc
    if data.size and data.shape[1] != len(header):
        raise OrientrackError(
            f"{name}: expected {len(header)} numbers per row (one per header column), got {data.shape[1]}"
        )
    return header, data.reshape(-1, len(header))


def _axis_columns(header: list[str], name: str, quantity: str, letter: str) -> tuple[list[int], float]:
    """The column indices of one quantity's x, y, z (e.g. gx_rad_s, gy_rad_s, gz_rad_s) and its unit factor."""
    found = []
    for unit, factor in IMU_CSV_UNITS[quantity].items():
        cols = [f"{letter}{axis}_{unit}" for axis in "xyz"]
        if any(c in header for c in cols):
            missing = [c for c in cols if c not in header]
            if missing:
                raise OrientrackError(
                    f"{name}: expected columns {', '.join(cols)}, missing {', '.join(missing)}"
                )
            found.append(([header.index(c) for c in cols], factor, unit))
    if len(found) != 1:
        options = " or ".join(f"{letter}x_{u}, {letter}y_{u}, {letter}z_{u}" for u in IMU_CSV_UNITS[quantity])
        got = "both" if found else "neither"
        raise OrientrackError(
            f"{name}: expected the {quantity} columns {options}, got {got} (header: {header})"
        )
    return found[0][0], found[0][1]


def load_imu_csv(path: PathLike, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> ImuSamples:
    """Load a calibrated IMU log from CSV (the format in the module docstring).

    Args:
        path: the file.
        max_bytes: refuse larger files.
    Returns:
        ImuSamples with ``t_s`` (N,) s, ``omega_body_rad_s`` (N, 3) and ``acc_body_g`` (N, 3).
    Raises:
        OrientrackError: a missing or ambiguous column, a non-finite value (naming its row), fewer than 2
            samples, or a time earlier than the one before it.
    """
    name = str(path)
    header, data = read_csv_table(path, "IMU CSV", max_bytes=max_bytes)
    if "t_s" not in header:
        raise OrientrackError(f"{name}: expected a t_s column (time, s), got header {header}")
    gyro_cols, gyro_factor = _axis_columns(header, name, "gyro", "g")
    acc_cols, acc_factor = _axis_columns(header, name, "acc", "a")
    used = [header.index("t_s"), *gyro_cols, *acc_cols]
    extra = [h for i, h in enumerate(header) if i not in used]
    if extra:
        warn(f"{name}: ignored column(s) {', '.join(extra)}")
    table = data[:, used]
    bad = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if bad.size:
        raise OrientrackError(
            f"{name}: expected finite IMU values, got {bad.size} row(s) with nan or inf (first: data row {bad[0] + 1})"
        )
    if len(table) < 2:
        raise OrientrackError(f"{name}: expected at least 2 IMU samples, got {len(table)}")
    keep = repair_time_order(table[:, 0], name, "IMU t_s")
    table = table[keep]
    return ImuSamples(
        t_s=np.ascontiguousarray(table[:, 0]),
        omega_body_rad_s=np.ascontiguousarray(table[:, 1:4] * gyro_factor),
        acc_body_g=np.ascontiguousarray(table[:, 4:7] * acc_factor),
        source=name,
    )


def load_truth_csv(path: PathLike, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> GroundTruth:
    """Load reference orientations from a ``t_s,qw,qx,qy,qz`` CSV (q_world_body; nan rows are missing frames).

    Quaternions are normalised; a zero or partly non-finite one becomes a missing frame with a DataWarning.

    Args:
        path: the file.
        max_bytes: refuse larger files.
    Returns:
        GroundTruth with ``t_s`` (M,) s and ``R_world_body`` (M, 3, 3) (NaN where missing).
    Raises:
        OrientrackError: another header, a non-finite time, a time earlier than the one before it, or no
            valid frame.
    """
    name = str(path)
    header, data = read_csv_table(path, "reference CSV", max_bytes=max_bytes)
    if tuple(header) != TRUTH_CSV_HEADER:
        raise OrientrackError(f"{name}: expected header {','.join(TRUTH_CSV_HEADER)}, got {','.join(header)}")
    t_s, q = data[:, 0], data[:, 1:]
    bad_t = np.flatnonzero(~np.isfinite(t_s))
    if bad_t.size:
        raise OrientrackError(f"{name}: expected finite t_s, got {t_s[bad_t[0]]} in data row {bad_t[0] + 1}")
    norm = np.linalg.norm(q, axis=1)
    finite = np.isfinite(q).all(axis=1)
    zero = finite & (norm < 1e-6)
    if zero.any():
        first = np.flatnonzero(zero)[0] + 1
        warn(f"{name}: {int(zero.sum())} zero quaternion(s) set to missing (first: data row {first})")
    ok = finite & ~zero
    R = np.full((len(q), 3, 3), np.nan)
    R[ok] = quat.to_matrix(q[ok] / norm[ok, None])
    partial = ~finite & ~np.isnan(q).all(axis=1)  # some entries finite: damaged, not simply missing
    R[partial] = np.inf  # validate_rotations warns about these and sets them missing
    t_s, R = validate_rotations(t_s, R, name, "reference")
    return GroundTruth(t_s=np.ascontiguousarray(t_s), R_world_body=np.ascontiguousarray(R), source=name)


def format_imu_csv(imu: ImuSamples) -> str:
    """The text of an IMU CSV in orientrack's units (header ``t_s,gx_rad_s,...,az_g``), as load_imu_csv reads.

    Args:
        imu: the samples.
    Returns:
        The file's text (times to 1 µs, rates and specific forces to 9 decimals).
    """
    t, w, a = check_imu_samples(imu)
    data = np.column_stack([t, w, a])
    row = "%.6f" + ",%.9f" * 6 + "\n"
    parts = ["t_s,gx_rad_s,gy_rad_s,gz_rad_s,ax_g,ay_g,az_g\n"]
    for i in range(0, len(data), _ROWS_PER_BLOCK):  # one % per block of rows: the text of np.savetxt, faster
        block = data[i : i + _ROWS_PER_BLOCK]
        parts.append((row * len(block)) % tuple(block.ravel().tolist()))
    return "".join(parts)
