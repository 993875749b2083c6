"""The pilot is in charge, signals and failing sends, against the built-in simulator over real
MAVSDK (the app) and real pymavlink (the pilot, on the GCS port; the sim's own failsafe).

What the app sent is read on the wire (:class:`LinkProxy` between the sim and the app): after
a change the app did not command it must stop its setpoints (and MAVSDK's 20 Hz re-send) and
send no command that changes the vehicle. The measured reaction times are printed
(``pytest -s``): ``TIMING ...`` lines, quoted in docs/flying.md.
"""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time

import pytest
from test_fly_failsafes import assert_landed_disarmed, short_hover
from test_fly_support import (
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    MODE_POSCTL,
    GcsMonitor,
    LinkProxy,
    fly_env,
)

from uam_offboard.app.runner import FlightRunner, FlyOptions
from uam_offboard.mission import load_mission
from uam_offboard.model.params import UamParams
from uam_offboard.records import Phase, read_flight_log
from uam_offboard.sim.launch import free_udp_port, run_sim_process

pytestmark = pytest.mark.integration

MAV_CMD_DO_SET_MODE, MAV_CMD_ARM, FORCE = 176, 400, 21196
# commands that change the vehicle: mode, arm/disarm, takeoff, land, RTL, actuators
CHANGING = {176, 400, 22, 21, 20, 187}
WATCH_S = 2.0


def fly(mission_path, url, log_dir, hook):
    opts = FlyOptions(connect=url, log_dir=str(log_dir), quiet=True, handle_sigint=False,
                      pilot_watch_s=WATCH_S)
    runner = FlightRunner(load_mission(mission_path), opts, params=UamParams.paper(),
                          tick_hook=hook)
    return asyncio.run(runner.run()), runner


def in_tracking(runner, t_s, after_s=1.0) -> bool:
    return runner.phase == Phase.TRACKING and t_s - runner.track_t0_s > after_s


def _key(m):
    return (int(m.command), *(repr(float(v)) for v in (m.param1, m.param2, m.param3,
                                                       m.param4)))


def app_saw(summary, runner) -> float:
    """When the app saw the takeover (the loop's clock = time.monotonic)."""
    return runner._t0 + summary["takeover"]["t_s"]


def sent_after(proxy: LinkProxy, t0: float):
    """(setpoint times, new vehicle-changing commands) the app sent after ``t0``. MAVSDK
    re-sends an unacknowledged command (4 times, 0.5 s apart): a re-send of one sent before
    ``t0`` is MAVSDK's retry, not a new command, and is not counted."""
    every = proxy.uplink_messages()
    before = {_key(m) for t, m in every if t0 - 3.0 <= t <= t0
              and m.get_type() in ("COMMAND_LONG", "COMMAND_INT")}
    msgs = [(t, m) for t, m in every if t > t0]
    setpoints = [t for t, m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
    commands = [(t, int(m.command)) for t, m in msgs
                if m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and m.command in CHANGING
                and _key(m) not in before]
    return setpoints, commands


def test_a_mode_switch_from_the_gcs_hands_the_vehicle_to_the_pilot(tmp_path):
    mission = short_hover(tmp_path, hold_s=10.0)
    app_port, gcs = free_udp_port(), free_udp_port()
    ev = {}

    def hook(runner, t_s):
        if in_tracking(runner, t_s) and "t" not in ev:
            ev["t"] = mon.send_command(MAV_CMD_DO_SET_MODE, 1 | 128, 3, 0)   # POSCTL

    with LinkProxy(app_port) as proxy, GcsMonitor(gcs) as mon, \
            run_sim_process(offboard_port=proxy.sim_side_port, gcs_port=gcs):
        mon.hold_sticks()   # the pilot's transmitter is on (PX4 refuses POSCTL without it)
        summary, runner = fly(mission, f"udpin://127.0.0.1:{app_port}", tmp_path, hook)
        assert mon.ack_of(MAV_CMD_DO_SET_MODE, ev["t"]) == 0
        t_mode = mon.first_time(MODE_POSCTL, after=ev["t"])
        time.sleep(0.5)
        modes = mon.changes_after(t_mode)
        still_armed = mon.armed_now
    assert t_mode is not None and mon.mode_at(ev["t"] - 0.05) == MODE_OFFBOARD
    assert summary["end_kind"] == "pilot_takeover" and summary["exit_code"] == 4, summary["end"]
    tk = summary["takeover"]
    assert tk["mode"] == "POSCTL" and tk["kind"] == "pilot_takeover"
    assert 0.0 <= tk["t_s"] - (t_mode - runner._t0) < 0.5
    setpoints, _ = sent_after(proxy, t_mode)
    _, commands = sent_after(proxy, app_saw(summary, runner))
    reaction = (max(setpoints) - t_mode) if setpoints else 0.0
    from_cmd, _ = sent_after(proxy, ev["t"])
    print(f"\nTIMING takeover_mode_switch command_to_heartbeat_s={t_mode - ev['t']:.4f} "
          f"command_to_last_setpoint_s={max(from_cmd, default=ev['t']) - ev['t']:.4f} "
          f"last_setpoint_after_heartbeat_s={reaction:.4f} setpoints_after={len(setpoints)} "
          f"app_saw_after_heartbeat_s={app_saw(summary, runner) - t_mode:.4f}")
    assert reaction < 0.25, f"setpoints went on {reaction:.3f} s after the switch"
    assert commands == [], f"the app commanded the vehicle after the takeover: {commands}"
    assert MODE_HOLD not in modes and MODE_LAND not in modes and still_armed
    assert summary["failsafes"] == [] and summary["completed"] is False
    log = read_flight_log(runner.flight_log.paths["csv"])
    assert any("pilot took over" in e.text for e in log.events)
    assert (log["phase"] == int(Phase.PILOT)).any()


def test_a_kill_from_the_gcs_stops_even_mavsdks_own_resend(tmp_path):
    """A forced disarm in the air (the mode stays OFFBOARD): a takeover; nothing after it."""
    mission = short_hover(tmp_path, hold_s=10.0)
    app_port, gcs = free_udp_port(), free_udp_port()
    ev = {}

    def hook(runner, t_s):
        if in_tracking(runner, t_s) and "t" not in ev:
            ev["t"] = mon.send_command(MAV_CMD_ARM, 0.0, FORCE)

    with LinkProxy(app_port) as proxy, GcsMonitor(gcs) as mon, \
            run_sim_process(offboard_port=proxy.sim_side_port, gcs_port=gcs):
        summary, runner = fly(mission, f"udpin://127.0.0.1:{app_port}", tmp_path, hook)
        t_dis = next(t for t, _, armed in mon.heartbeats if t >= ev["t"] and not armed)
    assert summary["end_kind"] == "pilot_takeover" and summary["exit_code"] == 4
    assert summary["takeover"]["armed"] is False
    setpoints, _ = sent_after(proxy, t_dis)
    _, commands = sent_after(proxy, app_saw(summary, runner))
    late = [t - t_dis for t in setpoints if t - t_dis > 0.25]
    print(f"\nTIMING takeover_kill last_setpoint_after_heartbeat_s="
          f"{(max(setpoints) - t_dis) if setpoints else 0.0:.4f}")
    assert late == [], f"{len(late)} setpoints more than 0.25 s after the kill"
    assert commands == []


def test_a_switch_right_after_engaging_stops_mavsdks_resend_too(tmp_path):
    """In its first 3 s after ``offboard.start()`` MAVSDK's OffboardImpl ignores heartbeats
    that are not OFFBOARD (they may be stale) and goes on re-sending at 20 Hz; the app's
    hands-off releases the Offboard plugin, whose deinit stops that re-send at once."""
    mission = short_hover(tmp_path, hold_s=10.0)
    app_port, gcs = free_udp_port(), free_udp_port()
    ev = {}

    def hook(runner, t_s):
        m = runner.flight.machine
        if m.engaged and "t" not in ev and t_s - m.t_engage_s > 0.5:
            ev["t"] = mon.send_command(MAV_CMD_DO_SET_MODE, 1 | 128, 3, 0)   # POSCTL

    with LinkProxy(app_port) as proxy, GcsMonitor(gcs) as mon, \
            run_sim_process(offboard_port=proxy.sim_side_port, gcs_port=gcs):
        mon.hold_sticks()
        summary, runner = fly(mission, f"udpin://127.0.0.1:{app_port}", tmp_path, hook)
        t_mode = mon.first_time(MODE_POSCTL, after=ev["t"])
    assert summary["end_kind"] == "pilot_takeover" and summary["takeover"]["mode"] == "POSCTL"
    assert summary["takeover"]["phase"] == "TO_START"
    setpoints, _ = sent_after(proxy, t_mode + 0.1)
    print(f"\nTIMING takeover_early setpoints_later_than_0.1s={len(setpoints)}")
    assert setpoints == [], f"{len(setpoints)} setpoints (MAVSDK's re-send) after the switch"
    _, commands = sent_after(proxy, app_saw(summary, runner))
    assert commands == []


def test_px4s_own_failsafe_is_autopilot_failsafe_exit_5_and_hands_off(tmp_path):
    mission = short_hover(tmp_path, hold_s=10.0)
    app_port, gcs = free_udp_port(), free_udp_port()
    ev = {}

    def hook(runner, t_s):
        if in_tracking(runner, t_s) and "t" not in ev:
            ev["t"] = proxy.drop(up_s=3.0)      # the sim stops hearing us: its failsafe acts

    with LinkProxy(app_port) as proxy, GcsMonitor(gcs) as mon, \
            run_sim_process(offboard_port=proxy.sim_side_port, gcs_port=gcs):
        summary, runner = fly(mission, f"udpin://127.0.0.1:{app_port}", tmp_path, hook)
        # COM_OBL_RC_ACT 0 (Position) needs a pilot's sticks; with none PX4 falls to Hold
        t_hold = mon.first_time(MODE_HOLD, after=ev["t"])
        time.sleep(0.3)
        modes = mon.changes_after(t_hold)
    assert any("Failsafe" in txt for _, txt in mon.texts)
    assert summary["end_kind"] == "autopilot_failsafe" and summary["exit_code"] == 5
    assert summary["takeover"]["mode"] == "HOLD"
    _, commands = sent_after(proxy, app_saw(summary, runner))
    assert commands == [] and MODE_LAND not in modes


def test_setpoint_sends_that_keep_failing_end_the_flight_like_stale_telemetry(tmp_path):
    from mavsdk import MavsdkError

    mission = short_hover(tmp_path, hold_s=8.0)
    port, gcs = free_udp_port(), free_udp_port()
    ev = {}

    class Failing:
        def __init__(self, inner):
            self._inner = inner

        def set_attitude(self, _att):
            raise MavsdkError("ConnectionError")

        def __getattr__(self, name):
            return getattr(self._inner, name)

    def hook(runner, t_s):
        if in_tracking(runner, t_s) and "t" not in ev:
            ev["t"] = time.monotonic()
            runner.link._offboard = Failing(runner.link._offboard)

    with GcsMonitor(gcs) as mon, run_sim_process(offboard_port=port, gcs_port=gcs):
        summary, runner = fly(mission, f"udpin://127.0.0.1:{port}", tmp_path, hook)
        assert_landed_disarmed(mon, ev["t"])
    stale = runner.mission.safety.stale_telemetry_s
    assert [f["kind"] for f in summary["failsafes"]] == ["setpoint_send_failed"]
    assert summary["exit_code"] == 1 and summary["link"]["setpoint_errors"] > 0
    t_hold = mon.first_time(MODE_HOLD, after=ev["t"])
    assert t_hold is not None and stale <= t_hold - ev["t"] < stale + 0.5
    modes = mon.changes_after(ev["t"])
    assert modes[0] == MODE_HOLD and MODE_LAND in modes


def _fly_subprocess(mission, port, out, logs):
    return subprocess.Popen(
        [sys.executable, "-m", "uam_offboard", "fly", str(mission), "--connect",
         f"udpin://127.0.0.1:{port}", "--quiet", "--summary", str(out), "--log-dir",
         str(logs)], env=fly_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_hold_land_disarm_and_exit_128_plus_signal(tmp_path, sig):
    mission = short_hover(tmp_path, hold_s=20.0)
    port, gcs = free_udp_port(), free_udp_port()
    out = tmp_path / "summary.json"
    with GcsMonitor(gcs) as mon, run_sim_process(offboard_port=port, gcs_port=gcs):
        proc = _fly_subprocess(mission, port, out, tmp_path / "logs")
        try:
            mon.wait_for(lambda: mon.first_time(MODE_OFFBOARD) is not None, 60.0, "offboard")
            time.sleep(1.5)
            t_sig = time.monotonic()
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=60.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert_landed_disarmed(mon, t_sig)
        t_disarmed = next(t for t, _, armed in mon.heartbeats if t > t_sig and not armed)
    assert proc.returncode == 128 + sig, err
    modes = mon.changes_after(t_sig)
    assert modes[0] == MODE_HOLD and MODE_LAND in modes
    summary = json.loads(out.read_text())
    assert [f["kind"] for f in summary["failsafes"]] == ["interrupted"]
    assert sig.name in summary["failsafes"][0]["message"]
    assert summary["end_kind"] == "interrupted" and summary["exit_code"] == 128 + sig
    print(f"\nTIMING {sig.name} signal_to_disarmed_s={t_disarmed - t_sig:.2f} "
          f"hold_after_s={mon.first_time(MODE_HOLD, after=t_sig) - t_sig:.3f}")


def test_a_second_sigterm_stops_waiting_for_the_landing(tmp_path):
    mission = short_hover(tmp_path, hold_s=20.0)
    port, gcs = free_udp_port(), free_udp_port()
    out = tmp_path / "summary.json"
    with GcsMonitor(gcs) as mon, run_sim_process(offboard_port=port, gcs_port=gcs):
        proc = _fly_subprocess(mission, port, out, tmp_path / "logs")
        try:
            mon.wait_for(lambda: mon.first_time(MODE_OFFBOARD) is not None, 60.0, "offboard")
            time.sleep(1.0)
            t_sig = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            mon.wait_for(lambda: mon.first_time(MODE_HOLD, after=t_sig) is not None, 5.0,
                         "hold")
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20.0)
            t_exit = time.monotonic()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        armed_at_exit = mon.armed_now
    assert proc.returncode == 143, err
    assert t_exit - t_sig < 8.0 and armed_at_exit       # it did not wait for the landing
    summary = json.loads(out.read_text())
    assert "second signal" in summary["end"]


def test_an_armed_vehicle_is_refused_with_exit_3_and_never_touched(tmp_path):
    mission = short_hover(tmp_path, hold_s=2.0)
    app_port, gcs = free_udp_port(), free_udp_port()
    with LinkProxy(app_port) as proxy, GcsMonitor(gcs) as mon, \
            run_sim_process(offboard_port=proxy.sim_side_port, gcs_port=gcs):
        t_arm = mon.send_command(MAV_CMD_ARM, 1.0)
        assert mon.ack_of(MAV_CMD_ARM, t_arm) == 0
        mon.wait_for(lambda: mon.armed_now is True, 3.0, "armed by the GCS")
        summary, runner = fly(mission, f"udpin://127.0.0.1:{app_port}", tmp_path, None)
        time.sleep(0.3)
        still_armed = mon.armed_now
        msgs = proxy.uplink_messages()
    assert summary["exit_code"] == 3 and summary["end_kind"] == "refused", summary["end"]
    assert "already armed" in summary["end"]
    changing = [int(m.command) for _, m in msgs
                if m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and m.command in CHANGING]
    assert changing == [] and still_armed
    assert not any(m.get_type() == "SET_ATTITUDE_TARGET" for _, m in msgs)
