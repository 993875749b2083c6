"""One seeded campaign run flown both ways (issue 13, item 2): ``campaign --run K`` in
process, and the mission + simulator settings it writes (``--write-mission``) flown by
``uam-offboard fly --sim`` over MAVLink (MAVSDK <-> the simulator process). The per-axis
mean errors must be the same size.

Tolerance: |a - b| < 4 mm + half the larger, per axis, as the offline/fly parity test
(tests/integration/test_fly_offline_parity.py). The two flights share the mission, the
controller and its gains, the Eq. (39)-(40) disturbance, the wind schedule, the sensor
profile and the sim seed, but not the transport: over MAVLink the telemetry arrives at the
sim's 50 Hz stream rates with the host's real, load-dependent latencies, the ticks are the
event loop's and the disturbance profile's clock starts when the sim process sees the
take-off; in process the ticks are exact, the latencies fixed (10 ms setpoint, 2 ms
telemetry). Sensor noise and gusts are therefore different realisations, and the errors can
be compared in size, not digit by digit. Observed on the loaded 2-core host: see the
PRINTed line (docs/campaigns.md records a pair)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_fly_support import fly_env

from uam_offboard.mission import load_mission

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "campaigns" / "missions" / "hover_short.yaml"


def test_one_seeded_run_in_process_and_over_mavlink(tmp_path):
    spec = tmp_path / "both.yaml"
    spec.write_text(yaml.safe_dump({
        "name": "both_ways", "seed": 11, "runs": 1, "robustness": False,
        "missions": [str(HOVER)], "controllers": ["cngftsm"],
        "factors": {"disturbance": "paper", "estimator_profile": "indoor_mocap",
                    "wind_schedule": "0:0,4:1"}}))
    r = subprocess.run([sys.executable, "-m", "uam_offboard", "campaign", str(spec),
                        "--out", str(tmp_path / "out"), "--run", "0",
                        "--write-mission", str(tmp_path / "m")],
                       capture_output=True, text=True, timeout=300, cwd=ROOT, env=fly_env())
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout.splitlines()[0])
    assert rec["error"] is None and not rec["diverged"]
    path = tmp_path / "m" / "hover_short_cngftsm_k0.yaml"
    settings = json.loads(path.with_suffix(".settings.json").read_text())
    assert settings["not_expressed"] == {}          # the file carries the whole draw
    m = load_mission(path)
    assert m.sim.disturbance == "paper" and m.sim.wind_schedule_text() == "0:0,4:1"
    assert m.sim.seed == settings["sim_seed"]
    # this test is about the errors, not the 0.3 s staleness rule (it has its own tests):
    # beside a CPU hog the real-time flight tripped it at 0.41 s once
    raw = yaml.safe_load(path.read_text())
    raw.setdefault("safety", {})["stale_telemetry_s"] = 1.0
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    out = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "uam_offboard", "fly", str(path), "--sim", "--quiet",
         "--summary", str(out), "--log-dir", str(tmp_path / "logs")],
        env=fly_env(), capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    online = json.loads(out.read_text())
    e_on, e_off = online["mean_abs_error_m"], rec["mean_abs_error_m"]
    print(f"\nBOTH-WAYS mean_abs_error_m mavlink={e_on} in_process={e_off}")
    for a, b in zip(e_on, e_off, strict=True):
        assert abs(a - b) < 0.004 + 0.5 * max(a, b), (e_on, e_off)
