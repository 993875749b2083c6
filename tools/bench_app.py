#!/usr/bin/env python3
"""Benchmarks of the flying app (issue 14 item 6 targets: the runner's tick <= 80 us median,
a 250 Hz flight with the log on <= 15 % of one core, p99 jitter <= 1 ms where the machine's
timer floor allows).

- ``app_tick``: one control tick of ``FlightRunner._tick`` alone (snapshot, ``Flight.tick``:
  the sequencer, frames, controller, setpoint, safety; flight-log record, dashboard view),
  fed synthetic telemetry, no I/O wait: its cost against the 4 ms budget of 250 Hz.
- ``app_flight_tick``: ``Flight.tick`` alone (the pure flight core) and its parts.
- ``app_tick_stages``: where one ``FlightRunner._tick``'s time goes, stage by stage
  (``TICK_STAGES`` wrapped with timers; the table in docs/flying.md).

Every in-process figure is given as wall time (``perf_counter_ns``) and CPU time of the
thread (``thread_time_ns``), and every bench prints the load average: on a shared machine
the CPU time is the figure to compare. The flight reports the CPU of each of its threads,
MAVSDK's callbacks into the telemetry cache (count and their CPU) and the send's cost.
- ``app_machine_gaps``: a busy loop reading the clock; the share of wall time the process
  did not run (gaps > 0.5 ms: a VM's vCPU preempted by its host). No timer can beat it.
- ``app_machine_ticks_250hz``: the same deadline timer with no work at all on an otherwise
  idle machine: the floor the machine (its scheduler, a VM's wake-up latency) sets.
- ``app_loop_250hz`` / ``app_loop_100hz``: a real flight (MAVSDK against the built-in sim,
  real time) hovering at 1 m with the loop at that rate and the telemetry asked at that rate;
  over the tracking phase: measured rate, p99 lateness ("jitter": tick start minus its
  absolute deadline), overruns, compute time, and the CPU the app process used (all its
  threads: event loop, MAVSDK's, the log's disk thread, the watchdog) as % of one core. The
  sim runs in its own process and is not counted.
- ``app_flight_250hz_bare``: the same flight with no instrument inside (no tick hook, no
  wrapped send or callbacks): the app's CPU per thread from ``/proc`` over the tracking
  phase - the figure the 15 % target is judged by; ``app_loop_*`` (run after it) gives the
  breakdown, at ~1 point of a core more for its hooks.

    python tools/bench_app.py [--json] [--seconds 20] [--rate 250] [--ticks 5000] [--spin-ms 0.1]
                              [--no-flight] [--flight-only] [--variant app|main|main+...]
                              [--timer auto|timerfd|thread] [--tick-from callback|iterator]
                              [--loop-census] [--bare-only]
    python tools/bench_app.py --profile-split RAW    # a py-spy raw profile of a flight, split
    python tools/bench_app.py --telemetry [VARIANT ...] [--seconds 6 --repeats 4]
    python tools/bench_app.py --callbacks
    python tools/bench.py --only app
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TICK_BUDGET_US = 4000.0   # 250 Hz


def _hover_mission(tmp: Path, seconds: float, rate_hz: float) -> Path:
    import yaml

    data = yaml.safe_load((ROOT / "missions" / "polygon_1m8.yaml").read_text())
    data.update(name="bench-hover", loop_rate_hz=rate_hz,
                segments=[{"type": "hold", "duration_s": float(seconds)}])
    data["takeoff"] = {"altitude_m": 1.0, "settle_s": 0.5}
    data["sim"] = {"wind_gear": 0, "disturbance": "none", "seed": 1, "turbulence": False}
    path = tmp / "bench-hover.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@contextlib.contextmanager
def _hover_flight(seconds: float, rate_hz: float, *, tick_hook=None, **fly_options):
    """A FlightRunner (not yet run) for the bench's hover, against a sim process on free
    ports, its log in a temporary folder; everything ends with the block."""
    from uam_offboard.app.runner import FlightRunner, FlyOptions
    from uam_offboard.mission import load_mission
    from uam_offboard.model.params import UamParams
    from uam_offboard.sim.launch import free_udp_port, run_sim_process

    with tempfile.TemporaryDirectory() as tmp:
        mission = load_mission(_hover_mission(Path(tmp), seconds, rate_hz))
        port, gcs = free_udp_port(), free_udp_port()
        with run_sim_process(offboard_port=port, gcs_port=gcs):
            yield FlightRunner(mission, FlyOptions(connect=f"udpin://127.0.0.1:{port}",
                                                   log_dir=tmp, quiet=True,
                                                   handle_sigint=False, **fly_options),
                               params=UamParams.paper(), tick_hook=tick_hook)


class _RunnerRig:
    """``FlightRunner`` in its tracking phase, engaged, fed synthetic telemetry (no sockets,
    no sim): ``tick(i)`` runs one ``FlightRunner._tick``. Used by ``app_tick`` and
    ``app_tick_stages``; ``close()`` closes the flight log."""

    def __init__(self, tmp: str):
        from uam_offboard.app.runner import FlightRunner, FlyOptions
        from uam_offboard.app.ticker import Tick, Ticker
        from uam_offboard.app.watchdog import LoopWatchdog
        from uam_offboard.flight import Flight
        from uam_offboard.flight.sequencer import Step, TrackRef
        from uam_offboard.mission import load_mission
        from uam_offboard.model.params import UamParams

        m = load_mission(ROOT / "missions" / "polygon_1m8.yaml")
        self.loop = loop = asyncio.new_event_loop()
        r = FlightRunner(m, FlyOptions(log_dir=tmp, quiet=True, handle_sigint=False),
                         params=UamParams.paper())
        self.runner = r
        r._t0 = loop.time()
        r._warm_up()
        r._open_log()
        r.flight = Flight(m, r.params, period_s=1.0 / 250.0, t0_s=r._t0)
        c = self.cache = r.cache
        self.pv = NS(position=NS(north_m=0.01, east_m=0.0, down_m=-1.8),
                     velocity=NS(north_m_s=0.0, east_m_s=0.01, down_m_s=0.0))
        self.att = NS(w=1.0, x=0.001, y=0.0, z=0.0)
        self.rates = NS(roll_rad_s=0.0, pitch_rad_s=0.0, yaw_rad_s=0.0)
        self._feed()
        r.flight.preflight_done(loop.time(), c.snapshot(), hover_thrust_norm=0.5,
                                thr_mdl_fac=0.0)
        c.on_flight_mode(NS(name="OFFBOARD"))
        c.on_armed(True)
        r.flight.home_ned_m[:] = 0.0
        r.ticker = Ticker(250.0)
        r.ticker._loop = loop
        r.watchdog = LoopWatchdog(0.25, lambda s: "")
        r._finished = loop.create_future()
        r._init_ticks()
        self.mach = mach = r.flight.machine   # the machine in its tracking phase, engaged
        mach.step_, mach.streaming, mach.engaged, mach.adapt = Step.TRACKING, True, True, True
        mach._armed_seen = mach._expect_armed = True
        mach._allowed = frozenset({"OFFBOARD"})
        mach.t_track_s = 0.0
        mach.reference = TrackRef(m, 0.0)
        self.tk = Tick()

    def _feed(self) -> None:
        c = self.cache
        c.on_position_velocity_ned(self.pv)
        c.on_attitude_quaternion(self.att)
        c.on_angular_velocity_body(self.rates)

    def tick(self, i: int) -> None:
        self._feed()
        tk = self.tk
        tk.index, tk.start_s, tk.period_s, tk.lateness_s = i, time.monotonic(), 0.004, 0.0
        self.runner._tick(tk)

    def close(self) -> None:
        assert not self.mach.done, self.mach.end_reason
        self.runner.flight_log.close()
        self.loop.close()


def _per_tick(fn, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall (perf_counter_ns) and CPU (thread_time_ns: this thread only, so the other
    helpers' load on a shared machine does not count) of ``fn(i)`` per call, in us, the
    first fifth (warm-up) dropped."""
    wall, cpu = np.empty(ticks), np.empty(ticks)
    pc, tt = time.perf_counter_ns, time.thread_time_ns
    for i in range(ticks):
        c0, a = tt(), pc()
        fn(i)
        b, c1 = pc(), tt()
        wall[i], cpu[i] = b - a, c1 - c0
    k = ticks // 5
    return wall[k:] / 1e3, cpu[k:] / 1e3


def _load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def bench_app_tick(ticks: int = 5000) -> dict:
    """The tick's own cost, in process, without sockets: ``FlightRunner._tick`` (snapshot,
    ``Flight.tick``, the send, the flight-log record, the dashboard view)."""
    with tempfile.TemporaryDirectory() as tmp:
        rig = _RunnerRig(tmp)
        try:
            us, cpu = _per_tick(rig.tick, ticks)
        finally:
            rig.close()
    return {"median_us": round(float(np.median(us)), 1),
            "cpu_median_us": round(float(np.median(cpu)), 1),
            "p99_us": round(float(np.percentile(us, 99)), 1),
            "max_us": round(float(us.max()), 1),
            "median_pct_of_4ms": round(100 * float(np.median(us)) / TICK_BUDGET_US, 2),
            "ticks": ticks, "load_avg": _load()}


# (label, parent label or None, module path, attribute path): the stages of one
# FlightRunner._tick timed by wrapping them; absent ones are skipped
TICK_STAGES = [
    ("LoopWatchdog.kick", None, "uam_offboard.app.watchdog", "LoopWatchdog.kick"),
    ("TelemetryCache.snapshot", None, "uam_offboard.link.telemetry", "TelemetryCache.snapshot"),
    ("Flight.tick", None, "uam_offboard.flight.core", "Flight.tick"),
    ("observe", "Flight.tick", "uam_offboard.flight.core", "observe"),
    ("Sequencer.step", "Flight.tick", "uam_offboard.flight.sequencer", "Sequencer.step"),
    ("reference r(t)", "Flight.tick", "uam_offboard.flight.sequencer", "TrackRef.at"),
    ("state_from_telemetry", "Flight.tick", "uam_offboard.flight.core",
     "state_from_telemetry"),
    ("OffboardControl.step", "Flight.tick", "uam_offboard.flight.setpoint",
     "OffboardControl.step"),
    ("UamController.step", "OffboardControl.step", "uam_offboard.control.controller",
     "UamController.step"),
    ("UamController.step_packed", "OffboardControl.step", "uam_offboard.control.controller",
     "UamController.step_packed"),
    ("attitude_setpoint_ned", "OffboardControl.step", "uam_offboard.flight.setpoint",
     "attitude_setpoint_ned"),
    ("error sample", "Flight.tick", "uam_offboard.flight.core", "Flight._error_sample"),
    ("SafetyMonitor.check", "Flight.tick", "uam_offboard.flight.safety",
     "SafetyMonitor.check"),
    ("VehicleLink.send_attitude", None, "uam_offboard.link.vehicle",
     "VehicleLink.send_attitude"),
    ("TickRecorder.record", None, "uam_offboard.app.tick_io", "TickRecorder.record"),
    ("fill_record", "TickRecorder.record", "uam_offboard.app.tick_io", "fill_record"),
    ("fill_control_terms", "TickRecorder.record", "uam_offboard.app.tick_io",
     "fill_control_terms"),
    ("FlightLog.record", "TickRecorder.record", "uam_offboard.records.flightlog",
     "FlightLog.record"),
    ("update_view (dashboard)", "TickRecorder.record", "uam_offboard.app.tick_io",
     "update_view"),
]


def bench_tick_stages(ticks: int = 4000) -> dict:
    """Where one ``FlightRunner._tick``'s time goes: each stage of TICK_STAGES wrapped
    with a perf_counter_ns timer (the wrappers add ~0.2 us per stage to their parents);
    per stage the median over the ticks of its time in that tick and its share of the
    median tick. ``the rest`` = the tick minus its top-level stages."""
    import importlib
    import resource

    sums: dict[str, np.ndarray] = {}
    cpus: dict[str, np.ndarray] = {}
    k_now = [0]
    patched = []

    def wrap(label, fn):
        acc = sums.setdefault(label, np.zeros(ticks))
        acc_cpu = cpus.setdefault(label, np.zeros(ticks))
        pc, tt = time.perf_counter_ns, time.thread_time_ns

        def timed(*a, **kw):
            c0, t0 = tt(), pc()
            try:
                return fn(*a, **kw)
            finally:
                t1, c1 = pc(), tt()
                acc[k_now[0]] += t1 - t0
                acc_cpu[k_now[0]] += c1 - c0
        return timed

    for label, _parent, modname, attr in TICK_STAGES:
        mod = importlib.import_module(modname)
        owner_name, _, name = attr.rpartition(".")
        owner = getattr(mod, owner_name) if owner_name else mod
        if not hasattr(owner, name):
            continue
        orig = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
        patched.append((owner, name, orig))
        setattr(owner, name, wrap(label, orig))
    total = np.zeros(ticks)
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rig = _RunnerRig(tmp)
            try:
                pc, tt = time.perf_counter_ns, time.thread_time_ns
                ru, who = resource.getrusage, resource.RUSAGE_THREAD
                for i in range(ticks):
                    k_now[0] = i
                    r0, c0, a = ru(who), tt(), pc()
                    rig.tick(i)
                    b, c1, r1 = pc(), tt(), ru(who)
                    total[i] = b - a
                    rows.append((b - a, c1 - c0, r1.ru_nvcsw - r0.ru_nvcsw,
                                 r1.ru_nivcsw - r0.ru_nivcsw))
            finally:
                rig.close()
    finally:
        for owner, name, orig in reversed(patched):
            setattr(owner, name, orig)
    k = ticks // 5
    tick_med = float(np.median(total[k:])) / 1e3
    top = sum(v for lab, v in sums.items()
              if any(lab == s[0] and s[1] is None for s in TICK_STAGES))
    table = {}
    for label, parent, _m, _a in TICK_STAGES:
        if label in sums and sums[label][k:].any():     # (a stage never called: no row)
            med = float(np.median(sums[label][k:])) / 1e3
            table[label] = {"median_us": round(med, 1),
                           "mean_us": round(float(sums[label][k:].mean()) / 1e3, 1),
                           "cpu_mean_us": round(float(cpus[label][k:].mean()) / 1e3, 1),
                           "share_pct": round(100 * med / tick_med, 1),
                           "in": parent or "FlightRunner._tick"}
    rest = float(np.median((total - top)[k:])) / 1e3
    table["the rest (runner glue)"] = {"median_us": round(rest, 1),
                                       "mean_us": round(float((total - top)[k:].mean()) / 1e3,
                                                        1),
                                       "cpu_mean_us": math.nan,
                                       "share_pct": round(100 * rest / tick_med, 1),
                                       "in": "FlightRunner._tick"}
    return {"tick_median_us": round(tick_med, 1), "ticks": ticks, "load_avg": _load(),
            "tick_off_cpu": _off_cpu(rows[k:]), "stages": table}


def bench_flight_tick(ticks: int = 5000) -> dict:
    """``Flight.tick`` alone (the pure flight core: sequencer, state, law, setpoint, errors,
    safety) in the tracking phase at 250 Hz, and the parts of it (medians, us)."""
    from uam_offboard.flight import Flight
    from uam_offboard.flight.core import observe
    from uam_offboard.flight.sequencer import Step, TrackRef
    from uam_offboard.flight.setpoint import state_from_telemetry
    from uam_offboard.link.telemetry import TelemetrySnapshot
    from uam_offboard.mission import load_mission
    from uam_offboard.model.params import UamParams

    m = load_mission(ROOT / "missions" / "polygon_1m8.yaml")
    s = TelemetrySnapshot()
    s.pos_ned_m[:] = (0.01, 0.0, -1.8)
    s.vel_ned_m_s[:] = (0.0, 0.01, 0.0)
    s.q_ned[:] = (1.0, 0.001, 0.0, 0.0)
    s.omega_frd_rad_s[:] = 0.0
    s.age_posvel_s = s.age_attitude_s = s.age_rates_s = s.age_any_s = 0.002
    s.attitude_seq = 1
    f = Flight(m, UamParams.paper(), period_s=0.004, t0_s=0.0)
    f.preflight_done(0.0, TelemetrySnapshot(pos_ned_m=np.zeros(3), vel_ned_m_s=np.zeros(3)),
                     hover_thrust_norm=0.5, thr_mdl_fac=0.0)
    mach = f.machine
    mach.step_, mach.streaming, mach.engaged, mach.adapt = Step.TRACKING, True, True, True
    mach._armed_seen = mach._expect_armed = True
    mach._allowed = frozenset({"OFFBOARD"})
    mach.t_track_s, mach.reference = 0.0, TrackRef(m, 0.0)
    s.armed, s.flight_mode = True, "OFFBOARD"

    def median_us(fn, n):
        x = np.empty(n)
        for i in range(n):
            a = time.perf_counter_ns()
            fn(i)
            x[i] = time.perf_counter_ns() - a
        return round(float(np.median(x[n // 5:])) / 1e3, 1)

    def tick(i):
        t = 0.004 * (i + 1)
        s.t_s, s.posvel_rx_s = t, t - 0.002
        s.posvel_seq += 1
        f.tick(t, s)

    us, cpu = _per_tick(tick, ticks)
    out = {"flight_tick_median_us": round(float(np.median(us)), 1),
           "flight_tick_cpu_median_us": round(float(np.median(cpu)), 1),
           "load_avg": _load()}
    assert not mach.done, mach.end_reason
    ref = m.reference(1.0)
    st = f.state
    out["law_fixed_state_median_us"] = median_us(lambda i: f.control.step(
        1.0, st, ref, 0.004, adapt=True, state_age_s=0.002, max_state_age_s=0.3), ticks)
    out["state_from_telemetry_us"] = median_us(lambda i: state_from_telemetry(
        s, f.home_ned_m, st, ref.arm_rad, ref.arm_rate_rad_s), ticks)
    out["observe_us"] = median_us(lambda i: observe(s, f.home_ned_m, 1.0, (), f.obs), ticks)
    out["sequencer_step_us"] = median_us(lambda i: mach.step(1.0, f.obs), ticks)
    out["reference_us"] = median_us(lambda i: mach.reference.at(1.0), ticks)
    out["safety_check_us"] = median_us(lambda i: f.safety.check(
        1.0, age_any_s=0.01, state_age_s=0.01, pos_m=st.pos_m, vel_m_s=st.vel_m_s,
        tilt_deg=1.0, control_valid=True, tracking=True), ticks)
    return out


# the telemetry variants of ``--variant`` (one stream changed at a time; docs/flying.md
# "Telemetry streams"): "unsubscribe" = MAVSDK subscriptions not made (Telemetry method
# suffixes, or mavlink_direct message names); "rates" = SET_MESSAGE_INTERVAL asked after the
# app's own requests ({message id: Hz}, -1 = off); "switch_interval_ms" = sys.setswitchinterval;
# "odometry" = VehicleLink.odometry_via (round 4: "struct" the app's, "telemetry" MAVSDK's
# subscribe_odometry objects, "direct" mavlink_direct's JSON, "off" the two messages)
_MAIN = {"main_requests": True, "arm_from": "NAMED_VALUE_FLOAT", "spin_s": 1e-4, "odometry": "off",
         "rates": {251: 50.0, 250: 20.0, 350: -1.0}}   # NVF 4 x 50 Hz, DEBUG_VECT 5 x 20 Hz,
                                                      # main's 0.1 ms spin


def _with(base: dict, **kw) -> dict:
    out = {**base, **kw}
    out["rates"] = {**base.get("rates", {}), **kw.get("rates", {})}
    out["unsubscribe"] = set(base.get("unsubscribe", ())) | set(kw.get("unsubscribe", ()))
    return out


VARIANTS: dict[str, dict] = {
    "app": {},                                   # this tree as it flies
    "main": _MAIN,                               # the streams and requests of main (8bfafa1)
    # main with one thing changed:
    "main+attitude-5hz": _with(_MAIN, main_requests=False),   # ATTITUDE asked at 5 Hz
    "main+truth-10hz": _with(_MAIN, rates={250: 10.0}),
    "main+truth-off": _with(_MAIN, rates={250: -1.0}, unsubscribe={"DEBUG_VECT"}),
    "main+arm-25hz": _with(_MAIN, rates={251: 25.0}),
    "main+arm-10hz": _with(_MAIN, rates={251: 10.0}),
    "main+arm-array": _with(_MAIN, arm_from="DEBUG_FLOAT_ARRAY",
                            rates={350: 50.0, 251: 10.0}),
    "main+no-arm": _with(_MAIN, rates={251: -1.0}, unsubscribe={"NAMED_VALUE_FLOAT"}),
    "main+no-rates-sub": _with(_MAIN, unsubscribe={"attitude_angular_velocity_body"}),
    "main+odometry-off": _with(_MAIN, rates={331: -1.0}),     # ODOMETRY: sent, unused
    "main+gpi-off": _with(_MAIN, rates={33: -1.0}),           # GLOBAL_POSITION_INT: unused
    "app+switch-0.5ms": {"switch_interval_ms": 0.5},
    # round 4 (branch odometry): the app flies on ODOMETRY read from MAVSDK's C struct
    "app+two-messages": {"odometry": "off"},          # round 3's app: LPN + AQ at the loop rate
    "app+odometry-telemetry": {"odometry": "telemetry"},   # via Telemetry.subscribe_odometry
    "app+odometry-direct": {"odometry": "direct"},         # via mavlink_direct's JSON
}


_VARIED_IDS = (30, 31, 32, 33, 250, 251, 331, 350)   # every id a variant may change


def _side_channels(var: dict):
    """The side channels a variant reads (``arm_from``: the arm's message kind)."""
    from dataclasses import replace

    from uam_offboard.app.options import SIM_SIDE_CHANNELS

    if var.get("arm_from") == "NAMED_VALUE_FLOAT":
        return replace(SIM_SIDE_CHANNELS, arm_array="")
    return SIM_SIDE_CHANNELS


def _no_subscriptions(names: set[str]):
    """Patch MAVSDK's subscribe calls named in ``names`` into no-ops (returns an undo)."""
    from mavsdk.plugins.mavlink_direct import MavlinkDirect
    from mavsdk.plugins.telemetry import Telemetry

    undo = []
    for n in names:
        attr = f"subscribe_{n}"
        if hasattr(Telemetry, attr):
            undo.append((Telemetry, attr, getattr(Telemetry, attr)))
            setattr(Telemetry, attr, lambda self, *a, **k: None)
    direct = {n for n in names if n.isupper()}
    if direct:
        orig = MavlinkDirect.subscribe_message
        undo.append((MavlinkDirect, "subscribe_message", orig))

        def sub(self, name, cb, ud=None, _orig=orig):
            return None if name in direct else _orig(self, name, cb, ud)
        MavlinkDirect.subscribe_message = sub

    def restore():
        for owner, attr, fn in reversed(undo):
            setattr(owner, attr, fn)
    return restore


def _loop_options(timer: str | None, tick_from: str | None):
    """``--timer`` / ``--tick-from``: the runner's timer (``runner.TIMER``) and how its tick
    is called (``iterator``: ``Ticker.run`` replaced by ``Ticker.run_iterating``, a future
    per tick), for comparing the loop's variants in one tree; returns an undo."""
    undo = []
    if timer is not None:
        import uam_offboard.app.runner as rm

        if not hasattr(rm, "TIMER"):
            raise SystemExit("--timer: this tree's runner has no timer choice (it has the "
                             "timer thread)")
        undo.append((rm, "TIMER", rm.TIMER))
        rm.TIMER = timer
    if tick_from == "iterator":
        from uam_offboard.app.ticker import Ticker

        if not hasattr(Ticker, "run_iterating"):
            raise SystemExit("--tick-from: this tree's runner iterates already")

        async def run(self, on_tick):
            await self.run_iterating(on_tick)
        run._bench_iterating = True
        undo.append((Ticker, "run", Ticker.run))
        Ticker.run = run

    def restore():
        for owner, attr, v in reversed(undo):
            setattr(owner, attr, v)
    return restore


def bench_app_loop(rate_hz: float = 250.0, seconds: float = 20.0, *,
                   precise: bool = True, spin_s: float | None = None,
                   variant: str = "app", timer: str | None = None,
                   tick_from: str | None = None, census: bool = False) -> dict:
    """A real flight against the sim; figures over the tracking phase. ``variant``: one of
    :data:`VARIANTS` (the app as it is, or one telemetry stream changed); ``timer``,
    ``tick_from``: :func:`_loop_options`; ``census``: count what the loop runs
    (:class:`_LoopCensus`)."""
    undo_loop = _loop_options(timer, tick_from)
    try:
        return _bench_app_loop_variant(rate_hz, seconds, precise=precise, spin_s=spin_s,
                                       variant=variant, census=census)
    finally:
        undo_loop()


def _bench_app_loop_variant(rate_hz, seconds, *, precise, spin_s, variant, census) -> dict:
    var = VARIANTS[variant]
    restore = _no_subscriptions(set(var.get("unsubscribe", ())))
    if var.get("main_requests"):
        import uam_offboard.link.vehicle as lv

        real_requests = lv.stream_requests
        lv.stream_requests = lambda hz, sc=None, **kw: [r for r in real_requests(hz, sc, **kw)
                                                       if r.name != "ATTITUDE"]
        undo_sub = restore

        def restore():
            lv.stream_requests = real_requests
            undo_sub()
    old_si = sys.getswitchinterval()
    if "switch_interval_ms" in var:
        sys.setswitchinterval(var["switch_interval_ms"] * 1e-3)
    try:
        if spin_s is None:
            spin_s = var.get("spin_s")
        return _bench_app_loop(rate_hz, seconds, precise=precise, spin_s=spin_s, var=var,
                               variant=variant, census=census)
    finally:
        restore()
        sys.setswitchinterval(old_si)


class _LoopCensus:
    """What the event loop runs, counted (``--loop-census``; it costs the loop ~1 us a
    callback, so not in the timed runs): ``_run_once`` iterations, selector waits and the
    callbacks run (``Handle._run``, by the callback's name)."""

    def __init__(self):
        import asyncio.base_events as be
        import asyncio.events as ev
        import selectors

        self.counts: dict[str, int] = {}
        self._undo = []
        c = self.counts

        def counting(owner, attr, key=None):
            orig = getattr(owner, attr)

            def f(obj, *a, _orig=orig, _key=key, **k):
                name = _key
                if name is None:                      # a Handle: name its callback
                    cb = obj._callback
                    name = getattr(cb, "__qualname__", None) or type(cb).__name__
                c[name] = c.get(name, 0) + 1
                return _orig(obj, *a, **k)
            setattr(owner, attr, f)
            self._undo.append((owner, attr, orig))

        counting(be.BaseEventLoop, "_run_once", "(loop iteration: _run_once)")
        for sel in ("EpollSelector", "SelectSelector", "PollSelector"):
            if hasattr(selectors, sel):
                counting(getattr(selectors, sel), "select", "(selector wait: select)")
        counting(ev.Handle, "_run")

    def snapshot(self) -> dict[str, int]:
        return dict(self.counts)

    def close(self) -> None:
        for owner, attr, orig in reversed(self._undo):
            setattr(owner, attr, orig)


def _bench_app_loop(rate_hz, seconds, *, precise, spin_s, var, variant, census=False) -> dict:
    from uam_offboard.records import Phase

    marks = {}
    # the loop thread's CPU between ticks: from the end of the tick hook (the last thing
    # of a tick's work but the ticker's done()) to the start of the next tick's _tick -
    # the ticker, the event loop, the wake-up (what `--loop-census` counts)
    between: list[int] = []
    end_ns = [0]
    loop_census = _LoopCensus() if census else None

    def hook(runner, t_s):
        if runner.phase == Phase.TRACKING:
            if "cpu0" not in marks:
                marks.update(cpu0=time.process_time(), wall0=time.monotonic(),
                             k0=runner.ticker.stats.ticks, ov0=runner.ticker.stats.overruns,
                             threads0=_thread_cpu(), kt0=runner.ticker.stats.ticks)
                if loop_census is not None:
                    marks["census0"] = loop_census.snapshot()
            marks.update(cpu1=time.process_time(), wall1=time.monotonic(),
                         k1=runner.ticker.stats.ticks, ov1=runner.ticker.stats.overruns)
            if loop_census is not None:
                marks["census1"] = loop_census.snapshot()
            if runner.ticker.stats.ticks % 250 == 0:   # once a second: /proc reads cost
                marks["threads1"] = _thread_cpu()
                marks["wall_threads1"] = time.monotonic()
                marks["kt1"] = runner.ticker.stats.ticks
            end_ns[0] = time.thread_time_ns()
        else:
            end_ns[0] = 0

    with _hover_flight(seconds, rate_hz, tick_hook=hook, precise_timer=precise,
                       spin_s=spin_s) as runner:
        sends = []
        real_send = runner.link.send_attitude

        def timed_send(*a, _pc=time.perf_counter_ns, _tt=time.thread_time_ns):
            c0, w0 = _tt(), _pc()
            ok = real_send(*a)
            sends.append((_pc() - w0, _tt() - c0))
            return ok

        runner.link.send_attitude = timed_send
        runner.link.odometry_via = var.get("odometry", runner.link.odometry_via)
        runner.cache.set_side_channels(_side_channels(var))
        extra_rates = var.get("rates", {})
        real_set_rates = runner.link.set_rates

        async def set_rates(hz, _real=real_set_rates):
            out = await _real(hz)
            for msg_id, r in extra_rates.items():
                ok, why = await runner.link.request_message_rate(msg_id, r)
                assert ok, f"variant {variant}: message {msg_id} at {r} Hz: {why}"
            return out

        runner.link.set_rates = set_rates
        # each tick's wall time, thread CPU time and context switches (getrusage of the
        # loop thread): off-CPU time with a voluntary switch = it waited (the GIL, a
        # lock); with an involuntary one = preempted (other processes, the host)
        import resource

        tick_rows = []
        between_us: list[tuple] = []     # (user s, system s, vol., invol. switches)
        prev_ru: list = []
        real_tick = runner._tick

        def timed_tick(tk, _pc=time.perf_counter_ns, _tt=time.thread_time_ns,
                       _ru=resource.getrusage, _who=resource.RUSAGE_THREAD):
            if end_ns[0]:
                between.append(_tt() - end_ns[0])
            r0, c0, w0 = _ru(_who), _tt(), _pc()
            if end_ns[0] and prev_ru:     # user / system split since the last tick
                p = prev_ru[0]
                between_us.append((r0.ru_utime - p.ru_utime, r0.ru_stime - p.ru_stime,
                                   r0.ru_nvcsw - p.ru_nvcsw, r0.ru_nivcsw - p.ru_nivcsw))
            real_tick(tk)
            w1, c1, r1 = _pc(), _tt(), _ru(_who)
            prev_ru[:] = [r1]
            if runner.phase == Phase.TRACKING:
                tick_rows.append((w1 - w0, c1 - c0, r1.ru_nvcsw - r0.ru_nvcsw,
                                  r1.ru_nivcsw - r0.ru_nivcsw))

        runner._tick = timed_tick
        import gc

        gc_pauses: dict[int, list] = {0: [], 1: [], 2: []}
        gc_t0 = [0.0]

        def gc_cb(phase, info, _pc=time.perf_counter):
            if phase == "start":
                gc_t0[0] = _pc()
            else:
                gc_pauses[info["generation"]].append(_pc() - gc_t0[0])

        gc.callbacks.append(gc_cb)
        cb_calls: dict[str, list] = {}

        def counted(name, fn, _tt=time.thread_time_ns):
            acc = cb_calls.setdefault(name, [0, 0])

            def cb(*a):
                c0 = _tt()
                try:
                    return fn(*a)
                finally:
                    acc[0] += 1
                    acc[1] += _tt() - c0
            return cb

        cache = runner.cache       # MAVSDK's callbacks into the cache (subscribed at connect)
        for name in [n for n in dir(cache) if n.startswith("on_")]:
            setattr(cache, name, counted(name, getattr(cache, name)))
        t_cb0 = time.monotonic()
        try:
            summary = asyncio.run(runner.run())
        finally:
            gc.callbacks.remove(gc_cb)
            if loop_census is not None:
                loop_census.close()
        cb_wall = time.monotonic() - t_cb0
        st = runner.ticker.stats
        k0, k1 = marks["k0"], marks["k1"]
        idx = np.arange(k0, k1) % st.capacity
        lat = st.lateness_s[idx] * 1e3
        comp = st.compute_s[idx] * 1e3
        comp_cpu = (st.compute_cpu_s[idx] * 1e3 if hasattr(st, "compute_cpu_s")  # (older
                    else np.full(idx.size, np.nan))                           #  trees)
        send = np.array(sends[len(sends) // 5:] or [(np.nan, np.nan)]) / 1e3
        wall = marks["wall1"] - marks["wall0"]
        t0, t1 = marks["threads0"], marks.get("threads1", marks["threads0"])
        wall_t = marks.get("wall_threads1", marks["wall0"]) - marks["wall0"]
        by_thread: dict[str, float] = {}
        for tid, (name, cpu) in t1.items():
            d = cpu - t0.get(tid, (name, 0.0))[1]
            by_thread[name] = by_thread.get(name, 0.0) + d
        threads = {n: round(100.0 * v / wall_t, 1) for n, v in
                   sorted(by_thread.items(), key=lambda kv: -kv[1]) if wall_t > 0 and v > 0}
        n_t = marks.get("kt1", marks["kt0"]) - marks["kt0"]
        loop_us = (1e6 * by_thread.get("MainThread", 0.0) / n_t) if n_t > 0 else math.nan
        btw = np.array(between[len(between) // 10:] or [np.nan]) / 1e3
        bus = np.array(between_us[len(between_us) // 10:] or [(np.nan,) * 4])
        per_tick_census = {}
        if loop_census is not None and "census1" in marks:
            c0, c1 = marks["census0"], marks["census1"]
            nk = marks["k1"] - marks["k0"]
            per_tick_census = {k: round((v - c0.get(k, 0)) / nk, 3) for k, v in
                               sorted(c1.items(), key=lambda kv: -(kv[1] - c0.get(kv[0], 0)))
                               if v - c0.get(k, 0) > 0}
        tk = runner.ticker
        return {
            "variant": variant,
            "rate_target_hz": rate_hz,
            "rate_hz": round((k1 - k0 - 1) / wall, 2) if wall > 0 else math.nan,
            "p50_lateness_ms": round(float(np.percentile(lat, 50)), 3),
            "p99_jitter_ms": round(float(np.percentile(lat, 99)), 3),
            "p999_lateness_ms": round(float(np.percentile(lat, 99.9)), 2),
            "max_lateness_ms": round(float(lat.max()), 2),
            "overruns": int(marks["ov1"] - marks["ov0"]),
            "compute_median_ms": round(float(np.median(comp)), 3),
            "compute_p99_ms": round(float(np.percentile(comp, 99)), 3),
            "compute_cpu_median_ms": round(float(np.median(comp_cpu)), 3),
            "compute_cpu_p99_ms": round(float(np.percentile(comp_cpu, 99)), 3),
            "send_attitude_median_us": round(float(np.median(send[:, 0])), 1),
            "send_attitude_cpu_median_us": round(float(np.median(send[:, 1])), 1),
            "spin_ms": runner.ticker.spin_s * 1e3,
            "timer": getattr(tk, "timer", "thread" if tk.precise else "coarse"),
            "tick_from": _tick_from(tk),
            "loop_thread_cpu_per_tick_us": round(loop_us, 1),
            "between_ticks_cpu_us": {"median": round(float(np.median(btw)), 1),
                                     "mean": round(float(np.mean(btw)), 1),
                                     "p90": round(float(np.percentile(btw, 90)), 1),
                                     # getrusage's split (tick-sampled: a mean's split)
                                     "user_mean": round(1e6 * float(bus[:, 0].mean()), 1),
                                     "system_mean": round(1e6 * float(bus[:, 1].mean()), 1),
                                     "voluntary_switches": round(float(bus[:, 2].mean()), 2),
                                     "involuntary_switches": round(float(bus[:, 3].mean()),
                                                                   2)},
            "loop_census_per_tick": per_tick_census,
            "gc_passes_by_generation": [len(gc_pauses[g]) for g in range(3)],
            "gc_longest_pause_ms": round(1e3 * max((max(v) for v in gc_pauses.values() if v),
                                                   default=0.0), 2),
            "telemetry_callbacks_per_s": {n[3:]: round(v[0] / cb_wall) for n, v in
                                          sorted(cb_calls.items()) if v[0]},
            "telemetry_callbacks_cpu_pct": round(100.0 * sum(v[1] for v in cb_calls.values())
                                                 / 1e9 / cb_wall, 2),
            "tick_off_cpu": _off_cpu(tick_rows),
            "streams_asked": dict(runner.link.stream_results),
            "state_source": runner.cache.state_source,
            "cpu_pct_one_core": round(100.0 * (marks["cpu1"] - marks["cpu0"]) / wall, 1),
            "cpu_pct_by_thread": threads,
            "tracking_s": round(wall, 1),
            "load_avg": _load(),
            "completed": summary["completed"],
            "mean_abs_error_mm": [round(1e3 * e, 2) for e in summary["mean_abs_error_m"]],
        }


def _tick_from(ticker) -> str:
    """How the tree's runner calls its tick: "callback" (straight from the timerfd's
    reader callback), "iterator" (``async for`` / a future per tick)."""
    run = type(ticker).__dict__.get("run")
    if run is None or getattr(ticker, "timer", "") != "timerfd":
        return "iterator"
    return "iterator" if getattr(run, "_bench_iterating", False) else "callback"


def bench_telemetry_cost(variants=("app",), seconds: float = 8.0, rate_hz: float = 250.0,
                         repeats: int = 2) -> dict:
    """What receiving the telemetry costs, stream by stream, with no control loop: the app's
    link connected to the sim (on the ground, the streams asked as for a ``rate_hz``
    flight), then ``seconds`` of listening; per variant (:data:`VARIANTS`, interleaved over
    ``repeats``) the process's CPU as % of one core, by thread, and the callbacks a second.
    The sim runs in its own process and is not counted."""
    from uam_offboard.link import VehicleLink
    from uam_offboard.sim.launch import free_udp_port, run_sim_process

    async def listen(port: int, var: dict) -> dict:
        link = VehicleLink(f"udpin://127.0.0.1:{port}", odometry=var.get("odometry", "struct"))
        link.cache.set_side_channels(_side_channels(var))
        calls: dict[str, int] = {}

        def counted(name, fn):
            def cb(*a):
                calls[name] = calls.get(name, 0) + 1
                return fn(*a)
            return cb

        c = link.cache
        for name in [n for n in dir(c) if n.startswith("on_")]:
            setattr(c, name, counted(name[3:], getattr(c, name)))
        await link.connect(10.0)
        for msg_id in _VARIED_IDS:     # the sim keeps a link's rates: back to its defaults
            await link.request_message_rate(msg_id, 0.0)
        if not var.get("main_requests"):
            await link.set_rates(rate_hz)
        else:
            for msg_id in (32, 31):
                await link.request_message_rate(msg_id, rate_hz)
        for msg_id, r in var.get("rates", {}).items():
            ok, why = await link.request_message_rate(msg_id, r)
            assert ok, why
        await asyncio.sleep(1.0)
        calls.clear()
        th0, c0, w0 = _thread_user_sys(), time.process_time(), time.monotonic()
        await asyncio.sleep(seconds)
        th1, c1, w1 = _thread_user_sys(), time.process_time(), time.monotonic()
        await link.close()
        wall = w1 - w0
        # each thread's user / system CPU (% of a core), the busiest first; MAVSDK's C++
        # threads all carry the process's name ("python"): told apart by their rank
        rows = sorted(((name, u - th0.get(tid, (name, 0.0, 0.0))[1],
                        k - th0.get(tid, (name, 0.0, 0.0))[2])
                       for tid, (name, u, k) in th1.items()), key=lambda r: -(r[1] + r[2]))
        by: dict[str, list] = {}
        for name, u, k in rows:
            if u + k <= 0:
                continue
            i = sum(1 for n in by if n.split("#")[0] == name) + 1
            by[f"{name}#{i}"] = [100.0 * u / wall, 100.0 * k / wall]
        return {"cpu_pct": 100.0 * (c1 - c0) / wall,
                "threads": {n: v[0] + v[1] for n, v in by.items()},
                "threads_user_sys": by,
                "callbacks_per_s": {n: v / wall for n, v in sorted(calls.items())},
                "state_source": link.cache.state_source}

    runs: dict[str, list] = {v: [] for v in variants}
    port, gcs = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs):
        for _ in range(repeats):
            for v in variants:
                var = VARIANTS[v]
                restore = _no_subscriptions(set(var.get("unsubscribe", ())))
                try:
                    runs[v].append(asyncio.run(listen(port, var)))
                finally:
                    restore()
    out = {}
    for v, rs in runs.items():
        cbs = {k: round(float(np.mean([r["callbacks_per_s"].get(k, 0.0) for r in rs])))
               for k in rs[0]["callbacks_per_s"]}
        threads: dict[str, list] = {}
        for r in rs:
            for n, x in r["threads"].items():
                threads.setdefault(n, []).append(x)
        us: dict[str, list] = {}
        for r in rs:
            for n, (u, k) in r["threads_user_sys"].items():
                us.setdefault(n, []).append((u, k))
        out[v] = {"cpu_pct_runs": [round(r["cpu_pct"], 1) for r in rs],
                  "cpu_pct_median": round(float(np.median([r["cpu_pct"] for r in rs])), 1),
                  "threads_pct_median": {n: round(float(np.median(x)), 1) for n, x in
                                         sorted(threads.items(), key=lambda kv: -sum(kv[1]))},
                  "threads_user_sys_pct_median": {
                      n: [round(float(np.median([a for a, _ in x])), 1),
                          round(float(np.median([b for _, b in x])), 1)]
                      for n, x in us.items() if len(x) * 2 > len(rs)},
                  "state_source": sorted({r["state_source"] for r in rs}),
                  "callbacks_per_s": {k: n for k, n in cbs.items() if n},
                  "callbacks_total_per_s": sum(cbs.values())}
    return {"seconds": seconds, "rate_hz": rate_hz, "load_avg": _load(), "variants": out}


def _thread_user_sys() -> dict[int, tuple[str, float, float]]:
    """User and system CPU seconds of every thread of this process, by thread id."""
    import os
    import threading

    names = {t.native_id: t.name for t in threading.enumerate()}
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    base = Path("/proc/self/task")
    try:
        tids = [int(d.name) for d in base.iterdir()]
    except OSError:
        return out
    for tid in tids:
        try:
            stat = (base / str(tid) / "stat").read_text()
            comm = (base / str(tid) / "comm").read_text().strip()
        except OSError:
            continue
        f = stat[stat.rindex(")") + 2:].split()
        out[tid] = (names.get(tid, comm), int(f[11]) / tick, int(f[12]) / tick)
    return out


def bench_callback_python_cost(n: int = 20000) -> dict:
    """The Python share of one telemetry callback, per stream, without sockets: MAVSDK's
    ctypes trampoline builds the Python object from the C struct (``from_c_struct``; the
    ``mavlink_direct`` ones also decode the JSON text), then the cache's callback runs. CPU
    time of this thread, median of ``n`` calls, us. (MAVSDK's C++ part, parsing and the
    JSON it writes for mavlink_direct, is not in it: see ``app_telemetry_cost``.)"""
    import ctypes
    import json as _json

    from mavsdk.plugins.mavlink_direct.mavlink_direct import (
        MavlinkMessage,
        MavlinkMessageCStruct,
    )
    from mavsdk.plugins.telemetry import telemetry as T

    from uam_offboard.app.options import SIM_SIDE_CHANNELS
    from uam_offboard.link.telemetry import TelemetryCache

    c = TelemetryCache(side_channels=SIM_SIDE_CHANNELS)

    def direct(fields: dict) -> MavlinkMessageCStruct:
        cs = MavlinkMessageCStruct()
        cs.message_name = b"X"
        cs.fields_json = _json.dumps(fields).encode()
        return cs

    pv = T.PositionVelocityNedCStruct()
    q = T.QuaternionCStruct(1.0, 0.0, 0.0, 0.0, 0)
    w = T.AngularVelocityBodyCStruct()
    od = T.OdometryCStruct()
    od.pose_covariance.covariance_matrix_size = 21
    od.velocity_covariance.covariance_matrix_size = 21
    cov = (ctypes.c_float * 21)(*([float("nan")] + [0.0] * 20))
    od.pose_covariance.covariance_matrix = cov
    od.velocity_covariance.covariance_matrix = cov
    arm = direct({"message_id": 350, "message_name": "DEBUG_FLOAT_ARRAY", "array_id": 1,
                  "data": [0.5, -0.25, 0.1, 0.0] + [0.0] * 54, "name": "ARM",
                  "time_usec": 123456789})
    nvf = direct({"message_id": 251, "message_name": "NAMED_VALUE_FLOAT",
                  "name": "ARM_Q2", "time_boot_ms": 123456, "value": 0.5})
    dv = direct({"message_id": 250, "message_name": "DEBUG_VECT", "name": "DIST_F",
                 "time_usec": 123456789, "x": 0.1, "y": 0.2, "z": 0.3})
    co = TelemetryCache(side_channels=SIM_SIDE_CHANNELS)
    co.use_odometry()
    od.q.w = 1.0
    od_json = direct({"message_id": 331, "message_name": "ODOMETRY", "child_frame_id": 1,
                      "estimator_type": 8, "frame_id": 1, "pitchspeed": 0.0008,
                      "pose_covariance": [1e-4] + [None] * 20, "q": [1.0, 0.0, 0.0, 0.0],
                      "quality": 0, "reset_counter": 0, "rollspeed": 0.0097,
                      "time_usec": 2363000, "velocity_covariance": [1e-4] + [None] * 20,
                      "vx": 0.0047, "vy": 0.0021, "vz": 0.0106, "x": 0.00047, "y": -0.0021,
                      "yawspeed": -0.0026, "z": 0.00052})
    cases = {
        # round 4: one ODOMETRY callback, the three ways (the ctypes trampoline's by-value
        # copy of the C struct is in the first; MAVSDK's C++ side is in none)
        "odometry: C struct read in the callback (this branch)": lambda: co.on_odometry(
            T.OdometryCStruct.from_buffer_copy(od)),
        "odometry: Telemetry.Odometry objects (subscribe_odometry)": lambda: co.on_odometry(
            T.Odometry.from_c_struct(od)),
        "odometry: mavlink_direct JSON": lambda: co.on_odometry_direct(
            MavlinkMessage.from_c_struct(od_json)),
        "position_velocity_ned": lambda: c.on_position_velocity_ned(
            T.PositionVelocityNed.from_c_struct(pv)),
        "attitude_quaternion": lambda: c.on_attitude_quaternion(T.Quaternion.from_c_struct(q)),
        "attitude_angular_velocity_body": lambda: c.on_angular_velocity_body(
            T.AngularVelocityBody.from_c_struct(w)),
        "DEBUG_FLOAT_ARRAY arm (mavlink_direct)": lambda: c.on_debug_float_array(
            MavlinkMessage.from_c_struct(arm)),
        "NAMED_VALUE_FLOAT, one name (mavlink_direct)": lambda: c.on_named_value_float(
            MavlinkMessage.from_c_struct(nvf)),
        "DEBUG_VECT, one vector (mavlink_direct)": lambda: c.on_debug_vect(
            MavlinkMessage.from_c_struct(dv)),
    }
    out = {}
    tt = time.thread_time_ns
    for name, fn in cases.items():
        x = np.empty(n)
        for i in range(n):
            a = tt()
            fn()
            x[i] = tt() - a
        out[name] = round(float(np.median(x[n // 5:])) / 1e3, 2)
    return {"python_us_per_callback": out, "load_avg": _load()}


def _off_cpu(rows) -> dict:
    """Where a tick's wall time beyond its CPU time went (``rows``: wall ns, CPU ns,
    voluntary, involuntary switches per tick): the share of ticks that waited (a voluntary
    switch: the GIL or a lock) or were preempted (involuntary only), and the mean us each
    kind adds to the tick's mean."""
    if not rows:
        return {}
    a = np.array(rows, dtype=float)
    wall, cpu, vol, inv = a[:, 0] / 1e3, a[:, 1] / 1e3, a[:, 2], a[:, 3]
    off = np.maximum(wall - cpu, 0.0)
    waited, pre = vol > 0, (vol == 0) & (inv > 0)
    n = len(a)
    return {"ticks": n, "wall_median_us": round(float(np.median(wall)), 1),
            "wall_mean_us": round(float(wall.mean()), 1),
            "cpu_median_us": round(float(np.median(cpu)), 1),
            "cpu_mean_us": round(float(cpu.mean()), 1),
            "waited_pct_of_ticks": round(100.0 * waited.sum() / n, 2),
            "waited_adds_to_mean_us": round(float(off[waited].sum()) / n, 1),
            "waited_median_us": round(float(np.median(off[waited])), 1) if waited.any() else 0.0,
            "preempted_pct_of_ticks": round(100.0 * pre.sum() / n, 2),
            "preempted_adds_to_mean_us": round(float(off[pre].sum()) / n, 1),
            "other_off_cpu_adds_to_mean_us": round(float(off[~waited & ~pre].sum()) / n, 1)}


def _thread_cpu() -> dict[int, tuple[str, float]]:
    """CPU seconds (user + system) of every thread of this process, by thread id, with a
    name: the Python thread's name where there is one, else the kernel's (MAVSDK's)."""
    import os
    import threading

    names = {t.native_id: t.name for t in threading.enumerate()}
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    base = Path("/proc/self/task")
    try:
        tids = [int(d.name) for d in base.iterdir()]
    except OSError:
        return out
    for tid in tids:
        try:
            stat = (base / str(tid) / "stat").read_text()
            comm = (base / str(tid) / "comm").read_text().strip()
        except OSError:
            continue
        f = stat[stat.rindex(")") + 2:].split()
        out[tid] = (names.get(tid, comm), (int(f[11]) + int(f[12])) / tick)
    return out


def bench_app_flight_bare(rate_hz: float = 250.0, seconds: float = 20.0) -> dict:
    """The flight as ``fly`` flies it, with no instrument inside: the same runner, mission
    and sim as ``app_loop_*`` but no tick hook, no wrapped send, tick or callback, no GC
    callback (those cost the loop thread ~1 point of a core at 250 Hz). A watcher thread
    polls the runner's phase every 50 ms (one attribute read) and reads every thread's CPU
    from ``/proc/self/task`` over the tracking phase (from 1 s after it starts, for
    ``seconds - 2`` s), its own thread left out. The loop figures are the summary's."""
    import threading

    from uam_offboard.app.runner import FlightRunner
    from uam_offboard.records import Phase

    window_s = max(seconds - 2.0, 1.0)
    got: dict = {}

    def watch(runner: FlightRunner, stop: threading.Event) -> None:
        me = threading.get_native_id()
        while not stop.wait(0.05) and runner.phase != Phase.TRACKING:
            pass
        if stop.wait(1.0):
            return
        a, w0 = _thread_cpu(), time.monotonic()
        if stop.wait(window_s):
            return
        b, w1 = _thread_cpu(), time.monotonic()
        got["phase_at_end"] = runner.phase.name
        got["wall_s"] = w1 - w0
        got["by_thread"] = {}
        for tid, (name, cpu) in b.items():
            if tid != me:
                d = cpu - a.get(tid, (name, 0.0))[1]
                got["by_thread"][name] = got["by_thread"].get(name, 0.0) + d

    with _hover_flight(seconds, rate_hz) as runner:
        stop = threading.Event()
        th = threading.Thread(target=watch, args=(runner, stop), name="bench-watch",
                              daemon=True)
        th.start()
        try:
            summary = asyncio.run(runner.run())
        finally:
            stop.set()
            th.join(5.0)
    if "by_thread" not in got:
        raise RuntimeError("bench_app_flight_bare: the flight ended before the window did "
                           f"(exit {summary.get('exit_code')}, {summary.get('end_kind')})")
    wall = got["wall_s"]
    threads = {n: round(100.0 * v / wall, 1) for n, v in
               sorted(got["by_thread"].items(), key=lambda kv: -kv[1]) if v > 0}
    loop = summary.get("loop", {})
    return {
        "rate_target_hz": rate_hz,
        "cpu_pct_one_core": round(100.0 * sum(got["by_thread"].values()) / wall, 1),
        "cpu_pct_by_thread": threads,
        "window_s": round(wall, 1),
        "window_in_tracking": got["phase_at_end"] == "TRACKING",
        "rate_hz": round(loop.get("rate_hz", math.nan), 2),
        "p99_jitter_ms": round(loop.get("p99_jitter_ms", math.nan), 3),
        "overruns": loop.get("overruns"),
        "median_compute_cpu_ms": round(loop.get("median_compute_cpu_ms", math.nan), 3),
        "load_avg": _load(),
        "completed": summary["completed"],
        "mean_abs_error_mm": [round(1e3 * e, 2) for e in summary["mean_abs_error_m"]],
    }


def bench_machine_ticks(rate_hz: float = 250.0, seconds: float = 5.0) -> dict:
    """The machine's own floor: a bare Ticker loop (no work, no app) at that rate."""
    from uam_offboard.app.ticker import Ticker

    async def run() -> Ticker:
        tk = Ticker(rate_hz)
        n = int(rate_hz * seconds)
        async for tick in tk:
            tk.done()
            if tick.index >= n:
                break
        tk.close()
        return tk

    st = asyncio.run(run()).stats
    n = min(st.ticks, st.capacity)
    lat = st.lateness_s[:n] * 1e3
    return {"rate_target_hz": rate_hz, "p50_lateness_ms": round(float(np.median(lat)), 3),
            "p99_lateness_ms": round(float(np.percentile(lat, 99)), 3),
            "max_lateness_ms": round(float(lat.max()), 2), "overruns": st.overruns,
            "load_avg": _load()}


def bench_machine_gaps(seconds: float = 3.0) -> dict:
    """The machine's own floor without any timer: a busy loop reading the clock. Every gap
    between two reads above 0.5 ms is time the process was not running (a VM's vCPU
    preempted by its host, or the scheduler): no wake-up strategy can beat it."""
    gaps = []
    t_end = time.monotonic() + seconds
    last = time.monotonic()
    while True:
        now = time.monotonic()
        if now - last > 5e-4:
            gaps.append(now - last)
        last = now
        if now >= t_end:
            break
    g = np.array(gaps) * 1e3 if gaps else np.zeros(1)
    return {"gaps_over_0_5ms": len(gaps), "lost_pct": round(100 * float(g.sum()) / (
        1e3 * seconds), 2) if gaps else 0.0, "largest_gap_ms": round(float(g.max()), 2)}


_WAITS = ("pthread_cond_wait", "pthread_cond_timedwait", "epoll_wait", "sem_wait",
          "sem_timedwait", "clock_nanosleep", "futex_wait", "__futex", "poll (", "select (")
# (part, the functions that put a sample in it): a sample goes to the part of its innermost
# frame named here ("X." = every method of X)
_SPLIT = (
    ("the tick (FlightRunner._tick)", ("FlightRunner._tick",)),
    ("the bench's tick hook and wrappers", ("_bench_app_loop.<locals>.hook",
                                            "_bench_app_loop.<locals>.timed_tick",
                                            "_bench_app_loop.<locals>.timed_send",
                                            "_bench_app_loop.<locals>.counted.<locals>.cb")),
    ("the runner's glue around the tick", ("FlightRunner._on_tick", "FlightRunner._ticks")),
    ("the ticker (Ticker._begin/done/__anext__, the timer's callback)", ("Ticker.",
                                                                        "_TimerFd.",
                                                                        "_Alarm.")),
    ("the alarm's wake-up (_read_from_self, _wake)", ("_wake",
                                                      "BaseSelectorEventLoop._read_from_self",
                                                      "BaseSelectorEventLoop._process_self_data")),
    ("the selector (epoll_wait's CPU, _process_events)", ("EpollSelector.select",
                                                          "BaseSelectorEventLoop._process_events",
                                                          "select_epoll_poll")),
    ("other (pre-flight, connect, warm-up, shutdown)", (
        "FlightRunner._warm_up", "FlightRunner._preflight", "FlightRunner._after_preflight",
        "FlightRunner.summary", "FlightRunner._shutdown", "FlightRunner.run",
        "VehicleLink.connect", "VehicleLink._make_plugins", "VehicleLink.close")),
    ("the runner's other callbacks and tasks", ("FlightRunner.", "VehicleLink.")),
    ("asyncio's own loop (_run_once, Handle._run, task steps)", (
        "BaseEventLoop._run_once", "Handle._run", "task_step", "task_step_impl",
        "TaskStepMethWrapper_call", "task_wakeup", "future_schedule_callbacks")),
)


_SPLIT_ANY = 2   # the first parts of _SPLIT take a sample from any frame (the tick's
                 # own calls - send_attitude, the hook's - belong to the tick, the hook)


def _split_part(frames: list[str]) -> str | None:
    names = [f.split(" (")[0] for f in frames]
    for label, keys in _SPLIT[:_SPLIT_ANY]:
        if any(n in keys for n in names):
            return label
    for f in reversed(frames):
        name = f.split(" (")[0]
        for label, keys in _SPLIT:
            for key in keys:
                if name == key or (key.endswith(".") and name.startswith(key)):
                    return label
    return None


def profile_split(path: str) -> dict:
    """The loop thread's samples of a py-spy raw profile (``py-spy record --native
    --threads --format raw``) split into :data:`_SPLIT`'s parts: on-CPU samples only
    (a stack ending in a wait - the GIL's condition variable, epoll, a sleep - is counted
    apart, py-spy's idle filter misses some of those), within the event loop's run."""
    parts: dict[str, int] = {}
    waiting = total = 0
    for line in Path(path).read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")
        if "MainThread" not in frames[0]:
            continue
        try:
            i = next(j for j, f in enumerate(frames) if "run_until_complete" in f)
        except StopIteration:
            continue
        k = int(n)
        if any(w in f for f in frames[-4:] for w in _WAITS):
            waiting += k
            continue
        total += k
        label = _split_part(frames[i:]) or "other (pre-flight, connect, warm-up, shutdown)"
        parts[label] = parts.get(label, 0) + k
    return {"file": path, "on_cpu_samples": total, "waiting_samples": waiting,
            "split_pct": {k: round(100.0 * v / total, 1) for k, v in
                          sorted(parts.items(), key=lambda kv: -kv[1])} if total else {}}


BENCHES = {
    "app_machine_gaps": bench_machine_gaps,
    "app_machine_ticks_250hz": bench_machine_ticks,
    "app_flight_tick": bench_flight_tick,
    "app_tick": bench_app_tick,
    "app_tick_stages": bench_tick_stages,
    "app_loop_250hz": lambda: bench_app_loop(250.0),
    "app_loop_100hz": lambda: bench_app_loop(100.0),
    "app_flight_250hz_bare": lambda: bench_app_flight_bare(250.0),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Timing and CPU of the flying app's loop.")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-flight", action="store_true",
                    help="in-process benches only (no real-time flight against the sim)")
    ap.add_argument("--rate", type=float, default=250.0, help="loop rate of the flight (Hz)")
    ap.add_argument("--seconds", type=float, default=20.0, help="tracking time of the flight")
    ap.add_argument("--ticks", type=int, default=5000, help="ticks of app_tick")
    ap.add_argument("--spin-ms", type=float, default=None,
                    help="busy-wait this long before each tick on the loop thread (default: "
                         "the app's, 0.1 ms at >= 200 Hz)")
    ap.add_argument("--variant", default="app", choices=sorted(VARIANTS),
                    help="the flight with one telemetry stream changed (VARIANTS)")
    ap.add_argument("--flight-only", action="store_true", help="only the flights")
    ap.add_argument("--bare-only", action="store_true",
                    help="of the flights only the bare one (app_flight_*_bare: the CPU "
                         "target's figure, no instrument inside)")
    ap.add_argument("--telemetry", nargs="*", metavar="VARIANT",
                    help="only the telemetry cost with no loop (bench_telemetry_cost), for "
                         "these variants (none given: all)")
    ap.add_argument("--repeats", type=int, default=2, help="repeats of --telemetry")
    ap.add_argument("--callbacks", action="store_true",
                    help="only the Python cost of one callback per stream")
    ap.add_argument("--coarse-timer", action="store_true",
                    help="wait with asyncio.sleep only (no microsecond timer)")
    ap.add_argument("--timer", choices=("auto", "timerfd", "thread"), default=None,
                    help="the flight's microsecond timer (default: the runner's, auto)")
    ap.add_argument("--tick-from", choices=("callback", "iterator"), default=None,
                    help="call the flight's tick from the timer's callback (the runner's "
                         "default) or through async for (a future per tick)")
    ap.add_argument("--loop-census", action="store_true",
                    help="count the event loop's iterations and callbacks per tick in the "
                         "flight (costs ~1 us a callback: not for the CPU figures)")
    ap.add_argument("--profile-split", metavar="RAW",
                    help="only: split a py-spy raw profile of a flight (py-spy record "
                         "--native --threads --format raw) into the loop thread's parts")
    args = ap.parse_args(argv)
    if args.profile_split:
        print(json.dumps({"profile_split": profile_split(args.profile_split)}, indent=2))
        return 0
    if args.callbacks:
        print(json.dumps({"app_callback_python_cost": bench_callback_python_cost()},
                         indent=2))
        return 0
    if args.telemetry is not None:
        names = args.telemetry or [v for v in VARIANTS if "switch" not in v]
        res = {"app_telemetry_cost": bench_telemetry_cost(names, args.seconds, args.rate,
                                                          args.repeats)}
        print(json.dumps(res, indent=2))
        return 0
    res = {"app_machine_gaps": bench_machine_gaps(),
           "app_machine_ticks": bench_machine_ticks(args.rate)}
    if not args.flight_only:
        res.update(app_flight_tick=bench_flight_tick(args.ticks),
                   app_tick=bench_app_tick(args.ticks),
                   app_tick_stages=bench_tick_stages(min(args.ticks, 4000)))
    if not args.no_flight:
        # the target's figure (no instrument inside), then the instrumented flight's
        # breakdown (its hooks cost ~1 point of a core at 250 Hz)
        res[f"app_flight_{args.rate:g}hz_bare"] = bench_app_flight_bare(args.rate,
                                                                         args.seconds)
    if not args.no_flight and not args.bare_only:
        res[f"app_loop_{args.rate:g}hz"] = bench_app_loop(
            args.rate, args.seconds, precise=not args.coarse_timer,
            spin_s=None if args.spin_ms is None else args.spin_ms * 1e-3,
            variant=args.variant, timer=args.timer, tick_from=args.tick_from,
            census=args.loop_census)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for name, figs in res.items():
            print(f"{name}:")
            for k, v in figs.items():
                if k == "stages":
                    print(f"  {'stage':<30} {'in':<22} {'median_us':>9} {'mean_us':>8} "
                          f"{'cpu_mean':>8} {'share_%':>7}")
                    for lab, row in v.items():
                        print(f"  {lab:<30} {row['in']:<22} {row['median_us']:>9} "
                              f"{row['mean_us']:>8} {row['cpu_mean_us']:>8} "
                              f"{row['share_pct']:>7}")
                else:
                    print(f"  {k:<24} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
