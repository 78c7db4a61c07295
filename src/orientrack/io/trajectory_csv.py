"""Trajectory CSV files: header ``t_s,qw,qx,qy,qz`` (q_world_body, wxyz), one row per sample.

What ``orientrack track`` writes (``trajectory.csv``) and ``orientrack panorama --trajectory`` reads.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from orientrack.data import Trajectory
from orientrack.errors import OrientrackError
from orientrack.io._csv import format_csv, read_csv_table
from orientrack.io._files import PathLike
from orientrack.io.safe_pickle import DEFAULT_MAX_FILE_BYTES

HEADER = ("t_s", "qw", "qx", "qy", "qz")


def format_trajectory_csv(t_s: ArrayLike, q_world_body: ArrayLike) -> str:
    """The text of a trajectory CSV: header ``t_s,qw,qx,qy,qz``, one row per sample.

    Args:
        t_s: (N,) times, s.
        q_world_body: (N, 4) wxyz unit quaternions.
    Returns:
        The file's text (times to 1 µs, quaternions to 9 decimals).
    """
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(q_world_body, dtype=float)
    if t.ndim != 1 or q.shape != (t.shape[0], 4):
        raise OrientrackError(f"expected t_s (N,) and q_world_body (N, 4), got {t.shape} and {q.shape}")
    return format_csv(",".join(HEADER), "%.6f" + ",%.9f" * 4, np.column_stack([t, q]))


def load_trajectory_csv(path: PathLike, *, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> Trajectory:
    """Read a ``t_s,qw,qx,qy,qz`` trajectory CSV.

    Args:
        path: the CSV file.
        max_bytes: refuse larger files (as every loader, see :func:`orientrack.io.safe_pickle.open_capped`).
    Returns:
        Trajectory with (N,) times and (N, 4) normalised q_world_body.
    Raises:
        OrientrackError: a missing, unreadable or too large file, another header, no row, a cell that is not a
            finite number (naming its row), decreasing times or a zero quaternion.
    """
    name = str(path)
    header, data = read_csv_table(path, "trajectory CSV", max_bytes=max_bytes)
    if tuple(header) != HEADER:
        raise OrientrackError(f"{name}: expected header {','.join(HEADER)}, got {','.join(header)}")
    if len(data) < 1:
        raise OrientrackError(
            f"{name}: expected at least one row after the header {','.join(HEADER)}, got none"
        )
    bad = np.flatnonzero(~np.isfinite(data).all(axis=1))
    if bad.size:
        raise OrientrackError(
            f"{name}: expected finite rows of 5 numbers, got nan or inf in data row {bad[0] + 1}"
        )
    if np.any(np.diff(data[:, 0]) < 0):
        raise OrientrackError(f"{name}: expected non-decreasing t_s")
    q = data[:, 1:]
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms < 1e-6):
        raise OrientrackError(f"{name}: expected nonzero quaternions, got a zero row")
    return Trajectory(t_s=data[:, 0], q_world_body=q / norms[:, None], source=name)
