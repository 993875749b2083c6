"""What ``fly`` writes besides the setpoints: per tick the flight record, the truth record, the
vehicle's texts and the dashboard view (:class:`TickRecorder`); at the end the summary's
I/O figures (:func:`fly_summary`). Frames are converted with :mod:`uam_offboard.frames`
only; the record's columns are ``records.flightlog.FLIGHT_SCHEMA``."""

from __future__ import annotations

import asyncio
import gc
import logging
import math
import re
from pathlib import Path

import numpy as np
from numba import njit, types
from numba.core.errors import NumbaError

from uam_offboard import _numba_cache
from uam_offboard.control import UamController, VehicleState
from uam_offboard.control.layout import OUT_LAYOUT
from uam_offboard.errors import LinkError
from uam_offboard.flight.sequencer import Act, Step
from uam_offboard.flight.setpoint import state_from_telemetry
from uam_offboard.flight.vocabulary import Flag
from uam_offboard.frames import _SV, euler_zup_to_ned, frd_to_flu, ned_to_zup, zup_to_ned
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.records import FlightLog, FlightRecord, TruthRecord
from uam_offboard.records.flightlog import (
    ARMING_STATE_ARMED,
    ARMING_STATE_DISARMED,
    flight_setup_meta,
    nav_state_of,
)
from uam_offboard.rotations import euler_rates_matrix_Q, quat_to_euler_zyx

__all__ = ["TickRecorder", "fly_summary", "open_flight_log", "fill_record", "fill_control_terms", "fill_truth",
           "run_command", "command_failure", "log_and_note", "final_view", "init_view",
           "fill_record_fast", "update_view", "warm_up_kernels", "DASH_EVERY_S"]

_numba_cache.install()

log = logging.getLogger(__name__)

DASH_EVERY_S = 0.1          # dashboard view refresh (rendering: Dashboard.refresh_hz) [s]



_SL = FlightRecord.schema.slices
_IX = {k: sl.start for k, sl in _SL.items()}
_NAN3 = (math.nan, math.nan, math.nan)
# the scalar columns TickRecorder.record writes straight into the row (the record's
# properties cost ~0.5 us a set; six of them every tick)
_I_CTRL_VALID, _I_PHASE, _I_FLAGS = _IX["ctrl_valid"], _IX["phase"], _IX["flags"]
_I_NAV_STATE, _I_ARMING, _I_COMPUTE_MS = (_IX["nav_state"], _IX["arming_state"],
                                          _IX["compute_ms"])


def fill_record(rec, *, t_s: float, now_s: float, snap, tick, out, home_ned_m,
                overruns: int, euler_zup_rad=None) -> tuple:
    """Fill the preallocated FlightRecord of this tick (straight into its value row);
    returns the measured NED Euler angles. ``euler_zup_rad``: the flight's state of this
    tick, when it computed one from this snapshot (its angles are those of ``q_ned``,
    through frames.py); else they are computed here."""
    v, ix, sl = rec.values, _IX, _SL
    v[ix["t_s"]] = t_s
    v[ix["timestamp_us"]] = int(now_s * 1e6)
    v[sl["pos_ned_m"]] = snap.pos_ned_m
    v[sl["vel_ned_m_s"]] = snap.vel_ned_m_s
    v[sl["q_ned"]] = snap.q_ned
    if not snap.attitude_seq:
        eul_ned = _NAN3
    elif euler_zup_rad is not None:
        eul_ned = euler_zup_to_ned(float(euler_zup_rad[0]), float(euler_zup_rad[1]),
                                   float(euler_zup_rad[2]))
    else:
        eul_ned = quat_to_euler_zyx(snap.q_ned)
    v[sl["euler_ned_rad"]] = eul_ned
    v[sl["omega_frd_rad_s"]] = snap.omega_frd_rad_s
    v[sl["arm_rad"]] = snap.arm_rad
    v[sl["arm_rate_rad_s"]] = snap.arm_rate_rad_s
    v[ix["lateness_ms"]] = tick.lateness_s * 1e3
    v[ix["period_ms"]] = tick.period_s * 1e3
    age = snap.age_posvel_s
    v[ix["pos_age_ms"]] = age * 1e3 if math.isfinite(age) else math.nan
    v[ix["overruns"]] = overruns
    sp, ref = out.setpoint, out.ref
    if sp is not None and ref is not None:
        v[sl["ref_pos_ned_m"]] = zup_to_ned(ref.pos_m) + home_ned_m
        v[sl["ref_vel_ned_m_s"]] = zup_to_ned(ref.vel_m_s)
        v[sl["ref_acc_ned_m_s2"]] = zup_to_ned(ref.acc_m_s2)
        v[ix["ref_yaw_ned_rad"]] = euler_zup_to_ned(0.0, 0.0, ref.yaw_rad)[2]
        v[sl["ref_arm_rad"]] = ref.arm_rad
        v[sl["q_d_ned"]] = sp.q_ned
        v[sl["euler_d_ned_rad"]] = sp.euler_ned_rad
        v[ix["thrust_norm"]] = sp.thrust_norm if sp.valid else math.nan
        return eul_ned
    v[ix["thrust_norm"]] = math.nan
    return eul_ned


# the record's controller columns <- the controller's raw output vector (control/layout.py)
_CONTROL_TERMS = tuple((FlightRecord.schema.slices[key], OUT_LAYOUT.slice(name))
                       for key, name in (("thrust_n", "thrust_n"),
                                         ("tau_p_zup_n", "tau_p_nwu_n"),
                                         ("s_pos_zup_m_s", "s_pos_nwu_m_s"),
                                         ("s_att_zup_rad_s", "s_att_rad_s"),
                                         ("f_hat_pos_zup_m_s2", "f_hat_pos_nwu_m_s2"),
                                         ("f_hat_att_zup_rad_s2", "f_hat_att_rad_s2")))


def fill_control_terms(rec, control) -> None:
    """The controller's internals of this tick (z-up), when it ran: copied from its raw
    output vector (``control.controller.out``), no ControlOutput built."""
    o, v = control.controller.out, rec.values
    for dst, src in _CONTROL_TERMS:
        v[dst] = o[src]


# fill_record_fast: the record's array columns, in the kernel's argument order (their starts)
_FAST_GROUPS = ("pos_ned_m", "vel_ned_m_s", "q_ned", "euler_ned_rad", "omega_frd_rad_s",
                "arm_rad", "arm_rate_rad_s", "ref_pos_ned_m", "ref_vel_ned_m_s",
                "ref_acc_ned_m_s2", "ref_arm_rad", "q_d_ned", "euler_d_ned_rad")
_FAST_SCALARS = ("t_s", "timestamp_us", "lateness_ms", "period_ms", "pos_age_ms", "overruns",
                 "ref_yaw_ned_rad", "thrust_norm")
_FAST_COLS = np.array([_IX[k] for k in _FAST_GROUPS + _FAST_SCALARS], dtype=np.int64)
# the controller columns <- its output vector, element by element (dst, src)
_FAST_CTRL = np.array([(d, s) for dst, src in _CONTROL_TERMS
                       for d, s in zip(range(dst.start, dst.stop), range(src.start, src.stop),
                                       strict=True)], dtype=np.int64).reshape(-1, 2)


# an explicit signature: any other argument types are refused (TypeError), never compiled
# anew in flight (a compilation would stall the loop for seconds)
_F8 = types.float64
_FILL_ROW_SIG = types.void(_F8[::1], types.int64[::1], types.int64[:, ::1], *([_F8[:]] * 16),
                           *([_F8] * 8), types.boolean)


@njit(_FILL_ROW_SIG, cache=True, nogil=True)
def _fill_row(v, cols, ctrl, pos, vel, q, omega, arm, arm_rate, eul_zup, ref_pos, ref_vel,
              ref_acc, ref_arm, sp_q, sp_e, ctl_out, home, sv, t_s, ts_us, lateness_ms,
              period_ms, pos_age_ms, overruns, ref_yaw, thrust_norm, with_ctrl):
    """:func:`fill_record` + :func:`fill_control_terms` of a tick with a reference, a
    setpoint and the flight's state: the same IEEE operations (frames.py's S as products by
    +-1.0, euler_zup_to_ned's negations), one call."""
    for k in range(3):
        v[cols[0] + k] = pos[k]
        v[cols[1] + k] = vel[k]
    for k in range(4):
        v[cols[2] + k] = q[k]
    v[cols[3]] = eul_zup[0]                       # euler_zup_to_ned: (r, -p, -y)
    v[cols[3] + 1] = -eul_zup[1]
    v[cols[3] + 2] = -eul_zup[2]
    for k in range(3):
        v[cols[4] + k] = omega[k]
    for k in range(2):
        v[cols[5] + k] = arm[k]
        v[cols[6] + k] = arm_rate[k]
    # zup_to_ned(ref.pos_m) + home_ned_m etc.: products by frames' sign vector ``sv`` read
    # at run time (a constant -1.0 would be folded into a negation, which flips a NaN's sign
    # where numpy's product keeps it)
    for k in range(3):
        v[cols[7] + k] = ref_pos[k] * sv[k] + home[k]
        v[cols[8] + k] = ref_vel[k] * sv[k]
        v[cols[9] + k] = ref_acc[k] * sv[k]
    for k in range(2):
        v[cols[10] + k] = ref_arm[k]
    for k in range(4):
        v[cols[11] + k] = sp_q[k]
    for k in range(3):
        v[cols[12] + k] = sp_e[k]
    v[cols[13]] = t_s
    v[cols[14]] = ts_us
    v[cols[15]] = lateness_ms
    v[cols[16]] = period_ms
    v[cols[17]] = pos_age_ms
    v[cols[18]] = overruns
    v[cols[19]] = -ref_yaw                         # euler_zup_to_ned(0, 0, yaw)[2]
    v[cols[20]] = thrust_norm
    if with_ctrl:
        for i in range(ctrl.shape[0]):
            v[ctrl[i, 0]] = ctl_out[ctrl[i, 1]]


def fill_record_fast(rec, *, t_s: float, now_s: float, snap, tick, out, home_ned_m,
                     overruns: int, euler_zup_rad, ctl_out) -> bool:
    """:func:`fill_record` (and, with ``ctl_out``, :func:`fill_control_terms`) in one
    compiled call, for a tick with a reference, a setpoint, an attitude sample and the
    flight's state angles ``euler_zup_rad`` (a tracking tick): the same row, bit for bit
    (tests/unit/test_app_record_fast.py). False when the tick is not such a tick or numba
    refused the arguments' types: nothing was written, take :func:`fill_record`."""
    sp, ref = out.setpoint, out.ref
    if sp is None or ref is None or euler_zup_rad is None or not snap.attitude_seq:
        return False
    age = snap.age_posvel_s
    try:
        _fill_row(rec.values, _FAST_COLS, _FAST_CTRL, snap.pos_ned_m, snap.vel_ned_m_s,
                  snap.q_ned, snap.omega_frd_rad_s, snap.arm_rad, snap.arm_rate_rad_s,
                  euler_zup_rad, ref.pos_m, ref.vel_m_s, ref.acc_m_s2, ref.arm_rad, sp.q_ned,
                  sp.euler_ned_rad, ctl_out if ctl_out is not None else _NO_CTL, home_ned_m, _SV,
                  t_s, float(int(now_s * 1e6)), tick.lateness_s * 1e3, tick.period_s * 1e3,
                  age * 1e3 if math.isfinite(age) else math.nan, float(overruns),
                  float(ref.yaw_rad), sp.thrust_norm if sp.valid else math.nan,
                  ctl_out is not None)
    except (TypeError, NumbaError):     # an argument of another type (a test's list, ...)
        return False
    return True


_NO_CTL = np.zeros(1)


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
        i1 = stats.ticks % stats.capacity   # the last k ticks: one or two slices of the rings
        i0 = i1 - k
        if i0 >= 0:
            per, lat = stats.period_meas_s[i0:i1], stats.lateness_s[i0:i1]
        else:
            per = np.concatenate((stats.period_meas_s[i0:], stats.period_meas_s[:i1]))
            lat = np.concatenate((stats.lateness_s[i0:], stats.lateness_s[:i1]))
        mean = float(per.mean())
        v.rate_hz = 1.0 / mean if mean > 0 else math.nan
        v.p99_jitter_ms = _p99(lat) * 1e3
    v.overruns = stats.overruns


def _p99(x: np.ndarray) -> float:
    """``np.percentile(x, 99)`` (linear interpolation) by one ``np.partition``: the same
    number for a fraction of the cost of percentile's general machinery."""
    n = x.shape[0]
    pos = 0.99 * (n - 1)
    lo = int(pos)
    hi = min(lo + 1, n - 1)
    part = np.partition(x, (lo, hi))
    return float(part[lo] + (part[hi] - part[lo]) * (pos - lo))


class TickRecorder:
    """One tick's log record, truth record and dashboard view; the vehicle's texts."""

    def __init__(self, flight_log, dash, cache, mission, rate_hz: float, t0_s: float):
        self.flight_log, self.dash, self.cache = flight_log, dash, cache
        self.mission, self.rate_hz, self.t0_s = mission, rate_hz, t0_s
        self.rec, self.truth_rec = FlightRecord(), TruthRecord()
        self.status_seq = cache.status_seq
        self._last_truth_seq = 0
        self._dash_next = 0.0
        self.fault_seen = False     # FlightLog.fault, once said (polled every tick)
        self.fast = True            # fill_record_fast where it applies (False: Python only)

    def vehicle_texts(self, cache) -> tuple[str, ...]:
        """The STATUSTEXT lines since the last call: logged, warnings shown; returned."""
        texts = []
        for _, sev, text in cache.status_texts(self.status_seq):
            lvl = sev.lower() if sev.lower() in ("warning", "error", "critical", "notice",
                                                 "info") else "info"
            self.flight_log.event(f"vehicle: {text}", lvl)
            if lvl in ("warning", "error", "critical"):
                self.dash.note(f"vehicle: {text}", "warning")
            texts.append(text)
        self.status_seq = cache.status_seq
        return tuple(texts)

    def record(self, tick, now: float, snap, out, *, flight, ticker,
               watchdog_tripped: bool) -> None:
        rec, t = self.rec, now - self.t0_s
        flags = out.flags | (int(Flag.WATCHDOG) if watchdog_tripped else 0)
        eul_zup = flight.state.euler_rad if out.ref is not None else None
        ctl = (flight.control.controller.out if out.setpoint is not None
               and flight.control.output_ready else None)
        if self.fast and fill_record_fast(rec, t_s=t, now_s=now, snap=snap, tick=tick,
                                          out=out, home_ned_m=flight.home_ned_m,
                                          overruns=ticker.stats.overruns,
                                          euler_zup_rad=eul_zup, ctl_out=ctl):
            eul_ned = None                  # (in the row: read back for the view)
        else:
            eul_ned = fill_record(rec, t_s=t, now_s=now, snap=snap, tick=tick, out=out,
                                  home_ned_m=flight.home_ned_m,
                                  overruns=ticker.stats.overruns, euler_zup_rad=eul_zup)
            if ctl is not None:
                fill_control_terms(rec, flight.control)
        v = rec.values
        v[_I_CTRL_VALID] = 1 if out.valid else 0
        v[_I_PHASE] = int(flight.machine.phase)
        v[_I_FLAGS] = int(flags)
        v[_I_NAV_STATE] = nav_state_of(snap.flight_mode)     # PX4 vehicle_status codes
        v[_I_ARMING] = ARMING_STATE_ARMED if snap.armed else ARMING_STATE_DISARMED
        v[_I_COMPUTE_MS] = (ticker.clock() - now) * 1e3
        self.flight_log.record(rec)
        fault = self.flight_log.fault    # set by the log's disk thread the moment it happens
        if fault and not self.fault_seen:
            self.fault_seen = True
            self.dash.note(f"FLIGHT LOG FAULT: {fault}; the flight continues (the log is "
                           "incomplete)", "error")
            self.dash.view.log_fault = str(fault)
            log.error("flight log fault: %s", fault)
            self.flight_log.event(f"flight log fault: {fault}; the flight continues", "error")
        cache = self.cache
        if cache.truth_seq != self._last_truth_seq:
            self._last_truth_seq = cache.truth_seq
            tr = cache.truth()
            if tr is not None:
                fill_truth(self.truth_rec, tr, t_s=t, ts_us=rec.timestamp_us,
                           euler_zup_rad=flight.state.euler_rad)
                self.flight_log.truth(self.truth_rec)
        if now >= self._dash_next:
            self._dash_next = now + DASH_EVERY_S
            m = flight.machine
            if eul_ned is None:
                eul_ned = tuple(v[_SL["euler_ned_rad"]].tolist())
            update_view(self.dash.view, snap=snap, out=out, eul_ned=eul_ned,
                        home_ned_m=flight.home_ned_m, stats=ticker.stats, rate_hz=self.rate_hz,
                        phase_name=m.phase.name, mission=self.mission,
                        track_t_s=(t - m.t_track_s if m.step_ is Step.TRACKING else math.nan))
            self.dash.maybe_render(now)


def fly_summary(flight, mission, options, link, ticker, watchdog, flight_log,
                engage_tick: int | None, track_end_tick: int | None, *,
                preflight=None, internal_error: str | None = None) -> dict:
    """The summary of ``fly``: the flight's, with the loop, watchdog and link figures, the
    flight log's fault and I/O counters and the pre-flight's record (``preflight``: an
    :class:`~uam_offboard.app.preflight.PreflightReport` or None). ``internal_error`` (the
    app's own failure) turns an abnormal end (exit 1) into ``internal_error`` (exit 70)."""
    loop_stats = {"rate_hz": 0.0}
    if ticker is not None:
        st = ticker.stats
        k0 = engage_tick if engage_tick is not None else 0
        k1 = track_end_tick if track_end_tick is not None else st.ticks
        loop_stats = st.summary(k0, k1)
        loop_stats["window"] = ("offboard engaged .. end of tracking"
                                if engage_tick is not None else "whole flight")
        loop_stats["ticks_total"] = st.ticks
        loop_stats["overruns_total"] = st.overruns
    fault = flight_log.fault if flight_log is not None else None
    wd = watchdog
    extra = {
        "mission": mission.name, "mission_file": mission.source_file,
        "controller": mission.controller.name, "connect": options.connect,
        "watchdog": {"timeout_s": mission.safety.watchdog_timeout_s,
                     "tripped": bool(wd and wd.tripped),
                     "worst_gap_s": wd.worst_gap_s if wd else None},
        "link": {"setpoints_sent": link.setpoints_sent,
                 "setpoint_errors": link.setpoint_errors,
                 "arm_commands": link.actuator_sent,
                 "arm_commands_failed": link.actuator_failed,
                 "odometry": link.odometry_path or None},
        "flight_log": str(flight_log.stem) if flight_log is not None else None,
        "flight_log_fault": fault,
        "flight_log_io": flight_log.io_stats if flight_log is not None else None,
        "preflight": preflight.record() if preflight is not None else None,
    }
    if options.sim_wind_gear is not None:
        extra["sim_wind_gear"] = options.sim_wind_gear
    doc = flight.summary(loop=loop_stats, extra=extra, log_fault=fault)
    if internal_error is not None and doc["exit_code"] == 1:
        doc["exit_code"], doc["end_kind"] = 70, "internal_error"
    return doc


def warm_up_kernels(mission, params) -> None:
    """Compile (or load from numba's cache) every kernel the tick calls before the loop
    runs: the law, the lead, the attitude's angles (a first call mid-flight would stall the
    loop for the cache load). Then collect and freeze the ~120k import-time
    objects: the cyclic GC's full passes no longer walk them (a 50-100 ms pause inside the
    loop otherwise)."""
    ctl = UamController(mission.controller.config, params, attitude_loop=False)
    ctl.step(0.0, VehicleState(pos_m=mission.start_pos_m.copy()), mission.reference(0.0), 0.01,
             adapt=False)
    ctl.led_attitude(0.1, mission.safety.max_tilt_deg)
    snap = TelemetrySnapshot()
    snap.q_ned[:] = (1.0, 0.0, 0.0, 0.0)
    state_from_telemetry(snap, snap.pos_ned_m, VehicleState())
    gc.collect()
    gc.freeze()


def open_flight_log(mission, options, rate_hz: float, t0_s: float, meta: dict, *,
                    params: dict | None = None) -> FlightLog:
    """The flight log in ``options.log_dir`` (created), with what replay needs in its meta
    (the rest, the controller config flown, comes with ``FlightLog.add_meta`` once the
    setpoint path is built) and ``params`` (the vehicle parameters read) as its parameters."""
    d = Path(options.log_dir)
    d.mkdir(parents=True, exist_ok=True)
    c = mission.controller
    doc = {"mission": mission.name, "mission_file": mission.source_file,
           "controller": c.name, "gains": dict(c.gains), "handover": c.handover,
           "attitude_lead_s": c.attitude_lead_s, "connect": options.connect,
           "loop_rate_hz": rate_hz, **meta}
    return FlightLog.open(d, meta=doc, params={"UAM_RATE_HZ": rate_hz, **(params or {})},
                          start_time_us=int(t0_s * 1e6))


def log_flight_setup(flight_log, flight, mission, params, preflight) -> None:
    """After the pre-flight: the set-up that replay needs from the log alone
    (records/reader.py), home and the thrust model as events."""
    if flight.control is None:
        return
    flight_log.add_meta(flight_setup_meta(flight.control.controller.config, params,
                                          mission.safety, preflight))
    tm = flight.control.thrust_model
    flight_log.event(f"home (local NED) {flight.home_ned_m.round(3).tolist()} m")
    flight_log.event(f"thrust model: hover {tm.hover_thrust_norm:.3f}, THR_MDL_FAC "
                     f"{tm.thr_mdl_fac:.2f}, mass {params.total_mass_kg:.2f} kg -> full thrust "
                     f"{tm.max_thrust_n:.1f} N")


def close_flight_log(flight_log, flight, dash, recorder) -> None:
    """The flight's last event, then close; a write fault is reported (exit 6), not raised -
    on the dashboard too when it came at the close (the recorder saw none in flight)."""
    if not flight.machine.done:   # else the sequencer's own "end:" is logged
        flight_log.event(f"end: {flight.machine.end_reason}", "notice")
    flight_log.close(raise_error=False)
    fault = flight_log.fault
    if fault and not (recorder is not None and recorder.fault_seen):
        dash.note(f"FLIGHT LOG FAULT: {fault} (the log is incomplete)", "error")
        dash.view.log_fault = str(fault)
        log.error("flight log fault at close: %s", fault)


_DASH_LEVEL = {"critical": "error", "warning": "warning"}


def log_and_note(flight_log, dash, texts, level: str) -> None:
    """Each of ``texts`` as a flight-log event of ``level`` (when there is a log) and a
    dashboard line."""
    for text in texts:
        if flight_log is not None:
            flight_log.event(text, level)
        dash.note(text, _DASH_LEVEL.get(level, "info"))


def drain_events(events, flight_log, dash) -> None:
    """The sequencer's events (a deque of (level, text)) to the log, the dashboard and, for
    warnings and worse, the Python log."""
    while events:
        level, text = events.popleft()
        log_and_note(flight_log, dash, (text,), level)
        if level in ("critical", "warning"):
            log.warning("%s", text)


async def run_command(link, a, timeout_s: float | None) -> tuple[bool, str, str]:
    """Perform the sequencer's command action ``a`` over ``link`` (within ``timeout_s``
    wall seconds when not None: the flight is ending abnormally): (ok, message, result
    name) for ``FlightMachine.command_done``."""
    calls = {Act.ARM: link.arm, Act.HOLD: link.hold, Act.LAND: link.land,
             Act.DISARM: link.disarm,
             Act.REQUEST_OFFBOARD: lambda: link.start_offboard(retries=0)}
    aw = link.takeoff(a.value) if a.kind is Act.TAKEOFF else calls[a.kind]()
    try:
        await (aw if timeout_s is None else asyncio.wait_for(aw, timeout_s))
    except (LinkError, TimeoutError) as exc:
        return (False, *command_failure(exc, a.kind.value))
    return True, "", ""


def command_failure(exc: BaseException, kind: str) -> tuple[str, str]:
    """A failed vehicle command's message and its result name (MAVSDK's ``(DENIED)`` etc.,
    ``TIMEOUT`` for no answer, else "") for the sequencer's retry rules."""
    msg = str(exc) or f"{kind}: no answer"
    found = re.search(r"\(([A-Z_]+)\)", msg)
    name = found.group(1) if found else ("TIMEOUT" if isinstance(exc, TimeoutError) else "")
    return msg, name


def final_view(v, snap) -> None:
    """The dashboard view's vehicle fields at the end (the last snapshot)."""
    v.mode, v.armed, v.landed_state = snap.flight_mode, snap.armed, snap.landed_state


def init_view(v, mission, options, rate_hz: float) -> None:
    """The dashboard view's fixed fields."""
    v.mission, v.controller = mission.name, mission.controller.name
    v.connection, v.target_rate_hz = options.connect, rate_hz
    v.mission_duration_s, v.wind_gear = mission.duration_s, options.sim_wind_gear
