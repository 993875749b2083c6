"""Numeric CSV logs written one row at a time, and their reader.

A log is one header row of column names (units in the names, ``t_s,pos_ned_x_m,...``) and one
line per row of plain numbers: floats in Python's shortest round-trip form (``repr``, so the
file is exact for float64), ``nan`` where a value is not set, integers as integers. No quoting
and no comment lines, so any CSV tool opens it.

Like :class:`~uam_offboard.records.ulog.UlogWriter`, the writer buffers in memory and hands
bytes to its target only on :meth:`CsvWriter.flush`. A file cut mid-line (a crash) still
reads: :func:`read_csv_log` drops the partial last line and reports it.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

__all__ = ["CsvWriter", "CsvTable", "read_csv_log"]

_COL_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")


class CsvWriter:
    """Incremental numeric CSV writer.

    Parameters
    ----------
    target : path or binary file object
        A path is created exclusively (never overwritten) and closed by :meth:`close`.
    columns : sequence of str
        Column names (letters, digits, ``_`` and ``.``; unique).
    auto_flush_bytes : int
        Hand the buffer to the target once it holds this many bytes.

    :meth:`write_row` takes exactly ``len(columns)`` numbers (Python floats or ints; values
    of integer columns should already be ``int``).
    """

    def __init__(self, target: str | os.PathLike | BinaryIO, columns: Sequence[str], *,
                 auto_flush_bytes: int = 1 << 20):
        columns = list(columns)
        if not columns:
            raise ValueError("CsvWriter: expected at least one column")
        for c in columns:
            if not isinstance(c, str) or not _COL_RE.match(c):
                raise ValueError(f"CSV column name {c!r}: expected letters, digits, '_', '.'")
        dup = {c for c in columns if columns.count(c) > 1}
        if dup:
            raise ValueError(f"CSV column names repeated: {sorted(dup)}")
        if isinstance(target, (str, os.PathLike)):
            self._out = open(Path(target), "xb", buffering=0)  # closed by close()
            self._owns = True
        else:
            self._out = target
            self._owns = False
        self.columns = tuple(columns)
        self._fmt = ",".join(["%r"] * len(columns)) + "\n"
        self._auto = int(auto_flush_bytes)
        self._buf = bytearray((",".join(columns) + "\n").encode("ascii"))
        self._closed = False
        self.rows = 0
        self.bytes_written = 0

    def write_row(self, values: Sequence[float | int]) -> None:
        """Append one row (``len(columns)`` values, in column order)."""
        if len(values) != len(self.columns):
            raise ValueError(f"CSV row has {len(values)} values, expected {len(self.columns)}")
        self._buf += (self._fmt % tuple(values)).encode("ascii")
        self.rows += 1
        if len(self._buf) >= self._auto:
            self.flush()

    @property
    def buffered_bytes(self) -> int:
        return len(self._buf)

    def flush(self, fsync: bool = False) -> None:
        """Hand the buffered bytes to the target (and ``os.fsync`` it with ``fsync``)."""
        if self._buf:
            chunk, self._buf = self._buf, bytearray()
            view = memoryview(chunk)
            while view:
                n = self._out.write(view)
                if n is None:
                    break
                view = view[n:]
            self.bytes_written += len(chunk)
        fl = getattr(self._out, "flush", None)
        if fl is not None:
            fl()
        if fsync:
            os.fsync(self._out.fileno())

    def close(self) -> None:
        if self._closed:
            return
        try:
            self.flush(fsync=self._owns)
        finally:
            self._closed = True
            if self._owns:
                self._out.close()

    def __enter__(self) -> CsvWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class CsvTable:
    """What :func:`read_csv_log` returns.

    ``data`` has shape (rows, len(columns)), float64. ``truncated`` is True when the file
    ended inside a line (that partial line is not in ``data``); ``bad_lines`` counts complete
    lines that did not parse (wrong field count or not numbers) and were skipped.
    """

    path: Path
    columns: tuple[str, ...]
    data: np.ndarray
    truncated: bool
    bad_lines: int

    def column(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"{self.path}: no column {name!r}") from None


def read_csv_log(path: str | os.PathLike) -> CsvTable:
    """Read a numeric CSV log written by :class:`CsvWriter` (or any header + numbers CSV).

    Raises ``ValueError`` naming the file when it has no complete header line.
    """
    path = Path(path)
    raw = path.read_bytes()
    end = raw.rfind(b"\n")
    truncated = end != len(raw) - 1
    if end < 0:
        raise ValueError(f"{path}: not a CSV log (no complete header line)")
    text = raw[: end + 1].decode("ascii", errors="replace")
    head, _, body = text.partition("\n")
    columns = tuple(c.strip() for c in head.split(","))
    if not columns or not all(_COL_RE.match(c) for c in columns):
        raise ValueError(f"{path}: first line is not a header of column names: {head[:80]!r}")
    n = len(columns)
    if not body:
        return CsvTable(path, columns, np.empty((0, n)), truncated, 0)
    lines = body.count("\n")
    # Fast path: every line is complete and numeric -> one C-level parse.
    if body.count(",") == lines * (n - 1):
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)  # older numpy warns, newer raises
            try:
                flat = np.fromstring(body.replace("\n", ","), sep=",")
            except (ValueError, DeprecationWarning):
                flat = None
        if flat is not None and flat.size == lines * n:
            return CsvTable(path, columns, flat.reshape(lines, n), truncated, 0)
    rows, bad = [], 0
    for line in body.splitlines():
        parts = line.split(",")
        if len(parts) != n:
            bad += 1
            continue
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            bad += 1
    data = np.array(rows, dtype=float).reshape(len(rows), n)
    return CsvTable(path, columns, data, truncated, bad)
