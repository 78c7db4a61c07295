"""A frame's footprint on the panorama: the rectangles of panorama pixels it can touch, and its map on coarse nodes.

Per frame, the map (panorama pixel -> frame pixel, ``π(K R_cam_world d)``) is computed exactly on a coarse grid of
nodes, one every ``step`` panorama pixels, over the rows and columns the projected frame border spans (every
column, from the pole, for a frame that sees a pole). The nodes tell which coarse cells can touch the frame; the
footprint is cut into bands of rows, and each band into the column runs of such cells. Only those rectangles are
sampled (:mod:`orientrack.panorama.warp`). For a frame wholly in front of the camera, the interpolated map of a
pixel is a convex combination of its cell's corner nodes, which tells exactly which cells can read the frame; each
band is then cut into parts of a few dozen rows, and only each part's own run of such cells is sampled (about 9 %
fewer samples than the band's run at 4096 x 2048; the skipped samples are zeros, so the result does not change).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from orientrack.panorama.camera import Camera, border_pixels
from orientrack.panorama.lens import LensView, project_lens, view_bearings
from orientrack.panorama.projection import TWO_PI, PanoGrid, azimuth_rad, row_profile, vertical_coord

Z_MIN = 0.05  # interpolate a rectangle's map only where every node is well in front of the camera
_PAD = 16  # least zero border around the frame that OpenCV samples (pixels)


class Rect(NamedTuple):
    """A panorama rectangle [r0, r1) x [c0, c1) (row and column indices)."""

    r0: int
    r1: int
    c0: int
    c1: int


@dataclass(frozen=True)
class FramePlan:
    """One frame's footprint: the rectangles to sample and the exact map at the coarse nodes over them.

    Node (i, j) of the block sits at panorama pixel ``((kr0 + i + 0.5) step - 0.5, (kc0 + j + 0.5) step - 0.5)``
    (index-centred); u, v are its coordinates in the sampled frame (index-centred frame pixel + the context's
    pad, clamped into the padded frame; meaningless where z <= 0), z its depth; ``front``: every node of the
    block is well in front of the camera (z > Z_MIN), so no rectangle needs the exact map. ``parts``: for each
    rectangle, the smaller rectangles inside it that hold every pixel with a nonzero sample (the map is computed
    over the rectangle, the frame sampled over its parts only), or None: sample whole rectangles.
    """

    rects: list[Rect]
    u: NDArray[np.float32]
    v: NDArray[np.float32]
    z: NDArray[np.float32]
    kr0: int
    kc0: int
    front: bool = False
    parts: list[list[Rect]] | None = None


def _cell(i: NDArray[np.int64], s: int) -> NDArray[np.int64]:
    """Index k of the coarse cell (between nodes k and k + 1) holding pixel i, nodes at (k + 0.5) s - 0.5."""
    return (2 * i + 1 - s) // (2 * s)


def _cell_int(i: int, s: int) -> int:
    """_cell for one pixel index."""
    return (2 * i + 1 - s) // (2 * s)


def _first_px_int(k: int, s: int) -> int:
    """_first_px for one cell index."""
    return -((1 - (2 * k + 1) * s) // 2)


def _first_px(k: NDArray[np.int64], s: int) -> NDArray[np.int64]:
    """First pixel of coarse cell k: the smallest i with (i + 0.5) / s - 0.5 >= k."""
    return -((1 - (2 * k + 1) * s) // 2)


class FootprintPlanner:
    """Per panorama grid and camera, what the planning of every frame's footprint needs, and the planning.

    Args:
        grid: the panorama grid.
        camera: the camera.
        opencv: the maps are for OpenCV's remap: interpolated between the nodes (when map_step > 1) and in the
            pixels of the frame padded by :attr:`pad` zero pixels, every coordinate clamped into it (:attr:`clamp`).
        band_rows: rows per footprint band (the map is interpolated over a band's column run at once, plus one
            node beyond it on every side). 144 rather than 96 rows: 4.4 rather than 6.6 rectangles per frame at
            4096 x 2048 (so fewer resize calls; about as many pixels interpolated), about 3 % faster, same result.
        n_border: border points per frame edge.
        map_step: coarse node spacing in panorama pixels, capped so a step spans <= 0.01 rad (map_step 1: every
            pixel exact).
        sub_rows: with OpenCV and a frame wholly in front, each band is cut into parts of about this many rows,
            each sampled over its own column run (fewer samples outside the frame; same result).
        lens: the frames' distortion (:func:`orientrack.panorama.lens.lens_view`), or None: the node maps go
            through it (:func:`~orientrack.panorama.lens.project_lens`, whose margin stands for a pinhole's depth),
            its border is sampled as finely in angle as a 60-degree pinhole's, and its margins use its largest
            pixels per radian.
    """

    def __init__(
        self,
        grid: PanoGrid,
        camera: Camera,
        *,
        opencv: bool,
        band_rows: int = 144,
        n_border: int = 64,
        map_step: int = 8,
        sub_rows: int = 36,
        lens: LensView | None = None,
    ) -> None:
        self.grid, self.camera, self.lens = grid, camera, lens
        # Interpolate over at most ~0.01 rad, where the map's curvature error stays below ~0.01 px.
        cap = int(0.01 * min(grid.cols_per_rad, grid.rows_per_unit))
        if lens is not None and lens.px_per_rad <= 2.0 * min(grid.cols_per_rad, grid.rows_per_unit):
            # The exact map through a lens costs ten pinhole ones a pixel; where its frame is at most twice as fine
            # as the panorama anywhere, a step of 2 interpolates within 0.01 px (a fisheye's, tested).
            cap = max(cap, 2)
        s = self.step = max(1, min(int(map_step) if map_step > 1 else 8, cap))
        self.interpolate = opencv and map_step > 1 and s > 1
        self.band_rows = max(s, (int(band_rows) // s) * s)
        self.n_sub = max(1, round(self.band_rows / max(1, int(sub_rows))))
        self.sub_rows = -(-self.band_rows // self.n_sub)
        # Parts as row offsets from a plan's first row (a multiple of the step): [off0, off1), their band, and
        # the cell rows a..e they touch, counted from the plan's first node row.
        b0 = np.arange(0, grid.height + self.band_rows, self.band_rows)
        off0 = (b0[:, None] + self.sub_rows * np.arange(self.n_sub)).ravel()
        off1 = np.minimum(off0 + self.sub_rows, np.repeat(b0 + self.band_rows, self.n_sub))
        ok = off0 < off1
        self._part_off0_np, self._part_off1_np = off0[ok], off1[ok]
        self._part_a_np, self._part_e_np = _cell(off0[ok], s) + 1, _cell(off1[ok] - 1, s) + 1
        self._part_band_np = np.repeat(np.arange(len(b0)), self.n_sub)[ok]
        # Nodes k = -1, 0, 1, ... at pixel (k + 0.5) s - 0.5, stored at index k + 1: where cv2.resize puts
        # them when it enlarges by the factor s.
        kc = np.arange(-1, -(-grid.width // s) + 2)
        kr = np.arange(-1, -(-grid.height // s) + 2)
        thk = grid.az_left_rad + (kc + 0.5) * s / grid.cols_per_rad
        self.cos_k, self.sin_k = np.cos(thk), np.sin(thk)
        self.rho_k, self.zeta_k = row_profile(grid, (kr + 0.5) * s - 0.5)
        self._rho_k32 = self.rho_k.astype(np.float32)
        n = n_border
        # A lens's border points as close in angle as a 60-degree pinhole's (it has fewer pixels a radian).
        if lens is not None:
            n = max(n, math.ceil(max(camera.width, camera.height) / (0.018 * min(camera.fx, camera.fy))))
        self.border_cam = view_bearings(camera, lens, border_pixels(camera, n))
        # A pixel inside the frame has a node within half a cell diagonal; in frame pixels that is at most
        # 0.71 step times the largest magnification (frame pixels per panorama pixel, at the frame's corner).
        if lens is None:
            cos_corner = float(self.border_cam[:, 2].min())
            px_per_rad = max(camera.fx, camera.fy) / cos_corner**2
        else:
            px_per_rad = lens.px_per_rad
        mag = px_per_rad / min(grid.cols_per_rad, grid.rows_per_unit)
        self.margin_px = 0.75 * s * mag + 1.0
        # OpenCV samples a copy of the premultiplied frame with a zero border of `pad` pixels, and every map
        # coordinate is clamped into that padded image: the same samples as a constant-zero border, and
        # cv2.remap with BORDER_REPLICATE is about twice as fast on pixels inside its image as with
        # BORDER_CONSTANT, but ten times slower outside. Maps for OpenCV are in this padded frame's pixels.
        # Coarse nodes are clamped too: a node moved that way is more than `pad` pixels outside the frame, and
        # the map changes by at most s * mag per node step, so with pad >= 2 s mag + 2 every pixel of its cells
        # still samples the zero border.
        self.pad = max(_PAD, math.ceil(2 * s * mag) + 2) if opencv else 0
        p = self.pad
        self.clamp = (float(camera.width + 2 * p - 2), float(camera.height + 2 * p - 2))
        self._clamp_uv = np.array(self.clamp, np.float32).reshape(2, 1, 1)
        # The region of the sampled frame a bilinear sample can take a nonzero value from: (lo, hi) in u and v.
        eps = 1e-3  # the resized map may leave its nodes' hull by float rounding
        self._box_lo = np.full((2, 1, 1), p - 1.0 - eps, np.float32)
        self._box_hi = np.array([p + camera.width + eps, p + camera.height + eps], np.float32).reshape(
            2, 1, 1
        )
        self._K_src = camera.K + p * np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])

    def extents(self, R_world_cam: NDArray) -> NDArray[np.int64]:  # noqa: N803
        """Grid rows [lo, hi) and columns [c_lo, c_hi) that each frame's projected border spans (plus a margin).

        A frame whose border winds around a pole spans every column, from that pole to its border; one that
        crosses the ±π seam of a 360° grid spans every column (the coarse nodes then pick the runs).

        Args:
            R_world_cam: (K, 3, 3) camera orientations.
        Returns:
            (K, 4) int64 (lo, hi, c_lo, c_hi); hi <= lo where a frame misses the grid.
        """
        g, m = self.grid, self.step + 2
        R = np.asarray(R_world_cam, dtype=float).reshape(-1, 3, 3)
        d = np.einsum("pj,kij->kpi", self.border_cam, R)
        az = azimuth_rad(d)
        step = np.roll(az, -1, axis=1) - az
        step -= TWO_PI * np.round(step / TWO_PI)  # each step along the border, wrapped to [-π, π]
        winding = step.sum(axis=1)
        th = az[:, :1] + np.concatenate([np.zeros((len(R), 1)), np.cumsum(step[:, :-1], axis=1)], axis=1)
        with np.errstate(invalid="ignore"):
            row = (g.top - vertical_coord(g.projection, d)) * g.rows_per_unit
        row = np.nan_to_num(row, nan=0.0, posinf=1e9, neginf=-1e9)
        lo = np.clip(np.floor(row.min(axis=1)) - m, 0, g.height)
        hi = np.clip(np.ceil(row.max(axis=1)) + m, 0, g.height)
        w_full = TWO_PI * g.cols_per_rad
        col = (th - g.az_left_rad) * g.cols_per_rad
        col -= np.floor(col.min(axis=1, keepdims=True) / w_full) * w_full
        cl, ch = np.floor(col.min(axis=1)) - m, np.ceil(col.max(axis=1)) + m
        miss = np.zeros(len(R), bool)
        if g.wraps:
            full = (ch - cl >= g.width) | (cl < 0) | (ch > g.width)
            c_lo, c_hi = np.where(full, 0, cl), np.where(full, g.width, ch)
        else:  # the union of the border's column span and its copies one turn left and right, clipped
            shifts = np.round(np.array([-1.0, 0.0, 1.0]) * w_full)
            a = np.maximum(0, cl[:, None] + shifts)
            e = np.minimum(g.width, ch[:, None] + shifts)
            hit = e > a
            miss = ~hit.any(axis=1)
            c_lo = np.where(miss, 0, np.where(hit, a, np.inf).min(axis=1))
            c_hi = np.where(miss, 0, np.where(hit, e, -np.inf).max(axis=1))
        pole = np.abs(winding) > math.pi  # the border goes around a pole: the frame sees it
        north = R[:, 2, 2] > 0  # optical axis up
        lo = np.where(pole & north, 0, lo)
        hi = np.where(pole & ~north, g.height, hi)
        c_lo, c_hi = np.where(pole, 0, c_lo), np.where(pole, g.width, c_hi)
        hi = np.where(miss & ~pole, lo, hi)
        return np.stack([lo, hi, c_lo, c_hi], axis=1).astype(np.int64)

    def plan(
        self,
        R_world_cam: NDArray,  # noqa: N803
        extent: NDArray | None = None,
        tight: bool = True,
    ) -> FramePlan | None:
        """The frame's footprint rectangles and the exact map at the coarse nodes over them (None: unseen).

        Rectangles start on multiples of the step; together they hold every panorama pixel whose map falls
        inside the frame (tested).

        Args:
            R_world_cam: (3, 3) camera orientation.
            extent: its row of :meth:`extents` (computed here when None; batch them for many frames).
            tight: plan parts (see :meth:`_tight_rects`) where the map is interpolated and wholly in front; else
                (and elsewhere) the band runs of the cells with a node near the frame, without parts.
        Returns:
            FramePlan, or None when the frame misses the grid.
        """
        s, cam = self.step, self.camera
        lo, hi, c_lo, c_hi = (self.extents(R_world_cam)[0] if extent is None else extent).tolist()
        if hi <= lo or c_hi <= c_lo:
            return None
        lo, c_lo = (lo // s) * s, (c_lo // s) * s
        kr0, kr1 = lo // s - 1, -(-hi // s)  # nodes kr0..kr1 (inclusive) cover every rectangle below
        kc0, kc1 = c_lo // s - 1, -(-c_hi // s)
        lens = self.lens
        M = self._K_src @ R_world_cam.T if lens is None else R_world_cam.T
        ir, jc = slice(kr0 + 1, kr1 + 2), slice(kc0 + 1, kc1 + 2)
        # _combine's arithmetic (same rounding) into a fresh buffer, with the node rows' rho in float32 cached.
        a = (M[:, :1] * self.cos_k[jc] - M[:, 1:2] * self.sin_k[jc]).astype(np.float32)
        b = (M[:, 2:] * self.zeta_k[ir]).astype(np.float32)
        XYZ = np.multiply(self._rho_k32[None, ir, None], a[:, None, :])
        XYZ += b[:, :, None]
        # Through a lens: its pixels, and how far inside what it images (as Z is for a pinhole).
        if lens is not None:
            u_l, v_l, margin = project_lens(lens, *XYZ)
            XYZ = np.stack([u_l + np.float32(self.pad), v_l + np.float32(self.pad), margin])
        X, Y, Z = XYZ
        all_front = bool(Z.min() > Z_MIN)
        r0 = np.arange(lo, hi, self.band_rows)
        r1 = np.minimum(r0 + self.band_rows, hi)
        if tight and self.interpolate and all_front:
            uv = XYZ[:2] if lens is not None else np.divide(XYZ[:2], Z, out=XYZ[:2])
            np.maximum(uv, np.float32(0.0), out=uv)  # np.clip(uv, 0, clamp): no NaN in front of the camera
            np.minimum(uv, self._clamp_uv, out=uv)
            rects, parts = self._tight_rects(uv, r0, r1, kr0, kc0, c_lo, c_hi)
            return FramePlan(rects, uv[0], uv[1], Z, kr0, kc0, True, parts)
        front = Z > 1e-6
        if lens is not None:
            u, v = X, Y
        else:
            with np.errstate(divide="ignore", invalid="ignore"):  # meaningless behind the camera (z <= 0)
                u, v = np.divide(X, Z, out=X), np.divide(Y, Z, out=Y)
        # Near the frame: |u - centre| < half width + margin (same for v), and in front.
        m = self.margin_px
        hw, hh = cam.width / 2.0, cam.height / 2.0
        near = np.abs(u - np.float32(hw - 0.5 + self.pad)) < np.float32(hw + 0.5 + m)
        near &= np.abs(v - np.float32(hh - 0.5 + self.pad)) < np.float32(hh + 0.5 + m)
        near &= front
        if self.pad:
            np.clip(u, 0.0, self.clamp[0], out=u)
            np.clip(v, 0.0, self.clamp[1], out=v)
        cell = near[:-1] | near[1:]
        cell = cell[:, :-1] | cell[:, 1:]  # cells kr0.., kc0..: one of the four corner nodes is near
        # Bands of rows; in each, the runs of cells that can touch the frame.
        band = _or_rows(cell, _cell(r0, s) - kr0, _cell(r1 - 1, s) - kr0)
        ib, cs, ce = _runs(band)
        f0 = np.maximum(c_lo, _first_px(kc0 + cs, s))
        f1 = np.minimum(c_hi, _first_px(kc0 + ce, s))
        ok = f1 > f0
        rows = ib[ok]
        rects = [
            Rect(top, bottom, left, right)
            for top, bottom, left, right in zip(
                r0[rows].tolist(),
                r1[rows].tolist(),
                ((f0[ok] // s) * s).tolist(),
                f1[ok].tolist(),
                strict=True,
            )
        ]
        return FramePlan(rects, u, v, Z, kr0, kc0, all_front)

    def _tight_rects(
        self,
        uv: NDArray[np.float32],
        r0: NDArray[np.int64],
        r1: NDArray[np.int64],
        kr0: int,
        kc0: int,
        c_lo: int,
        c_hi: int,
    ) -> tuple[list[Rect], list[list[Rect]]]:
        """Band rectangles and their parts for an interpolated map wholly in front of the camera.

        The interpolated map of a pixel is a convex combination of its cell's four corner nodes, so a cell can
        give a nonzero sample only if its corners are not all on the far side of one edge of the region
        (-1, W) x (-1, H) (frame pixels) that bilinear samples read: exact, no margin. Each band of
        ``band_rows`` is cut into parts of ``sub_rows``; a part's rectangle spans the rows and the run of such
        cells in it; the band's rectangle (where the map is interpolated) is the bounding box of its parts.

        Args:
            uv: (2, n_r, n_c) clamped node coordinates u, v in the sampled frame (padded pixels).
            r0, r1: the bands' first and end rows.
            kr0, kc0: node indices of uv[:, 0, 0].
            c_lo, c_hi: the frame's column extent.
        Returns:
            rects (one per band run, disjoint) and, for each, its parts (disjoint, inside it).
        """
        s = self.step
        # Per node: on the inner side of each of the four edges; per cell: some corner is, for every edge.
        side = np.concatenate([uv > self._box_lo, uv < self._box_hi])  # (4, n_r, n_c)
        side = side[:, :-1] | side[:, 1:]
        side = side[:, :, :-1] | side[:, :, 1:]
        cell = side[0] & side[1]
        cell &= side[2]
        cell &= side[3]
        n_rows, n_cols = cell.shape
        left = cell.argmax(axis=1)
        right = n_cols - np.ascontiguousarray(cell[:, ::-1]).argmax(axis=1)
        has = cell[np.arange(n_rows), left]
        rows = np.flatnonzero(has)
        if len(rows) == 0:
            return [], []
        if np.count_nonzero(cell) == int((right - left)[has].sum()):
            return self._single_run_parts(
                np.where(has, left, n_cols),
                np.where(has, right, 0),
                int(rows[0]),
                int(rows[-1]),
                int(r0[0]),
                int(r1[-1]),
                kr0,
                kc0,
                c_lo,
                c_hi,
            )
        # Parts: n_sub per band, sub_rows each (the last one of a band shorter).
        starts = r0[:, None] + self.sub_rows * np.arange(self.n_sub)
        keep = starts < r1[:, None]
        band_of = np.nonzero(keep)[0]
        p0 = starts[keep]
        p1 = np.minimum(p0 + self.sub_rows, r1[band_of])
        a, e = _cell(p0, s) - kr0, _cell(p1 - 1, s) - kr0
        first = _reduce_parts(np.minimum, np.where(has, np.arange(n_rows), n_rows), a, e)
        last = _reduce_parts(np.maximum, np.where(has, np.arange(n_rows), -1), a, e)
        t0 = np.maximum(p0, _first_px(kr0 + first, s))
        t1 = np.minimum(p1, _first_px(kr0 + last + 1, s))
        part = _or_rows(cell, a, e)
        jp, cs, ce = _runs(part)
        x0 = np.maximum(c_lo, _first_px(kc0 + cs, s))
        x1 = np.minimum(c_hi, _first_px(kc0 + ce, s))
        y0, y1 = t0[jp], t1[jp]
        ok = (x1 > x0) & (y1 > y0)
        jp, cs, x0, x1, y0, y1 = jp[ok], cs[ok], x0[ok], x1[ok], y0[ok], y1[ok]
        # Each part's run lies in one run of its band (the OR of the band's parts): find it.
        bands = np.logical_or.reduceat(part, np.searchsorted(band_of, np.arange(len(r0))), axis=0)
        ib, bs, _ = _runs(bands)
        w = part.shape[1] + 1
        run = np.searchsorted(ib * w + bs, band_of[jp] * w + cs, side="right") - 1
        order = np.argsort(run, kind="stable")
        return _group_parts(run[order], x0[order], x1[order], y0[order], y1[order], s)

    def _single_run_parts(
        self,
        left: NDArray[np.int64],
        right: NDArray[np.int64],
        row_first: int,
        row_last: int,
        lo: int,
        hi: int,
        kr0: int,
        kc0: int,
        c_lo: int,
        c_hi: int,
    ) -> tuple[list[Rect], list[list[Rect]]]:
        """_tight_rects when every cell row holds one run [left, right) (cells; empty rows: left > right).

        A part's run spans its cell rows' runs, its rows are clipped to those from the first to the last cell row
        with a run; one rectangle per band, the bounding box of its parts. Vectorised over the parts.
        """
        s = self.step
        fp = _first_px_int
        top, bottom = fp(kr0 + row_first, s), fp(kr0 + row_last + 1, s)
        n = int(np.searchsorted(self._part_off0_np, hi - lo))  # parts starting above the plan's end row
        if n == 0:
            return [], []
        y0 = np.maximum(lo + self._part_off0_np[:n], top)
        y1 = lo + self._part_off1_np[:n]
        # Cell rows a..e of each part (a Python slice left[a : e + 1] would stop at the last row: so do these).
        last_row = len(left) - 1
        e = np.minimum(np.where(y1 <= hi, self._part_e_np[:n], _cell_int(hi - 1 - lo, s) + 1), last_row)
        a = np.minimum(self._part_a_np[:n], last_row)
        np.minimum(y1, min(hi, bottom), out=y1)
        x0 = np.maximum(c_lo, _first_px(kc0 + _reduce_parts(np.minimum, left, a, e), s))
        x1 = np.minimum(c_hi, _first_px(kc0 + _reduce_parts(np.maximum, right, a, e), s))
        ok = (y1 > y0) & (x1 > x0)
        return _group_parts(self._part_band_np[:n][ok], x0[ok], x1[ok], y0[ok], y1[ok], s)


def _or_rows(cell: NDArray[np.bool_], a: NDArray[np.int64], e: NDArray[np.int64]) -> NDArray[np.bool_]:
    """OR of the cell rows a_j..e_j for each j (a_{j+1} is e_j or e_j + 1: reduce [a_j, a_{j+1}), add e_j)."""
    out = np.logical_or.reduceat(cell, a, axis=0)
    out |= cell[e]
    return out


def _reduce_parts(
    op: np.ufunc, x: NDArray[np.int64], a: NDArray[np.int64], e: NDArray[np.int64]
) -> NDArray[np.int64]:
    """op (np.minimum or np.maximum) of x over the cell rows a_j..e_j of each part (as in _or_rows)."""
    return op(op.reduceat(x[: e[-1] + 1], a), x[e])


def _group_parts(
    run: NDArray[np.int64],
    x0: NDArray[np.int64],
    x1: NDArray[np.int64],
    y0: NDArray[np.int64],
    y1: NDArray[np.int64],
    s: int,
) -> tuple[list[Rect], list[list[Rect]]]:
    """Parts (sorted by the run they lie in) grouped into their runs' rectangles: bounding boxes, on the step."""
    if len(run) == 0:
        return [], []
    cut = np.flatnonzero(np.diff(run)) + 1
    g = np.concatenate([[0], cut])
    bx0 = (np.minimum.reduceat(x0, g) // s) * s
    by0 = (np.minimum.reduceat(y0, g) // s) * s
    bx1, by1 = np.maximum.reduceat(x1, g), np.maximum.reduceat(y1, g)
    rects = list(map(Rect._make, zip(by0.tolist(), by1.tolist(), bx0.tolist(), bx1.tolist(), strict=True)))
    flat = list(map(Rect._make, zip(y0.tolist(), y1.tolist(), x0.tolist(), x1.tolist(), strict=True)))
    bounds = [0, *cut.tolist(), len(flat)]
    return rects, [flat[i:j] for i, j in zip(bounds[:-1], bounds[1:], strict=True)]


def _runs(mask: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Runs of True in each row of a 2-D mask: row index, first column, end column (exclusive), row by row."""
    pad = np.zeros((len(mask), 1), np.int8)
    ib, ie = np.nonzero(np.diff(np.concatenate([pad, mask.view(np.int8), pad], axis=1), axis=1))
    return ib[::2], ie[::2], ie[1::2]
