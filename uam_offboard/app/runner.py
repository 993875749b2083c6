"""The flight: sequencer, fixed-rate control loop, safety, watchdog, log and summary.

:class:`FlightRunner` ``.run()`` flies one mission and returns the summary (a dict, the JSON of
``--summary``). Two asyncio tasks share the state of this object:

- the **sequencer** (the caller of :meth:`FlightRunner.run`): connect, health, parameters,
  arm, takeoff, pre-stream, offboard (with retries), approach + settle, tracking, land,
  disarm; any abort (Ctrl-C, a safety trip, the watchdog, a lost link, an error) switches it
  to the abnormal end: hold, then land, then disarm;
- the **control loop**: one tick per deadline (``Ticker``): snapshot the telemetry cache,
  convert frames (``control_step``), run the controller, send attitude + thrust, command
  the arm joints (rate-limited), check safety, kick the watchdog, log one record, refresh
  the dashboard.

The sequencer only changes *what* the loop does (``_ref_fn``: the reference, ``_sending``,
``_adapt``); the loop never awaits anything but its next deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import signal
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from uam_offboard.app.control_step import HandoverEstimate, OffboardControl, state_from_telemetry
from uam_offboard.app.dashboard import Dashboard
from uam_offboard.app.preflight import (
    EXIT_LOG_INCOMPLETE,
    PreflightPolicy,
    PreflightRefused,
    run_preflight,
)
from uam_offboard.app.safety import SafetyMonitor, SafetyTrip
from uam_offboard.app.summary import ErrorSeries, build_summary
from uam_offboard.app.ticker import Ticker
from uam_offboard.app.watchdog import LoopWatchdog
from uam_offboard.control import Reference, UamController, VehicleState
from uam_offboard.control.thrust import ThrustModel
from uam_offboard.errors import LinkError, UamError
from uam_offboard.frames import frd_to_flu, ned_to_zup, zup_to_ned
from uam_offboard.link import DEFAULT_URL, VehicleLink
from uam_offboard.records import Flag, FlightLog, FlightRecord, Phase, TruthRecord
from uam_offboard.records.flightlog import flight_setup_meta, nav_state_of
from uam_offboard.rotations import euler_rates_matrix_Q, quat_to_euler_zyx

__all__ = ["FlyOptions", "FlightRunner", "TickHook"]

log = logging.getLogger(__name__)

SPIN_S = 3e-4               # at >= 200 Hz, the last 0.3 ms before a tick on the loop thread [s]
PRELOAD_BEFORE_S = 0.4      # the compensator is preloaded this long before asking OFFBOARD [s]
EVENT_PRELOAD = "hand-over: preload f_hat_pos_zup_m_s2"
PRESTREAM_S = 1.3            # setpoints before asking for OFFBOARD (PX4 v1.16: > 1 s) [s]
HOLD_BEFORE_LAND_S = 1.0     # abnormal end: hold this long, then land [s]
ARM_CMD_HZ = 25.0            # arm joint commands at most this often [Hz]
ARM_KEEPALIVE_S = 1.0        # ... and at least this often while flying [s]
ARM_CMD_EPS_RAD = 1e-3       # ... or when the commanded joint moved more than this [rad]
TAKEOFF_ALT_TOL_M = 0.3      # PX4 takeoff counts as done within this of the altitude [m]
LANDED_TIMEOUT_S = 60.0      # landing must end on the ground within this (+ height / 0.5) [s]
DISARM_WAIT_S = 6.0          # PX4 disarms this long after landing, else we disarm [s]
LINK_RETURN_WAIT_S = 10.0    # after a lost link, wait this long for it to return [s]
ABNORMAL_CMD_TIMEOUT_S = 5.0 # command timeout on the abnormal path [s]
DASH_EVERY_S = 0.1           # dashboard view refresh (rendering: Dashboard.refresh_hz) [s]

TickHook = Callable[["FlightRunner", float], None]


@dataclass(frozen=True)
class FlyOptions:
    """Everything ``uam-offboard fly`` takes besides the mission (flags -> fields)."""

    connect: str = DEFAULT_URL          # MAVSDK connection URL
    rate_hz: float | None = None        # control loop rate (default: the mission's)
    log_dir: str = "logs"               # flight logs go here (created)
    summary_path: str | None = None     # also write the summary JSON here
    quiet: bool = False                 # no dashboard, no summary print
    connect_timeout_s: float = 15.0
    health_timeout_s: float = 30.0
    offboard_retries: int = 5
    precise_timer: bool = True          # Ticker(precise=...)
    spin_s: float | None = None         # Ticker(spin_s=...); None: SPIN_S at >= 200 Hz, else 0
    handle_sigint: bool = True          # Ctrl-C -> hold, land, disarm
    sim_wind_gear: int | None = None    # only for the log/summary (the sim is started outside)
    preflight: PreflightPolicy = PreflightPolicy()  # --hover-thrust, --allow-unsafe-failsafe


class _Aborted(Exception):
    pass


class FlightRunner:
    """One flight of ``mission`` through ``options.connect`` (see the module docstring).

    ``params`` is the vehicle model (UamParams) the controller uses; ``tick_hook(runner,
    t_s)`` (optional) is called at the end of every control tick, on the loop.
    """

    def __init__(self, mission, options: FlyOptions, *, params, dashboard: Dashboard | None = None,
                 tick_hook: TickHook | None = None, meta: dict | None = None):
        self.mission = mission
        self.options = options
        self.params = params
        self.dash = dashboard or Dashboard(enabled=False)
        self.tick_hook = tick_hook
        self.meta = dict(meta or {})
        self.rate_hz = float(options.rate_hz or mission.loop_rate_hz)
        if not 10.0 <= self.rate_hz <= 250.0:
            raise UamError(f"--rate {self.rate_hz:g}: expected 10 .. 250 Hz")
        safety = mission.safety
        if safety.watchdog_timeout_s < 2.0 / self.rate_hz:
            raise UamError(f"safety.watchdog_timeout_s {safety.watchdog_timeout_s:g} s is "
                           f"shorter than 2 loop periods at {self.rate_hz:g} Hz")
        self.link = VehicleLink(options.connect)
        self.cache = self.link.cache
        self.safety = SafetyMonitor(safety)
        self.phase = Phase.PREFLIGHT
        self.failsafes: list[dict] = []
        self.flight_log: FlightLog | None = None
        self.control: OffboardControl | None = None
        self.hover_thrust_norm = math.nan
        self.thr_mdl_fac = math.nan
        self.tracking = ErrorSeries()
        self.settling = ErrorSeries()       # from the approach's end to the start of tracking
        self.handover_max_abs_error_m = np.zeros(3)   # engagement .. the approach's end
        self.engage_t_s = math.nan
        self.settle_t0_s = math.nan
        self.track_t0_s = math.nan
        self.tracking_done = False
        self.landed = False
        self.exit_code = 1
        self.end_reason = ""
        self.watchdog: LoopWatchdog | None = None
        self.ticker: Ticker | None = None
        self.preflight = None               # app.preflight.PreflightReport once it passed
        self._commanded = False             # a state-changing command was sent (arm first)
        self._log_fault: str | None = None  # FlightLog.fault, once seen by the loop
        # shared with the loop
        self._t0 = math.nan
        self._home_ned = np.zeros(3)
        self._ref_fn: Callable[[float], Reference] | None = None
        self._sending = False
        self._adapt = False
        self._handover: HandoverEstimate | None = None   # pre-stream: preloads the compensator
        self.handover_f_hat_m_s2: list[float] | None = None
        self._offboard = False
        self._flags = 0
        self._abort: asyncio.Event | None = None
        self._abort_trip: SafetyTrip | None = None
        self._hurry: asyncio.Event | None = None
        self._loop_task: asyncio.Task | None = None
        self._loop_error: BaseException | None = None
        self._stop_loop = False
        self._last_ref: Reference | None = None
        self._engage_tick: int | None = None
        self._track_end_tick: int | None = None

    # ================================================================== public
    async def run(self) -> dict:
        """Fly; always returns the summary (the vehicle is left holding, landing or landed)."""
        loop = asyncio.get_running_loop()
        self._abort = asyncio.Event()
        self._hurry = asyncio.Event()
        self._t0 = loop.time()
        if self.options.handle_sigint:
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(signal.SIGINT, self._on_sigint)
        self.dash.view.mission = self.mission.name
        self.dash.view.controller = self.mission.controller.name
        self.dash.view.connection = self.options.connect
        self.dash.view.target_rate_hz = self.rate_hz
        self.dash.view.mission_duration_s = self.mission.duration_s
        self.dash.view.wind_gear = self.options.sim_wind_gear
        self.dash.start()
        try:
            try:
                await self._sequence()
                self.exit_code = 0
                self.end_reason = "mission completed, landed"
            except PreflightRefused as exc:   # nothing was commanded: no abnormal end
                self.exit_code, self.end_reason = exc.exit_code, f"refused: {exc}"
                self.preflight = exc.report   # what was read (None before the parameters)
                self.dash.note(self.end_reason, "error")
                log.warning("%s", self.end_reason)
            except _Aborted:
                await self._abnormal_end()
            except LinkError as exc:
                self._record_failsafe("link", str(exc))
                await self._abnormal_end()
            except UamError as exc:
                self._record_failsafe("error", str(exc))
                await self._abnormal_end()
        finally:
            if self.options.handle_sigint:
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(signal.SIGINT)
            snap = self.cache.snapshot()
            v = self.dash.view
            v.mode, v.armed, v.landed_state = snap.flight_mode, snap.armed, snap.landed_state
            await self._shutdown()
            self._end_log_fault()
            self.dash.stop()
        return self.summary()

    def summary(self) -> dict:
        loop_stats = {"rate_hz": 0.0}
        if self.ticker is not None:
            st = self.ticker.stats
            # while the app was in charge (offboard engaged .. end of tracking), if it was
            k0 = self._engage_tick if self._engage_tick is not None else 0
            k1 = self._track_end_tick if self._track_end_tick is not None else st.ticks
            loop_stats = st.summary(k0, k1)
            loop_stats["window"] = ("offboard engaged .. end of tracking"
                                    if self._engage_tick is not None else "whole flight")
            loop_stats["ticks_total"] = st.ticks
            loop_stats["overruns_total"] = st.overruns
        completed = (self.tracking_done and self.landed and not self.failsafes)
        extra = {
            "mission": self.mission.name,
            "mission_file": self.mission.source_file,
            "controller": self.mission.controller.name,
            "connect": self.options.connect,
            "end": self.end_reason,
            "exit_code": self.exit_code,
            "tracking_duration_s": self.mission.duration_s,
            "handover": {"mode": self.mission.controller.handover,
                         "f_hat_pos_zup_m_s2": self.handover_f_hat_m_s2,
                         "approach_max_abs_error_m": self.handover_max_abs_error_m.tolist()},
            "hover_thrust_norm": self.hover_thrust_norm,
            "thr_mdl_fac": self.thr_mdl_fac,
            "watchdog": {"timeout_s": self.mission.safety.watchdog_timeout_s,
                         "tripped": bool(self.watchdog and self.watchdog.tripped),
                         "worst_gap_s": self.watchdog.worst_gap_s if self.watchdog else None},
            "link": {"setpoints_sent": self.link.setpoints_sent,
                     "setpoint_errors": self.link.setpoint_errors,
                     "arm_commands": self.link.actuator_sent,
                     "arm_commands_failed": self.link.actuator_failed},
            "flight_log": str(self.flight_log.stem) if self.flight_log else None,
            "flight_log_fault": self.flight_log.fault if self.flight_log else None,
            "flight_log_io": self.flight_log.io_stats if self.flight_log else None,
            "preflight": self.preflight.record() if self.preflight else None,
        }
        if self.options.sim_wind_gear is not None:
            extra["sim_wind_gear"] = self.options.sim_wind_gear
        return build_summary(completed=completed, tracking=self.tracking,
                             settling=self.settling, settle_t0_s=self.settle_t0_s,
                             loop=loop_stats, failsafes=self.failsafes, extra=extra)

    def mission_time(self) -> float:
        return asyncio.get_running_loop().time() - self._t0

    # ================================================================== sequence
    async def _sequence(self) -> None:
        m, link = self.mission, self.link
        self._set_phase(Phase.PREFLIGHT, f"connecting to {self.options.connect}")
        self._warm_up()
        await self._guard(link.connect(self.options.connect_timeout_s))
        self.dash.note(f"connected (system {link.system_id}); pre-flight checks")
        policy = replace(self.options.preflight, health_timeout_s=self.options.health_timeout_s)
        self.preflight = await self._guard(run_preflight(link, policy, self.dash.note))
        self.hover_thrust_norm = self.preflight.hover_thrust_norm
        self.thr_mdl_fac = self.preflight.thr_mdl_fac
        self.dash.note(self.preflight.start_line())
        for text in self.preflight.assessment.warnings:
            self.dash.note(text, "warning")
        self._build_control()
        self._open_log()
        self._start_loop()
        await self._guard(link.set_rates(self.rate_hz))
        snap = self.cache.snapshot()
        self._home_ned = snap.pos_ned_m.copy()
        self.flight_log.event(f"home (local NED) {self._home_ned.round(3).tolist()} m")

        # ---- arm + takeoff
        self._set_phase(Phase.TAKEOFF, "arming")
        self._commanded = True
        await self._guard(link.arm())
        await self._guard(link.wait_for(lambda: self.cache.armed, 5.0, "the armed state"))
        t_takeoff = self.mission_time()
        if m.takeoff.method == "action":
            self.dash.note(f"takeoff to {m.takeoff.altitude_m:g} m (PX4 takeoff)")
            await self._guard(link.takeoff(m.takeoff.altitude_m))
            target_h = m.takeoff.altitude_m

            def up():
                h = -(self.cache.snapshot().pos_ned_m[2] - self._home_ned[2])
                return (h > target_h - TAKEOFF_ALT_TOL_M
                        and self.cache.flight_mode not in ("TAKEOFF", "UNKNOWN", "READY"))

            await self._guard(link.wait_for(up, m.takeoff.timeout_s,
                                            f"the takeoff to {target_h:g} m"))

        # ---- pre-stream, offboard, approach, settle
        self._set_phase(Phase.TO_START, "pre-streaming setpoints")
        self._follow_vehicle()
        if m.controller.handover == "estimate" and m.takeoff.method == "action":
            self._handover = HandoverEstimate(self.params.gravity_m_s2)
        link.allow_setpoints()
        self._sending = True
        t_pre = self._now()
        await self._guard(self._until(t_pre + PRESTREAM_S - PRELOAD_BEFORE_S))
        self._preload()
        await self._guard(self._until(t_pre + PRESTREAM_S))
        attempts = await self._guard(link.start_offboard(retries=self.options.offboard_retries))
        self._offboard = True
        self.watchdog.arm()
        self._engage_tick = self.ticker.stats.ticks
        self.engage_t_s = self.mission_time()
        self.dash.note(f"offboard engaged (attempt {attempts}); flying to the start point")
        self.flight_log.event(f"offboard engaged after {attempts} attempt(s)", "notice")
        approach = m.approach(self._pos_zup(), ned_to_zup(self.cache.snapshot().vel_ned_m_s))
        t_a = self._now()
        in_air = m.takeoff.method == "action"
        self.settle_t0_s = self.mission_time() + approach.duration_s
        self._ref_fn = lambda t: approach.reference(t - t_a)
        self._adapt = in_air
        tol = m.takeoff.reach_tolerance_m

        def reached():
            if not self._adapt and self.cache.in_air:
                self._adapt = True     # offboard takeoff: learn once airborne
            return (self._now() - t_a >= approach.duration_s
                    and float(np.linalg.norm(self._pos_zup() - m.start_pos_m)) <= tol)

        left = m.takeoff.timeout_s - (self.mission_time() - t_takeoff)
        await self._guard(link.wait_for(reached, max(left, 1.0),
                                        f"reaching the start point within {tol:g} m"))
        self._adapt = True
        self.dash.note(f"at the start point; settling {m.takeoff.settle_s:g} s")
        await self._guard(self._until(self._now() + m.takeoff.settle_s))

        # ---- tracking
        t_tr = self._now()
        self.track_t0_s = self.mission_time()
        self._ref_fn = lambda t: m.reference(t - t_tr)
        self._set_phase(Phase.TRACKING, f"tracking {m.duration_s:g} s")
        await self._guard(self._until(t_tr + m.duration_s))
        self._track_end_tick = self.ticker.stats.ticks
        self.tracking_done = True
        self.dash.note("mission complete; landing")
        self.flight_log.event("tracking complete", "notice")

        # ---- land
        await self._guard(self._land_and_disarm(timeout_s=None))

    async def _land_and_disarm(self, *, timeout_s: float | None) -> None:
        link = self.link
        self._set_phase(Phase.LANDING, "landing")
        self.watchdog.disarm()
        self._sending = False
        if self._offboard and not link.setpoints_blocked:
            await link.stop_offboard()
        self._offboard = False
        self._ref_fn = None
        await link.land()
        h = max(0.0, -(self.cache.snapshot().pos_ned_m[2] - self._home_ned[2]))
        t_land = LANDED_TIMEOUT_S + h / 0.5 if timeout_s is None else timeout_s
        await link.wait_for(lambda: self.cache.landed_state == "ON_GROUND" or self._hurry.is_set(),
                            t_land, "the landing")
        if self._hurry.is_set():
            raise _Aborted()
        try:
            await link.wait_for(lambda: not self.cache.armed or self._hurry.is_set(),
                                DISARM_WAIT_S, "the vehicle's own disarm after landing")
        except LinkError:
            self.dash.note("still armed on the ground: disarming")
            await link.disarm()
            await link.wait_for(lambda: not self.cache.armed, 5.0, "disarming")
        self.landed = not self.cache.armed
        self._set_phase(Phase.LANDED, "landed and disarmed")

    # ================================================================== abort
    def _on_sigint(self) -> None:
        if not self._abort.is_set():
            self._abort_with(SafetyTrip("interrupted", "interrupted (Ctrl-C): hold, then land",
                                        Flag.SAFETY_HOLD, self.mission_time()))
        else:
            self._hurry.set()
            self.dash.note("second Ctrl-C: not waiting for the landing to finish (the vehicle "
                           "keeps landing on its own)", "warning")

    def _abort_with(self, trip: SafetyTrip) -> None:
        if self._abort.is_set():
            return
        if self._engage_tick is not None and self._track_end_tick is None and self.ticker:
            self._track_end_tick = self.ticker.stats.ticks
        self._abort_trip = trip
        self._record_failsafe(trip.kind, trip.message)
        self._flags |= int(trip.flag)
        self._abort.set()

    def _record_failsafe(self, kind: str, message: str) -> None:
        t = self.mission_time() if not math.isnan(self._t0) else 0.0
        self.failsafes.append({"t_s": round(t, 3), "kind": kind, "message": message,
                               "phase": self.phase.name})
        level = "warning" if kind == "interrupted" else "critical"
        self.dash.note(f"{kind}: {message}", "error" if level == "critical" else "warning")
        log.warning("%s: %s", kind, message)
        if self.flight_log is not None:
            self.flight_log.event(f"failsafe {kind}: {message}", level)

    async def _guard(self, aw):
        """Await ``aw`` unless an abort comes first (then cancel it and raise _Aborted)."""
        task = asyncio.ensure_future(aw)
        stop = asyncio.ensure_future(self._abort.wait())
        try:
            done, _ = await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stop.cancel()
        if task in done:
            return task.result()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, UamError):
            await task
        raise _Aborted()

    async def _abnormal_end(self) -> None:
        """Hold, then land, then disarm — whatever state the flight was in."""
        link = self.link
        kind = self.failsafes[0]["kind"] if self.failsafes else "error"
        self.exit_code = 130 if kind == "interrupted" else 1
        self.end_reason = self.failsafes[0]["message"] if self.failsafes else "aborted"
        if self.watchdog is not None:
            self.watchdog.disarm()
        self._sending = False
        if not link.is_open or not self._commanded:   # never connected / nothing commanded:
            return                                    # the vehicle is not ours to touch
        try:
            watchdog_done = self.watchdog is not None and self.watchdog.tripped
            if watchdog_done:
                self.dash.note(f"watchdog: {self.watchdog.action}", "error")
            elif self._offboard and not link.setpoints_blocked:
                await self._safe(link.stop_offboard())   # setpoints stop at once; Hold
            await self._await_link()
            snap = self.cache.snapshot()
            airborne = snap.in_air or snap.landed_state in ("IN_AIR", "TAKING_OFF", "LANDING")
            if not snap.armed:
                self._set_phase(Phase.LANDED, "on the ground, disarmed")
                self.landed = True
                return
            if not airborne:
                self.dash.note("on the ground: disarming")
                await link.disarm()
                self.landed = True
                self._set_phase(Phase.LANDED, "disarmed on the ground")
                return
            self._set_phase(Phase.HOLD, "holding")
            if snap.flight_mode not in ("HOLD", "LAND"):
                await self._safe(link.hold())
            self._offboard = False
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._hurry.wait(), HOLD_BEFORE_LAND_S)
            await self._await_link()
            await self._land_and_disarm(timeout_s=None)
        except _Aborted:
            self.end_reason += "; left landing on its own (second Ctrl-C)"
        except LinkError as exc:
            self.end_reason += f"; {exc}"
            self.dash.note(f"could not finish the landing: {exc}. The vehicle's own failsafe "
                           "is in charge.", "error")

    async def _await_link(self) -> None:
        """If the link is lost: say so, and wait (bounded) for it to come back."""
        limit = self.mission.safety.link_lost_s
        age = self.cache.snapshot().age_any_s
        if age <= limit:
            return
        if not any(f["kind"] == "link_lost" for f in self.failsafes):
            self._record_failsafe("link_lost", f"link lost: no message from the vehicle for "
                                  f"{age:.1f} s (> {limit:g} s)")
        self.dash.note("link lost: our setpoints are stopped, so the vehicle's own failsafe "
                       "is in charge (PX4: COM_OF_LOSS_T -> COM_OBL_RC_ACT, then NAV_DLL_ACT); "
                       f"waiting up to {LINK_RETURN_WAIT_S:g} s for the link", "error")
        await self.link.wait_for(lambda: self.cache.snapshot().age_any_s < limit
                                 or self._hurry.is_set(), LINK_RETURN_WAIT_S,
                                 "the link to come back")
        if self._hurry.is_set():
            raise _Aborted()
        self.dash.note("link back: hold, then land", "warning")

    async def _safe(self, aw) -> None:
        try:
            await asyncio.wait_for(aw, ABNORMAL_CMD_TIMEOUT_S)
        except (LinkError, TimeoutError) as exc:
            self.dash.note(f"command failed: {exc}", "warning")

    async def _shutdown(self) -> None:
        self._stop_loop = True
        if self._loop_task is not None:
            self._loop_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._loop_task
        if self.watchdog is not None:
            self.watchdog.stop()
            # a trip in progress is inside MAVSDK's offboard.stop() (answered within ~3 s):
            # it must finish before MAVSDK is destroyed below
            await asyncio.get_running_loop().run_in_executor(None, self.watchdog.join, 8.0)
        if self.ticker is not None:
            self.ticker.close()
        await self.link.close()
        if self.flight_log is not None:
            self.flight_log.event(f"end: {self.end_reason}", "notice")
            self.flight_log.close(raise_error=False)   # a fault is reported, not raised

    # ================================================================== set-up
    def _open_log(self) -> None:
        d = Path(self.options.log_dir)
        d.mkdir(parents=True, exist_ok=True)
        meta = {"mission": self.mission.name, "mission_file": self.mission.source_file,
                "controller": self.mission.controller.name,
                "gains": dict(self.mission.controller.gains),
                "handover": self.mission.controller.handover,
                "attitude_lead_s": self.mission.controller.attitude_lead_s,
                "connect": self.options.connect,
                "loop_rate_hz": self.rate_hz, **self.meta,
                **flight_setup_meta(self.control.controller.config, self.params,
                                    self.mission.safety, self.preflight)}
        params = {"UAM_RATE_HZ": self.rate_hz, **self.preflight.log_params()}
        self.flight_log = FlightLog.open(d, meta=meta, params=params,
                                         start_time_us=int(self._t0 * 1e6))
        self.flight_log.event(self.preflight.start_line(), "notice")
        for text in self.preflight.assessment.warnings:
            self.flight_log.event(f"pre-flight: {text}", "warning")
        self.flight_log.event(self._thrust_text)
        self._rec = FlightRecord()
        self._truth_rec = TruthRecord()

    def _build_control(self) -> None:
        m = self.mission
        mass = self.params.total_mass_kg
        tm = ThrustModel(hover_thrust_norm=min(max(self.hover_thrust_norm, 0.05), 0.95),
                         thr_mdl_fac=min(max(self.thr_mdl_fac, 0.0), 1.0), mass_kg=mass)
        s = m.safety
        cfg = replace(m.controller.config, max_tilt_deg=s.max_tilt_deg,
                      thrust_min_n=tm.thrust_n(s.thrust_min_norm),
                      thrust_max_n=tm.thrust_n(s.thrust_max_norm))
        ctl = UamController(cfg, self.params, attitude_loop=False)
        self.control = OffboardControl(ctl, tm, thrust_min_norm=s.thrust_min_norm,
                                       thrust_max_norm=s.thrust_max_norm,
                                       max_tilt_deg=s.max_tilt_deg,
                                       attitude_lead_s=m.controller.attitude_lead_s)
        self._thrust_text = (   # logged by _open_log (the log opens after the pre-flight)
            f"thrust model: hover {tm.hover_thrust_norm:.3f}, THR_MDL_FAC {tm.thr_mdl_fac:.2f}, "
            f"mass {mass:.2f} kg -> full thrust {tm.max_thrust_n:.1f} N")

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the controller kernels before the loop runs,
        so the first ticks do not stall."""
        m = self.mission
        ctl = UamController(m.controller.config, self.params, attitude_loop=False)
        ctl.step(0.0, VehicleState(pos_m=m.start_pos_m.copy()), m.reference(0.0), 0.01,
                 adapt=False)

    def _start_loop(self) -> None:
        spin = self.options.spin_s
        if spin is None:
            spin = SPIN_S if self.rate_hz >= 200.0 and self.options.precise_timer else 0.0
        self.ticker = Ticker(self.rate_hz, precise=self.options.precise_timer, spin_s=spin)
        loop = asyncio.get_running_loop()

        def tripped(stall_s: float, action: str) -> None:   # on the watchdog thread
            loop.call_soon_threadsafe(self._watchdog_tripped, stall_s, action)

        self.watchdog = LoopWatchdog(self.mission.safety.watchdog_timeout_s,
                                     lambda stall: self.link.stop_offboard_blocking(),
                                     on_tripped=tripped)
        self.watchdog.start()
        self._loop_task = asyncio.ensure_future(self._control_loop())

    def _watchdog_tripped(self, stall_s: float, action: str) -> None:
        self._sending = False
        self._abort_with(SafetyTrip(
            "watchdog", f"control loop stalled {stall_s:.2f} s (> "
            f"{self.mission.safety.watchdog_timeout_s:g} s): {action}", Flag.WATCHDOG,
            self.mission_time()))

    # ================================================================== helpers
    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    async def _until(self, t_abs: float) -> None:
        """Wait until the absolute time ``t_abs`` of the loop's clock (the control loop runs
        meanwhile; the references are functions of that same clock)."""
        await asyncio.sleep(max(0.0, t_abs - asyncio.get_running_loop().time()))

    def _pos_zup(self) -> np.ndarray:
        return ned_to_zup(self.cache.snapshot().pos_ned_m - self._home_ned)

    def _follow_vehicle(self) -> None:
        """Pre-stream reference: where the vehicle is and how it moves (each tick, from the
        tick's own snapshot, predicted as the controller's state is), no learning. The
        streamed setpoints are then what holding the vehicle as it is takes, which is
        close to what PX4's hold commands (with the compensator preloaded by
        :class:`HandoverEstimate`), so the switch to OFFBOARD, whichever setpoint it
        happens on, is not a step (docs/flying.md, "Hand-over")."""
        m = self.mission
        q0 = np.asarray(m.reference(0.0).arm_rad, dtype=float)
        here = VehicleState()

        def follow(_t: float) -> Reference:
            state_from_telemetry(self._snap, self._home_ned, here, q0, None)
            return Reference(pos_m=here.pos_m, vel_m_s=here.vel_m_s, yaw_rad=m.yaw_rad,
                             arm_rad=q0.copy())

        self.control.controller.reset()
        self._ref_fn = follow
        self._adapt = False

    def _preload(self) -> None:
        """Near the pre-stream's end: preload the compensator once with the estimate so far,
        so the last setpoints streamed (one of them is in force at the switch) include it.
        Logged with full precision: ``uam-offboard replay`` applies it at the same record."""
        h, self._handover = self._handover, None
        if h is None:
            return
        f = h.value()
        if f is None:
            self.flight_log.event("hand-over: too few samples; compensator starts at zero")
            return
        self.control.controller.preload_disturbance(f)
        vals = [float(v) for v in f]
        self.handover_f_hat_m_s2 = [round(v, 4) for v in vals]
        self.flight_log.event(f"{EVENT_PRELOAD} {json.dumps(vals)} (z-up; the hold's "
                              f"disturbance, {h.n} samples over {h.span_s:.2f} s)")

    def _set_phase(self, phase: Phase, text: str) -> None:
        self.phase = phase
        self.dash.view.phase = phase.name
        self.dash.note(f"[{phase.name}] {text}")
        if self.flight_log is not None:
            self.flight_log.event(f"phase {phase.name}: {text}", "notice")

    # ================================================================== the loop
    async def _control_loop(self) -> None:
        try:
            await self._ticks()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # noqa: BLE001 - a bug must still end in hold + land
            self._loop_error = exc
            log.exception("control loop failed")
            self._abort_with(SafetyTrip("error", f"control loop failed: {type(exc).__name__}: "
                                        f"{exc}", Flag.SAFETY_HOLD, self.mission_time()))

    async def _ticks(self) -> None:
        self._init_ticks()
        ticker = self.ticker
        async for tick in ticker:
            if self._stop_loop:
                break
            self._tick(tick)
            if self.tick_hook is not None:
                self.tick_hook(self, tick.start_s - self._t0)
            ticker.done()

    def _init_ticks(self) -> None:
        """Per-loop state of :meth:`_tick` (also used by tools/bench_app.py)."""
        self._snap = self.cache.snapshot()
        self._state = VehicleState()
        self._last_ctrl = math.nan
        self._last_pv_seq = -1
        self._last_truth_seq = 0
        self._status_seq = 0
        self._arm_next = 0.0
        self._arm_last_t = -1e9
        self._arm_last = np.full(2, np.nan)
        self._dash_next = 0.0

    def _tick(self, tick) -> None:
        """One control tick (synchronous, never awaits): see the module docstring."""
        cache, link, rec = self.cache, self.link, self._rec
        snap, state = self._snap, self._state
        stale_s = self.mission.safety.stale_telemetry_s
        t0 = self._t0
        now = tick.start_s
        self.watchdog.kick()
        cache.snapshot(snap, now)
        t = now - t0
        flags = self._flags
        if snap.armed:
            flags |= Flag.ARMED
        if self._offboard:
            flags |= Flag.OFFBOARD
        rec.t_s = t
        rec.timestamp_us = int(now * 1e6)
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
        rec.overruns = self.ticker.stats.overruns
        ref_fn = self._ref_fn
        valid = False
        sp = None
        if ref_fn is not None and self.control is not None:
            ref = ref_fn(now)
            self._last_ref = ref
            state_from_telemetry(snap, self._home_ned, state, ref.arm_rad, ref.arm_rate_rad_s)
            ho = self._handover
            if ho is not None and snap.state_age_s <= stale_s:
                ho.add(now, state.vel_m_s, state.euler_rad)
            period = self.ticker.period_s
            dt = tick.period_s if math.isnan(self._last_ctrl) else now - self._last_ctrl
            dt = min(max(dt, 0.25 * period), 4.0 * period)
            self._last_ctrl = now
            sp = self.control.step(t, state, ref, dt, adapt=self._adapt,
                                   state_age_s=snap.state_age_s, max_state_age_s=stale_s)
            valid = sp.valid
            if self._sending and valid:
                link.send_attitude(sp.roll_deg, sp.pitch_deg, sp.yaw_deg, sp.thrust_norm)
            elif not valid:
                flags |= Flag.CONTROL_INVALID
            out = self.control.output
            rec.ref_pos_ned_m = zup_to_ned(ref.pos_m) + self._home_ned
            rec.ref_vel_ned_m_s = zup_to_ned(ref.vel_m_s)
            rec.ref_acc_ned_m_s2 = zup_to_ned(ref.acc_m_s2)
            rec.ref_yaw_ned_rad = -ref.yaw_rad
            rec.ref_arm_rad = ref.arm_rad
            rec.q_d_ned = sp.q_ned
            rec.euler_d_ned_rad = sp.euler_ned_rad
            rec.thrust_norm = sp.thrust_norm if valid else math.nan
            rec.thrust_n = out.thrust_n
            rec.tau_p_zup_n = out.tau_p_n
            rec.s_pos_zup_m_s = out.s_pos
            rec.s_att_zup_rad_s = out.s_att
            rec.f_hat_pos_zup_m_s2 = out.f_hat_pos
            rec.f_hat_att_zup_rad_s2 = out.f_hat_att
            if self._offboard and snap.posvel_seq != self._last_pv_seq:
                self._error_sample(snap, ref_fn, t0)
            if self._sending and now >= self._arm_next:
                self._command_arm(ref.arm_rad, now)
            if self._offboard and not self._abort.is_set():
                qn = snap.q_ned
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (
                    qn[1] * qn[1] + qn[2] * qn[2])))))
                trip = self.safety.check(t, age_any_s=snap.age_any_s,
                                         state_age_s=snap.state_age_s, pos_m=state.pos_m,
                                         vel_m_s=state.vel_m_s, tilt_deg=tilt,
                                         control_valid=valid,
                                         tracking=self.phase == Phase.TRACKING)
                if trip is not None:
                    self._abort_with(trip)
                    self._sending = False   # nothing more; the sequencer commands Hold
                    flags |= int(trip.flag)
        else:
            rec.thrust_norm = math.nan
        rec.ctrl_valid = 1 if valid else 0
        if snap.age_any_s > self.mission.safety.link_lost_s:
            flags |= Flag.LINK_LOST
        elif snap.state_age_s > stale_s:
            flags |= Flag.TELEMETRY_STALE
        if self.watchdog.tripped:
            flags |= Flag.WATCHDOG
        rec.phase = int(self.phase)
        rec.flags = int(flags)
        rec.nav_state = nav_state_of(snap.flight_mode)
        rec.arming_state = 2 if snap.armed else 1
        if self._log_fault is None and self.flight_log.fault is not None:
            self._on_log_fault(self.flight_log.fault)
        rec.compute_ms = (self.ticker.clock() - now) * 1e3
        self.flight_log.record(rec)
        if cache.truth_seq != self._last_truth_seq:
            self._last_truth_seq = cache.truth_seq
            self._log_truth(cache.truth(), t, rec.timestamp_us, state)
        if cache.status_seq != self._status_seq:
            self._vehicle_texts()
        if now >= self._dash_next:
            self._dash_next = now + DASH_EVERY_S
            self._update_view(snap, sp, eul_ned, t)
            self.dash.maybe_render(now)

    def _on_log_fault(self, fault: str) -> None:
        """A write error of the flight log (FlightLog.fault, polled each tick): said at once
        on the dashboard and in the events; the flight goes on to its normal end."""
        self._log_fault = fault
        self.dash.note(f"FLIGHT LOG FAULT: {fault}; the flight continues", "error")
        log.error("flight log fault: %s", fault)
        self.flight_log.event(f"flight log fault: {fault}", "error")

    def _end_log_fault(self) -> None:
        """After the log is closed: an incomplete log turns exit 0 into 6."""
        fault = self.flight_log.fault if self.flight_log is not None else None
        if fault is None:
            return
        if self._log_fault is None:
            self.dash.note(f"FLIGHT LOG FAULT: {fault}", "error")
        if self.exit_code == 0:
            self.exit_code = EXIT_LOG_INCOMPLETE
            self.end_reason += f"; the flight log is incomplete ({fault})"

    def _error_sample(self, snap, ref_fn, t0: float) -> None:
        """One new position sample against r at its receive time (summary.py)."""
        self._last_pv_seq = snap.posvel_seq
        r_rx = ref_fn(snap.posvel_rx_s)
        e = r_rx.pos_m - ned_to_zup(snap.pos_ned_m - self._home_ned)
        tm = snap.posvel_rx_s - t0
        if self.phase == Phase.TRACKING:
            self.tracking.add(tm, float(e[0]), float(e[1]), float(e[2]))
        elif self.phase == Phase.TO_START and tm >= self.settle_t0_s:
            self.settling.add(tm, float(e[0]), float(e[1]), float(e[2]))
        elif self.phase == Phase.TO_START:
            np.maximum(self.handover_max_abs_error_m, np.abs(e),
                       out=self.handover_max_abs_error_m)
        self.dash.view.pos_error_m = (float(e[0]), float(e[1]), float(e[2]))

    def _command_arm(self, q, now: float) -> None:
        """Arm joints: at most ARM_CMD_HZ, when they moved, and at least every
        ARM_KEEPALIVE_S."""
        if (now - self._arm_last_t >= ARM_KEEPALIVE_S
                or not np.all(np.abs(q - self._arm_last) <= ARM_CMD_EPS_RAD)):
            if self.link.send_arm((float(q[0]), float(q[1]))):
                self._arm_last = np.array(q, dtype=float)
                self._arm_last_t = now
                self._arm_next = now + 1.0 / ARM_CMD_HZ

    def _vehicle_texts(self) -> None:
        for _, sev, text in self.cache.status_texts(self._status_seq):
            lvl = sev.lower() if sev.lower() in ("warning", "error", "critical", "notice",
                                                 "info") else "info"
            self.flight_log.event(f"vehicle: {text}", lvl)
            if lvl in ("warning", "error", "critical"):
                self.dash.note(f"vehicle: {text}", "warning")
        self._status_seq = self.cache.status_seq

    def _update_view(self, snap, sp, eul_ned, t: float) -> None:
        v = self.dash.view
        st = self.ticker.stats
        v.mode, v.armed, v.landed_state = snap.flight_mode, snap.armed, snap.landed_state
        v.height_m = -(snap.pos_ned_m[2] - self._home_ned[2])
        if self.phase == Phase.TRACKING:
            v.mission_t_s = t - self.track_t0_s
            seg = self.mission.segments[self.mission.segment_at(v.mission_t_s)]
            v.segment = getattr(seg, "type", "")
        if sp is not None and sp.valid:
            v.thrust_norm, v.tilt_cmd_deg = sp.thrust_norm, sp.tilt_deg
            d = (np.asarray(sp.euler_ned_rad) - np.asarray(eul_ned))
            d[2] = (d[2] + math.pi) % (2 * math.pi) - math.pi
            v.att_error_deg = tuple(float(math.degrees(x)) for x in d)
        n = min(st.ticks, st.capacity)
        if n > 10:
            k = min(n, int(self.rate_hz * 2))
            idx = (np.arange(st.ticks - k, st.ticks)) % st.capacity
            per = st.period_meas_s[idx]
            v.rate_hz = 1.0 / float(per.mean()) if per.mean() > 0 else math.nan
            v.p99_jitter_ms = float(np.percentile(st.lateness_s[idx], 99) * 1e3)
        v.overruns = st.overruns

    def _log_truth(self, tr, t: float, ts_us: int, state: VehicleState) -> None:
        if tr is None:
            return
        r = self._truth_rec
        r.t_s = t
        r.timestamp_us = ts_us
        r.dist_p_zup_n = ned_to_zup(tr.dist_force_ned_n)
        # DIST_T is a body torque (FRD); the record wants tau_Phi = Q(Phi)^T tau_b (Eq. 2)
        eul = state.euler_rad
        if np.all(np.isfinite(eul)):
            Q = euler_rates_matrix_Q(float(eul[0]), float(eul[1]))
            r.dist_phi_zup_nm = Q.T @ frd_to_flu(tr.dist_torque_frd_nm)
        r.arm_p_zup_n = ned_to_zup(tr.arm_force_ned_n)
        # generalised torque on the NED Euler angles -> on the z-up ones: the same S
        r.arm_phi_zup_nm = ned_to_zup(tr.arm_torque_ned_nm)
        self.flight_log.truth(r)
