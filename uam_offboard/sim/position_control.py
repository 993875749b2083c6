"""PX4-like position and velocity control inside the simulator (what ``mc_pos_control``'s
``PositionControl`` does), used by HOLD/LOITER, TAKEOFF, LAND and
SET_POSITION_TARGET_LOCAL_NED. Numba kernels on the plant's z-up world (NWU).

Pipeline, as in PX4 (setpoints that are NaN are "not set"):
  position P -> velocity setpoint (+ feed-forward), speed limited (horizontal norm, up, down)
  velocity PID (D on the measured velocity, filtered) -> acceleration setpoint
  acceleration -> thrust vector: body z along (a_x, a_y, g + a_z), tilt limited, collective
  thrust scaled by the hover thrust and projected on the tilted axis, then vertical
  priority with a horizontal margin (MPC_THR_XY_MARG), tracking anti-windup horizontally
  and conditional integration vertically
  thrust vector + yaw -> attitude setpoint (quaternion) + collective thrust.
Thrust here is *relative* thrust (linear in force, 1 = max_thrust_n); the vehicle turns it
into normalised thrust with the inverse THR_MDL_FAC curve (sim/propulsion.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from uam_offboard.config import param
from uam_offboard.rotations import quat_from_R_into

__all__ = ["PositionControlParams", "position_control", "attitude_from_thrust"]


@dataclass(frozen=True)
class PositionControlParams:
    """Gains and limits of the sim's position controller (PX4 MPC_* defaults)."""

    pos_p: tuple[float, float] = param((0.95, 1.0), unit="1/s", doc="position P, horizontal "
                                       "and vertical (MPC_XY_P, MPC_Z_P)", lo=0.0, hi=20.0,
                                       length=2)
    vel_p: tuple[float, float] = param((1.8, 4.0), unit="1/s", doc="velocity P "
                                       "(MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC)", lo=0.0, hi=50.0,
                                       length=2)
    vel_i: tuple[float, float] = param((0.4, 2.0), unit="1/s^2", doc="velocity I "
                                       "(MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC)", lo=0.0, hi=50.0,
                                       length=2)
    vel_d: tuple[float, float] = param((0.2, 0.0), unit="-", doc="velocity D "
                                       "(MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC)", lo=0.0, hi=10.0,
                                       length=2)
    vel_max_xy_m_s: float = param(5.0, unit="m/s", doc="horizontal speed limit when the "
                                  "command gives none (MPC_XY_CRUISE)", lo=0.1, hi=30.0)
    vel_max_up_m_s: float = param(3.0, unit="m/s", doc="climb-rate limit (MPC_Z_VEL_MAX_UP)",
                                  lo=0.1, hi=20.0)
    vel_max_down_m_s: float = param(1.5, unit="m/s", doc="descent-rate limit "
                                    "(MPC_Z_VEL_MAX_DN)", lo=0.1, hi=20.0)
    thr_xy_margin: float = param(0.3, unit="-", doc="horizontal thrust kept free when "
                                 "vertical control saturates (MPC_THR_XY_MARG)", lo=0.0, hi=0.5)
    vel_dot_cutoff_hz: float = param(5.0, unit="Hz", doc="low-pass on the velocity derivative "
                                     "of the D term", lo=0.5, hi=100.0)

    def vector(self) -> np.ndarray:
        """Layout: pos_p(2) vel_p(2) vel_i(2) vel_d(2) margin fc."""
        return np.array([*self.pos_p, *self.vel_p, *self.vel_i, *self.vel_d,
                         self.thr_xy_margin, self.vel_dot_cutoff_hz], dtype=np.float64)


@njit(cache=True, nogil=True)
def attitude_from_thrust(thr, yaw_rad, out_q):
    """PX4 bodyzToAttitude (z-up): body z along the thrust vector, heading yaw_rad.
    Returns the collective (norm of thr)."""
    n = math.sqrt(thr[0] * thr[0] + thr[1] * thr[1] + thr[2] * thr[2])
    if n < 1e-9:
        bz0, bz1, bz2 = 0.0, 0.0, 1.0
    else:
        bz0, bz1, bz2 = thr[0] / n, thr[1] / n, thr[2] / n
    yc0, yc1 = -math.sin(yaw_rad), math.cos(yaw_rad)  # y_C, the level body y at this yaw
    bx0, bx1, bx2 = yc1 * bz2, -yc0 * bz2, yc0 * bz1 - yc1 * bz0  # y_C x body_z
    m = math.sqrt(bx0 * bx0 + bx1 * bx1 + bx2 * bx2)
    if m < 1e-9:  # thrust horizontal and along y_C: any x orthogonal to it
        bx0, bx1, bx2 = 0.0, 0.0, 1.0
    else:
        bx0, bx1, bx2 = bx0 / m, bx1 / m, bx2 / m
    by0 = bz1 * bx2 - bz2 * bx1
    by1 = bz2 * bx0 - bz0 * bx2
    by2 = bz0 * bx1 - bz1 * bx0
    R = np.empty((3, 3))
    R[0, 0], R[1, 0], R[2, 0] = bx0, bx1, bx2
    R[0, 1], R[1, 1], R[2, 1] = by0, by1, by2
    R[0, 2], R[1, 2], R[2, 2] = bz0, bz1, bz2
    quat_from_R_into(R, out_q)
    return n


@njit(cache=True, nogil=True)
def position_control(pos, vel, pos_sp, vel_ff, yaw_sp, lim, st, gains, hover_rel, rel_min,
                     rel_max, tilt_max_rad, g, dt, out_q, out_vel_sp):
    """One update of the position/velocity controller (z-up world).

    pos, vel (3,): state. pos_sp, vel_ff (3,): setpoints, NaN = not set per axis (an axis with
    neither holds zero velocity). lim (3,): horizontal, up, down speed limits (m/s).
    st (9,): velocity integrator (0:3, m/s^2), filtered velocity derivative (3:6), previous
    velocity (6:9); the caller resets the integrator while landed. Returns the collective relative thrust; writes the
    attitude setpoint (out_q) and the velocity setpoint used (out_vel_sp).
    """
    kp_xy, kp_z, kv_xy, kv_z = gains[0], gains[1], gains[2], gains[3]
    ki_xy, ki_z, kd_xy, kd_z = gains[4], gains[5], gains[6], gains[7]
    margin, fc = gains[8], gains[9]
    vsp = np.zeros(3)
    for i in range(3):
        v = 0.0
        if math.isfinite(pos_sp[i]):
            v = (kp_xy if i < 2 else kp_z) * (pos_sp[i] - pos[i])
        if math.isfinite(vel_ff[i]):
            v += vel_ff[i]
        vsp[i] = v
    nxy = math.hypot(vsp[0], vsp[1])
    if nxy > lim[0]:
        vsp[0] *= lim[0] / nxy
        vsp[1] *= lim[0] / nxy
    vsp[2] = min(max(vsp[2], -lim[2]), lim[1])
    for i in range(3):
        out_vel_sp[i] = vsp[i]
    # velocity PID (D on the measurement, low-passed)
    a = 1.0 - math.exp(-2.0 * math.pi * fc * dt)
    verr = np.empty(3)
    acc = np.empty(3)
    for i in range(3):
        st[3 + i] += a * ((vel[i] - st[6 + i]) / dt - st[3 + i])
        st[6 + i] = vel[i]
        verr[i] = vsp[i] - vel[i]
        kv = kv_xy if i < 2 else kv_z
        kd = kd_xy if i < 2 else kd_z
        acc[i] = kv * verr[i] + st[i] - kd * st[3 + i]
    # acceleration -> thrust direction (specific force g e3 + a), tilt limited
    bz = np.empty(3)
    bz[0], bz[1], bz[2] = acc[0], acc[1], g + acc[2]
    n = math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
    if n < 1e-9:
        bz[0], bz[1], bz[2] = 0.0, 0.0, 1.0
    else:
        for i in range(3):
            bz[i] /= n
    cos_max = math.cos(tilt_max_rad)
    if bz[2] < cos_max:
        h = math.hypot(bz[0], bz[1])
        sin_max = math.sin(tilt_max_rad)
        if h < 1e-9:
            bz[0], bz[1] = sin_max, 0.0
        else:
            bz[0], bz[1] = bz[0] / h * sin_max, bz[1] / h * sin_max
        bz[2] = cos_max
    collective = (g + acc[2]) * hover_rel / g / bz[2]
    collective = max(collective, rel_min)
    thr = np.empty(3)
    for i in range(3):
        thr[i] = bz[i] * collective
    # vertical anti-windup: no integration into a saturated vertical thrust
    if (thr[2] <= rel_min and verr[2] <= 0.0) or (thr[2] >= rel_max and verr[2] >= 0.0):
        verr[2] = 0.0
    # vertical priority with a horizontal margin
    txy = math.hypot(thr[0], thr[1])
    alloc = min(txy, margin)
    thr[2] = min(thr[2], math.sqrt(max(rel_max * rel_max - alloc * alloc, 0.0)))
    txy_max = math.sqrt(max(rel_max * rel_max - thr[2] * thr[2], 0.0))
    if txy > txy_max:
        thr[0] *= txy_max / txy
        thr[1] *= txy_max / txy
    # tracking anti-windup horizontally: unwind by what the saturated thrust cannot produce
    ax_p, ay_p = thr[0] * g / hover_rel, thr[1] * g / hover_rel
    if acc[0] * acc[0] + acc[1] * acc[1] > ax_p * ax_p + ay_p * ay_p:
        arw = 2.0 / kv_xy if kv_xy > 0.0 else 0.0
        verr[0] -= arw * (acc[0] - ax_p)
        verr[1] -= arw * (acc[1] - ay_p)
    for i in range(3):
        st[i] += verr[i] * (ki_xy if i < 2 else ki_z) * dt
    st[2] = min(max(st[2], -g), g)
    return attitude_from_thrust(thr, yaw_sp, out_q)
