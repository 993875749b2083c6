"""A pilot's sticks: MANUAL_CONTROL in, PX4's manual flight modes out.

MANUAL_CONTROL (PX4 ``mavlink_receiver.cpp`` ``handle_message_manual_control``): ``x`` pitch
(forward +), ``y`` roll (right +), ``r`` yaw (clockwise +), all -1000..1000, ``z`` throttle
0..1000 (PX4 maps z/1000 to its throttle 0..1, then to -1..1 with centre 500). A missing
axis (INT16_MAX) counts as centred. Manual control is *present* while MANUAL_CONTROL keeps
arriving (gap <= ``COM_RC_LOSS_T``); PX4's ``rcAndDataLinkCheck.cpp`` raises
``manual_control_signal_lost`` otherwise.

The mode laws (PX4 ``src/modules/flight_mode_manager/tasks/Manual*``, simplified; the
numbers are PX4 parameters in the sim's table):

- POSCTL (``FlightTaskManualPosition``): horizontal sticks = velocity in the heading frame,
  full deflection ``MPC_VEL_MANUAL``; throttle = climb rate (``MPC_Z_VEL_MAX_UP`` /
  ``MPC_Z_VEL_MAX_DN`` at the ends); yaw stick = yaw rate (``MPC_MAN_Y_MAX``). Sticks inside
  the deadzone (``MPC_HOLD_DZ``) = hold: the position (per horizontal / vertical) is locked
  where the vehicle is when the stick comes back to centre.
- ALTCTL (``FlightTaskManualAltitude``): horizontal sticks = tilt (``MPC_MAN_TILT_MAX``),
  no position hold (the vehicle drifts with the wind); throttle = climb rate, centre = hold
  altitude.
- MANUAL / STABILIZED (``FlightTaskManualAcceleration`` off; ``mc_att_control`` stabilised):
  sticks = tilt and yaw rate; throttle = collective thrust, centre = hover
  (``MPC_THR_CURVE`` 0: 0..0.5 -> ``MPC_MANTHR_MIN``..``MPC_THR_HOVER``, 0.5..1 ->
  hover..1).
- ACRO: sticks = body rates (``MC_ACRO_R_MAX``, ``MC_ACRO_P_MAX``, ``MC_ACRO_Y_MAX``),
  throttle = thrust as in STABILIZED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uam_offboard.rotations import euler_zyx_to_quat

__all__ = ["Sticks", "StickInput", "stick_expo"]

INT16_MAX = 32767
G_M_S2 = 9.80665


@dataclass(frozen=True)
class StickInput:
    """Normalised sticks: pitch, roll, yaw -1..1; throttle 0..1 (0.5 = centre)."""

    pitch: float = 0.0
    roll: float = 0.0
    yaw: float = 0.0
    throttle: float = 0.5

    @classmethod
    def from_message(cls, msg) -> StickInput:
        def axis(v, lo=-1000.0):
            v = float(v)
            if v == INT16_MAX or not math.isfinite(v):
                return None
            return min(max(v, lo), 1000.0) / 1000.0

        x, y, r, z = axis(msg.x), axis(msg.y), axis(msg.r), axis(msg.z, lo=0.0)
        return cls(0.0 if x is None else x, 0.0 if y is None else y, 0.0 if r is None else r,
                   0.5 if z is None else z)

    def deflection(self) -> float:
        """Largest deflection from centre, 0..1 (PX4 COM_RC_STICK_OV compares this)."""
        return max(abs(self.pitch), abs(self.roll), abs(self.yaw),
                   abs(2.0 * self.throttle - 1.0))


def stick_expo(v: float, deadzone: float) -> float:
    """PX4's deadzone (``math::deadzone``): 0 inside, rescaled to -1..1 outside."""
    if abs(v) <= deadzone:
        return 0.0
    return math.copysign((abs(v) - deadzone) / (1.0 - deadzone), v)


class Sticks:
    """The pilot's last input and the state of the manual mode laws."""

    def __init__(self):
        self.last: StickInput | None = None
        self.last_t = -math.inf
        self.messages = 0
        self._xy_lock: np.ndarray | None = None
        self._z_lock: float | None = None
        self._yaw_sp: float | None = None
        self._t_prev: float | None = None
        self._vz_int = 0.0

    def receive(self, msg, t_s: float) -> StickInput:
        self.last = StickInput.from_message(msg)
        self.last_t = t_s
        self.messages += 1
        return self.last

    def present(self, t_s: float, loss_t_s: float) -> bool:
        return self.last is not None and t_s - self.last_t <= loss_t_s

    def reset(self) -> None:
        """Entering a manual mode: locks where the vehicle is, heading kept."""
        self._xy_lock = None
        self._z_lock = None
        self._yaw_sp = None
        self._t_prev = None
        self._vz_int = 0.0

    # ------------------------------------------------------------------ shared parts
    def _dt(self, t_s: float) -> float:
        dt = 0.0 if self._t_prev is None else min(max(t_s - self._t_prev, 0.0), 0.1)
        self._t_prev = t_s
        return dt

    def _yaw(self, vehicle, s: StickInput, p, dt: float) -> float:
        if self._yaw_sp is None:
            self._yaw_sp = float(vehicle.euler_ned_rad[2])
        rate = stick_expo(s.yaw, p["MPC_HOLD_DZ"]) * math.radians(p["MPC_MAN_Y_MAX"])
        self._yaw_sp = math.remainder(self._yaw_sp + rate * dt, 2.0 * math.pi)
        return self._yaw_sp

    @staticmethod
    def _climb_rate(s: StickInput, p) -> float:
        """Throttle -> climb rate (NED vz: down +), 0 inside the deadzone."""
        u = stick_expo(2.0 * s.throttle - 1.0, p["MPC_HOLD_DZ"])
        return -u * p["MPC_Z_VEL_MAX_UP"] if u > 0 else -u * p["MPC_Z_VEL_MAX_DN"]

    @staticmethod
    def _thrust(s: StickInput, p) -> float:
        hover = p["MPC_THR_HOVER"]
        lo = p["MPC_MANTHR_MIN"]
        z = s.throttle
        return lo + (hover - lo) * 2.0 * z if z <= 0.5 else hover + (1.0 - hover) * (2.0 * z - 1.0)

    # ------------------------------------------------------------------ mode laws
    def posctl(self, vehicle, t_s: float, p) -> None:
        s = self.last or StickInput()
        dt = self._dt(t_s)
        yaw = self._yaw(vehicle, s, p, dt)
        dz = p["MPC_HOLD_DZ"]
        fwd = stick_expo(s.pitch, dz) * p["MPC_VEL_MANUAL"]
        right = stick_expo(s.roll, dz) * p["MPC_VEL_MANUAL"]
        c, sn = math.cos(yaw), math.sin(yaw)
        vn, ve = c * fwd - sn * right, sn * fwd + c * right
        vd = self._climb_rate(s, p)
        pos = np.full(3, np.nan)
        vel = np.full(3, np.nan)
        here = np.asarray(vehicle.pos_ned_m, dtype=float)
        if fwd == 0.0 and right == 0.0:
            if self._xy_lock is None:
                self._xy_lock = here[:2].copy()
            pos[:2] = self._xy_lock
        else:
            self._xy_lock = None
            vel[:2] = (vn, ve)
        if vd == 0.0:
            if self._z_lock is None:
                self._z_lock = float(here[2])
            pos[2] = self._z_lock
        else:
            self._z_lock = None
            vel[2] = vd
        vehicle.command_position(pos, vel, yaw)

    def altctl(self, vehicle, t_s: float, p) -> None:
        s = self.last or StickInput()
        dt = self._dt(t_s)
        yaw = self._yaw(vehicle, s, p, dt)
        vd = self._climb_rate(s, p)
        z = float(vehicle.pos_ned_m[2])
        vz = float(vehicle.vel_ned_m_s[2])
        if vd == 0.0:
            if self._z_lock is None:
                self._z_lock = z
            vd = min(max(p["MPC_Z_P"] * (self._z_lock - z), -p["MPC_Z_VEL_MAX_UP"]),
                     p["MPC_Z_VEL_MAX_DN"])
        else:
            self._z_lock = None
        # vertical velocity PI (PX4 MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC) -> upward acceleration
        err_up = -(vd - vz)
        self._vz_int = min(max(self._vz_int + p["MPC_Z_VEL_I_ACC"] * err_up * dt, -G_M_S2),
                           G_M_S2)
        acc_up = p["MPC_Z_VEL_P_ACC"] * err_up + self._vz_int
        roll, pitch = self._tilt(s, p)
        tilt_cos = max(math.cos(roll) * math.cos(pitch), 0.3)
        thrust = p["MPC_THR_HOVER"] * (1.0 + acc_up / G_M_S2) / tilt_cos
        vehicle.command_attitude(euler_zyx_to_quat(roll, pitch, yaw),
                                 min(max(thrust, 0.0), 1.0))

    def stabilized(self, vehicle, t_s: float, p) -> None:
        s = self.last or StickInput()
        dt = self._dt(t_s)
        yaw = self._yaw(vehicle, s, p, dt)
        roll, pitch = self._tilt(s, p)
        vehicle.command_attitude(euler_zyx_to_quat(roll, pitch, yaw), self._thrust(s, p))

    def acro(self, vehicle, t_s: float, p) -> None:
        s = self.last or StickInput()
        self._dt(t_s)
        dz = p["MPC_HOLD_DZ"]
        rates = (stick_expo(s.roll, dz) * math.radians(p["MC_ACRO_R_MAX"]),
                 -stick_expo(s.pitch, dz) * math.radians(p["MC_ACRO_P_MAX"]),
                 stick_expo(s.yaw, dz) * math.radians(p["MC_ACRO_Y_MAX"]))
        vehicle.command_rates(np.array(rates), self._thrust(s, p))

    @staticmethod
    def _tilt(s: StickInput, p) -> tuple[float, float]:
        """Sticks -> (roll, pitch) [rad]: the stick vector's length scales MPC_MAN_TILT_MAX."""
        dz = p["MPC_HOLD_DZ"]
        x, y = stick_expo(s.pitch, dz), stick_expo(s.roll, dz)
        n = math.hypot(x, y)
        if n > 1.0:
            x, y = x / n, y / n
        tilt = math.radians(p["MPC_MAN_TILT_MAX"])
        return y * tilt, -x * tilt
