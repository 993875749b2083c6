"""Read a flight log back, from its CSV or its ULog, into the same named numpy arrays.

``read_flight_log(path)`` is what the report and replay tools use. The names are those of
:mod:`uam_offboard.records.flightlog`: columns (``pos_ned_x_m``) and groups (``pos_ned_m``,
an (N, 3) array). A log cut by a crash reads up to its last complete record.

Precision: the CSV is exact (float64, shortest round-trip text); the ULog stores PX4's
``float`` (float32) for every value except ``t_s`` (double) and the integer fields, so values
read from a ULog are the float32 roundings of those in the CSV.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uam_offboard.records.csvlog import read_csv_log
from uam_offboard.records.flightlog import (
    FLIGHT_SCHEMA,
    SCHEMAS,
    TRUTH_SCHEMA,
    ULOG_TOPICS,
    Schema,
    flight_log_paths,
)

__all__ = ["read_flight_log", "FlightData", "Table", "Event", "FlightSetup", "flight_setup"]


@dataclass(frozen=True)
class Event:
    """A logged event: phase change, failsafe, note."""

    t_s: float
    timestamp_us: int
    level: str
    text: str


class Table:
    """Rows of one schema as named columns.

    ``table["pos_ned_x_m"]`` is one column (N,); ``table["pos_ned_m"]`` a group, (N, 3) (a
    scalar group such as ``thrust_n`` is (N,)). Integer columns are int64.
    """

    def __init__(self, schema: Schema, columns: dict[str, np.ndarray], n: int):
        self.schema = schema
        self.columns = columns
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __contains__(self, key: str) -> bool:
        return key in self.columns or key in self.schema.group

    def keys(self) -> list[str]:
        """Group keys then the column names that are not group keys."""
        return list(self.schema.group) + [c for c in self.columns if c not in self.schema.group]

    def __getitem__(self, key: str) -> np.ndarray:
        if key in self.columns:
            return self.columns[key]
        g = self.schema.group.get(key)
        if g is None:
            raise KeyError(f"no column or group {key!r} in the {self.schema.name} log; "
                           f"groups: {', '.join(self.schema.group)}")
        return np.column_stack([self.columns[c] for c in g.columns])


@dataclass
class FlightData:
    """A flight log in memory.

    ``records`` (also reached as ``data[key]``, ``len(data)``) holds one row per control
    tick, ``truth`` the simulator's truth rows (empty unless logged). ``complete`` is False
    when the log was not closed (a crash) or ended inside a record.
    """

    path: Path
    format: str
    records: Table
    truth: Table
    meta: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    complete: bool = False
    info: dict = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.records[key]

    def __contains__(self, key: str) -> bool:
        return key in self.records

    def __len__(self) -> int:
        return len(self.records)

    @property
    def t_s(self) -> np.ndarray:
        return self.records["t_s"]


def read_flight_log(path: str | os.PathLike) -> FlightData:
    """Read ``S.csv`` (with its sidecars) or ``S.ulg``; given a stem ``S``, the CSV is
    preferred (exact values), else the ULog.

    Raises ``FileNotFoundError`` when there is no such log and ``ValueError`` naming the
    file when it is not a uam-offboard flight log.
    """
    p = Path(path)
    if p.suffix == ".ulg":
        return _read_ulog(p)
    if p.suffix == ".csv":
        if p.name.endswith((".events.csv", ".truth.csv")):
            raise ValueError(f"{p}: this is a sidecar of a flight log; give the main "
                             f"{p.name.split('.')[0]}.csv or .ulg")
        return _read_csv(p)
    paths = flight_log_paths(p)
    if paths["csv"].exists():
        return _read_csv(paths["csv"])
    if paths["ulog"].exists():
        return _read_ulog(paths["ulog"])
    raise FileNotFoundError(f"no flight log {p} (looked for {paths['csv'].name} and "
                            f"{paths['ulog'].name})")


# ---------------------------------------------------------------------------- CSV
def _added_later(schema: Schema, column: str) -> bool:
    """A column that a newer uam_log_version added (an older log lacks it)."""
    return any(column in g.columns and g.since > 2 for g in schema.groups)


def _table_from_csv(path: Path, schema: Schema) -> tuple[Table, bool]:
    tab = read_csv_log(path)
    missing = [c for c in schema.columns if c not in tab.columns and not _added_later(schema, c)]
    if missing:
        raise ValueError(f"{path}: not a uam-offboard {schema.name} log: missing columns "
                         f"{missing[:5]}{' ...' if len(missing) > 5 else ''}")
    cols: dict[str, np.ndarray] = {}
    ints = {schema.columns[i] for i in schema.int_index}
    for j, name in enumerate(tab.columns):
        col = np.ascontiguousarray(tab.data[:, j])
        if name in ints and np.all(np.isfinite(col)):
            col = col.astype(np.int64)
        cols[name] = col
    n = tab.data.shape[0]
    for c in schema.columns:   # columns of a newer log version: their defaults
        if c not in cols:
            i = schema.index[c]
            cols[c] = (np.zeros(n, dtype=np.int64) if i in schema.int_index
                       else np.full(n, np.nan))
    return Table(schema, cols, n), (not tab.truncated and tab.bad_lines == 0)


def _read_events_csv(path: Path) -> list[Event]:
    if not path.exists():
        return []
    raw = path.read_bytes()
    raw = raw[: raw.rfind(b"\n") + 1]  # a crash may cut the last line
    events = []
    rows = csv.reader(io.StringIO(raw.decode("utf-8", errors="replace")))
    next(rows, None)
    for row in rows:
        if len(row) != 4:
            continue
        try:
            events.append(Event(float(row[0]), int(row[1]), row[2], row[3]))
        except ValueError:
            continue
    return events


def _read_csv(path: Path) -> FlightData:
    stem = path.with_name(path.name[: -len(".csv")])
    paths = flight_log_paths(stem)
    records, whole = _table_from_csv(path, FLIGHT_SCHEMA)
    truth = _empty(TRUTH_SCHEMA)
    if paths["truth"].exists():
        truth, _ = _table_from_csv(paths["truth"], TRUTH_SCHEMA)
    doc: dict = {}
    if paths["meta"].exists():
        try:
            doc = json.loads(paths["meta"].read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{paths['meta']}: not valid JSON: {exc}") from None
    info = {k: v for k, v in doc.items() if k not in ("meta", "params")}
    return FlightData(path=path, format="csv", records=records, truth=truth,
                      meta=doc.get("meta", {}), params=doc.get("params", {}),
                      events=_read_events_csv(paths["events"]),
                      complete=bool(doc.get("closed")) and whole, info=info)


def _empty(schema: Schema) -> Table:
    cols = {c: np.empty(0, dtype=np.int64 if i in schema.int_index else float)
            for i, c in enumerate(schema.columns)}
    return Table(schema, cols, 0)


# ---------------------------------------------------------------------------- ULog
def _ulog_field_names(fields: list[tuple[str, str]]) -> list[str]:
    """pyulog's names of the values of ULog fields: ``q[0]``... for arrays."""
    names = []
    for type_str, fname in fields:
        if "[" in type_str:
            n = int(type_str[type_str.index("[") + 1:-1])
            names += [f"{fname}[{i}]" for i in range(n)]
        else:
            names.append(fname)
    return names


def _align(ts_master: np.ndarray, ts: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Values of a topic at the master timestamps (NaN where the topic has no sample)."""
    n = ts_master.size
    if ts.size >= n and np.array_equal(ts[:n], ts_master):
        return values[:n].astype(float)
    out = np.full(n, np.nan)
    if ts.size:
        idx = np.minimum(np.searchsorted(ts, ts_master), ts.size - 1)
        hit = ts[idx] == ts_master
        out[hit] = values[idx[hit]]
    return out


def _table_from_ulog(ulog, schema: Schema, master_topic: str) -> Table:
    datasets = {d.name: d for d in ulog.data_list if d.multi_id == 0}
    master = datasets.get(master_topic)
    if master is None:
        return _empty(schema)
    ts_master = master.data["timestamp"].astype(np.int64)
    n = ts_master.size
    cols: dict[str, np.ndarray] = {"timestamp_us": ts_master}
    negated: dict[str, np.ndarray] = {}
    for topic in ULOG_TOPICS:
        if SCHEMAS[topic.schema] is not schema:
            continue
        fields, sources = topic.expand(schema)
        d = datasets.get(topic.name)
        for fname, src in zip(_ulog_field_names(fields), sources, strict=True):
            if src.lstrip("-") not in schema.index:   # a constant, flag or derived value
                continue
            if d is None or fname not in d.data:
                vals = np.full(n, np.nan)
            else:
                vals = _align(ts_master, d.data["timestamp"].astype(np.int64), d.data[fname])
            if src.startswith("-"):
                negated[src[1:]] = -vals
            else:
                cols[src] = vals
    for name, vals in negated.items():
        cols.setdefault(name, vals)
    ints = {schema.columns[i] for i in schema.int_index}
    out: dict[str, np.ndarray] = {}
    for c in schema.columns:
        col = cols.get(c, np.full(n, np.nan))
        if c in ints and np.all(np.isfinite(col)):
            col = col.astype(np.int64)
        out[c] = col
    return Table(schema, out, n)


def _info_text(ulog, key: str) -> str | None:
    if key in ulog.msg_info_dict:
        return ulog.msg_info_dict[key]
    parts = ulog.msg_info_multiple_dict.get(key)
    if parts:
        return "".join(parts[-1])
    return None


def _read_ulog(path: Path) -> FlightData:
    from pyulog import ULog  # the reader of a well-kept library, imported only when needed
    from pyulog.core import ULogException

    if not path.exists():
        raise FileNotFoundError(f"no flight log {path}")
    with open(path, "rb") as f:  # ours to close: pyulog leaves it open when it refuses
        try:
            ulog = ULog(f)
        except ULogException as exc:
            raise ValueError(f"{path}: not a ULog file: {exc}") from None
    if "uam_log_version" not in ulog.msg_info_dict:
        raise ValueError(f"{path}: not a uam-offboard flight log (no uam_log_version info)")
    records = _table_from_ulog(ulog, FLIGHT_SCHEMA, "uam_loop")
    truth = _table_from_ulog(ulog, TRUTH_SCHEMA, "uam_sim_truth")
    meta_text = _info_text(ulog, "uam_meta_json")
    meta = json.loads(meta_text) if meta_text else {}
    msgs = ulog.logged_messages
    ev_ts = np.array([int(m.timestamp) for m in msgs], dtype=np.int64)
    ts, t = records["timestamp_us"], records["t_s"]
    if ts.size and ev_ts.size:  # mission time of the nearest record, at the clock's rate
        k = np.searchsorted(ts, ev_ts).clip(0, ts.size - 1)
        prev = (k - 1).clip(0)
        k = np.where(np.abs(ts[prev] - ev_ts) < np.abs(ts[k] - ev_ts), prev, k)
        ev_t = t[k] + (ev_ts - ts[k]) * 1e-6
    else:
        ev_t = np.full(ev_ts.size, np.nan)
    events = [Event(float(ev_t[i]), int(ev_ts[i]), m.log_level_str().lower(), m.message)
              for i, m in enumerate(msgs)]
    info = {k: v for k, v in ulog.msg_info_dict.items() if k != "uam_meta_json"}
    info["start_time_us"] = ulog.start_timestamp
    info["file_corruption"] = ulog.file_corruption
    return FlightData(path=path, format="ulog", records=records, truth=truth, meta=meta,
                      params=dict(ulog.initial_parameters), events=events,
                      complete=bool(ulog.msg_info_dict.get("uam_log_closed"))
                      and not ulog.file_corruption, info=info)


# ---------------------------------------------------------------------------- the flight's setup
@dataclass
class FlightSetup:
    """How a flight was flown, from its log alone (no mission or vehicle file needed).

    Written by the flying app through ``flightlog.flight_setup_meta`` (log version >= 3);
    a field the log lacks is None and named in ``missing``. ``replay`` is exact with:
    ``controller_config`` (the full ControllerConfig flown, gains *and* envelope),
    ``vehicle_params`` (the model), the thrust model ``hover_thrust_norm`` /
    ``thr_mdl_fac`` (what the app used, which may be ``--hover-thrust`` rather than the
    vehicle's MPC_THR_HOVER), ``thrust_norm_limits`` (the clip of the sent thrust),
    ``attitude_lead_s`` and ``loop_rate_hz`` (the dt clamp).
    """

    controller_config: object | None = None      # control.ControllerConfig
    vehicle_params: object | None = None         # model.UamParams
    hover_thrust_norm: float | None = None
    hover_thrust_source: str | None = None       # "MPC_THR_HOVER" or "--hover-thrust"
    thr_mdl_fac: float | None = None
    thrust_norm_limits: tuple[float, float] | None = None
    max_tilt_deg: float | None = None
    attitude_lead_s: float | None = None
    loop_rate_hz: float | None = None
    handover: str | None = None
    overrides: dict = field(default_factory=dict)         # fly --set/--wind/--controller/--rate
    vehicle_parameters: dict = field(default_factory=dict)  # every vehicle parameter read
    mission: str | None = None
    missing: list[str] = field(default_factory=list)


def _num(x) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) \
        and math.isfinite(x) else None


def flight_setup(data: FlightData) -> FlightSetup:
    """The :class:`FlightSetup` recorded in ``data`` (see there). Raises ConfigError naming
    the log when a recorded mapping does not make a valid config."""
    from uam_offboard.config import from_mapping
    from uam_offboard.control.config import gains_from_mapping
    from uam_offboard.model.params import UamParams

    meta, where = data.meta, f"{data.path} meta"
    out = FlightSetup(mission=meta.get("mission") if isinstance(meta.get("mission"), str)
                      else None)
    cc = meta.get("controller_config")
    if isinstance(cc, Mapping) and isinstance(cc.get("name"), str):
        body = {k: v for k, v in cc.items() if k not in ("name", "variant")}
        out.controller_config = gains_from_mapping(
            cc["name"], body, file=where, prefix="controller_config",
            variant=cc.get("variant", "underactuated"))
    else:
        out.missing.append("controller_config")
    vp = meta.get("vehicle_params")
    if isinstance(vp, Mapping):
        out.vehicle_params = from_mapping(UamParams, dict(vp), file=where,
                                          prefix="vehicle_params")
    else:
        out.missing.append("vehicle_params")
    pre = meta.get("preflight") if isinstance(meta.get("preflight"), Mapping) else {}
    out.hover_thrust_norm = _num(meta.get("hover_thrust_norm"))
    if out.hover_thrust_norm is None:
        out.hover_thrust_norm = _num(data.params.get("MPC_THR_HOVER"))
        out.hover_thrust_source = "MPC_THR_HOVER" if out.hover_thrust_norm is not None else None
    else:
        out.hover_thrust_source = pre.get("hover_thrust_source") or "meta hover_thrust_norm"
    if out.hover_thrust_norm is None:
        out.missing.append("hover_thrust_norm")
    out.thr_mdl_fac = _num(meta.get("thr_mdl_fac"))
    if out.thr_mdl_fac is None:
        out.thr_mdl_fac = _num(data.params.get("THR_MDL_FAC"))
    if out.thr_mdl_fac is None:
        out.missing.append("thr_mdl_fac")
    ms = meta.get("mission_safety")
    if isinstance(ms, Mapping):
        lo, hi = _num(ms.get("thrust_min_norm")), _num(ms.get("thrust_max_norm"))
        out.thrust_norm_limits = (lo, hi) if lo is not None and hi is not None else None
        out.max_tilt_deg = _num(ms.get("max_tilt_deg"))
    if out.thrust_norm_limits is None:
        out.missing.append("thrust_norm_limits")
    out.attitude_lead_s = _num(meta.get("attitude_lead_s"))
    out.loop_rate_hz = _num(meta.get("loop_rate_hz"))
    for key in ("attitude_lead_s", "loop_rate_hz"):
        if getattr(out, key) is None:
            out.missing.append(key)
    out.handover = meta.get("handover") if isinstance(meta.get("handover"), str) else None
    if isinstance(meta.get("overrides"), Mapping):
        out.overrides = dict(meta["overrides"])
    out.vehicle_parameters = {k: v for k, v in data.params.items() if not k.startswith("UAM_")}
    return out
