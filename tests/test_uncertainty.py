"""The GN solution's orientation covariance: the block recursion against a dense inverse, its tilt and heading
σ against Monte Carlo errors under an exact noise model, and ``track --uncertainty``'s outputs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from orientrack import evaluate, pipeline, quat, synth, trajectory
from orientrack.cli import main
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.pipeline import uncertainty
from orientrack.trajectory import banded


def _block_tridiagonal(rng: np.random.Generator, T: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = T * m
    J = rng.normal(size=(2 * n, n)) * (np.abs(np.subtract.outer(np.arange(2 * n) // 2, np.arange(n))) < m)
    near = np.abs(np.subtract.outer(np.arange(n) // m, np.arange(n) // m)) <= 1
    H = (J.T @ J) * near + 0.5 * np.eye(n)
    A = np.stack([H[t * m : (t + 1) * m, t * m : (t + 1) * m] for t in range(T)], -1)
    U = np.stack([H[t * m : (t + 1) * m, (t + 1) * m : (t + 2) * m] for t in range(T - 1)], -1)
    return H, A, U


@pytest.mark.parametrize("m", [3, 6, 9])
def test_inverse_diagonal_blocks_match_a_dense_inverse_with_and_without_a_border(m):
    rng = np.random.default_rng(m)
    T, k = 30, 3
    H, A, U = _block_tridiagonal(rng, T, m)
    dense = np.linalg.inv(H)
    blocks = banded.inverse_diagonal_blocks(A, U)
    for t in range(T):
        np.testing.assert_allclose(blocks[t], dense[t * m : (t + 1) * m, t * m : (t + 1) * m], atol=1e-12)
    C = rng.normal(size=(T * m, k))
    D = C.T @ np.linalg.solve(H, C) + 2.0 * np.eye(k)
    full = np.linalg.inv(np.block([[H, C], [C.T, D]]))
    border = np.stack([C[t * m : (t + 1) * m] for t in range(T)], -1)
    bordered = banded.inverse_diagonal_blocks(A, U, border, D)
    for t in range(T):
        np.testing.assert_allclose(bordered[t], full[t * m : (t + 1) * m, t * m : (t + 1) * m], atol=1e-12)
    assert not np.allclose(bordered, blocks), "the border's states must widen the marginals"
    with pytest.raises(np.linalg.LinAlgError):
        banded.inverse_diagonal_blocks(-A, U)
    with pytest.raises(ValueError, match="corner"):
        banded.inverse_diagonal_blocks(A, U, border)


def test_tilt_and_heading_sigma_come_from_the_world_frame_covariance():
    cov = np.diag([1e-4, 4e-4, 9e-4])
    tilt, heading = evaluate.tilt_heading_sigma(np.eye(3), cov)
    assert tilt == pytest.approx(np.sqrt(5e-4)) and heading == pytest.approx(0.03)
    # The body's y axis along world z: the body-y variance is now the heading's.
    R = quat.to_matrix(quat.from_rotvec([np.pi / 2, 0.0, 0.0]))
    tilt, heading = evaluate.tilt_heading_sigma(R[None], cov[None])
    assert tilt[0] == pytest.approx(np.sqrt(1e-4 + 9e-4)) and heading[0] == pytest.approx(0.02)


SIGMA_W, SIGMA_A = 0.01, 0.02


@pytest.fixture(scope="module")
def exact_model_recording():
    rec = synth.make_recording(
        synth.SynthConfig(duration_s=8.0, static_s=1.0, cam_rate_hz=0.0, seed=1, timestamp_jitter=0.0)
    )
    return rec.raw.t_s, rec.omega_body_rad_s_true, quat.to_matrix(rec.q_world_body_true)


@pytest.mark.parametrize(
    "extra",
    [dict(estimate_bias=False), dict(), dict(bias_random_walk_rad_s2=1e-4)],
    ids=["no-bias", "constant-bias", "random-walk-bias"],
)
def test_sigma_matches_the_errors_when_the_noise_model_is_exact(exact_model_recording, extra):
    """White Gaussian gyro and accelerometer noise of the σ the solver is told, no linear acceleration: over 12
    noise draws the RMS tilt error is the RMS σ_tilt (measured 1.05 / 1.01 / 1.00) and the RMS heading change
    from the start the RMS σ_heading (1.04 / 0.91 / 0.91); 98 % of the tilt errors fall within 2σ."""
    t, w, R_true = exact_model_recording
    options = trajectory.SolverOptions(
        gyro_noise_rad_s=SIGMA_W,
        acc_noise_g=SIGMA_A,
        robust_loss=None,
        acc_magnitude_sigma=None,
        rest_detection=False,
        covariance=True,
        tolerance=1e-12,
        **extra,
    )
    tilt_err, tilt_sig, head_err, head_sig = [], [], [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        imu = ImuSamples(
            t, w + rng.normal(0, SIGMA_W, w.shape), R_true[:, 2, :] + rng.normal(0, SIGMA_A, (len(t), 3))
        )
        res = trajectory.solve(imu, solver="gn", options=options)
        R = quat.to_matrix(res.q_world_body)
        s_tilt, s_head = evaluate.tilt_heading_sigma(R, res.orientation_cov)
        tilt_err.append(evaluate.tilt_error(R, R_true))
        tilt_sig.append(s_tilt)
        rel = quat.multiply(res.q_world_body, quat.from_matrix(R_true) * [1, -1, -1, -1])
        psi = np.unwrap(2.0 * np.arctan2(rel[:, 3], rel[:, 0]))
        head_err.append(psi - psi[0])
        head_sig.append(s_head)
    e, s = np.concatenate(tilt_err), np.concatenate(tilt_sig)
    ratio = np.sqrt(np.mean(e**2) / np.mean(s**2))
    assert 0.85 < ratio < 1.2, ratio
    assert np.mean(e <= 2 * s) > 0.95
    h_ratio = np.sqrt(np.mean(np.concatenate(head_err) ** 2) / np.mean(np.concatenate(head_sig) ** 2))
    assert 0.75 < h_ratio < 1.3, h_ratio


def test_covariance_comes_with_every_gn_model_and_only_when_asked(exact_model_recording):
    t, w, R_true = exact_model_recording
    imu = ImuSamples(t, w, R_true[:, 2, :])
    assert trajectory.solve(imu, solver="gn").orientation_cov is None
    assert (
        trajectory.solve(imu, solver="pgd", options=trajectory.SolverOptions(covariance=True)).orientation_cov
        is None
    )
    models = (dict(velocity_prior_m_s=0.1), dict(gyro_scale_prior=0.01), dict(bias_random_walk_rad_s2=1e-4))
    for extra in models:
        res = trajectory.solve(imu, solver="gn", options=trajectory.SolverOptions(covariance=True, **extra))
        cov = res.orientation_cov
        assert cov is not None and cov.shape == (len(t), 3, 3)
        np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-18)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
    # The original cost weighs every residual 1: its inverse Gauss-Newton matrix is no covariance, none is given.
    original = trajectory.SolverOptions(covariance=True, cost="original")
    assert trajectory.solve(imu, solver="gn", options=original).orientation_cov is None


def test_track_uncertainty_writes_sigmas_with_the_heading_unobservable_after_a_dropout(tmp_path, capsys):
    """A synthetic log with a gyro lock-up at 9-10.2 s: uncertainty.csv holds every sample's σ, the heading's
    empty from the lock-up on; the tilt σ grows inside it (the accelerometer alone); metrics.json compares the
    tilt error with σ; --uncertainty needs the GN solver."""
    rec = synth.make_recording(
        synth.SynthConfig(duration_s=16.0, cam_rate_hz=0.0, dropouts=((9.0, 1.2),), seed=5)
    )
    files = pipeline.write_synthetic_files(rec, tmp_path / "in")
    out = tmp_path / "out"
    argv = ["track", str(files["imu"]), "--vicon", str(files["vicon"]), "--uncertainty", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    rows = list(csv.DictReader((out / "uncertainty.csv").open()))
    assert len(rows) == len(rec.raw.t_s)
    t = np.array([float(r["t_s"]) for r in rows]) - float(rows[0]["t_s"])
    tilt = np.array([float(r["tilt_sigma_deg"]) for r in rows])
    known = np.array([r["heading_sigma_deg"] != "" for r in rows])
    start = rec.dropout_intervals[0][0]
    assert known[:start].all() and not known[start:].any()
    a, b = rec.dropout_intervals[0]
    assert np.median(tilt[a:b]) > 3 * np.median(tilt[:a])
    m = json.loads((out / "metrics.json").read_text())["gn"]["uncertainty"]
    assert m["heading_observable_until_s"] == pytest.approx(t[start], abs=1e-6)
    assert 0.1 < m["tilt_error_over_sigma"] < 10.0
    assert 0.0 <= m["tilt_within_2_sigma"] <= 1.0
    assert m["tilt_within_2_sigma_expected"] == pytest.approx(uncertainty.WITHIN_2_SIGMA_EXPECTED)
    with pytest.raises(OrientrackError, match="expected solver 'gn' with uncertainty"):
        pipeline.track(
            files["imu"], files["vicon"], config=pipeline.TrackConfig(solver="pgd", uncertainty=True)
        )
    for config in (
        pipeline.TrackConfig(cost="original", uncertainty=True),
        pipeline.TrackConfig(options=trajectory.SolverOptions(cost="original"), uncertainty=True),
    ):
        with pytest.raises(OrientrackError, match="expected the full cost with uncertainty"):
            pipeline.track(files["imu"], files["vicon"], config=config)
