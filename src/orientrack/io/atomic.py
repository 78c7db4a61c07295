"""Atomic output: a file either appears complete or not at all, never half-written.

Each writer writes into a temporary file in the destination's directory (same file system, so the final
rename is atomic), flushes and fsyncs it, then ``os.replace``-s it over the destination. If anything fails or
the run is interrupted (KeyboardInterrupt included) the temporary file is removed and the destination keeps its
previous content, if any.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from orientrack.errors import OrientrackError

PathLike = str | os.PathLike[str]


def _umask() -> int:
    # os.umask can only be read by setting it; do it once, at import, before any thread writes files.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def atomic_write_with(path: PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Atomically create or replace ``path`` with whatever ``write(fileobj)`` writes.

    Use it for writers that want a file object, e.g. ``atomic_write_with(p, lambda f: fig.savefig(f,
    format="png"))`` or ``np.save``. Missing parent directories are created.

    Args:
        path: destination file.
        write: callable that writes the content into the binary file object it is given.
    Returns:
        The destination path.
    Raises:
        OrientrackError: the destination cannot be written (permissions, a directory in the way, disk full).
        Any exception ``write`` raises, after the temporary file is removed.
    """
    dest = Path(path)
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    except OSError as exc:
        raise OrientrackError(f"{dest}: cannot write output: {exc.strerror or exc}") from None
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, dest)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OrientrackError(f"{dest}: cannot write output: {exc.strerror or exc}") from exc
        raise
    _fsync_dir(dest.parent)
    return dest


def _fsync_dir(directory: Path) -> None:
    """Make the rename itself durable (POSIX); best effort, some file systems refuse."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Atomically write ``data`` to ``path``; see :func:`atomic_write_with`."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise OrientrackError(f"{path}: expected bytes to write, got {type(data).__name__}")
    return atomic_write_with(path, lambda fh: fh.write(data))


def atomic_write_text(path: PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Atomically write ``text`` to ``path`` (newlines written as given); see :func:`atomic_write_with`."""
    if not isinstance(text, str):
        raise OrientrackError(f"{path}: expected text to write, got {type(text).__name__}")
    return atomic_write_bytes(path, text.encode(encoding))


IMAGE_FORMATS = {
    ".png": "PNG",
    ".jpg": "JPEG",
    ".jpeg": "JPEG",
    ".tif": "TIFF",
    ".tiff": "TIFF",
    ".webp": "WEBP",
}
"""Image file suffixes :func:`atomic_save_image` writes, and their formats."""


def image_format(path: PathLike) -> str:
    """The format an image file's suffix names (:data:`IMAGE_FORMATS`).

    Raises:
        OrientrackError: another suffix, naming the ones written.
    """
    fmt = IMAGE_FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise OrientrackError(
            f"{path}: expected an image file name ending {', '.join(IMAGE_FORMATS)}, got {Path(path).suffix!r}"
        )
    return fmt


def _image_array(path: PathLike, image: np.ndarray) -> np.ndarray:
    """The image as a C-contiguous uint8 (H, W, 3), (H, W, 4) or (H, W) array, or an error naming the file."""
    a = np.asarray(image)
    if a.dtype != np.uint8 or not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))) or 0 in a.shape:
        raise OrientrackError(
            f"{path}: expected a uint8 image of shape (H, W, 3), (H, W, 4) or (H, W), got {a.dtype} {a.shape}"
        )
    return np.ascontiguousarray(a)


def atomic_save_image(path: PathLike, image: np.ndarray) -> Path:
    """Atomically save an image in the format its suffix names (PNG; JPEG at quality 95; TIFF; lossless WebP).

    Args:
        path: destination file.
        image: (H, W, 3) RGB, (H, W, 4) RGBA (not for JPEG) or (H, W) gray, uint8, row 0 at the top.
    Returns:
        The destination path.
    Raises:
        OrientrackError: an unknown suffix, the array is not such an image, or the file cannot be written.
    """
    from PIL import Image

    fmt = image_format(path)
    a = _image_array(path, image)
    if fmt == "JPEG" and a.ndim == 3 and a.shape[2] == 4:
        raise OrientrackError(
            f"{path}: JPEG holds no alpha channel: save an RGBA image as .png, .tif or .webp"
        )
    options: dict[str, Any] = {}
    if fmt == "JPEG":
        options["quality"] = 95
    elif fmt == "WEBP":
        options["lossless"] = True
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format=fmt, **options)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_save_png(path: PathLike, image: np.ndarray) -> Path:
    """Atomically save an image as PNG, whatever its name.

    Args:
        path: destination file.
        image: (H, W, 3) RGB, (H, W, 4) RGBA or (H, W) gray, uint8, row 0 at the top.
    Returns:
        The destination path.
    Raises:
        OrientrackError: the array is not such an image, or the file cannot be written.
    """
    from PIL import Image

    a = _image_array(path, image)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return atomic_write_bytes(path, buf.getvalue())
