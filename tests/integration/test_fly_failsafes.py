"""``uam-offboard fly`` failsafes, for real: MAVSDK against the built-in sim on loopback.

Each test starts its own sim (real time: the app's clock is the wall clock, so ``--speed``
would change the physics the controller sees), watches the vehicle independently on the
sim's GCS link (pymavlink) and checks what the *vehicle* did, not only what the app says:

- a stalled control loop (the event loop blocked 2 s) -> the watchdog thread switches the
  vehicle to Hold while the loop is still blocked; then land, disarm;
- stale telemetry (the vehicle->app direction dropped 0.6 s) -> Hold, then land;
- a lost link (both directions dropped 3 s) -> the vehicle's own offboard-loss failsafe
  acts, the app says so, and lands once the link is back;
- Ctrl-C (SIGINT to a ``uam-offboard fly`` process) mid-flight -> Hold, Land, disarmed,
  exit 130.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from test_fly_support import (
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    GcsMonitor,
    LinkProxy,
    fly_env,
    write_mission,
)

from uam_offboard.app.runner import FlightRunner, FlyOptions
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams
from uam_offboard.records import Phase, read_flight_log
from uam_offboard.sim.launch import free_udp_port, run_sim_process

pytestmark = pytest.mark.integration


def short_hover(tmp_path, hold_s: float = 6.0):
    """A 1 m hover with the polygon mission's gains, calm air: a quick flight."""
    return write_mission(
        tmp_path, "polygon_1m8", name="failsafe-hover",
        takeoff={"altitude_m": 1.0, "settle_s": 0.5},
        segments=[{"type": "hold", "duration_s": hold_s}],
        sim={"wind_gear": 0, "wind_schedule": None, "disturbance": "none", "seed": 3,
             "turbulence": False},
        safety={"geofence": {"shape": "cylinder", "radius_m": 5.0, "max_altitude_m": 4.0},
                "min_altitude_m": 0.5, "max_speed_m_s": 1.0, "max_tilt_deg": 25.0})


def fly_in_process(mission_path, url, log_dir, tick_hook=None) -> tuple[dict, FlightRunner]:
    mission = load_mission(mission_path)
    opts = FlyOptions(connect=url, log_dir=str(log_dir), quiet=True, handle_sigint=False)
    runner = FlightRunner(mission, opts, params=UamParams.paper(), tick_hook=tick_hook)
    summary = asyncio.run(runner.run())
    return summary, runner


def assert_landed_disarmed(mon: GcsMonitor, after: float) -> None:
    mon.wait_for(lambda: mon.armed_now is False and mon.heartbeats[-1][0] > after, 5.0,
                 "a disarmed heartbeat")
    assert mon.landed and mon.landed[-1][1] == 1, "the vehicle is not on the ground"


def test_stalled_loop_is_caught_by_the_watchdog(tmp_path):
    mission = short_hover(tmp_path, hold_s=6.0)
    stall = {}

    def hook(runner: FlightRunner, t_s: float) -> None:
        if runner.phase == Phase.TRACKING and "start" not in stall \
                and t_s - runner.track_t0_s > 1.0:
            stall["start"] = time.monotonic()
            time.sleep(2.0)                      # the event loop is blocked for 2 s
            stall["end"] = time.monotonic()

    port, gcs = free_udp_port(), free_udp_port()
    with GcsMonitor(gcs) as mon, run_sim_process(offboard_port=port, gcs_port=gcs):
        summary, runner = fly_in_process(mission, f"udpin://127.0.0.1:{port}", tmp_path,
                                         tick_hook=hook)
        assert_landed_disarmed(mon, stall["end"])
    assert "start" in stall, "the flight never reached the stall"
    t_hold = mon.first_time(MODE_HOLD, after=stall["start"])
    assert t_hold is not None, "the vehicle never switched to Hold"
    timeout = runner.mission.safety.watchdog_timeout_s
    # Hold came from the watchdog thread while the loop was still blocked
    assert t_hold < stall["end"] - 0.5
    assert timeout <= t_hold - stall["start"] < timeout + 0.5
    assert mon.mode_at(stall["start"]) == MODE_OFFBOARD
    modes = mon.changes_after(stall["start"])
    assert modes[0] == MODE_HOLD and MODE_LAND in modes
    assert summary["completed"] is False
    assert [f["kind"] for f in summary["failsafes"]] == ["watchdog"]
    assert summary["watchdog"]["tripped"] is True
    assert summary["exit_code"] == 1
    # nothing switched the vehicle back to offboard after the stall
    assert MODE_OFFBOARD not in modes
    log = read_flight_log(runner.flight_log.paths["csv"])
    assert any("failsafe watchdog" in e.text for e in log.events)


def test_stale_telemetry_leads_to_hold_then_landing(tmp_path):
    mission = short_hover(tmp_path, hold_s=6.0)
    app_port, gcs = free_udp_port(), free_udp_port()
    drop = {}

    def hook(runner: FlightRunner, t_s: float) -> None:
        if runner.phase == Phase.TRACKING and "t" not in drop and t_s - runner.track_t0_s > 1.0:
            drop["t"] = proxy.drop(down_s=0.6)   # vehicle -> app silent; app -> vehicle fine

    with LinkProxy(app_port) as proxy, GcsMonitor(gcs) as mon, \
            run_sim_process(offboard_port=proxy.sim_side_port, gcs_port=gcs):
        summary, runner = fly_in_process(mission, f"udpin://127.0.0.1:{app_port}", tmp_path,
                                         tick_hook=hook)
        assert_landed_disarmed(mon, drop["t"])
    stale = runner.mission.safety.stale_telemetry_s
    assert [f["kind"] for f in summary["failsafes"]] == ["stale_telemetry"]
    t_hold = mon.first_time(MODE_HOLD, after=drop["t"])
    assert t_hold is not None and stale <= t_hold - drop["t"] < stale + 0.4
    assert mon.mode_at(drop["t"]) == MODE_OFFBOARD
    modes = mon.changes_after(drop["t"])
    assert modes[0] == MODE_HOLD and MODE_LAND in modes and MODE_OFFBOARD not in modes
    assert summary["completed"] is False and summary["exit_code"] == 1
    assert proxy.dropped_down > 0


def test_lost_link_leaves_it_to_the_vehicle_then_lands_when_back(tmp_path):
    mission = short_hover(tmp_path, hold_s=8.0)
    app_port, gcs = free_udp_port(), free_udp_port()
    drop = {}

    def hook(runner: FlightRunner, t_s: float) -> None:
        if runner.phase == Phase.TRACKING and "t" not in drop and t_s - runner.track_t0_s > 1.0:
            drop["t"] = proxy.drop(down_s=3.0, up_s=3.0)

    with LinkProxy(app_port) as proxy, GcsMonitor(gcs) as mon, \
            run_sim_process(offboard_port=proxy.sim_side_port, gcs_port=gcs):
        summary, runner = fly_in_process(mission, f"udpin://127.0.0.1:{app_port}", tmp_path,
                                         tick_hook=hook)
        assert_landed_disarmed(mon, drop["t"])
    # the vehicle's own failsafe (COM_OF_LOSS_T = 1 s -> COM_OBL_RC_ACT 0: Position, which
    # needs a pilot's sticks; with none PX4 falls through to Hold) acted while nothing got
    # through; the app landed it once the link was back
    t_pos = mon.first_time(MODE_HOLD, after=drop["t"])
    assert t_pos is not None and 0.9 < t_pos - drop["t"] < 2.0
    t_land = mon.first_time(MODE_LAND, after=drop["t"])
    assert t_land is not None and t_land > drop["t"] + 3.0
    # a lost link first looks like stale telemetry (0.3 s), then is reported as lost (1 s)
    kinds = [f["kind"] for f in summary["failsafes"]]
    assert kinds == ["stale_telemetry", "link_lost"]
    assert "link lost" in summary["failsafes"][1]["message"]
    assert summary["completed"] is False


def test_ctrl_c_mid_flight_holds_lands_and_disarms(tmp_path):
    mission = short_hover(tmp_path, hold_s=20.0)
    port, gcs = free_udp_port(), free_udp_port()
    out = tmp_path / "summary.json"
    with GcsMonitor(gcs) as mon, run_sim_process(offboard_port=port, gcs_port=gcs):
        proc = subprocess.Popen(
            [sys.executable, "-m", "uam_offboard", "fly", str(mission), "--connect",
             f"udpin://127.0.0.1:{port}", "--quiet", "--summary", str(out), "--log-dir",
             str(tmp_path / "logs")], env=fly_env(), stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        try:
            mon.wait_for(lambda: mon.first_time(MODE_OFFBOARD) is not None, 40.0,
                         "offboard")
            time.sleep(1.5)
            t_int = time.monotonic()
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=40.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert_landed_disarmed(mon, t_int)
    assert proc.returncode == 130, err
    assert mon.mode_at(t_int) == MODE_OFFBOARD
    modes = mon.changes_after(t_int)
    assert modes[0] == MODE_HOLD and MODE_LAND in modes
    t_hold = mon.first_time(MODE_HOLD, after=t_int)
    t_land = mon.first_time(MODE_LAND, after=t_int)
    assert t_hold - t_int < 0.5 and t_land - t_hold >= 0.9      # hold, then land
    summary = json.loads(out.read_text())
    assert summary["completed"] is False
    assert [f["kind"] for f in summary["failsafes"]] == ["interrupted"]
    assert "Ctrl-C" in summary["failsafes"][0]["message"]


def test_terminal_ctrl_c_with_sim_lands_before_the_sim_stops(tmp_path):
    """A terminal's Ctrl-C signals the whole foreground process group. With ``--sim`` the
    simulator child lives in a session of its own, so it keeps flying while the app holds,
    lands and disarms, and is stopped by the app afterwards (not a 'lost link')."""
    mission = short_hover(tmp_path, hold_s=20.0)
    out = tmp_path / "summary.json"
    logs = tmp_path / "logs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uam_offboard", "fly", str(mission), "--sim", "--quiet",
         "--summary", str(out), "--log-dir", str(logs)], env=fly_env(),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and not any(
                "offboard engaged" in p.read_text(errors="replace")
                for p in logs.glob("flight-*.events.csv")):
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.1)
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)      # what a terminal does on Ctrl-C
        _, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    summary = json.loads(out.read_text())
    assert [f["kind"] for f in summary["failsafes"]] == ["interrupted"], summary["failsafes"]
    assert "land" in summary["end"].lower(), summary["end"]


def test_an_internal_error_in_the_loop_still_holds_and_lands_and_exits_70(tmp_path):
    mission = short_hover(tmp_path, hold_s=6.0)
    ev = {}

    def hook(runner: FlightRunner, t_s: float) -> None:
        if runner.phase == Phase.TRACKING and "t" not in ev and t_s - runner.track_t0_s > 1.0:
            ev["t"] = time.monotonic()
            raise RuntimeError("a bug in a tick")

    port, gcs = free_udp_port(), free_udp_port()
    with GcsMonitor(gcs) as mon, run_sim_process(offboard_port=port, gcs_port=gcs):
        summary, runner = fly_in_process(mission, f"udpin://127.0.0.1:{port}", tmp_path,
                                         tick_hook=hook)
        assert_landed_disarmed(mon, ev["t"])
    assert summary["exit_code"] == 70 and summary["end_kind"] == "internal_error"
    assert [f["kind"] for f in summary["failsafes"]] == ["error"]
    assert "a bug in a tick" in summary["failsafes"][0]["message"]
    modes = mon.changes_after(ev["t"])
    assert modes[0] == MODE_HOLD and MODE_LAND in modes
