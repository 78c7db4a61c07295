"""Comma-separated tables with one header row: the reading and writing the CSV loaders share."""

from __future__ import annotations

import csv
import io
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack.errors import OrientrackError
from orientrack.io._files import PathLike
from orientrack.io.safe_pickle import DEFAULT_MAX_FILE_BYTES, open_capped

_ROWS_PER_BLOCK = 50_000


def read_csv_table(
    path: PathLike,
    what: str,
    *,
    max_bytes: int = DEFAULT_MAX_FILE_BYTES,
    select: Callable[[list[str]], Sequence[int]] | None = None,
) -> tuple[list[str], np.ndarray]:
    """The header and the numbers of a comma-separated file with one header row.

    The separator is the header's: a comma, else a semicolon or a tab (European spreadsheet and logger exports),
    else runs of blanks. Numbers take a decimal point in every case.

    Args:
        path: the file.
        what: what the file should hold, for messages ("IMU CSV").
        max_bytes: refuse larger files.
        select: given the header, the columns to read (the others may hold text, as a ROS export's frame ids);
            None: every column must be numbers.
    Returns:
        (column names, stripped), (N, K) float64 rows (``nan`` and empty cells NaN; NaN in the columns not
        selected).
    Raises:
        OrientrackError: a missing, empty, unreadable or too large file (as every loader: open_capped), no
            header, a cell that is not a number, ragged rows.
    """
    name = str(path)
    with open_capped(path, max_bytes) as (fh, _):
        text = io.TextIOWrapper(fh, encoding="utf-8-sig", newline="")
        try:
            line = text.readline()
            if not line:
                raise StopIteration
            sep = _separator(line)
            # The csv module's checks (a quoted field past its limit) for any separator.
            fields = next(csv.reader([line], delimiter=sep or ","))
            header = [h.strip() for h in (fields if sep else line.split())]
            usecols = None if select is None else sorted(set(select(header)))
            start = text.tell()
            try:
                data = _loadtxt(text, sep, usecols)
            except ValueError:
                # An empty cell (a logger's row for one sensor leaves the other's blank) is a missing value: read
                # again, line by line, with such cells written nan (only then: it is slower). Any other bad cell
                # fails the same way again, and that error is the one reported.
                if not sep:
                    raise
                text.seek(start)
                data = _loadtxt((_blank_as_nan(row, sep) for row in text), sep, usecols)
        except OrientrackError:  # the caller's select(header), naming what the header lacks
            raise
        except StopIteration:
            raise OrientrackError(f"{name}: expected a {what} with a header row, got none") from None
        except (UnicodeDecodeError, csv.Error) as exc:
            raise OrientrackError(
                f"{name}: expected a {what} (UTF-8 text), got unreadable text ({exc})"
            ) from None
        except ValueError as exc:  # NumPy names the row (counted after the header) and the column
            raise OrientrackError(
                f"{name}: expected a number in every cell of the {what}, with nan for a missing value ({exc})"
            ) from None
        except OSError as exc:
            raise OrientrackError(f"{name}: cannot read: {exc.strerror or exc}") from None
        finally:
            text.detach()  # the file is open_capped's to close
    if not any(header):
        raise OrientrackError(
            f"{name}: expected a {what} whose first row names the columns, got an empty row"
        )
    if usecols is not None:
        full = np.full((data.shape[0], len(header)), np.nan)
        full[:, usecols] = data.reshape(-1, len(usecols))
        return header, full
    if data.size and data.shape[1] != len(header):
        raise OrientrackError(
            f"{name}: expected {len(header)} numbers per row (one per header column), got {data.shape[1]}"
        )
    return header, data.reshape(-1, len(header))


def _loadtxt(rows: Any, sep: str | None, usecols: list[int] | None) -> np.ndarray:
    """np.loadtxt of the data rows (float64, 2-D), quiet about a header without rows (the caller's check says it)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return np.loadtxt(rows, delimiter=sep, ndmin=2, dtype=np.float64, usecols=usecols)


def _blank_as_nan(line: str, sep: str) -> str:
    """A data line with its empty cells written ``nan`` (as it is when it has none)."""
    body = line.rstrip("\r\n")
    if not body or (sep * 2 not in body and not body.startswith(sep) and not body.endswith(sep)):
        return line
    return sep.join(c if c.strip() else "nan" for c in body.split(sep)) + "\n"


def _separator(header_line: str) -> str | None:
    """The header's separator: ",", ";" or a tab, in that order of preference; None for blanks."""
    for sep in (",", ";", "\t"):
        if sep in header_line:
            return sep
    return None


def format_csv(header: str, row_format: str, data: NDArray[np.float64]) -> str:
    """The text of a CSV table: the header line, then one line per row of ``data`` in ``row_format``.

    The text np.savetxt writes with that format, byte for byte, at twice its speed: one % over a block of rows
    instead of one per row.

    Args:
        header: the header line, without its newline.
        row_format: a %-format of one row, e.g. "%.6f,%.9f" (no newline).
        data: (N, K) rows, K the number of fields in row_format.
    Returns:
        The text.
    """
    row = row_format + "\n"
    parts = [header + "\n"]
    for i in range(0, len(data), _ROWS_PER_BLOCK):
        block = data[i : i + _ROWS_PER_BLOCK]
        parts.append((row * len(block)) % tuple(block.ravel().tolist()))
    return "".join(parts)
