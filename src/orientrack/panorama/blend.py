"""Blending accumulators: how the samples that frames give a panorama pixel become one colour.

Every frame hands its samples to an accumulator either as a dense premultiplied patch (backward warp: an
(h, w, 4) array of ``(w r, w g, w b, w)`` over a panorama rectangle, ``w`` the bilinearly resampled frame
weight, 0 outside the frame) or as sparse samples (forward splat: flat panorama indices, colours, weights).

* ``overwrite``: the latest frame that covers a pixel wins (the original method).
* ``average``: mean of all samples.
* ``feather``: weighted mean, with weights falling off linearly to 0 at each frame's border
  (:func:`feather_weights`), which hides seams.
* ``median``: per-pixel median of the samples, robust to moving objects. Memory is bounded by keeping at most
  ``max_samples`` samples per pixel, spread evenly over all it has seen (when the buffer fills, every other one is
  dropped and only every 2nd, then 4th, ... sample taken), so pixels that saw the same frames keep the same ones;
  memory is ``max_samples × H × W × 3`` bytes, e.g. 377 MB at 4096 x 2048 with 15 samples.
* ``multiband``: two bands, after Burt and Adelson's multi-band blending (as Brown and Lowe stitch): each frame is
  split into a low band (the frame blurred by a Gaussian of ``band_sigma_px`` frame pixels) and a high band (the
  rest). The low bands are feathered; each panorama pixel takes its high band from the one frame with the largest
  feather weight there, the frame it is nearest the centre of. Frames whose orientations are a degree or two off
  disagree by a few pixels, and a feathered mean of a dozen such frames blurs every edge; here only the low band
  is averaged, and the detail comes whole from one frame, with steps where the chosen frame changes
  (:class:`BandAccumulator`; backward warp only).

Sinks take what they ask for by their ``source``: ``"frame"`` (the premultiplied frame), ``"low"`` (the
premultiplied low band) or ``"high"`` (the high band, not premultiplied, and the weight: ``(h r, h g, h b, w)``).
An accumulator hands the warp its sinks by :meth:`Accumulator.sinks`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from orientrack.errors import OrientrackError
from orientrack.panorama.camera import Camera
from orientrack.panorama.projection import PanoGrid

BLENDS = ("overwrite", "average", "feather", "median", "multiband")

BAND_SIGMA_PX = 2.0
"""Default σ of the multiband blend's low band, in frame pixels."""

# A dense patch sample counts as "inside the frame" when at least half of its bilinear footprint is.
_INSIDE = 0.5


def band_sigma(camera: Camera, grid: PanoGrid) -> float:
    """The multiband blend's default low-band σ in frame pixels: :data:`BAND_SIGMA_PX`
    pixels of the frame, or of the panorama where that is coarser (detail finer than a panorama pixel is not seen,
    so the split moves with it): ``BAND_SIGMA_PX * max(1, r)``, r as in
    :func:`orientrack.panorama.prefilter.prefilter_sigma`.

    Args:
        camera: the frames' pinhole camera.
        grid: the panorama grid.
    Returns:
        σ, frame pixels.
    """
    ratio = min(camera.fx, camera.fy) / max(grid.cols_per_rad, grid.rows_per_unit)
    return BAND_SIGMA_PX * max(1.0, ratio)


def feather_weights(width: int, height: int) -> NDArray[np.float32]:
    """Per-pixel feather weight of a frame: w(u) w(v), each falling linearly from 1 at the centre to 0 at the edge.

    Args:
        width, height: frame size in pixels.
    Returns:
        (H, W) float32 weights in (0, 1].
    """
    return np.outer(
        _ramp(np.arange(height, dtype=np.float64), height), _ramp(np.arange(width), width)
    ).astype(np.float32)


def _ramp(x: NDArray, n: int) -> NDArray:
    """1 at the centre, 0 at the outer pixel edges x = -0.5 and x = n - 0.5 (index-centred coordinates)."""
    return np.clip(np.minimum(x + 0.5, n - 0.5 - x) / (n / 2.0), 0.0, 1.0)


def feather_at(u: NDArray, v: NDArray, width: int, height: int) -> NDArray:
    """The feather weight at continuous pixel coordinates (0 outside the frame)."""
    return _ramp(u, width) * _ramp(v, height)


class Accumulator:
    """Base class: collects samples; ``finish()`` returns (image (H, W, 3) uint8, coverage (H, W) bool).

    ``split_ok``: the result does not depend on how a frame's dense samples are cut into patches (the backward
    warp may then skip the zero samples around a frame's footprint).
    """

    uses_weights = False
    split_ok = True
    source = "frame"

    def __init__(self, height: int, width: int) -> None:
        self.height, self.width = height, width

    def sinks(self) -> list[Accumulator]:
        """The objects the warp hands samples to (``add_dense``, each of its ``source``): this one."""
        return [self]

    def add_dense(self, r0: int, c0: int, prem: NDArray[np.float32]) -> None:
        raise NotImplementedError

    def add_sparse(self, lin: NDArray[np.int64], rgb: NDArray[np.float32], w: NDArray[np.float32]) -> None:
        raise NotImplementedError

    def finish(self) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        raise NotImplementedError


def _to_uint8(x: NDArray) -> NDArray[np.uint8]:
    y = np.clip(x, 0, 255)
    y += 0.5  # round half up, then truncate: cheaper than rint on large panoramas
    return y.astype(np.uint8)


def pack_rgb(rgb: NDArray) -> NDArray[np.uint32]:
    """Pack (..., 3) colours (rounded to uint8) with an opaque alpha into (...,) uint32, one word per pixel."""
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8 and rgb.ndim == 2 and len(rgb):
        try:
            import cv2

            return cv2.cvtColor(rgb[:, None, :], cv2.COLOR_RGB2RGBA).view(np.uint32).reshape(-1)
        except ImportError:
            pass
    out = np.empty(rgb.shape[:-1] + (4,), np.uint8)
    out[..., :3] = rgb if rgb.dtype == np.uint8 else _to_uint8(rgb)
    out[..., 3] = 255
    return out.view(np.uint32)[..., 0]


class OverwriteAccumulator(Accumulator):
    """The latest frame covering a pixel wins. Pixels are stored packed (RGBA in one uint32, alpha = covered),
    so the forward splat writes one word per camera pixel."""

    def __init__(self, height: int, width: int) -> None:
        super().__init__(height, width)
        self.packed = np.zeros((height, width), np.uint32)

    def add_dense(self, r0: int, c0: int, prem: NDArray[np.float32]) -> None:
        h, w = prem.shape[:2]
        m = prem[..., 3] > _INSIDE
        self.packed[r0 : r0 + h, c0 : c0 + w][m] = pack_rgb(prem[m, :3] / prem[m, 3:])

    def add_packed(self, lin: NDArray[np.int64], packed: NDArray[np.uint32]) -> None:
        """Sparse samples already packed by :func:`pack_rgb`."""
        self.packed.reshape(-1)[lin] = packed

    def add_sparse(self, lin: NDArray[np.int64], rgb: NDArray[np.float32], w: NDArray[np.float32]) -> None:
        self.add_packed(lin, pack_rgb(rgb))

    def finish(self) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        rgba = self.packed[..., None].view(np.uint8).reshape(self.height, self.width, 4)
        return rgba[..., :3].copy(), rgba[..., 3] > 0


class WeightedAccumulator(Accumulator):
    """Weighted mean (average: unit weights; feather: border-falling weights)."""

    uses_weights = True

    def __init__(self, height: int, width: int, cv2=None, source: str = "frame") -> None:  # noqa: ANN001
        super().__init__(height, width)
        self.acc = np.zeros((height, width, 4), np.float32)
        self.cv2 = cv2  # the cv2 module, or None
        self.source = source  # "frame", or "low" in a BandAccumulator

    def add_dense(self, r0: int, c0: int, prem: NDArray[np.float32]) -> None:
        h, w = prem.shape[:2]
        view = self.acc[r0 : r0 + h, c0 : c0 + w]
        if self.cv2 is not None:
            # In place: cv2.accumulate (view += prem, the same float32 sums as cv2.add) is about a quarter
            # faster than cv2.add here, and that about twice as fast as NumPy's strided +=.
            self.cv2.accumulate(prem, view)
        else:
            view += prem

    def add_sparse(self, lin: NDArray[np.int64], rgb: NDArray[np.float32], w: NDArray[np.float32]) -> None:
        if len(lin) == 0:
            return
        # Several camera pixels may land in one panorama pixel: sum them per unique pixel first.
        uniq, inv = np.unique(lin, return_inverse=True)
        sums = np.empty((len(uniq), 4), np.float32)
        for ch in range(3):
            sums[:, ch] = np.bincount(inv, weights=rgb[:, ch] * w, minlength=len(uniq))
        sums[:, 3] = np.bincount(inv, weights=w, minlength=len(uniq))
        self.acc.reshape(-1, 4)[uniq] += sums

    def finish(self, chunk_rows: int = 64) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        if self.cv2 is not None:
            return self._finish_cv2(chunk_rows)
        img = np.empty((self.height, self.width, 3), np.uint8)
        covered = np.empty((self.height, self.width), np.bool_)
        for r in range(0, self.height, chunk_rows):  # in row chunks: the temporaries stay in the cache
            wsum = self.acc[r : r + chunk_rows, :, 3]
            cov = np.greater(wsum, 1e-6, out=covered[r : r + chunk_rows])
            cols = np.flatnonzero(cov.any(axis=0))
            img[r : r + chunk_rows] = 0
            if len(cols) == 0:
                continue
            c0, c1 = int(cols[0]), int(cols[-1]) + 1  # only the chunk's covered columns
            acc, cov = self.acc[r : r + chunk_rows, c0:c1], cov[:, c0:c1]
            inv = np.divide(1.0, acc[..., 3], out=np.zeros(cov.shape, np.float32), where=cov)
            img[r : r + chunk_rows, c0:c1] = _to_uint8(acc[..., :3] * inv[..., None])
        return img, covered

    def _finish_cv2(self, chunk_rows: int) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        """finish() with OpenCV: the same arithmetic (bitwise the same image, tested), without NumPy's slow
        broadcasts over the 3 channels of a pixel (about a third less time at 4096 x 2048)."""
        cv2 = self.cv2
        img = np.empty((self.height, self.width, 3), np.uint8)
        covered = np.empty((self.height, self.width), np.bool_)
        for r in range(0, self.height, chunk_rows):
            block = self.acc[r : r + chunk_rows]
            wsum = cv2.extractChannel(block, 3)
            cov = np.greater(wsum, 1e-6, out=covered[r : r + chunk_rows])
            cols = np.flatnonzero(cov.any(axis=0))
            img[r : r + chunk_rows] = 0
            if len(cols) == 0:
                continue
            c0, c1 = int(cols[0]), int(cols[-1]) + 1
            w = np.ascontiguousarray(wsum[:, c0:c1])
            np.copyto(w, np.float32(np.inf), where=~cov[:, c0:c1])  # 1 / inf = 0 where not covered
            inv = np.divide(np.float32(1.0), w, out=w)
            y = cv2.multiply(block[:, c0:c1], cv2.merge([inv, inv, inv, inv]))  # (r, g, b, 1) or 0
            np.clip(y, 0, 255, out=y)
            y += 0.5  # as _to_uint8, on all four channels
            img[r : r + chunk_rows, c0:c1] = cv2.cvtColor(y.astype(np.uint8), cv2.COLOR_RGBA2RGB)
        return img, covered


class MaxWeightSelector(Accumulator):
    """Each pixel keeps the sample of the largest weight it has been given: ``(h r, h g, h b, w)`` patches, not
    premultiplied (the high band of :class:`BandAccumulator`); on equal weights the first stays."""

    uses_weights = True
    source = "high"

    def __init__(self, height: int, width: int, cv2=None) -> None:  # noqa: ANN001 - cv2 module or None
        super().__init__(height, width)
        self.best = np.zeros((height, width, 4), np.float32)  # the kept (r, g, b) and its weight
        self.cv2 = cv2

    def add_dense(self, r0: int, c0: int, patch: NDArray[np.float32]) -> None:
        h, w = patch.shape[:2]
        view = self.best[r0 : r0 + h, c0 : c0 + w]
        cv2 = self.cv2
        if cv2 is not None:  # in place, as NumPy's (tested)
            wins = cv2.compare(cv2.extractChannel(patch, 3), cv2.extractChannel(view, 3), cv2.CMP_GT)
            cv2.copyTo(patch, wins, view)
        else:
            wins = patch[..., 3] > view[..., 3]
            view[wins] = patch[wins]

    def add_sparse(self, lin: NDArray[np.int64], rgb: NDArray[np.float32], w: NDArray[np.float32]) -> None:
        raise OrientrackError(
            "expected dense patches for the multiband blend (the backward warp), got a splat"
        )

    def finish(self) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        return _to_uint8(self.best[..., :3]), self.best[..., 3] > 0


class BandAccumulator(Accumulator):
    """The ``multiband`` blend: a feathered low band (:class:`WeightedAccumulator` of source ``"low"``) plus, per
    pixel, the high band of the frame with the largest weight there (:class:`MaxWeightSelector`). Covered where
    the low band's weights are; memory 32 bytes a pixel (256 MiB at 4096 x 2048)."""

    uses_weights = True

    def __init__(self, height: int, width: int, cv2=None) -> None:  # noqa: ANN001 - cv2 module or None
        super().__init__(height, width)
        self.low = WeightedAccumulator(height, width, cv2, source="low")
        self.high = MaxWeightSelector(height, width, cv2)

    def sinks(self) -> list[Accumulator]:
        return [self.low, self.high]

    def add_dense(self, r0: int, c0: int, prem: NDArray[np.float32]) -> None:
        raise OrientrackError(
            "expected the multiband blend's samples by band (its sinks()), got a whole frame's"
        )

    def add_sparse(self, lin: NDArray[np.int64], rgb: NDArray[np.float32], w: NDArray[np.float32]) -> None:
        raise OrientrackError(
            "expected dense patches for the multiband blend (the backward warp), got a splat"
        )

    def finish(self, chunk_rows: int = 64) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        img = np.zeros((self.height, self.width, 3), np.uint8)
        covered = np.empty((self.height, self.width), np.bool_)
        for r in range(0, self.height, chunk_rows):  # in row chunks: the temporaries stay in the cache
            acc = self.low.acc[r : r + chunk_rows]
            cov = np.greater(acc[..., 3], 1e-6, out=covered[r : r + chunk_rows])
            if not cov.any():
                continue
            inv = np.divide(1.0, acc[..., 3], out=np.zeros(cov.shape, np.float32), where=cov)
            y = acc[..., :3] * inv[..., None]
            y += self.high.best[r : r + chunk_rows, :, :3]
            y[~cov] = 0.0
            img[r : r + chunk_rows] = _to_uint8(y)
        return img, covered


class MedianAccumulator(Accumulator):
    """Per-pixel median over at most ``max_samples`` samples per pixel, spread evenly over all it has seen.

    Each pixel keeps the samples at seen-indices 0, s, 2s, ... (stride s, from 1): when its buffer fills, every
    other kept sample is dropped and s doubles. The choice depends only on how many frames a pixel has seen, so
    neighbouring pixels that have seen the same frames keep the same ones, and the same samples whatever the
    patches. (A reservoir drawn pixel by pixel made each pixel's median one of different frames: speckle wherever
    more than ``max_samples`` frames disagree; the synthetic demo's mean |Laplacian| 10.4 against 5.8 with 100
    samples.)
    """

    split_ok = False

    def __init__(self, height: int, width: int, max_samples: int = 15) -> None:
        super().__init__(height, width)
        if not 3 <= max_samples <= 1000:
            # Three at least: halving a buffer of one or two keeps the first sample alone, for ever.
            raise OrientrackError(f"expected median_max_samples in 3..1000, got {max_samples}")
        self.m = int(max_samples)
        self.samples = np.zeros((self.m, height * width, 3), np.uint8)
        self.count = np.zeros(height * width, np.int64)  # samples seen
        self.stride = np.ones(height * width, np.int32)
        self.kept = np.zeros(height * width, np.int16)  # samples in the buffer

    def add_dense(self, r0: int, c0: int, prem: NDArray[np.float32]) -> None:
        h, w = prem.shape[:2]
        m = prem[..., 3] > _INSIDE
        rr, cc = np.nonzero(m)
        lin = (rr + r0) * self.width + (cc + c0)
        rgb = prem[m, :3] / prem[m, 3:]
        self.add_sparse(lin, rgb, np.ones(len(lin), np.float32))

    def add_sparse(self, lin: NDArray[np.int64], rgb: NDArray[np.float32], w: NDArray[np.float32]) -> None:
        lin, first = np.unique(lin, return_index=True)  # one sample per pixel per frame
        seen = self.count[lin]
        self.count[lin] = seen + 1
        take = seen % self.stride[lin] == 0
        lin = lin[take]
        k = self.kept[lin].astype(np.int64)
        self.samples[k, lin] = _to_uint8(rgb[first[take]])
        k += 1
        full = k == self.m
        if np.any(full):
            px = lin[full]
            every_other = np.arange(0, self.m, 2)
            self.samples[: every_other.size, px] = self.samples[every_other[:, None], px[None, :]]
            k[full] = every_other.size
            self.stride[px] *= 2
        self.kept[lin] = k

    def finish(self, chunk: int = 1 << 18) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        npix = self.height * self.width
        out = np.zeros((npix, 3), np.uint8)
        for s in range(0, npix, chunk):
            e = min(npix, s + chunk)
            k = self.kept[s:e]
            vals = self.samples[:, s:e].astype(np.int16)
            # Unused slots sort last; the median is the mean of the two middle valid samples.
            unused = np.arange(self.m)[:, None] >= k[None, :]
            vals[unused] = 512
            vals.sort(axis=0)
            kk = np.maximum(k, 1)
            lo = np.take_along_axis(vals, ((kk - 1) // 2)[None, :, None].repeat(3, axis=2), axis=0)[0]
            hi = np.take_along_axis(vals, (kk // 2)[None, :, None].repeat(3, axis=2), axis=0)[0]
            med = (lo.astype(np.float32) + hi) / 2.0
            med[k == 0] = 0
            out[s:e] = _to_uint8(med)
        covered = self.count > 0
        return out.reshape(self.height, self.width, 3), covered.reshape(self.height, self.width)


class SeamStats:
    """Per-pixel count, sum and sum of squares of the frames' grey level, for the seam error."""

    def __init__(self, height: int, width: int) -> None:
        self.n = np.zeros((height, width), np.float32)
        self.s1 = np.zeros((height, width), np.float32)
        self.s2 = np.zeros((height, width), np.float32)
        self.width = width

    def add_dense(self, r0: int, c0: int, prem: NDArray[np.float32]) -> None:
        h, w = prem.shape[:2]
        m = (prem[..., 3] > _INSIDE).astype(np.float32)
        g = prem[..., :3].mean(axis=2) / np.maximum(prem[..., 3], 1e-6) * m
        sl = (slice(r0, r0 + h), slice(c0, c0 + w))
        self.n[sl] += m
        self.s1[sl] += g
        self.s2[sl] += g * g

    def add_sparse(self, lin: NDArray[np.int64], grey: NDArray[np.float32]) -> None:
        lin, first = np.unique(lin, return_index=True)  # one sample per pixel per frame
        g = grey[first]
        self.n.reshape(-1)[lin] += 1
        self.s1.reshape(-1)[lin] += g
        self.s2.reshape(-1)[lin] += g * g

    def seam_error(self) -> float:
        """Mean over pixels seen by >= 2 frames of the standard deviation of their grey levels (0..255 units)."""
        m = self.n >= 2
        if not np.any(m):
            return float("nan")
        n = self.n[m].astype(np.float64)
        var = self.s2[m] / n - (self.s1[m] / n) ** 2
        return float(np.mean(np.sqrt(np.maximum(var, 0.0))))


def make_accumulator(
    blend: str,
    height: int,
    width: int,
    median_max_samples: int = 15,
    cv2=None,  # noqa: ANN001
) -> Accumulator:
    """The accumulator for a blend mode (see the module docstring); cv2 (optional) speeds up dense adds."""
    if blend == "overwrite":
        return OverwriteAccumulator(height, width)
    if blend in ("average", "feather"):
        return WeightedAccumulator(height, width, cv2)
    if blend == "median":
        return MedianAccumulator(height, width, median_max_samples)
    if blend == "multiband":
        return BandAccumulator(height, width, cv2)
    raise OrientrackError(f"expected blend in {BLENDS}, got {blend!r}")
