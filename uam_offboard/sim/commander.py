"""The sim's PX4 look-alike commander: modes, arming, offboard rules, a pilot, failsafes,
parameters.

It decides, from the MAVLink commands, setpoints and sticks it is handed and the vehicle's
read-outs, what drives the vehicle (``SimVehicle.command_*``) and what to answer. It owns no
socket and no clock: every call takes the sim time ``t_s``; answers are returned as
:class:`Outgoing` items (pymavlink message objects, or the id of a telemetry message to
build) for the endpoint to send. That keeps it testable with a recorded vehicle and
scripted times.

PX4 behaviour it mirrors (docs/simulator.md has the table with the PX4 source of each rule):

- custom modes ``main << 16 | sub << 24``; boots in AUTO.LOITER (Hold), disarmed. Mode
  requirements as PX4's ``ModeUtil/mode_requirements.cpp``: MANUAL, STABILIZED, ACRO,
  ALTCTL, POSCTL need manual control (MANUAL_CONTROL within ``COM_RC_LOSS_T``); OFFBOARD
  needs the offboard signal; LAND and RTL prevent arming.
- OFFBOARD signal (``offboardCheck.cpp``): a proof of life (a setpoint PX4 would accept,
  see ``sim/setpoints.py``) younger than ``COM_OF_LOSS_T``. Entry is allowed at once; our
  opt-in ``UAM_OF_ENTRY_T`` > 0 also asks for that long a stream at >= 2 Hz. Loss while
  armed: ``COM_OBL_RC_ACT`` through PX4's fallback chain (``failsafe/framework.cpp``
  ``getSelectedAction``): Position -> Altitude -> Stabilized need manual control, else Hold.
- Manual control loss (``failsafe.cpp``): sticks seen while armed, then none for
  ``COM_RC_LOSS_T`` -> ``NAV_RCL_ACT`` (unless ``COM_RCL_EXCEPT`` excepts the mode). Stick
  override (``COM_RC_OVERRIDE``): moving the sticks by ``COM_RC_STICK_OV`` in an auto mode
  (or OFFBOARD with bit 1) switches to POSCTL.
- Our staleness rule (``UAM_OF_STALE_T`` > 0, off by default): a stream whose *content*
  (everything but ``time_boot_ms``) has not changed for that long counts as lost too.
- ``COM_DISARM_PRFLT``: disarm when armed and not taken off for that long (<= 0: off).
  ``COM_DISARM_LAND``: disarm that long after landing (< 0: off).
- disarming in the air needs the force code 21196 (kill); MAV_CMD_DO_FLIGHTTERMINATION
  cuts the motors and blocks arming until the sim restarts, as PX4's termination does.
"""

from __future__ import annotations

import itertools
import math
import os
import struct
from dataclasses import dataclass
from typing import Protocol

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from uam_offboard.rotations import R_to_quat  # noqa: E402
from uam_offboard.sim.battery import LABEL as BAT_LABEL  # noqa: E402
from uam_offboard.sim.battery import WARNING_CRITICAL, WARNING_EMERGENCY, Battery  # noqa: E402
from uam_offboard.sim.geofence import Fence, fence_from_items  # noqa: E402
from uam_offboard.sim.mission import MissionProtocol  # noqa: E402
from uam_offboard.sim.setpoints import (  # noqa: E402
    Refused,
    Setpoint,
    attitude_target,
    parse_attitude_target,
    parse_position_target_global,
    parse_position_target_local,
)
from uam_offboard.sim.sticks import G_M_S2, Sticks  # noqa: E402

__all__ = [
    "Commander", "FlightMode", "Outgoing", "ParamSpec", "ParamStore", "PARAM_SPECS",
    "ARM_JOINT_RAD_PER_UNIT", "FORCE_DISARM_MAGIC", "VehicleLike", "px4_custom_mode",
    "MODES_BY_NAME",
]

# --------------------------------------------------------------------------- constants
ARM_JOINT_RAD_PER_UNIT = math.pi / 2.0   # MAV_CMD_DO_SET_ACTUATOR value 1.0 -> +90 deg [rad]
FORCE_DISARM_MAGIC = 21196               # MAV_CMD_COMPONENT_ARM_DISARM param2 (PX4, MAVLink)
STREAM_MAX_GAP_S = 0.5                   # >= 2 Hz: a gap longer than this breaks the stream [s]
DUPLICATE_WINDOW_S = 2.5                 # MAVSDK resends an unacked command for 2 s [s]
TAKEOFF_REACHED_M = 0.2                  # |z - z_target| below which takeoff is done [m]
MAX_TAKEOFF_ALT_M = 500.0                # takeoff altitudes above home beyond this: DENIED [m]
_INT32_MAX = 2**31 - 1
TEXT_REPEAT_S = 5.0                      # the same refusal text at most this often [s]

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


MANUAL = FlightMode(MAIN_MANUAL, 0, "MANUAL")
ALTCTL = FlightMode(MAIN_ALTCTL, 0, "ALTCTL")
POSCTL = FlightMode(MAIN_POSCTL, 0, "POSCTL")
HOLD = FlightMode(MAIN_AUTO, SUB_LOITER, "HOLD")
TAKEOFF = FlightMode(MAIN_AUTO, SUB_TAKEOFF, "TAKEOFF")
MISSION = FlightMode(MAIN_AUTO, SUB_MISSION, "MISSION")
RTL = FlightMode(MAIN_AUTO, SUB_RTL, "RTL")
LAND = FlightMode(MAIN_AUTO, SUB_LAND, "LAND")
ACRO = FlightMode(MAIN_ACRO, 0, "ACRO")
OFFBOARD = FlightMode(MAIN_OFFBOARD, 0, "OFFBOARD")
STABILIZED = FlightMode(MAIN_STABILIZED, 0, "STABILIZED")
ORBIT = FlightMode(MAIN_POSCTL, 1, "ORBIT")     # PX4 NAVIGATION_STATE_ORBIT (POSCTL sub 1)
MODES_BY_NAME = {m.name: m for m in (MANUAL, ALTCTL, POSCTL, HOLD, TAKEOFF, MISSION, RTL, LAND,
                                     ACRO, OFFBOARD, STABILIZED, ORBIT)}
# sets: `mode in` hashes once instead of comparing the dataclass with each member
_MANUAL_MODES = frozenset((MANUAL, ALTCTL, POSCTL, ACRO, STABILIZED))   # mode_req_manual_control
_AUTO_MODES = frozenset((HOLD, TAKEOFF, MISSION, RTL, LAND, ORBIT))
_BY_MAIN = {MAIN_MANUAL: MANUAL, MAIN_ALTCTL: ALTCTL, MAIN_POSCTL: POSCTL, MAIN_ACRO: ACRO,
            MAIN_STABILIZED: STABILIZED}
_BY_AUTO_SUB = {SUB_LOITER: HOLD, SUB_RTL: RTL, SUB_LAND: LAND, SUB_MISSION: MISSION}

# COM_OBL_RC_ACT -> PX4 failsafe action (failsafe.cpp fromOffboardLossActParam)
_OBL_ACTIONS = {0: "pos", 1: "alt", 2: "stab", 3: "rtl", 4: "land", 5: "hold",
                6: "terminate", 7: "disarm"}
# NAV_RCL_ACT -> action (failsafe.cpp fromNavDllOrRclActParam); 0 = disabled
_RCL_ACTIONS = {0: None, 1: "hold", 2: "rtl", 3: "land", 5: "terminate", 6: "disarm"}
_MODE_LABEL = {"POSCTL": "Position", "ALTCTL": "Altitude", "STABILIZED": "Stabilized",
               "HOLD": "Hold", "RTL": "Return", "LAND": "Land"}
_ACTION_LABEL = {"pos": "Position", "alt": "Altitude", "stab": "Stabilized", "hold": "Hold",
                 "rtl": "Return", "land": "Land", "terminate": "Terminate", "disarm": "Disarm"}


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
    ParamSpec("BAT1_CAPACITY", "f", 5000.0, 100.0, 100000.0, "mAh", "battery capacity"),
    ParamSpec("BAT1_N_CELLS", "i", 4, 1, 14, "-", "battery cells in series"),
    ParamSpec("BAT1_R_INTERNAL", "f", 0.005, 0.0, 0.2, "Ohm", "battery internal resistance"),
    ParamSpec("BAT1_V_CHARGED", "f", 4.05, 3.6, 4.4, "V", "cell voltage when full"),
    ParamSpec("BAT1_V_EMPTY", "f", 3.6, 2.8, 4.0, "V", "cell voltage when empty"),
    ParamSpec("BAT_CRIT_THR", "f", 0.07, 0.03, 0.5, "norm", "critical battery level"),
    ParamSpec("BAT_EMERGEN_THR", "f", 0.05, 0.03, 0.5, "norm", "emergency battery level"),
    ParamSpec("BAT_LOW_THR", "f", 0.15, 0.03, 0.5, "norm", "low battery level (warning)"),
    ParamSpec("COM_LOW_BAT_ACT", "i", 0, 0, 3, "-",
              "low-battery action: 0 warning, 1 Return at critical, 2 Land at critical, "
              "3 Return at critical then Land at emergency"),
    ParamSpec("COM_DISARM_LAND", "f", 2.0, -1.0, 20.0, "s",
              "disarm this long after landing; < 0: never"),
    ParamSpec("COM_DISARM_PRFLT", "f", 10.0, -1.0, 60.0, "s",
              "disarm when armed and not taken off for this long; <= 0: never"),
    ParamSpec("COM_OBL_RC_ACT", "i", 0, 0, 7, "-",
              "offboard-loss action: 0 Position, 1 Altitude, 2 Stabilized (0-2 need manual "
              "control, else Hold), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    ParamSpec("COM_OF_LOSS_T", "f", 1.0, 0.0, 60.0, "s",
              "offboard signal: a setpoint younger than this; older = offboard lost"),
    ParamSpec("COM_RCL_EXCEPT", "i", 0, 0, 7, "-",
              "manual-control loss ignored in: bit 0 Mission, bit 1 Hold and other auto "
              "modes, bit 2 Offboard"),
    ParamSpec("COM_RC_LOSS_T", "f", 0.5, 0.0, 35.0, "s",
              "manual control (MANUAL_CONTROL) missing this long = manual control lost"),
    ParamSpec("COM_RC_OVERRIDE", "i", 1, 0, 3, "-",
              "moving the sticks takes over: bit 0 in auto modes, bit 1 in Offboard"),
    ParamSpec("COM_RC_STICK_OV", "f", 30.0, 5.0, 80.0, "%",
              "stick movement that takes over (COM_RC_OVERRIDE)"),
    ParamSpec("GF_ACTION", "i", 2, 0, 5, "-",
              "geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, "
              "5 Land"),
    ParamSpec("GF_MAX_HOR_DIST", "f", 0.0, 0.0, 10000.0, "m",
              "geofence: at most this far from home horizontally; 0: off"),
    ParamSpec("GF_MAX_VER_DIST", "f", 0.0, 0.0, 10000.0, "m",
              "geofence: at most this high above home; 0: off"),
    ParamSpec("MAV_SYS_ID", "i", 1, 1, 250, "-", "system id of this vehicle", readonly=True),
    ParamSpec("MC_ACRO_P_MAX", "f", 720.0, 0.0, 1800.0, "deg/s", "ACRO: pitch rate at full stick"),
    ParamSpec("MC_ACRO_R_MAX", "f", 720.0, 0.0, 1800.0, "deg/s", "ACRO: roll rate at full stick"),
    ParamSpec("MC_ACRO_Y_MAX", "f", 540.0, 0.0, 1800.0, "deg/s", "ACRO: yaw rate at full stick"),
    ParamSpec("MIS_TAKEOFF_ALT", "f", 2.5, 0.0, 80.0, "m",
              "takeoff altitude above home (MAV_CMD_NAV_TAKEOFF without altitude)"),
    ParamSpec("MPC_HOLD_DZ", "f", 0.1, 0.0, 1.0, "-",
              "stick deadzone: sticks inside it hold position / altitude"),
    ParamSpec("MPC_LAND_SPEED", "f", 0.7, 0.1, 3.0, "m/s", "descent speed of LAND and RTL"),
    ParamSpec("MPC_MANTHR_MIN", "f", 0.08, 0.0, 1.0, "norm",
              "STABILIZED/MANUAL/ACRO: thrust at zero throttle"),
    ParamSpec("MPC_MAN_TILT_MAX", "f", 35.0, 0.0, 90.0, "deg",
              "ALTCTL/STABILIZED: tilt at full stick"),
    ParamSpec("MPC_MAN_Y_MAX", "f", 150.0, 0.0, 400.0, "deg/s", "yaw rate at full yaw stick"),
    ParamSpec("MPC_THR_HOVER", "f", 0.5, 0.05, 0.95, "norm",
              "hover thrust; initialised from the vehicle file's propulsion (reported, "
              "like PX4's estimate: writing it changes only the manual modes' thrust)"),
    ParamSpec("MPC_VEL_MANUAL", "f", 10.0, 0.5, 20.0, "m/s",
              "POSCTL: horizontal speed at full stick"),
    ParamSpec("MPC_Z_P", "f", 1.0, 0.0, 2.0, "1/s", "ALTCTL: altitude hold P gain"),
    ParamSpec("MPC_Z_VEL_I_ACC", "f", 2.0, 0.0, 3.0, "1/s^2", "ALTCTL: climb-rate I gain"),
    ParamSpec("MPC_Z_VEL_MAX_DN", "f", 1.5, 0.5, 4.0, "m/s",
              "POSCTL/ALTCTL: descent rate at zero throttle"),
    ParamSpec("MPC_Z_VEL_MAX_UP", "f", 3.0, 0.5, 8.0, "m/s",
              "POSCTL/ALTCTL: climb rate at full throttle"),
    ParamSpec("MPC_Z_VEL_P_ACC", "f", 4.0, 2.0, 15.0, "1/s", "ALTCTL: climb-rate P gain"),
    ParamSpec("MPC_XY_CRUISE", "f", 5.0, 0.5, 20.0, "m/s",
              "horizontal speed of auto modes (goto/DO_REPOSITION, RTL, missions)"),
    ParamSpec("NAV_ACC_RAD", "f", 2.0, 0.05, 200.0, "m",
              "acceptance radius: a waypoint or home is reached within this"),
    ParamSpec("NAV_DLL_ACT", "i", 0, 0, 6, "-",
              "GCS link-loss action (PX4: 0 Disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, "
              "6 Disarm); reported, not acted on (the sim has no GCS-loss failsafe)"),
    ParamSpec("NAV_RCL_ACT", "i", 2, 0, 6, "-",
              "manual-control loss action: 0 off, 1 Hold, 2 Return, 3 Land, 5 Terminate, "
              "6 Disarm"),
    ParamSpec("RTL_CONE_ANG", "i", 45, 0, 90, "deg",
              "RTL return-altitude cone half angle within RTL_MIN_DIST; 0: no cone"),
    ParamSpec("RTL_DESCEND_ALT", "f", 30.0, 0.0, 500.0, "m",
              "RTL: descend to this above home before landing"),
    ParamSpec("RTL_MIN_DIST", "f", 10.0, 0.5, 100.0, "m",
              "RTL: within this of home the cone lowers the return altitude"),
    ParamSpec("RTL_RETURN_ALT", "f", 60.0, 0.0, 500.0, "m",
              "RTL: return altitude above home (at most; see RTL_CONE_ANG)"),
    ParamSpec("THR_MDL_FAC", "f", 0.0, 0.0, 1.0, "-",
              "thrust model factor rel_thrust = f u^2 + (1-f) u; from the vehicle file"),
    ParamSpec("UAM_BAT_FLIGHT_S", "f", 1200.0, 10.0, 36000.0, "s",
              "ours: a full battery lasts this long at hover thrust (drain is proportional "
              "to the thrust, armed only)"),
    ParamSpec("UAM_BAT_START", "f", 1.0, 0.0, 1.0, "norm",
              "ours: the battery's charge; writing it sets the charge now (a test knob)"),
    ParamSpec("UAM_OF_ENTRY_T", "f", 0.0, 0.0, 10.0, "s",
              "ours, opt-in: setpoints must also have streamed at >= 2 Hz this long before "
              "OFFBOARD is accepted; 0 (default, PX4): one recent setpoint suffices"),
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


#: every ParamStore's version is drawn from here: unique across stores, so a cache keyed on
#: it notices a changed value and a swapped store alike
_PARAM_VERSIONS = itertools.count(1)


class ParamStore:
    """The parameter table with PX4's byte-wise encoding of int params over MAVLink.

    ``version`` changes with every value set (the commander keeps the numbers its per-tick
    rules read in a view refreshed when it changes)."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAM_SPECS, **initial: float):
        self.version = next(_PARAM_VERSIONS)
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
        self.version = next(_PARAM_VERSIONS)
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


def _statustext(severity: int, text: str) -> mavlink.MAVLink_statustext_message:
    return mavlink.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"))


def _quat_ned(vehicle) -> np.ndarray:
    q = getattr(vehicle, "q_ned", None)
    if q is not None:
        return np.asarray(q, dtype=float)
    r, p, y = (float(x) for x in vehicle.euler_ned_rad)
    from uam_offboard.rotations import euler_zyx_to_quat
    return euler_zyx_to_quat(r, p, y)


def attitude_from_acceleration(acc_ned_m_s2, yaw_rad: float, hover_thrust_norm: float):
    """PX4 ``PositionControl`` for an acceleration-only setpoint: the thrust along the
    specific force (a - g), the heading ``yaw_rad`` (``bodyzToAttitude``), the collective
    scaled by the hover thrust (``_accelerationControl``). Returns (q NED <- FRD, thrust)."""
    a = np.nan_to_num(np.asarray(acc_ned_m_s2, dtype=float))
    f = np.array([a[0], a[1], a[2] - G_M_S2])
    n = float(np.linalg.norm(f))
    bz = -f / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])
    xc = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    by = np.cross(bz, xc)
    m = float(np.linalg.norm(by))
    by = by / m if m > 1e-9 else np.array([0.0, 1.0, 0.0])
    bx = np.cross(by, bz)
    q = R_to_quat(np.column_stack([bx, by, bz]))
    return q, min(max(hover_thrust_norm * n / G_M_S2, 0.0), 1.0)


# --------------------------------------------------------------------------- missions
_NAV_POSITION_CMDS = frozenset({mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                                mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LAND,
                                mavlink.MAV_CMD_NAV_TAKEOFF})
_MISSION_CMDS = _NAV_POSITION_CMDS | {mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                      mavlink.MAV_CMD_NAV_DELAY}
_REL_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_ABS_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
NAV_MC_ALT_RAD_M = 0.8     # PX4 NAV_MC_ALT_RAD: vertical acceptance of a waypoint [m]


class _MissionMixin:
    """AUTO.MISSION, the geofence and the mission protocol glue (PX4 navigator
    ``mission.cpp`` / ``mission_block.cpp``, ``geofence.cpp``)."""

    # ------------------------------------------------------------------ protocol
    def _on_mission_message(self, msg, t_s):
        typ = msg.get_type()
        if typ == "MISSION_SET_CURRENT":
            ok = self._set_mission_current(int(msg.seq))
            return [] if not ok else [Outgoing(self.mission_current_message(), "all")]
        outs = _wrap(self.missions.handle(msg, t_s))
        if mavlink.MAV_MISSION_TYPE_FENCE in self.missions.changed:
            self.missions.changed.discard(mavlink.MAV_MISSION_TYPE_FENCE)
            fence, _ = fence_from_items(self.missions.lists[mavlink.MAV_MISSION_TYPE_FENCE],
                                        self.home)
            self.fence = fence or Fence()
            self._fence_breached = False
        if mavlink.MAV_MISSION_TYPE_MISSION in self.missions.changed:
            self.missions.changed.discard(mavlink.MAV_MISSION_TYPE_MISSION)
            self._mis_i, self._mis_done, self._mis_phase = 0, False, "start"
            outs.append(Outgoing(self.mission_current_message(), "all"))
        return outs

    def _validate_upload(self, mission_type, items):
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            _, why = fence_from_items(items, self.home)
            return None if why is None else (mavlink.MAV_MISSION_INVALID, why)
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return None
        for it in items:
            if it.command in _NAV_POSITION_CMDS:
                if it.frame not in _REL_FRAMES + _ABS_FRAMES:
                    return (mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                            f"Mission item {it.seq}: frame {it.frame} unsupported")
            elif it.command not in _MISSION_CMDS and not 176 <= it.command < 300 and \
                    not 500 <= it.command < 3000:
                return (mavlink.MAV_MISSION_UNSUPPORTED,
                        f"Mission item {it.seq}: command {it.command} unsupported")
        return None

    def _set_mission_current(self, seq: int) -> bool:
        items = self.missions.lists[mavlink.MAV_MISSION_TYPE_MISSION]
        if not 0 <= seq < max(len(items), 1):
            return False
        self._mis_i, self._mis_done, self._mis_phase = seq, False, "start"
        if self.mode is MISSION:
            self._drive()
        return True

    def _cmd_set_mission_current(self, p, t_s):
        seq = int(p[0]) if math.isfinite(p[0]) else -1
        if not self._set_mission_current(seq):
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, [Outgoing(self.mission_current_message(), "all")]

    def mission_current_message(self):
        items = self.missions.lists[mavlink.MAV_MISSION_TYPE_MISSION]
        n = len(items)
        if n == 0:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self._mis_done:
            state = mavlink.MISSION_STATE_COMPLETE
        elif self.mode is MISSION:
            state = mavlink.MISSION_STATE_ACTIVE
        elif self._mis_i > 0:
            state = mavlink.MISSION_STATE_PAUSED
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        seq = min(self._mis_i, max(n - 1, 0))
        return mavlink.MAVLink_mission_current_message(seq, n, state,
                                                       1 if self.mode is MISSION else 2)

    # ------------------------------------------------------------------ flying it
    def _mission_items(self):
        return self.missions.lists[mavlink.MAV_MISSION_TYPE_MISSION]

    def _mission_begin(self) -> None:
        if self._mis_done or self._mis_i >= len(self._mission_items()):
            self._mis_i, self._mis_done = 0, False
        self._mis_phase = "start"
        self._mis_target = None

    def _item_target(self, it) -> np.ndarray:
        v = self.vehicle
        here = np.asarray(v.pos_ned_m, dtype=float)
        out = here.copy()
        if math.isfinite(it.lat_deg) and math.isfinite(it.lon_deg) and (
                it.lat_deg != 0.0 or it.lon_deg != 0.0):
            out[:2] = self.home.to_local(it.lat_deg, it.lon_deg, self.home.alt_m)[:2]
        if math.isfinite(it.alt_m):
            rel = it.frame in _REL_FRAMES
            out[2] = self.home_ned_m[2] - (it.alt_m if rel else it.alt_m - self.home_alt_amsl_m)
        return out

    def _mission_drive(self) -> None:
        v = self.vehicle
        if self._mis_target is None:
            pos, yaw = np.array(v.pos_ned_m, dtype=float), float(v.euler_ned_rad[2])
            if v.landed and not self._taken_off:
                v.command_idle()
                return
            v.command_position(pos, None, yaw)
            return
        if self._mis_phase == "land":
            self._descend_at(self._mis_target[:2])
            return
        speed = self._mis_speed or self.params["MPC_XY_CRUISE"]
        v.command_position(self._mis_target.copy(), None, self._mis_yaw, speed)

    def _mission_step(self, t_s: float) -> list:
        """Advance AUTO.MISSION: the current item's target, acceptance, hold, next."""
        items = self._mission_items()
        v = self.vehicle
        out: list = []
        for _ in range(len(items) + 1):           # DO items complete at once
            if self._mis_done or self._mis_i >= len(items):
                if not self._mis_done:
                    self._mis_done = True
                    out.append(Outgoing(self.mission_current_message(), "all"))
                    out.append(Outgoing(_statustext(6, "Mission finished, loitering"), "all"))
                    self._mis_target = np.array(v.pos_ned_m, dtype=float)
                    self._mis_phase = "hold"
                    self._drive()
                return out
            it = items[self._mis_i]
            if self._mis_phase == "start":
                done = self._mission_start_item(it, t_s)
                if done is None:
                    # RTL item: the mission is over and the mode changes; PX4 sends no
                    # MISSION_ITEM_REACHED for it (MAVSDK's progress counts on that:
                    # MissionImpl rtl_correction)
                    self._mis_done = True
                    out += self._enter(RTL, t_s)
                    return out + [Outgoing(self.mission_current_message(), "all")]
                if done:
                    out += self._mission_next(it)
                    continue
                self._drive()
                return out
            if self._mission_item_done(it, t_s):
                out += self._mission_next(it)
                continue
            self._drive()
            return out
        return out

    def _mission_start_item(self, it, t_s: float):
        """Set up item ``it``; True = already complete, None = hands over to RTL."""
        v, p = self.vehicle, self.params
        cmd = it.command
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(it.param2) and it.param2 > 0 and int(it.param1) in (0, 1):
                self._mis_speed = float(it.param2)
            return True
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return None
        if cmd not in _NAV_POSITION_CMDS and cmd != mavlink.MAV_CMD_NAV_DELAY:
            return True                           # other DO_* items: accepted, no effect
        if cmd == mavlink.MAV_CMD_NAV_DELAY:
            self._mis_target = np.array(v.pos_ned_m, dtype=float)
            self._mis_hold_until = t_s + max(it.param1, 0.0) if math.isfinite(it.param1) \
                else t_s
            self._mis_phase = "hold"
            return False
        target = self._item_target(it)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            target[:2] = v.pos_ned_m[:2]
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            target[2] = float(v.pos_ned_m[2])     # go there at this altitude, then descend
        if v.landed and cmd != mavlink.MAV_CMD_NAV_LAND:
            # PX4 mission: on the ground, a vertical takeoff first (MIS_TAKEOFF_ALT at least)
            z_min = self.home_ned_m[2] - p["MIS_TAKEOFF_ALT"]
            self._mis_climb_z = min(target[2], z_min)
            self._mis_target = np.array([v.pos_ned_m[0], v.pos_ned_m[1], self._mis_climb_z])
            self._mis_after = target
            self._mis_phase = "takeoff"
        else:
            self._mis_target = target
            self._mis_phase = "goto"
        yaw = it.param4 if cmd == mavlink.MAV_CMD_NAV_WAYPOINT else math.nan
        if math.isfinite(yaw):
            self._mis_yaw = math.radians(yaw)
        else:
            d = target[:2] - np.asarray(v.pos_ned_m[:2], dtype=float)
            self._mis_yaw = math.atan2(d[1], d[0]) if float(np.hypot(*d)) > 1.0 else \
                float(v.euler_ned_rad[2])
        self._taken_off = self._taken_off or not v.landed
        return False

    def _mission_item_done(self, it, t_s: float) -> bool:
        v, p = self.vehicle, self.params
        pos = np.asarray(v.pos_ned_m, dtype=float)
        tgt = self._mis_target
        if self._mis_phase == "takeoff":
            if abs(pos[2] - tgt[2]) < 0.3:
                if it.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                    return True
                self._mis_target = self._mis_after
                self._mis_phase = "goto"
            return False
        if self._mis_phase == "hold":
            return t_s >= self._mis_hold_until
        if self._mis_phase == "land":
            return bool(v.landed)
        acc = it.param2 if it.command == mavlink.MAV_CMD_NAV_WAYPOINT and \
            math.isfinite(it.param2) and it.param2 > 0 else p["NAV_ACC_RAD"]
        if it.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return abs(pos[2] - tgt[2]) < 0.3
        if float(np.hypot(*(pos[:2] - tgt[:2]))) > acc or abs(pos[2] - tgt[2]) > NAV_MC_ALT_RAD_M:
            return False
        if it.command == mavlink.MAV_CMD_NAV_LAND:
            self._mis_phase = "land"
            return False
        hold = it.param1 if it.command in (mavlink.MAV_CMD_NAV_WAYPOINT,
                                           mavlink.MAV_CMD_NAV_LOITER_TIME) else 0.0
        if it.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            hold = math.inf
        if math.isfinite(hold) and hold <= 0:
            return True
        self._mis_hold_until = t_s + (hold if math.isfinite(hold) else math.inf)
        self._mis_phase = "hold"
        return False

    def _mission_next(self, it) -> list:
        self._mis_i += 1
        self._mis_phase = "start"
        return [Outgoing(mavlink.MAVLink_mission_item_reached_message(it.seq), "all"),
                Outgoing(self.mission_current_message(), "all")]

    # ------------------------------------------------------------------ geofence
    def _inside_fence(self) -> bool:
        p = self.params
        pos = np.asarray(self.vehicle.pos_ned_m, dtype=float)
        home = self.home_ned_m
        hor, ver = p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]
        if hor > 0 and float(np.hypot(*(pos[:2] - home[:2]))) > hor:
            return False
        if ver > 0 and home[2] - pos[2] > ver:
            return False
        return self.fence.inside(pos)

    def _geofence_check(self, t_s: float) -> list:
        """PX4 navigator geofence: a breach in the air runs GF_ACTION once (again only
        after the vehicle was back inside)."""
        if not self.armed or self.vehicle.landed:
            return []
        inside = self._inside_fence()
        if inside:
            self._fence_breached = False
            return []
        if self._fence_breached:
            return []
        self._fence_breached = True
        action = int(self.params["GF_ACTION"])
        if action == 0:
            return []
        if action == 1:
            return [Outgoing(_statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                         "Geofence violated: warning"), "all")]
        kind = {2: "hold", 3: "rtl", 4: "terminate", 5: "land"}[action]
        return self._failsafe(kind, "geofence violated", t_s)



# --------------------------------------------------------------------------- commander
class Commander(_MissionMixin):
    """PX4-like mode and arming logic for one vehicle (see the module docstring)."""

    def __init__(self, vehicle: VehicleLike, *, sysid: int = 1, compid: int = 1,
                 hover_thrust_norm: float = 0.5, thr_mdl_fac: float = 0.0,
                 home_ned_m=(0.0, 0.0, 0.0), home_alt_amsl_m: float = 0.0, home=None):
        self.vehicle = vehicle
        self.sysid = sysid
        self.compid = compid
        self.params = ParamStore(MAV_SYS_ID=sysid, MPC_THR_HOVER=hover_thrust_norm,
                                 THR_MDL_FAC=thr_mdl_fac)
        self.home_ned_m = np.asarray(home_ned_m, dtype=float)
        self.home_alt_amsl_m = float(home_alt_amsl_m)
        if home is None:
            from uam_offboard.sim.endpoint import Home
            home = Home(alt_m=self.home_alt_amsl_m)
        self.home = home
        self.armed = False
        self.mode = HOLD
        self.heartbeat_due = True           # send a HEARTBEAT at once (arm/mode change)
        self.failsafe_reason: str | None = None
        self.commands_handled = 0
        self.setpoints_refused = 0
        self.arm_targets_rad = np.zeros(2)
        self.sticks = Sticks()
        self.terminated = False
        self._t = 0.0
        self._arm_t = 0.0
        self._taken_off = False
        self._landed_since: float | None = None
        self._hold_target = (np.array(vehicle.pos_ned_m, dtype=float),
                             float(vehicle.euler_ned_rad[2]))
        self._takeoff_target: np.ndarray | None = None
        self._rtl_phase = "climb"
        self._rtl_alt_z = 0.0                  # RTL return altitude (NED z)
        self._hold_speed: float | None = None  # DO_REPOSITION / DO_CHANGE_SPEED cap
        self._land_xy: np.ndarray | None = None
        self._orbit: dict | None = None
        self._cmd_frame: int | None = None
        self.missions = MissionProtocol(self._validate_upload)
        self.battery = Battery()
        self.fence = Fence()
        self._fence_breached = False
        self._mis_i = 0                        # current mission item
        self._mis_phase = "start"
        self._mis_hold_until = 0.0
        self._mis_speed: float | None = None
        self._mis_target: np.ndarray | None = None
        self._mis_yaw: float | None = None
        self._mis_done = False
        self._mis_climb_z = 0.0
        self._mis_after: np.ndarray | None = None
        self._cmd_is_int = False
        self._sp: Setpoint | None = None
        self._sp_last_t = -math.inf
        self._sp_stream_start_t = -math.inf
        self._sp_content_since_t = -math.inf
        self._sp_key: tuple | None = None
        self._of_yaw: float | None = None      # integrated offboard yaw (yaw-rate setpoints)
        self._of_yaw_t = 0.0
        self._rc_required = False              # sticks seen while armed: their loss acts
        self._stick_ref = None                 # sticks when an auto mode began (override)
        self._texts_t: dict[str, float] = {}
        self._last_cmd: dict[tuple[int, int], tuple[tuple, float, tuple]] = {}
        # the attitude command after SET_ATTITUDE_TARGET's checks (SimVehicle's; a vehicle
        # without it gets the checked command_attitude)
        self._att_unchecked = getattr(vehicle, "command_attitude_unchecked", None)
        # the parameters update() reads every tick, as of ParamStore.version _pv_version
        self._pv_version = -1
        self._of_loss_t = self._of_stale_t = 0.0
        self._fence_off = False               # no GF_MAX_* cylinder and no fence items
        self._fence_seen: Fence | None = None
        self.vehicle.command_idle()

    # ------------------------------------------------------------------ read-outs
    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""
        return self.landed_state_of(bool(self.vehicle.landed))

    def landed_state_of(self, landed: bool) -> int:
        """:attr:`landed_state` with the land detector's verdict given (a read-out taken
        earlier, e.g. ``SimVehicle.step(..., sample=)``)."""
        if landed:
            if self.armed and self.mode is TAKEOFF:
                return mavlink.MAV_LANDED_STATE_TAKEOFF
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode is LAND or (self.mode is RTL and self._rtl_phase in ("descend", "land")):
            return mavlink.MAV_LANDED_STATE_LANDING
        if self.mode is TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def base_mode(self) -> int:
        """HEARTBEAT.base_mode as PX4's ``get_mavlink_mode_and_state`` (mavlink_main.cpp)."""
        f = mavlink
        bm = f.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            bm |= f.MAV_MODE_FLAG_SAFETY_ARMED
        mode = self.mode
        if mode is ACRO:
            bm |= f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif mode in (MANUAL, STABILIZED, ALTCTL):
            bm |= f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | f.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif mode is POSCTL:
            bm |= (f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | f.MAV_MODE_FLAG_STABILIZE_ENABLED
                   | f.MAV_MODE_FLAG_GUIDED_ENABLED)
        else:   # auto modes and offboard
            bm |= (f.MAV_MODE_FLAG_AUTO_ENABLED | f.MAV_MODE_FLAG_STABILIZE_ENABLED
                   | f.MAV_MODE_FLAG_GUIDED_ENABLED)
        return bm

    @property
    def prearm_ok(self) -> bool:
        """SYS_STATUS PREARM_CHECK health: could the vehicle be armed (or is it armed)?"""
        return self.armed or (self._arm_refusal(self._t) is None)

    @property
    def system_status(self) -> int:
        if self.terminated:
            return mavlink.MAV_STATE_FLIGHT_TERMINATION
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, self.base_mode,
            self.mode.custom_mode, self.system_status, 3)

    def offboard_stream_ok(self, t_s: float) -> bool:
        """The offboard signal (PX4 offboardCheck.cpp): a proof of life younger than
        COM_OF_LOSS_T (and, opt-in, a >= 2 Hz stream for UAM_OF_ENTRY_T; not stale)."""
        if self._sp is None or not t_s < self._sp_last_t + self.params["COM_OF_LOSS_T"]:
            return False
        entry_t = self.params["UAM_OF_ENTRY_T"]
        if entry_t > 0.0 and (t_s - self._sp_last_t > STREAM_MAX_GAP_S
                              or t_s - self._sp_stream_start_t < entry_t - 1e-9):
            return False
        return not self._stale(t_s)

    def manual_control_ok(self, t_s: float) -> bool:
        """Manual control present: MANUAL_CONTROL within COM_RC_LOSS_T."""
        return self.sticks.present(t_s, self.params["COM_RC_LOSS_T"])

    def mode_can_run(self, mode: FlightMode, t_s: float) -> bool:
        """PX4 modeCanRun for the requirements the sim models."""
        if mode in _MANUAL_MODES:
            return self.manual_control_ok(t_s)
        if mode is OFFBOARD:
            return self.offboard_stream_ok(t_s)
        if mode is MISSION:
            return self.mission_available()
        return True

    def mission_available(self) -> bool:
        return bool(self.missions.lists[mavlink.MAV_MISSION_TYPE_MISSION])

    # ------------------------------------------------------------------ messages
    def handle_message(self, msg: mavlink.MAVLink_message, t_s: float) -> list[Outgoing]:
        """Act on one decoded message addressed to us; returns what to send back."""
        self._t = t_s
        typ = msg.get_type()
        if typ == "SET_ATTITUDE_TARGET":
            return self._on_setpoint(parse_attitude_target(msg), t_s)
        if typ == "SET_POSITION_TARGET_LOCAL_NED":
            return self._on_setpoint(parse_position_target_local(msg, _quat_ned(self.vehicle)),
                                     t_s)
        if typ == "SET_POSITION_TARGET_GLOBAL_INT":
            return self._on_setpoint(parse_position_target_global(msg, self.home), t_s)
        if typ == "MANUAL_CONTROL":
            return self._on_manual_control(msg, t_s)
        if typ.startswith("MISSION_"):
            return self._on_mission_message(msg, t_s)
        if typ == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                 msg.param7)
            return self.handle_command(msg.command, p, t_s, msg.get_srcSystem(),
                                       msg.get_srcComponent())
        if typ == "COMMAND_INT":
            # PX4 handle_message_command_int: x, y are degE7 (param5/6 in degrees)
            # (INT32_MAX: "not given", as NaN in COMMAND_LONG)
            x = math.nan if msg.x == _INT32_MAX else msg.x * 1e-7
            y = math.nan if msg.y == _INT32_MAX else msg.y * 1e-7
            p = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
            return self.handle_command(msg.command, p, t_s, msg.get_srcSystem(),
                                       msg.get_srcComponent(), frame=msg.frame, is_int=True)
        if typ == "PARAM_REQUEST_LIST":
            return [Outgoing(self.params.param_value(s.name)) for s in self.params.specs]
        if typ == "PARAM_REQUEST_READ":
            return self._on_param_read(msg)
        if typ == "PARAM_SET":
            return self._on_param_set(msg)
        if typ == "SET_MODE":
            # PX4 handle_message_set_mode: becomes VEHICLE_CMD_DO_SET_MODE, which the
            # commander answers with a COMMAND_ACK (command 176) like any command.
            main = (msg.custom_mode >> 16) & 0xFF
            sub = (msg.custom_mode >> 24) & 0xFF
            return self.handle_command(mavlink.MAV_CMD_DO_SET_MODE,
                                       (float(msg.base_mode), float(main), float(sub), 0.0, 0.0,
                                        0.0, 0.0), t_s, msg.get_srcSystem(),
                                       msg.get_srcComponent())
        return []

    def handle_attitude_target(self, type_mask: int, q, body_roll_rate: float,
                               body_pitch_rate: float, body_yaw_rate: float, thrust: float,
                               t_s: float, thrust_body=None) -> list[Outgoing]:
        """:meth:`handle_message` of a SET_ATTITUDE_TARGET given as its fields (in process:
        the same rules, ``sim/setpoints.attitude_target``, without a pymavlink object)."""
        self._t = t_s
        return self._on_setpoint(attitude_target(type_mask, q, body_roll_rate, body_pitch_rate,
                                                 body_yaw_rate, thrust, thrust_body), t_s)

    def handles(self, msg_type: str) -> bool:
        return msg_type in _HANDLED

    # ------------------------------------------------------------------ commands
    def handle_command(self, command: int, p: tuple, t_s: float, src_sys: int = 0,
                       src_comp: int = 0, *, frame: int | None = None,
                       is_int: bool = False) -> list[Outgoing]:
        """Execute a COMMAND_LONG/INT and return its COMMAND_ACK (plus any texts).

        MAVSDK resends an unacknowledged command with ``confirmation`` still 0, so a resend is
        recognised by content: the same command and params as the last accepted
        state-changing command from the same source, within DUPLICATE_WINDOW_S, with arming
        and mode unchanged since. It gets ACCEPTED again without running twice (a takeoff
        resend does not move its target). Refused commands simply run again.
        """
        self._t = t_s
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
        self._cmd_frame, self._cmd_is_int = frame, is_int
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
        return self._disarm(t_s, "kill" if force else "external command", force=force)

    def _cmd_terminate(self, p, t_s):
        """MAV_CMD_DO_FLIGHTTERMINATION: param1 > 0.5 cuts the motors for good."""
        if not (math.isfinite(p[0]) and p[0] > 0.5):
            return mavlink.MAV_RESULT_ACCEPTED, []
        return mavlink.MAV_RESULT_ACCEPTED, self._terminate("flight termination command")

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
        main = int(p[1]) if math.isfinite(p[1]) and 0 <= p[1] < 256 else -1
        sub = int(p[2]) if math.isfinite(p[2]) and 0 <= p[2] < 256 else -1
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
    def _arm_refusal(self, t_s: float) -> str | None:
        """Why arming would be refused now (PX4's arming checks the sim models), or None."""
        if self.terminated:
            return "Arming denied: flight terminated"
        if self.mode in (LAND, RTL):
            return f"Arming denied: {self.mode.name} mode prevents arming"
        if not self.vehicle.landed:
            return "Arming denied: not landed"
        if self.mode is OFFBOARD and not self.offboard_stream_ok(t_s):
            return "Arming denied: no offboard setpoint stream"
        if self.mode in _MANUAL_MODES and not self.manual_control_ok(t_s):
            return "Arming denied: no manual control input"
        if self.mode is MISSION and not self.mission_available():
            return "Arming denied: no valid mission"
        if self.battery.warning >= WARNING_CRITICAL:
            return "Arming denied: battery level too low"
        if int(self.params["GF_ACTION"]) > 0 and not self._inside_fence():
            return "Arming denied: vehicle outside geofence"
        return None

    def _arm(self, t_s):
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        why = self._arm_refusal(t_s)
        if why is not None:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, why)]
        self.armed = True
        self._set_home_here()
        self._arm_t = t_s
        self._taken_off = False
        self._landed_since = None
        self._rc_required = self.manual_control_ok(t_s)
        self.heartbeat_due = True
        self.sticks.reset()
        self._drive()
        return mavlink.MAV_RESULT_ACCEPTED, [Outgoing(_statustext(6, "Armed by external command"),
                                                      "all")]

    def _set_home_here(self) -> None:
        """Home = the estimate now, as PX4's Commander::arm calls HomePosition::setHomePosition
        (COM_HOME_EN = 1): home x/y/z is the *estimated* local position (fillLocalHomePos from
        vehicle_local_position) and its altitude the estimated global altitude, so with a
        biased estimate home is the biased point, not the local origin. HOME_POSITION
        (endpoint.Telemetry) reports ``home_ned_m`` and its global form about the local
        origin; takeoff, RTL, mission and fence altitudes above home follow it."""
        self.home_ned_m = np.array(self.vehicle.pos_ned_m, dtype=float)
        self.home_alt_amsl_m = float(self.home.alt_m) - float(self.home_ned_m[2])

    def _disarm(self, t_s, why: str, *, force: bool = False):
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not self.vehicle.landed and not force:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Disarming denied: not landed")]
        return mavlink.MAV_RESULT_ACCEPTED, self._force_disarm(why)

    def _force_disarm(self, why: str) -> list[Outgoing]:
        self.armed = False
        self._rc_required = False
        self.heartbeat_due = True
        self._drive()
        return [Outgoing(_statustext(6, f"Disarmed ({why})"), "all")]

    def _terminate(self, why: str) -> list[Outgoing]:
        self.terminated = True
        out = [Outgoing(_statustext(mavlink.MAV_SEVERITY_EMERGENCY, f"Flight termination: {why}"),
                        "all")]
        if self.armed:
            out += self._force_disarm("terminated")
        self.heartbeat_due = True
        return out

    # ------------------------------------------------------------------ modes
    def _set_mode(self, base_mode: float, main: int, sub: int, t_s: float):
        if not math.isfinite(base_mode) or not 0 <= base_mode < 256:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Mode change: bad base mode")]
        bm = int(base_mode)
        if not bm & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            # PX4 Commander::handle_command DO_SET_MODE without custom mode: the base flags
            if bm & mavlink.MAV_MODE_FLAG_AUTO_ENABLED:
                mode = MISSION
            elif bm & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
                if bm & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED:
                    mode = POSCTL
                elif bm & mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED:
                    mode = STABILIZED
                else:
                    mode = MANUAL
            else:
                return mavlink.MAV_RESULT_UNSUPPORTED, [
                    _statustext(4, "Mode change: no mode in base_mode")]
            return self._request_mode(mode, t_s)
        if main == MAIN_OFFBOARD:
            return self._request_mode(OFFBOARD, t_s)
        if main in _BY_MAIN:
            if main == MAIN_POSCTL and sub not in (0, -1):
                return mavlink.MAV_RESULT_DENIED, [_statustext(4, f"Mode POSCTL.{sub}: not available")]
            return self._request_mode(_BY_MAIN[main], t_s)
        if main == MAIN_AUTO:
            if sub == SUB_TAKEOFF:
                return self._cmd_takeoff((0, 0, 0, 0, 0, 0, math.nan), t_s)
            if sub in _BY_AUTO_SUB:
                return self._request_mode(_BY_AUTO_SUB[sub], t_s)
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, f"Mode AUTO.{sub} not available")]
        return mavlink.MAV_RESULT_DENIED, [_statustext(4, f"Unknown mode {main}.{sub}")]

    def _request_mode(self, mode: FlightMode, t_s: float):
        """A mode change asked for from outside: refused when the mode cannot run."""
        if mode is not self.mode and not self.mode_can_run(mode, t_s):
            if mode is OFFBOARD:
                why = "Offboard denied: no setpoint stream"
            elif mode is MISSION:
                why = "Mission denied: no valid mission"
            else:
                why = f"{mode.name} denied: no manual control input"
            return mavlink.MAV_RESULT_DENIED, [Outgoing(_statustext(4, why), "all")]
        return mavlink.MAV_RESULT_ACCEPTED, self._enter(mode, t_s)

    def _enter(self, mode: FlightMode, t_s: float) -> list[Outgoing]:
        """Switch mode (idempotent: the same mode keeps its targets)."""
        if mode is self.mode:
            return []
        self.mode = mode
        self.heartbeat_due = True
        v = self.vehicle
        if mode is HOLD:
            self._hold_target = (np.array(v.pos_ned_m, dtype=float), float(v.euler_ned_rad[2]))
            self._hold_speed = None
        if mode is LAND:
            self._land_xy = np.array(v.pos_ned_m[:2], dtype=float)
        if mode is MISSION:
            self._mission_begin()
        if mode is RTL:
            self._rtl_start()
        if mode is OFFBOARD:
            self.failsafe_reason = None
            self._of_yaw = None
        if mode in _MANUAL_MODES:
            self.sticks.reset()
        self._stick_ref = self.sticks.last if mode in _AUTO_MODES or mode is OFFBOARD else None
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
            self._apply_setpoint(self._t)
        elif mode in _MANUAL_MODES:
            self._fly_manual(self._t)
        elif mode is HOLD:
            if v.landed and not self._taken_off and self._hold_speed is None:
                v.command_idle()      # armed on the ground: motors at idle until takeoff
            else:
                pos, yaw = self._hold_target
                v.command_position(pos.copy(), None, yaw, self._hold_speed)
        elif mode is ORBIT:
            self._fly_orbit(self._t)
        elif mode is TAKEOFF:
            v.command_position(self._takeoff_target.copy(), None, float(v.euler_ned_rad[2]))
        elif mode is LAND:
            self._descend_at(self._land_xy)
        elif mode is MISSION:
            self._mission_drive()
        elif mode is RTL:
            home, cruise = self.home_ned_m, self.params["MPC_XY_CRUISE"]
            yaw = float(v.euler_ned_rad[2])
            if self._rtl_phase == "climb":
                v.command_position(np.array([v.pos_ned_m[0], v.pos_ned_m[1], self._rtl_alt_z]),
                                   None, yaw, cruise)
            elif self._rtl_phase == "return":
                v.command_position(np.array([home[0], home[1], self._rtl_alt_z]), None, yaw,
                                   cruise)
            elif self._rtl_phase == "descend":
                v.command_position(np.array([home[0], home[1],
                                             home[2] - self.params["RTL_DESCEND_ALT"]]),
                                   None, yaw, cruise)
            else:
                self._descend_at(home[:2])

    def _descend_at(self, xy) -> None:
        """PX4 land: hold the horizontal position, descend at MPC_LAND_SPEED."""
        v = self.vehicle
        if xy is None:
            xy = np.array(v.pos_ned_m[:2], dtype=float)
        v.command_position(np.array([xy[0], xy[1], np.nan]),
                           np.array([np.nan, np.nan, self.params["MPC_LAND_SPEED"]]),
                           float(v.euler_ned_rad[2]))

    # ------------------------------------------------------------------ navigation
    def _rtl_start(self) -> None:
        """PX4 navigator/rtl.cpp calculate_return_alt_from_cone_half_angle (home as the
        destination): the return altitude, then climb -> return -> descend -> land."""
        v, p, home = self.vehicle, self.params, self.home_ned_m
        d = math.hypot(v.pos_ned_m[0] - home[0], v.pos_ned_m[1] - home[1])
        acc_rad = p["NAV_ACC_RAD"]
        ret = p["RTL_RETURN_ALT"]
        cone = p["RTL_CONE_ANG"]
        if cone > 0:
            if d <= acc_rad:
                ret = 2.0 * d
            else:
                if d <= p["RTL_MIN_DIST"]:
                    ret = min(d / math.tan(math.radians(min(max(cone, 1.0), 89.0))), ret)
                ret = max(ret, 2.0 * acc_rad)
        alt_now = home[2] - float(v.pos_ned_m[2])
        self._rtl_alt_z = home[2] - max(ret, alt_now)
        self._rtl_phase = "climb"

    def _rtl_progress(self) -> list[Outgoing]:
        v, home = self.vehicle, self.home_ned_m
        d = math.hypot(v.pos_ned_m[0] - home[0], v.pos_ned_m[1] - home[1])
        phase = self._rtl_phase
        if phase == "climb" and v.pos_ned_m[2] <= self._rtl_alt_z + 0.3:
            self._rtl_phase = "return"
        elif phase == "return" and d < self.params["NAV_ACC_RAD"]:
            above = home[2] - float(v.pos_ned_m[2])
            self._rtl_phase = "descend" if above > self.params["RTL_DESCEND_ALT"] + 0.3 \
                else "land"
        elif phase == "descend" and home[2] - float(v.pos_ned_m[2]) <= \
                self.params["RTL_DESCEND_ALT"] + 0.3:
            self._rtl_phase = "land"
        if self._rtl_phase == phase:
            return []
        self._drive()
        if self._rtl_phase == "land":
            return [Outgoing(_statustext(6, "RTL: landing at home"), "all")]
        return []

    def _global_target(self, p, keep: np.ndarray) -> np.ndarray | None:
        """params 5, 6, 7 of a DO_REPOSITION/DO_ORBIT -> local NED (NaN = keep ``keep``'s
        axis); altitude by the COMMAND_INT frame (relative frames above home, else AMSL)."""
        lat, lon, alt = p[4], p[5], p[6]
        out = keep.copy()
        if math.isfinite(lat) and math.isfinite(lon):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return None
            out[:2] = self.home.to_local(lat, lon, self.home.alt_m)[:2]
        if math.isfinite(alt):
            rel = self._cmd_frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                      mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            out[2] = self.home_ned_m[2] - (alt if rel else alt - self.home_alt_amsl_m)
        if float(np.linalg.norm(out - np.asarray(self.vehicle.pos_ned_m))) > 1e5:
            return None
        return out

    def _cmd_reposition(self, p, t_s):
        """MAV_CMD_DO_REPOSITION (MAVSDK goto_location): Hold at the new position (PX4
        Commander switches to AUTO.LOITER, navigator flies there at param1 or MPC_XY_CRUISE
        with the yaw param4 [rad], NaN = keep)."""
        if not self.armed:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Reposition denied: disarmed")]
        target = self._global_target(p, np.asarray(self.vehicle.pos_ned_m, dtype=float))
        if target is None:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Reposition denied: bad position")]
        if target[2] > self.home_ned_m[2]:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Reposition denied: below home")]
        speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else self.params["MPC_XY_CRUISE"]
        yaw = float(p[3]) if math.isfinite(p[3]) else float(self.vehicle.euler_ned_rad[2])
        out = self._enter(HOLD, t_s) if self.mode is not HOLD else []
        self._hold_target = (target, math.remainder(yaw, 2.0 * math.pi))
        self._hold_speed = float(speed)
        self._taken_off = self._taken_off or not self.vehicle.landed
        self._drive()
        return mavlink.MAV_RESULT_ACCEPTED, out

    def _cmd_change_speed(self, p, t_s):
        """MAV_CMD_DO_CHANGE_SPEED: param1 0/1 (air/ground speed) sets the horizontal speed
        of the running auto mode; -1 (or NaN) keeps it; climb/descent types unsupported."""
        kind, speed = p[0], p[1]
        if not math.isfinite(kind) or int(kind) not in (0, 1):
            return mavlink.MAV_RESULT_UNSUPPORTED, [_statustext(4, "Change speed: only speed type 0 or 1")]
        if not math.isfinite(speed) or speed < 0:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not 0.1 <= speed <= 20.0:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, f"Change speed: {speed:g} m/s out of range")]
        self._hold_speed = float(speed)
        if self._orbit is not None:
            self._orbit["v"] = math.copysign(min(float(speed), 10.0), self._orbit["v"])
        self._drive()
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_orbit(self, p, t_s):
        """MAV_CMD_DO_ORBIT (PX4 FlightTaskOrbit): param1 radius (> 0 clockwise), param2
        tangential speed (NaN: 1 m/s), param3 yaw behaviour (0: front to centre, 1: hold
        yaw, 2 uncontrolled = hold, 3 tangent), params 5-7 centre (NaN: here)."""
        if not self.armed or self.vehicle.landed:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Orbit denied: not flying")]
        r = p[0] if math.isfinite(p[0]) and p[0] != 0 else 1.0
        if not 1.0 <= abs(r) <= 1000.0:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, f"Orbit denied: radius {r:g} m")]
        here = np.asarray(self.vehicle.pos_ned_m, dtype=float)
        centre = self._global_target(p, here)
        if centre is None:
            return mavlink.MAV_RESULT_DENIED, [_statustext(4, "Orbit denied: bad centre")]
        v = p[1] if math.isfinite(p[1]) and p[1] > 0 else 1.0
        v = min(v, 10.0)
        yaw_mode = int(p[2]) if math.isfinite(p[2]) and 0 <= p[2] <= 4 else 0
        if not (math.isfinite(p[4]) and math.isfinite(p[5])) and self._orbit is not None \
                and self.mode is ORBIT:
            centre[:2] = self._orbit["c"][:2]     # MAVLink: NaN = the current centre
        rel = here[:2] - centre[:2]
        theta = math.atan2(rel[1], rel[0]) if float(np.hypot(*rel)) > 1e-6 else 0.0
        self._orbit = {"c": centre, "r": abs(r), "v": math.copysign(v, r), "theta": theta,
                       "t": t_s, "yaw_mode": yaw_mode, "yaw": float(self.vehicle.euler_ned_rad[2])}
        if self.mode is ORBIT:
            self._drive()                       # a new orbit while orbiting: at once
            return mavlink.MAV_RESULT_ACCEPTED, []
        return mavlink.MAV_RESULT_ACCEPTED, self._enter(ORBIT, t_s)

    def _fly_orbit(self, t_s: float) -> None:
        o, v = self._orbit, self.vehicle
        if o is None:
            return
        dt = min(max(t_s - o["t"], 0.0), 0.1)
        o["t"] = t_s
        w = o["v"] / o["r"]                        # clockwise (radius > 0) = theta grows
        o["theta"] = math.remainder(o["theta"] + w * dt, 2.0 * math.pi)
        th, r, c = o["theta"], o["r"], o["c"]
        pos = np.array([c[0] + r * math.cos(th), c[1] + r * math.sin(th), c[2]])
        vel = np.array([-math.sin(th), math.cos(th), 0.0]) * w * r
        if o["yaw_mode"] == 0:
            yaw = math.atan2(c[1] - pos[1], c[0] - pos[0])       # front to the centre
        elif o["yaw_mode"] == 3:
            yaw = math.atan2(vel[1], vel[0])                     # along the tangent
        else:
            yaw = o["yaw"]
        v.command_position(pos, vel, yaw)

    def _fly_manual(self, t_s: float) -> None:
        v, s, p = self.vehicle, self.sticks, self.params
        st = s.last
        if v.landed and not (st is not None and st.throttle > 0.5 + p["MPC_HOLD_DZ"] / 2.0):
            # on the ground: motors at idle until the pilot asks for more than hover
            v.command_idle()
            s.reset()
            return
        mode = self.mode
        if mode is POSCTL:
            s.posctl(v, t_s, p)
        elif mode is ALTCTL:
            s.altctl(v, t_s, p)
        elif mode is ACRO:
            s.acro(v, t_s, p)
        else:
            s.stabilized(v, t_s, p)

    # ------------------------------------------------------------------ sticks
    def _on_manual_control(self, msg, t_s: float) -> list[Outgoing]:
        if getattr(msg, "target", 0) not in (0, self.sysid):
            return []
        st = self.sticks.receive(msg, t_s)
        if self.armed:
            self._rc_required = True
        out: list[Outgoing] = []
        bits = int(self.params["COM_RC_OVERRIDE"])
        if self.armed and not self.vehicle.landed and (
                (self.mode in _AUTO_MODES and bits & 1) or (self.mode is OFFBOARD and bits & 2)):
            ref = self._stick_ref
            if ref is None:
                self._stick_ref = st
            else:
                moved = max(abs(st.pitch - ref.pitch), abs(st.roll - ref.roll),
                            abs(st.yaw - ref.yaw), 2.0 * abs(st.throttle - ref.throttle))
                if moved > p_frac(self.params["COM_RC_STICK_OV"]):
                    out.append(Outgoing(_statustext(6, "Pilot took over using sticks"), "all"))
                    out += self._enter(POSCTL, t_s)
        if self.armed and self.mode in _MANUAL_MODES:
            self._fly_manual(t_s)
        return out

    # ------------------------------------------------------------------ setpoints
    def _on_setpoint(self, got: Setpoint | Refused, t_s: float) -> list[Outgoing]:
        if isinstance(got, Refused):
            self.setpoints_refused += 1
            return self._text_once(got.why, t_s)
        if t_s - self._sp_last_t > STREAM_MAX_GAP_S:
            self._sp_stream_start_t = t_s
        if got.key != self._sp_key:
            self._sp_key = got.key
            self._sp_content_since_t = t_s
        self._sp_last_t = t_s
        prev = self._sp
        self._sp = got
        if got.yaw is not None or prev is None or prev.kind != got.kind:
            self._of_yaw = None
        if self.armed and self.mode is OFFBOARD:
            self._apply_setpoint(t_s)
        return []

    def _text_once(self, why: str, t_s: float) -> list[Outgoing]:
        if not why or t_s - self._texts_t.get(why, -math.inf) < TEXT_REPEAT_S:
            return []
        self._texts_t[why] = t_s
        return [Outgoing(_statustext(mavlink.MAV_SEVERITY_CRITICAL, why))]

    def _offboard_yaw(self, sp: Setpoint, t_s: float) -> float | None:
        """The yaw setpoint: given, or integrated from the yaw rate (PX4 yawspeed), or None
        (keep the heading)."""
        if sp.yaw is not None:
            return sp.yaw
        if sp.yaw_rate is None:
            return None
        if self._of_yaw is None:
            self._of_yaw = float(self.vehicle.euler_ned_rad[2])
            self._of_yaw_t = t_s
        dt = min(max(t_s - self._of_yaw_t, 0.0), 0.1)
        self._of_yaw = math.remainder(self._of_yaw + sp.yaw_rate * dt, 2.0 * math.pi)
        self._of_yaw_t = t_s
        return self._of_yaw

    def _apply_setpoint(self, t_s: float) -> None:
        sp, v = self._sp, self.vehicle
        if sp is None:
            v.command_idle()
        elif sp.kind == "attitude":
            if sp.yaw_rate is None and self._att_unchecked is not None:
                # an attitude Setpoint comes from sim/setpoints.attitude_target only, whose
                # checks are the vehicle's: a finite unit q, a finite thrust in 0..1
                q = sp.q
                self._att_unchecked(q[0], q[1], q[2], q[3], sp.thrust)
            else:
                v.command_attitude(np.array(sp.q), sp.thrust, None if sp.yaw_rate is None
                                   else np.array([0.0, 0.0, sp.yaw_rate]))
        elif sp.kind == "rates":
            v.command_rates(np.array(sp.rates), sp.thrust)
        else:
            yaw = self._offboard_yaw(sp, t_s)
            if sp.pos is not None:
                v.command_position(np.array(sp.pos),
                                   None if sp.vel is None else np.array(sp.vel), yaw)
            elif sp.vel is not None:
                v.command_velocity(np.array(sp.vel), yaw)
            else:
                q, thrust = attitude_from_acceleration(
                    sp.acc, float(v.euler_ned_rad[2]) if yaw is None else yaw,
                    self.params["MPC_THR_HOVER"])
                v.command_attitude(q, thrust)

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
        if why is None and name == "UAM_BAT_START":
            self.battery = Battery(remaining=float(value))
        out = [Outgoing(self.params.param_value(name), "all")]
        if why is not None:
            out.append(Outgoing(_statustext(4, why)))
        return out

    # ------------------------------------------------------------------ time
    def update(self, t_s: float) -> list[Outgoing]:
        """Run the timed rules at sim time ``t_s`` (failsafes, mode progress, auto-disarm).

        Every tick, in this order: the mission protocol's retries, the battery and its
        warnings, manual-control loss, offboard loss and staleness, the manual modes, the
        progress of TAKEOFF/RTL/ORBIT/MISSION, the geofence, auto-disarm. The parameters
        these rules read are taken from a view refreshed when the store's version changes;
        a rule that cannot fire (no sticks seen since arming, no fence) is one test."""
        self._t = t_s
        outs = self.missions.update(t_s)
        out: list[Outgoing] = _wrap(outs) if outs else []
        v = self.vehicle
        landed = bool(v.landed)       # the land detector moves only when the vehicle steps
        if self._pv_version != self.params.version or self.fence is not self._fence_seen:
            self._refresh_param_view()
        armed = self.armed
        if armed and not landed:
            self._taken_off = True
        # disarmed, the battery's drain does not depend on the thrust (Battery.update)
        level = self.battery.update(t_s, armed, float(getattr(v, "thrust_norm", 0.0))
                                    if armed else 0.0, self.params)
        if level is not None:
            out += self._battery_warning(level, t_s)
        if self.armed and self._rc_required:
            out += self._rc_loss(t_s)
        if self.armed and self.mode is OFFBOARD:
            lost = not t_s < self._sp_last_t + self._of_loss_t
            stale_t = self._of_stale_t
            # _stale(t_s), with the view's UAM_OF_STALE_T
            stale = not lost and stale_t > 0.0 and t_s - self._sp_content_since_t > stale_t
            if lost or stale:
                out += self._offboard_failsafe(t_s, "stale" if stale else "lost")
            else:
                sp = self._sp
                if sp is not None and sp.kind == "trajectory" and sp.yaw is None and \
                        sp.yaw_rate is not None:
                    self._apply_setpoint(t_s)      # the yaw keeps turning between messages
        if self.armed and self.mode in _MANUAL_MODES:
            self._fly_manual(t_s)
        if self.armed:
            mode = self.mode
            if mode is TAKEOFF and abs(v.pos_ned_m[2] - self._takeoff_target[2]) < \
                    TAKEOFF_REACHED_M:
                self._hold_target = (self._takeoff_target.copy(), float(v.euler_ned_rad[2]))
                self.mode = HOLD
                self.heartbeat_due = True
                self._drive()
                out.append(Outgoing(_statustext(6, "Takeoff done: Mode: HOLD"), "all"))
            elif mode is RTL:
                out += self._rtl_progress()
            elif mode is ORBIT:
                self._fly_orbit(t_s)
            elif mode is MISSION:
                out += self._mission_step(t_s)
            if self.armed and not landed and self._fence_off:
                self._fence_breached = False     # _geofence_check: always inside
            else:
                out += self._geofence_check(t_s)
            if landed and self.armed:
                out += self._auto_disarm(t_s, landed)
            else:
                self._landed_since = None        # _auto_disarm in the air
        return out

    def _refresh_param_view(self) -> None:
        """The numbers update() reads every tick, from the parameters as they are now."""
        p = self.params
        self._pv_version = p.version
        self._of_loss_t = p["COM_OF_LOSS_T"]
        self._of_stale_t = p["UAM_OF_STALE_T"]
        fence = self.fence
        self._fence_seen = fence
        self._fence_off = (not p["GF_MAX_HOR_DIST"] > 0 and not p["GF_MAX_VER_DIST"] > 0
                           and fence.empty)

    def _auto_disarm(self, t_s: float, landed: bool) -> list[Outgoing]:
        if not landed or not self.armed:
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

    def _battery_warning(self, level: int, t_s: float) -> list[Outgoing]:
        """PX4 failsafe.cpp fromBatteryWarningActParam with COM_LOW_BAT_ACT."""
        pct = self.battery.remaining * 100.0
        out = [Outgoing(_statustext(mavlink.MAV_SEVERITY_CRITICAL if level >= WARNING_CRITICAL
                                    else mavlink.MAV_SEVERITY_WARNING,
                                    f"Battery {BAT_LABEL[level]}: {pct:.0f}% remaining"), "all")]
        if not self.armed or self.vehicle.landed:
            return out
        act = int(self.params["COM_LOW_BAT_ACT"])
        action = None
        if level == WARNING_CRITICAL:
            action = {1: "rtl", 2: "land", 3: "rtl"}.get(act)
        elif level == WARNING_EMERGENCY:
            action = {1: "rtl", 2: "land", 3: "land"}.get(act)
        if action is None:
            return out
        return out + self._failsafe(action, f"battery {BAT_LABEL[level]}", t_s)

    def _rc_loss(self, t_s: float) -> list[Outgoing]:
        """PX4 failsafe.cpp: manual control lost (sticks were there since arming)."""
        if not self._rc_required or self.manual_control_ok(t_s):
            return []
        self._rc_required = False               # once; again only after sticks come back
        except_bits = int(self.params["COM_RCL_EXCEPT"])
        if (self.mode is MISSION and except_bits & 1) or (
                self.mode in _AUTO_MODES and self.mode is not MISSION and except_bits & 2) or (
                self.mode is OFFBOARD and except_bits & 4):
            return []
        action = _RCL_ACTIONS.get(int(self.params["NAV_RCL_ACT"]), "rtl")
        if action is None:
            if self.mode not in _MANUAL_MODES:
                return []
            action = "rtl"                      # the manual mode cannot run: mode fallback
        reason = f"manual control lost > {self.params['COM_RC_LOSS_T']:g}s"
        return self._failsafe(action, reason, t_s)

    def _offboard_failsafe(self, t_s: float, what: str) -> list[Outgoing]:
        action = _OBL_ACTIONS.get(int(self.params["COM_OBL_RC_ACT"]), "pos")
        if what == "lost":
            reason = f"offboard setpoints lost > {self.params['COM_OF_LOSS_T']:g}s"
        else:
            reason = f"offboard setpoints stale > {self.params['UAM_OF_STALE_T']:g}s"
        return self._failsafe(action, reason, t_s)

    def _failsafe(self, action: str, reason: str, t_s: float) -> list[Outgoing]:
        """Run a failsafe action through PX4's fallback chain (framework.cpp
        getSelectedAction): Position -> Altitude -> Stabilized -> Hold."""
        chain = {"pos": (POSCTL, ALTCTL, STABILIZED, HOLD), "alt": (ALTCTL, STABILIZED, HOLD),
                 "stab": (STABILIZED, HOLD), "hold": (HOLD,), "rtl": (RTL,), "land": (LAND,)}
        self.failsafe_reason = reason
        mode = None
        if action in chain:
            mode = next(m for m in chain[action] if self.mode_can_run(m, t_s))
            label = _MODE_LABEL[mode.name]
        else:
            label = _ACTION_LABEL[action]
        out = [Outgoing(_statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                    f"Failsafe: {reason}, {label}"), "all")]
        if mode is None:
            # Terminate / Disarm: motors cut wherever the vehicle is (as PX4 does).
            self.mode = HOLD
            self.heartbeat_due = True
            self._hold_target = (np.array(self.vehicle.pos_ned_m, dtype=float),
                                 float(self.vehicle.euler_ned_rad[2]))
            if action == "terminate":
                return out + self._terminate(reason)
            return out + self._force_disarm("failsafe")
        return out + self._enter(mode, t_s)


def p_frac(percent: float) -> float:
    return float(percent) / 100.0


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
    mavlink.MAV_CMD_DO_FLIGHTTERMINATION: Commander._cmd_terminate,
    mavlink.MAV_CMD_DO_REPOSITION: Commander._cmd_reposition,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: Commander._cmd_change_speed,
    mavlink.MAV_CMD_DO_ORBIT: Commander._cmd_orbit,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: Commander._cmd_set_mission_current,
}
_STATEFUL = frozenset(_COMMANDS)
_HANDLED = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
                      "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                      "MISSION_CLEAR_ALL", "MISSION_ACK", "MISSION_SET_CURRENT",
                      "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
                      "SET_POSITION_TARGET_GLOBAL_INT", "MANUAL_CONTROL", "COMMAND_LONG",
                      "COMMAND_INT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                      "SET_MODE"})

