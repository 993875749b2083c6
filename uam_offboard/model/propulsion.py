"""Motor and thrust model of the simulator, and its parameters (the vehicle file's
``propulsion:`` section).

Thrust chain (what PX4's SITL airframes and the app's thrust model assume)::

    thrust_norm u in [0, 1]                      (SET_ATTITUDE_TARGET.thrust, our controllers)
    rel_thrust   = f u^2 + (1 - f) u             (PX4 THR_MDL_FAC = f)
    thrust_n     = rel_thrust * max_thrust_n     (collective, along +z of body FLU)

``max_thrust_n`` follows from the hover point: at ``u = hover_thrust_norm`` (MPC_THR_HOVER)
the rotors carry the whole vehicle, body and arm: m_total g = max_thrust_n rel(u_hover).
Thrust and body torques then pass a first-order motor lag (time constant
``motor_time_constant_s``) and are saturated (thrust to [0, max_thrust_n]; torque per axis to
I_b * ``max_ang_acc_rad_s2``).

Torque limits are given as angular-acceleration authority because the paper's Table 1 inertia
(1.24, 1.24, 2.48 kg m^2) is about fifty times that of a real 2.8 kg quadrotor: a limit in
N m taken from a real airframe would leave the Table-1 vehicle almost without attitude
authority. Authority in rad/s^2 scales with whatever inertia the vehicle file gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numba import njit

from uam_offboard.config import from_mapping, param

__all__ = ["PropulsionParams", "rel_thrust", "thrust_norm_from_rel", "max_thrust_n"]


@dataclass(frozen=True)
class PropulsionParams:
    """Propulsion of the simulated vehicle (vehicle file section ``propulsion:``)."""

    hover_thrust_norm: float = param(
        0.5, unit="-", doc="normalised thrust that holds the whole vehicle at hover "
        "(PX4 MPC_THR_HOVER)", lo=0.05, hi=0.95)
    thr_mdl_fac: float = param(
        0.0, unit="-", doc="thrust curve factor f: rel_thrust = f u^2 + (1 - f) u "
        "(PX4 THR_MDL_FAC)", lo=0.0, hi=1.0)
    motor_time_constant_s: float = param(
        0.03, unit="s", doc="first-order lag of collective thrust and body torques",
        lo=0.0, hi=1.0)
    max_tilt_deg: float = param(
        45.0, unit="deg", doc="tilt limit of the sim's position controller (PX4 MPC_TILTMAX_AIR)",
        lo=5.0, hi=89.0)
    max_ang_acc_rad_s2: tuple[float, float, float] = param(
        (25.0, 25.0, 8.0), unit="rad/s^2", doc="torque authority per body axis "
        "(roll, pitch, yaw) as angular acceleration: |tau_i| <= I_i * this", lo=0.1, hi=1000.0,
        length=3)
    min_thrust_norm: float = param(
        0.12, unit="-", doc="lowest thrust the position controller commands in the air "
        "(PX4 MPC_THR_MIN)", lo=0.0, hi=0.5)
    max_thrust_norm: float = param(
        1.0, unit="-", doc="highest thrust the position controller commands (PX4 MPC_THR_MAX)",
        lo=0.1, hi=1.0)

    def __post_init__(self):
        # from_mapping turns a ValueError into a ConfigError naming the file and section
        if self.min_thrust_norm >= self.hover_thrust_norm:
            raise ValueError(f"min_thrust_norm: expected a value below hover_thrust_norm "
                             f"({self.hover_thrust_norm}), got {self.min_thrust_norm!r}")
        if self.max_thrust_norm <= self.hover_thrust_norm:
            raise ValueError(f"max_thrust_norm: expected a value above hover_thrust_norm "
                             f"({self.hover_thrust_norm}), got {self.max_thrust_norm!r}")

    @classmethod
    def from_mapping(cls, mapping, file: str | None = None) -> PropulsionParams:
        """From the raw ``propulsion`` mapping that ``load_vehicle_file`` returns."""
        return from_mapping(cls, mapping or {}, file=file, prefix="propulsion")

    @property
    def hover_rel_thrust(self) -> float:
        return rel_thrust(self.hover_thrust_norm, self.thr_mdl_fac)


@njit(cache=True, nogil=True)
def rel_thrust(thrust_norm: float, thr_mdl_fac: float) -> float:
    """rel_thrust = f u^2 + (1 - f) u (PX4 THR_MDL_FAC); u clipped to [0, 1]."""
    u = min(max(thrust_norm, 0.0), 1.0)
    return thr_mdl_fac * u * u + (1.0 - thr_mdl_fac) * u


@njit(cache=True, nogil=True)
def thrust_norm_from_rel(rel: float, thr_mdl_fac: float) -> float:
    """Inverse of :func:`rel_thrust` on [0, 1] (the root of f u^2 + (1-f) u - rel = 0)."""
    r = min(max(rel, 0.0), 1.0)
    f = thr_mdl_fac
    if f < 1e-9:
        return r
    b = 1.0 - f
    return (-b + math.sqrt(b * b + 4.0 * f * r)) / (2.0 * f)


def max_thrust_n(total_mass_kg: float, gravity_m_s2: float, prop: PropulsionParams) -> float:
    """Collective thrust at u = 1: m_total g = max_thrust_n rel(hover_thrust_norm)."""
    return total_mass_kg * gravity_m_s2 / prop.hover_rel_thrust
