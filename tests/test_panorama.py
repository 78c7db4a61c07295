"""Tests of the panorama stage: camera model, projections, timing, rendering, splat/warp, blends, gains."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from orientrack import quat, so3
from orientrack.conventions import R_BODY_CAM
from orientrack.errors import OrientrackError
from orientrack.panorama import (
    Camera,
    auto_grid,
    cam_rotations,
    camera_from_focal,
    camera_from_fov,
    dirs_from_equirect,
    equirect_from_dirs,
    frame_orientations,
    full_grid,
    grid_dirs,
    grid_from_dirs,
    pixel_bearings,
    project,
    render_frames_from_equirect,
    sample_equirect,
    stitch,
)
from orientrack.panorama.quality import hole_mask, psnr, score_panorama
from orientrack.panorama.warp import Rect, WarpContext, load_cv2

DEG = math.pi / 180


def smooth_scene(h: int = 128, w: int = 256, sigma: float = 3.0, seed: int = 0) -> np.ndarray:
    """A smooth random full-sphere scene (wraps horizontally), uint8."""
    rng = np.random.default_rng(seed)
    chans = [gaussian_filter(rng.random((h, w)), sigma, mode="wrap") for _ in range(3)]
    s = np.stack(chans, -1)
    s = (s - s.min()) / (s.max() - s.min())
    return (30 + 195 * s).astype(np.uint8)


def q_from_ypr(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray | float = 0.0) -> np.ndarray:
    """Body orientations from yaw (about world z), pitch and roll (rad)."""
    yaw = np.asarray(yaw, float)
    rpy = np.stack(np.broadcast_arrays(np.asarray(roll, float), np.asarray(pitch, float), yaw), -1)
    return quat.from_matrix(so3.from_rpy(rpy))


def sweep(n: int, pitch: float = 0.0, span: float = 2 * math.pi) -> np.ndarray:
    """A yaw sweep: body yaw from -span/2 to span/2 (turning left, toward +y)."""
    return q_from_ypr(np.linspace(-span / 2, span / 2, n, endpoint=span < 2 * math.pi), pitch)


# ---------------------------------------------------------------- camera


def test_principal_point_bearing_is_optical_z():
    cam = camera_from_fov(5, 3, 60 * DEG, 45 * DEG)
    b = pixel_bearings(cam)
    assert b.shape == (3, 5, 3)
    np.testing.assert_allclose(b[1, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(b, axis=-1), 1.0)
    assert b[1, 4, 0] > 0 and b[2, 2, 1] > 0  # u right is +x, v down is +y


def test_fov_edges():
    cam = camera_from_fov(320, 240, 60 * DEG, 45 * DEG)
    assert cam.fx == pytest.approx(160 / math.tan(30 * DEG))
    assert cam.fy == pytest.approx(120 / math.tan(22.5 * DEG))
    assert (cam.cx, cam.cy) == (159.5, 119.5)
    # The outer pixel edge u = -0.5 is exactly fov_x/2 off axis; v = H - 0.5 is fov_y/2 below.
    from orientrack.panorama import bearings_from_pixels

    b = bearings_from_pixels(cam, [[-0.5, cam.cy], [cam.cx, 239.5]])
    assert math.atan2(-b[0, 0], b[0, 2]) == pytest.approx(30 * DEG)
    assert math.atan2(b[1, 1], b[1, 2]) == pytest.approx(22.5 * DEG)
    np.testing.assert_allclose(cam.K, [[cam.fx, 0, 159.5], [0, cam.fy, 119.5], [0, 0, 1]])


def test_project_round_trip_and_inside():
    cam = camera_from_focal(64, 48, 50.0)
    uv = np.array([[0.0, 0.0], [63.0, 47.0], [10.3, 20.7]])
    from orientrack.panorama import bearings_from_pixels

    u, v, inside = project(cam, 3.0 * bearings_from_pixels(cam, uv))
    np.testing.assert_allclose(np.stack([u, v], -1), uv, atol=1e-9)
    assert inside.all()
    _, _, inside = project(cam, np.array([[0, 0, -1.0], [1.0, 0, 0.01]]))
    assert not inside.any()


def test_camera_bad_input():
    with pytest.raises(OrientrackError, match="expected fov_x_rad"):
        camera_from_fov(320, 240, 200 * DEG, 45 * DEG)
    with pytest.raises(OrientrackError, match="expected a positive integer image size"):
        camera_from_fov(0, 240)
    with pytest.raises(OrientrackError, match="expected R_body_cam"):
        cam_rotations(np.array([[1.0, 0, 0, 0]]), np.ones((3, 3)))
    # A zero quaternion (normalised to NaN, it wiped a whole auto-extent panorama) is refused like a NaN one.
    with pytest.raises(OrientrackError, match=r"got 1 of norm ~0 \(rows \[1\]\)"):
        cam_rotations(np.array([[1.0, 0, 0, 0], [0.0, 0, 0, 0]]))
    with pytest.raises(OrientrackError, match="NaN or inf"):
        cam_rotations(np.array([[np.nan, 0, 0, 0]]))


def test_default_mounting_looks_along_body_x():
    R = cam_rotations(quat.identity((1,)))[0]
    np.testing.assert_allclose(R, R_BODY_CAM)
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0])  # optical axis -> body/world +x
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0])  # optical right -> world -y
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1])  # optical down -> world -z


# ---------------------------------------------------------------- projections


def test_equirect_convention():
    W, H = 400, 200
    col, row = equirect_from_dirs(
        np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]), W, H
    )
    assert col[0] == pytest.approx(W / 2) and row[0] == pytest.approx(H / 2)  # +x at the centre
    assert col[1] == pytest.approx(3 * W / 4)  # -y (turning right) is to the right
    assert col[2] == pytest.approx(W / 4)
    assert row[3] == pytest.approx(0) and row[4] == pytest.approx(H)  # up at the top


def test_equirect_round_trip():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    col, row = equirect_from_dirs(d, 512, 256)
    np.testing.assert_allclose(dirs_from_equirect(col, row, 512, 256), d, atol=1e-12)
    g = full_grid("equirect", (512, 256))
    c2, r2 = grid_from_dirs(g, d)
    np.testing.assert_allclose(np.mod(c2, 512), np.mod(col, 512), atol=1e-9)
    np.testing.assert_allclose(r2, row, atol=1e-9)
    dd = grid_dirs(g, rows=[10, 128], cols=[0, 300])
    cc, rr = grid_from_dirs(g, dd)
    np.testing.assert_allclose(cc, [[0.5, 300.5]] * 2, atol=1e-9)
    np.testing.assert_allclose(rr, [[10.5] * 2, [128.5] * 2], atol=1e-9)


def test_cylindrical_convention():
    g = full_grid("cylindrical", pixels_per_rad=100.0)
    assert g.wraps and g.width == round(2 * math.pi * 100)
    d = np.array([[1.0, 0, 0], [1.0, 0, 0.5], [0, -1, 0]])
    col, row = grid_from_dirs(g, d)
    assert col[0] == pytest.approx(g.width / 2)
    assert row[0] == pytest.approx(g.height / 2, abs=0.5)
    assert row[0] - row[1] == pytest.approx(0.5 * 100 * g.height / (2 * g.top * 100))  # height 0.5 above
    assert col[2] == pytest.approx(3 * g.width / 4)
    cc, rr = grid_from_dirs(g, grid_dirs(g, rows=[5, 300], cols=[7, 400]))
    np.testing.assert_allclose(cc, [[7.5, 400.5]] * 2, atol=1e-9)
    np.testing.assert_allclose(rr, [[5.5] * 2, [300.5] * 2], atol=1e-9)


def test_auto_grid_partial_and_full():
    th = np.linspace(-0.5, 1.0, 50)  # azimuths right of +x... and a bit left
    d = np.stack([np.cos(th), -np.sin(th), 0.2 * np.sin(5 * th)], -1)
    g = auto_grid("cylindrical", d, pixels_per_rad=100.0)
    assert not g.wraps
    col, row = grid_from_dirs(g, d)
    assert np.all((col >= 0) & (col < g.width) & (row >= 0) & (row < g.height))
    assert g.width == pytest.approx(150 + 4, abs=1)  # 1.5 rad plus 2 px of padding per side
    th = np.linspace(-math.pi, math.pi, 400, endpoint=False)
    g = auto_grid("equirect", np.stack([np.cos(th), -np.sin(th), 0 * th], -1), pixels_per_rad=50.0)
    assert g.wraps and g.az_left_rad == pytest.approx(-math.pi)


# ---------------------------------------------------------------- timing


def test_frame_orientations_rules():
    t = np.array([0.0, 1.0, 2.0])
    q = q_from_ypr(np.array([0.0, 0.2, 0.4]), 0.0)
    cam_t = np.array([-1.0, 0.0, 0.5, 0.99, 1.5, 5.0])
    past = frame_orientations(cam_t, t, q, rule="past")
    np.testing.assert_allclose(past, q[[0, 0, 0, 0, 1, 2]])
    s = frame_orientations(cam_t, t, q, rule="slerp")
    yaw = so3.to_rpy(quat.to_matrix(s))[:, 2]
    np.testing.assert_allclose(yaw, [0.0, 0.0, 0.1, 0.198, 0.3, 0.4], atol=1e-9)
    # The offset moves camera times onto the IMU clock.
    np.testing.assert_allclose(frame_orientations([0.5], t, q, "past", offset_s=0.6), q[[1]])
    with pytest.raises(OrientrackError, match="expected rule"):
        frame_orientations(cam_t, t, q, rule="nearest")
    with pytest.raises(OrientrackError, match="expected q_world_body of shape"):
        frame_orientations(cam_t, t, q[:2])


# ---------------------------------------------------------------- rendering


def marker_scene(
    h: int = 180, w: int = 360, d_marker=(1.0, 0.0, 0.0), radius_rad: float = 0.05
) -> np.ndarray:
    """Grey scene with a red disc around one world direction."""
    g = full_grid("equirect", (w, h))
    d = grid_dirs(g)
    m = np.asarray(d_marker, float)
    m /= np.linalg.norm(m)
    img = np.full((h, w, 3), 100, np.uint8)
    img[np.arccos(np.clip(d @ m, -1, 1)) < radius_rad] = (255, 0, 0)
    return img


def red_centroid(img: np.ndarray) -> tuple[float, float]:
    m = (img[..., 0] > 200) & (img[..., 1] < 60)
    rr, cc = np.nonzero(m)
    assert len(rr) > 0, "marker not found"
    return float(cc.mean()), float(rr.mean())


def test_rendered_frame_shows_marker_where_expected():
    cam = camera_from_fov(81, 61)
    # Straight ahead (+x), 10° to the right (toward -y) and 8° up.
    d_right_up = (
        so3.from_rpy(np.array([0.0, 0.0, -10 * DEG])) @ so3.from_rpy(np.array([0.0, -8 * DEG, 0])) @ [1, 0, 0]
    )
    for d_marker, check in [
        ((1.0, 0, 0), lambda u, v: abs(u - 40) < 0.6 and abs(v - 30) < 0.6),
        (d_right_up, lambda u, v: u > 40 + 5 and v < 30 - 5),
    ]:
        scene = marker_scene(720, 1440, d_marker, 0.03)
        img = render_frames_from_equirect(scene, quat.identity((1,)), cam)[0]
        assert img.shape == (61, 81, 3) and img.dtype == np.uint8
        u, v = red_centroid(img)
        assert check(u, v), (u, v)
    # The expected pixel of the right-up marker, from the camera model.
    uu, vv, _ = project(cam, R_BODY_CAM.T @ d_right_up)
    assert abs(u - uu) < 0.7 and abs(v - vv) < 0.7


def test_sample_equirect_reproduces_pixel_centres():
    scene = smooth_scene(64, 128)
    g = full_grid("equirect", (128, 64))
    out = sample_equirect(scene, grid_dirs(g))
    np.testing.assert_allclose(out, scene, atol=0.51)


# ---------------------------------------------------------------- stitching


@pytest.fixture(scope="module")
def sweep_frames():
    scene = smooth_scene(128, 256)
    cam = camera_from_fov(64, 48)
    q = sweep(24, pitch=0.1)
    return scene, cam, q, render_frames_from_equirect(scene, q, cam)


@pytest.mark.parametrize(
    "method,blend", [("splat", "average"), ("warp", "feather"), ("warp", "overwrite"), ("warp", "multiband")]
)
def test_stitch_round_trip_psnr(sweep_frames, method, blend):
    scene, cam, q, frames = sweep_frames
    res = stitch(
        frames, q, cam, projection="equirect", method=method, blend=blend, extent="full", size=(256, 128)
    )
    assert res.image.shape == (128, 256, 3) and res.coverage.shape == (128, 256)
    assert res.grid.wraps and res.n_frames == 24
    cov = res.coverage.mean()
    assert 0.24 < cov < 0.3  # a 45° band (a quarter of the sphere's rows), shifted up by 0.1 rad
    assert psnr(res.image, scene, res.coverage) > 38.0


def test_stitched_marker_lands_at_its_direction():
    d_m = np.array([math.cos(0.3), -math.sin(0.3) * 0.98, 0.2])
    scene = marker_scene(256, 512, d_m, 0.04)
    cam = camera_from_fov(80, 60)
    q = sweep(16, span=math.radians(120))
    frames = render_frames_from_equirect(scene, q, cam)
    for projection in ("equirect", "cylindrical"):
        res = stitch(
            frames, q, cam, projection=projection, method="warp", blend="feather", pixels_per_rad=80.0
        )
        c_exp, r_exp = grid_from_dirs(res.grid, d_m)
        c, r = red_centroid(res.image)
        assert abs(c + 0.5 - c_exp) < 0.7 and abs(r + 0.5 - r_exp) < 1.0, (projection, c, r, c_exp, r_exp)
        assert not res.grid.wraps  # 120° sweep: the auto extent is partial


def test_warp_has_no_holes_at_twice_the_resolution():
    scene = smooth_scene(128, 256)
    cam = camera_from_fov(64, 48)
    q = sweep(12, span=math.radians(150))
    frames = render_frames_from_equirect(scene, q, cam)
    ppr = 2 * cam.fx  # the panorama is twice as fine as the camera
    splat = stitch(frames, q, cam, projection="cylindrical", method="splat", pixels_per_rad=ppr)
    warp = stitch(frames, q, cam, projection="cylindrical", method="warp", blend="feather", grid=splat.grid)
    assert hole_mask(splat.coverage, wraps=False).sum() > 0.3 * splat.coverage.size * 0.1
    assert hole_mask(warp.coverage, wraps=False).sum() == 0
    assert warp.coverage.sum() > 1.5 * splat.coverage.sum()


def two_frame_setup(colors=((200, 50, 50), (50, 50, 200)), yaws=(0.0, -20 * DEG)):
    cam = camera_from_fov(40, 30)
    q = q_from_ypr(np.array(yaws), 0.0)
    frames = np.stack([np.full((30, 40, 3), c, np.uint8) for c in colors])
    return cam, q, frames


@pytest.mark.parametrize("method", ["splat", "warp"])
def test_blend_modes_on_overlap(method):
    cam, q, frames = two_frame_setup()
    g = full_grid("equirect", pixels_per_rad=cam.fx)
    out = {
        b: stitch(frames, q, cam, method=method, blend=b, grid=g, backend="numpy")
        for b in ("overwrite", "average", "feather", "median")
    }
    # A pixel seen by both frames: body yaw 0 looks at +x, yaw -20° looks 20° to the right of it.
    c, r = grid_from_dirs(g, [math.cos(12 * DEG), -math.sin(12 * DEG), 0.0])
    c, r = int(c), int(r)
    assert out["overwrite"].coverage[r, c]
    np.testing.assert_allclose(out["overwrite"].image[r, c], (50, 50, 200), atol=1)  # the later frame wins
    np.testing.assert_allclose(out["average"].image[r, c], (125, 50, 125), atol=1)
    np.testing.assert_allclose(out["median"].image[r, c], (125, 50, 125), atol=1)  # 2 samples: their mean
    fe = out["feather"].image[r, c].astype(float)
    # 12° right of frame 0's centre (near its edge at 20°), 8° from frame 1's centre: frame 1 dominates.
    assert fe[2] > 125 and fe[0] < 125
    # Outside the overlap every blend gives the one frame's colour.
    c0, r0 = grid_from_dirs(g, [math.cos(19 * DEG), math.sin(19 * DEG), 0.0])  # 19° left of +x
    for res in out.values():
        np.testing.assert_allclose(res.image[int(r0), int(c0)], (200, 50, 50), atol=1)


def test_multiband_of_flat_frames_is_their_feathered_colour():
    """Frames of one colour each have no high band: the multiband blend is the feather blend (either backend)."""
    cam, q, frames = two_frame_setup()
    g = full_grid("equirect", pixels_per_rad=cam.fx)
    for backend in ("numpy", "opencv"):
        fe = stitch(frames, q, cam, method="warp", blend="feather", grid=g, backend=backend)
        mb = stitch(frames, q, cam, method="warp", blend="multiband", grid=g, backend=backend)
        np.testing.assert_array_equal(mb.coverage, fe.coverage)
        assert np.abs(mb.image.astype(int) - fe.image).max() <= 1, backend
        assert mb.meta["band_sigma_px"] == 2.0 and "band_sigma_px" not in fe.meta


@pytest.mark.parametrize("use_cv2", [False, True])
def test_band_accumulator_arithmetic(use_cv2):
    """Low bands summed, each pixel's high band the one of largest weight (the first on a tie), finish adds them;
    OpenCV's in-place selection the same as NumPy's, bit for bit."""
    from orientrack.panorama.blend import BandAccumulator

    cv2 = load_cv2("opencv") if use_cv2 else None
    rng = np.random.default_rng(1)
    acc = BandAccumulator(20, 30, cv2)
    low, high = acc.sinks()
    assert (low.source, high.source) == ("low", "high")
    patches = []
    for _ in range(6):
        r0, c0 = int(rng.integers(0, 8)), int(rng.integers(0, 12))
        h, w = int(rng.integers(5, 12)), int(rng.integers(5, 18))
        wgt = rng.choice([0.0, 0.25, 0.5, 0.75], size=(h, w)).astype(np.float32)  # ties on purpose
        rgb = rng.uniform(0, 200, (h, w, 3)).astype(np.float32)
        hi = rng.uniform(-30, 30, (h, w, 3)).astype(np.float32)
        low.add_dense(r0, c0, np.concatenate([rgb * wgt[..., None], wgt[..., None]], axis=2))
        high.add_dense(r0, c0, np.concatenate([hi, wgt[..., None]], axis=2))
        patches.append((r0, c0, wgt, rgb, hi))
    # Brute force, pixel by pixel.
    want_w = np.zeros((20, 30))
    want_sum = np.zeros((20, 30, 3))
    best_w = np.zeros((20, 30))
    best = np.zeros((20, 30, 3))
    for r0, c0, wgt, rgb, hi in patches:
        sl = (slice(r0, r0 + wgt.shape[0]), slice(c0, c0 + wgt.shape[1]))
        want_w[sl] += wgt
        want_sum[sl] += rgb * wgt[..., None]
        wins = wgt > best_w[sl]
        best[sl][wins] = hi[wins]
        best_w[sl] = np.maximum(best_w[sl], wgt)
    np.testing.assert_array_equal(acc.high.best[..., :3], best.astype(np.float32))
    np.testing.assert_array_equal(acc.high.best[..., 3], best_w.astype(np.float32))
    image, covered = acc.finish()
    np.testing.assert_array_equal(covered, want_w > 1e-6)
    mean = np.divide(want_sum, want_w[..., None], out=np.zeros_like(want_sum), where=want_w[..., None] > 0)
    want = np.clip(np.where(covered[..., None], mean + best, 0.0), 0, 255)
    assert np.abs(image - want).max() <= 0.5 + 1e-3
    with pytest.raises(OrientrackError, match="multiband"):
        acc.add_sparse(np.zeros(1, np.int64), np.zeros((1, 3), np.float32), np.ones(1, np.float32))


def test_multiband_keeps_detail_that_feathering_blurs():
    """Orientations a degree or so off: every frame puts an edge a few pixels elsewhere, and the feathered mean of
    the overlapping frames blurs it; the multiband blend takes the detail from one frame (the benchmark's detail
    score, :func:`~orientrack.panorama.quality.detail_ratio`, against the scene). With exact orientations it costs at
    most a little PSNR (the mean of many frames also averages their resampling errors)."""
    from orientrack.panorama.quality import detail_ratio

    scene = smooth_scene(256, 512, sigma=1.0)
    cam = camera_from_fov(64, 48)
    q = sweep(72, pitch=0.1)
    frames = render_frames_from_equirect(scene, q, cam)
    rng = np.random.default_rng(3)
    tilt = rng.normal(size=(len(q), 3))
    tilt *= math.radians(1.5) / np.linalg.norm(tilt, axis=1, keepdims=True)
    q_off = quat.multiply(q, quat.from_rotvec(tilt))
    kw = dict(projection="equirect", method="warp", extent="full", size=(512, 256))
    out = {(blend, name): stitch(frames, qq, cam, blend=blend, **kw)
           for blend in ("feather", "multiband") for name, qq in (("exact", q), ("off", q_off))}  # fmt: skip
    region = out["feather", "exact"].coverage
    detail = {key: detail_ratio(res.image, scene, region) for key, res in out.items()}
    db = {key: psnr(res.image, scene, region) for key, res in out.items()}
    print({f"{b} {n}": f"detail {detail[b, n]:.3f}, {db[b, n]:.2f} dB" for b, n in detail})
    assert detail["multiband", "off"] > 1.5 * detail["feather", "off"]
    assert detail["multiband", "off"] > 0.8 * detail["feather", "exact"]
    assert db["multiband", "exact"] > db["feather", "exact"] - 1.5


def test_multiband_with_gain_compensation(sweep_frames):
    """Gains multiply both bands: darkened frames, compensated, give the panorama of the frames as they were (up to
    the one overall factor that gain compensation leaves free)."""
    scene, cam, q, frames = sweep_frames
    true_gain = np.ones(len(q))
    true_gain[[3, 10, 17]] = (0.7, 0.8, 0.6)
    dark = np.clip(frames * true_gain[:, None, None, None], 0, 255).astype(np.uint8)
    kw = dict(projection="equirect", method="warp", blend="multiband", extent="full", size=(256, 128))
    ref = stitch(frames, q, cam, **kw)
    plain = stitch(dark, q, cam, **kw)
    comp = stitch(dark, q, cam, gain_compensation=True, **kw)
    scale = float(np.median(comp.gains * true_gain))
    ref_comp = np.clip(ref.image * scale + 0.5, 0, 255).astype(np.uint8)
    db_plain, db_comp = psnr(plain.image, ref.image, ref.coverage), psnr(comp.image, ref_comp, ref.coverage)
    assert db_comp > db_plain + 6.0 and db_comp > 38.0, (db_plain, db_comp)


def test_median_rejects_a_moving_object_with_bounded_samples():
    cam = camera_from_fov(40, 30)
    q = q_from_ypr(np.zeros(9), 0.0)
    frames = np.full((9, 30, 40, 3), 80, np.uint8)
    frames[4, 10:20, 10:20] = 250  # an object in one frame only
    g = full_grid("equirect", pixels_per_rad=cam.fx)
    for m in (15, 3):
        res = stitch(frames, q, cam, method="warp", blend="median", grid=g, median_max_samples=m)
        assert res.image[res.coverage].max() <= 81
    avg = stitch(frames, q, cam, method="warp", blend="average", grid=g)
    assert avg.image[avg.coverage].max() > 95


def test_median_keeps_the_same_frames_at_pixels_that_saw_the_same_frames():
    """40 frames of one pose, each a flat grey of its own (random), 15 samples kept: every pixel saw the same
    frames, so every pixel keeps the same ones (evenly spread: the rule replayed here) and the panorama is flat; a
    reservoir drawn pixel by pixel gave each pixel the median of other frames (speckle)."""
    cam = camera_from_fov(40, 30)
    levels = np.random.default_rng(4).integers(0, 256, 40)
    frames = np.broadcast_to(levels[:, None, None, None], (40, 30, 40, 3)).astype(np.uint8)
    g = full_grid("equirect", pixels_per_rad=cam.fx)
    res = stitch(frames, q_from_ypr(np.zeros(40), 0.0), cam, method="warp", blend="median", grid=g)
    kept, stride = [], 1
    for n, level in enumerate(levels):
        if n % stride == 0:
            kept.append(int(level))
            if len(kept) == 15:
                kept, stride = kept[::2], 2 * stride
    inner = res.image[res.coverage]
    assert np.all(inner == inner[0])
    assert abs(int(inner[0, 0]) - float(np.median(kept))) <= 0.5
    assert kept != sorted(levels.tolist())[:15] and len(kept) > 8
    with pytest.raises(OrientrackError, match=r"median_max_samples in 3..1000, got 2"):
        stitch(
            frames, q_from_ypr(np.zeros(40), 0.0), cam, method="warp", blend="median", median_max_samples=2
        )


def test_gain_compensation_recovers_known_gains(sweep_frames):
    scene, cam, q, frames = sweep_frames
    true_gain = np.ones(len(q))
    true_gain[[3, 10, 17]] = (0.7, 0.8, 0.6)
    dark = np.clip(frames * true_gain[:, None, None, None], 0, 255).astype(np.uint8)
    plain = stitch(dark, q, cam, projection="equirect", method="warp", blend="average", seam_stats=True)
    comp = stitch(
        dark,
        q,
        cam,
        projection="equirect",
        method="warp",
        blend="average",
        gain_compensation=True,
        seam_stats=True,
    )
    prod = comp.gains * true_gain
    np.testing.assert_allclose(prod / np.median(prod), 1.0, atol=0.03)
    assert comp.seam_error < 0.5 * plain.seam_error
    assert plain.gains is None


def test_seam_wrap_and_pole():
    scene = smooth_scene(128, 256)
    cam = camera_from_fov(64, 48)
    # Looking at -x (the ±π seam) and straight up (the north pole).
    q = np.concatenate(
        [q_from_ypr(np.array([math.pi]), 0.0), q_from_ypr(np.array([0.3]), np.array([-math.pi / 2]))]
    )
    frames = render_frames_from_equirect(scene, q, cam)
    up = cam_rotations(q)[1] @ [0, 0, 1]
    assert up[2] > 0.99  # the second camera looks up
    for backend in ("numpy", "opencv"):
        if backend == "opencv" and load_cv2("auto") is None:
            continue
        res = stitch(frames, q, cam, projection="equirect", method="warp", blend="feather", extent="full",
                     size=(256, 128), backend=backend)  # fmt: skip
        assert res.coverage[:, 0].any() and res.coverage[:, -1].any()
        assert res.coverage[0].all()  # the top row, all around the pole
        assert hole_mask(res.coverage).sum() == 0
        # The scene's top rows are not one point, as the pole of a real sphere is: score below them.
        below = res.coverage.copy()
        below[:8] = False
        assert psnr(res.image, scene, below) > 35.0


def test_opencv_and_numpy_backends_agree(sweep_frames):
    if load_cv2("auto") is None:
        pytest.skip("OpenCV not installed")
    scene, cam, q, frames = sweep_frames
    kw = dict(projection="equirect", method="warp", blend="feather", extent="full", size=(512, 256))
    a = stitch(frames, q, cam, backend="numpy", **kw)
    b = stitch(frames, q, cam, backend="opencv", **kw)
    both = a.coverage & b.coverage
    assert both.sum() > 0.95 * a.coverage.sum()
    assert np.abs(a.image[both].astype(float) - b.image[both]).mean() < 0.5


@pytest.fixture
def cv2():
    """OpenCV, as the warp loads it; the test is skipped without it."""
    module = load_cv2("auto")
    if module is None:
        pytest.skip("OpenCV not installed")
    return module


def test_coarse_map_is_accurate(cv2):
    cam = camera_from_fov(320, 240)
    g = full_grid("equirect", (4096, 2048))
    fast, exact = WarpContext(g, cam, cv2, map_step=8), WarpContext(g, cam, None)
    assert fast.step > 1 and fast.interpolate and not exact.interpolate
    worst = 0.0
    for rpy in [(0.0, 0.0, 0.5), (0.3, 0.9, 2.0), (-0.2, -1.1, -3.0), (0.1, 1.45, 0.3)]:
        R = so3.from_rpy(np.array(rpy)) @ R_BODY_CAM
        plan = fast.planner.plan(R)
        for rect in plan.rects:
            a = np.stack(fast.rect_map(plan, R, rect), -1) - fast.pad
            b = np.stack(exact.pixel_map(R, rect), -1)
            inside = (b[..., 0] > -1) & (b[..., 0] < 320) & (b[..., 1] > -1) & (b[..., 1] < 240)
            if inside.any():
                worst = max(worst, float(np.abs(a[inside] - b[inside]).max()))
    assert 0.0 < worst < 0.02  # frame pixels: far below the 0.05 px budget


def _override_plan(ctx: WarpContext, **fields: object) -> WarpContext:
    """Make ctx's planner return its plans with these FramePlan fields replaced (forces the general path)."""
    import dataclasses

    plan = ctx.planner.plan
    ctx.planner.plan = lambda R_, e=None, **kw: dataclasses.replace(plan(R_, e, **kw), **fields)  # type: ignore[method-assign]
    return ctx


def _assert_same_accumulators(g, cv2, R, frame, ctx_a: WarpContext, ctx_b: WarpContext) -> None:
    """Both contexts warp the frame into feather accumulators that are equal and not empty."""
    from orientrack.panorama.blend import WeightedAccumulator

    a, b = WeightedAccumulator(g.height, g.width, cv2), WeightedAccumulator(g.height, g.width, cv2)
    ctx_a.warp_frame(R, frame, 1.0, [a])
    ctx_b.warp_frame(R, frame, 1.0, [b])
    assert a.acc[..., 3].sum() > 1000.0
    np.testing.assert_array_equal(a.acc, b.acc)


def test_front_plan_skips_the_depth_check_without_changing_the_result(cv2):
    """A plan wholly in front (FramePlan.front) skips rect_map's per-rectangle depth check: same accumulators."""
    cam = camera_from_fov(320, 240)
    g = full_grid("equirect", (1024, 512))
    frame = np.random.default_rng(3).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    n_front = 0
    for rpy in [(0.0, 0.0, 0.5), (0.3, 0.9, 2.0), (-0.2, -1.1, -3.0), (0.1, 1.45, 0.3)]:
        R = so3.from_rpy(np.array(rpy)) @ R_BODY_CAM
        fast = WarpContext(g, cam, cv2, feather=True)
        n_front += fast.planner.plan(R).front
        slow = _override_plan(WarpContext(g, cam, cv2, feather=True), front=False)
        _assert_same_accumulators(g, cv2, R, frame, fast, slow)
    assert n_front >= 2  # the shortcut ran


def test_gain_scales_the_premultiplied_frame_exactly(cv2):
    """With OpenCV a frame's gain multiplies its premultiplied colours (not its weights) exactly as the float32
    formula w4 * [g, g, g, 1] would: the accumulators equal those of a context whose weights carry the gain."""
    from orientrack.panorama.blend import WeightedAccumulator

    cam = camera_from_fov(320, 240)
    g = full_grid("equirect", (1024, 512))
    frame = np.random.default_rng(6).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    R = so3.from_rpy(np.array([0.3, 0.4, 1.0])) @ R_BODY_CAM
    for gain in (0.6180339887, 1.37):
        a, b = WeightedAccumulator(g.height, g.width, cv2), WeightedAccumulator(g.height, g.width, cv2)
        WarpContext(g, cam, cv2, feather=True).warp_frame(R, frame, gain, [a])
        scaled = WarpContext(g, cam, cv2, feather=True)
        scaled.w4 = scaled.w4 * np.array([gain, gain, gain, 1.0], np.float32)
        scaled.warp_frame(R, frame, 1.0, [b])
        assert a.acc[..., 3].sum() > 1000.0
        np.testing.assert_array_equal(a.acc, b.acc)


@pytest.mark.parametrize("with_cv2", [False, True])
def test_weighted_finish_matches_the_per_pixel_rule(with_cv2):
    """finish() (covered columns of each row chunk only) gives round(clip(sum w c / sum w)) where sum w > 1e-6,
    bitwise the same with OpenCV (its own code path) and without."""
    from orientrack.panorama.blend import WeightedAccumulator

    rng = np.random.default_rng(5)
    cv2 = load_cv2("auto") if with_cv2 else None
    if with_cv2 and cv2 is None:
        pytest.skip("OpenCV not installed")
    acc = WeightedAccumulator(70, 90, cv2)
    w = rng.uniform(0.0, 3.0, (70, 90)).astype(np.float32)
    w[:, :20] = 0.0  # uncovered columns
    w[30:40] = 0.0  # uncovered rows
    w[5, 60] = 5e-7  # below the coverage threshold, with colour
    w[6, 61], w[7, 62] = 1e-40, 1.0000001e-6  # denormal (1 / w overflows); just above the threshold
    acc.acc[..., 3] = w
    acc.acc[..., :3] = w[..., None] * rng.uniform(-20.0, 280.0, (70, 90, 3)).astype(np.float32)
    img, covered = acc.finish(chunk_rows=16)
    cov = w > 1e-6
    inv = np.where(cov, np.float32(1.0) / np.maximum(w, np.float32(1e-30)), np.float32(0.0)).astype(
        np.float32
    )
    want = (np.clip(acc.acc[..., :3] * inv[..., None], 0, 255) + np.float32(0.5)).astype(np.uint8)
    np.testing.assert_array_equal(covered, cov)
    np.testing.assert_array_equal(img, want)
    assert not img[~cov].any() and img[cov].any()


def test_tight_parts_hold_every_nonzero_sample_and_change_nothing(cv2):
    """Frames wholly in front sample only the parts of their band rectangles: every pixel whose interpolated map
    reads the frame lies in a part, and the accumulators equal those of sampling whole rectangles."""
    from orientrack.panorama.blend import WeightedAccumulator

    cam = camera_from_fov(320, 240)
    g = full_grid("equirect", (2048, 1024))
    frame = np.random.default_rng(4).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    n_tight = n_part = n_rect = 0
    for rpy in [(0.0, 0.0, 0.5), (0.4, 0.9, 2.0), (-0.2, -1.1, -3.0), (0.0, 0.0, math.pi), (0.7, 0.3, -1.0)]:
        R = so3.from_rpy(np.array(rpy)) @ R_BODY_CAM
        ctx = WarpContext(g, cam, cv2, feather=True)
        plan = ctx.planner.plan(R)
        if plan.parts is None:
            continue
        n_tight += 1
        p = ctx.pad
        for rect, parts in zip(plan.rects, plan.parts, strict=True):
            u, v = ctx.rect_map(plan, R, rect)
            reads = (u > p - 1) & (u < p + cam.width) & (v > p - 1) & (v < p + cam.height)
            held = np.zeros_like(reads)
            for q in parts:
                assert rect.r0 <= q.r0 < q.r1 <= rect.r1 and rect.c0 <= q.c0 < q.c1 <= rect.c1
                sl = (slice(q.r0 - rect.r0, q.r1 - rect.r0), slice(q.c0 - rect.c0, q.c1 - rect.c0))
                assert not held[sl].any()  # disjoint
                held[sl] = True
            assert not (reads & ~held).any(), rpy
            n_part, n_rect = n_part + held.sum(), n_rect + held.size
        whole = _override_plan(WarpContext(g, cam, cv2, feather=True), parts=None)
        _assert_same_accumulators(g, cv2, R, frame, ctx, whole)
    assert n_tight >= 4 and n_part < 0.95 * n_rect  # the parts ran and skip samples
    # The median (split_ok False) gets the margin-based band rectangles, no parts.
    from orientrack.panorama.blend import MedianAccumulator

    seen = []
    plan_ctx = ctx.planner.plan
    ctx.planner.plan = lambda R_, e=None, f=plan_ctx, **kw: seen.append(kw) or f(R_, e, **kw)
    R = so3.from_rpy(np.array([0.4, 0.9, 2.0])) @ R_BODY_CAM
    med = MedianAccumulator(g.height, g.width)
    ctx.warp_frame(R, frame, 1.0, [med])
    ctx.warp_frame(R, frame, 1.0, [WeightedAccumulator(g.height, g.width, cv2)])
    assert seen == [{"tight": False}, {"tight": True}] and plan_ctx(R, tight=False).parts is None
    assert med.count.sum() > 1000


CAM_POSES = [
    (0.0, 0.0, 0.5),  # level
    (0.4, 0.9, 2.0),  # rolled, pitched up
    (-0.2, -1.1, -3.0),  # pitched down, at the ±π seam
    (0.0, 0.0, math.pi),  # straight at the seam
    (0.3, 1.4, 0.3),  # sees the north pole
    (0.0, -math.pi / 2, 1.0),  # straight down
    (1.2, 1.2, -1.0),  # near the pole, rolled
]


@pytest.mark.parametrize(
    "projection, lens_model",
    [("equirect", None), ("cylindrical", None), ("equirect", "fisheye"), ("equirect", "radtan")],
)
def test_footprint_holds_every_pixel_the_frame_sees(projection, lens_model):
    """The planned rectangles hold every panorama pixel whose exact map falls inside the frame (disjoint, on the
    step's multiples, and tight), for a pinhole and through a lens: a 197 x 150 degree fisheye, whose corners see
    121 degrees off the axis, and a barrel lens."""
    from orientrack.panorama import lens

    cam = camera_from_fov(320, 240)
    view = None
    if lens_model == "fisheye":
        cam = Camera(320, 240, 90.0, 90.0, 159.5, 119.5)
        view = lens.lens_view(cam, [0.01], "fisheye")
    elif lens_model == "radtan":
        view = lens.lens_view(cam, [-0.3, 0.08, 0.001, -0.002], "radtan")
    g = full_grid(projection, (2048, 1024))
    ctx = WarpContext(g, cam, None, lens=view)
    assert ctx.step > 1
    n_seen = n_sampled = 0
    for rpy in CAM_POSES:
        R = so3.from_rpy(np.array(rpy)) @ R_BODY_CAM
        u, v = ctx.pixel_map(R, Rect(0, g.height, 0, g.width))
        sees = (u > -1) & (u < cam.width) & (v > -1) & (v < cam.height)  # any bilinear weight
        covered = np.zeros_like(sees)
        plan = ctx.planner.plan(R)
        rects = [] if plan is None else plan.rects
        for r in rects:
            assert r.r0 % ctx.step == 0 and r.c0 % ctx.step == 0
            assert not covered[r.r0 : r.r1, r.c0 : r.c1].any()  # disjoint
            covered[r.r0 : r.r1, r.c0 : r.c1] = True
        assert not (sees & ~covered).any(), rpy
        n_seen, n_sampled = n_seen + sees.sum(), n_sampled + covered.sum()
    assert (
        n_seen > 0.7 * n_sampled
    )  # tight: few pixels outside the frame are sampled (old bands: 0.64 equirect, 0.45 cylindrical)


@pytest.mark.parametrize("size", [(1024, 512), (2048, 1024), (4096, 2048)])
def test_the_map_through_a_lens_is_interpolated_within_a_tenth_of_a_pixel(cv2, size):
    """The warp's map through a lens, interpolated between coarse nodes, against the exact map, over every pixel the
    frame sees: a 190 x 142 degree fisheye within 0.01 px (step 2 at 1024 x 512, where its frame is under twice as
    fine as the panorama; measured 0.009, 0.006, 0.007), a k1 -0.3 barrel lens at fx 400 within 0.1 px (measured
    0.08 at 2048 and 4096; exact per pixel at 1024, 2.5 times as fine), a pinhole of its focal length 0.017."""
    from orientrack.panorama import Camera, lens

    for cam, d, model, bound in (
        (Camera(640, 480, 193.0, 193.0, 319.5, 239.5), (0.0,), "fisheye", 0.01),
        (Camera(640, 480, 400.0, 400.0, 319.5, 239.5), (-0.3, 0.08), "radtan", 0.1),
    ):
        view = lens.lens_view(cam, d, model)
        ctx = WarpContext(full_grid("equirect", size), cam, cv2, lens=view)
        assert ctx.interpolate == (model == "fisheye" or size[0] > 1024)
        worst = 0.0
        for rpy in ((0.1, 0.2, 0.3), (0.0, 1.2, 0.5), (-0.3, -1.0, 2.0)):
            R = so3.from_rpy(np.array(rpy)) @ R_BODY_CAM
            plan = ctx.planner.plan(R)
            for rect in plan.rects:
                u, v = ctx.rect_map(plan, R, rect)
                ue, ve = ctx.pixel_map(R, rect)
                inside = (ue > -1) & (ue < cam.width) & (ve > -1) & (ve < cam.height)
                if inside.any():
                    worst = max(worst, float(np.hypot(u - ctx.pad - ue, v - ctx.pad - ve)[inside].max()))
        assert worst < bound, (model, size, worst)


@pytest.mark.parametrize("blend", ["feather", "multiband"])
def test_streaming_input_matches_array(sweep_frames, blend):
    scene, cam, q, frames = sweep_frames
    kw = dict(projection="cylindrical", method="warp", blend=blend)
    calls = []
    a = stitch(frames, q, cam, **kw)
    b = stitch((f for f in frames), q, cam, progress=lambda d, t: calls.append((d, t)), **kw)
    np.testing.assert_array_equal(a.image, b.image)
    assert calls[-1] == (24, 24) and len(calls) == 24


def test_stitch_bad_input(sweep_frames):
    scene, cam, q, frames = sweep_frames
    with pytest.raises(OrientrackError, match="expected method"):
        stitch(frames, q, cam, method="magic")
    with pytest.raises(OrientrackError, match="expected blend"):
        stitch(frames, q, cam, blend="max")
    with pytest.raises(OrientrackError, match="expected method 'warp' for the multiband blend"):
        stitch(frames, q, cam, method="splat", blend="multiband")
    with pytest.raises(OrientrackError, match="expected band_sigma_px > 0"):
        stitch(frames, q, cam, method="warp", blend="multiband", band_sigma_px=0.0)
    with pytest.raises(OrientrackError, match="expected images of shape"):
        stitch(frames[:3], q, cam)
    with pytest.raises(OrientrackError, match="got fewer|got 3"):
        stitch(iter(frames[:3]), q, cam)
    with pytest.raises(OrientrackError, match="expected frame 0 as uint8"):
        stitch([f.astype(float) for f in frames], q, cam)
    with pytest.raises(OrientrackError, match="expected a panorama.Camera"):
        stitch(frames, q, (64, 48))
    with pytest.raises(OrientrackError, match="expected projection"):
        stitch(frames, q, cam, projection="fisheye")


def test_quality_metrics():
    scene = smooth_scene(64, 128)
    noisy = np.clip(scene + np.random.default_rng(0).normal(0, 5, scene.shape), 0, 255).astype(np.uint8)
    cov = np.zeros(scene.shape[:2], bool)
    cov[10:50, 20:100] = True
    cov[30, 60] = False
    s = score_panorama(noisy, cov, scene)
    assert 32 < s["psnr_db"] < 36  # sigma 5 -> 34.2 dB
    assert 0.5 < s["ssim"] < 1.0
    assert s["holes_px"] == 1
    big = cov.copy()
    big[12:30, 25:55] = False  # a 540-pixel uncovered island is missing coverage, not a hole
    assert hole_mask(big).sum() == 1
    holed = noisy.copy()
    holed[~cov] = 0  # what a panorama shows where it has no data
    region = np.ones_like(cov)
    assert score_panorama(holed, cov, scene, region=region)["psnr_db"] < s["psnr_db"] - 5  # black counts
    assert s["coverage"] == pytest.approx(cov.mean())
    assert psnr(scene, scene) == float("inf")
    with pytest.raises(OrientrackError, match="expected image and reference"):
        psnr(scene, scene[:10])


def test_camera_dataclass_is_explicit():
    cam = Camera(100, 80, 90.0, 90.0, 49.5, 39.5)
    assert cam == camera_from_focal(100, 80, 90.0)


# ---------------------------------------------------------------- lens distortion


def test_lens_model_is_opencvs_and_undistort_inverts_it():
    """distort() is what cv2.projectPoints makes of the same coefficients; undistort() inverts it."""
    cv2 = pytest.importorskip("cv2")
    from orientrack.panorama import lens

    cam = camera_from_fov(320, 240)
    d = lens.distortion_coefficients([-0.28, 0.09, 0.001, -0.0005, -0.01])
    xy = np.random.default_rng(0).uniform(-0.6, 0.6, (200, 2))
    uv, _ = cv2.projectPoints(np.c_[xy, np.ones(len(xy))], np.zeros(3), np.zeros(3), cam.K, d)
    xd, yd = lens.distort(xy[:, 0], xy[:, 1], d)
    np.testing.assert_allclose(np.c_[cam.fx * xd + cam.cx, cam.fy * yd + cam.cy], uv[:, 0], atol=1e-9)
    x, y = lens.undistort(xd, yd, d)
    np.testing.assert_allclose(np.c_[x, y], xy, atol=1e-9)
    np.testing.assert_array_equal(lens.distortion_coefficients([0.1]), [0.1, 0, 0, 0, 0])
    with pytest.raises(OrientrackError, match="1 to 5 finite radtan distortion coefficients"):
        lens.distortion_coefficients([0.1] * 6)


@pytest.mark.parametrize("k1", [-0.3, 0.25])
def test_pinhole_for_a_lens_sees_only_what_the_lens_saw(k1):
    """Barrel distortion leaves a wider pinhole view (focal factor below 1), pincushion a narrower one; either way
    the pinhole's whole border maps inside the distorted frame, and a slightly wider view would not."""
    from dataclasses import replace

    from orientrack.panorama import lens

    cam = camera_from_fov(320, 240)
    d = lens.distortion_coefficients([k1, 0.05 if k1 < 0 else 0.0])
    pin = lens.pinhole_for(cam, d)
    assert (pin.fx / cam.fx < 1.0) == (k1 < 0) and pin.fx / cam.fx == pytest.approx(pin.fy / cam.fy)
    border = lens.border_pixels(cam, 256)
    assert lens._inside(cam, lens._source_pixels(cam, d, pin, border))
    wider = replace(pin, fx=pin.fx * 0.99, fy=pin.fy * 0.99)
    assert not lens._inside(cam, lens._source_pixels(cam, d, wider, border))
    with pytest.raises(OrientrackError, match="real lens"):
        lens.pinhole_for(cam, [-1e4])


def test_frames_finer_than_the_panorama_are_low_pass_filtered_before_the_warp(capsys):
    """Frames at 260 px/rad (off-centre principal point) into a 400 x 200 equirect (64 px/rad): bilinear samples
    read one frame pixel in four and alias; blurred first (σ 0.5 (r - 1.3) = 1.39 px) the panorama matches the
    scene (Lanczos-downsampled) far better, with either warp. Where the frames are under 1.8 times as fine nothing
    changes, bit for bit."""
    from PIL import Image

    from orientrack import synth
    from orientrack.panorama import Camera, render_frames_from_equirect

    rec = synth.make_recording(synth.SynthConfig(duration_s=12.0, cam_rate_hz=8.0, seed=2))
    cam = Camera(320, 240, 260.0, 262.0, 171.3, 112.8)
    q = frame_orientations(rec.camera.t_s, rec.truth.t_s, quat.from_matrix(rec.truth.R_world_body), "slerp")
    images = render_frames_from_equirect(rec.scene, q, cam)
    ref = np.asarray(Image.fromarray(rec.scene).resize((400, 200), Image.Resampling.LANCZOS))
    kw = {"projection": "equirect", "extent": "full", "method": "warp", "blend": "feather"}
    scores = {}
    for backend in ("opencv", "numpy"):
        for on in (False, True):
            res = stitch(images, q, cam, size=(400, 200), backend=backend, prefilter=on, **kw)
            assert res.meta["prefilter_sigma_px"] == pytest.approx(1.392 if on else 0.0, abs=1e-3)
            scores[backend, on] = psnr(res.image, ref, res.image.any(axis=-1))
    with capsys.disabled():
        print(" ".join(f"{b} prefilter {on}: {db:.2f} dB" for (b, on), db in scores.items()))
    assert scores["opencv", True] > scores["opencv", False] + 5.0
    assert scores["numpy", True] > scores["numpy", False] + 5.0
    assert abs(scores["opencv", True] - scores["numpy", True]) < 0.5
    import cv2

    from orientrack.panorama.prefilter import blur_frame

    diff = blur_frame(images[3], 1.39, cv2).astype(int) - blur_frame(images[3], 1.39, None)
    assert np.abs(diff).max() <= 1 and abs(diff.mean()) < 0.05  # OpenCV's and SciPy's blur, both rounded
    fine = stitch(images, q, cam, size=(1000, 500), **kw)  # r = 1.63: under 1.8, no blur
    assert fine.meta["prefilter_sigma_px"] == 0.0
    np.testing.assert_array_equal(
        fine.image, stitch(images, q, cam, size=(1000, 500), prefilter=False, **kw).image
    )


def test_frames_read_downscaled_and_thinned_keep_the_full_size_intrinsics_right(tmp_path, capsys):
    """--cam-downscale 2 --cam-every 2 with the full-size frames' --intrinsics (off centre): the intrinsics are
    scaled with the frames, and the panorama (800 x 400, 127 px/rad: about the small frames' density, half the
    full-size ones') matches the scene at least nearly as well as the full-size frames'; the same small frames taken
    with the intrinsics as they are (unscaled) do not."""
    from PIL import Image

    from orientrack import synth
    from orientrack.cli import main
    from orientrack.io import format_trajectory_csv, save_camera_pickle
    from orientrack.panorama import Camera, render_frames_from_equirect

    rec = synth.make_recording(synth.SynthConfig(duration_s=12.0, cam_rate_hz=8.0, seed=2))
    cam = Camera(320, 240, 260.0, 262.0, 171.3, 112.8)
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    images = render_frames_from_equirect(
        rec.scene, frame_orientations(rec.camera.t_s, rec.truth.t_s, q_truth, "slerp"), cam
    )
    traj = tmp_path / "traj.csv"
    traj.write_text(format_trajectory_csv(rec.truth.t_s, q_truth))
    save_camera_pickle(tmp_path / "full.p", images, rec.camera.t_s)
    small = np.asarray(images.reshape(-1, 120, 2, 160, 2, 3).mean(axis=(2, 4)).round(), np.uint8)
    save_camera_pickle(tmp_path / "small.p", small[::2], rec.camera.t_s[::2])
    ref = np.asarray(Image.fromarray(rec.scene).resize((800, 400), Image.BILINEAR))
    argv = ["--trajectory", str(traj), "--projection", "equirect", "--extent", "full", "--size", "800", "400"]
    argv += ["--intrinsics", *(repr(x) for x in (cam.fx, cam.fy, cam.cx, cam.cy))]
    scores = {}
    for name, cam_file, extra in (
        ("full", "full.p", []),
        ("read small", "full.p", ["--cam-downscale", "2", "--cam-every", "2"]),
        ("small, unscaled", "small.p", []),
    ):
        png = tmp_path / f"{name}.png"
        assert main(["panorama", str(tmp_path / cam_file), *argv, *extra, "--out", str(png)]) == 0
        out = capsys.readouterr().out
        assert ("blurred by a Gaussian of 0.37 px" in out) == (name != "read small")  # r = 2.03 at fx 260
        assert ("from 48 frames" in out) == (name != "full")  # 96 frames, every second one
        img = np.asarray(Image.open(png))
        scores[name] = psnr(img, ref, img.any(axis=-1))
    with capsys.disabled():
        print(" ".join(f"{name}: {db:.2f} dB" for name, db in scores.items()))
    assert scores["read small"] > scores["full"] - 1.0
    assert scores["read small"] > scores["small, unscaled"] + 3.0
    bad = ["--cam-every", "0", "--out", str(tmp_path / "x.png")]
    assert main(["panorama", str(tmp_path / "full.p"), *argv, *bad]) == 2
    assert "--cam-every as an integer >= 1" in capsys.readouterr().err
    # The panorama is written as its name says (JPEG here), and a name no format matches is refused first.
    assert main(["panorama", str(tmp_path / "full.p"), *argv, "--out", str(tmp_path / "pano.jpg")]) == 0
    assert Image.open(tmp_path / "pano.jpg").format == "JPEG"
    assert main(["panorama", str(tmp_path / "missing.p"), *argv, "--out", str(tmp_path / "pano.bmp")]) == 2
    assert "ending .png, .jpg" in capsys.readouterr().err


def test_frames_of_a_distorted_lens_stitch_once_resampled_to_a_pinhole(tmp_path, capsys):
    """Frames rendered through a lens with barrel distortion (k1 -0.3) out of the synthetic scene, along its true
    trajectory: with --intrinsics and --distortion the panorama matches the scene as the pinhole frames' does, and
    without --distortion the straight lines bend and it does not."""
    from PIL import Image

    from orientrack import synth
    from orientrack.cli import main
    from orientrack.io import format_trajectory_csv, save_camera_pickle
    from orientrack.panorama import render_frames_from_equirect

    rec = synth.make_recording(
        synth.SynthConfig(duration_s=12.0, cam_rate_hz=4.0, cam_size=(160, 120), seed=2)
    )
    cam = camera_from_fov(160, 120)
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    q = frame_orientations(rec.camera.t_s, rec.truth.t_s, q_truth, "slerp")
    dist = [-0.3, 0.08]
    frames = {
        "pinhole": render_frames_from_equirect(rec.scene, q, cam),
        "lens": render_frames_from_equirect(rec.scene, q, cam, distortion=dist),
    }
    traj = tmp_path / "traj.csv"
    traj.write_text(format_trajectory_csv(rec.truth.t_s, q_truth))
    ref = np.asarray(Image.fromarray(rec.scene).resize((800, 400), Image.BILINEAR))
    intrinsics = [repr(x) for x in (cam.fx, cam.fy, cam.cx, cam.cy)]
    scores = {}
    for name, extra in (
        ("pinhole", []),
        ("lens", ["--distortion", *map(repr, dist)]),
        ("lens as pinhole", []),
    ):
        path = tmp_path / f"{name}.p"
        images = frames["lens" if name.startswith("lens") else "pinhole"]
        save_camera_pickle(path, images, rec.camera.t_s)
        png = tmp_path / f"{name}.png"
        argv = [
            "panorama",
            str(path),
            "--trajectory",
            str(traj),
            "--projection",
            "equirect",
            "--extent",
            "full",
        ]
        argv += ["--size", "800", "400", "--intrinsics", *intrinsics, *extra, "--out", str(png)]
        assert main(argv) == 0, capsys.readouterr().err
        img = np.asarray(Image.open(png))
        scores[name] = psnr(img, ref, img.any(axis=-1))
    # The README's figures: python -m pytest tests/test_panorama.py -k distorted_lens -s
    with capsys.disabled():
        print(" ".join(f"{name}: {db:.2f} dB" for name, db in scores.items()))
    assert scores["lens"] > scores["pinhole"] - 1.0
    assert scores["lens"] > scores["lens as pinhole"] + 3.0
    # The same lens as a ROS camera_info file calibrated at twice the frames' size: scaled, the same panorama.
    big = (2 * cam.fx, 2 * cam.fy, 2 * (cam.cx + 0.5) - 0.5, 2 * (cam.cy + 0.5) - 0.5)
    info = tmp_path / "camera_info.yaml"
    info.write_text(
        "image_width: 320\nimage_height: 240\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        f"  data: [{big[0]!r}, 0, {big[2]!r}, 0, {big[1]!r}, {big[3]!r}, 0, 0, 1]\ndistortion_model: plumb_bob\n"
        f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{dist[0]!r}, {dist[1]!r}, 0, 0, 0]\n"
    )
    argv = ["panorama", str(tmp_path / "lens.p"), "--trajectory", str(traj), "--projection", "equirect"]
    argv += ["--extent", "full", "--size", "800", "400", "--camera-calibration", str(info)]
    assert main([*argv, "--out", str(tmp_path / "info.png")]) == 0, capsys.readouterr().err
    same = np.asarray(Image.open(tmp_path / "info.png")).astype(int)
    assert np.abs(same - np.asarray(Image.open(tmp_path / "lens.png")).astype(int)).max() <= 1
    capsys.readouterr()
    assert main([*argv, "--distortion", "0.1", "--out", str(tmp_path / "both.png")]) == 2
    assert "got both" in capsys.readouterr().err
    # A camera-IMU calibration (Kalibr's camchain) names the mount and the clock too: the camera's stamps from 0,
    # its T_cam_imu the default mount's, its timeshift what puts the frames back on the IMU's clock.
    shift = float(rec.camera.t_s[0]) - 1.0
    path = tmp_path / "own_clock.p"
    save_camera_pickle(path, frames["lens"], rec.camera.t_s - shift)
    T = np.eye(4)
    T[:3, :3] = R_BODY_CAM.T  # R_cam_imu
    rows = "\n".join(f"  - [{', '.join(repr(float(x)) for x in row)}]" for row in T)
    chain = tmp_path / "camchain-imucam.yaml"
    chain.write_text(
        "cam0:\n  camera_model: pinhole\n"
        f"  intrinsics: [{cam.fx!r}, {cam.fy!r}, {cam.cx!r}, {cam.cy!r}]\n"
        f"  distortion_model: radtan\n  distortion_coeffs: [{dist[0]!r}, {dist[1]!r}, 0.0, 0.0]\n"
        f"  resolution: [160, 120]\n  T_cam_imu:\n{rows}\n  timeshift_cam_imu: {shift!r}\n"
    )
    argv = ["panorama", str(path), "--trajectory", str(traj), "--projection", "equirect", "--extent", "full"]
    argv += ["--size", "800", "400", "--camera-calibration", str(chain)]
    assert main([*argv, "--out", str(tmp_path / "chain.png")]) == 0, capsys.readouterr().err
    chained = np.asarray(Image.open(tmp_path / "chain.png")).astype(int)
    assert np.abs(chained - np.asarray(Image.open(tmp_path / "lens.png")).astype(int)).max() <= 1
    capsys.readouterr()
    assert main([*argv, "--camera-axes=+x,-y", "--out", str(tmp_path / "both.png")]) == 2
    assert "--camera-axes or the camera calibration's own" in capsys.readouterr().err


def test_undistort_inverts_a_wide_barrel_lens_to_its_corners():
    """Radial-tangential undistortion out to a 640 x 480 frame's corners at fx 250 (k1 -0.2, k2 0.03, 64 degrees
    off the axis): plain fixed-point iteration settles there on a point that is no solution (it re-distorts 0.29
    off); with the Newton steps after it, distort(undistort(p)) is p, and the warp's projection of each pixel's
    bearing lands on that pixel."""
    from orientrack.panorama import Camera, lens

    d = lens.distortion_coefficients([-0.2, 0.03, 0.001, 0.001], "radtan")
    rng = np.random.default_rng(0)
    xd, yd = rng.uniform(-1.28, 1.28, 500), rng.uniform(-0.96, 0.96, 500)
    x, y = lens.undistort(xd, yd, d)
    back = np.stack(lens.distort(x, y, d))
    np.testing.assert_allclose(back, np.stack([xd, yd]), atol=1e-9)
    cam = Camera(640, 480, 250.0, 250.0, 319.5, 239.5)
    view = lens.lens_view(cam, d, "radtan")
    uv = np.c_[rng.uniform(0, 639, 500), rng.uniform(0, 479, 500)]
    u, v, margin = lens.project_lens(view, *lens.distorted_bearings(cam, d, "radtan", uv).T)
    assert (margin > 0).all()
    np.testing.assert_allclose(np.c_[u, v], uv, atol=2e-3)


def test_a_lens_whose_model_folds_inside_the_frame_is_refused():
    """Coefficients no real lens has, whose model turns back before the frame's edge (radtan k1 -2, fisheye k1 -1):
    the frame's outer pixels see no ray the model gives, so the panorama's lens view refuses them, saying how far
    the frame reaches and how far the model images (the warp would otherwise map rays past the fold into them)."""
    from orientrack.panorama import lens

    cam = camera_from_fov(320, 240)
    for d, model in (([-2.0], "radtan"), ([-1.0], "fisheye")):
        with pytest.raises(
            OrientrackError, match=r"of a real lens.*past the [0-9.]+ the model images before it folds"
        ):
            lens.lens_view(cam, d, model)
    assert lens.lens_view(cam, [-0.3, 0.08], "radtan").theta_max_rad > 0.6  # a real barrel lens is taken


def test_fisheye_model_is_opencvs_and_its_frames_stitch(tmp_path, capsys):
    """The fisheye model is what cv2.fisheye.projectPoints makes of the same coefficients, undistort() inverts it;
    frames rendered through a 100 x 80 degree fisheye stitch with --distortion-model fisheye far better than as a
    pinhole."""
    cv2 = pytest.importorskip("cv2")
    from PIL import Image

    from orientrack import synth
    from orientrack.cli import main
    from orientrack.io import format_trajectory_csv, save_camera_pickle
    from orientrack.panorama import lens

    cam = camera_from_fov(160, 120, math.radians(100), math.radians(80))
    d = lens.distortion_coefficients([0.05, -0.02, 0.004, -0.001], "fisheye")
    xy = np.random.default_rng(0).uniform(-1.0, 1.0, (200, 2))
    uv, _ = cv2.fisheye.projectPoints(
        np.c_[xy, np.ones(len(xy))][:, None], np.zeros(3), np.zeros(3), cam.K, d[:4]
    )
    xd, yd = lens.distort(xy[:, 0], xy[:, 1], d, "fisheye")
    np.testing.assert_allclose(np.c_[cam.fx * xd + cam.cx, cam.fy * yd + cam.cy], uv[:, 0], atol=1e-9)
    np.testing.assert_allclose(np.stack(lens.undistort(xd, yd, d, model="fisheye"), axis=1), xy, atol=1e-9)

    rec = synth.make_recording(
        synth.SynthConfig(duration_s=12.0, cam_rate_hz=4.0, cam_size=(160, 120), seed=2)
    )
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    q = frame_orientations(rec.camera.t_s, rec.truth.t_s, q_truth, "slerp")
    frames = render_frames_from_equirect(rec.scene, q, cam, distortion=d, distortion_model="fisheye")
    path, traj = tmp_path / "fisheye.p", tmp_path / "traj.csv"
    save_camera_pickle(path, frames, rec.camera.t_s)
    traj.write_text(format_trajectory_csv(rec.truth.t_s, q_truth))
    ref = np.asarray(Image.fromarray(rec.scene).resize((400, 200), Image.BILINEAR))
    argv = ["panorama", str(path), "--trajectory", str(traj), "--projection", "equirect", "--extent", "full"]
    argv += ["--size", "400", "200", "--intrinsics", *(repr(x) for x in (cam.fx, cam.fy, cam.cx, cam.cy))]
    scores = []
    for extra in (["--distortion", *map(repr, d[:4].tolist()), "--distortion-model", "fisheye"], []):
        png = tmp_path / f"{len(extra)}.png"
        assert main([*argv, *extra, "--out", str(png)]) == 0, capsys.readouterr().err
        img = np.asarray(Image.open(png))
        scores.append(psnr(img, ref, img.any(axis=-1)))
    print(f"fisheye frames: {scores[0]:.2f} dB with the model, {scores[1]:.2f} dB as a pinhole")
    assert scores[0] > 28.0 and scores[0] > scores[1] + 5.0


def test_a_wide_fisheye_is_stitched_through_its_lens(capsys):
    """A fisheye of 166 x 125 degrees (fx 55 px, 160 x 120; its corners see 104 degrees off the axis): resampled to
    the pinhole of its own size it must shrink fx to 32 px and still loses all past 90 degrees; the panorama
    samples the frames as they are through the lens (lens.lens_view, project_lens) and covers more of the sphere
    (measured 0.716 against 0.685 of it), better where both see (31.4 against 29.0 dB against the scene), with
    every blend and method, either warp backend (which agree) and gain compensation."""
    from PIL import Image

    from orientrack import pipeline, synth
    from orientrack.data import CameraFrames, Trajectory
    from orientrack.panorama import Camera, lens, undistort_frames

    rec = synth.make_recording(
        synth.SynthConfig(duration_s=12.0, cam_rate_hz=4.0, cam_size=(160, 120), seed=2)
    )
    cam = Camera(160, 120, 55.0, 55.0, 79.5, 59.5)
    d = lens.distortion_coefficients([0.02, -0.01], "fisheye")
    q_truth = quat.from_matrix(rec.truth.R_world_body)
    t_cam = rec.camera.t_s[::6]  # 8 frames: their views do not yet cover the sphere
    q = frame_orientations(t_cam, rec.truth.t_s, q_truth, "slerp")
    frames = render_frames_from_equirect(rec.scene, q, cam, distortion=d, distortion_model="fisheye")
    ref = np.asarray(Image.fromarray(rec.scene).resize((400, 200), Image.BILINEAR))
    kw = {"projection": "equirect", "extent": "full", "size": (400, 200)}
    config = pipeline.TrackConfig(
        intrinsics=(cam.fx, cam.fy, cam.cx, cam.cy),
        distortion=tuple(d[:4]),
        distortion_model="fisheye",
        projection="equirect",
        time_rule="slerp",
    )
    traj = Trajectory(rec.truth.t_s, q_truth, "truth")
    direct = pipeline.build_panorama(
        CameraFrames(t_cam, frames), traj, config, extent="full", size=(400, 200)
    )
    pin_frames, pin = undistort_frames(frames, cam, d, "fisheye")
    inner = stitch(pin_frames, q, pin, method="warp", blend="feather", **kw)
    both = direct.coverage & inner.coverage
    cover = {"through the lens": direct.coverage.mean(), "own-size pinhole": inner.coverage.mean()}
    db = {
        "through the lens": psnr(direct.image, ref, direct.coverage),
        "own-size pinhole": psnr(inner.image, ref, inner.coverage),
    }
    shared = psnr(direct.image, ref, both), psnr(inner.image, ref, both)
    with capsys.disabled():
        print(
            " ".join(f"{k}: coverage {cover[k]:.3f}, {db[k]:.2f} dB;" for k in cover)
            + f" where both see {shared[0]:.2f} / {shared[1]:.2f} dB; own-size pinhole fx {pin.fx:.1f}"
        )
    assert pin.fx < 0.6 * cam.fx and cover["through the lens"] > cover["own-size pinhole"] + 0.02
    assert db["through the lens"] > 30.0 and shared[0] > shared[1] + 1.5
    view = lens.lens_view(cam, d, "fisheye")
    assert math.degrees(view.theta_max_rad) > 104.0  # past the corners' 104 degrees
    with_opencv = {"feather": direct}
    for method, blend, extra in (
        ("warp", "feather", {"backend": "numpy"}),
        ("warp", "average", {"gain_compensation": True}),
        ("warp", "overwrite", {}),
        ("warp", "median", {}),
        ("warp", "multiband", {}),
        ("warp", "multiband", {"backend": "numpy"}),
        ("splat", "feather", {}),
    ):
        res = stitch(frames, q, cam, method=method, blend=blend, lens=view, **kw, **extra)
        score = psnr(res.image, ref, res.coverage)
        # A forward splat leaves holes; overwrite, and multiband's detail, take one frame where feather averages all.
        slack = 6.0 if method == "splat" else 2.5 if blend in ("overwrite", "multiband") else 1.5
        assert score > db["through the lens"] - slack, (method, blend, score)
        if method == "warp":  # a forward splat leaves holes where the frames are coarser than the panorama
            assert res.coverage.mean() > cover["own-size pinhole"] + 0.015, (method, blend)
        if extra.get("backend") == "numpy":  # the backends agree (OpenCV's feather: direct)
            other = with_opencv[blend]
            on = res.coverage & other.coverage
            assert on.sum() > 0.99 * other.coverage.sum()
            assert np.abs(res.image[on].astype(float) - other.image[on]).mean() < 0.5, blend
        elif method == "warp":
            with_opencv[blend] = res
    with pytest.raises(OrientrackError, match="expected the lens of this camera"):
        stitch(frames, q, pin, lens=view, **kw)


def test_undistort_frames_without_opencv_gives_opencvs_frames(monkeypatch):
    """The NumPy resampling of the lens's frames matches cv2.remap's to a grey level or two (OpenCV quantises the
    sample positions to 1/32 pixel)."""
    pytest.importorskip("cv2")
    from orientrack.panorama import lens, warp

    cam = camera_from_fov(160, 120)
    rng = np.random.default_rng(1)
    images = gaussian_filter(rng.uniform(0, 255, (2, 120, 160, 3)), (0, 1.5, 1.5, 0)).astype(np.uint8)
    with_cv2, pin = lens.undistort_frames(images, cam, [-0.2, 0.03])
    monkeypatch.setattr(warp, "load_cv2", lambda backend: None)  # as lens.frame_undistorter loads it
    without, pin2 = lens.undistort_frames(images, cam, [-0.2, 0.03])
    assert pin2 == pin
    diff = np.abs(with_cv2.astype(int) - without.astype(int))
    assert diff.max() <= 3 and diff.mean() < 0.5
    with pytest.raises(OrientrackError, match="to match the camera"):
        lens.undistort_frames(images[:, :100], cam, [-0.2])
