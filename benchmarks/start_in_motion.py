"""Recordings that start in motion: the ECE276A train sets cut at their first motion, tracked as they come.

Every set starts with 4-8 s at rest, where the gyro bias is measured. Cut there, as a log started while the body
already moves, the first samples move: their mean is off by the body's mean rate. The calibration then takes the
gyro bias from the longest later rest instead (each set ends at rest; ``orientrack.calibration.find_rest``). For each
set this prints GN's scores (the shipped calibration ``ece276a``, fitted on all nine sets: the question here is the
bias, not the scales) for the whole set, the cut set with the moving first samples' bias (the old rule, reproduced by
turning the later-rest search off), the cut set as a log with no rest at all (the later-rest search off, the
solvers' bias prior widened: ``orientrack.presets.BIAS_PRIOR_UNMEASURED_RAD_S``), and the cut set as
``orientrack track`` now runs it, with the medians.

    python benchmarks/start_in_motion.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import pickle
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from unittest import mock

import numpy as np

from orientrack import calibration, io, pipeline
from orientrack.pipeline import tracking

SETS = range(1, 10)
KEYS = ("rms_heading_aligned_deg", "rms_segment_aligned_deg", "tilt_rms_deg")


@contextlib.contextmanager
def _no_later_rest(widen: bool) -> Iterator[None]:
    """No later-rest search: the bias from the first samples, moving; with ``widen`` the rule for a log with no
    rest at all (the solvers' bias prior widened), else the rule before either (the tight prior)."""
    with (
        mock.patch.object(calibration, "find_rest", lambda *a, **k: None),
        mock.patch.object(calibration, "MIN_START_REST_S", math.inf),
        contextlib.ExitStack() as stack,
    ):
        if not widen:
            stack.enter_context(
                mock.patch.object(tracking, "unmeasured_bias_options", lambda options, user=None: options)
            )
        yield


def _scores(imu: Path, vicon: Path) -> dict[str, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the no-static-interval warning, expected here
        out = pipeline.track(imu, vicon, config=pipeline.TrackConfig(calibration_path="ece276a"))
    return {k: float(out.metrics["gn"][k]) for k in KEYS}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", "../shared/data")))
    args = ap.parse_args()
    root = args.data / "ece276a/trainset"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in SETS:
            imu, vicon = root / f"imu/imuRaw{i}.p", root / f"vicon/viconRot{i}.p"
            raw = io.load_imu(imu)
            # The first motion: the end of the whole initial rest plus its 0.1 s margin.
            k = calibration.detect_static_interval(raw, max_duration_s=1e9).n_samples
            k += int(round(0.1 / float(np.median(np.diff(raw.t_s))))) + 2
            with open(imu, "rb") as fh:
                arr = pickle.load(fh)  # the course's own file: a plain (7, N) float array
            cut = Path(tmp) / f"imuRaw{i}_cut.p"
            with open(cut, "wb") as fh:
                pickle.dump(np.asfortranarray(arr[:, k:]), fh, protocol=4)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                static = calibration.detect_static_interval(io.load_imu(cut))
            rest = static.gyro_rest
            t_cut = io.load_imu(cut).t_s
            where = (
                "none"
                if rest is None
                else f"{t_cut[rest[0]] - t_cut[0]:.1f}-{t_cut[rest[1] - 1] - t_cut[0]:.1f}"
            )
            whole = _scores(imu, vicon)
            with _no_later_rest(widen=False):
                moving = _scores(cut, vicon)
            with _no_later_rest(widen=True):
                widened = _scores(cut, vicon)
            now = _scores(cut, vicon)
            rows.append((i, raw.t_s[k] - raw.t_s[0], where, whole, moving, widened, now))
    head = "heading-aligned / segment-aligned / tilt RMS, deg"
    print(f"GN, shipped calibration; {head}")
    print(
        f"{'set':>3} {'cut at':>7} {'later rest (s)':>15}  {'whole set':>20}  {'cut, first samples':>20}  "
        f"{'cut, no rest: wide':>20}  {'cut, later rest':>20}"
    )

    def fmt(s: dict[str, float]) -> str:
        return " / ".join(f"{s[k]:5.2f}" for k in KEYS)

    for i, t_cut, where, *scores in rows:
        print(f"{i:>3} {t_cut:6.2f}s {where:>15}  " + "  ".join(f"{fmt(x):>20}" for x in scores))
    med = [{k: float(np.median([r[c][k] for r in rows])) for k in KEYS} for c in (3, 4, 5, 6)]
    print(f"{'median':>27}  " + "  ".join(f"{fmt(x):>20}" for x in med))


if __name__ == "__main__":
    main()
