"""Synthetic recordings with a known answer: trajectory, raw 10-bit IMU counts, ground truth, camera frames.

The generator mimics the ECE276A rig: a body that starts at rest, then turns mostly about the vertical (a
panorama sweep) while rolling and pitching by a few tens of degrees; an IMU that reports 10-bit ADC counts with
biases, scale errors, white noise and quantisation at about 100 Hz with jittered time stamps; motion capture at
about 100 Hz on a slightly offset clock; and a 320 x 240 camera at about 20 Hz rendered out of an equirectangular
scene (a procedurally generated one by default).

The gyroscope reports the rate that, integrated with the package's own scheme
q_{t+1} = q_t ∘ exp(ω_t Δt_t), reproduces the true trajectory exactly, so any remaining error of a solver comes
from noise, bias and scale, which the recording states.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.conventions import GRAVITY_UP_WORLD
from orientrack.data import CameraFrames, GroundTruth, RawImu

Array = NDArray[np.float64]

VREF_V = 3.3
ADC_MAX = 1023.0
ACC_SENS_V_PER_G = 0.300
GYRO_SENS_V_PER_DPS = 3.33e-3
GYRO_LOCK_COUNTS = np.array([383.0, 384.0, 382.0])
"""Where the ECE276A gyros lock during a dropout (the nominal 1.23 V zero-rate level)."""


@dataclass(frozen=True)
class SynthConfig:
    """Knobs of a synthetic recording; the defaults resemble an ECE276A train set.

    Attributes:
        duration_s: recording length in s, static interval included.
        static_s: initial interval at rest, s.
        imu_rate_hz, truth_rate_hz, cam_rate_hz: sampling rates (camera 0 disables frames).
        timestamp_jitter: relative jitter of the IMU sample spacing (uniform ±).
        yaw_turns: total heading sweep in turns (1.0 = one full 360° sweep).
        tilt_amplitude_rad: amplitude of the roll / pitch wobble.
        gyro_bias_counts, acc_bias_counts: (3,) ADC zero levels; Ax and Ay in the sign-flipped body layout.
        gyro_scale_error, acc_scale_error: (3,) true sensitivity / datasheet sensitivity.
        gyro_noise_rad_s: white rate noise (standard deviation per sample), rad/s.
        acc_noise_g: white accelerometer noise per sample, g.
        linear_acc_g: amplitude of a smooth linear acceleration added to the accelerometer, g.
        truth_clock_offset_s: the ground-truth clock minus the IMU clock, s.
        dropouts: ((start_s, duration_s), ...) stretches where the gyro locks at :data:`GYRO_LOCK_COUNTS`.
        cam_size: (width, height) of the camera images, pixels.
        cam_fov_deg: (horizontal, vertical) field of view, degrees.
        seed: random seed; the same config always gives the same recording.
    """

    duration_s: float = 30.0
    static_s: float = 3.0
    imu_rate_hz: float = 100.0
    truth_rate_hz: float = 100.0
    cam_rate_hz: float = 20.0
    timestamp_jitter: float = 0.05
    yaw_turns: float = 1.0
    tilt_amplitude_rad: float = 0.35
    gyro_bias_counts: tuple[float, float, float] = (373.7, 375.4, 369.7)
    acc_bias_counts: tuple[float, float, float] = (-510.8, -500.9, 500.6)
    gyro_scale_error: tuple[float, float, float] = (1.0, 1.0, 1.0)
    acc_scale_error: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gyro_noise_rad_s: float = 0.01
    acc_noise_g: float = 0.01
    linear_acc_g: float = 0.02
    truth_clock_offset_s: float = 0.0
    dropouts: tuple[tuple[float, float], ...] = ()
    cam_size: tuple[int, int] = (320, 240)
    cam_fov_deg: tuple[float, float] = (60.0, 45.0)
    seed: int = 0


@dataclass(frozen=True)
class SyntheticRecording:
    """A synthetic recording and its known answer.

    Attributes:
        config: what made it.
        raw: the IMU log in ADC counts.
        q_world_body_true: (N, 4) true orientation at every IMU sample.
        omega_body_rad_s_true: (N, 3) true body rate (what a perfect gyro reports between samples).
        truth: motion capture (ground-truth clock, see ``config.truth_clock_offset_s``).
        camera: frames, or None when ``config.cam_rate_hz`` is 0.
        scene: (Hs, Ws, 3) uint8 equirectangular scene the frames were rendered from, or None.
        dropout_intervals: [(start, end)) IMU sample ranges with a locked gyro.
    """

    config: SynthConfig
    raw: RawImu
    q_world_body_true: Array
    omega_body_rad_s_true: Array
    truth: GroundTruth
    camera: CameraFrames | None
    scene: NDArray[np.uint8] | None
    dropout_intervals: list[tuple[int, int]] = field(default_factory=list)


def _smooth_noise(t_s: Array, rng: np.random.Generator, n_terms: int, max_hz: float) -> Array:
    """A smooth zero-mean random signal of unit-ish amplitude: a random sum of sinusoids. (N,)."""
    freqs = rng.uniform(0.05, max_hz, n_terms)
    phases = rng.uniform(0, 2 * np.pi, n_terms)
    amps = rng.uniform(0.5, 1.0, n_terms) / np.sqrt(n_terms)
    return np.sum(amps * np.sin(2 * np.pi * freqs * t_s[:, None] + phases), axis=1)


def _ramp(t_s: Array, static_s: float, rise_s: float = 1.0) -> Array:
    """0 before ``static_s``, a smooth (C1) rise to 1 over ``rise_s``. (N,)."""
    x = np.clip((t_s - static_s) / rise_s, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def true_trajectory(t_s: Array, config: SynthConfig, rng: np.random.Generator) -> Array:
    """The true orientation at the given times: at rest, then a heading sweep with a roll/pitch wobble.

    Args:
        t_s: (N,) times in s from the recording start.
        config: sweep and wobble sizes.
        rng: random source for the wobble.
    Returns:
        (N, 4) q_world_body, identity during the static interval.
    """
    move = _ramp(t_s, config.static_s)
    active = np.clip((t_s - config.static_s) / max(config.duration_s - config.static_s, 1e-9), 0.0, 1.0)
    # Heading: a monotone sweep plus a smooth back-and-forth, the way a person turns a rig.
    yaw = 2 * np.pi * config.yaw_turns * (active - np.sin(2 * np.pi * active) / (2 * np.pi)) * move
    yaw = yaw + 0.4 * _smooth_noise(t_s, rng, 4, 0.3) * move
    roll = config.tilt_amplitude_rad * _smooth_noise(t_s, rng, 5, 0.6) * move
    pitch = config.tilt_amplitude_rad * _smooth_noise(t_s, rng, 5, 0.6) * move
    q_yaw = quat.from_rotvec(yaw[:, None] * np.array([0.0, 0.0, 1.0]))
    q_pitch = quat.from_rotvec(pitch[:, None] * np.array([0.0, 1.0, 0.0]))
    q_roll = quat.from_rotvec(roll[:, None] * np.array([1.0, 0.0, 0.0]))
    return quat.multiply(q_yaw, quat.multiply(q_pitch, q_roll))


def body_rates(t_s: Array, q_world_body: Array) -> Array:
    """Body rates that the package's gyro integrator turns back into this trajectory exactly.

    Args:
        t_s: (T,) sample times, s; q_world_body: (T, 4) wxyz.
    Returns:
        (T, 3) rad/s: omega[t] is the constant rate over [t_s[t], t_s[t+1]]; the last sample repeats the one
        before it.
    """
    omega = np.zeros((len(t_s), 3))
    step = quat.multiply(quat.conjugate(q_world_body[:-1]), q_world_body[1:])
    omega[:-1] = quat.to_rotvec(step) / np.diff(t_s)[:, None]
    omega[-1] = omega[-2]
    return omega


def _counts_per_rad_s() -> float:
    return GYRO_SENS_V_PER_DPS * np.degrees(1.0) * ADC_MAX / VREF_V


def _counts_per_g() -> float:
    return ACC_SENS_V_PER_G * ADC_MAX / VREF_V


def _sample_times(n: int, rate_hz: float, jitter: float, rng: np.random.Generator) -> Array:
    dt = (1.0 / rate_hz) * (1.0 + rng.uniform(-jitter, jitter, n - 1))
    return np.concatenate([[0.0], np.cumsum(dt)])


def make_recording(
    config: SynthConfig | None = None, scene: NDArray[np.uint8] | None = None
) -> SyntheticRecording:
    """Generate a full synthetic recording (IMU counts, ground truth, camera frames) with its known answer.

    Args:
        config: knobs; the defaults resemble an ECE276A train set.
        scene: (Hs, Ws, 3) uint8 equirectangular image to render the camera from; a procedural scene by
            default (only used when the camera is enabled).
    Returns:
        The recording. IMU time stamps start at an arbitrary unix-like epoch, as in the real files.
    """
    config = config or SynthConfig()
    if config.duration_s <= config.static_s:
        raise ValueError(f"expected duration_s > static_s, got {config.duration_s} <= {config.static_s}")
    rng = np.random.default_rng(config.seed)
    n = int(round(config.duration_s * config.imu_rate_hz)) + 1
    t_rel = _sample_times(n, config.imu_rate_hz, config.timestamp_jitter, rng)
    epoch = 1_300_000_000.0 + 1000.0 * config.seed
    traj_rng = np.random.default_rng(config.seed + 1)
    q_true = true_trajectory(t_rel, config, traj_rng)

    omega = body_rates(t_rel, q_true)

    lin = config.linear_acc_g * np.stack([_smooth_noise(t_rel, rng, 3, 1.0) for _ in range(3)], axis=1)
    lin *= _ramp(t_rel, config.static_s)[:, None]
    acc_body_g = quat.rotate(quat.conjugate(q_true), GRAVITY_UP_WORLD + lin)

    gyro_scale = np.asarray(config.gyro_scale_error) * _counts_per_rad_s()
    acc_scale = np.asarray(config.acc_scale_error) * _counts_per_g()
    gyro_counts = np.asarray(config.gyro_bias_counts) + gyro_scale * (
        omega + config.gyro_noise_rad_s * rng.normal(size=(n, 3))
    )
    acc_counts = np.asarray(config.acc_bias_counts) + acc_scale * (
        acc_body_g + config.acc_noise_g * rng.normal(size=(n, 3))
    )

    intervals: list[tuple[int, int]] = []
    for start_s, dur_s in config.dropouts:
        i0, i1 = np.searchsorted(t_rel, [start_s, start_s + dur_s])
        if i1 > i0:
            gyro_counts[i0:i1] = GYRO_LOCK_COUNTS + rng.integers(-1, 2, size=(i1 - i0, 3))
            intervals.append((int(i0), int(i1)))

    # 10-bit ADC: quantise and clip to the converter's range.
    gyro_counts = np.clip(np.round(gyro_counts), 0, ADC_MAX)
    # Ax and Ay are stored sign-flipped (the 2025 layout), so their ADC range is [-1023, 0].
    flip = np.array([-1.0, -1.0, 1.0])
    acc_counts = flip * np.clip(np.round(flip * acc_counts), 0, ADC_MAX)
    raw = RawImu(t_s=epoch + t_rel, acc_counts=acc_counts, gyro_counts=gyro_counts, source="synthetic")

    # Motion capture: its own regular clock, offset from the IMU's, sampling the same motion.
    m = int(np.floor(config.duration_s * config.truth_rate_hz)) + 1
    t_truth_rel = np.arange(m) / config.truth_rate_hz
    q_truth = quat.interpolate(t_rel, q_true, t_truth_rel)
    truth = GroundTruth(
        t_s=epoch + t_truth_rel + config.truth_clock_offset_s,
        R_world_body=quat.to_matrix(q_truth),
        source="synthetic",
    )

    camera = None
    used_scene = None
    if config.cam_rate_hz > 0:
        # Imported here: the generator only needs the renderer when a camera is asked for.
        from orientrack import panorama

        used_scene = procedural_scene(seed=config.seed) if scene is None else scene
        k = int(np.floor((config.duration_s - 0.01) * config.cam_rate_hz)) + 1
        t_cam_rel = np.arange(k) / config.cam_rate_hz
        q_cam_body = quat.interpolate(t_rel, q_true, t_cam_rel)
        w, h = config.cam_size
        cam = panorama.camera_from_fov(
            w, h, np.radians(config.cam_fov_deg[0]), np.radians(config.cam_fov_deg[1])
        )
        images = panorama.render_frames_from_equirect(used_scene, q_cam_body, cam)
        camera = CameraFrames(t_s=epoch + t_cam_rel, images=images, source="synthetic")

    return SyntheticRecording(
        config=config,
        raw=raw,
        q_world_body_true=q_true,
        omega_body_rad_s_true=omega,
        truth=truth,
        camera=camera,
        scene=used_scene,
        dropout_intervals=intervals,
    )


def procedural_scene(width: int = 2048, height: int = 1024, seed: int = 0) -> NDArray[np.uint8]:
    """A textured equirectangular scene: sky, a skyline of coloured blocks with windows, textured ground.

    It has detail at many scales everywhere except the poles, so that camera frames rendered from it carry
    features for matching and sharp edges that show blur or misalignment in a stitched panorama.

    Args:
        width, height: image size in pixels (2:1 for a full sphere).
        seed: random seed.
    Returns:
        (height, width, 3) uint8 RGB, row 0 looking straight up, column width/2 looking along world +x.
    """
    rng = np.random.default_rng(seed + 1000)
    rows = (np.arange(height) + 0.5) / height  # 0 at the zenith, 1 at the nadir
    cols = (np.arange(width) + 0.5) / width
    elev = (0.5 - rows)[:, None] * np.pi  # elevation in rad
    az = (cols[None, :] - 0.5) * 2 * np.pi  # azimuth, periodic
    img = np.zeros((height, width, 3))

    # Band-limited periodic colour noise: a few random Fourier modes in azimuth and elevation.
    def noise(n_modes: int, max_k: int) -> NDArray[np.float64]:
        out = np.zeros((height, width))
        for _ in range(n_modes):
            ka = rng.integers(1, max_k)
            ke = rng.uniform(0.5, max_k / 2)
            ph = rng.uniform(0, 2 * np.pi, 2)
            out += np.sin(ka * az + ph[0]) * np.cos(ke * elev + ph[1])
        return out / np.sqrt(n_modes)

    sky = np.array([0.45, 0.65, 0.95]) * (0.75 + 0.25 * np.cos(elev))[..., None]
    clouds = np.clip(noise(12, 24), 0, None)[..., None] * 0.5
    img[:] = np.clip(sky + clouds, 0, 1)
    ground_mask = (elev < -0.05)[..., None]
    ground = np.array([0.35, 0.3, 0.22]) + 0.12 * noise(20, 80)[..., None] + 0.08 * noise(8, 200)[..., None]
    tiles = ((np.floor(az * 40 / np.pi) + np.floor(np.tan(np.clip(elev, -1.45, -0.06)) * 60)) % 2)[..., None]
    img = np.where(ground_mask, np.clip(ground + 0.1 * tiles, 0, 1), img)

    # Skyline: blocks of random width/height/colour, each with a grid of windows.
    x = 0
    while x < width:
        bw = int(rng.integers(width // 80, width // 25))
        top = 0.5 - rng.uniform(0.04, 0.22)  # in row fraction
        bottom = 0.5 + 0.03
        r0, r1 = int(top * height), int(bottom * height)
        colour = rng.uniform(0.2, 0.9, 3)
        block = np.ones((r1 - r0, min(bw, width - x), 3)) * colour
        win_h, win_w = max(2, height // 120), max(2, width // 400)
        yy, xx = np.mgrid[0 : r1 - r0, 0 : block.shape[1]]
        windows = ((yy // win_h) % 3 == 1) & ((xx // win_w) % 3 == 1)
        lit = rng.random(((r1 - r0) // win_h + 1, block.shape[1] // win_w + 1)) < 0.6
        windows &= lit[yy // win_h, xx // win_w]
        block[windows] = np.where(rng.random() < 0.5, [0.95, 0.9, 0.6], [0.1, 0.12, 0.2])
        img[r0:r1, x : x + block.shape[1]] = block
        x += bw + int(rng.integers(0, width // 100))
    # Dark outlines at block tops and random markers for strong corners.
    for _ in range(60):
        cx, cy = int(rng.integers(0, width)), int(rng.integers(int(0.25 * height), int(0.8 * height)))
        r = int(rng.integers(3, max(4, height // 60)))
        img[max(cy - r, 0) : cy + r, max(cx - r, 0) : cx + r] = rng.uniform(0, 1, 3)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
