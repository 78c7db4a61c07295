"""A restricted unpickler: NumPy arrays, NumPy scalars and plain containers, and nothing that can run code.

``pickle.load`` on a file from the internet runs whatever the file names (``os.system``, ``builtins.eval``...).
The course files only need three globals (checked on every ``.p`` file in the shared data):
``numpy.core.multiarray._reconstruct``, ``numpy.ndarray`` and ``numpy.dtype``. Pickles written by NumPy 2.x use
``numpy._core...`` instead, protocols 0-2 written by Python 3 add ``_codecs.encode`` (how they store bytes),
protocol 5 uses ``numpy._core.numeric._frombuffer`` and scalars use ``...multiarray.scalar``. Those, plus a
few harmless builtins (set, frozenset, complex, bytes, bytearray, OrderedDict), are all :func:`safe_pickle_load`
resolves; every other global is refused before anything is called.

Each allowed callable is a wrapper that checks its arguments (no object dtypes, no ``bytearray(10**12)``,
array sizes under a cap), and the ``BUILD`` opcode, which is how ``ndarray.__setstate__`` and
``dtype.__setstate__`` get their state, is checked too: a forged dtype state that claims to hold Python object
pointers is refused, and an array state must carry exactly the bytes its shape claims. The file size is capped
before reading. This is the pure-Python ``pickle._Unpickler`` (the C one cannot intercept ``BUILD``); the
course files are one large byte string each, so it is fast enough.
"""

from __future__ import annotations

import collections
import contextlib
import io
import math
import os
import pickle
import stat
import struct
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from orientrack.errors import OrientrackError


def _env_bytes(name: str, default: int) -> int:
    """A byte count from the environment (so the command line can raise a cap), else ``default``."""
    value = os.environ.get(name, "").strip()
    if not value:
        return default
    try:
        n = int(float(value))
    except ValueError:
        n = -1
    if n <= 0:
        warnings.warn(f"ignoring {name}={value!r}: expected a positive number of bytes", stacklevel=2)
        return default
    return n


DEFAULT_MAX_FILE_BYTES = _env_bytes("ORIENTRACK_MAX_FILE_BYTES", 2 * 1024**3)
"""Largest input file any loader reads (the biggest course files, camera stacks, are under 1 GB);
``$ORIENTRACK_MAX_FILE_BYTES`` overrides it."""

DEFAULT_MAX_ARRAY_BYTES = _env_bytes("ORIENTRACK_MAX_ARRAY_BYTES", 4 * 1024**3)
"""Largest total size of the arrays one file may rebuild; ``$ORIENTRACK_MAX_ARRAY_BYTES`` overrides it."""

_ALLOWED_KINDS = frozenset("biufcSUVMm")
# dtype flag bits that mean "items are (or contain) Python object pointers" (NumPy's ndarraytypes.h:
# NPY_ITEM_REFCOUNT 0x01, NPY_LIST_PICKLE 0x02, NPY_ITEM_IS_POINTER 0x04, NPY_USE_GETITEM 0x20,
# NPY_USE_SETITEM 0x40). A legitimate plain dtype never has them.
_POINTER_FLAGS = 0x01 | 0x02 | 0x04 | 0x20 | 0x40


class UnsafePickleError(OrientrackError):
    """A pickle asked for something the restricted unpickler refuses (a global, an object dtype, a huge size)."""


def _multiarray_attr(name: str) -> Any:
    """The real NumPy function behind ``numpy[._]core.multiarray.<name>``, without importing the deprecated path."""
    try:
        from numpy._core import multiarray  # NumPy >= 2
    except ImportError:  # pragma: no cover - NumPy 1.x
        from numpy.core import multiarray  # type: ignore[no-redef]
    return getattr(multiarray, name)


class _NdarrayToken:
    """Stands in for ``numpy.ndarray`` so that the class itself is never called (``ndarray((10**12,))``)."""

    def __repr__(self) -> str:
        return "numpy.ndarray"


_NDARRAY = _NdarrayToken()


class _Limits:
    """Per-load state: where we read from and how much array memory has been granted so far."""

    def __init__(self, name: str, max_array_bytes: int) -> None:
        self.name = name
        self.max_array_bytes = max_array_bytes
        self.array_bytes = 0

    def refuse(self, what: str) -> UnsafePickleError:
        return UnsafePickleError(f"{self.name}: refused by the safe unpickler: {what}; nothing was executed")

    def grant(self, nbytes: int, what: str) -> None:
        self.array_bytes += nbytes
        if self.array_bytes > self.max_array_bytes:
            raise self.refuse(
                f"{what} would bring the arrays to {self.array_bytes} bytes, over the cap of "
                f"{self.max_array_bytes} bytes (max_array_bytes)"
            )


def _check_dtype(dt: Any, limits: _Limits, depth: int = 0) -> np.dtype:
    if not isinstance(dt, np.dtype):
        raise limits.refuse(f"expected a numpy.dtype, got {type(dt).__name__}")
    if depth > 8:
        raise limits.refuse("dtype nested more than 8 levels deep")
    if dt.hasobject or dt.kind not in _ALLOWED_KINDS or dt.flags & _POINTER_FLAGS:
        raise limits.refuse(
            f"dtype {dt!r} holds Python objects (only plain numeric/string dtypes are allowed)"
        )
    if dt.fields:
        for field in dt.fields.values():
            sub, offset = field[0], field[1]
            _check_dtype(sub, limits, depth + 1)
            # a forged state can put a field outside the record: reading it would read outside the buffer
            if not isinstance(offset, int) or offset < 0 or offset + sub.itemsize > dt.itemsize:
                raise limits.refuse(f"dtype {dt!r:.80} has a field outside its {dt.itemsize}-byte record")
    if dt.subdtype is not None:
        base, shape = dt.subdtype
        _check_dtype(base, limits, depth + 1)
        if base.itemsize * math.prod(shape) != dt.itemsize:
            raise limits.refuse(f"dtype {dt!r:.80} has an inconsistent sub-array size")
    return dt


def _check_shape(shape: Any, limits: _Limits) -> tuple[int, ...]:
    if isinstance(shape, int) and not isinstance(shape, bool):
        shape = (shape,)
    if not isinstance(shape, tuple) or len(shape) > 32:
        raise limits.refuse(f"array shape must be a tuple of at most 32 ints, got {type(shape).__name__}")
    for n in shape:
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise limits.refuse(f"array shape must hold non-negative ints, got {shape!r:.80}")
    return shape


def _byte_len(data: Any) -> int | None:
    if isinstance(data, bytes | bytearray):
        return len(data)
    if isinstance(data, str):  # Python 2 pickles read with encoding='latin1': one char per byte
        return len(data)
    if isinstance(data, pickle.PickleBuffer):
        return memoryview(data).nbytes
    return None


def _make_callables(limits: _Limits) -> dict[tuple[str, str], Callable[..., Any]]:
    real_reconstruct = _multiarray_attr("_reconstruct")
    real_scalar = _multiarray_attr("scalar")

    def reconstruct(subtype: Any, shape: Any, typecode: Any) -> np.ndarray:
        if subtype is not _NDARRAY:
            raise limits.refuse(f"_reconstruct of {subtype!r:.60} (only numpy.ndarray)")
        shape = _check_shape(shape, limits)
        if math.prod(shape) > 1024:  # NumPy always passes (0,): the real shape comes with BUILD
            raise limits.refuse(f"_reconstruct with shape {shape!r:.80}")
        if not isinstance(typecode, bytes | str) or len(typecode) != 1:
            raise limits.refuse(f"_reconstruct with typecode {typecode!r:.40}")
        return real_reconstruct(np.ndarray, shape, typecode)

    def dtype(obj: Any, align: Any = False, copy: Any = True) -> np.dtype:
        if not isinstance(obj, str | bytes) or len(obj) > 64:
            raise limits.refuse(f"numpy.dtype({obj!r:.60})")
        if isinstance(obj, bytes):
            obj = obj.decode("latin1")
        try:
            dt = np.dtype(obj, align=bool(align), copy=bool(copy))
        except (TypeError, ValueError) as exc:
            raise limits.refuse(f"numpy.dtype({obj!r:.60}): {exc}") from None
        return _check_dtype(dt, limits)

    def scalar(dt: Any, data: Any = None) -> Any:
        dt = _check_dtype(dt, limits)
        n = _byte_len(data)
        if n is None or n != dt.itemsize:
            raise limits.refuse(
                f"numpy scalar of {dt} needs {dt.itemsize} bytes of data, got {type(data).__name__}"
            )
        return real_scalar(dt, data)

    def frombuffer(buf: Any, dt: Any, shape: Any, order: Any) -> np.ndarray:
        dt = _check_dtype(dt, limits)
        shape = _check_shape(shape, limits)
        nbytes = math.prod(shape) * dt.itemsize
        if _byte_len(buf) != nbytes or order not in ("C", "F", "A", "K"):
            raise limits.refuse(f"_frombuffer: shape {shape!r:.60} of {dt} does not match its buffer")
        limits.grant(nbytes, f"an array of shape {shape!r:.60}")
        return np.frombuffer(buf, dtype=dt).reshape(shape, order=order)

    def codecs_encode(obj: Any, encoding: Any = "utf-8", errors: Any = "strict") -> bytes:
        # Protocols 0-2 store bytes b as _codecs.encode(b.decode('latin1'), 'latin1'); other codecs (zlib,
        # bz2...) could expand a few bytes into gigabytes, so only that one is allowed.
        if not isinstance(obj, str) or encoding not in ("latin1", "latin-1") or errors != "strict":
            raise limits.refuse(f"_codecs.encode with encoding {encoding!r:.30}")
        return obj.encode("latin1")

    def bytes_(*args: Any) -> bytes:
        if not args:
            return b""
        if isinstance(args[0], bytes | bytearray) and len(args) == 1:
            return bytes(args[0])
        if isinstance(args[0], str) and len(args) == 2 and args[1] in ("latin1", "latin-1"):
            return args[0].encode("latin1")
        raise limits.refuse("builtins.bytes with arguments other than a byte string")

    def bytearray_(*args: Any) -> bytearray:
        return bytearray(bytes_(*args))  # never bytearray(n): that would allocate n bytes

    def complex_(real: Any = 0.0, imag: Any = 0.0) -> complex:
        if not all(isinstance(v, int | float) for v in (real, imag)):
            raise limits.refuse("builtins.complex with non-numeric arguments")
        return complex(real, imag)

    def set_(items: Any = ()) -> set:
        return set(_plain_iterable(items))

    def frozenset_(items: Any = ()) -> frozenset:
        return frozenset(_plain_iterable(items))

    def ordered_dict(items: Any = ()) -> collections.OrderedDict:
        return collections.OrderedDict(_plain_iterable(items))

    def _plain_iterable(items: Any) -> Any:
        if not isinstance(items, list | tuple | set | frozenset | dict):
            raise limits.refuse(f"container built from {type(items).__name__}")
        return items

    table: dict[tuple[str, str], Callable[..., Any]] = {}
    for core in ("numpy.core", "numpy._core"):
        table[(f"{core}.multiarray", "_reconstruct")] = reconstruct
        table[(f"{core}.multiarray", "scalar")] = scalar
        table[(f"{core}.numeric", "_frombuffer")] = frombuffer
    table[("numpy", "dtype")] = dtype
    table[("_codecs", "encode")] = codecs_encode
    for builtins_name in ("builtins", "__builtin__"):
        table[(builtins_name, "bytes")] = bytes_
        table[(builtins_name, "bytearray")] = bytearray_
        table[(builtins_name, "complex")] = complex_
        table[(builtins_name, "set")] = set_
        table[(builtins_name, "frozenset")] = frozenset_
    table[("collections", "OrderedDict")] = ordered_dict
    return table


class _SafeUnpickler(pickle._Unpickler):  # type: ignore[name-defined, misc]
    dispatch = dict(pickle._Unpickler.dispatch)  # type: ignore[attr-defined]

    def __init__(self, file: Any, limits: _Limits, size: int) -> None:
        super().__init__(file, encoding="latin1")
        self._limits = limits
        self._size = size
        self._callables = _make_callables(limits)

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) == ("numpy", "ndarray"):
            return _NDARRAY
        try:
            return self._callables[(module, name)]
        except (KeyError, TypeError):
            raise self._limits.refuse(f"global '{module!s:.80}.{name!s:.80}'") from None

    def persistent_load(self, pid: Any) -> Any:
        raise self._limits.refuse("persistent id")

    def _load_build(self) -> None:
        stack = self.stack  # type: ignore[attr-defined]
        state = stack.pop()
        inst = stack[-1]
        limits = self._limits
        if isinstance(inst, np.ndarray) and type(inst) is np.ndarray:
            _check_array_state(state, limits)
            inst.__setstate__(state)
        elif isinstance(inst, np.dtype):
            if not isinstance(state, tuple) or len(state) > 9:
                raise limits.refuse(f"dtype state of type {type(state).__name__}")
            inst.__setstate__(state)  # type: ignore[attr-defined]
            _check_dtype(inst, limits)
        else:
            raise limits.refuse(f"setting the state of a {type(inst).__name__}")

    dispatch[pickle.BUILD[0]] = _load_build  # type: ignore[assignment]

    def _load_bytearray8(self) -> None:
        # pickle's own BYTEARRAY8 allocates the claimed length before it reads: a 12-byte file claiming 2**34
        # bytes would zero 16 GiB. No claim can be longer than the input it comes from.
        (n,) = struct.unpack("<Q", self.read(8))  # type: ignore[attr-defined]
        if n > self._size:
            raise self._limits.refuse(f"a BYTEARRAY8 of {n} bytes in a {self._size}-byte input")
        buf = bytearray(n)
        self.readinto(buf)  # type: ignore[attr-defined]
        self.append(buf)  # type: ignore[attr-defined]

    dispatch[pickle.BYTEARRAY8[0]] = _load_bytearray8  # type: ignore[assignment]


class _BoundedReader:
    """A binary file as the unpickler reads it, every read capped at what is left of its ``size`` bytes.

    A file object's read(n) allocates n bytes before it reads (a forged BINBYTES8 length would allocate it); a
    bounded read never asks for more than the file holds.
    """

    def __init__(self, fh: Any, size: int) -> None:
        self._fh, self._left = fh, size

    def read(self, n: int = -1) -> bytes:
        n = self._left if n is None or n < 0 or n > self._left else n
        data = self._fh.read(n)
        self._left -= len(data)
        return data

    def readline(self) -> bytes:
        line = self._fh.readline(self._left)
        self._left -= len(line)
        return line


def _check_array_state(state: Any, limits: _Limits) -> None:
    """ndarray.__setstate__ takes (version, shape, dtype, is_fortran, data) or the 4-tuple without version."""
    if not isinstance(state, tuple) or len(state) not in (4, 5):
        raise limits.refuse(f"ndarray state of type {type(state).__name__}")
    shape, dt, data = state[-4], state[-3], state[-1]
    shape = _check_shape(shape, limits)
    dt = _check_dtype(dt, limits)
    nbytes = math.prod(shape) * dt.itemsize
    n = _byte_len(data)
    if n is None or n != nbytes:
        got = f"{n} bytes" if n is not None else type(data).__name__
        raise limits.refuse(f"an array of shape {shape!r:.60} and dtype {dt} needs {nbytes} bytes, got {got}")
    limits.grant(nbytes, f"an array of shape {shape!r:.60}")


_PLAIN_LEAVES = (str, bytes, bytearray, int, float, complex, bool, type(None))


def _check_result(obj: Any, limits: _Limits) -> None:
    """Walk the loaded object (iteratively: a hostile pickle can nest deeply) and accept plain data only."""
    seen: set[int] = set()
    todo = [obj]
    while todo:
        item = todo.pop()
        if id(item) in seen:
            continue
        seen.add(id(item))
        if isinstance(item, np.ndarray):
            if type(item) is not np.ndarray:
                raise limits.refuse(f"array subclass {type(item).__name__}")
            _check_dtype(item.dtype, limits)
        elif isinstance(item, np.generic):
            _check_dtype(item.dtype, limits)
        elif isinstance(item, dict):
            todo.extend(item.keys())
            todo.extend(item.values())
        elif isinstance(item, list | tuple | set | frozenset):
            todo.extend(item)
        elif not isinstance(item, _PLAIN_LEAVES):
            raise limits.refuse(f"an object of type {type(item).__name__}")


@contextlib.contextmanager
def open_capped(
    path: str | os.PathLike[str], max_bytes: int = DEFAULT_MAX_FILE_BYTES
) -> Iterator[tuple[Any, int]]:
    """Open an input file for binary reading, refusing missing, empty and implausibly large files.

    Args:
        path: the file.
        max_bytes: size cap in bytes (checked on the size before anything is read).
    Yields:
        (file object, size in bytes).
    Raises:
        OrientrackError: naming the file, for a missing/unreadable/empty/too large file.
    """
    name = str(path)
    refuse_special_file(path)
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed below, after the caller's block
    except FileNotFoundError:
        raise OrientrackError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise OrientrackError(f"{name}: expected a file, got a directory") from None
    except OSError as exc:
        raise OrientrackError(f"{name}: cannot read: {exc.strerror or exc}") from None
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size > max_bytes:
            raise OrientrackError(
                f"{name}: file is {size} bytes, more than the {max_bytes}-byte cap for input files "
                "(pass a larger max_bytes or set ORIENTRACK_MAX_FILE_BYTES if it is genuine)"
            )
        if size == 0:
            raise OrientrackError(f"{name}: file is empty (0 bytes)")
        yield fh, size


def refuse_special_file(path: str | os.PathLike[str]) -> None:
    """Refuse a path that exists but is no regular file or directory (a FIFO, a socket, a device): opening a FIFO
    blocks until something writes to it, and a device never ends. A missing path is left to the caller's open."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
        raise OrientrackError(f"{path}: expected a regular file, got {kind}")


def safe_pickle_loads(
    data: bytes, name: str = "<bytes>", *, max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES
) -> Any:
    """Unpickle bytes with the restricted unpickler (see the module docstring for what is allowed).

    Args:
        data: the pickle.
        name: how error messages name the source.
        max_array_bytes: cap on the total bytes of the arrays rebuilt.
    Returns:
        The object: NumPy arrays/scalars with plain dtypes, and dicts, lists, tuples, sets, str, bytes, numbers.
    Raises:
        UnsafePickleError: a refused global, object dtype or size (nothing was executed).
        OrientrackError: anything else wrong with the bytes (truncated, not a pickle, ...).
    """
    if not data:
        raise OrientrackError(f"{name}: file is empty (0 bytes)")
    return unpickle_stream(io.BytesIO(data), len(data), name, max_array_bytes=max_array_bytes)


def unpickle_stream(
    file: Any, size: int, name: str = "<stream>", *, max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES
) -> Any:
    """Unpickle ``size`` bytes from a binary file object with the restricted unpickler.

    Reading from the file, not from a copy of it in memory, keeps the peak at one copy of the arrays (a
    1.1 GB camera pickle: 1.1 GB, not 2.2 GB). Reads never ask for more than is left of ``size``.

    Args:
        file: binary file object positioned at the pickle's first byte.
        size: bytes from there to the end of the input.
        name: how error messages name the source.
        max_array_bytes: cap on the total bytes of the arrays rebuilt.
    Returns:
        As :func:`safe_pickle_loads`.
    Raises:
        As :func:`safe_pickle_loads`.
    """
    limits = _Limits(name, max_array_bytes)
    try:
        obj = _SafeUnpickler(_BoundedReader(file, size), limits, size).load()
    except OrientrackError:
        raise
    except EOFError:
        raise OrientrackError(f"{name}: expected a pickle, got a truncated file ({size} bytes)") from None
    except (Exception, RecursionError) as exc:  # the pure-Python unpickler fails in many ways on garbage
        detail = str(exc).splitlines()[0][:120] if str(exc) else ""
        raise OrientrackError(
            f"{name}: expected a pickle, got unreadable data ({type(exc).__name__}: {detail})"
        ) from None
    _check_result(obj, limits)
    return obj


def safe_pickle_load(
    path: str | os.PathLike[str],
    *,
    max_bytes: int = DEFAULT_MAX_FILE_BYTES,
    max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES,
) -> Any:
    """Load a pickle file that may be hostile: only NumPy arrays/scalars and plain containers come back.

    Args:
        path: the ``.p`` / ``.pkl`` file (any protocol 0-5; Python 2 pickles are read with encoding latin1).
        max_bytes: refuse files larger than this many bytes (checked before reading).
        max_array_bytes: refuse pickles whose arrays add up to more than this many bytes.
    Returns:
        The unpickled object.
    Raises:
        UnsafePickleError: the file names a refused global (e.g. ``os.system``) or breaks a limit; nothing ran.
        OrientrackError: missing, empty, too large, truncated or not a pickle.
    """
    name = str(Path(path))
    with open_capped(path, max_bytes) as (fh, size):
        return unpickle_stream(fh, size, name, max_array_bytes=max_array_bytes)
