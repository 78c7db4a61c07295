"""Data loading for the solver benchmarks, through the package's own loaders (no plain pickle.load anywhere).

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
