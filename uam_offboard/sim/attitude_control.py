"""PX4-like attitude and rate control inside the simulator (what ``mc_att_control`` and
``mc_rate_control`` do on the real vehicle), written as numba kernels on the plant's z-up
frames (world NWU, body FLU; the laws are frame-agnostic).

Attitude (PX4 ``AttitudeControl::update``): quaternion P law with tilt prioritised over yaw.
The desired attitude is split into the shortest rotation that aligns the thrust axis
(``qd_red``) and a yaw rotation about it; the yaw part is scaled by ``yaw_weight`` and the
yaw gain is divided by the same weight, so that a large yaw error never steals roll/pitch
authority. Output: body-rate setpoint (rad/s), limited per axis.

Rate (PX4 ``RateControl::update``): PID per body axis with the derivative on the measured rate
(low-pass filtered), an integrator that is limited, reset while landed, and frozen in the
direction of torque saturation. Unlike PX4 (whose output is a normalised torque for the
mixer) the output here is an angular acceleration, turned into body torque with the vehicle's
inertia: tau = I alpha + omega x (I omega). The gains therefore scale with any inertia; the
defaults are PX4's roll/pitch gain ratios (P : I : D = 0.15 : 0.2 : 0.003) scaled to a rate
bandwidth of about 20 rad/s, which the 30 ms motor lag leaves well damped (zeta ~ 0.65).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from uam_offboard.config import param

__all__ = ["AttitudeControlParams", "attitude_rate_setpoint", "rate_control", "quat_mul_nb"]


@dataclass(frozen=True)
class AttitudeControlParams:
    """Gains of the sim's attitude and rate loops (PX4 MC_* equivalents)."""

    att_p: tuple[float, float, float] = param(
        (6.5, 6.5, 2.8), unit="1/s", doc="attitude P (MC_ROLL_P, MC_PITCH_P, MC_YAW_P)",
        lo=0.0, hi=50.0, length=3)
    yaw_weight: float = param(0.4, unit="-", doc="yaw weight of the tilt-prioritised law "
                              "(MC_YAW_WEIGHT)", lo=0.0, hi=1.0)
    rate_max_rad_s: tuple[float, float, float] = param(
        (3.8, 3.8, 3.5), unit="rad/s", doc="body-rate setpoint limits (MC_ROLLRATE_MAX ...: "
        "220, 220, 200 deg/s)", lo=0.1, hi=30.0, length=3)
    rate_p: tuple[float, float, float] = param(
        (20.0, 20.0, 10.0), unit="rad/s^2 per rad/s", doc="rate P (angular acceleration per "
        "rate error)", lo=0.0, hi=500.0, length=3)
    rate_i: tuple[float, float, float] = param(
        (26.0, 26.0, 2.0), unit="rad/s^2 per rad", doc="rate I", lo=0.0, hi=500.0, length=3)
    rate_d: tuple[float, float, float] = param(
        (0.4, 0.4, 0.0), unit="rad/s^2 per rad/s^2", doc="rate D on the measured rate",
        lo=0.0, hi=10.0, length=3)
    rate_int_lim_rad_s2: tuple[float, float, float] = param(
        (8.0, 8.0, 3.0), unit="rad/s^2", doc="rate integrator limits (MC_RR_INT_LIM ...)",
        lo=0.0, hi=500.0, length=3)
    dterm_cutoff_hz: float = param(30.0, unit="Hz", doc="low-pass on the D term "
                                   "(MC_DTERM_CUTOFF)", lo=1.0, hi=400.0)

    def vector(self) -> np.ndarray:
        """Layout for the kernels: att_p(3) yaw_w rate_max(3) P(3) I(3) D(3) int_lim(3) fc."""
        return np.array([*self.att_p, self.yaw_weight, *self.rate_max_rad_s, *self.rate_p,
                         *self.rate_i, *self.rate_d, *self.rate_int_lim_rad_s2,
                         self.dterm_cutoff_hz], dtype=np.float64)


ATT_VECTOR_LEN = 20


# --------------------------------------------------------------------------- quaternions
@njit(cache=True, nogil=True)
def quat_mul_nb(a, b, out):
    """Hamilton product out = a * b (scalar first)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    out[0] = aw * bw - ax * bx - ay * by - az * bz
    out[1] = aw * bx + ax * bw + ay * bz - az * by
    out[2] = aw * by - ax * bz + ay * bw + az * bx
    out[3] = aw * bz + ax * by - ay * bx + az * bw


@njit(cache=True, nogil=True)
def _dcm_z(q, out):
    """Third column of R(q): the body z axis in the world."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0] = 2.0 * (w * y + x * z)
    out[1] = 2.0 * (y * z - w * x)
    out[2] = w * w - x * x - y * y + z * z


@njit(cache=True, nogil=True)
def _quat_two_vectors(src, dst, out):
    """Shortest rotation taking unit vector src to dst (PX4 Quaternion(src, dst))."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dt = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-6 and dt < 0.0:
        # opposite vectors: rotate pi about an axis orthogonal to src
        ax, ay, az = abs(src[0]), abs(src[1]), abs(src[2])
        if ax < ay:
            ox, oy, oz = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            ox, oy, oz = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        w, x = 0.0, src[1] * oz - src[2] * oy
        y, z = src[2] * ox - src[0] * oz, src[0] * oy - src[1] * ox
    else:
        w, x, y, z = dt + 1.0, cx, cy, cz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    out[0], out[1], out[2], out[3] = w / n, x / n, y / n, z / n


@njit(cache=True, nogil=True, inline="always")
def _qmul(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product in scalars: the expressions of :func:`quat_mul_nb`."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit(cache=True, nogil=True, inline="always")
def _dcm_z_s(w, x, y, z):
    """:func:`_dcm_z` in scalars."""
    return 2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z


@njit(cache=True, nogil=True)
def _quat_two_vectors_s(s0, s1, s2, d0, d1, d2):
    """:func:`_quat_two_vectors` in scalars (the same operations)."""
    cx = s1 * d2 - s2 * d1
    cy = s2 * d0 - s0 * d2
    cz = s0 * d1 - s1 * d0
    dt = s0 * d0 + s1 * d1 + s2 * d2
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-6 and dt < 0.0:
        ax, ay, az = abs(s0), abs(s1), abs(s2)
        if ax < ay:
            ox, oy, oz = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            ox, oy, oz = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        w, x = 0.0, s1 * oz - s2 * oy
        y, z = s2 * ox - s0 * oz, s0 * oy - s1 * ox
    else:
        w, x, y, z = dt + 1.0, cx, cy, cz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


@njit(cache=True, nogil=True)
def attitude_rate_setpoint(q, qd, yawrate_ff, gains, out_rate):
    """PX4 AttitudeControl::update: body-rate setpoint (out_rate, rad/s) from attitude q
    and setpoint qd (both world <- body, scalar first), plus a yaw-rate feed-forward about
    the world vertical (rad/s, NaN = none). ``gains`` is AttitudeControlParams.vector().
    (Scalars throughout, no scratch arrays: the operations of the array form, in order.)"""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    d0, d1, d2, d3 = qd[0], qd[1], qd[2], qd[3]
    e0, e1, e2 = _dcm_z_s(q0, q1, q2, q3)
    f0, f1, f2 = _dcm_z_s(d0, d1, d2, d3)
    r0, r1, r2, r3 = _quat_two_vectors_s(e0, e1, e2, f0, f1, f2)
    if abs(r1) > 1.0 - 1e-5 or abs(r2) > 1.0 - 1e-5:
        # tilt of pi: the reduced attitude is undefined, use the full setpoint
        r0, r1, r2, r3 = d0, d1, d2, d3
    else:
        r0, r1, r2, r3 = _qmul(r0, r1, r2, r3, q0, q1, q2, q3)  # reduced desired attitude
    # q_mix = qred^-1 qd: the yaw rotation left after the tilt; scale it by yaw_weight
    m0, m1, m2, m3 = _qmul(r0, -r1, -r2, -r3, d0, d1, d2, d3)
    if m0 < 0.0:
        m0, m1, m2, m3 = -m0, -m1, -m2, -m3
    yw = gains[3]
    w = min(max(m0, -1.0), 1.0)
    z = min(max(m3, -1.0), 1.0)
    n0, n1, n2, n3 = _qmul(r0, r1, r2, r3, math.cos(yw * math.acos(w)), 0.0, 0.0,
                           math.sin(yw * math.asin(z)))
    # qe = q^-1 qd: error in the body frame; rate = 2 imag(qe) .* P
    g0, g1, g2, g3 = _qmul(q0, -q1, -q2, -q3, n0, n1, n2, n3)
    sgn = 1.0 if g0 >= 0.0 else -1.0
    out_rate[0] = 2.0 * sgn * g1 * gains[0]
    out_rate[1] = 2.0 * sgn * g2 * gains[1]
    p = gains[2]
    p = p / yw if yw > 1e-4 else 0.0
    out_rate[2] = 2.0 * sgn * g3 * p
    if math.isfinite(yawrate_ff):
        # world z in the body: third row of R = R^T e3
        out_rate[0] += 2.0 * (q1 * q3 - q0 * q2) * yawrate_ff
        out_rate[1] += 2.0 * (q2 * q3 + q0 * q1) * yawrate_ff
        out_rate[2] += (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * yawrate_ff
    for i in range(3):
        lim = gains[4 + i]
        out_rate[i] = min(max(out_rate[i], -lim), lim)


@njit(cache=True, nogil=True)
def rate_control(rate_sp, rate, st, gains, inertia, tau_max, dt, landed, tau_out):
    """PX4 RateControl::update producing body torque (N m, tau_out) for the plant.

    ``st`` (12,): integrator (0:3, rad/s^2), previous rate (3:6), filtered rate derivative
    (6:9), saturation sign of the last output (9:12). ``inertia`` (3,) principal, ``tau_max``
    (3,) per-axis torque limits. Integrator reset while ``landed``.
    """
    fc = gains[19]
    a = 1.0 - math.exp(-2.0 * math.pi * fc * dt)
    # no scratch arrays (an allocation costs more than this whole law): I omega in scalars,
    # the angular acceleration alpha parked in tau_out until the Euler equation below
    Iw0, Iw1, Iw2 = inertia[0] * rate[0], inertia[1] * rate[1], inertia[2] * rate[2]
    r0, r1, r2 = rate[0], rate[1], rate[2]
    for i in range(3):
        err = rate_sp[i] - rate[i]
        d_raw = (rate[i] - st[3 + i]) / dt
        st[6 + i] += a * (d_raw - st[6 + i])
        st[3 + i] = rate[i]
        tau_out[i] = gains[7 + i] * err + st[i] - gains[13 + i] * st[6 + i]   # alpha
        if landed:
            st[i] = 0.0
        else:
            # freeze the integrator in the direction the output saturated last step
            if not ((st[9 + i] > 0.0 and err > 0.0) or (st[9 + i] < 0.0 and err < 0.0)):
                # PX4: less integration for large errors (i_factor)
                f = err / math.radians(400.0)
                f = max(0.0, 1.0 - f * f)
                lim = gains[16 + i]
                st[i] = min(max(st[i] + f * gains[10 + i] * err * dt, -lim), lim)
    # tau = I alpha + omega x I omega (rigid-body Euler equation)
    tau_out[0] = inertia[0] * tau_out[0] + r1 * Iw2 - r2 * Iw1
    tau_out[1] = inertia[1] * tau_out[1] + r2 * Iw0 - r0 * Iw2
    tau_out[2] = inertia[2] * tau_out[2] + r0 * Iw1 - r1 * Iw0
    for i in range(3):
        if tau_out[i] > tau_max[i]:
            tau_out[i] = tau_max[i]
            st[9 + i] = 1.0
        elif tau_out[i] < -tau_max[i]:
            tau_out[i] = -tau_max[i]
            st[9 + i] = -1.0
        else:
            st[9 + i] = 0.0
