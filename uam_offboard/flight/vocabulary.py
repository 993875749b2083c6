"""The flight's vocabulary: phases, log flags, how a flight can end, PX4's mode names.

Pure (no I/O). ``uam_offboard.records`` re-exports :class:`Phase` and :class:`Flag` because
the flight log stores their codes (the ``phase`` and ``flags`` columns, names in the meta).
"""

from __future__ import annotations

import enum

__all__ = ["Phase", "Flag", "End", "EXIT_CODES", "exit_code", "px4_mode_name",
           "MODE_OFFBOARD", "MODE_HOLD", "MODE_TAKEOFF", "MODE_LAND", "signal_exit_code",
           "landed_state_name"]


class Phase(enum.IntEnum):
    """Mission phase codes stored in the ``phase`` column (names in events and meta)."""

    UNKNOWN = 0
    PREFLIGHT = 1   # connect, health, parameters
    TAKEOFF = 2     # arming and PX4's takeoff
    TO_START = 3    # pre-stream, hand-over, approach to the mission's start point, settle
    TRACKING = 4    # the mission proper: metrics are computed over this phase
    HOLD = 5        # abnormal end: PX4 Hold before the landing
    LANDING = 6
    LANDED = 7
    PILOT = 8       # the pilot (or PX4's own failsafe) took the vehicle: the app only watches


class Flag(enum.IntFlag):
    """Bits of the ``flags`` column."""

    ARMED = 1
    OFFBOARD = 2
    TELEMETRY_STALE = 4
    CONTROL_INVALID = 8   # the controller returned invalid output; it was not sent
    SAFETY_HOLD = 16
    GEOFENCE = 32
    WATCHDOG = 64
    LINK_LOST = 128
    PILOT_TAKEOVER = 256  # a mode/arm change the app did not command: hands off
    SEND_FAILED = 512     # the setpoint send failed this tick


class End(enum.Enum):
    """How a flight ended: the summary's ``end_kind`` and the exit code of ``fly``."""

    COMPLETED = "completed"                   # tracked the whole mission, landed, disarmed
    FAILSAFE = "failsafe"                     # an app-side rule ended it (hold, land)
    REFUSED = "refused"                       # refused before flight; the vehicle untouched
    PILOT_TAKEOVER = "pilot_takeover"         # a mode/arm change the app did not command
    AUTOPILOT_FAILSAFE = "autopilot_failsafe"  # PX4 changed the mode by its own failsafe
    LOG_INCOMPLETE = "log_incomplete"         # completed, but the flight log lost records
    INTERRUPTED = "interrupted"               # SIGINT/SIGTERM/SIGHUP: hold, land, disarm
    INTERNAL_ERROR = "internal_error"         # an unexpected exception


EXIT_CODES = {End.COMPLETED: 0, End.FAILSAFE: 1, End.REFUSED: 3, End.PILOT_TAKEOVER: 4,
              End.AUTOPILOT_FAILSAFE: 5, End.LOG_INCOMPLETE: 6, End.INTERNAL_ERROR: 70}


def signal_exit_code(signum: int) -> int:
    """128 + the signal number (SIGINT 130, SIGTERM 143, SIGHUP 129)."""
    return 128 + int(signum)


def exit_code(end: End, signum: int | None = None) -> int:
    """The exit code of ``uam-offboard fly`` for ``end`` (docs/flying.md, "Exit codes")."""
    if end is End.INTERRUPTED:
        return signal_exit_code(signum if signum is not None else 2)
    return EXIT_CODES[end]


# PX4 custom modes as MAVSDK names them (Telemetry.FlightMode), custom_mode = main<<16|sub<<24
_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
         8: "RATTITUDE"}
_AUTO = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RETURN_TO_LAUNCH", 6: "LAND",
         8: "FOLLOW_ME", 10: "TAKEOFF"}
MODE_OFFBOARD, MODE_HOLD, MODE_TAKEOFF, MODE_LAND = "OFFBOARD", "HOLD", "TAKEOFF", "LAND"


def px4_mode_name(custom_mode: int) -> str:
    """HEARTBEAT.custom_mode of PX4 -> the MAVSDK flight-mode name ('UNKNOWN' if none)."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    if main == 4:
        return _AUTO.get(sub, "UNKNOWN")
    return _MAIN.get(main, "UNKNOWN")


_LANDED = {0: "UNKNOWN", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKING_OFF", 4: "LANDING"}


def landed_state_name(mav_landed_state: int) -> str:
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE) -> the MAVSDK LandedState name."""
    return _LANDED.get(int(mav_landed_state), "UNKNOWN")
