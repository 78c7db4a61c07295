"""Calibrated IMU logs and reference orientations as CSV: recordings from any IMU, once in physical units.

IMU file: a header row naming the columns, then one row per sample, comma-separated. Columns are found by name,
in any order:

* time: ``t_s`` (s), ``#timestamp [ns]`` (ns; the EuRoC / TUM-VI ``imu0/data.csv`` layout),
  ``field.header.stamp`` (ns; ROS 1 ``rostopic echo -p``, whose ``%time``, the bag's recording time, is used only
  without it), or ``timestamp`` (PX4 ``ulog2csv``'s µs; the unit of a bare ``timestamp`` is the one that puts its
  median step at 10 Hz-10 kHz, a reference's at 1 Hz-1 kHz: s, ms, µs or ns). Increasing; a repeated time drops
  the later row, with a DataWarning.
* angular rate: ``gx_rad_s, gy_rad_s, gz_rad_s`` (rad/s), ``gx_deg_s, ...`` (deg/s),
  ``w_RS_S_x [rad s^-1], ...`` (EuRoC), ``field.angular_velocity.x, ...`` (ROS ``sensor_msgs/Imu``, rad/s) or
  ``gyro_rad[0], ...`` (PX4 ``sensor_combined``).
* specific force: ``ax_g, ay_g, az_g`` (g), ``ax_m_s2, ...`` (m/s^2, divided by
  :data:`orientrack.conventions.G_M_S2`), ``a_RS_S_x [m s^-2], ...`` (EuRoC), ``field.linear_acceleration.x, ...``
  (ROS, m/s^2) or ``accelerometer_m_s2[0], ...`` (PX4).

A logger that writes each sensor's samples as they come, one row per sample with the other sensor's cells empty
(or ``nan``), is read as the gyro's samples with the specific force interpolated linearly to their times (a
DataWarning gives the counts); so are a gyro file and an accelerometer file (``acc_path``), each with its time
column and its triple. Other columns (a magnetometer, a temperature) are ignored, with a DataWarning that
names them. Times in ns are read as float64: within 0.3 µs at today's epoch. The estimate is the orientation of
the frame the rates and specific forces are given in; orientrack's body axes (x forward, y left, z up,
:mod:`orientrack.conventions`) matter only for a camera mounted on the body (panoramas) and for the names roll,
pitch and yaw in the plots.

Reference file (motion capture): time as above (EuRoC's ground truth writes ``#timestamp``, in ns), and the
orientation of that same frame as ``qw, qx, qy, qz`` (the trajectory CSV ``t_s,qw,qx,qy,qz``) or
``q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []`` (EuRoC, TUM-VI) or ``field.pose.orientation.w, .x, .y, .z`` (ROS
``geometry_msgs/PoseStamped``, as motion-capture drivers publish it): q_world_body, wxyz, world z up; or PX4's
``vehicle_attitude`` (``q[0]``-``q[3]``, its EKF's attitude in a north-east-down world, turned to z up). A row whose
quaternion is ``nan`` is a missing frame (lost tracking); other columns (positions, velocities) are ignored.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.calibration import check_imu_samples
from orientrack.conventions import G_M_S2
from orientrack.data import GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.io._csv import format_csv, read_csv_table
from orientrack.io._files import PathLike, repair_time_order, warn
from orientrack.io.ece276a import validate_rotations
from orientrack.io.safe_pickle import DEFAULT_MAX_FILE_BYTES

_NS = 1e-9
_GUESS = 0.0  # the factor of a time column whose unit is guessed from its steps (:func:`_time_factor`)
TIME_COLUMNS = (
    (("t_s",), 1.0),
    (("#timestamp [ns]",), _NS),
    (("timestamp [ns]",), _NS),
    (("#timestamp",), _NS),
    (("field.header.stamp",), _NS),
    (("%time",), _NS),
    (("timestamp",), _GUESS),
)
GYRO_COLUMNS = (
    (("gx_rad_s", "gy_rad_s", "gz_rad_s"), 1.0),
    (("gx_deg_s", "gy_deg_s", "gz_deg_s"), np.pi / 180.0),
    (("w_RS_S_x [rad s^-1]", "w_RS_S_y [rad s^-1]", "w_RS_S_z [rad s^-1]"), 1.0),
    (("field.angular_velocity.x", "field.angular_velocity.y", "field.angular_velocity.z"), 1.0),
    (("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"), 1.0),
)
ACC_COLUMNS = (
    (("ax_g", "ay_g", "az_g"), 1.0),
    (("ax_m_s2", "ay_m_s2", "az_m_s2"), 1.0 / G_M_S2),
    (("a_RS_S_x [m s^-2]", "a_RS_S_y [m s^-2]", "a_RS_S_z [m s^-2]"), 1.0 / G_M_S2),
    (
        ("field.linear_acceleration.x", "field.linear_acceleration.y", "field.linear_acceleration.z"),
        1.0 / G_M_S2,
    ),
    (("accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]"), 1.0 / G_M_S2),
)
QUAT_COLUMNS = (
    (("qw", "qx", "qy", "qz"), 1.0),
    (("q_RS_w []", "q_RS_x []", "q_RS_y []", "q_RS_z []"), 1.0),
    (
        (
            "field.pose.orientation.w",
            "field.pose.orientation.x",
            "field.pose.orientation.y",
            "field.pose.orientation.z",
        ),
        1.0,
    ),
    (("q[0]", "q[1]", "q[2]", "q[3]"), 1.0),  # PX4 vehicle_attitude: w, x, y, z of the body in a NED world
)
"""The column names each quantity may come under, with the factor to orientrack's units (s, rad/s, g)."""
_NED_WORLD_QUAT = "q[0]"
"""The first quaternion column of a reference whose world is north-east-down (PX4): turned to orientrack's z-up world
by the half turn about north, R_world = diag(1, -1, -1) R_ned (the body axes stay as logged, FRD for PX4)."""
_SECONDARY_TIME = {"%time": "field.header.stamp"}
"""A time column left aside when the column named beside it is there too (ROS: the bag's recording time, when the
message's own stamp is in the file)."""
_TIME_UNITS = ((1.0, "s"), (1e-3, "ms"), (1e-6, "µs"), (1e-9, "ns"))


IMU_STEP_S = (1e-4, 0.1)
"""Median sample steps (s) a bare ``timestamp`` of an IMU log may give in its unit: 10 Hz-10 kHz. A factor of 1000
wide: two units fit only at an edge, where the coarser one (tried first) is taken."""

REFERENCE_STEP_S = (1e-3, 1.0)
"""The same for a reference (motion capture, a logged attitude): 1 Hz-1 kHz (PX4 logs its attitude at 10-50 Hz)."""


def _time_factor(t: NDArray, factor: float, name: str, band_s: tuple[float, float] = IMU_STEP_S) -> float:
    """The factor of a time column to seconds: as named, or for a bare ``timestamp`` the unit (s, ms, µs, ns) that
    puts the median step within ``band_s`` (:data:`IMU_STEP_S` or :data:`REFERENCE_STEP_S`; one unit at most),
    said in a DataWarning; s if none does (the loader's rate check then warns)."""
    if factor != _GUESS:
        return factor
    d = np.diff(t)
    d = d[d > 0]
    step = float(np.median(d)) if d.size else 0.0
    for f, unit in _TIME_UNITS:
        if band_s[0] * (1 - 1e-6) <= step * f <= band_s[1] * (1 + 1e-6):  # the edges, whatever rounding
            warn(
                f"{name}: read the 'timestamp' column in {unit} (median step {step:.6g}, {1 / (step * f):.4g} Hz)"
            )
            return f
    return 1.0


def _time_column(header: list[str], name: str) -> tuple[list[int], float]:
    """The time column (:data:`TIME_COLUMNS`), leaving aside a secondary one (:data:`_SECONDARY_TIME`)."""
    masked = ["" if h in _SECONDARY_TIME and _SECONDARY_TIME[h] in header else h for h in header]
    return _columns(masked, name, "time", TIME_COLUMNS)


def is_csv_file(path: PathLike) -> bool:
    """Whether ``path`` names a CSV file (by its suffix, ``.csv`` in any case)."""
    return os.path.splitext(os.fspath(path))[1].lower() == ".csv"


def _columns(
    header: list[str], name: str, quantity: str, alternatives: tuple[tuple[tuple[str, ...], float], ...]
) -> tuple[list[int], float]:
    """The column indices of one quantity (the one alternative naming set the header holds) and its factor."""
    found = []
    for cols, factor in alternatives:
        if any(c in header for c in cols):
            missing = [c for c in cols if c not in header]
            if missing:
                raise OrientrackError(
                    f"{name}: expected columns {', '.join(cols)}, missing {', '.join(missing)}"
                )
            found.append(([header.index(c) for c in cols], factor))
    if len(found) != 1:
        options = " or ".join(", ".join(cols) for cols, _ in alternatives)
        got = "several" if found else "none"
        raise OrientrackError(
            f"{name}: expected the {quantity} columns {options}, got {got} (header: {header})"
        )
    return found[0]


def _read_columns(
    path: PathLike, what: str, max_bytes: int, *finders: Callable[[list[str]], tuple[list[int], float]]
) -> tuple[list[str], NDArray, list[tuple[list[int], float]]]:
    """The header and numbers of a CSV table, parsing only the columns the finders pick from its header.

    Returns:
        (header, data (N, columns) with NaN where not parsed, each finder's (column indices, factor)).
    """
    found: list[tuple[list[int], float]] = []

    def select(header: list[str]) -> list[int]:
        found[:] = [find(header) for find in finders]
        return [i for cols, _ in found for i in cols]

    header, data = read_csv_table(path, what, max_bytes=max_bytes, select=select)
    return header, data, found


def _warn_ignored(header: list[str], used: list[int], name: str) -> None:
    extra = [h for i, h in enumerate(header) if i not in used]
    if extra:
        warn(f"{name}: ignored column(s) {', '.join(extra)}")


IMU_RATE_HZ = (2.0, 1e5)
"""The sample rates (Hz) a log's median spacing may give; outside them its times are likely in another unit."""


def median_rate_hz(t_s: NDArray) -> float:
    """1 / the median of the positive steps of ``t_s`` (Hz); NaN when there is none."""
    d = np.diff(np.asarray(t_s, dtype=float))
    d = d[d > 0]
    return 1.0 / float(np.median(d)) if d.size else float("nan")


def _warn_implausible_rate(t_s: NDArray, name: str, what: str, plausible_hz: tuple[float, float]) -> None:
    """A DataWarning when the median sample rate lies outside ``plausible_hz``: times in ms or µs read as s (a
    1000x slower log integrates every rate a thousand times too long, silently)."""
    rate = median_rate_hz(t_s)
    if not np.isfinite(rate):
        return
    low, high = plausible_hz
    if rate < low:
        hint = "in ms (t_s 1000x too large)?" if rate * 1e3 >= low else "in µs or ns?"
    elif rate > high:
        hint = "in minutes or hours?"
    else:
        return
    warn(
        f"{name}: the {what} samples come at {rate:.3g} Hz (median spacing {1 / rate:.3g} s); expected times in s "
        f"({low:g}-{high:g} Hz) — are they {hint}"
    )


def _interleaved_rows(table: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]] | None:
    """The gyro rows and the accelerometer rows of a log whose rows hold one sensor each (the other's cells empty or
    nan: a logger writing each sensor's events as they come), or None for any other table (every row both, or a
    row with a time missing, a triple partly missing or neither sensor: refused as it is)."""
    finite = np.isfinite(table)
    g_all, a_all = finite[:, 1:4].all(axis=1), finite[:, 4:7].all(axis=1)
    g_none, a_none = ~finite[:, 1:4].any(axis=1), ~finite[:, 4:7].any(axis=1)
    whole = finite[:, 0] & (g_all | g_none) & (a_all | a_none) & (g_all | a_all)
    if not whole.all() or bool(np.all(g_all & a_all)):
        return None
    return np.asarray(g_all, bool), np.asarray(a_all, bool)


def _merge_interleaved(
    table: NDArray[np.float64], gyro: NDArray[np.bool_], acc: NDArray[np.bool_], name: str
) -> NDArray[np.float64]:
    """The rows of an interleaved log (:func:`_interleaved_rows`) as one row per gyro sample
    (:func:`_acc_at_gyro_times`)."""
    g, a = table[gyro], table[acc]
    g = g[repair_time_order(g[:, 0], name, "gyro times")]
    a = a[repair_time_order(a[:, 0], name, "accelerometer times")]
    return _acc_at_gyro_times(g, a, name, "rows hold one sensor each")


def _acc_at_gyro_times(
    g: NDArray[np.float64], a: NDArray[np.float64], name: str, why: str
) -> NDArray[np.float64]:
    """One row per gyro sample, its specific force interpolated (linearly, per axis) from the accelerometer's
    samples around it; gyro samples outside the accelerometer's time span are dropped. Warns with the counts.

    Args:
        g, a: (N, 7) and (M, 7) rows (time, rates, specific force) of the gyro's and the accelerometer's samples,
            each in time order; g's specific force and a's rates are not read.
        name: the source, for messages.
        why: what made the streams separate, for the warning.
    """
    if len(a) < 2:
        raise OrientrackError(f"{name}: expected at least 2 accelerometer samples, got {len(a)}")
    inside = (g[:, 0] >= a[0, 0]) & (g[:, 0] <= a[-1, 0])
    out = g[inside].copy()
    for axis in range(4, 7):
        out[:, axis] = np.interp(out[:, 0], a[:, 0], a[:, axis])
    dropped = int((~inside).sum())
    left = f" ({dropped} gyro samples outside the accelerometer's span dropped)" if dropped else ""
    warn(
        f"{name}: {why} ({len(g)} gyro, {len(a)} accelerometer samples): the specific force is interpolated to the "
        f"gyro's {len(out)} times{left}"
    )
    return out


def _finite_rows(table: NDArray[np.float64], name: str, values: str, samples: str) -> NDArray[np.float64]:
    """The table, refused unless every cell is finite (naming the first bad row) and it has 2 rows or more."""
    bad = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if bad.size:
        raise OrientrackError(
            f"{name}: expected finite {values}, got {bad.size} row(s) with nan or inf (first: data row {bad[0] + 1})"
        )
    if len(table) < 2:
        raise OrientrackError(f"{name}: expected at least 2 {samples}, got {len(table)}")
    return table


def _sensor_file(
    path: PathLike,
    what: str,
    quantity: str,
    columns: tuple,
    max_bytes: int,
    unit_of_bare: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """One sensor's CSV (time and one triple, as in the module docstring), in s and the triple's unit: (times (N,),
    values (N, 3), the time column's factor to s), in time order. ``unit_of_bare``: the factor a bare
    ``timestamp`` takes (the other file's, on the same clock) instead of a guess."""
    name = str(path)
    header, data, found = _read_columns(
        path, what, max_bytes, lambda h: _time_column(h, name), lambda h: _columns(h, name, quantity, columns)
    )
    (time_col, time_factor), (cols, factor) = found
    _warn_ignored(header, [*time_col, *cols], name)
    table = _finite_rows(data[:, [*time_col, *cols]], name, "values", "samples")
    table = table[repair_time_order(table[:, 0], name, "times")]
    if time_factor == _GUESS and unit_of_bare is not None:
        time_factor = unit_of_bare
    time_factor = _time_factor(table[:, 0], time_factor, name)
    return table[:, 0] * time_factor, table[:, 1:] * factor, time_factor


def _load_two_files(gyro_path: PathLike, acc_path: PathLike, max_bytes: int) -> ImuSamples:
    """:func:`load_imu_csv` of a gyro file and an accelerometer file on one clock."""
    t_g, omega, unit = _sensor_file(gyro_path, "gyro CSV", "angular rate", GYRO_COLUMNS, max_bytes)
    # One clock, one unit: a bare timestamp of the accelerometer's (often a lower rate) is read in the gyro's.
    t_a, acc, _ = _sensor_file(acc_path, "accelerometer CSV", "specific force", ACC_COLUMNS, max_bytes, unit)
    g = np.column_stack([t_g, omega, np.full((len(t_g), 3), np.nan)])
    a = np.column_stack([t_a, np.full((len(t_a), 3), np.nan), acc])
    name = f"{gyro_path} + {acc_path}"
    table = _acc_at_gyro_times(g, a, name, "gyro and accelerometer in two files")
    if len(table) < 2:
        raise OrientrackError(f"{name}: expected at least 2 gyro samples within the accelerometer's span")
    _warn_implausible_rate(table[:, 0], name, "IMU", IMU_RATE_HZ)
    return ImuSamples(
        t_s=np.ascontiguousarray(table[:, 0]),
        omega_body_rad_s=np.ascontiguousarray(table[:, 1:4]),
        acc_body_g=np.ascontiguousarray(table[:, 4:7]),
        source=name,
    )


def load_imu_csv(
    path: PathLike, *, acc_path: PathLike | None = None, max_bytes: int = DEFAULT_MAX_FILE_BYTES
) -> ImuSamples:
    """Load a calibrated IMU log from CSV (the format in the module docstring).

    Args:
        path: the file (with ``acc_path``: the gyro's, time and rate columns).
        acc_path: the accelerometer's file (time and specific-force columns, on the gyro's clock), for a logger
            that writes each sensor to its own file; its samples are interpolated to the gyro's times.
        max_bytes: refuse larger files.
    Returns:
        ImuSamples with ``t_s`` (N,) s, ``omega_body_rad_s`` (N, 3) and ``acc_body_g`` (N, 3).
    Raises:
        OrientrackError: a missing or ambiguous column, a non-finite value (naming its row), fewer than 2
            samples, or a time earlier than the one before it.
    """
    if acc_path is not None:
        return _load_two_files(path, acc_path, max_bytes)
    name = str(path)
    header, data, found = _read_columns(
        path,
        "IMU CSV",
        max_bytes,
        lambda h: _time_column(h, name),
        lambda h: _columns(h, name, "angular rate", GYRO_COLUMNS),
        lambda h: _columns(h, name, "specific force", ACC_COLUMNS),
    )
    (time_col, time_factor), (gyro_cols, gyro_factor), (acc_cols, acc_factor) = found
    used = [*time_col, *gyro_cols, *acc_cols]
    _warn_ignored(header, used, name)
    table = data[:, used]
    interleaved = _interleaved_rows(table)
    if interleaved is not None:
        table = _merge_interleaved(table, *interleaved, name)
    table = _finite_rows(table, name, "IMU values", "IMU samples")
    if interleaved is None:
        table = table[repair_time_order(table[:, 0], name, "IMU times")]
    time_factor = _time_factor(table[:, 0], time_factor, name)
    _warn_implausible_rate(table[:, 0] * time_factor, name, "IMU", IMU_RATE_HZ)
    return ImuSamples(
        t_s=np.ascontiguousarray(table[:, 0] * time_factor),
        omega_body_rad_s=np.ascontiguousarray(table[:, 1:4] * gyro_factor),
        acc_body_g=np.ascontiguousarray(table[:, 4:7] * acc_factor),
        source=name,
    )


def load_truth_csv(path: PathLike, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> GroundTruth:
    """Load reference orientations from CSV (q_world_body, the format in the module docstring; nan rows are
    missing frames).

    Quaternions are normalised; a zero or partly non-finite one becomes a missing frame with a DataWarning.

    Args:
        path: the file.
        max_bytes: refuse larger files.
    Returns:
        GroundTruth with ``t_s`` (M,) s and ``R_world_body`` (M, 3, 3) (NaN where missing).
    Raises:
        OrientrackError: no time or quaternion columns, a non-finite time, a time earlier than the one before
            it, or no valid frame.
    """
    name = str(path)
    header, data, found = _read_columns(
        path,
        "reference CSV",
        max_bytes,
        lambda h: _time_column(h, name),
        lambda h: _columns(h, name, "quaternion", QUAT_COLUMNS),
    )
    (time_col, time_factor), (quat_cols, _) = found
    _warn_ignored(header, [*time_col, *quat_cols], name)
    t_raw = data[:, time_col[0]]
    t_s = t_raw * _time_factor(t_raw[np.isfinite(t_raw)], time_factor, name, REFERENCE_STEP_S)
    q = data[:, quat_cols]
    bad_t = np.flatnonzero(~np.isfinite(t_s))
    if bad_t.size:
        raise OrientrackError(
            f"{name}: expected finite times, got {t_s[bad_t[0]]} in data row {bad_t[0] + 1}"
        )
    norm = np.linalg.norm(q, axis=1)
    finite = np.isfinite(q).all(axis=1)
    zero = finite & (norm < 1e-6)
    if zero.any():
        first = np.flatnonzero(zero)[0] + 1
        warn(f"{name}: {int(zero.sum())} zero quaternion(s) set to missing (first: data row {first})")
    ok = finite & ~zero
    R = np.full((len(q), 3, 3), np.nan)
    R[ok] = quat.to_matrix(q[ok] / norm[ok, None])
    if header[quat_cols[0]] == _NED_WORLD_QUAT:
        R[ok] = np.diag([1.0, -1.0, -1.0]) @ R[ok]
    partial = ~finite & ~np.isnan(q).all(axis=1)  # some entries finite: damaged, not simply missing
    R[partial] = np.inf  # validate_rotations warns about these and sets them missing
    t_s, R = validate_rotations(t_s, R, name, "reference")
    _warn_implausible_rate(t_s, name, "reference", (1.0, 1e5))
    return GroundTruth(t_s=np.ascontiguousarray(t_s), R_world_body=np.ascontiguousarray(R), source=name)


def format_imu_csv(imu: ImuSamples) -> str:
    """The text of an IMU CSV in orientrack's units (header ``t_s,gx_rad_s,...,az_g``), as load_imu_csv reads.

    Args:
        imu: the samples.
    Returns:
        The file's text (times to 1 µs, rates and specific forces to 9 decimals).
    """
    t, w, a = check_imu_samples(imu)
    return format_csv(
        "t_s,gx_rad_s,gy_rad_s,gz_rad_s,ax_g,ay_g,az_g", "%.6f" + ",%.9f" * 6, np.column_stack([t, w, a])
    )
