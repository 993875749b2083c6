"""A mission flown against the simulator's physics in process, faster than real time: for
tuning gains and for deterministic tests of the flying app's control path.

The same parts as ``uam-offboard fly --sim`` where they decide the control: the simulator's
:class:`~uam_offboard.sim.vehicle.SimVehicle` (PX4-like takeoff, hold and attitude loop,
wind, arm servo), the app's :class:`~uam_offboard.app.control_step.OffboardControl`
(frames, controller, thrust model, limits) and its :class:`HandoverEstimate`, the mission's
references, and the summary's error and convergence rules (``app/summary.py``). What it
leaves out: MAVLink and MAVSDK, the event loop's timing (ticks are exact), the safety
monitor and the flight log. Transport is modelled by two fixed delays: the telemetry
sample is ``telemetry_delay_s`` old when a tick reads it (the app predicts it forward by
that age, as in flight), and a setpoint takes effect ``setpoint_delay_s`` after the tick
that computed it. 10 ms of setpoint delay reproduces the errors of real ``fly --sim``
flights (docs/flying.md).

The sequence mirrors ``FlightRunner._sequence``: takeoff by the vehicle's own position
control to ``takeoff.altitude_m``, hold; pre-stream (the controller runs against a hold
reference at the position where takeoff ended, the hand-over estimate is gathered); at
engagement the vehicle follows the controller's attitude + thrust setpoints; approach to
the start point; settle; tracking phase; then the summary. ``takeoff.method: action`` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np

from uam_offboard.app.control_step import HandoverEstimate, OffboardControl, state_from_telemetry
from uam_offboard.app.runner import PRELOAD_BEFORE_S, PRESTREAM_S
from uam_offboard.app.summary import ErrorSeries, build_summary
from uam_offboard.control import Reference, UamController, VehicleState
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.frames import ned_to_zup, zup_to_ned
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.mission import Mission
from uam_offboard.model.params import UamParams
from uam_offboard.sim.commander import TAKEOFF_REACHED_M
from uam_offboard.sim.vehicle import PropulsionParams, SimVehicle, sim_vehicle_options

__all__ = ["OfflineOptions", "fly_offline"]


@dataclass(frozen=True)
class OfflineOptions:
    rate_hz: float | None = None          # control loop; None: the mission's
    setpoint_delay_s: float = 0.01        # tick -> setpoint in force [s]
    telemetry_delay_s: float = 0.002      # sample age when a tick reads it [s]
    seed: int | None = None               # None: the mission's sim.seed
    wind_gear: int | None = None          # None: the mission's sim.wind_gear
    physics_dt_s: float = 1e-3
    takeoff_timeout_s: float = 30.0
    attitude_lead_s: float | None = None  # None: the mission's controller.attitude_lead_s
    approach_from_velocity: bool = True
    prestream_follow: bool = True
    keep_trace: bool = False              # return per-tick arrays (t, e, f_hat, tilt, ...)


def _snapshot(v: SimVehicle, snap: TelemetrySnapshot, t_s: float, age_s: float) -> None:
    snap.t_s = t_s
    snap.pos_ned_m[:] = v.pos_ned_m
    snap.vel_ned_m_s[:] = v.vel_ned_m_s
    snap.q_ned[:] = v.q_ned
    snap.omega_frd_rad_s[:] = v.omega_frd_rad_s
    snap.arm_rad[:] = v.arm_rad
    snap.arm_rate_rad_s[:] = v.arm_rate_rad_s
    snap.age_posvel_s = snap.age_attitude_s = snap.age_rates_s = snap.age_arm_s = age_s
    snap.age_any_s = age_s
    snap.posvel_seq += 1
    snap.attitude_seq += 1
    snap.posvel_rx_s = t_s


def fly_offline(mission: Mission, params: UamParams | None = None,
                propulsion: PropulsionParams | None = None,
                options: OfflineOptions | None = None) -> dict:
    """Fly ``mission`` against :class:`SimVehicle` in process; returns the flight summary
    (the keys of ``fly --summary`` that do not concern MAVLink or the loop's timing), plus
    ``trace`` when ``options.keep_trace``."""
    o = options or OfflineOptions()
    params = params or UamParams.paper()
    propulsion = propulsion or PropulsionParams()
    m = mission
    if m.takeoff.method != "action":
        raise ValueError("fly_offline: takeoff.method 'action' only")
    s = m.sim
    rate = float(o.rate_hz or m.loop_rate_hz)
    dt_phys = float(o.physics_dt_s)
    n_tick = max(1, int(round(1.0 / (rate * dt_phys))))
    period = n_tick * dt_phys
    n_sp = int(round(o.setpoint_delay_s / dt_phys))
    n_tel = int(round(o.telemetry_delay_s / dt_phys))
    if not 0 <= n_tel < n_tick:
        raise ValueError("telemetry_delay_s: expected 0 .. one control period")
    v = SimVehicle(params, propulsion, dt_s=dt_phys,
                   seed=s.seed if o.seed is None else o.seed,
                   wind_gear=s.wind_gear if o.wind_gear is None else o.wind_gear,
                   disturbance=s.disturbance, turbulence=s.turbulence,
                   **sim_vehicle_options(s, constant_wind=o.wind_gear is not None))
    home = np.zeros(3)
    q0 = np.asarray(m.reference(0.0).arm_rad, dtype=float)
    v.reset(home, yaw_rad=-m.yaw_rad, arm_rad=q0)

    # ---- takeoff (the vehicle's own position control), as the sim's TAKEOFF mode
    target = home + zup_to_ned(np.array([0.0, 0.0, m.takeoff.altitude_m]))
    v.command_position(target, None, -m.yaw_rad)
    n_max = int(o.takeoff_timeout_s / dt_phys)
    k = 0
    while abs(v.pos_ned_m[2] - target[2]) >= TAKEOFF_REACHED_M:
        v.step(n_tick)
        k += n_tick
        if k > n_max:
            raise RuntimeError(f"fly_offline: no takeoff to {m.takeoff.altitude_m} m in "
                               f"{o.takeoff_timeout_s} s")

    # ---- the app's control path
    tm = ThrustModel(hover_thrust_norm=propulsion.hover_thrust_norm,
                     thr_mdl_fac=propulsion.thr_mdl_fac, mass_kg=params.total_mass_kg)
    sf = m.safety
    cfg = replace(m.controller.config, max_tilt_deg=sf.max_tilt_deg,
                  thrust_min_n=tm.thrust_n(sf.thrust_min_norm),
                  thrust_max_n=tm.thrust_n(sf.thrust_max_norm))
    ctl = OffboardControl(UamController(cfg, params, attitude_loop=False), tm,
                          thrust_min_norm=sf.thrust_min_norm, thrust_max_norm=sf.thrust_max_norm,
                          max_tilt_deg=sf.max_tilt_deg, attitude_lead_s=(
                              m.controller.attitude_lead_s if o.attitude_lead_s is None
                              else o.attitude_lead_s))
    snap = TelemetrySnapshot()
    state = VehicleState()
    t = v.t_s

    def pos_zup() -> np.ndarray:
        return ned_to_zup(v.pos_ned_m - home)

    p_hold = pos_zup()
    hold_ref = Reference(pos_m=p_hold, yaw_rad=m.yaw_rad, arm_rad=q0)
    handover = (HandoverEstimate(params.gravity_m_s2)
                if m.controller.handover == "estimate" else None)
    t_pre = t
    t_engage = t_pre + math.ceil(PRESTREAM_S / period) * period
    approach = None
    t_a = t_settle0 = t_track = math.nan
    tracking, settling = ErrorSeries(), ErrorSeries()
    pending: list[tuple[int, np.ndarray, float]] = []    # (physics step, q_ned, thrust)
    k_now = int(round(t / dt_phys))
    adapt = False
    offboard = False
    phase = "prestream"
    trace: dict[str, list] = {k_: [] for k_ in ("t_s", "phase", "e_m", "f_hat_m_s2",
                                                 "tilt_deg", "tilt_sp_deg")}
    tol = m.takeoff.reach_tolerance_m
    ctx = SimpleNamespace(phase=phase, follow=hold_ref, approach=None, t_a=math.nan,
                          t_track=math.nan)

    def ref_fn(tt: float) -> Reference:
        """The reference of the current phase at time ``tt`` (as the runner's _ref_fn)."""
        if ctx.phase == "prestream":
            return ctx.follow if o.prestream_follow else hold_ref
        if ctx.phase in ("approach", "settle"):
            return ctx.approach.reference(tt - ctx.t_a)
        return m.reference(tt - ctx.t_track)

    t_end_max = t_engage + m.takeoff.timeout_s + m.takeoff.settle_s + m.duration_s
    invalid = 0
    handover_f = None
    approach_max = np.zeros(3)
    while True:
        # sample (telemetry_delay_s before the tick), then the rest of the way to the tick
        v.step(n_tick - n_tel)
        _snapshot(v, snap, t + period - o.telemetry_delay_s, 0.0)
        v.step(n_tel)
        k_now += n_tick
        t = k_now * dt_phys
        snap.t_s = t
        snap.age_posvel_s = snap.age_attitude_s = snap.age_rates_s = snap.age_arm_s = \
            o.telemetry_delay_s
        # setpoints whose time has come (physics step granularity)
        while pending and pending[0][0] <= k_now:
            _, qsp, u = pending.pop(0)
            v.command_attitude(qsp, u)
        # ---- phase changes
        if phase == "prestream" and t >= t_engage - 1e-9:
            phase = "approach"
            offboard = True
            approach = m.approach(pos_zup(), ned_to_zup(v.vel_ned_m_s)
                                  if o.approach_from_velocity else None)
            t_a = t
            t_settle0 = t + approach.duration_s
            adapt = True
        elif phase == "approach" and t - t_a >= approach.duration_s and float(
                np.linalg.norm(pos_zup() - m.start_pos_m)) <= tol:
            phase = "settle"
            t_track = t + m.takeoff.settle_s
        elif phase == "settle" and t >= t_track - 1e-9:
            phase = "tracking"
        elif phase == "tracking" and t - t_track >= m.duration_s - 1e-9:
            break
        if t > t_end_max:
            break
        # ---- reference
        if phase == "prestream" and o.prestream_follow:
            state_from_telemetry(snap, home, state, q0, None)
            ctx.follow = Reference(pos_m=state.pos_m.copy(), vel_m_s=state.vel_m_s.copy(),
                                   yaw_rad=m.yaw_rad, arm_rad=q0)
        ctx.phase, ctx.approach, ctx.t_a, ctx.t_track = phase, approach, t_a, t_track
        ref = ref_fn(t)
        state_from_telemetry(snap, home, state, ref.arm_rad, ref.arm_rate_rad_s)
        if handover is not None:
            if t >= t_engage - PRELOAD_BEFORE_S - 1e-9:     # the runner's _preload
                f0 = handover.value()
                if f0 is not None:
                    ctl.controller.preload_disturbance(f0)
                    handover_f = [float(x) for x in f0]
                handover = None
            else:
                handover.add(t, state.vel_m_s, state.euler_rad)
        sp = ctl.step(t, state, ref, period, adapt=adapt, state_age_s=snap.state_age_s,
                      max_state_age_s=sf.stale_telemetry_s)
        if sp.valid and offboard:
            pending.append((k_now + n_sp, sp.q_ned.copy(), sp.thrust_norm))
            v.command_arm(ref.arm_rad)      # the app: DO_SET_ACTUATOR at up to 50 Hz
        elif not sp.valid:
            invalid += 1
        # ---- errors: the new sample against r at its receive time (summary.py)
        e = ref_fn(snap.posvel_rx_s).pos_m - ned_to_zup(snap.pos_ned_m - home)
        if phase == "tracking":
            tracking.add(snap.posvel_rx_s, *map(float, e))
        elif phase in ("approach", "settle") and snap.posvel_rx_s >= t_settle0:
            settling.add(snap.posvel_rx_s, *map(float, e))
        elif phase == "approach":
            np.maximum(approach_max, np.abs(e), out=approach_max)
        if o.keep_trace:
            qn = snap.q_ned
            tr = trace
            tr["t_s"].append(t - t_engage)
            tr["phase"].append(phase)
            tr["e_m"].append(e)
            tr["f_hat_m_s2"].append(ctl.output.f_hat_pos if ctl.output is not None
                                    else np.full(3, np.nan))
            tr["tilt_deg"].append(math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (
                qn[1] * qn[1] + qn[2] * qn[2]))))))
            tr["tilt_sp_deg"].append(sp.tilt_deg if sp.valid else math.nan)
    completed = phase == "tracking"
    doc = build_summary(completed=completed, tracking=tracking, settling=settling,
                        settle_t0_s=t_settle0, loop={"rate_hz": rate},
                        failsafes=[], extra={
                            "mission": m.name, "controller": m.controller.name,
                            "offline": {"setpoint_delay_s": o.setpoint_delay_s,
                                        "telemetry_delay_s": o.telemetry_delay_s,
                                        "physics_dt_s": dt_phys, "invalid_setpoints": invalid},
                            "handover": {"mode": m.controller.handover,
                                         "f_hat_pos_zup_m_s2": handover_f,
                                         "approach_max_abs_error_m": approach_max.tolist()},
                        })
    if o.keep_trace:
        doc["trace"] = {k_: np.array(val) if k_ != "phase" else val
                        for k_, val in trace.items()}
    return doc
