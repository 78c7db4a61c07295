"""The ``orientrack`` command line: argument parsing and printing only; the work is in :mod:`orientrack.pipeline`.

Bad input ends in one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orientrack import __version__
from orientrack.errors import OrientrackError

EXIT_BAD_INPUT = 2


class ProgressBar:
    """A one-line text progress bar on stderr, drawn only when stderr is a terminal (or when forced)."""

    def __init__(self, enabled: bool | None = None, width: int = 30) -> None:
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.width = width
        self._stage = ""
        self._last = 0.0
        self._start = time.perf_counter()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if stage != self._stage:
            if self._stage:
                sys.stderr.write("\n")
            self._stage, self._start = stage, now
        elif now - self._last < 0.1 and done < total:
            return
        self._last = now
        frac = 0.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        sys.stderr.write(f"\r{stage:<14} [{bar}] {done}/{total} {now - self._start:6.1f}s")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self._stage:
            sys.stderr.write("\n")
            sys.stderr.flush()
        self._stage = ""


def _fov(values: Sequence[float]) -> tuple[float, float]:
    fx, fy = float(values[0]), float(values[1])
    if not (0 < fx < 180 and 0 < fy < 180):
        raise OrientrackError(f"expected --fov-deg W H in (0, 180) degrees, got {fx} {fy}")
    return fx, fy


def _time_offset(value: str) -> float | str:
    """--time-offset-s: seconds, or "auto"."""
    if value.strip().lower() == "auto":
        return "auto"
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds or auto, got {value!r}") from None


def _camera_model(args: argparse.Namespace) -> dict[str, Any]:
    """The TrackConfig fields of the camera options (checked): field of view or intrinsics, distortion, mount and
    time offset, from the flags or from a camera calibration file (whose mount and time shift, Kalibr's, a flag may
    not contradict)."""
    from orientrack import io
    from orientrack.panorama import distortion_coefficients

    axes, offset = args.camera_axes, args.time_offset_s
    fields: dict[str, Any] = {"fov_deg": _fov(args.fov_deg or (60.0, 45.0)), "camera_rotation": None}
    if args.fov_deg is not None and (args.intrinsics is not None or args.camera_calibration is not None):
        given = "--intrinsics" if args.intrinsics is not None else "--camera-calibration"
        raise OrientrackError(f"expected --fov-deg or {given} (the camera's own focal lengths), got both")
    if args.camera_calibration is not None:
        if args.intrinsics is not None or args.distortion is not None or args.distortion_model is not None:
            raise OrientrackError("expected --camera-calibration or --intrinsics/--distortion, got both")
        cal = io.load_camera_calibration(args.camera_calibration)
        for flag, mine, theirs in (
            ("--camera-axes", axes, cal.R_imu_cam),
            ("--time-offset-s", offset, cal.time_offset_s),
        ):
            if mine is not None and theirs is not None:
                raise OrientrackError(
                    f"expected {flag} or the camera calibration's own ({cal.source}), got both"
                )
        if cal.R_imu_cam is not None:
            fields["camera_rotation"] = tuple(tuple(row) for row in cal.R_imu_cam.tolist())
        offset = cal.time_offset_s if offset is None else offset
        dist = tuple(cal.distortion.tolist()) if any(cal.distortion.tolist()) else None
        fields.update(intrinsics=cal.intrinsics, intrinsics_size=cal.size, distortion=dist)
        fields["distortion_model"] = cal.distortion_model
    else:
        if args.distortion_model is not None and args.distortion is None:
            raise OrientrackError(
                f"expected --distortion K1 ... with --distortion-model {args.distortion_model} (the model's "
                "coefficients), got none"
            )
        model = args.distortion_model or "radtan"
        fields["intrinsics"] = None if args.intrinsics is None else tuple(args.intrinsics)
        fields["distortion"] = (
            None
            if args.distortion is None
            else tuple(distortion_coefficients(args.distortion, model).tolist())
        )
        fields["distortion_model"] = model
    for flag, n in (("--cam-downscale", args.cam_downscale), ("--cam-every", args.cam_every)):
        if n < 1:
            raise OrientrackError(f"expected {flag} as an integer >= 1, got {n}")
    fields.update(cam_rate_hz=args.cam_rate_hz, cam_downscale=args.cam_downscale, cam_every=args.cam_every)
    fields["camera_axes"] = _camera_axes("+x,-y" if axes is None else axes)
    fields["time_offset_auto"] = offset == "auto"
    fields["time_offset_s"] = 0.0 if offset in (None, "auto") else float(offset)
    if not math.isfinite(fields["time_offset_s"]):
        raise OrientrackError(f"expected --time-offset-s a finite number of seconds or auto, got {offset}")
    return fields


def _camera_axes(value: str) -> tuple[str, str]:
    from orientrack.panorama import camera_mount

    parts = [v.strip() for v in str(value).split(",")]
    if len(parts) != 2:
        raise OrientrackError(f"expected --camera-axes FORWARD,RIGHT (e.g. +x,-y), got {value!r}")
    camera_mount(parts[0], parts[1])  # refuses unknown or parallel axes before any work
    return parts[0], parts[1]


def _add_panorama_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--time-rule",
        choices=("past", "slerp"),
        default="past",
        help="a frame's orientation: the closest IMU sample in the past (the original rule), or the slerp around it",
    )
    p.add_argument(
        "--time-offset-s",
        type=_time_offset,
        default=None,
        metavar="S|auto",
        help="added to the camera's times to put them on the IMU's clock (IMU clock minus camera clock), s "
        "(default 0); auto: estimated from the frames' rotation against the IMU's (extra: refine)",
    )
    p.add_argument(
        "--fov-deg",
        nargs=2,
        type=float,
        default=None,
        metavar=("W", "H"),
        help="a pinhole's field of view, degrees (default 60 45); not with --intrinsics or --camera-calibration",
    )
    p.add_argument(
        "--intrinsics",
        nargs=4,
        type=float,
        default=None,
        metavar=("FX", "FY", "CX", "CY"),
        help="the camera's calibrated intrinsics in pixels (OpenCV's camera matrix; replaces --fov-deg)",
    )
    p.add_argument(
        "--camera-calibration",
        type=Path,
        default=None,
        metavar="FILE",
        help="the camera's calibration: OpenCV or ROS camera_info YAML, Kalibr camchain, or JSON (intrinsics, "
        "distortion and the image size they hold for; replaces --fov-deg, --intrinsics and --distortion; a "
        "camera-IMU calibration's T_cam_imu and timeshift_cam_imu replace --camera-axes and --time-offset-s)",
    )
    p.add_argument(
        "--distortion",
        nargs="+",
        type=float,
        default=None,
        metavar="K",
        help="the lens's distortion coefficients k1 [k2 [p1 [p2 [k3]]]] (OpenCV's order; a fisheye's k1 [k2 [k3 "
        "[k4]]]): the panorama samples the frames through it; --refine and the clock resample them to a pinhole",
    )
    p.add_argument(
        "--distortion-model",
        choices=("radtan", "fisheye"),
        default=None,
        help="the lens model of --distortion: OpenCV's radial-tangential (default) or its fisheye (cv2.fisheye)",
    )
    p.add_argument(
        "--camera-axes",
        default=None,
        metavar="FORWARD,RIGHT",
        help="body axes the camera looks along and its image's right points along, e.g. --camera-axes=-z,+x "
        "(with '=' when it starts with '-'; default +x,-y: the ECE276A rig)",
    )
    p.add_argument(
        "--pixels-per-rad",
        type=float,
        default=300.0,
        metavar="P",
        help="panorama resolution, pixels per radian (default 300: 1885 px around); a --size sets it instead",
    )
    p.add_argument("--projection", choices=("cylindrical", "equirect"), default="cylindrical")
    p.add_argument("--method", choices=("splat", "warp"), default="warp")
    p.add_argument(
        "--blend", choices=("overwrite", "average", "feather", "median", "multiband"), default="feather"
    )
    p.add_argument(
        "--band-sigma-px",
        type=float,
        default=None,
        help="the multiband blend's low band: each frame blurred by a Gaussian of this sigma, frame pixels "
        "(default: 2 pixels of the frame, or of the panorama where it is coarser)",
    )
    p.add_argument(
        "--refine", action="store_true", help="refine frame rotations from the images (extra: refine)"
    )
    p.add_argument(
        "--cam-rate-hz",
        type=float,
        default=None,
        help="frame rate when the camera is a folder of images; for a video, in place of its frames' own times",
    )
    p.add_argument(
        "--cam-downscale",
        type=int,
        default=1,
        metavar="N",
        help="shrink the camera's frames by this integer factor as they are read (box filter; --intrinsics are "
        "the full-size frames', scaled with them)",
    )
    p.add_argument(
        "--cam-every",
        type=int,
        default=1,
        metavar="N",
        help="keep every N-th camera frame (a video's neighbouring frames overlap almost wholly), each at its own "
        "time",
    )


def _add_solver_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--solver", choices=("gyro", "pgd", "gn"), default="gn", help="solver for trajectory.csv")
    p.add_argument("--compare", action="store_true", help="run every solver and report each")
    p.add_argument(
        "--cost",
        choices=("full", "original"),
        default="full",
        help="full: noise weights, robust gravity loss, gyro bias state (default); original: the original cost",
    )
    p.add_argument("--max-iterations", type=int, default=None)
    p.add_argument("--step-size", type=float, default=None, help="PGD step size (default 1e-3)")
    p.add_argument("--max-static-s", type=float, default=5.0, help="cap on the initial static interval, s")
    p.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="learned calibration JSON (orientrack calibrate), or the built-in name ece276a",
    )
    p.add_argument("--no-dropouts", action="store_true", help="do not detect or handle gyro lock-ups")
    _add_no_preset(p)
    _add_imu_log_options(p)


def _add_no_preset(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-preset",
        action="store_true",
        help="run our solvers with the plain SolverOptions defaults, without the settings each kind of input gets "
        "(presets.SOLVER_PRESETS: specific-force model, noise models; the input's gyro timing is kept)",
    )


def _add_imu_log_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--acc-csv",
        type=Path,
        default=None,
        metavar="FILE",
        help="a CSV log whose accelerometer is in its own file (time and specific-force columns, on the gyro's "
        "clock): its samples are interpolated to the IMU CSV's gyro times",
    )
    p.add_argument(
        "--gyro-timing",
        choices=("forward", "backward"),
        default=None,
        help="a gyro sample describes the interval that starts (forward) or ends (backward) at it; default: the "
        "one a rate calibration (--calibration) was fitted with, else forward; BROAD trials always use backward",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="orientrack",
        description="Orientation tracking from raw 6-axis IMU logs, scoring against motion capture, panoramas.",
    )
    parser.add_argument("--version", action="version", version=f"orientrack {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("track", help="estimate the orientation trajectory of one recording")
    p.add_argument(
        "imu",
        type=Path,
        help="IMU file (.p/.mat), a BROAD trial .mat, or a calibrated IMU .csv (t_s, gx_rad_s, ...)",
    )
    p.add_argument(
        "--vicon",
        "--truth",
        dest="vicon",
        type=Path,
        default=None,
        help="ground truth: an ECE276A VICON file, or a .csv of q_world_body (t_s,qw,qx,qy,qz or EuRoC's columns)",
    )
    p.add_argument(
        "--align-truth",
        action="store_true",
        help="fit the truth's clock offset and body rotation to the gyro on this recording, and score with them",
    )
    p.add_argument("--cam", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path("orientrack_out"))
    p.add_argument("--force", action="store_true", help="overwrite outputs of an earlier run")
    _add_solver_options(p)
    p.add_argument(
        "--peers",
        nargs="*",
        default=None,
        metavar="PEER",
        help="also run other projects' filters on the same samples and score them (extra bench): any of "
        "vqf, offline_vqf, madgwick, mahony, imufusion; none named: every one installed",
    )
    p.add_argument(
        "--uncertainty",
        action="store_true",
        help="also write the GN solution's tilt and heading sigma at every sample (uncertainty.csv, metrics.json, "
        "the 2-sigma tilt band in error.png): its orientation covariance under the solver's noise model",
    )
    _add_panorama_options(p)

    p = sub.add_parser("panorama", help="stitch camera frames with IMU orientations")
    p.add_argument("cam", type=Path)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--imu", type=Path)
    src.add_argument("--trajectory", type=Path, help="CSV with header t_s,qw,qx,qy,qz (q_world_body)")
    p.add_argument(
        "--out", type=Path, required=True, help="the panorama image to write: .png, .jpg, .tif or .webp"
    )
    p.add_argument("--force", action="store_true")
    p.add_argument("--extent", choices=("auto", "full"), default="auto")
    p.add_argument("--size", nargs=2, type=int, default=None, metavar=("W", "H"))
    p.add_argument("--gain-compensation", action="store_true")
    p.add_argument(
        "--solver", choices=("gyro", "pgd", "gn"), default=None, help="with --imu: the solver (default gn)"
    )
    p.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="with --imu: a calibration JSON (orientrack calibrate), or the built-in name ece276a",
    )
    _add_imu_log_options(p)
    _add_panorama_options(p)

    p = sub.add_parser("demo", help="generate a synthetic recording and run the whole pipeline on it")
    p.add_argument("--out", type=Path, default=Path("orientrack_demo"))
    p.add_argument("--force", action="store_true")
    p.add_argument("--duration-s", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene", type=Path, default=None, help="equirectangular image to render the camera from")
    p.add_argument(
        "--refine",
        action="store_true",
        help="also refine the rotations from the frames (recovers the heading lost in the lock-up; needs OpenCV)",
    )

    p = sub.add_parser(
        "report", help="Table II: RMS error before/after optimisation on every ECE276A train set"
    )
    p.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    p.add_argument("--out", type=Path, default=None)

    p = sub.add_parser("calibrate", help="learn the IMU calibration from recordings with motion capture")
    p.add_argument(
        "--imu",
        type=Path,
        action="append",
        required=True,
        help="a recording: ECE276A/ESE650 ADC counts, a CSV log in rad/s and g, or a BROAD trial (all of one kind)",
    )
    p.add_argument(
        "--vicon",
        "--truth",
        dest="vicon",
        type=Path,
        action="append",
        default=[],
        help="the motion capture of each --imu: an ECE276A VICON file, or a reference CSV (none for BROAD trials, "
        "which carry their own)",
    )
    p.add_argument(
        "--acc-csv",
        type=Path,
        action="append",
        default=[],
        metavar="FILE",
        help="CSV logs whose accelerometer is in its own file: one per --imu (the gyro's file), in order",
    )
    p.add_argument("--out", type=Path, required=True, help="calibration JSON to write")
    p.add_argument("--force", action="store_true")
    p.add_argument(
        "--gyro-timing",
        choices=("forward", "backward"),
        default=None,
        help="CSV logs: a gyro sample describes the interval that starts (forward, default) or ends (backward) "
        "at it; the calibration keeps it, and track --calibration integrates with it",
    )

    p = sub.add_parser(
        "bench", help="accuracy benchmark against VQF, Madgwick, Mahony, imufusion (extra: bench)"
    )
    p.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--quick", action="store_true", help="a short subset, for a smoke test")
    p.add_argument(
        "--broad-calibration",
        choices=("none", "leave-one-out"),
        default="none",
        help="leave-one-out: also every BROAD trial corrected by a rate calibration fitted on the other trials "
        "(table broad_loo_calibrated)",
    )
    _add_no_preset(p)

    p = sub.add_parser("pano-bench", help="panorama quality benchmark with a known answer (extra: bench)")
    p.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    p.add_argument("--out", type=Path, default=Path("orientrack_pano_bench"))
    p.add_argument("--quick", action="store_true")
    return parser


def _peer_names(requested: list[str] | None) -> tuple[str, ...]:
    """The peers of --peers: the named ones (each checked), or every installed one when none is named."""
    from orientrack import peers

    if requested is None:
        return ()
    for name in requested:
        if name not in peers.PEERS:
            raise OrientrackError(f"expected --peers from {', '.join(peers.PEERS)}, got {name!r}")
        if not peers.peer_available(name):
            raise OrientrackError(f"--peers {name} needs the bench extra: pip install 'orientrack[bench]'")
    if requested:
        return tuple(dict.fromkeys(requested))
    found = tuple(name for name in peers.PEERS if peers.peer_available(name))
    if not found:
        raise OrientrackError("--peers found no peer installed: pip install 'orientrack[bench]'")
    return found


def _track_config(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from orientrack import pipeline, trajectory

    options = trajectory.SolverOptions()
    if args.max_iterations is not None:
        if args.max_iterations < 1:
            raise OrientrackError(f"expected --max-iterations >= 1, got {args.max_iterations}")
        options = replace(options, max_iterations=args.max_iterations)
    if args.step_size is not None:
        if not (args.step_size > 0 and math.isfinite(args.step_size)):
            raise OrientrackError(f"expected --step-size > 0, got {args.step_size}")
        options = replace(options, step_size=args.step_size)
    if not args.max_static_s > 0:
        raise OrientrackError(f"expected --max-static-s > 0, got {args.max_static_s}")
    if args.pixels_per_rad <= 0:
        raise OrientrackError(f"expected --pixels-per-rad > 0, got {args.pixels_per_rad}")
    return pipeline.TrackConfig(
        peers=_peer_names(args.peers),
        align_truth=args.align_truth,
        solver=args.solver,
        compare=args.compare,
        options=options,
        use_preset=not args.no_preset,
        cost=args.cost,
        calibration_path=args.calibration,
        max_static_s=args.max_static_s,
        handle_dropouts=not args.no_dropouts,
        **_camera_model(args),
        pixels_per_rad=args.pixels_per_rad,
        projection=args.projection,
        method=args.method,
        blend=args.blend,
        **_blend_options(args),
        refine=args.refine,
        uncertainty=args.uncertainty,
        gyro_timing=args.gyro_timing,
        acc_csv=args.acc_csv,
        time_rule=args.time_rule,
    )


def _blend_options(args: argparse.Namespace) -> dict[str, Any]:
    """TrackConfig's band_sigma_px from --band-sigma-px (none given: its default), with --blend multiband only;
    the multiband blend refused with the splat before any work."""
    if args.blend == "multiband" and args.method != "warp":
        raise OrientrackError(f"expected --method warp for --blend multiband, got --method {args.method}")
    if args.band_sigma_px is None:
        return {}
    if args.blend != "multiband":
        raise OrientrackError(
            f"expected --band-sigma-px with --blend multiband only, got --blend {args.blend}"
        )
    if not (math.isfinite(args.band_sigma_px) and args.band_sigma_px > 0):
        raise OrientrackError(f"expected --band-sigma-px > 0 (frame pixels), got {args.band_sigma_px}")
    return {"band_sigma_px": args.band_sigma_px}


def _print_unscored(outputs: Any) -> None:
    """Without ground truth: each solver's (and peer's) own figures, and why nothing is scored.

    The solvers minimise different objectives (gyro and PGD the original ECE276A cost, GN the full one), so the
    first column is the original cost of every result (comparable, lower fits the IMU better) and the second the
    objective the solver itself minimised.
    """
    print(f"{'solver':<11} {'original_cost':>14} {'solver_cost':>14} {'iterations':>10} {'seconds':>8}")
    for name, r in outputs.results.items():
        own = f"{r.final_cost:14.6g}" if name != "gyro" else f"{'-':>14}"  # integrating minimises nothing
        print(f"{name:<11} {r.final_original_cost:14.6g} {own} {r.iterations:>10d} {r.seconds:8.3f}")
    refined = outputs.metrics.get("refined")
    if refined:  # the count column holds the image pairs used
        print(f"{'refine':<11} {'':>14} {'':>14} {refined['pairs_used']:>10d} {refined['seconds']:8.3f}")
        print(_REFINE_ROW)
    for name, peer in outputs.metrics.get("peers", {}).items():
        print(f"{name:<11} {'':>14} {'':>14} {'':>10} {peer['seconds']:8.3f}")
    print(
        "original_cost: the ECE276A cost of each result, comparable across solvers; solver_cost: what it minimised"
    )
    print("no ground truth given (--vicon or --truth): nothing scored")


_REFINE_ROW = (
    "refine: its count is the frame pairs matched (not iterations); its seconds, features to adjustment"
)


def _print_scores(outputs: Any) -> None:
    """The scores of every solver, the refinement and the peers against the ground truth."""
    m = outputs.metrics
    cols = ["rms_deg", "rms_heading_aligned_deg", "rms_segment_aligned_deg", "tilt_rms_deg"]
    print(f"{'solver':<6} " + " ".join(f"{c:>24}" for c in cols) + f" {'iterations':>10} {'seconds':>8}")

    def cells(scores: dict) -> str:
        vals = [scores.get(c) for c in cols]
        return " ".join(
            f"{v:24.2f}" if isinstance(v, float) and math.isfinite(v) else f"{'n/a':>24}" for v in vals
        )

    def row(label: str, scores: dict, count: int, seconds: float) -> str:
        return f"{label:<6} " + cells(scores) + f" {count:>10d} {seconds:8.3f}"

    for name, r in outputs.results.items():
        print(row(name, m[name], r.iterations, r.seconds))
    refined = m.get("refined")
    if refined:  # the count column holds the image pairs used
        print(row("refine", refined, refined["pairs_used"], refined["seconds"]))
        print(_REFINE_ROW)
    if m.get("peers"):  # other projects' filters, on the same samples
        print(f"{'peer':<11} " + " ".join(f"{c:>24}" for c in cols) + f" {'seconds':>8}")
        for name, scores in m["peers"].items():
            print(f"{name:<11} " + cells(scores) + f" {scores['seconds']:8.3f}")


def _print_track_summary(outputs: Any, written: Sequence[Path]) -> None:
    from orientrack import calibration

    summary = outputs.calibration_summary
    if "static_duration_s" in summary:
        print(calibration.format_calibration_summary(summary))
    else:
        print(f"calibration: {summary.get('stage', 'none')}")
    m = outputs.metrics
    for key, label in (
        ("gyro_dropouts", "gyro dropouts"),
        ("imu_time_gaps", "gaps in the IMU's time stamps, as dropouts"),
        ("imu_time_gaps_bridged", "gaps in the IMU's time stamps, bridged"),
    ):
        if m.get(key):
            print(f"{label}: " + ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in m[key]))
    if outputs.truth is None:
        _print_unscored(outputs)
    else:
        _print_scores(outputs)
    for note in outputs.notes:
        print(f"note: {note}")
    print("wrote:")
    for p in written:
        print(f"  {p}")


def _cmd_track(args: argparse.Namespace, bar: ProgressBar) -> int:
    from orientrack import pipeline

    if args.refine and args.cam is None:
        raise OrientrackError("expected --cam with --refine: the refinement registers the camera frames")
    config = _track_config(args)
    if args.cam is None:
        for flag, given in (
            ("--time-offset-s", args.time_offset_s is not None),
            ("--cam-every", args.cam_every != 1),
            ("--cam-downscale", args.cam_downscale != 1),
            ("--cam-rate-hz", args.cam_rate_hz is not None),
            ("--fov-deg", args.fov_deg is not None),
            ("--intrinsics", args.intrinsics is not None),
            ("--distortion", args.distortion is not None),
            ("--camera-calibration", args.camera_calibration is not None),
        ):
            if given:
                raise OrientrackError(f"expected --cam with {flag}: it describes the camera frames")
    pipeline.prepare_out_dir(args.out, args.force, pipeline.TRACK_FILES, create=False)
    outputs = pipeline.track(args.imu, args.vicon, args.cam, config, progress=bar)
    bar.close()
    written = pipeline.write_track_outputs(outputs, args.out, force=True)
    _print_track_summary(outputs, written)
    return 0


def _cmd_panorama(args: argparse.Namespace, bar: ProgressBar) -> int:
    from orientrack import io, pipeline

    if args.out.exists() and not args.force:
        raise OrientrackError(f"{args.out}: exists; pass --force to overwrite")
    io.image_format(args.out)  # a name the image can be written as, before any work
    pipeline.check_out_dir(args.out.parent)
    for flag, value in (
        ("--calibration", args.calibration),
        ("--gyro-timing", args.gyro_timing),
        ("--acc-csv", args.acc_csv),
        ("--solver", args.solver),
    ):
        if args.trajectory is not None and value is not None:
            raise OrientrackError(f"expected {flag} with --imu only: a trajectory CSV is already estimated")
    config = pipeline.TrackConfig(
        **_camera_model(args),  # checked before any work
        pixels_per_rad=args.pixels_per_rad,
        projection=args.projection,
        method=args.method,
        blend=args.blend,
        **_blend_options(args),
        time_rule=args.time_rule,
    )
    frames = pipeline.load_frames(args.cam, config)
    if args.trajectory is not None:
        traj = io.load_trajectory_csv(args.trajectory)
    else:
        from orientrack.data import Trajectory

        solver = args.solver or "gn"
        imu_config = pipeline.TrackConfig(
            solver=solver,
            calibration_path=args.calibration,
            gyro_timing=args.gyro_timing,
            acc_csv=args.acc_csv,
        )
        out = pipeline.track(args.imu, config=imu_config, progress=bar)
        traj = Trajectory(out.imu.t_s, out.results[solver].q_world_body, solver)
    result = pipeline.build_panorama(
        frames,
        traj,
        config,
        bar,
        extent=args.extent,
        size=tuple(args.size) if args.size else None,
        gain_compensation=args.gain_compensation,
        refine_frames=args.refine,
    )
    bar.close()
    pipeline.prepare_out_dir(args.out.parent, True, ())
    io.atomic_save_image(args.out, result.image)
    hp, wp = result.image.shape[:2]
    outside = result.meta.get("frames_outside_trajectory", 0)
    left_out = f" ({outside} outside the trajectory's time span left out)" if outside else ""
    clock = result.meta.get("time_offset_estimate")
    if clock is not None:
        print(pipeline.describe_clock(clock, "trajectory"))
    refined = result.meta.get("refine")
    note = refined and pipeline.refine_note(
        refined["pairs_used"], refined["rejected_frames"], len(frames.t_s) - outside
    )
    if note:
        print(f"note: {note}")
    sigma = result.meta.get("prefilter_sigma_px", 0.0)
    if sigma:
        print(f"frames finer than the panorama: blurred by a Gaussian of {sigma:.2f} px against aliasing")
    print(
        f"panorama {wp}x{hp} from {len(frames.t_s) - outside} frames{left_out}, coverage "
        f"{100 * result.coverage.mean():.1f}%: {args.out}"
    )
    return 0


def _cmd_demo(args: argparse.Namespace, bar: ProgressBar) -> int:
    from orientrack import pipeline, synth

    if args.duration_s <= 5:
        raise OrientrackError(f"expected --duration-s > 5, got {args.duration_s}")
    pipeline.prepare_out_dir(args.out, args.force, pipeline.TRACK_FILES, create=False)
    scene = None
    if args.scene is not None:
        from orientrack import io

        scene = io.load_image(args.scene)
    config = synth.SynthConfig(
        duration_s=args.duration_s,
        seed=args.seed,
        dropouts=((0.4 * args.duration_s, 1.5),),
        gyro_scale_error=(1.0, 1.0, 1.0),
    )
    print(f"generating a {args.duration_s:.0f} s synthetic recording (seed {args.seed}) ...")
    rec = synth.make_recording(config, scene=scene)
    files = pipeline.write_synthetic_files(rec, args.out / "data")
    for kind, p in files.items():
        print(f"  {kind:<6} {p}")
    tconfig = pipeline.TrackConfig(solver="gn", compare=True, refine=args.refine)
    outputs = pipeline.track(files["imu"], files["vicon"], files.get("cam"), tconfig, progress=bar)
    bar.close()
    written = pipeline.write_track_outputs(outputs, args.out, force=True)
    _print_track_summary(outputs, written)
    return 0


def _cmd_report(args: argparse.Namespace, bar: ProgressBar) -> int:
    from orientrack import pipeline
    from orientrack.pipeline.table2 import TABLE2_FILES

    if args.out is not None:  # before the work: a file in the way, or a directory that cannot be made
        pipeline.prepare_out_dir(args.out, True, TABLE2_FILES, create=False)
    markdown, _, _ = pipeline.report(args.data, args.out, progress=bar)
    bar.close()
    print(markdown, end="")
    if args.out is not None:
        print(f"wrote {args.out / 'table2.md'} and {args.out / 'table2.csv'}")
    return 0


def _cmd_calibrate(args: argparse.Namespace, bar: ProgressBar) -> int:
    from orientrack import pipeline

    # the arguments first, then the output
    pipeline.calibration_input(args.imu, args.vicon, args.gyro_timing, args.acc_csv)
    if args.out.exists() and not args.force:
        raise OrientrackError(f"{args.out}: exists; pass --force to overwrite")
    pipeline.check_out_dir(args.out.parent)
    cal = pipeline.calibrate(args.imu, args.vicon, args.gyro_timing, args.acc_csv)
    print(pipeline.save_calibration(args.out, cal))
    print(f"wrote {args.out}")
    return 0


def _cmd_bench(args: argparse.Namespace, bar: ProgressBar) -> int:
    from orientrack import bench, pipeline

    if args.out is not None:
        pipeline.check_out_dir(args.out)
    result = bench.run_bench(
        args.data,
        args.out,
        quick=args.quick,
        progress=bar,
        broad_calibration=args.broad_calibration.replace("-", "_"),
        use_preset=not args.no_preset,
    )
    bar.close()
    print(result.to_markdown())
    if args.out is not None:
        print(f"wrote results to {args.out}")
    return 0


def _cmd_pano_bench(args: argparse.Namespace, bar: ProgressBar) -> int:
    from orientrack import pipeline
    from orientrack.panorama import bench as pano_bench

    pipeline.check_out_dir(args.out)
    result = pano_bench.run_pano_bench(args.data, args.out, quick=args.quick, progress=bar)
    bar.close()
    print(result.to_markdown())
    print(f"wrote results to {args.out}")
    return 0


COMMANDS = {
    "track": _cmd_track,
    "panorama": _cmd_panorama,
    "demo": _cmd_demo,
    "report": _cmd_report,
    "calibrate": _cmd_calibrate,
    "bench": _cmd_bench,
    "pano-bench": _cmd_pano_bench,
}


def _one_line_warning(
    message: Warning | str, category: type[Warning], filename: str, lineno: int, file=None, line=None
):
    print(f"orientrack: warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``orientrack`` command.

    Args:
        argv: arguments without the program name (default: sys.argv[1:]).
    Returns:
        Exit status: 0 on success, 2 on bad input (one line on stderr), 130 when interrupted.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its usage line
        return int(exc.code or 0)
    bar = ProgressBar()
    previous_showwarning = warnings.showwarning
    warnings.showwarning = _one_line_warning
    try:
        return COMMANDS[args.command](args, bar)
    except OrientrackError as exc:
        bar.close()
        print(f"orientrack: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        bar.close()
        print("orientrack: interrupted; no partial output was left behind", file=sys.stderr)
        return 130
    except MemoryError:
        bar.close()
        print("orientrack: error: out of memory for this input", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # a bug, not bad input: still one line, unless asked for the traceback
        bar.close()
        if os.environ.get("ORIENTRACK_DEBUG"):
            raise
        print(
            f"orientrack: internal error: {type(exc).__name__}: {exc} (set ORIENTRACK_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 1
    finally:
        warnings.showwarning = previous_showwarning


if __name__ == "__main__":
    sys.exit(main())
