"""The offline driver: the same flight as ``fly --sim``, against the simulator's vehicle in
process, faster than real time - for tuning gains, campaigns and deterministic tests.

It drives :class:`uam_offboard.flight.Flight` (the phase machine, the setpoint path, the
errors and the safety rules: the very code ``fly`` runs) against the simulator's
:class:`~uam_offboard.sim.vehicle.SimVehicle` and its PX4 look-alike
:class:`~uam_offboard.sim.commander.Commander`, handing the commander the same MAVLink
commands and SET_ATTITUDE_TARGET messages MAVSDK would send (arm, takeoff, OFFBOARD, Hold,
Land, disarm, DO_SET_ACTUATOR). What it leaves out: the sockets, MAVSDK and the event loop's
timing (ticks are exact). Transport is two fixed delays: the telemetry sample is
``telemetry_delay_s`` old when a tick reads it (the flight predicts it forward by that age),
and a setpoint takes effect ``setpoint_delay_s`` after the tick that computed it (at tick
granularity). 10 ms of setpoint delay reproduces the errors of real ``fly --sim`` flights
(docs/flying.md).

An imperfect link (``setpoint_jitter_s``, ``setpoint_loss_frac``, ``telemetry_jitter_s``,
``telemetry_loss_frac``; all 0 by default, and then no random number is drawn): each
setpoint is lost with probability ``setpoint_loss_frac`` or else takes effect |N(0,
``setpoint_jitter_s``)| later than ``setpoint_delay_s`` (first in, first out: a setpoint
never overtakes an earlier one, as on one serial or UDP link without reordering). Each
tick's telemetry sample (position, velocity, attitude, rates, joints) is lost with
probability ``telemetry_loss_frac`` or else is |N(0, ``telemetry_jitter_s``)| older than
``telemetry_delay_s``; a sample that would be a control period old or more has been
overtaken by the next one and counts as lost. A tick without a fresh sample reads the last
one, with its true age (the flight predicts it forward by that age, and its staleness rules
see it). Heartbeat, mode and landed state are not subject to it. Draws come from their own
stream seeded by (``seed``, "LINK"): the vehicle's wind and sensor noise are the same with
and without a lossy link.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from uam_offboard.flight import Act, Flight, SequencerOptions, Step
from uam_offboard.flight.vocabulary import landed_state_name, px4_mode_name
from uam_offboard.link.telemetry import TelemetrySnapshot
from uam_offboard.link.vehicle import arm_rad_to_actuator
from uam_offboard.mission import Mission
from uam_offboard.model.params import UamParams
from uam_offboard.sim.commander import Commander
from uam_offboard.sim.vehicle import (
    R_ARM,
    R_ARM_RATE,
    R_LANDED,
    R_OM,
    R_POS,
    R_Q,
    R_VEL,
    READOUT_LEN,
    PropulsionParams,
    SimVehicle,
    sim_vehicle_options,
)

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["OfflineOptions", "fly_offline"]

_GCS_SYS, _GCS_COMP = 245, 190   # the ids MAVSDK uses as a ground station


@dataclass(frozen=True)
class OfflineOptions:
    rate_hz: float | None = None          # control loop; None: the mission's
    setpoint_delay_s: float = 0.01        # tick -> setpoint in force [s]
    telemetry_delay_s: float = 0.002      # sample age when a tick reads it [s]
    seed: int | None = None               # None: the mission's sim.seed
    wind_gear: int | None = None          # None: the mission's sim.wind_gear
    physics_dt_s: float = 1e-3
    takeoff_timeout_s: float = 30.0       # (kept for callers; the mission's timeout rules)
    attitude_lead_s: float | None = None  # None: the mission's controller.attitude_lead_s
    approach_from_velocity: bool = True
    prestream_follow: bool = True
    keep_trace: bool = False              # return per-tick arrays (t, e, f_hat, tilt, ...)
    land: bool = True                     # False: stop at the end of tracking (faster)
    max_time_s: float | None = None       # stop the flight after this much sim time [s]
    setpoint_jitter_s: float = 0.0        # std of the extra setpoint latency |N(0, s)| [s]
    setpoint_loss_frac: float = 0.0       # probability that a setpoint is lost
    telemetry_jitter_s: float = 0.0       # std of the extra telemetry sample age [s]
    telemetry_loss_frac: float = 0.0      # probability that a tick's sample is lost
    # False: the telemetry carries no joint angles (a vehicle without joint encoders): the
    # flight's state falls back to the commanded joint trajectory (flight/setpoint.py)
    arm_telemetry: bool = True
    # builds the simulated vehicle (the truth) from (params, propulsion, **SimVehicle
    # keywords); None: SimVehicle itself. Campaigns pass one to fly a vehicle that differs
    # from the model the controller is given (model error, motor lag, servo, PX4 gains)
    vehicle_factory: Callable[..., SimVehicle] | None = None
    # True: hand the commander each setpoint as a pymavlink SET_ATTITUDE_TARGET (as over
    # MAVLink) instead of its fields; the same rules either way (tests compare the two)
    setpoint_messages: bool = False


class _InProcessVehicle:
    """SimVehicle + Commander, spoken to as MAVSDK would (commands, setpoints, telemetry)."""

    def __init__(self, vehicle: SimVehicle, commander: Commander, *,
                 as_message: bool = False):
        self.v, self.cmd = vehicle, commander
        self.as_message = as_message
        self.texts: list[str] = []
        self._readout = np.zeros(READOUT_LEN)
        self._mode_seen, self._mode_name = None, "UNKNOWN"
        self._bound: tuple | None = None       # (snapshot, read-out buffer) of bind()

    def _take(self, outs) -> int | None:
        """Collect the STATUSTEXTs of ``outs``; return the COMMAND_ACK result if any."""
        result = None
        for o in outs:
            msg = o.msg
            if isinstance(msg, int):
                continue
            typ = msg.get_type()
            if typ == "STATUSTEXT":
                t = msg.text
                self.texts.append(t.decode("ascii", "replace").rstrip("\x00")
                                  if isinstance(t, bytes) else str(t).rstrip("\x00"))
            elif typ == "COMMAND_ACK" and result is None:
                result = int(msg.result)
        return result

    def command(self, kind: Act, value, t_s: float) -> tuple[bool, str, str]:
        nan = math.nan
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if kind is Act.ARM:
            c, p = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0)
        elif kind is Act.DISARM:
            c, p = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0, 0, 0, 0, 0, 0)
        elif kind is Act.TAKEOFF:
            self.cmd.params.set("MIS_TAKEOFF_ALT", float(value))
            c, p = mavlink.MAV_CMD_NAV_TAKEOFF, (nan, 0, 0, nan, nan, nan, nan)
        elif kind is Act.REQUEST_OFFBOARD:
            c, p = mavlink.MAV_CMD_DO_SET_MODE, (base, 6, 0, 0, 0, 0, 0)
        elif kind is Act.HOLD:
            c, p = mavlink.MAV_CMD_DO_SET_MODE, (base, 4, 3, 0, 0, 0, 0)
        elif kind is Act.LAND:
            c, p = mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, nan)
        else:
            raise ValueError(kind)
        res = self._take(self.cmd.handle_command(c, p, t_s, _GCS_SYS, _GCS_COMP))
        if res == mavlink.MAV_RESULT_ACCEPTED:
            return True, "", ""
        name = {mavlink.MAV_RESULT_DENIED: "DENIED",
                mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED"}.get(
                    res, "UNSUPPORTED")
        return False, f"{kind.value}: the vehicle refused ({name})", name

    def setpoint(self, q_ned, thrust_norm: float, t_s: float) -> None:
        """The SET_ATTITUDE_TARGET MAVSDK's ``set_attitude`` sends (type_mask 7: body rates
        ignored), handed to the commander as its fields; with ``as_message`` as the
        pymavlink message itself (the same rules: ``sim/setpoints.attitude_target``).
        ``q_ned``: four floats (a list; any sequence of four numbers is taken)."""
        q = q_ned if type(q_ned) is list else [float(x) for x in q_ned]
        if self.as_message:
            msg = mavlink.MAVLink_set_attitude_target_message(
                int(t_s * 1e3) & 0xFFFFFFFF, 1, 1, 7, q, 0.0, 0.0, 0.0, float(thrust_norm))
            self._take(self.cmd.handle_message(msg, t_s))
        else:
            outs = self.cmd.handle_attitude_target(7, q, 0.0, 0.0, 0.0, float(thrust_norm),
                                                   t_s)
            if outs:
                self._take(outs)

    def arm_joints(self, q_rad, t_s: float) -> None:
        p = (arm_rad_to_actuator(float(q_rad[0])), arm_rad_to_actuator(float(q_rad[1])),
             math.nan, math.nan, math.nan, math.nan, 0.0)
        self._take(self.cmd.handle_command(mavlink.MAV_CMD_DO_SET_ACTUATOR, p, t_s, _GCS_SYS,
                                           _GCS_COMP))

    def status(self, snap: TelemetrySnapshot) -> None:
        """The vehicle's status in the snapshot (heartbeat, landed state), without a new
        position/attitude sample (a lost telemetry sample)."""
        v, c = self.v, self.cmd
        snap.armed = bool(c.armed)
        snap.flight_mode = px4_mode_name(c.mode.custom_mode)
        snap.landed_state = landed_state_name(c.landed_state)
        snap.in_air = not bool(v.landed)
        snap.connected = True

    def bind(self, snap: TelemetrySnapshot, readout: np.ndarray) -> None:
        """Make ``snap``'s position ... arm-rate arrays views of ``readout`` (layout
        ``R_*``), the buffer ``SimVehicle.step(..., sample=readout)`` writes: a sample is
        then in the snapshot as the physics call returns, and :meth:`snapshot` of that
        buffer sets only the scalars. A lost sample (no ``sample=``) leaves the buffer, and
        so the snapshot, as it was."""
        snap.pos_ned_m = readout[R_POS:R_POS + 3]
        snap.vel_ned_m_s = readout[R_VEL:R_VEL + 3]
        snap.q_ned = readout[R_Q:R_Q + 4]
        snap.omega_frd_rad_s = readout[R_OM:R_OM + 3]
        snap.arm_rad = readout[R_ARM:R_ARM + 2]
        snap.arm_rate_rad_s = readout[R_ARM_RATE:R_ARM_RATE + 2]
        self._bound = (snap, readout)

    def snapshot(self, snap: TelemetrySnapshot, t_sample_s: float,
                 readout: np.ndarray | None = None) -> None:
        """What the link's telemetry would hold: the simulator's read-outs (its estimate in
        NED/FRD, the arm joints, the land detector) taken by ``SimVehicle.step(...,
        sample=readout)`` at ``t_sample_s`` (None: read them now), with the commander's
        arming and mode."""
        v, c = self.v, self.cmd
        r = self._readout
        if readout is None:
            v.step(0, sample_after=0, sample=r)
        else:
            r = readout
        b = self._bound
        if b is None or b[0] is not snap or b[1] is not r:     # not bind()'s views of r
            snap.pos_ned_m[:] = r[R_POS:R_POS + 3]
            snap.vel_ned_m_s[:] = r[R_VEL:R_VEL + 3]
            snap.q_ned[:] = r[R_Q:R_Q + 4]
            snap.omega_frd_rad_s[:] = r[R_OM:R_OM + 3]
            snap.arm_rad[:] = r[R_ARM:R_ARM + 2]
            snap.arm_rate_rad_s[:] = r[R_ARM_RATE:R_ARM_RATE + 2]
        snap.posvel_seq += 1
        snap.attitude_seq += 1
        snap.posvel_rx_s = t_sample_s
        landed = r.item(R_LANDED) != 0.0    # a Python bool (no numpy scalar and its compare)
        snap.armed = bool(c.armed)
        mode = c.mode
        if mode is not self._mode_seen:      # a pure function of the (frozen) mode
            self._mode_seen, self._mode_name = mode, px4_mode_name(mode.custom_mode)
        snap.flight_mode = self._mode_name
        snap.landed_state = _LANDED_NAMES[c.landed_state_of(landed)]
        snap.in_air = not landed
        snap.connected = True


#: MAV_LANDED_STATE (a uint8) -> MAVSDK's name: flight/vocabulary.landed_state_name
_LANDED_NAMES = {k: landed_state_name(k) for k in range(256)}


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
    s = m.sim
    rate = float(o.rate_hz or m.loop_rate_hz)
    dt_phys = float(o.physics_dt_s)
    n_tick = max(1, int(round(1.0 / (rate * dt_phys))))
    period = n_tick * dt_phys
    n_sp = int(round(o.setpoint_delay_s / dt_phys))
    n_tel = int(round(o.telemetry_delay_s / dt_phys))
    if not 0 <= n_tel < n_tick:
        raise ValueError("telemetry_delay_s: expected 0 .. one control period")
    sp_jit, sp_loss = float(o.setpoint_jitter_s), float(o.setpoint_loss_frac)
    tel_jit, tel_loss = float(o.telemetry_jitter_s), float(o.telemetry_loss_frac)
    for name, val, hi in (("setpoint_jitter_s", sp_jit, math.inf),
                          ("telemetry_jitter_s", tel_jit, math.inf),
                          ("setpoint_loss_frac", sp_loss, 1.0),
                          ("telemetry_loss_frac", tel_loss, 1.0)):
        if not 0.0 <= val <= hi:
            raise ValueError(f"{name}: expected 0 .. {hi:g}, got {val!r}")
    seed = s.seed if o.seed is None else o.seed
    lossy = bool(sp_jit or sp_loss or tel_jit or tel_loss)
    link_rng = np.random.default_rng([int(seed), 0x4C494E4B]) if lossy else None  # "LINK"
    make_vehicle = o.vehicle_factory or SimVehicle
    v = make_vehicle(params, propulsion, dt_s=dt_phys,
                     seed=seed,
                     wind_gear=s.wind_gear if o.wind_gear is None else o.wind_gear,
                     disturbance=s.disturbance, turbulence=s.turbulence,
                     **sim_vehicle_options(s, constant_wind=o.wind_gear is not None))
    home = np.zeros(3)
    q0 = np.asarray(m.reference(0.0).arm_rad, dtype=float)
    v.reset(home, yaw_rad=-m.yaw_rad, arm_rad=q0)
    cmd = Commander(v, hover_thrust_norm=propulsion.hover_thrust_norm,
                    thr_mdl_fac=propulsion.thr_mdl_fac)
    sim = _InProcessVehicle(v, cmd, as_message=o.setpoint_messages)
    flight = Flight(m, params, period_s=period, t0_s=0.0, attitude_lead_s=o.attitude_lead_s,
                    options=SequencerOptions(prestream_follow=o.prestream_follow,
                                             approach_from_velocity=o.approach_from_velocity))
    mach = flight.machine
    snap = TelemetrySnapshot()
    readout = np.zeros(READOUT_LEN)
    sim.bind(snap, readout)          # the telemetry arrays are views of the sample buffer
    k_now = int(round(v.t_s / dt_phys))
    t = k_now * dt_phys
    v.step(0, sample_after=0, sample=readout)
    sim.snapshot(snap, t, readout)
    snap.t_s = t
    snap.age_posvel_s = snap.age_attitude_s = snap.age_rates_s = snap.age_arm_s = 0.0
    snap.age_any_s = 0.0
    actions = flight.preflight_done(t, snap, hover_thrust_norm=cmd.params["MPC_THR_HOVER"],
                                    thr_mdl_fac=cmd.params["THR_MDL_FAC"])
    pending: deque[tuple[int, list[float], float]] = deque()  # (physics step, q_ned, thrust)
    k_last_sp = 0            # delivery step of the newest pending setpoint (FIFO)
    sp_lost = tel_lost = sp_sent = 0
    streaming = False
    results: list[tuple[int, bool, str, str]] = []
    invalid = 0
    trace: dict[str, list] = {k_: [] for k_ in ("t_s", "phase", "e_m", "f_hat_m_s2",
                                                 "tilt_deg", "tilt_sp_deg")}
    tr_phase = {Step.PRESTREAM: "prestream", Step.ENGAGING: "prestream",
                Step.APPROACH: "approach", Step.SETTLE: "settle", Step.TRACKING: "tracking"}
    t_max = o.max_time_s if o.max_time_s is not None else (
        m.takeoff.timeout_s + m.takeoff.settle_s + m.duration_s + 120.0)

    def perform(acts) -> bool:
        nonlocal streaming
        for a in acts:
            if a.kind is Act.START_STREAM:
                streaming = True
            elif a.kind in (Act.STOP_STREAM, Act.YIELD_TO_PILOT):
                streaming = False
                pending.clear()
            elif a.kind is Act.FINISH:
                return True
            elif a.kind in (Act.ARM, Act.TAKEOFF, Act.REQUEST_OFFBOARD, Act.HOLD, Act.LAND,
                            Act.DISARM):
                ok, msg, name = sim.command(a.kind, a.value, t)
                results.append((a.token, ok, msg, name))
        return False

    # the loop's own names, bound once (one tick is a few microseconds of Python)
    v_step, snapshot, status = v.step, sim.snapshot, sim.status
    tick, cmd_update, send_setpoint = flight.tick, cmd.update, sim.setpoint
    popleft, push = pending.popleft, pending.append
    tel_delay = o.telemetry_delay_s
    arm_telemetry, keep_trace, land = o.arm_telemetry, o.keep_trace, o.land
    n_sample = n_tick - n_tel
    inf = math.inf
    done = perform(actions)
    while not done:
        if results:
            for token, ok, msg, name in results:
                mach.command_done(token, ok, msg, result_name=name)
            results.clear()
        if not lossy:
            # to the tick, sampling the telemetry telemetry_delay_s before it on the way
            v_step(n_tick, sample_after=n_sample, sample=readout)
            snapshot(snap, t + period - tel_delay, readout)
            k_now += n_tick
            t = k_now * dt_phys
            snap.t_s = t
            snap.age_posvel_s = snap.age_attitude_s = snap.age_rates_s = snap.age_arm_s = \
                tel_delay
            if not arm_telemetry:
                snap.age_arm_s = inf
        else:
            n_age = n_tel
            if tel_jit:
                n_age += int(round(abs(float(link_rng.normal(0.0, tel_jit))) / dt_phys))
            lost = bool(tel_loss) and float(link_rng.random()) < tel_loss
            if lost or n_age >= n_tick:      # lost, or overtaken by the next sample
                v_step(n_tick)
                status(snap)
                tel_lost += 1
            else:
                v_step(n_tick, sample_after=n_tick - n_age, sample=readout)
                snapshot(snap, (k_now + n_tick - n_age) * dt_phys, readout)
            k_now += n_tick
            t = k_now * dt_phys
            snap.t_s = t
            snap.age_posvel_s = snap.age_attitude_s = snap.age_rates_s = snap.age_arm_s = \
                t - snap.posvel_rx_s
            if not arm_telemetry:
                snap.age_arm_s = inf
        snap.age_any_s = tel_delay
        while pending and pending[0][0] <= k_now:   # setpoints whose time has come
            _, qsp, u = popleft()
            send_setpoint(qsp, u, t)
        outs = cmd_update(t)
        if outs:
            sim._take(outs)
        if sim.texts:
            texts, sim.texts = tuple(sim.texts), []
        else:
            texts = ()
        out = tick(t, snap, texts)
        if out.actions:
            done = perform(out.actions)
        sp = out.setpoint
        if out.send and streaming:
            sp_sent += 1
            if not lossy:
                push((k_now + n_sp, sp.q_ned.tolist(), float(sp.thrust_norm)))
            elif sp_loss and float(link_rng.random()) < sp_loss:
                sp_lost += 1
            else:
                k_del = k_now + n_sp
                if sp_jit:
                    k_del += int(round(abs(float(link_rng.normal(0.0, sp_jit))) / dt_phys))
                k_last_sp = max(k_del, k_last_sp)
                push((k_last_sp, sp.q_ned.tolist(), float(sp.thrust_norm)))
        if sp is not None and not sp.valid and mach.engaged:
            invalid += 1
        if out.arm_rad is not None and streaming:
            sim.arm_joints(out.arm_rad, t)
            flight.arm_limiter.sent(t, out.arm_rad)
        if keep_trace and mach.step_ in tr_phase and sp is not None:
            qn = snap.q_ned
            e = (np.array(out.pos_error_m) if out.pos_error_m is not None
                 else out.ref.pos_m - flight.obs.pos_m if out.ref is not None
                 else np.full(3, np.nan))
            trace["t_s"].append(t - mach.t_engage_s)     # NaN before the engagement
            trace["phase"].append(tr_phase[mach.step_])
            trace["e_m"].append(e)
            ctl = flight.control
            trace["f_hat_m_s2"].append(ctl.output.f_hat_pos if ctl.output is not None
                                       else np.full(3, np.nan))
            trace["tilt_deg"].append(math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (
                qn[1] * qn[1] + qn[2] * qn[2]))))))
            trace["tilt_sp_deg"].append(sp.tilt_deg if sp.valid else math.nan)
        if not land and mach.tracking_done:
            break
        if t > t_max and not done:
            mach.abort(t, "timeout", f"offline flight longer than {t_max:g} s")
            break
    doc = flight.summary(loop={"rate_hz": rate}, extra={
        "mission": m.name, "controller": m.controller.name,
        "offline": {"setpoint_delay_s": o.setpoint_delay_s,
                    "telemetry_delay_s": o.telemetry_delay_s,
                    "physics_dt_s": dt_phys, "invalid_setpoints": invalid,
                    "setpoints_sent": sp_sent, "setpoints_lost": sp_lost,
                    "telemetry_samples_lost": tel_lost},
    })
    if not o.land and mach.tracking_done:
        doc["completed"] = not mach.failsafes
    if o.keep_trace:
        doc["trace"] = {k_: np.array(val) if k_ != "phase" else val
                        for k_, val in trace.items()}
    return doc
