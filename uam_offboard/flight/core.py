"""One flight's logic, tick by tick, without I/O: :class:`Flight` ``.tick(t, snapshot)``.

Both drivers call it once per control tick - ``fly`` (``app/runner.py``, over MAVSDK) and the
offline loop (``app/offline.py``, the simulator's vehicle in process) - so they fly the same
flight. One tick passes through::

    Flight.tick(t, snap)
      observe(snap)                      -> Observation (z-up, home-relative; modes, armed)
      Sequencer.step(t, obs)             -> actions (commands for the driver, local changes)
      clamp_dt(t - t_last, period)
      tracking (TrackRef, fresh state): Flight._fast_tick -> flight/fast.py tracking_step,
        one compiled call: the state, r(t) (Mission.reference_table), the law, the lead, the
        NED setpoint, the thrust model, the error sample, the measured tilt, and the
        verdicts of the setpoint's checks and of the safety rules' float checks
      otherwise: Flight._python_tick
        Sequencer.reference.at(t, state)   -> Reference (follow / approach / mission r(t))
        state_from_telemetry(snap, ...)    -> VehicleState (z-up, predicted by the sample age)
        HandoverEstimate.add(...)          (pre-stream only)
        OffboardControl.step(...)          -> Setpoint (NED attitude + normalised thrust)
        the error sample of a new position -> ErrorSeries (summary.py)
      ArmCommandLimiter.due(...)         -> joint command or None
      SafetyMonitor.check(...)           -> trip -> Sequencer.abort(...)
        (compiled tick: SafetyMonitor.check_fast on the call's verdict; check when not clear)
    -> TickOut (actions, setpoint, send?, joint command, flags)

Both ways give the same numbers to the last bit (tests/unit/test_core_fast_tick.py);
``Flight.fast_tick = False`` flies every tick the Python way. The observation, the state,
``TickOut.ref`` and the setpoint are the tick's: their arrays are reused (written in place)
from tick to tick.

The driver then performs the actions, sends the setpoint when ``send`` is True, reports the
send's outcome (:meth:`Flight.send_result`) and commands' outcomes
(:meth:`Sequencer.command_done`), logs the tick and renders its dashboard.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba.core.errors import NumbaError

from uam_offboard.control import Reference, VehicleState
from uam_offboard.control.layout import REF_LAYOUT
from uam_offboard.flight.fast import (
    FAST_NOT_APPLICABLE,
    FB_HDR,
    FB_RES,
    FB_SFP,
    FB_SIZE,
    FB_SP_E,
    FB_SP_Q,
    FB_SPP,
    FB_STATE,
    RES,
    RES_SIZE,
    SFP_SIZE,
    SPP_SIZE,
    tracking_step,
)
from uam_offboard.flight.safety import SafetyMonitor
from uam_offboard.flight.sequencer import (
    Act,
    Action,
    Observation,
    Sequencer,
    SequencerOptions,
    Step,
    TrackRef,
)
from uam_offboard.flight.setpoint import (
    ARM_STALE_S,
    OffboardControl,
    Setpoint,
    build_offboard_control,
    clamp_dt,
    predict_s_of,
    state_from_telemetry,
)
from uam_offboard.flight.summary import ErrorSeries, build_summary
from uam_offboard.flight.vocabulary import End, Flag, exit_code
from uam_offboard.frames import ned_to_zup

__all__ = ["Flight", "TickOut", "ArmCommandLimiter", "observe", "ARM_CMD_HZ",
           "ARM_KEEPALIVE_S", "ARM_CMD_EPS_RAD"]

# the flags as plain ints (an IntFlag operation costs about a microsecond, the tick does ~6)
_ARMED, _CONTROL_INVALID, _OFFBOARD, _SEND_FAILED, _LINK_LOST, _TELEMETRY_STALE, \
    _PILOT_TAKEOVER = (int(f) for f in (Flag.ARMED, Flag.CONTROL_INVALID, Flag.OFFBOARD,
                                        Flag.SEND_FAILED, Flag.LINK_LOST,
                                        Flag.TELEMETRY_STALE, Flag.PILOT_TAKEOVER))

_F64 = np.dtype(np.float64)
_RES_TILT_MEAS, _RES_SAFE, _RES_LOW, _RES_E0, _RES_E1, _RES_E2 = (
    RES.tilt_meas_deg, RES.safe, RES.low, RES.e0, RES.e1, RES.e2)
_TRACKING, _APPROACH, _SETTLE = Step.TRACKING, Step.APPROACH, Step.SETTLE
_START_STREAM, _PRELOAD = Act.START_STREAM, Act.PRELOAD

ARM_CMD_HZ = 25.0            # arm joint commands at most this often [Hz]
ARM_KEEPALIVE_S = 1.0        # ... and at least this often while streaming [s]
ARM_CMD_EPS_RAD = 1e-3       # ... or when the commanded joint moved more than this [rad]


def observe(snap, home_ned_m: np.ndarray, link_lost_s: float, texts=(),
            out: Observation | None = None) -> Observation:
    """What the sequencer looks at, from a telemetry snapshot (positions z-up, from home)."""
    o = out if out is not None else Observation()
    a = snap.armed
    o.armed = a if a is True or a is False else bool(a)
    o.flight_mode = snap.flight_mode
    o.landed_state = snap.landed_state
    a = snap.in_air
    o.in_air = a if a is True or a is False else bool(a)
    # ned_to_zup(p - home) and ned_to_zup(v) into the observation's own arrays, one float
    # at a time (frames.S as products by -1: the same IEEE operations; no new arrays a tick)
    p, v, pn, vn = o.pos_m, o.vel_m_s, snap.pos_ned_m, snap.vel_ned_m_s
    if (p.__class__ is v.__class__ is pn.__class__ is vn.__class__ is home_ned_m.__class__
            is np.ndarray and p.size == v.size == pn.size == vn.size == home_ned_m.size == 3):
        p0, p1, p2 = pn.tolist()
        h0, h1, h2 = home_ned_m.tolist()
        v0, v1, v2 = vn.tolist()
        h = (p2 - h2) * -1.0
        p[0], p[1], p[2] = p0 - h0, (p1 - h1) * -1.0, h
        v[0], v[1], v[2] = v0 * 1.0, v1 * -1.0, v2 * -1.0
        # float(p[2]): h itself when p holds doubles (h is a Python float, stored exactly)
        o.height_m = h if p.dtype is _F64 and h.__class__ is float else float(p[2])
    else:
        o.pos_m = ned_to_zup(snap.pos_ned_m - home_ned_m)
        o.vel_m_s = ned_to_zup(snap.vel_ned_m_s)
        o.height_m = float(o.pos_m[2])
    o.link_ok = snap.age_any_s <= link_lost_s   # a bool for floats (numpy's: bool() it)
    if o.link_ok.__class__ is not bool:
        o.link_ok = bool(o.link_ok)
    o.texts = texts if texts.__class__ is tuple else tuple(texts)
    return o


class ArmCommandLimiter:
    """Arm joint commands: at most ARM_CMD_HZ, when they moved more than ARM_CMD_EPS_RAD,
    and at least every ARM_KEEPALIVE_S."""

    def __init__(self):
        self._next = 0.0
        self._last_t = -1e9
        self._last = (math.nan, math.nan)

    def due(self, t_s: float, q) -> bool:
        if t_s < self._next:
            return False
        q0, q1 = float(q[0]), float(q[1])
        return (t_s - self._last_t >= ARM_KEEPALIVE_S
                or not (abs(q0 - self._last[0]) <= ARM_CMD_EPS_RAD
                        and abs(q1 - self._last[1]) <= ARM_CMD_EPS_RAD))

    def sent(self, t_s: float, q) -> None:
        self._last = (float(q[0]), float(q[1]))
        self._last_t = t_s
        self._next = t_s + 1.0 / ARM_CMD_HZ


@dataclass
class TickOut:
    """What one tick decided (reused from tick to tick)."""

    actions: list[Action] = field(default_factory=list)
    setpoint: Setpoint | None = None
    send: bool = False
    ref: Reference | None = None
    arm_rad: np.ndarray | None = None
    flags: int = 0
    valid: bool = False
    pos_error_m: tuple[float, float, float] | None = None


class Flight:
    """One flight (module docstring). Times are mission seconds: ``t_abs - t0_s``.

    ``period_s``: the nominal control period (dt clamp, the first dt). The setpoint path is
    built by :meth:`preflight_done` from the vehicle's thrust parameters.
    """

    #: the tracking tick's compiled path (flight/fast.py); False: every tick on the Python
    #: path (the same numbers; tests fly both)
    fast_tick = True

    def __init__(self, mission, params, *, period_s: float, t0_s: float = 0.0,
                 options: SequencerOptions | None = None,
                 attitude_lead_s: float | None = None):
        self.mission = mission
        self.params = params
        self.period_s = float(period_s)
        self.t0_s = float(t0_s)
        self.machine = Sequencer(mission, gravity_m_s2=params.gravity_m_s2, options=options)
        self.safety = SafetyMonitor(mission.safety)
        self.control: OffboardControl | None = None
        self.attitude_lead_s = attitude_lead_s
        self.home_ned_m = np.zeros(3)
        self.state = VehicleState()
        self.obs = Observation()
        self.out = TickOut()
        self.tracking = ErrorSeries()
        self.settling = ErrorSeries()
        self.approach_max_abs_error_m = np.zeros(3)
        self.arm_limiter = ArmCommandLimiter()
        self.hover_thrust_norm = math.nan
        self.thr_mdl_fac = math.nan
        self._last_ctrl = math.nan
        self._last_pv_seq = -1
        self._send_failed = False
        self._sticky_flags = 0           # the flags of a trip stay on for the rest
        self._stale_s = mission.safety.stale_telemetry_s
        self._link_lost_s = mission.safety.link_lost_s
        self._fast = None                # flight/fast.py's tables and buffers (_fast_setup)
        self._fast_r: list = []          # the compiled call's results (RES), this tick's
        self._fast_refused = False       # the compiled call raised once: Python path
        self.fast_ticks = 0              # ticks flown by the compiled path (tests read it)

    @property
    def _fast_tilt(self) -> float:
        """The measured tilt the last compiled tick computed (the safety rule's input)."""
        return self._fast_r[_RES_TILT_MEAS] if self._fast_r else math.nan

    # ------------------------------------------------------------------ set-up
    def preflight_done(self, t_abs_s: float, snap, *, hover_thrust_norm: float,
                       thr_mdl_fac: float) -> list[Action]:
        """Pre-flight checks passed (the vehicle on the ground, disarmed): home is where the
        vehicle is; the setpoint path is built; the sequencer arms (or refuses)."""
        self.home_ned_m = np.array(snap.pos_ned_m, dtype=float)
        self.hover_thrust_norm = float(hover_thrust_norm)
        self.thr_mdl_fac = float(thr_mdl_fac)
        self.control = build_offboard_control(self.mission, self.params,
                                              hover_thrust_norm=hover_thrust_norm,
                                              thr_mdl_fac=thr_mdl_fac,
                                              attitude_lead_s=self.attitude_lead_s)
        self.warm_up(snap)
        obs = observe(snap, self.home_ned_m, self._link_lost_s, (), self.obs)
        return self.machine.preflight_done(t_abs_s - self.t0_s, obs)

    def warm_up(self, snap) -> bool:
        """Compile (or load from numba's cache) the compiled tracking tick before the flight:
        a fresh install (or any edit of a kernel source, ``_numba_cache``) otherwise compiles
        it at the first tracking tick, seconds inside the loop, and the loop watchdog ends the
        flight (measured: the README's polygon on a cold cache, Hold at t = 19.75 s). One
        call with this flight's argument types (the snapshot's arrays, home, the mission's
        reference table) on copies of the buffers the call writes: nothing of the flight
        changes, and the first tracking tick sets its buffers up afresh. True when it ran."""
        if self.control is None:
            return False
        fx = self._fast_setup(self.mission)
        self._fast = None
        if fx is None:
            return False
        _, ctl, tab, _, fb, _, _ = fx
        law = ctl.controller
        try:
            tracking_step(0.0, 0.0, False, 0.0, float(self.period_s), predict_s_of(math.inf),
                          False, False, law.attitude_loop, tab, snap.pos_ned_m,
                          snap.vel_ned_m_s, snap.q_ned, snap.omega_frd_rad_s, snap.arm_rad,
                          snap.arm_rate_rad_s, self.home_ned_m, law.buf.copy(), fb.copy())
        except NumbaError:      # types numba does not take: the flight takes the Python path
            return False
        return True

    def refuse(self, t_abs_s: float, reason: str) -> list[Action]:
        return self.machine.refuse(t_abs_s - self.t0_s, reason)

    def send_result(self, ok: bool) -> None:
        """The driver's outcome of this tick's setpoint send (False: the send failed)."""
        self._send_failed = not ok

    # ------------------------------------------------------------------ the tick
    def tick(self, t_abs_s: float, snap, texts=()) -> TickOut:
        """One control tick at ``t_abs_s`` (the snapshot's clock); see the module docstring."""
        m = self.machine
        t = t_abs_s - self.t0_s
        out = self.out
        obs = observe(snap, self.home_ned_m, self._link_lost_s, texts, self.obs)
        actions = m.step(t, obs)
        for a in actions:
            self._local(a)
        out.actions = actions
        out.send = False
        out.valid = False
        out.arm_rad = None
        out.ref = None
        out.pos_error_m = None
        flags = 0
        state_age = snap.state_age_s
        if snap.armed:
            flags |= _ARMED
        src = m.reference
        ctl = self.control
        if src is not None and ctl is not None:
            state = self.state
            dt = self.period_s if math.isnan(self._last_ctrl) else t - self._last_ctrl
            dt = clamp_dt(dt, self.period_s)
            self._last_ctrl = t
            tilt = math.nan
            fast = (self.fast_tick and src.__class__ is TrackRef and m.handover is None
                    and state_age <= self._stale_s and self._fast_tick(t, snap, src, dt))
            if fast:
                ref, sp, r = out.ref, out.setpoint, self._fast_r
                tilt = r[_RES_TILT_MEAS]
            else:
                ref, sp = self._python_tick(t, snap, src, dt)
            valid = out.valid = sp.valid
            if not valid:
                flags |= _CONTROL_INVALID
            lim = self.arm_limiter
            if m.streaming and t >= lim._next and lim.due(t, ref.arm_rad):   # (due's 1st test)
                out.arm_rad = ref.arm_rad.copy()
            if m.engaged and not (m.failsafes or m.end is not None):   # not m.aborting
                tracking = m.step_ is _TRACKING
                if fast:
                    # the compiled call's verdict on the float rules; the monitor decides
                    trip = self.safety.check_fast(t, snap.age_any_s, state_age, valid,
                                                  tracking, self._send_failed, r[_RES_SAFE],
                                                  r[_RES_LOW], state.pos_m, state.vel_m_s,
                                                  tilt)
                else:
                    _, qx, qy, _ = np.asarray(snap.q_ned, dtype=float).tolist()
                    tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (
                        qx * qx + qy * qy)))))
                    trip = self.safety.check(t, age_any_s=snap.age_any_s,
                                             state_age_s=state_age, pos_m=state.pos_m,
                                             vel_m_s=state.vel_m_s, tilt_deg=tilt,
                                             control_valid=valid, tracking=tracking,
                                             send_failed=self._send_failed)
                if trip is not None:
                    self._sticky_flags |= int(trip.flag)
                    more = m.abort(t, trip.kind, trip.message)
                    for a in more:
                        self._local(a)
                    actions.extend(more)
            out.send = m.streaming and valid
        else:
            out.setpoint = None
        if m.engaged:
            flags |= _OFFBOARD
        if self._send_failed:
            flags |= _SEND_FAILED
        if snap.age_any_s > self._link_lost_s:
            flags |= _LINK_LOST
        elif state_age > self._stale_s:
            flags |= _TELEMETRY_STALE
        if m.takeover is not None:
            flags |= _PILOT_TAKEOVER
        out.flags = flags | self._sticky_flags
        return out

    def _python_tick(self, t: float, snap, src, dt: float):
        """The tick's numbers by the Python path (any reference source): the state, r(t),
        the hand-over sample, the setpoint path, the error sample. Returns (ref, setpoint)."""
        m, out, state, ctl = self.machine, self.out, self.state, self.control
        state_age = snap.state_age_s
        if src.needs_state:
            # the commanded joints only when the arm's telemetry is stale (ApproachRef's
            # arm_at evaluates the whole reference, which src.at below does again)
            arm_fb = None if snap.age_arm_s < ARM_STALE_S else src.arm_at(t)
            state_from_telemetry(snap, self.home_ned_m, state, arm_fb, None)
            ref = src.at(t, state)
        else:
            ref = src.at(t)
            state_from_telemetry(snap, self.home_ned_m, state, ref.arm_rad,
                                 ref.arm_rate_rad_s)
        out.ref = ref
        ho = m.handover
        if ho is not None and state_age <= self._stale_s:
            ho.add(t, state.vel_m_s, state.euler_rad)
        sp = ctl.step(t, state, ref, dt, adapt=m.adapt, state_age_s=state_age,
                      max_state_age_s=self._stale_s)
        out.setpoint = sp
        if m.engaged and snap.posvel_seq != self._last_pv_seq:
            self._error_sample(snap, src, t)
        return ref, sp

    def _fast_tick(self, t: float, snap, src: TrackRef, dt: float) -> bool:
        """The tracking tick's numbers in one compiled call (flight/fast.py), the same as
        :meth:`_python_tick`'s; False (nothing changed) when it does not apply: no reference
        table, or inputs numba does not take."""
        ctl = self.control
        fx = self._fast
        if fx is None or fx[0] is not src.mission or fx[1] is not ctl:
            fx = self._fast_setup(src.mission)
            if fx is None:
                return False
        _, _, tab, ref, fb, res, views = fx
        m, out, state = self.machine, self.out, self.state
        if state.pos_m is not views[0] or state.arm_rad is not views[4] or \
                state.arm_rate_rad_s is not views[5] or state.vel_m_s is not views[1] or \
                state.euler_rad is not views[2] or state.omega_b_rad_s is not views[3]:
            # the Python path (or someone) gave the state new arrays: the buffer's again
            (state.pos_m, state.vel_m_s, state.euler_rad, state.omega_b_rad_s, state.arm_rad,
             state.arm_rate_rad_s) = views[:6]
        sp = ctl.setpoint
        if sp.q_ned is not views[6]:            # the kernel writes the buffer's quaternion
            views[6][:] = sp.q_ned
            sp.q_ned = views[6]
        if sp.euler_ned_rad is not views[7]:    # ... and Euler angles
            views[7][:] = sp.euler_ned_rad
            sp.euler_ned_rad = views[7]
        sample = m.engaged and snap.posvel_seq != self._last_pv_seq
        t_rx = snap.posvel_rx_s - self.t0_s
        law = ctl.controller
        try:
            code = tracking_step(
                t - src.t0_s, t_rx - src.t0_s, sample, float(t), float(dt),
                predict_s_of(snap.age_posvel_s), snap.age_arm_s < ARM_STALE_S,
                bool(m.adapt), law.attitude_loop, tab, snap.pos_ned_m, snap.vel_ned_m_s,
                snap.q_ned, snap.omega_frd_rad_s, snap.arm_rad, snap.arm_rate_rad_s,
                self.home_ned_m, law.buf, fb)
        except NumbaError:   # numba refused the types (lists...): the Python path; a bug in
            # the kernel (an IndexError...) is not caught here and ends the tick as any other
            self._fast_refused = True         # (for the rest of the flight: numba would try
            self._fast = None                 # to compile for the new types every tick)
            return False
        if code == FAST_NOT_APPLICABLE:
            return False
        state.t_s = snap.t_s
        self.fast_ticks += 1
        out.ref = ref
        r = self._fast_r = res.tolist()
        out.setpoint = ctl.fused_done(code, r)
        if sample:
            self._last_pv_seq = snap.posvel_seq
            self._error_record(t_rx, (r[_RES_E0], r[_RES_E1], r[_RES_E2]))
        return True

    def _fast_setup(self, mission):
        """The compiled path's tables and buffers for ``mission`` and this setpoint path: the
        reference table; the flight's buffer (flight/fast.py FB_*) with the table's header
        and the setpoint constants; the state's and the setpoint quaternion's arrays as
        views of it; a :class:`Reference` whose arrays are views of the law's reference
        vector, which the compiled call fills (TickOut.ref holds this tick's r(t) until the
        next tick)."""
        table = mission.reference_table()
        self._fast = None
        ctl = self.control
        if table is None or ctl is None:
            return None
        law = ctl.controller
        if self._fast_refused or not law.buffer_ok():
            return None
        fb = np.zeros(FB_SIZE)
        fb[FB_HDR:FB_HDR + table[0].size] = table[0]
        fb[FB_SPP:FB_SPP + SPP_SIZE] = ctl.fused_params
        fb[FB_SFP:FB_SFP + SFP_SIZE] = self.safety.fast_params()
        o = FB_STATE
        st = self.state
        views = (fb[o:o + 3], fb[o + 3:o + 6], fb[o + 6:o + 9], fb[o + 9:o + 12],
                 fb[o + 12:o + 14], fb[o + 14:o + 16], fb[FB_SP_Q:FB_SP_Q + 4],
                 fb[FB_SP_E:FB_SP_E + 3])
        for v, cur in zip(views, (st.pos_m, st.vel_m_s, st.euler_rad, st.omega_b_rad_s,
                                  st.arm_rad, st.arm_rate_rad_s, ctl.setpoint.q_ned,
                                  ctl.setpoint.euler_ned_rad), strict=True):
            v[:] = cur                        # the current values (the kernel overwrites)
        rv = law._ref
        v = {f: rv[REF_LAYOUT.slice(f)] for f in ("pos_m", "vel_m_s", "acc_m_s2", "arm_rad",
                                                  "arm_rate_rad_s", "arm_acc_rad_s2")}
        ref = Reference(yaw_rad=mission.yaw_rad, yaw_rate_rad_s=0.0, **v)
        self._fast = (mission, ctl, table[1], ref, fb, fb[FB_RES:FB_RES + RES_SIZE], views)
        return self._fast

    def _local(self, a: Action) -> None:
        """The actions the core itself performs (the driver also sees them)."""
        if a.kind is _START_STREAM and self.control is not None:
            self.control.controller.reset()
            self._last_ctrl = math.nan
        elif a.kind is _PRELOAD and self.control is not None:
            self.control.controller.preload_disturbance(np.asarray(a.value, dtype=float))

    def _error_sample(self, snap, src, t: float) -> None:
        """One new position sample against r at its receive time (summary.py)."""
        self._last_pv_seq = snap.posvel_seq
        t_rx = snap.posvel_rx_s - self.t0_s
        r_pos = src.pos_at(t_rx, self.state) if src.needs_state else src.pos_at(t_rx)
        # r - ned_to_zup(p_ned - home), one float at a time (the same IEEE operations)
        r0, r1, r2 = np.asarray(r_pos, dtype=float).tolist()
        p0, p1, p2 = np.asarray(snap.pos_ned_m, dtype=float).tolist()
        h0, h1, h2 = self.home_ned_m.tolist()
        self._error_record(t_rx, (r0 - (p0 - h0), r1 - (p1 - h1) * -1.0,
                                  r2 - (p2 - h2) * -1.0))

    def _error_record(self, t_rx: float, e: tuple[float, float, float]) -> None:
        """The error ``e`` (z-up, r - p) of a sample received at ``t_rx``, into the phase's
        series (both paths)."""
        step = self.machine.step_
        if step is _TRACKING:
            self.tracking.add(t_rx, *e)
        elif (step is _APPROACH or step is _SETTLE) and t_rx >= self.machine.t_settle0_s:
            self.settling.add(t_rx, *e)
        elif step is _APPROACH:
            np.maximum(self.approach_max_abs_error_m, np.abs(e),
                       out=self.approach_max_abs_error_m)
        self.out.pos_error_m = e

    # ------------------------------------------------------------------ the end
    def end_kind(self, *, log_fault: str | None = None) -> End:
        end = self.machine.end or End.FAILSAFE
        if end is End.COMPLETED and log_fault:
            return End.LOG_INCOMPLETE
        return end

    def exit_code(self, *, log_fault: str | None = None) -> int:
        return exit_code(self.end_kind(log_fault=log_fault), self.machine.signum)

    def summary(self, *, loop: dict, extra: dict, log_fault: str | None = None) -> dict:
        """The flight summary (``fly --summary``; definitions in flight/summary.py)."""
        m = self.machine
        end = self.end_kind(log_fault=log_fault)
        fs = [{**f, "t_s": round(float(f["t_s"]), 3)} for f in m.failsafes]
        take = None
        if m.takeover is not None:
            take = {**m.takeover, "t_s": round(float(m.takeover["t_s"]), 3)}
        reason = m.end_reason
        if log_fault:   # any end: the summary's one line says the log lost data
            reason += f"; the flight log is incomplete ({log_fault})"
        doc_extra = {
            "end": reason,
            "end_kind": end.value,
            "exit_code": exit_code(end, m.signum),
            "takeover": take,
            "log_complete": not log_fault,
            "phases": [{"step": name, "t_s": round(float(tt), 3)} for tt, name in m.history],
            "tracking_duration_s": self.mission.duration_s,
            "handover": {"mode": self.mission.controller.handover,
                         "f_hat_pos_zup_m_s2": (None if m.handover_f is None else
                                                [round(v, 4) for v in m.handover_f]),
                         "approach_max_abs_error_m": self.approach_max_abs_error_m.tolist()},
            "hover_thrust_norm": self.hover_thrust_norm,
            "thr_mdl_fac": self.thr_mdl_fac,
        }
        doc_extra.update(extra)
        return build_summary(completed=end in (End.COMPLETED, End.LOG_INCOMPLETE),
                             tracking=self.tracking, settling=self.settling,
                             settle_t0_s=m.t_settle0_s, loop=loop, failsafes=fs,
                             extra=doc_extra)
