"""The synthetic generator's known answer is consistent with itself and with the datasheet model."""

import numpy as np
import pytest

from orientrack import quat, synth


@pytest.fixture(scope="module")
def rec():
    return synth.make_recording(
        synth.SynthConfig(duration_s=20.0, cam_rate_hz=0, dropouts=((8.0, 1.5),), seed=3)
    )


def test_shapes_and_rates(rec):
    n = len(rec.raw.t_s)
    assert rec.raw.acc_counts.shape == (n, 3) and rec.raw.gyro_counts.shape == (n, 3)
    assert np.all(np.diff(rec.raw.t_s) > 0)
    rate = 1.0 / np.median(np.diff(rec.raw.t_s))
    assert 95 < rate < 105
    assert rec.truth.R_world_body.shape == (len(rec.truth.t_s), 3, 3)
    assert rec.camera is None


def test_counts_are_quantised_10_bit(rec):
    for counts in (rec.raw.gyro_counts, np.abs(rec.raw.acc_counts)):
        np.testing.assert_array_equal(counts, np.round(counts))
        assert counts.min() >= 0 and counts.max() <= 1023
    assert np.all(rec.raw.acc_counts[:, :2] <= 0), "Ax, Ay are stored sign-flipped"


def test_true_rate_integrates_to_true_trajectory(rec):
    q = rec.q_world_body_true
    dt = np.diff(rec.raw.t_s)
    q_int = [q[0]]
    for k in range(len(dt)):
        q_int.append(
            quat.normalize(quat.multiply(q_int[-1], quat.from_rotvec(rec.omega_body_rad_s_true[k] * dt[k])))
        )
    err = quat.angle_between(np.array(q_int), q)
    assert err.max() < 1e-6  # round-off accumulated over 2000 steps


def test_static_start_and_gravity(rec):
    static = (rec.raw.t_s - rec.raw.t_s[0]) < 2.5
    np.testing.assert_allclose(
        quat.angle_between(rec.q_world_body_true[static], quat.identity()), 0.0, atol=1e-12
    )
    # The datasheet model turns the static accelerometer counts back into +1 g along body z.
    acc_g = (rec.raw.acc_counts[static] - np.array(rec.config.acc_bias_counts)) / (0.3 * 1023 / 3.3)
    np.testing.assert_allclose(acc_g.mean(axis=0), [0, 0, 1], atol=0.01)
    gyro = (rec.raw.gyro_counts[static] - np.array(rec.config.gyro_bias_counts)) / (3.33e-3 * 1023 / 3.3)
    np.testing.assert_allclose(gyro.mean(axis=0), 0.0, atol=0.5)  # deg/s


def test_dropout_locks_gyro_at_zero_rate_level(rec):
    assert len(rec.dropout_intervals) == 1
    a, b = rec.dropout_intervals[0]
    t = rec.raw.t_s - rec.raw.t_s[0]
    assert abs(t[a] - 8.0) < 0.02 and abs(t[b] - 9.5) < 0.02
    assert np.all(np.abs(rec.raw.gyro_counts[a:b] - synth.GYRO_LOCK_COUNTS) <= 1)
    assert np.linalg.norm(rec.omega_body_rad_s_true[a:b], axis=1).max() > 0.05, "the body keeps turning"


def test_truth_matches_trajectory_and_sweeps_heading(rec):
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    i = np.searchsorted(rec.raw.t_s, rec.truth.t_s[100])
    assert quat.angle_between(q_truth[100], rec.q_world_body_true[i]) < 0.02
    yaw = np.unwrap(np.arctan2(rec.truth.R_world_body[:, 1, 0], rec.truth.R_world_body[:, 0, 0]))
    assert yaw.max() - yaw.min() > np.radians(300)


def test_same_seed_same_recording():
    cfg = synth.SynthConfig(duration_s=8.0, cam_rate_hz=0, seed=11)
    a, b = synth.make_recording(cfg), synth.make_recording(cfg)
    np.testing.assert_array_equal(a.raw.gyro_counts, b.raw.gyro_counts)


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="expected duration_s > static_s"):
        synth.make_recording(synth.SynthConfig(duration_s=2.0, static_s=3.0))


def test_procedural_scene_is_textured():
    scene = synth.procedural_scene(256, 128, seed=1)
    assert scene.shape == (128, 256, 3) and scene.dtype == np.uint8
    band = scene[40:80].astype(float)
    assert band.std() > 30, "the horizon band must carry texture for stitching and matching"
    # Periodic in azimuth up to the skyline blocks: the left and right edges are both valid image content.
    assert scene[:, 0].std() > 10 and scene[:, -1].std() > 10
