"""Camera frame loaders: ECE276A ``camN.p`` / ``.mat`` stacks, a directory / list of image files, or a video; each
also as a :class:`~orientrack.io.frame_stream.FrameStream`, read while it is iterated (a stack in the course's
(H, W, 3, K) layout: turned frame-major as read)."""

from __future__ import annotations

import contextlib
import itertools
import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack.data import CameraFrames
from orientrack.errors import OrientrackError
from orientrack.io._files import PathLike, describe, load_container, repair_time_order, time_vector, warn
from orientrack.io.atomic import atomic_write_bytes
from orientrack.io.frame_stream import SMALLER, FrameStream
from orientrack.io.safe_pickle import DEFAULT_MAX_ARRAY_BYTES, DEFAULT_MAX_FILE_BYTES, refuse_special_file

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
"""File name endings :func:`load_camera` picks up from a directory."""

VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm")
"""File name endings :func:`load_camera` decodes as a video (OpenCV)."""

_CAM_EXPECTED = "expected camera dict with 'cam' (H, W, 3, K) uint8 and 'ts' (1, K)"


def save_camera_pickle(path: PathLike, images: Any, t_s: Any) -> None:
    """Write frames as an ECE276A camera pickle, the layout :func:`load_camera` reads: ``{"cam": (H, W, 3, K) uint8,
    "ts": (1, K)}`` (pickle protocol 4), through a temporary file and a rename.

    Args:
        path: the file.
        images: (K, H, W, 3) uint8 frames.
        t_s: (K,) their times, s.
    """
    import pickle

    imgs, t = np.asarray(images), np.asarray(t_s, dtype=float).reshape(-1)
    if imgs.ndim != 4 or imgs.shape[3] != 3 or imgs.dtype != np.uint8 or imgs.shape[0] != t.size:
        raise OrientrackError(
            f"expected (K, H, W, 3) uint8 frames and K times, got {imgs.dtype} {imgs.shape} and {t.size} times"
        )
    cam = {"cam": np.ascontiguousarray(np.moveaxis(imgs, 0, -1)), "ts": t[None, :]}
    atomic_write_bytes(path, pickle.dumps(cam, protocol=4))


def _to_uint8(stack: np.ndarray, name: str) -> np.ndarray:
    if stack.dtype == np.uint8:
        return stack
    if stack.dtype.kind not in "iuf" or stack.size == 0:
        raise OrientrackError(f"{name}: expected uint8 camera images, got {stack.dtype}")
    lo, hi = (float(stack.min()), float(stack.max())) if stack.size else (0.0, 0.0)
    if (
        not (np.isfinite(lo) and np.isfinite(hi))
        or lo < 0
        or hi > 255
        or not np.all(stack == np.round(stack))
    ):
        raise OrientrackError(
            f"{name}: expected uint8 camera images (integers 0..255), got {stack.dtype} with values in "
            f"[{lo:g}, {hi:g}]"
        )
    return stack.astype(np.uint8)


def _frames_first(cam: np.ndarray, tile: int = 512) -> np.ndarray:
    """(H, W, C, K) -> C-contiguous (K, H, W, C), by tiles: a plain strided copy of a 1 GB stack is ~3x slower."""
    if not cam.flags.c_contiguous:
        return np.ascontiguousarray(np.moveaxis(cam, 3, 0))
    h, w, c, k = cam.shape
    src = cam.reshape(h * w * c, k)
    out = np.empty((k, h * w * c), dtype=cam.dtype)
    for k0 in range(0, k, tile):
        for i0 in range(0, h * w * c, tile):
            out[k0 : k0 + tile, i0 : i0 + tile] = src[i0 : i0 + tile, k0 : k0 + tile].T
    return out.reshape(k, h, w, c)


class _PixelMajorStack:
    """A :class:`~orientrack.io.frame_stream.FrameReader` of an (H, W, 3, K) uint8 stack (the ECE276A files' layout),
    its frames turned frame-major a few dozen at a time (:func:`_frames_first`; in a .mat file's Fortran order each
    frame is one block, copied alone), so that the stack in memory is never copied whole; ``downscale`` shrinks
    each."""

    def __init__(self, cam: np.ndarray, name: str, downscale: int, chunk: int = 64) -> None:
        self.cam, self.name, self.downscale, self.chunk = cam, name, downscale, chunk

    def read(self, indices: NDArray[np.int64]) -> Iterator[np.ndarray]:
        h, w, c, k = self.cam.shape
        if not self.cam.flags.c_contiguous:  # MATLAB's order (a .mat file): each frame is one block already
            for j in indices.tolist():
                yield _reduce(np.ascontiguousarray(self.cam[:, :, :, j]), self.downscale)
            return
        flat = self.cam.reshape(h * w * c, k)  # a view
        for i in range(0, len(indices), self.chunk):
            idx = indices[i : i + self.chunk]
            step = int(idx[1] - idx[0]) if len(idx) > 1 else 1
            # Evenly spaced (every frame, every n-th): a strided slice, 5x faster than gathering the columns.
            if np.all(np.diff(idx) == step):
                cols = flat[:, int(idx[0]) : int(idx[-1]) + 1 : step]
            else:
                cols = np.take(flat, idx, axis=1)
            for img in _frames_first(np.ascontiguousarray(cols).reshape(h, w, c, len(idx))):
                yield _reduce(img, self.downscale)


def _stack_to_khw3(cam: np.ndarray, k: int, name: str) -> np.ndarray:
    """Reorder a camera stack to (K, H, W, 3), using the frame count K from the timestamps to pick the layout."""
    shape = cam.shape
    if cam.ndim == 4:
        hw3k = shape[2] == 3 and shape[3] == k
        khw3 = shape[0] == k and shape[3] == 3
        if hw3k and khw3:
            warn(
                f"{name}: camera stack {shape} fits both (H, W, 3, K) and (K, H, W, 3); read as (H, W, 3, K)"
            )
        if hw3k:
            return _frames_first(cam)
        if khw3:
            return np.ascontiguousarray(cam)
    elif cam.ndim == 3:
        if k == 1 and shape[2] == 3 and shape[0] != 1:
            return cam[None]  # a single RGB image (H, W, 3)
        hwk = shape[2] == k
        khw = shape[0] == k
        if hwk and khw:
            warn(f"{name}: gray-scale stack {shape} fits both (H, W, K) and (K, H, W); read as (H, W, K)")
        if hwk or khw:
            gray = np.moveaxis(cam, 2, 0) if hwk else cam
            warn(f"{name}: gray-scale camera frames {shape} replicated to RGB")
            return np.ascontiguousarray(np.repeat(gray[..., None], 3, axis=-1))
    raise OrientrackError(
        f"{name}: expected camera stack of shape (H, W, 3, K) or (K, H, W, 3) (or gray (H, W, K) / (K, H, W)) "
        f"with K = {k} frames (the length of 'ts'), got {describe(cam)}"
    )


def _pixel_major(cam: np.ndarray, k: int) -> bool:
    """The stack is (H, W, 3, K) uint8, in C order (a pickle's) or Fortran order (a .mat file's), and nothing else
    (a shape that is also (K, H, W, 3) is read as the loader reads it, with its warning)."""
    s = cam.shape
    layout = cam.ndim == 4 and s[2] == 3 and s[3] == k and not (s[0] == k and s[3] == 3)
    return layout and cam.dtype == np.uint8 and (cam.flags.c_contiguous or cam.flags.f_contiguous)


def _stream_pixel_major(
    cam: np.ndarray, t_s: np.ndarray, name: str, downscale: int, every: int, max_array_bytes: int
) -> CameraFrames:
    """load_camera's stream of an (H, W, 3, K) uint8 stack: the frames :func:`_check_images` and ``every`` keep,
    turned frame-major (and shrunk) as they are read."""
    h, w = cam.shape[:2]
    shape = (-(-h // downscale), -(-w // downscale))  # as PIL's reduce: rounded up
    stream = FrameStream(_PixelMajorStack(cam, name, downscale), np.arange(t_s.size), shape, max_array_bytes)
    frames = _check_images(stream, t_s, name)  # a stream selects frames as an array does
    return CameraFrames(t_s=frames.t_s[::every].copy(), images=frames.images[::every], source=name)


def _check_images(images: np.ndarray | FrameStream, t_s: np.ndarray, name: str) -> CameraFrames:
    if images.shape[1] < 1 or images.shape[2] < 1:
        raise OrientrackError(
            f"{name}: expected camera images of at least 1 x 1 pixels, got {images.shape[1:3]}"
        )
    keep = repair_time_order(t_s, name, "camera timestamps")
    if keep.size < t_s.size:
        t_s, images = t_s[keep], images[keep]
    return CameraFrames(t_s=np.ascontiguousarray(t_s), images=images, source=name)


def _natural_key(path: Path) -> list[Any]:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


@contextlib.contextmanager
def _opened_image(f: Path) -> Iterator[Any]:
    """The PIL image of a file (its header read), with a missing or unreadable file refused by name."""
    from PIL import Image, UnidentifiedImageError

    refuse_special_file(f)
    try:
        with Image.open(f) as im:
            yield im
    except FileNotFoundError:
        raise OrientrackError(f"{f}: no such image file") from None
    except IsADirectoryError:
        raise OrientrackError(f"{f}: expected an image file, got a directory") from None
    except (UnidentifiedImageError, Image.DecompressionBombError, OSError, ValueError, SyntaxError) as exc:
        raise OrientrackError(f"{f}: expected an image file, got unreadable data ({exc})") from None


_WIDE_GRAY = ("I", "I;16", "I;16B", "I;16L", "I;16N", "F")
"""PIL modes of gray images wider than 8 bits (16-bit PNG / TIFF, 32-bit integer or float)."""

_TRANSPOSED = (5, 6, 7, 8)
"""EXIF orientations whose image is shown turned by a quarter: its width and height swap."""


def _is_gray(im: Any) -> bool:
    return im.mode in ("1", "L", "LA", *_WIDE_GRAY)


def _orientation(im: Any) -> int:
    """The EXIF orientation tag (1: as stored; 6: a phone held upright, ...), 1 when absent or unreadable."""
    try:
        return int(im.getexif().get(0x0112, 1))
    except Exception:  # a damaged EXIF block: show the image as stored
        return 1


def _rgb8(im: Any, f: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a PIL image. Gray wider than 8 bits is scaled by a rule of its mode alone, never of
    its content, so every frame of a sequence gets the same: integers (16-bit PNG / TIFF, PIL's "I;16" or "I") as
    0..65535 -> 0..255, floats as 0..1 -> 0..255 (others refused). (PIL's own conversion clips a 16-bit image at
    255: white.)"""
    if im.mode not in _WIDE_GRAY:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)
    a = np.asarray(im, dtype=np.float64)
    if im.mode == "F":
        if a.size and not (np.all(np.isfinite(a)) and float(a.min()) >= 0.0 and float(a.max()) <= 1.0):
            raise OrientrackError(
                f"{f}: expected float pixels within [0, 1], got {np.nanmin(a):g}..{np.nanmax(a):g}"
            )
        a = a * 255.0
    else:
        a = a * (255.0 / 65535.0)
    gray = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return np.repeat(gray[..., None], 3, axis=2)


def _read_image(f: Path, downscale: int) -> tuple[np.ndarray, bool]:
    """(H, W, 3) uint8 RGB pixels of one image file, turned upright by its EXIF orientation (a phone's portrait
    photo is stored sideways), and whether it was gray-scale."""
    from PIL import ImageOps

    with _opened_image(f) as im:
        gray = _is_gray(im)
        if im.mode.startswith("I;16"):
            im = im.convert("I")  # lossless; PIL reduces and transposes 32-bit integers
        upright = ImageOps.exif_transpose(im) if _orientation(im) != 1 else im
        small = upright.reduce(downscale) if downscale > 1 else upright
        return _rgb8(small, f), gray


def _probe_image(f: Path, downscale: int) -> tuple[tuple[int, int], bool]:
    """((H, W) after the shrink, upright, gray-scale) of an image file, from its header (no pixels decoded)."""
    with _opened_image(f) as im:
        w, h = im.size
        if _orientation(im) in _TRANSPOSED:
            w, h = h, w
        return (-(-h // downscale), -(-w // downscale)), _is_gray(im)  # PIL's reduce rounds up


def _check_whole(value: Any, name: object, what: str) -> None:
    """Refuse a downscale factor or frame step that is not an int >= 1, naming the source and what it is."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise OrientrackError(f"{name}: expected {what} as an int >= 1, got {value!r}")


def _check_read_options(downscale: Any, every: Any, name: object) -> None:
    """Refuse a ``downscale`` or ``every`` that is not an int >= 1."""
    _check_whole(downscale, name, "downscale")
    _check_whole(every, name, "every (keep every n-th frame)")


def _reduce(rgb: np.ndarray, downscale: int) -> np.ndarray:
    """One (H, W, 3) uint8 frame shrunk by an integer factor (box filter; PIL's reduce), or as it is."""
    if downscale == 1:
        return rgb
    from PIL import Image

    return np.asarray(Image.fromarray(rgb).reduce(downscale), dtype=np.uint8)


def load_image(path: PathLike, *, downscale: int = 1) -> np.ndarray:
    """Load one image file (PNG, JPEG, ...) as RGB.

    Args:
        path: the image file.
        downscale: integer shrink factor (box filter), >= 1.
    Returns:
        (H, W, 3) uint8 RGB, row 0 at the top as the image is shown (its EXIF orientation applied), gray images
        replicated to RGB (16-bit ones scaled to 8 bits).
    Raises:
        OrientrackError: naming the file, if it is missing or not a readable image.
    """
    _check_whole(downscale, path, "downscale")
    return _read_image(Path(path), downscale)[0]


class _ImageFiles:
    """A :class:`~orientrack.io.frame_stream.FrameReader` of image files, one frame per file, shrunk on reading."""

    def __init__(self, files: Sequence[Path], name: str, downscale: int) -> None:
        self.files, self.name, self.downscale = list(files), name, downscale

    def read(self, indices: NDArray[np.int64]) -> Iterator[np.ndarray]:
        for k in indices.tolist():
            yield _read_image(self.files[k], self.downscale)[0]


def _load_image_files(
    files: Sequence[Path],
    name: str,
    rate_hz: float | None,
    t0_s: float,
    downscale: int,
    every: int,
    max_array_bytes: int,
    stream: bool,
) -> CameraFrames:
    if rate_hz is None or not np.isfinite(rate_hz) or rate_hz <= 0:
        raise OrientrackError(
            f"{name}: image files carry no timestamps: pass rate_hz > 0 (--cam-rate-hz), got {rate_hz}"
        )
    if not files:
        raise OrientrackError(f"{name}: expected image files ({', '.join(IMAGE_SUFFIXES)}), found none")
    _check_read_options(downscale, every, name)
    kept = files[::every]
    t_s = t0_s + every * np.arange(len(kept)) / float(rate_hz)
    if stream:  # every header read now (sizes, gray), the pixels while the stream is read
        probes = [_probe_image(f, downscale) for f in kept]
        _check_sizes(kept, [shape for shape, _ in probes])
        _warn_gray(name, [f.name for f, (_, gray) in zip(kept, probes, strict=True) if gray])
        reader = _ImageFiles(kept, name, downscale)
        images: Any = FrameStream(reader, np.arange(len(kept)), probes[0][0], max_array_bytes)
        return CameraFrames(t_s=t_s, images=images, source=name)
    frames: list[np.ndarray] = []
    gray: list[str] = []
    for f in kept:
        rgb, is_gray = _read_image(f, downscale)
        if is_gray:
            gray.append(f.name)
        if frames:
            _check_sizes([kept[0], f], [frames[0].shape[:2], rgb.shape[:2]])
        if (len(frames) + 1) * rgb.nbytes > max_array_bytes:
            raise OrientrackError(
                f"{name}: images exceed the {max_array_bytes}-byte cap (max_array_bytes; {SMALLER})"
            )
        frames.append(rgb)
    _warn_gray(name, gray)
    return CameraFrames(t_s=t_s, images=np.stack(frames), source=name)


def _check_sizes(files: Sequence[Path], shapes: Sequence[tuple[int, ...]]) -> None:
    """Refuse image files of sizes (H, W) other than the first one's, naming the first that differs."""
    for f, shape in zip(files, shapes, strict=True):
        if shape != shapes[0]:
            raise OrientrackError(
                f"{f}: expected every image to be {shapes[0][1]} x {shapes[0][0]} like {files[0].name}, got "
                f"{shape[1]} x {shape[0]}"
            )


def _warn_gray(name: str, gray: list[str]) -> None:
    if gray:
        warn(f"{name}: {len(gray)} gray-scale image(s) replicated to RGB (first {gray[0]})")


class _Video:
    """A :class:`~orientrack.io.frame_stream.FrameReader` of a video file (OpenCV): its every ``every``-th frame,
    RGB, shrunk by ``downscale``; each read decodes the video from its start."""

    def __init__(self, path: Path, downscale: int, every: int) -> None:
        self.path, self.name, self.downscale, self.every = path, str(path), downscale, every
        try:
            import cv2
        except ImportError:
            raise OrientrackError(
                f"{self.name}: reading a video needs OpenCV: pip install 'orientrack[refine]'"
            ) from None
        self.cv2 = cv2
        if not path.is_file():
            raise OrientrackError(f"{self.name}: no such video file")
        self._open().release()

    def _open(self) -> Any:
        cap = self.cv2.VideoCapture(self.name)
        if not cap.isOpened():
            raise OrientrackError(f"{self.name}: expected a video OpenCV can decode, got one it cannot open")
        return cap

    def fps(self) -> float:
        """The frame rate the video states (0 or NaN when it states none)."""
        cap = self._open()
        try:
            return float(cap.get(self.cv2.CAP_PROP_FPS))
        finally:
            cap.release()

    def read(
        self, indices: NDArray[np.int64] | None = None, stamps_ms: list[float] | None = None
    ) -> Iterator[np.ndarray]:
        """The kept frames at increasing ``indices`` (None: all), decoded in order; the others are grabbed (decoded,
        not converted). ``stamps_ms``, if given, gets each frame's presentation time (ms) as it is read."""
        wanted = None if indices is None else iter(indices.tolist())
        want = None if wanted is None else next(wanted, None)
        if wanted is not None and want is None:
            return
        cap = self._open()
        try:
            for k in itertools.count():
                kept, rest = divmod(k, self.every)
                if rest or (want is not None and kept != want):
                    if not cap.grab():
                        return
                    continue
                ok, bgr = cap.read()
                if not ok:
                    return
                if stamps_ms is not None:
                    stamps_ms.append(float(cap.get(self.cv2.CAP_PROP_POS_MSEC)))
                yield _reduce(np.ascontiguousarray(bgr[..., ::-1]), self.downscale)
                if wanted is not None:
                    want = next(wanted, None)
                    if want is None:
                        return
        finally:
            cap.release()

    def stamps_ms(self) -> NDArray[np.float64]:
        """The presentation times (ms) of the kept frames, found by grabbing every frame: they count the frames too
        (a container's stated count can be wrong)."""
        cap = self._open()
        stamps = []
        try:
            for k in itertools.count():
                if not cap.grab():
                    break
                if k % self.every == 0:
                    stamps.append(float(cap.get(self.cv2.CAP_PROP_POS_MSEC)))
        finally:
            cap.release()
        return np.asarray(stamps, dtype=float)


def _video_times(
    stamps_ms: NDArray[np.float64], video: _Video, rate_hz: float | None, t0_s: float
) -> NDArray[np.float64]:
    """The kept frames' times, s: ``t0_s + k every / rate_hz`` if given, else the frames' own presentation times from
    ``t0_s`` at the first (a phone's video often has no constant rate), else (times that do not increase) at the
    video's stated rate, with a warning."""
    n = len(stamps_ms)
    if rate_hz is not None:
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise OrientrackError(f"{video.name}: expected rate_hz > 0, got {rate_hz}")
        return t0_s + video.every * np.arange(n) / float(rate_hz)
    if np.all(np.isfinite(stamps_ms)) and np.all(np.diff(stamps_ms) > 0):
        return t0_s + (stamps_ms - stamps_ms[0]) / 1000.0
    fps = video.fps()
    if not (np.isfinite(fps) and fps > 0):
        raise OrientrackError(
            f"{video.name}: the video's frames carry no increasing times and it states no frame rate: pass rate_hz "
            "(--cam-rate-hz)"
        )
    warn(
        f"{video.name}: the video's frame times do not increase; its frames are taken at its stated {fps:g} Hz"
    )
    return t0_s + video.every * np.arange(n) / fps


def _load_video(
    path: Path,
    rate_hz: float | None,
    t0_s: float,
    downscale: int,
    every: int,
    max_array_bytes: int,
    stream: bool,
) -> CameraFrames:
    """The frames of a video file (decoded by OpenCV), at their presentation times from ``t0_s`` (or
    ``t0_s + k / rate_hz`` if given: :func:`_video_times`); every ``every``-th frame kept (the others decoded and
    dropped)."""
    name = str(path)
    _check_read_options(downscale, every, name)
    video = _Video(path, downscale, every)
    if stream:
        first = next(video.read(np.zeros(1, np.int64)), None)
        stamps = video.stamps_ms() if first is not None else np.empty(0)
        if first is None or len(stamps) == 0:
            raise OrientrackError(f"{name}: expected video frames, decoded none")
        images: Any = FrameStream(video, np.arange(len(stamps)), first.shape[:2], max_array_bytes)
        return CameraFrames(t_s=_video_times(stamps, video, rate_hz, t0_s), images=images, source=name)
    frames: list[np.ndarray] = []
    read: list[float] = []
    for k, rgb in enumerate(video.read(stamps_ms=read)):
        if frames and rgb.shape != frames[0].shape:
            raise OrientrackError(f"{name}: expected frames of one size, frame {k * every} changes it")
        if (len(frames) + 1) * rgb.nbytes > max_array_bytes:
            raise OrientrackError(
                f"{name}: the decoded frames exceed the {max_array_bytes}-byte cap (max_array_bytes; {SMALLER})"
            )
        frames.append(rgb)
    if not frames:
        raise OrientrackError(f"{name}: expected video frames, decoded none")
    t_s = _video_times(np.asarray(read), video, rate_hz, t0_s)
    return CameraFrames(t_s=t_s, images=np.stack(frames), source=name)


def load_camera(
    source: PathLike | Sequence[PathLike],
    *,
    rate_hz: float | None = None,
    t0_s: float = 0.0,
    downscale: int = 1,
    every: int = 1,
    max_bytes: int = DEFAULT_MAX_FILE_BYTES,
    max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES,
    stream: bool = False,
    max_frame_stitch_bytes: int = DEFAULT_MAX_ARRAY_BYTES,
) -> CameraFrames:
    """Load camera frames.

    Sources:
      * a ``.p`` / ``.mat`` file holding ``{'cam': (H, W, 3, K) uint8, 'ts': (1, K)}`` (ECE276A). Also accepted,
        told apart by K = len(ts): (K, H, W, 3), and gray-scale (H, W, K) / (K, H, W) (replicated to RGB with a
        DataWarning). Integer or float images with whole values 0..255 are converted to uint8.
      * a directory of image files (sorted by name, numbers in natural order) or a list of image files; their
        times are ``t0_s + k / rate_hz`` (``rate_hz`` required). Gray images are replicated to RGB with a
        DataWarning; every image must have the same size. ``downscale`` > 1 shrinks them by that integer factor.
      * a video file (``.mp4``, ``.mov``, ``.avi``, ``.mkv``, ...; OpenCV, the ``refine`` extra): its frames at their
        own presentation times from ``t0_s`` at the first (a variable frame rate kept), or at ``t0_s + k / rate_hz``
        if ``rate_hz`` is given; ``downscale`` as for images.

    Image files and videos are read a frame at a time: ``every`` and ``downscale`` bound the memory they take.
    With ``stream``, their frames are not read here at all (a video is decoded once to count and time its frames,
    image files' headers are read): ``images`` is a :class:`~orientrack.io.frame_stream.FrameStream`, decoding them
    each time it is iterated, one frame in memory at a time, so the panorama of a video longer than memory holds
    can be stitched; ``np.asarray(images)`` reads them all (within ``max_array_bytes``). A ``.p`` / ``.mat`` stack in
    the course's (H, W, 3, K) uint8 layout streams too: it is in memory, and its frames are turned frame-major 64 at
    a time as they are read, where loading copies the whole stack.

    Args:
        source: the file, directory or list of image files.
        rate_hz: frame rate for image files, Hz; for a video, in place of its frames' own times (refused for a
            ``.p`` / ``.mat`` file, whose frames carry their times).
        t0_s: time of the first image file, s.
        downscale: integer shrink factor (box filter) of every frame.
        every: keep every ``every``-th frame (1: all; the first is kept), with its own time.
        max_bytes: refuse larger ``.p`` / ``.mat`` files.
        max_array_bytes: refuse stacks larger than this.
        max_frame_stitch_bytes: refuse frames (after ``downscale``) whose stitching would take more memory than
            this (about :data:`STITCH_BYTES_PER_FRAME_BYTE` times a frame's bytes; default the array cap,
            ``$ORIENTRACK_MAX_ARRAY_BYTES``, 4 GiB: frames up to about 70 Mpx).
        stream: read a video's or image files' frames while ``images`` is iterated; a ``.p`` / ``.mat`` stack in the
            ECE276A layout (H, W, 3, K) uint8 is in memory anyway, and its frames are turned frame-major (and
            shrunk) while read, so it is never copied whole (other stacks: an array).
    Returns:
        CameraFrames with ``images`` (K, H, W, 3) uint8 (or a FrameStream of that shape) and ``t_s`` (K,) s.
    Raises:
        OrientrackError: naming the file and saying what was expected and what came.
    """
    frames = _load_camera(source, rate_hz, t0_s, downscale, every, max_bytes, max_array_bytes, stream)
    h, w = frames.images.shape[1:3]
    if downscale > 1 and min(h, w) < MIN_SHRUNK_PX:
        raise OrientrackError(
            f"{frames.source}: expected frames of at least {MIN_SHRUNK_PX} x {MIN_SHRUNK_PX} pixels after the "
            f"downscale by {downscale}, got {w} x {h} (a smaller --cam-downscale)"
        )
    need = STITCH_BYTES_PER_FRAME_BYTE * h * w * 3
    if need > max_frame_stitch_bytes:
        raise OrientrackError(
            f"{frames.source}: frames of {w} x {h} pixels: stitching one takes about {need / 2**30:.1f} GiB, over the "
            f"{max_frame_stitch_bytes}-byte cap (max_frame_stitch_bytes, $ORIENTRACK_MAX_ARRAY_BYTES); shrink them "
            "as they are read (downscale, --cam-downscale)"
        )
    return frames


MIN_SHRUNK_PX = 4
"""The least width and height :func:`load_camera` leaves a frame with when it shrinks it."""

STITCH_BYTES_PER_FRAME_BYTE = 20
"""Peak memory of stitching one frame over its uint8 bytes (float copies, prefilter, maps): a 95 Mpx frame, 285 MB,
peaked at 5.8 GB. :func:`load_camera` refuses frames whose stitching would pass ``max_frame_stitch_bytes``."""


def _load_camera(
    source: PathLike | Sequence[PathLike],
    rate_hz: float | None,
    t0_s: float,
    downscale: int,
    every: int,
    max_bytes: int,
    max_array_bytes: int,
    stream: bool,
) -> CameraFrames:
    """:func:`load_camera`'s work, by kind of source."""
    if not isinstance(source, str | os.PathLike):
        files = [Path(p) for p in source]
        return _load_image_files(
            files, f"{len(files)} image files", rate_hz, t0_s, downscale, every, max_array_bytes, stream
        )
    name = str(source)
    if os.path.isdir(source):
        files = sorted(
            (p for p in Path(source).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
            key=_natural_key,
        )
        return _load_image_files(files, name, rate_hz, t0_s, downscale, every, max_array_bytes, stream)
    if Path(name).suffix.lower() in IMAGE_SUFFIXES:
        return _load_image_files([Path(name)], name, rate_hz, t0_s, downscale, every, max_array_bytes, stream)
    if Path(name).suffix.lower() in VIDEO_SUFFIXES:
        return _load_video(Path(name), rate_hz, t0_s, downscale, every, max_array_bytes, stream)
    _check_read_options(downscale, every, name)
    if rate_hz is not None:
        raise OrientrackError(
            f"{name}: expected no rate_hz (--cam-rate-hz) for a .p / .mat camera file: its frames carry their own "
            f"times ('ts'), got {rate_hz}"
        )
    obj = load_container(source, max_bytes=max_bytes, max_array_bytes=max_array_bytes)
    if not (isinstance(obj, dict) and "cam" in obj and "ts" in obj):
        raise OrientrackError(f"{name}: {_CAM_EXPECTED}, got {describe(obj)}")
    cam = obj["cam"]
    if not isinstance(cam, np.ndarray):
        raise OrientrackError(f"{name}: {_CAM_EXPECTED}, got 'cam' as {describe(cam)}")
    t_s = time_vector(obj["ts"], name, "camera 'ts'")
    if t_s.size < 1:
        raise OrientrackError(f"{name}: expected at least 1 camera frame, got 0 timestamps")
    if stream and _pixel_major(cam, t_s.size):
        return _stream_pixel_major(cam, t_s, name, downscale, every, max_array_bytes)
    images = _to_uint8(_stack_to_khw3(cam, t_s.size, name), name)
    frames = _check_images(images, t_s, name)
    if every == 1 and downscale == 1:
        return frames
    kept = frames.images[::every]
    small = np.stack([_reduce(img, downscale) for img in kept]) if downscale > 1 else kept
    return CameraFrames(t_s=frames.t_s[::every].copy(), images=np.ascontiguousarray(small), source=name)
