"""Peer wrappers: each filter's quaternion order and frame, checked on synthetic cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from orientrack import quat, so3
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.peers import PEERS, heading_rad, peer_available, run_peer

RATE_HZ = 100.0
UP = np.array([0.0, 0.0, 1.0])

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _needs(name: str) -> None:
    if not peer_available(name):
        pytest.skip(f"peer {name} not installed")


def _static(R_world_body: np.ndarray, n: int = 1200) -> ImuSamples:
    t_s = np.arange(n) / RATE_HZ
    acc = np.tile(R_world_body.T @ UP, (n, 1))
    return ImuSamples(t_s, np.zeros((n, 3)), acc, "synthetic")


def _from_body_rates(t_s: np.ndarray, omega: np.ndarray) -> tuple[ImuSamples, np.ndarray]:
    """Exact samples for q_{t+1} = q_t exp(ω_t Δt) from identity, acc = gravity in the body frame."""
    q = np.empty((t_s.size, 4))
    q[0] = quat.identity()
    steps = quat.from_rotvec(omega[:-1] * np.diff(t_s)[:, None])
    for k in range(t_s.size - 1):
        q[k + 1] = quat.multiply(q[k], steps[k])
    acc = quat.rotate(quat.conjugate(q), UP)
    return ImuSamples(t_s, omega, acc, "synthetic"), q


def _heading_aligned_error_deg(q_est: np.ndarray, q_true: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Angle error after the one rotation about world z that best aligns q_est to q_true on mask."""
    M = np.einsum("nij,nkj->ik", quat.to_matrix(q_est[mask]), quat.to_matrix(q_true[mask]))
    psi = np.arctan2(M[0, 1] - M[1, 0], M[0, 0] + M[1, 1])
    q_z = np.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])
    return np.rad2deg(quat.angle_between(quat.multiply(q_z, q_est), q_true))


@pytest.mark.parametrize("name", PEERS)
@pytest.mark.parametrize("rpy_deg", [(30.0, 0.0, 0.0), (0.0, 20.0, 0.0), (-25.0, 15.0, 0.0)])
def test_static_tilt_comes_out_as_roll_and_pitch(name: str, rpy_deg: tuple[float, float, float]) -> None:
    # Body rolled +30° about x must come out as +30° roll (wxyz order, q_world_body, world z up).
    _needs(name)
    R = so3.from_rpy(np.deg2rad(rpy_deg))
    q = run_peer(name, _static(R))
    assert q.shape == (1200, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    roll, pitch, _ = np.rad2deg(so3.to_rpy(quat.to_matrix(q[-1])))
    assert roll == pytest.approx(rpy_deg[0], abs=0.05)
    assert pitch == pytest.approx(rpy_deg[1], abs=0.05)
    # gravity reconstructed in the body frame equals the accelerometer direction
    np.testing.assert_allclose(quat.rotate(quat.conjugate(q[-1]), UP), R.T @ UP, atol=1e-3)


@pytest.mark.parametrize("name", PEERS)
def test_yaw_about_body_z_is_positive_heading(name: str) -> None:
    # 3.5 s still (imufusion holds heading at zero during its 3 s start-up), then +90° about body z.
    _needs(name)
    t_s = np.arange(int(6.0 * RATE_HZ)) / RATE_HZ
    omega = np.zeros((t_s.size, 3))
    turning = (t_s >= 3.5) & (t_s < 3.5 + np.pi / 2)
    omega[turning, 2] = 1.0
    imu, q_true = _from_body_rates(t_s, omega)
    q = run_peer(name, imu)
    still = t_s < 3.4
    turn = np.rad2deg(heading_rad(q[-1]) - np.median(heading_rad(q[still])))
    assert np.rad2deg(heading_rad(q_true[-1])) == pytest.approx(90.0, abs=1.2)
    assert turn == pytest.approx(np.rad2deg(heading_rad(q_true[-1])), abs=1.0)


@pytest.mark.parametrize("name", PEERS)
def test_tracks_a_known_three_axis_motion(name: str) -> None:
    # Smoothly varying rates about all three axes after a still start: after removing the peer's own
    # heading, each filter must follow the true q_world_body closely (pure rotation: acc is gravity only).
    _needs(name)
    t_s = np.arange(int(10.0 * RATE_HZ)) / RATE_HZ
    ramp = np.clip((t_s - 3.5) / 0.5, 0.0, 1.0)[:, None]
    omega = ramp * np.stack(
        [0.8 * np.sin(1.3 * t_s), 0.6 * np.cos(0.9 * t_s + 0.4), 0.7 * np.sin(0.5 * t_s + 1.0)], axis=1
    )
    imu, q_true = _from_body_rates(t_s, omega)
    q = run_peer(name, imu)
    err = _heading_aligned_error_deg(q, q_true, t_s > 3.5)
    assert np.sqrt(np.mean(err[t_s > 3.5] ** 2)) < 1.0
    # and tilt (gravity direction in the body frame) is right throughout, no heading involved
    g_est = quat.rotate(quat.conjugate(q), UP)
    tilt_deg = np.rad2deg(np.arccos(np.clip(np.sum(g_est * imu.acc_body_g, axis=1), -1, 1)))
    assert np.max(tilt_deg[t_s > 3.5]) < 1.5


def test_forward_timing_matches_our_gyro_integration() -> None:
    # VQF with forward timing integrates exactly like q_{t+1} = q_t exp(ω_t Δt); native runs a sample ahead.
    _needs("vqf")
    t_s = np.arange(int(4.0 * RATE_HZ)) / RATE_HZ
    omega = np.stack([2.0 * np.sin(3.0 * t_s), 1.5 * np.cos(2.0 * t_s), 1.0 + 0 * t_s], axis=1)
    imu, q_true = _from_body_rates(t_s, omega)
    fwd = np.rad2deg(quat.angle_between(run_peer("vqf", imu, gyro_timing="forward"), q_true))
    nat = np.rad2deg(quat.angle_between(run_peer("vqf", imu, gyro_timing="native"), q_true))
    assert np.sqrt(np.mean(fwd**2)) < 0.05
    assert np.sqrt(np.mean(nat**2)) > 0.5  # one sample of a ~2.5 rad/s motion is ~1.4°


@pytest.mark.parametrize("name", ["madgwick", "mahony", "imufusion"])
def test_per_sample_dt_is_used(name: str) -> None:
    # Irregular sampling: a peer that honours per-sample dt integrates a +90° yaw correctly.
    _needs(name)
    rng = np.random.default_rng(0)
    dt = np.where(rng.random(1100) < 0.5, 0.004, 0.008)  # mean 6 ms, not the packages' 10 ms default
    t_s = np.concatenate([[0.0], np.cumsum(dt)])
    omega = np.zeros((t_s.size, 3))
    omega[(t_s >= 3.5) & (t_s < 3.5 + np.pi / 2), 2] = 1.0
    imu, q_true = _from_body_rates(t_s, omega)
    q = run_peer(name, imu)
    turn = np.rad2deg(heading_rad(q[-1]) - heading_rad(q[int(np.searchsorted(t_s, 3.3))]))
    assert turn == pytest.approx(np.rad2deg(heading_rad(q_true[-1])), abs=1.0)


def test_q0_sets_the_initial_heading_only() -> None:
    _needs("madgwick")
    R = so3.from_rpy(np.deg2rad([10.0, -5.0, 0.0]))
    imu = _static(R, n=300)
    q0 = quat.from_matrix(so3.from_rpy(np.deg2rad([0.0, 0.0, 40.0])))
    q = run_peer("madgwick", imu, q0=q0)
    rpy = np.rad2deg(so3.to_rpy(quat.to_matrix(q[-1])))
    np.testing.assert_allclose(rpy, [10.0, -5.0, 40.0], atol=0.05)


def test_bad_input_raises_clear_errors() -> None:
    imu = _static(np.eye(3), n=10)
    with pytest.raises(OrientrackError, match="expected a peer name"):
        run_peer("kalman", imu)
    with pytest.raises(OrientrackError, match="expected gyro_timing"):
        run_peer("vqf", imu, gyro_timing="backwards")
    bad = ImuSamples(imu.t_s[::-1].copy(), imu.omega_body_rad_s, imu.acc_body_g)
    with pytest.raises(OrientrackError, match="strictly increasing"):
        run_peer("madgwick", bad)
    short = ImuSamples(imu.t_s, imu.omega_body_rad_s[:5], imu.acc_body_g)
    with pytest.raises(OrientrackError, match=r"expected ImuSamples"):
        run_peer("madgwick", short)
    nan = ImuSamples(imu.t_s, np.full((10, 3), np.nan), imu.acc_body_g)
    with pytest.raises(OrientrackError, match="finite"):
        run_peer("madgwick", nan)
    with pytest.raises(OrientrackError, match="q0"):
        run_peer("madgwick", imu, q0=[0.0, 0.0, 0.0, 0.0])
    with pytest.raises(OrientrackError, match="expected a peer name"):
        peer_available("kalman")


def test_missing_package_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        if name == "vqf" or name.startswith("vqf."):
            raise ImportError("No module named 'vqf'")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(__import__("sys").modules, "vqf", raising=False)
    monkeypatch.setattr(builtins, "__import__", fake_import)
    monkeypatch.setattr("importlib.import_module", lambda n: fake_import(n))
    with pytest.raises(OrientrackError, match=r"orientrack\[bench\]"):
        run_peer("vqf", _static(np.eye(3), n=10))
