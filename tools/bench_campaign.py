"""Benchmarks of the campaign machinery (``python tools/bench.py --only campaign``).

- ``campaign_run``: CPU of one polygon run (missions/polygon_1m8.yaml, CNGFTSM, the loop of
  today: app/offline.fly_offline) through the campaign adapter, median of 5, with and
  without the robustness twin's trace; ratio to real time for a 40 s flight; the top of a
  cProfile of one run (where the time goes, for the owners of app/ and sim/).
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
        "profile_own_time": [f"{fn[2]} ({Path(fn[0]).name}:{fn[1]}) {100 * v[2] / total:.0f}%"
                             for fn, v in top],
    }


def _rate(n: int, jobs: int | None, ray: bool = False) -> float:
    """Runs/s from the first result to the last (process start and imports excluded)."""
    from uam_offboard.campaign.execute import batches, local_results, ray_results
    work = batches(_runs(n), 2.0)
    stream = ray_results(work, None) if ray else local_results(work, jobs)
    t0 = None
    got = 0
    for rec in stream:
        got += 1
        if t0 is None:
            t0 = time.perf_counter() - rec["wall_s"]     # the first run's own start
    assert got == n
    return n / (time.perf_counter() - t0)


def bench_throughput() -> dict:
    n = 16
    r1 = _rate(n, 1)
    r2 = _rate(n, 2)
    out = {"runs": n, "local_1_runs_s": round(r1, 2), "local_2_runs_s": round(r2, 2),
           "local_efficiency": round(r2 / (2 * r1), 2)}
    try:
        import ray
    except ModuleNotFoundError:
        out["ray_2cpu_runs_s"] = "ray not installed"
        return out
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        _rate(4, None, ray=True)                  # workers up, numba cache loaded
        r = _rate(n, None, ray=True)
    finally:
        ray.shutdown()
    out["ray_2cpu_runs_s"] = round(r, 2)
    out["ray_efficiency"] = round(r / (2 * r1), 2)
    return out


BENCHES = {"campaign_run": bench_run, "campaign_throughput": bench_throughput}
