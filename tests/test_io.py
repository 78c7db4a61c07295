"""Loaders on the real shared files, synthetic camera files, and the atomic writers."""

from __future__ import annotations

import io
import json
import os
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from PIL import Image

from orientrack.errors import OrientrackError
from orientrack.io import (
    DataWarning,
    atomic_save_image,
    atomic_save_png,
    atomic_write_bytes,
    atomic_write_text,
    atomic_write_with,
    format_trajectory_csv,
    is_broad_file,
    load_broad,
    load_camera,
    load_image,
    load_imu,
    load_trajectory_csv,
    load_vicon,
    safe_pickle_load,
    save_camera_pickle,
)

TRAIN_SETS = range(1, 10)
TEST_SETS = (10, 11)
BROAD_TRIALS = (
    "01_undisturbed_slow_rotation_A",
    "04_undisturbed_slow_rotation_with_breaks_A",
    "06_undisturbed_fast_rotation_A",
    "08_undisturbed_fast_rotation_with_breaks_A",
    "10_undisturbed_slow_translation_A",
    "15_undisturbed_fast_translation_A",
    "24_disturbed_tapping_A",
    "26_disturbed_phone_vibration_A",
)
# Counts of NaN opt_quat rows per trial, from broad/SOURCES.txt (optquat_nan_frac x N, rounded)
BROAD_NAN_FRAC = {"01": 0.0028, "24": 0.0835, "26": 0.069}


def imu_p(data_dir: Path, i: int) -> Path:
    return data_dir / "ece276a" / ("trainset" if i < 10 else "testset") / "imu" / f"imuRaw{i}.p"


def imu_mat(data_dir: Path, i: int) -> Path:
    return data_dir / "ece276a" / "ese650_mat" / "imu" / f"imuRaw{i}.mat"


def vicon_p(data_dir: Path, i: int) -> Path:
    return data_dir / "ece276a" / "trainset" / "vicon" / f"viconRot{i}.p"


def vicon_mat(data_dir: Path, i: int) -> Path:
    return data_dir / "ece276a" / "ese650_mat" / "vicon" / f"viconRot{i}.mat"


# ---------------------------------------------------------------------------------------------- IMU


@pytest.mark.parametrize("i", [*TRAIN_SETS, *TEST_SETS])
def test_imu_2025_pickle_equals_ese650_mat(data_dir, i):
    """The 2025 .p layout is [ts, -v0, -v1, v2, v4, v5, v3] of the ESE650 .mat, exactly."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)  # the real files need no repair
        a = load_imu(imu_p(data_dir, i))
        b = load_imu(imu_mat(data_dir, i))
    n = a.t_s.size
    assert a.acc_counts.shape == (n, 3) and a.gyro_counts.shape == (n, 3) and n > 2000
    assert a.acc_counts.dtype == np.float64
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.acc_counts, b.acc_counts)
    np.testing.assert_array_equal(a.gyro_counts, b.gyro_counts)
    rate_hz = 1.0 / np.median(np.diff(a.t_s))
    assert 101.0 < rate_hz < 106.0  # ~104 Hz
    assert np.all(np.diff(a.t_s) > 0)
    assert a.source == str(imu_p(data_dir, i))


@pytest.mark.parametrize("i", [1, 6, 10])
def test_imu_static_first_reading(data_dir, i):
    """README: Ax, Ay already negated in the 2025 files (about -511, -501); the .mat holds them positive."""
    raw = load_imu(imu_p(data_dir, i))
    first = raw.acc_counts[:50].mean(axis=0)
    np.testing.assert_allclose(first, [-511, -501, 606], atol=3)
    # gyros sit near their zero-rate level (about 370-376 counts) while static
    np.testing.assert_allclose(raw.gyro_counts[:50].mean(axis=0), [374, 376, 370], atol=4)
    vals = scipy.io.loadmat(imu_mat(data_dir, i))["vals"]
    assert vals.dtype == np.uint16
    np.testing.assert_allclose(vals[:2, :50].mean(axis=1), [511, 501], atol=3)


def test_imu_raw_file_is_fortran_7xN(data_dir):
    arr = safe_pickle_load(imu_p(data_dir, 1))
    assert isinstance(arr, np.ndarray) and arr.shape == (7, 5645) and arr.dtype == np.float64
    raw = load_imu(imu_p(data_dir, 1))
    np.testing.assert_array_equal(raw.gyro_counts[:, 2], arr[6])
    np.testing.assert_array_equal(raw.t_s, arr[0])


@pytest.mark.parametrize("i", [12, 13])
def test_imu_ese650_extra_test_sets(data_dir, i):
    raw = load_imu(imu_mat(data_dir, i))
    assert raw.acc_counts.shape == (raw.t_s.size, 3) and raw.t_s.size > 5000
    assert np.all(raw.acc_counts[:, :2] < 0)  # sign-flipped, like the 2025 layout


def test_imu_legacy_dict_pickle(data_dir, tmp_path):
    """Pre-2025 ECE276A pickles: {'vals', 'ts'} in the ESE650 row order, loaded to the 2025 layout."""
    m = scipy.io.loadmat(imu_mat(data_dir, 3))
    legacy = tmp_path / "imuRaw3.p"
    legacy.write_bytes(pickle.dumps({"vals": m["vals"], "ts": m["ts"]}, protocol=2))
    a, b = load_imu(legacy), load_imu(imu_p(data_dir, 3))
    np.testing.assert_array_equal(a.acc_counts, b.acc_counts)
    np.testing.assert_array_equal(a.gyro_counts, b.gyro_counts)
    np.testing.assert_array_equal(a.t_s, b.t_s)


def test_imu_uint16_vals_are_negated_without_wraparound(tmp_path):
    """uint16 'vals' must be converted before negation (-uint16(511) would wrap to 65025)."""
    vals = np.array([[511, 512], [501, 500], [606, 607], [370, 371], [374, 375], [376, 377]], dtype=np.uint16)
    p = tmp_path / "imu.mat"
    scipy.io.savemat(p, {"vals": vals, "ts": np.array([[0.0, 0.01]])})
    raw = load_imu(p)
    np.testing.assert_array_equal(raw.acc_counts, [[-511, -501, 606], [-512, -500, 607]])
    np.testing.assert_array_equal(raw.gyro_counts, [[374, 376, 370], [375, 377, 371]])


# -------------------------------------------------------------------------------------------- VICON


@pytest.mark.parametrize("i", TRAIN_SETS)
def test_vicon_pickle_equals_mat(data_dir, i):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        a = load_vicon(vicon_p(data_dir, i))
        b = load_vicon(vicon_mat(data_dir, i))
    m = a.t_s.size
    assert a.R_world_body.shape == (m, 3, 3) and m > 2900
    np.testing.assert_array_equal(a.R_world_body, b.R_world_body)  # NaN-aware: NaN == NaN here
    np.testing.assert_array_equal(a.t_s, b.t_s)
    rate_hz = 1.0 / np.median(np.diff(a.t_s))
    assert 98.0 < rate_hz < 102.0  # ~100 Hz
    nan = np.isnan(a.R_world_body).all(axis=(1, 2))
    assert nan.sum() == {6: 129, 7: 130}.get(i, 0)
    assert not np.isnan(a.R_world_body[~nan]).any()  # NaN frames are whole frames
    R = a.R_world_body[~nan]
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )


def test_vicon_raw_pickle_is_python2_protocol0(data_dir):
    raw = vicon_p(data_dir, 1).read_bytes()
    assert raw[:1] == b"("  # protocol 0 starts with MARK, no PROTO opcode
    d = safe_pickle_load(vicon_p(data_dir, 1))
    assert set(d) == {"rots", "ts"} and d["rots"].shape == (3, 3, 5561) and d["ts"].shape == (1, 5561)


# -------------------------------------------------------------------------------------------- BROAD


@pytest.mark.parametrize("trial", BROAD_TRIALS)
def test_broad_trials(data_dir, trial):
    path = data_dir / "broad" / "data_mat" / f"{trial}.mat"
    assert is_broad_file(path)
    t = load_broad(path)
    n = t.imu.t_s.size
    assert t.name == trial and n > 50000
    assert t.rate_hz == pytest.approx(285.714, abs=1e-3)
    np.testing.assert_allclose(np.diff(t.imu.t_s), 1 / t.rate_hz)
    assert t.imu.omega_body_rad_s.shape == (n, 3) and t.imu.acc_body_g.shape == (n, 3)
    assert t.truth.R_world_body.shape == (n, 3, 3) and t.truth.t_s is not None and t.truth.t_s.size == n
    assert t.movement.dtype == np.bool_ and t.movement.shape == (n,)
    assert 0.45 < t.movement.mean() < 0.7  # SOURCES.txt: movement_frac 0.50..0.63
    norm = np.linalg.norm(t.imu.acc_body_g, axis=1)
    assert np.median(norm[~t.movement]) == pytest.approx(1.0, abs=0.02)  # static: 1 g
    nan = np.isnan(t.truth.R_world_body).all(axis=(1, 2))
    frac = BROAD_NAN_FRAC.get(trial[:2])
    if frac is not None:
        assert nan.mean() == pytest.approx(frac, abs=5e-4)
    assert nan.any() and not np.isnan(t.truth.R_world_body[~nan]).any()
    R = t.truth.R_world_body[~nan]
    assert np.abs(np.linalg.det(R) - 1).max() < 1e-9
    # while static and level-ish, the specific force seen in the world (ENU) is +1 g up
    f_world = np.einsum("nij,nj->ni", R, t.imu.acc_body_g[~nan])
    still = (~t.movement)[~nan]
    np.testing.assert_allclose(np.median(f_world[still], axis=0), [0, 0, 1], atol=0.03)


def test_is_broad_file_rejects_other_files(data_dir, tmp_path):
    assert not is_broad_file(imu_mat(data_dir, 1))
    assert not is_broad_file(imu_p(data_dir, 1))
    assert not is_broad_file(tmp_path / "missing.mat")
    assert not is_broad_file(tmp_path)
    (tmp_path / "junk.mat").write_bytes(b"MATLAB 5.0 MAT-file" + b"\x00" * 50)
    assert not is_broad_file(tmp_path / "junk.mat")


def test_broad_missing_key_names_it(tmp_path):
    p = tmp_path / "trial.mat"
    scipy.io.savemat(p, {"imu_gyr": np.zeros((5, 3)), "imu_acc": np.zeros((5, 3))})
    assert not is_broad_file(p)
    with pytest.raises(OrientrackError, match=r"trial\.mat: expected a BROAD trial.*missing \['opt_quat'"):
        load_broad(p)


def _small_broad(path: Path, n: int = 40, **overrides) -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    content = {
        "imu_gyr": rng.normal(size=(n, 3)),
        "imu_acc": np.tile([0.0, 0.0, 9.80665], (n, 1)),
        "opt_quat": q,
        "movement": (np.arange(n) % 2).astype(np.uint8)[:, None],
        "sampling_rate": np.array([[100.0]]),
    }
    content.update(overrides)
    scipy.io.savemat(path, content)


def test_broad_synthetic_units_and_nan_rows(tmp_path):
    p = tmp_path / "t.mat"
    q = np.tile([1.0, 0.0, 0.0, 0.0], (40, 1)) * 2.0  # not unit: normalised
    q[5] = np.nan
    _small_broad(p, opt_quat=q)
    t = load_broad(p)
    np.testing.assert_allclose(t.imu.acc_body_g[:, 2], 1.0)
    assert np.isnan(t.truth.R_world_body[5]).all()
    np.testing.assert_allclose(t.truth.R_world_body[0], np.eye(3))
    np.testing.assert_allclose(t.imu.t_s[:3], [0.0, 0.01, 0.02])
    np.testing.assert_array_equal(t.movement[:4], [False, True, False, True])


# ------------------------------------------------------------------------------------------- camera


def _frames(k: int = 4, h: int = 6, w: int = 8) -> np.ndarray:
    rng = np.random.default_rng(k)
    return rng.integers(0, 256, size=(k, h, w, 3), dtype=np.uint8)


def test_camera_pickle_hw3k(tmp_path):
    frames = _frames()
    ts = 1.5e9 + np.arange(4)[None, :] * 0.05
    p = tmp_path / "cam1.p"
    p.write_bytes(pickle.dumps({"cam": np.moveaxis(frames, 0, -1).copy(), "ts": ts}, protocol=4))
    cam = load_camera(p)
    assert cam.images.shape == (4, 6, 8, 3) and cam.images.dtype == np.uint8
    np.testing.assert_array_equal(cam.images, frames)
    np.testing.assert_array_equal(cam.t_s, ts[0])


def test_camera_mat_hw3k(tmp_path):
    frames = _frames(5, 7, 9)
    p = tmp_path / "cam2.mat"
    scipy.io.savemat(
        p, {"cam": np.moveaxis(frames, 0, -1), "ts": np.arange(5.0)[None, :]}, do_compression=True
    )
    cam = load_camera(p)
    np.testing.assert_array_equal(cam.images, frames)
    np.testing.assert_array_equal(cam.t_s, np.arange(5.0))


def test_camera_khw3_order(tmp_path):
    frames = _frames(3)
    p = tmp_path / "cam.p"
    p.write_bytes(pickle.dumps({"cam": frames, "ts": np.arange(3.0)}, protocol=4))
    np.testing.assert_array_equal(load_camera(p).images, frames)


@pytest.mark.parametrize("layout", ["hwk", "khw"])
def test_camera_gray_replicated_with_warning(tmp_path, layout):
    gray = _frames(3)[..., 0]  # (K, H, W)
    stack = np.moveaxis(gray, 0, -1) if layout == "hwk" else gray
    p = tmp_path / "gray.p"
    p.write_bytes(pickle.dumps({"cam": stack.copy(), "ts": np.arange(3.0)[None]}, protocol=4))
    with pytest.warns(DataWarning, match="gray-scale"):
        cam = load_camera(p)
    assert cam.images.shape == (3, 6, 8, 3)
    for c in range(3):
        np.testing.assert_array_equal(cam.images[..., c], gray)


def test_camera_directory_natural_order_and_rate(tmp_path):
    frames = _frames(3)
    for k, name in enumerate(["img2.png", "img10.png", "img1.png"]):
        atomic_save_png(tmp_path / name, frames[k])
    (tmp_path / "notes.txt").write_text("not an image")
    cam = load_camera(tmp_path, rate_hz=20.0, t0_s=100.0)
    np.testing.assert_array_equal(cam.images, frames[[2, 0, 1]])  # img1, img2, img10
    np.testing.assert_allclose(cam.t_s, [100.0, 100.05, 100.1])
    with pytest.raises(OrientrackError, match="rate_hz"):
        load_camera(tmp_path)


def test_camera_every_nth_frame_and_downscale_from_files_and_stacks(tmp_path):
    """every keeps frames 0, n, 2n, ... with their own times, downscale shrinks each (box filter), the same for a
    folder of images and for a camera pickle; a step or factor that is not an integer >= 1 is refused."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (7, 8, 12, 3), dtype=np.uint8)
    for k, img in enumerate(frames):
        Image.fromarray(img).save(tmp_path / f"f{k}.png")
    t = 2.0 + 0.1 * np.arange(7)
    save_camera_pickle(tmp_path / "cam.p", frames, t)
    boxed = frames.reshape(7, 4, 2, 6, 2, 3).astype(float).mean(axis=(2, 4))
    for cam in (
        load_camera(tmp_path, rate_hz=10.0, t0_s=2.0, every=3, downscale=2),
        load_camera(tmp_path / "cam.p", every=3, downscale=2),
    ):
        assert cam.images.shape == (3, 4, 6, 3) and cam.images.dtype == np.uint8
        np.testing.assert_allclose(cam.t_s, t[[0, 3, 6]])
        np.testing.assert_allclose(cam.images, boxed[[0, 3, 6]], atol=0.51)
    for bad in ({"every": 0}, {"every": 1.5}, {"downscale": 0}):
        with pytest.raises(OrientrackError, match="int >= 1"):
            load_camera(tmp_path / "cam.p", **bad)


def test_camera_directory_gray_png_warns(tmp_path):
    Image.fromarray(np.full((4, 5), 7, np.uint8)).save(tmp_path / "a.png")
    with pytest.warns(DataWarning, match="gray-scale"):
        cam = load_camera(tmp_path, rate_hz=1.0)
    assert cam.images.shape == (1, 4, 5, 3) and (cam.images == 7).all()


def test_a_camera_file_with_its_own_times_refuses_a_frame_rate(tmp_path):
    """--cam-rate-hz names the rate of image files or a video; a .p camera carries its times, so a rate (valid or
    not) is refused rather than ignored."""
    save_camera_pickle(tmp_path / "c.p", np.zeros((2, 4, 5, 3), np.uint8), np.array([0.0, 0.1]))
    for rate in (5.0, -5.0):
        with pytest.raises(OrientrackError, match=r"c.p: expected no rate_hz \(--cam-rate-hz\)"):
            load_camera(tmp_path / "c.p", rate_hz=rate)
    assert load_camera(tmp_path / "c.p").images.shape == (2, 4, 5, 3)


def test_a_downscale_that_leaves_frames_of_a_few_pixels_is_refused(tmp_path):
    """--cam-downscale 1000 made 1 x 1 frames and a panorama of nothing: refused (a stack, streamed image files),
    naming the size left; the original size of small frames is the user's, not refused."""
    save_camera_pickle(tmp_path / "c.p", np.zeros((2, 60, 80, 3), np.uint8), np.array([0.0, 0.1]))
    with pytest.raises(OrientrackError, match=r"at least 4 x 4 pixels after the downscale by 20, got 4 x 3"):
        load_camera(tmp_path / "c.p", downscale=20)
    assert load_camera(tmp_path / "c.p", downscale=15).images.shape == (2, 4, 6, 3)
    folder = tmp_path / "imgs"
    folder.mkdir()
    Image.fromarray(np.zeros((60, 80, 3), np.uint8)).save(folder / "a.png")
    with pytest.raises(OrientrackError, match="got 1 x 1"):
        load_camera(folder, rate_hz=1.0, downscale=100, stream=True)
    save_camera_pickle(tmp_path / "tiny.p", np.zeros((2, 4, 5, 3), np.uint8), np.array([0.0, 0.1]))
    assert load_camera(tmp_path / "tiny.p").images.shape == (2, 4, 5, 3)
    # Frames so large that stitching one would pass the array cap (about 20 times a frame's bytes) are refused,
    # naming the downscale; shrunk, they load.
    big = tmp_path / "big.p"
    save_camera_pickle(big, np.zeros((2, 100, 100, 3), np.uint8), np.array([0.0, 0.1]))
    with pytest.raises(OrientrackError, match=r"frames of 100 x 100 pixels: stitching one takes about"):
        load_camera(big, max_frame_stitch_bytes=500_000)
    assert load_camera(big, max_frame_stitch_bytes=500_000, downscale=2).images.shape == (2, 50, 50, 3)


def test_wide_gray_images_are_scaled_to_8_bits(tmp_path):
    """A 16-bit gray PNG (PIL's own conversion clipped it at 255: a white panorama) is scaled by 255/65535, also
    shrunk, and a dark one too (the scale follows the mode, not the content: frames of a sequence agree); a float
    TIFF in [0, 1] by 255; one outside [0, 1] is refused."""
    ramp = (np.arange(48 * 64).reshape(48, 64) * 21).astype(np.uint16)
    Image.fromarray(ramp).save(tmp_path / "g16.png")
    with pytest.warns(DataWarning, match="gray-scale"):
        cam = load_camera(tmp_path, rate_hz=1.0)
    np.testing.assert_allclose(cam.images[0, ..., 1], ramp / 257.0, atol=0.5)
    small = load_image(tmp_path / "g16.png", downscale=2)
    assert small.shape == (24, 32, 3) and abs(float(small.mean()) - ramp.mean() / 257.0) < 1.0
    Image.fromarray(np.linspace(0, 1, 48 * 64, dtype=np.float32).reshape(48, 64)).save(tmp_path / "f.tif")
    f = load_image(tmp_path / "f.tif")
    assert f.min() == 0 and f.max() == 255
    Image.fromarray(np.full((8, 10), 200, np.uint16)).save(tmp_path / "dark.png")
    assert (load_image(tmp_path / "dark.png") == 1).all()  # 200 / 257
    Image.fromarray(np.full((4, 4), 1.5, np.float32)).save(tmp_path / "hot.tif")
    with pytest.raises(
        OrientrackError, match=r"hot.tif: expected float pixels within \[0, 1\], got 1.5..1.5"
    ):
        load_image(tmp_path / "hot.tif")


def test_an_exif_orientation_turns_the_image_upright_when_loaded_and_streamed(tmp_path):
    """A phone's portrait photo: 120 x 160 pixels stored with EXIF orientation 6 (turn 90 deg clockwise to show):
    loaded and streamed as the 160 x 120 image shown, its stored top row on the right."""
    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[:8] = 255  # the stored image's top rows
    stored = Image.fromarray(rgb)
    exif = stored.getexif()
    exif[0x0112] = 6
    for k in range(2):
        stored.save(tmp_path / f"{k}.jpg", exif=exif.tobytes(), quality=95)
    shown = load_image(tmp_path / "0.jpg")
    assert shown.shape == (160, 120, 3)
    assert shown[:, -4:].mean() > 240 and shown[:, :100].mean() < 10
    streamed = load_camera(tmp_path, rate_hz=1.0, stream=True)
    assert streamed.images.shape == (2, 160, 120, 3)
    np.testing.assert_array_equal(np.asarray(streamed.images), load_camera(tmp_path, rate_hz=1.0).images)
    assert load_camera(tmp_path, rate_hz=1.0, downscale=3).images.shape == (2, 54, 40, 3)


def test_camera_real_photo_list_and_mixed_sizes(data_dir):
    weir = data_dir / "images" / "overlap" / "weir"
    cam = load_camera([weir / "weir_1.jpg", weir / "weir_2.jpg"], rate_hz=1.0, downscale=4)
    assert cam.images.shape == (2, 188, 334, 3)  # 1333 x 750 reduced by 4 (rounded up)
    with pytest.raises(OrientrackError, match=r"weir_noise\.jpg: expected every image to be 1333 x 750"):
        load_camera(weir, rate_hz=1.0)
    img = load_image(weir / "weir_3.jpg", downscale=2)
    assert img.shape == (375, 667, 3) and img.dtype == np.uint8


# ---------------------------------------------------------------------------------- atomic writers


def _leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.endswith(".tmp"))


def test_atomic_writers_round_trip(tmp_path):
    t = atomic_write_text(tmp_path / "sub" / "a.json", json.dumps({"x": 1}))
    assert json.loads(t.read_text()) == {"x": 1}
    b = atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    assert b.read_bytes() == b"\x00\x01"
    img = _frames(1)[0]
    png = atomic_save_png(tmp_path / "c.png", img)
    np.testing.assert_array_equal(np.asarray(Image.open(png)), img)
    gray = img[..., 0]
    np.testing.assert_array_equal(np.asarray(Image.open(atomic_save_png(tmp_path / "g.png", gray))), gray)
    cols, rows = np.meshgrid(np.arange(64), np.arange(48))
    smooth = np.dstack([3 * cols, 4 * rows, np.full_like(cols, 90)]).astype(np.uint8)
    for suffix, fmt, exact in ((".PNG", "PNG", True), (".jpg", "JPEG", False), (".tiff", "TIFF", True)):
        path = atomic_save_image(tmp_path / f"pano{suffix}", smooth)  # written as its name says
        with Image.open(path) as im:
            assert im.format == fmt
            err = np.abs(np.asarray(im).astype(int) - smooth).mean()
        assert err == 0 if exact else 0 < err < 2
    with Image.open(atomic_save_image(tmp_path / "a.webp", img)) as im:
        assert im.format == "WEBP" and np.array_equal(np.asarray(im), img)  # lossless
    with pytest.raises(OrientrackError, match=r"ending \.png, \.jpg.*got '\.bmp'"):
        atomic_save_image(tmp_path / "x.bmp", img)
    with pytest.raises(OrientrackError, match="no alpha"):
        atomic_save_image(tmp_path / "x.jpg", np.zeros((4, 4, 4), np.uint8))
    assert _leftovers(tmp_path) == [] and _leftovers(tmp_path / "sub") == []
    mode = os.stat(t).st_mode & 0o777
    assert mode & 0o044 == 0o044 or mode == 0o666 & ~_current_umask()  # readable like any new file


def _current_umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def test_atomic_replace_failure_keeps_old_content(tmp_path, monkeypatch):
    dest = tmp_path / "metrics.json"
    dest.write_text("old")

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OrientrackError, match=r"metrics\.json: cannot write output: No space left"):
        atomic_write_text(dest, "new content")
    assert dest.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_atomic_keyboard_interrupt_mid_write_leaves_nothing(tmp_path):
    dest = tmp_path / "trajectory.csv"

    def write_half(fh):
        fh.write(b"t_s,qw,qx,qy,qz\n0.0,1,0,0,0\n")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write_with(dest, write_half)
    assert not dest.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_fsync_interrupt_leaves_nothing(tmp_path, monkeypatch):
    def interrupted(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(tmp_path / "pano.bin", b"x" * 100_000)
    assert list(tmp_path.iterdir()) == []


def test_atomic_bad_destination_and_bad_image(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OrientrackError, match="cannot write output"):
        atomic_write_text(tmp_path / "file" / "out.txt", "text")  # a file where a directory should be
    with pytest.raises(OrientrackError, match=r"expected a uint8 image of shape \(H, W, 3\)"):
        atomic_save_png(tmp_path / "x.png", np.zeros((4, 4, 3)))
    with pytest.raises(OrientrackError, match="expected a uint8 image"):
        atomic_save_png(tmp_path / "x.png", np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(OrientrackError, match="expected text"):
        atomic_write_text(tmp_path / "t.txt", b"bytes")  # type: ignore[arg-type]
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("tile", [1, 4, 7, 512])
def test_camera_tiled_reorder_matches_moveaxis(tile):
    from orientrack.io.camera import _frames_first

    cam = np.random.default_rng(tile).integers(0, 256, (5, 6, 3, 9), dtype=np.uint8)
    for stack in (cam, np.asfortranarray(cam)):
        out = _frames_first(stack, tile=tile)
        assert out.flags.c_contiguous
        np.testing.assert_array_equal(out, np.moveaxis(cam, 3, 0))


def test_file_size_cap_from_environment(tmp_path):
    """ORIENTRACK_MAX_FILE_BYTES sets the default cap (read at import, so in a fresh interpreter)."""
    import subprocess
    import sys

    p = tmp_path / "imu.p"
    p.write_bytes(pickle.dumps(np.zeros((7, 100)), protocol=4))
    code = (
        "import sys\nfrom orientrack.errors import OrientrackError\nfrom orientrack.io import load_imu\n"
        "try:\n    load_imu(sys.argv[1])\nexcept OrientrackError as e:\n    print(e)\n"
    )
    env = dict(os.environ, ORIENTRACK_MAX_FILE_BYTES="1000")
    out = subprocess.run(
        [sys.executable, "-c", code, str(p)], env=env, capture_output=True, text=True, check=True
    )
    assert "more than the 1000-byte cap" in out.stdout and "ORIENTRACK_MAX_FILE_BYTES" in out.stdout


def test_trajectory_csv_round_trip_and_bad_files(tmp_path):
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.005, 0.02, 50))
    q = rng.standard_normal((50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    path = tmp_path / "trajectory.csv"
    text = format_trajectory_csv(t, q)
    assert text.splitlines()[0] == "t_s,qw,qx,qy,qz" and len(text.splitlines()) == 51
    saved = io.StringIO()  # the text np.savetxt writes with the same formats, byte for byte
    np.savetxt(saved, np.column_stack([t, q]), delimiter=",", fmt=["%.6f"] + ["%.9f"] * 4)
    assert text == "t_s,qw,qx,qy,qz\n" + saved.getvalue()
    assert format_trajectory_csv(t[:0], q[:0]) == "t_s,qw,qx,qy,qz\n"
    path.write_text(text)
    traj = load_trajectory_csv(path)
    np.testing.assert_allclose(traj.t_s, t, atol=1e-6)  # written to the microsecond
    np.testing.assert_allclose(traj.q_world_body, q, atol=2e-9)
    assert traj.source == str(path)
    # Rows that are not unit quaternions are normalised on reading.
    path.write_text("t_s,qw,qx,qy,qz\n0,2,0,0,0\n0.1,0,0,0,-3\n")
    np.testing.assert_allclose(load_trajectory_csv(path).q_world_body, [[1, 0, 0, 0], [0, 0, 0, -1]])
    bad = {
        "t,w,x,y,z\n0,1,0,0,0\n": "expected header t_s,qw,qx,qy,qz, got t,w,x,y,z",
        "": "file is empty",
        "t_s,qw,qx,qy,qz\n": "expected at least one row after the header",
        "t_s,qw,qx,qy,qz\n0,1,0,0\n": r"expected 5 numbers per row \(one per header column\), got 4",
        "t_s,qw,qx,qy,qz\n0,1,0,0,zero\n": "expected a number in every cell of the trajectory CSV",
        "t_s,qw,qx,qy,qz\n0,1,0,0,0\n0.1,nan,0,0,0\n": "finite rows of 5 numbers, got nan or inf in data row 2",
        "t_s,qw,qx,qy,qz\n0.2,1,0,0,0\n0.1,1,0,0,0\n": "expected non-decreasing t_s",
        "t_s,qw,qx,qy,qz\n0,0,0,0,0\n": "expected nonzero quaternions",
    }
    for content, message in bad.items():
        path.write_text(content)
        with pytest.raises(OrientrackError, match=message):
            load_trajectory_csv(path)
    with pytest.raises(OrientrackError, match="missing.csv: no such file"):
        load_trajectory_csv(tmp_path / "missing.csv")
    # Read through open_capped, as every loader: a file past the cap is refused before it is read.
    path.write_text(text)
    with pytest.raises(OrientrackError, match="cap"):
        load_trajectory_csv(path, max_bytes=100)
    with pytest.raises(
        OrientrackError, match=r"expected t_s \(N,\) and q_world_body \(N, 4\), got \(50,\) and \(50, 3\)"
    ):
        format_trajectory_csv(t, q[:, :3])


def test_camera_video_file(tmp_path):
    """A video (what a rotating camera rig usually records): its frames in order, RGB, at the video's own frame rate
    (or rate_hz), downscaled on request; a file OpenCV cannot open, or one with no frames, is refused by name."""
    import cv2  # the test extra has OpenCV

    path = tmp_path / "rig.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    assert writer.isOpened()
    for k in range(12):
        bgr = np.zeros((48, 64, 3), np.uint8)
        bgr[..., 2] = 20 * k  # red grows frame by frame (OpenCV writes BGR)
        writer.write(bgr)
    writer.release()
    frames = load_camera(path, t0_s=5.0)
    assert frames.images.shape == (12, 48, 64, 3) and frames.images.dtype == np.uint8
    np.testing.assert_allclose(frames.t_s, 5.0 + np.arange(12) / 25.0)
    red = frames.images[..., 0].mean(axis=(1, 2))
    assert np.all(np.diff(red) > 10) and frames.images[..., 2].mean() < 5  # RGB, in order
    assert load_camera(path, rate_hz=10.0).t_s[1] == pytest.approx(0.1)
    assert load_camera(path, downscale=2).images.shape == (12, 24, 32, 3)
    every = load_camera(path, t0_s=5.0, every=5, downscale=2)  # frames 0, 5, 10 at their own times
    assert every.images.shape == (3, 24, 32, 3)
    np.testing.assert_allclose(every.t_s, 5.0 + np.array([0, 5, 10]) / 25.0)
    np.testing.assert_allclose(every.images[..., 0].mean(axis=(1, 2)), red[[0, 5, 10]], atol=2.0)
    with pytest.raises(OrientrackError, match="cap.*--cam-every"):
        load_camera(path, max_array_bytes=5 * 48 * 64 * 3)
    assert (
        len(load_camera(path, every=3, max_array_bytes=5 * 48 * 64 * 3).t_s) == 4
    )  # 12 frames: fits one in 3
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all")
    with pytest.raises(OrientrackError, match="junk.mp4"):
        load_camera(junk)
    with pytest.raises(OrientrackError, match="no such video"):
        load_camera(tmp_path / "missing.mov")


def _write_video(path: Path, n: int = 12, size: tuple[int, int] = (64, 48)) -> None:
    import cv2  # the test extra has OpenCV

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, size)
    assert writer.isOpened()
    for k in range(n):
        bgr = np.zeros((size[1], size[0], 3), np.uint8)
        bgr[..., 2] = (20 * k) % 256  # red grows frame by frame (wrapping)
        bgr[k % size[1], :, 1] = 255  # a green line moving down
        writer.write(bgr)
    writer.release()


def test_camera_video_and_image_files_stream_the_frames_they_load(tmp_path):
    """stream=True: the same frames and times as loading them, read while iterated (again on every pass); a mask,
    a slice or increasing indices select frames, frame k is read alone, np.asarray reads them all within the byte
    cap, a stream over it loads and iterates; every / downscale as when loading; indices out of order are
    refused."""
    from orientrack.io import FrameStream

    path = tmp_path / "rig.avi"
    _write_video(path)
    one_frame = 48 * 64 * 3
    for kw in ({}, {"every": 5, "downscale": 2}):
        eager = load_camera(path, t0_s=5.0, **kw)
        lazy = load_camera(path, t0_s=5.0, stream=True, max_array_bytes=5 * one_frame, **kw)
        assert isinstance(lazy.images, FrameStream) and isinstance(eager.images, np.ndarray)
        assert lazy.images.shape == eager.images.shape and len(lazy.images) == len(eager.t_s)
        np.testing.assert_array_equal(lazy.t_s, eager.t_s)
        np.testing.assert_array_equal(np.stack(list(lazy.images)), eager.images)
        np.testing.assert_array_equal(np.stack(list(lazy.images)), eager.images)  # a second pass
    assert len(lazy.images) == 3  # frames 0, 5, 10 of 12, each 24 x 32: fits the cap
    np.testing.assert_array_equal(np.asarray(lazy.images), eager.images)
    whole = load_camera(path, stream=True, max_array_bytes=5 * one_frame)
    full = load_camera(path).images
    mask = np.arange(12) % 3 == 1
    np.testing.assert_array_equal(np.asarray(whole.images[mask]), full[mask])
    np.testing.assert_array_equal(np.asarray(whole.images[[0, 4, 11]]), full[[0, 4, 11]])
    np.testing.assert_array_equal(np.asarray(whole.images[8:]), full[8:])
    np.testing.assert_array_equal(whole.images[7], full[7])
    np.testing.assert_array_equal(whole.images[-1], full[-1])
    np.testing.assert_array_equal(np.asarray(whole.images.mapped(lambda f: 255 - f)[:2]), 255 - full[:2])
    with pytest.raises(
        OrientrackError, match=r"12 frames of 64 x 48 .* exceed the 46080-byte cap.*--cam-every"
    ):
        np.asarray(whole.images)
    with pytest.raises(OrientrackError, match="increasing frame indices"):
        whole.images[[3, 1]]
    with pytest.raises(IndexError):
        whole.images[12]

    folder = tmp_path / "frames"
    folder.mkdir()
    for k, img in enumerate(full):
        Image.fromarray(img).save(folder / f"f{k}.png")
    files = load_camera(folder, rate_hz=25.0, stream=True, every=2, downscale=2)
    assert isinstance(files.images, FrameStream) and files.images.shape == (6, 24, 32, 3)
    np.testing.assert_array_equal(
        np.asarray(files.images), load_camera(folder, rate_hz=25.0, every=2, downscale=2).images
    )


def test_camera_pickle_in_the_course_layout_streams_its_frames(tmp_path):
    """An (H, W, 3, K) uint8 stack streams (frame-major a chunk at a time, never copied whole): the same frames and
    times as loading it, with every / downscale, a repeated stamp dropped with its warning, frames past a chunk
    boundary, a second pass; other layouts load as arrays."""
    from orientrack.io import FrameStream, save_camera_pickle

    rng = np.random.default_rng(5)
    k = 150  # more than two chunks of 64
    frames = rng.integers(0, 256, (k, 25, 33, 3), dtype=np.uint8)
    ts = 0.05 * np.arange(k)
    ts[70] = ts[69]  # a repeated stamp: the later frame dropped
    path = tmp_path / "cam.p"
    save_camera_pickle(path, frames, ts)  # the course's (H, W, 3, K) layout
    for kw in ({}, {"every": 3}, {"downscale": 2}, {"every": 2, "downscale": 3}):
        with pytest.warns(DataWarning, match="repeated"):
            eager = load_camera(path, **kw)
        with pytest.warns(DataWarning, match="repeated"):
            lazy = load_camera(path, stream=True, **kw)
        assert isinstance(lazy.images, FrameStream) and lazy.images.shape == eager.images.shape, kw
        np.testing.assert_array_equal(lazy.t_s, eager.t_s)
        np.testing.assert_array_equal(np.asarray(lazy.images), eager.images)
        np.testing.assert_array_equal(np.stack(list(lazy.images)), eager.images)  # a second pass
    np.testing.assert_array_equal(lazy.images[-1], eager.images[-1])
    # A .mat file's stack (Fortran order: each frame one block) streams frame by frame.
    mat = tmp_path / "cam.mat"
    scipy.io.savemat(mat, {"cam": np.moveaxis(frames[:40], 0, -1), "ts": 0.05 * np.arange(40)[None]})
    streamed = load_camera(mat, stream=True, every=3, downscale=2)
    assert isinstance(streamed.images, FrameStream)
    np.testing.assert_array_equal(np.asarray(streamed.images), load_camera(mat, every=3, downscale=2).images)
    # A frame-major stack in the file is an array already.
    with open(path, "wb") as fh:
        pickle.dump({"cam": frames, "ts": 0.05 * np.arange(k)[None]}, fh)
    assert isinstance(load_camera(path, stream=True).images, np.ndarray)


def test_camera_image_files_streamed_are_checked_when_loaded(tmp_path):
    """A stream of image files reads every header when loaded: a file of another size, or one that is no image, is
    refused then (as when loading the pixels), and gray images are warned of; a source that gives other frames
    when read again is refused by name."""
    from orientrack.io import FrameStream

    frames = _frames(3, 6, 8)
    for k, img in enumerate(frames):
        Image.fromarray(img).save(tmp_path / f"f{k}.png")
    Image.fromarray(np.zeros((6, 9, 3), np.uint8)).save(tmp_path / "f3.png")
    for stream in (False, True):
        with pytest.raises(
            OrientrackError, match=r"f3\.png: expected every image to be 8 x 6 like f0\.png, got 9 x 6"
        ):
            load_camera(tmp_path, rate_hz=1.0, stream=stream)
    (tmp_path / "f3.png").write_bytes(b"not a png")
    with pytest.raises(OrientrackError, match=r"f3\.png: expected an image file, got unreadable data"):
        load_camera(tmp_path, rate_hz=1.0, stream=True)
    Image.fromarray(frames[0, ..., 0]).save(tmp_path / "f3.png")
    with pytest.warns(DataWarning, match="1 gray-scale image"):
        cam = load_camera(tmp_path, rate_hz=1.0, stream=True)
    np.testing.assert_array_equal(cam.images[3], np.repeat(frames[0, ..., :1], 3, axis=2))

    class Shrinking:  # a source whose frames change between passes
        name = "changing.mp4"

        def __init__(self) -> None:
            self.frames = [np.zeros((6, 8, 3), np.uint8)] * 3

        def read(self, indices):
            for k in indices.tolist():
                if k < len(self.frames):
                    yield self.frames[k]

    src = Shrinking()
    stream = FrameStream(src, np.arange(3), (6, 8), 10**6)
    assert len(list(stream)) == 3
    src.frames = src.frames[:2]
    with pytest.raises(OrientrackError, match=r"changing\.mp4: expected 3 frames, read 2"):
        list(stream)
    src.frames = [np.zeros((6, 8, 3), np.uint8), np.zeros((7, 8, 3), np.uint8)]
    with pytest.raises(
        OrientrackError, match=r"changing\.mp4: expected every frame to be 8 x 6, frame 1 is 8 x 7"
    ):
        list(stream)


def _write_vfr_video(path: Path, t_s: np.ndarray, codec: str) -> None:
    """A video whose frames are at times t_s (a variable frame rate, as phones record), written with PyAV; frame k
    is uniform red 8 k."""
    import fractions

    import av

    tb = fractions.Fraction(1, 1000)
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec)
        stream.width, stream.height = 64, 48
        stream.pix_fmt = "yuvj420p" if codec == "mjpeg" else "yuv420p"
        stream.codec_context.time_base = stream.time_base = tb
        for k, t in enumerate(t_s):
            img = np.zeros((48, 64, 3), np.uint8)
            img[..., 0] = 8 * k
            frame = av.VideoFrame.from_ndarray(img, format="rgb24").reformat(format=stream.pix_fmt)
            frame.pts, frame.time_base = int(round(1000 * t)), tb
            out.mux(stream.encode(frame))
        out.mux(stream.encode())


@pytest.mark.parametrize(
    "name, codec", [("phone.mp4", "libx264"), ("rig.mkv", "mjpeg"), ("rig.avi", "mjpeg")]
)
def test_camera_video_frames_take_their_own_times(tmp_path, name, codec):
    """A variable-frame-rate video (frames 20-80 ms apart) gives each frame its presentation time, from t0_s at the
    first, loaded or streamed, every n-th frame its own. k / the stated rate (the rule before) puts frames 62 ms
    (MP4: the mean rate), 0.29 s (MKV: 24 Hz) and 1.47 s (AVI: 1000 Hz, its stamps' unit) off; rate_hz given takes
    the stamps' place."""
    import cv2

    t = np.round(np.cumsum(np.r_[0.0, np.random.default_rng(0).uniform(0.02, 0.08, 29)]), 3)
    path = tmp_path / name
    _write_vfr_video(path, t, codec)
    for stream in (False, True):
        cam = load_camera(path, t0_s=2.0, stream=stream)
        np.testing.assert_allclose(cam.t_s, 2.0 + t, atol=1e-6)
        red = np.asarray(cam.images)[..., 0].mean(axis=(1, 2))
        np.testing.assert_allclose(red, 8 * np.arange(30), atol=3)  # the frames in order, each once
        every = load_camera(path, stream=stream, every=4)
        np.testing.assert_allclose(every.t_s, t[::4], atol=1e-6)
    np.testing.assert_allclose(load_camera(path, rate_hz=10.0).t_s, np.arange(30) / 10.0)
    stated = cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FPS)
    off = np.abs(np.arange(30) / stated - t).max()
    print(f"{name}: k / its stated {stated:g} Hz would put frames up to {1000 * off:.0f} ms off")
    assert off > 0.05


def test_video_times_that_do_not_increase_fall_back_to_the_stated_rate():
    """Stamps a decoder could not give (repeated, NaN) are not used: the frames go at the stated rate with a warning,
    and with no stated rate either the message asks for rate_hz."""
    from orientrack.io.camera import _video_times

    class Stated:
        name, every = "odd.mp4", 2

        def __init__(self, fps: float) -> None:
            self._fps = fps

        def fps(self) -> float:
            return self._fps

    np.testing.assert_allclose(
        _video_times(np.array([5.0, 45.0, 125.0]), Stated(25.0), None, 1.0), [1.0, 1.04, 1.12]
    )
    for bad in ([0.0, 0.0, 80.0], [0.0, np.nan, 80.0]):
        with pytest.warns(DataWarning, match="do not increase; its frames are taken at its stated 25 Hz"):
            t = _video_times(np.array(bad), Stated(25.0), None, 0.0)
        np.testing.assert_allclose(t, [0.0, 0.08, 0.16])  # every second frame
        with pytest.raises(OrientrackError, match="states no frame rate: pass rate_hz"):
            _video_times(np.array(bad), Stated(0.0), None, 0.0)


def test_damaged_files_in_a_stream_fail_by_name_or_give_their_readable_frames(tmp_path):
    """A PNG cut after its header passes the folder's header check and fails when the stream reaches it, naming
    it; a video cut mid-file streams the frames it holds, the ones loading it gives."""
    frames = _frames(4, 24, 32)
    for k, img in enumerate(frames):
        Image.fromarray(img).save(tmp_path / f"f{k}.png")
    whole = (tmp_path / "f2.png").read_bytes()
    (tmp_path / "f2.png").write_bytes(whole[: len(whole) // 2])
    cam = load_camera(tmp_path, rate_hz=5.0, stream=True)
    assert len(cam.images) == 4
    with pytest.raises(OrientrackError, match=r"f2\.png: expected an image file, got unreadable data"):
        list(cam.images)
    video = tmp_path / "rig.avi"
    _write_video(video, n=40)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    loaded = load_camera(cut)
    streamed = load_camera(cut, stream=True)
    assert 5 < len(loaded.t_s) < 40
    np.testing.assert_array_equal(streamed.t_s, loaded.t_s)
    np.testing.assert_array_equal(np.asarray(streamed.images), loaded.images)
