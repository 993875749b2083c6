"""The one module that converts between MAVLink's frames and the paper's z-up frame.

MAVLink / PX4: world LOCAL_NED (x north, y east, z down), body FRD (forward, right, down).
Paper (and every pure core of this package): world NWU (x north, y west, z up), body FLU
(forward, left, up). Both changes are the same rotation S = diag(1, -1, -1) (pi about x), so

    p_zup = S p_ned,   R_zup = S R_ned S,   omega_flu = S omega_frd,
    roll_zup = roll_ned, pitch_zup = -pitch_ned, yaw_zup = -yaw_ned,
    q_zup = [w, x, -y, -z] of q_ned (both world <- body, scalar first).

Thrust: PX4's normalised thrust points along -z_FRD = +z_FLU; the paper's tau_p is a force
in the z-up world. Round-trip tests in tests/unit/test_frames.py pin all of it.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "S", "ned_to_zup", "zup_to_ned", "frd_to_flu", "flu_to_frd", "R_ned_to_zup",
    "R_zup_to_ned", "quat_ned_to_zup", "quat_zup_to_ned", "euler_ned_to_zup",
    "euler_zup_to_ned",
]

S = np.diag([1.0, -1.0, -1.0])
_SV = np.array([1.0, -1.0, -1.0])


def ned_to_zup(v_ned) -> np.ndarray:
    """World vector NED -> NWU (positions, velocities, accelerations, forces)."""
    return np.asarray(v_ned, dtype=float) * _SV


zup_to_ned = ned_to_zup  # S is its own inverse
frd_to_flu = ned_to_zup  # body vectors: rates, torques
flu_to_frd = ned_to_zup


def R_ned_to_zup(R_ned: np.ndarray) -> np.ndarray:
    return S @ R_ned @ S


R_zup_to_ned = R_ned_to_zup


def quat_ned_to_zup(q_ned) -> np.ndarray:
    q = np.asarray(q_ned, dtype=float)
    return np.array([q[0], q[1], -q[2], -q[3]])


quat_zup_to_ned = quat_ned_to_zup


def euler_ned_to_zup(roll_rad: float, pitch_rad: float, yaw_rad: float):
    return roll_rad, -pitch_rad, -yaw_rad


euler_zup_to_ned = euler_ned_to_zup
