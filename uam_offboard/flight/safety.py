"""The app's safety rules, as a pure function of what the loop saw (time is an input).

While the app is in charge (offboard engaged), every tick :meth:`SafetyMonitor.check`
returns ``None`` or the first rule that trips, in this order of precedence:

1. ``link_lost``: no message of any kind for ``safety.link_lost_s``. The app stops its
   setpoints (so the vehicle's offboard-loss failsafe acts) and says so; commands may not
   get through any more.
2. ``stale_telemetry``: position, attitude or rate telemetry older than
   ``safety.stale_telemetry_s`` -> hold (the controller would fly on old data).
3. ``setpoint_send_failed``: every setpoint send failed (MAVSDK raised) for longer than
   ``safety.stale_telemetry_s``: the vehicle flies on whatever MAVSDK last re-sends, as
   blind as with stale telemetry, so it ends the same way (hold, then land).
4. ``control_invalid``: the controller gave no valid output for ``safety.stale_telemetry_s``
   (nothing was sent meanwhile; MAVSDK re-sends the last setpoint, so this must end).
5. ``geofence``: the home-relative position is outside ``safety.geofence``, or more than
   ``GEOFENCE_LOW_MARGIN_M`` below ``safety.min_altitude_m`` while tracking.
6. ``speed``: the speed exceeded ``safety.max_speed_m_s`` for ``SPEED_PERSIST_S``.
7. ``tilt``: the measured tilt exceeded ``safety.max_tilt_deg + TILT_EXCESS_DEG`` for
   ``TILT_PERSIST_S`` (the commanded tilt never exceeds the limit: the controller limits it
   and :class:`~uam_offboard.flight.setpoint.OffboardControl` refuses anything above).

Thrust limits act on every setpoint (clipped to ``thrust_min_norm .. thrust_max_norm``) and
are not a trip. Every trip ends the mission: hold, then land.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uam_offboard.flight.fast import SFP, SFP_SIZE
from uam_offboard.flight.vocabulary import Flag

__all__ = ["SafetyMonitor", "SafetyTrip", "SPEED_PERSIST_S", "TILT_PERSIST_S",
           "TILT_EXCESS_DEG", "GEOFENCE_LOW_MARGIN_M"]

SPEED_PERSIST_S = 0.2        # speed over the limit this long -> trip [s]
TILT_PERSIST_S = 0.3         # measured tilt over limit + excess this long -> trip [s]
TILT_EXCESS_DEG = 15.0       # measured tilt may exceed the command limit by this [deg]
GEOFENCE_LOW_MARGIN_M = 0.3  # below min_altitude_m by more than this while tracking [m]


@dataclass(frozen=True)
class SafetyTrip:
    """Why the app stops: ``kind`` (a short name), a one-line ``message``, the log ``flag``."""

    kind: str
    message: str
    flag: int
    t_s: float


class SafetyMonitor:
    """Pure safety checks (see the module docstring). ``safety`` is a mission SafetySpec."""

    def __init__(self, safety):
        self.safety = safety
        self._invalid_since = math.nan
        self._fast_since = math.nan
        self._tilted_since = math.nan
        self._send_failing_since = math.nan

    def fast_params(self) -> np.ndarray:
        """The float rules' constants for the flight core's compiled tracking call
        (flight/fast.py ``SFP``; its verdict comes back to :meth:`check_fast`)."""
        s = self.safety
        g = s.geofence
        p = np.full(SFP_SIZE, math.nan)
        if g.shape == "box":
            p[SFP.box] = 1.0
            p[[SFP.lo_x, SFP.lo_y, SFP.lo_z]] = [float(v) for v in g.min_m]
            p[[SFP.hi_x, SFP.hi_y, SFP.hi_z]] = [float(v) for v in g.max_m]
        else:
            p[SFP.box] = 0.0
            r = float(g.radius_m)
            # x^2 + y^2 at most this: math.hypot(x, y) <= r for sure (1e-12 covers the
            # rounding of both; a NaN or negative radius: never sure, the rule decides)
            p[SFP.radius_sq_in] = r * r * (1.0 - 1e-12) if r >= 0.0 else -math.inf
            p[SFP.max_alt] = float(g.max_altitude_m)
        p[SFP.low_z] = s.min_altitude_m - GEOFENCE_LOW_MARGIN_M     # rule 5's sum
        p[SFP.max_speed] = s.max_speed_m_s
        p[SFP.tilt_trip_deg] = s.max_tilt_deg + TILT_EXCESS_DEG      # rule 7's sum
        return p

    def check_fast(self, t_s: float, age_any_s: float, state_age_s: float,
                   control_valid: bool, tracking: bool, send_failed: bool, safe: float,
                   low: float, pos_m: np.ndarray, vel_m_s: np.ndarray,
                   tilt_deg: float) -> SafetyTrip | None:
        """:meth:`check` (positional) with the compiled call's verdict on the float rules
        (``safe``, ``low``: flight/fast.py ``RES``) for ``pos_m``, ``vel_m_s`` and
        ``tilt_deg``: when every rule is plainly clear, what :meth:`check` does then (no
        trip, every persistence timer cleared); otherwise :meth:`check` itself decides."""
        s = self.safety
        if (safe and control_valid and not send_failed and age_any_s <= s.link_lost_s
                and state_age_s <= s.stale_telemetry_s and not (tracking and low)):
            self._invalid_since = self._fast_since = self._tilted_since = math.nan
            self._send_failing_since = math.nan
            return None
        return self.check(t_s, age_any_s=age_any_s, state_age_s=state_age_s, pos_m=pos_m,
                          vel_m_s=vel_m_s, tilt_deg=tilt_deg, control_valid=control_valid,
                          tracking=tracking, send_failed=send_failed)

    def reset(self) -> None:
        self._invalid_since = self._fast_since = self._tilted_since = math.nan
        self._send_failing_since = math.nan

    def check(self, t_s: float, *, age_any_s: float, state_age_s: float, pos_m: np.ndarray,
              vel_m_s: np.ndarray, tilt_deg: float, control_valid: bool,
              tracking: bool, send_failed: bool = False) -> SafetyTrip | None:
        """One tick's verdict. ``pos_m``/``vel_m_s`` z-up, home-relative (the mission frame);
        ``tilt_deg`` the measured tilt; ``tracking`` True in the tracking phase;
        ``send_failed`` True when this tick's setpoint send failed."""
        s = self.safety
        if not age_any_s <= s.link_lost_s:
            return SafetyTrip("link_lost", f"link lost: no message from the vehicle for "
                              f"{age_any_s:.2f} s (> {s.link_lost_s:g} s)", Flag.LINK_LOST, t_s)
        if not state_age_s <= s.stale_telemetry_s:
            return SafetyTrip("stale_telemetry", f"stale telemetry: state {state_age_s:.3f} s "
                              f"old (> {s.stale_telemetry_s:g} s)", Flag.TELEMETRY_STALE, t_s)
        if send_failed:
            if math.isnan(self._send_failing_since):
                self._send_failing_since = t_s
            if t_s - self._send_failing_since > s.stale_telemetry_s:
                return SafetyTrip("setpoint_send_failed", "setpoint sends failing for "
                                  f"{t_s - self._send_failing_since:.2f} s (> "
                                  f"{s.stale_telemetry_s:g} s)", Flag.SEND_FAILED, t_s)
        else:
            self._send_failing_since = math.nan
        if control_valid:
            self._invalid_since = math.nan
        else:
            if math.isnan(self._invalid_since):
                self._invalid_since = t_s
            if t_s - self._invalid_since >= s.stale_telemetry_s:
                return SafetyTrip("control_invalid", "the controller gave no valid setpoint "
                                  f"for {t_s - self._invalid_since:.2f} s",
                                  Flag.CONTROL_INVALID, t_s)
        x, y, z = float(pos_m[0]), float(pos_m[1]), float(pos_m[2])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return None   # covered by the staleness / validity rules
        if not s.geofence.contains(pos_m):
            return SafetyTrip("geofence", f"geofence: position ({pos_m[0]:.2f}, {pos_m[1]:.2f}, "
                              f"{pos_m[2]:.2f}) m from home is outside the "
                              f"{s.geofence.describe()}", Flag.GEOFENCE, t_s)
        if tracking and z < s.min_altitude_m - GEOFENCE_LOW_MARGIN_M:
            return SafetyTrip("geofence", f"geofence: height {pos_m[2]:.2f} m below the "
                              f"minimum {s.min_altitude_m:g} m", Flag.GEOFENCE, t_s)
        vx, vy, vz = float(vel_m_s[0]), float(vel_m_s[1]), float(vel_m_s[2])
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > s.max_speed_m_s:
            if math.isnan(self._fast_since):
                self._fast_since = t_s
            if t_s - self._fast_since >= SPEED_PERSIST_S:
                return SafetyTrip("speed", f"speed {speed:.2f} m/s above the limit "
                                  f"{s.max_speed_m_s:g} m/s", Flag.SAFETY_HOLD, t_s)
        else:
            self._fast_since = math.nan
        if tilt_deg > s.max_tilt_deg + TILT_EXCESS_DEG:
            if math.isnan(self._tilted_since):
                self._tilted_since = t_s
            if t_s - self._tilted_since >= TILT_PERSIST_S:
                return SafetyTrip("tilt", f"tilt {tilt_deg:.1f} deg above the limit "
                                  f"{s.max_tilt_deg:g} + {TILT_EXCESS_DEG:g} deg",
                                  Flag.SAFETY_HOLD, t_s)
        else:
            self._tilted_since = math.nan
        return None
