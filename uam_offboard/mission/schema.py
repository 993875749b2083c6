"""The mission file format: frozen dataclasses, one per YAML mapping, with units, defaults,
ranges and a line of documentation on every key (see docs/missions.md).

Frames and the position rule
----------------------------
All positions are in the paper's z-up world frame (x north, y west, z up), in metres.

* ``safety`` limits (geofence, minimum altitude) are relative to **home** (the take-off
  point on the ground).
* Every position inside ``segments`` is relative to the mission's **start point**
  (``start_pos_m`` = ``(0, 0, takeoff.altitude_m)`` from home): the point the vehicle climbs
  to before the tracking phase. So the paper's trajectories, written for an initial position
  (0, 0, 0), are copied verbatim and flown around the start point.
* Each segment begins where the previous one ended (the first at the start point).

Joint angles are in radians (``_rad``), as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uam_offboard.config import param

__all__ = [
    "CONTROLLERS",
    "Geofence",
    "SafetySpec",
    "TakeoffSpec",
    "SimSpec",
    "WindStepSpec",
    "ArmSpec",
    "ControllerSpec",
    "HoldSpec",
    "WaypointsSpec",
    "PolygonSpec",
    "SpiralSpec",
    "StepsSpec",
    "SEGMENT_TYPES",
    "MissionFile",
    "MAX_MISSION_S",
    "MIN_DURATION_S",
    "MIN_SPEED_M_S",
    "MAX_SEGMENTS",
    "MAX_POINTS",
]

CONTROLLERS = ("cngftsm", "ngftsm", "sm", "smpid")
_BIG_M = 10000.0  # [m] bound on any coordinate (10 km): catches unit mistakes (mm for m)
MAX_MISSION_S = 3600.0  # [s] longest tracking phase: one hour, beyond any multirotor battery
_LONG_S = MAX_MISSION_S  # [s] bound on any single duration
MIN_DURATION_S = 1e-3  # [s] shortest meaningful duration (a quarter of a 250 Hz period)
MIN_SPEED_M_S = 1e-3  # [m/s] slowest meaningful cruise speed (1 mm/s)
MAX_SEGMENTS = 1000  # segments per mission
MAX_POINTS = 1000  # vertices, set-points, durations or keyframes per list


# --------------------------------------------------------------------------- safety
@dataclass(frozen=True)
class Geofence:
    """Where the vehicle may be, relative to home: a vertical cylinder (radius + ceiling)
    or an axis-aligned box. Keys of the other shape are rejected."""

    shape: str = param("cylinder", unit="-", doc="'cylinder' (radius_m, max_altitude_m) or "
                       "'box' (min_m, max_m)", choices=("cylinder", "box"))
    radius_m: float = param(20.0, unit="m", doc="cylinder: largest horizontal distance from "
                            "home", lo=0.5, hi=_BIG_M)
    max_altitude_m: float = param(20.0, unit="m", doc="cylinder: ceiling above home",
                                  lo=0.5, hi=_BIG_M)
    min_m: tuple[float, float, float] | None = param(
        None, unit="m", doc="box: lower corner (x north, y west, z up) from home",
        lo=-_BIG_M, hi=_BIG_M, length=3)
    max_m: tuple[float, float, float] | None = param(
        None, unit="m", doc="box: upper corner (x north, y west, z up) from home",
        lo=-_BIG_M, hi=_BIG_M, length=3)

    def contains(self, pos_m) -> bool:
        """True if the home-relative z-up position ``pos_m`` (3,) is inside (boundary in)."""
        x, y, z = float(pos_m[0]), float(pos_m[1]), float(pos_m[2])
        if self.shape == "box":
            lo, hi = self.min_m, self.max_m
            return (lo[0] <= x <= hi[0]) and (lo[1] <= y <= hi[1]) and (lo[2] <= z <= hi[2])
        return math.hypot(x, y) <= self.radius_m and z <= self.max_altitude_m

    def describe(self) -> str:
        if self.shape == "box":
            return f"box {list(self.min_m)} .. {list(self.max_m)} m from home"
        return f"cylinder radius {self.radius_m:g} m, ceiling {self.max_altitude_m:g} m"


@dataclass(frozen=True)
class SafetySpec:
    """Limits the flying app enforces (and the loader checks the reference against)."""

    geofence: Geofence = param(default_factory=Geofence, unit="-",
                               doc="allowed region, relative to home")
    min_altitude_m: float = param(0.5, unit="m", doc="lowest height above home the tracking "
                                  "reference may reach (ground clearance; 0 = the ground, a "
                                  "limit below it is refused)", lo=0.0, hi=_BIG_M)
    max_tilt_deg: float = param(35.0, unit="deg", doc="largest roll/pitch commanded; the "
                                "reference may not need more", lo=1.0, hi=80.0)
    max_speed_m_s: float = param(2.0, unit="m/s", doc="largest speed of the reference and of "
                                 "the vehicle", lo=0.05, hi=30.0)
    thrust_min_norm: float = param(0.1, unit="-", doc="lowest normalised thrust sent (0..1)",
                                   lo=0.0, hi=1.0)
    thrust_max_norm: float = param(0.9, unit="-", doc="highest normalised thrust sent (0..1)",
                                   lo=0.0, hi=1.0)
    stale_telemetry_s: float = param(0.3, unit="s", doc="telemetry older than this -> hold",
                                     lo=0.01, hi=10.0)
    watchdog_timeout_s: float = param(0.25, unit="s", doc="control loop silent this long -> "
                                      "the watchdog thread commands hold", lo=0.01, hi=10.0)
    link_lost_s: float = param(1.0, unit="s", doc="no message from the vehicle this long -> "
                               "link lost (the vehicle's own failsafe acts)", lo=0.05, hi=60.0)


@dataclass(frozen=True)
class TakeoffSpec:
    """How the start point ``(x, y, altitude_m)`` (from home; ``start_offset_m`` = (x, y),
    default (0, 0)) is reached."""

    altitude_m: float = param(2.0, unit="m", doc="height of the start point above home",
                              lo=0.3, hi=1000.0)
    start_offset_m: tuple[float, float] = param((0.0, 0.0), unit="m", doc="horizontal offset "
                                                "(x north, y west) of the start point from "
                                                "home: the approach flies it after the takeoff",
                                                lo=-_BIG_M, hi=_BIG_M, length=2)
    method: str = param("action", unit="-", doc="'action': PX4's own takeoff to altitude_m, "
                        "then offboard; 'offboard': climb in offboard along a minimum-jerk "
                        "vertical reference (see Mission.approach)",
                        choices=("action", "offboard"))
    climb_speed_m_s: float = param(0.5, unit="m/s", doc="peak speed of the approach to the "
                                   "start point (method 'offboard')", lo=0.05, hi=5.0)
    approach_accel_m_s2: float = param(0.5, unit="m/s^2", doc="peak acceleration of the "
                                       "approach to the start point (after PX4's takeoff: "
                                       "the hand-over; method 'offboard': the climb)",
                                       lo=0.05, hi=10.0)
    reach_tolerance_m: float = param(0.1, unit="m", doc="the start point counts as reached "
                                     "within this distance", lo=0.01, hi=5.0)
    settle_s: float = param(2.0, unit="s", doc="hover at the start point before tracking",
                            lo=0.0, hi=600.0)
    timeout_s: float = param(60.0, unit="s", doc="give up (land) if the start point is not "
                             "reached within this time", lo=1.0, hi=3600.0)


SENSOR_PROFILE_NAMES = ("ideal", "indoor_mocap", "gps_outdoor")   # sim/estimator.py


@dataclass(frozen=True)
class WindStepSpec:
    """One step of the fan schedule: from ``at_s`` on, this gear (and turbulence)."""

    at_s: float = param(unit="s", doc="time of the step, from sim.wind_schedule_from",
                        lo=0.0, hi=_LONG_S)
    gear: int = param(unit="-", doc="fan gear 0 off, 1 first, 2 second", choices=(0, 1, 2))
    turbulence: bool | None = param(None, unit="-", doc="Dryden turbulence during this step "
                                    "(default: sim.turbulence)")


@dataclass(frozen=True)
class SimSpec:
    """Used only by the built-in simulator (``fly --sim``, ``sim``); ignored on a real vehicle.

    The wind is either constant (``wind_gear``, ``turbulence``) or a schedule by time
    (``wind_schedule``; then ``wind_gear``, if given, must be the gear it ends in and is the
    gear the mission's figures are rated for). ``fly --wind G`` replaces either with the
    constant gear G.
    """

    wind_gear: int | None = param(None, unit="-", doc="fan wind of the paper's flight test: "
                                  "0 off, 1 first gear, 2 second gear (with a schedule: its "
                                  "last gear; default 0 / that gear)", choices=(0, 1, 2))
    disturbance: str = param("none", unit="-", doc="'paper': the external disturbances of "
                             "Eq. (39)-(40); 'none'", choices=("paper", "none"))
    seed: int = param(0, unit="-", doc="random seed (gusts, turbulence, sensor noise)",
                      lo=0, hi=2**31 - 1)
    turbulence: bool = param(False, unit="-", doc="add Dryden turbulence to the wind")
    sensors: str = param("indoor_mocap", unit="-", doc="sensor profile of the state the "
                         "simulated PX4 reports: 'ideal' (the truth), 'indoor_mocap' (a "
                         "motion-capture lab feeding EKF2, as the paper's flight test) or "
                         "'gps_outdoor'", choices=SENSOR_PROFILE_NAMES)
    wind_schedule: tuple[WindStepSpec, ...] | None = param(
        None, unit="-", doc="the fan by time: a list of {at_s, gear, turbulence}, times "
        "increasing (calm before the first)")
    wind_schedule_from: str = param("takeoff", unit="-", doc="origin of the schedule's "
                                    "times: 'takeoff' (the first lift-off) or 'start' (sim "
                                    "time 0)", choices=("takeoff", "start"))
    wind_to_azimuth_deg: float = param(90.0, unit="deg", doc="direction the wind blows "
                                       "towards (NED azimuth: 0 north, 90 east)",
                                       lo=-360.0, hi=360.0)

    def __post_init__(self):
        sched = self.wind_schedule
        if sched is None:
            if self.wind_gear is None:
                object.__setattr__(self, "wind_gear", 0)
            return
        if not sched:
            raise ValueError("wind_schedule: expected at least one step (or no wind_schedule)")
        for i in range(1, len(sched)):
            if sched[i].at_s <= sched[i - 1].at_s:
                raise ValueError(f"wind_schedule[{i}].at_s: expected times increasing, got "
                                 f"{sched[i].at_s:g} s after {sched[i - 1].at_s:g} s")
        last = sched[-1].gear
        if self.wind_gear is None:
            object.__setattr__(self, "wind_gear", last)
        elif self.wind_gear != last:
            raise ValueError(f"wind_gear: expected the gear the wind_schedule ends in ({last})"
                             f" or no wind_gear, got {self.wind_gear}")

    def wind_schedule_text(self) -> str | None:
        """The schedule in ``uam-offboard sim --wind-schedule`` form (None: constant wind)."""
        if self.wind_schedule is None:
            return None
        return ",".join(
            f"{st.at_s:g}:{st.gear}"
            f"{'+turb' if (self.turbulence if st.turbulence is None else st.turbulence) else ''}"
            for st in self.wind_schedule)

    def sim_args(self) -> list[str]:
        """``uam-offboard sim`` flags for this section (wind, disturbance, seed, sensors)."""
        args = ["--disturbance", self.disturbance, "--seed", str(self.seed),
                "--sensors", self.sensors, "--wind-direction", f"{self.wind_to_azimuth_deg:g}"]
        text = self.wind_schedule_text()
        if text is None:
            args += ["--wind", str(self.wind_gear)]
            if self.turbulence:
                args.append("--turbulence")
        else:
            args += ["--wind-schedule", text, "--wind-from", self.wind_schedule_from]
        return args


# --------------------------------------------------------------------------- arm, controller
@dataclass(frozen=True)
class ArmSpec:
    """Joint trajectory of the 2-link arm (rad). Keys of other profiles are rejected."""

    profile: str = param("fixed", unit="-", doc="'fixed' (angles_rad), 'paper_swing' "
                         "(amplitude_rad, omega_rad_s, limits_rad) or 'keyframes' "
                         "(times_s, keyframes_rad)",
                         choices=("fixed", "paper_swing", "keyframes"))
    angles_rad: tuple[float, float] = param((0.0, 0.0), unit="rad", doc="fixed: joint angles "
                                            "phi1, phi2", lo=-math.pi, hi=math.pi, length=2)
    amplitude_rad: tuple[float, float] = param((1.0, 1.0), unit="rad", doc="paper_swing: "
                                               "phi1 = a1 sin(omega t), phi2 = a2 cos(omega t)",
                                               lo=0.0, hi=math.pi, length=2)
    omega_rad_s: float = param(0.5, unit="rad/s", doc="paper_swing: angular frequency",
                               lo=0.0, lo_open=True, hi=20.0)
    limits_rad: tuple[float, float] = param((math.pi / 3, math.pi / 6), unit="rad",
                                            doc="paper_swing: phi_i clipped to +-limit_i",
                                            lo=0.0, lo_open=True, hi=math.pi, length=2)
    times_s: tuple[float, ...] | None = param(None, unit="s", doc="keyframes: times (from the "
                                              "start of tracking), increasing", lo=0.0,
                                              hi=_LONG_S, min_len=1, max_len=MAX_POINTS)
    keyframes_rad: tuple[tuple[float, ...], ...] | None = param(
        None, unit="rad", doc="keyframes: [phi1, phi2] at each time; minimum-jerk between "
        "them (the arm is at rest at each keyframe)", lo=-math.pi, hi=math.pi, min_len=1,
        max_len=MAX_POINTS)


@dataclass(frozen=True)
class ControllerSpec:
    """Which control law flies the mission, and its gains (validated by the control library)."""

    name: str = param("cngftsm", unit="-", doc="cngftsm (NGFTSM + RBF), ngftsm, sm or smpid",
                      choices=CONTROLLERS)
    gains: dict = param(default_factory=dict, unit="-", doc="gains of that controller; "
                        "keys and defaults: see the control docs")
    handover: str = param("estimate", unit="-", doc="how the compensator (CNGFTSM's RBF, "
                          "SMPID's integrator) starts when offboard takes over from PX4's "
                          "hold: 'estimate' = preloaded with the disturbance PX4's hold is "
                          "fighting (tilt and drift during the pre-stream), 'zero' = from "
                          "zero as in the paper", choices=("estimate", "zero"))
    attitude_lead_s: float = param(0.0, unit="s", doc="lead of the attitude setpoint sent "
                                   "to PX4, Phi_d + lead dPhi_d/dt, for the lag of PX4's "
                                   "attitude loop (0: none; the sim's loop: 0.1)",
                                   lo=0.0, hi=0.5)


# --------------------------------------------------------------------------- segments
_POINTS_DOC = "list of [x, y, z] points from the start point"


@dataclass(frozen=True)
class HoldSpec:
    """Stay at a point. Without ``position_m``: where the previous segment ended."""

    type: str = param(unit="-", doc="'hold'", choices=("hold",))
    duration_s: float = param(unit="s", doc="how long", lo=MIN_DURATION_S, hi=_LONG_S)
    position_m: tuple[float, float, float] | None = param(
        None, unit="m", doc="point to hold, from the start point (a different point than the "
        "current one is a step, see smoothing_s)", lo=-_BIG_M, hi=_BIG_M, length=3)
    smoothing_s: float = param(0.0, unit="s", doc="replace a step to position_m by a "
                               "minimum-jerk move of this duration (0: a step)",
                               lo=0.0, hi=_LONG_S)


@dataclass(frozen=True)
class WaypointsSpec:
    """Visit points in order, each leg a straight line from rest to rest."""

    type: str = param(unit="-", doc="'waypoints'", choices=("waypoints",))
    vertices_m: tuple[tuple[float, ...], ...] = param(
        unit="m", doc=_POINTS_DOC + " to visit after the segment's start (one leg each)",
        lo=-_BIG_M, hi=_BIG_M, min_len=1, max_len=MAX_POINTS)
    speed_m_s: float | None = param(None, unit="m/s", doc="cruise speed of every leg (smooth "
                                    "trapezoid); give this or durations_s", lo=MIN_SPEED_M_S,
                                    hi=30.0)
    accel_m_s2: float = param(0.5, unit="m/s^2", doc="peak acceleration of the speed ramps "
                              "(with speed_m_s)", lo=0.01, hi=20.0)
    durations_s: tuple[float, ...] | None = param(
        None, unit="s", doc="duration of each leg (minimum-jerk); give this or speed_m_s",
        lo=MIN_DURATION_S, hi=_LONG_S, min_len=1, max_len=MAX_POINTS)


@dataclass(frozen=True)
class PolygonSpec:
    """Fly around a closed polygon: start point -> vertex 0 (if different), then
    vertex 0 -> 1 -> ... -> n-1 -> 0, ``laps`` times, each side from rest to rest."""

    type: str = param(unit="-", doc="'polygon'", choices=("polygon",))
    vertices_m: tuple[tuple[float, ...], ...] = param(
        unit="m", doc=_POINTS_DOC + " (>= 3 corners, not collinear)", lo=-_BIG_M, hi=_BIG_M,
        max_len=MAX_POINTS)
    speed_m_s: float | None = param(None, unit="m/s", doc="cruise speed of every side (smooth "
                                    "trapezoid); give this or durations_s", lo=MIN_SPEED_M_S,
                                    hi=30.0)
    accel_m_s2: float = param(0.5, unit="m/s^2", doc="peak acceleration of the speed ramps "
                              "(with speed_m_s)", lo=0.01, hi=20.0)
    durations_s: tuple[float, ...] | None = param(
        None, unit="s", doc="duration of each side, one per vertex (minimum-jerk); give this "
        "or speed_m_s", lo=MIN_DURATION_S, hi=_LONG_S, min_len=1, max_len=MAX_POINTS)
    laps: int = param(1, unit="-", doc="how many times around", lo=1, hi=1000)


@dataclass(frozen=True)
class SpiralSpec:
    """The paper's spiral (Section 5.3) x = c_x + r sin(omega w + phase),
    y = c_y + r cos(omega w + phase), z = c_z + climb w, with w the spiral's clock."""

    type: str = param(unit="-", doc="'spiral'", choices=("spiral",))
    duration_s: float = param(unit="s", doc="how long (ramps included)", lo=MIN_DURATION_S,
                              hi=_LONG_S)
    radius_m: float = param(0.5, unit="m", doc="radius r", lo=1e-3, hi=_BIG_M)
    omega_rad_s: float = param(1.0, unit="rad/s", doc="angular rate (negative: the other way)",
                               lo=-20.0, hi=20.0)
    climb_m_s: float = param(0.5, unit="m/s", doc="vertical rate (negative: descend)",
                             lo=-10.0, hi=10.0)
    phase_rad: float = param(0.0, unit="rad", doc="angle at w = 0", lo=-2 * math.pi,
                             hi=2 * math.pi)
    center_m: tuple[float, float, float] | None = param(
        None, unit="m", doc="centre at w = 0, from the start point; omitted: placed so that "
        "the spiral begins where the previous segment ended", lo=-_BIG_M, hi=_BIG_M, length=3)
    ramp_s: float = param(0.0, unit="s", doc="smooth start and stop: the clock's rate rises "
                          "0 -> 1 over ramp_s and falls back over the last ramp_s (0: the "
                          "paper's w = t, which starts and stops moving)", lo=0.0, hi=_LONG_S)


@dataclass(frozen=True)
class StepsSpec:
    """Piecewise-constant set-points (the paper's square, Eq. (41)): set-point i is commanded
    for t in (T_i, T_i + durations_s[i]] from the segment start (T_0 = 0)."""

    type: str = param(unit="-", doc="'steps'", choices=("steps",))
    setpoints_m: tuple[tuple[float, ...], ...] = param(
        unit="m", doc=_POINTS_DOC, lo=-_BIG_M, hi=_BIG_M, min_len=1, max_len=MAX_POINTS)
    durations_s: tuple[float, ...] = param(unit="s", doc="how long each set-point is held",
                                           lo=MIN_DURATION_S, hi=_LONG_S, min_len=1,
                                           max_len=MAX_POINTS)
    smoothing_s: float = param(0.0, unit="s", doc="replace each step by a minimum-jerk move "
                               "of this duration starting at the step time (0: true steps, "
                               "not flyable)", lo=0.0, hi=_LONG_S)


SEGMENT_TYPES: dict[str, type] = {
    "hold": HoldSpec,
    "waypoints": WaypointsSpec,
    "polygon": PolygonSpec,
    "spiral": SpiralSpec,
    "steps": StepsSpec,
}


# --------------------------------------------------------------------------- the file
@dataclass(frozen=True)
class MissionFile:
    """Top level of a mission file."""

    segments: tuple[dict, ...] = param(unit="-", doc="the tracking phase: a list of "
                                       "segments, each a mapping with a 'type'",
                                       max_len=MAX_SEGMENTS)
    name: str = param("", unit="-", doc="short name (default: the file name)", max_len=100)
    description: str = param("", unit="-", doc="one or two lines shown by check",
                             max_len=1000)
    yaw_rad: float = param(0.0, unit="rad", doc="heading held during the mission (z-up: "
                           "0 = north, positive towards west)", lo=-math.pi, hi=math.pi)
    loop_rate_hz: float = param(100.0, unit="Hz", doc="control loop rate", lo=10.0, hi=250.0)
    arm: ArmSpec = param(default_factory=ArmSpec, unit="-", doc="joint trajectory")
    controller: ControllerSpec = param(default_factory=ControllerSpec, unit="-",
                                       doc="control law and gains")
    safety: SafetySpec = param(default_factory=SafetySpec, unit="-", doc="limits")
    takeoff: TakeoffSpec = param(default_factory=TakeoffSpec, unit="-",
                                 doc="reaching the start point")
    sim: SimSpec = param(default_factory=SimSpec, unit="-", doc="built-in simulator only")


# keys that belong to one shape/profile only (for "used only with ..." errors)
GEOFENCE_KEYS = {"cylinder": ("radius_m", "max_altitude_m"), "box": ("min_m", "max_m")}
ARM_KEYS = {"fixed": ("angles_rad",),
            "paper_swing": ("amplitude_rad", "omega_rad_s", "limits_rad"),
            "keyframes": ("times_s", "keyframes_rad")}
