"""What one tick of ``fly`` writes besides the setpoint: the flight record, the truth record
and the dashboard view. Frames are converted with :mod:`uam_offboard.frames` only; the
record's columns are ``records.flightlog.FLIGHT_SCHEMA``."""

from __future__ import annotations

import math

import numpy as np

from uam_offboard.frames import euler_zup_to_ned, frd_to_flu, ned_to_zup, zup_to_ned
from uam_offboard.rotations import euler_rates_matrix_Q, quat_to_euler_zyx

__all__ = ["fill_record", "fill_control_terms", "fill_truth", "update_view"]


def fill_record(rec, *, t_s: float, now_s: float, snap, tick, out, home_ned_m,
                overruns: int) -> tuple:
    """Fill the preallocated FlightRecord of this tick; returns the measured NED Euler angles."""
    rec.t_s = t_s
    rec.timestamp_us = int(now_s * 1e6)
    rec.pos_ned_m = snap.pos_ned_m
    rec.vel_ned_m_s = snap.vel_ned_m_s
    rec.q_ned = snap.q_ned
    eul_ned = quat_to_euler_zyx(snap.q_ned) if snap.attitude_seq else (math.nan,) * 3
    rec.euler_ned_rad = eul_ned
    rec.omega_frd_rad_s = snap.omega_frd_rad_s
    rec.arm_rad = snap.arm_rad
    rec.arm_rate_rad_s = snap.arm_rate_rad_s
    rec.lateness_ms = tick.lateness_s * 1e3
    rec.period_ms = tick.period_s * 1e3
    age = snap.age_posvel_s
    rec.pos_age_ms = age * 1e3 if math.isfinite(age) else math.nan
    rec.overruns = overruns
    sp, ref = out.setpoint, out.ref
    if sp is not None and ref is not None:
        rec.ref_pos_ned_m = zup_to_ned(ref.pos_m) + home_ned_m
        rec.ref_vel_ned_m_s = zup_to_ned(ref.vel_m_s)
        rec.ref_acc_ned_m_s2 = zup_to_ned(ref.acc_m_s2)
        rec.ref_yaw_ned_rad = euler_zup_to_ned(0.0, 0.0, ref.yaw_rad)[2]
        rec.ref_arm_rad = ref.arm_rad
        rec.q_d_ned = sp.q_ned
        rec.euler_d_ned_rad = sp.euler_ned_rad
        rec.thrust_norm = sp.thrust_norm if sp.valid else math.nan
        return eul_ned
    rec.thrust_norm = math.nan
    return eul_ned


def fill_control_terms(rec, control) -> None:
    """The controller's internals of this tick (z-up), when it ran."""
    o = control.output
    rec.thrust_n = o.thrust_n
    rec.tau_p_zup_n = o.tau_p_n
    rec.s_pos_zup_m_s = o.s_pos
    rec.s_att_zup_rad_s = o.s_att
    rec.f_hat_pos_zup_m_s2 = o.f_hat_pos
    rec.f_hat_att_zup_rad_s2 = o.f_hat_att


def fill_truth(r, tr, *, t_s: float, ts_us: int, euler_zup_rad) -> None:
    """The sim's truth side channel, in the record's z-up terms."""
    r.t_s = t_s
    r.timestamp_us = ts_us
    r.dist_p_zup_n = ned_to_zup(tr.dist_force_ned_n)
    # DIST_T is a body torque (FRD); the record wants tau_Phi = Q(Phi)^T tau_b (Eq. 2)
    eul = euler_zup_rad
    if np.all(np.isfinite(eul)):
        Q = euler_rates_matrix_Q(float(eul[0]), float(eul[1]))
        r.dist_phi_zup_nm = Q.T @ frd_to_flu(tr.dist_torque_frd_nm)
    r.arm_p_zup_n = ned_to_zup(tr.arm_force_ned_n)
    # generalised torque on the NED Euler angles -> on the z-up ones: the same S
    r.arm_phi_zup_nm = ned_to_zup(tr.arm_torque_ned_nm)


def update_view(v, *, snap, out, eul_ned, home_ned_m, stats, rate_hz: float, phase_name: str,
                mission, track_t_s: float) -> None:
    """The dashboard's numbers of this tick."""
    v.mode, v.armed, v.landed_state = snap.flight_mode, snap.armed, snap.landed_state
    v.phase = phase_name
    v.height_m = -(snap.pos_ned_m[2] - home_ned_m[2])
    if math.isfinite(track_t_s):
        v.mission_t_s = track_t_s
        seg = mission.segments[mission.segment_at(track_t_s)]
        v.segment = getattr(seg, "type", "")
    if out.pos_error_m is not None:
        v.pos_error_m = out.pos_error_m
    sp = out.setpoint
    if sp is not None and sp.valid:
        v.thrust_norm, v.tilt_cmd_deg = sp.thrust_norm, sp.tilt_deg
        d = (np.asarray(sp.euler_ned_rad) - np.asarray(eul_ned))
        d[2] = (d[2] + math.pi) % (2 * math.pi) - math.pi
        v.att_error_deg = tuple(float(math.degrees(x)) for x in d)
    n = min(stats.ticks, stats.capacity)
    if n > 10:
        k = min(n, int(rate_hz * 2))
        idx = (np.arange(stats.ticks - k, stats.ticks)) % stats.capacity
        per = stats.period_meas_s[idx]
        v.rate_hz = 1.0 / float(per.mean()) if per.mean() > 0 else math.nan
        v.p99_jitter_ms = float(np.percentile(stats.lateness_s[idx], 99) * 1e3)
    v.overruns = stats.overruns
