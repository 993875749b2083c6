"""``uam-offboard fly`` flies missions to the end: MAVSDK against the built-in sim, real time.

- the main job's path: ``uam-offboard fly MISSION --sim`` as a process (the sim is its child)
  on a shortened hover mission with the paper's arm swing: completes, lands, disarms, the
  arm followed the commanded joints, summary and flight log written;
- a shortened polygon at 1.8 m in the sim's second wind gear (the README's mission with its
  shipped gains, fewer sides): mean tracking error within the paper's 0.02 m per axis;
- bad mission files: ``fly`` exits 2 with one line and never talks to the vehicle.

Bounds: 0.02 m is the paper's flight-test figure (Section 6). The short hover has the arm
swinging (the COM moves by up to 0.1 m) and no wind: 0.02 m per axis as well.
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from test_fly_support import MODE_OFFBOARD, GcsMonitor, fly_env, write_mission

from uam_offboard.app.runner import FlightRunner, FlyOptions
from uam_offboard.cli import main
from uam_offboard.link import ARM_RAD_PER_UNIT
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams
from uam_offboard.records import Phase, read_flight_log
from uam_offboard.sim.launch import free_udp_port, run_sim_process

pytestmark = pytest.mark.integration

PAPER_BOUND_M = 0.02


def test_fly_sim_hover_with_arm_swing_completes_and_lands(tmp_path):
    mission = write_mission(
        tmp_path, "hover", takeoff={"altitude_m": 1.2, "settle_s": 1.0},
        segments=[{"type": "hold", "duration_s": 5.0}],
        sim={"disturbance": "none", "wind_gear": 0, "seed": 1},
        safety={"stale_telemetry_s": 1.0})   # load, not staleness: see the polygon test
    out = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "uam_offboard", "fly", str(mission), "--sim", "--quiet",
         "--summary", str(out), "--log-dir", str(tmp_path / "logs")],
        env=fly_env(), capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(out.read_text())
    assert s["completed"] is True and s["failsafes"] == []
    assert s["end"] == "mission completed, landed"
    assert all(e < PAPER_BOUND_M for e in s["mean_abs_error_m"]), s["mean_abs_error_m"]
    assert s["tracking_samples"] > 100 and s["tracking_span_s"] == pytest.approx(5.0, abs=0.2)
    # the loop ran at its rate, less the deadlines this VM's timer makes it miss (those are
    # counted, and measured in tools/bench_app.py; a tight bound here would only flake)
    assert 50.0 < s["loop"]["rate_hz"] <= 101.0
    assert s["link"]["arm_commands"] > 50 and s["link"]["arm_commands_failed"] == 0
    log = read_flight_log(s["flight_log"] + ".csv")
    assert log.complete
    track = log["phase"] == int(Phase.TRACKING)
    # the arm followed the paper's swing through DO_SET_ACTUATOR (servo lag, clip of phi2)
    q, q_ref = log["arm_rad"][track], log["ref_arm_rad"][track]
    assert np.abs(q[:, 0]).max() > 0.3, "joint 1 did not move"
    assert np.median(np.abs(q - q_ref)) < 0.1
    # the log's error agrees with the summary's (same samples, reference at the tick)
    e = log["ref_pos_ned_m"][track] - log["pos_ned_m"][track]
    assert np.mean(np.abs(e), axis=0) == pytest.approx(s["mean_abs_error_m"], abs=0.005)
    assert log["phase"][-1] in (int(Phase.LANDING), int(Phase.LANDED))
    assert np.all(log["ctrl_valid"][track] == 1)


def test_polygon_in_wind_gear_2_tracks_within_the_papers_bound(tmp_path):
    base = load_mission("missions/polygon_1m8.yaml")
    sides = [[0.0, 0.0, 0.0], [0.25, -0.4330127, 0.0], [0.75, -0.4330127, 0.0],
             [1.0, 0.0, 0.0]]
    mission = write_mission(
        tmp_path, "polygon_1m8",
        takeoff={"altitude_m": 1.8, "settle_s": 1.0},
        # this test is about tracking; the 0.3 s staleness rule has its own tests
        # (test_fly_failsafes). Beside one CPU hog on 2 cores the sim's telemetry reached
        # the app 0.306-0.309 s late in 2 of 3 runs (issue 11, item 9), tripping it here.
        safety={"stale_telemetry_s": 1.0},
        segments=[{"type": "hold", "duration_s": 1.0},
                  {"type": "polygon", "vertices_m": sides, "speed_m_s": 0.3,
                   "accel_m_s2": 0.3, "laps": 1}])
    m = load_mission(mission)
    assert m.sim.wind_gear == 2 and m.controller.gains == base.controller.gains
    port, gcs = free_udp_port(), free_udp_port()
    with GcsMonitor(gcs) as mon, run_sim_process(
            offboard_port=port, gcs_port=gcs,
            args=["--wind", "2", "--seed", str(m.sim.seed)]) as sim:
        runner = FlightRunner(m, FlyOptions(connect=f"udpin://127.0.0.1:{port}",
                                            log_dir=str(tmp_path), quiet=True,
                                            handle_sigint=False),
                              params=UamParams.paper())
        s = asyncio.run(runner.run())
        mon.wait_for(lambda: mon.armed_now is False, 5.0, "disarmed")
    assert sim.stats is not None
    assert s["completed"] is True, s["failsafes"]
    assert max(s["mean_abs_error_m"]) < PAPER_BOUND_M, s["mean_abs_error_m"]
    assert max(s["max_abs_error_m"]) < 0.15
    assert math.isfinite(s["convergence_time_s"]) and s["convergence_time_s"] < 2.0
    assert mon.first_time(MODE_OFFBOARD) is not None
    # the sim's truth side channel was logged: the wind pushes east (NED +y) ~ 1-3 N
    log = read_flight_log(runner.flight_log.paths["csv"])
    drag_west = log.truth["dist_p_zup_n"][:, 1]
    assert log.truth["dist_p_zup_n"].shape[0] > 50
    assert np.median(drag_west) < -0.5           # z-up y is west: the push is eastward
    # and the RBF learnt a disturbance of that sign (an acceleration, Eq. 28)
    track = log["phase"] == int(Phase.TRACKING)
    assert np.median(log["f_hat_pos_zup_m_s2"][track, 1]) < 0.0
    # the log holds what the law used: replaying it reproduces the flown commands
    from uam_offboard.cli import main

    assert main(["replay", str(runner.flight_log.paths["csv"]), "--controller", "cngftsm",
                 "--check"]) == 0


BAD = {
    "yaml": ("segments: [\n", "YAML"),
    "unknown key": ("segments:\n  - type: hold\n    duration_s: 1\nspeed: 3\n", "speed"),
    "nan": ("segments:\n  - type: hold\n    duration_s: .nan\n", "duration_s"),
    "range": ("loop_rate_hz: 900\nsegments:\n  - type: hold\n    duration_s: 1\n",
              "loop_rate_hz"),
}


def test_bad_mission_files_exit_2_before_touching_the_vehicle(tmp_path, capsys):
    port, gcs = free_udp_port(), free_udp_port()
    with GcsMonitor(gcs) as mon, run_sim_process(offboard_port=port, gcs_port=gcs) as sim:
        url = f"udpin://127.0.0.1:{port}"
        for name, (text, key) in BAD.items():
            path = tmp_path / f"{name.replace(' ', '_')}.yaml"
            path.write_text(text)
            assert main(["fly", str(path), "--connect", url, "--quiet"]) == 2, name
            err = capsys.readouterr().err.strip()
            assert err.count("\n") == 0 and str(path) in err and key in err, err
        assert main(["fly", str(tmp_path / "missing.yaml"), "--connect", url]) == 2
        assert "file not found" in capsys.readouterr().err
        # as a process too (the command line the user runs), with --sim: no sim is started
        proc = subprocess.run([sys.executable, "-m", "uam_offboard", "fly",
                               str(tmp_path / "nan.yaml"), "--sim"], env=fly_env(),
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and "duration_s" in proc.stderr
        assert "Traceback" not in proc.stderr and "starting the simulator" not in proc.stdout
        mon.wait_for(lambda: len(mon.heartbeats) >= 2, 5.0, "two heartbeats")
    assert not mon.ever_armed
    # nothing ever reached the vehicle's offboard/API link
    assert sim.stats["links"][0]["offboard"]["rx_messages"] == 0


def test_arm_mapping_matches_the_sim():
    from uam_offboard.sim.commander import ARM_JOINT_RAD_PER_UNIT

    assert ARM_RAD_PER_UNIT == ARM_JOINT_RAD_PER_UNIT
