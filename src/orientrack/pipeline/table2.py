"""The original report's Table II on every ECE276A train set (``orientrack report``)."""

from __future__ import annotations

import csv
import io as _text_io
import math
from pathlib import Path
from typing import Any

from orientrack import io
from orientrack.errors import OrientrackError
from orientrack.pipeline.config import SOLVERS, Progress, TrackConfig
from orientrack.pipeline.tracking import track
from orientrack.pipeline.writing import prepare_out_dir

TABLE2_FILES = ("table2.md", "table2.csv")
"""What :func:`report` writes into its output directory."""


def report(
    data_dir: Path, out_dir: Path | None = None, progress: Progress | None = None
) -> tuple[str, str, list[dict]]:
    """The original report's Table II: RMS error before and after optimisation for every ECE276A train set.

    Runs gyro-only, PGD (original cost, 1000 iterations) and GN (best configuration) with the datasheet
    calibration on every ``trainset/imu/imuRawN.p`` that has a ``trainset/vicon/viconRotN.p`` under ``data_dir``
    (``data_dir`` may be the data root or its ``ece276a`` folder).

    Args:
        data_dir: data directory.
        out_dir: where to save ``table2.md`` and ``table2.csv`` (optional).
        progress: optional progress callback.
    Returns:
        (markdown, csv, rows).
    """
    data_dir = Path(data_dir)
    root = data_dir / "ece276a" if (data_dir / "ece276a").is_dir() else data_dir
    imu_dir, vicon_dir = root / "trainset" / "imu", root / "trainset" / "vicon"
    sets = sorted(
        (int(p.stem.removeprefix("imuRaw")), p)
        for p in imu_dir.glob("imuRaw*.p")
        if (vicon_dir / p.name.replace("imuRaw", "viconRot")).exists()
    )
    if not sets:
        raise OrientrackError(
            f"{data_dir}: expected ECE276A trainset/imu/imuRawN.p with trainset/vicon/viconRotN.p"
        )
    rows = []
    for k, (n, imu_path) in enumerate(sets):
        if progress is not None:
            progress("report", k, len(sets))
        out = track(
            imu_path,
            vicon_dir / imu_path.name.replace("imuRaw", "viconRot"),
            config=TrackConfig(solver="gn", compare=True),
        )
        row: dict[str, Any] = {"set": n, "skipped_samples": out.metrics["gyro"].get("skipped_samples", 0)}
        for name in SOLVERS:
            m = out.metrics[name]
            row[f"{name}_rms_deg"] = m["rms_deg"]
            row[f"{name}_rms_heading_aligned_deg"] = m["rms_heading_aligned_deg"]
            row[f"{name}_tilt_rms_deg"] = m["tilt_rms_deg"]
        row["pgd_seconds"] = out.metrics["pgd"]["seconds"]
        row["gn_seconds"] = out.metrics["gn"]["seconds"]
        rows.append(row)
    if progress is not None:
        progress("report", len(sets), len(sets))
    cols = list(rows[0].keys())
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        md.append("| " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    markdown = "\n".join(md) + "\n"
    buf = _text_io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
    if out_dir is not None:
        out_dir = prepare_out_dir(Path(out_dir), True, TABLE2_FILES)  # the results are regenerated in place
        io.atomic_write_text(out_dir / "table2.md", markdown)
        io.atomic_write_text(out_dir / "table2.csv", buf.getvalue())
    return markdown, buf.getvalue(), rows


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.2f}" if math.isfinite(v) else "n/a"
    return str(v)
