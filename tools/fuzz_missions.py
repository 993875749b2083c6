#!/usr/bin/env python3
"""Fuzz the mission loader with seeded mutations of the shipped missions (issue 11, item 7).

    python tools/fuzz_missions.py                      # 100,000 cases, seed 0
    python tools/fuzz_missions.py --cases 20000 --seed 3 --full --text-share 0.5
    python tools/fuzz_missions.py --replay 4711 --seed 3   # show one case and its outcome

Every case must end as a valid mission or as ONE line naming the file (a MissionError);
anything else is printed with the case number that reproduces it. The suite runs a smaller
count of the same generator (tests/unit/test_mission_fuzz.py). Run it beside other work under
``nice -n 10``; it uses one core. Prints cases/s, the slowest case, and the refusals by kind.
"""

from __future__ import annotations

import argparse
import json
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
    args = ap.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
