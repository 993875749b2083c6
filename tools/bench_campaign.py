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


#: (label, module, owner path, attribute): the stages ``campaign_stages`` times
STAGES = (
    ("physics: SimVehicle.step (1 kHz kernel, estimator)", "uam_offboard.sim.vehicle",
     "SimVehicle", "step"),
    ("loop: telemetry snapshot", "uam_offboard.app.offline", "_InProcessVehicle", "snapshot"),
    ("loop: setpoint -> Commander", "uam_offboard.app.offline", "_InProcessVehicle",
     "setpoint"),
    ("Commander.update", "uam_offboard.sim.commander", "Commander", "update"),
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


def stage_profile(run=None) -> dict:
    """Own time of each of :data:`STAGES` over one run (ms per run, us per call), the rest
    of the loop, and the wrapped and unwrapped run's CPU."""
    import importlib

    from uam_offboard.campaign.adapter import fly_run
    run = run or _runs(1)[0]
    fly_run(run)
    cpu = statistics.median(fly_run(run)["cpu_s"] for _ in range(5))
    acc: dict[str, list[int]] = {}
    stack: list[list[int]] = []

    def wrap(label, fn):
        def timed(*a, **k):
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            stack.append([0, 0])
            try:
                return fn(*a, **k)
            finally:
                dt, dc = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
                inner = stack.pop()
                if stack:
                    stack[-1][0] += dt
                    stack[-1][1] += dc
                e = acc.setdefault(label, [0, 0, 0])
                e[0] += dt - inner[0]
                e[1] += dc - inner[1]
                e[2] += 1
        return timed

    saved = []
    for label, mod, owner, attr in STAGES:
        m = importlib.import_module(mod)
        obj = getattr(m, owner) if owner else m
        saved.append((obj, attr, getattr(obj, attr)))
        setattr(obj, attr, wrap(label, getattr(obj, attr)))
    try:
        t0 = time.perf_counter_ns()
        c0 = time.thread_time_ns()
        fly_run(run)
        wall_ns = time.perf_counter_ns() - t0
        cpu_ns = time.thread_time_ns() - c0
    finally:
        for obj, attr, fn in reversed(saved):
            setattr(obj, attr, fn)
    rows = {label: {"cpu_ms_per_run": round(cns / 1e6, 1), "wall_ms_per_run": round(ns / 1e6, 1),
                    "calls": n, "cpu_us_per_call": round(cns / n / 1e3, 2)}
            for label, (ns, cns, n) in acc.items()}
    rest, crest = (wall_ns - sum(v[0] for v in acc.values()),
                   cpu_ns - sum(v[1] for v in acc.values()))
    rows["loop: the rest (fly_offline's own lines, the adapter)"] = {
        "cpu_ms_per_run": round(crest / 1e6, 1), "wall_ms_per_run": round(rest / 1e6, 1),
        "calls": 1, "cpu_us_per_call": round(crest / 1e3, 1)}
    return {"cpu_per_run_s": round(cpu, 4), "cpu_wrapped_s": round(cpu_ns / 1e9, 4),
            "wall_wrapped_s": round(wall_ns / 1e9, 4), "load_avg": _load(), "stages": rows}


def _load() -> str:
    import os
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bench_stages() -> dict:
    out = stage_profile()
    st = out.pop("stages")
    for label, r in st.items():
        out[label] = (f"CPU {r['cpu_ms_per_run']} ms ({r['calls']} x {r['cpu_us_per_call']} us)"
                      f", wall {r['wall_ms_per_run']} ms")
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
           "campaign_throughput": bench_throughput}
