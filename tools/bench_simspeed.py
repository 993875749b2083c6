"""How fast can ``fly --sim --speed X`` go on this host and still fly the same flight?

Flies MISSION (default the polygon) ``--repeats`` times at each speed, each a fresh
``uam-offboard fly MISSION --sim --quiet --speed X --summary ...`` (the sim and the app as
a user runs them), and prints per speed: exit codes, the per-axis mean error (median and
range over the repeats), the sim's lag behind the app's clock over the flight
(``clock.sim_lag_s`` of the summary), the loop's measured rate (sim time) and overruns,
the wall time. The run-to-run spread at speed 1 is the yardstick: a speed "flies the same
flight" while its errors stay within that spread and the sim does not lag.

    python tools/bench_simspeed.py --speeds 1,2,4,6,8 --repeats 3 [--json OUT]

Real-time flights: run it on an otherwise quiet machine and not niced (a niced flight
measures the scheduler, not the app).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def fly(mission: str, speed: float, tmp: Path, i: int) -> dict:
    out = tmp / f"s{speed:g}_{i}.json"
    cmd = [sys.executable, "-m", "uam_offboard", "fly", mission, "--sim", "--quiet",
           "--summary", str(out), "--log-dir", str(tmp / "logs")]
    if speed != 1.0:
        cmd += ["--speed", f"{speed:g}"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    wall = time.perf_counter() - t0
    rec = {"speed": speed, "rc": p.returncode, "wall_s": round(wall, 2)}
    if out.exists():
        d = json.loads(out.read_text())
        loop = d.get("loop") or {}
        rec.update(mean_abs_error_m=d.get("mean_abs_error_m"),
                   max_abs_error_m=d.get("max_abs_error_m"),
                   sim_lag_s=(d.get("clock") or {}).get("sim_lag_s"),
                   rate_hz=loop.get("rate_hz"), overruns=loop.get("overruns"),
                   end=d.get("end"))
    else:
        rec["stderr"] = p.stderr[-400:]
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(ROOT / "missions" / "polygon_1m8.yaml"))
    ap.add_argument("--speeds", default="1,2,4,6,8")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args(argv)
    speeds = [float(x) for x in a.speeds.split(",")]
    recs = []
    with tempfile.TemporaryDirectory(prefix="uam-simspeed-") as td:
        for i in range(a.repeats):          # interleaved: a load change hits every speed
            for sp in speeds:
                r = fly(a.mission, sp, Path(td), i)
                print(json.dumps(r), flush=True)
                recs.append(r)
    print(f"\n{'speed':>5} {'exit':>8} {'mean err x/y/z mm (median)':>28} "
          f"{'range of max axis mm':>20} {'sim lag s':>10} {'rate Hz':>8} {'wall s':>7}")
    for sp in speeds:
        rs = [r for r in recs if r["speed"] == sp]
        ok = [r for r in rs if r.get("mean_abs_error_m") and None not in r["mean_abs_error_m"]]
        if ok:
            e = np.array([r["mean_abs_error_m"] for r in ok]) * 1e3
            med = np.median(e, axis=0)
            worst = e.max(axis=1)
            lag = max(abs(r["sim_lag_s"] or 0.0) for r in ok)
            rate = np.median([r["rate_hz"] or 0.0 for r in ok])
        else:
            med, worst, lag, rate = np.full(3, np.nan), np.full(1, np.nan), np.nan, np.nan
        print(f"{sp:5g} {','.join(str(r['rc']) for r in rs):>8} "
              f"{'/'.join(f'{x:.1f}' for x in med):>28} "
              f"{worst.min():8.1f} .. {worst.max():6.1f} {lag:10.3f} {rate:8.1f} "
              f"{np.median([r['wall_s'] for r in rs]):7.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps(recs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
