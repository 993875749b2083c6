"""Benchmarks of the campaign machinery (``python tools/bench.py --only campaign``).

- ``campaign_run``: CPU of one polygon run (missions/polygon_1m8.yaml, CNGFTSM, the loop of
  today: app/offline.fly_offline) through the campaign adapter, median of 5, with and
  without the robustness twin's trace; ratio to real time for a 40 s flight; the top of a
  cProfile of one run (where the time goes, for the owners of app/ and sim/).
- ``campaign_stages``: where one run's CPU goes, stage by stage: ``thread_time_ns`` (CPU)
  and ``perf_counter_ns`` (wall, which a loaded host inflates) around the offline loop's
  stages and the flight core's parts (the methods wrapped with timers, own time =
  inclusive minus the wrapped calls inside), per run and per call, beside the unwrapped
  run's CPU; and a cProfile of one run by own and by cumulative time.
- ``campaign_commander``: the commander's side of a tick per call, timed in a tight loop
  without per-call timers (the setpoint as fields and as the message, its rules, the
  commander's update, the battery, the snapshot) on a state the polygon flight reached.
- ``campaign_throughput``: runs/s of the same run on 1 and 2 local processes and on a local
  2-CPU Ray instance (if installed), and the scaling efficiency rate(2) / (2 rate(1)),
  from the first run's start to the last result (worker start-up excluded).
  Wall clock on a shared machine: compare ratios, not absolutes.
"""

from __future__ import annotations

import cProfile
import dataclasses
import io
import pstats
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLYGON = str(ROOT / "missions" / "polygon_1m8.yaml")
FLIGHT_S = 40.0       # takeoff + hand-over + 31 s of tracking: "one 40 s polygon run"


def _runs(n: int, robustness: bool = False):
    from uam_offboard.campaign.spec import spec_from_mapping
    s = spec_from_mapping({"seed": 1, "missions": [POLYGON], "controllers": ["cngftsm"],
                           "robustness": robustness}, file="bench")
    return [dataclasses.replace(r, k=i) for i, r in enumerate(s.runs_for(0) * n)]


def bench_run() -> dict:
    from uam_offboard.campaign.adapter import fly_run
    run = _runs(1)[0]
    fly_run(run)                                  # numba cache, mission load
    cpu = []
    for _ in range(5):
        cpu.append(fly_run(run)["cpu_s"])
    runr = _runs(1, robustness=True)[0]
    fly_run(runr)                                 # the twin, cached per process
    cpur = [fly_run(runr)["cpu_s"] for _ in range(3)]
    prof = cProfile.Profile()
    prof.enable()
    fly_run(run)
    prof.disable()
    buf = io.StringIO()
    st = pstats.Stats(prof, stream=buf)
    total = st.total_tt
    top = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:10]   # by own time
    med = statistics.median(cpu)
    return {
        "cpu_per_run_s": round(med, 4),
        "cpu_per_run_with_robustness_s": round(statistics.median(cpur), 4),
        "realtime_ratio_x": round(FLIGHT_S / med, 1),
        "runs_1000_on_2_cores_s": round(1000 * med / 2, 1),
        "load_avg": _load(),
        "profile_own_time": [f"{fn[2]} ({Path(fn[0]).name}:{fn[1]}) {100 * v[2] / total:.0f}%"
                             for fn, v in top],
    }


#: (label, module, owner path, attribute): the stages ``campaign_stages`` times (a stage
#: whose attribute the tree does not have is left out). Each wrapped call costs about a
#: microsecond of timers, so the commander's parts (a few microseconds each) are timed
#: unwrapped by ``campaign_commander`` instead.
STAGES = (
    ("physics: SimVehicle.step (1 kHz kernel, estimator)", "uam_offboard.sim.vehicle",
     "SimVehicle", "step"),
    ("loop: telemetry snapshot", "uam_offboard.app.offline", "_InProcessVehicle", "snapshot"),
    ("loop: setpoint -> Commander", "uam_offboard.app.offline", "_InProcessVehicle",
     "setpoint"),
    ("Commander.update", "uam_offboard.sim.commander", "Commander", "update"),
    ("loop: arm joints (DO_SET_ACTUATOR)", "uam_offboard.app.offline", "_InProcessVehicle",
     "arm_joints"),
    ("loop: commands (arm, takeoff, modes)", "uam_offboard.app.offline", "_InProcessVehicle",
     "command"),
    ("loop: set-up (vehicle, commander, flight)", "uam_offboard.sim.vehicle", "SimVehicle",
     "__init__"),
    ("loop: set-up (vehicle, commander, flight)", "uam_offboard.sim.commander", "Commander",
     "__init__"),
    ("loop: set-up (vehicle, commander, flight)", "uam_offboard.flight.core", "Flight",
     "__init__"),
    ("loop: summary", "uam_offboard.flight.core", "Flight", "summary"),
    ("Flight.tick (own)", "uam_offboard.flight.core", "Flight", "tick"),
    ("  observe", "uam_offboard.flight.core", None, "observe"),
    ("  Sequencer.step", "uam_offboard.flight.sequencer", "Sequencer", "step"),
    ("  reference r(t)", "uam_offboard.mission.mission", "Mission", "reference"),
    ("  state_from_telemetry", "uam_offboard.flight.core", None, "state_from_telemetry"),
    ("  OffboardControl.step (law + setpoint)", "uam_offboard.flight.setpoint",
     "OffboardControl", "step"),
    ("  error sample", "uam_offboard.flight.core", "Flight", "_error_sample"),
    ("  SafetyMonitor.check", "uam_offboard.flight.safety", "SafetyMonitor", "check"),
)
REST = "loop: the rest (fly_offline's own lines, the adapter)"


def _timers(acc: dict, stack: list):
    """The stage wrapper: own time (inclusive minus the wrapped calls inside) into
    ``acc[label] = [wall_ns, cpu_ns, calls, wrapped calls directly inside]``."""

    def wrap(label, fn):
        def timed(*a, **k):
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            stack.append([0, 0, 0])
            try:
                return fn(*a, **k)
            finally:
                dt, dc = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
                inner = stack.pop()
                if stack:
                    stack[-1][0] += dt
                    stack[-1][1] += dc
                    stack[-1][2] += 1
                e = acc.setdefault(label, [0, 0, 0, 0])
                e[0] += dt - inner[0]
                e[1] += dc - inner[1]
                e[2] += 1
                e[3] += inner[2]
        return timed
    return wrap


def _timer_cost(n: int = 100_000) -> tuple[float, float]:
    """What one wrapped call adds (CPU ns): to the stage's own time, and to whatever
    encloses it (its parent stage, or the rest), measured on an empty function."""
    def empty():
        return None
    costs = []
    for _ in range(5):
        acc: dict = {}
        stack: list = []
        f = _timers(acc, stack)("x", empty)
        c0 = time.thread_time_ns()
        for _ in range(n):
            f()
        total = time.thread_time_ns() - c0
        c0 = time.thread_time_ns()
        for _ in range(n):
            empty()
        bare = time.thread_time_ns() - c0
        own = acc["x"][1] / n - bare / n
        costs.append((own, total / n - bare / n - own))
    own = statistics.median(c[0] for c in costs)
    outer = statistics.median(c[1] for c in costs)
    return own, outer


def stage_profile(run=None) -> dict:
    """Own time of each of :data:`STAGES` over one run (ms per run, us per call), the rest
    of the loop, and the wrapped and unwrapped run's CPU. ``cpu_ms_corrected``: less the
    timers' own cost (calibrated on an empty function: what a wrapped call adds to its own
    stage, and to the stage or rest around it)."""
    import importlib

    from uam_offboard.campaign.adapter import fly_run
    run = run or _runs(1)[0]
    fly_run(run)
    cpu = statistics.median(fly_run(run)["cpu_s"] for _ in range(5))
    own_ns, outer_ns = _timer_cost()
    acc: dict[str, list[int]] = {}
    stack: list[list[int]] = []
    wrap = _timers(acc, stack)
    saved = []
    for label, mod, owner, attr in STAGES:
        m = importlib.import_module(mod)
        obj = getattr(m, owner) if owner else m
        if not hasattr(obj, attr):
            continue                  # this tree has no such function
        saved.append((obj, attr, getattr(obj, attr), attr in vars(obj)))
        setattr(obj, attr, wrap(label, getattr(obj, attr)))
    try:
        t0 = time.perf_counter_ns()
        c0 = time.thread_time_ns()
        stack.append([0, 0, 0])
        fly_run(run)
        top = stack.pop()
        wall_ns = time.perf_counter_ns() - t0
        cpu_ns = time.thread_time_ns() - c0
    finally:
        for obj, attr, fn, own in reversed(saved):
            if own:
                setattr(obj, attr, fn)
            else:                     # inherited (a mixin's): the class had none of its own
                delattr(obj, attr)
    acc[REST] = [wall_ns - sum(v[0] for v in acc.values()),
                 cpu_ns - sum(v[1] for v in acc.values()), 1, top[2]]
    rows = {}
    order = list(dict.fromkeys(label for label, *_ in STAGES)) + [REST]
    for label in sorted(acc, key=order.index):
        ns, cns, n, inner = acc[label]
        calls = n if label != REST else 0
        corr = cns - calls * own_ns - inner * outer_ns
        per = n if label != REST else 1
        rows[label] = {"cpu_ms_per_run": round(cns / 1e6, 1),
                       "cpu_ms_corrected": round(corr / 1e6, 1),
                       "wall_ms_per_run": round(ns / 1e6, 1), "calls": n,
                       "cpu_us_per_call": round(cns / per / 1e3, 2),
                       "cpu_us_per_call_corrected": round(corr / per / 1e3, 2)}
    rows[REST]["calls"] = 1
    return {"cpu_per_run_s": round(cpu, 4), "cpu_wrapped_s": round(cpu_ns / 1e9, 4),
            "wall_wrapped_s": round(wall_ns / 1e9, 4),
            "timer_cost_ns": f"{own_ns:.0f} own + {outer_ns:.0f} outside per wrapped call",
            "load_avg": _load(), "stages": rows}


def _load() -> str:
    import os
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bench_stages() -> dict:
    out = stage_profile()
    st = out.pop("stages")
    for label, r in st.items():
        out[label] = (f"CPU {r['cpu_ms_per_run']} ms ({r['calls']} x {r['cpu_us_per_call']} us)"
                      f", timers out {r['cpu_ms_corrected']} ms "
                      f"({r['cpu_us_per_call_corrected']} us), wall {r['wall_ms_per_run']} ms")
    from uam_offboard.campaign.adapter import fly_run
    prof = cProfile.Profile()
    run = _runs(1)[0]
    prof.enable()
    fly_run(run)
    prof.disable()
    ps = pstats.Stats(prof, stream=io.StringIO())
    total = ps.total_tt
    own = sorted(ps.stats.items(), key=lambda kv: -kv[1][2])[:12]
    cum = sorted(ps.stats.items(), key=lambda kv: -kv[1][3])[:16]
    out["profile_own_time"] = [f"{fn[2]} ({Path(fn[0]).name}:{fn[1]}) {100 * v[2] / total:.0f}%"
                               for fn, v in own]
    out["profile_cumulative"] = [f"{fn[2]} ({Path(fn[0]).name}:{fn[1]}) "
                                 f"{100 * v[3] / total:.0f}%" for fn, v in cum]
    return out


def _offboard_state(n: int = 2000):
    """A commander armed in OFFBOARD in the air, its vehicle and the last ``n`` setpoints
    (q_ned as floats, thrust, t) the polygon flight (CNGFTSM) handed it: the flight is cut
    at 20 s, in tracking (the cut performs no action)."""
    from uam_offboard.app import offline
    from uam_offboard.mission import load_mission
    from uam_offboard.sim.commander import OFFBOARD, Commander
    seen: dict = {}
    sent: list = []
    setpoint, update = offline._InProcessVehicle.setpoint, Commander.update

    def spy_setpoint(self, q, u, t):
        sent.append(([float(x) for x in q], float(u), t))
        return setpoint(self, q, u, t)

    def spy_update(self, t):
        seen["cmd"] = self
        return update(self, t)

    offline._InProcessVehicle.setpoint = spy_setpoint
    Commander.update = spy_update
    try:
        offline.fly_offline(load_mission(POLYGON), options=offline.OfflineOptions(
            land=False, seed=3, max_time_s=20.0))
    finally:
        offline._InProcessVehicle.setpoint, Commander.update = setpoint, update
    cmd = seen["cmd"]
    assert cmd.armed and cmd.mode is OFFBOARD and not cmd.vehicle.landed
    return cmd, cmd.vehicle, sent[-n:]


def _per_call_us(fn, n: int, repeat: int = 7) -> float:
    """Median over ``repeat`` of the thread CPU of ``fn()`` (n calls inside), per call."""
    out = []
    for _ in range(repeat):
        c0 = time.thread_time_ns()
        fn()
        out.append(time.thread_time_ns() - c0)
    return round(statistics.median(out) / n / 1e3, 3)


def bench_commander() -> dict:
    """The commander's side of an offline tick, per call, without timers around each call
    (a tight loop over 2,000 setpoints a polygon flight sent, on its commander armed in
    OFFBOARD in the air): the setpoint as fields and as the MAVLink message, its rules
    alone, Commander.update, the battery, the telemetry snapshot."""
    import numpy as np

    from uam_offboard.app.offline import _InProcessVehicle
    from uam_offboard.link.telemetry import TelemetrySnapshot
    from uam_offboard.sim.setpoints import attitude_target
    from uam_offboard.sim.vehicle import READOUT_LEN
    cmd, v, sent = _offboard_state()
    n = len(sent)
    fields, message = _InProcessVehicle(v, cmd), _InProcessVehicle(v, cmd, as_message=True)
    snap = TelemetrySnapshot()
    readout = np.zeros(READOUT_LEN)
    v.step(0, sample_after=0, sample=readout)
    if hasattr(fields, "bind"):
        fields.bind(snap, readout)
    p = cmd.params

    def run(call):
        def loop():
            for q, u, t in sent:
                call(q, u, t)
        return loop

    out = {"setpoints": n, "load_avg": _load()}
    for label, call in (
            ("setpoint_fields_us", fields.setpoint),
            ("setpoint_message_us", message.setpoint),
            ("attitude_target_us", lambda q, u, t: attitude_target(7, q, 0.0, 0.0, 0.0, u)),
            ("commander_update_us", lambda q, u, t: cmd.update(t)),
            ("battery_update_us", lambda q, u, t: cmd.battery.update(t, True, u, p)),
            ("snapshot_us", lambda q, u, t: fields.snapshot(snap, t, readout))):
        out[label] = _per_call_us(run(call), n)
    out["loop_overhead_us"] = _per_call_us(run(lambda q, u, t: None), n)
    assert cmd.armed and not cmd.vehicle.landed, "the benchmark's state moved"
    return out


def _rate(n: int, jobs: int | None, ray: bool = False) -> tuple[float, float]:
    """Runs/s from the first result to the last (process start and imports excluded), and
    the median process CPU of one run in the workers (a loaded host inflates both)."""
    from uam_offboard.campaign.execute import batches, local_results, ray_results
    work = batches(_runs(n), 2.0)
    stream = ray_results(work, None) if ray else local_results(work, jobs)
    t0 = None
    cpu = []
    for rec in stream:
        cpu.append(rec["cpu_s"])
        if t0 is None:
            t0 = time.perf_counter() - rec["wall_s"]     # the first run's own start
    assert len(cpu) == n
    return n / (time.perf_counter() - t0), statistics.median(cpu)


def bench_throughput() -> dict:
    n = 16
    r1, c1 = _rate(n, 1)
    r2, c2 = _rate(n, 2)
    out = {"runs": n, "load_avg": _load(), "local_1_runs_s": round(r1, 2),
           "local_1_cpu_per_run_s": round(c1, 4), "local_2_runs_s": round(r2, 2),
           "local_2_cpu_per_run_s": round(c2, 4), "local_efficiency": round(r2 / (2 * r1), 2)}
    try:
        import ray
    except ModuleNotFoundError:
        out["ray_2cpu_runs_s"] = "ray not installed"
        return out
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        _rate(4, None, ray=True)                  # workers up, numba cache loaded
        r, c = _rate(n, None, ray=True)
    finally:
        ray.shutdown()
    out["ray_2cpu_runs_s"] = round(r, 2)
    out["ray_2cpu_cpu_per_run_s"] = round(c, 4)
    out["ray_efficiency"] = round(r / (2 * r1), 2)
    out["load_avg_end"] = _load()
    return out


BENCHES = {"campaign_run": bench_run, "campaign_stages": bench_stages,
           "campaign_commander": bench_commander, "campaign_throughput": bench_throughput}
