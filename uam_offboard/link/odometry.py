"""Flying on ODOMETRY (#331): one estimator sample carries position, attitude, velocity and
body rates, so one message and one callback per loop tick replace LOCAL_POSITION_NED +
ATTITUDE_QUATERNION (two messages, three callbacks: MAVSDK feeds the body-rates
subscription from ATTITUDE_QUATERNION too). docs/flying.md "Round 4: ODOMETRY".

What PX4 puts in it (PX4-Autopilot ``src/modules/mavlink/streams/ODOMETRY.hpp`` and EKF2's
``EKF2::PublishOdometry``, ``src/modules/ekf2/EKF2.cpp``, main in 2026):

- ``time_usec`` = the EKF sample's ``timestamp_sample``;
- ``frame_id`` from ``vehicle_odometry.pose_frame``: MAV_FRAME_LOCAL_NED (EKF2 always
  publishes POSE_FRAME_NED), MAV_FRAME_LOCAL_FRD for a pose without a heading reference;
- ``child_frame_id`` from ``velocity_frame``: EKF2 publishes VELOCITY_FRAME_NED, so the
  velocity is NED and the child frame MAV_FRAME_LOCAL_NED (PX4 <= v1.13 rotated it into the
  body and sent MAV_FRAME_BODY_FRD);
- ``q`` body FRD -> NED (as ATTITUDE_QUATERNION), rates body FRD, gyro bias removed;
- covariances: NaN but the diagonal's variances (position, orientation, velocity);
- ``reset_counter`` = the sum of EKF2's quaternion, velocity and position reset counters;
  ``estimator_type`` MAV_ESTIMATOR_TYPE_AUTOPILOT; ``quality`` (EKF2: 0).

What MAVSDK 4.1 hands over (``telemetry_impl.cpp`` ``process_odometry``, the C and Python
wrappers): ``position_body`` (x, y, z of the message as they are), ``q``, ``velocity_body``
(vx, vy, vz as they are, whatever the child frame), ``angular_velocity_body``, both
covariances as 21-float lists, and the frames cast to its ``MavFrame`` enum, which knows only
UNDEF, BODY_NED, VISION_NED and ESTIM_NED: PX4's LOCAL_NED (1), BODY_FRD (12) and
LOCAL_FRD (20) all arrive as UNDEF (measured). So the frames, the estimator and the reset
counter are read from the raw message once, before the flight, through ``mavlink_direct``
(:func:`odometry_verdict` on the samples of :meth:`VehicleLink._probe_odometry`), and the hot
path reads only the numbers.

The hot path (measured, docs/flying.md): MAVSDK-Python's ``Odometry.from_c_struct`` builds
seven objects and two 21-float lists per message (11 us of Python); ``mavlink_direct`` adds a
JSON document per message (10 us + the C++ side); :func:`subscribe_odometry_struct` reads the
13 numbers straight from MAVSDK's C struct in a ctypes callback (1 us), then frees it as
MAVSDK's own wrapper does. It uses the wrapper's private ``_lib`` / ``_require_handle`` /
``_subscriptions`` (mavsdk 4.x); where they are missing the link falls back to the public
``subscribe_odometry`` (same numbers, same callback).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MAV_FRAME_LOCAL_NED", "MAV_FRAME_BODY_FRD", "MAV_FRAME_LOCAL_FRD",
           "MAV_ESTIMATOR_TYPE_AUTOPILOT", "OdometryVerdict", "odometry_verdict",
           "rotate_frd_to_ned", "subscribe_odometry_struct", "OdometryPoller", "frame_name",
           "PROBE_SAMPLES",
           "PROBE_TIMEOUT_S", "CROSSCHECK_POS_M", "CROSSCHECK_VEL_M_S", "CROSSCHECK_ATT_DEG"]

# MAVLink common.xml (the link does not import pymavlink)
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20
MAV_ESTIMATOR_TYPE_AUTOPILOT = 8
_FRAMES = {0: "MAV_FRAME_GLOBAL", 1: "MAV_FRAME_LOCAL_NED", 8: "MAV_FRAME_BODY_NED",
           12: "MAV_FRAME_BODY_FRD", 16: "MAV_FRAME_VISION_NED", 18: "MAV_FRAME_ESTIM_NED",
           20: "MAV_FRAME_LOCAL_FRD", 21: "MAV_FRAME_LOCAL_FLU"}
_ESTIMATORS = {0: "UNKNOWN", 1: "NAIVE", 2: "VISION", 3: "VIO", 4: "GPS", 5: "GPS_INS",
               6: "MOCAP", 7: "LIDAR", 8: "AUTOPILOT"}

PROBE_SAMPLES = 10          # raw ODOMETRY messages read before the switch [-]
PROBE_TIMEOUT_S = 2.0       # ... at most this long (PX4's onboard default is 30 Hz) [s]
# the frames' cross-check: medians over the probe of |ODOMETRY - the other two|; generous
# (the two are other samples of the same estimate, up to a stream interval apart, and a
# noisy sensor profile adds its white noise to each), far below what a frame error gives
CROSSCHECK_POS_M = 0.5      # position against LOCAL_POSITION_NED [m]
CROSSCHECK_VEL_M_S = 0.5    # velocity (in NED) against LOCAL_POSITION_NED [m/s]
CROSSCHECK_ATT_DEG = 5.0    # rotation between the quaternion and ATTITUDE_QUATERNION's [deg]


def frame_name(frame_id: int) -> str:
    return _FRAMES.get(int(frame_id), f"MAV_FRAME {int(frame_id)}")


def rotate_frd_to_ned(w: float, x: float, y: float, z: float, vx: float, vy: float,
                      vz: float) -> tuple[float, float, float]:
    """``R(q) v``: a body-FRD vector in NED, ``q`` = (w, x, y, z) rotating FRD to NED (the
    quaternion of ATTITUDE_QUATERNION / ODOMETRY). Plain floats: v + 2w (u x v) +
    2 u x (u x v) with u = (x, y, z), ~1 us where numpy's 3x3 takes ~5."""
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


@dataclass(frozen=True)
class OdometryVerdict:
    """Whether the app flies on ODOMETRY: ``usable``; ``why`` not (one phrase for the
    warning line), or what was found; ``velocity_ned`` False when the velocity comes in
    body FRD (rotated to NED by the cache)."""

    usable: bool
    why: str
    velocity_ned: bool = True
    frame: str = ""
    child_frame: str = ""


def _finite(*xs) -> bool:
    try:
        return all(math.isfinite(float(x)) for x in xs)
    except (TypeError, ValueError):
        return False


def _median(xs: list[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def odometry_verdict(samples, *, wanted: int = PROBE_SAMPLES,
                     timeout_s: float = PROBE_TIMEOUT_S) -> OdometryVerdict:
    """Judge the raw ODOMETRY messages of the probe. ``samples``: a list of ``(fields,
    posvel, quat)``: ``fields`` the message as a dict (``mavlink_direct``'s JSON, NaN as
    None), ``posvel`` = (n, e, d, vn, ve, vd) of the latest LOCAL_POSITION_NED when it
    arrived (or None), ``quat`` = (w, x, y, z) of the latest ATTITUDE_QUATERNION (or None).

    Usable when: at least ``wanted`` arrived; the pose is in MAV_FRAME_LOCAL_NED (LOCAL_FRD
    has no heading reference: north is not north); the velocity in LOCAL_NED or BODY_FRD;
    the autopilot's own estimator; the reset counter did not move (an estimate still
    resetting is not one to switch on); every number finite; and the frames' cross-check:
    the medians of the differences to the other two streams under ``CROSSCHECK_*``."""
    if not samples:
        return OdometryVerdict(False, f"none arrived within {timeout_s:g} s")
    if len(samples) < wanted:
        return OdometryVerdict(False, f"{len(samples)} of {wanted} messages within "
                               f"{timeout_s:g} s")
    try:
        frames = {(int(f["frame_id"]), int(f["child_frame_id"])) for f, _, _ in samples}
        estimators = {int(f["estimator_type"]) for f, _, _ in samples}
        resets = [int(f["reset_counter"]) for f, _, _ in samples]
        rows = [((f["x"], f["y"], f["z"]), tuple(f["q"][:4]), (f["vx"], f["vy"], f["vz"]),
                 (f["rollspeed"], f["pitchspeed"], f["yawspeed"]), pv, q)
                for f, pv, q in samples]
    except (KeyError, TypeError, ValueError, IndexError):
        return OdometryVerdict(False, "unreadable message")
    if len(frames) != 1:
        return OdometryVerdict(False, "frames changed during the check: " + ", ".join(
            f"{frame_name(a)}/{frame_name(b)}" for a, b in sorted(frames)))
    (frame, child), = frames
    fn, cn = frame_name(frame), frame_name(child)
    if frame == MAV_FRAME_LOCAL_FRD:
        return OdometryVerdict(False, f"pose in {fn}: no heading reference", frame=fn,
                               child_frame=cn)
    if frame != MAV_FRAME_LOCAL_NED:
        return OdometryVerdict(False, f"pose in {fn}, not MAV_FRAME_LOCAL_NED", frame=fn,
                               child_frame=cn)
    if child not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD):
        return OdometryVerdict(False, f"velocity in {cn}", frame=fn, child_frame=cn)
    est = estimators.pop() if len(estimators) == 1 else -1
    if est != MAV_ESTIMATOR_TYPE_AUTOPILOT:
        return OdometryVerdict(False, "estimator " + (_ESTIMATORS.get(est, str(est)) if est >= 0
                               else "changing") + ", not the autopilot's", frame=fn,
                               child_frame=cn)
    if resets[-1] != resets[0]:
        return OdometryVerdict(False, f"estimate reset during the check (reset_counter "
                               f"{resets[0]} -> {resets[-1]})", frame=fn, child_frame=cn)
    body = child == MAV_FRAME_BODY_FRD
    dp, dv, da = [], [], []
    for p, q, v, w, pv, q2 in rows:
        if not (_finite(*p, *q, *v, *w) and abs(math.fsum(c * c for c in q) - 1.0) < 1e-3):
            return OdometryVerdict(False, "non-finite or non-unit values", frame=fn,
                                   child_frame=cn)
        v_ned = rotate_frd_to_ned(*q, *v) if body else v
        if pv is not None:
            dp.append(math.dist(p, pv[0:3]))
            dv.append(math.dist(v_ned, pv[3:6]))
        if q2 is not None:
            dot = abs(sum(a * b for a, b in zip(q, q2, strict=True)))
            da.append(math.degrees(2.0 * math.acos(min(1.0, dot))))
    if not dp or not da:
        return OdometryVerdict(False, "no LOCAL_POSITION_NED / ATTITUDE_QUATERNION to "
                               "cross-check against", frame=fn, child_frame=cn)
    for name, got, lim, unit in (("position", _median(dp), CROSSCHECK_POS_M, "m"),
                                 ("velocity", _median(dv), CROSSCHECK_VEL_M_S, "m/s"),
                                 ("attitude", _median(da), CROSSCHECK_ATT_DEG, "deg")):
        if not got <= lim:
            return OdometryVerdict(False, f"its {name} differs from the other streams' by "
                                   f"{got:.3g} {unit} (> {lim:g})", frame=fn, child_frame=cn)
    return OdometryVerdict(True, f"pose {fn}, velocity {cn}", velocity_ned=not body, frame=fn,
                           child_frame=cn)


def subscribe_odometry_struct(telemetry, callback):
    """Subscribe ``callback(c_struct)`` to MAVSDK's odometry without the Python wrapper's
    objects: the callback gets MAVSDK's ``OdometryCStruct`` (the same attribute names as
    ``Telemetry.Odometry``: ``position_body.x_m``, ``q.w``, ``velocity_body.x_m_s``,
    ``angular_velocity_body.roll_rad_s``, ``time_usec``) and must not keep it; the C side's
    covariance arrays are freed after it returns. The subscription is registered with the
    plugin as its own are, so ``Telemetry.destroy`` (``Mavsdk.destroy``) unsubscribes it
    before freeing anything. Returns the handle; raises AttributeError where this MAVSDK
    has not the private parts used (the caller falls back to ``subscribe_odometry``)."""
    import ctypes

    from mavsdk.plugins.telemetry import telemetry as T

    lib = telemetry._lib
    destroy = lib.mavsdk_telemetry_odometry_destroy
    byref = ctypes.byref

    def c_callback(c_data, _ud):
        # the cache counts the malformed messages itself (bad_messages); anything else it
        # raises is a bug, which ctypes reports (sys.unraisablehook) and the C side survives
        try:
            callback(c_data)
        finally:
            destroy(byref(c_data))

    cb = T.OdometryCallback(c_callback)
    handle = lib.mavsdk_telemetry_subscribe_odometry(telemetry._require_handle(), cb, None)
    telemetry._subscriptions[handle] = (cb, lib.mavsdk_telemetry_unsubscribe_odometry)
    return handle


class OdometryPoller:
    """ODOMETRY read at the tick instead of pushed per message (round 5, docs/flying.md
    "Round 5"): MAVSDK keeps the latest sample (``TelemetryImpl::process_odometry`` stores it
    on its I/O thread whether or not anyone subscribed), and the getter
    ``mavsdk_telemetry_odometry`` copies it out. No subscription means no per-message hop
    onto MAVSDK's user-callback thread, which is what a callback costs (measured: a compiled
    callback saved nothing over the ctypes one; polling saved ~2 points of a core at 250 Hz).

    :meth:`poll` returns MAVSDK's C struct (the same attribute names as the callback's) when
    it holds a sample not seen before (its ``time_usec`` changed and is not 0), else None;
    the caller reads it before the next poll. Raises AttributeError at construction where
    this MAVSDK has not the private parts used (``_lib``, ``_handle``): the link then
    subscribes the ctypes callback instead."""

    __slots__ = ("_telemetry", "_get", "_destroy", "_struct", "_ref", "_last")

    def __init__(self, telemetry):
        import ctypes

        from mavsdk.plugins.telemetry import telemetry as T

        lib = telemetry._lib
        self._telemetry = telemetry
        self._get = lib.mavsdk_telemetry_odometry
        self._destroy = lib.mavsdk_telemetry_odometry_destroy
        _ = telemetry._handle
        self._struct = T.OdometryCStruct()
        self._ref = ctypes.byref(self._struct)
        self._last = 0

    def poll(self):
        handle = self._telemetry._handle
        if not handle:                     # the plugin destroyed (the link closed)
            return None
        s, ref = self._struct, self._ref
        self._get(handle, ref)
        try:
            ts = s.time_usec
        finally:
            self._destroy(ref)             # MAVSDK's covariance arrays (the numbers stay)
        if ts == self._last or ts == 0:
            return None
        self._last = ts
        return s
