"""A real crash: a process logging at 250 Hz is killed with SIGKILL; its log still opens
(pyulog and our reader) and holds every record up to about one second before the kill."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pyulog import ULog

from uam_offboard.records.reader import read_flight_log

REPO = Path(__file__).resolve().parents[2]

# The child: absolute 4 ms deadlines on CLOCK_MONOTONIC (the same clock the parent reads), one
# record per tick numbered by `overruns` so that a gap would show, an event every 50 ticks.
CHILD = r"""
import sys, time
from uam_offboard.records.flightlog import FlightLog, FlightRecord, Phase
stem = sys.argv[1]
t0_us = time.monotonic_ns() // 1000
log = FlightLog.open(stem, start_time_us=t0_us, meta={"test": "sigkill"})
rec = FlightRecord()
rec.q_ned = [1.0, 0.0, 0.0, 0.0]
rec.phase = Phase.TRACKING
print("ready", flush=True)
k, deadline_us = 0, t0_us
while True:
    now_us = time.monotonic_ns() // 1000
    if now_us < deadline_us:
        time.sleep((deadline_us - now_us) * 1e-6)
        continue
    rec.t_s = (now_us - t0_us) * 1e-6
    rec.timestamp_us = now_us
    rec.pos_ned_m = [0.001 * k, 0.0, -1.8]
    rec.thrust_norm = 0.5
    rec.overruns = k
    log.record(rec)
    if k % 50 == 0:
        log.event(f"tick {k}")
    k += 1
    deadline_us += 4000
"""


def test_sigkill_mid_flight_leaves_logs_that_open(tmp_path):
    stem = tmp_path / "crash"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(stem)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 30.0)
        assert ready and proc.stdout.readline() == b"ready\n", proc.stderr.read().decode()
        try:
            proc.wait(timeout=1.5)  # it must still be running after 1.5 s of logging
            raise AssertionError(f"the logger died: {proc.stderr.read().decode()}")
        except subprocess.TimeoutExpired:
            pass
        kill_us = time.monotonic_ns() // 1000
        proc.kill()  # SIGKILL: no flush, no close, no atexit
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -9

    ULog(str(stem.with_suffix(".ulg")))  # PX4's reader opens the cut file
    logs = {ext: read_flight_log(stem.with_name(f"crash.{ext}")) for ext in ("csv", "ulg")}
    for ext, d in logs.items():
        assert not d.complete, ext
        n = len(d)
        assert n >= 100, ext  # ~1.5 s at 250 Hz, minus at most ~1 s lost
        # a contiguous prefix: every record from the first one, none missing
        assert np.array_equal(d["overruns"], np.arange(n)), ext
        assert np.all(np.diff(d["timestamp_us"]) > 0), ext
        # at most about one second lost before the kill
        assert d["timestamp_us"][-1] >= kill_us - 1_000_000, (ext, kill_us - d["timestamp_us"][-1])
        assert d["pos_ned_z_m"][0] == (-1.8 if ext == "csv" else np.float32(-1.8))
        assert d.meta == {"test": "sigkill"}
        assert d.events and d.events[0].text == "tick 0"
    m = min(len(d) for d in logs.values())
    assert np.array_equal(logs["csv"]["timestamp_us"][:m], logs["ulg"]["timestamp_us"][:m])
    assert json.loads(stem.with_name("crash.meta.json").read_text())["closed"] is False
