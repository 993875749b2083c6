"""The flight's two data steps, without I/O: telemetry (NED/FRD) -> the controller's z-up
state (:func:`state_from_telemetry`), and the setpoint path (:meth:`OffboardControl.step`:
control law -> the attitude + thrust setpoint PX4 gets, NED), with the one dt clamp
(:func:`clamp_dt`) and the one ThrustModel -> OffboardControl set-up
(:func:`build_offboard_control`). ``fly``, the offline loop and ``replay`` all use these.

This module is where the flight converts frames, and it converts with ``uam_offboard.frames``
only:

- position: ``p_zup = S (p_ned - home_ned)`` (home-relative, the mission's frame), predicted
  forward by the sample's age (``p += v age``, age <= ``MAX_PREDICT_S``) so a 50-250 Hz
  stream does not add a lag of up to one sample period to the loop;
- velocity ``v_zup = S v_ned``; attitude ``q_zup = [w, x, -y, -z]`` of ``q_ned``, ZYX Euler
  angles of it; body rates ``omega_flu = S omega_frd``;
- setpoint: the controller's desired attitude (z-up ZYX Euler angles, Eq. 22) -> NED Euler
  angles ``(roll, -pitch, -yaw)`` in degrees (MAVSDK's ``Offboard.set_attitude`` builds the
  SET_ATTITUDE_TARGET quaternion from them, exactly ``quat_zup_to_ned(quat_d)``); thrust in
  newtons -> PX4's normalised thrust through :class:`~uam_offboard.control.thrust.ThrustModel`,
  clipped to the mission's ``thrust_min_norm .. thrust_max_norm``.

Validity is data: a non-finite or stale state, an invalid controller output, a tilt above the
limit or a thrust outside 0..1 gives ``Setpoint.valid = False`` with a reason, and the caller
sends nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba.core.errors import NumbaError

from uam_offboard.control import ControlOutput, Reference, UamController, VehicleState
from uam_offboard.control.fused import (
    STEP_OK,
    euler_zyx_to_quat_into,
    quat_to_euler_zyx_into,
    state_from_ned_into,
)
from uam_offboard.control.layout import OUT, OUT_LAYOUT
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.flight.fast import RES, SPP, SPP_SIZE
from uam_offboard.frames import (
    euler_ned_to_zup,
    euler_zup_to_ned,
    frd_to_flu,
    ned_to_zup,
    quat_zup_to_ned,
)
from uam_offboard.rotations import euler_zyx_to_quat

__all__ = ["Setpoint", "OffboardControl", "HandoverEstimate", "state_from_telemetry",
           "clamp_dt", "build_offboard_control", "attitude_setpoint_ned", "thrust_setpoint_norm",
           "MAX_PREDICT_S", "ARM_STALE_S", "DT_CLAMP_PERIODS", "predict_s_of"]

MAX_PREDICT_S = 0.05     # predict the position forward by at most this sample age [s]
ARM_STALE_S = 0.5        # arm joint telemetry older than this: use the commanded joints [s]
TILT_MARGIN_DEG = 0.5    # numerical slack over the controller's own tilt limit [deg]
DT_CLAMP_PERIODS = (0.25, 4.0)   # the law's dt is clamped to this many loop periods [-]
HOVER_CLAMP_NORM = (0.05, 0.95)  # a hover thrust read from the vehicle is clamped to this

_EUL_D, _QUAT_D, _THRUST = (OUT.euler_d_zyx_rad, OUT_LAYOUT.slice("quat_d_nwu_flu"),
                            OUT.thrust_n)   # the controller's raw output vector


def clamp_dt(dt_s, period_s: float):
    """The one dt clamp: ``dt`` (a float or an array) to DT_CLAMP_PERIODS loop periods
    (a late tick must not make the integrators jump, a burst must not stall them)."""
    lo, hi = DT_CLAMP_PERIODS[0] * period_s, DT_CLAMP_PERIODS[1] * period_s
    if isinstance(dt_s, np.ndarray):
        return np.clip(dt_s, lo, hi)
    return min(max(float(dt_s), lo), hi)


def build_offboard_control(mission, params, *, hover_thrust_norm: float, thr_mdl_fac: float,
                           attitude_lead_s: float | None = None, inner_loop=None,
                           setpoint_delay_s: float = 0.01,
                           telemetry_delay_s: float = 0.002) -> OffboardControl:
    """The one set-up of the setpoint path: PX4's thrust model (MPC_THR_HOVER, THR_MDL_FAC,
    clamped to sane ranges) with the vehicle's mass, the mission's thrust and tilt limits
    given to the controller in newtons, and the controller behind PX4's attitude loop.

    ``inner_loop`` (a :class:`uam_offboard.control.leadlag.InnerLoop`: a measured or
    identified model of PX4's attitude/rate loops and motors; None: the mission's gains and
    lead as they are) schedules the position RBF's rate and the lead so that the linear
    loop keeps its margin with that vehicle and the link's ``setpoint_delay_s`` /
    ``telemetry_delay_s`` (``control.leadlag.scheduled_config``; docs/control.md, "The
    attitude lead and PX4's lag")."""
    from dataclasses import replace

    mass = params.total_mass_kg
    hover = min(max(float(hover_thrust_norm), HOVER_CLAMP_NORM[0]), HOVER_CLAMP_NORM[1])
    tm = ThrustModel(hover_thrust_norm=hover, thr_mdl_fac=min(max(float(thr_mdl_fac), 0.0),
                                                              1.0), mass_kg=mass)
    s = mission.safety
    cfg = replace(mission.controller.config, max_tilt_deg=s.max_tilt_deg,
                  thrust_min_n=tm.thrust_n(s.thrust_min_norm),
                  thrust_max_n=tm.thrust_n(s.thrust_max_norm))
    lead = mission.controller.attitude_lead_s if attitude_lead_s is None else attitude_lead_s
    if inner_loop is not None and cfg.variant == "underactuated":
        from uam_offboard.control.leadlag import scheduled_config
        cfg, lead, _ = scheduled_config(cfg, lead, inner_loop,
                                        period_s=1.0 / mission.loop_rate_hz,
                                        setpoint_delay_s=setpoint_delay_s,
                                        telemetry_delay_s=telemetry_delay_s)
    return OffboardControl(UamController(cfg, params, attitude_loop=False), tm,
                           thrust_min_norm=s.thrust_min_norm, thrust_max_norm=s.thrust_max_norm,
                           max_tilt_deg=s.max_tilt_deg, attitude_lead_s=lead)


def attitude_setpoint_ned(controller: UamController, out: ControlOutput, lead_s: float,
                          max_tilt_deg: float) -> tuple[tuple[float, float, float], np.ndarray]:
    """The attitude sent: the desired attitude (Eq. 22), led by ``lead_s`` of its filtered
    rate when > 0; returns (NED ZYX Euler angles [rad], NED quaternion)."""
    eul = (out.euler_d_rad if lead_s <= 0.0 else controller.led_attitude(lead_s, max_tilt_deg))
    roll, pitch, yaw = euler_zup_to_ned(*(float(v) for v in eul))
    q = (quat_zup_to_ned(out.quat_d) if lead_s <= 0.0
         else np.asarray(euler_zyx_to_quat(roll, pitch, yaw)))
    return (roll, pitch, yaw), q


def thrust_setpoint_norm(thrust_model: ThrustModel, thrust_n: float, lo: float,
                         hi: float) -> float:
    """The normalised thrust sent: PX4's thrust model, clipped to the mission's limits."""
    return min(max(thrust_model.thrust_norm(thrust_n), lo), hi)


def state_from_telemetry(snap, home_ned_m: np.ndarray, out: VehicleState,
                         arm_fallback_rad=None, arm_rate_fallback_rad_s=None,
                         *, predict: bool = True) -> bool:
    """Fill ``out`` (z-up, home-relative) from a :class:`~uam_offboard.link.TelemetrySnapshot`.

    Arm joints come from telemetry when fresh (< ``ARM_STALE_S``), else from the fallback
    (the commanded joint trajectory). Returns True when the arm telemetry was used.
    """
    predict_s = predict_s_of(snap.age_posvel_s) if predict else 0.0
    out.t_s = snap.t_s
    # one compiled call, into out's own arrays (frames.S and euler_ned_to_zup as exact
    # sign changes: the numbers of ned_to_zup(...) etc., pinned by tests/unit/test_speed_*)
    try:
        ok = state_from_ned_into(snap.pos_ned_m, snap.vel_ned_m_s, snap.q_ned,
                                 snap.omega_frd_rad_s, home_ned_m, predict_s, out.pos_m,
                                 out.vel_m_s, out.euler_rad, out.omega_b_rad_s)
    except NumbaError:   # numba refused the types (lists...): the slow way (a kernel bug
        # is not caught: it raises as any other)
        ok = False
    if not ok:
        _state_from_ned(snap, home_ned_m, predict_s, out)
    arm_ok = snap.age_arm_s < ARM_STALE_S
    if arm_ok:
        out.arm_rad = snap.arm_rad.copy()
        out.arm_rate_rad_s = snap.arm_rate_rad_s.copy()
    elif arm_fallback_rad is not None:
        out.arm_rad = np.array(arm_fallback_rad, dtype=float)
        out.arm_rate_rad_s = (np.zeros(2) if arm_rate_fallback_rad_s is None
                              else np.array(arm_rate_fallback_rad_s, dtype=float))
    return arm_ok


def predict_s_of(age_s: float) -> float:
    """How far the position is predicted forward: the sample's age, at most MAX_PREDICT_S,
    0 for an age that is not positive and finite."""
    return min(age_s, MAX_PREDICT_S) if 0.0 < age_s < math.inf else 0.0


def _state_from_ned(snap, home_ned_m, predict_s: float, out: VehicleState) -> None:
    """:func:`state_from_ned_into` for inputs it does not take: fresh arrays in ``out``."""
    pos = np.asarray(snap.pos_ned_m, dtype=float) - home_ned_m
    if predict_s != 0.0:
        pos += np.asarray(snap.vel_ned_m_s, dtype=float) * predict_s
    out.pos_m = ned_to_zup(pos)
    out.vel_m_s = ned_to_zup(snap.vel_ned_m_s)
    eul = np.empty(3)        # the ZYX angles of q_ned (NED), then the one frame change
    quat_to_euler_zyx_into(np.ascontiguousarray(snap.q_ned, dtype=float), eul)
    out.euler_rad = np.array(euler_ned_to_zup(float(eul[0]), float(eul[1]), float(eul[2])))
    out.omega_b_rad_s = frd_to_flu(snap.omega_frd_rad_s)


class HandoverEstimate:
    """The disturbance PX4's hold is fighting, from telemetry while it still flies (z-up,
    m/s^2, the quantity the controller reports as ``f_hat_pos``), for a bumpless hand-over
    (:meth:`UamController.preload_disturbance`).

    With the system's translation m a = T b3 - m g e3 + d (Eq. 15 with M12 = 0 at the
    COM) and the thrust unknown, the vertical balance T b3_z = m (a_z + g) - d_z with
    d_z = 0 gives the horizontal part

        d_h / m = a_h - (a_z + g) b3_h / b3_z,

    b3 = R e3 the body's thrust axis from the attitude. Averaged over the window: the tilt
    term is the mean of the samples, a_h = (v_end - v_start) / window (the exact mean
    acceleration). The vertical component is left at 0: a hover-thrust mismatch is not a
    wind, and the position law's own terms take it. ``value`` is None until the window
    spans ``min_span_s``.
    """

    def __init__(self, gravity_m_s2: float, *, min_span_s: float = 0.2):
        self.g = float(gravity_m_s2)
        self.min_span_s = float(min_span_s)
        self.n = 0
        self._sum = np.zeros(2)
        self._t0 = self._t1 = math.nan
        self._v0 = np.zeros(3)
        self._v1 = np.zeros(3)

    def add(self, t_s: float, vel_m_s: np.ndarray, euler_rad: np.ndarray) -> None:
        """One sample: time [s], velocity (z-up) [m/s], ZYX Euler angles (z-up) [rad]."""
        ph, th, ps = (float(v) for v in euler_rad)
        if not (math.isfinite(t_s) and math.isfinite(ph) and math.isfinite(th)
                and math.isfinite(ps) and np.all(np.isfinite(vel_m_s))):
            return
        cph, sph, cth, sth = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
        cps, sps = math.cos(ps), math.sin(ps)
        b3z = cth * cph
        if b3z < 0.5:            # tilted beyond 60 deg: not a hold
            return
        b3x = cps * sth * cph + sps * sph
        b3y = sps * sth * cph - cps * sph
        self._sum[0] -= b3x / b3z
        self._sum[1] -= b3y / b3z
        if self.n == 0:
            self._t0 = t_s
            self._v0[:] = vel_m_s
        self._t1 = t_s
        self._v1[:] = vel_m_s
        self.n += 1

    @property
    def span_s(self) -> float:
        return self._t1 - self._t0 if self.n else 0.0

    def value(self) -> np.ndarray | None:
        span = self.span_s
        if self.n < 2 or not span >= self.min_span_s:
            return None
        a = (self._v1 - self._v0) / span
        f = np.zeros(3)
        lift = self.g + a[2]
        f[0] = lift * self._sum[0] / self.n + a[0]
        f[1] = lift * self._sum[1] / self.n + a[1]
        return f


@dataclass(slots=True)
class Setpoint:
    """What is sent to PX4 (NED): ZYX Euler angles in degrees and normalised thrust."""

    valid: bool = False
    reason: str = "not computed"
    roll_deg: float = math.nan
    pitch_deg: float = math.nan
    yaw_deg: float = math.nan
    thrust_norm: float = math.nan
    tilt_deg: float = math.nan
    euler_ned_rad: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    q_ned: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))


class OffboardControl:
    """The controller library behind PX4's attitude loop: position law + desired attitude
    (``UamController(..., attitude_loop=False)``) + the thrust model + the mission limits.

    ``thrust_min_norm``/``thrust_max_norm`` clip the normalised thrust sent;
    ``max_tilt_deg`` is the controller's own tilt limit (checked again here).
    """

    def __init__(self, controller: UamController, thrust_model: ThrustModel, *,
                 thrust_min_norm: float, thrust_max_norm: float, max_tilt_deg: float,
                 attitude_lead_s: float = 0.0):
        if not 0.0 <= thrust_min_norm < thrust_max_norm <= 1.0:
            raise ValueError(f"thrust limits {thrust_min_norm}..{thrust_max_norm}: expected "
                             "0 <= min < max <= 1")
        self.controller = controller
        self.thrust_model = thrust_model
        self.thrust_min_norm = float(thrust_min_norm)
        self.thrust_max_norm = float(thrust_max_norm)
        self.max_tilt_deg = float(max_tilt_deg)
        if not 0.0 <= attitude_lead_s <= 1.0:
            raise ValueError(f"attitude_lead_s {attitude_lead_s}: expected 0 .. 1 s")
        self.attitude_lead_s = float(attitude_lead_s)
        self.setpoint = Setpoint()
        self._cos_max_tilt = math.cos(math.radians(self.max_tilt_deg))
        self._led = np.empty(3)
        self._q = np.empty(4)
        self._output: ControlOutput | None = None
        self._stepped = False
        self._valid = False
        self._reason = ""
        tm = thrust_model
        f = tm.thr_mdl_fac
        self.fused_params = np.empty(SPP_SIZE)   # flight/fast.py's SPP: this path's constants
        self.fused_params[[SPP.lead_s, SPP.cos_max_tilt, SPP.max_thrust_n, SPP.thr_mdl_fac,
                           SPP.one_minus_f_sq, SPP.thrust_lo, SPP.thrust_hi,
                           SPP.tilt_invalid_deg]] = (
            self.attitude_lead_s, self._cos_max_tilt, tm.max_thrust_n, f, (1.0 - f) ** 2,
            self.thrust_min_norm, self.thrust_max_norm,
            self.max_tilt_deg + TILT_MARGIN_DEG)    # _validate's limit, the same sum

    @property
    def output(self) -> ControlOutput | None:
        """The last step's :class:`ControlOutput` (None before the first step), built when
        read: the tick itself reads the controller's raw vector (``controller.out``)."""
        if self._output is None and self._stepped:
            self._output = self.controller._wrap(self.controller.out, self._valid, self._reason)
        return self._output

    @property
    def output_ready(self) -> bool:
        """True once the law ran (``controller.out`` holds its last step, NaN if refused)."""
        return self._stepped

    def step(self, t_s: float, state: VehicleState, ref: Reference, dt_s: float, *,
             adapt: bool, state_age_s: float, max_state_age_s: float) -> Setpoint:
        """Run the law; fill and return :attr:`setpoint` (valid or not, never raises).

        One compiled call for the state packing and the law (``UamController.step_packed``)
        and one for the lead; then the frame change, the thrust model and the checks."""
        ctl = self.controller
        reason = ctl.step_packed(t_s, state, ref, dt_s, adapt=adapt, state_age_s=state_age_s,
                                 max_state_age_s=max_state_age_s)
        self._stepped, self._valid, self._reason, self._output = True, not reason, reason, None
        sp = self.setpoint
        if reason:
            sp.valid, sp.reason = False, reason
            return sp
        o = ctl.out
        if self.attitude_lead_s <= 0.0:
            e = _EUL_D
            roll, pitch, yaw = euler_zup_to_ned(float(o[e]), float(o[e + 1]), float(o[e + 2]))
            q = quat_zup_to_ned(o[_QUAT_D])
        else:
            led = self._led
            ctl.led_attitude_into(self.attitude_lead_s, self._cos_max_tilt, led)
            roll, pitch, yaw = euler_zup_to_ned(float(led[0]), float(led[1]), float(led[2]))
            q = self._q
            euler_zyx_to_quat_into(roll, pitch, yaw, q)   # rotations.euler_zyx_to_quat
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))))
        u = thrust_setpoint_norm(self.thrust_model, float(o[_THRUST]), self.thrust_min_norm,
                                 self.thrust_max_norm)
        e = sp.euler_ned_rad
        e[0], e[1], e[2] = roll, pitch, yaw
        sp.q_ned[:] = q
        sp.roll_deg, sp.pitch_deg, sp.yaw_deg = (math.degrees(roll), math.degrees(pitch),
                                                 math.degrees(yaw))
        sp.thrust_norm, sp.tilt_deg = u, tilt
        return self._validate(sp)

    def fused_done(self, code: int, r: list) -> Setpoint:
        """:meth:`step`'s bookkeeping and checks after the flight core's fused tracking call
        (flight/fast.py ``tracking_step``, which ran the law and wrote the NED quaternion
        and Euler angles into :attr:`setpoint`): ``code`` its return, ``r`` its results (``RES``, a list)."""
        sp = self.setpoint
        if code != STEP_OK:
            reason = self.controller.step_reason(code)
            self._stepped, self._valid, self._reason, self._output = True, not reason, \
                reason, None
            if reason:
                sp.valid, sp.reason = False, reason
                return sp
        else:                                   # step_reason(STEP_OK) is ""
            self._stepped, self._valid, self._reason, self._output = True, True, "", None
        # (the call wrote sp.euler_ned_rad and sp.q_ned: views of its buffer)
        sp.roll_deg, sp.pitch_deg, sp.yaw_deg = r[RES.roll_deg], r[RES.pitch_deg], \
            r[RES.yaw_deg]
        sp.thrust_norm, sp.tilt_deg = r[RES.thrust_norm], r[RES.tilt_deg]
        if r[RES.sp_ok]:                        # the kernel found _validate's checks passed
            sp.valid, sp.reason = True, ""
            return sp
        return self._validate(sp)

    def _validate(self, sp: Setpoint) -> Setpoint:
        """The setpoint's checks (both paths): finite, within the tilt limit."""
        tilt, u = sp.tilt_deg, sp.thrust_norm
        if not (math.isfinite(tilt) and math.isfinite(u) and math.isfinite(sp.yaw_deg)):
            sp.valid, sp.reason = False, "non-finite setpoint"
        elif tilt > self.max_tilt_deg + TILT_MARGIN_DEG:
            sp.valid, sp.reason = False, f"tilt {tilt:.1f} deg above the limit"
        else:
            sp.valid, sp.reason = True, ""
        return sp
