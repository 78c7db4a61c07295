"""Backward warp: every panorama pixel inside a frame's footprint samples the frame bilinearly.

Per frame, :mod:`orientrack.panorama.footprint` plans the rectangles of panorama pixels the frame can touch and
computes the exact map on coarse nodes over them. With OpenCV the map inside a rectangle is the bilinear
interpolation of the nodes (``cv2.resize``; the map is smooth, the error is about a thousandth of a frame pixel,
see the tests), and ``cv2.remap`` samples the frame; the NumPy fallback computes every pixel's map exactly and
gathers bilinearly. Both give the same result up to rounding.

The map is separable: the direction of pixel (r, c) is ``rho[r] (cos θ_c, -sin θ_c, 0) + zeta[r] ẑ``
(:func:`orientrack.panorama.projection.row_profile`), so ``K R_cam_world d`` costs two multiply-adds per
component and node.

Samples go to the blending accumulators as dense premultiplied patches ``(w r, w g, w b, w)``
(:mod:`orientrack.panorama.blend`): the frame is premultiplied by its weight once, so one 4-channel remap gives
colour and weight together. OpenCV samples that frame inside a zero border, with every map coordinate clamped
into it (see ``WarpContext``: the same samples, a faster remap). The remap and the map interpolation write into
buffers kept by the context (a fresh output array per rectangle costs a third of the remap's time in page
faults); the patches handed to the sinks are therefore only valid until the next rectangle.

A sink's ``source`` says what it samples: the frame (the default), or the multiband blend's two bands, its low band
premultiplied and its high band beside the weight; each part's map serves every source the sinks ask for.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from orientrack.errors import OrientrackError
from orientrack.panorama.blend import BAND_SIGMA_PX, WeightedAccumulator, feather_at, feather_weights
from orientrack.panorama.camera import Camera
from orientrack.panorama.footprint import Z_MIN, FootprintPlanner, FramePlan, Rect
from orientrack.panorama.lens import LensView, project_lens
from orientrack.panorama.projection import PanoGrid, row_profile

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


class WarpContext:
    """What the warp keeps per panorama grid and camera: the footprint planner (:attr:`planner`), the row and column
    trigonometry of the exact map, the weighted frame and the sampling buffers.

    Args:
        grid: the panorama grid.
        camera: the camera.
        cv2: the cv2 module (fast path) or None (NumPy).
        feather: weight samples by the feather ramp (else 1 inside the frame).
        band_rows, n_border, map_step, sub_rows: the footprint planning's
            (:class:`~orientrack.panorama.footprint.FootprintPlanner`); with OpenCV the map is interpolated
            between the coarse nodes, every ``map_step`` pixels (map_step 1: every pixel exact).
        lens: the frames' distortion (:func:`orientrack.panorama.lens.lens_view`): the map goes through it, the frames
            are sampled as they are; None for a pinhole camera.
        band_sigma_px: σ of the low band's Gaussian (frame pixels), for sinks of source "low" or "high"
            (:mod:`orientrack.panorama.blend`).
    """

    def __init__(
        self,
        grid: PanoGrid,
        camera: Camera,
        cv2=None,  # noqa: ANN001 - the cv2 module, or None for NumPy
        feather: bool = False,
        band_rows: int = 144,
        n_border: int = 64,
        map_step: int = 8,
        sub_rows: int = 36,
        lens: LensView | None = None,
        band_sigma_px: float = BAND_SIGMA_PX,
    ) -> None:
        self.grid, self.camera, self.cv2, self.feather, self.lens = grid, camera, cv2, feather, lens
        if not (math.isfinite(band_sigma_px) and band_sigma_px > 0):
            raise OrientrackError(f"expected band_sigma_px > 0 (frame pixels), got {band_sigma_px!r}")
        self.band_sigma_px = float(band_sigma_px)
        self.planner = FootprintPlanner(
            grid,
            camera,
            opencv=cv2 is not None,
            band_rows=band_rows,
            n_border=n_border,
            map_step=map_step,
            sub_rows=sub_rows,
            lens=lens,
        )
        planner = self.planner
        self.step, self.interpolate = planner.step, planner.interpolate
        self.pad, self._clamp = (
            planner.pad,
            planner.clamp,
        )  # the map's frame: padded, every coordinate clamped
        th = grid.az_left_rad + (np.arange(grid.width) + 0.5) / grid.cols_per_rad
        self.cos_c, self.sin_c = np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)
        rho, zeta = row_profile(grid, np.arange(grid.height))
        self.rho_r, self.zeta_r = rho.astype(np.float32), zeta.astype(np.float32)
        self.K = camera.K
        w4 = np.repeat(self._weight()[..., None], 4, axis=2)
        w4[..., 3] /= 255.0  # the alpha of an RGBA uint8 frame is 255
        self.w4 = w4  # times RGBA: (w r, w g, w b, w)
        self._buf: dict[str, NDArray[np.float32]] = {}
        self._rgba = np.empty((camera.height, camera.width, 4), np.uint8)
        p = self.pad
        padded = (camera.height + 2 * p, camera.width + 2 * p, 4)
        # The sampled images, each inside a zero border of `pad`: the premultiplied frame and, for the bands, the
        # premultiplied low band and the high band beside its weight (made when first asked for).
        self._prem = np.zeros(padded, np.float32)
        self._padded: dict[str, NDArray[np.float32]] = {"frame": self._prem}

    def _scratch(self, name: str, shape: tuple[int, ...]) -> NDArray[np.float32]:
        """A reusable float32 buffer of the given shape (grown as needed, never shrunk)."""
        n = math.prod(shape)
        buf = self._buf.get(name)
        if buf is None or buf.size < n:
            buf = self._buf[name] = np.empty(max(n, 1 << 16), np.float32)
        return buf[:n].reshape(shape)

    def _weight(self) -> NDArray[np.float32]:
        c = self.camera
        return (
            feather_weights(c.width, c.height) if self.feather else np.ones((c.height, c.width), np.float32)
        )

    def rect_map(self, plan: FramePlan, R_world_cam: NDArray, rect: Rect) -> tuple[NDArray, NDArray]:  # noqa: N803
        """Coordinates (u, v) in the sampled frame of a plan's rectangle: interpolated from the nodes, or exact.

        Args:
            plan: the frame's plan.
            R_world_cam: (3, 3) camera orientation.
            rect: one of plan.rects.
        Returns:
            u, v: (r1 - r0, c1 - c0) float32 index-centred frame coordinates plus the context's pad (far outside
            the frame behind the camera).
        """
        s = self.step
        bh, bw = rect.r1 - rect.r0, rect.c1 - rect.c0
        nr, nc = -(-bh // s) + 2, -(-bw // s) + 2
        i0, j0 = rect.r0 // s - 1 - plan.kr0, rect.c0 // s - 1 - plan.kc0
        if not self.interpolate or (not plan.front and plan.z[i0 : i0 + nr, j0 : j0 + nc].min() <= Z_MIN):
            u, v = self.pixel_map(R_world_cam, rect)
            if self.pad:
                np.clip(u + self.pad, 0.0, self._clamp[0], out=u)
                np.clip(v + self.pad, 0.0, self._clamp[1], out=v)
            return u, v
        size = (nc * s, nr * s)
        lin = self.cv2.INTER_LINEAR
        # Two single-channel resizes are faster than one two-channel resize in OpenCV.
        u = self._scratch("u", (nr * s, nc * s))
        v = self._scratch("v", (nr * s, nc * s))
        u = self.cv2.resize(plan.u[i0 : i0 + nr, j0 : j0 + nc], size, dst=u, interpolation=lin)
        v = self.cv2.resize(plan.v[i0 : i0 + nr, j0 : j0 + nc], size, dst=v, interpolation=lin)
        return u[s : s + bh, s : s + bw], v[s : s + bh, s : s + bw]

    def pixel_map(
        self,
        R_world_cam: NDArray,  # noqa: N803
        rect: Rect,
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Exact frame pixel coordinates (u, v) of the panorama pixels of a rectangle (-1e5 behind the camera),
        through the lens if the context has one.

        Args:
            R_world_cam: (3, 3) camera orientation.
            rect: panorama rectangle.
        Returns:
            u, v: (r1 - r0, c1 - c0) float32 index-centred frame coordinates.
        """
        cs, sn = self.cos_c[rect.c0 : rect.c1], self.sin_c[rect.c0 : rect.c1]
        rho, zeta = self.rho_r[rect.r0 : rect.r1], self.zeta_r[rect.r0 : rect.r1]
        if self.lens is not None:
            u, v, _ = project_lens(self.lens, *_combine(R_world_cam.T.astype(np.float32), cs, sn, rho, zeta))
            return u, v
        M = self.K @ R_world_cam.T
        X, Y, Z = _combine(M.astype(np.float32), cs, sn, rho, zeta)
        behind = Z <= 1e-6
        np.divide(1.0, Z, out=Z)
        X *= Z
        Y *= Z
        if behind.any():
            X[behind] = _BEHIND
            Y[behind] = _BEHIND
        return X, Y

    def warp_frame(
        self,
        R_world_cam: NDArray,  # noqa: N803
        frame: NDArray[np.uint8],
        gain: float,
        sinks: list,
        extent: NDArray | None = None,
    ) -> None:
        """Backward-warp one frame into the accumulators.

        Args:
            R_world_cam: (3, 3) camera orientation.
            frame: (H, W, 3) uint8 frame.
            gain: factor on the frame's colours (gain compensation; 1.0 for none).
            sinks: objects with ``add_dense(r0, c0, patch)`` receiving (h, w, 4) float32 patches of their
                ``source`` (default "frame": premultiplied; see :mod:`orientrack.panorama.blend`), valid during the
                call only; a sink with ``split_ok = False`` gets the band rectangles, no parts.
            extent: the frame's row of :meth:`FootprintPlanner.extents`, or None.
        """
        plan = self.planner.plan(R_world_cam, extent, tight=parts_ok(sinks))
        self.warp_planned(plan, R_world_cam, frame, gain, sinks)

    def plan_frames(
        self,
        R_world_cam: NDArray,  # noqa: N803
        extents: NDArray,
        tight: bool,
        chunk: int = 32,
    ) -> Iterator[FramePlan | None]:
        """Each frame's plan (:meth:`FootprintPlanner.plan`), in order, planned ``chunk`` frames at a time.

        Planning a few dozen frames back to back and then warping them keeps each loop's code and small arrays in
        the caches, which alternating for every frame evicts: 1-2 % of the stitch at 4096 x 2048.

        Args:
            R_world_cam: (K, 3, 3) camera orientations.
            extents: (K, 4) their rows of :meth:`FootprintPlanner.extents`.
            tight: plan parts (``parts_ok(sinks)`` for the sinks the plans will be warped into).
            chunk: frames planned at a time.
        Yields:
            K plans (None where a frame misses the grid).
        """
        plan = self.planner.plan
        for k0 in range(0, len(R_world_cam), chunk):
            k1 = k0 + chunk
            yield from [
                plan(R, e, tight=tight) for R, e in zip(R_world_cam[k0:k1], extents[k0:k1], strict=True)
            ]

    def warp_planned(
        self,
        plan: FramePlan | None,
        R_world_cam: NDArray,  # noqa: N803
        frame: NDArray[np.uint8],
        gain: float,
        sinks: list,
    ) -> None:
        """:meth:`warp_frame` with the frame's plan already made (``tight=parts_ok(sinks)``; None: unseen)."""
        if plan is None:
            return
        cv2 = self.cv2
        groups: dict[str, list] = {}
        for sink in sinks:
            groups.setdefault(getattr(sink, "source", "frame"), []).append(sink)
        if cv2 is not None:
            images = self._sampled_images(frame, gain, groups)
            parts = plan.parts
            if parts is not None and plan.front:
                self._warp_parts(plan, [(images[name], group) for name, group in groups.items()])
                return
        else:
            colours = self._numpy_colours(frame, gain, groups)
            weight_fn = make_weight_fn(self.feather, self.camera)
            parts = plan.parts
        for n, rect in enumerate(plan.rects):
            u, v = self.rect_map(plan, R_world_cam, rect)
            for part in (rect,) if parts is None else parts[n]:
                if part is not rect:  # the part's map: a view into the rectangle's
                    rows, cols = (
                        slice(part.r0 - rect.r0, part.r1 - rect.r0),
                        slice(part.c0 - rect.c0, part.c1 - rect.c0),
                    )
                    pu, pv = u[rows, cols], v[rows, cols]
                else:
                    pu, pv = u, v
                for name, group in groups.items():
                    if cv2 is not None:
                        patch = self._scratch("patch", (*pu.shape, 4))
                        patch = cv2.remap(
                            images[name], pu, pv, cv2.INTER_LINEAR, dst=patch, borderMode=cv2.BORDER_REPLICATE
                        )
                    else:
                        patch = sample_numpy(colours[name], weight_fn, pu, pv)
                        if name == "high":  # (w h, w) -> (h, w)
                            np.divide(
                                patch[..., :3], patch[..., 3:], out=patch[..., :3], where=patch[..., 3:] > 0
                            )
                    for sink in group:
                        sink.add_dense(part.r0, part.c0, patch)

    def _sampled_images(
        self, frame: NDArray[np.uint8], gain: float, groups: dict[str, list]
    ) -> dict[str, NDArray]:
        """The padded float32 images OpenCV samples for these sinks' sources (see :mod:`orientrack.panorama.blend`):
        ``frame`` (w r, w g, w b, w); ``low`` the same of the low band; ``high`` (h r, h g, h b, w).

        The low band is blurred in uint8 (OpenCV's fixed-point Gaussian, several times faster than in float) and
        the high band is the frame minus it in float, so the two still add up to the frame exactly.
        """
        cv2 = self.cv2
        p, (h, w) = self.pad, frame.shape[:2]
        inner = (slice(p, p + h), slice(p, p + w))
        w4 = self.w4
        if gain != 1.0:  # w4 * float32 [g, g, g, 1], bitwise (tested); NumPy's 4-wide broadcast is slow
            g = float(np.float32(gain))
            w4 = cv2.multiply(self.w4, (g, g, g, 1.0), dst=self._scratch("w4_gain", self.w4.shape))
        if "frame" in groups:
            rgba = cv2.cvtColor(frame, cv2.COLOR_RGB2RGBA, dst=self._rgba)
            cv2.multiply(rgba, w4, dst=self._prem[inner], dtype=cv2.CV_32F)  # in place (tested)
        if "low" in groups or "high" in groups:
            if "low" not in self._padded:
                self._padded["low"] = np.zeros_like(self._prem)
                self._padded["high"] = np.zeros_like(self._prem)
                ones = np.ones(self.w4.shape[:2], np.float32)
                self._h4 = cv2.merge([ones, ones, ones, self._weight()])  # times (h r, h g, h b, 1)
            low = cv2.GaussianBlur(frame, (0, 0), self.band_sigma_px, borderType=cv2.BORDER_REFLECT_101)
            rgba = cv2.cvtColor(low, cv2.COLOR_RGB2RGBA, dst=self._rgba)
            cv2.multiply(rgba, w4, dst=self._padded["low"][inner], dtype=cv2.CV_32F)
            high = cv2.subtract(frame, low, dtype=cv2.CV_32F)
            h4 = self._h4
            if gain != 1.0:
                h4 = cv2.multiply(self._h4, (g, g, g, 1.0), dst=self._scratch("h4_gain", self._h4.shape))
            cv2.multiply(cv2.cvtColor(high, cv2.COLOR_RGB2RGBA), h4, dst=self._padded["high"][inner])
        return self._padded

    def _numpy_colours(
        self, frame: NDArray[np.uint8], gain: float, groups: dict[str, list]
    ) -> dict[str, NDArray]:
        """The float32 (H, W, 3) colours the NumPy warp samples for these sinks' sources: the frame, its low band
        (SciPy's Gaussian, mirrored at the border as OpenCV's) and its high band."""
        rgb = frame.astype(np.float32)
        if gain != 1.0:
            rgb *= np.float32(gain)
        out = {"frame": rgb}
        if "low" in groups or "high" in groups:
            from scipy.ndimage import gaussian_filter

            s = self.band_sigma_px
            out["low"] = gaussian_filter(rgb, sigma=(s, s, 0.0), mode="mirror", truncate=4.0)
            out["high"] = rgb - out["low"]
        return out

    def _warp_parts(self, plan: FramePlan, sources: list[tuple[NDArray[np.float32], list]]) -> None:
        """warp_frame's loop for a plan with parts (OpenCV, interpolated map): what rect_map and the generic
        loop do, with the per-call Python work cut down (it was about a tenth of the frame's time).

        Args:
            plan: the frame's plan.
            sources: (padded image to sample, its sinks) pairs; each part's map serves them all.
        """
        cv2, s = self.cv2, self.step
        resize, remap, lin, rep = cv2.resize, cv2.remap, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE
        nodes_u, nodes_v, kr0, kc0 = plan.u, plan.v, plan.kr0, plan.kc0
        # Per image: its sinks' add_dense, or (the common case) the one feather/average accumulator summing with
        # OpenCV, whose add_dense is inlined.
        targets = []
        for image, sinks in sources:
            only = sinks[0] if len(sinks) == 1 else None
            acc = only.acc if isinstance(only, WeightedAccumulator) and only.cv2 is not None else None
            targets.append((image, acc, [sink.add_dense for sink in sinks]))
        accumulate = cv2.accumulate
        nbuf, uvbuf, pbuf = self._flat("nodes"), self._flat("uv"), self._flat("patch")
        for rect, parts in zip(plan.rects, plan.parts or (), strict=True):
            r0, r1, c0, c1 = rect
            nr, nc = (r1 - r0 - 1) // s + 3, (c1 - c0 - 1) // s + 3
            i0, j0 = r0 // s - 1 - kr0, c0 // s - 1 - kc0
            h, w = nr * s, nc * s
            if 2 * nr * nc > nbuf.size:
                nbuf = self._flat("nodes", 2 * nr * nc)
            if 2 * h * w > uvbuf.size:
                uvbuf = self._flat("uv", 2 * h * w)
            # u's nodes above v's, one resize (each call costs several microseconds of set-up; about 10 % of the
            # resizes' time, same values): the rows that blend u's last nodes with v's first lie within half a
            # step of the seam, in the node of margin below u's rectangle and above v's.
            nodes = nbuf[: 2 * nr * nc].reshape(2 * nr, nc)
            np.concatenate(
                (nodes_u[i0 : i0 + nr, j0 : j0 + nc], nodes_v[i0 : i0 + nr, j0 : j0 + nc]), out=nodes
            )
            uv = resize(nodes, (w, 2 * h), uvbuf[: 2 * h * w].reshape(2 * h, w), interpolation=lin)
            u, v = uv[:h], uv[h:]
            dr, dc = s - r0, s - c0  # map row of panorama row r: r + dr (the block starts one node early)
            for pr0, pr1, pc0, pc1 in parts:
                m = (pr1 - pr0) * (pc1 - pc0) * 4
                if m > pbuf.size:
                    pbuf = self._flat("patch", m)
                pu = u[pr0 + dr : pr1 + dr, pc0 + dc : pc1 + dc]
                pv = v[pr0 + dr : pr1 + dr, pc0 + dc : pc1 + dc]
                for image, acc, adds in targets:
                    patch = remap(image, pu, pv, lin, pbuf[:m].reshape(pr1 - pr0, pc1 - pc0, 4), rep)
                    if acc is not None:
                        accumulate(patch, acc[pr0:pr1, pc0:pc1])  # WeightedAccumulator.add_dense
                        continue
                    for add in adds:
                        add(pr0, pc0, patch)

    def _flat(self, name: str, n: int = 0) -> NDArray[np.float32]:
        """The context's reusable flat float32 buffer ``name``, grown to at least n elements."""
        buf = self._buf.get(name)
        if buf is None or buf.size < n:
            buf = self._buf[name] = np.empty(max(n, 1 << 16, 0 if buf is None else 2 * buf.size), np.float32)
        return buf


def parts_ok(sinks: list) -> bool:
    """The sinks may get a frame's samples as parts (tight plans) rather than band rectangles.

    Parts skip only zero samples: the sums are the same, but a sink that draws random numbers per sample (the
    median's reservoir) would see the samples in another order; it gets the band rectangles of old.
    """
    return all(getattr(sink, "split_ok", True) for sink in sinks)


def _combine(M: NDArray, cs: NDArray, sn: NDArray, rho: NDArray, zeta: NDArray) -> NDArray[np.float32]:
    """The three components of M d over a block, d = rho[r] (cos θ_c, -sin θ_c, 0) + zeta[r] ẑ: (3, rows, cols)."""
    a = (M[:, :1] * cs - M[:, 1:2] * sn).astype(np.float32)  # (3, n_cols)
    b = (M[:, 2:] * zeta).astype(np.float32)  # (3, n_rows)
    out = rho.astype(np.float32)[None, :, None] * a[:, None, :]
    out += b[:, :, None]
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
