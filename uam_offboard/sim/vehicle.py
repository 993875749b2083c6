"""The simulated vehicle: the 8-DoF plant driven as PX4 would drive it, with no sockets and
no clock (time advances only in :meth:`SimVehicle.step`). The MAVLink side (sim/endpoint.py,
sim/commander.py) picks one ``command_*`` per step according to the PX4 mode and reads the
NED/FRD read-outs; physics inside runs on the plant's z-up frames and converts with
uam_offboard/frames.py only.

One physics step (dt_s, default 1 ms), like PX4 SIH's pipeline, all in one numba kernel that
advances n steps (so the Python cost per step is tiny):

  wind update (every ``wind.update_dt_s``)
  position controller (100 Hz, modes position/velocity)  -> attitude + thrust setpoint
  attitude controller (250 Hz)                           -> body-rate setpoint
  rate controller (every step)                           -> body torque
  thrust model rel = f u^2 + (1-f) u, first-order motor lag, saturation
  disturbances: Eq. (39)-(40) generalised forces, wind drag
  plant RK4 step (model/plant.py, underactuated, arm servo or swing)
  ground contact, land detector

Setpoints that are NaN are "not set" (PX4 convention). A command with non-finite values
where a number is required (quaternion, thrust, rates, inf positions) is ignored and counted
in ``invalid_commands``: the vehicle keeps its previous command, never produces NaN physics.

Attitude option point: ``attitude_controller=callable`` replaces the built-in attitude and
rate loops in the attitude/position modes (e.g. the paper's NGFTSM attitude loop from the
control library). It is called every attitude period (250 Hz) as
``tau_b_flu_nm = attitude_controller(t_s, x_zup (16,), q_sp_zup (4,), thrust_norm)`` and
must return body torques (N m, FLU) - a controller producing the generalised tau_Phi converts
with tau_b = Q(Phi)^-T tau_Phi. The torque is held until the next call, then passes the
motor lag and the torque limits. Body-rate mode keeps the built-in rate loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from uam_offboard.config import param
from uam_offboard.frames import (
    euler_zup_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_zup,
    quat_zup_to_ned,
    zup_to_ned,
)
from uam_offboard.model.disturbances import paper_disturbance_into
from uam_offboard.model.params import UamParams
from uam_offboard.model.plant import ARM_MODES, PAPER_SWING, Plant, SwingProfile, _step_ws
from uam_offboard.rotations import euler_rates_matrix_Q, euler_zyx_to_quat, quat_to_euler_zyx
from uam_offboard.sim.attitude_control import (
    AttitudeControlParams,
    attitude_rate_setpoint,
    rate_control,
)
from uam_offboard.sim.blasnorm import EXACT as _EXACT_NORM
from uam_offboard.sim.blasnorm import quat_norm
from uam_offboard.sim.estimator import (
    E_BA,
    E_BG,
    E_BP,
    E_BV,
    E_OM,
    E_POS,
    E_Q,
    E_VEL,
    EP_LEN,
    EST_LEN,
    EstimatorNoise,
    EstimatorParams,
    estimator_reset_nb,
    estimator_update_nb,
    sensor_profile,
)
from uam_offboard.sim.ground import GroundParams, ground_contact_nb, land_detector_nb
from uam_offboard.sim.position_control import (
    PositionControlParams,
    attitude_from_thrust,
    position_control,
)
from uam_offboard.sim.propulsion import (
    PropulsionParams,
    max_thrust_n,
    rel_thrust,
    thrust_norm_from_rel,
)
from uam_offboard.sim.wind import (
    WIND_STATE_LEN,
    NoiseStream,
    WindParams,
    WindSchedule,
    drag_force_nb,
    wind_update_nb,
)

__all__ = ["SimVehicle", "SimTruth", "PropulsionParams", "ArmServoParams", "WindParams",
           "WindSchedule", "GroundParams", "AttitudeControlParams", "PositionControlParams",
           "EstimatorParams", "MODES", "sim_vehicle_options"]

MODES = {"idle": 0, "attitude": 1, "rates": 2, "position": 3}
_IDLE, _ATT, _RATES, _POS = 0, 1, 2, 3
_SERVO = ARM_MODES["servo"]
_S6 = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])  # frames.S on (p, Phi): z-up <-> NED
_SQ = np.array([1.0, 1.0, -1.0, -1.0])   # frames.quat_ned_to_zup as a product (exact)
_SQ0, _SQ1, _SQ2, _SQ3 = _SQ.tolist()

# cfg layout
C_MTOT, C_G, C_I, C_TMAX, C_FAC, C_HOVER, C_TAU_M, C_TAUMAX, C_TILT = 0, 1, 2, 5, 6, 7, 8, 9, 12
C_UMIN, C_UMAX, C_MUS, C_MUK, C_ZVEL, C_XYVEL, C_TRIG, C_RAMP, C_ARMRATE = \
    13, 14, 15, 16, 17, 18, 19, 20, 21
C_DIST, C_DIST_T0, C_ZG, C_EXTATT = 22, 23, 24, 25
CFG_LEN = 26
# setpoint layout
S_POS, S_VEL, S_YAW, S_LIM, S_Q, S_U, S_RATES, S_TAU, S_ARM = 0, 3, 6, 7, 10, 14, 15, 18, 21
SP_LEN = 23
# controller state layout
K_RATE, K_POS, K_RATESP, K_QSP, K_USP, K_THR, K_TAU, K_ACC, K_TE = 0, 12, 21, 24, 28, 29, 30, \
    33, 36
K_CONTACT, K_LAND, K_ARM, K_VELSP, K_DRAG, K_TAUCMD = 44, 45, 51, 53, 56, 59
CTL_LEN = 62
# read-out layout (SimVehicle.step(..., sample=)): what the telemetry of that step carries
R_POS, R_VEL, R_Q, R_OM, R_ARM, R_ARM_RATE, R_LANDED = 0, 3, 6, 10, 13, 15, 17
READOUT_LEN = 18
_NO_SAMPLE = np.zeros(READOUT_LEN)
_RSHAPE, _F64 = (READOUT_LEN,), np.dtype(np.float64)   # a read-out buffer's shape, dtype
# the vehicle's block: every float vector the kernel reads or writes, in one array (each
# SimVehicle attribute, ``_x``, ``_ctl``, ..., is a view of its part), so one call of the
# kernel passes one array where it passed thirteen (numba's dispatch unboxes every array
# argument: ~80 ns each)
_PARTS = (("X", 16), ("CTL", CTL_LEN), ("SP", SP_LEN), ("CFG", CFG_LEN),
          ("ATTG", 20), ("POSG", 10), ("WC", 19), ("WS", WIND_STATE_LEN), ("PRM", 18), ("ARMPRM", 8),
          ("LAND", 6), ("ES", EST_LEN), ("EP", EP_LEN), ("DIV", 4))
_OFS = {}
_o = 0
for _name, _len in _PARTS:
    _OFS[_name] = (_o, _len)
    _o += _len
BLK_LEN = _o
(B_X, B_CTL, B_SP, B_CFG, B_ATTG, B_POSG, B_WC, B_WS, B_PRM, B_ARMPRM, B_LAND, B_ES, B_EP,
 B_DIV) = (_OFS[n][0] for n, _ in _PARTS)
del _o, _name, _len


@njit(cache=True, nogil=True, error_model="numpy")
def _attitude_setpoint_into(sp, w, x, y, z, u):
    """command_attitude's write (no feed-forward rates) in one compiled call: q / |q| with
    the norm of numpy's dot (sim/blasnorm, where EXACT) times the z-up signs, u clipped."""
    nq = quat_norm(w, x, y, z)
    sp[S_Q] = (w / nq) * _SQ0
    sp[S_Q + 1] = (x / nq) * _SQ1
    sp[S_Q + 2] = (y / nq) * _SQ2
    sp[S_Q + 3] = (z / nq) * _SQ3
    u = 0.0 if 0.0 > u else u                   # min(max(u, 0.0), 1.0)
    sp[S_U] = 1.0 if 1.0 < u else u
    sp[S_RATES] = np.nan
    sp[S_RATES + 1] = np.nan
    sp[S_RATES + 2] = np.nan


@dataclass(frozen=True)
class ArmServoParams:
    """The arm's joint servos (``arm_mode="servo"``)."""

    joint1_limits_rad: tuple[float, float] = param(
        (-math.pi / 2, math.pi / 2), unit="rad", doc="joint 1 range (0 = hanging down; +-90 "
        "deg keeps the arm below the rotor plane)", lo=-math.pi, hi=math.pi, length=2)
    joint2_limits_rad: tuple[float, float] = param(
        (-2 * math.pi / 3, 2 * math.pi / 3), unit="rad", doc="joint 2 range relative to link 1",
        lo=-math.pi, hi=math.pi, length=2)
    rate_max_rad_s: float = param(3.0, unit="rad/s", doc="servo slew-rate limit of the "
                                  "commanded angle (a loaded hobby servo: 60 deg in 0.35 s)",
                                  lo=0.01, hi=50.0)
    wn_rad_s: float = param(12.0, unit="rad/s", doc="servo natural frequency (critically "
                            "damped second order)", lo=0.1, hi=200.0)
    zeta: float = param(1.0, unit="-", doc="servo damping ratio", lo=0.1, hi=5.0)


@dataclass(frozen=True)
class SimTruth:
    """What the simulator really applied, for flight records (estimate vs truth).

    Generalised forces on (p, Phi) of the plant; ``*_zup`` in the paper's frames (world NWU,
    Euler angles ZYX), ``*_ned`` in NED with the NED Euler angles (the same sign change S).
    ``torque_ext_frd_nm`` is the equivalent body torque Q(Phi)^-T tau_Phi in FRD.
    """

    t_s: float
    force_ext_zup_n: np.ndarray       # (3,) total external force on p: Eq. (39) + wind drag
    torque_ext_zup_nm: np.ndarray     # (3,) generalised external torque on Phi (Eq. 40)
    force_ext_ned_n: np.ndarray
    torque_ext_ned_nm: np.ndarray     # generalised, NED Euler angles
    torque_ext_frd_nm: np.ndarray     # equivalent body torque, FRD
    paper_force_zup_n: np.ndarray     # Eq. (39) part alone
    paper_torque_zup_nm: np.ndarray   # Eq. (40) part alone
    drag_force_zup_n: np.ndarray
    drag_force_ned_n: np.ndarray
    wind_zup_m_s: np.ndarray
    wind_ned_m_s: np.ndarray
    arm_reaction_zup: np.ndarray      # (6,) plant.arm_coupling: force on p, gen. torque on Phi
    arm_reaction_ned: np.ndarray
    thrust_n: float                   # actual collective thrust (after the motor lag)
    torque_b_frd_nm: np.ndarray       # actual body torque (after the motor lag), FRD
    on_ground: bool                   # physical ground contact
    pos_ned_m: np.ndarray | None = None       # true position, NED [m] (telemetry: estimate)
    vel_ned_m_s: np.ndarray | None = None     # true velocity, NED [m/s]
    euler_ned_rad: np.ndarray | None = None   # true roll, pitch, yaw (ZYX, NED) [rad]


# --------------------------------------------------------------------------- kernel
@njit(cache=True, nogil=True)
def _advance(n, k, dt, blk, mode, noise, ni, hist, enoise, eni, i_sample, sample):
    """Advance n physics steps from global step k; returns (k, wind noise index, estimator
    noise index). ``blk`` is the vehicle's block (layout ``B_*``: state, controller state,
    setpoints, configuration, wind, land detector, estimate, scratch).
    The controllers and the land detector read the estimate ``es``
    (sim/estimator.py), the physics (wind, drag, plant, ground) the truth ``x``.
    After step ``i_sample`` (0-based; -1: none) the read-outs go into ``sample``
    (:func:`_read_out`), so a telemetry sample inside the call costs no second call."""
    x = blk[B_X:B_X + 16]
    ctl = blk[B_CTL:B_CTL + CTL_LEN]
    sp = blk[B_SP:B_SP + SP_LEN]
    cfg = blk[B_CFG:B_CFG + CFG_LEN]
    attg = blk[B_ATTG:B_ATTG + 20]
    posg = blk[B_POSG:B_POSG + 10]
    wc = blk[B_WC:B_WC + 19]
    ws = blk[B_WS:B_WS + 17]
    prm = blk[B_PRM:B_PRM + 18]
    arm_prm = blk[B_ARMPRM:B_ARMPRM + 8]
    land_st = blk[B_LAND:B_LAND + 6]
    es = blk[B_ES:B_ES + EST_LEN]
    ep = blk[B_EP:B_EP + EP_LEN]
    wind_div = int(blk[B_DIV])
    att_div = int(blk[B_DIV + 1])
    pos_div = int(blk[B_DIV + 2])
    arm_mode = int(blk[B_DIV + 3])
    # scratch: fresh allocations, once per call (LLVM knows they alias nothing, which it
    # cannot know of views of the block: measured 13 % slower per step as views)
    xp = np.empty(16)
    out = np.empty(16)
    u = np.zeros(8)
    te = np.zeros(8)
    rate_sp = np.empty(3)
    tau = np.empty(3)
    bz = np.empty(3)
    drag = np.empty(3)
    fh = np.empty(2)
    vel = np.empty(3)
    lvl = np.empty(3)
    ws16 = np.empty((6, 16))       # the plant step's scratch space
    ws8 = np.empty((6, 8))
    ws88 = np.empty((3, 8, 8))
    pos = es[E_POS:E_POS + 3]      # the estimate: what PX4's controllers read
    vel_e = es[E_VEL:E_VEL + 3]
    q = es[E_Q:E_Q + 4]
    om = es[E_OM:E_OM + 3]
    est_on = ep[0] != 0.0
    inertia = cfg[C_I:C_I + 3]
    taumax = cfg[C_TAUMAX:C_TAUMAX + 3]
    a_m = 1.0 - math.exp(-dt / cfg[C_TAU_M]) if cfg[C_TAU_M] > 0.0 else 1.0
    g = cfg[C_G]
    fac = cfg[C_FAC]
    hover_rel = cfg[C_HOVER]
    hover_u = thrust_norm_from_rel(hover_rel, fac)
    for i_step in range(n):
        t = k * dt
        for i in range(3):
            vel[i] = x[8 + i]      # truth: wind, drag
        ph, th, ps = x[3], x[4], x[5]
        cph, sph = math.cos(ph), math.sin(ph)
        cth, sth = math.cos(th), math.sin(th)
        cps, sps = math.cos(ps), math.sin(ps)
        bz[0] = cps * sth * cph + sps * sph
        bz[1] = sps * sth * cph - cps * sph
        bz[2] = cth * cph
        if k % wind_div == 0:
            wv0, wv1, wv2 = vel[0] - ws[14], vel[1] - ws[15], vel[2] - ws[16]
            wind_update_nb(t, wind_div * dt, wc, ws, noise[ni], x[2] - cfg[C_ZG],
                           math.sqrt(wv0 * wv0 + wv1 * wv1 + wv2 * wv2))
            ni += 1
        landed = land_st[2] != 0.0
        # ---------------------------------------------------------------- controllers
        if mode == _IDLE:
            ctl[K_USP] = 0.0
            for i in range(3):
                tau[i] = 0.0
                ctl[K_RATE + i] = 0.0
                ctl[K_POS + i] = 0.0
        else:
            if mode == _POS and k % pos_div == 0:
                lim = sp[S_LIM:S_LIM + 3]
                if landed:
                    for i in range(3):
                        ctl[K_POS + i] = 0.0
                qs = ctl[K_QSP:K_QSP + 4]
                rel = position_control(pos, vel_e, sp[S_POS:S_POS + 3], sp[S_VEL:S_VEL + 3],
                                       sp[S_YAW], lim, ctl[K_POS:K_POS + 9], posg, hover_rel,
                                       rel_thrust(cfg[C_UMIN], fac), rel_thrust(cfg[C_UMAX], fac),
                                       cfg[C_TILT], g, pos_div * dt, qs,
                                       ctl[K_VELSP:K_VELSP + 3])
                if land_st[0] != 0.0 and ctl[K_VELSP + 2] <= -1.1 * cfg[C_ZVEL]:
                    # landing and ground contact: level, ramp the thrust down (PX4 turns the
                    # controller off once it has hit the ground)
                    ctl[K_USP] = max(ctl[K_USP] - cfg[C_RAMP] * pos_div * dt, 0.0)
                    lvl[0] = 0.0
                    lvl[1] = 0.0
                    lvl[2] = 1.0
                    attitude_from_thrust(lvl, sp[S_YAW], qs)
                    for i in range(3):
                        ctl[K_POS + i] = 0.0
                else:
                    ctl[K_USP] = thrust_norm_from_rel(rel, fac)
            elif mode == _ATT:
                for i in range(4):
                    ctl[K_QSP + i] = sp[S_Q + i]
                ctl[K_USP] = sp[S_U]
            elif mode == _RATES:
                ctl[K_USP] = sp[S_U]
                for i in range(3):
                    ctl[K_RATESP + i] = sp[S_RATES + i]
            ext = cfg[C_EXTATT] != 0.0 and mode != _RATES
            if mode != _RATES and not ext and k % att_div == 0:
                attitude_rate_setpoint(q, ctl[K_QSP:K_QSP + 4], np.nan, attg, rate_sp)
                for i in range(3):
                    ff = sp[S_RATES + i] if mode == _ATT else 0.0
                    ctl[K_RATESP + i] = rate_sp[i] + (ff if math.isfinite(ff) else 0.0)
            if ext:
                for i in range(3):
                    tau[i] = min(max(sp[S_TAU + i], -taumax[i]), taumax[i])
            else:
                rate_control(ctl[K_RATESP:K_RATESP + 3], om, ctl[K_RATE:K_RATE + 12], attg,
                             inertia, taumax, dt, landed, tau)
        # ---------------------------------------------------------------- propulsion
        t_cmd = rel_thrust(ctl[K_USP], fac) * cfg[C_TMAX]
        ctl[K_THR] += a_m * (t_cmd - ctl[K_THR])
        for i in range(3):
            ctl[K_TAUCMD + i] = tau[i]
            ctl[K_TAU + i] += a_m * (tau[i] - ctl[K_TAU + i])
        thrust = ctl[K_THR]
        # ---------------------------------------------------------------- disturbances
        for i in range(8):
            te[i] = 0.0
        if cfg[C_DIST] != 0.0:
            paper_disturbance_into(t - cfg[C_DIST_T0], te)  # Eq. (39)-(40), z-up
        drag_force_nb(vel, ws[14:17], bz, thrust, wc, drag)
        for i in range(3):
            te[i] += drag[i]
            ctl[K_DRAG + i] = drag[i]
        for i in range(8):
            ctl[K_TE + i] = te[i]
        # ---------------------------------------------------------------- plant
        u[0] = thrust
        u[1], u[2], u[3] = ctl[K_TAU], ctl[K_TAU + 1], ctl[K_TAU + 2]
        arm = ctl[K_ARM:K_ARM + 2]
        if arm_mode == _SERVO:
            r = cfg[C_ARMRATE] * dt
            for j in range(2):
                arm[j] += min(max(sp[S_ARM + j] - arm[j], -r), r)
        for i in range(16):
            xp[i] = x[i]
        _step_ws(t, x, dt, u, te, prm, 0, arm_mode, arm_prm, arm, out, ws16, ws8, ws88)
        fh[0] = thrust * bz[0] + te[0]
        fh[1] = thrust * bz[1] + te[1]
        ctl[K_CONTACT] = ground_contact_nb(xp, out, ctl[K_CONTACT], thrust * bz[2] + te[2], fh,
                                           cfg[C_MTOT], g, cfg[C_MUS], cfg[C_MUK], dt,
                                           cfg[C_ZG])
        for i in range(3):
            ctl[K_ACC + i] = (out[8 + i] - xp[8 + i]) / dt
        for i in range(16):
            x[i] = out[i]
        # the estimate of the state just reached (read by the next step's controllers)
        estimator_update_nb(x, dt, es, hist, ep, enoise[eni])
        if est_on:
            eni += 1
        vsz = ctl[K_VELSP + 2] if mode == _POS else np.nan
        land_detector_nb(mode == _IDLE, ctl[K_CONTACT], vel_e, ctl[K_USP], vsz, hover_u,
                         cfg[C_UMIN], cfg[C_ZVEL], cfg[C_XYVEL], cfg[C_TRIG], dt, land_st)
        if i_step == i_sample:
            _read_out(es, x, land_st, sample)
        k += 1
    return k, ni, eni


@njit(cache=True, nogil=True)
def _read_out(es, x, land_st, out):
    """The vehicle's read-outs (layout ``R_*``) at this step: the estimate in NED/FRD (the
    sign changes of frames.S, exact), the arm joints from the servos, the land detector's
    verdict. The same numbers as the ``pos_ned_m`` ... ``landed`` properties."""
    for i in range(3):
        sv = 1.0 if i == 0 else -1.0
        out[R_POS + i] = es[E_POS + i] * sv
        out[R_VEL + i] = es[E_VEL + i] * sv
        out[R_OM + i] = es[E_OM + i] * sv
    out[R_Q] = es[E_Q] * 1.0
    out[R_Q + 1] = es[E_Q + 1] * 1.0
    out[R_Q + 2] = es[E_Q + 2] * -1.0
    out[R_Q + 3] = es[E_Q + 3] * -1.0
    out[R_ARM] = x[6]
    out[R_ARM + 1] = x[7]
    out[R_ARM_RATE] = x[14]
    out[R_ARM_RATE + 1] = x[15]
    out[R_LANDED] = 1.0 if land_st[2] != 0.0 else 0.0


# --------------------------------------------------------------------------- vehicle
def sim_vehicle_options(sim, *, constant_wind: bool = False) -> dict:
    """SimVehicle keywords (``sensors``, ``wind_schedule``, ``wind``) from a mission's
    ``sim:`` section (:class:`~uam_offboard.mission.schema.SimSpec`); ``constant_wind``
    drops the schedule (a caller that forces a constant gear)."""
    sched = None
    text = sim.wind_schedule_text()
    if text is not None and not constant_wind:
        sched = WindSchedule.parse(text, sim.wind_schedule_from)
    return {"sensors": sim.sensors, "wind_schedule": sched,
            "wind": WindParams(wind_to_azimuth_deg=sim.wind_to_azimuth_deg)}


_DISTURBANCES = ("none", "paper")


class SimVehicle:
    """The simulated aerial manipulator, commanded like PX4 and read in NED/FRD.

    Parameters
    ----------
    params : UamParams
        Rigid-body model (vehicle file ``model:``).
    propulsion : PropulsionParams
        Thrust model and limits (vehicle file ``propulsion:``).
    dt_s : float
        Physics step (s), default 1 ms (1 kHz).
    seed : int
        Seed of all randomness (gusts, turbulence, sensor noise; the estimator has its own
        stream, so the wind of a seed is the same with every sensor profile).
    wind_gear : int
        Fan gear 0 (calm), 1, 2 (see sim/wind.py for the speeds); ignored with
        ``wind_schedule``.
    disturbance : {"none", "paper"}
        "paper": Eq. (39)-(40) generalised forces, profile time = t - ``disturbance_start_s``.
    turbulence : bool
        Dryden turbulence on top of the wind.
    home_alt_m : float
        Altitude of home (AMSL, m) for ``alt_amsl_m``; the ground is at z_ned = 0.
    arm_mode : {"servo", "swing"}
        Joints follow :meth:`command_arm` (rate-limited servo) or the paper's swing profile.
    sensors : str or EstimatorParams
        Sensor profile of the state estimate (sim/estimator.py): "ideal" (the truth; the
        default of this class, so that physics tests see the plant), "indoor_mocap" (the
        default of ``uam-offboard sim`` and of missions), "gps_outdoor", or an
        :class:`EstimatorParams`.
    wind_schedule : WindSchedule, optional
        The fan by time (gear and turbulence steps); replaces ``wind_gear``/``turbulence``.

    Read-outs: ``pos_ned_m``, ``vel_ned_m_s``, ``q_ned``, ``euler_ned_rad``,
    ``omega_frd_rad_s``, ``alt_amsl_m`` and ``x_est_zup`` are the *estimate* (what PX4
    reports, what its inner loops here fly on); ``truth_pos_ned_m``, ``truth_vel_ned_m_s``,
    ``truth_q_ned``, ``truth_euler_ned_rad``, ``truth_omega_frd_rad_s`` and ``x_zup`` the
    truth. Arm joints are read from the servos (truth).
    """

    #: step()'s one-chunk path for the offline tick's call (False: always the chunk loop;
    #: the tests pin the two against each other)
    _FAST_STEP = True

    def __init__(self, params: UamParams, propulsion: PropulsionParams, *, dt_s: float = 1e-3,
                 seed: int = 0, wind_gear: int = 0, disturbance: str = "none",
                 turbulence: bool = False, home_alt_m: float = 0.0, arm_mode: str = "servo",
                 wind: WindParams | None = None, ground: GroundParams | None = None,
                 attitude_gains: AttitudeControlParams | None = None,
                 position_gains: PositionControlParams | None = None,
                 arm_servo: ArmServoParams | None = None, swing: SwingProfile = PAPER_SWING,
                 disturbance_start_s: float = 0.0, attitude_rate_hz: float = 250.0,
                 position_rate_hz: float = 100.0, attitude_controller=None,
                 sensors: str | EstimatorParams = "ideal",
                 wind_schedule: WindSchedule | None = None):
        if arm_mode not in ("servo", "swing"):
            raise ValueError(f"arm_mode: expected 'servo' or 'swing', got {arm_mode!r}")
        if disturbance not in _DISTURBANCES:
            raise ValueError(f"disturbance: expected one of {list(_DISTURBANCES)}, "
                             f"got {disturbance!r}")
        if not (1e-4 <= dt_s <= 0.01):
            raise ValueError(f"dt_s: expected 1e-4 <= dt_s <= 0.01 s, got {dt_s!r}")
        self.params = params
        self.propulsion = propulsion
        self.wind_params = wind or WindParams()
        self.ground_params = ground or GroundParams()
        self.attitude_gains = attitude_gains or AttitudeControlParams()
        self.position_gains = position_gains or PositionControlParams()
        self.arm_servo = arm_servo or ArmServoParams()
        self.dt_s = float(dt_s)
        self.home_alt_m = float(home_alt_m)
        self.arm_mode = arm_mode
        self.disturbance = disturbance
        self.turbulence = bool(turbulence)
        self.attitude_controller = attitude_controller
        self._att_div = max(1, int(round(1.0 / (attitude_rate_hz * self.dt_s))))
        self._pos_div = max(1, int(round(1.0 / (position_rate_hz * self.dt_s))))
        self._wind_div = max(1, int(round(self.wind_params.update_dt_s / self.dt_s)))
        a = self.arm_servo
        self.plant = Plant(params, dt_s=self.dt_s, actuation="underactuated", arm=arm_mode,
                           swing=swing, servo_wn_rad_s=a.wn_rad_s, servo_zeta=a.zeta)
        self.max_thrust_n = max_thrust_n(params.total_mass_kg, params.gravity_m_s2, propulsion)
        p = propulsion
        self._blk = np.zeros(BLK_LEN)
        blk = self._blk

        def part(name, values=None):
            o, n = _OFS[name]
            view = blk[o:o + n]
            if values is not None:
                view[:] = values
            return view

        # the plant's parameter vectors live in the block (the plant reads the same memory)
        self.plant.prm = part("PRM", self.plant.prm)
        self.plant.arm_prm = part("ARMPRM", self.plant.arm_prm)
        part("DIV", (self._wind_div, self._att_div, self._pos_div, self.plant._arm_mode))
        cfg = part("CFG")
        cfg[C_MTOT] = params.total_mass_kg
        cfg[C_G] = params.gravity_m_s2
        cfg[C_I:C_I + 3] = params.body_inertia_kg_m2
        cfg[C_TMAX] = self.max_thrust_n
        cfg[C_FAC] = p.thr_mdl_fac
        cfg[C_HOVER] = p.hover_rel_thrust
        cfg[C_TAU_M] = p.motor_time_constant_s
        cfg[C_TAUMAX:C_TAUMAX + 3] = np.asarray(params.body_inertia_kg_m2) * \
            np.asarray(p.max_ang_acc_rad_s2)
        cfg[C_TILT] = math.radians(p.max_tilt_deg)
        cfg[C_UMIN] = p.min_thrust_norm
        cfg[C_UMAX] = p.max_thrust_norm
        gp = self.ground_params
        cfg[C_MUS], cfg[C_MUK] = gp.friction_static, gp.friction_kinetic
        cfg[C_ZVEL], cfg[C_XYVEL], cfg[C_TRIG] = gp.z_vel_max_m_s, gp.xy_vel_max_m_s, \
            gp.trig_time_s
        cfg[C_RAMP] = gp.land_thrust_ramp_per_s
        cfg[C_ARMRATE] = a.rate_max_rad_s
        cfg[C_DIST] = 1.0 if disturbance == "paper" else 0.0
        cfg[C_DIST_T0] = float(disturbance_start_s)
        cfg[C_ZG] = 0.0
        cfg[C_EXTATT] = 1.0 if attitude_controller is not None else 0.0
        self._cfg = cfg
        self._attg = part("ATTG", self.attitude_gains.vector())
        self._posg = part("POSG", self.position_gains.vector())
        self._x = part("X")
        self._ctl = part("CTL")
        self._sp = part("SP")
        self._wc = part("WC")
        self._ws = part("WS")
        self._land = part("LAND")
        self._es = part("ES")
        self._arm_limits = np.array([a.joint1_limits_rad, a.joint2_limits_rad])
        self.sensors = sensor_profile(sensors) if isinstance(sensors, str) else sensors
        if not isinstance(self.sensors, EstimatorParams):
            raise TypeError(f"sensors: expected a profile name or EstimatorParams, got "
                            f"{sensors!r}")
        self._ep = part("EP", self.sensors.vector(self.dt_s))
        self._hist_len = self.sensors.history_len(self.dt_s)
        if wind_schedule is not None and not isinstance(wind_schedule, WindSchedule):
            raise TypeError(f"wind_schedule: expected a WindSchedule, got {wind_schedule!r}")
        self.wind_schedule = wind_schedule
        self._gear = 0
        self.set_wind_gear(wind_gear)
        self._seed = int(seed)
        self.invalid_commands = 0
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0, *, seed: int | None = None,
              arm_rad=(0.0, 0.0)) -> None:
        """Back to time 0, idle, at ``pos_ned_m`` (on the ground when z_ned >= 0, otherwise in
        the air with the motors spun up to hover thrust), with a fresh noise stream."""
        if seed is not None:
            self._seed = int(seed)
        pos_zup = ned_to_zup(pos_ned_m)
        self._k = 0
        self._mode = _IDLE
        self.plant.arm_cmd_rad[:] = np.clip(arm_rad, self._arm_limits[:, 0],
                                            self._arm_limits[:, 1])
        self._x[:] = self.plant.initial_state(pos_m=pos_zup, euler_rad=(0.0, 0.0, -yaw_rad))
        on_ground = pos_zup[2] <= self._cfg[C_ZG]
        if on_ground:
            self._x[2] = self._cfg[C_ZG]
        self._ctl[:] = 0.0
        self._ctl[K_QSP] = 1.0
        self._ctl[K_QSP:K_QSP + 4] = euler_zyx_to_quat(0.0, 0.0, -yaw_rad)
        self._ctl[K_ARM:K_ARM + 2] = self.plant.arm_cmd_rad
        self._ctl[K_CONTACT] = 1.0 if on_ground else 0.0
        if not on_ground:
            self._ctl[K_THR] = self.params.total_mass_kg * self.params.gravity_m_s2
            self._ctl[K_USP] = self.propulsion.hover_thrust_norm
        self._land[:] = 0.0
        self._land[0:3] = 1.0 if on_ground else 0.0
        self._sp[:] = 0.0
        self._sp[S_POS:S_POS + 3] = pos_zup
        self._sp[S_VEL:S_VEL + 3] = np.nan
        self._sp[S_YAW] = -yaw_rad
        self._sp[S_Q:S_Q + 4] = self._ctl[K_QSP:K_QSP + 4]
        self._sp[S_RATES:S_RATES + 3] = np.nan
        self._sp[S_ARM:S_ARM + 2] = self.plant.arm_cmd_rad
        self._set_limits(None)
        self._noise = NoiseStream(self._seed)
        self._wind_t0_s = None
        self._sched_next = None
        self._sched_applied = None
        self._sched_free = None      # step()'s horizon of the schedule (see there)
        if self.wind_schedule is not None:
            if self.wind_schedule.origin == "start" or not on_ground:
                self._wind_t0_s = 0.0
            self._apply_schedule()
        self._ws[:] = 0.0
        self._ws[0] = self._wc[0]  # the fan is already at speed at t = 0
        self._truth = None
        self._truth_k = -1
        self._reset_estimator()

    def _reset_estimator(self) -> None:
        """Estimate = truth + biases drawn from their stationary distributions."""
        self._enoise = EstimatorNoise(self._seed)
        self._es[:] = 0.0
        self._hist = np.zeros((self._hist_len, 10))
        sp = self.sensors
        if not sp.ideal:
            rng = np.random.default_rng([self._seed, 0x45535430])
            k = sp.bias_bound_sigma
            sig_p = np.array([sp.pos_bias_m[0], sp.pos_bias_m[0], sp.pos_bias_m[1]])
            sig_a = np.array([sp.att_bias_rad[0], sp.att_bias_rad[0], sp.att_bias_rad[1]])
            z = np.clip(rng.standard_normal((4, 3)), -k, k)
            self._es[E_BP:E_BP + 3] = z[0] * sig_p
            self._es[E_BV:E_BV + 3] = z[1] * sig_p / sp.pos_bias_tau_s
            self._es[E_BA:E_BA + 3] = z[2] * sig_a
            self._es[E_BG:E_BG + 3] = z[3] * sp.gyro_bias_rad_s
        estimator_reset_nb(self._x, self._es, self._hist, self._ep)
        self._eul_k = -1

    @property
    def t_s(self) -> float:
        return self._k * self.dt_s

    @property
    def x_zup(self) -> np.ndarray:
        """Plant state (16,) in the z-up frames (a copy; the truth)."""
        return self._x.copy()

    @property
    def mode(self) -> str:
        return next(k for k, v in MODES.items() if v == self._mode)

    # ------------------------------------------------------------------ commands
    def _reject(self) -> None:
        self.invalid_commands += 1

    def command_idle(self) -> None:
        """Disarmed: motors at zero."""
        self._mode = _IDLE

    def command_attitude(self, q_ned_frd, thrust_norm: float, body_rates_frd_rad_s=None) -> None:
        """Attitude setpoint (quaternion NED <- FRD, w x y z) and normalised thrust 0..1;
        optional body rates (FRD) are added to the attitude loop's output as feed-forward."""
        q = np.asarray(q_ned_frd, dtype=float)
        # np.linalg.norm of a float vector is sqrt(q.dot(q)): the same dot, without its checks
        nq = math.sqrt(float(q.dot(q))) if q.shape == (4,) else float("nan")
        rates = None if body_rates_frd_rad_s is None else np.asarray(body_rates_frd_rad_s, float)
        if not (math.isfinite(nq) and nq > 0.5 and math.isfinite(thrust_norm)) or (
                rates is not None and (rates.shape != (3,) or not np.all(np.isfinite(rates)))):
            self._reject()
            return
        sp = self._sp
        np.multiply(np.divide(q, nq), _SQ, out=sp[S_Q:S_Q + 4])   # quat_ned_to_zup(q / nq)
        sp[S_U] = min(max(float(thrust_norm), 0.0), 1.0)
        if rates is None:
            sp[S_RATES:S_RATES + 3] = np.nan
        else:
            sp[S_RATES:S_RATES + 3] = frd_to_flu(rates)
        self._mode = _ATT

    def command_attitude_unchecked(self, qw: float, qx: float, qy: float, qz: float,
                                   thrust_norm: float) -> None:
        """:meth:`command_attitude` without feed-forward rates, for a caller that has made
        the checks: the quaternion's norm finite and > 0.5, ``thrust_norm`` finite (the
        commander's SET_ATTITUDE_TARGET rules, which refuse anything else). The same
        numbers to the last bit: q / |q| (numpy's dot: ``sim/blasnorm``, compiled where it
        is numpy's), times the NED -> z-up signs, the thrust clipped to 0..1."""
        if _EXACT_NORM:
            _attitude_setpoint_into(self._sp, float(qw), float(qx), float(qy), float(qz),
                                    float(thrust_norm))
        else:
            q = np.array((qw, qx, qy, qz), dtype=float)
            nq = math.sqrt(float(q.dot(q)))
            sp = self._sp
            np.multiply(np.divide(q, nq), _SQ, out=sp[S_Q:S_Q + 4])
            sp[S_U] = min(max(float(thrust_norm), 0.0), 1.0)
            sp[S_RATES:S_RATES + 3] = np.nan
        self._mode = _ATT

    def command_rates(self, body_rates_frd_rad_s, thrust_norm: float) -> None:
        """Body-rate setpoint (FRD, rad/s) and normalised thrust."""
        r = np.asarray(body_rates_frd_rad_s, dtype=float)
        if r.shape != (3,) or not np.all(np.isfinite(r)) or not math.isfinite(thrust_norm):
            self._reject()
            return
        self._sp[S_RATES:S_RATES + 3] = frd_to_flu(r)
        self._sp[S_U] = min(max(float(thrust_norm), 0.0), 1.0)
        self._mode = _RATES

    def command_position(self, pos_ned_m, vel_ned_m_s=None, yaw_rad: float | None = None,
                         max_speed_m_s: float | None = None) -> None:
        """PX4-like position control (hold, takeoff, land, SET_POSITION_TARGET_LOCAL_NED).

        NaN components of ``pos_ned_m`` are not controlled (velocity only on that axis);
        ``vel_ned_m_s`` is a feed-forward (NaN or None = none). ``yaw_rad`` None keeps the
        current heading; ``max_speed_m_s`` caps the horizontal and vertical speed."""
        p = np.asarray(pos_ned_m, dtype=float)
        v = np.full(3, np.nan) if vel_ned_m_s is None else np.asarray(vel_ned_m_s, dtype=float)
        if p.shape != (3,) or v.shape != (3,) or np.any(np.isinf(p)) or np.any(np.isinf(v)) or (
                yaw_rad is not None and not math.isfinite(yaw_rad)) or (
                max_speed_m_s is not None and not (max_speed_m_s > 0.0)):
            self._reject()
            return
        if yaw_rad is not None:
            self._sp[S_YAW] = -float(yaw_rad)
        elif self._mode != _POS:
            self._sp[S_YAW] = self._est_euler_zup()[2]
        if self._mode != _POS:  # entering position control: fresh integrator and D filter
            self._ctl[K_POS:K_POS + 6] = 0.0
            self._ctl[K_POS + 6:K_POS + 9] = self._es[E_VEL:E_VEL + 3]
        self._sp[S_POS:S_POS + 3] = ned_to_zup(p)
        self._sp[S_VEL:S_VEL + 3] = ned_to_zup(v)
        self._set_limits(max_speed_m_s)
        self._mode = _POS

    def command_velocity(self, vel_ned_m_s, yaw_rad: float | None = None) -> None:
        """Velocity control (e.g. land: vz = +0.7 m/s), no position hold."""
        self.command_position(np.full(3, np.nan), vel_ned_m_s, yaw_rad)

    def command_arm(self, joints_rad) -> None:
        """Servo targets (rad) for the two joints, clipped to the joint limits; the servo
        slews at ``ArmServoParams.rate_max_rad_s``. Ignored in the swing mode."""
        j = np.asarray(joints_rad, dtype=float)
        if j.shape != (2,) or not np.all(np.isfinite(j)):
            self._reject()
            return
        self._sp[S_ARM:S_ARM + 2] = np.clip(j, self._arm_limits[:, 0], self._arm_limits[:, 1])

    def _set_limits(self, max_speed):
        pg = self.position_gains
        lim = np.array([pg.vel_max_xy_m_s, pg.vel_max_up_m_s, pg.vel_max_down_m_s])
        if max_speed is not None:
            lim = np.minimum(lim, float(max_speed))
        self._sp[S_LIM:S_LIM + 3] = lim

    # ------------------------------------------------------------------ wind, disturbance
    def set_wind_gear(self, gear: int) -> None:
        """Fan gear 0 (calm), 1 or 2; the fan spins up/down with ``fan_spinup_s``."""
        if gear not in (0, 1, 2):
            raise ValueError(f"wind gear: expected 0, 1 or 2, got {gear!r}")
        self._gear = int(gear)
        self._wc[:] = self.wind_params.vector(self._gear, self.turbulence)

    @property
    def wind_gear(self) -> int:
        return self._gear

    @property
    def wind_schedule_t0_s(self) -> float | None:
        """Sim time of the wind schedule's origin (None: not yet, waiting for take-off)."""
        return self._wind_t0_s

    def _apply_schedule(self) -> None:
        sched, t0 = self.wind_schedule, self._wind_t0_s
        t_rel = self.t_s - t0 if t0 is not None else 0.0
        done = self._sched_applied
        # WindSchedule.at is constant from where it was last applied up to its next change
        # (at() takes a step when t + 1e-12 >= at, next_change_s is the first at beyond
        # that): nothing to do there unless someone changed the gear meanwhile
        if (done is not None and done[0] is sched and done[1] == t0
                and done[3] == self._gear and done[4] == self.turbulence
                and (t0 is None or t_rel + 1e-12 < done[2])):
            return
        gear, turb = sched.at(t_rel) if t0 is not None else (0, False)
        if gear != self._gear or turb != self.turbulence:
            self.turbulence = turb
            self.set_wind_gear(gear)
        self._sched_applied = (sched, t0, sched.next_change_s(t_rel) if t0 is not None
                               else math.inf, self._gear, self.turbulence)

    def _steps_to_schedule_change(self) -> int | None:
        """Physics steps until the wind schedule's next change (None: none known yet)."""
        t0, sched = self._wind_t0_s, self.wind_schedule
        if sched is None or t0 is None:
            return None
        t_rel = self.t_s - t0
        nxt = self._sched_next      # (schedule, t0, its time of the next change), cached
        if nxt is None or nxt[0] is not sched or nxt[1] != t0 or not nxt[2] > t_rel + 1e-12:
            # the cached change is still the first one after t_rel while it lies ahead
            # (the steps are sorted): WindSchedule.next_change_s only when it has passed
            nxt = self._sched_next = (sched, t0, sched.next_change_s(t_rel))
        t_next = t0 + nxt[2]
        if not math.isfinite(t_next):
            return None
        return max(1, int(math.ceil((t_next - self.t_s) / self.dt_s - 1e-9)))

    def start_disturbance(self, t_s: float | None = None) -> None:
        """Switch the Eq. (39)-(40) profile on with its time origin at ``t_s`` (default now)."""
        self._cfg[C_DIST] = 1.0
        self._cfg[C_DIST_T0] = self.t_s if t_s is None else float(t_s)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1, *, sample_after: int = -1,
             sample: np.ndarray | None = None) -> None:
        """Advance n physics steps of dt_s.

        With ``sample`` (a float array of ``READOUT_LEN``) and 0 <= ``sample_after`` <= n,
        the read-outs after the first ``sample_after`` steps (the telemetry a link would
        carry at that instant, layout ``R_*``: the estimate in NED/FRD, the arm joints, the
        land detector) are written into it on the way, in the same compiled call: the
        offline loop's telemetry sample a few steps before its tick costs no second call."""
        if (self._FAST_STEP and sample is not None and type(n) is int
                and type(sample_after) is int and 0 < sample_after <= n <= 1000
                and self.attitude_controller is None and sample.shape == _RSHAPE
                and sample.dtype == _F64):
            # the offline tick's call, in one chunk: what the loop below does when no
            # attitude callback and no wind-schedule change cuts the chunk (the horizon
            # holds: no _steps_to_schedule_change, no _apply_schedule), without its
            # bookkeeping; anything else takes the loop
            sched = self.wind_schedule
            fr = self._sched_free
            if sched is None or (
                    fr is not None and fr[0] is sched and self._wind_t0_s is not None
                    and fr[1] == self._wind_t0_s and self._k + n + 2 <= fr[2]
                    and fr[3] is self._sched_applied and fr[4] == self._gear
                    and fr[5] == self.turbulence):
                noise = self._noise
                rows = n // self._wind_div + 2
                if noise.buf.shape[0] - noise.i < rows:
                    noise.ensure(rows)
                en = self._enoise
                rows = 1 if self.sensors.ideal else n + 1
                if en.buf.shape[0] - en.i < rows:
                    en.ensure(rows)
                self._k, noise.i, en.i = _advance(n, self._k, self.dt_s, self._blk,
                                                  self._mode, noise.buf, noise.i, self._hist,
                                                  en.buf, en.i, sample_after - 1, sample)
                return
        n = int(n)
        if n < 0:
            raise ValueError(f"step: expected n >= 0, got {n}")
        s_left = -1
        if sample is not None:
            s_left = int(sample_after)
            if not 0 <= s_left <= n:
                raise ValueError(f"step: expected 0 <= sample_after <= {n}, got {s_left}")
            if sample.shape != (READOUT_LEN,) or sample.dtype != np.float64:
                raise ValueError(f"step: sample must be a float64 array of {READOUT_LEN}")
            if s_left == 0:
                _read_out(self._es, self._x, self._land, sample)
                s_left = -1
        chunk_max = 1000
        ext = self.attitude_controller is not None and self._mode in (_ATT, _POS)
        sched = self.wind_schedule
        est_on = not self.sensors.ideal
        noise = self._noise
        en = self._enoise
        wind_div = self._wind_div
        while n > 0:
            m = min(n, chunk_max)
            if ext:
                if self._k % self._att_div == 0:
                    self._call_attitude_controller()
                m = min(m, self._att_div - self._k % self._att_div)
            quiet = False
            if sched is not None:
                t0 = self._wind_t0_s
                if t0 is None:
                    # waiting for lift-off, which is seen at the end of a chunk: end one at
                    # the sample too, so the origin is the one of two calls (sample, rest)
                    if 0 < s_left < m:
                        m = s_left
                else:
                    # the schedule's horizon: while k + m + 2 <= H the next change is more
                    # than m steps away (_steps_to_schedule_change would not shorten the
                    # chunk) and the chunk ends before it (_apply_schedule would return)
                    fr = self._sched_free
                    if (fr is not None and fr[0] is sched and fr[1] == t0
                            and self._k + m + 2 <= fr[2] and fr[3] is self._sched_applied
                            and fr[4] == self._gear and fr[5] == self.turbulence):
                        quiet = True
                    else:
                        to_change = self._steps_to_schedule_change()
                        if to_change is not None:
                            m = min(m, to_change)
                        self._sched_free = (
                            sched, t0, self._k + to_change if to_change is not None
                            else math.inf, self._sched_applied, self._gear, self.turbulence)
            rows = m // wind_div + 2
            if noise.buf.shape[0] - noise.i < rows:
                noise.ensure(rows)
            rows = m + 1 if est_on else 1
            if en.buf.shape[0] - en.i < rows:
                en.ensure(rows)
            if 0 < s_left <= m:
                i_sample, buf = s_left - 1, sample
            else:
                i_sample, buf = -1, _NO_SAMPLE
            self._k, ni, eni = _advance(m, self._k, self.dt_s, self._blk, self._mode,
                                        noise.buf, noise.i, self._hist, en.buf, en.i,
                                        i_sample, buf)
            noise.i = ni
            en.i = eni
            n -= m
            if s_left > 0:
                s_left = s_left - m if s_left > m else -1
            if sched is not None and not quiet:
                if self._wind_t0_s is None and self._ctl[K_CONTACT] == 0.0:
                    self._wind_t0_s = self.t_s   # lift-off (to within this chunk)
                self._apply_schedule()

    def _call_attitude_controller(self) -> None:
        tau = np.asarray(self.attitude_controller(self.t_s, self.x_est_zup,
                                                  self._ctl[K_QSP:K_QSP + 4].copy(),
                                                  float(self._ctl[K_USP])), dtype=float)
        if tau.shape != (3,) or not np.all(np.isfinite(tau)):
            self._reject()
            return
        self._sp[S_TAU:S_TAU + 3] = tau

    # ------------------------------------------------------------------ read-outs
    # The estimate (what PX4 reports and flies on) ...
    @property
    def pos_ned_m(self) -> np.ndarray:
        """Position estimate (NED, m)."""
        return zup_to_ned(self._es[E_POS:E_POS + 3])

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        """Velocity estimate (NED, m/s)."""
        return zup_to_ned(self._es[E_VEL:E_VEL + 3])

    @property
    def q_ned(self) -> np.ndarray:
        """Attitude estimate, quaternion NED <- FRD (w, x, y, z)."""
        return quat_zup_to_ned(self._es[E_Q:E_Q + 4])

    @property
    def euler_ned_rad(self) -> np.ndarray:
        """Attitude estimate, roll, pitch, yaw (ZYX, NED)."""
        return np.array(euler_zup_to_ned(*self._est_euler_zup()))

    @property
    def omega_frd_rad_s(self) -> np.ndarray:
        """Body rates as PX4's rate controller reads them (filtered gyro, FRD)."""
        return flu_to_frd(self._es[E_OM:E_OM + 3])

    def _est_euler_zup(self) -> tuple[float, float, float]:
        if self._eul_k != self._k:      # a telemetry tick reads it several times
            self._eul = quat_to_euler_zyx(self._es[E_Q:E_Q + 4])
            self._eul_k = self._k
        return self._eul

    @property
    def x_est_zup(self) -> np.ndarray:
        """The plant state (16,) as the estimate sees it (z-up): estimated position,
        Euler angles, velocity and Euler rates; the arm joints from the servos."""
        x = self._x.copy()
        e = self._es
        eul = self._est_euler_zup()
        x[0:3] = e[E_POS:E_POS + 3]
        x[3:6] = eul
        x[8:11] = e[E_VEL:E_VEL + 3]
        x[11:14] = np.linalg.solve(euler_rates_matrix_Q(eul[0], eul[1]), e[E_OM:E_OM + 3])
        return x

    # ... and the truth (the side channel: flight records, tests)
    @property
    def truth_pos_ned_m(self) -> np.ndarray:
        return zup_to_ned(self._x[0:3])

    @property
    def truth_vel_ned_m_s(self) -> np.ndarray:
        return zup_to_ned(self._x[8:11])

    @property
    def truth_q_ned(self) -> np.ndarray:
        return quat_zup_to_ned(euler_zyx_to_quat(*self._x[3:6]))

    @property
    def truth_euler_ned_rad(self) -> np.ndarray:
        return np.array(euler_zup_to_ned(*self._x[3:6]))

    @property
    def truth_omega_frd_rad_s(self) -> np.ndarray:
        Q = euler_rates_matrix_Q(self._x[3], self._x[4])
        return flu_to_frd(Q @ self._x[11:14])

    @property
    def acc_ned_m_s2(self) -> np.ndarray:
        """Acceleration of the body over the last step (kinematic, gravity not included)."""
        return zup_to_ned(self._ctl[K_ACC:K_ACC + 3])


    @property
    def arm_rad(self) -> np.ndarray:
        return self._x[6:8].copy()

    @property
    def arm_rate_rad_s(self) -> np.ndarray:
        return self._x[14:16].copy()

    @property
    def landed(self) -> bool:
        # ndarray.item gives the Python float: one call instead of a numpy scalar, its
        # comparison and bool() (the commander reads this every tick)
        return self._land.item(2) != 0.0

    @property
    def ground_contact(self) -> bool:
        """Land detector's ground-contact stage (PX4 vehicle_land_detected.ground_contact)."""
        return bool(self._land[0] != 0.0)

    @property
    def maybe_landed(self) -> bool:
        return bool(self._land[1] != 0.0)

    @property
    def on_ground(self) -> bool:
        """Physical contact with the ground (truth, not the detector)."""
        return bool(self._ctl[K_CONTACT] != 0.0)

    @property
    def thrust_norm(self) -> float:
        """Actual normalised thrust (after the motor lag)."""
        # thrust_norm_from_rel in Python floats (read every tick by the commander's battery:
        # a compiled call from Python costs more than the arithmetic). The same IEEE
        # operations in the same order (the kernel is compiled without fastmath), so the
        # same bits; a NaN takes the compiled function (its min/max differ from Python's).
        rel = self._ctl.item(K_THR) / self.max_thrust_n
        f = self.propulsion.thr_mdl_fac
        if rel == rel and f >= 1e-9:
            r = 0.0 if rel < 0.0 else (1.0 if rel > 1.0 else rel)
            b = 1.0 - f
            return (-b + math.sqrt(b * b + 4.0 * f * r)) / (2.0 * f)
        return float(thrust_norm_from_rel(rel, self.propulsion.thr_mdl_fac))

    @property
    def thrust_setpoint_norm(self) -> float:
        """Normalised thrust the controllers command (before the motor lag)."""
        return float(self._ctl[K_USP])

    @property
    def q_setpoint_ned(self) -> np.ndarray:
        """Attitude setpoint in use (NED <- FRD): the command, or the position controller's
        output (for ATTITUDE_TARGET)."""
        return quat_zup_to_ned(self._ctl[K_QSP:K_QSP + 4])

    @property
    def rates_setpoint_frd_rad_s(self) -> np.ndarray:
        """Body-rate setpoint of the rate loop (FRD)."""
        return flu_to_frd(self._ctl[K_RATESP:K_RATESP + 3])

    @property
    def vel_setpoint_ned_m_s(self) -> np.ndarray:
        """Velocity setpoint of the position controller (NaN outside position control)."""
        if self._mode != _POS:
            return np.full(3, np.nan)
        return zup_to_ned(self._ctl[K_VELSP:K_VELSP + 3])

    @property
    def alt_amsl_m(self) -> float:
        return self.home_alt_m - float(self.pos_ned_m[2])

    def _arm_accel(self) -> np.ndarray:
        if self.arm_mode == "swing":
            return self.plant.arm_profile(self.t_s)[2]
        a = self.arm_servo
        cmd = self._ctl[K_ARM:K_ARM + 2]
        return a.wn_rad_s ** 2 * (cmd - self._x[6:8]) - 2 * a.zeta * a.wn_rad_s * self._x[14:16]

    @property
    def truth(self) -> SimTruth:
        """What was applied over the last step (cached per step)."""
        if self._truth_k == self._k and self._truth is not None:
            return self._truth
        te = self._ctl[K_TE:K_TE + 8]
        pd = np.zeros(8)
        if self._cfg[C_DIST] != 0.0:  # the profile at the last step's time
            paper_disturbance_into(self.t_s - self.dt_s - self._cfg[C_DIST_T0], pd)
        # tau_Phi = Q^T tau_b  ->  tau_b = Q^-T tau_Phi (Q of Eq. 2, inverted in closed form)
        ph, th = self._x[3], self._x[4]
        cph, sph, cth, sth = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
        t0, t1, t2 = te[3], te[4], te[5]
        w = (t2 + sth * t0) / cth  # the plant's Euler angles keep |pitch| < 90 deg
        tau_b = np.array([t0, cph * t1 + sph * w, cph * w - sph * t1])
        arm = self.plant.arm_coupling(self._x, self._arm_accel())
        drag = self._ctl[K_DRAG:K_DRAG + 3].copy()
        wind = self._ws[14:17].copy()
        self._truth = SimTruth(
            t_s=self.t_s, force_ext_zup_n=te[0:3].copy(), torque_ext_zup_nm=te[3:6].copy(),
            force_ext_ned_n=zup_to_ned(te[0:3]), torque_ext_ned_nm=zup_to_ned(te[3:6]),
            torque_ext_frd_nm=flu_to_frd(tau_b), paper_force_zup_n=pd[0:3].copy(),
            paper_torque_zup_nm=pd[3:6].copy(), drag_force_zup_n=drag,
            drag_force_ned_n=zup_to_ned(drag), wind_zup_m_s=wind, wind_ned_m_s=zup_to_ned(wind),
            arm_reaction_zup=arm, arm_reaction_ned=arm * _S6,
            thrust_n=float(self._ctl[K_THR]),
            torque_b_frd_nm=flu_to_frd(self._ctl[K_TAU:K_TAU + 3]), on_ground=self.on_ground,
            pos_ned_m=self.truth_pos_ned_m, vel_ned_m_s=self.truth_vel_ned_m_s,
            euler_ned_rad=self.truth_euler_ned_rad)
        self._truth_k = self._k
        return self._truth
