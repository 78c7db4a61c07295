"""The accuracy benchmark's table: one row per recording and method, the mean and median rows, the issue-4 targets
checked on it, and its markdown and CSV files."""

from __future__ import annotations

import csv
import io as _text_io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from orientrack.errors import OrientrackError

SCORE_KEYS: tuple[str, ...] = (
    "rms_deg",
    "rms_heading_aligned_deg",
    "rms_segment_aligned_deg",
    "tilt_rms_deg",
)
COLUMNS: tuple[str, ...] = ("dataset", "recording", "method", *SCORE_KEYS, "seconds")


@dataclass(frozen=True)
class BenchResult:
    """The benchmark table.

    Attributes:
        rows: one dict per (recording, method) with :data:`COLUMNS`, then per dataset and method a ``mean`` and
            a ``median`` row (recording "mean" / "median"). Scores in degrees, NaN where not defined
            (``rms_segment_aligned_deg`` on BROAD), seconds in s.
        methods: the methods run, in table order.
        notes: how the run was set up (calibration folds, truncation, skipped recordings).
        extra: per-recording details (dropouts, fitted calibration values) for the README.
    """

    rows: list[dict[str, Any]]
    methods: tuple[str, ...]
    notes: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def per_recording(self) -> list[dict[str, Any]]:
        """The rows of single recordings (no mean/median rows)."""
        return [r for r in self.rows if r["recording"] not in ("mean", "median")]

    def lookup(self, recording: str, method: str) -> dict[str, Any]:
        """The row of one recording (or "mean"/"median" with the dataset prefix "ece276a:"/"broad:")."""
        dataset, _, rec = recording.rpartition(":")
        for r in self.rows:
            if r["recording"] == rec and r["method"] == method and (not dataset or r["dataset"] == dataset):
                return r
        raise OrientrackError(f"expected a row for recording {recording!r} and method {method!r}, got none")

    def to_csv(self) -> str:
        """All rows as CSV with the header :data:`COLUMNS` (numbers unrounded, NaN as empty)."""
        buf = _text_io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(COLUMNS)
        for r in self.rows:
            writer.writerow([_csv_value(r[c]) for c in COLUMNS])
        return buf.getvalue()

    def summary_markdown(self, statistic: str = "median") -> str:
        """One compact table: a row per method, the ``statistic`` ("median" or "mean") of every score per dataset.

        Args:
            statistic: which summary row to show.
        Returns:
            Markdown text.
        """
        if statistic not in ("median", "mean"):
            raise OrientrackError(f"expected statistic 'median' or 'mean', got {statistic!r}")
        datasets = list(dict.fromkeys(r["dataset"] for r in self.rows))
        cols: list[tuple[str, str]] = []
        for d in datasets:
            for key in SCORE_KEYS:
                vals = [r[key] for r in self.rows if r["dataset"] == d and r["recording"] == statistic]
                if any(math.isfinite(v) for v in vals):
                    cols.append((d, key))
        head = [f"{d} {k.removesuffix('_deg')}" for d, k in cols]
        out = [f"{statistic} over recordings, degrees\n", "| method | " + " | ".join(head) + " |"]
        out.append("|---|" + "---:|" * len(cols))
        for m in self.methods:
            cells = []
            for d, k in cols:
                hit = [
                    r
                    for r in self.rows
                    if r["dataset"] == d and r["recording"] == statistic and r["method"] == m
                ]
                cells.append(_md_value(hit[0][k]) if hit else "")
            out.append(f"| {m} | " + " | ".join(cells) + " |")
        return "\n".join(out) + "\n"

    def to_markdown(self) -> str:
        """One table per dataset and score: recordings down, methods across, mean and median at the bottom."""
        out: list[str] = []
        for dataset in dict.fromkeys(r["dataset"] for r in self.rows):
            rows = [r for r in self.rows if r["dataset"] == dataset]
            recordings = list(dict.fromkeys(r["recording"] for r in rows))
            for key in (*SCORE_KEYS, "seconds"):
                if all(not math.isfinite(r[key]) for r in rows):
                    continue
                unit = "s" if key == "seconds" else "deg"
                out.append(f"### {dataset}: {key} ({unit})\n")
                out.append("| recording | " + " | ".join(self.methods) + " |")
                out.append("|---|" + "---:|" * len(self.methods))
                for rec in recordings:
                    cells = []
                    for m in self.methods:
                        hit = [r for r in rows if r["recording"] == rec and r["method"] == m]
                        cells.append(_md_value(hit[0][key]) if hit else "")
                    label = f"**{rec}**" if rec in ("mean", "median") else rec
                    out.append(f"| {label} | " + " | ".join(cells) + " |")
                out.append("")
        if self.notes:
            out.append("Notes:\n")
            out.extend(f"- {n}" for n in self.notes)
            out.append("")
        return "\n".join(out)


def check_targets(result: BenchResult, method: str = "gn", peer: str = "offline_vqf") -> list[dict[str, Any]]:
    """The issue-4 accuracy targets, each checked on a benchmark result.

    Targets (ECE276A leave-one-out, ``method``): median rms_deg < 2.5°; rms_segment_aligned_deg < 2.5° and
    tilt_rms_deg < 1.0° on every set; rms_heading_aligned_deg < 2.0° on sets 3, 6, 7. BROAD: on every trial
    ``method`` has lower rms_heading_aligned_deg and tilt_rms_deg than ``peer``. Targets whose recordings or
    methods are not in the result are left out.

    Args:
        result: a benchmark result.
        method: our method under test.
        peer: the peer BROAD is compared against.
    Returns:
        [{"target", "recording", "value", "threshold", "passed"}] with values in degrees.
    """
    out: list[dict[str, Any]] = []

    def add(target: str, recording: str, value: float, threshold: float) -> None:
        ok = bool(math.isfinite(value) and value < threshold)
        out.append(dict(target=target, recording=recording, value=value, threshold=threshold, passed=ok))

    rows = result.per_recording()
    ece = [r for r in rows if r["dataset"] == "ece276a" and r["method"] == method]
    if ece:
        add("median rms_deg < 2.5", "ece276a:median", result.lookup("ece276a:median", method)["rms_deg"], 2.5)
        for r in ece:
            add("rms_segment_aligned_deg < 2.5", r["recording"], r["rms_segment_aligned_deg"], 2.5)
        for r in ece:
            add("tilt_rms_deg < 1.0", r["recording"], r["tilt_rms_deg"], 1.0)
        for r in ece:
            if r["recording"] in ("set3", "set6", "set7"):
                add("rms_heading_aligned_deg < 2.0", r["recording"], r["rms_heading_aligned_deg"], 2.0)
    for r in rows:
        if r["dataset"] != "broad" or r["method"] != method:
            continue
        theirs = [p for p in rows if p["recording"] == r["recording"] and p["method"] == peer]
        if theirs:
            for key in ("rms_heading_aligned_deg", "tilt_rms_deg"):
                add(f"{key} < {peer}", r["recording"], r[key], theirs[0][key])
    return out


def format_targets(checks: list[dict[str, Any]]) -> str:
    """The target checks as a markdown table."""
    lines = ["| target | recording | value (deg) | threshold (deg) | passed |", "|---|---|---:|---:|---|"]
    for c in checks:
        lines.append(
            f"| {c['target']} | {c['recording']} | {_md_value(c['value'])} | {_md_value(c['threshold'])} | "
            f"{'yes' if c['passed'] else 'NO'} |"
        )
    passed = sum(c["passed"] for c in checks)
    lines.append(f"\n{passed} of {len(checks)} targets met.")
    return "\n".join(lines) + "\n"


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def _md_value(v: Any) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.3f}" if abs(v) < 0.1 else f"{v:.2f}"
    return str(v)


def write_bench(result: BenchResult, out_dir: Path) -> list[Path]:
    """Write ``bench.md`` and ``bench.csv`` into ``out_dir`` (created), atomically.

    Args:
        result: the benchmark.
        out_dir: directory.
    Returns:
        The written paths.
    """
    from orientrack import io

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OrientrackError(
            f"{out_dir}: cannot create the output directory ({exc.strerror or exc})"
        ) from None
    paths = [out_dir / "bench.md", out_dir / "bench.csv"]
    io.atomic_write_text(paths[0], result.to_markdown())
    io.atomic_write_text(paths[1], result.to_csv())
    return paths


def with_summaries(rows: list[dict[str, Any]], methods: tuple[str, ...]) -> list[dict[str, Any]]:
    """The rows, each dataset's followed by a ``mean`` and a ``median`` row per method (over its finite values).

    Args:
        rows: per-recording rows with :data:`COLUMNS`.
        methods: the methods to summarise, in table order.
    Returns:
        The rows as :attr:`BenchResult.rows` holds them.
    """
    out: list[dict[str, Any]] = []
    for dataset in dict.fromkeys(r["dataset"] for r in rows):
        mine = [r for r in rows if r["dataset"] == dataset]
        out += mine
        for label, fn in (("mean", np.mean), ("median", np.median)):
            for m in methods:
                vals = [r for r in mine if r["method"] == m]
                if not vals:
                    continue
                row: dict[str, Any] = {"dataset": dataset, "recording": label, "method": m}
                for key in (*SCORE_KEYS, "seconds"):
                    x = np.array([r[key] for r in vals], dtype=float)
                    row[key] = float(fn(x[np.isfinite(x)])) if np.isfinite(x).any() else math.nan
                out.append(row)
    return out
