"""Fly one mission offline (``fly_offline``, the app's flight loop against the simulator)
with each control law and print the tracking errors as a markdown table.

Every law gets the mission's ``controller.gains`` (as ``controller.name: LAW`` in the file
would): the SM/SMPID sections follow the tuned surface (docs/control.md, "Baselines follow
the surface").

    python tools/compare_controllers.py [--mission missions/polygon_1m8.yaml] [--gear 0 2]
        [--laws sm smpid ngftsm cngftsm] [--json out.json]

``--gear G`` flies a constant fan gear G (the ``fly --wind G`` of the simulator); ``--gear
schedule`` the mission's own wind schedule.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uam_offboard.app.offline import OfflineOptions, fly_offline  # noqa: E402
from uam_offboard.mission import load_mission  # noqa: E402

LAWS = ("sm", "smpid", "ngftsm", "cngftsm")


def fly(mission: str, law: str, gear: int | None) -> dict:
    m = load_mission(mission, {"controller.name": law})
    doc = fly_offline(m, options=OfflineOptions(wind_gear=gear, keep_trace=True))
    tr = doc["trace"]
    sel = np.array(tr["phase"]) == "tracking"
    e = np.abs(tr["e_m"][sel]) if sel.any() else np.full((1, 3), np.nan)
    fails = [f"{f['kind']} ({f['phase']}): {f['message']}" for f in doc.get("failsafes") or []]
    return {"law": law, "gear": "schedule" if gear is None else gear,
            "completed": bool(doc.get("completed")), "failsafes": fails,
            "mean_abs_error_mm": [round(float(x) * 1e3, 1) for x in e.mean(axis=0)],
            "max_abs_error_mm": [round(float(x) * 1e3, 1) for x in e.max(axis=0)],
            "max_tilt_sp_deg": round(float(np.nanmax(tr["tilt_sp_deg"])), 1)}


def table(rows: list[dict]) -> str:
    out = ["| gear | law | completed | mean \\|e\\| x/y/z mm | max \\|e\\| x/y/z mm | max tilt sp deg |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        done = "yes" if r["completed"] else "no: " + "; ".join(r["failsafes"])
        out.append(f"| {r['gear']} | {r['law'].upper()} | {done} | "
                   f"{'/'.join(f'{x:g}' for x in r['mean_abs_error_mm'])} | "
                   f"{'/'.join(f'{x:g}' for x in r['max_abs_error_mm'])} | {r['max_tilt_sp_deg']:g} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", default=str(ROOT / "missions" / "polygon_1m8.yaml"))
    ap.add_argument("--gear", nargs="+", default=["0", "2"],
                    help="constant fan gears, or 'schedule' for the mission's own")
    ap.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args(argv)
    rows = []
    t0 = time.perf_counter()
    for g in a.gear:
        gear = None if g == "schedule" else int(g)
        for law in a.laws:
            rows.append(fly(a.mission, law, gear))
    print(table(rows))
    print(f"\n({len(rows)} flights, {time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
