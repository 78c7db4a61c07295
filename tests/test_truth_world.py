"""Tests of orientrack.truth_world: which way is up in a reference's world, and the reference turned to z up."""

from __future__ import annotations

import numpy as np
import pytest

from orientrack import so3
from orientrack.data import GroundTruth
from orientrack.truth_world import levelled, world_up


@pytest.fixture
def recording(recording_with_lockup):
    return recording_with_lockup  # conftest's: (rec, imu, mask)


@pytest.mark.parametrize(
    "axis, R_world_zup",
    [
        ("+z", np.eye(3)),
        ("+y", so3.exp(np.array([-np.pi / 2, 0.0, 0.0]))),  # OptiTrack's convention: up along +y
        ("-x", so3.exp(np.array([0.0, -np.pi / 2, 0.0]))),
        ("-z", so3.exp(np.array([np.pi, 0.0, 0.0]))),
    ],
)
def test_world_up_finds_the_axis_and_levels_it(recording, axis, R_world_zup):
    """A reference given in a world whose up is another axis: the accelerometer at slow turns finds that axis
    (within 5°), and the reference levelled by the quarter or half turn is the z-up one up to a turn about z
    (tilt error 0)."""
    from orientrack import evaluate

    rec, imu, mask = recording
    truth = GroundTruth(rec.truth.t_s, R_world_zup @ rec.truth.R_world_body, "mocap")
    up = world_up(imu, truth, dropout_mask=mask)
    assert up is not None and up.axis == axis and up.off_axis_deg < 5.0 and up.samples > 100
    np.testing.assert_allclose(up.R_zup_world @ up.up_world, [0, 0, 1], atol=0.09)
    back = levelled(truth, up.R_zup_world)
    tilt = evaluate.tilt_error(back.R_world_body, rec.truth.R_world_body)
    assert np.degrees(tilt).max() < 1e-9
    far = GroundTruth(rec.truth.t_s + 1e4, rec.truth.R_world_body, "mocap")  # no overlap: nothing to measure
    assert world_up(imu, far) is None
