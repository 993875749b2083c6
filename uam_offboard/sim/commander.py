"""The sim's PX4 look-alike commander: modes, arming, offboard rules, failsafes, parameters.

It decides, from the MAVLink commands and setpoints it is handed and the vehicle's read-outs,
what drives the vehicle (``SimVehicle.command_*``) and what to answer. It owns no socket and
no clock: every call takes the sim time ``t_s``; answers are returned as :class:`Outgoing`
items (pymavlink message objects, or the id of a telemetry message to build) for the
endpoint to send. That keeps it testable with a recorded vehicle and scripted times.

PX4 behaviour it mirrors (PX4 docs; see docs/simulator.md for the table):

- custom modes ``main << 16 | sub << 24``; boots in AUTO.LOITER (Hold), disarmed.
- OFFBOARD is refused (DENIED) unless setpoints have streamed at >= 2 Hz (no gap over
  0.5 s) for the last ``UAM_OF_ENTRY_T`` s (1 s, the PX4 v1.16 rule; 0 = one recent setpoint
  is enough, like older PX4). After ``COM_OF_LOSS_T`` s without a setpoint the
  ``COM_OBL_RC_ACT`` action runs (0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold,
  6 Terminate, 7 Disarm; the sim has no RC, so 1 and 2 fall back to Position hold).
- Our staleness rule (``UAM_OF_STALE_T`` > 0, off by default): a stream whose *content*
  (everything but ``time_boot_ms``) has not changed for that long counts as lost too. It catches
  a hung app behind MAVSDK, which re-sends the last setpoint at 20 Hz from its own thread.
- ``COM_DISARM_PRFLT``: disarm when armed and not taken off for that long (<= 0: off).
  ``COM_DISARM_LAND``: disarm that long after landing (< 0: off). Landing (LAND, RTL)
  therefore ends disarmed on the ground.
- LAND and RTL modes prevent arming; disarming in the air needs the force code 21196.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass
from typing import Protocol

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = [
    "Commander", "FlightMode", "Outgoing", "ParamSpec", "ParamStore", "PARAM_SPECS",
    "ARM_JOINT_RAD_PER_UNIT", "FORCE_DISARM_MAGIC", "VehicleLike", "px4_custom_mode",
]

# --------------------------------------------------------------------------- constants
ARM_JOINT_RAD_PER_UNIT = math.pi / 2.0   # MAV_CMD_DO_SET_ACTUATOR value 1.0 -> +90 deg [rad]
FORCE_DISARM_MAGIC = 21196               # MAV_CMD_COMPONENT_ARM_DISARM param2 (PX4, MAVLink)
STREAM_MAX_GAP_S = 0.5                   # >= 2 Hz: a gap longer than this breaks the stream [s]
DUPLICATE_WINDOW_S = 2.5                 # MAVSDK resends an unacked command for 2 s [s]
TAKEOFF_REACHED_M = 0.2                  # |z - z_target| below which takeoff is done [m]
RTL_ARRIVED_M = 0.5                      # horizontal distance to home to start landing [m]
MAX_TAKEOFF_ALT_M = 500.0                # takeoff altitudes above home beyond this: DENIED [m]

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1, 2, 3, 4, 5, 6, 7)
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 mode: main mode in byte 2, sub mode in byte 3."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class FlightMode:
    main: int
    sub: int
    name: str

    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(self.main, self.sub)


HOLD = FlightMode(MAIN_AUTO, SUB_LOITER, "HOLD")
TAKEOFF = FlightMode(MAIN_AUTO, SUB_TAKEOFF, "TAKEOFF")
LAND = FlightMode(MAIN_AUTO, SUB_LAND, "LAND")
RTL = FlightMode(MAIN_AUTO, SUB_RTL, "RTL")
POSCTL = FlightMode(MAIN_POSCTL, 0, "POSCTL")
OFFBOARD = FlightMode(MAIN_OFFBOARD, 0, "OFFBOARD")
_NEEDS_RC = {MAIN_MANUAL: "MANUAL", MAIN_ALTCTL: "ALTCTL", MAIN_ACRO: "ACRO",
             MAIN_STABILIZED: "STABILIZED"}

# COM_OBL_RC_ACT -> (mode or None, motors cut?, label)
_LOSS_ACTIONS = {0: (POSCTL, "Position"), 1: (POSCTL, "Position (Altitude needs RC)"),
                 2: (POSCTL, "Position (Manual needs RC)"), 3: (RTL, "Return"),
                 4: (LAND, "Land"), 5: (HOLD, "Hold"), 6: (None, "Terminate"),
                 7: (None, "Disarm")}


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class ParamSpec:
    """One of the sim's PX4-style parameters (name <= 16 chars)."""

    name: str
    kind: str            # "f" -> MAV_PARAM_TYPE_REAL32, "i" -> MAV_PARAM_TYPE_INT32
    default: float
    lo: float
    hi: float
    unit: str
    doc: str
    readonly: bool = False


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_DISARM_LAND", "f", 2.0, -1.0, 20.0, "s",
              "disarm this long after landing; < 0: never"),
    ParamSpec("COM_DISARM_PRFLT", "f", 10.0, -1.0, 60.0, "s",
              "disarm when armed and not taken off for this long; <= 0: never"),
    ParamSpec("COM_OBL_RC_ACT", "i", 0, 0, 7, "-",
              "offboard-loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, "
              "5 Hold, 6 Terminate, 7 Disarm (no RC in the sim: 1, 2 act as Position)"),
    ParamSpec("COM_OF_LOSS_T", "f", 1.0, 0.0, 60.0, "s",
              "offboard setpoints missing this long = offboard lost"),
    ParamSpec("GF_ACTION", "i", 2, 0, 5, "-",
              "geofence action (PX4: 0 None, 1 Warning, 2 Hold, 3 Return, 4 Terminate, 5 Land); "
              "reported, not acted on here (no geofence in this sim)"),
    ParamSpec("MAV_SYS_ID", "i", 1, 1, 250, "-", "system id of this vehicle", readonly=True),
    ParamSpec("MIS_TAKEOFF_ALT", "f", 2.5, 0.0, 80.0, "m",
              "takeoff altitude above home (MAV_CMD_NAV_TAKEOFF without altitude)"),
    ParamSpec("MPC_LAND_SPEED", "f", 0.7, 0.1, 3.0, "m/s", "descent speed of LAND and RTL"),
    ParamSpec("MPC_THR_HOVER", "f", 0.5, 0.05, 0.95, "norm",
              "hover thrust; initialised from the vehicle file's propulsion (reported, "
              "like PX4's estimate: writing it does not change the physics)"),
    ParamSpec("NAV_DLL_ACT", "i", 0, 0, 6, "-",
              "GCS link-loss action (PX4: 0 Disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, "
              "6 Disarm); reported, not acted on (the sim has no GCS-loss failsafe)"),
    ParamSpec("THR_MDL_FAC", "f", 0.0, 0.0, 1.0, "-",
              "thrust model factor rel_thrust = f u^2 + (1-f) u; from the vehicle file"),
    ParamSpec("UAM_OF_ENTRY_T", "f", 1.0, 0.0, 10.0, "s",
              "setpoints must have streamed at >= 2 Hz this long before OFFBOARD is "
              "accepted (PX4 v1.16: more than a second); 0: one recent setpoint suffices"),
    ParamSpec("UAM_OF_STALE_T", "f", 0.0, 0.0, 60.0, "s",
              "our staleness rule: an offboard stream whose content has not changed this "
              "long counts as lost; 0: off"),
)

_INT_TYPES = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16,
              mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT8,
              mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_UINT32)


def _int_to_float_bits(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def _float_bits_to_int(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


class ParamStore:
    """The parameter table with PX4's byte-wise encoding of int params over MAVLink."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAM_SPECS, **initial: float):
        self.specs = tuple(specs)
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        self._values = {s.name: (int(s.default) if s.kind == "i" else float(s.default))
                        for s in self.specs}
        for name, value in initial.items():
            spec = self.spec(name)
            self._values[name] = int(value) if spec.kind == "i" else float(value)

    def __len__(self) -> int:
        return len(self.specs)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def spec(self, name: str) -> ParamSpec:
        try:
            return self.specs[self._index[name]]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r}") from None

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def set(self, name: str, value: float) -> str | None:
        """Set a value; returns None, or why it was refused (the value is then unchanged)."""
        spec = self.spec(name)
        if spec.readonly:
            return f"{name} is read-only"
        if not math.isfinite(value):
            return f"{name}: expected a finite number, got {value}"
        if spec.kind == "i" and value != int(value):
            return f"{name}: expected an integer, got {value}"
        if not spec.lo <= value <= spec.hi:
            return f"{name}: expected {spec.lo:g}..{spec.hi:g} [{spec.unit}], got {value:g}"
        self._values[name] = int(value) if spec.kind == "i" else float(value)
        return None

    def decode_wire(self, name: str, wire_value: float, wire_type: int) -> float:
        """PARAM_SET value -> number: int types carry the int32 bits in the float (PX4)."""
        if wire_type in _INT_TYPES:
            return float(_float_bits_to_int(wire_value))
        return float(wire_value)

    def param_value(self, name: str) -> mavlink.MAVLink_param_value_message:
        spec = self.spec(name)
        v = self._values[name]
        if spec.kind == "i":
            wire, typ = _int_to_float_bits(int(v)), mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, typ = float(v), mavlink.MAV_PARAM_TYPE_REAL32
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), wire, typ, len(self.specs), self._index[name])


# --------------------------------------------------------------------------- vehicle
class VehicleLike(Protocol):
    """What the commander needs of ``uam_offboard.sim.vehicle.SimVehicle`` (NED/FRD, SI)."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    euler_ned_rad: np.ndarray
    landed: bool

    def command_idle(self) -> None: ...
    def command_attitude(self, q_ned_frd, thrust_norm, body_rates_frd_rad_s=None) -> None: ...
    def command_rates(self, body_rates_frd_rad_s, thrust_norm) -> None: ...
    def command_position(self, pos_ned_m, vel_ned_m_s=None, yaw_rad=None,
                         max_speed_m_s=None) -> None: ...
    def command_velocity(self, vel_ned_m_s, yaw_rad=None) -> None: ...
    def command_arm(self, joints_rad) -> None: ...


@dataclass(frozen=True)
class Outgoing:
    """Something to send: a message object, or the id of a telemetry message to build.

    ``to`` is "origin" (the link the request came on) or "all" (every link).
    """

    msg: mavlink.MAVLink_message | int
    to: str = "origin"


@dataclass(frozen=True)
class _Setpoint:
    kind: str                     # "attitude" | "rates" | "position" | "velocity"
    q: tuple | None = None
    rates: tuple | None = None
    thrust: float | None = None
    pos: tuple | None = None
    vel: tuple | None = None
    yaw: float | None = None


def _statustext(severity: int, text: str) -> mavlink.MAVLink_statustext_message:
    return mavlink.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"))


# --------------------------------------------------------------------------- commander
class Commander:
    """PX4-like mode and arming logic for one vehicle (see the module docstring)."""

    def __init__(self, vehicle: VehicleLike, *, sysid: int = 1, compid: int = 1,
                 hover_thrust_norm: float = 0.5, thr_mdl_fac: float = 0.0,
                 home_ned_m=(0.0, 0.0, 0.0), home_alt_amsl_m: float = 0.0):
        self.vehicle = vehicle
        self.sysid = sysid
        self.compid = compid
        self.params = ParamStore(MAV_SYS_ID=sysid, MPC_THR_HOVER=hover_thrust_norm,
                                 THR_MDL_FAC=thr_mdl_fac)
        self.home_ned_m = np.asarray(home_ned_m, dtype=float)
        self.home_alt_amsl_m = float(home_alt_amsl_m)
        self.armed = False
        self.mode = HOLD
        self.heartbeat_due = True           # send a HEARTBEAT at once (arm/mode change)
        self.failsafe_reason: str | None = None
        self.commands_handled = 0
        self.arm_targets_rad = np.zeros(2)
        self._arm_t = 0.0
        self._taken_off = False
        self._landed_since: float | None = None
        self._hold_target = (np.array(vehicle.pos_ned_m, dtype=float),
                             float(vehicle.euler_ned_rad[2]))
        self._takeoff_target: np.ndarray | None = None
        self._rtl_phase = "return"
        self._sp: _Setpoint | None = None
        self._sp_last_t = -math.inf
        self._sp_stream_start_t = -math.inf
        self._sp_content_since_t = -math.inf
        self._sp_key: tuple | None = None
        self._last_cmd: dict[tuple[int, int], tuple[tuple, float, tuple]] = {}
        self.vehicle.command_idle()

    # ------------------------------------------------------------------ read-outs
    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""
        if self.vehicle.landed:
            if self.armed and self.mode is TAKEOFF:
                return mavlink.MAV_LANDED_STATE_TAKEOFF
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode is LAND or (self.mode is RTL and self._rtl_phase == "land"):
            return mavlink.MAV_LANDED_STATE_LANDING
        if self.mode is TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def base_mode(self) -> int:
        bm = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            bm |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    @property
    def prearm_ok(self) -> bool:
        """SYS_STATUS PREARM_CHECK health: could the vehicle be armed (or is it armed)?"""
        return self.armed or (self.mode not in (LAND, RTL) and bool(self.vehicle.landed))

    @property
    def system_status(self) -> int:
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, self.base_mode,
            self.mode.custom_mode, self.system_status, 3)

    def offboard_stream_ok(self, t_s: float) -> bool:
        """Would OFFBOARD be accepted now (stream at >= 2 Hz for UAM_OF_ENTRY_T, fresh)?"""
        if self._sp is None or t_s - self._sp_last_t > STREAM_MAX_GAP_S:
            return False
        if t_s - self._sp_stream_start_t < self.params["UAM_OF_ENTRY_T"] - 1e-9:
            return False
        return not self._stale(t_s)

    # ------------------------------------------------------------------ messages
    def handle_message(self, msg: mavlink.MAVLink_message, t_s: float) -> list[Outgoing]:
        """Act on one decoded message addressed to us; returns what to send back."""
        typ = msg.get_type()
        if typ == "SET_ATTITUDE_TARGET":
            self._on_attitude_target(msg, t_s)
            return []
        if typ == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_position_target(msg, t_s)
            return []
        if typ == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                 msg.param7)
            return self.handle_command(msg.command, p, t_s, msg.get_srcSystem(),
                                       msg.get_srcComponent())
        if typ == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                 msg.z)
            return self.handle_command(msg.command, p, t_s, msg.get_srcSystem(),
                                       msg.get_srcComponent())
        if typ == "PARAM_REQUEST_LIST":
            return [Outgoing(self.params.param_value(s.name)) for s in self.params.specs]
        if typ == "PARAM_REQUEST_READ":
            return self._on_param_read(msg)
        if typ == "PARAM_SET":
            return self._on_param_set(msg)
        if typ == "SET_MODE":
            # Legacy mode message (no COMMAND_ACK): base_mode + custom_mode.
            main = (msg.custom_mode >> 16) & 0xFF
            sub = (msg.custom_mode >> 24) & 0xFF
            _result, out = self._set_mode(float(msg.base_mode), main, sub, t_s)
            return _wrap(out)
        return []

    def handles(self, msg_type: str) -> bool:
        return msg_type in _HANDLED

    # ------------------------------------------------------------------ commands
    def handle_command(self, command: int, p: tuple, t_s: float, src_sys: int = 0,
                       src_comp: int = 0) -> list[Outgoing]:
        """Execute a COMMAND_LONG/INT and return its COMMAND_ACK (plus any texts).

        MAVSDK resends an unacknowledged command with ``confirmation`` still 0, so a resend is
        recognised by content: the same command and params as the last accepted
        state-changing command from the same source, within DUPLICATE_WINDOW_S, with arming
        and mode unchanged since. It gets ACCEPTED again without running twice (a takeoff
        resend does not move its target). Refused commands simply run again.
        """
        self.commands_handled += 1
        key = (command, tuple(_nan_safe(v) for v in p))
        last = self._last_cmd.get((src_sys, src_comp))
        if (command in _STATEFUL and last is not None and last[0] == key
                and t_s - last[1] <= DUPLICATE_WINDOW_S and last[2] == (self.armed, self.mode)):
            return [Outgoing(self._ack(command, mavlink.MAV_RESULT_ACCEPTED, src_sys,
                                       src_comp))]
        handler = _COMMANDS.get(command)
        if handler is None:
            return [Outgoing(self._ack(command, mavlink.MAV_RESULT_UNSUPPORTED, src_sys,
                                       src_comp))]
        result, extra = handler(self, p, t_s)
        extra = _wrap(extra)
        if command in _STATEFUL:
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self._last_cmd[(src_sys, src_comp)] = (key, t_s, (self.armed, self.mode))
            else:
                self._last_cmd.pop((src_sys, src_comp), None)
        return [Outgoing(self._ack(command, result, src_sys, src_comp)), *extra]

    def _ack(self, command: int, result: int, src_sys: int, src_comp: int):
        return mavlink.MAVLink_command_ack_message(command, result, 0, 0, src_sys, src_comp)

    def _cmd_arm(self, p, t_s):
        if p[0] >= 0.5:
            return self._arm(t_s)
        force = math.isfinite(p[1]) and int(round(p[1])) == FORCE_DISARM_MAGIC
        return self._disarm(t_s, "external command", force=force)

    def _cmd_takeoff(self, p, t_s):
        if not self.armed:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Takeoff denied: disarmed")]
        alt_amsl = p[6]
        pos = np.array(self.vehicle.pos_ned_m, dtype=float)
        if math.isfinite(alt_amsl):
            z = self.home_ned_m[2] - (alt_amsl - self.home_alt_amsl_m)
        else:
            z = self.home_ned_m[2] - self.params["MIS_TAKEOFF_ALT"]
        if not -MAX_TAKEOFF_ALT_M <= z - self.home_ned_m[2] <= 0.0:
            return mavlink.MAV_RESULT_DENIED, [_statustext(
                4, f"Takeoff denied: altitude {self.home_ned_m[2] - z:g} m not in 0..{MAX_TAKEOFF_ALT_M:g}")]
        self._takeoff_target = np.array([pos[0], pos[1], min(z, pos[2])])
        return mavlink.MAV_RESULT_ACCEPTED, self._enter(TAKEOFF, t_s)

    def _cmd_land(self, p, t_s):
        return mavlink.MAV_RESULT_ACCEPTED, self._enter(LAND, t_s)

    def _cmd_rtl(self, p, t_s):
        return mavlink.MAV_RESULT_ACCEPTED, self._enter(RTL, t_s)

    def _cmd_set_mode(self, p, t_s):
        main = int(p[1]) if math.isfinite(p[1]) else 0
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        return self._set_mode(p[0], main, sub, t_s)

    def _cmd_set_actuator(self, p, t_s):
        """MAV_CMD_DO_SET_ACTUATOR: params 1, 2 (of actuator set param7 = 0) drive joints
        1 and 2 to value * ARM_JOINT_RAD_PER_UNIT; NaN leaves a joint as it is."""
        if not (math.isfinite(p[6]) and int(p[6]) == 0):
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Actuator set: only set 0")]
        new = self.arm_targets_rad.copy()
        for j in (0, 1):
            v = p[j]
            if math.isnan(v):
                continue
            if not -1.0 <= v <= 1.0:
                return mavlink.MAV_RESULT_DENIED, [
                    _statustext(4, f"Actuator {j + 1}: {v:g} outside -1..1")]
            new[j] = v * ARM_JOINT_RAD_PER_UNIT
        self.arm_targets_rad = new
        self.vehicle.command_arm(new.copy())
        return mavlink.MAV_RESULT_ACCEPTED, []

    # ------------------------------------------------------------------ arming
    def _arm(self, t_s):
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if self.mode in (LAND, RTL):
            return mavlink.MAV_RESULT_DENIED, [
                _statustext(4, f"Arming denied: {self.mode.name} mode prevents arming")]
        if not self.vehicle.landed:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Arming denied: not landed")]
        if self.mode is OFFBOARD and not self.offboard_stream_ok(t_s):
            return mavlink.MAV_RESULT_DENIED, [
                _statustext(4, "Arming denied: no offboard setpoint stream")]
        self.armed = True
        self._arm_t = t_s
        self._taken_off = False
        self._landed_since = None
        self.heartbeat_due = True
        self._drive()
        return mavlink.MAV_RESULT_ACCEPTED, [Outgoing(_statustext(6, "Armed by external command"),
                                                      "all")]

    def _disarm(self, t_s, why: str, *, force: bool = False):
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not self.vehicle.landed and not force:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Disarming denied: not landed")]
        self.armed = False
        self.heartbeat_due = True
        self._drive()
        return mavlink.MAV_RESULT_ACCEPTED, [Outgoing(_statustext(6, f"Disarmed ({why})"), "all")]

    # ------------------------------------------------------------------ modes
    def _set_mode(self, base_mode: float, main: int, sub: int, t_s: float):
        if not math.isfinite(base_mode) or not (
                int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return mavlink.MAV_RESULT_UNSUPPORTED, [
                _statustext(4, "Mode change: only PX4 custom modes")]
        if main == MAIN_OFFBOARD:
            if not self.offboard_stream_ok(t_s):
                return mavlink.MAV_RESULT_DENIED, [Outgoing(_statustext(
                    4, "Offboard denied: no setpoint stream"), "all")]
            return mavlink.MAV_RESULT_ACCEPTED, self._enter(OFFBOARD, t_s)
        if main == MAIN_POSCTL:
            return mavlink.MAV_RESULT_ACCEPTED, self._enter(POSCTL, t_s)
        if main == MAIN_AUTO:
            if sub == SUB_LOITER:
                return mavlink.MAV_RESULT_ACCEPTED, self._enter(HOLD, t_s)
            if sub == SUB_LAND:
                return mavlink.MAV_RESULT_ACCEPTED, self._enter(LAND, t_s)
            if sub == SUB_RTL:
                return mavlink.MAV_RESULT_ACCEPTED, self._enter(RTL, t_s)
            if sub == SUB_TAKEOFF:
                return self._cmd_takeoff((0, 0, 0, 0, 0, 0, math.nan), t_s)
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, f"Mode AUTO.{sub} not available")]
        if main in _NEEDS_RC:
            return mavlink.MAV_RESULT_DENIED, [
                _statustext(4, f"Mode {_NEEDS_RC[main]} needs RC: not available")]
        return mavlink.MAV_RESULT_DENIED, [_statustext(4, f"Unknown mode {main}.{sub}")]

    def _enter(self, mode: FlightMode, t_s: float) -> list[Outgoing]:
        """Switch mode (idempotent: the same mode keeps its targets)."""
        if mode is self.mode:
            return []
        self.mode = mode
        self.heartbeat_due = True
        v = self.vehicle
        if mode in (HOLD, POSCTL):
            self._hold_target = (np.array(v.pos_ned_m, dtype=float), float(v.euler_ned_rad[2]))
        if mode is RTL:
            self._rtl_phase = "return"
        if mode is OFFBOARD:
            self.failsafe_reason = None
        self._drive()
        return [Outgoing(_statustext(6, f"Mode: {mode.name}"), "all")]

    def _drive(self) -> None:
        """Give the vehicle the command of the current mode and arming state."""
        v = self.vehicle
        if not self.armed:
            v.command_idle()
            return
        mode = self.mode
        if mode is OFFBOARD:
            self._apply_setpoint()
        elif mode in (HOLD, POSCTL):
            if v.landed and not self._taken_off:
                v.command_idle()      # armed on the ground: motors at idle until takeoff
            else:
                pos, yaw = self._hold_target
                v.command_position(pos.copy(), None, yaw)
        elif mode is TAKEOFF:
            v.command_position(self._takeoff_target.copy(), None, float(v.euler_ned_rad[2]))
        elif mode is LAND:
            v.command_velocity(np.array([0.0, 0.0, self.params["MPC_LAND_SPEED"]]),
                               float(v.euler_ned_rad[2]))
        elif mode is RTL:
            if self._rtl_phase == "return":
                z = min(float(v.pos_ned_m[2]), self.home_ned_m[2] - self.params["MIS_TAKEOFF_ALT"])
                target = np.array([self.home_ned_m[0], self.home_ned_m[1], z])
                v.command_position(target, None, float(v.euler_ned_rad[2]))
            else:
                v.command_velocity(np.array([0.0, 0.0, self.params["MPC_LAND_SPEED"]]),
                                   float(v.euler_ned_rad[2]))

    # ------------------------------------------------------------------ setpoints
    def _note_setpoint(self, sp: _Setpoint, key: tuple, t_s: float) -> None:
        if t_s - self._sp_last_t > STREAM_MAX_GAP_S:
            self._sp_stream_start_t = t_s
        if key != self._sp_key:
            self._sp_key = key
            self._sp_content_since_t = t_s
        self._sp_last_t = t_s
        self._sp = sp
        if self.armed and self.mode is OFFBOARD:
            self._apply_setpoint()

    def _on_attitude_target(self, msg, t_s: float) -> None:
        m = msg.type_mask
        thrust = float(msg.thrust)
        if m & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            thrust = self._sp.thrust if (self._sp and self._sp.thrust is not None) else math.nan
        if not math.isfinite(thrust):
            return
        thrust = min(max(thrust, 0.0), 1.0)
        rates = None
        if (m & 7) != 7:
            r = [float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate)]
            for i in range(3):
                if m & (1 << i):
                    r[i] = 0.0
            if not all(math.isfinite(x) for x in r):
                return
            rates = tuple(r)
        if m & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            if rates is None:
                return
            sp = _Setpoint("rates", rates=rates, thrust=thrust)
        else:
            q = np.asarray(msg.q, dtype=float)
            n = float(np.linalg.norm(q))
            if not (math.isfinite(n) and n > 0.5):
                return
            sp = _Setpoint("attitude", q=tuple(q / n), rates=rates, thrust=thrust)
        key = ("att", m, tuple(msg.q), msg.body_roll_rate, msg.body_pitch_rate,
               msg.body_yaw_rate, msg.thrust)
        self._note_setpoint(sp, key, t_s)

    def _on_position_target(self, msg, t_s: float) -> None:
        m = msg.type_mask
        frame = msg.coordinate_frame
        if frame not in _POSITION_FRAMES:
            return
        v = self.vehicle
        pos = vel = None
        if not m & 7:
            pos = np.array([msg.x, msg.y, msg.z], dtype=float)
        if (m & 0x38) != 0x38:
            vel = np.array([0.0 if m & 8 else msg.vx, 0.0 if m & 16 else msg.vy,
                            0.0 if m & 32 else msg.vz], dtype=float)
        if pos is None and vel is None:
            return   # acceleration/force-only setpoints are not supported by the sim
        for arr in (pos, vel):
            if arr is not None and not np.all(np.isfinite(arr)):
                return
        if frame != mavlink.MAV_FRAME_LOCAL_NED:
            c, s = math.cos(v.euler_ned_rad[2]), math.sin(v.euler_ned_rad[2])
            rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            if vel is not None:
                vel = rz @ vel
            if pos is not None and frame in (mavlink.MAV_FRAME_BODY_OFFSET_NED,
                                             mavlink.MAV_FRAME_LOCAL_OFFSET_NED):
                off = rz @ pos if frame == mavlink.MAV_FRAME_BODY_OFFSET_NED else pos
                pos = np.asarray(v.pos_ned_m, dtype=float) + off
        yaw = None if m & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        if yaw is not None and not math.isfinite(yaw):
            yaw = None
        if pos is not None:
            sp = _Setpoint("position", pos=tuple(pos),
                           vel=None if vel is None else tuple(vel), yaw=yaw)
        else:
            sp = _Setpoint("velocity", vel=tuple(vel), yaw=yaw)
        key = ("pos", frame, m, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy,
               msg.afz, msg.yaw, msg.yaw_rate)
        self._note_setpoint(sp, key, t_s)

    def _apply_setpoint(self) -> None:
        sp, v = self._sp, self.vehicle
        if sp is None:
            v.command_idle()
        elif sp.kind == "attitude":
            v.command_attitude(np.array(sp.q), sp.thrust,
                               None if sp.rates is None else np.array(sp.rates))
        elif sp.kind == "rates":
            v.command_rates(np.array(sp.rates), sp.thrust)
        elif sp.kind == "position":
            v.command_position(np.array(sp.pos), None if sp.vel is None else np.array(sp.vel),
                               sp.yaw)
        else:
            v.command_velocity(np.array(sp.vel), sp.yaw)

    def _stale(self, t_s: float) -> bool:
        stale_t = self.params["UAM_OF_STALE_T"]
        return stale_t > 0.0 and t_s - self._sp_content_since_t > stale_t

    # ------------------------------------------------------------------ parameters
    def _on_param_read(self, msg) -> list[Outgoing]:
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                return []
            name = self.params.specs[msg.param_index].name
        if self.params.index_of(name) is None:
            return []      # PX4 does not answer unknown names either
        return [Outgoing(self.params.param_value(name))]

    def _on_param_set(self, msg) -> list[Outgoing]:
        name = _param_name(msg.param_id)
        if self.params.index_of(name) is None:
            return [Outgoing(_statustext(4, f"Param {name[:16]}: unknown"))]
        value = self.params.decode_wire(name, msg.param_value, msg.param_type)
        why = self.params.set(name, value)
        out = [Outgoing(self.params.param_value(name), "all")]
        if why is not None:
            out.append(Outgoing(_statustext(4, why)))
        return out

    # ------------------------------------------------------------------ time
    def update(self, t_s: float) -> list[Outgoing]:
        """Run the timed rules at sim time ``t_s`` (failsafes, mode progress, auto-disarm)."""
        out: list[Outgoing] = []
        v = self.vehicle
        landed = bool(v.landed)
        if self.armed and not landed:
            self._taken_off = True
        if self.mode is OFFBOARD:
            lost = t_s - self._sp_last_t > self.params["COM_OF_LOSS_T"]
            stale = not lost and self._stale(t_s)
            if lost or stale:
                out += self._offboard_failsafe(t_s, "stale" if stale else "lost")
        if self.armed:
            if self.mode is TAKEOFF and abs(v.pos_ned_m[2] - self._takeoff_target[2]) < \
                    TAKEOFF_REACHED_M:
                self._hold_target = (self._takeoff_target.copy(), float(v.euler_ned_rad[2]))
                self.mode = HOLD
                self.heartbeat_due = True
                self._drive()
                out.append(Outgoing(_statustext(6, "Takeoff done: Mode: HOLD"), "all"))
            elif self.mode is RTL and self._rtl_phase == "return":
                d = math.hypot(v.pos_ned_m[0] - self.home_ned_m[0],
                               v.pos_ned_m[1] - self.home_ned_m[1])
                if d < RTL_ARRIVED_M:
                    self._rtl_phase = "land"
                    self._drive()
                    out.append(Outgoing(_statustext(6, "RTL: landing at home"), "all"))
            out += self._auto_disarm(t_s, landed)
        return out

    def _auto_disarm(self, t_s: float, landed: bool) -> list[Outgoing]:
        if not landed:
            self._landed_since = None
            return []
        if not self._taken_off:
            prflt = self.params["COM_DISARM_PRFLT"]
            if prflt > 0.0 and t_s - self._arm_t >= prflt:
                return self._force_disarm("no takeoff")
            return []
        if self._landed_since is None:
            self._landed_since = t_s
        land_t = self.params["COM_DISARM_LAND"]
        if land_t >= 0.0 and t_s - self._landed_since >= land_t:
            return self._force_disarm("landed")
        return []

    def _force_disarm(self, why: str) -> list[Outgoing]:
        self.armed = False
        self.heartbeat_due = True
        self._drive()
        return [Outgoing(_statustext(6, f"Disarmed ({why})"), "all")]

    def _offboard_failsafe(self, t_s: float, what: str) -> list[Outgoing]:
        action = int(self.params["COM_OBL_RC_ACT"])
        mode, label = _LOSS_ACTIONS.get(action, (POSCTL, "Position"))
        if what == "lost":
            reason = f"offboard setpoints lost > {self.params['COM_OF_LOSS_T']:g}s"
        else:
            reason = f"offboard setpoints stale > {self.params['UAM_OF_STALE_T']:g}s"
        self.failsafe_reason = reason
        out = [Outgoing(_statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                    f"Failsafe: {reason}, {label}"), "all")]
        if mode is None:
            # Terminate / Disarm: motors cut wherever the vehicle is (as PX4 does).
            self.mode = HOLD
            self._hold_target = (np.array(self.vehicle.pos_ned_m, dtype=float),
                                 float(self.vehicle.euler_ned_rad[2]))
            out += self._force_disarm("terminated" if action == 6 else "offboard lost")
            return out
        out += self._enter(mode, t_s)
        return out


def _wrap(items) -> list[Outgoing]:
    """Handlers may return bare messages (answered on the origin link) or Outgoing items."""
    return [x if isinstance(x, Outgoing) else Outgoing(x) for x in items]


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")[:16]


def _nan_safe(v: float):
    return "nan" if isinstance(v, float) and math.isnan(v) else v


_COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: Commander._cmd_arm,
    mavlink.MAV_CMD_NAV_TAKEOFF: Commander._cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: Commander._cmd_land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: Commander._cmd_rtl,
    mavlink.MAV_CMD_DO_SET_MODE: Commander._cmd_set_mode,
    mavlink.MAV_CMD_DO_SET_ACTUATOR: Commander._cmd_set_actuator,
}
_STATEFUL = frozenset(_COMMANDS)
_HANDLED = frozenset({"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG",
                      "COMMAND_INT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                      "SET_MODE"})
_POSITION_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                              mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED})
