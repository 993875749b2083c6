#!/usr/bin/env python3
"""Benchmarks of the flight core's tick, warm and cold (issues 13 + 14, branch ``core``).

In flight the loop thread sleeps about 4 ms between two 250 Hz ticks while MAVSDK's threads,
the timer and the other processes run; when it wakes, the tick's code and data are out of
the caches, and a tick costs three times its back-to-back figure (docs/flying.md, "Where
one tick's time goes"). So the cost that matters in flight scales with how much code and
how many objects a tick touches, not with its hot-loop speed. This bench measures both:

- ``core_cold_tick``: ``Flight.tick`` alone (the pure core, tracking at 250 Hz on synthetic
  telemetry) and ``FlightRunner._tick`` (``tools/bench_app.py``'s rig: snapshot, core, send,
  flight-log record, dashboard view), each back to back and with a ``time.sleep(0.004)``
  between ticks; CPU medians of the thread (``time.thread_time_ns``), the first 300 ticks
  dropped; the load average before and after.

- ``core_campaign_stages``: ``campaign_stages``' per-run stage profile (tools/bench_campaign.py,
  imported) with this branch's flight-core stages (the compiled tracking tick, the Python
  path of the other phases).

    python tools/bench_core.py [--ticks 1500] [--json] [--stages]
    python tools/bench.py --only core_cold_tick --only core_campaign_stages
    BENCH_ROOT=/work/main python tools/bench_core.py      # the same on another tree
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# BENCH_ROOT=/path/to/another/tree runs the same bench on that tree's code (before/after)
ROOT = Path(os.environ.get("BENCH_ROOT") or Path(__file__).resolve().parents[1])
sys.path.insert(0, str(ROOT))
GAP_S = 0.004          # a 250 Hz flight's sleep between two ticks [s]
WARM = 300             # ticks dropped at the start of each series


def _bench_app():
    """tools/bench_app.py (branch ``loop``'s file: imported, not copied)."""
    name = "_bench_app_for_core"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / "bench_app.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


class _CoreRig:
    """``Flight.tick`` alone in its tracking phase, engaged, at 250 Hz (the set-up of
    bench_app's ``app_flight_tick``): ``tick(i)`` runs one tick on a fresh position sample."""

    def __init__(self):
        from uam_offboard.flight import Flight
        from uam_offboard.flight.sequencer import Step, TrackRef
        from uam_offboard.link.telemetry import TelemetrySnapshot
        from uam_offboard.mission import load_mission
        from uam_offboard.model.params import UamParams

        m = load_mission(ROOT / "missions" / "polygon_1m8.yaml")
        s = self.snap = TelemetrySnapshot()
        s.pos_ned_m[:] = (0.01, 0.0, -1.8)
        s.vel_ned_m_s[:] = (0.0, 0.01, 0.0)
        s.q_ned[:] = (1.0, 0.001, 0.0, 0.0)
        s.omega_frd_rad_s[:] = 0.0
        s.age_posvel_s = s.age_attitude_s = s.age_rates_s = s.age_any_s = 0.002
        s.attitude_seq = 1
        f = self.flight = Flight(m, UamParams.paper(), period_s=0.004, t0_s=0.0)
        f.preflight_done(0.0, TelemetrySnapshot(pos_ned_m=np.zeros(3),
                                                vel_ned_m_s=np.zeros(3)),
                         hover_thrust_norm=0.5, thr_mdl_fac=0.0)
        mach = self.mach = f.machine
        mach.step_, mach.streaming, mach.engaged, mach.adapt = Step.TRACKING, True, True, True
        mach._armed_seen = mach._expect_armed = True
        mach._allowed = frozenset({"OFFBOARD"})
        mach.t_track_s, mach.reference = 0.0, TrackRef(m, 0.0)
        s.armed, s.flight_mode = True, "OFFBOARD"
        self._i = 0

    def tick(self, _i: int) -> None:
        self._i += 1
        t = 0.004 * self._i
        s = self.snap
        s.t_s, s.posvel_rx_s = t, t - 0.002
        s.posvel_seq += 1
        self.flight.tick(t, s)

    def close(self) -> None:
        assert not self.mach.done, self.mach.end_reason


def _series(tick, n: int, gap_s: float) -> float:
    """CPU median (us) of ``tick(i)`` over n ticks with ``gap_s`` of sleep between them."""
    cpu = np.empty(n)
    tt = time.thread_time_ns
    for i in range(n):
        c0 = tt()
        tick(i)
        cpu[i] = tt() - c0
        if gap_s:
            time.sleep(gap_s)
    return round(float(np.median(cpu[WARM:])) / 1e3, 1)


def bench_cold_tick(ticks: int = 1500) -> dict:
    """The tick warm (back to back) and cold (a 4 ms sleep between ticks), core and runner."""
    out = {"load_avg_start": _load(), "ticks": ticks}
    core = _CoreRig()
    for _ in range(3):                                     # warm-up (numba, the caches)
        _series(core.tick, 400, 0.0)
    out["flight_tick_cpu_us_back_to_back"] = _series(core.tick, ticks, 0.0)
    out["flight_tick_cpu_us_gap_4ms"] = _series(core.tick, ticks, GAP_S)
    out["flight_tick_cpu_us_back_to_back_again"] = _series(core.tick, ticks, 0.0)
    core.close()
    B = _bench_app()
    with tempfile.TemporaryDirectory() as tmp:
        rig = B._RunnerRig(tmp)
        try:
            _series(rig.tick, 400, 0.0)
            out["runner_tick_cpu_us_back_to_back"] = _series(rig.tick, ticks, 0.0)
            out["runner_tick_cpu_us_gap_4ms"] = _series(rig.tick, ticks, GAP_S)
            out["runner_tick_cpu_us_back_to_back_again"] = _series(rig.tick, ticks, 0.0)
        finally:
            rig.close()
    # the machine's own wake-up cost: an empty call timed the same way
    out["empty_call_cpu_us_gap_4ms"] = _series(lambda i: None, ticks, GAP_S)
    out["load_avg_end"] = _load()
    return out


def _bench_campaign():
    name = "_bench_campaign_for_core"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / "bench_campaign.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


#: the flight core's stages of one offline campaign run since this branch (the tracking
#: ticks' r(t), state, law, setpoint and error sample are one compiled call,
#: Flight._fast_tick; the other phases keep the Python path, Flight._python_tick)
CORE_STAGES = (
    ("Flight.tick (own)", "uam_offboard.flight.core", "Flight", "tick"),
    ("  observe", "uam_offboard.flight.core", None, "observe"),
    ("  Sequencer.step", "uam_offboard.flight.sequencer", "Sequencer", "step"),
    ("  Flight._fast_tick (tracking: state, r(t), law, setpoint, error; one compiled call)",
     "uam_offboard.flight.core", "Flight", "_fast_tick"),
    ("  Flight._python_tick (the other phases)", "uam_offboard.flight.core", "Flight",
     "_python_tick"),
    ("  SafetyMonitor.check", "uam_offboard.flight.safety", "SafetyMonitor", "check"),
)


def bench_core_stages() -> dict:
    """``campaign_stages``' stage profile of one polygon run (tools/bench_campaign.py's
    ``stage_profile``, imported) with the flight core's stages of this branch in place of
    the ones the compiled tracking tick no longer calls."""
    bc = _bench_campaign()
    keep = tuple(s for s in bc.STAGES if s[2] not in ("Flight", "Sequencer", "Mission",
                                                        "OffboardControl", "SafetyMonitor")
                 and s[3] not in ("observe", "state_from_telemetry"))
    saved = bc.STAGES
    bc.STAGES = keep + CORE_STAGES
    try:
        out = bc.stage_profile()
    finally:
        bc.STAGES = saved
    st = out.pop("stages")
    for label, r in st.items():
        out[label] = (f"CPU {r['cpu_ms_per_run']} ms ({r['calls']} x {r['cpu_us_per_call']} us)"
                      f", wall {r['wall_ms_per_run']} ms")
    return out


BENCHES = {"core_cold_tick": bench_cold_tick, "core_campaign_stages": bench_core_stages}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1500)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--stages", action="store_true", help="the campaign run's stages instead")
    args = ap.parse_args(argv)
    res = bench_core_stages() if args.stages else bench_cold_tick(args.ticks)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"  {k:<40} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
