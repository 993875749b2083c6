#!/usr/bin/env python3
"""Grid search of a mission's controller gains against the simulator's physics, in process
(``uam_offboard.app.offline.fly_offline``, the flight core ``fly`` runs, stopped at the end of
tracking: about 1 s per 40 s flight), over several wind
seeds and setpoint delays. Prints, per gain set, the worst (over runs) mean |error| per axis,
the mean and worst convergence time, and whether every run completed.

    python tools/tune_offline.py missions/polygon_1m8.yaml \\
        --grid alpha=3,4 lam=3,4,5 delta=0.3,0.5,0.8 lead=0.08,0.1,0.12 \\
        --seeds 1-6 --delays 0.01,0.025

Grid keys: ``alpha``, ``lam`` (the position surface, all three axes), ``delta``, ``width``
(``rbf_position``), ``bl`` (``position.boundary_layer``), ``lead``
(``controller.attitude_lead_s``), ``handover`` (estimate/zero). Unlisted keys keep the
mission's values. ``--json`` prints every run's figures.
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

KEYS = {"alpha", "lam", "delta", "width", "bl", "lead", "handover"}


def _apply(data: dict, key: str, value) -> None:
    c = data.setdefault("controller", {})
    g = c.setdefault("gains", {})
    pos = g.setdefault("position", {})
    rbf = g.setdefault("rbf_position", {})
    if key in ("alpha", "lam"):
        pos[key] = [float(value)] * 3
    elif key == "bl":
        pos["boundary_layer"] = float(value)
    elif key in ("delta", "width"):
        rbf[key] = float(value)
    elif key == "lead":
        c["attitude_lead_s"] = float(value)
    elif key == "handover":
        c["handover"] = str(value)


def _parse_grid(items: list[str]) -> list[tuple[str, list]]:
    out = []
    for it in items:
        key, _, vals = it.partition("=")
        if key not in KEYS or not vals:
            raise SystemExit(f"--grid {it!r}: expected KEY=V1,V2,... with KEY one of "
                             f"{sorted(KEYS)}")
        out.append((key, [v if key == "handover" else float(v) for v in vals.split(",")]))
    return out


def _parse_seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-", 1)
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    import yaml

    from uam_offboard.app.offline import OfflineOptions, fly_offline
    from uam_offboard.mission import load_mission

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission")
    ap.add_argument("--grid", nargs="*", default=[], help="KEY=V1,V2,...")
    ap.add_argument("--seeds", default="1-3", help="wind seeds: 1-6 or 1,4,7")
    ap.add_argument("--delays", default="0.01", help="setpoint delays [s], comma-separated")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    base = yaml.safe_load(Path(args.mission).read_text())
    grid = _parse_grid(args.grid)
    seeds = _parse_seeds(args.seeds)
    delays = [float(v) for v in args.delays.split(",")]
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for combo in itertools.product(*[vals for _, vals in grid]) if grid else [()]:
            data = copy.deepcopy(base)
            for (key, _), v in zip(grid, combo, strict=True):
                _apply(data, key, v)
            path = Path(tmp) / "mission.yaml"
            path.write_text(yaml.safe_dump(data, sort_keys=False))
            mission = load_mission(path)
            runs = []
            for seed in seeds:
                for d in delays:
                    r = fly_offline(mission, options=OfflineOptions(seed=seed,
                                                                    setpoint_delay_s=d,
                                                                    land=False))
                    runs.append({"seed": seed, "delay_s": d, "completed": r["completed"],
                                 "mean_abs_error_m": r["mean_abs_error_m"],
                                 "convergence_time_s": r["convergence_time_s"],
                                 "approach_max_abs_error_m":
                                     r["handover"]["approach_max_abs_error_m"]})
            me = np.max([x["mean_abs_error_m"] for x in runs], axis=0)
            cv = np.array([x["convergence_time_s"] for x in runs], dtype=float)
            rows.append({"set": dict(zip([k for k, _ in grid], combo, strict=True)),
                         "worst_mean_abs_error_mm": [round(1e3 * float(v), 2) for v in me],
                         "convergence_mean_s": round(float(np.nanmean(cv)), 3),
                         "convergence_max_s": round(float(np.nanmax(cv)), 3),
                         "all_completed": all(x["completed"] for x in runs), "runs": runs})
            if not args.json:
                r = rows[-1]
                label = " ".join(f"{k}={v}" for k, v in r["set"].items()) or "(mission)"
                print(f"{label:<44} mean|e| worst {r['worst_mean_abs_error_mm']} mm  "
                      f"convergence mean {r['convergence_mean_s']:.2f} s max "
                      f"{r['convergence_max_s']:.2f} s  "
                      f"{'ok' if r['all_completed'] else 'NOT all completed'}", flush=True)
    if args.json:
        print(json.dumps({"mission": args.mission, "seeds": seeds, "delays_s": delays,
                          "wall_s": round(time.perf_counter() - t0, 1), "rows": rows},
                         indent=2))
    else:
        print(f"{len(rows)} gain sets x {len(seeds) * len(delays)} runs in "
              f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
