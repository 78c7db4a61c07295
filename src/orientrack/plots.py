"""Figures: roll/pitch/yaw against ground truth, error curves, cost histories. The only matplotlib importer.

Every function draws into a new figure, saves a PNG atomically and closes the figure, so long batch runs do not
accumulate memory. Angles are converted to degrees here, at the edge.
"""

from __future__ import annotations

import io as _bytes_io
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from orientrack import quat, so3  # noqa: E402

Array = NDArray[np.float64]

_STYLES = {
    "truth": dict(color="black", lw=2.2, alpha=0.55),
    "gyro": dict(color="tab:orange", lw=1.0),
    "pgd": dict(color="tab:green", lw=1.0),
    "gn": dict(color="tab:blue", lw=1.2),
}


def _save(fig: plt.Figure, path: Path) -> None:
    """Render to memory, then write through a temporary file and rename (no half-written PNG)."""
    buf = _bytes_io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)


_MAX_POINTS = 4000
"""Long recordings are decimated for drawing: a 57k-sample curve shows nothing that 4k points do not."""


def _stride(n: int) -> int:
    return max(1, n // _MAX_POINTS)


def _shade(
    ax: plt.Axes, spans_s: Sequence[tuple[float, float]], color: str, alpha: float, label: str | None
) -> None:
    """Shade (start, end) spans in s; the first span carries the legend label (None: no label)."""
    for k, (a, b) in enumerate(spans_s):
        ax.axvspan(a, b, color=color, alpha=alpha, lw=0, label=label if k == 0 else None)


def _shade_dropouts(ax: plt.Axes, dropouts_s: Sequence[tuple[float, float]], label: bool) -> None:
    _shade(ax, dropouts_s, "red", 0.15, "gyro dropout" if label else None)


def _unwrapped_rpy_deg(q_world_body: Array) -> Array:
    rpy = so3.to_rpy(quat.to_matrix(q_world_body))
    good = np.all(np.isfinite(rpy), axis=1)
    out = np.full_like(rpy, np.nan)
    out[good] = np.degrees(np.unwrap(rpy[good], axis=0))
    return out


def plot_rpy(
    path: Path,
    t_s: Array,
    estimates: Mapping[str, Array],
    truth: tuple[Array, Array] | None = None,
    dropouts_s: Sequence[tuple[float, float]] = (),
    title: str = "",
) -> None:
    """Roll, pitch and yaw of each estimate (and the ground truth) over time.

    Args:
        path: PNG to write.
        t_s: (N,) sample times, s from the recording start.
        estimates: name -> (N, 4) q_world_body.
        truth: optional (t_s (M,), q_world_body (M, 4)) ground truth on the same time axis (NaN rows allowed).
        dropouts_s: (start, end) stretches in s to shade.
        title: figure title.
    """
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    series = list(estimates.items())
    k = _stride(len(t_s))
    curves = [(name, t_s[::k], _unwrapped_rpy_deg(q)[::k]) for name, q in series]
    if truth is not None:
        kt = _stride(len(truth[0]))
        curves.insert(0, ("truth", truth[0][::kt], _unwrapped_rpy_deg(truth[1])[::kt]))
    for k, (ax, label) in enumerate(zip(axes, ["roll", "pitch", "yaw"], strict=True)):
        for name, t, rpy in curves:
            ax.plot(t, rpy[:, k], label=name, **_STYLES.get(name, {}))
        _shade_dropouts(ax, dropouts_s, label=(k == 0))
        ax.set_ylabel(f"{label} [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8, ncol=6)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or "orientation (roll, pitch, yaw)")
    fig.tight_layout()
    _save(fig, path)


def plot_errors(
    path: Path,
    t_s: Array,
    errors_rad: Mapping[str, Array],
    tilt_errors_rad: Mapping[str, Array] | None = None,
    dropouts_s: Sequence[tuple[float, float]] = (),
    title: str = "",
    truth_faults_s: Sequence[tuple[float, float]] = (),
    tilt_sigma_rad: tuple[str, Array] | None = None,
) -> None:
    """Rotation-angle error (and tilt error) of each estimate against ground truth.

    Args:
        path: PNG to write.
        t_s: (N,) sample times, s.
        errors_rad: name -> (N,) SO(3) angle error, rad (NaN where not scored).
        tilt_errors_rad: optional name -> (N,) tilt error, rad.
        dropouts_s: stretches to shade.
        title: figure title.
        truth_faults_s: (start, end) windows where the truth turns and the gyro does not, s (shaded).
        tilt_sigma_rad: optional (name, (N,) σ_tilt in rad) of one estimate: its 2σ band in the tilt panel.
    """
    n_rows = 2 if tilt_errors_rad else 1
    fig, axes = plt.subplots(n_rows, 1, figsize=(11, 3.5 * n_rows), sharex=True, squeeze=False)
    panels = [("rotation error [deg]", errors_rad)]
    if tilt_errors_rad:
        panels.append(("tilt error [deg]", tilt_errors_rad))
    for k, (ax, (label, errs)) in enumerate(zip(axes[:, 0], panels, strict=True)):
        stride = _stride(len(t_s))
        for name, e in errs.items():
            ax.plot(t_s[::stride], np.degrees(e[::stride]), label=name, **_STYLES.get(name, {}))
        if tilt_sigma_rad is not None and errs is tilt_errors_rad:
            name, sigma = tilt_sigma_rad
            band = 2.0 * np.degrees(sigma[::stride])
            colour = _STYLES.get(name, {}).get("color", "tab:gray")
            ax.fill_between(t_s[::stride], 0.0, band, color=colour, alpha=0.15, label=f"{name} 2σ tilt")
        _shade_dropouts(ax, dropouts_s, label=(k == 0))
        _shade(ax, truth_faults_s, "purple", 0.12, "truth turns, gyro does not" if k == 0 else None)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title or "error against ground truth")
    fig.tight_layout()
    _save(fig, path)


def plot_costs(path: Path, histories: Mapping[str, Array], title: str = "") -> None:
    """Cost per iteration of each iterative solver (log scale).

    Args:
        path: PNG to write.
        histories: name -> (n,) cost after each iteration (entry 0 is the initial cost).
        title: figure title.
    """
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, h in histories.items():
        h = np.asarray(h, dtype=float)
        if h.size:
            ax.semilogy(
                np.arange(h.size), h, marker="." if h.size < 60 else None, label=name, **_STYLES.get(name, {})
            )
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost")
    ax.grid(alpha=0.3, which="both")
    if ax.get_legend_handles_labels()[0]:  # gyro-only runs minimise nothing: no curve, no legend
        ax.legend()
    ax.set_title(title or "cost history")
    fig.tight_layout()
    _save(fig, path)
