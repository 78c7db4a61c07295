"""Raw logs with little or no rest: how well the gyro bias is found when it cannot be measured at rest.

A raw log's gyro bias is the mean of its first samples at rest (or of a later rest). A log in motion from its
first sample has none: the mean of its first samples is off by the body's mean rate, and a tight prior on the bias
correction held the solvers there. Now a rest before the first motion of at least 0.1 s gives the bias, and a log
with no rest at all gets a wide bias prior (``orientrack.presets.BIAS_PRIOR_UNMEASURED_RAD_S``), so the
accelerometer finds the bias. Synthetic raw logs (``orientrack.synth``, 30 s, one yaw turn, tilting 0.35 rad; the
ECE276A train sets all rest 4-8 s at the start), ``static_s`` seconds at rest first, eight seeds each: GN's
heading-aligned error (deg) under the old rule (the first 0.25 s's mean, tight prior) and as ``orientrack track``
now runs it, with the medians.

    python benchmarks/no_rest.py [--seeds 8]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from unittest import mock

import numpy as np

from orientrack import calibration, pipeline, synth
from orientrack.pipeline import tracking

STATIC_S = (0.0, 0.15, 0.3, 3.0)


@contextlib.contextmanager
def _old_rule() -> Iterator[None]:
    """The rule before: no bias from a rest shorter than the minimal window, the tight prior throughout."""
    with (
        mock.patch.object(calibration, "MIN_START_REST_S", math.inf),
        mock.patch.object(tracking, "unmeasured_bias_options", lambda options, user=None: options),
    ):
        yield


def _heading_error(files: dict[str, Path]) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the no-static-interval warning, expected here
        out = pipeline.track(files["imu"], files["vicon"])
    return float(out.metrics["gn"]["rms_heading_aligned_deg"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args()
    seeds = range(3, 3 + args.seeds)
    print(f"{'static_s':>8} {'seed':>4} {'old rule':>9} {'now':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for static_s in STATIC_S:
            old, now = [], []
            for seed in seeds:
                config = synth.SynthConfig(static_s=static_s, seed=seed, cam_rate_hz=1.0, cam_size=(32, 24))
                files = pipeline.write_synthetic_files(
                    synth.make_recording(config), Path(tmp) / f"{static_s}_{seed}"
                )
                with _old_rule():
                    old.append(_heading_error(files))
                now.append(_heading_error(files))
                print(f"{static_s:8.2f} {seed:4d} {old[-1]:9.2f} {now[-1]:7.2f}", flush=True)
            print(f"{static_s:8.2f} {'med':>4} {np.median(old):9.2f} {np.median(now):7.2f}")


if __name__ == "__main__":
    main()
