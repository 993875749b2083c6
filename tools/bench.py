#!/usr/bin/env python3
"""The project's benchmark entry point.

Runs every ``tools/bench_*.py`` module's ``BENCHES`` (name -> callable returning a dict of
figures) and prints a table, or JSON with ``--json``. Figures are medians (or ratios) over
repeated runs, never pass/fail assertions: compare them with the targets in the issues.

    python tools/bench.py                 # everything
    python tools/bench.py --only model    # benches whose name starts with "model"
    python tools/bench.py --json          # machine-readable
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def discover():
    benches = {}
    for path in sorted(HERE.glob("bench_*.py")):
        spec = importlib.util.spec_from_file_location(path.stem, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        for name, fn in getattr(mod, "BENCHES", {}).items():
            benches[name] = fn
    return benches


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--only", action="append", default=[], help="name prefix to run")
    ap.add_argument("--list", action="store_true", help="list the benchmarks")
    args = ap.parse_args(argv)
    benches = discover()
    if args.list:
        print("\n".join(benches))
        return 0
    results = {}
    for name, fn in benches.items():
        if args.only and not any(name.startswith(p) for p in args.only):
            continue
        t0 = time.perf_counter()
        figures = fn()
        figures["bench_wall_s"] = round(time.perf_counter() - t0, 3)
        results[name] = figures
        if not args.json:
            print(f"{name}:")
            for k, v in figures.items():
                print(f"  {k:<34} {v}")
    if args.json:
        print(json.dumps({"machine": {"python": sys.version.split()[0],
                                      "platform": platform.platform(),
                                      "processor": platform.machine()},
                          "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
