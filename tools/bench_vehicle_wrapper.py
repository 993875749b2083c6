"""What SimVehicle.step's Python wrapper costs around its compiled kernel (docs/campaigns.md
"Round 4b"): the offline tick's call ``step(10, sample_after=8, sample=buf)`` against the
bare ``_advance`` call with its two noise refills, on one vehicle (indoor_mocap sensors, a
wind schedule in force), and the two per-tick reads ``thrust_norm`` and ``landed``.

    python tools/bench_vehicle_wrapper.py [--calls 3000] [--repeats 7]

Prints medians (us a call) over the repeats; CPU time (thread_time_ns)."""

from __future__ import annotations

import argparse
import statistics
import time
import timeit

import numpy as np

from uam_offboard.model.params import UamParams
from uam_offboard.sim.propulsion import PropulsionParams
from uam_offboard.sim.vehicle import READOUT_LEN, SimVehicle, _advance
from uam_offboard.sim.wind import WindSchedule


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    v = SimVehicle(UamParams.paper(), PropulsionParams(), seed=1, sensors="indoor_mocap",
                   wind_schedule=WindSchedule(((0.0, 1, True), (1000.0, 2, False)),
                                              origin="start"))
    buf = np.zeros(READOUT_LEN)

    def fresh():
        v.reset((0.0, 0.0, -1.0))
        v.command_attitude((1.0, 0.0, 0.0, 0.0), 0.55)

    def via_step():
        c0 = time.thread_time_ns()
        for _ in range(a.calls):
            v.step(10, sample_after=8, sample=buf)
        return (time.thread_time_ns() - c0) / a.calls / 1e3

    def bare():
        noise, en = v._noise, v._enoise
        c0 = time.thread_time_ns()
        for _ in range(a.calls):
            noise.ensure(12)
            en.ensure(11)
            v._k, noise.i, en.i = _advance(10, v._k, v.dt_s, v._blk, v._mode, noise.buf,
                                           noise.i, v._hist, en.buf, en.i, 7, buf)
        return (time.thread_time_ns() - c0) / a.calls / 1e3

    fresh()
    via_step()                      # compile / warm
    s_us, k_us = [], []
    for _ in range(a.repeats):
        fresh()
        s_us.append(via_step())
        fresh()
        k_us.append(bare())
    over = [s - k for s, k in zip(s_us, k_us, strict=True)]
    print(f"step {statistics.median(s_us):.2f} us, bare kernel {statistics.median(k_us):.2f} "
          f"us, wrapper {statistics.median(over):.2f} us a call")
    n = 200_000
    for name in ("thrust_norm", "landed"):
        t = min(timeit.repeat(f"v.{name}", globals={"v": v}, number=n, repeat=a.repeats))
        print(f"{name} {t / n * 1e9:.0f} ns a read")


if __name__ == "__main__":
    main()
