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

    python tools/bench_app.py [--json] [--seconds 20] [--rate 250] [--ticks 5000] [--spin-ms 0.1]
                              [--no-flight]
    python tools/bench.py --only app
"""

from __future__ import annotations

import argparse
import asyncio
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

    sums: dict[str, np.ndarray] = {}
    k_now = [0]
    patched = []

    def wrap(label, fn):
        acc = sums.setdefault(label, np.zeros(ticks))
        pc = time.perf_counter_ns

        def timed(*a, **kw):
            t0 = pc()
            try:
                return fn(*a, **kw)
            finally:
                acc[k_now[0]] += pc() - t0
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
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rig = _RunnerRig(tmp)
            try:
                pc = time.perf_counter_ns
                for i in range(ticks):
                    k_now[0] = i
                    a = pc()
                    rig.tick(i)
                    total[i] = pc() - a
            finally:
                rig.close()
    finally:
        for owner, name, orig in reversed(patched):
            setattr(owner, name, orig)
    k = ticks // 5
    tick_med = float(np.median(total[k:])) / 1e3
    top = sum(v for lab, v in sums.items()
              if any(lab == s[0] and s[1] is None for s in TICK_STAGES))
    rows = {}
    for label, parent, _m, _a in TICK_STAGES:
        if label in sums and sums[label][k:].any():     # (a stage never called: no row)
            med = float(np.median(sums[label][k:])) / 1e3
            rows[label] = {"median_us": round(med, 1),
                           "mean_us": round(float(sums[label][k:].mean()) / 1e3, 1),
                           "share_pct": round(100 * med / tick_med, 1),
                           "in": parent or "FlightRunner._tick"}
    rest = float(np.median((total - top)[k:])) / 1e3
    rows["the rest (runner glue)"] = {"median_us": round(rest, 1),
                                      "mean_us": round(float((total - top)[k:].mean()) / 1e3,
                                                       1),
                                      "share_pct": round(100 * rest / tick_med, 1),
                                      "in": "FlightRunner._tick"}
    return {"tick_median_us": round(tick_med, 1), "ticks": ticks, "load_avg": _load(),
            "stages": rows}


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


def bench_app_loop(rate_hz: float = 250.0, seconds: float = 20.0, *,
                   precise: bool = True, spin_s: float | None = None) -> dict:
    """A real flight against the sim; figures over the tracking phase."""
    from uam_offboard.app.runner import FlightRunner, FlyOptions
    from uam_offboard.mission import load_mission
    from uam_offboard.model.params import UamParams
    from uam_offboard.records import Phase
    from uam_offboard.sim.launch import free_udp_port, run_sim_process

    marks = {}

    def hook(runner, t_s):
        if runner.phase == Phase.TRACKING:
            if "cpu0" not in marks:
                marks.update(cpu0=time.process_time(), wall0=time.monotonic(),
                             k0=runner.ticker.stats.ticks, ov0=runner.ticker.stats.overruns,
                             threads0=_thread_cpu())
            marks.update(cpu1=time.process_time(), wall1=time.monotonic(),
                         k1=runner.ticker.stats.ticks, ov1=runner.ticker.stats.overruns)
            if runner.ticker.stats.ticks % 250 == 0:   # once a second: /proc reads cost
                marks["threads1"] = _thread_cpu()
                marks["wall_threads1"] = time.monotonic()

    with tempfile.TemporaryDirectory() as tmp:
        mission = load_mission(_hover_mission(Path(tmp), seconds, rate_hz))
        port, gcs = free_udp_port(), free_udp_port()
        with run_sim_process(offboard_port=port, gcs_port=gcs):
            runner = FlightRunner(mission, FlyOptions(connect=f"udpin://127.0.0.1:{port}",
                                                      log_dir=tmp, quiet=True,
                                                      handle_sigint=False,
                                                      precise_timer=precise,
                                                      spin_s=spin_s),
                                  params=UamParams.paper(), tick_hook=hook)
            sends = []
            real_send = runner.link.send_attitude

            def timed_send(*a, _pc=time.perf_counter_ns, _tt=time.thread_time_ns):
                c0, w0 = _tt(), _pc()
                ok = real_send(*a)
                sends.append((_pc() - w0, _tt() - c0))
                return ok

            runner.link.send_attitude = timed_send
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
        return {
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
            "gc_passes_by_generation": [len(gc_pauses[g]) for g in range(3)],
            "gc_longest_pause_ms": round(1e3 * max((max(v) for v in gc_pauses.values() if v),
                                                   default=0.0), 2),
            "telemetry_callbacks_per_s": {n[3:]: round(v[0] / cb_wall) for n, v in
                                          sorted(cb_calls.items()) if v[0]},
            "telemetry_callbacks_cpu_pct": round(100.0 * sum(v[1] for v in cb_calls.values())
                                                 / 1e9 / cb_wall, 2),
            "cpu_pct_one_core": round(100.0 * (marks["cpu1"] - marks["cpu0"]) / wall, 1),
            "cpu_pct_by_thread": threads,
            "tracking_s": round(wall, 1),
            "load_avg": _load(),
            "completed": summary["completed"],
            "mean_abs_error_mm": [round(1e3 * e, 2) for e in summary["mean_abs_error_m"]],
        }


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


BENCHES = {
    "app_machine_gaps": bench_machine_gaps,
    "app_machine_ticks_250hz": bench_machine_ticks,
    "app_flight_tick": bench_flight_tick,
    "app_tick": bench_app_tick,
    "app_tick_stages": bench_tick_stages,
    "app_loop_250hz": lambda: bench_app_loop(250.0),
    "app_loop_100hz": lambda: bench_app_loop(100.0),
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
    ap.add_argument("--coarse-timer", action="store_true",
                    help="wait with asyncio.sleep only (no microsecond alarm thread)")
    args = ap.parse_args(argv)
    res = {"app_machine_gaps": bench_machine_gaps(),
           "app_machine_ticks": bench_machine_ticks(args.rate),
           "app_flight_tick": bench_flight_tick(args.ticks),
           "app_tick": bench_app_tick(args.ticks),
           "app_tick_stages": bench_tick_stages(min(args.ticks, 4000)),
           }
    if not args.no_flight:
        res[f"app_loop_{args.rate:g}hz"] = bench_app_loop(
            args.rate, args.seconds, precise=not args.coarse_timer,
            spin_s=None if args.spin_ms is None else args.spin_ms * 1e-3)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for name, figs in res.items():
            print(f"{name}:")
            for k, v in figs.items():
                if k == "stages":
                    print(f"  {'stage':<30} {'in':<22} {'median_us':>9} {'mean_us':>8} "
                          f"{'share_%':>7}")
                    for lab, row in v.items():
                        print(f"  {lab:<30} {row['in']:<22} {row['median_us']:>9} "
                              f"{row['mean_us']:>8} {row['share_pct']:>7}")
                else:
                    print(f"  {k:<24} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
