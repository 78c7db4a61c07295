"""Shared plumbing for the loaders: read a pickle or MATLAB file safely, describe what came, check arrays."""

from __future__ import annotations

import io
import os
import struct
import warnings
import zlib
from typing import Any

import numpy as np

from orientrack.errors import OrientrackError
from orientrack.io.safe_pickle import (
    DEFAULT_MAX_ARRAY_BYTES,
    DEFAULT_MAX_FILE_BYTES,
    open_capped,
    unpickle_stream,
)

PathLike = str | os.PathLike[str]
_MAT_HEAD_BYTES = 520  # what tells the formats apart: the MAT text header, or the HDF5 signature at byte 512


class DataWarning(UserWarning):
    """Input data were loaded but something in them deserves attention (repaired, saturated, gapped...)."""


def warn(message: str) -> None:
    """Issue a :class:`DataWarning` attributed to the loader's caller."""
    warnings.warn(message, DataWarning, stacklevel=4)


def describe(obj: Any) -> str:
    """A short description of what a file held, for error messages: 'ndarray (6, 3) float64', 'dict with keys [..]'."""
    if isinstance(obj, np.ndarray):
        return f"ndarray {tuple(obj.shape)} {obj.dtype}"
    if isinstance(obj, dict):
        keys = sorted(str(k)[:30] for k in obj)
        shown = ", ".join(repr(k) for k in keys[:8]) + (", ..." if len(keys) > 8 else "")
        return f"dict with keys [{shown}]"
    if isinstance(obj, list | tuple):
        return f"{type(obj).__name__} of length {len(obj)}"
    return type(obj).__name__


_ZLIB_MAX_RATIO = 1032
"""DEFLATE's largest possible expansion (258-byte matches coded in about 2 bits each: zlib tech notes)."""


def _check_mat_inflated_size(data: bytes, name: str, max_bytes: int) -> None:
    """Refuse MAT v5 files whose compressed variables would inflate past ``max_bytes`` (a zip bomb).

    Walks the top-level data elements (MATLAB 'MAT-File Format', level 5: 128-byte header, then 8-byte tags
    type/size) and inflates each miCOMPRESSED element incrementally, counting bytes but keeping none.
    A malformed layout stops the walk; SciPy then reports the damage.
    """
    if len(data) < 128 or len(data) * _ZLIB_MAX_RATIO <= max_bytes:
        return  # even fully inflated it would fit: skip the second decompression
    endian = "<" if data[126:128] == b"IM" else ">"
    pos, total = 128, 0
    while pos + 8 <= len(data):
        mtype, nbytes = struct.unpack(endian + "II", data[pos : pos + 8])
        if mtype >> 16:  # "small data element": 4 bytes of data packed in the tag
            pos += 8
            continue
        body = data[pos + 8 : pos + 8 + nbytes]
        if mtype == 15:  # miCOMPRESSED
            inflater = zlib.decompressobj()
            chunk = body
            try:
                while chunk and not inflater.eof:
                    total += len(inflater.decompress(chunk, 1 << 24))
                    if total > max_bytes:
                        raise OrientrackError(
                            f"{name}: compressed MATLAB variables inflate to more than the {max_bytes}-byte "
                            "cap (max_array_bytes)"
                        )
                    chunk = inflater.unconsumed_tail
            except zlib.error:
                return
        else:
            total += nbytes
        pos += 8 + nbytes


def load_container(
    path: PathLike,
    *,
    max_bytes: int = DEFAULT_MAX_FILE_BYTES,
    max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES,
) -> Any:
    """Read a pickle (restricted unpickler) or a MATLAB v4/v5/v7 file.

    The format is recognised by content (the 'MATLAB' text header, the pickle protocol byte), then by suffix.

    Returns:
        The unpickled object, or for a MATLAB file a dict of its variables (the ``__header__`` etc. removed).
    Raises:
        OrientrackError: naming the file, if it is missing, empty, too big, damaged or neither format.
    """
    name = str(path)
    suffix = os.path.splitext(name)[1].lower()
    with open_capped(path, max_bytes) as (fh, size):
        try:
            head = fh.read(_MAT_HEAD_BYTES)
            is_mat = head[:6] == b"MATLAB" or (suffix == ".mat" and head[:1] != b"\x80")
            if not is_mat:  # a pickle: unpickled straight from the file (one copy of its arrays in memory)
                fh.seek(0)
                return unpickle_stream(fh, size, name, max_array_bytes=max_array_bytes)
            data = head + fh.read(max_bytes + 1 - len(head))
        except OSError as exc:
            raise OrientrackError(f"{name}: cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:  # the file grew while we read it
        raise OrientrackError(f"{name}: file is more than the {max_bytes}-byte cap for input files")
    if data[:10] == b"MATLAB 7.3" or data[512:516] == b"\x89HDF":
        raise OrientrackError(f"{name}: MATLAB v7.3 (HDF5) files are not supported; re-save it with save -v7")
    _check_mat_inflated_size(data, name, max_array_bytes)
    import scipy.io

    try:
        with warnings.catch_warnings():
            warnings.simplefilter(
                "ignore"
            )  # SciPy warns about odd headers; a failure below says what matters
            contents = scipy.io.loadmat(io.BytesIO(data), squeeze_me=False, struct_as_record=True)
    except MemoryError:
        raise OrientrackError(f"{name}: MATLAB file claims more memory than is available") from None
    except Exception as exc:  # SciPy raises ValueError, TypeError, OSError, zlib.error... on damaged files
        detail = str(exc).splitlines()[0][:120] if str(exc) else ""
        raise OrientrackError(
            f"{name}: expected a MATLAB .mat file, got unreadable data ({type(exc).__name__}: {detail})"
        ) from None
    return {k: v for k, v in contents.items() if not k.startswith("__")}


def real_array(value: Any, name: str, what: str, expected: str) -> np.ndarray:
    """``value`` as a float64 array, or an OrientrackError if it is not a real numeric array.

    Args:
        value: what the file held.
        name: the file, for messages.
        what: which field (e.g. "IMU 'ts'").
        expected: the expected shape in words, for messages.
    """
    if isinstance(value, list | tuple):
        try:
            value = np.asarray(value)
        except (ValueError, TypeError):
            raise OrientrackError(f"{name}: expected {what} as {expected}, got a ragged list") from None
    if not isinstance(value, np.ndarray):
        raise OrientrackError(f"{name}: expected {what} as {expected}, got {describe(value)}")
    if value.dtype.kind not in "iuf":
        raise OrientrackError(
            f"{name}: expected {what} as a real numeric array {expected}, got {describe(value)}"
        )
    return np.asarray(value, dtype=np.float64)


def time_vector(value: Any, name: str, what: str, n: int | None = None) -> np.ndarray:
    """A (N,) float64 time vector from a (1, N), (N, 1) or (N,) array; finite; length ``n`` if given."""
    t = real_array(value, name, what, "(1, N)")
    if t.ndim > 2 or (t.ndim == 2 and 1 not in t.shape):
        raise OrientrackError(f"{name}: expected {what} of shape (1, N), got {describe(value)}")
    t = t.reshape(-1)
    if n is not None and t.size != n:
        raise OrientrackError(f"{name}: expected {what} with {n} entries (one per sample), got {t.size}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise OrientrackError(f"{name}: expected finite {what}, got {t[bad[0]]} at index {bad[0]}")
    return t


def repair_time_order(t_s: np.ndarray, name: str, what: str) -> np.ndarray:
    """Check sample times and return the indices to keep.

    Policy (the same for IMU, VICON and camera):
      * a time earlier than the one before it -> OrientrackError naming the first such index (we cannot know
        which of the two samples is wrong);
      * a repeated time -> the later sample is dropped, with one DataWarning giving the count and the first index;
      * a gap more than 10 x the median step (and over 50 ms) -> kept, with a DataWarning.

    Returns:
        (M,) int indices into ``t_s`` of the samples to keep.
    """
    dt = np.diff(t_s)
    back = np.flatnonzero(dt < 0)
    if back.size:
        i = back[0] + 1
        raise OrientrackError(
            f"{name}: expected non-decreasing {what}, got t[{i}] = {t_s[i]:.6f} s before "
            f"t[{i - 1}] = {t_s[i - 1]:.6f} s (first at index {i})"
        )
    keep = np.ones(t_s.size, dtype=bool)
    dup = np.flatnonzero(dt == 0) + 1
    if dup.size:
        keep[dup] = False
        warn(f"{name}: dropped {dup.size} sample(s) with a repeated {what} value (first at index {dup[0]})")
    kept = np.flatnonzero(keep)
    if kept.size >= 3:
        step = np.diff(t_s[kept])
        med = float(np.median(step))
        gaps = np.flatnonzero((step > 10 * med) & (step > 0.05))
        if gaps.size:
            j = kept[gaps[0]]
            warn(
                f"{name}: {gaps.size} gap(s) in {what}; the first is {step[gaps[0]]:.3f} s after index {j} "
                f"(median step {med:.4f} s)"
            )
    return kept
