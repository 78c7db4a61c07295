"""Panorama projections: equirectangular and cylindrical maps of world directions, and their extents.

Conventions (world z up, :mod:`orientrack.conventions`):

* Azimuth ``θ = atan2(-y, x)``: world +x has θ = 0, turning right (toward world -y) increases θ.
* Equirectangular, full extent, W x H: direction d lands at column ``(θ + π)/(2π) W`` and row
  ``(π/2 - asin z)/π H``: world +x at the centre column, -y to the right of it, up at the top.
* Cylindrical: the same azimuth, vertical coordinate the height on the unit cylinder
  ``h = z / sqrt(x² + y²)`` (tan of the elevation); rows are ``(h_top - h) × pixels_per_rad``.

Panorama coordinates are continuous and edge-based: pixel (r, c) covers [c, c+1) x [r, r+1), its centre is
at (c + 0.5, r + 0.5). A :class:`PanoGrid` holds one such map (projection, size, scale, offset); grids that
span the full 360° wrap around in columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.errors import OrientrackError

Array = NDArray[np.float64]

PROJECTIONS = ("equirect", "cylindrical")
TWO_PI = 2.0 * math.pi
DEFAULT_MAX_ELEVATION_RAD = math.radians(65.0)
"""Cylindrical panoramas are cut at this elevation (the height tan(e) runs to infinity at the poles)."""


@dataclass(frozen=True)
class PanoGrid:
    """A panorama pixel grid.

    Attributes:
        projection: "equirect" (vertical coordinate: elevation, rad) or "cylindrical" (height tan(elevation)).
        width, height: size in pixels.
        az_left_rad: azimuth θ = atan2(-y, x) of the left edge of column 0, rad.
        cols_per_rad: columns per radian of azimuth.
        top: vertical coordinate of the top edge of row 0 (elevation in rad, or height).
        rows_per_unit: rows per unit of the vertical coordinate (downward).
    """

    projection: str
    width: int
    height: int
    az_left_rad: float
    cols_per_rad: float
    top: float
    rows_per_unit: float

    @property
    def wraps(self) -> bool:
        """True when the columns span the full 360° (column indices wrap modulo the width)."""
        return abs(self.width / self.cols_per_rad - TWO_PI) < 1e-9 * TWO_PI


def _check_projection(projection: str) -> None:
    if projection not in PROJECTIONS:
        raise OrientrackError(f"expected projection in {PROJECTIONS}, got {projection!r}")


def azimuth_rad(d_world: ArrayLike) -> Array:
    """Azimuth θ = atan2(-y, x) of world directions (0 at +x, increasing toward -y), in (-π, π].

    Args:
        d_world: (..., 3) directions in the world frame (any length).
    Returns:
        (...,) rad.
    """
    d = np.asarray(d_world)
    return np.arctan2(-d[..., 1], d[..., 0])


def vertical_coord(projection: str, d_world: ArrayLike) -> Array:
    """Vertical panorama coordinate: elevation asin(z/|d|) (equirect) or height z/sqrt(x²+y²) (cylindrical).

    Args:
        projection: "equirect" or "cylindrical".
        d_world: (..., 3) world directions (any length).
    Returns:
        (...,) elevation in rad, or height (unitless; ±inf straight up/down).
    """
    _check_projection(projection)
    d = np.asarray(d_world)
    rho = np.hypot(d[..., 0], d[..., 1])
    if projection == "equirect":
        return np.arctan2(d[..., 2], rho)
    with np.errstate(divide="ignore", invalid="ignore"):
        return d[..., 2] / rho


def equirect_from_dirs(d_world: ArrayLike, width: int, height: int) -> tuple[Array, Array]:
    """Full-sphere equirectangular coordinates of world directions.

    Args:
        d_world: (..., 3) world directions (any length).
        width, height: panorama size in pixels.
    Returns:
        col, row: (...,) continuous edge-based coordinates, col = (θ + π)/(2π) W in [0, W],
        row = (π/2 - elevation)/π H in [0, H].
    """
    d = np.asarray(d_world, dtype=float)
    col = (azimuth_rad(d) + math.pi) / TWO_PI * width
    row = (math.pi / 2 - vertical_coord("equirect", d)) / math.pi * height
    return col, row


def dirs_from_equirect(col: ArrayLike, row: ArrayLike, width: int, height: int) -> Array:
    """Unit world directions of full-sphere equirectangular coordinates (inverse of :func:`equirect_from_dirs`).

    Args:
        col, row: (...,) continuous edge-based coordinates (pixel centres at c + 0.5, r + 0.5).
        width, height: panorama size in pixels.
    Returns:
        (..., 3) unit world directions.
    """
    theta = np.asarray(col, dtype=float) / width * TWO_PI - math.pi
    elev = math.pi / 2 - np.asarray(row, dtype=float) / height * math.pi
    ce = np.cos(elev)
    return np.stack([ce * np.cos(theta), -ce * np.sin(theta), np.sin(elev)], axis=-1)


def grid_from_dirs(grid: PanoGrid, d_world: ArrayLike) -> tuple[Array, Array]:
    """Continuous panorama coordinates of world directions on a grid.

    Args:
        grid: the panorama grid.
        d_world: (..., 3) world directions (any length).
    Returns:
        col, row: (...,) edge-based coordinates; col in [0, 2π cols_per_rad) measured rightward from the
        grid's left edge (so columns >= width are outside a grid that does not wrap); row may fall outside
        [0, height) (and is ±inf for straight up/down in cylindrical).
    """
    d = np.asarray(d_world)
    col = np.mod(azimuth_rad(d) - grid.az_left_rad, TWO_PI) * grid.cols_per_rad
    row = (grid.top - vertical_coord(grid.projection, d)) * grid.rows_per_unit
    return col, row


def column_azimuths(grid: PanoGrid, cols: ArrayLike) -> Array:
    """Azimuth θ (rad) of column centres ``cols + 0.5``."""
    return grid.az_left_rad + (np.asarray(cols, dtype=float) + 0.5) / grid.cols_per_rad


def row_profile(grid: PanoGrid, rows: ArrayLike) -> tuple[Array, Array]:
    """Horizontal and vertical parts of the direction of row centres ``rows + 0.5``.

    The (not normalised for cylindrical) direction of pixel (r, c) is
    ``rho[r] (cos θ_c, -sin θ_c, 0) + zeta[r] (0, 0, 1)``; equirect gives (cos e, sin e), cylindrical (1, h).

    Args:
        grid: the panorama grid.
        rows: (n,) row indices.
    Returns:
        rho, zeta: (n,) each.
    """
    vert = grid.top - (np.asarray(rows, dtype=float) + 0.5) / grid.rows_per_unit
    if grid.projection == "equirect":
        return np.cos(vert), np.sin(vert)
    return np.ones_like(vert), vert


def grid_dirs(grid: PanoGrid, rows: ArrayLike | None = None, cols: ArrayLike | None = None) -> Array:
    """Unit world directions of panorama pixel centres.

    Args:
        grid: the panorama grid.
        rows, cols: optional 1-D index ranges (default: all).
    Returns:
        (len(rows), len(cols), 3) unit world directions.
    """
    rows = np.arange(grid.height) if rows is None else np.asarray(rows)
    cols = np.arange(grid.width) if cols is None else np.asarray(cols)
    rho, zeta = row_profile(grid, rows)
    th = column_azimuths(grid, cols)
    d = np.stack(
        np.broadcast_arrays(
            rho[:, None] * np.cos(th)[None, :], -rho[:, None] * np.sin(th)[None, :], zeta[:, None]
        ),
        axis=-1,
    )
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def full_grid(
    projection: str,
    size: tuple[int, int] | None = None,
    pixels_per_rad: float = 300.0,
    max_elevation_rad: float = DEFAULT_MAX_ELEVATION_RAD,
) -> PanoGrid:
    """The full-extent grid: 360° of azimuth; ±90° elevation (equirect) or ±max_elevation (cylindrical).

    Args:
        projection: "equirect" or "cylindrical".
        size: optional (width, height) in pixels; default from pixels_per_rad.
        pixels_per_rad: resolution when size is None.
        max_elevation_rad: vertical half-extent of a cylindrical grid.
    Returns:
        PanoGrid with az_left = -π (world +x at the centre column).
    """
    _check_projection(projection)
    v_top = math.pi / 2 if projection == "equirect" else math.tan(max_elevation_rad)
    if size is None:
        if not pixels_per_rad > 0:
            raise OrientrackError(f"expected pixels_per_rad > 0, got {pixels_per_rad!r}")
        size = (round(TWO_PI * pixels_per_rad), round(2 * v_top * pixels_per_rad))
    w, h = _check_pano_size(size)
    return PanoGrid(projection, w, h, -math.pi, w / TWO_PI, v_top, h / (2 * v_top))


def _check_pano_size(size: tuple[int, int]) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError):
        raise OrientrackError(f"expected size=(width, height) in pixels, got {size!r}") from None
    if w < 2 or h < 2:
        raise OrientrackError(f"expected a panorama size of at least 2 x 2 pixels, got {size!r}")
    return w, h


def auto_grid(
    projection: str,
    d_world: ArrayLike,
    size: tuple[int, int] | None = None,
    pixels_per_rad: float = 300.0,
    max_elevation_rad: float = DEFAULT_MAX_ELEVATION_RAD,
    full_circle_gap_rad: float = math.radians(10.0),
    sees_pole: tuple[bool, bool] = (False, False),
) -> PanoGrid:
    """A grid just large enough for the given directions (the frames' footprints).

    Horizontally the grid spans the complement of the largest azimuth gap between the directions, or the full
    circle (with world +x at the centre) when no gap exceeds ``full_circle_gap_rad``. Vertically it spans the
    directions' range, up to the pole when a frame sees it (equirect) or up to ±max_elevation (cylindrical).

    Args:
        projection: "equirect" or "cylindrical".
        d_world: (..., 3) world directions bounding the content (e.g. every frame's border).
        size: optional (width, height); the scales then follow from the extent (independently per axis).
        pixels_per_rad: resolution (columns per rad of azimuth, rows per unit of the vertical coordinate)
            when size is None.
        max_elevation_rad: cut of a cylindrical grid.
        full_circle_gap_rad: largest azimuth gap still treated as full coverage.
        sees_pole: (north, south): whether some frame contains straight up / straight down.
    Returns:
        PanoGrid.
    """
    _check_projection(projection)
    d = np.asarray(d_world, dtype=float).reshape(-1, 3)
    if len(d) == 0:
        raise OrientrackError("expected at least one direction to size the panorama, got none")
    if not pixels_per_rad > 0:
        raise OrientrackError(f"expected pixels_per_rad > 0, got {pixels_per_rad!r}")
    theta = np.sort(azimuth_rad(d))
    gaps = np.diff(np.concatenate([theta, theta[:1] + TWO_PI]))
    i = int(np.argmax(gaps))
    pad = 2.0 / pixels_per_rad
    if gaps[i] <= full_circle_gap_rad or sees_pole[0] or sees_pole[1]:
        az_left, az_span = -math.pi, TWO_PI
    else:
        az_left = theta[(i + 1) % len(theta)] - pad
        az_span = min(TWO_PI, TWO_PI - gaps[i] + 2 * pad)
    vert = vertical_coord(projection, d)
    v_cap = math.pi / 2 if projection == "equirect" else math.tan(max_elevation_rad)
    v_top = v_cap if sees_pole[0] else min(v_cap, float(np.max(vert)) + pad)
    v_bot = -v_cap if sees_pole[1] else max(-v_cap, float(np.min(vert)) - pad)
    if size is None:
        w = max(2, math.ceil(az_span * pixels_per_rad - 1e-9))
        h = max(2, math.ceil((v_top - v_bot) * pixels_per_rad - 1e-9))
        # Keep the exact scale; a full circle keeps width/(2π) as its scale so that the columns wrap.
        sx = w / TWO_PI if az_span == TWO_PI else pixels_per_rad
        return PanoGrid(projection, w, h, float(az_left), sx, v_top, float(pixels_per_rad))
    w, h = _check_pano_size(size)
    return PanoGrid(projection, w, h, float(az_left), w / az_span, v_top, h / (v_top - v_bot))
