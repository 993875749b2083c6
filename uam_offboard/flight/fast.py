"""The tracking tick's numbers in one compiled call (issues 13 + 14: the tick's cost).

In flight the loop thread sleeps between ticks and wakes with cold caches, so a tick costs
what the code and the objects it touches cost, several times its back-to-back figure
(docs/flying.md, "Where one tick's time goes"). The common tick - tracking the mission's
r(t), nothing changed - passed through a dozen Python functions and four numba dispatches
(the state, the law, the lead, the quaternion) plus two Python evaluations of r(t). Here
they are one dispatch over preallocated arrays, :func:`tracking_step`, which calls the same
compiled pieces the separate paths call (it copies none of them):

- the state: ``control.fused.state_from_ned_into`` (what ``state_from_telemetry`` calls),
  the arm joints from telemetry when fresh, else r(t)'s;
- r(t): ``mission.reference_into`` (``Mission.reference``'s numbers, into the law's
  reference vector);
- the law: ``control.fused.pack_step`` (``UamController.step_packed``'s call);
- the setpoint: the lead (``fused.led_attitude_into``), the z-up -> NED change, the NED
  quaternion (``fused.euler_zyx_to_quat_into`` / the quaternion's sign change), the tilt and
  PX4's thrust model (``OffboardControl.step``'s expressions, Python's ``min``/``max``
  rules for NaN);
- the error sample: r(t_rx)'s position (``mission.position_at``) against the sample;
- the measured tilt of the attitude quaternion (the safety rule's input).

:class:`~uam_offboard.flight.core.Flight` takes this path when the reference is a
:class:`~uam_offboard.flight.sequencer.TrackRef` of a mission with a reference table and
the state is fresh; otherwise the Python path. Both are the same flight, bit for bit
(tests/unit/test_core_fast_tick.py flies them side by side).
"""

from __future__ import annotations

import math
from collections import namedtuple

from numba import njit

from uam_offboard import _numba_cache
from uam_offboard.control.fused import (
    STEP_OK,
    controller_views,
    euler_zyx_to_quat_into,
    led_attitude_into,
    pack_step,
    state_from_ned_into,
)
from uam_offboard.control.layout import OUT, REF
from uam_offboard.mission.mission import RT_SIZE, position_at, reference_into

_numba_cache.install()

__all__ = ["tracking_step", "FAST_NOT_APPLICABLE", "SPP", "RES", "SFP", "SPP_SIZE", "RES_SIZE",
           "SFP_SIZE", "FB_HDR", "FB_SPP", "FB_SFP", "FB_RES", "FB_SCRATCH", "FB_STATE",
           "FB_SP_Q", "FB_SP_E", "FB_SIZE"]

FAST_NOT_APPLICABLE = -1     # a size is wrong: nothing written, take the Python path


# offsets (namedtuples: numba freezes them into the machine code as constants)
_SppT = namedtuple("Spp", "lead_s cos_max_tilt max_thrust_n thr_mdl_fac one_minus_f_sq "
                   "thrust_lo thrust_hi tilt_invalid_deg")
_ResT = namedtuple("Res", "roll pitch yaw roll_deg pitch_deg yaw_deg tilt_deg thrust_norm "
                   "e0 e1 e2 tilt_meas_deg sp_ok safe low")
_SfpT = namedtuple("Sfp", "box lo_x lo_y lo_z hi_x hi_y hi_z radius_sq_in max_alt low_z "
                   "max_speed tilt_trip_deg")
#: the setpoint parameters (``OffboardControl.fused_params``: its constants)
SPP = _SppT(*range(len(_SppT._fields)))
#: the results: the setpoint's NED angles [rad] and degrees, tilt [deg], normalised thrust,
#: the error sample r - p (z-up) [m], the measured tilt [deg]; 1.0/0.0 verdicts: ``sp_ok``
#: the setpoint passes ``OffboardControl._validate`` (finite, tilt within the limit),
#: ``safe`` the state passes every float rule of ``SafetyMonitor.check`` but the low-height
#: one (position finite and surely inside the geofence, speed and measured tilt not over),
#: ``low`` the height is below the tracking minimum (``SafetyMonitor.check``'s rule 5)
RES = _ResT(*range(len(_ResT._fields)))
#: the safety rules' constants (``SafetyMonitor.fast_params``: the geofence as a box
#: (``box`` 1.0) or a cylinder (0.0: ``radius_sq_in`` a radius squared that is surely
#: inside, ``max_alt``), the low-height threshold, the speed and measured-tilt limits)
SFP = _SfpT(*range(len(_SfpT._fields)))
SPP_SIZE = len(SPP)
RES_SIZE = len(RES)
SFP_SIZE = len(SFP)
# the flight's buffer (Flight._fast_setup): the reference table's header, the setpoint
# constants, the safety constants, the results, scratch, the state (pos, vel, euler, omega: 3 each; arm, arm
# rate: 2 each, VehicleState's order), the NED quaternion and Euler angles sent
# (Setpoint.q_ned, Setpoint.euler_ned_rad)
FB_HDR = 0
FB_SPP = FB_HDR + RT_SIZE
FB_SFP = FB_SPP + SPP_SIZE
FB_RES = FB_SFP + SFP_SIZE
FB_SCRATCH = FB_RES + RES_SIZE
FB_STATE = FB_SCRATCH + 12
FB_SP_Q = FB_STATE + 16
FB_SP_E = FB_SP_Q + 4        # the NED Euler angles sent (Setpoint.euler_ned_rad) [rad]
FB_SIZE = FB_SP_E + 3
_RAD2DEG = 180.0 / math.pi      # CPython's math.degrees factor (radToDeg), the same double


@njit(cache=True, nogil=True, inline="always")
def _min_max_py(x, lo, hi):
    """Python's ``min(max(x, lo), hi)`` for floats (a NaN x stays NaN)."""
    m = lo if lo > x else x
    return hi if hi < m else m


@njit(cache=True, nogil=True, inline="always")
def _max_min_py(x, lo, hi):
    """Python's ``max(lo, min(hi, x))`` for floats (a NaN x gives hi: min(hi, nan) is hi)."""
    m = x if x < hi else hi
    return m if m > lo else lo


@njit(cache=True, nogil=True, inline="always")
def _safety_verdict(sfp, pos, vel, tilt_deg, res):
    """``SafetyMonitor.check``'s float rules on the state the law flies on (z-up, from home):
    ``res[RES.safe]`` 1.0 when the position is finite and surely inside the geofence and
    neither the speed nor the measured tilt is over its limit (NaN is not over, as in the
    Python rules); ``res[RES.low]`` 1.0 when the height is below the tracking minimum. The
    monitor decides on them (flight/safety.py ``SafetyMonitor.check_fast``): anything not
    plainly clear goes to its full rules."""
    x, y, z = pos[0], pos[1], pos[2]
    safe = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    if safe:
        if sfp[SFP.box] != 0.0:
            safe = (sfp[SFP.lo_x] <= x <= sfp[SFP.hi_x] and sfp[SFP.lo_y] <= y <= sfp[SFP.hi_y]
                    and sfp[SFP.lo_z] <= z <= sfp[SFP.hi_z])
        else:
            # math.hypot(x, y) <= radius, decided only when surely so (hypot's last bit may
            # differ from CPython's: near the boundary the Python rule decides)
            safe = x * x + y * y <= sfp[SFP.radius_sq_in] and z <= sfp[SFP.max_alt]
    vx, vy, vz = vel[0], vel[1], vel[2]
    if safe and math.sqrt(vx * vx + vy * vy + vz * vz) > sfp[SFP.max_speed]:
        safe = False
    if safe and tilt_deg > sfp[SFP.tilt_trip_deg]:
        safe = False
    res[RES.safe] = 1.0 if safe else 0.0
    res[RES.low] = 1.0 if z < sfp[SFP.low_z] else 0.0


@njit(cache=True, nogil=True)
def tracking_step(tau, tau_rx, sample, t, dt, predict_s, arm_fresh, adapt, att_loop, tab,
                  pos_ned, vel_ned, q_ned, omega_frd, arm_tl, arm_rate_tl, home, cb, fb):
    """One tracking tick's numbers (module docstring). ``tau``: time into the tracking
    phase; ``tau_rx`` the sample's (read when ``sample``); ``t``, ``dt`` the law's time and
    clamped step; ``tab`` the mission's reference rows; the snapshot's arrays and home;
    ``cb`` the controller's buffer (``UamController.buf``), ``fb`` the flight's (layout
    FB_*: the reference header, the setpoint constants, the results, the state, the NED
    quaternion). Returns FAST_NOT_APPLICABLE (a size is wrong, nothing written) or
    ``pack_step``'s code (STEP_OK: the setpoint and the results are written)."""
    if arm_tl.shape[0] != 2 or arm_rate_tl.shape[0] != 2 or q_ned.shape[0] != 4:
        return FAST_NOT_APPLICABLE
    prm, g, centers, Wp, Wa, st, out, refv, q, qd = controller_views(cb)
    hdr = fb[FB_HDR:FB_HDR + RT_SIZE]
    spp = fb[FB_SPP:FB_SPP + SPP_SIZE]
    res = fb[FB_RES:FB_RES + RES_SIZE]
    scratch = fb[FB_SCRATCH:FB_SCRATCH + 12]
    o = FB_STATE
    s_pos, s_vel, s_eul, s_omega = fb[o:o + 3], fb[o + 3:o + 6], fb[o + 6:o + 9], \
        fb[o + 9:o + 12]
    s_arm, s_arm_rate = fb[o + 12:o + 14], fb[o + 14:o + 16]
    sp_q = fb[FB_SP_Q:FB_SP_Q + 4]
    if not state_from_ned_into(pos_ned, vel_ned, q_ned, omega_frd, home, predict_s, s_pos,
                               s_vel, s_eul, s_omega):
        return FAST_NOT_APPLICABLE
    reference_into(tau, hdr, tab, refv)
    if arm_fresh:
        for k in range(2):
            s_arm[k] = arm_tl[k]
            s_arm_rate[k] = arm_rate_tl[k]
    else:
        for k in range(2):
            s_arm[k] = refv[REF.arm_rad + k]
            s_arm_rate[k] = refv[REF.arm_rate_rad_s + k]
    # the error sample and the measured tilt do not depend on the law
    if sample:
        position_at(tau_rx, hdr, tab, scratch[0:3], scratch[3:9])
        res[RES.e0] = scratch[0] - (pos_ned[0] - home[0])
        res[RES.e1] = scratch[1] - (pos_ned[1] - home[1]) * -1.0
        res[RES.e2] = scratch[2] - (pos_ned[2] - home[2]) * -1.0
    qx, qy = q_ned[1], q_ned[2]
    tilt_meas = math.acos(_max_min_py(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0)) * _RAD2DEG
    res[RES.tilt_meas_deg] = tilt_meas
    _safety_verdict(fb[FB_SFP:FB_SFP + SFP_SIZE], s_pos, s_vel, tilt_meas, res)
    res[RES.sp_ok] = 0.0
    code = pack_step(t, dt, s_pos, s_vel, s_eul, s_omega, s_arm, s_arm_rate,
                     refv[REF.pos_m:REF.pos_m + 3], refv[REF.vel_m_s:REF.vel_m_s + 3],
                     refv[REF.acc_m_s2:REF.acc_m_s2 + 3], refv[REF.yaw_rad],
                     refv[REF.yaw_rate_rad_s], refv[REF.arm_rad:REF.arm_rad + 2],
                     refv[REF.arm_rate_rad_s:REF.arm_rate_rad_s + 2],
                     refv[REF.arm_acc_rad_s2:REF.arm_acc_rad_s2 + 2], prm, g, centers, Wp, Wa,
                     st, adapt, att_loop, out, q, qd, refv)
    if code != STEP_OK:
        return code
    lead = spp[SPP.lead_s]
    if lead <= 0.0:
        e = OUT.euler_d_zyx_rad
        roll, pitch, yaw = out[e], -out[e + 1], -out[e + 2]
        qo = OUT.quat_d_nwu_flu
        sp_q[0], sp_q[1], sp_q[2], sp_q[3] = out[qo], out[qo + 1], -out[qo + 2], -out[qo + 3]
    else:
        led = scratch[9:12]
        led_attitude_into(out, st, lead, spp[SPP.cos_max_tilt], led)
        roll, pitch, yaw = led[0], -led[1], -led[2]
        euler_zyx_to_quat_into(roll, pitch, yaw, sp_q)
    res[RES.roll], res[RES.pitch], res[RES.yaw] = roll, pitch, yaw
    sp_e = fb[FB_SP_E:FB_SP_E + 3]
    sp_e[0], sp_e[1], sp_e[2] = roll, pitch, yaw
    res[RES.tilt_deg] = math.acos(_max_min_py(math.cos(roll) * math.cos(pitch), -1.0,
                                              1.0)) * _RAD2DEG
    res[RES.roll_deg] = roll * _RAD2DEG
    res[RES.pitch_deg] = pitch * _RAD2DEG
    res[RES.yaw_deg] = yaw * _RAD2DEG
    # ThrustModel.thrust_norm, then the mission's clip (thrust_setpoint_norm)
    thrust_n = out[OUT.thrust_n]
    if thrust_n != thrust_n:
        u = math.nan
    else:
        r = _min_max_py(thrust_n / spp[SPP.max_thrust_n], 0.0, 1.0)
        f = spp[SPP.thr_mdl_fac]
        if f < 1e-9:
            u = r
        else:
            u = _min_max_py((-(1.0 - f) + math.sqrt(spp[SPP.one_minus_f_sq] + 4.0 * f * r))
                         / (2.0 * f), 0.0, 1.0)
    u = _min_max_py(u, spp[SPP.thrust_lo], spp[SPP.thrust_hi])
    res[RES.thrust_norm] = u
    # OffboardControl._validate's verdict (it decides again when this is 0.0)
    tilt = res[RES.tilt_deg]
    yaw_deg = res[RES.yaw_deg]
    res[RES.sp_ok] = 1.0 if (math.isfinite(tilt) and math.isfinite(u)
                             and math.isfinite(yaw_deg)
                             and not tilt > spp[SPP.tilt_invalid_deg]) else 0.0
    return code
