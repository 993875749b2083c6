"""One compiled call per control tick of the flying app (issue 14 item 6): the state
packing (Eq. 2), the law (``kernels.controller_step``, Eq. 16-23) and the attitude the app
sends (the desired attitude of Eq. 22, led by the command filter's rate) in one numba call,
so the tick pays Python's call overhead once instead of for a dozen small numpy steps.

Numbers in, numbers out, like ``kernels.py`` (whose helpers it calls and does not copy):

- :func:`pack_step` - ``q``/``qd`` from the z-up state, the reference vector from its
  fields, then ``controller_step``; returns ``STEP_OK``, ``STEP_SINGULAR`` (cos(pitch) = 0:
  Q(Phi) of Eq. 2 has no inverse) or ``STEP_INVALID`` (the kernel refused non-finite input).
- :func:`led_attitude_into` - ``Phi_sp = Phi_d + lead dPhi_d/dt`` with the common
  roll/pitch scale that keeps the tilt limit (``UamController.led_attitude``'s rule).

``pack_step`` checks the arrays' sizes (STEP_BAD_STATE / STEP_BAD_REF) before it reads.

``UamController.step`` and ``UamController.step_packed`` are the Python faces of it; the
parity with the previous path (``np.linalg.solve`` of Q, ``pack_reference``, the Python lead)
is pinned by tests/unit/test_control_kernels_layout.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from uam_offboard import _numba_cache
from uam_offboard.control.kernels import controller_step
from uam_offboard.control.layout import N_OUT, N_REF, N_STATE, OUT, REF, STATE
from uam_offboard.control.types import Reference
from uam_offboard.rotations import euler_from_R_into

_numba_cache.install()

__all__ = ["pack_step", "led_attitude_into", "controller_buffer_offsets", "controller_views",
           "CB_HEADER", "quat_to_euler_zyx_into",
           "euler_zyx_to_quat_into", "state_from_ned_into", "STEP_OK", "STEP_SINGULAR",
           "STEP_INVALID", "STEP_BAD_STATE", "STEP_BAD_REF"]

STEP_OK, STEP_SINGULAR, STEP_INVALID, STEP_BAD_STATE, STEP_BAD_REF = 0, 1, 2, 3, 4

# pack_step writes every field of Reference by name: a new field must be added there too
_PACKED_REF = ("pos_m", "vel_m_s", "acc_m_s2", "yaw_rad", "yaw_rate_rad_s", "arm_rad",
               "arm_rate_rad_s", "arm_acc_rad_s2")
if tuple(f.name for f in dataclasses.fields(Reference)) != _PACKED_REF:
    raise RuntimeError("control/fused.py: pack_step does not pack every Reference field")


@njit(cache=True, nogil=True)
def pack_step(t, dt, pos, vel, eul, omega, arm, arm_rate,
              r_pos, r_vel, r_acc, r_yaw, r_yaw_rate, r_arm, r_arm_rate, r_arm_acc,
              prm, g, centers, Wp, Wa, st, adapt, att_loop, out, q, qd, ref):
    """State (z-up: pos, vel, ZYX Euler, body rates FLU, arm joints and rates) and the
    reference's fields -> ``q``, ``qd``, ``ref`` (layout REF) -> one controller step.
    A wrong size is reported (STEP_BAD_STATE / STEP_BAD_REF), never read past."""
    if (pos.shape[0] != 3 or vel.shape[0] != 3 or eul.shape[0] != 3 or omega.shape[0] != 3
            or arm.shape[0] != 2 or arm_rate.shape[0] != 2):
        return STEP_BAD_STATE
    if (r_pos.shape[0] != 3 or r_vel.shape[0] != 3 or r_acc.shape[0] != 3
            or r_arm.shape[0] != 2 or r_arm_rate.shape[0] != 2 or r_arm_acc.shape[0] != 2):
        return STEP_BAD_REF
    for i in range(3):
        q[i] = pos[i]
        q[3 + i] = eul[i]
        qd[i] = vel[i]
    q[6] = arm[0]
    q[7] = arm[1]
    qd[6] = arm_rate[0]
    qd[7] = arm_rate[1]
    # Eq. (2): omega_b = Q(Phi) Phidot, Q = [[1, 0, -sp], [0, cr, sr cp], [0, -sr, cr cp]];
    # its inverse in closed form: [[1, sr tp, cr tp], [0, cr, -sr], [0, sr/cp, cr/cp]]
    cr, sr = math.cos(eul[0]), math.sin(eul[0])
    cp, sp = math.cos(eul[1]), math.sin(eul[1])
    if cp == 0.0:
        return STEP_SINGULAR
    p, qq, r = omega[0], omega[1], omega[2]
    tp = sp / cp
    qd[3] = p + sr * tp * qq + cr * tp * r
    qd[4] = cr * qq - sr * r
    qd[5] = (sr * qq + cr * r) / cp
    for i in range(3):
        ref[REF.pos_m + i] = r_pos[i]
        ref[REF.vel_m_s + i] = r_vel[i]
        ref[REF.acc_m_s2 + i] = r_acc[i]
    ref[REF.yaw_rad] = r_yaw
    ref[REF.yaw_rate_rad_s] = r_yaw_rate
    for i in range(2):
        ref[REF.arm_rad + i] = r_arm[i]
        ref[REF.arm_rate_rad_s + i] = r_arm_rate[i]
        ref[REF.arm_acc_rad_s2 + i] = r_arm_acc[i]
    if not controller_step(t, dt, q, qd, ref, prm, g, centers, Wp, Wa, st, adapt, att_loop,
                           out):
        return STEP_INVALID
    return STEP_OK


@njit(cache=True, nogil=True)
def led_attitude_into(out, st, lead_s, cos_max_tilt, eul):
    """``eul`` = the last step's desired attitude (ZYX, z-up) led by ``lead_s`` of the
    command filter's rate; roll and pitch scaled down together (bisection, 40 halvings)
    when the lead would tilt beyond the limit (``cos_max_tilt`` = cos of it)."""
    for i in range(3):
        eul[i] = out[OUT.euler_d_zyx_rad + i]
    if lead_s <= 0.0 or st[STATE.filt_init] < 0.5:
        return
    for i in range(3):
        eul[i] += lead_s * st[STATE.filt_rate_zyx_rad_s + i]
    if math.cos(eul[0]) * math.cos(eul[1]) < cos_max_tilt:
        lo, hi = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if math.cos(mid * eul[0]) * math.cos(mid * eul[1]) >= cos_max_tilt:
                lo = mid
            else:
                hi = mid
        eul[0] *= lo
        eul[1] *= lo


@njit(cache=True, nogil=True)
def quat_to_euler_zyx_into(q, eul):
    """``rotations.quat_to_euler_zyx`` compiled: R of the quaternion [w, x, y, z] (the same
    expressions as ``rotations.quat_to_R``), then ``euler_from_R_into`` (Eq. 22's ZYX
    extraction). Any frame: the angles are of the rotation the quaternion is in. A wrong
    size gives NaN."""
    if q.shape[0] != 4 or eul.shape[0] != 3:
        for i in range(eul.shape[0]):
            eul[i] = math.nan
        return
    w, x, y, z = q[0], q[1], q[2], q[3]
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n if n > 0.0 else 0.0
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - s * (y * y + z * z)
    R[0, 1] = s * (x * y - w * z)
    R[0, 2] = s * (x * z + w * y)
    R[1, 0] = s * (x * y + w * z)
    R[1, 1] = 1.0 - s * (x * x + z * z)
    R[1, 2] = s * (y * z - w * x)
    R[2, 0] = s * (x * z - w * y)
    R[2, 1] = s * (y * z + w * x)
    R[2, 2] = 1.0 - s * (x * x + y * y)
    euler_from_R_into(R, eul)


@njit(cache=True, nogil=True)
def euler_zyx_to_quat_into(roll, pitch, yaw, q):
    """``rotations.euler_zyx_to_quat`` compiled (the same expressions, in the same order),
    into ``q`` (4,): the setpoint path's NED quaternion without a temporary array."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy


@njit(cache=True, nogil=True)
def state_from_ned_into(pos_ned, vel_ned, q_ned, omega_frd, home_ned, predict_s, pos, vel,
                        eul, omega):
    """The numeric part of ``flight.setpoint.state_from_telemetry`` in one call: position
    ``S ((p_ned - home) + v_ned predict_s)`` (no prediction when ``predict_s`` is 0),
    velocity ``S v_ned``, the ZYX angles of ``q_ned`` changed to z-up (roll, -pitch, -yaw),
    rates ``S omega_frd``; frames.S = diag(1, -1, -1) as products by +-1 (exact), the same
    operations in the same order as the numpy expressions it replaces. Returns False (and
    writes nothing) when a size is wrong."""
    if (pos_ned.shape[0] != 3 or vel_ned.shape[0] != 3 or q_ned.shape[0] != 4
            or omega_frd.shape[0] != 3 or home_ned.shape[0] != 3 or pos.shape[0] != 3
            or vel.shape[0] != 3 or eul.shape[0] != 3 or omega.shape[0] != 3):
        return False
    for i in range(3):
        p = pos_ned[i] - home_ned[i]
        if predict_s != 0.0:
            p += vel_ned[i] * predict_s
        sv = 1.0 if i == 0 else -1.0
        pos[i] = p * sv
        vel[i] = vel_ned[i] * sv
        omega[i] = omega_frd[i] * sv
    quat_to_euler_zyx_into(q_ned, eul)
    eul[1] = -eul[1]
    eul[2] = -eul[2]
    return True


# ---------------------------------------------------------------- one buffer per controller
# UamController keeps its arrays (parameters, gains, RBF centres and weights, memory,
# outputs and the step's work arrays) as views of one float64 buffer, so a compiled caller
# takes the controller as one argument: numba's dispatch costs about 0.1 us per array
# argument warm and 1 us cold (flight/fast.py). The buffer starts with a header of
# CB_HEADER numbers: the sizes of the parameter and gain vectors and the number of centres.
CB_HEADER = 3


def _controller_buffer_offsets(n_prm, n_gains, nc):
    """Start of each region of a controller buffer (and its end): prm, g, centers (2, nc),
    W_pos (3, nc), W_att (3, nc), state, out, ref, q (8), qd (8), led (3)."""
    o_prm = CB_HEADER
    o_g = o_prm + n_prm
    o_c = o_g + n_gains
    o_wp = o_c + 2 * nc
    o_wa = o_wp + 3 * nc
    o_st = o_wa + 3 * nc
    o_out = o_st + N_STATE
    o_ref = o_out + N_OUT
    o_q = o_ref + N_REF
    o_qd = o_q + 8
    o_led = o_qd + 8
    return o_prm, o_g, o_c, o_wp, o_wa, o_st, o_out, o_ref, o_q, o_qd, o_led, o_led + 3


#: the offsets from Python (UamController) and from compiled code (controller_views): the
#: same function
controller_buffer_offsets = _controller_buffer_offsets
_offsets_nb = njit(cache=True, nogil=True)(_controller_buffer_offsets)


@njit(cache=True, nogil=True)
def controller_views(cb):
    """The controller's arrays as views of its buffer ``cb``: (prm, g, centers, W_pos,
    W_att, state, out, ref, q, qd)."""
    n_prm, n_gains, nc = int(cb[0]), int(cb[1]), int(cb[2])
    o_prm, o_g, o_c, o_wp, o_wa, o_st, o_out, o_ref, o_q, o_qd, o_led, _ = _offsets_nb(
        n_prm, n_gains, nc)
    return (cb[o_prm:o_g], cb[o_g:o_c], cb[o_c:o_wp].reshape((2, nc)),
            cb[o_wp:o_wa].reshape((3, nc)), cb[o_wa:o_st].reshape((3, nc)), cb[o_st:o_out],
            cb[o_out:o_ref], cb[o_ref:o_q], cb[o_q:o_qd], cb[o_qd:o_led])
