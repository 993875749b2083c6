"""``fly``'s driver: performs the flight's actions over the MAVSDK link, on a fixed-rate loop.

:class:`FlightRunner` ``.run()`` flies one mission and returns the summary (``--summary``).
The logic is :class:`uam_offboard.flight.Flight` (pure); this module does the I/O around it:

1. :meth:`FlightRunner._preflight` (ONE function): connect, the pre-flight checks of
   :mod:`uam_offboard.app.preflight` (state, health, the safety parameters, the hover
   thrust), then the log (the parameters read are its ULog parameters). A refusal here ends
   the flight with no vehicle action (exit 3).
2. The control loop, one tick per deadline (``Ticker.run``: the tick is called straight
   from the timer's callback): snapshot, ``Flight.tick`` -> perform its actions (commands
   run as tasks reporting back to the sequencer), send the setpoint and the joints, log,
   dashboard. It never awaits.
3. Signals (SIGINT, SIGTERM, SIGHUP) and the watchdog's trip go to the sequencer.

Time: one :class:`~uam_offboard.app.clock.FlightClock` (``options.speed``; 1 = the wall
clock) is the clock of the ticker, the watchdog, the telemetry cache's receive times and
ages, every time handed to the flight core (its hand-over, timeouts, staleness and lost-link
rules), the log and the summary. Only the waits around MAVSDK calls stay wall-clock, like
MAVSDK's own timeouts (``app/clock.py``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import signal
from collections.abc import Callable
from dataclasses import replace

from uam_offboard.app.clock import FlightClock, SimLag
from uam_offboard.app.dashboard import Dashboard
from uam_offboard.app.options import SIM_SIDE_CHANNELS, FlyOptions, loop_rate_hz
from uam_offboard.app.preflight import PreflightRefusal, PreflightRefused, run_preflight
from uam_offboard.app.tick_io import (
    TickRecorder,
    close_flight_log,
    drain_events,
    final_view,
    fly_summary,
    init_view,
    log_and_note,
    log_flight_setup,
    open_flight_log,
    run_command,
    warm_up_kernels,
)
from uam_offboard.app.ticker import Ticker
from uam_offboard.app.watchdog import LoopWatchdog
from uam_offboard.errors import LinkError, UamError
from uam_offboard.flight import Act, Flight, Phase, SequencerOptions
from uam_offboard.link import VehicleLink
from uam_offboard.records import FlightLog

__all__ = ["FlyOptions", "FlightRunner", "PreflightRefusal", "TickHook", "EVENT_PRELOAD",
           "SIM_SIDE_CHANNELS"]

log = logging.getLogger(__name__)

SPIN_S = 0.0                # at >= 200 Hz, busy-wait this long before a tick [s]: off, the p99
                            # is the machine's with or without it (flying.md, "The control loop")
TIMER = "auto"              # Ticker(timer=...): the timerfd on Linux, else the timer thread
EVENT_PRELOAD = "hand-over: preload f_hat_pos_zup_m_s2"
ABNORMAL_CMD_TIMEOUT_S = 5.0  # command timeout once the flight is ending abnormally [s, wall]
TICK_ERRORS_MAX = 25        # consecutive failing ticks before the emergency end [-]
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_SIGNAMES = {signal.SIGINT: "Ctrl-C, SIGINT", signal.SIGTERM: "SIGTERM",
             signal.SIGHUP: "SIGHUP"}


TickHook = Callable[["FlightRunner", float], None]


class FlightRunner:
    """One flight of ``mission`` through ``options.connect`` (see the module docstring).
    ``tick_hook(runner, t_s)`` (optional) is called at the end of every tick."""

    def __init__(self, mission, options: FlyOptions, *, params, dashboard: Dashboard | None = None,
                 tick_hook: TickHook | None = None, meta: dict | None = None):
        self.mission, self.options, self.params = mission, options, params
        self.dash = dashboard or Dashboard(enabled=False)
        self.tick_hook = tick_hook
        self.meta = dict(meta or {})
        self.rate_hz = loop_rate_hz(options, mission)
        self.clock = FlightClock(options.speed)
        self.link = VehicleLink(options.connect, clock=self.clock, odometry=options.odometry)
        self.cache = self.link.cache
        self.cache.set_side_channels(options.side_channels)
        self.flight: Flight | None = None
        self.flight_log: FlightLog | None = None
        self.watchdog: LoopWatchdog | None = None
        self.ticker: Ticker | None = None
        self._t0 = math.nan
        self._tasks: set[asyncio.Task] = set()
        self._finished: asyncio.Future | None = None
        self._engage_tick: int | None = None
        self._track_end_tick: int | None = None
        self._watchdog_seen = False
        self._internal_error: str | None = None
        self.preflight = None    # app.preflight.PreflightReport (also of a parameter refusal)
        self.hover = self.thr_mdl_fac = math.nan
        self.sim_lag = SimLag()      # the sim's time against the flight clock (summary)

    # ---------------------------------------------------------------- read by tests, tools
    @property
    def phase(self) -> Phase:
        return self.flight.machine.phase if self.flight is not None else Phase.PREFLIGHT

    @property
    def track_t0_s(self) -> float:
        return self.flight.machine.t_track_s if self.flight is not None else math.nan

    def mission_time(self) -> float:
        return self.clock() - self._t0

    # ---------------------------------------------------------------- run
    async def run(self) -> dict:
        """Fly; always returns the summary (the vehicle is left as the flight's end says)."""
        loop = asyncio.get_running_loop()
        self._t0 = self.clock()
        self._finished = loop.create_future()
        self.flight = Flight(self.mission, self.params, period_s=1.0 / self.rate_hz,
                             t0_s=self._t0, options=SequencerOptions(
                                 offboard_retries=self.options.offboard_retries,
                                 pilot_watch_s=self.options.pilot_watch_s))
        self._signal_handlers(loop, install=True)
        init_view(self.dash.view, self.mission, self.options, self.rate_hz)
        self.dash.start()
        try:
            pre = asyncio.ensure_future(self._preflight())
            await asyncio.wait({pre, self._finished}, return_when=asyncio.FIRST_COMPLETED)
            if not pre.done():
                pre.cancel()
                with contextlib.suppress(asyncio.CancelledError, UamError):
                    await pre
            else:
                await self._after_preflight(pre)
            await self._finished
        finally:
            self._signal_handlers(loop, install=False)
            await self._shutdown()
            self.dash.stop()
        return self.summary()

    async def _preflight(self) -> None:
        """Connect, the pre-flight checks, the log; PreflightRefusal or LinkError (no vehicle
        action either way). :func:`~uam_offboard.app.preflight.run_preflight` only listens
        and reads parameters; its refusal (armed, in the air, unhealthy, unsafe or unreadable
        parameters) becomes a PreflightRefusal with its one line."""
        link = self.link
        self._warm_up()
        self.dash.note(f"[PREFLIGHT] connecting to {self.options.connect}")
        await link.connect(self.options.connect_timeout_s)
        self.dash.note(f"connected (system {link.system_id}); pre-flight checks")
        policy = replace(self.options.preflight, health_timeout_s=self.options.health_timeout_s)
        try:
            rep = await run_preflight(link, policy, self.dash.note)
        except PreflightRefused as exc:
            self.preflight = exc.report          # what was read (None before the parameters)
            raise PreflightRefusal(f"refused: {exc}") from None
        self.preflight = rep
        self.hover, self.thr_mdl_fac = rep.hover_thrust_norm, rep.thr_mdl_fac
        self._open_log()     # after the parameters: they are the log's (ULog) parameters
        log_and_note(self.flight_log, self.dash, [rep.start_line()], "notice")
        log_and_note(self.flight_log, self.dash,
                     [f"pre-flight: {text}" for text in rep.assessment.warnings], "warning")
        # a refused telemetry rate: fly on, say so
        log_and_note(self.flight_log, self.dash, await link.set_rates(self.rate_hz), "warning")

    async def _after_preflight(self, pre: asyncio.Task) -> None:
        now = self.clock()
        try:
            pre.result()
        except PreflightRefusal as exc:
            self._perform(self.flight.refuse(now, str(exc)))
            return
        except (LinkError, UamError) as exc:
            self._perform(self.flight.machine.abort(now - self._t0, "link", str(exc)))
            return
        snap = self.cache.snapshot()
        actions = self.flight.preflight_done(now, snap, hover_thrust_norm=self.hover,
                                             thr_mdl_fac=self.thr_mdl_fac)
        log_flight_setup(self.flight_log, self.flight, self.mission, self.params, self.preflight)
        if not self.flight.machine.done:
            self._start_loop()
        self._perform(actions)

    # ---------------------------------------------------------------- actions
    def _perform(self, actions) -> None:
        """Do what the sequencer said (commands as tasks; the rest at once)."""
        link, m = self.link, self.flight.machine
        for a in actions:
            k = a.kind
            if k is Act.START_STREAM:
                link.allow_setpoints()
                self.flight_log.event("controller reset (pre-stream)")   # replay reads it
            elif k is Act.STOP_STREAM:
                link.block_setpoints()
            elif k is Act.PRELOAD:
                vals = [float(x) for x in a.value]
                self.flight_log.event(f"{EVENT_PRELOAD} {json.dumps(vals)} (z-up; {a.text})")
            elif k is Act.YIELD_TO_PILOT:
                link.hands_off(a.text)
                if self.watchdog is not None:
                    self.watchdog.disarm()
                for t in list(self._tasks):
                    t.cancel()
                self.dash.view.takeover = a.text
            elif k is Act.FINISH:
                if self._finished is not None and not self._finished.done():
                    self._finished.set_result(None)
            elif k in (Act.ARM, Act.TAKEOFF, Act.REQUEST_OFFBOARD, Act.HOLD, Act.LAND,
                       Act.DISARM):
                task = asyncio.ensure_future(self._command(a, m.aborting))
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
            if a.text and k not in (Act.FINISH, Act.YIELD_TO_PILOT, Act.PRELOAD):
                self.dash.note(a.text)
        self._drain_events()

    async def _command(self, a, aborting: bool) -> None:
        ok, msg, name = await run_command(self.link, a,
                                          ABNORMAL_CMD_TIMEOUT_S if aborting else None)
        if not ok:
            self.dash.note(f"command failed: {msg}", "warning")
        self.flight.machine.command_done(a.token, ok, msg, result_name=name)

    def _signal_handlers(self, loop, *, install: bool) -> None:
        for s in SIGNALS if self.options.handle_sigint else ():
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                (loop.add_signal_handler(s, self._on_signal, s) if install
                 else loop.remove_signal_handler(s))

    def _on_signal(self, signum: int) -> None:
        if self.flight is None:
            return
        t = self.clock() - self._t0
        name = _SIGNAMES.get(signum, f"signal {signum}")
        self._perform(self.flight.machine.interrupt(t, name, int(signum)))

    def _drain_events(self) -> None:
        drain_events(self.flight.machine.events, self.flight_log, self.dash)

    # ---------------------------------------------------------------- the loop
    def _start_loop(self) -> None:
        spin = self.options.spin_s
        if spin is None:
            spin = SPIN_S if self.rate_hz >= 200.0 and self.options.precise_timer else 0.0
        self.ticker = Ticker(self.rate_hz, precise=self.options.precise_timer, spin_s=spin,
                             clock=self.clock, timer=TIMER)
        self.watchdog = LoopWatchdog(self.mission.safety.watchdog_timeout_s,
                                     lambda stall: self.link.stop_offboard_blocking(),
                                     clock=self.clock)
        self.watchdog.start()
        self._init_ticks()
        self._loop_task = asyncio.ensure_future(self._ticks())

    def _init_ticks(self) -> None:
        """Per-loop state of :meth:`_tick` (also used by tools/bench_app.py)."""
        self._snap = self.cache.snapshot()
        self.recorder = TickRecorder(self.flight_log, self.dash, self.cache, self.mission,
                                     self.rate_hz, self._t0)
        self._tick_errors = 0

    async def _ticks(self) -> None:
        """The loop: :meth:`_on_tick` at every deadline (``Ticker.run``: called straight
        from the timer's callback, nothing awaited in between) until the flight is over."""
        try:
            await self.ticker.run(self._on_tick)
        except Exception as exc:  # noqa: BLE001 - the loop itself died: no sequencer any more
            self._tick_failed(exc)
            if not self.link.hands_off_reason:
                await self._emergency_end()
            elif not self._finished.done():
                self._finished.set_result(None)

    def _on_tick(self, tick) -> bool:
        """One deadline's work; True when the flight is over (the ticks stop)."""
        try:
            self._tick(tick)
            if self.tick_hook is not None:
                self.tick_hook(self, tick.start_s - self._t0)
            self._tick_errors = 0
        except Exception as exc:  # noqa: BLE001 - a bug must still end it safely
            self._tick_failed(exc)
        return self._finished.done()

    def _tick_failed(self, exc: BaseException) -> None:
        self._tick_errors += 1
        log.exception("control tick failed")
        if self._internal_error is None:
            self._internal_error = f"{type(exc).__name__}: {exc}"
            self._perform(self.flight.machine.abort(self.mission_time(), "error",
                                                    f"control loop failed: "
                                                    f"{self._internal_error}"))
        if self._tick_errors == TICK_ERRORS_MAX:      # the flight core itself is broken
            self.link.block_setpoints()
            if not self.link.hands_off_reason:
                task = asyncio.ensure_future(self._emergency_end())
                self._tasks.add(task)

    async def _emergency_end(self) -> None:
        """Hold, land: without the sequencer (it failed), then finish."""
        with contextlib.suppress(LinkError, TimeoutError):
            await asyncio.wait_for(self.link.hold(), ABNORMAL_CMD_TIMEOUT_S)
            await self.clock.sleep(1.0)
            await asyncio.wait_for(self.link.land(), ABNORMAL_CMD_TIMEOUT_S)
        if not self._finished.done():
            self._finished.set_result(None)

    def _tick(self, tick) -> None:
        """One control tick (synchronous, never awaits)."""
        cache, link, fl = self.cache, self.link, self.flight
        m, snap = fl.machine, self._snap
        now = tick.start_s
        wd = self.watchdog
        wd.kick()
        if wd.tripped and not self._watchdog_seen:
            self._watchdog_seen = True
            self._perform(m.abort(now - self._t0, "watchdog", wd.stall_text()))
        cache.snapshot(snap, now)
        if self.sim_lag.first is None:
            self.sim_lag.see(cache.truth())
        texts = self.recorder.vehicle_texts(cache) if cache.status_seq != \
            self.recorder.status_seq else ()
        engaged_before, adapt_before = m.engaged, m.adapt
        out = fl.tick(now, snap, texts)
        if m.adapt != adapt_before:
            self.flight_log.event("adaptation on" if m.adapt else "adaptation off")
        if out.actions:
            self._perform(out.actions)
        if m.engaged and not engaged_before:
            wd.arm()
            self._engage_tick = self.ticker.stats.ticks
        elif engaged_before and not m.engaged:
            wd.disarm()
            self._track_end_tick = self.ticker.stats.ticks
        sp = out.setpoint
        if out.send:
            errors = link.setpoint_errors
            link.send_attitude(sp.roll_deg, sp.pitch_deg, sp.yaw_deg, sp.thrust_norm)
            fl.send_result(link.setpoint_errors == errors)
        else:
            fl.send_result(True)
        if out.arm_rad is not None and link.send_arm((float(out.arm_rad[0]),
                                                      float(out.arm_rad[1]))):
            fl.arm_limiter.sent(now - self._t0, out.arm_rad)
        self._drain_events()
        self.recorder.record(tick, now, snap, out, flight=fl, ticker=self.ticker,
                             watchdog_tripped=wd.tripped)

    # ---------------------------------------------------------------- set-up, end
    def _warm_up(self) -> None:
        warm_up_kernels(self.mission, self.params)     # (and the GC's freeze)

    def _open_log(self) -> None:
        params = self.preflight.log_params() if self.preflight is not None else {}
        self.flight_log = open_flight_log(self.mission, self.options, self.rate_hz, self._t0,
                                          self.meta, params=params)

    async def _shutdown(self) -> None:
        if getattr(self, "_loop_task", None) is not None:
            self._loop_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._loop_task
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, UamError, TimeoutError):
                await t
        if self.watchdog is not None:     # (before MAVSDK is destroyed below)
            await self.watchdog.stop_and_join(8.0)
        if self.ticker is not None:
            self.ticker.close()
        final_view(self.dash.view, self.cache.snapshot())
        await self.link.close()
        if self.flight is not None:
            self._drain_events()
        if self.flight_log is not None:
            close_flight_log(self.flight_log, self.flight, self.dash,
                             getattr(self, "recorder", None))

    def summary(self) -> dict:
        doc = fly_summary(self.flight, self.mission, self.options, self.link, self.ticker,
                          self.watchdog, self.flight_log, self._engage_tick,
                          self._track_end_tick, preflight=self.preflight,
                          internal_error=self._internal_error)
        doc["clock"] = self.clock_report()
        return doc

    def clock_report(self) -> dict:
        """The flight clock's speed and how far the sim's time fell behind it
        (:class:`~uam_offboard.app.clock.SimLag`; None without the sim's truth)."""
        return self.sim_lag.report(self.clock.speed, self.cache.truth())
