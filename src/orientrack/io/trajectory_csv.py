"""Trajectory CSV files: header ``t_s,qw,qx,qy,qz`` (q_world_body, wxyz), one row per sample.

What ``orientrack track`` writes (``trajectory.csv``) and ``orientrack panorama --trajectory`` reads.
"""

from __future__ import annotations

import csv
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from orientrack.data import Trajectory
from orientrack.errors import OrientrackError

_ROW = "%.6f,%.9f,%.9f,%.9f,%.9f\n"
_ROWS_PER_BLOCK = 50_000


def format_trajectory_csv(t_s: ArrayLike, q_world_body: ArrayLike) -> str:
    """The text of a trajectory CSV: header ``t_s,qw,qx,qy,qz``, one row per sample.

    Args:
        t_s: (N,) times, s.
        q_world_body: (N, 4) wxyz unit quaternions.
    Returns:
        The file's text.
    """
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(q_world_body, dtype=float)
    if t.ndim != 1 or q.shape != (t.shape[0], 4):
        raise OrientrackError(f"expected t_s (N,) and q_world_body (N, 4), got {t.shape} and {q.shape}")
    data = np.column_stack([t, q])
    # The text np.savetxt writes with these formats, byte for byte, at twice its speed: one % over a block of
    # rows instead of one per row.
    parts = ["t_s,qw,qx,qy,qz\n"]
    for i in range(0, len(data), _ROWS_PER_BLOCK):
        block = data[i : i + _ROWS_PER_BLOCK]
        parts.append((_ROW * len(block)) % tuple(block.ravel().tolist()))
    return "".join(parts)


def load_trajectory_csv(path: Path) -> Trajectory:
    """Read a ``t_s,qw,qx,qy,qz`` trajectory CSV.

    Args:
        path: the CSV file.
    Returns:
        Trajectory with (N,) times and (N, 4) normalised q_world_body.
    """
    path = Path(path)
    try:
        with path.open(newline="") as f:
            header = next(csv.reader(f))
            if [h.strip() for h in header] != ["t_s", "qw", "qx", "qy", "qz"]:
                raise OrientrackError(f"{path}: expected header t_s,qw,qx,qy,qz, got {','.join(header)}")
            with warnings.catch_warnings():  # a header without rows: NumPy warns, the check below says it
                warnings.simplefilter("ignore", UserWarning)
                data = np.loadtxt(f, delimiter=",", ndmin=2)
    except (OSError, StopIteration, ValueError) as exc:
        if isinstance(exc, OrientrackError):
            raise
        raise OrientrackError(
            f"{path}: expected a trajectory CSV with header t_s,qw,qx,qy,qz ({exc})"
        ) from exc
    if len(data) < 1:
        raise OrientrackError(f"{path}: expected at least one row after the header t_s,qw,qx,qy,qz, got none")
    if data.shape[1] != 5 or not np.all(np.isfinite(data)):
        raise OrientrackError(f"{path}: expected finite rows of 5 numbers, got array of shape {data.shape}")
    if np.any(np.diff(data[:, 0]) < 0):
        raise OrientrackError(f"{path}: expected non-decreasing t_s")
    q = data[:, 1:]
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms < 1e-6):
        raise OrientrackError(f"{path}: expected nonzero quaternions, got a zero row")
    return Trajectory(t_s=data[:, 0], q_world_body=q / norms[:, None], source=str(path))
