"""One mission flown both ways - the offline driver (``app/offline.py``: the simulator's
vehicle in process) and ``uam-offboard fly --sim`` (MAVSDK over MAVLink to the simulator
process) - goes through the same phases and ends with errors of the same size: both drive
the one flight core (``uam_offboard.flight``)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml
from test_fly_support import MISSIONS, fly_env, write_mission

from uam_offboard.app.offline import OfflineOptions, fly_offline
from uam_offboard.mission import load_mission

pytestmark = pytest.mark.integration


def test_offline_and_fly_sim_fly_the_same_phases_with_the_same_errors(tmp_path):
    sim = {"wind_gear": 1, "disturbance": "paper", "seed": 4, "turbulence": False}
    base = yaml.safe_load((MISSIONS / "polygon_1m8.yaml").read_text())
    if "wind_schedule" in base.get("sim", {}):
        sim["wind_schedule"] = None          # a constant gear (the file may ship a schedule)
    path = write_mission(
        tmp_path, "polygon_1m8", name="parity",
        takeoff={"altitude_m": 1.5, "settle_s": 1.0},
        segments=[{"type": "hold", "duration_s": 6.0}], sim=sim)
    out = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "uam_offboard", "fly", str(path), "--sim", "--quiet",
         "--summary", str(out), "--log-dir", str(tmp_path / "logs")],
        env=fly_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    online = json.loads(out.read_text())
    offline = fly_offline(load_mission(path), options=OfflineOptions())
    steps_on = [p["step"] for p in online["phases"]]
    steps_off = [p["step"] for p in offline["phases"]]
    assert steps_on == steps_off == ["preflight", "arming", "taking_off", "prestream",
                                     "engaging", "approach", "settle", "tracking",
                                     "landing", "await_disarm", "done"]
    assert online["end_kind"] == offline["end_kind"] == "completed"
    assert online["exit_code"] == offline["exit_code"] == 0
    # the same phase lengths where the flight's rules set them (closed form: settle, track)
    def dur(doc, step):
        ph = doc["phases"]
        i = [p["step"] for p in ph].index(step)
        return ph[i + 1]["t_s"] - ph[i]["t_s"]
    for step, want in (("settle", 1.0), ("tracking", 6.0), ("prestream", 1.3)):
        assert dur(online, step) == pytest.approx(want, abs=0.05), step
        assert dur(offline, step) == pytest.approx(want, abs=0.02), step
    e_on, e_off = online["mean_abs_error_m"], offline["mean_abs_error_m"]
    print(f"\nPARITY mean_abs_error_m online={e_on} offline={e_off}")
    # the same size: within 4 mm + half the larger (transport and the host's timing differ;
    # observed on a loaded 2-core host: [42, 31, 44] mm over MAVLink, [33, 18, 29] offline)
    for a, b in zip(e_on, e_off, strict=True):
        assert abs(a - b) < 0.004 + 0.5 * max(a, b), (e_on, e_off)
