"""Data loading for the benchmarks, through the package's own loaders (no plain pickle.load anywhere).

ECE276A train sets are calibrated with the datasheet and their detected static interval, exactly as
``orientrack track`` does without ``--calibration``; BROAD trials are already calibrated.
"""

from __future__ import annotations

import os
from pathlib import Path

from orientrack import calibration, io
from orientrack.data import ImuSamples

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("ORIENTRACK_DATA", REPO.parent / "shared" / "data"))


def ece276a_imu(n: int) -> ImuSamples:
    """ECE276A train set n, datasheet calibration, biases from the detected initial static interval."""
    raw = io.load_imu(DATA / "ece276a" / "trainset" / "imu" / f"imuRaw{n}.p")
    return calibration.apply_calibration(raw, calibration.calibrate_datasheet(raw))


def broad_trials() -> list[Path]:
    """The BROAD trial files under the data directory, sorted."""
    return sorted((DATA / "broad" / "data_mat").glob("*.mat"))


def broad_imu(path: Path) -> ImuSamples:
    """The calibrated samples of one BROAD trial."""
    return io.load_broad(path).imu


def stitch_scene(data: Path, n_frames: int):  # noqa: ANN201 - (photo, q_world_body)
    """The panorama speed benchmarks' scene: the Rhein 3 equirect photo at 4096 x 2048, and ``n_frames`` body
    orientations at 20 Hz along the VICON of ECE276A sets 1, 2, 8 and 9 (run back and forth to length).

    Returns:
        ((2048, 4096, 3) uint8 photo, (n_frames, 4) wxyz q_world_body).
    """
    import numpy as np

    from orientrack import quat
    from orientrack.panorama import frame_orientations
    from orientrack.panorama.bench import _load_photo, _resize, _truth

    photo = _resize(_load_photo(data / "images/equirect/huginsample_rhein3_rodenkirchen.jpg"), (4096, 2048))
    qs = []
    for n in (1, 2, 8, 9):
        t, q = _truth(data, n)
        qs.append(frame_orientations(np.arange(t[0], t[-1], 0.05), t, q, "slerp"))
    q_all = np.concatenate(qs)
    while len(q_all) < n_frames:
        q_all = np.concatenate([q_all, q_all[::-1]])
    return photo, quat.normalize(q_all[:n_frames])
