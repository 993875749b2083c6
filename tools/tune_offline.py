#!/usr/bin/env python3
"""Grid search of a mission's controller gains: a thin front end that builds a campaign over
gains (``uam-offboard campaign``, docs/campaigns.md "Gains grids") and prints its table.

    python tools/tune_offline.py missions/polygon_1m8.yaml \\
        --grid alpha=2,3 lam=2,3 delta=0.3,0.5 --runs 30 --jobs 2

Each gain set flies the same draws of a field spread: by default the factors of
``campaigns/gains_cngftsm.yaml`` (the robustness campaign's spread), or ``--spread FILE``
(any campaign file: its ``factors`` and ``seed``), or ``--delays D1,D2`` for the old
fixed-delay check (setpoint delay drawn from those values, nothing else randomized). Grid
keys: ``alpha``, ``lam`` (the position surface, all three axes), ``delta``, ``width``
(``rbf_position``), ``bl`` (``position.boundary_layer``); the attitude lead is a factor
(``attitude_lead_s``) of the campaign, not a gain. Unlisted keys keep the mission's values.
The results are a campaign's (``--out``, default a temporary folder): ``runs.jsonl``,
``report.md``, figures. For a permanent grid write the campaign file itself (see
campaigns/gains_cngftsm.yaml); ``--print-spec`` prints the one this builds.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GAINS = {"alpha": "position.alpha", "lam": "position.lam", "bl": "position.boundary_layer",
         "delta": "rbf_position.delta", "width": "rbf_position.width"}
PER_AXIS = {"alpha", "lam"}
SPREAD = ROOT / "campaigns" / "gains_cngftsm.yaml"


def build_spec(mission: str, grid: list[str], *, runs: int, spread: str | None,
               delays: str | None) -> dict:
    """The campaign mapping for ``spec_from_mapping`` (SystemExit naming a bad item)."""
    axes = {}
    for it in grid:
        key, _, vals = it.partition("=")
        if key not in GAINS or not vals:
            hint = (" (the attitude lead is the campaign factor attitude_lead_s)"
                    if key == "lead" else "")
            raise SystemExit(f"--grid {it!r}: expected KEY=V1,V2,... with KEY one of "
                             f"{sorted(GAINS)}{hint}")
        try:
            vs = [float(v) for v in vals.split(",")]
        except ValueError:
            raise SystemExit(f"--grid {it!r}: expected numbers") from None
        axes[GAINS[key]] = [[v] * 3 for v in vs] if key in PER_AXIS else vs
    if not axes:
        raise SystemExit("--grid: expected at least one KEY=V1,V2,...")
    src = yaml.safe_load(Path(spread or SPREAD).read_text())
    if delays:
        factors = {"setpoint_delay_s": {"dist": "choice",
                                        "values": [float(d) for d in delays.split(",")]}}
    else:
        factors = src.get("factors") or {}
    law = (yaml.safe_load(Path(mission).read_text()).get("controller") or {}).get(
        "name", "cngftsm")
    return {"name": f"tune_{Path(mission).stem}", "seed": int(src.get("seed", 0)),
            "runs": runs, "robustness": False, "missions": [str(Path(mission).resolve())],
            "gains_grid": [{"name": law, "base": "mission", "grid": axes}],
            "factors": factors}


def main(argv: list[str] | None = None) -> int:
    from uam_offboard.campaign.analysis import table, write_report
    from uam_offboard.campaign.execute import run_campaign
    from uam_offboard.campaign.spec import spec_from_mapping

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission")
    ap.add_argument("--grid", nargs="*", default=[], help="KEY=V1,V2,...")
    ap.add_argument("--runs", type=int, default=30, help="draws per gain set (default 30)")
    ap.add_argument("--spread", help="campaign file whose factors and seed to use")
    ap.add_argument("--delays", help="setpoint delays [s] instead of a spread")
    ap.add_argument("--jobs", type=int, help="local processes (default: all cores)")
    ap.add_argument("--out", help="results folder (default: a temporary one)")
    ap.add_argument("--print-spec", action="store_true", help="print the campaign file")
    ap.add_argument("--seeds", help="(old flag) 1-6 or 1,4,7: as many draws as seeds")
    args = ap.parse_args(argv)
    if args.seeds:      # the campaign draws its own seeds: keep only their number
        a_, dash, b_ = args.seeds.partition("-")
        args.runs = int(b_) - int(a_) + 1 if dash else len(args.seeds.split(","))
    doc = build_spec(args.mission, args.grid, runs=args.runs, spread=args.spread,
                     delays=args.delays)
    if args.print_spec:
        print(yaml.safe_dump(doc, sort_keys=False))
        return 0
    spec = spec_from_mapping(doc, file=f"tune_offline({args.mission})")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        recs = run_campaign(spec, out, jobs=args.jobs, quiet=True)
        print(table(write_report(spec, recs, out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
