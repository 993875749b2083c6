#!/usr/bin/env python3
"""Fly a campaign's draws with the gain schedule from the inner loop, or with the shipped
gains (docs/campaigns.md, Results 9).

Each run is the campaign's own in-process flight (``campaign.adapter._fly``: the draw's
truth, link, wind and sim seed) of one controller; with ``--schedule`` its lead and position
RBF rate are the ones ``control.leadlag.scheduled_config`` picks for the draw's inner loop
(PX4's gains and motor constant of the draw, ``tools/leadlag_margin.inner_of_draw``: a
perfect identification) and its setpoint/telemetry delays - what
``build_offboard_control(..., inner_loop=...)`` would fly. The campaign CLI cannot pass a
per-draw inner loop, hence this tool.

    nice -n 10 python tools/leadlag_campaign.py campaigns/robustness_missions.yaml --schedule
    nice -n 10 python tools/leadlag_campaign.py campaigns/robustness_missions.yaml --shipped \\
        --draws 47,129,139,143 --controller smpid
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))


def _one(args) -> dict:
    from leadlag_margin import inner_of_draw

    from uam_offboard.campaign import adapter
    from uam_offboard.control.config import gains_from_mapping
    from uam_offboard.control.leadlag import scheduled_config
    r, schedule = args
    m = adapter._mission(r.mission)
    f = dict(r.factors)
    g = json.loads(adapter._gains_json(r.mission, r.controller))
    cfg = gains_from_mapping(r.controller.name, g)
    lead0 = m.controller.attitude_lead_s
    lead, d0 = lead0, cfg.rbf_position.delta
    d = d0
    if schedule:
        c2, lead, _ = scheduled_config(cfg, lead0, inner_of_draw(f),
                                       period_s=1.0 / m.loop_rate_hz,
                                       setpoint_delay_s=f["setpoint_delay_s"],
                                       telemetry_delay_s=f["telemetry_delay_s"])
        d = c2.rbf_position.delta
        if d != d0:
            g.setdefault("rbf_position", {})["delta"] = d
    f["attitude_lead_s"] = lead
    rec = {"k": r.k, "mission": r.mission_name, "controller": r.controller.label,
           "scheduled": bool(d != d0 or lead != lead0), "rbf_delta": d, "lead_s": lead}
    try:
        doc = adapter._fly(r.mission, r.controller.name, json.dumps(g, sort_keys=True), f,
                           r.sim_seed, False)
        ok = bool(doc["completed"]) and max(doc["max_abs_error_m"]) <= r.divergence_max_error_m
        rec.update(diverged=not ok, mean_error_m=max(doc["mean_abs_error_m"]) if ok else None)
    except Exception as exc:  # noqa: BLE001 - a failed flight is a result
        rec.update(diverged=True, mean_error_m=None, error=f"{type(exc).__name__}: {exc}")
    return rec


def _draws(text: str | None, n: int) -> list[int]:
    if not text:
        return list(range(n))
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def main(argv=None) -> int:
    from uam_offboard.campaign.spec import load_spec
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--schedule", action="store_true")
    mode.add_argument("--shipped", action="store_true")
    ap.add_argument("--controller", default="cngftsm", help="the spec's controller label")
    ap.add_argument("--draws", default=None, help="e.g. 0-29,47,129 (default: the spec's runs)")
    ap.add_argument("--only-scheduled", action="store_true",
                    help="fly only the draws the schedule changes (the others fly the "
                         "shipped gains, identically)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=None, help="write every run's record (JSON)")
    a = ap.parse_args(argv)
    spec = load_spec(a.spec)
    runs = [r for k in _draws(a.draws, spec.runs) for r in spec.runs_for(k)
            if r.controller.label == a.controller]
    if a.only_scheduled:
        from leadlag_margin import inner_of_draw

        from uam_offboard.campaign import adapter
        from uam_offboard.control.config import gains_from_mapping
        from uam_offboard.control.leadlag import scheduled_config
        keep = []
        for r in runs:
            m = adapter._mission(r.mission)
            cfg = gains_from_mapping(r.controller.name,
                                     json.loads(adapter._gains_json(r.mission, r.controller)))
            c2, lead, _ = scheduled_config(
                cfg, m.controller.attitude_lead_s, inner_of_draw(r.factors),
                period_s=1.0 / m.loop_rate_hz, setpoint_delay_s=r.factors["setpoint_delay_s"],
                telemetry_delay_s=r.factors["telemetry_delay_s"])
            if c2 != cfg or lead != m.controller.attitude_lead_s:
                keep.append(r)
        runs = keep
    with ProcessPoolExecutor(max(1, a.jobs)) as ex:
        recs = list(ex.map(_one, [(r, a.schedule) for r in runs], chunksize=4))
    for mis in sorted({r["mission"] for r in recs}):
        rs = [r for r in recs if r["mission"] == mis]
        errs = [1e3 * r["mean_error_m"] for r in rs if not r["diverged"]]
        div = [r["k"] for r in rs if r["diverged"]]
        stats = (f"median {np.median(errs):.2f} / p95 {np.percentile(errs, 95):.2f} / max "
                 f"{max(errs):.2f} mm" if errs else "no completed run")
        print(f"{a.controller} {'schedule' if a.schedule else 'shipped'} {mis}: {len(rs)} runs, "
              f"diverged {len(div)} {div}, {stats}, scheduled {sum(r['scheduled'] for r in rs)}")
    if a.out:
        Path(a.out).write_text(json.dumps(recs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
