"""The MAVLink mission protocol (missions, geofence, rally points) as PX4 serves it.

PX4 ``src/modules/mavlink/mavlink_mission.cpp`` (``MavlinkMissionManager``), the MAVLink
mission microservice:

- upload: MISSION_COUNT(count, type) -> the vehicle asks MISSION_REQUEST_INT(seq) for
  every item in order, each answered by MISSION_ITEM_INT (MISSION_ITEM accepted too) ->
  MISSION_ACK(ACCEPTED, type) after the last. An item out of sequence is re-requested;
  a request not answered within ``RETRY_S`` is sent again, up to ``RETRIES`` times, then the
  transfer ends with MISSION_ACK(ERROR) and the old list stays. count 0 clears.
- download: MISSION_REQUEST_LIST(type) -> MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST
  (seq) -> MISSION_ITEM_INT / MISSION_ITEM; the GCS's MISSION_ACK ends it.
- MISSION_CLEAR_ALL(type) -> MISSION_ACK(ACCEPTED). MISSION_SET_CURRENT(seq) (and
  MAV_CMD_DO_SET_MISSION_CURRENT) -> MISSION_CURRENT.
- a new mission replaces the old one atomically only when the upload completes (PX4 writes
  to the other dataman slot and switches on success).

Items are kept as :class:`Item` (the fields of MISSION_ITEM_INT, lat/lon in degrees).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["Item", "MissionProtocol", "MAX_ITEMS", "RETRY_S", "RETRIES"]

MAX_ITEMS = 500           # PX4's DM_KEY_WAYPOINTS capacity is larger; a sane bound here
RETRY_S = 0.5             # re-request an item not received within this (sim time) [s]
RETRIES = 5
TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
         mavlink.MAV_MISSION_TYPE_RALLY)


@dataclass(frozen=True)
class Item:
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    lat_deg: float        # x (degrees; local frames: metres)
    lon_deg: float        # y
    alt_m: float          # z
    mission_type: int = 0

    @classmethod
    def from_message(cls, msg) -> Item:
        integer = msg.get_type() == "MISSION_ITEM_INT"
        scale = 1e-7 if integer and msg.frame in _GLOBAL_FRAMES else 1.0
        x = float(msg.x) * scale if integer else float(msg.x)
        y = float(msg.y) * scale if integer else float(msg.y)
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                   int(msg.autocontinue), float(msg.param1), float(msg.param2),
                   float(msg.param3), float(msg.param4), x, y, float(msg.z),
                   int(getattr(msg, "mission_type", 0)))

    def to_int_message(self, target_system: int, target_component: int):
        g = self.frame in _GLOBAL_FRAMES
        x = int(round(self.lat_deg * 1e7)) if g else int(round(self.lat_deg))
        y = int(round(self.lon_deg * 1e7)) if g else int(round(self.lon_deg))
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, x, y,
            self.alt_m, self.mission_type)

    def to_float_message(self, target_system: int, target_component: int):
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.lat_deg, self.lon_deg, self.alt_m, self.mission_type)


_GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                            mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                            mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


class MissionProtocol:
    """The three stored lists and one transfer at a time (as PX4: per link, simplified to
    one partner). ``validate(type, items)`` -> None or the reason to refuse an upload
    (MAV_MISSION_RESULT, text)."""

    def __init__(self, validate=None):
        self.lists: dict[int, list[Item]] = {t: [] for t in TYPES}
        self.validate = validate
        self.uploads_done = 0
        self._up: dict | None = None          # {"type", "count", "items", "t", "tries", "src"}
        self.changed: set[int] = set()        # types replaced since last looked at

    # ------------------------------------------------------------------ messages
    def handle(self, msg, t_s: float) -> list:
        typ = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if typ == "MISSION_COUNT":
            return self._on_count(msg, t_s, src)
        if typ in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, t_s, src)
        if typ == "MISSION_REQUEST_LIST":
            mt = int(msg.mission_type)
            if mt not in TYPES:
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mt)]
            return [mavlink.MAVLink_mission_count_message(src[0], src[1], len(self.lists[mt]), mt)]
        if typ in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            mt = int(msg.mission_type)
            items = self.lists.get(mt)
            if items is None:
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mt)]
            if not 0 <= msg.seq < len(items):
                return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)]
            it = items[msg.seq]
            m = it.to_int_message(*src) if typ == "MISSION_REQUEST_INT" else \
                it.to_float_message(*src)
            return [m]
        if typ == "MISSION_CLEAR_ALL":
            mt = int(msg.mission_type)
            if mt == mavlink.MAV_MISSION_TYPE_ALL:
                for k in TYPES:
                    self._replace(k, [])
                return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mt)]
            if mt not in TYPES:
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mt)]
            self._replace(mt, [])
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mt)]
        if typ == "MISSION_ACK":
            return []                         # the GCS ends a download: nothing to do
        return []

    def update(self, t_s: float) -> list:
        """Re-request an item that did not come; give up after RETRIES."""
        up = self._up
        if up is None or t_s - up["t"] < RETRY_S:
            return []
        if up["tries"] >= RETRIES:
            self._up = None
            return [self._ack(up["src"], mavlink.MAV_MISSION_OPERATION_CANCELLED, up["type"])]
        up["tries"] += 1
        return [self._request(up, t_s)]

    # ------------------------------------------------------------------ upload
    def _on_count(self, msg, t_s, src) -> list:
        mt, count = int(msg.mission_type), int(msg.count)
        if mt not in TYPES:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mt)]
        if count > MAX_ITEMS:
            return [self._ack(src, mavlink.MAV_MISSION_NO_SPACE, mt)]
        if count == 0:
            self._up = None
            self._replace(mt, [])
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mt)]
        self._up = {"type": mt, "count": count, "items": [], "t": t_s, "tries": 0, "src": src}
        return [self._request(self._up, t_s)]

    def _on_item(self, msg, t_s, src) -> list:
        up = self._up
        mt = int(getattr(msg, "mission_type", 0))
        if up is None or mt != up["type"]:
            return []                          # PX4 ignores items outside an upload
        seq = int(msg.seq)
        if seq != len(up["items"]):
            return [self._request(up, t_s)] if seq > len(up["items"]) else []
        item = Item.from_message(msg)       # NaN fields are "not given" (PX4 keeps them)
        up["items"].append(replace(item, seq=seq, mission_type=mt))
        up["tries"] = 0
        if len(up["items"]) < up["count"]:
            return [self._request(up, t_s)]
        self._up = None
        if self.validate is not None:
            why = self.validate(mt, up["items"])
            if why is not None:
                result, text = why
                return [self._ack(src, result, mt), mavlink.MAVLink_statustext_message(
                    mavlink.MAV_SEVERITY_CRITICAL, text[:50].encode("ascii", "replace"))]
        self._replace(mt, up["items"])
        self.uploads_done += 1
        return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mt)]

    def _request(self, up, t_s) -> mavlink.MAVLink_message:
        up["t"] = t_s
        return mavlink.MAVLink_mission_request_int_message(
            up["src"][0], up["src"][1], len(up["items"]), up["type"])

    def _replace(self, mt: int, items: list[Item]) -> None:
        self.lists[mt] = list(items)
        self.changed.add(mt)

    @staticmethod
    def _ack(src, result: int, mt: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_mission_ack_message(src[0], src[1], result, mt)
