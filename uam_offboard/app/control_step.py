"""One control step of the flying app, without I/O: telemetry (NED/FRD) -> the controller's
z-up state -> control law -> the attitude + thrust setpoint PX4 gets (NED).

This module is where the app converts frames, and it converts with ``uam_offboard.frames``
only:

- position: ``p_zup = S (p_ned - home_ned)`` (home-relative, the mission's frame), predicted
  forward by the sample's age (``p += v age``, age <= ``MAX_PREDICT_S``) so a 50-250 Hz
  stream does not add a lag of up to one sample period to the loop;
- velocity ``v_zup = S v_ned``; attitude ``q_zup = [w, x, -y, -z]`` of ``q_ned``, ZYX Euler
  angles of it; body rates ``omega_flu = S omega_frd``;
- setpoint: the controller's desired attitude (z-up ZYX Euler angles, Eq. 22) -> NED Euler
  angles ``(roll, -pitch, -yaw)`` in degrees (MAVSDK's ``Offboard.set_attitude`` builds the
  SET_ATTITUDE_TARGET quaternion from them, exactly ``quat_zup_to_ned(quat_d)``); thrust in
  newtons -> PX4's normalised thrust through :class:`~uam_offboard.control.thrust.ThrustModel`,
  clipped to the mission's ``thrust_min_norm .. thrust_max_norm``.

Validity is data: a non-finite or stale state, an invalid controller output, a tilt above the
limit or a thrust outside 0..1 gives ``Setpoint.valid = False`` with a reason, and the caller
sends nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uam_offboard.control import ControlOutput, Reference, UamController, VehicleState
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.frames import (
    euler_zup_to_ned,
    frd_to_flu,
    ned_to_zup,
    quat_ned_to_zup,
    quat_zup_to_ned,
)
from uam_offboard.rotations import quat_to_euler_zyx

__all__ = ["Setpoint", "OffboardControl", "state_from_telemetry", "MAX_PREDICT_S",
           "ARM_STALE_S"]

MAX_PREDICT_S = 0.05     # predict the position forward by at most this sample age [s]
ARM_STALE_S = 0.5        # arm joint telemetry older than this: use the commanded joints [s]
TILT_MARGIN_DEG = 0.5    # numerical slack over the controller's own tilt limit [deg]


def state_from_telemetry(snap, home_ned_m: np.ndarray, out: VehicleState,
                         arm_fallback_rad=None, arm_rate_fallback_rad_s=None,
                         *, predict: bool = True) -> bool:
    """Fill ``out`` (z-up, home-relative) from a :class:`~uam_offboard.link.TelemetrySnapshot`.

    Arm joints come from telemetry when fresh (< ``ARM_STALE_S``), else from the fallback
    (the commanded joint trajectory). Returns True when the arm telemetry was used.
    """
    age = snap.age_posvel_s
    pos = snap.pos_ned_m - home_ned_m
    if predict and 0.0 < age < math.inf:
        pos = pos + snap.vel_ned_m_s * min(age, MAX_PREDICT_S)
    out.t_s = snap.t_s
    out.pos_m = ned_to_zup(pos)
    out.vel_m_s = ned_to_zup(snap.vel_ned_m_s)
    out.euler_rad = np.array(quat_to_euler_zyx(quat_ned_to_zup(snap.q_ned)))
    out.omega_b_rad_s = frd_to_flu(snap.omega_frd_rad_s)
    arm_ok = snap.age_arm_s < ARM_STALE_S
    if arm_ok:
        out.arm_rad = snap.arm_rad.copy()
        out.arm_rate_rad_s = snap.arm_rate_rad_s.copy()
    elif arm_fallback_rad is not None:
        out.arm_rad = np.array(arm_fallback_rad, dtype=float)
        out.arm_rate_rad_s = (np.zeros(2) if arm_rate_fallback_rad_s is None
                              else np.array(arm_rate_fallback_rad_s, dtype=float))
    return arm_ok


@dataclass(slots=True)
class Setpoint:
    """What is sent to PX4 (NED): ZYX Euler angles in degrees and normalised thrust."""

    valid: bool = False
    reason: str = "not computed"
    roll_deg: float = math.nan
    pitch_deg: float = math.nan
    yaw_deg: float = math.nan
    thrust_norm: float = math.nan
    tilt_deg: float = math.nan
    euler_ned_rad: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    q_ned: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))


class OffboardControl:
    """The controller library behind PX4's attitude loop: position law + desired attitude
    (``UamController(..., attitude_loop=False)``) + the thrust model + the mission limits.

    ``thrust_min_norm``/``thrust_max_norm`` clip the normalised thrust sent;
    ``max_tilt_deg`` is the controller's own tilt limit (checked again here).
    """

    def __init__(self, controller: UamController, thrust_model: ThrustModel, *,
                 thrust_min_norm: float, thrust_max_norm: float, max_tilt_deg: float):
        if not 0.0 <= thrust_min_norm < thrust_max_norm <= 1.0:
            raise ValueError(f"thrust limits {thrust_min_norm}..{thrust_max_norm}: expected "
                             "0 <= min < max <= 1")
        self.controller = controller
        self.thrust_model = thrust_model
        self.thrust_min_norm = float(thrust_min_norm)
        self.thrust_max_norm = float(thrust_max_norm)
        self.max_tilt_deg = float(max_tilt_deg)
        self.setpoint = Setpoint()
        self.output: ControlOutput | None = None

    def step(self, t_s: float, state: VehicleState, ref: Reference, dt_s: float, *,
             adapt: bool, state_age_s: float, max_state_age_s: float) -> Setpoint:
        """Run the law; fill and return :attr:`setpoint` (valid or not, never raises)."""
        out = self.controller.step(t_s, state, ref, dt_s, adapt=adapt, state_age_s=state_age_s,
                                   max_state_age_s=max_state_age_s)
        self.output = out
        sp = self.setpoint
        if not out.valid:
            sp.valid, sp.reason = False, out.reason
            return sp
        roll, pitch, yaw = euler_zup_to_ned(*(float(v) for v in out.euler_d_rad))
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))))
        u = self.thrust_model.thrust_norm(out.thrust_n)
        u = min(max(u, self.thrust_min_norm), self.thrust_max_norm)
        sp.euler_ned_rad[:] = (roll, pitch, yaw)
        sp.q_ned[:] = quat_zup_to_ned(out.quat_d)
        sp.roll_deg, sp.pitch_deg, sp.yaw_deg = (math.degrees(roll), math.degrees(pitch),
                                                 math.degrees(yaw))
        sp.thrust_norm, sp.tilt_deg = u, tilt
        if not (math.isfinite(tilt) and math.isfinite(u) and math.isfinite(sp.yaw_deg)):
            sp.valid, sp.reason = False, "non-finite setpoint"
        elif tilt > self.max_tilt_deg + TILT_MARGIN_DEG:
            sp.valid, sp.reason = False, f"tilt {tilt:.1f} deg above the limit"
        else:
            sp.valid, sp.reason = True, ""
        return sp
