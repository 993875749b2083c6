"""The telemetry cache: the latest sample of every stream with its monotonic receive time.

MAVSDK calls the subscription callbacks on its own threads; each callback stores one tuple
``(t_rx_s, values)`` in one attribute (a single reference assignment, atomic under the GIL),
so a reader never sees a half-written sample and no lock is needed on the hot path. The
control loop takes a :class:`TelemetrySnapshot` each tick: copies of the latest values in
MAVLink's frames (NED / FRD, as received) and the *age* of each stream on the same clock as
the event loop (``time.monotonic``), so staleness is known exactly.

Streams (MAVLink message -> MAVSDK subscription -> field here):

- LOCAL_POSITION_NED -> ``position_velocity_ned`` -> ``pos_ned_m``, ``vel_ned_m_s``
- ATTITUDE_QUATERNION -> ``attitude_quaternion`` -> ``q_ned`` (NED <- FRD, w first)
- ATTITUDE / ATTITUDE_QUATERNION -> ``attitude_angular_velocity_body`` -> ``omega_frd_rad_s``
- ODOMETRY -> polled at each snapshot (:meth:`TelemetryCache.use_odometry_poll`,
  ``link/odometry.py`` ``OdometryPoller``: no callback per sample) or the ``odometry``
  callback (its C struct) -> all four of one estimator sample, once
  :meth:`TelemetryCache.use_odometry` switched the snapshot to it
  (the link decides, before the flight: docs/flying.md "Round 4: ODOMETRY"); the three
  above stay subscribed, at a low rate, as the fallback and the frames' cross-check
- DEBUG_FLOAT_ARRAY named :attr:`SideChannels.arm_array` (``data[0:4]``: joint 1, joint 2
  angles, their rates, one sample per message; MAVSDK's ``mavlink_direct``) or, when no
  array is named, NAMED_VALUE_FLOAT of the names in :attr:`SideChannels.arm` (one value
  per message) -> ``arm_rad``, ``arm_rate_rad_s``
- DEBUG_VECT of the names in :attr:`SideChannels.truth` (a simulator's truth side channel:
  disturbance force, torque, arm reaction force, torque, wind) -> :meth:`TelemetryCache.truth`

The side-channel names are the sender's (the built-in sim's are in ``sim/endpoint.py``); the
cache is told them (:meth:`TelemetryCache.set_side_channels`) and knows none by itself.
- HEARTBEAT / EXTENDED_SYS_STATE / SYS_STATUS -> ``armed``, ``flight_mode``,
  ``landed_state``, ``in_air``, ``health``; STATUSTEXT -> :meth:`TelemetryCache.status_texts`
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uam_offboard.link.odometry import rotate_frd_to_ned
from uam_offboard.link.threadstate import pin_this_thread

__all__ = ["TelemetryCache", "TelemetrySnapshot", "TruthSample", "SideChannels"]


@dataclass(frozen=True)
class SideChannels:
    """Names of the non-standard streams: ``arm`` = NAMED_VALUE_FLOAT names of (q1, q2, dq1,
    dq2) [rad, rad/s]; ``arm_array`` = the name of a DEBUG_FLOAT_ARRAY carrying the same
    four in ``data[0:4]`` (read instead of ``arm`` when given: one message and one callback
    per sample, not four); ``truth`` = DEBUG_VECT names of (disturbance force NED [N],
    disturbance torque FRD [N m], arm force NED [N], arm generalised torque NED [N m], wind
    NED [m/s]). Empty: not expected."""

    arm: tuple[str, ...] = ()
    truth: tuple[str, ...] = ()
    arm_array: str = ""

    @property
    def arm_message(self) -> str:
        """The MAVLink message the arm joints are read from ("" : none expected)."""
        return "DEBUG_FLOAT_ARRAY" if self.arm_array else (
            "NAMED_VALUE_FLOAT" if self.arm else "")

    def __post_init__(self):
        if self.arm and len(self.arm) != 4:
            raise ValueError(f"SideChannels.arm: expected 4 names, got {self.arm!r}")
        if self.truth and len(self.truth) != 5:
            raise ValueError(f"SideChannels.truth: expected 5 names, got {self.truth!r}")

_INF = math.inf
_NAN2 = (math.nan, math.nan)


def _vec(n: int):
    return field(default_factory=lambda: np.full(n, np.nan))


@dataclass(slots=True)
class TelemetrySnapshot:
    """What the vehicle last said, as of ``t_s`` (monotonic clock, seconds).

    Frames as on the wire: world NED, body FRD. Ages are ``t_s`` minus the receive time of
    the stream's latest sample (``inf`` if none ever came). ``*_seq`` count the samples
    received, so a consumer can tell a new sample from a repeated one.
    """

    t_s: float = 0.0
    pos_ned_m: np.ndarray = _vec(3)
    vel_ned_m_s: np.ndarray = _vec(3)
    q_ned: np.ndarray = _vec(4)
    omega_frd_rad_s: np.ndarray = _vec(3)
    arm_rad: np.ndarray = _vec(2)
    arm_rate_rad_s: np.ndarray = _vec(2)
    age_posvel_s: float = _INF
    age_attitude_s: float = _INF
    age_rates_s: float = _INF
    age_arm_s: float = _INF
    age_any_s: float = _INF           # since the last message of any stream
    posvel_seq: int = 0
    attitude_seq: int = 0
    posvel_rx_s: float = -_INF        # receive time of the position sample
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    landed_state: str = "UNKNOWN"
    in_air: bool = False
    connected: bool = False

    @property
    def state_age_s(self) -> float:
        """Age of the oldest of the streams the controller needs (position, attitude, rates)."""
        return max(self.age_posvel_s, self.age_attitude_s, self.age_rates_s)


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The sim's truth side channel, as received (NED / FRD; see sim/endpoint.py)."""

    t_rx_s: float
    time_usec: int
    dist_force_ned_n: tuple[float, float, float]
    dist_torque_frd_nm: tuple[float, float, float]
    arm_force_ned_n: tuple[float, float, float]
    arm_torque_ned_nm: tuple[float, float, float]     # generalised, NED Euler angles
    wind_ned_m_s: tuple[float, float, float]


class TelemetryCache:
    """Latest value + receive time of every stream (see the module docstring).

    The ``on_*`` methods are MAVSDK subscription callbacks (``callback(value, user_data)``);
    they run on MAVSDK's threads and only store. ``clock`` must be the event loop's clock.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic, *, status_lines: int = 50,
                 side_channels: SideChannels = SideChannels()):
        self._clock = clock
        self.set_side_channels(side_channels)
        self._posvel = None            # (t_rx, (n, e, d, vn, ve, vd))
        self._att = None               # (t_rx, (w, x, y, z))
        self._rates = None             # (t_rx, (p, q, r))
        self._odom = None              # (t_rx, (n, e, d, vn, ve, vd, w, x, y, z, p, q, r))
        self.odometry_seq = 0
        self._odom_on = False          # the snapshot reads ODOMETRY (use_odometry)
        self._odom_body_vel = False    # its velocity comes in body FRD: rotate to NED
        self._odom_seq0 = 0            # posvel_seq / attitude_seq when it switched
        self._poller = None            # use_odometry_poll: ODOMETRY read at each snapshot
        self._poll_prev_s = None       # ... the time of the previous poll
        self._arm = [None, None, None, None]   # per side_channels.arm: (t_rx, value)
        self._truth_parts: dict[str, tuple[int, tuple[float, float, float]]] = {}
        self._truth: TruthSample | None = None
        self.truth_seq = 0
        self.posvel_seq = 0
        self.attitude_seq = 0
        self.rates_seq = 0
        self.arm_seq = 0
        self.last_rx_s = -_INF
        self.armed = False
        self.flight_mode = "UNKNOWN"
        self.landed_state = "UNKNOWN"
        self.in_air = False
        self.health = None
        self.connected = False
        self.status_seq = 0
        self._status: deque[tuple[float, str, str]] = deque(maxlen=status_lines)
        self.bad_messages = 0          # mavlink_direct payloads we could not read

    def set_side_channels(self, side_channels: SideChannels) -> None:
        """The names of the arm and truth streams to read (before the first message)."""
        self.side_channels = side_channels
        self._arm_index = {n: i for i, n in enumerate(side_channels.arm)}
        self._truth_names = frozenset(side_channels.truth)

    def use_odometry_poll(self, poller) -> None:
        """Read ODOMETRY by polling ``poller`` (``link/odometry.py`` :class:`OdometryPoller`)
        at each snapshot instead of from :meth:`on_odometry` (after :meth:`use_odometry`).
        A sample a poll finds new arrived after the previous poll and by this one: its
        receive time is taken as the midpoint of the two (the expected arrival for a phase
        uniform over the interval). The callback path knew it exactly; there the age the law
        predicts by is a constant between 0 and one interval set by the phase between the
        vehicle's stream and the loop (0.6-3.2 ms in four 250 Hz flights), here it is half
        the interval on the tick that first sees the sample (docs/flying.md "Round 5")."""
        self._poller = poller
        self._poll_prev_s = None

    def use_odometry(self, *, velocity_ned: bool = True) -> None:
        """Read position, velocity, attitude and rates from ODOMETRY from now on (one sample,
        one receive time and one sequence number for all four); ``velocity_ned`` False: its
        velocity is body FRD (PX4 <= v1.13) and is rotated to NED on arrival. Until its first
        sample arrives the snapshot keeps reading the two messages."""
        self._odom_body_vel = not velocity_ned
        self._odom_seq0 = max(self.posvel_seq, self.attitude_seq) + 1
        self._odom = None
        self._odom_on = True

    @property
    def state_source(self) -> str:
        """The messages the snapshot's state comes from now."""
        if self._odom_on and self._odom is not None:
            return "ODOMETRY"
        return "LOCAL_POSITION_NED+ATTITUDE_QUATERNION"

    # ------------------------------------------------------------------ writers
    def _touch(self) -> float:
        pin_this_thread()      # keep this callback thread's Python thread state (threadstate.py)
        t = self._clock()
        self.last_rx_s = t
        return t

    def on_position_velocity_ned(self, pv, _ud=None) -> None:
        p, v = pv.position, pv.velocity
        self._posvel = (self._touch(), (p.north_m, p.east_m, p.down_m,
                                        v.north_m_s, v.east_m_s, v.down_m_s))
        self.posvel_seq += 1

    def on_attitude_quaternion(self, q, _ud=None) -> None:
        self._att = (self._touch(), (q.w, q.x, q.y, q.z))
        self.attitude_seq += 1

    def on_angular_velocity_body(self, w, _ud=None) -> None:
        self._rates = (self._touch(), (w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s))
        self.rates_seq += 1

    def on_odometry(self, o, _ud=None) -> None:
        """MAVSDK ``odometry`` callback: a ``Telemetry.Odometry`` or its C struct (the same
        attribute names). Position NED, quaternion FRD -> NED, velocity NED (rotated here
        when it comes in body FRD), body rates FRD: one tuple, one assignment."""
        self._odometry_at(self._touch(), o)

    def _odometry_at(self, t: float, o) -> None:
        """Store sample ``o`` as received at ``t`` (see :meth:`on_odometry`)."""
        try:
            p, q, v, w = o.position_body, o.q, o.velocity_body, o.angular_velocity_body
            qw, qx, qy, qz = q.w, q.x, q.y, q.z
            vx, vy, vz = v.x_m_s, v.y_m_s, v.z_m_s
            if self._odom_body_vel:
                vx, vy, vz = rotate_frd_to_ned(qw, qx, qy, qz, vx, vy, vz)
            vals = (p.x_m, p.y_m, p.z_m, vx, vy, vz, qw, qx, qy, qz,
                    w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s)
        except (AttributeError, TypeError, ValueError):
            self.bad_messages += 1
            return
        self._odom = (t, vals)
        self.odometry_seq += 1

    def on_odometry_direct(self, msg, _ud=None) -> None:
        """The same from ``mavlink_direct`` (ODOMETRY's fields as JSON)."""
        t = self._touch()
        try:
            d = json.loads(msg.fields_json)
            qw, qx, qy, qz = (float(c) for c in d["q"][:4])
            vx, vy, vz = float(d["vx"]), float(d["vy"]), float(d["vz"])
            if self._odom_body_vel:
                vx, vy, vz = rotate_frd_to_ned(qw, qx, qy, qz, vx, vy, vz)
            vals = (float(d["x"]), float(d["y"]), float(d["z"]), vx, vy, vz, qw, qx, qy, qz,
                    float(d["rollspeed"]), float(d["pitchspeed"]), float(d["yawspeed"]))
        except (ValueError, KeyError, TypeError):
            self.bad_messages += 1
            return
        self._odom = (t, vals)
        self.odometry_seq += 1

    def on_armed(self, armed, _ud=None) -> None:
        self._touch()
        self.armed = bool(armed)

    def on_flight_mode(self, mode, _ud=None) -> None:
        self._touch()
        self.flight_mode = getattr(mode, "name", str(mode))

    def on_landed_state(self, state, _ud=None) -> None:
        self._touch()
        self.landed_state = getattr(state, "name", str(state))

    def on_in_air(self, in_air, _ud=None) -> None:
        self._touch()
        self.in_air = bool(in_air)

    def on_health(self, health, _ud=None) -> None:
        self._touch()
        self.health = health

    def on_connected(self, connected, _ud=None) -> None:
        self.connected = bool(connected)

    def on_status_text(self, st, _ud=None) -> None:
        self._touch()
        self._status.append((self._clock(), getattr(st.type, "name", str(st.type)), st.text))
        self.status_seq += 1

    def on_named_value_float(self, msg, _ud=None) -> None:
        """MAVSDK ``mavlink_direct`` callback for NAMED_VALUE_FLOAT (fields as JSON)."""
        t = self._touch()
        try:
            d = json.loads(msg.fields_json)
            name, value = d["name"], float(d["value"])
        except (ValueError, KeyError, TypeError):
            self.bad_messages += 1
            return
        i = self._arm_index.get(name)
        if i is None:
            return
        self._arm[i] = (t, value)
        if i == 1:
            self.arm_seq += 1

    def on_debug_float_array(self, msg, _ud=None) -> None:
        """MAVSDK ``mavlink_direct`` callback for DEBUG_FLOAT_ARRAY: the arm's four values
        of one sample in ``data[0:4]`` when the name is :attr:`SideChannels.arm_array`."""
        t = self._touch()
        try:
            d = json.loads(msg.fields_json)
            name, data = d["name"], d["data"]
            vals = (float(data[0]), float(data[1]), float(data[2]), float(data[3]))
        except (ValueError, KeyError, TypeError, IndexError):
            self.bad_messages += 1
            return
        if not name or name != self.side_channels.arm_array:
            return
        # one new list (a single reference assignment): a snapshot sees all four of one sample
        self._arm = [(t, vals[0]), (t, vals[1]), (t, vals[2]), (t, vals[3])]
        self.arm_seq += 1

    def on_debug_vect(self, msg, _ud=None) -> None:
        """MAVSDK ``mavlink_direct`` callback for DEBUG_VECT: the sim's truth, one vector
        per message; a sample is complete when all five of one ``time_usec`` are in."""
        t = self._touch()
        try:
            d = json.loads(msg.fields_json)
            name, tu = d["name"], int(d["time_usec"])
            vec = (float(d["x"]), float(d["y"]), float(d["z"]))
        except (ValueError, KeyError, TypeError):
            self.bad_messages += 1
            return
        if name not in self._truth_names:
            return
        parts = self._truth_parts
        parts[name] = (tu, vec)
        names = self.side_channels.truth
        if len(parts) == len(names) and all(p[0] == tu for p in parts.values()):
            f, tq, af, at, w = (parts[n][1] for n in names)
            self._truth = TruthSample(t, tu, f, tq, af, at, w)
            self.truth_seq += 1
            parts.clear()

    # ------------------------------------------------------------------ readers
    def snapshot(self, out: TelemetrySnapshot | None = None,
                 now_s: float | None = None) -> TelemetrySnapshot:
        """The latest of everything, as of ``now_s`` (default: the clock now). Fills ``out``
        in place when given (the control loop reuses one snapshot)."""
        s = out if out is not None else TelemetrySnapshot()
        now = self._clock() if now_s is None else now_s
        s.t_s = now
        if self._poller is not None and self._odom_on:
            o = self._poller.poll()
            prev, self._poll_prev_s = self._poll_prev_s, now
            if o is not None:
                t_rx = now if prev is None or prev > now else 0.5 * (prev + now)
                self._odometry_at(t_rx, o)
                if t_rx > self.last_rx_s:
                    self.last_rx_s = t_rx
        od = self._odom if self._odom_on else None
        if od is not None:
            # one estimator sample: one receive time, one sequence number for all four
            t_rx, vals = od
            s.pos_ned_m[:] = vals[0:3]
            s.vel_ned_m_s[:] = vals[3:6]
            s.q_ned[:] = vals[6:10]
            s.omega_frd_rad_s[:] = vals[10:13]
            s.age_posvel_s = s.age_attitude_s = s.age_rates_s = now - t_rx
            s.posvel_rx_s = t_rx
            s.posvel_seq = s.attitude_seq = self._odom_seq0 + self.odometry_seq
        else:
            pv, att, rates = self._posvel, self._att, self._rates
            if pv is not None:
                s.pos_ned_m[:] = pv[1][0:3]
                s.vel_ned_m_s[:] = pv[1][3:6]
                s.age_posvel_s = now - pv[0]
                s.posvel_rx_s = pv[0]
            else:
                s.age_posvel_s = _INF
            if att is not None:
                s.q_ned[:] = att[1]
                s.age_attitude_s = now - att[0]
            else:
                s.age_attitude_s = _INF
            if rates is not None:
                s.omega_frd_rad_s[:] = rates[1]
                s.age_rates_s = now - rates[0]
            else:
                s.age_rates_s = _INF
            s.posvel_seq = self.posvel_seq
            s.attitude_seq = self.attitude_seq
        arm = self._arm
        if arm[0] is not None and arm[1] is not None:
            s.arm_rad[0], s.arm_rad[1] = arm[0][1], arm[1][1]
            s.age_arm_s = now - min(arm[0][0], arm[1][0])
            s.arm_rate_rad_s[0] = arm[2][1] if arm[2] is not None else 0.0
            s.arm_rate_rad_s[1] = arm[3][1] if arm[3] is not None else 0.0
        else:
            s.arm_rad[:] = _NAN2
            s.arm_rate_rad_s[:] = _NAN2
            s.age_arm_s = _INF
        s.age_any_s = now - self.last_rx_s
        s.armed = self.armed
        s.flight_mode = self.flight_mode
        s.landed_state = self.landed_state
        s.in_air = self.in_air
        s.connected = self.connected
        return s

    def truth(self) -> TruthSample | None:
        """The latest complete truth sample of the sim (None on a real vehicle)."""
        return self._truth

    def status_texts(self, since_seq: int = 0) -> list[tuple[float, str, str]]:
        """STATUSTEXT lines (receive time, severity, text) after the ``since_seq``-th."""
        n_new = self.status_seq - since_seq
        if n_new <= 0:
            return []
        items = list(self._status)
        return items[-min(n_new, len(items)):]
