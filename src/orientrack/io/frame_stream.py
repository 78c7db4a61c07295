"""Camera frames read on demand: a video's or an image folder's frames decoded while they are iterated.

A :class:`FrameStream` stands where a (K, H, W, 3) uint8 stack would: it has the stack's ``len``, ``shape`` and
``dtype``, iterating it decodes the frames in order (one in memory at a time), ``stream[mask]`` or
``stream[indices]`` selects frames without reading any, and ``np.asarray(stream)`` reads them all into one array
(refused beyond its byte cap, as :func:`orientrack.io.load_camera` refuses such a stack). The panorama, the
camera clock and the image-based refinement read their frames in order, so a video of any length is stitched and
refined in the memory of one frame.

Each iteration reads the source again: a video is decoded from its start, the frames left out grabbed and dropped.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from orientrack.errors import OrientrackError

SMALLER = "keep fewer frames (every, --cam-every) or smaller ones (downscale, --cam-downscale)"
"""What the byte cap's message tells the user to do."""

Transform = Callable[[NDArray[np.uint8]], NDArray[np.uint8]]


class FrameReader(Protocol):
    """A source of frames: ``read(indices)`` decodes the frames at increasing ``indices``, in that order."""

    name: str

    def read(self, indices: NDArray[np.int64]) -> Iterator[NDArray[np.uint8]]: ...


class FrameStream:
    """K frames of a :class:`FrameReader`, read while iterated (see the module docstring).

    Args:
        reader: the source.
        indices: (K,) strictly increasing indices of the reader's frames.
        frame_shape: (H, W) of every frame; a frame of another size read later is refused.
        max_array_bytes: :meth:`load` (``np.asarray``) refuses a larger stack.
        transforms: functions applied to every frame in turn, each keeping its (H, W, 3) shape.
    """

    dtype = np.dtype(np.uint8)
    ndim = 4

    def __init__(
        self,
        reader: FrameReader,
        indices: Sequence[int] | NDArray[np.int64],
        frame_shape: tuple[int, int],
        max_array_bytes: int,
        transforms: tuple[Transform, ...] = (),
    ) -> None:
        self.reader, self.max_array_bytes = reader, int(max_array_bytes)
        self.frame_shape = (int(frame_shape[0]), int(frame_shape[1]))
        self.indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        self.transforms = transforms

    @property
    def name(self) -> str:
        return self.reader.name

    @property
    def shape(self) -> tuple[int, int, int, int]:
        h, w = self.frame_shape
        return (len(self.indices), h, w, 3)

    @property
    def nbytes(self) -> int:
        k, h, w, c = self.shape
        return k * h * w * c

    def __len__(self) -> int:
        return len(self.indices)

    def __repr__(self) -> str:
        return f"FrameStream({self.name!r}, shape={self.shape})"

    def __iter__(self) -> Iterator[NDArray[np.uint8]]:
        n = 0
        for img in self.reader.read(self.indices):
            if img.shape != (*self.frame_shape, 3):
                k = int(self.indices[n])
                raise OrientrackError(
                    f"{self.name}: expected every frame to be {self.frame_shape[1]} x {self.frame_shape[0]}, "
                    f"frame {k} is {img.shape[1]} x {img.shape[0]}"
                )
            for fn in self.transforms:
                img = fn(img)
            yield img
            n += 1
        if n != len(self.indices):
            raise OrientrackError(
                f"{self.name}: expected {len(self.indices)} frames, read {n}: the source changed or cannot be "
                "decoded again the way it was counted"
            )

    def __getitem__(self, key: Any) -> Any:
        """``stream[k]``: frame k (H, W, 3), read now; a slice, a (K,) bool mask or increasing indices: a stream of
        those frames (nothing read)."""
        if isinstance(key, int | np.integer):
            k = int(key)
            if not -len(self) <= k < len(self):
                raise IndexError(f"frame {k} of a stream of {len(self)}")
            return next(iter(self._select(self.indices[[k]])))
        if isinstance(key, slice):
            return self._select(self.indices[key])
        sel = np.asarray(key)
        if sel.dtype == np.bool_:
            if sel.shape != (len(self),):
                raise OrientrackError(f"expected a mask of {len(self)} frames, got shape {sel.shape}")
            return self._select(self.indices[sel])
        if sel.dtype.kind not in "iu" or sel.ndim != 1:
            raise OrientrackError(
                f"expected an int, a slice, a mask or 1-d frame indices, got {sel.dtype} {sel.shape}"
            )
        idx = np.where(sel < 0, sel + len(self), sel)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"frame indices out of range for a stream of {len(self)}")
        if np.any(np.diff(idx) <= 0):
            raise OrientrackError("expected increasing frame indices (a stream is read in order)")
        return self._select(self.indices[idx])

    def _select(self, indices: NDArray[np.int64]) -> FrameStream:
        return FrameStream(self.reader, indices, self.frame_shape, self.max_array_bytes, self.transforms)

    def mapped(self, fn: Transform) -> FrameStream:
        """The same frames, each passed through ``fn`` (which keeps its (H, W, 3) shape) when read."""
        return FrameStream(
            self.reader, self.indices, self.frame_shape, self.max_array_bytes, (*self.transforms, fn)
        )

    def load(self) -> NDArray[np.uint8]:
        """Every frame, read into one (K, H, W, 3) uint8 array.

        Raises:
            OrientrackError: the array would exceed ``max_array_bytes``.
        """
        if self.nbytes > self.max_array_bytes:
            raise OrientrackError(
                f"{self.name}: {len(self)} frames of {self.frame_shape[1]} x {self.frame_shape[0]} "
                f"({self.nbytes} bytes) exceed the {self.max_array_bytes}-byte cap of frames held in memory "
                f"(max_array_bytes; {SMALLER})"
            )
        out = np.empty(self.shape, np.uint8)
        for k, img in enumerate(self):
            out[k] = img
        return out

    def __array__(self, dtype: Any = None, copy: Any = None) -> NDArray:
        a = self.load()
        return a if dtype is None else a.astype(dtype, copy=False)
