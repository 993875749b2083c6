#!/usr/bin/env python3
"""Fuzz the mission loader with seeded mutations of the shipped missions (issue 11, item 7).

    python tools/fuzz_missions.py                      # 100,000 cases, seed 0
    python tools/fuzz_missions.py --cases 20000 --seed 3 --full --text-share 0.5
    python tools/fuzz_missions.py --replay 4711 --seed 3   # show one case and its outcome
    python tools/fuzz_missions.py --worst                  # time the worst files we know

Every case must end as a valid mission or as ONE line naming the file (a MissionError);
anything else is printed with the case number that reproduces it. The suite runs a smaller
count of the same generator (tests/unit/test_mission_fuzz.py). Run it beside other work under
``nice -n 10``; it uses one core. Prints cases/s, the slowest case, and the refusals by kind.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uam_offboard.mission.fuzz import (  # noqa: E402
    case_seed,
    check_case,
    load_seeds,
    mutate,
    run_fuzz,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0, help="first case number")
    ap.add_argument("--text-share", type=float, default=0.25,
                    help="share of text cases (the rest mutate the parsed data)")
    ap.add_argument("--full", action="store_true",
                    help="data cases too go through YAML and the file (slower, end to end)")
    ap.add_argument("--missions", default=str(ROOT / "missions"), help="seed directory")
    ap.add_argument("--replay", type=int, metavar="CASE", help="run one case and show it")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    ap.add_argument("--worst", action="store_true",
                    help="time load_mission on hand-made worst cases (median of 5)")
    args = ap.parse_args(argv)
    if args.worst:
        return worst_cases()
    seeds = load_seeds(args.missions)
    with tempfile.TemporaryDirectory(prefix="fuzz_missions_") as tmp:
        if args.replay is not None:
            case = mutate(random.Random(case_seed(args.seed, args.replay)), seeds,
                          args.text_share)
            print(f"case {args.replay} ({case.kind}): {case.what}")
            if case.kind == "text":
                print(case.text)
            else:
                print(json.dumps(case.data, indent=1, default=repr)[:5000])
            print(check_case(case, Path(tmp) / "fuzz_case.yaml", full=args.full))
            return 0
        r = run_fuzz(args.cases, seeds, tmp, seed=args.seed, start=args.start,
                     clock=time.perf_counter, full=args.full, text_share=args.text_share,
                     stop_after_failures=100)
    out = {"cases": r.cases, "by_kind": r.by_kind, "valid": r.valid, "refused": r.refused,
           "failures": len(r.failures), "elapsed_s": round(r.elapsed_s, 2),
           "cases_per_s": round(r.cases_per_s, 1), "slowest_case": r.slowest_case,
           "slowest_s": round(r.slowest_s, 3), "seed": args.seed, "full": args.full}
    if args.json:
        out["refusals_by_kind"] = r.refusals_by_kind
        out["failure_cases"] = r.failures
        print(json.dumps(out, indent=2))
    else:
        print(" ".join(f"{k}={v}" for k, v in out.items()))
        for n, kind in sorted(((n, k) for k, n in r.refusals_by_kind.items()), reverse=True)[:25]:
            print(f"  {n:6d}  {kind}")
        for case, what, err in r.failures:
            print(f"FAIL case {case}: {what}\n     {err}")
    return 1 if r.failures else 0


def _worst_texts() -> dict[str, str]:
    from uam_offboard.config import MAX_FILE_BYTES, MAX_NODES

    hold = "segments:\n  - type: hold\n    duration_s: 5\n"
    n = MAX_FILE_BYTES - 200
    bomb = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    bomb += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 12)]
    verts = "\n".join(f"      - [{math.cos(k / 1000 * 6.283) * 3:.4f}, "
                      f"{math.sin(k / 1000 * 6.283) * 3:.4f}, 0]" for k in range(1000))
    return {
        "alias bomb 10^12": "\n".join(bomb) + "\n" + hold,
        "alias loop": "a: &x [1, *x]\n" + hold,
        "flow nesting, 64 KiB of [": "x: " + "[" * n,
        "block nesting, 40 levels": "".join("  " * k + f"k{k}:\n" for k in range(40)),
        f"flat list of {MAX_NODES} items": hold + "x: [" + "0," * MAX_NODES + "]\n",
        "64 KiB of comment lines": hold + "#\n" * (n // 2),
        "64 KiB description": hold + "description: " + "a" * n + "\n",
        "5000-digit number": hold + "loop_rate_hz: " + "9" * 5000 + "\n",
        "valid: 1000-vertex polygon": "segments:\n  - type: polygon\n    speed_m_s: 0.5\n"
                                      "    vertices_m:\n" + verts + "\n"
                                      "safety: {max_speed_m_s: 1}\n",
        "valid: 3000-leg polygon, 3494 s": "segments:\n  - type: polygon\n    speed_m_s: 0.5\n"
                                           "    laps: 1000\n    vertices_m: [[0,0,0],[0.1,0,0],"
                                           "[0.1,0.1,0]]\n",
        "valid: 3600 s spiral": "segments:\n  - {type: spiral, duration_s: 3600, climb_m_s: 0, "
                                "ramp_s: 2}\n",
    }


def worst_cases() -> int:
    from uam_offboard.errors import MissionError
    from uam_offboard.mission import load_mission

    load_mission(ROOT / "missions" / "hover.yaml")   # imports and numba out of the timing
    with tempfile.TemporaryDirectory(prefix="fuzz_worst_") as tmp:
        path = Path(tmp) / "worst.yaml"
        for name, text in _worst_texts().items():
            path.write_text(text, encoding="utf-8")
            times, outcome = [], ""
            for _ in range(5):
                t0 = time.perf_counter()
                try:
                    load_mission(path)
                    outcome = "valid"
                except MissionError as exc:
                    outcome = str(exc)[len(str(path)):][:70]
                times.append(time.perf_counter() - t0)
            times.sort()
            print(f"{times[2] * 1e3:8.1f} ms median ({times[-1] * 1e3:7.1f} max)  {name:34s} "
                  f"{len(text.encode()):6d} B  {outcome}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
