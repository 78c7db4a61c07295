"""Shared test fixtures: where the real data live, the rule for when they are missing, and a smooth trajectory.

The data directory is ``$ORIENTRACK_DATA``, by default ``<repo>/../shared/data``. If a test needs data that
are not there it is skipped, unless ``ORIENTRACK_REQUIRE_DATA=1`` (CI with data), where it fails instead.
"""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # before anything imports matplotlib

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
DATA_DIR = Path(os.environ.get("ORIENTRACK_DATA", REPO / ".." / "shared" / "data")).resolve()


def require_data(path: str | os.PathLike[str]) -> Path:
    """Return ``path`` (absolute, or relative to the data directory) if it exists; else skip, or fail when
    ``ORIENTRACK_REQUIRE_DATA=1``.

    Usable from any test module (``from conftest import require_data``) or as the ``require_data`` fixture.
    """
    p = Path(path)
    if not p.is_absolute():
        p = DATA_DIR / p
    if not p.exists():
        message = f"test data not found: {p} (set ORIENTRACK_DATA to the shared data directory)"
        if os.environ.get("ORIENTRACK_REQUIRE_DATA") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return p


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The shared real-data directory (skip, or fail with ORIENTRACK_REQUIRE_DATA=1, if it is missing)."""
    return require_data(DATA_DIR)


@pytest.fixture(name="require_data", scope="session")
def require_data_fixture():
    """The :func:`require_data` helper, as a fixture."""
    return require_data


def smooth_rotations(n: int = 400):  # noqa: ANN201 - (t_s (n,), R_world_body (n, 3, 3)) ndarrays
    """A smooth 100 Hz test trajectory: roll and pitch oscillate by 0.3 and 0.2 rad, yaw turns at 2 rad/s.

    Returns:
        t_s: (n,) s; R_world_body: (n, 3, 3).
    """
    import numpy as np

    from orientrack import so3

    t = np.arange(n) * 0.01
    rpy = np.stack([0.3 * np.sin(2 * t), 0.2 * np.sin(3 * t + 1), 2.0 * t], axis=-1)
    return t, so3.from_rpy(rpy)


@pytest.fixture(scope="session")
def recording_with_lockup():  # noqa: ANN201 - (SyntheticRecording, ImuSamples, (N,) bool dropout mask)
    """A 30 s synthetic recording with a 1.5 s gyro lock-up at 12 s (seed 3), calibrated with the datasheet, and
    its dropout mask: (rec, imu, mask)."""
    from orientrack import calibration, dropouts, synth

    rec = synth.make_recording(
        synth.SynthConfig(duration_s=30.0, cam_rate_hz=0.0, dropouts=((12.0, 1.5),), seed=3)
    )
    imu = calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))
    mask = dropouts.dropout_mask(len(imu.t_s), dropouts.detect_gyro_dropouts(rec.raw))
    return rec, imu, mask
