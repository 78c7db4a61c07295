"""Backward warp: every panorama pixel inside a frame's footprint samples the frame bilinearly.

For a frame with orientation R_world_cam, a panorama pixel with world direction d is looked up at
``(u, v) = π(K R_cam_world d)`` (:mod:`orientrack.panorama.camera`). No holes, no moiré, at any panorama
resolution. Only the pixels of the frame's footprint are processed: the frame's border is projected into the
panorama, and the footprint is cut into bands of rows, each with its own column range (split in two where it
crosses the ±π seam of a 360° grid). A frame whose border winds around a pole covers every column from that
pole to its border.

The map is separable: the direction of pixel (r, c) is ``rho[r] (cos θ_c, -sin θ_c, 0) + zeta[r] ẑ``
(:func:`orientrack.panorama.projection.row_profile`), so ``K R_cam_world d`` costs two multiply-adds per
component and pixel. Sampling uses ``cv2.remap`` when OpenCV (the ``refine`` extra) is installed, and a NumPy
bilinear gather otherwise; both give the same result up to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from orientrack.errors import OrientrackError
from orientrack.panorama.blend import feather_at, feather_weights
from orientrack.panorama.camera import Camera, bearings_from_pixels, border_pixels
from orientrack.panorama.projection import TWO_PI, PanoGrid, azimuth_rad, row_profile, vertical_coord

BACKENDS = ("auto", "numpy", "opencv")
_BEHIND = -1.0e5  # pixel coordinate given to directions behind the camera: outside any image


def load_cv2(backend: str):  # noqa: ANN201 - returns the cv2 module or None
    """The cv2 module for the requested backend ("auto": if installed), or None for NumPy."""
    if backend not in BACKENDS:
        raise OrientrackError(f"expected backend in {BACKENDS}, got {backend!r}")
    if backend == "numpy":
        return None
    try:
        import cv2
    except ImportError:
        if backend == "opencv":
            raise OrientrackError(
                "backend='opencv' needs OpenCV: pip install 'orientrack[refine]' (or use backend='numpy')"
            ) from None
        return None
    return cv2


@dataclass(frozen=True)
class Rect:
    """A panorama rectangle [r0, r1) x [c0, c1) (row and column indices)."""

    r0: int
    r1: int
    c0: int
    c1: int


class WarpContext:
    """What the warp precomputes once per panorama grid and camera: row/column trigonometry, the frame border.

    Args:
        grid: the panorama grid.
        camera: the camera.
        cv2: the cv2 module (fast path) or None (NumPy).
        feather: weight samples by the feather ramp (else 1 inside the frame).
        band_rows: rows per footprint band.
        n_border: border points per frame edge.
        map_step: OpenCV path: exact map every map_step pixels, capped so a step spans <= 0.01 rad.
    """

    def __init__(
        self,
        grid: PanoGrid,
        camera: Camera,
        cv2=None,  # noqa: ANN001 - the cv2 module, or None for NumPy
        feather: bool = False,
        band_rows: int = 128,
        n_border: int = 64,
        map_step: int = 8,
    ) -> None:
        self.grid, self.camera, self.cv2, self.feather = grid, camera, cv2, feather
        # Interpolate over at most ~0.01 rad, where the map's curvature error stays below ~0.01 px.
        cap = int(0.01 * min(grid.cols_per_rad, grid.rows_per_unit))
        self.step = max(1, min(int(map_step), cap)) if cv2 is not None else 1
        self.band_rows = max(self.step, (int(band_rows) // self.step) * self.step)
        th = grid.az_left_rad + (np.arange(grid.width) + 0.5) / grid.cols_per_rad
        self.cos_c, self.sin_c = np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)
        rho, zeta = row_profile(grid, np.arange(grid.height))
        self.rho_r, self.zeta_r = rho.astype(np.float32), zeta.astype(np.float32)
        if self.step > 1:
            # Coarse samples k = -1, 0, 1, ... at fine positions (k + 0.5) step - 0.5, stored at index k + 1:
            # where cv2.resize puts them when it enlarges by the factor step.
            s = self.step
            kc = np.arange(-1, -(-grid.width // s) + 2)
            kr = np.arange(-1, -(-grid.height // s) + 2)
            thc = grid.az_left_rad + ((kc + 0.5) * s - 0.5 + 0.5) / grid.cols_per_rad
            self.cos_k, self.sin_k = np.cos(thc), np.sin(thc)
            self.rho_k, self.zeta_k = row_profile(grid, (kr + 0.5) * s - 0.5)
        self.border_cam = bearings_from_pixels(camera, border_pixels(camera, n_border))
        self.K = camera.K
        w4 = np.repeat(self._weight()[..., None], 4, axis=2)
        w4[..., 3] /= 255.0  # the alpha of an RGBA uint8 frame is 255
        self.w4 = w4

    def _weight(self) -> NDArray[np.float32]:
        c = self.camera
        return (
            feather_weights(c.width, c.height) if self.feather else np.ones((c.height, c.width), np.float32)
        )

    def footprint(self, R_world_cam: NDArray, margin: int = 2) -> list[Rect]:  # noqa: N803
        """Rectangles covering the frame's footprint in the panorama (clipped to the grid, aligned to the step)."""
        g = self.grid
        s = self.step
        d = self.border_cam @ R_world_cam.T
        az = azimuth_rad(d)
        th = np.unwrap(az)
        winding = th[-1] + math.remainder(az[0] - az[-1], TWO_PI) - th[0]
        row = (g.top - vertical_coord(g.projection, d)) * g.rows_per_unit
        row = np.nan_to_num(row, nan=0.0, posinf=1e9, neginf=-1e9)
        b = self.band_rows
        if abs(winding) > math.pi:  # the border goes around a pole: the frame sees it
            if R_world_cam[2, 2] > 0:  # optical axis points up: the north pole
                lo, hi = 0, math.ceil(row.max()) + margin
            else:
                lo, hi = math.floor(row.min()) - margin, g.height
            lo, hi = max(0, (lo // s) * s), min(g.height, hi)
            return [Rect(r, min(hi, r + b), 0, g.width) for r in range(lo, hi, b)]
        w_full = TWO_PI * g.cols_per_rad
        col = (th - g.az_left_rad) * g.cols_per_rad
        col -= math.floor(col.min() / w_full) * w_full
        step_len = np.hypot(np.diff(col, append=col[0]), np.diff(row, append=row[0]))
        reach = float(step_len.max()) + margin
        lo = max(0, ((math.floor(row.min()) - margin) // s) * s)
        hi = min(g.height, math.ceil(row.max()) + margin)
        if hi <= lo:
            return []
        starts = np.arange(lo, hi, b)
        ends = np.minimum(starts + b, hi)
        sel = (row[None, :] >= starts[:, None] - reach) & (row[None, :] <= ends[:, None] + reach)
        c_lo = np.floor(np.where(sel, col, np.inf).min(axis=1)) - margin
        c_hi = np.ceil(np.where(sel, col, -np.inf).max(axis=1)) + margin
        rects: list[Rect] = []
        for r0, r1, cl, ch in zip(starts.tolist(), ends.tolist(), c_lo.tolist(), c_hi.tolist(), strict=True):
            if not math.isfinite(cl):
                continue
            if ch - cl >= w_full and g.wraps:
                rects.append(Rect(r0, r1, 0, g.width))
                continue
            for k in (-1, 0, 1):
                a = max(0, int(cl) + round(k * w_full))
                e = min(g.width, int(ch) + round(k * w_full))
                if e > a:
                    rects.append(Rect(r0, r1, (a // s) * s, e))
        return rects

    def pixel_map(
        self,
        R_world_cam: NDArray,  # noqa: N803
        rect: Rect,
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Frame pixel coordinates (u, v) of the panorama pixels of a rectangle (-1e5 behind the camera).

        With OpenCV the map is computed exactly every ``step`` pixels and bilinearly interpolated in between
        (``cv2.resize``); the map is smooth, so the error is about a thousandth of a pixel (measured in the
        tests), far below the sampling's own resolution. Rectangles must start on multiples of the step.

        Args:
            R_world_cam: (3, 3) camera orientation.
            rect: panorama rectangle.
        Returns:
            u, v: (r1 - r0, c1 - c0) float32 index-centred frame coordinates.
        """
        M = self.K @ R_world_cam.T
        bh, bw = rect.r1 - rect.r0, rect.c1 - rect.c0
        s = self.step
        if s > 1:
            nr, nc = -(-bh // s) + 2, -(-bw // s) + 2
            ar, ac = rect.r0 // s, rect.c0 // s
            X, Y, Z = _combine(
                M,
                self.cos_k[ac : ac + nc],
                self.sin_k[ac : ac + nc],
                self.rho_k[ar : ar + nr],
                self.zeta_k[ar : ar + nr],
            )
            if Z.min() > 0.05:
                # Two single-channel resizes are faster than one two-channel resize in OpenCV.
                size = (nc * s, nr * s)
                lin = self.cv2.INTER_LINEAR
                u = self.cv2.resize((X / Z).astype(np.float32), size, interpolation=lin)[
                    s : s + bh, s : s + bw
                ]
                v = self.cv2.resize((Y / Z).astype(np.float32), size, interpolation=lin)[
                    s : s + bh, s : s + bw
                ]
                return u, v
        cs, sn = self.cos_c[rect.c0 : rect.c1], self.sin_c[rect.c0 : rect.c1]
        rho, zeta = self.rho_r[rect.r0 : rect.r1], self.zeta_r[rect.r0 : rect.r1]
        X, Y, Z = _combine(M.astype(np.float32), cs, sn, rho, zeta)
        behind = Z <= 1e-6
        np.divide(1.0, Z, out=Z)
        X *= Z
        Y *= Z
        if behind.any():
            X[behind] = _BEHIND
            Y[behind] = _BEHIND
        return X, Y

    def warp_frame(self, R_world_cam: NDArray, frame: NDArray[np.uint8], gain: float, sinks: list) -> None:  # noqa: N803
        """Backward-warp one frame into the accumulators.

        Args:
            R_world_cam: (3, 3) camera orientation.
            frame: (H, W, 3) uint8 frame.
            gain: factor on the frame's colours (gain compensation; 1.0 for none).
            sinks: objects with ``add_dense(r0, c0, prem)`` receiving premultiplied (h, w, 4) patches.
        """
        cv2 = self.cv2
        if cv2 is not None:
            w4 = self.w4 if gain == 1.0 else self.w4 * np.array([gain, gain, gain, 1.0], np.float32)
            prem = cv2.multiply(cv2.cvtColor(frame, cv2.COLOR_RGB2RGBA), w4, dtype=cv2.CV_32F)
        else:
            rgb = frame.astype(np.float32)
            if gain != 1.0:
                rgb *= np.float32(gain)
            weight_fn = make_weight_fn(self.feather, self.camera)
        for rect in self.footprint(R_world_cam):
            u, v = self.pixel_map(R_world_cam, rect)
            if cv2 is not None:
                patch = cv2.remap(prem, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            else:
                patch = sample_numpy(rgb, weight_fn, u, v)
            for sink in sinks:
                sink.add_dense(rect.r0, rect.c0, patch)


def _combine(M: NDArray, cs: NDArray, sn: NDArray, rho: NDArray, zeta: NDArray) -> list[NDArray[np.float32]]:
    """The three components of M d over a block, d = rho[r] (cos θ_c, -sin θ_c, 0) + zeta[r] ẑ."""
    out = []
    for k in range(3):
        a = (M[k, 0] * cs - M[k, 1] * sn).astype(np.float32)
        comp = np.multiply.outer(rho.astype(np.float32), a)
        comp += (M[k, 2] * zeta).astype(np.float32)[:, None]
        out.append(comp)
    return out


def sample_numpy(
    frame: NDArray[np.float32], weight_fn, u: NDArray[np.float32], v: NDArray[np.float32]
) -> NDArray[np.float32]:
    """Premultiplied bilinear samples (w r, w g, w b, w) of a frame at (u, v), zero outside the frame.

    Args:
        frame: (H, W, 3) float32 colours.
        weight_fn: callable(u, v) -> weights (1 inside, or the feather weight), evaluated where inside.
        u, v: (h, w) index-centred frame coordinates.
    Returns:
        (h, w, 4) float32.
    """
    hf, wf = frame.shape[:2]
    out = np.zeros(u.shape + (4,), np.float32)
    inside = (u >= -0.5) & (u <= wf - 0.5) & (v >= -0.5) & (v <= hf - 0.5)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return out
    uu = np.clip(u.reshape(-1)[idx], 0.0, wf - 1.0)
    vv = np.clip(v.reshape(-1)[idx], 0.0, hf - 1.0)
    x0 = np.minimum(np.floor(uu), wf - 2).astype(np.int64) if wf > 1 else np.zeros(len(uu), np.int64)
    y0 = np.minimum(np.floor(vv), hf - 2).astype(np.int64) if hf > 1 else np.zeros(len(vv), np.int64)
    ax = (uu - x0)[:, None]
    ay = (vv - y0)[:, None]
    flat = frame.reshape(-1, 3)
    i00 = y0 * wf + x0
    x1 = 1 if wf > 1 else 0
    y1 = wf if hf > 1 else 0
    top = flat[i00] * (1 - ax) + flat[i00 + x1] * ax
    bot = flat[i00 + y1] * (1 - ax) + flat[i00 + y1 + x1] * ax
    rgb = top * (1 - ay) + bot * ay
    w = weight_fn(u.reshape(-1)[idx], v.reshape(-1)[idx]).astype(np.float32)
    o = out.reshape(-1, 4)
    o[idx, :3] = rgb * w[:, None]
    o[idx, 3] = w
    return out


def make_weight_fn(feather: bool, camera: Camera):  # noqa: ANN201
    """Weight at continuous frame coordinates: feather ramp, or 1 inside the frame."""
    if feather:
        return lambda u, v: feather_at(u, v, camera.width, camera.height)
    return lambda u, v: np.ones(np.shape(u), np.float32)
