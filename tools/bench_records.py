#!/usr/bin/env python3
"""Benchmarks of the flight log (issue #7 target: writing the log costs <= 5 % of the loop's
time budget at 250 Hz, i.e. <= 200 us of the 4 ms tick).

`records_tick` times FlightLog.record() alone (both formats, fsync on, the default 0.5 s
flush interval in record time) over N ticks whose timestamps advance 4 ms each, unpaced: the
disk thread's hand-offs happen every 125 ticks as in a real 250 Hz flight, but the loop never
idles, so this is the pessimistic case. `machine_ref_*` times a pure-CPU workload of about
the same length the same way: the tail that belongs to the machine, not to the log.

    python tools/bench_records.py [--json] [--ticks 20000] [--dir DIR]
    python tools/bench.py --only records
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TICK_BUDGET_US = 4000.0  # 250 Hz
DEFAULT_TICKS = 20_000


def _percentiles(ns: np.ndarray) -> dict:
    us = ns / 1e3
    return {"median_us": round(float(np.median(us)), 2),
            "p99_us": round(float(np.percentile(us, 99)), 2),
            "p999_us": round(float(np.percentile(us, 99.9)), 1),
            "max_us": round(float(us.max()), 1)}


def _fill(rec, k: int, rng_rows: np.ndarray) -> None:
    """What an app does each tick: vectors from numpy arrays, scalars from floats."""
    row = rng_rows[k % len(rng_rows)]
    rec.t_s = k * 0.004
    rec.timestamp_us = 1_000_000 + 4000 * k
    rec.pos_ned_m = row[0:3]
    rec.vel_ned_m_s = row[3:6]
    rec.q_ned = row[6:10]
    rec.euler_ned_rad = row[10:13]
    rec.omega_frd_rad_s = row[13:16]
    rec.arm_rad = row[16:18]
    rec.arm_rate_rad_s = row[18:20]
    rec.ref_pos_ned_m = row[20:23]
    rec.ref_vel_ned_m_s = row[23:26]
    rec.ref_acc_ned_m_s2 = row[26:29]
    rec.ref_yaw_ned_rad = float(row[29])
    rec.ref_arm_rad = row[30:32]
    rec.q_d_ned = row[32:36]
    rec.euler_d_ned_rad = row[36:39]
    rec.thrust_norm = float(row[39])
    rec.thrust_n = float(row[40])
    rec.tau_p_zup_n = row[41:44]
    rec.s_pos_zup_m_s = row[44:47]
    rec.s_att_zup_rad_s = row[47:50]
    rec.f_hat_pos_zup_m_s2 = row[50:53]
    rec.f_hat_att_zup_rad_s2 = row[53:56]
    rec.ctrl_valid = 1
    rec.lateness_ms = float(row[56])
    rec.compute_ms = float(row[57])
    rec.period_ms = 4.0
    rec.overruns = k // 1000
    rec.phase = 4
    rec.flags = 3


def _run(directory: Path, formats: tuple[str, ...], ticks: int) -> tuple[np.ndarray, dict]:
    from uam_offboard.records.flightlog import FlightLog, FlightRecord

    rng_rows = np.random.default_rng(0).standard_normal((1000, 60))
    stem = directory / f"bench-{'-'.join(formats)}-{ticks}"
    log = FlightLog.open(stem, formats=formats, start_time_us=1_000_000,
                         meta={"bench": "records"})
    rec = FlightRecord()
    dt = np.empty(ticks, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(ticks):
        _fill(rec, k, rng_rows)
        t0 = clock()
        log.record(rec)
        dt[k] = clock() - t0
    log.close()
    sizes = {name: p.stat().st_size for name, p in log.paths.items() if p.exists()}
    return dt, sizes


def bench_records_tick(ticks: int = DEFAULT_TICKS, directory: str | None = None) -> dict:
    with tempfile.TemporaryDirectory(dir=directory) as d:
        d = Path(d)
        _run(d, ("csv", "ulog"), 500)  # warm-up (imports, caches)
        both, sizes = _run(d, ("csv", "ulog"), ticks)
        csv_only, _ = _run(d, ("csv",), ticks // 4)
        ulog_only, _ = _run(d, ("ulog",), ticks // 4)
    out = {"ticks": ticks}
    out.update({f"record_{k}": v for k, v in _percentiles(both).items()})
    out["record_mean_us"] = round(float(both.mean()) / 1e3, 2)
    out["budget_pct_median_250hz"] = round(float(np.median(both)) / 1e3 / TICK_BUDGET_US * 100, 2)
    out["budget_pct_p99_250hz"] = round(float(np.percentile(both, 99)) / 1e3
                                        / TICK_BUDGET_US * 100, 2)
    out["csv_only_median_us"] = _percentiles(csv_only)["median_us"]
    out["ulog_only_median_us"] = _percentiles(ulog_only)["median_us"]
    out["csv_bytes_per_tick"] = round(sizes["csv"] / ticks, 1)
    out["ulog_bytes_per_tick"] = round(sizes["ulog"] / ticks, 1)
    out["disk_rate_250hz_kib_s"] = round((sizes["csv"] + sizes["ulog"]) / ticks * 250 / 1024, 1)
    # the machine's own tail: a pure-CPU workload of about the same length (formatting one
    # row of 68 floats as text), timed the same way, with no file and no thread involved
    vals = tuple(np.random.default_rng(1).standard_normal(68).tolist())
    fmt = ",".join(["%r"] * 68)
    noise = np.empty(ticks, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(ticks):
        t0 = clock()
        fmt % vals
        noise[k] = clock() - t0
    out["machine_ref_median_us"] = round(float(np.median(noise)) / 1e3, 2)
    out["machine_ref_p99_us"] = round(float(np.percentile(noise, 99)) / 1e3, 2)
    return out


def bench_records_fill(ticks: int = DEFAULT_TICKS) -> dict:
    """The app's side: filling the preallocated record each tick (not part of record())."""
    from uam_offboard.records.flightlog import FlightRecord

    rng_rows = np.random.default_rng(0).standard_normal((1000, 60))
    rec = FlightRecord()
    dt = np.empty(ticks, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(ticks):
        t0 = clock()
        _fill(rec, k, rng_rows)
        dt[k] = clock() - t0
    return {f"fill_{k}": v for k, v in _percentiles(dt).items() if k in ("median_us", "p99_us")}


def bench_records_read(ticks: int = DEFAULT_TICKS, directory: str | None = None) -> dict:
    """Reading a log back (what report/replay pay): seconds for `ticks` ticks."""
    from uam_offboard.records.reader import read_flight_log

    out = {"ticks": ticks}
    with tempfile.TemporaryDirectory(dir=directory) as d:
        _run(Path(d), ("csv", "ulog"), ticks)
        for ext in ("csv", "ulg"):
            t0 = time.perf_counter()
            data = read_flight_log(Path(d) / f"bench-csv-ulog-{ticks}.{ext}")
            out[f"read_{ext}_s"] = round(time.perf_counter() - t0, 3)
            if len(data) != ticks:
                raise RuntimeError(f"read {len(data)} ticks of {ticks} from {ext}")
    return out


BENCHES = {
    "records_tick": bench_records_tick,
    "records_fill": bench_records_fill,
    "records_read": bench_records_read,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Cost of the flight log per control tick.")
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--ticks", type=int, default=DEFAULT_TICKS, help="ticks to time")
    ap.add_argument("--dir", default=None, help="where to write the logs (default: a temp "
                    "dir; use the flight computer's log disk for a real figure)")
    args = ap.parse_args(argv)
    results = {"records_tick": bench_records_tick(args.ticks, args.dir),
               "records_fill": bench_records_fill(args.ticks),
               "records_read": bench_records_read(args.ticks, args.dir)}
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for name, figures in results.items():
        print(f"{name}:")
        for k, v in figures.items():
            print(f"  {k:<28} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
