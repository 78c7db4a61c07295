"""Panorama benchmark with a known answer (the library behind ``orientrack pano-bench``).

A real 360° photo is the scene. Camera frames (320 x 240, 60° x 45°, 20 Hz) are rendered out of it along a
real rotation trajectory (VICON of ECE276A train sets 1, 2, 8, 9), then stitched back with orientations from
several pluggable *orientation sources* (VICON itself, gyro integration, PGD, GN, ...), each with the original
splat and with warp + feather. The IMU-based orientations are aligned to VICON by the best constant yaw first
(heading is unobservable). Each panorama is scored against the photo over the region the frames cover (the
union of their footprints, i.e. the warp's coverage, the same for both methods, so the splat's missed pixels
count as errors; ``psnr_own_db`` scores each over its own coverage): PSNR, SSIM, coverage, holes inside the
covered region (:func:`orientrack.panorama.quality.hole_mask`), and the seam error (grey-level disagreement
of overlapping frames before blending).
"""

from __future__ import annotations

import csv
import io as _io
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from orientrack import quat, so3
from orientrack.errors import OrientrackError
from orientrack.panorama.camera import camera_from_fov
from orientrack.panorama.quality import score_panorama
from orientrack.panorama.render import render_frames_from_equirect
from orientrack.panorama.stitch import stitch
from orientrack.panorama.timing import frame_orientations

Array = NDArray[np.float64]
Progress = Callable[[str, int, int], None]

DEFAULT_PHOTO = "huginsample_rhein3_rodenkirchen.jpg"
DEFAULT_SETS = (1,)
"""Set 1 (the longest, with views of both poles) keeps the default run to a few minutes; the script
``benchmarks/panorama_quality.py`` runs sets 1, 2, 8 and 9."""
ALL_SETS = (1, 2, 8, 9)
DEFAULT_SIZES = ((2048, 1024), (4096, 2048))
METHODS = (("warp", "feather"), ("warp", "multiband"), ("splat", "overwrite"))  # warp first: its coverage is
# the scored region
COLUMNS = (
    "set",
    "source",
    "size",
    "method",
    "psnr_db",
    "ssim",
    "detail",
    "psnr_own_db",
    "coverage",
    "holes_px",
    "seam_error",
    "orient_rms_deg",
    "frames",
    "seconds",
)


@dataclass(frozen=True)
class SourceContext:
    """What an orientation source gets: the recording, the frame times and the VICON orientations there.

    Attributes:
        set_number: ECE276A train set.
        data_dir: the data directory.
        cam_t_s: (K,) frame times on the VICON clock, s.
        q_truth: (K, 4) VICON q_world_body at the frame times.
        cache: shared between sources of one set (e.g. the calibrated IMU).
    """

    set_number: int
    data_dir: Path
    cam_t_s: Array
    q_truth: Array
    cache: dict = field(default_factory=dict)


OrientationSource = Callable[[SourceContext], Array]
"""A source returns (K, 4) q_world_body at ``ctx.cam_t_s``."""


def _ece_paths(data_dir: Path, n: int) -> tuple[Path, Path]:
    root = Path(data_dir) / "ece276a" / "trainset"
    return root / "imu" / f"imuRaw{n}.p", root / "vicon" / f"viconRot{n}.p"


def _imu(ctx: SourceContext):  # noqa: ANN202 - ImuSamples
    """Datasheet-calibrated IMU samples of the set (cached)."""
    if "imu" not in ctx.cache:
        from orientrack import calibration, io

        raw = io.load_imu(_ece_paths(ctx.data_dir, ctx.set_number)[0])
        ctx.cache["raw"] = raw
        ctx.cache["imu"] = calibration.apply_calibration(raw, calibration.calibrate_datasheet(raw))
    return ctx.cache["imu"]


def _solver_source(solver: str) -> OrientationSource:
    def source(ctx: SourceContext) -> Array:
        from orientrack import trajectory

        imu = _imu(ctx)
        res = trajectory.solve(imu, solver=solver)
        return frame_orientations(ctx.cam_t_s, imu.t_s, res.q_world_body, rule="slerp")

    return source


def _gn_learned(ctx: SourceContext) -> Array:
    """GN on a leave-one-out learned calibration (fitted on the other train sets) with gyro dropouts masked."""
    from orientrack import calibration, calibration_fit, dropouts, io, trajectory

    train = [n for n in range(1, 10) if n != ctx.set_number]
    recs: list = []
    drops: list = []
    for n in train:
        imu_p, vic_p = _ece_paths(ctx.data_dir, n)
        if not (imu_p.exists() and vic_p.exists()):
            continue
        raw_n = io.load_imu(imu_p)
        recs.append((raw_n, io.load_vicon(vic_p)))
        drops.append(list(dropouts.detect_gyro_dropouts(raw_n)))
    learned = calibration_fit.fit_calibration(recs, drops)
    raw = io.load_imu(_ece_paths(ctx.data_dir, ctx.set_number)[0])
    imu = calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
    intervals = list(dropouts.detect_gyro_dropouts(raw))
    mask = dropouts.dropout_mask(len(imu.t_s), intervals) if intervals else None
    # As ``track --calibration`` runs it: the solver preset for a learned calibration.
    from orientrack.presets import preset_options

    options = preset_options(trajectory.SolverOptions(), "learned")
    res = trajectory.solve(imu, solver="gn", options=options, dropout_mask=mask)
    # The learned clock offset is VICON minus IMU: a frame at VICON time t is at IMU time t - offset.
    q = frame_orientations(
        ctx.cam_t_s, imu.t_s, res.q_world_body, "slerp", offset_s=-float(learned.clock_offset_s)
    )
    # Estimate the VICON body (the camera rig) from the IMU body: R_world_vicon = R_world_imu @ R_body_vicon.
    return quat.multiply(q, quat.from_matrix(np.asarray(learned.R_body_vicon, dtype=float)))


def default_sources() -> dict[str, OrientationSource]:
    """vicon (ground truth), gyro, pgd, gn (datasheet calibration) and gn_learned (LOO learned calibration)."""
    return {
        "vicon": lambda ctx: ctx.q_truth,
        "gyro": _solver_source("gyro"),
        "pgd": _solver_source("pgd"),
        "gn": _solver_source("gn"),
        "gn_learned": _gn_learned,
    }


def align_yaw(q_est: Array, q_truth: Array) -> tuple[Array, float]:
    """Rotate an estimate about world z by the constant yaw that best matches the truth.

    Closed form of argmin_ψ Σ ||Rz(ψ) R_est - R_true||_F²: ψ = atan2(M01 - M10, M00 + M11), M = Σ R_est R_trueᵀ.

    Args:
        q_est, q_truth: (K, 4) wxyz q_world_body.
    Returns:
        ((K, 4) aligned estimate, ψ in rad).
    """
    R_est, R_true = quat.to_matrix(q_est), quat.to_matrix(q_truth)
    M = np.einsum("nij,nkj->ik", R_est, R_true)
    psi = float(np.arctan2(M[0, 1] - M[1, 0], M[0, 0] + M[1, 1]))
    return quat.multiply(quat.from_matrix(so3.rot_z(psi)), q_est), psi


@dataclass
class PanoBenchResult:
    """Rows of the benchmark table (see :data:`COLUMNS`), plus notes and the files written."""

    rows: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)

    def to_csv(self) -> str:
        buf = _io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(COLUMNS), extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in self.rows:
            w.writerow({k: _fmt(r.get(k)) for k in COLUMNS})
        return buf.getvalue()

    def to_markdown(self) -> str:
        lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
        for r in self.rows:
            lines.append("| " + " | ".join(_fmt(r.get(k)) for k in COLUMNS) + " |")
        lines += [f"\n- {n}" for n in self.notes] if self.notes else []
        return "\n".join(lines)


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.3f}" if abs(v) < 10 else f"{v:.2f}"
    return "" if v is None else str(v)


def _load_photo(path: Path) -> NDArray[np.uint8]:
    from PIL import Image

    if not path.exists():
        raise OrientrackError(f"expected the equirect photo at {path}, got no such file")
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _resize(img: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    from PIL import Image

    if img.shape[1::-1] == tuple(size):
        return img
    return np.asarray(Image.fromarray(img).resize((int(size[0]), int(size[1])), Image.Resampling.LANCZOS))


def _truth(data_dir: Path, n: int) -> tuple[Array, Array]:
    from orientrack import io

    gt = io.load_vicon(_ece_paths(data_dir, n)[1])
    ok = np.all(np.isfinite(gt.R_world_body), axis=(1, 2))
    return np.asarray(gt.t_s)[ok], quat.from_matrix(so3.project_to_so3(gt.R_world_body[ok]))


def run_pano_bench(
    data_dir: Path,
    out_dir: Path | None = None,
    *,
    quick: bool = False,
    sets: Sequence[int] | None = None,
    sizes: Sequence[tuple[int, int]] | None = None,
    sources: dict[str, OrientationSource] | None = None,
    photo: str = DEFAULT_PHOTO,
    rate_hz: float | None = None,
    max_frames: int | None = None,
    scene_size: tuple[int, int] = (2048, 1024),
    seam_max_width: int = 2048,
    progress: Progress | None = None,
) -> PanoBenchResult:
    """Run the panorama benchmark.

    Args:
        data_dir: the shared data directory (``ece276a/`` and ``images/equirect/`` inside).
        out_dir: where to write pano_bench.md, pano_bench.csv and one side-by-side PNG per set and size
            (None: write nothing).
        quick: a smoke-test configuration: set 1, a 512 x 256 panorama, 2 Hz frames (at most 60), sources
            vicon and gyro.
        sets: ECE276A train sets whose VICON trajectory drives the camera (default set 1; the camera sets
            are 1, 2, 8, 9).
        sizes: panorama sizes (default 2048 x 1024 and 4096 x 2048).
        sources: orientation sources by name (default: vicon, gyro, pgd, gn_learned of
            :func:`default_sources`); a source that fails (e.g. a module not installed) is reported in the notes
            and skipped.
        photo: file name under ``images/equirect/``.
        rate_hz: frame rate (default 20 Hz; quick: 2 Hz).
        max_frames: cap on the number of frames per set.
        scene_size: the photo is resized (Lanczos) to this before rendering the frames; 2048 x 1024 is
            326 px/rad, just above the camera's 277 px/rad, so it acts as the camera's anti-aliasing
            (pixels integrate light): frames point-sampled from a much finer scene would alias.
        seam_max_width: the seam error is measured on panoramas at most this wide (it is a property of the
            orientations and the method, nearly independent of the size); larger sizes reuse the value
            measured at the largest size below it, or measure it when there is none.
        progress: optional callable(stage, done, total).
    Returns:
        PanoBenchResult.
    """
    data_dir = Path(data_dir)
    sets = tuple(sets) if sets is not None else ((1,) if quick else DEFAULT_SETS)
    sizes = tuple(sizes) if sizes is not None else (((512, 256),) if quick else DEFAULT_SIZES)
    rate_hz = rate_hz if rate_hz is not None else (2.0 if quick else 20.0)
    max_frames = max_frames if max_frames is not None else (60 if quick else None)
    if sources is None:
        all_sources = default_sources()
        names = ("vicon", "gyro") if quick else ("vicon", "gyro", "pgd", "gn_learned")
        sources = {k: all_sources[k] for k in names}
    cam = camera_from_fov(320, 240, math.radians(60.0), math.radians(45.0))
    src_photo = _load_photo(data_dir / "images" / "equirect" / photo)
    scene = _resize(src_photo, scene_size)
    refs = {size: _resize(src_photo, size) for size in sizes}
    result = PanoBenchResult()
    result.notes.append(
        f"scene: {photo} resized to {scene_size[0]}x{scene_size[1]}; frames 320x240, 60x45 deg, {rate_hz:g} Hz; "
        "reference: the photo resized (Lanczos) to the panorama size; psnr_db and ssim over the union of the "
        "frames' footprints (warp coverage; splat's missed pixels count), psnr_own_db over each one's coverage"
    )
    result.notes.append("IMU-based sources are aligned to VICON by the best constant yaw before stitching")
    total = len(sets) * len(sources)
    step = 0
    panels: dict[tuple[int, tuple[int, int]], list[tuple[str, NDArray[np.uint8]]]] = {}
    for n in sets:
        t_gt, q_gt = _truth(data_dir, n)
        cam_t = np.arange(t_gt[0], t_gt[-1], 1.0 / rate_hz)
        if max_frames is not None and len(cam_t) > max_frames:
            cam_t = cam_t[np.linspace(0, len(cam_t) - 1, max_frames).round().astype(int)]
        q_truth = frame_orientations(cam_t, t_gt, q_gt, rule="slerp")
        frames = render_frames_from_equirect(scene, q_truth, cam)
        ctx = SourceContext(n, data_dir, cam_t, q_truth)
        for name, source in sources.items():
            if progress is not None:
                progress("pano-bench", step, total)
            step += 1
            try:
                t0 = time.perf_counter()
                q_est = np.asarray(source(ctx), dtype=float)
                src_seconds = time.perf_counter() - t0
            except Exception as exc:  # noqa: BLE001 - a missing or failing source is reported, not fatal
                result.notes.append(f"set {n}: source {name} skipped: {type(exc).__name__}: {exc}")
                continue
            if name != "vicon":
                q_est, psi = align_yaw(q_est, q_truth)
            err = quat.angle_between(q_est, q_truth)
            orient_rms = float(np.degrees(np.sqrt(np.mean(err**2))))
            seams: dict[str, float | None] = {}
            for size in sorted(sizes):
                region = None
                measured: set[str] = set()
                for method, blend in METHODS:
                    # The seam error is the frames' disagreement before blending: once per method and size.
                    measure = method not in measured and (size[0] <= seam_max_width or method not in seams)
                    res = stitch(
                        frames,
                        q_est,
                        cam,
                        projection="equirect",
                        method=method,
                        blend=blend,
                        extent="full",
                        size=size,
                        seam_stats=measure,
                    )
                    if measure:
                        seams[method] = res.seam_error
                        measured.add(method)
                    if region is None:
                        region = res.coverage  # the union of the frames' footprints (warp has no holes)
                    s = score_panorama(res.image, res.coverage, refs[size], region=region)
                    result.rows.append(
                        {
                            "set": n,
                            "source": name,
                            "size": f"{size[0]}x{size[1]}",
                            "method": f"{method}+{blend}",
                            **s,
                            "seam_error": seams[method],
                            "orient_rms_deg": orient_rms,
                            "frames": len(cam_t),
                            "seconds": res.seconds,
                            "source_seconds": src_seconds,
                        }
                    )
                    panels.setdefault((n, size), []).append((f"{name} {method}+{blend}", res.image))
    if progress is not None:
        progress("pano-bench", total, total)
    if out_dir is not None:
        result.files = write_pano_bench(result, panels, Path(out_dir))
    return result


def write_pano_bench(
    result: PanoBenchResult,
    panels: dict[tuple[int, tuple[int, int]], list[tuple[str, NDArray]]],
    out_dir: Path,
) -> list[Path]:
    """Write pano_bench.md, pano_bench.csv and pano_bench_set{n}_{W}x{H}.png (panoramas side by side: a row per
    source, its methods in the order of :data:`METHODS`)."""
    from orientrack.io import atomic_save_png, atomic_write_text

    out_dir.mkdir(parents=True, exist_ok=True)
    files = [
        atomic_write_text(out_dir / "pano_bench.md", result.to_markdown() + "\n"),
        atomic_write_text(out_dir / "pano_bench.csv", result.to_csv()),
    ]
    for (n, size), items in panels.items():
        name = f"pano_bench_set{n}_{size[0]}x{size[1]}"
        files.append(atomic_save_png(out_dir / f"{name}.png", side_by_side(items, per_row=len(METHODS))))
        files.append(
            atomic_save_png(out_dir / f"{name}_detail.png", detail_crops(items, per_row=len(METHODS)))
        )
    return [Path(f) for f in files]


def detail_crops(
    items: list[tuple[str, NDArray[np.uint8]]], crop: tuple[int, int] = (480, 270), per_row: int = 2
) -> NDArray[np.uint8]:
    """The same window of every panorama at its own resolution, side by side (:func:`side_by_side`), where a
    person can see blur and seams: centred on the median covered pixel of the first (non-black) one.

    Args:
        items: (label, (H, W, 3) uint8 panorama) of one size.
        crop: (width, height) of the window, panorama pixels (clipped to the panorama).
        per_row: windows to a row.
    Returns:
        The grid, uint8.
    """
    first = items[0][1]
    rows, cols = np.nonzero(first.any(axis=2))
    h, w = first.shape[:2]
    cw, ch = min(crop[0], w), min(crop[1], h)
    r_mid, c_mid = (int(np.median(rows)), int(np.median(cols))) if len(rows) else (h // 2, w // 2)
    r0 = min(max(0, r_mid - ch // 2), h - ch)
    c0 = min(max(0, c_mid - cw // 2), w - cw)
    return side_by_side([(label, img[r0 : r0 + ch, c0 : c0 + cw]) for label, img in items], cw, per_row)


def side_by_side(
    items: list[tuple[str, NDArray[np.uint8]]], width: int = 1024, per_row: int = 2
) -> NDArray[np.uint8]:
    """Panoramas in a grid, ``per_row`` to a row (one source's methods), each resized to ``width`` and labelled."""
    from PIL import Image, ImageDraw

    tiles = []
    for label, img in items:
        h = round(img.shape[0] * width / img.shape[1])
        im = Image.fromarray(img).resize((width, h), Image.Resampling.BOX)
        ImageDraw.Draw(im).text((8, 8), label, fill=(255, 255, 0))
        tiles.append(np.asarray(im))
    h = tiles[0].shape[0]
    tiles += [np.zeros_like(tiles[0])] * (-len(tiles) % per_row)
    rows = [np.concatenate(tiles[i : i + per_row], axis=1) for i in range(0, len(tiles), per_row)]
    sep = np.full((4, per_row * width, 3), 255, np.uint8)
    out = [rows[0]]
    for r in rows[1:]:
        out += [sep, r[:h]]
    return np.concatenate(out, axis=0)
