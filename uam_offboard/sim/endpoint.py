"""MAVLink links of the sim: UDP sockets, a tolerant frame parser, stream rates, telemetry.

One :class:`MavlinkLink` per PX4 SITL link (offboard/API, GCS): its own socket, its own
pymavlink ``MAVLink`` encoder (so its own sequence numbers), its own stream table (changed by
SET_MESSAGE_INTERVAL on that link) and its own counters.

Where a link sends (the peer rule, docs/simulator.md "Who a link talks to"): always to its
*configured client*, ``127.0.0.1:remote_port`` (14540 + i, 14550), as PX4 SITL's partner
address starts out. A sender of a valid MAVLink frame whose source port is the configured
port is the configured client (its address is taken). Any other sender is adopted as a
*second* peer (a ``udpout`` client, which sends from an ephemeral port) only while the
configured client has been silent for :data:`PEER_SILENCE_S`, and only while no other second
peer is live; a second peer gets copies of what the link sends until it has been silent for
``PEER_SILENCE_S`` or the configured client speaks. So no datagram can take telemetry away
from the configured port, and a client restarting there is answered from its first frame.
Valid frames from any sender are acted on (as PX4 does); the rule decides only where the link
sends.

Datagrams are split into frames here (MAVLink 1 and 2, signed frames accepted unverified); each
frame is decoded and CRC-checked by pymavlink. Garbage bytes, truncated frames, bad CRCs,
bad lengths and unknown message ids are counted per link and dropped: nothing a peer sends can
raise out of :meth:`MavlinkLink.receive`.

:class:`Telemetry` builds the messages PX4 would send from the vehicle's read-outs (NED/FRD,
SI) and the commander's state. Side channels (documented in docs/simulator.md):

- DEBUG_FLOAT_ARRAY ``ARM`` (:data:`ARM_ARRAY_NAME`): ``data[0:4]`` = joint 1, joint 2
  angles (rad), their rates (rad/s), one consistent sample per message, at the fast
  telemetry rate (what the flying app reads: one message where the four names below take
  four, and PX4's own NAMED_VALUE_FLOAT stream sends one name per interval);
- NAMED_VALUE_FLOAT ``ARM_Q1``, ``ARM_Q2`` (joint angles, rad), ``ARM_DQ1``, ``ARM_DQ2``
  (joint rates, rad/s), all four per interval, at most 10 Hz (PX4's ``onboard`` default
  for the stream) on the offboard link, for clients that read the names;
- (not a side channel) ODOMETRY as PX4 sends it (:meth:`Telemetry._odometry`: pose and
  velocity NED, one estimate sample, PX4-Autopilot ``src/modules/mavlink/streams/
  ODOMETRY.hpp`` + ``src/modules/ekf2/EKF2.cpp``), at the fast rate or the one asked;
- DEBUG_VECT (truth from ``SimVehicle.truth``, at most 10 Hz, PX4's ``onboard`` default
  for the stream: the truth is logged, not flown on): ``DIST_F`` external force on the body
  (Eq. 39 profile + wind drag; NED, N), ``DIST_T`` external torque (Eq. 40) as a body torque
  (FRD, N m), ``ARM_RF`` the arm's reaction force on the body (NED, N), ``ARM_RT`` its
  generalised torque on the NED Euler angles (N m), ``WIND`` wind velocity (NED, m/s).
"""

from __future__ import annotations

import errno
import math
import os
import socket
import struct
import time
from dataclasses import asdict, dataclass, field

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from uam_offboard.rotations import quat_to_R  # noqa: E402

__all__ = [
    "MavlinkLink", "LinkCounters", "StreamTable", "Telemetry", "Home", "split_frames",
    "OFFBOARD_STREAMS_HZ", "GCS_STREAMS_HZ", "STREAMABLE", "ARM_VALUE_NAMES", "TRUTH_NAMES",
    "ARM_ARRAY_NAME", "ARM_ARRAY_ID", "SIDE_CHANNEL_MAX_HZ", "PEER_SILENCE_S",
    "ODOMETRY_MODES",
]

EARTH_RADIUS_M = 6378137.0            # WGS-84 equatorial radius (flat-earth offsets) [m]
BATTERY_VOLTAGE_MV = 15200            # without a commander battery (tests): 4S at 3.8 V/cell [mV]
PX4_VERSION = (1, 15, 0)              # reported as flight_sw_version (PX4 encoding)
PEER_SILENCE_S = 3.0                  # a peer silent this long (wall) counts as gone [s]

ID = mavlink  # message-id constants below read as ID.MAVLINK_MSG_ID_...
STREAMABLE = {
    ID.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    ID.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    ID.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    ID.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    ID.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
    ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    ID.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    ID.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
    ID.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
    ID.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    ID.MAVLINK_MSG_ID_ODOMETRY: "ODOMETRY",
    ID.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: "NAMED_VALUE_FLOAT",
    ID.MAVLINK_MSG_ID_DEBUG_VECT: "DEBUG_VECT",
    ID.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: "DEBUG_FLOAT_ARRAY",
    ID.MAVLINK_MSG_ID_MISSION_CURRENT: "MISSION_CURRENT",
}
ARM_VALUE_NAMES = ("ARM_Q1", "ARM_Q2", "ARM_DQ1", "ARM_DQ2")
ARM_ARRAY_NAME = "ARM"        # DEBUG_FLOAT_ARRAY name: data[0:4] = q1, q2, dq1, dq2
ARM_ARRAY_ID = 1              # its array_id
TRUTH_NAMES = ("DIST_F", "DIST_T", "ARM_RF", "ARM_RT", "WIND")
#: how the sim sends ODOMETRY (SimSettings.odometry): "px4" as PX4 >= v1.14 (pose and velocity
#: NED), "px4-1.13" (velocity in body FRD), "local-frd" (no heading reference), "silent"
#: (its rate accepted, nothing sent), "absent" (not streamed: SET_MESSAGE_INTERVAL for it is
#: DENIED, as by a vehicle without the stream)
ODOMETRY_MODES = ("px4", "px4-1.13", "local-frd", "silent", "absent")
SIDE_CHANNEL_MAX_HZ = 10.0    # NAMED_VALUE_FLOAT, DEBUG_VECT on the offboard link: PX4's
                              # `onboard` mode default (mavlink_main.cpp) [Hz]


def OFFBOARD_STREAMS_HZ(telemetry_hz: float) -> dict[int, float]:
    """Default stream rates of the offboard/API link (PX4 'onboard' mode-like) [Hz]."""
    h = float(telemetry_hz)
    return {
        ID.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        ID.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
        ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
        ID.MAVLINK_MSG_ID_ATTITUDE: h,
        ID.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: h,
        ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED: h,
        ID.MAVLINK_MSG_ID_ODOMETRY: h,
        ID.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: h,
        ID.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: min(h, SIDE_CHANNEL_MAX_HZ),
        ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: min(h, 20.0),
        ID.MAVLINK_MSG_ID_DEBUG_VECT: min(h, SIDE_CHANNEL_MAX_HZ),
        ID.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
        ID.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
        ID.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        ID.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    }


def GCS_STREAMS_HZ(telemetry_hz: float) -> dict[int, float]:
    """Default stream rates of the GCS link (enough for a map and an artificial horizon)."""
    h = float(telemetry_hz)
    return {
        ID.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        ID.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        ID.MAVLINK_MSG_ID_ATTITUDE: min(h, 10.0),
        ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED: min(h, 5.0),
        ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: min(h, 5.0),
        ID.MAVLINK_MSG_ID_VFR_HUD: min(h, 4.0),
        ID.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: min(h, 2.0),
        ID.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        ID.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        ID.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
        ID.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    }


# --------------------------------------------------------------------------- counters
@dataclass
class LinkCounters:
    """Per-link traffic counters (all monotonic)."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0        # frames that decoded with a good CRC
    rx_garbage_bytes: int = 0   # bytes outside any frame (no start marker)
    rx_truncated: int = 0       # a frame cut short by the end of its datagram
    rx_bad_crc: int = 0
    rx_bad_frame: int = 0       # bad length, flags or payload that pymavlink refused
    rx_unknown: int = 0         # message id not in the dialect (CRC cannot be checked)
    rx_foreign: int = 0         # targeted at another system/component: ignored
    rx_unhandled: int = 0       # valid, for us, but nothing the sim acts on
    rx_rejected: int = 0        # valid, for us, but with values no handler could use
    rx_handler_errors: int = 0  # a handler raised: contained, counted, reported (a sim bug)
    rx_other_peer: int = 0      # datagrams with valid frames from a sender not adopted as peer
    rx_lockstep_ignored: int = 0  # lockstep releases refused (too far ahead, see server.py)
    peer_adoptions: int = 0     # a second peer adopted (see the peer rule)
    tx_messages: int = 0
    tx_errors: int = 0          # sendto failed (e.g. nobody listening on loopback)
    handler_errors: dict = field(default_factory=dict)  # exception class -> count
    rejected: dict = field(default_factory=dict)        # "Class MSG_TYPE" -> count

    @property
    def rx_errors(self) -> int:
        """Frames (or runs of garbage) that were dropped as malformed."""
        return self.rx_truncated + self.rx_bad_crc + self.rx_bad_frame + self.rx_unknown

    def as_dict(self) -> dict:
        d = asdict(self)
        d["handler_errors"] = dict(self.handler_errors)
        d["rejected"] = dict(self.rejected)
        d["rx_errors"] = self.rx_errors
        return d


# --------------------------------------------------------------------------- framing
_V1, _V2 = 0xFE, 0xFD


def split_frames(data: bytes) -> tuple[list[bytes], int, int]:
    """Cut one datagram into candidate MAVLink frames.

    Returns (frames, garbage_bytes, truncated): bytes before a start marker are garbage; a
    frame longer than the rest of the datagram is truncated (UDP never continues a frame
    in the next datagram). Frames are not CRC-checked here.
    """
    frames: list[bytes] = []
    garbage = 0
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b != _V2 and b != _V1:
            j = i + 1
            while j < n and data[j] != _V2 and data[j] != _V1:
                j += 1
            garbage += j - i
            i = j
            continue
        if n - i < 2:
            return frames, garbage, 1
        plen = data[i + 1]
        if b == _V2:
            if n - i < 3:
                return frames, garbage, 1
            flen = 12 + plen + (13 if data[i + 2] & 0x01 else 0)
        else:
            flen = 8 + plen
        if i + flen > n:
            return frames, garbage, 1
        frames.append(data[i:i + flen])
        i += flen
    return frames, garbage, 0


class StreamTable:
    """Stream intervals of one link (sim time) and when each is next due."""

    def __init__(self, defaults_hz: dict[int, float]):
        self.defaults_s = {k: (1.0 / v if v > 0 else 0.0) for k, v in defaults_hz.items()}
        self.interval_s = dict(self.defaults_s)
        self.next_due_s = dict.fromkeys(self.interval_s, 0.0)

    def set_interval(self, msg_id: int, interval_us: float, t_s: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, > 0 that interval."""
        if msg_id not in STREAMABLE or msg_id == ID.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return False
        if not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self.interval_s[msg_id] = 0.0
        elif interval_us == 0:
            self.interval_s[msg_id] = self.defaults_s.get(msg_id, 0.0)
        else:
            self.interval_s[msg_id] = max(interval_us * 1e-6, 1e-4)
        self.next_due_s[msg_id] = t_s
        return True

    def interval_us(self, msg_id: int) -> int:
        iv = self.interval_s.get(msg_id, 0.0)
        return int(round(iv * 1e6)) if iv > 0 else -1

    def due(self, t_s: float) -> list[int]:
        """Ids due at ``t_s`` (each advanced by whole intervals, keeping its phase)."""
        out = []
        nd = self.next_due_s
        for msg_id, iv in self.interval_s.items():
            if iv <= 0.0:
                continue
            d = nd.get(msg_id, 0.0)
            if t_s + 1e-9 >= d:
                out.append(msg_id)
                k = max(1, math.floor((t_s - d) / iv + 1e-9) + 1)
                nd[msg_id] = d + k * iv
        return out

    def next_due(self) -> float:
        ds = [self.next_due_s[k] for k, iv in self.interval_s.items() if iv > 0.0]
        return min(ds) if ds else math.inf


# --------------------------------------------------------------------------- link
class MavlinkLink:
    """One UDP MAVLink link (see the module docstring)."""

    def __init__(self, name: str, *, sysid: int, compid: int = 1, bind_addr: str = "127.0.0.1",
                 local_port: int = 0, remote_addr: tuple[str, int],
                 streams_hz: dict[int, float]):
        self.name = name
        self.sysid = sysid
        self.compid = compid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            self.sock.bind((bind_addr, int(local_port)))
        except OSError:
            self.sock.close()
            raise
        self.local_port = self.sock.getsockname()[1]
        self.default_remote = (str(remote_addr[0]), int(remote_addr[1]))
        self.remote = self.default_remote     # the configured client (address may change)
        self.second_peer: tuple[str, int] | None = None
        self._remote_heard_s = -math.inf      # wall time of the last valid frame from each
        self._second_heard_s = -math.inf
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._decoder = mavlink.MAVLink(None)
        self.streams = StreamTable(streams_hz)
        self.counters = LinkCounters()
        self.peer_seen = False

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # ------------------------------------------------------------------ receive
    def receive(self, max_datagrams: int = 512,
                now_s: float | None = None) -> list[mavlink.MAVLink_message]:
        """Read every pending datagram; return the valid messages, in arrival order.

        ``now_s`` (monotonic wall clock, default: now) times the peer rule."""
        out: list[mavlink.MAVLink_message] = []
        c = self.counters
        now = time.monotonic() if now_s is None else now_s
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # ICMP port unreachable for an earlier send (nobody listening): harmless.
                c.tx_errors += 1
                continue
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break
                c.tx_errors += 1
                continue
            c.rx_datagrams += 1
            c.rx_bytes += len(data)
            got = self._decode_datagram(data)
            if got:
                self._heard(addr, now)
                out.extend(got)
        return out

    def _heard(self, addr, now: float) -> None:
        """The peer rule (module docstring): a valid frame arrived from ``addr``."""
        addr = (addr[0], addr[1])
        self.peer_seen = True
        if addr[1] == self.default_remote[1]:
            self.remote = addr                   # the configured client wins at once
            self._remote_heard_s = now
            self.second_peer = None
        elif addr == self.second_peer:
            self._second_heard_s = now
        elif (now - self._remote_heard_s > PEER_SILENCE_S
              and (self.second_peer is None or now - self._second_heard_s > PEER_SILENCE_S)):
            self.second_peer = addr
            self._second_heard_s = now
            self.counters.peer_adoptions += 1
        else:
            self.counters.rx_other_peer += 1

    def targets(self, now_s: float | None = None) -> list[tuple[str, int]]:
        """Where the link sends now: the configured client, and a live second peer."""
        if self.second_peer is None:
            return [self.remote]
        now = time.monotonic() if now_s is None else now_s
        if now - self._second_heard_s > PEER_SILENCE_S:
            self.second_peer = None
            return [self.remote]
        return [self.remote, self.second_peer]

    def _decode_datagram(self, data: bytes) -> list[mavlink.MAVLink_message]:
        c = self.counters
        frames, garbage, truncated = split_frames(data)
        c.rx_garbage_bytes += garbage
        c.rx_truncated += truncated
        out = []
        for frame in frames:
            try:
                msg = self._decoder.decode(bytearray(frame))
            except mavlink.MAVError as exc:
                if "CRC" in str(exc):
                    c.rx_bad_crc += 1
                else:
                    c.rx_bad_frame += 1
                continue
            except (struct.error, ValueError, TypeError, IndexError, UnicodeDecodeError):
                c.rx_bad_frame += 1
                continue
            except Exception as exc:  # noqa: BLE001 - pymavlink bug on hostile bytes: contained
                c.rx_bad_frame += 1
                name = "decode " + type(exc).__name__
                c.handler_errors[name] = c.handler_errors.get(name, 0) + 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown) or msg.get_type() in ("BAD_DATA",
                                                                               "UNKNOWN"):
                c.rx_unknown += 1
                continue
            c.rx_messages += 1
            out.append(msg)
        return out

    def addressed_to_us(self, msg: mavlink.MAVLink_message) -> bool:
        """False for messages targeted at another system or component (counted)."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, self.compid):
            self.counters.rx_foreign += 1
            return False
        return True

    # ------------------------------------------------------------------ send
    def send(self, msg: mavlink.MAVLink_message) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        if self.send_raw(buf):
            self.counters.tx_messages += 1

    def send_raw(self, buf: bytes) -> bool:
        """Send to every target (see :meth:`targets`); True if the configured client's
        ``sendto`` succeeded."""
        targets = [self.remote] if self.second_peer is None else self.targets()
        ok = True
        for i, addr in enumerate(targets):
            try:
                self.sock.sendto(buf, addr)
            except OSError:          # incl. BlockingIOError, ConnectionRefusedError
                self.counters.tx_errors += 1
                ok = ok and i > 0
        return ok


# --------------------------------------------------------------------------- telemetry
@dataclass(frozen=True)
class Home:
    """Home (and local origin) position: HOME_POSITION, GLOBAL_POSITION_INT, GPS_RAW_INT."""

    lat_deg: float = 47.397742     # PX4 SITL's default home (Zurich) [deg]
    lon_deg: float = 8.545594      # [deg]
    alt_m: float = 488.0           # AMSL [m]

    def to_global(self, pos_ned_m) -> tuple[int, int, int]:
        """Local NED -> (lat 1e7 deg, lon 1e7 deg, alt AMSL mm), flat-earth about home."""
        n, e, d = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        lat = self.lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(
            self.lat_deg))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((self.alt_m - d) * 1e3))

    def to_local(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        """(lat, lon deg, alt AMSL m) -> local NED about home: the inverse of to_global
        (PX4 ``map_projection_project`` differs by < 1 mm within a few km)."""
        n = math.radians(float(lat_deg) - self.lat_deg) * EARTH_RADIUS_M
        e = math.radians(float(lon_deg) - self.lon_deg) * EARTH_RADIUS_M * math.cos(
            math.radians(self.lat_deg))
        return np.array([n, e, self.alt_m - float(alt_amsl_m)])


def _px4_version(major, minor, patch) -> int:
    return (major << 24) | (minor << 16) | (patch << 8) | 0xFF   # 0xFF: FIRMWARE_VERSION_TYPE_OFFICIAL


def _vec3(v) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


class Telemetry:
    """Builds PX4-like telemetry for one vehicle; one build per message id per sim time."""

    SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
               | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
               | mavlink.MAV_SYS_STATUS_SENSOR_GPS
               | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
               | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
               | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
               | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)

    def __init__(self, vehicle, commander, *, home: Home, sysid: int, links=(),
                 odometry: str = "px4"):
        if odometry not in ODOMETRY_MODES:
            raise ValueError(f"odometry: expected one of {', '.join(ODOMETRY_MODES)}, got "
                             f"{odometry!r}")
        self.odometry = odometry
        self.vehicle = vehicle
        self.commander = commander
        self.home = home
        self.sysid = sysid
        self.links = list(links)
        self.load_permille = 0
        self._odom_cov = None
        self._cache_t = math.nan
        self._cache: dict[int, list] = {}
        self._version = self._autopilot_version()

    def build(self, msg_id: int, t_s: float) -> list[mavlink.MAVLink_message]:
        if t_s != self._cache_t:
            self._cache_t = t_s
            self._cache.clear()
        got = self._cache.get(msg_id)
        if got is None:
            got = self._build(msg_id, t_s)
            self._cache[msg_id] = got
        return got

    def can_build(self, msg_id: int) -> bool:
        return msg_id in STREAMABLE

    def _odometry(self, t_us: int):
        """ODOMETRY the way PX4 sends it (``streams/ODOMETRY.hpp`` with EKF2's
        ``PublishOdometry``): pose MAV_FRAME_LOCAL_NED, velocity NED (child frame
        LOCAL_NED), body rates FRD, from the same estimate sample as LOCAL_POSITION_NED and
        ATTITUDE_QUATERNION of this instant; covariances NaN but the diagonal's variances
        (from the sensor profile: white noise + wandering error, 1 sigma squared); the
        estimator's reset counter (the sim's estimate never resets: 0); estimator
        AUTOPILOT; quality 0 (EKF2's). ``odometry`` (the settings file's key) "px4-1.13":
        the velocity in body FRD, child frame BODY_FRD (PX4 <= v1.13); "local-frd": pose
        and velocity in MAV_FRAME_LOCAL_FRD (a pose without a heading reference)."""
        v = self.vehicle
        q = [float(x) for x in v.q_ned]
        vel = _vec3(v.vel_ned_m_s)
        frame = child = mavlink.MAV_FRAME_LOCAL_NED
        if self.odometry == "px4-1.13":
            child = mavlink.MAV_FRAME_BODY_FRD
            vel = _vec3(quat_to_R(np.asarray(q)).T @ np.asarray(vel))
        elif self.odometry == "local-frd":
            frame = child = mavlink.MAV_FRAME_LOCAL_FRD
        pose_cov, vel_cov = self._odometry_covariances()
        return mavlink.MAVLink_odometry_message(
            t_us, frame, child, *_vec3(v.pos_ned_m), q, *vel, *_vec3(v.omega_frd_rad_s),
            pose_cov, vel_cov, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)

    def _odometry_covariances(self) -> tuple[list[float], list[float]]:
        if self._odom_cov is None:
            pose, vel = [math.nan] * 21, [math.nan] * 21
            e = getattr(self.vehicle, "sensors", None)
            if e is not None:
                # upper-right triangle, row-major: the diagonal is at 0, 6, 11, 15, 18, 20
                ph, pv = (n * n + b * b for n, b in zip(e.pos_noise_m, e.pos_bias_m,
                                                          strict=True))
                ah, ay = (n * n + b * b for n, b in zip(e.att_noise_rad, e.att_bias_rad,
                                                          strict=True))
                vh, vv = (n * n + (b / e.pos_bias_tau_s) ** 2 for n, b in zip(
                    e.vel_noise_m_s, e.pos_bias_m, strict=True))
                for i, x in zip((0, 6, 11, 15, 18, 20), (ph, ph, pv, ah, ah, ay), strict=True):
                    pose[i] = float(x)
                for i, x in zip((0, 6, 11), (vh, vh, vv), strict=True):
                    vel[i] = float(x)
            self._odom_cov = (pose, vel)
        return self._odom_cov

    def _build(self, msg_id: int, t_s: float) -> list:
        v, cmd = self.vehicle, self.commander
        t_ms = int(round(t_s * 1e3)) & 0xFFFFFFFF
        t_us = int(round(t_s * 1e6))
        if msg_id == ID.MAVLINK_MSG_ID_HEARTBEAT:
            return [cmd.heartbeat()]
        if msg_id == ID.MAVLINK_MSG_ID_ATTITUDE:
            r, p, y = _vec3(v.euler_ned_rad)
            w = _vec3(v.omega_frd_rad_s)
            return [mavlink.MAVLink_attitude_message(t_ms, r, p, y, *w)]
        if msg_id == ID.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = [float(x) for x in v.q_ned]
            w = _vec3(v.omega_frd_rad_s)
            return [mavlink.MAVLink_attitude_quaternion_message(t_ms, *q, *w, [0.0] * 4)]
        if msg_id == ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return [mavlink.MAVLink_local_position_ned_message(
                t_ms, *_vec3(v.pos_ned_m), *_vec3(v.vel_ned_m_s))]
        if msg_id == ID.MAVLINK_MSG_ID_ODOMETRY:
            return [self._odometry(t_us)] if self.odometry not in ("absent", "silent") else []
        if msg_id == ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.home.to_global(v.pos_ned_m)
            vn, ve, vd = _vec3(v.vel_ned_m_s)
            hdg = int(round(math.degrees(float(v.euler_ned_rad[2])) * 100.0)) % 36000
            return [mavlink.MAVLink_global_position_int_message(
                t_ms, lat, lon, alt, int(round(-float(v.pos_ned_m[2]) * 1e3)),
                _clip16(vn * 100), _clip16(ve * 100), _clip16(vd * 100), hdg)]
        if msg_id == ID.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = self.home.to_global(v.pos_ned_m)
            vn, ve, _ = _vec3(v.vel_ned_m_s)
            gs = math.hypot(vn, ve)
            cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000 if gs > 0.2 \
                else 65535
            return [mavlink.MAVLink_gps_raw_int_message(
                t_us, mavlink.GPS_FIX_TYPE_3D_FIX, lat, lon, alt, 80, 120,
                min(int(round(gs * 100)), 65534), cog, 12, alt, 500, 800, 200, 0)]
        if msg_id == ID.MAVLINK_MSG_ID_SYS_STATUS:
            prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK if cmd.prearm_ok else 0
            errors = sum(link.counters.rx_errors for link in self.links)
            good = sum(link.counters.rx_messages for link in self.links)
            drop = int(round(1e4 * errors / (errors + good))) if errors + good else 0
            present = self.SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
            bat = getattr(cmd, "battery", None)
            if bat is not None:
                v_mv = int(round(bat.voltage_v(cmd.params) * 1000))
                i_ca, pct = int(round(bat.current_a * 100)), int(round(bat.remaining * 100))
            else:
                v_mv, i_ca, pct = BATTERY_VOLTAGE_MV, -1, 100
            return [mavlink.MAVLink_sys_status_message(
                present, present, self.SENSORS | prearm, min(int(self.load_permille), 1000),
                min(v_mv, 65534), i_ca, pct, min(drop, 10000), min(errors, 65535), 0, 0, 0, 0)]
        if msg_id == ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return [mavlink.MAVLink_extended_sys_state_message(
                mavlink.MAV_VTOL_STATE_UNDEFINED, cmd.landed_state)]
        if msg_id == ID.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = self.home.to_global(cmd.home_ned_m)
            return [mavlink.MAVLink_home_position_message(
                lat, lon, alt, *_vec3(cmd.home_ned_m), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                t_us)]
        if msg_id == ID.MAVLINK_MSG_ID_BATTERY_STATUS and getattr(cmd, "battery", None) is not None:
            return [cmd.battery.status_message(cmd.params)]
        if msg_id == ID.MAVLINK_MSG_ID_BATTERY_STATUS:
            cells = [BATTERY_VOLTAGE_MV] + [65535] * 9
            return [mavlink.MAVLink_battery_status_message(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                cells, -1, -1, -1, 100)]
        if msg_id == ID.MAVLINK_MSG_ID_VFR_HUD:
            vn, ve, vd = _vec3(v.vel_ned_m_s)
            hdg = int(round(math.degrees(float(v.euler_ned_rad[2])))) % 360
            return [mavlink.MAVLink_vfr_hud_message(
                0.0, math.hypot(vn, ve), hdg, int(round(float(v.thrust_norm) * 100)),
                self.home.alt_m - float(v.pos_ned_m[2]), -vd)]
        if msg_id == ID.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            q = v.arm_rad
            dq = v.arm_rate_rad_s
            vals = (q[0], q[1], dq[0], dq[1])
            return [mavlink.MAVLink_named_value_float_message(t_ms, n.encode(), float(x))
                    for n, x in zip(ARM_VALUE_NAMES, vals, strict=True)]
        if msg_id == ID.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY:
            q, dq = v.arm_rad, v.arm_rate_rad_s
            data = [float(q[0]), float(q[1]), float(dq[0]), float(dq[1])] + [0.0] * 54
            return [mavlink.MAVLink_debug_float_array_message(
                t_us, ARM_ARRAY_NAME.encode(), ARM_ARRAY_ID, data)]
        if msg_id == ID.MAVLINK_MSG_ID_DEBUG_VECT:
            return [mavlink.MAVLink_debug_vect_message(name.encode(), t_us, *_vec3(vec))
                    for name, vec in truth_vectors(v.truth)]
        if msg_id == ID.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._version]
        if msg_id == ID.MAVLINK_MSG_ID_MISSION_CURRENT and hasattr(cmd, "mission_current_message"):
            return [cmd.mission_current_message()]
        return []

    def _autopilot_version(self):
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        ver = _px4_version(*PX4_VERSION)
        custom = list(b"uamsim\x00\x00")
        return mavlink.MAVLink_autopilot_version_message(
            caps, ver, ver, 0, 0, custom, custom, [0] * 8, 0, 0, 0x5541_4D00 + self.sysid)


def _clip16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def truth_vectors(truth) -> list[tuple[str, np.ndarray]]:
    """The DEBUG_VECT side channel from ``SimVehicle.truth`` (see the module docstring)."""
    arm = truth.arm_reaction_ned
    return [
        ("DIST_F", truth.force_ext_ned_n),       # Eq. (39) force + wind drag, NED [N]
        ("DIST_T", truth.torque_ext_frd_nm),     # Eq. (40) torque as a body torque, FRD [N m]
        ("ARM_RF", arm[0:3]),                    # arm reaction force on the body, NED [N]
        ("ARM_RT", arm[3:6]),                    # arm reaction, generalised torque on the
                                                 #   NED Euler angles (roll, pitch, yaw) [N m]
        ("WIND", truth.wind_ned_m_s),            # wind velocity, NED [m/s]
    ]
