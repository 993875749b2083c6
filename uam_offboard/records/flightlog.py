"""The flight log the flying app writes every control tick: one fixed schema, written as CSV
and/or ULog, crash-safe.

The schema (``FLIGHT_SCHEMA``, ``TRUTH_SCHEMA``) and the ULog topic table (``ULOG_TOPICS``) in
this module are the one place where the names live: the app fills records by these names,
the simulator writes its truth with them, and :mod:`uam_offboard.records.reader` returns them.

Frames: the vehicle state, reference and setpoint are in MAVLink's frames (world NED, body
FRD) as sent to / received from PX4; the controller internals (sliding variables, RBF
estimates, tau_p) and the sim truth are in the paper's z-up frames (world NWU), as the
controller library computes them. The names say which.

Cost and crash safety: :meth:`FlightLog.record` copies the row's numbers into two
preallocated blocks, one for the CSV and one for the ULog, and nothing else; every
``flush_interval_s`` of record time (default 0.5 s) the kept rows and the buffers are handed
to one background thread that formats the CSV rows (``repr`` of ~70 floats is ~30 us a row)
and packs the rows' ULog messages (one struct per row; in file order with the logged texts,
truth samples and sync marks between them), the GIL released between rows, off the control
loop; it writes everything and ``os.fsync``-s the files, so the control loop never waits on
the disk and a ``kill -9`` (or a power loss) loses at most about one interval.
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import io
import json
import math
import operator
import os
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from uam_offboard import __version__
from uam_offboard.flight.vocabulary import Flag, Phase
from uam_offboard.records.csvlog import CsvWriter
from uam_offboard.records.floatfmt import format_rows, format_rows_py
from uam_offboard.records.ulog import LOG_LEVELS, UlogWriter

__all__ = [
    "Phase", "Flag", "Group", "Schema", "FLIGHT_SCHEMA", "TRUTH_SCHEMA", "UlogTopic",
    "ULOG_TOPICS", "FlightRecord", "TruthRecord", "FlightLog", "LOG_VERSION",
    "flight_log_paths", "NAV_STATE", "nav_state_of", "flight_setup_meta",
    "IO_QUEUE_MAX_BYTES",
]

LOG_VERSION = 3  # 2: pos_age_ms; 3: nav_state, arming_state, PX4 vehicle_status / local pos.

# PX4 vehicle_status.nav_state (msg/VehicleStatus.msg NAVIGATION_STATE_*) of MAVSDK's
# Telemetry.FlightMode names; 255: not a PX4 navigation state (UNKNOWN, READY, RATTITUDE).
NAV_STATE: dict[str, int] = {
    "MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "MISSION": 3, "HOLD": 4, "RETURN_TO_LAUNCH": 5,
    "ACRO": 10, "OFFBOARD": 14, "STABILIZED": 15, "TAKEOFF": 17, "LAND": 18,
    "FOLLOW_ME": 19,
}
NAV_STATE_UNKNOWN = 255
# PX4 vehicle_status.arming_state (ARMING_STATE_DISARMED = 1, ARMING_STATE_ARMED = 2)
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2

IO_QUEUE_MAX_BYTES = 32 << 20   # bound of the bytes waiting for the disk thread (see FlightLog)


def nav_state_of(flight_mode: str) -> int:
    """PX4's ``vehicle_status.nav_state`` for a MAVSDK flight mode name (255 if none)."""
    return NAV_STATE.get(flight_mode, NAV_STATE_UNKNOWN)


# Phase and Flag live with the flight (uam_offboard.flight.vocabulary); the log stores
# their codes and names and re-exports them.


# ---------------------------------------------------------------------------- schema
@dataclass(frozen=True)
class Group:
    """A named value of a record: a scalar (one column) or a vector (several columns).

    ``key`` is the name used on a record and by the reader (``pos_ned_m``); ``columns`` the
    CSV column names (``pos_ned_x_m``, ...); ``integer`` marks integer-valued columns.
    """

    key: str
    columns: tuple[str, ...]
    doc: str
    integer: bool = False
    since: int = 1          # the uam_log_version that added it (older logs read it as default)

    @property
    def size(self) -> int:
        return len(self.columns)

    @property
    def scalar(self) -> bool:
        """One column named like the group (``thrust_n``), read as a float."""
        return len(self.columns) == 1 and self.columns[0] == self.key


def _vec(base: str, unit: str, comps: str | Sequence[str], doc: str) -> Group:
    key = f"{base}_{unit}" if unit else base
    cols = tuple(f"{base}_{c}_{unit}" if unit else f"{base}_{c}" for c in comps)
    return Group(key, cols, doc)


def _one(key: str, doc: str, integer: bool = False, since: int = 1) -> Group:
    return Group(key, (key,), doc, integer, since)


class Schema:
    """An ordered list of groups = the column layout of a record's flat float64 array."""

    def __init__(self, name: str, groups: Sequence[Group]):
        self.name = name
        self.groups: tuple[Group, ...] = tuple(groups)
        self.columns: tuple[str, ...] = tuple(c for g in self.groups for c in g.columns)
        if len(set(self.columns)) != len(self.columns):
            raise ValueError(f"schema {name}: repeated column names")
        self.index: dict[str, int] = {c: i for i, c in enumerate(self.columns)}
        self.slices: dict[str, slice] = {}
        i = 0
        for g in self.groups:
            self.slices[g.key] = slice(i, i + g.size)
            i += g.size
        if len(self.slices) != len(self.groups):
            raise ValueError(f"schema {name}: repeated group keys")
        self.group: dict[str, Group] = {g.key: g for g in self.groups}
        self.int_index: tuple[int, ...] = tuple(
            self.index[c] for g in self.groups if g.integer for c in g.columns)
        self.defaults = np.full(len(self.columns), np.nan)
        self.defaults[list(self.int_index)] = 0.0  # NaN means "not set"; integers start at 0

    def __len__(self) -> int:
        return len(self.columns)


_XYZ = ("x", "y", "z")
_RPY = ("roll", "pitch", "yaw")
_WXYZ = ("w", "x", "y", "z")
_ARM = ("q1", "q2")

FLIGHT_SCHEMA = Schema("flight", [
    # time
    _one("t_s", "mission time [s] (the app's clock, 0 at the start of the flight)"),
    _one("timestamp_us", "monotonic time [us] of the tick; ULog timestamps", integer=True),
    # estimated state (NED / FRD, as PX4 reports it)
    _vec("pos_ned", "m", _XYZ, "position, world NED"),
    _vec("vel_ned", "m_s", _XYZ, "velocity, world NED"),
    _vec("acc_ned", "m_s2", _XYZ, "acceleration, world NED (NaN when not measured)"),
    _vec("q_ned", "", _WXYZ, "attitude quaternion NED <- FRD, scalar first"),
    _vec("euler_ned", "rad", _RPY, "roll, pitch, yaw (ZYX) of q_ned"),
    _vec("omega_frd", "rad_s", _XYZ, "body rates, FRD"),
    _vec("arm", "rad", _ARM, "arm joint angles"),
    _vec("arm_rate", "rad_s", _ARM, "arm joint rates"),
    # reference r(t) (NED)
    _vec("ref_pos_ned", "m", _XYZ, "desired position"),
    _vec("ref_vel_ned", "m_s", _XYZ, "desired velocity"),
    _vec("ref_acc_ned", "m_s2", _XYZ, "desired acceleration (feed-forward, Eq. 18)"),
    _one("ref_yaw_ned_rad", "desired yaw, NED"),
    _vec("ref_arm", "rad", _ARM, "desired arm joint angles"),
    # setpoint sent to PX4
    _vec("q_d_ned", "", _WXYZ, "desired attitude quaternion NED <- FRD (Eqs. 20-22)"),
    _vec("euler_d_ned", "rad", _RPY, "desired roll, pitch, yaw (ZYX) of q_d_ned"),
    _one("thrust_norm", "normalised collective thrust sent, 0..1"),
    _one("thrust_n", "collective thrust [N] (the norm of tau_p) before normalisation"),
    _vec("tau_p_zup", "n", _XYZ, "position control force tau_p (Eq. 19), world z-up"),
    # controller internals (z-up)
    _vec("s_pos_zup", "m_s", _XYZ, "position sliding variable s (Eq. 17)"),
    _vec("s_att_zup", "rad_s", _RPY, "attitude sliding variable s (Eqs. 17, 24)"),
    _vec("f_hat_pos_zup", "m_s2", _XYZ, "RBF estimate F_hat_p of the lumped disturbance "
         "(Eqs. 28-30), acceleration"),
    _vec("f_hat_att_zup", "rad_s2", _RPY, "RBF estimate F_hat_Phi (Eq. 38), angular "
         "acceleration"),
    _one("ctrl_valid", "1 when the controller output was valid (and sent), else 0",
         integer=True),
    # loop timing
    _one("lateness_ms", "tick start minus its deadline [ms]"),
    _one("compute_ms", "time spent computing the tick [ms]"),
    _one("period_ms", "time since the previous tick [ms]"),
    _one("pos_age_ms", "age of the position/velocity sample when the law ran [ms]; the app "
         "predicted the position forward by min(age, 50 ms), so replay can do the same"),
    _one("overruns", "ticks that missed their deadline so far", integer=True),
    # mission
    _one("phase", "mission phase code (Phase)", integer=True),
    _one("flags", "status bits (Flag)", integer=True),
    # the vehicle's own state, PX4's codes (vehicle_status)
    _one("nav_state", "PX4 vehicle_status.nav_state of the mode the vehicle reported (14 "
         "OFFBOARD, 4 AUTO_LOITER, 18 AUTO_LAND, ...; 255 unknown)", integer=True, since=3),
    _one("arming_state", "PX4 vehicle_status.arming_state (1 disarmed, 2 armed; 0 not set)",
         integer=True, since=3),
])

TRUTH_SCHEMA = Schema("truth", [
    _one("t_s", "mission time [s]"),
    _one("timestamp_us", "monotonic time [us]", integer=True),
    _vec("dist_p_zup", "n", _XYZ, "injected external force on p, tau_p-ext (Eq. 39)"),
    _vec("dist_phi_zup", "nm", _RPY, "injected external torque on Phi, tau_Phi-ext (Eq. 40)"),
    _vec("arm_p_zup", "n", _XYZ, "reaction of the arm on p"),
    _vec("arm_phi_zup", "nm", _RPY, "reaction of the arm on Phi"),
])


# ---------------------------------------------------------------------------- ULog table
@dataclass(frozen=True)
class UlogTopic:
    """One ULog topic filled from a record. ``fields`` are ``(ulog_type, field, source)``:

    * ``("float", ("x", "y", "z"), "pos_ned_m")`` - one scalar field per column of a group;
    * ``("float[4]", "q", "q_ned")`` - an array field holding a whole group;
    * ``("float", "yaw", "ref_yaw_ned_rad")`` - one column;
    * a source tuple per element: a column, ``"-column"`` (negated), an integer or float
      literal (``"0"``, ``"1"``, ``"nan"``: a constant), ``"?column"`` (1 when the column is
      finite, else 0: PX4's ``*_valid`` flags) or ``"@sample_us"`` (``timestamp_us`` minus
      ``pos_age_ms``: when the position sample was taken).

    Only column and negated-column sources are read back (:mod:`.reader`).
    """

    name: str
    schema: str
    fields: tuple

    def expand(self, schema: Schema) -> tuple[list[tuple[str, str]], list[str]]:
        """ULog ``(type, name)`` fields and one source per value."""
        ulog_fields: list[tuple[str, str]] = []
        sources: list[str] = []
        for type_str, fname, src in self.fields:
            if isinstance(fname, tuple):
                cols = schema.group[src].columns
                if len(cols) != len(fname):
                    raise ValueError(f"{self.name}: {fname} vs group {src}")
                ulog_fields += [(type_str, f) for f in fname]
                sources += list(cols)
                continue
            n = int(type_str[type_str.index("[") + 1:-1]) if "[" in type_str else 1
            if isinstance(src, tuple):
                elems = list(src)
            elif src in schema.group:
                elems = list(schema.group[src].columns)
            else:
                elems = [src]
            if len(elems) != n:
                raise ValueError(f"{self.name}.{fname}: {n} values but {len(elems)} sources")
            for e in elems:
                if _constant(e) is None and e not in _DERIVED and \
                        e.lstrip("-?") not in schema.index:
                    raise ValueError(f"{self.name}.{fname}: unknown column {e!r}")
            ulog_fields.append((type_str, fname))
            sources += elems
        return ulog_fields, sources


def _constant(src: str) -> int | float | None:
    """The value of a literal source (``"0"``, ``"1"``, ``"nan"``), else None."""
    try:
        return int(src)
    except ValueError:
        pass
    try:
        return float(src) if src.lower() in ("nan", "inf", "-inf") or \
            src.replace(".", "", 1).lstrip("-").isdigit() else None
    except ValueError:
        return None


_DERIVED = ("@sample_us",)

# Written in this order every tick; uam_loop last, so that a sample of uam_loop implies the
# whole tick reached the file. The PX4-named topics carry every field of PX4's message
# (msg/VehicleLocalPosition.msg of PX4 v1.15/v1.16) under PX4's names, types and order, with
# what the app does not know as PX4 writes it when unknown (NaN, 0, false).
ULOG_TOPICS: tuple[UlogTopic, ...] = (
    UlogTopic("vehicle_local_position", "flight", (
        ("uint64_t", "timestamp_sample", "@sample_us"),
        ("bool", "xy_valid", "?pos_ned_x_m"),
        ("bool", "z_valid", "?pos_ned_z_m"),
        ("bool", "v_xy_valid", "?vel_ned_x_m_s"),
        ("bool", "v_z_valid", "?vel_ned_z_m_s"),
        ("float", _XYZ, "pos_ned_m"),
        ("float[2]", "delta_xy", ("0", "0")),
        ("uint8_t", "xy_reset_counter", "0"),
        ("float", "delta_z", "0"),
        ("uint8_t", "z_reset_counter", "0"),
        ("float", ("vx", "vy", "vz"), "vel_ned_m_s"),
        ("float", "z_deriv", "vel_ned_z_m_s"),
        ("float[2]", "delta_vxy", ("0", "0")),
        ("uint8_t", "vxy_reset_counter", "0"),
        ("float", "delta_vz", "0"),
        ("uint8_t", "vz_reset_counter", "0"),
        ("float", ("ax", "ay", "az"), "acc_ned_m_s2"),
        ("float", "heading", "euler_ned_yaw_rad"),
        ("float", "heading_var", "nan"),
        ("float", "unaided_heading", "nan"),
        ("float", "delta_heading", "0"),
        ("uint8_t", "heading_reset_counter", "0"),
        ("bool", "heading_good_for_control", "?euler_ned_yaw_rad"),
        ("float", "tilt_var", "nan"),
        ("bool", "xy_global", "0"),
        ("bool", "z_global", "0"),
        ("uint64_t", "ref_timestamp", "0"),
        ("double", "ref_lat", "nan"),
        ("double", "ref_lon", "nan"),
        ("float", "ref_alt", "nan"),
        ("float", "dist_bottom", "nan"),
        ("float", "dist_bottom_var", "nan"),
        ("bool", "dist_bottom_valid", "0"),
        ("uint8_t", "dist_bottom_sensor_bitfield", "0"),
        ("float", "eph", "nan"),
        ("float", "epv", "nan"),
        ("float", "evh", "nan"),
        ("float", "evv", "nan"),
        ("bool", "dead_reckoning", "0"),
        ("float", "vxy_max", "0"),
        ("float", "vz_max", "0"),
        ("float", "hagl_min", "0"),
        ("float", "hagl_max", "0"),
    )),
    # PX4 msg/VehicleStatus.msg: the fields a log viewer reads (Flight Review: nav_state for
    # the mode colours, is_vtol, vehicle_type), PX4's names, types, order and codes.
    UlogTopic("vehicle_status", "flight", (
        ("uint8_t", "arming_state", "arming_state"),
        ("uint8_t", "nav_state_user_intention", "nav_state"),
        ("uint8_t", "nav_state", "nav_state"),
        ("uint8_t", "vehicle_type", "1"),        # VEHICLE_TYPE_ROTARY_WING
        ("bool", "is_vtol", "0"),
        ("bool", "is_vtol_tailsitter", "0"),
        ("bool", "in_transition_mode", "0"),
        ("bool", "in_transition_to_fw", "0"),
        ("uint8_t", "system_type", "2"),         # MAV_TYPE_QUADROTOR
    )),
    UlogTopic("vehicle_attitude", "flight", (("float[4]", "q", "q_ned"),)),
    UlogTopic("vehicle_angular_velocity", "flight", (("float[3]", "xyz", "omega_frd_rad_s"),)),
    UlogTopic("vehicle_local_position_setpoint", "flight", (
        ("float", _XYZ, "ref_pos_ned_m"),
        ("float", ("vx", "vy", "vz"), "ref_vel_ned_m_s"),
        ("float[3]", "acceleration", "ref_acc_ned_m_s2"),
        ("float", "yaw", "ref_yaw_ned_rad"),
    )),
    # PX4: thrust_body is normalised thrust in FRD; a multicopter pushes along -z_FRD.
    UlogTopic("vehicle_attitude_setpoint", "flight", (
        ("float[4]", "q_d", "q_d_ned"),
        ("float[3]", "thrust_body", ("0", "0", "-thrust_norm")),
        ("float", ("roll_body", "pitch_body", "yaw_body"), "euler_d_ned_rad"),
    )),
    UlogTopic("uam_euler", "flight", (("float", _RPY, "euler_ned_rad"),)),
    UlogTopic("uam_controller", "flight", (
        ("float[3]", "s_pos", "s_pos_zup_m_s"),
        ("float[3]", "s_att", "s_att_zup_rad_s"),
        ("float[3]", "f_hat_pos", "f_hat_pos_zup_m_s2"),
        ("float[3]", "f_hat_att", "f_hat_att_zup_rad_s2"),
        ("float[3]", "tau_p", "tau_p_zup_n"),
        ("float", "thrust_n", "thrust_n"),
        ("bool", "valid", "ctrl_valid"),
    )),
    UlogTopic("uam_arm", "flight", (
        ("float[2]", "q", "arm_rad"),
        ("float[2]", "qd", "arm_rate_rad_s"),
        ("float[2]", "q_sp", "ref_arm_rad"),
    )),
    UlogTopic("uam_loop", "flight", (
        ("double", "t_s", "t_s"),
        ("float", "lateness_ms", "lateness_ms"),
        ("float", "compute_ms", "compute_ms"),
        ("float", "period_ms", "period_ms"),
        ("float", "pos_age_ms", "pos_age_ms"),
        ("uint32_t", "overruns", "overruns"),
        ("uint8_t", "phase", "phase"),
        ("uint32_t", "flags", "flags"),
    )),
    UlogTopic("uam_sim_truth", "truth", (
        ("double", "t_s", "t_s"),
        ("float[3]", "dist_p", "dist_p_zup_n"),
        ("float[3]", "dist_phi", "dist_phi_zup_nm"),
        ("float[3]", "arm_p", "arm_p_zup_n"),
        ("float[3]", "arm_phi", "arm_phi_zup_nm"),
    )),
)

SCHEMAS = {"flight": FLIGHT_SCHEMA, "truth": TRUTH_SCHEMA}


# ---------------------------------------------------------------------------- records
class _Record:
    """Base of FlightRecord / TruthRecord: a flat float64 array ``values`` in schema column
    order, with one attribute per group (vector groups read as views into ``values`` and
    assign by copy; scalars read and assign floats)."""

    __slots__ = ("values",)
    schema: ClassVar[Schema]

    def __init__(self, **values):
        self.values = self.schema.defaults.copy()
        if values:
            self.update(values)

    def reset(self) -> None:
        """Back to defaults: NaN ("not set") for floats, 0 for integer columns."""
        self.values[:] = self.schema.defaults

    def update(self, mapping: Mapping[str, object]) -> None:
        """Set several groups by key (``{"pos_ned_m": p, "thrust_norm": 0.4}``)."""
        for key, v in mapping.items():
            sl = self.schema.slices.get(key)
            if sl is None:
                raise KeyError(f"{type(self).__name__}: unknown field {key!r}; known: "
                               f"{', '.join(self.schema.slices)}")
            self.values[sl] = v

    def as_dict(self) -> dict[str, float | np.ndarray]:
        out: dict[str, float | np.ndarray] = {}
        for g in self.schema.groups:
            sl = self.schema.slices[g.key]
            out[g.key] = float(self.values[sl.start]) if g.scalar else self.values[sl].copy()
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.as_dict()!r})"


def _record_class(name: str, schema: Schema, doc: str) -> type[_Record]:
    ns: dict[str, object] = {"__slots__": (), "schema": schema}
    lines = [doc, "", "Attributes (from the schema)::", ""]
    for g in schema.groups:
        sl = schema.slices[g.key]
        if g.scalar:
            i = sl.start

            def get(self, _i=i):
                return float(self.values[_i])

            def set_(self, v, _i=i):
                self.values[_i] = v
        else:
            def get(self, _sl=sl):
                return self.values[_sl]

            def set_(self, v, _sl=sl):
                self.values[_sl] = v
        ns[g.key] = property(get, set_, doc=g.doc)
        lines.append(f"    {g.key:<22} [{g.size}] {g.doc}")
    ns["__doc__"] = "\n".join(lines)
    return type(name, (_Record,), ns)


FlightRecord = _record_class(
    "FlightRecord", FLIGHT_SCHEMA,
    "One control tick, preallocated: the app fills it in place and passes it to "
    "FlightLog.record(). Values persist between ticks.")
TruthRecord = _record_class(
    "TruthRecord", TRUTH_SCHEMA,
    "What the simulator really applied, for FlightLog.truth().")


# ---------------------------------------------------------------------------- I/O thread
class _DiskThread(threading.Thread):
    """Writes the chunks it is handed and fsyncs the files, off the control loop.

    Bounded: at most ``max_bytes`` wait at any time; a chunk that would pass the bound is
    dropped and counted (the control loop never blocks on the disk). Chunks hold whole CSV
    lines / whole ULog messages, so a dropped chunk leaves a readable file with a gap.
    The first write error on a file stops writing to that file (a later chunk appended
    after a partial one would corrupt it) and is kept. Both set :attr:`fault`: one line, at
    once, which the flying app polls every tick."""

    def __init__(self, fsync: bool, *, max_bytes: int = IO_QUEUE_MAX_BYTES,
                 write: Callable[[int, memoryview], int] = os.write):
        super().__init__(name="uam-flightlog-io", daemon=True)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._fsync = fsync
        self._write = write
        self.max_bytes = int(max_bytes)
        self.error: OSError | None = None
        self.fault: str | None = None
        self.chunks_written = 0
        self.fsyncs = 0
        self.pending_bytes = 0          # submitted, not yet written (the bounded quantity)
        self.dropped_chunks = 0         # refused because the queue was full
        self.dropped_bytes = 0
        self.lost_chunks = 0            # not written: their file had failed
        self._names: dict[int, str] = {}
        self._dead: set[int] = set()
        self._lock = threading.Lock()

    def name_fd(self, fd: int, name: str) -> None:
        self._names[fd] = name

    def _set_fault(self, text: str) -> None:
        if self.fault is None:
            self.fault = " ".join(text.split())

    def submit(self, fd: int, chunk) -> bool:
        """Queue ``chunk`` for ``fd``; False (counted, :attr:`fault` set) when the queue
        holds ``max_bytes`` already or the file has failed. Never blocks."""
        n = len(chunk)
        with self._lock:
            if fd in self._dead:
                self.lost_chunks += 1
                return False
            if self.pending_bytes + n > self.max_bytes:
                self.dropped_chunks += 1
                self.dropped_bytes += n
                self._set_fault(f"log I/O queue full ({self.pending_bytes / 2**20:.1f} MiB "
                                f"waiting for the disk, bound {self.max_bytes / 2**20:.0f} "
                                f"MiB): data of {self._names.get(fd, fd)} dropped")
                return False
            self.pending_bytes += n
        self._q.put((fd, chunk))
        return True

    def stats(self) -> dict:
        return {"chunks_written": self.chunks_written, "fsyncs": self.fsyncs,
                "pending_bytes": self.pending_bytes, "dropped_chunks": self.dropped_chunks,
                "dropped_bytes": self.dropped_bytes, "lost_chunks": self.lost_chunks,
                "max_bytes": self.max_bytes, "fault": self.fault}

    def stop(self) -> None:
        self._q.put(None)
        self.join()

    def barrier(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything submitted so far is written (and fsynced)."""
        done = threading.Event()
        self._q.put(done)
        return done.wait(timeout_s)

    def _failed(self, fd: int, exc: OSError) -> None:
        self.error = self.error or exc
        with self._lock:
            self._dead.add(fd)
        self._set_fault(f"write error on {self._names.get(fd, fd)}: "
                        f"{exc.strerror or exc} (errno {exc.errno}); that file is "
                        "incomplete from here")

    def run(self) -> None:
        running = True
        while running:
            batch = [self._q.get()]
            while True:
                try:
                    batch.append(self._q.get_nowait())
                except queue.Empty:
                    break
            fds: list[int] = []
            barriers: list[threading.Event] = []
            for item in batch:
                if item is None:
                    running = False
                    continue
                if isinstance(item, threading.Event):
                    barriers.append(item)
                    continue
                fd, chunk = item
                try:
                    if fd in self._dead:
                        self.lost_chunks += 1
                        continue
                    view = memoryview(chunk.render() if type(chunk) in _DEFERRED else chunk)
                    while view:
                        view = view[self._write(fd, view):]
                    self.chunks_written += 1
                except OSError as exc:  # kept; FlightLog.fault says it at once
                    self._failed(fd, exc)
                finally:
                    with self._lock:
                        self.pending_bytes -= len(chunk)
                if fd not in fds and fd not in self._dead:
                    fds.append(fd)
            if self._fsync:
                for fd in fds:
                    try:
                        os.fsync(fd)
                        self.fsyncs += 1
                    except OSError as exc:
                        self._failed(fd, exc)
            for done in barriers:
                done.set()


class _RowChunk:
    """CSV rows handed to the disk thread unformatted: a float64 block (rows x columns; not
    a Python object per row, so nothing the cyclic GC must walk or promote), formatted by
    :meth:`render` just before writing, the integer columns as integers. ``len()`` is an
    estimate of the bytes, fixed at creation, so the disk thread's bound counts the chunk in
    and out by the same number.

    :meth:`render` formats the block in one compiled call without the GIL
    (:func:`~uam_offboard.records.floatfmt.format_rows`: ``repr``'s bytes, ~5x faster than
    ``%``), or with ``%`` row by row where an integer column is beyond int64 (Python's
    ``int`` has no bound) or not finite (``int()`` raises there, as it always did)."""

    __slots__ = ("block", "ints", "_n")

    def __init__(self, block: np.ndarray, ints: tuple[int, ...], est_row_bytes: int):
        self.block, self.ints = block, ints
        self._n = block.shape[0] * est_row_bytes

    def __len__(self) -> int:
        return self._n

    def render(self) -> bytes:
        ints = list(self.ints)
        is_int = np.zeros(self.block.shape[1], dtype=np.bool_)
        is_int[ints] = True
        fits = not ints or (np.abs(self.block[:, ints]) < 2.0 ** 63).all()   # (NaN: False)
        return (format_rows if fits else format_rows_py)(self.block, is_int)


class _DeferredCsv(CsvWriter):
    """A :class:`CsvWriter` whose rows the disk thread formats (:class:`_RowChunk`):
    :meth:`write_values` copies the row (float64, schema order; ``ints`` = the integer
    columns, already checked finite by the caller) into a preallocated block; ``flush``
    hands the header bytes, then a copy of the block's rows, to the target. The file is
    byte for byte what CsvWriter writes from the same rows."""

    def __init__(self, target, columns, ints: Sequence[int], capacity: int = 512):
        super().__init__(target, columns)
        self._block = np.empty((capacity, len(self.columns)))
        self._n = 0
        self._ints = tuple(ints)
        self._est = 20 * len(self.columns)

    def write_values(self, values: np.ndarray) -> None:
        self._block[self._n] = values
        self._n += 1
        self.rows += 1
        if self._n == self._block.shape[0]:
            self.flush()

    def write_row(self, values) -> None:
        if len(values) != len(self.columns):
            raise ValueError(f"CSV row has {len(values)} values, expected {len(self.columns)}")
        self.write_values(np.asarray(values, dtype=float))

    @property
    def buffered_bytes(self) -> int:
        return len(self._buf) + self._n * self._est

    def flush(self, fsync: bool = False) -> None:
        super().flush()
        if self._n:
            chunk = _RowChunk(self._block[:self._n].copy(), self._ints, self._est)
            self._n = 0
            self._out.write(chunk)
            self.bytes_written += len(chunk)


class _ThreadedFile:
    """File-like target for the writers: ``write`` hands the chunk to the disk thread."""

    def __init__(self, path: Path, disk: _DiskThread):
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._disk = disk
        disk.name_fd(self.fd, path.name)

    def write(self, chunk) -> int:
        self._disk.submit(self.fd, chunk)
        return len(chunk)

    def fileno(self) -> int:
        return self.fd


# ---------------------------------------------------------------------------- the log
def flight_log_paths(stem: str | os.PathLike) -> dict[str, Path]:
    """Files of a flight log with this stem (``path/flight`` -> ``path/flight.csv``...)."""
    stem = Path(stem)
    return {
        "csv": stem.with_name(stem.name + ".csv"),
        "events": stem.with_name(stem.name + ".events.csv"),
        "meta": stem.with_name(stem.name + ".meta.json"),
        "truth": stem.with_name(stem.name + ".truth.csv"),
        "ulog": stem.with_name(stem.name + ".ulg"),
    }


def _release_word(version: str) -> int:
    """PX4's ``ver_sw_release`` word 0xAABBCCTT (major, minor, patch, type 0xFF = release)
    of a ``major.minor.patch[...]`` version string (0 when it is not one)."""
    parts = []
    for p in version.split(".")[:3]:
        digits = "".join(ch for ch in p if ch.isdigit())
        parts.append(int(digits) if digits else 0)
    parts += [0] * (3 - len(parts))
    if not all(0 <= x <= 255 for x in parts):
        return 0
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 0xFF


def flight_setup_meta(controller_config, vehicle_params, safety, preflight=None) -> dict:
    """The log meta that makes a flight replayable without its mission file: the full
    ControllerConfig flown, the vehicle model, the mission's safety limits, and the
    pre-flight's record (the vehicle parameters read, the hover thrust used and why).
    Read back by :func:`uam_offboard.records.reader.flight_setup`."""
    def plain(x):
        return dataclasses.asdict(x) if dataclasses.is_dataclass(x) else dict(x)

    meta = {"controller_config": plain(controller_config),
            "vehicle_params": plain(vehicle_params),
            "mission_safety": plain(safety)}
    if preflight is not None:
        rec = preflight.record()
        meta["preflight"] = rec
        meta["hover_thrust_norm"] = rec["hover_thrust_norm"]
        meta["thr_mdl_fac"] = rec["thr_mdl_fac"]
    return meta


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (Path, enum.Enum)):
        return str(o) if isinstance(o, Path) else o.name
    raise TypeError(f"flight log meta: {type(o).__name__} {o!r} is not JSON-serialisable")


def _write_json(path: Path, obj: dict, *, exclusive: bool) -> None:
    text = json.dumps(obj, indent=1, default=_json_default) + "\n"
    tmp = path.with_name(path.name + ".tmp")
    with open(path if exclusive else tmp, "x" if exclusive else "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    if not exclusive:
        os.replace(tmp, path)


def _level_name(level: int | str) -> str:
    if isinstance(level, str):
        if level.lower() not in LOG_LEVELS:
            raise ValueError(f"event level {level!r}: expected one of {list(LOG_LEVELS)}")
        return level.lower()
    names = {v: k for k, v in LOG_LEVELS.items()}
    if level not in names:
        raise ValueError(f"event level {level!r}: expected 0..7 or a name")
    return names[level]


class _UlogRows:
    """ULog rows handed to the disk thread unpacked: a float64 block (rows x columns) that
    :meth:`render` packs with the flight topics' plan, as :meth:`FlightLog.record` packed
    them before (the same bytes), with the writer's bytes that came between them
    (``inserts``: (k, bytes) - after the block's first k rows; a truth sample, a text)
    spliced in where they came. The block is packed at once (:meth:`_Plan.pack_block`),
    or row by row where that steps aside."""

    __slots__ = ("plan", "block", "ints", "ts_idx", "inserts")

    def __init__(self, plan: _Plan, block: np.ndarray, ints: tuple[int, ...], ts_idx: int,
                 inserts: Sequence[tuple[int, object]] = ()):
        self.plan, self.block, self.ints, self.ts_idx = plan, block, ints, ts_idx
        self.inserts = inserts

    def render(self) -> bytes:
        data = self.plan.pack_block(self.block) if self.ints == self.plan.int_index else None
        if data is None:
            plan, ints, ts_idx, parts, yield_ = (self.plan, self.ints, self.ts_idx, [],
                                                 os.sched_yield)
            for vals in self.block.tolist():
                for i in ints:
                    vals[i] = int(vals[i])
                parts.append(plan.pack(vals[ts_idx], vals))
                yield_()    # releases the GIL: the control loop never waits behind a batch
            data = b"".join(parts)
        if not self.inserts:
            return data
        rb, prev, parts = self.plan.row_bytes, 0, []
        for k, chunk in self.inserts:
            parts += [data[prev * rb:k * rb], bytes(chunk)]
            prev = k
        parts.append(data[prev * rb:])
        return b"".join(parts)


class _UlogPieces:
    """One ULog hand-over to the disk thread: the writer's bytes and the blocks of unpacked
    rows between them, in file order. ``len()``: the bytes, the rows' at their packed size."""

    __slots__ = ("pieces", "_n")

    def __init__(self, pieces: list, n: int):
        self.pieces, self._n = pieces, n

    def __len__(self) -> int:
        return self._n

    def render(self) -> bytes:
        return b"".join(p.render() if type(p) is _UlogRows else bytes(p)
                        for p in self.pieces)


_DEFERRED = (_RowChunk, _UlogPieces)


class _DeferredUlog:
    """The ULog file's target (the ``UlogWriter`` writes its bytes here) and the flight
    rows' block: the writer's bytes and the blocks of rows are kept in order and handed to
    the disk thread together by :meth:`submit` (at the log's flush), so the rows are packed
    on the disk thread and the file holds what packing them at record time wrote. Bytes
    written while the block holds rows are kept with it, at their row (``_UlogRows``'s
    inserts): the block is not cut there, so a flush's rows are packed as one block (the
    sim's truth at 10 Hz would cut it every 25 rows)."""

    def __init__(self, target: _ThreadedFile, ncols: int, ints: Sequence[int], ts_idx: int,
                 capacity: int = 512):
        self._target = target
        self.plan: _Plan | None = None          # set once the topics are defined
        self._block = np.empty((capacity, ncols))
        self._n = 0
        self._ints = tuple(ints)
        self._ts_idx = ts_idx
        self._pieces: list = []
        self._inserts: list[tuple[int, object]] = []   # bytes kept with the block's rows
        self._bytes = 0

    # the UlogWriter's file
    def write(self, chunk) -> int:
        if self._n:                      # after the block's rows so far
            self._inserts.append((self._n, chunk))
        else:
            self._pieces.append(chunk)
        self._bytes += len(chunk)
        return len(chunk)

    def fileno(self) -> int:
        return self._target.fileno()

    # the rows
    def add_row(self, values: np.ndarray) -> None:
        self._block[self._n] = values
        self._n += 1
        if self._n == self._block.shape[0]:
            self.cut()

    def cut(self) -> None:
        """Close the current block of rows (whatever comes next follows it)."""
        if self._n:
            block = self._block[:self._n].copy()
            self._n = 0
            self._pieces.append(_UlogRows(self.plan, block, self._ints, self._ts_idx,
                                          self._inserts))
            self._inserts = []
            self._bytes += block.shape[0] * self.plan.row_bytes

    def submit(self) -> None:
        """Hand everything kept to the disk thread (one chunk)."""
        self.cut()
        if self._pieces:
            chunk = _UlogPieces(self._pieces, self._bytes)
            self._pieces, self._bytes = [], 0
            self._target.write(chunk)


class _Plan:
    """Precomputed ULog packing of a schema: (topic handle, getter) per topic. The values
    that are not columns are appended to the row after its columns, in this order:
    constants, negated columns, finiteness flags, derived values (see :class:`UlogTopic`)."""

    def __init__(self, w: UlogWriter, schema: Schema, topics: Sequence[UlogTopic]):
        n = len(schema)
        self.consts: list[int | float] = []
        self.negated: list[int] = []
        self.finite: list[int] = []
        self.derived: list[str] = []
        self._ts = schema.index["timestamp_us"]
        self._age = schema.index.get("pos_age_ms")
        plan: list[tuple[UlogTopic, list, list[tuple[str, object]]]] = []
        for topic in topics:
            fields, sources = topic.expand(schema)
            refs = []
            for src in sources:
                c = _constant(src)
                if c is not None:
                    refs.append(("c", self._const_index(c)))
                elif src in _DERIVED:
                    if src not in self.derived:
                        self.derived.append(src)
                    refs.append(("d", self.derived.index(src)))
                elif src.startswith("-"):
                    col = schema.index[src[1:]]
                    if col not in self.negated:
                        self.negated.append(col)
                    refs.append(("n", self.negated.index(col)))
                elif src.startswith("?"):
                    col = schema.index[src[1:]]
                    if col not in self.finite:
                        self.finite.append(col)
                    refs.append(("f", self.finite.index(col)))
                else:
                    refs.append(("v", schema.index[src]))
            plan.append((topic, fields, refs))
        base = {"v": 0, "c": n, "n": n + len(self.consts),
                "f": n + len(self.consts) + len(self.negated),
                "d": n + len(self.consts) + len(self.negated) + len(self.finite)}
        self.items: list[tuple] = []
        handles, every = [], []
        # the extended row ends with the timestamp and each topic's message header, so one
        # struct packs the row's messages of every topic at once (UlogWriter.packed_struct)
        n_ext = base["d"] + len(self.derived)
        self.headers: list[int] = []
        for k, (topic, fields, refs) in enumerate(plan):
            handle = w.add_topic(topic.name, fields)
            idx = [base[kind] + i for kind, i in refs]
            if len(idx) == 1:
                def getter(v, _i=idx[0]):
                    return (v[_i],)
            else:
                getter = operator.itemgetter(*idx)
            self.items.append((handle, getter))
            handles.append(handle)
            self.headers += [handle.payload_size + 2, 68, handle.msg_id]   # 68 = ord('D')
            h = n_ext + 1 + 3 * k
            every += [h, h + 1, h + 2, n_ext] + idx
        self._packed = w.packed_struct(handles) if handles else None
        self._every = operator.itemgetter(*every) if handles else None
        self.row_bytes = self._packed.size if handles else 0    # one row's messages [B]
        self._n = n
        self._int_cols = frozenset(schema.int_index)
        self.int_index = tuple(schema.int_index)
        self._int_list = sorted(self._int_cols)
        self._vector = self._vector_plan(every) if handles else None

    # ---------------------------------------------------------------- a block at once
    _NP = {"f": "<f4", "d": "<f8", "?": "u1", "B": "u1", "b": "i1", "H": "<u2", "h": "<i2",
           "I": "<u4", "i": "<i4", "Q": "<u8", "q": "<i8"}

    def _vector_plan(self, every: list[int]):
        """What :meth:`pack_block` needs: the packed struct's fields grouped by type code,
        per group the extended-row columns that feed it and the bytes of a row it fills
        (the struct's ``<``: no padding). None when the format has a code it does not map,
        or an integer field is fed by a float value (``struct`` refuses that; the per-row
        path keeps refusing)."""
        codes = self._packed.format.lstrip("<")
        if len(codes) != len(every) or any(c not in self._NP for c in codes):
            return None
        is_int = [i in self._int_cols for i in range(self._n)]
        is_int += [isinstance(c, int) for c in self.consts]
        is_int += [i in self._int_cols for i in self.negated]
        is_int += [True] * (len(self.finite) + len(self.derived) + 1 + len(self.headers))
        if any(c not in "fd?" and not is_int[src] for c, src in zip(codes, every, strict=True)):
            return None
        offsets, off = [], 0
        for c in codes:
            offsets.append(off)
            off += np.dtype(self._NP[c]).itemsize
        assert off == self.row_bytes
        groups = []
        for c in sorted(set(codes)):
            js = [j for j, cj in enumerate(codes) if cj == c]
            dt = np.dtype(self._NP[c])
            lo, hi = ((np.iinfo(dt).min, np.iinfo(dt).max + 1.0) if c not in "fd?"
                      else (None, None))
            byte_idx = (np.array([offsets[j] for j in js])[:, None]
                        + np.arange(dt.itemsize)).ravel()
            groups.append((c, dt, np.array([every[j] for j in js]), byte_idx, lo, hi))
        return groups, len(is_int)

    def pack_block(self, block: np.ndarray) -> bytes | None:
        """The messages of every topic of each row of ``block`` (rows x the schema's
        columns, float64): the bytes :meth:`pack` gives row by row, built for the whole
        block by type group (~10 numpy operations a block, not ~100 Python steps a row).
        None when that is not sure to be the same bytes (an integer column not finite, an
        integer out of its field's range, a float beyond float32's): then the caller packs
        row by row, as before (and fails where that failed)."""
        if self._vector is None:
            return None
        groups, width = self._vector
        m, n = block.shape[0], self._n
        ext = np.empty((width, m))       # column by column (each one contiguous)
        ext[:n] = block.T
        ii = self._int_list
        if ii:
            if not np.isfinite(ext[ii]).all():
                return None
            ext[ii] = np.trunc(ext[ii])                     # int(x): exact below 2**53
        k = n
        for c in self.consts:
            ext[k] = float(c)
            k += 1
        for i in self.negated:    # -int(x) is an int: 0, never -0.0, in a float field
            ext[k] = (0.0 - ext[i]) if i in self._int_cols else -ext[i]
            k += 1
        for i in self.finite:
            ext[k] = np.isfinite(ext[i])
            k += 1
        ts = ext[self._ts]
        for _d in self.derived:   # "@sample_us" (see pack)
            if self._age is None:
                ext[k] = ts
            else:
                age = ext[self._age]
                with np.errstate(invalid="ignore"):
                    ok = np.isfinite(age) & (age >= 0.0)
                ext[k] = np.where(ok, np.trunc(ts - np.where(ok, age, 0.0) * 1e3), ts)
            k += 1
        ext[k] = ts
        ext[k + 1:] = np.asarray(self.headers, dtype=float)[:, None]
        out = np.empty((m, self.row_bytes), dtype=np.uint8)
        for c, dt, src, byte_idx, lo, hi in groups:
            g = ext[src]                            # (fields, rows)
            if c == "?":
                g = g != 0.0                        # bool(x): NaN is true, -0.0 false
            elif c == "f":
                with np.errstate(over="ignore"):
                    g32 = g.astype(dt)
                if np.isinf(g32).sum() != np.isinf(g).sum():
                    return None                     # struct: "float too large to pack"
                g = g32
            elif lo is not None and not ((g >= lo) & (g < hi)).all():
                return None
            out[:, byte_idx] = np.ascontiguousarray(g.T, dtype=dt).view(np.uint8).reshape(m, -1)
        return out.tobytes()

    def _const_index(self, c) -> int:
        for i, k in enumerate(self.consts):
            if type(k) is type(c) and (k == c or (k != k and c != c)):
                return i
        self.consts.append(c)
        return len(self.consts) - 1

    def write(self, w: UlogWriter, timestamp_us: int, vals: list) -> None:
        """Write every topic of one row (``vals``: the row as a list, extended in place)."""
        if self._packed is not None:
            w.write_packed(self.pack(timestamp_us, vals))

    def pack(self, timestamp_us: int, vals: list) -> bytes:
        """The messages of every topic of one row (``vals``: the row as a list, its integer
        columns as ints; extended in place); b"" without topics."""
        vals += self.consts
        for i in self.negated:
            vals.append(-vals[i])
        isfinite = math.isfinite
        for i in self.finite:
            vals.append(1 if isfinite(vals[i]) else 0)
        for _d in self.derived:   # "@sample_us": the only derived value
            age = vals[self._age] if self._age is not None else math.nan
            vals.append(int(timestamp_us - age * 1e3) if isfinite(age) and age >= 0.0
                        else int(timestamp_us))
        if self._packed is None:
            return b""
        vals.append(timestamp_us)
        vals += self.headers
        return self._packed.pack(*self._every(vals))


class FlightLog:
    """Per-tick flight log in CSV and/or ULog. Open with :meth:`open`; use as a context
    manager or call :meth:`close`.

    Files for stem ``S``: ``S.csv`` (one row per tick, columns = ``FLIGHT_SCHEMA.columns``),
    ``S.events.csv``, ``S.meta.json`` and, on the first :meth:`truth`, ``S.truth.csv``
    (CSV format); ``S.ulg`` (ULog format, topics = ``ULOG_TOPICS``). Existing files are never
    overwritten (``FileExistsError``).
    """

    def __init__(self, stem: Path, *, formats: Sequence[str], meta: Mapping, params: Mapping,
                 start_time_us: int, flush_interval_s: float, fsync: bool,
                 info: Mapping | None = None, io_queue_max_bytes: int = IO_QUEUE_MAX_BYTES,
                 io_write: Callable[[int, memoryview], int] = os.write):
        self.stem = stem
        every = flight_log_paths(stem)
        self.paths: dict[str, Path] = {}
        if "csv" in formats:
            self.paths.update({k: every[k] for k in ("csv", "events", "meta", "truth")})
        if "ulog" in formats:
            self.paths["ulog"] = every["ulog"]
        self.meta = dict(meta)
        self.params = dict(params)
        self.info = dict(info or {})
        self.records = 0
        self.truths = 0
        self.io_error: OSError | None = None
        self._start_us = int(start_time_us)
        self._interval_us = int(round(flush_interval_s * 1e6))
        self._next_flush_us = self._start_us + self._interval_us
        self._last_t = (math.nan, self._start_us)
        self._closed = False
        self._scratch = FlightRecord()
        self._scratch_truth = TruthRecord()
        self._files: list[_ThreadedFile] = []
        self._csv: CsvWriter | None = None
        self._events: _EventsCsv | None = None
        self._truth_csv: CsvWriter | None = None
        self._ulog: UlogWriter | None = None
        self._ulog_out: _DeferredUlog | None = None    # the ULog's bytes and rows, in order
        self._disk = _DiskThread(fsync, max_bytes=io_queue_max_bytes, write=io_write)
        self._close_fault: str | None = None
        self._lock = threading.RLock()
        self._int_idx = FLIGHT_SCHEMA.int_index
        self._truth_int_idx = TRUTH_SCHEMA.int_index
        self._ts_idx = FLIGHT_SCHEMA.index["timestamp_us"]
        created: list[Path] = []
        try:
            if "csv" in formats:
                self._file_meta = self._meta_document(closed=False)
                _write_json(self.paths["meta"], self._file_meta, exclusive=True)
                created.append(self.paths["meta"])
                self._csv = _DeferredCsv(self._open(self.paths["csv"], created),
                                         FLIGHT_SCHEMA.columns, FLIGHT_SCHEMA.int_index)
                self._events = _EventsCsv(self._open(self.paths["events"], created))
            if "ulog" in formats:
                self._ulog_out = _DeferredUlog(self._open(self.paths["ulog"], created),
                                               len(FLIGHT_SCHEMA), FLIGHT_SCHEMA.int_index,
                                               self._ts_idx)
                self._ulog = UlogWriter(self._ulog_out, self._start_us)
                self._write_ulog_definitions()
                self._ulog_out.plan = self._plan
        except BaseException:
            for f in self._files:
                os.close(f.fd)
            for p in created:
                p.unlink(missing_ok=True)
            raise
        self._disk.start()
        self._flush()
        self._disk.barrier()  # a log that exists has its header and definitions on disk

    # ------------------------------------------------------------------ construction
    @classmethod
    def open(cls, path: str | os.PathLike, *, formats: Sequence[str] = ("csv", "ulog"),
             meta: Mapping | None = None, params: Mapping[str, int | float] | None = None,
             start_time_us: int = 0, flush_interval_s: float = 0.5,
             fsync: bool = True, info: Mapping[str, str | int | float | bool] | None = None,
             io_queue_max_bytes: int = IO_QUEUE_MAX_BYTES,
             io_write: Callable[[int, memoryview], int] = os.write) -> FlightLog:
        """Create a flight log.

        Parameters
        ----------
        path : directory or stem
            An existing directory gets a new stem ``flight-YYYYmmdd-HHMMSS`` (local time,
            ``-2``, ``-3``... if taken); anything else is the stem itself (a ``.csv``/``.ulg``
            suffix is dropped). The parent directory must exist.
        formats : any of "csv", "ulog"
        meta : JSON-serialisable mapping (mission, vehicle, controller, ...), stored in
            ``S.meta.json`` and in the ULog info ``uam_meta_json``.
        params : name -> int/float, stored in ``S.meta.json`` and as ULog parameters.
        start_time_us : ULog header timestamp [us], same clock as ``timestamp_us``.
        flush_interval_s : hand buffered data to the disk at least this often in record
            time (0 < x <= 1 s): the most a crash can lose.
        fsync : also ``os.fsync`` after each hand-off (survives power loss, not only a
            killed process).
        info : extra ULog info keys (PX4's ``ver_hw``, ``sys_uuid``, ...), over the
            defaults ``sys_name``, ``ver_sw``, ``ver_sw_release``, ``ver_hw``,
            ``time_ref_utc`` (see :meth:`_write_ulog_definitions`).
        io_queue_max_bytes : bound of the bytes waiting for the disk thread; past it data is
            dropped and counted, never waited for (:attr:`fault` says so).
        io_write : ``os.write``-like function of the disk thread (tests inject faults).
        """
        formats = tuple(formats)
        if not formats or any(f not in ("csv", "ulog") for f in formats):
            raise ValueError(f"formats {formats!r}: expected a non-empty subset of "
                             "('csv', 'ulog')")
        if not 0.0 < float(flush_interval_s) <= 1.0:
            raise ValueError(f"flush_interval_s {flush_interval_s!r}: expected 0 < x <= 1 s")
        p = Path(path)
        if p.is_dir():
            base = "flight-" + time.strftime("%Y%m%d-%H%M%S")
            stem, k = p / base, 1
            while any(q.exists() for q in flight_log_paths(stem).values()):
                k += 1
                stem = p / f"{base}-{k}"
        else:
            stem = p.with_suffix("") if p.suffix in (".csv", ".ulg") else p
            if not stem.parent.is_dir():
                raise FileNotFoundError(f"flight log {stem}: directory {stem.parent} "
                                        "does not exist")
        for name, value in (params or {}).items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"flight log param {name!r}: expected int or float, "
                                f"got {value!r}")
        if int(io_queue_max_bytes) < 1 << 16:
            raise ValueError(f"io_queue_max_bytes {io_queue_max_bytes!r}: expected >= 64 KiB")
        return cls(stem, formats=formats, meta=meta or {}, params=params or {},
                   start_time_us=start_time_us, flush_interval_s=float(flush_interval_s),
                   fsync=fsync, info=info, io_queue_max_bytes=int(io_queue_max_bytes),
                   io_write=io_write)

    def _open(self, path: Path, created: list[Path]) -> _ThreadedFile:
        f = _ThreadedFile(path, self._disk)
        created.append(path)
        self._files.append(f)
        return f

    def _meta_document(self, *, closed: bool) -> dict:
        return {
            "uam_log_version": LOG_VERSION,
            "software": f"uam-offboard {__version__}",
            "start_time_us": self._start_us,
            "created_local": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "phases": {p.name: int(p) for p in Phase},
            "flags": {f.name: int(f) for f in Flag},
            "meta": self.meta,
            "params": self.params,
            "closed": closed,
            "records": self.records,
            "truth_records": self.truths,
        }

    def _write_ulog_definitions(self) -> None:
        w = self._ulog
        # PX4's info keys (ULog spec "Information message"; Flight Review and pyulog's
        # ulog_info show them): the log is the companion app's, so sys_name names it and
        # ver_hw says where it ran; time_ref_utc is the local UTC offset [s], as PX4 logs it.
        info = {"sys_name": "uam-offboard", "ver_sw": __version__,
                "ver_sw_release": _release_word(__version__),
                "ver_hw": "UAM_OFFBOARD_COMPANION",
                "time_ref_utc": int(-time.altzone if time.daylight and
                                    time.localtime().tm_isdst > 0 else -time.timezone),
                "sys_os_name": os.uname().sysname if hasattr(os, "uname") else os.name}
        info.update(self.info)
        for key, value in info.items():
            w.info(key, value)
        w.info("uam_log_version", LOG_VERSION)
        w.info("uam_meta_json", json.dumps(self.meta, default=_json_default))
        for key, value in self.meta.items():
            if isinstance(value, (str, bool, int, float)) and key.isidentifier():
                w.info(f"meta.{key}", value)
        for name, value in self.params.items():
            w.param(name, value)
        self._plan = _Plan(w, FLIGHT_SCHEMA, [t for t in ULOG_TOPICS if t.schema == "flight"])
        self._truth_plan = _Plan(w, TRUTH_SCHEMA,
                                 [t for t in ULOG_TOPICS if t.schema == "truth"])
        w.start_data()

    # ------------------------------------------------------------------ the hot path
    def new_record(self) -> FlightRecord:
        """A preallocated record to fill every tick (same as ``FlightRecord()``)."""
        return FlightRecord()

    def _record(self, rec: FlightRecord | Mapping[str, object]) -> None:
        if self._closed:
            raise RuntimeError("FlightLog.record() after close()")
        if not isinstance(rec, FlightRecord):
            self._scratch.reset()
            self._scratch.update(rec)
            rec = self._scratch
        values = rec.values
        item, isfinite = values.item, math.isfinite
        for i in self._int_idx:
            if not isfinite(item(i)):
                bad = [FLIGHT_SCHEMA.columns[i] for i in self._int_idx
                       if not isfinite(item(i))]
                raise ValueError(f"FlightLog.record: integer columns {bad} are not finite")
        ts = int(item(self._ts_idx))
        if self._csv is not None:
            self._csv.write_values(values)   # copied into a block: the disk thread formats
        if self._ulog is not None:
            if self._ulog.buffered_bytes:    # (a truth sample, a text: before this row)
                self._ulog.flush()
            self._ulog_out.add_row(values)   # copied into a block: the disk thread packs
        self.records += 1
        self._last_t = (item(0), ts)
        if ts >= self._next_flush_us:
            self._flush()
            self._next_flush_us = ts + self._interval_us

    def _truth(self, rec: TruthRecord | Mapping[str, object]) -> None:
        if self._closed:
            raise RuntimeError("FlightLog.truth() after close()")
        if not isinstance(rec, TruthRecord):
            self._scratch_truth.reset()
            self._scratch_truth.update(rec)
            rec = self._scratch_truth
        vals = rec.values.tolist()
        for i in self._truth_int_idx:
            if not math.isfinite(vals[i]):
                raise ValueError("FlightLog.truth: timestamp_us is not finite")
            vals[i] = int(vals[i])
        ts = vals[TRUTH_SCHEMA.index["timestamp_us"]]
        if self.paths.get("csv") is not None:
            if self._truth_csv is None:
                self._truth_csv = _DeferredCsv(self._open(self.paths["truth"], []),
                                               TRUTH_SCHEMA.columns, TRUTH_SCHEMA.int_index)
            self._truth_csv.write_values(rec.values)
        if self._ulog is not None:
            self._truth_plan.write(self._ulog, ts, vals)
        self.truths += 1
        if ts >= self._next_flush_us:
            self._flush()
            self._next_flush_us = ts + self._interval_us

    def _event(self, text: str, level: int | str, *, t_s: float | None,
               timestamp_us: int | None) -> None:
        if self._closed:
            raise RuntimeError("FlightLog.event() after close()")
        name = _level_name(level)
        t = self._last_t[0] if t_s is None else float(t_s)
        ts = self._last_t[1] if timestamp_us is None else int(timestamp_us)
        one_line = " ".join(str(text).split())
        if self._events is not None:
            self._events.write(t, ts, name, one_line)
        if self._ulog is not None:
            self._ulog.log(name, one_line, ts)
        if LOG_LEVELS[name] <= LOG_LEVELS["warning"]:
            self._flush()

    # ------------------------------------------------------------------ I/O
    def _flush(self) -> None:
        if self._ulog is not None:
            self._ulog.sync()
            self._ulog.flush()
            self._ulog_out.submit()
        for w in (self._csv, self._events, self._truth_csv):
            if w is not None:
                w.flush()
        if self._disk.error is not None and self.io_error is None:
            self.io_error = self._disk.error

    def _close(self, raise_error: bool) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._flush()
            if self._ulog is not None:
                self._ulog.info("uam_records", self.records)
                self._ulog.info("uam_log_closed", True)  # the last message of a whole log
                self._ulog.flush()
                self._ulog_out.submit()
        finally:
            self._disk.stop()
            for f in self._files:
                try:
                    os.close(f.fd)
                except OSError as exc:   # NFS & co report a lost write at close
                    self._disk._failed(f.fd, exc)
        if "meta" in self.paths:
            try:
                _write_json(self.paths["meta"], self._meta_document(closed=True),
                            exclusive=False)
            except OSError as exc:
                self.io_error = self.io_error or exc
                self._close_fault = (f"write error on {self.paths['meta'].name}: "
                                     f"{exc.strerror or exc} (errno {exc.errno})")
        err = self.io_error or self._disk.error
        if err is not None and raise_error:
            raise err

    @property
    def fault(self) -> str | None:
        """None while every byte handed over was written; else one line saying what failed
        first (a write error, a full I/O queue). Set by the disk thread the moment it
        happens - poll it (the flying app does, every tick)."""
        return self._disk.fault or self._close_fault

    @property
    def io_stats(self) -> dict:
        """The disk thread's counters (written, dropped, lost, pending bytes, the bound)."""
        return self._disk.stats()

    # ------------------------------------------------------------------ public, thread-safe
    # One lock: the loop thread records while e.g. a watchdog thread may log an event.
    def record(self, rec: FlightRecord | Mapping[str, object]) -> None:
        """Log one tick. ``rec`` is a :class:`FlightRecord` (fast) or a mapping of group
        keys (unset fields NaN/0). Integer columns must hold finite integral values.
        Never touches the disk itself: see the module doc."""
        with self._lock:
            self._record(rec)

    def truth(self, rec: TruthRecord | Mapping[str, object]) -> None:
        """Log what the simulator really applied (``uam_sim_truth`` / ``S.truth.csv``)."""
        with self._lock:
            self._truth(rec)

    def event(self, text: str, level: int | str = "info", *, t_s: float | None = None,
              timestamp_us: int | None = None) -> None:
        """Log a phase change, failsafe or note: a ULog logged message and a row of
        ``S.events.csv``. Time defaults to the last record's. Warnings and worse are
        handed to the disk at once."""
        with self._lock:
            self._event(text, level, t_s=t_s, timestamp_us=timestamp_us)

    def add_meta(self, mapping: Mapping) -> None:
        """Add to the meta after :meth:`open` (set-up, not the hot path): e.g. the
        controller config once the thrust model is known. The ULog gets the whole meta again
        as ``uam_meta_json`` (and the new scalar ``meta.<key>`` infos) in its data section -
        readers take the last; ``S.meta.json`` is rewritten at once (atomically)."""
        with self._lock:
            if self._closed:
                raise RuntimeError("FlightLog.add_meta() after close()")
            json.dumps(dict(mapping), default=_json_default)   # fails here, not at close
            self.meta.update(mapping)
            if self._ulog is not None:
                self._ulog.info("uam_meta_json", json.dumps(self.meta, default=_json_default))
                for key, value in mapping.items():
                    if isinstance(value, (str, bool, int, float)) and key.isidentifier():
                        self._ulog.info(f"meta.{key}", value)
            if "meta" in self.paths:
                try:
                    _write_json(self.paths["meta"], self._meta_document(closed=False),
                                exclusive=False)
                except OSError as exc:
                    self.io_error = self.io_error or exc
                    self._close_fault = self._close_fault or (
                        f"write error on {self.paths['meta'].name}: {exc.strerror or exc} "
                        f"(errno {exc.errno})")
            self._flush()

    def flush(self) -> None:
        """Hand everything buffered to the disk thread (returns at once)."""
        with self._lock:
            self._flush()

    def close(self, *, raise_error: bool = True) -> None:
        """Flush, write the closing marks, wait for the disk thread, close the files.
        Raises the first I/O error met while the log was open, unless ``raise_error`` is
        False (then :attr:`fault` says it; the flying app must not lose its summary)."""
        with self._lock:
            self._close(raise_error)

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _EventsCsv:
    """``S.events.csv``: ``t_s,timestamp_us,level,text`` with CSV quoting of the text."""

    COLUMNS = ("t_s", "timestamp_us", "level", "text")

    def __init__(self, target: _ThreadedFile):
        self._out = target
        self._buf = bytearray((",".join(self.COLUMNS) + "\n").encode("ascii"))

    def write(self, t_s: float, timestamp_us: int, level: str, text: str) -> None:
        line = io.StringIO()
        csv.writer(line, lineterminator="\n").writerow([repr(t_s), timestamp_us, level, text])
        self._buf += line.getvalue().encode("utf-8")

    def flush(self) -> None:
        if self._buf:
            chunk, self._buf = self._buf, bytearray()
            self._out.write(chunk)
