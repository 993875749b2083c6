"""Ground contact and the PX4-like land detector of the simulator (numba kernels, z-up).

Contact is a unilateral constraint, not a spring: the vehicle's reference point (body COM,
the plant's p) cannot go below the ground plane. The landing gear is taken to be as tall as
the hanging arm, so "on the ground" means p_z = ground (z_ned = home); arm-ground contact is
not modelled. While the normal force N = m g - F_up (F_up = vertical thrust plus external
vertical force) is positive the gear holds the body level, zeroes the vertical and angular
velocities (no sinking, no bouncing) and Coulomb friction holds it horizontally (static
mu_s, sliding mu_k); once N <= 0 the vehicle lifts off. Touch-down is perfectly inelastic,
with a friction impulse on the horizontal velocity.

Land detector (after PX4's MulticopterLandDetector, using only what PX4 can measure:
velocity, thrust setpoint, the velocity setpoint):
  vertical_movement = |v_z| > z_vel_max,  horizontal_movement = |v_xy| > xy_vel_max
  low thrust = u <= u_min + 0.3 (u_hover - u_min);  minimal = u <= u_min + 0.1 (...)
  hit_ground = descent demanded (v_sp,z <= -1.1 z_vel_max) and no vertical movement
  ground_contact: (low thrust or hit_ground) and no movement, held trig/3
  maybe_landed: ground_contact and minimal thrust, held trig/3
  landed: maybe_landed held trig (LNDMC_TRIG_TIME); back to "in air" at once when the
  ground-contact condition fails. Disarmed (idle): landed = physically on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numba import njit

from uam_offboard.config import param

__all__ = ["GroundParams", "ground_contact_nb", "land_detector_nb"]


@dataclass(frozen=True)
class GroundParams:
    """Ground contact and land-detector settings."""

    friction_static: float = param(0.8, unit="-", doc="static friction coefficient of the "
                                   "gear on the ground", lo=0.0, hi=5.0)
    friction_kinetic: float = param(0.6, unit="-", doc="sliding friction coefficient",
                                    lo=0.0, hi=5.0)
    z_vel_max_m_s: float = param(0.5, unit="m/s", doc="land detector: vertical speed "
                                 "limit (LNDMC_Z_VEL_MAX)", lo=0.05, hi=5.0)
    xy_vel_max_m_s: float = param(1.5, unit="m/s", doc="land detector: horizontal speed "
                                  "limit (LNDMC_XY_VEL_MAX)", lo=0.05, hi=10.0)
    trig_time_s: float = param(1.0, unit="s", doc="land detector trigger time "
                               "(LNDMC_TRIG_TIME)", lo=0.05, hi=10.0)
    land_thrust_ramp_per_s: float = param(1.0, unit="1/s", doc="after ground contact in a "
                                          "landing, thrust ramps down at this rate", lo=0.1,
                                          hi=100.0)


@njit(cache=True, nogil=True)
def ground_contact_nb(x_prev, x, contact, f_up_n, f_h, m_tot, g, mu_s, mu_k, dt, z_ground):
    """Enforce the ground after a plant step (x modified in place). f_up_n: thrust and
    external force up (N); f_h (2,): horizontal applied force (N). Returns the new contact
    flag (1.0 / 0.0)."""
    if contact != 0.0:
        N = m_tot * g - f_up_n
        if N <= 0.0:
            if x[2] < z_ground:
                x[2] = z_ground
                x[10] = max(x[10], 0.0)
            return 0.0
        x[2] = z_ground
        x[10] = 0.0
        x[3] = 0.0
        x[4] = 0.0
        x[5] = x_prev[5]
        x[11] = 0.0
        x[12] = 0.0
        x[13] = 0.0
        vp = math.hypot(x_prev[8], x_prev[9])
        fh = math.hypot(f_h[0], f_h[1])
        if vp < 1e-6 and fh <= mu_s * N:
            x[0], x[1], x[8], x[9] = x_prev[0], x_prev[1], 0.0, 0.0  # static friction holds
            return 1.0
        # sliding: the level body translates under the applied horizontal force and Coulomb
        # friction against its motion (the plant's horizontal result is replaced, because
        # the gear's constraint torques, not modelled in the plant step, absorb the
        # rotational part)
        v0 = x_prev[8] + f_h[0] / m_tot * dt
        v1 = x_prev[9] + f_h[1] / m_tot * dt
        v = math.hypot(v0, v1)
        dv = mu_k * N / m_tot * dt
        if v <= dv:
            v0, v1 = 0.0, 0.0
        else:
            v0 -= dv * v0 / v
            v1 -= dv * v1 / v
        x[0] = x_prev[0] + 0.5 * (x_prev[8] + v0) * dt
        x[1] = x_prev[1] + 0.5 * (x_prev[9] + v1) * dt
        x[8], x[9] = v0, v1
        return 1.0
    if x[2] >= z_ground:
        return 0.0
    # touch-down: inelastic, the gear levels the body, friction impulse on v_xy
    vz = x[10]
    x[2] = z_ground
    x[10] = 0.0
    x[3] = 0.0
    x[4] = 0.0
    x[11] = 0.0
    x[12] = 0.0
    x[13] = 0.0
    v = math.hypot(x[8], x[9])
    dv = mu_k * abs(min(vz, 0.0))
    if v <= dv:
        x[8], x[9] = 0.0, 0.0
    else:
        x[8] -= dv * x[8] / v
        x[9] -= dv * x[9] / v
    return 1.0


@njit(cache=True, nogil=True)
def land_detector_nb(idle, contact, vel, u_sp, vel_sp_z, u_hover, u_min, z_vel_max,
                     xy_vel_max, trig, dt, st):
    """Update the land detector. st: [ground_contact, maybe_landed, landed, t_gc, t_ml,
    t_landed] (flags 1.0 / 0.0, timers s)."""
    if idle:
        f = 1.0 if contact != 0.0 else 0.0
        st[0], st[1], st[2] = f, f, f
        st[3], st[4], st[5] = 0.0, 0.0, 0.0
        return
    vert = abs(vel[2]) > z_vel_max
    horiz = math.hypot(vel[0], vel[1]) > xy_vel_max
    low = u_sp <= u_min + 0.3 * (u_hover - u_min)
    minimal = u_sp <= u_min + 0.1 * (u_hover - u_min)
    hit = math.isfinite(vel_sp_z) and vel_sp_z <= -1.1 * z_vel_max and not vert
    gc_cond = (low or hit) and not horiz and not vert
    if not gc_cond:
        st[0], st[1], st[2] = 0.0, 0.0, 0.0
        st[3], st[4], st[5] = 0.0, 0.0, 0.0
        return
    st[3] += dt
    if st[3] >= trig / 3.0:
        st[0] = 1.0
    if st[0] != 0.0 and minimal:
        st[4] += dt
        if st[4] >= trig / 3.0:
            st[1] = 1.0
    else:
        st[4] = 0.0
        st[1] = 0.0
    if st[1] != 0.0:
        st[5] += dt
        if st[5] >= trig:
            st[2] = 1.0
    elif st[2] == 0.0:
        st[5] = 0.0
