"""Rotation math shared by every frame: ZYX Euler angles, rotation matrices, quaternions.

Conventions: ``R`` maps body-frame vectors into the world frame (v_world = R v_body).
Euler angles are ZYX (yaw psi, pitch theta, roll phi): R = Rz(psi) Ry(theta) Rx(phi),
as the paper's R_b. Quaternions are scalar-first [w, x, y, z], Hamilton product, and
represent the same rotation as R (world <- body), which is MAVLink's "LOCAL_NED -> BODY_FRD"
attitude quaternion when the world is NED and the body FRD.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "rot_x", "rot_y", "rot_z", "euler_zyx_to_R", "R_to_euler_zyx", "R_to_quat",
    "euler_from_R_into", "quat_from_R_into",
    "quat_to_R", "euler_zyx_to_quat", "quat_to_euler_zyx", "quat_mul", "quat_conj",
    "euler_rates_matrix_Q",
]


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx_to_R(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (the paper's R_b)."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


@njit(cache=True, nogil=True)
def euler_from_R_into(R, out):
    """ZYX Euler angles of R into out = (roll, pitch, yaw), pitch in [-pi/2, pi/2].

    This is the intent of the paper's Eq. (22): theta = atan2(-R31, sqrt(R11^2 + R21^2)),
    phi = atan2(R32, R33), psi = atan2(R21, R11) (as printed, Eq. 22's phi_d formula uses
    R21/R11, which is the yaw formula; docs/control.md); atan2 per Eq. (23). Compiled, so the
    control kernels and the simulator share it."""
    out[1] = math.atan2(-R[2, 0], math.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2))
    out[0] = math.atan2(R[2, 1], R[2, 2])
    out[2] = math.atan2(R[1, 0], R[0, 0])


@njit(cache=True, nogil=True)
def quat_from_R_into(R, out):
    """Rotation matrix -> unit quaternion [w, x, y, z] with w >= 0 (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sg = 1.0 if w >= 0.0 else -1.0
    out[0], out[1], out[2], out[3] = sg * w / n, sg * x / n, sg * y / n, sg * z / n


def R_to_euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_zyx_to_R`: (roll, pitch, yaw) in rad (see euler_from_R_into)."""
    out = np.empty(3)
    euler_from_R_into(np.ascontiguousarray(R, dtype=np.float64), out)
    return float(out[0]), float(out[1]), float(out[2])


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion [w, x, y, z] with w >= 0 (Shepperd's method)."""
    out = np.empty(4)
    quat_from_R_into(np.ascontiguousarray(R, dtype=np.float64), out)
    return out


def quat_to_R(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n if n > 0.0 else 0.0
    return np.array([
        [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
    ])


def euler_zyx_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quat_to_euler_zyx(q: np.ndarray) -> tuple[float, float, float]:
    return R_to_euler_zyx(quat_to_R(q))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def euler_rates_matrix_Q(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Q(Phi) of Eq. (2): body rates omega_b = Q(Phi) Phidot for ZYX Euler angles."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[1.0, 0.0, -sp], [0.0, cr, sr * cp], [0.0, -sr, cr * cp]])
