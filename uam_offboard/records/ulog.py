"""A small streaming writer of PX4's ULog format (``.ulg``), written from the PX4 "ULog File
Format" specification and checked against pyulog (tests/unit/test_records_ulog.py).

File layout (all little-endian)::

    header      16 B  magic 'ULog' 01 12 35, version 1, uint64 start timestamp [us]
    definitions       'B' flag bits (first message), 'I'/'M' info, 'P' parameters,
                      'F' formats of every topic
    data              'A' add_logged (one per topic), then 'D' data, 'L'/'C' logged text,
                      'P' changed parameters, 'I' info, 'S' sync, 'O' dropout

Every message is ``uint16 msg_size, uint8 msg_type`` followed by ``msg_size`` bytes.

Rules this writer follows and why:

* The format section must come before any data (pyulog reads 'F' only in the definitions
  section). Topics are therefore declared with :meth:`UlogWriter.add_topic` first; the first
  data-section call (``write``, ``log``, ``sync``, ``dropout`` or ``start_data``) writes all
  'F' and 'A' messages, after which ``add_topic`` raises ``RuntimeError``.
* Every format begins with ``uint64_t timestamp`` [us]; the writer adds it, so fields are
  given without it.
* Fields are packed without alignment, exactly in the order given: no ``_padding`` fields
  are needed (they exist in PX4 logs only because PX4 dumps its C structs).
* Info and parameters written after the data has started go into the data section (pyulog
  reports parameters there as changed parameters).

Bytes are buffered in memory and handed to the target only on :meth:`flush` (or when the
buffer passes ``auto_flush_bytes``), so the caller decides when I/O happens.
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

__all__ = ["UlogWriter", "TopicHandle", "LOG_LEVELS", "ULOG_MAGIC", "SYNC_MAGIC"]

ULOG_MAGIC = b"\x55\x4c\x6f\x67\x01\x12\x35"
ULOG_VERSION = 1
SYNC_MAGIC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"

# ULog scalar type -> (struct code, size in bytes)
_TYPES: dict[str, tuple[str, int]] = {
    "int8_t": ("b", 1), "uint8_t": ("B", 1),
    "int16_t": ("h", 2), "uint16_t": ("H", 2),
    "int32_t": ("i", 4), "uint32_t": ("I", 4),
    "int64_t": ("q", 8), "uint64_t": ("Q", 8),
    "float": ("f", 4), "double": ("d", 8),
    "bool": ("?", 1), "char": ("c", 1),
}

# syslog levels as the spec defines them: the byte is the ASCII digit '0'..'7'
LOG_LEVELS: dict[str, int] = {
    "emergency": 0, "alert": 1, "critical": 2, "error": 3,
    "warning": 4, "notice": 5, "info": 6, "debug": 7,
}

_MSG_MAX = 0xFFFF  # msg_size is a uint16
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_KEY_RE = re.compile(r"^[^\s:;\[\]]+$")
_TYPE_RE = re.compile(r"^([a-z0-9_]+)(?:\[([0-9]+)\])?$")
_HDR = struct.Struct("<HB")
_INT32 = (-(2**31), 2**31 - 1)


@dataclass(frozen=True, slots=True)
class TopicHandle:
    """What :meth:`UlogWriter.add_topic` returns; pass it to :meth:`UlogWriter.write`.

    ``n_values`` is how many values ``write`` expects (array fields flattened, a
    ``char[N]`` field counts as one ``bytes`` value), ``payload_size`` the bytes per sample
    including the timestamp.
    """

    name: str
    msg_id: int
    multi_id: int
    fields: tuple[tuple[str, str], ...]
    n_values: int
    payload_size: int
    _struct: struct.Struct


def _parse_type(type_str: str) -> tuple[str, int]:
    m = _TYPE_RE.match(type_str)
    if not m or m.group(1) not in _TYPES:
        raise ValueError(f"ULog field type {type_str!r}: expected one of {sorted(_TYPES)} "
                         "optionally with an array length, e.g. 'float[4]'")
    n = int(m.group(2)) if m.group(2) is not None else 0
    if m.group(2) is not None and n < 1:
        raise ValueError(f"ULog field type {type_str!r}: array length must be >= 1")
    return m.group(1), n


def _level_byte(level: int | str) -> int:
    if isinstance(level, str):
        try:
            level = LOG_LEVELS[level.lower()]
        except KeyError:
            raise ValueError(f"log level {level!r}: expected one of {list(LOG_LEVELS)} "
                             "or 0..7") from None
    if not 0 <= int(level) <= 7:
        raise ValueError(f"log level {level!r}: expected 0..7")
    return ord("0") + int(level)


class UlogWriter:
    """Streaming ULog writer.

    Parameters
    ----------
    target : path or binary file object
        A path is created exclusively (an existing file is never overwritten,
        ``FileExistsError``) and closed by :meth:`close`; a file object (anything with
        ``write``; ``flush``/``fileno`` used when present) is left open.
    start_time_us : int
        Header timestamp [us], on the same clock as the data timestamps.
    auto_flush_bytes : int
        Hand the buffer to the target once it holds this many bytes even without
        :meth:`flush` (bounds memory).

    Usage::

        with UlogWriter("f.ulg", start_time_us=t0) as w:
            w.info("sys_name", "uam-offboard")
            att = w.add_topic("vehicle_attitude", [("float[4]", "q")])
            w.write(att, t0 + 4000, (1.0, 0.0, 0.0, 0.0))
            w.log("info", "takeoff", t0 + 4000)
    """

    def __init__(self, target: str | os.PathLike | BinaryIO, start_time_us: int = 0, *,
                 auto_flush_bytes: int = 1 << 20):
        if isinstance(target, (str, os.PathLike)):
            self._out = open(Path(target), "xb", buffering=0)  # closed by close()
            self._owns = True
        else:
            self._out = target
            self._owns = False
        self._auto = int(auto_flush_bytes)
        self._buf = bytearray()
        self._topics: list[TopicHandle] = []
        self._formats: dict[str, str] = {}
        self._data_started = False
        self._closed = False
        self.bytes_written = 0
        self._buf += ULOG_MAGIC + bytes([ULOG_VERSION]) + struct.pack("<Q", int(start_time_us))
        # 'B' flag bits: compat[8], incompat[8], appended_offsets[3] - all zero: nothing is
        # appended and no incompatible feature is used.
        self._msg(b"B", bytes(40))

    # ------------------------------------------------------------------ definitions
    def info(self, key: str, value: str | bytes | bool | int | float) -> None:
        """Write an info message ('I'); strings too long for one message go as a sequence of
        'M' (multi info) parts that readers join. Types: str -> char[n], bool -> bool,
        int -> int32_t (int64_t beyond), float -> double."""
        self._check_key(key)
        if isinstance(value, str):
            value = value.encode("utf-8")
        if isinstance(value, (bytes, bytearray)):
            limit = _MSG_MAX - 64 - len(key)
            if len(value) <= limit:
                self._msg(b"I", self._typed_key(f"char[{len(value)}]", key) + bytes(value))
            else:
                self._info_multiple(key, bytes(value), limit)
            return
        self._msg(b"I", self._typed_value(key, value, float_type="double", int64=True))

    def param(self, name: str, value: int | float) -> None:
        """Write a parameter ('P'): int -> int32_t, float -> float (PX4's two parameter
        types). After the data has started it is a parameter change at the last timestamp."""
        self._check_key(name)
        if isinstance(value, bool):
            value = int(value)
        if not isinstance(value, (int, float)):
            raise TypeError(f"parameter {name!r}: expected int or float, got "
                            f"{type(value).__name__}")
        self._msg(b"P", self._typed_value(name, value, float_type="float", int64=False))

    def add_topic(self, name: str, fields: Sequence[tuple[str, str]], *,
                  multi_id: int = 0) -> TopicHandle:
        """Declare a topic. ``fields`` are ``(type, name)`` pairs spelled as in the ULog
        format text, e.g. ``[("float", "x"), ("float[4]", "q"), ("uint8_t", "valid")]``;
        the ``uint64_t timestamp`` first field is added here. Must be called before the data
        section starts (see the module doc)."""
        if self._data_started:
            raise RuntimeError(f"add_topic({name!r}): the data section has started; declare "
                               "every topic before the first write/log")
        if not _NAME_RE.match(name):
            raise ValueError(f"topic name {name!r}: expected letters, digits and '_'")
        if any(t.name == name and t.multi_id == multi_id for t in self._topics):
            raise ValueError(f"topic {name!r} (multi_id {multi_id}) is already declared")
        if not 0 <= multi_id <= 255:
            raise ValueError(f"multi_id {multi_id}: expected 0..255")
        codes = ["Q"]
        n_values = 0
        seen = {"timestamp"}
        for type_str, fname in fields:
            if not _NAME_RE.match(fname):
                raise ValueError(f"{name}: field name {fname!r}: expected letters, digits, "
                                 "'_' (give arrays in the type, e.g. ('float[4]', 'q'))")
            if fname in seen:
                raise ValueError(f"{name}: duplicate or reserved field name {fname!r}")
            seen.add(fname)
            base, n = _parse_type(type_str)
            code = _TYPES[base][0]
            if base == "char" and n:
                codes.append(f"{n}s")
                n_values += 1
            else:
                codes.append(code * max(n, 1))
                n_values += max(n, 1)
        st = struct.Struct("<HBH" + "".join(codes))
        payload = st.size - 3  # msg_id + timestamp + fields
        if payload > _MSG_MAX:
            raise ValueError(f"topic {name!r}: {payload} bytes per sample exceeds a ULog message")
        handle = TopicHandle(name, len(self._topics), multi_id,
                             tuple((t, f) for t, f in fields), n_values, payload - 2, st)
        if handle.msg_id > 0xFFFF:
            raise ValueError("too many topics for ULog's uint16 msg_id")
        fmt = f"{name}:uint64_t timestamp;" + "".join(f"{t} {f};" for t, f in fields)
        known = self._formats.setdefault(name, fmt)
        if known != fmt:
            raise ValueError(f"topic {name!r}: another instance was declared with other fields")
        self._topics.append(handle)
        return handle

    def start_data(self) -> None:
        """End the definitions section: write every 'F' and 'A' message. Called implicitly
        by the first data-section write."""
        if self._data_started:
            return
        self._data_started = True
        for fmt in self._formats.values():
            self._msg(b"F", fmt.encode("ascii"))
        for t in self._topics:
            self._msg(b"A", struct.pack("<BH", t.multi_id, t.msg_id) + t.name.encode("ascii"))

    # ------------------------------------------------------------------ data
    def write(self, topic: TopicHandle, timestamp_us: int, values: Sequence) -> None:
        """Append one sample ('D'). ``values`` are the fields after the timestamp, arrays
        flattened in order (``topic.n_values`` of them); ints for integer fields."""
        if not self._data_started:
            self.start_data()
        self._buf += topic._struct.pack(topic.payload_size + 2, 68, topic.msg_id,
                                        timestamp_us, *values)  # 68 = ord('D')
        if len(self._buf) >= self._auto:
            self.flush()

    def packed_struct(self, topics: Sequence[TopicHandle]) -> struct.Struct:
        """One struct for a sample of each of ``topics`` in a row: ``pack`` it with, per
        topic, ``(payload_size + 2, 68, msg_id, timestamp_us, *values)`` and give the bytes
        to :meth:`write_packed` - the same bytes as one :meth:`write` per topic."""
        return struct.Struct("<" + "".join(t._struct.format.lstrip("<") for t in topics))

    def write_packed(self, data: bytes) -> None:
        """Append data messages ('D') packed by a :meth:`packed_struct`."""
        if not self._data_started:
            self.start_data()
        self._buf += data
        if len(self._buf) >= self._auto:
            self.flush()

    def log(self, level: int | str, text: str, timestamp_us: int, *,
            tag: int | None = None) -> None:
        """Append a logged text ('L', or tagged 'C' when ``tag`` is given). ``level`` is a
        name from ``LOG_LEVELS`` or 0..7; over-long text is cut to fit one message."""
        if not self._data_started:
            self.start_data()
        raw = text.encode("utf-8")[: _MSG_MAX - 16]
        if tag is None:
            self._msg(b"L", struct.pack("<BQ", _level_byte(level), int(timestamp_us)) + raw)
        else:
            self._msg(b"C", struct.pack("<BHQ", _level_byte(level), int(tag),
                                        int(timestamp_us)) + raw)

    def sync(self) -> None:
        """Append a sync message ('S'): lets a reader re-synchronise after corruption."""
        if not self._data_started:
            self.start_data()
        self._msg(b"S", SYNC_MAGIC)

    def dropout(self, duration_ms: int) -> None:
        """Record that data was lost for ``duration_ms`` (uint16, clamped) ('O')."""
        if not self._data_started:
            self.start_data()
        self._msg(b"O", struct.pack("<H", min(max(int(duration_ms), 0), 0xFFFF)))

    # ------------------------------------------------------------------ I/O
    @property
    def buffered_bytes(self) -> int:
        return len(self._buf)

    def flush(self, fsync: bool = False) -> None:
        """Hand the buffered bytes to the target, flush it, and with ``fsync`` force them to
        the disk (``os.fsync`` on the target's file descriptor)."""
        if self._buf:
            chunk, self._buf = self._buf, bytearray()
            self._write_all(chunk)
            self.bytes_written += len(chunk)
        fl = getattr(self._out, "flush", None)
        if fl is not None:
            fl()
        if fsync:
            os.fsync(self._out.fileno())

    def close(self) -> None:
        """Flush (writing the definitions if no data came), and close an owned file."""
        if self._closed:
            return
        self.start_data()
        try:
            self.flush(fsync=self._owns)
        finally:
            self._closed = True
            if self._owns:
                self._out.close()

    def __enter__(self) -> UlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers
    def _write_all(self, chunk: bytes | bytearray) -> None:
        view = memoryview(chunk)
        while view:
            n = self._out.write(view)
            if n is None:  # a buffered/text-less file object that writes everything
                break
            view = view[n:]

    def _msg(self, msg_type: bytes, payload: bytes) -> None:
        if len(payload) > _MSG_MAX:
            raise ValueError(f"ULog '{msg_type.decode()}' message of {len(payload)} bytes "
                             f"exceeds {_MSG_MAX}")
        self._buf += _HDR.pack(len(payload), msg_type[0])
        self._buf += payload
        if self._data_started and len(self._buf) >= self._auto:
            self.flush()

    @staticmethod
    def _check_key(key: str) -> None:
        if not isinstance(key, str) or not _KEY_RE.match(key) or len(key) > 200:
            raise ValueError(f"ULog key {key!r}: expected 1..200 characters without spaces, "
                             "':', ';' or brackets")

    @staticmethod
    def _typed_key(type_str: str, key: str) -> bytes:
        tk = f"{type_str} {key}".encode("ascii")
        return bytes([len(tk)]) + tk

    def _typed_value(self, key: str, value, *, float_type: str, int64: bool) -> bytes:
        if isinstance(value, bool):
            return self._typed_key("bool", key) + struct.pack("<?", value)
        if isinstance(value, int):
            if _INT32[0] <= value <= _INT32[1]:
                return self._typed_key("int32_t", key) + struct.pack("<i", value)
            if int64 and -(2**63) <= value < 2**63:
                return self._typed_key("int64_t", key) + struct.pack("<q", value)
            raise ValueError(f"{key!r}: integer {value} does not fit "
                             f"{'int64_t' if int64 else 'int32_t'}")
        if isinstance(value, float):
            code = "d" if float_type == "double" else "f"
            return self._typed_key(float_type, key) + struct.pack("<" + code, value)
        raise TypeError(f"ULog value for {key!r}: expected str, bytes, bool, int or float, "
                        f"got {type(value).__name__}")

    def _info_multiple(self, key: str, value: bytes, limit: int) -> None:
        for i in range(0, len(value), limit):
            part = value[i:i + limit]
            continued = 1 if i else 0
            self._msg(b"M", bytes([continued]) + self._typed_key(f"char[{len(part)}]", key)
                      + part)
