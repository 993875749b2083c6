"""The sim's run loop: vehicles + commanders + MAVLink links, paced in real time, at a speed
factor, or in lockstep with a client.

Pacing (real time and ``speed``): sim time follows ``speed x`` the monotonic wall clock from
the start, on absolute deadlines. The loop sleeps in ``select()`` on the sockets until the next
telemetry deadline; on every wake it first advances physics (whole ``dt_s`` steps) to the
sim time that corresponds to *now*, then applies the messages that arrived (so they act at
their arrival time, to within one physics step), runs the commander's timed rules and sends
what is due. If the loop falls more than ``max_lag_wall_s`` (default ``MAX_LAG_WALL_S``)
behind its schedule it counts an overrun and re-anchors (the sim then runs slower than asked
instead of bursting to catch up); less far behind, it catches up (physics in
``MAX_CHUNK_SIM_S`` chunks, reading and sending between them). ``fly --sim --speed X`` sets
it to ``CATCH_UP_WALL_S``: its app runs on a free-running X x wall clock, and a sim that
re-anchored would stay behind that clock for good (its telemetry older and older).

Lockstep (``lockstep=True``; deterministic): sim time is decoupled from the wall clock and
advances only in quanta of ``lockstep_quantum_ms`` and only as far as the client on the
offboard link has *released* it, by sending ``SYSTEM_TIME`` with ``time_boot_ms`` = the sim
time (ms) the sim may run to. While it advances, the sim reads no input; at the point where
it stops (the released time, rounded down to a quantum), it applies the queued messages in
arrival order (offboard link, then GCS link) up to and including the next release, and
advances again. Telemetry is scheduled in sim time. So every message a client sends between
two releases takes effect at exactly the same sim time whatever the wall-clock timing, and
with the same seed, vehicle and message sequence the flight is identical, bit for bit.
Without releases the sim stays frozen at its current time (HEARTBEAT still goes out once a
wall second so that clients stay connected; it carries no state that could change a flight).
A release more than ``LOCKSTEP_MAX_RELEASE_S`` ahead is refused (no jump); a long one runs in
``MAX_CHUNK_SIM_S`` pieces, between which the loop reads (into the queue), heartbeats and can
stop (no stall).
GCS-link inputs are only as deterministic as their arrival relative to the releases.

Instances: vehicle i has system id 1 + i, sends offboard telemetry to ``offboard_port + i``
and GCS telemetry to ``gcs_port`` (the same for all, like PX4 SITL), and binds local ports
``offboard_local_port + i`` and ``gcs_local_port + i`` (PX4: 14580 + i, 18570 + i; 0 = any
free port).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

from uam_offboard.config import from_mapping, load_yaml, param
from uam_offboard.errors import ConfigError
from uam_offboard.model.params import UamParams, load_vehicle_file
from uam_offboard.sim.attitude_control import AttitudeControlParams
from uam_offboard.sim.commander import Commander, Outgoing, mavlink
from uam_offboard.sim.endpoint import (
    GCS_STREAMS_HZ,
    ODOMETRY_MODES,
    OFFBOARD_STREAMS_HZ,
    STREAMABLE,
    Home,
    MavlinkLink,
    Telemetry,
)
from uam_offboard.sim.estimator import DEFAULT_SENSOR_PROFILE, SENSOR_PROFILES
from uam_offboard.sim.vehicle import ArmServoParams, PropulsionParams, SimVehicle
from uam_offboard.sim.wind import WIND_SCHEDULE_ORIGINS, WindParams, WindSchedule

__all__ = ["SimConfig", "SimServer", "SimInstance", "MAX_LAG_WALL_S", "CATCH_UP_WALL_S",
           "LOCKSTEP_MAX_RELEASE_S",
           "config_from_mapping", "SimSettings", "load_sim_settings", "SETTINGS_SECTIONS"]

_log = logging.getLogger("uam_offboard.sim")
_REFUSED = (ValueError, TypeError, OverflowError, ArithmeticError, IndexError, struct.error)

MAX_LAG_WALL_S = 0.1        # behind schedule by more than this -> overrun, re-anchor [s]
CATCH_UP_WALL_S = 1.0       # fly --sim --speed: catch up from this far behind [s, wall]
MAX_CHUNK_SIM_S = 0.05      # physics advanced per loop iteration at most [s]
MAX_IDLE_SIM_S = 0.02       # the loop wakes at least this often (timed rules) [s]
HEARTBEAT_WALL_S = 1.0      # HEARTBEAT at least once a wall second (and at 1 Hz sim time) [s]
LOCKSTEP_MAX_RELEASE_S = 10.0  # a lockstep release further ahead than this is refused [s]


#: the parameter sections of a settings file, each laid over the sim's own value
SETTINGS_SECTIONS = ("model", "propulsion", "wind", "attitude_gains", "arm_servo")


@dataclass(frozen=True)
class SimSettings:
    """A settings file of the simulator (``sim --config FILE``, ``fly --sim --sim-config
    FILE``): what its flags cannot say. Every key is optional; a section's keys are laid
    over the value the sim would use without the file, key by key (``model`` and
    ``propulsion`` over the vehicle file's or the paper's, ``wind`` over the defaults with
    the flags' direction, the others over their defaults), so a file names only what differs.
    ``uam-offboard campaign --run K --write-mission`` writes one per run (the truth of the
    draw: model error, motor and servo dynamics, wind, PX4's gains, the app's hover-thrust
    belief, no joint telemetry)."""

    model: UamParams | None = param(None, unit="-", doc="the simulated vehicle's rigid body "
                                    "(vehicle file model: keys), the truth the controller "
                                    "does not know")
    propulsion: PropulsionParams | None = param(None, unit="-", doc="its propulsion "
                                                "(vehicle file propulsion: keys)")
    wind: WindParams | None = param(None, unit="-", doc="fan wind, gusts, Dryden intensity, "
                                    "drag (sim/wind.py WindParams)")
    attitude_gains: AttitudeControlParams | None = param(
        None, unit="-", doc="PX4-like attitude and rate loop gains (MC_* equivalents)")
    arm_servo: ArmServoParams | None = param(None, unit="-", doc="the arm's joint servos")
    mpc_thr_hover: float | None = param(None, unit="-", doc="MPC_THR_HOVER the sim reports "
                                        "(and its own position control uses); default: the "
                                        "propulsion's true hover thrust", lo=0.05, hi=0.95)
    arm_telemetry: bool = param(True, unit="-", doc="send the joint angles and rates "
                                "(NAMED_VALUE_FLOAT ARM_*); false: a vehicle without joint "
                                "encoders")
    odometry: str = param("px4", unit="-", doc="how ODOMETRY is sent: as PX4 >= v1.14 "
                          "(pose and velocity NED), px4-1.13 (velocity in body FRD), "
                          "local-frd (no heading reference), silent (its rate accepted, "
                          "nothing sent), absent (no stream: its rate DENIED)",
                          choices=ODOMETRY_MODES)
    disturbance_from: str = param("start", unit="-", doc="time origin of the Eq. (39)-(40) "
                                  "profile: sim time 0, or the first arming (as a flight in "
                                  "process, which arms at its time 0)",
                                  choices=("start", "arming"))
    file: str = field(default="<none>", init=False, compare=False)
    given: dict = field(default_factory=dict, init=False, compare=False)

    def over(self, section: str, base):
        """``base`` with the keys this file gives in ``section`` (``base`` if none)."""
        keys = self.given.get(section, ())
        if not keys:
            return base
        mine = getattr(self, section)
        try:
            return replace(base, **{k: getattr(mine, k) for k in keys})
        except (TypeError, ValueError) as exc:      # a cross-key rule of the section
            raise ConfigError(self.file, section, str(exc), has_got=False) from None


def load_sim_settings(path: str | Path) -> SimSettings:
    """Read and check a settings file (one :class:`ConfigError` naming the file, the dotted
    key, its line and what was expected)."""
    if not Path(path).is_file():
        raise ConfigError(str(path), None, "settings file not found", has_got=False)
    data, lines = load_yaml(path)
    out = from_mapping(SimSettings, data, file=str(path), lines=lines)
    given = {sec: tuple(data[sec]) for sec in SETTINGS_SECTIONS
             if isinstance(data, dict) and isinstance(data.get(sec), dict)}
    object.__setattr__(out, "file", str(path))
    object.__setattr__(out, "given", given)
    # the cross-key rules against the defaults now (a full check needs the vehicle file)
    base = {"model": UamParams.paper(), "propulsion": PropulsionParams(), "wind": WindParams(),
            "attitude_gains": AttitudeControlParams(), "arm_servo": ArmServoParams()}
    for sec in given:
        out.over(sec, base[sec])
    return out


@dataclass(frozen=True)
class SimConfig:
    """Everything ``uam-offboard sim`` takes (each flag maps to one field)."""

    vehicle_file: str | None = param(None, unit="-", doc="vehicle YAML (model: + propulsion:); "
                                     "default: the paper's vehicle")
    wind_gear: int = param(0, unit="-", doc="fan gear 0 (calm), 1, 2", lo=0, hi=2)
    disturbance: str = param("none", unit="-", doc="Eq. (39)-(40) disturbance profile",
                             choices=("none", "paper"))
    turbulence: bool = param(False, unit="-", doc="Dryden turbulence on top of the wind")
    arm_mode: str = param("servo", unit="-", doc="joints follow DO_SET_ACTUATOR (servo) or "
                          "the paper's swing profile", choices=("servo", "swing"))
    attitude: str = param("px4", unit="-", doc="inner attitude loop: PX4-like (P + rate PID) "
                          "or the paper's Eq. (24)-(25) loop", choices=("px4", "ngftsm", "cngftsm"))
    speed: float = param(1.0, unit="x", doc="sim time runs this many times wall time",
                         lo=0.01, hi=1000.0)
    lockstep: bool = param(False, unit="-", doc="advance only as far as the client releases "
                           "(SYSTEM_TIME); deterministic")
    lockstep_quantum_ms: int = param(4, unit="ms", doc="lockstep time quantum", lo=1, hi=100)
    max_lag_wall_s: float = param(MAX_LAG_WALL_S, unit="s", doc="paced: behind schedule by "
                                  "more than this (wall) the sim re-anchors and runs late; "
                                  "less, it catches up", lo=0.01, hi=10.0)
    instances: int = param(1, unit="-", doc="number of vehicles (sysid 1+i, ports +i)",
                           lo=1, hi=10)
    seed: int = param(0, unit="-", doc="seed of all randomness (instance i uses seed + i)",
                      lo=0, hi=2**31 - 1)
    offboard_port: int = param(14540, unit="-", doc="offboard/API client port (+i)",
                               lo=1, hi=65535)
    gcs_port: int = param(14550, unit="-", doc="GCS client port (all instances)",
                          lo=1, hi=65535)
    offboard_local_port: int = param(14580, unit="-", doc="local offboard port (+i); 0 = any",
                                     lo=0, hi=65535)
    gcs_local_port: int = param(18570, unit="-", doc="local GCS port (+i); 0 = any",
                                lo=0, hi=65535)
    bind: str = param("127.0.0.1", unit="-", doc="address the sockets bind to")
    physics_hz: float = param(1000.0, unit="Hz", doc="physics rate", lo=100.0, hi=10000.0)
    telemetry_hz: float = param(50.0, unit="Hz", doc="rate of the fast offboard streams "
                                "(ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ODOMETRY, "
                                "arm joints)", lo=1.0, hi=1000.0)
    home_lat_deg: float = param(47.397742, unit="deg", doc="home latitude", lo=-90.0, hi=90.0)
    home_lon_deg: float = param(8.545594, unit="deg", doc="home longitude",
                                lo=-180.0, hi=180.0)
    home_alt_m: float = param(488.0, unit="m", doc="home altitude AMSL", lo=-500.0, hi=9000.0)
    duration_s: float | None = param(None, unit="s", doc="stop after this much sim time",
                                     lo=0.0, lo_open=True)
    sensors: str = param(DEFAULT_SENSOR_PROFILE, unit="-", doc="sensor profile of the "
                         "reported state estimate (sim/estimator.py)",
                         choices=tuple(SENSOR_PROFILES))
    wind_schedule: str | None = param(None, unit="-", doc="the fan by time, 'T:GEAR[+turb],"
                                      "...' (T in s from wind_schedule_from); replaces "
                                      "wind_gear and turbulence")
    wind_schedule_from: str = param("takeoff", unit="-", doc="origin of the schedule's "
                                    "times: the first lift-off or sim time 0",
                                    choices=WIND_SCHEDULE_ORIGINS)
    wind_to_azimuth_deg: float = param(90.0, unit="deg", doc="direction the wind blows "
                                       "towards (0 north, 90 east)", lo=-360.0, hi=360.0)
    settings_file: str | None = param(None, unit="-", doc="settings file (SimSettings: the "
                                      "truth's model and propulsion, wind, PX4 gains, servo, "
                                      "MPC_THR_HOVER, joint telemetry)")

    def __post_init__(self):
        if self.lockstep and self.speed != 1.0:
            raise ValueError("speed: --speed has no meaning with --lockstep (lockstep runs as "
                             "fast as the client releases sim time)")
        if self.telemetry_hz > self.physics_hz:
            raise ValueError(f"telemetry_hz: expected at most physics_hz ({self.physics_hz:g}),"
                             f" got {self.telemetry_hz:g}")
        for name in ("offboard_local_port", "gcs_local_port"):
            base = getattr(self, name)
            if base and base + self.instances - 1 > 65535:
                raise ValueError(f"{name}: {base} + {self.instances - 1} instances > 65535")
        if self.offboard_port + self.instances - 1 > 65535:
            raise ValueError("offboard_port: port + instances exceeds 65535")
        if self.wind_schedule is not None:
            WindSchedule.parse(self.wind_schedule, self.wind_schedule_from)  # ValueError

    def vehicle_options(self, settings: SimSettings | None = None) -> dict:
        """The SimVehicle keywords of the estimator and the wind (sensors, schedule,
        direction), and those of a settings file (wind, PX4 gains, servo)."""
        sched = None if self.wind_schedule is None else WindSchedule.parse(
            self.wind_schedule, self.wind_schedule_from)
        wind = WindParams(wind_to_azimuth_deg=self.wind_to_azimuth_deg)
        out = {"sensors": self.sensors, "wind_schedule": sched, "wind": wind}
        if settings is not None:
            out["wind"] = settings.over("wind", wind)
            out["attitude_gains"] = settings.over("attitude_gains", AttitudeControlParams())
            out["arm_servo"] = settings.over("arm_servo", ArmServoParams())
        return out


def config_from_mapping(values: dict, *, file: str = "<command line>") -> SimConfig:
    """A :class:`SimConfig` from flag values, with the project's one-line errors."""
    return from_mapping(SimConfig, values, file=file)


def warm_kernels(cfg: SimConfig, model: UamParams, prop: PropulsionParams,
                 settings: SimSettings | None = None) -> None:
    """Compile (or load from numba's on-disk cache) every physics path before READY.

    On a fresh install the first physics step compiles for ~10 s; done inside the loop it
    would stall heartbeats and MAVSDK clients would time out waiting for health. A throwaway
    vehicle with the same options steps through idle, attitude, rates, position and
    velocity commands and builds its truth once; with a warm cache this takes milliseconds.
    """
    v = SimVehicle(model, prop, dt_s=1.0 / cfg.physics_hz, seed=cfg.seed,
                   wind_gear=cfg.wind_gear, disturbance=cfg.disturbance,
                   turbulence=cfg.turbulence, home_alt_m=cfg.home_alt_m, arm_mode=cfg.arm_mode,
                   attitude_controller=_attitude_loop(cfg.attitude, model),
                   **cfg.vehicle_options(settings))
    v.command_idle()
    v.step(2)
    v.command_attitude((1.0, 0.0, 0.0, 0.0), prop.hover_thrust_norm)
    v.step(2)
    v.command_rates((0.0, 0.0, 0.0), prop.hover_thrust_norm)
    v.step(2)
    v.command_position((0.0, 0.0, -1.0), None, 0.0)
    v.step(2)
    v.command_velocity((0.0, 0.0, 0.5), 0.0)
    v.command_arm((0.1, 0.1))
    v.step(2)
    _ = v.truth


# --------------------------------------------------------------------------- instance
class SimInstance:
    """One vehicle with its commander, its two links and its telemetry."""

    def __init__(self, index: int, cfg: SimConfig, model: UamParams, prop: PropulsionParams,
                 settings: SimSettings | None = None):
        self.index = index
        self.sysid = 1 + index
        self.dt_s = 1.0 / cfg.physics_hz
        self.home = Home(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
        self.vehicle = SimVehicle(model, prop, dt_s=self.dt_s, seed=cfg.seed + index,
                                  wind_gear=cfg.wind_gear, disturbance=cfg.disturbance,
                                  turbulence=cfg.turbulence, home_alt_m=cfg.home_alt_m,
                                  arm_mode=cfg.arm_mode,
                                  attitude_controller=_attitude_loop(cfg.attitude, model),
                                  **cfg.vehicle_options(settings))
        hover = prop.hover_thrust_norm
        if settings is not None and settings.mpc_thr_hover is not None:
            hover = settings.mpc_thr_hover      # what the app is told, not the truth
        # streams a settings file switched off (no joint encoders: no ARM_* values)
        self.suppressed: frozenset[int] = frozenset() if settings is None or \
            settings.arm_telemetry else frozenset({mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT})
        self.odometry = "px4" if settings is None else settings.odometry
        if self.odometry == "absent":        # a vehicle without the stream: none, rate DENIED
            self.suppressed |= {mavlink.MAVLINK_MSG_ID_ODOMETRY}
        # Eq. (39)-(40) from the first arming (a settings file's disturbance_from)
        self._disturbance_at_arming = (settings is not None and cfg.disturbance == "paper"
                                       and settings.disturbance_from == "arming")
        self.commander = Commander(self.vehicle, sysid=self.sysid,
                                   hover_thrust_norm=hover,
                                   thr_mdl_fac=prop.thr_mdl_fac, home_alt_amsl_m=cfg.home_alt_m,
                                   home=self.home)
        local = lambda base: base + index if base else 0  # noqa: E731
        self.links: list[MavlinkLink] = []
        try:
            self.offboard = MavlinkLink(
                "offboard", sysid=self.sysid, bind_addr=cfg.bind,
                local_port=local(cfg.offboard_local_port),
                remote_addr=("127.0.0.1", cfg.offboard_port + index),
                streams_hz=OFFBOARD_STREAMS_HZ(cfg.telemetry_hz))
            self.links.append(self.offboard)
            self.gcs = MavlinkLink(
                "gcs", sysid=self.sysid, bind_addr=cfg.bind, local_port=local(cfg.gcs_local_port),
                remote_addr=("127.0.0.1", cfg.gcs_port), streams_hz=GCS_STREAMS_HZ(cfg.telemetry_hz))
            self.links.append(self.gcs)
        except OSError:
            self.close()
            raise
        self.telemetry = Telemetry(self.vehicle, self.commander, home=self.home,
                                   sysid=self.sysid, links=self.links, odometry=self.odometry)
        self._hb_sim = -math.inf
        self._hb_wall = -math.inf
        # lockstep
        self.allowed_t_s = 0.0
        self.inbox: deque = deque()
        self.releases = 0
        self._logged: set[tuple[str, str]] = set()   # (exception class, where) logged once

    def close(self) -> None:
        for link in self.links:
            link.close()

    @property
    def t_s(self) -> float:
        return self.vehicle.t_s

    # ------------------------------------------------------------------ input
    def receive(self) -> list[tuple[MavlinkLink, object]]:
        out = []
        for link in self.links:
            for msg in link.receive():
                if link.addressed_to_us(msg):
                    out.append((link, msg))
        return out

    def dispatch(self, link: MavlinkLink, msg, t_s: float) -> None:
        """Act on one message; nothing a handler raises ends the loop.

        A well-formed message with values no handler can use (ValueError, TypeError,
        OverflowError, ArithmeticError, IndexError, struct.error) is refused: counted in
        ``rx_rejected``. Any other exception is a sim bug: counted in ``rx_handler_errors``
        and by class in ``handler_errors``, its traceback logged once per class and message
        type (logger ``uam_offboard.sim``, stderr). Both are reported in a STATUSTEXT on the
        link it came on. Only KeyboardInterrupt/SystemExit pass."""
        try:
            self._dispatch(link, msg, t_s)
            if self._disturbance_at_arming and self.commander.armed:
                self._disturbance_at_arming = False
                self.vehicle.start_disturbance(t_s)
        except _REFUSED as exc:
            c = link.counters
            c.rx_rejected += 1
            key = f"{type(exc).__name__} {msg.get_type()}"
            c.rejected[key] = c.rejected.get(key, 0) + 1
            self._report(link, f"Rejected {msg.get_type()}: {type(exc).__name__}")
        except Exception as exc:  # noqa: BLE001 - contained here, counted and logged
            link.counters.rx_handler_errors += 1
            self._contain(link, msg.get_type(), exc, always_report=True)

    def _contain(self, link: MavlinkLink, where: str, exc: Exception, *,
                 always_report: bool = False) -> None:
        """Count an exception by class, log its traceback once per (class, where), report it
        in a STATUSTEXT (every time, or the first time only for the periodic paths)."""
        c = link.counters
        name = type(exc).__name__
        c.handler_errors[name] = c.handler_errors.get(name, 0) + 1
        key = (name, where)
        first = key not in self._logged
        if first:
            self._logged.add(key)
            _log.warning("sim: %s in %s on the %s link (contained; counted in "
                         "handler_errors)", name, where, link.name, exc_info=exc)
        if first or always_report:
            self._report(link, f"Error {name} in {where}", mavlink.MAV_SEVERITY_ERROR)

    @staticmethod
    def _report(link: MavlinkLink, text: str,
                severity: int = mavlink.MAV_SEVERITY_WARNING) -> None:
        try:
            link.send(mavlink.MAVLink_statustext_message(severity,
                                                         text[:50].encode("ascii", "replace")))
        except Exception:  # noqa: BLE001 - a report must not raise out of dispatch
            link.counters.tx_errors += 1

    def _dispatch(self, link: MavlinkLink, msg, t_s: float) -> None:
        typ = msg.get_type()
        if typ in ("COMMAND_LONG", "COMMAND_INT") and msg.command in _LINK_COMMANDS:
            self._link_command(link, msg, t_s)
        elif self.commander.handles(typ):
            outs = self.commander.handle_message(msg, t_s)
            if self.commander.heartbeat_due:
                # the new arming/mode state goes out before the ACK, so a client that sees
                # the ACK already has the state (PX4 sends both at once too)
                self.send_heartbeat(t_s, self._hb_wall)
            self.send_out(outs, link)
        elif typ == "PING":
            if msg.target_system == 0:
                link.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq,
                                                       msg.get_srcSystem(), msg.get_srcComponent()))
        elif typ == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(_timesync_reply(max(1, int(t_s * 1e9)), msg.ts1,
                                          msg.get_srcSystem(), msg.get_srcComponent()))
        elif typ == "HEARTBEAT":
            pass  # a peer's heartbeat only tells us where it is (link.remote)
        else:
            link.counters.rx_unhandled += 1

    def _link_command(self, link: MavlinkLink, msg, t_s: float) -> None:
        cmd = msg.command
        p1, p2 = msg.param1, msg.param2
        result = mavlink.MAV_RESULT_ACCEPTED
        follow = []
        msg_id = int(p1) if math.isfinite(p1) and 0 <= p1 < 2**24 else -1
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if msg_id == mavlink.MAVLINK_MSG_ID_ODOMETRY and self.odometry == "absent" or \
                    not link.streams.set_interval(msg_id, p2, t_s):
                result = mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            if msg_id in STREAMABLE:
                follow.append(mavlink.MAVLink_message_interval_message(
                    msg_id, link.streams.interval_us(msg_id)))
            else:
                result = mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if msg_id in STREAMABLE and msg_id not in self.suppressed:
                follow.extend(self.telemetry.build(msg_id, t_s))
            else:
                result = mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            follow.extend(self.telemetry.build(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, t_s))
        link.send(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent()))
        for m in follow:
            link.send(m)

    def send_out(self, outs: list[Outgoing], origin: MavlinkLink | None) -> None:
        for o in outs:
            msgs = self.telemetry.build(o.msg, self.t_s) if isinstance(o.msg, int) else [o.msg]
            targets = self.links if (o.to == "all" or origin is None) else [origin]
            for link in targets:
                for m in msgs:
                    link.send(m)

    # ------------------------------------------------------------------ output
    def update_and_emit(self, t_s: float, wall_s: float) -> None:
        try:
            outs = self.commander.update(t_s)
        except Exception as exc:  # noqa: BLE001 - a sim bug must not end the loop
            self._contain(self.offboard, "timed rules", exc)
            outs = []
        self.send_out(outs, None)
        self.emit(t_s, wall_s)

    def emit(self, t_s: float, wall_s: float) -> None:
        cmd = self.commander
        hb_iv = self.offboard.streams.interval_s.get(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0) or 1.0
        if cmd.heartbeat_due or t_s - self._hb_sim >= hb_iv - 1e-9 or \
                wall_s - self._hb_wall >= HEARTBEAT_WALL_S:
            self.send_heartbeat(t_s, wall_s)
        tel = self.telemetry
        for link in self.links:
            for msg_id in link.streams.due(t_s):
                if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT or msg_id in self.suppressed:
                    continue
                try:
                    msgs = tel.build(msg_id, t_s)
                except Exception as exc:  # noqa: BLE001 - a sim bug must not end the loop
                    self._contain(link, STREAMABLE.get(msg_id, str(msg_id)), exc)
                    continue
                for m in msgs:
                    link.send(m)

    def send_heartbeat(self, t_s: float, wall_s: float) -> None:
        self.commander.heartbeat_due = False
        self._hb_sim, self._hb_wall = t_s, wall_s
        hb = self.commander.heartbeat()
        for link in self.links:
            link.send(hb)

    def next_due_s(self) -> float:
        return min(min(link.streams.next_due() for link in self.links), self._hb_sim + 1.0)

    # ------------------------------------------------------------------ lockstep
    def lockstep_drain(self, t_s: float, quantum_s: float) -> bool:
        """At a frozen point: apply queued inputs up to the next release; True if released.

        A release more than LOCKSTEP_MAX_RELEASE_S ahead of the furthest time released so far
        (and of ``t_s``) is refused: counted in ``rx_lockstep_ignored`` and reported in a
        STATUSTEXT, so one SYSTEM_TIME from the far future (or a wrapped ``time_boot_ms``)
        cannot make the sim jump ahead. A release behind it is a no-op (counted too): sim
        time never goes back."""
        while self.inbox:
            link, msg = self.inbox.popleft()
            if msg.get_type() == "SYSTEM_TIME" and link is self.offboard:
                self.releases += 1
                release_s = msg.time_boot_ms * 1e-3
                ahead_s = release_s - max(self.allowed_t_s, t_s)
                if ahead_s > LOCKSTEP_MAX_RELEASE_S:
                    link.counters.rx_lockstep_ignored += 1
                    self._report(link, f"Lockstep: release +{ahead_s:.0f}s refused (max "
                                       f"{LOCKSTEP_MAX_RELEASE_S:g}s)")
                    continue
                if release_s < self.allowed_t_s - 1e-9:
                    link.counters.rx_lockstep_ignored += 1
                    continue
                self.allowed_t_s = release_s
                if t_s + quantum_s <= self.allowed_t_s + 1e-9:
                    return True
                continue
            self.dispatch(link, msg, t_s)
        return False

    def counters(self) -> dict:
        return {link.name: link.counters.as_dict() for link in self.links}


def _timesync_reply(tc1_ns: int, ts1: int, target_system: int, target_component: int):
    """TIMESYNC answer (tc1 = our time, ns, never 0, which would read as a request); the
    target fields only where the dialect has them (pymavlink 2.4.50's common.xml has not)."""
    cls = mavlink.MAVLink_timesync_message
    if "target_system" in cls.fieldnames:
        return cls(tc1_ns, ts1, target_system, target_component)
    return cls(tc1_ns, ts1)


_LINK_COMMANDS = frozenset({mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})


def _attitude_loop(name: str, model: UamParams):
    """None (the sim's PX4-like loops) or the paper's attitude loop as the sim's plug-in."""
    if name == "px4":
        return None
    from uam_offboard.control.attitude import NgftsmAttitude
    from uam_offboard.control.config import default_config

    return NgftsmAttitude(model, default_config(name, "underactuated"))


# --------------------------------------------------------------------------- server
def load_vehicle(path: str | None) -> tuple[UamParams, PropulsionParams]:
    if path is None:
        return UamParams.paper(), PropulsionParams()
    model, prop = load_vehicle_file(path)
    return model, PropulsionParams.from_mapping(prop, file=str(path))


class SimServer:
    """The sim, in process: ``with SimServer(cfg) as sim: ...`` runs it in a thread.

    ``open()`` builds the vehicles and binds the sockets (ports in :attr:`ports`);
    ``run()`` blocks until :meth:`stop` (thread-safe) or ``duration_s``; ``start()`` runs
    ``run()`` in a daemon thread. Figures of the last run are in :meth:`stats`.
    """

    def __init__(self, config: SimConfig, *, status_callback=None, status_period_s: float = 0.25):
        self.cfg = config
        self.instances: list[SimInstance] = []
        self.status_callback = status_callback
        self.status_period_s = status_period_s
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._thread: threading.Thread | None = None
        self.overruns = 0
        self.iterations = 0
        self.busy_s = 0.0
        self.wall_s = 0.0
        self.error: BaseException | None = None
        self._idle_s = 0.0

    # ------------------------------------------------------------------ set-up
    def open(self) -> SimServer:
        if self.instances:
            return self
        if self.cfg.vehicle_file is not None and not Path(self.cfg.vehicle_file).exists():
            raise ConfigError(self.cfg.vehicle_file, None, "vehicle file not found",
                              has_got=False)
        model, prop = load_vehicle(self.cfg.vehicle_file)
        settings = None
        if self.cfg.settings_file is not None:
            settings = load_sim_settings(self.cfg.settings_file)
            model = settings.over("model", model)
            prop = settings.over("propulsion", prop)
        self.settings = settings
        warm_kernels(self.cfg, model, prop, settings)
        try:
            for i in range(self.cfg.instances):
                self.instances.append(SimInstance(i, self.cfg, model, prop, settings))
        except OSError as exc:
            self.close()
            self.instances = []
            raise ConfigError("<command line>", "bind", f"cannot bind the MAVLink ports "
                              f"({exc.strerror or exc}); choose free ports with "
                              "--offboard-local-port/--gcs-local-port (0 = any)",
                              has_got=False) from None
        return self

    @property
    def ports(self) -> dict[str, list[int]]:
        return {
            "offboard": [inst.offboard.default_remote[1] for inst in self.instances],
            "gcs": [inst.gcs.default_remote[1] for inst in self.instances],
            "offboard_local": [inst.offboard.local_port for inst in self.instances],
            "gcs_local": [inst.gcs.local_port for inst in self.instances],
            "sysid": [inst.sysid for inst in self.instances],
        }

    def ready_line(self) -> str:
        """``READY offboard=14540 gcs=14550 offboard_local=14580 gcs_local=18570 sysid=1
        instances=1 mode=realtime`` (lists comma-separated with several instances)."""
        parts = [f"{k}={','.join(str(v) for v in vals)}" for k, vals in self.ports.items()]
        mode = "lockstep" if self.cfg.lockstep else f"speed{self.cfg.speed:g}"
        return f"READY {' '.join(parts)} instances={len(self.instances)} mode={mode}"

    def close(self) -> None:
        """Close every socket (the figures in :meth:`stats` stay readable)."""
        for inst in self.instances:
            inst.close()
        for s in (self._wake_r, self._wake_w):
            s.close()

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask the loop to end (from any thread or a signal handler)."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass  # already closed: the loop has ended

    def start(self) -> SimServer:
        self.open()
        self._thread = threading.Thread(target=self._run_in_thread, name="uam-sim", daemon=True)
        self._thread.start()
        return self

    def _run_in_thread(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # noqa: BLE001 - handed to the owner via .error
            self.error = exc
            raise

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> SimServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.join(5.0)
        self.close()

    # ------------------------------------------------------------------ loops
    def run(self) -> dict:
        self.open()
        if self.cfg.lockstep:
            self._run_lockstep()
        else:
            self._run_paced()
        return self.stats()

    def _readers(self):
        return [self._wake_r] + [link.sock for inst in self.instances for link in inst.links]

    def _wait(self, readers, timeout: float) -> None:
        t0 = time.monotonic()
        if timeout > 0.0:
            ready, _, _ = select.select(readers, [], [], timeout)
            if self._wake_r in ready:
                try:
                    self._wake_r.recv(64)
                except BlockingIOError:
                    pass
        self._idle_s += time.monotonic() - t0

    def _run_paced(self) -> None:
        cfg = self.cfg
        insts = self.instances
        dt = insts[0].dt_s
        speed = cfg.speed
        max_lag = cfg.max_lag_wall_s
        clock = time.monotonic
        readers = self._readers()
        k = 0                                    # physics steps done (all instances)
        wall0 = clock()
        start_wall = wall0
        max_chunk = max(1, int(round(MAX_CHUNK_SIM_S / dt)))
        end_k = (int(round(cfg.duration_s / dt)) if cfg.duration_s is not None else 2**62)
        self._idle_s = 0.0
        next_status = wall0
        load_t0, load_idle0 = wall0, 0.0
        while not self._stop.is_set():
            now = clock()
            target_k = int((now - wall0) * speed / dt + 1e-6)
            if (target_k - k) * dt / speed > max_lag:
                self.overruns += 1               # fell behind: re-anchor, keep running
                wall0 = now - k * dt / speed
                target_k = k
            n = min(target_k - k, max_chunk, end_k - k)
            if n > 0:
                for inst in insts:
                    inst.vehicle.step(n)
                k += n
            t = k * dt
            for inst in insts:
                for link, msg in inst.receive():
                    inst.dispatch(link, msg, t)
                inst.update_and_emit(t, now)
            self.iterations += 1
            if k >= end_k:
                break
            if now - load_t0 >= 1.0:
                load = 1.0 - (self._idle_s - load_idle0) / (now - load_t0)
                for inst in insts:
                    inst.telemetry.load_permille = int(max(0.0, load) * 1000)
                load_t0, load_idle0 = now, self._idle_s
            if self.status_callback is not None and now >= next_status:
                next_status = now + self.status_period_s
                self.status_callback(self.status_text(now - start_wall))
            if target_k > k:
                continue                          # still catching up: no wait
            next_t = min(min(inst.next_due_s() for inst in insts), t + MAX_IDLE_SIM_S)
            if cfg.duration_s is not None:
                next_t = min(next_t, cfg.duration_s)
            wake = wall0 + next_t / speed
            self._wait(readers, wake - clock())
        self.wall_s = clock() - start_wall
        self.busy_s = self.wall_s - self._idle_s

    def _run_lockstep(self) -> None:
        cfg = self.cfg
        insts = self.instances
        dt = insts[0].dt_s
        q_steps = max(1, int(round(cfg.lockstep_quantum_ms * 1e-3 / dt)))
        q_s = q_steps * dt
        clock = time.monotonic
        readers = self._readers()
        start_wall = clock()
        self._idle_s = 0.0
        next_status = start_wall
        max_quanta = max(1, int(round(MAX_CHUNK_SIM_S / q_s)))
        while not self._stop.is_set():
            now = clock()
            more = False
            for inst in insts:
                inst.inbox.extend(inst.receive())
                # at most MAX_CHUNK_SIM_S per iteration: a long release still lets the loop
                # read (into the inbox only: inputs act at the frozen points), send its
                # heartbeat and stop; the advance goes on in the next iteration
                budget = max_quanta
                while True:
                    if inst.t_s + q_s <= inst.allowed_t_s + 1e-9 and (
                            cfg.duration_s is None or inst.t_s < cfg.duration_s - 1e-9):
                        if budget == 0:
                            more = True
                            break
                        budget -= 1
                        inst.vehicle.step(q_steps)
                        inst.update_and_emit(inst.t_s, clock())
                        continue
                    if not inst.lockstep_drain(inst.t_s, q_s):
                        break
                inst.emit(inst.t_s, clock())     # mode changes, wall-clock heartbeat
            self.iterations += 1
            if cfg.duration_s is not None and all(inst.t_s >= cfg.duration_s - 1e-9
                                                  for inst in insts):
                break
            if self.status_callback is not None and now >= next_status:
                next_status = now + self.status_period_s
                self.status_callback(self.status_text(now - start_wall))
            if not more:
                self._wait(readers, min(HEARTBEAT_WALL_S, self.status_period_s))
        self.wall_s = clock() - start_wall
        self.busy_s = self.wall_s - self._idle_s

    # ------------------------------------------------------------------ figures
    def status_text(self, wall_s: float) -> str:
        inst = self.instances[0]
        c = inst.commander
        v = inst.vehicle
        rx = sum(lk.counters.rx_messages for i in self.instances for lk in i.links)
        bad = sum(lk.counters.rx_errors for i in self.instances for lk in i.links)
        rate = v.t_s / wall_s if wall_s > 0 else 0.0
        more = f" (+{len(self.instances) - 1} more)" if len(self.instances) > 1 else ""
        fs = f" failsafe: {c.failsafe_reason}" if c.failsafe_reason else ""
        return (f"t {v.t_s:7.1f}s x{rate:4.1f} | {'ARMED' if c.armed else 'disarmed'} "
                f"{c.mode.name} alt {-v.pos_ned_m[2]:5.1f} m{more} | rx {rx} bad {bad} | "
                f"overruns {self.overruns}{fs}")

    def stats(self) -> dict:
        return {
            "sim_time_s": [round(inst.t_s, 6) for inst in self.instances],
            "wall_s": round(self.wall_s, 3),
            "busy_s": round(self.busy_s, 3),
            "overruns": self.overruns,
            "iterations": self.iterations,
            "releases": [inst.releases for inst in self.instances],
            "links": [inst.counters() for inst in self.instances],
        }
