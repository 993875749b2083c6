"""Pre-flight refusals against the simulator, for real: ``uam-offboard fly`` as a process
(MAVSDK) on the sim's offboard link, a pymavlink GCS on 14550's stand-in that arms / takes
off / sets parameters the way a pilot's GCS does, and a relay between app and vehicle that
decodes every datagram the app sends - so "nothing that changes the vehicle was sent" is
checked on the wire, and the vehicle's arming / mode state is checked on the GCS link.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_fly_support import fly_env, write_mission  # noqa: E402

from uam_offboard.sim.launch import ScriptClient, free_udp_port, run_sim_process  # noqa: E402

pytestmark = pytest.mark.integration

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

# what a refused run may send: reads and MAVSDK's own connection housekeeping
READ_ONLY_MESSAGES = {"HEARTBEAT", "PING", "TIMESYNC", "PARAM_REQUEST_LIST",
                      "PARAM_REQUEST_READ", "COMMAND_LONG", "COMMAND_INT", "SYSTEM_TIME",
                      "AUTOPILOT_VERSION_REQUEST", "REQUEST_DATA_STREAM"}
READ_ONLY_COMMANDS = {mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                      mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                      mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, mavlink.MAV_CMD_GET_HOME_POSITION}


class WireRecorder(threading.Thread):
    """UDP relay sim <-> app that decodes what the app sends (``sent``: (type, command)) and
    can drop vehicle->app messages for which ``drop_down(msg)`` holds."""

    def __init__(self, app_port: int, drop_down=None):
        super().__init__(name="wire-recorder", daemon=True)
        self.app_port = app_port
        self.drop_down = drop_down
        self.sim_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_side.bind(("127.0.0.1", 0))
        self.sim_side_port = self.sim_side.getsockname()[1]
        self.app_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.app_side.bind(("127.0.0.1", 0))
        self.sim_addr = None
        self.sent: list[tuple[str, int | None]] = []
        self.dropped = 0
        self._up = mavlink.MAVLink(None)
        self._down = mavlink.MAVLink(None)
        self._quit = threading.Event()

    def run(self) -> None:
        while not self._quit.is_set():
            ready, _, _ = select.select([self.sim_side, self.app_side], [], [], 0.05)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.sim_side:
                    self.sim_addr = addr
                    if self.drop_down is not None:
                        msgs = self._down.parse_buffer(data) or []
                        if any(self.drop_down(m) for m in msgs):
                            self.dropped += 1
                            continue
                    with contextlib.suppress(OSError):
                        self.app_side.sendto(data, ("127.0.0.1", self.app_port))
                else:
                    for m in self._up.parse_buffer(data) or []:
                        cmd = getattr(m, "command", None) if m.get_type() in (
                            "COMMAND_LONG", "COMMAND_INT") else None
                        self.sent.append((m.get_type(), cmd))
                    if self.sim_addr is not None:
                        with contextlib.suppress(OSError):
                            self.sim_side.sendto(data, self.sim_addr)

    def changing(self) -> list[tuple[str, int | None]]:
        """What the app sent that could change the vehicle's state."""
        return [(t, c) for t, c in self.sent
                if t not in READ_ONLY_MESSAGES
                or (t in ("COMMAND_LONG", "COMMAND_INT") and c not in READ_ONLY_COMMANDS)]

    def stop(self) -> None:
        self._quit.set()
        self.join(2.0)
        self.sim_side.close()
        self.app_side.close()


@contextlib.contextmanager
def rig(drop_down=None):
    """(sim, wire recorder, GCS script client, app URL)."""
    app_port, gcs_port = free_udp_port(), free_udp_port()
    wire = WireRecorder(app_port, drop_down)
    wire.start()
    try:
        with run_sim_process(offboard_port=wire.sim_side_port, gcs_port=gcs_port,
                             args=["--wind", "0", "--disturbance", "none"]) as sim:
            with ScriptClient(gcs_port) as gcs:
                gcs.wait_type("HEARTBEAT", 10.0)
                yield sim, wire, gcs, f"udpin://127.0.0.1:{app_port}"
    finally:
        wire.stop()


def short_hover(tmp_path: Path) -> Path:
    return write_mission(
        tmp_path, "hover", name="preflight-hover",    # hover.yaml: no wind schedule to undo
        takeoff={"altitude_m": 1.0, "settle_s": 0.5},
        arm={"profile": "fixed", "angles_rad": [0.0, 0.0]},
        segments=[{"type": "hold", "duration_s": 2.0}],
        sim={"wind_gear": 0, "disturbance": "none", "seed": 3, "turbulence": False},
        safety={"geofence": {"shape": "cylinder", "radius_m": 5.0, "max_altitude_m": 4.0},
                "min_altitude_m": 0.5, "max_speed_m_s": 1.0, "max_tilt_deg": 25.0})


def fly(tmp_path: Path, url: str, *extra: str, timeout_s: float = 120.0):
    summary = tmp_path / "summary.json"
    r = subprocess.run(
        [sys.executable, "-m", "uam_offboard", "fly", str(short_hover(tmp_path)), "--connect",
         url, "--quiet", "--log-dir", str(tmp_path / "logs"), "--summary", str(summary),
         *extra], capture_output=True, text=True, timeout=timeout_s, env=fly_env())
    doc = json.loads(summary.read_text()) if summary.exists() else None
    return r, doc


def heartbeats(gcs: ScriptClient, seconds: float) -> list[tuple[int, bool]]:
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for m in gcs.recv(0.1):
            if m.get_type() == "HEARTBEAT":
                out.append((int(m.custom_mode), bool(m.base_mode & 128)))
    return out


def assert_refused_untouched(r, doc, wire: WireRecorder, *, words: str) -> None:
    assert r.returncode == 3, (r.returncode, r.stdout, r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and r.stdout == "", (r.stdout, r.stderr)
    assert lines[0].startswith("uam-offboard fly: refused: ") and words in lines[0], lines[0]
    assert doc is not None and doc["exit_code"] == 3
    assert wire.sent, "the recorder saw nothing: the test is not observing the app"
    assert wire.changing() == [], f"state-changing traffic reached the vehicle: {wire.changing()}"


def test_an_armed_vehicle_on_the_ground_is_refused_and_left_armed(tmp_path):
    with rig() as (sim, wire, gcs, url):
        assert gcs.set_param("COM_DISARM_PRFLT", -1.0) == -1.0   # stays armed on the ground
        assert gcs.arm() == mavlink.MAV_RESULT_ACCEPTED
        before = heartbeats(gcs, 1.2)
        assert before and before[-1][1], "the GCS could not arm the sim"
        r, doc = fly(tmp_path, url)
        after = heartbeats(gcs, 1.5)
        assert_refused_untouched(r, doc, wire, words="already armed")
        assert all(armed for _, armed in after), "the refused vehicle was disarmed"
        assert {m for m, _ in after} == {before[-1][0]}, "its mode was changed"


def test_a_flying_vehicle_is_refused_and_keeps_flying(tmp_path):
    with rig() as (sim, wire, gcs, url):
        assert gcs.arm() == mavlink.MAV_RESULT_ACCEPTED
        nan = float("nan")     # altitude NaN: MIS_TAKEOFF_ALT (2.5 m)
        assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan,
                           nan) == mavlink.MAV_RESULT_ACCEPTED
        gcs.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == 2, 15.0)
        hold = (4 << 16) | (3 << 24)
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == hold, 20.0)
        r, doc = fly(tmp_path, url)
        after = heartbeats(gcs, 1.5)
        assert_refused_untouched(r, doc, wire, words="in the air")
        assert after and all(a for _, a in after) and {m for m, _ in after} == {hold}
        ext = gcs.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE", 3.0)
        assert ext.landed_state == 2, "the refused vehicle was landed"


def test_a_slow_offboard_loss_failsafe_is_refused_before_arming(tmp_path):
    with rig() as (sim, wire, gcs, url):
        assert gcs.set_param("COM_OF_LOSS_T", 5.0) == 5.0
        r, doc = fly(tmp_path, url)
        after = heartbeats(gcs, 1.0)
        assert_refused_untouched(r, doc, wire, words="COM_OF_LOSS_T 5 s is longer than 2 s")
        assert "--allow-unsafe-failsafe" in r.stderr
        assert after and not any(a for _, a in after)


def _drop_hover(m) -> bool:
    if m.get_type() != "PARAM_VALUE":
        return False
    pid = m.param_id.decode() if isinstance(m.param_id, bytes) else m.param_id
    return pid.rstrip("\x00") == "MPC_THR_HOVER"


def test_an_unreadable_hover_thrust_is_refused(tmp_path):
    with rig(drop_down=_drop_hover) as (sim, wire, gcs, url):
        r, doc = fly(tmp_path, url)
        assert wire.dropped > 0
        assert_refused_untouched(r, doc, wire, words="MPC_THR_HOVER (hover thrust) could not "
                                 "be read; give it with --hover-thrust U")
        assert doc["flight_log"] is None                 # no log of a flight never begun
        pre = doc["preflight"]                            # ... but the summary says what was read
        assert pre["shown"]["MPC_THR_HOVER"] == "unread" and pre["params"]["COM_OF_LOSS_T"] == 1.0


def test_the_flags_fly_what_they_allow_and_the_log_says_so(tmp_path):
    """COM_OBL_RC_ACT 7 (Disarm) with --allow-unsafe-failsafe, MPC_THR_HOVER unreadable
    with --hover-thrust: the flight completes and the log records why it was allowed."""
    from uam_offboard.records import read_flight_log
    from uam_offboard.records.reader import flight_setup

    with rig(drop_down=_drop_hover) as (sim, wire, gcs, url):
        assert gcs.set_param("COM_OBL_RC_ACT", 7, integer=True) == 7
        r, doc = fly(tmp_path, url, "--allow-unsafe-failsafe", "--hover-thrust", "0.5",
                     timeout_s=180.0)
    assert r.returncode == 0, (r.stdout, r.stderr[-2000:])
    pre = doc["preflight"]
    assert pre["hover_thrust_source"] == "--hover-thrust" and pre["hover_thrust_norm"] == 0.5
    assert pre["overridden"] and "COM_OBL_RC_ACT 7 (Disarm)" in pre["overridden"][0]
    assert pre["shown"]["MPC_THR_HOVER"] == "unread"
    d = read_flight_log(Path(doc["flight_log"]).with_suffix(".ulg"))
    assert d.params["COM_OBL_RC_ACT"] == 7 and "MPC_THR_HOVER" not in d.params
    assert any("accepted: --allow-unsafe-failsafe" in e.text for e in d.events)
    s = flight_setup(d)
    assert s.hover_thrust_norm == 0.5 and s.hover_thrust_source == "--hover-thrust"
    assert s.missing == []
    # the driver fills PX4's vehicle_status codes every tick (TAKEOFF 17, OFFBOARD 14, LAND 18)
    nav = {int(x) for x in d["nav_state"]}
    assert {17, 14, 18} <= nav, nav
    assert {int(x) for x in d["arming_state"]} == {1, 2}
    # replay from the log alone: the mission file is gone
    Path(d.meta["mission_file"]).unlink()
    rp = subprocess.run([sys.executable, "-m", "uam_offboard", "replay", str(d.path),
                         "--controller", "cngftsm", "--check"], capture_output=True, text=True,
                        timeout=120, env=fly_env())
    assert rp.returncode == 0, rp.stdout + rp.stderr


def test_an_unhealthy_vehicle_is_refused_untouched(tmp_path):
    """No HOME_POSITION reaches the app (dropped on the wire): MAVSDK's health never says
    home OK, so the health wait ends in a refusal (exit 3), not in the abnormal end."""
    import asyncio

    from uam_offboard.app.runner import FlightRunner, FlyOptions
    from uam_offboard.mission import load_mission
    from uam_offboard.model.params import UamParams

    with rig(drop_down=lambda m: m.get_type() == "HOME_POSITION") as (sim, wire, gcs, url):
        opts = FlyOptions(connect=url, log_dir=str(tmp_path / "logs"), quiet=True,
                          handle_sigint=False, health_timeout_s=3.0)
        runner = FlightRunner(load_mission(short_hover(tmp_path)), opts,
                              params=UamParams.paper())
        summary = asyncio.run(runner.run())
        after = heartbeats(gcs, 1.0)
    assert summary["exit_code"] == 3 and summary["end"].startswith("refused: vehicle not "
                                                                   "ready after 3 s")
    assert "home position" in summary["end"]
    assert wire.dropped > 0 and wire.sent and wire.changing() == []
    assert after and not any(a for _, a in after)


def test_ctrl_c_before_the_app_commanded_anything_sends_nothing(tmp_path):
    """The pilot arms the vehicle from the GCS while the pre-flight waits for health, then
    the app gets a real SIGINT: exit 130 and no hold, land or disarm - the app never
    commanded this vehicle, so it is not its to touch (before, the abnormal end disarmed
    any armed vehicle on the ground)."""
    import asyncio
    import signal

    from uam_offboard.app.runner import FlightRunner, FlyOptions
    from uam_offboard.mission import load_mission
    from uam_offboard.model.params import UamParams

    with rig(drop_down=lambda m: m.get_type() == "HOME_POSITION") as (sim, wire, gcs, url):
        assert gcs.set_param("COM_DISARM_PRFLT", -1.0) == -1.0
        opts = FlyOptions(connect=url, log_dir=str(tmp_path / "logs"), quiet=True,
                          handle_sigint=True, health_timeout_s=30.0)
        runner = FlightRunner(load_mission(short_hover(tmp_path)), opts,
                              params=UamParams.paper())

        async def go():
            task = asyncio.ensure_future(runner.run())
            while not runner.link.is_open:   # noqa: ASYNC110 - polls the app's own state
                await asyncio.sleep(0.05)
            await asyncio.sleep(1.5)             # past the state check, in the health wait
            assert await asyncio.to_thread(gcs.arm) == mavlink.MAV_RESULT_ACCEPTED
            while not runner.cache.armed:    # noqa: ASYNC110 - polls the app's own state
                await asyncio.sleep(0.05)
            os.kill(os.getpid(), signal.SIGINT)
            return await task

        summary = asyncio.run(go())
        after = heartbeats(gcs, 1.5)
    assert summary["exit_code"] == 130, summary["end"]
    assert wire.sent and wire.changing() == []
    assert after and all(a for _, a in after), "the pilot's armed vehicle was disarmed"
