"""The panorama benchmark on real data (a real 360° photo, a real VICON trajectory), in quick mode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import require_data

from orientrack import quat, so3
from orientrack.panorama.bench import align_yaw, run_pano_bench, side_by_side


def test_align_yaw_removes_a_constant_heading():
    rng = np.random.default_rng(0)
    q = quat.normalize(rng.normal(size=(50, 4)))
    off = quat.from_matrix(so3.rot_z(0.7))
    q_est = quat.multiply(off, q)
    q_al, psi = align_yaw(q_est, q)
    assert psi == pytest.approx(-0.7, abs=1e-9)
    assert np.max(quat.angle_between(q_al, q)) < 1e-9


def test_detail_crops_take_one_window_of_each():
    from orientrack.panorama.bench import detail_crops

    a = np.zeros((100, 200, 3), np.uint8)
    a[40:60, 150:170] = 200  # the covered part: the window is centred on it
    b = np.full_like(a, 7)
    out = detail_crops([("", a), ("", b)], crop=(40, 30))  # no labels drawn
    assert out.shape == (30, 80, 3)
    # The median covered pixel is (49, 159): the window a[34:64, 139:179], and the same window of b.
    np.testing.assert_array_equal(out[:, :40], a[34:64, 139:179])
    np.testing.assert_array_equal(out[:, 40:], 7)


def test_side_by_side_layout():
    a = np.zeros((10, 20, 3), np.uint8)
    out = side_by_side([("a", a), ("b", a), ("c", a)], width=40)
    assert out.shape == (20 + 4 + 20, 80, 3)
    out = side_by_side([("a", a), ("b", a), ("c", a), ("d", a)], width=40, per_row=3)
    assert out.shape == (20 + 4 + 20, 120, 3)
    assert out[24:, 40:].max() == 0 and out[:20, :, 0].max() > 0  # the second row padded; labels drawn


def test_pano_bench_quick_on_real_data(tmp_path):
    data = require_data("images/equirect/huginsample_rhein3_rodenkirchen.jpg").parents[2]
    require_data("ece276a/trainset/vicon/viconRot1.p")
    require_data("ece276a/trainset/imu/imuRaw1.p")
    res = run_pano_bench(
        data, tmp_path, quick=True, max_frames=40, scene_size=(1024, 512), sizes=[(512, 256)]
    )
    rows = {(r["source"], r["method"]): r for r in res.rows}
    methods = ("splat+overwrite", "warp+feather", "warp+multiband")
    assert set(rows) == {(s, m) for s in ("vicon", "gyro") for m in methods}, res.notes
    v_warp, v_splat = rows[("vicon", "warp+feather")], rows[("vicon", "splat+overwrite")]
    # Ground-truth orientations: the warp reproduces the photo far better than the splat, and both beat gyro.
    assert v_warp["psnr_db"] > v_splat["psnr_db"] + 2.0
    assert v_warp["psnr_db"] > rows[("gyro", "warp+feather")]["psnr_db"] + 3.0
    assert v_warp["seam_error"] < rows[("gyro", "warp+feather")]["seam_error"]
    assert v_warp["orient_rms_deg"] < 1e-6 and rows[("gyro", "warp+feather")]["orient_rms_deg"] > 1.0
    assert 0.2 < v_warp["coverage"] < 0.9 and math.isfinite(v_warp["ssim"])
    # The multiband rows: the seam error is the frames' (measured once per method), the gyro's degrees of error
    # blur the feathered panorama's detail and not the multiband one's.
    for source in ("vicon", "gyro"):
        assert rows[(source, "warp+multiband")]["seam_error"] == rows[(source, "warp+feather")]["seam_error"]
    g_fe, g_mb = rows[("gyro", "warp+feather")], rows[("gyro", "warp+multiband")]
    assert g_mb["detail"] > 1.15 * g_fe["detail"], (g_fe["detail"], g_mb["detail"])
    assert rows[("vicon", "warp+multiband")]["psnr_db"] > v_warp["psnr_db"] - 1.5
    names = sorted(p.name for p in res.files)
    assert names == [
        "pano_bench.csv",
        "pano_bench.md",
        "pano_bench_set1_512x256.png",
        "pano_bench_set1_512x256_detail.png",
    ]
    assert (tmp_path / "pano_bench.csv").read_text().startswith("set,source,size,method,psnr_db")
    assert "| vicon | 512x256 | warp+feather |" in (tmp_path / "pano_bench.md").read_text()


def test_pano_bench_gn_learned_source_on_real_data():
    # The README's GN column: GN on a leave-one-out learned calibration (no set-1 VICON in its fit), orientations
    # within a degree or so of VICON on set 1 (the README: 0.88 deg RMS), its panorama between VICON's and gyro's.
    from orientrack.panorama.bench import default_sources

    data = require_data("images/equirect/huginsample_rhein3_rodenkirchen.jpg").parents[2]
    require_data("ece276a/trainset/vicon/viconRot1.p")
    every = default_sources()
    res = run_pano_bench(
        data,
        None,
        quick=True,
        sources={k: every[k] for k in ("vicon", "gyro", "gn_learned")},
        max_frames=40,
        scene_size=(1024, 512),
        sizes=[(512, 256)],
    )
    rows = {(r["source"], r["method"]): r for r in res.rows}
    gn, vicon, gyro = (rows[(s, "warp+feather")] for s in ("gn_learned", "vicon", "gyro"))
    assert 0.2 < gn["orient_rms_deg"] < 1.5, gn
    assert gyro["psnr_db"] < gn["psnr_db"] < vicon["psnr_db"]
