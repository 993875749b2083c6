#!/usr/bin/env python3
"""Bit-identity across trees (branch ``commander``, issue 13 item 5): fly a fixed set of
seeded offline flights and print one SHA-256 per flight and one of them all.

Run it in two trees and compare the digests (``PYTHONPATH=/path/to/other/tree python
tools/commander_speed_golden.py`` flies the other tree's code with the same script)::

    python tools/commander_speed_golden.py            # digests
    python tools/commander_speed_golden.py --only polygon_clean -v

What is hashed, per flight: the flight summary (``fly_offline``'s dict, trace included),
and at every ``Commander.update`` the commander's output to the vehicle (the vehicle's
setpoint array and mode, its plant state), the commander's mode, arming, battery, the
texts it returned, so a change in the commander's rules or the numbers it hands the
vehicle shows up at the tick where it happens (``-v`` prints the first differing tick
when given ``--dump``/``--against`` files). Events are injected from a wrapper around
``Commander.update`` (which every tree calls once per tick): a low battery with Land at
critical, a geofence breach (Hold), a pilot moving the sticks (take-over to Position), sticks
that then go silent (manual-control loss), an offboard loss (COM_OF_LOSS_T made tiny).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in sorted(x.items(), key=lambda kv: str(kv[0]))}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return {"nd": x.dtype.str, "shape": list(x.shape), "hex": x.tobytes().hex()}
    if isinstance(x, float | np.floating):
        return float(x).hex()
    if isinstance(x, np.integer | np.bool_):
        return x.item()
    if hasattr(x, "value") and hasattr(x, "name"):         # enums
        return str(x)
    return x


class _Recorder:
    """Wraps Commander.update: hashes what the commander did each tick, injects events."""

    def __init__(self, events=()):
        self.events = list(events)    # (t_s, callable(cmd, t_s))
        self.rows: list[str] = []
        self.h = hashlib.sha256()

    def install(self, monkey):
        from uam_offboard.sim.commander import Commander
        orig = Commander.update
        rec = self

        def update(self, t_s):
            while rec.events and rec.events[0][0] <= t_s:
                _, fn = rec.events.pop(0)
                fn(self, t_s)
            out = orig(self, t_s)
            v = self.vehicle
            texts = []
            for o in out:
                m = o.msg
                texts.append(m if isinstance(m, int) else f"{m.get_type()}:{getattr(m, 'text', b'')!r}")
            row = json.dumps([float(t_s).hex(), self.mode.name, bool(self.armed),
                              float(self.battery.remaining).hex(), int(self.battery.warning),
                              v._sp.tobytes().hex(), int(v._mode), v._x.tobytes().hex(),
                              texts, self.failsafe_reason, self.setpoints_refused,
                              self._sp_last_t if math.isinf(self._sp_last_t)
                              else float(self._sp_last_t).hex()])
            rec.h.update(row.encode())
            rec.rows.append(row)
            return out

        monkey.append((Commander, "update", orig))
        Commander.update = update


def _manual(throttle=0.5, roll=0.0, pitch=0.0, yaw=0.0):
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink
    # MANUAL_CONTROL: x pitch, y roll, z throttle 0..1000, r yaw (-1000..1000)
    return mavlink.MAVLink_manual_control_message(1, int(pitch * 1000), int(roll * 1000),
                                                  int(throttle * 1000), int(yaw * 1000), 0)


def _sticks(throttle=0.5, roll=0.0):
    def fn(cmd, t):
        cmd.handle_message(_manual(throttle, roll), t)
    return fn


def _param(name, value):
    def fn(cmd, t):
        why = cmd.params.set(name, value)
        assert why is None, why
        if name == "UAM_BAT_START":
            from uam_offboard.sim.battery import Battery
            cmd.battery = Battery(remaining=float(value))
    return fn


def _flights():
    from uam_offboard.app.offline import OfflineOptions
    poly = str(MISSIONS / "polygon_1m8.yaml")
    lossy = dict(setpoint_jitter_s=0.003, setpoint_loss_frac=0.02, telemetry_jitter_s=0.002,
                 telemetry_loss_frac=0.03)
    base = OfflineOptions(keep_trace=True, seed=3)
    short = dataclasses.replace(base, land=True, max_time_s=40.0)
    F = {}
    F["polygon_clean_landed"] = (poly, base, [])
    F["polygon_lossy"] = (poly, dataclasses.replace(base, land=False, **lossy), [])
    F["polygon_messages"] = (poly, dataclasses.replace(base, land=False,
                                                       setpoint_messages=True), [])
    F["polygon_messages_lossy"] = (poly, dataclasses.replace(base, land=False,
                                                             setpoint_messages=True,
                                                             **lossy), [])
    F["polygon_250hz_no_arm_telemetry"] = (poly, dataclasses.replace(
        base, land=False, rate_hz=250.0, telemetry_delay_s=0.001, arm_telemetry=False), [])
    F["polygon_wind2"] = (poly, dataclasses.replace(base, land=False, wind_gear=2), [])
    for m in ("hover", "spiral", "square"):
        F[f"{m}_landed"] = (str(MISSIONS / f"{m}.yaml"), base, [])
    # events
    F["battery_land"] = (poly, short, [
        (0.0, _param("UAM_BAT_FLIGHT_S", 10.0)), (0.0, _param("COM_LOW_BAT_ACT", 2)),
        (0.0, _param("UAM_BAT_START", 0.9))])
    F["battery_rtl_lossy"] = (poly, dataclasses.replace(short, **lossy), [
        (0.0, _param("UAM_BAT_FLIGHT_S", 12.0)), (0.0, _param("COM_LOW_BAT_ACT", 3)),
        (0.0, _param("UAM_BAT_START", 0.95))])
    F["geofence_hold"] = (poly, short, [(12.0, _param("GF_MAX_HOR_DIST", 0.4))])
    F["geofence_alt_land"] = (poly, short, [(0.0, _param("GF_ACTION", 5)),
                                            (9.0, _param("GF_MAX_VER_DIST", 1.0))])
    F["pilot_takeover"] = (poly, short, [(0.0, _param("COM_RC_OVERRIDE", 3))]
                           + [(t, _sticks()) for t in np.arange(5.0, 14.0, 0.05)]
                           + [(14.0, _sticks(0.5, 0.8))]
                           + [(t, _sticks(0.5, 0.8)) for t in np.arange(14.05, 20.0, 0.05)])
    F["sticks_then_silent_rcl"] = (poly, short, [(t, _sticks()) for t in
                                                 np.arange(4.0, 15.0, 0.05)])
    F["offboard_loss"] = (poly, short, [(16.0, _param("COM_OF_LOSS_T", 0.0))])
    F["offboard_loss_land_lossy"] = (poly, dataclasses.replace(short, **lossy), [
        (0.0, _param("COM_OBL_RC_ACT", 4)), (17.0, _param("COM_OF_LOSS_T", 0.0))])
    F["offboard_entry_rule"] = (poly, short, [(0.0, _param("UAM_OF_ENTRY_T", 0.3)),
                                              (0.0, _param("UAM_OF_STALE_T", 0.5))])
    F["polygon_200hz_3ms"] = (poly, dataclasses.replace(base, land=False, rate_hz=200.0,
                                                        telemetry_delay_s=0.003), [])
    return F


def _campaign_runs():
    """8 draws of campaigns/robustness.yaml and the default-factor run with its twin."""
    from uam_offboard.campaign.spec import load_spec, spec_from_mapping
    s = load_spec(ROOT / "campaigns" / "robustness.yaml")
    runs = []
    for k in range(8):
        runs += [("robustness", r) for r in s.runs_for(k) if r.controller.name == "cngftsm"][:1]
    d = spec_from_mapping({"seed": 1, "missions": [str(MISSIONS / "polygon_1m8.yaml")],
                           "controllers": ["cngftsm"], "robustness": True}, file="golden")
    runs += [("default", r) for r in d.runs_for(0)]
    return runs


def fly_all(only=None):
    from uam_offboard.app.offline import fly_offline
    from uam_offboard.campaign.adapter import fly_run
    from uam_offboard.mission import load_mission
    out = {}
    for name, (path, opts, events) in _flights().items():
        if only and not name.startswith(only):
            continue
        rec = _Recorder(sorted(events, key=lambda e: e[0]))
        saved = []
        rec.install(saved)
        try:
            doc = fly_offline(load_mission(path), options=opts)
        finally:
            for obj, attr, fn in saved:
                setattr(obj, attr, fn)
        h = hashlib.sha256(json.dumps(_plain(doc)).encode())
        h.update(rec.h.digest())
        out[name] = (h.hexdigest(), doc, rec.rows)
    if not only or only.startswith("campaign"):
        for src, r in _campaign_runs():
            rec = _Recorder()
            saved = []
            rec.install(saved)
            try:
                d = fly_run(r)
            finally:
                for obj, attr, fn in saved:
                    setattr(obj, attr, fn)
            d = {k: v for k, v in d.items() if k not in ("cpu_s", "wall_s", "pid")}
            h = hashlib.sha256(json.dumps(_plain(d)).encode())
            h.update(rec.h.digest())
            out[f"campaign_{src}_{r.k}_{Path(r.mission).stem}_{r.controller.label}"] = (h.hexdigest(), d, rec.rows)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=None, help="flight name prefix")
    ap.add_argument("--dump", default=None, help="write every flight's rows to this JSON")
    ap.add_argument("--against", default=None, help="compare with a --dump file")
    ap.add_argument("-v", action="store_true", help="print each summary's key figures")
    a = ap.parse_args(argv)
    res = fly_all(a.only)
    total = hashlib.sha256()
    for name, (h, doc, _rows) in res.items():
        total.update(h.encode())
        extra = ""
        if a.v:
            extra = (f" completed={doc.get('completed')} failsafes="
                     f"{[f.get('kind', f) if isinstance(f, dict) else f for f in (doc.get('failsafes') or [])]}"
                     f" exit={doc.get('exit_code')}")
        print(f"{h[:16]} {name}{extra}")
    import uam_offboard
    print(f"{total.hexdigest()} ALL ({len(res)} flights; {Path(uam_offboard.__file__).parent})")
    if a.dump:
        Path(a.dump).write_text(json.dumps({k: v[2] for k, v in res.items()}))
    if a.against:
        other = json.loads(Path(a.against).read_text())
        for name, (_h, _d, rows) in res.items():
            o = other.get(name)
            if o is None:
                continue
            for i, (r1, r2) in enumerate(zip(rows, o, strict=False)):
                if r1 != r2:
                    print(f"{name}: first difference at update {i}:\n  {r1[:300]}\n  {r2[:300]}")
                    break
            else:
                if len(rows) != len(o):
                    print(f"{name}: {len(rows)} updates against {len(o)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
