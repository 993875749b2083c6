"""Data passed into and out of the control library. All vectors are in the paper's z-up
frames (world NWU, body FLU); see uam_offboard/frames.py for the one conversion to NED/FRD.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _z(n: int):
    return field(default_factory=lambda: np.zeros(n))


@dataclass(slots=True)
class Reference:
    """Desired trajectory sample r(t) for the body point p and the arm (z-up world).

    ``acc_m_s2`` is the feed-forward pddot_d of Eq. (18); the arm terms let the controller
    know where the arm will be (the arm is ours: its joint trajectory is part of the mission).
    """

    pos_m: np.ndarray = _z(3)
    vel_m_s: np.ndarray = _z(3)
    acc_m_s2: np.ndarray = _z(3)
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    arm_rad: np.ndarray = _z(2)
    arm_rate_rad_s: np.ndarray = _z(2)
    arm_acc_rad_s2: np.ndarray = _z(2)


@dataclass(slots=True)
class VehicleState:
    """Estimated state of the vehicle (z-up world NWU, body FLU), time-stamped.

    ``euler_rad`` = (roll, pitch, yaw) ZYX; ``omega_b_rad_s`` body rates (FLU); the Euler
    rates of Eq. (2) follow from Q(Phi)^-1 omega_b.
    """

    t_s: float = 0.0
    pos_m: np.ndarray = _z(3)
    vel_m_s: np.ndarray = _z(3)
    euler_rad: np.ndarray = _z(3)
    omega_b_rad_s: np.ndarray = _z(3)
    arm_rad: np.ndarray = _z(2)
    arm_rate_rad_s: np.ndarray = _z(2)
