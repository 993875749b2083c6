#!/usr/bin/env python3
"""The linear position loop around PX4's attitude and rate loops, per campaign draw
(uam_offboard/control/leadlag.py; docs/control.md "The attitude lead and PX4's lag").

For each draw k of a campaign file: PX4's attitude P and rate P, I, D (the draw's
``att_p_scale``/``rate_*_scale`` of the sim's MC_* defaults), the motor time constant, the
setpoint and telemetry delays, and the mission's position gains, RBF and lead; prints the
draws closest to a limit cycle (stability by the Nyquist criterion, 1 / Ms, the gain margin
and where it would oscillate), and with ``--best-lead`` the lead that would maximise the
margin on that vehicle. ``--set`` overrides the mission's gains (``rbf_position.delta=0.5``,
``position.lam=1.5``, ``lead=0.05``), ``--runs FILE`` marks the draws that diverged in a
campaign's runs.jsonl.

    python tools/leadlag_margin.py campaigns/robustness_missions.yaml missions/hover.yaml
    python tools/leadlag_margin.py campaigns/robustness_missions.yaml missions/hover.yaml \\
        --runs campaign_out/robustness_missions/runs.jsonl --best-lead
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uam_offboard.campaign.spec import load_spec  # noqa: E402
from uam_offboard.control.leadlag import (  # noqa: E402
    InnerLoop,
    best_lead,
    margins,
    outer_from_config,
)
from uam_offboard.mission import load_mission  # noqa: E402


def inner_of_draw(f: dict, *, gyro_cutoff_hz: float = 40.0,
                  attitude_delay_s: float = 0.002) -> InnerLoop:
    """PX4's loops of a draw (the sim's defaults scaled as campaign/adapter.py does;
    ``indoor_mocap``'s 40 Hz gyro filter and 2 ms attitude delay)."""
    return InnerLoop(motor_time_constant_s=float(f["motor_time_constant_s"]),
                     gyro_cutoff_hz=gyro_cutoff_hz, attitude_delay_s=attitude_delay_s
                     ).scaled(att_p=f["att_p_scale"], rate_p=f["rate_p_scale"],
                              rate_i=f["rate_i_scale"], rate_d=f["rate_d_scale"])


def _config(mission, sets: list[str]):
    cfg, lead = mission.controller.config, mission.controller.attitude_lead_s
    for s in sets:
        key, _, val = s.partition("=")
        if key == "lead":
            lead = float(val)
            continue
        sec, _, field = key.partition(".")
        sub = getattr(cfg, sec)
        cur = getattr(sub, field)
        new = tuple(float(val) for _ in cur) if isinstance(cur, tuple) else float(val)
        cfg = dataclasses.replace(cfg, **{sec: dataclasses.replace(sub, **{field: new})})
    return cfg, lead


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    ap.add_argument("mission")
    ap.add_argument("--runs", type=int, default=None, help="draws 0..N-1 (default the spec's)")
    ap.add_argument("--jsonl", default=None, help="a campaign's runs.jsonl: mark its "
                    "diverged draws of this mission and controller cngftsm")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--best-lead", action="store_true")
    ap.add_argument("--show", type=int, default=12, help="list this many draws")
    ap.add_argument("--json", default=None, help="write every draw's margins here")
    a = ap.parse_args(argv)
    spec = load_spec(a.spec)
    m = load_mission(a.mission)
    cfg, lead = _config(m, a.set)
    n = a.runs or spec.runs
    diverged: set[int] = set()
    if a.jsonl:
        for line in Path(a.jsonl).read_text().splitlines():
            r = json.loads(line)
            if r.get("mission") == m.name and r.get("controller") == "cngftsm" and r["diverged"]:
                diverged.add(int(r["k"]))
    rows = []
    for k in range(n):
        f = spec.draw(k)
        inner = inner_of_draw(f)
        o = outer_from_config(cfg, rbf=m.controller.name == "cngftsm", lead_s=lead,
                              period_s=1.0 / m.loop_rate_hz,
                              setpoint_delay_s=float(f["setpoint_delay_s"]),
                              telemetry_delay_s=float(f["telemetry_delay_s"]))
        mg = margins(o, inner)
        row = {"k": k, "stable": mg.stable, "inv_ms": 1.0 / mg.peak_sensitivity,
               "gain_margin": mg.gain_margin, "w_osc_rad_s": mg.phase_crossover_rad_s,
               "phase_margin_deg": mg.phase_margin_deg, "diverged": k in diverged,
               "rate_p_scale": f["rate_p_scale"], "att_p_scale": f["att_p_scale"],
               "motor_s": f["motor_time_constant_s"], "sp_delay_s": f["setpoint_delay_s"]}
        if a.best_lead:
            bl, bm = best_lead(o, inner)
            row.update(best_lead_s=bl, best_inv_ms=1.0 / bm.peak_sensitivity)
        rows.append(row)
    rows_sorted = sorted(rows, key=lambda r: (r["stable"], r["inv_ms"]))
    print(f"{m.name}: alpha {cfg.position.alpha[0]:g}, lam {cfg.position.lam[0]:g}, RBF delta "
          f"{cfg.rbf_position.delta:g}, lead {lead:g} s; {n} draws of {spec.name}")
    for r in rows_sorted[:a.show]:
        extra = (f"  best lead {r['best_lead_s']:.2f} s -> 1/Ms {r['best_inv_ms']:.3f}"
                 if a.best_lead else "")
        print(f"  k={r['k']:3d} {'stable  ' if r['stable'] else 'UNSTABLE'} 1/Ms "
              f"{r['inv_ms']:.3f} GM {r['gain_margin']:.2f} at {r['w_osc_rad_s']:.1f} rad/s, "
              f"rate P {r['rate_p_scale']:.2f}x att P {r['att_p_scale']:.2f}x motor "
              f"{1e3 * r['motor_s']:.0f} ms sp delay {1e3 * r['sp_delay_s']:.0f} ms"
              f"{'  DIVERGED' if r['diverged'] else ''}{extra}")
    inv = np.array([r["inv_ms"] if r["stable"] else 0.0 for r in rows])
    print(f"  unstable {sum(not r['stable'] for r in rows)} of {n}; 1/Ms median "
          f"{np.median(inv):.3f}, p5 {np.percentile(inv, 5):.3f}, min {inv.min():.3f}")
    if diverged:
        rank = {r["k"]: i for i, r in enumerate(rows_sorted)}
        print("  diverged draws' rank (0 = least margin): "
              + ", ".join(f"k={k}: {rank[k]}" for k in sorted(diverged) if k in rank))
    if a.best_lead:
        b = np.array([r["best_inv_ms"] for r in rows])
        print(f"  with each vehicle's best lead: 1/Ms median {np.median(b):.3f}, "
              f"p5 {np.percentile(b, 5):.3f}, min {b.min():.3f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
